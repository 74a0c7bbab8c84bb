#include "capture/record/node.h"

#include <spdlog/spdlog.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <mutex>
#include <thread>
#include <zmq.hpp>

#include "capture/record/node_protocol.h"
#include "capture/record/recorder.h"
#include "core/catalog.h"
#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

void NodeOptions::Check() const {
  if (listen.empty()) ThrowInput("--listen: ADDR:PORT is required");
  TcpEndpoint(listen, /*allow_any_port=*/true);
  if (root.empty()) ThrowInput("--root: must not be empty");
  if (!name.empty()) CheckName(name, "--name");
  if (min_free_mb && !(*min_free_mb >= 0)) ThrowInput("--min-free-mb: {} must be non-negative", *min_free_mb);
}

namespace {

double DiskFreeMb(const fs::path& dir) {
  struct statvfs v {};
  fs::path probe = dir;
  while (!probe.empty() && !fs::exists(probe)) probe = probe.parent_path();
  if (probe.empty()) probe = ".";
  if (statvfs(probe.c_str(), &v) != 0) return -1;
  return static_cast<double>(v.f_bavail) * v.f_frsize / 1e6;
}

std::string HostName() {
  char name[256] = {};
  gethostname(name, sizeof(name) - 1);
  return name;
}

// A session folder part written by this node; `rel` must stay inside it.
fs::path Inside(const fs::path& dir, const std::string& rel) {
  const fs::path p = (dir / rel).lexically_normal();
  const std::string base = dir.lexically_normal().string();
  if (rel.empty() || fs::path(rel).is_absolute() || p.string().rfind(base + "/", 0) != 0)
    ThrowInput("path '{}' is not inside {}", rel, dir.string());
  return p;
}

// One take: the recorder in its own thread, the node's loop answering the controller meanwhile.
struct Take {
  std::string session;
  fs::path dir;
  RigConfig rig;
  std::thread thread;
  std::atomic<bool> stop{false};
  std::atomic<int64_t> start_at{0};
  std::atomic<bool> armed{false}, done{false};
  std::mutex mutex;  // guards what follows
  RecordStatus latest;
  bool have_status = false;
  std::string stop_cause;  // why the node stopped it (controller's stop, controller silent, signal)
  std::string error;       // the recorder's InputError (a camera refused, disk, write error)
  nlohmann::json result;   // RecordResult::ToJson when done
  nlohmann::json node_info;
};

class NodeService {
 public:
  explicit NodeService(const NodeOptions& options)
      : options_(options),
        name_(options.name.empty() ? HostName() : options.name),
        socket_(context_, zmq::socket_type::router) {
    socket_.set(zmq::sockopt::linger, 0);
    socket_.set(zmq::sockopt::router_mandatory, 0);
    const std::string endpoint = TcpEndpoint(options.listen, true);
    try {
      socket_.bind(endpoint);
    } catch (const zmq::error_t& e) {
      ThrowInput("--listen {}: cannot listen: {}", options.listen, e.what());
    }
    endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
    spdlog::info("node '{}' listening on {} (root {}, handrig {}, protocol {}, clock {})", name_, endpoint_,
                 fs::absolute(options.root).string(), HandrigVersion(), kNodeProtocol,
                 ClockSourceInfo().value("source", "none"));
    if (!options.ready_file.empty()) {
      std::ofstream out(options.ready_file.string() + ".partial");
      out << endpoint_ << "\n";
      out.close();
      fs::rename(options.ready_file.string() + ".partial", options.ready_file);
    }
  }

  ~NodeService() {
    if (take_) {
      take_->stop = true;
      if (take_->thread.joinable()) take_->thread.join();
    }
  }

