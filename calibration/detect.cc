#include "calibration/detect.h"

#include <spdlog/spdlog.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <fstream>
#include <map>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <set>
#include <sstream>

#include "core/error.h"
#include "core/progress.h"

namespace handrig {

namespace fs = std::filesystem;

void DetectOptions::Check() const {
  if (min_corners < 4) ThrowInput("detect min_corners: {} must be at least 4", min_corners);
  if (!(min_sharpness >= 0)) ThrowInput("detect min_sharpness: {} must be >= 0", min_sharpness);
  if (frame_step < 1) ThrowInput("--frame-step: {} must be at least 1", frame_step);
  if (max_frames < 0) ThrowInput("--max-frames: {} must be >= 0", max_frames);
  if (pair_by != "auto" && pair_by != "name" && pair_by != "number" && pair_by != "order")
    ThrowInput("--pair-by: '{}' is not name, number or order", pair_by);
  if (corner_refine != "sb" && corner_refine != "subpix")
    ThrowInput("--corner-refine: '{}' is neither sb nor subpix", corner_refine);
}

std::string CameraDetections::Where(int64_t frame) const {
  const auto it = images.find(frame);
  return it != images.end() ? it->second : fmt::format("frame {}", frame);
}

nlohmann::json DetectOptions::ToJson() const {
  return {{"min_corners", min_corners}, {"min_sharpness", min_sharpness},
          {"frame_step", frame_step},   {"max_frames", max_frames},
          {"pair_by", pair_by},         {"corner_refine", corner_refine}};
}

BoardDetector::BoardDetector(const BoardSpec& board, std::string corner_refine)
    : board_(board), corner_refine_(std::move(corner_refine)) {
  board_.Check();
  HR_CHECK(corner_refine_ == "sb" || corner_refine_ == "subpix", "corner refinement '{}'", corner_refine_);
  if (board_.type == BoardType::kCharuco) {
    dictionary_ = cv::aruco::getPredefinedDictionary(ArucoDictionaryId(board_.dictionary));
    charuco_ = cv::aruco::CharucoBoard::create(board_.squares_x, board_.squares_y, static_cast<float>(board_.square_m),
                                               static_cast<float>(board_.marker_m), dictionary_);
    params_ = cv::aruco::DetectorParameters::create();
    // Sub-pixel refinement happens on the ChArUco corners (interpolateCornersCharuco); marker corners only
    // seed them.
    params_->cornerRefinementMethod = cv::aruco::CORNER_REFINE_NONE;
  }
}

DetectionQuality MeasureQuality(const std::vector<Eigen::Vector2d>& pixels, int width, int height,
                                const cv::Mat& gray) {
  DetectionQuality q;
  q.corners = static_cast<int>(pixels.size());
  if (pixels.size() >= 3 && width > 0 && height > 0) {
    std::vector<cv::Point2f> pts;
    for (const auto& p : pixels) pts.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()));
    std::vector<cv::Point2f> hull;
    cv::convexHull(pts, hull);
    q.coverage = cv::contourArea(hull) / (static_cast<double>(width) * height);
  }
  if (!gray.empty() && !pixels.empty()) {
    double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
    for (const auto& p : pixels) {
      x0 = std::min(x0, p.x()), y0 = std::min(y0, p.y());
      x1 = std::max(x1, p.x()), y1 = std::max(y1, p.y());
    }
    const cv::Rect box = cv::Rect(cv::Point(static_cast<int>(x0), static_cast<int>(y0)),
                                  cv::Point(static_cast<int>(x1) + 2, static_cast<int>(y1) + 2)) &
                         cv::Rect(0, 0, gray.cols, gray.rows);
    if (box.width >= 3 && box.height >= 3) {
      cv::Mat lap;
      cv::Laplacian(gray(box), lap, CV_64F);
      cv::Scalar mean, stddev;
      cv::meanStdDev(lap, mean, stddev);
      q.sharpness = stddev[0] * stddev[0];
    }
  }
  return q;
}

