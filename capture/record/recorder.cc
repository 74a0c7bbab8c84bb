#include "capture/record/recorder.h"

#include <spdlog/spdlog.h>
#include <malloc.h>
#include <sys/statvfs.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <mutex>
#include <thread>

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include "capture/video_io.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/safe_text.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

void RecordOptions::Check() const {
  if (out_dir.empty()) ThrowInput("out: the session folder is required");
  if (!session_name.empty()) CheckName(session_name, "session");
  if (!(duration_s >= 0)) ThrowInput("duration: {} must be non-negative", duration_s);
  if (max_groups < 0) ThrowInput("frames: {} must be non-negative", max_groups);
  if (!(status_interval_s > 0)) ThrowInput("status_interval_s: {} must be positive", status_interval_s);
}

// ---------------------------------------------------------------------------------------------------------
// The default writer: segments of video + sidecar per camera.

namespace {

class SegmentWriter : public FrameSink {
 public:
  SegmentWriter(const fs::path& dir, const CameraSettings& camera, const RigConfig& rig)
      : dir_(dir), camera_(camera), rig_(rig), per_segment_(rig.frames_per_segment()) {
    fs::create_directories(dir_ / CameraDir(camera_.name));
  }
  ~SegmentWriter() override {
    try {
      Close();
    } catch (const std::exception& e) {
      spdlog::error("{}", e.what());
    }
  }

  void Write(const cv::Mat& image, SidecarRow row) override {
    const int segment = static_cast<int>(row.group_index / per_segment_);
    if (segment != segment_ || !video_) Open(segment);
    video_->Write(image);
    row.position = position_++;
    const std::string line = FormatSidecarRow(row) + "\n";
    // The sidecar is flushed row by row: after a crash it lists every frame handed to the video file.
    if (std::fwrite(line.data(), 1, line.size(), sidecar_) != line.size() || std::fflush(sidecar_) != 0)
      ThrowInput("{}: write failed: {}", sidecar_path_.string(), std::strerror(errno));
    sidecar_bytes_ += static_cast<int64_t>(line.size());
    bytes_ = closed_bytes_ + video_->bytes_written() + sidecar_bytes_;
  }

  void Close() override {
    if (video_) {
      auto video = std::move(video_);
      video->Close();
      closed_bytes_ += video->bytes_written();
    }
    if (sidecar_) {
      const bool bad = std::fclose(sidecar_) != 0;
      sidecar_ = nullptr;
      closed_bytes_ += sidecar_bytes_;
      sidecar_bytes_ = 0;
      if (bad) ThrowInput("{}: close failed: {}", sidecar_path_.string(), std::strerror(errno));
    }
    bytes_ = closed_bytes_;
  }

  int64_t bytes_written() const override { return bytes_; }

 private:
  void Open(int segment) {
    Close();
    segment_ = segment;
    position_ = 0;
    VideoWriterOptions o;
    o.codec = rig_.codec;
    o.fps = rig_.fps;
    o.width = camera_.width;
    o.height = camera_.height;
    o.channels = camera_.channels();
    o.mjpeg_quality = rig_.mjpeg_quality;
    video_ = std::make_unique<VideoWriter>(dir_ / VideoPath(camera_.name, "motion", segment, rig_.codec), o);
    sidecar_path_ = dir_ / SidecarPath(camera_.name, "motion", segment);
    sidecar_ = std::fopen(sidecar_path_.c_str(), "w");
    if (!sidecar_) ThrowInput("{}: cannot create: {}", sidecar_path_.string(), std::strerror(errno));
    const std::string header = SidecarHeader() + "\n";
    if (std::fwrite(header.data(), 1, header.size(), sidecar_) != header.size() || std::fflush(sidecar_) != 0)
      ThrowInput("{}: write failed: {}", sidecar_path_.string(), std::strerror(errno));
    sidecar_bytes_ = static_cast<int64_t>(header.size());
  }

  fs::path dir_;
  CameraSettings camera_;
  RigConfig rig_;
  int64_t per_segment_;
  int segment_ = -1;
  int64_t position_ = 0;
  std::unique_ptr<VideoWriter> video_;
  std::FILE* sidecar_ = nullptr;
  fs::path sidecar_path_;
  int64_t sidecar_bytes_ = 0;
  int64_t closed_bytes_ = 0;
  std::atomic<int64_t> bytes_{0};
};

struct Item {
  cv::Mat image;
  SidecarRow row;
};

// Bounded and never blocking on push: a full queue refuses the frame, which the caller counts as dropped. The
// writer pool is told of each queued frame (WriterPool::Notify) and pops without waiting.
class FrameQueue {
 public:
  explicit FrameQueue(size_t capacity) : capacity_(capacity) {}
  bool TryPush(Item&& item) {
    std::lock_guard lock(mutex_);
    if (items_.size() >= capacity_) return false;
    items_.push_back(std::move(item));
    peak_ = std::max(peak_, items_.size());
    return true;
  }
  // Waits for room (offline replay only: a file source may wait, a live camera never does); false on `stop`.
  bool PushWait(Item&& item, const std::atomic<bool>& stop) {
    std::unique_lock lock(mutex_);
    while (items_.size() >= capacity_) {
      if (stop) return false;
      space_.wait_for(lock, std::chrono::milliseconds(20));
    }
    items_.push_back(std::move(item));
    peak_ = std::max(peak_, items_.size());
    return true;
  }
  // The next item without waiting; false when none waits.
  bool TryPop(Item* item) {
    std::lock_guard lock(mutex_);
    if (items_.empty()) return false;
    *item = std::move(items_.front());
    items_.pop_front();
    space_.notify_one();
    return true;
  }
  size_t size() const {
    std::lock_guard lock(mutex_);
    return items_.size();
  }
  size_t peak() const {
    std::lock_guard lock(mutex_);
    return peak_;
  }
  size_t capacity() const { return capacity_; }

