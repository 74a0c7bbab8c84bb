#include "capture/record/record_tool.h"

#include <spdlog/spdlog.h>

#include <csignal>
#include <filesystem>

#include "capture/ground_truth_io.h"
#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"
#include "capture/register_session.h"
#include "core/catalog.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

std::atomic<bool> g_stop{false};

extern "C" void OnSignal(int) { g_stop = true; }

nlohmann::json RegisterJson(const RegisterResult& r) {
  return {{"session", r.session.value},  {"cameras", r.cameras}, {"frames", r.frames},
          {"images", r.images},          {"holes", r.holes},     {"dropped_lines", r.dropped_lines},
          {"lost_images", r.lost_images}};
}

std::string DefaultSessionName(const std::string& rig) {
  std::string now = NowUtc();  // 2026-12-14T17:43:50Z
  std::string stamp;
  for (char ch : now)
    if (std::isdigit(static_cast<unsigned char>(ch))) stamp += ch;
  return rig + "_" + stamp.substr(0, 8) + "_" + stamp.substr(8, 6);
}

}  // namespace

int RunRecord(int argc, char** argv) {
  CLI::App app{"handrig-record: synchronized multi-camera recording, crash recovery and replay registration"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);
  app.require_subcommand(1);

  std::string config_path, out_dir, session_name, category;
  double duration_s = 0;
  int64_t frames = 0;
  bool no_register = false;
  auto* record = app.add_subcommand("record", "Record the rig of a config into a session folder and register it");
  record->add_option("--config", config_path, "Rig config (TOML, docs/recording.md)")->required();
  record->add_option("--out", out_dir, "Session folder to create")->required();
  record->add_option("--session", session_name, "Session name (default: <rig>_<date>_<time>)");
  record->add_option("--category", category, "Motion category of the take");
  record->add_option("--duration", duration_s, "Stop after this many seconds");
  record->add_option("--frames", frames, "Stop after this many frame groups");
  record->add_flag("--no-register", no_register, "Do not register the recording in the catalogue");

  auto* check = app.add_subcommand("check", "Validate a rig config and open its cameras, then exit");
  check->add_option("--config", config_path, "Rig config")->required();

  std::string recover_dir;
  auto* recover = app.add_subcommand("recover",
                                     "Register what a crashed recording wrote (all but the last partial "
                                     "segment is sound)");
  recover->add_option("dir", recover_dir, "Session folder")->required();
  recover->add_option("--session", session_name, "Session name (default: the manifest's)");

  std::string replay_dir, replay_session;
  auto* replay = app.add_subcommand("replay", "Register recorded or synthetic footage for offline processing");
  replay->add_option("--input", replay_dir, "Session folder (as handrig-import --input)");
  replay->add_option("--name", session_name, "Session name in the catalogue (default: the manifest's)");
  replay->add_option("--session", replay_session,
                     "With --input: the session name in the catalogue (as in the other stages). Without: the "
                     "session folder (deprecated: use --input)");

  return RunStage(app, argc, argv, common, [&]() -> int {
    auto need_catalog = [&] {
      if (common.catalog.empty()) ThrowInput("--catalog: required for this command");
      return std::make_unique<Catalog>(common.catalog, OpenMode::kCreate);
    };
    if (check->parsed()) {
      const RigConfig rig = ReadRigConfig(config_path);
      for (const auto& cam : rig.cameras) OpenSource(cam);  // opens and configures; closes at once
      spdlog::info("{}: {} cameras, sync {}, {} fps, codec {}: ok", config_path, rig.cameras.size(), rig.sync, rig.fps,
                   rig.codec);
      WriteSummaryJson(common.summary_json, {{"cameras", rig.cameras.size()}, {"ok", true}});
      return 0;
    }
    if (replay->parsed()) {
      // --session names a catalogue session in every other stage; here it used to be the folder.
      if (replay_dir.empty() && replay_session.empty())
        ThrowInput("replay: --input DIR (the session folder) is required");
      if (replay_dir.empty()) {
        spdlog::warn(
            "replay --session DIR is deprecated: give the folder with --input DIR (--session will name the "
            "catalogue session, as in the other stages)");
        replay_dir = replay_session;
      } else if (!replay_session.empty()) {
        if (!session_name.empty() && session_name != replay_session)
          ThrowInput("replay: --session '{}' and --name '{}' name two sessions", replay_session, session_name);
        session_name = replay_session;
      }
    }
    if (recover->parsed() || replay->parsed()) {
      const bool recovering = recover->parsed();
      const fs::path dir = recovering ? recover_dir : replay_dir;
      auto catalog = need_catalog();
      RegisterOptions options;
      options.session_name = session_name;
      options.allow_partial = recovering;
      auto transaction = catalog->Begin();
      const RegisterResult r = RegisterSessionFolder(*catalog, dir, options);
      bool ground_truth = false;
      if (!recovering && HasGroundTruth(dir)) {
        RegisterGroundTruth(*catalog, r.session, dir);
        ground_truth = true;
      }
      nlohmann::json summary = RegisterJson(r);
      summary["ground_truth"] = ground_truth;
      nlohmann::json opts = {{"dir", fs::absolute(dir).string()}, {"session", session_name}};
      catalog->AddRun(
          {run_id_t(), recovering ? "record.recover" : "record.replay", r.session, "", DumpJson(opts), DumpJson(summary)});
      transaction.Commit();
      spdlog::info("{}: registered session {} ({} cameras, {} frames, {} images, {} holes{}{})", dir.string(),
                   catalog->GetSession(r.session).name, r.cameras, r.frames, r.images, r.holes,
                   r.lost_images ? fmt::format(", {} images lost in the last partial segments", r.lost_images) : "",
                   ground_truth ? ", ground truth" : "");
      WriteSummaryJson(common.summary_json, summary);
      return 0;
    }
    // record
    const RigConfig rig = ReadRigConfig(config_path);
    std::unique_ptr<Catalog> catalog;
    if (!no_register) catalog = need_catalog();  // before the first frame: a bad catalogue stops nothing later
    RecordOptions options;
    options.out_dir = out_dir;
    options.session_name = session_name.empty() ? DefaultSessionName(rig.name) : session_name;
    options.category = category;
    options.duration_s = duration_s;
    options.max_groups = frames;
    options.stop = &g_stop;
    g_stop = false;
    std::signal(SIGINT, OnSignal);
    std::signal(SIGTERM, OnSignal);
    const RecordResult result = Record(rig, options);
    std::signal(SIGINT, SIG_DFL);
    std::signal(SIGTERM, SIG_DFL);
    nlohmann::json summary = result.ToJson();
    spdlog::info("stopped ({}): {} groups, {} complete, {} holes, spread median {:.0f} us / max {:.0f} us, {:.1f} MB",
                 result.stop_reason, result.spread.groups, result.spread.complete, result.spread.holes,
                 result.spread.median_us, result.spread.max_us, result.bytes / 1e6);
    if (catalog) {
      auto transaction = catalog->Begin();
      RegisterOptions reg;
      reg.session_name = options.session_name;
      const RegisterResult r = RegisterSessionFolder(*catalog, out_dir, reg);
      nlohmann::json opts = {{"config", fs::absolute(config_path).string()},
                             {"out", fs::absolute(out_dir).string()},
                             {"duration_s", duration_s},
                             {"frames", frames}};
      opts["rig"] = {{"name", rig.name},   {"sync", rig.sync},           {"fps", rig.fps},
                     {"codec", rig.codec}, {"segment_s", rig.segment_s}, {"cameras", rig.cameras.size()}};
      summary["registered"] = RegisterJson(r);
      catalog->AddRun({run_id_t(), "record", r.session, "", DumpJson(opts), DumpJson(summary)});
      transaction.Commit();
    }
    WriteSummaryJson(common.summary_json, summary);
    if (!result.error.empty()) ThrowInput("{}", result.error);  // what was written is registered; exit 1
    return 0;
  });
}

}  // namespace handrig
