#include "fitting/hand_evaluator.h"

#include <ceres/jet.h>

#include <cmath>
#include <cstring>

#include "core/error.h"

namespace handrig {

namespace {

using hand_model_internal::MatMul3;
using hand_model_internal::MatVec3;

// Right Jacobian of SO(3) at axis-angle w (row-major 3x3): R(w + δ) ≈ R(w)·Exp(J_r(w)·δ).
void RightJacobian(const double* w, double* J) {
  const double t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  double a, b;  // J = I - a [w]x + b [w]x^2
  if (t2 < 1e-10) {
    a = 0.5 - t2 / 24.0;
    b = 1.0 / 6.0 - t2 / 120.0;
  } else {
    const double t = std::sqrt(t2);
    a = (1.0 - std::cos(t)) / t2;
    b = (t - std::sin(t)) / (t2 * t);
  }
  const double K[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  double K2[9];
  MatMul3(K, K, K2);
  for (int i = 0; i < 9; ++i) J[i] = (i % 4 == 0 ? 1.0 : 0.0) - a * K[i] + b * K2[i];
}

// out = -[v]x · M (3x3).
void NegSkewTimes(const double* v, const double* M, double* out) {
  const double S[9] = {0, v[2], -v[1], -v[2], 0, v[0], v[1], -v[0], 0};  // -[v]x
  MatMul3(S, M, out);
}

}  // namespace

void HandEvaluator::SetRelaxedPose(const HandModel& model) {
  for (int j = 1; j < kManoJoints; ++j) {
    const JointAxes axes = RestJointAxes(model, j);
    for (int a = 0; a < 3; ++a) relaxed_pose_[(j - 1) * 3 + a] = 0.4 * axes.flexion[a];
  }
}

void CompressedEvaluator::Rest(const double* betas, double* rest, double* d_betas) const {
  ShapedRest(model_, betas, rest);
  if (d_betas != nullptr) std::memcpy(d_betas, model_.shape_basis.data(), model_.shape_basis.size() * sizeof(double));
}

void CompressedEvaluator::Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                                   double* d_betas) const {
  double rest[kModelCoords];
  ShapedRest(model_, betas, rest);
  const double* go = pose;
  const double* hp = pose + 3;
  const double* tr = pose + 3 + kHandPoseDims;
  double rot[kManoJoints][9];
  double pos[kManoJoints][3];
  PoseJointTransforms(rest, go, hp, rot, pos);
  double p[kModelRows][3];
  for (int j = 0; j < kManoJoints; ++j) std::memcpy(p[j], pos[j], sizeof(p[j]));
  for (int t = 0; t < kFingertips; ++t) {
    const int tp = kTipParent[t], row = kManoJoints + t;
    double offset[3];
    for (int a = 0; a < 3; ++a) offset[a] = rest[row * 3 + a] - rest[tp * 3 + a];
    MatVec3(rot[tp], offset, p[row]);
    for (int a = 0; a < 3; ++a) p[row][a] += pos[tp][a];
  }
  for (int i = 0; i < kJointsPerHand; ++i) {
    const int r = kMediapipeFromMano21[i];
    for (int a = 0; a < 3; ++a) joints[i * 3 + a] = p[r][a] + tr[a];
  }
  if (d_pose != nullptr) {
    std::memset(d_pose, 0, sizeof(double) * kModelCoords * kPoseParams);
    // M_k = G_k · J_r(θ_k) for every joint.
    double M[kManoJoints][9];
    for (int k = 0; k < kManoJoints; ++k) {
      double Jr[9];
      RightJacobian(k == 0 ? go : hp + (k - 1) * 3, Jr);
      MatMul3(rot[k], Jr, M[k]);
    }
    for (int i = 0; i < kJointsPerHand; ++i) {
      const int r = kMediapipeFromMano21[i];
      double* rows = d_pose + static_cast<size_t>(i) * 3 * kPoseParams;
      for (int a = 0; a < 3; ++a) rows[a * kPoseParams + 3 + kHandPoseDims + a] = 1.0;
      for (int k = kMano21Parent[r]; k >= 0; k = kManoParent[k]) {
        double v[3], block[9];
        for (int a = 0; a < 3; ++a) v[a] = p[r][a] - pos[k][a];
        NegSkewTimes(v, M[k], block);
        const int col = k == 0 ? 0 : 3 + (k - 1) * 3;
        for (int a = 0; a < 3; ++a) {
          for (int c = 0; c < 3; ++c) rows[a * kPoseParams + col + c] = block[a * 3 + c];
        }
      }
    }
  }
  if (d_betas != nullptr) {
    const int B = model_.num_betas;
    const double* S = model_.shape_basis.data();
    std::vector<double> dP(static_cast<size_t>(kModelRows) * 3 * B, 0.0);
    auto edge = [&](int from, int to) {  // dP_to = dP_from + G_from · (S_to - S_from)
      for (int b = 0; b < B; ++b) {
        double diff[3], moved[3];
        for (int a = 0; a < 3; ++a) diff[a] = S[(to * 3 + a) * B + b] - S[(from * 3 + a) * B + b];
        MatVec3(rot[from], diff, moved);
        for (int a = 0; a < 3; ++a) dP[(to * 3 + a) * B + b] = dP[(from * 3 + a) * B + b] + moved[a];
      }
    };
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < B; ++b) dP[a * B + b] = S[a * B + b];
    }
    for (int j = 1; j < kManoJoints; ++j) edge(kManoParent[j], j);
    for (int t = 0; t < kFingertips; ++t) edge(kTipParent[t], kManoJoints + t);
    for (int i = 0; i < kJointsPerHand; ++i) {
      const int r = kMediapipeFromMano21[i];
      std::memcpy(d_betas + static_cast<size_t>(i) * 3 * B, dP.data() + static_cast<size_t>(r) * 3 * B,
                  sizeof(double) * 3 * B);
    }
  }
}

