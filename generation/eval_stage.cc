#include "generation/eval_stage.h"

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <thread>

#include "core/cli.h"
#include "core/error.h"
#include "generation/dataset.h"
#include "generation/generator.h"
#include "generation/limits.h"
#include "generation/metrics.h"

namespace handrig {

namespace fs = std::filesystem;

void GenerateEvalOptions::Check() const {
  if (train_sessions.empty()) ThrowInput("--train-sessions: at least one session is needed");
  if (test_sessions.empty()) ThrowInput("--test-sessions: at least one session is needed");
  if (!labels.empty() && labels.size() != models.size())
    ThrowInput("--label: {} labels for {} models (give one per --model, or none)", labels.size(), models.size());
  if (extractor.empty()) ThrowInput("--extractor: a feature extractor file is required");
  if (frames != 0 && (frames < 11 || frames > 4096)) ThrowInput("--frames: {} is outside 11..4096 (or 0)", frames);
  if (stride < 1) ThrowInput("--stride: {} must be >= 1", stride);
  if (samples < 2) ThrowInput("--samples: {} must be >= 2 (FID needs a covariance)", samples);
  if (pairs < 1) ThrowInput("--pairs: {} must be >= 1", pairs);
  if (conditions < 2) ThrowInput("--conditions: {} must be >= 2", conditions);
  if (penetration_samples < 0) ThrowInput("--penetration-samples: {} must be >= 0", penetration_samples);
  if (reference_windows < 0) ThrowInput("--reference-windows: {} must be >= 0", reference_windows);
  for (const auto& t : tasks) ParseTask(t);
  if (sampler != "ddim" && sampler != "ddpm") ThrowInput("--sampler: '{}' is not ddim or ddpm", sampler);
  if (steps < 1) ThrowInput("--steps: {} must be >= 1", steps);
  if (batch < 1) ThrowInput("--batch: {} must be >= 1", batch);
  if (device != "cpu" && device != "cuda") ThrowInput("--device: '{}' is not cpu or cuda", device);
  CheckThreads(threads, "--threads");
}

namespace {

std::vector<TwoHandMotionClip> ClipsOf(const MotionWindows& w, int64_t limit = -1) {
  const int64_t n = limit < 0 ? w.count() : std::min(limit, w.count());
  std::vector<TwoHandMotionClip> clips;
  clips.reserve(n);
  for (int64_t i = 0; i < n; ++i) clips.push_back(w.Clip(i));
  return clips;
}

std::vector<TwoHandMotionClip> ClipsOf(const SampleResult& r) {
  const auto joints = r.joints.to(at::kFloat).contiguous();
  const int64_t S = joints.size(0), F = joints.size(1);
  HR_CHECK(static_cast<int64_t>(r.hands.size()) == S, "{} samples with {} hand parameter sets", S, r.hands.size());
  std::vector<TwoHandMotionClip> clips(S);
  for (int64_t s = 0; s < S; ++s) {
    clips[s].frames = static_cast<int>(F);
    const float* p = joints[s].data_ptr<float>();
    clips[s].joints.assign(p, p + F * kFrameJoints * 3);
    clips[s].hands = r.hands[s];
  }
  return clips;
}

// Joints [N, F, 42, 3] of the clips, each aligned at its first frame.
at::Tensor AlignedJoints(const std::vector<TwoHandMotionClip>& clips, const HandModels& models) {
  const int F = clips.at(0).frames;
  auto out = at::empty({static_cast<int64_t>(clips.size()), F, kFrameJoints, 3}, at::kFloat);
  for (size_t i = 0; i < clips.size(); ++i) {
    const TwoHandMotionClip a = ApplyAlignment(clips[i], ComputeAlignment(clips[i], models), models);
    std::memcpy(out[i].data_ptr<float>(), a.joints.data(), a.joints.size() * sizeof(float));
  }
  return out;
}

at::Tensor WorldJoints(const std::vector<TwoHandMotionClip>& clips) {
  const int F = clips.at(0).frames;
  auto out = at::empty({static_cast<int64_t>(clips.size()), F, kFrameJoints, 3}, at::kFloat);
  for (size_t i = 0; i < clips.size(); ++i)
    std::memcpy(out[i].data_ptr<float>(), clips[i].joints.data(), clips[i].joints.size() * sizeof(float));
  return out;
}

nlohmann::json PenetrationJson(const PenetrationMeter& meter, const std::vector<TwoHandMotionClip>& clips, int limit) {
  if (limit <= 0 || clips.empty()) return nullptr;
  std::vector<std::array<HandParams, 2>> frames;
  for (int i = 0; i < std::min<int>(limit, clips.size()); ++i)
    frames.insert(frames.end(), clips[i].hands.begin(), clips[i].hands.end());
  const PenetrationStats s = meter.Frames(frames);
  return {{"sdf_mm", s.mean_depth_mm},
          {"max_depth_mm", s.mean_max_depth_mm},
          {"frames", s.frames},
          {"frames_penetrating", s.frames_penetrating},
          {"share_penetrating", s.share_penetrating()}};
}

nlohmann::json DistanceJson(const at::Tensor& d_m) {
  return {{"mean_mm", 1000.0 * d_m.mean().item<double>()},
          {"median_mm", 1000.0 * d_m.median().item<double>()},
          {"min_mm", 1000.0 * d_m.min().item<double>()}};
}

std::vector<int> KeyFrames(int frames) {
  std::vector<int> keys;
  for (int f = 0; f < kInbetweenKeyFrames; ++f) keys.push_back(f);
  for (int f = frames - kInbetweenKeyFrames; f < frames; ++f) keys.push_back(f);
  return keys;
}

std::string Cell(const nlohmann::json& row, std::initializer_list<const char*> path, int decimals) {
  const nlohmann::json* j = &row;
  for (const char* key : path) {
    if (!j->is_object() || !j->contains(key)) return "–";
    j = &(*j)[key];
  }
  if (!j->is_number()) return "–";
  return fmt::format("{:.{}f}", j->get<double>(), decimals);
}

}  // namespace

nlohmann::json EvaluateGenerators(const Catalog& catalog, const GenerateEvalOptions& o) {
  o.Check();
  at::set_num_threads(CheckThreads(o.threads, "--threads"));
  const auto t_start = std::chrono::steady_clock::now();
  const FeatureExtractor extractor = FeatureExtractor::Load(o.extractor);
  // Each Diversity pair holds two indices and three rows of features (the two drawn and their difference).
  CheckMemory("--pairs", o.pairs, "pairs", 2 * 8.0 + 3 * 8.0 * extractor.feature_dims(), 0,
              "the feature rows each Diversity draw holds");
  const HandModels models = StandinHandModels();
  const PenetrationMeter meter = PenetrationMeter::Standin();

  std::vector<Generator> generators;
  for (const auto& m : o.models) generators.emplace_back(m, o.device);
  const int F = o.frames > 0 ? o.frames : generators.empty() ? 120 : generators[0].info().window;
  // Before any window is read: what each model's sampling will hold (the samples kept, one batch denoised).
  for (size_t m = 0; m < generators.size(); ++m) {
    const SampleMemory mem = generators[m].SampleBytes(F);
    const int batch = std::min(o.batch, o.samples);
    CheckMemory("--batch", batch, fmt::format("samples of {} frames denoised together", F), mem.per_batch_sample, 0,
                fmt::format("one denoising step of {}, estimated from its size", o.models[m].string()));
    CheckMemory("--samples", o.samples, fmt::format("samples of {} frames", F), mem.per_result,
                batch * mem.per_batch_sample, "the motion kept for the metrics, and one batch being denoised");
  }

  MotionWindowOptions wo;
  wo.source = o.source;
  wo.frames = F;
  wo.stride = o.stride;
  wo.sessions = o.train_sessions;
  const MotionWindows train = LoadMotionWindows(catalog, wo, models);
  wo.sessions = o.test_sessions;
  const MotionWindows test = LoadMotionWindows(catalog, wo, models);
  if (train.count() < 2 || test.count() < 2)
    ThrowInput("eval: {} training and {} held-out windows of {} frames; FID needs at least 2 of each", train.count(),
               test.count(), F);

  // Reference: the training windows (a seeded subset when asked), features and aligned joints.
  std::vector<TwoHandMotionClip> train_clips = ClipsOf(train);
  if (o.reference_windows > 0 && o.reference_windows < static_cast<int>(train_clips.size())) {
    std::mt19937_64 rng(o.seed);
    std::shuffle(train_clips.begin(), train_clips.end(), rng);
    train_clips.resize(o.reference_windows);
  }
  const at::Tensor train_features = extractor.Features(train_clips, models);
  const FeatureStats train_stats = ComputeFeatureStats(train_features);
  const at::Tensor train_joints = AlignedJoints(train_clips, models);
  const std::vector<TwoHandMotionClip> test_clips = ClipsOf(test);
  std::vector<TwoHandMotionClip> condition_clips = test_clips;
  if (static_cast<int>(condition_clips.size()) > o.conditions) condition_clips.resize(o.conditions);
  spdlog::info("eval: {} reference windows and {} held-out windows of {} frames", train_clips.size(), test_clips.size(),
               F);

  const bool want_unconstrained = std::count(o.tasks.begin(), o.tasks.end(), "unconstrained") > 0;
  const bool want_inbetween = std::count(o.tasks.begin(), o.tasks.end(), "inbetween") > 0;
  const bool want_trajectory = std::count(o.tasks.begin(), o.tasks.end(), "trajectory") > 0;
  auto fid_of = [&](const at::Tensor& features) { return FrechetDistance(ComputeFeatureStats(features), train_stats); };

  nlohmann::json rows = nlohmann::json::array();
  {
    const at::Tensor features = extractor.Features(test_clips, models);
    nlohmann::json u = {
        {"fid", fid_of(features)},
        {"diversity", Diversity(features, o.pairs, o.seed)},
        {"samples", test_clips.size()},
        {"penetration", PenetrationJson(meter, test_clips, o.penetration_samples)},
        {"nn_distance", DistanceJson(NearestNeighbourDistance(AlignedJoints(test_clips, models), train_joints))}};
    rows.push_back({{"label", "Real (held-out)"}, {"kind", "real"}, {"unconstrained", u}});
  }

  for (size_t m = 0; m < generators.size(); ++m) {
    const Generator& g = generators[m];
    const auto t0 = std::chrono::steady_clock::now();
    nlohmann::json row = {{"label", o.labels.empty() ? g.info().name : o.labels[m]},
                          {"kind", "model"},
                          {"model", o.models[m].string()},
                          {"representation", RepresentationName(g.info().representation)},
                          {"window", g.info().window},
                          {"train_step", g.info().train_step}};
    SampleOptions so;
    so.frames = F;
    so.seed = o.seed;
    so.sampler = o.sampler;
    so.steps = o.steps;
    so.batch = o.batch;
    if (want_unconstrained) {
      so.task = GenerationTask::kUnconstrained;
      so.count = o.samples;
      const SampleResult r = g.Sample(so);
      const auto clips = ClipsOf(r);
      const at::Tensor features = extractor.Features(clips, models);
      row["unconstrained"] = {
          {"fid", fid_of(features)},
          {"diversity", Diversity(features, o.pairs, o.seed)},
          {"samples", clips.size()},
          {"sampling_seconds", r.seconds},
          {"penetration", PenetrationJson(meter, clips, o.penetration_samples)},
          {"nn_distance", DistanceJson(NearestNeighbourDistance(AlignedJoints(clips, models), train_joints))}};
    }
    auto conditioned = [&](GenerationTask task) {
      so.task = task;
      so.count = 1;
      std::vector<TwoHandMotionClip> clips;
      double seconds = 0;
      for (size_t c = 0; c < condition_clips.size(); ++c) {
        so.seed = o.seed + c;
        const SampleResult r = g.Sample(so, &condition_clips[c]);
        seconds += r.seconds;
        auto one = ClipsOf(r);
        clips.push_back(std::move(one.at(0)));
      }
      so.seed = o.seed;
      const at::Tensor features = extractor.Features(clips, models);
      nlohmann::json j = {{"fid", fid_of(features)},
                          {"diversity", Diversity(features, o.pairs, o.seed)},
                          {"samples", clips.size()},
                          {"sampling_seconds", seconds},
                          {"penetration", PenetrationJson(meter, clips, o.penetration_samples)}};
      return std::make_pair(j, WorldJoints(clips));
    };
    const at::Tensor given = WorldJoints(condition_clips);
    if (want_inbetween) {
      auto [j, joints] = conditioned(GenerationTask::kInbetween);
      j["keyframe_error_mm"] = 1000.0 * KeyframeError(joints, given, KeyFrames(F));
      row["inbetween"] = j;
    }
    if (want_trajectory) {
      if (g.info().representation == Representation::kLocal) {
        auto [j, joints] = conditioned(GenerationTask::kTrajectory);
        const TrajectoryAdherence t = TrajectoryError(joints, given);
        j["wrist_position_mm"] = t.wrist_position_mm;
        j["wrist_velocity_mm_per_frame"] = t.wrist_velocity_mm;
        row["trajectory"] = j;
      } else {
        row["trajectory"] = {{"skipped", "trajectory control needs the local representation"}};
      }
    }
    row["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    spdlog::info("eval: {} done in {:.1f} s", row["label"].get<std::string>(), row["seconds"].get<double>());
    rows.push_back(row);
  }

  if (o.noise) {
    // Noise: every channel of the global representation drawn from N(mean, std) of the extractor's training data.
    at::Generator gen = at::detail::createCPUGenerator(o.seed);
    const int64_t n = std::max<int64_t>(o.samples, 2);
    const at::Tensor z = at::randn({n, F, kGlobalFeatures}, gen, at::kFloat);
    const at::Tensor features = extractor.FeaturesOfEncoded(z * extractor.channel_std() + extractor.channel_mean());
    rows.push_back(
        {{"label", "Noise"},
         {"kind", "noise"},
         {"unconstrained",
          {{"fid", fid_of(features)}, {"diversity", Diversity(features, o.pairs, o.seed)}, {"samples", n}}}});
  }

  nlohmann::json options = {{"train_sessions", o.train_sessions},
                            {"test_sessions", o.test_sessions},
                            {"extractor", o.extractor.string()},
                            {"frames", F},
                            {"stride", o.stride},
                            {"samples", o.samples},
                            {"pairs", o.pairs},
                            {"conditions", o.conditions},
                            {"penetration_samples", o.penetration_samples},
                            {"reference_windows", o.reference_windows},
                            {"tasks", o.tasks},
                            {"sampler", o.sampler},
                            {"steps", o.steps},
                            {"seed", o.seed},
                            {"source", o.source}};
  nlohmann::json models_json = nlohmann::json::array();
  for (const auto& m : o.models) models_json.push_back(m.string());
  options["models"] = models_json;
  nlohmann::json result = {{"options", options},
                           {"reference",
                            {{"windows", train_clips.size()},
                             {"held_out_windows", test_clips.size()},
                             {"conditions", condition_clips.size()},
                             {"frames", F},
                             {"feature_dims", extractor.feature_dims()}}},
                           {"rows", rows}};
  result["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  result["markdown"] = EvaluationMarkdown(result);
  return result;
}

std::string EvaluationMarkdown(const nlohmann::json& e) {
  std::string md =
      "| | Unconstrained FID ↓ | Diversity → | SDF (mm) ↓ | penetrating frames | NN distance (mm) | In-betweening FID "
      "↓ | "
      "keyframe error (mm) ↓ | Trajectory FID ↓ | wrist error (mm) ↓ |\n"
      "|---|---|---|---|---|---|---|---|---|---|\n";
  for (const auto& row : e.at("rows")) {
    const std::string share = Cell(row, {"unconstrained", "penetration", "share_penetrating"}, 3);
    md += fmt::format("| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n", row.at("label").get<std::string>(),
                      Cell(row, {"unconstrained", "fid"}, 3), Cell(row, {"unconstrained", "diversity"}, 2),
                      Cell(row, {"unconstrained", "penetration", "sdf_mm"}, 3),
                      share == "–" ? share : fmt::format("{:.1f} %", 100.0 * std::stod(share)),
                      Cell(row, {"unconstrained", "nn_distance", "mean_mm"}, 1), Cell(row, {"inbetween", "fid"}, 3),
                      Cell(row, {"inbetween", "keyframe_error_mm"}, 2), Cell(row, {"trajectory", "fid"}, 3),
                      Cell(row, {"trajectory", "wrist_position_mm"}, 1));
  }
  const auto& r = e.at("reference");
  md += fmt::format(
      "\nFID against {} training windows of {} frames ({}-dimensional features); Real = {} held-out windows; "
      "in-betweening and trajectory control conditioned on {} held-out windows. SDF: mean penetration depth of "
      "mesh vertices inside the other hand, over frames with penetration.\n",
      r.at("windows").get<int64_t>(), r.at("frames").get<int>(), r.at("feature_dims").get<int>(),
      r.at("held_out_windows").get<int64_t>(), r.at("conditions").get<int64_t>());
  return md;
}

int RunGenerateEval(int argc, char** argv) {
  // Called as `handrig-generate eval ...` (argv[1] == "eval") or with the subcommand already removed.
  std::vector<char*> args(argv, argv + argc);
  if (args.size() > 1 && std::string(args[1]) == "eval") args.erase(args.begin() + 1);
  CLI::App app{
      "handrig-generate eval: FID, Diversity, penetration, nearest-neighbour distance, keyframe error and trajectory "
      "adherence of generators against held-out real motion (docs/generation.md, Evaluation); with --train-extractor, "
      "trains the FID feature extractor instead"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/true);
  GenerateEvalOptions o;
  ExtractorTrainOptions t;
  std::vector<std::string> models, train_sessions = o.train_sessions, test_sessions = o.test_sessions;
  std::string extractor = o.extractor.string(), markdown, json_out, train_extractor;
  app.add_option("--model", models, "Generator checkpoint (repeat for each row)");
  app.add_option("--label", o.labels, "Row name of each --model, in order");
  app.add_option("--train-sessions", train_sessions, "Sessions of the training corpus (FID reference, NN distance)")
      ->capture_default_str();
  app.add_option("--test-sessions", test_sessions, "Sessions of held-out real motion (Real row, conditions)")
      ->capture_default_str();
  app.add_option("--extractor", extractor, "Feature extractor weights")->capture_default_str();
  app.add_option("--source", o.source, "auto | fits | ground_truth")->capture_default_str();
  app.add_option("--frames", o.frames, "Window length (0: the first model's window; with --train-extractor: 120)");
  app.add_option("--stride", o.stride, "Frames between real windows")->capture_default_str();
  app.add_option("--samples", o.samples, "Unconstrained samples per model (MDM: 1000)")->capture_default_str();
  app.add_option("--pairs", o.pairs, "Diversity pairs (MDM: 200)")->capture_default_str();
  app.add_option("--conditions", o.conditions, "Held-out windows conditioning in-betweening and trajectory control")
      ->capture_default_str();
  app.add_option("--penetration-samples", o.penetration_samples, "Sequences per row measured for penetration")
      ->capture_default_str();
  app.add_option("--reference-windows", o.reference_windows, "Training windows in the reference (0: all)")
      ->capture_default_str();
  app.add_option("--tasks", o.tasks, "unconstrained, inbetween, trajectory")->delimiter(',')->capture_default_str();
  app.add_option("--sampler", o.sampler, "ddim | ddpm")->capture_default_str();
  app.add_option("--steps", o.steps, "DDIM steps (with --train-extractor: training steps)");
  app.add_option("--batch", o.batch, "Samples denoised together (with --train-extractor: windows per step)");
  app.add_option("--seed", o.seed, "Seed of sampling, Diversity pairs, noise (and extractor training)")
      ->capture_default_str();
  app.add_flag("!--no-noise", o.noise, "Leave out the noise baseline row");
  app.add_option("--device", o.device, "cpu | cuda")->capture_default_str();
  app.add_option("--threads", o.threads, "Torch threads (0: all cores)")->capture_default_str();
  app.add_option("--markdown", markdown, "Write the table as Markdown here");
  app.add_option("--json", json_out, "Write the evaluation as JSON here");
  app.add_option("--train-extractor", train_extractor,
                 "Train the feature extractor on --train-sessions and write it here");
  app.add_option("--extractor-dim", t.extractor.d_model, "Extractor width (= feature dimensions)")
      ->capture_default_str();
  app.add_option("--extractor-layers", t.extractor.layers, "Extractor encoder (and decoder) layers")
      ->capture_default_str();
  app.add_option("--extractor-heads", t.extractor.heads, "Extractor attention heads")->capture_default_str();
  app.add_option("--extractor-feedforward", t.extractor.feedforward, "Extractor feed-forward width")
      ->capture_default_str();
  app.add_option("--lr", t.extractor.learning_rate, "Extractor learning rate")->capture_default_str();
  return RunStage(app, static_cast<int>(args.size()), args.data(), common, [&]() -> int {
    if (!train_extractor.empty()) {
      t.sessions = train_sessions;
      t.source = o.source;
      t.frames = o.frames > 0 ? o.frames : 120;
      t.stride = o.stride;
      t.extractor.seed = o.seed;
      t.extractor.threads = o.threads;
      if (app.count("--steps")) t.extractor.steps = o.steps;
      if (app.count("--batch")) t.extractor.batch = o.batch;
      t.Check();
      Catalog catalog(common.catalog, OpenMode::kReadWrite);
      nlohmann::json report;
      const FeatureExtractor fe = TrainExtractorFromCatalog(catalog, t, &report);
      fe.Save(train_extractor);
      nlohmann::json options = {
          {"sessions", t.sessions}, {"source", t.source}, {"frames", t.frames}, {"stride", t.stride}};
      options["extractor"] = {{"d_model", t.extractor.d_model},
                              {"heads", t.extractor.heads},
                              {"layers", t.extractor.layers},
                              {"feedforward", t.extractor.feedforward},
                              {"steps", t.extractor.steps},
                              {"batch", t.extractor.batch},
                              {"learning_rate", t.extractor.learning_rate},
                              {"seed", t.extractor.seed}};
      auto tx = catalog.Begin();
      ModelInfo info;
      info.name = fs::path(train_extractor).stem().string();  // a model name: the file's stem
      info.kind = "feature_extractor";
      info.path = train_extractor;
      info.options_json = options.dump();
      info.metrics_json = report.dump();
      catalog.AddModel(info);
      catalog.AddRun({run_id_t(), "generate-train-extractor", std::nullopt, "", options.dump(), report.dump()});
      tx.Commit();
      spdlog::info("feature extractor: {} windows, loss {:.4f} → {:.4f}, validation {}, {:.0f} s → {}",
                   report["windows"].get<int64_t>(), report["first_loss"].get<double>(),
                   report["final_loss"].get<double>(), report["validation_loss"].dump(),
                   report["seconds"].get<double>(), train_extractor);
      WriteSummaryJson(common.summary_json, report);
      return 0;
    }
    o.train_sessions = train_sessions;
    o.test_sessions = test_sessions;
    o.extractor = extractor;
    for (const auto& m : models) o.models.emplace_back(m);
    o.Check();
    Catalog catalog(common.catalog, OpenMode::kReadWrite);
    nlohmann::json result = EvaluateGenerators(catalog, o);
    std::printf("%s", result["markdown"].get<std::string>().c_str());
    if (!markdown.empty()) {
      std::ofstream out(markdown, std::ios::binary);
      out << result["markdown"].get<std::string>();
      if (!out) ThrowInput("{}: cannot write the Markdown table", markdown);
    }
    if (!json_out.empty()) WriteSummaryJson(json_out, result);
    auto tx = catalog.Begin();
    nlohmann::json summary = result;
    summary.erase("markdown");
    catalog.AddRun({run_id_t(), "generate-eval", std::nullopt, "", result["options"].dump(), summary.dump()});
    tx.Commit();
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