 private:
  size_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable space_;
  std::deque<Item> items_;
  size_t peak_ = 0;
};

// Which cameras stored an image of each group, and the spread of their host timestamps.
class GroupTracker {
 public:
  explicit GroupTracker(size_t cameras) : cameras_(cameras) {}
  void Add(int64_t group, size_t camera, int64_t host_ns) {
    std::lock_guard lock(mutex_);
    if (group < 0) return;
    if (static_cast<size_t>(group) >= groups_.size()) groups_.resize(group + 1, Group(cameras_));
    Group& g = groups_[group];
    if (!g.present[camera]) {
      g.present[camera] = true;
      ++g.count;
    }
    g.min_ns = std::min(g.min_ns, host_ns);
    g.max_ns = std::max(g.max_ns, host_ns);
  }
  // Writes groups.csv for groups [first, last) and returns the spread figures.
  GroupSpread Finish(const fs::path& path, int64_t first, int64_t last, const std::vector<std::string>& names) {
    std::lock_guard lock(mutex_);
    GroupSpread s;
    std::vector<double> spreads;
    std::ofstream out(path);
    out << "group_index,cameras,spread_us,missing\n";
    for (int64_t gi = first; gi < last; ++gi) {
      const Group empty(cameras_);
      const Group& g = gi < static_cast<int64_t>(groups_.size()) ? groups_[gi] : empty;
      ++s.groups;
      s.holes += static_cast<int64_t>(cameras_) - g.count;
      if (g.count == static_cast<int>(cameras_)) ++s.complete;
      const double spread_us = g.count > 1 ? (g.max_ns - g.min_ns) * 1e-3 : 0.0;
      if (g.count > 0) spreads.push_back(spread_us);
      out << gi << "," << g.count << "," << fmt::format("{:.1f}", spread_us) << ",";
      bool first_missing = true;
      for (size_t c = 0; c < cameras_; ++c)
        if (!g.present[c]) {
          out << (first_missing ? "" : ";") << names[c];
          first_missing = false;
        }
      out << "\n";
    }
    if (!out) ThrowInput("{}: cannot write (disk full?)", path.string());
    if (!spreads.empty()) {
      std::sort(spreads.begin(), spreads.end());
      s.median_us = spreads[spreads.size() / 2];
      s.p99_us = spreads[std::min(spreads.size() - 1, static_cast<size_t>(spreads.size() * 0.99))];
      s.max_us = spreads.back();
    }
    return s;
  }
  int64_t size() const {
    std::lock_guard lock(mutex_);
    return static_cast<int64_t>(groups_.size());
  }
  int64_t first() const {
    std::lock_guard lock(mutex_);
    for (size_t i = 0; i < groups_.size(); ++i)
      if (groups_[i].count > 0) return static_cast<int64_t>(i);
    return 0;
  }

 private:
  struct Group {
    explicit Group(size_t n) : present(n, false) {}
    std::vector<bool> present;
    int count = 0;
    int64_t min_ns = INT64_MAX;
    int64_t max_ns = INT64_MIN;
  };
  size_t cameras_;
  mutable std::mutex mutex_;
  std::vector<Group> groups_;
};

struct CameraChannel {
  CameraSettings settings;
  size_t index = 0;
  std::unique_ptr<FrameSource> source;
  std::unique_ptr<FrameSink> sink;
  std::unique_ptr<FrameQueue> queue;
  FrameIdTracker ids;
  std::thread acquisition;
  bool write_failed = false;  // the sink threw: later frames are counted as write drops (writer pool only)
  std::atomic<int64_t> delivered{0}, written{0}, queue_drops{0}, sync_rejects{0}, write_drops{0}, missing{0};
  std::atomic<int64_t> beyond_end{0};
  std::atomic<int64_t> last_group{-1};
  std::atomic<int64_t> last_frame_ns{0};  // steady clock of the last delivered frame
  std::atomic<bool> stalled{false};
  std::atomic<int> stalls{0};
  std::atomic<bool> finished{false};  // replay: every recorded frame delivered
  int64_t written_at_last_status = 0;
  std::atomic<int64_t> skipped{0};      // groups this camera delivered nothing for (lost or ignored trigger)
  int64_t latency_ns = 0;               // software trigger: arrival minus trigger time
  bool anchored = false;
  int64_t group_offset = 0;             // software trigger: re-anchoring after skipped triggers
  int off_streak = 0;                   // consecutive frames late (> 0) or early (< 0) by half a period
  int64_t prev_seq = 0;
  int64_t prev_host_ns = 0;
  int64_t on_time_frames = 0;
  std::atomic<int64_t> resyncs{0};
  std::atomic<int64_t> max_lag_ns{0};
};

int64_t SteadyNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
}

