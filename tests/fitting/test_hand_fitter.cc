#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include "core/error.h"
#include "core/hand_model_standin.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "tests/fitting/synthetic_hands.h"

using namespace handrig;

namespace {

std::vector<double> TrueBetas() { return {1.2, -0.8, 0.5, 0.9, -0.4, 0.3, -1.0, 0.6, 0.2, -0.5}; }

}  // namespace

TEST_CASE("the analytic Jacobian of the compressed model matches the full mesh's Jets and finite differences",
          "[fitting][evaluator]") {
  const CompressedEvaluator fast(MakeStandinModel(Hand::kRight));
  const MeshEvaluator full(MakeStandinMesh(Hand::kRight));
  const auto betas = TrueBetas();
  for (double t : {0.0, 1.3, 4.0}) {
    auto pose = test::SmoothPose(fast.model(), t, 0.3);
    if (t == 0.0) std::fill(pose.begin() + 3, pose.begin() + 48, 0.0);  // the zero-angle branch
    std::array<double, 63> j1, j2, jp, jm;
    std::vector<double> d1(63 * kPoseParams), d2(63 * kPoseParams), b1(63 * 10), b2(63 * 10);
    fast.Evaluate(betas.data(), pose.data(), j1.data(), d1.data(), b1.data());
    full.Evaluate(betas.data(), pose.data(), j2.data(), d2.data(), b2.data());
    double worst_value = 0, worst_mesh = 0, worst_fd = 0, worst_beta = 0;
    for (int i = 0; i < 63; ++i) worst_value = std::max(worst_value, std::abs(j1[i] - j2[i]));
    for (size_t i = 0; i < d1.size(); ++i) worst_mesh = std::max(worst_mesh, std::abs(d1[i] - d2[i]));
    for (size_t i = 0; i < b1.size(); ++i) worst_beta = std::max(worst_beta, std::abs(b1[i] - b2[i]));
    for (int k = 0; k < kPoseParams; ++k) {
      auto p = pose, m = pose;
      p[k] += 1e-6;
      m[k] -= 1e-6;
      fast.Evaluate(betas.data(), p.data(), jp.data(), nullptr, nullptr);
      fast.Evaluate(betas.data(), m.data(), jm.data(), nullptr, nullptr);
      for (int i = 0; i < 63; ++i) worst_fd = std::max(worst_fd, std::abs((jp[i] - jm[i]) / 2e-6 - d1[i * kPoseParams + k]));
    }
    INFO("t=" << t << " value " << worst_value << " mesh " << worst_mesh << " fd " << worst_fd << " beta " << worst_beta);
    CHECK(worst_value < 1e-12);
    CHECK(worst_mesh < 1e-12);
    CHECK(worst_beta < 1e-12);
    CHECK(worst_fd < 1e-7);
  }
}

TEST_CASE("joints with 2 mm noise and 10% missing fit within the noise and recover bone lengths",
          "[fitting][accuracy]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(7);
  std::vector<test::TruthFrame> truth;
  std::vector<HandObservation> obs;
  for (int f = 0; f < 120; ++f) {
    truth.push_back(test::MakeTruth(model, betas, f / 30.0 * 2.0, 0.0));
    obs.push_back(test::Observe(truth.back(), 0.002, 0.10, rng));
  }
  FitOptions options;
  options.chunk_frames = 60;
  const SequenceFit fit = FitSequence(eval, obs, options);
  REQUIRE(fit.frames.size() == obs.size());
  double mpjpe = 0, noise = 0;
  int converged = 0;
  for (size_t f = 0; f < obs.size(); ++f) {
    converged += fit.frames[f].converged;
    mpjpe += test::Mpjpe(fit.frames[f].joints, truth[f].joints);
    for (int j = 0; j < kJointsPerHand; ++j) {
      if (obs[f].weights[j] == 0) continue;
      double d = 0;
      for (int a = 0; a < 3; ++a) d += std::pow(obs[f].joints[j * 3 + a] - truth[f].joints[j * 3 + a], 2);
      noise += std::sqrt(d) / obs[f].usable();
    }
  }
  mpjpe /= obs.size();
  noise /= obs.size();
  INFO("fitted MPJPE " << mpjpe * 1000 << " mm vs truth; observation error " << noise * 1000 << " mm; bone rms "
                       << fit.shape.bone_rms_mm);
  CHECK(converged == static_cast<int>(obs.size()));
  CHECK(mpjpe < 0.002);
  CHECK(mpjpe < noise);
  const auto true_bones = BoneLengths(model, betas.data());
  const auto fitted_bones = BoneLengths(model, fit.shape.betas.data());
  double worst = 0;
  for (size_t b = 0; b < true_bones.size(); ++b) worst = std::max(worst, std::abs(true_bones[b] - fitted_bones[b]));
  INFO("worst bone length error " << worst * 1000 << " mm");
  CHECK(worst < 0.001);
}

