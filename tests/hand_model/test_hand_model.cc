#include <catch2/catch.hpp>
#include <ceres/jet.h>

#include <Eigen/Core>
#include <cmath>
#include <random>

#include "core/error.h"
#include "core/hand_model.h"
#include "core/hand_model_standin.h"
#include "core/npy.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

struct Params {
  std::vector<double> betas;
  std::array<double, 3> global_orient{};
  std::array<double, 45> hand_pose{};
  std::array<double, 3> translation{};
};

Params RandomParams(std::mt19937& rng, int num_betas, double pose_sd = 0.4) {
  std::normal_distribution<double> n(0.0, 1.0);
  Params p;
  p.betas.resize(num_betas);
  for (auto& b : p.betas) b = n(rng);
  for (auto& v : p.global_orient) v = n(rng);
  for (auto& v : p.hand_pose) v = pose_sd * n(rng);
  for (auto& v : p.translation) v = 0.2 * n(rng);
  return p;
}

std::array<double, 63> Fk(const HandModel& m, const Params& p) {
  std::array<double, 63> out{};
  ForwardKinematics(m, p.betas.data(), p.global_orient.data(), p.hand_pose.data(), p.translation.data(), out.data());
  return out;
}

double Dist(const double* a, const double* b) {
  return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
}

}  // namespace

TEST_CASE("forward kinematics of the zero pose is the shaped template in Mediapipe order", "[hand_model]") {
  const HandModel m = MakeStandinModel(Hand::kRight);
  std::mt19937 rng(1);
  Params p = RandomParams(rng, m.num_betas);
  p.global_orient = {};
  p.hand_pose = {};
  p.translation = {0.1, -0.2, 0.3};
  const auto joints = Fk(m, p);
  double rest[kModelCoords];
  ShapedRest(m, p.betas.data(), rest);
  for (int i = 0; i < kJointsPerHand; ++i) {
    const int r = kMediapipeFromMano21[i];
    for (int a = 0; a < 3; ++a) CHECK(joints[i * 3 + a] == Approx(rest[r * 3 + a] + p.translation[a]).margin(1e-15));
  }
  // β = 0 gives J_template itself; the wrist is MANO row 0 and Mediapipe joint 0.
  ShapedRest<double>(m, nullptr, rest);
  for (int i = 0; i < kModelCoords; ++i) CHECK(rest[i] == m.rest[i]);
  CHECK(joints[Index(Joint::kWrist) * 3] == Approx(p.translation[0]));
}

TEST_CASE("rotations act about the joint's rest position and keep bone lengths", "[hand_model]") {
  const HandModel m = MakeStandinModel(Hand::kRight);
  std::mt19937 rng(2);
  for (int trial = 0; trial < 20; ++trial) {
    const Params p = RandomParams(rng, m.num_betas, 0.8);
    const auto joints = Fk(m, p);
    const auto lengths = BoneLengths(m, p.betas.data());
    const auto bones = Bones();
    for (size_t b = 0; b < bones.size(); ++b) {
      CHECK(Dist(&joints[bones[b].child * 3], &joints[bones[b].parent * 3]) == Approx(lengths[b]).epsilon(1e-12));
    }
    // The root rotates about the wrist: the wrist lands at J_0 + translation whatever the orientation.
    double rest[kModelCoords];
    ShapedRest(m, p.betas.data(), rest);
    for (int a = 0; a < 3; ++a) CHECK(joints[a] == Approx(rest[a] + p.translation[a]).margin(1e-15));
  }
  // Flexing the index MCP moves only the index finger, and curls it towards the palm (-y).
  Params p;
  p.betas.assign(m.num_betas, 0.0);
  const auto axes = RestJointAxes(m, 1);
  for (int a = 0; a < 3; ++a) p.hand_pose[a] = 0.5 * axes.flexion[a];
  const auto flexed = Fk(m, p);
  Params zero;
  zero.betas.assign(m.num_betas, 0.0);
  const auto flat = Fk(m, zero);
  for (int i = 0; i < kJointsPerHand; ++i) {
    const bool index_child = i == Index(Joint::kIndexPip) || i == Index(Joint::kIndexDip) || i == Index(Joint::kIndexTip);
    const double moved = Dist(&flexed[i * 3], &flat[i * 3]);
    if (index_child) {
      CHECK(moved > 0.01);
      CHECK(flexed[i * 3 + 1] < flat[i * 3 + 1] - 0.005);
    } else {
      CHECK(moved < 1e-15);
    }
  }
}

