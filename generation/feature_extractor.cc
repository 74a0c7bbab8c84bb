#include "generation/feature_extractor.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <numbers>
#include <numeric>
#include <random>
#include <thread>

#include "core/error.h"
#include "core/paths.h"
#include "core/progress.h"
#include "generation/dataset.h"
#include "generation/limits.h"
#include "generation/model.h"

namespace handrig {

namespace fs = std::filesystem;

void FeatureExtractorOptions::Check() const {
  if (d_model < 8 || d_model > 1024) ThrowInput("--extractor-dim: {} is outside 8..1024", d_model);
  if (heads < 1 || d_model % heads != 0) ThrowInput("--extractor-heads: {} must divide the width {}", heads, d_model);
  if (layers < 1 || layers > 12) ThrowInput("--extractor-layers: {} is outside 1..12", layers);
  if (feedforward < 8 || feedforward > 65536)
    ThrowInput("--extractor-feedforward: {} is outside 8..65536", feedforward);
  if (!(dropout >= 0 && dropout < 1)) ThrowInput("--extractor-dropout: {} must be in [0, 1)", dropout);
  if (max_frames < 2 || max_frames > 4096) ThrowInput("--extractor-max-frames: {} is outside 2..4096", max_frames);
  if (min_crop < 2 || min_crop > max_frames)
    ThrowInput("--extractor-min-crop: {} is outside 2..{}", min_crop, max_frames);
  if (steps < 1) ThrowInput("--steps: {} must be >= 1", steps);
  if (batch < 1) ThrowInput("--batch: {} must be >= 1", batch);
  if (!(learning_rate > 0 && learning_rate < 1)) ThrowInput("--lr: {} must be in (0, 1)", learning_rate);
  if (!(weight_decay >= 0) || !std::isfinite(weight_decay)) {
    ThrowInput("--weight-decay: {} must be a finite number >= 0", weight_decay);
  }
  if (!(validation_share >= 0 && validation_share < 0.9))
    ThrowInput("--validation-share: {} must be in [0, 0.9)", validation_share);
  if (threads < 0) ThrowInput("--threads: {} must be >= 0", threads);
}

namespace {

constexpr const char* kExtractorFormat = "handrig-feature-extractor-1";

nlohmann::json OptionsJson(const FeatureExtractorOptions& o) {
  return {{"d_model", o.d_model},
          {"heads", o.heads},
          {"layers", o.layers},
          {"feedforward", o.feedforward},
          {"dropout", o.dropout},
          {"max_frames", o.max_frames},
          {"min_crop", o.min_crop},
          {"steps", o.steps},
          {"batch", o.batch},
          {"learning_rate", o.learning_rate},
          {"weight_decay", o.weight_decay},
          {"validation_share", o.validation_share},
          {"seed", o.seed},
          {"threads", o.threads}};
}

// The stored options, each of its type (integers within int, finite numbers): InputError naming the field.
FeatureExtractorOptions OptionsFromJson(const nlohmann::json& j, const fs::path& path) {
  if (!j.is_object()) ThrowInput("{}: metadata field 'options' is not an object", path.string());
  auto field = [&](const char* key) -> const nlohmann::json& {
    if (!j.contains(key)) ThrowInput("{}: metadata field 'options.{}' is missing", path.string(), key);
    return j[key];
  };
  auto integer = [&](const char* key) {
    const nlohmann::json& v = field(key);
    if (!v.is_number_integer() || (v.is_number_unsigned() && v.get<uint64_t>() > uint64_t{INT32_MAX}) ||
        v.get<int64_t>() < INT32_MIN || v.get<int64_t>() > INT32_MAX) {
      ThrowInput("{}: metadata field 'options.{}' is {}, not an integer of int's range", path.string(), key, v.dump());
    }
    return static_cast<int>(v.get<int64_t>());
  };
  auto number = [&](const char* key) {
    const nlohmann::json& v = field(key);
    if (!v.is_number() || !std::isfinite(v.get<double>())) {
      ThrowInput("{}: metadata field 'options.{}' is {}, not a finite number", path.string(), key, v.dump());
    }
    return v.get<double>();
  };
  FeatureExtractorOptions o;
  o.d_model = integer("d_model");
  o.heads = integer("heads");
  o.layers = integer("layers");
  o.feedforward = integer("feedforward");
  o.dropout = number("dropout");
  o.max_frames = integer("max_frames");
  o.min_crop = integer("min_crop");
  o.steps = integer("steps");
  o.batch = integer("batch");
  o.learning_rate = number("learning_rate");
  o.weight_decay = number("weight_decay");
  o.validation_share = number("validation_share");
  if (!field("seed").is_number_unsigned()) {
    ThrowInput("{}: metadata field 'options.seed' is {}, not a non-negative integer", path.string(),
               field("seed").dump());
  }
  o.seed = field("seed").get<uint64_t>();
  o.threads = integer("threads");
  // The training run's thread count says nothing about this machine: never checked against its cores.
  if (o.threads < 0)
    ThrowInput("{}: metadata field 'options.threads' is {}; it must be >= 0", path.string(), o.threads);
  return o;
}

// Sinusoidal positions [length, 1, d].
torch::Tensor SinusoidalTable(int length, int d) {
  auto table = torch::zeros({length, 1, d});
  auto acc = table.accessor<float, 3>();
  for (int p = 0; p < length; ++p)
    for (int i = 0; i < d; i += 2) {
      const double angle = p / std::pow(10000.0, static_cast<double>(i) / d);
      acc[p][0][i] = static_cast<float>(std::sin(angle));
      if (i + 1 < d) acc[p][0][i + 1] = static_cast<float>(std::cos(angle));
    }
  return table;
}

struct AutoencoderImpl : torch::nn::Module {
  AutoencoderImpl(const FeatureExtractorOptions& o, int channels) {
    input = register_module("input", torch::nn::Linear(channels, o.d_model));
    output = register_module("output", torch::nn::Linear(o.d_model, channels));
    auto enc_layer = torch::nn::TransformerEncoderLayerOptions(o.d_model, o.heads)
                         .dim_feedforward(o.feedforward)
                         .dropout(o.dropout)
                         .activation(torch::kGELU);
    encoder = register_module("encoder",
                              torch::nn::TransformerEncoder(torch::nn::TransformerEncoderOptions(enc_layer, o.layers)));
    auto dec_layer = torch::nn::TransformerDecoderLayerOptions(o.d_model, o.heads)
                         .dim_feedforward(o.feedforward)
                         .dropout(o.dropout)
                         .activation(torch::kGELU);
    decoder = register_module("decoder",
                              torch::nn::TransformerDecoder(torch::nn::TransformerDecoderOptions(dec_layer, o.layers)));
    z_token = register_parameter("z_token", torch::randn({1, 1, o.d_model}) * 0.02);
    positions = register_buffer("positions", SinusoidalTable(o.max_frames + 1, o.d_model));
    // The encoder and decoder clone their layer: every layer starts with the same weights unless each
    // matrix is drawn again (in registration order, from the seeded generator).
    for (auto& p : named_parameters()) {
      if (p.value().dim() >= 2) torch::nn::init::xavier_uniform_(p.value());
    }
  }

