// libcamera backend (Debian 12: libcamera 0.0.3; its C++ API differs from later versions): one process-wide
// CameraManager, the camera by id, a VideoRecording stream configured and validated, a FrameBufferAllocator
// whose dmabuf planes are mmapped once, one Request per buffer, requestCompleted feeding a bounded queue,
// FrameDurationLimits / ExposureTime / AnalogueGain controls, FrameMetadata sequence and timestamp and the
// request's SensorTimestamp through BufferBook (capture/buffer_book.h). libcamera has no trigger input: free
// run only (rig_config checks it).
#include <libcamera/libcamera.h>
#include <spdlog/spdlog.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <map>
#include <mutex>
#include <sstream>
#include <vector>

#include "capture/buffer_book.h"
#include "capture/frame_source.h"
#include "core/error.h"

namespace handrig {

namespace lc = libcamera;

namespace {

// libcamera allows one CameraManager per process: every source (and the device test) shares this one, which
// lives while any of them holds it.
std::shared_ptr<lc::CameraManager> SharedCameraManager() {
  static std::mutex mutex;
  static std::weak_ptr<lc::CameraManager> shared;
  std::lock_guard lock(mutex);
  if (auto manager = shared.lock()) return manager;
  auto manager = std::shared_ptr<lc::CameraManager>(new lc::CameraManager(), [](lc::CameraManager* m) {
    m->stop();
    delete m;
  });
  const int rc = manager->start();
  if (rc < 0) ThrowInput("libcamera: the camera manager did not start: {}", std::strerror(-rc));
  shared = manager;
  return manager;
}

// A control's bound as a number (libcamera 0.0.3 ControlValue::get asserts on a type mismatch).
std::optional<double> Number(const lc::ControlValue& v) {
  if (v.isArray() || v.isNone()) return std::nullopt;
  switch (v.type()) {
    case lc::ControlTypeInteger32:
      return v.get<int32_t>();
    case lc::ControlTypeInteger64:
      return static_cast<double>(v.get<int64_t>());
    case lc::ControlTypeFloat:
      return v.get<float>();
    default:
      return std::nullopt;
  }
}

std::string ControlNames(const lc::ControlInfoMap& controls) {
  std::vector<std::string> names;
  for (const auto& [id, info] : controls) names.push_back(id->name());
  std::sort(names.begin(), names.end());
  std::string out;
  for (const auto& n : names) out += (out.empty() ? "" : ", ") + n;
  return out.empty() ? "none" : out;
}

class LibcameraSource : public FrameSource {
 public:
  explicit LibcameraSource(const CameraSettings& s) : FrameSource(s) {
    where_ = "camera '" + s.name + "' (libcamera id '" + s.id + "')";
    manager_ = SharedCameraManager();
    camera_ = manager_->get(s.id);
    if (!camera_) {
      std::string ids;
      for (const auto& c : manager_->cameras()) ids += (ids.empty() ? "" : ", ") + c->id();
      ThrowInput("{}: no such camera (libcamera {} lists: {})", where_, lc::CameraManager::version(),
                 ids.empty() ? "no cameras" : ids);
    }
    if (camera_->acquire() < 0) ThrowInput("{}: the camera is in use by another process", where_);
    acquired_ = true;
    try {
      Configure();
      SetControls();
      allocator_ = std::make_unique<lc::FrameBufferAllocator>(camera_);
      if (allocator_->allocate(stream_) < 0) ThrowInput("{}: cannot allocate stream buffers", where_);
      for (const auto& buffer : allocator_->buffers(stream_)) {
        MapBuffer(buffer.get());
        std::unique_ptr<lc::Request> request = camera_->createRequest(requests_.size());
        if (!request) ThrowInput("{}: cannot create a request", where_);
        if (request->addBuffer(stream_, buffer.get()) < 0) ThrowInput("{}: cannot add a buffer to a request", where_);
        requests_.push_back(std::move(request));
      }
    } catch (...) {
      Release();  // a camera refused here is released for the next attempt
      throw;
    }
    camera_->requestCompleted.connect(this, &LibcameraSource::OnRequestCompleted);
    camera_->disconnected.connect(this, &LibcameraSource::OnDisconnected);
    connected_ = true;
  }

  ~LibcameraSource() override {
    Stop();
    if (connected_) {
      camera_->requestCompleted.disconnect(this);
      camera_->disconnected.disconnect(this);
    }
    Release();
  }

