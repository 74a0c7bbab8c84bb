#include "capture/record/node.h"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <mutex>
#include <set>
#include <thread>
#include <zmq.hpp>

#include "capture/record/node_protocol.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/paths.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

void NodeOptions::Check() const {
  if (listen.empty()) ThrowInput("--listen: ADDR:PORT is required");
  TcpEndpoint(listen, /*allow_any_port=*/true);
  if (root.empty()) ThrowInput("--root: must not be empty");
  if (!name.empty()) CheckName(name, "--name");
  if (min_free_mb && !(*min_free_mb >= 0)) ThrowInput("--min-free-mb: {} must be non-negative", *min_free_mb);
  if (insecure) {
    if (!key_file.empty() || !authorized_keys.empty())
      ThrowInput("--insecure: runs without keys; it does not go with --key or --authorized-keys");
    if (!IsLoopbackHost(listen))
      ThrowInput(
          "--insecure --listen {}: not a loopback address: a node on a network authenticates its controller "
          "(--key and --authorized-keys; handrig-record keygen makes the keys)",
          listen);
  } else if (key_file.empty() || authorized_keys.empty()) {
    ThrowInput(
        "node: --key (this node's secret key) and --authorized-keys (the controllers' public keys) are required; "
        "handrig-record keygen makes keys. Without keys (no authentication, no encryption) a node runs only on a "
        "loopback address, with --insecure");
  }
}

void CheckNodeRoot(const fs::path& root) {
  if (root.empty()) ThrowInput("--root: no path given");
  std::error_code ec;
  if (!fs::exists(fs::symlink_status(root, ec)))
    ThrowInput("--root {}: does not exist (create the folder first)", root.string());
  ExpectDirectory(root, "--root");
  const fs::path probe = root / fmt::format(".handrig-probe-{}", getpid());
  const int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, 0600);
  if (fd < 0) ThrowInput("--root {}: not writable: {}", root.string(), std::strerror(errno));
  ::close(fd);
  ::unlink(probe.c_str());
}

NodeBackend NodeBackend::Real() {
  NodeBackend b;
  b.record = [](const RigConfig& rig, const RecordOptions& o) { return Record(rig, o); };
  b.open_camera = [](const CameraSettings& c) { OpenSource(c); };
  b.clock_info = [] { return ClockSourceInfo(); };
  return b;
}

