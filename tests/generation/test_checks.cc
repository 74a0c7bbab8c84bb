// Finite numbers only, and files that cannot lie: checkpoints verified on load (every zip entry's CRC, every
// metadata field, every weight finite), training stopped at a non-finite loss, sampling that gives NaN storing
// nothing, and count-like options bounded by what the machine has.
#include <fmt/format.h>

#include <chrono>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include "core/catalog.h"
#include "core/error.h"
#include "generation/feature_extractor.h"
#include "generation/generator.h"
#include "generation/limits.h"
#include "generation/model.h"
#include "generation/train.h"
#include "motion_fixture.h"
#include "tests/test_util.h"

// libtorch brings glog's CHECK macro: Catch's must win.
#undef CHECK
#include <catch2/catch.hpp>

namespace handrig {
namespace {
namespace fs = std::filesystem;

std::string Exe() { return (test::BinDir() / "handrig-generate").string(); }

DenoiserOptions TinyOptions() {
  DenoiserOptions o;
  o.features = kGlobalFeatures;
  o.d_model = 16;
  o.layers = 1;
  o.heads = 2;
  o.ff = 16;
  o.dropout = 0.0;
  return o;
}

CheckpointMeta TinyMeta() {
  CheckpointMeta m;
  m.name = "tiny_checks";
  m.representation = Representation::kGlobal;
  m.window = 16;
  m.diffusion_steps = 100;
  m.denoiser = TinyOptions();
  return m;
}

// A tiny untrained global checkpoint at `path` (with an optimizer state: a resume file, when asked).
void WriteTiny(const fs::path& path, bool resume = false) {
  torch::manual_seed(3);
  Denoiser model(TinyOptions());
  const auto mean = torch::zeros({kGlobalFeatures}), stdev = torch::ones({kGlobalFeatures});
  torch::optim::AdamW optimizer(model->parameters(), torch::optim::AdamWOptions(1e-3));
  SaveCheckpoint(path, TinyMeta(), model, mean, stdev, /*fp16=*/false, resume ? &optimizer : nullptr);
}

// Writes `to` with the records of checkpoint `from`, its metadata JSON passed through `edit_meta` and its
// weights, mean and stdev through `edit` (keys "w.<parameter>", "mean", "stdev"): files SaveCheckpoint
// would refuse to write.
void Rewrite(const fs::path& from, const fs::path& to, const std::function<void(nlohmann::json&)>& edit_meta,
             const std::function<void(std::map<std::string, torch::Tensor>&)>& edit = nullptr) {
  torch::serialize::InputArchive in;
  in.load_from(from.string());
  c10::IValue meta;
  REQUIRE(in.try_read("meta", meta));
  auto j = nlohmann::json::parse(meta.toStringRef());
  std::map<std::string, torch::Tensor> records;
  for (const char* key : {"mean", "stdev"}) {
    c10::IValue v;
    in.read(key, v);
    records[key] = v.toTensor();
  }
  Denoiser shape(DenoiserOptions::FromJson(j.at("denoiser")));
  for (const auto& p : shape->named_parameters()) {
    c10::IValue v;
    in.read("w." + p.key(), v);
    records["w." + p.key()] = v.toTensor().clone();
  }
  if (edit_meta) edit_meta(j);
  if (edit) edit(records);
  torch::serialize::OutputArchive out;
  out.write("meta", c10::IValue(j.dump()));
  out.write("fp16", c10::IValue(false));
  for (const auto& [key, t] : records) out.write(key, t);
  out.save_to(to.string());
}

// The message of the InputError `f` throws ("" when it throws none).
std::string InputErrorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

bool Contains(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

std::string Bytes(const fs::path& path) { return test::ReadFile(path); }

// Flips the lowest bit of the byte at `offset`.
void FlipByte(const fs::path& path, size_t offset) {
  std::string b = Bytes(path);
  REQUIRE(offset < b.size());
  b[offset] = static_cast<char>(b[offset] ^ 0x01);
  test::WriteFile(path, b);
}

TEST_CASE("the denoiser's parameter count from its options equals the model's", "[checks]") {
  for (const int layers : {1, 3}) {
    DenoiserOptions o = TinyOptions();
    o.layers = layers;
    o.ff = 24;
    Denoiser model(o);
    int64_t n = 0;
    for (const auto& p : model->parameters()) n += p.numel();
    CHECK(o.ParameterCount() == n);
  }
}

TEST_CASE("a checkpoint with one NaN or infinite weight is refused naming the file and the parameter", "[checks]") {
  test::TempDir dir;
  const fs::path good = dir / "good.pt", bad = dir / "bad.pt";
  WriteTiny(good);
  REQUIRE_NOTHROW(LoadCheckpoint(good, torch::kCPU));
  const std::string weight = "encoder.layers.0.linear1.weight";
  for (const double value : {std::nan(""), std::numeric_limits<double>::infinity()}) {
    INFO(value);
    Rewrite(good, bad, nullptr, [&](auto& r) { r.at("w." + weight)[3][5] = value; });
    const std::string e = InputErrorOf([&] { LoadCheckpoint(bad, torch::kCPU); });
    INFO(e);
    CHECK(Contains(e, bad.string()));
    CHECK(Contains(e, "'" + weight + "'"));
    CHECK(Contains(e, "1 NaN or infinite"));
  }
  Rewrite(good, bad, nullptr, [&](auto& r) { r.at("stdev")[7] = 0.0; });
  CHECK(Contains(InputErrorOf([&] { LoadCheckpoint(bad, torch::kCPU); }), "'stdev'"));
  Rewrite(good, bad, nullptr, [&](auto& r) { r.at("mean")[0] = std::nan(""); });
  CHECK(Contains(InputErrorOf([&] { LoadCheckpoint(bad, torch::kCPU); }), "'mean'"));

  // SaveCheckpoint never writes NaN weights.
  Denoiser model(TinyOptions());
  {
    torch::NoGradGuard no_grad;
    model->named_parameters()["output.bias"][2] = std::nan("");
  }
  const fs::path refused = dir / "refused.pt";
  const std::string e = InputErrorOf([&] {
    SaveCheckpoint(refused, TinyMeta(), model, torch::zeros({kGlobalFeatures}), torch::ones({kGlobalFeatures}), false);
  });
  CHECK(Contains(e, "'output.bias'"));
  CHECK_FALSE(fs::exists(refused));
  CHECK_FALSE(fs::exists(refused.string() + ".partial"));

  // The command line: exit 1 (not 2), naming the file and the parameter, for info, sample and eval.
  Rewrite(good, bad, nullptr, [&](auto& r) { r.at("w." + weight)[0][0] = std::nan(""); });
  std::string out;
  CHECK(test::Run(fmt::format("{} info --model {}", Exe(), bad.string()), &out) == 1);
  CHECK(Contains(out, weight));
  CHECK(test::Run(fmt::format("{} sample --model {} --count 1 --steps 2 --no-store", Exe(), bad.string()), &out) == 1);
  CHECK(Contains(out, weight));
  { Catalog c(dir / "c.sqlite", OpenMode::kCreate); }
  CHECK(test::Run(fmt::format("{} eval --catalog {} --model {}", Exe(), (dir / "c.sqlite").string(), bad.string()),
                  &out) == 1);
  CHECK(Contains(out, weight));
}

TEST_CASE("a checkpoint or resume file with a flipped byte inside an entry is refused naming the file", "[checks]") {
  test::TempDir dir;
  const fs::path good = dir / "good.pt", resume = dir / "run.pt.resume";
  WriteTiny(good);
  WriteTiny(resume, /*resume=*/true);
  const std::string bytes = Bytes(good);

  SECTION("a digit of the metadata: the window would change from 16 to 17 unseen") {
    const size_t at = bytes.find("\"window\":16");
    REQUIRE(at != std::string::npos);
    const fs::path flipped = dir / "meta_flipped.pt";
    fs::copy_file(good, flipped);
    FlipByte(flipped, at + std::string("\"window\":1").size());  // '6' -> '7'
    const std::string e = InputErrorOf([&] { LoadCheckpoint(flipped, torch::kCPU); });
    INFO(e);
    CHECK(Contains(e, flipped.string()));
    CHECK(Contains(e, "damaged"));
    std::string out;
    CHECK(test::Run(fmt::format("{} info --model {}", Exe(), flipped.string()), &out) == 1);
    CHECK(Contains(out, flipped.string()));
  }
  SECTION("a bit of a weight: the model would load with another value unseen") {
    LoadedCheckpoint c = LoadCheckpoint(good, torch::kCPU);
    const torch::Tensor w = c.model->named_parameters()["input.weight"].contiguous();
    const std::string pattern(reinterpret_cast<const char*>(w.data_ptr<float>()), 16);  // its first 4 floats
    const size_t at = bytes.find(pattern);
    REQUIRE(at != std::string::npos);
    const fs::path flipped = dir / "weight_flipped.pt";
    fs::copy_file(good, flipped);
    FlipByte(flipped, at);  // the lowest mantissa bit of input.weight[0][0]: a finite, plausible value
    const std::string e = InputErrorOf([&] { LoadCheckpoint(flipped, torch::kCPU); });
    INFO(e);
    CHECK(Contains(e, flipped.string()));
    CHECK(Contains(e, "damaged"));
  }
  SECTION("a byte of a resume file's optimizer state") {
    REQUIRE_NOTHROW(LoadCheckpoint(resume, torch::kCPU));
    Denoiser model(TinyOptions());
    torch::optim::AdamW optimizer(model->parameters(), torch::optim::AdamWOptions(1e-3));
    REQUIRE_NOTHROW(LoadOptimizerState(resume, &optimizer));
    // Flip a byte in the middle of the largest stretch past the good checkpoint's size: optimizer records.
    const std::string r = Bytes(resume);
    const fs::path flipped = dir / "flipped.resume";
    fs::copy_file(resume, flipped);
    const size_t at = r.find("optimizer");
    REQUIRE(at != std::string::npos);
    FlipByte(flipped, at + 2);
    CHECK(Contains(InputErrorOf([&] { LoadOptimizerState(flipped, &optimizer); }), flipped.string()));
    CHECK(Contains(InputErrorOf([&] { LoadCheckpoint(flipped, torch::kCPU); }), flipped.string()));
  }
  SECTION("the shipped feature extractor, one bit changed") {
    const fs::path copy = dir / "extractor.pt";
    fs::copy_file(ShippedFeatureExtractorPath(), copy);
    REQUIRE_NOTHROW(FeatureExtractor::Load(copy));
    FlipByte(copy, Bytes(copy).size() / 2);
    const std::string e = InputErrorOf([&] { FeatureExtractor::Load(copy); });
    INFO(e);
    CHECK(Contains(e, copy.string()));
  }
  SECTION("a truncated file") {
    const fs::path cut = dir / "cut.pt";
    test::WriteFile(cut, bytes.substr(0, bytes.size() - 100));
    CHECK(Contains(InputErrorOf([&] { LoadCheckpoint(cut, torch::kCPU); }), cut.string()));
  }
}

TEST_CASE("checkpoint metadata out of range is refused naming the field and the file", "[checks]") {
  test::TempDir dir;
  const fs::path good = dir / "good.pt", bad = dir / "bad.pt";
  WriteTiny(good);
  struct Case {
    std::string field;
    std::function<void(nlohmann::json&)> edit;
  };
  const std::vector<Case> cases = {
      {"diffusion_steps", [](auto& j) { j["diffusion_steps"] = 0; }},
      {"diffusion_steps", [](auto& j) { j["diffusion_steps"] = -3; }},
      {"diffusion_steps", [](auto& j) { j["diffusion_steps"] = 2000000000; }},
      {"diffusion_steps", [](auto& j) { j["diffusion_steps"] = "1000"; }},
      {"window", [](auto& j) { j["window"] = 0; }},
      {"window", [](auto& j) { j["window"] = -16; }},
      {"window", [](auto& j) { j["window"] = 1e30; }},
      {"window", [](auto& j) { j["window"] = 5000; }},  // beyond max_frames 1000
      {"window", [](auto& j) { j.erase("window"); }},
      {"step", [](auto& j) { j["step"] = -1; }},
      {"denoiser.d_model", [](auto& j) { j["denoiser"]["d_model"] = -16; }},
      {"denoiser.heads", [](auto& j) { j["denoiser"]["heads"] = 0; }},
      {"denoiser.heads", [](auto& j) { j["denoiser"]["heads"] = 3; }},
      {"denoiser.layers", [](auto& j) { j["denoiser"]["layers"] = 0; }},
      {"denoiser.ff", [](auto& j) { j["denoiser"]["ff"] = -1; }},
      {"denoiser.dropout", [](auto& j) { j["denoiser"]["dropout"] = 1.5; }},
      {"denoiser.max_frames", [](auto& j) { j["denoiser"]["max_frames"] = 0; }},
      {"denoiser.features", [](auto& j) { j["denoiser"]["features"] = 393; }},
      {"representation", [](auto& j) { j["representation"] = "polar"; }},
      {"name", [](auto& j) { j["name"] = ""; }},
      {"format", [](auto& j) { j["format"] = 0; }},
      {"metrics.train_seconds", [](auto& j) { j["metrics"]["train_seconds"] = -5.0; }},
  };
  for (const Case& c : cases) {
    Rewrite(good, bad, c.edit);
    const std::string e = InputErrorOf([&] { LoadCheckpoint(bad, torch::kCPU); });
    INFO(c.field << ": " << e);
    CHECK(Contains(e, bad.string()));
    CHECK(Contains(e, "'" + c.field + "'"));
  }
  // A model larger than the file holds: refused before it is built.
  Rewrite(good, bad, [](auto& j) {
    j["denoiser"]["d_model"] = 4096;
    j["denoiser"]["layers"] = 64;
    j["denoiser"]["ff"] = 65536;
  });
  CHECK(Contains(InputErrorOf([&] { LoadCheckpoint(bad, torch::kCPU); }), "weights"));

  // The command line: exit 1, not 2 (diffusion_steps 0 and window 0 were exit 2).
  std::string out;
  Rewrite(good, bad, [](auto& j) { j["diffusion_steps"] = 0; });
  CHECK(test::Run(fmt::format("{} info --model {}", Exe(), bad.string()), &out) == 1);
  CHECK(Contains(out, "diffusion_steps"));
  Rewrite(good, bad, [](auto& j) { j["window"] = 0; });
  CHECK(test::Run(fmt::format("{} sample --model {} --no-store --steps 2", Exe(), bad.string()), &out) == 1);
  CHECK(Contains(out, "'window'"));
}

TEST_CASE("float options must be finite, and positive where they must be", "[checks]") {
  auto options = [] {
    TrainOptions o;
    o.out = "x.pt";
    o.threads = 1;
    return o;
  };
  const double nan = std::nan(""), inf = std::numeric_limits<double>::infinity();
  const std::vector<std::pair<std::string, std::function<void(TrainOptions&)>>> cases = {
      {"--lr", [&](auto& o) { o.lr = nan; }},
      {"--lr", [&](auto& o) { o.lr = inf; }},
      {"--lr", [&](auto& o) { o.lr = 0; }},
      {"--lr", [&](auto& o) { o.lr = -1e-4; }},
      {"--weight-decay", [&](auto& o) { o.weight_decay = inf; }},
      {"--dropout", [&](auto& o) { o.dropout = nan; }},
      {"--w-x0", [&](auto& o) { o.w_x0 = inf; }},
      {"--w-interaction", [&](auto& o) { o.w_interaction = nan; }},
      {"--contact-k", [&](auto& o) { o.contact_k = inf; }},
      {"--contact-tau", [&](auto& o) { o.contact_tau = nan; }},
      {"--minutes", [&](auto& o) { o.minutes = inf; }},
      {"--checkpoint-minutes", [&](auto& o) { o.checkpoint_minutes = nan; }},
      {"--progress-seconds", [&](auto& o) { o.progress_seconds = -1; }},
      {"--diffusion-steps", [&](auto& o) { o.diffusion_steps = 2000000000; }},
  };
  REQUIRE_NOTHROW(options().Check());
  for (const auto& [option, edit] : cases) {
    TrainOptions o = options();
    edit(o);
    const std::string e = InputErrorOf([&] { o.Check(); });
    INFO(option << ": " << e);
    CHECK(Contains(e, option));
  }
}

// A small training command on `catalog`, writing `out` (the global representation, a tiny denoiser).
std::string TrainCommand(const fs::path& catalog, const fs::path& out, int steps) {
  return fmt::format(
      "{} train --catalog {} --out {} --window 16 --stride 8 --d-model 32 --layers 2 --heads 2 --ff 64 "
      "--diffusion-steps 100 --batch 4 --steps {} --threads 1 --checkpoint-minutes 0 --progress-seconds 0 "
      "--seed 9 --name nonfinite",
      Exe(), catalog.string(), out.string(), steps);
}

int64_t ModelRows(const fs::path& catalog) {
  Catalog c(catalog, OpenMode::kReadOnly);
  return static_cast<int64_t>(c.Models().size());
}

TEST_CASE("a training run whose loss becomes non-finite stops naming the step and keeps the last checkpoint",
          "[checks][train][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "synthN", 2, 24, 4);
  }
  const fs::path out = dir / "m.pt";
  std::string log;
  REQUIRE(test::Run(TrainCommand(catalog, out, 5), &log) == 0);
  const std::string before = Bytes(out);
  const int64_t rows = ModelRows(catalog);
  fs::remove(out.string() + ".resume");  // a new run to the same --out

  // No checkpoint during the run: the file stays the previous run's, byte for byte.
  const int rc = test::Run(TrainCommand(catalog, out, 50) + " --lr 1e30 --checkpoint-steps 0", &log);
  INFO(log);
  CHECK(rc == 1);
  CHECK(Contains(log, "training stopped at step "));
  CHECK((Contains(log, "the loss is") || Contains(log, "NaN or infinite")));
  CHECK(Bytes(out) == before);
  CHECK(LoadCheckpoint(out, torch::kCPU).meta.step == 5);
  CHECK_FALSE(fs::exists(out.string() + ".resume"));
  CHECK(ModelRows(catalog) == rows);  // no models row for the failed run

  // Checkpoints every step: the last one written holds finite weights of a step before the failure.
  const fs::path every = dir / "every.pt";
  CHECK(test::Run(TrainCommand(catalog, every, 50) + " --lr 1e30 --checkpoint-steps 1", &log) == 1);
  const size_t at = log.find("training stopped at step ");
  REQUIRE(at != std::string::npos);
  const int64_t failed = std::stoll(log.substr(at + std::string("training stopped at step ").size()));
  CHECK(failed < 50);
  if (fs::exists(every)) {
    const LoadedCheckpoint c = LoadCheckpoint(every, torch::kCPU);  // would throw on a NaN weight
    CHECK(c.meta.step < failed);
    CHECK(LoadCheckpoint(every.string() + ".resume", torch::kCPU).meta.step == c.meta.step);
  }
}

TEST_CASE("sampling a model that gives NaN stores nothing and exits 1", "[checks][sample][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "train", 2, 24, 6);
    test::AddSyntheticSession(c, "held", 2, 24, 8);
  }
  const fs::path good = dir / "good.pt", diverged = dir / "diverged.pt";
  WriteTiny(good);
  // Finite weights so large the output overflows: what a diverged run (--lr 1e30) left behind.
  Rewrite(good, diverged, nullptr, [](auto& r) { r.at("w.output.weight").fill_(1e38); });
  REQUIRE_NOTHROW(LoadCheckpoint(diverged, torch::kCPU));

