// Triangulation and import benchmark: F frames x C views x 42 joints, 1 px noise, 20 % gross outlier views
// (half of them confident), 5 % swapped views, 5 % missed hands. Measures
//   - robust and plain weighted-DLT triangulation in memory (joints/s, MPJPE against the truth),
//   - the whole handrig-triangulate stage on a catalogue (read 2D rows, triangulate, write 3D rows, scores),
//   - handrig-import of Mediapipe JSON as per-frame files and as JSON Lines (frame-views/s).
//   bench_triangulation_speed [--frames N] [--cameras C] [--import-frames N] [--no-import] [--threads T]
//                             [--dir DIR] [--json PATH] [--keep]
#include <fmt/format.h>
#include <sys/resource.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "triangulation/frame_triangulation.h"
#include "triangulation/import_stage.h"
#include "triangulation/triangulate_stage.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

// CPU seconds of the whole process (every thread): on a shared machine the wall clock also counts the others.
double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

// A dome of cameras around (0, 0, 1) looking at it (the benchmark links the triangulation library only).
Rig Dome(int n) {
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

struct Frame {
  std::array<Eigen::Vector3d, kFrameJoints> truth;
  std::vector<Keypoints2d> views;
};

// Deterministic per frame index, so any chunk can be generated on its own.
Frame MakeFrame(const Rig& rig, int64_t index) {
  std::mt19937_64 rng(1000003 * index + 17);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n(0, 1);
  Frame f;
  for (int h = 0; h < kHands; ++h) {
    const Eigen::Quaterniond rot = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
    const Eigen::Vector3d at(h == 0 ? -0.12 : 0.12, 0.04 * (u(rng) - 0.5), 1.0 + 0.04 * (u(rng) - 0.5));
    for (int j = 0; j < kJointsPerHand; ++j) {
      // A hand-sized fan: five rays of four joints from the wrist.
      const int finger = j == 0 ? 0 : (j - 1) / 4, seg = j == 0 ? 0 : (j - 1) % 4 + 1;
      const double angle = (finger - 2) * 0.3;
      Eigen::Vector3d p(std::sin(angle) * 0.025 * seg, std::cos(angle) * 0.025 * seg, 0.01 * seg * u(rng));
      if (h == 0) p.x() = -p.x();
      f.truth[h * kJointsPerHand + j] = rot * p + at;
    }
  }
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (const Camera& cam : rig.cameras) {
    Keypoints2d k;
    k.fill(nan);
    const bool outlier = u(rng) < 0.2, confident = u(rng) < 0.5, swapped = !outlier && u(rng) < 0.05;
    const int missed = u(rng) < 0.05 ? (u(rng) < 0.5 ? 0 : 1) : -1;
    const double dir = 2 * M_PI * u(rng), shift = 40 + 300 * u(rng);
    for (int j = 0; j < kFrameJoints; ++j) {
      if (j / kJointsPerHand == missed) continue;
      auto px = cam.ProjectIfInFront(f.truth[j]);
      if (!px) continue;  // Mediapipe reports all 21 landmarks, outside the image too
      Eigen::Vector2d p = *px + Eigen::Vector2d(n(rng), n(rng));
      double c = 0.96 + 0.04 * u(rng);
      if (outlier) {
        p += shift * Eigen::Vector2d(std::cos(dir), std::sin(dir));
        c = confident ? 0.96 + 0.04 * u(rng) : 0.3 + 0.6 * u(rng);
      }
      const int slot = swapped ? OtherHandJoint(j) : j;
      k[slot * 3] = static_cast<float>(p.x());
      k[slot * 3 + 1] = static_cast<float>(p.y());
      k[slot * 3 + 2] = static_cast<float>(c);
    }
    f.views.push_back(k);
  }
  return f;
}

std::string MediapipeLine(const Keypoints2d& p, int w, int h, const std::string& extra) {
  std::string lms, cls;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!std::isfinite(p[hand * kJointsPerHand * 3])) continue;
    std::string l;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      if (!std::isfinite(q[0])) continue;
      l += fmt::format("{}{{\"x\": {:.7f}, \"y\": {:.7f}, \"z\": -0.0123, \"visibility\": {:.4f}}}",
                       l.empty() ? "" : ", ", (q[0] + 0.5) / w, (q[1] + 0.5) / h, q[2]);
    }
    lms += fmt::format("{}{{\"landmark\": [{}]}}", lms.empty() ? "" : ", ", l);
    cls += fmt::format("{}{{\"classification\": [{{\"index\": {}, \"score\": 0.97, \"label\": \"{}\"}}]}}",
                       cls.empty() ? "" : ", ", hand, hand == 0 ? "Left" : "Right");
  }
  return fmt::format("{{{}\"multi_hand_landmarks\": [{}], \"multi_handedness\": [{}]}}", extra, lms, cls);
}

}  // namespace

