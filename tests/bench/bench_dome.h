// The benchmarks' camera dome (n cameras of 1920x1080 on a sphere of 1.1 m around (0, 0, 1), looking at it,
// mild opencv5 distortion) and its catalogue session. Header-only: the benchmarks link one module library each.
#pragma once

#include <fmt/format.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <vector>

#include "core/camera.h"
#include "core/catalog.h"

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

struct BenchSession {
  session_id_t session;
  sequence_id_t sequence;
  std::vector<camera_id_t> cameras;  // in rig order
  std::vector<frame_id_t> frames;    // frame index order
};

// Session "bench" with the rig's cameras and their calibration, and one sequence "bench_seq" of `frames`
// frames at 30 fps, in one transaction.
inline BenchSession AddBenchSession(Catalog& catalog, const Rig& rig, int64_t frames) {
  BenchSession out;
  auto tx = catalog.Begin();
  out.session = catalog.AddSession({session_id_t(), "bench", "", "synth", "", "{}"});
  std::vector<CameraParameters> params;
  for (const Camera& c : rig.cameras) {
    CameraInfo info;
    info.session = out.session;
    info.name = c.name;
    info.width = c.width;
    info.height = c.height;
    out.cameras.push_back(catalog.AddCamera(info));
    params.push_back(ParametersOf(out.cameras.back(), c));
  }
  CalibrationInfo calib;
  calib.session = out.session;
  calib.method = "synthetic";
  catalog.AddCalibration(calib, params);
  out.sequence = catalog.AddSequence({sequence_id_t(), out.session, "bench_seq", "random", 30.0, 0});
  std::vector<FrameInfo> fr;
  for (int64_t i = 0; i < frames; ++i) fr.push_back({frame_id_t(), out.sequence, i, i / 30.0, false});
  out.frames = catalog.AddFrames(fr);
  tx.Commit();
  return out;
}

}  // namespace handrig::bench
