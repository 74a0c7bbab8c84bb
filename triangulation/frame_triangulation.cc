#include "triangulation/frame_triangulation.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "core/error.h"

namespace handrig {

void FrameTriangulationOptions::Check() const {
  if (!(min_confidence >= 0 && min_confidence <= 1)) ThrowInput("--min-confidence must be in [0, 1]");
  robust.Check();
  if (review_min_views < 2) ThrowInput("--review-min-views must be at least 2");
  if (!(review_error_px > 0)) ThrowInput("--review-error-px must be positive");
  if (ranked_views < 0 || ranked_views > 64) ThrowInput("--ranked-views must be in 0..64");
}

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// One view's keypoints prepared for triangulation: undistorted normalised coordinates and confidences.
struct ViewData {
  int view = 0;
  std::array<double, kFrameJoints> nx{}, ny{};
  std::array<float, kFrameJoints> px{}, py{}, conf{};
  std::array<bool, kFrameJoints> valid{}, manual{};
  bool any_manual = false;

  void SwapHands() {
    for (int j = 0; j < kJointsPerHand; ++j) {
      const int k = j + kJointsPerHand;
      std::swap(nx[j], nx[k]);
      std::swap(ny[j], ny[k]);
      std::swap(px[j], px[k]);
      std::swap(py[j], py[k]);
      std::swap(conf[j], conf[k]);
      std::swap(valid[j], valid[k]);
      std::swap(manual[j], manual[k]);
    }
  }
};

// Pixel -> undistorted normalised coordinates for one camera. OpenCV's five-parameter model (the common case) by
// Newton on the distortion with the analytic Jacobian: it stops on a residual below 1e-12 or once a step falls
// below 1e-7 (Newton converges quadratically there, so what is left is far below 1e-12, about 1e-9 px). Every
// other lens model goes through the camera's own inversion (core/camera.h).
class Undistorter {
 public:
  explicit Undistorter(const Camera& cam)
      : cam_(cam),
        cx_(cam.cx()),
        cy_(cam.cy()),
        inv_fx_(1.0 / cam.fx()),
        inv_fy_(1.0 / cam.fy()),
        k1_(cam.distortion[0]),
        k2_(cam.distortion[1]),
        p1_(cam.distortion[2]),
        p2_(cam.distortion[3]),
        k3_(cam.distortion[4]),
        general_(cam.model != LensModel::kOpenCV5 && !cam.Undistorted()),
        pinhole_(cam.Undistorted()) {}

  bool operator()(double px, double py, double* nx, double* ny) const {
    const double xd = (px - cx_) * inv_fx_, yd = (py - cy_) * inv_fy_;
    if (pinhole_) {
      *nx = xd;
      *ny = yd;
      return true;
    }
    if (general_) {
      const Eigen::Vector2d n = cam_.UndistortNormalized(Eigen::Vector2d(xd, yd));
      *nx = n.x();
      *ny = n.y();
      return n.allFinite();
    }
    const double k1 = k1_, k2 = k2_, p1 = p1_, p2 = p2_, k3 = k3_;
    double x = xd, y = yd;
    for (int iter = 0; iter < 20; ++iter) {
      const double xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
      const double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const double dradial = k1 + r2 * (2 * k2 + 3 * r2 * k3);
      const double fx = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * xx) - xd;
      const double fy = y * radial + p1 * (r2 + 2 * yy) + 2 * p2 * xy - yd;
      if (fx * fx + fy * fy < 1e-24) break;
      const double a = radial + 2 * xx * dradial + 2 * p1 * y + 6 * p2 * x;
      const double b = 2 * xy * dradial + 2 * p1 * x + 2 * p2 * y;  // the Jacobian is symmetric
      const double e = radial + 2 * yy * dradial + 6 * p1 * y + 2 * p2 * x;
      const double det = a * e - b * b;
      if (std::abs(det) < 1e-12) return false;
      const double inv_det = 1.0 / det;
      const double sx = (e * fx - b * fy) * inv_det, sy = (a * fy - b * fx) * inv_det;
      x -= sx;
      y -= sy;
      if (sx * sx + sy * sy < 1e-14) break;
    }
    *nx = x;
    *ny = y;
    return std::isfinite(x) && std::isfinite(y);
  }

