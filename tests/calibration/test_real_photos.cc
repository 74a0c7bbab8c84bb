// Real photos as people take them: OpenCV's stereo sample (Debian opencv-doc: left01..14.jpg and
// right01..14.jpg, 640x480, a 9x6-corner checkerboard, no pair 10) through handrig-calibrate, against mrcal
// 2.2 (mrcal-calibrate-cameras on handrig's own corners) and OpenCV's usual recipe
// (tests/calibration/reference_calibrations.py).
#include <spdlog/spdlog.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "calibration/formats.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

const fs::path kSample = "/usr/share/doc/opencv-doc/examples/data";

// OpenCV's stereo_calib sample leaves the square size at its default, 1: lengths are in squares.
const char* kBoard = "checkerboard:10x7:1";

// Copies the sample's pairs into DIR/left and DIR/right, as a user's two camera folders.
bool CopySample(const fs::path& dir) {
  int copied = 0;
  for (const char* side : {"left", "right"}) {
    fs::create_directories(dir / side);
    for (int k = 1; k <= 14; ++k) {
      char name[32];
      std::snprintf(name, sizeof(name), "%s%02d.jpg", side, k);
      if (!fs::exists(kSample / name)) continue;
      fs::copy_file(kSample / name, dir / side / name);
      ++copied;
    }
  }
  return copied == 26;
}

double Percent(double value, double reference) { return 100.0 * (value / reference - 1.0); }

}  // namespace

TEST_CASE("OpenCV's left/right sample photos calibrate both cameras with every view kept, within 0.15 % of mrcal",
          "[real]") {
  if (!fs::exists(kSample / "left01.jpg")) {
    WARN("skipped: Debian package opencv-doc is not installed (" << kSample.string()
                                                                 << "/left01.jpg missing); scripts/setup installs it");
    return;
  }
  test::TempDir dir;
  REQUIRE(CopySample(dir.path()));
  const fs::path cal = dir / "stereo.yml", summary = dir / "summary.json", corners = dir / "corners.vnl";
  std::string out;
  // No --pair-by: the folders share no file name, so they pair by the number in the names.
  const int rc = test::Run(
      (test::BinDir() / "handrig-calibrate").string() + " run --board " + kBoard +
          " --images left=" + (dir / "left").string() + " --images right=" + (dir / "right").string() + " --out " +
          cal.string() + " --format opencv --corners-out " + corners.string() + " --summary-json " + summary.string(),
      &out);
  INFO(out);
  REQUIRE(rc == 0);
  const auto s = nlohmann::json::parse(test::ReadFile(summary));
  CHECK(s["pair_by"] == "number");
  CHECK(s["calibrated"] == 2);
  CHECK(s["excluded"].empty());
  CHECK(s["rejected_views"].empty());
  CHECK(s["board_poses"] == 13);
  for (const auto& c : s["cameras"]) {
    INFO("camera " << c["name"]);
    CHECK(c["detections"] == 13);
    CHECK(c["views_used"] == 13);
    // Measured: no outlier corner (nor in mrcal's solve); a view numbered the wrong way round makes 54.
    CHECK(c["outlier_corners"].get<int>() <= 5);
    CHECK(c["inlier_corners"].get<int>() + c["outlier_corners"].get<int>() == 13 * 54);
    CHECK(c["rms_px"].get<double>() < 0.25);
  }

  // mrcal on handrig's corners (mrgingham, mrcal's own finder, takes square grids only; this board is 9x6).
  const fs::path ref_json = dir / "reference.json";
  const std::string python = fs::exists("/usr/bin/python3") ? "/usr/bin/python3" : "python3";
  const int ref_rc =
      test::Run(python + " " + (test::SourceDir() / "tests/calibration/reference_calibrations.py").string() +
                    " --corners " + corners.string() + " --spacing 1 --width-n 9 --height-n 6 --focal 530 --outdir " +
                    (dir / "mrcal").string() + " '" + (dir / "left").string() + "/left*.jpg' '" +
                    (dir / "right").string() + "/right*.jpg' > " + ref_json.string(),
                &out);
  REQUIRE(ref_rc == 0);
  const auto ref = nlohmann::json::parse(test::ReadFile(ref_json));
  const CalibrationFile file = ReadCalibrationFile(cal, CalibrationFormat::kOpenCV);
  REQUIRE(file.cameras.size() == 2);
  const double baseline = (file.cameras[1].Center() - file.cameras[0].Center()).norm();
  std::ostringstream table;
  table << "                    fx        fy        cx        cy    baseline\n";
  for (const char* who : {"mrcal", "opencv"}) {
    const auto& r = ref[who];
    for (int c = 0; c < 2; ++c) {
      const auto& rc_ = r["cameras"][c];
      const auto& h = file.cameras[c].intrinsics;
      table << fmt::format("handrig vs {:<6} {} {:+.3f}% {:+.3f}% {:+.3f}% {:+.3f}%", who, c == 0 ? "L" : "R",
                           Percent(h[0], rc_["fx"]), Percent(h[1], rc_["fy"]), Percent(h[2], rc_["cx"]),
                           Percent(h[3], rc_["cy"]));
      if (c == 1) table << fmt::format(" {:+.3f}%", Percent(baseline, r["baseline"]));
      table << "\n";
    }
  }
  std::cout << table.str();
  INFO(table.str());
  // Measured: at most 0.002 % on the focal lengths and the baseline (docs/calibration.md). Without the
  // board warp handrig's focal lengths fall 0.2-0.3 % below mrcal's, which this tolerance catches; it leaves
  // room for a different machine's floating point and Ceres/mrcal versions.
  const auto& m = ref["mrcal"];
  for (int c = 0; c < 2; ++c) {
    CHECK(std::abs(Percent(file.cameras[c].intrinsics[0], m["cameras"][c]["fx"])) < 0.15);
    CHECK(std::abs(Percent(file.cameras[c].intrinsics[1], m["cameras"][c]["fy"])) < 0.15);
  }
  CHECK(std::abs(Percent(baseline, m["baseline"])) < 0.15);
}
