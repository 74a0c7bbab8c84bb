#include "calibration/bundle.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <thread>

#include "core/error.h"
#include "core/machine.h"

namespace handrig {

void BundleOptions::Check() const {
  if (loss != "huber" && loss != "soft_l1" && loss != "cauchy" && loss != "none")
    ThrowInput("--loss: '{}' is not huber, soft_l1, cauchy or none", loss);
  if (!(loss_scale_px > 0)) ThrowInput("--loss-scale: {} must be positive (pixels)", loss_scale_px);
  if (outlier_rounds < 1 || outlier_rounds > 20) ThrowInput("--outlier-rounds: {} must be 1..20", outlier_rounds);
  if (!(outlier_factor > 1)) ThrowInput("bundle outlier_factor: {} must be above 1", outlier_factor);
  if (!(outlier_min_px > 0)) ThrowInput("--outlier-min-px: {} must be positive", outlier_min_px);
  if (!(initial_outlier_px > 0)) ThrowInput("bundle initial_outlier_px: {} must be positive", initial_outlier_px);
  if (solver != "sparse_schur" && solver != "iterative_schur" && solver != "dense_schur")
    ThrowInput("--solver: '{}' is not sparse_schur, iterative_schur or dense_schur", solver);
  if (max_iterations < 1) ThrowInput("--max-iterations: {} must be at least 1", max_iterations);
  CheckThreads(threads, "--threads");
}

nlohmann::json BundleOptions::ToJson() const {
  return {{"refine_intrinsics", refine_intrinsics},
          {"refine_distortion", refine_distortion},
          {"board_warp", board_warp},
          {"loss", loss},
          {"loss_scale_px", loss_scale_px},
          {"outlier_rounds", outlier_rounds},
          {"outlier_factor", outlier_factor},
          {"outlier_min_px", outlier_min_px},
          {"initial_outlier_px", initial_outlier_px},
          {"solver", solver},
          {"max_iterations", max_iterations},
          {"threads", threads}};
}

nlohmann::json BundleReport::ToJson() const {
  nlohmann::json r = nlohmann::json::array();
  for (const auto& x : rounds)
    r.push_back({{"initial_cost", x.initial_cost},
                 {"final_cost", x.final_cost},
                 {"iterations", x.iterations},
                 {"time_s", x.time_s},
                 {"termination", x.termination},
                 {"observations", x.observations},
                 {"threshold_px", x.threshold_px},
                 {"outliers_dropped", x.outliers_dropped}});
  return {{"rounds", r},
          {"rms_px", rms_px},
          {"inliers", inliers},
          {"board_warp_m", board_warp},
          {"outliers", outliers},
          {"usable", usable},
          {"linear_solver", linear_solver}};
}

namespace {

// The warp's shape at a corner: 4 u (1 - u), 4 v (1 - v) over the corner grid (0 at the edges, 1 mid-board).
std::array<double, 2> WarpShape(const BoardSpec& board, int corner) {
  const int cx = board.corners_x(), cy = board.corners_y();
  const double u = cx > 1 ? static_cast<double>(corner % cx) / (cx - 1) : 0.5;
  const double v = cy > 1 ? static_cast<double>(corner / cx) / (cy - 1) : 0.5;
  return {4 * u * (1 - u), 4 * v * (1 - v)};
}

template <LensModel M>
struct CornerCost {
  static constexpr int kDist = M == LensModel::kOpenCV5 ? 5 : M == LensModel::kRational8 ? 8 : 4;
  CornerCost(const Eigen::Vector3d& corner, const std::array<double, 2>& shape, const Eigen::Vector2d& pixel)
      : corner_(corner), shape_(shape), pixel_(pixel) {}

