// libFuzzer: one camera's detection CSV (the documented CSV and DeepLabCut's CSV).
#include <cstdint>
#include <string_view>

#include "core/error.h"
#include "triangulation/keypoint_formats.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace handrig;
  ParseContext ctx;
  ctx.width = 480;
  ctx.height = 270;
  try {
    ParseDetectionCsv(std::string_view(reinterpret_cast<const char*>(data), size), ctx);
  } catch (const InputError&) {
  }
  return 0;
}
