// Sessions from detections alone, as users of anipose and Pose2Sim arrive: their calibration file and their 2D
// detections, no footage. Through the executables: handrig-calibrate import, handrig-import (which creates the
// take and its frames), handrig-triangulate, handrig-catalog export (NPZ, TRC, CSV), against the true joints.
#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

#include "core/catalog.h"
#include "core/npy.h"
#include "tests/test_util.h"
#include "tests/triangulation/detection_writers.h"
#include "tests/triangulation/synthetic_views.h"
#include "triangulation/keypoint_formats.h"

namespace handrig {
namespace {

namespace fs = std::filesystem;
using test::TempDir;

std::string Bin(const char* name) { return (test::BinDir() / name).string(); }

// A take seen by a dome rig: the true joints and every camera's detections (1 px noise, no outliers, no swaps,
// no missed hands, 5 % low-confidence joints).
struct Take {
  Rig rig;
  std::vector<std::array<Eigen::Vector3d, kFrameJoints>> truth;
  std::vector<std::vector<Keypoints2d>> views;  // [frame][camera]
};

Take MakeTake(int cameras, int frames, uint64_t seed) {
  Take t;
  t.rig = test::TestRig(cameras);
  test::NoiseModel m;
  m.noise_px = 1.0;
  m.outlier_view_rate = 0;
  m.swap_rate = 0;
  m.miss_rate = 0;
  std::mt19937_64 rng(seed);
  for (int f = 0; f < frames; ++f) {
    t.truth.push_back(test::RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1)));
    std::vector<Keypoints2d> v;
    for (const Camera& cam : t.rig.cameras) v.push_back(test::MakeView(cam, t.truth.back(), m, rng).points);
    t.views.push_back(std::move(v));
  }
  return t;
}

// The rig as the users' tools write it: anipose's calibration.toml ([cam_N], translation in `unit_m` metres) or
// Pose2Sim's Calib.toml ([cam_NN], four distortion values when k3 is zero, metres).
std::string CalibrationToml(const Rig& rig, bool pose2sim, double unit_m) {
  std::string out;
  for (int i = 0; i < rig.size(); ++i) {
    const Camera& c = rig.cameras[i];
    const Eigen::Vector3d r = c.cam_from_world.RotationVector();
    const Eigen::Vector3d t = c.cam_from_world.translation / unit_m;
    std::string dist;
    const int n = pose2sim && c.distortion[4] == 0 ? 4 : 5;
    for (int k = 0; k < n; ++k) dist += fmt::format("{}{:.17g}", k ? ", " : "", c.distortion[k]);
    out += fmt::format(
        "[{}]\nname = \"{}\"\nsize = [ {}, {} ]\nmatrix = [ [ {:.17g}, 0.0, {:.17g} ], [ 0.0, {:.17g}, {:.17g} ], "
        "[ 0.0, 0.0, 1.0 ] ]\ndistortions = [ {} ]\nrotation = [ {:.17g}, {:.17g}, {:.17g} ]\n"
        "translation = [ {:.17g}, {:.17g}, {:.17g} ]\nfisheye = false\n\n",
        pose2sim ? fmt::format("cam_{:02d}", i + 1) : fmt::format("cam_{}", i), c.name, c.width, c.height, c.fx(),
        c.cx(), c.fy(), c.cy(), dist, r.x(), r.y(), r.z(), t.x(), t.y(), t.z());
  }
  return out + "[metadata]\nadjusted = false\nerror = 0.0\n";
}

// One CSV per camera (the documented frame,hand,joint,x,y,confidence), frames `first`, `first` + 1, ...;
// `swapped_camera` labels the hands the other way round.
void WriteCsvDetections(const Take& t, const fs::path& dir, int64_t first = 0, int swapped_camera = -1) {
  fs::create_directories(dir);
  for (int c = 0; c < t.rig.size(); ++c) {
    std::string text = std::string(kCsvHeader) + "\n";
    for (size_t f = 0; f < t.views.size(); ++f) {
      Keypoints2d p = t.views[f][c];
      if (c == swapped_camera)
        for (int j = 0; j < kJointsPerHand * 3; ++j) std::swap(p[j], p[j + kJointsPerHand * 3]);
      text += test::CsvRows(p, first + static_cast<int64_t>(f));
    }
    test::WriteFile(dir / (t.rig.cameras[c].name + ".csv"), text);
  }
}

