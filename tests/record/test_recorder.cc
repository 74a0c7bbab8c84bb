#include <catch2/catch.hpp>

#include <nlohmann/json.hpp>

#include <cstdlib>
#include <fstream>
#include <thread>

#include "capture/frame_source.h"
#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"
#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

RigConfig SyntheticRig(int cameras, const std::string& codec = "ffv1", int width = 64, int height = 48) {
  RigConfig rig;
  rig.name = "syn";
  rig.sync = "software";
  rig.fps = 30;
  rig.codec = codec;
  rig.queue_frames = 8;
  rig.stall_timeout_s = 0.5;
  rig.disk.min_free_mb = 1;
  rig.disk.max_used_percent = 100;
  for (int i = 0; i < cameras; ++i) {
    CameraSettings c;
    c.name = "syn" + std::to_string(i);
    c.backend = "synthetic";
    c.id = std::to_string(i);
    c.width = width;
    c.height = height;
    c.fps = 30;
    c.trigger = "software";
    rig.cameras.push_back(c);
  }
  return rig;
}

RecordOptions Options(const fs::path& out) {
  RecordOptions o;
  o.out_dir = out;
  o.session_name = "take";
  o.on_status = [](const RecordStatus&) {};
  return o;
}

// A sink that passes frames to the real writer, slowly or failing after a number of frames.
class TestSink : public FrameSink {
 public:
  TestSink(std::unique_ptr<FrameSink> inner, int delay_ms, int fail_after)
      : inner_(std::move(inner)), delay_ms_(delay_ms), fail_after_(fail_after) {}
  void Write(const cv::Mat& image, SidecarRow row) override {
    if (fail_after_ >= 0 && written_ >= fail_after_)
      ThrowInput("/injected/cam/motion_0000.mkv: write failed (disk full?): No space left on device");
    if (delay_ms_) std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms_));
    inner_->Write(image, row);
    ++written_;
  }
  void Close() override { inner_->Close(); }
  int64_t bytes_written() const override { return inner_->bytes_written(); }

 private:
  std::unique_ptr<FrameSink> inner_;
  int delay_ms_;
  int fail_after_;
  int written_ = 0;
};

std::vector<SidecarRow> Rows(const fs::path& dir, const std::string& cam) {
  return ReadSidecar(dir / SidecarPath(cam, "motion", 0));
}

}  // namespace

TEST_CASE("8 in-process fake Aravis cameras, software trigger, 3 s at 30 fps: groups complete or explicit holes, files decode", "[recorder][aravis]") {
  test::TempDir dir;
  const RigConfig rig = ReadRigConfig(test::SourceDir() / "data-samples/rigs/fake8.toml");
  REQUIRE(rig.cameras.size() == 8);
  CHECK(rig.cameras[7].name == "cam07");
  CHECK(rig.cameras[7].id == "fake:FAKE07");
  RecordOptions o = Options(dir / "s");
  o.max_groups = 90;
  const RecordResult r = Record(rig, o);
  INFO(r.ToJson().dump(1));
  CHECK(r.stop_reason == "frames");
  CHECK(r.error.empty());
  CHECK(r.spread.groups == 90);
  CHECK(r.elapsed_s == Approx(3.0).margin(1.0));
  // Aravis' in-process fake free-runs on its own timer in trigger mode; on a loaded machine that timer
  // overshoots slots and the fake makes fewer frames. The recorder must then leave explicit, counted holes and
  // never shift a camera: every image missing from a group is a hole, ids stay consecutive within a camera.
  int64_t missing_images = 0;
  for (size_t ci = 0; ci < rig.cameras.size(); ++ci) {
    const auto& cam = rig.cameras[ci];
    const auto rows = Rows(dir / "s", cam.name);
    int64_t id_gaps = 0;
    missing_images += 90 - static_cast<int64_t>(rows.size());
    REQUIRE(rows.size() >= 45);
    for (size_t i = 0; i < rows.size(); ++i) {
      CHECK(rows[i].position == static_cast<int64_t>(i));
      CHECK(rows[i].group_index < 90);
      if (i > 0) CHECK(rows[i].group_index > rows[i - 1].group_index);
      // 16-bit GigE-style ids (the fake camera starts near 65400 and wraps to 1); a frame not stored between
      // two rows was rejected by the grouping and counted.
      if (i > 0) id_gaps += (rows[i].camera_frame_id - rows[i - 1].camera_frame_id + 65535) % 65535 - 1;
    }
    const auto& status = r.final_status.cameras[ci];
    CHECK(id_gaps <= status.sync_rejects + status.missing);
    CHECK(CountVideoFrames(dir / "s" / VideoPath(cam.name, "motion", 0, "ffv1")) == static_cast<int64_t>(rows.size()));
  }
  CHECK(r.spread.holes == missing_images);
  for (const auto& c : r.final_status.cameras) {
    CHECK(c.queue_drops == 0);
    CHECK(c.missing == 0);
    // Every frame the camera delivered is stored, or counted as rejected or past the last group.
    CHECK(c.written + c.sync_rejects + c.beyond_end == c.delivered);
  }
  double load = 0;
  getloadavg(&load, 1);
  if (load < std::thread::hardware_concurrency()) {
    CHECK(r.spread.complete >= 88);  // a machine that keeps up: (nearly) every group complete
  } else {
    // Busy machine: the fakes' own timers slip, but a grouping that shifts or splits cameras (every group
    // incomplete) still fails here.
    CHECK(r.spread.complete >= 45);
    if (r.spread.complete < 90)
      WARN("load average " << load << ": " << r.spread.complete << " of 90 groups complete, " << r.spread.holes
                           << " explicit holes");
  }
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const RegisterResult reg = RegisterSessionFolder(catalog, dir / "s", {});
  CHECK(reg.frames >= 89);
  CHECK(reg.images + reg.holes == reg.frames * 8);
  CHECK(reg.holes <= r.spread.holes);
}

