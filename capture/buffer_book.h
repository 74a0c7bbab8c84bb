// Frame bookkeeping for drivers that number their buffers with a 32-bit sequence and stamp them on the
// monotonic clock (libcamera's FrameMetadata, V4L2's v4l2_buffer): which completed buffers become frames,
// their frame ids (the sequence unwrapped to 64 bit), their timestamps, and the counters. A plain class with
// no driver types, so that unit tests feed it metadata (docs/recording.md, "libcamera").
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>

#include "capture/frame_source.h"

namespace handrig {

// What the driver said about one completed buffer.
struct BufferMetadata {
  enum class Status { kSuccess, kError, kCancelled };
  Status status = Status::kSuccess;
  uint32_t sequence = 0;                       // the driver's frame counter (wraps at 2^32)
  int64_t timestamp_ns = 0;                    // CLOCK_MONOTONIC: when the buffer completed on the host
  std::optional<int64_t> sensor_timestamp_ns;  // CLOCK_MONOTONIC: start of exposure (libcamera SensorTimestamp)
  uint64_t bytes_used = 0;                     // what the driver filled
  uint64_t bytes_needed = 0;                   // what a whole frame takes (stride x height)
};

// The frame a good buffer becomes.
struct BookedFrame {
  int64_t frame_id = 0;             // the sequence unwrapped: first sequence + frames since (never wraps)
  int64_t device_timestamp_ns = 0;  // sensor timestamp where the driver gives one, else the completion time
  int64_t host_timestamp_ns = 0;    // the completion time on CLOCK_REALTIME
};

class BufferBook {
 public:
  // A completed buffer. realtime_minus_monotonic_ns maps the driver's monotonic clock onto the wall clock
  // (RealtimeMinusMonotonicNs() when live; tests pass a fixed offset). nullopt: not a frame (bad status, short
  // buffer, cancelled at stop, or a repeated sequence), counted.
  std::optional<BookedFrame> Complete(const BufferMetadata& m, int64_t realtime_minus_monotonic_ns);

  int64_t delivered() const { return delivered_; }
  int64_t failed() const { return failed_; }                // error status or short buffer: a frame lost by the driver
  int64_t cancelled() const { return cancelled_; }          // returned unfilled at stop: no frame was made
  int64_t missing() const { return ids_.missing(); }        // sequences never reported: frames lost upstream
  int64_t duplicates() const { return ids_.duplicates(); }  // a sequence at or behind one already seen
  int64_t wraps() const { return wraps_; }                  // times the 32-bit sequence wrapped
  int64_t sensor_timestamps() const { return sensor_timestamps_; }  // frames stamped by the sensor
  // The counters for SourceStats::driver.
  std::map<std::string, uint64_t> Counters() const;

 private:
  FrameIdTracker ids_{int64_t{1} << 32};
  bool started_ = false;
  int64_t first_sequence_ = 0;
  int64_t delivered_ = 0;
  int64_t failed_ = 0;
  int64_t cancelled_ = 0;
  int64_t wraps_ = 0;
  int64_t sensor_timestamps_ = 0;
};

// CLOCK_REALTIME - CLOCK_MONOTONIC now, in nanoseconds.
int64_t RealtimeMinusMonotonicNs();

}  // namespace handrig
