// Synthetic board observations for calibration tests: board poses moving through the capture volume,
// projected through the true cameras, kept where a corner is in the image and the board faces the camera.
#pragma once

#include <Eigen/Geometry>

#include <cmath>
#include <random>
#include <vector>

#include "calibration/board.h"
#include "calibration/detect.h"
#include "calibration/lens_model.h"
#include "core/camera.h"

namespace handrig::test {

struct SyntheticBoards {
  std::vector<CameraDetections> detections;  // one per camera, in rig order
  std::vector<Rigid3d> world_from_board;     // per frame
  int partial_detections = 0;                // detections missing some corners
  int total_detections = 0;
};

struct SyntheticBoardOptions {
  int num_poses = 120;
  double noise_px = 0.2;                   // Gaussian sigma per coordinate
  Eigen::Vector3d centre{0.0, 0.0, 1.0};  // volume centre
  double spread_m = 0.25;                  // board centres within +-spread of the centre
  double max_view_angle_deg = 75.0;        // the face must point within this angle of the camera
  int min_corners = 6;
  int64_t first_frame = 0;
  uint64_t seed = 3;
};

inline SyntheticBoards MakeBoardObservations(const std::vector<CalibratedCamera>& cameras, const BoardSpec& board,
                                             const SyntheticBoardOptions& o) {
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::normal_distribution<double> gauss(0.0, 1.0);
  SyntheticBoards out;
  out.detections.resize(cameras.size());
  for (size_t c = 0; c < cameras.size(); ++c) {
    out.detections[c].camera = cameras[c].name;
    out.detections[c].width = cameras[c].width;
    out.detections[c].height = cameras[c].height;
  }
  const Eigen::Vector3d board_centre(0.5 * board.squares_x * board.square_m, 0.5 * board.squares_y * board.square_m, 0);
  const auto corners = board.Corners();
  for (int f = 0; f < o.num_poses; ++f) {
    // Face normal (out of the printed face = -z of the board) uniform on the sphere.
    Eigen::Vector3d face(gauss(rng), gauss(rng), gauss(rng));
    face.normalize();
    const Eigen::Vector3d z = -face;
    Eigen::Vector3d x = z.cross(Eigen::Vector3d(unit(rng), unit(rng), unit(rng))).normalized();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d r;
    r << x, y, z;
    const Eigen::Vector3d centre = o.centre + o.spread_m * Eigen::Vector3d(unit(rng), unit(rng), unit(rng));
    Rigid3d world_from_board;
    world_from_board.rotation = Eigen::Quaterniond(r).normalized();
    world_from_board.translation = centre - world_from_board.rotation * board_centre;
    out.world_from_board.push_back(world_from_board);
    for (size_t c = 0; c < cameras.size(); ++c) {
      const CalibratedCamera& cam = cameras[c];
      const Eigen::Vector3d to_cam = (cam.Center() - centre).normalized();
      if (face.dot(to_cam) < std::cos(o.max_view_angle_deg * M_PI / 180)) continue;
      BoardDetection d;
      d.frame = o.first_frame + f;
      for (int id = 0; id < board.num_corners(); ++id) {
        const Eigen::Vector3d in_cam = cam.cam_from_world * (world_from_board * corners[id]);
        if (in_cam.z() < 0.05) continue;
        Eigen::Vector2d px = cam.ProjectInCam(in_cam);
        px += o.noise_px * Eigen::Vector2d(gauss(rng), gauss(rng));
        if (px.x() < 2 || px.y() < 2 || px.x() > cam.width - 3 || px.y() > cam.height - 3) continue;
        d.ids.push_back(id);
        d.pixels.push_back(px);
      }
      if (static_cast<int>(d.ids.size()) < o.min_corners) continue;
      d.quality = MeasureQuality(d.pixels, cam.width, cam.height, cv::Mat());
      if (static_cast<int>(d.ids.size()) < board.num_corners()) ++out.partial_detections;
      ++out.total_detections;
      out.detections[c].detections.push_back(std::move(d));
      ++out.detections[c].frames_read;
    }
  }
  return out;
}

// Expresses true cameras in the frame of camera `reference` (what a calibration with --world camera:REF gives).
inline std::vector<CalibratedCamera> InFrameOf(std::vector<CalibratedCamera> cameras, size_t reference) {
  const Rigid3d world_from_ref = cameras[reference].cam_from_world.Inverse();
  for (auto& c : cameras) c.cam_from_world = c.cam_from_world * world_from_ref;
  return cameras;
}

}  // namespace handrig::test