namespace {

double DiskFreeMb(const fs::path& dir) {
  struct statvfs v {};
  fs::path probe = dir;
  std::error_code ec;
  while (!probe.empty() && !fs::exists(probe, ec)) probe = probe.parent_path();
  if (probe.empty()) probe = ".";
  if (statvfs(probe.c_str(), &v) != 0) return -1;
  return static_cast<double>(v.f_bavail) * v.f_frsize / 1e6;
}

std::string HostName() {
  char name[256] = {};
  gethostname(name, sizeof(name) - 1);
  return name;
}

bool IsUnder(const fs::path& path, const fs::path& base) {
  auto p = path.begin();
  for (auto b = base.begin(); b != base.end(); ++b, ++p)
    if (p == path.end() || *p != *b) return false;
  return true;
}

bool ConstantTimeEqual(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

const std::set<std::string>& RequestTypes() {
  static const std::set<std::string> types = {"hello", "bye",    "prepare", "arm",  "start",
                                              "stop",  "status", "list",    "fetch"};
  return types;
}

nlohmann::json Error(const std::string& message) { return {{"ok", false}, {"error", message}}; }

}  // namespace

// One take: the recorder in its own thread, the node's loop answering the controller meanwhile.
struct NodeHandler::Take {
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
  std::string stopped_by;  // "controller", "heartbeat", "signal"; empty: the recorder's own reason
  std::string error;       // the recorder's InputError (a camera refused, disk, write error)
  nlohmann::json result;   // RecordResult::ToJson when done
  nlohmann::json node_info;
};

NodeHandler::NodeHandler(const NodeOptions& options, NodeBackend backend)
    : options_(options),
      backend_(std::move(backend)),
      name_(options.name.empty() ? HostName() : options.name),
      owner_seen_(Clock::now()) {
  CheckNodeRoot(options_.root);
  root_ = fs::canonical(options_.root);
}

NodeHandler::~NodeHandler() {
  if (take_) {
    take_->stop = true;
    if (take_->thread.joinable()) take_->thread.join();
  }
}

bool NodeHandler::TakeRunning() const { return take_ && !take_->done; }

bool NodeHandler::Busy() const { return TakeRunning() || (take_ && !end_seen_); }

void NodeHandler::SetCause(const std::string& cause, const std::string& by) {
  std::lock_guard lock(take_->mutex);
  if (take_->stop_cause.empty()) {
    take_->stop_cause = cause;
    take_->stopped_by = by;
  }
}

void NodeHandler::ForgiveSilence() { owner_seen_ = Clock::now(); }

void NodeHandler::StopForSignal() {
  if (TakeRunning() && !take_->stop) {
    SetCause("node signalled (SIGINT/SIGTERM on the node)", "signal");
    take_->stop = true;
  }
}

void NodeHandler::Tick() {
  if (!owner_) return;
  const double silent = std::chrono::duration<double>(Clock::now() - owner_seen_).count();
  if (TakeRunning() && !take_->stop && silent >= heartbeat_s_) {
    spdlog::error(
        "node '{}': controller {} silent for {:.1f} s (heartbeat timeout {} s): stopping take '{}', keeping "
        "its files",
        name_, owner_->name, silent, heartbeat_s_, take_->session);
    SetCause(fmt::format("controller silent for {:.1f} s", silent), "heartbeat");
    take_->stop = true;
  }
  // A controller that stopped asking has seen what it will see.
  if (take_ && take_->done && silent >= heartbeat_s_) end_seen_ = true;
}

bool NodeHandler::IsOwner(const std::string& peer_key, const std::string& token) const {
  return owner_ && owner_->key == peer_key && ConstantTimeEqual(owner_->token, token);
}

NodeWireReply NodeHandler::Handle(const std::string& peer_key, const std::vector<std::string>& frames, int64_t t1) {
  nlohmann::json reply;
  nlohmann::json echo = nlohmann::json::object();  // seq and type of the request, once known to be sound
  std::string data;
  bool with_data = false;
  try {
    if (frames.size() != 1) ThrowInput("a request is one frame, this one has {}", frames.size());
    const std::string& text = frames[0];
    if (static_cast<int64_t>(text.size()) > kMaxRequestBytes)
      ThrowInput("a request of {} bytes (at most {})", text.size(), kMaxRequestBytes);
    if (JsonDepth(text) > kMaxJsonDepth) ThrowInput("a request nested deeper than {} levels", kMaxJsonDepth);
    const nlohmann::json request = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
    if (request.is_discarded()) ThrowInput("not JSON ({} bytes)", text.size());
    if (!request.is_object()) ThrowInput("not a JSON object but {}", request.type_name());
    if (const auto s = request.find("seq"); s != request.end() && s->is_number_integer()) echo["seq"] = *s;
    try {
      CheckProtocol(request, "controller");
    } catch (const InputError& e) {
      ThrowInput("(handrig {}, protocol {}) refusing a controller: {}", HandrigVersion(), kNodeProtocol, e.what());
    }
    const std::string type = JsonString(request, "type", std::nullopt, 64);
    if (!RequestTypes().count(type)) ThrowInput("unknown request '{}'", SafeText(type));
    echo["type"] = type;
    reply = Dispatch(type, request, peer_key, t1, &data);
    with_data = type == "fetch" && reply.value("ok", false);
  } catch (const InputError& e) {
    reply = Error(fmt::format("node '{}': {}", name_, e.what()));
  } catch (const nlohmann::json::exception& e) {
    reply = Error(fmt::format("node '{}': malformed request: {}", name_, e.what()));
  } catch (const fs::filesystem_error& e) {
    reply = Error(fmt::format("node '{}': {}", name_, e.what()));
  }
  reply["protocol"] = kNodeProtocol;
  reply["version"] = HandrigVersion();
  reply["node"] = name_;
  for (const auto& [k, v] : echo.items()) reply[k] = v;
  if (!reply.contains("type")) reply["type"] = "";
  reply["t1"] = t1;
  reply["t2"] = HostNowNs();
  NodeWireReply out;
  out.head = DumpJson(reply);  // SafeText on every string: dump cannot throw
  if (with_data) out.data = std::move(data);
  return out;
}

nlohmann::json NodeHandler::Dispatch(const std::string& type, const nlohmann::json& request,
                                     const std::string& peer_key, int64_t t1, std::string* data) {
  if (type == "hello") return Hello(request, peer_key, t1);
  const std::string token = JsonString(request, "controller", std::string(), 128);
  if (!IsOwner(peer_key, token))
    return Error(!owner_ ? fmt::format("node '{}': say hello first", name_)
                         : fmt::format("node '{}' serves another controller; say hello first", name_));
  owner_seen_ = Clock::now();
  if (request.contains("root"))
    ThrowInput("'root': not read from the wire: this node keeps its parts under its own --root only");
  if (type == "bye") {
    if (!TakeRunning()) {
      owner_.reset();
      end_seen_ = true;
    }
    return {{"ok", true}};
  }
  if (type == "prepare") return Prepare(request);
  if (type == "arm") return Arm(request);
  if (type == "start") {
    if (!take_ || take_->done) ThrowInput("no take is armed");
    if (take_->start_at != 0) ThrowInput("take '{}' has its start already", take_->session);
    take_->start_at = JsonInt(request, "start_at_ns", std::nullopt, 1, INT64_MAX);
    return {{"ok", true}};
  }
  if (type == "stop") {
    const std::string reason = SafeText(JsonString(request, "reason", std::string("controller stop"), 512));
    if (TakeRunning()) {
      SetCause(reason, "controller");
      take_->stop = true;
    }
    return {{"ok", true}};
  }
  if (type == "status") return Status();
  if (type == "list") return List(request);
  return Fetch(request, data);  // "fetch": the only other type Handle lets through
}

nlohmann::json NodeHandler::Hello(const nlohmann::json& request, const std::string& peer_key, int64_t t1) {
  const std::string token = JsonString(request, "controller", std::string(), 128);
  const std::string label = SafeText(JsonString(request, "controller_name", std::string("unnamed"), 128));
  if (token.size() < 16) return Error(fmt::format("node '{}': hello without a controller token", name_));
  const double idle = std::chrono::duration<double>(Clock::now() - owner_seen_).count();
  if (owner_ && !IsOwner(peer_key, token) && (Busy() || idle < heartbeat_s_)) {
    // Nothing here grants control: the other controller's token never leaves this node.
    return Error(fmt::format(
        "node '{}' is busy: it serves another controller ({}{}, last heard {:.1f} s ago{}); one controller at a "
        "time",
        name_, owner_->name, owner_->key.empty() ? "" : ", key " + KeyLabel(owner_->key), idle,
        TakeRunning() ? ", take '" + take_->session + "' running" : (Busy() ? ", take just ended" : "")));
  }
  if (!IsOwner(peer_key, token))
    spdlog::info("node '{}': serving controller {}{}", name_, label,
                 peer_key.empty() ? " (insecure: no key)" : " (key " + KeyLabel(peer_key) + ")");
  owner_ = Owner{peer_key, token, label};
  owner_seen_ = Clock::now();
  nlohmann::json reply = {{"ok", true},
                          {"schema", kRigConfigSchema},
                          {"hostname", HostName()},
                          {"pid", static_cast<int64_t>(getpid())},
                          {"root", root_.string()},
                          {"secure", !peer_key.empty()},
                          {"disk_free_mb", DiskFreeMb(root_)},
                          {"clock", backend_.clock_info()}};
  if (take_) reply["take"] = {{"session", take_->session}, {"running", TakeRunning()}};
  return reply;
}

fs::path NodeHandler::PartDir(const std::string& session) const {
  CheckName(session, "session");  // letters, digits, _ - .; never starts with '.': no "..", no '/'
  const fs::path dir = root_ / session;
  std::error_code ec;
  if (fs::is_symlink(dir, ec))
    ThrowInput("{}: a symbolic link: a session part is a folder under the root", dir.string());
  return dir;
}

fs::path NodeHandler::Confined(const fs::path& dir, const std::string& rel) const {
  if (rel.empty() || rel.size() > 1024) ThrowInput("path '{}': must be 1 to 1024 characters", SafeText(rel));
  const fs::path p(rel);
  if (p.is_absolute() || rel[0] == '/') ThrowInput("path '{}': absolute paths are not served", SafeText(rel));
  for (const auto& part : p)
    if (part == ".." || part == "." || part.empty())
      ThrowInput("path '{}': '.' and '..' are not served", SafeText(rel));
  std::error_code ec;
  const fs::path real = fs::weakly_canonical(dir / p, ec);
  if (ec) ThrowInput("path '{}': {}", SafeText(rel), ec.message());
  const fs::path base = fs::weakly_canonical(dir, ec);
  if (ec || !IsUnder(real, base) || !IsUnder(real, root_))
    ThrowInput("path '{}': leads outside the session part {} (a symbolic link?)", SafeText(rel), dir.string());
  return real;
}

RigConfig NodeHandler::NodeRig(const nlohmann::json& request) const {
  const auto it = request.find("rig");
  if (it == request.end()) ThrowInput("'rig': missing");
  RigConfig rig = RigFromJson(*it);
  if (rig.multi_host()) ThrowInput("the rig sent to a node must be its own part (no hosts)");
  if (options_.min_free_mb) rig.disk.min_free_mb = *options_.min_free_mb;
  return rig;
}

// Validates a take before the first frame: the root, the rig, the folder, the disk, every camera opened.
nlohmann::json NodeHandler::Prepare(const nlohmann::json& request) {
  if (TakeRunning()) ThrowInput("take '{}' is still running", take_->session);
  const RigConfig rig = NodeRig(request);
  // An empty session: `check`, no take folder yet (the root and its disk are checked).
  const std::string session = JsonString(request, "session", std::nullopt, 64);
  const bool open_cameras = JsonBool(request, "open_cameras", true);
  nlohmann::json problems = nlohmann::json::array();
  try {
    CheckNodeRoot(root_);
  } catch (const InputError& e) {
    problems.push_back({{"camera", ""}, {"error", e.what()}});
  }
  const fs::path dir = session.empty() ? root_ : PartDir(session);
  std::error_code ec;
  if (!session.empty() && fs::exists(dir, ec) && !(fs::is_directory(dir, ec) && fs::is_empty(dir, ec)))
    problems.push_back({{"camera", ""}, {"error", dir.string() + ": the session part exists and is not empty"}});
  const double free_mb = DiskFreeMb(dir);
  if (free_mb >= 0 && free_mb < rig.disk.min_free_mb)
    problems.push_back({{"camera", ""},
                        {"error", fmt::format("{}: {:.0f} MB free, below the limit of {} MB", root_.string(), free_mb,
                                              rig.disk.min_free_mb)}});
  for (const auto& cam : rig.cameras) {
    if (!open_cameras) break;  // record: the arming opens them
    try {
      backend_.open_camera(cam);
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

nlohmann::json NodeHandler::Arm(const nlohmann::json& request) {
  if (TakeRunning()) ThrowInput("take '{}' is still running", take_->session);
  auto take = std::make_unique<Take>();
  take->rig = NodeRig(request);
  take->session = JsonString(request, "session", std::nullopt, 64);
  take->dir = PartDir(take->session);
  std::error_code ec;
  if (fs::exists(take->dir, ec) && !(fs::is_directory(take->dir, ec) && fs::is_empty(take->dir, ec)))
    ThrowInput("{}: the session part exists and is not empty", take->dir.string());
  CheckNodeRoot(root_);
  RecordOptions o;
  o.out_dir = take->dir;
  o.session_name = take->session;
  o.category = SafeText(JsonString(request, "category", std::string(), 256));
  o.duration_s = JsonNumber(request, "duration_s", 0.0, 0, 1e7);
  o.max_groups = JsonInt(request, "frames", int64_t{0}, 0, int64_t{1} << 40);
  const std::string host = SafeText(JsonString(request, "host", std::string(), 64));
  o.Check();
  if (take_ && take_->thread.joinable()) take_->thread.join();
  heartbeat_s_ = take->rig.heartbeat_timeout_s;
  take->node_info = {{"node", name_},
                     {"hostname", HostName()},
                     {"host", host},
                     {"controller", owner_ ? owner_->name : ""},
                     {"controller_key", owner_ ? owner_->key : ""},
                     {"handrig", HandrigVersion()},
                     {"protocol", kNodeProtocol},
                     {"clock", backend_.clock_info()},
                     {"armed_at", NowUtc()}};
  Take* t = take.get();
  auto record = backend_.record;
  const std::string name = name_;
  take->thread = std::thread([name, t, o, record]() mutable {
    o.stop = &t->stop;
    o.start_at_ns = &t->start_at;
    o.on_armed = [t] { t->armed = true; };
    o.on_status = [name, t](const RecordStatus& s) {
      spdlog::info("node '{}': {}", name, s.Line());
      std::lock_guard lock(t->mutex);
      t->latest = s;
      t->have_status = true;
    };
    try {
      const RecordResult r = record(t->rig, o);
      std::lock_guard lock(t->mutex);
      t->result = r.ToJson();
      if (!r.error.empty()) t->error = r.error;
      spdlog::info("node '{}': take '{}' stopped ({}{}): {} groups, {} complete", name, t->session, r.stop_reason,
                   t->stop_cause.empty() ? "" : ", " + t->stop_cause, r.spread.groups, r.spread.complete);
    } catch (const std::exception& e) {
      std::lock_guard lock(t->mutex);
      t->error = e.what();
      spdlog::error("node '{}': take '{}': {}", name, t->session, e.what());
    }
    std::error_code ec;
    if (t->start_at == 0 && fs::is_directory(t->dir, ec)) {
      // Stopped before the start (another host failed to arm): nothing was recorded; the part goes, so the
      // take can be tried again under the same name.
      fs::remove_all(t->dir, ec);
      spdlog::info("node '{}': take '{}' ended before its start; removed {}", name, t->session, t->dir.string());
    }
    try {
      std::lock_guard lock(t->mutex);
      nlohmann::json info = t->node_info;
      info["stopped_at"] = NowUtc();
      info["stop_cause"] = t->stop_cause;
      info["stopped_by"] = t->stopped_by;
      info["error"] = t->error;
      info["start_at_ns"] = t->start_at.load();
      if (fs::is_directory(t->dir, ec)) WriteJsonFileAtomic(t->dir / "node.json", info);
    } catch (const std::exception& e) {
      spdlog::error("node '{}': {}", name, e.what());
    }
    t->done = true;
  });
  take_ = std::move(take);
  end_seen_ = false;
  return {{"ok", true}, {"dir", take_->dir.string()}};
}

nlohmann::json NodeHandler::Status() {
  nlohmann::json s = {{"ok", true}};
  if (!take_) {
    s["state"] = "idle";
    s["disk_free_mb"] = DiskFreeMb(root_);
    return s;
  }
  const bool done = take_->done;  // read once: the answer describes one moment
  std::lock_guard lock(take_->mutex);
  s["session"] = take_->session;
  s["state"] = done                                  ? (take_->error.empty() ? "stopped" : "failed")
               : take_->start_at > 0 && take_->armed ? "recording"
               : take_->armed                        ? "armed"
                                                     : "arming";
  s["cameras"] = take_->rig.cameras.size();
  s["stop_cause"] = take_->stop_cause;
  s["stopped_by"] = take_->stopped_by;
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
  if (done && take_->result.is_object()) s["result"] = take_->result;
  if (done) end_seen_ = true;
  return s;
}

nlohmann::json NodeHandler::List(const nlohmann::json& request) {
  const std::string session = JsonString(request, "session", std::nullopt, 64);
  const fs::path dir = PartDir(session);
  nlohmann::json files = nlohmann::json::array();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return {{"ok", true}, {"exists", false}, {"dir", dir.string()}, {"files", files}};
  // Symbolic links are neither followed nor listed: a part holds what the recorder wrote, nothing it points to.
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    if (it.depth() > 8) {
      it.disable_recursion_pending();
      continue;
    }
    const fs::file_status st = it->symlink_status(ec);
    if (ec || st.type() != fs::file_type::regular) continue;
    const std::string rel = fs::relative(it->path(), dir, ec).string();
    if (ec || (rel.size() > 8 && rel.compare(rel.size() - 8, 8, ".partial") == 0)) continue;
    files.push_back({{"path", rel}, {"size", static_cast<int64_t>(it->file_size(ec))}});
    if (files.size() > 100000) ThrowInput("{}: more than 100000 files", dir.string());
  }
  if (ec) ThrowInput("{}: cannot list: {}", dir.string(), ec.message());
  const bool running = TakeRunning() && take_->session == session;
  return {{"ok", true},     {"exists", true},     {"dir", dir.string()},
          {"files", files}, {"running", running}, {"finished", fs::exists(dir / "recording.json", ec)}};
}

nlohmann::json NodeHandler::Fetch(const nlohmann::json& request, std::string* data) {
  const fs::path dir = PartDir(JsonString(request, "session", std::nullopt, 64));
  const fs::path path = Confined(dir, JsonString(request, "path", std::nullopt, 1024));
  const int64_t offset = JsonInt(request, "offset", std::nullopt, 0, INT64_MAX);
  // As read(2): at most kMaxFetchBytes per answer; the caller asks again for the rest.
  const int64_t length = std::min(JsonInt(request, "length", std::nullopt, 1, INT64_MAX), kMaxFetchBytes);
  // O_NOFOLLOW: the last component was resolved above; a link swapped in since is refused, not followed.
  // O_NONBLOCK: a FIFO is never waited on (it is refused below).
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NOFOLLOW | O_NONBLOCK);
  if (fd < 0) ThrowInput("{}: cannot read: {}", path.string(), std::strerror(errno));
  struct Close {
    int fd;
    ~Close() { ::close(fd); }
  } close_fd{fd};
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) ThrowInput("{}: not a regular file", path.string());
  const int64_t size = st.st_size;
  if (offset > size) ThrowInput("{}: offset {} beyond its {} bytes", path.string(), offset, size);
  data->resize(static_cast<size_t>(std::min(length, size - offset)));
  size_t got = 0;
  while (got < data->size()) {
    const ssize_t n = ::pread(fd, data->data() + got, data->size() - got, offset + static_cast<int64_t>(got));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0)
      ThrowInput("{}: read failed at {}: {}", path.string(), offset + got,
                 n < 0 ? std::strerror(errno) : "end of file");
    got += static_cast<size_t>(n);
  }
  return {{"ok", true}, {"size", size}, {"offset", offset}, {"length", data->size()}};
}

