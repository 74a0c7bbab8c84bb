#include "core/camera.h"

#include <cmath>

#include "core/error.h"

namespace handrig {

int NumDistortion(LensModel model) {
  switch (model) {
    case LensModel::kOpenCV5: return 5;
    case LensModel::kRational8: return 8;
    case LensModel::kFisheye4: return 4;
  }
  HR_CHECK(false, "unknown lens model {}", static_cast<int>(model));
  return 0;
}

std::string LensModelName(LensModel model) {
  switch (model) {
    case LensModel::kOpenCV5: return "opencv5";
    case LensModel::kRational8: return "opencv8";
    case LensModel::kFisheye4: return "fisheye4";
  }
  HR_CHECK(false, "unknown lens model {}", static_cast<int>(model));
  return "";
}

LensModel ParseLensModel(const std::string& name, const std::string& where) {
  if (name == "opencv5" || name == "pinhole") return LensModel::kOpenCV5;
  if (name == "opencv8" || name == "rational") return LensModel::kRational8;
  if (name == "fisheye4" || name == "fisheye") return LensModel::kFisheye4;
  ThrowInput("{}: lens model '{}' is not one of opencv5 (pinhole), opencv8 (rational), fisheye4 (fisheye)", where,
             name);
}

Eigen::Matrix<double, 3, 4> Rigid3d::Matrix() const {
  Eigen::Matrix<double, 3, 4> m;
  m.leftCols<3>() = rotation.toRotationMatrix();
  m.col(3) = translation;
  return m;
}

Eigen::Vector3d Rigid3d::RotationVector() const {
  const Eigen::AngleAxisd aa(rotation.normalized());
  return aa.axis() * aa.angle();
}

Rigid3d Rigid3d::FromRotationVector(const Eigen::Vector3d& rvec, const Eigen::Vector3d& t) {
  const double angle = rvec.norm();
  Rigid3d pose;
  pose.rotation = angle < 1e-15 ? Eigen::Quaterniond::Identity()
                                : Eigen::Quaterniond(Eigen::AngleAxisd(angle, rvec / angle));
  pose.translation = t;
  return pose;
}

Eigen::Matrix3d Camera::K() const {
  Eigen::Matrix3d k = Eigen::Matrix3d::Identity();
  k(0, 0) = fx();
  k(1, 1) = fy();
  k(0, 2) = cx();
  k(1, 2) = cy();
  return k;
}

Eigen::Vector3d Camera::Center() const { return cam_from_world.Inverse().translation; }

Eigen::Vector2d Camera::Project(const Eigen::Vector3d& point_in_world) const {
  const Eigen::Vector3d point_in_cam = cam_from_world * point_in_world;
  Eigen::Vector2d pixel;
  ProjectWithModel(model, intrinsics.data(), distortion.data(), point_in_cam.data(), pixel.data());
  return pixel;
}

std::optional<Eigen::Vector2d> Camera::ProjectIfInFront(const Eigen::Vector3d& point_in_world) const {
  const Eigen::Vector3d point_in_cam = cam_from_world * point_in_world;
  if (point_in_cam.z() <= 1e-9) return std::nullopt;
  Eigen::Vector2d pixel;
  ProjectWithModel(model, intrinsics.data(), distortion.data(), point_in_cam.data(), pixel.data());
  return pixel;
}

bool Camera::InImage(const Eigen::Vector2d& pixel) const {
  return pixel.x() >= -0.5 && pixel.y() >= -0.5 && pixel.x() < width - 0.5 && pixel.y() < height - 0.5;
}

bool Camera::Undistorted() const {
  for (double v : distortion)
    if (v != 0.0) return false;
  return true;
}

Eigen::Vector2d Camera::UndistortNormalized(const Eigen::Vector2d& distorted) const {
  if (Undistorted()) return distorted;
  const double* d = distortion.data();
  if (model == LensModel::kFisheye4) {
    // Radial only: invert θd = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸) for θ by Newton, then r = tan θ.
    const double rd = distorted.norm();
    if (rd < 1e-12) return distorted;
    double theta = rd;
    for (int iter = 0; iter < 30; ++iter) {
      const double t2 = theta * theta;
      const double f = theta * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))) - rd;
      const double df = 1 + t2 * (3 * d[0] + t2 * (5 * d[1] + t2 * (7 * d[2] + t2 * 9 * d[3])));
      if (std::abs(f) < 1e-15 || df == 0.0) break;
      theta -= f / df;
    }
    return distorted * (std::tan(theta) / rd);
  }
  Eigen::Vector2d u = distorted;
  for (int iter = 0; iter < 30; ++iter) {
    const double x = u.x(), y = u.y();
    Eigen::Vector2d f;
    DistortWithModel(model, d, x, y, &f.x(), &f.y());
    const Eigen::Vector2d residual = f - distorted;
    if (residual.squaredNorm() < 1e-30) break;
    Eigen::Matrix2d jac;
    if (model == LensModel::kOpenCV5) {
      const double r2 = x * x + y * y;
      const double radial = 1 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]));
      const double dradial = d[0] + r2 * (2 * d[1] + 3 * r2 * d[4]);  // d radial / d r2
      jac(0, 0) = radial + x * dradial * 2 * x + 2 * d[2] * y + d[3] * 6 * x;
      jac(0, 1) = x * dradial * 2 * y + 2 * d[2] * x + d[3] * 2 * y;
      jac(1, 0) = y * dradial * 2 * x + d[2] * 2 * x + 2 * d[3] * y;
      jac(1, 1) = radial + y * dradial * 2 * y + d[2] * 6 * y + 2 * d[3] * x;
    } else {
      // Central differences: Newton needs the Jacobian only approximately; the residual sets the accuracy.
      const double h = 1e-7;
      for (int c = 0; c < 2; ++c) {
        Eigen::Vector2d p = u, m = u, fp, fm;
        p[c] += h;
        m[c] -= h;
        DistortWithModel(model, d, p.x(), p.y(), &fp.x(), &fp.y());
        DistortWithModel(model, d, m.x(), m.y(), &fm.x(), &fm.y());
        jac.col(c) = (fp - fm) / (2 * h);
      }
    }
    u -= jac.inverse() * residual;
  }
  return u;
}

