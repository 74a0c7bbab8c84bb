// Calibration files other tools speak: anipose calibration.toml, Pose2Sim Calib.toml, OpenCV FileStorage YAML
// (EasyMocap's intri/extri keys in one file; a single-camera OpenCV calibration file is read too).
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "calibration/lens_model.h"

namespace handrig {

enum class CalibrationFormat { kAnipose, kPose2Sim, kOpenCV };

// "anipose", "pose2sim", "opencv" (or "yaml"); InputError otherwise.
CalibrationFormat ParseCalibrationFormat(const std::string& name);
std::string CalibrationFormatName(CalibrationFormat format);

struct CalibrationFile {
  std::vector<CalibratedCamera> cameras;
  std::optional<double> error_px;  // the file's overall reprojection error, when it has one
};

struct FormatOptions {
  // anipose stores translations in the unit of its board's square size; its docs give boards in mm.
  double anipose_unit_m = 0.001;
  // Name for a single-camera OpenCV file without names (empty: the file's stem).
  std::string single_camera_name;
  void Check() const;
};

// Writes through a temporary file and rename. InputError naming the file on failure, or when a camera's
// model cannot be written in the format (rational models in Pose2Sim).
void WriteCalibrationFile(const std::filesystem::path& path, CalibrationFormat format, const CalibrationFile& file,
                          const FormatOptions& options = {});

// Limits of a plausible capture rig, checked when a calibration file is imported: a file in metres read as
// millimetres (or the reverse) puts every camera within a few millimetres (or kilometres apart), and its
// reprojection errors still look healthy.
struct RigPlausibilityOptions {
  double min_spread_m = 0.02;     // the camera centres must spread over at least this (2 cm) ...
  double max_spread_m = 100.0;    // ... and at most this (a hand-capture rig fills a room, not a field)
  double min_focal_ratio = 0.05;  // focal length over image width (about 170 degrees of view) ...
  double max_focal_ratio = 50.0;  // ... up to a 1 degree telephoto
  void Check() const;
};

struct RigPlausibility {
  double spread_m = 0;                // largest distance between two camera centres (0 for one camera)
  std::vector<std::string> problems;  // empty: plausible
};

// Measures the rig of `file` against the limits. `unit_hint` names the option that sets the file's unit, for the
// problems' wording ("--anipose-unit-m 0.001 (mm)").
RigPlausibility CheckRigPlausibility(const CalibrationFile& file, const RigPlausibilityOptions& options,
                                     const std::string& unit_hint);

// Reads and checks every camera (finite values, sizes, a proper rotation). InputError names the file and
// the key at fault.
CalibrationFile ReadCalibrationFile(const std::filesystem::path& path, CalibrationFormat format,
                                    const FormatOptions& options = {});

}  // namespace handrig
