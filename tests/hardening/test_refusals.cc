// Every class of bad input of issue 14 ends in exit 1 with a message naming the file and the problem, and
// a stage that refuses leaves the catalogue byte for byte as it was. Each test generates its class.
#include <sqlite3.h>
#include <sys/stat.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <functional>
#include <nlohmann/json.hpp>
#include <regex>

#include "core/catalog.h"
#include "core/error.h"
#include "core/hand_model_standin.h"
#include "core/npy.h"
#include "fitting/fit_stage.h"
#include "tests/hardening/hardening_fixture.h"
#include "triangulation/import_stage.h"
#include "triangulation/triangulate_stage.h"

using namespace handrig;
using namespace handrig::test;
namespace fs = std::filesystem;

namespace {

// Runs SQL on the file directly (as another program would), with foreign keys and CHECKs off.
void Damage(const fs::path& db, const std::string& sql) {
  sqlite3* h = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &h) == SQLITE_OK);
  char* err = nullptr;
  const std::string all = "PRAGMA foreign_keys=OFF; PRAGMA ignore_check_constraints=ON; " + sql;
  const int rc = sqlite3_exec(h, all.c_str(), nullptr, nullptr, &err);
  INFO((err ? err : ""));
  sqlite3_free(err);
  // Checkpoint and drop the WAL so the damage is in the main file the stages hash.
  sqlite3_exec(h, "PRAGMA wal_checkpoint(TRUNCATE)", nullptr, nullptr, nullptr);
  sqlite3_close(h);
  REQUIRE(rc == SQLITE_OK);
}

std::string Replace(std::string s, const std::string& from, const std::string& to) {
  const size_t at = s.find(from);
  REQUIRE(at != std::string::npos);
  return s.replace(at, from.size(), to);
}

size_t Runs(const fs::path& db) { return Catalog(db, OpenMode::kReadOnly).Runs().size(); }

}  // namespace

TEST_CASE("Invalid UTF-8 in a CSV value, a JSON label, a folder name", "[hardening][utf8]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  std::string out;

  // A CSV value: strict refuses naming the bytes escaped; lenient skips the line, writes its summary and its run.
  const fs::path csv = dir / "bad_csv";
  WriteCameraCsvs(csv);
  WriteFile(csv / "cam01.csv", Replace(ReadFile(csv / "cam01.csv"), ",left,", ",le\xff\xfet,"));
  uint64_t before = HashFile(db);
  CHECK(Exec("handrig-import",
             {"--catalog", db.string(), "--detections", csv.string(), "--session", "hr", "--sequence", "take2",
              "--strict", "--quiet"},
             &out) == 1);
  CHECK_THAT(out, Catch::Contains("le\\xFF\\xFEt") && Catch::Contains("cam01.csv"));
  CHECK(HashFile(db) == before);
  const size_t runs = Runs(db);
  CHECK(Exec("handrig-import",
             {"--catalog", db.string(), "--detections", csv.string(), "--session", "hr", "--sequence", "take2",
              "--quiet", "--summary-json", (dir / "s.json").string()},
             &out) == 0);
  const std::string summary = ReadFile(dir / "s.json");
  CHECK_NOTHROW(nlohmann::json::parse(summary));
  CHECK_THAT(summary, Catch::Contains("\\\\xFF"));
  CHECK(Runs(db) == runs + 1);
  {
    Catalog c(db, OpenMode::kReadOnly);
    const auto last = c.Runs().back();
    CHECK(nlohmann::json::parse(last.summary_json).dump().find("\\\\xFF") != std::string::npos);
  }

  // A JSON string (the hand label) in a per-frame file.
  const fs::path js = dir / "bad_json";
  const auto json = samples::DetectionJson(SourceDir());
  fs::create_directories(js / "cam00");
  WriteFile(js / "cam00" / "000000.json", Replace(Find(json, "cam00_000000.json").bytes, "\"Right\"", "\"R\xe9ght\""));
  WriteFile(js / "cam00" / "000005.json", Find(json, "cam00_000005.json").bytes);
  before = HashFile(db);
  CHECK(Exec("handrig-import",
             {"--catalog", db.string(), "--detections", js.string(), "--session", "hr", "--sequence", "take3",
              "--strict", "--quiet", "--summary-json", (dir / "s3.json").string()},
             &out) == 1);
  CHECK_THAT(out, Catch::Contains("R\\xE9ght") && Catch::Contains("000000.json"));
  CHECK(HashFile(db) == before);
  CHECK(Exec("handrig-import",
             {"--catalog", db.string(), "--detections", js.string(), "--session", "hr", "--sequence", "take3",
              "--quiet", "--summary-json", (dir / "s3.json").string()},
             &out) == 0);
  CHECK_NOTHROW(nlohmann::json::parse(ReadFile(dir / "s3.json")));

  // A camera folder name.
  const fs::path folder = dir / "bad_folder";
  fs::create_directories(folder / "cam\xff");
  WriteFile(folder / "cam\xff" / "000000.json", Find(json, "cam00_000000.json").bytes);
  before = HashFile(db);
  CHECK(Exec("handrig-import",
             {"--catalog", db.string(), "--detections", folder.string(), "--session", "hr", "--sequence", "take4",
              "--quiet"},
             &out) == 1);
  CHECK_THAT(out, Catch::Contains("unknown camera 'cam\\xFF'"));
  CHECK(HashFile(db) == before);
}

