#include "core/hand_model_standin.h"

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/SVD>

#include <zip.h>

#include <cmath>
#include <numbers>

#include "core/error.h"

namespace handrig {

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// Mean adult dimensions (mm), Buryanov & Kotiuk 2010 (radiographic bone lengths); the last finger
// segment adds the soft tissue beyond the distal phalanx so the tip is the finger's end.
struct Finger {
  double metacarpal;      // bone length; the wrist-to-MCP distance adds the carpal offset
  double carpal_offset;   // wrist joint centre to the metacarpal base along the finger
  double proximal, middle, distal_and_tip;
  double mcp_z;           // across the palm (thumb side is -z on the right hand)
  double mcp_y;           // the dorsal arch of the MCP row
  double angle;           // finger direction in the x-z plane, degrees from +x towards +z
};
// Index, middle, ring, little (MANO finger order is index, middle, pinky, ring; handled below).
constexpr Finger kFingers[4] = {
    {68.12, 17.0, 39.78, 22.38, 15.82 + 3.84, -25.0, 0.0, -6.0},
    {64.60, 21.0, 44.63, 26.33, 17.40 + 3.95, -6.0, 1.0, -1.0},
    {58.00, 22.0, 41.37, 25.65, 17.30 + 3.95, 12.0, -1.0, 4.0},
    {53.69, 22.0, 32.57, 18.11, 15.96 + 3.73, 28.0, -4.0, 10.0},
};
// Thumb: CMC position (mm) and the direction of each segment (angle towards -z from +x in the palm
// plane, and tilt towards the palm, -y), lengths metacarpal, proximal, distal + tip.
constexpr double kThumbCmc[3] = {22.0, -10.0, -18.0};
constexpr double kThumbLengths[3] = {46.22, 31.57, 21.67 + 5.67};
constexpr double kThumbAngle[3] = {45.0, 32.0, 25.0};
constexpr double kThumbTilt[3] = {25.0, 15.0, 10.0};

// Population standard deviations of the factors (fractions, or mm / degrees for the thumb placement),
// from the spread of the published surface lengths and breadths once overall size is taken out.
constexpr double kSizeSd = 0.065, kBreadthSd = 0.045, kPalmLengthSd = 0.035, kThumbLengthSd = 0.05;
constexpr double kFingerLengthSd[4] = {0.04, 0.04, 0.04, 0.045};
constexpr double kThumbBaseSd = 3.0, kThumbAbductionSd = 5.0;

// MANO joint rows of each finger's three joints and its tip row (MANO-21).
constexpr int kManoFingerRows[4][4] = {{1, 2, 3, 17}, {4, 5, 6, 18}, {10, 11, 12, 19}, {7, 8, 9, 20}};
constexpr int kManoThumbRows[4] = {13, 14, 15, 16};

void Put(std::array<double, kModelCoords>& out, int row, const Eigen::Vector3d& p_mm) {
  for (int a = 0; a < 3; ++a) out[row * 3 + a] = p_mm[a] * 1e-3;
}

}  // namespace

std::array<double, kModelCoords> StandinJoints(const std::array<double, kStandinFactors>& f) {
  auto F = [&](StandinFactor k) { return f[static_cast<int>(k)]; };
  const double scale = 1.0 + kSizeSd * F(StandinFactor::kSize);
  const double breadth = 1.0 + kBreadthSd * F(StandinFactor::kPalmBreadth);
  const double palm_length = 1.0 + kPalmLengthSd * F(StandinFactor::kPalmLength);
  std::array<double, kModelCoords> out{};
  Put(out, 0, Eigen::Vector3d::Zero());
  for (int i = 0; i < 4; ++i) {
    const Finger& fg = kFingers[i];
    const double length = 1.0 + kFingerLengthSd[i] * f[static_cast<int>(StandinFactor::kIndexLength) + i];
    const double z = fg.mcp_z * breadth;
    const double y = fg.mcp_y;
    const double reach = (fg.metacarpal + fg.carpal_offset) * palm_length;
    Eigen::Vector3d p(std::sqrt(reach * reach - z * z - y * y), y, z);
    const Eigen::Vector3d dir(std::cos(fg.angle * kDeg), 0.0, std::sin(fg.angle * kDeg));
    Put(out, kManoFingerRows[i][0], p * scale);
    const double segments[3] = {fg.proximal, fg.middle, fg.distal_and_tip};
    for (int s = 0; s < 3; ++s) {
      p += dir * segments[s] * length;
      Put(out, kManoFingerRows[i][s + 1], p * scale);
    }
  }
  const double thumb_length = 1.0 + kThumbLengthSd * F(StandinFactor::kThumbLength);
  const double thumb_shift = kThumbBaseSd * F(StandinFactor::kThumbBase);
  const double thumb_abduction = kThumbAbductionSd * F(StandinFactor::kThumbAbduction);
  Eigen::Vector3d p(kThumbCmc[0] * palm_length + thumb_shift, kThumbCmc[1], kThumbCmc[2] * breadth);
  Put(out, kManoThumbRows[0], p * scale);
  for (int s = 0; s < 3; ++s) {
    const double angle = (kThumbAngle[s] + thumb_abduction) * kDeg;
    const double tilt = kThumbTilt[s] * kDeg;
    const Eigen::Vector3d dir(std::cos(tilt) * std::cos(angle), -std::sin(tilt), -std::cos(tilt) * std::sin(angle));
    p += dir * kThumbLengths[s] * thumb_length;
    Put(out, kManoThumbRows[s + 1], p * scale);
  }
  return out;
}

