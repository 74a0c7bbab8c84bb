#include "fitting/temporal_fitter.h"

#include <ceres/ceres.h>
#include <fmt/format.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <optional>

#include "core/error.h"
#include "fitting/solver_outcome.h"

namespace handrig {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kMm = 1000.0;  // joint residuals and the wrist's smoothness are in millimetres
constexpr int kTrans = 3 + kHandPoseDims;  // first translation value in the pose vector

using Pose = std::array<double, kPoseParams>;

bool Finite3(const double* p) { return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]); }

// A joint enters the problem when it has a weight or is pinned, and its coordinates are finite.
bool Usable(const HandObservation& obs, int j) {
  return (obs.weights[j] > 0 || obs.pinned[j]) && Finite3(&obs.joints[j * 3]);
}
int UsableJoints(const HandObservation& obs) {
  int n = 0;
  for (int j = 0; j < kJointsPerHand; ++j) n += Usable(obs, j) ? 1 : 0;
  return n;
}
int PinnedJoints(const HandObservation& obs) {
  int n = 0;
  for (int j = 0; j < kJointsPerHand; ++j) n += obs.pinned[j] && Finite3(&obs.joints[j * 3]) ? 1 : 0;
  return n;
}

// Evaluates the model (joints and d joints / d pose) of every frame of the window once per evaluation point.
class WindowCache : public ceres::EvaluationCallback {
 public:
  WindowCache(const HandEvaluator& model, const std::vector<double>& betas, std::vector<Pose>* poses,
              std::vector<int> frames)
      : model_(model), betas_(betas), poses_(poses), frames_(std::move(frames)) {
    joints_.resize(poses->size());
    jacobians_.resize(poses->size());
  }
  void PrepareForEvaluation(bool evaluate_jacobians, bool new_evaluation_point) override {
    if (!new_evaluation_point && valid_ && (has_jacobian_ || !evaluate_jacobians)) return;
    for (int f : frames_) {
      model_.Evaluate(betas_.data(), (*poses_)[f].data(), joints_[f].data(),
                      evaluate_jacobians ? jacobians_[f].data() : nullptr, nullptr);
    }
    valid_ = true;
    has_jacobian_ = evaluate_jacobians;
  }
  const double* joints(int f) const { return joints_[f].data(); }
  const double* jacobian(int f) const { return jacobians_[f].data(); }

 private:
  const HandEvaluator& model_;
  const std::vector<double>& betas_;
  std::vector<Pose>* poses_;
  std::vector<int> frames_;
  std::vector<std::array<double, kModelCoords>> joints_;
  std::vector<std::array<double, kModelCoords * kPoseParams>> jacobians_;
  bool valid_ = false, has_jacobian_ = false;
};

// The solver's parameter blocks: each frame's pose split into 17 blocks of 3 (θg, the 15 joint rotations of θl
// in MANO order, the translation), so that a joint residual touches only the blocks it depends on and the
// smoothness terms couple a block with the same block of the neighbouring frames only.
constexpr int kBlocks = kPoseParams / 3;  // 17
constexpr int kTransBlock = kBlocks - 1;

// sqrt(weight)·1000·(J_j(x_f) − observed), mm, over the blocks `blocks` of frame f.
class JointCost : public ceres::CostFunction {
 public:
  JointCost(const WindowCache* cache, int frame, int joint, const double* observed, double weight,
            const std::vector<int>* blocks)
      : cache_(cache), frame_(frame), joint_(joint), observed_(observed), scale_(std::sqrt(weight) * kMm),
        blocks_(blocks) {
    set_num_residuals(3);
    for (size_t b = 0; b < blocks->size(); ++b) mutable_parameter_block_sizes()->push_back(3);
  }
  bool Evaluate(double const* const*, double* residuals, double** jacobians) const override {
    const double* j = cache_->joints(frame_) + joint_ * 3;
    for (int a = 0; a < 3; ++a) residuals[a] = scale_ * (j[a] - observed_[a]);
    if (jacobians != nullptr) {
      const double* src = cache_->jacobian(frame_) + static_cast<size_t>(joint_) * 3 * kPoseParams;
      for (size_t k = 0; k < blocks_->size(); ++k) {
        if (jacobians[k] == nullptr) continue;
        const int col = (*blocks_)[k] * 3;
        for (int a = 0; a < 3; ++a) {
          for (int c = 0; c < 3; ++c) jacobians[k][a * 3 + c] = scale_ * src[a * kPoseParams + col + c];
        }
      }
    }
    return true;
  }

