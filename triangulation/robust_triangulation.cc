#include "triangulation/robust_triangulation.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>

#include "core/error.h"

namespace handrig {

void RobustTriangulationOptions::Check() const {
  if (!(threshold_px > 0) || !std::isfinite(threshold_px)) ThrowInput("--threshold-px must be positive");
  if (min_views < 2) ThrowInput("--min-views must be at least 2");
  if (max_hypotheses < 1) ThrowInput("--max-hypotheses must be at least 1");
  if (!(confidence > 0 && confidence < 1)) ThrowInput("ransac confidence must be in (0, 1)");
  if (!(min_angle_deg >= 0 && min_angle_deg < 90)) ThrowInput("min_angle_deg must be in [0, 90)");
  if (refine_rounds < 1) ThrowInput("refine_rounds must be at least 1");
  if (max_iterations < 1) ThrowInput("max_iterations must be at least 1");
}

std::vector<TriangulationCamera> MakeTriangulationCameras(const Rig& rig) {
  std::vector<TriangulationCamera> out;
  out.reserve(rig.size());
  for (const Camera& cam : rig.cameras) {
    TriangulationCamera t;
    t.cam_from_world = cam.cam_from_world.Matrix();
    t.center_in_world = cam.Center();
    t.fx = cam.fx();
    t.fy = cam.fy();
    for (int i = 0; i < 3; ++i) {
      for (int k = 0; k < 3; ++k) t.r[i * 3 + k] = t.cam_from_world(i, k);
      t.t[i] = t.cam_from_world(i, 3);
      t.rt[2 * i] = t.cam_from_world(0, i);
      t.rt[2 * i + 1] = t.cam_from_world(1, i);
    }
    t.f[0] = t.fx;
    t.f[1] = t.fy;
    out.push_back(t);
  }
  return out;
}

namespace {

inline double SquaredErrorPx(const TriangulationCamera& cam, const PointObservation& o, const Eigen::Vector3d& X) {
  return SquaredReprojectionErrorPx(cam, o, X);
}

// Observations of one point: at most one per camera, and a session holds at most 64 cameras.
struct ObservationBuffer {
  std::array<PointObservation, 64> items;
  int size = 0;
  void clear() { size = 0; }
  void push_back(const PointObservation& o) { items[size++] = o; }
  std::span<const PointObservation> span() const { return {items.data(), static_cast<size_t>(size)}; }
};

// Midpoint of the closest approach of the two viewing rays; false for near-parallel rays or a point behind.
bool TwoViewMidpoint(const TriangulationCamera& c1, const PointObservation& o1, const TriangulationCamera& c2,
                     const PointObservation& o2, double min_cos_angle, Eigen::Vector3d* X) {
  const Eigen::Vector3d d1 = c1.cam_from_world.leftCols<3>().transpose() * Eigen::Vector3d(o1.x, o1.y, 1.0);
  const Eigen::Vector3d d2 = c2.cam_from_world.leftCols<3>().transpose() * Eigen::Vector3d(o2.x, o2.y, 1.0);
  const double a = d1.dot(d1), b = d1.dot(d2), c = d2.dot(d2);
  const double cos_angle = b / std::sqrt(a * c);
  if (std::abs(cos_angle) > min_cos_angle) return false;
  const Eigen::Vector3d w0 = c1.center_in_world - c2.center_in_world;
  const double d = d1.dot(w0), e = d2.dot(w0);
  const double denom = a * c - b * b;
  if (denom <= 1e-18) return false;
  const double s1 = (b * e - c * d) / denom;
  const double s2 = (a * e - b * d) / denom;
  if (s1 <= 0 || s2 <= 0) return false;
  *X = 0.5 * (c1.center_in_world + s1 * d1 + c2.center_in_world + s2 * d2);
  return true;
}

}  // namespace

double ReprojectionErrorPx(const TriangulationCamera& camera, const PointObservation& observation,
                           const Eigen::Vector3d& point_in_world) {
  return std::sqrt(SquaredErrorPx(camera, observation, point_in_world));
}

bool WeightedDlt(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                 Eigen::Vector3d* point_in_world) {
  if (observations.size() < 2) return false;
  // A^T A accumulated row by row: the 2N x 4 system never materialises.
  Eigen::Matrix4d ata = Eigen::Matrix4d::Zero();
  for (const auto& o : observations) {
    const auto& P = cameras[o.view].cam_from_world;
    const Eigen::Matrix<double, 1, 4> r1 = o.weight * (o.x * P.row(2) - P.row(0));
    const Eigen::Matrix<double, 1, 4> r2 = o.weight * (o.y * P.row(2) - P.row(1));
    ata.noalias() += r1.transpose() * r1;
    ata.noalias() += r2.transpose() * r2;
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> solver(ata);
  if (solver.info() != Eigen::Success) return false;
  const Eigen::Vector4d h = solver.eigenvectors().col(0);
  if (std::abs(h(3)) < 1e-12) return false;
  *point_in_world = h.head<3>() / h(3);
  return point_in_world->allFinite();
}

namespace {

// Normal equations of the weighted reprojection error at one point: H (upper triangle 00 01 02 11 12 22),
// gradient g and the cost, all in pixels. Each entry is kept as two lanes, the x and the y residual's share,
// so that one observation's update is a handful of two-wide operations; entry() adds the lanes.
struct Linearisation {
  Eigen::Array2d H[6] = {Eigen::Array2d::Zero(), Eigen::Array2d::Zero(), Eigen::Array2d::Zero(),
                         Eigen::Array2d::Zero(), Eigen::Array2d::Zero(), Eigen::Array2d::Zero()};
  Eigen::Array2d g[3] = {Eigen::Array2d::Zero(), Eigen::Array2d::Zero(), Eigen::Array2d::Zero()};
  Eigen::Array2d cost2 = Eigen::Array2d::Zero();
  bool behind = false;  // the point is behind one of the cameras

  double cost() const { return cost2.sum(); }
};

// Adds one observation's projection (camera coordinates p, in front) to the normal equations.
inline void Accumulate(const TriangulationCamera& cam, const PointObservation& o, const double* p, Linearisation* lin) {
  using A = Eigen::Array2d;
  const double inv_z = 1.0 / p[2];
  const A uv = A(p[0], p[1]) * inv_z;
  const A f = Eigen::Map<const A>(cam.f);
  const A s = f * inv_z;
  // Column k of the 2x3 Jacobian of the pixel residual: s * (R.row(0..1).col(k) - uv * R(2, k)).
  const A j0 = s * (Eigen::Map<const A>(cam.rt) - uv * cam.r[6]);
  const A j1 = s * (Eigen::Map<const A>(cam.rt + 2) - uv * cam.r[7]);
  const A j2 = s * (Eigen::Map<const A>(cam.rt + 4) - uv * cam.r[8]);
  const A res = f * (uv - A(o.x, o.y));
  const A wj0 = o.weight * j0, wj1 = o.weight * j1, wj2 = o.weight * j2;
  lin->cost2 += o.weight * res * res;
  lin->H[0] += wj0 * j0;
  lin->H[1] += wj0 * j1;
  lin->H[2] += wj0 * j2;
  lin->H[3] += wj1 * j1;
  lin->H[4] += wj1 * j2;
  lin->H[5] += wj2 * j2;
  lin->g[0] += wj0 * res;
  lin->g[1] += wj1 * res;
  lin->g[2] += wj2 * res;
}

Linearisation Linearise(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                        const Eigen::Vector3d& X) {
  Linearisation lin;
  for (const auto& o : observations) {
    const auto& cam = cameras[o.view];
    double p[3];
    cam.ToCamera(X.data(), p);
    if (p[2] <= 1e-9) {
      lin.behind = true;
      break;
    }
    Accumulate(cam, o, p, &lin);
  }
  return lin;
}

// Convergence: a Gauss-Newton step below 10 micrometres is taken and ends the iteration. Near the minimum the
// iteration converges (almost) quadratically, so the point is then within a small fraction of a micrometre
// of the minimum, far below any triangulation's noise (0.1 mm on the test views).
constexpr double kStepTolerance = 1e-5;

// Gauss-Newton from *X whose linearisation `first` is already known; *cost_out: the weighted squared error at
// the returned point. A last step below kStepTolerance is taken without linearising again (callers evaluate the
// errors at the result anyway): then it returns true and *cost_out is the cost just before that step.
bool GaussNewton(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                 int max_iterations, Linearisation first, Eigen::Vector3d* point_in_world, double* cost_out) {
  Eigen::Vector3d& X = *point_in_world;
  double cost = std::numeric_limits<double>::infinity();
  Eigen::Vector3d last_step = Eigen::Vector3d::Zero();
  bool stale = false;
  for (int iter = 0; iter <= max_iterations; ++iter) {
    // Linearise at X; the cost at X comes out of the same pass.
    const Linearisation lin = iter == 0 ? first : Linearise(cameras, observations, X);
    const double lin_cost = lin.cost();
    if (lin.behind || !(lin_cost <= cost)) {
      // The last step went uphill (or behind a camera): go back half way and try again.
      if (iter == 0 || last_step.norm() < 1e-12) break;
      last_step *= 0.5;
      X -= last_step;
      continue;
    }
    const double decrease = cost - lin_cost;
    cost = lin_cost;
    if (iter == max_iterations || (iter > 0 && (last_step.norm() < kStepTolerance || decrease < 1e-8 * cost))) break;
    Eigen::Matrix3d Hm;
    double h[6];
    for (int i = 0; i < 6; ++i) h[i] = lin.H[i].sum();
    Hm << h[0], h[1], h[2], h[1], h[3], h[4], h[2], h[4], h[5];
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(Hm);
    if (ldlt.info() != Eigen::Success) break;
    const Eigen::Vector3d step = -ldlt.solve(Eigen::Vector3d(lin.g[0].sum(), lin.g[1].sum(), lin.g[2].sum()));
    if (!step.allFinite()) break;
    X += step;
    last_step = step;
    // Converged: one more linearisation would only confirm a tiny step.
    if (step.norm() < kStepTolerance) {
      stale = true;
      break;
    }
  }
  *cost_out = cost;
  return stale;
}

}  // namespace

double RefinePoint(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                   int max_iterations, Eigen::Vector3d* point_in_world) {
  double total_weight = 0;
  for (const auto& o : observations) total_weight += o.weight;
  double cost = 0;
  if (GaussNewton(cameras, observations, max_iterations, Linearise(cameras, observations, *point_in_world),
                  point_in_world, &cost)) {
    const Linearisation at_end = Linearise(cameras, observations, *point_in_world);
    if (!at_end.behind) cost = at_end.cost();
  }
  return total_weight > 0 && std::isfinite(cost) ? std::sqrt(cost / total_weight)
                                                 : std::numeric_limits<double>::quiet_NaN();
}

TriangulatedPoint RefineFromPoint(std::span<const TriangulationCamera> cameras,
                                  std::span<const PointObservation> observations,
                                  const RobustTriangulationOptions& options, const Eigen::Vector3d& start) {
  TriangulatedPoint result;
  const int n = static_cast<int>(observations.size());
  HR_CHECK(n <= 64, "{} observations of one point; a session holds at most 64 cameras", n);
  const double t2 = options.threshold_px * options.threshold_px;
  const int need = std::max(2, options.min_views);
  Eigen::Vector3d X = start;
  ObservationBuffer inliers;
  std::array<double, 64> e2;      // squared error of each observation at X
  std::array<double, 64 * 3> pc;  // each observation's X in camera coordinates: the linearisation reuses them
  uint64_t mask = 0;
  // Each round: select the inliers at X, stop when the set is stable, else refine on them (the selection's
  // projections give the first Gauss-Newton linearisation).
  bool stable = false;
  for (int round = 0; round < options.refine_rounds; ++round) {
    inliers.clear();
    uint64_t new_mask = 0;
    for (int k = 0; k < n; ++k) {
      const PointObservation& o = observations[k];
      const TriangulationCamera& cam = cameras[o.view];
      double* p = &pc[3 * k];
      cam.ToCamera(X.data(), p);
      e2[k] = std::numeric_limits<double>::infinity();
      if (p[2] <= 1e-9) continue;
      const double inv_z = 1.0 / p[2];
      const double ex = cam.fx * (p[0] * inv_z - o.x), ey = cam.fy * (p[1] * inv_z - o.y);
      e2[k] = ex * ex + ey * ey;
      if (e2[k] < t2) {
        inliers.push_back(o);
        new_mask |= uint64_t(1) << k;
      }
    }
    if (inliers.size < need) return result;
    if (round > 0 && new_mask == mask) {
      stable = true;
      break;
    }
    mask = new_mask;
    Linearisation lin;
    for (int k = 0; k < n; ++k)
      if ((new_mask >> k) & 1) Accumulate(cameras[observations[k].view], observations[k], &pc[3 * k], &lin);
    double cost = 0;
    GaussNewton(cameras, inliers.span(), options.max_iterations, lin, &X, &cost);
  }
  if (!stable)
    for (int k = 0; k < n; ++k) e2[k] = SquaredErrorPx(cameras[observations[k].view], observations[k], X);
  // Final inlier set and error with the final point.
  uint64_t views = 0;
  double sum_e2 = 0;
  int count = 0;
  for (int k = 0; k < n; ++k) {
    if (e2[k] < t2) {
      sum_e2 += e2[k];
      ++count;
      views |= uint64_t(1) << observations[k].view;
    }
  }
  if (count < need || !X.allFinite()) return result;
  result.ok = true;
  result.point_in_world = X;
  result.num_inliers = count;
  result.inlier_views = views;
  result.error_px = std::sqrt(sum_e2 / count);
  return result;
}

TriangulatedPoint TriangulateRobust(std::span<const TriangulationCamera> cameras,
                                    std::span<const PointObservation> observations,
                                    const RobustTriangulationOptions& options, uint64_t seed) {
  TriangulatedPoint result;
  const int n = static_cast<int>(observations.size());
  HR_CHECK(n <= 64, "{} observations of one point; a session holds at most 64 cameras", n);
  if (n < options.min_views || n < 2) return result;
  const double t2 = options.threshold_px * options.threshold_px;
  const double min_cos_angle = std::cos(options.min_angle_deg * 3.14159265358979323846 / 180.0);

  // MSAC score of a hypothesis: sum of per-view squared errors truncated at the threshold. Scoring stops as
  // soon as the sum passes the best so far (it only grows).
  auto score = [&](const Eigen::Vector3d& X, double bound, int* inliers) {
    double cost = 0;
    int count = 0;
    for (const auto& o : observations) {
      const double e2 = SquaredErrorPx(cameras[o.view], o, X);
      if (e2 < t2) {
        cost += e2;
        ++count;
      } else {
        cost += t2;
      }
      if (cost >= bound) return std::numeric_limits<double>::infinity();
    }
    *inliers = count;
    return cost;
  };

  Eigen::Vector3d best_point;
  double best_cost = std::numeric_limits<double>::infinity();
  int best_inliers = 0;
  const int64_t num_pairs = int64_t(n) * (n - 1) / 2;
  auto consider = [&](int i, int j) {
    Eigen::Vector3d X;
    if (!TwoViewMidpoint(cameras[observations[i].view], observations[i], cameras[observations[j].view], observations[j],
                         min_cos_angle, &X))
      return false;
    int inliers = 0;
    const double cost = score(X, best_cost, &inliers);
    if (cost < best_cost) {
      best_cost = cost;
      best_point = X;
      best_inliers = inliers;
    }
    return true;
  };

  if (num_pairs <= options.max_hypotheses) {
    for (int i = 0; i < n; ++i)
      for (int j = i + 1; j < n; ++j) result.hypotheses += consider(i, j) ? 1 : 0;
  } else {
    uint64_t state = MixSeed(seed);
    const double log_fail = std::log(1.0 - options.confidence);
    int needed = options.max_hypotheses;
    for (int attempt = 0; attempt < 3 * options.max_hypotheses && result.hypotheses < needed; ++attempt) {
      state = MixSeed(state);
      const int i = static_cast<int>((state >> 32) % n);
      int j = static_cast<int>((state & 0xffffffffULL) % (n - 1));
      if (j >= i) ++j;
      if (!consider(i, j)) continue;
      ++result.hypotheses;
      // Adaptive stop: the probability that no all-inlier pair was drawn falls below 1 - confidence.
      const double w = static_cast<double>(best_inliers) / n;
      const double p_pair = w * w;
      if (p_pair >= 1.0 - 1e-12) {
        needed = std::min(needed, result.hypotheses);
      } else if (p_pair > 0) {
        needed = std::min(options.max_hypotheses, static_cast<int>(std::ceil(log_fail / std::log(1.0 - p_pair))));
      }
    }
  }
  if (!std::isfinite(best_cost) || best_inliers < 2) return result;

  const int hypotheses = result.hypotheses;
  result = RefineFromPoint(cameras, observations, options, best_point);
  result.hypotheses = hypotheses;
  return result;
}

}  // namespace handrig