  template <typename T>
  bool operator()(const T* cam_from_ref, const T* intrinsics, const T* dist, const T* ref_from_board, const T* warp,
                  T* residual) const {
    const T in_board[3] = {T(corner_.x()), T(corner_.y()),
                           T(corner_.z()) + warp[0] * T(shape_[0]) + warp[1] * T(shape_[1])};
    T in_ref[3], in_cam[3];
    ceres::AngleAxisRotatePoint(ref_from_board, in_board, in_ref);
    for (int k = 0; k < 3; ++k) in_ref[k] += ref_from_board[3 + k];
    ceres::AngleAxisRotatePoint(cam_from_ref, in_ref, in_cam);
    for (int k = 0; k < 3; ++k) in_cam[k] += cam_from_ref[3 + k];
    if (in_cam[2] <= T(1e-9)) in_cam[2] = T(1e-9);  // keeps the cost finite for a point pushed behind
    T pixel[2];
    ProjectWithModel(M, intrinsics, dist, in_cam, pixel);
    residual[0] = pixel[0] - T(pixel_.x());
    residual[1] = pixel[1] - T(pixel_.y());
    return true;
  }

  static ceres::CostFunction* Create(const Eigen::Vector3d& corner, const std::array<double, 2>& shape,
                                     const Eigen::Vector2d& pixel) {
    return new ceres::AutoDiffCostFunction<CornerCost, 2, 6, 4, kDist, 6, 2>(new CornerCost(corner, shape, pixel));
  }

