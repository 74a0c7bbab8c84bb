// Mutation tests: deterministic mutations (tests/hardening/mutator.h) of the data-samples inputs of every
// parser, run through the stage entry points in-process (RunImport, RunCalibrate, RunCatalog, RunTriangulate:
// spawning a process per mutation would cost more than the whole budget) or the reader itself where the stage
// would need hardware (the rig config: handrig-record check opens the cameras) or a whole model (NPY/NPZ).
// Each asserts exit 0 or 1 (never 2, never an exception, never a signal), at most a few seconds, and that a
// refused strict import or a refused catalogue leaves the file byte for byte as it was. A few mutations of
// each also run through the executables, where a signal or a hang would show.
#include <sqlite3.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <functional>

#include "calibration/calibrate.h"
#include "capture/record/rig_config.h"
#include "core/catalog.h"
#include "core/catalog_tool.h"
#include "core/error.h"
#include "core/hand_model.h"
#include "core/npy.h"
#include "tests/hardening/hardening_fixture.h"
#include "tests/hardening/mutator.h"
#include "triangulation/import_stage.h"
#include "triangulation/triangulate_stage.h"

using namespace handrig;
using namespace handrig::test;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

constexpr double kMaxSecondsPerRun = 5.0;

struct Tally {
  int ok = 0, refused = 0;
};

// Runs `count` mutations of the samples through `run` (returns the exit code); checks each run's code and time.
Tally Mutations(const std::vector<samples::Sample>& seeds, int count, uint64_t seed,
                const std::function<int(const samples::Sample&, const std::string&)>& run) {
  Mutator m(seed);
  Tally t;
  for (int i = 0; i < count; ++i) {
    const samples::Sample& s = seeds[i % seeds.size()];
    const std::string input = m.Mutate(s.bytes);
    const auto start = Clock::now();
    const int rc = run(s, input);
    const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
    if (rc != 0 && rc != 1) {
      // Keep the input that failed, for a test case.
      WriteFile(fs::temp_directory_path() / ("handrig-mutation-failure-" + s.name), input);
    }
    INFO("mutation " << i << " of " << s.name << " (kept in the temp folder as handrig-mutation-failure-" << s.name
                     << ")");
    REQUIRE((rc == 0 || rc == 1));
    REQUIRE(seconds < kMaxSecondsPerRun);
    (rc == 0 ? t.ok : t.refused)++;
  }
  return t;
}

// A pristine catalogue (MakeCatalogue) copied before each mutation that may write.
struct Pristine {
  TempDir dir;
  fs::path pristine = dir / "pristine.db", work = dir / "work.db";
  uint64_t hash = 0;
  Pristine() {
    MakeCatalogue(dir.path(), pristine);
    hash = HashFile(pristine);
  }
  void Reset() {
    for (const char* suffix : {"", "-wal", "-shm"}) fs::remove(work.string() + suffix);
    fs::copy_file(pristine, work);
  }
};

}  // namespace

TEST_CASE("Mutated detections (JSON, CSV, DLC CSV) through RunImport", "[hardening][mutation]") {
  Pristine p;
  const fs::path det = p.dir / "mut";
  int refused_with_rows = 0;
  auto import = [&](const std::string& file, const std::string& input) {
    p.Reset();
    fs::remove_all(det);
    fs::create_directories((det / file).parent_path());
    WriteFile(det / file, input);
    const int rc = InProcess(RunImport, {"handrig-import", "--quiet", "--catalog", p.work.string(), "--detections",
                                         det.string(), "--session", "hr", "--sequence", "mut", "--strict"});
    if (rc == 1 && HashFile(p.work) != p.hash) ++refused_with_rows;
    return rc;
  };
  const auto json = samples::DetectionJson(SourceDir());
  const auto csv = samples::DetectionCsv(SourceDir());
  std::vector<samples::Sample> plain, dlc;
  for (const auto& s : csv) (s.name.find("dlc") == std::string::npos ? plain : dlc).push_back(s);
  const Tally tj =
      Mutations(json, 250, 1, [&](const auto&, const std::string& in) { return import("cam00/000000.json", in); });
  const Tally tc =
      Mutations(plain, 250, 2, [&](const auto&, const std::string& in) { return import("cam00.csv", in); });
  const Tally td = Mutations(dlc, 150, 3, [&](const auto&, const std::string& in) { return import("cam00.csv", in); });
  CHECK(refused_with_rows == 0);
  // The mutations reach both outcomes: they are neither all harmless nor all rejected at the first byte.
  for (const Tally& t : {tj, tc, td}) {
    CHECK(t.ok > 0);
    CHECK(t.refused > 0);
  }
}