 private:
  const WindowCache* cache_;
  int frame_, joint_;
  const double* observed_;
  double scale_;
  const std::vector<int>* blocks_;
};

// scale·Σ_k c_k·x_k over one 3-value block of consecutive frames: sqrt(λ)·θ_m (one frame, c = 1, the pose
// prior), a velocity (c = −1, 1) or an acceleration (1, −2, 1).
class BlockCost : public ceres::CostFunction {
 public:
  BlockCost(std::vector<double> coefficients, double scale) : c_(std::move(coefficients)), scale_(scale) {
    set_num_residuals(3);
    for (size_t k = 0; k < c_.size(); ++k) mutable_parameter_block_sizes()->push_back(3);
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    for (int d = 0; d < 3; ++d) {
      double v = 0;
      for (size_t k = 0; k < c_.size(); ++k) v += c_[k] * p[k][d];
      residuals[d] = scale_ * v;
    }
    if (jacobians != nullptr) {
      for (size_t k = 0; k < c_.size(); ++k) {
        if (jacobians[k] == nullptr) continue;
        for (int i = 0; i < 9; ++i) jacobians[k][i] = i % 4 == 0 ? c_[k] * scale_ : 0.0;
      }
    }
    return true;
  }

 private:
  std::vector<double> c_;
  double scale_;
};

std::unique_ptr<ceres::LossFunction> MakeLoss(const FitOptions& fit) {
  if (fit.loss == "cauchy") return std::make_unique<ceres::CauchyLoss>(fit.loss_scale_mm);
  if (fit.loss == "huber") return std::make_unique<ceres::HuberLoss>(fit.loss_scale_mm);
  return nullptr;
}

struct SolveOutcome {
  bool usable = false;  // converged, or stopped at the iteration limit with the cost no longer moving
  int iterations = 0;
  double initial_cost = 0, final_cost = 0;
  std::string termination;
};

// One solve over the included frames, poses updated in place.
SolveOutcome SolveWindow(const HandEvaluator& model, const std::vector<double>& betas,
                         const std::vector<HandObservation>& obs, const std::vector<char>& included,
                         std::vector<Pose>* poses, const FitOptions& fit, const TemporalFitOptions& options) {
  const int n = static_cast<int>(obs.size());
  std::vector<int> frames;
  for (int f = 0; f < n; ++f) {
    if (included[f]) frames.push_back(f);
  }
  // The blocks each joint depends on: the non-zero columns of d joint / d pose at the frames' starting poses.
  std::array<std::vector<int>, kJointsPerHand> blocks;
  {
    std::array<std::array<bool, kBlocks>, kJointsPerHand> uses{};
    std::array<double, kModelCoords> joints;
    std::vector<double> d(static_cast<size_t>(kModelCoords) * kPoseParams);
    for (int f : frames) {
      model.Evaluate(betas.data(), (*poses)[f].data(), joints.data(), d.data(), nullptr);
      for (int j = 0; j < kJointsPerHand; ++j) {
        for (int i = 0; i < 3 * kPoseParams; ++i) {
          if (d[static_cast<size_t>(j) * 3 * kPoseParams + i] != 0.0) uses[j][(i % kPoseParams) / 3] = true;
        }
      }
    }
    for (int j = 0; j < kJointsPerHand; ++j) {
      for (int b = 0; b < kBlocks; ++b) {
        if (uses[j][b]) blocks[j].push_back(b);
      }
    }
  }
  WindowCache cache(model, betas, poses, frames);
  ceres::Problem::Options po;
  po.evaluation_callback = &cache;
  po.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  const auto loss = MakeLoss(fit);
  auto block = [&](int f, int b) { return (*poses)[f].data() + 3 * b; };
  for (int f : frames) {
    for (int b = 0; b < kBlocks; ++b) problem.AddParameterBlock(block(f, b), 3);
    for (int j = 0; j < kJointsPerHand; ++j) {
      if (!Usable(obs[f], j) || blocks[j].empty()) continue;
      const bool pin = obs[f].pinned[j] != 0;
      const double w = pin ? options.pin_weight * std::max(obs[f].weights[j], 1.0) : obs[f].weights[j];
      std::vector<double*> params;
      for (int b : blocks[j]) params.push_back(block(f, b));
      problem.AddResidualBlock(new JointCost(&cache, f, j, &obs[f].joints[j * 3], w, &blocks[j]),
                               pin ? nullptr : loss.get(), params);
    }
    for (int b = 0; b < kBlocks; ++b) {
      const bool wrist = b == kTransBlock;
      if (!wrist && b > 0 && fit.pose_prior > 0) {
        problem.AddResidualBlock(new BlockCost({1.0}, std::sqrt(fit.pose_prior)), nullptr, block(f, b));
      }
      if (f == 0 || !included[f - 1]) continue;
      const double v = wrist ? std::sqrt(options.wrist_velocity) * kMm : std::sqrt(options.velocity);
      const double a = wrist ? std::sqrt(options.wrist_acceleration) * kMm : std::sqrt(options.acceleration);
      if (v > 0) problem.AddResidualBlock(new BlockCost({-1.0, 1.0}, v), nullptr, block(f - 1, b), block(f, b));
      if (a > 0 && f + 1 < n && included[f + 1]) {
        problem.AddResidualBlock(new BlockCost({1.0, -2.0, 1.0}, a), nullptr, block(f - 1, b), block(f, b),
                                 block(f + 1, b));
      }
    }
  }
  ceres::Solver::Options so = SolverOptions(options, ceres::SPARSE_NORMAL_CHOLESKY);
  // Eigen's simplicial Cholesky: single-threaded like the rest of a window's solve (SuiteSparse's CHOLMOD
  // goes through a multi-threaded BLAS that spins against the windows running in parallel; 5x slower here).
  so.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  SolveOutcome out;
  out.usable = SolveConverged(summary) && std::isfinite(summary.final_cost);
  out.iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
  out.initial_cost = summary.initial_cost;
  out.final_cost = summary.final_cost;
  out.termination = ceres::TerminationTypeToString(summary.termination_type);
  return out;
}

