// Global bundle adjustment (Ceres) over camera poses, optionally intrinsics, and one board pose per frame,
// with a robust loss and outlier rounds. Metric scale comes from the board's square size.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "calibration/board.h"
#include "calibration/lens_model.h"

namespace handrig {

struct BundleOptions {
  bool refine_intrinsics = true;
  bool refine_distortion = true;
  // The board's flex as mrcal models it: z += w_x 4 u (1 - u) + w_y 4 v (1 - v), with u, v in [0, 1] across
  // its corners' columns and rows (a board printed on paper or thin stock bows by a fraction of a mm).
  bool board_warp = true;
  std::string loss = "huber";           // huber | soft_l1 | cauchy | none
  double loss_scale_px = 1.0;           // where the robust loss bends
  int outlier_rounds = 3;               // solve, drop outliers, solve again, at most this many times
  double outlier_factor = 5.0;          // outlier: error > factor x the 0.75-quantile error ...
  double outlier_min_px = 1.5;          // ... and > this
  double initial_outlier_px = 20.0;     // before the first solve: errors above max(this, 5 x median) wait
  std::string solver = "sparse_schur";  // sparse_schur | iterative_schur | dense_schur
  int max_iterations = 100;
  int threads = 0;     // 0: all cores
  void Check() const;  // InputError naming the field
  nlohmann::json ToJson() const;
};

struct BundleObservation {
  int camera = 0;  // index into BundleProblem::cameras
  int board = 0;   // index into BundleProblem::ref_from_board
  int corner = 0;  // board corner id
  Eigen::Vector2d pixel;
  bool inlier = true;   // set by the adjustment
  double error_px = 0;  // set by the adjustment
};

struct BundleProblem {
  BoardSpec board;
  std::vector<CalibratedCamera> cameras;  // cam_from_world = cam_from_ref; refined in place
  int fixed_camera = 0;                   // its pose is held: the gauge (the reference frame)
  std::vector<int64_t> frames;            // frame group of each board pose
  std::vector<Rigid3d> ref_from_board;    // refined in place
  std::vector<BundleObservation> observations;
  std::array<double, 2> board_warp{};  // w_x, w_y (metres along the board's z); refined in place
};

// A board corner under the warp (BundleOptions::board_warp).
Eigen::Vector3d WarpedCorner(const BoardSpec& board, int corner, const std::array<double, 2>& warp);

struct BundleRound {
  double initial_cost = 0;
  double final_cost = 0;
  int iterations = 0;
  double time_s = 0;
  std::string termination;
  bool usable = false;  // Ceres converged or stopped at the iteration limit with a finite cost
  int observations = 0;
  int outliers_dropped = 0;  // after this round
  double threshold_px = 0;   // outlier threshold applied after this round
  std::string brief;         // Ceres' BriefReport
};

struct BundleReport {
  std::vector<BundleRound> rounds;
  double rms_px = 0;  // over inliers, after the last round
  int inliers = 0;
  int outliers = 0;
  bool usable = false;
  std::string linear_solver;
  std::array<double, 2> board_warp{};  // w_x, w_y (metres) after the last round
  nlohmann::json ToJson() const;
};

BundleReport RunBundleAdjustment(BundleProblem* problem, const BundleOptions& options);

}  // namespace handrig