  void Serve() {
    auto last_loop = Clock::now();
    while (!(options_.stop && options_.stop->load())) {
      zmq::pollitem_t in{socket_.handle(), 0, ZMQ_POLLIN, 0};
      PollOrSignal(&in, 1, std::chrono::milliseconds(50));
      const auto now = Clock::now();
      // A node that was itself frozen (SIGSTOP, swapped out) does not blame its controller for the freeze.
      if (now - last_loop > std::chrono::milliseconds(1000)) owner_seen_ = now;
      last_loop = now;
      while (true) {
        zmq::message_t identity, body;
        if (!socket_.recv(identity, zmq::recv_flags::dontwait)) break;
        const int64_t t1 = HostNowNs();
        if (!identity.more() || !socket_.recv(body)) continue;
        while (body.more()) {  // no request carries extra frames: drain them
          zmq::message_t extra;
          if (!socket_.recv(extra) || !extra.more()) break;
        }
        Handle(identity, body.to_string(), t1);
      }
      CheckHeartbeat();
    }
    spdlog::info("node '{}': stopping (signal)", name_);
    if (take_ && !take_->done) {
      SetCause("node signalled");
      take_->stop = true;
    }
  }

 private:
  void Reply(const zmq::message_t& identity, nlohmann::json reply, const nlohmann::json& request,
             const std::string* data = nullptr) {
    reply["protocol"] = kNodeProtocol;
    reply["version"] = HandrigVersion();
    reply["node"] = name_;
    if (request.contains("seq")) reply["seq"] = request["seq"];
    if (!reply.contains("type")) reply["type"] = request.value("type", "");
    reply["t2"] = HostNowNs();
    const std::string text = reply.dump();
    zmq::message_t id(identity.data(), identity.size());
    socket_.send(id, zmq::send_flags::sndmore);
    if (data) {
      socket_.send(zmq::buffer(text), zmq::send_flags::sndmore);
      socket_.send(zmq::buffer(*data), zmq::send_flags::none);
    } else {
      socket_.send(zmq::buffer(text), zmq::send_flags::none);
    }
  }

  static nlohmann::json Error(const std::string& message) { return {{"ok", false}, {"error", message}}; }

  bool TakeRunning() const { return take_ && !take_->done; }

  void SetCause(const std::string& cause) {
    std::lock_guard lock(take_->mutex);
    if (take_->stop_cause.empty()) take_->stop_cause = cause;
  }

  void CheckHeartbeat() {
    if (!TakeRunning() || take_->stop) return;
    const double silent = std::chrono::duration<double>(Clock::now() - owner_seen_).count();
    if (silent >= heartbeat_s_) {
      spdlog::error(
          "node '{}': controller {} silent for {:.1f} s (heartbeat timeout {} s): stopping take '{}', keeping "
          "its files",
          name_, owner_, silent, heartbeat_s_, take_->session);
      SetCause(fmt::format("controller silent for {:.1f} s", silent));
      take_->stop = true;
    }
  }

  void Handle(const zmq::message_t& identity, const std::string& text, int64_t t1) {
    nlohmann::json request;
    try {
      request = nlohmann::json::parse(text);
      CheckProtocol(request, "controller");
    } catch (const nlohmann::json::exception& e) {
      Reply(identity, Error(fmt::format("node '{}': not JSON: {}", name_, e.what())), nlohmann::json::object());
      return;
    } catch (const InputError& e) {
      nlohmann::json r = Error(fmt::format("node '{}' (handrig {}, protocol {}): refusing a controller: {}", name_,
                                           HandrigVersion(), kNodeProtocol, e.what()));
      Reply(identity, r, request.is_object() ? request : nlohmann::json::object());
      return;
    }
    const std::string type = request.value("type", "");
    const std::string controller = request.value("controller", "");
    try {
      if (type == "hello") return Hello(identity, request, controller, t1);
      if (controller.empty() || controller != owner_) {
        Reply(identity,
              Error(owner_.empty()
                        ? fmt::format("node '{}': say hello first", name_)
                        : fmt::format("node '{}' serves controller {}; this controller is not it", name_, owner_)),
              request);
        return;
      }
      owner_seen_ = Clock::now();
      nlohmann::json reply;
      if (type == "bye") {
        if (!TakeRunning()) owner_.clear();
        reply = {{"ok", true}};
      } else if (type == "prepare") {
        reply = Prepare(request);
      } else if (type == "arm") {
        reply = Arm(request);
      } else if (type == "start") {
        if (!take_) ThrowInput("no take is armed");
        take_->start_at = request.at("start_at_ns").get<int64_t>();
        reply = {{"ok", true}};
      } else if (type == "stop") {
        if (TakeRunning()) {
          SetCause(request.value("reason", std::string("controller stop")));
          take_->stop = true;
        }
        reply = {{"ok", true}};
      } else if (type == "status") {
        reply = Status();
      } else if (type == "list") {
        reply = List(request.at("session").get<std::string>(), request.value("root", std::string()));
      } else if (type == "fetch") {
        std::string data;
        reply = Fetch(request, &data);
        reply["t1"] = t1;
        Reply(identity, reply, request, &data);
        return;
      } else {
        reply = Error(fmt::format("node '{}': unknown request '{}'", name_, type));
      }
      reply["t1"] = t1;
      Reply(identity, reply, request);
    } catch (const InputError& e) {
      Reply(identity, Error(fmt::format("node '{}': {}", name_, e.what())), request);
    } catch (const nlohmann::json::exception& e) {
      Reply(identity, Error(fmt::format("node '{}': malformed '{}' request: {}", name_, type, e.what())), request);
    } catch (const fs::filesystem_error& e) {
      Reply(identity, Error(fmt::format("node '{}': {}", name_, e.what())), request);
    }
  }

