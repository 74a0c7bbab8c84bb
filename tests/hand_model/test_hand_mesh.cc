#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <random>
#include <sstream>

#include "core/error.h"
#include "core/hand_mesh.h"
#include "core/hand_model.h"
#include "core/hand_model_standin.h"
#include "core/npy.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

std::vector<double> RandomVector(std::mt19937& rng, int n, double sd) {
  std::normal_distribution<double> d(0.0, sd);
  std::vector<double> v(n);
  for (auto& x : v) x = d(rng);
  return v;
}

// J_regressor · (v_template + shapedirs · β), the definition of MANO's joints.
std::vector<double> RegressedJoints(const HandMesh& mesh, const std::vector<double>& betas) {
  const int V = mesh.num_vertices, B = mesh.num_betas;
  std::vector<double> out(kManoJoints * 3, 0.0);
  for (int j = 0; j < kManoJoints; ++j) {
    for (int v = 0; v < V; ++v) {
      const double w = mesh.j_regressor[static_cast<size_t>(j) * V + v];
      for (int a = 0; a < 3; ++a) {
        double x = mesh.v_template[v * 3 + a];
        for (int b = 0; b < B; ++b) x += mesh.shapedirs[(static_cast<size_t>(v) * 3 + a) * B + b] * betas[b];
        out[j * 3 + a] += w * x;
      }
    }
  }
  return out;
}

}  // namespace

TEST_CASE("the compressed and full-mesh stand-ins give the same joints to 1e-9 m", "[hand_mesh][standin]") {
  std::mt19937 rng(11);
  for (Hand hand : {Hand::kRight, Hand::kLeft}) {
    const HandModel model = MakeStandinModel(hand);
    const HandMesh mesh = MakeStandinMesh(hand);
    REQUIRE(mesh.num_vertices == 778);
    REQUIRE(mesh.num_betas == model.num_betas);
    const HandModel compressed = CompressHandMesh(mesh);
    for (int i = 0; i < kModelCoords; ++i) CHECK(std::abs(compressed.rest[i] - model.rest[i]) < 1e-12);
    for (int trial = 0; trial < 5; ++trial) {
      const auto betas = RandomVector(rng, model.num_betas, 1.5);
      const auto regressed = RegressedJoints(mesh, betas);
      double rest[kModelCoords];
      ShapedRest(model, betas.data(), rest);
      double worst = 0;
      for (int i = 0; i < kManoJoints * 3; ++i) worst = std::max(worst, std::abs(regressed[i] - rest[i]));
      CHECK(worst < 1e-9);
      // Posed: the full path (blend every vertex, regress, skin) gives the compressed joints and tips.
      const auto go = RandomVector(rng, 3, 1.0), pose = RandomVector(rng, 45, 0.5), tr = RandomVector(rng, 3, 0.2);
      double full[63], fast[63];
      MeshForwardKinematics(mesh, betas.data(), go.data(), pose.data(), tr.data(), full);
      ForwardKinematics(model, betas.data(), go.data(), pose.data(), tr.data(), fast);
      double worst_posed = 0;
      for (int i = 0; i < 63; ++i) worst_posed = std::max(worst_posed, std::abs(full[i] - fast[i]));
      CHECK(worst_posed < 1e-9);
    }
  }
}

TEST_CASE("the stand-in mesh skins its surface and its weights sum to one", "[hand_mesh][standin]") {
  const HandMesh mesh = MakeStandinMesh(Hand::kRight);
  const std::vector<double> betas(mesh.num_betas, 0.0), zero3(3, 0.0), zero45(45, 0.0);
  std::vector<double> verts(mesh.num_vertices * 3);
  double joints[63];
  MeshForwardKinematics(mesh, betas.data(), zero3.data(), zero45.data(), zero3.data(), joints, verts.data());
  for (int i = 0; i < mesh.num_vertices * 3; ++i) CHECK(verts[i] == Approx(mesh.v_template[i]).margin(1e-15));
  for (const auto& row : mesh.vertex_weights) {
    double s = 0;
    for (const auto& e : row) s += e.weight;
    CHECK(s == Approx(1.0));
  }
  // A vertex of the middle finger's distal ring lies within the finger's radius of its bone.
  const int tip = mesh.tip_vertex_ids[2];
  for (int a = 0; a < 3; ++a) CHECK(verts[tip * 3 + a] == Approx(joints[Index(Joint::kMiddleTip) * 3 + a]));
  // Faces index the mesh and there are enough of them to render it.
  CHECK(mesh.faces.size() / 3 > 1000);
}

