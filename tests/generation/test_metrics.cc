#include <ATen/ATen.h>

#include <catch2/catch.hpp>
#include <cmath>

#include "core/error.h"
#include "core/hand_model.h"
#include "core/hand_model_standin.h"
#include "generation/metrics.h"

using namespace handrig;

namespace {
at::Tensor Gaussian(int64_t n, int64_t d, uint64_t seed, double scale = 1.0, double shift = 0.0) {
  at::Generator g = at::detail::createCPUGenerator(seed);
  return at::randn({n, d}, g, at::kDouble) * scale + shift;
}

// A relaxed pose of both hands, the left at `left_at` and the right at `right_at` (world metres).
std::array<HandParams, 2> Hands(const std::array<float, 3>& left_at, const std::array<float, 3>& right_at) {
  std::array<HandParams, 2> h;
  for (int i = 0; i < 2; ++i) {
    h[i].betas.assign(kStandinBetas, 0.0f);
    for (int a = 0; a < kHandPoseDims; ++a) h[i].hand_pose[a] = 0.1f * ((a % 3) == 2 ? 1.0f : 0.0f);
  }
  h[0].translation = left_at;
  h[1].translation = right_at;
  return h;
}
}  // namespace

TEST_CASE("FID: a set against itself is 0, against shifted or scaled sets the closed form", "[generation][metrics]") {
  const at::Tensor a = Gaussian(600, 12, 1);
  CHECK(Fid(a, a) == Approx(0.0).margin(1e-8));
  // Two samples of one distribution: small; noise of another scale and mean: large.
  const at::Tensor b = Gaussian(600, 12, 2);
  const at::Tensor noise = Gaussian(600, 12, 3, 3.0, 2.0);
  const double same = Fid(a, b), other = Fid(a, noise);
  CHECK(same < 0.5);
  CHECK(other > 50.0);
  CHECK(other > 100 * same);

  // Closed form for diagonal covariances: ‖Δμ‖² + Σ (√σ1² − √σ2²)².
  FeatureStats s1, s2;
  s1.mean = at::tensor({0.0, 1.0, 2.0}, at::kDouble);
  s2.mean = at::tensor({1.0, 1.0, 0.0}, at::kDouble);
  s1.cov = at::diag(at::tensor({1.0, 4.0, 9.0}, at::kDouble));
  s2.cov = at::diag(at::tensor({4.0, 4.0, 1.0}, at::kDouble));
  CHECK(FrechetDistance(s1, s2) == Approx(5.0 + 1.0 + 0.0 + 4.0).epsilon(1e-10));
  // Non-diagonal: a rotated copy of the same covariance is at distance 0 only when the rotation is trivial.
  const at::Tensor r = at::tensor({0.6, -0.8, 0.8, 0.6}, at::kDouble).reshape({2, 2});
  FeatureStats p, q;
  p.mean = q.mean = at::zeros({2}, at::kDouble);
  p.cov = at::diag(at::tensor({4.0, 1.0}, at::kDouble));
  q.cov = r.matmul(p.cov).matmul(r.t());
  CHECK(FrechetDistance(p, p) == Approx(0.0).margin(1e-10));
  CHECK(FrechetDistance(p, q) > 0.1);
  CHECK(FrechetDistance(p, q) == Approx(FrechetDistance(q, p)).epsilon(1e-9));
}

TEST_CASE("FID: too few samples or different widths are refused", "[generation][metrics]") {
  CHECK_THROWS_AS(Fid(Gaussian(1, 4, 1), Gaussian(5, 4, 2)), InputError);
  CHECK_THROWS_AS(Fid(Gaussian(5, 4, 1), Gaussian(5, 3, 2)), InputError);
}

TEST_CASE("Diversity: identical samples 0, spread samples their mean pair distance, seeded", "[generation][metrics]") {
  const at::Tensor same = at::ones({50, 8}, at::kDouble);
  CHECK(Diversity(same, 200, 1) == 0.0);
  const at::Tensor g = Gaussian(1000, 16, 4);
  const double d1 = Diversity(g, 200, 7), d2 = Diversity(g, 200, 7), d3 = Diversity(g, 200, 8);
  CHECK(d1 == d2);
  CHECK(d1 != d3);
  // Two independent N(0, I_16) draws are √(2·16) ≈ 5.66 apart on average (slightly less: E‖x‖ < √E‖x‖²).
  CHECK(d1 == Approx(5.57).margin(0.35));
  CHECK(Diversity(g * 2.0, 200, 7) == Approx(2 * d1).epsilon(1e-12));
}

