#include "fitting/hand_fitter.h"

#include <ceres/ceres.h>
#include <ceres/tiny_solver.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/SVD>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>

#include "core/catalog.h"
#include "core/error.h"
#include "core/machine.h"
#include "fitting/pose_solver.h"
#include "fitting/solver_outcome.h"

namespace handrig {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kMm = 1000.0;  // residuals are in millimetres

// Mediapipe indices of the palm joints used for the rigid alignment.
constexpr std::array<int, 5> kPalmJoints = {Index(Joint::kWrist), Index(Joint::kIndexMcp), Index(Joint::kMiddleMcp),
                                            Index(Joint::kRingMcp), Index(Joint::kPinkyMcp)};

// The solver's parameter vector x = [θg (3), local (45 or k), translation (3)] and the model's pose.
struct PoseLayout {
  const HandEvaluator* model;
  const std::vector<double>* components;  // k x 45 when PCA
  const std::vector<double>* mean;        // 45 or empty
  int local;                              // 45 or k
  int size() const { return 6 + local; }

  void HandPose(const double* x_local, double* hand_pose) const {
    if (components == nullptr) {
      std::memcpy(hand_pose, x_local, sizeof(double) * kHandPoseDims);
      return;
    }
    for (int d = 0; d < kHandPoseDims; ++d) {
      double v = mean->empty() ? 0.0 : (*mean)[d];
      for (int c = 0; c < local; ++c) v += (*components)[static_cast<size_t>(c) * kHandPoseDims + d] * x_local[c];
      hand_pose[d] = v;
    }
  }
  void Expand(const double* x, double* pose) const {
    std::memcpy(pose, x, sizeof(double) * 3);
    HandPose(x + 3, pose + 3);
    std::memcpy(pose + 3 + kHandPoseDims, x + 3 + local, sizeof(double) * 3);
  }
  // d hand_pose[d] / d x_local[c].
  double LocalDerivative(int d, int c) const {
    if (components == nullptr) return d == c ? 1.0 : 0.0;
    return (*components)[static_cast<size_t>(c) * kHandPoseDims + d];
  }
};

// Evaluates the model once per evaluation point for all 21 joint residual blocks.
class FrameCache : public ceres::EvaluationCallback {
 public:
  FrameCache(const PoseLayout& layout, const std::vector<double>& betas, double* x)
      : layout_(layout), betas_(betas), x_(x), jac_(static_cast<size_t>(kModelCoords) * layout.size()) {}

  void PrepareForEvaluation(bool evaluate_jacobians, bool new_evaluation_point) override {
    if (!new_evaluation_point && (has_jacobian_ || !evaluate_jacobians) && valid_) return;
    Compute(evaluate_jacobians);
  }

  void Compute(bool with_jacobian) {
    double pose[kPoseParams];
    layout_.Expand(x_, pose);
    if (!with_jacobian) {
      layout_.model->Evaluate(betas_.data(), pose, joints_.data(), nullptr, nullptr);
    } else {
      layout_.model->Evaluate(betas_.data(), pose, joints_.data(), d_pose_.data(), nullptr);
      const int P = layout_.size(), L = layout_.local;
      for (int r = 0; r < kModelCoords; ++r) {
        const double* src = d_pose_.data() + static_cast<size_t>(r) * kPoseParams;
        double* dst = jac_.data() + static_cast<size_t>(r) * P;
        for (int c = 0; c < 3; ++c) dst[c] = src[c];
        for (int c = 0; c < 3; ++c) dst[3 + L + c] = src[3 + kHandPoseDims + c];
        if (layout_.components == nullptr) {
          std::memcpy(dst + 3, src + 3, sizeof(double) * kHandPoseDims);
        } else {
          for (int c = 0; c < L; ++c) {
            double s = 0;
            for (int d = 0; d < kHandPoseDims; ++d) s += src[3 + d] * layout_.LocalDerivative(d, c);
            dst[3 + c] = s;
          }
        }
      }
    }
    valid_ = true;
    has_jacobian_ = with_jacobian;
  }

  const double* joints() const { return joints_.data(); }
  const double* jacobian() const { return jac_.data(); }
  int size() const { return layout_.size(); }

 private:
  PoseLayout layout_;
  const std::vector<double>& betas_;
  const double* x_;
  std::array<double, kModelCoords> joints_{};
  std::array<double, kModelCoords * kPoseParams> d_pose_{};
  std::vector<double> jac_;
  bool valid_ = false;
  bool has_jacobian_ = false;
};

class JointResidual : public ceres::CostFunction {
 public:
  JointResidual(const FrameCache* cache, int joint, const double* observed, double weight)
      : cache_(cache), joint_(joint), observed_(observed), scale_(std::sqrt(weight) * kMm) {
    set_num_residuals(3);
    mutable_parameter_block_sizes()->push_back(cache->size());
  }
  bool Evaluate(double const* const*, double* residuals, double** jacobians) const override {
    const double* j = cache_->joints() + joint_ * 3;
    for (int a = 0; a < 3; ++a) residuals[a] = scale_ * (j[a] - observed_[a]);
    if (jacobians != nullptr && jacobians[0] != nullptr) {
      const int P = cache_->size();
      const double* src = cache_->jacobian() + static_cast<size_t>(joint_) * 3 * P;
      for (int i = 0; i < 3 * P; ++i) jacobians[0][i] = scale_ * src[i];
    }
    return true;
  }