// ---------------------------------------------------------------------------------------------------------
// The service: a ROUTER socket (CURVE server unless insecure), the ZAP handler that admits controller keys.

namespace {

class NodeService {
 public:
  explicit NodeService(const NodeOptions& options)
      : options_(options),
        handler_(options, NodeBackend::Real()),
        socket_(context_, zmq::socket_type::router),
        zap_(context_, zmq::socket_type::rep) {
    if (!options.insecure) {
      RequireCurve("node");
      keys_ = ReadSecretKeyFile(options.key_file);
      for (const auto& k : ReadAuthorizedKeys(options.authorized_keys)) allowed_.insert(k);
      // The ZAP handler must be bound before the server socket: without one, CURVE admits every client.
      zap_.set(zmq::sockopt::linger, 0);
      zap_.bind("inproc://zeromq.zap.01");
      socket_.set(zmq::sockopt::curve_server, 1);
      uint8_t secret[32];
      HR_CHECK(zmq_z85_decode(secret, keys_.secret_key.c_str()) != nullptr);
      socket_.set(zmq::sockopt::curve_secretkey, zmq::const_buffer(secret, sizeof(secret)));
      socket_.set(zmq::sockopt::zap_domain, "handrig");
    }
    ApplyNodeSocketLimits(socket_);
    socket_.set(zmq::sockopt::router_mandatory, 0);
    const std::string endpoint = TcpEndpoint(options.listen, true);
    try {
      socket_.bind(endpoint);
    } catch (const zmq::error_t& e) {
      ThrowInput("--listen {}: cannot listen: {}", options.listen, e.what());
    }
    endpoint_ = socket_.get(zmq::sockopt::last_endpoint);
    spdlog::info("node '{}' listening on {} (root {}, {}, handrig {}, protocol {}, clock {})", handler_.name(),
                 endpoint_, fs::canonical(options.root).string(),
                 options.insecure ? "INSECURE: no keys, loopback only"
                                  : fmt::format("CURVE key {}, {} controller key(s) allowed",
                                                KeyLabel(keys_.public_key), allowed_.size()),
                 HandrigVersion(), kNodeProtocol, ClockSourceInfo().value("source", "none"));
    if (!options.ready_file.empty()) {
      std::ofstream out(options.ready_file.string() + ".partial");
      out << endpoint_ << "\n";
      out.close();
      fs::rename(options.ready_file.string() + ".partial", options.ready_file);
    }
  }

