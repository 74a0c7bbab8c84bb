// Calibration boards: checkerboard and ChArUco, their corner geometry, and how users name them
// (`--board` specs and a session's calibration/board.toml).
#pragma once

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <string>
#include <vector>

namespace handrig {

enum class BoardType { kCheckerboard, kCharuco };

// A planar board of squares_x x squares_y squares. Its inner corners have ids row-major:
// id = row * (squares_x - 1) + col, at ((col + 1) * square_m, (row + 1) * square_m, 0) in the board frame
// (OpenCV's object points; the board's z axis points into the printed face).
struct BoardSpec {
  BoardType type = BoardType::kCharuco;
  int squares_x = 7;  // columns of squares
  int squares_y = 5;  // rows of squares (odd for ChArUco: OpenCV 4.6 changed the even-row layout)
  double square_m = 0.04;
  double marker_m = 0.03;  // ChArUco only
  std::string dictionary = "DICT_4X4_50";  // ChArUco only

  // Throws InputError naming the field.
  void Check() const;
  int corners_x() const { return squares_x - 1; }
  int corners_y() const { return squares_y - 1; }
  int num_corners() const { return corners_x() * corners_y(); }
  Eigen::Vector3d CornerInBoard(int id) const;
  // All corners in id order.
  std::vector<Eigen::Vector3d> Corners() const;
  // "charuco:7x5:0.04:0.03:DICT_4X4_50" or "checkerboard:9x6:0.025" (round-trips through ParseBoardSpec).
  std::string ToString() const;
  nlohmann::json ToJson() const;
};

// Parses "checkerboard:COLSxROWS:SQUARE_M" or "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]", where COLS and
// ROWS count squares. Throws InputError quoting the spec.
BoardSpec ParseBoardSpec(const std::string& spec);

// Reads a board file (`[board]` type, squares_x, squares_y, square_m, marker_m, dictionary).
BoardSpec ReadBoardToml(const std::filesystem::path& path);
void WriteBoardToml(const std::filesystem::path& path, const BoardSpec& board);

// The OpenCV ArUco dictionary id of a name such as "DICT_4X4_50"; throws InputError for unknown names.
int ArucoDictionaryId(const std::string& name);

}  // namespace handrig
