#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <limits>
#include <thread>

#include "core/catalog.h"
#include "core/catalog_annotation.h"
#include "core/catalog_schema.h"
#include "core/error.h"
#include "tests/core/catalog_fixture.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

void ExecOrFail(sqlite3* db, const char* sql) {
  char* err = nullptr;
  const int rc = sqlite3_exec(db, sql, nullptr, nullptr, &err);
  INFO((err ? err : ""));
  sqlite3_free(err);
  REQUIRE(rc == SQLITE_OK);
}

// A v1 catalogue as handrig v1 wrote it: the v1 SQL, its application id and version, a session with a frame.
void WriteV1Catalogue(const fs::path& path) {
  sqlite3* db = nullptr;
  REQUIRE(sqlite3_open(path.c_str(), &db) == SQLITE_OK);
  ExecOrFail(db, "PRAGMA journal_mode=WAL");
  ExecOrFail(db, schema::kV1);
  ExecOrFail(db, "PRAGMA application_id=1213352263; PRAGMA user_version=1");
  ExecOrFail(db,
             "INSERT INTO sessions(name, source, created_at) VALUES('old', 'synth', '2026-01-01T00:00:00Z');"
             "INSERT INTO sequences(session_id, name) VALUES(1, 'old_seq');"
             "INSERT INTO frames(sequence_id, frame_index, needs_review) VALUES(1, 0, 1);"
             "INSERT INTO frames(sequence_id, frame_index, needs_review) VALUES(1, 1, 0);");
  sqlite3_close(db);
}

bool HasTable(const Catalog& catalog, const char* name) {
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(catalog.handle(), "SELECT count(*) FROM sqlite_master WHERE type='table' AND name=?1", -1, &st,
                     nullptr);
  sqlite3_bind_text(st, 1, name, -1, SQLITE_STATIC);
  sqlite3_step(st);
  const bool has = sqlite3_column_int(st, 0) == 1;
  sqlite3_finalize(st);
  return has;
}

}  // namespace

TEST_CASE("a v1 catalogue opened read-write migrates to v2 and keeps its rows", "[catalog][annotation]") {
  test::TempDir dir;
  const fs::path path = dir / "v1.db";
  WriteV1Catalogue(path);
  {
    Catalog ro(path, OpenMode::kReadOnly);  // a read-only open never migrates
    CHECK(ro.schema_version() == 1);
    CHECK_FALSE(HasTable(ro, "frame_claims"));
    CHECK(ro.TableCounts().size() == 20);
  }
  {
    Catalog rw(path, OpenMode::kReadWrite);
    CHECK(rw.schema_version() == kCatalogSchemaVersion);
    CHECK(HasTable(rw, "frame_claims"));
    CHECK(HasTable(rw, "frame_status"));
    CHECK(HasTable(rw, "view_choices"));
    const auto seq = rw.FindSequence("old_seq");
    REQUIRE(seq);
    const auto frames = rw.Frames(seq->id);
    REQUIRE(frames.size() == 2);
    CHECK(frames[0].needs_review);
    CHECK(rw.Check().problems.empty());
    // The new tables work on the migrated file.
    PutFrameStatus(rw, {frames[0].id, AnnotationState::kSubmitted, "ann", "", "", false});
  }
  // Reopening a v2 file does not run the migration again (its CREATE TABLEs would fail).
  Catalog again(path, OpenMode::kReadWrite);
  CHECK(again.schema_version() == kCatalogSchemaVersion);
  const auto seq = again.FindSequence("old_seq");
  CHECK(FrameStatusesOfSequence(again, seq->id).size() == 1);
}

TEST_CASE("two processes' opens of one v1 catalogue migrate it once", "[catalog][annotation]") {
  test::TempDir dir;
  for (int round = 0; round < 5; ++round) {
    const fs::path path = dir / ("race" + std::to_string(round) + ".db");
    WriteV1Catalogue(path);
    std::string errors[2];
    std::thread threads[2];
    for (int t = 0; t < 2; ++t)
      threads[t] = std::thread([&, t] {
        try {
          Catalog c(path, OpenMode::kReadWrite);
          if (c.schema_version() != kCatalogSchemaVersion) errors[t] = "not migrated";
        } catch (const std::exception& e) {
          errors[t] = e.what();
        }
      });
    for (auto& th : threads) th.join();
    CHECK(errors[0] == "");
    CHECK(errors[1] == "");
  }
}

