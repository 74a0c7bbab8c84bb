#include <catch2/catch.hpp>

#include <opencv2/aruco/charuco.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>

#include "capture/synth/detector.h"
#include "capture/synth/hand_geometry.h"
#include "capture/synth/render.h"
#include "capture/synth/virtual_rig.h"
#include "core/hand_model_standin.h"

using namespace handrig;

namespace {

Camera FrontalCamera(int width, int height, double distortion) {
  Camera cam;
  cam.name = "front";
  cam.width = width;
  cam.height = height;
  cam.intrinsics = {0.9 * width, 0.9 * width, 0.5 * (width - 1) + 3, 0.5 * (height - 1) - 2};
  cam.distortion = {distortion, 0.3 * distortion, 0.0005, -0.0004, 0.0};
  cam.cam_from_world = LookAt(Eigen::Vector3d(0.02, -0.7, 1.05), Eigen::Vector3d(0.0, 0.0, 1.0));
  return cam;
}

// Joints of a flat right hand (stand-in, rest pose) with its palm facing `towards`, palm centre at `at`.
std::array<double, kJointsPerHand * 3> FlatHand(Hand hand, const Eigen::Vector3d& at) {
  const HandModel model = MakeStandinModel(hand);
  std::vector<double> betas(model.num_betas, 0.0);
  double pose[45] = {}, orient[3] = {0, 0, 0}, zero[3] = {0, 0, 0};
  std::array<double, kJointsPerHand * 3> j;
  ForwardKinematics(model, betas.data(), orient, pose, zero, j.data());
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (int k : {0, 5, 9, 13, 17}) centre += Eigen::Vector3d(j[k * 3], j[k * 3 + 1], j[k * 3 + 2]) / 5;
  for (int k = 0; k < kJointsPerHand; ++k)
    for (int a = 0; a < 3; ++a) j[k * 3 + a] += at[a] - centre[a];
  return j;
}

}  // namespace

TEST_CASE("render: OpenCV's ChArUco detector finds the rendered board's corners where the truth projects them",
          "[synth][render][board]") {
  CharucoPattern board;
  board.squares_x = 7;
  board.squares_y = 5;
  const Camera cam = FrontalCamera(640, 360, -0.05);
  const RayGrid rays(cam);
  // Board centred in front of the camera, tilted by 25 degrees, printed face towards it (z into the face).
  const Eigen::Matrix3d tilt = Eigen::AngleAxisd(0.45, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  Eigen::Matrix3d world_from_board;
  world_from_board.col(0) = tilt * Eigen::Vector3d(1, 0, 0);
  world_from_board.col(2) = (Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitX()) * Eigen::Vector3d(0, 1, 0)).normalized();
  world_from_board.col(0) = (world_from_board.col(0) - world_from_board.col(0).dot(world_from_board.col(2)) * world_from_board.col(2)).normalized();
  world_from_board.col(1) = world_from_board.col(2).cross(world_from_board.col(0));
  Rigid3d pose;
  pose.rotation = Eigen::Quaterniond(world_from_board);
  const Eigen::Vector3d half(0.5 * board.squares_x * board.square_m, 0.5 * board.squares_y * board.square_m, 0);
  pose.translation = Eigen::Vector3d(0, 0, 1.0) - pose.rotation * half;
  const cv::Mat image = RenderBoard(cam, rays, board, pose, {false});

  auto dict = cv::aruco::getPredefinedDictionary(cv::aruco::DICT_4X4_50);
  auto cv_board = cv::aruco::CharucoBoard::create(board.squares_x, board.squares_y, static_cast<float>(board.square_m),
                                                  static_cast<float>(board.marker_m), dict);
  std::vector<std::vector<cv::Point2f>> marker_corners;
  std::vector<int> marker_ids;
  cv::aruco::detectMarkers(image, dict, marker_corners, marker_ids);
  CHECK(marker_ids.size() == 17u);  // every marker of a 7x5 board
  std::vector<cv::Point2f> corners;
  std::vector<int> ids;
  cv::aruco::interpolateCornersCharuco(marker_corners, marker_ids, image, cv_board, corners, ids);
  REQUIRE(ids.size() == 24u);
  // OpenCV 4.6's interpolateCornersCharuco leaves these corners about 0.5 px down-right of where they are;
  // refining them once more with cornerSubPix recovers the true saddle points (docs/synthetic.md).
  cv::cornerSubPix(image, corners, cv::Size(4, 4), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 0.001));
  double worst = 0, sum = 0;
  for (size_t i = 0; i < ids.size(); ++i) {
    const int row = ids[i] / (board.squares_x - 1), col = ids[i] % (board.squares_x - 1);
    const Eigen::Vector3d corner((col + 1) * board.square_m, (row + 1) * board.square_m, 0);
    const Eigen::Vector2d truth = cam.Project(pose * corner);
    const double err = (truth - Eigen::Vector2d(corners[i].x, corners[i].y)).norm();
    worst = std::max(worst, err);
    sum += err;
  }
  INFO("mean " << sum / ids.size() << " px, worst " << worst << " px");
  CHECK(sum / ids.size() < 0.15);
  CHECK(worst < 0.4);
  // Seen from behind, the board is blank: no marker.
  Rigid3d flipped = pose;
  flipped.rotation = pose.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitY()));
  flipped.translation = Eigen::Vector3d(0, 0, 1.0) - flipped.rotation * half;
  const cv::Mat back = RenderBoard(cam, rays, board, flipped, {false});
  cv::aruco::detectMarkers(back, dict, marker_corners, marker_ids);
  CHECK(marker_ids.empty());
}

