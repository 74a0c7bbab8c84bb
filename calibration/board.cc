#include "calibration/board.h"

#include <opencv2/aruco/dictionary.hpp>
#include <spdlog/spdlog.h>
#include <toml++/toml.h>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

#include "core/error.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

const std::map<std::string, int>& Dictionaries() {
  namespace ar = cv::aruco;
  static const std::map<std::string, int> dicts = {
      {"DICT_4X4_50", ar::DICT_4X4_50},       {"DICT_4X4_100", ar::DICT_4X4_100},
      {"DICT_4X4_250", ar::DICT_4X4_250},     {"DICT_4X4_1000", ar::DICT_4X4_1000},
      {"DICT_5X5_50", ar::DICT_5X5_50},       {"DICT_5X5_100", ar::DICT_5X5_100},
      {"DICT_5X5_250", ar::DICT_5X5_250},     {"DICT_5X5_1000", ar::DICT_5X5_1000},
      {"DICT_6X6_50", ar::DICT_6X6_50},       {"DICT_6X6_100", ar::DICT_6X6_100},
      {"DICT_6X6_250", ar::DICT_6X6_250},     {"DICT_6X6_1000", ar::DICT_6X6_1000},
      {"DICT_7X7_50", ar::DICT_7X7_50},       {"DICT_7X7_100", ar::DICT_7X7_100},
      {"DICT_7X7_250", ar::DICT_7X7_250},     {"DICT_7X7_1000", ar::DICT_7X7_1000},
      {"DICT_ARUCO_ORIGINAL", ar::DICT_ARUCO_ORIGINAL},
      {"DICT_APRILTAG_16h5", ar::DICT_APRILTAG_16h5}, {"DICT_APRILTAG_25h9", ar::DICT_APRILTAG_25h9},
      {"DICT_APRILTAG_36h10", ar::DICT_APRILTAG_36h10}, {"DICT_APRILTAG_36h11", ar::DICT_APRILTAG_36h11},
  };
  return dicts;
}

std::string FormatNumber(double v) {
  std::ostringstream s;
  s.precision(17);
  s << v;
  return s.str();
}

}  // namespace

int ArucoDictionaryId(const std::string& name) {
  const auto it = Dictionaries().find(name);
  if (it == Dictionaries().end()) {
    std::string known;
    for (const auto& [k, v] : Dictionaries()) known += (known.empty() ? "" : ", ") + k;
    ThrowInput("board dictionary '{}' is unknown (known: {})", name, known);
  }
  return it->second;
}

void BoardSpec::Check() const {
  if (squares_x < 2 || squares_y < 2 || squares_x > 200 || squares_y > 200)
    ThrowInput("board squares_x/squares_y: {}x{} must be 2..200 squares each way", squares_x, squares_y);
  if (squares_x == 2 && squares_y == 2) ThrowInput("board: 2x2 squares have a single inner corner");
  if (!(square_m > 0) || !std::isfinite(square_m) || square_m > 10)
    ThrowInput("board square_m: {} must be a positive length in metres", square_m);
  if (type == BoardType::kCharuco) {
    if (!(marker_m > 0) || !(marker_m < square_m))
      ThrowInput("board marker_m: {} must be positive and smaller than square_m {}", marker_m, square_m);
    const int id = ArucoDictionaryId(dictionary);
    const int markers = squares_x * squares_y / 2;
    const int available = cv::aruco::getPredefinedDictionary(id)->bytesList.rows;
    if (markers > available)
      ThrowInput("board dictionary {}: a {}x{} ChArUco board needs {} markers, the dictionary has {}", dictionary,
                 squares_x, squares_y, markers, available);
  }
}

Eigen::Vector3d BoardSpec::CornerInBoard(int id) const {
  const int col = id % corners_x();
  const int row = id / corners_x();
  return {(col + 1) * square_m, (row + 1) * square_m, 0.0};
}

std::vector<Eigen::Vector3d> BoardSpec::Corners() const {
  std::vector<Eigen::Vector3d> corners;
  corners.reserve(num_corners());
  for (int id = 0; id < num_corners(); ++id) corners.push_back(CornerInBoard(id));
  return corners;
}

std::string BoardSpec::ToString() const {
  if (type == BoardType::kCheckerboard)
    return fmt::format("checkerboard:{}x{}:{}", squares_x, squares_y, FormatNumber(square_m));
  return fmt::format("charuco:{}x{}:{}:{}:{}", squares_x, squares_y, FormatNumber(square_m), FormatNumber(marker_m),
                     dictionary);
}

nlohmann::json BoardSpec::ToJson() const {
  nlohmann::json j = {{"type", type == BoardType::kCharuco ? "charuco" : "checkerboard"},
                      {"squares_x", squares_x},
                      {"squares_y", squares_y},
                      {"square_m", square_m}};
  if (type == BoardType::kCharuco) {
    j["marker_m"] = marker_m;
    j["dictionary"] = dictionary;
  }
  return j;
}