TEST_CASE("penetration: hands far apart 0, a hand inside the other positive, points on a bone inside",
          "[generation][metrics]") {
  const PenetrationMeter meter = PenetrationMeter::Standin();
  const FramePenetration apart = meter.Frame(Hands({-0.2f, 0.0f, 1.0f}, {0.2f, 0.0f, 1.0f}));
  CHECK(apart.vertices_inside == 0);
  CHECK(apart.mean_depth_m == 0.0);
  // The right hand (fingers along +x) 7 cm to the left of the left hand (fingers along -x): the palms overlap.
  const FramePenetration inside = meter.Frame(Hands({0.0f, 0.0f, 1.0f}, {-0.07f, 0.0f, 1.0f}));
  CHECK(inside.vertices_inside > 50);
  CHECK(inside.mean_depth_m > 0.002);
  CHECK(inside.max_depth_m < 0.03);
  // Points on the index finger's middle bone (its axis) are about a tube radius deep; 3 cm off it, outside.
  const auto hands = Hands({0.0f, 0.0f, 1.0f}, {0.3f, 0.0f, 1.0f});
  const std::vector<double> right = meter.Pose(Hand::kRight, hands[1]);
  const HandModel model = MakeStandinModel(Hand::kRight);
  std::vector<double> betas(kStandinBetas, 0.0), orient(3, 0.0), pose(kHandPoseDims), trans = {0.3, 0.0, 1.0};
  for (int a = 0; a < kHandPoseDims; ++a) pose[a] = hands[1].hand_pose[a];
  std::array<double, kJointsPerHand * 3> joints;
  ForwardKinematics(model, betas.data(), orient.data(), pose.data(), trans.data(), joints.data());
  const int pip = 6, dip = 7;  // Mediapipe index PIP, DIP
  std::vector<double> points;
  for (int a = 0; a < 3; ++a) points.push_back(0.5 * (joints[pip * 3 + a] + joints[dip * 3 + a]));
  for (int a = 0; a < 3; ++a) points.push_back(points[a] + (a == 1 ? 0.03 : 0.0));  // 3 cm off the palm side
  const std::vector<double> depth = meter.DepthInside(Hand::kRight, right, points);
  CHECK(depth[0] > 0.005);
  CHECK(depth[0] < 0.0105);
  CHECK(depth[1] == 0.0);

  const std::vector<std::array<HandParams, 2>> frames = {Hands({-0.2f, 0.0f, 1.0f}, {0.2f, 0.0f, 1.0f}),
                                                         Hands({0.0f, 0.0f, 1.0f}, {-0.07f, 0.0f, 1.0f})};
  const PenetrationStats s = meter.Frames(frames);
  CHECK(s.frames == 2);
  CHECK(s.frames_penetrating == 1);
  CHECK(s.mean_depth_mm == Approx(1000 * inside.mean_depth_m));
}

TEST_CASE("nearest neighbour, keyframe error and trajectory adherence on joints", "[generation][metrics]") {
  at::Generator g = at::detail::createCPUGenerator(5);
  const at::Tensor reference = at::randn({6, 10, 42, 3}, g, at::kFloat) * 0.05;
  at::Tensor samples = reference.slice(0, 2, 4).clone();
  samples[1] += 0.01;  // every coordinate 1 cm off: √3 cm per joint
  const at::Tensor nn = NearestNeighbourDistance(samples, reference);
  CHECK(nn[0].item<double>() == Approx(0.0).margin(1e-6));
  CHECK(nn[1].item<double>() == Approx(0.01 * std::sqrt(3.0)).epsilon(1e-4));
  CHECK_THROWS_AS(NearestNeighbourDistance(samples.slice(1, 0, 5), reference), InputError);

  const at::Tensor given = reference[0];
  at::Tensor s = given.unsqueeze(0).repeat({2, 1, 1, 1});
  s.slice(1, 3, 7) += 0.5;  // the middle frames move, the first and last three stay
  const std::vector<int> keys = {0, 1, 2, 7, 8, 9};
  CHECK(KeyframeError(s, given, keys) == Approx(0.0).margin(1e-7));
  s.select(1, 0).select(2, 0) += 0.004;  // frame 0's x moves 4 mm on every joint
  CHECK(KeyframeError(s, given, keys) == Approx(0.004 / 6).epsilon(1e-3));
  CHECK_THROWS_AS(KeyframeError(s, given, std::vector<int>{10}), InputError);

  at::Tensor t = given.unsqueeze(0).clone();
  t.select(2, 0).select(2, 1) += 0.02;  // the left wrist 2 cm off in y, in every frame
  const TrajectoryAdherence a = TrajectoryError(t, given);
  CHECK(a.wrist_position_mm == Approx(10.0).epsilon(1e-4));  // mean over both wrists
  CHECK(a.wrist_velocity_mm == Approx(0.0).margin(1e-4));
}
