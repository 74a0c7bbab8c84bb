// Temporal fit vs per-frame fit against ground truth (issue 20, item 4, first table): the synthetic pipeline in
// process — two-hand motion (random_interaction) -> the dome rig at 12 and 20 cameras -> the simulated detector
// with injected occlusion runs, more swaps, outliers and pixel jitter -> robust triangulation -> the hand fit —
// then, per rig and fitter, the share of hand-frames with a fit (converged, filled included) and their MPJPE
// against the true joints. The goal at 12 cameras: >= 95 % of hand-frames fitted with an MPJPE within 1.5x of the
// 20-camera per-frame fit. Not run by ctest.
//   bench_fitting_temporal [--frames N] [--seeds 1,2,3] [--cameras 12,20] [--window W] [--resolution WxH]
//                          [--smooth-velocity V] [--smooth-acceleration A] [--smooth-wrist-velocity V]
//                          [--smooth-wrist-acceleration A] [--max-fill-frames M] [--hidden-share S] [--verbose CAMERAS]
//                          [--json PATH]
#include <fmt/format.h>
#include <sys/resource.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "capture/synth/detector.h"
#include "capture/synth/hand_geometry.h"
#include "capture/synth/hand_motion.h"
#include "capture/synth/virtual_rig.h"
#include "core/hand_model_standin.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "fitting/temporal_fitter.h"
#include "triangulation/frame_triangulation.h"

using namespace handrig;
using Clock = std::chrono::steady_clock;

namespace {

double LoadAverage() {
  double load = 0;
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    if (std::fscanf(f, "%lf", &load) != 1) load = 0;
    std::fclose(f);
  }
  return load;
}

double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

struct Scene {
  TwoHandMotion motion;
  std::array<std::vector<HandObservation>, 2> observations;  // per hand and frame
  int64_t joints_total = 0, joints_measured = 0;
  int occlusion_runs = 0, occluded_hand_frames = 0, swapped_views = 0;
};

// One scene: `cameras` cameras, the motion of `seed`; per hand about one occlusion run per 80 frames (10-30
// frames, the hand gone from each view with probability `hidden_share`, most of the views at once).
Scene MakeScene(int cameras, int frames, uint64_t seed, int width, int height, double hidden_share) {
  DomeRigOptions ro;
  ro.num_cameras = cameras;
  ro.width = width;
  ro.height = height;
  ro.seed = seed;
  const Rig rig = MakeDomeRig(ro);
  MotionOptions mo;
  mo.frames = frames;
  mo.seed = seed;
  mo.centre = ro.centre;
  Scene s;
  s.motion = MakeTwoHandMotion(mo, MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight));
  DetectorOptions det;
  det.noise_px = 1.5;        // jitter (the default 1.0)
  det.outlier_rate = 0.05;   // (0.02)
  det.swap_rate = 0.03;      // (0.01)
  det.miss_rate = 0.03;      // (0.02)

  // Occlusion runs: hidden[f][h] = bit mask of the views that lose hand h in frame f.
  std::vector<std::array<uint64_t, 2>> hidden(frames, {0, 0});
  SynthRandom rng(seed, 77);
  for (int h = 0; h < 2; ++h) {
    const int runs = std::max(1, frames / 80);
    for (int r = 0; r < runs; ++r) {
      const int length = 10 + rng.Index(21);
      const int start = rng.Index(std::max(1, frames - length));
      // The hand behind the other: gone from three quarters of the views (a fresh draw per run).
      uint64_t mask = 0;
      for (int c = 0; c < cameras; ++c) {
        if (rng.Uniform() < hidden_share) mask |= 1ull << c;
      }
      for (int f = start; f < std::min(frames, start + length); ++f) hidden[f][h] |= mask;
      ++s.occlusion_runs;
      s.occluded_hand_frames += std::min(frames, start + length) - start;
    }
  }

  const auto tri_cameras = MakeTriangulationCameras(rig);
  FitOptions fit_defaults;
  for (int h = 0; h < 2; ++h) s.observations[h].resize(frames);
  std::vector<int> swapped(frames, 0);
  std::vector<std::array<int, 2>> measured(frames, {0, 0});
  tbb::parallel_for(0, frames, [&](int f) {
    const auto capsules = HandCapsules(s.motion.joints[f].data());
    std::vector<Keypoints2d> points(cameras);
    for (int c = 0; c < cameras; ++c) {
      const ViewDetection d = SimulateDetection(rig.cameras[c], s.motion.joints[f].data(), capsules, det, seed, c, f);
      points[c] = d.reported;
      swapped[f] += d.swapped ? 1 : 0;
      // The hidden subject hand is gone from the view (in whichever slots the detector labelled it).
      for (int h = 0; h < 2; ++h) {
        if (!(hidden[f][h] >> c & 1)) continue;
        const int slot = d.swapped ? 1 - h : h;
        for (int j = 0; j < kJointsPerHand * 3; ++j) points[c][(slot * kJointsPerHand) * 3 + j] = std::nanf("");
      }
    }
    std::vector<ViewKeypoints> views;
    for (int c = 0; c < cameras; ++c) views.push_back({c, &points[c], nullptr});
    const FrameTriangulation t = TriangulateFrame(rig, tri_cameras, views, f, FrameTriangulationOptions{});
    for (int h = 0; h < 2; ++h) {
      const int first = h * kJointsPerHand;
      s.observations[h][f] = ObservationFromKeypoints(t.joints.data() + first * 5, t.flags.data() + first, fit_defaults);
      for (int j = 0; j < kJointsPerHand; ++j) measured[f][h] += (t.flags[first + j] & kJointMeasured) ? 1 : 0;
    }
  });
  for (int f = 0; f < frames; ++f) {
    s.swapped_views += swapped[f];
    s.joints_measured += measured[f][0] + measured[f][1];
  }
  s.joints_total = static_cast<int64_t>(frames) * kFrameJoints;
  return s;
}

