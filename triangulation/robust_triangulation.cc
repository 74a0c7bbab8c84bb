#include "triangulation/robust_triangulation.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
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
    out.push_back(t);
  }
  return out;
}

namespace {

// Squared pixel residual of one observation; +inf when the point is behind the camera.
inline double SquaredErrorPx(const TriangulationCamera& cam, const PointObservation& o, const Eigen::Vector3d& X) {
  const Eigen::Vector3d p = cam.cam_from_world.leftCols<3>() * X + cam.cam_from_world.col(3);
  if (p.z() <= 1e-9) return std::numeric_limits<double>::infinity();
  const double inv_z = 1.0 / p.z();
  const double ex = cam.fx * (p.x() * inv_z - o.x);
  const double ey = cam.fy * (p.y() * inv_z - o.y);
  return ex * ex + ey * ey;
}

double WeightedCost(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> obs,
                    const Eigen::Vector3d& X) {
  double cost = 0;
  for (const auto& o : obs) cost += o.weight * SquaredErrorPx(cameras[o.view], o, X);
  return cost;
}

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

double RefinePoint(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                   int max_iterations, Eigen::Vector3d* point_in_world) {
  Eigen::Vector3d X = *point_in_world;
  double cost = WeightedCost(cameras, observations, X);
  double total_weight = 0;
  for (const auto& o : observations) total_weight += o.weight;
  for (int iter = 0; iter < max_iterations && std::isfinite(cost); ++iter) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (const auto& o : observations) {
      const auto& cam = cameras[o.view];
      const auto R = cam.cam_from_world.leftCols<3>();
      const Eigen::Vector3d p = R * X + cam.cam_from_world.col(3);
      const double inv_z = 1.0 / p.z();
      const double u = p.x() * inv_z, v = p.y() * inv_z;
      const Eigen::RowVector3d ju = cam.fx * inv_z * (R.row(0) - u * R.row(2));
      const Eigen::RowVector3d jv = cam.fy * inv_z * (R.row(1) - v * R.row(2));
      const double ru = cam.fx * (u - o.x), rv = cam.fy * (v - o.y);
      H.noalias() += o.weight * (ju.transpose() * ju + jv.transpose() * jv);
      g.noalias() += o.weight * (ju.transpose() * ru + jv.transpose() * rv);
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(H);
    if (ldlt.info() != Eigen::Success) break;
    Eigen::Vector3d step = -ldlt.solve(g);
    if (!step.allFinite()) break;
    // Halve the step while the cost goes up (far from the minimum the GN step can overshoot).
    double new_cost = WeightedCost(cameras, observations, X + step);
    for (int halvings = 0; halvings < 6 && !(new_cost <= cost); ++halvings) {
      step *= 0.5;
      new_cost = WeightedCost(cameras, observations, X + step);
    }
    if (!(new_cost <= cost)) break;
    X += step;
    const double decrease = cost - new_cost;
    cost = new_cost;
    if (step.norm() < 1e-10 || decrease < 1e-12 * (cost + 1e-30)) break;
  }
  *point_in_world = X;
  return total_weight > 0 ? std::sqrt(cost / total_weight) : std::numeric_limits<double>::quiet_NaN();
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

  // MSAC score of a hypothesis: sum of per-view squared errors truncated at the threshold.
  auto score = [&](const Eigen::Vector3d& X, int* inliers) {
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
    if (!TwoViewMidpoint(cameras[observations[i].view], observations[i], cameras[observations[j].view],
                         observations[j], min_cos_angle, &X))
      return false;
    int inliers = 0;
    const double cost = score(X, &inliers);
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

  // Refine on the inliers, re-select the inliers with the refined point, repeat until stable.
  Eigen::Vector3d X = best_point;
  std::vector<PointObservation> inliers;
  inliers.reserve(n);
  uint64_t mask = 0;
  for (int round = 0; round < options.refine_rounds; ++round) {
    inliers.clear();
    uint64_t new_mask = 0;
    for (int k = 0; k < n; ++k) {
      if (SquaredErrorPx(cameras[observations[k].view], observations[k], X) < t2) {
        inliers.push_back(observations[k]);
        new_mask |= uint64_t(1) << k;
      }
    }
    if (static_cast<int>(inliers.size()) < std::max(2, options.min_views)) return result;
    if (round > 0 && new_mask == mask) break;
    mask = new_mask;
    RefinePoint(cameras, inliers, options.max_iterations, &X);
  }
  // Final inlier set and error with the final point.
  inliers.clear();
  uint64_t views = 0;
  double sum_e2 = 0;
  for (int k = 0; k < n; ++k) {
    const double e2 = SquaredErrorPx(cameras[observations[k].view], observations[k], X);
    if (e2 < t2) {
      inliers.push_back(observations[k]);
      sum_e2 += e2;
      views |= uint64_t(1) << observations[k].view;
    }
  }
  if (static_cast<int>(inliers.size()) < std::max(2, options.min_views) || !X.allFinite()) return result;
  result.ok = true;
  result.point_in_world = X;
  result.num_inliers = static_cast<int>(inliers.size());
  result.inlier_views = views;
  result.error_px = std::sqrt(sum_e2 / inliers.size());
  return result;
}

}  // namespace handrig
