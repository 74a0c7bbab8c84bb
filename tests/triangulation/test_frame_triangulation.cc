#include <algorithm>
#include <catch2/catch.hpp>
#include <random>

#include "tests/triangulation/synthetic_views.h"
#include "triangulation/frame_triangulation.h"
#include "triangulation/robust_triangulation.h"

namespace handrig {
namespace {

using test::MakeView;
using test::NoiseModel;
using test::RandomTwoHands;
using test::TestRig;

struct Frames {
  std::vector<std::array<Eigen::Vector3d, kFrameJoints>> truth;
  std::vector<std::vector<test::SyntheticView>> views;  // [frame][camera]
};

Frames MakeFrames(const Rig& rig, int num_frames, const NoiseModel& noise, uint64_t seed) {
  std::mt19937_64 rng(seed);
  Frames f;
  for (int i = 0; i < num_frames; ++i) {
    f.truth.push_back(RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1)));
    std::vector<test::SyntheticView> views;
    for (const Camera& cam : rig.cameras) views.push_back(MakeView(cam, f.truth.back(), noise, rng));
    f.views.push_back(std::move(views));
  }
  return f;
}

std::vector<ViewKeypoints> Views(const std::vector<test::SyntheticView>& views) {
  std::vector<ViewKeypoints> out;
  for (int c = 0; c < static_cast<int>(views.size()); ++c) out.push_back({c, &views[c].points, nullptr});
  return out;
}

struct ErrorStats {
  double sum_mm = 0;
  int count = 0;
  double mean() const { return count ? sum_mm / count : 0; }
};

ErrorStats Evaluate(const Rig& rig, const Frames& frames, const FrameTriangulationOptions& options, int min_inliers,
                    int* swaps_found = nullptr) {
  const auto cams = MakeTriangulationCameras(rig);
  ErrorStats s;
  for (size_t i = 0; i < frames.truth.size(); ++i) {
    const FrameTriangulation r = TriangulateFrame(rig, cams, Views(frames.views[i]), i, options);
    if (swaps_found) *swaps_found += static_cast<int>(r.swapped_views.size());
    for (int j = 0; j < kFrameJoints; ++j) {
      if (!(r.flags[j] & kJointMeasured) || r.joints[j * 5 + 4] < min_inliers) continue;
      const Eigen::Vector3d p(r.joints[j * 5], r.joints[j * 5 + 1], r.joints[j * 5 + 2]);
      s.sum_mm += 1000.0 * (p - frames.truth[i][j]).norm();
      ++s.count;
    }
  }
  return s;
}

TEST_CASE("robust triangulation of one point ignores confident outlier views", "[triangulation]") {
  const Rig rig = TestRig(50);
  const auto cams = MakeTriangulationCameras(rig);
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n(0, 1);
  const Eigen::Vector3d truth(0.03, -0.02, 1.05);
  std::vector<PointObservation> obs;
  for (int c = 0; c < rig.size(); ++c) {
    Eigen::Vector2d pixel = rig.cameras[c].Project(truth) + Eigen::Vector2d(n(rng), n(rng));
    if (c % 5 == 0) pixel += Eigen::Vector2d(150, -90);  // 20 % gross outliers, all confident
    const Eigen::Vector2d xy = rig.cameras[c].PixelToNormalized(pixel);
    obs.push_back({c, xy.x(), xy.y(), 0.99});
  }
  RobustTriangulationOptions options;
  const TriangulatedPoint robust = TriangulateRobust(cams, obs, options, 1);
  REQUIRE(robust.ok);
  CHECK(robust.num_inliers == 40);
  for (int c = 0; c < rig.size(); ++c) CHECK(((robust.inlier_views >> c) & 1) == (c % 5 != 0 ? 1u : 0u));
  CHECK((robust.point_in_world - truth).norm() < 0.3e-3);
  CHECK(robust.error_px < 2.0);
  CHECK(robust.hypotheses <= options.max_hypotheses);

  Eigen::Vector3d dlt;
  REQUIRE(WeightedDlt(cams, obs, &dlt));
  CHECK((dlt - truth).norm() > 5 * (robust.point_in_world - truth).norm());

  // Deterministic for a seed.
  const TriangulatedPoint again = TriangulateRobust(cams, obs, options, 1);
  CHECK(again.point_in_world == robust.point_in_world);
  CHECK(again.inlier_views == robust.inlier_views);
}