struct Tally {
  int64_t hand_frames = 0, fitted = 0, filled = 0;
  double error_sum = 0, filled_error_sum = 0;  // mm, per fitted hand-frame (mean over its 21 joints)
  std::vector<double> errors;
  double seconds = 0, cpu = 0;
  int64_t common = 0;  // hand-frames both fitters fitted
  double common_error_sum = 0;
  // `other`: the other fitter's fits of the same frames, for the MPJPE over the frames both fitted.
  void Add(const std::vector<HandFrameFit>& fits, const std::vector<HandFrameFit>& other, const TwoHandMotion& motion,
           int h) {
    for (size_t f = 0; f < fits.size(); ++f) {
      ++hand_frames;
      if (!fits[f].converged) continue;
      ++fitted;
      double e = 0;
      for (int j = 0; j < kJointsPerHand; ++j) {
        const double* t = &motion.joints[f][(h * kJointsPerHand + j) * 3];
        const double* p = &fits[f].joints[j * 3];
        e += std::sqrt((t[0] - p[0]) * (t[0] - p[0]) + (t[1] - p[1]) * (t[1] - p[1]) + (t[2] - p[2]) * (t[2] - p[2]));
      }
      e = e / kJointsPerHand * 1000.0;
      error_sum += e;
      errors.push_back(e);
      if (other[f].converged) {
        ++common;
        common_error_sum += e;
      }
      if (fits[f].filled) {
        ++filled;
        filled_error_sum += e;
      }
    }
  }
  double share() const { return hand_frames ? static_cast<double>(fitted) / hand_frames : 0; }
  double mpjpe() const { return fitted ? error_sum / fitted : NAN; }
  double p95() const {
    if (errors.empty()) return NAN;
    std::vector<double> e = errors;
    std::sort(e.begin(), e.end());
    return e[std::min(e.size() - 1, static_cast<size_t>(0.95 * (e.size() - 1) + 0.5))];
  }
  double filled_mpjpe() const { return filled ? filled_error_sum / filled : NAN; }
  double common_mpjpe() const { return common ? common_error_sum / common : NAN; }
};