TEST_CASE("render: the pattern matches OpenCV's drawing of the same board", "[synth][render][board]") {
  CharucoPattern board;
  board.margin_m = 0;
  auto dict = cv::aruco::getPredefinedDictionary(cv::aruco::DICT_4X4_50);
  auto cv_board = cv::aruco::CharucoBoard::create(board.squares_x, board.squares_y, static_cast<float>(board.square_m),
                                                  static_cast<float>(board.marker_m), dict);
  const int px_per_square = 48;  // 36 px markers: 6 px per bit
  cv::Mat drawn;
  cv_board->draw(cv::Size(board.squares_x * px_per_square, board.squares_y * px_per_square), drawn, 0, 1);
  // Compare at the centre of every marker cell and square (OpenCV's drawing rounds edges by a pixel).
  int mismatches = 0, compared = 0;
  const double cell = board.marker_m / 6, inset = 0.5 * (board.square_m - board.marker_m);
  for (int row = 0; row < board.squares_y; ++row) {
    for (int col = 0; col < board.squares_x; ++col) {
      std::vector<Eigen::Vector2d> points = {{(col + 0.5) * board.square_m, (row + 0.03) * board.square_m}};
      for (int cy = 0; cy < 6; ++cy)
        for (int cx = 0; cx < 6; ++cx)
          points.push_back({col * board.square_m + inset + (cx + 0.5) * cell, row * board.square_m + inset + (cy + 0.5) * cell});
      for (const auto& p : points) {
        const int x = static_cast<int>(p.x() / board.square_m * px_per_square);
        const int y = static_cast<int>(p.y() / board.square_m * px_per_square);
        if ((board.Reflectance(p.x(), p.y()) > 0.5) != (drawn.at<uint8_t>(y, x) > 127)) ++mismatches;
        ++compared;
      }
    }
  }
  CHECK(compared == board.squares_x * board.squares_y * 37);
  CHECK(mismatches == 0);
  CharucoPattern even = board;
  even.squares_y = 6;
  CHECK_THROWS_WITH(even.Check(), Catch::Contains("even"));
}

