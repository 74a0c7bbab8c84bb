// Board detection in a camera's calibration footage or image folder: checkerboard (findChessboardCornersSB)
// and ChArUco (OpenCV 4.6 contrib aruco), sub-pixel corners with ids, and a quality per detection.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <map>
#include <opencv2/aruco/charuco.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "calibration/board.h"

namespace handrig {

struct DetectionQuality {
  int corners = 0;
  double coverage = 0;   // area of the corners' convex hull / image area
  double sharpness = 0;  // variance of the Laplacian over the board's bounding box (low = blurred)
};

// The board's corners found in one image. `frame` is the frame group shared by all cameras.
struct BoardDetection {
  int64_t frame = 0;
  std::vector<int> ids;                 // corner ids (BoardSpec numbering), ascending
  std::vector<Eigen::Vector2d> pixels;  // OpenCV pixel convention
  DetectionQuality quality;
};

// Everything detected in one camera.
struct CameraDetections {
  std::string camera;
  int width = 0;
  int height = 0;
  int64_t frames_read = 0;
  std::vector<BoardDetection> detections;                 // in frame order
  std::vector<std::string> unreadable;                    // files or frames that could not be read, with the reason
  std::vector<std::pair<int64_t, std::string>> rejected;  // frame, why the detection was dropped
  std::vector<std::string> not_found;                     // image files (folders only) in which no board was found
  std::map<int64_t, std::string> images;                  // frame -> image file name (image folders only)
  std::string pair_by;          // image folders: the pairing rule applied (name, number, order)
  std::string pairing_problem;  // image folders: why it shares no moment with the others
  // The image of a frame ("left01.jpg"), or "frame N" for footage.
  std::string Where(int64_t frame) const;
};

struct DetectOptions {
  int min_corners = 6;           // fewer corners than this: the detection is dropped
  double min_sharpness = 0;      // Laplacian variance below this: dropped as blurred (0 keeps all)
  int frame_step = 1;            // use every n-th frame of a video
  int64_t max_frames = 0;        // per camera, 0 = all
  std::string pair_by = "auto";  // image folders: auto | name | number | order (PairImages)
  // Checkerboards: "subpix" refines findChessboardCornersSB's corners with cornerSubPix in a window of a
  // quarter of the squares' size in the image (3x closer to the truth on rendered boards); "sb" keeps SB's.
  std::string corner_refine = "subpix";
  void Check() const;  // InputError naming the field
  nlohmann::json ToJson() const;
};

// Detects one board. Not thread-safe per instance; make one per thread.
class BoardDetector {
 public:
  explicit BoardDetector(const BoardSpec& board, std::string corner_refine = "subpix");
  // Gray or BGR image; nullopt when no corner is found.
  std::optional<BoardDetection> Detect(const cv::Mat& image, int64_t frame) const;
  const BoardSpec& board() const { return board_; }

 private:
  std::optional<BoardDetection> DetectCheckerboard(const cv::Mat& gray) const;
  std::optional<BoardDetection> DetectCharuco(const cv::Mat& gray) const;

  BoardSpec board_;
  std::string corner_refine_;
  cv::Ptr<cv::aruco::Dictionary> dictionary_;
  cv::Ptr<cv::aruco::CharucoBoard> charuco_;
  cv::Ptr<cv::aruco::DetectorParameters> params_;
};

// Draws the board flat (white margin `margin_px`), `px_per_square` pixels per square, as OpenCV prints it.
cv::Mat DrawBoard(const BoardSpec& board, int px_per_square, int margin_px);

// Where a camera's calibration images come from: video segments (.mkv through OpenCV's FFmpeg backend,
// or .raw headerless 8-bit frames of width x height) with optional sidecar CSVs that give each
// position's frame group, or a folder of images (paired across cameras by PairImages).
struct CameraSource {
  std::string camera;
  int width = 0;  // required for .raw; otherwise taken from the images
  int height = 0;
  std::vector<std::filesystem::path> videos;
  std::vector<std::filesystem::path> sidecars;  // one per video, empty path = none (position = frame)
  std::filesystem::path image_dir;
};

// Image files of a folder (png, jpg, jpeg, bmp, tif, tiff, pgm, ppm), sorted by name.
std::vector<std::filesystem::path> ListImages(const std::filesystem::path& dir);

// Which images of different folders show the same moment. `name`: the same file name without extension;
// `number`: the same number, the last run of digits in the name (left01.jpg and right01.jpg, cam0_000123.png
// and cam1_000123.png); `order`: the k-th image of each folder by name (the folders must hold as many);
// `auto`: name when a name is shared, else number when every name has one, else an InputError saying so.
struct ImagePairing {
  std::string rule;                          // the rule applied: name, number or order
  std::vector<std::vector<int64_t>> frames;  // per folder, per image (in ListImages order): its moment
  std::vector<std::string> problems;         // per folder: why it shares no moment with any other ("" = fine)
};
ImagePairing PairImages(const std::vector<std::string>& cameras,
                        const std::vector<std::vector<std::filesystem::path>>& images, const std::string& pair_by);

// Detects the board in every camera, in parallel over cameras. Unreadable files are named in
// `unreadable` and skipped; a missing folder or video is an InputError naming it.
std::vector<CameraDetections> DetectAll(const std::vector<CameraSource>& sources, const BoardSpec& board,
                                        const DetectOptions& options);

// Quality figures of a detection (coverage and, when `gray` is non-empty, sharpness).
DetectionQuality MeasureQuality(const std::vector<Eigen::Vector2d>& pixels, int width, int height, const cv::Mat& gray);

}  // namespace handrig