 private:
  const FrameCache* cache_;
  int joint_;
  const double* observed_;
  double scale_;
};

// sqrt(weight)·(θl(x) − target) over the 45 hand-pose values (target = 0 for the pose prior).
class PoseResidual : public ceres::CostFunction {
 public:
  PoseResidual(const PoseLayout& layout, double weight, const double* target)
      : layout_(layout), scale_(std::sqrt(weight)), target_(target) {
    set_num_residuals(kHandPoseDims);
    mutable_parameter_block_sizes()->push_back(layout.size());
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    double hp[kHandPoseDims];
    layout_.HandPose(parameters[0] + 3, hp);
    for (int d = 0; d < kHandPoseDims; ++d) residuals[d] = scale_ * (hp[d] - (target_ ? target_[d] : 0.0));
    if (jacobians != nullptr && jacobians[0] != nullptr) {
      const int P = layout_.size();
      std::fill(jacobians[0], jacobians[0] + kHandPoseDims * P, 0.0);
      for (int d = 0; d < kHandPoseDims; ++d) {
        for (int c = 0; c < layout_.local; ++c) jacobians[0][d * P + 3 + c] = scale_ * layout_.LocalDerivative(d, c);
      }
    }
    return true;
  }

 private:
  PoseLayout layout_;
  double scale_;
  const double* target_;
};

std::unique_ptr<ceres::LossFunction> MakeLoss(const FitOptions& options) {
  if (options.loss == "cauchy") return std::make_unique<ceres::CauchyLoss>(options.loss_scale_mm);
  if (options.loss == "huber") return std::make_unique<ceres::HuberLoss>(options.loss_scale_mm);
  return nullptr;
}

// Derivative of the robust loss at squared residual s (mm²): its weight in the normal equations.
double LossWeight(const FitOptions& options, double s) {
  const double c2 = options.loss_scale_mm * options.loss_scale_mm;
  if (options.loss == "cauchy") return 1.0 / (1.0 + s / c2);
  if (options.loss == "huber") return s <= c2 ? 1.0 : options.loss_scale_mm / std::sqrt(s);
  return 1.0;
}

PoseLayout MakeLayout(const HandEvaluator& model, const HandModel* pca_model, const FitOptions& options) {
  PoseLayout layout{&model, nullptr, nullptr, kHandPoseDims};
  if (options.pca > 0) {
    HR_CHECK(pca_model != nullptr && pca_model->num_pca >= options.pca, "PCA requested without components");
    layout.components = &pca_model->hands_components;
    layout.mean = &pca_model->hands_mean;
    layout.local = options.pca;
  }
  return layout;
}

// The robust loss ρ(s) of a squared joint residual s (mm²) as a scale g(s) = sqrt(ρ(s)/s) of the residual
// and its derivative dg/ds, so that |g·e|² = ρ(|e|²): the same objective as Ceres' loss functions.
void RobustScale(const FitOptions& options, double s, double* g, double* dg) {
  const double c = options.loss_scale_mm, c2 = c * c;
  if (options.loss == "none" || (options.loss == "huber" && s <= c2)) {
    *g = 1.0;
    *dg = 0.0;
    return;
  }
  if (options.loss == "cauchy" && s < 1e-8 * c2) {
    *g = 1.0 - s / (4.0 * c2);
    *dg = -1.0 / (4.0 * c2);
    return;
  }
  double rho, drho;
  if (options.loss == "cauchy") {
    rho = c2 * std::log1p(s / c2);
    drho = 1.0 / (1.0 + s / c2);
  } else {
    rho = 2.0 * c * std::sqrt(s) - c2;
    drho = c / std::sqrt(s);
  }
  *g = std::sqrt(rho / s);
  *dg = (drho * s - rho) / (2.0 * s * s * *g);
}

// The frame's whole objective as one residual vector for ceres::TinySolver: 21 robustified joint
// residuals (3 each, mm) and the pose prior (45).
class TinyFrameCost {
 public:
  using Scalar = double;
  enum { NUM_RESIDUALS = Eigen::Dynamic, NUM_PARAMETERS = Eigen::Dynamic };
  TinyFrameCost(const PoseLayout& layout, const std::vector<double>& betas, const HandObservation& obs,
                const FitOptions& options, double prior_weight, const double* prior_target)
      : layout_(layout), betas_(betas), obs_(obs), options_(options), prior_scale_(std::sqrt(prior_weight)),
        prior_target_(prior_target) {}
  int NumResiduals() const { return kModelCoords + kHandPoseDims; }
  int NumParameters() const { return layout_.size(); }

