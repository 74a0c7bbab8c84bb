#include <catch2/catch.hpp>

#include <opencv2/core.hpp>

#include <filesystem>

#include "capture/video_io.h"
#include "core/error.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

// A frame that differs everywhere from its neighbours: noise plus a moving gradient.
cv::Mat TestFrame(int index, int width, int height, int channels) {
  cv::Mat frame(height, width, channels == 1 ? CV_8UC1 : CV_8UC3);
  cv::RNG rng(1234 + index);
  rng.fill(frame, cv::RNG::UNIFORM, 0, 256);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width / 2; ++x) frame.ptr(y)[x * channels] = static_cast<uint8_t>((x + y + 7 * index) & 255);
  return frame;
}

void WriteFrames(const fs::path& path, const VideoWriterOptions& options, int n) {
  VideoWriter writer(path, options);
  for (int i = 0; i < n; ++i) writer.Write(TestFrame(i, options.width, options.height, options.channels));
  writer.Close();
  CHECK(writer.frames_written() == n);
  CHECK(writer.bytes_written() == static_cast<int64_t>(fs::file_size(path)));
}

bool Same(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

}  // namespace

TEST_CASE("FFV1 gray and colour frames read back bit for bit", "[video_io]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    VideoWriterOptions o;
    o.width = 96;
    o.height = 64;
    o.channels = channels;
    const fs::path path = dir / ("v" + std::to_string(channels) + ".mkv");
    WriteFrames(path, o, 12);
    VideoReader reader(path);
    CHECK(reader.width() == 96);
    CHECK(reader.height() == 64);
    CHECK(reader.channels() == channels);
    cv::Mat frame;
    int n = 0;
    while (reader.Read(&frame)) {
      INFO("channels " << channels << " frame " << n);
      CHECK(Same(frame, TestFrame(n, 96, 64, channels)));
      ++n;
    }
    CHECK(n == 12);
    CHECK(CountVideoFrames(path) == 12);
  }
}

TEST_CASE("every FFV1 setting is lossless, also from images that are views into larger buffers", "[video_io]") {
  test::TempDir dir;
  struct Setting {
    int level, slices;
    bool crc;
    const char* coder;
    int context;
  };
  for (const Setting& st : {Setting{1, 1, false, "rice", 0}, Setting{1, 1, false, "range", 1},
                            Setting{3, 4, true, "rice", 0}, Setting{3, 6, true, "rice", 0},
                            Setting{3, 1, false, "range", 0}}) {
    VideoWriterOptions o;
    o.width = 96;
    o.height = 64;
    o.ffv1_level = st.level;
    o.ffv1_slices = st.slices;
    o.ffv1_slicecrc = st.crc;
    o.ffv1_coder = st.coder;
    o.ffv1_context = st.context;
    INFO("level " << st.level << " slices " << st.slices << " coder " << st.coder << " context " << st.context);
    const fs::path path = dir / "s.mkv";
    // Gray frames are encoded straight from the image's memory: a region of a larger image (rows with gaps)
    // and an image that is changed right after it was written must both come back as written.
    std::vector<cv::Mat> written;
    {
      VideoWriter writer(path, o);
      for (int i = 0; i < 6; ++i) {
        cv::Mat big = TestFrame(i, 128, 80, 1);
        cv::Mat view = big(cv::Rect(5, 7, 96, 64));
        written.push_back(view.clone());
        writer.Write(view);
        big.setTo(0);
      }
      writer.Close();
    }
    VideoReader reader(path);
    cv::Mat frame;
    int n = 0;
    while (reader.Read(&frame)) {
      REQUIRE(n < 6);
      CHECK(Same(frame, written[n]));
      ++n;
    }
    CHECK(n == 6);
    fs::remove(path);
  }
  // Frames over 352x288 (handrig-synth's 480x270): libav needs at least 2 x 2 slices there.
  {
    VideoWriterOptions large;
    large.width = 480;
    large.height = 270;
    const fs::path path = dir / "large.mkv";
    WriteFrames(path, large, 3);
    VideoReader reader(path);
    cv::Mat frame;
    for (int i = 0; i < 3; ++i) {
      REQUIRE(reader.Read(&frame));
      CHECK(Same(frame, TestFrame(i, 480, 270, 1)));
    }
  }
  VideoWriterOptions bad;
  bad.width = bad.height = 32;
  bad.ffv1_slices = 2;  // no 2-slice grid in libav's FFV1
  CHECK_THROWS_WITH(bad.Check(), Catch::Contains("ffv1_slices"));
  bad.ffv1_slices = 6;
  CHECK_NOTHROW(bad.Check());
  bad.ffv1_slices = 1;
  bad.ffv1_level = 2;
  CHECK_THROWS_WITH(bad.Check(), Catch::Contains("ffv1_level"));
  bad.ffv1_level = 1;
  bad.ffv1_slices = 4;
  CHECK_THROWS_WITH(bad.Check(), Catch::Contains("ffv1_slices") && Catch::Contains("level 3"));
  bad.ffv1_slices = 1;
  bad.ffv1_coder = "huffman";
  CHECK_THROWS_WITH(bad.Check(), Catch::Contains("ffv1_coder"));
}