TEST_CASE("Jet derivatives of forward kinematics match finite differences", "[hand_model]") {
  const HandModel m = MakeStandinModel(Hand::kRight);
  constexpr int N = 10 + 3 + 45 + 3;
  using Jet = ceres::Jet<double, N>;
  std::mt19937 rng(3);
  for (int trial = 0; trial < 3; ++trial) {
    Params p = RandomParams(rng, m.num_betas);
    if (trial == 0) p.hand_pose = {};  // the small-angle branch at zero pose
    std::vector<double> x;
    x.insert(x.end(), p.betas.begin(), p.betas.end());
    x.insert(x.end(), p.global_orient.begin(), p.global_orient.end());
    x.insert(x.end(), p.hand_pose.begin(), p.hand_pose.end());
    x.insert(x.end(), p.translation.begin(), p.translation.end());
    REQUIRE(x.size() == N);
    std::vector<Jet> xj(N);
    for (int i = 0; i < N; ++i) xj[i] = Jet(x[i], i);
    Jet out[63];
    ForwardKinematics(m, xj.data(), xj.data() + 10, xj.data() + 13, xj.data() + 58, out);
    auto eval = [&](const std::vector<double>& v) {
      std::array<double, 63> o{};
      ForwardKinematics(m, v.data(), v.data() + 10, v.data() + 13, v.data() + 58, o.data());
      return o;
    };
    const auto base = eval(x);
    double worst = 0;
    for (int k = 0; k < N; ++k) {
      const double h = 1e-6;
      auto xp = x, xm = x;
      xp[k] += h;
      xm[k] -= h;
      const auto jp = eval(xp), jm = eval(xm);
      for (int i = 0; i < 63; ++i) {
        CHECK(out[i].a == Approx(base[i]).margin(1e-14));
        worst = std::max(worst, std::abs((jp[i] - jm[i]) / (2 * h) - out[i].v[k]));
      }
    }
    INFO("trial " << trial << " worst derivative error " << worst);
    CHECK(worst < 1e-7);
  }
}

TEST_CASE("the left model is the right mirrored in x and mirrored poses give mirrored joints", "[hand_model]") {
  const HandModel right = MakeStandinModel(Hand::kRight);
  const HandModel left = MakeStandinModel(Hand::kLeft);
  CHECK(left.hand == Hand::kLeft);
  CHECK(left.name == "handrig-standin-left");
  std::mt19937 rng(4);
  for (int trial = 0; trial < 10; ++trial) {
    const Params p = RandomParams(rng, right.num_betas, 0.7);
    Params q = p;
    MirrorAxisAngle(q.global_orient.data());
    for (int j = 0; j < 15; ++j) MirrorAxisAngle(&q.hand_pose[j * 3]);
    q.translation[0] = -q.translation[0];
    const auto jr = Fk(right, p);
    const auto jl = Fk(left, q);
    for (int i = 0; i < kJointsPerHand; ++i) {
      CHECK(jl[i * 3] == Approx(-jr[i * 3]).margin(1e-14));
      CHECK(jl[i * 3 + 1] == Approx(jr[i * 3 + 1]).margin(1e-14));
      CHECK(jl[i * 3 + 2] == Approx(jr[i * 3 + 2]).margin(1e-14));
    }
  }
  // Flexion axes mirror too: a flexion of either hand curls it towards its palm.
  for (int j = 1; j < kManoJoints; ++j) {
    const auto ar = RestJointAxes(right, j), al = RestJointAxes(left, j);
    CHECK(al.flexion[0] == Approx(ar.flexion[0]).margin(1e-12));
    CHECK(al.flexion[1] == Approx(-ar.flexion[1]).margin(1e-12));
    CHECK(al.flexion[2] == Approx(-ar.flexion[2]).margin(1e-12));
  }
}

