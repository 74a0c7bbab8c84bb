// End to end through the executables: handrig-synth writes and registers a session, handrig-import reads its
// folder as it is, handrig-triangulate runs, handrig-catalog evaluate compares with the ground truth. And the
// stage's catalogue paths (its own reader connection, the caller's open transaction, frame ids that are not
// consecutive, any batch size) give the same joints.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "tests/test_util.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/triangulate_stage.h"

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

// A copy of `s`'s cameras and calibration as session `name`; frames of sequence `name`_seq are added in the given
// index runs with `gap` frames of another sequence between the runs (so that their ids are not consecutive).
struct CopiedSession {
  sequence_id_t sequence;
  std::vector<frame_id_t> frames;  // by frame index
  std::vector<Keypoints2dRow> rows;
};
CopiedSession CopySession(Catalog& catalog, const test::SyntheticSession& s, const std::string& name,
                          const std::vector<std::pair<int, int>>& runs, int gap) {
  CopiedSession out;
  const session_id_t session = catalog.AddSession({session_id_t(), name, "", "synth", "", "{}"});
  std::vector<camera_id_t> cameras;
  std::vector<CameraParameters> params;
  for (const Camera& cam : s.rig.cameras) {
    CameraInfo info;
    info.session = session;
    info.name = cam.name;
    info.width = cam.width;
    info.height = cam.height;
    cameras.push_back(catalog.AddCamera(info));
    params.push_back(ParametersOf(cameras.back(), cam));
  }
  CalibrationInfo calib;
  calib.session = session;
  calib.method = "synthetic";
  catalog.AddCalibration(calib, params);
  out.sequence = catalog.AddSequence({sequence_id_t(), session, name + "_seq", "random", 30.0, 0});
  const sequence_id_t other = catalog.AddSequence({sequence_id_t(), session, name + "_other", "random", 30.0, 0});
  out.frames.resize(s.frames.size());
  int other_index = 0;
  std::vector<frame_id_t> other_frames;
  for (const auto& [first, last] : runs) {
    std::vector<FrameInfo> frames;
    for (int f = first; f <= last; ++f) frames.push_back({frame_id_t(), out.sequence, f, f / 30.0, false});
    const auto ids = catalog.AddFrames(frames);
    for (int f = first; f <= last; ++f) out.frames[f] = ids[f - first];
    std::vector<FrameInfo> between;
    for (int k = 0; k < gap; ++k)
      between.push_back({frame_id_t(), other, other_index + k, (other_index + k) / 30.0, false});
    other_index += gap;
    // The other sequence's frames have 2D rows too: a read of the wrong frames would show.
    if (gap)
      for (frame_id_t id : catalog.AddFrames(between)) other_frames.push_back(id);
  }
  for (size_t f = 0; f < s.frames.size(); ++f)
    for (size_t c = 0; c < cameras.size(); ++c)
      out.rows.push_back({out.frames[f], cameras[c], KeypointSource::kDetector, s.views[f][c].points});
  for (frame_id_t id : other_frames)
    for (size_t c = 0; c < cameras.size(); ++c)
      out.rows.push_back({id, cameras[c], KeypointSource::kDetector, s.views[0][c].points});
  return out;
}

void RequireSameJoints(const std::vector<Keypoints3dRow>& a, const std::vector<Keypoints3dRow>& b) {
  REQUIRE(a.size() == b.size());
  for (size_t f = 0; f < a.size(); ++f) {
    INFO("frame " << f);
    int measured = 0;
    for (int j = 0; j < kFrameJoints; ++j) {
      CHECK(a[f].flags[j] == b[f].flags[j]);
      CHECK(a[f].inliers[j] == b[f].inliers[j]);
      measured += (a[f].flags[j] & kJointMeasured) != 0;
    }
    CHECK(measured > 30);
    for (int k = 0; k < kFrameJoints * 5; ++k)
      if (std::isfinite(a[f].joints[k]) || std::isfinite(b[f].joints[k])) CHECK(a[f].joints[k] == b[f].joints[k]);
  }
}

TEST_CASE("the stage's catalogue paths give the same joints: own reader, open transaction, scattered ids, batches",
          "[triangulate]") {
  TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const test::SyntheticSession s = test::MakeSyntheticSession(catalog, "a", 12, 10, test::NoiseModel(), 5);
  test::StoreDetections(catalog, s);
  TriangulateOptions o;
  o.session = "a";
  o.progress = false;
  const nlohmann::json first = TriangulateSession(catalog, o);
  CHECK(first["sequences"][0]["rows_2d"] == 12 * 10);
  const std::vector<Keypoints3dRow> reference = catalog.Keypoints3dOfSequence(s.sequence);
  REQUIRE(reference.size() == 10u);

  SECTION("frame ids with gaps, batches of 3 frames straddling them") {
    const CopiedSession b = CopySession(catalog, s, "b", {{0, 4}, {5, 6}, {7, 9}}, 2);
    catalog.PutKeypoints2d(b.rows);
    o.session = "b";
    o.sequence = "b_seq";
    o.batch_frames = 3;
    const nlohmann::json summary = TriangulateSession(catalog, o);
    CHECK(summary["sequences"][0]["rows_2d"] == 12 * 10);
    RequireSameJoints(catalog.Keypoints3dOfSequence(b.sequence), reference);
  }
  SECTION("inside the caller's open transaction, whose rows only its own connection sees") {
    auto tx = catalog.Begin();
    const CopiedSession c = CopySession(catalog, s, "c", {{0, 9}}, 0);
    catalog.PutKeypoints2d(c.rows);
    o.session = "c";
    o.sequence = "c_seq";
    o.batch_frames = 4;
    const nlohmann::json summary = TriangulateSession(catalog, o);
    tx.Commit();
    CHECK(summary["sequences"][0]["rows_2d"] == 12 * 10);
    RequireSameJoints(catalog.Keypoints3dOfSequence(c.sequence), reference);
  }
  SECTION("a re-run replaces the rows and the view scores") {
    const nlohmann::json again = TriangulateSession(catalog, o);
    CHECK(again["frames"] == 10);
    RequireSameJoints(catalog.Keypoints3dOfSequence(s.sequence), reference);
    for (frame_id_t f : s.frames) CHECK(catalog.ViewScoresOfFrame(f).size() == 12u);
  }
}

}  // namespace
}  // namespace handrig
