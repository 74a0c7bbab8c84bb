#include "capture/record/node_protocol.h"

#include <fcntl.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <sys/timex.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>

#include "core/error.h"
#include "core/paths.h"
#include "core/safe_text.h"

#ifndef HANDRIG_VERSION
#error "HANDRIG_VERSION must be defined by the build (capture/CMakeLists.txt)"
#endif

namespace handrig {

namespace fs = std::filesystem;

const char* HandrigVersion() { return HANDRIG_VERSION; }

nlohmann::json NodeMessage(const std::string& type) { return {{"protocol", kNodeProtocol}, {"type", type}}; }

void CheckProtocol(const nlohmann::json& m, const std::string& peer) {
  const auto it = m.is_object() ? m.find("protocol") : m.end();
  if (!m.is_object() || it == m.end() || !it->is_number_integer())
    ThrowInput("{}: not a handrig node message (no protocol field): {}", peer, SafeText(m.dump().substr(0, 200)));
  const int64_t theirs = it->get<int64_t>();
  if (theirs != kNodeProtocol) {
    const auto v = m.find("version");
    ThrowInput("{}: speaks node protocol {} (handrig {}); this handrig {} speaks protocol {}", peer, theirs,
               v != m.end() && v->is_string() ? SafeText(v->get<std::string>()).substr(0, 64) : "unknown",
               HandrigVersion(), kNodeProtocol);
  }
}

bool CurveAvailable() { return zmq_has("curve") == 1; }

void RequireCurve(const std::string& what) {
  if (!CurveAvailable())
    ThrowInput(
        "{}: this libzmq has no CURVE security (zmq_has(\"curve\") is false; Debian's libzmq5 is built with "
        "libsodium): install a libzmq with CURVE, or run loopback-only with --insecure",
        what);
}

bool IsZ85Key(const std::string& text) {
  if (text.size() != 40) return false;
  uint8_t bin[32];
  return zmq_z85_decode(bin, text.c_str()) != nullptr;
}

CurveKeyPair MakeCurveKeyPair() {
  RequireCurve("keygen");
  char pub[41] = {}, sec[41] = {};
  HR_CHECK(zmq_curve_keypair(pub, sec) == 0, "zmq_curve_keypair failed: {}", zmq_strerror(zmq_errno()));
  return {pub, sec};
}

namespace {

void WriteNew(const fs::path& path, const std::string& text, mode_t mode) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, mode);
  if (fd < 0)
    ThrowInput("{}: cannot create: {}{}", path.string(), std::strerror(errno),
               errno == EEXIST ? " (an existing key is never overwritten: remove it first)" : "");
  const bool ok = ::fchmod(fd, mode) == 0 && ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size());
  const int err = errno;
  ::close(fd);
  if (!ok) {
    ::unlink(path.c_str());
    ThrowInput("{}: cannot write: {}", path.string(), std::strerror(err));
  }
}

// The first word of the first line that is neither blank nor a comment, and the rest of the lines' words.
std::vector<std::string> KeyWords(const fs::path& path, const std::string& what) {
  const std::string text = ReadFileBytes(path, what);
  if (text.size() > (1 << 20)) ThrowInput("{}: {} bytes: not a key file", path.string(), text.size());
  std::vector<std::string> words;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string line = text.substr(pos, end - pos);
    pos = end + 1;
    const size_t a = line.find_first_not_of(" \t\r");
    if (a == std::string::npos || line[a] == '#') continue;
    const size_t b = line.find_first_of(" \t\r", a);
    words.push_back(line.substr(a, b == std::string::npos ? std::string::npos : b - a));
  }
  return words;
}

}  // namespace

void WriteKeyPair(const fs::path& path, const CurveKeyPair& keys, const std::string& comment) {
  HR_CHECK(IsZ85Key(keys.public_key) && IsZ85Key(keys.secret_key));
  const fs::path pub = path.string() + ".pub";
  if (fs::exists(fs::symlink_status(pub)))
    ThrowInput("{}: exists (an existing key is never overwritten: remove it first)", pub.string());
  WriteNew(path, "# handrig CURVE secret key: keep it private (mode 0600)\n" + keys.secret_key + "\n", 0600);
  WriteNew(pub, keys.public_key + (comment.empty() ? "" : " " + comment) + "\n", 0644);
}

