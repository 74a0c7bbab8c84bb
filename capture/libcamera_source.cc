// libcamera backend. This build carries no libcamera code (docs/recording.md, "libcamera"): opening a libcamera
// camera is refused with a message that says so, before the first frame, like any other camera at fault.
#include "capture/frame_source.h"
#include "core/error.h"

namespace handrig {

std::unique_ptr<FrameSource> OpenLibcameraSource(const CameraSettings& settings) {
  ThrowInput("camera '{}': the libcamera backend is unavailable in this build of handrig (see docs/recording.md); "
             "use v4l2 for UVC cameras", settings.name);
}

}  // namespace handrig
