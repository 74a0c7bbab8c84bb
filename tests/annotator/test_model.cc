// The annotation model without a window: edits written at once, undo/redo, claims, a busy catalogue, the
// view picker, Check Label, the Clear buttons, Submit, Download, and the end-to-end MPJPE gain.
#include <fmt/format.h>
#include <sqlite3.h>

#include <QElapsedTimer>
#include <QThread>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>

#include "annotator/annotation_model.h"
#include "capture/frame_images.h"
#include "core/catalog_annotation.h"
#include "tests/annotator/annotator_fixture.h"

namespace handrig {
namespace {

using test::TempDir;
namespace fs = std::filesystem;

AnnotationModelOptions Options(const std::string& who = "alice") {
  AnnotationModelOptions o;
  o.session = "ann";
  o.annotator = who;
  o.save_wait_ms = 20;
  o.retry_ms = 20;
  return o;
}

int ViewOf(const AnnotationModel& m, const std::string& name) {
  for (size_t c = 0; c < m.cameras().size(); ++c)
    if (m.cameras()[c].name == name) return static_cast<int>(c);
  return -1;
}

// True joints of a frame (from the catalogue's ground truth).
std::array<Eigen::Vector3d, kFrameJoints> Truth(Catalog& c, const AnnotationModel& m, frame_id_t frame) {
  std::array<Eigen::Vector3d, kFrameJoints> out;
  for (const auto& g : c.GroundTruthOfSequence(m.sequence().id))
    if (g.frame == frame)
      for (int j = 0; j < kFrameJoints; ++j)
        out[j] = Eigen::Vector3d(g.joints[j * 3], g.joints[j * 3 + 1], g.joints[j * 3 + 2]);
  return out;
}

// Mean joint error (mm) over joints present in both, and how many.
std::pair<double, int> Mpjpe(const Keypoints3dRow& row, const std::array<Eigen::Vector3d, kFrameJoints>& truth) {
  double sum = 0;
  int n = 0;
  for (int j = 0; j < kFrameJoints; ++j) {
    if (!std::isfinite(row.joints[j * 5])) continue;
    sum += (Eigen::Vector3d(row.joints[j * 5], row.joints[j * 5 + 1], row.joints[j * 5 + 2]) - truth[j]).norm();
    ++n;
  }
  return {n ? 1000 * sum / n : 0, n};
}

void WaitUntil(const std::function<bool()>& done, int ms = 5000) {
  QElapsedTimer t;
  t.start();
  while (!done() && t.elapsed() < ms) {
    QCoreApplication::processEvents(QEventLoop::AllEvents, 10);
    QThread::msleep(5);
  }
}

TEST_CASE("every edit is in the catalogue at once: its manual row and its log row", "[annotator][model]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(1);
  const frame_id_t f = m.frame().info.id;
  const int v = m.frame().slots[0];
  REQUIRE(m.PlacePoint(v, 5, 100.5f, 60.25f));
  auto rows = catalog.Keypoints2dOfFrame(f, KeypointSource::kManual);
  REQUIRE(rows.size() == 1);
  CHECK(rows[0].camera == m.cameras()[v].id);
  CHECK(rows[0].points[5 * 3] == 100.5f);
  CHECK(rows[0].points[5 * 3 + 1] == 60.25f);
  auto log = catalog.AnnotationsOfFrame(f);
  REQUIRE(log.size() == 1);
  CHECK(log[0].action == "place");
  CHECK(log[0].annotator == "alice");
  CHECK_FALSE(log[0].before);
  REQUIRE(log[0].after);
  CHECK((*log[0].after)[0] == 100.5f);
  REQUIRE(m.PlacePoint(v, 5, 110, 61));
  log = catalog.AnnotationsOfFrame(f);
  REQUIRE(log.size() == 2);
  CHECK(log[1].action == "move");
  CHECK((*log[1].before)[0] == 100.5f);
  REQUIRE(m.MarkOccluded(v, 6));
  rows = catalog.Keypoints2dOfFrame(f, KeypointSource::kManual);
  CHECK(std::isnan(rows[0].points[6 * 3]));
  CHECK(rows[0].points[6 * 3 + 2] == 0.0f);
  CHECK(m.frame().views[v].State(6, m.min_confidence()) == PointState::kOccluded);
  REQUIRE(m.DeletePoint(v, 5));
  REQUIRE(m.DeletePoint(v, 6));
  CHECK(catalog.Keypoints2dOfFrame(f, KeypointSource::kManual).empty());  // nothing left: the row went
  CHECK(catalog.AnnotationsOfFrame(f).size() == 5);
  const auto status = FrameStatusOf(catalog, f);
  REQUIRE(status);
  CHECK(status->state == AnnotationState::kInProgress);
  CHECK(status->annotator == "alice");
  CHECK(m.pending_writes() == 0);
}

TEST_CASE("undo and redo cover every edit, also across frames, and are written too", "[annotator][model]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(0);
  const frame_id_t f0 = m.frame().info.id;
  const int v = m.frame().slots[1];
  REQUIRE(m.PlacePoint(v, 3, 50, 40));
  REQUIRE(m.PlacePoint(v, 3, 55, 45));
  m.GoToFrame(2);
  REQUIRE(m.PlacePoint(v, 30, 200, 100));
  const frame_id_t f2 = m.frame().info.id;
  CHECK(m.undo_stack()->count() == 3);
  REQUIRE(m.Undo());  // frame 2's point
  CHECK(catalog.Keypoints2dOfFrame(f2, KeypointSource::kManual).empty());
  REQUIRE(m.Undo());  // the move on frame 0: the model goes back to frame 0 to show it
  CHECK(m.current() == 0);
  auto rows = catalog.Keypoints2dOfFrame(f0, KeypointSource::kManual);
  REQUIRE(rows.size() == 1);
  CHECK(rows[0].points[9] == 50);
  CHECK(m.frame().views[v].manual[9] == 50);
  REQUIRE(m.Redo());
  rows = catalog.Keypoints2dOfFrame(f0, KeypointSource::kManual);
  CHECK(rows[0].points[9] == 55);
  REQUIRE(m.Redo());
  CHECK(m.current() == 2);
  CHECK(catalog.Keypoints2dOfFrame(f2, KeypointSource::kManual).size() == 1);
  const auto log = catalog.AnnotationsOfFrame(f0);
  REQUIRE(log.size() == 4);
  CHECK(log[2].action == "undo move");
  CHECK(log[3].action == "move");
  CHECK_FALSE(m.Redo());  // nothing left to redo
}

TEST_CASE("undo and redo on a frame another annotator has claimed since are refused, naming them",
          "[annotator][model][claims]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog a_cat(test::CopyCatalog(dir), OpenMode::kReadWrite);
  Catalog b_cat(dir / "c.db", OpenMode::kReadWrite);
  AnnotationModel alice(&a_cat, Options("alice"));
  AnnotationModel bob(&b_cat, Options("bob"));
  alice.GoToFrame(1);
  const frame_id_t f1 = alice.frame().info.id;
  const int v = alice.frame().slots[0];
  REQUIRE(alice.PlacePoint(v, 4, 70, 50));
  alice.GoToFrame(3);  // her claim on frame 1 goes
  bob.GoToFrame(1);    // and Bob takes it
  REQUIRE(bob.frame().Editable("bob"));
  auto manual = [&] { return b_cat.Keypoints2dOfFrame(f1, KeypointSource::kManual); };
  REQUIRE(manual().size() == 1);

  // Alice's undo would change Bob's frame under him: refused, the stack and the catalogue as they were.
  CHECK_FALSE(alice.Undo());
  CHECK(alice.last_message().find("undo place: frame " + std::to_string(alice.frames()[1].index) +
                                  " is in progress by bob") != std::string::npos);
  CHECK(alice.current() == 1);  // she is shown the frame, read only
  CHECK_FALSE(alice.frame().Editable("alice"));
  CHECK(alice.undo_stack()->index() == 1);
  REQUIRE(manual().size() == 1);
  CHECK(manual()[0].points[4 * 3] == 70);
  CHECK(a_cat.AnnotationsOfFrame(f1).size() == 1);  // no "undo place" logged

  // Bob leaves: the undo goes through (Alice claims the frame again).
  bob.GoToFrame(4);
  REQUIRE(alice.Undo());
  CHECK(alice.frame().Editable("alice"));
  CHECK(manual().empty());
  CHECK(alice.undo_stack()->index() == 0);

  // The same for redo.
  alice.GoToFrame(3);
  bob.GoToFrame(1);
  CHECK_FALSE(alice.Redo());
  CHECK(alice.last_message().find("redo place") != std::string::npos);
  CHECK(alice.last_message().find("in progress by bob") != std::string::npos);
  CHECK(manual().empty());
  CHECK(alice.undo_stack()->index() == 0);
  bob.GoToFrame(4);
  REQUIRE(alice.Redo());
  REQUIRE(manual().size() == 1);
  CHECK(manual()[0].points[4 * 3] == 70);
  CHECK(a_cat.AnnotationsOfFrame(f1).size() == 3);  // place, undo place, place
}

TEST_CASE("the six views shown are the six best-ranked, the view picker swaps one and it is remembered",
          "[annotator][model][views]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  int swapped_in = -1;
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    AnnotationModel m(&catalog, Options());
    m.GoToFrame(3);
    const auto scores = catalog.ViewScoresOfFrame(m.frame().info.id);
    for (const ViewScore& s : scores) {
      if (!s.rank) continue;
      const int view = ViewOf(m, [&] {
        for (const auto& c : m.cameras())
          if (c.id == s.camera) return c.name;
        return std::string();
      }());
      CHECK(m.frame().slots[*s.rank - 1] == view);
    }
    int ranked = 0;
    for (const ViewScore& s : scores) ranked += s.rank.has_value();
    CHECK(ranked == kAnnotatorViews);
    // The best unranked camera goes into slot 4.
    for (size_t c = 0; c < m.cameras().size(); ++c)
      if (std::find(m.frame().slots.begin(), m.frame().slots.end(), static_cast<int>(c)) == m.frame().slots.end())
        swapped_in = static_cast<int>(c);
    REQUIRE(swapped_in >= 0);
    REQUIRE(m.ChooseView(3, swapped_in));
    CHECK(m.frame().slots[3] == swapped_in);
    CHECK(m.frame().ranked[3] != swapped_in);
  }
  Catalog catalog(db, OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(2);
  CHECK(m.frame().slots[3] != swapped_in);  // kept for that frame only
  m.GoToFrame(3);
  CHECK(m.frame().slots[3] == swapped_in);
  m.undo_stack()->clear();
}

TEST_CASE("a frame claimed by another annotator is read only until the claim goes", "[annotator][model][claims]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog a_cat(test::CopyCatalog(dir), OpenMode::kReadWrite);
  Catalog b_cat(dir / "c.db", OpenMode::kReadWrite);
  auto a = std::make_unique<AnnotationModel>(&a_cat, Options("alice"));
  AnnotationModel b(&b_cat, Options("bob"));
  a->GoToFrame(1);
  b.GoToFrame(1);
  const int v = b.frame().slots[0];
  CHECK_FALSE(b.frame().Editable("bob"));
  REQUIRE(b.frame().claim);
  CHECK(b.frame().claim->annotator == "alice");
  CHECK_FALSE(b.PlacePoint(v, 2, 10, 10));
  CHECK(b.last_message().find("in progress by alice") != std::string::npos);
  CHECK(a->PlacePoint(v, 2, 20, 20));
  // Bob sees Alice's claim in the sequence's claims; a stale claim (expired) is free again.
  const auto claims = b.Claims();
  REQUIRE(claims.size() == 1);
  CHECK(claims[0].annotator == "alice");
  ClaimFrame(a_cat, a->frame().info.id, "alice", 1, UnixNow() - 10);  // Alice's heartbeat stopped long ago
  CHECK(b.PlacePoint(v, 2, 30, 30));
  // Alice leaves frame 1 (her claim is gone): Bob's frame 2 is his once he goes there.
  a.reset();
  b.GoToFrame(2);
  CHECK(b.frame().Editable("bob"));
  const auto rows = b_cat.Keypoints2dOfFrame(b_cat.Frames(b.sequence().id)[1].id, KeypointSource::kManual);
  REQUIRE(rows.size() == 1);
  CHECK(rows[0].points[2 * 3] == 30);  // both edits were kept in order
}

TEST_CASE("a busy catalogue makes an edit wait as 'saving…' and it is written once the lock goes",
          "[annotator][model][busy]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  Catalog catalog(db, OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(0);
  const int v = m.frame().slots[0];
  sqlite3* other = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &other) == SQLITE_OK);
  REQUIRE(sqlite3_exec(other, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) == SQLITE_OK);
  bool saving_seen = false;
  QObject::connect(&m, &AnnotationModel::savingChanged, [&](bool s) { saving_seen |= s; });
  REQUIRE(m.PlacePoint(v, 7, 120, 80));
  REQUIRE(m.PlacePoint(v, 8, 121, 81));
  CHECK(m.saving());
  CHECK(m.pending_writes() == 2);
  CHECK(saving_seen);
  CHECK(m.last_message().find("saving") != std::string::npos);
  CHECK(m.frame().views[v].manual[7 * 3] == 120);  // shown at once
  WaitUntil([&] { return false; }, 150);           // retries while the lock is held
  CHECK(m.pending_writes() == 2);
  REQUIRE(sqlite3_exec(other, "COMMIT", nullptr, nullptr, nullptr) == SQLITE_OK);
  sqlite3_close(other);
  WaitUntil([&] { return !m.saving(); });
  CHECK_FALSE(m.saving());
  const auto rows = catalog.Keypoints2dOfFrame(m.frame().info.id, KeypointSource::kManual);
  REQUIRE(rows.size() == 1);
  CHECK(rows[0].points[7 * 3] == 120);
  CHECK(rows[0].points[8 * 3] == 121);
  CHECK(catalog.AnnotationsOfFrame(m.frame().info.id).size() == 2);
}

