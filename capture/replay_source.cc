// Replay backend: delivers the frames of a session folder (handrig-record or handrig-synth output) with their
// recorded frame ids, timestamps and groups, paced at the recorded rate or as fast as the consumer takes them.
#include <chrono>
#include <regex>
#include <thread>

#include "capture/frame_source.h"
#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

class ReplaySource : public FrameSource {
 public:
  explicit ReplaySource(const CameraSettings& s) : FrameSource(s) {
    dir_ = s.id;
    camera_ = s.replay_camera.empty() ? s.name : s.replay_camera;
    const SessionManifest manifest = ReadManifest(dir_);
    codec_ = manifest.codec;
    const SessionCamera* cam = nullptr;
    for (const auto& c : manifest.cameras)
      if (c.name == camera_) cam = &c;
    if (!cam) ThrowInput("camera '{}': session {} has no camera '{}'", s.name, dir_.string(), camera_);
    settings_.width = cam->width;
    settings_.height = cam->height;
    settings_.pixel_format = cam->pixel_format == "BGR8" ? "BGR8" : "Mono8";
    settings_.fps = manifest.fps;
    const std::regex pattern("motion_([0-9]{4})\\.csv");
    for (const auto& entry : fs::directory_iterator(dir_ / CameraDir(camera_))) {
      std::smatch m;
      const std::string name = entry.path().filename().string();
      if (std::regex_match(name, m, pattern)) segments_.push_back(std::stoi(m[1].str()));
    }
    std::sort(segments_.begin(), segments_.end());
    if (segments_.empty()) ThrowInput("camera '{}': {} holds no motion footage", s.name, (dir_ / CameraDir(camera_)).string());
  }

  void Start() override {
    started_ = true;
    start_host_ = std::chrono::steady_clock::now();
  }
  void Stop() override { started_ = false; }
  void Trigger() override {}
  bool supports_software_trigger() const override { return false; }
  bool finished() const override { return done_; }

  bool Next(SourceFrame* frame, int timeout_ms) override {
    if (!started_ || done_ || disconnected_) {
      if (!done_) std::this_thread::sleep_for(std::chrono::milliseconds(std::min(timeout_ms, 20)));
      return false;
    }
    while (row_ >= rows_.size()) {
      if (!OpenNextSegment()) {
        done_ = true;
        return false;
      }
    }
    const SidecarRow& row = rows_[row_];
    if (settings_.replay_paced) {
      if (first_ts_ < 0) first_ts_ = row.host_timestamp_ns;
      const auto due = start_host_ + std::chrono::nanoseconds(row.host_timestamp_ns - first_ts_);
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
      if (due > deadline) {
        std::this_thread::sleep_until(deadline);
        return false;
      }
      std::this_thread::sleep_until(due);
    }
    cv::Mat image;
    if (!reader_->Read(&image)) {
      // The video ends before its sidecar (a crashed recording): the rest of the segment is not there.
      ++failed_;
      row_ = rows_.size();
      return false;
    }
    frame->image = image;
    frame->frame_id = row.camera_frame_id;
    frame->device_timestamp_ns = row.device_timestamp_ns;
    frame->host_timestamp_ns = row.host_timestamp_ns;
    frame->group = row.group_index;
    ++row_;
    ++delivered_;
    return true;
  }

 private:
  bool OpenNextSegment() {
    if (next_segment_ >= segments_.size()) return false;
    const int segment = segments_[next_segment_++];
    int dropped = 0;
    rows_ = ReadSidecar(dir_ / SidecarPath(camera_, "motion", segment), &dropped);
    row_ = 0;
    reader_ = std::make_unique<VideoReader>(dir_ / VideoPath(camera_, "motion", segment, codec_), settings_.width,
                                            settings_.height, settings_.channels());
    return true;
  }

  fs::path dir_;
  std::string camera_;
  std::string codec_;
  std::vector<int> segments_;
  size_t next_segment_ = 0;
  std::vector<SidecarRow> rows_;
  size_t row_ = 0;
  std::unique_ptr<VideoReader> reader_;
  bool started_ = false;
  bool done_ = false;
  int64_t first_ts_ = -1;
  std::chrono::steady_clock::time_point start_host_;
};

}  // namespace

std::unique_ptr<FrameSource> OpenReplaySource(const CameraSettings& settings) {
  return std::make_unique<ReplaySource>(settings);
}

}  // namespace handrig
