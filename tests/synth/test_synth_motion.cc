#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>

#include "capture/synth/hand_geometry.h"
#include "capture/synth/hand_motion.h"
#include "core/hand_model_standin.h"

using namespace handrig;

namespace {
TwoHandMotion Make(MotionCategory c, int frames, uint64_t seed) {
  MotionOptions o;
  o.category = c;
  o.frames = frames;
  o.seed = seed;
  return MakeTwoHandMotion(o, MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight));
}
}  // namespace

TEST_CASE("motion: the hands touch and cross in every category", "[synth][motion]") {
  for (int c = 0; c < kMotionCategories; ++c) {
    const auto category = static_cast<MotionCategory>(c);
    for (uint64_t seed : {1, 2, 3}) {
      const auto motion = Make(category, 150, seed);
      const auto s = SummariseInteraction(MeasureInteraction(motion));
      INFO(CategoryName(category) << " seed " << seed);
      std::printf("%-20s seed %d: closest joint min %.1f median %.1f p90 %.1f mm; gap min %.1f median %.1f mm; "
                  "contact %.0f %%; crossings %d\n",
                  std::string(CategoryName(category)).c_str(), int(seed), s.closest_joint_min_mm,
                  s.closest_joint_median_mm, s.closest_joint_p90_mm, s.gap_min_mm, s.gap_median_mm,
                  100 * s.contact_share, s.crossings);
      CHECK(s.gap_min_mm < 2.0);    // the surfaces touch
      CHECK(s.gap_min_mm > -3.0);   // and do not pass through each other
      CHECK(s.contact_share > 0.03);
      CHECK(s.crossings >= 1);
      CHECK(s.closest_joint_median_mm < 80.0);  // close interaction, not two hands apart
    }
  }
}

TEST_CASE("motion: joints stay within their limits", "[synth][motion]") {
  const auto& limits = HandJointLimits();
  for (int c = 0; c < kMotionCategories; ++c) {
    const auto motion = Make(static_cast<MotionCategory>(c), 120, 7);
    for (int h = 0; h < 2; ++h) {
      const HandPoseMapper mapper(motion.models[h]);
      for (const auto& frame : motion.hands) {
        const HandAngles a = mapper.FromHandPose(frame[h].hand_pose.data());
        for (int j = 0; j < kManoJoints - 1; ++j) {
          INFO("category " << c << " hand " << h << " MANO joint " << j + 1);
          CHECK(a[j].flexion >= limits[j].min.flexion - 1e-9);
          CHECK(a[j].flexion <= limits[j].max.flexion + 1e-9);
          CHECK(a[j].abduction >= limits[j].min.abduction - 1e-9);
          CHECK(a[j].abduction <= limits[j].max.abduction + 1e-9);
          CHECK(a[j].twist >= limits[j].min.twist - 1e-9);
          CHECK(a[j].twist <= limits[j].max.twist + 1e-9);
        }
      }
    }
  }
}

TEST_CASE("motion: smooth, moving, and deterministic by seed", "[synth][motion]") {
  for (int c = 0; c < kMotionCategories; ++c) {
    const auto motion = Make(static_cast<MotionCategory>(c), 150, 11);
    double max_accel = 0, path = 0;
    for (int f = 1; f + 1 < motion.frames(); ++f) {
      for (int k = 0; k < kFrameJoints; ++k) {
        Eigen::Vector3d acc, vel;
        for (int a = 0; a < 3; ++a) {
          acc[a] = motion.joints[f + 1][k * 3 + a] - 2 * motion.joints[f][k * 3 + a] + motion.joints[f - 1][k * 3 + a];
          vel[a] = motion.joints[f + 1][k * 3 + a] - motion.joints[f][k * 3 + a];
        }
        max_accel = std::max(max_accel, acc.norm());
        path += vel.norm();
      }
    }
    std::printf("%-20s max joint acceleration %.2f mm/frame^2, mean joint path %.0f mm over %d frames\n",
                std::string(CategoryName(static_cast<MotionCategory>(c))).c_str(), 1000 * max_accel,
                1000 * path / kFrameJoints, motion.frames());
    CHECK(max_accel < 0.025);              // 25 mm/frame^2 = 22 m/s^2 at 30 fps: fast but human
    CHECK(path / kFrameJoints > 0.15);     // the joints travel
  }
  const auto a = Make(MotionCategory::kSignLanguage, 40, 5), b = Make(MotionCategory::kSignLanguage, 40, 5),
             d = Make(MotionCategory::kSignLanguage, 40, 6);
  CHECK(a.joints == b.joints);
  CHECK(a.betas == b.betas);
  CHECK(a.joints != d.joints);
}

