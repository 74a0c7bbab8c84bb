#include "capture/record/node_protocol.h"

#include <sys/timex.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <set>

#include "core/error.h"
#include "core/safe_text.h"

#ifndef HANDRIG_VERSION
#error "HANDRIG_VERSION must be defined by the build (capture/CMakeLists.txt)"
#endif

namespace handrig {

namespace fs = std::filesystem;

const char* HandrigVersion() { return HANDRIG_VERSION; }

nlohmann::json NodeMessage(const std::string& type) { return {{"protocol", kNodeProtocol}, {"type", type}}; }

void CheckProtocol(const nlohmann::json& m, const std::string& peer) {
  if (!m.is_object() || !m.contains("protocol") || !m["protocol"].is_number_integer())
    ThrowInput("{}: not a handrig node message (no protocol field): {}", peer, m.dump().substr(0, 200));
  const int theirs = m["protocol"].get<int>();
  if (theirs != kNodeProtocol)
    ThrowInput("{}: speaks node protocol {} (handrig {}); this handrig {} speaks protocol {}", peer, theirs,
               m.value("version", std::string("unknown")), HandrigVersion(), kNodeProtocol);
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

NodeClient::NodeClient(zmq::context_t& context, const std::string& endpoint, std::string controller_id)
    : socket_(context, zmq::socket_type::dealer), endpoint_(endpoint), controller_id_(std::move(controller_id)) {
  socket_.set(zmq::sockopt::linger, 0);
  // A node that went away and came back (restarted) is reconnected quickly.
  socket_.set(zmq::sockopt::reconnect_ivl, 100);
  socket_.set(zmq::sockopt::reconnect_ivl_max, 1000);
  // Requests to a node that is not there are not queued up for later delivery.
  socket_.set(zmq::sockopt::immediate, 1);
  socket_.connect(endpoint_);
}

std::optional<NodeReply> NodeClient::Call(nlohmann::json request, int timeout_ms, const std::string& peer) {
  const int64_t seq = ++seq_;
  request["protocol"] = kNodeProtocol;
  request["seq"] = seq;
  request["controller"] = controller_id_;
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
    try {
      reply.body = nlohmann::json::parse(head.to_string());
    } catch (const nlohmann::json::exception& e) {
      ThrowInput("{}: a reply that is not JSON: {}", peer, e.what());
    }
    CheckProtocol(reply.body, peer);
    if (reply.body.value("seq", int64_t{-1}) != seq) continue;  // the late reply of an earlier request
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
  for (const auto& h : rig.hosts) hosts.push_back({{"name", h.name}, {"address", h.address}, {"root", h.root}});
  return {{"schema", kRigConfigSchema},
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
}

RigConfig RigFromJson(const nlohmann::json& j) {
  try {
    if (j.at("schema").get<int>() != kRigConfigSchema)
      ThrowInput("rig: config schema {} differs from this handrig's {}", j.at("schema").get<int>(), kRigConfigSchema);
    RigConfig rig;
    rig.name = j.at("name").get<std::string>();
    rig.sync = j.at("sync").get<std::string>();
    rig.fps = j.at("fps").get<double>();
    rig.codec = j.at("codec").get<std::string>();
    rig.mjpeg_quality = j.at("mjpeg_quality").get<int>();
    rig.segment_s = j.at("segment_s").get<double>();
    rig.queue_frames = j.at("queue_frames").get<int>();
    rig.writer_threads = j.at("writer_threads").get<int>();
    rig.sync_tolerance_ms = j.at("sync_tolerance_ms").get<double>();
    rig.stall_timeout_s = j.at("stall_timeout_s").get<double>();
    rig.heartbeat_timeout_s = j.at("heartbeat_timeout_s").get<double>();
    rig.disk.min_free_mb = j.at("disk").at("min_free_mb").get<double>();
    rig.disk.max_used_percent = j.at("disk").at("max_used_percent").get<double>();
    for (const auto& c : j.at("cameras")) {
      CameraSettings s;
      s.name = c.at("name").get<std::string>();
      s.backend = c.at("backend").get<std::string>();
      s.id = c.at("id").get<std::string>();
      s.replay_camera = c.at("replay_camera").get<std::string>();
      s.width = c.at("width").get<int>();
      s.height = c.at("height").get<int>();
      s.pixel_format = c.at("pixel_format").get<std::string>();
      s.fps = c.at("fps").get<double>();
      s.trigger = c.at("trigger").get<std::string>();
      s.trigger_source = c.at("trigger_source").get<std::string>();
      s.buffers = c.at("buffers").get<int>();
      s.replay_paced = c.at("replay_paced").get<bool>();
      s.host = c.at("host").get<std::string>();
      if (c.contains("exposure_us")) s.exposure_us = c["exposure_us"].get<double>();
      if (c.contains("gain")) s.gain = c["gain"].get<double>();
      rig.cameras.push_back(s);
    }
    for (const auto& h : j.at("hosts"))
      rig.hosts.push_back(
          {h.at("name").get<std::string>(), h.at("address").get<std::string>(), h.at("root").get<std::string>()});
    rig.Check();
    return rig;
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("rig: malformed rig message: {}", e.what());
  }
}

RigConfig HostRig(const RigConfig& rig, const std::string& host) {
  RigConfig part = rig;
  part.hosts.clear();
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
