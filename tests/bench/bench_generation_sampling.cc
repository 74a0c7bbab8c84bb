// Generator speed: training steps/s, and sampling one 120-frame two-hand sequence with DDPM-1000 and
// DDIM-50, and a batch of 64 with DDIM-50. Uses the shipped model (or --model); timings do not depend on
// the weights, so a fresh model of the default size stands in when none is given or shipped.
// Training is timed with the model's size at batch 32 x 120 frames, and at --train-batch x --train-frames
// (default 32 x 60, the shipped models' runs) for both representations, split into forward, losses,
// backward and optimizer, and with the hand losses off.
// Usage: bench_generation_sampling [--model PATH] [--threads N] [--repeats N] [--train-steps N]
//        [--train-batch N] [--train-frames N] [--skip-ddpm] [--json PATH]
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
  int train_batch = 32, train_frames = 60;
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
    else if (a == "--train-batch")
      train_batch = std::stoi(next());
    else if (a == "--train-frames")
      train_frames = std::stoi(next());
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

  // Training steps/s with every loss on (random features stand in for data), and where a step's time goes:
  // forward, the losses, backward and the optimizer timed apart, and the step with each hand loss off.
  auto time_training = [&](Representation r, const DenoiserOptions& dopt, int B, int frames, const LossOptions& losses,
                           nlohmann::json* phases) {
    torch::manual_seed(1);
    DenoiserOptions o = dopt;
    o.features = FeatureCount(r);
    Denoiser model(o);
    torch::optim::AdamW opt(model->parameters(), torch::optim::AdamWOptions(1e-4));
    const int64_t Dr = o.features;
    auto mean = torch::zeros({Dr}), stdev = torch::full({Dr}, 0.01);
    auto x0 = torch::randn({B, frames, Dr});
    auto gt_joints = JointsOfFeatures(r, x0 * stdev + mean).detach();
    model->train();
    double best = 1e9, t_fwd = 0, t_loss = 0, t_bwd = 0, t_opt = 0;
    for (int rep_i = 0; rep_i < 2; ++rep_i) {
      double fwd = 0, lo = 0, bwd = 0, op = 0;
      const double t0 = Now();
      for (int s = 0; s < train_steps; ++s) {
        auto t = torch::randint(schedule.T, {B}, torch::kLong);
        auto xt = schedule.QSample(x0, t, torch::randn_like(x0));
        const double a = Now();
        auto pred = model->forward(xt, t);
        const double b = Now();
        auto l = ComputeLosses(r, losses, pred, x0, gt_joints, mean, stdev);
        const double c = Now();
        opt.zero_grad();
        l.total.backward();
        const double d2 = Now();
        opt.step();
        const double e = Now();
        fwd += b - a, lo += c - b, bwd += d2 - c, op += e - d2;
      }
      const double per = (Now() - t0) / train_steps;
      if (per < best) {
        best = per;
        t_fwd = fwd / train_steps, t_loss = lo / train_steps, t_bwd = bwd / train_steps, t_opt = op / train_steps;
      }
    }
    if (phases != nullptr) {
      *phases = {{"forward_ms", 1e3 * t_fwd},
                 {"losses_ms", 1e3 * t_loss},
                 {"backward_ms", 1e3 * t_bwd},
                 {"optimizer_ms", 1e3 * t_opt}};
    }
    return 1.0 / best;
  };
  {
    LossOptions all;
    nlohmann::json phases;
    out["train_batch"] = 32;
    out["train_steps_per_s"] = time_training(rep, d, 32, F, all, nullptr);
    // The shipped models' training configuration, both representations.
    for (Representation r : {Representation::kGlobal, Representation::kLocal}) {
      const std::string key = "train_" + RepresentationName(r);
      nlohmann::json row;
      row["steps_per_s"] = time_training(r, d, train_batch, train_frames, all, &phases);
      row["phases"] = phases;
      LossOptions x0_only = all;
      x0_only.velocity = x0_only.interaction = x0_only.shape = false;
      row["x0_only_steps_per_s"] = time_training(r, d, train_batch, train_frames, x0_only, nullptr);
      LossOptions no_inter = all;
      no_inter.interaction = false;
      row["no_interaction_steps_per_s"] = time_training(r, d, train_batch, train_frames, no_inter, nullptr);
      out[key] = row;
    }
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
  for (Representation r : {Representation::kGlobal, Representation::kLocal}) {
    const auto& row = out["train_" + RepresentationName(r)];
    const auto& ph = row["phases"];
    std::printf(
        "| training, %s representation, batch %d x %d frames, all losses | %.2f steps/s (forward %.0f ms, losses %.0f "
        "ms, backward %.0f ms, optimizer %.0f ms) |\n",
        RepresentationName(r).c_str(), train_batch, train_frames, row["steps_per_s"].get<double>(),
        ph["forward_ms"].get<double>(), ph["losses_ms"].get<double>(), ph["backward_ms"].get<double>(),
        ph["optimizer_ms"].get<double>());
    std::printf(
        "| training, %s representation, batch %d x %d frames, x0 loss only / without Interaction Loss | %.2f / "
        "%.2f steps/s |\n",
        RepresentationName(r).c_str(), train_batch, train_frames, row["x0_only_steps_per_s"].get<double>(),
        row["no_interaction_steps_per_s"].get<double>());
  }
  if (!skip_ddpm) std::printf("| DDPM-%d, 1 x 120 frames | %.2f s |\n", schedule.T, out["ddpm1000_1_s"].get<double>());
  std::printf("| DDIM-50, 1 x 120 frames (best of %d) | %.3f s |\n", repeats, out["ddim50_1_s"].get<double>());
  std::printf("| DDIM-50, 64 x 120 frames | %.2f s (%.3f s per sequence) |\n", out["ddim50_64_s"].get<double>(),
              out["ddim50_64_s"].get<double>() / 64);
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return 0;
}
