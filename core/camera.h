// Camera model: pinhole + one of OpenCV's lens models (opencv5 k1 k2 p1 p2 k3 by default, rational 8, fisheye 4),
// pose cam_from_world; a rig of named cameras. Pixel convention (OpenCV): the centre of the upper-left pixel is (0, 0).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

namespace handrig {

// A rigid transform b_from_a: x_b = rotation * x_a + translation.
struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Eigen::Vector3d operator*(const Eigen::Vector3d& x) const { return rotation * x + translation; }
  Rigid3d operator*(const Rigid3d& other) const {
    return {rotation * other.rotation, rotation * other.translation + translation};
  }
  Rigid3d Inverse() const {
    const Eigen::Quaterniond inv = rotation.conjugate();
    return {inv, -(inv * translation)};
  }
  Eigen::Matrix<double, 3, 4> Matrix() const;
  // Axis-angle (Rodrigues) vector of the rotation.
  Eigen::Vector3d RotationVector() const;
  static Rigid3d FromRotationVector(const Eigen::Vector3d& rvec, const Eigen::Vector3d& t);
};

// Lens models, OpenCV's conventions (docs/calibration.md).
enum class LensModel {
  kOpenCV5,    // "opencv5": k1 k2 p1 p2 k3
  kRational8,  // "opencv8": k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV CALIB_RATIONAL_MODEL)
  kFisheye4,   // "fisheye4": k1 k2 k3 k4 (OpenCV cv::fisheye, equidistant)
};
inline constexpr int kMaxDistortion = 8;
int NumDistortion(LensModel model);
std::string LensModelName(LensModel model);
// Accepts "opencv5"/"pinhole", "opencv8"/"rational", "fisheye4"/"fisheye"; InputError naming `where`.
LensModel ParseLensModel(const std::string& name, const std::string& where);

// Distortion of normalised image coordinates (x/z, y/z), OpenCV's five-parameter model.
template <typename T>
void DistortNormalized(const T* dist, const T& x, const T& y, T* xd, T* yd) {
  const T r2 = x * x + y * y;
  const T radial = T(1) + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]));
  *xd = x * radial + T(2) * dist[2] * x * y + dist[3] * (r2 + T(2) * x * x);
  *yd = y * radial + dist[2] * (r2 + T(2) * y * y) + T(2) * dist[3] * x * y;
}

// Distortion of normalised coordinates by any lens model (NumDistortion(model) values in `d`). Templated for
// ceres::Jet.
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

// Projects a point in camera coordinates to pixels. intrinsics = fx fy cx cy; dist = k1 k2 p1 p2 k3 (opencv5).
// Templated for ceres::Jet.
template <typename T>
void ProjectInCamera(const T* intrinsics, const T* dist, const T* point_in_cam, T* pixel) {
  const T x = point_in_cam[0] / point_in_cam[2];
  const T y = point_in_cam[1] / point_in_cam[2];
  T xd, yd;
  DistortNormalized(dist, x, y, &xd, &yd);
  pixel[0] = intrinsics[0] * xd + intrinsics[2];
  pixel[1] = intrinsics[1] * yd + intrinsics[3];
}

// The same for any lens model.
template <typename T>
void ProjectWithModel(LensModel model, const T* intrinsics, const T* dist, const T* point_in_cam, T* pixel) {
  const T x = point_in_cam[0] / point_in_cam[2];
  const T y = point_in_cam[1] / point_in_cam[2];
  T xd, yd;
  DistortWithModel(model, dist, x, y, &xd, &yd);
  pixel[0] = intrinsics[0] * xd + intrinsics[2];
  pixel[1] = intrinsics[1] * yd + intrinsics[3];
}

struct Camera {
  std::string name;
  int width = 0;
  int height = 0;
  std::array<double, 4> intrinsics{};  // fx fy cx cy
  LensModel model = LensModel::kOpenCV5;
  // The first NumDistortion(model) values are used (opencv5: k1 k2 p1 p2 k3); the rest stay zero.
  std::array<double, kMaxDistortion> distortion{};
  Rigid3d cam_from_world;

  double fx() const { return intrinsics[0]; }
  double fy() const { return intrinsics[1]; }
  double cx() const { return intrinsics[2]; }
  double cy() const { return intrinsics[3]; }
  Eigen::Matrix3d K() const;
  // Camera centre in world coordinates.
  Eigen::Vector3d Center() const;

  // Pixel of a world point (no check that it lies in front of the camera).
  Eigen::Vector2d Project(const Eigen::Vector3d& point_in_world) const;
  // Pixel of a world point, or nullopt when it lies behind (or on) the image plane.
  std::optional<Eigen::Vector2d> ProjectIfInFront(const Eigen::Vector3d& point_in_world) const;
  bool InImage(const Eigen::Vector2d& pixel) const;

  // Distorted -> undistorted normalised coordinates (Gauss-Newton; exact to ~1e-12 in the valid range).
  Eigen::Vector2d UndistortNormalized(const Eigen::Vector2d& distorted) const;
  // Pixel -> undistorted normalised image coordinates (a ray x, y, 1 in the camera frame).
  Eigen::Vector2d PixelToNormalized(const Eigen::Vector2d& pixel) const;
  // Undistorted normalised -> pixel.
  Eigen::Vector2d NormalizedToPixel(const Eigen::Vector2d& normalized) const;

  // True when the distortion values are all zero (a pure pinhole, whatever the model).
  bool Undistorted() const;

  // Throws InputError naming the camera when a parameter is not finite or out of range.
  void Check() const;
};

// A rig: named cameras in a fixed order (the order is the camera index used in bit masks).
struct Rig {
  std::vector<Camera> cameras;

  int size() const { return static_cast<int>(cameras.size()); }
  // Index of the camera with this name, or -1.
  int IndexOf(const std::string& name) const;
  const Camera& at(const std::string& name) const;  // throws InputError naming the camera
  void Check() const;
};

}  // namespace handrig
