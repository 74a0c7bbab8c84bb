#include "capture/synth/detector.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.h"

namespace handrig {

void DetectorOptions::Check() const {
  if (!(noise_px >= 0 && noise_px <= 100)) ThrowInput("--noise-px: {} must be in [0, 100]", noise_px);
  if (!(outlier_rate >= 0 && outlier_rate <= 1)) ThrowInput("--outlier-rate: {} must be in [0, 1]", outlier_rate);
  if (!(outlier_confident >= 0 && outlier_confident <= 1))
    ThrowInput("--outlier-confident: {} must be in [0, 1]", outlier_confident);
  if (!(swap_rate >= 0 && swap_rate <= 1)) ThrowInput("--swap-rate: {} must be in [0, 1]", swap_rate);
  if (!(miss_rate >= 0 && miss_rate <= 1)) ThrowInput("--miss-rate: {} must be in [0, 1]", miss_rate);
  if (format != "legacy" && format != "tasks") ThrowInput("--detections-format: '{}' is not legacy or tasks", format);
}

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

Eigen::Vector3d JointAt(const double* joints42, int k) {
  return {joints42[k * 3], joints42[k * 3 + 1], joints42[k * 3 + 2]};
}

double Round6(double v) { return std::round(v * 1e6) / 1e6; }
double Round5(double v) { return std::round(v * 1e5) / 1e5; }
double Round4(double v) { return std::round(v * 1e4) / 1e4; }

}  // namespace

std::array<float, kFrameJoints> JointOcclusion(const Camera& camera, const double* joints42,
                                               const std::vector<Capsule>& capsules) {
  std::array<float, kFrameJoints> occlusion{};
  const Eigen::Vector3d centre = camera.Center();
  for (int k = 0; k < kFrameJoints; ++k) {
    const int hand = k / kJointsPerHand, j = k % kJointsPerHand;
    const Eigen::Vector3d p = JointAt(joints42, k);
    const Eigen::Vector3d view = (p - centre).normalized();
    const Eigen::Vector3d side = view.unitOrthogonal(), up = view.cross(side);
    const double r = JointRadius(j);
    int blocked = 0;
    const Eigen::Vector3d samples[5] = {p, p + 0.6 * r * side, p - 0.6 * r * side, p + 0.6 * r * up, p - 0.6 * r * up};
    for (const auto& target : samples) {
      const Eigen::Vector3d to = target - centre;
      const double reach = to.norm() - r;  // the joint's front surface
      const Eigen::Vector3d dir = to / to.norm();
      for (const auto& c : capsules) {
        if (c.hand == hand && (c.joint_mask & (1u << j))) continue;  // the joint's own bones
        const auto t = IntersectCapsule(centre, dir, c);
        if (t && *t < reach) {
          ++blocked;
          break;
        }
      }
    }
    occlusion[k] = blocked / 5.0f;
  }
  return occlusion;
}