TEST_CASE("a Submit that waited for a busy catalogue is refused when the frame was taken over meanwhile",
          "[annotator][model][busy][submitted]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  Catalog catalog(db, OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options("alice"));
  m.GoToFrame(1);
  const frame_id_t frame = m.frame().info.id;
  const int64_t index = m.frame().info.index;
  const bool needs_review = catalog.Frames(m.sequence().id)[1].needs_review;
  const auto joints_before = catalog.Keypoints3dOfFrame(frame);
  REQUIRE(m.PlacePoint(m.frame().slots[0], 4, 70, 50));
  REQUIRE_FALSE(m.saving());
  sqlite3* other = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &other) == SQLITE_OK);
  REQUIRE(sqlite3_exec(other, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) == SQLITE_OK);
  REQUIRE(m.Submit());  // shown at once, waiting for the lock
  CHECK(m.saving());
  // Meanwhile Alice's claim went to Bob (as when her lease ran out and he opened the frame).
  const std::string take =
      "UPDATE frame_claims SET annotator = 'bob', expires_at = " + std::to_string(UnixNow() + 600) +
      " WHERE frame_id = " + std::to_string(frame.value);
  REQUIRE(sqlite3_exec(other, take.c_str(), nullptr, nullptr, nullptr) == SQLITE_OK);
  REQUIRE(sqlite3_exec(other, "COMMIT", nullptr, nullptr, nullptr) == SQLITE_OK);
  sqlite3_close(other);
  WaitUntil([&] { return !m.saving(); });
  REQUIRE_FALSE(m.saving());
  CHECK(m.last_refusal() == "submit: frame " + std::to_string(index) + " is in progress by bob");
  CHECK(m.last_message() == m.last_refusal());
  // Nothing of the Submit was stored, and the tool shows what the catalogue holds.
  const auto st = FrameStatusOf(catalog, frame);
  REQUIRE(st);
  CHECK(st->state == AnnotationState::kInProgress);
  CHECK(st->annotator == "alice");
  CHECK(m.frame().status.state == AnnotationState::kInProgress);
  CHECK(catalog.Frames(m.sequence().id)[1].needs_review == needs_review);
  CHECK(m.frames()[1].needs_review == needs_review);
  const auto joints_after = catalog.Keypoints3dOfFrame(frame);
  REQUIRE(joints_after.has_value() == joints_before.has_value());
  if (joints_after) CHECK(joints_after->method == joints_before->method);
  for (const auto& a : catalog.AnnotationsOfFrame(frame)) CHECK(a.action != "submit");
}