CurveKeyPair ReadSecretKeyFile(const fs::path& path) {
  RequireCurve(path.string());
  ExpectFile(path, "secret key");
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) ThrowInput("{}: cannot read: {}", path.string(), std::strerror(errno));
  if (st.st_mode & 077)
    ThrowInput("{}: permissions {:04o} are too open: a secret key must be readable by its owner only (chmod 600 {})",
               path.string(), st.st_mode & 0777, path.string());
  const auto words = KeyWords(path, "secret key");
  if (words.size() != 1 || !IsZ85Key(words[0]))
    ThrowInput("{}: not a handrig secret key file (one 40-character Z85 key; handrig-record keygen makes them)",
               path.string());
  char pub[41] = {};
  if (zmq_curve_public(pub, words[0].c_str()) != 0)
    ThrowInput("{}: not a CURVE secret key: {}", path.string(), zmq_strerror(zmq_errno()));
  return {pub, words[0]};
}

std::string ReadPublicKeyFile(const fs::path& path) {
  const auto words = KeyWords(path, "public key");
  if (words.size() != 1 || !IsZ85Key(words[0]))
    ThrowInput("{}: not a public key file (one 40-character Z85 key and a comment, as keygen's .pub)", path.string());
  return words[0];
}

std::vector<std::string> ReadAuthorizedKeys(const fs::path& path) {
  const auto words = KeyWords(path, "authorized keys");
  for (size_t i = 0; i < words.size(); ++i)
    if (!IsZ85Key(words[i]))
      ThrowInput("{}: key {} ('{}') is not a 40-character Z85 public key", path.string(), i + 1,
                 SafeText(words[i]).substr(0, 48));
  if (words.empty()) ThrowInput("{}: lists no key", path.string());
  return words;
}

std::string KeyLabel(const std::string& public_key) { return public_key.substr(0, 8) + "..."; }

ControllerCredentials NewControllerCredentials(std::optional<CurveKeyPair> key) {
  uint8_t bytes[16];
  size_t got = 0;
  while (got < sizeof(bytes)) {
    const ssize_t n = getrandom(bytes + got, sizeof(bytes) - got, 0);
    HR_CHECK(n > 0 || errno == EINTR, "getrandom failed: {}", std::strerror(errno));
    if (n > 0) got += static_cast<size_t>(n);
  }
  ControllerCredentials c;
  for (uint8_t b : bytes) c.token += fmt::format("{:02x}", b);
  char host[256] = {};
  gethostname(host, sizeof(host) - 1);
  c.name = fmt::format("{}:{}", host, getpid());
  c.key = std::move(key);
  return c;
}

namespace {

void SetCurveKey(zmq::socket_t& socket, int option, const std::string& z85) {
  uint8_t bin[32];
  HR_CHECK(z85.size() == 40 && zmq_z85_decode(bin, z85.c_str()), "not a Z85 key");
  if (zmq_setsockopt(socket.handle(), option, bin, sizeof(bin)) != 0)
    ThrowBug(fmt::format("zmq_setsockopt({}): {}", option, zmq_strerror(zmq_errno())));
}

}  // namespace

void ApplyNodeSocketLimits(zmq::socket_t& socket) {
  socket.set(zmq::sockopt::maxmsgsize, kMaxRequestBytes);
  socket.set(zmq::sockopt::handshake_ivl, kHandshakeMs);
  // ZMTP heartbeats: a peer that vanished (cable, power) is dropped, its queue with it.
  socket.set(zmq::sockopt::heartbeat_ivl, 1000);
  socket.set(zmq::sockopt::heartbeat_timeout, 5000);
  socket.set(zmq::sockopt::heartbeat_ttl, 5000);
  // Replies to a peer that does not read (a fetch answer is up to 8 MB) are dropped beyond this, not queued
  // without bound; a controller has one request in flight per connection.
  socket.set(zmq::sockopt::sndhwm, 16);
  socket.set(zmq::sockopt::rcvhwm, 256);
  socket.set(zmq::sockopt::tcp_keepalive, 1);
  socket.set(zmq::sockopt::linger, 0);
}

void ApplyControllerSocketLimits(zmq::socket_t& socket) {
  socket.set(zmq::sockopt::maxmsgsize, kMaxReplyBytes);
  socket.set(zmq::sockopt::handshake_ivl, kHandshakeMs);
  socket.set(zmq::sockopt::heartbeat_ivl, 1000);
  socket.set(zmq::sockopt::heartbeat_timeout, 5000);
  socket.set(zmq::sockopt::tcp_keepalive, 1);
  socket.set(zmq::sockopt::linger, 0);
}

