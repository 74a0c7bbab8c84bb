// The controller <-> node protocol of multi-host recording (docs/recording.md, "Several capture PCs"):
// versioned JSON messages over ZeroMQ (DEALER at the controller, ROUTER at the node), the request client,
// the clock-offset filter, the rig config as a message, and what a node says about its clock.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <zmq.hpp>

#include "capture/record/rig_config.h"

namespace handrig {

// Bumped on any change of a message's meaning; a peer speaking another version is refused.
constexpr int kNodeProtocol = 1;
// The rig config schema (2: [[hosts]] and camera.host). Controller and node must agree.
constexpr int kRigConfigSchema = 2;
// handrig's version (CMake's project version).
const char* HandrigVersion();

// A message of `type` with the protocol field set.
nlohmann::json NodeMessage(const std::string& type);
// Throws InputError naming `peer` when the message is not of this protocol version (both versions named).
void CheckProtocol(const nlohmann::json& message, const std::string& peer);

// "ADDR:PORT" -> "tcp://ADDR:PORT" (IPv4 address or host name, port 0..65535; 0 only where `allow_any_port`).
std::string TcpEndpoint(const std::string& address, bool allow_any_port = false);

// zmq::poll that returns 0 when a signal interrupts it (the caller's loop checks its stop flag).
int PollOrSignal(zmq::pollitem_t* items, size_t count, std::chrono::milliseconds timeout);

// One reply: its JSON and, for file chunks, the bytes that came with it.
struct NodeReply {
  nlohmann::json body;
  std::string data;
};

// The controller's end of one node: requests with a sequence number; a reply to an earlier (timed-out)
// request is discarded. One thread uses a client at a time.
class NodeClient {
 public:
  NodeClient(zmq::context_t& context, const std::string& endpoint, std::string controller_id);
  // Sends `request` (type set by NodeMessage) and waits up to timeout_ms for its reply; nullopt on timeout.
  // A reply of another protocol version throws InputError naming `peer`.
  std::optional<NodeReply> Call(nlohmann::json request, int timeout_ms, const std::string& peer);
  const std::string& endpoint() const { return endpoint_; }

 private:
  zmq::socket_t socket_;
  std::string endpoint_;
  std::string controller_id_;
  int64_t seq_ = 0;
};

// One round trip of a status request: t0 sent and t3 received on the controller's clock, t1 received and t2
// sent on the node's (CLOCK_REALTIME, ns).
struct ClockSample {
  int64_t t0 = 0, t1 = 0, t2 = 0, t3 = 0;
  int64_t offset_ns() const { return ((t1 - t0) + (t2 - t3)) / 2; }  // node clock - controller clock
  int64_t rtt_ns() const { return (t3 - t0) - (t2 - t1); }
};

// NTP's minimum-delay filter: of the samples of the last `window_ns`, the one with the shortest round trip
// gives the offset (queueing delays only ever lengthen a round trip and skew its offset).
class ClockFilter {
 public:
  explicit ClockFilter(int64_t window_ns = 4'000'000'000) : window_ns_(window_ns) {}
  void Add(const ClockSample& sample);
  bool empty() const { return samples_.empty(); }
  ClockSample best() const;  // HR_CHECK: not empty
  size_t size() const { return samples_.size(); }

 private:
  int64_t window_ns_;
  std::deque<ClockSample> samples_;
};

// What disciplines this host's clock: {"source": "ptp4l+phc2sys" | "chronyd" | "ntpd" | "systemd-timesyncd" |
// "none", "synchronised": kernel says so (adjtimex), "maxerror_us", "esterror_us", "ptp_devices": N}.
nlohmann::json ClockSourceInfo();

// The rig config as a message (every key ReadRigConfig knows, cameras expanded) and back (checked).
nlohmann::json RigToJson(const RigConfig& rig);
RigConfig RigFromJson(const nlohmann::json& j);  // InputError naming the key

// The cameras of one host as a single-host rig (hosts cleared): what that host's node records.
RigConfig HostRig(const RigConfig& rig, const std::string& host);

// Writes `j` (indented, any bytes escaped) to path.partial, then renames it over `path`: a reader sees the old
// file or the whole new one. InputError naming `path` when the write fails (disk full).
void WriteJsonFileAtomic(const std::filesystem::path& path, const nlohmann::json& j);

}  // namespace handrig
