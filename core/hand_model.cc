#include "core/hand_model.h"

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cmath>

#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"
#include "core/npy.h"

namespace handrig {

namespace {

const NpyArray& Require(const std::map<std::string, NpyArray>& arrays, const std::string& key,
                        const std::vector<size_t>& shape, const std::string& what) {
  const auto it = arrays.find(key);
  if (it == arrays.end()) ThrowInput("{}: missing array '{}'", what, key);
  if (it->second.shape != shape) {
    std::string want, got;
    for (size_t s : shape) want += std::to_string(s) + " ";
    for (size_t s : it->second.shape) got += std::to_string(s) + " ";
    ThrowInput("{}: array '{}' has shape ({}), expected ({})", what, key, got, want);
  }
  return it->second;
}

std::vector<double> Finite(const NpyArray& a, const std::string& key, const std::string& what) {
  std::vector<double> v = a.ToDoubles();
  for (double x : v) {
    if (!std::isfinite(x)) ThrowInput("{}: array '{}' holds a non-finite value", what, key);
  }
  return v;
}

Eigen::Vector3d Row(const HandModel& m, int row) {
  return Eigen::Vector3d(m.rest[row * 3], m.rest[row * 3 + 1], m.rest[row * 3 + 2]);
}

}  // namespace

void HandModel::Validate(const std::string& what) const {
  if (num_betas < 0 || shape_basis.size() != static_cast<size_t>(kModelCoords) * num_betas) {
    ThrowInput("{}: shape basis holds {} values, expected {} x {}", what, shape_basis.size(), kModelCoords, num_betas);
  }
  if (!(hands_mean.empty() || hands_mean.size() == kHandPoseDims)) {
    ThrowInput("{}: hands_mean holds {} values, expected {}", what, hands_mean.size(), kHandPoseDims);
  }
  if (num_pca < 0 || num_pca > kHandPoseDims ||
      hands_components.size() != static_cast<size_t>(num_pca) * kHandPoseDims) {
    ThrowInput("{}: hands_components holds {} values, expected {} x {}", what, hands_components.size(), num_pca,
               kHandPoseDims);
  }
  for (double v : rest) {
    if (!std::isfinite(v)) ThrowInput("{}: rest joints hold a non-finite value", what);
  }
  for (double v : shape_basis) {
    if (!std::isfinite(v)) ThrowInput("{}: shape basis holds a non-finite value", what);
  }
  // Bones of zero length make the kinematics meaningless.
  for (int j = 1; j < kModelRows; ++j) {
    if ((Row(*this, j) - Row(*this, kMano21Parent[j])).norm() < 1e-4) {
      ThrowInput("{}: rest joint {} coincides with its parent", what, j);
    }
  }
}

void SaveHandModel(const HandModel& model, const std::filesystem::path& path) {
  model.Validate(path.string());
  const size_t B = model.num_betas;
  std::vector<double> j_template(model.rest.begin(), model.rest.begin() + kManoJoints * 3);
  std::vector<double> tip_template(model.rest.begin() + kManoJoints * 3, model.rest.end());
  std::vector<double> j_basis(model.shape_basis.begin(), model.shape_basis.begin() + kManoJoints * 3 * B);
  std::vector<double> tip_basis(model.shape_basis.begin() + kManoJoints * 3 * B, model.shape_basis.end());
  std::vector<int64_t> kintree(2 * kManoJoints);
  for (int j = 0; j < kManoJoints; ++j) {
    kintree[j] = kManoParent[j];
    kintree[kManoJoints + j] = j;
  }
  std::map<std::string, NpyArray> arrays;
  arrays["format_version"] = NpyArray::Int64({1}, {kHandModelFormatVersion});
  arrays["is_left"] = NpyArray::Int64({1}, {model.hand == Hand::kLeft ? 1 : 0});
  arrays["J_template"] = NpyArray::Float64({kManoJoints, 3}, j_template);
  arrays["J_shapedirs"] = NpyArray::Float64({kManoJoints, 3, B}, j_basis);
  arrays["tip_template"] = NpyArray::Float64({kFingertips, 3}, tip_template);
  arrays["tip_shapedirs"] = NpyArray::Float64({kFingertips, 3, B}, tip_basis);
  arrays["kintree_table"] = NpyArray::Int64({2, kManoJoints}, kintree);
  arrays["tip_parents"] = NpyArray::Int64({kFingertips}, std::vector<int64_t>(kTipParent.begin(), kTipParent.end()));
  arrays["tip_vertex_ids"] =
      NpyArray::Int64({kFingertips}, std::vector<int64_t>(model.tip_vertex_ids.begin(), model.tip_vertex_ids.end()));
  if (!model.hands_mean.empty()) arrays["hands_mean"] = NpyArray::Float64({kHandPoseDims}, model.hands_mean);
  if (model.num_pca > 0) {
    arrays["hands_components"] =
        NpyArray::Float64({static_cast<size_t>(model.num_pca), kHandPoseDims}, model.hands_components);
  }
  WriteNpz(path, arrays);
}

HandModel LoadHandModel(const std::filesystem::path& path) {
  const std::string what = path.string();
  ExpectFile(path, "hand model");
  const auto arrays = ReadNpz(path);
  const auto version = Finite(Require(arrays, "format_version", {1}, what), "format_version", what);
  if (version[0] != kHandModelFormatVersion) {
    ThrowInput("{}: hand model format version {} is not supported (this build reads {})", what, version[0],
               kHandModelFormatVersion);
  }
  HandModel model;
  model.name = path.stem().string();
  model.hand = Finite(Require(arrays, "is_left", {1}, what), "is_left", what)[0] != 0 ? Hand::kLeft : Hand::kRight;
  const auto shp = arrays.find("J_shapedirs");
  if (shp == arrays.end()) ThrowInput("{}: missing array 'J_shapedirs'", what);
  if (shp->second.shape.size() != 3) ThrowInput("{}: array 'J_shapedirs' must have 3 dimensions", what);
  const size_t B = shp->second.shape[2];
  model.num_betas = static_cast<int>(B);
  const auto jt = Finite(Require(arrays, "J_template", {kManoJoints, 3}, what), "J_template", what);
  const auto tt = Finite(Require(arrays, "tip_template", {kFingertips, 3}, what), "tip_template", what);
  const auto jb = Finite(Require(arrays, "J_shapedirs", {kManoJoints, 3, B}, what), "J_shapedirs", what);
  const auto tb = Finite(Require(arrays, "tip_shapedirs", {kFingertips, 3, B}, what), "tip_shapedirs", what);
  std::copy(jt.begin(), jt.end(), model.rest.begin());
  std::copy(tt.begin(), tt.end(), model.rest.begin() + kManoJoints * 3);
  model.shape_basis = jb;
  model.shape_basis.insert(model.shape_basis.end(), tb.begin(), tb.end());
  const auto kin = Require(arrays, "kintree_table", {2, kManoJoints}, what).ToDoubles();
  for (int j = 1; j < kManoJoints; ++j) {
    if (kin[j] != kManoParent[j]) ThrowInput("{}: kintree_table is not MANO's kinematic tree (joint {})", what, j);
  }
  const auto tips = Require(arrays, "tip_parents", {kFingertips}, what).ToDoubles();
  for (int t = 0; t < kFingertips; ++t) {
    if (tips[t] != kTipParent[t]) ThrowInput("{}: tip_parents[{}] is {}, expected {}", what, t, tips[t], kTipParent[t]);
  }
  if (arrays.count("tip_vertex_ids")) {
    const auto ids = Require(arrays, "tip_vertex_ids", {kFingertips}, what).ToDoubles();
    for (int t = 0; t < kFingertips; ++t)
      model.tip_vertex_ids[t] = CheckedInt<int>(ids[t], what + ": array 'tip_vertex_ids'", -1);
  }
  if (arrays.count("hands_mean")) {
    model.hands_mean = Finite(Require(arrays, "hands_mean", {kHandPoseDims}, what), "hands_mean", what);
  }
  if (arrays.count("hands_components")) {
    const auto& c = arrays.at("hands_components");
    if (c.shape.size() != 2 || c.shape[1] != kHandPoseDims || c.shape[0] > kHandPoseDims) {
      ThrowInput("{}: array 'hands_components' must be k x 45", what);
    }
    model.num_pca = static_cast<int>(c.shape[0]);
    model.hands_components = Finite(c, "hands_components", what);
  }
  model.Validate(what);
  return model;
}

HandModel MirrorHandModel(const HandModel& model) {
  HandModel m = model;
  m.hand = model.hand == Hand::kLeft ? Hand::kRight : Hand::kLeft;
  const std::string from = model.hand == Hand::kLeft ? "left" : "right";
  const std::string to = model.hand == Hand::kLeft ? "right" : "left";
  if (const auto pos = m.name.rfind(from); pos != std::string::npos) m.name.replace(pos, from.size(), to);
  const int B = model.num_betas;
  for (int r = 0; r < kModelRows; ++r) {
    m.rest[r * 3] = -model.rest[r * 3];
    for (int b = 0; b < B; ++b) m.shape_basis[(r * 3) * B + b] = -model.shape_basis[(r * 3) * B + b];
  }
  // A mirrored pose negates the y and z axis-angle components, so the PCA of the mirrored hand does too.
  if (!m.hands_mean.empty()) {
    for (int j = 0; j < kManoJoints - 1; ++j) MirrorAxisAngle(&m.hands_mean[j * 3]);
  }
  for (int c = 0; c < m.num_pca; ++c) {
    for (int j = 0; j < kManoJoints - 1; ++j) MirrorAxisAngle(&m.hands_components[c * kHandPoseDims + j * 3]);
  }
  return m;
}

std::array<double, kJointsPerHand - 1> BoneLengths(const HandModel& model, const double* betas) {
  double rest[kModelCoords];
  ShapedRest(model, betas, rest);
  // Mediapipe order of the MANO-21 rows.
  std::array<double, kJointsPerHand - 1> lengths{};
  const auto bones = Bones();
  for (size_t b = 0; b < bones.size(); ++b) {
    const int p = kMediapipeFromMano21[bones[b].parent];
    const int c = kMediapipeFromMano21[bones[b].child];
    double s = 0;
    for (int a = 0; a < 3; ++a) s += (rest[c * 3 + a] - rest[p * 3 + a]) * (rest[c * 3 + a] - rest[p * 3 + a]);
    lengths[b] = std::sqrt(s);
  }
  return lengths;
}

JointAxes RestJointAxes(const HandModel& model, int mano_joint) {
  HR_CHECK(mano_joint >= 0 && mano_joint < kManoJoints, "MANO joint {} out of range", mano_joint);
  const Eigen::Vector3d wrist = Row(model, 0);
  // (index1 - wrist) x (pinky1 - wrist) is the palm normal (pointing out of the palm) of a right hand;
  // mirroring flips a cross product, hence the sign for the left hand.
  Eigen::Vector3d palm_normal = (Row(model, 1) - wrist).cross(Row(model, 7) - wrist).normalized();
  if (model.hand == Hand::kLeft) palm_normal = -palm_normal;
  int child = -1;
  for (int r = 0; r < kModelRows; ++r) {
    if (kMano21Parent[r] == mano_joint) {
      child = r;
      break;
    }
  }
  // The wrist has several children; its "bone" is the one to the middle finger's base.
  if (mano_joint == 0) child = 4;
  const Eigen::Vector3d twist = (Row(model, child) - Row(model, mano_joint)).normalized();
  Eigen::Vector3d flexion = twist.cross(palm_normal);
  flexion.normalize();
  const Eigen::Vector3d abduction = twist.cross(flexion).normalized();
  JointAxes axes;
  for (int a = 0; a < 3; ++a) {
    axes.flexion[a] = flexion[a];
    axes.abduction[a] = abduction[a];
    axes.twist[a] = twist[a];
  }
  return axes;
}

}  // namespace handrig
