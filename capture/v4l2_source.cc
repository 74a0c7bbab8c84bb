// V4L2 backend: mmap streaming from /dev/videoN with format negotiation; frame ids are v4l2_buffer.sequence
// (32 bit), device timestamps v4l2_buffer.timestamp. V4L2 has no software trigger: free run only.
#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <opencv2/imgproc.hpp>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <vector>

#include "capture/buffer_book.h"
#include "capture/frame_source.h"
#include "core/error.h"

namespace handrig {

namespace {

int Ioctl(int fd, unsigned long request, void* arg) {
  int rc;
  do {
    rc = ioctl(fd, request, arg);
  } while (rc == -1 && errno == EINTR);
  return rc;
}

std::string FourCc(uint32_t f) {
  return {static_cast<char>(f & 0xff), static_cast<char>((f >> 8) & 0xff), static_cast<char>((f >> 16) & 0xff),
          static_cast<char>((f >> 24) & 0xff)};
}

class V4l2Source : public FrameSource {
 public:
  explicit V4l2Source(const CameraSettings& s) : FrameSource(s) {
    where_ = "camera '" + s.name + "' (" + s.id + ")";
    fd_ = open(s.id.c_str(), O_RDWR | O_NONBLOCK);
    if (fd_ < 0) ThrowInput("{}: cannot open: {}", where_, std::strerror(errno));
    v4l2_capability cap{};
    if (Ioctl(fd_, VIDIOC_QUERYCAP, &cap) < 0) Fail("VIDIOC_QUERYCAP");
    const uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
    if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) ThrowInput("{}: not a video capture device", where_);
    if (!(caps & V4L2_CAP_STREAMING)) ThrowInput("{}: does not support streaming i/o", where_);
    Negotiate();
    v4l2_streamparm parm{};
    parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    parm.parm.capture.timeperframe.numerator = 1000;
    parm.parm.capture.timeperframe.denominator = static_cast<uint32_t>(s.fps * 1000);
    Ioctl(fd_, VIDIOC_S_PARM, &parm);  // drivers without frame-rate control keep their own rate
    v4l2_requestbuffers req{};
    req.count = static_cast<uint32_t>(s.buffers);
    req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    req.memory = V4L2_MEMORY_MMAP;
    if (Ioctl(fd_, VIDIOC_REQBUFS, &req) < 0) Fail("VIDIOC_REQBUFS");
    if (req.count < 2) ThrowInput("{}: the driver granted {} buffers, need at least 2", where_, req.count);
    for (uint32_t i = 0; i < req.count; ++i) {
      v4l2_buffer buf{};
      buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      buf.memory = V4L2_MEMORY_MMAP;
      buf.index = i;
      if (Ioctl(fd_, VIDIOC_QUERYBUF, &buf) < 0) Fail("VIDIOC_QUERYBUF");
      void* p = mmap(nullptr, buf.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, buf.m.offset);
      if (p == MAP_FAILED) Fail("mmap");
      maps_.push_back({p, buf.length});
    }
  }

  ~V4l2Source() override {
    Stop();
    for (auto& m : maps_) munmap(m.first, m.second);
    if (fd_ >= 0) close(fd_);
  }

  void Start() override {
    for (uint32_t i = 0; i < maps_.size(); ++i) {
      v4l2_buffer buf{};
      buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      buf.memory = V4L2_MEMORY_MMAP;
      buf.index = i;
      if (Ioctl(fd_, VIDIOC_QBUF, &buf) < 0) Fail("VIDIOC_QBUF");
    }
    v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (Ioctl(fd_, VIDIOC_STREAMON, &type) < 0) Fail("VIDIOC_STREAMON");
    streaming_ = true;
  }

  void Stop() override {
    if (!streaming_) return;
    streaming_ = false;
    v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    Ioctl(fd_, VIDIOC_STREAMOFF, &type);
  }

  void Trigger() override {}
  bool supports_software_trigger() const override { return false; }
  int64_t frame_id_wrap() const override { return int64_t{1} << 32; }