int Run(const std::string& command, std::string* out) {
  const int rc = test::Run(command, out);
  UNSCOPED_INFO(command << "\n" << *out);
  return rc;
}

// Every triangulated joint of the catalogue's take against the truth: the largest error (mm) and the share
// of the joints triangulated.
std::pair<double, double> CompareWithTruth(const fs::path& db, const std::string& sequence, const Take& t) {
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto seq = catalog.FindSequence(sequence);
  REQUIRE(seq);
  const auto frames = catalog.Frames(seq->id);
  REQUIRE(frames.size() == t.truth.size());
  std::map<int64_t, size_t> position;
  for (size_t i = 0; i < frames.size(); ++i) position[frames[i].id.value] = i;
  double worst = 0;
  int64_t measured = 0;
  for (const auto& row : catalog.Keypoints3dOfSequence(seq->id)) {
    const size_t f = position.at(row.frame.value);
    for (int j = 0; j < kFrameJoints; ++j) {
      if (!(row.flags[j] & kJointMeasured)) continue;
      const Eigen::Vector3d p(row.joints[j * 5], row.joints[j * 5 + 1], row.joints[j * 5 + 2]);
      worst = std::max(worst, 1000 * (p - t.truth[f][j]).norm());
      ++measured;
    }
  }
  return {worst, double(measured) / (t.truth.size() * kFrameJoints)};
}

std::vector<std::string> Split(const std::string& line, char sep) {
  std::vector<std::string> out;
  std::string cell;
  std::istringstream in(line);
  while (std::getline(in, cell, sep)) out.push_back(cell);
  if (!line.empty() && line.back() == sep) out.push_back("");
  return out;
}

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

// The TRC export read back as a user's tool would (Pose2Sim's header, x y z in metres per marker).
void CheckTrc(const fs::path& path, const Take& t, int64_t first_index) {
  const auto lines = Lines(test::ReadFile(path));
  REQUIRE(lines.size() == 5 + t.truth.size());
  CHECK(lines[0].rfind("PathFileType\t4\t(X/Y/Z)\t", 0) == 0);
  const auto values = Split(lines[2], '\t');
  REQUIRE(values.size() == 8);
  CHECK(values[2] == std::to_string(t.truth.size()));
  CHECK(values[3] == "42");
  CHECK(values[4] == "m");
  const auto names = Split(lines[3], '\t');
  CHECK(names[0] == "Frame#");
  CHECK(names[2] == "left_WRIST");
  CHECK(names[2 + 3 * 21] == "right_WRIST");
  CHECK(names.back() == "right_PINKY_TIP");
  double worst = 0;
  int cells = 0;
  for (size_t f = 0; f < t.truth.size(); ++f) {
    const auto row = Split(lines[5 + f], '\t');
    REQUIRE(row.size() == 2 + 3 * kFrameJoints);
    CHECK(std::stoll(row[0]) == first_index + static_cast<int64_t>(f));
    for (int j = 0; j < kFrameJoints; ++j) {
      if (row[2 + 3 * j].empty()) continue;
      const Eigen::Vector3d p(std::stod(row[2 + 3 * j]), std::stod(row[3 + 3 * j]), std::stod(row[4 + 3 * j]));
      worst = std::max(worst, 1000 * (p - t.truth[f][j]).norm());
      ++cells;
    }
  }
  CHECK(cells > 0.9 * t.truth.size() * kFrameJoints);
  CHECK(worst < 1.0);
}

