#include "generation/model.h"

#include <cmath>
#include <fstream>
#include <limits>

#include "core/catalog.h"
#include "core/error.h"
#include "core/paths.h"
#include "generation/limits.h"

namespace handrig {

void DenoiserOptions::Check() const {
  if (features < 1) ThrowInput("denoiser features: {} must be positive", features);
  if (d_model < 8 || d_model % 2 != 0) ThrowInput("--d-model: {} must be even and at least 8", d_model);
  if (heads < 1 || d_model % heads != 0) ThrowInput("--heads: {} must divide --d-model {}", heads, d_model);
  if (layers < 1) ThrowInput("--layers: {} must be at least 1", layers);
  if (ff < 1) ThrowInput("--ff: {} must be positive", ff);
  if (!(dropout >= 0 && dropout < 1)) ThrowInput("--dropout: {} is outside [0, 1)", dropout);
  if (max_frames < 2 || max_frames > kMaxDenoiserFrames) {
    ThrowInput("max_frames: {} is outside 2..{} (the positional table's rows)", max_frames, kMaxDenoiserFrames);
  }
}

nlohmann::json DenoiserOptions::ToJson() const {
  return {{"features", features}, {"d_model", d_model},      {"layers", layers}, {"heads", heads}, {"ff", ff},
          {"dropout", dropout},   {"max_frames", max_frames}};
}

DenoiserOptions DenoiserOptions::FromJson(const nlohmann::json& j) {
  DenoiserOptions o;
  o.features = j.at("features");
  o.d_model = j.at("d_model");
  o.layers = j.at("layers");
  o.heads = j.at("heads");
  o.ff = j.at("ff");
  o.dropout = j.at("dropout");
  o.max_frames = j.at("max_frames");
  return o;
}

int64_t DenoiserOptions::ParameterCount() const {
  const int64_t d = d_model, D = features, f = ff;
  const int64_t io = 2 * D * d + d + D + 2 * (d * d + d);               // input, output, time1, time2
  const int64_t layer = 4 * d * d + 4 * d + 2 * d * f + f + d + 4 * d;  // attention, feed-forward, two norms
  return io + layers * layer;
}

torch::Tensor SinusoidTable(int64_t n, int64_t d) {
  auto pos = torch::arange(n, torch::kFloat64).unsqueeze(1);
  auto k = torch::arange(0, d, 2, torch::kFloat64);
  auto omega = torch::exp(-std::log(10000.0) * k / static_cast<double>(d));
  auto table = torch::zeros({n, d}, torch::kFloat64);
  table.index_put_({torch::indexing::Slice(), torch::indexing::Slice(0, torch::indexing::None, 2)},
                   torch::sin(pos * omega));
  table.index_put_({torch::indexing::Slice(), torch::indexing::Slice(1, torch::indexing::None, 2)},
                   torch::cos(pos * omega));
  return table.to(torch::kFloat32);
}

torch::Tensor TimestepSinusoid(const torch::Tensor& t, int64_t d) {
  auto pos = t.to(torch::kCPU).to(torch::kFloat64).unsqueeze(1);
  auto omega = torch::exp(-std::log(10000.0) * torch::arange(0, d, 2, torch::kFloat64) / static_cast<double>(d));
  auto angle = pos * omega;  // [B, d/2]
  return torch::stack({torch::sin(angle), torch::cos(angle)}, 2).reshape({t.size(0), d}).to(torch::kFloat32);
}

DenoiserImpl::DenoiserImpl(const DenoiserOptions& o) : options_(o) {
  o.Check();
  input_ = register_module("input", torch::nn::Linear(o.features, o.d_model));
  output_ = register_module("output", torch::nn::Linear(o.d_model, o.features));
  time1_ = register_module("time1", torch::nn::Linear(o.d_model, o.d_model));
  time2_ = register_module("time2", torch::nn::Linear(o.d_model, o.d_model));
  auto layer = torch::nn::TransformerEncoderLayer(torch::nn::TransformerEncoderLayerOptions(o.d_model, o.heads)
                                                      .dim_feedforward(o.ff)
                                                      .dropout(o.dropout)
                                                      .activation(torch::kGELU));
  encoder_ =
      register_module("encoder", torch::nn::TransformerEncoder(torch::nn::TransformerEncoderOptions(layer, o.layers)));
  // TransformerEncoder clones its layer: without this every layer would start with the same weights.
  torch::NoGradGuard no_grad;
  for (auto& p : encoder_->named_parameters()) {
    if (p.value().dim() > 1) {
      torch::nn::init::xavier_uniform_(p.value());
    } else {
      p.value().zero_();
    }
  }
  for (auto& l : encoder_->layers->children()) {
    for (auto& p : l->named_parameters()) {
      if (p.key().find("norm") != std::string::npos && p.key().find("weight") != std::string::npos)
        p.value().fill_(1.0);
    }
  }
  positions_ = register_buffer("positions", SinusoidTable(o.max_frames + 1, o.d_model));
}

torch::Tensor DenoiserImpl::forward(const torch::Tensor& x_t, const torch::Tensor& t) {
  const int64_t F = x_t.size(1);
  HR_CHECK(F <= options_.max_frames, "{} frames exceed the positional table ({})", F, options_.max_frames);
  auto h = input_->forward(x_t).transpose(0, 1);                            // [F, B, d]
  auto temb = TimestepSinusoid(t, options_.d_model).to(x_t.device());       // [B, d]
  temb = time2_->forward(torch::silu(time1_->forward(temb))).unsqueeze(0);  // [1, B, d]
  auto seq = torch::cat({temb, h}, 0) + positions_.slice(0, 0, F + 1).unsqueeze(1);
  auto out = encoder_->forward(seq).slice(0, 1);  // [F, B, d]
  return output_->forward(out).transpose(0, 1);   // [B, F, D]
}

double CosineSchedule::AlphaBarClosedForm(double s, int T) {
  const double off = 0.008;
  auto f = [&](double x) {
    const double c = std::cos((x / T + off) / (1 + off) * M_PI / 2);
    return c * c;
  };
  return f(s) / f(0);
}

CosineSchedule::CosineSchedule(int T_) : T(T_) {
  HR_CHECK(T >= 1);
  std::vector<double> b(T), ac(T);
  double prod = 1.0;
  for (int i = 0; i < T; ++i) {
    b[i] = std::min(1.0 - AlphaBarClosedForm(i + 1, T) / AlphaBarClosedForm(i, T), 0.999);
    prod *= 1.0 - b[i];
    ac[i] = prod;
  }
  betas = torch::tensor(b, torch::kFloat64);
  alphas_cumprod = torch::tensor(ac, torch::kFloat64);
}

torch::Tensor CosineSchedule::QSample(const torch::Tensor& x0, const torch::Tensor& t,
                                      const torch::Tensor& noise) const {
  auto ac = alphas_cumprod.to(x0.device()).index_select(0, t).to(x0.scalar_type()).view({-1, 1, 1});
  return torch::sqrt(ac) * x0 + torch::sqrt(1.0 - ac) * noise;
}

namespace {

torch::Tensor Impute(const torch::Tensor& x0, const Imputation* imp) {
  if (imp == nullptr) return x0;
  return x0 * (1.0 - imp->mask) + imp->values * imp->mask;
}

torch::Tensor Predict(Denoiser& model, const torch::Tensor& x, int64_t t, const Imputation* imp) {
  auto tt = torch::full({x.size(0)}, t, torch::TensorOptions().dtype(torch::kLong).device(x.device()));
  return Impute(model->forward(x, tt), imp);
}

}  // namespace

torch::Tensor SampleDdpm(Denoiser& model, const CosineSchedule& s, std::vector<int64_t> shape, at::Generator& gen,
                         const Imputation* imp) {
  torch::NoGradGuard no_grad;
  const auto device = model->parameters().front().device();
  auto opts = torch::TensorOptions().dtype(torch::kFloat32);
  auto x = torch::randn(shape, gen, opts).to(device);
  const auto* b = s.betas.data_ptr<double>();
  const auto* ac = s.alphas_cumprod.data_ptr<double>();
  torch::Tensor x0;
  for (int t = s.T - 1; t >= 0; --t) {
    x0 = Predict(model, x, t, imp);
    if (t == 0) break;
    const double ac_prev = ac[t - 1];
    const double c1 = b[t] * std::sqrt(ac_prev) / (1 - ac[t]);
    const double c2 = (1 - ac_prev) * std::sqrt(1 - b[t]) / (1 - ac[t]);
    const double var = b[t] * (1 - ac_prev) / (1 - ac[t]);
    x = c1 * x0 + c2 * x + std::sqrt(var) * torch::randn(shape, gen, opts).to(device);
  }
  return x0;
}

torch::Tensor SampleDdim(Denoiser& model, const CosineSchedule& s, int steps, std::vector<int64_t> shape,
                         at::Generator& gen, const Imputation* imp) {
  HR_CHECK(steps >= 1 && steps <= s.T);
  torch::NoGradGuard no_grad;
  const auto device = model->parameters().front().device();
  auto x = torch::randn(shape, gen, torch::TensorOptions().dtype(torch::kFloat32)).to(device);
  std::vector<int> ts(steps);
  for (int i = 0; i < steps; ++i) {
    ts[i] = steps == 1 ? s.T - 1
                       : static_cast<int>(std::lround(static_cast<double>(s.T - 1) * (steps - 1 - i) / (steps - 1)));
  }
  const auto* ac = s.alphas_cumprod.data_ptr<double>();
  torch::Tensor x0;
  for (int i = 0; i < steps; ++i) {
    const int t = ts[i];
    x0 = Predict(model, x, t, imp);
    if (i + 1 == steps) break;
    const double ac_prev = ac[ts[i + 1]];
    auto eps = (x - std::sqrt(ac[t]) * x0) / std::sqrt(1 - ac[t]);
    x = std::sqrt(ac_prev) * x0 + std::sqrt(1 - ac_prev) * eps;
  }
  return x0;
}

namespace {

using torch::indexing::Slice;

// [..., 4] (w, x, y, z), any norm → [..., 3, 3].
torch::Tensor MatrixOfQuaternion(const torch::Tensor& q_in) {
  auto q = q_in / torch::sqrt((q_in * q_in).sum(-1, true) + 1e-12);
  auto w = q.select(-1, 0), x = q.select(-1, 1), y = q.select(-1, 2), z = q.select(-1, 3);
  auto r0 = torch::stack({1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)}, -1);
  auto r1 = torch::stack({2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)}, -1);
  auto r2 = torch::stack({2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)}, -1);
  return torch::stack({r0, r1, r2}, -2);
}