  bool operator()(const double* x, double* residuals, double* jacobian) const {
    const int P = layout_.size(), R = NumResiduals(), L = layout_.local;
    double pose[kPoseParams];
    layout_.Expand(x, pose);
    double joints[kModelCoords];
    layout_.model->Evaluate(betas_.data(), pose, joints, jacobian ? d_pose_.data() : nullptr, nullptr);
    if (jacobian) std::fill(jacobian, jacobian + static_cast<size_t>(R) * P, 0.0);
    auto J = [&](int row, int col) -> double& { return jacobian[row + static_cast<size_t>(col) * R]; };
    for (int j = 0; j < kJointsPerHand; ++j) {
      const double w = obs_.weights[j];
      if (w <= 0) {
        for (int a = 0; a < 3; ++a) residuals[j * 3 + a] = 0.0;
        continue;
      }
      const double scale = std::sqrt(w) * kMm;
      double e[3], s = 0;
      for (int a = 0; a < 3; ++a) {
        e[a] = scale * (joints[j * 3 + a] - obs_.joints[j * 3 + a]);
        s += e[a] * e[a];
      }
      double g, dg;
      RobustScale(options_, s, &g, &dg);
      for (int a = 0; a < 3; ++a) residuals[j * 3 + a] = g * e[a];
      if (!jacobian) continue;
      // de/dx (3 x P) in the solver's parameters, then dr = g·de + e·(dg/ds)·2·eᵀde.
      double de[3][kPoseParams];
      for (int a = 0; a < 3; ++a) {
        const double* src = d_pose_.data() + static_cast<size_t>(j * 3 + a) * kPoseParams;
        for (int c = 0; c < 3; ++c) de[a][c] = scale * src[c];
        for (int c = 0; c < 3; ++c) de[a][3 + L + c] = scale * src[3 + kHandPoseDims + c];
        for (int c = 0; c < L; ++c) {
          if (layout_.components == nullptr) {
            de[a][3 + c] = scale * src[3 + c];
          } else {
            double v = 0;
            for (int d = 0; d < kHandPoseDims; ++d) v += src[3 + d] * layout_.LocalDerivative(d, c);
            de[a][3 + c] = scale * v;
          }
        }
      }
      for (int c = 0; c < P; ++c) {
        const double ede = e[0] * de[0][c] + e[1] * de[1][c] + e[2] * de[2][c];
        for (int a = 0; a < 3; ++a) J(j * 3 + a, c) = g * de[a][c] + e[a] * dg * 2.0 * ede;
      }
    }
    double hp[kHandPoseDims];
    layout_.HandPose(x + 3, hp);
    for (int d = 0; d < kHandPoseDims; ++d) {
      residuals[kModelCoords + d] = prior_scale_ * (hp[d] - prior_target_[d]);
      if (jacobian) {
        for (int c = 0; c < L; ++c) J(kModelCoords + d, 3 + c) = prior_scale_ * layout_.LocalDerivative(d, c);
      }
    }
    return true;
  }

