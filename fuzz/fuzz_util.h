// What the fuzz targets share: a scratch file per process for the readers that take a path.
#pragma once

#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

namespace handrig::fuzz {

// Writes the input to a file in /dev/shm (or $TMPDIR) named with `suffix` and returns its path.
inline std::filesystem::path ScratchFile(const uint8_t* data, size_t size, const std::string& suffix) {
  static const std::filesystem::path dir =
      std::filesystem::exists("/dev/shm") ? std::filesystem::path("/dev/shm") : std::filesystem::temp_directory_path();
  const std::filesystem::path path = dir / ("handrig-fuzz-" + std::to_string(::getpid()) + suffix);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  return path;
}

}  // namespace handrig::fuzz