TEST_CASE("the stand-in has adult dimensions and an orthogonal basis ordered by variance", "[hand_model][standin]") {
  const HandModel m = MakeStandinModel(Hand::kRight);
  REQUIRE(m.num_betas == kStandinBetas);
  const auto len = BoneLengths(m, nullptr);
  const auto bone = [&](Joint child) {
    for (size_t b = 0; b < Bones().size(); ++b) {
      if (Bones()[b].child == Index(child)) return len[b] * 1000.0;
    }
    return -1.0;
  };
  CHECK(bone(Joint::kMiddlePip) == Approx(44.63).margin(0.01));
  CHECK(bone(Joint::kIndexDip) == Approx(22.38).margin(0.01));
  CHECK(bone(Joint::kThumbMcp) == Approx(46.22).margin(0.01));
  CHECK(bone(Joint::kMiddleMcp) > 80.0);
  CHECK(bone(Joint::kMiddleMcp) < 92.0);
  // Breadth between the index and little MCP centres: the surface breadth (75-85 mm) less soft tissue.
  const Eigen::Map<const Eigen::Matrix<double, 21, 3, Eigen::RowMajor>> rest(m.rest.data());
  const double breadth = (rest.row(1) - rest.row(7)).norm() * 1000.0;
  CHECK(breadth > 45.0);
  CHECK(breadth < 65.0);
  // Right hand: fingers along +x, palm facing -y, thumb on the -z side.
  CHECK(rest(17, 0) > 0.15);
  CHECK(rest(16, 2) < -0.04);
  CHECK(RestJointAxes(m, 4).flexion[2] == Approx(-1.0).margin(0.01));
  const Eigen::Map<const Eigen::Matrix<double, 63, Eigen::Dynamic, Eigen::RowMajor>> basis(m.shape_basis.data(), 63,
                                                                                           m.num_betas);
  const Eigen::MatrixXd gram = basis.transpose() * basis;
  for (int a = 0; a < m.num_betas; ++a) {
    for (int b = 0; b < m.num_betas; ++b) {
      if (a != b) CHECK(std::abs(gram(a, b)) < 1e-12 * gram(0, 0));
    }
    if (a > 0) CHECK(gram(a, a) <= gram(a - 1, a - 1));
  }
  // The first component is overall size: about 6.5 % of a ~190 mm hand along the middle finger.
  const double sd_tip_mm = basis.row(18 * 3).norm() * 1000.0;
  CHECK(sd_tip_mm > 8.0);
  CHECK(sd_tip_mm < 20.0);
  CHECK(basis.row(0).norm() < 1e-15);  // the wrist stays at the origin
}

TEST_CASE("hand models round trip through their npz file and bad files are refused", "[hand_model]") {
  test::TempDir dir;
  HandModel m = MakeStandinModel(Hand::kLeft);
  m.num_pca = 2;
  m.hands_mean.assign(45, 0.01);
  m.hands_components.assign(90, 0.0);
  m.hands_components[0] = 1.0;
  m.hands_components[45 + 7] = 1.0;
  m.tip_vertex_ids = {1, 2, 3, 4, 5};
  const auto path = dir / "m.npz";
  SaveHandModel(m, path);
  const HandModel back = LoadHandModel(path);
  CHECK(back.hand == Hand::kLeft);
  CHECK(back.rest == m.rest);
  CHECK(back.shape_basis == m.shape_basis);
  CHECK(back.hands_mean == m.hands_mean);
  CHECK(back.hands_components == m.hands_components);
  CHECK(back.num_pca == 2);
  CHECK(back.tip_vertex_ids == m.tip_vertex_ids);
  std::string out;
  REQUIRE(test::Run("/usr/bin/python3 -c \"import numpy as np; d=np.load('" + path.string() +
                        "'); print(d['J_template'].shape, d['J_shapedirs'].shape, int(d['is_left'][0]))\"",
                    &out) == 0);
  CHECK(out.find("(16, 3) (16, 3, 10) 1") != std::string::npos);

  auto arrays = ReadNpz(path);
  arrays["J_template"] = NpyArray::Float64({15, 3}, std::vector<double>(45, 0.0));
  WriteNpz(dir / "bad_shape.npz", arrays);
  CHECK_THROWS_WITH(LoadHandModel(dir / "bad_shape.npz"), Catch::Contains("bad_shape.npz") && Catch::Contains("J_template"));
  arrays = ReadNpz(path);
  arrays.erase("tip_shapedirs");
  WriteNpz(dir / "missing.npz", arrays);
  CHECK_THROWS_WITH(LoadHandModel(dir / "missing.npz"), Catch::Contains("tip_shapedirs"));
  arrays = ReadNpz(path);
  auto jt = arrays["J_template"].ToDoubles();
  jt[4] = std::nan("");
  arrays["J_template"] = NpyArray::Float64({16, 3}, jt);
  WriteNpz(dir / "nan.npz", arrays);
  CHECK_THROWS_AS(LoadHandModel(dir / "nan.npz"), InputError);
  test::WriteFile(dir / "trunc.npz", test::ReadFile(path).substr(0, 300));
  CHECK_THROWS_AS(LoadHandModel(dir / "trunc.npz"), InputError);

  // Pose PCA: the hand pose is the mean plus the weighted components.
  const double coeffs[2] = {0.5, -2.0};
  double pose[45];
  PcaToHandPose(back, coeffs, 2, pose);
  CHECK(pose[0] == Approx(0.51));
  CHECK(pose[7] == Approx(-1.99));
  CHECK(pose[8] == Approx(0.01));
}