std::string TcpEndpoint(const std::string& address, bool allow_any_port) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == address.size() ||
      address.find_first_not_of("0123456789", colon + 1) != std::string::npos || address.size() - colon > 6)
    ThrowInput("address '{}': not ADDR:PORT", address);
  const long port = std::stol(address.substr(colon + 1));
  if (port > 65535 || (port == 0 && !allow_any_port))
    ThrowInput("address '{}': port {} is out of range", address, port);
  const std::string host = address.substr(0, colon);
  return "tcp://" + host + ":" + (port == 0 ? std::string("*") : std::to_string(port));
}

int PollOrSignal(zmq::pollitem_t* items, size_t count, std::chrono::milliseconds timeout) {
  try {
    return zmq::poll(items, count, timeout);
  } catch (const zmq::error_t& e) {
    if (e.num() == EINTR) return 0;
    throw;
  }
}

NodeClient::NodeClient(zmq::context_t& context, const std::string& endpoint, const ControllerCredentials& credentials,
                       const std::string& node_public_key)
    : socket_(context, zmq::socket_type::dealer),
      monitor_(context, zmq::socket_type::pair),
      endpoint_(endpoint),
      token_(credentials.token),
      name_(credentials.name) {
  ApplyControllerSocketLimits(socket_);
  // A node that went away and came back (restarted) is reconnected quickly.
  socket_.set(zmq::sockopt::reconnect_ivl, 100);
  socket_.set(zmq::sockopt::reconnect_ivl_max, 1000);
  // Requests to a node that is not there are not queued up for later delivery.
  socket_.set(zmq::sockopt::immediate, 1);
  secure_ = credentials.key.has_value();
  if (credentials.key) {
    if (node_public_key.empty()) ThrowInput("{}: the rig names no public_key for this node", endpoint);
    SetCurveKey(socket_, ZMQ_CURVE_SERVERKEY, node_public_key);
    SetCurveKey(socket_, ZMQ_CURVE_PUBLICKEY, credentials.key->public_key);
    SetCurveKey(socket_, ZMQ_CURVE_SECRETKEY, credentials.key->secret_key);
  }
  // The handshake's outcome, for messages that say why a node does not answer.
  static std::atomic<int64_t> monitors{0};
  const std::string monitor_endpoint = fmt::format("inproc://handrig-monitor-{}-{}", getpid(), ++monitors);
  if (zmq_socket_monitor(socket_.handle(), monitor_endpoint.c_str(),
                         ZMQ_EVENT_HANDSHAKE_SUCCEEDED | ZMQ_EVENT_HANDSHAKE_FAILED_AUTH |
                             ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL | ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL) != 0)
    ThrowBug(std::string("zmq_socket_monitor: ") + zmq_strerror(zmq_errno()));
  monitor_.set(zmq::sockopt::linger, 0);
  monitor_.connect(monitor_endpoint);
  socket_.connect(endpoint_);
}

NodeClient::~NodeClient() { zmq_socket_monitor(socket_.handle(), nullptr, 0); }

std::string NodeClient::HandshakeProblem() {
  while (true) {
    zmq::message_t event;
    if (!monitor_.recv(event, zmq::recv_flags::dontwait)) break;
    uint16_t id = 0;
    uint32_t value = 0;
    if (event.size() >= 6) {
      std::memcpy(&id, event.data(), 2);
      std::memcpy(&value, static_cast<const char*>(event.data()) + 2, 4);
    }
    while (event.more()) {
      zmq::message_t rest;
      if (!monitor_.recv(rest, zmq::recv_flags::dontwait) || !rest.more()) break;
    }
    if (id == ZMQ_EVENT_HANDSHAKE_SUCCEEDED) {
      handshake_ok_ = true;
      handshake_problem_.clear();
    } else if (id == ZMQ_EVENT_HANDSHAKE_FAILED_AUTH) {
      handshake_problem_ =
          fmt::format("the node refused this controller's key (status {}: not in its --authorized-keys)", value);
    } else if (id == ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL || id == ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL) {
      handshake_problem_ =
          secure_ ? fmt::format(
                        "the security handshake failed (ZeroMQ protocol error 0x{:x}): the node's key is not "
                        "the rig's public_key for it, or the node runs without keys",
                        value)
                  : fmt::format(
                        "the handshake failed (ZeroMQ protocol error 0x{:x}): the node uses keys; name them "
                        "in the rig ([security] controller_key, each host's public_key)",
                        value);
    }
  }
  return handshake_problem_;
}

