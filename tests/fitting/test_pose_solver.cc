#include <catch2/catch.hpp>
#include <cmath>
#include <random>

#include "core/hand_model_standin.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "fitting/pose_solver.h"
#include "tests/fitting/synthetic_hands.h"

using namespace handrig;

namespace {

std::vector<double> TrueBetas() { return {1.2, -0.8, 0.5, 0.9, -0.4, 0.3, -1.0, 0.6, 0.2, -0.5}; }

struct Agreement {
  double pose = 0, joints = 0, cost = 0;
  int compared = 0, same_iterations = 0, converged_a = 0, converged_b = 0;
};

Agreement Compare(const SequenceFit& a, const SequenceFit& b) {
  Agreement out;
  for (size_t f = 0; f < a.frames.size(); ++f) {
    out.converged_a += a.frames[f].converged;
    out.converged_b += b.frames[f].converged;
    if (!a.frames[f].converged || !b.frames[f].converged) continue;
    ++out.compared;
    out.same_iterations += a.frames[f].iterations == b.frames[f].iterations;
    for (int k = 0; k < kPoseParams; ++k)
      out.pose = std::max(out.pose, std::abs(a.frames[f].pose[k] - b.frames[f].pose[k]));
    for (int i = 0; i < 63; ++i)
      out.joints = std::max(out.joints, std::abs(a.frames[f].joints[i] - b.frames[f].joints[i]));
    out.cost = std::max(
        out.cost, std::abs(a.frames[f].final_cost - b.frames[f].final_cost) / std::max(1e-12, b.frames[f].final_cost));
  }
  return out;
}

// The compressed model with the index fingertip also moved by the middle finger's first joint: a Jacobian
// without the kinematic tree's finger-block structure, which the solver must notice (dense fallback).
class CoupledEvaluator : public HandEvaluator {
 public:
  explicit CoupledEvaluator(const HandModel& model) : inner_(model) { SetRelaxedPose(model); }
  int num_betas() const override { return inner_.num_betas(); }
  Hand hand() const override { return inner_.hand(); }
  void Evaluate(const double* betas, const double* pose, double* joints, double* d_pose,
                double* d_betas) const override {
    inner_.Evaluate(betas, pose, joints, d_pose, d_betas);
    const int row = Index(Joint::kIndexTip) * 3 + 1;
    const int column = 3 + 3 * 3;  // MANO joint 4 (middle1), first component
    joints[row] += kCoupling * pose[column];
    if (d_pose != nullptr) d_pose[row * kPoseParams + column] += kCoupling;
  }
  void Rest(const double* betas, double* rest, double* d_betas) const override { inner_.Rest(betas, rest, d_betas); }

 private:
  static constexpr double kCoupling = 0.01;  // metres per radian
  CompressedEvaluator inner_;
};

}  // namespace

// (No Ceres header here: glog's CHECK would replace Catch's. The costs are compared with Ceres' own through
// the fits' initial costs below.)
TEST_CASE("the robust losses are Cauchy and Huber with consistent derivatives", "[fitting][pose_solver]") {
  const double a = 5.0, b = 25.0;
  for (double s : {0.3, 24.9, 25.1, 400.0, 1e6}) {
    double rho[3], hi[3], lo[3];
    const double h = 1e-6 * s;
    EvaluateRobustLoss(RobustLoss::kCauchy, a, s, rho);
    CHECK(rho[0] == Approx(b * std::log1p(s / b)).epsilon(1e-12));
    CHECK(rho[1] == Approx(1.0 / (1.0 + s / b)).epsilon(1e-14));
    EvaluateRobustLoss(RobustLoss::kCauchy, a, s + h, hi);
    EvaluateRobustLoss(RobustLoss::kCauchy, a, s - h, lo);
    CHECK((hi[0] - lo[0]) / (2 * h) == Approx(rho[1]).epsilon(1e-6));
    CHECK((hi[1] - lo[1]) / (2 * h) == Approx(rho[2]).epsilon(1e-5));
    EvaluateRobustLoss(RobustLoss::kHuber, a, s, rho);
    CHECK(rho[0] == Approx(s <= b ? s : 2 * a * std::sqrt(s) - b).epsilon(1e-14));
    EvaluateRobustLoss(RobustLoss::kHuber, a, s + h, hi);
    EvaluateRobustLoss(RobustLoss::kHuber, a, s - h, lo);
    CHECK((hi[0] - lo[0]) / (2 * h) == Approx(rho[1]).epsilon(1e-6));
    CHECK(rho[2] <= 0.0);
    EvaluateRobustLoss(RobustLoss::kNone, a, s, rho);
    CHECK(rho[0] == s);
    CHECK(rho[1] == 1.0);
    CHECK(rho[2] == 0.0);
  }
  double rho[3];
  EvaluateRobustLoss(RobustLoss::kHuber, a, b, rho);  // continuous at the threshold
  CHECK(rho[0] == Approx(2 * a * std::sqrt(b) - b));
}