TEST_CASE("the compressed and full-mesh fitters give the same answer", "[fitting][reference]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator fast(model);
  const MeshEvaluator full(MakeStandinMesh(Hand::kRight));
  const auto betas = TrueBetas();
  std::mt19937 rng(8);
  std::vector<HandObservation> obs;
  for (int f = 0; f < 6; ++f) obs.push_back(test::Observe(test::MakeTruth(model, betas, f * 0.1, 0.5), 0.002, 0.1, rng));
  FitOptions options;
  options.function_tolerance = 1e-14;
  options.parameter_tolerance = 1e-14;
  options.gradient_tolerance = 1e-16;
  options.max_iterations = 200;
  options.min_shape_frames = 2;
  const SequenceFit a = FitSequence(fast, obs, options);
  const SequenceFit b = FitSequence(full, obs, options);
  double worst_beta = 0, worst_pose = 0, worst_joint = 0;
  for (int k = 0; k < 10; ++k) worst_beta = std::max(worst_beta, std::abs(a.shape.betas[k] - b.shape.betas[k]));
  for (size_t f = 0; f < obs.size(); ++f) {
    REQUIRE(a.frames[f].attempted);
    for (int k = 0; k < kPoseParams; ++k) worst_pose = std::max(worst_pose, std::abs(a.frames[f].pose[k] - b.frames[f].pose[k]));
    for (int i = 0; i < 63; ++i) worst_joint = std::max(worst_joint, std::abs(a.frames[f].joints[i] - b.frames[f].joints[i]));
  }
  INFO("beta " << worst_beta << " pose " << worst_pose << " joints " << worst_joint);
  CHECK(worst_beta < 1e-6);
  CHECK(worst_pose < 1e-6);
  CHECK(worst_joint < 1e-6);
}

TEST_CASE("a left hand and a right hand of the same pose mirrored give mirrored parameters", "[fitting][mirror]") {
  const HandModel right = MakeStandinModel(Hand::kRight);
  const HandModel left = MakeStandinModel(Hand::kLeft);
  const CompressedEvaluator er(right), el(left);
  const auto betas = TrueBetas();
  std::mt19937 rng(9);
  std::vector<HandObservation> obs_r, obs_l;
  for (int f = 0; f < 20; ++f) {
    obs_r.push_back(test::Observe(test::MakeTruth(right, betas, f * 0.07, 1.0), 0.002, 0.1, rng));
    HandObservation m = obs_r.back();
    for (int j = 0; j < kJointsPerHand; ++j) m.joints[j * 3] = -m.joints[j * 3];
    obs_l.push_back(m);
  }
  FitOptions options;
  const SequenceFit fr = FitSequence(er, obs_r, options);
  const SequenceFit fl = FitSequence(el, obs_l, options);
  for (int k = 0; k < 10; ++k) CHECK(fl.shape.betas[k] == Approx(fr.shape.betas[k]).margin(1e-6));
  double worst = 0;
  for (size_t f = 0; f < obs_r.size(); ++f) {
    REQUIRE(fr.frames[f].converged);
    REQUIRE(fl.frames[f].converged);
    auto mirrored = fr.frames[f].pose;
    for (int j = 0; j < 16; ++j) MirrorAxisAngle(&mirrored[j * 3]);
    mirrored[48] = -mirrored[48];
    for (int k = 0; k < kPoseParams; ++k) worst = std::max(worst, std::abs(mirrored[k] - fl.frames[f].pose[k]));
  }
  INFO("worst mirrored parameter difference " << worst);
  CHECK(worst < 1e-6);
}

