#include "calibration/lens_model.h"

#include "core/error.h"
#include "core/number.h"

namespace handrig {

Eigen::Vector2d CalibratedCamera::ProjectInCam(const Eigen::Vector3d& point_in_cam) const {
  HR_CHECK(static_cast<int>(distortion.size()) == NumDistortion(model), "camera {}: {} distortion values for {}",
           name, distortion.size(), LensModelName(model));
  Eigen::Vector2d pixel;
  ProjectWithModel(model, intrinsics.data(), distortion.data(), point_in_cam.data(), pixel.data());
  return pixel;
}

namespace {
// Accepted ranges of calibrated values: finite values beyond these (focal 1e308, distortion 1e300) would
// overflow projections downstream; every real lens and rig sits well inside.
constexpr double kMinFocalPx = 1e-3, kMaxFocalPx = 1e7;
constexpr double kMaxPrincipalPx = 1e7;
constexpr double kMaxDistortionValue = 1e4;
constexpr double kMaxTranslationM = 1e5;
}  // namespace

void CalibratedCamera::Check(const std::string& where) const {
  if (name.empty()) ThrowInput("{}: a camera has no name", where);
  if (width <= 0 || height <= 0) ThrowInput("{}: camera '{}': image size {}x{} is not positive", where, name, width, height);
  if (width > kMaxImageSide || height > kMaxImageSide)
    ThrowInput("{}: camera '{}': image size {}x{} is outside [1, {}] pixels", where, name, width, height, kMaxImageSide);
  for (double v : intrinsics)
    if (!std::isfinite(v)) ThrowInput("{}: camera '{}': intrinsics are not finite", where, name);
  if (!(intrinsics[0] > 0) || !(intrinsics[1] > 0)) ThrowInput("{}: camera '{}': focal length must be positive", where, name);
  // Finite but absurd values (1e308) would overflow the projection; the ranges hold every real lens.
  const std::string cam = fmt::format("{}: camera '{}'", where, name);
  CheckRange(intrinsics[0], cam + ": focal length fx (px)", kMinFocalPx, kMaxFocalPx);
  CheckRange(intrinsics[1], cam + ": focal length fy (px)", kMinFocalPx, kMaxFocalPx);
  CheckRange(intrinsics[2], cam + ": principal point cx (px)", -kMaxPrincipalPx, kMaxPrincipalPx);
  CheckRange(intrinsics[3], cam + ": principal point cy (px)", -kMaxPrincipalPx, kMaxPrincipalPx);
  if (static_cast<int>(distortion.size()) != NumDistortion(model))
    ThrowInput("{}: camera '{}': {} distortion values, model {} has {}", where, name, distortion.size(),
               LensModelName(model), NumDistortion(model));
  for (double v : distortion)
    if (!std::isfinite(v)) ThrowInput("{}: camera '{}': distortion is not finite", where, name);
  for (size_t i = 0; i < distortion.size(); ++i)
    CheckRange(distortion[i], fmt::format("{}: distortion[{}]", cam, i), -kMaxDistortionValue, kMaxDistortionValue);
  if (!cam_from_world.translation.allFinite() || !cam_from_world.rotation.coeffs().allFinite() ||
      std::abs(cam_from_world.rotation.norm() - 1.0) > 1e-6)
    ThrowInput("{}: camera '{}': pose is not a finite rigid transform", where, name);
  for (int i = 0; i < 3; ++i)
    CheckRange(cam_from_world.translation[i], fmt::format("{}: translation[{}] (m)", cam, i), -kMaxTranslationM,
               kMaxTranslationM);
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
