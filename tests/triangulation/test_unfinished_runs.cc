// Stages that commit in batches, stopped part-way: a killed, interrupted or failed handrig-triangulate or
// handrig-import leaves a run row that says which frames are of the unfinished run; check lists it and the stages
// that read those rows refuse them until a run completes (core/catalog_runs.h, docs/catalogue.md).
#include <sqlite3.h>

#include <catch2/catch.hpp>
#include <csignal>
#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "core/catalog_check.h"
#include "core/catalog_keypoints.h"
#include "core/catalog_runs.h"
#include "core/error.h"
#include "tests/test_util.h"
#include "tests/triangulation/detection_writers.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/import_stage.h"
#include "triangulation/triangulate_stage.h"

namespace handrig {
namespace {

namespace fs = std::filesystem;
using test::TempDir;

constexpr int kFrames = 200, kCameras = 8, kBatch = 20;
// test::Run goes through the shell (for its 2>&1), which reports a child killed by SIGKILL as 128 + 9.
constexpr int kKilledBySigkill = 128 + SIGKILL;

std::string Bin(const char* name) { return (test::BinDir() / name).string(); }

// A calibrated session with detections, triangulated once (robust) as run "before".
test::SyntheticSession MakeTriangulated(const fs::path& db) {
  test::SyntheticSession s;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "stop", kCameras, kFrames, test::NoiseModel(), 3);
    test::StoreDetections(catalog, s);
  }
  std::string out;
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db.string() +
                        " --session stop --batch-frames " + std::to_string(kBatch),
                    &out) == 0);
  return s;
}

// The shell command of a re-triangulation with other settings (--method dlt), after `env`.
std::string Retriangulate(const fs::path& db, const std::string& env) {
  return env + " " + Bin("handrig-triangulate") + " --quiet --method dlt --catalog " + db.string() +
         " --session stop --batch-frames " + std::to_string(kBatch);
}

// Per frame: the method of its 3D row ("dlt" = the new run, "robust+swap" = the run before).
std::vector<std::string> Methods(const fs::path& db, const test::SyntheticSession& s) {
  Catalog catalog(db, OpenMode::kReadOnly);
  std::vector<std::string> out;
  for (const auto& r : catalog.Keypoints3dOfSequence(s.sequence)) out.push_back(r.method);
  return out;
}

// One Mediapipe JSON file per frame and camera: <root>/<camera>/NNNNNN.json.
void WriteFrameFiles(const fs::path& root, const test::SyntheticSession& s) {
  for (size_t c = 0; c < s.cameras.size(); ++c) {
    const Camera& cam = s.rig.cameras[c];
    fs::create_directories(root / cam.name);
    for (size_t f = 0; f < s.frames.size(); ++f)
      test::WriteFile(root / cam.name / fmt::format("{:06d}.json", f),
                      test::MediapipeJson(s.views[f][c].points, cam.width, cam.height));
  }
}

std::string Problems(const fs::path& db) {
  std::string all;
  for (const auto& p : CheckCatalogFile(db).problems) all += p + "\n";
  return all;
}

}  // namespace