// P_f = M_0 M_1 ... M_f for M [B, F, 3, 3]: a Hillis–Steele scan, ceil(log2 F) batched matmuls instead of F
// sequential ones (each a node of the autograd graph, which made the local representation's losses slow).
torch::Tensor CumulativeMatmul(torch::Tensor m) {
  const int64_t F = m.size(1);
  for (int64_t off = 1; off < F; off *= 2) {
    m = torch::cat({m.slice(1, 0, off), torch::matmul(m.slice(1, 0, F - off), m.slice(1, off))}, 1);
  }
  return m;
}

}  // namespace

torch::Tensor JointsOfFeatures(Representation r, const torch::Tensor& x) {
  const int64_t B = x.size(0), F = x.size(1);
  const FeatureLayout l = LayoutOf(r);
  std::vector<torch::Tensor> hands;
  for (int h = 0; h < 2; ++h) {
    auto J = x.slice(2, l.joints[h], l.joints[h] + 63).reshape({B, F, kJointsPerHand, 3});
    if (r == Representation::kGlobal) {
      hands.push_back(J);
      continue;
    }
    auto dR = MatrixOfQuaternion(x.slice(2, l.root_angular_velocity[h], l.root_angular_velocity[h] + 4));
    auto dT = x.slice(2, l.root_linear_velocity[h], l.root_linear_velocity[h] + 3);
    torch::Tensor R, T0;
    if (h == 0) {
      R = torch::eye(3, x.options()).expand({B, 3, 3});
      T0 = torch::zeros({B, 1, 3}, x.options());
    } else {
      R = MatrixOfQuaternion(x.slice(2, l.right_init_rotation, l.right_init_rotation + 4).mean(1));
      T0 = x.slice(2, l.right_init_translation, l.right_init_translation + 3).mean(1, true);
    }
    auto Rs = torch::matmul(R.unsqueeze(1), CumulativeMatmul(dR));  // [B, F, 3, 3]
    auto T = T0 + torch::cumsum(dT, 1);                             // [B, F, 3]
    auto rotated = torch::matmul(J, Rs.transpose(-1, -2));          // rows: R · j
    auto world = rotated.slice(2, 1) + T.unsqueeze(2);
    hands.push_back(torch::cat({T.unsqueeze(2), world}, 2));
  }
  return torch::cat(hands, 2);
}

