// The benchmarks' camera dome: n cameras of 1920x1080 on a sphere of 1.1 m around (0, 0, 1), looking at it,
// mild opencv5 distortion. Header-only: the benchmarks link one module library each.
#pragma once

#include <fmt/format.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

#include "core/camera.h"

namespace handrig::bench {

inline Rig Dome(int n) {
  Rig rig;
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double s = std::sin(-0.4) + (std::sin(1.3) - std::sin(-0.4)) * (i + 0.5) / n;
    const double ring = std::sqrt(1 - s * s);
    const Eigen::Vector3d centre(0, 0, 1);
    const Eigen::Vector3d c =
        centre + 1.1 * Eigen::Vector3d(ring * std::cos(golden * i), ring * std::sin(golden * i), s);
    const Eigen::Vector3d z = (centre - c).normalized();
    Eigen::Vector3d x = z.cross(std::abs(s) > 0.97 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitZ()).normalized();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d world_from_cam;
    world_from_cam << x, y, z;
    Camera cam;
    cam.name = fmt::format("cam{:02d}", i);
    cam.width = 1920;
    cam.height = 1080;
    const double f = 0.5 * 1920 / std::tan(17.0 * M_PI / 180);
    cam.intrinsics = {f, f, 959.5, 539.5};
    cam.distortion = {0.03 * ((i % 5) - 2) / 2.0, 0.01, 0.0002, -0.0002, 0.0};
    cam.cam_from_world.rotation = Eigen::Quaterniond(world_from_cam.transpose()).normalized();
    cam.cam_from_world.translation = -(cam.cam_from_world.rotation * c);
    rig.cameras.push_back(cam);
  }
  return rig;
}

}  // namespace handrig::bench