 private:
  const PoseLayout& layout_;
  const std::vector<double>& betas_;
  const HandObservation& obs_;
  const FitOptions& options_;
  double prior_scale_;
  const double* prior_target_;
  mutable std::array<double, kModelCoords * kPoseParams> d_pose_{};
};

const char* TinyStatusName(int status) {
  switch (status) {
    case 0: return "gradient too small";
    case 1: return "relative step too small";
    case 2: return "cost too small";
    case 3: return "hit max iterations";
    case 4: return "cost change too small";
    default: return "unknown";
  }
}

struct SolveResult {
  std::vector<double> x;
  std::array<double, kHandPoseDims> prior_target{};
  bool converged = false;
  int iterations = 0;
  double initial_cost = 0, final_cost = 0;
  std::string termination;
};

SolveResult Solve(const PoseLayout& layout, const std::vector<double>& betas, const HandObservation& obs,
                  std::vector<double> x0, const double* temporal_target, const FitOptions& options) {
  SolveResult result;
  result.x = std::move(x0);
  // λ|θl|² + w|θl − θp|² = (λ + w)|θl − w·θp/(λ + w)|² + const: one block of 45 rows instead of two.
  const double w = temporal_target != nullptr ? options.temporal : 0.0;
  for (int d = 0; d < kHandPoseDims; ++d) {
    result.prior_target[d] = w > 0 ? w * temporal_target[d] / (options.pose_prior + w) : 0.0;
  }
  if (options.solver == "lm") {
    PoseProblem problem;
    problem.model = layout.model;
    problem.betas = betas.data();
    problem.observed = obs.joints.data();
    problem.weights = obs.weights.data();
    problem.local = layout.local;
    if (layout.components != nullptr) {
      problem.components = layout.components->data();
      problem.mean = layout.mean->empty() ? nullptr : layout.mean->data();
    }
    problem.loss = options.loss == "cauchy" ? RobustLoss::kCauchy
                   : options.loss == "huber" ? RobustLoss::kHuber
                                             : RobustLoss::kNone;
    problem.loss_scale = options.loss_scale_mm;
    problem.prior_weight = options.pose_prior + w;
    problem.prior_target = result.prior_target.data();
    PoseSolverOptions so;
    so.max_iterations = options.max_iterations;
    so.function_tolerance = options.function_tolerance;
    so.parameter_tolerance = options.parameter_tolerance;
    so.gradient_tolerance = options.gradient_tolerance;
    const PoseSolverSummary summary = SolvePose(problem, so, result.x.data());
    // The same "crawling" rule as for ceres::Solve below.
    const bool crawling = summary.termination == PoseTermination::kNoConvergence && summary.last_cost > 0 &&
                          std::abs(summary.last_cost_change) / summary.last_cost < 1e-5;
    result.converged = summary.termination == PoseTermination::kConvergence || crawling;
    result.iterations = summary.iterations;
    result.initial_cost = summary.initial_cost;
    result.final_cost = summary.final_cost;
    const char* type = summary.termination == PoseTermination::kConvergence     ? "CONVERGENCE"
                       : summary.termination == PoseTermination::kNoConvergence ? "NO_CONVERGENCE"
                                                                                : "FAILURE";
    result.termination = fmt::format("{} ({})", type, summary.reason);
    return result;
  }
  if (options.solver == "tiny") {
    using Solver = ceres::TinySolver<TinyFrameCost>;
    const TinyFrameCost cost(layout, betas, obs, options, options.pose_prior + w, result.prior_target.data());
    Solver solver;
    solver.options.max_num_iterations = options.max_iterations;
    solver.options.function_tolerance = options.function_tolerance;
    solver.options.parameter_tolerance = options.parameter_tolerance;
    solver.options.gradient_tolerance = options.gradient_tolerance;
    Eigen::VectorXd x = Eigen::Map<Eigen::VectorXd>(result.x.data(), result.x.size());
    solver.Solve(cost, &x);
    std::copy(x.data(), x.data() + x.size(), result.x.begin());
    result.iterations = solver.summary.iterations;
    result.initial_cost = solver.summary.initial_cost;
    result.final_cost = solver.summary.final_cost;
    result.converged = solver.summary.status != Solver::HIT_MAX_ITERATIONS && std::isfinite(result.final_cost);
    result.termination = TinyStatusName(solver.summary.status);
    return result;
  }
  FrameCache cache(layout, betas, result.x.data());
  ceres::Problem::Options problem_options;
  problem_options.evaluation_callback = &cache;
  problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  const auto loss = MakeLoss(options);
  problem.AddParameterBlock(result.x.data(), layout.size());
  for (int j = 0; j < kJointsPerHand; ++j) {
    if (obs.weights[j] <= 0) continue;
    problem.AddResidualBlock(new JointResidual(&cache, j, &obs.joints[j * 3], obs.weights[j]), loss.get(),
                             result.x.data());
  }
  if (options.pose_prior + w > 0) {
    problem.AddResidualBlock(new PoseResidual(layout, options.pose_prior + w, result.prior_target.data()), nullptr,
                             result.x.data());
  }
  const ceres::Solver::Options so = SolverOptions(options, ceres::DENSE_NORMAL_CHOLESKY);
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  result.converged = SolveConverged(summary);
  result.iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
  result.initial_cost = summary.initial_cost;
  result.final_cost = summary.final_cost;
  result.termination = ceres::TerminationTypeToString(summary.termination_type);
  return result;
}

HandFrameFit Finish(const PoseLayout& layout, const std::vector<double>& betas, const HandObservation& obs,
                    const SolveResult& r, bool warm, const FitOptions& options) {
  HandFrameFit fit;
  fit.attempted = true;
  fit.warm_start = warm;
  layout.Expand(r.x.data(), fit.pose.data());
  if (options.pca > 0) fit.pca.assign(r.x.begin() + 3, r.x.begin() + 3 + options.pca);
  layout.model->Evaluate(betas.data(), fit.pose.data(), fit.joints.data(), nullptr, nullptr);
  double sum = 0;
  int n = 0;
  for (int j = 0; j < kJointsPerHand; ++j) {
    if (obs.weights[j] <= 0) {
      fit.residual_m[j] = kNaN;
      continue;
    }
    double s = 0;
    for (int a = 0; a < 3; ++a) s += (fit.joints[j * 3 + a] - obs.joints[j * 3 + a]) * (fit.joints[j * 3 + a] - obs.joints[j * 3 + a]);
    fit.residual_m[j] = std::sqrt(s);
    sum += fit.residual_m[j];
    ++n;
  }
  fit.residual_mm = n > 0 ? sum / n * kMm : kNaN;
  fit.iterations = r.iterations;
  fit.initial_cost = r.initial_cost;
  fit.final_cost = r.final_cost;
  const bool solver_ok = r.converged;
  fit.converged = solver_ok && std::isfinite(fit.residual_mm) && fit.residual_mm <= options.max_residual_mm;
  fit.summary = fmt::format("{} start, {}, {} iterations, cost {:.4g} -> {:.4g}, mean residual {:.2f} mm{}",
                            warm ? "warm" : "palm", r.termination,
                            fit.iterations, fit.initial_cost, fit.final_cost, fit.residual_mm,
                            solver_ok && !fit.converged ? " (above max_residual_mm)" : "");
  return fit;
}

}  // namespace

void FitOptions::Check() const {
  if (!(pose_prior >= 0) || !std::isfinite(pose_prior)) ThrowInput("--lambda: must be >= 0, got {}", pose_prior);
  if (!(temporal >= 0) || !std::isfinite(temporal)) ThrowInput("--temporal: must be >= 0, got {}", temporal);
  if (loss != "cauchy" && loss != "huber" && loss != "none") ThrowInput("--loss: '{}' is not cauchy, huber or none", loss);
  if (!(loss_scale_mm > 0)) ThrowInput("--loss-scale-mm: must be > 0, got {}", loss_scale_mm);
  if (shape != "bones" && shape != "refine" && shape != "zero") ThrowInput("--shape: '{}' is not bones, refine or zero", shape);
  if (solver != "lm" && solver != "ceres" && solver != "tiny") {
    ThrowInput("--solver: '{}' is not lm, ceres or tiny", solver);
  }
  if (!(shape_prior > 0)) ThrowInput("--shape-prior: must be > 0, got {}", shape_prior);
  if (min_shape_frames < 1) ThrowInput("--min-shape-frames: must be >= 1, got {}", min_shape_frames);
  if (pca < 0 || pca > kHandPoseDims) ThrowInput("--pca: must be 0..45, got {}", pca);
  if (max_iterations < 1) ThrowInput("--max-iterations: must be >= 1, got {}", max_iterations);
  if (!(function_tolerance > 0) || !(parameter_tolerance > 0) || !(gradient_tolerance > 0)) {
    ThrowInput("solver tolerances: must be > 0");
  }
  if (!(max_residual_mm > 0)) ThrowInput("--max-residual-mm: must be > 0, got {}", max_residual_mm);
  if (min_joints < 3 || min_joints > kJointsPerHand) ThrowInput("--min-joints: must be 3..21, got {}", min_joints);
  if (!(filled_weight >= 0 && filled_weight <= 1)) ThrowInput("--filled-weight: must be in [0, 1], got {}", filled_weight);
  if (!(review_weight >= 0 && review_weight <= 1)) ThrowInput("--review-weight: must be in [0, 1], got {}", review_weight);
  if (!(error_scale_px > 0)) ThrowInput("--error-scale-px: must be > 0, got {}", error_scale_px);
  if (min_views < 0) ThrowInput("--min-views: must be >= 0, got {}", min_views);
  if (chunk_frames < 1) ThrowInput("--chunk-frames: must be >= 1, got {}", chunk_frames);
  CheckThreads(threads, "--threads");
}

