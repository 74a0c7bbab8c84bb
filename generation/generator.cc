#include "generation/generator.h"

#include <chrono>
#include <cmath>

#include "core/error.h"
#include "generation/limits.h"
#include "generation/model.h"

namespace handrig {

std::string TaskName(GenerationTask task) {
  switch (task) {
    case GenerationTask::kUnconstrained:
      return "unconstrained";
    case GenerationTask::kInbetween:
      return "inbetween";
    case GenerationTask::kTrajectory:
      return "trajectory";
  }
  ThrowBug("unknown task");
}

GenerationTask ParseTask(const std::string& name) {
  if (name == "unconstrained") return GenerationTask::kUnconstrained;
  if (name == "inbetween") return GenerationTask::kInbetween;
  if (name == "trajectory") return GenerationTask::kTrajectory;
  ThrowInput("--task: '{}' is not unconstrained, inbetween or trajectory", name);
}

void SampleOptions::Check() const {
  if (count < 1) ThrowInput("--count: {} must be at least 1", count);
  if (frames < 0) ThrowInput("--frames: {} must not be negative", frames);
  if (sampler != "ddim" && sampler != "ddpm") ThrowInput("--sampler: '{}' is not ddim or ddpm", sampler);
  if (steps < 1) ThrowInput("--steps: {} must be at least 1", steps);
  if (batch < 1) ThrowInput("--batch: {} must be at least 1", batch);
}

struct Generator::Impl {
  std::filesystem::path path;
  LoadedCheckpoint ckpt;
  torch::Device device{torch::kCPU};
  GeneratorInfo info;
  HandModels models;
  std::unique_ptr<CosineSchedule> schedule;
};

Generator::Generator(const std::filesystem::path& checkpoint, const std::string& device)
    : impl_(std::make_unique<Impl>()) {
  impl_->device = ParseDevice(device);
  impl_->path = checkpoint;
  impl_->ckpt = LoadCheckpoint(checkpoint, impl_->device);
  impl_->ckpt.model->eval();
  const CheckpointMeta& m = impl_->ckpt.meta;
  GeneratorInfo& i = impl_->info;
  i.name = m.name;
  i.representation = m.representation;
  i.window = m.window;
  i.features = m.denoiser.features;
  for (const auto& p : impl_->ckpt.model->parameters()) i.parameters += p.numel();
  i.train_step = m.step;
  i.diffusion_steps = m.diffusion_steps;
  i.options_json = m.train_options.dump();
  i.metrics_json = m.metrics.dump();
  impl_->models = StandinHandModels();
  impl_->schedule = std::make_unique<CosineSchedule>(m.diffusion_steps);
}

Generator::~Generator() = default;
Generator::Generator(Generator&&) noexcept = default;
Generator& Generator::operator=(Generator&&) noexcept = default;

const GeneratorInfo& Generator::info() const { return impl_->info; }
const HandModels& Generator::models() const { return impl_->models; }

SampleMemory Generator::SampleBytes(int frames) const {
  const DenoiserOptions& d = impl_->ckpt.meta.denoiser;
  const double F = frames, L = F + 1;
  SampleMemory m;
  // Kept per sample: the de-normalised features, the joints (twice: the decoded clip and the result) and
  // both hands' parameters of every frame (51 floats, 10 betas, the vector's own bytes).
  m.per_result = F * (4.0 * d.features + 2 * 4.0 * kFrameJoints * 3 + 2 * (4.0 * 61 + 64));
  // One denoising step (no gradients): x_t, x̂0, noise and the imputation, and the largest layer's temporaries
  // (the attention's scores and softmax, the feed-forward, the projections).
  m.per_batch_sample = 4.0 * F * (6.0 * d.features + 3.0 * d.heads * L + 2.0 * d.ff + 12.0 * d.d_model);
  return m;
}

SampleResult Generator::Sample(const SampleOptions& options, const TwoHandMotionClip* condition) const {
  options.Check();
  const GeneratorInfo& info = impl_->info;
  const Representation rep = info.representation;
  const int D = info.features;
  const bool conditioned = options.task != GenerationTask::kUnconstrained;
  if (conditioned && condition == nullptr) {
    ThrowInput("--task {} needs a conditioning sequence (--sequence)", TaskName(options.task));
  }
  if (options.task == GenerationTask::kTrajectory && rep != Representation::kLocal) {
    ThrowInput("--task trajectory needs a model of the local representation; {} uses the {} one", info.name,
               RepresentationName(rep));
  }
  if (options.sampler == "ddim" && options.steps > info.diffusion_steps) {
    ThrowInput("--steps: {} exceeds the model's {} diffusion steps", options.steps, info.diffusion_steps);
  }
  int F = options.frames > 0 ? options.frames : info.window;
  TwoHandMotionClip clip;
  WindowAlignment alignment;
  Imputation imputation;
  if (conditioned) {
    if (options.frames == 0 || F > condition->frames) F = std::min(F, condition->frames);
    if (options.task == GenerationTask::kInbetween && F <= 2 * kInbetweenKeyFrames) {
      ThrowInput("--task inbetween: the conditioning sequence gives {} frames; in-betweening needs more than {}", F,
                 2 * kInbetweenKeyFrames);
    }
    if (F < 2) ThrowInput("the conditioning sequence gives {} frame; at least 2 are needed", F);
    clip.frames = F;
    clip.joints.assign(condition->joints.begin(),
                       condition->joints.begin() + static_cast<size_t>(F) * kFrameJoints * 3);
    clip.hands.assign(condition->hands.begin(), condition->hands.begin() + F);
    alignment = ComputeAlignment(clip, impl_->models);
    const std::vector<float> feat = EncodeMotion(rep, ApplyAlignment(clip, alignment, impl_->models));
    auto values =
        torch::from_blob(const_cast<float*>(feat.data()), {1, F, D}, torch::kFloat32).clone().to(impl_->device);
    imputation.values = (values - impl_->ckpt.mean) / impl_->ckpt.stdev;
    auto mask = torch::zeros({1, F, D}, torch::kFloat32);
    if (options.task == GenerationTask::kInbetween) {
      mask.slice(1, 0, kInbetweenKeyFrames).fill_(1.0);
      mask.slice(1, F - kInbetweenKeyFrames, F).fill_(1.0);
    } else {
      for (int c : TrajectoryChannels()) mask.select(2, c).fill_(1.0);
    }
    imputation.mask = mask.to(impl_->device);
  }
  if (F > impl_->ckpt.meta.denoiser.max_frames) {
    ThrowInput("--frames: {} exceeds the model's longest sequence ({})", F, impl_->ckpt.meta.denoiser.max_frames);
  }

  {
    const SampleMemory m = SampleBytes(F);
    const int batch = std::min(options.batch, options.count);
    CheckMemory("--batch", batch, fmt::format("samples of {} frames denoised together", F), m.per_batch_sample, 0,
                "one denoising step's activations, estimated from the model's size");
    CheckMemory("--count", options.count, fmt::format("samples of {} frames", F), m.per_result,
                batch * m.per_batch_sample, "the motion kept until it is written, and one batch being denoised");
  }

  SampleResult result;
  at::Generator gen = at::detail::createCPUGenerator(options.seed);
  std::vector<torch::Tensor> parts;
  const auto start = std::chrono::steady_clock::now();
  for (int done = 0; done < options.count; done += options.batch) {
    const int64_t b = std::min(options.batch, options.count - done);
    const Imputation* imp = conditioned ? &imputation : nullptr;
    torch::Tensor x0 = options.sampler == "ddpm"
                           ? SampleDdpm(impl_->ckpt.model, *impl_->schedule, {b, F, D}, gen, imp)
                           : SampleDdim(impl_->ckpt.model, *impl_->schedule, options.steps, {b, F, D}, gen, imp);
    parts.push_back((x0 * impl_->ckpt.stdev + impl_->ckpt.mean).cpu().contiguous());
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const torch::Tensor features = torch::cat(parts, 0);
  if (const int64_t bad = NonFiniteCount(features); bad > 0) {
    ThrowInput(
        "{}: sampling gave {} NaN or infinite values of {}: the model does not give numbers (its weights are "
        "finite, but a diverged training run leaves such a model); nothing was stored",
        impl_->path.string(), bad, features.numel());
  }
  result.joints = torch::empty({options.count, F, kFrameJoints, 3}, torch::kFloat32);
  for (int s = 0; s < options.count; ++s) {
    TwoHandMotionClip out = DecodeMotion(rep, features[s].data_ptr<float>(), F, impl_->models);
    if (conditioned) out = UndoAlignment(out, alignment, impl_->models);
    if (options.task == GenerationTask::kInbetween) {
      // The key frames equal the source's up to float rounding after the imputation; give them verbatim.
      for (int f = 0; f < F; ++f) {
        if (f >= kInbetweenKeyFrames && f < F - kInbetweenKeyFrames) continue;
        std::copy(clip.joint(f, 0), clip.joint(f, 0) + kFrameJoints * 3, out.joint(f, 0));
        out.hands[f] = clip.hands[f];
      }
    }
    std::copy(out.joints.begin(), out.joints.end(), result.joints[s].data_ptr<float>());
    result.hands.push_back(std::move(out.hands));
  }
  // Decoding finite features can still overflow (a pose from huge quaternions, betas from a singular fit).
  int64_t bad = NonFiniteCount(result.joints);
  for (const auto& sample : result.hands) {
    for (const auto& frame : sample) {
      for (const HandParams& p : frame) {
        auto count = [&](const auto& values) {
          for (const float v : values) bad += std::isfinite(v) ? 0 : 1;
        };
        count(p.global_orient), count(p.hand_pose), count(p.translation), count(p.betas);
      }
    }
  }
  if (bad > 0) {
    ThrowInput(
        "{}: sampling gave {} NaN or infinite joint or hand-parameter values: the model does not give "
        "usable motion; nothing was stored",
        impl_->path.string(), bad);
  }
  return result;
}

std::filesystem::path ShippedGeneratorPath(GenerationTask task) {
  const char* file = task == GenerationTask::kTrajectory ? "handdiffuse_local.pt" : "handdiffuse_global.pt";
#ifdef HANDRIG_SOURCE_DIR
  return std::filesystem::path(HANDRIG_SOURCE_DIR) / "data-samples/models" / file;
#else
  return std::filesystem::path("data-samples/models") / file;
#endif
}

}  // namespace handrig
