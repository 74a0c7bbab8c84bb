// Boards: specs, board.toml, and detection on rendered views (OpenCV's board drawing warped into cameras).
#include <catch2/catch.hpp>
#include <map>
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
      Pose({0, 0, 3.14159}, board, 0.6),            // upside down: ids must follow the board, not the image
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

TEST_CASE("checkerboards whose outer squares are cut off are numbered the same way whichever way up", "[detect]") {
  // The print (or the photo) ends 0.3 squares beyond the outermost corners: nothing of the outer squares'
  // colour is left to see, only the inner squares.
  const BoardSpec board = ParseBoardSpec("checkerboard:10x7:0.025");
  const BoardDetector detector(board);
  const int cx = board.corners_x(), cy = board.corners_y();
  for (double roll : {0.1, 3.14159 - 0.1, 3.14159 + 0.4}) {
    INFO("roll " << roll);
    View v = Render(board, Pose({0.25, -0.15, roll}, board, 0.55));
    const Eigen::Vector2d centre = 0.5 * (v.truth[0] + v.truth[board.num_corners() - 1]);
    std::vector<cv::Point> outline;
    for (int id : {0, cx - 1, cx * cy - 1, cx * (cy - 1)}) {
      // 0.3 squares outwards along the board's diagonal from the end corner.
      const Eigen::Vector2d diagonal = (v.truth[id] - centre).normalized();
      const double square_px = (v.truth[1] - v.truth[0]).norm();
      const Eigen::Vector2d p = v.truth[id] + 0.3 * std::sqrt(2.0) * square_px * diagonal;
      outline.emplace_back(static_cast<int>(std::lround(p.x())), static_cast<int>(std::lround(p.y())));
    }
    cv::Mat mask(v.image.size(), CV_8UC1, cv::Scalar(0));
    cv::fillConvexPoly(mask, outline, cv::Scalar(255));
    v.image.setTo(cv::Scalar::all(255), mask == 0);
    const auto d = detector.Detect(v.image, 0);
    REQUIRE(d.has_value());
    REQUIRE(static_cast<int>(d->ids.size()) == board.num_corners());
    // The corners beside the cut lose some accuracy (measured up to 1.5 px with SB alone); numbered the wrong
    // way round, every corner would be off by a square or more.
    double worst = 0;
    CHECK(Rms(*d, v, &worst) < 0.5);
    CHECK(worst < 0.1 * (v.truth[1] - v.truth[0]).norm());
  }
}

TEST_CASE("image folders pair by name, by the number in the name or by order, and say when they cannot", "[detect]") {
  using Paths = std::vector<std::filesystem::path>;
  const std::vector<std::string> cams = {"left", "right"};
  SECTION("the same name is the same moment, and auto prefers it") {
    const std::vector<Paths> images = {{"a/0001.png", "a/0002.png"}, {"b/0002.png", "b/0003.png"}};
    const ImagePairing p = PairImages(cams, images, "auto");
    CHECK(p.rule == "name");
    CHECK(p.frames[0][1] == p.frames[1][0]);
    CHECK(p.frames[0][0] != p.frames[1][1]);
    CHECK(p.problems == std::vector<std::string>{"", ""});
  }
  SECTION("prefixed names pair by their number under auto, cam0_000123 style included") {
    const std::vector<Paths> images = {{"l/left01.jpg", "l/left02.jpg", "l/left10.jpg"},
                                       {"r/right01.jpg", "r/right10.jpg"}};
    const ImagePairing p = PairImages(cams, images, "auto");
    CHECK(p.rule == "number");
    CHECK(p.frames[0] == std::vector<int64_t>{1, 2, 10});
    CHECK(p.frames[1] == std::vector<int64_t>{1, 10});
    const ImagePairing q =
        PairImages(cams, {{"x/cam0_000123.png", "x/cam0_000124.png"}, {"y/cam1_000124.png"}}, "auto");
    CHECK(q.rule == "number");
    CHECK(q.frames[0] == std::vector<int64_t>{123, 124});
    CHECK(q.frames[1] == std::vector<int64_t>{124});
  }
  SECTION("order pairs the k-th images and needs as many in every folder") {
    const ImagePairing p = PairImages(cams, {{"l/a.png", "l/b.png"}, {"r/x.png", "r/y.png"}}, "order");
    CHECK(p.frames[0] == std::vector<int64_t>{0, 1});
    CHECK(p.frames[1] == std::vector<int64_t>{0, 1});
    CHECK_THROWS_WITH(PairImages(cams, {{"l/a.png", "l/b.png"}, {"r/x.png"}}, "order"),
                      Catch::Contains("as many images") && Catch::Contains("'right' has 1"));
  }
  SECTION("names without a shared name or number are refused under auto, naming a file of each") {
    CHECK_THROWS_WITH(
        PairImages(cams, {{"l/first.png"}, {"r/second.png"}}, "auto"),
        Catch::Contains("first.png") && Catch::Contains("second.png") && Catch::Contains("--pair-by order"));
  }
  SECTION("a folder that shares no moment under the chosen rule is named with one file of each") {
    const ImagePairing p = PairImages(cams, {{"l/left01.jpg"}, {"r/right01.jpg"}}, "name");
    CHECK_THAT(p.problems[1], Catch::Contains("share no moment") && Catch::Contains("right01.jpg") &&
                                  Catch::Contains("left01.jpg") && Catch::Contains("--pair-by name"));
    CHECK(!p.problems[0].empty());
  }
  SECTION("number pairing refuses a name without a number and two images with one number") {
    CHECK_THROWS_WITH(PairImages(cams, {{"l/a1.png", "l/b.png"}, {"r/c1.png"}}, "number"),
                      Catch::Contains("b.png") && Catch::Contains("no frame number"));
    CHECK_THROWS_WITH(PairImages(cams, {{"l/a1.png", "l/a01.png"}, {"r/c1.png"}}, "number"),
                      Catch::Contains("a1.png") && Catch::Contains("a01.png"));
  }
}

TEST_CASE("cornerSubPix after the SB detector brings checkerboard corners to a few hundredths of a pixel", "[detect]") {
  const BoardSpec board = ParseBoardSpec("checkerboard:10x7:0.025");
  std::map<std::string, double> rms_of;
  for (const char* refine : {"sb", "subpix"}) {
    const BoardDetector detector(board, refine);
    double sum = 0;
    int n = 0;
    for (int k = 0; k < 6; ++k) {
      INFO("refine " << refine << ", view " << k);
      const View v =
          Render(board, Pose({0.5 * std::sin(k), 0.4 * std::cos(1.7 * k), 0.3 * k}, board, 0.45 + 0.05 * k), 0.6);
      const auto d = detector.Detect(v.image, 0);
      REQUIRE(d.has_value());
      double worst = 0;
      const double rms = Rms(*d, v, &worst);
      if (std::string(refine) == "subpix") {
        CHECK(rms < 0.06);
        CHECK(worst < 0.2);
      }
      sum += rms * rms;
      ++n;
    }
    rms_of[refine] = std::sqrt(sum / n);
  }
  // Measured 0.034 px (subpix) and 0.095 px (SB's accuracy flag alone): the reason subpix is the default.
  INFO("sb " << rms_of["sb"] << " px, subpix " << rms_of["subpix"] << " px");
  CHECK(rms_of["subpix"] < 0.5 * rms_of["sb"]);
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