int64_t ThreadCpuNs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

// Writers run this much nicer than acquisition: when the CPUs are short, the threads that take frames from the
// cameras (and the cameras' own driver threads) run first and the queues absorb the writers' delay.
constexpr int kWriterNiceIncrement = 5;

void NameThread(const char* name) { pthread_setname_np(pthread_self(), name); }

// The writer threads, shared by every camera (right-sized to the cores: the encoders are CPU-bound). A camera
// with frames waiting is on the ready list exactly once; a writer takes it, writes a few of its frames and puts
// it back while more wait. One camera is written by one thread at a time, so its frames stay in order.
class WriterPool {
 public:
  // write(camera): writes some of the camera's waiting frames; pending(camera): frames still wait.
  WriterPool(size_t cameras, std::function<void(size_t)> write, std::function<bool(size_t)> pending)
      : scheduled_(cameras, false), write_(std::move(write)), pending_(std::move(pending)) {}
  ~WriterPool() { Finish(); }

  void Start(int threads) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Run(); });
  }
  // Called after a frame was queued for the camera.
  void Notify(size_t camera) {
    std::lock_guard lock(mutex_);
    if (scheduled_[camera]) return;
    scheduled_[camera] = true;
    ready_.push_back(camera);
    wake_.notify_one();
  }
  // Writes every frame still queued, then joins the threads. Call once no more frames are queued.
  void Finish() {
    {
      std::lock_guard lock(mutex_);
      closing_ = true;
      wake_.notify_all();
    }
    for (auto& t : threads_) t.join();
    threads_.clear();
  }
  double cpu_s() const { return cpu_ns_ * 1e-9; }
  size_t threads() const { return threads_.size(); }

 private:
  void Run() {
    NameThread("hr-write");
    errno = 0;
    const int nice_now = getpriority(PRIO_PROCESS, 0);
    if (errno == 0) setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), nice_now + kWriterNiceIncrement);
    while (true) {
      size_t camera;
      {
        std::unique_lock lock(mutex_);
        wake_.wait(lock, [&] { return !ready_.empty() || closing_; });
        if (ready_.empty()) break;  // closing, and every queue is empty
        camera = ready_.front();
        ready_.pop_front();
      }
      write_(camera);
      std::lock_guard lock(mutex_);
      // Under the pool's lock: a frame queued after this check finds the camera unscheduled and schedules it.
      if (pending_(camera)) {
        ready_.push_back(camera);
        wake_.notify_one();
      } else {
        scheduled_[camera] = false;
      }
    }
    cpu_ns_ += ThreadCpuNs();
  }

  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<size_t> ready_;
  std::vector<bool> scheduled_;
  bool closing_ = false;
  std::function<void(size_t)> write_;
  std::function<bool(size_t)> pending_;
  std::vector<std::thread> threads_;
  std::atomic<int64_t> cpu_ns_{0};
};

}  // namespace

std::unique_ptr<FrameSink> MakeSegmentWriter(const fs::path& session_dir, const CameraSettings& camera,
                                             const RigConfig& rig) {
  return std::make_unique<SegmentWriter>(session_dir, camera, rig);
}

std::string RecordStatus::Line() const {
  std::string drops;
  for (const auto& c : cameras) {
    const int64_t d = c.queue_drops + c.skipped + c.write_drops;
    if (d > 0) drops += fmt::format(" {}:{}", c.name, d);
  }
  int stopped = 0;
  for (const auto& c : cameras) stopped += c.stopped;
  return fmt::format("{:6.1f}s groups {} | {:.1f} fps total | slowest {} {:.1f} fps | queue {:.0f}% | {:.1f} MB/s | "
                     "disk free {:.0f} MB ({:.0f}% used){}{}",
                     elapsed_s, groups, aggregate_fps, slowest_camera, slowest_fps, max_queue_fill * 100, write_mb_s,
                     disk_free_mb, disk_used_percent, drops.empty() ? " | no drops" : " | drops" + drops,
                     stopped ? fmt::format(" | {} camera(s) stopped", stopped) : "");
}

