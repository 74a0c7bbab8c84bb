#include "fitting/pose_solver.h"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace handrig {

namespace {

constexpr double kMm = 1000.0;  // residuals are in millimetres
constexpr int kMaxParams = kPoseParams;

// Column-major, at most 51 x 51, on the stack.
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxParams, kMaxParams>;
using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxParams, 1>;

// Ceres 2.1's defaults for the trust-region loop and the LM strategy (Solver::Options).
constexpr double kInitialRadius = 1e4;
constexpr double kMaxRadius = 1e16;
constexpr double kMinRadius = 1e-32;
constexpr double kMinLmDiagonal = 1e-6;
constexpr double kMaxLmDiagonal = 1e32;
constexpr double kMinRelativeDecrease = 1e-3;
constexpr int kMaxConsecutiveInvalidSteps = 5;

// The full pose's block structure: θg (columns 0-2) and the translation (48-50) couple with everything;
// the 15 finger joints form five fingers of three joints (9 columns each, MANO order: index, middle,
// pinky, ring, thumb) that no joint residual couples with each other.
constexpr int kFingers = 5;
constexpr int kFingerCols = 9;
constexpr int kBorder = 6;
constexpr std::array<int, kBorder> kBorderCols = {0, 1, 2, 48, 49, 50};
inline int FingerOfColumn(int c) { return c >= 3 && c < 3 + kHandPoseDims ? (c - 3) / kFingerCols : -1; }

void ExpandPose(const PoseProblem& p, const double* x, double* pose) {
  std::memcpy(pose, x, sizeof(double) * 3);
  if (p.components == nullptr) {
    std::memcpy(pose + 3, x + 3, sizeof(double) * kHandPoseDims);
  } else {
    for (int d = 0; d < kHandPoseDims; ++d) {
      double v = p.mean != nullptr ? p.mean[d] : 0.0;
      for (int c = 0; c < p.local; ++c) v += p.components[c * kHandPoseDims + d] * x[3 + c];
      pose[3 + d] = v;
    }
  }
  std::memcpy(pose + 3 + kHandPoseDims, x + 3 + p.local, sizeof(double) * 3);
}

// The evaluation state of one solve: the model's Jacobian buffer and the normal equations at x.
class PoseLinearizer {
 public:
  explicit PoseLinearizer(const PoseProblem& p) : p_(p), P_(p.size()) {}

  bool Cost(const double* x, double* cost) const {
    double pose[kPoseParams], joints[kModelCoords];
    ExpandPose(p_, x, pose);
    p_.model->Evaluate(p_.betas, pose, joints, nullptr, nullptr);
    double total = 0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const double w = p_.weights[j];
      if (w <= 0) continue;
      const double scale = std::sqrt(w) * kMm;
      double s = 0;
      for (int a = 0; a < 3; ++a) {
        const double r = scale * (joints[j * 3 + a] - p_.observed[j * 3 + a]);
        s += r * r;
      }
      double rho[3];
      EvaluateRobustLoss(p_.loss, p_.loss_scale, s, rho);
      total += 0.5 * rho[0];
    }
    total += 0.5 * p_.prior_weight * PriorSquaredNorm(pose);
    *cost = total;
    return std::isfinite(total);
  }