nlohmann::json FitOptions::ToJson() const {
  return {{"lambda", pose_prior},
          {"temporal", temporal},
          {"loss", loss},
          {"loss_scale_mm", loss_scale_mm},
          {"shape", shape},
          {"shape_prior", shape_prior},
          {"min_shape_frames", min_shape_frames},
          {"pca", pca},
          {"solver", solver},
          {"max_iterations", max_iterations},
          {"function_tolerance", function_tolerance},
          {"parameter_tolerance", parameter_tolerance},
          {"gradient_tolerance", gradient_tolerance},
          {"max_residual_mm", max_residual_mm},
          {"min_joints", min_joints},
          {"filled_weight", filled_weight},
          {"review_weight", review_weight},
          {"error_scale_px", error_scale_px},
          {"min_views", min_views},
          {"chunk_frames", chunk_frames},
          {"threads", threads}};
}

int HandObservation::usable() const {
  int n = 0;
  for (double w : weights) n += w > 0 ? 1 : 0;
  return n;
}

HandObservation ObservationFromKeypoints(const float* joints5, const uint8_t* flags, const FitOptions& options) {
  HandObservation obs;
  for (int j = 0; j < kJointsPerHand; ++j) {
    const float* v = joints5 + j * 5;
    for (int a = 0; a < 3; ++a) obs.joints[j * 3 + a] = v[a];
    if (!std::isfinite(v[0]) || !std::isfinite(v[1]) || !std::isfinite(v[2])) {
      obs.weights[j] = 0;
      for (int a = 0; a < 3; ++a) obs.joints[j * 3 + a] = kNaN;
      continue;
    }
    const uint8_t f = flags[j];
    double w = 1.0;
    const bool annotated = f & kJointAnnotated;
    obs.pinned[j] = annotated ? 1 : 0;
    if (!annotated && !(f & kJointMeasured) && (f & kJointFilled)) w = options.filled_weight;
    if (!annotated && (f & kJointNeedsReview)) w *= options.review_weight;
    if (!annotated && std::isfinite(v[3])) w /= 1.0 + (v[3] / options.error_scale_px) * (v[3] / options.error_scale_px);
    if (!annotated && (f & kJointMeasured) && std::isfinite(v[4]) && v[4] < options.min_views) w = 0;
    obs.weights[j] = w;
  }
  return obs;
}