TEST_CASE("Check Label flags a joint moved 3 cm off and a left/right mix-up", "[annotator][model][check]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(2);
  const auto truth = Truth(catalog, m, m.frame().info.id);
  const int joint = FrameIndex(Hand::kLeft, Joint::kIndexPip);
  // The index PIP placed 3 cm off in every slot view (an annotator's systematic mistake).
  const Eigen::Vector3d off = truth[joint] + Eigen::Vector3d(0.03, 0, 0);
  // Its neighbours (index MCP and DIP) are placed where they are, so that both bones are measured.
  for (int view : m.frame().slots) {
    const Camera& cam = m.rig().cameras[view];
    for (const auto& [j, X] :
         {std::pair{joint, off}, std::pair{joint - 1, truth[joint - 1]}, std::pair{joint + 1, truth[joint + 1]}}) {
      const Eigen::Vector2d p = cam.Project(X);
      REQUIRE(m.PlacePoint(view, j, static_cast<float>(p.x()), static_cast<float>(p.y())));
    }
  }
  REQUIRE(m.Triangulate());
  auto problems = m.CheckLabel();
  const bool bone = std::any_of(problems.begin(), problems.end(), [&](const LabelProblem& p) {
    return p.kind == LabelProblem::kBoneLength && p.joint == joint;
  });
  CHECK(bone);
  // The left wrist placed on the right wrist in one view: a left/right mix-up.
  m.ClearAll();
  REQUIRE(m.Triangulate());
  problems = m.CheckLabel();
  CHECK(std::none_of(problems.begin(), problems.end(),
                     [&](const LabelProblem& p) { return p.kind == LabelProblem::kBoneLength && p.joint == joint; }));
  const int view = m.frame().slots[0];
  const int wrist = FrameIndex(Hand::kLeft, Joint::kWrist);
  const Eigen::Vector2d right = m.rig().cameras[view].Project(truth[OtherHandJoint(wrist)]);
  REQUIRE(m.PlacePoint(view, wrist, static_cast<float>(right.x()), static_cast<float>(right.y())));
  problems = m.CheckLabel();
  const bool mixup = std::any_of(problems.begin(), problems.end(), [&](const LabelProblem& p) {
    return p.kind == LabelProblem::kLeftRight && p.joint == wrist && p.view == view;
  });
  CHECK(mixup);
  // A point outside the image.
  REQUIRE(m.PlacePoint(view, 12, -40, 10));
  problems = m.CheckLabel();
  CHECK(std::any_of(problems.begin(), problems.end(), [&](const LabelProblem& p) {
    return p.kind == LabelProblem::kOutsideImage && p.joint == 12 && p.view == view;
  }));
}

