// Aravis backend: GigE Vision and USB3 Vision cameras, and Aravis' in-process fake camera.
#include <arv.h>

#include <algorithm>
#include <cstring>
#include <mutex>

#include "capture/frame_source.h"
#include "core/error.h"

namespace handrig {

namespace {

// Serialises device control calls: Aravis' fake device and GenICam node trees are not safe for concurrent
// feature access from several threads on one camera (the trigger thread and the acquisition thread).
class AravisSource : public FrameSource {
 public:
  explicit AravisSource(const CameraSettings& s) : FrameSource(s) {
    const std::string where = "camera '" + s.name + "' (aravis id '" + s.id + "')";
    GError* error = nullptr;
    if (s.id.rfind("fake:", 0) == 0) {
      in_process_fake_ = true;
      ArvDevice* device = arv_fake_device_new(s.id.substr(5).c_str(), &error);
      if (!device) Fail(where, "cannot create the fake device", error);
      // In trigger mode Aravis 0.8's in-process fake stream produces a frame every 1/trigger_frequency s
      // (25 Hz by default) whether or not TriggerSoftware was executed. At the rig's rate it acts as a camera
      // answering each trigger with a fixed latency, which the recorder's grouping measures and takes off.
      arv_fake_camera_set_trigger_frequency(arv_fake_device_get_fake_camera(ARV_FAKE_DEVICE(device)), s.fps);
      camera_ = arv_camera_new_with_device(device, &error);
      if (!camera_) Fail(where, "cannot open the fake camera", error);
    } else if (s.id.rfind("gv:", 0) == 0) {
      // A GigE Vision device at a known address, opened without discovery (works over loopback).
      const std::string address = s.id.substr(3);
      GInetAddress* device_address = g_inet_address_new_from_string(address.c_str());
      if (!device_address) ThrowInput("{}: '{}' is not an IP address", where, address);
      GInetAddress* interface_address = g_inet_address_new_from_string(
          g_inet_address_get_is_loopback(device_address) ? "127.0.0.1" : "0.0.0.0");
      ArvDevice* device = arv_gv_device_new(interface_address, device_address, &error);
      g_object_unref(interface_address);
      g_object_unref(device_address);
      if (!device) Fail(where, "cannot connect", error);
      camera_ = arv_camera_new_with_device(device, &error);
      if (!camera_) Fail(where, "cannot open the camera", error);
    } else {
      camera_ = arv_camera_new(s.id.c_str(), &error);
      if (!camera_) Fail(where, "no such camera (device id, serial or address)", error);
    }
    gige_ = arv_camera_is_gv_device(camera_);
    Configure(where);
    if (gige_) {
      // Packet sockets need CAP_NET_RAW and did not deliver over loopback; the plain socket path works
      // everywhere. Automatic packet size finds the largest the link carries.
      arv_camera_gv_set_stream_options(camera_, ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
      arv_camera_gv_auto_packet_size(camera_, nullptr);
    }
    payload_ = arv_camera_get_payload(camera_, &error);
    if (error) Fail(where, "cannot read the payload size", error);
    stream_ = arv_camera_create_stream(camera_, nullptr, nullptr, &error);
    if (!stream_) Fail(where, "cannot create the stream", error);
    for (int i = 0; i < s.buffers; ++i) arv_stream_push_buffer(stream_, arv_buffer_new_allocate(payload_));
  }

  ~AravisSource() override {
    Stop();
    if (stream_) g_object_unref(stream_);
    if (camera_) g_object_unref(camera_);
  }

  void Start() override {
    std::lock_guard lock(control_);
    GError* error = nullptr;
    arv_camera_start_acquisition(camera_, &error);
    if (error) Fail("camera '" + settings_.name + "'", "cannot start acquisition", error);
    started_ = true;
  }

  void Stop() override {
    std::lock_guard lock(control_);
    if (!started_) return;
    started_ = false;
    arv_camera_stop_acquisition(camera_, nullptr);
  }

  void Trigger() override {
    if (disconnected_) return;
    std::lock_guard lock(control_);
    if (!started_) return;
    GError* error = nullptr;
    arv_camera_software_trigger(camera_, &error);
    if (error) {
      ++trigger_failures_;
      g_clear_error(&error);
    }
  }

  bool Next(SourceFrame* frame, int timeout_ms) override {
    ArvBuffer* buffer = arv_stream_timeout_pop_buffer(stream_, static_cast<guint64>(timeout_ms) * 1000);
    if (!buffer) return false;
    if (disconnected_) {  // the camera is gone: its buffers are recycled, nothing is delivered
      arv_stream_push_buffer(stream_, buffer);
      return false;
    }
    const ArvBufferStatus status = arv_buffer_get_status(buffer);
    bool ok = false;
    if (status == ARV_BUFFER_STATUS_SUCCESS) {
      size_t size = 0;
      const void* data = arv_buffer_get_image_data(buffer, &size);
      const int w = arv_buffer_get_image_width(buffer);
      const int h = arv_buffer_get_image_height(buffer);
      const int ch = settings_.channels();
      if (data && w == settings_.width && h == settings_.height && size >= static_cast<size_t>(w) * h * ch) {
        frame->image.create(h, w, ch == 1 ? CV_8UC1 : CV_8UC3);
        std::memcpy(frame->image.data, data, static_cast<size_t>(w) * h * ch);
        if (ch == 3 && arv_buffer_get_image_pixel_format(buffer) == ARV_PIXEL_FORMAT_RGB_8_PACKED) {
          for (size_t i = 0; i < frame->image.total(); ++i) std::swap(frame->image.data[3 * i], frame->image.data[3 * i + 2]);
        }
        frame->frame_id = static_cast<int64_t>(arv_buffer_get_frame_id(buffer));
        frame->device_timestamp_ns = static_cast<int64_t>(arv_buffer_get_timestamp(buffer));
        const int64_t system_ts = static_cast<int64_t>(arv_buffer_get_system_timestamp(buffer));
        frame->host_timestamp_ns = system_ts > 0 ? system_ts : HostNowNs();
        ok = true;
      }
    }
    arv_stream_push_buffer(stream_, buffer);
    if (ok) {
      ++delivered_;
    } else {
      ++failed_;
    }
    return ok;
  }

  int64_t frame_id_wrap() const override { return 65535; }
  bool follows_trigger_schedule() const override { return in_process_fake_; }

  void AddDriverStats(SourceStats* s) const override {
    const guint n = arv_stream_get_n_infos(stream_);
    for (guint i = 0; i < n; ++i)
      if (arv_stream_get_info_type(stream_, i) == G_TYPE_UINT64)
        s->driver[arv_stream_get_info_name(stream_, i)] = arv_stream_get_info_uint64(stream_, i);
    s->driver["trigger_failures"] = trigger_failures_;
  }

 private:
  [[noreturn]] static void Fail(const std::string& where, const std::string& what, GError* error) {
    const std::string message = error ? error->message : "unknown error";
    if (error) g_error_free(error);
    ThrowInput("{}: {}: {}", where, what, message);
  }

  // Sets the features by name; a refused value names the camera and the feature.
  void Configure(const std::string& where) {
    const auto& s = settings_;
    GError* error = nullptr;
    auto check = [&](const char* feature) {
      if (error) Fail(where, std::string("feature ") + feature + " refused", error);
    };
    arv_camera_set_acquisition_mode(camera_, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
    check("AcquisitionMode");
    const char* format = s.pixel_format == "Mono8" ? "Mono8" : "BGR8";
    arv_camera_set_pixel_format_from_string(camera_, format, &error);
    if (error && s.pixel_format == "BGR8") {
      g_clear_error(&error);
      arv_camera_set_pixel_format_from_string(camera_, "RGB8", &error);  // swapped on delivery
    }
    check("PixelFormat");
    arv_camera_set_integer(camera_, "Width", s.width, &error);
    check("Width");
    arv_camera_set_integer(camera_, "Height", s.height, &error);
    check("Height");
    if (arv_camera_get_integer(camera_, "Width", nullptr) != s.width ||
        arv_camera_get_integer(camera_, "Height", nullptr) != s.height)
      ThrowInput("{}: the camera did not accept {}x{}", where, s.width, s.height);
    if (s.exposure_us) {
      arv_camera_set_exposure_time(camera_, *s.exposure_us, &error);
      check("ExposureTime");
    }
    if (s.gain) {
      arv_camera_set_gain(camera_, *s.gain, &error);
      check("Gain");
    }
    if (s.trigger == "off") {
      arv_camera_clear_triggers(camera_, &error);
      check("TriggerMode");
      if (arv_camera_is_frame_rate_available(camera_, nullptr)) {
        arv_camera_set_frame_rate(camera_, s.fps, &error);
        check("AcquisitionFrameRate");
      }
    } else {
      // The trigger paces the camera: its own frame rate must not, or it ignores triggers that come early
      // (the fake cameras default to 25 Hz and then answer only 25 of 30 triggers a second).
      if (arv_camera_is_frame_rate_available(camera_, nullptr)) {
        double lo = 0, hi = 0;
        arv_camera_get_frame_rate_bounds(camera_, &lo, &hi, nullptr);
        if (hi > 0 && hi < s.fps) ThrowInput("{}: fps {} exceeds the camera's maximum {}", where, s.fps, hi);
      }
      arv_camera_set_trigger(camera_, s.trigger == "software" ? "Software" : s.trigger_source.c_str(), &error);
      check("TriggerSource");
      if (arv_camera_is_feature_available(camera_, "AcquisitionFrameRate", nullptr)) {
        double lo = 0, hi = 0;
        arv_camera_get_float_bounds(camera_, "AcquisitionFrameRate", &lo, &hi, nullptr);
        // Twice the trigger rate: a camera must never be the one that limits it (a higher rate could cap the
        // exposure time of a real camera).
        double rate = 2 * s.fps;
        if (hi > 0) rate = std::min(rate, hi);
        arv_camera_set_float(camera_, "AcquisitionFrameRate", rate, &error);
        g_clear_error(&error);  // cameras that fix the rate under a trigger refuse it; the trigger still rules
      }
    }
  }

  ArvCamera* camera_ = nullptr;
  ArvStream* stream_ = nullptr;
  guint payload_ = 0;
  bool gige_ = false;
  bool in_process_fake_ = false;
  bool started_ = false;
  std::mutex control_;
  std::atomic<uint64_t> trigger_failures_{0};
};

}  // namespace

std::unique_ptr<FrameSource> OpenAravisSource(const CameraSettings& settings) {
  return std::make_unique<AravisSource>(settings);
}

}  // namespace handrig