// Frames that enter the solve: those with enough joints, and the frames of each run of at most `max_fill`
// frames without enough joints that has an observed frame on both sides.
std::vector<char> IncludedFrames(const std::vector<char>& observed, int max_fill, std::vector<int>* gap_length) {
  const int n = static_cast<int>(observed.size());
  std::vector<char> included = observed;
  gap_length->assign(n, 0);
  for (int f = 0; f < n;) {
    if (observed[f]) {
      ++f;
      continue;
    }
    int end = f;
    while (end < n && !observed[end]) ++end;
    const bool bounded = f > 0 && end < n;
    if (bounded && end - f <= max_fill) {
      for (int g = f; g < end; ++g) {
        included[g] = 1;
        (*gap_length)[g] = end - f;
      }
    }
    f = end;
  }
  return included;
}

HandFrameFit NotFitted(std::string summary) {
  HandFrameFit r;
  r.pose.fill(kNaN);
  r.joints.fill(kNaN);
  r.residual_m.fill(kNaN);
  r.summary = std::move(summary);
  return r;
}

// Joints and residuals of the pose against the (effective) observation.
void Residuals(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
               HandFrameFit* r) {
  model.Evaluate(betas.data(), r->pose.data(), r->joints.data(), nullptr, nullptr);
  double sum = 0;
  int k = 0;
  for (int j = 0; j < kJointsPerHand; ++j) {
    if (!Usable(obs, j)) {
      r->residual_m[j] = kNaN;
      continue;
    }
    double s = 0;
    for (int a = 0; a < 3; ++a) s += std::pow(r->joints[j * 3 + a] - obs.joints[j * 3 + a], 2);
    r->residual_m[j] = std::sqrt(s);
    sum += r->residual_m[j];
    ++k;
  }
  r->residual_mm = k > 0 ? sum / k * kMm : kNaN;
}

}  // namespace

