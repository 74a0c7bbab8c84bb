#include "generation/representation.h"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>

#include "core/error.h"
#include "core/hand_model_standin.h"

namespace handrig {
namespace {

using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector3d;

Matrix3d MatrixOfAxisAngle(const float* aa) {
  const double v[3] = {aa[0], aa[1], aa[2]};
  double m[9];
  hand_model_internal::AxisAngleToMatrix(v, m);
  Matrix3d R;
  R << m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8];
  return R;
}

std::array<float, 3> AxisAngleOfMatrix(const Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  const Vector3d v = aa.axis() * aa.angle();
  return {static_cast<float>(v.x()), static_cast<float>(v.y()), static_cast<float>(v.z())};
}

// Unit quaternion (w, x, y, z) with w >= 0: one of the two signs, so equal rotations encode equally.
void PutQuaternion(const Matrix3d& R, float* out) {
  Quaterniond q(R);
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  out[0] = static_cast<float>(q.w());
  out[1] = static_cast<float>(q.x());
  out[2] = static_cast<float>(q.y());
  out[3] = static_cast<float>(q.z());
}

Quaterniond QuaternionOf(const float* in) {
  Quaterniond q(in[0], in[1], in[2], in[3]);
  if (q.norm() < 1e-12) return Quaterniond::Identity();
  q.normalize();
  return q;
}

Vector3d Vec(const float* p) { return Vector3d(p[0], p[1], p[2]); }
void Put(const Vector3d& v, float* out) {
  for (int a = 0; a < 3; ++a) out[a] = static_cast<float>(v[a]);
}

Vector3d RestWrist(const HandModel& model, const std::vector<float>& betas) {
  std::vector<double> b(betas.begin(), betas.end());
  b.resize(model.num_betas, 0.0);
  double rest[kModelCoords];
  ShapedRest(model, b.data(), rest);
  return Vector3d(rest[0], rest[1], rest[2]);
}

// The hand's joints relative to its wrist in the root frame for rest joints `rest` and the local pose
// (root rotation identity): linear in `rest`.
void RootSpaceJoints(const double* rest, const double* hand_pose, double* out) {
  const double zero[3] = {0, 0, 0};
  PoseRest(rest, zero, hand_pose, zero, out);
  for (int j = kJointsPerHand - 1; j >= 0; --j) {
    for (int a = 0; a < 3; ++a) out[j * 3 + a] -= out[a];
  }
}

// Least-squares betas: root-space joints of the model with each frame's local pose against `targets`
// (frames x 63, root space).
std::vector<float> FitBetas(const HandModel& model, const std::vector<std::array<double, kHandPoseDims>>& poses,
                            const std::vector<std::array<double, 63>>& targets) {
  const int B = model.num_betas;
  if (B == 0) return {};
  Eigen::MatrixXd AtA = Eigen::MatrixXd::Zero(B, B);
  Eigen::VectorXd Atb = Eigen::VectorXd::Zero(B);
  std::vector<double> basis_rest(kModelCoords);
  Eigen::MatrixXd A(63, B);
  double base[63], col[63];
  for (size_t f = 0; f < poses.size(); ++f) {
    RootSpaceJoints(model.rest.data(), poses[f].data(), base);
    for (int b = 0; b < B; ++b) {
      for (int i = 0; i < kModelCoords; ++i) basis_rest[i] = model.shape_basis[static_cast<size_t>(i) * B + b];
      RootSpaceJoints(basis_rest.data(), poses[f].data(), col);
      for (int i = 0; i < 63; ++i) A(i, b) = col[i];
    }
    Eigen::VectorXd r(63);
    for (int i = 0; i < 63; ++i) r[i] = targets[f][i] - base[i];
    AtA += A.transpose() * A;
    Atb += A.transpose() * r;
  }
  const Eigen::VectorXd beta = AtA.ldlt().solve(Atb);
  std::vector<float> out(B);
  for (int b = 0; b < B; ++b) out[b] = static_cast<float>(beta[b]);
  return out;
}

TwoHandMotionClip Transform(const TwoHandMotionClip& clip, const Matrix3d& R, const Vector3d& before,
                            const Vector3d& after, const HandModels& models) {
  // p' = R (p - before) + after
  HR_CHECK(static_cast<int>(clip.joints.size()) == clip.frames * kFrameJoints * 3);
  HR_CHECK(static_cast<int>(clip.hands.size()) == clip.frames);
  TwoHandMotionClip out = clip;
  for (int f = 0; f < clip.frames; ++f) {
    for (int j = 0; j < kFrameJoints; ++j) Put(R * (Vec(clip.joint(f, j)) - before) + after, out.joint(f, j));
    for (int h = 0; h < kHands; ++h) {
      const HandParams& p = clip.hands[f][h];
      HandParams& q = out.hands[f][h];
      q.global_orient = AxisAngleOfMatrix(R * MatrixOfAxisAngle(p.global_orient.data()));
      const Vector3d rest0 = RestWrist(models[h], p.betas);
      Put(R * (rest0 + Vec(p.translation.data()) - before) + after - rest0, q.translation.data());
    }
  }
  return out;
}

}  // namespace

