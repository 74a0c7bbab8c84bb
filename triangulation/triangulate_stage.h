// handrig-triangulate: a session's 2D keypoints -> robust 3D joints with per-joint diagnostics, swap fixes,
// view scores and ranks, review flags, and the optional temporal stage; written to the catalogue.
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "core/catalog.h"
#include "triangulation/frame_triangulation.h"
#include "triangulation/temporal.h"

namespace handrig {

struct TriangulateOptions {
  std::string session;                     // required
  std::string sequence;                    // empty: every sequence of the session
  std::optional<int> calibration_version;  // default: the newest calibration
  FrameTriangulationOptions frame;
  bool auto_threshold = true;  // threshold_px from the images: 0.5 % of the median width, >= 4 px
  TemporalOptions temporal;
  // Recompute the annotated frames too (submitted, or in progress with saved joints: AnnotatedFramesOf); by
  // default they keep their joints, review flag and view scores.
  bool overwrite_annotated = false;
  int batch_frames = 0;      // frames per read/compute/write batch (one transaction each); 0: BatchFrames
  bool print_table = false;  // print the confidence filter's per-camera table
  int threads = 0;           // 0: every core
  bool progress = true;
  void Check() const;
  nlohmann::json ToJson() const;
};

// Frames per batch: options.batch_frames, or when 0 about four batches per thread, 32 to 512 frames (a short
// take in one batch would run its serial read and write steps without overlap).
size_t BatchFrames(const TriangulateOptions& options, size_t frames);

// The automatic inlier threshold of a rig: 0.5 % of the median image width, at least 4 px (10 px at 1920).
double AutoThresholdPx(const Rig& rig);

// Triangulates the session's sequences and writes keypoints3d, view_scores and frames.needs_review.
// Returns the summary (also stored with the run by RunTriangulate).
nlohmann::json TriangulateSession(Catalog& catalog, const TriangulateOptions& options);

int RunTriangulate(int argc, char** argv);

}  // namespace handrig
