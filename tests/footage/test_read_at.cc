// VideoReader::ReadAt and frame_count: random access to FFV1, MJPEG and raw files written by VideoWriter,
// compared with sequential reads; truncated and crashed (cue-less) files.
#include <catch2/catch.hpp>
#include <filesystem>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

#include "capture/video_io.h"
#include "tests/footage/footage_util.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

std::vector<cv::Mat> ReadAll(const fs::path& path, int w = 0, int h = 0, int c = 1) {
  VideoReader reader(path, w, h, c);
  std::vector<cv::Mat> frames;
  cv::Mat frame;
  while (reader.Read(&frame)) frames.push_back(frame.clone());
  return frames;
}

// Every position in a shuffled order, twice, through one reader: each image equals the sequential read's.
void CheckRandomAccess(const fs::path& path, const std::vector<cv::Mat>& sequential, int w = 0, int h = 0, int c = 1) {
  VideoReader reader(path, w, h, c);
  REQUIRE(reader.frame_count() == static_cast<int64_t>(sequential.size()));
  std::vector<int64_t> order;
  for (int round = 0; round < 2; ++round)
    for (int64_t i = 0; i < static_cast<int64_t>(sequential.size()); ++i) order.push_back(i);
  std::shuffle(order.begin(), order.end(), std::mt19937(7));
  const int64_t decoded_before = reader.frames_decoded();
  cv::Mat frame;
  for (int64_t p : order) {
    INFO(path.filename().string() << " position " << p);
    REQUIRE(reader.ReadAt(p, &frame));
    REQUIRE(test::SameImage(frame, sequential[p]));
  }
  // Intra-only: one decode per request, nothing decoded on the way to it.
  CHECK(reader.frames_decoded() - decoded_before == static_cast<int64_t>(order.size()));
  CHECK_FALSE(reader.ReadAt(static_cast<int64_t>(sequential.size()), &frame));
  CHECK_FALSE(reader.ReadAt(-1, &frame));
}

VideoWriterOptions Options(const std::string& codec, int w, int h, int channels) {
  VideoWriterOptions o;
  o.codec = codec;
  o.width = w;
  o.height = h;
  o.channels = channels;
  return o;
}

}  // namespace

TEST_CASE("ReadAt gives FFV1 frames bit for bit at any position, across clusters", "[read_at]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    // 75 frames at 30 fps: three Matroska clusters (one second each).
    const auto o = Options("ffv1", 96, 64, channels);
    const fs::path path = dir / ("v" + std::to_string(channels) + ".mkv");
    test::WriteFootage(path, o, 75);
    const auto sequential = ReadAll(path);
    REQUIRE(sequential.size() == 75u);
    for (int i = 0; i < 75; ++i) REQUIRE(test::SameImage(sequential[i], test::FootageFrame(i, 96, 64, channels)));
    CheckRandomAccess(path, sequential);
  }
}

TEST_CASE("ReadAt on a finished file seeks through its cues instead of reading from the start", "[read_at]") {
  test::TempDir dir;
  const auto o = Options("ffv1", 64, 48, 1);
  test::WriteFootage(dir / "long.mkv", o, 300);  // ten clusters
  VideoReader reader(dir / "long.mkv");
  CHECK(reader.frame_count() == 300);
  const int64_t after_index = reader.packets_read();
  CHECK(after_index < 100);  // the cues gave the index; only the last cluster was read
  cv::Mat frame;
  REQUIRE(reader.ReadAt(290, &frame));
  CHECK(test::SameImage(frame, test::FootageFrame(290, 64, 48, 1)));
  REQUIRE(reader.ReadAt(5, &frame));
  CHECK(test::SameImage(frame, test::FootageFrame(5, 64, 48, 1)));
  REQUIRE(reader.ReadAt(150, &frame));
  CHECK(test::SameImage(frame, test::FootageFrame(150, 64, 48, 1)));
  // Each jump reads at most the cluster (30 frames) before the frame, never the file up to it.
  CHECK(reader.packets_read() - after_index <= 3 * 31);
  CHECK(reader.frames_decoded() == 3);  // one per ReadAt: a file with cues is complete, the index decodes none
}

TEST_CASE("Slice-threaded FFV1 decoding gives the frames one thread gives", "[read_at]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    // 640x360: libav cuts it into at least 4 slices, which the decoder's threads share.
    auto o = Options("ffv1", 640, 360, channels);
    o.ffv1_slices = 4;
    const fs::path path = dir / ("s" + std::to_string(channels) + ".mkv");
    test::WriteFootage(path, o, 6);
    VideoReader one(path, 0, 0, 1, 1), cores(path, 0, 0, 1, 0), three(path, 0, 0, 1, 3);
    cv::Mat a, b, c;
    for (int64_t p : {4, 0, 5, 2}) {
      INFO("channels " << channels << " position " << p);
      REQUIRE(one.ReadAt(p, &a));
      REQUIRE(cores.ReadAt(p, &b));
      REQUIRE(three.ReadAt(p, &c));
      CHECK(test::SameImage(a, test::FootageFrame(static_cast<int>(p), 640, 360, channels)));
      CHECK(test::SameImage(a, b));
      CHECK(test::SameImage(a, c));
    }
  }
  CHECK_THROWS_WITH(VideoReader(dir / "s1.mkv", 0, 0, 1, -1), Catch::Contains("decode_threads"));
}

TEST_CASE("ReadAt on MJPEG gives what a sequential read gives", "[read_at]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    auto o = Options("mjpeg", 64, 48, channels);
    const fs::path path = dir / ("m" + std::to_string(channels) + ".mkv");
    test::WriteFootage(path, o, 40);
    const auto sequential = ReadAll(path);
    REQUIRE(sequential.size() == 40u);
    CheckRandomAccess(path, sequential);
  }
}