namespace {

// Mean gray level in a small disc around `p` (the image is gray, 8-bit).
double SampleGray(const cv::Mat& gray, const Eigen::Vector2d& p, int radius) {
  const cv::Rect box =
      cv::Rect(static_cast<int>(p.x()) - radius, static_cast<int>(p.y()) - radius, 2 * radius + 1, 2 * radius + 1) &
      cv::Rect(0, 0, gray.cols, gray.rows);
  if (box.area() == 0) return -1;
  return cv::mean(gray(box))[0];
}

}  // namespace

std::optional<BoardDetection> BoardDetector::DetectCheckerboard(const cv::Mat& gray) const {
  const int cx = board_.corners_x(), cy = board_.corners_y();
  std::vector<cv::Point2f> corners;
  // CALIB_CB_EXHAUSTIVE would find boards in harder images but costs seconds per 1080p frame (measured by
  // bench_calibration_speed); calibration footage has many frames, so the default search runs.
  const bool found = cv::findChessboardCornersSB(gray, cv::Size(cx, cy), corners,
                                                 cv::CALIB_CB_ACCURACY | cv::CALIB_CB_NORMALIZE_IMAGE);
  if (!found || static_cast<int>(corners.size()) != cx * cy) return std::nullopt;
  if (corner_refine_ == "subpix") {
    std::vector<double> spacing;
    for (int r = 0; r < cy; ++r)
      for (int c = 0; c + 1 < cx; ++c) spacing.push_back(cv::norm(corners[r * cx + c + 1] - corners[r * cx + c]));
    std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
    const double square_px = spacing[spacing.size() / 2];
    // Corners on the board's edge get half the window: beyond them the outer squares may be cut by the
    // photo or the print, and a window reaching past the cut pulls the corner towards it.
    std::vector<cv::Point2f> inner, edge;
    std::vector<int> inner_at, edge_at;
    for (int r = 0; r < cy; ++r)
      for (int c = 0; c < cx; ++c) {
        const bool on_edge = r == 0 || c == 0 || r == cy - 1 || c == cx - 1;
        (on_edge ? edge : inner).push_back(corners[r * cx + c]);
        (on_edge ? edge_at : inner_at).push_back(r * cx + c);
      }
    const cv::TermCriteria stop(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 50, 1e-4);
    const int half = std::clamp(static_cast<int>(0.25 * square_px), 2, 12);
    const int edge_half = std::clamp(static_cast<int>(0.125 * square_px), 2, 6);
    if (!inner.empty()) cv::cornerSubPix(gray, inner, cv::Size(half, half), cv::Size(-1, -1), stop);
    cv::cornerSubPix(gray, edge, cv::Size(edge_half, edge_half), cv::Size(-1, -1), stop);
    for (size_t k = 0; k < inner.size(); ++k) corners[inner_at[k]] = inner[k];
    for (size_t k = 0; k < edge.size(); ++k) corners[edge_at[k]] = edge[k];
  }
  std::vector<Eigen::Vector2d> px(corners.size());
  for (size_t i = 0; i < corners.size(); ++i) px[i] = {corners[i].x, corners[i].y};
  auto at = [&](int col, int row) -> Eigen::Vector2d& { return px[row * cx + col]; };
  // The board's x and y axes run right and down in the image of a board seen from its front (z into the
  // board): a left-handed ordering is a mirrored traversal; reverse each row.
  const Eigen::Vector2d ax = at(1, 0) - at(0, 0), ay = at(0, 1) - at(0, 0);
  if (ax.x() * ay.y() - ax.y() * ay.x() < 0) {
    for (int row = 0; row < cy; ++row) std::reverse(px.begin() + row * cx, px.begin() + (row + 1) * cx);
  }
  // 180-degree ambiguity: on a board with an odd and an even count of squares, square (0, 0) is black and the
  // square at the opposite corner white, and so is every inner square: the one between corners (c, r) and
  // (c + 1, r + 1) is black when c + r is even. Every inner square votes, so boards whose outer squares are
  // cut by the photo or the print are numbered the same way as whole ones.
  if ((board_.squares_x + board_.squares_y) % 2 == 1) {
    const int radius = std::max(1, static_cast<int>(0.15 * (at(1, 0) - at(0, 0)).norm()));
    double even = 0, odd = 0;
    int n_even = 0, n_odd = 0;
    for (int r = 0; r + 1 < cy; ++r)
      for (int c = 0; c + 1 < cx; ++c) {
        const Eigen::Vector2d centre = 0.25 * (at(c, r) + at(c + 1, r) + at(c, r + 1) + at(c + 1, r + 1));
        const double g = SampleGray(gray, centre, radius);
        if (g < 0) continue;
        if ((c + r) % 2 == 0)
          even += g, ++n_even;
        else
          odd += g, ++n_odd;
      }
    if (n_even > 0 && n_odd > 0 && even / n_even > odd / n_odd) std::reverse(px.begin(), px.end());
  }
  BoardDetection d;
  d.ids.resize(px.size());
  std::iota(d.ids.begin(), d.ids.end(), 0);
  d.pixels = std::move(px);
  return d;
}

