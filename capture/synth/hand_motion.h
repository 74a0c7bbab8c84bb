// Synthetic two-hand motion in hand-model parameters (β, θg, θl, translation per hand and frame) for the four
// motion categories of the seed dataset, smooth, within per-joint limits, deterministic by seed, and with the
// hands really interacting: every sequence has contacts and crossings (docs/synthetic.md).
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "core/hand_model.h"
#include "core/skeleton.h"

namespace handrig {

// The seed dataset's recorded categories.
enum class MotionCategory : int { kRandomInteraction = 0, kDailyCommunication, kFingerTutting, kSignLanguage };
inline constexpr int kMotionCategories = 4;

// "random_interaction", "daily_communication", "finger_tutting", "sign_language".
std::string_view CategoryName(MotionCategory category);
// Accepts the names above and the short forms random, daily, tutting, sign; InputError otherwise.
MotionCategory ParseCategory(const std::string& name);

// Anatomical angles of one MANO joint relative to its parent (radians): flexion (positive curls towards the
// palm), abduction (positive spreads away from the middle finger; for the thumb, away from the index), twist.
struct JointAngles {
  double flexion = 0, abduction = 0, twist = 0;
};
// The 15 articulated MANO joints (MANO order 1..15: index, middle, pinky, ring, thumb; proximal first).
using HandAngles = std::array<JointAngles, kManoJoints - 1>;

struct JointLimit {
  JointAngles min, max;
};
// Per-joint limits (radians) of the synthetic motion, MANO joints 1..15.
const std::array<JointLimit, kManoJoints - 1>& HandJointLimits();

// Converts anatomical angles to MANO's hand_pose (45 axis-angle values) through the model's rest joint axes,
// and back. The two are inverse for |rotation| < π.
class HandPoseMapper {
 public:
  explicit HandPoseMapper(const HandModel& model);
  std::array<double, kHandPoseDims> ToHandPose(const HandAngles& angles) const;
  HandAngles FromHandPose(const double* hand_pose) const;

 private:
  // Rows: flexion, abduction, twist axes of each joint in the model's rest frame, with the abduction axis
  // signed so that positive spreads.
  std::array<Eigen::Matrix3d, kManoJoints - 1> axes_;
};

struct MotionOptions {
  MotionCategory category = MotionCategory::kRandomInteraction;
  int frames = 60;
  double fps = 30.0;
  uint64_t seed = 1;
  Eigen::Vector3d centre{0.0, 0.0, 1.0};  // where the hands meet (the rig's volume centre)
  double shape_sigma = 1.0;               // β ~ N(0, shape_sigma²) for the subject
  void Check() const;                     // InputError naming the field
};

// One hand in one frame, in the model's parameters.
struct HandState {
  std::array<double, 3> global_orient{};  // axis-angle
  std::array<double, kHandPoseDims> hand_pose{};
  std::array<double, 3> translation{};    // metres
};

struct TwoHandMotion {
  MotionCategory category = MotionCategory::kRandomInteraction;
  double fps = 30.0;
  std::array<HandModel, 2> models;                      // left, right
  std::vector<double> betas;                            // the subject's shape, shared by both hands
  std::vector<std::array<HandState, 2>> hands;          // per frame: left, right
  std::vector<std::array<double, kFrameJoints * 3>> joints;  // per frame, world metres (left 0-20, right 21-41)
  int frames() const { return static_cast<int>(joints.size()); }
};

// Generates the motion with the given models (left, right; e.g. the stand-ins). Deterministic for the same
// options and models.
TwoHandMotion MakeTwoHandMotion(const MotionOptions& options, const HandModel& left, const HandModel& right);

// Closest distances between the two hands per frame.
struct InteractionFrame {
  double closest_joint_m = 0;  // min over left x right joint pairs
  double surface_gap_m = 0;    // min distance between the hands' capsule surfaces (negative: overlap)
  double lateral_m = 0;        // right palm centre minus left palm centre along the subject's right (world x)
};
std::vector<InteractionFrame> MeasureInteraction(const TwoHandMotion& motion);

// Distribution summary: closest_joint_mm / surface_gap_mm {min, median, p90, max}, contact_share (frames with a
// surface gap under 3 mm), crossings (sign changes of the lateral offset beyond ±1 cm).
struct InteractionSummary {
  double closest_joint_min_mm = 0, closest_joint_median_mm = 0, closest_joint_p90_mm = 0, closest_joint_max_mm = 0;
  double gap_min_mm = 0, gap_median_mm = 0;
  double contact_share = 0;
  int crossings = 0;
};
InteractionSummary SummariseInteraction(const std::vector<InteractionFrame>& frames);

}  // namespace handrig