TEST_CASE("the LM solver and ceres::Solve reach the same fits of a sequence with the default options",
          "[fitting][pose_solver]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(21);
  std::vector<HandObservation> obs;
  for (int f = 0; f < 60; ++f) {
    obs.push_back(test::Observe(test::MakeTruth(model, betas, f / 30.0 * 2.0, 0.3), 0.002, 0.1, rng));
  }
  // Frame 20: a 3 cm outlier on a fingertip (in the Cauchy tail); frame 40: most of one finger missing.
  obs[20].joints[Index(Joint::kMiddleTip) * 3 + 1] += 0.03;
  for (Joint j : {Joint::kRingPip, Joint::kRingDip, Joint::kRingTip}) obs[40].weights[Index(j)] = 0.0;
  for (const std::string loss : {"cauchy", "huber", "none"}) {
    FitOptions options;
    options.loss = loss;
    options.chunk_frames = 30;  // two chunks: cold and warm starts
    options.threads = 1;
    options.solver = "lm";
    const SequenceFit lm = FitSequence(eval, obs, options);
    options.solver = "ceres";
    const SequenceFit ref = FitSequence(eval, obs, options);
    const Agreement d = Compare(lm, ref);
    INFO(loss << ": pose " << d.pose << " joints " << d.joints << " relative cost " << d.cost << ", same iterations on "
              << d.same_iterations << " of " << d.compared << "; frame 0: " << lm.frames[0].summary << " | "
              << ref.frames[0].summary);
    CHECK(d.converged_a == d.converged_b);
    CHECK(d.compared >= 58);
    CHECK(d.pose < 1e-6);
    CHECK(d.joints < 1e-6);
    CHECK(d.cost < 1e-6);
    // The same algorithm step for step: the same number of iterations (rounding may differ in a rare step).
    CHECK(d.same_iterations >= d.compared - 2);
    // The same objective as Ceres' (its loss functions, its ½): the same cost at the same starting points.
    for (int f : {0, 30}) CHECK(lm.frames[f].initial_cost == Approx(ref.frames[f].initial_cost).epsilon(1e-12));
  }
}

TEST_CASE("the LM solver agrees with ceres::Solve through the full mesh and with pose PCA", "[fitting][pose_solver]") {
  HandModel model = MakeStandinModel(Hand::kRight);
  const auto betas = TrueBetas();
  std::mt19937 rng(22);
  SECTION("full mesh") {
    const MeshEvaluator mesh(MakeStandinMesh(Hand::kRight));
    std::vector<HandObservation> obs;
    for (int f = 0; f < 4; ++f)
      obs.push_back(test::Observe(test::MakeTruth(model, betas, f * 0.1, 0.5), 0.002, 0.1, rng));
    FitOptions options;
    options.threads = 1;
    const SequenceFit lm = FitSequence(mesh, obs, options);
    options.solver = "ceres";
    const SequenceFit ref = FitSequence(mesh, obs, options);
    const Agreement d = Compare(lm, ref);
    INFO("pose " << d.pose << " joints " << d.joints);
    CHECK(d.compared == 4);
    CHECK(d.pose < 1e-6);
    CHECK(d.joints < 1e-6);
  }
  SECTION("pose PCA (dense normal equations)") {
    model.num_pca = 12;
    model.hands_mean.assign(45, 0.0);
    model.hands_components.assign(12 * 45, 0.0);
    std::normal_distribution<double> n(0.0, 0.3);
    for (double& c : model.hands_components) c = n(rng);
    for (int d = 0; d < 45; ++d) model.hands_mean[d] = 0.05 * std::sin(d);
    const CompressedEvaluator eval(model);
    std::vector<HandObservation> obs;
    for (int f = 0; f < 10; ++f)
      obs.push_back(test::Observe(test::MakeTruth(model, betas, f * 0.05, 0.2), 0.002, 0.0, rng));
    FitOptions options;
    options.threads = 1;
    options.pca = 12;
    options.max_residual_mm = 1e3;  // random components do not span the motion: compare whatever the fit is
    const SequenceFit lm = FitSequence(eval, obs, options);
    options.solver = "ceres";
    const SequenceFit ref = FitSequence(eval, obs, options);
    const Agreement d = Compare(lm, ref);
    INFO("pose " << d.pose << " joints " << d.joints << " compared " << d.compared);
    CHECK(d.compared >= 8);
    CHECK(d.pose < 1e-6);
    CHECK(d.joints < 1e-6);
    for (size_t f = 0; f < obs.size(); ++f) {
      if (!lm.frames[f].converged || !ref.frames[f].converged) continue;
      for (int c = 0; c < 12; ++c) CHECK(lm.frames[f].pca[c] == Approx(ref.frames[f].pca[c]).margin(1e-6));
    }
  }
}