TEST_CASE("Mutated calibration files through RunCalibrate import", "[hardening][mutation]") {
  Pristine p;
  int refused_with_rows = 0;
  const auto files = samples::CalibrationFiles(SourceDir());
  const Tally t = Mutations(files, 450, 4, [&](const samples::Sample& s, const std::string& in) {
    p.Reset();
    const fs::path f = p.dir / s.name;
    WriteFile(f, in);
    const std::string format = s.name.find("anipose") != std::string::npos    ? "anipose"
                               : s.name.find("pose2sim") != std::string::npos ? "pose2sim"
                                                                              : "opencv";
    const int rc = InProcess(RunCalibrate, {"handrig-calibrate", "import", "--catalog", p.work.string(), "--session",
                                            "hr", "--format", format, "--file", f.string()});
    if (rc == 1 && HashFile(p.work) != p.hash) ++refused_with_rows;
    return rc;
  });
  CHECK(refused_with_rows == 0);
  CHECK(t.ok > 0);
  CHECK(t.refused > 0);
}

TEST_CASE("Mutated rig configs through ReadRigConfig", "[hardening][mutation]") {
  TempDir dir;
  const auto rigs = samples::RigConfigs(SourceDir());
  const Tally t = Mutations(rigs, 1000, 5, [&](const samples::Sample& s, const std::string& in) {
    const fs::path f = dir / s.name;
    WriteFile(f, in);
    try {
      ReadRigConfig(f);
      return 0;
    } catch (const InputError&) {
      return 1;
    }
  });
  CHECK(t.ok > 0);
  CHECK(t.refused > 0);
}

TEST_CASE("Mutated .npy arrays and .npz hand models", "[hardening][mutation]") {
  TempDir dir;
  const auto files = samples::NpyFiles(SourceDir());
  std::vector<samples::Sample> npy, npz;
  for (const auto& s : files) (s.name.ends_with(".npz") ? npz : npy).push_back(s);
  REQUIRE(!npz.empty());
  const Tally ta = Mutations(npy, 1000, 6, [&](const samples::Sample&, const std::string& in) {
    try {
      DecodeNpy(in, "mutated.npy").ToDoubles();
      return 0;
    } catch (const InputError&) {
      return 1;
    }
  });
  // The stand-in model through the loader handrig-fit --model uses (ReadNpz, then the model's own checks).
  const Tally tz = Mutations(npz, 400, 7, [&](const samples::Sample& s, const std::string& in) {
    const fs::path f = dir / s.name;
    WriteFile(f, in);
    try {
      LoadHandModel(f);
      return 0;
    } catch (const InputError&) {
      return 1;
    }
  });
  CHECK(ta.ok > 0);
  CHECK(ta.refused > 0);
  CHECK(tz.refused > 0);
}