torch::Tensor ContactPoints(const torch::Tensor& joints) {
  const auto sizes = joints.sizes();
  auto j = joints.reshape({sizes[0], sizes[1], 2, kJointsPerHand, 3});
  auto wrist = j.select(3, Index(Joint::kWrist));
  std::vector<torch::Tensor> palm;
  for (Joint m : {Joint::kIndexMcp, Joint::kMiddleMcp, Joint::kRingMcp, Joint::kPinkyMcp}) {
    palm.push_back(0.5 * (wrist + j.select(3, Index(m))));
  }
  return torch::cat({j, torch::stack(palm, 3)}, 3);
}

torch::Tensor InteractionLoss(const torch::Tensor& pred_joints, const torch::Tensor& gt_joints, double K, double tau) {
  // Every quantity of the 25 x 25 pairs comes from dot products of the points, so the pairs' difference
  // vectors D = l_i - r_j [.., 25, 25, 3] are never built: ‖D‖² = ‖l_i‖² + ‖r_j‖² - 2 l_i·r_j, and
  // D_pred·D_gt = lp_i·lg_i - lp_i·rg_j - rp_j·lg_i + rp_j·rg_j (batched 25 x 3 x 25 products). The
  // definition is unchanged (tests compare it with the pairwise form); this made it several times faster.
  const int64_t n = pred_joints.size(0) * pred_joints.size(1);
  auto cp = ContactPoints(pred_joints).reshape({n, 2, 25, 3});
  auto cg = ContactPoints(gt_joints).reshape({n, 2, 25, 3});
  auto lp = cp.select(1, 0), rp = cp.select(1, 1), lg = cg.select(1, 0), rg = cg.select(1, 1);  // [n, 25, 3]
  auto sq = [](const torch::Tensor& v) { return (v * v).sum(-1); };                             // [n, 25]
  auto norm = [&](const torch::Tensor& l, const torch::Tensor& r) {
    auto d2 = sq(l).unsqueeze(2) + sq(r).unsqueeze(1) - 2 * torch::bmm(l, r.transpose(1, 2));
    return torch::sqrt(d2.clamp_min(0) + 1e-12);  // [n, 25, 25]
  };
  auto np = norm(lp, rp), ng = norm(lg, rg);
  auto dot = (lp * lg).sum(-1).unsqueeze(2) - torch::bmm(lp, rg.transpose(1, 2)) - torch::bmm(lg, rp.transpose(1, 2)) +
             (rp * rg).sum(-1).unsqueeze(1);
  auto pp = 0.5 * K * torch::relu(tau - np).pow(2);
  auto pg = 0.5 * K * torch::relu(tau - ng).pow(2);
  auto cos = dot / (np * ng);
  return (torch::abs(pp - pg) * (1.0 + 0.5 * (1.0 - cos))).mean();
}

