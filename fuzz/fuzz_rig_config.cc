// libFuzzer: the recorder's rig config TOML.
#include <cstdint>

#include "capture/record/rig_config.h"
#include "core/error.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace handrig;
  const auto path = fuzz::ScratchFile(data, size, ".toml");
  try {
    ReadRigConfig(path);
  } catch (const InputError&) {
  }
  return 0;
}
