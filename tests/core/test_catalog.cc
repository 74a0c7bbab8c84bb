#include <catch2/catch.hpp>

#include <sys/resource.h>
#include <sys/wait.h>

#include <csignal>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <thread>

#include <sqlite3.h>

#include "core/catalog.h"
#include "core/error.h"
#include "tests/core/catalog_fixture.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

TEST_CASE("a new catalogue has the current schema and every table", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  CHECK(catalog.schema_version() == kCatalogSchemaVersion);
  const auto counts = catalog.TableCounts();
  CHECK(counts.size() == 23);
  for (const auto& [table, n] : counts) CHECK(n == 0);
  CHECK(catalog.Check().problems.empty());
}

TEST_CASE("opening a missing catalogue without create names the file", "[catalog]") {
  test::TempDir dir;
  CHECK_THROWS_WITH(Catalog(dir / "none.db", OpenMode::kReadWrite), Catch::Contains("none.db") && Catch::Contains("init"));
  CHECK_FALSE(fs::exists(dir / "none.db"));
}

TEST_CASE("sessions, cameras, sequences and frames round trip", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  const auto session = catalog.FindSession("s1");
  REQUIRE(session);
  CHECK(session->source == "synth");
  CHECK(!session->created_at.empty());
  const auto cams = catalog.Cameras(small.session);
  REQUIRE(cams.size() == 4);
  CHECK(cams[2].name == "cam2");
  CHECK(cams[2].width == 640);
  const auto seq = catalog.FindSequence("s1_seq");
  REQUIRE(seq);
  CHECK(seq->frame_count == 10);
  const auto frames = catalog.Frames(small.sequence);
  REQUIRE(frames.size() == 10);
  CHECK(frames[3].index == 3);
  CHECK(*frames[3].timestamp_s == Approx(0.1));
  CHECK_THROWS_WITH(catalog.AddSession({session_id_t(), "s1", "", "synth", "", ""}), Catch::Contains("already exists"));
  CHECK_THROWS_WITH(catalog.AddSequence({sequence_id_t(), small.session, "s1_seq", "", 30.0, 0}),
                    Catch::Contains("already exists"));
}

TEST_CASE("user-given names are data, never SQL or paths", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  for (const std::string& bad : std::vector<std::string>{"x'; DROP TABLE sessions; --", "../../etc", "a/b", "", ".hidden", "-rf",
                                std::string(65, 'a'), "tab\tname"}) {
    CHECK_THROWS_AS(catalog.AddSession({session_id_t(), bad, "", "synth", "", ""}), InputError);
  }
  CHECK(catalog.Sessions().empty());
  // Lookups with hostile strings are plain misses.
  CHECK_FALSE(catalog.FindSession("x' OR '1'='1").has_value());
  CHECK_FALSE(catalog.FindSequence("\" OR 1=1 --").has_value());
  CHECK(catalog.TableCounts().size() == 23);
}

TEST_CASE("2D keypoints keep NaN and their source, re-putting replaces only that source", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  std::vector<Keypoints2dRow> rows;
  for (auto f : small.frames)
    for (auto c : small.cameras) rows.push_back({f, c, KeypointSource::kDetector, test::MakePoints(100.0f + c.value)});
  catalog.PutKeypoints2d(rows);
  catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{
      {small.frames[0], small.cameras[1], KeypointSource::kManual, test::MakePoints(5.0f)}});
  auto got = catalog.Keypoints2dOfFrame(small.frames[0]);
  REQUIRE(got.size() == 4);
  CHECK(got[1].points[3] == 100.0f + small.cameras[1].value + 1);
  CHECK(std::isnan(got[1].points[2]));
  CHECK(got[1].points[5] == Approx(0.97f));
  // Re-import of the detector's rows.
  CHECK(catalog.DeleteKeypoints2d(small.sequence, KeypointSource::kDetector) == 40);
  CHECK(catalog.Keypoints2dOfFrame(small.frames[0]).empty());
  const auto manual = catalog.Keypoints2dOfFrame(small.frames[0], KeypointSource::kManual);
  REQUIRE(manual.size() == 1);
  CHECK(manual[0].points[0] == 5.0f);
  CHECK(catalog.Keypoints2dOfSequence(small.sequence, KeypointSource::kManual).size() == 1);
}