TEST_CASE("Clear current, Clear Auto and Clear All, occluded and cleared stay apart in the catalogue, handrig-triangulate "
    "honours both",
    "[annotator][model][clear]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  frame_id_t frame;
  int hidden = -1;       // a joint marked occluded in one view ...
  int hidden_view = -1;  // ... this one
  int other = -1;        // a joint left to Clear Auto
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    AnnotationModel m(&catalog, Options());
    m.GoToFrame(4);
    frame = m.frame().info.id;
    const auto truth = Truth(catalog, m, frame);
    const int joint = FrameIndex(Hand::kRight, Joint::kThumbTip);
    for (int s = 0; s < 3; ++s) {
      const int view = m.frame().slots[s];
      const Eigen::Vector2d p = m.rig().cameras[view].Project(truth[joint]);
      REQUIRE(m.PlacePoint(view, joint, static_cast<float>(p.x()), static_cast<float>(p.y())));
      REQUIRE(m.PlacePoint(view, 0, static_cast<float>(m.rig().cameras[view].Project(truth[0]).x()),
                           static_cast<float>(m.rig().cameras[view].Project(truth[0]).y())));
    }
    REQUIRE(m.ClearCurrent(joint));
    for (int s = 0; s < 3; ++s) CHECK(std::isnan(m.frame().views[m.frame().slots[s]].manual[joint * 3]));
    CHECK(std::isfinite(m.frame().views[m.frame().slots[0]].manual[0]));
    // Occluded in a view whose trusted detection is one of the joint's inliers: that view no longer counts.
    REQUIRE(m.Triangulate());
    for (int j = 1; j < kFrameJoints && hidden < 0; ++j) {
      if (j == joint || !std::isfinite(m.frame().joints3d->joints[j * 5])) continue;
      for (int view : m.frame().slots)
        if (hidden < 0 && m.frame().views[view].State(j, m.min_confidence()) == PointState::kDetected &&
            (m.frame().joints3d->inliers[j] >> view & 1))
          hidden = j, hidden_view = view;
    }
    REQUIRE(hidden >= 0);
    for (int j = 1; j < kFrameJoints && other < 0; ++j)
      if (j != joint && j != hidden &&
          m.frame().views[hidden_view].State(j, m.min_confidence()) != PointState::kMissing)
        other = j;
    REQUIRE(other >= 0);
    REQUIRE(m.MarkOccluded(hidden_view, hidden));
    REQUIRE(m.Triangulate());
    CHECK((m.frame().joints3d->inliers[hidden] >> hidden_view & 1) == 0);
    // Clear Auto: only the three manual wrist points count; every other joint goes untriangulated.
    REQUIRE(m.ClearAuto());
    CHECK(m.frame().status.detector_cleared);
    REQUIRE(m.Triangulate());
    int measured = 0;
    for (int j = 0; j < kFrameJoints; ++j) measured += std::isfinite(m.frame().joints3d->joints[j * 5]);
    CHECK(measured == 1);
    CHECK(std::isfinite(m.frame().joints3d->joints[0]));
    CHECK(catalog.Keypoints2dOfFrame(frame, KeypointSource::kDetector).size() == m.cameras().size());  // kept
    REQUIRE(m.Undo());  // Clear Auto undone
    CHECK_FALSE(m.frame().status.detector_cleared);
    REQUIRE(m.Redo());
    REQUIRE(m.Submit());
  }
  // The stage re-run over the catalogue sees the same: the detector is ignored in this frame.
  std::string out;
  // (--overwrite-annotated: the stage recomputes the submitted frame from its points instead of keeping it.)
  REQUIRE(test::Run(test::Bin("handrig-triangulate") + " --quiet --overwrite-annotated --catalog " + db.string() +
                        " --session ann",
                    &out) == 0);
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto k = catalog.Keypoints3dOfFrame(frame);
  CHECK(k->method == "robust+swap");
  REQUIRE(k);
  int measured = 0;
  for (int j = 0; j < kFrameJoints; ++j) measured += std::isfinite(k->joints[j * 5]);
  CHECK(measured == 1);
  CHECK((k->flags[0] & kJointAnnotated) != 0);
  // The catalogue tells the two marks apart (confidence 0: occluded, -1: detector cleared) ...
  const camera_id_t hidden_camera = catalog.Cameras(catalog.Sequences()[0].session)[hidden_view].id;
  bool seen = false;
  for (const auto& row : catalog.Keypoints2dOfFrame(frame, KeypointSource::kManual)) {
    if (row.camera != hidden_camera) continue;
    seen = true;
    CHECK(std::isnan(row.points[hidden * 3]));
    CHECK(row.points[hidden * 3 + 2] == kMarkOccluded);
    CHECK(std::isnan(row.points[other * 3]));
    CHECK(row.points[other * 3 + 2] == kMarkDetectorCleared);
  }
  CHECK(seen);
  // ... and so does a reopened annotator.
  Catalog rw(db, OpenMode::kReadWrite);
  AnnotationModel m(&rw, Options());
  m.GoToFrame(4);
  CHECK(m.frame().status.detector_cleared);
  CHECK(m.frame().views[hidden_view].State(hidden, m.min_confidence()) == PointState::kOccluded);
  CHECK(m.frame().views[hidden_view].State(other, m.min_confidence()) == PointState::kCleared);
  // Clear All takes the manual points and the occluded marks; while Clear Auto holds, the detector stays
  // cleared.
  REQUIRE(m.ClearAll());
  for (const ViewPoints& v : m.frame().views)
    for (int j = 0; j < kFrameJoints; ++j) CHECK_FALSE(std::isfinite(v.manual[j * 3]));
  CHECK(m.frame().views[hidden_view].State(hidden, m.min_confidence()) == PointState::kCleared);
  CHECK(m.frame().views[hidden_view].State(other, m.min_confidence()) == PointState::kCleared);
  REQUIRE(m.Triangulate());
  for (int j = 0; j < kFrameJoints; ++j) CHECK_FALSE(std::isfinite(m.frame().joints3d->joints[j * 5]));
}

