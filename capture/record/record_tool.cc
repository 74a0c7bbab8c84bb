#include "capture/record/record_tool.h"

#include <fmt/ranges.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <csignal>
#include <cstdlib>
#include <filesystem>

#include "capture/ground_truth_io.h"
#include "capture/record/controller.h"
#include "capture/record/node.h"
#include "capture/record/node_protocol.h"
#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"
#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "core/catalog.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

std::atomic<bool> g_stop{false};

extern "C" void OnSignal(int) { g_stop = true; }

// Ctrl-C and SIGTERM set g_stop (a stop in order) from here until RestoreSignals().
void StopOnSignals() {
  g_stop = false;
  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
}
void RestoreSignals() {
  std::signal(SIGINT, SIG_DFL);
  std::signal(SIGTERM, SIG_DFL);
}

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

// Registers a gathered multi-host folder exactly as a single-host take (one transaction with its run row).
nlohmann::json RegisterGathered(Catalog& catalog, const fs::path& dir, const std::string& session_name,
                                const GatherResult& gathered, const std::string& stage, nlohmann::json opts,
                                nlohmann::json summary) {
  if (!gathered.remote.empty())
    ThrowInput(
        "{}: {} footage file(s) stay on their nodes and are not visible here (first: {}); the folder is "
        "gathered (footage.csv says where each file is) but not registered: mount the nodes' roots here at "
        "the same paths, or run `handrig-record gather {} --gather copy`",
        dir.string(), gathered.remote.size(), gathered.remote.front(), dir.string());
  auto transaction = catalog.Begin();
  RegisterOptions reg;
  reg.session_name = session_name;
  reg.allow_partial = !gathered.recovered_hosts.empty();  // a killed node's part, as `recover` registers it
  const RegisterResult r = RegisterSessionFolder(catalog, dir, reg);
  summary["registered"] = RegisterJson(r);
  summary["gather"] = gathered.ToJson();
  catalog.AddRun({run_id_t(), stage, r.session, "", opts.dump(), summary.dump()});
  transaction.Commit();
  spdlog::info("{}: registered session {} ({} cameras, {} frames, {} images, {} holes{})", dir.string(), session_name,
               r.cameras, r.frames, r.images, r.holes,
               gathered.recovered_hosts.empty()
                   ? ""
                   : fmt::format(", recovered the part(s) of {} ({} images lost in their last segments)",
                                 fmt::join(gathered.recovered_hosts, ", "), r.lost_images));
  return summary;
}

// The options of a record run, as its runs row stores them (single-host and multi-host alike).
nlohmann::json RecordRunOptions(const std::string& config_path, const std::string& out_dir, double duration_s,
                                int64_t frames, const RigConfig& rig) {
  nlohmann::json opts = {{"config", fs::absolute(config_path).string()},
                         {"out", fs::absolute(out_dir).string()},
                         {"duration_s", duration_s},
                         {"frames", frames}};
  opts["rig"] = {{"name", rig.name},   {"sync", rig.sync},           {"fps", rig.fps},
                 {"codec", rig.codec}, {"segment_s", rig.segment_s}, {"cameras", rig.cameras.size()}};
  return opts;
}