HandModel MakeStandinModel(Hand hand) {
  HandModel model;
  model.name = "handrig-standin-right";
  model.hand = Hand::kRight;
  model.rest = StandinJoints({});
  // Jacobian of the joints with respect to the factors (central differences; the map is smooth and
  // nearly linear over ±1 sd), then its SVD: D = U Σ Vᵀ, basis = U Σ.
  Eigen::Matrix<double, kModelCoords, kStandinFactors> D;
  constexpr double h = 1e-4;
  for (int k = 0; k < kStandinFactors; ++k) {
    std::array<double, kStandinFactors> plus{}, minus{};
    plus[k] = h;
    minus[k] = -h;
    const auto jp = StandinJoints(plus);
    const auto jm = StandinJoints(minus);
    for (int i = 0; i < kModelCoords; ++i) D(i, k) = (jp[i] - jm[i]) / (2 * h);
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(D, Eigen::ComputeThinU);
  const Eigen::MatrixXd U = svd.matrixU();
  const Eigen::VectorXd sigma = svd.singularValues();
  HR_CHECK(sigma[kStandinBetas - 1] > 1e-6, "stand-in shape factors are degenerate");
  model.num_betas = kStandinBetas;
  model.shape_basis.assign(static_cast<size_t>(kModelCoords) * kStandinBetas, 0.0);
  for (int b = 0; b < kStandinBetas; ++b) {
    // Sign: the entry of largest magnitude is positive, so the basis is reproducible.
    Eigen::Index arg = 0;
    U.col(b).cwiseAbs().maxCoeff(&arg);
    const double sign = U(arg, b) < 0 ? -1.0 : 1.0;
    for (int i = 0; i < kModelCoords; ++i) model.shape_basis[i * kStandinBetas + b] = sign * U(i, b) * sigma[b];
  }
  model.Validate("stand-in model");
  return hand == Hand::kRight ? model : MirrorHandModel(model);
}

}  // namespace handrig