HandModels StandinHandModels() { return {MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight)}; }

WindowAlignment ComputeAlignment(const TwoHandMotionClip& clip, const HandModels&) {
  HR_CHECK(clip.frames > 0 && !clip.hands.empty() && !clip.joints.empty(), "empty clip");
  WindowAlignment a;
  a.origin = Vec(clip.joint(0, FrameIndex(Hand::kLeft, Joint::kWrist)));
  a.rotation = MatrixOfAxisAngle(clip.hands[0][0].global_orient.data()).transpose();
  return a;
}

TwoHandMotionClip ApplyAlignment(const TwoHandMotionClip& clip, const WindowAlignment& a, const HandModels& models) {
  return Transform(clip, a.rotation, a.origin, Vector3d::Zero(), models);
}

TwoHandMotionClip UndoAlignment(const TwoHandMotionClip& clip, const WindowAlignment& a, const HandModels& models) {
  return Transform(clip, a.rotation.transpose(), Vector3d::Zero(), a.origin, models);
}

std::string RepresentationName(Representation r) { return r == Representation::kLocal ? "local" : "global"; }

Representation ParseRepresentation(const std::string& name) {
  if (name == "local") return Representation::kLocal;
  if (name == "global") return Representation::kGlobal;
  ThrowInput("--representation: '{}' is not local or global", name);
}

int FeatureCount(Representation r) { return r == Representation::kLocal ? kLocalFeatures : kGlobalFeatures; }

namespace {
// Local layout: left hand [Ṙ Ṫ J J̇ θ] at 0, right hand [R_init T_init Ṙ Ṫ J J̇ θ] at kLocalHandDims.
constexpr int kRightBase = kLocalHandDims;
constexpr int LocalHandBase(int h) { return h == 0 ? 0 : kRightBase + 7; }
constexpr int kDotR = 0, kDotT = 4, kJ = 7, kDotJ = 70, kTheta = 133;
// Global layout per hand at h * kGlobalHandDims: [J J̇ q_root θ].
constexpr int kGJ = 0, kGDotJ = 63, kGRoot = 126, kGTheta = 130;
}  // namespace

FeatureLayout LayoutOf(Representation r) {
  FeatureLayout l;
  for (int h = 0; h < 2; ++h) {
    if (r == Representation::kLocal) {
      l.root_angular_velocity[h] = LocalHandBase(h) + kDotR;
      l.root_linear_velocity[h] = LocalHandBase(h) + kDotT;
      l.joints[h] = LocalHandBase(h) + kJ;
    } else {
      l.root_angular_velocity[h] = l.root_linear_velocity[h] = -1;
      l.joints[h] = h * kGlobalHandDims + kGJ;
    }
  }
  if (r == Representation::kLocal) {
    l.right_init_rotation = kRightBase;
    l.right_init_translation = kRightBase + 4;
  }
  return l;
}

std::vector<int> TrajectoryChannels() {
  const FeatureLayout l = LayoutOf(Representation::kLocal);
  std::vector<int> c;
  for (int h = 0; h < 2; ++h) {
    for (int i = 0; i < 4; ++i) c.push_back(l.root_angular_velocity[h] + i);
    for (int i = 0; i < 3; ++i) c.push_back(l.root_linear_velocity[h] + i);
  }
  for (int i = 0; i < 4; ++i) c.push_back(l.right_init_rotation + i);
  for (int i = 0; i < 3; ++i) c.push_back(l.right_init_translation + i);
  return c;
}