TEST_CASE("a Jacobian that couples two fingers is solved densely, with the same answer as ceres::Solve",
          "[fitting][pose_solver]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CoupledEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(24);
  std::vector<HandObservation> obs;
  for (int f = 0; f < 8; ++f)
    obs.push_back(test::Observe(test::MakeTruth(model, betas, f * 0.1, 0.4), 0.002, 0.0, rng));
  FitOptions options;
  options.threads = 1;
  const SequenceFit lm = FitSequence(eval, obs, options);
  options.solver = "ceres";
  const SequenceFit ref = FitSequence(eval, obs, options);
  const Agreement d = Compare(lm, ref);
  INFO("pose " << d.pose << " joints " << d.joints << " compared " << d.compared);
  CHECK(d.compared == 8);
  CHECK(d.pose < 1e-6);
  CHECK(d.joints < 1e-6);

  std::array<double, kHandPoseDims> target{};
  PoseProblem problem;
  problem.model = &eval;
  problem.betas = betas.data();
  problem.observed = obs[0].joints.data();
  problem.weights = obs[0].weights.data();
  problem.prior_weight = 1.0;
  problem.prior_target = target.data();
  std::array<double, kPoseParams> x = lm.frames[0].pose;
  const PoseSolverSummary summary = SolvePose(problem, PoseSolverOptions(), x.data());
  CHECK(summary.dense_fallback);
  CHECK(summary.termination == PoseTermination::kConvergence);
}

TEST_CASE("the LM solver reports its termination and flags what it cannot solve", "[fitting][pose_solver]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(23);
  const auto truth = test::MakeTruth(model, betas, 0.7, 0.1);
  const HandObservation obs = test::Observe(truth, 0.001, 0.0, rng);
  std::array<double, kHandPoseDims> target{};
  PoseProblem problem;
  problem.model = &eval;
  problem.betas = betas.data();
  problem.observed = obs.joints.data();
  problem.weights = obs.weights.data();
  problem.prior_weight = 1.0;
  problem.prior_target = target.data();
  std::array<double, kPoseParams> start{};
  REQUIRE(AlignPalm(eval, betas, obs, &start));
  PoseSolverOptions options;
  auto x = start;
  const PoseSolverSummary ok = SolvePose(problem, options, x.data());
  INFO(ok.reason);
  CHECK(ok.termination == PoseTermination::kConvergence);
  CHECK_FALSE(ok.dense_fallback);
  CHECK(ok.final_cost < ok.initial_cost);
  double cost = 0;
  REQUIRE(PoseCost(problem, x.data(), &cost));
  CHECK(cost == Approx(ok.final_cost).epsilon(1e-12));
  std::array<double, 63> fitted;
  eval.Evaluate(betas.data(), x.data(), fitted.data(), nullptr, nullptr);
  CHECK(test::Mpjpe(fitted, truth.joints) < 0.0015);

  options.max_iterations = 2;
  x = start;
  const PoseSolverSummary limited = SolvePose(problem, options, x.data());
  CHECK(limited.termination == PoseTermination::kNoConvergence);
  CHECK(limited.reason == "iteration limit");
  CHECK(limited.iterations == 3);  // the start and two steps, counted as Ceres does

  // A NaN observation on a weighted joint cannot be evaluated: a failure, the start left as it was.
  HandObservation broken = obs;
  broken.joints[5] = std::nan("");
  problem.observed = broken.joints.data();
  x = start;
  const PoseSolverSummary failed = SolvePose(problem, PoseSolverOptions(), x.data());
  CHECK(failed.termination == PoseTermination::kFailure);
  CHECK(x == start);
}