TEST_CASE("a frame claim is exclusive until it expires or is released", "[catalog][annotation][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  const frame_id_t f = small.frames[2];
  const double t0 = 1000.0;
  FrameClaim a = ClaimFrame(catalog, f, "alice", 60, t0);
  CHECK(a.annotator == "alice");
  CHECK(a.expires_at_s == Approx(t0 + 60));
  // Bob is refused while Alice's claim lives, and is told who holds it.
  FrameClaim b = ClaimFrame(catalog, f, "bob", 60, t0 + 30);
  CHECK(b.annotator == "alice");
  // Alice's heartbeat renews it.
  a = ClaimFrame(catalog, f, "alice", 60, t0 + 50);
  CHECK(a.expires_at_s == Approx(t0 + 110));
  CHECK(ClaimFrame(catalog, f, "bob", 60, t0 + 100).annotator == "alice");
  CHECK(LiveClaimsOfSequence(catalog, small.sequence, t0 + 100).size() == 1);
  // Stale: after expiry Bob gets it.
  CHECK(LiveClaimsOfSequence(catalog, small.sequence, t0 + 111).empty());
  b = ClaimFrame(catalog, f, "bob", 60, t0 + 111);
  CHECK(b.annotator == "bob");
  // Alice's release does not drop Bob's claim; Bob's does.
  ReleaseClaim(catalog, f, "alice");
  CHECK(LiveClaimsOfSequence(catalog, small.sequence, t0 + 112).size() == 1);
  ReleaseClaim(catalog, f, "bob");
  CHECK(LiveClaimsOfSequence(catalog, small.sequence, t0 + 112).empty());
}

