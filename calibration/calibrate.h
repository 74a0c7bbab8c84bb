// handrig-calibrate: `run` (a session's calibration footage or image folders -> a calibration in the
// catalogue and optionally a file), `export` (a stored calibration -> anipose / Pose2Sim / OpenCV file) and
// `import` (such a file -> a calibration of a session). docs/calibration.md.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "calibration/detect.h"
#include "calibration/formats.h"
#include "calibration/rig_calibration.h"
#include "core/catalog.h"

namespace handrig {

int RunCalibrate(int argc, char** argv);

struct CalibrateRunOptions {
  std::string session;              // catalogue session (created for --images when missing)
  std::vector<std::string> images;  // NAME=DIR per camera; empty: the session's calibration footage
  std::string board;                // board spec; empty: <session root>/calibration/board.toml
  std::string model = "opencv5";    // opencv5 | opencv8 (rational) | fisheye4
  DetectOptions detect;
  RigCalibrationOptions rig;
  bool allow_excluded = false;     // a camera that cannot be calibrated is named and left out (else exit 1)
  std::string corners_out;         // also write the detected corners as mrcal's corners cache (vnlog)
  std::string out;                 // also write the calibration to this file
  std::string format = "anipose";  // of --out
  double anipose_unit_m = 0.001;
  void Check() const;  // InputError naming the option
  nlohmann::json ToJson() const;
};

// Runs the whole calibration; stores it (one transaction, with the run) when `catalog` is given and
// --session is set. Returns the summary (report, calibration id and version).
nlohmann::json CalibrateAndStore(Catalog* catalog, const CalibrateRunOptions& options);

struct CalibrationExportOptions {
  std::string session;
  int version = 0;  // 0: the newest
  std::string format = "anipose";
  std::string out;
  double anipose_unit_m = 0.001;
  void Check() const;
};

nlohmann::json ExportCalibration(const Catalog& catalog, const CalibrationExportOptions& options);

struct CalibrationImportOptions {
  std::string session;  // created (with the file's cameras) when missing
  std::string format = "anipose";
  std::string file;
  double anipose_unit_m = 0.001;
  std::string camera_name;  // single-camera OpenCV files: the camera it belongs to
  RigPlausibilityOptions plausibility;
  bool force = false;  // import a rig that fails the plausibility check (with a warning)
  void Check() const;
  nlohmann::json ToJson() const;
};

nlohmann::json ImportCalibration(Catalog& catalog, const CalibrationImportOptions& options);

// A stored calibration as named cameras (names and sizes from the session's cameras).
CalibrationFile LoadCalibration(const Catalog& catalog, session_id_t session, calibration_id_t calibration);

}  // namespace handrig
