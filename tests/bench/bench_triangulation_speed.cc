// Triangulation benchmark: F frames x C views x 42 joints, 1 px noise, 20 % gross outlier views (half of them
// confident), 5 % swapped views, 5 % missed hands, lens distortion. Measures
//   - robust and plain weighted-DLT triangulation in memory (joints/s, MPJPE against the truth), on up to 5,000
//     frames,
//   - the whole handrig-triangulate stage on a catalogue (read 2D rows, triangulate, write 3D rows and view
//     scores): a first run, then a re-run that replaces its rows; with the CPU seconds of each step and the
//     MPJPE of the stored joints (first 5,000 frames).
// Every figure comes with the process's CPU seconds and the load average: on a shared machine the wall clock
// also counts the others' work. The import has its own benchmark (bench_triangulation_import).
//   bench_triangulation_speed [--frames N] [--cameras C] [--threads T] [--no-memory] [--no-stage] [--no-rerun]
//                             [--dir DIR] [--json PATH] [--keep]
// The full HandDiffuse12.5M scale is --frames 250000 (12.5 M rows of 2D keypoints, a catalogue of about 8 GB).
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
#include "tests/bench/bench_dome.h"
#include "triangulation/frame_triangulation.h"
#include "triangulation/triangulate_stage.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

double LoadAverage() {
  double load = 0;
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    if (std::fscanf(f, "%lf", &load) != 1) load = 0;
    std::fclose(f);
  }
  return load;
}

// CPU seconds of the whole process (every thread): on a shared machine the wall clock also counts the others.
double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

using bench::Dome;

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

}  // namespace