TEST_CASE("a re-triangulation killed after 3 batches is reported by check and refused by fit, export, evaluate",
          "[triangulate][unfinished]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  const auto s = MakeTriangulated(db);
  CHECK(Problems(db).empty());

  std::string out;
  // SIGKILL right after the 3rd batch's commit: no handler runs, nothing is cleaned up.
  CHECK(test::Run(Retriangulate(db, "HANDRIG_TEST_SIGNAL_AFTER_BATCHES=3:KILL"), &out) == kKilledBySigkill);
  // What the marker exists for: the frames are a mix of two runs.
  const auto methods = Methods(db, s);
  REQUIRE(methods.size() == static_cast<size_t>(kFrames));
  for (int f = 0; f < kFrames; ++f) CHECK(methods[f] == (f < 3 * kBatch ? "dlt" : "robust+swap"));

  // The runs table names the unfinished run, in progress, its process gone.
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto runs = catalog.Runs();
    REQUIRE(runs.size() == 2);
    CHECK(StateOfRun(catalog, runs[0].id) == RunState::kComplete);
    CHECK(StateOfRun(catalog, runs[1].id) == RunState::kInProgress);
    const auto unfinished = UnfinishedRuns(catalog);
    REQUIRE(unfinished.size() == 1);
    CHECK(unfinished[0].run == runs[1].id);
    CHECK(unfinished[0].sequence == s.sequence);
    CHECK_THAT(unfinished[0].what, Catch::Contains("frames 0..59 (60 of 200)"));
    CHECK_THAT(unfinished[0].status, Catch::Contains("killed or crashed"));
  }
  const std::string problems = Problems(db);
  CHECK_THAT(problems, Catch::Contains("unfinished run") && Catch::Contains("stop_seq") &&
                           Catch::Contains("frames 0..59") && Catch::Contains("killed or crashed"));
  CHECK(test::Run(Bin("handrig-catalog") + " check --catalog " + db.string(), &out) == 1);
  CHECK_THAT(out, Catch::Contains("unfinished run"));

  // Every stage that reads the 3D rows refuses the mix, naming the run and the frames.
  CHECK(test::Run(Bin("handrig-fit") + " --catalog " + db.string() + " --session stop", &out) == 1);
  CHECK_THAT(out, Catch::Contains("did not complete") && Catch::Contains("frames 0..59"));
  CHECK(test::Run(Bin("handrig-catalog") + " export --catalog " + db.string() + " --sequence stop_seq --out " +
                      (dir / "out").string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("did not complete"));
  CHECK_FALSE(fs::exists(dir / "out" / "stop_seq.npz"));
  CHECK(test::Run(Bin("handrig-catalog") + " export --catalog " + db.string() + " --session stop --out " +
                      (dir / "out2").string(),
                  &out) == 1);
  CHECK(test::Run(Bin("handrig-catalog") + " evaluate --catalog " + db.string() + " --session stop", &out) == 1);
  CHECK_THAT(out, Catch::Contains("did not complete"));

  // A complete run over the sequence ends it: check is clean, the readers read.
  REQUIRE(test::Run(Retriangulate(db, ""), &out) == 0);
  for (const auto& m : Methods(db, s)) CHECK(m == "dlt");
  CHECK(Problems(db).empty());
  CHECK(test::Run(Bin("handrig-catalog") + " export --catalog " + db.string() + " --sequence stop_seq --out " +
                      (dir / "out").string(),
                  &out) == 0);
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(UnfinishedRuns(catalog).empty());
  CHECK(StateOfRun(catalog, catalog.Runs().back().id) == RunState::kComplete);
}

TEST_CASE("handrig-triangulate stops on SIGINT with exit 130 and on SIGTERM with 143, saying what is stored",
          "[triangulate][unfinished]") {
  for (const auto& [signal, code, name] : {std::tuple{"INT", 130, "SIGINT"}, std::tuple{"TERM", 143, "SIGTERM"}}) {
    TempDir dir;
    const fs::path db = dir / "c.db";
    const auto s = MakeTriangulated(db);
    std::string out;
    CHECK(test::Run(Retriangulate(db, std::string("HANDRIG_TEST_SIGNAL_AFTER_BATCHES=2:") + signal), &out) == code);
    INFO(out);
    // The batch in hand when the signal came is not stored: exactly the 2 committed batches are of the new run.
    CHECK_THAT(out, Catch::Contains(std::string("stopped by ") + name) && Catch::Contains("frames 0..39 (40 of 200)") &&
                        Catch::Contains("marked interrupted"));
    const auto methods = Methods(db, s);
    for (int f = 0; f < kFrames; ++f) CHECK(methods[f] == (f < 2 * kBatch ? "dlt" : "robust+swap"));
    Catalog catalog(db, OpenMode::kReadOnly);
    CHECK(StateOfRun(catalog, catalog.Runs().back().id) == RunState::kInterrupted);
    CHECK(catalog.Check().problems.size() == 1);
    const auto unfinished = UnfinishedRuns(catalog);
    REQUIRE(unfinished.size() == 1);
    CHECK_THAT(unfinished[0].status, Catch::Contains(std::string("interrupted by ") + name));
  }
}

