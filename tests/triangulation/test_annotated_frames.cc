// A re-run of handrig-triangulate over frames the annotators made: submitted frames, and frames in progress whose
// joints were saved, keep their joints, review flag and view scores; --overwrite-annotated recomputes them.
#include <catch2/catch.hpp>
#include <cmath>
#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "core/catalog_annotation.h"
#include "core/catalog_runs.h"
#include "core/catalog_triangulation.h"
#include "tests/test_util.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/triangulate_stage.h"

namespace handrig {
namespace {

using test::TempDir;

int Triangulate(std::vector<std::string> args) {
  std::vector<std::string> all = {"handrig-triangulate", "--quiet", "--log-level", "warn"};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  return RunTriangulate(static_cast<int>(argv.size()), argv.data());
}

// What an annotator's Save (in progress) or Submit stores (annotator/annotation_model.cc StoreJoints): the
// frame's joints of method "annotated" and, for a Submit, needs_review cleared, through StoreFrame.
void Store(Catalog& catalog, frame_id_t frame, AnnotationState state, float marker) {
  REQUIRE(ClaimFrame(catalog, frame, "alice", 120).annotator == "alice");
  Keypoints3dRow row;
  row.frame = frame;
  row.joints.fill(marker);
  row.flags.fill(kJointMeasured | kJointAnnotated);
  row.inliers.fill(7);
  row.method = kAnnotatedMethod;
  FrameStatus status;
  status.frame = frame;
  status.state = state;
  status.annotator = "alice";
  REQUIRE_FALSE(StoreFrame(catalog, status, [&] {
    catalog.PutKeypoints3d(std::span<const Keypoints3dRow>(&row, 1));
    if (state == AnnotationState::kSubmitted) catalog.SetNeedsReview(frame, false);
  }));
}

TEST_CASE("a re-run of handrig-triangulate keeps submitted frames and saved joints, --overwrite-annotated does not",
          "[triangulate][annotated]") {
  TempDir dir;
  const auto db = dir / "c.db";
  test::NoiseModel clean;
  clean.outlier_view_rate = clean.swap_rate = clean.miss_rate = clean.low_conf_joint_rate = 0;
  test::SyntheticSession s;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "ann", 6, 4, clean, 4);
    // The detector misses the left wrist everywhere: every frame needs review after triangulation.
    for (auto& frame : s.views)
      for (auto& v : frame)
        for (int k = 0; k < 3; ++k) v.points[k] = std::numeric_limits<float>::quiet_NaN();
    test::StoreDetections(catalog, s);
  }
  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "ann"}) == 0);
  std::vector<ViewScore> scores_before;
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    for (const FrameInfo& f : catalog.Frames(s.sequence)) REQUIRE(f.needs_review);
    Store(catalog, s.frames[0], AnnotationState::kSubmitted, 0.25f);  // submitted
    Store(catalog, s.frames[1], AnnotationState::kInProgress, 0.5f);  // in progress, joints saved
    PutFrameStatus(catalog, {s.frames[2], AnnotationState::kInProgress, "alice", "", "", false});  // edits only
    scores_before = catalog.ViewScoresOfFrame(s.frames[0]);
    REQUIRE(!scores_before.empty());
    // What would otherwise change: the view scores of the kept frames.
    const std::vector<FrameInfo> frames = catalog.Frames(s.sequence);
    std::vector<ViewScore> marked;
    for (int f : {0, 1})
      for (ViewScore v : catalog.ViewScoresOfFrame(s.frames[f])) {
        v.score = 0.125;
        marked.push_back(v);
      }
    ReplaceViewScores(catalog, std::span(frames).first(2), marked);
  }

  for (const std::vector<std::string>& extra :
       {std::vector<std::string>{}, std::vector<std::string>{"--fill-gaps", "2"}}) {
    INFO(extra.size());
    const auto summary_path = dir / "kept.json";
    std::vector<std::string> args = {"--catalog", db.string(),      "--session",
                                     "ann",       "--summary-json", summary_path.string()};
    args.insert(args.end(), extra.begin(), extra.end());
    REQUIRE(Triangulate(args) == 0);
    const auto summary = nlohmann::json::parse(test::ReadFile(summary_path));
    CHECK(summary["frames_kept_annotated"] == 2);
    CHECK(summary["sequences"][0]["frames_kept_submitted"] == 1);
    CHECK(summary["sequences"][0]["frames_kept_in_progress"] == 1);
    CHECK(summary["frames"] == 2);  // recomputed
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto frames = catalog.Frames(s.sequence);
    CHECK_FALSE(frames[0].needs_review);  // as Submit left it
    CHECK(frames[1].needs_review);
    CHECK(frames[2].needs_review);
    for (int f : {0, 1}) {
      const auto k = catalog.Keypoints3dOfFrame(s.frames[f]);
      REQUIRE(k);
      CHECK(k->method == "annotated");
      CHECK(k->joints[0] == (f == 0 ? 0.25f : 0.5f));
      CHECK(k->flags[5] == (kJointMeasured | kJointAnnotated));
      for (const ViewScore& v : catalog.ViewScoresOfFrame(s.frames[f])) CHECK(v.score == 0.125);
    }
    CHECK(catalog.ViewScoresOfFrame(s.frames[0]).size() == scores_before.size());
    for (int f : {2, 3}) {
      const auto k = catalog.Keypoints3dOfFrame(s.frames[f]);
      REQUIRE(k);
      CHECK(k->method == "robust+swap");
    }
    CHECK(FrameStatusOf(catalog, s.frames[0])->state == AnnotationState::kSubmitted);
    CHECK(StateOfRun(catalog, run_id_t(summary["run_id"].get<int64_t>())) == RunState::kComplete);
  }

  REQUIRE(Triangulate({"--catalog", db.string(), "--session", "ann", "--overwrite-annotated", "--summary-json",
                       (dir / "all.json").string()}) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "all.json"));
  CHECK(summary["frames_kept_annotated"] == 0);
  CHECK(summary["frames"] == 4);
  Catalog catalog(db, OpenMode::kReadOnly);
  for (int f = 0; f < 4; ++f) CHECK(catalog.Keypoints3dOfFrame(s.frames[f])->method == "robust+swap");
  CHECK(catalog.Frames(s.sequence)[0].needs_review);
  CHECK(FrameStatusOf(catalog, s.frames[0])->state == AnnotationState::kSubmitted);  // the status is the annotators'
}

}  // namespace
}  // namespace handrig
