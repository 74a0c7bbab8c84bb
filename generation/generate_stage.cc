#include "generation/generate_stage.h"

#include <ATen/Parallel.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "capture/video_io.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/npy.h"
#include "core/paths.h"
#include "generation/dataset.h"
#include "generation/eval_stage.h"
#include "generation/limits.h"
#include "generation/train.h"

namespace handrig {
namespace fs = std::filesystem;

void WriteMotionNpz(const fs::path& path, const float* joints, int F,
                    const std::vector<std::array<HandParams, 2>>& hands) {
  HR_CHECK(static_cast<int>(hands.size()) == F);
  size_t B = 0;
  for (const auto& f : hands) B = std::max({B, f[0].betas.size(), f[1].betas.size()});
  const size_t n = static_cast<size_t>(F) * 2;
  std::vector<float> fit(joints, joints + n * kJointsPerHand * 3), orient(n * 3), pose(n * 45), transl(n * 3),
      betas(n * B, std::numeric_limits<float>::quiet_NaN());
  for (int f = 0; f < F; ++f) {
    for (int h = 0; h < 2; ++h) {
      const HandParams& p = hands[f][h];
      const size_t k = static_cast<size_t>(f) * 2 + h;
      std::copy(p.global_orient.begin(), p.global_orient.end(), orient.begin() + k * 3);
      std::copy(p.hand_pose.begin(), p.hand_pose.end(), pose.begin() + k * 45);
      std::copy(p.translation.begin(), p.translation.end(), transl.begin() + k * 3);
      std::copy(p.betas.begin(), p.betas.end(), betas.begin() + k * B);
    }
  }
  const size_t Fs = static_cast<size_t>(F);
  std::map<std::string, NpyArray> arrays;
  arrays["fit_joints"] = NpyArray::Float32({Fs, 2, kJointsPerHand, 3}, fit);
  arrays["global_orient"] = NpyArray::Float32({Fs, 2, 3}, orient);
  arrays["hand_pose"] = NpyArray::Float32({Fs, 2, 45}, pose);
  arrays["transl"] = NpyArray::Float32({Fs, 2, 3}, transl);
  arrays["betas"] = NpyArray::Float32({Fs, 2, B}, betas);
  std::vector<int64_t> index(F);
  for (int f = 0; f < F; ++f) index[f] = f;
  arrays["frame_index"] = NpyArray::Int64({Fs}, index);
  WriteNpz(path, arrays);
}

void WriteSkeletonVideo(const fs::path& path, const float* joints, int F, double fps) {
  constexpr int kPanel = 320;
  // Views: front (x right, y up), side (z right... looking along -x: -z right, y up), top (x right, z down).
  const int axes[3][2] = {{0, 1}, {2, 1}, {0, 2}};
  const double flip[3][2] = {{1, -1}, {-1, -1}, {1, 1}};
  double lo[3] = {1e9, 1e9, 1e9}, hi[3] = {-1e9, -1e9, -1e9};
  for (size_t i = 0; i < static_cast<size_t>(F) * kFrameJoints; ++i) {
    for (int a = 0; a < 3; ++a)
      lo[a] = std::min(lo[a], double(joints[i * 3 + a])), hi[a] = std::max(hi[a], double(joints[i * 3 + a]));
  }
  double extent = 0.05;
  for (int a = 0; a < 3; ++a) extent = std::max(extent, hi[a] - lo[a]);
  const double scale = 0.85 * kPanel / extent;
  VideoWriterOptions vo;
  vo.codec = "mjpeg";
  vo.fps = fps;
  vo.width = 3 * kPanel;
  vo.height = kPanel;
  vo.channels = 3;
  VideoWriter writer(path, vo);
  const cv::Scalar colour[2] = {cv::Scalar(220, 120, 30), cv::Scalar(40, 60, 220)};  // left blue, right red (BGR)
  const char* names[3] = {"front", "side", "top"};
  for (int f = 0; f < F; ++f) {
    cv::Mat image(kPanel, 3 * kPanel, CV_8UC3, cv::Scalar(250, 250, 250));
    for (int v = 0; v < 3; ++v) {
      auto project = [&](const float* p) {
        const int u = axes[v][0], w = axes[v][1];
        const double cu = 0.5 * (lo[u] + hi[u]), cw = 0.5 * (lo[w] + hi[w]);
        return cv::Point(static_cast<int>(v * kPanel + kPanel / 2 + flip[v][0] * (p[u] - cu) * scale),
                         static_cast<int>(kPanel / 2 + flip[v][1] * (p[w] - cw) * scale));
      };
      for (int h = 0; h < 2; ++h) {
        const float* hand = joints + (static_cast<size_t>(f) * kFrameJoints + h * kJointsPerHand) * 3;
        for (const Bone& b : Bones()) {
          cv::line(image, project(hand + b.parent * 3), project(hand + b.child * 3), colour[h], 2, cv::LINE_AA);
        }
        for (int j = 0; j < kJointsPerHand; ++j)
          cv::circle(image, project(hand + j * 3), 3, colour[h], -1, cv::LINE_AA);
      }
      cv::putText(image, names[v], cv::Point(v * kPanel + 8, 20), cv::FONT_HERSHEY_SIMPLEX, 0.5,
                  cv::Scalar(60, 60, 60));
      if (v > 0) cv::line(image, cv::Point(v * kPanel, 0), cv::Point(v * kPanel, kPanel), cv::Scalar(200, 200, 200));
    }
    writer.Write(image);
  }
  writer.Close();
}

namespace {

int RunModelInfo(const std::string& model, const CommonOptions& common) {
  const Generator g(model);
  const GeneratorInfo& i = g.info();
  fmt::print("model           {}\n", model);
  fmt::print("name            {}\n", i.name);
  fmt::print("representation  {} ({} features per frame)\n", RepresentationName(i.representation), i.features);
  fmt::print("window          {} frames\n", i.window);
  fmt::print("weights         {}\n", i.parameters);
  fmt::print("diffusion       T = {}, cosine schedule\n", i.diffusion_steps);
  fmt::print("trained steps   {}\n", i.train_step);
  fmt::print("options         {}\n", i.options_json);
  fmt::print("metrics         {}\n", i.metrics_json);
  WriteSummaryJson(common.summary_json, {{"model", model},
                                         {"name", i.name},
                                         {"representation", RepresentationName(i.representation)},
                                         {"features", i.features},
                                         {"window", i.window},
                                         {"weights", i.parameters},
                                         {"diffusion_steps", i.diffusion_steps},
                                         {"train_step", i.train_step},
                                         {"options", nlohmann::json::parse(i.options_json)},
                                         {"metrics", nlohmann::json::parse(i.metrics_json)}});
  return 0;
}

struct SampleStageOptions {
  std::string model;
  std::string sequence;
  std::string source = "auto";
  std::string out_dir;
  int videos = 1;
  int threads = 0;
  std::string device = "cpu";
  bool store = true;  // rows in generated_motions
};

int RunSample(const SampleStageOptions& so, const SampleOptions& options, const std::string& task,
              const CommonOptions& common) {
  SampleOptions o = options;
  o.task = ParseTask(task);
  o.Check();
  if (so.videos < 0) ThrowInput("--videos: {} must not be negative", so.videos);
  const int threads = CheckThreads(so.threads, "--threads");
  if (so.threads > 0) at::set_num_threads(threads);
  if (!so.out_dir.empty()) ExpectWritableOutputDirectory(so.out_dir, "--out");  // before any sampling
  const std::string model_path = so.model.empty() ? ShippedGeneratorPath(o.task).string() : so.model;
  const Generator g(model_path, so.device);
  std::unique_ptr<Catalog> catalog;
  if (!common.catalog.empty()) catalog = std::make_unique<Catalog>(common.catalog, OpenMode::kReadWrite);
  TwoHandMotionClip condition;
  if (o.task != GenerationTask::kUnconstrained) {
    if (so.sequence.empty()) ThrowInput("--task {} needs --sequence", task);
    if (!catalog) ThrowInput("--sequence needs --catalog");
    condition = LoadSequenceClip(*catalog, so.sequence, so.source, g.models());
  }
  const SampleResult r = g.Sample(o, o.task == GenerationTask::kUnconstrained ? nullptr : &condition);
  const int S = static_cast<int>(r.joints.size(0)), F = static_cast<int>(r.joints.size(1));
  spdlog::info("{} {} sample(s) of {} frames from {} ({} {} steps) in {:.2f} s", S, task, F, g.info().name, o.sampler,
               o.sampler == "ddpm" ? g.info().diffusion_steps : o.steps, r.seconds);

  const std::string stem = fmt::format("{}_{}_seed{}", g.info().name, task, o.seed);
  std::vector<std::string> files;
  std::vector<int64_t> rows;
  std::optional<model_id_t> model_id;
  if (catalog && so.store) {
    const auto found = catalog->FindModel(g.info().name);
    if (found && found->kind == "generator") {
      model_id = found->id;
    } else {
      ModelInfo m;
      m.name = g.info().name;
      m.kind = "generator";
      m.path = fs::absolute(model_path).string();
      m.options_json = g.info().options_json;
      m.metrics_json = g.info().metrics_json;
      model_id = catalog->AddModel(m);
    }
  }
  auto tx = catalog && so.store ? std::optional<Catalog::Transaction>(catalog->Begin()) : std::nullopt;
  for (int s = 0; s < S; ++s) {
    const float* joints = r.joints[s].data_ptr<float>();
    std::string npz;
    if (!so.out_dir.empty()) {
      npz = (fs::path(so.out_dir) / fmt::format("{}_{:03}.npz", stem, s)).string();
      WriteMotionNpz(npz, joints, F, r.hands[s]);
      files.push_back(npz);
      if (s < so.videos) {
        const std::string video = (fs::path(so.out_dir) / fmt::format("{}_{:03}.mkv", stem, s)).string();
        WriteSkeletonVideo(video, joints, F, 30.0);
        files.push_back(video);
      }
    }
    if (model_id) {
      GeneratedMotion m;
      m.model = *model_id;
      m.task = task;
      m.seed = static_cast<int64_t>(o.seed);
      m.num_frames = F;
      m.joints.assign(joints, joints + static_cast<size_t>(F) * kFrameJoints * 3);
      m.condition_json = nlohmann::json{
          {"sequence", so.sequence},
          {"source", so.source},
          {"sample", s},
          {"count", S},
          {"sampler", o.sampler},
          {"steps", o.sampler == "ddpm" ? g.info().diffusion_steps : o.steps},
          {"frame", o.task == GenerationTask::kUnconstrained ? "aligned" : "world"},
          {"npz", npz},
          {"model_path",
           model_path}}.dump();
      rows.push_back(catalog->AddGeneratedMotion(m));
    }
  }
  if (tx) tx->Commit();
  WriteSummaryJson(common.summary_json, {{"model", model_path},
                                         {"task", task},
                                         {"samples", S},
                                         {"frames", F},
                                         {"sampler", o.sampler},
                                         {"steps", o.steps},
                                         {"seed", o.seed},
                                         {"seconds", r.seconds},
                                         {"generated_motion_ids", rows},
                                         {"files", files}});
  for (const auto& f : files) fmt::print("{}\n", f);
  return 0;
}

}  // namespace

int RunGenerate(int argc, char** argv) {
  // `eval` has options of its own (generation/eval_stage.h).
  if (argc > 1 && std::string(argv[1]) == "eval") return RunGenerateEval(argc, argv);
  CLI::App app{
      "handrig-generate: the two-hand motion diffusion generator (train, sample, info; and eval, whose "
      "options are its own: handrig-generate eval --help)"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);
  app.require_subcommand(1);

  TrainOptions t;
  auto* train = app.add_subcommand("train", "Train a generator on the catalogue's fitted or ground-truth sequences");
  train->add_option("--session", t.data.sessions, "Sessions to train on (repeatable; default every session)");
  train->add_option("--sequence", t.data.sequences, "Only these sequences (repeatable)");
  train->add_option("--source", t.data.source, "auto | fits | ground_truth")->capture_default_str();
  train->add_option("--window", t.data.frames, "Frames per training window N")->capture_default_str();
  train->add_option("--stride", t.data.stride, "Frames between window starts")->capture_default_str();
  train->add_option("--representation", t.representation, "global | local")->capture_default_str();
  train->add_option("--name", t.name, "Model name (the models row)")->capture_default_str();
  train->add_option("--out", t.out, "Checkpoint to write (.pt); the run's resume file is OUT.resume")->required();
  train->add_option("--d-model", t.d_model, "Transformer width")->capture_default_str();
  train->add_option("--layers", t.layers, "Encoder layers")->capture_default_str();
  train->add_option("--heads", t.heads, "Attention heads")->capture_default_str();
  train->add_option("--ff", t.ff, "Feed-forward width")->capture_default_str();
  train->add_option("--dropout", t.dropout, "Dropout")->capture_default_str();
  train->add_option("--diffusion-steps", t.diffusion_steps, "T")->capture_default_str();
  train->add_flag("!--no-x0-loss", t.loss_x0, "Switch off the x0 reconstruction loss");
  train->add_flag("!--no-velocity-loss", t.loss_velocity, "Switch off the joint velocity loss");
  train->add_flag("!--no-interaction-loss", t.loss_interaction, "Switch off the contact potential loss");
  train->add_flag("!--no-shape-loss", t.loss_shape, "Switch off the Shape Loss");
  train->add_option("--w-x0", t.w_x0, "Weight of the x0 loss")->capture_default_str();
  train->add_option("--w-velocity", t.w_velocity, "Weight of the velocity loss")->capture_default_str();
  train->add_option("--w-interaction", t.w_interaction, "Weight of the contact potential loss")->capture_default_str();
  train->add_option("--w-shape", t.w_shape, "Weight of the Shape Loss")->capture_default_str();
  train->add_option("--contact-k", t.contact_k, "Spring constant K of the contact potential (per m²)")
      ->capture_default_str();
  train->add_option("--contact-tau", t.contact_tau, "Contact threshold τ (metres)")->capture_default_str();
  train->add_option("--batch", t.batch, "Windows per step")->capture_default_str();
  train->add_option("--lr", t.lr, "AdamW learning rate")->capture_default_str();
  train->add_option("--weight-decay", t.weight_decay, "AdamW weight decay")->capture_default_str();
  train->add_option("--steps", t.steps, "Total training steps (over resumes)")->capture_default_str();
  train->add_option("--minutes", t.minutes, "Stop this run after this many minutes (0 = no limit)")
      ->capture_default_str();
  train->add_option("--seed", t.seed, "Seed")->capture_default_str();
  train->add_option("--threads", t.threads, "Torch threads (0 = every core)")->capture_default_str();
  train->add_option("--device", t.device, "cpu | cuda")->capture_default_str();
  train->add_option("--checkpoint-minutes", t.checkpoint_minutes, "Checkpoint interval (minutes, 0 = off)")
      ->capture_default_str();
  train->add_option("--checkpoint-steps", t.checkpoint_steps, "Checkpoint every N steps too (0 = off)")
      ->capture_default_str();
  train->add_option("--progress-seconds", t.progress_seconds, "Progress line interval")->capture_default_str();
  train->add_flag("--resume", t.resume, "Continue the run stored in OUT.resume");
  train->add_flag("--fp16", t.fp16, "Store the checkpoint's weights as fp16");

  SampleOptions s;
  SampleStageOptions so;
  std::string task = "unconstrained";
  auto* sample = app.add_subcommand("sample", "Sample motion: unconstrained, in-betweening or trajectory control");
  sample->add_option("--model", so.model,
                     "Checkpoint (default: the shipped handdiffuse_local.pt for trajectory control, "
                     "handdiffuse_global.pt otherwise)");
  sample->add_option("--task", task, "unconstrained | inbetween | trajectory")->capture_default_str();
  sample->add_option("--sequence", so.sequence, "Conditioning sequence (inbetween, trajectory)");
  sample->add_option("--source", so.source, "Conditioning data: auto | fits | ground_truth")->capture_default_str();
  sample->add_option("--count", s.count, "Samples")->capture_default_str();
  sample->add_option("--frames", s.frames, "Frames (0 = the model's window, or the sequence's length when shorter)")
      ->capture_default_str();
  sample->add_option("--seed", s.seed, "Seed")->capture_default_str();
  sample->add_option("--sampler", s.sampler, "ddim | ddpm")->capture_default_str();
  sample->add_option("--steps", s.steps, "DDIM steps")->capture_default_str();
  sample->add_option("--batch", s.batch, "Samples denoised together")->capture_default_str();
  sample->add_option("--out", so.out_dir, "Folder for the NPZ files and videos");
  sample->add_option("--videos", so.videos, "Videos to write (the first N samples)")->capture_default_str();
  sample->add_option("--threads", so.threads, "Torch threads (0 = every core)")->capture_default_str();
  sample->add_option("--device", so.device, "cpu | cuda")->capture_default_str();
  sample->add_flag("!--no-store", so.store, "Do not add the samples to generated_motions");

  std::string info_model;
  auto* info = app.add_subcommand("info", "Show a checkpoint's options, size and training figures");
  info->add_option("--model", info_model, "Checkpoint (default: the shipped model)");

  return RunStage(app, argc, argv, common, [&]() -> int {
    if (*train) {
      if (common.catalog.empty()) ThrowInput("train needs --catalog");
      Catalog catalog(common.catalog, OpenMode::kReadWrite);
      const TrainSummary r = Train(catalog, t);
      WriteSummaryJson(common.summary_json, {{"options", t.ToJson()},
                                             {"start_step", r.start_step},
                                             {"end_step", r.end_step},
                                             {"seconds", r.seconds},
                                             {"steps_per_s", r.steps_per_s},
                                             {"last_loss", r.last_loss},
                                             {"last_losses", r.last_losses},
                                             {"interrupted", r.interrupted},
                                             {"model_id", r.model_id}});
      return r.interrupted ? 130 : 0;
    }
    if (*sample) return RunSample(so, s, task, common);
    if (*info) return RunModelInfo(info_model.empty() ? ShippedGeneratorPath().string() : info_model, common);
    return 1;
  });
}

}  // namespace handrig
