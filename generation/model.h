// The generator's libtorch parts: the MDM-style denoiser, the cosine diffusion schedule with DDPM and
// respaced DDIM sampling, the training losses, and the checkpoint file. Includes torch/torch.h: only the
// generation module's own .cc files include this header.
#pragma once

#include <torch/torch.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "generation/representation.h"

namespace handrig {

// The longest sequence a denoiser's positional table may cover (its rows are built when the model is made).
inline constexpr int kMaxDenoiserFrames = 10000;
// The most diffusion steps T a model may have (MDM and DDPM use 1000; the schedule holds 2 doubles per step).
inline constexpr int kMinDiffusionSteps = 10, kMaxDiffusionSteps = 100000;

struct DenoiserOptions {
  int features = kGlobalFeatures;  // D, per frame
  int d_model = 128;
  int layers = 4;
  int heads = 4;
  int ff = 256;
  double dropout = 0.1;
  int max_frames = 1000;  // longest sequence the positional table covers (2..kMaxDenoiserFrames)
  void Check() const;     // InputError naming the field
  nlohmann::json ToJson() const;
  static DenoiserOptions FromJson(const nlohmann::json& j);
  // The denoiser's trainable weights, from the options alone (before a model is built).
  int64_t ParameterCount() const;
};

// Encoder-only transformer predicting x0: per-frame Linear(D→d) in, the timestep's sinusoid through
// Linear–SiLU–Linear prepended as a token, sinusoidal positions on all F+1 tokens, post-norm GELU encoder
// layers (each initialised on its own), token 0 dropped, Linear(d→D) out.
class DenoiserImpl : public torch::nn::Module {
 public:
  explicit DenoiserImpl(const DenoiserOptions& options);
  // x_t [B, F, D], t [B] (int64, 0..T-1) → x̂0 [B, F, D].
  torch::Tensor forward(const torch::Tensor& x_t, const torch::Tensor& t);
  const DenoiserOptions& options() const { return options_; }

