#include "core/evaluate.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <map>

#include "core/catalog_runs.h"
#include "core/error.h"

namespace handrig {

void EvaluateOptions::Check() const {
  if (session.empty()) ThrowInput("--session: a session name is required");
  CheckName(session, "--session");
  if (!sequence.empty()) CheckName(sequence, "--sequence");
  if (!(pck_threshold_mm > 0) || !std::isfinite(pck_threshold_mm))
    ThrowInput("--pck-mm: {} must be a positive number of millimetres", pck_threshold_mm);
}

namespace {

// Errors of one joint slot (0..41) and of all slots together.
class JointErrors {
 public:
  explicit JointErrors(double pck_mm) : pck_mm_(pck_mm), per_joint_(kFrameJoints) {}

  void AddMissing() { ++missing_; }
  void Add(int joint, double error_mm) {
    per_joint_[joint].push_back(error_mm);
    all_.push_back(error_mm);
  }
  int64_t evaluated() const { return static_cast<int64_t>(all_.size()); }

  nlohmann::json Summary() const {
    nlohmann::json s = nlohmann::json::object();
    const int64_t total = evaluated() + missing_;
    s["joints_evaluated"] = evaluated();
    s["joints_missing"] = missing_;
    s["coverage"] = total > 0 ? nlohmann::json(double(evaluated()) / total) : nlohmann::json(nullptr);
    s["mpjpe_mm"] = Mean(all_);
    s["median_mm"] = Quantile(all_, 0.5);
    s["p95_mm"] = Quantile(all_, 0.95);
    s["max_mm"] = all_.empty() ? nlohmann::json(nullptr) : nlohmann::json(*std::max_element(all_.begin(), all_.end()));
    const auto within = std::count_if(all_.begin(), all_.end(), [&](double e) { return e <= pck_mm_; });
    s["pck"] = total > 0 ? nlohmann::json(double(within) / total) : nlohmann::json(nullptr);
    s["pck_threshold_mm"] = pck_mm_;
    nlohmann::json per_joint = nlohmann::json::array();
    std::vector<double> hand_errors[2];
    for (int j = 0; j < kFrameJoints; ++j) {
      per_joint.push_back(Mean(per_joint_[j]));
      auto& h = hand_errors[j / kJointsPerHand];
      h.insert(h.end(), per_joint_[j].begin(), per_joint_[j].end());
    }
    s["per_joint_mm"] = per_joint;
    s["per_hand_mm"] = {{"left", Mean(hand_errors[0])}, {"right", Mean(hand_errors[1])}};
    return s;
  }

  static nlohmann::json Mean(const std::vector<double>& v) {
    if (v.empty()) return nullptr;
    double sum = 0;
    for (double x : v) sum += x;
    return sum / v.size();
  }
  static nlohmann::json Quantile(std::vector<double> v, double q) {
    if (v.empty()) return nullptr;
    const size_t k = std::min(v.size() - 1, static_cast<size_t>(std::floor(q * (v.size() - 1) + 0.5)));
    std::nth_element(v.begin(), v.begin() + k, v.end());
    return v[k];
  }

 private:
  double pck_mm_;
  int64_t missing_ = 0;
  std::vector<std::vector<double>> per_joint_;
  std::vector<double> all_;
};

double DistanceMm(const float* a, const float* b) {
  const double dx = double(a[0]) - b[0], dy = double(a[1]) - b[1], dz = double(a[2]) - b[2];
  return 1000.0 * std::sqrt(dx * dx + dy * dy + dz * dz);
}

bool Finite3(const float* p) { return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]); }

Eigen::Matrix3d RotationOf(const float* axis_angle) {
  const Eigen::Vector3d v(axis_angle[0], axis_angle[1], axis_angle[2]);
  const double angle = v.norm();
  if (angle < 1e-12) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, v / angle).toRotationMatrix();
}