torch::Tensor ShapeLoss(const torch::Tensor& pred_joints, const torch::Tensor& gt_joints) {
  std::vector<int64_t> parent, child;
  for (const Bone& b : Bones()) parent.push_back(b.parent), child.push_back(b.child);
  auto pi = torch::tensor(parent, torch::kLong).to(pred_joints.device());
  auto ci = torch::tensor(child, torch::kLong).to(pred_joints.device());
  auto lengths = [&](const torch::Tensor& joints) {
    auto j = joints.reshape({joints.size(0), joints.size(1), 2, kJointsPerHand, 3});
    auto d = j.index_select(3, ci) - j.index_select(3, pi);
    return 100.0 * torch::sqrt((d * d).sum(-1) + 1e-12);  // [B, F, 2, 20], cm
  };
  auto bp = lengths(pred_joints), bg = lengths(gt_joints);
  return torch::abs(bp.select(2, 0) - bp.select(2, 1)).mean() + torch::abs(bp - bg).mean();
}

void LossOptions::Check() const {
  const std::pair<const char*, double> weights[] = {
      {"--w-x0", w_x0}, {"--w-velocity", w_velocity}, {"--w-interaction", w_interaction}, {"--w-shape", w_shape}};
  for (const auto& [option, w] : weights) {
    if (!(w >= 0) || !std::isfinite(w)) ThrowInput("{}: {} must be a finite number >= 0", option, w);
  }
  if (!(K > 0) || !std::isfinite(K)) ThrowInput("--contact-k: {} must be a finite positive number", K);
  if (!(tau > 0) || !std::isfinite(tau)) ThrowInput("--contact-tau: {} m must be a finite positive number", tau);
  if (!x0 && !velocity && !interaction && !shape) ThrowInput("every loss is switched off: nothing to train");
}

