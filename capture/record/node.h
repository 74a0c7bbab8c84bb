// The node of a multi-host rig (`handrig-record node --listen ADDR:PORT --root DIR`): a long-running service on
// each capture PC that serves one controller at a time, opens its host's cameras per take and records its part
// of the session with the recorder engine (capture/record/recorder.h) into DIR/<session>/. A node whose
// controller is silent for the rig's heartbeat timeout stops the take in order and keeps its files.
// Controllers authenticate with CURVE keys (an allow-list per node); a node reads and writes only under its
// root. Messages: capture/record/node_protocol.h; docs/recording.md, "Several capture PCs" and "Threat model".
#pragma once

#include <atomic>
#include <chrono>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "capture/record/recorder.h"

namespace handrig {

struct NodeOptions {
  std::string listen;                       // ADDR:PORT to bind (port 0: any free port, see ready_file)
  std::filesystem::path root = ".";         // session parts go to <root>/<session>, nowhere else
  std::string name;                         // how the node names itself (default: the host name)
  std::filesystem::path ready_file;         // written with the bound tcp:// endpoint once listening (optional)
  std::optional<double> min_free_mb;        // this host's disk limit for takes (default: the rig's disk.min_free_mb)
  const std::atomic<bool>* stop = nullptr;  // SIGINT/SIGTERM: the service ends (a running take stops in order)
  std::filesystem::path key_file;           // --key: this node's CURVE secret key (keygen; its .pub goes in the rig)
  std::filesystem::path authorized_keys;    // --authorized-keys: the controllers' public keys it serves
  bool insecure = false;                    // --insecure: no keys, no encryption; a loopback address only
  void Check() const;                       // InputError naming the option (keys are read by the service)
};

// The node's root is a directory it can write: InputError naming the path and what is wrong (missing, a
// regular file, not writable) otherwise. Checked when a node starts and by every `prepare` (check, record).
void CheckNodeRoot(const std::filesystem::path& root);

// What a node does besides answering messages: record a take, open a camera (prepare), describe its clock.
// The service uses the real ones; the fuzz target replaces them (no cameras, no recordings).
struct NodeBackend {
  std::function<RecordResult(const RigConfig&, const RecordOptions&)> record;
  std::function<void(const CameraSettings&)> open_camera;  // opens, configures and closes; InputError if not
  std::function<nlohmann::json()> clock_info;
  static NodeBackend Real();
};

// One reply: a JSON text frame and, for a fetch, the file's bytes as a second frame.
struct NodeWireReply {
  std::string head;
  std::optional<std::string> data;
};

// The node's message handler, without a socket: one multipart request (the routing frame removed) in, one
// reply out. Every field is parsed and type-checked before use; anything malformed gets an error reply,
// never an exception. `peer_key`: the CURVE public key the node authenticated (empty in insecure mode).
class NodeHandler {
 public:
  NodeHandler(const NodeOptions& options, NodeBackend backend);
  ~NodeHandler();  // a running take is stopped in order and joined
  NodeHandler(const NodeHandler&) = delete;
  NodeHandler& operator=(const NodeHandler&) = delete;

  NodeWireReply Handle(const std::string& peer_key, const std::vector<std::string>& frames, int64_t t1);
  // The heartbeat: a take whose controller is silent for the heartbeat timeout is stopped. Call often.
  void Tick();
  // The node itself was frozen (SIGSTOP, swapped out): its controller's silence meanwhile is not counted.
  void ForgiveSilence();
  // SIGINT/SIGTERM: a running take stops in order (the controller sees who stopped it).
  void StopForSignal();
  // True while a take runs, or until its controller has seen how it ended (or stopped asking).
  bool Busy() const;
  const std::string& name() const { return name_; }

 private:
  struct Take;
  struct Owner {
    std::string key, token, name;
  };
  nlohmann::json Dispatch(const std::string& type, const nlohmann::json& request, const std::string& peer_key,
                          int64_t t1, std::string* data);
  nlohmann::json Hello(const nlohmann::json& request, const std::string& peer_key, int64_t t1);
  nlohmann::json Prepare(const nlohmann::json& request);
  nlohmann::json Arm(const nlohmann::json& request);
  nlohmann::json Status();
  nlohmann::json List(const nlohmann::json& request);
  nlohmann::json Fetch(const nlohmann::json& request, std::string* data);
  std::filesystem::path PartDir(const std::string& session) const;  // <root>/<session>, checked
  std::filesystem::path Confined(const std::filesystem::path& dir, const std::string& rel) const;
  RigConfig NodeRig(const nlohmann::json& request) const;
  bool TakeRunning() const;
  void SetCause(const std::string& cause, const std::string& by);
  bool IsOwner(const std::string& peer_key, const std::string& token) const;

  NodeOptions options_;
  NodeBackend backend_;
  std::string name_;
  std::filesystem::path root_;  // canonical
  std::optional<Owner> owner_;
  std::chrono::steady_clock::time_point owner_seen_;
  double heartbeat_s_ = 3.0;  // the last take's rig.heartbeat_timeout_s
  std::unique_ptr<Take> take_;
  bool end_seen_ = true;  // the owner saw the last take's end (a status after it was done)
};

// Serves until *options.stop. InputError when it cannot start (the message names the option or path).
void RunNodeService(const NodeOptions& options);

}  // namespace handrig
