#include "capture/record/controller.h"

#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <thread>

#include "capture/record/node_protocol.h"
#include "capture/session_layout.h"
#include "core/catalog.h"
#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

void MultiHostOptions::Check() const {
  if (out_dir.empty()) ThrowInput("out: the session folder is required");
  if (session_name.empty()) ThrowInput("session: a multi-host take needs its session name");
  CheckName(session_name, "session");
  if (!(duration_s >= 0)) ThrowInput("duration: {} must be non-negative", duration_s);
  if (max_groups < 0) ThrowInput("frames: {} must be non-negative", max_groups);
  if (!(status_interval_s > 0)) ThrowInput("status_interval_s: {} must be positive", status_interval_s);
  if (answer_timeout_ms < 10) ThrowInput("answer_timeout_ms: {} must be at least 10", answer_timeout_ms);
  if (!(lost_after_s > 0)) ThrowInput("lost_after_s: {} must be positive", lost_after_s);
  if (!(start_delay_s >= 0)) ThrowInput("start_delay_s: {} must be non-negative", start_delay_s);
}

void GatherOptions::Check() const {
  if (mode != "copy" && mode != "leave") ThrowInput("--gather: '{}' is not copy or leave", mode);
  if (answer_timeout_ms < 10) ThrowInput("answer_timeout_ms: {} must be at least 10", answer_timeout_ms);
}

std::string HostStatus::Line() const {
  if (lost)
    return fmt::format("{:<10} {} | LOST: no answer for {:.1f} s | {} camera(s) lost", host, address, silent_s,
                       cameras);
  return fmt::format(
      "{:<10} {} | {:<9} | {} cameras{} | {:6.1f} fps | drops {} | queue {:.0f}% | disk free {:.0f} MB | "
      "clock {}",
      host, address, state, cameras, cameras_stopped ? fmt::format(" ({} stopped)", cameras_stopped) : "", fps, drops,
      queue_percent, disk_free_mb,
      clock_known ? fmt::format("{:+.3f} ms (rtt {:.3f} ms)", offset_ms, rtt_ms) : "unknown");
}

std::string RigTotalLine(const std::vector<HostStatus>& hosts) {
  int cameras = 0, lost = 0, stopped = 0;
  double fps = 0, queue = 0, disk = -1, offset = 0;
  int64_t drops = 0;
  for (const auto& h : hosts) {
    cameras += h.cameras;
    if (h.lost) {
      lost += h.cameras;
      continue;
    }
    stopped += h.cameras_stopped;
    fps += h.fps;
    drops += h.drops;
    queue = std::max(queue, h.queue_percent);
    if (h.disk_free_mb >= 0) disk = disk < 0 ? h.disk_free_mb : std::min(disk, h.disk_free_mb);
    if (h.clock_known) offset = std::max(offset, std::abs(h.offset_ms));
  }
  return fmt::format(
      "{:<10} {} hosts | {} cameras{}{} | {:.1f} fps | drops {} | queue {:.0f}% | least disk free {:.0f} MB "
      "| largest clock offset {:.3f} ms",
      "total", hosts.size(), cameras, lost ? fmt::format(", {} lost", lost) : "",
      stopped ? fmt::format(", {} stopped", stopped) : "", fps, drops, queue, disk, offset);
}

nlohmann::json MultiHostResult::ToJson() const {
  nlohmann::json hs = nlohmann::json::array();
  for (const auto& h : hosts) {
    nlohmann::json lost_j = nlohmann::json::array();
    for (const auto& [a, b] : h.lost) lost_j.push_back({a, b});
    hs.push_back({{"host", h.host},
                  {"state", h.state},
                  {"stop_cause", h.stop_cause},
                  {"stopped_by", h.stopped_by},
                  {"error", h.error},
                  {"lost", lost_j},
                  {"result", h.result}});
  }
  return {{"stop_reason", stop_reason},
          {"damaged", damage},
          {"elapsed_s", elapsed_s},
          {"start_at_ns", start_at_ns},
          {"controller_cpu_s", controller_cpu_s},
          {"hosts", hs}};
}

nlohmann::json GatherResult::ToJson() const {
  return {{"recovered_hosts", recovered_hosts},
          {"files", files},
          {"bytes_fetched", bytes_fetched},
          {"files_linked", files_linked},
          {"remote_files", remote.size()},
          {"groups", spread.groups},
          {"complete_groups", spread.complete},
          {"holes", spread.holes},
          {"damaged", damage},
          {"spread_us", {{"median", spread.median_us}, {"p99", spread.p99_us}, {"max", spread.max_us}}}};
}

namespace {

// One token per controller process (`record` checks the rig and records it as the same controller), with the
// rig's controller key (none: an insecure loopback rig).
ControllerCredentials Credentials(const RigConfig& rig) {
  static const ControllerCredentials base = NewControllerCredentials(std::nullopt);
  ControllerCredentials c = base;
  if (!rig.controller_key.empty()) {
    try {
      c.key = ReadSecretKeyFile(rig.controller_key);
    } catch (const InputError& e) {
      ThrowInput("security.controller_key: {}", e.what());
    }
  }
  return c;
}

std::unique_ptr<NodeClient> Connect(zmq::context_t& context, const ControllerCredentials& credentials,
                                    const HostSettings& h) {
  return std::make_unique<NodeClient>(context, TcpEndpoint(h.address), credentials, h.public_key);
}

std::string Peer(const HostSettings& h) { return fmt::format("host '{}' ({})", h.name, h.address); }

double ProcessCpuS() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_utime.tv_usec * 1e-6 + u.ru_stime.tv_sec + u.ru_stime.tv_usec * 1e-6;
}

