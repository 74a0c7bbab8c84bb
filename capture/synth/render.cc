#include "capture/synth/render.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.h"

namespace handrig {

namespace {

// DICT_4X4_50 of OpenCV's aruco module, each marker's 4x4 bits row-major (most significant bit first),
// 1 = white, as Dictionary::getBitsFromByteList gives them.
constexpr uint16_t kDict4x4_50[50] = {
    0xb532, 0x0f9a, 0x332d, 0x9946, 0x549e, 0x79cd, 0x9e2e, 0xc4f2, 0xfeda, 0xcf56,
    0xf991, 0x11a7, 0x0eb7, 0x2a0f, 0x24b1, 0x263e, 0x4665, 0x6600, 0x6c5e, 0x76af,
    0x868b, 0xb02b, 0xccd5, 0xdd82, 0xfe47, 0x9471, 0xace4, 0xa554, 0x2123, 0x346f,
    0x4415, 0x57b2, 0x9ecf, 0xf0cb, 0x08ae, 0x0929, 0x1875, 0x04ff, 0x0df6, 0x1c5a,
    0x1718, 0x2a28, 0x328c, 0x38b2, 0x24e8, 0x2eeb, 0x2d3f, 0x4b64, 0x502e, 0x5013,
};

constexpr double kBackground = 0.18;  // grey of the empty volume
constexpr double kBoardBack = 0.55;   // the board's unprinted back

}  // namespace

RayGrid::RayGrid(const Camera& camera, int step) : step_(step), width_(camera.width), height_(camera.height) {
  HR_CHECK(step >= 1, "grid step {}", step);
  cols_ = (camera.width + step - 1) / step + 2;
  rows_ = (camera.height + step - 1) / step + 2;
  grid_.resize(static_cast<size_t>(cols_) * rows_);
  for (int r = 0; r < rows_; ++r)
    for (int c = 0; c < cols_; ++c)
      grid_[static_cast<size_t>(r) * cols_ + c] =
          camera.PixelToNormalized(Eigen::Vector2d((c - 1) * step, (r - 1) * step));
  pixel_rays_.resize(static_cast<size_t>(width_) * height_);
  for (int y = 0; y < height_; ++y)
    for (int x = 0; x < width_; ++x) pixel_rays_[static_cast<size_t>(y) * width_ + x] = Ray(x, y).cast<float>();
  corner_rays_.resize(static_cast<size_t>(width_ + 1) * (height_ + 1));
  for (int y = 0; y <= height_; ++y)
    for (int x = 0; x <= width_; ++x)
      corner_rays_[static_cast<size_t>(y) * (width_ + 1) + x] = Ray(x - 0.5, y - 0.5).cast<float>();
}

Eigen::Vector3d RayGrid::Ray(double u, double v) const {
  const double gx = std::clamp(u / step_ + 1, 0.0, cols_ - 1.001), gy = std::clamp(v / step_ + 1, 0.0, rows_ - 1.001);
  const int c = static_cast<int>(gx), r = static_cast<int>(gy);
  const double fx = gx - c, fy = gy - r;
  const auto& a = grid_[static_cast<size_t>(r) * cols_ + c];
  const auto& b = grid_[static_cast<size_t>(r) * cols_ + c + 1];
  const auto& d = grid_[static_cast<size_t>(r + 1) * cols_ + c];
  const auto& e = grid_[static_cast<size_t>(r + 1) * cols_ + c + 1];
  const Eigen::Vector2d n = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * d + fx * e);
  return Eigen::Vector3d(n.x(), n.y(), 1.0).normalized();
}

