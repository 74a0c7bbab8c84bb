#include "calibration/intrinsics.h"

#include <opencv2/calib3d.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <set>

#include "core/error.h"

namespace handrig {

void IntrinsicsOptions::Check() const {
  if (max_views < 4) ThrowInput("intrinsics max_views: {} must be at least 4", max_views);
  if (grid < 1 || grid > 64) ThrowInput("intrinsics grid: {} must be 1..64", grid);
  if (min_views < 3) ThrowInput("intrinsics min_views: {} must be at least 3", min_views);
  if (!(max_view_rms_px > 0)) ThrowInput("--max-view-rms: {} must be positive", max_view_rms_px);
  if (!(max_rms_px > 0)) ThrowInput("intrinsics max_rms_px: {} must be positive", max_rms_px);
  if (!(max_homography_rms_px > 0)) ThrowInput("intrinsics max_homography_rms_px: {} must be positive", max_homography_rms_px);
}

nlohmann::json IntrinsicsOptions::ToJson() const {
  return {{"model", LensModelName(model)}, {"max_views", max_views}, {"grid", grid}, {"min_views", min_views},
          {"max_view_rms_px", max_view_rms_px}, {"max_rms_px", max_rms_px}, {"max_homography_rms_px", max_homography_rms_px}};
}

bool SpansTwoDimensions(const BoardSpec& board, const BoardDetection& d) {
  std::set<int> rows, cols;
  for (int id : d.ids) {
    rows.insert(id / board.corners_x());
    cols.insert(id % board.corners_x());
  }
  return rows.size() >= 2 && cols.size() >= 2 && d.ids.size() >= 6;
}

namespace {

using Points3 = std::vector<cv::Point3f>;
using Points2 = std::vector<cv::Point2f>;

Points3 ObjectPoints(const BoardSpec& board, const BoardDetection& d) {
  Points3 obj;
  for (int id : d.ids) {
    const Eigen::Vector3d p = board.CornerInBoard(id);
    obj.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()), 0.f);
  }
  return obj;
}

Points2 ImagePoints(const BoardDetection& d) {
  Points2 img;
  for (const auto& p : d.pixels) img.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
  return img;
}

// Greedy choice of views whose corners cover the image's grid cells most evenly.
std::vector<size_t> ChooseViews(const std::vector<size_t>& usable, const CameraDetections& cam, int grid,
                                int max_views) {
  if (static_cast<int>(usable.size()) <= max_views) return usable;
  std::vector<int> count(grid * grid, 0);
  std::vector<std::vector<int>> cells(usable.size());
  for (size_t k = 0; k < usable.size(); ++k) {
    for (const auto& p : cam.detections[usable[k]].pixels) {
      const int cx = std::clamp(static_cast<int>(p.x() / cam.width * grid), 0, grid - 1);
      const int cy = std::clamp(static_cast<int>(p.y() / cam.height * grid), 0, grid - 1);
      cells[k].push_back(cy * grid + cx);
    }
  }
  std::vector<bool> taken(usable.size(), false);
  std::vector<size_t> chosen;
  while (static_cast<int>(chosen.size()) < max_views) {
    double best = -1;
    size_t best_k = 0;
    for (size_t k = 0; k < usable.size(); ++k) {
      if (taken[k]) continue;
      double score = 0;
      for (int c : cells[k]) score += 1.0 / (1.0 + count[c]);
      if (score > best) best = score, best_k = k;
    }
    if (best < 0) break;
    taken[best_k] = true;
    chosen.push_back(usable[best_k]);
    for (int c : cells[best_k]) ++count[c];
  }
  std::sort(chosen.begin(), chosen.end());
  return chosen;
}

double ViewRms(const BoardSpec& board, const BoardDetection& d, const CalibratedCamera& cam,
               const Rigid3d& cam_from_board) {
  double sum = 0;
  for (size_t i = 0; i < d.ids.size(); ++i)
    sum += (cam.ProjectInCam(cam_from_board * board.CornerInBoard(d.ids[i])) - d.pixels[i]).squaredNorm();
  return std::sqrt(sum / std::max<size_t>(1, d.ids.size()));
}

Rigid3d FromCv(const cv::Mat& rvec, const cv::Mat& tvec) {
  return Rigid3d::FromRotationVector({rvec.at<double>(0), rvec.at<double>(1), rvec.at<double>(2)},
                                     {tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2)});
}

struct SolveResult {
  bool ok = false;
  std::string failure;
  CalibratedCamera camera;
  double rms = 0;
  std::vector<double> view_rms;
};

