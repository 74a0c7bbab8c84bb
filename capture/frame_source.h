// Camera sources: one interface, five backends (Aravis, V4L2, libcamera, replay, synthetic).
// The recorder (capture/record/) acquires through this interface only. docs/recording.md.
#pragma once

#include <opencv2/core.hpp>

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace handrig {

// What a camera is asked to do (one [[cameras]] entry of a rig config, defaults applied).
struct CameraSettings {
  std::string name;             // the camera's name in the session (folder name)
  std::string backend;          // aravis, v4l2, libcamera, replay, synthetic
  std::string id;               // aravis: "fake:SERIAL" (in-process fake), "gv:ADDRESS", or a device id/serial/
                                // address for arv_camera_new; v4l2: /dev/videoN; libcamera: camera id;
                                // replay: the session folder; synthetic: a seed (any text)
  std::string replay_camera;    // replay: the camera of that session (default: name)
  int width = 640;
  int height = 480;
  std::string pixel_format = "Mono8";  // Mono8 or BGR8
  double fps = 30.0;
  std::optional<double> exposure_us;
  std::optional<double> gain;
  std::string trigger = "software";    // software | hardware (TriggerSource Line0) | off (free run)
  std::string trigger_source = "Line0";  // hardware trigger line
  int buffers = 16;                    // preallocated stream buffers
  bool replay_paced = true;            // replay: deliver at the recorded rate
  std::string host;                    // multi-host rigs: the [[hosts]] entry whose node records the camera
  int channels() const { return pixel_format == "BGR8" ? 3 : 1; }
  void Check() const;  // InputError naming the camera and the key
};

// One delivered frame. The image is owned (copied out of the driver's buffer, which goes straight back).
struct SourceFrame {
  cv::Mat image;                    // CV_8UC1 (Mono8) or CV_8UC3 (BGR8), width x height
  int64_t frame_id = 0;             // the camera's own id as delivered (GigE: 16 bit, wraps 65535 -> 1)
  int64_t device_timestamp_ns = 0;  // the camera's clock (0 where the device has none)
  int64_t host_timestamp_ns = 0;    // CLOCK_REALTIME when the frame reached the host
  std::optional<int64_t> group;     // replay: the frame group recorded with it
};

// Counters a source keeps (the recorder adds its own queue and writer counters).
struct SourceStats {
  int64_t delivered = 0;   // good frames handed out
  int64_t failed = 0;      // buffers with a bad status (missing packets, timeout, size mismatch, aborted)
  int64_t missing = 0;     // gaps in the frame id sequence (frames the camera or the transport lost)
  std::map<std::string, uint64_t> driver;  // the driver's own counters (Aravis stream infos, ...)
};

// Frame-id bookkeeping shared by the backends: unwraps ids that wrap (GigE 16 bit: 65535 -> 1, 0 unused)
// and counts the ids skipped. The first id becomes sequence 0.
class FrameIdTracker {
 public:
  // wrap: the id modulus (65535 for 16-bit GigE ids that skip 0; 0 = ids never wrap).
  explicit FrameIdTracker(int64_t wrap = 0) : wrap_(wrap) {}
  // The frame's sequence number from the first frame (0, 1, 2, ...; a gap means lost frames).
  // A repeated or backward id (a duplicate) returns nullopt and is counted.
  std::optional<int64_t> Next(int64_t frame_id);
  int64_t missing() const { return missing_; }
  int64_t duplicates() const { return duplicates_; }
  int64_t last_sequence() const { return last_; }

 private:
  int64_t wrap_;
  bool started_ = false;
  int64_t first_raw_ = 0;
  int64_t prev_raw_ = 0;
  int64_t last_ = -1;
  int64_t missing_ = 0;
  int64_t duplicates_ = 0;
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;
  const CameraSettings& settings() const { return settings_; }

  // Arms the camera (trigger mode as configured) and starts streaming.
  virtual void Start() = 0;
  // Stops streaming; frames already delivered stay valid. Idempotent.
  virtual void Stop() = 0;
  // Waits up to timeout_ms for the next good frame. false: nothing within the timeout (or the end of a
  // replay, see finished()). Bad buffers are counted in stats().failed and skipped.
  virtual bool Next(SourceFrame* frame, int timeout_ms) = 0;
  // Fires one software trigger (TriggerSoftware). Only called in software-trigger mode.
  virtual void Trigger() = 0;
  virtual bool supports_software_trigger() const { return true; }
  // True when the device produces its frames on the trigger schedule without waiting for each
  // TriggerSoftware (Aravis 0.8's in-process fake camera): its frames are matched to the scheduled trigger
  // times rather than to when each trigger was sent.
  virtual bool follows_trigger_schedule() const { return false; }
  // The modulus of this backend's frame ids (65535 for GigE Vision's 16-bit ids, 0 when they never wrap).
  virtual int64_t frame_id_wrap() const { return 0; }
  // Replay: true once every recorded frame was delivered.
  virtual bool finished() const { return false; }
  // The counters every backend keeps (delivered, failed, missing) and the backend's own driver counters.
  // Safe to call from any thread while frames flow.
  SourceStats stats() const;
  // Test hook and operator action: the camera stops delivering (as if unplugged). Default: no effect.
  virtual void Disconnect() { disconnected_ = true; }

 protected:
  explicit FrameSource(CameraSettings settings) : settings_(std::move(settings)) {}
  // The backend's own counters (Aravis stream infos, libcamera buffer bookkeeping); default none.
  virtual void AddDriverStats(SourceStats* /*stats*/) const {}
  CameraSettings settings_;
  std::atomic<bool> disconnected_{false};
  std::atomic<int64_t> delivered_{0};  // good frames handed out by Next
  std::atomic<int64_t> failed_{0};     // bad buffers skipped
  std::atomic<int64_t> missing_{0};    // frames the backend knows it lost (sequence gaps it saw)
};

// Opens the backend named by settings.backend. InputError names the camera when it cannot be opened or
// configured (unknown device, unsupported size or pixel format, feature refused).
std::unique_ptr<FrameSource> OpenSource(const CameraSettings& settings);

// Backends (each in its own capture/*_source.cc).
std::unique_ptr<FrameSource> OpenAravisSource(const CameraSettings& settings);
std::unique_ptr<FrameSource> OpenV4l2Source(const CameraSettings& settings);
std::unique_ptr<FrameSource> OpenLibcameraSource(const CameraSettings& settings);
std::unique_ptr<FrameSource> OpenReplaySource(const CameraSettings& settings);
std::unique_ptr<FrameSource> OpenSyntheticSource(const CameraSettings& settings);
// The ids of the cameras libcamera's CameraManager lists on this machine (possibly none).
std::vector<std::string> ListLibcameraCameras();

// The synthetic source's frame content: a test pattern whose first row encodes the frame id (8 bytes,
// little endian, from pixel 0), so a test can tell every frame apart after a lossless round trip.
cv::Mat SyntheticFrame(int64_t frame_id, int width, int height, int channels, uint32_t seed);
int64_t SyntheticFrameId(const cv::Mat& frame);

// CLOCK_REALTIME in nanoseconds.
int64_t HostNowNs();

}  // namespace handrig