cv::Mat RenderHands(const Camera& camera, const RayGrid& rays, const std::vector<Capsule>& capsules,
                    const RenderOptions& options) {
  const int W = camera.width, H = camera.height;
  std::vector<float> depth(static_cast<size_t>(W) * H, std::numeric_limits<float>::infinity());
  std::vector<int16_t> owner(static_cast<size_t>(W) * H, -1);
  std::vector<Capsule> in_cam(capsules.size());
  for (size_t i = 0; i < capsules.size(); ++i) {
    in_cam[i] = capsules[i];
    in_cam[i].a = camera.cam_from_world * capsules[i].a;
    in_cam[i].b = camera.cam_from_world * capsules[i].b;
  }
  const Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < in_cam.size(); ++i) {
    const Capsule& c = in_cam[i];
    const double zmin = std::min(c.a.z(), c.b.z()) - c.radius;
    if (zmin < 0.05) continue;  // at or behind the camera: the rig never puts a hand there
    // Screen box: both ends and the radius, with a margin for the distortion across the box.
    double u0 = 1e9, v0 = 1e9, u1 = -1e9, v1 = -1e9;
    for (const Eigen::Vector3d* p : {&c.a, &c.b}) {
      double pix[2];
      ProjectWithModel(camera.model, camera.intrinsics.data(), camera.distortion.data(), p->data(), pix);
      u0 = std::min(u0, pix[0]);
      u1 = std::max(u1, pix[0]);
      v0 = std::min(v0, pix[1]);
      v1 = std::max(v1, pix[1]);
    }
    const double pad = camera.fx() * c.radius / zmin * 1.15 + 2;
    const int x0 = std::max(0, static_cast<int>(std::floor(u0 - pad))), x1 = std::min(W - 1, static_cast<int>(std::ceil(u1 + pad)));
    const int y0 = std::max(0, static_cast<int>(std::floor(v0 - pad))), y1 = std::min(H - 1, static_cast<int>(std::ceil(v1 + pad)));
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        const Eigen::Vector3d dir = rays.PixelRay(x, y).cast<double>();
        const auto t = IntersectCapsule(origin, dir, c);
        if (!t) continue;
        const size_t k = static_cast<size_t>(y) * W + x;
        if (*t < depth[k]) {
          depth[k] = static_cast<float>(*t);
          owner[k] = static_cast<int16_t>(i);
        }
      }
    }
  }
  // Shading: a head light and a key light from above the rig (world z), Lambert plus ambient.
  const Eigen::Vector3d key_in_cam = (camera.cam_from_world.rotation * Eigen::Vector3d(0.3, -0.2, 1.0)).normalized();
  cv::Mat image(H, W, options.color ? CV_8UC3 : CV_8UC1);
  const double albedo_gray[2] = {0.92, 0.55};
  const double albedo_bgr[2][3] = {{0.55, 0.70, 0.95}, {0.90, 0.62, 0.35}};  // left: skin, right: blue
  for (int y = 0; y < H; ++y) {
    for (int x = 0; x < W; ++x) {
      const size_t k = static_cast<size_t>(y) * W + x;
      double shade = kBackground;
      int hand = -1;
      if (owner[k] >= 0) {
        const Capsule& c = in_cam[owner[k]];
        const Eigen::Vector3d dir = rays.PixelRay(x, y).cast<double>();
        const Eigen::Vector3d p = depth[k] * dir;
        const Eigen::Vector3d ba = c.b - c.a;
        const double h = std::clamp((p - c.a).dot(ba) / std::max(ba.squaredNorm(), 1e-12), 0.0, 1.0);
        const Eigen::Vector3d n = (p - (c.a + h * ba)).normalized();
        shade = 0.22 + 0.55 * std::max(0.0, -n.dot(dir)) + 0.3 * std::max(0.0, n.dot(key_in_cam));
        hand = c.hand;
      }
      if (options.color) {
        auto* px = image.ptr<cv::Vec3b>(y) + x;
        for (int ch = 0; ch < 3; ++ch) {
          const double v = hand < 0 ? shade : shade * albedo_bgr[hand][ch];
          (*px)[ch] = static_cast<uint8_t>(std::clamp(std::lround(255 * v), 0L, 255L));
        }
      } else {
        const double v = hand < 0 ? shade : shade * albedo_gray[hand];
        image.at<uint8_t>(y, x) = static_cast<uint8_t>(std::clamp(std::lround(255 * v), 0L, 255L));
      }
    }
  }
  return image;
}

void CharucoPattern::Check() const {
  if (squares_x < 3 || squares_x > 20) ThrowInput("board squares_x: {} is outside 3..20", squares_x);
  if (squares_y < 3 || squares_y > 20) ThrowInput("board squares_y: {} is outside 3..20", squares_y);
  if (squares_y % 2 == 0)
    ThrowInput("board squares_y: {} is even; OpenCV 4.6 changed the ChArUco layout of even row counts, use an odd one",
               squares_y);
  if (squares_x * squares_y / 2 > 50) ThrowInput("board: {}x{} needs more than the 50 markers of DICT_4X4_50", squares_x, squares_y);
  if (!(square_m > 0.005 && square_m < 0.5)) ThrowInput("board square_m: {} is outside (0.005, 0.5) m", square_m);
  if (!(marker_m > 0 && marker_m < square_m)) ThrowInput("board marker_m: {} must be in (0, square_m)", marker_m);
  if (!(margin_m >= 0)) ThrowInput("board margin_m must be >= 0");
}

uint16_t CharucoPattern::MarkerBits(int id) {
  HR_CHECK(id >= 0 && id < 50, "marker id {}", id);
  return kDict4x4_50[id];
}

double CharucoPattern::Reflectance(double x, double y) const {
  const double w = squares_x * square_m, h = squares_y * square_m;
  if (x < -margin_m || y < -margin_m || x > w + margin_m || y > h + margin_m) return -1;
  if (x < 0 || y < 0 || x >= w || y >= h) return 1;
  const int col = static_cast<int>(x / square_m), row = static_cast<int>(y / square_m);
  if ((col + row) % 2 == 0) return 0;  // black square
  // White square: marker id = index among white squares, row-major.
  const int id = (row * squares_x + col) / 2;
  const double inset = 0.5 * (square_m - marker_m);
  const double mx = (x - col * square_m - inset) / marker_m, my = (y - row * square_m - inset) / marker_m;
  if (mx < 0 || my < 0 || mx >= 1 || my >= 1) return 1;
  const int cx = static_cast<int>(mx * 6), cy = static_cast<int>(my * 6);  // 4x4 bits inside a one-cell border
  if (cx == 0 || cy == 0 || cx == 5 || cy == 5) return 0;
  const int bit = (cy - 1) * 4 + (cx - 1);
  return (MarkerBits(id) >> (15 - bit)) & 1 ? 1 : 0;
}