  void Hello(const zmq::message_t& identity, const nlohmann::json& request, const std::string& controller, int64_t t1) {
    const double idle = std::chrono::duration<double>(Clock::now() - owner_seen_).count();
    if (!owner_.empty() && owner_ != controller && (TakeRunning() || idle < heartbeat_s_)) {
      Reply(identity,
            Error(fmt::format("node '{}' is busy: it serves controller {} (last heard {:.1f} s ago{}); one controller "
                              "at a time",
                              name_, owner_, idle, TakeRunning() ? ", take '" + take_->session + "' running" : "")),
            request);
      return;
    }
    if (controller.empty()) {
      Reply(identity, Error(fmt::format("node '{}': hello without a controller id", name_)), request);
      return;
    }
    if (owner_ != controller) spdlog::info("node '{}': serving controller {}", name_, controller);
    owner_ = controller;
    owner_seen_ = Clock::now();
    nlohmann::json reply = {{"ok", true},
                            {"schema", kRigConfigSchema},
                            {"hostname", HostName()},
                            {"pid", static_cast<int64_t>(getpid())},
                            {"root", fs::absolute(options_.root).string()},
                            {"disk_free_mb", DiskFreeMb(options_.root)},
                            {"clock", ClockSourceInfo()},
                            {"t1", t1}};
    if (take_) reply["take"] = {{"session", take_->session}, {"running", TakeRunning()}};
    Reply(identity, reply, request);
  }

  fs::path PartDir(const std::string& session, const std::string& root) const {
    CheckName(session, "session");
    return fs::absolute(root.empty() ? options_.root : fs::path(root)) / session;
  }

  RigConfig NodeRig(const nlohmann::json& request) const {
    RigConfig rig = RigFromJson(request.at("rig"));
    if (rig.multi_host()) ThrowInput("the rig sent to a node must be its own part (no hosts)");
    if (options_.min_free_mb) rig.disk.min_free_mb = *options_.min_free_mb;
    return rig;
  }

