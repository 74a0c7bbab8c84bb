#include <catch2/catch.hpp>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>

#include "core/catalog.h"
#include "core/catalog_import.h"
#include "core/catalog_keypoints.h"
#include "core/error.h"
#include "tests/test_util.h"
#include "tests/triangulation/detection_writers.h"
#include "tests/triangulation/session_fixture.h"
#include "triangulation/import_stage.h"
#include "triangulation/json_scan.h"

namespace handrig {
namespace {

namespace fs = std::filesystem;
using test::TempDir;

int Import(const std::vector<std::string>& args) {
  std::vector<std::string> all = {"handrig-import", "--quiet", "--log-level", "off"};
  all.insert(all.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : all) argv.push_back(a.data());
  return RunImport(static_cast<int>(argv.size()), argv.data());
}

nlohmann::json ReadJson(const fs::path& p) { return nlohmann::json::parse(test::ReadFile(p)); }

// Hands either complete or absent (Mediapipe always reports 21 landmarks); no outliers needed here.
test::NoiseModel ImportNoise() {
  test::NoiseModel m;
  m.outlier_view_rate = 0;
  m.swap_rate = 0;
  m.miss_rate = 0.2;
  return m;
}

struct Fixture {
  TempDir dir;
  fs::path db = dir / "c.db";
  test::SyntheticSession s;
  Fixture(int cameras = 6, int frames = 8) {
    Catalog catalog(db, OpenMode::kCreate);
    s = test::MakeSyntheticSession(catalog, "imp", cameras, frames, ImportNoise(), 3);
    // Joints outside an image are absent in MakeView; keep only views whose hands are complete or absent.
    for (auto& frame : s.views)
      for (auto& v : frame)
        for (int h = 0; h < kHands; ++h) {
          bool complete = true;
          for (int j = 0; j < kJointsPerHand; ++j) complete &= std::isfinite(v.points[(h * kJointsPerHand + j) * 3]);
          if (!complete)
            for (int j = 0; j < kJointsPerHand * 3; ++j) v.points[h * kJointsPerHand * 3 + j] = NAN;
        }
  }
  const Camera& cam(int c) const { return s.rig.cameras[c]; }
  template <typename F>
  void WriteFrameFiles(const fs::path& root, F make) const {
    for (size_t c = 0; c < s.cameras.size(); ++c) {
      fs::create_directories(root / cam(c).name);
      for (size_t f = 0; f < s.frames.size(); ++f)
        test::WriteFile(root / cam(c).name / fmt::format("{:06d}.json", f), make(s.views[f][c].points, c, f));
    }
  }
  std::vector<Keypoints2dRow> Rows(KeypointSource source = KeypointSource::kDetector) const {
    Catalog catalog(db, OpenMode::kReadOnly);
    return catalog.Keypoints2dOfSequence(s.sequence, source);
  }
  void CheckRowsMatch(const std::vector<Keypoints2dRow>& rows) const {
    REQUIRE(rows.size() == s.frames.size() * s.cameras.size());
    for (const auto& r : rows) {
      const size_t f = r.frame.value - s.frames[0].value, c = r.camera.value - s.cameras[0].value;
      REQUIRE(std::memcmp(r.points.data(), s.views[f][c].points.data(), sizeof(Keypoints2d)) == 0);
    }
  }
};

bool SameRows(const std::vector<Keypoints2dRow>& a, const std::vector<Keypoints2dRow>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i)
    if (a[i].frame != b[i].frame || a[i].camera != b[i].camera ||
        std::memcmp(a[i].points.data(), b[i].points.data(), sizeof(Keypoints2d)) != 0)
      return false;
  return true;
}

TEST_CASE("import: Mediapipe legacy, Tasks, OpenPose, CSV and JSON Lines give identical rows", "[import]") {
  Fixture fx;
  const auto& s = fx.s;
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  fx.WriteFrameFiles(fx.dir / "mp", [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h); });
  fx.WriteFrameFiles(fx.dir / "tasks", [&](const Keypoints2d& p, size_t, size_t) { return test::TasksJson(p, w, h); });
  fx.WriteFrameFiles(fx.dir / "op", [&](const Keypoints2d& p, size_t, size_t) { return test::OpenPoseJson(p); });
  fs::create_directories(fx.dir / "csv");
  fs::create_directories(fx.dir / "jsonl");
  for (size_t c = 0; c < s.cameras.size(); ++c) {
    std::string csv = std::string(kCsvHeader) + "\n", jsonl;
    for (size_t f = 0; f < s.frames.size(); ++f) {
      csv += test::CsvRows(s.views[f][c].points, f);
      std::string line = test::MediapipeJson(s.views[f][c].points, w, h, false, true, fmt::format("\"frame\": {}", f));
      std::erase(line, '\n');
      jsonl += line + "\n";
    }
    test::WriteFile(fx.dir / "csv" / (fx.cam(c).name + ".csv"), csv);
    test::WriteFile(fx.dir / "jsonl" / (fx.cam(c).name + ".jsonl"), jsonl);
  }
  std::vector<Keypoints2dRow> first;
  for (const char* folder : {"mp", "tasks", "op", "csv", "jsonl"}) {
    INFO(folder);
    const auto summary = fx.dir / (std::string(folder) + ".json");
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / folder).string(), "--session", "imp",
                    "--summary-json", summary.string()}) == 0);
    const auto j = ReadJson(summary);
    CHECK(j["malformed"] == 0);
    CHECK(j["rows_stored"] == s.frames.size() * s.cameras.size());
    CHECK(j["confidence_source"] == "per-landmark");
    const auto rows = fx.Rows();
    fx.CheckRowsMatch(rows);
    if (first.empty()) first = rows;
    CHECK(SameRows(rows, first));
  }
  Catalog catalog(fx.db, OpenMode::kReadOnly);
  int imports = 0;
  for (const auto& r : catalog.Runs()) imports += r.stage == "import";
  CHECK(imports == 5);
}