// The CSV export in anipose's points3d layout, in millimetres (the default --csv-unit-m 0.001).
void CheckAniposeCsv(const fs::path& path, const Take& t, int64_t first_index) {
  const auto lines = Lines(test::ReadFile(path));
  REQUIRE(lines.size() == 1 + t.truth.size());
  const auto header = Split(lines[0], ',');
  REQUIRE(header.size() == 6 * kFrameJoints + 1);
  CHECK(header[0] == "left_WRIST_x");
  CHECK(header[3] == "left_WRIST_error");
  CHECK(header[4] == "left_WRIST_ncams");
  CHECK(header[5] == "left_WRIST_score");
  CHECK(header.back() == "fnum");
  double worst = 0;
  for (size_t f = 0; f < t.truth.size(); ++f) {
    const auto row = Split(lines[1 + f], ',');
    REQUIRE(row.size() == header.size());
    CHECK(std::stoll(row.back()) == first_index + static_cast<int64_t>(f));
    for (int j = 0; j < kFrameJoints; ++j) {
      if (row[6 * j].empty()) continue;
      const Eigen::Vector3d p(std::stod(row[6 * j]), std::stod(row[6 * j + 1]), std::stod(row[6 * j + 2]));
      worst = std::max(worst, (p - 1000 * t.truth[f][j]).norm());
      CHECK(std::stod(row[6 * j + 3]) < 5.0);  // RMS px
      CHECK(std::stoi(row[6 * j + 4]) >= 3);   // inlier views
      const double score = std::stod(row[6 * j + 5]);
      CHECK(score >= 0.95);  // the inlier views passed the confidence filter
      CHECK(score <= 1.0);
    }
  }
  CHECK(worst < 1.0);
}

TEST_CASE("anipose calibration.toml and CSV detections without footage: session, take, joints within 1 mm, "
    "NPZ/TRC/CSV exports",
    "[detections-only][e2e]") {
  TempDir dir;
  const Take t = MakeTake(12, 20, 5);
  const std::string db = (dir / "c.db").string();
  test::WriteFile(dir / "calibration.toml", CalibrationToml(t.rig, false, 0.001));  // anipose: mm
  WriteCsvDetections(t, dir / "detections", 100);
  std::string out;
  REQUIRE(Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session lab --format anipose --file " +
                  (dir / "calibration.toml").string(),
              &out) == 0);
  REQUIRE(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session lab --detections " +
                  (dir / "detections").string() + " --summary-json " + (dir / "i.json").string(),
              &out) == 0);
  const auto imported = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(imported["created_sequence"] == true);
  CHECK(imported["sequence"] == "lab_motion");
  CHECK(imported["frames"] == 20);
  CHECK(imported["rows_stored"] == 12 * 20);
  // CSV batches hold one camera each; the check still sees every camera of its frames.
  CHECK(imported["handedness_check"]["ran"] == true);
  CHECK(imported["handedness_check"]["checked_views"].get<int>() >= 12);
  CHECK(imported["handedness_check"]["cameras_mostly_swapped"].empty());
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto seq = catalog.FindSequence("lab_motion");
    REQUIRE(seq);
    CHECK(seq->fps == 30);
    const auto frames = catalog.Frames(seq->id);
    CHECK(frames.front().index == 100);
    CHECK(frames.back().index == 119);
    CHECK(*frames[1].timestamp_s == Approx(101 / 30.0));
  }
  REQUIRE(Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session lab --summary-json " +
                  (dir / "t.json").string(),
              &out) == 0);
  const auto [worst, coverage] = CompareWithTruth(dir / "c.db", "lab_motion", t);
  WARN("anipose + CSV, 12 cameras, 1 px noise: worst joint " << worst << " mm, coverage " << coverage);
  CHECK(worst < 1.0);
  CHECK(coverage > 0.95);
  for (const std::string format : {"npz", "trc", "csv"})
    REQUIRE(Run(Bin("handrig-catalog") + " export --catalog " + db + " --session lab --format " + format + " --out " +
                    (dir / "out").string(),
                &out) == 0);
  const auto npz = ReadNpz(dir / "out" / "lab_motion.npz");
  REQUIRE(npz.count("joints3d"));
  const auto joints = npz.at("joints3d").ToDoubles();
  REQUIRE(joints.size() == 20 * kFrameJoints * 3);
  double worst_npz = 0;
  for (size_t f = 0; f < 20; ++f)
    for (int j = 0; j < kFrameJoints; ++j) {
      const double* p = &joints[(f * kFrameJoints + j) * 3];
      if (std::isfinite(p[0]))
        worst_npz = std::max(worst_npz, 1000 * (Eigen::Vector3d(p[0], p[1], p[2]) - t.truth[f][j]).norm());
    }
  CHECK(worst_npz < 1.0);
  const auto schema = nlohmann::json::parse(test::ReadFile(dir / "out" / "lab_motion.schema.json"));
  CHECK_THAT(schema["arrays"]["joints3d_error_px"]["meaning"].get<std::string>(),
             Catch::Contains("RMS reprojection error over the inlier views"));
  CheckTrc(dir / "out" / "lab_motion.trc", t, 100);
  CheckAniposeCsv(dir / "out" / "lab_motion.csv", t, 100);
}

