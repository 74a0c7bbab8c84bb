#include <catch2/catch.hpp>

#include <filesystem>

#include "capture/frame_source.h"
#include "core/error.h"

using namespace handrig;
namespace fs = std::filesystem;

TEST_CASE("frame ids: GigE 16-bit wrap 65535 -> 1, gaps counted, duplicates refused", "[sources]") {
  FrameIdTracker t(65535);
  CHECK(t.Next(65533) == 0);
  CHECK(t.Next(65534) == 1);
  CHECK(t.Next(65535) == 2);
  CHECK(t.Next(1) == 3);  // the wrap skips 0
  CHECK(t.Next(2) == 4);
  CHECK(t.missing() == 0);
  CHECK(t.Next(5) == 7);  // 3 and 4 lost
  CHECK(t.missing() == 2);
  CHECK_FALSE(t.Next(5).has_value());
  CHECK_FALSE(t.Next(4).has_value());
  CHECK(t.duplicates() == 2);
  CHECK(t.Next(65534) == 7 + 65529);  // a lost stretch across the wrap point
}

TEST_CASE("frame ids: V4L2's 32-bit sequence and libcamera's 64-bit sequence", "[sources]") {
  FrameIdTracker v4l2(int64_t{1} << 32);
  CHECK(v4l2.Next(4294967294) == 0);
  CHECK(v4l2.Next(4294967295) == 1);
  CHECK(v4l2.Next(0) == 2);  // V4L2 sequences wrap to 0
  CHECK(v4l2.Next(3) == 5);
  CHECK(v4l2.missing() == 2);
  FrameIdTracker never(0);
  CHECK(never.Next(100) == 0);
  CHECK(never.Next(102) == 2);
  CHECK_FALSE(never.Next(1).has_value());
}

TEST_CASE("the synthetic source answers each software trigger with one numbered frame", "[sources]") {
  CameraSettings s;
  s.name = "syn";
  s.backend = "synthetic";
  s.width = 40;
  s.height = 30;
  auto source = OpenSource(s);
  source->Start();
  SourceFrame f;
  CHECK_FALSE(source->Next(&f, 30));  // armed, not triggered
  for (int i = 0; i < 3; ++i) {
    source->Trigger();
    REQUIRE(source->Next(&f, 500));
    CHECK(f.frame_id == i + 1);
    CHECK(SyntheticFrameId(f.image) == f.frame_id);
    CHECK(f.image.size() == cv::Size(40, 30));
  }
  CHECK(source->stats().delivered == 3);
}

TEST_CASE("an in-process fake Aravis camera: features by name, buffer status, ids and timestamps", "[sources][aravis]") {
  CameraSettings s;
  s.name = "fake";
  s.backend = "aravis";
  s.id = "fake:UNIT01";
  s.width = 128;
  s.height = 96;
  s.exposure_us = 1500;
  s.gain = 2;
  auto source = OpenSource(s);
  source->Start();
  SourceFrame prev, f;
  for (int i = 0; i < 4; ++i) {
    source->Trigger();
    REQUIRE(source->Next(&f, 1000));
    CHECK(f.image.size() == cv::Size(128, 96));
    CHECK(f.host_timestamp_ns > 0);
    CHECK(f.device_timestamp_ns > 0);
    if (i > 0) CHECK(f.frame_id == prev.frame_id % 65535 + 1);
    prev = f;
  }
  const auto st = source->stats();
  CHECK(st.delivered == 4);
  CHECK(st.driver.at("n_completed_buffers") >= 4);
  source->Stop();
  s.width = 100000;
  CHECK_THROWS_WITH(OpenSource(s), Catch::Contains("camera 'fake'") && Catch::Contains("width"));
  s.width = 128;
  s.id = "no-such-device-abc";
  CHECK_THROWS_WITH(OpenSource(s), Catch::Contains("no-such-device-abc"));
}

TEST_CASE("V4L2: a real device streams when one exists", "[sources][v4l2]") {
  std::string device;
  if (fs::exists("/dev")) {
    for (const auto& e : fs::directory_iterator("/dev"))
      if (e.path().filename().string().rfind("video", 0) == 0) {
        device = e.path().string();
        break;
      }
  }
  CameraSettings s;
  s.name = "v4l2";
  s.backend = "v4l2";
  s.trigger = "off";
  if (device.empty()) {
    WARN("no /dev/video* device on this machine: V4L2 streaming was not exercised (only its bookkeeping and "
         "error paths)");
    s.id = "/dev/video-does-not-exist";
    CHECK_THROWS_WITH(OpenSource(s), Catch::Contains("camera 'v4l2'") && Catch::Contains("video-does-not-exist"));
    return;
  }
  s.id = device;
  s.pixel_format = "Mono8";
  std::unique_ptr<FrameSource> source;
  try {
    source = OpenSource(s);
  } catch (const InputError& e) {
    WARN("V4L2 device " << device << " cannot do 640x480: " << e.what());
    return;
  }
  source->Start();
  FrameIdTracker ids(source->frame_id_wrap());
  int got = 0;
  for (int i = 0; i < 20 && got < 5; ++i) {
    SourceFrame f;
    if (source->Next(&f, 500)) {
      CHECK(ids.Next(f.frame_id).has_value());
      ++got;
    }
  }
  CHECK(got == 5);
}

TEST_CASE("libcamera: the real camera manager lists cameras and a camera captures when one exists", "[sources][libcamera]") {
  // The real CameraManager (no mock): on a machine without cameras it lists none and the capture is skipped.
  const std::vector<std::string> ids = ListLibcameraCameras();
  CameraSettings s;
  s.name = "lc";
  s.backend = "libcamera";
  s.trigger = "off";
  s.width = 320;
  s.height = 240;
  s.id = "no-such-libcamera-camera";
  CHECK_THROWS_WITH(OpenSource(s), Catch::Contains("camera 'lc'") && Catch::Contains("no-such-libcamera-camera") &&
                                       Catch::Contains("no such camera"));
  if (ids.empty()) {
    WARN("SKIPPED: libcamera's camera manager lists no camera on this machine: the capture was not exercised "
         "(its bookkeeping is tested in test_buffer_book.cc)");
    return;
  }
  s.id = ids.front();
  std::unique_ptr<FrameSource> source;
  try {
    source = OpenSource(s);
  } catch (const InputError& e) {
    WARN("SKIPPED: libcamera camera " << s.id << " cannot do Mono8 320x240: " << e.what());
    return;
  }
  source->Start();
  int got = 0;
  int64_t prev_id = -1, prev_host = 0;
  for (int i = 0; i < 40 && got < 10; ++i) {
    SourceFrame f;
    if (!source->Next(&f, 500)) continue;
    ++got;
    CHECK(f.image.size() == cv::Size(320, 240));
    CHECK(f.frame_id > prev_id);
    CHECK(f.host_timestamp_ns > prev_host);
    CHECK(f.device_timestamp_ns > 0);
    prev_id = f.frame_id;
    prev_host = f.host_timestamp_ns;
  }
  source->Stop();
  CHECK(got == 10);
  const SourceStats st = source->stats();
  CHECK(st.delivered == got);
  CHECK(st.driver.count("missing_sequences") == 1);
}