nlohmann::json RecordResult::ToJson() const {
  nlohmann::json cams = nlohmann::json::array();
  for (const auto& c : final_status.cameras)
    cams.push_back({{"name", c.name}, {"delivered", c.delivered}, {"written", c.written},
                    {"queue_drops", c.queue_drops}, {"missing", c.missing}, {"sync_rejects", c.sync_rejects},
                    {"write_drops", c.write_drops}, {"beyond_end", c.beyond_end}, {"failed", c.failed},
                    {"queue_peak", c.queue_peak},
                    {"stalls", c.stalls}, {"stopped", c.stopped}, {"skipped", c.skipped},
                    {"resyncs", c.resyncs},
                    {"max_trigger_lag_ms", c.max_trigger_lag_ms}, {"driver", c.driver}});
  return {{"stop_reason", stop_reason},
          {"error", error},
          {"elapsed_s", elapsed_s},
          {"bytes", bytes},
          {"groups", spread.groups},
          {"complete_groups", spread.complete},
          {"holes", spread.holes},
          {"spread_us", {{"median", spread.median_us}, {"p99", spread.p99_us}, {"max", spread.max_us}}},
          {"writer_threads", writer_threads},
          {"thread_cpu_s", {{"acquisition", thread_cpu.acquisition_s}, {"writers", thread_cpu.writers_s},
                            {"trigger", thread_cpu.trigger_s}}},
          {"cameras", cams}};
}