TEST_CASE("ReadAt on raw files goes by byte offset, a partial last frame is past the end", "[read_at]") {
  test::TempDir dir;
  for (int channels : {1, 3}) {
    const auto o = Options("raw", 40, 30, channels);
    const fs::path path = dir / ("r" + std::to_string(channels) + ".raw");
    test::WriteFootage(path, o, 9);
    fs::resize_file(path, 8u * 40 * 30 * channels + 17);
    const auto sequential = ReadAll(path, 40, 30, channels);
    REQUIRE(sequential.size() == 8u);
    for (int i = 0; i < 8; ++i) REQUIRE(test::SameImage(sequential[i], test::FootageFrame(i, 40, 30, channels)));
    CheckRandomAccess(path, sequential, 40, 30, channels);
  }
}

TEST_CASE("Read continues after the frame ReadAt gave", "[read_at]") {
  test::TempDir dir;
  for (const std::string codec : {"ffv1", "raw"}) {
    const auto o = Options(codec, 48, 32, 1);
    const fs::path path = dir / ("c." + std::string(codec == "raw" ? "raw" : "mkv"));
    test::WriteFootage(path, o, 50);
    VideoReader reader(path, 48, 32, 1);
    cv::Mat frame;
    REQUIRE(reader.Read(&frame));
    CHECK(test::SameImage(frame, test::FootageFrame(0, 48, 32, 1)));
    REQUIRE(reader.ReadAt(40, &frame));
    int next = 41;
    while (reader.Read(&frame)) {
      INFO(codec << " frame " << next);
      REQUIRE(test::SameImage(frame, test::FootageFrame(next, 48, 32, 1)));
      ++next;
    }
    CHECK(next == 50);
    REQUIRE(reader.ReadAt(3, &frame));
    REQUIRE(reader.Read(&frame));
    CHECK(test::SameImage(frame, test::FootageFrame(4, 48, 32, 1)));
  }
}

TEST_CASE("A truncated file: frames before the cut decode at any position, the rest are past the end", "[read_at]") {
  test::TempDir dir;
  const auto o = Options("ffv1", 80, 60, 1);
  test::WriteFootage(dir / "t.mkv", o, 70);
  const auto full = fs::file_size(dir / "t.mkv");
  for (double keep : {0.95, 0.6, 0.25}) {
    INFO("keep " << keep);
    const fs::path cut = dir / "cut.mkv";
    fs::copy_file(dir / "t.mkv", cut, fs::copy_options::overwrite_existing);
    fs::resize_file(cut, static_cast<uintmax_t>(full * keep));
    const auto sequential = ReadAll(cut);
    CHECK(sequential.size() >= static_cast<size_t>(70 * keep) - 2);
    CHECK(sequential.size() < 70u);
    for (size_t i = 0; i < sequential.size(); ++i)
      REQUIRE(test::SameImage(sequential[i], test::FootageFrame(i, 80, 60, 1)));
    CheckRandomAccess(cut, sequential);
  }
}

TEST_CASE("A file whose writer was killed (no cues) is indexed from its packets", "[read_at]") {
  test::TempDir dir;
  for (const std::string codec : {"ffv1", "mjpeg"}) {
    INFO(codec);
    const auto o = Options(codec, 64, 48, 1);
    const fs::path path = dir / (codec + ".mkv");
    test::WriteFootageAndCrash(path, o, 65);
    const auto sequential = ReadAll(path);
    // Every packet the muxer let go of is on disk (it holds back the last one); the cues are missing.
    REQUIRE(sequential.size() >= 64u);
    REQUIRE(sequential.size() <= 65u);
    if (codec == "ffv1")
      for (size_t i = 0; i < sequential.size(); ++i)
        REQUIRE(test::SameImage(sequential[i], test::FootageFrame(static_cast<int>(i), 64, 48, 1)));
    CheckRandomAccess(path, sequential);
    // Cut inside the last frame's packet: that frame is past the end, the others stay.
    fs::resize_file(path, fs::file_size(path) - 100);
    const auto cut = ReadAll(path);
    CHECK(cut.size() == sequential.size() - 1);
    CheckRandomAccess(path, cut);
  }
}

TEST_CASE("A frame damaged in the middle of a file fails alone, the frames around it still come", "[read_at]") {
  test::TempDir dir;
  // Level 3 with slice CRCs (the default): one slice at 96x64, 2 x 2 slices at 400x300.
  const auto [w, h] = GENERATE(std::pair{96, 64}, std::pair{400, 300});
  INFO(w << "x" << h);
  const auto o = Options("ffv1", w, h, 1);
  const fs::path path = dir / "d.mkv";
  test::WriteFootage(path, o, 12);
  std::string bytes = test::ReadFile(path);
  for (size_t i = bytes.size() / 2; i < bytes.size() / 2 + 64; ++i) bytes[i] = static_cast<char>(~bytes[i]);
  test::WriteFile(path, bytes);
  VideoReader reader(path);
  REQUIRE(reader.frame_count() == 12);
  int failed = 0;
  cv::Mat frame;
  for (int64_t p = 11; p >= 0; --p) {
    if (!reader.ReadAt(p, &frame)) {
      ++failed;
      continue;
    }
    INFO("position " << p);
    CHECK(test::SameImage(frame, test::FootageFrame(static_cast<int>(p), w, h, 1)));
  }
  CHECK(failed == 1);
  // Sequential reading stops at the damaged frame.
  CHECK(CountVideoFrames(path) < 12);
}
