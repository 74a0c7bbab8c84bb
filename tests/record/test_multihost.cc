// Multi-host recording with real node processes on loopback addresses (127.0.0.2, .3, .4: Linux routes all of
// 127/8 to lo, so a node can listen there without `ip addr add`) and a real controller process: one session
// from three hosts, a node killed or stalled, the controller killed, a node's disk filling, a camera that is
// not on its host. Every process is started here and killed by its PID on every path out of a test.
#include <fcntl.h>
#include <fmt/format.h>
#include <signal.h>
#include <spawn.h>
#include <sys/mount.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/catalog.h"
#include "tests/record/multihost_util.h"
#include "tests/test_util.h"

using namespace handrig;
using namespace handrig::mh;
namespace fs = std::filesystem;
using namespace std::chrono_literals;

namespace {

int RunGather(const test::TempDir& dir, std::string* out) {
  return test::Run(Exe() + " gather " + (dir / "take").string() + " --catalog " + (dir / "c.db").string() +
                       " --summary-json " + (dir / "gather.json").string(),
                   out);
}

int64_t SidecarRows(const fs::path& part, const std::string& camera, int segment) {
  const fs::path p = part / SidecarPath(camera, "motion", segment);
  if (!fs::exists(p)) return 0;
  int dropped = 0;
  return static_cast<int64_t>(ReadSidecar(p, &dropped).size());
}

std::map<std::string, int64_t> ImagesPerCamera(Catalog& catalog, session_id_t session) {
  std::map<std::string, int64_t> images;
  for (const auto& cam : catalog.Cameras(session)) {
    int64_t n = 0;
    for (const auto& rec : catalog.Recordings(session))
      if (rec.camera == cam.id) n += rec.frame_count;
    images[cam.name] = n;
  }
  return images;
}

}  // namespace

TEST_CASE("three nodes x six cameras, 3 s at 30 fps: one session, every group complete", "[multihost][e2e]") {
  test::TempDir dir;
  const RigKeys keys{MakeKey(dir.path(), "controller")};
  auto nodes = MakeNodes(dir, {"pa", "pb", "pc"}, &keys);
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 6, "ffv1", 10, "", 160, 120, &keys));
  std::string out;
  REQUIRE(test::Run(Exe() + " check --config " + (dir / "rig.toml").string(), &out) == 0);
  CHECK(out.find("host 'pb'") != std::string::npos);
  Process controller(RecordArgs(dir, "e2e", 3), dir / "controller.log");
  const int rc = controller.Wait(90s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  REQUIRE(rc == 0);
  // The live status named every host with its clock offset, and the rig's total.
  CHECK(log.find("pa ") != std::string::npos);
  CHECK(log.find("clock ") != std::string::npos);
  CHECK(log.find("total      3 hosts | 18 cameras") != std::string::npos);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["stop_reason"] == "frames");
  CHECK(summary["gather"]["groups"] == 90);
  CHECK(summary["gather"]["complete_groups"] == 90);
  // One session in the catalogue: 18 cameras, 90 frames, no hole.
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("e2e");
  REQUIRE(session);
  CHECK(catalog.Cameras(session->id).size() == 18);
  CHECK(summary["registered"]["frames"] == 90);
  CHECK(summary["registered"]["images"] == 90 * 18);
  CHECK(summary["registered"]["holes"] == 0);
  // groups.csv: 90 groups, each with all 18 cameras.
  std::ifstream groups(dir / "take" / "groups.csv");
  std::string line;
  std::getline(groups, line);
  CHECK(line == "group_index,cameras,spread_us,missing");
  int rows = 0;
  while (std::getline(groups, line)) {
    ++rows;
    CHECK(line.substr(line.find(',') + 1, 3) == "18,");
  }
  CHECK(rows == 90);
  // Every file decodes with the frames the catalogue claims.
  for (const auto& rec : catalog.Recordings(session->id)) {
    CHECK(rec.frame_count == 90);
    CHECK(rec.complete);
    CHECK(CountVideoFrames(dir / "take" / rec.path) == rec.frame_count);
  }
  // Clock offsets stored per second and per host.
  const std::string clock = test::ReadFile(dir / "take" / "clock.csv");
  for (const auto& n : nodes) CHECK(clock.find("\n" + n.name + ",") != std::string::npos);
  for (auto& n : nodes) n.process->Kill(SIGTERM);

  // The other stages take it: an anipose calibration file for its 18 cameras, then 2D detections.
  std::string calib;
  int i = 0;
  for (const auto& cam : catalog.Cameras(session->id)) {
    calib += fmt::format(
        "[cam_{}]\nname = \"{}\"\nsize = [160, 120]\nmatrix = [[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, "
        "1.0]]\ndistortions = [0.0, 0.0, 0.0, 0.0, 0.0]\nrotation = [0.0, 0.0, 0.0]\ntranslation = [{}.0, 0.0, "
        "0.0]\nfisheye = false\n\n",
        i, cam.name, -100 * i);
    ++i;
  }
  test::WriteFile(dir / "calibration.toml", calib + "[metadata]\nadjusted = true\nerror = 0.2\n");
  REQUIRE(test::Run((test::BinDir() / "handrig-calibrate").string() + " import --catalog " + (dir / "c.db").string() +
                        " --session e2e --format anipose --file " + (dir / "calibration.toml").string(),
                    &out) == 0);
  fs::create_directories(dir / "pose");
  for (const auto& cam : catalog.Cameras(session->id)) {
    std::string csv = "frame,hand,joint,x,y,confidence\n";
    for (int f = 0; f < 90; ++f) csv += fmt::format("{},right,WRIST,{}.5,60.5,0.9\n", f, 40 + f % 10);
    test::WriteFile(dir / "pose" / (cam.name + ".csv"), csv);
  }
  const int import_rc =
      test::Run((test::BinDir() / "handrig-import").string() + " --catalog " + (dir / "c.db").string() +
                    " --session e2e --detections " + (dir / "pose").string(),
                &out);
  INFO(out);
  CHECK(import_rc == 0);
}