  void Serve() {
    auto last_loop = Clock::now();
    std::optional<Clock::time_point> signalled;
    while (true) {
      if (options_.stop && options_.stop->load() && !signalled) {
        signalled = Clock::now();
        spdlog::info("node '{}': stopping (signal)", handler_.name());
        handler_.StopForSignal();
      }
      // After a signal, a take's end is told to its controller before the node goes (at most 10 s).
      if (signalled && (!handler_.Busy() || Clock::now() - *signalled > std::chrono::seconds(10))) break;
      zmq::pollitem_t items[] = {{socket_.handle(), 0, ZMQ_POLLIN, 0}, {zap_.handle(), 0, ZMQ_POLLIN, 0}};
      PollOrSignal(items, options_.insecure ? 1 : 2, std::chrono::milliseconds(50));
      const auto now = Clock::now();
      // A node that was itself frozen (SIGSTOP, swapped out) does not blame its controller for the freeze.
      if (now - last_loop > std::chrono::milliseconds(1000)) handler_.ForgiveSilence();
      last_loop = now;
      if (!options_.insecure) ServeZap();
      for (int i = 0; i < 64 && ServeOne(); ++i) {
      }
      handler_.Tick();
    }
  }

 private:
  // One message from the ROUTER: [routing id, frames...]. False when none was waiting.
  bool ServeOne() {
    zmq::message_t identity;
    if (!socket_.recv(identity, zmq::recv_flags::dontwait)) return false;
    const int64_t t1 = HostNowNs();
    std::vector<std::string> frames;
    std::string peer_key;
    bool more = identity.more();
    size_t count = 0;
    while (more) {
      zmq::message_t part;
      if (!socket_.recv(part)) break;
      more = part.more();
      if (count++ == 0 && !options_.insecure) {
        // The key the ZAP handler admitted (its user id): whoever sent this frame holds its secret.
        try {
          const char* user = part.gets("User-Id");
          peer_key = user ? user : "";
        } catch (const zmq::error_t&) {
          peer_key.clear();
        }
      }
      if (frames.size() < kMaxRequestFrames) frames.emplace_back(static_cast<const char*>(part.data()), part.size());
    }
    if (count == 0) return true;                              // a routing id alone: nothing to answer
    if (!options_.insecure && peer_key.empty()) return true;  // cannot happen with ZAP; dropped if it does
    const NodeWireReply reply = handler_.Handle(peer_key, frames, t1);
    zmq::message_t id(identity.data(), identity.size());
    if (!socket_.send(id, zmq::send_flags::sndmore | zmq::send_flags::dontwait)) return true;
    if (reply.data) {
      socket_.send(zmq::buffer(reply.head), zmq::send_flags::sndmore | zmq::send_flags::dontwait);
      socket_.send(zmq::buffer(*reply.data), zmq::send_flags::dontwait);
    } else {
      socket_.send(zmq::buffer(reply.head), zmq::send_flags::dontwait);
    }
    return true;
  }

