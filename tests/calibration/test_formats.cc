// Calibration files: round trips through anipose, Pose2Sim and OpenCV YAML; malformed files are refused.
#include <catch2/catch.hpp>

#include <random>

#include "calibration/formats.h"
#include "capture/synth/virtual_rig.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

CalibrationFile SampleFile(bool with_k3 = true) {
  DomeRigOptions o;
  o.num_cameras = 5;
  o.seed = 21;
  CalibrationFile file;
  for (const auto& c : MakeDomeRig(o).cameras) {
    CalibratedCamera cc = FromCoreCamera(c);
    cc.rms_px = 0.123456789012345;
    if (!with_k3) cc.distortion[4] = 0;
    file.cameras.push_back(cc);
  }
  file.error_px = 0.2345678901234567;
  return file;
}

void CheckSame(const CalibrationFile& a, const CalibrationFile& b) {
  REQUIRE(a.cameras.size() == b.cameras.size());
  for (size_t i = 0; i < a.cameras.size(); ++i) {
    const auto& x = a.cameras[i];
    const auto& y = b.cameras[i];
    INFO(x.name);
    CHECK(x.name == y.name);
    CHECK(x.width == y.width);
    CHECK(x.height == y.height);
    CHECK(x.model == y.model);
    for (int k = 0; k < 4; ++k) CHECK(std::abs(x.intrinsics[k] - y.intrinsics[k]) <= 1e-9 * std::abs(x.intrinsics[k]));
    REQUIRE(x.distortion.size() == y.distortion.size());
    for (size_t k = 0; k < x.distortion.size(); ++k) CHECK(std::abs(x.distortion[k] - y.distortion[k]) <= 1e-9);
    CHECK(x.cam_from_world.rotation.angularDistance(y.cam_from_world.rotation) <= 1e-9);
    CHECK((x.cam_from_world.translation - y.cam_from_world.translation).norm() <= 1e-9);
  }
}

}  // namespace

TEST_CASE("anipose and Pose2Sim and OpenCV files keep every parameter to 1e-9", "[formats]") {
  test::TempDir dir;
  for (const auto format : {CalibrationFormat::kAnipose, CalibrationFormat::kPose2Sim, CalibrationFormat::kOpenCV}) {
    const std::string name = CalibrationFormatName(format);
    INFO(name);
    const CalibrationFile file = SampleFile();
    const auto path = dir / (name + (format == CalibrationFormat::kOpenCV ? ".yml" : ".toml"));
    WriteCalibrationFile(path, format, file);
    const CalibrationFile back = ReadCalibrationFile(path, format);
    CheckSame(file, back);
    REQUIRE(back.error_px.has_value());
    CHECK(std::abs(*back.error_px - *file.error_px) < 1e-12);
    // Twice: what was read, written and read again, still holds the same parameters.
    const auto again = dir / ("again-" + path.filename().string());
    WriteCalibrationFile(again, format, back);
    CheckSame(file, ReadCalibrationFile(again, format));
  }
}

TEST_CASE("rational and fisheye models survive the formats that hold them", "[formats]") {
  test::TempDir dir;
  CalibrationFile file = SampleFile();
  file.cameras[1].model = LensModel::kRational8;
  file.cameras[1].distortion = {0.1, -0.02, 0.001, -0.0005, 0.003, 0.05, -0.01, 0.002};
  file.cameras[2].model = LensModel::kFisheye4;
  file.cameras[2].distortion = {0.05, -0.01, 0.002, -0.0003};
  for (const auto format : {CalibrationFormat::kAnipose, CalibrationFormat::kOpenCV}) {
    const auto path = dir / ("models-" + CalibrationFormatName(format));
    WriteCalibrationFile(path, format, file);
    CheckSame(file, ReadCalibrationFile(path, format));
  }
}

TEST_CASE("Pose2Sim files carry four distortion values when k3 is zero", "[formats]") {
  test::TempDir dir;
  const CalibrationFile file = SampleFile(/*with_k3=*/false);
  WriteCalibrationFile(dir / "Calib.toml", CalibrationFormat::kPose2Sim, file);
  const std::string text = test::ReadFile(dir / "Calib.toml");
  CHECK(text.find("[cam_01]") != std::string::npos);
  CHECK(text.find("[metadata]") != std::string::npos);
  const auto back = ReadCalibrationFile(dir / "Calib.toml", CalibrationFormat::kPose2Sim);
  CheckSame(file, back);
}