TEST_CASE("Submit stores the joints as annotated and clears needs_review, Download writes JSON and NPZ",
          "[annotator][model][submit]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  const int first = m.NextNeedingReview();
  m.GoToFrame(first >= 0 ? first : 0);
  catalog.SetNeedsReview(m.frame().info.id, true);
  const int v = m.frame().slots[0];
  const auto before = ProgressOfSequence(catalog, m.sequence().id);
  REQUIRE(m.PlacePoint(v, 1, 100, 100));
  REQUIRE(m.Submit());
  const auto k = catalog.Keypoints3dOfFrame(m.frame().info.id);
  REQUIRE(k);
  CHECK(k->method == "annotated");
  int annotated = 0;
  for (uint8_t f : k->flags) {
    annotated += (f & kJointAnnotated) != 0;
    if (f & kJointMeasured) CHECK((f & kJointAnnotated) != 0);  // every measured joint was checked by a person
  }
  CHECK(annotated > 5);
  const auto frames = catalog.Frames(m.sequence().id);
  CHECK_FALSE(frames[m.current()].needs_review);
  const auto st = FrameStatusOf(catalog, m.frame().info.id);
  REQUIRE(st);
  CHECK(st->state == AnnotationState::kSubmitted);
  CHECK_FALSE(st->submitted_at.empty());
  const auto after = ProgressOfSequence(catalog, m.sequence().id);
  CHECK(after.submitted == before.submitted + 1);
  const auto files = m.Download(dir / "download");
  REQUIRE(files.size() == 3);
  for (const auto& f : files) CHECK(fs::exists(f));
  const auto doc = nlohmann::json::parse(test::ReadFile(dir / "download" / (m.sequence().name + ".annotations.json")));
  REQUIRE(doc["frames"].size() == 1);
  CHECK(doc["frames"][0]["state"] == "submitted");
  CHECK(doc["frames"][0]["points"][0]["x"] == 100.0);
  CHECK(doc["frames"][0]["log"].size() == 2);  // place, submit
  // handrig-catalog export reads the same catalogue the same way.
  std::string out;
  CHECK(test::Run(test::Bin("handrig-catalog") + " export --catalog " + catalog.path().string() + " --sequence " +
                      m.sequence().name + " --format json --out " + (dir / "export").string(),
                  &out) == 0);
}

