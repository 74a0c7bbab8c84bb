#include <sqlite3.h>

#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>

#include "core/catalog.h"
#include "core/evaluate.h"
#include "core/hand_model_standin.h"
#include "fitting/fit_stage.h"
#include "tests/fitting/synthetic_hands.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

// A synthetic session: both hands moving for `frames` frames, triangulated joints = truth + noise (RMS
// 2 mm per joint) with 10 % missing, and the ground truth in the catalogue's ground-truth tables.
void MakeSession(Catalog& catalog, const std::string& name, int frames, uint32_t seed) {
  const std::array<HandModel, 2> models = {MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight)};
  const std::array<std::vector<double>, 2> betas = {std::vector<double>{0.5, -1.0, 0.3, 0.8, 0.0, -0.6, 0.4, 0.2, -0.3, 0.9},
                                                    std::vector<double>{-0.7, 0.6, 1.1, -0.2, 0.5, 0.3, -0.8, 0.1, 0.6, -0.4}};
  std::mt19937 rng(seed);
  auto tx = catalog.Begin();
  const session_id_t session = catalog.AddSession({session_id_t(), name, "", "synth", "", "{}"});
  SequenceInfo seq;
  seq.session = session;
  seq.name = name + "_seq";
  seq.category = "random";
  const sequence_id_t sequence = catalog.AddSequence(seq);
  std::vector<FrameInfo> infos;
  for (int f = 0; f < frames; ++f) {
    FrameInfo fi;
    fi.sequence = sequence;
    fi.index = f;
    fi.timestamp_s = f / 30.0;
    infos.push_back(fi);
  }
  const auto ids = catalog.AddFrames(infos);
  std::vector<Keypoints3dRow> rows;
  std::vector<GroundTruthFrame> truth_rows;
  for (int f = 0; f < frames; ++f) {
    Keypoints3dRow row;
    row.frame = ids[f];
    row.method = "test";
    GroundTruthFrame gt;
    gt.frame = ids[f];
    for (int h = 0; h < 2; ++h) {
      auto truth = test::MakeTruth(models[1], betas[h], f / 15.0, h * 1.3);
      if (h == 0) {  // the left hand: the right's motion mirrored, placed to the left
        for (int j = 0; j < 16; ++j) MirrorAxisAngle(&truth.pose[j * 3]);
        truth.pose[48] = -truth.pose[48];
      }
      truth.pose[48] += h == 0 ? -0.12 : 0.12;
      ForwardKinematics(models[h], betas[h].data(), truth.pose.data(), truth.pose.data() + 3, truth.pose.data() + 48,
                        truth.joints.data());
      const HandObservation obs = test::Observe(truth, 0.002, 0.10, rng);
      for (int j = 0; j < kJointsPerHand; ++j) {
        const int slot = h * kJointsPerHand + j;
        for (int a = 0; a < 3; ++a) {
          row.joints[slot * 5 + a] = static_cast<float>(obs.joints[j * 3 + a]);
          gt.joints[slot * 3 + a] = static_cast<float>(truth.joints[j * 3 + a]);
        }
        row.joints[slot * 5 + 3] = obs.weights[j] > 0 ? 0.6f : std::nanf("");
        row.joints[slot * 5 + 4] = obs.weights[j] > 0 ? 8.0f : 0.0f;
        row.flags[slot] = obs.weights[j] > 0 ? kJointMeasured : 0;
      }
      gt.hands[h].betas.assign(betas[h].begin(), betas[h].end());
      for (int a = 0; a < 3; ++a) {
        gt.hands[h].global_orient[a] = static_cast<float>(truth.pose[a]);
        gt.hands[h].translation[a] = static_cast<float>(truth.pose[48 + a]);
      }
      for (int d = 0; d < 45; ++d) gt.hands[h].hand_pose[d] = static_cast<float>(truth.pose[3 + d]);
    }
    rows.push_back(row);
    truth_rows.push_back(gt);
  }
  catalog.PutKeypoints3d(rows);
  catalog.PutGroundTruthFrames(truth_rows);
  tx.Commit();
}

nlohmann::json ReadJson(const std::filesystem::path& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

}  // namespace

