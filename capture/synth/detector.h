// A simulated 2D hand detector: what Mediapipe would report for one camera and frame, with its failure modes
// (pixel noise, confidence lowered by occlusion and grazing views, gross outliers, left/right swaps, missed hands),
// written as Mediapipe JSON (legacy `solutions.hands` or Tasks layout), and the truth behind it.
#pragma once

#include <nlohmann/json.hpp>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "capture/synth/hand_geometry.h"
#include "core/camera.h"
#include "core/skeleton.h"

namespace handrig {

struct DetectorOptions {
  double noise_px = 1.0;            // σ of the pixel noise of a visible joint (occluded joints: up to 3x)
  double outlier_rate = 0.02;       // share of joints replaced by a gross outlier
  double outlier_confident = 0.5;   // share of the outliers that keep a high confidence (>= 0.95)
  double swap_rate = 0.01;          // share of views whose left/right labels are swapped
  double miss_rate = 0.02;          // share of hands the detector misses outright
  bool mirrored = false;            // label hands as the legacy selfie convention does (Left <-> Right)
  std::string format = "legacy";    // legacy | tasks
  void Check() const;               // InputError naming the option
};

// Truth of one view (camera x frame) and what the detector reported.
struct ViewDetection {
  std::array<float, kFrameJoints> occlusion{};       // 0 visible .. 1 hidden (ray test against all capsules)
  std::array<float, kFrameJoints * 2> projected{};   // noise-free pixel of every joint (NaN behind the camera)
  // What the detector says, in the slots of the hand it *labels* (after a swap, the right hand's joints sit in
  // the left slots): x, y pixels and confidence, NaN where no hand was reported.
  std::array<float, kFrameJoints * 3> reported{};
  std::array<uint8_t, kFrameJoints> outlier{};       // 1 where a gross outlier replaced the joint (subject's slots)
  std::array<uint8_t, 2> missed{};                   // per subject hand
  bool swapped = false;
  nlohmann::json json;                               // the Mediapipe-style document
};

// Per-joint occlusion of both hands seen from `camera`: the share of five rays (to the joint's centre and four
// points around it) blocked by a capsule the joint does not belong to, in front of the joint's surface.
std::array<float, kFrameJoints> JointOcclusion(const Camera& camera, const double* joints42,
                                               const std::vector<Capsule>& capsules);

// Simulates the detector on one view. Deterministic for (seed, camera_index, frame).
ViewDetection SimulateDetection(const Camera& camera, const double* joints42, const std::vector<Capsule>& capsules,
                                const DetectorOptions& options, uint64_t seed, int camera_index, int frame);

}  // namespace handrig