TEST_CASE("a node killed mid-take: its cameras are lost, the others go on, gather recovers its files",
          "[multihost][fault]") {
  test::TempDir dir;
  const RigKeys keys{MakeKey(dir.path(), "controller")};
  auto nodes = MakeNodes(dir, {"ka", "kb", "kc"}, &keys);
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 2, "ffv1", 1, "", 160, 120, &keys));
  Process controller(RecordArgs(dir, "killed", 5), dir / "controller.log");
  Node& kb = nodes[1];
  // Killed while it writes its third one-second segment (waited for on disk).
  REQUIRE(WaitFor([&] { return SidecarRows(kb.root / "killed", "kb00", 2) >= 5; }, 40s));
  kb.process->Kill(SIGKILL);
  const int rc = controller.Wait(60s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  CHECK(log.find("host 'kb'") != std::string::npos);
  CHECK(log.find("LOST") != std::string::npos);
  // The take ended, but the lost node's part cannot be gathered: exit 1, nothing registered.
  CHECK(rc == 1);
  CHECK(log.find("cannot gather session 'killed'") != std::string::npos);
  if (fs::exists(dir / "c.db")) {
    Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
    CHECK_FALSE(catalog.FindSession("killed"));
  }
  CHECK_FALSE(fs::exists(dir / "take" / "session.toml"));
  const auto take = nlohmann::json::parse(test::ReadFile(dir / "take" / "take.json"));
  INFO(take.dump(1));
  CHECK(take["state"] == "stopped");
  for (const auto& h : take["result"]["hosts"]) {
    if (h["host"] == "kb") {
      CHECK(h["state"] == "lost");
      CHECK(h["lost"].size() == 1);
    } else {
      CHECK(h["state"] == "stopped");
      CHECK(h["result"]["complete_groups"] == 150);
    }
  }
  // The node is back (same address and root, as after a reboot or a systemd restart): gather builds the session.
  kb.Start(dir.path(), kb.port());
  std::string out;
  const int grc = RunGather(dir, &out);
  INFO(out);
  REQUIRE(grc == 0);
  const auto gathered = nlohmann::json::parse(test::ReadFile(dir / "gather.json"));
  CHECK(gathered["gather"]["recovered_hosts"] == nlohmann::json::array({"kb"}));
  CHECK(gathered["gather"]["groups"] == 150);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("killed");
  REQUIRE(session);
  const auto images = ImagesPerCamera(catalog, session->id);
  REQUIRE(images.size() == 6);
  for (const auto& [name, n] : images) {
    INFO(name);
    if (name.rfind("kb", 0) == 0) {
      CHECK(n >= 45);  // two whole segments and a part of the third
      CHECK(n < 150);
    } else {
      CHECK(n == 150);  // the others went on
    }
  }
  // The gap is explicit: groups after the kill miss kb's cameras, and every registered image is in its file.
  const std::string groups = test::ReadFile(dir / "take" / "groups.csv");
  CHECK(groups.find(",4,") != std::string::npos);
  CHECK(groups.find("kb00;kb01") != std::string::npos);
  for (const auto& rec : catalog.Recordings(session->id))
    CHECK(CountVideoFrames(dir / "take" / rec.path) >= rec.frame_count);
}