TEST_CASE("a missing or truncated recording gives a placeholder with the reason, never a crash",
          "[annotator][model][footage]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  // A session whose footage folder is a copy with one camera's file removed and another's cut short.
  const fs::path root = dir / "footage";
  fs::copy(test::SharedSession().folder, root, fs::copy_options::recursive);
  const auto session = *catalog.FindSession("ann");
  catalog.SetSessionRoot(session.id, root.string());
  const auto recordings = catalog.Recordings(session.id);
  std::string removed, truncated;
  for (const auto& r : recordings) {
    if (r.kind != "motion") continue;
    if (removed.empty()) {
      removed = r.path;
      fs::remove(root / r.path);
    } else if (truncated.empty()) {
      truncated = r.path;
      fs::resize_file(root / r.path, fs::file_size(root / r.path) / 3);
    }
  }
  REQUIRE(!truncated.empty());
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(static_cast<int>(m.frames().size()) - 1);
  int shown = 0, placeholders = 0;
  for (size_t v = 0; v < m.cameras().size(); ++v) {
    const FrameImageResult r = m.Image(static_cast<int>(v));
    if (!r.image.empty()) {
      ++shown;
      CHECK(r.image.cols == 480);
      continue;
    }
    ++placeholders;
    INFO(r.problem);
    const bool named = r.problem.find(fs::path(removed).filename().string()) != std::string::npos ||
                       r.problem.find(fs::path(truncated).filename().string()) != std::string::npos;
    CHECK(named);
  }
  CHECK(placeholders == 2);
  CHECK(shown == static_cast<int>(m.cameras().size()) - 2);
}