TEST_CASE("Mutated catalogue blobs through RunCatalog and RunTriangulate", "[hardening][mutation]") {
  Pristine p;
  const char* kColumns[] = {"camera_parameters SET intrinsics", "camera_parameters SET distortion",
                            "camera_parameters SET cam_from_world", "keypoints2d SET points"};
  // Seeds: the catalogue's own blobs.
  std::vector<samples::Sample> seeds;
  {
    sqlite3* h = nullptr;
    REQUIRE(sqlite3_open_v2(p.pristine.c_str(), &h, SQLITE_OPEN_READONLY, nullptr) == SQLITE_OK);
    for (const char* sql :
         {"SELECT intrinsics FROM camera_parameters LIMIT 1", "SELECT distortion FROM camera_parameters LIMIT 1",
          "SELECT cam_from_world FROM camera_parameters LIMIT 1", "SELECT points FROM keypoints2d LIMIT 1"}) {
      sqlite3_stmt* st = nullptr;
      REQUIRE(sqlite3_prepare_v2(h, sql, -1, &st, nullptr) == SQLITE_OK);
      REQUIRE(sqlite3_step(st) == SQLITE_ROW);
      seeds.push_back({std::to_string(seeds.size()),
                       std::string(static_cast<const char*>(sqlite3_column_blob(st, 0)), sqlite3_column_bytes(st, 0))});
      sqlite3_finalize(st);
    }
    sqlite3_close(h);
  }
  int changed_by_refusal = 0;
  const Tally t = Mutations(seeds, 120, 8, [&](const samples::Sample& s, const std::string& in) {
    p.Reset();
    {
      sqlite3* h = nullptr;
      REQUIRE(sqlite3_open(p.work.c_str(), &h) == SQLITE_OK);
      const std::string sql = std::string("UPDATE ") + kColumns[std::stoi(s.name)] +
                              " = ?1 WHERE rowid = (SELECT min(rowid) FROM " +
                              (std::stoi(s.name) < 3 ? "camera_parameters" : "keypoints2d") + ")";
      sqlite3_stmt* st = nullptr;
      // keypoints2d is WITHOUT ROWID: its first row by key instead.
      const std::string k2 =
          "UPDATE keypoints2d SET points = ?1 WHERE frame_id = (SELECT min(frame_id) FROM keypoints2d) AND camera_id = "
          "(SELECT min(camera_id) FROM keypoints2d)";
      REQUIRE(sqlite3_prepare_v2(h, std::stoi(s.name) < 3 ? sql.c_str() : k2.c_str(), -1, &st, nullptr) == SQLITE_OK);
      sqlite3_bind_blob(st, 1, in.data(), static_cast<int>(in.size()), SQLITE_TRANSIENT);
      REQUIRE(sqlite3_step(st) == SQLITE_DONE);
      sqlite3_finalize(st);
      sqlite3_exec(h, "PRAGMA wal_checkpoint(TRUNCATE)", nullptr, nullptr, nullptr);
      sqlite3_close(h);
    }
    const uint64_t damaged = HashFile(p.work);
    const std::string db = p.work.string();
    int worst = 0;
    for (const auto& [run, args] : std::vector<std::pair<int (*)(int, char**), std::vector<std::string>>>{
             {RunCatalog,
              {"handrig-catalog", "export", "--catalog", db, "--sequence", "take", "--format", "npz", "--out",
               (p.dir / "export").string()}},
             {RunTriangulate, {"handrig-triangulate", "--catalog", db, "--session", "hr", "--threads", "1"}},
         }) {
      const int rc = InProcess(run, args);
      if (rc == 1 && HashFile(p.work) != damaged) ++changed_by_refusal;
      worst = std::max(worst, rc);
    }
    return worst;
  });
  CHECK(changed_by_refusal == 0);
  CHECK(t.ok > 0);
  CHECK(t.refused > 0);
}

TEST_CASE("Mutated inputs through the executables", "[hardening][mutation]") {
  Pristine p;
  const auto csv = samples::DetectionCsv(SourceDir());
  const auto calib = samples::CalibrationFiles(SourceDir());
  const auto rigs = samples::RigConfigs(SourceDir());
  const fs::path det = p.dir / "exe";
  const Tally ti = Mutations(csv, 12, 9, [&](const samples::Sample&, const std::string& in) {
    p.Reset();
    fs::remove_all(det);
    fs::create_directories(det);
    WriteFile(det / "cam00.csv", in);
    return Exec("handrig-import", {"--quiet", "--catalog", p.work.string(), "--detections", det.string(), "--session",
                                   "hr", "--sequence", "exe", "--strict"});
  });
  const Tally tc = Mutations(calib, 12, 10, [&](const samples::Sample& s, const std::string& in) {
    p.Reset();
    WriteFile(p.dir / s.name, in);
    return Exec("handrig-calibrate", {"import", "--catalog", p.work.string(), "--session", "hr", "--format",
                                      s.name.ends_with(".yml")                      ? "opencv"
                                      : s.name.find("anipose") != std::string::npos ? "anipose"
                                                                                    : "pose2sim",
                                      "--file", (p.dir / s.name).string()});
  });
  const Tally tr = Mutations(rigs, 12, 11, [&](const samples::Sample& s, const std::string& in) {
    WriteFile(p.dir / s.name, in);
    // Configs that parse would open real or fake cameras: only refused ones are run to the end here.
    try {
      ReadRigConfig(p.dir / s.name);
      return 0;
    } catch (const InputError&) {
    }
    return Exec("handrig-record", {"check", "--config", (p.dir / s.name).string()});
  });
  CHECK(ti.ok + ti.refused == 12);
  CHECK(tc.ok + tc.refused == 12);
  CHECK(tr.refused > 0);
}