TEST_CASE("a failed batch stores nothing of itself and keeps what was stored", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{
      {small.frames[0], small.cameras[0], KeypointSource::kDetector, test::MakePoints(1)}});
  std::vector<Keypoints2dRow> batch;
  for (int i = 1; i < 5; ++i) batch.push_back({small.frames[i], small.cameras[0], KeypointSource::kDetector, test::MakePoints(2)});
  batch.push_back({frame_id_t(99999), small.cameras[0], KeypointSource::kDetector, test::MakePoints(3)});  // no such frame
  CHECK_THROWS_AS(catalog.PutKeypoints2d(batch), InputError);
  CHECK(catalog.Keypoints2dOfSequence(small.sequence, KeypointSource::kDetector).size() == 1);
  // Explicit transactions roll back when not committed.
  {
    auto tx = catalog.Begin();
    catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{
        {small.frames[5], small.cameras[0], KeypointSource::kDetector, test::MakePoints(4)}});
  }
  CHECK(catalog.Keypoints2dOfSequence(small.sequence, KeypointSource::kDetector).size() == 1);
}

TEST_CASE("calibrations are versioned and load as a rig", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  CHECK_THROWS_WITH(catalog.LoadRig(small.session), Catch::Contains("no calibration"));
  std::vector<CameraParameters> params;
  for (auto c : small.cameras) {
    CameraParameters p;
    p.camera = c;
    p.intrinsics = {500.0 + c.value, 501, 320, 240};
    p.distortion = {0.1, -0.01, 0.001, 0.002, 0.0};
    p.cam_from_world = Rigid3d::FromRotationVector({0.1 * c.value, 0.2, -0.1}, {0.1, 0.2, 1.0 + c.value});
    params.push_back(p);
  }
  const auto v1 = catalog.AddCalibration({calibration_id_t(), small.session, 0, "test", 0.3, "", "{}"}, params);
  params[0].intrinsics[0] = 777;
  const auto v2 = catalog.AddCalibration({calibration_id_t(), small.session, 0, "test", 0.2, "", "{}"}, params);
  const auto all = catalog.Calibrations(small.session);
  REQUIRE(all.size() == 2);
  CHECK(all[0].version == 1);
  CHECK(all[1].version == 2);
  CHECK(catalog.LatestCalibration(small.session)->id == v2);
  const Rig latest = catalog.LoadRig(small.session);
  CHECK(latest.cameras[0].fx() == 777);
  const Rig first = catalog.LoadRig(small.session, v1);
  CHECK(first.cameras[0].fx() == 500.0 + small.cameras[0].value);
  CHECK((first.cameras[2].cam_from_world.translation - params[2].cam_from_world.translation).norm() < 1e-15);
  CHECK(first.cameras[2].cam_from_world.rotation.angularDistance(params[2].cam_from_world.rotation) < 1e-12);
  params[1].intrinsics[2] = std::nan("");
  CHECK_THROWS_AS(catalog.AddCalibration({calibration_id_t(), small.session, 0, "bad", {}, "", ""}, params), InputError);
  CHECK(catalog.Calibrations(small.session).size() == 2);
}