TEST_CASE("a submitted frame stays its submitter's, and only the claim's holder may Save or Submit a frame",
          "[catalog][annotation][submitted][backends]") {
  test::TempDir dir;
  Catalog catalog(test::CatalogTarget(dir), OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  const double t0 = 1000.0;
  const frame_id_t f = small.frames[1];
  bool wrote = false;
  auto write = [&] { wrote = true; };
  REQUIRE(ClaimFrame(catalog, f, "alice", 60, t0).annotator == "alice");
  CHECK_FALSE(StoreFrame(catalog, {f, AnnotationState::kSubmitted, "alice", "", "", false}, write, t0 + 1));
  CHECK(wrote);
  ReleaseClaim(catalog, f, "alice");  // she moves on

  // Bob is not given the frame: no claim row is made, and he is told who submitted it.
  const FrameClaim b = ClaimFrame(catalog, f, "bob", 60, t0 + 2);
  CHECK(b.submitted);
  CHECK(b.annotator == "alice");
  CHECK(LiveClaimsOfSequence(catalog, small.sequence, t0 + 2).empty());
  // His Submit (or Save) is refused by the catalogue itself: nothing written, the submitter stays.
  for (const AnnotationState state : {AnnotationState::kSubmitted, AnnotationState::kInProgress}) {
    wrote = false;
    const FrameRefusal r = StoreFrame(catalog, {f, state, "bob", "", "", false}, write, t0 + 3);
    CHECK(r.reason == FrameRefusal::kSubmittedByOther);
    CHECK(r.holder == "alice");
    CHECK(r.Describe(7, "bob") == "frame 7 was submitted by alice and stays theirs");
    CHECK_FALSE(wrote);
    const auto st = FrameStatusOf(catalog, f);
    REQUIRE(st);
    CHECK(st->state == AnnotationState::kSubmitted);
    CHECK(st->annotator == "alice");
  }
  // Alice herself may come back to her frame.
  const FrameClaim again = ClaimFrame(catalog, f, "alice", 60, t0 + 4);
  CHECK(again.annotator == "alice");
  CHECK_FALSE(again.submitted);

  // A frame in progress: only the holder of its claim stores it.
  const frame_id_t g = small.frames[2];
  REQUIRE(ClaimFrame(catalog, g, "carol", 60, t0).annotator == "carol");
  wrote = false;
  FrameRefusal r = StoreFrame(catalog, {g, AnnotationState::kSubmitted, "bob", "", "", false}, write, t0 + 5);
  CHECK(r.reason == FrameRefusal::kClaimedByOther);
  CHECK(r.holder == "carol");
  CHECK(r.Describe(2, "bob") == "frame 2 is in progress by carol");
  CHECK_FALSE(wrote);
  CHECK_FALSE(FrameStatusOf(catalog, g));
  // Nobody's claim: nobody's Submit.
  r = StoreFrame(catalog, {small.frames[0], AnnotationState::kSubmitted, "bob", "", "", false}, write, t0 + 5);
  CHECK(r.reason == FrameRefusal::kNotClaimed);
  CHECK(r.Describe(0, "bob").find("frame 0 is not claimed by bob") == 0);
  CHECK_FALSE(wrote);
  // Carol's claim past its expiry that nobody took over is still hers to store (nobody else wrote the frame);
  // once another annotator took it over, her late Submit is refused.
  CHECK_FALSE(StoreFrame(catalog, {g, AnnotationState::kInProgress, "carol", "", "", false}, write, t0 + 100));
  CHECK(wrote);
  wrote = false;
  CHECK(StoreFrame(catalog, {g, AnnotationState::kSubmitted, "bob", "", "", false}, write, t0 + 100).reason ==
        FrameRefusal::kNotClaimed);
  REQUIRE(ClaimFrame(catalog, g, "dave", 60, t0 + 101).annotator == "dave");
  r = StoreFrame(catalog, {g, AnnotationState::kSubmitted, "carol", "", "", false}, write, t0 + 102);
  CHECK(r.reason == FrameRefusal::kClaimedByOther);
  CHECK(r.holder == "dave");
  CHECK_FALSE(wrote);
  const auto sg = FrameStatusOf(catalog, g);
  REQUIRE(sg);
  CHECK(sg->state == AnnotationState::kInProgress);
  CHECK(sg->annotator == "carol");
}

TEST_CASE("frame status, view choices and progress round trip", "[catalog][annotation][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  for (int i = 0; i < 4; ++i) catalog.SetNeedsReview(small.frames[i], true);
  PutFrameStatus(catalog, {small.frames[0], AnnotationState::kInProgress, "alice", "", "", true});
  PutFrameStatus(catalog, {small.frames[1], AnnotationState::kSubmitted, "bob", "", "", false});
  catalog.SetNeedsReview(small.frames[1], false);  // as Submit does
  const auto s0 = FrameStatusOf(catalog, small.frames[0]);
  REQUIRE(s0);
  CHECK(s0->state == AnnotationState::kInProgress);
  CHECK(s0->detector_cleared);
  CHECK(s0->submitted_at.empty());
  const auto s1 = FrameStatusOf(catalog, small.frames[1]);
  REQUIRE(s1);
  CHECK(s1->state == AnnotationState::kSubmitted);
  CHECK(s1->annotator == "bob");
  CHECK_FALSE(s1->submitted_at.empty());
  CHECK_FALSE(FrameStatusOf(catalog, small.frames[5]));

  const AnnotationProgress p = ProgressOfSequence(catalog, small.sequence);
  CHECK(p.frames == 10);
  CHECK(p.needs_review == 3);
  CHECK(p.in_progress == 1);
  CHECK(p.submitted == 1);
  CHECK(p.to_review == 4);
  CHECK(ProgressOfSession(catalog, small.session).submitted == 1);

  PutViewChoice(catalog, {small.frames[0], 3, small.cameras[1], "alice", ""});
  PutViewChoice(catalog, {small.frames[0], 3, small.cameras[2], "alice", ""});  // replaces
  const auto choices = ViewChoicesOfFrame(catalog, small.frames[0]);
  REQUIRE(choices.size() == 1);
  CHECK(choices[0].slot == 3);
  CHECK(choices[0].camera == small.cameras[2]);
  CHECK_THROWS_AS(PutViewChoice(catalog, {small.frames[0], 7, small.cameras[2], "alice", ""}), InputError);
  CHECK(catalog.Check().problems.empty());
}

TEST_CASE("AnnotatedFramesOf: submitted frames and frames in progress with saved joints, in the frames' order",
          "[catalog][annotation][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  auto joints = [&](frame_id_t frame, const char* method) {
    Keypoints3dRow row;
    row.frame = frame;
    row.joints.fill(kNaN);
    row.flags.fill(0);
    row.inliers.fill(0);
    row.method = method;
    catalog.PutKeypoints3d(std::span<const Keypoints3dRow>(&row, 1));
  };
  PutFrameStatus(catalog, {small.frames[1], AnnotationState::kSubmitted, "bob", "", "", false});  // no joints: kept
  PutFrameStatus(catalog, {small.frames[3], AnnotationState::kInProgress, "alice", "", "", false});
  joints(small.frames[3], kAnnotatedMethod);  // saved
  PutFrameStatus(catalog, {small.frames[4], AnnotationState::kInProgress, "alice", "", "", false});
  joints(small.frames[4], "robust+swap");  // edits, no Save
  PutFrameStatus(catalog, {small.frames[6], AnnotationState::kSubmitted, "bob", "", "", false});
  joints(small.frames[6], "robust+swap");     // submitted, its joints overwritten by an older handrig: still kept
  joints(small.frames[7], kAnnotatedMethod);  // no status: nobody holds it
  const std::vector<FrameInfo> frames = catalog.Frames(small.sequence);
  const auto all = AnnotatedFramesOf(catalog, frames);
  REQUIRE(all.size() == 3);
  CHECK(all[0].frame == small.frames[1]);
  CHECK(all[0].state == AnnotationState::kSubmitted);
  CHECK(all[1].frame == small.frames[3]);
  CHECK(all[1].state == AnnotationState::kInProgress);
  CHECK(all[2].frame == small.frames[6]);
  // Only the frames asked about, also when others lie between them.
  const std::vector<FrameInfo> some = {frames[0], frames[6], frames[9]};
  const auto part = AnnotatedFramesOf(catalog, some);
  REQUIRE(part.size() == 1);
  CHECK(part[0].frame == small.frames[6]);
  CHECK(AnnotatedFramesOf(catalog, std::span<const FrameInfo>()).empty());
}

