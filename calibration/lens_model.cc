#include "calibration/lens_model.h"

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

Eigen::Vector2d CalibratedCamera::ProjectInCam(const Eigen::Vector3d& point_in_cam) const {
  HR_CHECK(static_cast<int>(distortion.size()) == NumDistortion(model), "camera {}: {} distortion values for {}",
           name, distortion.size(), LensModelName(model));
  Eigen::Vector2d pixel;
  ProjectWithModel(model, intrinsics.data(), distortion.data(), point_in_cam.data(), pixel.data());
  return pixel;
}

void CalibratedCamera::Check(const std::string& where) const {
  if (name.empty()) ThrowInput("{}: a camera has no name", where);
  if (width <= 0 || height <= 0) ThrowInput("{}: camera '{}': image size {}x{} is not positive", where, name, width, height);
  for (double v : intrinsics)
    if (!std::isfinite(v)) ThrowInput("{}: camera '{}': intrinsics are not finite", where, name);
  if (!(intrinsics[0] > 0) || !(intrinsics[1] > 0)) ThrowInput("{}: camera '{}': focal length must be positive", where, name);
  if (static_cast<int>(distortion.size()) != NumDistortion(model))
    ThrowInput("{}: camera '{}': {} distortion values, model {} has {}", where, name, distortion.size(),
               LensModelName(model), NumDistortion(model));
  for (double v : distortion)
    if (!std::isfinite(v)) ThrowInput("{}: camera '{}': distortion is not finite", where, name);
  if (!cam_from_world.translation.allFinite() || !cam_from_world.rotation.coeffs().allFinite() ||
      std::abs(cam_from_world.rotation.norm() - 1.0) > 1e-6)
    ThrowInput("{}: camera '{}': pose is not a finite rigid transform", where, name);
}

Camera ToCoreCamera(const CalibratedCamera& c) {
  if (c.model != LensModel::kOpenCV5)
    ThrowInput("camera '{}': model {} cannot be held by the opencv5 camera of core/camera.h", c.name,
               LensModelName(c.model));
  Camera out;
  out.name = c.name;
  out.width = c.width;
  out.height = c.height;
  out.intrinsics = c.intrinsics;
  for (int i = 0; i < 5; ++i) out.distortion[i] = c.distortion[i];
  out.cam_from_world = c.cam_from_world;
  return out;
}

CalibratedCamera FromCoreCamera(const Camera& c) {
  CalibratedCamera out;
  out.name = c.name;
  out.width = c.width;
  out.height = c.height;
  out.model = LensModel::kOpenCV5;
  out.intrinsics = c.intrinsics;
  out.distortion.assign(c.distortion.begin(), c.distortion.end());
  out.cam_from_world = c.cam_from_world;
  return out;
}

}  // namespace handrig
