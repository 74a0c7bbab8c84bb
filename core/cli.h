// What every executable shares: --catalog, --summary-json, --log-level, exit codes.
#pragma once

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <string>

namespace handrig {

struct CommonOptions {
  std::string catalog;       // --catalog PATH
  std::string summary_json;  // --summary-json PATH
  std::string log_level = "info";
};

// Adds --catalog (required when `catalog_required`), --summary-json, --log-level and --allow-network-fs to `app`.
void AddCommonOptions(CLI::App& app, CommonOptions* options, bool catalog_required = true);

// Parses argv and runs `body`; a --summary-json that cannot be written is refused before `body` runs. Exit codes: 0 done, 1 the user's input is wrong (InputError, bad
// arguments), 2 a bug (handrig::Bug or any other exception).
int RunStage(CLI::App& app, int argc, char** argv, const CommonOptions& common, const std::function<int()>& body);

// Writes `summary` to `path` (no-op when path is empty) atomically (core/paths.h WriteFileAtomic). Called after
// the run's results are committed: its InputError says so.
void WriteSummaryJson(const std::string& path, const nlohmann::json& summary);

}  // namespace handrig
