#include "generation/train.h"

#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <thread>

#include "core/error.h"
#include "core/paths.h"
#include "generation/limits.h"
#include "generation/model.h"

namespace handrig {
namespace {

std::atomic<bool> g_stop{false};
void OnSignal(int) { g_stop = true; }

// Ctrl-C and SIGTERM set g_stop for as long as a training run lasts (from its first line, so a signal while
// the windows load is not lost either); the previous handlers come back however the run ends.
class StopSignals {
 public:
  StopSignals() : old_int_(std::signal(SIGINT, OnSignal)), old_term_(std::signal(SIGTERM, OnSignal)) { g_stop = false; }
  ~StopSignals() {
    std::signal(SIGINT, old_int_);
    std::signal(SIGTERM, old_term_);
  }
  StopSignals(const StopSignals&) = delete;
  StopSignals& operator=(const StopSignals&) = delete;

 private:
  void (*old_int_)(int);
  void (*old_term_)(int);
};

// Options that must be equal for a resumed run to be the same run.
const char* const kRunIdentity[] = {"data",    "representation",  "d_model", "layers", "heads", "ff",
                                    "dropout", "diffusion_steps", "losses",  "batch",  "lr",    "weight_decay",
                                    "seed"};

std::string Duration(double s) {
  if (!(s >= 0) || s > 1e7) return "?";
  const int64_t t = static_cast<int64_t>(s + 0.5);
  if (t >= 3600) return fmt::format("{}h{:02}m", t / 3600, (t / 60) % 60);
  return fmt::format("{}m{:02}s", t / 60, t % 60);
}

// What a run stopped by a non-finite number leaves behind.
std::string Kept(const std::filesystem::path& out, int64_t saved_step) {
  if (saved_step >= 0) {
    return fmt::format("Nothing was written after step {}: {} and its .resume file hold that step's weights.",
                       saved_step, out.string());
  }
  return fmt::format("Nothing was written: {} is as it was before this run.", out.string());
}

LossOptions LossesOf(const TrainOptions& o) {
  LossOptions l;
  l.x0 = o.loss_x0;
  l.velocity = o.loss_velocity;
  l.interaction = o.loss_interaction;
  l.shape = o.loss_shape;
  l.w_x0 = o.w_x0;
  l.w_velocity = o.w_velocity;
  l.w_interaction = o.w_interaction;
  l.w_shape = o.w_shape;
  l.K = o.contact_k;
  l.tau = o.contact_tau;
  return l;
}

}  // namespace

void TrainOptions::Check() const {
  data.Check();
  ParseRepresentation(representation);
  CheckName(name, "--name");
  if (out.empty()) ThrowInput("--out: the checkpoint path is required");
  DenoiserOptions d;
  d.features = FeatureCount(ParseRepresentation(representation));
  d.d_model = d_model, d.layers = layers, d.heads = heads, d.ff = ff, d.dropout = dropout;
  d.max_frames = std::max(1000, data.frames);
  d.Check();
  if (diffusion_steps < kMinDiffusionSteps || diffusion_steps > kMaxDiffusionSteps) {
    ThrowInput("--diffusion-steps: {} is outside {}..{}", diffusion_steps, kMinDiffusionSteps, kMaxDiffusionSteps);
  }
  LossesOf(*this).Check();
  if (batch < 1) ThrowInput("--batch: {} must be at least 1", batch);
  // Finite and positive; no upper bound: a run that diverges stops at the step whose loss is not finite.
  if (!(lr > 0) || !std::isfinite(lr)) ThrowInput("--lr: {} must be a finite positive number", lr);
  if (!(weight_decay >= 0) || !std::isfinite(weight_decay)) {
    ThrowInput("--weight-decay: {} must be a finite number >= 0", weight_decay);
  }
  if (steps < 1) ThrowInput("--steps: {} must be at least 1", steps);
  if (!(minutes >= 0) || !std::isfinite(minutes)) ThrowInput("--minutes: {} must be a finite number >= 0", minutes);
  if (!(checkpoint_minutes >= 0) || !std::isfinite(checkpoint_minutes)) {
    ThrowInput("--checkpoint-minutes: {} must be a finite number >= 0", checkpoint_minutes);
  }
  if (checkpoint_steps < 0) ThrowInput("--checkpoint-steps: {} must not be negative", checkpoint_steps);
  if (!(progress_seconds >= 0) || !std::isfinite(progress_seconds)) {
    ThrowInput("--progress-seconds: {} must be a finite number >= 0", progress_seconds);
  }
  if (device != "cpu" && device != "cuda") ThrowInput("--device: '{}' is not cpu or cuda", device);
  CheckThreads(threads, "--threads");
  // What one step holds (weights, their gradients and AdamW's two moments; each window's activations kept for
  // the backward pass), against the memory available: before any data is read (TrainStepBytes).
  const TrainMemory m = TrainStepBytes(*this);
  if (const double available = static_cast<double>(AvailableMemoryBytes()); m.fixed > available) {
    ThrowInput(
        "--d-model {} --layers {} --ff {}: a model of {} weights needs about {} to train (weights, gradients, "
        "optimizer state); {} of memory are available",
        d_model, layers, ff, m.weights, HumanBytes(m.fixed), HumanBytes(available));
  }
  CheckMemory("--batch", batch, fmt::format("windows of {} frames", data.frames), m.per_window, m.fixed,
              "the activations one training step keeps, estimated from the model's size");
}

TrainMemory TrainStepBytes(const TrainOptions& o) {
  DenoiserOptions d;
  d.features = FeatureCount(ParseRepresentation(o.representation));
  d.d_model = o.d_model, d.layers = o.layers, d.heads = o.heads, d.ff = o.ff;
  d.max_frames = std::max(1000, o.data.frames);
  TrainMemory m;
  m.weights = d.ParameterCount();
  const double F = o.data.frames, L = F + 1, dm = o.d_model, D = d.features;
  // Floats per frame kept for the backward pass: per encoder layer the attention's inputs, projections,
  // scores and their softmax and dropout (3 x heads x L), the feed-forward's two widths and the norms;
  // the in/out projections and the x0 loss; the joint-space losses (the 25 x 25 contact matrices, about 15
  // of them per frame, and the decoded joints).
  double per_frame = o.layers * (16 * dm + 3 * o.ff + 3.0 * o.heads * L) + 12 * D;
  if (o.loss_velocity || o.loss_interaction || o.loss_shape) per_frame += 15 * 625 + 20 * 126;
  // x2: the backward pass holds a gradient of each saved activation while it runs.
  m.per_window = 2 * 4 * F * per_frame;
  m.fixed = 4.0 * 4 * static_cast<double>(m.weights) + 4.0 * (d.max_frames + 1) * dm;
  return m;
}

nlohmann::json TrainOptions::ToJson() const {
  return {{"data",
           {{"sessions", data.sessions},
            {"sequences", data.sequences},
            {"source", data.source},
            {"window", data.frames},
            {"stride", data.stride}}},
          {"representation", representation},
          {"name", name},
          {"out", out},
          {"d_model", d_model},
          {"layers", layers},
          {"heads", heads},
          {"ff", ff},
          {"dropout", dropout},
          {"diffusion_steps", diffusion_steps},
          {"losses", LossesOf(*this).ToJson()},
          {"batch", batch},
          {"lr", lr},
          {"weight_decay", weight_decay},
          {"steps", steps},
          {"minutes", minutes},
          {"seed", seed},
          {"threads", threads},
          {"device", device},
          {"checkpoint_minutes", checkpoint_minutes},
          {"checkpoint_steps", checkpoint_steps},
          {"fp16", fp16}};
}

TrainSummary Train(Catalog& catalog, const TrainOptions& options) {
  options.Check();
  const StopSignals signals;
  const torch::Device device = ParseDevice(options.device);
  torch::set_num_threads(CheckThreads(options.threads, "--threads"));
  const Representation rep = ParseRepresentation(options.representation);
  const std::filesystem::path out = options.out, resume_path = options.out + ".resume";
  const nlohmann::json options_json = options.ToJson();
  // Before the data is loaded and a step is trained: a checkpoint that cannot be written there fails now.
  ExpectWritableOutputFile(out, "--out");
  ExpectWritableOutputFile(resume_path, "--out (its .resume file)");
  if (!options.resume && std::filesystem::exists(resume_path)) {
    ThrowInput("{}: a training run is stored here; pass --resume to continue it, or remove it to start over",
               resume_path.string());
  }

  // Data: aligned windows, their features and normalisation statistics.
  const HandModels models = StandinHandModels();
  const MotionWindows windows = LoadMotionWindows(catalog, options.data, models);
  const int64_t W = windows.count(), F = options.data.frames, D = FeatureCount(rep);
  std::vector<float> feats, joints;
  feats.reserve(W * F * D);
  for (int64_t w = 0; w < W; ++w) {
    const TwoHandMotionClip clip = windows.Clip(w);
    const TwoHandMotionClip aligned = ApplyAlignment(clip, ComputeAlignment(clip, models), models);
    const std::vector<float> x = EncodeMotion(rep, aligned);
    feats.insert(feats.end(), x.begin(), x.end());
    joints.insert(joints.end(), aligned.joints.begin(), aligned.joints.end());
  }
  auto X = torch::from_blob(feats.data(), {W, F, D}, torch::kFloat32).clone();
  auto J = torch::from_blob(joints.data(), {W, F, kFrameJoints, 3}, torch::kFloat32).clone().to(device);

  CheckpointMeta meta;
  meta.name = options.name;
  meta.representation = rep;
  meta.window = static_cast<int>(F);
  meta.diffusion_steps = options.diffusion_steps;
  meta.denoiser.features = static_cast<int>(D);
  meta.denoiser.d_model = options.d_model;
  meta.denoiser.layers = options.layers;
  meta.denoiser.heads = options.heads;
  meta.denoiser.ff = options.ff;
  meta.denoiser.dropout = options.dropout;
  meta.denoiser.max_frames = std::max<int>(1000, F);
  meta.train_options = options_json;

  torch::manual_seed(options.seed);
  Denoiser model(meta.denoiser);
  torch::Tensor mean, stdev;
  double trained_seconds = 0;
  int64_t step = 0;
  int64_t saved_step = -1;  // the step of the checkpoint on disk from this run (or the resumed one); -1: none
  if (options.resume) {
    if (!std::filesystem::exists(resume_path)) ThrowInput("{}: no training run to resume", resume_path.string());
    LoadedCheckpoint ckpt = LoadCheckpoint(resume_path, device);
    for (const char* key : kRunIdentity) {
      if (ckpt.meta.train_options.value(key, nlohmann::json()) != options_json.at(key)) {
        ThrowInput("{}: --resume with a different '{}' ({} stored, {} given): not the same run", resume_path.string(),
                   key, ckpt.meta.train_options.value(key, nlohmann::json()).dump(), options_json.at(key).dump());
      }
    }
    model = ckpt.model;
    mean = ckpt.mean;
    stdev = ckpt.stdev;
    step = ckpt.meta.step;
    saved_step = step;
    trained_seconds = ckpt.meta.metrics.value("train_seconds", 0.0);
    spdlog::info("resuming {} at step {}", resume_path.string(), step);
  } else {
    const std::vector<int64_t> dims = {0, 1};
    mean = X.mean(dims);
    stdev = X.std(dims, /*unbiased=*/false).clamp_min(1e-3);
  }
  model->to(device);
  mean = mean.to(device);
  stdev = stdev.to(device);
  auto Xn = ((X.to(device) - mean) / stdev).contiguous();
  torch::optim::AdamW optimizer(model->parameters(),
                                torch::optim::AdamWOptions(options.lr).weight_decay(options.weight_decay));
  if (options.resume) LoadOptimizerState(resume_path, &optimizer);
  const CosineSchedule schedule(options.diffusion_steps);
  const LossOptions losses = LossesOf(options);

  int64_t params = 0;
  for (const auto& p : model->parameters()) params += p.numel();
  spdlog::info(
      "training {} ({} representation, {} features): {} windows of {} frames, {} weights, batch {}, "
      "{} threads",
      options.name, RepresentationName(rep), D, W, F, params, options.batch, torch::get_num_threads());

  TrainSummary summary;
  summary.start_step = step;
  using Clock = std::chrono::steady_clock;
  const auto start = Clock::now();
  auto last_ckpt = start, last_progress = start;
  int64_t progress_steps = 0;
  double acc_total = 0, acc_x0 = 0, acc_vel = 0, acc_inter = 0, acc_shape = 0;
  nlohmann::json last_losses = nlohmann::json::object();

  auto save = [&](bool final) {
    const double run_s = std::chrono::duration<double>(Clock::now() - start).count();
    meta.step = step;
    meta.metrics = {{"step", step},
                    {"windows", W},
                    {"weights", params},
                    {"train_seconds", trained_seconds + run_s},
                    {"steps_per_s", run_s > 0 ? (step - summary.start_step) / run_s : 0.0},
                    {"losses", last_losses}};
    SaveCheckpoint(resume_path, meta, model, mean, stdev, /*fp16=*/false, &optimizer);
    SaveCheckpoint(out, meta, model, mean, stdev, options.fp16);
    saved_step = step;
    spdlog::log(final ? spdlog::level::info : spdlog::level::debug, "checkpoint at step {}: {}", step, out.string());
  };

  model->train();
  while (step < options.steps && !g_stop) {
    const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
    if (options.minutes > 0 && elapsed >= options.minutes * 60) break;
    // Everything random in a step comes from a generator seeded by (seed, step): a resumed run draws what
    // the uninterrupted run would have drawn.
    torch::manual_seed(options.seed * 1000003ull + static_cast<uint64_t>(step));
    auto idx = torch::randint(W, {options.batch}, torch::kLong).to(device);
    auto t = torch::randint(options.diffusion_steps, {options.batch}, torch::kLong).to(device);
    auto x0 = Xn.index_select(0, idx);
    auto noise = torch::randn(x0.sizes()).to(device);
    auto xt = schedule.QSample(x0, t, noise);
    auto pred = model->forward(xt, t);
    LossTerms l = ComputeLosses(rep, losses, pred, x0, J.index_select(0, idx), mean, stdev);
    const double total = l.total.item<double>();
    if (!std::isfinite(total)) {
      ThrowInput(
          "training stopped at step {}: the loss is {} (x0 {}, velocity {}, interaction {}, shape {}); the run "
          "diverged (lower --lr?). {}",
          step + 1, total, l.x0, l.velocity, l.interaction, l.shape, Kept(out, saved_step));
    }
    optimizer.zero_grad();
    l.total.backward();
    optimizer.step();
    ++step;
    if (const auto bad = FirstNonFiniteParameter(*model)) {
      ThrowInput(
          "training stopped at step {}: the loss was {} but the step left weight '{}' with {} NaN or infinite "
          "values; the run diverged (lower --lr?). {}",
          step, total, bad->name, bad->count, Kept(out, saved_step));
    }
    ++progress_steps;
    acc_total += total;
    acc_x0 += l.x0, acc_vel += l.velocity, acc_inter += l.interaction, acc_shape += l.shape;

    const auto now = Clock::now();
    const double since = std::chrono::duration<double>(now - last_progress).count();
    if (since >= options.progress_seconds || step == options.steps) {
      const double n = static_cast<double>(progress_steps);
      last_losses = {{"total", acc_total / n},
                     {"x0", acc_x0 / n},
                     {"velocity", acc_vel / n},
                     {"interaction", acc_inter / n},
                     {"shape", acc_shape / n}};
      summary.last_loss = acc_total / n;
      const double rate = n / std::max(since, 1e-9);
      double left = (options.steps - step) / rate;
      if (options.minutes > 0) {
        left = std::min(left, options.minutes * 60 - std::chrono::duration<double>(now - start).count());
      }
      spdlog::info(
          "step {}/{}  loss {:.4f} (x0 {:.4f}, velocity {:.4f}, interaction {:.5f}, shape {:.4f})  "
          "{:.2f} steps/s  left {}",
          step, options.steps, acc_total / n, acc_x0 / n, acc_vel / n, acc_inter / n, acc_shape / n, rate,
          Duration(left));
      last_progress = now;
      progress_steps = 0;
      acc_total = acc_x0 = acc_vel = acc_inter = acc_shape = 0;
    }
    const bool by_steps = options.checkpoint_steps > 0 && step % options.checkpoint_steps == 0;
    const bool by_time = options.checkpoint_minutes > 0 &&
                         std::chrono::duration<double>(now - last_ckpt).count() >= options.checkpoint_minutes * 60;
    if (by_steps || by_time) {
      save(false);
      last_ckpt = Clock::now();
    }
  }
  summary.interrupted = g_stop;
  if (progress_steps > 0) {
    const double n = static_cast<double>(progress_steps);
    last_losses = {{"total", acc_total / n},
                   {"x0", acc_x0 / n},
                   {"velocity", acc_vel / n},
                   {"interaction", acc_inter / n},
                   {"shape", acc_shape / n}};
    summary.last_loss = acc_total / n;
  }
  save(true);
  summary.last_losses = last_losses;
  summary.end_step = step;
  summary.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  summary.steps_per_s = summary.seconds > 0 ? (step - summary.start_step) / summary.seconds : 0;

  ModelInfo row;
  row.name = options.name;
  row.kind = "generator";
  row.path = std::filesystem::absolute(out).string();
  row.options_json = options_json.dump();
  row.metrics_json = meta.metrics.dump();
  summary.model_id = catalog.AddModel(row).value;
  if (summary.interrupted) spdlog::warn("interrupted at step {}; continue with --resume", step);
  return summary;
}

}  // namespace handrig