int main(int argc, char** argv) {
  int64_t frames = 5000, import_frames = -1;
  int cameras = 50, threads = 0;
  bool do_import = true, do_stage = true, keep = false;
  std::string dir = fs::temp_directory_path().string(), json_path;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(1);
      }
      return argv[++i];
    };
    if (a == "--frames")
      frames = std::stoll(next());
    else if (a == "--cameras")
      cameras = std::stoi(next());
    else if (a == "--import-frames")
      import_frames = std::stoll(next());
    else if (a == "--no-import")
      do_import = false;
    else if (a == "--no-stage")
      do_stage = false;
    else if (a == "--threads")
      threads = std::stoi(next());
    else if (a == "--dir")
      dir = next();
    else if (a == "--json")
      json_path = next();
    else if (a == "--keep")
      keep = true;
    else {
      std::fprintf(stderr,
                   "usage: %s [--frames N] [--cameras C] [--import-frames N] [--no-import] [--threads T] "
                   "[--dir DIR] [--json PATH] [--keep]\n",
                   argv[0]);
      return 1;
    }
  }
  if (import_frames < 0) import_frames = frames;
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, threads);
  const Rig rig = Dome(cameras);
  const auto tri_cameras = MakeTriangulationCameras(rig);
  nlohmann::json out = {{"frames", frames}, {"cameras", cameras}, {"threads", threads}};
  std::printf("%-50s %12s %10s %9s %9s %14s\n", "measurement", "rate", "unit", "wall s", "cpu s", "rate/cpu-s");
  double cpu_mark = CpuSeconds();
  auto row = [&](const std::string& what, double rate, const char* unit, double s) {
    const double cpu = CpuSeconds() - cpu_mark;
    std::printf("%-50s %12.0f %10s %9.2f %9.2f %14.0f\n", what.c_str(), rate, unit, s, cpu, rate * s / cpu);
    std::fflush(stdout);
    return cpu;
  };
  auto mark = [&] { cpu_mark = CpuSeconds(); };

  // 1. In memory, on up to 5,000 frames.
  {
    const int64_t n = std::min<int64_t>(frames, 5000);
    std::vector<Frame> data(n);
    tbb::parallel_for(int64_t(0), n, [&](int64_t i) { data[i] = MakeFrame(rig, i); });
    for (auto method : {TriangulationMethod::kRobust, TriangulationMethod::kWeightedDlt}) {
      FrameTriangulationOptions o;
      o.method = method;
      o.swap_test = method == TriangulationMethod::kRobust;
      std::vector<FrameTriangulation> results(n);
      mark();
      const auto t0 = Clock::now();
      tbb::parallel_for(int64_t(0), n, [&](int64_t i) {
        std::vector<ViewKeypoints> views;
        for (int c = 0; c < cameras; ++c) views.push_back({c, &data[i].views[c], nullptr});
        results[i] = TriangulateFrame(rig, tri_cameras, views, i, o);
      });
      const double s = Seconds(t0, Clock::now());
      double sum = 0;
      int64_t count = 0;
      for (int64_t i = 0; i < n; ++i)
        for (int j = 0; j < kFrameJoints; ++j) {
          const float* p = &results[i].joints[j * 5];
          if (!(results[i].flags[j] & kJointMeasured) || p[4] < 3) continue;
          sum += 1000 * (Eigen::Vector3d(p[0], p[1], p[2]) - data[i].truth[j]).norm();
          ++count;
        }
      const std::string name = method == TriangulationMethod::kRobust ? "robust" : "dlt";
      const double rate = n * kFrameJoints / s;
      const double cpu = row(fmt::format("in-memory {} (MPJPE {:.3f} mm)", name, sum / count), rate, "joints/s", s);
      out["memory_" + name] = {{"joints_per_s", rate},    {"seconds", s},
                               {"cpu_seconds", cpu},      {"joints_per_cpu_s", n * kFrameJoints / cpu},
                               {"mpjpe_mm", sum / count}, {"frames", n}};
    }
  }

  if (!do_stage) {
    if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
    return 0;
  }

  // 2. The stage on a catalogue.
  const fs::path work = fs::path(dir) / fmt::format("bench_triangulation_{}", frames);
  fs::remove_all(work);
  fs::create_directories(work);
  const fs::path db = work / "c.db";
  std::vector<camera_id_t> cam_ids;
  sequence_id_t seq;
  std::vector<frame_id_t> frame_ids;
  {
    Catalog catalog(db, OpenMode::kCreate);
    auto tx = catalog.Begin();
    const session_id_t session = catalog.AddSession({session_id_t(), "bench", "", "synth", "", "{}"});
    std::vector<CameraParameters> params;
    for (const Camera& c : rig.cameras) {
      CameraInfo info;
      info.session = session;
      info.name = c.name;
      info.width = c.width;
      info.height = c.height;
      cam_ids.push_back(catalog.AddCamera(info));
      CameraParameters p;
      p.camera = cam_ids.back();
      p.intrinsics = c.intrinsics;
      p.distortion.assign(c.distortion.begin(), c.distortion.end());
      p.cam_from_world = c.cam_from_world;
      params.push_back(p);
    }
    CalibrationInfo calib;
    calib.session = session;
    calib.method = "synthetic";
    catalog.AddCalibration(calib, params);
    seq = catalog.AddSequence({sequence_id_t(), session, "bench_seq", "random", 30.0, 0});
    std::vector<FrameInfo> fr;
    for (int64_t i = 0; i < frames; ++i) fr.push_back({frame_id_t(), seq, i, i / 30.0, false});
    frame_ids = catalog.AddFrames(fr);
    tx.Commit();
  }
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    double store_s = 0;
    const int64_t chunk = 2000;
    for (int64_t f0 = 0; f0 < frames; f0 += chunk) {
      const int64_t n = std::min(chunk, frames - f0);
      std::vector<Frame> data(n);
      tbb::parallel_for(int64_t(0), n, [&](int64_t i) { data[i] = MakeFrame(rig, f0 + i); });
      std::vector<Keypoints2dRow> rows;
      for (int64_t i = 0; i < n; ++i)
        for (int c = 0; c < cameras; ++c)
          rows.push_back({frame_ids[f0 + i], cam_ids[c], KeypointSource::kDetector, data[i].views[c]});
      const auto t0 = Clock::now();
      catalog.PutKeypoints2d(rows);
      store_s += Seconds(t0, Clock::now());
    }
    std::printf("%-50s %12.0f %10s %9.2f\n", "catalogue: store 2D rows", frames * cameras / store_s, "rows/s", store_s);
    out["store_rows_per_s"] = frames * cameras / store_s;
    TriangulateOptions o;
    o.session = "bench";
    o.progress = false;
    o.threads = threads;
    mark();
    const auto t0 = Clock::now();
    const nlohmann::json summary = TriangulateSession(catalog, o);
    const double s = Seconds(t0, Clock::now());
    const double cpu = row("handrig-triangulate stage (robust, I/O incl.)", frames * kFrameJoints / s, "joints/s", s);
    const nlohmann::json& steps = summary["sequences"][0]["cpu_seconds"];
    std::printf("  stage CPU seconds: read 2D %.2f, triangulate %.2f, write 3D + scores %.2f\n",
                steps["read"].get<double>(), steps["triangulate"].get<double>(), steps["write"].get<double>());
    out["stage"] = {{"joints_per_s", frames * kFrameJoints / s},
                    {"seconds", s},
                    {"cpu_seconds", cpu},
                    {"step_cpu_seconds", steps},
                    {"joints_measured", summary["joints_measured"]},
                    {"swapped_views", summary["swapped_views"]},
                    {"median_error_px", summary["sequences"][0]["error_px"]["median"]}};
  }

  // 3. Import: per-frame Mediapipe files, then one JSON Lines file per camera.
  if (do_import) {
    const int64_t n = std::min(import_frames, frames);
    const fs::path files = work / "frames", lines = work / "jsonl";
    const auto tw = Clock::now();
    for (int c = 0; c < cameras; ++c) fs::create_directories(files / rig.cameras[c].name);
    fs::create_directories(lines);
    std::vector<std::unique_ptr<std::ofstream>> jsonl;
    for (int c = 0; c < cameras; ++c)
      jsonl.push_back(std::make_unique<std::ofstream>(lines / (rig.cameras[c].name + ".jsonl")));
    int64_t bytes = 0;
    for (int64_t f0 = 0; f0 < n; f0 += 1000) {
      const int64_t m = std::min<int64_t>(1000, n - f0);
      std::vector<Frame> data(m);
      tbb::parallel_for(int64_t(0), m, [&](int64_t i) { data[i] = MakeFrame(rig, f0 + i); });
      for (int64_t i = 0; i < m; ++i)
        for (int c = 0; c < cameras; ++c) {
          const std::string text = MediapipeLine(data[i].views[c], 1920, 1080, "");
          bytes += text.size();
          std::ofstream(files / rig.cameras[c].name / fmt::format("{:06d}.json", f0 + i)) << text;
          *jsonl[c] << MediapipeLine(data[i].views[c], 1920, 1080, fmt::format("\"frame\": {}, ", f0 + i)) << "\n";
        }
    }
    jsonl.clear();
    std::printf("(wrote %lld frame-views, %.0f MB of JSON per layout, in %.1f s)\n",
                static_cast<long long>(n * cameras), bytes / 1e6, Seconds(tw, Clock::now()));
    Catalog catalog(db, OpenMode::kReadWrite);
    for (const auto& [name, path] :
         {std::pair<std::string, fs::path>{"per-frame files", files}, {"json lines", lines}}) {
      for (int check : {10, 0}) {
        ImportOptions o;
        o.detections = path.string();
        o.session = "bench";
        o.progress = false;
        o.threads = threads;
        o.handedness_check_every = check;
        mark();
        const auto t0 = Clock::now();
        const nlohmann::json summary = ImportKeypoints(catalog, o);
        const double s = Seconds(t0, Clock::now());
        const double rate = summary["rows_stored"].get<double>() / s;
        const std::string label = fmt::format("import {}{}", name, check ? " (+handedness check)" : "");
        const double cpu = row(label, rate, "views/s", s);
        out["import_" + std::string(name == "json lines" ? "jsonl" : "files") + (check ? "_checked" : "")] = {
            {"frame_views_per_s", rate},
            {"seconds", s},
            {"cpu_seconds", cpu},
            {"rows", summary["rows_stored"]},
            {"mb", bytes / 1e6}};
      }
    }
  }
  if (!keep) fs::remove_all(work);
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return 0;
}