  // Validates a take before the first frame: the rig, the folder, the disk, every camera opened.
  nlohmann::json Prepare(const nlohmann::json& request) {
    if (TakeRunning()) ThrowInput("take '{}' is still running", take_->session);
    const RigConfig rig = NodeRig(request);
    // An empty session: `check`, no take folder yet (the disk of the root is checked).
    const std::string session = request.at("session").get<std::string>();
    const std::string root = request.value("root", std::string());
    const fs::path dir =
        session.empty() ? fs::absolute(root.empty() ? options_.root : fs::path(root)) / "-" : PartDir(session, root);
    nlohmann::json problems = nlohmann::json::array();
    if (!session.empty() && fs::exists(dir) && !(fs::is_directory(dir) && fs::is_empty(dir)))
      problems.push_back({{"camera", ""}, {"error", dir.string() + ": the session part exists and is not empty"}});
    const double free_mb = DiskFreeMb(dir);
    if (free_mb >= 0 && free_mb < rig.disk.min_free_mb)
      problems.push_back({{"camera", ""},
                          {"error", fmt::format("{}: {:.0f} MB free, below the limit of {} MB",
                                                dir.parent_path().string(), free_mb, rig.disk.min_free_mb)}});
    for (const auto& cam : rig.cameras) {
      if (!request.value("open_cameras", true)) break;  // record: the arming opens them
      try {
        OpenSource(cam);  // opens and configures; closes at once
      } catch (const InputError& e) {
        problems.push_back({{"camera", cam.name}, {"error", e.what()}});
      }
    }
    return {{"ok", problems.empty()},
            {"problems", problems},
            {"disk_free_mb", free_mb},
            {"cameras", rig.cameras.size()},
            {"dir", dir.string()}};
  }

  nlohmann::json Arm(const nlohmann::json& request) {
    if (TakeRunning()) ThrowInput("take '{}' is still running", take_->session);
    if (take_ && take_->thread.joinable()) take_->thread.join();
    auto take = std::make_unique<Take>();
    take->rig = NodeRig(request);
    take->session = request.at("session").get<std::string>();
    take->dir = PartDir(take->session, request.value("root", std::string()));
    heartbeat_s_ = take->rig.heartbeat_timeout_s;
    RecordOptions o;
    o.out_dir = take->dir;
    o.session_name = take->session;
    o.category = request.value("category", std::string());
    o.duration_s = request.value("duration_s", 0.0);
    o.max_groups = request.value("frames", int64_t{0});
    o.Check();
    take->node_info = {{"node", name_},
                       {"hostname", HostName()},
                       {"host", request.value("host", std::string())},
                       {"controller", owner_},
                       {"handrig", HandrigVersion()},
                       {"protocol", kNodeProtocol},
                       {"clock", ClockSourceInfo()},
                       {"armed_at", NowUtc()}};
    Take* t = take.get();
    take->thread = std::thread([this, t, o]() mutable {
      o.stop = &t->stop;
      o.start_at_ns = &t->start_at;
      o.on_armed = [t] { t->armed = true; };
      o.on_status = [this, t](const RecordStatus& s) {
        spdlog::info("node '{}': {}", name_, s.Line());
        std::lock_guard lock(t->mutex);
        t->latest = s;
        t->have_status = true;
      };
      try {
        const RecordResult r = Record(t->rig, o);
        std::lock_guard lock(t->mutex);
        t->result = r.ToJson();
        if (!r.error.empty()) t->error = r.error;
        spdlog::info("node '{}': take '{}' stopped ({}{}): {} groups, {} complete", name_, t->session, r.stop_reason,
                     t->stop_cause.empty() ? "" : ", " + t->stop_cause, r.spread.groups, r.spread.complete);
      } catch (const std::exception& e) {
        std::lock_guard lock(t->mutex);
        t->error = e.what();
        spdlog::error("node '{}': take '{}': {}", name_, t->session, e.what());
      }
      if (t->start_at == 0 && fs::is_directory(t->dir)) {
        // Stopped before the start (another host failed to arm): nothing was recorded; the part goes, so the
        // take can be tried again under the same name.
        std::error_code ec;
        fs::remove_all(t->dir, ec);
        spdlog::info("node '{}': take '{}' ended before its start; removed {}", name_, t->session, t->dir.string());
      }
      try {
        std::lock_guard lock(t->mutex);
        nlohmann::json info = t->node_info;
        info["stopped_at"] = NowUtc();
        info["stop_cause"] = t->stop_cause;
        info["error"] = t->error;
        info["start_at_ns"] = t->start_at.load();
        if (fs::is_directory(t->dir)) WriteJsonFileAtomic(t->dir / "node.json", info);
      } catch (const std::exception& e) {
        spdlog::error("node '{}': {}", name_, e.what());
      }
      t->done = true;
    });
    take_ = std::move(take);
    return {{"ok", true}, {"dir", take_->dir.string()}};
  }

