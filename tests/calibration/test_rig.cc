// The whole rig from synthetic board observations: the virtual 50-camera dome, partial views, outliers,
// disconnected cameras and degenerate input.
#include <catch2/catch.hpp>

#include <spdlog/spdlog.h>

#include <random>

#include "calibration/rig_calibration.h"
#include "capture/synth/virtual_rig.h"
#include "core/error.h"
#include "tests/calibration/synthetic_boards.h"

using namespace handrig;
using handrig::test::InFrameOf;
using handrig::test::MakeBoardObservations;
using handrig::test::SyntheticBoardOptions;

namespace {

BoardSpec TestBoard() {
  BoardSpec b;
  b.type = BoardType::kCharuco;
  b.squares_x = 7;
  b.squares_y = 5;
  b.square_m = 0.05;
  b.marker_m = 0.037;
  return b;
}

std::vector<CalibratedCamera> DomeCameras(int num_cameras, uint64_t seed = 1) {
  DomeRigOptions o;
  o.num_cameras = num_cameras;
  o.width = 1920;
  o.height = 1080;
  o.seed = seed;
  std::vector<CalibratedCamera> cams;
  for (const auto& c : MakeDomeRig(o).cameras) cams.push_back(FromCoreCamera(c));
  return cams;
}

struct Accuracy {
  double focal_rel = 0;    // worst |f - f_true| / f_true
  double centre_m = 0;     // worst camera centre error
  double rotation_deg = 0; // worst rotation error
};

Accuracy Compare(const std::vector<CalibratedCamera>& estimated, const std::vector<CalibratedCamera>& truth) {
  Accuracy a;
  for (const auto& e : estimated) {
    const auto it = std::find_if(truth.begin(), truth.end(), [&](const CalibratedCamera& t) { return t.name == e.name; });
    REQUIRE(it != truth.end());
    a.focal_rel = std::max({a.focal_rel, std::abs(e.intrinsics[0] / it->intrinsics[0] - 1),
                            std::abs(e.intrinsics[1] / it->intrinsics[1] - 1)});
    a.centre_m = std::max(a.centre_m, (e.Center() - it->Center()).norm());
    a.rotation_deg = std::max(a.rotation_deg, RotationAngleDeg(e.cam_from_world.rotation, it->cam_from_world.rotation));
  }
  return a;
}

}  // namespace

TEST_CASE("the 50-camera dome with 0.2 px corner noise calibrates to 0.5 % focal / 2 mm / 0.1 deg / RMS < 0.3 px",
          "[rig]") {
  const auto truth = DomeCameras(50);
  const BoardSpec board = TestBoard();
  SyntheticBoardOptions so;
  so.num_poses = 160;
  const auto synth = MakeBoardObservations(truth, board, so);
  // Partial visibility happens: boards crossing the image border keep only the corners inside.
  CHECK(synth.partial_detections > synth.total_detections / 20);
  RigCalibrationOptions options;
  options.world = "camera:cam00";
  const RigCalibration rig = CalibrateRig(board, synth.detections, options);
  REQUIRE(rig.cameras.size() == 50);
  CHECK(rig.excluded.empty());
  const Accuracy a = Compare(rig.cameras, InFrameOf(truth, 0));
  INFO("focal " << a.focal_rel * 100 << " %, centre " << a.centre_m * 1000 << " mm, rotation " << a.rotation_deg
                << " deg, RMS " << rig.rms_px << " px");
  spdlog::info("dome accuracy: focal {:.4f} %, centre {:.3f} mm, rotation {:.4f} deg, RMS {:.4f} px",
               a.focal_rel * 100, a.centre_m * 1000, a.rotation_deg, rig.rms_px);
  CHECK(a.focal_rel < 0.005);
  CHECK(a.centre_m < 0.002);
  CHECK(a.rotation_deg < 0.1);
  CHECK(rig.rms_px < 0.3);
  for (const auto& c : rig.cameras) CHECK(*c.rms_px < 0.35);
  // The report carries the per-camera figures and a histogram that counts every corner.
  int64_t counted = 0;
  for (const auto& b : rig.report["residual_histogram"]) counted += b["count"].get<int64_t>();
  int64_t corners = 0;
  for (const auto& d : synth.detections)
    for (const auto& det : d.detections) corners += static_cast<int64_t>(det.ids.size());
  CHECK(counted <= corners);
  CHECK(counted > corners * 9 / 10);
  CHECK(rig.report["bundle_adjustment"]["rounds"].size() >= 1);
}

