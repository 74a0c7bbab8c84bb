#include "capture/frame_images.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <list>
#include <map>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <thread>
#include <unordered_map>
#include <utility>

#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;

void FrameImageStoreOptions::Check() const {
  if (cache_bytes < 0) ThrowInput("cache_bytes: {} must be >= 0", cache_bytes);
  if (prefetch_threads < 0 || prefetch_threads > 64)
    ThrowInput("prefetch_threads: {} must be within 0..64", prefetch_threads);
  if (decode_threads < 0 || decode_threads > 64)
    ThrowInput("decode_threads: {} must be within 0..64 (0: one per core)", decode_threads);
  if (reduced_min_px < 0) ThrowInput("reduced_min_px: {} must be >= 0", reduced_min_px);
}

namespace {

// A decoded image is named by its file and its position in it.
using Key = std::pair<int64_t, int64_t>;  // recording id, position

int64_t BytesOf(const cv::Mat& image) { return static_cast<int64_t>(image.total() * image.elemSize()); }

}  // namespace

// Each level halves the one before by OpenCV's area average by exactly 2 (its fast path: the sizes are
// cropped to even first).
std::vector<cv::Mat> ReducedCopies(const cv::Mat& image, int min_px) {
  std::vector<cv::Mat> out;
  if (min_px <= 0) return out;
  cv::Mat from = image;
  while (std::min(from.cols, from.rows) / 2 >= min_px) {
    const cv::Mat even = from(cv::Rect(0, 0, from.cols / 2 * 2, from.rows / 2 * 2));
    cv::Mat half;
    cv::resize(even, half, cv::Size(even.cols / 2, even.rows / 2), 0, 0, cv::INTER_AREA);
    out.push_back(half);
    from = half;
  }
  return out;
}

namespace {}  // namespace

struct FrameImageStore::Impl {
  fs::path root;
  FrameImageStoreOptions options;
  std::unordered_map<int64_t, RecordingInfo> recordings;
  std::unordered_map<int64_t, CameraInfo> cameras;
  std::unordered_map<std::string, int> raw_channels;  // camera name -> channels, from session.toml

  // One reader per file, opened on first use; a reader is not thread-safe, so each has its lock.
  struct File {
    std::mutex mutex;
    bool opened = false;
    std::unique_ptr<VideoReader> reader;
    std::string problem;  // set when the file cannot be opened
    int64_t frames = 0;
  };
  std::mutex files_mutex;
  std::unordered_map<int64_t, std::unique_ptr<File>> files;

  // A decode under way: Get of the same view waits for it instead of decoding again.
  struct Pending {
    bool done = false;
    FrameImageResult result;
  };

  mutable std::mutex mutex;  // guards everything below
  std::condition_variable decoded_cv;
  std::condition_variable work_cv;
  mutable std::condition_variable idle_cv;  // the queue ran empty with nothing in flight
  struct Entry {
    cv::Mat image;
    std::vector<cv::Mat> reduced;
    int64_t bytes = 0;
    std::list<Key>::iterator lru;
  };
  std::map<Key, Entry> cache;
  std::list<Key> lru;  // most recently used first
  int64_t cached_bytes = 0;
  std::map<Key, std::shared_ptr<Pending>> in_flight;
  std::deque<Key> queue;
  bool stop = false;
  FrameImageStats counters;
  std::vector<std::thread> workers;

  std::string CameraName(camera_id_t camera) const {
    const auto it = cameras.find(camera.value);
    return it != cameras.end() ? it->second.name : fmt::format("camera {}", camera.value);
  }

  File& FileOf(int64_t recording) {
    std::lock_guard lock(files_mutex);
    auto& file = files[recording];
    if (!file) file = std::make_unique<File>();
    return *file;
  }

  // Opens the recording's file if needed (file lock held).
  void Open(const RecordingInfo& rec, File* file) {
    if (file->opened) return;
    file->opened = true;
    const fs::path path = root / rec.path;
    try {
      std::error_code ec;
      if (!fs::exists(path, ec)) {
        file->problem =
            fmt::format("{}: missing (the recording of {} is not on disk)", path.string(), CameraName(rec.camera));
        return;
      }
      int width = 0, height = 0, channels = 1;
      if (path.extension() == ".raw") {
        const auto cam = cameras.find(rec.camera.value);
        if (cam != cameras.end()) {
          width = cam->second.width;
          height = cam->second.height;
          const auto ch = raw_channels.find(cam->second.name);
          if (ch != raw_channels.end()) channels = ch->second;
        }
      }
      file->reader = std::make_unique<VideoReader>(path, width, height, channels, options.decode_threads);
      file->frames = file->reader->frame_count();
    } catch (const std::exception& e) {
      file->reader.reset();
      file->problem = fmt::format("undecodable: {}", e.what());
    }
  }

