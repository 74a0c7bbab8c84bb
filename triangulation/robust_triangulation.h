// Triangulation of one point from many views: confidence-weighted DLT, robust view selection by sampled
// view pairs (RANSAC judged on each view's own reprojection error) and Gauss-Newton refinement on the inliers.
// Cost is linear in the number of views: camera subsets are never enumerated.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#include "core/camera.h"

namespace handrig {

// A camera reduced to what the triangulation needs; built once per rig.
struct TriangulationCamera {
  Eigen::Matrix<double, 3, 4> cam_from_world;  // [R | t]
  Eigen::Vector3d center_in_world;
  double fx = 1, fy = 1;        // pixels per normalised unit: turns normalised residuals into pixels
  double r[9] = {}, t[3] = {};  // R row-major and t, for the hand-written inner loops
  double rt[6] = {};            // the first two rows of R column by column: (R00 R10) (R01 R11) (R02 R12)
  double f[2] = {1, 1};         // fx fy

  // Point in camera coordinates.
  void ToCamera(const double* X, double* p) const {
    p[0] = r[0] * X[0] + r[1] * X[1] + r[2] * X[2] + t[0];
    p[1] = r[3] * X[0] + r[4] * X[1] + r[5] * X[2] + t[1];
    p[2] = r[6] * X[0] + r[7] * X[1] + r[8] * X[2] + t[2];
  }
};
std::vector<TriangulationCamera> MakeTriangulationCameras(const Rig& rig);

// One observation of the point: undistorted normalised coordinates in camera `view`, weight = confidence.
struct PointObservation {
  int view = 0;  // index into the TriangulationCamera list (the session's camera index)
  double x = 0, y = 0;
  double weight = 1;
};

struct RobustTriangulationOptions {
  double threshold_px = 10.0;  // a view is an inlier when its own reprojection error is below this
  int min_views = 3;           // fewer inliers: the point is not triangulated (2 views cannot expose an outlier)
  int max_hypotheses = 40;     // view pairs sampled at most (all pairs when there are fewer)
  double confidence = 0.999;   // RANSAC stops when an all-inlier pair was drawn with this probability
  double min_angle_deg = 2.0;  // pairs whose rays meet at a smaller angle give no hypothesis
  int refine_rounds = 3;       // inlier re-selection + refinement rounds
  int max_iterations = 10;     // Gauss-Newton iterations per refinement
  void Check() const;
};

struct TriangulatedPoint {
  bool ok = false;
  Eigen::Vector3d point_in_world = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double error_px = std::numeric_limits<double>::quiet_NaN();  // RMS reprojection error on the inliers
  int num_inliers = 0;
  uint64_t inlier_views = 0;  // bit v = view v was an inlier
  int hypotheses = 0;
};

// Linear triangulation with each view's two rows scaled by its weight (Pose2Sim's weighted DLT).
// Returns false when fewer than two observations or the system is degenerate.
bool WeightedDlt(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                 Eigen::Vector3d* point_in_world);

// Weighted Gauss-Newton on the reprojection error (pixels) of `observations`, starting at *point_in_world.
// Returns the final weighted RMS error in pixels.
double RefinePoint(std::span<const TriangulationCamera> cameras, std::span<const PointObservation> observations,
                   int max_iterations, Eigen::Vector3d* point_in_world);

// Squared reprojection error in pixels of one observation (infinity when the point is behind the camera).
inline double SquaredReprojectionErrorPx(const TriangulationCamera& cam, const PointObservation& o,
                                         const Eigen::Vector3d& X) {
  double p[3];
  cam.ToCamera(X.data(), p);
  if (p[2] <= 1e-9) return std::numeric_limits<double>::infinity();
  const double inv_z = 1.0 / p[2];
  const double ex = cam.fx * (p[0] * inv_z - o.x);
  const double ey = cam.fy * (p[1] * inv_z - o.y);
  return ex * ex + ey * ey;
}

// Reprojection error in pixels of one observation (infinity when the point is behind the camera).
double ReprojectionErrorPx(const TriangulationCamera& camera, const PointObservation& observation,
                           const Eigen::Vector3d& point_in_world);

// The refinement half of TriangulateRobust: inliers of `start` by the threshold, Gauss-Newton on them,
// re-selection until stable. Used directly when a good point is already known (after a swap fix).
TriangulatedPoint RefineFromPoint(std::span<const TriangulationCamera> cameras,
                                  std::span<const PointObservation> observations,
                                  const RobustTriangulationOptions& options, const Eigen::Vector3d& start);

// Robust triangulation. `seed` makes the sampling deterministic (callers derive it from frame and joint).
TriangulatedPoint TriangulateRobust(std::span<const TriangulationCamera> cameras,
                                    std::span<const PointObservation> observations,
                                    const RobustTriangulationOptions& options, uint64_t seed);

// splitmix64: a seed mixer so that (seed, frame, joint) give independent streams.
inline uint64_t MixSeed(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

}  // namespace handrig
