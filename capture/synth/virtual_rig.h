// The virtual capture rig: N cameras on a dome around the capture volume (world frame: z up, metres).
#pragma once

#include <Eigen/Core>

#include <cstdint>

#include "core/camera.h"

namespace handrig {

struct DomeRigOptions {
  int num_cameras = 50;
  double radius_m = 1.1;                     // distance of the cameras from the volume centre
  Eigen::Vector3d centre{0.0, 0.0, 1.0};     // capture volume centre (hands about 1 m above the floor)
  double min_elevation_deg = -25.0;          // cameras from slightly below ...
  double max_elevation_deg = 75.0;           // ... to nearly overhead
  int width = 3840;                          // the seed rig records 3840x2160; tests scale this down
  int height = 2160;
  double horizontal_fov_deg = 34.0;          // about 0.65 m of the volume across the image at 1.1 m
  double distortion_scale = 1.0;             // 0: no distortion; 1: mild (|k1| <= 0.06)
  double aim_jitter_m = 0.03;                // cameras aim near, not exactly at, the centre
  uint64_t seed = 1;
  void Check() const;
};

// Deterministic for the same options. Cameras are named cam00, cam01, ...
Rig MakeDomeRig(const DomeRigOptions& options);

// A camera at `center` looking at `target` with world z as "up" in the image.
Rigid3d LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target,
               const Eigen::Vector3d& up = Eigen::Vector3d::UnitZ());

}  // namespace handrig
