#include <torch/torch.h>

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "capture/synth/synth_corpus.h"
#include "core/catalog.h"
#include "core/error.h"
#include "generation/eval_stage.h"
#include "generation/model.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

int Eval(std::vector<std::string> args) {
  args.insert(args.begin(), {"handrig-generate", "eval"});
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  return RunGenerateEval(static_cast<int>(argv.size()), argv.data());
}

// A corpus (12 training, 6 held-out sequences of 40 frames) and a tiny extractor trained by the command.
struct Fixture {
  test::TempDir dir;
  std::string db = (dir / "corpus.db").string();
  std::string fe = (dir / "fe.pt").string();
  Fixture() {
    Catalog catalog(db, OpenMode::kCreate);
    SynthCorpusOptions o;
    o.frames = 40;
    o.session = "train";
    o.sequences = 12;
    WriteSynthCorpus(catalog, o);
    o.session = "held";
    o.sequences = 6;
    o.seed = 2;
    WriteSynthCorpus(catalog, o);
  }
  void TrainExtractor() {
    REQUIRE(Eval({"--catalog",
                  db,
                  "--train-extractor",
                  fe,
                  "--frames",
                  "32",
                  "--stride",
                  "4",
                  "--steps",
                  "40",
                  "--batch",
                  "8",
                  "--extractor-dim",
                  "16",
                  "--extractor-heads",
                  "2",
                  "--extractor-layers",
                  "1",
                  "--extractor-feedforward",
                  "32",
                  "--threads",
                  "2"}) == 0);
  }
};

// An untrained generator checkpoint of the given representation (random weights: a poor but real model).
void WriteUntrainedGenerator(const std::filesystem::path& path, Representation r, int window) {
  torch::manual_seed(5);
  CheckpointMeta meta;
  meta.name = "untrained-" + RepresentationName(r);
  meta.representation = r;
  meta.window = window;
  meta.denoiser.features = FeatureCount(r);
  meta.denoiser.d_model = 32;
  meta.denoiser.layers = 1;
  meta.denoiser.heads = 2;
  meta.denoiser.ff = 64;
  Denoiser model(meta.denoiser);
  SaveCheckpoint(path, meta, model, torch::zeros({FeatureCount(r)}), torch::ones({FeatureCount(r)}), false);
}

}  // namespace

TEST_CASE("eval: --train-extractor stores the extractor and its models row", "[generation][eval]") {
  Fixture f;
  f.TrainExtractor();
  const FeatureExtractor fe = FeatureExtractor::Load(f.fe);
  CHECK(fe.feature_dims() == 16);
  Catalog catalog(f.db, OpenMode::kReadOnly);
  const auto model = catalog.FindModel("fe");
  REQUIRE(model);
  CHECK(model->kind == "feature_extractor");
  CHECK(nlohmann::json::parse(model->metrics_json)["windows"].get<int>() == 12 * 3);
}

TEST_CASE("eval: Real, model and noise rows as Markdown and JSON, noise FID far above real", "[generation][eval]") {
  Fixture f;
  f.TrainExtractor();
  const std::string global = (f.dir / "global.pt").string(), local = (f.dir / "local.pt").string();
  WriteUntrainedGenerator(global, Representation::kGlobal, 32);
  WriteUntrainedGenerator(local, Representation::kLocal, 32);
  const std::string md = (f.dir / "table.md").string(), js = (f.dir / "table.json").string();
  REQUIRE(Eval({"--catalog",
                f.db,
                "--extractor",
                f.fe,
                "--model",
                global,
                "--model",
                local,
                "--label",
                "global",
                "--label",
                "local",
                "--frames",
                "32",
                "--stride",
                "4",
                "--samples",
                "8",
                "--pairs",
                "20",
                "--conditions",
                "3",
                "--penetration-samples",
                "2",
                "--steps",
                "2",
                "--threads",
                "2",
                "--markdown",
                md,
                "--json",
                js}) == 0);
  const auto e = nlohmann::json::parse(test::ReadFile(js));
  const auto& rows = e["rows"];
  REQUIRE(rows.size() == 4);
  CHECK(rows[0]["label"] == "Real (held-out)");
  CHECK(rows[1]["label"] == "global");
  CHECK(rows[2]["label"] == "local");
  CHECK(rows[3]["label"] == "Noise");
  const double real = rows[0]["unconstrained"]["fid"], noise = rows[3]["unconstrained"]["fid"];
  CHECK(noise > 3 * real);
  CHECK(rows[0]["unconstrained"]["nn_distance"]["mean_mm"].get<double>() > 0);
  CHECK(rows[1]["unconstrained"]["samples"] == 8);
  CHECK(rows[1]["unconstrained"]["penetration"]["frames"] == 2 * 32);
  // In-betweening keeps the given first and last 5 frames: the keyframe error is (float) zero.
  CHECK(rows[1]["inbetween"]["keyframe_error_mm"].get<double>() < 0.05);
  CHECK(rows[1]["trajectory"].contains("skipped"));  // trajectory control needs the local representation
  CHECK(rows[2]["trajectory"]["wrist_position_mm"].is_number());
  const std::string table = test::ReadFile(md);
  CHECK_THAT(table, Catch::Contains("| Real (held-out) |"));
  CHECK_THAT(table, Catch::Contains("| Noise |"));
  CHECK_THAT(table, Catch::Contains("Unconstrained FID"));
  Catalog catalog(f.db, OpenMode::kReadOnly);
  bool recorded = false;
  for (const auto& run : catalog.Runs()) recorded |= run.stage == "generate-eval";
  CHECK(recorded);
}

TEST_CASE("eval: bad options and a missing extractor exit 1 naming them", "[generation][eval]") {
  Fixture f;
  CHECK(Eval({"--catalog", f.db, "--extractor", (f.dir / "missing.pt").string()}) == 1);
  CHECK(Eval({"--catalog", f.db, "--samples", "1"}) == 1);
  CHECK(Eval({"--catalog", f.db, "--tasks", "dance"}) == 1);
  CHECK(Eval({"--catalog", f.db, "--model", "a.pt", "--label", "x", "--label", "y"}) == 1);
  CHECK(Eval({"--catalog", f.db, "--train-extractor", (f.dir / "x.pt").string(), "--train-sessions", "nope"}) == 1);
  GenerateEvalOptions o;
  o.pairs = 0;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--pairs"));
}
