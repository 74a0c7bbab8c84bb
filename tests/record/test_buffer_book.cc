// BufferBook: the frame bookkeeping of the libcamera backend, fed with the metadata libcamera gives
// (FrameMetadata status/sequence/timestamp, the request's SensorTimestamp). No camera is needed.
#include <catch2/catch.hpp>

#include "capture/buffer_book.h"

using namespace handrig;

namespace {

BufferMetadata Good(uint32_t sequence, int64_t timestamp_ns) {
  BufferMetadata m;
  m.sequence = sequence;
  m.timestamp_ns = timestamp_ns;
  m.bytes_used = m.bytes_needed = 320 * 240;
  return m;
}

}  // namespace

TEST_CASE("buffer book: sequences become frame ids, gaps are counted as lost frames", "[buffer_book]") {
  BufferBook book;
  const int64_t offset = 1'700'000'000'000'000'000;
  auto f = book.Complete(Good(7, 1'000'000), offset);
  REQUIRE(f);
  CHECK(f->frame_id == 7);  // the camera's own numbering, from its first frame
  CHECK(f->host_timestamp_ns == 1'000'000 + offset);
  CHECK(f->device_timestamp_ns == 1'000'000);  // no sensor timestamp: the completion time
  f = book.Complete(Good(8, 34'000'000), offset);
  REQUIRE(f);
  CHECK(f->frame_id == 8);
  f = book.Complete(Good(11, 134'000'000), offset);  // 9 and 10 never reported
  REQUIRE(f);
  CHECK(f->frame_id == 11);
  CHECK(book.missing() == 2);
  CHECK(book.delivered() == 3);
  CHECK_FALSE(book.Complete(Good(11, 135'000'000), offset));  // a repeated sequence
  CHECK_FALSE(book.Complete(Good(10, 136'000'000), offset));
  CHECK(book.duplicates() == 2);
  CHECK(book.delivered() == 3);
  CHECK(book.Counters().at("missing_sequences") == 2);
}

TEST_CASE("buffer book: the 32-bit sequence unwraps, ids keep counting", "[buffer_book]") {
  BufferBook book;
  CHECK(book.Complete(Good(4294967294u, 1), 0)->frame_id == 4294967294);
  CHECK(book.Complete(Good(4294967295u, 2), 0)->frame_id == 4294967295);
  CHECK(book.wraps() == 0);
  CHECK(book.Complete(Good(0, 3), 0)->frame_id == 4294967296);
  CHECK(book.wraps() == 1);
  CHECK(book.Complete(Good(2, 4), 0)->frame_id == 4294967298);  // 1 lost across the wrap
  CHECK(book.missing() == 1);
  CHECK(book.Counters().at("sequence_wraps") == 1);
}

TEST_CASE("buffer book: bad, short and cancelled buffers are counted and never delivered", "[buffer_book]") {
  BufferBook book;
  REQUIRE(book.Complete(Good(0, 10), 0));
  BufferMetadata bad = Good(1, 20);
  bad.status = BufferMetadata::Status::kError;
  CHECK_FALSE(book.Complete(bad, 0));
  BufferMetadata shorter = Good(2, 30);
  shorter.bytes_used = shorter.bytes_needed - 1;
  CHECK_FALSE(book.Complete(shorter, 0));
  CHECK(book.failed() == 2);
  CHECK(book.missing() == 0);  // the driver reported both frames: failed, not missing
  auto f = book.Complete(Good(3, 40), 0);
  REQUIRE(f);
  CHECK(f->frame_id == 3);
  BufferMetadata cancelled = Good(0, 0);
  cancelled.status = BufferMetadata::Status::kCancelled;  // returned unfilled at stop: sequence meaningless
  CHECK_FALSE(book.Complete(cancelled, 0));
  CHECK(book.cancelled() == 1);
  CHECK(book.duplicates() == 0);
  CHECK(book.delivered() == 2);
}

TEST_CASE("buffer book: the sensor timestamp is the device time, completion the host time", "[buffer_book]") {
  BufferBook book;
  BufferMetadata m = Good(5, 50'000'000);
  m.sensor_timestamp_ns = 41'000'000;  // start of exposure, before the buffer completed
  const auto f = book.Complete(m, 1'000);
  REQUIRE(f);
  CHECK(f->device_timestamp_ns == 41'000'000);
  CHECK(f->host_timestamp_ns == 50'001'000);
  CHECK(book.sensor_timestamps() == 1);
  // The live offset maps monotonic onto the wall clock: now on the monotonic clock lands near HostNowNs().
  timespec mono;
  clock_gettime(CLOCK_MONOTONIC, &mono);
  const int64_t mono_ns = static_cast<int64_t>(mono.tv_sec) * 1'000'000'000 + mono.tv_nsec;
  CHECK(std::abs(mono_ns + RealtimeMinusMonotonicNs() - HostNowNs()) < 50'000'000);
}
