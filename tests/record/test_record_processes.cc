// Tests with processes: a recorder killed with SIGKILL and recovered, and three GigE Vision fake cameras
// (arv-fake-gv-camera-0.8) over loopback. Every process is started here and killed by PID on every path.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <thread>

#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"
#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"
#include "tests/test_util.h"

extern char** environ;

using namespace handrig;
namespace fs = std::filesystem;

namespace {

// Kills and reaps its child in every path out of a test.
class ChildGuard {
 public:
  explicit ChildGuard(pid_t pid) : pid_(pid) {}
  ~ChildGuard() { Kill(SIGKILL); }
  void Kill(int sig) {
    if (pid_ <= 0) return;
    kill(pid_, sig);
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
  }
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_;
};

RigConfig SmallRig(const std::string& backend, int cameras) {
  RigConfig rig;
  rig.name = "proc";
  rig.sync = "software";
  rig.fps = 30;
  rig.segment_s = 0.5;
  rig.disk.min_free_mb = 1;
  rig.disk.max_used_percent = 100;
  for (int i = 0; i < cameras; ++i) {
    CameraSettings c;
    c.name = "cam" + std::to_string(i);
    c.backend = backend;
    c.id = backend == "aravis" ? "fake:KILL" + std::to_string(i) : std::to_string(i);
    c.width = 160;
    c.height = 120;
    rig.cameras.push_back(c);
  }
  return rig;
}

bool HasLoopbackAddress(const std::string& address) {
  std::string out;
  test::Run("ip -o addr show dev lo", &out);
  return out.find(" " + address + "/") != std::string::npos;
}

}  // namespace

TEST_CASE("kill -9 during a recording: recover registers all but the last partial segment", "[recorder][crash]") {
  test::TempDir dir;
  const RigConfig rig = SmallRig("aravis", 3);
  RecordOptions o;
  o.out_dir = dir / "s";
  o.session_name = "crashed";
  o.duration_s = 30;
  o.on_status = [](const RecordStatus&) {};
  // The recorder runs in a child process, killed with SIGKILL while it writes its fifth segment (waited for on
  // disk: on a busy machine the writers lag the cameras, a fixed delay would kill it earlier).
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    try {
      Record(rig, o);
    } catch (...) {
    }
    _exit(0);
  }
  ChildGuard child(pid);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  auto fifth_segment_started = [&] {
    for (const auto& cam : rig.cameras)
      if (!fs::exists(dir / "s" / SidecarPath(cam.name, "motion", 4))) return false;
    return true;
  };
  while (!fifth_segment_started() && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  REQUIRE(fifth_segment_started());
  std::this_thread::sleep_for(std::chrono::milliseconds(100));  // a few frames into it
  child.Kill(SIGKILL);
  REQUIRE(fs::exists(dir / "s" / "session.toml"));
  CHECK_FALSE(fs::exists(dir / "s" / "recording.json"));
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  RegisterOptions options;
  options.allow_partial = true;
  const RegisterResult r = RegisterSessionFolder(catalog, dir / "s", options);
  INFO("frames " << r.frames << " images " << r.images << " lost " << r.lost_images);
  CHECK(r.cameras == 3);
  CHECK(r.frames >= 45);  // ~2 s at 30 fps
  const auto recs = catalog.Recordings(r.session);
  int complete_segments = 0;
  for (const auto& rec : recs) {
    if (!rec.complete) continue;
    ++complete_segments;
    const auto rows = ReadSidecar(dir / "s" / rec.sidecar_path);
    INFO(rec.path << " first group " << (rows.empty() ? -1 : rows.front().group_index) << " last "
                  << (rows.empty() ? -1 : rows.back().group_index));
    // Every segment before the last is whole: 15 frames, each decodable.
    CHECK(rec.frame_count == 15);
    CHECK(CountVideoFrames(dir / "s" / rec.path) == 15);
  }
  CHECK(complete_segments >= 3 * 3);
  // Every registered image is in its file.
  for (const auto& rec : recs) CHECK(CountVideoFrames(dir / "s" / rec.path) >= rec.frame_count);
}