TEST_CASE("anipose translations are in the board's unit (mm by default)", "[formats]") {
  test::TempDir dir;
  const CalibrationFile file = SampleFile();
  WriteCalibrationFile(dir / "calibration.toml", CalibrationFormat::kAnipose, file);
  const auto mm = ReadCalibrationFile(dir / "calibration.toml", CalibrationFormat::kAnipose);
  FormatOptions metres;
  metres.anipose_unit_m = 1.0;
  const auto as_m = ReadCalibrationFile(dir / "calibration.toml", CalibrationFormat::kAnipose, metres);
  CHECK((as_m.cameras[0].cam_from_world.translation - 1000 * mm.cameras[0].cam_from_world.translation).norm() < 1e-9);
}

TEST_CASE("a single-camera OpenCV calibration file is read", "[formats]") {
  test::TempDir dir;
  test::WriteFile(dir / "cam.yml", R"(%YAML:1.0
---
image_width: 1280
image_height: 720
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 900.5, 0., 640.25, 0., 901.5, 360.75, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1, 0.02, 0.001, -0.002, 0.003 ]
avg_reprojection_error: 0.31
)");
  FormatOptions o;
  o.single_camera_name = "left";
  const auto file = ReadCalibrationFile(dir / "cam.yml", CalibrationFormat::kOpenCV, o);
  REQUIRE(file.cameras.size() == 1);
  CHECK(file.cameras[0].name == "left");
  CHECK(file.cameras[0].width == 1280);
  CHECK(file.cameras[0].intrinsics[3] == Approx(360.75));
  CHECK(file.cameras[0].distortion[4] == Approx(0.003));
}

TEST_CASE("malformed calibration files are refused with the file and the key named", "[formats]") {
  test::TempDir dir;
  const auto path = dir / "bad.toml";
  test::WriteFile(path, "[cam_0]\nname = \"a\"\nsize = [ 640, 480 ]\nmatrix = [ [ 1.0, 0.0 ] ]\n");
  CHECK_THROWS_WITH(ReadCalibrationFile(path, CalibrationFormat::kAnipose),
                    Catch::Contains("bad.toml") && Catch::Contains("matrix"));
  test::WriteFile(path, "[cam_0\nname = ");
  CHECK_THROWS_WITH(ReadCalibrationFile(path, CalibrationFormat::kAnipose), Catch::Contains("bad.toml"));
  test::WriteFile(path,
                  "[cam_0]\nname = \"a\"\nsize = [ 640, 480 ]\nmatrix = [ [ 500.0, 0.0, 320.0 ], [ 0.0, 500.0, 240.0 ], "
                  "[ 0.0, 0.0, 1.0 ] ]\ndistortions = [ 0.0, 0.0, 0.0 ]\nrotation = [ 0.0, 0.0, 0.0 ]\n"
                  "translation = [ 0.0, 0.0, 0.0 ]\n");
  CHECK_THROWS_WITH(ReadCalibrationFile(path, CalibrationFormat::kAnipose), Catch::Contains("distortions"));
  test::WriteFile(path,
                  "[cam_0]\nname = \"a\"\nsize = [ 640, 480 ]\nmatrix = [ [ nan, 0.0, 320.0 ], [ 0.0, 500.0, 240.0 ], "
                  "[ 0.0, 0.0, 1.0 ] ]\ndistortions = [ 0.0, 0.0, 0.0, 0.0 ]\nrotation = [ 0.0, 0.0, 0.0 ]\n"
                  "translation = [ 0.0, 0.0, 0.0 ]\n");
  CHECK_THROWS_WITH(ReadCalibrationFile(path, CalibrationFormat::kAnipose), Catch::Contains("not finite"));
  CHECK_THROWS_WITH(ReadCalibrationFile(dir / "missing.toml", CalibrationFormat::kPose2Sim),
                    Catch::Contains("missing.toml"));
  test::WriteFile(dir / "bad.yml", "%YAML:1.0\n---\nnames: [ a ]\nK_a: 3\n");
  CHECK_THROWS_WITH(ReadCalibrationFile(dir / "bad.yml", CalibrationFormat::kOpenCV), Catch::Contains("bad.yml"));
  // A name that is not a valid OpenCV key is refused before anything is written.
  CalibrationFile file = SampleFile();
  file.cameras[0].name = "cam.0";
  CHECK_THROWS_WITH(WriteCalibrationFile(dir / "out.yml", CalibrationFormat::kOpenCV, file), Catch::Contains("cam.0"));
  CHECK_FALSE(std::filesystem::exists(dir / "out.yml"));
}