TEST_CASE("import: JSON numbers are read exactly as std::from_chars reads them", "[import]") {
  // The fast path (short mantissas, small exponents) and the fallback must agree bit for bit.
  std::vector<std::string> numbers = {"0",
                                      "-0",
                                      "1",
                                      "-1",
                                      "0.5",
                                      "0.4567891",
                                      "1920",
                                      "1e3",
                                      "1E-3",
                                      "2.5e+2",
                                      "0.0000001",
                                      "123456789012345678",
                                      "9007199254740993",
                                      "0.30000000000000004",
                                      "1.7976931348623157e308",
                                      "4.9e-324",
                                      "1e23",
                                      "1e-23",
                                      "0.1234567890123456789",
                                      "-12.75e-5",
                                      "0.00"};
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-2, 2);
  for (int i = 0; i < 2000; ++i) {
    numbers.push_back(fmt::format("{:.7f}", u(rng)));
    numbers.push_back(fmt::format("{:.17g}", u(rng)));
    numbers.push_back(fmt::format("{:.4e}", u(rng) * 1e6));
  }
  JsonDocument doc;
  std::string error;
  for (const auto& n : numbers) {
    INFO(n);
    const std::string text = "[" + n + "]";
    REQUIRE(doc.Parse(text, &error));
    double want = 0;
    std::from_chars(n.data(), n.data() + n.size(), want);
    const double got = doc.node(doc.root().first).number;
    CHECK(std::memcmp(&got, &want, sizeof(double)) == 0);
  }
  for (const char* bad : {"[-]", "[1e]", "[.5]", "[1.5e+]", "[--1]"}) {
    INFO(bad);
    CHECK_FALSE(doc.Parse(bad, &error));
  }
}