std::optional<BoardDetection> BoardDetector::DetectCharuco(const cv::Mat& gray) const {
  std::vector<std::vector<cv::Point2f>> marker_corners, rejected;
  std::vector<int> marker_ids;
  cv::aruco::detectMarkers(gray, dictionary_, marker_corners, marker_ids, params_, rejected);
  if (marker_ids.empty()) return std::nullopt;
  cv::aruco::refineDetectedMarkers(gray, charuco_, marker_corners, marker_ids, rejected);
  std::vector<cv::Point2f> corners;
  std::vector<int> ids;
  cv::aruco::interpolateCornersCharuco(marker_corners, marker_ids, gray, charuco_, corners, ids);
  if (ids.empty()) return std::nullopt;
  // OpenCV 4.6's interpolateCornersCharuco returns corners about half a pixel off (down and right) from
  // where they lie in OpenCV's pixel convention (measured on rendered boards, tests/calibration): refine
  // them again with cornerSubPix.
  if (corners.size() >= 2) {
    std::vector<double> nearest(corners.size(), 1e300);
    for (size_t i = 0; i < corners.size(); ++i)
      for (size_t j = 0; j < corners.size(); ++j)
        if (i != j) nearest[i] = std::min(nearest[i], static_cast<double>(cv::norm(corners[i] - corners[j])));
    std::nth_element(nearest.begin(), nearest.begin() + nearest.size() / 2, nearest.end());
    // The window stays inside the white border between the corner and the nearest marker.
    const double border = 0.5 * (1.0 - board_.marker_m / board_.square_m);
    const int half = std::clamp(static_cast<int>(0.75 * border * nearest[nearest.size() / 2]), 2, 12);
    cv::cornerSubPix(gray, corners, cv::Size(half, half), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 50, 1e-4));
  }
  std::vector<size_t> order(ids.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return ids[a] < ids[b]; });
  BoardDetection d;
  for (size_t k : order) {
    if (!d.ids.empty() && d.ids.back() == ids[k]) continue;
    d.ids.push_back(ids[k]);
    d.pixels.emplace_back(corners[k].x, corners[k].y);
  }
  return d;
}

std::optional<BoardDetection> BoardDetector::Detect(const cv::Mat& image, int64_t frame) const {
  HR_CHECK(!image.empty(), "empty image");
  cv::Mat gray;
  if (image.channels() == 3)
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  else if (image.channels() == 4)
    cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  else
    gray = image;
  if (gray.depth() != CV_8U) {
    cv::Mat scaled;
    double lo, hi;
    cv::minMaxLoc(gray, &lo, &hi);
    gray.convertTo(scaled, CV_8U, hi > lo ? 255.0 / (hi - lo) : 1.0, hi > lo ? -lo * 255.0 / (hi - lo) : 0.0);
    gray = scaled;
  }
  auto d = board_.type == BoardType::kCheckerboard ? DetectCheckerboard(gray) : DetectCharuco(gray);
  if (!d) return std::nullopt;
  d->frame = frame;
  d->quality = MeasureQuality(d->pixels, gray.cols, gray.rows, gray);
  return d;
}

