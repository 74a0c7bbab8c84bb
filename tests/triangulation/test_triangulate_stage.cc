#include <catch2/catch.hpp>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "tests/test_util.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/temporal.h"
#include "triangulation/triangulate_stage.h"

namespace handrig {
namespace {

using test::TempDir;

int Triangulate(const std::vector<std::string>& args) {
  std::vector<std::string> all = {"handrig-triangulate", "--quiet", "--log-level", "warn"};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  return RunTriangulate(static_cast<int>(argv.size()), argv.data());
}

nlohmann::json ReadJson(const std::filesystem::path& p) { return nlohmann::json::parse(test::ReadFile(p)); }

TEST_CASE("handrig-triangulate: robust joints, diagnostics, view ranks, review flags, run record and evaluate agree",
          "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  test::SyntheticSession s;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "tri", 50, 24, test::NoiseModel(), 5);
    test::StoreDetections(catalog, s);
  }
  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "tri", "--summary-json", (dir / "t.json").string()}) ==
          0);
  const auto summary = ReadJson(dir / "t.json");
  CHECK(summary["frames"] == 24);
  CHECK(summary["swapped_views"].get<int>() > 10);
  CHECK(summary["joints_measured"].get<int>() > 24 * 42 * 0.95);

  Catalog catalog(db, OpenMode::kReadOnly);
  const auto rows = catalog.Keypoints3dOfSequence(s.sequence);
  REQUIRE(rows.size() == 24u);
  double sum_mm = 0;
  int n = 0;
  for (size_t f = 0; f < rows.size(); ++f) {
    for (int j = 0; j < kFrameJoints; ++j) {
      const float* p = &rows[f].joints[j * 5];
      if (!(rows[f].flags[j] & kJointMeasured)) continue;
      REQUIRE(std::isfinite(p[3]));
      CHECK(__builtin_popcountll(rows[f].inliers[j]) == static_cast<int>(p[4]));
      if (p[4] < 3) continue;
      sum_mm += 1000 * (Eigen::Vector3d(p[0], p[1], p[2]) - s.truth[f][j]).norm();
      ++n;
    }
    const auto scores = catalog.ViewScoresOfFrame(s.frames[f]);
    CHECK(scores.size() == 50u);
    int ranked = 0;
    for (const auto& v : scores) ranked += v.rank.has_value();
    CHECK(ranked == 6);
    // Ranked views are never the grossly wrong ones.
    for (const auto& v : scores) {
      if (!v.rank) continue;
      const int c = static_cast<int>(v.camera.value - s.cameras[0].value);
      CHECK_FALSE(s.views[f][c].outlier);
    }
  }
  const double robust_mm = sum_mm / n;
  WARN("stage MPJPE " << robust_mm << " mm over " << n << " joints with >= 3 inlier views");
  CHECK(robust_mm < 2.0);
  const auto runs = catalog.Runs();
  REQUIRE(!runs.empty());
  CHECK(runs.back().stage == "triangulate");
  CHECK(nlohmann::json::parse(runs.back().options_json)["min_confidence"] == 0.95);

  // The project's evaluator reads the same rows.
  const std::string eval = (test::BinDir() / "handrig-catalog").string() + " evaluate --catalog " + db.string() +
                           " --session tri --summary-json " + (dir / "e.json").string();
  std::string out;
  REQUIRE(test::Run(eval, &out) == 0);
  const auto e = ReadJson(dir / "e.json");
  INFO(out);
  CHECK(e["keypoints3d"]["mpjpe_mm"].get<double>() < 2.0);
}

TEST_CASE("handrig-triangulate --method dlt is at least 5x worse on the same input", "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    auto s = test::MakeSyntheticSession(catalog, "cmp", 50, 16, test::NoiseModel(), 9);
    test::StoreDetections(catalog, s);
  }
  auto mpjpe = [&](const std::vector<std::string>& extra) {
    std::vector<std::string> args = {"--catalog", db.string(), "--session", "cmp"};
    args.insert(args.end(), extra.begin(), extra.end());
    REQUIRE(Triangulate(args) == 0);
    REQUIRE(test::Run((test::BinDir() / "handrig-catalog").string() + " evaluate --catalog " + db.string() +
                      " --session cmp --summary-json " + (dir / "e.json").string() + " > /dev/null 2>&1") == 0);
    return ReadJson(dir / "e.json")["keypoints3d"]["mpjpe_mm"].get<double>();
  };
  const double robust = mpjpe({});
  const double dlt = mpjpe({"--method", "dlt", "--no-swap-test"});
  WARN("evaluate: robust " << robust << " mm, weighted DLT " << dlt << " mm");
  CHECK(robust < 2.0);
  CHECK(dlt > 5 * robust);
}