TEST_CASE("the shipped stand-in files regenerate bit for bit and stay small", "[hand_mesh][standin]") {
  test::TempDir dir;
  WriteStandinFiles(dir.path());
  const auto shipped = test::SourceDir() / "data-samples" / "models";
  uintmax_t total = 0;
  for (const std::string name : {"handrig_standin_right.npz", "handrig_standin_left.npz",
                                 "handrig_standin_mesh_right.npz", "handrig_standin_mesh_left.npz"}) {
    INFO(name);
    REQUIRE(std::filesystem::exists(shipped / name));
    CHECK(test::ReadFile(shipped / name) == test::ReadFile(dir / name));
    total += std::filesystem::file_size(shipped / name);
  }
  CHECK(total < 2u * 1024 * 1024);
  const HandModel right = LoadHandModel(shipped / "handrig_standin_right.npz");
  CHECK(right.hand == Hand::kRight);
  CHECK(right.rest == MakeStandinModel(Hand::kRight).rest);
  const HandMesh mesh = ReadManoNpz(shipped / "handrig_standin_mesh_left.npz");
  CHECK(mesh.hand == Hand::kLeft);
  CHECK(mesh.tip_vertex_ids == MakeStandinMesh(Hand::kLeft).tip_vertex_ids);
}

namespace {

// Writes a MANO-like npz with numpy: random but well-formed arrays with MANO's keys and shapes.
// The left file mirrors the right one but keeps the right's x component of shapedirs (MANO's bug).
// reference.npz holds, for given β and pose, the joints computed in numpy: J_regressor·(v + S·β), then
// forward kinematics, and each tip vertex moved rigidly with its distal joint.
const char* kManoScript = R"PY(
import numpy as np, sys
out = sys.argv[1]
rng = np.random.default_rng(5)
V, B = 778, 10
parents = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
v = rng.normal(0, 0.03, (V, 3))
sd = rng.normal(0, 0.002, (V, 3, B))
sd[:, :, 0] += 0.05 * (v - v.mean(0))   # a size-like first component
reg = rng.random((16, V)) * (rng.random((16, V)) < 0.02)
reg /= reg.sum(1, keepdims=True)
w = rng.random((V, 16)) ** 4
w /= w.sum(1, keepdims=True)
kt = np.array([[2**32 - 1] + parents[1:], list(range(16))], dtype=np.uint32)
f = rng.integers(0, V, (1538, 3)).astype(np.int32)
hc = np.ascontiguousarray(np.linalg.qr(rng.normal(size=(45, 45)))[0].T * 0.3)
hm = rng.normal(0, 0.1, 45)
common = dict(J_regressor=reg, weights=w, kintree_table=kt, f=f, posedirs=rng.normal(0, 1e-3, (V, 3, 135)),
              J=reg @ v)
np.savez(out + '/MANO_RIGHT.npz', v_template=v, shapedirs=sd, hands_components=hc, hands_mean=hm, **common)
vl = v * [-1, 1, 1]
sdl = sd * np.array([-1, 1, 1])[None, :, None]
sdl[:, 0, :] = sd[:, 0, :]   # the shipped left model's bug
np.savez(out + '/MANO_LEFT.npz', v_template=vl, shapedirs=sdl, hands_components=hc, hands_mean=hm, **common)

def rodrigues(r):
    t = np.linalg.norm(r)
    if t < 1e-12: return np.eye(3)
    k = r / t; K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K

beta = rng.normal(0, 1, B); go = rng.normal(0, 1, 3); pose = rng.normal(0, 0.5, 45); tr = rng.normal(0, 0.2, 3)
shaped = v + sd @ beta
J = reg @ shaped
R = [None] * 16; P = [None] * 16
for j in range(16):
    Rl = rodrigues(go if j == 0 else pose[3 * (j - 1):3 * j])
    if j == 0: R[0] = Rl; P[0] = J[0]
    else:
        p = parents[j]; R[j] = R[p] @ Rl; P[j] = R[p] @ (J[j] - J[p]) + P[p]
tips = [745, 317, 444, 556, 673]; tp = [15, 3, 6, 12, 9]
joints = [P[j] + tr for j in range(16)] + [R[p] @ (shaped[t] - J[p]) + P[p] + tr for t, p in zip(tips, tp)]
np.savez(out + '/reference.npz', beta=beta, go=go, pose=pose, tr=tr, joints=np.array(joints))
)PY";

}  // namespace