TEST_CASE("Special files where a file or folder belongs: exit 1, no hang", "[hardening][paths]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  const fs::path fifo = dir / "pipe";
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  fs::create_symlink(dir / "loop", dir / "loop");
  fs::create_symlink(dir / "gone", dir / "dangling");
  const fs::path det = dir / "det";
  fs::create_directories(det);
  REQUIRE(::mkfifo((det / "cam00.csv").c_str(), 0600) == 0);
  const uint64_t before = HashFile(db);
  const auto start = std::chrono::steady_clock::now();
  struct Case {
    std::string exe;
    std::vector<std::string> args;
    std::string says;
  };
  const std::string c = db.string();
  const std::vector<Case> cases = {
      {"handrig-import", {"--catalog", c, "--detections", det.string(), "--session", "hr", "--sequence", "t"}, "FIFO"},
      {"handrig-import", {"--catalog", c, "--detections", (dir / "loop").string(), "--session", "hr"}, "symlink loop"},
      {"handrig-import", {"--catalog", c, "--input", fifo.string()}, "FIFO"},
      {"handrig-calibrate", {"import", "--catalog", c, "--session", "hr", "--file", fifo.string()}, "FIFO"},
      {"handrig-calibrate", {"import", "--catalog", c, "--session", "hr", "--file", "/dev/null"}, "character device"},
      {"handrig-calibrate", {"import", "--catalog", c, "--session", "hr", "--file", dir.path().string()}, "directory"},
      {"handrig-record", {"check", "--config", fifo.string()}, "FIFO"},
      {"handrig-record", {"check", "--config", (dir / "dangling").string()}, "dangling symlink"},
      {"handrig-fit", {"convert-mano", "--npz", fifo.string(), "--out", (dir / "m.npz").string()}, "FIFO"},
      {"handrig-fit",
       {"convert-mano", "--npz", (dir / "loop").string(), "--out", (dir / "m.npz").string()},
       "symlink loop"},
      {"handrig-fit", {"--catalog", c, "--session", "hr", "--model", "/dev/zero"}, "character device"},
      {"handrig-catalog", {"info", "--catalog", fifo.string()}, "FIFO"},
      {"handrig-catalog", {"info", "--catalog", dir.path().string()}, "directory"},
      {"handrig-catalog", {"info", "--catalog", (dir / "loop").string()}, "symlink loop"},
      {"handrig-catalog", {"export", "--catalog", c, "--sequence", "take", "--out", fifo.string()}, "FIFO"},
      {"handrig-catalog", {"info", "--catalog", c, "--summary-json", dir.path().string()}, "directory"},
      {"handrig-generate", {"sample", "--model", fifo.string()}, "FIFO"},
      {"handrig-generate", {"sample", "--model", (dir / "loop").string()}, "symlink loop"},
      {"handrig-generate", {"sample", "--out", fifo.string()}, "FIFO"},
      {"handrig-generate", {"train", "--catalog", c, "--out", dir.path().string()}, "directory"},
      {"handrig-generate", {"eval", "--catalog", c, "--model", (dir / "dangling").string()}, "dangling symlink"},
      {"handrig-synth", {"--out", fifo.string()}, "FIFO"},
      {"handrig-synth", {"--out", (dir / "loop").string()}, "symlink loop"},
  };
  for (const auto& k : cases) {
    std::string out;
    INFO(k.exe << " " << k.args[0] << " " << k.args.back());
    const int rc = Exec(k.exe, k.args, &out);
    INFO(out);
    CHECK(rc == 1);
    CHECK_THAT(out, Catch::Contains(k.says));
  }
  CHECK(std::chrono::steady_clock::now() - start < std::chrono::seconds(60));
  CHECK(HashFile(db) == before);
}