namespace handrig {

namespace {

// One mesh vertex: (1 - t)·J_a + t·J_b + offset, skinned to up to two joints.
struct VertexRecipe {
  int row_a, row_b;
  double t;
  Eigen::Vector3d offset;  // metres, at the mean shape
  int joint0;
  double weight0;
  int joint1;  // -1 when unused
  double weight1;
};

constexpr int kFingerRing = 8;   // vertices per finger ring
constexpr int kPalmRing = 12;    // vertices per palm (metacarpal) ring
constexpr int kPalmRings = 6;    // rings per palm bone
constexpr int kWristRing = 26;   // vertices per wrist disc ring
constexpr double kPi = std::numbers::pi;

Eigen::Vector3d RowOf(const std::array<double, kModelCoords>& rest, int row) {
  return Eigen::Vector3d(rest[row * 3], rest[row * 3 + 1], rest[row * 3 + 2]);
}

}  // namespace

HandMesh MakeStandinMesh(Hand hand) {
  const HandModel model = MakeStandinModel(Hand::kRight);
  const auto& rest = model.rest;
  const Eigen::Vector3d palm_normal(0.0, -1.0, 0.0);
  std::vector<VertexRecipe> recipes;
  std::vector<int64_t> faces;
  auto ring = [&](int a, int b, double t, double radius, int n, int j0, double w0, int j1, double w1) {
    const Eigen::Vector3d d = (RowOf(rest, b) - RowOf(rest, a)).normalized();
    const Eigen::Vector3d e1 = (palm_normal - palm_normal.dot(d) * d).normalized();
    const Eigen::Vector3d e2 = d.cross(e1);
    const int first = static_cast<int>(recipes.size());
    for (int k = 0; k < n; ++k) {
      const double phi = 2.0 * kPi * k / n;
      recipes.push_back({a, b, t, radius * (std::cos(phi) * e1 + std::sin(phi) * e2), j0, w0, j1, w1});
    }
    return first;
  };
  auto strip = [&](int ring0, int ring1, int n) {
    for (int k = 0; k < n; ++k) {
      const int k1 = (k + 1) % n;
      faces.insert(faces.end(), {ring0 + k, ring1 + k, ring1 + k1, ring0 + k, ring1 + k1, ring0 + k1});
    }
  };
  // Wrist disc in the y-z plane: a centre vertex and two rings (the outer one is the wrist's regressor ring).
  std::vector<int> wrist_ring;
  {
    const int centre = static_cast<int>(recipes.size());
    recipes.push_back({0, 0, 0.0, Eigen::Vector3d::Zero(), 0, 1.0, -1, 0.0});
    int rings[2];
    for (int r = 0; r < 2; ++r) {
      rings[r] = static_cast<int>(recipes.size());
      const double radius = r == 0 ? 0.011 : 0.022;
      for (int k = 0; k < kWristRing; ++k) {
        const double phi = 2.0 * kPi * k / kWristRing;
        recipes.push_back({0, 0, 0.0, radius * Eigen::Vector3d(0.0, std::cos(phi), std::sin(phi)), 0, 1.0, -1, 0.0});
      }
    }
    for (int k = 0; k < kWristRing; ++k) faces.insert(faces.end(), {centre, rings[0] + (k + 1) % kWristRing, rings[0] + k});
    strip(rings[0], rings[1], kWristRing);
    for (int k = 0; k < kWristRing; ++k) wrist_ring.push_back(rings[1] + k);
  }
  // Palm bones from the wrist to the thumb CMC and the four MCPs: skinned to the wrist, blending into the
  // finger's base joint over the last rings.
  const int chains[5][4] = {{13, 14, 15, 16}, {1, 2, 3, 17}, {4, 5, 6, 18}, {10, 11, 12, 19}, {7, 8, 9, 20}};
  for (const auto& chain : chains) {
    int previous = -1;
    for (int r = 1; r <= kPalmRings; ++r) {
      const double t = static_cast<double>(r) / (kPalmRings + 1);
      const double w_base = std::max(0.0, (t - 0.5) / 0.5) * 0.5;
      const int first = ring(0, chain[0], t, 0.010, kPalmRing, 0, 1.0 - w_base, chain[0], w_base);
      if (previous >= 0) strip(previous, first, kPalmRing);
      previous = first;
    }
  }
  // Finger bones: three rings per bone, the first centred on the bone's proximal joint (its regressor
  // ring, skinned half to the parent bone), then the fingertip vertex skinned fully to the distal joint.
  std::array<std::vector<int>, kManoJoints> joint_rings;
  std::array<int, kFingertips> tips{};
  for (int f = 0; f < 5; ++f) {
    const auto& chain = chains[f];
    const double scale = f == 0 ? 1.15 : f == 4 ? 0.85 : 1.0;
    int previous = -1;
    for (int s = 0; s < 3; ++s) {
      const int a = chain[s], b = chain[s + 1];
      const double radius = (0.009 - 0.001 * s) * scale;
      for (int r = 0; r < 3; ++r) {
        const double t = r / 3.0;
        const int parent = kMano21Parent[a];
        const int first = r == 0 ? ring(a, b, t, radius, kFingerRing, a, 0.5, parent, 0.5)
                                  : ring(a, b, t, radius, kFingerRing, a, 1.0, -1, 0.0);
        if (r == 0) {
          for (int k = 0; k < kFingerRing; ++k) joint_rings[a].push_back(first + k);
        }
        if (previous >= 0) strip(previous, first, kFingerRing);
        previous = first;
      }
    }
    const int tip = static_cast<int>(recipes.size());
    recipes.push_back({chain[2], chain[3], 1.0, Eigen::Vector3d::Zero(), chain[2], 1.0, -1, 0.0});
    for (int k = 0; k < kFingerRing; ++k) faces.insert(faces.end(), {previous + k, tip, previous + (k + 1) % kFingerRing});
    tips[f] = tip;
  }
  joint_rings[0] = wrist_ring;

  HandMesh mesh;
  mesh.name = "handrig-standin-mesh-right";
  mesh.hand = Hand::kRight;
  mesh.num_vertices = static_cast<int>(recipes.size());
  HR_CHECK(mesh.num_vertices == 778, "stand-in mesh has {} vertices, expected MANO's 778", mesh.num_vertices);
  const int V = mesh.num_vertices, B = model.num_betas;
  mesh.num_betas = B;
  mesh.v_template.assign(static_cast<size_t>(V) * 3, 0.0);
  mesh.shapedirs.assign(static_cast<size_t>(V) * 3 * B, 0.0);
  mesh.weights.assign(static_cast<size_t>(V) * kManoJoints, 0.0);
  for (int v = 0; v < V; ++v) {
    const VertexRecipe& r = recipes[v];
    for (int a = 0; a < 3; ++a) {
      mesh.v_template[v * 3 + a] = (1.0 - r.t) * rest[r.row_a * 3 + a] + r.t * rest[r.row_b * 3 + a] + r.offset[a];
      for (int b = 0; b < B; ++b) {
        mesh.shapedirs[(static_cast<size_t>(v) * 3 + a) * B + b] =
            (1.0 - r.t) * model.shape_basis[(r.row_a * 3 + a) * B + b] + r.t * model.shape_basis[(r.row_b * 3 + a) * B + b];
      }
    }
    mesh.weights[v * kManoJoints + r.joint0] += r.weight0;
    if (r.joint1 >= 0 && r.weight1 > 0) mesh.weights[v * kManoJoints + r.joint1] += r.weight1;
  }
  mesh.j_regressor.assign(static_cast<size_t>(kManoJoints) * V, 0.0);
  for (int j = 0; j < kManoJoints; ++j) {
    HR_CHECK(!joint_rings[j].empty(), "joint {} has no regressor ring", j);
    for (int v : joint_rings[j]) mesh.j_regressor[static_cast<size_t>(j) * V + v] = 1.0 / joint_rings[j].size();
  }
  mesh.faces = faces;
  mesh.tip_vertex_ids = tips;
  if (hand == Hand::kLeft) {
    mesh.name = "handrig-standin-mesh-left";
    mesh.hand = Hand::kLeft;
    for (int v = 0; v < V; ++v) {
      mesh.v_template[v * 3] = -mesh.v_template[v * 3];
      for (int b = 0; b < B; ++b) mesh.shapedirs[(static_cast<size_t>(v) * 3) * B + b] *= -1.0;
    }
    // Mirroring turns the surface inside out; swapping two corners keeps the faces' winding outward.
    for (size_t f = 0; f < mesh.faces.size(); f += 3) std::swap(mesh.faces[f + 1], mesh.faces[f + 2]);
  }
  mesh.Finalize(mesh.name);
  return mesh;
}

namespace {

// Sets every member's modification time to a fixed date so regenerated files are byte-identical.
void FixZipTimestamps(const std::filesystem::path& path) {
  int err = 0;
  zip_t* zip = zip_open(path.c_str(), 0, &err);
  if (zip == nullptr) ThrowInput("{}: cannot reopen the archive (libzip error {})", path.string(), err);
  const time_t kFixed = 946684800;  // 2000-01-01T00:00:00Z
  const zip_int64_t n = zip_get_num_entries(zip, 0);
  for (zip_int64_t i = 0; i < n; ++i) {
    if (zip_file_set_mtime(zip, static_cast<zip_uint64_t>(i), kFixed, 0) != 0) {
      const std::string msg = zip_strerror(zip);
      zip_discard(zip);
      ThrowInput("{}: cannot set a member's time: {}", path.string(), msg);
    }
  }
  if (zip_close(zip) != 0) {
    const std::string msg = zip_strerror(zip);
    zip_discard(zip);
    ThrowInput("{}: cannot rewrite the archive: {}", path.string(), msg);
  }
}

}  // namespace

void WriteStandinFiles(const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) ThrowInput("{}: cannot create the folder: {}", dir.string(), ec.message());
  for (Hand hand : {Hand::kRight, Hand::kLeft}) {
    const std::string side(HandName(hand));
    const auto model_path = dir / ("handrig_standin_" + side + ".npz");
    const auto mesh_path = dir / ("handrig_standin_mesh_" + side + ".npz");
    SaveHandModel(MakeStandinModel(hand), model_path);
    WriteManoNpz(MakeStandinMesh(hand), mesh_path);
    FixZipTimestamps(model_path);
    FixZipTimestamps(mesh_path);
  }
}

}  // namespace handrig
