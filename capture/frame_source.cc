#include "capture/frame_source.h"

#include <opencv2/imgproc.hpp>

#include <chrono>
#include <algorithm>
#include <condition_variable>
#include <deque>
#include <cstring>
#include <ctime>
#include <functional>
#include <mutex>
#include <thread>

#include "core/error.h"

namespace handrig {

int64_t HostNowNs() {
  timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

void CameraSettings::Check() const {
  const std::string where = "camera '" + name + "'";
  static const char* kBackends[] = {"aravis", "v4l2", "libcamera", "replay", "synthetic"};
  bool known = false;
  for (const char* b : kBackends) known = known || backend == b;
  if (!known) ThrowInput("{}: backend '{}' is not one of aravis, v4l2, libcamera, replay, synthetic", where, backend);
  if (backend != "synthetic" && id.empty()) ThrowInput("{}: id is required for backend {}", where, backend);
  if (width < 16 || height < 16 || width > 16384 || height > 16384)
    ThrowInput("{}: width/height {}x{} must be within 16..16384", where, width, height);
  if (pixel_format != "Mono8" && pixel_format != "BGR8")
    ThrowInput("{}: pixel_format '{}' is not Mono8 or BGR8", where, pixel_format);
  if (!(fps > 0) || fps > 1000) ThrowInput("{}: fps {} must be in (0, 1000]", where, fps);
  if (exposure_us && !(*exposure_us > 0 && *exposure_us <= 1e8))
    ThrowInput("{}: exposure_us {} must be in (0, 1e8] microseconds", where, *exposure_us);
  if (gain && !(*gain >= 0 && *gain <= 1000)) ThrowInput("{}: gain {} must be in [0, 1000]", where, *gain);
  if (trigger != "software" && trigger != "hardware" && trigger != "off")
    ThrowInput("{}: trigger '{}' is not software, hardware or off", where, trigger);
  if (buffers < 2 || buffers > 1024) ThrowInput("{}: buffers {} must be within 2..1024", where, buffers);
}

std::optional<int64_t> FrameIdTracker::Next(int64_t raw) {
  if (!started_) {
    started_ = true;
    first_raw_ = prev_raw_ = raw;
    last_ = 0;
    return 0;
  }
  int64_t delta = raw - prev_raw_;
  if (wrap_ > 0 && delta < 0) {
    // 65535 -> 1 is a step of one; a small step backwards is a duplicate, not 65000 lost frames.
    if (delta + wrap_ > wrap_ / 2) {
      ++duplicates_;
      return std::nullopt;
    }
    delta += wrap_;
  }
  if (delta <= 0) {
    ++duplicates_;
    return std::nullopt;
  }
  prev_raw_ = raw;
  missing_ += delta - 1;
  last_ += delta;
  return last_;
}

cv::Mat SyntheticFrame(int64_t frame_id, int width, int height, int channels, uint32_t seed) {
  cv::Mat image(height, width, channels == 1 ? CV_8UC1 : CV_8UC3);
  // A diagonal ramp that moves one pixel per frame plus a bright bar sweeping across: every frame differs.
  const int shift = static_cast<int>(frame_id % 256);
  const int bar = static_cast<int>((frame_id * 4) % width);
  for (int y = 0; y < height; ++y) {
    uint8_t* row = image.ptr(y);
    for (int x = 0; x < width; ++x) {
      uint8_t v = static_cast<uint8_t>(x + y + shift + seed);
      if (x >= bar && x < bar + 8) v = 255;
      for (int c = 0; c < channels; ++c) row[x * channels + c] = static_cast<uint8_t>(v + 40 * c);
    }
  }
  uint8_t* first = image.ptr(0);
  for (int i = 0; i < 8 && i * channels < width * channels; ++i)
    for (int c = 0; c < channels; ++c) first[i * channels + c] = static_cast<uint8_t>((frame_id >> (8 * i)) & 0xff);
  return image;
}

SourceStats FrameSource::stats() const {
  SourceStats s;
  s.delivered = delivered_;
  s.failed = failed_;
  s.missing = missing_;
  AddDriverStats(&s);
  return s;
}

int64_t SyntheticFrameId(const cv::Mat& frame) {
  int64_t id = 0;
  const uint8_t* first = frame.ptr(0);
  for (int i = 0; i < 8; ++i) id |= static_cast<int64_t>(first[i * frame.channels()]) << (8 * i);
  return id;
}

namespace {

// Live frames of a moving test pattern, free-running at fps or one per software trigger. Self-contained:
// the recorder builds without the renderer (capture/synth/); the app layer can plug rendered frames in
// through the same interface.
class SyntheticSource : public FrameSource {
 public:
  explicit SyntheticSource(const CameraSettings& s) : FrameSource(s), seed_(static_cast<uint32_t>(std::hash<std::string>()(s.id + s.name))) {
    // Pre-render a small ring of frames: rendering every frame of 50 cameras would measure the pattern, not the
    // recorder. The frame id is stamped into each delivered copy.
    for (int i = 0; i < 8; ++i) ring_.push_back(SyntheticFrame(i * 37, s.width, s.height, s.channels(), seed_));
  }
  ~SyntheticSource() override { Stop(); }

  void Start() override {
    std::lock_guard lock(mutex_);
    running_ = true;
    next_due_ = std::chrono::steady_clock::now();
  }
  void Stop() override {
    std::lock_guard lock(mutex_);
    running_ = false;
    cv_.notify_all();
  }
  void Trigger() override {
    std::lock_guard lock(mutex_);
    if (!running_) return;
    ++pending_triggers_;
    trigger_ns_.push_back(HostNowNs());
    cv_.notify_all();
  }
  bool Next(SourceFrame* frame, int timeout_ms) override {
    std::unique_lock lock(mutex_);
    int64_t exposure_ns = 0;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
    if (settings_.trigger == "off") {
      // Free run: one frame per period.
      const auto due = next_due_;
      if (due > deadline) {
        cv_.wait_until(lock, deadline, [&] { return !running_; });
        return false;
      }
      cv_.wait_until(lock, due, [&] { return !running_; });
      if (!running_ || disconnected_) return false;
      next_due_ = due + std::chrono::nanoseconds(static_cast<int64_t>(1e9 / settings_.fps));
      // Stamped at its exposure (the due time), as a camera stamps a frame, not when the reader came for it.
      const auto late = std::chrono::steady_clock::now() - due;
      exposure_ns = HostNowNs() - std::max<int64_t>(0, std::chrono::duration_cast<std::chrono::nanoseconds>(late).count());
    } else {
      if (!cv_.wait_until(lock, deadline, [&] { return !running_ || pending_triggers_ > 0; })) return false;
      if (!running_) return false;
      --pending_triggers_;
      exposure_ns = trigger_ns_.front();  // exposed when triggered, however late the reader comes
      trigger_ns_.pop_front();
      if (disconnected_) return false;
    }
    const int64_t id = 1 + (next_id_++ % 65535);  // GigE-like 16-bit ids so the wrap path runs here too
    frame->image = ring_[(next_id_ - 1) % ring_.size()].clone();
    uint8_t* first = frame->image.ptr(0);
    const int ch = frame->image.channels();
    for (int i = 0; i < 8 && i < frame->image.cols; ++i)
      for (int c = 0; c < ch; ++c) first[i * ch + c] = static_cast<uint8_t>((id >> (8 * i)) & 0xff);
    frame->frame_id = id;
    frame->host_timestamp_ns = exposure_ns;
    frame->device_timestamp_ns = exposure_ns;
    ++delivered_;
    return true;
  }
  int64_t frame_id_wrap() const override { return 65535; }

 private:
  uint32_t seed_;
  std::vector<cv::Mat> ring_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  bool running_ = false;
  int pending_triggers_ = 0;
  std::deque<int64_t> trigger_ns_;  // host time of each pending trigger
  int64_t next_id_ = 0;
  std::chrono::steady_clock::time_point next_due_;
};

}  // namespace

std::unique_ptr<FrameSource> OpenSyntheticSource(const CameraSettings& settings) {
  return std::make_unique<SyntheticSource>(settings);
}

std::unique_ptr<FrameSource> OpenSource(const CameraSettings& settings) {
  settings.Check();
  if (settings.backend == "aravis") return OpenAravisSource(settings);
  if (settings.backend == "v4l2") return OpenV4l2Source(settings);
  if (settings.backend == "libcamera") return OpenLibcameraSource(settings);
  if (settings.backend == "replay") return OpenReplaySource(settings);
  return OpenSyntheticSource(settings);
}

}  // namespace handrig