ShapeEstimate EstimateShape(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                            const FitOptions& options) {
  ShapeEstimate est;
  const int B = model.num_betas();
  est.betas.assign(B, 0.0);
  if (options.shape == "zero") {
    est.method = "zero";
    return est;
  }
  const auto bones = Bones();
  std::vector<std::pair<int, double>> targets;  // bone, median length (m)
  for (size_t b = 0; b < bones.size(); ++b) {
    std::vector<double> lengths;
    for (const auto& f : frames) {
      if (f.weights[bones[b].parent] < 0.5 || f.weights[bones[b].child] < 0.5) continue;
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double d = f.joints[bones[b].child * 3 + a] - f.joints[bones[b].parent * 3 + a];
        s += d * d;
      }
      lengths.push_back(std::sqrt(s));
    }
    if (static_cast<int>(lengths.size()) < options.min_shape_frames) continue;
    std::nth_element(lengths.begin(), lengths.begin() + lengths.size() / 2, lengths.end());
    targets.emplace_back(static_cast<int>(b), lengths[lengths.size() / 2]);
  }
  est.bones_used = static_cast<int>(targets.size());
  if (targets.empty()) {
    est.method = "zero (no bone measured often enough)";
    return est;
  }
  // Residuals: model bone length − median (mm), and sqrt(shape_prior)·β.
  class BoneCost : public ceres::CostFunction {
   public:
    BoneCost(const HandEvaluator& m, const std::vector<std::pair<int, double>>& t, double prior)
        : m_(m), t_(t), prior_(std::sqrt(prior)) {
      set_num_residuals(static_cast<int>(t.size()) + m.num_betas());
      mutable_parameter_block_sizes()->push_back(m.num_betas());
    }
    bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
      const int B = m_.num_betas();
      double rest[kModelCoords];
      std::vector<double> d(static_cast<size_t>(kModelCoords) * B);
      m_.Rest(p[0], rest, d.data());
      const auto bones = Bones();
      for (size_t i = 0; i < t_.size(); ++i) {
        const int pr = kMediapipeFromMano21[bones[t_[i].first].parent];
        const int cr = kMediapipeFromMano21[bones[t_[i].first].child];
        double v[3], len = 0;
        for (int a = 0; a < 3; ++a) {
          v[a] = rest[cr * 3 + a] - rest[pr * 3 + a];
          len += v[a] * v[a];
        }
        len = std::sqrt(len);
        residuals[i] = kMm * (len - t_[i].second);
        if (jacobians && jacobians[0]) {
          for (int b = 0; b < B; ++b) {
            double g = 0;
            for (int a = 0; a < 3; ++a) g += v[a] / len * (d[(cr * 3 + a) * B + b] - d[(pr * 3 + a) * B + b]);
            jacobians[0][i * B + b] = kMm * g;
          }
        }
      }
      for (int b = 0; b < B; ++b) {
        residuals[t_.size() + b] = prior_ * p[0][b];
        if (jacobians && jacobians[0]) {
          for (int c = 0; c < B; ++c) jacobians[0][(t_.size() + b) * B + c] = b == c ? prior_ : 0.0;
        }
      }
      return true;
    }

   private:
    const HandEvaluator& m_;
    const std::vector<std::pair<int, double>>& t_;
    double prior_;
  };
  ceres::Problem problem;
  problem.AddResidualBlock(new BoneCost(model, targets, options.shape_prior), nullptr, est.betas.data());
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.max_num_iterations = 100;
  so.function_tolerance = 1e-12;
  so.parameter_tolerance = 1e-12;
  so.gradient_tolerance = 1e-14;
  so.num_threads = 1;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  double rest[kModelCoords];
  model.Rest(est.betas.data(), rest, nullptr);
  double ss = 0;
  for (const auto& [b, target] : targets) {
    const int pr = kMediapipeFromMano21[bones[b].parent], cr = kMediapipeFromMano21[bones[b].child];
    double len = 0;
    for (int a = 0; a < 3; ++a) len += (rest[cr * 3 + a] - rest[pr * 3 + a]) * (rest[cr * 3 + a] - rest[pr * 3 + a]);
    ss += (std::sqrt(len) - target) * (std::sqrt(len) - target);
  }
  est.bone_rms_mm = std::sqrt(ss / targets.size()) * kMm;
  est.method = "bones";
  return est;
}

bool AlignPalm(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
               std::array<double, kPoseParams>* pose) {
  double rest[kModelCoords];
  model.Rest(betas.data(), rest, nullptr);
  std::vector<Eigen::Vector3d> src, dst;
  std::vector<double> w;
  for (int m : kPalmJoints) {
    if (obs.weights[m] <= 0) continue;
    const int r = kMediapipeFromMano21[m];
    src.emplace_back(rest[r * 3], rest[r * 3 + 1], rest[r * 3 + 2]);
    dst.emplace_back(obs.joints[m * 3], obs.joints[m * 3 + 1], obs.joints[m * 3 + 2]);
    w.push_back(obs.weights[m]);
  }
  if (src.size() < 3) return false;
  double wsum = 0;
  Eigen::Vector3d cs = Eigen::Vector3d::Zero(), cd = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < src.size(); ++i) {
    cs += w[i] * src[i];
    cd += w[i] * dst[i];
    wsum += w[i];
  }
  cs /= wsum;
  cd /= wsum;
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  for (size_t i = 0; i < src.size(); ++i) H += w[i] * (dst[i] - cd) * (src[i] - cs).transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) D(2, 2) = -1;
  const Eigen::Matrix3d R = svd.matrixU() * D * svd.matrixV().transpose();
  // observed ≈ R·x + c; the model poses x as R·(x − J0) + J0 + t, so t = c + R·J0 − J0.
  const Eigen::Vector3d c = cd - R * cs;
  const Eigen::Vector3d j0(rest[0], rest[1], rest[2]);
  const Eigen::Vector3d t = c + R * j0 - j0;
  const Eigen::AngleAxisd aa(R);
  const Eigen::Vector3d go = aa.angle() * aa.axis();
  pose->fill(0.0);
  for (int a = 0; a < 3; ++a) {
    (*pose)[a] = go[a];
    (*pose)[3 + kHandPoseDims + a] = t[a];
  }
  return true;
}

