// FrameImageStore: a session's views by the frame map, cached, prefetched, shared between threads, and
// every kind of missing image named.
#include <atomic>
#include <catch2/catch.hpp>
#include <chrono>
#include <filesystem>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <thread>
#include <vector>

#include "capture/frame_images.h"
#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/catalog.h"
#include "core/error.h"
#include "tests/footage/footage_util.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

// A session folder of `cameras` cameras, one FFV1 file each (a second segment for camera 0), with its
// recordings, cameras and the frame map of `frames` frames as the catalogue would give them.
struct TestSession {
  test::TempDir dir;
  int width, height, frames;
  std::vector<RecordingInfo> recordings;
  std::vector<CameraInfo> cameras;
  std::vector<std::vector<FrameImage>> views;               // [frame][camera]
  std::map<std::pair<int64_t, int64_t>, cv::Mat> expected;  // (recording, position) -> image

  TestSession(int n_cameras, int n_frames, int w = 96, int h = 64, const std::string& codec = "ffv1")
      : width(w), height(h), frames(n_frames) {
    VideoWriterOptions o;
    o.codec = codec;
    o.width = w;
    o.height = h;
    views.resize(n_frames);
    for (int c = 0; c < n_cameras; ++c) {
      CameraInfo cam;
      cam.id = camera_id_t(10 + c);
      cam.name = "cam" + std::to_string(c);
      cam.width = w;
      cam.height = h;
      cameras.push_back(cam);
      // Camera 0 splits its frames over two segments; the others hold all in one file.
      const int segments = c == 0 ? 2 : 1;
      const int per_segment = (n_frames + segments - 1) / segments;
      for (int s = 0; s < segments; ++s) {
        RecordingInfo rec;
        rec.id = recording_id_t(100 + 10 * c + s);
        rec.camera = cam.id;
        rec.segment = s;
        rec.codec = codec;
        rec.path = VideoPath(cam.name, "motion", s, codec).string();
        const int first = s * per_segment;
        const int count = std::min(per_segment, n_frames - first);
        rec.frame_count = count;
        fs::create_directories((dir.path() / rec.path).parent_path());
        VideoWriter writer(dir.path() / rec.path, o);
        for (int i = 0; i < count; ++i) {
          // Each camera's image of a frame differs from every other camera's.
          const cv::Mat image = test::FootageFrame(1000 * c + first + i, w, h, 1);
          writer.Write(image);
          expected[{rec.id.value, i}] = image;
          FrameImage v;
          v.frame = frame_id_t(first + i);
          v.camera = cam.id;
          v.recording = rec.id;
          v.position = i;
          views[first + i].push_back(v);
        }
        writer.Close();
        recordings.push_back(rec);
      }
    }
  }

  const cv::Mat& Expected(const FrameImage& v) const { return expected.at({v.recording->value, *v.position}); }
  fs::path root() const { return dir.path(); }
};

// Waits (bounded) until the store has decoded `n` images.
bool WaitDecoded(const FrameImageStore& store, int64_t n) {
  for (int i = 0; i < 3000; ++i) {
    const auto s = store.stats();
    if (s.decoded + s.failed >= n) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return false;
}

}  // namespace

TEST_CASE("Get gives each view's image by the frame map, then from the cache", "[frame_images]") {
  TestSession session(3, 6);
  FrameImageStore store(session.root(), session.recordings, session.cameras);
  for (const auto& frame : session.views)
    for (const auto& v : frame) {
      INFO("frame " << v.frame.value << " camera " << v.camera.value);
      const auto r = store.Get(v);
      REQUIRE(r.problem.empty());
      CHECK_FALSE(r.from_cache);
      CHECK(test::SameImage(r.image, session.Expected(v)));
    }
  auto s = store.stats();
  CHECK(s.misses == 18);
  CHECK(s.decoded == 18);
  CHECK(s.hits == 0);
  CHECK(s.cached_images == 18);
  CHECK(s.cached_bytes == 18 * 96 * 64);
  // Camera 0's frame 5 lives in its second segment, at position 2.
  const FrameImage& late = session.views[5][0];
  CHECK(late.recording->value == 101);
  const auto again = store.Get(late);
  CHECK(again.from_cache);
  CHECK(test::SameImage(again.image, test::FootageFrame(5, 96, 64, 1)));
  CHECK(store.stats().hits == 1);
  store.Clear();
  s = store.stats();
  CHECK(s.cached_images == 0);
  CHECK(s.cached_bytes == 0);
  const auto after_clear = store.Get(late);
  CHECK_FALSE(after_clear.from_cache);
  CHECK(test::SameImage(after_clear.image, test::FootageFrame(5, 96, 64, 1)));
}