TEST_CASE("a calibration's lens model reaches the rig, and a mismatched row is refused", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  std::vector<CameraParameters> params;
  for (size_t i = 0; i < small.cameras.size(); ++i) {
    Camera c;
    c.name = "x";
    c.intrinsics = {500, 501, 320, 240};
    c.model = i == 0 ? LensModel::kRational8 : i == 1 ? LensModel::kFisheye4 : LensModel::kOpenCV5;
    c.distortion = {0.1, -0.01, 0.001, 0.002, 0.003, 0.2, -0.02, 0.004};
    for (int k = NumDistortion(c.model); k < kMaxDistortion; ++k) c.distortion[k] = 0;
    c.cam_from_world = Rigid3d::FromRotationVector({0.1, 0.2, -0.1}, {0.1, 0.2, 1.0 + i});
    params.push_back(ParametersOf(small.cameras[i], c));
  }
  CHECK(params[0].distortion.size() == 8);
  CHECK(params[1].distortion.size() == 4);
  const auto good = catalog.AddCalibration({calibration_id_t(), small.session, 0, "test", 0.3, "", "{}"}, params);
  const Rig rig = catalog.LoadRig(small.session, good);
  CHECK(rig.cameras[0].model == LensModel::kRational8);
  CHECK(rig.cameras[0].distortion[7] == 0.004);
  CHECK(rig.cameras[1].model == LensModel::kFisheye4);
  CHECK(rig.cameras[1].distortion[3] == 0.002);
  CHECK(rig.cameras[1].distortion[4] == 0.0);
  CHECK(rig.cameras[2].model == LensModel::kOpenCV5);
  CHECK(rig.cameras[2].distortion[4] == 0.003);
  // The writer refuses values its model cannot hold, and stores nothing of that calibration.
  auto bad = params;
  bad[1].distortion = {0.1, -0.01, 0.001, 0.002, 0.003};  // five values labelled fisheye4
  CHECK_THROWS_WITH(catalog.AddCalibration({calibration_id_t(), small.session, 0, "test", 0.3, "", "{}"}, bad),
                    Catch::Contains("c.db") && Catch::Contains("fisheye4") && Catch::Contains("5 distortion values"));
  bad = params;
  bad[2].model = "kannala";
  CHECK_THROWS_WITH(catalog.AddCalibration({calibration_id_t(), small.session, 0, "test", 0.3, "", "{}"}, bad),
                    Catch::Contains("kannala"));
  CHECK(catalog.Calibrations(small.session).size() == 1);
  // A row damaged behind the catalogue's back is refused when loaded, naming the file, calibration and camera.
  REQUIRE(test::ExecSql(target, "UPDATE camera_parameters SET model = 'fisheye4' WHERE model = 'opencv8'") == 0);
  CHECK_THROWS_WITH(catalog.LoadRig(small.session, good),
                    Catch::Contains("c.db") && Catch::Contains("fisheye4") && Catch::Contains("8 distortion values"));
}

