// libFuzzer: calibration files of other tools. A file starting with "%YAML" goes to the OpenCV YAML reader,
// anything else to both TOML readers (anipose, Pose2Sim).
#include <cstdint>
#include <cstring>

#include "calibration/formats.h"
#include "core/error.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace handrig;
  const bool yaml = size >= 5 && std::memcmp(data, "%YAML", 5) == 0;
  const auto path = fuzz::ScratchFile(data, size, yaml ? ".yml" : ".toml");
  for (const auto format : {CalibrationFormat::kAnipose, CalibrationFormat::kPose2Sim, CalibrationFormat::kOpenCV}) {
    if ((format == CalibrationFormat::kOpenCV) != yaml) continue;
    try {
      ReadCalibrationFile(path, format);
    } catch (const InputError&) {
    }
  }
  return 0;
}
