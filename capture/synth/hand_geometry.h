// The two hands as bone capsules (what the renderer draws, the occlusion test casts rays against and the
// motion generator keeps apart), and the deterministic random numbers the synthetic world uses.
#pragma once

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <optional>
#include <vector>

#include "core/skeleton.h"

namespace handrig {

// A capsule: the points within `radius` of the segment a-b.
struct Capsule {
  Eigen::Vector3d a, b;
  double radius = 0;
  int hand = 0;                // 0 left, 1 right
  uint32_t joint_mask = 0;     // hand joints (Mediapipe order) this capsule belongs to: bit j = joint j
};

// The capsules of both hands (bones, palm and thenar fill) from 42 joints (left 0-20, right 21-41, metres).
// Radii follow adult finger and palm thickness.
std::vector<Capsule> HandCapsules(const double* joints42);

// Radius of the capsule around a joint (for occlusion sampling), metres.
double JointRadius(int hand_joint);

// Distance between segments p0-p1 and q0-q1.
double SegmentDistance(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& q0,
                       const Eigen::Vector3d& q1);

// Ray (origin, unit direction) - capsule intersection: the nearest t > 0, or nullopt.
std::optional<double> IntersectCapsule(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, const Capsule& c);

// Minimum surface gap between the capsules of hand 0 and those of hand 1 (negative where they overlap).
double HandGap(const std::vector<Capsule>& capsules);

// SplitMix64-based generator with its own uniform and normal draws, so the synthetic world is the same bytes on
// every platform and independent streams can be derived per (camera, frame) for parallel work.
class SynthRandom {
 public:
  explicit SynthRandom(uint64_t seed) : state_(Mix(seed ^ 0x9E3779B97F4A7C15ull)) {}
  SynthRandom(uint64_t seed, uint64_t stream, uint64_t sub = 0)
      : state_(Mix(Mix(seed ^ 0x9E3779B97F4A7C15ull) ^ Mix(stream + 0x632BE59BD9B4E019ull) ^ Mix(sub * 0xD1B54A32D192ED03ull + 1))) {}

  uint64_t Next() {
    state_ += 0x9E3779B97F4A7C15ull;
    return Mix(state_);
  }
  // Uniform in [0, 1).
  double Uniform() { return (Next() >> 11) * (1.0 / 9007199254740992.0); }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  bool Bernoulli(double p) { return Uniform() < p; }
  int Index(int n) { return static_cast<int>(Uniform() * n) % n; }
  // Standard normal (Box-Muller).
  double Normal() {
    const double u1 = 1.0 - Uniform(), u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
  Eigen::Vector3d UnitVector() {
    const double z = Uniform(-1, 1), phi = Uniform(0, 6.283185307179586), r = std::sqrt(1 - z * z);
    return {r * std::cos(phi), r * std::sin(phi), z};
  }

  static uint64_t Mix(uint64_t z) {
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }

 private:
  uint64_t state_;
};

}  // namespace handrig