nlohmann::json LossOptions::ToJson() const {
  return {{"x0", x0},
          {"velocity", velocity},
          {"interaction", interaction},
          {"shape", shape},
          {"w_x0", w_x0},
          {"w_velocity", w_velocity},
          {"w_shape", w_shape},
          {"w_interaction", w_interaction},
          {"K", K},
          {"tau", tau}};
}

LossOptions LossOptions::FromJson(const nlohmann::json& j) {
  LossOptions o;
  o.x0 = j.at("x0");
  o.velocity = j.at("velocity");
  o.interaction = j.at("interaction");
  o.shape = j.at("shape");
  o.w_x0 = j.at("w_x0");
  o.w_velocity = j.at("w_velocity");
  o.w_interaction = j.at("w_interaction");
  o.w_shape = j.at("w_shape");
  o.K = j.at("K");
  o.tau = j.at("tau");
  return o;
}

LossTerms ComputeLosses(Representation r, const LossOptions& o, const torch::Tensor& pred_norm,
                        const torch::Tensor& gt_norm, const torch::Tensor& gt_joints, const torch::Tensor& mean,
                        const torch::Tensor& stdev) {
  LossTerms out;
  out.total = torch::zeros({}, pred_norm.options());
  if (o.x0) {
    auto l = torch::mse_loss(pred_norm, gt_norm);
    out.x0 = l.item<double>();
    out.total = out.total + o.w_x0 * l;
  }
  if (!o.velocity && !o.interaction && !o.shape) return out;
  auto pred_joints = JointsOfFeatures(r, pred_norm * stdev + mean);
  if (o.velocity) {
    auto vp = pred_joints.slice(1, 1) - pred_joints.slice(1, 0, -1);
    auto vg = gt_joints.slice(1, 1) - gt_joints.slice(1, 0, -1);
    auto l = torch::mse_loss(100.0 * vp, 100.0 * vg);
    out.velocity = l.item<double>();
    out.total = out.total + o.w_velocity * l;
  }
  if (o.interaction) {
    auto l = InteractionLoss(pred_joints, gt_joints, o.K, o.tau);
    out.interaction = l.item<double>();
    out.total = out.total + o.w_interaction * l;
  }
  if (o.shape) {
    auto l = ShapeLoss(pred_joints, gt_joints);
    out.shape = l.item<double>();
    out.total = out.total + o.w_shape * l;
  }
  return out;
}

namespace {

nlohmann::json MetaJson(const CheckpointMeta& m) {
  return {{"format", kCheckpointFormatVersion},
          {"kind", "handrig-generator"},
          {"name", m.name},
          {"representation", RepresentationName(m.representation)},
          {"window", m.window},
          {"diffusion_steps", m.diffusion_steps},
          {"denoiser", m.denoiser.ToJson()},
          {"train_options", m.train_options},
          {"metrics", m.metrics},
          {"step", m.step}};
}

}  // namespace

