// Random access to a session's footage as the annotator uses it (issue 11, "Fast"): on a handrig-synth FFV1
// session (6 cameras, colour, 1920x1080 then 3840x2160, 30 frames, written into a temp folder and registered
// in a temp catalogue), the time to get a frame's six views through FrameImageStore cold (random frame,
// empty cache), from the cache, after Prefetch of the neighbours, and per-view decode time; memory of the
// cache per frame. Usage: bench_capture_frame_images [--json PATH] [--frames N] [--resolutions WxH,WxH]
// [--dir D] (keep the sessions in D and reuse them on the next run)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "capture/frame_images.h"
#include "capture/synth/synth_session.h"
#include "capture/video_io.h"
#include "core/catalog.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double Ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

// CPU time of the calling thread: what a decode costs whatever else the machine runs.
double ThreadCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec / 1e6;
}

struct Summary {
  double median = 0, p90 = 0, max = 0;
};

Summary Summarise(std::vector<double> v) {
  Summary s;
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  s.median = v[v.size() / 2];
  s.p90 = v[std::min(v.size() - 1, v.size() * 9 / 10)];
  s.max = v.back();
  return s;
}

nlohmann::json Json(const Summary& s) { return {{"median", s.median}, {"p90", s.p90}, {"max", s.max}}; }

// Gets every view of a frame; true when all came with an image.
bool GetAll(FrameImageStore& store, const std::vector<FrameImage>& views) {
  bool ok = true;
  for (const auto& v : views) ok = !store.Get(v).image.empty() && ok;
  return ok;
}

}  // namespace