std::optional<NodeReply> NodeClient::Call(nlohmann::json request, int timeout_ms, const std::string& peer) {
  HandshakeProblem();  // drains the monitor's events: libzmq's I/O thread must never wait on a full monitor
  const int64_t seq = ++seq_;
  request["protocol"] = kNodeProtocol;
  request["seq"] = seq;
  request["controller"] = token_;
  request["controller_name"] = name_;
  request["version"] = HandrigVersion();
  const std::string text = request.dump();
  if (!socket_.send(zmq::buffer(text), zmq::send_flags::dontwait)) {
    // No connection yet (immediate): wait for it within the timeout.
    zmq::pollitem_t out{socket_.handle(), 0, ZMQ_POLLOUT, 0};
    if (PollOrSignal(&out, 1, std::chrono::milliseconds(timeout_ms)) <= 0) return std::nullopt;
    if (!socket_.send(zmq::buffer(text), zmq::send_flags::dontwait)) return std::nullopt;
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (true) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    zmq::pollitem_t in{socket_.handle(), 0, ZMQ_POLLIN, 0};
    if (left.count() <= 0 || PollOrSignal(&in, 1, left) <= 0) return std::nullopt;
    zmq::message_t head;
    if (!socket_.recv(head, zmq::recv_flags::dontwait)) continue;
    NodeReply reply;
    while (head.more()) {  // a file chunk's bytes come as a second frame
      zmq::message_t part;
      if (!socket_.recv(part)) break;
      reply.data.append(static_cast<const char*>(part.data()), part.size());
      if (!part.more()) break;
    }
    reply.body = nlohmann::json::parse(head.to_string(), nullptr, /*allow_exceptions=*/false);
    if (reply.body.is_discarded() || !reply.body.is_object()) ThrowInput("{}: a reply that is not a JSON object", peer);
    CheckProtocol(reply.body, peer);
    const auto s = reply.body.find("seq");
    if (s == reply.body.end() || !s->is_number_integer() || s->get<int64_t>() != seq)
      continue;  // the late reply of an earlier request
    return reply;
  }
}

void ClockFilter::Add(const ClockSample& sample) {
  samples_.push_back(sample);
  while (!samples_.empty() && samples_.front().t3 < sample.t3 - window_ns_) samples_.pop_front();
}

ClockSample ClockFilter::best() const {
  HR_CHECK(!samples_.empty());
  return *std::min_element(samples_.begin(), samples_.end(),
                           [](const ClockSample& a, const ClockSample& b) { return a.rtt_ns() < b.rtt_ns(); });
}

nlohmann::json ClockSourceInfo() {
  // The daemons that discipline clocks, by their process names.
  std::set<std::string> running;
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator("/proc", ec)) {
    const std::string pid = entry.path().filename().string();
    if (pid.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream comm(entry.path() / "comm");
    std::string name;
    if (std::getline(comm, name)) running.insert(name);
  }
  std::string source = "none";
  if (running.count("ptp4l")) {
    source = running.count("phc2sys") ? "ptp4l+phc2sys" : "ptp4l";
  } else {
    for (const char* daemon : {"chronyd", "ntpd", "systemd-timesyn", "openntpd"})
      if (running.count(daemon)) {
        source = std::string(daemon) == "systemd-timesyn" ? "systemd-timesyncd" : daemon;
        break;
      }
  }
  int ptp_devices = 0;
  for (const auto& entry : fs::directory_iterator("/dev", ec))
    if (entry.path().filename().string().rfind("ptp", 0) == 0) ++ptp_devices;
  timex tx{};
  const int state = adjtimex(&tx);
  const bool synchronised = state != -1 && state != TIME_ERROR && !(tx.status & STA_UNSYNC);
  return {{"source", source},
          {"synchronised", synchronised},
          {"maxerror_us", state == -1 ? -1 : tx.maxerror},
          {"esterror_us", state == -1 ? -1 : tx.esterror},
          {"ptp_devices", ptp_devices}};
}

std::string JsonString(const nlohmann::json& m, const char* key, const std::optional<std::string>& fallback,
                       size_t max_size) {
  const auto it = m.find(key);
  if (it == m.end()) {
    if (fallback) return *fallback;
    ThrowInput("'{}': missing", key);
  }
  if (!it->is_string()) ThrowInput("'{}': must be a string, not {}", key, it->type_name());
  const std::string& v = it->get_ref<const std::string&>();
  if (v.size() > max_size) ThrowInput("'{}': {} bytes, at most {}", key, v.size(), max_size);
  if (v.find('\0') != std::string::npos) ThrowInput("'{}': contains a NUL character", key);
  return v;
}

