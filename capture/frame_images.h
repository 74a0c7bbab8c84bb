// The images of a session's frames, by the catalogue's frame map, decoded on demand, cached and prefetched
// in the background: what the annotator shows (docs/footage-access.md). Qt-free.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "core/catalog.h"

namespace handrig {

struct FrameImageStoreOptions {
  int64_t cache_bytes = int64_t{2} << 30;  // decoded images kept (LRU), bytes (reduced copies included)
  int prefetch_threads = 2;                // background decoders
  int decode_threads = 0;                  // per file: threads decoding one frame's FFV1 slices (0: one per core)
  int reduced_min_px = 240;                // reduced copies (by 2, 4, 8, ...) are made while their smaller side
                                           // stays >= this (0: none)
  void Check() const;                      // InputError naming the field
};

struct FrameImageResult {
  cv::Mat image;        // CV_8UC1 or CV_8UC3; empty when unavailable
  std::string problem;  // why it is unavailable (names the file: missing, truncated before this frame,
                        // hole in the recording, undecodable), empty when `image` is set
  bool from_cache = false;
  // `image` reduced by 2, 4, 8, ... (reduced[i] by 2^(i+1), area average, size image / 2^(i+1) rounded
  // down), made by the decoding thread: what a view draws the image small from, without touching all its
  // pixels.
  std::vector<cv::Mat> reduced;
};

struct FrameImageStats {
  int64_t cached_images = 0;
  int64_t cached_bytes = 0;
  int64_t hits = 0;       // Get answered from the cache (or by a decode already in flight)
  int64_t misses = 0;     // Get that had to decode
  int64_t decoded = 0;    // images decoded (Get and prefetch)
  int64_t failed = 0;     // views that had no image (missing file, hole, past the end, undecodable)
  int64_t queued = 0;     // views waiting for a prefetch thread
  int64_t in_flight = 0;  // views being decoded now
};

// `image` reduced by 2, 4, 8, ... while the smaller side stays >= min_px (element i by 2^(i+1), area
// average of the 2x2 blocks of element i-1; odd last rows and columns dropped); empty for min_px 0.
std::vector<cv::Mat> ReducedCopies(const cv::Mat& image, int min_px);

// Images of a session's frames, by the catalogue's frame map (FrameImage: recording + position).
// Thread-safe; never throws for a missing or damaged file (it becomes `problem`).
class FrameImageStore {
 public:
  FrameImageStore(std::filesystem::path session_root, std::vector<RecordingInfo> recordings,
                  std::vector<CameraInfo> cameras, FrameImageStoreOptions options = {});
  ~FrameImageStore();  // stops the prefetch threads
  FrameImageStore(const FrameImageStore&) = delete;
  FrameImageStore& operator=(const FrameImageStore&) = delete;

  FrameImageResult Get(const FrameImage& view);  // decodes now unless cached (or being prefetched: waits)
  void Prefetch(std::vector<FrameImage> views);  // queued for background decode; returns at once;
                                                 // a newer Prefetch call replaces the pending queue
  void Clear();                                  // drop every decoded image ("Clear cache")
  FrameImageStats stats() const;
  // Waits until nothing is queued or being decoded (prefetch finished), at most timeout_ms; true if so.
  bool WaitIdle(int timeout_ms) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace handrig