ViewDetection SimulateDetection(const Camera& camera, const double* joints42, const std::vector<Capsule>& capsules,
                                const DetectorOptions& o, uint64_t seed, int camera_index, int frame) {
  SynthRandom rng(seed, 0x646574656374ull + static_cast<uint64_t>(camera_index), static_cast<uint64_t>(frame));
  ViewDetection v;
  v.occlusion = JointOcclusion(camera, joints42, capsules);
  v.reported.fill(kNaN);
  const Eigen::Vector3d centre = camera.Center();
  std::array<Eigen::Vector3d, kFrameJoints> in_cam;
  for (int k = 0; k < kFrameJoints; ++k) {
    in_cam[k] = camera.cam_from_world * JointAt(joints42, k);
    if (in_cam[k].z() > 1e-3) {
      const Eigen::Vector2d px = camera.Project(JointAt(joints42, k));
      v.projected[k * 2] = static_cast<float>(px.x());
      v.projected[k * 2 + 1] = static_cast<float>(px.y());
    } else {
      v.projected[k * 2] = v.projected[k * 2 + 1] = kNaN;
    }
  }
  v.swapped = rng.Bernoulli(o.swap_rate);

  struct HandReport {
    int subject_hand;
    int label;  // 0 Left, 1 Right, as reported
    double score;
    nlohmann::json image, world;
  };
  std::vector<HandReport> reports;
  for (int h = 0; h < kHands; ++h) {
    // Visibility and view angle of the hand as a whole.
    int inside = 0;
    double mean_occlusion = 0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const int k = h * kJointsPerHand + j;
      mean_occlusion += v.occlusion[k] / kJointsPerHand;
      if (in_cam[k].z() > 1e-3 && camera.InImage(Eigen::Vector2d(v.projected[k * 2], v.projected[k * 2 + 1]))) ++inside;
    }
    const Eigen::Vector3d wrist = JointAt(joints42, h * kJointsPerHand);
    Eigen::Vector3d palm_normal = (JointAt(joints42, h * kJointsPerHand + Index(Joint::kIndexMcp)) - wrist)
                                      .cross(JointAt(joints42, h * kJointsPerHand + Index(Joint::kPinkyMcp)) - wrist);
    palm_normal.normalize();
    const double facing = std::abs(palm_normal.dot((wrist - centre).normalized()));  // 0 edge-on .. 1 frontal
    const double grazing = 1.0 - 0.45 * (1.0 - std::clamp((facing - 0.1) / 0.5, 0.0, 1.0));
    bool missed = rng.Bernoulli(o.miss_rate) || inside < kJointsPerHand / 2 || in_cam[h * kJointsPerHand].z() < 0.05;
    if (mean_occlusion > 0.85 && rng.Bernoulli(0.7)) missed = true;
    // Draw every random number of the hand even when missed, so one option does not shift the others' streams.
    HandReport report;
    report.subject_hand = h;
    report.label = (((h == 1) != v.swapped) != o.mirrored) ? 1 : 0;
    report.image = nlohmann::json::array();
    report.world = nlohmann::json::array();
    const double base = rng.Uniform(0.975, 0.998);
    double score_sum = 0;
    const int wrist_k = h * kJointsPerHand;
    // Mediapipe's world landmarks: metres, camera-aligned axes, origin at the hand's centre (the palm centre).
    Eigen::Vector3d hand_centre = Eigen::Vector3d::Zero();
    for (int j : {0, 5, 9, 13, 17}) hand_centre += in_cam[h * kJointsPerHand + j] / 5.0;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const int k = h * kJointsPerHand + j;
      const double occ = v.occlusion[k];
      const double sigma = o.noise_px * (1.0 + 2.0 * occ);
      double u = v.projected[k * 2] + sigma * rng.Normal(), w = v.projected[k * 2 + 1] + sigma * rng.Normal();
      double conf = std::clamp(base * (1.0 - 0.9 * occ) * grazing + 0.01 * rng.Normal(), 0.0, 1.0);
      const bool outlier = rng.Bernoulli(o.outlier_rate);
      const double outlier_conf = rng.Bernoulli(o.outlier_confident) ? rng.Uniform(0.95, 0.995) : rng.Uniform(0.2, 0.7);
      const double angle = rng.Uniform(0, 6.283185307179586), dist = rng.Uniform(0.04, 0.2) * camera.width;
      if (outlier) {
        u += dist * std::cos(angle);
        w += dist * std::sin(angle);
        conf = outlier_conf;
        v.outlier[k] = 1;
      }
      const Eigen::Vector3d wn = in_cam[k] - hand_centre +
                                 (o.noise_px / camera.fx() * in_cam[k].z()) * Eigen::Vector3d(rng.Normal(), rng.Normal(), rng.Normal());
      if (missed || !std::isfinite(u)) continue;
      const int slot = report.label * kJointsPerHand + j;
      v.reported[slot * 3] = static_cast<float>(u);
      v.reported[slot * 3 + 1] = static_cast<float>(w);
      v.reported[slot * 3 + 2] = static_cast<float>(conf);
      // z: depth relative to the wrist, on roughly the scale of x (Mediapipe's convention).
      const double z = (in_cam[k].z() - in_cam[wrist_k].z()) * camera.fx() / in_cam[wrist_k].z() / camera.width;
      // Mediapipe normalises by the image size with the left edge at 0; OpenCV puts the first pixel centre
      // at 0, so x = (u + 0.5) / width (the importer inverts it).
      report.image.push_back({{"x", Round6((u + 0.5) / camera.width)},
                              {"y", Round6((w + 0.5) / camera.height)},
                              {"z", Round6(z)},
                              {"visibility", Round4(conf)}});
      report.world.push_back({{"x", Round5(wn.x())}, {"y", Round5(wn.y())}, {"z", Round5(wn.z())}});
      score_sum += conf;
    }
    v.missed[h] = missed ? 1 : 0;
    if (missed) continue;
    report.score = Round4(std::clamp(0.5 + 0.5 * score_sum / kJointsPerHand, 0.5, 0.999));
    reports.push_back(std::move(report));
  }
  // Mediapipe lists hands in detection order, not by label.
  if (reports.size() == 2 && rng.Bernoulli(0.5)) std::swap(reports[0], reports[1]);

  const char* kLabel[2] = {"Left", "Right"};
  nlohmann::json doc = nlohmann::json::object();
  if (o.format == "legacy") {
    // MessageToDict omits empty repeated fields: a frame without hands is an empty object.
    if (!reports.empty()) {
      doc["multi_hand_landmarks"] = nlohmann::json::array();
      doc["multi_hand_world_landmarks"] = nlohmann::json::array();
      doc["multi_handedness"] = nlohmann::json::array();
      for (const auto& r : reports) {
        doc["multi_hand_landmarks"].push_back({{"landmark", r.image}});
        doc["multi_hand_world_landmarks"].push_back({{"landmark", r.world}});
        doc["multi_handedness"].push_back(
            {{"classification", nlohmann::json::array({{{"index", r.label}, {"score", r.score}, {"label", kLabel[r.label]}}})}});
      }
    }
  } else {
    doc["handedness"] = nlohmann::json::array();
    doc["hand_landmarks"] = nlohmann::json::array();
    doc["hand_world_landmarks"] = nlohmann::json::array();
    for (const auto& r : reports) {
      doc["handedness"].push_back(nlohmann::json::array(
          {{{"index", r.label}, {"score", r.score}, {"category_name", kLabel[r.label]}, {"display_name", kLabel[r.label]}}}));
      doc["hand_landmarks"].push_back(r.image);
      doc["hand_world_landmarks"].push_back(r.world);
    }
  }
  v.json = std::move(doc);
  return v;
}

}  // namespace handrig