cv::Mat DrawBoard(const BoardSpec& board, int px_per_square, int margin_px) {
  board.Check();
  HR_CHECK(px_per_square >= 8 && margin_px >= 0, "board drawing {} px per square", px_per_square);
  const cv::Size size(board.squares_x * px_per_square + 2 * margin_px, board.squares_y * px_per_square + 2 * margin_px);
  cv::Mat img;
  if (board.type == BoardType::kCharuco) {
    auto dict = cv::aruco::getPredefinedDictionary(ArucoDictionaryId(board.dictionary));
    auto charuco = cv::aruco::CharucoBoard::create(board.squares_x, board.squares_y, static_cast<float>(board.square_m),
                                                   static_cast<float>(board.marker_m), dict);
    charuco->draw(size, img, margin_px, 1);
  } else {
    img = cv::Mat(size, CV_8UC1, cv::Scalar(255));
    for (int r = 0; r < board.squares_y; ++r)
      for (int c = 0; c < board.squares_x; ++c)
        if ((r + c) % 2 == 0)
          img(cv::Rect(margin_px + c * px_per_square, margin_px + r * px_per_square, px_per_square, px_per_square))
              .setTo(0);
  }
  return img;
}

std::vector<fs::path> ListImages(const fs::path& dir) {
  static const std::set<std::string> kExt = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"};
  if (!fs::is_directory(dir)) ThrowInput("{}: not a folder of images", dir.string());
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    std::string ext = entry.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char ch) { return std::tolower(ch); });
    if (kExt.count(ext)) files.push_back(entry.path());
  }
  std::sort(files.begin(), files.end());
  return files;
}

namespace {

// The last run of digits in a file's stem ("left01" -> 1, "cam0_000123" -> 123); nullopt when there is none
// or it does not fit.
std::optional<int64_t> NumberInName(const fs::path& file) {
  const std::string stem = file.stem().string();
  size_t end = stem.size();
  while (end > 0 && !std::isdigit(static_cast<unsigned char>(stem[end - 1]))) --end;
  if (end == 0) return std::nullopt;
  size_t begin = end;
  while (begin > 0 && std::isdigit(static_cast<unsigned char>(stem[begin - 1]))) --begin;
  while (begin + 1 < end && stem[begin] == '0') ++begin;
  if (end - begin > 18) return std::nullopt;
  return std::stoll(stem.substr(begin, end - begin));
}

}  // namespace

