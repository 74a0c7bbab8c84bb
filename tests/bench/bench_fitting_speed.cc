// Fitting speed: per hand-frame fit time, warm-started from the previous frame, one core, compressed
// model vs the full-mesh reference and their ratio, through the default LM solver and through ceres::Solve.
// Each row is the best (lowest CPU time) of --repeats runs, the rows interleaved, so that a loaded machine
// disturbs the ratio less. Usage: bench_fitting_speed [--frames N] [--mesh-frames N] [--repeats N] [--json PATH]
#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <random>
#include <string>

#include <nlohmann/json.hpp>

#include "core/hand_model_standin.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "tests/fitting/synthetic_hands.h"

using namespace handrig;

namespace {

double ThreadCpuSeconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

struct Timing {
  double ms_per_frame = 0;      // wall clock
  double cpu_ms_per_frame = 0;  // this thread's CPU time: less disturbed by a loaded machine
  double iterations = 0;
  double mpjpe_mm = 0;
  int converged = 0;
  int frames = 0;
};

Timing Run(const HandEvaluator& eval, const HandModel& model, const std::vector<double>& betas, int frames,
           bool warm, const std::string& solver) {
  std::mt19937 rng(42);
  std::vector<test::TruthFrame> truth;
  std::vector<HandObservation> obs;
  for (int f = 0; f < frames; ++f) {
    truth.push_back(test::MakeTruth(model, betas, f / 30.0 * 2.0, 0.4));
    obs.push_back(test::Observe(truth.back(), 0.002, 0.0, rng));
  }
  FitOptions options;
  options.threads = 1;
  options.solver = solver;
  // Prime the first frame (cold) outside the timing so the warm runs all start from a previous fit.
  HandFrameFit previous = FitFrame(eval, betas, obs[0], nullptr, options);
  Timing t;
  t.frames = frames;
  const auto start = std::chrono::steady_clock::now();
  const double cpu_start = ThreadCpuSeconds();
  for (int f = 0; f < frames; ++f) {
    HandFrameFit fit = FitFrame(eval, betas, obs[f], warm ? &previous : nullptr, options);
    t.iterations += fit.iterations;
    t.converged += fit.converged;
    t.mpjpe_mm += test::Mpjpe(fit.joints, truth[f].joints) * 1000.0;
    if (fit.converged) previous = std::move(fit);
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  t.ms_per_frame = s * 1000.0 / frames;
  t.cpu_ms_per_frame = (ThreadCpuSeconds() - cpu_start) * 1000.0 / frames;
  t.iterations /= frames;
  t.mpjpe_mm /= frames;
  return t;
}

}  // namespace

int main(int argc, char** argv) {
  int frames = 600;
  int mesh_frames = 40;
  int repeats = 3;
  std::string json_path;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--frames") && i + 1 < argc) frames = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--mesh-frames") && i + 1 < argc) mesh_frames = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--repeats") && i + 1 < argc) repeats = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--json") && i + 1 < argc) json_path = argv[++i];
  }
  const HandModel model = MakeStandinModel(Hand::kRight);
  const CompressedEvaluator compressed(model);
  const MeshEvaluator mesh(MakeStandinMesh(Hand::kRight));
  const std::vector<double> betas = {0.8, -0.5, 0.3, 0.2, -0.4, 0.1, 0.6, -0.2, 0.3, 0.0};
  // Every row through the same solver as its partner: the ratio measures the model evaluation only.
  Timing c_warm, c_cold, m_warm, cc_warm, cc_cold, mc_warm, t_warm;
  auto best = [](Timing* kept, const Timing& t) {
    if (kept->frames == 0 || t.cpu_ms_per_frame < kept->cpu_ms_per_frame) *kept = t;
  };
  for (int r = 0; r < repeats; ++r) {
    best(&c_warm, Run(compressed, model, betas, frames, true, "lm"));
    best(&c_cold, Run(compressed, model, betas, frames / 4, false, "lm"));
    best(&m_warm, Run(mesh, model, betas, mesh_frames, true, "lm"));
    best(&cc_warm, Run(compressed, model, betas, frames, true, "ceres"));
    best(&cc_cold, Run(compressed, model, betas, frames / 4, false, "ceres"));
    best(&mc_warm, Run(mesh, model, betas, mesh_frames, true, "ceres"));
    best(&t_warm, Run(compressed, model, betas, frames, true, "tiny"));
  }
  const double ratio = m_warm.cpu_ms_per_frame / c_warm.cpu_ms_per_frame;
  const double ratio_ceres = mc_warm.cpu_ms_per_frame / cc_warm.cpu_ms_per_frame;
  std::printf("fitting speed (one core, 2 mm noise, 21 joints, beta fixed, stand-in model; best of %d)\n", repeats);
  std::printf("%-34s %8s %10s %10s %8s %10s %9s\n", "fitter", "frames", "cpu ms/hf", "wall ms/hf", "iters", "converged",
              "mpjpe mm");
  auto row = [](const char* name, const Timing& t) {
    std::printf("%-34s %8d %10.4f %10.4f %8.1f %10d %9.2f\n", name, t.frames, t.cpu_ms_per_frame, t.ms_per_frame,
                t.iterations, t.converged, t.mpjpe_mm);
  };
  row("compressed, warm start, lm", c_warm);
  row("compressed, cold start, lm", c_cold);
  row("full mesh, warm start, lm", m_warm);
  row("compressed, warm start, ceres", cc_warm);
  row("compressed, cold start, ceres", cc_cold);
  row("full mesh, warm start, ceres", mc_warm);
  row("compressed, warm start, tiny", t_warm);
  std::printf("ratio full mesh / compressed (warm, cpu time): lm %.1fx, ceres %.1fx; goals: <= 0.5 ms/hand-frame, "
              ">= 20x\n", ratio, ratio_ceres);
  std::printf("lm vs ceres::Solve (compressed, warm, cpu time): %.1fx faster\n",
              cc_warm.cpu_ms_per_frame / c_warm.cpu_ms_per_frame);
  std::printf("500,000 hand-frames on one core: %.1f min (compressed, warm, lm, cpu time)\n",
              c_warm.cpu_ms_per_frame * 5e5 / 60000.0);
  if (!json_path.empty()) {
    auto to_json = [](const Timing& t) {
      return nlohmann::json{{"frames", t.frames},          {"ms_per_hand_frame", t.ms_per_frame},
                            {"cpu_ms_per_hand_frame", t.cpu_ms_per_frame}, {"iterations", t.iterations},
                            {"converged", t.converged},    {"mpjpe_mm", t.mpjpe_mm}};
    };
    const nlohmann::json j = {{"benchmark", "fitting_speed"},
                              {"solver", "lm"},
                              {"repeats", repeats},
                              {"compressed_warm", to_json(c_warm)},
                              {"compressed_cold", to_json(c_cold)},
                              {"mesh_warm", to_json(m_warm)},
                              {"compressed_warm_ceres", to_json(cc_warm)},
                              {"compressed_cold_ceres", to_json(cc_cold)},
                              {"mesh_warm_ceres", to_json(mc_warm)},
                              {"compressed_warm_tinysolver", to_json(t_warm)},
                              {"ratio", ratio},
                              {"ratio_ceres", ratio_ceres}};
    std::ofstream(json_path) << j.dump(2) << "\n";
  }
  return 0;
}