int main(int argc, char** argv) {
  int64_t frames = 5000;
  int cameras = 50, threads = 0, batch_frames = 0;
  bool do_memory = true, do_stage = true, do_rerun = true, keep = false;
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
    else if (a == "--no-memory")
      do_memory = false;
    else if (a == "--no-stage")
      do_stage = false;
    else if (a == "--no-rerun")
      do_rerun = false;
    else if (a == "--threads")
      threads = std::stoi(next());
    else if (a == "--batch-frames")
      batch_frames = std::stoi(next());
    else if (a == "--dir")
      dir = next();
    else if (a == "--json")
      json_path = next();
    else if (a == "--keep")
      keep = true;
    else {
      std::fprintf(stderr,
                   "usage: %s [--frames N] [--cameras C] [--threads T] [--batch-frames B (0: the stage's sizing)] "
                   "[--no-memory] [--no-stage] [--no-rerun] [--dir DIR] [--json PATH] [--keep]\n",
                   argv[0]);
      return 1;
    }
  }
  if (frames < 1 || cameras < 2 || cameras > 64) {
    std::fprintf(stderr, "--frames must be >= 1 and --cameras in 2..64\n");
    return 1;
  }
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, threads);
  const Rig rig = Dome(cameras);
  const auto tri_cameras = MakeTriangulationCameras(rig);
  nlohmann::json out = {{"frames", frames}, {"cameras", cameras}, {"threads", threads}};
  std::printf("%-52s %10s %9s %8s %8s %12s %6s\n", "measurement", "rate", "unit", "wall s", "cpu s", "rate/cpu-s",
              "load");
  double cpu_mark = CpuSeconds();
  auto row = [&](const std::string& what, double rate, const char* unit, double s) {
    const double cpu = CpuSeconds() - cpu_mark;
    std::printf("%-52s %10.0f %9s %8.2f %8.2f %12.0f %6.2f\n", what.c_str(), rate, unit, s, cpu, rate * s / cpu,
                LoadAverage());
    std::fflush(stdout);
    return cpu;
  };
  auto mark = [&] { cpu_mark = CpuSeconds(); };
  // MPJPE (mm) of joints with at least 3 views against the truth of their frames.
  auto mpjpe = [](const std::vector<Frame>& data, auto joints_of) {
    double sum = 0;
    int64_t count = 0;
    for (size_t i = 0; i < data.size(); ++i) {
      const float* joints = nullptr;
      const uint8_t* flags = nullptr;
      if (!joints_of(i, &joints, &flags)) continue;
      for (int j = 0; j < kFrameJoints; ++j) {
        const float* p = &joints[j * 5];
        if (!(flags[j] & kJointMeasured) || p[4] < 3) continue;
        sum += 1000 * (Eigen::Vector3d(p[0], p[1], p[2]) - data[i].truth[j]).norm();
        ++count;
      }
    }
    return count ? sum / count : std::numeric_limits<double>::quiet_NaN();
  };
  const int64_t checked = std::min<int64_t>(frames, 5000);
  std::vector<Frame> data(checked);
  tbb::parallel_for(int64_t(0), checked, [&](int64_t i) { data[i] = MakeFrame(rig, i); });

  // 1. In memory.
  if (do_memory) {
    const int64_t n = checked;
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
      const double error = mpjpe(data, [&](size_t i, const float** joints, const uint8_t** flags) {
        *joints = results[i].joints.data();
        *flags = results[i].flags.data();
        return true;
      });
      const std::string name = method == TriangulationMethod::kRobust ? "robust" : "dlt";
      const double rate = n * kFrameJoints / s;
      const double cpu = row(fmt::format("in-memory {} (MPJPE {:.3f} mm)", name, error), rate, "joints/s", s);
      out["memory_" + name] = {
          {"joints_per_s", rate}, {"seconds", s}, {"cpu_seconds", cpu},   {"joints_per_cpu_s", n * kFrameJoints / cpu},
          {"mpjpe_mm", error},    {"frames", n},  {"load", LoadAverage()}};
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
    const bench::BenchSession bs = bench::AddBenchSession(catalog, rig, frames);
    cam_ids = bs.cameras;
    seq = bs.sequence;
    frame_ids = bs.frames;
  }
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    double store_s = 0;
    const int64_t chunk = 2000;
    for (int64_t f0 = 0; f0 < frames; f0 += chunk) {
      const int64_t n = std::min(chunk, frames - f0);
      std::vector<Frame> chunk_data(n);
      tbb::parallel_for(int64_t(0), n, [&](int64_t i) { chunk_data[i] = MakeFrame(rig, f0 + i); });
      std::vector<Keypoints2dRow> rows;
      for (int64_t i = 0; i < n; ++i)
        for (int c = 0; c < cameras; ++c)
          rows.push_back({frame_ids[f0 + i], cam_ids[c], KeypointSource::kDetector, chunk_data[i].views[c]});
      const auto t0 = Clock::now();
      catalog.PutKeypoints2d(rows);
      store_s += Seconds(t0, Clock::now());
    }
    std::printf("%-52s %10.0f %9s %8.2f %8s %12s %6.2f\n", "catalogue: store 2D rows (bench setup)",
                frames * cameras / store_s, "rows/s", store_s, "", "", LoadAverage());
    out["store_rows_per_s"] = frames * cameras / store_s;
    TriangulateOptions o;
    o.session = "bench";
    o.progress = false;
    o.threads = threads;
    o.batch_frames = batch_frames;
    for (const bool rerun : {false, true}) {
      if (rerun && !do_rerun) break;
      mark();
      const auto t0 = Clock::now();
      const nlohmann::json summary = TriangulateSession(catalog, o);
      const double s = Seconds(t0, Clock::now());
      std::vector<Keypoints3dRow> stored(checked);
      for (int64_t i = 0; i < checked; ++i)
        if (auto r = catalog.Keypoints3dOfFrame(frame_ids[i])) stored[i] = *r;
      const double error = mpjpe(data, [&](size_t i, const float** joints, const uint8_t** flags) {
        if (stored[i].frame != frame_ids[i]) return false;
        *joints = stored[i].joints.data();
        *flags = stored[i].flags.data();
        return true;
      });
      const double cpu =
          row(fmt::format("handrig-triangulate stage{}, batches of {} (MPJPE {:.3f} mm)", rerun ? ", re-run" : "",
                          summary["sequences"][0]["batch_frames"].get<int>(), error),
              frames * kFrameJoints / s, "joints/s", s);
      const nlohmann::json& steps = summary["sequences"][0]["cpu_seconds"];
      std::printf("  CPU seconds of its steps: read 2D %.2f, triangulate %.2f, write 3D + view scores %.2f\n",
                  steps["read"].get<double>(), steps["triangulate"].get<double>(), steps["write"].get<double>());
      out[rerun ? "stage_rerun" : "stage"] = {{"joints_per_s", frames * kFrameJoints / s},
                                              {"seconds", s},
                                              {"cpu_seconds", cpu},
                                              {"step_cpu_seconds", steps},
                                              {"batch_frames", summary["sequences"][0]["batch_frames"]},
                                              {"load", LoadAverage()},
                                              {"mpjpe_mm", error},
                                              {"joints_measured", summary["joints_measured"]},
                                              {"swapped_views", summary["swapped_views"]},
                                              {"median_error_px", summary["sequences"][0]["error_px"]["median"]}};
    }
  }

  if (!keep) fs::remove_all(work);
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return 0;
}
