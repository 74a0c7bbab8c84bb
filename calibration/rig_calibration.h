// The whole rig from board detections: intrinsics per camera, camera-graph initialisation, bundle
// adjustment, the world frame the user chose, and a report. Refuses a degenerate solve.
#pragma once

#include <nlohmann/json.hpp>

#include <string>
#include <utility>
#include <vector>

#include "calibration/board.h"
#include "calibration/bundle.h"
#include "calibration/detect.h"
#include "calibration/extrinsics.h"
#include "calibration/intrinsics.h"
#include "calibration/lens_model.h"

namespace handrig {

struct RigCalibrationOptions {
  IntrinsicsOptions intrinsics;
  ExtrinsicsOptions extrinsics;
  BundleOptions bundle;
  // World frame: "" or "camera:NAME" (a camera's frame; "" = the reference camera), or "board:FRAME"
  // (the board at that frame group: x, y along its rows, z = 0 on its face, z out of the printed face,
  // so a board lying on the floor makes the floor z = 0 with z up).
  std::string world;
  int min_detections = 6;      // a camera with fewer detections is excluded (named)
  int min_inlier_corners = 30; // after the adjustment, a camera with fewer inlier corners is excluded
  double max_rms_px = 1.5;     // a final RMS above this is a failed solve (nothing is written)
  bool strict = false;         // an excluded camera is an error instead of a warning
  void Check() const;          // InputError naming the field
  nlohmann::json ToJson() const;
};

struct ExcludedCamera {
  std::string name;
  std::string reason;
};

struct RigCalibration {
  std::vector<CalibratedCamera> cameras;  // calibrated cameras, in input order, rms_px set
  std::vector<ExcludedCamera> excluded;
  double rms_px = 0;
  nlohmann::json report;  // per camera, residual histogram, graph, bundle adjustment rounds
};

// Throws InputError when the solve is degenerate (too few cameras or views, Ceres failure, RMS above
// max_rms_px, implausible intrinsics) and, in strict mode, when a camera has to be excluded.
RigCalibration CalibrateRig(const BoardSpec& board, const std::vector<CameraDetections>& detections,
                            const RigCalibrationOptions& options);

// Residual histogram bin edges (pixels) used by the report.
const std::vector<double>& ResidualBinEdges();

// A one-screen text table of the report (per camera and totals).
std::string FormatReport(const RigCalibration& calibration);

}  // namespace handrig