  // x [B, F, C] normalised → features [B, d].
  torch::Tensor Encode(const torch::Tensor& x) {
    const int64_t B = x.size(0), F = x.size(1);
    auto h = input->forward(x).transpose(0, 1);  // [F, B, d]
    auto tokens = torch::cat({z_token.expand({1, B, z_token.size(2)}), h}, 0) + positions.slice(0, 0, F + 1);
    return encoder->forward(tokens)[0];
  }
  // features [B, d] → x [B, F, C].
  torch::Tensor Decode(const torch::Tensor& z, int64_t F) {
    const int64_t B = z.size(0);
    auto memory = z.unsqueeze(0);                                                        // [1, B, d]
    auto queries = positions.slice(0, 1, F + 1).expand({F, B, z.size(1)}).contiguous();  // zero vectors + positions
    return output->forward(decoder->forward(queries, memory)).transpose(0, 1);
  }

  torch::nn::Linear input{nullptr}, output{nullptr};
  torch::nn::TransformerEncoder encoder{nullptr};
  torch::nn::TransformerDecoder decoder{nullptr};
  torch::Tensor z_token, positions;
};
TORCH_MODULE(Autoencoder);

// Bytes one training window of F frames keeps for the backward pass: per encoder and decoder layer the
// attention's projections, scores and softmax (the decoder's cross-attention too), the feed-forward, the norms;
// x2 for the gradients the backward pass holds while it runs.
double ExtractorWindowBytes(const FeatureExtractorOptions& o, int F) {
  const double L = F + 1.0;
  return 2 * 4.0 * F *
         (2.0 * o.layers * (20.0 * o.d_model + 3.0 * o.feedforward + 4.0 * o.heads * L) + 12.0 * kGlobalFeatures);
}

void CheckExtractorMemory(const FeatureExtractorOptions& o, int F) {
  CheckMemory("--batch", o.batch, fmt::format("windows of {} frames", F), ExtractorWindowBytes(o, F), 0,
              "the activations one feature-extractor training step keeps, estimated from its size");
}

}  // namespace

struct FeatureExtractor::Impl {
  FeatureExtractorOptions options;
  Autoencoder net{nullptr};
  torch::Tensor mean, std;  // [C]
  nlohmann::json report;
};

FeatureExtractor::FeatureExtractor(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
FeatureExtractor::~FeatureExtractor() = default;
FeatureExtractor::FeatureExtractor(FeatureExtractor&&) noexcept = default;
FeatureExtractor& FeatureExtractor::operator=(FeatureExtractor&&) noexcept = default;

const FeatureExtractorOptions& FeatureExtractor::options() const { return impl_->options; }
int FeatureExtractor::feature_dims() const { return impl_->options.d_model; }
const nlohmann::json& FeatureExtractor::training_report() const { return impl_->report; }
at::Tensor FeatureExtractor::channel_mean() const { return impl_->mean; }
at::Tensor FeatureExtractor::channel_std() const { return impl_->std; }

at::Tensor EncodeGlobal(const std::vector<TwoHandMotionClip>& clips, const HandModels& models) {
  if (clips.empty()) ThrowInput("feature extractor: no clips");
  const int F = clips[0].frames;
  auto out = torch::empty({static_cast<int64_t>(clips.size()), F, kGlobalFeatures});
  for (size_t i = 0; i < clips.size(); ++i) {
    if (clips[i].frames != F)
      ThrowInput("feature extractor: clip {} has {} frames, clip 0 has {}", i, clips[i].frames, F);
    const TwoHandMotionClip aligned = ApplyAlignment(clips[i], ComputeAlignment(clips[i], models), models);
    const std::vector<float> features = EncodeMotion(Representation::kGlobal, aligned);
    HR_CHECK(features.size() == static_cast<size_t>(F) * kGlobalFeatures, "global features: {} values",
             features.size());
    std::memcpy(out[i].data_ptr<float>(), features.data(), features.size() * sizeof(float));
  }
  return out;
}

at::Tensor FeatureExtractor::FeaturesOfEncoded(const at::Tensor& encoded) const {
  if (encoded.dim() != 3 || encoded.size(2) != kGlobalFeatures)
    ThrowInput("feature extractor: input must be [N, F, {}]", kGlobalFeatures);
  if (encoded.size(1) < 2 || encoded.size(1) > impl_->options.max_frames)
    ThrowInput("feature extractor: clips of {} frames; this extractor takes 2..{}", encoded.size(1),
               impl_->options.max_frames);
  torch::NoGradGuard no_grad;
  impl_->net->eval();
  const auto x = (encoded.to(torch::kFloat) - impl_->mean) / impl_->std;
  std::vector<torch::Tensor> parts;
  for (int64_t s = 0; s < x.size(0); s += 128)
    parts.push_back(impl_->net->Encode(x.slice(0, s, std::min(x.size(0), s + 128))));
  return torch::cat(parts);
}

at::Tensor FeatureExtractor::Features(const std::vector<TwoHandMotionClip>& clips, const HandModels& models) const {
  // Clips grouped by length: each group is encoded together.
  std::map<int, std::vector<size_t>> by_length;
  for (size_t i = 0; i < clips.size(); ++i) by_length[clips[i].frames].push_back(i);
  auto out = torch::empty({static_cast<int64_t>(clips.size()), feature_dims()});
  for (const auto& [length, ids] : by_length) {
    std::vector<TwoHandMotionClip> group;
    for (size_t i : ids) group.push_back(clips[i]);
    const auto features = FeaturesOfEncoded(EncodeGlobal(group, models));
    for (size_t k = 0; k < ids.size(); ++k) out[ids[k]].copy_(features[k]);
  }
  return out;
}

FeatureExtractor FeatureExtractor::Train(const std::vector<TwoHandMotionClip>& clips, const FeatureExtractorOptions& o,
                                         const HandModels& models, nlohmann::json* report) {
  o.Check();
  if (clips.size() < 4) ThrowInput("feature extractor: {} training windows; at least 4 are needed", clips.size());
  torch::set_num_threads(CheckThreads(o.threads, "--threads"));
  torch::manual_seed(o.seed);
  const auto t_start = std::chrono::steady_clock::now();
  const torch::Tensor encoded = EncodeGlobal(clips, models);  // [W, F, C]
  const int64_t W = encoded.size(0), F = encoded.size(1);
  if (F < o.min_crop || F > o.max_frames)
    ThrowInput(
        "feature extractor: windows of {} frames; training needs {}..{} (--extractor-min-crop, --extractor-max-frames)",
        F, o.min_crop, o.max_frames);
  CheckExtractorMemory(o, static_cast<int>(F));
  // Seeded split: the last share of a shuffled order is held out.
  std::mt19937_64 rng(o.seed);
  std::vector<int64_t> order(W);
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  const int64_t held = std::min<int64_t>(W - 2, static_cast<int64_t>(std::llround(W * o.validation_share)));
  const auto train_ids = torch::tensor(std::vector<int64_t>(order.begin(), order.end() - held), torch::kLong);
  const auto val_ids = torch::tensor(std::vector<int64_t>(order.end() - held, order.end()), torch::kLong);
  const torch::Tensor train = encoded.index_select(0, train_ids);

  auto impl = std::make_unique<Impl>();
  impl->options = o;
  const auto flat = train.reshape({-1, kGlobalFeatures});
  impl->mean = flat.mean(0);
  impl->std = flat.std(0).clamp_min(1e-4);
  impl->net = Autoencoder(o, kGlobalFeatures);
  const torch::Tensor x_train = (train - impl->mean) / impl->std;
  const torch::Tensor x_val = held > 0 ? (encoded.index_select(0, val_ids) - impl->mean) / impl->std : torch::Tensor();

  torch::optim::AdamW optimizer(impl->net->parameters(),
                                torch::optim::AdamWOptions(o.learning_rate).weight_decay(o.weight_decay));
  std::uniform_int_distribution<int64_t> pick(0, x_train.size(0) - 1);
  std::uniform_int_distribution<int> crop_length(o.min_crop, static_cast<int>(F));
  Progress progress("feature extractor", o.steps, "steps");
  double loss_ema = 0, first_loss = 0;
  impl->net->train();
  for (int step = 0; step < o.steps; ++step) {
    const int L = crop_length(rng);
    std::vector<int64_t> ids(o.batch);
    for (auto& i : ids) i = pick(rng);
    // Prefix crops: a window is aligned at its first frame, and so is every prefix of it.
    const auto batch = x_train.index_select(0, torch::tensor(ids, torch::kLong)).slice(1, 0, L);
    const auto reconstruction = impl->net->Decode(impl->net->Encode(batch), L);
    const auto loss = torch::mse_loss(reconstruction, batch);
    const double value = loss.item<double>();
    if (!std::isfinite(value)) {
      ThrowInput(
          "feature extractor: training stopped at step {}: the loss is {}; the run diverged (lower --lr?); "
          "nothing was written",
          step + 1, value);
    }
    optimizer.zero_grad();
    loss.backward();
    torch::nn::utils::clip_grad_norm_(impl->net->parameters(), 1.0);
    optimizer.step();
    if (step == 0) first_loss = loss_ema = value;
    loss_ema = 0.98 * loss_ema + 0.02 * value;
    progress.Add();
    if ((step + 1) % 100 == 0) spdlog::info("feature extractor: step {}/{}, loss {:.4f}", step + 1, o.steps, loss_ema);
  }
  progress.Finish();
  impl->net->eval();
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  double val_loss = std::nan("");
  if (held > 0) {
    torch::NoGradGuard no_grad;
    val_loss = torch::mse_loss(impl->net->Decode(impl->net->Encode(x_val), F), x_val).item<double>();
  }
  impl->report = {{"windows", W},
                  {"window_frames", F},
                  {"validation_windows", held},
                  {"first_loss", first_loss},
                  {"final_loss", loss_ema},
                  {"validation_loss", held > 0 ? nlohmann::json(val_loss) : nlohmann::json(nullptr)},
                  {"parameters",
                   [&] {
                     int64_t n = 0;
                     for (const auto& p : impl->net->parameters()) n += p.numel();
                     return n;
                   }()},
                  {"steps_per_second", o.steps / seconds},
                  {"seconds", seconds}};
  if (report) *report = impl->report;
  return FeatureExtractor(std::move(impl));
}

void FeatureExtractor::Save(const fs::path& path) const {
  if (const auto bad = FirstNonFiniteParameter(*impl_->net)) {
    ThrowInput("{}: not written: weight '{}' holds {} NaN or infinite values", path.string(), bad->name, bad->count);
  }
  torch::serialize::OutputArchive archive;
  impl_->net->save(archive);
  archive.write("channel_mean", impl_->mean);
  archive.write("channel_std", impl_->std);
  const nlohmann::json meta = {
      {"format", kExtractorFormat}, {"options", OptionsJson(impl_->options)}, {"report", impl_->report}};
  archive.write("meta", c10::IValue(meta.dump()));
  ExpectOutputFile(path, "feature extractor");
  const fs::path tmp = path.string() + ".partial";
  try {
    archive.save_to(tmp.string());
  } catch (const c10::Error& e) {
    ThrowInput("{}: cannot write the feature extractor ({})", path.string(), e.what_without_backtrace());
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) ThrowInput("{}: cannot write the feature extractor ({})", path.string(), ec.message());
}

FeatureExtractor FeatureExtractor::Load(const fs::path& path) {
  VerifyZipArchive(path, "feature extractor");
  torch::serialize::InputArchive archive;
  auto impl = std::make_unique<Impl>();
  try {
    archive.load_from(path.string());
    c10::IValue meta_value;
    if (!archive.try_read("meta", meta_value) || !meta_value.isString())
      ThrowInput("{}: not a handrig feature extractor (no meta record)", path.string());
    const auto meta = nlohmann::json::parse(meta_value.toStringRef());
    if (meta.value("format", "") != kExtractorFormat)
      ThrowInput("{}: format '{}' is not {}", path.string(), meta.value("format", ""), kExtractorFormat);
    impl->options = OptionsFromJson(meta.at("options"), path);
    impl->options.Check();
    impl->report = meta.value("report", nlohmann::json::object());
    impl->net = Autoencoder(impl->options, kGlobalFeatures);
    impl->net->load(archive);
    archive.read("channel_mean", impl->mean);
    archive.read("channel_std", impl->std);
  } catch (const c10::Error& e) {
    ThrowInput("{}: cannot read the feature extractor ({})", path.string(), e.what_without_backtrace());
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: damaged feature extractor metadata ({})", path.string(), e.what());
  }
  if (impl->mean.numel() != kGlobalFeatures || impl->std.numel() != kGlobalFeatures)
    ThrowInput("{}: normalisation statistics of {} channels, expected {}", path.string(), impl->mean.numel(),
               kGlobalFeatures);
  for (const auto& [what, t] :
       {std::pair<const char*, torch::Tensor>{"channel_mean", impl->mean}, {"channel_std", impl->std}}) {
    if (const int64_t n = NonFiniteCount(t); n > 0) {
      ThrowInput("{}: record '{}' holds {} NaN or infinite values: the feature extractor is unusable", path.string(),
                 what, n);
    }
  }
  if (const int64_t n = (impl->std <= 0).sum().item<int64_t>(); n > 0) {
    ThrowInput("{}: record 'channel_std' holds {} values that are not positive", path.string(), n);
  }
  if (const auto bad = FirstNonFiniteParameter(*impl->net)) {
    ThrowInput("{}: weight '{}' holds {} NaN or infinite values: the feature extractor is unusable", path.string(),
               bad->name, bad->count);
  }
  impl->net->eval();
  return FeatureExtractor(std::move(impl));
}

void ExtractorTrainOptions::Check() const {
  if (sessions.empty()) ThrowInput("--train-sessions: at least one session is needed");
  if (frames < extractor.min_crop || frames > extractor.max_frames)
    ThrowInput("--frames: {} is outside {}..{} (the extractor's crop range)", frames, extractor.min_crop,
               extractor.max_frames);
  if (stride < 1) ThrowInput("--stride: {} must be >= 1", stride);
  extractor.Check();
  CheckThreads(extractor.threads, "--threads");
  CheckExtractorMemory(extractor, frames);
}

FeatureExtractor TrainExtractorFromCatalog(const Catalog& catalog, const ExtractorTrainOptions& o,
                                           nlohmann::json* report) {
  o.Check();
  MotionWindowOptions wo;
  wo.sessions = o.sessions;
  wo.source = o.source;
  wo.frames = o.frames;
  wo.stride = o.stride;
  const HandModels models = StandinHandModels();
  const MotionWindows windows = LoadMotionWindows(catalog, wo, models);
  spdlog::info("feature extractor: {} windows of {} frames", windows.count(), o.frames);
  std::vector<TwoHandMotionClip> clips;
  clips.reserve(windows.count());
  for (int64_t i = 0; i < windows.count(); ++i) clips.push_back(windows.Clip(i));
  return FeatureExtractor::Train(clips, o.extractor, models, report);
}

std::filesystem::path ShippedFeatureExtractorPath() {
#ifdef HANDRIG_SOURCE_DIR
  return std::filesystem::path(HANDRIG_SOURCE_DIR) / "data-samples/models/handdiffuse_feature_extractor.pt";
#else
  return "data-samples/models/handdiffuse_feature_extractor.pt";
#endif
}

}  // namespace handrig
