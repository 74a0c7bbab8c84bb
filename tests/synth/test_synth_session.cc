#include <catch2/catch.hpp>

#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>

#include "capture/ground_truth_io.h"
#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "capture/synth/synth_session.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/evaluate.h"
#include "core/npy.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

SynthOptions Small(const fs::path& dir, uint64_t seed = 4) {
  SynthOptions o;
  o.out_dir = dir;
  o.session = "small";
  o.cameras = 5;
  o.frames = 8;
  o.seed = seed;
  o.category = "daily";
  o.width = 160;
  o.height = 90;
  o.calibration_frames = 3;
  return o;
}

std::vector<Camera> ReadCameras(const fs::path& dir) {
  const auto doc = nlohmann::json::parse(test::ReadFile(dir / "ground_truth" / "cameras.json"));
  std::vector<Camera> cams;
  for (const auto& c : doc["cameras"]) {
    Camera cam;
    cam.name = c["name"];
    cam.width = c["width"];
    cam.height = c["height"];
    for (int i = 0; i < 4; ++i) cam.intrinsics[i] = c["intrinsics"][i];
    for (int i = 0; i < 5; ++i) cam.distortion[i] = c["distortion"][i];
    const auto& q = c["cam_from_world_quaternion"];
    cam.cam_from_world.rotation = Eigen::Quaterniond(q[0], q[1], q[2], q[3]);
    for (int i = 0; i < 3; ++i) cam.cam_from_world.translation[i] = c["cam_from_world_translation"][i];
    cams.push_back(cam);
  }
  return cams;
}

std::vector<double> ReadNpy(const fs::path& path) { return DecodeNpy(test::ReadFile(path), path.string()).ToDoubles(); }

std::map<std::string, std::string> AllFiles(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) out[fs::relative(e.path(), dir).string()] = test::ReadFile(e.path());
  return out;
}

}  // namespace

TEST_CASE("synth session: same seed gives the same bytes, another seed other bytes", "[synth][session]") {
  test::TempDir a, b, c;
  WriteSynthSession(Small(a.path()));
  WriteSynthSession(Small(b.path()));
  WriteSynthSession(Small(c.path(), 5));
  const auto fa = AllFiles(a.path()), fb = AllFiles(b.path()), fc = AllFiles(c.path());
  REQUIRE(fa.size() == fb.size());
  // Layout: manifest, footage and sidecars of both kinds, detections per frame, board, ground truth.
  CHECK(fa.count("session.toml"));
  CHECK(fa.count("cameras/cam00/motion_0000.mkv"));
  CHECK(fa.count("cameras/cam04/calibration_0000.csv"));
  CHECK(fa.count("detections/cam03/000007.json"));
  CHECK(fa.count("calibration/board.toml"));
  CHECK(fa.count("ground_truth/joints.npy"));
  for (const auto& [name, bytes] : fa) {
    INFO(name);
    CHECK(fb.at(name) == bytes);
  }
  CHECK(fc.at("cameras/cam00/motion_0000.mkv") != fa.at("cameras/cam00/motion_0000.mkv"));
  CHECK(fc.at("ground_truth/joints.npy") != fa.at("ground_truth/joints.npy"));
  const std::string board = fa.at("calibration/board.toml");
  CHECK_THAT(board, Catch::Contains("[board]") && Catch::Contains("type = \"charuco\"") &&
                        Catch::Contains("squares_x = 7") && Catch::Contains("squares_y = 5") &&
                        Catch::Contains("square_m = 0.05") && Catch::Contains("marker_m = 0.0375") &&
                        Catch::Contains("dictionary = \"DICT_4X4_50\""));
}

TEST_CASE("synth session: noise-free detections are the projections of the ground truth", "[synth][session]") {
  for (const std::string format : {"legacy", "tasks"}) {
    test::TempDir dir;
    SynthOptions o = Small(dir.path());
    o.detector.noise_px = 0;
    o.detector.outlier_rate = 0;
    o.detector.swap_rate = 0;
    o.detector.miss_rate = 0;
    o.detector.format = format;
    o.calibration_frames = 0;
    WriteSynthSession(o);
    const auto cams = ReadCameras(dir.path());
    REQUIRE(cams.size() == 5u);
    const auto joints = ReadNpy(dir / "ground_truth" / "joints.npy");
    REQUIRE(joints.size() == size_t(o.frames) * kFrameJoints * 3);
    int hands = 0;
    double worst = 0;
    for (int f = 0; f < o.frames; ++f) {
      for (const auto& cam : cams) {
        char name[32];
        std::snprintf(name, sizeof(name), "%06d.json", f);
        const auto doc = nlohmann::json::parse(test::ReadFile(dir.path() / "detections" / cam.name / name));
        const bool legacy = format == "legacy";
        const auto& landmarks = legacy ? doc.value("multi_hand_landmarks", nlohmann::json::array()) : doc["hand_landmarks"];
        for (size_t h = 0; h < landmarks.size(); ++h) {
          const std::string label = legacy ? doc["multi_handedness"][h]["classification"][0]["label"].get<std::string>()
                                           : doc["handedness"][h][0]["category_name"].get<std::string>();
          const int hand = label == "Left" ? 0 : 1;
          const auto& points = legacy ? landmarks[h]["landmark"] : landmarks[h];
          REQUIRE(points.size() == 21u);
          for (int j = 0; j < kJointsPerHand; ++j) {
            const int k = hand * kJointsPerHand + j;
            const Eigen::Vector3d p(joints[(f * kFrameJoints + k) * 3], joints[(f * kFrameJoints + k) * 3 + 1],
                                    joints[(f * kFrameJoints + k) * 3 + 2]);
            const Eigen::Vector2d truth = cam.Project(p);
            const double u = points[j]["x"].get<double>() * cam.width - 0.5, v = points[j]["y"].get<double>() * cam.height - 0.5;
            worst = std::max(worst, (truth - Eigen::Vector2d(u, v)).norm());
            CHECK(points[j].contains("visibility"));
          }
          ++hands;
        }
      }
    }
    INFO(format << ": " << hands << " hands, worst " << worst << " px");
    CHECK(hands > o.frames * 5);
    CHECK(worst < 1e-3);  // JSON keeps 6 decimals of the normalised coordinate
  }
}