TEST_CASE("clicking the true projections of the detector's outliers lowers the frames' MPJPE, also after "
    "handrig-triangulate re-runs",
    "[annotator][model][e2e]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  std::vector<frame_id_t> fixed;
  std::vector<double> before_mm, model_mm;
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    AnnotationModel m(&catalog, Options());
    // The three worst frames of the stored triangulation.
    std::vector<std::pair<double, int>> worst;
    for (size_t i = 0; i < m.frames().size(); ++i) {
      const auto k = catalog.Keypoints3dOfFrame(m.frames()[i].id);
      REQUIRE(k);
      worst.push_back({Mpjpe(*k, Truth(catalog, m, m.frames()[i].id)).first, static_cast<int>(i)});
    }
    std::sort(worst.rbegin(), worst.rend());
    for (int w = 0; w < 3; ++w) {
      m.GoToFrame(worst[w].second);
      const auto truth = Truth(catalog, m, m.frame().info.id);
      before_mm.push_back(worst[w].first);
      // In the six views, every joint whose detection is off by more than 3 px (or missing, or below the
      // filter) is clicked at its true projection.
      int clicks = 0;
      for (int view : m.frame().slots) {
        const Camera& cam = m.rig().cameras[view];
        const ViewPoints& vp = m.frame().views[view];
        for (int j = 0; j < kFrameJoints; ++j) {
          const auto p = cam.ProjectIfInFront(truth[j]);
          if (!p || !cam.InImage(*p)) continue;
          const auto counted = vp.Point(j, m.min_confidence());
          if (counted && (Eigen::Vector2d((*counted)[0], (*counted)[1]) - *p).norm() < 3) continue;
          REQUIRE(m.PlacePoint(view, j, static_cast<float>(p->x()), static_cast<float>(p->y())));
          ++clicks;
        }
      }
      CHECK(clicks > 0);
      REQUIRE(m.Submit());
      model_mm.push_back(Mpjpe(*m.frame().joints3d, truth).first);
      fixed.push_back(m.frame().info.id);
    }
  }
  std::string out;
  REQUIRE(test::Run(test::Bin("handrig-triangulate") + " --quiet --catalog " + db.string() + " --session ann", &out) ==
          0);
  REQUIRE(test::Run(test::Bin("handrig-fit") + " --log-level warn --catalog " + db.string() + " --session ann", &out) ==
          0);
  Catalog catalog(db, OpenMode::kReadOnly);
  AnnotationModelOptions o = Options();
  for (size_t i = 0; i < fixed.size(); ++i) {
    const auto k = catalog.Keypoints3dOfFrame(fixed[i]);
    REQUIRE(k);
    std::array<Eigen::Vector3d, kFrameJoints> truth;
    for (const auto& g : catalog.GroundTruthOfSequence(catalog.Sequences()[0].id))
      if (g.frame == fixed[i])
        for (int j = 0; j < kFrameJoints; ++j)
          truth[j] = Eigen::Vector3d(g.joints[j * 3], g.joints[j * 3 + 1], g.joints[j * 3 + 2]);
    const double after = Mpjpe(*k, truth).first;
    WARN("frame " << i << ": MPJPE " << before_mm[i] << " mm -> annotator " << model_mm[i] << " mm -> re-run " << after
                  << " mm");
    CHECK(model_mm[i] < before_mm[i]);
    CHECK(after < before_mm[i]);
  }
}

TEST_CASE("Submit is refused while a fixed joint lacks the views to triangulate it, as Check Label reports",
          "[annotator][model][submit]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(1);
  const frame_id_t frame = m.frame().info.id;
  const auto truth = Truth(catalog, m, frame);
  const int joint = FrameIndex(Hand::kRight, Joint::kIndexTip);
  REQUIRE(m.ClearAuto());  // only manual points count: the index tip needs three of them
  auto place = [&](int slot) {
    const int view = m.frame().slots[slot];
    const Eigen::Vector2d p = m.rig().cameras[view].Project(truth[joint]);
    REQUIRE(m.PlacePoint(view, joint, static_cast<float>(p.x()), static_cast<float>(p.y())));
  };
  // Placed in two views, the tip cannot be triangulated (3 are needed): Check Label says so and Submit refuses.
  place(0);
  place(1);
  REQUIRE(m.Triangulate());
  const auto problems = m.CheckLabel();
  CHECK(std::any_of(problems.begin(), problems.end(), [&](const LabelProblem& p) {
    return p.kind == LabelProblem::kNotTriangulated && p.joint == joint;
  }));
  CHECK_FALSE(m.Submit());
  INFO(m.last_refusal());
  CHECK(m.last_refusal().find("submit: frame 1: right index3: placed in 2 views but not triangulated; a joint needs "
                              "points in 3 views") == 0);
  // Nothing of it is stored: the frame is in progress, its joints are the stage's.
  CHECK(FrameStatusOf(catalog, frame)->state == AnnotationState::kInProgress);
  CHECK(catalog.Keypoints3dOfFrame(frame)->method != "annotated");
  // In a third view it is triangulated, and the Submit goes through.
  place(2);
  REQUIRE(m.Submit());
  CHECK(m.last_refusal().empty());
  const auto k = catalog.Keypoints3dOfFrame(frame);
  REQUIRE(k);
  CHECK(k->method == "annotated");
  CHECK(std::isfinite(k->joints[joint * 5]));
  CHECK(FrameStatusOf(catalog, frame)->state == AnnotationState::kSubmitted);
}