TEST_CASE("a signal before the first batch leaves no run and the catalogue as it was", "[triangulate][unfinished]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  const auto s = MakeTriangulated(db);
  std::string out;
  CHECK(test::Run(Retriangulate(db, "HANDRIG_TEST_SIGNAL_AFTER_BATCHES=0:INT"), &out) == 130);
  CHECK_THAT(out, Catch::Contains("stopped by SIGINT: nothing of this triangulate run was stored: the catalogue holds "
                                  "what it held before"));
  for (const auto& m : Methods(db, s)) CHECK(m == "robust+swap");
  Catalog catalog(db, OpenMode::kReadOnly);
  CHECK(catalog.Runs().size() == 1);
  CHECK(catalog.Check().problems.empty());
}

TEST_CASE("a full disk during triangulation says what was committed and marks the run failed",
          "[triangulate][unfinished]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  test::SyntheticSession s;
  Catalog catalog(db, OpenMode::kCreate);
  s = test::MakeSyntheticSession(catalog, "full", kCameras, kFrames, test::NoiseModel(), 4);
  test::StoreDetections(catalog, s);
  // The file may grow by 40 pages: a few batches of 3D rows and view scores fit, the whole sequence does not.
  sqlite3_stmt* st = nullptr;
  REQUIRE(sqlite3_prepare_v2(catalog.handle(), "PRAGMA page_count", -1, &st, nullptr) == SQLITE_OK);
  REQUIRE(sqlite3_step(st) == SQLITE_ROW);
  const int64_t pages = sqlite3_column_int64(st, 0);
  sqlite3_finalize(st);
  REQUIRE(sqlite3_exec(catalog.handle(), ("PRAGMA max_page_count=" + std::to_string(pages + 40)).c_str(), nullptr,
                       nullptr, nullptr) == SQLITE_OK);
  TriangulateOptions o;
  o.session = "full";
  o.batch_frames = kBatch;
  o.threads = 1;
  o.progress = false;
  std::string message;
  try {
    TriangulateSession(catalog, o);
  } catch (const InputError& e) {
    message = e.what();
  }
  INFO(message);
  REQUIRE_THAT(message, Catch::Contains("full"));
  const auto runs = catalog.Runs();
  REQUIRE(runs.size() == 1);  // batches were committed before the disk filled
  CHECK(StateOfRun(catalog, runs[0].id) == RunState::kFailed);
  const auto rows = catalog.Keypoints3dOfSequence(s.sequence);
  CHECK(!rows.empty());
  CHECK(rows.size() < static_cast<size_t>(kFrames));
  // The message is true: batches were stored, and it says which frames.
  CHECK_THAT(message, Catch::Contains("batches of this run were committed before it stopped") &&
                          Catch::Contains(fmt::format("frames 0..{} ({} of 200)", rows.size() - 1, rows.size())) &&
                          Catch::Contains("marked failed"));
  const auto unfinished = UnfinishedRuns(catalog);
  REQUIRE(unfinished.size() == 1);
  CHECK_THAT(unfinished[0].status, Catch::Contains("failed: ") && Catch::Contains("full"));
}