TEST_CASE("a manual edit stores its row and its log entry together", "[catalog][annotation][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  Keypoints2dRow row{small.frames[0], small.cameras[1], KeypointSource::kManual, {}};
  row.points.fill(kNaN);
  row.points[5 * 3] = 100;
  row.points[5 * 3 + 1] = 50;
  row.points[5 * 3 + 2] = 1;
  AnnotationRow log;
  log.frame = small.frames[0];
  log.camera = small.cameras[1];
  log.joint = 5;
  log.annotator = "alice";
  log.action = "place";
  log.after = std::array<float, 3>{100, 50, 1};
  PutManualEdit(catalog, row, log);
  auto manual = catalog.Keypoints2dOfFrame(small.frames[0], KeypointSource::kManual);
  REQUIRE(manual.size() == 1);
  CHECK(manual[0].points[15] == 100);
  auto logs = catalog.AnnotationsOfFrame(small.frames[0]);
  REQUIRE(logs.size() == 1);
  CHECK(logs[0].action == "place");
  // Deleting the last point removes the row.
  row.points.fill(kNaN);
  log.action = "delete";
  log.before = log.after;
  log.after.reset();
  PutManualEdit(catalog, row, log);
  CHECK(catalog.Keypoints2dOfFrame(small.frames[0], KeypointSource::kManual).empty());
  CHECK(catalog.AnnotationsOfFrame(small.frames[0]).size() == 2);
}