  std::string out;
  REQUIRE(test::Run(fmt::format("{} sample --catalog {} --model {} --count 2 --steps 3", Exe(), catalog.string(),
                                good.string()),
                    &out) == 0);
  auto counts = [&] {
    Catalog c(catalog, OpenMode::kReadOnly);
    return std::make_pair(c.GeneratedMotions().size(), c.Models().size());
  };
  const auto before = counts();
  REQUIRE(before.first == 2);
  const fs::path folder = dir / "out";
  const int rc = test::Run(fmt::format("{} sample --catalog {} --model {} --count 2 --steps 3 --out {}", Exe(),
                                       catalog.string(), diverged.string(), folder.string()),
                           &out);
  INFO(out);
  CHECK(rc == 1);
  CHECK(Contains(out, diverged.string()));
  CHECK(Contains(out, "NaN or infinite"));
  CHECK(counts() == before);
  CHECK((!fs::exists(folder) || fs::is_empty(folder)));

  // eval on it: exit 1 (it was exit 2).
  const int eval_rc = test::Run(
      fmt::format("{} eval --catalog {} --model {} --samples 2 --pairs 1 --conditions 2 --penetration-samples 0 "
                  "--tasks unconstrained --steps 3 --no-noise --stride 30",
                  Exe(), catalog.string(), diverged.string()),
      &out);
  INFO(out);
  CHECK(eval_rc == 1);
  CHECK(Contains(out, "NaN or infinite"));
}

TEST_CASE("count-like options beyond the machine are refused at once naming the option and the bound",
          "[checks][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "synthT", 1, 24, 2);
  }
  const fs::path model = dir / "m.pt";
  WriteTiny(model);
  const std::string bound = fmt::format("at most {}", UsableCores());
  // `timeout`: a refusal that is not made at once shows as exit 124, not as a hung test.
  const std::vector<std::string> threads = {
      fmt::format("{} train --catalog {} --out {} --threads 100000", Exe(), catalog.string(), (dir / "x.pt").string()),
      fmt::format("{} sample --model {} --no-store --threads 100000", Exe(), model.string()),
      fmt::format("{} eval --catalog {} --model {} --threads 100000", Exe(), catalog.string(), model.string()),
  };
  for (const std::string& cmd : threads) {
    std::string out;
    INFO(cmd);
    CHECK(test::Run("timeout 300 " + cmd, &out) == 1);
    INFO(out);
    CHECK(Contains(out, "--threads: 100000"));
    CHECK(Contains(out, bound));
  }
  std::string out;
  CHECK(test::Run(fmt::format("timeout 300 {} train --catalog {} --out {} --batch 100000 --threads 1", Exe(),
                              catalog.string(), (dir / "x.pt").string()),
                  &out) == 1);
  INFO(out);
  CHECK(Contains(out, "--batch: 100000"));
  CHECK(Contains(out, "at most "));
  CHECK(Contains(out, "available"));
  CHECK_FALSE(fs::exists(dir / "x.pt"));
  CHECK(test::Run(fmt::format("timeout 300 {} train --catalog {} --out {} --d-model 65536 --heads 4 --threads 1", Exe(),
                              catalog.string(), (dir / "x.pt").string()),
                  &out) == 1);
  CHECK(Contains(out, "--d-model 65536"));
  CHECK(test::Run(fmt::format("timeout 300 {} sample --model {} --no-store --count 100000000 --batch 100000000 "
                              "--threads 1",
                              Exe(), model.string()),
                  &out) == 1);
  CHECK(Contains(out, "--batch: 100000000"));
  CHECK(Contains(out, "at most "));
  CHECK(test::Run(fmt::format("timeout 300 {} sample --model {} --no-store --count 2000000000 --threads 1", Exe(),
                              model.string()),
                  &out) == 1);
  CHECK(Contains(out, "--count: 2000000000"));
  CHECK(test::Run(fmt::format("timeout 300 {} eval --catalog {} --model {} --samples 2000000000 --threads 1", Exe(),
                              catalog.string(), model.string()),
                  &out) == 1);
  CHECK(Contains(out, "--samples: 2000000000"));
  CHECK(test::Run(fmt::format("timeout 300 {} eval --catalog {} --model {} --pairs 2000000000 --threads 1", Exe(),
                              catalog.string(), model.string()),
                  &out) == 1);
  CHECK(Contains(out, "--pairs: 2000000000"));
  // What the machine has, as the bounds use it.
  CHECK(UsableCores() >= 1);
  CHECK(AvailableMemoryBytes() > 0);
  CHECK(CheckThreads(0, "--threads") == UsableCores());
}

}  // namespace
}  // namespace handrig
