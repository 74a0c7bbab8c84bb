// libFuzzer: one JSON detection (Mediapipe legacy Python / web, Tasks, OpenPose) through the importer's parser.
#include <cstdint>
#include <string>

#include "core/error.h"
#include "triangulation/keypoint_formats.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace handrig;
  const std::string text(reinterpret_cast<const char*>(data), size);
  JsonDocument doc;
  std::string error;
  if (!doc.Parse(text, &error)) return 0;
  for (const auto handedness : {Handedness::kSubject, Handedness::kMirrored}) {
    ParseContext ctx;
    ctx.width = 480;
    ctx.height = 270;
    ctx.handedness = handedness;
    try {
      ParseDetectionJson(doc, ctx);
    } catch (const InputError&) {
    }
  }
  return 0;
}
