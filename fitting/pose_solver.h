// The per-frame pose solver of the fitter (docs/fitting.md, "Solver"): Levenberg-Marquardt on the
// robust joint objective, the same algorithm as ceres::Solve with DENSE_NORMAL_CHOLESKY (Ceres 2.1's
// trust-region loop, LM strategy, Jacobi scaling, loss corrector and termination tests), but with the
// normal equations built from the kinematic tree's sparsity, the pose prior on the diagonal, and no
// per-solve setup or heap allocation.
#pragma once

#include <array>
#include <string_view>

#include "fitting/hand_evaluator.h"

namespace handrig {

enum class RobustLoss { kNone, kCauchy, kHuber };

// Ceres' loss functions (CauchyLoss, HuberLoss with scale a): rho = {ρ(s), ρ'(s), ρ''(s)} at squared norm s.
void EvaluateRobustLoss(RobustLoss loss, double a, double s, double rho[3]);

// One frame's problem. Parameters x = [θg (3), local (45 hand-pose values, or k PCA coefficients),
// translation (3)]; cost = ½ Σ_j ρ(w_j·|1000·(J_j(x) − J_obs,j)|²) + ½·prior_weight·|θl(x) − prior_target|²,
// as the Ceres problem of the fitter (joint errors in mm, Ceres' ½ included).
struct PoseProblem {
  const HandEvaluator* model = nullptr;
  const double* betas = nullptr;       // model->num_betas() values
  const double* observed = nullptr;    // 21 joints, Mediapipe order, metres
  const double* weights = nullptr;     // 21; 0 = missing (no residual)
  int local = kHandPoseDims;           // 45, or k PCA coefficients
  const double* components = nullptr;  // k x 45 (row-major) when PCA, else null
  const double* mean = nullptr;        // 45 values, or null (zero) when PCA
  RobustLoss loss = RobustLoss::kCauchy;
  double loss_scale = 5.0;               // mm
  double prior_weight = 0.0;             // λ + temporal weight; 0: no prior term
  const double* prior_target = nullptr;  // 45 values (required when prior_weight > 0)
  int size() const { return 6 + local; }
};

struct PoseSolverOptions {
  int max_iterations = 50;
  double function_tolerance = 1e-7;
  double parameter_tolerance = 1e-9;
  double gradient_tolerance = 1e-10;
};

enum class PoseTermination { kConvergence, kNoConvergence, kFailure };

struct PoseSolverSummary {
  PoseTermination termination = PoseTermination::kFailure;
  std::string_view reason;  // which test ended the solve ("function tolerance", "iteration limit", ...)
  // As Ceres' num_successful_steps + num_unsuccessful_steps: the starting point counts as one step.
  int iterations = 0;
  double initial_cost = 0, final_cost = 0;  // final_cost: the cost at the returned parameters
  // The last recorded iteration's cost and cost change (as Ceres' summary.iterations.back()).
  double last_cost = 0, last_cost_change = 0;
  bool dense_fallback = false;  // the Jacobian did not have the kinematic tree's block structure
};

// Minimises the problem from x (problem.size() values), overwriting x with the solution (the last
// accepted point). Thread-safe; allocates nothing on the heap when the evaluator does not.
PoseSolverSummary SolvePose(const PoseProblem& problem, const PoseSolverOptions& options, double* x);

// The problem's cost at x (as above), and false when it is not finite.
bool PoseCost(const PoseProblem& problem, const double* x, double* cost);

}  // namespace handrig
