// handrig-triangulate's reports and defaults that users meet first: the confidence filter's drops per camera
// (and the warning when it drops most views), the weighted DLT without the swap test unless asked, and batches
// sized from the take and the threads.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>
#include <random>

#include "core/catalog.h"
#include "tests/test_util.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/triangulate_stage.h"

namespace handrig {
namespace {

using test::TempDir;

std::string Triangulate() { return (test::BinDir() / "handrig-triangulate").string(); }

constexpr int kNoCamera = 1000;

// A session whose camera `uniform_camera` (every camera when -1, none when kNoCamera) scores its joints uniformly in
// 0.9-1, as detectors whose scores are not per-joint probabilities do; the others score 0.96-1 (5 % of joints lower).
void MakeSession(const std::filesystem::path& db, int uniform_camera) {
  Catalog catalog(db, OpenMode::kCreate);
  test::NoiseModel m;
  m.outlier_view_rate = 0;
  m.swap_rate = 0;
  auto s = test::MakeSyntheticSession(catalog, "conf", 8, 24, m, 4);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<float> u(0.9f, 1.0f);
  for (auto& frame : s.views)
    for (size_t c = 0; c < frame.size(); ++c)
      if (uniform_camera < 0 || static_cast<int>(c) == uniform_camera)
        for (int j = 0; j < kFrameJoints; ++j)
          if (std::isfinite(frame[c].points[j * 3])) frame[c].points[j * 3 + 2] = u(rng);
  test::StoreDetections(catalog, s);
}

TEST_CASE("the confidence filter's drops are reported per camera and overall, with a warning above a third",
          "[triangulate][confidence]") {
  TempDir dir;
  const auto db = dir / "c.db";
  MakeSession(db, 2);
  std::string out;
  REQUIRE(test::Run(Triangulate() + " --catalog " + db.string() + " --session conf --summary-json " +
                        (dir / "t.json").string(),
                    &out) == 0);
  INFO(out);
  const auto filter = nlohmann::json::parse(test::ReadFile(dir / "t.json"))["confidence_filter"];
  CHECK(filter["min_confidence"] == 0.95);
  const double cam2 = filter["per_camera"]["cam02"]["dropped_share"].get<double>();
  CHECK(cam2 > 0.4);  // uniform in 0.9-1: half below 0.95
  CHECK(cam2 < 0.6);
  const double cam0 = filter["per_camera"]["cam00"]["dropped_share"].get<double>();
  CHECK(cam0 > 0.0);  // the 5 % low-confidence joints
  CHECK(cam0 < 0.12);
  int64_t detections = 0;
  for (const auto& [name, c] : filter["per_camera"].items()) detections += c["detections"].get<int64_t>();
  CHECK(filter["detections"] == detections);
  CHECK(filter["dropped_share"].get<double>() < 1.0 / 3);
  // The table: per camera, and no warning below a third.
  CHECK_THAT(out, Catch::Contains("confidence filter (--min-confidence 0.95)") && Catch::Contains("cam02") &&
                      !Catch::Contains("lower --min-confidence"));

  MakeSession(dir / "all.db", -1);
  REQUIRE(test::Run(Triangulate() + " --quiet --catalog " + (dir / "all.db").string() + " --session conf " +
                        "--summary-json " + (dir / "all.json").string(),
                    &out) == 0);
  CHECK_THAT(out, Catch::Contains("session 'conf': the confidence filter dropped") &&
                      Catch::Contains("lower --min-confidence"));
  const auto all = nlohmann::json::parse(test::ReadFile(dir / "all.json"));
  CHECK(all["confidence_filter"]["dropped_share"].get<double>() > 0.4);
  CHECK(all["sequences"][0]["confidence_filter"]["dropped"] == all["confidence_filter"]["dropped"]);
  // A lower threshold keeps them.
  REQUIRE(test::Run(Triangulate() + " --quiet --catalog " + (dir / "all.db").string() + " --session conf " +
                        "--min-confidence 0.85 --summary-json " + (dir / "low.json").string(),
                    &out) == 0);
  CHECK(nlohmann::json::parse(test::ReadFile(dir / "low.json"))["confidence_filter"]["dropped_share"].get<double>() <
        0.1);
}

TEST_CASE("the weighted DLT (--method dlt) runs without the swap test unless --swap-test asks for it",
          "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  MakeSession(db, kNoCamera);
  std::string out;
  auto method = [&](const std::string& extra) {
    REQUIRE(test::Run(Triangulate() + " --quiet --catalog " + db.string() + " --session conf " + extra, &out) == 0);
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto rows = catalog.Keypoints3dOfSequence(catalog.FindSequence("conf_seq")->id);
    REQUIRE_FALSE(rows.empty());
    return rows.front().method;
  };
  CHECK(method("") == "robust+swap");
  CHECK(method("--no-swap-test") == "robust");
  CHECK(method("--method dlt") == "dlt");
  CHECK(method("--method dlt --swap-test") == "dlt+swap");
  CHECK(test::Run(Triangulate() + " --quiet --catalog " + db.string() + " --session conf --swap-test --no-swap-test",
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("contradict"));
}

TEST_CASE("batches are sized from the take and the threads unless --batch-frames is given", "[triangulate]") {
  TriangulateOptions o;
  o.session = "conf";
  o.threads = 2;
  CHECK(BatchFrames(o, 500) == 63);  // 8 batches: reading and writing overlap the triangulation
  CHECK(BatchFrames(o, 100) == 32);  // at least 32 frames a transaction
  CHECK(BatchFrames(o, 250000) == 512);
  o.threads = 16;
  CHECK(BatchFrames(o, 500) == 32);
  o.batch_frames = 100;
  CHECK(BatchFrames(o, 500) == 100);
  o.batch_frames = -1;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("--batch-frames"));

  TempDir dir;
  const auto db = dir / "c.db";
  MakeSession(db, kNoCamera);
  std::string out;
  REQUIRE(test::Run(Triangulate() + " --quiet --catalog " + db.string() + " --session conf --threads 2 " +
                        "--summary-json " + (dir / "t.json").string(),
                    &out) == 0);
  CHECK(nlohmann::json::parse(test::ReadFile(dir / "t.json"))["sequences"][0]["batch_frames"] == 32);
  REQUIRE(test::Run(Triangulate() + " --quiet --catalog " + db.string() + " --session conf --batch-frames 5 " +
                        "--summary-json " + (dir / "t.json").string(),
                    &out) == 0);
  CHECK(nlohmann::json::parse(test::ReadFile(dir / "t.json"))["sequences"][0]["batch_frames"] == 5);
}

}  // namespace
}  // namespace handrig