namespace {

// Closed-form finger initialisation after the palm alignment: down each finger, the minimal rotation
// that turns the bone from the joint's current position towards the observed child joint.
void SwingFingers(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
                  std::array<double, kPoseParams>* pose) {
  double rest[kModelCoords];
  model.Rest(betas.data(), rest, nullptr);
  const double* tr = pose->data() + 3 + kHandPoseDims;
  for (int j = 1; j < kManoJoints; ++j) {
    int child = j + 1;
    for (int t = 0; t < kFingertips; ++t) {
      if (kTipParent[t] == j) child = kManoJoints + t;
    }
    const int mj = kMano21FromMediapipe[child];
    if (obs.weights[mj] <= 0) continue;
    double rot[kManoJoints][9];
    double pos[kManoJoints][3];
    PoseJointTransforms(rest, pose->data(), pose->data() + 3, rot, pos);
    const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Gj(rot[j]);
    const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Gp(rot[kManoParent[j]]);
    const Eigen::Vector3d pj(pos[j][0] + tr[0], pos[j][1] + tr[1], pos[j][2] + tr[2]);
    const Eigen::Vector3d rest_offset(rest[child * 3] - rest[j * 3], rest[child * 3 + 1] - rest[j * 3 + 1],
                                      rest[child * 3 + 2] - rest[j * 3 + 2]);
    const Eigen::Vector3d u = Gj * rest_offset;
    const Eigen::Vector3d v(obs.joints[mj * 3] - pj[0], obs.joints[mj * 3 + 1] - pj[1], obs.joints[mj * 3 + 2] - pj[2]);
    if (u.norm() < 1e-6 || v.norm() < 1e-6) continue;
    const Eigen::Matrix3d Q = Eigen::Quaterniond::FromTwoVectors(u, v).toRotationMatrix();
    // New G_j = Q·G_j = G_p·R_j' so R_j' = G_pᵀ·Q·G_j.
    const Eigen::AngleAxisd local(Eigen::Matrix3d(Gp.transpose() * Q * Gj));
    const Eigen::Vector3d aa = local.angle() * local.axis();
    for (int a = 0; a < 3; ++a) (*pose)[3 + (j - 1) * 3 + a] = aa[a];
  }
}

// A converged cold fit is trusted only when no observed joint is left beyond twice the robust loss's
// scale; otherwise a finger may have settled in the basin of an outlier (the start swung it there), and
// the other starts are tried too, the lowest cost winning.
bool Settled(const HandFrameFit& fit, const FitOptions& options) {
  const double limit = 2.0 * options.loss_scale_mm / kMm;
  for (double r : fit.residual_m) {
    if (std::isfinite(r) && r > limit) return false;
  }
  return true;
}

HandFrameFit FitFrameWith(const PoseLayout& layout, const std::vector<double>& betas, const HandObservation& obs,
                          const HandFrameFit* previous, const FitOptions& options) {
  HandFrameFit best;
  const int usable = obs.usable();
  if (usable < options.min_joints) {
    best.summary = fmt::format("not fitted: {} usable joints, fewer than min_joints {}", usable, options.min_joints);
    best.joints.fill(kNaN);
    best.residual_m.fill(kNaN);
    best.pose.fill(kNaN);
    return best;
  }
  const double* temporal = previous != nullptr && previous->converged ? previous->pose.data() + 3 : nullptr;
  bool have = false;
  int total_iterations = 0;
  auto consider = [&](HandFrameFit candidate) {
    total_iterations += candidate.iterations;
    if (!have || (candidate.converged && !best.converged) ||
        (candidate.converged == best.converged && candidate.final_cost < best.final_cost)) {
      best = std::move(candidate);
    }
    have = true;
  };
  if (previous != nullptr && previous->converged) {
    std::vector<double> x0(layout.size());
    std::copy(previous->pose.begin(), previous->pose.begin() + 3, x0.begin());
    if (options.pca > 0) {
      std::copy(previous->pca.begin(), previous->pca.end(), x0.begin() + 3);
    } else {
      std::copy(previous->pose.begin() + 3, previous->pose.begin() + 3 + kHandPoseDims, x0.begin() + 3);
    }
    std::copy(previous->pose.end() - 3, previous->pose.end(), x0.end() - 3);
    consider(Finish(layout, betas, obs, Solve(layout, betas, obs, x0, temporal, options), true, options));
    if (best.converged) return best;
  }
  std::array<double, kPoseParams> aligned;
  if (AlignPalm(*layout.model, betas, obs, &aligned)) {
    // Cold starts: the fingers swung onto the observed joints, then (if that fails) the flat and the
    // relaxed hand; the robust loss is not convex, so a poor start can settle on an outlier.
    const int starts = options.pca > 0 ? 1 : 3;
    for (int s = 0; s < starts && !(have && best.converged && Settled(best, options)); ++s) {
      std::array<double, kPoseParams> start = aligned;
      if (s == 0 && options.pca == 0) SwingFingers(*layout.model, betas, obs, &start);
      if (s == 2) std::copy(layout.model->relaxed_pose().begin(), layout.model->relaxed_pose().end(), start.begin() + 3);
      std::vector<double> x0(layout.size(), 0.0);
      std::copy(start.begin(), start.begin() + 3, x0.begin());
      if (options.pca == 0) std::copy(start.begin() + 3, start.begin() + 3 + kHandPoseDims, x0.begin() + 3);
      std::copy(start.end() - 3, start.end(), x0.end() - 3);
      consider(Finish(layout, betas, obs, Solve(layout, betas, obs, x0, temporal, options), false, options));
    }
  }
  best.iterations = total_iterations;
  if (!have) {
    best.attempted = true;
    best.summary = "not fitted: fewer than 3 palm joints to align and no previous fit to start from";
    best.joints.fill(kNaN);
    best.residual_m.fill(kNaN);
    best.pose.fill(kNaN);
  }
  return best;
}

const HandModel* PcaModel(const HandEvaluator& model, const FitOptions& options) {
  if (options.pca == 0) return nullptr;
  if (const auto* c = dynamic_cast<const CompressedEvaluator*>(&model)) {
    if (c->model().num_pca < options.pca) {
      ThrowInput("--pca: the model '{}' has {} pose PCA components, {} requested", c->model().name, c->model().num_pca,
                 options.pca);
    }
    return &c->model();
  }
  ThrowInput("--pca: pose PCA is available with the compressed model only");
}

}  // namespace

HandFrameFit FitFrame(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
                      const HandFrameFit* previous, const FitOptions& options) {
  HR_CHECK(static_cast<int>(betas.size()) == model.num_betas(), "{} betas for a model of {}", betas.size(),
           model.num_betas());
  return FitFrameWith(MakeLayout(model, PcaModel(model, options), options), betas, obs, previous, options);
}