TEST_CASE("a re-import killed part-way is reported, and triangulate refuses the partial detections",
          "[import][unfinished]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  test::SyntheticSession s;
  {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "imp", kCameras, kFrames, test::NoiseModel(), 5);
  }
  const fs::path detections = dir / "det";
  WriteFrameFiles(detections, s);
  const std::string import = Bin("handrig-import") + " --quiet --catalog " + db.string() + " --detections " +
                             detections.string() + " --session imp --batch-frames " + std::to_string(kBatch);
  std::string out;
  REQUIRE(test::Run(import, &out) == 0);
  auto count = [&] {
    Catalog catalog(db, OpenMode::kReadOnly);
    return CountKeypoints2d(catalog, s.sequence, KeypointSource::kDetector);
  };
  const int64_t all_rows = count();
  REQUIRE(all_rows > 3 * kBatch * kCameras);
  CHECK(test::Run("HANDRIG_TEST_SIGNAL_AFTER_BATCHES=2:KILL " + import, &out) == kKilledBySigkill);
  const int64_t stored = count();
  CHECK(stored > 0);
  CHECK(stored <= 2 * kBatch * kCameras);
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto unfinished = UnfinishedRuns(catalog);
    REQUIRE(unfinished.size() == 1);
    CHECK(unfinished[0].stage == "import");
    CHECK_THAT(unfinished[0].what,
               Catch::Contains(
                   fmt::format("the {} rows of before were deleted and {} rows of this run stored", all_rows, stored)));
    CHECK_THAT(unfinished[0].status, Catch::Contains("killed or crashed"));
  }
  CHECK_THAT(Problems(db), Catch::Contains("unfinished run") && Catch::Contains("import"));
  CHECK(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db.string() + " --session imp", &out) == 1);
  CHECK_THAT(out, Catch::Contains("did not complete") && Catch::Contains("import the detections"));

  // SIGINT before the first batch: exit 130, nothing stored, the killed run's rows as they were.
  CHECK(test::Run("HANDRIG_TEST_SIGNAL_AFTER_BATCHES=0:INT " + import, &out) == 130);
  CHECK_THAT(out, Catch::Contains("stopped by SIGINT: nothing of this import run was stored"));
  CHECK(count() == stored);

  // SIGTERM: exit 143, the run marked interrupted, the message says what is stored.
  CHECK(test::Run("HANDRIG_TEST_SIGNAL_AFTER_BATCHES=3:TERM " + import, &out) == 143);
  INFO(out);
  CHECK_THAT(out, Catch::Contains("stopped by SIGTERM") && Catch::Contains("marked interrupted") &&
                      Catch::Contains(fmt::format("{} rows of this run stored", count())));

  // A complete import ends it.
  REQUIRE(test::Run(import, &out) == 0);
  CHECK(Problems(db).empty());
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db.string() + " --session imp", &out) == 0);
}

TEST_CASE("a full disk during an import says what was committed", "[import][unfinished]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  test::SyntheticSession s;
  Catalog catalog(db, OpenMode::kCreate);
  s = test::MakeSyntheticSession(catalog, "impfull", kCameras, kFrames, test::NoiseModel(), 6);
  const fs::path detections = dir / "det";
  WriteFrameFiles(detections, s);
  sqlite3_stmt* st = nullptr;
  REQUIRE(sqlite3_prepare_v2(catalog.handle(), "PRAGMA page_count", -1, &st, nullptr) == SQLITE_OK);
  REQUIRE(sqlite3_step(st) == SQLITE_ROW);
  const int64_t pages = sqlite3_column_int64(st, 0);
  sqlite3_finalize(st);
  // 160 rows of 504 bytes a batch (about 20 pages): a few batches fit, 1,600 rows do not.
  REQUIRE(sqlite3_exec(catalog.handle(), ("PRAGMA max_page_count=" + std::to_string(pages + 60)).c_str(), nullptr,
                       nullptr, nullptr) == SQLITE_OK);
  ImportOptions o;
  o.detections = detections.string();
  o.session = "impfull";
  o.batch_frames = kBatch;
  o.threads = 1;
  o.progress = false;
  o.handedness_check_every = 0;
  std::string message;
  try {
    ImportKeypoints(catalog, o);
  } catch (const InputError& e) {
    message = e.what();
  }
  INFO(message);
  REQUIRE_THAT(message, Catch::Contains("full"));
  const int64_t stored = CountKeypoints2d(catalog, s.sequence, KeypointSource::kDetector);
  CHECK(stored > 0);
  CHECK(stored < static_cast<int64_t>(kFrames) * kCameras);
  CHECK_THAT(message, Catch::Contains("batches of this run were committed before it stopped") &&
                          Catch::Contains(fmt::format("{} rows of this run stored", stored)) &&
                          Catch::Contains("marked failed"));
  CHECK(StateOfRun(catalog, catalog.Runs().back().id) == RunState::kFailed);
  CHECK(UnfinishedRuns(catalog).size() == 1);
}

}  // namespace handrig