TEST_CASE("3D joints, view scores, fits, annotations and ground truth round trip", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  Keypoints3dRow k;
  k.frame = small.frames[2];
  for (int i = 0; i < kFrameJoints * 5; ++i) k.joints[i] = 0.001f * i;
  k.flags[3] = kJointMeasured | kJointNeedsReview;
  k.inliers[3] = 0b1011;
  k.method = "robust";
  catalog.PutKeypoints3d(std::vector{k});
  const auto k2 = catalog.Keypoints3dOfFrame(small.frames[2]);
  REQUIRE(k2);
  CHECK(k2->joints == k.joints);
  CHECK(k2->flags == k.flags);
  CHECK(k2->inliers == k.inliers);
  CHECK_FALSE(catalog.Keypoints3dOfFrame(small.frames[3]));

  catalog.PutViewScores(std::vector<ViewScore>{{small.frames[2], small.cameras[0], 0.5, 1.2, 0.1, 0.4, std::nullopt},
                                               {small.frames[2], small.cameras[1], 0.1, 0.7, 0.0, 0.9, 1}});
  const auto vs = catalog.ViewScoresOfFrame(small.frames[2]);
  REQUIRE(vs.size() == 2);
  CHECK(vs[0].rank == 1);  // ranked views first
  CHECK_FALSE(vs[1].rank.has_value());

  HandFitRow fit;
  fit.frame = small.frames[2];
  fit.hand = Hand::kRight;
  fit.params.betas = {0.1f, -0.2f, 0.3f};
  fit.params.hand_pose[44] = 0.5f;
  fit.residual_mm = 1.5;
  fit.converged = true;
  catalog.PutHandFits(std::vector{fit});
  const auto fits = catalog.HandFitsOfSequence(small.sequence);
  REQUIRE(fits.size() == 1);
  CHECK(fits[0].params.betas == fit.params.betas);
  CHECK(fits[0].params.hand_pose[44] == 0.5f);
  CHECK(fits[0].hand == Hand::kRight);

  AnnotationRow a;
  a.frame = small.frames[2];
  a.camera = small.cameras[1];
  a.joint = 41;
  a.annotator = "ana";
  a.action = "move";
  a.before = std::array<float, 3>{1, 2, 0.9f};
  a.after = std::array<float, 3>{3, 4, 1};
  catalog.AddAnnotation(a);
  const auto anns = catalog.AnnotationsOfFrame(small.frames[2]);
  REQUIRE(anns.size() == 1);
  CHECK(anns[0].after->at(1) == 4);
  CHECK(!anns[0].created_at.empty());

  GroundTruthFrame g;
  g.frame = small.frames[1];
  g.joints.fill(0.25f);
  g.hands[0].betas = std::vector<float>(10, 0.1f);
  g.hands[1].betas = std::vector<float>(10, -0.1f);
  g.hands[1].translation = {0.1f, 0.2f, 0.3f};
  catalog.PutGroundTruthFrames(std::vector{g});
  const auto gt = catalog.GroundTruthOfSequence(small.sequence);
  REQUIRE(gt.size() == 1);
  CHECK(gt[0].hands[1].translation[2] == 0.3f);
  CHECK(gt[0].hands[0].betas.size() == 10);
  CHECK(catalog.Check().problems.empty());
}

TEST_CASE("check finds a blob that breaks its contract", "[catalog][backends]") {
  test::TempDir dir;
  const std::string target = test::CatalogTarget(dir);
  Catalog catalog(target, OpenMode::kCreate);
  const auto small = test::FillSmallCatalog(catalog);
  catalog.PutKeypoints2d(std::vector<Keypoints2dRow>{
      {small.frames[0], small.cameras[0], KeypointSource::kDetector, test::MakePoints(1)}});
  REQUIRE(catalog.Check().problems.empty());
  REQUIRE(test::ExecSql(target, test::TestingPostgres() ? "UPDATE keypoints2d SET points = decode(repeat('00', 100), 'hex')"
                                                       : "UPDATE keypoints2d SET points = zeroblob(100)") == 0);
  const auto report = catalog.Check();
  REQUIRE(report.problems.size() == 1);
  CHECK_THAT(report.problems[0], Catch::Contains("keypoints2d.points"));
  CHECK_THROWS_WITH(catalog.Keypoints2dOfFrame(small.frames[0]), Catch::Contains("contract"));
}

namespace {
std::string Bytes(const fs::path& p) { return test::ReadFile(p); }
}  // namespace

TEST_CASE("a file that is not a catalogue is refused and left untouched", "[catalog][safety]") {
  test::TempDir dir;
  const auto text = dir / "notes.db";
  test::WriteFile(text, "these are my notes, not a database\n");
  CHECK_THROWS_WITH(Catalog(text, OpenMode::kCreate), Catch::Contains("notes.db") && Catch::Contains("not a handrig catalogue"));
  CHECK(Bytes(text) == "these are my notes, not a database\n");

  const auto empty = dir / "empty.db";
  test::WriteFile(empty, "");
  CHECK_THROWS_WITH(Catalog(empty, OpenMode::kCreate), Catch::Contains("empty"));
  CHECK(fs::file_size(empty) == 0);

  // Another application's SQLite database.
  const auto other = dir / "other.db";
  REQUIRE(test::Run("sqlite3 " + other.string() + " 'CREATE TABLE t(x); INSERT INTO t VALUES(1);'") == 0);
  const std::string before = Bytes(other);
  CHECK_THROWS_WITH(Catalog(other, OpenMode::kReadWrite), Catch::Contains("not a handrig catalogue"));
  CHECK(Bytes(other) == before);
}