TEST_CASE("weighted DLT is exact without noise and refinement keeps it", "[triangulation]") {
  const Rig rig = TestRig(8);
  const auto cams = MakeTriangulationCameras(rig);
  const Eigen::Vector3d truth(-0.05, 0.04, 0.98);
  std::vector<PointObservation> obs;
  for (int c = 0; c < rig.size(); ++c) {
    const Eigen::Vector2d xy = rig.cameras[c].PixelToNormalized(rig.cameras[c].Project(truth));
    obs.push_back({c, xy.x(), xy.y(), 0.5 + 0.05 * c});
  }
  Eigen::Vector3d X;
  REQUIRE(WeightedDlt(cams, obs, &X));
  CHECK((X - truth).norm() < 1e-7);
  Eigen::Vector3d start = truth + Eigen::Vector3d(0.01, -0.01, 0.02);
  const double rms = RefinePoint(cams, obs, 20, &start);
  CHECK((start - truth).norm() < 1e-8);
  CHECK(rms < 1e-5);
  CHECK_FALSE(WeightedDlt(cams, std::span(obs).first(1), &X));
}

TEST_CASE("noise, outlier views, swaps and misses: MPJPE below 2 mm and 5x below weighted DLT", "[triangulation]") {
  const Rig rig = TestRig(50);
  const Frames frames = MakeFrames(rig, 40, NoiseModel(), 11);
  FrameTriangulationOptions robust;
  int swaps = 0;
  const ErrorStats r = Evaluate(rig, frames, robust, 3, &swaps);
  FrameTriangulationOptions dlt;
  dlt.method = TriangulationMethod::kWeightedDlt;
  dlt.swap_test = false;
  const ErrorStats d = Evaluate(rig, frames, dlt, 3);
  WARN("robust " << r.mean() << " mm over " << r.count << " joints; weighted DLT " << d.mean() << " mm");
  CHECK(r.count > 40 * 42 * 0.95);
  CHECK(r.mean() < 2.0);
  CHECK(d.mean() > 5 * r.mean());
  int true_swaps = 0;
  for (const auto& f : frames.views)
    for (const auto& v : f) true_swaps += v.swapped;
  CHECK(true_swaps > 20);
  CHECK(swaps >= true_swaps * 0.95);
}

TEST_CASE("a swapped view is detected, fixed and reported", "[triangulation]") {
  const Rig rig = TestRig(12);
  const auto cams = MakeTriangulationCameras(rig);
  NoiseModel clean;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  std::mt19937_64 rng(3);
  const auto truth = RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1));
  std::vector<test::SyntheticView> views;
  for (const Camera& cam : rig.cameras) views.push_back(MakeView(cam, truth, clean, rng));
  for (int j = 0; j < kJointsPerHand; ++j)
    for (int k = 0; k < 3; ++k) std::swap(views[4].points[j * 3 + k], views[4].points[(j + kJointsPerHand) * 3 + k]);
  const FrameTriangulation r = TriangulateFrame(rig, cams, Views(views), 0, FrameTriangulationOptions());
  REQUIRE(r.swapped_views == std::vector<int>{4});
  for (int j = 0; j < kFrameJoints; ++j) {
    REQUIRE((r.flags[j] & kJointMeasured));
    CHECK(((r.inliers[j] >> 4) & 1) == 1u);  // the fixed view counts as an inlier again
    int seen = 0;                            // views that detected the joint (view 4 in the other slot)
    for (int c = 0; c < rig.size(); ++c) seen += std::isfinite(views[c].points[(c == 4 ? OtherHandJoint(j) : j) * 3]);
    CHECK(r.joints[j * 5 + 4] == Approx(seen));
  }
  CHECK_FALSE(r.needs_review);
}