 private:
  DenoiserOptions options_;
  torch::nn::Linear input_{nullptr}, output_{nullptr}, time1_{nullptr}, time2_{nullptr};
  torch::nn::TransformerEncoder encoder_{nullptr};
  torch::Tensor positions_;  // [max_frames + 1, d] buffer
};
TORCH_MODULE(Denoiser);

// Sinusoidal table rows (MDM/Transformer): [n, d], row p = (sin(p·ω_k), cos(p·ω_k)) interleaved.
torch::Tensor SinusoidTable(int64_t n, int64_t d);
// The same rows for the diffusion steps t [B] (int64): [B, d], SinusoidTable's row t for any t, so the
// timestep embedding does not depend on the positional table's length.
torch::Tensor TimestepSinusoid(const torch::Tensor& t, int64_t d);

// ᾱ(t) = f(t)/f(0), f(t) = cos²((t/T + s)/(1 + s) · π/2), s = 0.008 (Nichol & Dhariwal); β_t = 1 − ᾱ_t/ᾱ_{t−1}
// capped at 0.999. Index t = 0..T-1 is the diffusion step t+1 of the paper's 1..T.
struct CosineSchedule {
  explicit CosineSchedule(int T = 1000);
  int T;
  torch::Tensor betas;           // [T] float64
  torch::Tensor alphas_cumprod;  // [T] float64
  // The closed form ᾱ at continuous step s in [0, T] (ᾱ(0) = 1).
  static double AlphaBarClosedForm(double s, int T);
  // x_t = √ᾱ_t x0 + √(1 − ᾱ_t) ε, t [B].
  torch::Tensor QSample(const torch::Tensor& x0, const torch::Tensor& t, const torch::Tensor& noise) const;
};

// Sampling-time replacement (MDM's imputation): x̂0 ← x̂0·(1 − mask) + values·mask at every step.
struct Imputation {
  torch::Tensor mask;    // [B or 1, F, D] float, 1 where given
  torch::Tensor values;  // [B or 1, F, D] normalised features
};

// Ancestral DDPM over all T steps with the fixed-small posterior variance, or DDIM (η = 0) over `steps`
// evenly respaced steps. Deterministic for a generator seeded the same. Returns x̂0 [B, F, D].
torch::Tensor SampleDdpm(Denoiser& model, const CosineSchedule& schedule, std::vector<int64_t> shape,
                         at::Generator& gen, const Imputation* imputation);
torch::Tensor SampleDdim(Denoiser& model, const CosineSchedule& schedule, int steps, std::vector<int64_t> shape,
                         at::Generator& gen, const Imputation* imputation);

// Joint-space views of features (both differentiable): [B, F, D] de-normalised → joints [B, F, 42, 3]
// in the aligned frame (local: root velocities integrated from the first frame as DecodeMotion does).
torch::Tensor JointsOfFeatures(Representation r, const torch::Tensor& features);
// The 25 points per hand of the Interaction Loss: 21 joints and 4 palm samples (midpoints of the wrist and
// the index, middle, ring and pinky MCPs). joints [B, F, 42, 3] → [B, F, 2, 25, 3].
torch::Tensor ContactPoints(const torch::Tensor& joints);
// Contact potential loss (eq. 1–2): P = ½K·relu(τ − ‖D‖)² over the 25×25 left-right distance vectors D,
// mean of |P_pred − P_gt|·(1 + ½(1 − D̂_pred·D̂_gt)). Zero where both are beyond τ. Joints in metres.
torch::Tensor InteractionLoss(const torch::Tensor& pred_joints, const torch::Tensor& gt_joints, double K, double tau);
// Shape Loss (eq. 3): mean |BL_left − BL_right| + |BL_pred − BL_gt| over the 20 bones and all frames, in
// centimetres.
torch::Tensor ShapeLoss(const torch::Tensor& pred_joints, const torch::Tensor& gt_joints);

struct LossOptions {
  bool x0 = true, velocity = true, interaction = true, shape = true;  // each can be switched off
  // The joint-space losses are in cm (velocity: MSE, Shape: L1) and reach ~10 times the x0 loss on a
  // prediction's per-frame noise; at weights near 1 their gradients swamp the x0 loss's and the global
  // representation collapses to the mean motion. These weights keep them a regulariser (docs/generation.md).
  double w_x0 = 1.0, w_velocity = 0.01, w_interaction = 100.0, w_shape = 0.001;
  double K = 2000.0;   // spring constant, per m²
  double tau = 0.02;   // contact threshold, metres
  void Check() const;  // InputError naming the field
  nlohmann::json ToJson() const;
  static LossOptions FromJson(const nlohmann::json& j);
};

struct LossTerms {
  torch::Tensor total;
  double x0 = 0, velocity = 0, interaction = 0, shape = 0;  // unweighted values, 0 where off
};
// x0 loss on normalised features (MSE); velocity loss (MSE of joint velocities, cm per frame) and the hand
// losses on joints decoded from de-normalised features. mean/stdev [D].
LossTerms ComputeLosses(Representation r, const LossOptions& options, const torch::Tensor& pred_norm,
                        const torch::Tensor& gt_norm, const torch::Tensor& gt_joints, const torch::Tensor& mean,
                        const torch::Tensor& stdev);

// A generator checkpoint: options, normalisation statistics and weights (fp32 or fp16 storage).
struct CheckpointMeta {
  std::string name;
  Representation representation = Representation::kGlobal;
  int window = 120;
  int diffusion_steps = 1000;
  DenoiserOptions denoiser;
  nlohmann::json train_options = nlohmann::json::object();  // every option of the run
  nlohmann::json metrics = nlohmann::json::object();
  int64_t step = 0;
};
inline constexpr int kCheckpointFormatVersion = 1;

// The name of the first parameter holding NaN or ±Inf, with the count of such values; nullopt when all are finite.
struct NonFinite {
  std::string name;
  int64_t count = 0;
};
std::optional<NonFinite> FirstNonFiniteParameter(torch::nn::Module& model);
// The number of NaN and ±Inf values in `t`.
int64_t NonFiniteCount(const torch::Tensor& t);

// Writes atomically (temporary file, then rename). fp16 halves the file; loading converts back to fp32.
// With `optimizer`, its state is stored too (the resume file of a training run). InputError naming the
// parameter, writing nothing, when a weight is NaN or ±Inf.
void SaveCheckpoint(const std::filesystem::path& path, const CheckpointMeta& meta, Denoiser& model,
                    const torch::Tensor& mean, const torch::Tensor& stdev, bool fp16,
                    torch::optim::Optimizer* optimizer = nullptr);
struct LoadedCheckpoint {
  CheckpointMeta meta;
  Denoiser model{nullptr};
  torch::Tensor mean, stdev;
};
// InputError naming the file when missing, damaged or not a generator checkpoint. Verified before use: the
// zip archive's every entry against its CRC-32 (VerifyZipArchive), every metadata field's type and range
// (named), the file's size against the weights the metadata implies, every weight's shape and the
// finiteness of every weight and normalisation statistic (the parameter named).
LoadedCheckpoint LoadCheckpoint(const std::filesystem::path& path, const torch::Device& device);
// The metadata record's fields, type- and range-checked; InputError naming the file and the field.
CheckpointMeta ParseCheckpointMeta(const std::filesystem::path& path, const std::string& meta_json);
// Restores the optimizer state a resume file holds (the archive verified first); InputError when it has none
// or when a state value is NaN or ±Inf.
void LoadOptimizerState(const std::filesystem::path& path, torch::optim::Optimizer* optimizer);
// Parses `--device`: cpu, or cuda when libtorch was built with it and a GPU is present; InputError otherwise.
torch::Device ParseDevice(const std::string& name);

}  // namespace handrig