TEST_CASE("one gross outlier joint does not twist the finger, and garbage is flagged as failed", "[fitting][robust]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(10);
  // A sequence in which frame 10 has three joints 4 cm off, in x, y and z, on three fingers.
  std::vector<test::TruthFrame> truth;
  std::vector<HandObservation> obs;
  for (int f = 0; f < 20; ++f) {
    truth.push_back(test::MakeTruth(model, betas, f / 15.0, 0.2));
    obs.push_back(test::Observe(truth.back(), 0.001, 0.0, rng));
  }
  const int bad_joints[3] = {Index(Joint::kIndexDip), Index(Joint::kMiddlePip), Index(Joint::kRingDip)};
  for (int k = 0; k < 3; ++k) obs[10].joints[bad_joints[k] * 3 + k] += 0.04;
  auto worst_good_joint = [&](const SequenceFit& fit) {
    double worst = 0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      if (j == bad_joints[0] || j == bad_joints[1] || j == bad_joints[2]) continue;
      double d = 0;
      for (int a = 0; a < 3; ++a) d += std::pow(fit.frames[10].joints[j * 3 + a] - truth[10].joints[j * 3 + a], 2);
      worst = std::max(worst, std::sqrt(d));
    }
    return worst;
  };
  FitOptions options;
  const SequenceFit robust = FitSequence(eval, obs, options);
  REQUIRE(robust.frames[10].converged);
  options.loss = "none";
  const SequenceFit plain = FitSequence(eval, obs, options);
  INFO("worst good joint: robust " << worst_good_joint(robust) * 1000 << " mm, least squares "
                                   << worst_good_joint(plain) * 1000 << " mm");
  CHECK(worst_good_joint(robust) < 0.004);
  CHECK(worst_good_joint(plain) > 2 * worst_good_joint(robust));
  for (int k = 0; k < 3; ++k) CHECK(robust.frames[10].residual_m[bad_joints[k]] > 0.03);
  options = FitOptions();
  const auto& truth0 = truth[0];

  // Random points are no hand: the fit is flagged, not passed off.
  HandObservation garbage;
  std::uniform_real_distribution<double> u(-0.3, 0.3);
  for (int i = 0; i < 63; ++i) garbage.joints[i] = u(rng);
  garbage.weights.fill(1.0);
  const HandFrameFit bad = FitFrame(eval, betas, garbage, nullptr, options);
  CHECK(bad.attempted);
  CHECK_FALSE(bad.converged);
  // Too few joints: not fitted at all.
  HandObservation sparse = test::Observe(truth0, 0.001, 0.0, rng);
  for (int j = 4; j < kJointsPerHand; ++j) sparse.weights[j] = 0;
  const HandFrameFit none = FitFrame(eval, betas, sparse, nullptr, options);
  CHECK_FALSE(none.attempted);
  CHECK_FALSE(none.converged);
  CHECK(none.summary.find("min_joints") != std::string::npos);
}

