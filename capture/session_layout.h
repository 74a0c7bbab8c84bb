// The session folder that handrig-record and handrig-synth write and replay reads (docs/session-layout.md).
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace handrig {

struct SessionCamera {
  std::string name;
  int width = 0;
  int height = 0;
  std::string backend;       // aravis, v4l2, libcamera, replay, synthetic
  std::string serial;
  std::string pixel_format = "Mono8";
};

struct SessionManifest {
  std::string name;
  std::string source;        // "record" or "synth"
  double fps = 30.0;
  std::string codec = "ffv1";  // ffv1, mjpeg, raw
  std::string created_at;
  std::vector<SessionCamera> cameras;
  std::vector<std::string> sequences;  // motion takes in this session ("motion" kind), in order
  std::string category;                // synth: the motion category
};

// One line of a per-camera sidecar CSV.
struct SidecarRow {
  int64_t group_index = 0;       // frame group (the frame index in the sequence)
  int64_t camera_frame_id = 0;   // the camera's own frame id (16-bit wrap for GigE)
  int64_t device_timestamp_ns = 0;
  int64_t host_timestamp_ns = 0;
  int64_t position = 0;          // index of the image within its video segment
};

// "session.toml" in `dir`. Write goes through a temporary file and rename.
void WriteManifest(const std::filesystem::path& dir, const SessionManifest& manifest);
// Throws InputError naming the file and the key when something is missing or wrong.
SessionManifest ReadManifest(const std::filesystem::path& dir);

// kind: "motion" or "calibration". Paths are relative to the session folder.
std::filesystem::path CameraDir(const std::string& camera);
std::filesystem::path VideoPath(const std::string& camera, const std::string& kind, int segment,
                                const std::string& codec);
std::filesystem::path SidecarPath(const std::string& camera, const std::string& kind, int segment);
std::filesystem::path DetectionsDir(const std::string& camera);  // per-frame Mediapipe JSON
std::filesystem::path GroundTruthDir();

// Sidecar CSV: header "group_index,camera_frame_id,device_timestamp_ns,host_timestamp_ns,position".
std::string SidecarHeader();
std::string FormatSidecarRow(const SidecarRow& row);
// Reads a sidecar; a truncated last line (after a crash) is dropped and counted in *dropped_lines.
std::vector<SidecarRow> ReadSidecar(const std::filesystem::path& path, int* dropped_lines = nullptr);

}  // namespace handrig
