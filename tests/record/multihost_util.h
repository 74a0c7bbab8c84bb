// What the multi-host process tests share: child processes killed by PID, node processes on 127.0.0.x (with
// CURVE keys made by `handrig-record keygen`, or --insecure), rig configs over them, the controller's command.
#pragma once

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "tests/test_util.h"

extern char** environ;

namespace handrig::mh {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

// A child process, killed with SIGKILL and reaped in every path out of a test unless it already exited.
class Process {
 public:
  Process(const std::vector<std::string>& args, const fs::path& log) {
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    const int rc = posix_spawn(&pid_, args[0].c_str(), &actions, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    REQUIRE(rc == 0);
  }
  ~Process() { Kill(SIGKILL); }
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;
  void Signal(int sig) const {
    if (pid_ > 0) kill(pid_, sig);
  }
  void Kill(int sig) {
    if (pid_ <= 0) return;
    kill(pid_, sig);
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
  }
  // True while it runs (not exited, not killed).
  bool Alive() {
    if (pid_ <= 0) return false;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      exit_status_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      pid_ = -1;
      return false;
    }
    return true;
  }
  // The exit status, or -1 when it ran past the timeout (then it is killed).
  int Wait(std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (pid_ > 0) {
      int status = 0;
      const pid_t r = waitpid(pid_, &status, WNOHANG);
      if (r == pid_) {
        pid_ = -1;
        exit_status_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
        return exit_status_;
      }
      if (std::chrono::steady_clock::now() > deadline) {
        Kill(SIGKILL);
        return -1;
      }
      std::this_thread::sleep_for(20ms);
    }
    return exit_status_;
  }
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  int exit_status_ = -1;
};

inline std::string Exe() { return (test::BinDir() / "handrig-record").string(); }

template <typename F>
bool WaitFor(F condition, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!condition()) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(20ms);
  }
  return true;
}

// A key pair made by `handrig-record keygen`: the secret key file and its .pub beside it.
struct KeyFiles {
  fs::path secret, pub;
};
inline KeyFiles MakeKey(const fs::path& dir, const std::string& name) {
  fs::create_directories(dir / "keys");
  const fs::path secret = dir / "keys" / name;
  std::string out;
  const int rc = test::Run(Exe() + " keygen " + secret.string() + " --comment " + name, &out);
  INFO(out);
  REQUIRE(rc == 0);
  return {secret, fs::path(secret.string() + ".pub")};
}

// A node process: `handrig-record node --listen IP:PORT --root ROOT` (port 0: any free one, read back), with
// its own key and the controller keys it allows, or --insecure.
struct Node {
  std::string name, ip;
  fs::path root, log;
  std::string address;  // IP:PORT it listens on
  std::optional<KeyFiles> key;
  fs::path authorized;  // the controller public keys it serves (with key)
  std::unique_ptr<Process> process;

  std::vector<std::string> Args(const fs::path& ready, int port) const {
    std::vector<std::string> args = {Exe(),          "node",        "--listen", ip + ":" + std::to_string(port),
                                     "--root",       root.string(), "--name",   name,
                                     "--ready-file", ready.string()};
    if (key) {
      args.insert(args.end(), {"--key", key->secret.string(), "--authorized-keys", authorized.string()});
    } else {
      args.push_back("--insecure");
    }
    return args;
  }
  void Start(const fs::path& dir, int port = 0, const std::vector<std::string>& extra = {}) {
    fs::create_directories(root);
    const fs::path ready = dir / (name + ".ready");
    fs::remove(ready);
    std::vector<std::string> args = Args(ready, port);
    args.insert(args.end(), extra.begin(), extra.end());
    process = std::make_unique<Process>(args, log);
    const bool up = WaitFor([&] { return fs::exists(ready) || !process->Alive(); }, 15s);
    INFO(test::ReadFile(log));
    REQUIRE(up);
    REQUIRE(fs::exists(ready));
    std::string endpoint = test::ReadFile(ready);
    endpoint.erase(endpoint.find_last_not_of("\n") + 1);
    address = endpoint.substr(6);  // tcp://
  }
  int port() const { return std::stoi(address.substr(address.rfind(':') + 1)); }
};

// The keys of a secured rig: the controller's, and each node's (which allows the controller's public key).
struct RigKeys {
  KeyFiles controller;
};

inline std::vector<Node> MakeNodes(const test::TempDir& dir, const std::vector<std::string>& names,
                                   const RigKeys* keys = nullptr) {
  std::vector<Node> nodes;
  int ip = 2;
  for (const auto& n : names) {
    Node node;
    node.name = n;
    node.ip = "127.0.0." + std::to_string(ip++);
    node.root = dir / ("root_" + n);
    node.log = dir / (n + ".log");
    if (keys) {
      node.key = MakeKey(dir.path(), "node_" + n);
      node.authorized = keys->controller.pub;
    }
    nodes.push_back(std::move(node));
  }
  return nodes;
}

// A rig config over `nodes`: `cameras` synthetic cameras per host named <host>00.., software sync; with the
// nodes' public keys and the controller's key when they have keys.
inline std::string RigText(const std::vector<Node>& nodes, int cameras, const std::string& codec, double segment_s,
                           const std::string& extra_rig = "", int width = 160, int height = 120,
                           const RigKeys* keys = nullptr) {
  std::string t = "[rig]\nname = \"mh\"\nsync = \"software\"\nfps = 30\n" + extra_rig + "[output]\ncodec = \"" + codec +
                  "\"\nsegment_s = " + std::to_string(segment_s) +
                  "\n[disk]\nmin_free_mb = 1\nmax_used_percent = 100\n[defaults]\nbackend = \"synthetic\"\nwidth = " +
                  std::to_string(width) + "\nheight = " + std::to_string(height) + "\n";
  if (keys) t += "[security]\ncontroller_key = \"" + keys->controller.secret.string() + "\"\n";
  for (const auto& n : nodes) {
    t += "[[hosts]]\nname = \"" + n.name + "\"\naddress = \"" + n.address + "\"\n";
    if (n.key) t += "public_key = \"" + n.key->pub.string() + "\"\n";
  }
  for (const auto& n : nodes)
    t += "[[cameras]]\nname = \"" + n.name + "\"\ncount = " + std::to_string(cameras) + "\nhost = \"" + n.name + "\"\n";
  return t;
}

inline std::vector<std::string> RecordArgs(const test::TempDir& dir, const std::string& session, double duration) {
  return {Exe(),
          "record",
          "--config",
          (dir / "rig.toml").string(),
          "--out",
          (dir / "take").string(),
          "--catalog",
          (dir / "c.db").string(),
          "--session",
          session,
          "--duration",
          std::to_string(duration),
          "--summary-json",
          (dir / "summary.json").string()};
}

}  // namespace handrig::mh