void SaveCheckpoint(const std::filesystem::path& path, const CheckpointMeta& meta, Denoiser& model,
                    const torch::Tensor& mean, const torch::Tensor& stdev, bool fp16,
                    torch::optim::Optimizer* optimizer) {
  if (const auto bad = FirstNonFiniteParameter(*model)) {
    ThrowInput("{}: not written: weight '{}' holds {} NaN or infinite values", path.string(), bad->name, bad->count);
  }
  torch::serialize::OutputArchive archive;
  archive.write("meta", c10::IValue(MetaJson(meta).dump()));
  archive.write("fp16", c10::IValue(fp16));
  archive.write("mean", mean.detach().cpu().to(torch::kFloat32));
  archive.write("stdev", stdev.detach().cpu().to(torch::kFloat32));
  for (const auto& p : model->named_parameters()) {
    auto v = p.value().detach().cpu();
    archive.write("w." + p.key(), fp16 ? v.to(torch::kFloat16) : v);
  }
  if (optimizer != nullptr) {
    torch::serialize::OutputArchive opt;
    optimizer->save(opt);
    archive.write("optimizer", opt);
  }
  ExpectOutputFile(path, "checkpoint");
  const std::filesystem::path tmp = path.string() + ".partial";
  try {
    archive.save_to(tmp.string());
  } catch (const c10::Error& e) {
    ThrowInput("{}: cannot write the checkpoint ({})", path.string(), e.what_without_backtrace());
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) ThrowInput("{}: cannot write the checkpoint ({})", path.string(), ec.message());
}

namespace {

[[noreturn]] void BadField(const std::filesystem::path& path, const std::string& field, const std::string& problem) {
  ThrowInput("{}: metadata field '{}' {}", path.string(), field, problem);
}

const nlohmann::json& Field(const std::filesystem::path& path, const nlohmann::json& j, const std::string& prefix,
                            const char* key) {
  const std::string field = prefix + key;
  if (!j.is_object()) BadField(path, prefix.substr(0, prefix.size() - 1), "is not an object");
  const auto it = j.find(key);
  if (it == j.end()) BadField(path, field, "is missing");
  return *it;
}

int64_t IntField(const std::filesystem::path& path, const nlohmann::json& j, const std::string& prefix, const char* key,
                 int64_t lo, int64_t hi) {
  const nlohmann::json& v = Field(path, j, prefix, key);
  const std::string field = prefix + key;
  if (!v.is_number_integer()) BadField(path, field, fmt::format("is {}, not an integer", v.dump()));
  if (v.is_number_unsigned() && v.get<uint64_t>() > static_cast<uint64_t>(hi)) {
    BadField(path, field, fmt::format("is {}; it must be in {}..{}", v.dump(), lo, hi));
  }
  const int64_t x = v.get<int64_t>();
  if (x < lo || x > hi) BadField(path, field, fmt::format("is {}; it must be in {}..{}", x, lo, hi));
  return x;
}

// A finite number in [lo, hi) (hi_open) or [lo, hi].
double DoubleField(const std::filesystem::path& path, const nlohmann::json& j, const std::string& prefix,
                   const char* key, double lo, double hi, bool hi_open) {
  const nlohmann::json& v = Field(path, j, prefix, key);
  const std::string field = prefix + key;
  if (!v.is_number()) BadField(path, field, fmt::format("is {}, not a number", v.dump()));
  const double x = v.get<double>();
  if (!std::isfinite(x) || x < lo || (hi_open ? x >= hi : x > hi)) {
    BadField(path, field, fmt::format("is {}; it must be in [{}, {}{}", v.dump(), lo, hi, hi_open ? ")" : "]"));
  }
  return x;
}

std::string StringField(const std::filesystem::path& path, const nlohmann::json& j, const char* key) {
  const nlohmann::json& v = Field(path, j, "", key);
  if (!v.is_string()) BadField(path, key, fmt::format("is {}, not a string", v.dump()));
  return v.get<std::string>();
}

// Rejects NaN and ±Inf in a tensor read from `path`, naming what it is.
void ExpectFinite(const std::filesystem::path& path, const torch::Tensor& t, const std::string& what) {
  if (const int64_t n = NonFiniteCount(t); n > 0) {
    ThrowInput("{}: {} holds {} NaN or infinite values of {}: the checkpoint is unusable", path.string(), what, n,
               t.numel());
  }
}

}  // namespace

int64_t NonFiniteCount(const torch::Tensor& t) {
  if (!t.is_floating_point()) return 0;
  return (~torch::isfinite(t.detach())).sum().item<int64_t>();
}

std::optional<NonFinite> FirstNonFiniteParameter(torch::nn::Module& model) {
  for (const auto& p : model.named_parameters()) {
    if (const int64_t n = NonFiniteCount(p.value()); n > 0) return NonFinite{p.key(), n};
  }
  return std::nullopt;
}

