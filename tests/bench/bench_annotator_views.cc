// Annotator speed on a handrig-synth FFV1 session (--cameras views, --frames frames; 1920x1080 and
// 3840x2160 by default): the main window (offscreen, 1600x1000) until its six views are drawn after
// switching to a prefetched frame and after a cold jump (image cache cleared), the redraw rate while a
// point is dragged, and the image cache's memory. Usage:
//   bench_annotator_views [--resolutions 1920x1080,3840x2160] [--cameras 8] [--frames 10] [--keep DIR] [--json PATH]
#include <time.h>
#include <unistd.h>

#include <QApplication>
#include <QElapsedTimer>
#include <QThread>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "annotator/annotation_model.h"
#include "annotator/main_window.h"
#include "capture/frame_images.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

fs::path BinDir() {
  char buf[4096];
  const ssize_t n = readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) return "build/bin";
  buf[n] = 0;
  return fs::path(buf).parent_path().parent_path() / "bin";
}

void Sh(const std::string& cmd) {
  if (std::system(cmd.c_str()) != 0) {
    std::fprintf(stderr, "failed: %s\n", cmd.c_str());
    std::exit(1);
  }
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}
double Max(const std::vector<double>& v) { return v.empty() ? 0 : *std::max_element(v.begin(), v.end()); }

double RssMb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  return 0;
}

double ThreadCpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// Frame switch until the six views are painted: wall clock; *cpu_ms gets the GUI thread's CPU time (less
// disturbed by a loaded machine; decoding done by the prefetch threads is not in it).
double SwitchMs(AnnotationModel& model, MainWindow& window, int index, double* cpu_ms = nullptr) {
  const double cpu0 = ThreadCpuMs();
  QElapsedTimer t;
  t.start();
  model.GoToFrame(index);
  const double go = t.nsecsElapsed() / 1e6;
  for (int s = 0; s < kAnnotatorViews; ++s) window.view_widget(s)->repaint();
  if (cpu_ms) *cpu_ms = ThreadCpuMs() - cpu0;
  if (std::getenv("BENCH_VERBOSE"))
    std::printf("  frame %d: model+views %.1f ms, paint %.1f ms\n", index, go, t.nsecsElapsed() / 1e6 - go);
  return t.nsecsElapsed() / 1e6;
}

nlohmann::json RunOne(const std::string& resolution, int cameras, int frames, const fs::path& work) {
  const fs::path folder = work / ("session_" + resolution), db = work / ("c_" + resolution + ".db");
  const std::string bin = BinDir().string();
  if (!fs::exists(db)) {
    std::printf("making a %s session (%d cameras, %d frames)...\n", resolution.c_str(), cameras, frames);
    std::fflush(stdout);
    Sh(bin + "/handrig-synth --log-level warn --out " + folder.string() + " --catalog " + db.string() +
       " --session bench --cameras " + std::to_string(cameras) + " --frames " + std::to_string(frames) +
       " --resolution " + resolution + " --calibration-frames 0 --codec ffv1 --overwrite");
    Sh(bin + "/handrig-import --quiet --catalog " + db.string() + " --input " + folder.string());
    Sh(bin + "/handrig-triangulate --quiet --catalog " + db.string() + " --session bench");
  }
  Catalog catalog(db, OpenMode::kReadWrite);
  AnnotationModelOptions o;
  o.session = "bench";
  o.annotator = "bench";
  AnnotationModel model(&catalog, o);
  model.GoToFrame(0);
  MainWindow window(&model);
  window.resize(1600, 1000);
  window.show();
  QApplication::processEvents();
  FrameImageStore* store = model.images();
  const int n = static_cast<int>(model.frames().size());

  // Prefetched: step forward; before each step the background decoders have finished the neighbours the
  // model queued (its timer queues them 40 ms after a switch; then the store says when it is idle).
  std::vector<double> prefetched, prefetched_cpu;
  int not_prefetched = 0;
  auto settle = [&] {
    QElapsedTimer idle;
    idle.start();
    while (idle.elapsed() < 100) {
      QApplication::processEvents();
      QThread::msleep(5);
    }
    if (!store->WaitIdle(60000)) std::fprintf(stderr, "prefetch not finished after 60 s\n");
  };
  for (int i = 1; i < n; ++i) {
    settle();
    const int64_t hits = store->stats().hits;
    double cpu = 0;
    prefetched.push_back(SwitchMs(model, window, i, &cpu));
    prefetched_cpu.push_back(cpu);
    not_prefetched += store->stats().hits - hits < kAnnotatorViews;
  }
  // Cold: cache cleared, then a jump to a frame away from the last. Decode alone is timed first (the six
  // views' Get, cache cleared before and after), then the whole switch.
  std::vector<double> cold, cold_cpu, decode;
  for (int k = 0; k < std::min(n, 6); ++k) {
    int target = (model.current() + n / 2 + k) % n;
    if (target == model.current()) target = (target + 1) % n;
    settle();
    store->Clear();
    QElapsedTimer t;
    t.start();
    for (const FrameImage& fi : model.catalog().FrameImagesOfFrame(model.frames()[target].id)) {
      store->Get(fi);
    }
    decode.push_back(t.nsecsElapsed() / 1e6 / model.cameras().size() * kAnnotatorViews);
    store->WaitIdle(60000);
    store->Clear();
    double cpu = 0;
    cold.push_back(SwitchMs(model, window, target, &cpu));
    cold_cpu.push_back(cpu);
  }
  // Drag: a point follows the mouse in the first view; each step repaints that view.
  ViewWidget* view = window.view_widget(0);
  const int joint = 8;
  QElapsedTimer t;
  const int steps = 240;
  t.start();
  for (int i = 0; i < steps; ++i) {
    view->PreviewDrag(joint, QPointF(100 + i * 0.5, 80 + (i % 40)));
    view->repaint();
  }
  const double drag_ms = t.nsecsElapsed() / 1e6 / steps;
  const FrameImageStats stats = store->stats();
  nlohmann::json row = {{"resolution", resolution},
                        {"cameras", cameras},
                        {"frames", n},
                        {"prefetched_switch_ms_median", Median(prefetched)},
                        {"prefetched_switch_ms_max", Max(prefetched)},
                        {"cold_jump_ms_median", Median(cold)},
                        {"cold_jump_ms_max", Max(cold)},
                        {"cold_decode_6_views_ms_median", Median(decode)},
                        {"prefetched_switch_gui_cpu_ms_median", Median(prefetched_cpu)},
                        {"cold_jump_gui_cpu_ms_median", Median(cold_cpu)},
                        {"prefetch_misses", not_prefetched},
                        {"drag_redraw_ms", drag_ms},
                        {"drag_fps", 1000.0 / drag_ms},
                        {"cache_images", stats.cached_images},
                        {"cache_mb", stats.cached_bytes / 1048576.0},
                        {"cache_mb_per_frame_of_6_views",
                         stats.cached_images ? 6.0 * stats.cached_bytes / stats.cached_images / 1048576.0 : 0.0},
                        {"rss_mb", RssMb()}};
  return row;
}

}  // namespace

