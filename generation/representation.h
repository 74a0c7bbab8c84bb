// The generator's motion representations (HandDiffuse §4.1): the window alignment and its inverse, and
// the local and global feature layouts with their encoders and decoders. Plain C++ (no libtorch).
// Feature layouts, frames and units: docs/generation.md.
#pragma once

#include <Eigen/Core>
#include <array>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/hand_model.h"
#include "core/skeleton.h"

namespace handrig {

// F frames of two-hand motion: joints (F x 42 x 3, metres, left 0-20 then right 21-41, Mediapipe order)
// and the MANO-layout parameters of both hands per frame (left, right).
struct TwoHandMotionClip {
  int frames = 0;
  std::vector<float> joints;                     // frames * kFrameJoints * 3
  std::vector<std::array<HandParams, 2>> hands;  // frames entries
  const float* joint(int frame, int frame_joint) const {
    return joints.data() + (frame * kFrameJoints + frame_joint) * 3;
  }
  float* joint(int frame, int frame_joint) { return joints.data() + (frame * kFrameJoints + frame_joint) * 3; }
};

// The left and right hand models the parameters refer to (index 0 left, 1 right).
using HandModels = std::array<HandModel, 2>;
// The stand-in models (core/hand_model_standin.h), the generator's default.
HandModels StandinHandModels();

// A window's alignment: p_aligned = rotation · (p_world − origin). `origin` is the left wrist of the first
// frame; `rotation` is the inverse of the left hand's root rotation in that frame, so the left hand's root
// axes (its R vector, the first column, along +x) become the coordinate axes.
struct WindowAlignment {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
};
// The alignment of `clip` (from its first frame); Bug when the clip is empty.
WindowAlignment ComputeAlignment(const TwoHandMotionClip& clip, const HandModels& models);
// Applies `a` (world → aligned) or its inverse (aligned → world) to joints and parameters alike:
// global_orient is rotated and translation moved so that forward kinematics stays consistent.
TwoHandMotionClip ApplyAlignment(const TwoHandMotionClip& clip, const WindowAlignment& a, const HandModels& models);
TwoHandMotionClip UndoAlignment(const TwoHandMotionClip& clip, const WindowAlignment& a, const HandModels& models);

enum class Representation : int { kLocal = 0, kGlobal = 1 };
std::string RepresentationName(Representation r);             // "local" / "global"
Representation ParseRepresentation(const std::string& name);  // InputError otherwise

// Feature counts per frame. Local, per hand: root angular velocity quaternion (4), root linear velocity (3),
// 21 joints in root space (63), their velocities in root space (63), 15 joint rotations as quaternions (60);
// the right hand adds R_init (4) and T_init (3): 193 + 200 = 393. Global, per hand: 21 joint positions
// (63), velocities (63), root rotation and 15 joint rotations as quaternions (64): 2 x 190 = 380.
inline constexpr int kLocalHandDims = 4 + 3 + 63 + 63 + 60;
inline constexpr int kLocalFeatures = 2 * kLocalHandDims + 7;
inline constexpr int kGlobalHandDims = 63 + 63 + 64;
inline constexpr int kGlobalFeatures = 2 * kGlobalHandDims;
int FeatureCount(Representation r);

// Where the named channels sit in a frame's feature vector.
struct FeatureLayout {
  // Local: offsets of each hand's Ṙ (4) and Ṫ (3), and of the right hand's R_init (4) and T_init (3).
  std::array<int, 2> root_angular_velocity{};
  std::array<int, 2> root_linear_velocity{};
  int right_init_rotation = -1;
  int right_init_translation = -1;
  // Both: offset of each hand's joint positions (63: root-space for local, aligned world for global).
  std::array<int, 2> joints{};
};
FeatureLayout LayoutOf(Representation r);
// Channels (indices into a frame's features) of the trajectory condition: both hands' Ṙ and Ṫ and the
// right hand's R_init, T_init (local representation only; Bug for global).
std::vector<int> TrajectoryChannels();

// Encodes an aligned clip (frames x FeatureCount(r), row-major).
std::vector<float> EncodeMotion(Representation r, const TwoHandMotionClip& aligned);
// Decodes features back to an aligned clip: joints straight from the features (local: by integrating the
// root velocities from the first frame's pose), parameters from the rotations, each hand's betas by linear
// least squares of the model's root-space joints against the decoded ones over all frames, and translation
// from the decoded wrist. Accepts the features of a sample (quaternions need not be unit).
TwoHandMotionClip DecodeMotion(Representation r, const float* features, int frames, const HandModels& models);

// Forward kinematics of every frame's parameters (what DecodeMotion's parameters mean as joints).
std::vector<float> JointsOfParams(const std::vector<std::array<HandParams, 2>>& hands, const HandModels& models);

}  // namespace handrig