int main(int argc, char** argv) {
  std::string json_path, keep_dir;
  int frames = 30;
  std::vector<std::pair<int, int>> sizes = {{1920, 1080}, {3840, 2160}};
  for (int i = 1; i + 1 < argc; ++i) {
    if (std::strcmp(argv[i], "--json") == 0) json_path = argv[i + 1];
    if (std::strcmp(argv[i], "--dir") == 0) keep_dir = argv[i + 1];
    if (std::strcmp(argv[i], "--frames") == 0) frames = std::max(4, std::atoi(argv[i + 1]));
    if (std::strcmp(argv[i], "--resolutions") == 0) {
      sizes.clear();
      std::string list = argv[i + 1];
      size_t at = 0;
      while (at < list.size()) {
        const size_t comma = std::min(list.find(',', at), list.size());
        int w = 0, h = 0;
        if (std::sscanf(list.substr(at, comma - at).c_str(), "%dx%d", &w, &h) == 2) sizes.push_back({w, h});
        at = comma + 1;
      }
    }
  }
  const int cameras = 6;
  char tmpl[] = "/tmp/bench_frame_images_XXXXXX";
  if (keep_dir.empty() && !mkdtemp(tmpl)) return 2;
  const fs::path tmp = keep_dir.empty() ? fs::path(tmpl) : fs::path(keep_dir);
  fs::create_directories(tmp);
  nlohmann::json rows = nlohmann::json::array();
  std::printf("%-10s %8s %8s %8s %8s %8s %8s %8s %8s %8s %8s %8s %8s\n", "resolution", "synth s", "index ms", "open ms",
              "view ms", "view cpu", "cold ms", "cold||ms", "cold max", "cache ms", "pref ms", "flip ms", "MB/frame");
  for (const auto& [w, h] : sizes) {
    const std::string name = "bench" + std::to_string(w);
    const fs::path out = tmp / name;
    const fs::path db = tmp / (name + ".db");
    const std::string res = std::to_string(w) + "x" + std::to_string(h);
    std::vector<std::string> args = {"handrig-synth",
                                     "--log-level",
                                     "warn",
                                     "--out",
                                     out.string(),
                                     "--session",
                                     name,
                                     "--cameras",
                                     std::to_string(cameras),
                                     "--frames",
                                     std::to_string(frames),
                                     "--resolution",
                                     res,
                                     "--codec",
                                     "ffv1",
                                     "--calibration-frames",
                                     "0",
                                     "--catalog",
                                     db.string()};
    std::vector<char*> argp;
    for (auto& a : args) argp.push_back(a.data());
    const auto s0 = Clock::now();
    const bool reuse = !keep_dir.empty() && fs::exists(db);  // --dir: the session of an earlier run
    if (!reuse && RunSynth(static_cast<int>(argp.size()), argp.data()) != 0) {
      std::fprintf(stderr, "handrig-synth failed for %s\n", res.c_str());
      return 2;
    }
    const double synth_s = Ms(s0, Clock::now()) / 1000;
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto session = catalog.FindSession(name);
    const auto sequence = catalog.FindSequence(name + "_motion");
    if (!session || !sequence) return 2;
    const auto recordings = catalog.Recordings(session->id);
    const auto cams = catalog.Cameras(session->id);
    std::vector<std::vector<FrameImage>> views;
    for (const auto& f : catalog.Frames(sequence->id)) views.push_back(catalog.FrameImagesOfFrame(f.id));
    const int n = static_cast<int>(views.size());
    int64_t file_bytes = 0;
    for (const auto& r : recordings) file_bytes += static_cast<int64_t>(fs::file_size(out / r.path));

    // Per-view decode: one reader, every position in random order.
    std::vector<double> per_view, per_view_cpu;
    std::mt19937 rng(11);
    double index_ms = 0;
    {
      const auto i0 = Clock::now();
      VideoReader reader(out / recordings.front().path);
      reader.frame_count();
      index_ms = Ms(i0, Clock::now());
      std::vector<int64_t> order(reader.frame_count());
      for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int64_t>(i);
      std::shuffle(order.begin(), order.end(), rng);
      cv::Mat image;
      for (int64_t p : order) {
        const auto t0 = Clock::now();
        const double c0 = ThreadCpuMs();
        reader.ReadAt(p, &image);
        per_view_cpu.push_back(ThreadCpuMs() - c0);
        per_view.push_back(Ms(t0, Clock::now()));
      }
    }

    FrameImageStore store(session->root_dir, recordings, cams);
    // First access: opening the six files and reading their indexes, then the frame.
    const auto o0 = Clock::now();
    bool ok = GetAll(store, views[0]);
    const double open_ms = Ms(o0, Clock::now());
    double bytes_per_frame = 0;  // what six decoded views hold in the cache (reduced copies included)
    for (const auto& view : views[0]) {
      const FrameImageResult r = store.Get(view);
      bytes_per_frame += static_cast<double>(r.image.total() * r.image.elemSize());
      for (const cv::Mat& m : r.reduced) bytes_per_frame += static_cast<double>(m.total() * m.elemSize());
    }

    // Cold jumps: empty cache, a random frame, its six views one Get after another (as a single-threaded
    // caller would), and the same with the six queued first (Prefetch, then Get: the two background
    // decoders and the caller share the work).
    std::vector<double> cold, cold_parallel, cached;
    std::uniform_int_distribution<int> pick(0, n - 1);
    for (int i = 0; i < 12; ++i) {
      const int f = pick(rng);
      store.Clear();
      const auto t0 = Clock::now();
      ok = GetAll(store, views[f]) && ok;
      cold.push_back(Ms(t0, Clock::now()));
      const auto t1 = Clock::now();
      ok = GetAll(store, views[f]) && ok;
      cached.push_back(Ms(t1, Clock::now()));
      const int g = pick(rng);
      store.Clear();
      const auto t2 = Clock::now();
      store.Prefetch(views[g]);
      ok = GetAll(store, views[g]) && ok;
      cold_parallel.push_back(Ms(t2, Clock::now()));
    }

    // Flipping forward through the take as the annotator does: at each frame its neighbours are prefetched.
    // "prefetched": the next frame after its prefetch finished (the annotator looked at the frame a while);
    // "flip": the next frame 60 ms after the prefetch started (quick flipping: Get waits for the decodes
    // still under way).
    std::vector<double> prefetched, flip;
    store.Clear();
    GetAll(store, views[0]);
    for (int f = 0; f + 1 < n; ++f) {
      std::vector<FrameImage> next = views[f + 1];
      if (f > 0) next.insert(next.end(), views[f - 1].begin(), views[f - 1].end());
      store.Prefetch(next);
      if (f % 2 == 0) {
        if (!store.WaitIdle(60000)) std::fprintf(stderr, "prefetch not finished after 60 s\n");
        const auto t0 = Clock::now();
        ok = GetAll(store, views[f + 1]) && ok;
        prefetched.push_back(Ms(t0, Clock::now()));
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(60));
        const auto t0 = Clock::now();
        ok = GetAll(store, views[f + 1]) && ok;
        flip.push_back(Ms(t0, Clock::now()));
      }
    }
    const auto stats = store.stats();
    const auto vc = Summarise(per_view_cpu);
    const auto v = Summarise(per_view), c = Summarise(cold), cp = Summarise(cold_parallel), k = Summarise(cached),
               p = Summarise(prefetched), fl = Summarise(flip);
    std::printf("%4dx%-5d %8.1f %8.1f %8.1f %8.1f %8.1f %8.1f %8.1f %8.1f %8.2f %8.2f %8.1f %8.1f\n", w, h, synth_s,
                index_ms, open_ms, v.median, vc.median, c.median, cp.median, std::max(c.max, cp.max), k.median,
                p.median, fl.median, bytes_per_frame / 1e6);
    if (!ok) std::printf("  (some views had no image)\n");
    rows.push_back({{"width", w},
                    {"height", h},
                    {"cameras", cameras},
                    {"frames", n},
                    {"file_mb", file_bytes / 1e6},
                    {"synth_s", synth_s},
                    {"index_ms", index_ms},
                    {"first_open_frame_ms", open_ms},
                    {"view_decode_cpu_ms", Json(vc)},
                    {"view_decode_ms", Json(v)},
                    {"cold_frame_ms", Json(c)},
                    {"cold_frame_parallel_ms", Json(cp)},
                    {"cached_frame_ms", Json(k)},
                    {"prefetched_frame_ms", Json(p)},
                    {"flip_60ms_frame_ms", Json(fl)},
                    {"cache_mb_per_frame", bytes_per_frame / 1e6},
                    {"all_views_ok", ok},
                    {"store",
                     {{"decoded", stats.decoded},
                      {"hits", stats.hits},
                      {"misses", stats.misses},
                      {"failed", stats.failed},
                      {"cached_images", stats.cached_images},
                      {"cached_mb", stats.cached_bytes / 1e6}}}});
  }
  std::printf(
      "index: open one file and build its index; open: first Get of a frame's six views (opens six files, reads\n"
      "their indexes); view: one ReadAt (wall time, and CPU time of the thread); cold: six Gets after Clear;\n"
      "cold||: Prefetch of the six then six Gets; cache: six cached Gets; pref: next frame after its prefetch\n"
      "finished; flip: next frame 60 ms after its prefetch began (medians; cold max over both cold kinds).\n");
  std::error_code ec;
  if (keep_dir.empty()) fs::remove_all(tmp, ec);
  if (!json_path.empty())
    std::ofstream(json_path) << nlohmann::json{{"bench", "capture_frame_images"}, {"rows", rows}}.dump(2) << "\n";
  return 0;
}