std::vector<float> EncodeMotion(Representation r, const TwoHandMotionClip& clip) {
  HR_CHECK(clip.frames > 0 && static_cast<int>(clip.hands.size()) == clip.frames);
  const int D = FeatureCount(r), F = clip.frames;
  std::vector<float> x(static_cast<size_t>(F) * D, 0.0f);
  for (int h = 0; h < 2; ++h) {
    const int j0 = h * kJointsPerHand;
    Matrix3d R_prev;
    for (int f = 0; f < F; ++f) {
      float* row = x.data() + static_cast<size_t>(f) * D;
      const HandParams& p = clip.hands[f][h];
      const Matrix3d R = MatrixOfAxisAngle(p.global_orient.data());
      const Vector3d wrist = Vec(clip.joint(f, j0));
      if (f == 0) R_prev = R;
      float* theta = nullptr;
      if (r == Representation::kLocal) {
        float* hb = row + LocalHandBase(h);
        PutQuaternion(R_prev.transpose() * R, hb + kDotR);
        const Vector3d dT = f == 0 ? Vector3d::Zero() : Vector3d(wrist - Vec(clip.joint(f - 1, j0)));
        Put(dT, hb + kDotT);
        for (int j = 0; j < kJointsPerHand; ++j) {
          Put(R.transpose() * (Vec(clip.joint(f, j0 + j)) - wrist), hb + kJ + j * 3);
          const Vector3d v =
              f == 0 ? Vector3d::Zero() : Vector3d(Vec(clip.joint(f, j0 + j)) - Vec(clip.joint(f - 1, j0 + j)));
          Put(R.transpose() * v, hb + kDotJ + j * 3);
        }
        theta = hb + kTheta;
        if (h == 1) {
          PutQuaternion(MatrixOfAxisAngle(clip.hands[0][1].global_orient.data()), row + kRightBase);
          Put(Vec(clip.joint(0, j0)), row + kRightBase + 4);
        }
      } else {
        float* hb = row + h * kGlobalHandDims;
        for (int j = 0; j < kJointsPerHand; ++j) {
          Put(Vec(clip.joint(f, j0 + j)), hb + kGJ + j * 3);
          const Vector3d v =
              f == 0 ? Vector3d::Zero() : Vector3d(Vec(clip.joint(f, j0 + j)) - Vec(clip.joint(f - 1, j0 + j)));
          Put(v, hb + kGDotJ + j * 3);
        }
        PutQuaternion(R, hb + kGRoot);
        theta = hb + kGTheta;
      }
      for (int k = 0; k < kManoJoints - 1; ++k)
        PutQuaternion(MatrixOfAxisAngle(p.hand_pose.data() + k * 3), theta + k * 4);
      R_prev = R;
    }
  }
  return x;
}

