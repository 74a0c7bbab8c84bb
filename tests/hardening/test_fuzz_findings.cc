// What the fuzzers found (docs/hardening.md), each kept as a test with the fuzzer's own input
// (tests/hardening/fuzz-findings/) and, where the input alone cannot show it, a hand-made case.
#include <sqlite3.h>

#include <catch2/catch.hpp>
#include <filesystem>

#include "calibration/formats.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/npy.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {
fs::path Finding(const std::string& name) { return test::SourceDir() / "tests" / "hardening" / "fuzz-findings" / name; }

size_t OpenDescriptors() {
  size_t n = 0;
  for (const auto& e : fs::directory_iterator("/proc/self/fd")) n += e.path().filename() != "";
  return n;
}
}  // namespace

TEST_CASE("fuzz_calibration: OpenCV YAML of odd node kinds or sizes", "[hardening][fuzz]") {
  // The fuzzer's input: a YAML header, then a root that is not a map (OpenCV asserted in operator[]).
  CHECK_THROWS_AS(ReadCalibrationFile(Finding("calibration_yaml_not_a_map.yml"), CalibrationFormat::kOpenCV),
                  InputError);
  // And a matrix header of 51 GB (OpenCV allocated rows x cols before reading the data): refused at once.
  CHECK_THROWS_WITH(ReadCalibrationFile(Finding("calibration_yaml_matrix_header.yml"), CalibrationFormat::kOpenCV),
                    Catch::Contains("K_cam00"));
  // And a file on which OpenCV's parser throws std::length_error while opening.
  CHECK_THROWS_AS(ReadCalibrationFile(Finding("calibration_yaml_open_length_error.yml"), CalibrationFormat::kOpenCV),
                  InputError);
  test::TempDir dir;
  for (const std::string& text :
       {std::string("%YAML:1.0\n- a\n- b\n"), std::string("%YAML:1.0\nnames: [ c ]\nK_c: 3\n"),
        std::string("%YAML:1.0\nnames: [ [ x ] ]\n")}) {
    test::WriteFile(dir / "c.yml", text);
    INFO(text);
    CHECK_THROWS_AS(ReadCalibrationFile(dir / "c.yml", CalibrationFormat::kOpenCV), InputError);
  }
}

TEST_CASE("fuzz_calibration: the inputs OpenCV's YAML parser never returned from are refused, naming the line",
          "[hardening][fuzz]") {
  // OpenCV 4.6's FileStorage spun forever on these; libyaml reads them (calibration/opencv_yaml.h) and each is
  // refused with the file and a line, or read as what it says.
  for (const char* name :
       {"open_opencv_yaml_hang.yml", "open_opencv_yaml_marker_hang.yml", "open_opencv_yaml_hang_unfixed.yml"}) {
    INFO(name);
    CHECK_THROWS_WITH(ReadCalibrationFile(Finding(name), CalibrationFormat::kOpenCV),
                      Catch::Contains(name) && Catch::Contains("line "));
  }
  test::TempDir dir;
  for (const std::string& text : {std::string("%YAML:1.0\n---%:1\n-\n-"), std::string("%YAML:1.0\n---L:1\n--\n-")}) {
    test::WriteFile(dir / "c.yml", text);
    INFO(text);
    CHECK_THROWS_WITH(ReadCalibrationFile(dir / "c.yml", CalibrationFormat::kOpenCV),
                      Catch::Contains("c.yml") && Catch::Contains("line "));
  }
  // A '%' in a value, a comment after the marker, quotes: plain YAML, and the file reads.
  test::WriteFile(dir / "ok.yml",
                  "%YAML:1.0\n---  # written by hand\n# 100% of the views\nnote: \"50%\"\nother: 2 % 3\n"
                  "camera_matrix: !!opencv-matrix\n  rows: 3\n"
                  "  cols: 3\n  dt: d\n  data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\n"
                  "distortion_coefficients: !!opencv-matrix\n  rows: 1\n  cols: 5\n  dt: d\n"
                  "  data: [ 0., 0., 0., 0., 0. ]\nimage_width: 640\nimage_height: 480\n");
  const CalibrationFile file = ReadCalibrationFile(dir / "ok.yml", CalibrationFormat::kOpenCV);
  REQUIRE(file.cameras.size() == 1);
  CHECK(file.cameras[0].intrinsics[0] == 500.0);
}

TEST_CASE("fuzz_catalog_blobs: a blob shorter than one value", "[hardening][fuzz]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const session_id_t s = catalog.AddSession({session_id_t(), "s", "", "synth", "", ""});
  CameraInfo cam;
  cam.session = s;
  cam.name = "cam00";
  cam.width = 640;
  cam.height = 480;
  CameraParameters p;
  p.camera = catalog.AddCamera(cam);
  p.intrinsics = {500, 500, 320, 240};
  p.distortion = {0, 0, 0, 0, 0};
  CalibrationInfo info;
  info.session = s;
  info.method = "test";
  const calibration_id_t c = catalog.AddCalibration(info, {p});
  // What the fuzzer's input did: a 3-byte distortion (no whole f64; the old reader memcpy'd into an empty vector).
  for (const char* blob : {"x'000000'", "x'00000000000000000000'"}) {
    INFO(blob);
    REQUIRE(sqlite3_exec(catalog.handle(), (std::string("UPDATE camera_parameters SET distortion = ") + blob).c_str(),
                         nullptr, nullptr, nullptr) == SQLITE_OK);
    CHECK_THROWS_WITH(catalog.CalibrationCameras(c), Catch::Contains("not a whole number of 8-byte values"));
  }
  CHECK(fs::file_size(Finding("catalog_blobs_short_blob.bin")) > 0);  // the fuzz input, for fuzz_catalog_blobs
}

TEST_CASE("fuzz_npy: a refused .npz frees its archive", "[hardening][fuzz]") {
  const fs::path npz = Finding("npz_member_not_npy.npz");
  CHECK_THROWS_AS(ReadNpz(npz), InputError);
  // LeakSanitizer saw the archive leaked on that refusal; without it, the file descriptor shows it.
  const size_t before = OpenDescriptors();
  for (int i = 0; i < 50; ++i) CHECK_THROWS_AS(ReadNpz(npz), InputError);
  CHECK(OpenDescriptors() == before);
}