nlohmann::json ReadJsonFile(const fs::path& path) {
  std::ifstream in(path);
  if (!in) ThrowInput("{}: cannot read", path.string());
  try {
    nlohmann::json j = nlohmann::json::parse(in);
    if (!j.is_object()) ThrowInput("{}: a JSON {}, not an object", path.string(), j.type_name());
    return j;
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: not valid JSON: {}", path.string(), e.what());
  }
}

// A request that must be answered `ok`; InputError names the host otherwise.
nlohmann::json Ask(NodeClient& client, const HostSettings& host, nlohmann::json request, int timeout_ms) {
  const std::string type = request.value("type", "");
  const auto reply = client.Call(std::move(request), timeout_ms, Peer(host));
  if (!reply) ThrowInput("{}: no answer to '{}' within {:.1f} s", Peer(host), type, timeout_ms / 1000.0);
  if (!reply->body.value("ok", false))
    ThrowInput("{}: {}", Peer(host), reply->body.value("error", std::string("refused")));
  return reply->body;
}

// Hello: protocol (checked by the client), handrig version and config schema. Problems are appended.
bool Hello(NodeClient& client, const HostSettings& host, int timeout_ms, std::vector<std::string>* problems,
           nlohmann::json* answer) {
  std::optional<NodeReply> reply;
  try {
    reply = client.Call(NodeMessage("hello"), timeout_ms, Peer(host));
  } catch (const InputError& e) {
    problems->push_back(e.what());
    return false;
  }
  if (!reply) {
    const std::string why = client.HandshakeProblem();
    problems->push_back(why.empty() ? fmt::format("{}: does not answer (no node listening there within {:.1f} s?)",
                                                  Peer(host), timeout_ms / 1000.0)
                                    : fmt::format("{}: {}", Peer(host), why));
    return false;
  }
  const nlohmann::json& b = reply->body;
  if (!b.value("ok", false)) {
    problems->push_back(fmt::format("{}: {}", Peer(host), b.value("error", std::string("refused"))));
    return false;
  }
  if (b.value("version", std::string()) != HandrigVersion()) {
    problems->push_back(fmt::format("{}: runs handrig {}, this controller {}: install the same version on every host",
                                    Peer(host), b.value("version", std::string("?")), HandrigVersion()));
    return false;
  }
  if (b.value("schema", -1) != kRigConfigSchema) {
    problems->push_back(fmt::format("{}: reads rig config schema {}, this controller {}", Peer(host),
                                    b.value("schema", -1), kRigConfigSchema));
    return false;
  }
  if (answer) *answer = b;
  return true;
}

nlohmann::json PartRequest(const std::string& type, const RigConfig& rig, const HostSettings& host,
                           const std::string& session) {
  nlohmann::json r = NodeMessage(type);
  r["rig"] = RigToJson(HostRig(rig, host.name));
  r["session"] = session;
  r["host"] = host.name;
  return r;
}

[[noreturn]] void ThrowProblems(const std::string& what, const std::vector<std::string>& problems) {
  std::string text = what + ":";
  for (const auto& p : problems) text += "\n  " + p;
  throw InputError(text);
}

// One node during a take: a command connection (arm, start, stop) and a poller (status every 250 ms: the
// heartbeat, the live status and the clock round trips).
struct HostLink {
  HostSettings settings;
  int cameras = 0;
  std::unique_ptr<NodeClient> command;
  std::unique_ptr<NodeClient> poll;
  std::thread poller;
  std::mutex mutex;  // guards what follows
  HostStatus status;
  ClockFilter clock;
  Clock::time_point last_answer = Clock::now();
  nlohmann::json last = nlohmann::json::object();  // the last status answer (an object: value() throws on null)
  bool lost = false;
  double lost_since = 0;
  std::vector<std::pair<double, double>> lost_intervals;
};

}  // namespace

