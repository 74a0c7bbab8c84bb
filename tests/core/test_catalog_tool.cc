#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "tests/core/catalog_fixture.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {
std::string Tool() { return (test::BinDir() / "handrig-catalog").string(); }

void FillWithResults(const fs::path& path) {
  Catalog catalog(path, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog, 3, 5, "demo");
  std::vector<Keypoints3dRow> rows;
  for (size_t i = 0; i < small.frames.size(); ++i) {
    if (i == 2) continue;  // a frame without 3D joints
    Keypoints3dRow k;
    k.frame = small.frames[i];
    for (int j = 0; j < kFrameJoints; ++j) {
      k.joints[j * 5 + 0] = 0.01f * j;
      k.joints[j * 5 + 1] = 0.1f * i;
      k.joints[j * 5 + 2] = 1.0f;
      k.joints[j * 5 + 3] = 0.5f;
      k.joints[j * 5 + 4] = 3;
      k.flags[j] = kJointMeasured;
    }
    rows.push_back(k);
  }
  catalog.PutKeypoints3d(rows);
  HandFitRow fit;
  fit.frame = small.frames[1];
  fit.hand = Hand::kLeft;
  fit.params.betas = std::vector<float>(10, 0.5f);
  fit.params.translation = {0.1f, 0.2f, 0.3f};
  fit.residual_mm = 1.25;
  fit.converged = true;
  catalog.PutHandFits(std::vector{fit});
}
}  // namespace

TEST_CASE("handrig-catalog init, info, list and check", "[catalog][cli]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  std::string out;
  REQUIRE(test::Run(Tool() + " init --catalog " + db.string(), &out) == 0);
  FillWithResults(db);
  REQUIRE(test::Run(Tool() + " info --catalog " + db.string() + " --summary-json " + (dir / "info.json").string(),
                    &out) == 0);
  CHECK_THAT(
      out, Catch::Contains(fmt::format("schema version  {}", kCatalogSchemaVersion)) && Catch::Contains("keypoints3d"));
  const auto info = nlohmann::json::parse(test::ReadFile(dir / "info.json"));
  CHECK(info["counts"]["keypoints3d"] == 4);
  CHECK(info["counts"]["cameras"] == 3);
  CHECK(info["schema_version"] == kCatalogSchemaVersion);
  REQUIRE(test::Run(Tool() + " list sessions --catalog " + db.string(), &out) == 0);
  CHECK_THAT(out, Catch::Contains("demo") && Catch::Contains("3 cameras"));
  REQUIRE(test::Run(Tool() + " list sequences --catalog " + db.string(), &out) == 0);
  CHECK_THAT(out, Catch::Contains("demo_seq") && Catch::Contains("5 frames"));
  REQUIRE(test::Run(Tool() + " list cameras --catalog " + db.string(), &out) == 0);
  CHECK_THAT(out, Catch::Contains("cam2") && Catch::Contains("640x480"));
  REQUIRE(test::Run(Tool() + " check --catalog " + db.string(), &out) == 0);
  CHECK_THAT(out, Catch::Contains("0 problem(s)"));
}

TEST_CASE("handrig-catalog exits 1 with the file named on bad input", "[catalog][cli]") {
  test::TempDir dir;
  std::string out;
  CHECK(test::Run(Tool() + " info --catalog " + (dir / "missing.db").string(), &out) == 1);
  CHECK_THAT(out, Catch::Contains("missing.db"));
  test::WriteFile(dir / "text.db", "hello");
  CHECK(test::Run(Tool() + " info --catalog " + (dir / "text.db").string(), &out) == 1);
  CHECK_THAT(out, Catch::Contains("text.db") && Catch::Contains("not a handrig catalogue"));
  CHECK(test::Run(Tool() + " frobnicate --catalog x.db", &out) == 1);
  CHECK(test::Run(Tool() + " --help", &out) == 0);
  CHECK_THAT(out, Catch::Contains("export"));
  FillWithResults(dir / "c.db");
  CHECK(test::Run(
            Tool() + " export --sequence nope --out " + (dir / "x").string() + " --catalog " + (dir / "c.db").string(),
            &out) == 1);
  CHECK_THAT(out, Catch::Contains("nope"));
}

TEST_CASE("export writes an NPZ that numpy loads and a schema file", "[catalog][cli][export]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  FillWithResults(db);
  std::string out;
  REQUIRE(test::Run(Tool() + " export --sequence demo_seq --format npz --out " + (dir / "exp").string() +
                        " --catalog " + db.string(),
                    &out) == 0);
  REQUIRE(fs::exists(dir / "exp" / "demo_seq.npz"));
  const auto schema = nlohmann::json::parse(test::ReadFile(dir / "exp" / "demo_seq.schema.json"));
  CHECK(schema["frames"] == 5);
  CHECK(schema["arrays"]["joints3d"]["shape"] == nlohmann::json::array({5, 42, 3}));
  CHECK(schema["arrays"]["betas"]["shape"] == nlohmann::json::array({5, 2, 10}));
  const std::string py =
      "import numpy as np, math; d = np.load('" + (dir / "exp" / "demo_seq.npz").string() +
      "'); "
      "j = d['joints3d']; assert j.shape == (5, 42, 3) and j.dtype == np.float32; "
      "assert np.isnan(j[2]).all() and abs(j[3, 0, 1] - 0.3) < 1e-6; "
      "b = d['betas']; assert b.shape == (5, 2, 10) and abs(b[1, 0, 0] - 0.5) < 1e-7 and np.isnan(b[1, 1]).all(); "
      "assert d['fit_converged'][1, 0] == 1 and list(d['frame_index']) == [0, 1, 2, 3, 4]; print('numpy-ok')";
  REQUIRE(test::Run("/usr/bin/python3 -c \"" + py + "\"", &out) == 0);
  CHECK_THAT(out, Catch::Contains("numpy-ok"));
}

