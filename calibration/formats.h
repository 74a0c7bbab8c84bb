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

// Reads and checks every camera (finite values, sizes, a proper rotation). InputError names the file and
// the key at fault.
CalibrationFile ReadCalibrationFile(const std::filesystem::path& path, CalibrationFormat format,
                                    const FormatOptions& options = {});

}  // namespace handrig
