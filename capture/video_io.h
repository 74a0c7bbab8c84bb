// Per-camera video files: FFV1 (lossless) or MJPEG in Matroska through libav, or headerless raw frames.
// Owned by the recorder (capture/); the synthetic rig writes its footage through the same writer.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <string>

namespace handrig {

struct VideoWriterOptions {
  std::string codec = "ffv1";  // ffv1 | mjpeg | raw
  double fps = 30.0;
  int width = 0;
  int height = 0;
  int channels = 1;        // 1: gray (Mono8), 3: BGR
  int mjpeg_quality = 90;  // 1..100, mjpeg only
  // FFV1 encoder settings. The defaults are the cheapest lossless setting measured with one encoder thread
  // per file (bench_capture_record --encoders; docs/recording.md, "FFV1 settings").
  int ffv1_level = 3;               // 1 or 3 (3 carries slice CRCs)
  int ffv1_slices = 1;              // level 3: slices per frame (more cost more with one thread per encoder);
                                    // frames over 352x288 take at least 4 (libav's minimum there)
  bool ffv1_slicecrc = true;        // level 3: a damaged frame is detected, never shown
  std::string ffv1_coder = "rice";  // rice (Golomb-Rice) | range (range coder: smaller on clean images, slower)
  int ffv1_context = 0;             // 0 small, 1 large context model
  void Check() const;               // InputError naming the field
};

// Writes frames to one file. Frames must match the options' size and channels (CV_8UC1 or CV_8UC3).
// Errors (disk full, codec failure) throw InputError naming the file; frames written before stay readable.
class VideoWriter {
 public:
  VideoWriter(const std::filesystem::path& path, const VideoWriterOptions& options);
  ~VideoWriter();  // closes (finalises the container) if Close() was not called
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;

  void Write(const cv::Mat& frame);
  void Close();
  int64_t frames_written() const;
  int64_t bytes_written() const;
  const std::filesystem::path& path() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Reads frames back in order or by position (FFV1/MJPEG .mkv through libav; .raw with the size given).
// Not thread-safe: one reader per thread (or a lock around it). `decode_threads`: threads that decode the
// slices of one frame (FFV1 level 3 cuts a frame into slices; 0: one per core; MJPEG and raw ignore it).
class VideoReader {
 public:
  explicit VideoReader(const std::filesystem::path& path, int raw_width = 0, int raw_height = 0, int raw_channels = 1,
                       int decode_threads = 1);
  ~VideoReader();
  VideoReader(const VideoReader&) = delete;
  VideoReader& operator=(const VideoReader&) = delete;

  // Next frame (CV_8UC1 for gray sources, CV_8UC3 BGR otherwise); false at the end. A truncated file ends
  // early at the last complete frame.
  bool Read(cv::Mat* frame);
  // Image number `position` (0-based) of the file; false if past the end (a truncated file ends at its last
  // complete frame) or if that frame is damaged. FFV1/MJPEG are intra-only: it seeks and decodes that one
  // frame, never from the start; .raw: by byte offset. Read then continues with the frame after it.
  bool ReadAt(int64_t position, cv::Mat* frame);
  // Frames decodable, from the container's cues, or, when the file has none (a recording recovered after a
  // crash), from an index built once by reading its packets without decoding them.
  int64_t frame_count();
  // Diagnostics: packets demuxed and frames decoded so far (ReadAt decodes one frame and, on a file with
  // cues, reads at most the cluster before it).
  int64_t packets_read() const;
  int64_t frames_decoded() const;
  int width() const;
  int height() const;
  int channels() const;  // 1 or 3: what Read gives back

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Frames decodable in a file (a truncated file counts its complete frames). Raw files need the frame size.
int64_t CountVideoFrames(const std::filesystem::path& path, int raw_width = 0, int raw_height = 0,
                         int raw_channels = 1);

}  // namespace handrig
