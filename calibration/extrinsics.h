// Extrinsics initialisation for many cameras: the camera graph of shared board detections, its maximum
// spanning tree, relative poses from per-frame PnP averaged robustly, chained from a reference camera.
#pragma once

#include <nlohmann/json.hpp>

#include <optional>
#include <string>
#include <vector>

#include "calibration/intrinsics.h"
#include "core/camera.h"

namespace handrig {

struct ExtrinsicsOptions {
  std::string reference_camera;  // empty: the best-connected camera
  int min_shared_frames = 3;     // frames both cameras saw the board in, for an edge of the graph
  double max_pose_rms_px = 3.0;  // board poses above this PnP error stay out of the initialisation
  void Check() const;
  nlohmann::json ToJson() const;
};

struct GraphEdge {
  int a = 0;
  int b = 0;
  int shared = 0;  // frames both saw the board in
};

struct ExtrinsicsInit {
  int reference = -1;                                // index of the camera whose frame is the solve's frame
  std::vector<std::optional<Rigid3d>> cam_from_ref;  // nullopt: the camera is not connected to the reference
  std::vector<GraphEdge> edges;                      // every edge of the camera graph
  std::vector<GraphEdge> tree;                       // the maximum spanning tree used for chaining
  std::vector<double> edge_rotation_spread_deg;      // per tree edge: median deviation of the per-frame poses
};

// `poses[c]` are camera c's board poses. Cameras outside the reference's component get nullopt.
ExtrinsicsInit InitializeExtrinsics(const std::vector<std::string>& names,
                                    const std::vector<std::vector<BoardPose>>& poses,
                                    const ExtrinsicsOptions& options);

// Robust average of rigid transforms: rotation medoid refined by the mean of the near ones, translation
// median refined by the mean of the near ones. *spread_deg: median angular deviation from the result.
Rigid3d RobustAverage(const std::vector<Rigid3d>& samples, double* spread_deg = nullptr);

// Angle between two rotations, degrees.
double RotationAngleDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b);

}  // namespace handrig