TEST_CASE("manual points override the detector and mark joints annotated", "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  test::NoiseModel clean;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  test::SyntheticSession s;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "man", 6, 2, clean, 4);
    // The detector misses the left wrist everywhere; an annotator places it in three views.
    for (auto& frame : s.views)
      for (auto& v : frame)
        for (int k = 0; k < 3; ++k) v.points[k] = std::numeric_limits<float>::quiet_NaN();
    test::StoreDetections(catalog, s);
    for (int c = 0; c < 3; ++c) {
      Keypoints2d manual;
      manual.fill(std::numeric_limits<float>::quiet_NaN());
      const Eigen::Vector2d px = s.rig.cameras[c].Project(s.truth[0][0]);
      manual[0] = static_cast<float>(px.x());
      manual[1] = static_cast<float>(px.y());
      manual[2] = 1.0f;
      catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{{s.frames[0], s.cameras[c], KeypointSource::kManual, manual}});
    }
  }
  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "man"}) == 0);
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto r0 = catalog.Keypoints3dOfFrame(s.frames[0]);
  const auto r1 = catalog.Keypoints3dOfFrame(s.frames[1]);
  REQUIRE(r0);
  REQUIRE(r1);
  CHECK((r0->flags[0] & kJointAnnotated));
  CHECK((r0->flags[0] & kJointMeasured));
  CHECK(r0->joints[4] == 3);
  CHECK((Eigen::Vector3d(r0->joints[0], r0->joints[1], r0->joints[2]) - s.truth[0][0]).norm() < 1e-4);
  CHECK_FALSE((r1->flags[0] & kJointMeasured));
  CHECK((r1->flags[0] & kJointNeedsReview));
  const auto frames = catalog.Frames(s.sequence);
  CHECK_FALSE(frames[0].needs_review);
  CHECK(frames[1].needs_review);
}

TEST_CASE("a camera the calibration left out is named and unused, the other cameras triangulate", "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  test::SyntheticSession s;
  const int left_out = 7;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "gap", 12, 6, test::NoiseModel(), 3);
    test::StoreDetections(catalog, s);
    // A newer calibration without camera 7, as handrig-calibrate stores one when it excludes a camera.
    std::vector<CameraParameters> params;
    for (int c = 0; c < s.rig.size(); ++c)
      if (c != left_out) params.push_back(ParametersOf(s.cameras[c], s.rig.cameras[c]));
    catalog.AddCalibration({calibration_id_t(), s.session, 0, "test", 0.2, "", "{}"}, params);
    CHECK_THROWS_WITH(catalog.LoadRig(s.session), Catch::Contains(s.rig.cameras[left_out].name));
  }
  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "gap", "--summary-json", (dir / "t.json").string()}) ==
          0);
  const auto summary = ReadJson(dir / "t.json");
  REQUIRE(summary["uncalibrated_cameras"].size() == 1);
  CHECK(summary["uncalibrated_cameras"][0] == s.rig.cameras[left_out].name);
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto rows = catalog.Keypoints3dOfSequence(s.sequence);
  REQUIRE(rows.size() == 6u);
  double sum_mm = 0;
  int n = 0;
  for (size_t f = 0; f < rows.size(); ++f) {
    for (int j = 0; j < kFrameJoints; ++j) {
      if (!(rows[f].flags[j] & kJointMeasured)) continue;
      CHECK_FALSE((rows[f].inliers[j] >> left_out) & 1);  // never an inlier view
      const float* p = &rows[f].joints[j * 5];
      sum_mm += 1000 * (Eigen::Vector3d(p[0], p[1], p[2]) - s.truth[f][j]).norm();
      ++n;
    }
    for (const auto& v : catalog.ViewScoresOfFrame(s.frames[f]))
      if (v.camera == s.cameras[left_out]) CHECK_FALSE(v.rank.has_value());  // never offered to annotators
  }
  REQUIRE(n > 6 * 42 / 2);
  CHECK(sum_mm / n < 3.0);
}

TEST_CASE("handrig-triangulate refuses bad input with exit 1 and stores nothing", "[triangulate]") {
  TempDir dir;
  const auto db = dir / "c.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    auto s = test::MakeSyntheticSession(catalog, "bad", 4, 2, test::NoiseModel(), 2);
    test::StoreDetections(catalog, s);
    catalog.AddSession({session_id_t(), "nocal", "", "synth", "", "{}"});
  }
  CHECK(Triangulate({"--catalog", db.string(), "--session", "nope"}) == 1);
  CHECK(Triangulate({"--catalog", db.string(), "--session", "nocal"}) == 1);
  CHECK(Triangulate({"--catalog", db.string(), "--session", "bad", "--sequence", "other"}) == 1);
  CHECK(Triangulate({"--catalog", db.string(), "--session", "bad", "--threshold-px", "-1"}) == 1);
  CHECK(Triangulate({"--catalog", db.string(), "--session", "bad", "--cutoff-hz", "20"}) == 1);  // >= fps / 2
  Catalog catalog(db, OpenMode::kReadOnly);
  for (const auto& [table, count] : catalog.TableCounts())
    if (table == "keypoints3d" || table == "view_scores" || table == "runs") CHECK(count == 0);
}

