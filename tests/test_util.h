// Shared test helpers: temporary folders, running executables, reading files.
#pragma once

#include <filesystem>
#include <string>

namespace handrig::test {

// A fresh folder under the system temp dir, removed when the object dies.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

// The build folder's bin/ (where the executables live) and the source root.
std::filesystem::path BinDir();
std::filesystem::path SourceDir();

// Runs a shell command, returns its exit status; stdout+stderr go to *output when given.
int Run(const std::string& command, std::string* output = nullptr);

std::string ReadFile(const std::filesystem::path& path);
void WriteFile(const std::filesystem::path& path, const std::string& bytes);

}  // namespace handrig::test
