// The temporal fit (fitting/temporal_fitter.h): pinned joints held, gaps filled and marked, one shape, and
// less error and jitter than the per-frame fit on noisy joints.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include <Eigen/Core>

#include "core/error.h"
#include "core/hand_model_standin.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "fitting/temporal_fitter.h"
#include "tests/fitting/synthetic_hands.h"

using namespace handrig;

namespace {

std::vector<double> TrueBetas() { return {0.8, -0.5, 0.4, 0.7, -0.3, 0.2, -0.6, 0.5, 0.1, -0.4}; }

// A sequence at 30 fps of the fitting tests' smooth motion (twice their speed).
std::vector<test::TruthFrame> Truth(const HandModel& model, int frames) {
  std::vector<test::TruthFrame> truth;
  for (int f = 0; f < frames; ++f) truth.push_back(test::MakeTruth(model, TrueBetas(), f / 15.0, 0.4));
  return truth;
}

double Distance(const double* a, const double* b) {
  return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
}

// RMS over frames and joints of the second difference of (fit − truth), mm: the jitter the fit adds.
double JitterMm(const std::vector<HandFrameFit>& fits, const std::vector<test::TruthFrame>& truth) {
  double s = 0;
  int k = 0;
  for (size_t f = 1; f + 1 < fits.size(); ++f) {
    for (int i = 0; i < kJointsPerHand * 3; i += 3) {
      double d2 = 0;
      for (int a = 0; a < 3; ++a) {
        const double e = (fits[f + 1].joints[i + a] - truth[f + 1].joints[i + a]) -
                         2 * (fits[f].joints[i + a] - truth[f].joints[i + a]) +
                         (fits[f - 1].joints[i + a] - truth[f - 1].joints[i + a]);
        d2 += e * e;
      }
      s += d2;
      ++k;
    }
  }
  return std::sqrt(s / k) * 1000.0;
}

TemporalFitOptions Temporal(int window) {
  TemporalFitOptions t;
  t.window = window;
  return t;
}

}  // namespace

TEST_CASE("temporal fit: on noisy joints less error and less jitter than the per-frame fit", "[fitting][temporal]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 120);
  std::mt19937 rng(11);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.005, 0.10, rng));  // 5 mm RMS noise
  FitOptions fit;
  const SequenceFit per = FitSequence(eval, obs, fit);
  const TemporalSequenceFit tem = FitSequenceTemporal(eval, obs, fit, Temporal(60));
  REQUIRE(tem.frames.size() == obs.size());
  CHECK(tem.windows == 4);  // 0, 28, 56 and the last one ending at frame 120
  double per_mpjpe = 0, tem_mpjpe = 0;
  int converged = 0;
  for (size_t f = 0; f < obs.size(); ++f) {
    REQUIRE(per.frames[f].converged);
    converged += tem.frames[f].converged;
    CHECK_FALSE(tem.frames[f].filled);
    CHECK(tem.state[f] == TemporalFrameState::kFitted);
    per_mpjpe += test::Mpjpe(per.frames[f].joints, truth[f].joints) * 1000 / obs.size();
    tem_mpjpe += test::Mpjpe(tem.frames[f].joints, truth[f].joints) * 1000 / obs.size();
  }
  const double per_jitter = JitterMm(per.frames, truth), tem_jitter = JitterMm(tem.frames, truth);
  WARN("5 mm noise, 120 frames: MPJPE per-frame " << per_mpjpe << " mm, temporal " << tem_mpjpe << " mm; jitter "
                                                   << per_jitter << " -> " << tem_jitter << " mm");
  CHECK(converged == static_cast<int>(obs.size()));
  CHECK(tem_mpjpe < 0.8 * per_mpjpe);
  CHECK(tem_jitter < 0.5 * per_jitter);
}