TEST_CASE("temporal stage: gaps up to N frames filled and flagged, zero-phase low-pass", "[triangulate][temporal]") {
  // filtfilt keeps a constant and a slow ramp, and removes most of a fast oscillation without a phase shift.
  std::vector<double> ramp, fast;
  for (int i = 0; i < 120; ++i) {
    ramp.push_back(0.5 + 0.001 * i);
    fast.push_back(std::sin(2 * M_PI * 12.0 * i / 30.0));
  }
  const auto r = FiltFilt(ramp, 3.0, 30.0);
  for (int i = 0; i < 120; ++i) CHECK(r[i] == Approx(ramp[i]).margin(5e-5));
  const auto f = FiltFilt(fast, 3.0, 30.0);
  double peak = 0;
  for (int i = 20; i < 100; ++i) peak = std::max(peak, std::abs(f[i]));
  CHECK(peak < 0.05);

  std::vector<Keypoints3dRow> rows(40);
  std::vector<int64_t> index;
  for (int i = 0; i < 40; ++i) {
    index.push_back(i);
    rows[i].joints.fill(std::numeric_limits<float>::quiet_NaN());
    const bool gap = (i >= 10 && i < 13) || (i >= 20 && i < 30);  // 3 frames, then 10 frames
    if (gap) continue;
    for (int j = 0; j < kFrameJoints; ++j) {
      rows[i].joints[j * 5] = 0.01f * i;
      rows[i].joints[j * 5 + 1] = 0.0f;
      rows[i].joints[j * 5 + 2] = 1.0f;
      rows[i].joints[j * 5 + 3] = 0.5f;
      rows[i].joints[j * 5 + 4] = 10;
      rows[i].flags[j] = kJointMeasured;
    }
  }
  TemporalOptions o;
  o.max_gap_frames = 5;
  const TemporalSummary t = ApplyTemporal(index, 30.0, o, &rows);
  CHECK(t.joints_filled == 3 * kFrameJoints);
  for (int i = 10; i < 13; ++i) {
    CHECK(rows[i].flags[0] == kJointFilled);
    CHECK(rows[i].joints[0] == Approx(0.01 * i).margin(1e-6));
    CHECK(std::isnan(rows[i].joints[3]));
  }
  for (int i = 20; i < 30; ++i) CHECK(std::isnan(rows[i].joints[0]));  // longer than N: left missing
  o.cutoff_hz = 4.0;
  o.max_gap_frames = 0;
  const TemporalSummary t2 = ApplyTemporal(index, 30.0, o, &rows);
  CHECK(t2.joints_smoothed == 30 * kFrameJoints);  // frames 0-19 and 30-39 (the 3 filled frames joined the run)
  CHECK((rows[5].flags[0] & kJointSmoothed));
  CHECK(rows[5].joints[0] == Approx(0.05).margin(1e-5));
}

}  // namespace
}  // namespace handrig

namespace handrig {
namespace {

TEST_CASE("handrig-triangulate --fill-gaps --cutoff-hz: filled joints flagged as filled, never as measured",
          "[triangulate][temporal]") {
  TempDir dir;
  const auto db = dir / "c.db";
  test::NoiseModel clean;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  test::SyntheticSession s;
  const int wrist = FrameIndex(Hand::kRight, Joint::kWrist);
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "tmp", 8, 30, clean, 6);
    for (int f : {12, 13})  // the right wrist unseen in two frames
      for (auto& v : s.views[f]) v.points[wrist * 3 + 2] = 0.1f;
    test::StoreDetections(catalog, s);
  }
  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "tmp", "--fill-gaps", "3", "--cutoff-hz", "5",
                       "--summary-json", (dir / "t.json").string()}) == 0);
  const auto summary = ReadJson(dir / "t.json");
  CHECK(summary["sequences"][0]["temporal"]["joints_filled"] == 2);
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto rows = catalog.Keypoints3dOfSequence(s.sequence);
  REQUIRE(rows.size() == 30u);
  for (int f : {12, 13}) {
    CHECK((rows[f].flags[wrist] & kJointFilled));
    CHECK_FALSE((rows[f].flags[wrist] & kJointMeasured));
    CHECK(rows[f].joints[wrist * 5 + 4] == 0);
    CHECK(std::isfinite(rows[f].joints[wrist * 5]));
  }
  CHECK((rows[5].flags[wrist] & kJointSmoothed));
  CHECK((rows[5].flags[wrist] & kJointMeasured));
}

TEST_CASE("handrig-triangulate on a session without 2D keypoints exits 1 saying to import first, storing nothing",
          "[triangulate][refuse]") {
  TempDir dir;
  const auto db = dir / "c.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    test::MakeSyntheticSession(catalog, "bare", 8, 6, test::NoiseModel(), 2);  // frames and cameras, no detections
  }
  CHECK(Triangulate({"--catalog", db.string(), "--session", "bare"}) == 1);
  Catalog catalog(db);
  TriangulateOptions o;
  o.session = "bare";
  CHECK_THROWS_WITH(TriangulateSession(catalog, o),
                    Catch::Contains("of session 'bare' has no 2D keypoints") && Catch::Contains("handrig-import"));
  CHECK(catalog.Runs().empty());
}

}  // namespace
}  // namespace handrig
