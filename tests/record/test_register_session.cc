#include <catch2/catch.hpp>

#include <opencv2/core.hpp>

#include <fstream>

#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

// A session folder: `cameras` cameras, `groups` groups, camera 1 missing group 2 (a hole).
void MakeSession(const fs::path& dir, int cameras, int groups, const std::string& codec = "ffv1") {
  SessionManifest m;
  m.name = "reg";
  m.source = "record";
  m.codec = codec;
  m.category = "test";
  for (int c = 0; c < cameras; ++c) m.cameras.push_back({"cam" + std::to_string(c), 32, 24, "aravis", "S" + std::to_string(c)});
  fs::create_directories(dir);
  WriteManifest(dir, m);
  for (int c = 0; c < cameras; ++c) {
    const std::string cam = m.cameras[c].name;
    fs::create_directories(dir / CameraDir(cam));
    VideoWriterOptions o;
    o.codec = codec;
    o.width = 32;
    o.height = 24;
    VideoWriter writer(dir / VideoPath(cam, "motion", 0, codec), o);
    std::ofstream sidecar(dir / SidecarPath(cam, "motion", 0));
    sidecar << SidecarHeader() << "\n";
    int64_t position = 0;
    for (int g = 0; g < groups; ++g) {
      if (c == 1 && g == 2) continue;
      writer.Write(cv::Mat(24, 32, CV_8UC1, cv::Scalar(g * 10 + c)));
      SidecarRow row{g, 65530 + g, 1000 + g * 33'000'000LL, 5'000'000'000LL + g * 33'333'333LL + c * 1000, position++};
      sidecar << FormatSidecarRow(row) << "\n";
    }
    writer.Close();
  }
}

}  // namespace

TEST_CASE("a session folder registers cameras, recordings, frames and holes in one go", "[register]") {
  test::TempDir dir;
  MakeSession(dir / "s", 3, 6);
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const RegisterResult r = RegisterSessionFolder(catalog, dir / "s", {});
  CHECK(r.cameras == 3);
  CHECK(r.frames == 6);
  CHECK(r.images == 17);
  CHECK(r.holes == 1);
  const auto session = catalog.GetSession(r.session);
  CHECK(session.name == "reg");
  CHECK(fs::path(session.root_dir).is_absolute());
  CHECK(fs::equivalent(session.root_dir, dir / "s"));
  const auto cams = catalog.Cameras(r.session);
  REQUIRE(cams.size() == 3);
  CHECK(cams[2].serial == "S2");
  const auto recs = catalog.Recordings(r.session);
  REQUIRE(recs.size() == 3);
  CHECK(recs[0].frame_count == 6);
  CHECK(recs[1].frame_count == 5);
  CHECK(recs[1].dropped == 1);
  CHECK(recs[0].path == "cameras/cam0/motion_0000.mkv");
  const auto seq = catalog.FindSequence("reg_motion");
  REQUIRE(seq);
  CHECK(seq->category == "test");
  const auto frames = catalog.Frames(seq->id);
  REQUIRE(frames.size() == 6);
  CHECK(frames[3].index == 3);
  CHECK(frames[3].timestamp_s.value() == Approx(3 / 30.0).margin(1e-3));
  const auto images = catalog.FrameImagesOfFrame(frames[2].id);
  REQUIRE(images.size() == 3);
  for (const auto& im : images) {
    if (im.camera == cams[1].id) {
      CHECK_FALSE(im.position.has_value());  // the hole is explicit
      CHECK_FALSE(im.recording.has_value());
    } else {
      CHECK(im.position.value() == 2);
      CHECK(im.camera_frame_id.value() == 65532);
    }
  }
  // Camera 1's group 3 sits at position 2 of its file: nothing shifted.
  for (const auto& im : catalog.FrameImagesOfFrame(frames[3].id))
    if (im.camera == cams[1].id) CHECK(im.position.value() == 2);
}

TEST_CASE("a bad sidecar stores nothing and names the file", "[register]") {
  test::TempDir dir;
  MakeSession(dir / "s", 2, 4);
  {
    std::ofstream out(dir / "s" / SidecarPath("cam1", "motion", 0), std::ios::app);
    out << "7,1,2,3,notanumber\n";
  }
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  CHECK_THROWS_WITH(RegisterSessionFolder(catalog, dir / "s", {}), Catch::Contains("cam1/motion_0000.csv"));
  CHECK(catalog.Sessions().empty());
  CHECK(catalog.Sequences().empty());
}

TEST_CASE("a crashed folder needs recover mode, which trims to what the files hold", "[register]") {
  test::TempDir dir;
  MakeSession(dir / "s", 2, 5, "raw");
  {
    // A crash: a partial sidecar line and a video one frame short of its sidecar.
    std::ofstream out(dir / "s" / SidecarPath("cam0", "motion", 0), std::ios::app);
    out << "5,65535,99";
  }
  fs::resize_file(dir / "s" / VideoPath("cam1", "motion", 0, "raw"), 3 * 32 * 24 + 10);
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  CHECK_THROWS_WITH(RegisterSessionFolder(catalog, dir / "s", {}), Catch::Contains("recover"));
  CHECK(catalog.Sessions().empty());
  RegisterOptions options;
  options.allow_partial = true;
  const auto r = RegisterSessionFolder(catalog, dir / "s", options);
  CHECK(r.dropped_lines == 1);
  CHECK(r.lost_images == 1);  // cam1 listed 4 frames, its file holds 3
  CHECK(r.frames == 5);
  CHECK(r.images == 5 + 3);
  const auto recs = catalog.Recordings(r.session);
  REQUIRE(recs.size() == 2);
  CHECK_FALSE(recs[0].complete);
  CHECK_FALSE(recs[1].complete);
  CHECK(recs[1].frame_count == 3);
}

TEST_CASE("registering a folder that is not a session names it", "[register]") {
  test::TempDir dir;
  fs::create_directories(dir / "empty");
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  CHECK_THROWS_WITH(RegisterSessionFolder(catalog, dir / "empty", {}), Catch::Contains("session.toml"));
  CHECK_THROWS_WITH(RegisterSessionFolder(catalog, dir / "nope", {}), Catch::Contains("nope"));
}