void TemporalFitOptions::Check(const FitOptions& fit) const {
  if (window < 0) ThrowInput("--temporal-window: must be >= 0, got {}", window);
  if (!enabled()) return;
  if (max_fill_frames < 0) ThrowInput("--max-fill-frames: must be >= 0, got {}", max_fill_frames);
  if (window <= overlap()) {
    ThrowInput("--temporal-window: {} frames cannot hold a longest fillable gap (--max-fill-frames {}) and its two "
               "neighbours with a step left; use more than {}",
               window, max_fill_frames, overlap());
  }
  for (auto [value, name] : {std::pair{velocity, "--smooth-velocity"}, {acceleration, "--smooth-acceleration"},
                             {wrist_velocity, "--smooth-wrist-velocity"},
                             {wrist_acceleration, "--smooth-wrist-acceleration"}}) {
    if (!(value >= 0) || !std::isfinite(value)) ThrowInput("{}: must be >= 0, got {}", name, value);
  }
  if (!(pin_weight >= 1) || !std::isfinite(pin_weight)) ThrowInput("--pin-weight: must be >= 1, got {}", pin_weight);
  if (max_iterations < 1) ThrowInput("--temporal-max-iterations: must be >= 1, got {}", max_iterations);
  if (!(function_tolerance > 0) || !(parameter_tolerance > 0) || !(gradient_tolerance > 0)) {
    ThrowInput("temporal solver tolerances: must be > 0");
  }
  if (threads < 0) ThrowInput("--threads: must be >= 0, got {}", threads);
  if (fit.pca > 0) ThrowInput("--pca: the temporal fit (--temporal-window) fits the full 45 hand-pose values only");
  if (fit.solver != "lm") {
    ThrowInput("--solver {}: the temporal fit solves each window with Ceres (sparse normal Cholesky); its per-frame "
               "starting fits use the default solver, lm",
               fit.solver);
  }
}

nlohmann::json TemporalFitOptions::ToJson() const {
  return {{"window", window},
          {"overlap", enabled() ? overlap() : 0},
          {"velocity", velocity},
          {"acceleration", acceleration},
          {"wrist_velocity", wrist_velocity},
          {"wrist_acceleration", wrist_acceleration},
          {"pin_weight", pin_weight},
          {"max_fill_frames", max_fill_frames},
          {"anchor_joints", anchor_joints},
          {"reject_outlier_frames", reject_outlier_frames},
          {"max_iterations", max_iterations},
          {"function_tolerance", function_tolerance},
          {"parameter_tolerance", parameter_tolerance},
          {"gradient_tolerance", gradient_tolerance}};
}

