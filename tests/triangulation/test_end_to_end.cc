// End to end through the executables: handrig-synth writes and registers a session, handrig-import reads its
// folder as it is, handrig-triangulate runs, handrig-catalog evaluate compares with the ground truth.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "tests/test_util.h"

namespace handrig {
namespace {

using test::TempDir;

std::string Bin(const char* name) { return (test::BinDir() / name).string(); }

double EvaluateMpjpe(const std::string& db, const std::filesystem::path& json) {
  std::string out;
  REQUIRE(
      test::Run(Bin("handrig-catalog") + " evaluate --catalog " + db + " --session e2e --summary-json " + json.string(),
                &out) == 0);
  return nlohmann::json::parse(test::ReadFile(json))["keypoints3d"]["mpjpe_mm"].get<double>();
}

TEST_CASE("synth -> import -> triangulate -> evaluate: below 2 mm and 5x below weighted DLT", "[e2e]") {
  TempDir dir;
  const std::string db = (dir / "c.db").string(), session = (dir / "session").string();
  std::string out;
  INFO(out);
  REQUIRE(
      test::Run(
          Bin("handrig-synth") + " --log-level warn --out " + session + " --catalog " + db +
              " --session e2e --cameras 30 --frames 8 --resolution 960x540 --calibration-frames 4 --codec raw --gray"
              " --outlier-rate 0.1 --swap-rate 0.05 --seed 3",
          &out) == 0);
  REQUIRE(test::Run(Bin("handrig-import") + " --quiet --strict --catalog " + db + " --input " + session +
                        " --summary-json " + (dir / "i.json").string(),
                    &out) == 0);
  const auto imported = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(imported["rows_stored"] == 30 * 8);
  CHECK(imported["confidence_source"] != "none");
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session e2e --summary-json " +
                        (dir / "t.json").string(),
                    &out) == 0);
  const auto tri = nlohmann::json::parse(test::ReadFile(dir / "t.json"));
  CHECK(tri["swapped_views"].get<int>() > 0);
  const double robust = EvaluateMpjpe(db, dir / "e.json");
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db +
                        " --session e2e --method dlt --no-swap-test --min-views 2",
                    &out) == 0);
  const double dlt = EvaluateMpjpe(db, dir / "e.json");
  WARN("handrig-synth session, 30 cameras: robust " << robust << " mm, weighted DLT " << dlt << " mm");
  CHECK(robust < 2.0);
  CHECK(dlt > 5 * robust);
}

}  // namespace
}  // namespace handrig
