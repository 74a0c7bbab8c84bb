#include "generation/metrics.h"

#include <ATen/ATen.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <random>

#include "core/error.h"
#include "core/hand_model_standin.h"

namespace handrig {

FeatureStats ComputeFeatureStats(const at::Tensor& features) {
  if (features.dim() != 2 || features.size(0) < 2)
    ThrowInput("FID: features must be [N >= 2, D], got {} samples of rank {}",
               features.dim() > 0 ? features.size(0) : 0, features.dim());
  const at::Tensor x = features.to(at::kDouble);
  FeatureStats s;
  s.mean = x.mean(0);
  const at::Tensor centred = x - s.mean;
  s.cov = centred.t().matmul(centred) / static_cast<double>(x.size(0) - 1);
  return s;
}

namespace {
// Symmetric positive semi-definite square root (eigenvalues below 0 from round-off clamped).
at::Tensor SqrtPsd(const at::Tensor& m) {
  const auto [values, vectors] = at::linalg_eigh(0.5 * (m + m.t()));
  return vectors.matmul(at::diag(values.clamp_min(0).sqrt())).matmul(vectors.t());
}
}  // namespace

double FrechetDistance(const FeatureStats& a, const FeatureStats& b) {
  HR_CHECK(a.mean.numel() == b.mean.numel(), "feature sizes differ: {} vs {}", a.mean.numel(), b.mean.numel());
  const double mean_term = (a.mean - b.mean).pow(2).sum().item<double>();
  const at::Tensor root_a = SqrtPsd(a.cov);
  const at::Tensor inner = root_a.matmul(b.cov).matmul(root_a);
  const at::Tensor eig = at::linalg_eigvalsh(0.5 * (inner + inner.t()));
  const double cross = eig.clamp_min(0).sqrt().sum().item<double>();
  const double value = mean_term + a.cov.trace().item<double>() + b.cov.trace().item<double>() - 2.0 * cross;
  return std::max(0.0, value);  // ≥ 0 in exact arithmetic; round-off can dip below for identical sets
}

double Fid(const at::Tensor& features_a, const at::Tensor& features_b) {
  if (features_a.dim() != 2 || features_b.dim() != 2 || features_a.size(1) != features_b.size(1))
    ThrowInput("FID: feature sets must be [N, D] of the same D");
  return FrechetDistance(ComputeFeatureStats(features_a), ComputeFeatureStats(features_b));
}

double Diversity(const at::Tensor& features, int pairs, uint64_t seed) {
  if (features.dim() != 2 || features.size(0) < 2) ThrowInput("Diversity: features must be [N >= 2, D]");
  if (pairs < 1) ThrowInput("Diversity: pairs must be >= 1, got {}", pairs);
  const at::Tensor x = features.to(at::kDouble).contiguous();
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int64_t> pick(0, x.size(0) - 1);
  std::vector<int64_t> first(pairs), second(pairs);
  for (int i = 0; i < pairs; ++i) first[i] = pick(rng), second[i] = pick(rng);
  const at::Tensor a = x.index_select(0, at::tensor(first, at::kLong));
  const at::Tensor b = x.index_select(0, at::tensor(second, at::kLong));
  return (a - b).norm(2, 1).mean().item<double>();
}

// ---------------------------------------------------------------------------------------------------------
// Penetration.

namespace {

using Vec = std::array<double, 3>;
inline Vec Sub(const double* a, const double* b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline double Dot(const Vec& a, const Vec& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Vec Cross(const Vec& a, const Vec& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline double Norm(const Vec& a) { return std::sqrt(Dot(a, a)); }

// Solid angle of triangle (a, b, c) seen from the origin (Van Oosterom & Strackee), positive when the
// triangle's counter-clockwise side faces away from the origin.
double SolidAngle(const Vec& a, const Vec& b, const Vec& c) {
  const double la = Norm(a), lb = Norm(b), lc = Norm(c);
  const double det = Dot(a, Cross(b, c));
  const double den = la * lb * lc + Dot(a, b) * lc + Dot(a, c) * lb + Dot(b, c) * la;
  return 2.0 * std::atan2(det, den);
}

// Squared distance from p to triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5).
double PointTriangleDistance2(const Vec& p, const Vec& a, const Vec& b, const Vec& c) {
  auto d2 = [&](const Vec& q) {
    const Vec d = {p[0] - q[0], p[1] - q[1], p[2] - q[2]};
    return Dot(d, d);
  };
  auto along = [](const Vec& o, const Vec& u, double t) {
    return Vec{o[0] + t * u[0], o[1] + t * u[1], o[2] + t * u[2]};
  };
  const Vec ab = {b[0] - a[0], b[1] - a[1], b[2] - a[2]}, ac = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
  const Vec ap = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
  const double d1 = Dot(ab, ap), d2v = Dot(ac, ap);
  if (d1 <= 0 && d2v <= 0) return d2(a);
  const Vec bp = {p[0] - b[0], p[1] - b[1], p[2] - b[2]};
  const double d3 = Dot(ab, bp), d4 = Dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return d2(b);
  const double vc = d1 * d4 - d3 * d2v;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return d2(along(a, ab, d1 / (d1 - d3)));
  const Vec cp = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
  const double d5 = Dot(ab, cp), d6 = Dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return d2(c);
  const double vb = d5 * d2v - d1 * d6;
  if (vb <= 0 && d2v >= 0 && d6 <= 0) return d2(along(a, ac, d2v / (d2v - d6)));
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const Vec bc = {c[0] - b[0], c[1] - b[1], c[2] - b[2]};
    return d2(along(b, bc, (d4 - d3) / ((d4 - d3) + (d5 - d6))));
  }
  const double denom = 1.0 / (va + vb + vc);
  const double v = vb * denom, w = vc * denom;
  return d2(Vec{a[0] + ab[0] * v + ac[0] * w, a[1] + ab[1] * v + ac[1] * w, a[2] + ab[2] * v + ac[2] * w});
}

int Find(std::vector<int>& parent, int i) {
  while (parent[i] != i) i = parent[i] = parent[parent[i]];
  return i;
}

}  // namespace

PenetrationMeter::PenetrationMeter(HandMesh left, HandMesh right) : meshes_{std::move(left), std::move(right)} {
  for (int h = 0; h < 2; ++h) {
    const HandMesh& mesh = meshes_[h];
    if (mesh.faces.empty() || mesh.faces.size() % 3 != 0)
      ThrowInput("{}: penetration needs the mesh's faces (f), got {} indices", mesh.name, mesh.faces.size());
    // Connected surface pieces: faces that share a vertex belong together.
    std::vector<int> parent(mesh.num_vertices);
    std::iota(parent.begin(), parent.end(), 0);
    for (size_t f = 0; f < mesh.faces.size(); f += 3) {
      for (int k = 1; k < 3; ++k) {
        const int a = Find(parent, static_cast<int>(mesh.faces[f])),
                  b = Find(parent, static_cast<int>(mesh.faces[f + k]));
        if (a != b) parent[a] = b;
      }
    }
    std::vector<int> piece_of(mesh.num_vertices, -1);
    for (size_t f = 0; f < mesh.faces.size(); f += 3) {
      const int root = Find(parent, static_cast<int>(mesh.faces[f]));
      if (piece_of[root] < 0) {
        piece_of[root] = static_cast<int>(pieces_[h].size());
        pieces_[h].emplace_back();
      }
      pieces_[h][piece_of[root]].faces.push_back(
          {static_cast<int>(mesh.faces[f]), static_cast<int>(mesh.faces[f + 1]), static_cast<int>(mesh.faces[f + 2])});
    }
  }
}

PenetrationMeter PenetrationMeter::Standin() {
  return PenetrationMeter(MakeStandinMesh(Hand::kLeft), MakeStandinMesh(Hand::kRight));
}

std::vector<double> PenetrationMeter::Pose(Hand hand, const HandParams& p) const {
  const HandMesh& mesh = meshes_[static_cast<int>(hand)];
  std::vector<double> betas(mesh.num_betas, 0.0);
  for (int b = 0; b < std::min<int>(mesh.num_betas, p.betas.size()); ++b) betas[b] = p.betas[b];
  std::array<double, 3> orient, trans;
  std::array<double, kHandPoseDims> pose;
  for (int a = 0; a < 3; ++a) orient[a] = p.global_orient[a], trans[a] = p.translation[a];
  for (int a = 0; a < kHandPoseDims; ++a) pose[a] = p.hand_pose[a];
  std::array<double, kJointsPerHand * 3> joints;
  std::vector<double> vertices(static_cast<size_t>(mesh.num_vertices) * 3);
  MeshForwardKinematics(mesh, betas.data(), orient.data(), pose.data(), trans.data(), joints.data(), vertices.data());
  return vertices;
}

std::vector<double> PenetrationMeter::DepthInside(Hand hand, std::span<const double> vertices,
                                                  std::span<const double> points) const {
  const int h = static_cast<int>(hand);
  HR_CHECK(vertices.size() == static_cast<size_t>(meshes_[h].num_vertices) * 3, "posed vertices: {} values",
           vertices.size());
  const size_t P = points.size() / 3;
  std::vector<double> depth(P, 0.0);
  for (const Piece& piece : pieces_[h]) {
    // Only points inside the piece's bounding box can be inside it.
    Vec lo = {1e30, 1e30, 1e30}, hi = {-1e30, -1e30, -1e30};
    for (const auto& f : piece.faces)
      for (int k = 0; k < 3; ++k)
        for (int a = 0; a < 3; ++a) {
          lo[a] = std::min(lo[a], vertices[f[k] * 3 + a]);
          hi[a] = std::max(hi[a], vertices[f[k] * 3 + a]);
        }
    for (size_t i = 0; i < P; ++i) {
      const double* p = points.data() + i * 3;
      if (p[0] < lo[0] || p[1] < lo[1] || p[2] < lo[2] || p[0] > hi[0] || p[1] > hi[1] || p[2] > hi[2]) continue;
      double omega = 0, nearest2 = 1e30;
      const Vec pv = {p[0], p[1], p[2]};
      for (const auto& f : piece.faces) {
        const double *a = &vertices[f[0] * 3], *b = &vertices[f[1] * 3], *c = &vertices[f[2] * 3];
        omega += SolidAngle(Sub(a, p), Sub(b, p), Sub(c, p));
        nearest2 =
            std::min(nearest2, PointTriangleDistance2(pv, {a[0], a[1], a[2]}, {b[0], b[1], b[2]}, {c[0], c[1], c[2]}));
      }
      // |w|: the sign follows the faces' winding (outward or inward), the magnitude is ~1 inside.
      if (std::abs(omega) / (4.0 * std::numbers::pi) > 0.5) depth[i] = std::max(depth[i], std::sqrt(nearest2));
    }
  }
  return depth;
}

FramePenetration PenetrationMeter::Frame(const std::array<HandParams, 2>& hands) const {
  const std::vector<double> left = Pose(Hand::kLeft, hands[0]), right = Pose(Hand::kRight, hands[1]);
  FramePenetration out;
  double sum = 0;
  for (const auto& depths : {DepthInside(Hand::kRight, right, left), DepthInside(Hand::kLeft, left, right)}) {
    for (double d : depths) {
      if (d <= 0) continue;
      ++out.vertices_inside;
      sum += d;
      out.max_depth_m = std::max(out.max_depth_m, d);
    }
  }
  out.mean_depth_m = out.vertices_inside > 0 ? sum / out.vertices_inside : 0.0;
  return out;
}

PenetrationStats PenetrationMeter::Frames(std::span<const std::array<HandParams, 2>> frames) const {
  PenetrationStats s;
  double mean_sum = 0, max_sum = 0;
  for (const auto& f : frames) {
    const FramePenetration p = Frame(f);
    ++s.frames;
    if (p.vertices_inside == 0) continue;
    ++s.frames_penetrating;
    mean_sum += p.mean_depth_m;
    max_sum += p.max_depth_m;
  }
  if (s.frames_penetrating > 0) {
    s.mean_depth_mm = 1000.0 * mean_sum / s.frames_penetrating;
    s.mean_max_depth_mm = 1000.0 * max_sum / s.frames_penetrating;
  }
  return s;
}

// ---------------------------------------------------------------------------------------------------------
// Distances on joints.

namespace {
void CheckJoints(const at::Tensor& t, const char* what) {
  if (t.dim() != 4 || t.size(2) != kFrameJoints || t.size(3) != 3)
    ThrowInput("{}: joints must be [S, F, 42, 3], got rank {}", what, t.dim());
}
}  // namespace

at::Tensor NearestNeighbourDistance(const at::Tensor& samples, const at::Tensor& reference) {
  CheckJoints(samples, "nearest neighbour: samples");
  CheckJoints(reference, "nearest neighbour: reference");
  if (samples.size(1) != reference.size(1))
    ThrowInput("nearest neighbour: samples have {} frames, the reference windows {}", samples.size(1),
               reference.size(1));
  const int64_t joints = samples.size(1) * kFrameJoints;
  const at::Tensor a = samples.to(at::kDouble).reshape({samples.size(0), -1});
  const at::Tensor b = reference.to(at::kDouble).reshape({reference.size(0), -1});
  // Chunks of samples keep the distance matrix small.
  std::vector<at::Tensor> best;
  for (int64_t s = 0; s < a.size(0); s += 256) {
    const at::Tensor d = at::cdist(a.slice(0, s, std::min(a.size(0), s + 256)), b);
    best.push_back(std::get<0>(d.min(1)) / std::sqrt(static_cast<double>(joints)));
  }
  return at::cat(best);
}

double KeyframeError(const at::Tensor& samples, const at::Tensor& given, std::span<const int> frames) {
  CheckJoints(samples, "keyframe error: samples");
  const at::Tensor g = given.dim() == 3 ? given.unsqueeze(0).expand_as(samples) : given;
  CheckJoints(g, "keyframe error: given");
  if (g.sizes() != samples.sizes()) ThrowInput("keyframe error: samples and given motion differ in shape");
  if (frames.empty()) ThrowInput("keyframe error: no keyframes");
  std::vector<int64_t> index;
  for (int f : frames) {
    if (f < 0 || f >= samples.size(1)) ThrowInput("keyframe error: frame {} outside 0..{}", f, samples.size(1) - 1);
    index.push_back(f);
  }
  const at::Tensor idx = at::tensor(index, at::kLong);
  const at::Tensor d = samples.to(at::kDouble).index_select(1, idx) - g.to(at::kDouble).index_select(1, idx);
  return d.norm(2, -1).mean().item<double>();
}

TrajectoryAdherence TrajectoryError(const at::Tensor& samples, const at::Tensor& given) {
  CheckJoints(samples, "trajectory: samples");
  const at::Tensor g = given.dim() == 3 ? given.unsqueeze(0).expand_as(samples) : given;
  CheckJoints(g, "trajectory: given");
  if (g.sizes() != samples.sizes()) ThrowInput("trajectory: samples and given motion differ in shape");
  const at::Tensor wrists = at::tensor(std::vector<int64_t>{0, kJointsPerHand}, at::kLong);
  const at::Tensor ws = samples.to(at::kDouble).index_select(2, wrists), wg = g.to(at::kDouble).index_select(2, wrists);
  TrajectoryAdherence out;
  out.wrist_position_mm = 1000.0 * (ws - wg).norm(2, -1).mean().item<double>();
  if (samples.size(1) > 1) {
    const at::Tensor vs = ws.slice(1, 1) - ws.slice(1, 0, -1), vg = wg.slice(1, 1) - wg.slice(1, 0, -1);
    out.wrist_velocity_mm = 1000.0 * (vs - vg).norm(2, -1).mean().item<double>();
  }
  return out;
}

}  // namespace handrig