TEST_CASE("a catalogue of a newer schema is refused and left untouched", "[catalog][safety]") {
  test::TempDir dir;
  const auto path = dir / "future.db";
  { Catalog c(path, OpenMode::kCreate); }
  REQUIRE(test::Run("sqlite3 " + path.string() + " 'PRAGMA user_version=7; PRAGMA journal_mode=DELETE;'") == 0);
  const std::string before = Bytes(path);
  CHECK_THROWS_WITH(Catalog(path, OpenMode::kReadWrite), Catch::Contains("v7") && Catch::Contains("newer"));
  CHECK(Bytes(path) == before);
}

TEST_CASE("a corrupt or truncated catalogue is refused and left untouched", "[catalog][safety]") {
  test::TempDir dir;
  const auto path = dir / "c.db";
  {
    Catalog catalog(path, OpenMode::kCreate);
    const auto small = test::FillSmallCatalog(catalog, 8, 200);
    std::vector<Keypoints2dRow> rows;
    for (auto f : small.frames)
      for (auto c : small.cameras) rows.push_back({f, c, KeypointSource::kDetector, test::MakePoints(1)});
    catalog.PutKeypoints2d(rows);
  }
  REQUIRE_FALSE(fs::exists(path.string() + "-wal"));
  const std::string good = Bytes(path);
  REQUIRE(good.size() > 100000);

  SECTION("garbage in the middle") {
    std::string bad = good;
    for (size_t i = 40000; i < 60000; ++i) bad[i] = static_cast<char>(i * 31);
    test::WriteFile(path, bad);
    CHECK_THROWS_WITH(Catalog(path, OpenMode::kReadWrite), Catch::Contains("corrupt"));
    CHECK(Bytes(path) == bad);
  }
  SECTION("truncated") {
    const std::string bad = good.substr(0, good.size() / 2);
    test::WriteFile(path, bad);
    CHECK_THROWS_WITH(Catalog(path, OpenMode::kReadWrite), Catch::Contains("corrupt"));
    CHECK(Bytes(path) == bad);
  }
  SECTION("damaged header") {
    std::string bad = good;
    bad[3] = 'X';
    test::WriteFile(path, bad);
    CHECK_THROWS_WITH(Catalog(path, OpenMode::kReadWrite), Catch::Contains("not a handrig catalogue"));
    CHECK(Bytes(path) == bad);
  }
}

TEST_CASE("a read-only open never writes", "[catalog][safety]") {
  test::TempDir dir;
  const auto path = dir / "c.db";
  {
    Catalog catalog(path, OpenMode::kCreate);
    test::FillSmallCatalog(catalog);
  }
  const std::string before = Bytes(path);
  {
    Catalog ro(path, OpenMode::kReadOnly);
    CHECK(ro.Sessions().size() == 1);
    CHECK_THROWS_AS(ro.AddSession({session_id_t(), "s2", "", "synth", "", ""}), InputError);
  }
  CHECK(Bytes(path) == before);
}