TEST_CASE("a writer that falls behind drops frames, counts them and leaves explicit holes", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(4);
  rig.queue_frames = 4;
  RecordOptions o = Options(dir / "s");
  o.max_groups = 60;
  o.open_sink = [](const fs::path& d, const CameraSettings& c, const RigConfig& r) -> std::unique_ptr<FrameSink> {
    auto inner = MakeSegmentWriter(d, c, r);
    return std::make_unique<TestSink>(std::move(inner), c.name == "syn2" ? 70 : 0, -1);
  };
  const RecordResult r = Record(rig, o);
  INFO(r.ToJson().dump(1));
  const auto& slow = r.final_status.cameras[2];
  CHECK(slow.queue_drops > 10);
  CHECK(slow.written + slow.queue_drops == slow.delivered);
  CHECK(slow.delivered == 60);
  for (int c : {0, 1, 3}) CHECK(r.final_status.cameras[c].queue_drops == 0);
  CHECK(r.spread.holes == slow.queue_drops);
  // The slow camera's sidecar skips the dropped groups; its frames keep their own group (no shift).
  const auto rows = Rows(dir / "s", "syn2");
  CHECK(static_cast<int64_t>(rows.size()) == slow.written);
  for (size_t i = 1; i < rows.size(); ++i) CHECK(rows[i].group_index > rows[i - 1].group_index);
  VideoReader reader(dir / "s" / VideoPath("syn2", "motion", 0, "ffv1"));
  cv::Mat frame;
  for (const auto& row : rows) {
    REQUIRE(reader.Read(&frame));
    CHECK(SyntheticFrameId(frame) == row.camera_frame_id);
  }
  // groups.csv names the camera in every group it missed.
  std::ifstream groups(dir / "s" / "groups.csv");
  std::string line;
  int64_t with_hole = 0;
  while (std::getline(groups, line))
    if (line.find("syn2") != std::string::npos) ++with_hole;
  CHECK(with_hole == slow.queue_drops);
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const RegisterResult reg = RegisterSessionFolder(catalog, dir / "s", {});
  CHECK(reg.holes == slow.queue_drops);
}

TEST_CASE("one writer thread serves many cameras: every frame stored once, in order", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(6, "ffv1");
  rig.writer_threads = 1;
  rig.queue_frames = 64;
  RecordOptions o = Options(dir / "s");
  o.max_groups = 30;
  const RecordResult r = Record(rig, o);
  INFO(r.ToJson().dump(1));
  CHECK(r.writer_threads == 1);
  CHECK(r.spread.complete == 30);
  CHECK(r.thread_cpu.writers_s > 0);
  for (const auto& cam : rig.cameras) {
    const auto rows = Rows(dir / "s", cam.name);
    REQUIRE(rows.size() == 30u);
    VideoReader reader(dir / "s" / VideoPath(cam.name, "motion", 0, "ffv1"));
    cv::Mat frame;
    for (size_t i = 0; i < rows.size(); ++i) {
      CHECK(rows[i].group_index == static_cast<int64_t>(i));
      CHECK(rows[i].position == static_cast<int64_t>(i));
      REQUIRE(reader.Read(&frame));
      CHECK(SyntheticFrameId(frame) == rows[i].camera_frame_id);
    }
    CHECK_FALSE(reader.Read(&frame));
  }
}