TEST_CASE("fit options are checked and weights follow the triangulation's confidence", "[fitting][options]") {
  FitOptions o;
  CHECK_NOTHROW(o.Check());
  o.pose_prior = -1;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--lambda"));
  o = FitOptions();
  o.loss = "tukey";
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--loss"));
  o = FitOptions();
  o.pca = 50;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--pca"));
  o = FitOptions();
  float joints[21 * 5];
  uint8_t flags[21];
  for (int j = 0; j < 21; ++j) {
    joints[j * 5 + 0] = 0.1f * j;
    joints[j * 5 + 1] = 0.f;
    joints[j * 5 + 2] = 1.f;
    joints[j * 5 + 3] = 0.f;
    joints[j * 5 + 4] = 5.f;
    flags[j] = 1;
  }
  joints[1 * 5] = std::nanf("");
  flags[2] = 2;                  // filled
  flags[3] = 1 | 4;              // needs review
  joints[4 * 5 + 3] = 5.f;       // 5 px error
  joints[5 * 5 + 4] = 1.f;       // one view
  flags[6] = 16;                 // annotated
  joints[6 * 5 + 4] = 1.f;
  const HandObservation obs = ObservationFromKeypoints(joints, flags, o);
  CHECK(obs.weights[0] == 1.0);
  CHECK(obs.weights[1] == 0.0);
  CHECK(obs.weights[2] == Approx(0.3));
  CHECK(obs.weights[3] == Approx(0.5));
  CHECK(obs.weights[4] == Approx(0.5));
  CHECK(obs.weights[5] == 0.0);
  CHECK(obs.weights[6] == 1.0);
  CHECK(obs.usable() == 19);
}

TEST_CASE("pose PCA fits with the model's components", "[fitting][pca]") {
  HandModel model = MakeStandinModel(Hand::kRight);
  // Components spanning the motion's flexions exactly: the finger joints' flexion axes, mean zero.
  model.num_pca = 15;
  model.hands_mean.assign(45, 0.0);
  model.hands_components.assign(15 * 45, 0.0);
  for (int j = 1; j < kManoJoints; ++j) {
    const auto axes = RestJointAxes(model, j);
    for (int a = 0; a < 3; ++a) model.hands_components[(j - 1) * 45 + (j - 1) * 3 + a] = axes.flexion[a];
  }
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(12);
  // Flexion-only truth (the abduction of SmoothPose removed).
  auto truth = test::MakeTruth(model, betas, 0.8, 0.0);
  for (int j = 1; j < kManoJoints; ++j) {
    const auto axes = RestJointAxes(model, j);
    double flex = 0;
    for (int a = 0; a < 3; ++a) flex += truth.pose[3 + (j - 1) * 3 + a] * axes.flexion[a];
    for (int a = 0; a < 3; ++a) truth.pose[3 + (j - 1) * 3 + a] = flex * axes.flexion[a];
  }
  ForwardKinematics(model, betas.data(), truth.pose.data(), truth.pose.data() + 3, truth.pose.data() + 48,
                    truth.joints.data());
  FitOptions options;
  options.pca = 15;
  const HandFrameFit fit = FitFrame(eval, betas, test::Observe(truth, 0.0005, 0.0, rng), nullptr, options);
  REQUIRE(fit.converged);
  CHECK(fit.pca.size() == 15);
  CHECK(test::Mpjpe(fit.joints, truth.joints) < 0.001);
  options.pca = 20;
  CHECK_THROWS_AS(FitFrame(eval, betas, test::Observe(truth, 0.0005, 0.0, rng), nullptr, options), InputError);
}

TEST_CASE("ceres::Solve and ceres::TinySolver minimise the same robust objective", "[fitting][solver]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(13);
  auto truth = test::MakeTruth(model, betas, 0.9, 0.1);
  HandObservation obs = test::Observe(truth, 0.002, 0.1, rng);
  obs.joints[Index(Joint::kPinkyTip) * 3] += 0.02;  // in the robust loss's tail
  for (const std::string loss : {"cauchy", "huber", "none"}) {
    FitOptions options;
    options.loss = loss;
    options.function_tolerance = 1e-15;
    options.parameter_tolerance = 1e-15;
    options.gradient_tolerance = 1e-14;
    options.max_iterations = 300;
    const HandFrameFit a = FitFrame(eval, betas, obs, nullptr, options);
    options.solver = "tiny";
    const HandFrameFit b = FitFrame(eval, betas, obs, nullptr, options);
    double worst = 0;
    for (int i = 0; i < 63; ++i) worst = std::max(worst, std::abs(a.joints[i] - b.joints[i]));
    INFO(loss << ": " << a.summary << " | " << b.summary << " | worst " << worst);
    CHECK(a.final_cost == Approx(b.final_cost).epsilon(1e-6));
    CHECK(worst < 1e-6);
  }
}