CheckpointMeta ParseCheckpointMeta(const std::filesystem::path& path, const std::string& meta_json) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(meta_json);
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: damaged checkpoint metadata ({})", path.string(), e.what());
  }
  if (!j.is_object()) ThrowInput("{}: damaged checkpoint metadata (not a JSON object)", path.string());
  if (!j.contains("kind") || !j["kind"].is_string() || j["kind"].get<std::string>() != "handrig-generator") {
    ThrowInput("{}: not a handrig generator checkpoint (kind {})", path.string(),
               j.contains("kind") ? j["kind"].dump() : "missing");
  }
  const nlohmann::json& format = Field(path, j, "", "format");
  if (format.is_number_integer() && format.get<int64_t>() > kCheckpointFormatVersion) {
    ThrowInput("{}: checkpoint format {} is newer than this program's {}", path.string(), format.dump(),
               kCheckpointFormatVersion);
  }
  IntField(path, j, "", "format", 1, kCheckpointFormatVersion);
  CheckpointMeta m;
  m.name = StringField(path, j, "name");
  try {
    CheckName(m.name, "name");
  } catch (const InputError& e) {
    BadField(path, "name", fmt::format("is not a model name ({})", e.what()));
  }
  const std::string rep = StringField(path, j, "representation");
  if (rep != "global" && rep != "local")
    BadField(path, "representation", fmt::format("'{}' is not global or local", rep));
  m.representation = ParseRepresentation(rep);
  const nlohmann::json& d = Field(path, j, "", "denoiser");
  const std::string dp = "denoiser.";
  DenoiserOptions& o = m.denoiser;
  const int D = FeatureCount(m.representation);
  o.features = static_cast<int>(IntField(path, d, dp, "features", D, D));
  o.d_model = static_cast<int>(IntField(path, d, dp, "d_model", 8, 4096));
  if (o.d_model % 2 != 0) BadField(path, dp + "d_model", fmt::format("is {}; it must be even", o.d_model));
  o.heads = static_cast<int>(IntField(path, d, dp, "heads", 1, o.d_model));
  if (o.d_model % o.heads != 0) {
    BadField(path, dp + "heads", fmt::format("is {}; it must divide d_model {}", o.heads, o.d_model));
  }
  o.layers = static_cast<int>(IntField(path, d, dp, "layers", 1, 64));
  o.ff = static_cast<int>(IntField(path, d, dp, "ff", 1, 65536));
  o.dropout = DoubleField(path, d, dp, "dropout", 0.0, 1.0, /*hi_open=*/true);
  o.max_frames = static_cast<int>(IntField(path, d, dp, "max_frames", 2, kMaxDenoiserFrames));
  m.window = static_cast<int>(IntField(path, j, "", "window", 2, o.max_frames));
  m.diffusion_steps =
      static_cast<int>(IntField(path, j, "", "diffusion_steps", kMinDiffusionSteps, kMaxDiffusionSteps));
  m.step = IntField(path, j, "", "step", 0, std::numeric_limits<int64_t>::max());
  m.train_options = Field(path, j, "", "train_options");
  if (!m.train_options.is_object()) BadField(path, "train_options", "is not an object");
  m.metrics = Field(path, j, "", "metrics");
  if (!m.metrics.is_object()) BadField(path, "metrics", "is not an object");
  if (m.metrics.contains("train_seconds")) DoubleField(path, m.metrics, "metrics.", "train_seconds", 0, 1e12, false);
  return m;
}