TEST_CASE("handrig-fit fits a session end to end and handrig-catalog evaluate measures it", "[fitting][stage]") {
  test::TempDir dir;
  const auto db = dir / "cat.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    MakeSession(catalog, "synth1", 90, 21);
  }
  std::string out;
  const std::string fit = (test::BinDir() / "handrig-fit").string();
  const int rc = test::Run(fit + " --catalog " + db.string() + " --session synth1 --summary-json " +
                               (dir / "fit.json").string(),
                           &out);
  INFO(out);
  REQUIRE(rc == 0);
  CHECK(out.find("synth1_seq") != std::string::npos);
  const auto summary = ReadJson(dir / "fit.json");
  CHECK(summary["totals"]["converged"] == 180);
  CHECK(summary["totals"]["failed"] == 0);
  CHECK(summary["totals"]["mpjpe_mm"].get<double>() < 2.0);
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto seq = catalog.FindSequence("synth1_seq");
  REQUIRE(seq);
  const auto fits = catalog.HandFitsOfSequence(seq->id);
  CHECK(fits.size() == 180);
  for (const auto& f : fits) {
    CHECK(f.converged);
    CHECK(f.model.has_value());
    CHECK(f.params.betas.size() == 10);
  }
  const auto model = catalog.FindModel("handrig-standin-left");
  REQUIRE(model);
  CHECK(model->kind == "hand_model");
  CHECK_FALSE(model->data.empty());
  bool run_found = false;
  for (const auto& r : catalog.Runs()) run_found |= r.stage == "fit";
  CHECK(run_found);
  // The ground-truth comparison: fitted joints within the noise level.
  EvaluateOptions eo;
  eo.session = "synth1";
  const auto eval = EvaluateSession(catalog, eo);
  INFO(eval.dump(1));
  REQUIRE(eval["hand_fits"].is_object());
  CHECK(eval["hand_fits"]["mpjpe_mm"].get<double>() < 2.0);
  CHECK(eval["hand_fits"]["fits"] == 180);
  // Through the executable too, as a user would.
  std::string eval_out;
  REQUIRE(test::Run((test::BinDir() / "handrig-catalog").string() + " evaluate --catalog " + db.string() +
                        " --session synth1 --summary-json " + (dir / "eval.json").string(),
                    &eval_out) == 0);
  CHECK(ReadJson(dir / "eval.json")["hand_fits"]["mpjpe_mm"].get<double>() < 2.0);
}

TEST_CASE("handrig-fit --solver ceres stores the same fits as the default solver", "[fitting][stage][solver]") {
  test::TempDir dir;
  const auto db = dir / "cat.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    MakeSession(catalog, "s5", 40, 17);
  }
  const std::string fit = (test::BinDir() / "handrig-fit").string() + " --catalog " + db.string() + " --session s5";
  std::string out;
  std::array<std::vector<HandFitRow>, 2> fits;
  const std::array<std::string, 2> solvers = {"", " --solver ceres"};
  for (int s = 0; s < 2; ++s) {
    REQUIRE(test::Run(fit + solvers[s], &out) == 0);
    Catalog catalog(db, OpenMode::kReadOnly);
    fits[s] = catalog.HandFitsOfSequence(catalog.FindSequence("s5_seq")->id);
    const auto runs = catalog.Runs();
    REQUIRE_FALSE(runs.empty());
    const auto options = nlohmann::json::parse(runs.back().options_json);
    CHECK(options["fit"]["solver"] == (s == 0 ? "lm" : "ceres"));
  }
  REQUIRE(fits[0].size() == 80);
  REQUIRE(fits[1].size() == 80);
  double worst = 0;
  int same_iterations = 0;
  for (size_t i = 0; i < fits[0].size(); ++i) {
    CHECK(fits[0][i].converged == fits[1][i].converged);
    same_iterations += fits[0][i].iterations == fits[1][i].iterations;
    for (int k = 0; k < 63; ++k) worst = std::max(worst, std::abs(double(fits[0][i].joints[k]) - fits[1][i].joints[k]));
  }
  INFO("worst joint difference " << worst << " m; same iterations on " << same_iterations << " of 80");
  CHECK(worst < 1e-6);
  CHECK(same_iterations >= 78);
}

TEST_CASE("handrig-fit refuses bad input and stores nothing", "[fitting][stage]") {
  test::TempDir dir;
  const auto db = dir / "cat.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    MakeSession(catalog, "s2", 8, 3);
  }
  const std::string fit = (test::BinDir() / "handrig-fit").string() + " --catalog " + db.string();
  std::string out;
  CHECK(test::Run(fit + " --session nope", &out) == 1);
  CHECK(out.find("nope") != std::string::npos);
  CHECK(test::Run(fit + " --session s2 --lambda -1", &out) == 1);
  CHECK(out.find("--lambda") != std::string::npos);
  CHECK(test::Run(fit + " --session s2 --model " + (dir / "missing.npz").string(), &out) == 1);
  CHECK(out.find("missing.npz") != std::string::npos);
  test::WriteFile(dir / "bad.npz", "not a zip");
  CHECK(test::Run(fit + " --session s2 --model " + (dir / "bad.npz").string(), &out) == 1);
  CHECK(out.find("bad.npz") != std::string::npos);
  CHECK(test::Run(fit + " --session s2 --pca 6", &out) == 1);
  CHECK(out.find("PCA") != std::string::npos);
  CHECK(test::Run(fit + " --session s2 --solver newton", &out) == 1);
  CHECK(out.find("--solver") != std::string::npos);
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.HandFitsOfSequence(catalog.FindSequence("s2_seq")->id).empty());
  CHECK(catalog.Runs().empty());
}