cv::Mat RenderBoard(const Camera& camera, const RayGrid& rays, const CharucoPattern& board,
                    const Rigid3d& world_from_board, const RenderOptions& options) {
  const int W = camera.width, H = camera.height;
  const Rigid3d board_from_cam = world_from_board.Inverse() * camera.cam_from_world.Inverse();
  const Eigen::Vector3d origin = board_from_cam.translation;  // camera centre in the board frame
  const Eigen::Matrix3d R = board_from_cam.rotation.toRotationMatrix();
  const bool sees_front = origin.z() < 0;  // z points into the printed face
  cv::Mat image(H, W, options.color ? CV_8UC3 : CV_8UC1);
  image.setTo(cv::Scalar::all(std::lround(255 * kBackground)));
  // Only the pixels inside the sheet's projected box need rays.
  int x0 = 0, y0 = 0, x1 = W - 1, y1 = H - 1;
  {
    const double m = board.margin_m + 0.01, w = board.squares_x * board.square_m + m, h = board.squares_y * board.square_m + m;
    double u0 = 1e9, v0 = 1e9, u1 = -1e9, v1 = -1e9;
    bool all_in_front = true;
    for (const Eigen::Vector3d& corner : {Eigen::Vector3d(-m, -m, 0), Eigen::Vector3d(w, -m, 0), Eigen::Vector3d(-m, h, 0),
                                          Eigen::Vector3d(w, h, 0)}) {
      const Eigen::Vector3d in_cam = camera.cam_from_world * (world_from_board * corner);
      if (in_cam.z() < 0.05) {
        all_in_front = false;
        break;
      }
      double pix[2];
      ProjectWithModel(camera.model, camera.intrinsics.data(), camera.distortion.data(), in_cam.data(), pix);
      u0 = std::min(u0, pix[0]);
      u1 = std::max(u1, pix[0]);
      v0 = std::min(v0, pix[1]);
      v1 = std::max(v1, pix[1]);
    }
    if (all_in_front) {
      x0 = std::max(0, static_cast<int>(u0) - 3);
      x1 = std::min(W - 1, static_cast<int>(u1) + 3);
      y0 = std::max(0, static_cast<int>(v0) - 3);
      y1 = std::min(H - 1, static_cast<int>(v1) + 3);
    }
  }
  auto sample = [&](const Eigen::Vector3d& ray) {
    const Eigen::Vector3d d = R * ray;
    if (std::abs(d.z()) < 1e-12) return kBackground;
    const double t = -origin.z() / d.z();
    if (t <= 0) return kBackground;
    const double r = board.Reflectance(origin.x() + t * d.x(), origin.y() + t * d.y());
    if (r < 0) return kBackground;
    return sees_front ? 0.06 + 0.86 * r : kBoardBack;
  };
  // Reflectance at the pixel corners of the box, shared by neighbouring pixels.
  const int bw = x1 - x0 + 2;
  std::vector<double> corner((static_cast<size_t>(y1 - y0 + 2)) * bw);
  for (int y = y0; y <= y1 + 1; ++y)
    for (int x = x0; x <= x1 + 1; ++x) corner[static_cast<size_t>(y - y0) * bw + (x - x0)] = sample(rays.CornerRay(x, y).cast<double>());
  constexpr int kSub = 4;
  for (int y = y0; y <= y1; ++y) {
    for (int x = x0; x <= x1; ++x) {
      const size_t k = static_cast<size_t>(y - y0) * bw + (x - x0);
      const double c00 = corner[k], c01 = corner[k + 1], c10 = corner[k + bw], c11 = corner[k + bw + 1];
      double value = c00;
      if (c00 != c01 || c00 != c10 || c00 != c11) {
        double sum = 0;
        for (int sy = 0; sy < kSub; ++sy)
          for (int sx = 0; sx < kSub; ++sx) sum += sample(rays.Ray(x + (sx + 0.5) / kSub - 0.5, y + (sy + 0.5) / kSub - 0.5));
        value = sum / (kSub * kSub);
      }
      const uint8_t level = static_cast<uint8_t>(std::clamp(std::lround(255 * value), 0L, 255L));
      if (options.color) image.at<cv::Vec3b>(y, x) = cv::Vec3b(level, level, level);
      else image.at<uint8_t>(y, x) = level;
    }
  }
  return image;
}

}  // namespace handrig