LoadedCheckpoint LoadCheckpoint(const std::filesystem::path& path, const torch::Device& device) {
  VerifyZipArchive(path, "generator checkpoint");
  LoadedCheckpoint out;
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(path.string());
    c10::IValue meta_value, fp16_value;
    if (!archive.try_read("meta", meta_value) || !meta_value.isString()) {
      ThrowInput("{}: not a handrig generator checkpoint (no meta record)", path.string());
    }
    CheckpointMeta& m = out.meta;
    m = ParseCheckpointMeta(path, meta_value.toStringRef());
    bool fp16 = false;
    if (archive.try_read("fp16", fp16_value)) {
      if (!fp16_value.isBool()) ThrowInput("{}: record 'fp16' is not a boolean", path.string());
      fp16 = fp16_value.toBool();
    }
    // The weights the metadata describes must be in the file: a model is built only when they can be.
    const int64_t weights = m.denoiser.ParameterCount();
    const auto file_bytes = static_cast<int64_t>(std::filesystem::file_size(path));
    if (weights * (fp16 ? 2 : 4) > file_bytes) {
      ThrowInput("{}: the metadata describes {} weights ({}), more than the file's {} hold", path.string(), weights,
                 HumanBytes(static_cast<double>(weights) * (fp16 ? 2 : 4)),
                 HumanBytes(static_cast<double>(file_bytes)));
    }
    c10::IValue mean_value, std_value;
    if (!archive.try_read("mean", mean_value) || !mean_value.isTensor()) {
      ThrowInput("{}: record 'mean' is missing or not a tensor", path.string());
    }
    if (!archive.try_read("stdev", std_value) || !std_value.isTensor()) {
      ThrowInput("{}: record 'stdev' is missing or not a tensor", path.string());
    }
    out.mean = mean_value.toTensor().to(torch::kFloat32);
    out.stdev = std_value.toTensor().to(torch::kFloat32);
    if (out.mean.numel() != m.denoiser.features || out.stdev.numel() != m.denoiser.features) {
      ThrowInput("{}: normalisation statistics have the wrong size", path.string());
    }
    ExpectFinite(path, out.mean, "normalisation record 'mean'");
    ExpectFinite(path, out.stdev, "normalisation record 'stdev'");
    if (const int64_t n = (out.stdev <= 0).sum().item<int64_t>(); n > 0) {
      ThrowInput("{}: normalisation record 'stdev' holds {} values that are not positive", path.string(), n);
    }
    out.mean = out.mean.to(device);
    out.stdev = out.stdev.to(device);
    out.model = Denoiser(m.denoiser);
    torch::NoGradGuard no_grad;
    for (auto& p : out.model->named_parameters()) {
      c10::IValue v;
      if (!archive.try_read("w." + p.key(), v) || !v.isTensor()) {
        ThrowInput("{}: weight '{}' is missing", path.string(), p.key());
      }
      const auto t = v.toTensor();
      if (t.sizes() != p.value().sizes()) ThrowInput("{}: weight '{}' has the wrong shape", path.string(), p.key());
      if (!t.is_floating_point()) ThrowInput("{}: weight '{}' is not floating-point", path.string(), p.key());
      const auto w = t.to(torch::kFloat32);
      ExpectFinite(path, w, fmt::format("weight '{}'", p.key()));
      p.value().copy_(w);
    }
    out.model->to(device);
  } catch (const c10::Error& e) {
    ThrowInput("{}: cannot read the checkpoint ({})", path.string(), e.what_without_backtrace());
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: damaged checkpoint metadata ({})", path.string(), e.what());
  }
  return out;
}

void LoadOptimizerState(const std::filesystem::path& path, torch::optim::Optimizer* optimizer) {
  VerifyZipArchive(path, "resume file");
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(path.string());
    torch::serialize::InputArchive opt;
    if (!archive.try_read("optimizer", opt))
      ThrowInput("{}: holds no optimizer state (not a resume file)", path.string());
    optimizer->load(opt);
  } catch (const c10::Error& e) {
    ThrowInput("{}: cannot read the optimizer state ({})", path.string(), e.what_without_backtrace());
  }
  // AdamW's moments (the optimizer training uses): a NaN there makes every later step NaN.
  int64_t index = 0;
  for (const auto& [key, state] : optimizer->state()) {
    if (const auto* s = dynamic_cast<const torch::optim::AdamWParamState*>(state.get())) {
      for (const auto& [what, t] : {std::pair<const char*, torch::Tensor>{"exp_avg", s->exp_avg()},
                                    {"exp_avg_sq", s->exp_avg_sq()},
                                    {"max_exp_avg_sq", s->max_exp_avg_sq()}}) {
        if (t.defined()) ExpectFinite(path, t, fmt::format("optimizer state '{}' of parameter {}", what, index));
      }
    }
    ++index;
  }
}

torch::Device ParseDevice(const std::string& name) {
  if (name == "cpu") return torch::kCPU;
  if (name == "cuda") {
    if (!torch::cuda::is_available()) ThrowInput("--device cuda: this libtorch has no CUDA or no GPU is present");
    return torch::kCUDA;
  }
  ThrowInput("--device: '{}' is not cpu or cuda", name);
}

}  // namespace handrig
