// The recording engine: sources -> per-camera bounded queues -> per-camera writers, a sync grouper that
// gives every frame its group (holes stay explicit), software triggers, a status line, disk limits and an
// orderly stop. docs/recording.md.
#pragma once

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "capture/frame_source.h"
#include "capture/record/rig_config.h"
#include "capture/session_layout.h"

namespace handrig {

// The writer boundary: one per camera, fed by the camera's writer thread. Errors throw InputError naming the
// file; the recorder then stops in order and keeps what was written.
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  // Stores the image and its sidecar row (the sink fills row.position).
  virtual void Write(const cv::Mat& image, SidecarRow row) = 0;
  virtual void Close() = 0;  // finalises the open segment
  virtual int64_t bytes_written() const = 0;
};

// The default sink: video files and sidecars in time-sliced segments (segment = group / frames_per_segment),
// sidecar rows flushed one by one.
std::unique_ptr<FrameSink> MakeSegmentWriter(const std::filesystem::path& session_dir, const CameraSettings& camera,
                                             const RigConfig& rig);

struct CameraStatus {
  std::string name;
  int64_t delivered = 0;     // frames the source handed over
  int64_t written = 0;       // frames stored
  int64_t queue_drops = 0;   // frames dropped because the writer fell behind (queue full)
  int64_t missing = 0;       // frame ids the camera or transport skipped
  int64_t sync_rejects = 0;  // free run: frames outside the tolerance of every group; duplicates
  int64_t write_drops = 0;   // frames not stored after this camera's writer failed
  int64_t beyond_end = 0;    // frames for groups past --frames (made before the stop reached the camera)
  int64_t failed = 0;        // bad buffers reported by the source
  int queue_fill = 0;        // frames waiting now
  int queue_peak = 0;
  int stalls = 0;            // times the camera went silent past stall_timeout_s
  bool stopped = false;      // silent at the end of the recording (disconnected)
  int64_t skipped = 0;       // groups the camera delivered nothing for (transport loss, ignored trigger)
  int64_t resyncs = 0;       // software trigger: re-anchorings after the camera skipped or repeated triggers
  double max_trigger_lag_ms = 0;
  double fps = 0;            // stored frames per second over the last status interval
  nlohmann::json driver;     // the source's own counters
};

struct RecordStatus {
  double elapsed_s = 0;
  int64_t groups = 0;          // groups started (triggers fired or group clock ticks)
  double aggregate_fps = 0;    // stored frames per second, all cameras
  std::string slowest_camera;
  double slowest_fps = 0;
  double max_queue_fill = 0;   // fraction of the fullest queue
  double write_mb_s = 0;
  double disk_free_mb = 0;
  double disk_used_percent = 0;
  std::vector<CameraStatus> cameras;
  std::string Line() const;    // the one-line live status
};

struct RecordOptions {
  std::filesystem::path out_dir;   // the session folder (created; must be empty or absent)
  std::string session_name;        // manifest name
  std::string category;            // manifest category (motion class of the take)
  double duration_s = 0;           // 0: until stopped
  int64_t max_groups = 0;          // --frames: stop after this many groups (0: no limit)
  const std::atomic<bool>* stop = nullptr;  // external stop (SIGINT/SIGTERM)
  double status_interval_s = 1.0;
  std::function<void(const RecordStatus&)> on_status;  // called every interval (default: log the line)
  // Multi-host takes (capture/record/node.h): the recorder arms every camera, calls on_armed, then waits
  // until *start_at_ns holds a time (CLOCK_REALTIME, > 0) and that time comes. Software sync fires trigger k
  // at start + k periods, free run counts groups from it; a stop while waiting records nothing. Null: start
  // at once.
  std::function<void()> on_armed;
  const std::atomic<int64_t>* start_at_ns = nullptr;
  // Test and fault-injection hooks: where sources and sinks come from.
  std::function<std::unique_ptr<FrameSource>(const CameraSettings&)> open_source;
  std::function<std::unique_ptr<FrameSink>(const std::filesystem::path&, const CameraSettings&, const RigConfig&)>
      open_sink;
  void Check() const;
};

struct GroupSpread {
  int64_t groups = 0;
  int64_t complete = 0;    // groups every camera delivered
  int64_t holes = 0;       // (group, camera) pairs without an image
  double median_us = 0;    // host-timestamp spread within a group
  double p99_us = 0;
  double max_us = 0;
};

// CPU time the recorder's own threads used (the drivers' threads, e.g. Aravis' stream threads, are not in it).
struct ThreadCpu {
  double acquisition_s = 0;  // all acquisition threads together
  double writers_s = 0;      // the writer pool (encoding, files, sidecars)
  double trigger_s = 0;
};

struct RecordResult {
  std::string stop_reason;  // "duration", "frames", "signal", "disk", "write error", "replay finished", "all stopped"
  std::string error;        // the write error that stopped it (names the file), empty otherwise
  double elapsed_s = 0;
  int64_t bytes = 0;
  GroupSpread spread;
  RecordStatus final_status;
  int writer_threads = 0;
  ThreadCpu thread_cpu;
  nlohmann::json ToJson() const;
};

// Records until a stop condition; then stops in order (triggers off, sources drained, queues drained, files
// finalised) and writes session.toml, groups.csv and recording.json. Configuration errors (a camera that
// cannot be opened or configured) throw InputError before the first frame and leave no session folder behind.
RecordResult Record(const RigConfig& rig, const RecordOptions& options);

}  // namespace handrig
