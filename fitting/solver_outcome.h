// What counts as a converged Ceres solve for the hand fits (the per-frame and the temporal fit alike).
#pragma once

#include <ceres/ceres.h>

#include <cmath>

namespace handrig {

// Ceres' CONVERGENCE, or a run stopped by the iteration limit while its cost no longer moves (relative change
// < 1e-5 in the last step): converged in all but name, a slow crawl along the poorly observed twist directions.
inline bool SolveConverged(const ceres::Solver::Summary& summary) {
  if (summary.termination_type == ceres::CONVERGENCE) return true;
  if (summary.termination_type != ceres::NO_CONVERGENCE || summary.iterations.empty()) return false;
  const auto& last = summary.iterations.back();
  return last.cost > 0 && std::abs(last.cost_change) / last.cost < 1e-5;
}

}  // namespace handrig