TEST_CASE("a reader in another process sees whole transactions while a writer writes", "[catalog][concurrency]") {
  test::TempDir dir;
  const auto path = dir / "c.db";
  constexpr int kCameras = 50, kFrames = 120;
  std::vector<frame_id_t> frames;
  std::vector<camera_id_t> cameras;
  sequence_id_t small_sequence;
  {
    Catalog catalog(path, OpenMode::kCreate);
    const auto small = test::FillSmallCatalog(catalog, kCameras, kFrames);
    small_sequence = small.sequence;
    frames = small.frames;
    cameras = small.cameras;
  }
  const pid_t child = fork();
  REQUIRE(child >= 0);
  if (child == 0) {
    // Writer: one transaction per frame with all 50 views.
    int rc = 0;
    try {
      Catalog writer(path, OpenMode::kReadWrite);
      for (auto f : frames) {
        std::vector<Keypoints2dRow> rows;
        for (auto c : cameras) rows.push_back({f, c, KeypointSource::kDetector, test::MakePoints(static_cast<float>(f.value))});
        writer.PutKeypoints2d(rows);
        usleep(2000);
      }
    } catch (...) {
      rc = 3;
    }
    _exit(rc);
  }
  Catalog reader(path, OpenMode::kReadOnly);
  int partial = 0, observations = 0;
  size_t last_total = 0;
  bool went_backwards = false;
  int status = 0;
  while (waitpid(child, &status, WNOHANG) == 0) {
    auto tx_free_total = reader.Keypoints2dOfSequence(small_sequence,
                                                      KeypointSource::kDetector);
    if (tx_free_total.size() % kCameras != 0) ++partial;
    if (tx_free_total.size() < last_total) went_backwards = true;
    last_total = tx_free_total.size();
    for (auto f : {frames[kFrames / 3], frames[kFrames / 2]}) {
      const auto rows = reader.Keypoints2dOfFrame(f);
      if (!rows.empty() && rows.size() != kCameras) ++partial;
      for (const auto& r : rows)
        if (r.points[0] != static_cast<float>(f.value)) ++partial;
    }
    ++observations;
  }
  REQUIRE(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 0);
  CHECK(observations > 5);
  CHECK(partial == 0);
  CHECK_FALSE(went_backwards);
  CHECK(reader.Keypoints2dOfSequence(small_sequence, KeypointSource::kDetector).size() == kCameras * kFrames);
}

TEST_CASE("a write that runs out of space fails clearly and keeps what was stored", "[catalog][safety]") {
  test::TempDir dir;
  const auto path = dir / "c.db";
  sequence_id_t sequence;
  {
    Catalog catalog(path, OpenMode::kCreate);
    const auto small = test::FillSmallCatalog(catalog, 50, 400);
    sequence = small.sequence;
    std::vector<Keypoints2dRow> rows;
    for (auto c : small.cameras) rows.push_back({small.frames[0], c, KeypointSource::kDetector, test::MakePoints(1)});
    catalog.PutKeypoints2d(rows);
  }
  // A child process whose files may not grow past a limit: the next big batch fails as a full disk would.
  const pid_t child = fork();
  REQUIRE(child >= 0);
  if (child == 0) {
    int rc = 10;
    try {
      signal(SIGXFSZ, SIG_IGN);
      Catalog catalog(path, OpenMode::kReadWrite);
      const auto frames = catalog.Frames(sequence);
      const auto cams = catalog.Cameras(catalog.FindSession("s1")->id);
      const rlimit limit{static_cast<rlim_t>(fs::file_size(path) + (1 << 20)),
                         static_cast<rlim_t>(fs::file_size(path) + (1 << 20))};
      setrlimit(RLIMIT_FSIZE, &limit);
      std::vector<Keypoints2dRow> rows;
      for (size_t f = 1; f < frames.size(); ++f)
        for (const auto& c : cams) rows.push_back({frames[f].id, c.id, KeypointSource::kDetector, test::MakePoints(2)});
      catalog.PutKeypoints2d(rows);  // ~10 MB: must fail
      rc = 11;
    } catch (const InputError& e) {
      const std::string what = e.what();
      rc = what.find("c.db") != std::string::npos ? 0 : 12;
    } catch (...) {
      rc = 13;
    }
    _exit(rc);
  }
  int status = 0;
  waitpid(child, &status, 0);
  REQUIRE(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 0);
  Catalog after(path, OpenMode::kReadWrite);
  CHECK(after.Keypoints2dOfSequence(sequence, KeypointSource::kDetector).size() == 50);
  CHECK(after.Check().problems.empty());
}
