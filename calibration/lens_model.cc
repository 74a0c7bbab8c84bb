#include "calibration/lens_model.h"

#include "core/error.h"

namespace handrig {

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
  HR_CHECK(static_cast<int>(c.distortion.size()) == NumDistortion(c.model), "camera {}: {} distortion values for {}",
           c.name, c.distortion.size(), LensModelName(c.model));
  Camera out;
  out.name = c.name;
  out.width = c.width;
  out.height = c.height;
  out.intrinsics = c.intrinsics;
  out.model = c.model;
  for (size_t i = 0; i < c.distortion.size(); ++i) out.distortion[i] = c.distortion[i];
  out.cam_from_world = c.cam_from_world;
  return out;
}

CalibratedCamera FromCoreCamera(const Camera& c) {
  CalibratedCamera out;
  out.name = c.name;
  out.width = c.width;
  out.height = c.height;
  out.model = c.model;
  out.intrinsics = c.intrinsics;
  out.distortion.assign(c.distortion.begin(), c.distortion.begin() + NumDistortion(c.model));
  out.cam_from_world = c.cam_from_world;
  return out;
}

}  // namespace handrig
