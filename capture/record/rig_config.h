// The recorder's rig config (TOML, docs/recording.md): cameras, sync mode, output codec, segments, disk limits.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "capture/frame_source.h"

namespace handrig {

struct DiskLimits {
  double min_free_mb = 1024;       // stop before free space falls below this
  double max_used_percent = 95.0;  // or before the filesystem is this full
};

// One capture PC of a multi-host rig: its node (`handrig-record node --listen ADDRESS --root DIR`) records the
// cameras whose `host` names it into DIR/<session> on its own disk (the node's --root only: docs/decisions.md).
struct HostSettings {
  std::string name;
  std::string address;     // ADDR:PORT of the node
  std::string public_key;  // the node's CURVE public key (Z85, read from the rig's public_key file); empty: none
};

struct RigConfig {
  std::string name = "rig";
  std::string sync = "software";  // software | hardware | free | replay
  double fps = 30.0;
  std::string codec = "ffv1";  // ffv1 | mjpeg | raw
  int mjpeg_quality = 90;
  double segment_s = 60.0;        // time slice of each file
  int queue_frames = 64;          // per-camera queue between acquisition and writer
  int writer_threads = 0;         // writer threads shared by all cameras (at most one per camera); 0: one per
                                  // CPU core for ffv1/mjpeg (CPU-bound encoders), four per core for raw (the
                                  // writers mostly wait in write(2)).
  double sync_tolerance_ms = -1;  // free run: a frame further than this from its group time is rejected;
                                  // < 0: 0.45 period (nearest group)
  double stall_timeout_s = 2.0;   // a camera silent this long while triggered is marked stopped
  DiskLimits disk;
  std::vector<CameraSettings> cameras;
  std::vector<HostSettings> hosts;   // empty: a single-host rig (every camera on this PC)
  double heartbeat_timeout_s = 3.0;  // multi-host: a node whose controller is silent this long stops the take
  // multi-host: the controller's CURVE secret key file ([security] controller_key, absolute). Empty with no
  // host keys: an insecure rig, every host on a loopback address (docs/recording.md, "Threat model").
  std::string controller_key;

  bool multi_host() const { return !hosts.empty(); }

  double period_s() const { return 1.0 / fps; }
  double tolerance_s() const { return sync_tolerance_ms >= 0 ? sync_tolerance_ms * 1e-3 : period_s() * 0.45; }
  int64_t frames_per_segment() const;
  int resolved_writer_threads() const;  // writer_threads, or the automatic count
  void Check() const;                   // InputError naming the key (and the camera)
};

// True for ADDR:PORT (or ADDR) on 127.0.0.0/8, ::1 or localhost: an address only this machine reaches.
bool IsLoopbackHost(const std::string& address);

// Parses and checks a rig config. Every error names the file, the camera (when it is one) and the key;
// unknown keys are errors too (a typo must not silently fall back to a default).
RigConfig ReadRigConfig(const std::filesystem::path& path);

}  // namespace handrig