TEST_CASE("the controller killed mid-take: nodes stop within the heartbeat timeout, gather builds the session",
          "[multihost][fault]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"ca", "cb"});
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 2, "ffv1", 10));
  Process controller(RecordArgs(dir, "orphan", 60), dir / "controller.log");
  REQUIRE(WaitFor([&] { return SidecarRows(nodes[0].root / "orphan", "ca00", 0) >= 30; }, 40s));
  controller.Kill(SIGKILL);
  const auto killed = std::chrono::steady_clock::now();
  // Each node notices the silence (3 s), stops in order (its files finalised: recording.json last).
  for (auto& n : nodes) REQUIRE(WaitFor([&] { return fs::exists(n.root / "orphan" / "recording.json"); }, 10s));
  const double stopped_after = std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  CHECK(stopped_after < 3.0 + 1.5);  // the timeout, the orderly stop and this test's polling
  for (auto& n : nodes) {
    const auto info = nlohmann::json::parse(test::ReadFile(n.root / "orphan" / "node.json"));
    CHECK(info["stop_cause"].get<std::string>().find("controller silent") != std::string::npos);
  }
  std::string out;
  const int grc = RunGather(dir, &out);
  INFO(out);
  REQUIRE(grc == 0);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("orphan");
  REQUIRE(session);
  const auto images = ImagesPerCamera(catalog, session->id);
  REQUIRE(images.size() == 4);
  for (const auto& [name, n] : images) CHECK(n >= 30);
  const auto gathered = nlohmann::json::parse(test::ReadFile(dir / "gather.json"));
  CHECK(gathered["gather"]["recovered_hosts"].empty());
  // Each node stopped on its own clock when it noticed the silence: one may have recorded a few groups more.
  // Those last groups are the only holes.
  const int64_t groups = gathered["gather"]["groups"];
  std::ifstream csv(dir / "take" / "groups.csv");
  std::string line;
  std::getline(csv, line);
  int64_t incomplete_early = 0;
  while (std::getline(csv, line)) {
    const int64_t g = std::stoll(line.substr(0, line.find(',')));
    if (g < groups - 15 && line.substr(line.find(',') + 1, 2) != "4,") ++incomplete_early;
  }
  CHECK(incomplete_early == 0);
  CHECK(gathered["registered"]["holes"].get<int64_t>() < 2 * 15);
}

TEST_CASE("a node that stalls (SIGSTOP) is marked lost within 2 s and goes on after SIGCONT", "[multihost][fault]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"sa", "sb"});
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 2, "ffv1", 10));
  Process controller(RecordArgs(dir, "stalled", 6), dir / "controller.log");
  REQUIRE(WaitFor([&] { return SidecarRows(nodes[1].root / "stalled", "sb00", 0) >= 20; }, 40s));
  nodes[1].process->Signal(SIGSTOP);
  const bool marked =
      WaitFor([&] { return test::ReadFile(dir / "controller.log").find("LOST") != std::string::npos; }, 2s);
  std::this_thread::sleep_for(500ms);
  nodes[1].process->Signal(SIGCONT);
  CHECK(marked);
  const int rc = controller.Wait(60s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  REQUIRE(rc == 0);
  CHECK(log.find("host 'sb' (" + nodes[1].address + ") answers again") != std::string::npos);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  for (const auto& h : summary["hosts"]) {
    INFO(h.dump());
    CHECK(h["state"] == "stopped");
    CHECK(h["lost"].size() == (h["host"] == "sb" ? 1u : 0u));
  }
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("stalled");
  REQUIRE(session);
  const auto images = ImagesPerCamera(catalog, session->id);
  CHECK(images.at("sa00") == 180);
  CHECK(images.at("sb00") >= 60);  // the stall costs the groups it missed, as holes
}