TEST_CASE("the same frames give the same bytes (bitexact FFV1 and MJPEG)", "[video_io]") {
  test::TempDir dir;
  for (std::string codec : {"ffv1", "mjpeg"}) {
    VideoWriterOptions o;
    o.codec = codec;
    o.width = 64;
    o.height = 48;
    o.channels = 3;
    WriteFrames(dir / "a.mkv", o, 5);
    WriteFrames(dir / "b.mkv", o, 5);
    INFO(codec);
    CHECK(test::ReadFile(dir / "a.mkv") == test::ReadFile(dir / "b.mkv"));
  }
}

TEST_CASE("MJPEG reads back close to the original with the writer's channels", "[video_io]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    VideoWriterOptions o;
    o.codec = "mjpeg";
    o.width = 64;
    o.height = 48;
    o.channels = channels;
    o.mjpeg_quality = 95;
    VideoWriter writer(dir / "m.mkv", o);
    cv::Mat smooth(48, 64, channels == 1 ? CV_8UC1 : CV_8UC3);
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 64 * channels; ++x) smooth.ptr(y)[x] = static_cast<uint8_t>(2 * (x / channels) + y);
    for (int i = 0; i < 4; ++i) writer.Write(smooth);
    writer.Close();
    VideoReader reader(dir / "m.mkv");
    cv::Mat frame;
    int n = 0;
    while (reader.Read(&frame)) {
      REQUIRE(frame.type() == smooth.type());
      CHECK(cv::norm(frame, smooth, cv::NORM_L1) / smooth.total() / channels < 3.0);
      ++n;
    }
    CHECK(n == 4);
  }
}

TEST_CASE("raw frames round trip and a partial last frame is ignored", "[video_io]") {
  test::TempDir dir;
  VideoWriterOptions o;
  o.codec = "raw";
  o.width = 32;
  o.height = 16;
  WriteFrames(dir / "r.raw", o, 7);
  CHECK(fs::file_size(dir / "r.raw") == 7u * 32 * 16);
  fs::resize_file(dir / "r.raw", 6u * 32 * 16 + 100);
  VideoReader reader(dir / "r.raw", 32, 16, 1);
  cv::Mat frame;
  int n = 0;
  while (reader.Read(&frame)) CHECK(Same(frame, TestFrame(n++, 32, 16, 1)));
  CHECK(n == 6);
  CHECK(CountVideoFrames(dir / "r.raw", 32, 16, 1) == 6);
  CHECK_THROWS_WITH(VideoReader(dir / "r.raw"), Catch::Contains("r.raw") && Catch::Contains("frame size"));
}

TEST_CASE("a truncated FFV1 file reads up to its last complete frame", "[video_io]") {
  test::TempDir dir;
  VideoWriterOptions o;
  o.width = 80;
  o.height = 60;
  WriteFrames(dir / "t.mkv", o, 40);
  const auto full = fs::file_size(dir / "t.mkv");
  for (double keep : {0.9, 0.5, 0.2}) {
    fs::copy_file(dir / "t.mkv", dir / "cut.mkv", fs::copy_options::overwrite_existing);
    fs::resize_file(dir / "cut.mkv", static_cast<uintmax_t>(full * keep));
    VideoReader reader(dir / "cut.mkv");
    cv::Mat frame;
    int n = 0;
    while (reader.Read(&frame)) {
      INFO("keep " << keep << " frame " << n);
      REQUIRE(Same(frame, TestFrame(n, 80, 60, 1)));
      ++n;
    }
    INFO("keep " << keep);
    CHECK(n >= static_cast<int>(40 * keep) - 2);
    CHECK(n < 40);
  }
}

TEST_CASE("video errors name the file and the field", "[video_io]") {
  test::TempDir dir;
  VideoWriterOptions o;
  o.width = 32;
  o.height = 32;
  o.codec = "h265";
  CHECK_THROWS_WITH(VideoWriter(dir / "x.mkv", o), Catch::Contains("x.mkv") && Catch::Contains("codec"));
  o.codec = "ffv1";
  VideoWriter writer(dir / "y.mkv", o);
  CHECK_THROWS_WITH(writer.Write(cv::Mat(16, 32, CV_8UC1)), Catch::Contains("y.mkv") && Catch::Contains("16"));
  CHECK_THROWS_WITH(VideoWriter(dir / "no" / "such" / "z.mkv", o), Catch::Contains("z.mkv"));
  test::WriteFile(dir / "junk.mkv", "this is not a video");
  CHECK_THROWS_WITH(VideoReader(dir / "junk.mkv"), Catch::Contains("junk.mkv"));
  CHECK_THROWS_WITH(VideoReader(dir / "missing.mkv"), Catch::Contains("missing.mkv"));
}