namespace {

constexpr int kMaxMeshBetas = 16;

template <int N>
void MeshJets(const HandMesh& mesh, const double* betas, const double* pose, bool with_betas, double* joints,
              double* d_pose, double* d_betas) {
  using Jet = ceres::Jet<double, N>;
  const int B = mesh.num_betas;
  Jet p[kPoseParams];
  for (int i = 0; i < kPoseParams; ++i) p[i] = Jet(pose[i], i);
  Jet out[kModelCoords];
  if (with_betas) {
    std::vector<Jet> bj(B);
    for (int b = 0; b < B; ++b) bj[b] = Jet(betas[b], kPoseParams + b);
    MeshForwardKinematics(mesh, bj.data(), p, p + 3, p + 3 + kHandPoseDims, out);
  } else {
    MeshForwardKinematics(mesh, betas, p, p + 3, p + 3 + kHandPoseDims, out);
  }
  for (int i = 0; i < kModelCoords; ++i) {
    joints[i] = out[i].a;
    if (d_pose != nullptr) {
      for (int k = 0; k < kPoseParams; ++k) d_pose[i * kPoseParams + k] = out[i].v[k];
    }
    if (d_betas != nullptr) {
      for (int b = 0; b < B; ++b) d_betas[i * B + b] = out[i].v[kPoseParams + b];
    }
  }
}

}  // namespace

void MeshEvaluator::Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                             double* d_betas) const {
  if (d_betas != nullptr) {
    if (mesh_.num_betas > kMaxMeshBetas) {
      ThrowInput("{}: the full-mesh reference differentiates at most {} shape parameters, the model has {}",
                 mesh_.name, kMaxMeshBetas, mesh_.num_betas);
    }
    MeshJets<kPoseParams + kMaxMeshBetas>(mesh_, betas, pose, true, joints, d_pose, d_betas);
  } else if (d_pose != nullptr) {
    MeshJets<kPoseParams>(mesh_, betas, pose, false, joints, d_pose, nullptr);
  } else {
    MeshForwardKinematics(mesh_, betas, pose, pose + 3, pose + 3 + kHandPoseDims, joints);
  }
}

void MeshEvaluator::Rest(const double* betas, double* rest, double* d_betas) const {
  const int V = mesh_.num_vertices, B = mesh_.num_betas;
  std::vector<double> shaped(static_cast<size_t>(V) * 3);
  for (int i = 0; i < V * 3; ++i) {
    double v = mesh_.v_template[i];
    for (int b = 0; b < B; ++b) v += mesh_.shapedirs[static_cast<size_t>(i) * B + b] * betas[b];
    shaped[i] = v;
  }
  if (d_betas != nullptr) std::memset(d_betas, 0, sizeof(double) * kModelCoords * B);
  for (int j = 0; j < kManoJoints; ++j) {
    for (int a = 0; a < 3; ++a) {
      double s = 0;
      for (const auto& e : mesh_.regressor_rows[j]) {
        s += e.weight * shaped[e.index * 3 + a];
        if (d_betas != nullptr) {
          for (int b = 0; b < B; ++b) {
            d_betas[(j * 3 + a) * B + b] += e.weight * mesh_.shapedirs[(static_cast<size_t>(e.index) * 3 + a) * B + b];
          }
        }
      }
      rest[j * 3 + a] = s;
    }
  }
  for (int t = 0; t < kFingertips; ++t) {
    const int v = mesh_.tip_vertex_ids[t], row = kManoJoints + t;
    for (int a = 0; a < 3; ++a) {
      rest[row * 3 + a] = shaped[v * 3 + a];
      if (d_betas != nullptr) {
        for (int b = 0; b < B; ++b) d_betas[(row * 3 + a) * B + b] = mesh_.shapedirs[(static_cast<size_t>(v) * 3 + a) * B + b];
      }
    }
  }
}

}  // namespace handrig
