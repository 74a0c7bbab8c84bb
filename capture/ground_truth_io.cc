#include "capture/ground_truth_io.h"

#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

#include "capture/session_layout.h"
#include "core/error.h"
#include "core/npy.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

bool HasGroundTruth(const fs::path& dir) { return fs::is_directory(dir / GroundTruthDir()); }

namespace {

nlohmann::json ReadJson(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) ThrowInput("{}: cannot read ground truth", path.string());
  std::stringstream ss;
  ss << in.rdbuf();
  try {
    return nlohmann::json::parse(ss.str());
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: malformed JSON ({})", path.string(), e.what());
  }
}

// Reads an .npy and checks its shape; values as doubles.
std::vector<double> ReadArray(const fs::path& path, const std::vector<size_t>& shape) {
  std::ifstream in(path, std::ios::binary);
  if (!in) ThrowInput("{}: cannot read ground truth", path.string());
  std::stringstream ss;
  ss << in.rdbuf();
  const NpyArray a = DecodeNpy(ss.str(), path.string());
  if (a.shape != shape) {
    std::string want, got;
    for (auto s : shape) want += std::to_string(s) + " ";
    for (auto s : a.shape) got += std::to_string(s) + " ";
    ThrowInput("{}: shape ( {}) where ( {}) was expected", path.string(), got, want);
  }
  auto values = a.ToDoubles();
  return values;
}

void CheckFinite(const std::vector<double>& v, const fs::path& path) {
  for (size_t i = 0; i < v.size(); ++i)
    if (!std::isfinite(v[i])) ThrowInput("{}: value {} is not finite", path.string(), i);
}

template <typename T>
T Get(const nlohmann::json& j, const char* key, const fs::path& path) {
  if (!j.contains(key)) ThrowInput("{}: missing '{}'", path.string(), key);
  try {
    return j.at(key).get<T>();
  } catch (const nlohmann::json::exception&) {
    ThrowInput("{}: '{}' has the wrong type", path.string(), key);
  }
}

}  // namespace

