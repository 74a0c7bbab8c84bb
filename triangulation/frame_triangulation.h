// One frame: the 2D keypoints of every view in, the 42 3D joints with their diagnostics, the per-view
// left/right swap test, the view scores and the annotator's six ranked views out.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/camera.h"
#include "core/catalog.h"
#include "core/skeleton.h"
#include "triangulation/robust_triangulation.h"

namespace handrig {

enum class TriangulationMethod { kRobust, kWeightedDlt };

struct FrameTriangulationOptions {
  TriangulationMethod method = TriangulationMethod::kRobust;
  double min_confidence = 0.95;  // per joint: detections below are not used (the seed pipeline's filter)
  RobustTriangulationOptions robust;
  bool swap_test = true;         // detect and fix views whose two hands are exchanged
  int review_min_views = 3;      // a measured joint with fewer inlier views needs review
  double review_error_px = 5.0;  // ... or with a larger RMS reprojection error
  bool use_manual = true;        // manual 2D points override the detector's where present; a manual
                                 // (NaN, NaN, c) with c a number marks the joint absent in that view
                                 // (detector ignored): c = 0 occluded, -1 detector cleared
  int ranked_views = 6;          // views ranked for the annotator
  uint64_t seed = 1;
  void Check() const;
};

// The 2D keypoints of one camera in one frame. Either pointer may be null.
struct ViewKeypoints {
  int view = 0;  // camera index in the rig
  const Keypoints2d* detector = nullptr;
  const Keypoints2d* manual = nullptr;
};

struct ViewScoreResult {
  int view = 0;
  double occlusion = 1;                // 1 - mean confidence over the 42 joints (absent = 0)
  std::optional<double> agreement_px;  // median error of the view's detections against the 3D joints
  std::optional<double> overlap;       // intersection of the two hands' boxes over the smaller box
  double score = 0;
  std::optional<int> rank;  // 1..ranked_views
  int detections = 0;       // the view's detector joints (manual points not counted)
  int low_confidence = 0;   // ... of which the confidence filter dropped (below min_confidence)
};

struct FrameTriangulation {
  std::array<float, kFrameJoints * 5> joints{};  // x y z (m), error px, views used (catalogue layout)
  std::array<uint8_t, kFrameJoints> flags{};
  std::array<uint64_t, kFrameJoints> inliers{};  // bit = camera index
  std::vector<int> swapped_views;                // views whose hands were exchanged (and fixed)
  std::vector<ViewScoreResult> view_scores;      // one per view given
  int joints_measured = 0;
  int joints_review = 0;
  int hypotheses = 0;  // RANSAC hypotheses evaluated in the frame
  bool needs_review = false;
};

// `rig` and `cameras` (MakeTriangulationCameras(rig)) are in camera index order. `frame_index` seeds the
// sampling so results do not depend on thread scheduling.
FrameTriangulation TriangulateFrame(const Rig& rig, const std::vector<TriangulationCamera>& cameras,
                                    const std::vector<ViewKeypoints>& views, int64_t frame_index,
                                    const FrameTriangulationOptions& options);

// Frame joint index of the same joint on the other hand.
constexpr int OtherHandJoint(int frame_joint) { return (frame_joint + kJointsPerHand) % kFrameJoints; }

}  // namespace handrig