TEST_CASE("temporal fit: a gap of 10 frames without joints is filled near the truth and marked filled",
          "[fitting][temporal]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 90);
  std::mt19937 rng(5);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.002, 0.05, rng));
  for (int f = 30; f < 40; ++f) obs[f] = HandObservation{};  // 10 frames: the hand hidden in every view
  for (int f = 60; f < 64; ++f) {  // 4 frames with 3 joints left: too few to fit on their own
    for (int j = 3; j < kJointsPerHand; ++j) obs[f].weights[j] = 0;
  }
  // A frame whose joints belong elsewhere (a triangulation that took the other hand): 6 cm off.
  for (int j = 0; j < kJointsPerHand; ++j) obs[75].joints[j * 3 + 1] += 0.06;
  FitOptions fit;
  const SequenceFit per = FitSequence(eval, obs, fit);
  const TemporalSequenceFit tem = FitSequenceTemporal(eval, obs, fit, Temporal(60));
  double gap_mpjpe = 0, worst = 0;
  for (int f = 30; f < 40; ++f) {
    INFO("frame " << f << ": " << tem.frames[f].summary);
    CHECK_FALSE(per.frames[f].attempted);
    CHECK(tem.state[f] == TemporalFrameState::kFilled);
    CHECK(tem.frames[f].filled);
    CHECK(tem.frames[f].converged);
    CHECK(tem.frames[f].summary.rfind("temporal filled", 0) == 0);
    const double e = test::Mpjpe(tem.frames[f].joints, truth[f].joints) * 1000;
    gap_mpjpe += e / 10;
    worst = std::max(worst, e);
  }
  double short_mpjpe = 0;
  for (int f = 60; f < 64; ++f) {
    CHECK(tem.frames[f].filled);
    short_mpjpe += test::Mpjpe(tem.frames[f].joints, truth[f].joints) * 1000 / 4;
  }
  const double outlier_per = test::Mpjpe(per.frames[75].joints, truth[75].joints) * 1000;
  const double outlier_tem = test::Mpjpe(tem.frames[75].joints, truth[75].joints) * 1000;
  WARN("10-frame gap: MPJPE " << gap_mpjpe << " mm (worst frame " << worst << "), 4 frames of 3 joints "
                              << short_mpjpe << " mm; frame 6 cm off: per-frame " << outlier_per << " mm (converged "
                              << per.frames[75].converged << "), temporal " << outlier_tem << " mm");
  CHECK(gap_mpjpe < 5.0);
  CHECK(worst < 8.0);
  CHECK(short_mpjpe < 4.0);
  // The displaced frame is rejected by the first solve and filled by the second.
  CHECK(tem.rejected >= 1);
  CHECK(tem.frames[75].filled);
  CHECK(tem.frames[75].converged);
  CHECK(outlier_tem < 4.0);
  CHECK(outlier_per > 40.0);
  for (int f = 0; f < 90; ++f) {
    if ((f >= 30 && f < 40) || (f >= 60 && f < 64) || f == 75) continue;
    INFO("frame " << f << ": " << tem.frames[f].summary);
    CHECK_FALSE(tem.frames[f].filled);
    CHECK(tem.frames[f].converged);
  }
}

TEST_CASE("temporal fit: gaps longer than max_fill_frames or open at an end stay unfitted", "[fitting][temporal]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 100);
  std::mt19937 rng(9);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.002, 0.0, rng));
  for (int f = 0; f < 5; ++f) obs[f] = HandObservation{};    // open at the start
  for (int f = 40; f < 52; ++f) obs[f] = HandObservation{};  // 12 frames
  FitOptions fit;
  TemporalFitOptions t = Temporal(40);
  t.max_fill_frames = 10;
  const TemporalSequenceFit tem = FitSequenceTemporal(eval, obs, fit, t);
  for (int f = 0; f < 5; ++f) {
    CHECK(tem.state[f] == TemporalFrameState::kNone);
    CHECK_FALSE(tem.frames[f].attempted);
  }
  for (int f = 40; f < 52; ++f) {
    CHECK(tem.state[f] == TemporalFrameState::kNone);
    CHECK_FALSE(tem.frames[f].attempted);
  }
  CHECK(tem.filled == 0);
  CHECK(tem.fitted == 100 - 17);
  t.max_fill_frames = 12;
  const TemporalSequenceFit longer = FitSequenceTemporal(eval, obs, fit, t);
  CHECK(longer.filled == 12);
  for (int f = 40; f < 52; ++f) CHECK(longer.frames[f].filled);
}