  // Cost, gradient g = Jᵀf and H = JᵀJ (upper triangle) of the robustified residuals (Ceres' Corrector) at x.
  // `structured`: H has the block-arrow structure (no joint couples two fingers; full pose, not PCA).
  bool Linearize(const double* x, double* cost, Vec* g, Mat* H, bool* structured) {
    double pose[kPoseParams], joints[kModelCoords];
    ExpandPose(p_, x, pose);
    p_.model->Evaluate(p_.betas, pose, joints, d_pose_.data(), nullptr);
    const int P = P_, L = p_.local;
    H->setZero(P, P);
    g->setZero(P);
    *structured = p_.components == nullptr;
    double total = 0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const double w = p_.weights[j];
      if (w <= 0) continue;
      const double scale = std::sqrt(w) * kMm;
      double r[3], s = 0;
      for (int a = 0; a < 3; ++a) {
        r[a] = scale * (joints[j * 3 + a] - p_.observed[j * 3 + a]);
        s += r[a] * r[a];
      }
      // dr/dx (3 x n) over the n columns this joint depends on (θg, its ancestors' rotations and the
      // translation), found from the Jacobian's non-zeros. Without PCA x and the pose share columns.
      double J[3][kMaxParams];
      int cols[kMaxParams], n = 0, finger = -1;
      const double* src[3];
      for (int a = 0; a < 3; ++a) src[a] = d_pose_.data() + static_cast<size_t>(j * 3 + a) * kPoseParams;
      auto keep = [&](int c, double v0, double v1, double v2) {
        if (v0 == 0.0 && v1 == 0.0 && v2 == 0.0) return;
        J[0][n] = scale * v0;
        J[1][n] = scale * v1;
        J[2][n] = scale * v2;
        cols[n++] = c;
        const int f = FingerOfColumn(c);
        if (f >= 0 && finger >= 0 && f != finger) *structured = false;
        if (f >= 0) finger = f;
      };
      if (p_.components == nullptr) {
        for (int c = 0; c < kPoseParams; ++c) keep(c, src[0][c], src[1][c], src[2][c]);
      } else {
        for (int c = 0; c < 3; ++c) keep(c, src[0][c], src[1][c], src[2][c]);
        for (int c = 0; c < L; ++c) {
          const double* comp = p_.components + c * kHandPoseDims;
          double v[3] = {0, 0, 0};
          for (int a = 0; a < 3; ++a) {
            for (int d = 0; d < kHandPoseDims; ++d) v[a] += src[a][3 + d] * comp[d];
          }
          keep(3 + c, v[0], v[1], v[2]);
        }
        for (int c = 0; c < 3; ++c) {
          keep(3 + L + c, src[0][3 + kHandPoseDims + c], src[1][3 + kHandPoseDims + c], src[2][3 + kHandPoseDims + c]);
        }
      }
      double rho[3];
      EvaluateRobustLoss(p_.loss, p_.loss_scale, s, rho);
      total += 0.5 * rho[0];
      // Ceres' Corrector: J ← √ρ'·(J − α/s·r·rᵀJ), r ← √ρ'/(1 − α)·r; α = 0 where ρ'' ≤ 0 (every loss
      // offered here: there the correction is the IRLS weight √ρ').
      const double sqrt_rho1 = std::sqrt(rho[1]);
      double residual_scaling = sqrt_rho1, alpha_sq_norm = 0.0;
      if (s > 0.0 && rho[2] > 0.0) {
        const double D = 1.0 + 2.0 * s * rho[2] / rho[1];
        const double alpha = 1.0 - std::sqrt(D);
        residual_scaling = sqrt_rho1 / (1.0 - alpha);
        alpha_sq_norm = alpha / s;
      }
      double Jc[3][kMaxParams];
      for (int u = 0; u < n; ++u) {
        const double rtj = r[0] * J[0][u] + r[1] * J[1][u] + r[2] * J[2][u];
        for (int a = 0; a < 3; ++a) Jc[a][u] = sqrt_rho1 * (J[a][u] - alpha_sq_norm * r[a] * rtj);
      }
      double rc[3];
      for (int a = 0; a < 3; ++a) rc[a] = residual_scaling * r[a];
      for (int u = 0; u < n; ++u) {
        const double j0 = Jc[0][u], j1 = Jc[1][u], j2 = Jc[2][u];
        (*g)[cols[u]] += j0 * rc[0] + j1 * rc[1] + j2 * rc[2];
        double* column = H->data() + static_cast<size_t>(cols[u]) * P;  // upper triangle: rows ≤ cols[u]
        for (int v = 0; v <= u; ++v) column[cols[v]] += j0 * Jc[0][v] + j1 * Jc[1][v] + j2 * Jc[2][v];
      }
    }
    // The pose prior: residual √pw·(θl − target), 45 rows; its Jacobian is √pw·I (or √pw·Cᵀ with PCA).
    if (p_.prior_weight > 0) {
      const double pw = p_.prior_weight;
      total += 0.5 * pw * PriorSquaredNorm(pose);
      if (p_.components == nullptr) {
        for (int d = 0; d < kHandPoseDims; ++d) {
          (*H)(3 + d, 3 + d) += pw;
          (*g)[3 + d] += pw * (pose[3 + d] - p_.prior_target[d]);
        }
      } else {
        for (int c = 0; c < L; ++c) {
          const double* cc = p_.components + c * kHandPoseDims;
          double gc = 0;
          for (int d = 0; d < kHandPoseDims; ++d) gc += cc[d] * (pose[3 + d] - p_.prior_target[d]);
          (*g)[3 + c] += pw * gc;
          for (int e = 0; e <= c; ++e) {
            const double* ce = p_.components + e * kHandPoseDims;
            double h = 0;
            for (int d = 0; d < kHandPoseDims; ++d) h += cc[d] * ce[d];
            (*H)(3 + e, 3 + c) += pw * h;
          }
        }
      }
    }
    *cost = total;
    return std::isfinite(total) && g->allFinite() && H->allFinite();
  }

 private:
  double PriorSquaredNorm(const double* pose) const {
    if (p_.prior_weight <= 0) return 0.0;
    double s = 0;
    for (int d = 0; d < kHandPoseDims; ++d)
      s += (pose[3 + d] - p_.prior_target[d]) * (pose[3 + d] - p_.prior_target[d]);
    return s;
  }

  const PoseProblem& p_;
  const int P_;
  std::array<double, kModelCoords * kPoseParams> d_pose_{};
};