TEST_CASE("import: JSON Lines blocks: lines longer than a read, CRLF, blank lines, no final newline", "[import]") {
  Fixture fx(4, 8);
  const auto& s = fx.s;
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  fs::create_directories(fx.dir / "jsonl");
  for (size_t c = 0; c < s.cameras.size(); ++c) {
    std::string jsonl;
    for (size_t f = 0; f < s.frames.size(); ++f) {
      std::string line = test::MediapipeJson(s.views[f][c].points, w, h, false, true, fmt::format("\"frame\": {}", f));
      std::erase(line, '\n');
      // Whitespace padding of 40 to 300 kB: lines that span several of the reader's blocks.
      line.insert(1, std::string(40000 + 37000 * ((f + c) % 8), ' '));
      jsonl += line + (f % 3 == 1 ? "\r\n" : "\n");
      if (f == 4) jsonl += "\n  \n";
    }
    jsonl.pop_back();  // the last line has no newline
    test::WriteFile(fx.dir / "jsonl" / (fx.cam(c).name + ".jsonl"), jsonl);
  }
  for (const char* batch : {"1", "3", "256"}) {
    INFO(batch);
    const auto summary = fx.dir / "s.json";
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "jsonl").string(), "--session", "imp",
                    "--batch-frames", batch, "--summary-json", summary.string()}) == 0);
    const auto j = ReadJson(summary);
    CHECK(j["malformed"] == 0);
    CHECK(j["detections"] == s.frames.size() * s.cameras.size());
    fx.CheckRowsMatch(fx.Rows());
  }
}

TEST_CASE("import: mirrored handedness, hand-score fallback and the cross-view handedness check", "[import]") {
  Fixture fx(8, 10);
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  // The whole rig written in the mirrored convention: --handedness mirrored gives the subject's hands.
  fx.WriteFrameFiles(fx.dir / "mirrored",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h, true); });
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "mirrored").string(), "--session", "imp",
                  "--handedness", "mirrored"}) == 0);
  fx.CheckRowsMatch(fx.Rows());

  // One camera mirrored, the others not: the check across views names it.
  fx.WriteFrameFiles(fx.dir / "one",
                     [&](const Keypoints2d& p, size_t c, size_t) { return test::MediapipeJson(p, w, h, c == 2); });
  const auto summary = fx.dir / "one.json";
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "one").string(), "--session", "imp",
                  "--handedness-check-every", "1", "--summary-json", summary.string()}) == 0);
  const auto j = ReadJson(summary);
  INFO(j.dump(1));
  CHECK(j["handedness_check"]["cameras_mostly_swapped"] == nlohmann::json::array({"cam02"}));
  CHECK(j["handedness_check"]["inconsistent_views"].get<int>() >= 8);
  CHECK(j["handedness_check"]["every_nth_frame"] == 1);
  const int64_t all_checked = j["handedness_check"]["checked_views"].get<int64_t>();
  // A cap on the checked frames widens the stride (10 frames, at most 5 checked: every 2nd) and still finds it.
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "one").string(), "--session", "imp",
                  "--handedness-check-every", "1", "--handedness-check-frames", "5", "--summary-json",
                  summary.string()}) == 0);
  const auto capped = ReadJson(summary)["handedness_check"];
  CHECK(capped["every_nth_frame"] == 2);
  CHECK(capped["checked_views"].get<int64_t>() < all_checked);
  CHECK(capped["checked_views"].get<int64_t>() > 0);
  CHECK(capped["cameras_mostly_swapped"] == nlohmann::json::array({"cam02"}));

  // No per-landmark visibility: every landmark takes the hand's score.
  fx.WriteFrameFiles(fx.dir / "score",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h, false, false); });
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "score").string(), "--session", "imp",
                  "--summary-json", summary.string()}) == 0);
  CHECK(ReadJson(summary)["confidence_source"] == "hand score");
  for (const auto& r : fx.Rows())
    for (int j2 = 0; j2 < kFrameJoints; ++j2)
      if (std::isfinite(r.points[j2 * 3])) REQUIRE(r.points[j2 * 3 + 2] == 0.97f);
}

