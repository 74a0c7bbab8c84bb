// libFuzzer: .npy arrays (DecodeNpy, then ToDoubles) and, for inputs that start like a zip, .npz archives.
#include <cstdint>
#include <cstring>
#include <string>

#include "core/error.h"
#include "core/npy.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace handrig;
  try {
    const NpyArray a = DecodeNpy(std::string(reinterpret_cast<const char*>(data), size), "fuzz.npy");
    a.ToDoubles();
  } catch (const InputError&) {
  }
  if (size >= 2 && std::memcmp(data, "PK", 2) == 0) {
    try {
      for (const auto& [name, a] : ReadNpz(fuzz::ScratchFile(data, size, ".npz"))) a.ToDoubles();
    } catch (const InputError&) {
    }
  }
  return 0;
}