ImagePairing PairImages(const std::vector<std::string>& cameras, const std::vector<std::vector<fs::path>>& images,
                        const std::string& pair_by) {
  HR_CHECK(cameras.size() == images.size(), "{} cameras, {} image lists", cameras.size(), images.size());
  const size_t n = images.size();
  ImagePairing out;
  out.frames.resize(n);
  out.problems.assign(n, "");
  std::string rule = pair_by;
  auto first = [&](size_t i) { return images[i].empty() ? std::string("no image") : images[i][0].filename().string(); };
  if (rule == "auto") {
    std::map<std::string, int> folders_of_stem;
    for (const auto& list : images) {
      std::set<std::string> stems;
      for (const auto& f : list) stems.insert(f.stem().string());
      for (const auto& s : stems) ++folders_of_stem[s];
    }
    const bool name_shared =
        std::any_of(folders_of_stem.begin(), folders_of_stem.end(), [](const auto& kv) { return kv.second >= 2; });
    bool all_numbered = true;
    for (const auto& list : images)
      for (const auto& f : list) all_numbered = all_numbered && NumberInName(f).has_value();
    if (n <= 1 || name_shared)
      rule = "name";
    else if (all_numbered)
      rule = "number";
    else {
      std::string without;
      for (size_t i = 0; i < n && without.empty(); ++i)
        for (const auto& f : images[i])
          if (!NumberInName(f)) {
            without = fmt::format("camera '{}': '{}'", cameras[i], f.filename().string());
            break;
          }
      ThrowInput(
          "image folders: no file name is shared between the cameras' folders (camera '{}': '{}', camera '{}': "
          "'{}') and not every name has a frame number ({} has none), so which images show the same moment is "
          "unknown; --pair-by order pairs the k-th image of each folder",
          cameras[0], first(0), cameras[1], first(1), without);
    }
  }
  out.rule = rule;
  if (rule == "name") {
    std::map<std::string, int64_t> stem_frame;
    for (const auto& list : images)
      for (const auto& f : list) stem_frame.emplace(f.stem().string(), 0);
    int64_t k = 0;
    for (auto& [stem, frame] : stem_frame) frame = k++;
    for (size_t i = 0; i < n; ++i)
      for (const auto& f : images[i]) out.frames[i].push_back(stem_frame.at(f.stem().string()));
  } else if (rule == "number") {
    for (size_t i = 0; i < n; ++i) {
      std::map<int64_t, std::string> seen;
      for (const auto& f : images[i]) {
        const auto number = NumberInName(f);
        if (!number)
          ThrowInput("{}: --pair-by number: the name of camera '{}''s image has no frame number", f.string(),
                     cameras[i]);
        const auto [it, inserted] = seen.emplace(*number, f.filename().string());
        if (!inserted)
          ThrowInput("{}: --pair-by number: camera '{}' has two images numbered {} ('{}' and '{}')",
                     f.parent_path().string(), cameras[i], *number, it->second, f.filename().string());
        out.frames[i].push_back(*number);
      }
    }
  } else {
    for (size_t i = 1; i < n; ++i)
      if (images[i].size() != images[0].size())
        ThrowInput(
            "image folders: --pair-by order needs as many images in every folder: camera '{}' has {}, camera "
            "'{}' has {}",
            cameras[0], images[0].size(), cameras[i], images[i].size());
    for (size_t i = 0; i < n; ++i)
      for (size_t k = 0; k < images[i].size(); ++k) out.frames[i].push_back(static_cast<int64_t>(k));
  }
  if (n >= 2) {
    for (size_t i = 0; i < n; ++i) {
      const std::set<int64_t> mine(out.frames[i].begin(), out.frames[i].end());
      bool shares = false;
      for (size_t j = 0; j < n && !shares; ++j)
        if (j != i)
          for (int64_t f : out.frames[j])
            if (mine.count(f)) {
              shares = true;
              break;
            }
      if (shares || images[i].empty()) continue;
      const size_t other = i == 0 ? 1 : 0;
      out.problems[i] = fmt::format(
          "its images share no moment with any other camera's under --pair-by {} (camera '{}' has '{}', camera '{}' "
          "has '{}'{})",
          rule, cameras[i], first(i), cameras[other], first(other),
          rule == "name"     ? ": no file name is in both folders"
          : rule == "number" ? ": no frame number is in both"
                             : "");
    }
  }
  return out;
}

namespace {

// position -> frame group from a sidecar CSV (docs/session-layout.md); a partial last line is ignored.
std::map<int64_t, int64_t> ReadPositions(const fs::path& path) {
  std::map<int64_t, int64_t> map;
  std::ifstream in(path);
  if (!in) ThrowInput("{}: cannot read the sidecar", path.string());
  std::string line;
  std::getline(in, line);
  if (line.rfind("group_index", 0) != 0) ThrowInput("{}: not a sidecar (header is '{}')", path.string(), line);
  int64_t line_no = 1;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty()) continue;
    std::vector<int64_t> v;
    std::stringstream s(line);
    bool ok = true;
    for (std::string cell; std::getline(s, cell, ',');) {
      try {
        size_t used = 0;
        v.push_back(std::stoll(cell, &used));
        ok = ok && used == cell.size();
      } catch (const std::exception&) {
        ok = false;
      }
    }
    if (!ok || v.size() != 5) {
      if (in.peek() == EOF) break;  // a partial last line after a crash
      ThrowInput("{}:{}: malformed sidecar line '{}'", path.string(), line_no, line);
    }
    map[v[4]] = v[0];
  }
  return map;
}

struct DetectContext {
  const BoardSpec& board;
  const DetectOptions& options;
  Progress& progress;
};

