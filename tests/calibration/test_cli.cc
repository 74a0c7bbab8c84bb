// handrig-calibrate end to end: image folders -> catalogue -> export -> import; bad input stores nothing;
// a synthetic session's calibration footage (handrig-synth) against its true cameras.
#include <spdlog/spdlog.h>

#include <catch2/catch.hpp>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "calibration/calibrate.h"
#include "calibration/extrinsics.h"
#include "capture/synth/virtual_rig.h"
#include "core/catalog.h"
#include "tests/calibration/render_board.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

const char* kBoard = "charuco:7x5:0.03:0.022";
const test::PinholeView kView{960, 720, 800};

struct ImageRig {
  std::vector<CalibratedCamera> cameras;
  std::vector<std::string> image_args;  // --images NAME=DIR
};

// Three cameras on an arc 0.6 m from the board region, and board images in one folder per camera.
ImageRig WriteImageRig(const fs::path& dir, int poses) {
  ImageRig rig;
  const BoardSpec board = ParseBoardSpec(kBoard);
  for (int c = 0; c < 3; ++c) {
    const double a = (c - 1) * 0.5;
    CalibratedCamera cam;
    cam.name = "cam" + std::to_string(c);
    cam.width = kView.width;
    cam.height = kView.height;
    cam.intrinsics = {kView.f, kView.f, 0.5 * (kView.width - 1), 0.5 * (kView.height - 1)};
    cam.distortion.assign(5, 0.0);
    cam.cam_from_world =
        LookAt(Eigen::Vector3d(0.6 * std::sin(a), -0.6 * std::cos(a), 0.05 * c), Eigen::Vector3d::Zero());
    rig.cameras.push_back(cam);
    fs::create_directories(dir / cam.name);
    rig.image_args.push_back(cam.name + "=" + (dir / cam.name).string());
  }
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> u(-1, 1);
  const Eigen::Vector3d centre(0.5 * board.squares_x * board.square_m, 0.5 * board.squares_y * board.square_m, 0);
  for (int k = 0; k < poses; ++k) {
    // The face (-z of the board) looks towards -y (the cameras), tilted up to ~35 degrees.
    const Eigen::Vector3d tilt(0.6 * u(rng), 0.0, 0.6 * u(rng));
    const Eigen::Matrix3d base = (Eigen::Matrix3d() << 1, 0, 0, 0, 0, 1, 0, -1, 0).finished();  // board z = +y
    Rigid3d world_from_board;
    world_from_board.rotation =
        Eigen::Quaterniond(Rigid3d::FromRotationVector(tilt, {}).rotation * Eigen::Quaterniond(base) *
                           Rigid3d::FromRotationVector({0, 0, 0.3 * u(rng)}, {}).rotation)
            .normalized();
    const Eigen::Vector3d where(0.08 * u(rng), 0.08 * u(rng), 0.06 * u(rng));
    world_from_board.translation = where - world_from_board.rotation * centre;
    for (const auto& cam : rig.cameras) {
      const auto view = test::RenderBoardView(board, cam.cam_from_world * world_from_board, kView);
      char name[32];
      std::snprintf(name, sizeof(name), "%04d.png", k);
      cv::imwrite((dir / cam.name / name).string(), view.image);
    }
  }
  return rig;
}

std::string Calibrate(const std::string& args) { return (test::BinDir() / "handrig-calibrate").string() + " " + args; }

}  // namespace

