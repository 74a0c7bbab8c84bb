// Synthetic hand motion for the fitting tests: smooth poses from known parameters, noisy joints.
#pragma once

#include <array>
#include <cmath>
#include <random>
#include <vector>

#include "core/hand_model.h"
#include "fitting/hand_fitter.h"

namespace handrig::test {

struct TruthFrame {
  std::array<double, kPoseParams> pose{};
  std::array<double, kJointsPerHand * 3> joints{};
};

// A smooth, anatomically plausible motion: every finger joint flexes 0.1-1.0 rad with a little
// abduction, the wrist turns and the hand moves, all as sinusoids of different phases.
inline std::array<double, kPoseParams> SmoothPose(const HandModel& model, double t, double phase) {
  std::array<double, kPoseParams> pose{};
  pose[0] = 0.6 * std::sin(0.7 * t + phase);
  pose[1] = 0.4 * std::cos(0.5 * t + 2 * phase);
  pose[2] = 1.2 + 0.5 * std::sin(0.3 * t);
  for (int j = 1; j < kManoJoints; ++j) {
    const JointAxes axes = RestJointAxes(model, j);
    const double flex = 0.55 + 0.45 * std::sin(1.1 * t + 0.7 * j + phase);
    const bool base = kManoParent[j] == 0;
    const double abd = base ? 0.12 * std::sin(0.9 * t + j) : 0.0;
    for (int a = 0; a < 3; ++a) pose[3 + (j - 1) * 3 + a] = flex * axes.flexion[a] + abd * axes.abduction[a];
  }
  pose[48] = 0.1 * std::sin(0.4 * t);
  pose[49] = 1.0 + 0.05 * std::cos(0.3 * t);
  pose[50] = -0.2 + 0.08 * std::sin(0.5 * t + phase);
  return pose;
}

inline TruthFrame MakeTruth(const HandModel& model, const std::vector<double>& betas, double t, double phase) {
  TruthFrame f;
  f.pose = SmoothPose(model, t, phase);
  ForwardKinematics(model, betas.data(), f.pose.data(), f.pose.data() + 3, f.pose.data() + 48, f.joints.data());
  return f;
}

// Isotropic Gaussian noise of RMS `noise_rms_m` per joint (sd noise_rms/sqrt(3) per axis), and each joint
// missing with probability `missing`.
inline HandObservation Observe(const TruthFrame& truth, double noise_rms_m, double missing, std::mt19937& rng) {
  std::normal_distribution<double> n(0.0, noise_rms_m / std::sqrt(3.0));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  HandObservation obs;
  for (int j = 0; j < kJointsPerHand; ++j) {
    const bool gone = u(rng) < missing;
    obs.weights[j] = gone ? 0.0 : 1.0;
    for (int a = 0; a < 3; ++a) obs.joints[j * 3 + a] = gone ? std::nan("") : truth.joints[j * 3 + a] + n(rng);
  }
  return obs;
}

inline double Mpjpe(const std::array<double, 63>& a, const std::array<double, 63>& b) {
  double s = 0;
  for (int j = 0; j < kJointsPerHand; ++j) {
    double d = 0;
    for (int k = 0; k < 3; ++k) d += (a[j * 3 + k] - b[j * 3 + k]) * (a[j * 3 + k] - b[j * 3 + k]);
    s += std::sqrt(d);
  }
  return s / kJointsPerHand;
}

}  // namespace handrig::test
