// The controller of a multi-host rig (`handrig-record check|record --config RIG.toml` with [[hosts]], and
// `handrig-record gather DIR`): validates every node before the first frame, arms them, starts them together,
// measures each node's clock offset, shows one status line per host, stops them, and gathers the parts into
// one session folder that registers like a single-host take. docs/recording.md, "Several capture PCs".
#pragma once

#include <atomic>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"

namespace handrig {

// One host's line of the live status.
struct HostStatus {
  std::string host;
  std::string address;
  std::string state = "unknown";  // idle, arming, armed, recording, stopped, failed (the node's word)
  bool lost = false;              // no answer for MultiHostOptions::lost_after_s
  double silent_s = 0;            // since its last answer
  int cameras = 0;
  int cameras_stopped = 0;
  double fps = 0;     // stored frames per second, all its cameras
  int64_t drops = 0;  // queue drops + skipped groups + write drops
  int64_t groups = 0;
  double queue_percent = 0;  // its fullest camera queue
  double disk_free_mb = -1;
  bool clock_known = false;
  double offset_ms = 0;  // node clock - controller clock (min-RTT round trip of the last seconds)
  double rtt_ms = 0;
  std::string Line() const;
};
// The rig's total line (cameras, lost cameras, fps, drops, fullest queue, least disk, largest |offset|).
std::string RigTotalLine(const std::vector<HostStatus>& hosts);

struct MultiHostOptions {
  std::filesystem::path out_dir;  // the session folder the parts are gathered into (take.json, clock.csv)
  std::string session_name;       // required
  std::string category;
  double duration_s = 0;                    // software sync: becomes round(duration x fps) groups on every node
  int64_t max_groups = 0;                   // --frames
  const std::atomic<bool>* stop = nullptr;  // Ctrl-C
  double status_interval_s = 1.0;
  std::function<void(const std::vector<HostStatus>&)> on_status;  // default: log one line per host + total
  int answer_timeout_ms = 2000;  // hello, prepare: a node silent this long is unreachable
  double lost_after_s = 1.0;     // during the take: a node silent this long is marked lost
  double start_delay_s = 0.5;    // the common start is this far after the last node armed
  void Check() const;
};

struct HostTakeResult {
  std::string host;
  std::string state;  // the node's last word: stopped, failed, or "lost" when it never answered again
  std::string stop_cause;
  std::string stopped_by;  // who stopped the node's part: controller, heartbeat, signal; empty: its own reason
  std::string error;
  std::vector<std::pair<double, double>> lost;  // [from, to) seconds since the start without answers
  nlohmann::json result;                        // the node's RecordResult (when it answered at the end)
};

struct MultiHostResult {
  std::string stop_reason;  // duration, frames, signal, "host NAME: REASON" (a node failed), all lost
  double elapsed_s = 0;
  int64_t start_at_ns = 0;  // the common start on the controller's clock
  std::vector<HostTakeResult> hosts;
  std::vector<HostStatus> final_status;
  // Why the take is damaged: a node's part stopped by anyone but this controller (a signal on the node, its
  // heartbeat timeout). Empty: a sound take.
  std::vector<std::string> damage;
  double controller_cpu_s = 0;  // this process's CPU time during the take (user + system)
  nlohmann::json ToJson() const;
};

// Validates the whole rig against its nodes before anything starts: every node answers, speaks this protocol
// and handrig version and config schema, opens its cameras, has the disk free and no part of `session` yet.
// InputError lists every failure, each naming the host (and the camera). Returns the nodes' hello answers.
// open_cameras = false (record): the cameras are opened by the arming that follows at once, before the start
// (a GigE Vision camera closed a moment ago may refuse a new controller for its heartbeat timeout).
nlohmann::json CheckRigNodes(const RigConfig& rig, const std::string& session, int answer_timeout_ms = 2000,
                             bool open_cameras = true);

// Records one take on every node (after CheckRigNodes): writes take.json and clock.csv into out_dir, arms all,
// starts them together, polls them, stops. The parts stay on the nodes: GatherTake collects them.
MultiHostResult RecordMultiHost(const RigConfig& rig, const MultiHostOptions& options);

struct GatherOptions {
  std::string mode = "copy";  // copy: footage fetched; leave: footage stays on the nodes (linked where visible)
  int answer_timeout_ms = 2000;
  void Check() const;
};

struct GatherResult {
  std::vector<std::string> recovered_hosts;  // parts without recording.json (node killed): register as recover
  int64_t files = 0;
  int64_t bytes_fetched = 0;
  int64_t files_linked = 0;         // leave: footage linked where the node's root is visible here
  std::vector<std::string> remote;  // leave: footage only on its node (the folder cannot be registered here)
  GroupSpread spread;               // merged groups, host timestamps on the controller's clock
  std::vector<std::string> damage;  // the take's damage (MultiHostResult::damage, from take.json)
  nlohmann::json ToJson() const;
};

// Gathers every node's part of the take in `take_dir` (written by RecordMultiHost) into that folder: sidecars,
// recording.json and footage per GatherOptions::mode, merged groups.csv, recording.json and session.toml (the
// last file written: a folder without it was never gathered whole). Idempotent; files already here are kept.
// InputError names the host that does not answer (nothing is written then).
GatherResult GatherTake(const std::filesystem::path& take_dir, const GatherOptions& options);

}  // namespace handrig
