#include "calibration/formats.h"

#include <spdlog/spdlog.h>
#include <toml++/toml.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <optional>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <set>
#include <sstream>

#include "calibration/opencv_yaml.h"
#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

CalibrationFormat ParseCalibrationFormat(const std::string& name) {
  if (name == "anipose") return CalibrationFormat::kAnipose;
  if (name == "pose2sim") return CalibrationFormat::kPose2Sim;
  if (name == "opencv" || name == "yaml") return CalibrationFormat::kOpenCV;
  ThrowInput("--format: '{}' is not anipose, pose2sim or opencv", name);
}

std::string CalibrationFormatName(CalibrationFormat format) {
  switch (format) {
    case CalibrationFormat::kAnipose:
      return "anipose";
    case CalibrationFormat::kPose2Sim:
      return "pose2sim";
    case CalibrationFormat::kOpenCV:
      return "opencv";
  }
  return "";
}

void FormatOptions::Check() const {
  if (!(anipose_unit_m > 0) || !std::isfinite(anipose_unit_m))
    ThrowInput("--unit: the anipose translation unit {} m must be positive", anipose_unit_m);
}

void RigPlausibilityOptions::Check() const {
  if (!(min_spread_m >= 0) || !(max_spread_m > min_spread_m))
    ThrowInput("rig plausibility: the spread limits {} m .. {} m are not a range", min_spread_m, max_spread_m);
  if (!(min_focal_ratio > 0) || !(max_focal_ratio > min_focal_ratio))
    ThrowInput("rig plausibility: the focal ratio limits {} .. {} are not a range", min_focal_ratio, max_focal_ratio);
}

RigPlausibility CheckRigPlausibility(const CalibrationFile& file, const RigPlausibilityOptions& options,
                                     const std::string& unit_hint) {
  options.Check();
  RigPlausibility out;
  for (size_t a = 0; a < file.cameras.size(); ++a)
    for (size_t b = 0; b < a; ++b)
      out.spread_m = std::max(out.spread_m, (file.cameras[a].Center() - file.cameras[b].Center()).norm());
  // The size of a rig in words a user checks against the room: mm below a metre, m above.
  auto length = [](double m) { return m < 1 ? fmt::format("{:.3g} mm", m * 1000) : fmt::format("{:.4g} m", m); };
  if (file.cameras.size() >= 2 && out.spread_m < options.min_spread_m)
    out.problems.push_back(fmt::format(
        "all {} camera centres lie within {} of each other (a capture rig spreads over more than {}): is the file "
        "in metres read as millimetres? Its translations were read with {}",
        file.cameras.size(), length(out.spread_m), length(options.min_spread_m), unit_hint));
  if (out.spread_m > options.max_spread_m)
    out.problems.push_back(fmt::format(
        "the camera centres spread over {} (a capture rig spans less than {}): is the file in millimetres read as "
        "metres? Its translations were read with {}",
        length(out.spread_m), length(options.max_spread_m), unit_hint));
  for (const CalibratedCamera& c : file.cameras) {
    const double ratio = std::min(c.intrinsics[0], c.intrinsics[1]) / c.width;
    const double ratio_max = std::max(c.intrinsics[0], c.intrinsics[1]) / c.width;
    if (ratio < options.min_focal_ratio || ratio_max > options.max_focal_ratio)
      out.problems.push_back(fmt::format(
          "camera '{}': focal length {:.4g} x {:.4g} px for a {}x{} image ({:.3g} image widths; plausible: {} to {}): "
          "is the matrix in another unit, or for another image size?",
          c.name, c.intrinsics[0], c.intrinsics[1], c.width, c.height, ratio, options.min_focal_ratio,
          options.max_focal_ratio));
  }
  return out;
}