TEST_CASE("a camera that stops delivering is marked and reported, the others go on", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(4);
  RecordOptions o = Options(dir / "s");
  o.duration_s = 2.5;
  o.status_interval_s = 0.25;
  FrameSource* victim = nullptr;
  o.open_source = [&](const CameraSettings& c) {
    auto s = OpenSource(c);
    if (c.name == "syn1") victim = s.get();
    return s;
  };
  o.on_status = [&](const RecordStatus& s) {
    if (s.elapsed_s > 1.0 && victim) {
      victim->Disconnect();
      victim = nullptr;
    }
  };
  const RecordResult r = Record(rig, o);
  INFO(r.ToJson().dump(1));
  CHECK(r.stop_reason == "duration");
  CHECK(r.final_status.cameras[1].stopped);
  CHECK(r.final_status.cameras[1].stalls == 1);
  for (int c : {0, 2, 3}) {
    CHECK_FALSE(r.final_status.cameras[c].stopped);
    CHECK(r.final_status.cameras[c].written == r.spread.groups);
  }
  CHECK(r.final_status.cameras[1].written < r.spread.groups - 20);
  const auto json = nlohmann::json::parse(test::ReadFile(dir / "s" / "recording.json"));
  CHECK(json["cameras"][1]["stopped"] == true);
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const RegisterResult reg = RegisterSessionFolder(catalog, dir / "s", {});
  const auto recs = catalog.Recordings(reg.session);
  REQUIRE(recs.size() == 4);
  CHECK_FALSE(recs[1].complete);
  CHECK(recs[0].complete);
}

TEST_CASE("a full disk at the writer stops the recording in order and keeps what was written", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(3);
  RecordOptions o = Options(dir / "s");
  o.duration_s = 10;
  o.open_sink = [](const fs::path& d, const CameraSettings& c, const RigConfig& r) -> std::unique_ptr<FrameSink> {
    return std::make_unique<TestSink>(MakeSegmentWriter(d, c, r), 0, c.name == "syn0" ? 20 : -1);
  };
  const RecordResult r = Record(rig, o);
  CHECK(r.stop_reason == "write error");
  CHECK_THAT(r.error, Catch::Contains("motion_0000.mkv") && Catch::Contains("No space left"));
  CHECK(r.elapsed_s < 5);
  CHECK(r.final_status.cameras[0].written == 20);
  CHECK(r.final_status.cameras[0].write_drops >= 1);
  // Everything written is finalised and registrable.
  for (const auto& cam : rig.cameras) {
    const auto rows = Rows(dir / "s", cam.name);
    CHECK(CountVideoFrames(dir / "s" / VideoPath(cam.name, "motion", 0, "ffv1")) == static_cast<int64_t>(rows.size()));
  }
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  CHECK(RegisterSessionFolder(catalog, dir / "s", {}).images > 20);
}

TEST_CASE("time-sliced segments: groups split across files, positions restart, all decode", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(2, "raw");
  rig.segment_s = 0.5;  // 15 groups per segment
  RecordOptions o = Options(dir / "s");
  o.max_groups = 40;
  const RecordResult r = Record(rig, o);
  CHECK(r.spread.complete == 40);
  for (int seg = 0; seg < 3; ++seg) {
    const auto rows = ReadSidecar(dir / "s" / SidecarPath("syn1", "motion", seg));
    REQUIRE(rows.size() == (seg < 2 ? 15u : 10u));
    CHECK(rows.front().group_index == 15 * seg);
    CHECK(rows.front().position == 0);
    CHECK(CountVideoFrames(dir / "s" / VideoPath("syn1", "motion", seg, "raw"), 64, 48, 1) == static_cast<int64_t>(rows.size()));
  }
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const RegisterResult reg = RegisterSessionFolder(catalog, dir / "s", {});
  CHECK(reg.frames == 40);
  CHECK(catalog.Recordings(reg.session).size() == 6);
}

TEST_CASE("free run groups frames by nearest timestamp and reports the spread", "[recorder]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(3);
  rig.sync = "free";
  for (auto& c : rig.cameras) c.trigger = "off";
  RecordOptions o = Options(dir / "s");
  o.max_groups = 30;
  const RecordResult r = Record(rig, o);
  INFO(r.ToJson().dump(1));
  CHECK(r.spread.groups == 30);
  CHECK(r.spread.complete >= 28);
  CHECK(r.spread.median_us < 10000);
}

