#include "core/catalog.h"
#include "core/error.h"
#include "generation/dataset.h"
#include "generation/generator.h"
#include "generation/model.h"
#include "generation/train.h"
#include "motion_fixture.h"
#include "tests/test_util.h"

// libtorch brings glog's CHECK macro: Catch's must win.
#undef CHECK
#include <catch2/catch.hpp>

namespace handrig {
namespace {

TEST_CASE("the cosine schedule matches its closed form", "[diffusion]") {
  const CosineSchedule s(1000);
  REQUIRE(s.betas.size(0) == 1000);
  const double* ac = s.alphas_cumprod.data_ptr<double>();
  const double* b = s.betas.data_ptr<double>();
  for (int t = 0; t < 1000; ++t) {
    CHECK(b[t] > 0);
    CHECK(b[t] <= 0.999);
    if (t > 0) CHECK(ac[t] < ac[t - 1]);
  }
  // Until the 0.999 cap bites (only the last step), ᾱ_t is exactly the closed form at step t + 1.
  for (int t : {0, 1, 10, 250, 500, 750, 990, 998}) {
    CHECK(ac[t] == Approx(CosineSchedule::AlphaBarClosedForm(t + 1, 1000)).epsilon(1e-9));
  }
  CHECK(ac[0] == Approx(1.0).margin(1e-3));
  CHECK(ac[999] < 1e-6);
  // The closed form's own values: ᾱ(T/2) = cos²((0.5 + 0.008)/1.008 · π/2) / cos²(0.008/1.008 · π/2).
  const double half =
      std::pow(std::cos((0.5 + 0.008) / 1.008 * M_PI / 2), 2) / std::pow(std::cos(0.008 / 1.008 * M_PI / 2), 2);
  CHECK(CosineSchedule::AlphaBarClosedForm(500, 1000) == Approx(half).epsilon(1e-12));
}

// Two hands as [1, 1, 42, 3] joints: the left hand's clip joints and the right hand moved by `offset`.
torch::Tensor HandsApart(const TwoHandMotionClip& clip, double dx) {
  auto j = torch::from_blob(const_cast<float*>(clip.joints.data()), {1, 1, kFrameJoints, 3}, torch::kFloat32)
               .clone()
               .to(torch::kFloat64);
  // Put the right hand on the left one (same joints mirrored copy is not needed: overlap is what counts).
  auto left = j.slice(2, 0, 21);
  auto right = left.clone();
  right.select(3, 0).add_(dx);
  return torch::cat({left, right}, 2);
}

TEST_CASE("the Interaction Loss is zero far apart, positive when hands interpenetrate, and its gradient is right",
          "[losses]") {
  const TwoHandMotionClip clip = test::SyntheticClip(2, 3);
  const auto far = HandsApart(clip, 0.5), far2 = HandsApart(clip, 0.6);
  CHECK(InteractionLoss(far, far2, 2000, 0.02).item<double>() == 0.0);
  // Prediction: the right hand inside the left (1 cm apart); truth: far apart.
  const auto inside = HandsApart(clip, 0.01);
  const double l = InteractionLoss(inside, far, 2000, 0.02).item<double>();
  CHECK(l > 0);
  // Identical prediction and truth in contact: zero.
  CHECK(InteractionLoss(inside, inside, 2000, 0.02).item<double>() == Approx(0).margin(1e-15));
  // A penetration on the other side (same distances, opposite directions) costs more than the same
  // distances on the truth's side: the direction term.
  const auto left_side = HandsApart(clip, -0.012), right_side = HandsApart(clip, 0.012);
  const auto truth = HandsApart(clip, 0.015);
  CHECK(InteractionLoss(left_side, truth, 2000, 0.02).item<double>() >
        InteractionLoss(right_side, truth, 2000, 0.02).item<double>());

  // Gradient against central finite differences (float64).
  auto x = HandsApart(clip, 0.008).requires_grad_(true);
  const auto gt = HandsApart(clip, 0.015);
  auto loss = InteractionLoss(x, gt, 2000, 0.02);
  loss.backward();
  const auto grad = x.grad().clone();
  double max_grad = 0;
  for (int j : {0, 4, 8, 12, 25, 29, 33, 41}) {
    for (int c = 0; c < 3; ++c) {
      const double h = 1e-7;
      auto xp = x.detach().clone(), xm = x.detach().clone();
      xp[0][0][j][c] += h;
      xm[0][0][j][c] -= h;
      const double fd =
          (InteractionLoss(xp, gt, 2000, 0.02).item<double>() - InteractionLoss(xm, gt, 2000, 0.02).item<double>()) /
          (2 * h);
      const double an = grad[0][0][j][c].item<double>();
      max_grad = std::max(max_grad, std::abs(an));
      CHECK(an == Approx(fd).epsilon(1e-4).margin(1e-6));
    }
  }
  CHECK(max_grad > 1e-3);  // the check above compared non-trivial gradients
}

TEST_CASE("the Interaction Loss equals its pairwise definition over the 25 x 25 contact points", "[losses]") {
  // The definition written out: the difference vectors of every left-right pair.
  auto pairwise = [](const torch::Tensor& pred, const torch::Tensor& gt, double K, double tau) {
    auto pairs = [](const torch::Tensor& j) {
      auto c = ContactPoints(j);
      return c.select(2, 0).unsqueeze(3) - c.select(2, 1).unsqueeze(2);  // [B, F, 25, 25, 3]
    };
    auto dp = pairs(pred), dg = pairs(gt);
    auto np = dp.norm(2, -1), ng = dg.norm(2, -1);
    auto pp = 0.5 * K * torch::relu(tau - np).pow(2), pg = 0.5 * K * torch::relu(tau - ng).pow(2);
    auto cos = (dp * dg).sum(-1) / (np * ng);
    return (torch::abs(pp - pg) * (1.0 + 0.5 * (1.0 - cos))).mean();
  };
  const TwoHandMotionClip clip = test::SyntheticClip(3, 12);
  torch::manual_seed(3);
  for (double dx : {0.005, 0.012, 0.03}) {
    auto pred = HandsApart(clip, dx) + 0.003 * torch::randn({1, 1, kFrameJoints, 3}, torch::kFloat64);
    auto gt = HandsApart(clip, dx + 0.004);
    const double a = InteractionLoss(pred, gt, 2000, 0.02).item<double>();
    const double b = pairwise(pred, gt, 2000, 0.02).item<double>();
    INFO("hands " << dx << " m apart: " << a << " against " << b);
    CHECK(a == Approx(b).epsilon(1e-6).margin(1e-12));
    if (dx < 0.02) CHECK(b > 0);
  }
}

TEST_CASE("the Shape Loss is zero for equal hands matching the truth and grows with a wrong bone", "[losses]") {
  const TwoHandMotionClip clip = test::SyntheticClip(2, 4);
  const auto j = HandsApart(clip, 0.3);
  CHECK(ShapeLoss(j, j).item<double>() == Approx(0).margin(1e-6));
  auto longer = j.clone();
  longer[0][0][21 + 8] += torch::tensor({0.0, 0.01, 0.0}, torch::kFloat64);  // right index tip 1 cm off
  CHECK(ShapeLoss(longer, j).item<double>() > 0.01);
}

TEST_CASE("joints decoded in libtorch equal DecodeMotion's for both representations", "[losses]") {
  const HandModels models = StandinHandModels();
  const TwoHandMotionClip clip = test::SyntheticClip(40, 9);
  const TwoHandMotionClip aligned = ApplyAlignment(clip, ComputeAlignment(clip, models), models);
  for (const Representation r : {Representation::kLocal, Representation::kGlobal}) {
    std::vector<float> x = EncodeMotion(r, aligned);
    auto t = torch::from_blob(x.data(), {1, 40, FeatureCount(r)}, torch::kFloat32).clone();
    auto j = JointsOfFeatures(r, t).contiguous();
    const float* p = j.data_ptr<float>();
    double m = 0;
    for (size_t i = 0; i < aligned.joints.size(); ++i) m = std::max(m, std::abs(double(p[i]) - aligned.joints[i]));
    CHECK(m < 1e-5);
  }
}

TEST_CASE("the denoiser's encoder layers start with different weights and keep the input's shape", "[denoiser]") {
  DenoiserOptions o;
  o.features = kLocalFeatures;
  o.d_model = 32;
  o.layers = 3;
  o.heads = 4;
  o.ff = 64;
  torch::manual_seed(1);
  Denoiser d(o);
  std::map<std::string, torch::Tensor> w;
  for (const auto& p : d->named_parameters()) w[p.key()] = p.value();
  const auto a = w.at("encoder.layers.0.linear1.weight"), b = w.at("encoder.layers.1.linear1.weight");
  CHECK_FALSE(torch::allclose(a, b));
  auto x = torch::randn({2, 10, kLocalFeatures});
  auto t = torch::tensor({3, 900}, torch::kLong);
  CHECK(d->forward(x, t).sizes() == x.sizes());
}

TEST_CASE("the denoiser embeds any diffusion step and refuses a positional table it cannot build", "[denoiser]") {
  DenoiserOptions o;
  o.features = 12;
  o.d_model = 16;
  o.layers = 1;
  o.heads = 2;
  o.ff = 16;
  o.max_frames = 64;
  torch::manual_seed(2);
  Denoiser d(o);
  // Steps beyond the 65 positional rows: the timestep embedding once read them from that table (and crashed).
  auto x = torch::randn({2, 64, 12});
  CHECK(d->forward(x, torch::tensor({0, 999}, torch::kLong)).sizes() == x.sizes());
  // The timestep sinusoid is the table's row for every step.
  const auto t = torch::tensor({0, 7, 63, 64}, torch::kLong);
  CHECK(torch::allclose(TimestepSinusoid(t, 16), SinusoidTable(65, 16).index_select(0, t), 0, 1e-6));
  CHECK_THROWS_AS(d->forward(torch::randn({1, 65, 12}), torch::tensor({3}, torch::kLong)), Bug);
  for (int bad : {1, kMaxDenoiserFrames + 1}) {
    o.max_frames = bad;
    CHECK_THROWS_AS(o.Check(), InputError);
  }
  TrainOptions train;
  train.out = "unused.pt";
  train.data.frames = kMaxDenoiserFrames + 1;
  CHECK_THROWS_AS(train.Check(), InputError);
}

// Mean over frames and joints of the joints' standard deviation across the first dimension [N, F, 42, 3].
double Spread(const torch::Tensor& joints) { return joints.std(0).pow(2).sum(-1).sqrt().mean().item<double>(); }

TEST_CASE("a global model with the default loss weights learns past the mean motion, cm-scale weights collapse it",
          "[train]") {
  test::TempDir dir;
  Catalog catalog(dir / "catalog.sqlite", OpenMode::kCreate);
  test::AddSyntheticSession(catalog, "synthC", 8, 48, 31);
  auto train = [&](const std::string& name, double w_velocity, double w_shape) {
    TrainOptions o;
    o.data.frames = 24;
    o.data.stride = 8;
    o.representation = "global";
    o.name = name;
    o.out = (dir / (name + ".pt")).string();
    o.d_model = 64;
    o.layers = 2;
    o.heads = 4;
    o.ff = 128;
    o.dropout = 0.0;
    o.diffusion_steps = 100;
    o.batch = 8;
    o.lr = 1e-3;
    o.steps = 300;
    o.threads = 1;
    o.checkpoint_minutes = 0;
    o.progress_seconds = 1e9;
    o.seed = 4;
    o.w_velocity = w_velocity;
    o.w_shape = w_shape;
    const TrainSummary r = Train(catalog, o);
    return std::make_pair(r.last_losses.at("x0").get<double>(), o.out);
  };
  const TrainOptions defaults;
  const auto [x0_default, model_default] = train("defaults", defaults.w_velocity, defaults.w_shape);
  const auto [x0_cm, model_cm] = train("cm_weights", 1.0, 0.1);
  INFO("x0 loss over the last steps: default weights " << x0_default << ", velocity 1 and shape 0.1 " << x0_cm);
  // Predicting the mean motion scores 1 (normalised features); the old weights kept it there.
  CHECK(x0_default < 0.6);
  CHECK(x0_cm > x0_default + 0.2);

  // Samples from different seeds differ as much as the training windows do (the collapsed model's did not).
  const Generator g(model_default);
  SampleOptions so;
  so.count = 6;
  so.steps = 20;
  const SampleResult r = g.Sample(so);
  MotionWindowOptions wo;
  wo.frames = 24;
  wo.stride = 8;
  const MotionWindows w = LoadMotionWindows(catalog, wo);
  std::vector<float> aligned;
  for (int64_t k = 0; k < w.count(); ++k) {
    const TwoHandMotionClip c = w.Clip(k);
    const auto a = ApplyAlignment(c, ComputeAlignment(c, g.models()), g.models());
    aligned.insert(aligned.end(), a.joints.begin(), a.joints.end());
  }
  const double real = Spread(torch::from_blob(aligned.data(), {w.count(), 24, kFrameJoints, 3}, torch::kFloat32));
  const double sampled = Spread(r.joints);
  INFO("joint spread across samples " << sampled << " m, across training windows " << real << " m");
  CHECK(sampled > 0.3 * real);
}

// A catalogue with a few short synthetic sequences and a tiny model trained on it, shared by the tests.
struct TinyModel {
  test::TempDir dir;
  std::filesystem::path catalog_path, model_path, untrained_path;
  std::vector<std::string> sequences;
  TrainSummary summary;
  double first_loss = 0;
};

const TinyModel& Tiny(Representation r) {
  static std::map<Representation, std::unique_ptr<TinyModel>> models;
  auto& m = models[r];
  if (m) return *m;
  m = std::make_unique<TinyModel>();
  m->catalog_path = m->dir / "catalog.sqlite";
  Catalog catalog(m->catalog_path, OpenMode::kCreate);
  m->sequences = test::AddSyntheticSession(catalog, "synthA", 1, 32, 21);
  TrainOptions o;
  o.data.frames = 24;
  o.data.stride = 8;
  o.representation = RepresentationName(r);
  o.name = "tiny_" + RepresentationName(r);
  o.out = (m->dir / "tiny.pt").string();
  o.d_model = 64;
  o.layers = 2;
  o.heads = 4;
  o.ff = 128;
  o.dropout = 0.0;
  o.diffusion_steps = 100;
  o.batch = 4;
  o.lr = 1e-3;
  o.steps = 1;
  o.threads = 1;
  o.checkpoint_minutes = 0;
  o.progress_seconds = 1e9;
  o.seed = 5;
  m->first_loss = Train(catalog, o).last_loss;
  m->untrained_path = m->dir / "untrained.pt";
  std::filesystem::copy_file(o.out, m->untrained_path);
  o.resume = true;
  // The local model only serves the trajectory test, which needs no quality.
  o.steps = r == Representation::kGlobal ? 800 : 100;
  m->summary = Train(catalog, o);
  m->model_path = o.out;
  return *m;
}

// Mean joint distance (m) of each sample to its nearest training window, aligned as the model sees them.
std::vector<double> NearestWindow(const TinyModel& m, const std::filesystem::path& model) {
  const Generator g(model);
  SampleOptions so;
  so.count = 4;
  so.steps = 20;
  const SampleResult r = g.Sample(so);
  Catalog catalog(m.catalog_path, OpenMode::kReadOnly);
  MotionWindowOptions wo;
  wo.frames = 24;
  wo.stride = 8;
  const MotionWindows w = LoadMotionWindows(catalog, wo);
  std::vector<float> aligned;
  for (int64_t k = 0; k < w.count(); ++k) {
    const TwoHandMotionClip c = w.Clip(k);
    const auto a = ApplyAlignment(c, ComputeAlignment(c, g.models()), g.models());
    aligned.insert(aligned.end(), a.joints.begin(), a.joints.end());
  }
  auto train = torch::from_blob(aligned.data(), {w.count(), 24, kFrameJoints, 3}, torch::kFloat32);
  std::vector<double> out;
  for (int s = 0; s < 4; ++s) {
    auto d = (train - r.joints[s].unsqueeze(0)).pow(2).sum(-1).sqrt().mean({1, 2});
    out.push_back(d.min().item<double>());
  }
  return out;
}

TEST_CASE("a tiny model overfits a tiny set", "[train]") {
  const TinyModel& m = Tiny(Representation::kGlobal);
  INFO("first loss " << m.first_loss << ", last " << m.summary.last_loss);
  CHECK(m.summary.end_step == 800);
  CHECK(m.summary.last_loss < 0.25 * m.first_loss);
  // Its samples reproduce the two training windows it memorised; the untrained model's do not.
  const auto before = NearestWindow(m, m.untrained_path), after = NearestWindow(m, m.model_path);
  for (int s = 0; s < 4; ++s) {
    INFO("sample " << s << ": nearest training window " << after[s] << " m, untrained " << before[s] << " m");
    CHECK(after[s] < 0.04);
    CHECK(after[s] < 0.25 * before[s]);
  }
}

TEST_CASE("sampling is deterministic by seed", "[sample]") {
  const TinyModel& m = Tiny(Representation::kGlobal);
  const Generator g(m.model_path);
  SampleOptions so;
  so.count = 3;
  so.steps = 10;
  so.seed = 42;
  const SampleResult a = g.Sample(so), b = g.Sample(so);
  CHECK(torch::equal(a.joints, b.joints));
  so.seed = 43;
  const SampleResult c = g.Sample(so);
  CHECK_FALSE(torch::allclose(a.joints, c.joints));
  so.sampler = "ddpm";
  so.seed = 42;
  CHECK(torch::equal(g.Sample(so).joints, g.Sample(so).joints));
  REQUIRE(a.hands.size() == 3);
  REQUIRE(a.hands[0].size() == 24);
}

TEST_CASE("in-betweening keeps the first and last 5 frames exactly, in the sequence's world frame", "[sample]") {
  const TinyModel& m = Tiny(Representation::kGlobal);
  const Generator g(m.model_path);
  // A sequence the model has not seen, shorter than its window.
  const TwoHandMotionClip source = test::SyntheticClip(20, 77);
  SampleOptions so;
  so.task = GenerationTask::kInbetween;
  so.count = 2;
  so.steps = 10;
  const SampleResult r = g.Sample(so, &source);
  REQUIRE(r.joints.size(1) == 20);
  for (int s = 0; s < 2; ++s) {
    for (int f : {0, 1, 2, 3, 4, 15, 16, 17, 18, 19}) {
      for (int j = 0; j < kFrameJoints; ++j) {
        for (int c = 0; c < 3; ++c) REQUIRE(r.joints[s][f][j][c].item<float>() == source.joint(f, j)[c]);
      }
      CHECK(r.hands[s][f][1].global_orient == source.hands[f][1].global_orient);
    }
    // The frames between come from the model, near the key frames (world frame, not the aligned one).
    const double gap = (r.joints[s][10] - torch::from_blob(const_cast<float*>(source.joint(10, 0)), {kFrameJoints, 3}))
                           .abs()
                           .max()
                           .item<double>();
    CHECK(gap < 0.5);
  }
  so.frames = 0;
  const TwoHandMotionClip too_short = test::SyntheticClip(10, 78);
  CHECK_THROWS_AS(g.Sample(so, &too_short), InputError);
  CHECK_THROWS_AS(g.Sample(so, nullptr), InputError);
}

TEST_CASE("trajectory control follows the given wrists' root velocities", "[sample]") {
  const TinyModel& m = Tiny(Representation::kLocal);
  const Generator g(m.model_path);
  const TwoHandMotionClip source = test::SyntheticClip(18, 91);
  SampleOptions so;
  so.task = GenerationTask::kTrajectory;
  so.count = 2;
  so.steps = 10;
  const SampleResult r = g.Sample(so, &source);
  REQUIRE(r.joints.size(1) == 18);
  const HandModels models = g.models();
  const auto a = ComputeAlignment(source, models);
  const auto src = EncodeMotion(Representation::kLocal, ApplyAlignment(source, a, models));
  for (int s = 0; s < 2; ++s) {
    TwoHandMotionClip out;
    out.frames = 18;
    out.joints.assign(r.joints[s].data_ptr<float>(), r.joints[s].data_ptr<float>() + 18 * kFrameJoints * 3);
    out.hands = r.hands[s];
    // Wrist positions (integrated root linear velocities) match the source's in its world frame.
    for (int f = 0; f < 18; ++f) {
      for (int h = 0; h < 2; ++h) {
        for (int c = 0; c < 3; ++c) CHECK(out.joint(f, h * 21)[c] == Approx(source.joint(f, h * 21)[c]).margin(2e-4));
      }
    }
    // The root angular and linear velocities of the sample, re-encoded, are the source's.
    const auto x = EncodeMotion(Representation::kLocal, ApplyAlignment(out, a, models));
    for (int f = 0; f < 18; ++f) {
      for (int c : TrajectoryChannels())
        CHECK(x[f * kLocalFeatures + c] == Approx(src[f * kLocalFeatures + c]).margin(2e-3));
    }
  }
  // The global representation has no root velocities to follow.
  const Generator global(Tiny(Representation::kGlobal).model_path);
  CHECK_THROWS_AS(global.Sample(so, &source), InputError);
}

TEST_CASE("training records every option in the checkpoint and the models row", "[train]") {
  const TinyModel& m = Tiny(Representation::kGlobal);
  Catalog catalog(m.catalog_path, OpenMode::kReadOnly);
  const auto row = catalog.FindModel("tiny_global");
  REQUIRE(row);
  CHECK(row->kind == "generator");
  const auto opts = nlohmann::json::parse(row->options_json);
  for (const char* key : {"data", "representation", "d_model", "layers", "heads", "ff", "dropout", "diffusion_steps",
                          "losses", "batch", "lr", "weight_decay", "steps", "seed", "threads"}) {
    CHECK(opts.contains(key));
  }
  CHECK(opts["losses"]["interaction"] == true);
  CHECK(nlohmann::json::parse(row->metrics_json)["step"] == 800);
  const Generator g(m.model_path);
  CHECK(nlohmann::json::parse(g.info().options_json) == opts);
  CHECK(g.info().train_step == 800);
  CHECK(g.info().window == 24);
}

}  // namespace
}  // namespace handrig