int64_t JsonInt(const nlohmann::json& m, const char* key, std::optional<int64_t> fallback, int64_t min, int64_t max) {
  const auto it = m.find(key);
  if (it == m.end()) {
    if (fallback) return *fallback;
    ThrowInput("'{}': missing", key);
  }
  if (!it->is_number_integer()) ThrowInput("'{}': must be an integer, not {}", key, it->type_name());
  if (it->is_number_unsigned() && it->get<uint64_t>() > static_cast<uint64_t>(INT64_MAX))
    ThrowInput("'{}': {} is out of range {}..{}", key, it->get<uint64_t>(), min, max);
  const int64_t v = it->get<int64_t>();
  if (v < min || v > max) ThrowInput("'{}': {} is out of range {}..{}", key, v, min, max);
  return v;
}

double JsonNumber(const nlohmann::json& m, const char* key, std::optional<double> fallback, double min, double max) {
  const auto it = m.find(key);
  if (it == m.end()) {
    if (fallback) return *fallback;
    ThrowInput("'{}': missing", key);
  }
  if (!it->is_number()) ThrowInput("'{}': must be a number, not {}", key, it->type_name());
  const double v = it->get<double>();
  if (!std::isfinite(v) || v < min || v > max) ThrowInput("'{}': {} is out of range [{}, {}]", key, v, min, max);
  return v;
}

bool JsonBool(const nlohmann::json& m, const char* key, std::optional<bool> fallback) {
  const auto it = m.find(key);
  if (it == m.end()) {
    if (fallback) return *fallback;
    ThrowInput("'{}': missing", key);
  }
  if (!it->is_boolean()) ThrowInput("'{}': must be true or false, not {}", key, it->type_name());
  return it->get<bool>();
}

