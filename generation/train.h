// `handrig-generate train`: the generator trained on catalogue windows, checkpointed and resumable.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "generation/dataset.h"

namespace handrig {

struct TrainOptions {
  MotionWindowOptions data;  // sessions, sequences, source, window, stride
  std::string representation = "global";
  std::string name = "handdiffuse";  // the models row
  std::string out;                   // checkpoint path (.pt); the resume file is out + ".resume"
  // Denoiser.
  int d_model = 128, layers = 4, heads = 4, ff = 256;
  double dropout = 0.1;
  int diffusion_steps = 1000;  // T
  // Losses: each switchable off for the ablation (see LossOptions in model.h).
  bool loss_x0 = true, loss_velocity = true, loss_interaction = true, loss_shape = true;
  // The joint-space losses are in cm (velocity: MSE, Shape: L1) and reach ~10 times the x0 loss on a
  // prediction's per-frame noise; at weights near 1 their gradients swamp the x0 loss's and the global
  // representation collapses to the mean motion. These weights keep them a regulariser (docs/generation.md).
  double w_x0 = 1.0, w_velocity = 0.01, w_interaction = 100.0, w_shape = 0.001;
  double contact_k = 2000.0, contact_tau = 0.02;
  // Optimisation.
  int batch = 32;
  double lr = 1e-4, weight_decay = 0.01;
  int64_t steps = 1000;  // stop after this many steps in total (over resumes)
  double minutes = 0;    // and/or after this many minutes of this run (0 = no limit)
  uint64_t seed = 1;
  int threads = 0;  // torch::set_num_threads; 0 = every core
  std::string device = "cpu";
  // Checkpoints: every `checkpoint_minutes` and every `checkpoint_steps` steps (0 = off), and at the end.
  double checkpoint_minutes = 3.0;
  int64_t checkpoint_steps = 0;
  double progress_seconds = 10.0;  // progress line interval
  bool resume = false;             // continue out + ".resume" (options must match)
  bool fp16 = false;               // store the checkpoint's weights as fp16
  // InputError naming the field; also threads against the usable cores and the model and --batch against the
  // available memory (TrainStepBytes).
  void Check() const;
  nlohmann::json ToJson() const;  // every option
};

// Estimated bytes of a training step: `fixed` (weights, gradients, AdamW moments, the positional table) and
// `per_window` (activations kept for the backward pass, per window of the batch).
struct TrainMemory {
  int64_t weights = 0;
  double fixed = 0, per_window = 0;
};
TrainMemory TrainStepBytes(const TrainOptions& options);

struct TrainSummary {
  int64_t start_step = 0, end_step = 0;
  double seconds = 0, steps_per_s = 0;
  double last_loss = 0;  // mean total loss over the last progress interval
  // The mean of each term over that interval (unweighted): total, x0, velocity, interaction, shape.
  nlohmann::json last_losses = nlohmann::json::object();
  bool interrupted = false;
  int64_t model_id = -1;  // the models row
};

// Trains on the catalogue's windows; records the model in its `models` table. A step whose loss, or whose
// updated weights, are NaN or infinite stops the run with InputError naming the step and the loss; the
// checkpoint last written (or the file as it was) is left alone and no models row is added.
TrainSummary Train(Catalog& catalog, const TrainOptions& options);

}  // namespace handrig