Eigen::Vector2d Camera::PixelToNormalized(const Eigen::Vector2d& pixel) const {
  const Eigen::Vector2d distorted((pixel.x() - cx()) / fx(), (pixel.y() - cy()) / fy());
  return UndistortNormalized(distorted);
}

Eigen::Vector2d Camera::NormalizedToPixel(const Eigen::Vector2d& normalized) const {
  Eigen::Vector2d d;
  DistortWithModel(model, distortion.data(), normalized.x(), normalized.y(), &d.x(), &d.y());
  return {fx() * d.x() + cx(), fy() * d.y() + cy()};
}

void Camera::Check() const {
  if (name.empty()) ThrowInput("camera: empty name");
  if (width <= 0 || height <= 0) ThrowInput("camera '{}': image size {}x{} is not positive", name, width, height);
  for (double v : intrinsics)
    if (!std::isfinite(v)) ThrowInput("camera '{}': intrinsics are not finite", name);
  if (fx() <= 0 || fy() <= 0) ThrowInput("camera '{}': focal length must be positive", name);
  for (double v : distortion)
    if (!std::isfinite(v)) ThrowInput("camera '{}': distortion is not finite", name);
  for (int i = NumDistortion(model); i < kMaxDistortion; ++i)
    if (distortion[i] != 0.0)
      ThrowInput("camera '{}': distortion value {} is {} but model {} has {} values", name, i + 1, distortion[i],
                 LensModelName(model), NumDistortion(model));
  if (!cam_from_world.translation.allFinite() || !cam_from_world.rotation.coeffs().allFinite() ||
      std::abs(cam_from_world.rotation.norm() - 1.0) > 1e-6) {
    ThrowInput("camera '{}': pose cam_from_world is not a finite rigid transform", name);
  }
}

int Rig::IndexOf(const std::string& name) const {
  for (int i = 0; i < size(); ++i)
    if (cameras[i].name == name) return i;
  return -1;
}

const Camera& Rig::at(const std::string& name) const {
  const int i = IndexOf(name);
  if (i < 0) ThrowInput("camera '{}' is not in the rig", name);
  return cameras[i];
}

void Rig::Check() const {
  for (int i = 0; i < size(); ++i) {
    cameras[i].Check();
    for (int j = 0; j < i; ++j)
      if (cameras[j].name == cameras[i].name) ThrowInput("camera '{}' appears twice in the rig", cameras[i].name);
  }
}

}  // namespace handrig