  // Decodes one view (no store lock held).
  FrameImageResult Decode(const RecordingInfo& rec, int64_t position) {
    FrameImageResult result;
    File& file = FileOf(rec.id.value);
    std::lock_guard lock(file.mutex);
    Open(rec, &file);
    if (!file.reader) {
      result.problem = file.problem;
      return result;
    }
    const fs::path path = root / rec.path;
    if (position >= file.frames) {
      if (rec.frame_count > file.frames)
        result.problem =
            fmt::format("{}: truncated before frame {} (the file holds {} of the {} frames the catalogue lists)",
                        path.string(), position, file.frames, rec.frame_count);
      else
        result.problem = fmt::format("{}: frame {} is past the end (the file holds {} frames)", path.string(), position,
                                     file.frames);
      return result;
    }
    try {
      if (!file.reader->ReadAt(position, &result.image))
        result.problem = fmt::format("{}: frame {} is undecodable (damaged)", path.string(), position);
    } catch (const std::exception& e) {
      result.problem = fmt::format("{}: frame {} is undecodable: {}", path.string(), position, e.what());
    }
    if (!result.problem.empty()) result.image = cv::Mat();
    return result;
  }

  // Stores a decoded image and evicts the least recently used ones over the budget (store lock held).
  void Insert(const Key& key, const FrameImageResult& r) {
    int64_t bytes = BytesOf(r.image);
    for (const cv::Mat& m : r.reduced) bytes += BytesOf(m);
    if (bytes > options.cache_bytes || cache.count(key)) return;
    lru.push_front(key);
    cache.emplace(key, Entry{r.image, r.reduced, bytes, lru.begin()});
    cached_bytes += bytes;
    while (cached_bytes > options.cache_bytes && !lru.empty()) {
      const auto it = cache.find(lru.back());
      cached_bytes -= it->second.bytes;
      cache.erase(it);
      lru.pop_back();
    }
  }

  void NotifyIfIdle() {
    if (queue.empty() && in_flight.empty()) idle_cv.notify_all();
  }

  // Runs a decode registered in `in_flight` and hands its result to whoever waits (store lock released
  // while decoding).
  FrameImageResult Run(std::unique_lock<std::mutex>* lock, const Key& key, const RecordingInfo& rec,
                       const std::shared_ptr<Pending>& pending) {
    lock->unlock();
    FrameImageResult result = Decode(rec, key.second);
    // The reduced copies are made here, on the decoding thread (a prefetch thread, or the caller of Get),
    // so that whoever draws the image never scales all its pixels.
    if (!result.image.empty()) result.reduced = ReducedCopies(result.image, options.reduced_min_px);
    lock->lock();
    if (result.image.empty()) {
      ++counters.failed;
    } else {
      ++counters.decoded;
      Insert(key, result);
    }
    pending->result = result;
    pending->done = true;
    in_flight.erase(key);
    decoded_cv.notify_all();
    NotifyIfIdle();
    return result;
  }

  // Takes the next queued view and decodes it; false when the queue held nothing to do (store lock held).
  bool DecodeQueued(std::unique_lock<std::mutex>* lock) {
    while (!queue.empty()) {
      const Key key = queue.front();
      queue.pop_front();
      if (cache.count(key) || in_flight.count(key)) continue;
      const auto rec = recordings.find(key.first);
      if (rec == recordings.end()) continue;
      auto pending = std::make_shared<Pending>();
      in_flight.emplace(key, pending);
      Run(lock, key, rec->second, pending);
      return true;
    }
    NotifyIfIdle();
    return false;
  }

  void Work() {
    std::unique_lock lock(mutex);
    while (true) {
      work_cv.wait(lock, [&] { return stop || !queue.empty(); });
      if (stop) return;
      DecodeQueued(&lock);
    }
  }
};