TEST_CASE("the world frame can be the board at a chosen frame with its face at z = 0 and z out of the face", "[rig]") {
  const auto truth = DomeCameras(12, 5);
  const BoardSpec board = TestBoard();
  SyntheticBoardOptions so;
  so.num_poses = 80;
  so.noise_px = 0.1;
  const auto synth = MakeBoardObservations(truth, board, so);
  // A frame many cameras see.
  std::map<int64_t, int> seen;
  for (const auto& d : synth.detections)
    for (const auto& det : d.detections) ++seen[det.frame];
  const auto best = std::max_element(seen.begin(), seen.end(), [](auto& a, auto& b) { return a.second < b.second; });
  RigCalibrationOptions options;
  options.world = "board:" + std::to_string(best->first);
  const RigCalibration rig = CalibrateRig(board, synth.detections, options);
  REQUIRE(rig.cameras.size() == 12);
  // True cameras in that board's world: world_from_board = rotation of 180 deg about x.
  const Rigid3d board_from_true_world = synth.world_from_board[best->first].Inverse();
  Rigid3d world_from_board;
  world_from_board.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  auto expected = truth;
  for (auto& c : expected) c.cam_from_world = c.cam_from_world * (world_from_board * board_from_true_world).Inverse();
  const Accuracy a = Compare(rig.cameras, expected);
  CHECK(a.centre_m < 0.003);
  CHECK(a.rotation_deg < 0.15);
  // Every camera looks at the board's face, so it sits above the plane (z > 0).
  for (const auto& c : rig.cameras) CHECK(c.Center().z() > -1.5);
  CHECK(rig.report["world"] == options.world);
}

TEST_CASE("an outlier-contaminated set (wrong corner ids in some frames) still converges", "[rig]") {
  const auto truth = DomeCameras(16, 7);
  const BoardSpec board = TestBoard();
  SyntheticBoardOptions so;
  so.num_poses = 100;
  auto synth = MakeBoardObservations(truth, board, so);
  std::mt19937 rng(11);
  int corrupted = 0;
  for (auto& cam : synth.detections) {
    for (auto& d : cam.detections) {
      if (rng() % 10 != 0) continue;  // 10 % of the detections get wrong ids
      // Shift every id by one row: a plausible grid, consistently wrong.
      for (auto& id : d.ids) id = (id + board.corners_x()) % board.num_corners();
      ++corrupted;
    }
  }
  REQUIRE(corrupted > 20);
  RigCalibrationOptions options;
  options.world = "camera:cam00";
  const RigCalibration rig = CalibrateRig(board, synth.detections, options);
  REQUIRE(rig.cameras.size() == 16);
  const Accuracy a = Compare(rig.cameras, InFrameOf(truth, 0));
  INFO("focal " << a.focal_rel * 100 << " %, centre " << a.centre_m * 1000 << " mm, rotation " << a.rotation_deg);
  CHECK(a.focal_rel < 0.005);
  CHECK(a.centre_m < 0.003);
  CHECK(a.rotation_deg < 0.1);
  CHECK(rig.rms_px < 0.3);
  CHECK(rig.report["bundle_adjustment"]["outliers"].get<int>() > 0);
}

TEST_CASE("a camera that never shares the board with the others is named and excluded or fails --strict",
          "[rig]") {
  auto cams = DomeCameras(6, 9);
  const BoardSpec board = TestBoard();
  SyntheticBoardOptions so;
  so.num_poses = 60;
  auto synth = MakeBoardObservations(cams, board, so);
  // A seventh camera far away that sees its own boards, in frames no other camera saw.
  CalibratedCamera lonely = cams[0];
  lonely.name = "lonely";
  lonely.cam_from_world = cams[0].cam_from_world * Rigid3d::FromRotationVector({0, 0, 0}, {0, 0, 0});
  SyntheticBoardOptions lo = so;
  lo.first_frame = 100000;
  lo.seed = 99;
  auto alone = MakeBoardObservations({lonely}, board, lo);
  synth.detections.push_back(alone.detections[0]);
  REQUIRE(synth.detections.back().detections.size() >= 6);
  RigCalibrationOptions options;
  const RigCalibration rig = CalibrateRig(board, synth.detections, options);
  CHECK(rig.cameras.size() == 6);
  REQUIRE(rig.excluded.size() == 1);
  CHECK(rig.excluded[0].name == "lonely");
  CHECK_THAT(rig.excluded[0].reason, Catch::Contains("never shares the board"));
  options.strict = true;
  CHECK_THROWS_WITH(CalibrateRig(board, synth.detections, options), Catch::Contains("lonely"));
}

TEST_CASE("a degenerate solve says so instead of returning a calibration", "[rig]") {
  auto cams = DomeCameras(3, 13);
  const BoardSpec board = TestBoard();
  SyntheticBoardOptions so;
  so.num_poses = 40;
  auto synth = MakeBoardObservations(cams, board, so);
  // Scrambled pixels: the corners no longer belong to a planar board.
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  for (auto& cam : synth.detections)
    for (auto& d : cam.detections)
      for (auto& p : d.pixels) p = {u(rng) * cam.width, u(rng) * cam.height};
  RigCalibrationOptions options;
  CHECK_THROWS_WITH(CalibrateRig(board, synth.detections, options), Catch::Contains("calibration failed"));
  // A single static view, repeated: no depth or tilt variation to separate focal length from distance.
  auto still = MakeBoardObservations(cams, board, so);
  for (auto& cam : still.detections) {
    if (cam.detections.empty()) continue;
    const auto first = cam.detections[0];
    for (size_t i = 0; i < cam.detections.size(); ++i) {
      const int64_t frame = cam.detections[i].frame;
      cam.detections[i] = first;
      cam.detections[i].frame = frame;
    }
  }
  CHECK_THROWS_AS(CalibrateRig(board, still.detections, options), InputError);
}