int JsonDepth(std::string_view text) {
  int depth = 0, deepest = 0;
  bool in_string = false, escaped = false;
  for (const char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      deepest = std::max(deepest, ++depth);
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return deepest;
}

nlohmann::json RigToJson(const RigConfig& rig) {
  nlohmann::json cams = nlohmann::json::array();
  for (const auto& c : rig.cameras) {
    nlohmann::json j = {{"name", c.name},
                        {"backend", c.backend},
                        {"id", c.id},
                        {"replay_camera", c.replay_camera},
                        {"width", c.width},
                        {"height", c.height},
                        {"pixel_format", c.pixel_format},
                        {"fps", c.fps},
                        {"trigger", c.trigger},
                        {"trigger_source", c.trigger_source},
                        {"buffers", c.buffers},
                        {"replay_paced", c.replay_paced},
                        {"host", c.host}};
    if (c.exposure_us) j["exposure_us"] = *c.exposure_us;
    if (c.gain) j["gain"] = *c.gain;
    cams.push_back(j);
  }
  nlohmann::json hosts = nlohmann::json::array();
  for (const auto& h : rig.hosts)
    hosts.push_back({{"name", h.name}, {"address", h.address}, {"public_key", h.public_key}});
  nlohmann::json j = {
      {"schema", kRigConfigSchema},
      {"name", rig.name},
      {"sync", rig.sync},
      {"fps", rig.fps},
      {"codec", rig.codec},
      {"mjpeg_quality", rig.mjpeg_quality},
      {"segment_s", rig.segment_s},
      {"queue_frames", rig.queue_frames},
      {"writer_threads", rig.writer_threads},
      {"sync_tolerance_ms", rig.sync_tolerance_ms},
      {"stall_timeout_s", rig.stall_timeout_s},
      {"heartbeat_timeout_s", rig.heartbeat_timeout_s},
      {"disk", {{"min_free_mb", rig.disk.min_free_mb}, {"max_used_percent", rig.disk.max_used_percent}}},
      {"cameras", cams},
      {"hosts", hosts}};
  // The path of the controller's secret key (never the key): a later `gather` connects as the same controller.
  if (!rig.controller_key.empty()) j["controller_key"] = rig.controller_key;
  return j;
}

namespace {

const nlohmann::json& Member(const nlohmann::json& j, const char* key, nlohmann::json::value_t type) {
  const auto it = j.find(key);
  if (it == j.end()) ThrowInput("'{}': missing", key);
  if (it->type() != type)
    ThrowInput("'{}': must be an {}, not {}", key, type == nlohmann::json::value_t::array ? "array" : "object",
               it->type_name());
  return *it;
}

int IntField(const nlohmann::json& j, const char* key) {
  return static_cast<int>(JsonInt(j, key, std::nullopt, INT32_MIN, INT32_MAX));
}
double NumField(const nlohmann::json& j, const char* key) { return JsonNumber(j, key, std::nullopt, -1e300, 1e300); }

}  // namespace

RigConfig RigFromJson(const nlohmann::json& j) {
  try {
    if (!j.is_object()) ThrowInput("not an object");
    const int64_t schema = JsonInt(j, "schema", std::nullopt, INT32_MIN, INT32_MAX);
    if (schema != kRigConfigSchema)
      ThrowInput("config schema {} differs from this handrig's {}", schema, kRigConfigSchema);
    RigConfig rig;
    rig.name = JsonString(j, "name");
    rig.sync = JsonString(j, "sync");
    rig.fps = NumField(j, "fps");
    rig.codec = JsonString(j, "codec");
    rig.mjpeg_quality = IntField(j, "mjpeg_quality");
    rig.segment_s = NumField(j, "segment_s");
    rig.queue_frames = IntField(j, "queue_frames");
    rig.writer_threads = IntField(j, "writer_threads");
    rig.sync_tolerance_ms = NumField(j, "sync_tolerance_ms");
    rig.stall_timeout_s = NumField(j, "stall_timeout_s");
    rig.heartbeat_timeout_s = NumField(j, "heartbeat_timeout_s");
    const nlohmann::json& disk = Member(j, "disk", nlohmann::json::value_t::object);
    rig.disk.min_free_mb = NumField(disk, "min_free_mb");
    rig.disk.max_used_percent = NumField(disk, "max_used_percent");
    const nlohmann::json& cameras = Member(j, "cameras", nlohmann::json::value_t::array);
    if (cameras.size() > 64) ThrowInput("'cameras': {} cameras; a session holds at most 64", cameras.size());
    for (const auto& c : cameras) {
      if (!c.is_object()) ThrowInput("'cameras': an entry that is not an object");
      CameraSettings s;
      s.name = JsonString(c, "name");
      s.backend = JsonString(c, "backend");
      s.id = JsonString(c, "id");
      s.replay_camera = JsonString(c, "replay_camera");
      s.width = IntField(c, "width");
      s.height = IntField(c, "height");
      s.pixel_format = JsonString(c, "pixel_format");
      s.fps = NumField(c, "fps");
      s.trigger = JsonString(c, "trigger");
      s.trigger_source = JsonString(c, "trigger_source");
      s.buffers = IntField(c, "buffers");
      s.replay_paced = JsonBool(c, "replay_paced");
      s.host = JsonString(c, "host");
      if (c.contains("exposure_us")) s.exposure_us = NumField(c, "exposure_us");
      if (c.contains("gain")) s.gain = NumField(c, "gain");
      rig.cameras.push_back(s);
    }
    const nlohmann::json& hosts = Member(j, "hosts", nlohmann::json::value_t::array);
    if (hosts.size() > 256) ThrowInput("'hosts': {} hosts", hosts.size());
    for (const auto& h : hosts) {
      if (!h.is_object()) ThrowInput("'hosts': an entry that is not an object");
      // take.json of protocol 1 named a root per host: not read (a node keeps its parts under its own --root).
      rig.hosts.push_back({JsonString(h, "name"), JsonString(h, "address"), JsonString(h, "public_key", "")});
    }
    rig.controller_key = JsonString(j, "controller_key", "");
    rig.Check();
    return rig;
  } catch (const InputError& e) {
    ThrowInput("rig: malformed rig message: {}", e.what());
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("rig: malformed rig message: {}", e.what());
  }
}

RigConfig HostRig(const RigConfig& rig, const std::string& host) {
  RigConfig part = rig;
  part.hosts.clear();
  part.controller_key.clear();
  part.cameras.clear();
  for (auto c : rig.cameras)
    if (c.host == host) {
      c.host.clear();
      part.cameras.push_back(c);
    }
  return part;
}

void WriteJsonFileAtomic(const fs::path& path, const nlohmann::json& j) {
  const fs::path tmp = path.string() + ".partial";
  {
    std::ofstream out(tmp);
    out << DumpJson(j, 2) << "\n";
    if (!out) ThrowInput("{}: cannot write (disk full?)", path.string());
  }
  fs::rename(tmp, path);
}

}  // namespace handrig