void Consider(const BoardDetector& detector, const cv::Mat& image, int64_t frame, const DetectContext& ctx,
              CameraDetections* out) {
  auto d = detector.Detect(image, frame);
  if (!d) return;
  if (d->quality.corners < ctx.options.min_corners) {
    out->rejected.emplace_back(frame, fmt::format("{} corners (< {})", d->quality.corners, ctx.options.min_corners));
    return;
  }
  if (ctx.options.min_sharpness > 0 && d->quality.sharpness < ctx.options.min_sharpness) {
    out->rejected.emplace_back(
        frame, fmt::format("blurred (sharpness {:.1f} < {:.1f})", d->quality.sharpness, ctx.options.min_sharpness));
    return;
  }
  out->detections.push_back(std::move(*d));
}

void CheckSize(const cv::Mat& image, const std::string& what, CameraDetections* out) {
  if (out->width == 0) {
    out->width = image.cols;
    out->height = image.rows;
  } else if (image.cols != out->width || image.rows != out->height) {
    ThrowInput("{}: image is {}x{}, camera '{}' is {}x{}", what, image.cols, image.rows, out->camera, out->width,
               out->height);
  }
}

void DetectVideo(const CameraSource& src, size_t segment, const DetectContext& ctx, const BoardDetector& detector,
                 CameraDetections* out) {
  const fs::path& path = src.videos[segment];
  if (!fs::exists(path)) ThrowInput("{}: calibration video of camera '{}' is missing", path.string(), src.camera);
  std::map<int64_t, int64_t> groups;
  if (segment < src.sidecars.size() && !src.sidecars[segment].empty() && fs::exists(src.sidecars[segment]))
    groups = ReadPositions(src.sidecars[segment]);
  auto frame_of = [&](int64_t position) {
    if (groups.empty()) return position;
    const auto it = groups.find(position);
    return it == groups.end() ? int64_t(-1) : it->second;
  };
  const auto limit_reached = [&] { return ctx.options.max_frames > 0 && out->frames_read >= ctx.options.max_frames; };
  if (path.extension() == ".raw") {
    if (src.width <= 0 || src.height <= 0) ThrowInput("{}: a .raw video needs the camera's image size", path.string());
    std::ifstream in(path, std::ios::binary);
    if (!in) ThrowInput("{}: cannot open", path.string());
    const size_t frame_bytes = static_cast<size_t>(src.width) * src.height;
    cv::Mat image(src.height, src.width, CV_8UC1);
    for (int64_t position = 0;; ++position) {
      if (!in.read(reinterpret_cast<char*>(image.data), static_cast<std::streamsize>(frame_bytes))) {
        if (in.gcount() > 0) out->unreadable.push_back(fmt::format("{}: truncated frame {}", path.string(), position));
        break;
      }
      if (position % ctx.options.frame_step != 0) continue;
      if (limit_reached()) break;
      ++out->frames_read;
      CheckSize(image, path.string(), out);
      const int64_t frame = frame_of(position);
      if (frame >= 0) Consider(detector, image, frame, ctx, out);
      ctx.progress.Add();
    }
    return;
  }
  cv::VideoCapture cap(path.string(), cv::CAP_FFMPEG);
  if (!cap.isOpened()) {
    out->unreadable.push_back(fmt::format("{}: OpenCV cannot open this video", path.string()));
    return;
  }
  cv::Mat image;
  for (int64_t position = 0;; ++position) {
    if (!cap.grab()) break;
    if (position % ctx.options.frame_step != 0) continue;
    if (limit_reached()) break;
    if (!cap.retrieve(image) || image.empty()) {
      out->unreadable.push_back(fmt::format("{}: frame {} cannot be decoded", path.string(), position));
      continue;
    }
    ++out->frames_read;
    CheckSize(image, path.string(), out);
    const int64_t frame = frame_of(position);
    if (frame >= 0) Consider(detector, image, frame, ctx, out);
    ctx.progress.Add();
  }
}

}  // namespace