TEST_CASE("a point placed outside the image beyond the margin is refused, naming frame, camera, joint and size",
          "[annotator][model][place]") {
  test::EnsureQtApp();
  TempDir dir;
  Catalog catalog(test::CopyCatalog(dir), OpenMode::kReadWrite);
  AnnotationModel m(&catalog, Options());
  m.GoToFrame(3);
  const int view = m.frame().slots[0];
  const CameraInfo& cam = m.cameras()[view];
  REQUIRE(cam.width == 480);
  REQUIRE(cam.height == 270);
  const int joint = FrameIndex(Hand::kLeft, Joint::kWrist);
  const size_t rows = catalog.Keypoints2dOfFrame(m.frame().info.id, KeypointSource::kManual).size();
  for (const auto& [x, y] : {std::pair{600.0f, 100.0f}, std::pair{-60.0f, 100.0f}, std::pair{100.0f, 300.0f},
                             std::pair{100.0f, -30.0f}, std::pair{5000.0f, 5000.0f}}) {
    INFO(x << ", " << y);
    CHECK_FALSE(m.PlacePoint(view, joint, x, y));
    CHECK(m.last_refusal() == fmt::format("place: frame 3, {}, left wrist: ({}, {}) lies outside the 480x270 image (by "
                                          "more than 10 % of its width or height)",
                                          cam.name, x, y));
  }
  CHECK(catalog.Keypoints2dOfFrame(m.frame().info.id, KeypointSource::kManual).size() == rows);  // nothing written
  CHECK(std::isnan(m.frame().views[view].manual[joint * 3]));
  // Within the margin (a joint just beyond the image's edge) it is placed.
  CHECK(m.PlacePoint(view, joint, 520, -20));
  CHECK(m.frame().views[view].manual[joint * 3] == 520.0f);
}

TEST_CASE("a re-run of handrig-triangulate keeps a submitted frame as its annotator left it",
          "[annotator][model][submit]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  frame_id_t frame;
  Keypoints3dRow submitted;
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    AnnotationModel m(&catalog, Options());
    m.GoToFrame(2);
    frame = m.frame().info.id;
    catalog.SetNeedsReview(frame, true);
    const auto truth = Truth(catalog, m, frame);
    const int joint = FrameIndex(Hand::kLeft, Joint::kThumbTip);
    for (int s = 0; s < 3; ++s) {
      const int view = m.frame().slots[s];
      const Eigen::Vector2d p = m.rig().cameras[view].Project(truth[joint]);
      REQUIRE(m.PlacePoint(view, joint, static_cast<float>(p.x()), static_cast<float>(p.y())));
    }
    REQUIRE(m.Submit());
    submitted = *catalog.Keypoints3dOfFrame(frame);
  }
  std::string out;
  INFO(out);
  REQUIRE(test::Run(test::Bin("handrig-triangulate") + " --catalog " + db.string() + " --session ann --summary-json " +
                        (dir / "t.json").string(),
                    &out) == 0);
  CHECK(out.find("kept 1 frames as annotated (1 submitted, 0 in progress") != std::string::npos);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "t.json"));
  CHECK(summary["frames_kept_annotated"] == 1);
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto k = catalog.Keypoints3dOfFrame(frame);
    REQUIRE(k);
    CHECK(k->method == "annotated");
    CHECK(k->flags == submitted.flags);
    CHECK(std::memcmp(k->joints.data(), submitted.joints.data(), sizeof(float) * k->joints.size()) == 0);
    for (const FrameInfo& f : catalog.Frames(catalog.Sequences()[0].id))
      if (f.id == frame) CHECK_FALSE(f.needs_review);
    CHECK(FrameStatusOf(catalog, frame)->state == AnnotationState::kSubmitted);
  }
  // Asked for, the stage recomputes it.
  REQUIRE(test::Run(test::Bin("handrig-triangulate") + " --quiet --overwrite-annotated --catalog " + db.string() +
                        " --session ann",
                    &out) == 0);
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.Keypoints3dOfFrame(frame)->method == "robust+swap");
}

}  // namespace
}  // namespace handrig