TwoHandMotionClip DecodeMotion(Representation r, const float* x, int F, const HandModels& models) {
  HR_CHECK(F > 0);
  const int D = FeatureCount(r);
  TwoHandMotionClip clip;
  clip.frames = F;
  clip.joints.assign(static_cast<size_t>(F) * kFrameJoints * 3, 0.0f);
  clip.hands.resize(F);
  for (int h = 0; h < 2; ++h) {
    const int j0 = h * kJointsPerHand;
    std::vector<Matrix3d> roots(F);
    std::vector<Vector3d> wrists(F);
    std::vector<std::array<double, kHandPoseDims>> poses(F);
    std::vector<std::array<double, 63>> root_space(F);
    if (r == Representation::kLocal) {
      Matrix3d R = Matrix3d::Identity();
      Vector3d T = Vector3d::Zero();
      if (h == 1) {
        // R_init and T_init repeat in every frame; a sample's copies differ slightly, so take their mean.
        Eigen::Vector4d q_sum = Eigen::Vector4d::Zero();
        Vector3d t_sum = Vector3d::Zero();
        const Eigen::Vector4d q_first(x[kRightBase], x[kRightBase + 1], x[kRightBase + 2], x[kRightBase + 3]);
        for (int f = 0; f < F; ++f) {
          const float* row = x + static_cast<size_t>(f) * D;
          Eigen::Vector4d q(row[kRightBase], row[kRightBase + 1], row[kRightBase + 2], row[kRightBase + 3]);
          q_sum += q.dot(q_first) < 0 ? Eigen::Vector4d(-q) : q;
          t_sum += Vec(row + kRightBase + 4);
        }
        const float qm[4] = {static_cast<float>(q_sum[0]), static_cast<float>(q_sum[1]), static_cast<float>(q_sum[2]),
                             static_cast<float>(q_sum[3])};
        R = QuaternionOf(qm).toRotationMatrix();
        T = t_sum / F;
      }
      for (int f = 0; f < F; ++f) {
        const float* hb = x + static_cast<size_t>(f) * D + LocalHandBase(h);
        R = R * QuaternionOf(hb + kDotR).toRotationMatrix();
        T = T + Vec(hb + kDotT);
        roots[f] = R;
        wrists[f] = T;
        Put(T, clip.joint(f, j0));
        for (int j = 1; j < kJointsPerHand; ++j) Put(T + R * Vec(hb + kJ + j * 3), clip.joint(f, j0 + j));
      }
    } else {
      for (int f = 0; f < F; ++f) {
        const float* hb = x + static_cast<size_t>(f) * D + h * kGlobalHandDims;
        for (int j = 0; j < kJointsPerHand; ++j) {
          for (int a = 0; a < 3; ++a) clip.joint(f, j0 + j)[a] = hb[kGJ + j * 3 + a];
        }
        roots[f] = QuaternionOf(hb + kGRoot).toRotationMatrix();
        wrists[f] = Vec(clip.joint(f, j0));
      }
    }
    for (int f = 0; f < F; ++f) {
      const float* row = x + static_cast<size_t>(f) * D;
      const float* theta =
          r == Representation::kLocal ? row + LocalHandBase(h) + kTheta : row + h * kGlobalHandDims + kGTheta;
      HandParams& p = clip.hands[f][h];
      for (int k = 0; k < kManoJoints - 1; ++k) {
        const Eigen::AngleAxisd aa(QuaternionOf(theta + k * 4));
        const Vector3d v = aa.axis() * aa.angle();
        for (int a = 0; a < 3; ++a) {
          p.hand_pose[k * 3 + a] = static_cast<float>(v[a]);
          poses[f][k * 3 + a] = p.hand_pose[k * 3 + a];
        }
      }
      p.global_orient = AxisAngleOfMatrix(roots[f]);
      for (int j = 0; j < kJointsPerHand; ++j) {
        const Vector3d local = roots[f].transpose() * (Vec(clip.joint(f, j0 + j)) - wrists[f]);
        for (int a = 0; a < 3; ++a) root_space[f][j * 3 + a] = local[a];
      }
    }
    const std::vector<float> betas = FitBetas(models[h], poses, root_space);
    for (int f = 0; f < F; ++f) {
      HandParams& p = clip.hands[f][h];
      p.betas = betas;
      Put(wrists[f] - RestWrist(models[h], betas), p.translation.data());
    }
  }
  return clip;
}

std::vector<float> JointsOfParams(const std::vector<std::array<HandParams, 2>>& hands, const HandModels& models) {
  std::vector<float> out(hands.size() * kFrameJoints * 3);
  for (size_t f = 0; f < hands.size(); ++f) {
    for (int h = 0; h < 2; ++h) {
      const HandParams& p = hands[f][h];
      std::vector<double> b(p.betas.begin(), p.betas.end());
      b.resize(models[h].num_betas, 0.0);
      double go[3], hp[kHandPoseDims], tr[3], j[63];
      for (int a = 0; a < 3; ++a) go[a] = p.global_orient[a], tr[a] = p.translation[a];
      for (int a = 0; a < kHandPoseDims; ++a) hp[a] = p.hand_pose[a];
      ForwardKinematics(models[h], b.data(), go, hp, tr, j);
      for (int i = 0; i < 63; ++i) out[(f * kFrameJoints + h * kJointsPerHand) * 3 + i] = static_cast<float>(j[i]);
    }
  }
  return out;
}

}  // namespace handrig
