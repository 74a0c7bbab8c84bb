// The node of a multi-host rig (`handrig-record node --listen ADDR:PORT`): a long-running service on each
// capture PC that serves one controller at a time, opens its host's cameras per take and records its part of
// the session with the recorder engine (capture/record/recorder.h) into <root>/<session>/. A node whose
// controller is silent for the rig's heartbeat timeout stops the take in order and keeps its files.
// Messages: capture/record/node_protocol.h; docs/recording.md, "Several capture PCs".
#pragma once

#include <atomic>
#include <filesystem>
#include <optional>
#include <string>

namespace handrig {

struct NodeOptions {
  std::string listen;                       // ADDR:PORT to bind (port 0: any free port, see ready_file)
  std::filesystem::path root = ".";         // session parts go to <root>/<session> (a host's config root wins)
  std::string name;                         // how the node names itself (default: the host name)
  std::filesystem::path ready_file;         // written with the bound tcp:// endpoint once listening (optional)
  std::optional<double> min_free_mb;        // this host's disk limit for takes (default: the rig's disk.min_free_mb)
  const std::atomic<bool>* stop = nullptr;  // SIGINT/SIGTERM: the service ends (a running take stops in order)
  void Check() const;
};

// Serves until *options.stop. InputError when it cannot listen (the message names the address).
void RunNodeService(const NodeOptions& options);

}  // namespace handrig
