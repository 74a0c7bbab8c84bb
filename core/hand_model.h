// The compressed hand model (MANO's layout, joints only) and its forward kinematics.
// Frames, units and the file format: docs/hand-model.md.
//
// Joint rows are in "MANO-21" order: the 16 articulated MANO joints (wrist, index1-3, middle1-3,
// pinky1-3, ring1-3, thumb1-3), then the five fingertips (thumb, index, middle, ring, pinky), each tip
// attached rigidly to its finger's distal joint. Forward kinematics returns Mediapipe order.
#pragma once

#include <array>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "core/skeleton.h"

namespace handrig {

inline constexpr int kFingertips = 5;
inline constexpr int kModelRows = kManoJoints + kFingertips;  // 21, MANO-21 order
inline constexpr int kModelCoords = kModelRows * 3;           // 63
inline constexpr int kHandPoseDims = (kManoJoints - 1) * 3;   // 45
inline constexpr int kHandModelFormatVersion = 1;

// MANO joint each fingertip (thumb, index, middle, ring, pinky) is attached to (its distal joint).
inline constexpr std::array<int, kFingertips> kTipParent = {15, 3, 6, 12, 9};
// Parent of each MANO-21 row (the 16 joints, then the tips).
inline constexpr std::array<int, kModelRows> kMano21Parent = {-1, 0, 1, 2, 0, 4,  5, 0, 7,  8, 0,
                                                              10, 11, 0, 13, 14, 15, 3, 6, 12, 9};

// One hand's compressed model. `rest` and `shape_basis` together are J(β) = rest + shape_basis·β.
struct HandModel {
  std::string name;  // e.g. "handrig-standin-right", "mano-right"
  Hand hand = Hand::kRight;
  // Rest joints at β = 0, MANO-21 rows x (x, y, z), metres, row-major.
  std::array<double, kModelCoords> rest{};
  // Joint shape basis, MANO-21 rows x 3 x B (element (row*3 + axis)*B + b), metres per unit β.
  std::vector<double> shape_basis;
  int num_betas = 0;
  // Optional pose PCA: hand_pose = hands_mean + coeffs · hands_components[:k]; empty when absent.
  std::vector<double> hands_mean;        // 45
  std::vector<double> hands_components;  // num_pca x 45, row-major
  int num_pca = 0;
  // Mesh vertex ids of the fingertips (thumb, index, middle, ring, pinky) in the source mesh, -1 if unknown.
  std::array<int, kFingertips> tip_vertex_ids{-1, -1, -1, -1, -1};

  // Throws InputError naming `what` when sizes or values are inconsistent.
  void Validate(const std::string& what) const;
};

// Writes the compressed model as an .npz (docs/hand-model.md); reads it back, validating every array.
void SaveHandModel(const HandModel& model, const std::filesystem::path& path);
HandModel LoadHandModel(const std::filesystem::path& path);

// The model mirrored in x (x -> -x): the other hand. Mirroring a right model gives a left one.
HandModel MirrorHandModel(const HandModel& model);
// Axis-angle of the mirror image of a rotation under x -> -x: (x, y, z) -> (x, -y, -z).
inline void MirrorAxisAngle(double* aa) {
  aa[1] = -aa[1];
  aa[2] = -aa[2];
}

// Rest bone lengths (metres) of the 20 bones in Mediapipe order (Bones() of core/skeleton.h) for the
// shape `betas` (num_betas values, or nullptr for β = 0).
std::array<double, kJointsPerHand - 1> BoneLengths(const HandModel& model, const double* betas);

// Anatomical axes of a MANO joint's child bone at rest (β = 0), as unit vectors in the model frame:
// `flexion` is the axis a positive rotation about which curls the bone towards the palm, `twist` is
// along the bone, `abduction` = twist x flexion. For the right stand-in flexion is about -z.
struct JointAxes {
  std::array<double, 3> flexion;
  std::array<double, 3> abduction;
  std::array<double, 3> twist;
};
JointAxes RestJointAxes(const HandModel& model, int mano_joint);

namespace hand_model_internal {
inline double ScalarOf(double x) { return x; }
template <typename J>
double ScalarOf(const J& x) {
  return x.a;  // ceres::Jet
}

// Row-major 3x3 rotation matrix from an axis-angle vector (as ceres::AngleAxisToRotationMatrix: the
// first-order form near zero keeps derivatives exact there).
template <typename T>
void AxisAngleToMatrix(const T* aa, T* R) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T theta2 = aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2];
  if (ScalarOf(theta2) > 1e-14) {
    const T theta = sqrt(theta2);
    const T wx = aa[0] / theta, wy = aa[1] / theta, wz = aa[2] / theta;
    const T c = cos(theta), s = sin(theta);
    const T one_c = T(1.0) - c;
    R[0] = c + wx * wx * one_c;
    R[1] = wx * wy * one_c - wz * s;
    R[2] = wy * s + wx * wz * one_c;
    R[3] = wz * s + wx * wy * one_c;
    R[4] = c + wy * wy * one_c;
    R[5] = -wx * s + wy * wz * one_c;
    R[6] = -wy * s + wx * wz * one_c;
    R[7] = wx * s + wy * wz * one_c;
    R[8] = c + wz * wz * one_c;
  } else {
    R[0] = T(1.0);
    R[1] = -aa[2];
    R[2] = aa[1];
    R[3] = aa[2];
    R[4] = T(1.0);
    R[5] = -aa[0];
    R[6] = -aa[1];
    R[7] = aa[0];
    R[8] = T(1.0);
  }
}