void RegisterGroundTruth(Catalog& catalog, session_id_t session, const fs::path& dir) {
  const fs::path gt = dir / GroundTruthDir();
  if (!fs::is_directory(gt)) ThrowInput("{}: no ground_truth folder", dir.string());
  const fs::path truth_path = gt / "truth.json", cameras_path = gt / "cameras.json";
  const nlohmann::json truth = ReadJson(truth_path);
  const nlohmann::json cameras_doc = ReadJson(cameras_path);
  const int version = Get<int>(truth, "format_version", truth_path);
  if (version != 1) ThrowInput("{}: format_version {} is not supported (1)", truth_path.string(), version);
  const std::string sequence_name = Get<std::string>(truth, "sequence", truth_path);
  const size_t F = Get<size_t>(truth, "frames", truth_path);
  const size_t B = Get<size_t>(truth["models"], "num_betas", truth_path);

  // Cameras: matched by name with the session's, in the session's camera order.
  const auto session_cameras = catalog.Cameras(session);
  std::map<std::string, camera_id_t> id_of;
  for (const auto& c : session_cameras) id_of[c.name] = c.id;
  if (!cameras_doc.contains("cameras") || !cameras_doc["cameras"].is_array())
    ThrowInput("{}: missing 'cameras' list", cameras_path.string());
  const auto& cams = cameras_doc["cameras"];
  if (cams.size() != session_cameras.size())
    ThrowInput("{}: {} cameras where the session has {}", cameras_path.string(), cams.size(), session_cameras.size());
  std::vector<CameraParameters> params;
  std::vector<camera_id_t> camera_order;  // ground-truth camera index -> catalogue id
  for (const auto& c : cams) {
    const std::string name = Get<std::string>(c, "name", cameras_path);
    const auto it = id_of.find(name);
    if (it == id_of.end()) ThrowInput("{}: camera '{}' is not a camera of the session", cameras_path.string(), name);
    CameraParameters p;
    p.camera = it->second;
    p.model = Get<std::string>(c, "model", cameras_path);
    const auto intr = Get<std::vector<double>>(c, "intrinsics", cameras_path);
    const auto dist = Get<std::vector<double>>(c, "distortion", cameras_path);
    const auto q = Get<std::vector<double>>(c, "cam_from_world_quaternion", cameras_path);
    const auto t = Get<std::vector<double>>(c, "cam_from_world_translation", cameras_path);
    const int num_dist = NumDistortion(ParseLensModel(p.model, cameras_path.string() + ": camera '" + name + "'"));
    if (intr.size() != 4 || dist.size() != static_cast<size_t>(num_dist) || q.size() != 4 || t.size() != 3)
      ThrowInput("{}: camera '{}' has parameters of the wrong length", cameras_path.string(), name);
    for (int i = 0; i < 4; ++i) p.intrinsics[i] = intr[i];
    p.distortion = dist;
    p.cam_from_world.rotation = Eigen::Quaterniond(q[0], q[1], q[2], q[3]);
    if (std::abs(p.cam_from_world.rotation.norm() - 1.0) > 1e-6)
      ThrowInput("{}: camera '{}' rotation is not a unit quaternion", cameras_path.string(), name);
    p.cam_from_world.rotation.normalize();
    p.cam_from_world.translation = Eigen::Vector3d(t[0], t[1], t[2]);
    p.rms_px = 0.0;
    params.push_back(p);
    camera_order.push_back(p.camera);
  }
  const size_t C = params.size();

  const auto seq = catalog.FindSequence(sequence_name);
  if (!seq || seq->session != session)
    ThrowInput("{}: sequence '{}' is not registered for this session", truth_path.string(), sequence_name);
  const auto frames = catalog.Frames(seq->id);
  std::map<int64_t, frame_id_t> frame_of;
  for (const auto& f : frames) frame_of[f.index] = f.id;

  const auto joints = ReadArray(gt / "joints.npy", {F, size_t(kFrameJoints), 3});
  const auto betas = ReadArray(gt / "betas.npy", {2, B});
  const auto orient = ReadArray(gt / "global_orient.npy", {F, 2, 3});
  const auto pose = ReadArray(gt / "hand_pose.npy", {F, 2, 45});
  const auto trans = ReadArray(gt / "translation.npy", {F, 2, 3});
  const auto occlusion = ReadArray(gt / "occlusion.npy", {F, C, size_t(kFrameJoints)});
  CheckFinite(joints, gt / "joints.npy");
  CheckFinite(betas, gt / "betas.npy");
  CheckFinite(orient, gt / "global_orient.npy");
  CheckFinite(pose, gt / "hand_pose.npy");
  CheckFinite(trans, gt / "translation.npy");
  CheckFinite(occlusion, gt / "occlusion.npy");

  std::vector<GroundTruthFrame> gt_frames;
  std::vector<GroundTruthView> gt_views;
  for (size_t f = 0; f < F; ++f) {
    const auto it = frame_of.find(static_cast<int64_t>(f));
    if (it == frame_of.end()) continue;  // a frame no camera holds (a hole everywhere) has no catalogue row
    GroundTruthFrame g;
    g.frame = it->second;
    for (int k = 0; k < kFrameJoints * 3; ++k) g.joints[k] = static_cast<float>(joints[f * kFrameJoints * 3 + k]);
    for (int h = 0; h < 2; ++h) {
      HandParams& p = g.hands[h];
      p.betas.resize(B);
      for (size_t b = 0; b < B; ++b) p.betas[b] = static_cast<float>(betas[h * B + b]);
      for (int a = 0; a < 3; ++a) p.global_orient[a] = static_cast<float>(orient[(f * 2 + h) * 3 + a]);
      for (int a = 0; a < 45; ++a) p.hand_pose[a] = static_cast<float>(pose[(f * 2 + h) * 45 + a]);
      for (int a = 0; a < 3; ++a) p.translation[a] = static_cast<float>(trans[(f * 2 + h) * 3 + a]);
    }
    gt_frames.push_back(std::move(g));
    for (size_t c = 0; c < C; ++c) {
      GroundTruthView v;
      v.frame = it->second;
      v.camera = camera_order[c];
      for (int k = 0; k < kFrameJoints; ++k) v.occlusion[k] = static_cast<float>(occlusion[(f * C + c) * kFrameJoints + k]);
      gt_views.push_back(v);
    }
  }
  if (gt_frames.empty()) ThrowInput("{}: none of the {} ground-truth frames is a frame of sequence '{}'",
                                    truth_path.string(), F, sequence_name);

  auto tx = catalog.Begin();
  catalog.PutGroundTruthCameras(session, params);
  catalog.PutGroundTruthFrames(gt_frames);
  catalog.PutGroundTruthViews(gt_views);
  if (!catalog.LatestCalibration(session)) {
    CalibrationInfo info;
    info.session = session;
    info.method = "synthetic-truth";
    info.rms_px = 0.0;
    info.options_json = DumpJson({{"source", (gt / "cameras.json").string()}});
    catalog.AddCalibration(info, params);
  }
  tx.Commit();
}

}  // namespace handrig