TEST_CASE("Numbers out of range in detections, calibrations and rigs: exit 1", "[hardening][numbers]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  const uint64_t before = HashFile(db);
  const std::string c = db.string();
  const auto csv = samples::DetectionCsv(SourceDir());
  const std::string plain = Find(csv, "cam00.csv").bytes, dlc = Find(csv, "cam00_dlc.csv").bytes;
  auto import = [&](const std::string& name, const std::string& text, const std::string& says) {
    const fs::path d = dir / ("det_" + std::to_string(HashFile(dir / "c.db") % 1000) + name);
    fs::create_directories(d);
    WriteFile(d / "cam00.csv", text);
    std::string out;
    INFO(name);
    CHECK(
        Exec("handrig-import",
             {"--catalog", c, "--detections", d.string(), "--session", "hr", "--sequence", "n", "--strict", "--quiet"},
             &out) == 1);
    CHECK_THAT(out, Catch::Contains(says));
    fs::remove_all(d);
  };
  import("frame1e400", Replace(plain, "\n0,", "\n1e400,"), "column 'frame'");
  import("frame3e9", Replace(plain, "\n0,", "\n3000000000,"), "3000000000 is not an integer in [0, 2147483647]");
  import("x1e300",
         std::regex_replace(plain, std::regex("\n(0,[a-z]+,[0-9]+,)[0-9.-]+,"), "\n$1 1e300,",
                            std::regex_constants::format_first_only),
         "outside the accepted range [-1000000, 1000000]");
  import("dlcframe", Replace(dlc, "\n0,", "\n99999999999999999999,"), "beyond a 64-bit integer");

  // Calibration files: finite but absurd values, with the accepted range.
  const auto calib = samples::CalibrationFiles(SourceDir());
  const std::string toml = Find(calib, "calibration.anipose.toml").bytes;
  auto calibrate = [&](const std::string& name, const std::string& text, const std::string& says) {
    WriteFile(dir / name, text);
    std::string out;
    INFO(name);
    CHECK(Exec("handrig-calibrate",
               {"import", "--catalog", c, "--session", "hr", "--format", "anipose", "--file", (dir / name).string()},
               &out) == 1);
    CHECK_THAT(out, Catch::Contains(says) && Catch::Contains(name));
  };
  calibrate("focal.toml",
            std::regex_replace(toml, std::regex("matrix = \\[ \\[ [0-9.e+-]+,"), "matrix = [ [ 1e308,",
                               std::regex_constants::format_first_only),
            "focal length fx (px): 1e+308 is outside the accepted range");
  calibrate("dist.toml",
            std::regex_replace(toml, std::regex("distortions = \\[ [0-9.e+-]+,"), "distortions = [ 1e300,",
                               std::regex_constants::format_first_only),
            "distortion[0]");
  calibrate("size.toml",
            std::regex_replace(toml, std::regex("size = \\[ [0-9.]+,"), "size = [ 1e300,",
                               std::regex_constants::format_first_only),
            "size (width)");

  // Rig configs: fps 0.0001, negative and NaN tolerances, a width beyond int.
  const std::string rig = ReadFile(SourceDir() / "data-samples" / "rigs" / "synthetic50.toml");
  auto check = [&](const std::string& name, const std::string& text, const std::string& says) {
    WriteFile(dir / name, text);
    std::string out;
    INFO(name);
    CHECK(Exec("handrig-record", {"check", "--config", (dir / name).string()}, &out) == 1);
    CHECK_THAT(out, Catch::Contains(says) && Catch::Contains(name));
  };
  const std::string fps_line =
      std::regex_replace(rig, std::regex("\nfps = [0-9.]+"), "\nfps = 0.0001", std::regex_constants::format_first_only);
  REQUIRE(fps_line != rig);
  check("fps.toml", fps_line, "must be in [1, 1000]");
  check("tol.toml", Replace(rig, "[rig]\n", "[rig]\nsync_tolerance_ms = -5\n"), "sync_tolerance_ms");
  check("nan.toml", Replace(rig, "[rig]\n", "[rig]\nsync_tolerance_ms = nan\n"), "not a finite number");
  const std::string wide = std::regex_replace(rig, std::regex("\nwidth = [0-9]+"), "\nwidth = 4294967936",
                                              std::regex_constants::format_first_only);
  REQUIRE(wide != rig);
  check("width.toml", wide, "4294967936");
  CHECK(HashFile(db) == before);
}