nlohmann::json CheckRigNodes(const RigConfig& rig, const std::string& session, int answer_timeout_ms,
                             bool open_cameras) {
  rig.Check();
  if (!rig.multi_host()) ThrowInput("rig '{}': no [[hosts]]: a single-host rig needs no nodes", rig.name);
  zmq::context_t context;
  const ControllerCredentials credentials = Credentials(rig);
  std::vector<std::string> problems;
  nlohmann::json hellos = nlohmann::json::object();
  std::vector<std::unique_ptr<NodeClient>> clients;
  for (const auto& h : rig.hosts) {
    auto client = Connect(context, credentials, h);
    nlohmann::json answer;
    if (!Hello(*client, h, answer_timeout_ms, &problems, &answer)) {
      clients.push_back(nullptr);
      continue;
    }
    hellos[h.name] = answer;
    bool any = false;
    for (const auto& c : rig.cameras) any = any || c.host == h.name;
    if (!any) problems.push_back(fmt::format("{}: no camera of the config names this host", Peer(h)));
    clients.push_back(std::move(client));
  }
  // Cameras: every node opens its own (in parallel, as a real rig's nodes would).
  std::vector<nlohmann::json> answers(rig.hosts.size());
  std::vector<std::string> errors(rig.hosts.size());
  std::vector<std::thread> threads;
  for (size_t i = 0; i < rig.hosts.size(); ++i) {
    if (!clients[i]) continue;
    threads.emplace_back([&, i] {
      nlohmann::json prepare = PartRequest("prepare", rig, rig.hosts[i], session);
      prepare["open_cameras"] = open_cameras;
      std::optional<NodeReply> reply;
      try {
        reply = clients[i]->Call(prepare, std::max(answer_timeout_ms, 30000), Peer(rig.hosts[i]));
      } catch (const InputError& e) {
        errors[i] = e.what();
        return;
      }
      if (!reply) {
        errors[i] = fmt::format("{}: no answer while opening its cameras", Peer(rig.hosts[i]));
        return;
      }
      answers[i] = reply->body;
    });
  }
  for (auto& t : threads) t.join();
  for (size_t i = 0; i < rig.hosts.size(); ++i) {
    if (!clients[i]) continue;
    const HostSettings& h = rig.hosts[i];
    if (!errors[i].empty()) {
      problems.push_back(errors[i]);
      continue;
    }
    const nlohmann::json& a = answers[i];
    if (a.contains("error")) problems.push_back(fmt::format("{}: {}", Peer(h), a["error"].get<std::string>()));
    for (const auto& p : a.value("problems", nlohmann::json::array())) {
      const std::string camera = p.value("camera", "");
      problems.push_back(camera.empty() ? fmt::format("{}: {}", Peer(h), p.value("error", ""))
                                        : fmt::format("{}: camera '{}': {} (is the camera on this host?)", Peer(h),
                                                      camera, p.value("error", "")));
    }
    if (session.empty() || !problems.empty()) clients[i]->Call(NodeMessage("bye"), 500, Peer(h));
  }
  if (!problems.empty()) ThrowProblems(fmt::format("rig '{}': not ready, nothing started", rig.name), problems);
  for (size_t i = 0; i < rig.hosts.size(); ++i) hellos[rig.hosts[i].name]["prepare"] = answers[i];
  return hellos;
}