TEST_CASE("render: both hands drawn, distinguishable, z-buffered", "[synth][render]") {
  const Camera cam = FrontalCamera(320, 180, 0.0);
  const RayGrid rays(cam);
  std::array<double, kFrameJoints * 3> joints;
  const auto left = FlatHand(Hand::kLeft, Eigen::Vector3d(-0.06, 0, 1.0));
  const auto right = FlatHand(Hand::kRight, Eigen::Vector3d(0.06, 0, 1.0));
  std::copy(left.begin(), left.end(), joints.begin());
  std::copy(right.begin(), right.end(), joints.begin() + 63);
  const cv::Mat image = RenderHands(cam, rays, HandCapsules(joints.data()), {true});
  // Sample the colour at each palm centre's projection: left warm (R > B), right blue (B > R).
  const Eigen::Vector2d pl = cam.Project(Eigen::Vector3d(-0.06, 0, 1.0)), pr = cam.Project(Eigen::Vector3d(0.06, 0, 1.0));
  const cv::Vec3b cl = image.at<cv::Vec3b>(int(pl.y()), int(pl.x())), cr = image.at<cv::Vec3b>(int(pr.y()), int(pr.x()));
  CHECK(cl[2] > cl[0] + 30);
  CHECK(cr[0] > cr[2] + 30);
  // Background where no hand is.
  const cv::Vec3b corner = image.at<cv::Vec3b>(2, 2);
  CHECK(corner[0] == corner[2]);
  // Move the right hand in front of the left one: the left palm's pixel now shows the right hand.
  const auto right_front = FlatHand(Hand::kRight, Eigen::Vector3d(-0.06, -0.08, 1.0));
  std::copy(right_front.begin(), right_front.end(), joints.begin() + 63);
  const cv::Mat occluded = RenderHands(cam, rays, HandCapsules(joints.data()), {true});
  const Eigen::Vector2d p = cam.Project(Eigen::Vector3d(-0.06, 0, 1.0));
  const cv::Vec3b c = occluded.at<cv::Vec3b>(int(p.y()), int(p.x()));
  CHECK(c[0] > c[2]);
}

TEST_CASE("detector: a joint hidden behind the other hand gets low confidence", "[synth][detector]") {
  const Camera cam = FrontalCamera(480, 270, 0.0);
  std::array<double, kFrameJoints * 3> joints;
  // The right hand 8 cm in front of the left one, on the camera's line of sight (the camera looks along +y).
  const auto left = FlatHand(Hand::kLeft, Eigen::Vector3d(0.0, 0.0, 1.0));
  const auto right = FlatHand(Hand::kRight, Eigen::Vector3d(0.0, -0.08, 1.0));
  std::copy(left.begin(), left.end(), joints.begin());
  std::copy(right.begin(), right.end(), joints.begin() + 63);
  const auto capsules = HandCapsules(joints.data());
  DetectorOptions o;
  o.noise_px = 0;
  o.outlier_rate = 0;
  o.swap_rate = 0;
  o.miss_rate = 0;
  // Find the left joints the right hand covers, by the ray test, and compare their confidence.
  const auto occlusion = JointOcclusion(cam, joints.data(), capsules);
  const int middle_mcp_left = FrameIndex(Hand::kLeft, Joint::kMiddleMcp);
  const int middle_mcp_right = FrameIndex(Hand::kRight, Joint::kMiddleMcp);
  CHECK(occlusion[middle_mcp_left] >= 0.8f);
  CHECK(occlusion[middle_mcp_right] == 0.0f);
  const ViewDetection det = SimulateDetection(cam, joints.data(), capsules, o, 1, 0, 0);
  REQUIRE(det.missed[0] == 0);
  REQUIRE(det.missed[1] == 0);
  const float hidden = det.reported[middle_mcp_left * 3 + 2], seen = det.reported[middle_mcp_right * 3 + 2];
  INFO("hidden " << hidden << " visible " << seen);
  CHECK(hidden < 0.35f);
  CHECK(seen > 0.9f);
  // The same left hand alone is visible.
  const auto alone = JointOcclusion(cam, joints.data(), std::vector<Capsule>(capsules.begin(), capsules.begin() + capsules.size() / 2));
  CHECK(alone[middle_mcp_left] == 0.0f);
}

