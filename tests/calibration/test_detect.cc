// Boards: specs, board.toml, and detection on rendered views (OpenCV's board drawing warped into cameras).
#include <catch2/catch.hpp>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <random>

#include "calibration/board.h"
#include "calibration/detect.h"
#include "core/camera.h"
#include "core/error.h"
#include "tests/calibration/render_board.h"
#include "tests/test_util.h"

using namespace handrig;

namespace {

using View = test::RenderedView;
View Render(const BoardSpec& board, const Rigid3d& cam_from_board, double blur_sigma = 0) {
  return test::RenderBoardView(board, cam_from_board, {}, blur_sigma);
}
Rigid3d Pose(const Eigen::Vector3d& rvec, const BoardSpec& board, double distance, Eigen::Vector2d shift = {0, 0}) {
  return test::BoardInFront(rvec, board, distance, shift);
}

double Rms(const BoardDetection& d, const View& v, double* worst) {
  double sum = 0;
  *worst = 0;
  for (size_t i = 0; i < d.ids.size(); ++i) {
    const double e = (d.pixels[i] - v.truth[d.ids[i]]).norm();
    sum += e * e;
    *worst = std::max(*worst, e);
  }
  return std::sqrt(sum / d.ids.size());
}

BoardSpec Charuco() { return ParseBoardSpec("charuco:7x5:0.03:0.022:DICT_4X4_50"); }

}  // namespace

TEST_CASE("board specs parse and print back and bad values are refused by name", "[board]") {
  const BoardSpec c = ParseBoardSpec("charuco:7x5:0.04:0.03");
  CHECK(c.type == BoardType::kCharuco);
  CHECK(c.num_corners() == 24);
  CHECK(c.dictionary == "DICT_4X4_50");
  CHECK(ParseBoardSpec(c.ToString()).ToString() == c.ToString());
  const BoardSpec k = ParseBoardSpec("checkerboard:9x6:0.025");
  CHECK(k.type == BoardType::kCheckerboard);
  CHECK(k.corners_x() == 8);
  CHECK(k.CornerInBoard(9) == Eigen::Vector3d(2 * 0.025, 2 * 0.025, 0));
  CHECK_THROWS_WITH(ParseBoardSpec("charuco:7x5:0.04"), Catch::Contains("charuco:7x5:0.04"));
  CHECK_THROWS_WITH(ParseBoardSpec("charuco:7x5:0.04:0.05"), Catch::Contains("marker_m"));
  CHECK_THROWS_WITH(ParseBoardSpec("checkerboard:9by6:0.025"), Catch::Contains("COLSxROWS"));
  CHECK_THROWS_WITH(ParseBoardSpec("checkerboard:9x6:abc"), Catch::Contains("abc"));
  CHECK_THROWS_WITH(ParseBoardSpec("charuco:11x11:0.04:0.03:DICT_4X4_50"), Catch::Contains("needs 60 markers"));
  CHECK_THROWS_WITH(ParseBoardSpec("charuco:7x5:0.04:0.03:DICT_9X9_1"), Catch::Contains("DICT_9X9_1"));
  CHECK_THROWS_WITH(ParseBoardSpec("hexagons:7x5:0.04"), Catch::Contains("hexagons"));
}

TEST_CASE("board.toml is written and read back and bad files name the key", "[board]") {
  test::TempDir dir;
  const BoardSpec b = ParseBoardSpec("charuco:9x7:0.035:0.026:DICT_5X5_100");
  WriteBoardToml(dir / "board.toml", b);
  CHECK(ReadBoardToml(dir / "board.toml").ToString() == b.ToString());
  test::WriteFile(dir / "bad.toml", "[board]\ntype = \"charuco\"\nsquares_x = 7\nsquares_y = 5\n");
  CHECK_THROWS_WITH(ReadBoardToml(dir / "bad.toml"), Catch::Contains("bad.toml") && Catch::Contains("square_m"));
  CHECK_THROWS_WITH(ReadBoardToml(dir / "none.toml"), Catch::Contains("none.toml"));
}

TEST_CASE("the corner numbering matches OpenCV's ChArUco board", "[board]") {
  const BoardSpec b = Charuco();
  auto dict = cv::aruco::getPredefinedDictionary(ArucoDictionaryId(b.dictionary));
  auto board = cv::aruco::CharucoBoard::create(b.squares_x, b.squares_y, static_cast<float>(b.square_m),
                                               static_cast<float>(b.marker_m), dict);
  REQUIRE(static_cast<int>(board->chessboardCorners.size()) == b.num_corners());
  for (int id = 0; id < b.num_corners(); ++id) {
    const auto& p = board->chessboardCorners[id];
    CHECK((Eigen::Vector3d(p.x, p.y, p.z) - b.CornerInBoard(id)).norm() < 1e-6);
  }
}