  void Start() override {
    std::lock_guard control(control_);
    if (started_) return;
    {
      std::lock_guard lock(mutex_);
      running_ = true;
    }
    const int rc = camera_->start(&start_controls_);
    if (rc < 0) {
      std::lock_guard lock(mutex_);
      running_ = false;
      ThrowInput("{}: cannot start: {}", where_, std::strerror(-rc));
    }
    started_ = true;
    for (auto& request : requests_) {
      request->reuse(lc::Request::ReuseBuffers);  // a request cancelled by an earlier Stop is pending again
      if (camera_->queueRequest(request.get()) < 0) ThrowInput("{}: cannot queue a request", where_);
    }
  }

  void Stop() override {
    std::lock_guard control(control_);
    {
      std::lock_guard lock(mutex_);
      running_ = false;
      ready_.notify_all();
    }
    if (!started_) return;
    started_ = false;
    // Pending requests complete synchronously as cancelled (counted, not requeued).
    camera_->stop();
  }

  void Trigger() override {}
  bool supports_software_trigger() const override { return false; }

  bool Next(SourceFrame* frame, int timeout_ms) override {
    std::unique_lock lock(mutex_);
    if (!ready_.wait_for(lock, std::chrono::milliseconds(timeout_ms), [&] { return !queue_.empty() || !running_; }))
      return false;
    if (queue_.empty() || disconnected_) return false;
    *frame = std::move(queue_.front());
    queue_.pop_front();
    ++delivered_;
    return true;
  }

 protected:
  void AddDriverStats(SourceStats* s) const override {
    std::lock_guard lock(mutex_);
    s->driver = book_.Counters();
    s->driver["queue_overflows"] = static_cast<uint64_t>(queue_overflows_);
    s->driver["requeue_failures"] = static_cast<uint64_t>(requeue_failures_);
  }

 private:
  void Release() {
    requests_.clear();
    if (allocator_ && stream_) allocator_->free(stream_);
    allocator_.reset();
    for (const auto& [base, length] : maps_) munmap(base, length);
    maps_.clear();
    if (acquired_) camera_->release();
    acquired_ = false;
  }

  struct Format {
    lc::PixelFormat pixel_format;
    bool swap_red_blue;  // memory order R,G,B: swapped into OpenCV's B,G,R
  };

  // Size and pixel format through generateConfiguration + validate. DRM fourcc naming: libcamera's RGB888 is
  // B,G,R in memory (OpenCV's BGR8 as is), BGR888 is R,G,B. 0.0.3 has R8 for 8-bit grey (no Y8); most cameras
  // offer only YUV, whose first plane (Y, 8 bit) is the grey image: YUV420 and NV12 are taken for Mono8 too.
  void Configure() {
    const bool mono = settings_.pixel_format == "Mono8";
    const std::vector<Format> wanted =
        mono ? std::vector<Format>{{lc::formats::R8, false}, {lc::formats::YUV420, false}, {lc::formats::NV12, false}}
             : std::vector<Format>{{lc::formats::RGB888, false}, {lc::formats::BGR888, true}};
    std::string tried;
    for (const Format& f : wanted) {
      config_ = camera_->generateConfiguration({lc::StreamRole::VideoRecording});
      if (!config_ || config_->empty()) ThrowInput("{}: the camera offers no video stream", where_);
      lc::StreamConfiguration& sc = config_->at(0);
      sc.pixelFormat = f.pixel_format;
      sc.size = lc::Size(settings_.width, settings_.height);
      sc.bufferCount = settings_.buffers;
      const std::string asked = sc.toString() + " x" + std::to_string(settings_.buffers);
      const lc::CameraConfiguration::Status status = config_->validate();
      if (status == lc::CameraConfiguration::Invalid) {
        tried += asked + ": invalid; ";
        continue;
      }
      if (status == lc::CameraConfiguration::Adjusted)
        tried += asked + " adjusted to " + sc.toString() + " x" + std::to_string(sc.bufferCount) + "; ";
      if (sc.pixelFormat != f.pixel_format || sc.size != lc::Size(settings_.width, settings_.height))
        continue;  // the recorder stores what was asked for: another format, or none
      if (status == lc::CameraConfiguration::Adjusted)
        spdlog::info("{}: libcamera adjusted the configuration: {}", where_, tried);
      format_ = f;
      stride_ = sc.stride;
      if (camera_->configure(config_.get()) < 0) ThrowInput("{}: configure {} failed", where_, sc.toString());
      stream_ = sc.stream();
      return;
    }
    std::string offered;
    if (config_ && !config_->empty())
      for (const lc::PixelFormat& p : config_->at(0).formats().pixelformats()) {
        offered += (offered.empty() ? "" : ", ") + p.toString() + " (";
        std::string sizes;
        for (const lc::Size& z : config_->at(0).formats().sizes(p)) sizes += (sizes.empty() ? "" : " ") + z.toString();
        offered += sizes + ")";
      }
    ThrowInput("{}: no stream for {} {}x{}: {}the camera offers {}", where_, settings_.pixel_format, settings_.width,
               settings_.height, tried, offered.empty() ? "nothing" : offered);
  }

