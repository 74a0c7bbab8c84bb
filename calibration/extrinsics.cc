#include "calibration/extrinsics.h"

#include <Eigen/Eigenvalues>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <numeric>
#include <functional>
#include <queue>
#include <tuple>

#include "core/error.h"

namespace handrig {

void ExtrinsicsOptions::Check() const {
  if (min_shared_frames < 1) ThrowInput("--min-shared-frames: {} must be at least 1", min_shared_frames);
  if (!(max_pose_rms_px > 0)) ThrowInput("extrinsics max_pose_rms_px: {} must be positive", max_pose_rms_px);
}

nlohmann::json ExtrinsicsOptions::ToJson() const {
  return {{"reference_camera", reference_camera}, {"min_shared_frames", min_shared_frames},
          {"max_pose_rms_px", max_pose_rms_px}};
}

double RotationAngleDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  const double d = std::min(1.0, std::abs(a.normalized().dot(b.normalized())));
  return 2.0 * std::acos(d) * 180.0 / M_PI;
}

namespace {

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

Eigen::Quaterniond MeanRotation(const std::vector<Eigen::Quaterniond>& qs, const Eigen::Quaterniond& sign_ref) {
  // The principal eigenvector of sum q q^T (Markley's quaternion average) for sign-aligned quaternions.
  Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
  for (const auto& q : qs) {
    Eigen::Vector4d v = q.coeffs();
    if (v.dot(sign_ref.coeffs()) < 0) v = -v;
    m += v * v.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> eig(m);
  const Eigen::Vector4d v = eig.eigenvectors().col(3);
  return Eigen::Quaterniond(v(3), v(0), v(1), v(2)).normalized();
}

}  // namespace

Rigid3d RobustAverage(const std::vector<Rigid3d>& samples, double* spread_deg) {
  HR_CHECK(!samples.empty(), "no samples to average");
  const size_t n = samples.size();
  // Medoid: the sample closest (sum of angles) to all others; subsample large sets.
  const size_t stride = std::max<size_t>(1, n / 60);
  size_t best = 0;
  double best_sum = 1e300;
  for (size_t i = 0; i < n; i += stride) {
    double sum = 0;
    for (size_t j = 0; j < n; j += stride) sum += RotationAngleDeg(samples[i].rotation, samples[j].rotation);
    if (sum < best_sum) best_sum = sum, best = i;
  }
  Eigen::Quaterniond rotation = samples[best].rotation;
  for (int iter = 0; iter < 2; ++iter) {
    std::vector<double> dev(n);
    for (size_t i = 0; i < n; ++i) dev[i] = RotationAngleDeg(samples[i].rotation, rotation);
    const double limit = std::max(0.5, 3.0 * Median(dev));
    std::vector<Eigen::Quaterniond> near;
    for (size_t i = 0; i < n; ++i)
      if (dev[i] <= limit) near.push_back(samples[i].rotation);
    rotation = MeanRotation(near, rotation);
  }
  // Translation: coordinate-wise median, then the mean of those within 3 median distances.
  Eigen::Vector3d t;
  for (int k = 0; k < 3; ++k) {
    std::vector<double> c(n);
    for (size_t i = 0; i < n; ++i) c[i] = samples[i].translation[k];
    t[k] = Median(c);
  }
  std::vector<double> dist(n);
  for (size_t i = 0; i < n; ++i) dist[i] = (samples[i].translation - t).norm();
  const double limit = std::max(1e-6, 3.0 * Median(dist));
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  int count = 0;
  for (size_t i = 0; i < n; ++i)
    if (dist[i] <= limit) sum += samples[i].translation, ++count;
  if (count > 0) t = sum / count;
  if (spread_deg) {
    std::vector<double> dev(n);
    for (size_t i = 0; i < n; ++i) dev[i] = RotationAngleDeg(samples[i].rotation, rotation);
    *spread_deg = Median(dev);
  }
  return {rotation, t};
}

ExtrinsicsInit InitializeExtrinsics(const std::vector<std::string>& names,
                                    const std::vector<std::vector<BoardPose>>& poses,
                                    const ExtrinsicsOptions& options) {
  options.Check();
  const int n = static_cast<int>(names.size());
  HR_CHECK(static_cast<int>(poses.size()) == n, "{} pose lists for {} cameras", poses.size(), n);
  ExtrinsicsInit init;
  init.cam_from_ref.assign(n, std::nullopt);
  // frame -> (camera, pose) of good poses.
  std::map<int64_t, std::vector<std::pair<int, const BoardPose*>>> by_frame;
  for (int c = 0; c < n; ++c)
    for (const auto& p : poses[c])
      if (p.rms_px <= options.max_pose_rms_px) by_frame[p.frame].push_back({c, &p});
  std::vector<std::vector<int>> shared(n, std::vector<int>(n, 0));
  for (const auto& [frame, list] : by_frame)
    for (size_t i = 0; i < list.size(); ++i)
      for (size_t j = i + 1; j < list.size(); ++j) {
        ++shared[list[i].first][list[j].first];
        ++shared[list[j].first][list[i].first];
      }
  for (int a = 0; a < n; ++a)
    for (int b = a + 1; b < n; ++b)
      if (shared[a][b] >= options.min_shared_frames) init.edges.push_back({a, b, shared[a][b]});
  // Maximum spanning forest (Kruskal on descending shared counts).
  std::vector<GraphEdge> sorted = init.edges;
  std::sort(sorted.begin(), sorted.end(), [](const GraphEdge& x, const GraphEdge& y) {
    return x.shared != y.shared ? x.shared > y.shared : std::tie(x.a, x.b) < std::tie(y.a, y.b);
  });
  std::vector<int> parent(n);
  std::iota(parent.begin(), parent.end(), 0);
  std::function<int(int)> find = [&](int x) { return parent[x] == x ? x : parent[x] = find(parent[x]); };
  for (const auto& e : sorted) {
    const int ra = find(e.a), rb = find(e.b);
    if (ra == rb) continue;
    parent[ra] = rb;
    init.tree.push_back(e);
  }
  // Reference: the named camera, or the camera with the most shared frames in the largest component.
  if (!options.reference_camera.empty()) {
    const auto it = std::find(names.begin(), names.end(), options.reference_camera);
    if (it == names.end()) ThrowInput("--reference-camera '{}' is not one of the cameras", options.reference_camera);
    init.reference = static_cast<int>(it - names.begin());
  } else {
    std::vector<int> component_size(n, 0), weight(n, 0);
    for (int c = 0; c < n; ++c) ++component_size[find(c)];
    for (const auto& e : init.edges) weight[e.a] += e.shared, weight[e.b] += e.shared;
    for (int c = 0; c < n; ++c) {
      if (init.reference < 0) {
        init.reference = c;
        continue;
      }
      const int r = init.reference;
      if (std::make_pair(component_size[find(c)], weight[c]) > std::make_pair(component_size[find(r)], weight[r]))
        init.reference = c;
    }
  }
  // Chain relative poses along the tree from the reference (breadth first).
  std::vector<std::vector<std::pair<int, int>>> adjacency(n);  // neighbour, tree edge index
  for (size_t k = 0; k < init.tree.size(); ++k) {
    adjacency[init.tree[k].a].push_back({init.tree[k].b, static_cast<int>(k)});
    adjacency[init.tree[k].b].push_back({init.tree[k].a, static_cast<int>(k)});
  }
  init.edge_rotation_spread_deg.assign(init.tree.size(), 0.0);
  if (init.reference < 0) return init;
  init.cam_from_ref[init.reference] = Rigid3d();
  std::queue<int> queue;
  queue.push(init.reference);
  while (!queue.empty()) {
    const int i = queue.front();
    queue.pop();
    for (const auto& [j, k] : adjacency[i]) {
      if (init.cam_from_ref[j]) continue;
      // j_from_i per shared frame: cam_j_from_board * board_from_cam_i.
      std::vector<Rigid3d> samples;
      for (const auto& [frame, list] : by_frame) {
        const BoardPose* pi = nullptr;
        const BoardPose* pj = nullptr;
        for (const auto& [c, p] : list) {
          if (c == i) pi = p;
          if (c == j) pj = p;
        }
        if (pi && pj) samples.push_back(pj->cam_from_board * pi->cam_from_board.Inverse());
      }
      HR_CHECK(!samples.empty(), "tree edge {}-{} without shared frames", names[i], names[j]);
      double spread = 0;
      const Rigid3d j_from_i = RobustAverage(samples, &spread);
      init.edge_rotation_spread_deg[k] = spread;
      init.cam_from_ref[j] = j_from_i * *init.cam_from_ref[i];
      spdlog::debug("extrinsics: {} -> {}: {} shared frames, rotation spread {:.3f} deg", names[i], names[j],
                    samples.size(), spread);
      queue.push(j);
    }
  }
  return init;
}

}  // namespace handrig