TEST_CASE("The cache keeps the most recently used images within its byte budget", "[frame_images]") {
  TestSession session(1, 8);
  FrameImageStoreOptions options;
  options.cache_bytes = 3 * 96 * 64;  // three images
  options.prefetch_threads = 0;
  FrameImageStore store(session.root(), session.recordings, session.cameras, options);
  for (int f : {0, 1, 2, 3}) REQUIRE(store.Get(session.views[f][0]).problem.empty());
  CHECK(store.stats().cached_images == 3);
  CHECK(store.stats().cached_bytes == 3 * 96 * 64);
  CHECK_FALSE(store.Get(session.views[0][0]).from_cache);  // the oldest went first
  // 0 was just decoded again (evicting 1); 2 is used now, so 3 is the least recent when 4 comes in.
  CHECK(store.Get(session.views[2][0]).from_cache);
  REQUIRE(store.Get(session.views[4][0]).problem.empty());
  CHECK(store.Get(session.views[2][0]).from_cache);
  CHECK(store.Get(session.views[0][0]).from_cache);
  CHECK_FALSE(store.Get(session.views[3][0]).from_cache);
  // An image larger than the whole budget is given but not kept.
  FrameImageStoreOptions tiny;
  tiny.cache_bytes = 100;
  FrameImageStore small(session.root(), session.recordings, session.cameras, tiny);
  CHECK(small.Get(session.views[1][0]).problem.empty());
  CHECK(small.stats().cached_images == 0);
  CHECK_FALSE(small.Get(session.views[1][0]).from_cache);
}

TEST_CASE("Every missing image is a problem naming the file, never an exception", "[frame_images]") {
  TestSession session(5, 6);
  const auto& recs = session.recordings;
  // cam1: file deleted. cam2: cut to a third (the catalogue still lists 6 frames). cam3: not a video.
  // cam4: intact, asked for a position past its end.
  const fs::path cam1 = session.root() / recs[2].path;
  const fs::path cam2 = session.root() / recs[3].path;
  const fs::path cam3 = session.root() / recs[4].path;
  fs::remove(cam1);
  fs::resize_file(cam2, fs::file_size(cam2) / 3);
  test::WriteFile(cam3, "not a video at all");
  FrameImageStore store(session.root(), session.recordings, session.cameras);

  const auto missing = store.Get(session.views[2][1]);
  CHECK(missing.image.empty());
  CHECK_THAT(missing.problem, Catch::Contains(cam1.string()) && Catch::Contains("missing"));

  const auto truncated = store.Get(session.views[5][2]);
  CHECK(truncated.image.empty());
  CHECK_THAT(truncated.problem, Catch::Contains(cam2.string()) && Catch::Contains("truncated before frame 5"));
  // Frames before the cut still come.
  const auto before_cut = store.Get(session.views[0][2]);
  REQUIRE(before_cut.problem.empty());
  CHECK(test::SameImage(before_cut.image, session.Expected(session.views[0][2])));

  const auto junk = store.Get(session.views[0][3]);
  CHECK(junk.image.empty());
  CHECK_THAT(junk.problem, Catch::Contains(cam3.string()) && Catch::Contains("undecodable"));

  FrameImage past = session.views[0][4];
  past.position = 6;
  const auto beyond = store.Get(past);
  CHECK(beyond.image.empty());
  CHECK_THAT(beyond.problem, Catch::Contains("past the end") && Catch::Contains(recs[5].path));

  FrameImage hole = session.views[1][4];
  hole.position.reset();
  const auto no_position = store.Get(hole);
  CHECK(no_position.image.empty());
  CHECK_THAT(no_position.problem, Catch::Contains("hole") && Catch::Contains("cam4") && Catch::Contains("frame 1"));

  FrameImage stranger = session.views[1][4];
  stranger.recording = recording_id_t(999);
  const auto unknown = store.Get(stranger);
  CHECK(unknown.image.empty());
  CHECK_THAT(unknown.problem, Catch::Contains("recording 999") && Catch::Contains("cam4"));

  const auto s = store.stats();
  CHECK(s.failed == 6);
  CHECK(s.decoded == 1);
  // The intact views still come, and nothing was lost on disk.
  CHECK(store.Get(session.views[3][4]).problem.empty());
  CHECK(fs::exists(cam2));
  // Prefetching broken views is harmless.
  store.Prefetch({session.views[2][1], hole, stranger, session.views[5][2]});
  CHECK(WaitDecoded(store, 2 + 6 + 2));
}