TEST_CASE("temporal fit: pinned joints are held within 1 mm while the other joints are noisy", "[fitting][temporal]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 40);
  std::mt19937 rng(3);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.004, 0.0, rng));
  // In three frames an annotator placed the four finger tips; the placements disagree with the truth by
  // 3 mm (perpendicular to the distal bone, where the finger can follow) and, in frame 20, a tip's detection
  // was 15 mm off: the pin corrects it.
  const std::array<int, 4> tips = {Index(Joint::kIndexTip), Index(Joint::kMiddleTip), Index(Joint::kRingTip),
                                   Index(Joint::kPinkyTip)};
  std::vector<std::pair<int, int>> pins;
  for (int f : {10, 20, 30}) {
    for (int tip : tips) {
      const double* p = &truth[f].joints[tip * 3];
      const double* q = &truth[f].joints[kJointParent[tip] * 3];
      Eigen::Vector3d bone(p[0] - q[0], p[1] - q[1], p[2] - q[2]);
      Eigen::Vector3d r(normal(rng), normal(rng), normal(rng));
      r -= r.dot(bone.normalized()) * bone.normalized();
      r = 0.003 * r.normalized();
      for (int a = 0; a < 3; ++a) obs[f].joints[tip * 3 + a] = p[a] + r[a];
      obs[f].pinned[tip] = 1;
      pins.emplace_back(f, tip);
    }
  }
  HandObservation before = obs[20];
  before.joints[tips[1] * 3 + 2] += 0.015;
  before.pinned.fill(0);
  FitOptions fit;
  const TemporalSequenceFit tem = FitSequenceTemporal(eval, obs, fit, Temporal(40));
  double worst = 0;
  for (auto [f, tip] : pins) {
    REQUIRE(tem.frames[f].converged);
    worst = std::max(worst, Distance(&tem.frames[f].joints[tip * 3], &obs[f].joints[tip * 3]));
  }
  // Without the pins the same placements are only joints among others: the fit leaves them further away.
  std::vector<HandObservation> unpinned = obs;
  for (auto& o : unpinned) o.pinned.fill(0);
  unpinned[20] = before;
  const TemporalSequenceFit free = FitSequenceTemporal(eval, unpinned, fit, Temporal(40));
  double free_worst = 0;
  for (auto [f, tip] : pins) free_worst = std::max(free_worst, Distance(&free.frames[f].joints[tip * 3], &obs[f].joints[tip * 3]));
  WARN("pinned tips: worst distance to the pin " << worst * 1000 << " mm; the same points unpinned (one 15 mm off): "
                                                 << free_worst * 1000 << " mm");
  CHECK(worst < 0.001);
  CHECK(free_worst > 0.003);
  CHECK(tem.frames[20].summary.find("4 pinned") != std::string::npos);
}

TEST_CASE("temporal fit: one shape for the sequence, bone lengths equal in every frame and near the truth",
          "[fitting][temporal]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 80);
  std::mt19937 rng(13);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.003, 0.1, rng));
  for (int f = 50; f < 58; ++f) obs[f] = HandObservation{};
  FitOptions fit;
  fit.shape = "refine";
  const TemporalSequenceFit tem = FitSequenceTemporal(eval, obs, fit, Temporal(50));
  REQUIRE(tem.shape.betas.size() == 10);
  CHECK(tem.shape.method.find("temporal refine") != std::string::npos);
  const auto bones = Bones();
  double worst_spread = 0, worst_truth = 0;
  for (const auto& bone : bones) {
    double lo = 1e9, hi = -1e9;
    for (size_t f = 0; f < obs.size(); ++f) {
      REQUIRE(tem.frames[f].converged);
      const double len = Distance(&tem.frames[f].joints[bone.parent * 3], &tem.frames[f].joints[bone.child * 3]);
      lo = std::min(lo, len);
      hi = std::max(hi, len);
      worst_truth = std::max(worst_truth, std::abs(len - Distance(&truth[f].joints[bone.parent * 3],
                                                                    &truth[f].joints[bone.child * 3])));
    }
    worst_spread = std::max(worst_spread, hi - lo);
  }
  WARN("one shape: bone length spread over frames " << worst_spread * 1000 << " mm, worst bone vs truth "
                                                    << worst_truth * 1000 << " mm");
  CHECK(worst_spread < 1e-9);
  CHECK(worst_truth < 0.001);
}

TEST_CASE("temporal fit: a window fitted on its own, without starting fits, and its options checked",
          "[fitting][temporal][options]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto truth = Truth(model, 30);
  std::mt19937 rng(17);
  std::vector<HandObservation> obs;
  for (const auto& t : truth) obs.push_back(test::Observe(t, 0.002, 0.0, rng));
  for (int f = 12; f < 18; ++f) obs[f] = HandObservation{};
  FitOptions fit;
  const std::vector<double> betas(10, 0.0);
  const TemporalWindowFit w = FitWindow(eval, TrueBetas(), obs, nullptr, fit, Temporal(30));
  REQUIRE(w.frames.size() == 30);
  CHECK(w.solver_converged);
  for (int f = 0; f < 30; ++f) {
    const bool gap = f >= 12 && f < 18;
    CHECK(w.state[f] == (gap ? TemporalFrameState::kFilled : TemporalFrameState::kFitted));
    CHECK(w.frames[f].converged);
    CHECK(test::Mpjpe(w.frames[f].joints, truth[f].joints) < (gap ? 0.004 : 0.002));
    CHECK(std::isfinite(w.frames[f].residual_mm) == !gap);
  }
  TemporalFitOptions bad = Temporal(20);
  CHECK_THROWS_AS(bad.Check(fit), InputError);  // 20 frames cannot hold a 30-frame gap and its neighbours
  bad.max_fill_frames = 10;
  CHECK_NOTHROW(bad.Check(fit));
  bad.acceleration = -1;
  CHECK_THROWS_AS(bad.Check(fit), InputError);
  FitOptions pca = fit;
  pca.pca = 6;
  CHECK_THROWS_AS(Temporal(60).Check(pca), InputError);
  CHECK_NOTHROW(Temporal(0).Check(pca));  // off: nothing to check against
}