TEST_CASE("Damaged catalogues: every stage refuses on open, naming the table", "[hardening][catalogue]") {
  TempDir dir;
  const fs::path pristine = dir / "pristine.db";
  MakeCatalogue(dir.path(), pristine);
  struct Case {
    std::string name, sql, says;
  };
  const std::vector<Case> cases = {
      {"missing table", "DROP TABLE view_scores;", "table view_scores is missing"},
      {"version 0", "PRAGMA user_version=0;", "schema version 0"},
      {"negative version", "PRAGMA user_version=-3;", "schema version -3"},
      {"v2 tables in a v1 file", "PRAGMA user_version=1;", "table frame_claims of schema v2 exists in a v1"},
      {"rows of a deleted camera", "DELETE FROM cameras WHERE name = 'cam01';", "foreign key"},
      {"blob of the wrong size",
       "UPDATE keypoints2d SET points = x'00000000' WHERE frame_id = (SELECT min(frame_id) FROM keypoints2d);",
       "keypoints2d.points"},
      {"blob of the wrong type", "UPDATE camera_parameters SET intrinsics = '" + std::string(32, 'x') + "';",
       "camera_parameters.intrinsics"},
  };
  for (const auto& k : cases) {
    INFO(k.name);
    const fs::path db = dir / "damaged.db";
    fs::copy_file(pristine, db, fs::copy_options::overwrite_existing);
    Damage(db, k.sql);
    const uint64_t before = HashFile(db);
    const std::string c = db.string();
    for (const auto& [exe, args] : std::vector<std::pair<std::string, std::vector<std::string>>>{
             {"handrig-catalog", {"info", "--catalog", c}},
             {"handrig-import",
              {"--catalog", c, "--detections", (dir / "csv").string(), "--session", "hr", "--sequence", "again",
               "--quiet"}},
             {"handrig-triangulate", {"--catalog", c, "--session", "hr"}},
             {"handrig-fit", {"--catalog", c, "--session", "hr"}},
             {"handrig-calibrate",
              {"import", "--catalog", c, "--session", "hr", "--format", "anipose", "--file",
               (dir / "calibration.toml").string()}},
         }) {
      std::string out;
      INFO(exe);
      CHECK(Exec(exe, args, &out) == 1);
      CHECK_THAT(out, Catch::Contains(k.says) && Catch::Contains("damaged.db"));
    }
    CHECK_THROWS_AS(Catalog(db, OpenMode::kReadWrite), InputError);
    CHECK(HashFile(db) == before);
    // `check` still opens it and lists the problem.
    std::string out;
    CHECK(Exec("handrig-catalog", {"check", "--catalog", c}, &out) == 1);
    CHECK_THAT(out, Catch::Contains(k.says));
    CHECK(HashFile(db) == before);
  }
}

TEST_CASE("handrig-catalog check reports rows breaking the rules", "[hardening][catalogue]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  std::string out;
  CHECK(Exec("handrig-catalog", {"check", "--catalog", db.string()}, &out) == 0);
  Damage(db,
         "UPDATE cameras SET width = 0 WHERE name = 'cam00'; UPDATE cameras SET height = -5 WHERE name = 'cam01';"
         "UPDATE sequences SET name = 'bad name/..' WHERE name = 'take';");
  CHECK(Exec("handrig-catalog", {"check", "--catalog", db.string(), "--summary-json", (dir / "s.json").string()},
             &out) == 1);
  CHECK_THAT(out, Catch::Contains("rule cameras") && Catch::Contains("cam00 0 270") && Catch::Contains("cam01 480 -5"));
  CHECK_THAT(out, Catch::Contains("rule sequences") && Catch::Contains("bad name/.."));
  const auto summary = nlohmann::json::parse(ReadFile(dir / "s.json"));
  INFO(summary["problems"].dump(1));
  CHECK(summary["problems"].size() == 3);
}