// A multi-host take whose part on some node was stopped by anyone but its controller: exit 1, whatever was
// gathered and registered (the runs row and recording.json carry "damaged").
[[noreturn]] void ThrowDamaged(const fs::path& dir, const std::vector<std::string>& damage, bool registered) {
  ThrowInput(
      "{}: the take is DAMAGED: {}; {} (\"damaged\" in recording.json{}): its groups after that stop are "
      "holes",
      dir.string(), fmt::join(damage, "; "), registered ? "registered as damaged" : "gathered",
      registered ? " and the runs row" : "");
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
  std::string gather_mode = "copy";
  record
      ->add_option("--gather", gather_mode,
                   "Multi-host rigs: copy (fetch the footage from the nodes) or leave (footage stays on the "
                   "nodes; footage.csv says where)")
      ->check(CLI::IsMember({"copy", "leave"}));

  auto* check = app.add_subcommand("check", "Validate a rig config and open its cameras, then exit");
  check->add_option("--config", config_path, "Rig config")->required();

  NodeOptions node_options;
  std::string node_root = ".", ready_file;
  double min_free_mb = -1;
  auto* node = app.add_subcommand("node",
                                  "Serve this capture PC's cameras to a multi-host controller (runs until "
                                  "SIGINT/SIGTERM)");
  node->add_option("--listen", node_options.listen, "ADDR:PORT to listen on (port 0: any free port)")->required();
  node->add_option("--root", node_root, "Folder for this host's session parts (default: the current folder)");
  node->add_option("--name", node_options.name, "The node's name in messages (default: the host name)");
  node->add_option("--ready-file", ready_file, "Write the bound endpoint here once listening");
  node->add_option("--min-free-mb", min_free_mb, "This host's disk limit for takes (default: the rig's)");
  node->add_option("--key", node_options.key_file, "This node's CURVE secret key file (handrig-record keygen)");
  node->add_option("--authorized-keys", node_options.authorized_keys,
                   "File of the controllers' public keys this node serves, one a line (a keygen .pub file is one)");
  node->add_flag("--insecure", node_options.insecure,
                 "No keys, no encryption: any local process may control the node (a loopback --listen only)");

  std::string keygen_out, keygen_comment;
  auto* keygen = app.add_subcommand("keygen",
                                    "Make a CURVE key pair: FILE (secret, mode 0600) and FILE.pub (public, for the "
                                    "rig file or a node's --authorized-keys)");
  keygen->add_option("file", keygen_out, "The secret key file to create (never overwritten)")->required();
  keygen->add_option("--comment", keygen_comment, "Text after the public key (default: user@host)");

  std::string gather_dir;
  auto* gather = app.add_subcommand("gather",
                                    "Gather a multi-host take's parts from its nodes into its folder "
                                    "and register it (again after a node was offline)");
  gather->add_option("dir", gather_dir, "The take's folder (record --out: holds take.json)")->required();
  gather->add_option("--gather", gather_mode, "copy or leave (see record --gather)")
      ->check(CLI::IsMember({"copy", "leave"}));
  gather->add_flag("--no-register", no_register, "Gather only");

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
    if (keygen->parsed()) {
      if (keygen_comment.empty()) {
        char host[256] = {};
        gethostname(host, sizeof(host) - 1);
        const char* user = std::getenv("USER");
        keygen_comment = fmt::format("{}@{}", user ? user : "user", host);
      }
      for (char c : keygen_comment)
        if (static_cast<unsigned char>(c) < 0x20) ThrowInput("--comment: control characters are not allowed");
      const CurveKeyPair keys = MakeCurveKeyPair();
      WriteKeyPair(keygen_out, keys, SafeText(keygen_comment));
      spdlog::info("{}: secret key (mode 0600); {}.pub: public key {}", keygen_out, keygen_out, keys.public_key);
      WriteSummaryJson(common.summary_json, {{"secret_key_file", fs::absolute(keygen_out).string()},
                                             {"public_key_file", fs::absolute(keygen_out).string() + ".pub"},
                                             {"public_key", keys.public_key}});
      return 0;
    }
    if (node->parsed()) {
      node_options.root = node_root;
      node_options.ready_file = ready_file;
      if (min_free_mb >= 0) node_options.min_free_mb = min_free_mb;
      node_options.stop = &g_stop;
      StopOnSignals();
      RunNodeService(node_options);
      return 0;
    }
    if (gather->parsed()) {
      std::unique_ptr<Catalog> catalog;
      if (!no_register) catalog = need_catalog();
      GatherOptions g;
      g.mode = gather_mode;
      const GatherResult gathered = GatherTake(gather_dir, g);
      nlohmann::json summary = {{"gather", gathered.ToJson()}};
      if (catalog) {
        const std::string session = ReadManifest(gather_dir).name;
        summary = RegisterGathered(*catalog, gather_dir, session, gathered, "record.gather",
                                   {{"dir", fs::absolute(gather_dir).string()}, {"gather", gather_mode}}, summary);
      }
      WriteSummaryJson(common.summary_json, summary);
      if (!gathered.damage.empty()) ThrowDamaged(gather_dir, gathered.damage, catalog != nullptr);
      return 0;
    }
    if (check->parsed()) {
      const RigConfig rig = ReadRigConfig(config_path);
      if (rig.multi_host()) {
        const nlohmann::json nodes = CheckRigNodes(rig, "");
        for (const auto& h : rig.hosts) {
          const nlohmann::json& n = nodes[h.name];
          spdlog::info("host '{}' ({}): node '{}' handrig {}, {} cameras open, disk free {:.0f} MB, clock {}{}", h.name,
                       h.address, n.value("node", ""), n.value("version", ""), n["prepare"].value("cameras", 0),
                       n["prepare"].value("disk_free_mb", -1.0), n["clock"].value("source", ""),
                       n["clock"].value("synchronised", false) ? " (synchronised)" : " (not synchronised)");
        }
        spdlog::info("{}: {} hosts, {} cameras, sync {}, {} fps, codec {}: ok", config_path, rig.hosts.size(),
                     rig.cameras.size(), rig.sync, rig.fps, rig.codec);
        WriteSummaryJson(
            common.summary_json,
            {{"cameras", rig.cameras.size()}, {"hosts", rig.hosts.size()}, {"nodes", nodes}, {"ok", true}});
        return 0;
      }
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
      catalog->AddRun({run_id_t(), recovering ? "record.recover" : "record.replay", r.session, "", DumpJson(opts),
                       DumpJson(summary)});
      transaction.Commit();
      spdlog::info("{}: registered session {} ({} cameras, {} frames, {} images, {} holes{}{})", dir.string(),
                   catalog->GetSession(r.session).name, r.cameras, r.frames, r.images, r.holes,
                   r.lost_images ? fmt::format(", {} images lost in the last partial segments", r.lost_images) : "",
                   ground_truth ? ", ground truth" : "");
      WriteSummaryJson(common.summary_json, summary);
      return 0;
    }
    // record
    // The category is stored with every sequence of the take and written into session.toml.
    if (!category.empty()) CheckTextName(category, "--category");
    const RigConfig rig = ReadRigConfig(config_path);
    std::unique_ptr<Catalog> catalog;
    if (!no_register) catalog = need_catalog();  // before the first frame: a bad catalogue stops nothing later
    if (rig.multi_host()) {
      MultiHostOptions m;
      m.out_dir = out_dir;
      m.session_name = session_name.empty() ? DefaultSessionName(rig.name) : session_name;
      m.category = category;
      m.duration_s = duration_s;
      m.max_groups = frames;
      m.stop = &g_stop;
      StopOnSignals();
      const MultiHostResult result = RecordMultiHost(rig, m);
      RestoreSignals();
      nlohmann::json summary = result.ToJson();
      spdlog::info("take stopped ({}) after {:.1f} s; gathering ({})", result.stop_reason, result.elapsed_s,
                   gather_mode);
      GatherOptions g;
      g.mode = gather_mode;
      const GatherResult gathered = GatherTake(out_dir, g);
      spdlog::info("gathered: {} groups, {} complete, {} holes, spread across hosts median {:.0f} us / max {:.0f} us",
                   gathered.spread.groups, gathered.spread.complete, gathered.spread.holes, gathered.spread.median_us,
                   gathered.spread.max_us);
      summary["gather"] = gathered.ToJson();
      if (catalog) {
        nlohmann::json opts = RecordRunOptions(config_path, out_dir, duration_s, frames, rig);
        opts["gather"] = gather_mode;
        opts["rig"]["hosts"] = rig.hosts.size();
        summary = RegisterGathered(*catalog, out_dir, m.session_name, gathered, "record", opts, summary);
      }
      WriteSummaryJson(common.summary_json, summary);
      if (!result.damage.empty()) ThrowDamaged(out_dir, result.damage, catalog != nullptr);
      return 0;
    }
    RecordOptions options;
    options.out_dir = out_dir;
    options.session_name = session_name.empty() ? DefaultSessionName(rig.name) : session_name;
    options.category = category;
    options.duration_s = duration_s;
    options.max_groups = frames;
    options.stop = &g_stop;
    StopOnSignals();
    const RecordResult result = Record(rig, options);
    RestoreSignals();
    nlohmann::json summary = result.ToJson();
    spdlog::info("stopped ({}): {} groups, {} complete, {} holes, spread median {:.0f} us / max {:.0f} us, {:.1f} MB",
                 result.stop_reason, result.spread.groups, result.spread.complete, result.spread.holes,
                 result.spread.median_us, result.spread.max_us, result.bytes / 1e6);
    if (catalog) {
      auto transaction = catalog->Begin();
      RegisterOptions reg;
      reg.session_name = options.session_name;
      const RegisterResult r = RegisterSessionFolder(*catalog, out_dir, reg);
      const nlohmann::json opts = RecordRunOptions(config_path, out_dir, duration_s, frames, rig);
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
