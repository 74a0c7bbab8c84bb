// Lens models the calibration estimates (OpenCV's conventions), and a calibrated camera of any of them.
// The models themselves are core's (core/camera.h); rational and fisheye are options of handrig-calibrate.
#pragma once

#include <Eigen/Core>
#include <ceres/jet.h>

#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "core/camera.h"

namespace handrig {

// LensModel, NumDistortion, DistortWithModel and ProjectWithModel live in core/camera.h.

// One calibrated camera with its name and image size (what calibration files hold).
struct CalibratedCamera {
  std::string name;
  int width = 0;
  int height = 0;
  LensModel model = LensModel::kOpenCV5;
  std::array<double, 4> intrinsics{};  // fx fy cx cy
  std::vector<double> distortion = std::vector<double>(5, 0.0);  // NumDistortion(model) values
  Rigid3d cam_from_world;
  std::optional<double> rms_px;

  Eigen::Vector2d ProjectInCam(const Eigen::Vector3d& point_in_cam) const;
  Eigen::Vector2d Project(const Eigen::Vector3d& point_in_world) const {
    return ProjectInCam(cam_from_world * point_in_world);
  }
  Eigen::Vector3d Center() const { return cam_from_world.Inverse().translation; }
  // Throws InputError naming the camera (and `where`) when a value is not finite or out of range.
  void Check(const std::string& where) const;
};

// Conversions to core's camera (any model) and from it.
Camera ToCoreCamera(const CalibratedCamera& camera);
CalibratedCamera FromCoreCamera(const Camera& camera);

}  // namespace handrig