namespace {

BoardType ParseType(const std::string& type, const std::string& where) {
  if (type == "charuco") return BoardType::kCharuco;
  if (type == "checkerboard" || type == "chessboard") return BoardType::kCheckerboard;
  ThrowInput("{}: board type '{}' is neither 'charuco' nor 'checkerboard'", where, type);
}

double ParseLength(const std::string& text, const std::string& spec, const char* what) {
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size() || text.empty()) ThrowInput("--board '{}': {} '{}' is not a number", spec, what, text);
  return v;
}

}  // namespace

BoardSpec ParseBoardSpec(const std::string& spec) {
  std::vector<std::string> parts;
  std::stringstream in(spec);
  for (std::string part; std::getline(in, part, ':');) parts.push_back(part);
  if (parts.size() < 3)
    ThrowInput("--board '{}': expected checkerboard:COLSxROWS:SQUARE_M or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]",
               spec);
  BoardSpec b;
  b.type = ParseType(parts[0], "--board '" + spec + "'");
  const auto x = parts[1].find_first_of("xX");
  if (x == std::string::npos) ThrowInput("--board '{}': '{}' is not COLSxROWS", spec, parts[1]);
  try {
    size_t used_c = 0, used_r = 0;
    const std::string cols = parts[1].substr(0, x), rows = parts[1].substr(x + 1);
    b.squares_x = std::stoi(cols, &used_c);
    b.squares_y = std::stoi(rows, &used_r);
    if (used_c != cols.size() || used_r != rows.size()) throw std::invalid_argument("trailing characters");
  } catch (const std::exception&) {
    ThrowInput("--board '{}': '{}' is not COLSxROWS (counts of squares)", spec, parts[1]);
  }
  b.square_m = ParseLength(parts[2], spec, "square size");
  if (b.type == BoardType::kCharuco) {
    if (parts.size() < 4 || parts.size() > 5)
      ThrowInput("--board '{}': a ChArUco board is charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]", spec);
    b.marker_m = ParseLength(parts[3], spec, "marker size");
    if (parts.size() == 5) b.dictionary = parts[4];
  } else {
    if (parts.size() != 3) ThrowInput("--board '{}': a checkerboard is checkerboard:COLSxROWS:SQUARE_M", spec);
    b.marker_m = 0;
    b.dictionary.clear();
  }
  try {
    b.Check();
  } catch (const InputError& e) {
    ThrowInput("--board '{}': {}", spec, e.what());
  }
  return b;
}

BoardSpec ReadBoardToml(const fs::path& path) {
  if (!fs::exists(path)) ThrowInput("{}: no board file", path.string());
  ExpectFile(path, "--board");
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}:{}: {}", path.string(), e.source().begin.line, e.description());
  }
  const auto* t = root["board"].as_table();
  if (!t) ThrowInput("{}: missing [board] table", path.string());
  BoardSpec b;
  const auto type = (*t)["type"].value<std::string>();
  if (!type) ThrowInput("{}: board.type is missing or not a string", path.string());
  b.type = ParseType(*type, path.string());
  const auto sx = (*t)["squares_x"].value<int64_t>();
  const auto sy = (*t)["squares_y"].value<int64_t>();
  const auto sq = (*t)["square_m"].value<double>();
  if (!sx || !sy) ThrowInput("{}: board.squares_x and board.squares_y must be integers", path.string());
  if (!sq) ThrowInput("{}: board.square_m is missing or not a number", path.string());
  b.squares_x = static_cast<int>(*sx);
  b.squares_y = static_cast<int>(*sy);
  b.square_m = *sq;
  if (b.type == BoardType::kCharuco) {
    const auto mk = (*t)["marker_m"].value<double>();
    if (!mk) ThrowInput("{}: board.marker_m is missing or not a number (ChArUco)", path.string());
    b.marker_m = *mk;
    b.dictionary = (*t)["dictionary"].value<std::string>().value_or("DICT_4X4_50");
  } else {
    b.marker_m = 0;
    b.dictionary.clear();
  }
  try {
    b.Check();
  } catch (const InputError& e) {
    ThrowInput("{}: {}", path.string(), e.what());
  }
  return b;
}

void WriteBoardToml(const fs::path& path, const BoardSpec& b) {
  toml::table board{{"type", b.type == BoardType::kCharuco ? "charuco" : "checkerboard"},
                    {"squares_x", b.squares_x},
                    {"squares_y", b.squares_y},
                    {"square_m", b.square_m}};
  if (b.type == BoardType::kCharuco) {
    board.insert("marker_m", b.marker_m);
    board.insert("dictionary", b.dictionary);
  }
  const fs::path tmp = path.string() + ".partial";
  {
    std::ofstream out(tmp);
    out << toml::table{{"board", board}} << "\n";
    if (!out) ThrowInput("{}: cannot write (disk full?)", path.string());
  }
  fs::rename(tmp, path);
}

}  // namespace handrig