template <typename T>
void MatMul3(const T* A, const T* B, T* C) {
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      C[r * 3 + c] = A[r * 3] * B[c] + A[r * 3 + 1] * B[3 + c] + A[r * 3 + 2] * B[6 + c];
    }
  }
}

template <typename T, typename V>
void MatVec3(const T* A, const V* v, T* out) {
  for (int r = 0; r < 3; ++r) out[r] = A[r * 3] * v[0] + A[r * 3 + 1] * v[1] + A[r * 3 + 2] * v[2];
}
}  // namespace hand_model_internal

// Rest joints of a shape: rest + shape_basis·β (MANO-21 rows, 63 values). `betas` holds num_betas
// values, or is nullptr for β = 0.
template <typename T>
void ShapedRest(const HandModel& model, const T* betas, T* rest_out) {
  const int B = model.num_betas;
  for (int i = 0; i < kModelCoords; ++i) {
    T v = T(model.rest[i]);
    if (betas != nullptr) {
      const double* row = model.shape_basis.data() + static_cast<size_t>(i) * B;
      for (int b = 0; b < B; ++b) v += row[b] * betas[b];
    }
    rest_out[i] = v;
  }
}

// World transforms of the 16 MANO joints for shaped rest joints `rest` (MANO-21 rows; scalar R: double
// or T): joint j maps a rest point x of its bone to rot[j]·(x - rest_j) + pos[j]. Each joint rotates
// about its rest position; the root (wrist) by `global_orient`, the 15 others by `hand_pose` (MANO
// order, axis-angle relative to the parent, in the rest frame as MANO). No translation.
template <typename T, typename R>
void PoseJointTransforms(const R* rest, const T* global_orient, const T* hand_pose, T (*rot)[9], T (*pos)[3]) {
  using namespace hand_model_internal;
  T local[9];
  AxisAngleToMatrix(global_orient, rot[0]);
  for (int a = 0; a < 3; ++a) pos[0][a] = T(rest[a]);
  for (int j = 1; j < kManoJoints; ++j) {
    const int p = kManoParent[j];
    AxisAngleToMatrix(hand_pose + (j - 1) * 3, local);
    MatMul3(rot[p], local, rot[j]);
    R offset[3];
    for (int a = 0; a < 3; ++a) offset[a] = rest[j * 3 + a] - rest[p * 3 + a];
    MatVec3(rot[p], offset, pos[j]);
    for (int a = 0; a < 3; ++a) pos[j][a] += pos[p][a];
  }
}

// Poses shaped rest joints (MANO-21 rows) with PoseJointTransforms, adds `translation`, and writes the
// 21 joints in Mediapipe order (63 values, metres). Tips move rigidly with their distal joint.
template <typename T, typename R>
void PoseRest(const R* rest, const T* global_orient, const T* hand_pose, const T* translation, T* joints_out) {
  using namespace hand_model_internal;
  T rot[kManoJoints][9];
  T pos[kManoJoints][3];
  PoseJointTransforms(rest, global_orient, hand_pose, rot, pos);
  T mano21[kModelRows][3];
  for (int j = 0; j < kManoJoints; ++j) {
    for (int a = 0; a < 3; ++a) mano21[j][a] = pos[j][a] + translation[a];
  }
  for (int t = 0; t < kFingertips; ++t) {
    const int p = kTipParent[t];
    const int row = kManoJoints + t;
    R offset[3];
    for (int a = 0; a < 3; ++a) offset[a] = rest[row * 3 + a] - rest[p * 3 + a];
    MatVec3(rot[p], offset, mano21[row]);
    for (int a = 0; a < 3; ++a) mano21[row][a] += pos[p][a] + translation[a];
  }
  for (int i = 0; i < kJointsPerHand; ++i) {
    for (int a = 0; a < 3; ++a) joints_out[i * 3 + a] = mano21[kMediapipeFromMano21[i]][a];
  }
}

// Full forward kinematics: (β, θg, θl 15x3, translation) -> 21 joints in Mediapipe order (63 values).
template <typename T>
void ForwardKinematics(const HandModel& model, const T* betas, const T* global_orient, const T* hand_pose,
                       const T* translation, T* joints_out) {
  T rest[kModelCoords];
  ShapedRest(model, betas, rest);
  PoseRest(rest, global_orient, hand_pose, translation, joints_out);
}

// hand_pose (45) from `k` pose PCA coefficients: hands_mean + coeffs · hands_components[:k].
template <typename T>
void PcaToHandPose(const HandModel& model, const T* coeffs, int k, T* hand_pose) {
  for (int d = 0; d < kHandPoseDims; ++d) {
    T v = T(model.hands_mean.empty() ? 0.0 : model.hands_mean[d]);
    for (int c = 0; c < k; ++c) v += model.hands_components[static_cast<size_t>(c) * kHandPoseDims + d] * coeffs[c];
    hand_pose[d] = v;
  }
}

}  // namespace handrig