// Angle of the relative rotation between two axis-angle vectors, in degrees.
double AngleBetweenDeg(const float* a, const float* b) {
  const Eigen::Matrix3d r = RotationOf(a).transpose() * RotationOf(b);
  const double c = std::clamp((r.trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / 3.14159265358979323846;
}

nlohmann::json MedianMax(std::vector<double> v) {
  if (v.empty()) return nullptr;
  const double max = *std::max_element(v.begin(), v.end());
  return {{"median", JointErrors::Quantile(std::move(v), 0.5)}, {"max", max}};
}

// The estimate lives in its own world frame (a reference camera's, the board's): the similarity carrying the newest
// calibration's camera centres onto the true ones. Identity for the synthetic truth itself.
struct WorldAlignment {
  bool applied = false;
  Eigen::Matrix3d sR = Eigen::Matrix3d::Identity();  // scale * rotation
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double scale = 1.0;
  void Apply(const float* in, float* out) const {
    const Eigen::Vector3d p = sR * Eigen::Vector3d(in[0], in[1], in[2]) + t;
    for (int c = 0; c < 3; ++c) out[c] = static_cast<float>(p[c]);
  }
};

nlohmann::json EvaluateCalibration(const Catalog& catalog, session_id_t session, WorldAlignment* alignment) {
  const auto truth = catalog.GroundTruthCameras(session);
  const auto latest = catalog.LatestCalibration(session);
  if (truth.empty() || !latest) return nullptr;
  const auto estimated = catalog.CalibrationCameras(latest->id);
  std::map<int64_t, const CameraParameters*> truth_of;
  for (const auto& t : truth) truth_of[t.camera.value] = &t;
  std::vector<std::pair<const CameraParameters*, const CameraParameters*>> pairs;  // estimated, true
  for (const auto& e : estimated)
    if (auto it = truth_of.find(e.camera.value); it != truth_of.end()) pairs.push_back({&e, it->second});
  if (pairs.size() < 3) return nullptr;
  // The estimate lives in its own world frame (e.g. the board's): align its camera centres to the true ones
  // with a similarity transform before comparing.
  Eigen::Matrix3Xd src(3, pairs.size()), dst(3, pairs.size());
  for (size_t i = 0; i < pairs.size(); ++i) {
    src.col(i) = pairs[i].first->cam_from_world.Inverse().translation;
    dst.col(i) = pairs[i].second->cam_from_world.Inverse().translation;
  }
  const Eigen::Matrix4d true_from_est = Eigen::umeyama(src, dst, true);
  const Eigen::Matrix3d sR = true_from_est.topLeftCorner<3, 3>();
  const double scale = std::cbrt(sR.determinant());
  const Eigen::Matrix3d R = sR / scale;
  if (latest->method != "synthetic-truth") {
    alignment->applied = true;
    alignment->sR = sR;
    alignment->R = R;
    alignment->t = true_from_est.topRightCorner<3, 1>();
    alignment->scale = scale;
  }
  std::vector<double> centre_mm, rotation_deg, focal_rel;
  for (size_t i = 0; i < pairs.size(); ++i) {
    const Eigen::Vector3d c = sR * src.col(i) + true_from_est.topRightCorner<3, 1>();
    centre_mm.push_back(1000.0 * (c - dst.col(i)).norm());
    // world_from_cam of the estimate, carried into the true world: R * R_est^T; compare with R_true^T.
    const Eigen::Matrix3d est_world_from_cam = R * pairs[i].first->cam_from_world.rotation.toRotationMatrix().transpose();
    const Eigen::Matrix3d true_cam_from_world = pairs[i].second->cam_from_world.rotation.toRotationMatrix();
    const Eigen::Matrix3d diff = true_cam_from_world * est_world_from_cam;
    rotation_deg.push_back(std::acos(std::clamp((diff.trace() - 1.0) / 2.0, -1.0, 1.0)) * 180.0 / 3.14159265358979323846);
    focal_rel.push_back(std::abs(pairs[i].first->intrinsics[0] / pairs[i].second->intrinsics[0] - 1.0));
  }
  return {{"version", latest->version},       {"method", latest->method},
          {"cameras", pairs.size()},          {"scale", scale},
          {"centre_mm", MedianMax(centre_mm)}, {"rotation_deg", MedianMax(rotation_deg)},
          {"focal_rel", MedianMax(focal_rel)}};
}

}  // namespace

nlohmann::json EvaluateSession(const Catalog& catalog, const EvaluateOptions& options) {
  options.Check();
  const auto session = catalog.FindSession(options.session);
  if (!session) ThrowInput("{}: no session named '{}'", catalog.path().string(), options.session);
  std::vector<SequenceInfo> sequences;
  for (const auto& s : catalog.Sequences(session->id))
    if (options.sequence.empty() || s.name == options.sequence) sequences.push_back(s);
  if (!options.sequence.empty() && sequences.empty())
    ThrowInput("{}: session '{}' has no sequence named '{}'", catalog.path().string(), options.session,
               options.sequence);
  // 3D joints of a triangulation that did not complete are a mix of two runs: not scored (core/catalog_runs.h).
  RefuseUnfinishedRuns(catalog, sequences, "handrig-catalog evaluate", {"triangulate"});

  // 3D results live in the world frame of the calibration they were made with (the newest): compare them in the
  // true world after the similarity that aligns that calibration's cameras to the true ones.
  WorldAlignment align;
  const nlohmann::json calibration_summary = EvaluateCalibration(catalog, session->id, &align);

  JointErrors k3d_errors(options.pck_threshold_mm), fit_errors(options.pck_threshold_mm);
  int64_t gt_frames = 0, k3d_frames = 0, fit_rows = 0;
  std::vector<double> betas_abs, orient_deg, pose_deg, translation_mm;
  nlohmann::json evaluated_sequences = nlohmann::json::array();
  for (const auto& seq : sequences) {
    const auto truth = catalog.GroundTruthOfSequence(seq.id);
    if (truth.empty()) continue;
    evaluated_sequences.push_back(seq.name);
    gt_frames += static_cast<int64_t>(truth.size());
    std::map<int64_t, const GroundTruthFrame*> truth_of;
    for (const auto& t : truth) truth_of[t.frame.value] = &t;

    for (const auto& row : catalog.Keypoints3dOfSequence(seq.id)) {
      const auto it = truth_of.find(row.frame.value);
      if (it == truth_of.end()) continue;
      ++k3d_frames;
      for (int j = 0; j < kFrameJoints; ++j) {
        const float* gt = &it->second->joints[j * 3];
        if (!Finite3(gt)) continue;
        float est[3];
        align.Apply(&row.joints[j * 5], est);
        if (Finite3(est)) k3d_errors.Add(j, DistanceMm(est, gt));
        else k3d_errors.AddMissing();
      }
    }

    for (const auto& fit : catalog.HandFitsOfSequence(seq.id)) {
      const auto it = truth_of.find(fit.frame.value);
      if (it == truth_of.end()) continue;
      ++fit_rows;
      const int h = static_cast<int>(fit.hand);
      for (int j = 0; j < kJointsPerHand; ++j) {
        const int slot = h * kJointsPerHand + j;
        const float* gt = &it->second->joints[slot * 3];
        if (!Finite3(gt)) continue;
        float est[3];
        align.Apply(&fit.joints[j * 3], est);
        if (Finite3(est)) fit_errors.Add(slot, DistanceMm(est, gt));
        else fit_errors.AddMissing();
      }
      const HandParams& gt = it->second->hands[h];
      const size_t nb = std::min(gt.betas.size(), fit.params.betas.size());
      for (size_t b = 0; b < nb; ++b)
        if (std::isfinite(fit.params.betas[b])) betas_abs.push_back(std::abs(fit.params.betas[b] - gt.betas[b]));
      if (Finite3(fit.params.global_orient.data())) {
        // The global rotation carried into the true world: R * R_fit.
        const Eigen::AngleAxisd aa(align.R * RotationOf(fit.params.global_orient.data()));
        const Eigen::Vector3d v = aa.axis() * aa.angle();
        const float orient[3] = {static_cast<float>(v.x()), static_cast<float>(v.y()), static_cast<float>(v.z())};
        orient_deg.push_back(AngleBetweenDeg(orient, gt.global_orient.data()));
      }
      for (int m = 0; m < 15; ++m)
        if (Finite3(&fit.params.hand_pose[m * 3]))
          pose_deg.push_back(AngleBetweenDeg(&fit.params.hand_pose[m * 3], &gt.hand_pose[m * 3]));
      // MANO's translation does not carry through a change of world frame on its own (it pairs with the rotation
      // about the wrist), so it is compared only when no alignment was needed.
      if (!align.applied && Finite3(fit.params.translation.data()))
        translation_mm.push_back(DistanceMm(fit.params.translation.data(), gt.translation.data()));
    }
  }
  if (gt_frames == 0)
    ThrowInput("{}: session '{}' has no ground truth (only synthetic sessions can be evaluated)",
               catalog.path().string(), options.session);

  nlohmann::json summary = {{"session", options.session},
                            {"sequences", evaluated_sequences},
                            {"ground_truth_frames", gt_frames}};
  if (k3d_frames > 0) {
    summary["keypoints3d"] = k3d_errors.Summary();
    summary["keypoints3d"]["frames"] = k3d_frames;
  } else {
    summary["keypoints3d"] = nullptr;
  }
  if (fit_rows > 0) {
    auto s = fit_errors.Summary();
    s["fits"] = fit_rows;
    s["betas_mae"] = JointErrors::Mean(betas_abs);
    s["global_orient_deg"] = JointErrors::Mean(orient_deg);
    s["hand_pose_deg"] = JointErrors::Mean(pose_deg);
    s["translation_mm"] = JointErrors::Mean(translation_mm);
    summary["hand_fits"] = s;
  } else {
    summary["hand_fits"] = nullptr;
  }
  summary["calibration"] = calibration_summary;
  summary["world_alignment"] =
      align.applied ? nlohmann::json{{"applied", true}, {"scale", align.scale}, {"note", "3D results compared after the "
                                     "similarity aligning the newest calibration's camera centres to the true ones"}}
                    : nlohmann::json{{"applied", false}};
  return summary;
}

}  // namespace handrig