TEST_CASE("export as JSON holds the same arrays with null for NaN", "[catalog][cli][export]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  FillWithResults(db);
  REQUIRE(test::Run(Tool() + " export --sequence demo_seq --format json --out " + (dir / "exp").string() +
                    " --catalog " + db.string()) == 0);
  const auto doc = nlohmann::json::parse(test::ReadFile(dir / "exp" / "demo_seq.json"));
  CHECK(doc["joints3d"]["shape"] == nlohmann::json::array({5, 42, 3}));
  CHECK(doc["joints3d"]["data"][2 * 42 * 3].is_null());
  CHECK(doc["joints3d"]["data"][3 * 42 * 3 + 1].get<double>() == Approx(0.3));
  CHECK(doc["fit_residual_mm"]["data"][2].get<double>() == Approx(1.25));
}

TEST_CASE("export --session writes every motion sequence, and unknown names list the existing ones",
          "[catalog][cli][export]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  FillWithResults(db);
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    const auto session = catalog.FindSession("demo");
    REQUIRE(session);
    SequenceInfo take{sequence_id_t(), session->id, "demo_take2", "motion", 30.0};
    catalog.AddFrames(std::vector<FrameInfo>{{frame_id_t(), catalog.AddSequence(take), 0, 0.0, false}});
    catalog.AddSequence({sequence_id_t(), session->id, "demo_board", "calibration", 30.0});
  }
  std::string out;
  REQUIRE(test::Run(Tool() + " export --session demo --format npz --out " + (dir / "exp").string() + " --catalog " +
                        db.string() + " --summary-json " + (dir / "s.json").string(),
                    &out) == 0);
  CHECK(fs::exists(dir / "exp" / "demo_seq.npz"));
  CHECK(fs::exists(dir / "exp" / "demo_take2.npz"));
  CHECK_FALSE(fs::exists(dir / "exp" / "demo_board.npz"));  // a calibration take holds no hands
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  CHECK(summary["export"]["sequences"].size() == 2);
  CHECK(test::Run(Tool() + " export --session nobody --out " + (dir / "x").string() + " --catalog " + db.string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("no session named 'nobody'") && Catch::Contains("the catalogue has demo"));
  CHECK(test::Run(Tool() + " export --sequence demo_sq --out " + (dir / "x").string() + " --catalog " + db.string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("demo_sq") && Catch::Contains("demo_seq, demo_take2, demo_board"));
  CHECK(test::Run(Tool() + " export --session demo --sequence demo_seq --out " + (dir / "x").string() + " --catalog " +
                      db.string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("exactly one of --sequence"));
  CHECK(test::Run(
            Tool() + " export --session demo --format c3d --out " + (dir / "x").string() + " --catalog " + db.string(),
            &out) == 1);
  CHECK_THAT(out, Catch::Contains("c3d") && Catch::Contains("trc or csv"));
}

TEST_CASE(
    "export as TRC and as anipose CSV: joints named, metres in TRC, the chosen unit in CSV, blanks where "
    "missing",
    "[catalog][cli][export]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  FillWithResults(db);
  std::string out;
  REQUIRE(test::Run(Tool() + " export --sequence demo_seq --format trc --out " + (dir / "exp").string() +
                        " --catalog " + db.string(),
                    &out) == 0);
  REQUIRE(test::Run(Tool() + " export --sequence demo_seq --format csv --csv-unit-m 0.01 --out " +
                        (dir / "exp").string() + " --catalog " + db.string(),
                    &out) == 0);
  // numpy reads both the way Pose2Sim and anipose do (tab-separated after a 5-line header; a CSV with a header).
  const std::string py =
      "import numpy as np; "
      "t = np.genfromtxt('" +
      (dir / "exp" / "demo_seq.trc").string() +
      "', delimiter='\\t', skip_header=5); "
      "assert t.shape == (5, 2 + 42 * 3), t.shape; assert list(t[:, 0]) == [0, 1, 2, 3, 4]; "
      "assert abs(t[1, 1] - 1 / 30) < 1e-6; assert np.isnan(t[2, 2:]).all(); "
      "assert abs(t[3, 2 + 3 * 5] - 0.05) < 1e-6 and abs(t[3, 3] - 0.3) < 1e-6 and abs(t[3, 4] - 1) < 1e-6; "
      "h = open('" +
      (dir / "exp" / "demo_seq.trc").string() +
      "').read().split('\\n'); "
      "assert h[2].split('\\t')[4] == 'm' and h[3].split('\\t')[2] == 'left_WRIST'; "
      "c = np.genfromtxt('" +
      (dir / "exp" / "demo_seq.csv").string() +
      "', delimiter=',', names=True); "
      "assert len(c) == 5 and list(c['fnum']) == [0, 1, 2, 3, 4]; "
      "assert abs(c['right_WRIST_x'][3] - 21) < 1e-4 and abs(c['left_WRIST_y'][1] - 10) < 1e-4; "
      "assert c['left_WRIST_ncams'][3] == 3 and abs(c['left_WRIST_error'][3] - 0.5) < 1e-6; "
      "assert np.isnan(c['left_WRIST_x'][2]) and c['left_WRIST_ncams'][2] == 0; print('readers-ok')";
  REQUIRE(test::Run("/usr/bin/python3 -c \"" + py + "\"", &out) == 0);
  CHECK_THAT(out, Catch::Contains("readers-ok"));
}