std::vector<CameraDetections> DetectAll(const std::vector<CameraSource>& sources, const BoardSpec& board,
                                        const DetectOptions& options) {
  options.Check();
  board.Check();
  // Image folders: which images show the same moment (PairImages).
  std::vector<std::string> folder_cameras;
  std::vector<std::vector<fs::path>> folder_images;
  std::vector<int> folder_of(sources.size(), -1);
  int64_t expected = 0;
  for (size_t i = 0; i < sources.size(); ++i) {
    const auto& src = sources[i];
    if (!src.image_dir.empty()) {
      folder_of[i] = static_cast<int>(folder_cameras.size());
      folder_cameras.push_back(src.camera);
      folder_images.push_back(ListImages(src.image_dir));
      expected += static_cast<int64_t>(folder_images.back().size());
    } else {
      if (src.videos.empty()) ThrowInput("camera '{}': no calibration video or image folder", src.camera);
      for (const auto& v : src.videos)
        if (!fs::exists(v)) ThrowInput("{}: calibration video of camera '{}' is missing", v.string(), src.camera);
    }
  }
  ImagePairing pairing;
  if (!folder_cameras.empty()) {
    pairing = PairImages(folder_cameras, folder_images, options.pair_by);
    spdlog::info("image folders paired by {}{}", pairing.rule, options.pair_by == "auto" ? " (--pair-by auto)" : "");
  }
  Progress progress("detecting the board", expected > 0 ? expected : 0, "images");
  const DetectContext ctx{board, options, progress};
  std::vector<CameraDetections> result(sources.size());
  tbb::parallel_for(size_t(0), sources.size(), [&](size_t i) {
    const CameraSource& src = sources[i];
    CameraDetections& out = result[i];
    out.camera = src.camera;
    out.width = src.width;
    out.height = src.height;
    const BoardDetector detector(board, options.corner_refine);
    if (!src.image_dir.empty()) {
      const int f = folder_of[i];
      out.pair_by = pairing.rule;
      out.pairing_problem = pairing.problems[f];
      const auto& files = folder_images[f];
      for (size_t k = 0; k < files.size(); ++k) {
        const fs::path& file = files[k];
        if (static_cast<int64_t>(k) % options.frame_step != 0) continue;
        if (options.max_frames > 0 && out.frames_read >= options.max_frames) break;
        const cv::Mat image = cv::imread(file.string(), cv::IMREAD_GRAYSCALE);
        progress.Add();
        if (image.empty()) {
          out.unreadable.push_back(fmt::format("{}: not a readable image", file.string()));
          continue;
        }
        if (out.width != 0 && (image.cols != out.width || image.rows != out.height)) {
          out.unreadable.push_back(fmt::format("{}: image is {}x{}, the camera's other images are {}x{}", file.string(),
                                               image.cols, image.rows, out.width, out.height));
          continue;
        }
        ++out.frames_read;
        CheckSize(image, file.string(), &out);
        const int64_t frame = pairing.frames[f][k];
        out.images[frame] = file.filename().string();
        const size_t before = out.detections.size() + out.rejected.size();
        Consider(detector, image, frame, ctx, &out);
        if (out.detections.size() + out.rejected.size() == before) out.not_found.push_back(file.filename().string());
      }
    } else {
      for (size_t s = 0; s < src.videos.size(); ++s) DetectVideo(src, s, ctx, detector, &out);
    }
    std::stable_sort(out.detections.begin(), out.detections.end(),
                     [](const BoardDetection& a, const BoardDetection& b) { return a.frame < b.frame; });
  });
  progress.Finish();
  for (const auto& cam : result) {
    for (const auto& u : cam.unreadable) spdlog::warn("camera '{}': skipped {}", cam.camera, u);
    for (const auto& f : cam.not_found) spdlog::warn("camera '{}': view {} rejected: no board found", cam.camera, f);
    for (const auto& [frame, why] : cam.rejected)
      spdlog::warn("camera '{}': view {} rejected: {}", cam.camera, cam.Where(frame), why);
    spdlog::info("camera '{}': {} frames read, board in {} ({} dropped)", cam.camera, cam.frames_read,
                 cam.detections.size(), cam.rejected.size());
  }
  return result;
}

}  // namespace handrig