std::vector<double> RefineShape(const HandEvaluator& model, const std::vector<double>& betas,
                                const std::vector<HandObservation>& frames, const std::vector<HandFrameFit>& fits,
                                const FitOptions& options) {
  const int B = model.num_betas();
  // Up to 100 converged frames spread over the sequence.
  std::vector<int> use;
  for (size_t f = 0; f < fits.size(); ++f) {
    if (fits[f].converged) use.push_back(static_cast<int>(f));
  }
  if (use.empty()) return betas;
  if (use.size() > 100) {
    std::vector<int> picked;
    for (int i = 0; i < 100; ++i) picked.push_back(use[i * use.size() / 100]);
    use = picked;
  }
  class FrameShapeCost : public ceres::CostFunction {
   public:
    FrameShapeCost(const HandEvaluator& m, const HandObservation& o, const HandFrameFit& fit, const FitOptions& opt)
        : m_(m), o_(o), pose_(fit.pose) {
      set_num_residuals(kModelCoords);
      mutable_parameter_block_sizes()->push_back(m.num_betas());
      // Robust weights frozen at the pose fit's residuals (one reweighting step).
      for (int j = 0; j < kJointsPerHand; ++j) {
        const double r = std::isfinite(fit.residual_m[j]) ? fit.residual_m[j] * kMm : 0.0;
        scale_[j] = o.weights[j] > 0 ? std::sqrt(o.weights[j] * LossWeight(opt, o.weights[j] * r * r)) * kMm : 0.0;
      }
    }
    bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
      const int B = m_.num_betas();
      double joints[kModelCoords];
      std::vector<double> d(static_cast<size_t>(kModelCoords) * B);
      const bool jac = jacobians && jacobians[0];
      m_.Evaluate(p[0], pose_.data(), joints, nullptr, jac ? d.data() : nullptr);
      for (int i = 0; i < kModelCoords; ++i) {
        const double s = scale_[i / 3];
        residuals[i] = s == 0 ? 0.0 : s * (joints[i] - o_.joints[i]);
        if (jac) {
          for (int b = 0; b < B; ++b) jacobians[0][i * B + b] = s * d[i * B + b];
        }
      }
      return true;
    }

   private:
    const HandEvaluator& m_;
    const HandObservation& o_;
    std::array<double, kPoseParams> pose_;
    std::array<double, kJointsPerHand> scale_{};
  };
  std::vector<double> refined = betas;
  ceres::Problem problem;
  for (int f : use) problem.AddResidualBlock(new FrameShapeCost(model, frames[f], fits[f], options), nullptr, refined.data());
  // The same prior as the bone fit, scaled with the number of frames so it weighs like one frame's.
  class Prior : public ceres::CostFunction {
   public:
    Prior(int B, double w) : w_(std::sqrt(w)) {
      set_num_residuals(B);
      mutable_parameter_block_sizes()->push_back(B);
    }
    bool Evaluate(double const* const* p, double* r, double** J) const override {
      const int B = num_residuals();
      for (int b = 0; b < B; ++b) {
        r[b] = w_ * p[0][b];
        if (J && J[0]) {
          for (int c = 0; c < B; ++c) J[0][b * B + c] = b == c ? w_ : 0.0;
        }
      }
      return true;
    }

   private:
    double w_;
  };
  problem.AddResidualBlock(new Prior(B, options.shape_prior), nullptr, refined.data());
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.max_num_iterations = 50;
  so.function_tolerance = 1e-10;
  so.parameter_tolerance = 1e-12;
  so.num_threads = 1;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  return refined;
}

SequenceFit FitSequence(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                        const FitOptions& options) {
  options.Check();
  const auto start = std::chrono::steady_clock::now();
  SequenceFit out;
  out.shape = EstimateShape(model, frames, options);
  const PoseLayout layout = MakeLayout(model, PcaModel(model, options), options);
  const int n = static_cast<int>(frames.size());
  const int chunks = (n + options.chunk_frames - 1) / options.chunk_frames;
  out.frames.assign(n, HandFrameFit{});
  auto fit_all = [&](const std::vector<double>& betas) {
    auto body = [&](const tbb::blocked_range<int>& range) {
      for (int c = range.begin(); c != range.end(); ++c) {
        const int begin = c * options.chunk_frames, end = std::min(n, begin + options.chunk_frames);
        const HandFrameFit* previous = nullptr;
        for (int f = begin; f < end; ++f) {
          out.frames[f] = FitFrameWith(layout, betas, frames[f], previous, options);
          // The next frame warm-starts from this one when it converged; a gap of missing frames keeps
          // the last good fit for at most two frames.
          if (out.frames[f].converged) {
            previous = &out.frames[f];
          } else if (previous != nullptr && f - static_cast<int>(previous - out.frames.data()) > 2) {
            previous = nullptr;
          }
        }
      }
    };
    if (options.threads > 0) {
      tbb::task_arena arena(options.threads);
      arena.execute([&] { tbb::parallel_for(tbb::blocked_range<int>(0, chunks, 1), body); });
    } else {
      tbb::parallel_for(tbb::blocked_range<int>(0, chunks, 1), body);
    }
  };
  fit_all(out.shape.betas);
  if (options.shape == "refine") {
    for (int round = 0; round < 2; ++round) {
      out.shape.betas = RefineShape(model, out.shape.betas, frames, out.frames, options);
      fit_all(out.shape.betas);
    }
    out.shape.method = "bones + refine";
  }
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace handrig
