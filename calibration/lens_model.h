// Lens models the calibration estimates (OpenCV's conventions), and a calibrated camera of any of them.
// core/camera.h holds the default model (opencv5); rational and fisheye are options of handrig-calibrate.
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

enum class LensModel {
  kOpenCV5,    // "opencv5": k1 k2 p1 p2 k3 (core/camera.h)
  kRational8,  // "opencv8": k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV CALIB_RATIONAL_MODEL)
  kFisheye4,   // "fisheye4": k1 k2 k3 k4 (OpenCV cv::fisheye, equidistant)
};

inline constexpr int kMaxDistortion = 8;
int NumDistortion(LensModel model);
std::string LensModelName(LensModel model);
// Accepts "opencv5"/"pinhole", "opencv8"/"rational", "fisheye4"/"fisheye"; InputError naming `where`.
LensModel ParseLensModel(const std::string& name, const std::string& where);

// Distortion of normalised coordinates (x/z, y/z). Templated for ceres::Jet.
template <typename T>
void DistortWithModel(LensModel model, const T* d, const T& x, const T& y, T* xd, T* yd) {
  using std::atan;
  using std::sqrt;
  const T r2 = x * x + y * y;
  switch (model) {
    case LensModel::kOpenCV5:
      DistortNormalized(d, x, y, xd, yd);
      return;
    case LensModel::kRational8: {
      const T num = T(1) + r2 * (d[0] + r2 * (d[1] + r2 * d[4]));
      const T den = T(1) + r2 * (d[5] + r2 * (d[6] + r2 * d[7]));
      const T radial = num / den;
      *xd = x * radial + T(2) * d[2] * x * y + d[3] * (r2 + T(2) * x * x);
      *yd = y * radial + d[2] * (r2 + T(2) * y * y) + T(2) * d[3] * x * y;
      return;
    }
    case LensModel::kFisheye4: {
      if (r2 < T(1e-16)) {
        *xd = x;
        *yd = y;
        return;
      }
      const T r = sqrt(r2);
      const T theta = atan(r);
      const T t2 = theta * theta;
      const T theta_d = theta * (T(1) + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))));
      const T scale = theta_d / r;
      *xd = x * scale;
      *yd = y * scale;
      return;
    }
  }
}

// Pixel of a point in camera coordinates; intrinsics = fx fy cx cy.
template <typename T>
void ProjectWithModel(LensModel model, const T* intrinsics, const T* dist, const T* point_in_cam, T* pixel) {
  const T x = point_in_cam[0] / point_in_cam[2];
  const T y = point_in_cam[1] / point_in_cam[2];
  T xd, yd;
  DistortWithModel(model, dist, x, y, &xd, &yd);
  pixel[0] = intrinsics[0] * xd + intrinsics[2];
  pixel[1] = intrinsics[1] * yd + intrinsics[3];
}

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

// Conversions to core's camera (opencv5 only: InputError otherwise) and from it.
Camera ToCoreCamera(const CalibratedCamera& camera);
CalibratedCamera FromCoreCamera(const Camera& camera);

}  // namespace handrig