TEST_CASE("A refusing stage leaves the catalogue byte for byte as it was", "[hardening][refuse]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  REQUIRE(InProcess(RunTriangulate, {"handrig-triangulate", "--catalog", db.string(), "--session", "hr"}) == 0);
  const std::string c = db.string();
  uint64_t before = HashFile(db);
  std::string out;
  // Each stage's own refusal, after its catalogue opened fine.
  CHECK(Exec("handrig-triangulate", {"--catalog", c, "--session", "hr", "--calibration", "99"}, &out) == 1);
  CHECK(Exec("handrig-fit", {"--catalog", c, "--session", "hr", "--sequence", "nosuch"}, &out) == 1);
  CHECK(Exec("handrig-catalog", {"evaluate", "--catalog", c, "--session", "hr"}, &out) == 1);
  WriteFile(dir / "broken.toml", "[cam_0]\nname = \"cam00\"\nsize = [ 480, 270 ]\n");
  CHECK(Exec("handrig-calibrate",
             {"import", "--catalog", c, "--session", "hr", "--format", "anipose", "--file",
              (dir / "broken.toml").string()},
             &out) == 1);
  WriteCameraCsvs(dir / "strict");
  WriteFile(dir / "strict" / "cam02.csv", ReadFile(dir / "strict" / "cam02.csv") + "7,left,3,NaN,1,1\n");
  CHECK(Exec("handrig-import",
             {"--catalog", c, "--detections", (dir / "strict").string(), "--session", "hr", "--sequence", "strict",
              "--strict", "--quiet"},
             &out) == 1);
  CHECK(HashFile(db) == before);

  // handrig-fit validates the keypoints3d it reads before it registers its models: a row damaged after the
  // open (as in a file over 64 MB, whose rows open does not scan) leaves no model row and the same bytes.
  {
    Catalog catalog(db, OpenMode::kReadWrite);
    REQUIRE(sqlite3_exec(catalog.handle(),
                         "UPDATE keypoints3d SET joints = x'0000' WHERE frame_id = (SELECT min(frame_id) FROM "
                         "keypoints3d); PRAGMA wal_checkpoint(TRUNCATE);",
                         nullptr, nullptr, nullptr) == SQLITE_OK);
    before = HashFile(db);
    const size_t runs = catalog.Runs().size();
    FitStageOptions options;
    options.session = "hr";
    CHECK_THROWS_WITH(FitSession(catalog, options), Catch::Contains("keypoints3d"));
    CHECK(catalog.Models().empty());
    CHECK(catalog.Runs().size() == runs);
    REQUIRE(sqlite3_exec(catalog.handle(), "PRAGMA wal_checkpoint(TRUNCATE)", nullptr, nullptr, nullptr) == SQLITE_OK);
    CHECK(HashFile(db) == before);
  }
}

TEST_CASE("convert-mano: empty arrays, --tips, dtypes name file and key", "[hardening][mano]") {
  TempDir dir;
  const fs::path mano = SourceDir() / "data-samples" / "models" / "handrig_standin_mesh_right.npz";
  std::string out;
  auto convert = [&](const fs::path& npz, const std::vector<std::string>& extra, const std::string& says) {
    std::vector<std::string> args = {"convert-mano", "--npz", npz.string(), "--out", (dir / "out.npz").string()};
    args.insert(args.end(), extra.begin(), extra.end());
    INFO(npz.filename().string() << " " << (extra.empty() ? "" : extra.back()));
    CHECK(Exec("handrig-fit", args, &out) == 1);
    CHECK_THAT(out, Catch::Contains(says));
    CHECK_FALSE(fs::exists(dir / "out.npz"));
  };
  REQUIRE(Exec("handrig-fit", {"convert-mano", "--npz", mano.string(), "--out", (dir / "ok.npz").string()}, &out) == 0);
  convert(mano, {"--tips", "1,2,3,4,99999999999"}, "--tips");
  convert(mano, {"--tips", "1,2,3,4,100000"}, "--tips");
  const auto arrays = ReadNpz(mano);
  auto variant = [&](const std::string& name, const std::function<void(std::map<std::string, NpyArray>&)>& edit) {
    auto a = arrays;
    edit(a);
    WriteNpz(dir / name, a);
    return dir / name;
  };
  convert(variant("empty.npz", [](auto& a) { a["f"] = NpyArray::Int64({0, 3}, {}); }), {}, "'f' is empty");
  convert(variant("empty_template.npz",
                  [](auto& a) {
                    a["v_template"] = NpyArray::Float64({0, 3}, {});
                  }),
          {}, "empty_template.npz: array 'v_template' is empty");
  convert(variant("f2.npz",
                  [](auto& a) {
                    NpyArray& s = a["shapedirs"];
                    s.descr = "<f2";
                    s.data.resize(s.data.size() / 4);
                  }),
          {}, "f2.npz: array 'shapedirs' has dtype '<f2'");
  convert(variant("tips.npz",
                  [](auto& a) {
                    a["tip_vertex_ids"] = NpyArray::Float64({5}, {1, 2, 3, 4, 1e300});
                  }),
          {}, "tips.npz: array 'tip_vertex_ids'");
  convert(variant("faces.npz",
                  [](auto& a) {
                    a["f"] = NpyArray::Int64({1, 3}, {0, 1, 1 << 30});
                  }),
          {}, "faces.npz: array 'f'");
}
