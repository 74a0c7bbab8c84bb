// Intrinsics of one camera from its board detections (OpenCV calibrateCamera / fisheye::calibrate), with
// views chosen spread over the image, per-view errors and rejection of bad views; board poses by PnP.
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <string>
#include <vector>

#include "calibration/board.h"
#include "calibration/detect.h"
#include "calibration/lens_model.h"

namespace handrig {

struct IntrinsicsOptions {
  LensModel model = LensModel::kOpenCV5;
  int max_views = 40;             // views given to the solver, chosen to cover the image
  int grid = 8;                   // coverage grid cells per image side for the choice
  int min_views = 4;              // fewer usable views: the camera cannot be calibrated
  double max_view_rms_px = 1.0;   // a view whose RMS exceeds max(this, 3 x median) is rejected
  double max_rms_px = 3.0;        // a camera whose RMS over the kept views exceeds this fails
  double max_homography_rms_px = 5.0;  // views off a plane by more than max(this, 5 x median) are rejected
  void Check() const;             // InputError naming the field
  nlohmann::json ToJson() const;
};

struct ViewError {
  int64_t frame = 0;
  int corners = 0;
  double rms_px = 0;
  bool used = true;
  std::string rejected;  // why the view was dropped (empty when used)
};

struct IntrinsicsResult {
  bool ok = false;
  std::string failure;  // why the camera could not be calibrated (when !ok)
  CalibratedCamera camera;  // intrinsics and distortion; cam_from_world unset
  double rms_px = 0;
  int usable_views = 0;     // detections with enough spread corners
  bool simplified = false;  // principal point held at the centre (views too weak to separate it)
  bool weak_views = false;  // failed for lack of views or variety (not because the corners do not fit)
  bool from_rig = false;    // initialised from the other cameras of the same size (set by CalibrateRig)
  std::vector<ViewError> views;  // the views chosen for the solve
};

IntrinsicsResult CalibrateIntrinsics(const BoardSpec& board, const CameraDetections& detections,
                                     const IntrinsicsOptions& options);

// The board in the camera for one detection.
struct BoardPose {
  int64_t frame = 0;
  size_t detection = 0;  // index into CameraDetections::detections
  Rigid3d cam_from_board;
  double rms_px = 0;
  int corners = 0;
};

// PnP (IPPE, then Levenberg-Marquardt) for every detection with enough spread corners.
std::vector<BoardPose> EstimateBoardPoses(const BoardSpec& board, const CameraDetections& detections,
                                          const CalibratedCamera& camera);

// Points to normalised undistorted coordinates (x/z, y/z) under the camera's lens model.
std::vector<Eigen::Vector2d> UndistortPixels(const CalibratedCamera& camera, const std::vector<Eigen::Vector2d>& px);

// True when the detection's corners span at least two rows and two columns of the board (a homography exists).
bool SpansTwoDimensions(const BoardSpec& board, const BoardDetection& detection);

}  // namespace handrig