TEST_CASE("replay delivers a session's frames with their ids, timestamps and groups", "[recorder][replay]") {
  test::TempDir dir;
  RigConfig rig = SyntheticRig(2);
  RecordOptions o = Options(dir / "a");
  o.max_groups = 20;
  Record(rig, o);
  for (bool paced : {false, true}) {
    RigConfig replay = rig;
    replay.sync = "replay";
    for (auto& c : replay.cameras) {
      c.backend = "replay";
      c.id = (dir / "a").string();
      c.replay_paced = paced;
    }
    const fs::path out = dir / (paced ? "paced" : "fast");
    RecordOptions ro = Options(out);
    const RecordResult r = Record(replay, ro);
    INFO(r.ToJson().dump(1));
    CHECK(r.stop_reason == "replay finished");
    CHECK(r.spread.complete == 20);
    if (paced) CHECK(r.elapsed_s > 0.5);
    for (const auto& cam : rig.cameras) {
      const auto a = Rows(dir / "a", cam.name);
      const auto b = Rows(out, cam.name);
      REQUIRE(a.size() == b.size());
      for (size_t i = 0; i < a.size(); ++i) {
        CHECK(a[i].group_index == b[i].group_index);
        CHECK(a[i].camera_frame_id == b[i].camera_frame_id);
        CHECK(a[i].host_timestamp_ns == b[i].host_timestamp_ns);
      }
    }
  }
}

TEST_CASE("rig configs are validated before the first frame, naming the camera and key", "[recorder][config]") {
  test::TempDir dir;
  auto write = [&](const std::string& text) {
    test::WriteFile(dir / "rig.toml", text);
    return dir / "rig.toml";
  };
  const std::string base = "[rig]\nname = \"r\"\nsync = \"software\"\nfps = 30\n[defaults]\nbackend = \"synthetic\"\n";
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\nwidht = 3\n")),
                    Catch::Contains("rig.toml") && Catch::Contains("camera 'a'") && Catch::Contains("widht"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\npixel_format = \"YUV\"\n")),
                    Catch::Contains("camera 'a'") && Catch::Contains("pixel_format"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\n[[cameras]]\nname = \"a\"\n")),
                    Catch::Contains("camera 'a'") && Catch::Contains("twice"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\nbackend = \"v4l2\"\nid = \"/dev/video9\"\n")),
                    Catch::Contains("camera 'a'") && Catch::Contains("software trigger"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\nfps = 60\n")),
                    Catch::Contains("camera 'a'") && Catch::Contains("fps"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[output]\ncodec = \"h264\"\n[[cameras]]\nname = \"a\"\n")),
                    Catch::Contains("output.codec"));
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[output]\nwriter_threads = -2\n[[cameras]]\nname = \"a\"\n")),
                    Catch::Contains("output.writer_threads"));
  CHECK(ReadRigConfig(write(base + "[output]\nwriter_threads = 3\n[[cameras]]\nname = \"a\"\n[[cameras]]\n"
                                   "name = \"b\"\n")).resolved_writer_threads() == 2);  // at most one per camera
  CHECK_THROWS_WITH(ReadRigConfig(write(base + "[[cameras]]\nname = \"a\"\nwidth = \"wide\"\n")),
                    Catch::Contains("camera 'a'.width") && Catch::Contains("integer"));
  CHECK_THROWS_WITH(ReadRigConfig(write("[rig]\nfps = 30\n[[cameras]\n")), Catch::Contains("rig.toml:3"));
  // A camera that cannot be opened stops the recording before anything is written.
  RigConfig rig = SyntheticRig(2);
  rig.cameras[1].backend = "aravis";
  rig.cameras[1].id = "no-such-camera-xyz";
  CHECK_THROWS_WITH(Record(rig, Options(dir / "s")), Catch::Contains("camera 'syn1'") && Catch::Contains("no-such-camera-xyz"));
  CHECK_FALSE(fs::exists(dir / "s"));
  for (const char* sample : {"fake8.toml", "gige3-loopback.toml", "synthetic50.toml", "webcams-freerun.toml",
                             "libcamera-freerun.toml"})
    CHECK_NOTHROW(ReadRigConfig(test::SourceDir() / "data-samples/rigs" / sample));
}