int main(int argc, char** argv) {
  std::string resolutions = "1920x1080,3840x2160", json_path, keep;
  int cameras = 8, frames = 10;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&] { return i + 1 < argc ? std::string(argv[++i]) : std::string(); };
    if (a == "--resolutions")
      resolutions = next();
    else if (a == "--cameras")
      cameras = std::stoi(next());
    else if (a == "--frames")
      frames = std::stoi(next());
    else if (a == "--json")
      json_path = next();
    else if (a == "--keep")
      keep = next();
    else {
      std::fprintf(stderr, "usage: %s [--resolutions WxH,...] [--cameras N] [--frames N] [--keep DIR] [--json PATH]\n",
                   argv[0]);
      return 1;
    }
  }
  if (cameras < 6 || frames < 3) {
    std::fprintf(stderr, "--cameras must be >= 6 and --frames >= 3\n");
    return 1;
  }
  if (!std::getenv("QT_QPA_PLATFORM")) setenv("QT_QPA_PLATFORM", "offscreen", 1);
  int qt_argc = 1;
  QApplication app(qt_argc, argv);
  const fs::path work =
      keep.empty() ? fs::temp_directory_path() / ("bench_annotator_" + std::to_string(getpid())) : fs::path(keep);
  fs::create_directories(work);
  nlohmann::json rows = nlohmann::json::array();
  std::stringstream list(resolutions);
  std::string res;
  while (std::getline(list, res, ',')) rows.push_back(RunOne(res, cameras, frames, work));
  if (keep.empty()) fs::remove_all(work);
  for (const auto& r : rows)
    std::printf("(%s: %d of the prefetched switches found a view not decoded yet)\n",
                r["resolution"].get<std::string>().c_str(), r["prefetch_misses"].get<int>());
  std::printf(
      "\n| resolution | prefetched switch: wall median / max, GUI CPU | cold jump: wall median / max, GUI CPU "
      "| decode of 6 views | drag redraw | cache |\n|---|---|---|---|---|---|\n");
  for (const auto& r : rows) {
    auto d = [&](const char* k) { return r[k].get<double>(); };
    std::printf(
        "| %s | %.0f / %.0f ms, %.0f ms | %.0f / %.0f ms, %.0f ms | %.0f ms | %.2f ms (%.0f fps) | %lld images, "
        "%.0f MB, %.1f MB per frame of 6 views (RSS %.0f MB) |\n",
        r["resolution"].get<std::string>().c_str(), d("prefetched_switch_ms_median"), d("prefetched_switch_ms_max"),
        d("prefetched_switch_gui_cpu_ms_median"), d("cold_jump_ms_median"), d("cold_jump_ms_max"),
        d("cold_jump_gui_cpu_ms_median"), d("cold_decode_6_views_ms_median"), d("drag_redraw_ms"), d("drag_fps"),
        static_cast<long long>(r["cache_images"].get<int64_t>()), d("cache_mb"), d("cache_mb_per_frame_of_6_views"),
        d("rss_mb"));
  }
  if (!json_path.empty())
    std::ofstream(json_path) << nlohmann::json{{"bench", "annotator_views"}, {"rows", rows}}.dump(2);
  return 0;
}