TEST_CASE("image folders calibrate into the catalogue and export and import keep the parameters", "[cli]") {
  test::TempDir dir;
  const ImageRig rig = WriteImageRig(dir / "images", 24);
  const auto catalog = dir / "cat.sqlite";
  std::string args = "run --catalog " + catalog.string() + " --session lab --board " + kBoard +
                     " --world camera:cam1 --summary-json " + (dir / "summary.json").string();
  for (const auto& a : rig.image_args) args += " --images " + a;
  std::string out;
  const int rc = test::Run(Calibrate(args), &out);
  INFO(out);
  REQUIRE(rc == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  CHECK(summary["calibration_version"] == 1);
  CHECK(summary["rms_px"].get<double>() < 0.3);
  {
    const Catalog cat(catalog, OpenMode::kReadOnly);
    const auto session = cat.FindSession("lab");
    REQUIRE(session.has_value());
    const Rig loaded = cat.LoadRig(session->id);
    REQUIRE(loaded.size() == 3);
    const Rigid3d world_from_cam1 = rig.cameras[1].cam_from_world.Inverse();
    for (const auto& cam : loaded.cameras) {
      const auto& truth = rig.cameras[loaded.IndexOf(cam.name)];
      INFO(cam.name);
      CHECK(std::abs(cam.fx() / truth.intrinsics[0] - 1) < 0.01);
      const Rigid3d expected = truth.cam_from_world * world_from_cam1;
      CHECK((cam.Center() - expected.Inverse().translation).norm() < 0.005);
      CHECK(RotationAngleDeg(cam.cam_from_world.rotation, expected.rotation) < 0.3);
    }
    bool run_logged = false;
    for (const auto& r : cat.Runs())
      if (r.stage == "calibrate" && r.options_json.find("cam0") != std::string::npos) run_logged = true;
    CHECK(run_logged);
  }
  // Export in every format and import into new sessions: the same parameters to 1e-9.
  for (const std::string format : {"anipose", "pose2sim", "opencv"}) {
    INFO(format);
    const auto file = dir / ("calib-" + format + (format == "opencv" ? ".yml" : ".toml"));
    REQUIRE(test::Run(Calibrate("export --catalog " + catalog.string() + " --session lab --format " + format +
                                " --out " + file.string()),
                      &out) == 0);
    REQUIRE(test::Run(Calibrate("import --catalog " + catalog.string() + " --session lab-" + format + " --format " +
                                format + " --file " + file.string()),
                      &out) == 0);
    const Catalog cat(catalog, OpenMode::kReadOnly);
    const Rig a = cat.LoadRig(cat.FindSession("lab")->id);
    const Rig b = cat.LoadRig(cat.FindSession("lab-" + format)->id);
    REQUIRE(b.size() == 3);
    for (int i = 0; i < 3; ++i) {
      const auto& x = a.at(b.cameras[i].name);
      for (int k = 0; k < 4; ++k)
        CHECK(std::abs(x.intrinsics[k] - b.cameras[i].intrinsics[k]) < 1e-9 * x.intrinsics[k]);
      for (int k = 0; k < 5; ++k) CHECK(std::abs(x.distortion[k] - b.cameras[i].distortion[k]) < 1e-9);
      CHECK((x.cam_from_world.translation - b.cameras[i].cam_from_world.translation).norm() < 1e-9);
      CHECK(x.cam_from_world.rotation.angularDistance(b.cameras[i].cam_from_world.rotation) < 1e-9);
    }
  }
  // Calibrating again makes version 2; version 1 stays.
  REQUIRE(test::Run(Calibrate(args), &out) == 0);
  const Catalog cat(catalog, OpenMode::kReadOnly);
  CHECK(cat.Calibrations(cat.FindSession("lab")->id).size() == 2);
}

TEST_CASE("a camera that cannot be calibrated fails the run unless --allow-excluded, and is named either way",
          "[cli]") {
  test::TempDir dir;
  ImageRig rig = WriteImageRig(dir / "images", 10);
  // A fourth camera whose images show no board.
  fs::create_directories(dir / "images" / "blind");
  for (int k = 0; k < 10; ++k) {
    char name[32];
    std::snprintf(name, sizeof(name), "%04d.png", k);
    cv::imwrite((dir / "images" / "blind" / name).string(),
                cv::Mat(kView.height, kView.width, CV_8UC1, cv::Scalar(90)));
  }
  rig.image_args.push_back("blind=" + (dir / "images" / "blind").string());
  const auto catalog = dir / "cat.sqlite";
  std::string args = "run --catalog " + catalog.string() + " --session lab --board " + kBoard;
  for (const auto& a : rig.image_args) args += " --images " + a;
  std::string out;
  CHECK(test::Run(Calibrate(args), &out) == 1);
  CHECK_THAT(out, Catch::Contains("camera 'blind'") && Catch::Contains("--allow-excluded"));
  {
    const Catalog cat(catalog, OpenMode::kReadOnly);
    CHECK_FALSE(cat.FindSession("lab").has_value());
  }
  const auto summary = dir / "summary.json";
  REQUIRE(test::Run(Calibrate(args + " --allow-excluded --summary-json " + summary.string()), &out) == 0);
  const auto s = nlohmann::json::parse(test::ReadFile(summary));
  CHECK(s["calibrated"] == 3);
  REQUIRE(s["excluded"].size() == 1);
  CHECK(s["excluded"][0]["name"] == "blind");
  // Each of its images is a rejected view, named.
  int blind_views = 0;
  for (const auto& v : s["rejected_views"])
    if (v["camera"] == "blind" && v["reason"] == "no board found") ++blind_views;
  CHECK(blind_views == 10);
  CHECK_THAT(out, Catch::Contains("view 0003.png rejected: no board found"));
}

TEST_CASE("bad input is named and stores nothing", "[cli]") {
  test::TempDir dir;
  const auto catalog = dir / "cat.sqlite";
  std::string out;
  // A missing folder.
  CHECK(test::Run(Calibrate("run --catalog " + catalog.string() + " --session s --board " + std::string(kBoard) +
                            " --images a=" + (dir / "nowhere").string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("nowhere"));
  // Folders without a board: the calibration fails and the catalogue holds no session.
  for (const char* cam : {"a", "b"}) {
    fs::create_directories(dir / cam);
    for (int k = 0; k < 3; ++k)
      cv::imwrite((dir / cam / (std::to_string(k) + ".png")).string(), cv::Mat(240, 320, CV_8UC1, cv::Scalar(128)));
  }
  CHECK(test::Run(Calibrate("run --catalog " + catalog.string() + " --session s --board " + std::string(kBoard) +
                            " --images a=" + (dir / "a").string() + " --images b=" + (dir / "b").string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("calibration failed"));
  {
    const Catalog cat(catalog, OpenMode::kReadOnly);
    CHECK_FALSE(cat.FindSession("s").has_value());
  }
  // A bad board spec and a bad world option are named.
  CHECK(test::Run(Calibrate("run --catalog " + catalog.string() +
                            " --session s --board charuco:7x5 --images a=" + (dir / "a").string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("charuco:7x5"));
  CHECK(test::Run(Calibrate("run --catalog " + catalog.string() + " --session s --board " + std::string(kBoard) +
                            " --world floor --images a=" + (dir / "a").string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("--world"));
  // Import of a malformed file names it and stores nothing.
  test::WriteFile(dir / "broken.toml", "[cam_0]\nname = \"a\"\nsize = [ 1, 2 ]\n");
  CHECK(test::Run(Calibrate("import --catalog " + catalog.string() + " --session imp --file " +
                            (dir / "broken.toml").string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("broken.toml"));
  const Catalog cat(catalog, OpenMode::kReadOnly);
  CHECK_FALSE(cat.FindSession("imp").has_value());
}

TEST_CASE("a synthetic session's calibration footage calibrates close to its true cameras", "[cli][e2e]") {
  const fs::path synth = test::BinDir() / "handrig-synth";
  REQUIRE(fs::exists(synth));  // built with every test (handrig_apps)
  test::TempDir dir;
  const auto catalog = dir / "cat.sqlite";
  std::string out;
  const int synth_rc =
      test::Run(synth.string() + " --catalog " + catalog.string() + " --out " + (dir / "session").string() +
                    " --session e2e --cameras 6 --frames 2 --resolution 960x540 "
                    "--calibration-frames 40 --seed 3",
                &out);
  INFO(out);
  REQUIRE(synth_rc == 0);
  const int rc = test::Run(Calibrate("run --catalog " + catalog.string() + " --session e2e --summary-json " +
                                     (dir / "summary.json").string()),
                           &out);
  INFO(out);
  REQUIRE(rc == 0);
  const Catalog cat(catalog, OpenMode::kReadOnly);
  const auto session = cat.FindSession("e2e");
  REQUIRE(session.has_value());
  const Rig rig = cat.LoadRig(session->id);
  const auto truth = cat.GroundTruthCameras(session->id);
  const auto cams = cat.Cameras(session->id);
  REQUIRE(truth.size() == cams.size());
  // Compare in the frame of the calibration's world camera (the reference camera): relative poses.
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "summary.json"));
  const std::string ref = summary["world"].get<std::string>().substr(7);
  auto truth_of = [&](const std::string& name) {
    for (size_t i = 0; i < cams.size(); ++i)
      if (cams[i].name == name)
        for (const auto& t : truth)
          if (t.camera == cams[i].id) return t;
    FAIL("no truth for " << name);
    return truth[0];
  };
  const Rigid3d world_from_ref = truth_of(ref).cam_from_world.Inverse();
  double worst_f = 0, worst_c = 0, worst_r = 0;
  for (const auto& cam : rig.cameras) {
    const auto t = truth_of(cam.name);
    INFO(cam.name);
    const Rigid3d expected = t.cam_from_world * world_from_ref;
    worst_f = std::max(worst_f, std::abs(cam.fx() / t.intrinsics[0] - 1));
    worst_c = std::max(worst_c, (cam.Center() - expected.Inverse().translation).norm());
    worst_r = std::max(worst_r, RotationAngleDeg(cam.cam_from_world.rotation, expected.rotation));
  }
  spdlog::info(
      "synthetic session: {} of {} cameras, focal {:.3f} %, centre {:.2f} mm, rotation {:.3f} deg, RMS {:.3f} px",
      rig.size(), cams.size(), worst_f * 100, worst_c * 1000, worst_r, summary["rms_px"].get<double>());
  CHECK(rig.size() == static_cast<int>(cams.size()));
  CHECK(worst_f < 0.02);
  CHECK(worst_c < 0.02);
  CHECK(worst_r < 1.0);
  CHECK(summary["rms_px"].get<double>() < 1.0);
}

namespace {
// A five-camera dome (1.1 m radius) as a calibration file.
CalibrationFile DomeFile() {
  DomeRigOptions o;
  o.num_cameras = 5;
  o.seed = 7;
  CalibrationFile file;
  for (const auto& c : MakeDomeRig(o).cameras) file.cameras.push_back(FromCoreCamera(c));
  return file;
}
}  // namespace

TEST_CASE("a calibration file in the wrong unit is refused with the unit option and the spread named", "[cli][units]") {
  test::TempDir dir;
  const auto catalog = dir / "cat.sqlite";
  const CalibrationFile dome = DomeFile();
  std::string out;
  // An anipose file in metres read with the default millimetres: every camera within ~2 mm of the others.
  const auto metres = dir / "metres.toml";
  WriteCalibrationFile(metres, CalibrationFormat::kAnipose, dome, {1.0, {}});
  CHECK(test::Run(Calibrate("import --catalog " + catalog.string() + " --session lab --format anipose --file " +
                            metres.string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("metres.toml") && Catch::Contains("--anipose-unit-m 0.001") &&
                      Catch::Contains("mm of each other") && Catch::Contains("--force"));
  {
    const Catalog cat(catalog, OpenMode::kReadOnly);
    CHECK_FALSE(cat.FindSession("lab"));  // nothing stored
  }
  // The same file with its unit given: imported, the spread measured in metres.
  REQUIRE(test::Run(Calibrate("import --catalog " + catalog.string() + " --session lab --format anipose --file " +
                              metres.string() + " --anipose-unit-m 1 --summary-json " + (dir / "s.json").string()),
                    &out) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  CHECK(summary["camera_spread_m"].get<double>() > 1.0);
  CHECK(summary["camera_spread_m"].get<double>() < 2.3);
  CHECK(summary["plausibility_problems"].empty());
  // A Pose2Sim file (metres) holding millimetres: kilometres apart; --force imports it with a warning.
  CalibrationFile mm = dome;
  for (auto& c : mm.cameras) c.cam_from_world.translation *= 1000;
  const auto pose2sim = dir / "Calib.toml";
  WriteCalibrationFile(pose2sim, CalibrationFormat::kPose2Sim, mm);
  CHECK(test::Run(Calibrate("import --catalog " + catalog.string() + " --session p2s --format pose2sim --file " +
                            pose2sim.string()),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("Calib.toml") && Catch::Contains("spread over") && Catch::Contains("metres"));
  REQUIRE(test::Run(Calibrate("import --catalog " + catalog.string() + " --session p2s --format pose2sim --file " +
                              pose2sim.string() + " --force"),
                    &out) == 0);
  CHECK_THAT(out, Catch::Contains("--force"));
}

TEST_CASE("the plausibility check measures the spread and the focal length against the image", "[formats][units]") {
  CalibrationFile file = DomeFile();
  const RigPlausibilityOptions limits;
  const RigPlausibility sound = CheckRigPlausibility(file, limits, "unit");
  CHECK(sound.problems.empty());
  CHECK(sound.spread_m > 1.0);
  // A matrix for normalised coordinates (focal length ~1 px) is named with its camera.
  file.cameras[2].intrinsics = {1.2, 1.2, 0.5, 0.5};
  const RigPlausibility bad = CheckRigPlausibility(file, limits, "unit");
  REQUIRE(bad.problems.size() == 1);
  CHECK_THAT(bad.problems[0], Catch::Contains(file.cameras[2].name) && Catch::Contains("focal length"));
  // One camera: no spread to measure.
  CalibrationFile one;
  one.cameras.push_back(DomeFile().cameras[0]);
  CHECK(CheckRigPlausibility(one, limits, "unit").problems.empty());
}
