#include "capture/buffer_book.h"

#include <ctime>

namespace handrig {

std::optional<BookedFrame> BufferBook::Complete(const BufferMetadata& m, int64_t realtime_minus_monotonic_ns) {
  if (m.status == BufferMetadata::Status::kCancelled) {
    ++cancelled_;
    return std::nullopt;
  }
  // A bad buffer still took its sequence number: feeding it keeps `missing` to the frames never reported.
  const std::optional<int64_t> seq = ids_.Next(m.sequence);
  if (!started_) {
    started_ = true;
    first_sequence_ = m.sequence;
  }
  if (!seq) return std::nullopt;  // counted as a duplicate by the tracker
  const int64_t frame_id = first_sequence_ + *seq;
  wraps_ = frame_id >> 32;
  if (m.status == BufferMetadata::Status::kError || m.bytes_used < m.bytes_needed) {
    ++failed_;
    return std::nullopt;
  }
  BookedFrame f;
  f.frame_id = frame_id;
  f.device_timestamp_ns = m.sensor_timestamp_ns.value_or(m.timestamp_ns);
  if (m.sensor_timestamp_ns) ++sensor_timestamps_;
  f.host_timestamp_ns = m.timestamp_ns + realtime_minus_monotonic_ns;
  ++delivered_;
  return f;
}

std::map<std::string, uint64_t> BufferBook::Counters() const {
  return {{"cancelled", static_cast<uint64_t>(cancelled_)},
          {"duplicate_sequences", static_cast<uint64_t>(duplicates())},
          {"missing_sequences", static_cast<uint64_t>(missing())},
          {"sequence_wraps", static_cast<uint64_t>(wraps_)},
          {"sensor_timestamps", static_cast<uint64_t>(sensor_timestamps_)}};
}

int64_t RealtimeMinusMonotonicNs() {
  timespec real, mono;
  clock_gettime(CLOCK_REALTIME, &real);
  clock_gettime(CLOCK_MONOTONIC, &mono);
  return (static_cast<int64_t>(real.tv_sec) - mono.tv_sec) * 1'000'000'000 + (real.tv_nsec - mono.tv_nsec);
}

}  // namespace handrig