TEST_CASE("Prefetched views come from the cache, Get waits for a decode in flight instead of repeating it",
          "[frame_images]") {
  TestSession session(6, 4, 320, 240);
  FrameImageStore store(session.root(), session.recordings, session.cameras);
  store.Prefetch(session.views[1]);
  REQUIRE(WaitDecoded(store, 6));
  for (const auto& v : session.views[1]) {
    const auto r = store.Get(v);
    CHECK(r.from_cache);
    CHECK(test::SameImage(r.image, session.Expected(v)));
  }
  CHECK(store.stats().misses == 0);
  CHECK(store.stats().hits == 6);

  // Eight threads ask for the same view at once: it is decoded once.
  const FrameImage& v = session.views[3][4];
  std::vector<std::thread> threads;
  std::atomic<int> same{0};
  for (int t = 0; t < 8; ++t)
    threads.emplace_back([&] { same += test::SameImage(store.Get(v).image, session.Expected(v)) ? 1 : 0; });
  for (auto& t : threads) t.join();
  CHECK(same == 8);
  const auto s = store.stats();
  CHECK(s.decoded == 7);
  CHECK(s.misses == 1);
  CHECK(s.hits == 6 + 7);
}

TEST_CASE("A newer Prefetch replaces the pending queue", "[frame_images]") {
  // 40 frames x 2 cameras of 1280x720 noise: far more than one background decoder does while the next
  // Prefetch call follows.
  TestSession session(2, 40, 1280, 720);
  FrameImageStoreOptions options;
  options.prefetch_threads = 1;
  FrameImageStore store(session.root(), session.recordings, session.cameras, options);
  std::vector<FrameImage> many;
  for (int f = 0; f < 38; ++f)
    for (const auto& v : session.views[f]) many.push_back(v);
  store.Prefetch(many);
  store.Prefetch(session.views[39]);
  REQUIRE(WaitDecoded(store, 2));
  for (const auto& v : session.views[39]) {
    const auto r = store.Get(v);
    CHECK(test::SameImage(r.image, session.Expected(v)));
  }
  // Give the worker time to run much of a queue that was not replaced (76 decodes of ~10-40 ms each); it
  // must have stopped after at most the few it took before the second call.
  std::this_thread::sleep_for(std::chrono::milliseconds(1000));
  const auto s = store.stats();
  INFO("decoded " << s.decoded);
  CHECK(s.decoded <= 2 + 4);
  CHECK(s.decoded >= 2);
}

TEST_CASE("Many threads mixing Get, Prefetch and Clear get exactly the images of direct reads", "[frame_images]") {
  TestSession session(4, 12, 160, 120);
  FrameImageStoreOptions options;
  options.cache_bytes = 10 * 160 * 120;  // evictions all the time
  options.prefetch_threads = 3;
  FrameImageStore store(session.root(), session.recordings, session.cameras, options);
  std::atomic<int> wrong{0}, gets{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 6; ++t)
    threads.emplace_back([&, t] {
      std::mt19937 rng(t);
      for (int i = 0; i < 150; ++i) {
        const int frame = static_cast<int>(rng() % session.frames);
        const int op = static_cast<int>(rng() % 10);
        if (op < 6) {
          const auto& v = session.views[frame][rng() % session.views[frame].size()];
          const auto r = store.Get(v);
          ++gets;
          if (!r.problem.empty() || !test::SameImage(r.image, session.Expected(v))) ++wrong;
        } else if (op < 9) {
          std::vector<FrameImage> next = session.views[(frame + 1) % session.frames];
          const auto& prev = session.views[(frame + session.frames - 1) % session.frames];
          next.insert(next.end(), prev.begin(), prev.end());
          store.Prefetch(next);
        } else {
          store.Clear();
        }
      }
    });
  for (auto& t : threads) t.join();
  CHECK(wrong == 0);
  const auto s = store.stats();
  CHECK(s.hits + s.misses == gets);
  CHECK(s.failed == 0);
  CHECK(s.cached_bytes <= options.cache_bytes);
  CHECK(s.cached_bytes == s.cached_images * 160 * 120);
}