  Eigen::Vector3d corner_;
  std::array<double, 2> shape_;
  Eigen::Vector2d pixel_;
};

ceres::CostFunction* MakeCost(LensModel model, const Eigen::Vector3d& corner, const std::array<double, 2>& shape,
                              const Eigen::Vector2d& pixel) {
  switch (model) {
    case LensModel::kOpenCV5:
      return CornerCost<LensModel::kOpenCV5>::Create(corner, shape, pixel);
    case LensModel::kRational8:
      return CornerCost<LensModel::kRational8>::Create(corner, shape, pixel);
    case LensModel::kFisheye4:
      return CornerCost<LensModel::kFisheye4>::Create(corner, shape, pixel);
  }
  HR_CHECK(false, "unknown lens model");
  return nullptr;
}

std::array<double, 6> PoseParams(const Rigid3d& pose) {
  const Eigen::Vector3d r = pose.RotationVector();
  return {r.x(), r.y(), r.z(), pose.translation.x(), pose.translation.y(), pose.translation.z()};
}

Rigid3d PoseFromParams(const std::array<double, 6>& p) {
  return Rigid3d::FromRotationVector({p[0], p[1], p[2]}, {p[3], p[4], p[5]});
}

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

ceres::LossFunction* MakeLoss(const BundleOptions& o) {
  if (o.loss == "huber") return new ceres::HuberLoss(o.loss_scale_px);
  if (o.loss == "soft_l1") return new ceres::SoftLOneLoss(o.loss_scale_px);
  if (o.loss == "cauchy") return new ceres::CauchyLoss(o.loss_scale_px);
  return nullptr;
}

}  // namespace

Eigen::Vector3d WarpedCorner(const BoardSpec& board, int corner, const std::array<double, 2>& warp) {
  const auto shape = WarpShape(board, corner);
  Eigen::Vector3d p = board.CornerInBoard(corner);
  p.z() += warp[0] * shape[0] + warp[1] * shape[1];
  return p;
}

BundleReport RunBundleAdjustment(BundleProblem* bp, const BundleOptions& options) {
  options.Check();
  HR_CHECK(bp->frames.size() == bp->ref_from_board.size(), "{} frames, {} board poses", bp->frames.size(),
           bp->ref_from_board.size());
  const int num_cameras = static_cast<int>(bp->cameras.size());
  HR_CHECK(bp->fixed_camera >= 0 && bp->fixed_camera < num_cameras, "fixed camera {}", bp->fixed_camera);
  std::vector<std::array<double, 6>> cam_params(num_cameras), board_params(bp->ref_from_board.size());
  std::vector<std::array<double, 4>> intrinsics(num_cameras);
  std::vector<std::vector<double>> distortion(num_cameras);
  for (int c = 0; c < num_cameras; ++c) {
    const auto& cam = bp->cameras[c];
    HR_CHECK(static_cast<int>(cam.distortion.size()) == NumDistortion(cam.model), "camera {} distortion size",
             cam.name);
    cam_params[c] = PoseParams(cam.cam_from_world);
    intrinsics[c] = cam.intrinsics;
    distortion[c] = cam.distortion;
  }
  for (size_t b = 0; b < bp->ref_from_board.size(); ++b) board_params[b] = PoseParams(bp->ref_from_board[b]);
  for (const auto& o : bp->observations)
    HR_CHECK(o.camera >= 0 && o.camera < num_cameras && o.board >= 0 &&
                 o.board < static_cast<int>(board_params.size()) && o.corner >= 0 && o.corner < bp->board.num_corners(),
             "observation out of range");

  std::array<double, 2> warp = options.board_warp ? bp->board_warp : std::array<double, 2>{0, 0};
  auto error_of = [&](const BundleObservation& o) {
    const CalibratedCamera& cam = bp->cameras[o.camera];
    const Eigen::Vector3d in_ref = PoseFromParams(board_params[o.board]) * WarpedCorner(bp->board, o.corner, warp);
    const Eigen::Vector3d in_cam = PoseFromParams(cam_params[o.camera]) * in_ref;
    if (in_cam.z() <= 1e-9) return 1e9;
    Eigen::Vector2d px;
    ProjectWithModel(cam.model, intrinsics[o.camera].data(), distortion[o.camera].data(), in_cam.data(), px.data());
    return (px - o.pixel).norm();
  };

  BundleReport report;
  // Gross outliers before the first solve (wrong ids, a mis-detected board): errors above
  // max(initial_outlier_px, 5 x the camera's median initial error). The per-camera median keeps a camera
  // whose chained initial pose is off as a whole; outliers come back in later rounds if they fit.
  {
    std::vector<std::vector<double>> per_camera(num_cameras);
    std::vector<double> errors(bp->observations.size());
    for (size_t i = 0; i < bp->observations.size(); ++i) {
      errors[i] = error_of(bp->observations[i]);
      per_camera[bp->observations[i].camera].push_back(errors[i]);
    }
    std::vector<double> limit(num_cameras);
    for (int c = 0; c < num_cameras; ++c)
      limit[c] = std::max(options.initial_outlier_px, 5.0 * Quantile(per_camera[c], 0.5));
    for (size_t i = 0; i < bp->observations.size(); ++i) {
      auto& o = bp->observations[i];
      o.error_px = errors[i];
      o.inlier = errors[i] <= limit[o.camera];
    }
  }
  const int threads = options.threads > 0 ? options.threads : std::max(1u, std::thread::hardware_concurrency());
  for (int round = 0; round < options.outlier_rounds; ++round) {
    ceres::Problem problem;
    ceres::LossFunction* loss = MakeLoss(options);
    std::vector<bool> cam_used(num_cameras, false), board_used(board_params.size(), false);
    int used = 0;
    for (const auto& o : bp->observations) {
      if (!o.inlier) continue;
      problem.AddResidualBlock(MakeCost(bp->cameras[o.camera].model, bp->board.CornerInBoard(o.corner),
                                        WarpShape(bp->board, o.corner), o.pixel),
                               loss, cam_params[o.camera].data(), intrinsics[o.camera].data(),
                               distortion[o.camera].data(), board_params[o.board].data(), warp.data());
      cam_used[o.camera] = true;
      board_used[o.board] = true;
      ++used;
    }
    if (used == 0) {
      delete loss;
      break;
    }
    auto* ordering = new ceres::ParameterBlockOrdering;
    for (size_t b = 0; b < board_params.size(); ++b)
      if (board_used[b]) ordering->AddElementToGroup(board_params[b].data(), 0);
    for (int c = 0; c < num_cameras; ++c) {
      if (!cam_used[c]) continue;
      ordering->AddElementToGroup(cam_params[c].data(), 1);
      ordering->AddElementToGroup(intrinsics[c].data(), 1);
      ordering->AddElementToGroup(distortion[c].data(), 1);
      if (!options.refine_intrinsics) problem.SetParameterBlockConstant(intrinsics[c].data());
      if (!options.refine_intrinsics || !options.refine_distortion)
        problem.SetParameterBlockConstant(distortion[c].data());
    }
    if (cam_used[bp->fixed_camera]) problem.SetParameterBlockConstant(cam_params[bp->fixed_camera].data());
    ordering->AddElementToGroup(warp.data(), 1);
    if (!options.board_warp) problem.SetParameterBlockConstant(warp.data());

    ceres::Solver::Options so;
    so.max_num_iterations = options.max_iterations;
    so.num_threads = threads;
    so.function_tolerance = 1e-10;
    so.parameter_tolerance = 1e-10;
    so.gradient_tolerance = 1e-12;
    so.linear_solver_ordering.reset(ordering);
    if (options.solver == "iterative_schur") {
      so.linear_solver_type = ceres::ITERATIVE_SCHUR;
      so.preconditioner_type = ceres::SCHUR_JACOBI;
    } else if (options.solver == "dense_schur") {
      so.linear_solver_type = ceres::DENSE_SCHUR;
    } else {
      so.linear_solver_type = ceres::SPARSE_SCHUR;
      if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE))
        so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
      else if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE))
        so.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
      else
        so.linear_solver_type = ceres::DENSE_SCHUR;
    }
    so.logging_type = ceres::SILENT;
    std::string why;
    HR_CHECK(so.IsValid(&why), "ceres options: {}", why);
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    report.linear_solver = ceres::LinearSolverTypeToString(summary.linear_solver_type_used);

    BundleRound r;
    r.initial_cost = summary.initial_cost;
    r.final_cost = summary.final_cost;
    r.iterations = static_cast<int>(summary.iterations.size());
    r.time_s = summary.total_time_in_seconds;
    r.termination = ceres::TerminationTypeToString(summary.termination_type);
    r.usable = summary.IsSolutionUsable() && std::isfinite(summary.final_cost);
    r.observations = used;
    r.brief = summary.BriefReport();
    spdlog::info("bundle adjustment round {}: {} corners, cost {:.6g} -> {:.6g}, {} iterations, {:.2f} s, {} ({})",
                 round + 1, used, r.initial_cost, r.final_cost, r.iterations, r.time_s, r.termination,
                 report.linear_solver);
    spdlog::debug("{}", summary.FullReport());

    // Outliers: errors above max(outlier_min_px, factor x the inliers' 0.75-quantile), over all observations
    // (an earlier outlier that now fits comes back).
    std::vector<double> errors(bp->observations.size());
    std::vector<double> inlier_errors;
    for (size_t i = 0; i < bp->observations.size(); ++i) {
      errors[i] = error_of(bp->observations[i]);
      if (bp->observations[i].inlier) inlier_errors.push_back(errors[i]);
    }
    r.threshold_px = std::max(options.outlier_min_px, options.outlier_factor * Quantile(inlier_errors, 0.75));
    int changed = 0, outliers = 0;
    for (size_t i = 0; i < bp->observations.size(); ++i) {
      auto& o = bp->observations[i];
      o.error_px = errors[i];
      const bool inlier = errors[i] <= r.threshold_px;
      if (inlier != o.inlier) ++changed;
      o.inlier = inlier;
      if (!inlier) ++outliers;
    }
    r.outliers_dropped = outliers;
    report.rounds.push_back(r);
    if (!r.usable) break;
    if (changed == 0) break;
  }
  // Write back.
  for (int c = 0; c < num_cameras; ++c) {
    bp->cameras[c].cam_from_world = PoseFromParams(cam_params[c]);
    bp->cameras[c].intrinsics = intrinsics[c];
    bp->cameras[c].distortion = distortion[c];
  }
  for (size_t b = 0; b < board_params.size(); ++b) bp->ref_from_board[b] = PoseFromParams(board_params[b]);
  bp->board_warp = warp;
  report.board_warp = warp;
  double sum = 0;
  for (const auto& o : bp->observations) {
    if (o.inlier) {
      sum += o.error_px * o.error_px;
      ++report.inliers;
    } else {
      ++report.outliers;
    }
  }
  report.rms_px = report.inliers > 0 ? std::sqrt(sum / report.inliers) : 0;
  report.usable = !report.rounds.empty() && report.rounds.back().usable && report.inliers > 0;
  return report;
}

}  // namespace handrig
