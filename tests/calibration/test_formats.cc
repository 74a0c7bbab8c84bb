// Calibration files: round trips through anipose, Pose2Sim and OpenCV YAML; malformed files are refused.
#include <catch2/catch.hpp>
#include <filesystem>

#include <random>

#include "calibration/formats.h"
#include "capture/synth/virtual_rig.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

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

TEST_CASE("an OpenCV YAML file written by OpenCV's own FileStorage (Python cv2) is read value for value",
          "[formats]") {
  // The reader is libyaml, not OpenCV (calibration/opencv_yaml.h): real OpenCV output, with what OpenCV's
  // calibration sample writes beside the camera (per-view extrinsics, 2-channel float image points, a date,
  // base64-free), is the oracle.
  test::TempDir dir;
  const fs::path script = dir / "write.py";
  test::WriteFile(script, R"(import sys, numpy as np, cv2
fs = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_WRITE)
fs.write("calibration_time", "Thu 17 Dec 2026 18:00:00 UTC")
fs.write("nr_of_frames", 3)
fs.write("image_width", 1920)
fs.write("image_height", 1080)
fs.write("flags", 0)
K = np.array([[1402.25, 0, 959.5], [0, 1403.125, 541.75], [0, 0, 1]])
fs.write("camera_matrix", K)
fs.write("distortion_coefficients", np.array([[-0.125, 0.0625, 1e-4, -2.5e-4, 0.001953125]]))
fs.write("avg_reprojection_error", 0.2734375)
fs.write("per_view_reprojection_errors", np.array([[0.25], [0.3], [0.27]], dtype=np.float32))
fs.write("extrinsic_parameters", np.arange(18, dtype=np.float64).reshape(3, 6) / 7.0)
fs.write("image_points", np.arange(3 * 54 * 2, dtype=np.float32).reshape(3, 54, 2) / 3.0)
fs.release()
)");
  const std::string python = fs::exists("/usr/bin/python3") ? "/usr/bin/python3" : "python3";
  std::string out;
  REQUIRE(test::Run(python + " " + script.string() + " " + (dir / "cam.yml").string(), &out) == 0);
  INFO(test::ReadFile(dir / "cam.yml"));
  const auto file = ReadCalibrationFile(dir / "cam.yml", CalibrationFormat::kOpenCV);
  REQUIRE(file.cameras.size() == 1);
  const auto& c = file.cameras[0];
  CHECK(c.name == "cam");
  CHECK(c.width == 1920);
  CHECK(c.height == 1080);
  CHECK(c.intrinsics[0] == 1402.25);
  CHECK(c.intrinsics[1] == 1403.125);
  CHECK(c.intrinsics[2] == 959.5);
  CHECK(c.intrinsics[3] == 541.75);
  REQUIRE(c.distortion.size() == 5);
  CHECK(c.distortion[0] == -0.125);
  CHECK(c.distortion[4] == 0.001953125);
  REQUIRE(c.rms_px);
  CHECK(*c.rms_px == 0.2734375);

  // And handrig's own writer (OpenCV's FileStorage in C++) read back by cv2: the file is OpenCV's format.
  WriteCalibrationFile(dir / "rig.yml", CalibrationFormat::kOpenCV, file);
  test::WriteFile(dir / "read.py", R"(import sys, cv2
fs = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_READ)
print(fs.getNode("names").at(0).string(), fs.getNode("K_cam").mat()[0, 0], fs.getNode("dist_cam").mat()[0, 4])
)");
  REQUIRE(test::Run(python + " " + (dir / "read.py").string() + " " + (dir / "rig.yml").string(), &out) == 0);
  CHECK(out.find("cam 1402.25 0.001953125") != std::string::npos);
}

TEST_CASE("OpenCV YAML files that are not calibration files are refused with the file, line and problem",
          "[formats]") {
  test::TempDir dir;
  const fs::path path = dir / "bad.yml";
  const std::string K = "K_a: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 0, 1, 0, 1, 1, 0, 0, 1 ]\n";
  const std::string dist = "dist_a: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0, 0, 0, 0, 0 ]\n";
  const std::string RT = "R_a: [ 0, 0, 0 ]\nT_a: [ 0, 0, 0 ]\nsize_a: [ 640, 480 ]\n";
  struct Case {
    std::string text, expected;
  };
  const Case cases[] = {
      {"%YAML:1.0\n---\nnames: [ a ]\n" + K + dist + RT, ""},  // the good file, for contrast
      {"%YAML:1.0\n---\nnames: [ a\n", "line "},
      {"%YAML:1.0\n---\nnames: [ a ]\nnames: [ b ]\n", "line 4: key 'names' appears twice"},
      {"%YAML:1.0\n---\nx: &v 1\nnames: [ a ]\ny: *v\n", "line 5: a YAML alias"},
      {"%YAML:1.0\n---\nnames: [ a ]\n---\nnames: [ b ]\n", "line 4: a second YAML document"},
      {"%YAML:1.0\n---\n" + std::string(40, '[') + std::string(40, ']') + "\n", "nested deeper than 32"},
      {"%YAML:1.0\n---\nnames: [ a ]\n" + K + "dist_a: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
                                              "   data: [ 0, 0, .NaN, 0, 0 ]\n" + RT,
       "not finite"},
      {"%YAML:1.0\n---\nnames: [ a ]\n" + K + "dist_a: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
                                              "   data: [ 0, 0, \"0\", 0, 0 ]\n" + RT,
       "dist_a: data[2] (line 13): is quoted text, not a number"},
      {"%YAML:1.0\n---\nnames: [ a ]\n" + K + "dist_a: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: 3d\n"
                                              "   data: [ 0, 0, 0, 0, 0 ]\n" + RT,
       "1 x 5 x 3 channels but it holds 5 values"},
      {"%YAML:1.0\n---\nnames: [ a ]\n" + K + "dist_a: !!opencv-matrix\n   rows: 100000\n   cols: 5\n   dt: d\n"
                                              "   data: [ 0, 0, 0, 0, 0 ]\n" + RT,
       "rows (line 10): 100000 is outside [1, 4096]"},
      {"%YAML:1.0\n---\n- a\n", "line 3: the file's top level is a sequence"},
      {"%YAML:1.0\n---\nnames: a\n", "names (line 3): must be a list"},
      {"", "empty YAML file"},
  };
  for (const auto& c : cases) {
    test::WriteFile(path, c.text);
    INFO(c.text);
    if (c.expected.empty()) {
      CHECK(ReadCalibrationFile(path, CalibrationFormat::kOpenCV).cameras.size() == 1);
    } else {
      CHECK_THROWS_WITH(ReadCalibrationFile(path, CalibrationFormat::kOpenCV),
                        Catch::Contains("bad.yml") && Catch::Contains(c.expected));
    }
  }
}
