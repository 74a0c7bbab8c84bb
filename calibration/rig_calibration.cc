#include "calibration/rig_calibration.h"

#include <spdlog/spdlog.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <sstream>

#include "core/error.h"

namespace handrig {

void RigCalibrationOptions::Check() const {
  intrinsics.Check();
  extrinsics.Check();
  bundle.Check();
  if (!world.empty() && world.rfind("camera:", 0) != 0 && world.rfind("board:", 0) != 0)
    ThrowInput("--world: '{}' is neither camera:NAME nor board:FRAME", world);
  if (world.rfind("board:", 0) == 0) {
    const std::string f = world.substr(6);
    if (f.empty() || f.find_first_not_of("0123456789") != std::string::npos)
      ThrowInput("--world: '{}': FRAME must be a frame number", world);
  }
  if (min_detections < 1) ThrowInput("--min-detections: {} must be at least 1", min_detections);
  if (min_inlier_corners < 1) ThrowInput("--min-inlier-corners: {} must be at least 1", min_inlier_corners);
  if (!(max_rms_px > 0)) ThrowInput("--max-rms: {} must be positive", max_rms_px);
}

nlohmann::json RigCalibrationOptions::ToJson() const {
  return {{"intrinsics", intrinsics.ToJson()}, {"extrinsics", extrinsics.ToJson()},
          {"bundle", bundle.ToJson()},         {"world", world},
          {"min_detections", min_detections},  {"min_inlier_corners", min_inlier_corners},
          {"max_rms_px", max_rms_px},          {"strict", strict}};
}

const std::vector<double>& ResidualBinEdges() {
  static const std::vector<double> edges = {0, 0.1, 0.2, 0.3, 0.5, 0.75, 1, 1.5, 2, 3, 5, 10};
  return edges;
}

namespace {

struct CameraState {
  IntrinsicsResult intrinsics;
  std::vector<BoardPose> poses;
  std::string exclusion;  // empty: still in
};

std::string JoinExcluded(const std::vector<ExcludedCamera>& excluded) {
  std::string s;
  for (const auto& e : excluded) s += fmt::format("{}camera '{}': {}", s.empty() ? "" : "; ", e.name, e.reason);
  return s;
}

}  // namespace

RigCalibration CalibrateRig(const BoardSpec& board, const std::vector<CameraDetections>& detections,
                            const RigCalibrationOptions& options) {
  options.Check();
  board.Check();
  const int n = static_cast<int>(detections.size());
  if (n == 0) ThrowInput("calibration: no cameras were given");
  std::vector<CameraState> state(n);
  tbb::parallel_for(0, n, [&](int c) {
    const CameraDetections& det = detections[c];
    CameraState& s = state[c];
    if (det.width <= 0 || det.height <= 0) {
      s.exclusion = "no image of it could be read";
      return;
    }
    if (static_cast<int>(det.detections.size()) < options.min_detections) {
      s.exclusion = fmt::format("the board was found in {} frames (need {}, --min-detections)", det.detections.size(),
                                options.min_detections);
      return;
    }
    s.intrinsics = CalibrateIntrinsics(board, det, options.intrinsics);
    if (!s.intrinsics.ok) {
      s.exclusion = "intrinsics: " + s.intrinsics.failure;
      return;
    }
    s.poses = EstimateBoardPoses(board, det, s.intrinsics.camera);
  });

  // A camera whose own views are too weak to separate its intrinsics starts from the median intrinsics of
  // the calibrated cameras of the same image size (rigs use one camera model); the adjustment, where the
  // other cameras fix the board poses, then refines them.
  for (int c = 0; c < n; ++c) {
    CameraState& s = state[c];
    if (s.exclusion.empty() || !s.intrinsics.weak_views || s.intrinsics.ok) continue;
    std::vector<const CalibratedCamera*> donors;
    for (int d = 0; d < n; ++d)
      if (state[d].exclusion.empty() && state[d].intrinsics.ok && !state[d].intrinsics.from_rig &&
          detections[d].width == detections[c].width && detections[d].height == detections[c].height)
        donors.push_back(&state[d].intrinsics.camera);
    if (donors.empty()) continue;
    auto median = [&](auto get) {
      std::vector<double> v;
      for (const auto* d : donors) v.push_back(get(*d));
      std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
      return v[v.size() / 2];
    };
    CalibratedCamera cam = *donors[0];
    cam.name = detections[c].camera;
    for (int k = 0; k < 4; ++k) cam.intrinsics[k] = median([k](const CalibratedCamera& x) { return x.intrinsics[k]; });
    for (size_t k = 0; k < cam.distortion.size(); ++k)
      cam.distortion[k] = median([k](const CalibratedCamera& x) { return x.distortion[k]; });
    spdlog::warn("camera '{}': {}; starting from the median intrinsics of {} cameras of the same size",
                 detections[c].camera, s.intrinsics.failure, donors.size());
    s.intrinsics.camera = cam;
    s.intrinsics.ok = true;
    s.intrinsics.from_rig = true;
    s.intrinsics.rms_px = 0;
    s.exclusion.clear();
    s.poses = EstimateBoardPoses(board, detections[c], cam);
  }

  RigCalibration result;
  std::vector<int> active;
  for (int c = 0; c < n; ++c) {
    if (state[c].exclusion.empty()) {
      active.push_back(c);
      spdlog::info("camera '{}': intrinsics RMS {:.3f} px from {} views (f = {:.1f}, {:.1f})", detections[c].camera,
                   state[c].intrinsics.rms_px, state[c].intrinsics.views.size(),
                   state[c].intrinsics.camera.intrinsics[0], state[c].intrinsics.camera.intrinsics[1]);
    }
  }
  ExtrinsicsOptions ext = options.extrinsics;
  std::string world_camera;
  if (options.world.rfind("camera:", 0) == 0) world_camera = options.world.substr(7);
  if (ext.reference_camera.empty()) ext.reference_camera = world_camera;
  for (const std::string& name : {ext.reference_camera, world_camera}) {
    if (name.empty()) continue;
    const auto it =
        std::find_if(detections.begin(), detections.end(), [&](const CameraDetections& d) { return d.camera == name; });
    if (it == detections.end()) ThrowInput("--world/--reference-camera: camera '{}' is not one of the cameras", name);
    const auto& s = state[it - detections.begin()];
    if (!s.exclusion.empty())
      ThrowInput("calibration failed: the reference camera '{}' cannot be calibrated: {}", name, s.exclusion);
  }
  if (active.empty()) {
    std::vector<ExcludedCamera> all;
    for (int c = 0; c < n; ++c) all.push_back({detections[c].camera, state[c].exclusion});
    ThrowInput("calibration failed: no camera could be calibrated ({})", JoinExcluded(all));
  }

  std::vector<std::string> names;
  std::vector<std::vector<BoardPose>> poses;
  for (int c : active) {
    names.push_back(detections[c].camera);
    poses.push_back(state[c].poses);
  }
  const ExtrinsicsInit init = InitializeExtrinsics(names, poses, ext);
  std::vector<int> connected;  // indices into `active`
  for (size_t k = 0; k < active.size(); ++k) {
    if (init.cam_from_ref[k]) {
      connected.push_back(static_cast<int>(k));
      continue;
    }
    int best = 0;
    for (const auto& e : init.edges) {
      const int other = e.a == static_cast<int>(k) ? e.b : e.b == static_cast<int>(k) ? e.a : -1;
      if (other >= 0 && init.cam_from_ref[other]) best = std::max(best, e.shared);
    }
    if (!detections[active[k]].pairing_problem.empty()) {
      state[active[k]].exclusion = detections[active[k]].pairing_problem;
      continue;
    }
    state[active[k]].exclusion = fmt::format(
        "never shares the board with the cameras connected to '{}' (needs {} shared frames, "
        "--min-shared-frames)",
        names[init.reference], ext.min_shared_frames);
  }
  for (int c = 0; c < n; ++c)
    if (!state[c].exclusion.empty()) result.excluded.push_back({detections[c].camera, state[c].exclusion});
  if (options.strict && !result.excluded.empty())
    ThrowInput("calibration failed: {}; nothing was written (--allow-excluded calibrates the other cameras)",
               JoinExcluded(result.excluded));
  for (const auto& e : result.excluded) spdlog::warn("camera '{}' excluded: {}", e.name, e.reason);

  // The bundle problem over the connected cameras, in the reference camera's frame.
  BundleProblem bp;
  bp.board = board;
  std::map<int64_t, std::vector<std::pair<int, const BoardPose*>>> by_frame;  // problem camera, pose
  for (size_t p = 0; p < connected.size(); ++p) {
    const int k = connected[p];
    CalibratedCamera cam = state[active[k]].intrinsics.camera;
    cam.cam_from_world = *init.cam_from_ref[k];
    if (k == init.reference) bp.fixed_camera = static_cast<int>(p);
    bp.cameras.push_back(cam);
    for (const auto& pose : poses[k]) by_frame[pose.frame].push_back({static_cast<int>(p), &pose});
  }
  for (const auto& [frame, list] : by_frame) {
    std::vector<Rigid3d> samples;
    for (const auto& [p, pose] : list)
      if (pose->rms_px <= ext.max_pose_rms_px)
        samples.push_back(bp.cameras[p].cam_from_world.Inverse() * pose->cam_from_board);
    if (samples.empty()) continue;
    const int b = static_cast<int>(bp.frames.size());
    bp.frames.push_back(frame);
    bp.ref_from_board.push_back(RobustAverage(samples));
    for (const auto& [p, pose] : list) {
      const BoardDetection& d = detections[active[connected[p]]].detections[pose->detection];
      for (size_t i = 0; i < d.ids.size(); ++i) bp.observations.push_back({p, b, d.ids[i], d.pixels[i]});
    }
  }
  if (bp.frames.empty()) ThrowInput("calibration failed: no board pose could be initialised");
  const BundleReport ba = RunBundleAdjustment(&bp, options.bundle);
  if (!ba.usable)
    ThrowInput("calibration failed: the bundle adjustment did not converge ({}); nothing was written",
               ba.rounds.empty() ? "no observations" : ba.rounds.back().termination);

  // Per-camera figures; cameras with too few inliers are excluded after the fact.
  const int nc = static_cast<int>(bp.cameras.size());
  std::vector<int> inliers(nc, 0), outliers(nc, 0);
  std::vector<double> sum_sq(nc, 0);
  const auto& edges = ResidualBinEdges();
  std::vector<int64_t> histogram(edges.size(), 0);  // last bin: >= last edge
  for (const auto& o : bp.observations) {
    if (o.inlier) {
      ++inliers[o.camera];
      sum_sq[o.camera] += o.error_px * o.error_px;
    } else {
      ++outliers[o.camera];
    }
    size_t bin = edges.size() - 1;
    for (size_t e = 1; e < edges.size(); ++e)
      if (o.error_px < edges[e]) {
        bin = e - 1;
        break;
      }
    ++histogram[bin];
  }
  // Every view left out, with its image and why: no board, dropped at detection, rejected by the
  // intrinsics, or mostly outliers in the adjustment (a view numbered the wrong way round looks like that).
  nlohmann::json rejected_views = nlohmann::json::array();
  auto reject_view = [&](const CameraDetections& det, const std::string& image, const nlohmann::json& frame,
                         const std::string& reason) {
    spdlog::warn("camera '{}': view {} rejected: {}", det.camera, image, reason);
    rejected_views.push_back({{"camera", det.camera}, {"image", image}, {"frame", frame}, {"reason", reason}});
  };
  for (int c = 0; c < n; ++c) {
    const CameraDetections& det = detections[c];
    for (const auto& f : det.not_found) {
      const auto it =
          std::find_if(det.images.begin(), det.images.end(), [&](const auto& kv) { return kv.second == f; });
      rejected_views.push_back({{"camera", det.camera},
                                {"image", f},
                                {"frame", it != det.images.end() ? nlohmann::json(it->first) : nlohmann::json(nullptr)},
                                {"reason", "no board found"}});
    }
    for (const auto& [frame, why] : det.rejected)
      rejected_views.push_back(
          {{"camera", det.camera}, {"image", det.Where(frame)}, {"frame", frame}, {"reason", why}});
    for (const auto& v : state[c].intrinsics.views)
      if (!v.used) reject_view(det, det.Where(v.frame), v.frame, "intrinsics: " + v.rejected);
  }
  {
    std::map<std::pair<int, int>, std::pair<int, int>> per_view;  // (camera, board) -> (outliers, corners)
    for (const auto& o : bp.observations) {
      auto& v = per_view[{o.camera, o.board}];
      v.first += o.inlier ? 0 : 1;
      ++v.second;
    }
    for (const auto& [key, count] : per_view) {
      if (2 * count.first <= count.second) continue;
      const CameraDetections& det = detections[active[connected[key.first]]];
      const int64_t frame = bp.frames[key.second];
      reject_view(det, det.Where(frame), frame,
                  fmt::format("bundle adjustment: {} of its {} corners are outliers", count.first, count.second));
    }
  }
  std::vector<bool> keep(nc, true);
  for (int p = 0; p < nc; ++p) {
    CalibratedCamera& cam = bp.cameras[p];
    const CalibratedCamera& before = state[active[connected[p]]].intrinsics.camera;
    if (inliers[p] < options.min_inlier_corners) {
      keep[p] = false;
      result.excluded.push_back({cam.name, fmt::format("{} inlier corners after the adjustment (need {}, "
                                                       "--min-inlier-corners)",
                                                       inliers[p], options.min_inlier_corners)});
      continue;
    }
    cam.rms_px = std::sqrt(sum_sq[p] / inliers[p]);
    if (*cam.rms_px > options.max_rms_px && p != bp.fixed_camera) {
      keep[p] = false;
      result.excluded.push_back({cam.name, fmt::format("RMS {:.2f} px after the adjustment exceeds --max-rms {:.2f} px",
                                                       *cam.rms_px, options.max_rms_px)});
      continue;
    }
    const double ratio = cam.intrinsics[0] / before.intrinsics[0];
    if (cam.intrinsics[2] < 0 || cam.intrinsics[2] > cam.width || cam.intrinsics[3] < 0 ||
        cam.intrinsics[3] > cam.height || !(ratio > 0.7 && ratio < 1.4))
      ThrowInput(
          "calibration failed: camera '{}' ends with implausible intrinsics (f {:.1f} from {:.1f}, principal "
          "point {:.1f}, {:.1f} in a {}x{} image): the solve is degenerate; nothing was written",
          cam.name, cam.intrinsics[0], before.intrinsics[0], cam.intrinsics[2], cam.intrinsics[3], cam.width,
          cam.height);
  }
  if (!keep[bp.fixed_camera])
    ThrowInput("calibration failed: the reference camera '{}' has too few inlier corners",
               bp.cameras[bp.fixed_camera].name);
  if (options.strict && !result.excluded.empty())
    ThrowInput("calibration failed: {}; nothing was written (--allow-excluded calibrates the other cameras)",
               JoinExcluded(result.excluded));
  double kept_sq = 0;
  int64_t kept_n = 0;
  for (int p = 0; p < nc; ++p)
    if (keep[p]) kept_sq += sum_sq[p], kept_n += inliers[p];
  const double rms_px = kept_n > 0 ? std::sqrt(kept_sq / kept_n) : 0.0;
  if (rms_px > options.max_rms_px)
    ThrowInput(
        "calibration failed: final RMS {:.3f} px exceeds --max-rms {:.2f} px (wrong board, unsynchronised "
        "footage or a camera that moved?); nothing was written",
        rms_px, options.max_rms_px);

  // The world frame.
  Rigid3d ref_from_world;  // identity: the reference camera
  std::string world_desc = "camera:" + bp.cameras[bp.fixed_camera].name;
  if (!world_camera.empty()) {
    const auto it = std::find_if(bp.cameras.begin(), bp.cameras.end(),
                                 [&](const CalibratedCamera& c) { return c.name == world_camera; });
    if (it == bp.cameras.end())
      ThrowInput("--world {}: that camera is not connected to the others and was excluded", options.world);
    ref_from_world = it->cam_from_world.Inverse();
    world_desc = options.world;
  } else if (options.world.rfind("board:", 0) == 0) {
    const int64_t frame = std::stoll(options.world.substr(6));
    const auto it = std::find(bp.frames.begin(), bp.frames.end(), frame);
    if (it == bp.frames.end())
      ThrowInput("--world {}: the board was not seen (or not posed) in frame {}", options.world, frame);
    const Rigid3d ref_from_board = bp.ref_from_board[it - bp.frames.begin()];
    Rigid3d world_from_board;  // x along the board's columns, z out of the printed face
    world_from_board.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
    ref_from_world = ref_from_board * world_from_board.Inverse();
    world_desc = options.world;
  }
  for (int p = 0; p < nc; ++p) {
    CalibratedCamera cam = bp.cameras[p];
    cam.cam_from_world = cam.cam_from_world * ref_from_world;
    cam.cam_from_world.rotation.normalize();
    if (keep[p]) result.cameras.push_back(cam);
  }
  // Keep input order.
  std::vector<CalibratedCamera> ordered;
  for (const auto& d : detections)
    for (const auto& c : result.cameras)
      if (c.name == d.camera) ordered.push_back(c);
  result.cameras = ordered;
  result.rms_px = rms_px;

  // Report.
  nlohmann::json cams = nlohmann::json::array();
  for (int c = 0; c < n; ++c) {
    const CameraDetections& det = detections[c];
    nlohmann::json j = {{"name", det.camera},
                        {"frames_read", det.frames_read},
                        {"detections", det.detections.size()},
                        {"unreadable", det.unreadable}};
    nlohmann::json dropped = nlohmann::json::array();
    for (const auto& [frame, why] : det.rejected) dropped.push_back({{"frame", frame}, {"reason", why}});
    j["detections_dropped"] = dropped;
    const auto& s = state[c];
    if (s.intrinsics.ok) {
      if (s.intrinsics.from_rig)
        j["intrinsics_from_rig"] = s.intrinsics.failure;
      else
        j["intrinsics_rms_px"] = s.intrinsics.rms_px;
      if (s.intrinsics.simplified) j["intrinsics_principal_point_held"] = true;
      nlohmann::json views_rejected = nlohmann::json::array();
      int used = 0;
      for (const auto& v : s.intrinsics.views) {
        if (v.used)
          ++used;
        else
          views_rejected.push_back({{"frame", v.frame}, {"rms_px", v.rms_px}, {"reason", v.rejected}});
      }
      j["views_used"] = used;
      j["views_rejected"] = views_rejected;
    }
    const auto p_it = std::find_if(bp.cameras.begin(), bp.cameras.end(),
                                   [&](const CalibratedCamera& x) { return x.name == det.camera; });
    if (p_it != bp.cameras.end()) {
      const int p = static_cast<int>(p_it - bp.cameras.begin());
      j["inlier_corners"] = inliers[p];
      j["outlier_corners"] = outliers[p];
      if (keep[p]) j["rms_px"] = *bp.cameras[p].rms_px;
    }
    for (const auto& e : result.excluded)
      if (e.name == det.camera) j["excluded"] = e.reason;
    cams.push_back(j);
  }
  nlohmann::json hist = nlohmann::json::array();
  for (size_t b = 0; b < edges.size(); ++b)
    hist.push_back({{"from_px", edges[b]},
                    {"to_px", b + 1 < edges.size() ? nlohmann::json(edges[b + 1]) : nlohmann::json(nullptr)},
                    {"count", histogram[b]}});
  nlohmann::json tree = nlohmann::json::array();
  for (size_t t = 0; t < init.tree.size(); ++t)
    tree.push_back({{"a", names[init.tree[t].a]},
                    {"b", names[init.tree[t].b]},
                    {"shared_frames", init.tree[t].shared},
                    {"rotation_spread_deg", init.edge_rotation_spread_deg[t]}});
  nlohmann::json excluded = nlohmann::json::array();
  for (const auto& e : result.excluded) excluded.push_back({{"name", e.name}, {"reason", e.reason}});
  result.report = {
      {"board", board.ToJson()},
      {"cameras", cams},
      {"calibrated", result.cameras.size()},
      {"excluded", excluded},
      {"rejected_views", rejected_views},
      {"rms_px", result.rms_px},
      {"board_poses", bp.frames.size()},
      {"residual_histogram", hist},
      {"camera_graph", {{"edges", init.edges.size()}, {"reference", names[init.reference]}, {"tree", tree}}},
      {"bundle_adjustment", ba.ToJson()},
      {"world", world_desc}};
  return result;
}

std::string FormatReport(const RigCalibration& calibration) {
  std::ostringstream out;
  const auto& r = calibration.report;
  out << fmt::format("{:<16} {:>8} {:>6} {:>9} {:>8} {:>8} {:>8}\n", "camera", "detected", "views", "intr.RMS",
                     "corners", "outliers", "RMS px");
  for (const auto& c : r["cameras"]) {
    auto num = [&](const char* key, const char* f) {
      return c.contains(key) ? fmt::format(fmt::runtime(f), c[key].get<double>()) : std::string("-");
    };
    out << fmt::format(
        "{:<16} {:>8} {:>6} {:>9} {:>8} {:>8} {:>8}", c["name"].get<std::string>(), c["detections"].get<int64_t>(),
        c.contains("views_used") ? std::to_string(c["views_used"].get<int>()) : "-", num("intrinsics_rms_px", "{:.3f}"),
        num("inlier_corners", "{:.0f}"), num("outlier_corners", "{:.0f}"), num("rms_px", "{:.3f}"));
    if (c.contains("excluded")) out << "  excluded: " << c["excluded"].get<std::string>();
    out << "\n";
  }
  out << fmt::format("calibrated {} cameras, {} excluded, {} board poses, RMS {:.3f} px, world {}\n",
                     r["calibrated"].get<int>(), r["excluded"].size(), r["board_poses"].get<int>(),
                     r["rms_px"].get<double>(), r["world"].get<std::string>());
  out << "residuals (px):";
  for (const auto& b : r["residual_histogram"])
    out << fmt::format(" [{}{}{}]:{}", b["from_px"].get<double>(), b["to_px"].is_null() ? "+" : "-",
                       b["to_px"].is_null() ? "" : fmt::format("{}", b["to_px"].get<double>()),
                       b["count"].get<int64_t>());
  out << "\n";
  return out.str();
}

}  // namespace handrig