// Solves lhs·y = rhs for the symmetric positive definite lhs; false when it is not (numerically).
// Block-arrow lhs (`structured`): each finger's 9 x 9 block is eliminated onto the 6 x 6 border of θg and
// the translation (Schur complement), the same solution as the dense Cholesky factorisation.
bool SolveSpd(const Mat& lhs, const Vec& rhs, bool structured, Vec* y) {
  const int P = static_cast<int>(lhs.rows());
  y->resize(P);
  if (!structured || P != kPoseParams) {
    const Eigen::LLT<Mat> llt(lhs);
    if (llt.info() != Eigen::Success) return false;
    *y = llt.solve(rhs);
    return y->allFinite();
  }
  using M9 = Eigen::Matrix<double, kFingerCols, kFingerCols>;
  using M96 = Eigen::Matrix<double, kFingerCols, kBorder>;
  using M6 = Eigen::Matrix<double, kBorder, kBorder>;
  using V9 = Eigen::Matrix<double, kFingerCols, 1>;
  using V6 = Eigen::Matrix<double, kBorder, 1>;
  M6 S;
  V6 sb;
  for (int u = 0; u < kBorder; ++u) {
    sb[u] = rhs[kBorderCols[u]];
    for (int v = 0; v < kBorder; ++v) S(u, v) = lhs(kBorderCols[u], kBorderCols[v]);
  }
  std::array<Eigen::LLT<M9>, kFingers> factors;
  std::array<M96, kFingers> coupling;  // A_f⁻¹·C_f
  std::array<V9, kFingers> solved;     // A_f⁻¹·b_f
  for (int f = 0; f < kFingers; ++f) {
    const int c0 = 3 + f * kFingerCols;
    factors[f].compute(lhs.block<kFingerCols, kFingerCols>(c0, c0));
    if (factors[f].info() != Eigen::Success) return false;
    M96 C;
    for (int v = 0; v < kBorder; ++v) C.col(v) = lhs.block<kFingerCols, 1>(c0, kBorderCols[v]);
    coupling[f] = factors[f].solve(C);
    solved[f] = factors[f].solve(rhs.segment<kFingerCols>(c0));
    S.noalias() -= C.transpose().lazyProduct(coupling[f]);
    sb.noalias() -= C.transpose().lazyProduct(solved[f]);
  }
  const Eigen::LLT<M6> border(S);
  if (border.info() != Eigen::Success) return false;
  const V6 yb = border.solve(sb);
  for (int u = 0; u < kBorder; ++u) (*y)[kBorderCols[u]] = yb[u];
  for (int f = 0; f < kFingers; ++f) {
    y->segment<kFingerCols>(3 + f * kFingerCols) = solved[f] - coupling[f] * yb;
  }
  return y->allFinite();
}

}  // namespace

