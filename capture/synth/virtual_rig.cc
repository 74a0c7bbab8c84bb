#include "capture/synth/virtual_rig.h"

#include <cmath>
#include <random>

#include "core/error.h"

namespace handrig {

void DomeRigOptions::Check() const {
  if (num_cameras < 1 || num_cameras > 64) ThrowInput("--cameras: {} is outside 1..64", num_cameras);
  if (!(radius_m > 0.1)) ThrowInput("rig radius_m must be above 0.1 m");
  if (width < 16 || height < 16) ThrowInput("rig resolution {}x{} is too small", width, height);
  if (!(horizontal_fov_deg > 5 && horizontal_fov_deg < 150)) ThrowInput("rig horizontal_fov_deg must be in (5, 150)");
  if (!(min_elevation_deg < max_elevation_deg) || min_elevation_deg < -89 || max_elevation_deg > 89)
    ThrowInput("rig elevation range [{}, {}] is invalid", min_elevation_deg, max_elevation_deg);
  if (!(distortion_scale >= 0 && distortion_scale <= 3)) ThrowInput("rig distortion_scale must be in [0, 3]");
}

Rigid3d LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target, const Eigen::Vector3d& up) {
  const Eigen::Vector3d z = (target - center).normalized();  // optical axis
  Eigen::Vector3d x = z.cross(up);                           // image right
  if (x.norm() < 1e-9) x = z.cross(Eigen::Vector3d::UnitX());
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);  // image down
  Eigen::Matrix3d world_from_cam;
  world_from_cam << x, y, z;
  Rigid3d cam_from_world;
  cam_from_world.rotation = Eigen::Quaterniond(world_from_cam.transpose()).normalized();
  cam_from_world.translation = -(cam_from_world.rotation * center);
  return cam_from_world;
}

Rig MakeDomeRig(const DomeRigOptions& o) {
  o.Check();
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  const double kPi = 3.14159265358979323846;
  const double golden = kPi * (3.0 - std::sqrt(5.0));
  const double s_min = std::sin(o.min_elevation_deg * kPi / 180), s_max = std::sin(o.max_elevation_deg * kPi / 180);
  Rig rig;
  for (int i = 0; i < o.num_cameras; ++i) {
    // Fibonacci lattice on the spherical band: even coverage for any N.
    const double s = s_min + (s_max - s_min) * (i + 0.5) / o.num_cameras;
    const double ring = std::sqrt(1 - s * s);
    const double azimuth = golden * i;
    const Eigen::Vector3d dir(ring * std::cos(azimuth), ring * std::sin(azimuth), s);
    const double radius = o.radius_m * (1.0 + 0.04 * unit(rng));
    const Eigen::Vector3d center = o.centre + radius * dir;
    const Eigen::Vector3d target = o.centre + o.aim_jitter_m * Eigen::Vector3d(unit(rng), unit(rng), unit(rng));
    Camera cam;
    char name[16];
    std::snprintf(name, sizeof(name), "cam%02d", i);
    cam.name = name;
    cam.width = o.width;
    cam.height = o.height;
    const double f = 0.5 * o.width / std::tan(0.5 * o.horizontal_fov_deg * kPi / 180) * (1.0 + 0.02 * unit(rng));
    cam.intrinsics = {f, f * (1.0 + 0.001 * unit(rng)), 0.5 * (o.width - 1) + 0.01 * o.width * unit(rng),
                      0.5 * (o.height - 1) + 0.01 * o.height * unit(rng)};
    const double d = o.distortion_scale;
    cam.distortion = {d * 0.06 * unit(rng), d * 0.03 * unit(rng), d * 0.0008 * unit(rng), d * 0.0008 * unit(rng),
                      d * 0.005 * unit(rng)};
    // Looking up from below needs a different "up" to stay well conditioned.
    cam.cam_from_world = LookAt(center, target, std::abs(dir.z()) > 0.97 ? Eigen::Vector3d::UnitX()
                                                                         : Eigen::Vector3d::UnitZ());
    rig.cameras.push_back(cam);
  }
  return rig;
}

}  // namespace handrig