FrameImageStore::FrameImageStore(fs::path session_root, std::vector<RecordingInfo> recordings,
                                 std::vector<CameraInfo> cameras, FrameImageStoreOptions options)
    : impl_(std::make_unique<Impl>()) {
  options.Check();
  impl_->root = std::move(session_root);
  impl_->options = options;
  for (auto& r : recordings) impl_->recordings.emplace(r.id.value, std::move(r));
  for (auto& c : cameras) impl_->cameras.emplace(c.id.value, std::move(c));
  // Raw files carry no header: their channels come from the session's manifest (Mono8 without one).
  std::error_code ec;
  if (fs::exists(impl_->root / "session.toml", ec)) {
    try {
      for (const auto& c : ReadManifest(impl_->root).cameras)
        impl_->raw_channels[c.name] = c.pixel_format == "BGR8" ? 3 : 1;
    } catch (const InputError&) {
      // A broken manifest only matters for raw colour footage; its views then fail to decode, named.
    }
  }
  for (int i = 0; i < options.prefetch_threads; ++i) impl_->workers.emplace_back([this] { impl_->Work(); });
}

FrameImageStore::~FrameImageStore() {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->stop = true;
    impl_->queue.clear();
  }
  impl_->work_cv.notify_all();
  for (auto& t : impl_->workers) t.join();
}

FrameImageResult FrameImageStore::Get(const FrameImage& view) {
  FrameImageResult result;
  auto& d = *impl_;
  if (!view.recording || !view.position) {
    result.problem =
        fmt::format("hole in the recording: {} has no image of frame {}", d.CameraName(view.camera), view.frame.value);
    std::lock_guard lock(d.mutex);
    ++d.counters.failed;
    return result;
  }
  const auto rec = d.recordings.find(view.recording->value);
  if (rec == d.recordings.end()) {
    result.problem = fmt::format("recording {} of {} (frame {}) is not one of the session's recordings",
                                 view.recording->value, d.CameraName(view.camera), view.frame.value);
    std::lock_guard lock(d.mutex);
    ++d.counters.failed;
    return result;
  }
  const Key key{view.recording->value, *view.position};
  std::unique_lock lock(d.mutex);
  if (const auto it = d.cache.find(key); it != d.cache.end()) {
    d.lru.splice(d.lru.begin(), d.lru, it->second.lru);
    ++d.counters.hits;
    result.image = it->second.image;
    result.reduced = it->second.reduced;
    result.from_cache = true;
    return result;
  }
  if (const auto it = d.in_flight.find(key); it != d.in_flight.end()) {
    // While another thread decodes this view, the caller decodes queued ones (the rest of a frame whose six
    // views were just prefetched) rather than sit idle.
    const std::shared_ptr<Impl::Pending> pending = it->second;
    while (!pending->done && d.DecodeQueued(&lock)) {
    }
    d.decoded_cv.wait(lock, [&] { return pending->done; });
    ++d.counters.hits;
    result = pending->result;
    result.from_cache = !result.image.empty();
    return result;
  }
  ++d.counters.misses;
  auto pending = std::make_shared<Impl::Pending>();
  d.in_flight.emplace(key, pending);
  return d.Run(&lock, key, rec->second, pending);
}

void FrameImageStore::Prefetch(std::vector<FrameImage> views) {
  auto& d = *impl_;
  {
    std::lock_guard lock(d.mutex);
    d.queue.clear();
    d.NotifyIfIdle();
    if (d.workers.empty()) return;
    for (const auto& v : views) {
      if (!v.recording || !v.position || !d.recordings.count(v.recording->value)) continue;
      const Key key{v.recording->value, *v.position};
      if (d.cache.count(key) || d.in_flight.count(key)) continue;
      if (std::find(d.queue.begin(), d.queue.end(), key) == d.queue.end()) d.queue.push_back(key);
    }
  }
  d.work_cv.notify_all();
}

void FrameImageStore::Clear() {
  std::lock_guard lock(impl_->mutex);
  impl_->cache.clear();
  impl_->lru.clear();
  impl_->cached_bytes = 0;
}

FrameImageStats FrameImageStore::stats() const {
  std::lock_guard lock(impl_->mutex);
  FrameImageStats s = impl_->counters;
  s.cached_images = static_cast<int64_t>(impl_->cache.size());
  s.cached_bytes = impl_->cached_bytes;
  s.queued = static_cast<int64_t>(impl_->queue.size());
  s.in_flight = static_cast<int64_t>(impl_->in_flight.size());
  return s;
}

bool FrameImageStore::WaitIdle(int timeout_ms) const {
  std::unique_lock lock(impl_->mutex);
  return impl_->idle_cv.wait_for(lock, std::chrono::milliseconds(timeout_ms),
                                 [&] { return impl_->queue.empty() && impl_->in_flight.empty(); });
}

}  // namespace handrig