TEST_CASE("import: MediaPipe Tasks for the web (visibility 0 on every landmark): the handedness score, triangulated",
          "[import]") {
  Fixture fx(6, 8);
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  fx.WriteFrameFiles(fx.dir / "web",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::TasksWebJson(p, w, h, 0.96); });
  const auto summary = fx.dir / "s.json";
  std::string out;
  REQUIRE(test::Run((test::BinDir() / "handrig-import").string() + " --quiet --catalog " + fx.db.string() +
                        " --session imp --detections " + (fx.dir / "web").string() + " --summary-json " +
                        summary.string(),
                    &out) == 0);
  INFO(out);
  const auto j = ReadJson(summary);
  CHECK(j["malformed"] == 0);
  CHECK(j["formats"] == nlohmann::json{{"tasks", fx.s.frames.size() * fx.s.cameras.size()}});
  CHECK(j["confidence_source"] == "hand score");
  CHECK(j["hands"].get<int>() > 0);
  CHECK(j["zero_confidence_hands"] == j["hands"]);
  CHECK(out.find(fmt::format("{} hands had visibility/presence 0 on every landmark", j["hands"].get<int>())) !=
        std::string::npos);
  const auto rows = fx.Rows();
  REQUIRE(rows.size() == fx.s.frames.size() * fx.s.cameras.size());
  for (const auto& r : rows) {
    const auto& want = fx.s.views[r.frame.value - fx.s.frames[0].value][r.camera.value - fx.s.cameras[0].value];
    for (int k = 0; k < kFrameJoints; ++k) {
      REQUIRE(std::isfinite(r.points[k * 3]) == std::isfinite(want.points[k * 3]));
      if (!std::isfinite(want.points[k * 3])) continue;
      REQUIRE(r.points[k * 3] == want.points[k * 3]);
      REQUIRE(r.points[k * 3 + 2] == 0.96f);
    }
  }
  // The 0.95 filter keeps them: triangulation measures the joints.
  const auto tri = fx.dir / "t.json";
  REQUIRE(test::Run((test::BinDir() / "handrig-triangulate").string() + " --quiet --catalog " + fx.db.string() +
                        " --session imp --summary-json " + tri.string(),
                    &out) == 0);
  const auto t = ReadJson(tri);
  INFO(t.dump(1));
  CHECK(t["confidence_filter"]["dropped"] == 0);
  CHECK(t["joints_measured"].get<int64_t>() > t["joints"].get<int64_t>() / 2);
}

TEST_CASE("import: MediaPipe's legacy web solution (@mediapipe/hands) gives the rows of the legacy Python one",
          "[import]") {
  Fixture fx;
  const auto& s = fx.s;
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  const size_t all = s.frames.size() * s.cameras.size();
  fx.WriteFrameFiles(fx.dir / "web",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeWebJson(p, w, h); });
  fx.WriteFrameFiles(fx.dir / "names", [&](const Keypoints2d& p, size_t, size_t) {
    return test::MediapipeWebJson(p, w, h, false, true, true);
  });
  fx.WriteFrameFiles(fx.dir / "mirrored",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeWebJson(p, w, h, true); });
  fs::create_directories(fx.dir / "jsonl");
  for (size_t c = 0; c < s.cameras.size(); ++c) {
    std::string jsonl;  // JSON.stringify per frame, one line each: line n is frame n-1
    for (size_t f = 0; f < s.frames.size(); ++f) jsonl += test::MediapipeWebJson(s.views[f][c].points, w, h) + "\n";
    test::WriteFile(fx.dir / "jsonl" / (fx.cam(c).name + ".jsonl"), jsonl);
  }
  for (const char* folder : {"web", "names", "mirrored", "jsonl"}) {
    INFO(folder);
    const auto summary = fx.dir / (std::string(folder) + ".json");
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / folder).string(), "--session", "imp",
                    "--handedness", folder == std::string("mirrored") ? "mirrored" : "subject", "--summary-json",
                    summary.string()}) == 0);
    const auto j = ReadJson(summary);
    CHECK(j["malformed"] == 0);
    CHECK(j["formats"] == nlohmann::json{{"mediapipe", all}});
    CHECK(j["confidence_source"] == "per-landmark");
    fx.CheckRowsMatch(fx.Rows());
  }
  // Without the optional visibility: the hands' scores.
  fx.WriteFrameFiles(fx.dir / "scores", [&](const Keypoints2d& p, size_t, size_t) {
    return test::MediapipeWebJson(p, w, h, false, false);
  });
  const auto summary = fx.dir / "scores.json";
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "scores").string(), "--session", "imp",
                  "--summary-json", summary.string()}) == 0);
  CHECK(ReadJson(summary)["confidence_source"] == "hand score");
  CHECK(ReadJson(summary)["zero_confidence_hands"] == 0);
  for (const auto& r : fx.Rows())
    for (int k = 0; k < kFrameJoints; ++k)
      if (std::isfinite(r.points[k * 3])) REQUIRE(r.points[k * 3 + 2] == 0.97f);
}

