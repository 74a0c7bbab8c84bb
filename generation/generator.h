// The trained generator: a checkpoint loaded for sampling the three tasks (unconstrained generation,
// in-betweening from the first and last 5 frames, trajectory control from both wrists' root velocities).
#pragma once

#include <ATen/core/Tensor.h>

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "generation/representation.h"

namespace handrig {

enum class GenerationTask : int { kUnconstrained = 0, kInbetween = 1, kTrajectory = 2 };
std::string TaskName(GenerationTask task);          // "unconstrained", "inbetween", "trajectory"
GenerationTask ParseTask(const std::string& name);  // InputError otherwise

inline constexpr int kInbetweenKeyFrames = 5;  // given frames at each end

struct SampleOptions {
  GenerationTask task = GenerationTask::kUnconstrained;
  int count = 1;   // samples S
  int frames = 0;  // F; 0 = the model's window (or the conditioning clip's length when shorter)
  uint64_t seed = 1;
  std::string sampler = "ddim";  // "ddim" (respaced, η = 0) | "ddpm" (every step, fixed-small variance)
  int steps = 50;                // DDIM steps (DDPM always uses the model's T)
  int batch = 64;                // samples denoised together
  void Check() const;            // InputError naming the field
};

// Sampled motion. Joints in metres: for unconstrained samples in the aligned frame (left wrist of the first
// frame at the origin), for conditioned samples in the conditioning clip's world frame.
struct SampleResult {
  at::Tensor joints;                                          // [S, F, 42, 3] float32
  std::vector<std::vector<std::array<HandParams, 2>>> hands;  // [S][F] left, right
  double seconds = 0;                                         // wall time of the denoising
};

// Identity and provenance of a checkpoint.
struct GeneratorInfo {
  std::string name;
  Representation representation = Representation::kGlobal;
  int window = 0;  // frames N
  int features = 0;
  int64_t parameters = 0;    // trainable weights
  int64_t train_step = 0;    // steps trained
  int diffusion_steps = 0;   // T
  std::string options_json;  // every training option
  std::string metrics_json;  // training figures (losses, steps/s, time)
};

// Estimated bytes of sampling (SampleBytes): per sample kept (features, joints, parameters) and per sample
// denoised together (one step's activations).
struct SampleMemory {
  double per_result = 0, per_batch_sample = 0, fixed = 0;
};

class Generator {
 public:
  // Loads a checkpoint written by `handrig-generate train`. InputError naming the file when it is
  // missing, truncated or not a generator checkpoint. `device` is "cpu" or "cuda".
  explicit Generator(const std::filesystem::path& checkpoint, const std::string& device = "cpu");
  ~Generator();
  Generator(Generator&&) noexcept;
  Generator& operator=(Generator&&) noexcept;

  const GeneratorInfo& info() const;
  // What sampling `frames` frames holds in memory (estimated from the model's size).
  SampleMemory SampleBytes(int frames) const;
  const HandModels& models() const;

  // Samples. `condition` (world frame) is required for in-betweening (its first and last 5 frames are
  // kept exactly) and trajectory control (its wrists' root angular and linear velocities are followed);
  // its length fixes the frame count when options.frames is 0 or larger. InputError when missing or too
  // short, or for trajectory control with a global-representation model, when --count or --batch would need
  // more memory than is available, and when the model gives NaN or infinite values (nothing is returned).
  SampleResult Sample(const SampleOptions& options, const TwoHandMotionClip* condition = nullptr) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The shipped models in the source tree's data-samples/models/: handdiffuse_global.pt (unconstrained
// generation and in-betweening) and handdiffuse_local.pt (trajectory control), as the paper pairs
// representations with tasks.
std::filesystem::path ShippedGeneratorPath(GenerationTask task = GenerationTask::kUnconstrained);

}  // namespace handrig
