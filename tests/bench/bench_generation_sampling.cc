// Generator speed: training steps/s, and sampling one 120-frame two-hand sequence with DDPM-1000 and
// DDIM-50, and a batch of 64 with DDIM-50. Uses the shipped model (or --model); timings do not depend on
// the weights, so a fresh model of the default size stands in when none is given or shipped.
// Usage: bench_generation_sampling [--model PATH] [--threads N] [--repeats N] [--train-steps N]
//        [--skip-ddpm] [--json PATH]
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "generation/generator.h"
#include "generation/model.h"

using namespace handrig;

namespace {

double Now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

}  // namespace

int main(int argc, char** argv) {
  std::string model_path, json_path;
  int threads = static_cast<int>(std::thread::hardware_concurrency()), repeats = 3, train_steps = 10;
  bool skip_ddpm = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string { return i + 1 < argc ? argv[++i] : ""; };
    if (a == "--model")
      model_path = next();
    else if (a == "--threads")
      threads = std::stoi(next());
    else if (a == "--repeats")
      repeats = std::stoi(next());
    else if (a == "--train-steps")
      train_steps = std::stoi(next());
    else if (a == "--skip-ddpm")
      skip_ddpm = true;
    else if (a == "--json")
      json_path = next();
    else {
      std::fprintf(stderr, "unknown argument %s\n", a.c_str());
      return 1;
    }
  }
  torch::set_num_threads(threads);
  if (model_path.empty() && std::filesystem::exists(ShippedGeneratorPath()))
    model_path = ShippedGeneratorPath().string();

  LoadedCheckpoint ckpt;
  if (!model_path.empty()) {
    ckpt = LoadCheckpoint(model_path, torch::kCPU);
  } else {
    ckpt.meta.denoiser.features = kGlobalFeatures;
    ckpt.model = Denoiser(ckpt.meta.denoiser);
    ckpt.mean = torch::zeros({kGlobalFeatures});
    ckpt.stdev = torch::ones({kGlobalFeatures});
  }
  const DenoiserOptions& d = ckpt.meta.denoiser;
  const Representation rep = ckpt.meta.representation;
  const int D = d.features, F = 120;
  int64_t weights = 0;
  for (const auto& p : ckpt.model->parameters()) weights += p.numel();
  const CosineSchedule schedule(ckpt.meta.diffusion_steps);
  nlohmann::json out = {{"model", model_path.empty() ? "fresh (default size)" : model_path},
                        {"representation", RepresentationName(rep)},
                        {"d_model", d.d_model},
                        {"layers", d.layers},
                        {"heads", d.heads},
                        {"ff", d.ff},
                        {"weights", weights},
                        {"threads", threads},
                        {"frames", F}};

  // Training steps/s: batch 32 of 120-frame windows, every loss on (random features stand in for data).
  {
    Denoiser model(d);
    torch::optim::AdamW opt(model->parameters(), torch::optim::AdamWOptions(1e-4));
    LossOptions losses;
    const int B = 32;
    auto x0 = torch::randn({B, F, D});
    auto gt_joints = JointsOfFeatures(rep, x0 * 0.01);
    auto mean = torch::zeros({D}), stdev = torch::full({D}, 0.01);
    model->train();
    double best = 1e9;
    for (int r = 0; r < 2; ++r) {
      const double t0 = Now();
      for (int s = 0; s < train_steps; ++s) {
        auto t = torch::randint(schedule.T, {B}, torch::kLong);
        auto xt = schedule.QSample(x0, t, torch::randn_like(x0));
        auto l = ComputeLosses(rep, losses, model->forward(xt, t), x0, gt_joints, mean, stdev);
        opt.zero_grad();
        l.total.backward();
        opt.step();
      }
      best = std::min(best, (Now() - t0) / train_steps);
    }
    out["train_batch"] = B;
    out["train_steps_per_s"] = 1.0 / best;
  }

  ckpt.model->eval();
  auto time_sampling = [&](const std::string& sampler, int steps, int count, int reps) {
    double best = 1e9;
    for (int r = 0; r < reps; ++r) {
      at::Generator gen = at::detail::createCPUGenerator(1 + r);
      const double t0 = Now();
      if (sampler == "ddpm") {
        SampleDdpm(ckpt.model, schedule, {count, F, D}, gen, nullptr);
      } else {
        SampleDdim(ckpt.model, schedule, steps, {count, F, D}, gen, nullptr);
      }
      best = std::min(best, Now() - t0);
    }
    return best;
  };
  out["ddim50_1_s"] = time_sampling("ddim", 50, 1, repeats);
  out["ddim50_64_s"] = time_sampling("ddim", 50, 64, 1);
  if (!skip_ddpm) out["ddpm1000_1_s"] = time_sampling("ddpm", schedule.T, 1, 1);

  std::printf("generator: %s, %s representation, d %d, %d layers, %d heads, ff %d, %lld weights, %d threads\n",
              out["model"].get<std::string>().c_str(), RepresentationName(rep).c_str(), d.d_model, d.layers, d.heads,
              d.ff, static_cast<long long>(weights), threads);
  std::printf("| what | figure |\n|---|---|\n");
  std::printf("| training, batch 32 x 120 frames, all losses | %.2f steps/s |\n",
              out["train_steps_per_s"].get<double>());
  if (!skip_ddpm) std::printf("| DDPM-%d, 1 x 120 frames | %.2f s |\n", schedule.T, out["ddpm1000_1_s"].get<double>());
  std::printf("| DDIM-50, 1 x 120 frames (best of %d) | %.3f s |\n", repeats, out["ddim50_1_s"].get<double>());
  std::printf("| DDIM-50, 64 x 120 frames | %.2f s (%.3f s per sequence) |\n", out["ddim50_64_s"].get<double>(),
              out["ddim50_64_s"].get<double>() / 64);
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return 0;
}