MultiHostResult RecordMultiHost(const RigConfig& rig, const MultiHostOptions& options) {
  options.Check();
  rig.Check();
  if (!rig.multi_host()) ThrowInput("rig '{}': no [[hosts]]", rig.name);
  const fs::path dir = options.out_dir;
  if (fs::exists(dir) && !(fs::is_directory(dir) && fs::is_empty(dir)))
    ThrowInput("{}: the session folder exists and is not empty", dir.string());
  const nlohmann::json hellos = CheckRigNodes(rig, options.session_name, options.answer_timeout_ms, false);

  zmq::context_t context;
  const ControllerCredentials credentials = Credentials(rig);
  std::vector<std::unique_ptr<HostLink>> links;
  for (const auto& h : rig.hosts) {
    auto link = std::make_unique<HostLink>();
    link->settings = h;
    for (const auto& c : rig.cameras) link->cameras += c.host == h.name;
    link->command = Connect(context, credentials, h);
    link->poll = Connect(context, credentials, h);
    link->status.host = h.name;
    link->status.address = h.address;
    link->status.cameras = link->cameras;
    std::vector<std::string> problems;
    if (!Hello(*link->command, h, options.answer_timeout_ms, &problems, nullptr))
      ThrowProblems("rig not ready", problems);
    links.push_back(std::move(link));
  }
  // Groups: software sync fires exactly this many triggers on every node.
  int64_t frames = options.max_groups;
  if (rig.sync == "software" && options.duration_s > 0) {
    const int64_t by_duration = std::max<int64_t>(1, std::llround(options.duration_s * rig.fps));
    frames = frames > 0 ? std::min(frames, by_duration) : by_duration;
  }
  fs::create_directories(dir);
  nlohmann::json take = {{"protocol", kNodeProtocol},
                         {"handrig", HandrigVersion()},
                         {"controller", credentials.name},
                         {"controller_key", credentials.key ? credentials.key->public_key : ""},
                         {"session", options.session_name},
                         {"category", options.category},
                         {"rig", RigToJson(rig)},
                         {"frames", frames},
                         {"duration_s", options.duration_s},
                         {"created_at", NowUtc()},
                         {"state", "arming"},
                         {"nodes", hellos}};
  WriteJsonFileAtomic(dir / "take.json", take);
  std::ofstream clock_csv(dir / "clock.csv");
  clock_csv << "host,t_ns,offset_ns,rtt_ns\n" << std::flush;

  const double cpu_before = ProcessCpuS();
  const auto t_start = Clock::now();
  std::atomic<bool> polling{true};
  auto since_start = [&] { return std::chrono::duration<double>(Clock::now() - t_start).count(); };
  for (auto& lp : links) {
    HostLink* l = lp.get();
    l->poller = std::thread([&, l] {
      auto next = Clock::now();
      while (polling) {
        next += std::chrono::milliseconds(250);
        const int64_t t0 = HostNowNs();
        std::optional<NodeReply> reply;
        try {
          reply = l->poll->Call(NodeMessage("status"), 240, Peer(l->settings));
        } catch (const InputError& e) {
          spdlog::error("{}", e.what());
        }
        const int64_t t3 = HostNowNs();
        {
          std::lock_guard lock(l->mutex);
          const auto now = Clock::now();
          if (reply && reply->body.value("ok", false)) {
            if (l->lost) {
              l->lost = false;
              l->lost_intervals.push_back({l->lost_since, since_start()});
              spdlog::warn("{} answers again after {:.1f} s", Peer(l->settings),
                           std::chrono::duration<double>(now - l->last_answer).count());
            }
            l->last_answer = now;
            l->last = reply->body;
            ClockSample s{t0, reply->body.value("t1", int64_t{0}), reply->body.value("t2", int64_t{0}), t3};
            if (s.t1 > 0 && s.t2 > 0) l->clock.Add(s);
          } else {
            const double silent = std::chrono::duration<double>(now - l->last_answer).count();
            if (!l->lost && silent >= options.lost_after_s) {
              l->lost = true;
              l->lost_since = std::max(0.0, since_start() - silent);
              spdlog::error("{}: LOST (no answer for {:.1f} s): its {} camera(s) are marked lost; the others go on",
                            Peer(l->settings), silent, l->cameras);
            }
          }
        }
        std::this_thread::sleep_until(next);
      }
    });
  }
  auto snapshot = [&](HostLink& l) {
    std::lock_guard lock(l.mutex);
    HostStatus s = l.status;
    const nlohmann::json& b = l.last;
    s.lost = l.lost;
    s.silent_s = std::chrono::duration<double>(Clock::now() - l.last_answer).count();
    s.state = b.value("state", std::string("unknown"));
    s.cameras_stopped = b.value("cameras_stopped", 0);
    s.fps = b.value("fps", 0.0);
    s.drops = b.value("drops", int64_t{0});
    s.groups = b.value("groups", int64_t{0});
    s.queue_percent = b.value("queue_percent", 0.0);
    s.disk_free_mb = b.value("disk_free_mb", -1.0);
    if (!l.clock.empty()) {
      const ClockSample best = l.clock.best();
      s.clock_known = true;
      s.offset_ms = best.offset_ns() * 1e-6;
      s.rtt_ms = best.rtt_ns() * 1e-6;
    }
    return s;
  };
  auto stop_all = [&](const std::string& reason) {
    for (auto& l : links) {
      nlohmann::json m = NodeMessage("stop");
      m["reason"] = reason;
      l->command->Call(m, 500, Peer(l->settings));
    }
  };
  MultiHostResult result;
  auto finish_polling = [&] {
    polling = false;
    for (auto& l : links)
      if (l->poller.joinable()) l->poller.join();
  };

  // Arm every node, then wait until all are armed (cameras opened and started: in trigger modes they wait for
  // the first trigger or pulse).
  try {
    std::vector<std::string> problems;
    for (auto& l : links) {
      nlohmann::json arm = PartRequest("arm", rig, l->settings, options.session_name);
      arm["category"] = options.category;
      arm["frames"] = frames;
      arm["duration_s"] = rig.sync == "software" ? 0.0 : options.duration_s;
      try {
        Ask(*l->command, l->settings, arm, options.answer_timeout_ms);
      } catch (const InputError& e) {
        problems.push_back(e.what());
      }
    }
    const auto armed_deadline = Clock::now() + std::chrono::seconds(30);
    while (problems.empty()) {
      bool all = true;
      for (auto& l : links) {
        const HostStatus s = snapshot(*l);
        if (s.state == "failed") {
          std::lock_guard lock(l->mutex);
          // The camera is blamed only when the node's error names one (a root or a disk is not a camera).
          const std::string error = JsonString(l->last, "error", std::string());
          problems.push_back(
              fmt::format("{}: {}{}", Peer(l->settings), error,
                          error.find("camera '") != std::string::npos ? " (is the camera on this host?)" : ""));
        }
        all = all && s.state == "armed" && s.clock_known;
      }
      if (all || !problems.empty()) break;
      if (Clock::now() > armed_deadline) {
        for (auto& l : links)
          if (snapshot(*l).state != "armed")
            problems.push_back(fmt::format("{}: not armed within 30 s", Peer(l->settings)));
        break;
      }
      if (options.stop && options.stop->load()) {
        problems.push_back("stopped (signal) before the start");
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    if (!problems.empty()) {
      stop_all("arming failed");
      // The armed nodes stop before the start and remove their empty parts; wait for them, so that nothing of
      // the take is left anywhere when this returns.
      const auto deadline = Clock::now() + std::chrono::seconds(10);
      while (Clock::now() < deadline) {
        bool all = true;
        for (auto& l : links) {
          const HostStatus st = snapshot(*l);
          all = all && (st.lost || st.state == "stopped" || st.state == "failed" || st.state == "idle");
        }
        if (all) break;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
      ThrowProblems(fmt::format("rig '{}': arming failed, nothing recorded", rig.name), problems);
    }
  } catch (...) {
    finish_polling();
    clock_csv.close();
    std::error_code ec;
    fs::remove_all(dir, ec);  // take.json and clock.csv of a take that never started
    throw;
  }

  // The common start, on each node's clock: controller time + that node's offset.
  result.start_at_ns = HostNowNs() + static_cast<int64_t>(options.start_delay_s * 1e9);
  for (auto& l : links) {
    nlohmann::json start = NodeMessage("start");
    int64_t offset = 0;
    {
      std::lock_guard lock(l->mutex);
      offset = l->clock.best().offset_ns();
    }
    start["start_at_ns"] = result.start_at_ns + offset;
    Ask(*l->command, l->settings, start, options.answer_timeout_ms);
  }
  take["state"] = "recording";
  take["start_at_ns"] = result.start_at_ns;
  WriteJsonFileAtomic(dir / "take.json", take);
  spdlog::info("rig '{}': {} hosts armed; {} start at {} (controller clock)", rig.name, links.size(), rig.sync,
               result.start_at_ns);
  if (rig.sync == "hardware") spdlog::info("hardware sync: every camera is armed; the pulse train may start");

  // The take: status every interval, stop conditions every 50 ms.
  auto last_status = Clock::now();
  const auto start_steady = Clock::now() + std::chrono::nanoseconds(static_cast<int64_t>(options.start_delay_s * 1e9));
  bool stop_sent = false;
  auto request_stop = [&](const std::string& reason) {
    if (result.stop_reason.empty()) result.stop_reason = reason;
    if (!stop_sent) {
      spdlog::info("stopping the take ({})", reason);
      stop_all(reason);
      stop_sent = true;
    }
  };
  Clock::time_point all_done_since{};
  bool all_done_seen = false;
  std::set<std::string> damaged_hosts;
  while (true) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    const double elapsed = std::chrono::duration<double>(Clock::now() - start_steady).count();
    if (options.stop && options.stop->load()) request_stop("signal");
    if (rig.sync != "software" && options.duration_s > 0 && elapsed >= options.duration_s) request_stop("duration");
    std::vector<HostStatus> statuses;
    for (auto& l : links) statuses.push_back(snapshot(*l));
    bool all_done = true, any_alive = false;
    for (size_t i = 0; i < links.size(); ++i) {
      const HostStatus& s = statuses[i];
      const bool done = s.state == "stopped" || s.state == "failed";
      if (!s.lost) any_alive = true;
      if (done && !s.lost) {
        std::string reason, by, cause;
        {
          std::lock_guard lock(links[i]->mutex);
          const nlohmann::json& b = links[i]->last;
          // A node whose recorder threw has no result (null): its error says why.
          reason = b.contains("result") && b["result"].is_object()
                       ? JsonString(b["result"], "stop_reason", std::string())
                       : std::string();
          if (s.state == "failed") reason = JsonString(b, "error", std::string("failed"));
          by = JsonString(b, "stopped_by", std::string());
          cause = JsonString(b, "stop_cause", std::string());
        }
        if (by == "signal" || by == "heartbeat") {
          // Stopped on the node, not by this controller: its part ends early, the take is damaged.
          if (!damaged_hosts.count(s.host)) {
            damaged_hosts.insert(s.host);
            result.damage.push_back(
                fmt::format("host '{}': its part was stopped on the node ({}) at {:.1f} s, not "
                            "by this controller",
                            s.host, cause, elapsed));
            spdlog::error("{}: the take is damaged", result.damage.back());
          }
          request_stop(fmt::format("host {}: stopped on the node ({})", s.host, by));
        } else if (by != "controller" && reason != "frames" && reason != "duration") {
          // A node that stopped on its own (disk, write error, every camera gone) stops the take.
          request_stop(fmt::format("host {}: {}", s.host, reason));
        }
      }
      all_done = all_done && (done || s.lost);
    }
    if (!any_alive && !stop_sent) request_stop("all hosts lost");
    if (all_done) {
      if (!all_done_seen) all_done_since = Clock::now();
      all_done_seen = true;
      // A lost node may come back (stalled, not dead): wait a heartbeat timeout for it before giving up.
      bool lost_any = false;
      for (const auto& s : statuses) lost_any = lost_any || s.lost;
      if (!lost_any || Clock::now() - all_done_since > std::chrono::duration<double>(rig.heartbeat_timeout_s + 1.0))
        break;
    } else {
      all_done_seen = false;
    }
    if (Clock::now() - last_status >= std::chrono::duration<double>(options.status_interval_s)) {
      last_status = Clock::now();
      const int64_t now_ns = HostNowNs();
      for (size_t i = 0; i < links.size(); ++i) {
        if (statuses[i].clock_known && !statuses[i].lost)
          clock_csv << statuses[i].host << "," << now_ns << "," << std::llround(statuses[i].offset_ms * 1e6) << ","
                    << std::llround(statuses[i].rtt_ms * 1e6) << "\n";
      }
      clock_csv.flush();
      if (options.on_status) {
        options.on_status(statuses);
      } else {
        for (const auto& s : statuses) spdlog::info("{}", s.Line());
        spdlog::info("{}", RigTotalLine(statuses));
      }
    }
  }
  if (result.stop_reason.empty()) result.stop_reason = rig.sync == "software" ? "frames" : "duration";
  result.elapsed_s = std::chrono::duration<double>(Clock::now() - start_steady).count();
  finish_polling();
  result.controller_cpu_s = ProcessCpuS() - cpu_before;
  for (auto& l : links) {
    HostTakeResult h;
    h.host = l->settings.name;
    std::lock_guard lock(l->mutex);
    if (l->lost) l->lost_intervals.push_back({l->lost_since, since_start()});
    h.lost = l->lost_intervals;
    h.state = l->lost ? "lost" : l->last.value("state", std::string("unknown"));
    h.stop_cause = l->last.value("stop_cause", std::string());
    h.stopped_by = JsonString(l->last, "stopped_by", std::string());
    h.error = l->last.value("error", std::string());
    if (l->last.contains("result") && l->last["result"].is_object()) h.result = l->last["result"];
    result.hosts.push_back(h);
  }
  for (auto& l : links) result.final_status.push_back(snapshot(*l));
  for (auto& l : links) l->command->Call(NodeMessage("bye"), 300, Peer(l->settings));
  take["state"] = "stopped";
  take["result"] = result.ToJson();
  WriteJsonFileAtomic(dir / "take.json", take);
  return result;
}

// ---------------------------------------------------------------------------------------------------------
// Gather.

namespace {

// Node clock - controller clock per host over the take (clock.csv), looked up by the nearest second.
class OffsetTable {
 public:
  explicit OffsetTable(const fs::path& csv) {
    std::ifstream in(csv);
    std::string line;
    std::getline(in, line);  // header
    while (std::getline(in, line)) {
      const size_t a = line.find(','), b = line.find(',', a + 1), c = line.find(',', b + 1);
      if (a == std::string::npos || b == std::string::npos || c == std::string::npos) continue;  // a cut last line
      try {
        by_host_[line.substr(0, a)].push_back(
            {std::stoll(line.substr(a + 1, b - a - 1)), std::stoll(line.substr(b + 1, c - b - 1))});
      } catch (const std::exception&) {
      }
    }
  }
  int64_t OffsetAt(const std::string& host, int64_t node_ns) const {
    const auto it = by_host_.find(host);
    if (it == by_host_.end() || it->second.empty()) return 0;
    const auto& v = it->second;
    const auto pos = std::lower_bound(v.begin(), v.end(), std::make_pair(node_ns, INT64_MIN));
    if (pos == v.end()) return v.back().second;
    if (pos == v.begin()) return pos->second;
    return (node_ns - std::prev(pos)->first < pos->first - node_ns) ? std::prev(pos)->second : pos->second;
  }

 private:
  std::map<std::string, std::vector<std::pair<int64_t, int64_t>>> by_host_;
};

bool IsFootage(const std::string& rel) {
  const fs::path p(rel);
  return p.begin() != p.end() && *p.begin() == "cameras" && p.extension() != ".csv";
}

void FetchFile(NodeClient& client, const HostSettings& host, const std::string& session, const std::string& rel,
               int64_t size, const fs::path& dest, int timeout_ms, int64_t* bytes) {
  fs::create_directories(dest.parent_path());
  const fs::path tmp = dest.string() + ".partial";
  std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
  if (!out) ThrowInput("{}: cannot create", tmp.string());
  constexpr int64_t kChunk = 4 << 20;
  for (int64_t offset = 0; offset < size;) {
    nlohmann::json req = NodeMessage("fetch");
    req["session"] = session;
    req["path"] = rel;
    req["offset"] = offset;
    req["length"] = std::min(kChunk, size - offset);
    std::optional<NodeReply> reply;
    for (int attempt = 0; attempt < 3 && !reply; ++attempt) reply = client.Call(req, timeout_ms, Peer(host));
    if (!reply) ThrowInput("{}: no answer while sending {} (at byte {} of {})", Peer(host), rel, offset, size);
    if (!reply->body.value("ok", false)) ThrowInput("{}: {}", Peer(host), reply->body.value("error", std::string()));
    if (reply->data.empty()) ThrowInput("{}: {} ends at byte {}, listed with {}", Peer(host), rel, offset, size);
    out.write(reply->data.data(), static_cast<std::streamsize>(reply->data.size()));
    offset += static_cast<int64_t>(reply->data.size());
    *bytes += static_cast<int64_t>(reply->data.size());
  }
  out.close();
  if (!out) ThrowInput("{}: write failed (disk full?)", tmp.string());
  fs::rename(tmp, dest);
}

}  // namespace

GatherResult GatherTake(const fs::path& dir, const GatherOptions& options) {
  options.Check();
  if (!fs::exists(dir / "take.json"))
    ThrowInput("{}: no take.json: not the folder of a multi-host take (handrig-record record --out)", dir.string());
  const nlohmann::json take = ReadJsonFile(dir / "take.json");
  const RigConfig rig = RigFromJson(take.at("rig"));
  const std::string session = take.at("session").get<std::string>();
  zmq::context_t context;
  const ControllerCredentials credentials = Credentials(rig);

  // Every node first: one that does not answer, or still records, stops the gather before a file is written.
  std::vector<std::string> problems;
  std::vector<std::unique_ptr<NodeClient>> clients;
  std::vector<nlohmann::json> listings(rig.hosts.size());
  for (size_t i = 0; i < rig.hosts.size(); ++i) {
    const HostSettings& h = rig.hosts[i];
    clients.push_back(Connect(context, credentials, h));
    if (!Hello(*clients[i], h, options.answer_timeout_ms, &problems, nullptr)) continue;
    nlohmann::json list = NodeMessage("list");
    list["session"] = session;
    try {
      listings[i] = Ask(*clients[i], h, list, options.answer_timeout_ms);
    } catch (const InputError& e) {
      problems.push_back(e.what());
      continue;
    }
    if (!listings[i].value("exists", false))
      problems.push_back(fmt::format("{}: has no part of session '{}' ({})", Peer(h), session,
                                     listings[i].value("dir", std::string())));
    else if (listings[i].value("running", false))
      problems.push_back(fmt::format("{}: still records session '{}'", Peer(h), session));
  }
  if (!problems.empty()) {
    for (auto& c : clients) c->Call(NodeMessage("bye"), 300, "node");
    ThrowProblems(fmt::format("{}: cannot gather session '{}' (nothing registered; run `handrig-record gather {}` "
                              "once every host answers)",
                              dir.string(), session, dir.string()),
                  problems);
  }

  GatherResult result;
  std::ofstream footage;
  if (options.mode == "leave") {
    footage.open(dir / "footage.csv");
    footage << "path,host,address,node_path,here\n";
  }
  for (size_t i = 0; i < rig.hosts.size(); ++i) {
    const HostSettings& h = rig.hosts[i];
    const fs::path node_dir = listings[i].value("dir", std::string());
    for (const auto& f : listings[i]["files"]) {
      const std::string rel = f.at("path").get<std::string>();
      const int64_t size = f.at("size").get<int64_t>();
      const bool camera_file = *fs::path(rel).begin() == "cameras";
      const fs::path dest = camera_file ? dir / rel : dir / "hosts" / h.name / rel;
      ++result.files;
      if (options.mode == "leave" && IsFootage(rel)) {
        const fs::path there = node_dir / rel;
        std::error_code ec;
        const bool visible = fs::exists(there, ec) && static_cast<int64_t>(fs::file_size(there, ec)) == size;
        footage << rel << "," << h.name << "," << h.address << "," << there.string() << ","
                << (visible ? "linked" : "remote") << "\n";
        if (visible) {
          fs::create_directories(dest.parent_path());
          if (fs::is_symlink(dest) || fs::exists(dest)) fs::remove(dest);
          fs::create_symlink(there, dest);
          ++result.files_linked;
        } else {
          result.remote.push_back(h.name + ":" + there.string());
        }
        continue;
      }
      std::error_code ec;
      if (fs::exists(dest, ec) && !fs::is_symlink(dest) && static_cast<int64_t>(fs::file_size(dest, ec)) == size)
        continue;  // gathered before
      FetchFile(*clients[i], h, session, rel, size, dest, std::max(options.answer_timeout_ms, 10000),
                &result.bytes_fetched);
    }
    clients[i]->Call(NodeMessage("bye"), 300, Peer(h));
  }
  if (footage.is_open()) footage.close();

  // Merge: every camera in the config's order, with the size and format its part recorded.
  SessionManifest merged;
  merged.name = session;
  merged.source = "record";
  merged.fps = rig.fps;
  merged.codec = rig.codec;
  merged.category = take.value("category", std::string());
  merged.created_at = take.value("created_at", std::string());
  std::map<std::string, SessionCamera> part_cameras;
  std::map<std::string, std::string> host_of;
  nlohmann::json host_summaries = nlohmann::json::array();
  nlohmann::json camera_entries = nlohmann::json::array();
  for (const auto& h : rig.hosts) {
    const fs::path part = dir / "hosts" / h.name;
    const SessionManifest m = ReadManifest(part);
    for (const auto& c : m.cameras) {
      part_cameras[c.name] = c;
      host_of[c.name] = h.name;
    }
    const bool finished = fs::exists(part / "recording.json");
    nlohmann::json summary = {{"host", h.name}, {"address", h.address}, {"finished", finished}};
    if (fs::exists(part / "node.json")) summary["node"] = ReadJsonFile(part / "node.json");
    if (finished) {
      const nlohmann::json rec = ReadJsonFile(part / "recording.json");
      summary["stop_reason"] = rec.value("stop_reason", std::string());
      summary["groups"] = rec.value("groups", 0);
      summary["complete_groups"] = rec.value("complete_groups", 0);
      for (auto c : rec.value("cameras", nlohmann::json::array())) {
        c["host"] = h.name;
        camera_entries.push_back(c);
      }
    } else {
      // Killed mid-take: registered as `recover` registers a crashed recording; its cameras stopped there.
      result.recovered_hosts.push_back(h.name);
      for (const auto& c : m.cameras)
        camera_entries.push_back({{"name", c.name}, {"host", h.name}, {"stopped", true}, {"recovered", true}});
    }
    host_summaries.push_back(summary);
  }
  std::vector<std::string> names;
  for (const auto& c : rig.cameras) {
    const auto it = part_cameras.find(c.name);
    if (it == part_cameras.end()) ThrowInput("camera '{}': no host's part has it (host '{}')", c.name, c.host);
    merged.cameras.push_back(it->second);
    names.push_back(c.name);
  }
  // Groups across hosts: each camera's sidecars, host timestamps moved onto the controller's clock.
  const OffsetTable offsets(dir / "clock.csv");
  struct GroupAcc {
    int count = 0;
    int64_t min_ns = INT64_MAX, max_ns = INT64_MIN;
    std::vector<bool> present;
  };
  std::map<int64_t, GroupAcc> groups;
  int64_t last_group = -1;
  for (size_t ci = 0; ci < names.size(); ++ci) {
    const fs::path cam_dir = dir / CameraDir(names[ci]);
    if (!fs::is_directory(cam_dir)) continue;
    std::vector<fs::path> sidecars;
    for (const auto& e : fs::directory_iterator(cam_dir)) {
      const std::string n = e.path().filename().string();
      if (n.rfind("motion_", 0) == 0 && e.path().extension() == ".csv") sidecars.push_back(e.path());
    }
    const std::string& host = host_of[names[ci]];
    for (const auto& path : sidecars) {
      int dropped = 0;
      for (const auto& row : ReadSidecar(path, &dropped)) {
        GroupAcc& g = groups[row.group_index];
        if (g.present.empty()) g.present.assign(names.size(), false);
        if (g.present[ci]) continue;
        g.present[ci] = true;
        ++g.count;
        const int64_t t = row.host_timestamp_ns - offsets.OffsetAt(host, row.host_timestamp_ns);
        g.min_ns = std::min(g.min_ns, t);
        g.max_ns = std::max(g.max_ns, t);
        last_group = std::max(last_group, row.group_index);
      }
    }
  }
  // The take's groups: as many as any host triggered (a killed host's last groups are holes, not missing rows).
  for (const auto& s : host_summaries) last_group = std::max<int64_t>(last_group, s.value("groups", int64_t{0}) - 1);
  {
    std::ofstream out(dir / "groups.csv");
    out << "group_index,cameras,spread_us,missing\n";
    std::vector<double> spreads;
    for (int64_t gi = 0; gi <= last_group; ++gi) {
      const auto it = groups.find(gi);
      const int count = it == groups.end() ? 0 : it->second.count;
      ++result.spread.groups;
      result.spread.holes += static_cast<int64_t>(names.size()) - count;
      if (count == static_cast<int>(names.size())) ++result.spread.complete;
      const double spread_us = count > 1 ? (it->second.max_ns - it->second.min_ns) * 1e-3 : 0.0;
      if (count > 0) spreads.push_back(spread_us);
      out << gi << "," << count << "," << fmt::format("{:.1f}", spread_us) << ",";
      bool first = true;
      for (size_t c = 0; c < names.size(); ++c)
        if (it == groups.end() || !it->second.present[c]) {
          out << (first ? "" : ";") << names[c];
          first = false;
        }
      out << "\n";
    }
    if (!out) ThrowInput("{}: cannot write (disk full?)", (dir / "groups.csv").string());
    if (!spreads.empty()) {
      std::sort(spreads.begin(), spreads.end());
      result.spread.median_us = spreads[spreads.size() / 2];
      result.spread.p99_us = spreads[std::min(spreads.size() - 1, static_cast<size_t>(spreads.size() * 0.99))];
      result.spread.max_us = spreads.back();
    }
  }
  const nlohmann::json take_result = take.value("result", nlohmann::json::object());
  if (take_result.is_object() && take_result.contains("damaged") && take_result["damaged"].is_array())
    for (const auto& d : take_result["damaged"])
      if (d.is_string()) result.damage.push_back(d.get<std::string>());
  nlohmann::json recording = {
      {"multi_host", true},
      {"stop_reason", take.value("state", std::string()) == "stopped" ? take_result.value("stop_reason", std::string())
                                                                      : std::string("controller lost")},
      {"gather", options.mode},
      {"groups", result.spread.groups},
      {"complete_groups", result.spread.complete},
      {"holes", result.spread.holes},
      {"spread_us",
       {{"median", result.spread.median_us}, {"p99", result.spread.p99_us}, {"max", result.spread.max_us}}},
      {"recovered_hosts", result.recovered_hosts},
      {"damaged", result.damage},
      {"hosts", host_summaries},
      {"take", take_result},
      {"cameras", camera_entries}};
  WriteJsonFileAtomic(dir / "recording.json", recording);
  WriteManifest(dir, merged);  // last: the folder is a session once every part is here
  return result;
}

}  // namespace handrig