TEST_CASE("a node whose disk fills stops the take in order, every host's part is registered", "[multihost][fault]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"da", "db"});
  fs::create_directories(nodes[1].root);
  // A 6 MB filesystem for node db (needs root to mount).
  if (mount("tmpfs", nodes[1].root.c_str(), "tmpfs", 0, "size=6m") != 0) {
    WARN("cannot mount a small tmpfs (needs root): the full-disk node is not exercised");
    return;
  }
  struct Unmount {
    fs::path p;
    ~Unmount() { umount2(p.c_str(), MNT_DETACH); }
  } unmount{nodes[1].root};
  for (auto& n : nodes) n.Start(dir.path());
  // Raw 160x120: 2 cameras write 1.15 MB/s; the 2 MB limit is reached after about 3.5 s of the 20 s take.
  test::WriteFile(dir / "rig.toml", RigText(nodes, 2, "raw", 10));
  std::string text = test::ReadFile(dir / "rig.toml");
  text.replace(text.find("min_free_mb = 1\n"), 16, "min_free_mb = 2\n");
  test::WriteFile(dir / "rig.toml", text);
  Process controller(RecordArgs(dir, "full", 20), dir / "controller.log");
  const int rc = controller.Wait(60s);
  const std::string log = test::ReadFile(dir / "controller.log");
  INFO(log);
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["stop_reason"] == "host db: disk");
  CHECK(summary["elapsed_s"].get<double>() < 15);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("full");
  REQUIRE(session);
  const auto images = ImagesPerCamera(catalog, session->id);
  REQUIRE(images.size() == 4);
  for (const auto& [name, n] : images) CHECK(n >= 60);
  for (const auto& rec : catalog.Recordings(session->id))
    CHECK(static_cast<int64_t>(fs::file_size(dir / "take" / rec.path)) == rec.frame_count * 160 * 120);
}

TEST_CASE("check and record refuse a camera that is not on its host, naming host and camera, nothing starts",
          "[multihost][fault]") {
  test::TempDir dir;
  auto nodes = MakeNodes(dir, {"wa", "wb"});
  for (auto& n : nodes) n.Start(dir.path());
  std::string text = RigText(nodes, 1, "ffv1", 10);
  text.replace(text.find("sync = \"software\""), 17, "sync = \"free\"");
  text += "[[cameras]]\nname = \"usb\"\nbackend = \"v4l2\"\nid = \"/dev/video_not_on_wb\"\nhost = \"wb\"\n";
  test::WriteFile(dir / "rig.toml", text);
  std::string out;
  CHECK(test::Run(Exe() + " check --config " + (dir / "rig.toml").string(), &out) == 1);
  INFO(out);
  CHECK(out.find("host 'wb'") != std::string::npos);
  CHECK(out.find("camera 'usb'") != std::string::npos);
  CHECK(out.find("host 'wa'") == std::string::npos);
  CHECK(test::Run(Exe() + " record --config " + (dir / "rig.toml").string() + " --out " + (dir / "take").string() +
                      " --catalog " + (dir / "c.db").string() + " --session wrong --duration 2",
                  &out) == 1);
  CHECK(out.find("camera 'usb'") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "take"));
  for (const auto& n : nodes) CHECK_FALSE(fs::exists(n.root / "wrong"));
}