  // ZAP (RFC 27): version, request id, domain, address, routing id, mechanism, credentials (the client's
  // 32-byte public key for CURVE). Answered 200 with the key as user id, or 400.
  void ServeZap() {
    for (int n = 0; n < 64; ++n) {
      std::vector<zmq::message_t> parts;
      zmq::message_t first;
      if (!zap_.recv(first, zmq::recv_flags::dontwait)) return;
      bool more = first.more();
      parts.push_back(std::move(first));
      while (more && parts.size() < 16) {
        zmq::message_t p;
        if (!zap_.recv(p)) break;
        more = p.more();
        parts.push_back(std::move(p));
      }
      while (more) {
        zmq::message_t p;
        if (!zap_.recv(p)) break;
        more = p.more();
      }
      std::string status = "400", text = "unknown key", user;
      const std::string request_id = parts.size() > 1 ? parts[1].to_string() : "";
      const std::string address = parts.size() > 3 ? SafeText(parts[3].to_string()) : "?";
      if (parts.size() >= 7 && parts[0].to_string() == "1.0" && parts[5].to_string() == "CURVE" &&
          parts[6].size() == 32) {
        char z85[41] = {};
        zmq_z85_encode(z85, static_cast<const uint8_t*>(parts[6].data()), 32);
        if (allowed_.count(z85)) {
          status = "200";
          text = "OK";
          user = z85;
        } else {
          const auto now = Clock::now();
          if (now - last_refusal_log_ > std::chrono::seconds(1)) {
            spdlog::warn("node '{}': refused a client at {} with key {} (not in {})", handler_.name(), address,
                         KeyLabel(z85), options_.authorized_keys.string());
            last_refusal_log_ = now;
          }
        }
      }
      zap_.send(zmq::buffer(std::string("1.0")), zmq::send_flags::sndmore);
      zap_.send(zmq::buffer(request_id), zmq::send_flags::sndmore);
      zap_.send(zmq::buffer(status), zmq::send_flags::sndmore);
      zap_.send(zmq::buffer(text), zmq::send_flags::sndmore);
      zap_.send(zmq::buffer(user), zmq::send_flags::sndmore);
      zap_.send(zmq::buffer(std::string()), zmq::send_flags::none);
    }
  }

  NodeOptions options_;
  NodeHandler handler_;
  zmq::context_t context_;
  zmq::socket_t socket_;
  zmq::socket_t zap_;
  std::string endpoint_;
  CurveKeyPair keys_;
  std::set<std::string> allowed_;
  Clock::time_point last_refusal_log_{};
};

}  // namespace

void RunNodeService(const NodeOptions& options) {
  options.Check();
  NodeService service(options);
  service.Serve();
}

}  // namespace handrig
