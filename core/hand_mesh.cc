#include "core/hand_mesh.h"

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <sstream>

#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"
#include "core/log.h"
#include "core/npy.h"

namespace handrig {

namespace {

constexpr double kRootParentU32 = 4294967295.0;  // MANO's kintree_table root parent (2^32 - 1)
// Fingertip vertex ids of MANO's 778-vertex mesh (thumb, index, middle, ring, pinky).
constexpr std::array<int, kFingertips> kManopthTips = {745, 317, 444, 556, 673};
constexpr std::array<int, kFingertips> kManopthTipsLeft = {745, 317, 445, 556, 673};
constexpr std::array<int, kFingertips> kSmplxTips = {744, 320, 443, 554, 671};

std::string Shape(const std::vector<size_t>& shape) {
  std::string s = "(";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + ")";
}

const NpyArray& Get(const std::map<std::string, NpyArray>& arrays, const std::string& key, const std::string& what) {
  const auto it = arrays.find(key);
  if (it == arrays.end()) ThrowInput("{}: missing array '{}'", what, key);
  const NpyArray& a = it->second;
  if (a.descr == "|O") {
    ThrowInput("{}: array '{}' is a Python object (a pickled sparse matrix?); store it dense", what, key);
  }
  // Every dtype NpyArray::ToDoubles converts; any other is named here with the file and the key.
  static const char* kReadable[] = {"<f4", "<f8", "<i4", "<i8", "<u4", "<u8", "|u1", "<u1", "|b1", "<b1"};
  if (std::find(std::begin(kReadable), std::end(kReadable), a.descr) == std::end(kReadable))
    ThrowInput("{}: array '{}' has dtype '{}', which cannot be read as numbers (f4, f8, i4, i8, u1, u4, u8, b1)",
               what, key, a.descr);
  if (a.size() == 0) ThrowInput("{}: array '{}' is empty (shape {})", what, key, Shape(a.shape));
  return a;
}

std::vector<double> Values(const NpyArray& a, const std::string& key, const std::string& what) {
  std::vector<double> v = a.ToDoubles();
  for (double x : v) {
    if (!std::isfinite(x)) ThrowInput("{}: array '{}' holds a non-finite value", what, key);
  }
  return v;
}

void ExpectShape(const NpyArray& a, const std::string& key, const std::vector<size_t>& shape, const std::string& what) {
  if (a.shape != shape) ThrowInput("{}: array '{}' has shape {}, expected {}", what, key, Shape(a.shape), Shape(shape));
}

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

// Sum over the thumb's joints of their offsets along the palm normal computed as for a right hand:
// positive for a right hand (the thumb sits on the palm side), negative for a left one.
double Chirality(const std::vector<double>& joints16) {
  auto J = [&](int j) { return Eigen::Vector3d(joints16[j * 3], joints16[j * 3 + 1], joints16[j * 3 + 2]); };
  const Eigen::Vector3d normal = (J(1) - J(0)).cross(J(7) - J(0));
  double s = 0;
  for (int j = 13; j < 16; ++j) s += normal.dot(J(j) - J(0));
  return s;
}

std::vector<double> Regress(const std::vector<double>& reg, int V, const std::vector<double>& verts, int cols) {
  std::vector<double> out(static_cast<size_t>(kManoJoints) * cols, 0.0);
  for (int j = 0; j < kManoJoints; ++j) {
    for (int v = 0; v < V; ++v) {
      const double w = reg[static_cast<size_t>(j) * V + v];
      if (w == 0.0) continue;
      for (int c = 0; c < cols; ++c) out[j * cols + c] += w * verts[static_cast<size_t>(v) * cols + c];
    }
  }
  return out;
}

}  // namespace

void HandMesh::Finalize(const std::string& what) {
  const size_t V = num_vertices, B = num_betas;
  if (num_vertices <= 0) ThrowInput("{}: the mesh has no vertices", what);
  if (v_template.size() != V * 3) ThrowInput("{}: v_template must be {} x 3", what, V);
  if (shapedirs.size() != V * 3 * B) ThrowInput("{}: shapedirs must be {} x 3 x {}", what, V, B);
  if (j_regressor.size() != kManoJoints * V) ThrowInput("{}: J_regressor must be 16 x {}", what, V);
  if (weights.size() != V * kManoJoints) ThrowInput("{}: weights must be {} x 16", what, V);
  if (faces.size() % 3 != 0) ThrowInput("{}: f must be F x 3", what);
  for (int64_t f : faces) {
    if (f < 0 || f >= num_vertices) ThrowInput("{}: f refers to vertex {} of {}", what, f, V);
  }
  for (int t = 0; t < kFingertips; ++t) {
    if (tip_vertex_ids[t] < 0 || tip_vertex_ids[t] >= num_vertices) {
      ThrowInput("{}: fingertip vertex id {} is outside the mesh's {} vertices", what, tip_vertex_ids[t], V);
    }
  }
  if (!(hands_mean.empty() || hands_mean.size() == kHandPoseDims)) ThrowInput("{}: hands_mean must hold 45 values", what);
  if (hands_components.size() != static_cast<size_t>(num_pca) * kHandPoseDims) {
    ThrowInput("{}: hands_components must be k x 45", what);
  }
  regressor_rows.assign(kManoJoints, {});
  for (int j = 0; j < kManoJoints; ++j) {
    double sum = 0;
    for (size_t v = 0; v < V; ++v) {
      const double w = j_regressor[j * V + v];
      if (w != 0.0) regressor_rows[j].push_back({static_cast<int>(v), w});
      sum += w;
    }
    if (regressor_rows[j].empty() || std::abs(sum - 1.0) > 1e-3) {
      ThrowInput("{}: J_regressor row {} sums to {}, expected 1 (an affine combination of vertices)", what, j, sum);
    }
  }
  vertex_weights.assign(V, {});
  for (size_t v = 0; v < V; ++v) {
    double sum = 0;
    for (int j = 0; j < kManoJoints; ++j) {
      const double w = weights[v * kManoJoints + j];
      if (w != 0.0) vertex_weights[v].push_back({j, w});
      sum += w;
    }
    if (std::abs(sum - 1.0) > 1e-3) ThrowInput("{}: skinning weights of vertex {} sum to {}, expected 1", what, v, sum);
  }
}

void ManoReadOptions::Check() const {
  if (hand != "auto" && hand != "left" && hand != "right") ThrowInput("--hand: '{}' is not auto, left or right", hand);
  if (left_fix != "auto" && left_fix != "yes" && left_fix != "no") {
    ThrowInput("--left-fix: '{}' is not auto, yes or no", left_fix);
  }
  if (tips != "auto" && tips != "manopth" && tips != "smplx") {
    std::stringstream ss(tips);
    std::string item;
    int n = 0;
    while (std::getline(ss, item, ',')) {
      if (item.empty() || item.find_first_not_of("0123456789") != std::string::npos) {
        ThrowInput("--tips: '{}' is not auto, manopth, smplx or five vertex ids", tips);
      }
      ++n;
    }
    if (n != kFingertips) ThrowInput("--tips: '{}' does not hold five vertex ids", tips);
  }
}

void WriteManoNpz(const HandMesh& mesh, const std::filesystem::path& path) {
  const size_t V = mesh.num_vertices, B = mesh.num_betas;
  std::map<std::string, NpyArray> arrays;
  arrays["v_template"] = NpyArray::Float64({V, 3}, mesh.v_template);
  arrays["shapedirs"] = NpyArray::Float64({V, 3, B}, mesh.shapedirs);
  arrays["J_regressor"] = NpyArray::Float64({kManoJoints, V}, mesh.j_regressor);
  arrays["weights"] = NpyArray::Float64({V, kManoJoints}, mesh.weights);
  std::vector<int64_t> kintree(2 * kManoJoints);
  for (int j = 0; j < kManoJoints; ++j) {
    kintree[j] = j == 0 ? static_cast<int64_t>(kRootParentU32) : kManoParent[j];
    kintree[kManoJoints + j] = j;
  }
  arrays["kintree_table"] = NpyArray::Int64({2, kManoJoints}, kintree);
  if (!mesh.faces.empty()) arrays["f"] = NpyArray::Int64({mesh.faces.size() / 3, 3}, mesh.faces);
  arrays["tip_vertex_ids"] = NpyArray::Int64(
      {kFingertips}, std::vector<int64_t>(mesh.tip_vertex_ids.begin(), mesh.tip_vertex_ids.end()));
  arrays["is_left"] = NpyArray::Int64({1}, {mesh.hand == Hand::kLeft ? 1 : 0});
  if (!mesh.hands_mean.empty()) arrays["hands_mean"] = NpyArray::Float64({kHandPoseDims}, mesh.hands_mean);
  if (mesh.num_pca > 0) {
    arrays["hands_components"] =
        NpyArray::Float64({static_cast<size_t>(mesh.num_pca), kHandPoseDims}, mesh.hands_components);
  }
  WriteNpz(path, arrays);
}

HandMesh ReadManoNpz(const std::filesystem::path& path, const ManoReadOptions& options, ManoReadReport* report) {
  options.Check();
  const std::string what = path.string();
  ExpectFile(path, "MANO .npz");
  const auto arrays = ReadNpz(path);
  HandMesh mesh;
  mesh.name = path.stem().string();
  const NpyArray& vt = Get(arrays, "v_template", what);
  if (vt.shape.size() != 2 || vt.shape[1] != 3 || vt.shape[0] < kManoJoints) {
    ThrowInput("{}: array 'v_template' has shape {}, expected V x 3", what, Shape(vt.shape));
  }
  const size_t V = vt.shape[0];
  mesh.num_vertices = static_cast<int>(V);
  mesh.v_template = Values(vt, "v_template", what);
  const NpyArray& sd = Get(arrays, "shapedirs", what);
  if (sd.shape.size() != 3 || sd.shape[0] != V || sd.shape[1] != 3 || sd.shape[2] == 0) {
    ThrowInput("{}: array 'shapedirs' has shape {}, expected {} x 3 x B", what, Shape(sd.shape), V);
  }
  mesh.num_betas = static_cast<int>(sd.shape[2]);
  mesh.shapedirs = Values(sd, "shapedirs", what);
  const NpyArray& reg = Get(arrays, "J_regressor", what);
  ExpectShape(reg, "J_regressor", {kManoJoints, V}, what);
  mesh.j_regressor = Values(reg, "J_regressor", what);
  const NpyArray& w = Get(arrays, "weights", what);
  ExpectShape(w, "weights", {V, kManoJoints}, what);
  mesh.weights = Values(w, "weights", what);
  const NpyArray& kin = Get(arrays, "kintree_table", what);
  ExpectShape(kin, "kintree_table", {2, kManoJoints}, what);
  const auto kv = kin.ToDoubles();
  if (!(kv[0] == kRootParentU32 || kv[0] == -1.0)) {
    ThrowInput("{}: kintree_table's root parent is {}, expected 2^32-1 or -1", what, kv[0]);
  }
  for (int j = 1; j < kManoJoints; ++j) {
    if (kv[j] != kManoParent[j] || kv[kManoJoints + j] != j) {
      ThrowInput("{}: kintree_table is not MANO's kinematic tree (joint {} has parent {})", what, j, kv[j]);
    }
  }
  if (arrays.count("f")) {
    const NpyArray& f = Get(arrays, "f", what);
    if (f.shape.size() != 2 || f.shape[1] != 3) ThrowInput("{}: array 'f' has shape {}, expected F x 3", what, Shape(f.shape));
    for (double x : f.ToDoubles()) mesh.faces.push_back(CheckedInt<int64_t>(x, what + ": array 'f' (a vertex id)", 0,
                                                                          static_cast<int64_t>(V) - 1));
  }
  if (arrays.count("hands_mean")) {
    const NpyArray& hm = Get(arrays, "hands_mean", what);
    ExpectShape(hm, "hands_mean", {kHandPoseDims}, what);
    mesh.hands_mean = Values(hm, "hands_mean", what);
  }
  if (arrays.count("hands_components")) {
    const NpyArray& hc = Get(arrays, "hands_components", what);
    if (hc.shape.size() != 2 || hc.shape[1] != kHandPoseDims || hc.shape[0] > kHandPoseDims) {
      ThrowInput("{}: array 'hands_components' has shape {}, expected k x 45", what, Shape(hc.shape));
    }
    mesh.num_pca = static_cast<int>(hc.shape[0]);
    mesh.hands_components = Values(hc, "hands_components", what);
  }

  // Which hand.
  ManoReadReport rep;
  const std::vector<double> joints = Regress(mesh.j_regressor, mesh.num_vertices, mesh.v_template, 3);
  const double chirality = Chirality(joints);
  const std::string stem = Lower(path.stem().string());
  if (options.hand != "auto") {
    rep.hand = options.hand == "left" ? Hand::kLeft : Hand::kRight;
    rep.hand_source = "--hand";
  } else if (arrays.count("is_left")) {
    rep.hand = Get(arrays, "is_left", what).ToDoubles().at(0) != 0 ? Hand::kLeft : Hand::kRight;
    rep.hand_source = "is_left";
  } else if (stem.find("left") != std::string::npos) {
    rep.hand = Hand::kLeft;
    rep.hand_source = "file name";
  } else if (stem.find("right") != std::string::npos) {
    rep.hand = Hand::kRight;
    rep.hand_source = "file name";
  } else {
    rep.hand = chirality >= 0 ? Hand::kRight : Hand::kLeft;
    rep.hand_source = "chirality of the template";
  }
  if ((chirality >= 0) != (rep.hand == Hand::kRight)) {
    spdlog::warn("{}: read as the {} hand ({}), but the template's chirality is that of the other hand", what,
                 HandName(rep.hand), rep.hand_source);
  }
  mesh.hand = rep.hand;

  // Fingertip vertices.
  if (options.tips == "auto" && arrays.count("tip_vertex_ids")) {
    const auto ids = Get(arrays, "tip_vertex_ids", what).ToDoubles();
    if (ids.size() != kFingertips) ThrowInput("{}: array 'tip_vertex_ids' must hold 5 ids", what);
    for (int t = 0; t < kFingertips; ++t)
      mesh.tip_vertex_ids[t] = CheckedInt<int>(ids[t], what + ": array 'tip_vertex_ids'", 0, static_cast<int>(V) - 1);
  } else if (options.tips == "auto" || options.tips == "manopth") {
    mesh.tip_vertex_ids = rep.hand == Hand::kLeft ? kManopthTipsLeft : kManopthTips;
  } else if (options.tips == "smplx") {
    mesh.tip_vertex_ids = kSmplxTips;
  } else {
    std::stringstream ss(options.tips);
    std::string item;
    for (int t = 0; t < kFingertips && std::getline(ss, item, ','); ++t)
      mesh.tip_vertex_ids[t] = static_cast<int>(
          ParseInt(item, fmt::format("--tips (a vertex id of {}, which has {} vertices)", what, V), 0,
                   static_cast<int64_t>(V) - 1));
  }
  for (int t = 0; t < kFingertips; ++t)
    if (mesh.tip_vertex_ids[t] < 0 || mesh.tip_vertex_ids[t] >= static_cast<int>(V))
      ThrowInput("{}: fingertip vertex {} ({} tips) is outside the model's {} vertices", what, mesh.tip_vertex_ids[t],
                 options.tips, V);

  // The left-hand shapedirs fix: MANO's left model shipped with the right model's x component.
  if (rep.hand == Hand::kLeft && options.left_fix != "no") {
    const size_t B = mesh.num_betas;
    bool apply = options.left_fix == "yes";
    rep.left_fix_reason = apply ? "--left-fix yes" : "";
    if (!apply && !options.right_reference.empty()) {
      const auto right = ReadNpz(options.right_reference);
      const NpyArray& rsd = Get(right, "shapedirs", options.right_reference.string());
      ExpectShape(rsd, "shapedirs", sd.shape, options.right_reference.string());
      const auto r = rsd.ToDoubles();
      double diff = 0, norm = 0, mirrored = 0;
      for (size_t v = 0; v < V; ++v) {
        for (size_t b = 0; b < B; ++b) {
          const double lx = mesh.shapedirs[(v * 3) * B + b], rx = r[(v * 3) * B + b];
          diff += (lx - rx) * (lx - rx);
          mirrored += (lx + rx) * (lx + rx);
          norm += rx * rx;
        }
      }
      apply = diff <= 1e-6 * norm && mirrored > diff;
      rep.left_fix_reason = fmt::format("x components {} the right model's (relative difference {:.2e})",
                                        apply ? "equal" : "differ from", std::sqrt(diff / std::max(norm, 1e-300)));
    } else if (!apply) {
      // Without the right model: the first shape component of MANO is mostly overall size, which moves
      // vertices away from the centroid along all three axes alike. A flipped x column moves them inwards
      // along x while outwards along y and z.
      Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
      for (size_t v = 0; v < V; ++v) centroid += Eigen::Vector3d(&mesh.v_template[v * 3]);
      centroid /= static_cast<double>(V);
      double gain[3] = {0, 0, 0};
      for (size_t v = 0; v < V; ++v) {
        for (int a = 0; a < 3; ++a) gain[a] += mesh.shapedirs[(v * 3 + a) * B] * (mesh.v_template[v * 3 + a] - centroid[a]);
      }
      apply = gain[0] * gain[1] < 0 && gain[0] * gain[2] < 0;
      rep.left_fix_reason = fmt::format(
          "first shape component scales x {} y and z (gains {:.3g} {:.3g} {:.3g}); pass --right-npz to decide by "
          "comparison",
          apply ? "against" : "with", gain[0], gain[1], gain[2]);
    }
    if (apply) {
      for (size_t v = 0; v < V; ++v) {
        for (size_t b = 0; b < B; ++b) mesh.shapedirs[(v * 3) * B + b] = -mesh.shapedirs[(v * 3) * B + b];
      }
    }
    rep.left_fix_applied = apply;
  }
  mesh.Finalize(what);
  if (report != nullptr) *report = rep;
  return mesh;
}

HandModel CompressHandMesh(const HandMesh& mesh) {
  HR_CHECK(mesh.regressor_rows.size() == kManoJoints, "HandMesh::Finalize was not called");
  const int V = mesh.num_vertices, B = mesh.num_betas;
  HandModel model;
  model.name = mesh.name;
  model.hand = mesh.hand;
  model.num_betas = B;
  model.shape_basis.assign(static_cast<size_t>(kModelCoords) * B, 0.0);
  for (int j = 0; j < kManoJoints; ++j) {
    for (int a = 0; a < 3; ++a) {
      double r = 0;
      for (const auto& e : mesh.regressor_rows[j]) r += e.weight * mesh.v_template[e.index * 3 + a];
      model.rest[j * 3 + a] = r;
      for (int b = 0; b < B; ++b) {
        double s = 0;
        for (const auto& e : mesh.regressor_rows[j]) s += e.weight * mesh.shapedirs[(static_cast<size_t>(e.index) * 3 + a) * B + b];
        model.shape_basis[(j * 3 + a) * B + b] = s;
      }
    }
  }
  for (int t = 0; t < kFingertips; ++t) {
    const int v = mesh.tip_vertex_ids[t];
    HR_CHECK(v >= 0 && v < V, "tip vertex {} out of range", v);
    const int row = kManoJoints + t;
    for (int a = 0; a < 3; ++a) {
      model.rest[row * 3 + a] = mesh.v_template[v * 3 + a];
      for (int b = 0; b < B; ++b) {
        model.shape_basis[(row * 3 + a) * B + b] = mesh.shapedirs[(static_cast<size_t>(v) * 3 + a) * B + b];
      }
    }
  }
  model.tip_vertex_ids = mesh.tip_vertex_ids;
  model.hands_mean = mesh.hands_mean;
  model.hands_components = mesh.hands_components;
  model.num_pca = mesh.num_pca;
  model.Validate(mesh.name);
  return model;
}

}  // namespace handrig