TEST_CASE("detector: swaps, misses and outliers follow their rates and the JSON layouts", "[synth][detector]") {
  const Rig rig = MakeDomeRig([] {
    DomeRigOptions r;
    r.num_cameras = 20;
    r.width = 320;
    r.height = 180;
    return r;
  }());
  std::array<double, kFrameJoints * 3> joints;
  const auto left = FlatHand(Hand::kLeft, Eigen::Vector3d(-0.07, 0, 1.0));
  const auto right = FlatHand(Hand::kRight, Eigen::Vector3d(0.07, 0, 1.0));
  std::copy(left.begin(), left.end(), joints.begin());
  std::copy(right.begin(), right.end(), joints.begin() + 63);
  const auto capsules = HandCapsules(joints.data());
  DetectorOptions o;
  o.swap_rate = 0.2;
  o.outlier_rate = 0.1;
  o.miss_rate = 0.1;
  int swaps = 0, outliers = 0, misses = 0, views = 0;
  for (int f = 0; f < 25; ++f) {
    for (int c = 0; c < rig.size(); ++c) {
      const auto d = SimulateDetection(rig.cameras[c], joints.data(), capsules, o, 3, c, f);
      ++views;
      swaps += d.swapped;
      misses += d.missed[0] + d.missed[1];
      for (auto v : d.outlier) outliers += v;
      if (!d.json.empty()) {
        REQUIRE(d.json.contains("multi_hand_landmarks"));
        REQUIRE(d.json["multi_hand_landmarks"].size() == d.json["multi_handedness"].size());
        for (const auto& h : d.json["multi_hand_landmarks"]) REQUIRE(h["landmark"].size() == 21u);
      }
    }
  }
  CHECK(swaps / double(views) == Approx(0.2).margin(0.05));
  CHECK(outliers / double(views * kFrameJoints) == Approx(0.1).margin(0.02));
  CHECK(misses / double(views * 2) >= 0.07);
  o.format = "tasks";
  const auto t = SimulateDetection(rig.cameras[0], joints.data(), capsules, o, 3, 0, 0);
  REQUIRE(t.json.contains("hand_landmarks"));
  REQUIRE(t.json.contains("handedness"));
  REQUIRE(t.json.contains("hand_world_landmarks"));
  // Labels name the subject's hands; --mirrored gives the legacy selfie convention instead.
  DetectorOptions clean;
  clean.swap_rate = 0;
  clean.miss_rate = 0;
  clean.outlier_rate = 0;
  for (bool mirrored : {false, true}) {
    clean.mirrored = mirrored;
    const auto d = SimulateDetection(rig.cameras[0], joints.data(), capsules, clean, 3, 0, 0);
    REQUIRE(d.json["multi_hand_landmarks"].size() == 2u);
    for (size_t h = 0; h < 2; ++h) {
      const std::string label = d.json["multi_handedness"][h]["classification"][0]["label"];
      // Which hand this entry is: the one whose true projections its landmarks are closest to.
      double to_left = 0, to_right = 0;
      for (int j = 0; j < kJointsPerHand; ++j) {
        const auto& lm = d.json["multi_hand_landmarks"][h]["landmark"][j];
        const Eigen::Vector2d p(lm["x"].get<double>() * rig.cameras[0].width, lm["y"].get<double>() * rig.cameras[0].height);
        to_left += (p - rig.cameras[0].Project(Eigen::Vector3d(&joints[j * 3]))).norm();
        to_right += (p - rig.cameras[0].Project(Eigen::Vector3d(&joints[(kJointsPerHand + j) * 3]))).norm();
      }
      const bool is_left = to_left < to_right;
      CHECK(label == ((is_left != mirrored) ? "Left" : "Right"));
    }
  }
  o.format = "openpose";
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--detections-format"));
}
