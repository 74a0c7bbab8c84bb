// Renders a board (OpenCV's drawing) into a pinhole camera view, supersampled so edges sit where the
// geometry puts them. For detection and end-to-end tests.
#pragma once

#include <opencv2/imgproc.hpp>

#include <vector>

#include "calibration/board.h"
#include "calibration/detect.h"
#include "core/camera.h"

namespace handrig::test {

struct RenderedView {
  cv::Mat image;
  std::vector<Eigen::Vector2d> truth;  // every corner's true pixel, by id
};

struct PinholeView {
  int width = 1280;
  int height = 960;
  double f = 1000;
};

inline RenderedView RenderBoardView(const BoardSpec& board, const Rigid3d& cam_from_board, const PinholeView& cam = {},
                                    double blur_sigma = 0) {
  constexpr int kPxPerSquare = 80;
  constexpr int kMargin = 40;
  const cv::Mat flat = DrawBoard(board, kPxPerSquare, kMargin);
  const double s = kPxPerSquare / board.square_m;
  Eigen::Matrix3d K;
  K << cam.f, 0, 0.5 * (cam.width - 1), 0, cam.f, 0.5 * (cam.height - 1), 0, 0, 1;
  const Eigen::Matrix3d R = cam_from_board.rotation.toRotationMatrix();
  Eigen::Matrix3d P;  // board (X, Y, 1) -> image
  P.col(0) = R.col(0);
  P.col(1) = R.col(1);
  P.col(2) = cam_from_board.translation;
  P = K * P;
  Eigen::Matrix3d A;  // flat pixel -> board (X, Y, 1); a square's edge lies half a pixel before its first pixel
  A << 1 / s, 0, -(kMargin - 0.5) / s, 0, 1 / s, -(kMargin - 0.5) / s, 0, 0, 1;
  const Eigen::Matrix3d H = P * A;
  cv::Matx33d h;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) h(i, j) = H(i, j);
  constexpr int kSuper = 4;
  const cv::Matx33d up(kSuper, 0, (kSuper - 1) / 2.0, 0, kSuper, (kSuper - 1) / 2.0, 0, 0, 1);
  cv::Mat hi;
  cv::warpPerspective(flat, hi, up * h, cv::Size(cam.width * kSuper, cam.height * kSuper), cv::INTER_LINEAR,
                      cv::BORDER_CONSTANT, cv::Scalar(150));
  RenderedView v;
  cv::resize(hi, v.image, cv::Size(cam.width, cam.height), 0, 0, cv::INTER_AREA);
  if (blur_sigma > 0) cv::GaussianBlur(v.image, v.image, cv::Size(0, 0), blur_sigma);
  for (const auto& c : board.Corners()) v.truth.push_back((P * Eigen::Vector3d(c.x(), c.y(), 1)).hnormalized());
  return v;
}

// A board pose `distance` in front of the camera, turned by `rvec`, its centre shifted by `shift` (metres).
inline Rigid3d BoardInFront(const Eigen::Vector3d& rvec, const BoardSpec& board, double distance,
                            Eigen::Vector2d shift = {0, 0}) {
  Rigid3d p = Rigid3d::FromRotationVector(rvec, Eigen::Vector3d::Zero());
  const Eigen::Vector3d centre(0.5 * board.squares_x * board.square_m, 0.5 * board.squares_y * board.square_m, 0);
  p.translation = Eigen::Vector3d(shift.x(), shift.y(), distance) - p.rotation * centre;
  return p;
}

}  // namespace handrig::test
