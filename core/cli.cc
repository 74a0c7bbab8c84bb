#include "core/cli.h"

#include <spdlog/spdlog.h>

#include <cstdlib>
#include <fstream>

#include "core/error.h"
#include "core/log.h"
#include "core/paths.h"
#include "core/safe_text.h"

namespace handrig {

void AddCommonOptions(CLI::App& app, CommonOptions* options, bool catalog_required) {
  // Subcommands created after this accept the common options anywhere on the line.
  app.fallthrough();
  auto* opt = app.add_option("--catalog", options->catalog,
                             "The dataset catalogue: an SQLite file, or a team's shared PostgreSQL database as "
                             "postgresql://user@host:port/db (docs/team.md)")
                  ->envname("HANDRIG_CATALOG");
  if (catalog_required) opt->required();
  app.add_option("--summary-json", options->summary_json, "Write this run's figures as JSON to PATH");
  app.add_option("--log-level", options->log_level, "trace, debug, info, warn, error or off")
      ->capture_default_str();
  // The catalogue's open reads the switch from the environment (core/catalog_storage.h), so one switch reaches
  // every open of this process and of the stages it starts.
  app.add_flag_callback(
      "--allow-network-fs", [] { setenv("HANDRIG_ALLOW_NETWORK_FS", "1", 1); },
      "Write a SQLite catalogue on a network file system (NFS, SMB/CIFS, sshfs) anyway, as "
      "HANDRIG_ALLOW_NETWORK_FS=1 does: safe only while one machine at a time uses it");
}

int RunStage(CLI::App& app, int argc, char** argv, const CommonOptions& common, const std::function<int()>& body) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return 1;
  }
  try {
    SetLogLevel(common.log_level);
    // The summary's path is checked before any work: a run must not commit and then fail on its last line.
    if (!common.summary_json.empty()) ExpectWritableOutputFile(common.summary_json, "--summary-json");
    return body();
  } catch (const InputError& e) {
    spdlog::error("{}", SafeText(e.what()));
    return 1;
  } catch (const Bug& e) {
    spdlog::critical("bug: {}", SafeText(e.what()));
    return 2;
  } catch (const std::exception& e) {
    spdlog::critical("unexpected error (a bug): {}", SafeText(e.what()));
    return 2;
  }
}

void WriteSummaryJson(const std::string& path, const nlohmann::json& summary) {
  if (path.empty()) return;
  // Every stage writes its summary last, after its results are committed: a failure here (the path was checked
  // before the run; the disk may have filled since) must not read as a failed run.
  try {
    ExpectOutputFile(path, "--summary-json");
    WriteFileAtomic(path, DumpJson(summary, 2) + "\n", "--summary-json");
  } catch (const InputError& e) {
    ThrowInput("{}; the run itself finished and what it stored is committed, only the summary is missing",
               e.what());
  }
}

}  // namespace handrig