namespace {

// Shortest text that reads back to the same double, always with a decimal point or exponent (a TOML float).
std::string Num(double v) {
  HR_CHECK(std::isfinite(v), "non-finite value in a calibration file");
  std::string s = fmt::format("{}", v);
  if (s.find_first_of(".eE") == std::string::npos) s += ".0";
  return s;
}

std::string NumList(const std::vector<double>& values) {
  std::string s = "[ ";
  for (size_t i = 0; i < values.size(); ++i) s += (i ? ", " : "") + Num(values[i]);
  return s + " ]";
}

std::string Quote(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out + "\"";
}

// Through a temporary file renamed into place, removed when the write fails (core/paths.h).
void WriteAtomically(const fs::path& path, const std::string& text) { WriteFileAtomic(path, text, "calibration file"); }

void CheckAll(const CalibrationFile& file, const fs::path& path) {
  if (file.cameras.empty()) ThrowInput("{}: no cameras", path.string());
  std::set<std::string> names;
  for (const auto& c : file.cameras) {
    c.Check(path.string());
    if (!names.insert(c.name).second) ThrowInput("{}: camera '{}' appears twice", path.string(), c.name);
  }
}

std::string WriteToml(const CalibrationFile& file, CalibrationFormat format, const FormatOptions& options) {
  const bool anipose = format == CalibrationFormat::kAnipose;
  const double unit = anipose ? options.anipose_unit_m : 1.0;
  std::ostringstream out;
  out << (anipose ? "# anipose calibration.toml (translation in units of " + Num(unit) + " m), written by handrig\n"
                  : "# Pose2Sim Calib.toml (translation in metres), written by handrig\n");
  for (size_t i = 0; i < file.cameras.size(); ++i) {
    const CalibratedCamera& c = file.cameras[i];
    std::vector<double> dist = c.distortion;
    if (format == CalibrationFormat::kPose2Sim && c.model == LensModel::kOpenCV5 && dist[4] == 0.0) dist.resize(4);
    const Eigen::Vector3d r = c.cam_from_world.RotationVector();
    const Eigen::Vector3d t = c.cam_from_world.translation / unit;
    const auto& k = c.intrinsics;
    out << "\n[" << (anipose ? fmt::format("cam_{}", i) : fmt::format("cam_{:02d}", i + 1)) << "]\n";
    out << "name = " << Quote(c.name) << "\n";
    out << "size = [ " << c.width << ", " << c.height << " ]\n";
    out << "matrix = [ " << NumList({k[0], 0.0, k[2]}) << ", " << NumList({0.0, k[1], k[3]}) << ", "
        << NumList({0.0, 0.0, 1.0}) << " ]\n";
    out << "distortions = " << NumList(dist) << "\n";
    out << "rotation = " << NumList({r.x(), r.y(), r.z()}) << "\n";
    out << "translation = " << NumList({t.x(), t.y(), t.z()}) << "\n";
    out << "fisheye = " << (c.model == LensModel::kFisheye4 ? "true" : "false") << "\n";
  }
  out << "\n[metadata]\nadjusted = " << (file.error_px ? "true" : "false")
      << "\nerror = " << Num(file.error_px.value_or(0.0)) << "\n";
  return out.str();
}

std::vector<double> NumberArray(const toml::node* node, const std::string& where) {
  const auto* arr = node ? node->as_array() : nullptr;
  if (!arr) ThrowInput("{}: is missing or not an array", where);
  std::vector<double> v;
  for (const auto& e : *arr) {
    if (e.is_floating_point())
      v.push_back(*e.value<double>());
    else if (e.is_integer())
      v.push_back(static_cast<double>(*e.value<int64_t>()));
    else
      ThrowInput("{}: holds a value that is not a number", where);
    if (!std::isfinite(v.back())) ThrowInput("{}: holds a value that is not finite", where);
  }
  return v;
}

Eigen::Quaterniond RotationFromMatrix(const Eigen::Matrix3d& m, const std::string& where) {
  if ((m * m.transpose() - Eigen::Matrix3d::Identity()).norm() > 1e-6 || m.determinant() < 0)
    ThrowInput("{}: is not a rotation matrix", where);
  return Eigen::Quaterniond(m).normalized();
}

CalibrationFile ReadToml(const fs::path& path, CalibrationFormat format, const FormatOptions& options) {
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}:{}: {}", path.string(), e.source().begin.line, e.description());
  }
  const double unit = format == CalibrationFormat::kAnipose ? options.anipose_unit_m : 1.0;
  std::vector<std::pair<int, std::string>> keys;  // file order
  for (const auto& [key, node] : root)
    if (node.is_table() && key.str() != "metadata")
      keys.push_back({static_cast<int>(node.source().begin.line), std::string(key.str())});
  std::sort(keys.begin(), keys.end());
  CalibrationFile file;
  for (const auto& [line, key] : keys) {
    const toml::table& t = *root[key].as_table();
    const std::string where = fmt::format("{}: [{}]", path.string(), key);
    CalibratedCamera c;
    c.name = t["name"].value<std::string>().value_or(key);
    const auto size = NumberArray(t.get("size"), where + ".size");
    if (size.size() != 2) ThrowInput("{}.size: must be [width, height] in pixels", where);
    c.width = CheckedInt<int>(size[0], where + ".size (width)", 1, kMaxImageSide);
    c.height = CheckedInt<int>(size[1], where + ".size (height)", 1, kMaxImageSide);
    const auto* matrix = t.get("matrix") ? t.get("matrix")->as_array() : nullptr;
    if (!matrix || matrix->size() != 3) ThrowInput("{}.matrix: must be a 3x3 array", where);
    Eigen::Matrix3d k;
    for (int r = 0; r < 3; ++r) {
      const auto row = NumberArray(matrix->get(r), where + ".matrix");
      if (row.size() != 3) ThrowInput("{}.matrix: must be a 3x3 array", where);
      for (int col = 0; col < 3; ++col) k(r, col) = row[col];
    }
    if (std::abs(k(0, 1)) > 1e-9 || k(1, 0) != 0 || k(2, 0) != 0 || k(2, 1) != 0 || std::abs(k(2, 2) - 1) > 1e-12)
      ThrowInput("{}.matrix: must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)", where);
    c.intrinsics = {k(0, 0), k(1, 1), k(0, 2), k(1, 2)};
    const bool fisheye = t["fisheye"].value<bool>().value_or(false);
    c.distortion = NumberArray(t.get("distortions"), where + ".distortions");
    if (fisheye) {
      if (c.distortion.size() != 4) ThrowInput("{}.distortions: a fisheye camera has 4 values", where);
      c.model = LensModel::kFisheye4;
    } else if (c.distortion.size() == 4 || c.distortion.size() == 5) {
      c.model = LensModel::kOpenCV5;
      c.distortion.resize(5, 0.0);
    } else if (c.distortion.size() == 8) {
      c.model = LensModel::kRational8;
    } else {
      ThrowInput("{}.distortions: {} values (expected 4, 5 or 8)", where, c.distortion.size());
    }
    const auto* rot = t.get("rotation") ? t.get("rotation")->as_array() : nullptr;
    if (rot && rot->size() == 3 && rot->get(0)->is_array()) {
      Eigen::Matrix3d m;
      for (int r = 0; r < 3; ++r) {
        const auto row = NumberArray(rot->get(r), where + ".rotation");
        if (row.size() != 3) ThrowInput("{}.rotation: must be 3 values or a 3x3 matrix", where);
        for (int col = 0; col < 3; ++col) m(r, col) = row[col];
      }
      c.cam_from_world.rotation = RotationFromMatrix(m, where + ".rotation");
    } else {
      const auto r = NumberArray(t.get("rotation"), where + ".rotation");
      if (r.size() != 3) ThrowInput("{}.rotation: must be a Rodrigues vector of 3 values", where);
      c.cam_from_world.rotation = Rigid3d::FromRotationVector({r[0], r[1], r[2]}, Eigen::Vector3d::Zero()).rotation;
    }
    const auto tr = NumberArray(t.get("translation"), where + ".translation");
    if (tr.size() != 3) ThrowInput("{}.translation: must be 3 values", where);
    c.cam_from_world.translation = Eigen::Vector3d(tr[0], tr[1], tr[2]) * unit;
    file.cameras.push_back(std::move(c));
  }
  if (const auto* meta = root["metadata"].as_table()) {
    const auto error = (*meta)["error"].value<double>();
    const bool adjusted = (*meta)["adjusted"].value<bool>().value_or(false);
    if (error && adjusted && std::isfinite(*error)) file.error_px = *error;
  }
  return file;
}