TemporalWindowFit FitWindow(const HandEvaluator& model, const std::vector<double>& betas,
                            const std::vector<HandObservation>& frames, const std::vector<HandFrameFit>* initial,
                            const FitOptions& fit, const TemporalFitOptions& options) {
  HR_CHECK(static_cast<int>(betas.size()) == model.num_betas(), "{} betas for a model of {}", betas.size(),
           model.num_betas());
  HR_CHECK(initial == nullptr || initial->size() == frames.size(), "{} initial fits for {} frames",
           initial ? initial->size() : 0, frames.size());
  const int n = static_cast<int>(frames.size());
  TemporalWindowFit out;
  out.state.assign(n, TemporalFrameState::kNone);
  out.frames.reserve(n);
  for (int f = 0; f < n; ++f) {
    out.frames.push_back(NotFitted(fmt::format("temporal: not fitted: {} usable joints, fewer than min_joints {}, "
                                               "and not in a fillable gap",
                                               UsableJoints(frames[f]), fit.min_joints)));
  }
  if (n == 0) return out;

  // Starting poses: the anchors' (converged fits), interpolated between them, the nearest beyond them.
  std::vector<HandFrameFit> own;
  if (initial == nullptr || std::none_of(initial->begin(), initial->end(), [](const HandFrameFit& r) { return r.converged; })) {
    own.resize(n);
    const HandFrameFit* previous = nullptr;
    for (int f = 0; f < n; ++f) {
      own[f] = FitFrame(model, betas, frames[f], previous, fit);
      if (own[f].converged) previous = &own[f];
    }
    initial = &own;
  }
  // Anchors: converged starting fits of well-observed frames (a per-frame fit to a few joints can be far off in
  // the others, and the window would start, and stay, in its basin); any converged fit when there is none.
  std::vector<int> anchors;
  for (int f = 0; f < n; ++f) {
    if ((*initial)[f].converged && UsableJoints(frames[f]) >= options.anchor_joints) anchors.push_back(f);
  }
  if (anchors.empty()) {
    for (int f = 0; f < n; ++f) {
      if ((*initial)[f].converged) anchors.push_back(f);
    }
  }
  if (anchors.empty()) {
    for (int f = 0; f < n; ++f) out.frames[f].summary = "temporal: not fitted: no converged fit in the window to start from";
    return out;
  }
  std::vector<Pose> poses(n);
  for (int f = 0, a = 0; f < n; ++f) {
    while (a + 1 < static_cast<int>(anchors.size()) && anchors[a + 1] <= f) ++a;
    const int lo = anchors[a];
    if (f <= lo || a + 1 == static_cast<int>(anchors.size())) {
      poses[f] = (*initial)[lo].pose;  // before the first anchor, at an anchor, or after the last
      continue;
    }
    const int hi = anchors[a + 1];
    const double s = static_cast<double>(f - lo) / (hi - lo);
    for (int d = 0; d < kPoseParams; ++d) poses[f][d] = (1 - s) * (*initial)[lo].pose[d] + s * (*initial)[hi].pose[d];
  }

  std::vector<HandObservation> obs = frames;  // the effective observations (rejected frames lose their joints)
  std::vector<char> rejected(n, 0);
  std::vector<HandFrameFit> first_pass;  // a rejected frame that cannot be filled keeps its first-pass fit
  std::vector<int> gap;
  std::vector<char> included, observed(n);
  SolveOutcome solve;
  for (int pass = 0; pass < 2; ++pass) {
    for (int f = 0; f < n; ++f) observed[f] = UsableJoints(obs[f]) >= fit.min_joints ? 1 : 0;
    included = IncludedFrames(observed, options.max_fill_frames, &gap);
    const std::vector<Pose> start = poses;
    solve = SolveWindow(model, betas, obs, included, &poses, fit, options);
    out.iterations += solve.iterations;
    if (pass == 0) out.initial_cost = solve.initial_cost;
    out.final_cost = solve.final_cost;
    if (pass == 1 || !options.reject_outlier_frames) break;
    // Frames whose own joints the smooth fit cannot follow (a swapped or corrupted triangulation): their
    // unpinned joints are dropped and the window solved again.
    first_pass.assign(n, HandFrameFit{});
    int newly = 0;
    for (int f = 0; f < n; ++f) {
      if (!observed[f]) continue;
      HandFrameFit r;
      r.pose = poses[f];
      Residuals(model, betas, obs[f], &r);
      if (!(r.residual_mm > fit.max_residual_mm)) continue;
      first_pass[f] = r;
      rejected[f] = 1;
      ++newly;
      for (int j = 0; j < kJointsPerHand; ++j) {
        if (!obs[f].pinned[j]) obs[f].weights[j] = 0;
      }
    }
    if (newly == 0) break;
    out.rejected_frames = newly;
    poses = start;  // the second solve starts where the first did, not in the rejected frames' basin
  }
  out.solver_converged = solve.usable;

  for (int f = 0; f < n; ++f) {
    HandFrameFit& r = out.frames[f];
    if (!included[f]) {
      if (rejected[f]) {
        r = first_pass[f];
        r.attempted = true;
        r.converged = false;
        r.iterations = out.iterations;
        r.summary = fmt::format("temporal: joints rejected (mean residual {:.2f} mm > max_residual_mm) and not in a "
                                "fillable gap",
                                r.residual_mm);
        out.state[f] = TemporalFrameState::kFitted;
      }
      continue;
    }
    r = HandFrameFit{};
    r.attempted = true;
    r.pose = poses[f];
    Residuals(model, betas, obs[f], &r);
    r.iterations = out.iterations;
    r.initial_cost = out.initial_cost;
    r.final_cost = out.final_cost;
    const int pins = PinnedJoints(obs[f]);
    const std::string pinned = pins > 0 ? fmt::format(", {} pinned", pins) : std::string();
    if (!observed[f]) {
      r.filled = true;
      r.converged = solve.usable;
      out.state[f] = TemporalFrameState::kFilled;
      r.summary = fmt::format("temporal filled: {} of a gap of {} frames{}, {} usable joints{}, window of {} frames, "
                              "{}, {} iterations",
                              rejected[f] ? "joints rejected, one" : "too few joints, one", gap[f],
                              rejected[f] ? fmt::format(" (first-pass mean residual {:.2f} mm)", first_pass[f].residual_mm) : "",
                              UsableJoints(obs[f]), pinned, n, solve.termination, out.iterations);
    } else {
      r.converged = solve.usable && std::isfinite(r.residual_mm) && r.residual_mm <= fit.max_residual_mm;
      out.state[f] = TemporalFrameState::kFitted;
      r.summary = fmt::format("temporal fit: window of {} frames, {}, {} iterations, cost {:.4g} -> {:.4g}, mean "
                              "residual {:.2f} mm{}{}",
                              n, solve.termination, out.iterations, out.initial_cost, out.final_cost, r.residual_mm,
                              pinned, solve.usable && !r.converged ? " (above max_residual_mm)" : "");
    }
  }
  return out;
}