TEST_CASE("Pose2Sim Calib.toml and OpenPose JSON folders without footage: joints within 1 mm",
          "[detections-only][e2e]") {
  TempDir dir;
  const Take t = MakeTake(10, 12, 6);
  const std::string db = (dir / "c.db").string();
  test::WriteFile(dir / "Calib.toml", CalibrationToml(t.rig, true, 1.0));  // Pose2Sim: metres
  // OpenPose writes <video>_<12 digits>_keypoints.json into a folder per camera (Pose2Sim: pose/<cam>_json/).
  for (int c = 0; c < t.rig.size(); ++c) {
    const std::string cam = t.rig.cameras[c].name;
    fs::create_directories(dir / "pose" / (cam + "_json"));
    for (size_t f = 0; f < t.views.size(); ++f)
      test::WriteFile(dir / "pose" / (cam + "_json") / fmt::format("{}_{:012d}_keypoints.json", cam, f),
                      test::OpenPoseJson(t.views[f][c]));
  }
  std::string out;
  REQUIRE(Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session trial --format pose2sim --file " +
                  (dir / "Calib.toml").string(),
              &out) == 0);
  REQUIRE(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session trial --sequence trial_1 --fps 60" +
                  " --detections " + (dir / "pose").string() + " --summary-json " + (dir / "i.json").string(),
              &out) == 0);
  const auto imported = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(imported["sequence"] == "trial_1");
  CHECK(imported["rows_stored"] == 10 * 12);
  CHECK(imported["formats"]["openpose"] == 10 * 12);
  CHECK(imported["handedness_check"]["ran"] == true);
  REQUIRE(Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session trial", &out) == 0);
  const auto [worst, coverage] = CompareWithTruth(dir / "c.db", "trial_1", t);
  CHECK(worst < 1.0);
  CHECK(coverage > 0.95);
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    CHECK(catalog.FindSequence("trial_1")->fps == 60);
  }
  REQUIRE(Run(Bin("handrig-catalog") + " export --catalog " + db + " --sequence trial_1 --format trc --out " +
                  (dir / "out").string(),
              &out) == 0);
  CheckTrc(dir / "out" / "trial_1.trc", t, 0);
}