TEST_CASE("Reduced copies by 2, 4, ... come with each image, made by the decoder, counted in the cache",
          "[frame_images]") {
  for (int channels : {1, 3}) {
    INFO("channels " << channels);
    // Frames of noise: any shift or wrong average shows.
    test::TempDir dir;
    CameraInfo cam;
    cam.id = camera_id_t(1);
    cam.name = "cam0";
    cam.width = 1282;  // odd halves: 641 columns, then 320 (the last column dropped)
    cam.height = 722;
    RecordingInfo rec;
    rec.id = recording_id_t(1);
    rec.camera = cam.id;
    rec.codec = "ffv1";
    rec.path = VideoPath(cam.name, "motion", 0, "ffv1").string();
    rec.frame_count = 2;
    fs::create_directories((dir.path() / rec.path).parent_path());
    VideoWriterOptions o;
    o.width = cam.width;
    o.height = cam.height;
    o.channels = channels;
    test::WriteFootage(dir.path() / rec.path, o, 2);
    FrameImage v;
    v.frame = frame_id_t(1);
    v.camera = cam.id;
    v.recording = rec.id;
    v.position = 1;
    FrameImageStoreOptions options;
    options.reduced_min_px = 180;
    FrameImageStore store(dir.path(), {rec}, {cam}, options);
    const auto r = store.Get(v);
    REQUIRE(r.problem.empty());
    REQUIRE(test::SameImage(r.image, test::FootageFrame(1, cam.width, cam.height, channels)));
    // 641x361, 320x180; 160x90 would be under 180.
    REQUIRE(r.reduced.size() == 2);
    CHECK(r.reduced[0].size() == cv::Size(641, 361));
    CHECK(r.reduced[1].size() == cv::Size(320, 180));
    CHECK(r.reduced[1].type() == r.image.type());
    // Each pixel is the mean of its 2x2 block of the level above (rounded).
    for (size_t level = 0; level < r.reduced.size(); ++level) {
      const cv::Mat& above = level == 0 ? r.image : r.reduced[level - 1];
      const cv::Mat& m = r.reduced[level];
      int off = 0;
      for (int y = 0; y < m.rows; y += 7)
        for (int x = 0; x < m.cols; x += 5)
          for (int c = 0; c < channels; ++c) {
            double sum = 0;
            for (int dy = 0; dy < 2; ++dy)
              for (int dx = 0; dx < 2; ++dx) sum += above.ptr<uint8_t>(2 * y + dy)[(2 * x + dx) * channels + c];
            off += std::abs(m.ptr<uint8_t>(y)[x * channels + c] - sum / 4) > 0.51;
          }
      CHECK(off == 0);
    }
    const int64_t bytes = (int64_t{1282} * 722 + 641 * 361 + 320 * 180) * channels;
    CHECK(store.stats().cached_bytes == bytes);
    const auto again = store.Get(v);
    CHECK(again.from_cache);
    REQUIRE(again.reduced.size() == 2);
    CHECK(test::SameImage(again.reduced[1], r.reduced[1]));
    // None when switched off; the cache then holds the image alone.
    options.reduced_min_px = 0;
    FrameImageStore plain(dir.path(), {rec}, {cam}, options);
    CHECK(plain.Get(v).reduced.empty());
    CHECK(plain.stats().cached_bytes == int64_t{1282} * 722 * channels);
  }
}

TEST_CASE("WaitIdle returns once the prefetched views are decoded", "[frame_images]") {
  TestSession session(3, 4, 320, 240);
  FrameImageStore store(session.root(), session.recordings, session.cameras);
  CHECK(store.WaitIdle(0));  // nothing asked for
  std::vector<FrameImage> views;
  for (int f = 1; f < 4; ++f) views.insert(views.end(), session.views[f].begin(), session.views[f].end());
  store.Prefetch(views);
  REQUIRE(store.WaitIdle(60000));
  const auto s = store.stats();
  CHECK(s.queued == 0);
  CHECK(s.in_flight == 0);
  CHECK(s.decoded == 9);
  for (const auto& v : views) CHECK(store.Get(v).from_cache);
  // Views already cached are not queued again: idle at once.
  store.Prefetch(views);
  CHECK(store.stats().queued == 0);
  CHECK(store.WaitIdle(0));
}

TEST_CASE("Store options are checked by name", "[frame_images]") {
  FrameImageStoreOptions o;
  o.cache_bytes = -1;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("cache_bytes"));
  o = {};
  o.prefetch_threads = -2;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("prefetch_threads"));
  o = {};
  o.decode_threads = -1;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("decode_threads"));
  o = {};
  o.reduced_min_px = -1;
  CHECK_THROWS_WITH(o.Check(), Catch::Contains("reduced_min_px"));
  CHECK_THROWS_AS(FrameImageStore("/nonexistent", {}, {}, o), InputError);
}