TEST_CASE("import: re-import replaces the detector's rows and never touches manual ones", "[import]") {
  Fixture fx;
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  fx.WriteFrameFiles(fx.dir / "mp", [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h); });
  {
    Catalog catalog(fx.db, OpenMode::kReadWrite);
    Keypoints2d manual;
    manual.fill(1.5f);
    catalog.PutKeypoints2d(
        std::vector<Keypoints2dRow>{{fx.s.frames[1], fx.s.cameras[2], KeypointSource::kManual, manual}});
    // A stale detector row from an earlier import that the new files no longer have.
    std::vector<FrameInfo> extra = {{frame_id_t(), fx.s.sequence, 100, 100 / 30.0, false}};
    const auto id = catalog.AddFrames(extra)[0];
    catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{{id, fx.s.cameras[0], KeypointSource::kDetector, manual}});
  }
  for (int round = 0; round < 2; ++round)
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "mp").string(), "--session", "imp"}) == 0);
  CHECK(fx.Rows().size() == fx.s.frames.size() * fx.s.cameras.size());
  const auto manual = fx.Rows(KeypointSource::kManual);
  REQUIRE(manual.size() == 1u);
  CHECK(manual[0].points[0] == 1.5f);
}

TEST_CASE("import: the bulk store is one transaction and leaves the foreign-key checks on", "[import]") {
  Fixture fx;
  Catalog catalog(fx.db, OpenMode::kReadWrite);
  Keypoints2d p;
  p.fill(2.5f);
  const std::vector<Keypoints2dRow> good = {{fx.s.frames[0], fx.s.cameras[0], KeypointSource::kDetector, p},
                                            {fx.s.frames[1], fx.s.cameras[1], KeypointSource::kDetector, p}};
  CHECK(BulkPutKeypoints2d(catalog, good, std::nullopt, KeypointSource::kDetector) == 0);
  CHECK(CountKeypoints2d(catalog, fx.s.sequence, KeypointSource::kDetector) == 2);
  // A row that breaks a constraint: the whole call is rolled back, the earlier rows stay, nothing new is stored.
  std::vector<Keypoints2dRow> bad = {{fx.s.frames[2], fx.s.cameras[0], KeypointSource::kDetector, p},
                                     {fx.s.frames[3], fx.s.cameras[0], static_cast<KeypointSource>(7), p}};
  CHECK_THROWS(BulkPutKeypoints2d(catalog, bad, fx.s.sequence, KeypointSource::kDetector));
  CHECK(CountKeypoints2d(catalog, fx.s.sequence, KeypointSource::kDetector) == 2);
  // Replacing deletes the sequence's detector rows in the same transaction.
  CHECK(BulkPutKeypoints2d(catalog, std::span(good).first(1), fx.s.sequence, KeypointSource::kDetector) == 2);
  CHECK(CountKeypoints2d(catalog, fx.s.sequence, KeypointSource::kDetector) == 1);
  // The foreign keys are checked again afterwards: a row for a frame that does not exist is refused.
  const std::vector<Keypoints2dRow> orphan = {{frame_id_t(987654), fx.s.cameras[0], KeypointSource::kDetector, p}};
  CHECK_THROWS_AS(catalog.PutKeypoints2d(orphan), InputError);
}