bool ValidKey(const std::string& s) {
  if (s.empty() || !(std::isalpha(static_cast<unsigned char>(s[0])) || s[0] == '_')) return false;
  return std::all_of(s.begin(), s.end(),
                     [](char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-'; });
}

void WriteYaml(const fs::path& path, const CalibrationFile& file) {
  for (const auto& c : file.cameras)
    if (!ValidKey("K_" + c.name))
      ThrowInput("{}: camera name '{}' cannot be an OpenCV YAML key (letters, digits, _ and - only)", path.string(),
                 c.name);
  // Written by OpenCV into memory, then to the file atomically (a failed write leaves nothing behind).
  std::string text;
  {
    cv::FileStorage fsw(".yml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
    if (!fsw.isOpened()) ThrowInput("{}: cannot write", path.string());
    fsw << "names"
        << "[";
    for (const auto& c : file.cameras) fsw << c.name;
    fsw << "]";
    for (const auto& c : file.cameras) {
      const auto& k = c.intrinsics;
      const cv::Matx33d K(k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1);
      const Eigen::Matrix3d rot = c.cam_from_world.rotation.toRotationMatrix();
      const Eigen::Vector3d r = c.cam_from_world.RotationVector();
      const Eigen::Vector3d& t = c.cam_from_world.translation;
      cv::Matx33d R;
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) R(i, j) = rot(i, j);
      fsw << "K_" + c.name << cv::Mat(K);
      fsw << "dist_" + c.name << cv::Mat(c.distortion, true).reshape(1, 1);
      fsw << "R_" + c.name << cv::Mat(cv::Vec3d(r.x(), r.y(), r.z()));
      fsw << "Rot_" + c.name << cv::Mat(R);
      fsw << "T_" + c.name << cv::Mat(cv::Vec3d(t.x(), t.y(), t.z()));
      fsw << "size_" + c.name << "[" << c.width << c.height << "]";
      fsw << "model_" + c.name << LensModelName(c.model);
      if (c.rms_px) fsw << "rms_" + c.name << *c.rms_px;
    }
    if (file.error_px) fsw << "avg_reprojection_error" << *file.error_px;
    text = fsw.releaseAndGetString();
  }
  WriteAtomically(path, text);
}

// An OpenCV matrix: a map of rows, cols, dt and data (what FileStorage writes, tagged !!opencv-matrix), or a
// plain sequence of numbers read as a column. Its header must agree with the values present, and stay small.
cv::Mat ReadMat(const YamlNode* node, const std::string& where) {
  if (!node) ThrowInput("{}: is missing", where);
  if (node->IsSequence()) {
    if (node->items.empty() || node->items.size() > 4096)
      ThrowInput("{} (line {}): a sequence of {} values is not a matrix", where, node->line, node->items.size());
    cv::Mat m(static_cast<int>(node->items.size()), 1, CV_64F);
    for (size_t i = 0; i < node->items.size(); ++i)
      m.at<double>(static_cast<int>(i)) = YamlDouble(node->items[i], fmt::format("{}[{}]", where, i));
    return m;
  }
  const YamlNode* rows = node->Find("rows");
  const YamlNode* cols = node->Find("cols");
  const YamlNode* data = node->Find("data");
  if (!node->IsMap() || !rows || !cols || !data || !data->IsSequence())
    ThrowInput("{} (line {}): is not a matrix (rows, cols and data)", where, node->line);
  const int r = static_cast<int>(YamlInt(*rows, where + ": rows", 1, 4096));
  const int c = static_cast<int>(YamlInt(*cols, where + ": cols", 1, 4096));
  int channels = 1;
  if (const YamlNode* dt = node->Find("dt")) {
    // OpenCV's element types: an optional channel count, then one of u c w s i f d h.
    const std::string t = YamlText(*dt, where + ": dt");
    const bool ok = (t.size() == 1 || (t.size() == 2 && t[0] >= '1' && t[0] <= '4')) &&
                    std::string_view("ucwsifdh").find(t.back()) != std::string_view::npos;
    if (!ok) ThrowInput("{} (line {}): dt '{}' is not an OpenCV element type", where, dt->line, SafeText(t));
    if (t.size() == 2) channels = t[0] - '0';
  }
  const size_t expected = static_cast<size_t>(r) * static_cast<size_t>(c) * static_cast<size_t>(channels);
  if (expected != data->items.size() || expected > 4096)
    ThrowInput("{} (line {}): the matrix header says {} x {}{} but it holds {} values", where, node->line, r, c,
               channels > 1 ? fmt::format(" x {} channels", channels) : std::string(), data->items.size());
  cv::Mat m(r, c * channels, CV_64F);
  for (size_t i = 0; i < expected; ++i)
    m.at<double>(static_cast<int>(i)) = YamlDouble(data->items[i], fmt::format("{}: data[{}]", where, i));
  return m;
}

CalibratedCamera CameraFromYaml(const cv::Mat& K, const cv::Mat& dist, const std::string& model_name,
                                const std::string& where) {
  CalibratedCamera c;
  if (K.rows != 3 || K.cols != 3) ThrowInput("{}: the camera matrix is {}x{}, not 3x3", where, K.rows, K.cols);
  c.intrinsics = {K.at<double>(0, 0), K.at<double>(1, 1), K.at<double>(0, 2), K.at<double>(1, 2)};
  c.distortion.assign(dist.begin<double>(), dist.end<double>());
  if (!model_name.empty()) {
    c.model = ParseLensModel(model_name, where);
  } else if (c.distortion.size() == 8) {
    c.model = LensModel::kRational8;
  } else {
    c.model = LensModel::kOpenCV5;
  }
  if (c.model == LensModel::kOpenCV5 && c.distortion.size() == 4) c.distortion.resize(5, 0.0);
  if (static_cast<int>(c.distortion.size()) != NumDistortion(c.model))
    ThrowInput("{}: {} distortion values for model {}", where, c.distortion.size(), LensModelName(c.model));
  return c;
}

// A number or an integer of an optional key.
std::optional<double> OptionalDouble(const YamlNode& root, const std::string& key, const std::string& where) {
  const YamlNode* n = root.Find(key);
  if (!n) return std::nullopt;
  return YamlDouble(*n, where + ": " + key);
}

CalibrationFile ReadYaml(const fs::path& path, const FormatOptions& options) {
  const std::string text = ReadFileBytes(path, "OpenCV YAML calibration file");
  if (text.size() > (64u << 20))
    ThrowInput("{}: {} bytes; not a calibration file (at most 64 MiB)", path.string(), text.size());
  const YamlNode root = ParseOpenCvYaml(text, path.string());
  if (!root.IsMap())
    ThrowInput("{}: line {}: the file's top level is a {}, not a map of names to values", path.string(), root.line,
               root.IsSequence() ? "sequence" : "scalar");
  CalibrationFile file;
  const YamlNode* names = root.Find("names");
  if (!names) {
    // A single-camera OpenCV calibration (camera_matrix, distortion_coefficients, image_width, image_height).
    const std::string where = path.string();
    CalibratedCamera c =
        CameraFromYaml(ReadMat(root.Find("camera_matrix"), where + ": camera_matrix"),
                       ReadMat(root.Find("distortion_coefficients"), where + ": distortion_coefficients"), "", where);
    c.name = options.single_camera_name.empty() ? path.stem().string() : options.single_camera_name;
    if (const YamlNode* w = root.Find("image_width"))
      c.width = static_cast<int>(YamlInt(*w, where + ": image_width", 1, kMaxImageSide));
    if (const YamlNode* h = root.Find("image_height"))
      c.height = static_cast<int>(YamlInt(*h, where + ": image_height", 1, kMaxImageSide));
    c.rms_px = OptionalDouble(root, "avg_reprojection_error", where);
    file.cameras.push_back(c);
  } else {
    if (!names->IsSequence() || names->items.empty())
      ThrowInput("{}: names (line {}): must be a list of camera names", path.string(), names->line);
    for (const auto& n : names->items) {
      const std::string name = YamlText(n, path.string() + ": names");
      const std::string where = fmt::format("{}: camera '{}'", path.string(), SafeText(name));
      const YamlNode* model = root.Find("model_" + name);
      CalibratedCamera c = CameraFromYaml(ReadMat(root.Find("K_" + name), where + " K_" + name),
                                          ReadMat(root.Find("dist_" + name), where + " dist_" + name),
                                          model ? YamlText(*model, where + " model_" + name) : "", where);
      c.name = name;
      if (const YamlNode* rot = root.Find("Rot_" + name)) {
        const cv::Mat R = ReadMat(rot, where + " Rot_" + name);
        if (R.rows != 3 || R.cols != 3) ThrowInput("{} Rot_{}: is not 3x3", where, name);
        Eigen::Matrix3d m;
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) m(i, j) = R.at<double>(i, j);
        c.cam_from_world.rotation = RotationFromMatrix(m, where + " Rot_" + name);
      } else {
        const cv::Mat r = ReadMat(root.Find("R_" + name), where + " R_" + name);
        if (r.total() != 3) ThrowInput("{} R_{}: is not a Rodrigues vector", where, name);
        c.cam_from_world.rotation =
            Rigid3d::FromRotationVector({r.at<double>(0), r.at<double>(1), r.at<double>(2)}, Eigen::Vector3d::Zero())
                .rotation;
      }
      const cv::Mat t = ReadMat(root.Find("T_" + name), where + " T_" + name);
      if (t.total() != 3) ThrowInput("{} T_{}: is not 3 values", where, name);
      c.cam_from_world.translation = {t.at<double>(0), t.at<double>(1), t.at<double>(2)};
      if (const YamlNode* size = root.Find("size_" + name)) {
        if (!size->IsSequence() || size->items.size() != 2)
          ThrowInput("{} size_{} (line {}): must be [ width, height ]", where, name, size->line);
        c.width = static_cast<int>(YamlInt(size->items[0], where + " size_" + name + " (width)", 1, kMaxImageSide));
        c.height = static_cast<int>(YamlInt(size->items[1], where + " size_" + name + " (height)", 1, kMaxImageSide));
      }
      c.rms_px = OptionalDouble(root, "rms_" + name, where);
      file.cameras.push_back(c);
    }
  }
  file.error_px = OptionalDouble(root, "avg_reprojection_error", path.string());
  return file;
}

}  // namespace