TemporalSequenceFit FitSequenceTemporal(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                                        const FitOptions& fit, const TemporalFitOptions& options) {
  fit.Check();
  options.Check(fit);
  HR_CHECK(options.enabled(), "FitSequenceTemporal without a window");
  const auto start = std::chrono::steady_clock::now();
  const int n = static_cast<int>(frames.size());
  const SequenceFit per_frame = FitSequence(model, frames, fit);
  TemporalSequenceFit out;
  out.shape = per_frame.shape;

  // Windows [begin, begin + window), the last one ending at the sequence's end.
  std::vector<int> begins;
  if (n <= options.window) {
    begins.push_back(0);
  } else {
    const int step = options.window - options.overlap();
    for (int b = 0;; b += step) {
      if (b + options.window >= n) {
        begins.push_back(n - options.window);
        break;
      }
      begins.push_back(b);
    }
  }
  out.windows = static_cast<int>(begins.size());
  auto solve_all = [&](const std::vector<double>& betas, const std::vector<HandFrameFit>& initial) {
    std::vector<TemporalWindowFit> windows(begins.size());
    auto body = [&](size_t w) {
      const int b = begins[w], e = std::min(n, b + options.window);
      const std::vector<HandObservation> obs(frames.begin() + b, frames.begin() + e);
      const std::vector<HandFrameFit> init(initial.begin() + b, initial.begin() + e);
      windows[w] = FitWindow(model, betas, obs, &init, fit, options);
    };
    if (options.threads > 0) {
      tbb::task_arena arena(options.threads);
      arena.execute([&] { tbb::parallel_for(size_t{0}, windows.size(), body); });
    } else {
      tbb::parallel_for(size_t{0}, windows.size(), body);
    }
    // Each frame from the window where it lies farthest from an inner edge (the sequence's own ends are no
    // edge), among the windows that fitted or filled it.
    out.frames.assign(n, HandFrameFit{});
    out.state.assign(n, TemporalFrameState::kNone);
    out.filled = out.fitted = out.rejected = 0;
    for (const auto& w : windows) out.rejected += w.rejected_frames;
    for (int f = 0; f < n; ++f) {
      int best = -1, best_margin = -1;
      for (size_t w = 0; w < windows.size(); ++w) {
        const int b = begins[w], e = std::min(n, b + options.window);
        if (f < b || f >= e || windows[w].state[f - b] == TemporalFrameState::kNone) continue;
        const int left = b == 0 ? n : f - b, right = e == n ? n : e - 1 - f;
        const int margin = std::min(left, right);
        if (margin > best_margin) {
          best = static_cast<int>(w);
          best_margin = margin;
        }
      }
      if (best < 0) {
        // Nothing to fit or fill here: the per-frame result (too few joints, or a window without any start).
        out.frames[f] = per_frame.frames[f];
        if (per_frame.frames[f].attempted) {
          out.frames[f].summary = "temporal: no window fitted this frame; per-frame fit: " + per_frame.frames[f].summary;
          out.state[f] = TemporalFrameState::kFitted;
          ++out.fitted;
        }
        continue;
      }
      out.frames[f] = windows[best].frames[f - begins[best]];
      out.state[f] = windows[best].state[f - begins[best]];
      if (out.state[f] == TemporalFrameState::kFilled) ++out.filled;
      if (out.state[f] == TemporalFrameState::kFitted) ++out.fitted;
    }
  };
  solve_all(out.shape.betas, per_frame.frames);
  if (fit.shape == "refine") {
    // β from the frames fitted to their own joints (filled frames' joints say nothing of the shape).
    std::vector<HandFrameFit> own = out.frames;
    for (auto& r : own) r.converged = r.converged && !r.filled;
    out.shape.betas = RefineShape(model, out.shape.betas, frames, own, fit);
    const std::vector<HandFrameFit> previous = out.frames;
    solve_all(out.shape.betas, previous);
    out.shape.method += " + temporal refine";
  }
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace handrig
