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
#include <vector>
#include <zmq.hpp>

#include "capture/record/rig_config.h"

namespace handrig {

// Bumped on any change of a message's meaning; a peer speaking another version is refused.
// 2: CURVE keys, a session token instead of the controller id, no `root` on the wire.
constexpr int kNodeProtocol = 2;
// The rig config schema (2: [[hosts]] and camera.host). Controller and node must agree.
constexpr int kRigConfigSchema = 2;
// handrig's version (CMake's project version).
const char* HandrigVersion();

// A message of `type` with the protocol field set.
nlohmann::json NodeMessage(const std::string& type);
// Throws InputError naming `peer` when the message is not of this protocol version (both versions named).
void CheckProtocol(const nlohmann::json& message, const std::string& peer);

// Limits on what crosses the wire (docs/recording.md, "Threat model").
constexpr int64_t kMaxRequestBytes = 1 << 20;  // a node's inbound message (ZMQ_MAXMSGSIZE); arm is ~20 KB
constexpr int64_t kMaxFetchBytes = 8 << 20;    // one fetch answers at most this many bytes
constexpr int64_t kMaxReplyBytes = 64 << 20;   // a controller's inbound message
constexpr int kHandshakeMs = 3000;             // ZMQ_HANDSHAKE_IVL: a peer that does not finish its greeting
constexpr int kMaxJsonDepth = 32;              // nesting of a request's JSON
constexpr size_t kMaxRequestFrames = 4;        // frames of one request (a request is one)

// ZeroMQ's CURVE keys, Z85 text (40 characters). A secret key file holds the secret key; its `.pub` file
// beside it holds the public key and a comment (OpenSSH's id / id.pub).
struct CurveKeyPair {
  std::string public_key, secret_key;
};
// zmq_has("curve"); RequireCurve throws InputError naming `what` when this libzmq has no CURVE.
bool CurveAvailable();
void RequireCurve(const std::string& what);
bool IsZ85Key(const std::string& text);
CurveKeyPair MakeCurveKeyPair();
// Writes `path` (secret, mode 0600, created: an existing file is never overwritten) and `path`.pub (0644).
void WriteKeyPair(const std::filesystem::path& path, const CurveKeyPair& keys, const std::string& comment);
// Reads a secret key file (refused when group or others may read it, as OpenSSH refuses) and derives its
// public key. InputError naming the file.
CurveKeyPair ReadSecretKeyFile(const std::filesystem::path& path);
// The key of a `.pub` file (its first word).
std::string ReadPublicKeyFile(const std::filesystem::path& path);
// Public keys, one a line (first word; `#` comments and blank lines skipped), as OpenSSH's authorized_keys.
std::vector<std::string> ReadAuthorizedKeys(const std::filesystem::path& path);
// The first 8 characters of a key and an ellipsis: how messages name a key.
std::string KeyLabel(const std::string& public_key);

// The controller as its nodes know it: a token that grants control after hello (128 random bits, never shown
// to anyone), a name for messages (HOST:PID) and its CURVE keys (absent: an insecure loopback rig).
struct ControllerCredentials {
  std::string token;
  std::string name;
  std::optional<CurveKeyPair> key;
};
ControllerCredentials NewControllerCredentials(std::optional<CurveKeyPair> key);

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
// request is discarded. One thread uses a client at a time. With credentials.key the connection is CURVE
// (`node_public_key` is the node's key from the rig); without, plain (loopback only).
class NodeClient {
 public:
  NodeClient(zmq::context_t& context, const std::string& endpoint, const ControllerCredentials& credentials,
             const std::string& node_public_key);
  ~NodeClient();
  // Sends `request` (type set by NodeMessage) and waits up to timeout_ms for its reply; nullopt on timeout.
  // A reply of another protocol version, or one that is not a JSON object, throws InputError naming `peer`.
  std::optional<NodeReply> Call(nlohmann::json request, int timeout_ms, const std::string& peer);
  const std::string& endpoint() const { return endpoint_; }
  // Why the connection's handshake failed, from the socket's monitor ("" when it did not, or not yet):
  // the node refused this controller's key, or the keys do not match.
  std::string HandshakeProblem();

 private:
  zmq::socket_t socket_;
  zmq::socket_t monitor_;
  std::string endpoint_;
  std::string token_, name_;
  int64_t seq_ = 0;
  std::string handshake_problem_;
  bool handshake_ok_ = false;
  bool secure_ = false;
};

// Sets the socket limits a node's ROUTER (server) or a controller's DEALER (client) gets.
void ApplyNodeSocketLimits(zmq::socket_t& socket);
void ApplyControllerSocketLimits(zmq::socket_t& socket);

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

// Typed fields of a message object `m`: InputError naming the key when it is missing (and has no default),
// of another type, or out of range. Numbers must be finite; integers must be JSON integers.
std::string JsonString(const nlohmann::json& m, const char* key, const std::optional<std::string>& fallback = {},
                       size_t max_size = 4096);
int64_t JsonInt(const nlohmann::json& m, const char* key, std::optional<int64_t> fallback, int64_t min, int64_t max);
double JsonNumber(const nlohmann::json& m, const char* key, std::optional<double> fallback, double min, double max);
bool JsonBool(const nlohmann::json& m, const char* key, std::optional<bool> fallback = {});
// The deepest nesting of arrays and objects in JSON text (strings skipped), counted without parsing it.
int JsonDepth(std::string_view text);

// The rig config as a message (every key ReadRigConfig knows, cameras expanded) and back (checked).
nlohmann::json RigToJson(const RigConfig& rig);
RigConfig RigFromJson(const nlohmann::json& j);  // InputError naming the key

// The cameras of one host as a single-host rig (hosts cleared): what that host's node records.
RigConfig HostRig(const RigConfig& rig, const std::string& host);

// Writes `j` (indented, any bytes escaped) to path.partial, then renames it over `path`: a reader sees the old
// file or the whole new one. InputError naming `path` when the write fails (disk full).
void WriteJsonFileAtomic(const std::filesystem::path& path, const nlohmann::json& j);

}  // namespace handrig