 private:
  const Camera& cam_;
  double cx_, cy_, inv_fx_, inv_fy_, k1_, k2_, p1_, p2_, k3_;
  bool general_, pinhole_;
};

void PrepareView(const Rig& rig, const ViewKeypoints& vk, bool use_manual, ViewData* out) {
  ViewData& d = *out;
  d.view = vk.view;
  const Undistorter undistort(rig.cameras[vk.view]);
  for (int j = 0; j < kFrameJoints; ++j) {
    float x = kNaN, y = kNaN, c = kNaN;
    if (vk.detector) {
      x = (*vk.detector)[j * 3];
      y = (*vk.detector)[j * 3 + 1];
      c = (*vk.detector)[j * 3 + 2];
    }
    if (use_manual && vk.manual && std::isfinite((*vk.manual)[j * 3]) && std::isfinite((*vk.manual)[j * 3 + 1])) {
      x = (*vk.manual)[j * 3];
      y = (*vk.manual)[j * 3 + 1];
      c = std::isfinite((*vk.manual)[j * 3 + 2]) ? (*vk.manual)[j * 3 + 2] : 1.0f;
      d.manual[j] = true;
      d.any_manual = true;
    } else if (use_manual && vk.manual && !std::isnan((*vk.manual)[j * 3 + 2])) {
      // An annotator's mark without a point (0: occluded in this view, -1: the frame's detector cleared):
      // the detector's point must not count either (docs/catalogue.md).
      x = y = kNaN;
    }
    d.valid[j] = std::isfinite(x) && std::isfinite(y);
    d.px[j] = x;
    d.py[j] = y;
    d.conf[j] = d.valid[j] && std::isfinite(c) ? c : 0.0f;
    if (d.valid[j]) d.valid[j] = undistort(x, y, &d.nx[j], &d.ny[j]);
  }
}

struct JointResult {
  TriangulatedPoint point;
  uint64_t manual_views = 0;
  int confident_views = 0;  // views that passed the confidence filter
  int detected_views = 0;   // views with any detection of the joint
};

// `previous`: the first pass's results; a joint it triangulated restarts from its point (no new sampling).
void TriangulateJoints(const std::vector<TriangulationCamera>& cameras, const std::vector<ViewData>& views,
                       int64_t frame_index, const FrameTriangulationOptions& options,
                       std::array<JointResult, kFrameJoints>* results,
                       const std::array<JointResult, kFrameJoints>* previous = nullptr) {
  std::vector<PointObservation> obs;
  obs.reserve(views.size());
  for (int j = 0; j < kFrameJoints; ++j) {
    obs.clear();
    JointResult& r = (*results)[j];
    r = JointResult();
    for (const ViewData& v : views) {
      if (!v.valid[j]) continue;
      ++r.detected_views;
      if (!v.manual[j] && !(v.conf[j] >= options.min_confidence)) continue;
      obs.push_back({v.view, v.nx[j], v.ny[j], v.manual[j] ? 1.0 : static_cast<double>(v.conf[j])});
      if (v.manual[j]) r.manual_views |= uint64_t(1) << v.view;
    }
    r.confident_views = static_cast<int>(obs.size());
    if (options.method == TriangulationMethod::kRobust && previous && (*previous)[j].point.ok) {
      r.point = RefineFromPoint(cameras, obs, options.robust, (*previous)[j].point.point_in_world);
    } else if (options.method == TriangulationMethod::kRobust) {
      const uint64_t seed = MixSeed(options.seed ^ MixSeed(static_cast<uint64_t>(frame_index) * 64 + j));
      r.point = TriangulateRobust(cameras, obs, options.robust, seed);
    } else if (static_cast<int>(obs.size()) >= options.robust.min_views) {
      Eigen::Vector3d X;
      if (WeightedDlt(cameras, obs, &X)) {
        TriangulatedPoint& p = r.point;
        double sum_e2 = 0;
        int in_front = 0;
        for (const auto& o : obs) {
          const double e = ReprojectionErrorPx(cameras[o.view], o, X);
          if (std::isfinite(e)) {
            sum_e2 += e * e;
            ++in_front;
          }
          p.inlier_views |= uint64_t(1) << o.view;
        }
        p.ok = true;
        p.point_in_world = X;
        p.num_inliers = static_cast<int>(obs.size());
        p.error_px = in_front ? std::sqrt(sum_e2 / in_front) : std::numeric_limits<double>::infinity();
      }
    }
  }
}

