// Benchmark of multi-host recording: 50 synthetic cameras, 320x240 Mono8, 30 fps, software sync, spread over
// 5 node processes on this machine (loopback 127.0.0.2-6) against the same 50 on one in-process recorder, raw
// and FFV1: drops, complete groups, the controller's CPU (the take, and the gather separately), the nodes' CPU,
// and the group time spread (max - min host timestamp of a group; across hosts on the controller's clock).
// Every row states the load average when it started.
// Usage: bench_capture_multihost [--seconds S] [--cameras N] [--nodes N] [--codecs raw,ffv1] [--out DIR]
//                                [--json PATH]
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "capture/record/controller.h"
#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"

extern char** environ;

using namespace handrig;
namespace fs = std::filesystem;

namespace {

double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_utime.tv_usec * 1e-6 + u.ru_stime.tv_sec + u.ru_stime.tv_usec * 1e-6;
}

double ProcessCpuSeconds(pid_t pid) {  // utime + stime of another process (/proc/PID/stat)
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t close = text.rfind(')');
  if (close == std::string::npos) return 0;
  std::istringstream rest(text.substr(close + 2));
  std::string field;
  double utime = 0, stime = 0;
  for (int i = 3; i <= 15 && rest >> field; ++i) {
    if (i == 14) utime = std::stod(field);
    if (i == 15) stime = std::stod(field);
  }
  return (utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

double Load1() {
  double load = 0;
  getloadavg(&load, 1);
  return load;
}

struct NodeProcess {
  pid_t pid = -1;
  std::string address;
  ~NodeProcess() {
    if (pid > 0) {
      kill(pid, SIGTERM);
      int status = 0;
      waitpid(pid, &status, 0);
    }
  }
};

std::unique_ptr<NodeProcess> StartNode(const fs::path& exe, const std::string& ip, const fs::path& root,
                                       const fs::path& dir, const std::string& name) {
  auto node = std::make_unique<NodeProcess>();
  fs::create_directories(root);
  const fs::path ready = dir / (name + ".ready"), log = dir / (name + ".log");
  const std::string listen = ip + ":0", root_s = root.string(), ready_s = ready.string();
  std::vector<const char*> argv = {exe.c_str(),    "node",   "--listen",   listen.c_str(), "--root",
                                   root_s.c_str(), "--name", name.c_str(), "--ready-file", ready_s.c_str(),
                                   "--log-level",  "warn",   "--insecure", nullptr};
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, 1, 2);
  if (posix_spawn(&node->pid, exe.c_str(), &actions, nullptr, const_cast<char**>(argv.data()), environ) != 0) {
    std::cerr << "cannot start " << exe << "\n";
    std::exit(1);
  }
  posix_spawn_file_actions_destroy(&actions);
  for (int i = 0; i < 1500 && !fs::exists(ready); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  std::ifstream in(ready);
  std::string endpoint;
  std::getline(in, endpoint);
  if (endpoint.size() < 7) {
    std::cerr << name << " did not start (see " << log << ")\n";
    std::exit(1);
  }
  node->address = endpoint.substr(6);
  return node;
}

RigConfig Rig(int cameras, const std::string& codec, const std::vector<std::string>& hosts,
              const std::vector<std::string>& addresses) {
  RigConfig rig;
  rig.name = "bench";
  rig.sync = "software";
  rig.fps = 30;
  rig.codec = codec;
  rig.segment_s = 60;
  rig.queue_frames = 90;
  rig.disk.min_free_mb = 512;
  rig.disk.max_used_percent = 98;
  for (size_t h = 0; h < hosts.size(); ++h) rig.hosts.push_back({hosts[h], addresses[h], ""});
  for (int i = 0; i < cameras; ++i) {
    CameraSettings c;
    c.name = fmt::format("syn{:02d}", i);
    c.backend = "synthetic";
    c.id = std::to_string(i);
    c.width = 320;
    c.height = 240;
    c.trigger = "software";
    if (!hosts.empty()) c.host = hosts[i * hosts.size() / cameras];
    rig.cameras.push_back(c);
  }
  return rig;
}

struct Row {
  std::string setup, codec;
  double load = 0, stored_percent = 0, controller_cpu_percent = -1, gather_s = -1, nodes_cpu_cores = 0;
  double process_cpu_cores = 0;
  int64_t drops = 0, groups = 0, complete = 0;
  double spread_median_us = 0, spread_p99_us = 0, spread_max_us = 0;
  nlohmann::json ToJson() const {
    return {{"setup", setup},
            {"codec", codec},
            {"load1", load},
            {"stored_percent", stored_percent},
            {"drops", drops},
            {"groups", groups},
            {"complete_groups", complete},
            {"controller_cpu_percent", controller_cpu_percent},
            {"gather_s", gather_s},
            {"nodes_cpu_cores", nodes_cpu_cores},
            {"process_cpu_cores", process_cpu_cores},
            {"spread_us", {{"median", spread_median_us}, {"p99", spread_p99_us}, {"max", spread_max_us}}}};
  }
};

int64_t Drops(const nlohmann::json& cameras) {
  int64_t d = 0;
  for (const auto& c : cameras)
    d += c.value("queue_drops", int64_t{0}) + c.value("skipped", int64_t{0}) + c.value("write_drops", int64_t{0});
  return d;
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 5;
  int cameras = 50, nodes_n = 5;
  std::string codecs = "raw,ffv1", json_path;
  fs::path out = fs::temp_directory_path() / fmt::format("bench_multihost_{}", getpid());
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&] {
      if (i + 1 >= argc) {
        std::cerr << a << " needs a value\n";
        std::exit(1);
      }
      return std::string(argv[++i]);
    };
    if (a == "--seconds")
      seconds = std::stod(next());
    else if (a == "--cameras")
      cameras = std::stoi(next());
    else if (a == "--nodes")
      nodes_n = std::stoi(next());
    else if (a == "--codecs")
      codecs = next();
    else if (a == "--out")
      out = next();
    else if (a == "--json")
      json_path = next();
    else {
      std::cerr << "usage: bench_capture_multihost [--seconds S] [--cameras N] [--nodes N] [--codecs raw,ffv1] "
                   "[--out DIR] [--json PATH]\n";
      return 1;
    }
  }
  spdlog::set_level(spdlog::level::warn);
  const fs::path exe = fs::canonical("/proc/self/exe").parent_path().parent_path() / "bin" / "handrig-record";
  if (!fs::exists(exe)) {
    std::cerr << exe << " is missing: build handrig-record\n";
    return 1;
  }
  fs::create_directories(out);
  std::vector<std::unique_ptr<NodeProcess>> nodes;
  std::vector<std::string> hosts, addresses;
  for (int n = 0; n < nodes_n; ++n) {
    hosts.push_back(fmt::format("pc{}", n));
    nodes.push_back(
        StartNode(exe, fmt::format("127.0.0.{}", 2 + n), out / fmt::format("root{}", n), out, hosts.back()));
    addresses.push_back(nodes.back()->address);
  }
  std::vector<Row> rows;
  std::stringstream codec_list(codecs);
  std::string codec;
  int run = 0;
  while (std::getline(codec_list, codec, ',')) {
    {  // one recorder, in this process
      Row r;
      r.setup = "1 recorder";
      r.codec = codec;
      r.load = Load1();
      RecordOptions o;
      o.out_dir = out / fmt::format("single{}", run);
      o.session_name = "single";
      o.max_groups = static_cast<int64_t>(seconds * 30);
      o.on_status = [](const RecordStatus&) {};
      const double cpu0 = CpuSeconds();
      const RecordResult res = Record(Rig(cameras, codec, {}, {}), o);
      r.process_cpu_cores = (CpuSeconds() - cpu0) / res.elapsed_s;
      const nlohmann::json j = res.ToJson();
      r.drops = Drops(j["cameras"]);
      r.groups = res.spread.groups;
      r.complete = res.spread.complete;
      int64_t written = 0;
      for (const auto& c : res.final_status.cameras) written += c.written;
      r.stored_percent = 100.0 * written / (static_cast<double>(cameras) * o.max_groups);
      r.spread_median_us = res.spread.median_us;
      r.spread_p99_us = res.spread.p99_us;
      r.spread_max_us = res.spread.max_us;
      rows.push_back(r);
      fs::remove_all(o.out_dir);
    }
    {  // the same cameras over the nodes; the controller in this process
      Row r;
      r.setup = fmt::format("{} nodes", nodes_n);
      r.codec = codec;
      r.load = Load1();
      MultiHostOptions o;
      o.out_dir = out / fmt::format("take{}", run);
      o.session_name = fmt::format("take{}", run);
      o.max_groups = static_cast<int64_t>(seconds * 30);
      o.on_status = [](const std::vector<HostStatus>&) {};
      std::vector<double> node_cpu0;
      for (const auto& n : nodes) node_cpu0.push_back(ProcessCpuSeconds(n->pid));
      const MultiHostResult res = RecordMultiHost(Rig(cameras, codec, hosts, addresses), o);
      for (size_t i = 0; i < nodes.size(); ++i) r.nodes_cpu_cores += ProcessCpuSeconds(nodes[i]->pid) - node_cpu0[i];
      r.nodes_cpu_cores /= res.elapsed_s;
      r.controller_cpu_percent = 100.0 * res.controller_cpu_s / res.elapsed_s;
      int64_t written = 0;
      for (const auto& h : res.hosts) {
        r.drops += Drops(h.result.value("cameras", nlohmann::json::array()));
        for (const auto& c : h.result.value("cameras", nlohmann::json::array()))
          written += c.value("written", int64_t{0});
      }
      r.stored_percent = 100.0 * written / (static_cast<double>(cameras) * o.max_groups);
      const auto g0 = std::chrono::steady_clock::now();
      GatherOptions g;
      const GatherResult gathered = GatherTake(o.out_dir, g);
      r.gather_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - g0).count();
      r.groups = gathered.spread.groups;
      r.complete = gathered.spread.complete;
      r.spread_median_us = gathered.spread.median_us;
      r.spread_p99_us = gathered.spread.p99_us;
      r.spread_max_us = gathered.spread.max_us;
      rows.push_back(r);
      fs::remove_all(o.out_dir);
      for (int n = 0; n < nodes_n; ++n) fs::remove_all(out / fmt::format("root{}", n) / o.session_name);
    }
    ++run;
  }
  nodes.clear();
  fs::remove_all(out);
  std::printf("%d synthetic cameras 320x240 Mono8, 30 fps, software sync, %.0f s (%lld groups)\n", cameras, seconds,
              static_cast<long long>(seconds * 30));
  std::printf(
      "| setup | codec | load | frames stored %% | drops | complete groups | controller CPU %% (take) | gather s | "
      "nodes / recorder CPU (cores) | group spread median / p99 / max (us) "
      "|\n|---|---|---|---|---|---|---|---|---|---|\n");
  nlohmann::json all = nlohmann::json::array();
  for (const auto& r : rows) {
    std::printf("| %s | %s | %.1f | %.1f | %lld | %lld / %lld | %s | %s | %.2f | %.0f / %.0f / %.0f |\n",
                r.setup.c_str(), r.codec.c_str(), r.load, r.stored_percent, static_cast<long long>(r.drops),
                static_cast<long long>(r.complete), static_cast<long long>(r.groups),
                r.controller_cpu_percent < 0 ? "-" : fmt::format("{:.2f}", r.controller_cpu_percent).c_str(),
                r.gather_s < 0 ? "-" : fmt::format("{:.1f}", r.gather_s).c_str(),
                r.setup == "1 recorder" ? r.process_cpu_cores : r.nodes_cpu_cores, r.spread_median_us, r.spread_p99_us,
                r.spread_max_us);
    all.push_back(r.ToJson());
  }
  if (!json_path.empty()) {
    std::ofstream j(json_path);
    j << nlohmann::json{{"cameras", cameras}, {"seconds", seconds}, {"nodes", nodes_n}, {"rows", all}}.dump(2) << "\n";
  }
  return 0;
}
