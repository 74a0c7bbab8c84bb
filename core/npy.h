// NumPy .npy arrays and .npz archives (libzip), written and read by the project itself.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

namespace handrig {

// One array: dtype descr ('<f4', '<f8', '<i4', '<i8', '<u1', '<u4', '<u8', '|u1', '|b1'), C order.
struct NpyArray {
  std::string descr;
  std::vector<size_t> shape;
  std::vector<uint8_t> data;

  size_t size() const;  // number of elements
  size_t itemsize() const;
  // Elements converted to double (any numeric descr above); throws InputError otherwise.
  std::vector<double> ToDoubles() const;

  static NpyArray Float32(std::vector<size_t> shape, const std::vector<float>& values);
  static NpyArray Float64(std::vector<size_t> shape, const std::vector<double>& values);
  static NpyArray Int64(std::vector<size_t> shape, const std::vector<int64_t>& values);
  static NpyArray UInt8(std::vector<size_t> shape, const std::vector<uint8_t>& values);
};

// Serialises an array as a version 1.0 .npy (header padded to 64 bytes).
std::string EncodeNpy(const NpyArray& array);
// Parses a .npy; `what` names the source in errors.
NpyArray DecodeNpy(const std::string& bytes, const std::string& what);

// Writes an .npz (stored, uncompressed) with one member "<name>.npy" per entry. Writes to a temporary
// file and renames, so a failure never leaves a half archive under `path`.
void WriteNpz(const std::filesystem::path& path, const std::map<std::string, NpyArray>& arrays);
// Reads every member of an .npz; keys without the ".npy" suffix.
std::map<std::string, NpyArray> ReadNpz(const std::filesystem::path& path);

}  // namespace handrig
