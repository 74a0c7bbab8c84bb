// What the importer needs from a session folder's session.toml (docs/session-layout.md), read here because
// triangulation/ does not link capture/.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace handrig {

struct SessionFolder {
  std::filesystem::path dir;
  std::string name;
  double fps = 30.0;
  struct CameraEntry {
    std::string name;
    int width = 0, height = 0;
  };
  std::vector<CameraEntry> cameras;
  std::vector<std::string> sequences;
};

// Reads DIR/session.toml. Throws InputError naming the file and the key when something is missing or wrong.
SessionFolder ReadSessionFolder(const std::filesystem::path& dir);

}  // namespace handrig