TEST_CASE("motion: joints are the model's forward kinematics of the stored parameters", "[synth][motion]") {
  const auto motion = Make(MotionCategory::kFingerTutting, 30, 3);
  for (int f = 0; f < motion.frames(); ++f) {
    for (int h = 0; h < 2; ++h) {
      const auto& s = motion.hands[f][h];
      double out[63];
      ForwardKinematics(motion.models[h], motion.betas.data(), s.global_orient.data(), s.hand_pose.data(),
                        s.translation.data(), out);
      for (int i = 0; i < 63; ++i) REQUIRE(out[i] == Approx(motion.joints[f][h * 63 + i]).margin(1e-12));
    }
  }
}

TEST_CASE("motion: the pose mapper inverts itself and the category names parse", "[synth][motion]") {
  const auto model = MakeStandinModel(Hand::kLeft);
  const HandPoseMapper mapper(model);
  HandAngles a{};
  for (int j = 0; j < kManoJoints - 1; ++j) a[j] = {0.1 * j - 0.3, 0.05 * (j % 3), -0.02 * j};
  const auto pose = mapper.ToHandPose(a);
  const auto back = mapper.FromHandPose(pose.data());
  for (int j = 0; j < kManoJoints - 1; ++j) {
    CHECK(back[j].flexion == Approx(a[j].flexion).margin(1e-12));
    CHECK(back[j].abduction == Approx(a[j].abduction).margin(1e-12));
    CHECK(back[j].twist == Approx(a[j].twist).margin(1e-12));
  }
  // Positive flexion curls towards the palm, positive abduction spreads, for both hands.
  for (Hand hand : {Hand::kLeft, Hand::kRight}) {
    const auto m = MakeStandinModel(hand);
    const HandPoseMapper map(m);
    std::vector<double> betas(m.num_betas, 0.0);
    auto joints = [&](const HandAngles& angles) {
      const auto p = map.ToHandPose(angles);
      std::array<double, 63> j;
      const double zero[3] = {0, 0, 0};
      ForwardKinematics(m, betas.data(), zero, p.data(), zero, j.data());
      return j;
    };
    auto dist = [](const std::array<double, 63>& j, Joint a, Joint b) {
      return (Eigen::Vector3d(&j[Index(a) * 3]) - Eigen::Vector3d(&j[Index(b) * 3])).norm();
    };
    const auto rest = joints(HandAngles{});
    HandAngles spread{};
    spread[1 - 1].abduction = 0.3;   // index MCP
    spread[7 - 1].abduction = 0.3;   // pinky MCP
    spread[13 - 1].abduction = 0.3;  // thumb CMC
    const auto s = joints(spread);
    INFO("hand " << static_cast<int>(hand));
    CHECK(dist(s, Joint::kIndexTip, Joint::kMiddleTip) > dist(rest, Joint::kIndexTip, Joint::kMiddleTip) + 0.01);
    CHECK(dist(s, Joint::kPinkyTip, Joint::kRingTip) > dist(rest, Joint::kPinkyTip, Joint::kRingTip) + 0.01);
    CHECK(dist(s, Joint::kThumbTip, Joint::kIndexMcp) > dist(rest, Joint::kThumbTip, Joint::kIndexMcp) + 0.005);
    HandAngles fist{};
    for (int j : {1, 2, 3, 4, 5, 6}) fist[j - 1].flexion = 1.2;
    const auto f = joints(fist);
    // Curling brings the fingertips back towards the wrist.
    CHECK(dist(f, Joint::kIndexTip, Joint::kWrist) < dist(rest, Joint::kIndexTip, Joint::kWrist) - 0.05);
    CHECK(dist(f, Joint::kMiddleTip, Joint::kWrist) < dist(rest, Joint::kMiddleTip, Joint::kWrist) - 0.05);
  }
  CHECK(ParseCategory("tutting") == MotionCategory::kFingerTutting);
  CHECK(ParseCategory("sign_language") == MotionCategory::kSignLanguage);
  CHECK_THROWS_WITH(ParseCategory("dance"), Catch::Contains("--category"));
}