TEST_CASE("a session that --create-session makes from the detection files joins a calibration imported later",
          "[detections-only]") {
  TempDir dir;
  const Take t = MakeTake(6, 8, 7);
  const std::string db = (dir / "c.db").string();
  WriteCsvDetections(t, dir / "det");
  std::string out;
  REQUIRE(Run(Bin("handrig-catalog") + " init --catalog " + db, &out) == 0);
  // No session and no --create-session: the message says how to make one.
  CHECK(
      Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session solo --detections " + (dir / "det").string(),
          &out) == 1);
  CHECK_THAT(out, Catch::Contains("--create-session") && Catch::Contains("handrig-calibrate import"));
  CHECK(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session solo --create-session --detections " +
                (dir / "det").string(),
            &out) == 1);
  CHECK_THAT(out, Catch::Contains("--image-size"));
  CHECK(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session solo --create-session --image-size " +
                "1920by1080 --detections " + (dir / "det").string(),
            &out) == 1);
  CHECK_THAT(out, Catch::Contains("1920by1080"));
  REQUIRE(Run(Bin("handrig-import") + " --quiet --catalog " + db +
                  " --session solo --create-session --image-size 1920x1080 --detections " + (dir / "det").string() +
                  " --summary-json " + (dir / "i.json").string(),
              &out) == 0);
  const auto imported = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(imported["created_session"] == true);
  CHECK(imported["rows_stored"] == 6 * 8);
  // Without a calibration the cross-view check cannot run, and the summary says why.
  CHECK(imported["handedness_check"]["ran"] == false);
  CHECK_THAT(imported["handedness_check"]["reason"].get<std::string>(), Catch::Contains("no calibration"));
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto session = catalog.FindSession("solo");
    REQUIRE(session);
    const auto cameras = catalog.Cameras(session->id);
    REQUIRE(cameras.size() == 6);
    CHECK(cameras[0].name == "cam00");
    CHECK(cameras[0].width == 1920);
    CHECK(cameras[0].height == 1080);
  }
  test::WriteFile(dir / "calibration.toml", CalibrationToml(t.rig, false, 0.001));
  REQUIRE(Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session solo --format anipose --file " +
                  (dir / "calibration.toml").string(),
              &out) == 0);
  REQUIRE(Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session solo", &out) == 0);
  CHECK(CompareWithTruth(dir / "c.db", "solo_motion", t).first < 1.0);
  // Importing again into the now existing session and take replaces the rows; nothing new is created.
  REQUIRE(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session solo --create-session --image-size " +
                  "1920x1080 --detections " + (dir / "det").string() + " --summary-json " + (dir / "i2.json").string(),
              &out) == 0);
  const auto again = nlohmann::json::parse(test::ReadFile(dir / "i2.json"));
  CHECK(again["created_session"] == false);
  CHECK(again["created_sequence"] == false);
  CHECK(again["rows_replaced"] == 6 * 8);
  CHECK(again["handedness_check"]["ran"] == true);
}

TEST_CASE("a failed import leaves no session or take behind", "[detections-only]") {
  TempDir dir;
  const Take t = MakeTake(4, 5, 8);
  const std::string db = (dir / "c.db").string();
  WriteCsvDetections(t, dir / "det");
  test::WriteFile(dir / "det" / "cam01.csv", std::string(kCsvHeader) + "\n0,left,0,12.5,abc,0.99\n");
  std::string out;
  CHECK(Run(Bin("handrig-import") + " --quiet --strict --catalog " + db +
                " --session gone --create-session --image-size 640x480 --detections " + (dir / "det").string(),
            &out) == 1);
  CHECK_THAT(out, Catch::Contains("cam01.csv") && Catch::Contains("'abc' is not a number"));
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.Sessions().empty());
  CHECK(catalog.Sequences().empty());
}

TEST_CASE("the handedness check on CSV input names the camera whose labels are swapped", "[detections-only]") {
  TempDir dir;
  const Take t = MakeTake(8, 10, 9);
  const std::string db = (dir / "c.db").string();
  test::WriteFile(dir / "calibration.toml", CalibrationToml(t.rig, false, 0.001));
  WriteCsvDetections(t, dir / "det", 0, /*swapped_camera=*/3);
  std::string out;
  REQUIRE(Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session sw --format anipose --file " +
                  (dir / "calibration.toml").string(),
              &out) == 0);
  REQUIRE(Run(Bin("handrig-import") + " --catalog " + db + " --session sw --handedness-check-every 1 --detections " +
                  (dir / "det").string() + " --summary-json " + (dir / "i.json").string(),
              &out) == 0);
  CHECK_THAT(out, Catch::Contains("camera 'cam03' labels the hands the other way round"));
  const auto check = nlohmann::json::parse(test::ReadFile(dir / "i.json"))["handedness_check"];
  CHECK(check["ran"] == true);
  CHECK(check["checked_frames"] == 10);
  CHECK(check["cameras_mostly_swapped"] == nlohmann::json::array({"cam03"}));
  CHECK(check["inconsistent_views"].get<int>() >= 8);
}

}  // namespace
}  // namespace handrig
