#include <ATen/ATen.h>

#include <catch2/catch.hpp>

#include "capture/synth/synth_corpus.h"
#include "core/catalog.h"
#include "core/error.h"
#include "generation/dataset.h"
#include "generation/feature_extractor.h"
#include "generation/metrics.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

// A small corpus: 16 training and 8 held-out sequences of 48 frames, all four categories.
void WriteCorpus(Catalog& catalog) {
  SynthCorpusOptions o;
  o.frames = 48;
  o.session = "train";
  o.sequences = 16;
  o.seed = 1;
  WriteSynthCorpus(catalog, o);
  o.session = "held";
  o.sequences = 8;
  o.seed = 2;
  WriteSynthCorpus(catalog, o);
}

ExtractorTrainOptions Tiny() {
  ExtractorTrainOptions t;
  t.frames = 40;
  t.stride = 4;
  t.extractor.d_model = 32;
  t.extractor.heads = 2;
  t.extractor.layers = 1;
  t.extractor.feedforward = 64;
  t.extractor.min_crop = 20;
  t.extractor.steps = 120;
  t.extractor.batch = 16;
  t.extractor.threads = 2;
  return t;
}

}  // namespace

TEST_CASE("feature extractor: trains, saves, loads to the same features, noise is far from real motion",
          "[generation][extractor]") {
  test::TempDir dir;
  Catalog catalog(dir / "corpus.db", OpenMode::kCreate);
  WriteCorpus(catalog);
  nlohmann::json report;
  const FeatureExtractor fe = TrainExtractorFromCatalog(catalog, Tiny(), &report);
  INFO(report.dump());
  CHECK(report["windows"].get<int>() == 16 * 3);
  CHECK(report["final_loss"].get<double>() < 0.8 * report["first_loss"].get<double>());
  CHECK(report["validation_loss"].get<double>() < report["first_loss"].get<double>());
  fe.Save(dir / "fe.pt");
  const FeatureExtractor loaded = FeatureExtractor::Load(dir / "fe.pt");
  CHECK(loaded.feature_dims() == 32);
  CHECK(loaded.training_report()["windows"] == report["windows"]);

  MotionWindowOptions wo;
  wo.frames = 40;
  wo.stride = 4;
  wo.sessions = {"held"};
  const MotionWindows held = LoadMotionWindows(catalog, wo);
  wo.sessions = {"train"};
  const MotionWindows train = LoadMotionWindows(catalog, wo);
  std::vector<TwoHandMotionClip> held_clips, train_clips;
  for (int64_t i = 0; i < held.count(); ++i) held_clips.push_back(held.Clip(i));
  for (int64_t i = 0; i < train.count(); ++i) train_clips.push_back(train.Clip(i));
  const HandModels models = StandinHandModels();
  const at::Tensor a = fe.Features(held_clips, models), b = loaded.Features(held_clips, models);
  REQUIRE(a.sizes() == b.sizes());
  CHECK(a.size(1) == 32);
  CHECK(at::equal(a, b));                                // the stored weights are the trained ones
  CHECK(at::equal(a, fe.Features(held_clips, models)));  // deterministic
  // Shorter clips are accepted too.
  std::vector<TwoHandMotionClip> short_clips = {held_clips[0]};
  short_clips[0].frames = 25;
  short_clips[0].joints.resize(25 * kFrameJoints * 3);
  short_clips[0].hands.resize(25);
  CHECK(fe.Features(short_clips, models).size(0) == 1);

  const at::Tensor train_features = fe.Features(train_clips, models);
  const double real = Fid(a, train_features);
  CHECK(Fid(train_features, train_features) == Approx(0.0).margin(1e-6));
  at::Generator g = at::detail::createCPUGenerator(3);
  const at::Tensor noise = fe.FeaturesOfEncoded(
      at::randn({held.count(), 40, kGlobalFeatures}, g, at::kFloat) * fe.channel_std() + fe.channel_mean());
  const double noisy = Fid(noise, train_features);
  std::printf("feature extractor (tiny): FID held-out %.3f, noise %.3f; loss %.3f -> %.3f\n", real, noisy,
              report["first_loss"].get<double>(), report["final_loss"].get<double>());
  CHECK(noisy > 3 * real);
}

TEST_CASE("feature extractor: a missing, damaged or foreign file is refused naming it", "[generation][extractor]") {
  test::TempDir dir;
  CHECK_THROWS_WITH(FeatureExtractor::Load(dir / "none.pt"), Catch::Contains("none.pt"));
  test::WriteFile(dir / "bad.pt", "not a torch archive");
  CHECK_THROWS_AS(FeatureExtractor::Load(dir / "bad.pt"), InputError);
  CHECK_THROWS_WITH(FeatureExtractor::Load(dir / "bad.pt"), Catch::Contains("bad.pt"));
  FeatureExtractorOptions o;
  o.heads = 5;  // does not divide 64
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--extractor-heads"));
}