TEST_CASE("import: a session folder as handrig-synth writes it, frames matched by timestamp", "[import]") {
  Fixture fx(4, 6);
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  const fs::path session = fx.dir / "session";
  fs::create_directories(session);
  std::string toml = "[session]\nname = \"imp\"\nsource = \"synth\"\nfps = 30.0\nsequences = [\"imp_seq\"]\n";
  for (int c = 0; c < 4; ++c)
    toml += fmt::format("[[cameras]]\nname = \"{}\"\nwidth = {}\nheight = {}\n", fx.cam(c).name, w, h);
  test::WriteFile(session / "session.toml", toml);
  fx.WriteFrameFiles(session / "detections",
                     [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h); });
  REQUIRE(Import({"--catalog", fx.db.string(), "--input", session.string()}) == 0);
  fx.CheckRowsMatch(fx.Rows());

  // JSON Lines with Tasks-style timestamps in milliseconds, a little jitter, and no frame numbers.
  fs::create_directories(fx.dir / "ts");
  for (int c = 0; c < 4; ++c) {
    std::string jsonl;
    for (size_t f = 0; f < fx.s.frames.size(); ++f) {
      std::string line = test::MediapipeJson(fx.s.views[f][c].points, w, h, false, true,
                                             fmt::format("\"timestamp_ms\": {:.3f}", f * 1000.0 / 30 + 4.0));
      std::erase(line, '\n');
      jsonl += line + "\n";
    }
    test::WriteFile(fx.dir / "ts" / (fx.cam(c).name + ".jsonl"), jsonl);
  }
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", (fx.dir / "ts").string(), "--session", "imp", "--match",
                  "timestamp"}) == 0);
  fx.CheckRowsMatch(fx.Rows());
}

TEST_CASE("import: per-frame folders: other files ignored, links followed, a name that is not a frame refused",
          "[import]") {
  Fixture fx(3, 4);
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  const fs::path dir = fx.dir / "det";
  fx.WriteFrameFiles(dir, [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h); });
  test::WriteFile(dir / "cam00" / "notes.txt", "not a detection");
  test::WriteFile(dir / "cam00" / ".json", "{");       // no stem: not a frame file
  fs::create_directories(dir / "cam00" / "old.json");  // a folder, not a file
  // A frame file that is a link to one elsewhere.
  fs::rename(dir / "cam01" / "000003.json", fx.dir / "elsewhere.json");
  fs::create_symlink(fx.dir / "elsewhere.json", dir / "cam01" / "000003.json");
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", dir.string(), "--session", "imp"}) == 0);
  fx.CheckRowsMatch(fx.Rows());
  test::WriteFile(dir / "cam02" / "frame7.json", "{}");
  std::string out;
  CHECK(test::Run((test::BinDir() / "handrig-import").string() + " --quiet --catalog " + fx.db.string() +
                      " --session imp --detections " + dir.string(),
                  &out) == 1);
  INFO(out);
  CHECK(out.find("frame7.json: the file name is not a frame number") != std::string::npos);
}

