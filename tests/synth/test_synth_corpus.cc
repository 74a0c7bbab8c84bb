#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <map>
#include <nlohmann/json.hpp>

#include "capture/synth/synth_corpus.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/hand_model_standin.h"
#include "tests/test_util.h"

using namespace handrig;

TEST_CASE("synth corpus: 40 sequences of all four categories, ground truth = forward kinematics", "[synth][corpus]") {
  test::TempDir dir;
  Catalog catalog(dir / "corpus.db", OpenMode::kCreate);
  SynthCorpusOptions o;
  o.session = "train";
  o.sequences = 40;
  o.frames = 60;
  o.seed = 3;
  const auto t0 = std::chrono::steady_clock::now();
  const nlohmann::json summary = WriteSynthCorpus(catalog, o);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("corpus: 40 x 60 frames in %.2f s (generate %.2f s, store %.2f s)\n", seconds,
              summary["generate_seconds"].get<double>(), summary["store_seconds"].get<double>());
  CHECK(summary["frames"] == 40 * 60);

  const auto session = catalog.FindSession("train");
  REQUIRE(session);
  CHECK(session->source == "synth");
  CHECK(catalog.Cameras(session->id).empty());  // no footage: no cameras
  const auto sequences = catalog.Sequences(session->id);
  REQUIRE(sequences.size() == 40);
  std::map<std::string, int> per_category;
  for (const auto& s : sequences) ++per_category[s.category];
  CHECK(per_category["random_interaction"] == 10);
  CHECK(per_category["daily_communication"] == 10);
  CHECK(per_category["finger_tutting"] == 10);
  CHECK(per_category["sign_language"] == 10);

  const std::array<HandModel, 2> models = {MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight)};
  double worst_m = 0;
  int checked = 0;
  for (const auto& s : sequences) {
    CHECK(s.frame_count == 60);
    const auto truth = catalog.GroundTruthOfSequence(s.id);
    REQUIRE(truth.size() == 60);
    for (const auto& g : truth) {
      // Both hands belong to one subject.
      CHECK(g.hands[0].betas == g.hands[1].betas);
      for (int h = 0; h < 2; ++h) {
        const HandParams& p = g.hands[h];
        std::vector<double> betas(p.betas.begin(), p.betas.end());
        std::array<double, 3> orient, trans;
        std::array<double, kHandPoseDims> pose;
        for (int a = 0; a < 3; ++a) orient[a] = p.global_orient[a], trans[a] = p.translation[a];
        for (int a = 0; a < kHandPoseDims; ++a) pose[a] = p.hand_pose[a];
        std::array<double, kJointsPerHand * 3> joints;
        ForwardKinematics(models[h], betas.data(), orient.data(), pose.data(), trans.data(), joints.data());
        for (int c = 0; c < kJointsPerHand * 3; ++c)
          worst_m = std::max(worst_m, std::abs(joints[c] - g.joints[h * kJointsPerHand * 3 + c]));
        ++checked;
      }
    }
  }
  // The stored parameters are float32: their forward kinematics matches the stored joints to float precision.
  CHECK(checked == 40 * 60 * 2);
  CHECK(worst_m < 2e-5);
}

TEST_CASE("synth corpus: same seed same motion, other seeds other motion, sequences differ", "[synth][corpus]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  SynthCorpusOptions o;
  o.sequences = 3;
  o.frames = 20;
  o.session = "a";
  WriteSynthCorpus(catalog, o);
  o.session = "b";
  WriteSynthCorpus(catalog, o);
  o.session = "c";
  o.seed = 2;
  WriteSynthCorpus(catalog, o);
  auto joints = [&](const std::string& name) {
    return catalog.GroundTruthOfSequence(catalog.FindSequence(name)->id)[10].joints;
  };
  CHECK(joints("a_00001") == joints("b_00001"));
  CHECK(joints("a_00001") != joints("c_00001"));
  CHECK(joints("a_00000") != joints("a_00001"));
}

TEST_CASE("synth corpus: an existing session or a bad option is refused and nothing is stored", "[synth][corpus]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  SynthCorpusOptions o;
  o.sequences = 2;
  o.frames = 10;
  WriteSynthCorpus(catalog, o);
  const auto before = catalog.TableCounts();
  CHECK_THROWS_AS(WriteSynthCorpus(catalog, o), InputError);
  CHECK(catalog.TableCounts() == before);
  o.session = "other";
  o.sequences = 0;
  CHECK_THROWS_WITH(WriteSynthCorpus(catalog, o), Catch::Contains("--sequences"));
  o.sequences = 2;
  o.category = "juggling";
  CHECK_THROWS_AS(WriteSynthCorpus(catalog, o), InputError);
  CHECK(catalog.TableCounts() == before);
}

TEST_CASE("handrig-synth --no-footage writes a corpus catalogue, refuses --out and a missing --catalog",
          "[synth][corpus]") {
  test::TempDir dir;
  const std::string exe = (test::BinDir() / "handrig-synth").string();
  const std::string db = (dir / "corpus.db").string();
  std::string output;
  REQUIRE(test::Run(exe + " --no-footage --catalog " + db +
                        " --session held --sequences 8 --frames 30 --seed 9 "
                        "--category sign --summary-json " +
                        (dir / "s.json").string(),
                    &output) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  CHECK(summary["frames"] == 8 * 30);
  CHECK(summary["categories"]["sign_language"] == 8);
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.Sequences().size() == 8);
  CHECK(catalog.Check().problems.empty());
  CHECK(test::Run(exe + " --no-footage --catalog " + db + " --session x --out " + (dir / "f").string(), &output) == 1);
  CHECK_THAT(output, Catch::Contains("--out"));
  CHECK(test::Run(exe + " --no-footage --session x", &output) == 1);
  CHECK_THAT(output, Catch::Contains("--catalog"));
}