// `simple`: the principal point held at the image centre and the higher radial terms at zero, for views
// that cannot separate them (a board far away, little tilt); the bundle adjustment frees them later.
SolveResult Solve(const BoardSpec& board, const CameraDetections& cam, const std::vector<size_t>& views,
                  LensModel model, bool simple) {
  SolveResult r;
  r.camera.name = cam.camera;
  r.camera.width = cam.width;
  r.camera.height = cam.height;
  r.camera.model = model;
  std::vector<Points3> obj;
  std::vector<Points2> img;
  for (size_t v : views) {
    obj.push_back(ObjectPoints(board, cam.detections[v]));
    img.push_back(ImagePoints(cam.detections[v]));
  }
  const cv::Size size(cam.width, cam.height);
  cv::Mat K, dist;
  std::vector<cv::Mat> rvecs, tvecs;
  cv::Mat std_in;
  try {
    if (model == LensModel::kFisheye4) {
      // cv::fisheye wants double-precision 1xN arrays.
      std::vector<cv::Mat> obj_d, img_d;
      for (size_t v = 0; v < obj.size(); ++v) {
        cv::Mat o, i;
        cv::Mat(obj[v]).convertTo(o, CV_64FC3);
        cv::Mat(img[v]).convertTo(i, CV_64FC2);
        obj_d.push_back(o.reshape(3, 1));
        img_d.push_back(i.reshape(2, 1));
      }
      int flags = cv::fisheye::CALIB_RECOMPUTE_EXTRINSIC | cv::fisheye::CALIB_FIX_SKEW;
      if (simple) flags |= cv::fisheye::CALIB_FIX_PRINCIPAL_POINT | cv::fisheye::CALIB_FIX_K3 | cv::fisheye::CALIB_FIX_K4;
      cv::fisheye::calibrate(obj_d, img_d, size, K, dist, rvecs, tvecs, flags,
                             cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-10));
    } else {
      int flags = model == LensModel::kRational8 ? cv::CALIB_RATIONAL_MODEL : 0;
      if (simple) {
        flags |= cv::CALIB_FIX_PRINCIPAL_POINT | cv::CALIB_FIX_K3;
        if (model == LensModel::kRational8) flags |= cv::CALIB_FIX_K4 | cv::CALIB_FIX_K5 | cv::CALIB_FIX_K6;
      }
      cv::Mat std_ex, per_view;
      cv::calibrateCamera(obj, img, size, K, dist, rvecs, tvecs, std_in, std_ex, per_view, flags,
                          cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-12));
    }
  } catch (const cv::Exception& e) {
    r.failure = fmt::format("OpenCV's calibration failed: {}", e.err);
    return r;
  }
  r.camera.intrinsics = {K.at<double>(0, 0), K.at<double>(1, 1), K.at<double>(0, 2), K.at<double>(1, 2)};
  const int n = NumDistortion(model);
  r.camera.distortion.assign(n, 0.0);
  for (int i = 0; i < n && i < static_cast<int>(dist.total()); ++i) r.camera.distortion[i] = dist.at<double>(i);
  double sum = 0;
  size_t count = 0;
  for (size_t v = 0; v < views.size(); ++v) {
    const auto& d = cam.detections[views[v]];
    const double rms = ViewRms(board, d, r.camera, FromCv(rvecs[v], tvecs[v]));
    r.view_rms.push_back(rms);
    sum += rms * rms * d.ids.size();
    count += d.ids.size();
  }
  r.rms = std::sqrt(sum / std::max<size_t>(1, count));
  const bool finite = std::all_of(r.camera.intrinsics.begin(), r.camera.intrinsics.end(),
                                  [](double v) { return std::isfinite(v); }) &&
                      std::all_of(r.camera.distortion.begin(), r.camera.distortion.end(),
                                  [](double v) { return std::isfinite(v); });
  if (!finite || !(r.camera.intrinsics[0] > 0) || !(r.camera.intrinsics[1] > 0)) {
    r.failure = "the solve gave non-finite or non-positive intrinsics";
    return r;
  }
  const double fx = r.camera.intrinsics[0];
  const double sigma_f = std_in.empty() ? 0.0 : std_in.at<double>(0);
  if (!std::isfinite(sigma_f) || sigma_f > 0.05 * fx) {
    r.failure = fmt::format("the focal length is undetermined (f = {:.1f} +- {:.1f} px): the views lack tilt and "
                            "distance variety",
                            fx, sigma_f);
    return r;
  }
  const double cx = r.camera.intrinsics[2], cy = r.camera.intrinsics[3];
  if (std::abs(cx - 0.5 * cam.width) > 0.25 * cam.width || std::abs(cy - 0.5 * cam.height) > 0.25 * cam.height) {
    r.failure = fmt::format("principal point ({:.1f}, {:.1f}) lies far from the centre of the {}x{} image", cx, cy,
                            cam.width, cam.height);
    return r;
  }
  r.ok = true;
  return r;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace

IntrinsicsResult CalibrateIntrinsics(const BoardSpec& board, const CameraDetections& cam,
                                     const IntrinsicsOptions& options) {
  options.Check();
  IntrinsicsResult result;
  result.camera.name = cam.camera;
  result.camera.width = cam.width;
  result.camera.height = cam.height;
  result.camera.model = options.model;
  std::vector<size_t> usable;
  for (size_t i = 0; i < cam.detections.size(); ++i)
    if (SpansTwoDimensions(board, cam.detections[i])) usable.push_back(i);
  // Near-duplicates (a board held still, consecutive video frames) add no information: keep the first.
  {
    std::vector<size_t> distinct;
    for (size_t i : usable) {
      const auto& d = cam.detections[i];
      bool duplicate = false;
      for (auto it = distinct.rbegin(); it != distinct.rend() && !duplicate; ++it) {
        const auto& e = cam.detections[*it];
        double sum = 0;
        int common = 0;
        for (size_t a = 0, b = 0; a < d.ids.size() && b < e.ids.size();) {
          if (d.ids[a] < e.ids[b]) ++a;
          else if (d.ids[a] > e.ids[b]) ++b;
          else sum += (d.pixels[a++] - e.pixels[b++]).norm(), ++common;
        }
        duplicate = 2 * common >= static_cast<int>(d.ids.size()) && sum < 1.0 * common;
      }
      if (!duplicate) distinct.push_back(i);
    }
    usable = distinct;
  }
  // Views whose corners do not fit a plane (wrong corner ids, a mis-detection) are rejected before they
  // can pull the solve: a homography fits every correct view to within the lens distortion.
  {
    std::vector<double> hrms(usable.size(), 1e300);
    for (size_t k = 0; k < usable.size(); ++k) {
      const auto& d = cam.detections[usable[k]];
      std::vector<cv::Point2d> plane, image;
      for (size_t i = 0; i < d.ids.size(); ++i) {
        const Eigen::Vector3d p = board.CornerInBoard(d.ids[i]);
        plane.emplace_back(p.x(), p.y());
        image.emplace_back(d.pixels[i].x(), d.pixels[i].y());
      }
      const cv::Mat H = cv::findHomography(plane, image, 0);
      if (H.empty()) continue;
      double sum = 0;
      for (size_t i = 0; i < plane.size(); ++i) {
        const cv::Mat p = H * (cv::Mat_<double>(3, 1) << plane[i].x, plane[i].y, 1.0);
        sum += std::pow(p.at<double>(0) / p.at<double>(2) - image[i].x, 2) +
               std::pow(p.at<double>(1) / p.at<double>(2) - image[i].y, 2);
      }
      hrms[k] = std::sqrt(sum / plane.size());
    }
    std::vector<double> finite;
    for (double h : hrms)
      if (h < 1e300) finite.push_back(h);
    const double limit = std::max(options.max_homography_rms_px, 5.0 * Median(finite));
    std::vector<size_t> keep;
    for (size_t k = 0; k < usable.size(); ++k) {
      if (hrms[k] <= limit) {
        keep.push_back(usable[k]);
        continue;
      }
      const auto& d = cam.detections[usable[k]];
      ViewError e{d.frame, static_cast<int>(d.ids.size()), hrms[k] < 1e300 ? hrms[k] : 0.0, false,
                  hrms[k] < 1e300 ? fmt::format("corners do not fit a plane (homography RMS {:.1f} px > {:.1f} px): "
                                                "wrong corner ids?",
                                                hrms[k], limit)
                                  : std::string("no homography fits the corners")};
      spdlog::info("camera '{}': frame {} rejected: {}", cam.camera, e.frame, e.rejected);
      result.views.push_back(e);
    }
    usable = keep;
  }
  result.usable_views = static_cast<int>(usable.size());
  if (static_cast<int>(usable.size()) < options.min_views) {
    result.failure = fmt::format("only {} distinct usable views of the board (need {})", usable.size(), options.min_views);
    result.weak_views = true;
    return result;
  }
  std::vector<size_t> views = ChooseViews(usable, cam, options.grid, options.max_views);
  std::vector<ViewError> rejected = result.views;
  result.views.clear();
  SolveResult solve;
  bool simple = false;
  for (int round = 0; round < 4; ++round) {
    solve = Solve(board, cam, views, options.model, simple);
    if (!solve.ok && !simple) {
      spdlog::info("camera '{}': {}; solving again with the principal point at the image centre", cam.camera,
                   solve.failure);
      simple = true;
      solve = Solve(board, cam, views, options.model, simple);
    }
    if (!solve.ok) break;
    const double threshold = std::max(options.max_view_rms_px, 3.0 * Median(solve.view_rms));
    std::vector<size_t> keep;
    for (size_t v = 0; v < views.size(); ++v) {
      if (solve.view_rms[v] > threshold && solve.view_rms[v] > 0) {
        ViewError e{cam.detections[views[v]].frame, static_cast<int>(cam.detections[views[v]].ids.size()),
                    solve.view_rms[v], false,
                    fmt::format("view RMS {:.2f} px > {:.2f} px (max(--max-view-rms, 3 x median))", solve.view_rms[v],
                                threshold)};
        spdlog::info("camera '{}': frame {} rejected: {}", cam.camera, e.frame, e.rejected);
        rejected.push_back(e);
      } else {
        keep.push_back(views[v]);
      }
    }
    if (keep.size() == views.size()) break;
    if (static_cast<int>(keep.size()) < options.min_views) {
      solve.ok = false;
      solve.failure = fmt::format("only {} views left after rejecting views with high errors (need {})", keep.size(),
                                  options.min_views);
      break;
    }
    views = keep;
  }
  if (solve.ok && solve.rms > options.max_rms_px) {
    solve.ok = false;
    solve.failure = fmt::format("RMS {:.2f} px over the chosen views exceeds {:.2f} px: the detections do not fit a "
                                "camera (wrong board specification?)",
                                solve.rms, options.max_rms_px);
  }
  if (!solve.ok) {
    result.weak_views = solve.failure.find("exceeds") == std::string::npos;
    result.failure = solve.failure;
    result.views = rejected;
    return result;
  }
  result.ok = true;
  result.simplified = simple;
  result.camera = solve.camera;
  result.rms_px = solve.rms;
  for (size_t v = 0; v < views.size(); ++v) {
    const auto& d = cam.detections[views[v]];
    result.views.push_back({d.frame, static_cast<int>(d.ids.size()), solve.view_rms[v], true, ""});
  }
  result.views.insert(result.views.end(), rejected.begin(), rejected.end());
  return result;
}