// Median of `values` (reorders them); nullopt when empty.
std::optional<double> Median(std::vector<double>& values) {
  if (values.empty()) return std::nullopt;
  const size_t mid = values.size() / 2;
  std::nth_element(values.begin(), values.begin() + mid, values.end());
  double m = values[mid];
  if (values.size() % 2 == 0) m = 0.5 * (m + *std::max_element(values.begin(), values.begin() + mid));
  return m;
}

struct Box {
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0, x1 = -x0, y1 = -x0;
  int n = 0;
  void Add(double x, double y) {
    x0 = std::min(x0, x);
    y0 = std::min(y0, y);
    x1 = std::max(x1, x);
    y1 = std::max(y1, y);
    ++n;
  }
  double Area() const { return n ? std::max(0.0, x1 - x0) * std::max(0.0, y1 - y0) : 0.0; }
};

// Intersection of two boxes over the smaller one: 1 when one hand's box lies inside the other's.
std::optional<double> Overlap(const Box& a, const Box& b) {
  if (a.n < 3 || b.n < 3) return std::nullopt;
  const double iw = std::min(a.x1, b.x1) - std::max(a.x0, b.x0);
  const double ih = std::min(a.y1, b.y1) - std::max(a.y0, b.y0);
  if (iw <= 0 || ih <= 0) return 0.0;
  const double smaller = std::min(a.Area(), b.Area());
  return smaller > 0 ? std::min(1.0, iw * ih / smaller) : 0.0;
}

}  // namespace

