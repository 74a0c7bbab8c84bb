// handrig-catalog: init, info, check, list, export.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "core/catalog.h"

namespace handrig {

int RunCatalog(int argc, char** argv);

struct ExportOptions {
  std::string sequence;        // one sequence, or
  std::string session;         // every motion sequence of a session
  std::string format = "npz";  // npz | json | trc (Pose2Sim / OpenSim markers) | csv (anipose points3d)
  double csv_unit_m = 0.001;   // unit of the csv coordinates (anipose's: its calibration's, mm by default)
  std::filesystem::path out_dir;
  void Check() const;
};

// Exports `options.sequence`'s 3D joints and hand fits (whatever the catalogue holds) as <out>/<sequence>.<format>
// (npz and json with <sequence>.schema.json). Returns a summary. An unknown name lists the existing ones.
nlohmann::json ExportSequence(const Catalog& catalog, const ExportOptions& options);

// Exports every motion sequence (calibration takes hold no hands) of `options.session`, as ExportSequence.
nlohmann::json ExportSession(const Catalog& catalog, const ExportOptions& options);

}  // namespace handrig