TEST_CASE("ChArUco corners are found to sub-pixel accuracy in rendered views including partial views", "[detect]") {
  const BoardSpec board = Charuco();
  const BoardDetector detector(board);
  const std::vector<Rigid3d> poses = {
      Pose({0, 0, 0.1}, board, 0.6),
      Pose({0.5, 0, 0}, board, 0.55),
      Pose({0.2, -0.6, 0.3}, board, 0.7),
      Pose({0, 0, 3.14159}, board, 0.6),       // upside down: ids must follow the board, not the image
      Pose({0.1, 0.2, 0}, board, 0.45, {0.25, 0}),  // off the right edge: partial
  };
  for (size_t k = 0; k < poses.size(); ++k) {
    INFO("view " << k);
    const View v = Render(board, poses[k]);
    const auto d = detector.Detect(v.image, static_cast<int64_t>(k));
    REQUIRE(d.has_value());
    double worst = 0;
    const double rms = Rms(*d, v, &worst);
    CHECK(rms < 0.1);
    CHECK(worst < 0.3);
    CHECK(d->quality.corners == static_cast<int>(d->ids.size()));
    CHECK(d->quality.coverage > 0.01);
    if (k < 4) CHECK(d->ids.size() >= 20);
    if (k == 4) {
      CHECK(d->ids.size() < 24);
      CHECK(d->ids.size() >= 6);
    }
  }
}

TEST_CASE("checkerboard corners are found and numbered the same way whichever way up the board is", "[detect]") {
  const BoardSpec board = ParseBoardSpec("checkerboard:9x6:0.025");
  const BoardDetector detector(board);
  for (double roll : {0.1, 3.14159 - 0.1, 1.4}) {
    INFO("roll " << roll);
    const View v = Render(board, Pose({0.3, 0.1, roll}, board, 0.55));
    const auto d = detector.Detect(v.image, 0);
    REQUIRE(d.has_value());
    REQUIRE(static_cast<int>(d->ids.size()) == board.num_corners());
    double worst = 0;
    CHECK(Rms(*d, v, &worst) < 0.1);
    CHECK(worst < 0.3);
  }
}

TEST_CASE("sharpness drops for a blurred view", "[detect]") {
  const BoardSpec board = Charuco();
  const BoardDetector detector(board);
  const auto sharp = detector.Detect(Render(board, Pose({0.2, 0, 0}, board, 0.6)).image, 0);
  const auto blurred = detector.Detect(Render(board, Pose({0.2, 0, 0}, board, 0.6), 1.5).image, 0);
  REQUIRE(sharp.has_value());
  REQUIRE(blurred.has_value());
  CHECK(blurred->quality.sharpness < 0.5 * sharp->quality.sharpness);
}

TEST_CASE("image folders are detected per camera and unreadable images are named and skipped", "[detect]") {
  test::TempDir dir;
  const BoardSpec board = Charuco();
  std::filesystem::create_directories(dir / "a");
  std::filesystem::create_directories(dir / "b");
  for (int k = 0; k < 3; ++k) {
    const auto name = "img" + std::to_string(k) + ".png";
    cv::imwrite((dir / "a" / name).string(), Render(board, Pose({0.2 * k, 0.1, 0}, board, 0.6)).image);
    if (k != 1) cv::imwrite((dir / "b" / name).string(), Render(board, Pose({-0.2 * k, 0.1, 0}, board, 0.6)).image);
  }
  test::WriteFile(dir / "b" / "img1.png", "this is not a png");
  std::vector<CameraSource> sources(2);
  sources[0].camera = "a";
  sources[0].image_dir = dir / "a";
  sources[1].camera = "b";
  sources[1].image_dir = dir / "b";
  DetectOptions o;
  const auto result = DetectAll(sources, board, o);
  REQUIRE(result.size() == 2);
  CHECK(result[0].detections.size() == 3);
  CHECK(result[1].detections.size() == 2);
  REQUIRE(result[1].unreadable.size() == 1);
  CHECK_THAT(result[1].unreadable[0], Catch::Contains("img1.png"));
  CHECK(result[0].width == 1280);
  // The same file name is the same frame in both cameras.
  CHECK(result[0].detections[2].frame == result[1].detections[1].frame);
  sources[1].image_dir = dir / "missing";
  CHECK_THROWS_WITH(DetectAll(sources, board, o), Catch::Contains("missing"));
}