FrameTriangulation TriangulateFrame(const Rig& rig, const std::vector<TriangulationCamera>& cameras,
                                    const std::vector<ViewKeypoints>& views, int64_t frame_index,
                                    const FrameTriangulationOptions& options) {
  HR_CHECK(rig.size() == static_cast<int>(cameras.size()), "rig and triangulation cameras differ");
  HR_CHECK(rig.size() <= 64, "a session holds at most 64 cameras");
  std::vector<ViewData> data(views.size());
  for (size_t i = 0; i < views.size(); ++i) {
    HR_CHECK(views[i].view >= 0 && views[i].view < rig.size(), "view {} outside the rig", views[i].view);
    PrepareView(rig, views[i], options.use_manual, &data[i]);
  }

  FrameTriangulation out;
  std::array<JointResult, kFrameJoints> results;
  TriangulateJoints(cameras, data, frame_index, options, &results);

  // Swap test: a view whose left-hand detections agree with the right hand's 3D joints (and vice versa)
  // more often than with their own had its hands exchanged by the detector.
  if (options.swap_test && data.size() >= 3) {
    const double t2 = options.robust.threshold_px * options.robust.threshold_px;
    for (ViewData& v : data) {
      if (v.any_manual) continue;  // a person placed these points: never second-guess them
      int keep = 0, swap = 0, confident = 0;
      for (int j = 0; j < kFrameJoints; ++j) {
        if (!v.valid[j] || !(v.conf[j] >= options.min_confidence)) continue;
        ++confident;
        const auto& own = results[j].point;
        if (own.ok)
          keep += SquaredReprojectionErrorPx(cameras[v.view], {v.view, v.nx[j], v.ny[j], 1.0}, own.point_in_world) < t2;
      }
      if (confident - keep < 3 || keep * 3 >= confident) continue;  // agrees with its own hands well enough
      for (int j = 0; j < kFrameJoints; ++j) {
        if (!v.valid[j] || !(v.conf[j] >= options.min_confidence)) continue;
        const auto& other = results[OtherHandJoint(j)].point;
        if (other.ok)
          swap +=
              SquaredReprojectionErrorPx(cameras[v.view], {v.view, v.nx[j], v.ny[j], 1.0}, other.point_in_world) < t2;
      }
      if (swap >= 3 && swap > 2 * keep) {
        v.SwapHands();
        out.swapped_views.push_back(v.view);
      }
    }
    if (!out.swapped_views.empty()) {
      const std::array<JointResult, kFrameJoints> first = results;
      TriangulateJoints(cameras, data, frame_index, options, &results, &first);
    }
  }

  // Joints, flags and review.
  std::array<bool, kHands> hand_present{};
  for (int j = 0; j < kFrameJoints; ++j)
    if (results[j].point.ok || results[j].detected_views >= 2) hand_present[j / kJointsPerHand] = true;
  for (int j = 0; j < kFrameJoints; ++j) {
    const JointResult& r = results[j];
    float* joint = &out.joints[j * 5];
    out.hypotheses += r.point.hypotheses;
    if (r.point.ok) {
      for (int k = 0; k < 3; ++k) joint[k] = static_cast<float>(r.point.point_in_world[k]);
      joint[3] = static_cast<float>(r.point.error_px);
      joint[4] = static_cast<float>(r.point.num_inliers);
      out.inliers[j] = r.point.inlier_views;
      out.flags[j] |= kJointMeasured;
      if (r.point.inlier_views & r.manual_views) out.flags[j] |= kJointAnnotated;
      ++out.joints_measured;
      if (r.point.num_inliers < options.review_min_views || !(r.point.error_px <= options.review_error_px))
        out.flags[j] |= kJointNeedsReview;
    } else {
      joint[0] = joint[1] = joint[2] = joint[3] = kNaN;
      joint[4] = 0;
      if (hand_present[j / kJointsPerHand]) out.flags[j] |= kJointNeedsReview;
    }
    if (out.flags[j] & kJointNeedsReview) ++out.joints_review;
  }
  out.needs_review = out.joints_review > 0;

  // View scores: occlusion from the confidences, agreement with the 3D joints, overlap of the two hands.
  const double threshold = options.robust.threshold_px;
  std::vector<double> errors;
  for (const ViewData& v : data) {
    ViewScoreResult s;
    s.view = v.view;
    double conf_sum = 0;
    errors.clear();
    std::array<Box, kHands> boxes;
    for (int j = 0; j < kFrameJoints; ++j) {
      if (!v.valid[j]) continue;
      if (!v.manual[j]) {
        ++s.detections;
        s.low_confidence += !(v.conf[j] >= options.min_confidence);
      }
      conf_sum += std::clamp(static_cast<double>(v.conf[j]), 0.0, 1.0);
      if (results[j].point.ok) {
        const PointObservation o{v.view, v.nx[j], v.ny[j], 1.0};
        const double e2 = SquaredReprojectionErrorPx(cameras[v.view], o, results[j].point.point_in_world);
        if (std::isfinite(e2)) errors.push_back(e2);  // squared: the median's square root is taken once
      }
    }
    const Camera& cam = rig.cameras[v.view];
    for (int j = 0; j < kFrameJoints; ++j)
      if (v.valid[j]) boxes[j / kJointsPerHand].Add(v.px[j], v.py[j]);
    for (int h = 0; h < kHands; ++h) {
      if (boxes[h].n >= 3) continue;
      boxes[h] = Box();  // the view barely sees this hand: where the 3D joints project outlines it
      for (int j = h * kJointsPerHand; j < (h + 1) * kJointsPerHand; ++j)
        if (results[j].point.ok)
          if (auto pixel = cam.ProjectIfInFront(results[j].point.point_in_world)) boxes[h].Add(pixel->x(), pixel->y());
    }
    s.occlusion = 1.0 - conf_sum / kFrameJoints;
    s.agreement_px = Median(errors);
    if (s.agreement_px) s.agreement_px = std::sqrt(*s.agreement_px);
    s.overlap = Overlap(boxes[0], boxes[1]);
    const double agree = s.agreement_px ? threshold / (threshold + *s.agreement_px) : 0.5;
    s.score = (1.0 - s.occlusion) * (1.0 - 0.5 * s.overlap.value_or(0.0)) * agree;
    out.view_scores.push_back(s);
  }
  std::vector<int> order;
  for (int i = 0; i < static_cast<int>(out.view_scores.size()); ++i)
    if (out.view_scores[i].occlusion < 1.0) order.push_back(i);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    const auto &sa = out.view_scores[a], &sb = out.view_scores[b];
    return sa.score != sb.score ? sa.score > sb.score : sa.view < sb.view;
  });
  for (int r = 0; r < std::min<int>(options.ranked_views, order.size()); ++r) out.view_scores[order[r]].rank = r + 1;
  return out;
}

}  // namespace handrig
