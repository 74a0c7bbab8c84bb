#include <Eigen/Geometry>
#include <catch2/catch.hpp>

#include "generation/representation.h"
#include "motion_fixture.h"

namespace handrig {
namespace {

double MaxJointDiff(const std::vector<float>& a, const std::vector<float>& b) {
  REQUIRE(a.size() == b.size());
  double m = 0;
  for (size_t i = 0; i < a.size(); ++i) m = std::max(m, std::abs(double(a[i]) - double(b[i])));
  return m;
}

TEST_CASE("alignment puts the left wrist of the first frame at the origin and the left R vector along +x",
          "[representation]") {
  const HandModels models = StandinHandModels();
  const TwoHandMotionClip clip = test::SyntheticClip(30, 7);
  const WindowAlignment a = ComputeAlignment(clip, models);
  const TwoHandMotionClip aligned = ApplyAlignment(clip, a, models);
  for (int c = 0; c < 3; ++c) CHECK(std::abs(aligned.joint(0, 0)[c]) < 1e-6);
  const auto& go = aligned.hands[0][0].global_orient;
  const Eigen::Vector3d v(go[0], go[1], go[2]);
  const Eigen::Matrix3d R =
      v.norm() > 0 ? Eigen::AngleAxisd(v.norm(), v.normalized()).toRotationMatrix() : Eigen::Matrix3d::Identity();
  CHECK((R.col(0) - Eigen::Vector3d::UnitX()).norm() < 1e-6);
  // Parameters move with the joints: forward kinematics of the aligned parameters gives the aligned joints.
  CHECK(MaxJointDiff(JointsOfParams(aligned.hands, models), aligned.joints) < 1e-5);
  // And the inverse brings the world back.
  const TwoHandMotionClip back = UndoAlignment(aligned, a, models);
  CHECK(MaxJointDiff(back.joints, clip.joints) < 1e-5);
  CHECK(MaxJointDiff(JointsOfParams(back.hands, models), clip.joints) < 1e-5);
}

TEST_CASE("both representations round-trip to joints within 1e-5 m, and decoded parameters agree with them",
          "[representation]") {
  const HandModels models = StandinHandModels();
  for (const Representation r : {Representation::kLocal, Representation::kGlobal}) {
    for (uint64_t seed : {3u, 11u}) {
      INFO(RepresentationName(r) << " seed " << seed);
      const TwoHandMotionClip clip = test::SyntheticClip(120, seed, static_cast<MotionCategory>(seed % 4));
      const TwoHandMotionClip aligned = ApplyAlignment(clip, ComputeAlignment(clip, models), models);
      const std::vector<float> x = EncodeMotion(r, aligned);
      REQUIRE(x.size() == size_t(120) * FeatureCount(r));
      const TwoHandMotionClip decoded = DecodeMotion(r, x.data(), 120, models);
      CHECK(MaxJointDiff(decoded.joints, aligned.joints) < 1e-5);
      // Parameters: forward kinematics of the decoded parameters reproduces the joints, and the betas
      // found by least squares are the subject's.
      CHECK(MaxJointDiff(JointsOfParams(decoded.hands, models), aligned.joints) < 1e-5);
      for (int h = 0; h < 2; ++h) {
        REQUIRE(decoded.hands[0][h].betas.size() == clip.hands[0][h].betas.size());
        for (size_t b = 0; b < clip.hands[0][h].betas.size(); ++b) {
          CHECK(decoded.hands[0][h].betas[b] == Approx(clip.hands[0][h].betas[b]).margin(1e-3));
        }
      }
    }
  }
}

TEST_CASE("the local representation carries the right hand's R_init, T_init and the root velocities",
          "[representation]") {
  const HandModels models = StandinHandModels();
  const TwoHandMotionClip clip = test::SyntheticClip(20, 5);
  const TwoHandMotionClip aligned = ApplyAlignment(clip, ComputeAlignment(clip, models), models);
  const std::vector<float> x = EncodeMotion(Representation::kLocal, aligned);
  const FeatureLayout l = LayoutOf(Representation::kLocal);
  const int D = kLocalFeatures;
  for (int f = 1; f < 20; ++f) {
    for (int h = 0; h < 2; ++h) {
      for (int c = 0; c < 3; ++c) {
        const double v = aligned.joint(f, h * 21)[c] - aligned.joint(f - 1, h * 21)[c];
        CHECK(x[f * D + l.root_linear_velocity[h] + c] == Approx(v).margin(1e-6));
      }
    }
    // T_init is the right wrist of the first frame, in every frame.
    for (int c = 0; c < 3; ++c)
      CHECK(x[f * D + l.right_init_translation + c] == Approx(aligned.joint(0, 21)[c]).margin(1e-6));
  }
  CHECK(TrajectoryChannels().size() == 4 * 2 + 3 * 2 + 4 + 3);
}

}  // namespace
}  // namespace handrig