void WriteCalibrationFile(const fs::path& path, CalibrationFormat format, const CalibrationFile& file,
                          const FormatOptions& options) {
  options.Check();
  ExpectWritableOutputFile(path, "calibration file");
  CheckAll(file, path);
  if (format == CalibrationFormat::kOpenCV) {
    WriteYaml(path, file);
    return;
  }
  if (format == CalibrationFormat::kPose2Sim) {
    for (const auto& c : file.cameras)
      if (c.model == LensModel::kOpenCV5 && c.distortion[4] != 0.0)
        spdlog::info(
            "{}: camera '{}' has k3 = {:.3g}: written as a fifth distortion value (Pose2Sim files usually "
            "carry four; OpenCV, which reads them, accepts five)",
            path.string(), c.name, c.distortion[4]);
  }
  WriteAtomically(path, WriteToml(file, format, options));
}

CalibrationFile ReadCalibrationFile(const fs::path& path, CalibrationFormat format, const FormatOptions& options) {
  options.Check();
  ExpectFile(path, "calibration file");
  CalibrationFile file;
  if (format == CalibrationFormat::kOpenCV) {
    // OpenCV asserts on nodes of an unexpected kind (a root that is not a map, a sequence where a scalar
    // belongs): its exceptions are the file's fault (found by fuzz_calibration).
    try {
      file = ReadYaml(path, options);
    } catch (const InputError&) {
      throw;
    } catch (const Bug&) {
      throw;
    } catch (const cv::Exception& e) {
      ThrowInput("{}: not an OpenCV YAML calibration file this reader understands ({})", path.string(), e.err);
    } catch (const std::exception& e) {
      ThrowInput("{}: not an OpenCV YAML calibration file this reader understands ({})", path.string(), e.what());
    }
  } else {
    file = ReadToml(path, format, options);
  }
  for (auto& c : file.cameras) {
    if (c.width <= 0 || c.height <= 0)
      ThrowInput("{}: camera '{}' has no image size (image_width/image_height or size_<camera>)", path.string(),
                 c.name);
  }
  CheckAll(file, path);
  return file;
}

}  // namespace handrig