  // FrameDurationLimits pins the frame rate; ExposureTime (with auto-exposure off) and AnalogueGain where
  // asked. A requested control the camera lacks, or a value outside its range, names the control.
  void SetControls() {
    const lc::ControlInfoMap& controls = camera_->controls();
    start_controls_ = lc::ControlList(controls);
    auto range = [&](const lc::ControlId& id, double value, const char* key) {
      const auto it = controls.find(&id);
      if (it == controls.end())
        ThrowInput("{}: {} = {} needs the {} control, which this camera lacks (it has: {})", where_, key, value,
                   id.name(), ControlNames(controls));
      const std::optional<double> lo = Number(it->second.min()), hi = Number(it->second.max());
      if ((lo && value < *lo) || (hi && *hi > 0 && value > *hi))
        ThrowInput("{}: {} = {} is outside the camera's {} range [{}, {}]", where_, key, value, id.name(),
                   lo.value_or(0), hi.value_or(0));
    };
    if (controls.find(&lc::controls::FrameDurationLimits) == controls.end()) {
      spdlog::warn(
          "{}: the camera has no FrameDurationLimits control: it runs at its own frame rate, not {} fps "
          "(free-run grouping by timestamp still applies)",
          where_, settings_.fps);
    } else {
      const int64_t duration_us = static_cast<int64_t>(1e6 / settings_.fps + 0.5);
      range(lc::controls::FrameDurationLimits, static_cast<double>(duration_us), "fps (frame duration in us)");
      start_controls_.set(lc::controls::FrameDurationLimits, {duration_us, duration_us});
    }
    if (settings_.exposure_us) {
      range(lc::controls::ExposureTime, *settings_.exposure_us, "exposure_us");
      if (controls.find(&lc::controls::AeEnable) != controls.end()) start_controls_.set(lc::controls::AeEnable, false);
      start_controls_.set(lc::controls::ExposureTime, static_cast<int32_t>(*settings_.exposure_us));
    }
    if (settings_.gain) {
      range(lc::controls::AnalogueGain, *settings_.gain, "gain (analogue gain factor)");
      start_controls_.set(lc::controls::AnalogueGain, static_cast<float>(*settings_.gain));
    }
  }

  // Each dmabuf is mapped once, whole (planes of one buffer may share a descriptor at different offsets).
  void MapBuffer(const lc::FrameBuffer* buffer) {
    const lc::FrameBuffer::Plane& plane = buffer->planes().at(0);
    const int fd = plane.fd.get();
    auto mapped = fd_maps_.find(fd);
    if (mapped == fd_maps_.end()) {
      const off_t length = lseek(fd, 0, SEEK_END);
      if (length <= 0) ThrowInput("{}: cannot size a dmabuf: {}", where_, std::strerror(errno));
      void* base = mmap(nullptr, static_cast<size_t>(length), PROT_READ, MAP_SHARED, fd, 0);
      if (base == MAP_FAILED) ThrowInput("{}: cannot mmap a dmabuf: {}", where_, std::strerror(errno));
      maps_.emplace_back(base, static_cast<size_t>(length));
      mapped = fd_maps_.emplace(fd, maps_.size() - 1).first;
    }
    const auto& [base, length] = maps_[mapped->second];
    const size_t offset = plane.offset == lc::FrameBuffer::Plane::kInvalidOffset ? 0 : plane.offset;
    if (offset + plane.length > length) ThrowInput("{}: a plane lies outside its dmabuf", where_);
    planes_[buffer] = {static_cast<const uint8_t*>(base) + offset, plane.length};
  }