  nlohmann::json Status() {
    nlohmann::json s = {{"ok", true}};
    if (!take_) {
      s["state"] = "idle";
      s["disk_free_mb"] = DiskFreeMb(options_.root);
      return s;
    }
    std::lock_guard lock(take_->mutex);
    s["session"] = take_->session;
    s["state"] = take_->done                           ? (take_->error.empty() ? "stopped" : "failed")
                 : take_->start_at > 0 && take_->armed ? "recording"
                 : take_->armed                        ? "armed"
                                                       : "arming";
    s["cameras"] = take_->rig.cameras.size();
    s["stop_cause"] = take_->stop_cause;
    s["error"] = take_->error;
    if (take_->have_status) {
      const RecordStatus& st = take_->latest;
      int64_t drops = 0;
      int stopped = 0;
      for (const auto& c : st.cameras) {
        drops += c.queue_drops + c.skipped + c.write_drops;
        stopped += c.stopped;
      }
      s["elapsed_s"] = st.elapsed_s;
      s["groups"] = st.groups;
      s["fps"] = st.aggregate_fps;
      s["drops"] = drops;
      s["cameras_stopped"] = stopped;
      s["queue_percent"] = st.max_queue_fill * 100;
      s["disk_free_mb"] = st.disk_free_mb;
    } else {
      s["disk_free_mb"] = DiskFreeMb(take_->dir);
    }
    // A recorder that threw has no result; its error (above) says why.
    if (take_->done && take_->result.is_object()) s["result"] = take_->result;
    return s;
  }

  nlohmann::json List(const std::string& session, const std::string& root) {
    const fs::path dir = PartDir(session, root);
    nlohmann::json files = nlohmann::json::array();
    if (!fs::is_directory(dir)) return {{"ok", true}, {"exists", false}, {"dir", dir.string()}, {"files", files}};
    for (const auto& entry : fs::recursive_directory_iterator(dir)) {
      if (!entry.is_regular_file()) continue;
      const std::string rel = fs::relative(entry.path(), dir).string();
      if (rel.size() > 8 && rel.compare(rel.size() - 8, 8, ".partial") == 0) continue;
      files.push_back({{"path", rel}, {"size", static_cast<int64_t>(entry.file_size())}});
    }
    const bool running = TakeRunning() && take_->session == session;
    return {{"ok", true},     {"exists", true},     {"dir", dir.string()},
            {"files", files}, {"running", running}, {"finished", fs::exists(dir / "recording.json")}};
  }

  nlohmann::json Fetch(const nlohmann::json& request, std::string* data) {
    const fs::path dir = PartDir(request.at("session").get<std::string>(), request.value("root", std::string()));
    const fs::path path = Inside(dir, request.at("path").get<std::string>());
    const int64_t offset = request.at("offset").get<int64_t>();
    const int64_t length = std::min<int64_t>(request.at("length").get<int64_t>(), 16 << 20);
    std::ifstream in(path, std::ios::binary);
    if (!in) ThrowInput("{}: cannot read", path.string());
    const int64_t size = static_cast<int64_t>(fs::file_size(path));
    if (offset < 0 || offset > size) ThrowInput("{}: offset {} beyond its {} bytes", path.string(), offset, size);
    data->resize(static_cast<size_t>(std::min(length, size - offset)));
    in.seekg(offset);
    in.read(data->data(), static_cast<std::streamsize>(data->size()));
    if (!in) ThrowInput("{}: read failed at {}", path.string(), offset);
    return {{"ok", true}, {"size", size}, {"offset", offset}, {"length", data->size()}};
  }

  NodeOptions options_;
  std::string name_;
  zmq::context_t context_;
  zmq::socket_t socket_;
  std::string endpoint_;
  std::string owner_;  // the controller served (its id), empty: none
  Clock::time_point owner_seen_ = Clock::now();
  double heartbeat_s_ = 3.0;  // the last take's rig.heartbeat_timeout_s
  std::unique_ptr<Take> take_;
};

}  // namespace

void RunNodeService(const NodeOptions& options) {
  options.Check();
  NodeService service(options);
  service.Serve();
}

}  // namespace handrig