TEST_CASE("A handrig-synth session's views through the catalogue's frame map, at 1920x1080 FFV1 too",
          "[frame_images][synth]") {
  test::TempDir dir;
  const std::string synth = (test::BinDir() / "handrig-synth").string();
  struct Case {
    std::string name, resolution;
    int cameras, frames, width;
  };
  for (const Case& c : {Case{"small", "320x180", 6, 8, 320}, Case{"hd", "1920x1080", 2, 2, 1920}}) {
    INFO(c.name);
    const fs::path out = dir / c.name;
    const fs::path db = dir / (c.name + ".db");
    std::string log;
    REQUIRE(test::Run(synth + " --log-level warn --out " + out.string() + " --session " + c.name + " --cameras " +
                          std::to_string(c.cameras) + " --frames " + std::to_string(c.frames) + " --resolution " +
                          c.resolution + " --codec ffv1 --calibration-frames 0 --catalog " + db.string(),
                      &log) == 0);
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto session = catalog.FindSession(c.name);
    REQUIRE(session);
    const auto sequence = catalog.FindSequence(c.name + "_motion");
    REQUIRE(sequence);
    const auto recordings = catalog.Recordings(session->id);
    FrameImageStore store(session->root_dir, recordings, catalog.Cameras(session->id));
    const auto frames = catalog.Frames(sequence->id);
    REQUIRE(frames.size() == static_cast<size_t>(c.frames));
    int views = 0;
    for (const auto& frame : frames) {
      const auto images = catalog.FrameImagesOfFrame(frame.id);
      REQUIRE(images.size() == static_cast<size_t>(c.cameras));
      store.Prefetch(images);
      for (const auto& v : images) {
        const auto r = store.Get(v);
        REQUIRE(r.problem.empty());
        CHECK(r.image.cols == c.width);
        // The same image as reading the camera's file from the start up to its position.
        const auto rec = std::find_if(recordings.begin(), recordings.end(),
                                      [&](const RecordingInfo& x) { return x.id == *v.recording; });
        REQUIRE(rec != recordings.end());
        VideoReader reader(fs::path(session->root_dir) / rec->path);
        cv::Mat direct;
        for (int64_t p = 0; p <= *v.position; ++p) REQUIRE(reader.Read(&direct));
        CHECK(test::SameImage(r.image, direct));
        ++views;
      }
    }
    CHECK(views == c.cameras * c.frames);
    CHECK(store.stats().failed == 0);
  }
}

TEST_CASE("Raw footage: the frame size from the camera, the channels from session.toml", "[frame_images]") {
  test::TempDir dir;
  SessionManifest manifest;
  manifest.name = "raw";
  manifest.codec = "raw";
  manifest.cameras = {{"gray", 40, 30, "synthetic", "", "Mono8"}, {"colour", 40, 30, "synthetic", "", "BGR8"}};
  WriteManifest(dir.path(), manifest);
  std::vector<RecordingInfo> recordings;
  std::vector<CameraInfo> cameras;
  for (int c = 0; c < 2; ++c) {
    const int channels = c == 0 ? 1 : 3;
    CameraInfo cam;
    cam.id = camera_id_t(c + 1);
    cam.name = manifest.cameras[c].name;
    cam.width = 40;
    cam.height = 30;
    cameras.push_back(cam);
    RecordingInfo rec;
    rec.id = recording_id_t(c + 1);
    rec.camera = cam.id;
    rec.codec = "raw";
    rec.path = VideoPath(cam.name, "motion", 0, "raw").string();
    rec.frame_count = 5;
    fs::create_directories((dir.path() / rec.path).parent_path());
    VideoWriterOptions o;
    o.codec = "raw";
    o.width = 40;
    o.height = 30;
    o.channels = channels;
    test::WriteFootage(dir.path() / rec.path, o, 5);
    recordings.push_back(rec);
  }
  FrameImageStore store(dir.path(), recordings, cameras);
  for (int c = 0; c < 2; ++c)
    for (int64_t p : {4, 0, 2}) {
      INFO("camera " << c << " position " << p);
      FrameImage v;
      v.frame = frame_id_t(p);
      v.camera = cameras[c].id;
      v.recording = recordings[c].id;
      v.position = p;
      const auto r = store.Get(v);
      REQUIRE(r.problem.empty());
      CHECK(test::SameImage(r.image, test::FootageFrame(static_cast<int>(p), 40, 30, c == 0 ? 1 : 3)));
    }
}
