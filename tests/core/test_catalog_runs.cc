// Schema v3 (the runs' state) and StageRun: migration of v1 and v2 files, the half-made migration, the marker's
// life (no row before the first batch, in progress, complete, failed), and what check reports.
#include <sqlite3.h>

#include <catch2/catch.hpp>

#include "core/catalog.h"
#include "core/catalog_check.h"
#include "core/catalog_runs.h"
#include "core/catalog_schema.h"
#include "core/error.h"
#include "tests/test_util.h"

namespace handrig {
namespace {

namespace fs = std::filesystem;

void ExecOrFail(sqlite3* db, const char* sql) {
  char* err = nullptr;
  const int rc = sqlite3_exec(db, sql, nullptr, nullptr, &err);
  INFO((err ? err : ""));
  sqlite3_free(err);
  REQUIRE(rc == SQLITE_OK);
}

// A v2 catalogue as handrig wrote it before v3: the v1 and v2 SQL, a session, a sequence and one run of each stage.
void WriteV2Catalogue(const fs::path& path) {
  sqlite3* db = nullptr;
  REQUIRE(sqlite3_open(path.c_str(), &db) == SQLITE_OK);
  ExecOrFail(db, "PRAGMA journal_mode=WAL");
  ExecOrFail(db, schema::kV1);
  ExecOrFail(db, schema::kV2);
  ExecOrFail(db, "PRAGMA application_id=1213352263; PRAGMA user_version=2");
  ExecOrFail(db,
             "INSERT INTO sessions(name, source, created_at) VALUES('old', 'synth', '2026-01-01T00:00:00Z');"
             "INSERT INTO sequences(session_id, name) VALUES(1, 'old_seq');"
             "INSERT INTO frames(sequence_id, frame_index) VALUES(1, 0);"
             "INSERT INTO runs(stage, session_id, started_at) VALUES('import', 1, '2026-01-01T00:00:00Z');"
             "INSERT INTO runs(stage, session_id, started_at) VALUES('triangulate', 1, '2026-01-01T00:01:00Z');");
  sqlite3_close(db);
}

bool HasColumn(const Catalog& catalog, const char* table, const char* column) {
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(catalog.handle(), "SELECT count(*) FROM pragma_table_info(?1) WHERE name = ?2", -1, &st, nullptr);
  sqlite3_bind_text(st, 1, table, -1, SQLITE_STATIC);
  sqlite3_bind_text(st, 2, column, -1, SQLITE_STATIC);
  sqlite3_step(st);
  const bool has = sqlite3_column_int(st, 0) == 1;
  sqlite3_finalize(st);
  return has;
}

}  // namespace

TEST_CASE("a v2 catalogue opened read-write migrates to v3: its runs are complete", "[catalog][runs]") {
  test::TempDir dir;
  const fs::path path = dir / "v2.db";
  WriteV2Catalogue(path);
  {
    Catalog ro(path, OpenMode::kReadOnly);  // a read-only open never migrates
    CHECK(ro.schema_version() == 2);
    CHECK_FALSE(HasColumn(ro, "runs", "state"));
    CHECK(UnfinishedRuns(ro).empty());
    CHECK(StateOfRun(ro, ro.Runs()[0].id) == RunState::kComplete);
  }
  CHECK(CheckCatalogFile(path).problems.empty());
  {
    Catalog rw(path, OpenMode::kReadWrite);
    CHECK(rw.schema_version() == 3);
    CHECK(HasColumn(rw, "runs", "state"));
    CHECK(HasColumn(rw, "runs", "progress_json"));
    CHECK(HasColumn(rw, "runs", "finished_at"));
    const auto runs = rw.Runs();
    REQUIRE(runs.size() == 2);
    for (const auto& r : runs) CHECK(StateOfRun(rw, r.id) == RunState::kComplete);
    CHECK(rw.Check().problems.empty());
    // AddRun (the stages that write all at once) records complete runs.
    const run_id_t id = rw.AddRun({run_id_t(), "fit", std::nullopt, "", "{}", "{}"});
    CHECK(StateOfRun(rw, id) == RunState::kComplete);
  }
  // Reopening does not migrate again (ALTER TABLE ADD COLUMN would fail on the existing column).
  Catalog again(path, OpenMode::kReadWrite);
  CHECK(again.schema_version() == 3);
  CHECK(again.Runs().size() == 3);
}

TEST_CASE("a v1 catalogue migrates to v3 in one step", "[catalog][runs]") {
  test::TempDir dir;
  const fs::path path = dir / "v1.db";
  sqlite3* db = nullptr;
  REQUIRE(sqlite3_open(path.c_str(), &db) == SQLITE_OK);
  ExecOrFail(db, schema::kV1);
  ExecOrFail(db, "PRAGMA application_id=1213352263; PRAGMA user_version=1");
  ExecOrFail(db, "INSERT INTO runs(stage, started_at) VALUES('import', '2026-01-01T00:00:00Z')");
  sqlite3_close(db);
  Catalog rw(path, OpenMode::kReadWrite);
  CHECK(rw.schema_version() == 3);
  CHECK(HasColumn(rw, "runs", "state"));
  CHECK(StateOfRun(rw, rw.Runs()[0].id) == RunState::kComplete);
  CHECK(rw.Check().problems.empty());
}

TEST_CASE("a v2 file with the v3 columns is a half-made migration: refused, listed by check", "[catalog][runs]") {
  test::TempDir dir;
  const fs::path path = dir / "half.db";
  WriteV2Catalogue(path);
  sqlite3* db = nullptr;
  REQUIRE(sqlite3_open(path.c_str(), &db) == SQLITE_OK);
  ExecOrFail(db, "ALTER TABLE runs ADD COLUMN state TEXT NOT NULL DEFAULT 'complete'");
  sqlite3_close(db);
  CHECK_THROWS_WITH(Catalog(path, OpenMode::kReadWrite),
                    Catch::Contains("column runs.state of schema v3 exists in a v2 catalogue"));
  const auto report = CheckCatalogFile(path);
  REQUIRE(report.problems.size() == 1);
  CHECK_THAT(report.problems[0], Catch::Contains("half-made migration"));

  // And a v3 file that lost the column.
  const fs::path lost = dir / "lost.db";
  { Catalog c(lost, OpenMode::kCreate); }
  REQUIRE(sqlite3_open(lost.c_str(), &db) == SQLITE_OK);
  ExecOrFail(db, "ALTER TABLE runs DROP COLUMN finished_at");
  sqlite3_close(db);
  CHECK_THROWS_WITH(Catalog(lost, OpenMode::kReadOnly), Catch::Contains("column runs.finished_at is missing"));
}

TEST_CASE("StageRun: no row before the first batch, in progress after it, complete at the end", "[catalog][runs][backends]") {
  test::TempDir dir;
  Catalog catalog(test::CatalogTarget(dir), OpenMode::kCreate);
  const session_id_t session = catalog.AddSession({session_id_t(), "s", "", "synth", "", "{}"});
  SequenceInfo seq;
  seq.session = session;
  seq.name = "s_seq";
  seq.id = catalog.AddSequence(seq);

  {  // Stopped before any batch: nothing stored, nothing to say but that.
    StageRun run(catalog, {run_id_t(), "triangulate", session, "", "{}", ""}, {seq});
    CHECK(run.Stop(RunState::kFailed, "bad input") ==
          "nothing of this triangulate run was stored: the catalogue "
          "holds what it held before");
    CHECK(catalog.Runs().empty());
  }
  {  // A batch whose transaction rolled back leaves no row either.
    StageRun run(catalog, {run_id_t(), "triangulate", session, "", "{}", ""}, {seq});
    {
      auto tx = catalog.Begin();
      run.Mark({{"sequences_done", nlohmann::json::array()}, {"current", nullptr}});
    }
    CHECK(catalog.Runs().empty());
    CHECK_THAT(run.Stop(RunState::kFailed, "disk full"), Catch::Contains("nothing of this triangulate run"));
  }
  CHECK_THROWS_AS(StageRun(catalog, {run_id_t(), "import", session, "", "{}", ""}, {seq}).Mark({}), Bug);

  StageRun run(catalog, {run_id_t(), "triangulate", session, "", "{}", ""}, {seq});
  {
    auto tx = catalog.Begin();
    run.Mark({{"sequences_done", nlohmann::json::array()},
              {"current",
               {{"sequence", seq.id.value},
                {"frames_done", 32},
                {"frames_total", 100},
                {"first_index", 0},
                {"last_index", 31},
                {"joints_at_end", false}}}});
    tx.Commit();
  }
  REQUIRE(run.id());
  CHECK(StateOfRun(catalog, *run.id()) == RunState::kInProgress);
  auto unfinished = UnfinishedRuns(catalog);
  REQUIRE(unfinished.size() == 1);
  CHECK_THAT(unfinished[0].status, Catch::Contains("in progress (pid"));  // this process: still running
  CHECK_THAT(Describe(unfinished[0]), Catch::Contains("sequence 's_seq': run") &&
                                          Catch::Contains("frames 0..31 (32 of 100) have this run's 3D joints"));
  CHECK(UnfinishedRuns(catalog, session_id_t(session.value + 1)).empty());
  const auto problems = catalog.Check().problems;
  REQUIRE(problems.size() == 1);
  CHECK_THAT(problems[0], Catch::StartsWith("unfinished run: sequence 's_seq'"));
  CHECK_THROWS_WITH(RefuseUnfinishedRuns(catalog, std::vector{seq}, "handrig-fit", {"triangulate"}),
                    Catch::Contains("handrig-fit would read rows of a run that did not complete"));
  CHECK_NOTHROW(RefuseUnfinishedRuns(catalog, std::vector{seq}, "handrig-triangulate", {"import"}));
  CHECK(WarnUnfinishedRuns(catalog, std::vector{seq}, "handrig-annotate", {"triangulate"}).size() == 1);

  // The sequence's last batch: done, no longer a mix, though the run has not completed yet.
  {
    auto tx = catalog.Begin();
    run.Mark({{"sequences_done", {seq.id.value}}, {"current", nullptr}});
    tx.Commit();
  }
  CHECK(UnfinishedRuns(catalog).empty());
  const run_id_t id = run.Complete({{"frames", 100}});
  CHECK(StateOfRun(catalog, id) == RunState::kComplete);
  CHECK(catalog.Runs().back().summary_json == "{\"frames\":100}");
  CHECK(catalog.Check().problems.empty());
}

}  // namespace handrig
