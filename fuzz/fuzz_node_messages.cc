// libFuzzer: the capture node's message handler (capture/record/node.h, NodeHandler::Handle), the code every
// byte a peer sends reaches. One input is a conversation: messages split at 0x1e, a message's frames at 0x1f;
// a message that starts with 0x01 comes from a second key. A fresh handler per input, rooted in a scratch
// folder that holds a session part (a file, a link out of it, a nested folder); a recorder that arms at once
// and runs until stopped, cameras that open when synthetic: no device, no footage.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "capture/record/node.h"
#include "capture/record/node_protocol.h"
#include "core/error.h"

namespace {

namespace fs = std::filesystem;
using namespace handrig;

const fs::path& Root() {
  static const fs::path root = [] {
    const fs::path base = fs::exists("/dev/shm") ? fs::path("/dev/shm") : fs::temp_directory_path();
    const fs::path r = base / ("handrig-fuzz-node-" + std::to_string(::getpid()));
    fs::create_directories(r / "s1" / "cameras" / "c0");
    std::ofstream(r / "s1" / "a.txt") << "0123456789";
    std::ofstream(r / "s1" / "cameras" / "c0" / "motion_000.csv") << "group_index,frame_id\n0,0\n";
    std::error_code ec;
    fs::create_symlink("/etc/hostname", r / "s1" / "link", ec);
    return r;
  }();
  return root;
}

NodeBackend Backend() {
  NodeBackend b;
  b.record = [](const RigConfig&, const RecordOptions& o) {
    if (o.on_armed) o.on_armed();
    while (!o.stop->load()) std::this_thread::sleep_for(std::chrono::microseconds(200));
    RecordResult r;
    r.stop_reason = "signal";
    return r;
  };
  b.open_camera = [](const CameraSettings& c) {
    if (c.backend != "synthetic") ThrowInput("camera '{}': not on this fuzzer", c.name);
  };
  b.clock_info = [] { return nlohmann::json{{"source", "none"}}; };
  return b;
}

std::vector<std::string> Split(const std::string& s, char sep) {
  std::vector<std::string> parts;
  size_t pos = 0;
  while (true) {
    const size_t end = s.find(sep, pos);
    parts.push_back(s.substr(pos, end == std::string::npos ? std::string::npos : end - pos));
    if (end == std::string::npos) return parts;
    pos = end + 1;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  NodeOptions o;
  o.listen = "127.0.0.2:0";
  o.root = Root();
  o.name = "fuzz";
  o.insecure = true;
  NodeHandler handler(o, Backend());
  const std::string input(reinterpret_cast<const char*>(data), size);
  int n = 0;
  for (std::string message : Split(input, '\x1e')) {
    if (++n > 32) break;
    std::string key;
    if (!message.empty() && message[0] == '\x01') {
      key = "second-key";
      message.erase(0, 1);
    }
    const NodeWireReply reply = handler.Handle(key, Split(message, '\x1f'), 1);
    // The reply is always one JSON object: a peer can always read it.
    const nlohmann::json j = nlohmann::json::parse(reply.head, nullptr, false);
    if (j.is_discarded() || !j.is_object() || !j.contains("ok")) __builtin_trap();
    if (reply.data && static_cast<int64_t>(reply.data->size()) > kMaxFetchBytes) __builtin_trap();
    handler.Tick();
  }
  return 0;
}
