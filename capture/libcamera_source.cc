// libcamera backend. Built against libcamera when pkg-config finds it (HANDRIG_HAVE_LIBCAMERA, see
// capture/CMakeLists.txt); otherwise opening a libcamera camera is refused with a message saying so.
#include "capture/frame_source.h"
#include "core/error.h"

#ifdef HANDRIG_HAVE_LIBCAMERA
#include "capture/libcamera_impl.h"
#endif

namespace handrig {

std::unique_ptr<FrameSource> OpenLibcameraSource(const CameraSettings& settings) {
#ifdef HANDRIG_HAVE_LIBCAMERA
  return OpenLibcameraImpl(settings);
#else
  ThrowInput("camera '{}': this build of handrig has no libcamera support (libcamera-dev was not found when it was "
             "configured)", settings.name);
#endif
}

}  // namespace handrig