TEST_CASE("import: truncated JSON, NaN, unknown camera, frames out of range: clear errors, nothing half-stored",
          "[import]") {
  Fixture fx(3, 4);
  const int w = fx.cam(0).width, h = fx.cam(0).height;
  const fs::path good = fx.dir / "good";
  fx.WriteFrameFiles(good, [&](const Keypoints2d& p, size_t, size_t) { return test::MediapipeJson(p, w, h); });
  REQUIRE(Import({"--catalog", fx.db.string(), "--detections", good.string(), "--session", "imp"}) == 0);
  const auto before = fx.Rows();

  auto copy = [&](const std::string& name) {
    const fs::path d = fx.dir / name;
    fs::copy(good, d, fs::copy_options::recursive);
    return d;
  };
  std::string text;
  // Truncated file.
  const fs::path trunc = copy("trunc");
  text = test::ReadFile(trunc / "cam01" / "000002.json");
  test::WriteFile(trunc / "cam01" / "000002.json", text.substr(0, text.size() / 2));
  // NaN coordinate, written the way Python's json module writes it.
  const fs::path nan = copy("nan");
  {
    Keypoints2d p = fx.s.views[1][0].points;
    for (int k = 0; k < kFrameJoints * 3; ++k) p[k] = k % 3 == 2 ? 0.99f : 100.0f + k;  // both hands present
    std::string j = test::MediapipeJson(p, w, h);
    const size_t at = j.find("\"x\": ", j.find("\"x\": ") + 1);
    j.replace(at + 5, j.find(',', at) - at - 5, "NaN");
    test::WriteFile(nan / "cam00" / "000001.json", j);
  }
  // A frame the sequence does not have.
  const fs::path range = copy("range");
  test::WriteFile(range / "cam02" / "000099.json", test::ReadFile(good / "cam02" / "000000.json"));
  // An object of no known layout (a detector's own keys): never an empty frame.
  const fs::path layout = copy("layout");
  test::WriteFile(layout / "cam01" / "000002.json", "{\"image\":{},\"hands\":[{\"keypoints\":[]}]}");
  // A camera the session does not have.
  const fs::path unknown = copy("unknown");
  fs::create_directories(unknown / "cam77");
  test::WriteFile(unknown / "cam77" / "000000.json", "{}");

  for (const auto& [dir, expect] : std::vector<std::pair<fs::path, std::string>>{
           {trunc, "000002.json: line 1, column"},
           {nan, "multi_hand_landmarks[0].landmark[1].x: NaN is not a finite"},
           {range, "frame 99 is not in sequence 'imp_seq' (frames 0..3)"},
           {layout, "000002.json: no known detection layout: the object's keys are \"image\", \"hands\""}}) {
    INFO(dir.string());
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", good.string(), "--session", "imp"}) == 0);
    // Strict: exit 1, the message names the file and the problem, and nothing changed.
    std::string out;
    const std::string cmd = (test::BinDir() / "handrig-import").string() + " --quiet --strict --catalog " +
                            fx.db.string() + " --session imp --detections " + dir.string();
    CHECK(test::Run(cmd, &out) == 1);
    INFO(out);
    CHECK(out.find(expect) != std::string::npos);
    CHECK(out.find("nothing was stored") != std::string::npos);
    CHECK(SameRows(fx.Rows(), before));
    // Lenient: skipped and counted, everything else stored.
    const auto summary = fx.dir / "s.json";
    REQUIRE(Import({"--catalog", fx.db.string(), "--detections", dir.string(), "--session", "imp", "--summary-json",
                    summary.string()}) == 0);
    const auto j = ReadJson(summary);
    CHECK(j["malformed"].get<int>() + j["out_of_range"].get<int>() == 1);
    CHECK(j["skipped"][0].get<std::string>().find(expect) != std::string::npos);
    CHECK(j["rows_stored"].get<size_t>() == before.size() - (dir == range ? 0 : 1));
  }
  std::string out;
  CHECK(test::Run((test::BinDir() / "handrig-import").string() + " --quiet --catalog " + fx.db.string() +
                      " --session imp --detections " + unknown.string(),
                  &out) == 1);
  CHECK(out.find("unknown camera 'cam77'") != std::string::npos);
  CHECK(Import({"--catalog", fx.db.string(), "--detections", good.string(), "--session", "nope"}) == 1);
  CHECK(Import({"--catalog", fx.db.string(), "--detections", good.string()}) == 1);  // no --session
  CHECK(Import({"--catalog", fx.db.string(), "--input", good.string()}) == 1);       // no session.toml
}

}  // namespace
}  // namespace handrig
