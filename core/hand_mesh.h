// The full vertex-level hand model (MANO's layout: template mesh, shape blend shapes, joint regressor,
// skinning weights), its reading from a MANO .npz, its compression to the joints-only HandModel, and its
// forward kinematics (linear blend skinning). Format: docs/hand-model.md.
#pragma once

#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/hand_model.h"

namespace handrig {

struct HandMesh {
  std::string name;
  Hand hand = Hand::kRight;
  int num_vertices = 0;
  int num_betas = 0;
  std::vector<double> v_template;   // V x 3, metres
  std::vector<double> shapedirs;    // V x 3 x B
  std::vector<double> j_regressor;  // 16 x V (dense)
  std::vector<double> weights;      // V x 16 skinning weights, rows sum to 1
  std::vector<int64_t> faces;       // F x 3 vertex ids (may be empty)
  std::array<int, kFingertips> tip_vertex_ids{};  // thumb, index, middle, ring, pinky
  std::vector<double> hands_mean;        // 45 or empty
  std::vector<double> hands_components;  // num_pca x 45
  int num_pca = 0;

  // Sparse views of j_regressor and weights (nonzero entries), filled by Finalize().
  struct Entry {
    int index;
    double weight;
  };
  std::vector<std::vector<Entry>> regressor_rows;  // 16 rows of (vertex, weight)
  std::vector<std::vector<Entry>> vertex_weights;  // V rows of (joint, weight)

  // Checks sizes and values (InputError naming `what`) and builds the sparse views.
  void Finalize(const std::string& what);
};

// Writes the mesh with MANO's npz keys (v_template, shapedirs, J_regressor, weights, kintree_table, f,
// hands_mean, hands_components) plus `tip_vertex_ids` and `is_left`.
void WriteManoNpz(const HandMesh& mesh, const std::filesystem::path& path);

struct ManoReadOptions {
  std::string hand = "auto";      // auto | left | right (auto: the file name, else the mesh's chirality)
  std::string left_fix = "auto";  // auto | yes | no: negate shapedirs[:,0,:] of a left model
  std::filesystem::path right_reference;  // the right model, to decide the left fix by comparison
  std::string tips = "auto";      // auto | manopth | smplx | five comma-separated vertex ids
  void Check() const;
};

struct ManoReadReport {
  Hand hand = Hand::kRight;
  std::string hand_source;  // how the hand was decided
  bool left_fix_applied = false;
  std::string left_fix_reason;
};

// Reads a MANO .npz (formats.md keys; posedirs, J and f are optional and posedirs is ignored: joints do
// not depend on it). Throws InputError naming the file and the key on any inconsistency.
HandMesh ReadManoNpz(const std::filesystem::path& path, const ManoReadOptions& options = {},
                     ManoReadReport* report = nullptr);

// The compressed model: J_template = J_regressor·v_template, joint basis = J_regressor·shapedirs, tips
// = the tip vertices' rows. Exact for the joints; the tips move rigidly with their distal joint, which
// equals the mesh's skinning when the tip vertices are weighted fully to that joint.
HandModel CompressHandMesh(const HandMesh& mesh);

// Full-mesh forward kinematics, the reference for the compressed path: shape blend of every vertex,
// joints by the regressor, joint transforms, linear blend skinning of every vertex, tips from the
// posed vertices. Writes the 21 joints in Mediapipe order (63) and, when `vertices_out` is given, the
// posed vertices (V x 3). The shape may have its own scalar S (double when β is held fixed, or T).
template <typename T, typename S>
void MeshForwardKinematics(const HandMesh& mesh, const S* betas, const T* global_orient, const T* hand_pose,
                           const T* translation, T* joints_out, T* vertices_out = nullptr) {
  using namespace hand_model_internal;
  const int V = mesh.num_vertices;
  const int B = mesh.num_betas;
  std::vector<S> shaped(static_cast<size_t>(V) * 3);
  for (int i = 0; i < V * 3; ++i) {
    S v = S(mesh.v_template[i]);
    const double* row = mesh.shapedirs.data() + static_cast<size_t>(i) * B;
    for (int b = 0; b < B; ++b) v += row[b] * betas[b];
    shaped[i] = v;
  }
  S rest[kModelCoords];
  for (int j = 0; j < kManoJoints; ++j) {
    for (int a = 0; a < 3; ++a) rest[j * 3 + a] = S(0.0);
    for (const auto& e : mesh.regressor_rows[j]) {
      for (int a = 0; a < 3; ++a) rest[j * 3 + a] += e.weight * shaped[e.index * 3 + a];
    }
  }
  for (int t = 0; t < kFingertips; ++t) {
    for (int a = 0; a < 3; ++a) rest[(kManoJoints + t) * 3 + a] = shaped[mesh.tip_vertex_ids[t] * 3 + a];
  }
  T rot[kManoJoints][9];
  T pos[kManoJoints][3];
  PoseJointTransforms(rest, global_orient, hand_pose, rot, pos);
  std::vector<T> posed_storage;
  T* posed = vertices_out;
  if (posed == nullptr) {
    posed_storage.resize(static_cast<size_t>(V) * 3);
    posed = posed_storage.data();
  }
  for (int i = 0; i < V; ++i) {
    T p[3] = {T(0.0), T(0.0), T(0.0)};
    for (const auto& e : mesh.vertex_weights[i]) {
      S local[3];
      T moved[3];
      for (int a = 0; a < 3; ++a) local[a] = shaped[i * 3 + a] - rest[e.index * 3 + a];
      MatVec3(rot[e.index], local, moved);
      for (int a = 0; a < 3; ++a) p[a] += e.weight * (moved[a] + pos[e.index][a]);
    }
    for (int a = 0; a < 3; ++a) posed[i * 3 + a] = p[a] + translation[a];
  }
  T mano21[kModelRows][3];
  for (int j = 0; j < kManoJoints; ++j) {
    for (int a = 0; a < 3; ++a) mano21[j][a] = pos[j][a] + translation[a];
  }
  for (int t = 0; t < kFingertips; ++t) {
    for (int a = 0; a < 3; ++a) mano21[kManoJoints + t][a] = posed[mesh.tip_vertex_ids[t] * 3 + a];
  }
  for (int i = 0; i < kJointsPerHand; ++i) {
    for (int a = 0; a < 3; ++a) joints_out[i * 3 + a] = mano21[kMediapipeFromMano21[i]][a];
  }
}

}  // namespace handrig
