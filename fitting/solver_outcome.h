// The Ceres settings and what counts as a converged solve, for the hand fits (the per-frame and the temporal fit
// alike).
#pragma once

#include <ceres/ceres.h>

#include <cmath>

namespace handrig {

// One silent, single-threaded solve (the fits run many in parallel) with `linear_solver` and the iteration limit
// and tolerances of `options` (FitOptions, TemporalFitOptions: max_iterations, function_, parameter_ and
// gradient_tolerance).
template <class Options>
ceres::Solver::Options SolverOptions(const Options& options, ceres::LinearSolverType linear_solver) {
  ceres::Solver::Options so;
  so.linear_solver_type = linear_solver;
  so.max_num_iterations = options.max_iterations;
  so.function_tolerance = options.function_tolerance;
  so.parameter_tolerance = options.parameter_tolerance;
  so.gradient_tolerance = options.gradient_tolerance;
  so.num_threads = 1;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  return so;
}

// Ceres' CONVERGENCE, or a run stopped by the iteration limit while its cost no longer moves (relative change
// < 1e-5 in the last step): converged in all but name, a slow crawl along the poorly observed twist directions.
inline bool SolveConverged(const ceres::Solver::Summary& summary) {
  if (summary.termination_type == ceres::CONVERGENCE) return true;
  if (summary.termination_type != ceres::NO_CONVERGENCE || summary.iterations.empty()) return false;
  const auto& last = summary.iterations.back();
  return last.cost > 0 && std::abs(last.cost_change) / last.cost < 1e-5;
}

}  // namespace handrig
