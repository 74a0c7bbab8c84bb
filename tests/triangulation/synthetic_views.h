// Synthetic two-hand frames seen by a virtual rig: ground truth joints, and 2D detections with noise,
// gross outlier views (half of them confident), left/right swaps and missed hands.
#pragma once

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "capture/synth/virtual_rig.h"
#include "core/catalog.h"
#include "core/skeleton.h"

namespace handrig::test {

// Right hand, palm facing +z, fingers along +y, thumb towards +x; metres. Mediapipe order.
inline std::array<Eigen::Vector3d, kJointsPerHand> RightHandTemplate(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> flex(0.0, 1.0);
  std::array<Eigen::Vector3d, kJointsPerHand> j;
  j[0] = {0, 0, 0};
  // Thumb: CMC, MCP, IP, TIP.
  const double thumb_bend = 0.4 * flex(rng);
  j[1] = {0.022, 0.025, 0.005};
  j[2] = {0.040, 0.048, 0.010 + 0.01 * thumb_bend};
  j[3] = {0.052, 0.072, 0.015 + 0.02 * thumb_bend};
  j[4] = {0.060, 0.093, 0.020 + 0.03 * thumb_bend};
  const double mcp_x[4] = {0.024, 0.006, -0.011, -0.026};
  const double mcp_y[4] = {0.090, 0.093, 0.088, 0.080};
  const double len[4][3] = {{0.043, 0.025, 0.021}, {0.047, 0.029, 0.022}, {0.043, 0.028, 0.022}, {0.035, 0.020, 0.019}};
  for (int f = 0; f < 4; ++f) {
    Eigen::Vector3d p(mcp_x[f], mcp_y[f], 0.0);
    j[5 + 4 * f] = p;
    double angle = 0;
    for (int s = 0; s < 3; ++s) {
      angle += 0.6 * flex(rng);  // flexion towards the palm (+z)
      p += len[f][s] * Eigen::Vector3d(0, std::cos(angle), std::sin(angle));
      j[6 + 4 * f + s] = p;
    }
  }
  return j;
}

inline Eigen::Quaterniond RandomRotation(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0, 1);
  return Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
}

// 42 joints (left 0-20, right 21-41) of two hands about 0.25 m apart around `centre`.
inline std::array<Eigen::Vector3d, kFrameJoints> RandomTwoHands(std::mt19937_64& rng, const Eigen::Vector3d& centre) {
  std::uniform_real_distribution<double> u(-1, 1);
  std::array<Eigen::Vector3d, kFrameJoints> out;
  for (int h = 0; h < kHands; ++h) {
    auto hand = RightHandTemplate(rng);
    const Eigen::Quaterniond rot = RandomRotation(rng);
    const Eigen::Vector3d at = centre + Eigen::Vector3d(h == 0 ? -0.12 : 0.12, 0, 0) +
                               0.04 * Eigen::Vector3d(u(rng), u(rng), u(rng)) - rot * Eigen::Vector3d(0, 0.06, 0);
    for (int j = 0; j < kJointsPerHand; ++j) {
      Eigen::Vector3d p = hand[j];
      if (h == 0) p.x() = -p.x();  // the left hand mirrors the right
      out[h * kJointsPerHand + j] = rot * p + at;
    }
  }
  return out;
}

struct NoiseModel {
  double noise_px = 1.0;
  double outlier_view_rate = 0.2;        // views whose detections are grossly wrong
  double confident_outlier_share = 0.5;  // ... of which this share keeps a high confidence
  double swap_rate = 0.05;               // views whose two hands are exchanged
  double miss_rate = 0.05;               // views that miss one hand
  double low_conf_joint_rate = 0.05;     // single joints with a low confidence
};

struct SyntheticView {
  Keypoints2d points;
  bool outlier = false, swapped = false, missed = false;
};

inline SyntheticView MakeView(const Camera& cam, const std::array<Eigen::Vector3d, kFrameJoints>& joints,
                              const NoiseModel& m, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n(0, 1);
  SyntheticView v;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  v.points.fill(nan);
  v.outlier = u(rng) < m.outlier_view_rate;
  const bool confident_outlier = u(rng) < m.confident_outlier_share;
  v.swapped = !v.outlier && u(rng) < m.swap_rate;
  v.missed = u(rng) < m.miss_rate;
  const int missed_hand = u(rng) < 0.5 ? 0 : 1;
  const double dir = u(rng) * 2 * M_PI;
  const double shift = 40 + 300 * u(rng);
  for (int j = 0; j < kFrameJoints; ++j) {
    const auto pixel = cam.ProjectIfInFront(joints[j]);
    if (!pixel || !cam.InImage(*pixel)) continue;
    if (v.missed && j / kJointsPerHand == missed_hand) continue;
    Eigen::Vector2d p = *pixel + m.noise_px * Eigen::Vector2d(n(rng), n(rng));
    double c = 0.96 + 0.04 * u(rng);
    if (u(rng) < m.low_conf_joint_rate) c = 0.3 + 0.6 * u(rng);
    if (v.outlier) {
      p += shift * Eigen::Vector2d(std::cos(dir), std::sin(dir)) + 8.0 * Eigen::Vector2d(n(rng), n(rng));
      c = confident_outlier ? 0.96 + 0.04 * u(rng) : 0.3 + 0.6 * u(rng);
    }
    const int slot = v.swapped ? (j + kJointsPerHand) % kFrameJoints : j;
    v.points[slot * 3] = static_cast<float>(p.x());
    v.points[slot * 3 + 1] = static_cast<float>(p.y());
    v.points[slot * 3 + 2] = static_cast<float>(c);
  }
  return v;
}

inline Rig TestRig(int cameras = 50, int width = 1920, int height = 1080) {
  DomeRigOptions o;
  o.num_cameras = cameras;
  o.width = width;
  o.height = height;
  return MakeDomeRig(o);
}

}  // namespace handrig::test