void EvaluateRobustLoss(RobustLoss loss, double a, double s, double rho[3]) {
  constexpr double kMin = std::numeric_limits<double>::min();
  const double b = a * a;
  switch (loss) {
    case RobustLoss::kCauchy: {
      const double c = 1.0 / b;
      const double sum = 1.0 + s * c;
      const double inv = 1.0 / sum;
      rho[0] = b * std::log(sum);
      rho[1] = std::max(kMin, inv);
      rho[2] = -c * (inv * inv);
      return;
    }
    case RobustLoss::kHuber:
      if (s > b) {
        const double r = std::sqrt(s);
        rho[0] = 2.0 * a * r - b;
        rho[1] = std::max(kMin, a / r);
        rho[2] = -rho[1] / (2.0 * s);
        return;
      }
      break;
    case RobustLoss::kNone:
      break;
  }
  rho[0] = s;
  rho[1] = 1.0;
  rho[2] = 0.0;
}

bool PoseCost(const PoseProblem& problem, const double* x, double* cost) {
  return PoseLinearizer(problem).Cost(x, cost);
}

// Ceres 2.1's TrustRegionMinimizer with the LevenbergMarquardtStrategy, step for step: Jacobi scaling of
// the columns fixed at the start (1/(1 + |J_c|)), LM diagonal diag(JᵀJ) clamped to [1e-6, 1e32] and
// reused after a rejected step, radius 1e4 updated as Nielsen (÷ max(1/3, 1 − (2ρ − 1)³) on success,
// ÷ 2, 4, 8 … on failure), the same order of termination tests, and ‖x‖ = −1 (no parameter test) until
// the first accepted step, as there.
PoseSolverSummary SolvePose(const PoseProblem& problem, const PoseSolverOptions& options, double* x_out) {
  PoseSolverSummary summary;
  const int P = problem.size();
  PoseLinearizer lin(problem);
  Vec x = Eigen::Map<const Vec>(x_out, P);
  Vec g, scaling, gs, diagonal, y, step, delta, candidate;
  Mat H, Hs, lhs;
  double cost = 0;
  bool structured = false;
  if (!lin.Linearize(x.data(), &cost, &g, &H, &structured)) {
    summary.reason = "evaluation failed at the start";
    return summary;
  }
  summary.initial_cost = summary.final_cost = summary.last_cost = cost;
  summary.dense_fallback = problem.components == nullptr && !structured;
  scaling.resize(P);
  for (int c = 0; c < P; ++c) scaling[c] = 1.0 / (1.0 + std::sqrt(H(c, c)));
  auto scale = [&] {  // the normal equations of the column-scaled Jacobian J·diag(scaling), full from H's upper
    Hs.resize(P, P);
    for (int c = 0; c < P; ++c) {
      for (int r = 0; r <= c; ++r) Hs(r, c) = Hs(c, r) = scaling[r] * H(r, c) * scaling[c];
    }
    gs = scaling.cwiseProduct(g);
  };
  scale();
  double gradient_max_norm = g.lpNorm<Eigen::Infinity>();
  double radius = kInitialRadius, decrease_factor = 2.0;
  bool reuse_diagonal = false;
  double x_norm = -1.0;
  int iteration = 0, invalid_steps = 0;
  bool step_successful = true;  // iteration 0 counts as a successful step
  auto finish = [&](PoseTermination t, std::string_view reason) {
    summary.termination = t;
    summary.reason = reason;
    summary.final_cost = cost;
    std::memcpy(x_out, x.data(), sizeof(double) * P);
    return summary;
  };
  while (true) {
    // FinalizeIterationAndCheckIfMinimizerCanContinue.
    ++summary.iterations;
    if (iteration >= options.max_iterations) return finish(PoseTermination::kNoConvergence, "iteration limit");
    if (step_successful && gradient_max_norm <= options.gradient_tolerance) {
      return finish(PoseTermination::kConvergence, "gradient tolerance");
    }
    if (radius <= kMinRadius) return finish(PoseTermination::kConvergence, "minimum trust region radius");
    ++iteration;
    step_successful = false;
    // ComputeTrustRegionStep: (JᵀJ + diag/radius)·y = Jᵀf in the scaled columns, step = −y.
    if (!reuse_diagonal) diagonal = Hs.diagonal().cwiseMax(kMinLmDiagonal).cwiseMin(kMaxLmDiagonal);
    reuse_diagonal = true;
    lhs = Hs;
    lhs.diagonal() += diagonal / radius;
    bool valid = SolveSpd(lhs, gs, structured, &y);
    double model_cost_change = 0;
    if (valid) {
      step = -y;
      // −(J·step)ᵀ(f + J·step/2) = −stepᵀJᵀf − ½ stepᵀJᵀJ step.
      model_cost_change = -(step.dot(gs) + 0.5 * step.dot(Hs * step));
      valid = model_cost_change > 0.0;
    }
    if (!valid) {
      if (++invalid_steps >= kMaxConsecutiveInvalidSteps) {
        return finish(PoseTermination::kFailure, "consecutive invalid steps");
      }
      radius /= decrease_factor;  // StepIsInvalid = StepRejected
      decrease_factor *= 2.0;
      summary.last_cost = cost;
      summary.last_cost_change = 0.0;
      continue;
    }
    invalid_steps = 0;
    delta = step.cwiseProduct(scaling);
    candidate = x + delta;
    double candidate_cost;
    if (!lin.Cost(candidate.data(), &candidate_cost)) candidate_cost = std::numeric_limits<double>::max();
    const double step_norm = (x - candidate).norm();
    if (step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance)) {
      return finish(PoseTermination::kConvergence, "parameter tolerance");
    }
    const double cost_change = cost - candidate_cost;
    if (std::abs(cost_change) <= options.function_tolerance * cost) {
      return finish(PoseTermination::kConvergence, "function tolerance");
    }
    const double relative_decrease = candidate_cost >= std::numeric_limits<double>::max()
                                         ? std::numeric_limits<double>::lowest()
                                         : cost_change / model_cost_change;
    summary.last_cost_change = cost_change;
    if (relative_decrease > kMinRelativeDecrease) {
      x = candidate;
      x_norm = x.norm();
      if (!lin.Linearize(x.data(), &cost, &g, &H, &structured)) {
        return finish(PoseTermination::kFailure, "evaluation failed");
      }
      scale();
      gradient_max_norm = g.lpNorm<Eigen::Infinity>();
      step_successful = true;
      radius = std::min(kMaxRadius, radius / std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * relative_decrease - 1.0, 3)));
      decrease_factor = 2.0;
      reuse_diagonal = false;
      summary.last_cost = cost;
    } else {
      radius /= decrease_factor;
      decrease_factor *= 2.0;
      summary.last_cost = candidate_cost;
    }
    summary.dense_fallback = summary.dense_fallback || (problem.components == nullptr && !structured);
  }
}

}  // namespace handrig