TEST_CASE("the full-mesh reference stage agrees with the compressed one, and models convert and load",
          "[fitting][stage][reference]") {
  test::TempDir dir;
  const auto db = dir / "cat.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    MakeSession(catalog, "s3", 4, 5);
  }
  Catalog catalog(db);
  FitStageOptions options;
  options.session = "s3";
  options.fit.function_tolerance = 1e-14;
  options.fit.parameter_tolerance = 1e-14;
  options.fit.gradient_tolerance = 1e-16;
  options.fit.max_iterations = 200;
  options.fit.min_shape_frames = 2;
  FitSession(catalog, options);
  const auto seq = catalog.FindSequence("s3_seq")->id;
  const auto compressed = catalog.HandFitsOfSequence(seq);
  options.reference = "mesh";
  FitSession(catalog, options);
  const auto full = catalog.HandFitsOfSequence(seq);
  REQUIRE(compressed.size() == full.size());
  REQUIRE(compressed.size() == 8);
  double worst_joint = 0, worst_param = 0;
  for (size_t i = 0; i < full.size(); ++i) {
    for (int k = 0; k < 63; ++k) worst_joint = std::max(worst_joint, std::abs(double(full[i].joints[k]) - compressed[i].joints[k]));
    for (int k = 0; k < 45; ++k) worst_param = std::max(worst_param, std::abs(double(full[i].params.hand_pose[k]) - compressed[i].params.hand_pose[k]));
    for (int k = 0; k < 10; ++k) worst_param = std::max(worst_param, std::abs(double(full[i].params.betas[k]) - compressed[i].params.betas[k]));
  }
  INFO("joints " << worst_joint << " params " << worst_param);
  CHECK(worst_joint < 1e-6);
  CHECK(worst_param < 1e-6);

  // convert-mano on the shipped full-mesh stand-in reproduces the shipped compressed stand-in.
  const auto models = test::SourceDir() / "data-samples" / "models";
  std::string out;
  const std::string bin = (test::BinDir() / "handrig-fit").string();
  REQUIRE(test::Run(bin + " convert-mano --npz " + (models / "handrig_standin_mesh_left.npz").string() + " --out " +
                        (dir / "left.npz").string() + " --summary-json " + (dir / "conv.json").string(),
                    &out) == 0);
  const HandModel converted = LoadHandModel(dir / "left.npz");
  const HandModel shipped = LoadHandModel(models / "handrig_standin_left.npz");
  CHECK(converted.hand == Hand::kLeft);
  for (int i = 0; i < kModelCoords; ++i) CHECK(converted.rest[i] == Approx(shipped.rest[i]).margin(1e-12));
  for (size_t i = 0; i < shipped.shape_basis.size(); ++i) {
    CHECK(converted.shape_basis[i] == Approx(shipped.shape_basis[i]).margin(1e-12));
  }
  CHECK(test::Run(bin + " convert-mano --npz " + (dir / "nothing.npz").string() + " --out " + (dir / "x.npz").string(),
                  &out) == 1);
  // The converted file fits a session as --model (right hand mirrored from it).
  options = FitStageOptions();
  options.session = "s3";
  options.model = (dir / "left.npz").string();
  const auto summary = FitSession(catalog, options);
  CHECK(summary["models"]["left"] == "left");
  CHECK(summary["models"]["right"] == "right");  // the hand word of the name swapped
  CHECK(summary["totals"]["converged"] == 8);
}

TEST_CASE("handrig-fit on a session without 3D joints exits 1 saying to triangulate first, storing nothing",
          "[fitting][stage][refuse]") {
  test::TempDir dir;
  const auto db = dir / "cat.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    MakeSession(catalog, "bare", 6, 3);
    REQUIRE(sqlite3_exec(catalog.handle(), "DELETE FROM keypoints3d", nullptr, nullptr, nullptr) == SQLITE_OK);
  }
  std::string out;
  const std::string fit = (test::BinDir() / "handrig-fit").string();
  CHECK(test::Run(fit + " --catalog " + db.string() + " --session bare", &out) == 1);
  CHECK_THAT(out, Catch::Contains("sequence 'bare_seq' of session 'bare' has no 3D joints") &&
                      Catch::Contains("handrig-triangulate"));
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.HandFitsOfSequence(catalog.FindSequence("bare_seq")->id).empty());
  CHECK(catalog.Runs().empty());
}