  bool Next(SourceFrame* frame, int timeout_ms) override {
    if (!streaming_ || disconnected_) return false;
    pollfd p{fd_, POLLIN, 0};
    const int rc = poll(&p, 1, timeout_ms);
    if (rc <= 0) return false;
    v4l2_buffer buf{};
    buf.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buf.memory = V4L2_MEMORY_MMAP;
    if (Ioctl(fd_, VIDIOC_DQBUF, &buf) < 0) {
      if (errno == EAGAIN) return false;
      ++failed_;
      return false;
    }
    const bool ok = !(buf.flags & V4L2_BUF_FLAG_ERROR) && Convert(maps_[buf.index].first, buf.bytesused, frame);
    if (ok) {
      frame->frame_id = buf.sequence;
      const int64_t device_ns = static_cast<int64_t>(buf.timestamp.tv_sec) * 1'000'000'000 + buf.timestamp.tv_usec * 1000;
      frame->device_timestamp_ns = device_ns;
      // Monotonic driver timestamps are mapped onto the wall clock so they compare across cameras and hosts.
      if ((buf.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) {
        frame->host_timestamp_ns = device_ns + RealtimeMinusMonotonicNs();
      } else {
        frame->host_timestamp_ns = HostNowNs();
      }
      ++delivered_;
    } else {
      ++failed_;
    }
    if (Ioctl(fd_, VIDIOC_QBUF, &buf) < 0) ++failed_;
    return ok;
  }

 private:
  [[noreturn]] void Fail(const char* what) { ThrowInput("{}: {} failed: {}", where_, what, std::strerror(errno)); }

  // Prefers the native format (GREY for Mono8, BGR24 for BGR8), then YUYV, converted on delivery.
  void Negotiate() {
    const bool mono = settings_.pixel_format == "Mono8";
    const std::vector<uint32_t> wanted = mono ? std::vector<uint32_t>{V4L2_PIX_FMT_GREY, V4L2_PIX_FMT_YUYV}
                                              : std::vector<uint32_t>{V4L2_PIX_FMT_BGR24, V4L2_PIX_FMT_YUYV};
    std::string offered;
    for (uint32_t f : wanted) {
      v4l2_format fmt{};
      fmt.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      fmt.fmt.pix.width = settings_.width;
      fmt.fmt.pix.height = settings_.height;
      fmt.fmt.pix.pixelformat = f;
      fmt.fmt.pix.field = V4L2_FIELD_NONE;
      if (Ioctl(fd_, VIDIOC_S_FMT, &fmt) < 0) continue;
      offered += FourCc(fmt.fmt.pix.pixelformat) + " " + std::to_string(fmt.fmt.pix.width) + "x" +
                 std::to_string(fmt.fmt.pix.height) + "; ";
      if (fmt.fmt.pix.pixelformat == f && static_cast<int>(fmt.fmt.pix.width) == settings_.width &&
          static_cast<int>(fmt.fmt.pix.height) == settings_.height) {
        pixfmt_ = f;
        stride_ = fmt.fmt.pix.bytesperline;
        return;
      }
    }
    ThrowInput("{}: no format for {} {}x{} (the driver offered: {})", where_, settings_.pixel_format, settings_.width,
               settings_.height, offered.empty() ? "nothing" : offered);
  }

  bool Convert(const void* data, uint32_t bytes, SourceFrame* frame) {
    const int w = settings_.width, h = settings_.height;
    const bool mono = settings_.pixel_format == "Mono8";
    const uint8_t* src = static_cast<const uint8_t*>(data);
    if (pixfmt_ == V4L2_PIX_FMT_YUYV) {
      if (bytes < stride_ * h) return false;
      cv::Mat yuyv(h, w, CV_8UC2, const_cast<uint8_t*>(src), stride_);
      cv::cvtColor(yuyv, frame->image, mono ? cv::COLOR_YUV2GRAY_YUYV : cv::COLOR_YUV2BGR_YUYV);
      return true;
    }
    if (bytes < stride_ * (h - 1) + static_cast<uint32_t>(w * (mono ? 1 : 3))) return false;
    cv::Mat view(h, w, mono ? CV_8UC1 : CV_8UC3, const_cast<uint8_t*>(src), stride_);
    frame->image = view.clone();
    return true;
  }

  std::string where_;
  int fd_ = -1;
  uint32_t pixfmt_ = 0;
  uint32_t stride_ = 0;
  std::vector<std::pair<void*, size_t>> maps_;
  bool streaming_ = false;
};

}  // namespace

std::unique_ptr<FrameSource> OpenV4l2Source(const CameraSettings& settings) {
  return std::make_unique<V4l2Source>(settings);
}

}  // namespace handrig