  // libcamera's thread: book the buffer, copy a good frame out of it into the queue (a full queue drops the
  // frame and counts it; the recorder sees the id gap), give the buffer straight back.
  void OnRequestCompleted(lc::Request* request) {
    const lc::FrameBuffer* buffer = request->findBuffer(stream_);
    if (!buffer) return;
    const lc::FrameMetadata& fm = buffer->metadata();
    BufferMetadata m;
    m.status = request->status() == lc::Request::RequestCancelled || fm.status == lc::FrameMetadata::FrameCancelled
                   ? BufferMetadata::Status::kCancelled
               : fm.status == lc::FrameMetadata::FrameError ? BufferMetadata::Status::kError
                                                            : BufferMetadata::Status::kSuccess;
    m.sequence = fm.sequence;
    m.timestamp_ns = static_cast<int64_t>(fm.timestamp);
    if (const auto sensor = request->metadata().get(lc::controls::SensorTimestamp)) m.sensor_timestamp_ns = *sensor;
    const int w = settings_.width, h = settings_.height, ch = settings_.channels();
    m.bytes_needed = static_cast<uint64_t>(stride_) * (h - 1) + static_cast<uint64_t>(w) * ch;
    m.bytes_used = fm.planes().empty() ? 0 : fm.planes()[0].bytesused;
    const auto& [data, length] = planes_.at(buffer);
    if (length < m.bytes_needed) m.bytes_used = 0;  // a mapping too small for the frame: a bad buffer
    std::optional<BookedFrame> booked;
    {
      std::lock_guard lock(mutex_);
      booked = book_.Complete(m, RealtimeMinusMonotonicNs());
      failed_ = book_.failed();
      missing_ = book_.missing();
    }
    if (booked && !disconnected_) {
      SourceFrame f;
      {
        f.image.create(h, w, ch == 1 ? CV_8UC1 : CV_8UC3);
        for (int y = 0; y < h; ++y) std::memcpy(f.image.ptr(y), data + static_cast<size_t>(y) * stride_, w * ch);
        if (format_.swap_red_blue)
          for (size_t i = 0; i < f.image.total(); ++i) std::swap(f.image.data[3 * i], f.image.data[3 * i + 2]);
        f.frame_id = booked->frame_id;
        f.device_timestamp_ns = booked->device_timestamp_ns;
        f.host_timestamp_ns = booked->host_timestamp_ns;
        std::lock_guard lock(mutex_);
        if (queue_.size() < static_cast<size_t>(settings_.buffers)) {
          queue_.push_back(std::move(f));
          ready_.notify_one();
        } else {
          ++queue_overflows_;
        }
      }
    }
    if (m.status == BufferMetadata::Status::kCancelled) return;
    std::lock_guard lock(mutex_);
    if (!running_) return;
    request->reuse(lc::Request::ReuseBuffers);
    if (camera_->queueRequest(request) < 0) ++requeue_failures_;
  }

  void OnDisconnected() {
    spdlog::warn("{}: libcamera reports the camera disconnected", where_);
    disconnected_ = true;
    std::lock_guard lock(mutex_);
    ready_.notify_all();
  }

  std::string where_;
  std::shared_ptr<lc::CameraManager> manager_;
  std::shared_ptr<lc::Camera> camera_;
  bool acquired_ = false;
  bool connected_ = false;
  std::unique_ptr<lc::CameraConfiguration> config_;
  lc::Stream* stream_ = nullptr;
  Format format_{};
  unsigned int stride_ = 0;
  lc::ControlList start_controls_;
  std::unique_ptr<lc::FrameBufferAllocator> allocator_;
  std::vector<std::unique_ptr<lc::Request>> requests_;
  std::vector<std::pair<void*, size_t>> maps_;
  std::map<int, size_t> fd_maps_;
  std::map<const lc::FrameBuffer*, std::pair<const uint8_t*, size_t>> planes_;
  std::mutex control_;        // Start/Stop
  mutable std::mutex mutex_;  // queue, book, running
  std::condition_variable ready_;
  std::deque<SourceFrame> queue_;
  BufferBook book_;
  bool running_ = false;
  bool started_ = false;
  int64_t queue_overflows_ = 0;
  int64_t requeue_failures_ = 0;
};

}  // namespace

std::unique_ptr<FrameSource> OpenLibcameraSource(const CameraSettings& settings) {
  return std::make_unique<LibcameraSource>(settings);
}

std::vector<std::string> ListLibcameraCameras() {
  const auto manager = SharedCameraManager();
  std::vector<std::string> ids;
  for (const auto& c : manager->cameras()) ids.push_back(c->id());
  return ids;
}

}  // namespace handrig