TEST_CASE("TryWrite gives up while another connection holds the write lock and writes after", "[catalog][annotation][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  {
    // Another process's writer: its transaction holds the catalogue's write lock.
    Catalog other(target, OpenMode::kReadWrite);
    auto held = other.Begin();
    bool ran = false;
    CHECK_FALSE(TryWrite(catalog, 20, [&] {
      ran = true;
      catalog.SetNeedsReview(small.frames[0], true);
    }));
    CHECK_FALSE(ran);
    held.Commit();
  }
  CHECK(TryWrite(catalog, 20, [&] { catalog.SetNeedsReview(small.frames[0], true); }));
  CHECK(catalog.Frames(small.sequence)[0].needs_review);
  // A failure inside the body rolls back and propagates.
  CHECK_THROWS_AS(TryWrite(catalog, 20,
                           [&] {
                             catalog.SetNeedsReview(small.frames[1], true);
                             ThrowInput("boom");
                           }),
                  InputError);
  CHECK_FALSE(catalog.Frames(small.sequence)[1].needs_review);
}

TEST_CASE("annotators in separate processes racing for the same frames: each frame is granted to one of them",
          "[catalog][annotation][backends][concurrency]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  std::vector<frame_id_t> frames;
  {
    Catalog catalog(target, OpenMode::kCreate);
    frames = test::FillSmallCatalog(catalog, 2, 40).frames;
  }
  // Eight processes, each its own connection as on its own PC, claim every frame in their own order; each
  // writes the frames it was granted to a file. The frames are claimed for an hour: nobody's claim expires.
  constexpr int kAnnotators = 8;
  std::vector<pid_t> children;
  for (int a = 0; a < kAnnotators; ++a) {
    const pid_t pid = fork();
    REQUIRE(pid >= 0);
    if (pid == 0) {
      int code = 0;
      try {
        Catalog c(target, OpenMode::kReadWrite);
        std::ofstream out(dir / ("granted" + std::to_string(a)));
        for (size_t k = 0; k < frames.size(); ++k) {
          const frame_id_t f = frames[(k * 7 + a * 5) % frames.size()];
          const std::string me = "annotator" + std::to_string(a);
          if (ClaimFrame(c, f, me, 3600).annotator == me) out << f.value << "\n";
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "annotator %d: %s\n", a, e.what());
        code = 1;
      }
      std::_Exit(code);
    }
    children.push_back(pid);
  }
  for (pid_t pid : children) {
    int status = 0;
    REQUIRE(waitpid(pid, &status, 0) == pid);
    CHECK((WIFEXITED(status) && WEXITSTATUS(status) == 0));
  }
  std::map<int64_t, int> holders;
  for (int a = 0; a < kAnnotators; ++a) {
    std::ifstream in(dir / ("granted" + std::to_string(a)));
    for (int64_t f; in >> f;) ++holders[f];
  }
  CHECK(holders.size() == frames.size());
  for (const auto& [frame, n] : holders) {
    CAPTURE(frame);
    CHECK(n == 1);
  }
  Catalog catalog(target, OpenMode::kReadOnly);
  CHECK(LiveClaimsOfSequence(catalog, catalog.Frames(catalog.Sequences()[0].id)[0].sequence).size() == frames.size());
}

TEST_CASE("another connection's claim is seen as a change within a second, one's own is not",
          "[catalog][annotation][backends][live]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog mine(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(mine);
  CHECK_FALSE(mine.ChangedElsewhere());  // starts watching
  CHECK_FALSE(mine.ChangedElsewhere());
  ClaimFrame(mine, small.frames[0], "ana", 60);
  CHECK_FALSE(mine.ChangedElsewhere());
  Catalog other(target, OpenMode::kReadWrite);
  const auto t0 = std::chrono::steady_clock::now();
  ClaimFrame(other, small.frames[1], "ben", 60);
  bool seen = false;
  while (!seen && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(1)) {
    seen = mine.ChangedElsewhere();
    if (!seen) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  CHECK(seen);
  CHECK(LiveClaimsOfSequence(mine, small.sequence).size() == 2);
  CHECK_FALSE(mine.ChangedElsewhere());  // seen once
}