std::vector<uint64_t> ParseSeeds(const std::string& s) {
  std::vector<uint64_t> out;
  size_t i = 0;
  while (i < s.size()) {
    size_t j = s.find(',', i);
    if (j == std::string::npos) j = s.size();
    out.push_back(std::stoull(s.substr(i, j - i)));
    i = j + 1;
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  int frames = 240, window = 60, width = 480, height = 270, verbose = 0;
  double hidden_share = 0.75;
  std::string seeds_text = "1,2,3", cameras_text = "12,20", json_path;
  TemporalFitOptions temporal;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    if (a == "--frames") frames = std::stoi(v);
    else if (a == "--seeds") seeds_text = v;
    else if (a == "--window") window = std::stoi(v);
    else if (a == "--json") json_path = v;
    else if (a == "--cameras") cameras_text = v;
    else if (a == "--hidden-share") hidden_share = std::stod(v);
    else if (a == "--smooth-velocity") temporal.velocity = std::stod(v);
    else if (a == "--smooth-acceleration") temporal.acceleration = std::stod(v);
    else if (a == "--smooth-wrist-velocity") temporal.wrist_velocity = std::stod(v);
    else if (a == "--smooth-wrist-acceleration") temporal.wrist_acceleration = std::stod(v);
    else if (a == "--max-fill-frames") temporal.max_fill_frames = std::stoi(v);
    else if (a == "--verbose") verbose = std::stoi(v);  // per hand-frame lines of rigs with this many cameras
    else if (a == "--resolution") std::sscanf(v.c_str(), "%dx%d", &width, &height);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 1;
    }
  }
  const std::vector<uint64_t> seeds = ParseSeeds(seeds_text);
  std::vector<int> rigs;
  for (uint64_t c : ParseSeeds(cameras_text)) rigs.push_back(static_cast<int>(c));
  const std::array<CompressedEvaluator, 2> models = {CompressedEvaluator(MakeStandinModel(Hand::kLeft)),
                                                     CompressedEvaluator(MakeStandinModel(Hand::kRight))};
  FitOptions fit;
  temporal.window = window;
  const double load_start = LoadAverage();
  std::printf("bench_fitting_temporal: %d frames x %zu seeds (%s) x 2 hands per rig, %dx%d, detector noise 1.5 px, "
              "5 %% outliers, 3 %% swapped views, 3 %% missed hands, occlusion runs of 10-30 frames hiding a hand from %.0f %% "
              "of the views; temporal window %d\n",
              frames, seeds.size(), seeds_text.c_str(), width, height, 100 * hidden_share, window);
  nlohmann::json rows = nlohmann::json::array();
  std::map<std::string, Tally> tallies;
  std::printf("%-8s %-10s %10s %9s %8s %9s %9s %12s %12s %8s %8s\n", "cameras", "fitter", "hand-frms", "fitted %",
              "filled", "mpjpe mm", "p95 mm", "filled mpjpe", "both mpjpe", "wall s", "cpu s");
  for (int cameras : rigs) {
    Tally per, tem;
    int64_t joints_total = 0, joints_measured = 0, occluded = 0, swapped = 0;
    int runs = 0;
    for (uint64_t seed : seeds) {
      const Scene scene = MakeScene(cameras, frames, seed, width, height, hidden_share);
      joints_total += scene.joints_total;
      joints_measured += scene.joints_measured;
      occluded += scene.occluded_hand_frames;
      swapped += scene.swapped_views;
      runs += scene.occlusion_runs;
      for (int h = 0; h < 2; ++h) {
        auto t0 = Clock::now();
        double c0 = CpuSeconds();
        const SequenceFit p = FitSequence(models[h], scene.observations[h], fit);
        per.seconds += std::chrono::duration<double>(Clock::now() - t0).count();
        per.cpu += CpuSeconds() - c0;
        const SequenceFit* per_fit = &p;
        t0 = Clock::now();
        c0 = CpuSeconds();
        const TemporalSequenceFit t = FitSequenceTemporal(models[h], scene.observations[h], fit, temporal);
        tem.seconds += std::chrono::duration<double>(Clock::now() - t0).count();
        tem.cpu += CpuSeconds() - c0;
        per.Add(per_fit->frames, t.frames, scene.motion, h);
        tem.Add(t.frames, per_fit->frames, scene.motion, h);
        if (verbose == cameras) {
          for (int f = 0; f < frames; ++f) {
            auto err = [&](const HandFrameFit& r) {
              if (!r.attempted) return std::string("-");
              double e = 0;
              for (int j = 0; j < kJointsPerHand; ++j) {
                const double* q = &scene.motion.joints[f][(h * kJointsPerHand + j) * 3];
                const double* p = &r.joints[j * 3];
                e += std::sqrt((q[0] - p[0]) * (q[0] - p[0]) + (q[1] - p[1]) * (q[1] - p[1]) + (q[2] - p[2]) * (q[2] - p[2]));
              }
              return fmt::format("{:.1f}{}", e / kJointsPerHand * 1000, r.converged ? "" : "!");
            };
            std::string obs_err;
            for (int j = 0; j < kJointsPerHand; ++j) {
              const HandObservation& o = scene.observations[h][f];
              if (o.weights[j] <= 0) continue;
              const double* q = &scene.motion.joints[f][(h * kJointsPerHand + j) * 3];
              const double* p = &o.joints[j * 3];
              obs_err += fmt::format(" {}:{:.0f}", j, 1000 * std::sqrt((q[0] - p[0]) * (q[0] - p[0]) + (q[1] - p[1]) * (q[1] - p[1]) + (q[2] - p[2]) * (q[2] - p[2])));
            }
            const double* w0 = &scene.motion.joints[f][h * kJointsPerHand * 3];
            const double* w1 = &scene.motion.joints[std::max(0, f - 1)][h * kJointsPerHand * 3];
            const double* fw = &t.frames[f].joints[0];
            std::printf("seed %llu hand %d frame %3d wrist speed %4.1f tem wrist err %5.1f usable %2d per %8s tem %8s %.60s |%s\n",
                        static_cast<unsigned long long>(seed), h, f,
                        1000 * std::sqrt((w0[0] - w1[0]) * (w0[0] - w1[0]) + (w0[1] - w1[1]) * (w0[1] - w1[1]) + (w0[2] - w1[2]) * (w0[2] - w1[2])),
                        1000 * std::sqrt((w0[0] - fw[0]) * (w0[0] - fw[0]) + (w0[1] - fw[1]) * (w0[1] - fw[1]) + (w0[2] - fw[2]) * (w0[2] - fw[2])),
                        scene.observations[h][f].usable(),
                        err(p.frames[f]).c_str(), err(t.frames[f]).c_str(), t.frames[f].summary.c_str(), obs_err.c_str());
          }
        }
      }
    }
    std::printf("%-8d %-10s triangulated %.1f %% of the joints; %d occlusion runs (%lld hand-frames), %lld swapped "
                "views\n",
                cameras, "input", 100.0 * joints_measured / joints_total, runs, static_cast<long long>(occluded),
                static_cast<long long>(swapped));
    for (auto [name, t] : {std::pair<const char*, Tally*>{"per-frame", &per}, {"temporal", &tem}}) {
      std::printf("%-8d %-10s %10lld %9.1f %8lld %9.2f %9.2f %12.2f %12.2f %8.1f %8.1f\n", cameras, name,
                  static_cast<long long>(t->hand_frames), 100.0 * t->share(), static_cast<long long>(t->filled),
                  t->mpjpe(), t->p95(), t->filled_mpjpe(), t->common_mpjpe(), t->seconds, t->cpu);
      rows.push_back({{"cameras", cameras}, {"fitter", name}, {"hand_frames", t->hand_frames},
                      {"fitted_share", t->share()}, {"filled", t->filled}, {"mpjpe_mm", t->mpjpe()},
                      {"p95_mm", t->p95()}, {"filled_mpjpe_mm", t->filled_mpjpe()},
                      {"both_fitted_mpjpe_mm", t->common_mpjpe()}, {"both_fitted", t->common}, {"wall_s", t->seconds},
                      {"cpu_s", t->cpu}, {"joints_triangulated_share", static_cast<double>(joints_measured) / joints_total}});
      tallies[fmt::format("{}-{}", cameras, name)] = *t;
    }
  }
  const Tally goal_ref = tallies["20-per-frame"];
  const Tally goal = tallies["12-temporal"];
  const double ratio = goal.mpjpe() / goal_ref.mpjpe();
  const bool met = goal.share() >= 0.95 && ratio <= 1.5;
  std::printf("mpjpe: fitted joints vs the true joints over the hand-frames with a fit (converged, filled included); "
              "both mpjpe: over the hand-frames both fitters fitted\n");
  std::printf("goal at 12 cameras (temporal): fitted %.1f %% (>= 95 %%), MPJPE %.2f mm = %.2fx the 20-camera "
              "per-frame %.2f mm (<= 1.5x): %s\n",
              100.0 * goal.share(), goal.mpjpe(), ratio, goal_ref.mpjpe(), met ? "met" : "NOT met");
  const double load_end = LoadAverage();
  std::printf("load average %.2f at the start, %.2f at the end; %d hardware threads\n", load_start, load_end,
              static_cast<int>(std::thread::hardware_concurrency()));
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << nlohmann::json{{"frames", frames}, {"seeds", seeds}, {"window", window}, {"rows", rows},
                          {"goal_met", met}, {"ratio_12_temporal_to_20_per_frame", ratio},
                          {"load_average", {load_start, load_end}}}
               .dump(1)
        << "\n";
  }
  return 0;
}