TEST_CASE("refining the shape on the joint residuals keeps the fit within the noise", "[fitting][shape]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(14);
  std::vector<test::TruthFrame> truth;
  std::vector<HandObservation> obs;
  for (int f = 0; f < 40; ++f) {
    truth.push_back(test::MakeTruth(model, betas, f / 10.0, 0.7));
    obs.push_back(test::Observe(truth.back(), 0.002, 0.10, rng));
  }
  FitOptions options;
  options.shape = "refine";
  const SequenceFit fit = FitSequence(eval, obs, options);
  CHECK(fit.shape.method == "bones + refine");
  double mpjpe = 0;
  for (size_t f = 0; f < obs.size(); ++f) {
    CHECK(fit.frames[f].converged);
    mpjpe += test::Mpjpe(fit.frames[f].joints, truth[f].joints) / obs.size();
  }
  const auto true_bones = BoneLengths(model, betas.data());
  const auto fitted_bones = BoneLengths(model, fit.shape.betas.data());
  double worst = 0;
  for (size_t b = 0; b < true_bones.size(); ++b) worst = std::max(worst, std::abs(true_bones[b] - fitted_bones[b]));
  INFO("MPJPE " << mpjpe * 1000 << " mm, worst bone " << worst * 1000 << " mm");
  CHECK(mpjpe < 0.002);
  CHECK(worst < 0.001);
}

TEST_CASE("a cold-started frame with a 2-4 cm outlier along the palm normal rarely pulls its finger",
          "[fitting][robust]") {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator eval(model);
  const auto betas = TrueBetas();
  std::mt19937 rng(5);
  const FitOptions options;
  int pulled = 0, converged = 0;
  const int trials = 200;
  for (int trial = 0; trial < trials; ++trial) {
    const auto truth = test::MakeTruth(model, betas, trial * 0.37, trial * 0.11);
    HandObservation obs = test::Observe(truth, 0.002, 0.0, rng);
    // Palm normal from the true wrist and index / pinky MCPs.
    const double* w = &truth.joints[Index(Joint::kWrist) * 3];
    const double* im = &truth.joints[Index(Joint::kIndexMcp) * 3];
    const double* pm = &truth.joints[Index(Joint::kPinkyMcp) * 3];
    const double a[3] = {im[0] - w[0], im[1] - w[1], im[2] - w[2]};
    const double b[3] = {pm[0] - w[0], pm[1] - w[1], pm[2] - w[2]};
    double n[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    const double norm = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    // One finger joint above the MCPs (PIP, DIP or tip of any finger, thumb IP or tip), 2, 3 or 4 cm,
    // to either side of the palm.
    int joint = 2 + trial % 19;
    if (joint == Index(Joint::kIndexMcp) || joint == Index(Joint::kMiddleMcp) || joint == Index(Joint::kRingMcp) ||
        joint == Index(Joint::kPinkyMcp)) {
      ++joint;
    }
    const double offset = (0.02 + 0.01 * ((trial / 19) % 3)) * (trial % 2 ? 1.0 : -1.0);
    for (int k = 0; k < 3; ++k) obs.joints[joint * 3 + k] += offset * n[k] / norm;
    const HandFrameFit fit = FitFrame(eval, betas, obs, nullptr, options);
    converged += fit.converged;
    double worst = 0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      if (j == joint) continue;
      double d = 0;
      for (int k = 0; k < 3; ++k) d += std::pow(fit.joints[j * 3 + k] - truth.joints[j * 3 + k], 2);
      worst = std::max(worst, std::sqrt(d));
    }
    pulled += worst > 0.006;
  }
  INFO(pulled << " of " << trials << " frames with a good joint more than 6 mm off (12 before cold fits with a joint "
              << "beyond 10 mm tried every start)");
  CHECK(converged >= trials - 2);  // a 4 cm outlier can stop a cold fit at the iteration limit
  CHECK(pulled <= 4);
}