RecordResult Record(const RigConfig& rig, const RecordOptions& options) {
  rig.Check();
  options.Check();
  // Frames are allocated by the acquisition threads and freed by the writers. With glibc's default trimming a
  // freed frame can hand its pages back to the kernel and the next frame faults them in again (page faults and
  // page clearing were ~6% of the recorder's CPU at 50 x 320x240 FFV1); FFV1's 1.6 MB packet buffers did the
  // same through mmap. Freed memory stays in the process instead (process-wide, set once).
  static std::once_flag malloc_tuned;
  std::call_once(malloc_tuned, [] {
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
  });
  const fs::path dir = options.out_dir;
  // Inspected, not created: the folder is made only once every camera opened. Something at the path must be
  // an empty folder (a FIFO, a link loop or a file is refused by name).
  std::error_code ec;
  if (fs::symlink_status(dir, ec).type() != fs::file_type::not_found) ExpectDirectory(dir, "--out (session folder)");
  if (fs::exists(dir, ec) && !fs::is_empty(dir, ec))
    ThrowInput("{}: the session folder exists and is not empty", dir.string());

  // Open and configure every camera before anything is written: a camera at fault stops it here.
  std::vector<std::unique_ptr<CameraChannel>> cams;
  for (size_t i = 0; i < rig.cameras.size(); ++i) {
    auto cam = std::make_unique<CameraChannel>();
    cam->index = i;
    cam->source = options.open_source ? options.open_source(rig.cameras[i]) : OpenSource(rig.cameras[i]);
    cam->settings = cam->source->settings();  // replay takes size and format from its session
    cam->ids = FrameIdTracker(cam->source->frame_id_wrap());
    cam->queue = std::make_unique<FrameQueue>(rig.queue_frames);
    if (rig.sync == "software" && !cam->source->supports_software_trigger())
      ThrowInput("camera '{}': its source has no software trigger", cam->settings.name);
    cams.push_back(std::move(cam));
  }
  fs::create_directories(dir);
  SessionManifest manifest;
  manifest.name = options.session_name.empty() ? rig.name : options.session_name;
  manifest.source = "record";
  manifest.fps = rig.fps;
  manifest.codec = rig.codec;
  manifest.category = options.category;
  manifest.created_at = NowUtc();
  std::vector<std::string> names;
  for (const auto& c : cams) {
    manifest.cameras.push_back({c->settings.name, c->settings.width, c->settings.height, c->settings.backend,
                                c->settings.id, c->settings.pixel_format});
    names.push_back(c->settings.name);
  }
  WriteManifest(dir, manifest);  // first: a crashed recording is still a session folder recover can read
  for (auto& c : cams)
    c->sink = options.open_sink ? options.open_sink(dir, c->settings, rig) : MakeSegmentWriter(dir, c->settings, rig);

  GroupTracker groups(cams.size());
  std::mutex state_mutex;
  std::string stop_reason, write_error;
  auto request_stop = [&](const std::string& reason, const std::string& error = "") {
    std::lock_guard lock(state_mutex);
    if (stop_reason.empty()) stop_reason = reason;
    if (!error.empty() && write_error.empty()) write_error = error;
  };
  auto stop_requested = [&] {
    std::lock_guard lock(state_mutex);
    return !stop_reason.empty();
  };

  const int64_t period_ns = static_cast<int64_t>(std::llround(1e9 / rig.fps));
  const int64_t tolerance_ns = static_cast<int64_t>(rig.tolerance_s() * 1e9);
  std::atomic<int64_t> free_run_t0{-1};
  std::mutex trigger_mutex;
  std::vector<int64_t> trigger_times_sent;  // host time when each software trigger was sent
  std::vector<int64_t> trigger_schedule;  // host time each trigger was due
  std::atomic<int64_t> triggers{0};
  std::atomic<bool> trigger_stop{false}, acquisition_stop{false}, triggers_done{false};

  auto start = Clock::now();
  for (auto& c : cams) {
    c->last_frame_ns = SteadyNs();
    c->source->Start();  // armed: in trigger modes nothing arrives before the first trigger or pulse
  }
  // Set once the take starts (at once, or at *options.start_at_ns): a camera is not stalled while it waits.
  std::atomic<bool> started{options.start_at_ns == nullptr};
  int64_t host_start_ns = 0;  // software sync: trigger k is due at host_start_ns + k periods

  // Writers: a few frames of one camera at a time (a write error stops the recording in order; the camera's
  // later frames are counted as write drops).
  WriterPool writers(
      cams.size(),
      [&](size_t ci) {
        CameraChannel* c = cams[ci].get();
        Item item;
        for (int n = 0; n < 4 && c->queue->TryPop(&item); ++n) {
          if (c->write_failed) {
            ++c->write_drops;
            continue;
          }
          try {
            c->sink->Write(item.image, item.row);
            ++c->written;
            groups.Add(item.row.group_index, c->index, item.row.host_timestamp_ns);
          } catch (const InputError& e) {
            c->write_failed = true;
            ++c->write_drops;
            spdlog::error("camera '{}': {}", c->settings.name, e.what());
            request_stop("write error", e.what());
          }
        }
      },
      [&](size_t ci) { return cams[ci]->queue->size() > 0; });
  std::atomic<int64_t> acquisition_cpu_ns{0};

  // Acquisition: never blocks on the writer.
  for (auto& cp : cams) {
    CameraChannel* c = cp.get();
    c->acquisition = std::thread([&, c] {
      NameThread("hr-acq");
      struct CpuOnExit {
        std::atomic<int64_t>* sum;
        ~CpuOnExit() { *sum += ThreadCpuNs(); }
      } cpu_on_exit{&acquisition_cpu_ns};
      const int64_t stall_ns = static_cast<int64_t>(rig.stall_timeout_s * 1e9);
      // Replay as fast as possible reads files: it waits for the writer instead of dropping.
      const bool offline = c->settings.backend == "replay" && !c->settings.replay_paced;
      int64_t last_poll_ns = SteadyNs();
      while (!acquisition_stop) {
        SourceFrame f;
        // A thread that did not run for a while (the process was stopped, SIGSTOP) saw no evidence of a
        // silent camera: its silence counts from now.
        const int64_t poll_ns = SteadyNs();
        if (poll_ns - last_poll_ns > stall_ns / 2) c->last_frame_ns = poll_ns;
        last_poll_ns = poll_ns;
        if (!c->source->Next(&f, 50)) {
          if (c->source->finished()) {
            c->finished = true;
            break;
          }
          const bool expecting = started && (rig.sync != "software" || triggers > 0);
          if (expecting && !c->stalled && SteadyNs() - c->last_frame_ns > stall_ns && !trigger_stop) {
            c->stalled = true;
            ++c->stalls;
            spdlog::warn("camera '{}' stopped delivering ({} s without a frame); the others go on", c->settings.name,
                         rig.stall_timeout_s);
          }
          continue;
        }
        c->last_frame_ns = SteadyNs();
        if (c->stalled.exchange(false)) spdlog::warn("camera '{}' delivers again", c->settings.name);
        ++c->delivered;
        int64_t group = -1;
        const std::optional<int64_t> seq = c->ids.Next(f.frame_id);
        c->missing = c->ids.missing();
        if (rig.sync == "replay") {
          group = f.group.value_or(seq.value_or(-1));
        } else if (rig.sync == "free") {
          if (!started) {
            ++c->sync_rejects;  // before the common start of a multi-host take
            continue;
          }
          int64_t t0 = free_run_t0.load();
          if (t0 < 0) {
            int64_t expected = -1;
            free_run_t0.compare_exchange_strong(expected, f.host_timestamp_ns);
            t0 = free_run_t0.load();
          }
          const double rel = static_cast<double>(f.host_timestamp_ns - t0);
          const int64_t g = std::llround(rel / period_ns);
          if (g < 0 || std::abs(rel - static_cast<double>(g) * period_ns) > tolerance_ns || g <= c->last_group) {
            ++c->sync_rejects;  // between groups, or a second frame for a group this camera already has
            continue;
          }
          group = g;
        } else {
          if (!seq) {
            ++c->sync_rejects;  // a repeated frame id
            continue;
          }
          if (rig.sync == "hardware") {
            // Frame id from a common start: the cameras were armed before the pulse train, so the first
            // frame answers pulse 0 and a gap in the ids is a hole.
            group = *seq;
          } else {
            // Software trigger: the frame id from a common start gives the group (the cameras were armed
            // before trigger 0, so jitter in arrival times cannot move a frame). A camera that ignores a
            // trigger still numbers its next frame consecutively, which ids alone would shift silently, so
            // each frame's arrival is checked against the time of its trigger (less the camera's latency,
            // measured on its first frame and tracked): three frames in a row more than 3/4 of a period off
            // mean the camera skipped (or repeated) triggers, and its groups are re-anchored and counted.
            std::lock_guard lock(trigger_mutex);
            const std::vector<int64_t>& ref = c->source->follows_trigger_schedule() ? trigger_schedule : trigger_times_sent;
            if (!c->anchored && (ref.empty() || f.host_timestamp_ns < ref[0])) {
              // Made before the first trigger (a camera that free-runs when armed): it answers no trigger, and
              // the common start is the next frame.
              ++c->sync_rejects;
              c->ids = FrameIdTracker(c->source->frame_id_wrap());
              continue;
            }
            group = *seq + c->group_offset;
            if (!ref.empty() && group < static_cast<int64_t>(ref.size())) {
              if (!c->anchored) {
                c->latency_ns = f.host_timestamp_ns - ref[group];
                c->anchored = true;
              }
              const int64_t deviation = f.host_timestamp_ns - c->latency_ns - ref[group];
              // A frame that follows the previous one at the camera's cadence is evidence; one in a burst
              // (the host was busy and several frames were waiting) says nothing about skipped triggers.
              const int64_t id_step = std::max<int64_t>(1, *seq - c->prev_seq);
              const int64_t gap = f.host_timestamp_ns - c->prev_host_ns;
              const bool on_cadence = c->prev_host_ns > 0 && gap > id_step * period_ns / 2 && gap < id_step * period_ns * 3 / 2;
              c->prev_seq = *seq;
              c->prev_host_ns = f.host_timestamp_ns;
              const int64_t off_limit = period_ns * 3 / 4;
              if (std::abs(deviation) > off_limit && !on_cadence) {
                c->off_streak = 0;
              } else if (std::abs(deviation) > off_limit) {
                c->off_streak = (c->off_streak != 0 && (c->off_streak > 0) == (deviation > 0)) ? c->off_streak + (deviation > 0 ? 1 : -1) : (deviation > 0 ? 1 : -1);
                if (std::abs(c->off_streak) >= 3) {
                  const int64_t shift = std::llround(static_cast<double>(deviation) / period_ns);
                  c->group_offset += shift;
                  group += shift;
                  ++c->resyncs;
                  c->off_streak = 0;
                  spdlog::warn("camera '{}': frame {} is {:.0f} ms off its trigger: the camera {} {} trigger(s); "
                               "groups re-anchored", c->settings.name, f.frame_id, deviation * 1e-6,
                               shift > 0 ? "skipped" : "answered extra", std::abs(shift));
                }
              } else {
                c->off_streak = 0;
                // The first frame's latency is one sample: converge fast to the camera's mean, then follow drift.
                c->latency_ns += deviation / (++c->on_time_frames < 16 ? 4 : 16);
              }
              const int64_t lag = f.host_timestamp_ns - ref[std::clamp<int64_t>(group, 0, ref.size() - 1)];
              c->max_lag_ns = std::max<int64_t>(c->max_lag_ns, lag);
            }
            if (group <= c->last_group || group < 0) {
              ++c->sync_rejects;  // a second frame for a group this camera already delivered
              continue;
            }
          }
        }
        if (options.max_groups > 0 && group >= options.max_groups) {
          ++c->beyond_end;  // beyond --frames: not stored
          continue;
        }
        if (group > c->last_group + 1) c->skipped += group - c->last_group - 1;  // groups without a frame
        c->last_group = std::max<int64_t>(c->last_group, group);
        SidecarRow row;
        row.group_index = group;
        row.camera_frame_id = f.frame_id;
        row.device_timestamp_ns = f.device_timestamp_ns;
        row.host_timestamp_ns = f.host_timestamp_ns;
        bool queued;
        if (offline) {
          queued = c->queue->PushWait({std::move(f.image), row}, acquisition_stop);
        } else {
          queued = c->queue->TryPush({std::move(f.image), row});
        }
        if (queued) {
          writers.Notify(c->index);
        } else {
          ++c->queue_drops;
        }
      }
    });
  }
  writers.Start(rig.resolved_writer_threads());

  // Multi-host: armed; wait for the common start time (on this host's clock).
  bool aborted_before_start = false;
  if (options.start_at_ns) {
    if (options.on_armed) options.on_armed();
    while (true) {
      if (options.stop && options.stop->load()) {
        aborted_before_start = true;
        request_stop("signal");
        break;
      }
      const int64_t at = options.start_at_ns->load();
      const int64_t now = HostNowNs();
      if (at > 0 && now >= at) break;
      const int64_t wait_ns = at > 0 ? std::min<int64_t>(at - now, 20'000'000) : 20'000'000;
      std::this_thread::sleep_for(std::chrono::nanoseconds(wait_ns));
    }
    if (!aborted_before_start) {
      host_start_ns = options.start_at_ns->load();
      if (rig.sync == "free") free_run_t0 = host_start_ns;  // frames before the common start are rejected
      start = Clock::now();
      for (auto& c : cams) c->last_frame_ns = SteadyNs();
      started = true;
    }
  }

  std::thread trigger_thread;
  std::atomic<int64_t> trigger_cpu_ns{0};
  if (rig.sync == "software" && !aborted_before_start) {
    trigger_thread = std::thread([&] {
      NameThread("hr-trigger");
      // Real-time priority where allowed (root or CAP_SYS_NICE): trigger jitter becomes group spread.
      sched_param param{};
      param.sched_priority = 10;
      pthread_setschedparam(pthread_self(), SCHED_FIFO, &param);
      auto next = Clock::now();
      int64_t host_start = HostNowNs();
      if (host_start_ns > 0) {
        // The common start: trigger k is due at host_start_ns + k periods on this host's clock. A thread that
        // got the CPU late fires its first trigger(s) at once and is back on the schedule after them, rather
        // than shifting every trigger by its lateness.
        next += std::chrono::nanoseconds(host_start_ns - host_start);
        host_start = host_start_ns;
      }
      int64_t k = 0;
      while (!trigger_stop && (options.max_groups == 0 || triggers < options.max_groups)) {
        std::this_thread::sleep_until(next);
        if (trigger_stop) break;
        {
          std::lock_guard lock(trigger_mutex);
          trigger_times_sent.push_back(HostNowNs());
          trigger_schedule.push_back(host_start + k * period_ns);
          ++k;
        }
        for (auto& c : cams) c->source->Trigger();
        ++triggers;
        next += std::chrono::nanoseconds(period_ns);
      }
      trigger_cpu_ns = ThreadCpuNs();
      triggers_done = true;
    });
  }

  // The status loop: stop conditions every 50 ms, the status line every interval.
  RecordStatus status;
  auto last_status = Clock::now();
  int64_t bytes_at_last_status = 0;
  auto disk_status = [&](RecordStatus* s) {
    struct statvfs v {};
    if (statvfs(dir.c_str(), &v) == 0) {
      const double total = static_cast<double>(v.f_blocks) * v.f_frsize;
      const double avail = static_cast<double>(v.f_bavail) * v.f_frsize;
      const double free_all = static_cast<double>(v.f_bfree) * v.f_frsize;
      s->disk_free_mb = avail / 1e6;
      s->disk_used_percent = total > 0 ? 100.0 * (total - free_all) / total : 0;
    }
  };
  auto collect = [&](RecordStatus* s, double dt) {
    s->elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
    s->cameras.clear();
    s->aggregate_fps = 0;
    s->slowest_fps = 1e300;
    s->max_queue_fill = 0;
    int64_t bytes = 0, max_group = -1;
    for (auto& c : cams) {
      CameraStatus cs;
      cs.name = c->settings.name;
      cs.delivered = c->delivered;
      cs.written = c->written;
      cs.queue_drops = c->queue_drops;
      cs.missing = c->missing;
      cs.sync_rejects = c->sync_rejects;
      cs.write_drops = c->write_drops;
      cs.beyond_end = c->beyond_end;
      cs.queue_fill = static_cast<int>(c->queue->size());
      cs.queue_peak = static_cast<int>(c->queue->peak());
      cs.stalls = c->stalls;
      cs.stopped = c->stalled;
      cs.skipped = c->skipped;
      cs.resyncs = c->resyncs;
      cs.max_trigger_lag_ms = c->max_lag_ns * 1e-6;
      const SourceStats st = c->source->stats();
      cs.failed = st.failed;
      cs.driver = st.driver;
      cs.fps = dt > 0 ? (cs.written - c->written_at_last_status) / dt : 0;
      c->written_at_last_status = cs.written;
      s->aggregate_fps += cs.fps;
      if (cs.fps < s->slowest_fps) {
        s->slowest_fps = cs.fps;
        s->slowest_camera = cs.name;
      }
      s->max_queue_fill = std::max(s->max_queue_fill, static_cast<double>(cs.queue_fill) / c->queue->capacity());
      bytes += c->sink->bytes_written();
      max_group = std::max<int64_t>(max_group, c->last_group);
      s->cameras.push_back(cs);
    }
    s->groups = rig.sync == "software" ? triggers.load() : max_group + 1;
    s->write_mb_s = dt > 0 ? (bytes - bytes_at_last_status) / dt / 1e6 : 0;
    bytes_at_last_status = bytes;
    disk_status(s);
    return bytes;
  };

  while (true) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    const double elapsed = std::chrono::duration<double>(Clock::now() - start).count();
    if (options.stop && options.stop->load()) request_stop("signal");
    if (options.duration_s > 0 && elapsed >= options.duration_s) request_stop("duration");
    if (options.max_groups > 0) {
      bool all = true;
      for (auto& c : cams) all = all && (c->stalled || c->last_group >= options.max_groups - 1);
      if (all) request_stop("frames");
    }
    if (rig.sync == "replay") {
      bool all = true;
      for (auto& c : cams) all = all && c->finished;
      if (all) request_stop("replay finished");
    }
    {
      bool all_stalled = true;
      for (auto& c : cams) all_stalled = all_stalled && c->stalled;
      if (all_stalled) request_stop("all stopped");
    }
    const double since = std::chrono::duration<double>(Clock::now() - last_status).count();
    if (since >= options.status_interval_s) {
      collect(&status, since);
      last_status = Clock::now();
      if (options.on_status) {
        options.on_status(status);
      } else {
        spdlog::info("{}", status.Line());
      }
      if (status.disk_free_mb > 0 &&
          (status.disk_free_mb < rig.disk.min_free_mb || status.disk_used_percent > rig.disk.max_used_percent)) {
        spdlog::error("{}: disk almost full ({:.0f} MB free, {:.1f}% used; limits {} MB, {}%): stopping", dir.string(),
                      status.disk_free_mb, status.disk_used_percent, rig.disk.min_free_mb, rig.disk.max_used_percent);
        request_stop("disk");
      }
    }
    if (options.max_groups > 0 && rig.sync == "software" && triggers_done) {
      // Every trigger fired: wait for the answers (or the stall timeout), then stop.
      const auto waited = Clock::now();
      while (Clock::now() - waited < std::chrono::milliseconds(1000)) {
        bool all = true;
        for (auto& c : cams) all = all && (c->stalled || c->last_group >= options.max_groups - 1);
        if (all) break;
        std::this_thread::sleep_for(std::chrono::milliseconds(10));
      }
      request_stop("frames");
    }
    if (stop_requested()) break;
  }

  // Orderly stop: triggers off, the frames already triggered delivered, sources stopped, queues drained,
  // files finalised.
  trigger_stop = true;
  if (trigger_thread.joinable()) trigger_thread.join();
  const int64_t fired = triggers;
  if (rig.sync == "software" && fired > 0) {
    const auto waited = Clock::now();
    while (Clock::now() - waited < std::chrono::milliseconds(500)) {
      bool all = true;
      for (auto& c : cams) all = all && (c->stalled || c->last_group >= fired - 1);
      if (all) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  } else {
    std::this_thread::sleep_for(std::chrono::nanoseconds(2 * period_ns));
  }
  acquisition_stop = true;
  for (auto& c : cams) c->acquisition.join();
  for (auto& c : cams) c->source->Stop();
  writers.Finish();
  for (auto& c : cams) {
    try {
      c->sink->Close();
    } catch (const InputError& e) {
      request_stop("write error", e.what());
      std::lock_guard lock(state_mutex);
      if (write_error.empty()) write_error = e.what();
    }
  }

  RecordResult result;
  result.stop_reason = stop_reason;
  result.error = write_error;
  result.bytes = collect(&status, std::chrono::duration<double>(Clock::now() - last_status).count());
  result.elapsed_s = std::chrono::duration<double>(Clock::now() - start).count();
  // Report per camera totals rather than the last interval's rate.
  for (auto& cs : status.cameras) cs.fps = result.elapsed_s > 0 ? cs.written / result.elapsed_s : 0;
  result.final_status = status;
  result.writer_threads = static_cast<int>(rig.resolved_writer_threads());
  result.thread_cpu.acquisition_s = acquisition_cpu_ns * 1e-9;
  result.thread_cpu.writers_s = writers.cpu_s();
  result.thread_cpu.trigger_s = trigger_cpu_ns * 1e-9;
  int64_t last = rig.sync == "software" ? fired : groups.size();
  if (options.max_groups > 0) last = std::min(last, options.max_groups);
  const int64_t first = rig.sync == "replay" ? groups.first() : 0;
  try {
    result.spread = groups.Finish(dir / "groups.csv", first, std::max(first, last), names);
    WriteManifest(dir, manifest);
    nlohmann::json summary = result.ToJson();
    summary["rig"] = {{"name", rig.name}, {"sync", rig.sync}, {"fps", rig.fps}, {"codec", rig.codec},
                      {"segment_s", rig.segment_s}, {"queue_frames", rig.queue_frames},
                      {"writer_threads", rig.resolved_writer_threads()}};
    const fs::path json_path = dir / "recording.json";
    std::ofstream out(json_path.string() + ".partial");
    out << DumpJson(summary, 2) << "\n";
    out.close();
    if (!out) ThrowInput("{}: cannot write (disk full?)", json_path.string());
    fs::rename(json_path.string() + ".partial", json_path);
  } catch (const InputError& e) {
    if (result.error.empty()) result.error = e.what();
    if (result.stop_reason.empty()) result.stop_reason = "write error";
  }
  for (const auto& c : result.final_status.cameras)
    if (c.stopped) spdlog::warn("camera '{}' was not delivering at the end (stalls: {})", c.name, c.stalls);
  return result;
}

}  // namespace handrig
