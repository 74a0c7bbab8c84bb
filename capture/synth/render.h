// A small CPU renderer for the virtual rig: the two hands as shaded, z-buffered bone capsules, and a ChArUco
// board warped through each camera's projection (distortion included: every pixel is a ray of the true camera).
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include <cstdint>
#include <vector>

#include "capture/synth/hand_geometry.h"
#include "core/camera.h"

namespace handrig {

// Undistorted normalised coordinates of every pixel of a camera, from an exact grid every few pixels and
// bilinear interpolation in between (the distortion is smooth; the interpolation error is far below 0.01 px).
class RayGrid {
 public:
  explicit RayGrid(const Camera& camera, int step = 4);
  // Ray direction (unit, camera frame) through pixel (u, v) (OpenCV centre convention, sub-pixel allowed).
  Eigen::Vector3d Ray(double u, double v) const;
  // Cached rays through pixel centres (x, y) and through pixel corners (x - 0.5, y - 0.5), 0 <= x <= width.
  const Eigen::Vector3f& PixelRay(int x, int y) const { return pixel_rays_[static_cast<size_t>(y) * width_ + x]; }
  const Eigen::Vector3f& CornerRay(int x, int y) const { return corner_rays_[static_cast<size_t>(y) * (width_ + 1) + x]; }

 private:
  int step_, cols_, rows_, width_, height_;
  std::vector<Eigen::Vector2d> grid_;
  std::vector<Eigen::Vector3f> pixel_rays_, corner_rays_;
};

struct RenderOptions {
  bool color = true;  // BGR (hands in two colours) or gray (two brightness levels)
};

// Renders both hands as seen by `camera`. Left hand warm skin tone, right hand blue (gray: bright vs dark).
cv::Mat RenderHands(const Camera& camera, const RayGrid& rays, const std::vector<Capsule>& capsules,
                    const RenderOptions& options);

// A ChArUco board as OpenCV 4.6's aruco module draws it (DICT_4X4_50 markers in the white squares, ids
// row-major; square (col, row) black when col + row is even). Board frame: x along the columns, y along the rows,
// z into the printed face; corner ids as OpenCV's: id = row * (squares_x - 1) + col at ((col + 1) square,
// (row + 1) square, 0). Only odd row counts (OpenCV 4.6 changed the even-row layout).
struct CharucoPattern {
  int squares_x = 7, squares_y = 5;
  double square_m = 0.05, marker_m = 0.0375;
  double margin_m = 0.015;  // white border around the squares
  void Check() const;      // InputError naming the field
  // Reflectance 0 (black) .. 1 (white) at board point (x, y) in metres; negative outside the board's sheet.
  double Reflectance(double x, double y) const;
  // The 4x4 bits (row-major, 1 = white) of DICT_4X4_50 marker `id` (0..49).
  static uint16_t MarkerBits(int id);
};

// Renders the board at `world_from_board` (its back is plain grey): a pixel whose four corners see the same
// reflectance takes it, the others (edges) average 4x4 samples.
cv::Mat RenderBoard(const Camera& camera, const RayGrid& rays, const CharucoPattern& board,
                    const Rigid3d& world_from_board, const RenderOptions& options);

}  // namespace handrig