TEST_CASE("joints seen by too few views are flagged for review and view scores rank six views", "[triangulation]") {
  const Rig rig = TestRig(10);
  const auto cams = MakeTriangulationCameras(rig);
  NoiseModel clean;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  std::mt19937_64 rng(5);
  const auto truth = RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1));
  std::vector<test::SyntheticView> views;
  for (const Camera& cam : rig.cameras) views.push_back(MakeView(cam, truth, clean, rng));
  const int tip = FrameIndex(Hand::kRight, Joint::kIndexTip);
  const int pip = FrameIndex(Hand::kLeft, Joint::kRingPip);
  for (int c = 2; c < rig.size(); ++c) views[c].points[tip * 3 + 2] = 0.5f;  // confident in 2 views only
  for (int c = 0; c < rig.size(); ++c) views[c].points[pip * 3 + 2] = 0.2f;  // never confident
  for (int j = 0; j < kFrameJoints; ++j) views[7].points[j * 3 + 2] = 0.6f;  // a poorly seen view
  // By default two views are too few to expose an outlier: the joint is left out and needs review.
  const FrameTriangulation d = TriangulateFrame(rig, cams, Views(views), 0, FrameTriangulationOptions());
  CHECK_FALSE((d.flags[tip] & kJointMeasured));
  CHECK((d.flags[tip] & kJointNeedsReview));
  // Allowed two views, it is measured but still needs review.
  FrameTriangulationOptions two;
  two.robust.min_views = 2;
  const FrameTriangulation r = TriangulateFrame(rig, cams, Views(views), 0, two);
  CHECK((r.flags[tip] & kJointMeasured));
  CHECK((r.flags[tip] & kJointNeedsReview));
  CHECK(r.joints[tip * 5 + 4] == Approx(2));
  CHECK_FALSE((r.flags[pip] & kJointMeasured));
  CHECK((r.flags[pip] & kJointNeedsReview));
  CHECK(std::isnan(r.joints[pip * 5]));
  CHECK(r.joints_review == 2);
  CHECK(r.needs_review);
  REQUIRE(r.view_scores.size() == 10u);
  int ranked = 0;
  for (const auto& s : r.view_scores) {
    if (s.rank) ++ranked;
    REQUIRE(s.agreement_px);
    CHECK(*s.agreement_px < 3.0);
    REQUIRE(s.overlap);
  }
  CHECK(ranked == 6);
  CHECK_FALSE(r.view_scores[7].rank);
  CHECK(r.view_scores[7].occlusion > 0.3);
}

TEST_CASE("every lens model's distortion is undone before triangulating", "[triangulation]") {
  Rig rig = TestRig(12);
  for (int c = 0; c < rig.size(); ++c) {
    Camera& cam = rig.cameras[c];
    cam.distortion.fill(0.0);
    if (c % 3 == 0) {
      cam.model = LensModel::kOpenCV5;
      cam.distortion = {-0.12 + 0.02 * c, 0.05, 0.001, -0.0008, -0.01};
    } else if (c % 3 == 1) {
      cam.model = LensModel::kRational8;
      cam.distortion = {-0.2, 0.04, 0.0005, 0.0004, 0.002, 0.05, -0.01, 0.003};
    } else {
      cam.model = LensModel::kFisheye4;
      cam.distortion = {0.05 - 0.01 * c, 0.01, -0.002, 0.0005};
    }
  }
  rig.Check();
  const auto cams = MakeTriangulationCameras(rig);
  NoiseModel clean;
  clean.noise_px = 0;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  std::mt19937_64 rng(13);
  const auto truth = RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1));
  std::vector<test::SyntheticView> views;
  for (const Camera& cam : rig.cameras) views.push_back(MakeView(cam, truth, clean, rng));
  for (auto method : {TriangulationMethod::kRobust, TriangulationMethod::kWeightedDlt}) {
    FrameTriangulationOptions o;
    o.method = method;
    const FrameTriangulation r = TriangulateFrame(rig, cams, Views(views), 0, o);
    for (int j = 0; j < kFrameJoints; ++j) {
      REQUIRE((r.flags[j] & kJointMeasured));
      const Eigen::Vector3d p(r.joints[j * 5], r.joints[j * 5 + 1], r.joints[j * 5 + 2]);
      CHECK((p - truth[j]).norm() < 20e-6);  // the pixels are floats: about 1e-4 px of rounding
      CHECK(r.joints[j * 5 + 3] < 0.01);     // RMS reprojection error, px
    }
    for (const auto& s : r.view_scores) CHECK(*s.agreement_px < 0.01);
  }
}

}  // namespace
}  // namespace handrig