TEST_CASE("a MANO npz compresses to joints equal to the regressed mesh joints posed by FK", "[hand_mesh][mano]") {
  test::TempDir dir;
  test::WriteFile(dir / "make_mano.py", kManoScript);
  std::string out;
  REQUIRE(test::Run("/usr/bin/python3 " + (dir / "make_mano.py").string() + " " + dir.path().string(), &out) == 0);
  ManoReadReport report;
  const HandMesh right = ReadManoNpz(dir / "MANO_RIGHT.npz", {}, &report);
  CHECK(report.hand == Hand::kRight);
  CHECK(report.hand_source == "file name");
  CHECK_FALSE(report.left_fix_applied);
  CHECK(right.num_pca == 45);
  CHECK(right.tip_vertex_ids == std::array<int, 5>{745, 317, 444, 556, 673});
  const HandModel model = CompressHandMesh(right);
  const auto ref = ReadNpz(dir / "reference.npz");
  const auto beta = ref.at("beta").ToDoubles(), go = ref.at("go").ToDoubles(), pose = ref.at("pose").ToDoubles(),
             tr = ref.at("tr").ToDoubles(), joints = ref.at("joints").ToDoubles();
  double fk[63];
  ForwardKinematics(model, beta.data(), go.data(), pose.data(), tr.data(), fk);
  double worst = 0;
  for (int i = 0; i < kJointsPerHand; ++i) {
    const int r = kMediapipeFromMano21[i];
    for (int a = 0; a < 3; ++a) worst = std::max(worst, std::abs(fk[i * 3 + a] - joints[r * 3 + a]));
  }
  CHECK(worst < 1e-12);
  // The model file round trips with the PCA.
  SaveHandModel(model, dir / "mano_right_compressed.npz");
  const HandModel back = LoadHandModel(dir / "mano_right_compressed.npz");
  CHECK(back.num_pca == 45);
  CHECK(back.shape_basis == model.shape_basis);

  // The left model: the fix is decided by comparison with the right model, or by the size heuristic.
  ManoReadOptions with_right;
  with_right.right_reference = dir / "MANO_RIGHT.npz";
  const HandMesh left = ReadManoNpz(dir / "MANO_LEFT.npz", with_right, &report);
  CHECK(report.hand == Hand::kLeft);
  CHECK(report.left_fix_applied);
  CHECK(left.tip_vertex_ids[2] == 445);
  ManoReadReport heuristic;
  const HandMesh left2 = ReadManoNpz(dir / "MANO_LEFT.npz", {}, &heuristic);
  CHECK(heuristic.left_fix_applied);
  CHECK(left2.shapedirs == left.shapedirs);
  ManoReadOptions no_fix;
  no_fix.left_fix = "no";
  CHECK_FALSE(ReadManoNpz(dir / "MANO_LEFT.npz", no_fix, &report).shapedirs == left.shapedirs);
  // Fixed, the left joints are the right joints mirrored for every shape.
  const HandModel lm = CompressHandMesh(left);
  double rest_r[kModelCoords], rest_l[kModelCoords];
  ShapedRest(model, beta.data(), rest_r);
  ShapedRest(lm, beta.data(), rest_l);
  for (int j = 0; j < kManoJoints; ++j) {
    CHECK(rest_l[j * 3] == Approx(-rest_r[j * 3]).margin(1e-12));
    CHECK(rest_l[j * 3 + 1] == Approx(rest_r[j * 3 + 1]).margin(1e-12));
  }
}

TEST_CASE("malformed MANO files are refused with the file and the key named", "[hand_mesh][mano]") {
  test::TempDir dir;
  const HandMesh mesh = MakeStandinMesh(Hand::kRight);
  WriteManoNpz(mesh, dir / "ok.npz");
  auto arrays = ReadNpz(dir / "ok.npz");
  auto broken = arrays;
  broken["J_regressor"] = NpyArray::Float64({16, 777}, std::vector<double>(16 * 777, 1.0 / 777));
  WriteNpz(dir / "bad_reg.npz", broken);
  CHECK_THROWS_WITH(ReadManoNpz(dir / "bad_reg.npz"), Catch::Contains("bad_reg.npz") && Catch::Contains("J_regressor"));
  broken = arrays;
  auto kin = broken["kintree_table"].ToDoubles();
  kin[5] = 3;
  std::vector<int64_t> kin_i(kin.begin(), kin.end());
  broken["kintree_table"] = NpyArray::Int64({2, 16}, kin_i);
  WriteNpz(dir / "bad_tree.npz", broken);
  CHECK_THROWS_WITH(ReadManoNpz(dir / "bad_tree.npz"), Catch::Contains("kintree_table"));
  broken = arrays;
  broken.erase("shapedirs");
  WriteNpz(dir / "no_shape.npz", broken);
  CHECK_THROWS_WITH(ReadManoNpz(dir / "no_shape.npz"), Catch::Contains("shapedirs"));
  ManoReadOptions bad;
  bad.tips = "1,2,3";
  CHECK_THROWS_AS(ReadManoNpz(dir / "ok.npz", bad), InputError);
  bad.tips = "1,2,3,4,100000";
  CHECK_THROWS_WITH(ReadManoNpz(dir / "ok.npz", bad), Catch::Contains("100000"));
}