std::vector<Eigen::Vector2d> UndistortPixels(const CalibratedCamera& camera, const std::vector<Eigen::Vector2d>& px) {
  if (px.empty()) return {};
  std::vector<cv::Point2d> in, out;
  for (const auto& p : px) in.emplace_back(p.x(), p.y());
  cv::Matx33d K(camera.intrinsics[0], 0, camera.intrinsics[2], 0, camera.intrinsics[1], camera.intrinsics[3], 0, 0, 1);
  cv::Mat dist(camera.distortion, true);
  if (camera.model == LensModel::kFisheye4) {
    cv::fisheye::undistortPoints(in, out, K, dist);
  } else {
    cv::undistortPoints(in, out, K, dist, cv::noArray(), cv::noArray(),
                        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 50, 1e-12));
  }
  std::vector<Eigen::Vector2d> result;
  for (const auto& p : out) result.emplace_back(p.x, p.y);
  return result;
}

std::vector<BoardPose> EstimateBoardPoses(const BoardSpec& board, const CameraDetections& cam,
                                          const CalibratedCamera& camera) {
  std::vector<BoardPose> poses;
  const cv::Matx33d I = cv::Matx33d::eye();
  for (size_t i = 0; i < cam.detections.size(); ++i) {
    const auto& d = cam.detections[i];
    if (!SpansTwoDimensions(board, d)) continue;
    std::vector<cv::Point3d> obj;
    for (int id : d.ids) {
      const Eigen::Vector3d p = board.CornerInBoard(id);
      obj.emplace_back(p.x(), p.y(), p.z());
    }
    std::vector<cv::Point2d> norm;
    for (const auto& n : UndistortPixels(camera, d.pixels)) norm.emplace_back(n.x(), n.y());
    cv::Mat rvec, tvec;
    bool ok = false;
    try {
      ok = cv::solvePnP(obj, norm, I, cv::noArray(), rvec, tvec, false, cv::SOLVEPNP_IPPE);
      if (ok) cv::solvePnPRefineLM(obj, norm, I, cv::noArray(), rvec, tvec);
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (!ok) continue;
    BoardPose pose;
    pose.frame = d.frame;
    pose.detection = i;
    pose.cam_from_board = FromCv(rvec, tvec);
    pose.corners = static_cast<int>(d.ids.size());
    pose.rms_px = ViewRms(board, d, camera, pose.cam_from_board);
    if (!std::isfinite(pose.rms_px) || pose.cam_from_board.translation.z() <= 0) continue;
    poses.push_back(pose);
  }
  return poses;
}

}  // namespace handrig
