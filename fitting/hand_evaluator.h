// Evaluates a hand model's joints and their derivatives for the fitter: the compressed model with an
// analytic Jacobian, or the full mesh (every vertex shaped and skinned) with automatic differentiation.
// Both answer the same question, so the fitter solves the same problem through either.
#pragma once

#include <array>
#include <memory>
#include <vector>

#include "core/hand_mesh.h"
#include "core/hand_model.h"

namespace handrig {

// Pose parameters, in this order: global_orient (3), hand_pose (45), translation (3).
inline constexpr int kPoseParams = 3 + kHandPoseDims + 3;

class HandEvaluator {
 public:
  virtual ~HandEvaluator() = default;
  virtual int num_betas() const = 0;
  virtual Hand hand() const = 0;
  // Joints (Mediapipe order, 63 values, metres) at shape `betas` and pose `pose` (kPoseParams). When
  // given, `d_pose` receives d joints / d pose (63 x kPoseParams, row-major) and `d_betas` d joints /
  // d betas (63 x num_betas).
  virtual void Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                        double* d_betas) const = 0;
  // Rest joints (MANO-21 rows, 63) of a shape and, when given, their derivative (63 x num_betas).
  virtual void Rest(const double* betas, double* rest, double* d_betas) const = 0;
  // A relaxed hand (every finger joint flexed 0.4 rad about its rest flexion axis), the fitter's second
  // cold start beside the flat hand.
  const std::array<double, kHandPoseDims>& relaxed_pose() const { return relaxed_pose_; }

 protected:
  void SetRelaxedPose(const HandModel& model);
  std::array<double, kHandPoseDims> relaxed_pose_{};
};

// The compressed model; analytic derivatives: for a point p below joint j,
// dp/dθ_j = −[p − o_j]ₓ · G_j · J_r(θ_j) (G_j the joint's world rotation, o_j its posed position, J_r the
// right Jacobian of SO(3)).
class CompressedEvaluator : public HandEvaluator {
 public:
  explicit CompressedEvaluator(HandModel model) : model_(std::move(model)) { SetRelaxedPose(model_); }
  int num_betas() const override { return model_.num_betas; }
  Hand hand() const override { return model_.hand; }
  void Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                double* d_betas) const override;
  void Rest(const double* betas, double* rest, double* d_betas) const override;
  const HandModel& model() const { return model_; }

 private:
  HandModel model_;
};

// The full vertex-level model: shape blend of every vertex, the joint regressor, forward kinematics and
// linear blend skinning of every vertex (MeshForwardKinematics), differentiated with ceres::Jet.
class MeshEvaluator : public HandEvaluator {
 public:
  explicit MeshEvaluator(HandMesh mesh) : mesh_(std::move(mesh)) { SetRelaxedPose(CompressHandMesh(mesh_)); }
  int num_betas() const override { return mesh_.num_betas; }
  Hand hand() const override { return mesh_.hand; }
  void Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                double* d_betas) const override;
  void Rest(const double* betas, double* rest, double* d_betas) const override;
  const HandMesh& mesh() const { return mesh_; }

 private:
  HandMesh mesh_;
};

}  // namespace handrig