TEST_CASE("fake Aravis cameras on one node and a GigE Vision fake camera on another: one session",
          "[multihost][aravis]") {
  if (access("/usr/bin/arv-fake-gv-camera-0.8", X_OK) != 0) {
    WARN("arv-fake-gv-camera-0.8 is not installed (package aravis-tools): GigE node not exercised");
    return;
  }
  // The GigE fake needs its address on an interface (it looks the interface up): add it (root), remove it after.
  const std::string gv_ip = "127.0.0.7";
  std::string addrs;
  test::Run("ip -o addr show dev lo", &addrs);
  bool added = false;
  if (addrs.find(" " + gv_ip + "/") == std::string::npos) {
    if (test::Run("ip addr add " + gv_ip + "/8 dev lo") != 0) {
      WARN("cannot add " << gv_ip << " to lo (needs root): GigE node not exercised");
      return;
    }
    added = true;
  }
  struct AddressGuard {
    bool added;
    std::string ip;
    ~AddressGuard() {
      if (added) test::Run("ip addr del " + ip + "/8 dev lo");
    }
  } guard{added, gv_ip};
  test::TempDir dir;
  Process gv({"/usr/bin/arv-fake-gv-camera-0.8", "-i", gv_ip, "-s", "MHGV7"}, dir / "gv.log");
  auto nodes = MakeNodes(dir, {"fa", "fb"});
  for (auto& n : nodes) n.Start(dir.path());
  // The GigE fake answers software triggers at its own 25 Hz slots: 20 fps, as gige3-loopback.toml.
  std::string t =
      "[rig]\nname = \"mixed\"\nsync = \"software\"\nfps = 20\n[output]\ncodec = \"ffv1\"\nsegment_s = 10\n"
      "[disk]\nmin_free_mb = 1\nmax_used_percent = 100\n[defaults]\nwidth = 320\nheight = 240\n";
  for (const auto& n : nodes) t += "[[hosts]]\nname = \"" + n.name + "\"\naddress = \"" + n.address + "\"\n";
  t += "[[cameras]]\nname = \"fake\"\ncount = 2\nbackend = \"aravis\"\nid = \"fake:MHFA\"\nhost = \"fa\"\n";
  t += "[[cameras]]\nname = \"gv\"\nbackend = \"aravis\"\nid = \"gv:" + gv_ip + "\"\nhost = \"fb\"\n";
  t += "[[cameras]]\nname = \"syn\"\nbackend = \"synthetic\"\nhost = \"fb\"\n";
  test::WriteFile(dir / "rig.toml", t);
  // The fake camera takes a moment to listen on a loaded machine, and after a refused attempt it waits for its
  // control lease (3 s) before it takes a new controller: retry, as the single-host GigE test does. A refused
  // attempt leaves nothing on the nodes (the take did not start), so the same session name is used again.
  int rc = -1;
  for (int attempt = 0; attempt < 4 && rc != 0; ++attempt) {
    std::this_thread::sleep_for(attempt == 0 ? 1s : 4s);
    fs::remove_all(dir / "take");
    Process controller(RecordArgs(dir, "mixed", 3), dir / "controller.log");
    rc = controller.Wait(90s);
    if (rc != 0) {
      const std::string log = test::ReadFile(dir / "controller.log");
      REQUIRE(log.find("camera 'gv'") != std::string::npos);  // only the fake camera's start-up is retried
      WARN("retrying: the GigE fake camera refused");
    }
  }
  INFO(test::ReadFile(dir / "controller.log"));
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["gather"]["groups"] == 60);
  // UDP over loopback and the fakes' own timers cost a few groups on a loaded machine (explicit holes), as in
  // the single-host GigE test; a controller that loses or misgroups frames still fails.
  double load = 0;
  getloadavg(&load, 1);
  const bool busy = load >= std::thread::hardware_concurrency();
  CHECK(summary["gather"]["complete_groups"].get<int>() >= (busy ? 40 : 54));
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("mixed");
  REQUIRE(session);
  const auto images = ImagesPerCamera(catalog, session->id);
  REQUIRE(images.size() == 4);
  for (const auto& [name, n] : images) CHECK(n >= (busy ? 40 : 54));
  for (const auto& rec : catalog.Recordings(session->id))
    CHECK(CountVideoFrames(dir / "take" / rec.path) == rec.frame_count);
  gv.Kill(SIGTERM);
}

TEST_CASE("record with gather leave: footage stays on the nodes, footage.csv says where, visible files are linked",
          "[multihost][gather]") {
  test::TempDir dir;
  const RigKeys keys{MakeKey(dir.path(), "controller")};
  auto nodes = MakeNodes(dir, {"la", "lb"}, &keys);
  for (auto& n : nodes) n.Start(dir.path());
  test::WriteFile(dir / "rig.toml", RigText(nodes, 1, "ffv1", 10, "", 160, 120, &keys));
  std::vector<std::string> args = RecordArgs(dir, "left", 1);
  args.push_back("--gather");
  args.push_back("leave");
  Process controller(args, dir / "controller.log");
  const int rc = controller.Wait(60s);
  INFO(test::ReadFile(dir / "controller.log"));
  REQUIRE(rc == 0);
  const std::string footage = test::ReadFile(dir / "take" / "footage.csv");
  INFO(footage);
  CHECK(footage.rfind("path,host,address,node_path,here\n", 0) == 0);
  for (const auto& n : nodes) {  // count = 1: the camera is named as its host
    const fs::path video = dir / "take" / VideoPath(n.name, "motion", 0, "ffv1");
    CHECK(fs::is_symlink(video));
    CHECK(fs::read_symlink(video) == n.root / "left" / VideoPath(n.name, "motion", 0, "ffv1"));
    CHECK(footage.find(n.name + "," + n.address) != std::string::npos);
    CHECK(CountVideoFrames(video) == 30);
    // Sidecars are always fetched.
    CHECK_FALSE(fs::is_symlink(dir / "take" / SidecarPath(n.name, "motion", 0)));
  }
  CHECK(footage.find(",remote\n") == std::string::npos);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("left");
  REQUIRE(session);
  for (const auto& [name, n] : ImagesPerCamera(catalog, session->id)) CHECK(n == 30);
}