TEST_CASE("handrig-synth registers the session and its ground truth and evaluate measures against it",
          "[synth][session][cli]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  const auto out = dir / "session";
  std::string log;
  const std::string synth = (test::BinDir() / "handrig-synth").string();
  REQUIRE(test::Run(synth + " --out " + out.string() + " --session reg --cameras 4 --frames 6 --resolution 160x90 " +
                        "--calibration-frames 2 --category tutting --gray --catalog " + db.string() +
                        " --summary-json " + (dir / "s.json").string(), &log) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  CHECK(summary["interaction"]["closest_joint_mm"]["min"].get<double>() < 40.0);
  CHECK(summary["counts"]["views"] == 24);
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    const auto session = catalog.FindSession("reg");
    REQUIRE(session);
    CHECK(catalog.Cameras(session->id).size() == 4u);
    const auto seq = catalog.FindSequence("reg_motion");
    REQUIRE(seq);
    CHECK(catalog.FindSequence("reg_calibration"));
    const auto truth = catalog.GroundTruthOfSequence(seq->id);
    REQUIRE(truth.size() == 6u);
    CHECK(truth[0].hands[1].betas.size() == 10u);
    CHECK(catalog.GroundTruthViewsOfFrame(truth[0].frame).size() == 4u);
    CHECK(catalog.GroundTruthCameras(session->id).size() == 4u);
    const auto calibration = catalog.LatestCalibration(session->id);
    REQUIRE(calibration);
    CHECK(calibration->method == "synthetic-truth");
    // The ground truth offset by 5 mm as keypoints3d: evaluate says 5 mm; the true cameras say 0 mm.
    std::vector<Keypoints3dRow> rows;
    for (const auto& g : truth) {
      Keypoints3dRow k;
      k.frame = g.frame;
      for (int j = 0; j < kFrameJoints; ++j) {
        for (int a = 0; a < 3; ++a) k.joints[j * 5 + a] = g.joints[j * 3 + a] + (a == 1 ? 0.005f : 0.0f);
        k.joints[j * 5 + 3] = 0;
        k.joints[j * 5 + 4] = 4;
      }
      rows.push_back(k);
    }
    catalog.PutKeypoints3d(rows);
  }
  const std::string tool = (test::BinDir() / "handrig-catalog").string();
  REQUIRE(test::Run(tool + " evaluate --session reg --catalog " + db.string() + " --summary-json " +
                        (dir / "e.json").string(), &log) == 0);
  const auto e = nlohmann::json::parse(test::ReadFile(dir / "e.json"));
  CHECK(e["keypoints3d"]["mpjpe_mm"].get<double>() == Approx(5.0).epsilon(1e-3));
  CHECK(e["hand_fits"].is_null());
  CHECK(e["calibration"]["centre_mm"]["max"].get<double>() < 1e-3);
  // Writing into the same folder again is refused; the catalogue keeps its session.
  CHECK(test::Run(synth + " --out " + out.string() + " --session reg2 --cameras 4 --frames 6 --resolution 160x90",
                  &log) == 1);
  CHECK_THAT(log, Catch::Contains("not empty"));
  CHECK(test::Run(synth + " --out " + (dir / "x").string() + " --cameras 0", &log) == 1);
  CHECK_THAT(log, Catch::Contains("--cameras"));
  CHECK(test::Run(synth + " --out " + (dir / "x").string() + " --category dance", &log) == 1);
  CHECK(test::Run(synth + " --out " + (dir / "x").string() + " --resolution 320by180", &log) == 1);
}

TEST_CASE("ground truth: a damaged file is refused by name and nothing is stored", "[synth][session]") {
  test::TempDir dir;
  SynthOptions o = Small(dir / "s");
  o.calibration_frames = 0;
  WriteSynthSession(o);
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  RegisterOptions reg;
  const auto result = RegisterSessionFolder(catalog, dir / "s", reg);
  CHECK(HasGroundTruth(dir / "s"));
  // Truncate the joints: the error names the file; no ground truth and no calibration are stored.
  const auto path = dir / "s" / "ground_truth" / "joints.npy";
  const std::string bytes = test::ReadFile(path);
  test::WriteFile(path, bytes.substr(0, bytes.size() / 2));
  CHECK_THROWS_WITH(RegisterGroundTruth(catalog, result.session, dir / "s"), Catch::Contains("joints.npy"));
  CHECK(catalog.GroundTruthCameras(result.session).empty());
  CHECK(!catalog.LatestCalibration(result.session));
  test::WriteFile(path, bytes);
  // A camera list that does not match the session's is refused too.
  const auto cams_path = dir / "s" / "ground_truth" / "cameras.json";
  auto cams = nlohmann::json::parse(test::ReadFile(cams_path));
  cams["cameras"][2]["name"] = "cam99";
  test::WriteFile(cams_path, cams.dump());
  CHECK_THROWS_WITH(RegisterGroundTruth(catalog, result.session, dir / "s"), Catch::Contains("cam99"));
  CHECK(catalog.GroundTruthCameras(result.session).empty());
}
