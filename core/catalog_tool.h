// handrig-catalog: init, info, check, list, export.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "core/catalog.h"

namespace handrig {

int RunCatalog(int argc, char** argv);

struct ExportOptions {
  std::string sequence;
  std::string format = "npz";  // npz | json
  std::filesystem::path out_dir;
  void Check() const;
};

// Exports a sequence's 3D joints and hand fits (whatever the catalogue holds). Returns a summary.
nlohmann::json ExportSequence(const Catalog& catalog, const ExportOptions& options);

}  // namespace handrig