TEST_CASE("three GigE Vision fake cameras over loopback record in sync", "[recorder][gige]") {
  if (access("/usr/bin/arv-fake-gv-camera-0.8", X_OK) != 0) {
    WARN("arv-fake-gv-camera-0.8 is not installed (package aravis-tools): GigE path not exercised");
    return;
  }
  // Each fake camera needs its own address on lo; add the missing ones (needs root) and remove them after.
  std::vector<std::string> added;
  struct AddressGuard {
    std::vector<std::string>* added;
    ~AddressGuard() {
      for (const auto& a : *added) test::Run("ip addr del " + a + "/8 dev lo");
    }
  } address_guard{&added};
  for (const std::string a : {"127.0.0.2", "127.0.0.3", "127.0.0.4"}) {
    if (HasLoopbackAddress(a)) continue;
    if (test::Run("ip addr add " + a + "/8 dev lo") != 0 || !HasLoopbackAddress(a)) {
      WARN("cannot add " << a << " to lo (needs root): GigE path not exercised");
      return;
    }
    added.push_back(a);
  }
  std::vector<std::unique_ptr<ChildGuard>> cameras;
  for (int n : {2, 3, 4}) {
    const std::string address = "127.0.0." + std::to_string(n);
    const std::string serial = "GV0" + std::to_string(n);
    const char* argv[] = {"arv-fake-gv-camera-0.8", "-i", address.c_str(), "-s", serial.c_str(), nullptr};
    pid_t pid = 0;
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 2, "/dev/null", O_WRONLY, 0);
    REQUIRE(posix_spawn(&pid, "/usr/bin/arv-fake-gv-camera-0.8", &actions, nullptr, const_cast<char**>(argv), environ) == 0);
    posix_spawn_file_actions_destroy(&actions);
    cameras.push_back(std::make_unique<ChildGuard>(pid));
  }
  test::TempDir dir;
  const RigConfig rig = ReadRigConfig(test::SourceDir() / "data-samples" / "rigs" / "gige3-loopback.toml");
  RecordOptions o;
  o.out_dir = dir / "s";
  o.session_name = "gige";
  o.max_groups = 60;
  o.on_status = [](const RecordStatus&) {};
  // The fake cameras take a moment to listen on a loaded machine: retry opening for a few seconds.
  RecordResult r;
  for (int attempt = 0;; ++attempt) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1000));
    try {
      r = Record(rig, o);
      break;
    } catch (const InputError& e) {
      if (attempt == 4) FAIL("the fake GigE cameras never answered: " << e.what());
      WARN("retrying: " << e.what());
    }
  }
  INFO(r.ToJson().dump(1));
  for (auto& c : cameras) c->Kill(SIGTERM);
  CHECK(r.stop_reason == "frames");
  CHECK(r.spread.groups == 60);
  // UDP over loopback on a loaded machine, and a fake that answers triggers on its own 25 Hz slots, may cost
  // a few groups; each is an explicit hole. A busy machine (load above the core count) costs more, but a
  // recorder that loses or misgroups frames still fails: at least 3/4 complete, and every delivered frame is
  // stored, dropped, rejected or past the last group, and counted as such.
  double load = 0;
  getloadavg(&load, 1);
  const bool busy = load >= std::thread::hardware_concurrency();
  CHECK(r.spread.complete >= (busy ? 45 : 54));
  if (busy && r.spread.complete < 54) WARN("load average " << load << ": " << r.spread.complete << " of 60 groups complete");
  for (const auto& c : r.final_status.cameras) {
    CHECK(c.written >= (busy ? 45 : 54));
    CHECK(c.written + c.queue_drops + c.write_drops + c.sync_rejects + c.beyond_end == c.delivered);
    CHECK(c.driver.count("n_received_packets") == 1);
    CHECK(c.driver.at("n_received_packets").get<uint64_t>() > 0);
  }
  for (size_t ci = 0; ci < rig.cameras.size(); ++ci) {
    const auto& cam = rig.cameras[ci];
    const auto rows = ReadSidecar(dir / "s" / SidecarPath(cam.name, "motion", 0));
    CHECK(CountVideoFrames(dir / "s" / VideoPath(cam.name, "motion", 0, "ffv1")) == static_cast<int64_t>(rows.size()));
    // Ids and groups advance together, except where the recorder said it rejected a frame or re-anchored.
    int64_t mismatches = 0;
    for (size_t i = 1; i < rows.size(); ++i) {
      CHECK(rows[i].group_index > rows[i - 1].group_index);
      mismatches += (rows[i].camera_frame_id - rows[i - 1].camera_frame_id + 65535) % 65535 !=
                    rows[i].group_index - rows[i - 1].group_index;
    }
    const auto& st = r.final_status.cameras[ci];
    CHECK(mismatches <= st.sync_rejects + st.resyncs);
  }
}
