// Benchmark of the recorder: 50 cameras (in-process fake Aravis and synthetic), Mono8, 30 fps.
//  1. 320x240 in raw and FFV1: sustained fps, drops, CPU.
//  2. Raw frames of growing size until drops appear: the highest drop-free write rate, as a ratio of dd's
//     rate to the same disk measured in the same run.
//  0. (first) the FFV1 encoder settings: frames per CPU-second of one encoder thread through VideoWriter
//     (level 1/3, slices, slice CRCs, coder, context) on the synthetic pattern and on a noisy camera-like image.
// Every row states the load average when it started and the CPU time of the recorder's threads.
// Usage: bench_capture_record [--seconds S] [--out DIR] [--cameras N] [--writer-threads N] [--no-encoders]
//                             [--no-sweep] [--runs BACKEND:CODEC,...] [--json PATH]
#include <sys/resource.h>
#include <ctime>
#include <random>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "capture/frame_source.h"
#include "capture/record/recorder.h"
#include "capture/record/rig_config.h"
#include "capture/video_io.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_utime.tv_usec * 1e-6 + u.ru_stime.tv_sec + u.ru_stime.tv_usec * 1e-6;
}

double ThreadCpuSeconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

double Load1() {
  double load = 0;
  getloadavg(&load, 1);
  return load;
}

int g_writer_threads = 0;

RigConfig Rig(const std::string& backend, int cameras, int width, int height, const std::string& codec) {
  RigConfig rig;
  rig.writer_threads = g_writer_threads;
  rig.name = "bench";
  rig.sync = "software";
  rig.fps = 30;
  rig.codec = codec;
  rig.queue_frames = 60;
  rig.segment_s = 60;
  rig.stall_timeout_s = 3;
  rig.disk.min_free_mb = 2048;
  rig.disk.max_used_percent = 97;
  for (int i = 0; i < cameras; ++i) {
    CameraSettings c;
    char name[16];
    std::snprintf(name, sizeof(name), "cam%02d", i);
    c.name = name;
    c.backend = backend;
    c.id = backend == "aravis" ? std::string("fake:BENCH") + name : name;
    c.width = width;
    c.height = height;
    c.fps = 30;
    c.buffers = 8;
    rig.cameras.push_back(c);
  }
  return rig;
}

struct Row {
  std::string backend, codec;
  int width = 0, height = 0, cameras = 0;
  double seconds = 0, fps_total = 0, fps_per_camera = 0, cpu_percent = 0, write_mb_s = 0, spread_median_ms = 0;
  int64_t groups = 0, complete = 0, holes = 0, drops = 0;
  int64_t skipped = 0, missing = 0, rejects = 0, resyncs = 0;  // where holes without drops come from
  double load = 0, cpu_acquisition = 0, cpu_writers = 0, cpu_trigger = 0;  // cores (CPU-s per second)
  int writer_threads = 0;
};

Row RunOne(const std::string& backend, const std::string& codec, int width, int height, int cameras, double seconds,
           const fs::path& out) {
  fs::remove_all(out);
  const RigConfig rig = Rig(backend, cameras, width, height, codec);
  RecordOptions o;
  o.out_dir = out;
  o.session_name = "bench";
  o.duration_s = seconds;
  o.on_status = [](const RecordStatus&) {};
  const double load = Load1();
  const double cpu0 = CpuSeconds();
  const RecordResult r = Record(rig, o);
  const double cpu = CpuSeconds() - cpu0;
  Row row;
  row.backend = backend;
  row.codec = codec;
  row.width = width;
  row.height = height;
  row.cameras = cameras;
  row.seconds = r.elapsed_s;
  int64_t written = 0;
  for (const auto& c : r.final_status.cameras) {
    written += c.written;
    row.drops += c.queue_drops + c.write_drops;  // frames the recorder lost (the camera's own skips are holes)
    row.skipped += c.skipped;
    row.missing += c.missing;
    row.rejects += c.sync_rejects;
    row.resyncs += c.resyncs;
  }
  row.load = load;
  row.writer_threads = r.writer_threads;
  row.cpu_acquisition = r.thread_cpu.acquisition_s / r.elapsed_s;
  row.cpu_writers = r.thread_cpu.writers_s / r.elapsed_s;
  row.cpu_trigger = r.thread_cpu.trigger_s / r.elapsed_s;
  // Sustained rate over the recording time (groups / fps), not counting the orderly stop's drain.
  const double recording_s = r.spread.groups > 0 ? r.spread.groups / 30.0 : r.elapsed_s;
  row.fps_total = written / recording_s;
  row.fps_per_camera = row.fps_total / cameras;
  row.cpu_percent = 100 * cpu / r.elapsed_s;
  row.write_mb_s = r.bytes / recording_s / 1e6;
  row.groups = r.spread.groups;
  row.complete = r.spread.complete;
  row.holes = r.spread.holes;
  row.spread_median_ms = r.spread.median_us / 1000;
  fs::remove_all(out);
  return row;
}

// dd's sequential write rate to `dir` (MB/s); with `sync`, the data flushed to the disk (conv=fdatasync).
double DdRate(const fs::path& dir, int megabytes, bool sync) {
  const fs::path file = dir / "dd.bin";
  const std::string cmd = "dd if=/dev/zero of=" + file.string() + " bs=1M count=" + std::to_string(megabytes) +
                          (sync ? " conv=fdatasync" : "") + " 2>&1";
  const auto t0 = std::chrono::steady_clock::now();
  FILE* p = popen(cmd.c_str(), "r");
  char buf[512];
  while (p && fgets(buf, sizeof(buf), p)) {
  }
  if (p) pclose(p);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  fs::remove(file);
  return megabytes * 1.048576 / s;
}

nlohmann::json ToJson(const Row& r) {
  return {{"backend", r.backend}, {"codec", r.codec}, {"width", r.width}, {"height", r.height},
          {"cameras", r.cameras}, {"seconds", r.seconds}, {"fps_total", r.fps_total},
          {"fps_per_camera", r.fps_per_camera}, {"cpu_percent", r.cpu_percent}, {"write_mb_s", r.write_mb_s},
          {"groups", r.groups}, {"complete_groups", r.complete}, {"holes", r.holes}, {"drops", r.drops},
          {"spread_median_ms", r.spread_median_ms}, {"skipped", r.skipped}, {"missing", r.missing},
          {"sync_rejects", r.rejects}, {"resyncs", r.resyncs}, {"load_average", r.load},
          {"writer_threads", r.writer_threads},
          {"thread_cpu_cores", {{"acquisition", r.cpu_acquisition}, {"writers", r.cpu_writers},
                                {"trigger", r.cpu_trigger}}}};
}

void Print(const Row& r) {
  std::printf("%-9s %-5s %5dx%-5d %3d cams %5.1fs load %4.1f | %7.1f fps (%5.1f/cam) | cpu %4.0f%% (acq %.2f, "
              "%d writers %.2f, trig %.2f cores) | %7.1f MB/s | groups %4ld complete %4ld holes %4ld (skipped %ld, "
              "id gaps %ld, rejects %ld, resyncs %ld) | drops %ld\n",
              r.backend.c_str(), r.codec.c_str(), r.width, r.height, r.cameras, r.seconds, r.load, r.fps_total,
              r.fps_per_camera, r.cpu_percent, r.cpu_acquisition, r.writer_threads, r.cpu_writers, r.cpu_trigger,
              r.write_mb_s, r.groups, r.complete, r.holes, r.skipped, r.missing, r.rejects, r.resyncs, r.drops);
  std::fflush(stdout);
}

// A camera-like image: a smooth gradient plus sensor noise (+-4 levels), which costs FFV1 far more than the
// noise-free synthetic pattern.
cv::Mat NoisyFrame(int frame, int width, int height) {
  cv::Mat image(height, width, CV_8UC1);
  std::mt19937 rng(static_cast<uint32_t>(frame));
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x)
      image.at<uint8_t>(y, x) = static_cast<uint8_t>(std::clamp(40 + (x / 2 + y / 3 + frame) % 160 + static_cast<int>(rng() % 9) - 4, 0, 255));
  return image;
}

struct EncoderSetting {
  std::string name;
  VideoWriterOptions options;
};

// Frames per CPU-second of one encoder thread writing 320x240 Mono8 FFV1 files through VideoWriter (muxing
// included), best of three interleaved rounds (the least disturbed on a shared machine).
nlohmann::json EncoderSweep(const fs::path& dir) {
  auto make = [](const std::string& name, int level, int slices, bool crc, const std::string& coder, int context) {
    EncoderSetting e;
    e.name = name;
    e.options.codec = "ffv1";
    e.options.width = 320;
    e.options.height = 240;
    e.options.channels = 1;
    e.options.ffv1_level = level;
    e.options.ffv1_slices = slices;
    e.options.ffv1_slicecrc = crc;
    e.options.ffv1_coder = coder;
    e.options.ffv1_context = context;
    return e;
  };
  const std::vector<EncoderSetting> settings = {
      make("L3 rice ctx0 4 slices crc (before)", 3, 4, true, "rice", 0),
      make("L3 rice ctx0 1 slice crc (default)", 3, 1, true, "rice", 0),
      make("L3 rice ctx0 1 slice no crc", 3, 1, false, "rice", 0),
      make("L3 rice ctx0 4 slices no crc", 3, 4, false, "rice", 0),
      make("L1 rice ctx0", 1, 1, false, "rice", 0),
      make("L1 rice ctx1", 1, 1, false, "rice", 1),
      make("L1 range ctx0", 1, 1, false, "range", 0),
      make("L3 range ctx0 1 slice crc", 3, 1, true, "range", 0)};
  const int frames = 240;
  std::vector<std::vector<cv::Mat>> content(2);
  for (int i = 0; i < 8; ++i) {
    content[0].push_back(SyntheticFrame(i * 37, 320, 240, 1, 7));
    content[1].push_back(NoisyFrame(i, 320, 240));
  }
  const char* content_names[] = {"synthetic", "noisy"};
  std::vector<std::vector<double>> best(2, std::vector<double>(settings.size(), 0));
  std::vector<std::vector<double>> kb(2, std::vector<double>(settings.size(), 0));
  for (int round = 0; round < 3; ++round)
    for (int k = 0; k < 2; ++k)
      for (size_t i = 0; i < settings.size(); ++i) {
        const fs::path file = dir / "encoder.mkv";
        const double t0 = ThreadCpuSeconds();
        {
          VideoWriter w(file, settings[i].options);
          for (int f = 0; f < frames; ++f) w.Write(content[k][f % content[k].size()]);
          w.Close();
          kb[k][i] = w.bytes_written() / 1024.0 / frames;
        }
        best[k][i] = std::max(best[k][i], frames / (ThreadCpuSeconds() - t0));
        fs::remove(file);
      }
  // The recorder's case: one thread writing many cameras' files in turn (each encoder's state leaves the cache
  // before its next frame), default setting, synthetic content, after each file's first frame.
  const int files = 50;
  double rotating = 0;
  for (int round = 0; round < 3; ++round) {
    std::vector<std::unique_ptr<VideoWriter>> writers;
    for (int f = 0; f < files; ++f)
      writers.push_back(std::make_unique<VideoWriter>(dir / ("rot" + std::to_string(f) + ".mkv"), settings[1].options));
    for (auto& w : writers) w->Write(content[0][0]);  // each encoder's first frame allocates its state: not timed
    const double t0 = ThreadCpuSeconds();
    for (int i = 0; i < frames; ++i) writers[i % files]->Write(content[0][(i / files) % content[0].size()]);
    rotating = std::max(rotating, frames / (ThreadCpuSeconds() - t0));
    writers.clear();
    for (int f = 0; f < files; ++f) fs::remove(dir / ("rot" + std::to_string(f) + ".mkv"));
  }
  nlohmann::json out = nlohmann::json::array();
  std::printf("FFV1 320x240 Mono8, one encoder thread, best of 3 (load %.1f):\n", Load1());
  std::printf("  synthetic %-36s %6.0f frames per CPU-s\n", "default, 50 files written in turn", rotating);
  out.push_back({{"content", "synthetic"}, {"setting", "default, 50 files written in turn"}, {"frames_per_cpu_s", rotating}});
  for (int k = 0; k < 2; ++k)
    for (size_t i = 0; i < settings.size(); ++i) {
      std::printf("  %-9s %-36s %6.0f frames per CPU-s  %5.1f KB/frame\n", content_names[k], settings[i].name.c_str(),
                  best[k][i], kb[k][i]);
      out.push_back({{"content", content_names[k]}, {"setting", settings[i].name},
                     {"frames_per_cpu_s", best[k][i]}, {"kb_per_frame", kb[k][i]}});
    }
  std::fflush(stdout);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 5;
  int cameras = 50;
  fs::path out = fs::temp_directory_path() / "handrig_bench_record";
  std::string json_path;
  bool encoders = true, sweep_sizes = true;
  std::string runs = "synthetic:raw,synthetic:ffv1,aravis:raw,aravis:ffv1";  // the 320x240 runs
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--seconds" && i + 1 < argc) seconds = std::stod(argv[++i]);
    else if (a == "--cameras" && i + 1 < argc) cameras = std::stoi(argv[++i]);
    else if (a == "--out" && i + 1 < argc) out = argv[++i];
    else if (a == "--json" && i + 1 < argc) json_path = argv[++i];
    else if (a == "--writer-threads" && i + 1 < argc) g_writer_threads = std::stoi(argv[++i]);
    else if (a == "--no-encoders") encoders = false;
    else if (a == "--no-sweep") sweep_sizes = false;
    else if (a == "--runs" && i + 1 < argc) runs = argv[++i];
    else {
      std::cerr << "usage: bench_capture_record [--seconds S] [--cameras N] [--out DIR] [--writer-threads N] "
                   "[--no-encoders] [--no-sweep] [--runs BACKEND:CODEC,...] [--json PATH]\n";
      return 1;
    }
  }
  spdlog::set_level(spdlog::level::err);
  fs::create_directories(out.parent_path());
  nlohmann::json json = {{"cameras", cameras}, {"seconds", seconds}, {"fps", 30},
                         {"cpu_cores", std::thread::hardware_concurrency()}, {"load_average_start", Load1()}};
  std::printf("recorder benchmark: %d cameras, Mono8, 30 fps, %.0f s per run, folder %s, %u cores, load %.1f\n",
              cameras, seconds, out.string().c_str(), std::thread::hardware_concurrency(), Load1());
  if (encoders) {
    fs::create_directories(out);
    json["ffv1_encoder"] = EncoderSweep(out);
    fs::remove_all(out);
  }
  nlohmann::json base = nlohmann::json::array();
  for (const char* backend : {"synthetic", "aravis"})
    for (const char* codec : {"raw", "ffv1"}) {
      if (("," + runs + ",").find(std::string(",") + backend + ":" + codec + ",") == std::string::npos) continue;
      const Row r = RunOne(backend, codec, 320, 240, cameras, seconds, out);
      Print(r);
      base.push_back(ToJson(r));
    }
  json["at_320x240"] = base;
  if (!sweep_sizes) {
    if (!json_path.empty()) std::ofstream(json_path) << json.dump(2) << "\n";
    return 0;
  }

  // Growing raw frames (synthetic cameras: the source costs least) until the recorder drops.
  // dd writes as much as one run of the sweep near its limit (800x600: 720 MB/s for the run's length): a 1 GiB dd
  // lands in the page cache and says little about a disk that a 10 GB recording reaches.
  const int dd_mb = std::max(1024, static_cast<int>(seconds * 720e6 / 1048576.0));
  const double dd = DdRate(out.parent_path(), dd_mb, true);
  const double dd_cached = DdRate(out.parent_path(), dd_mb, false);
  std::printf("dd to %s: %.1f MB/s (%d MiB, conv=fdatasync), %.1f MB/s without fdatasync (the recorder does not "
              "fsync)\n", out.parent_path().string().c_str(), dd, dd_mb, dd_cached);
  nlohmann::json sweep = nlohmann::json::array();
  double best_rate = 0;
  int best_w = 0, best_h = 0;
  // Drop-free means every frame of every group written: no drops and no holes (a hole is a frame a starved
  // source never delivered, lost all the same). Coarse steps first, then halving the pixel count between the
  // last clean size and the first failing one (4:3, widths a multiple of 32).
  auto clean = [&](int w, int h) {
    const Row r = RunOne("synthetic", "raw", w, h, cameras, seconds, out);
    Print(r);
    sweep.push_back(ToJson(r));
    const bool ok = r.drops == 0 && r.holes == 0;
    if (ok && r.write_mb_s > best_rate) {
      best_rate = r.write_mb_s;
      best_w = w;
      best_h = h;
    }
    return ok;
  };
  int good = 0, bad = 0;  // widths
  for (int w : {320, 480, 640, 800, 1024, 1280, 1600, 1920}) {
    if (!clean(w, w * 3 / 4)) {
      bad = w;
      break;
    }
    good = w;
  }
  for (int step = 0; step < 3 && good > 0 && bad > 0; ++step) {
    const int w = static_cast<int>(std::lround(std::sqrt((double(good) * good + double(bad) * bad) / 2) / 32)) * 32;
    if (w <= good || w >= bad) break;
    (clean(w, w * 3 / 4) ? good : bad) = w;
  }
  const double dd_after = DdRate(out.parent_path(), dd_mb, true);
  std::printf("dd again: %.1f MB/s\n", dd_after);
  const double dd_mean = (dd + dd_after) / 2;
  std::printf("highest drop-free raw write rate (no drops, no holes): %.1f MB/s at %dx%d = %.2f x dd (%.1f MB/s, fdatasync), %.2f x dd "
              "without fdatasync\n", best_rate, best_w, best_h, dd_mean > 0 ? best_rate / dd_mean : 0.0, dd_mean,
              dd_cached > 0 ? best_rate / dd_cached : 0.0);
  json["raw_sweep"] = sweep;
  json["dd_mb_s"] = {dd, dd_after};
  json["dd_volume_mib"] = dd_mb;
  json["dd_no_fdatasync_mb_s"] = dd_cached;
  json["best_drop_free"] = {{"width", best_w}, {"height", best_h}, {"write_mb_s", best_rate},
                            {"ratio_to_dd", dd_mean > 0 ? best_rate / dd_mean : 0.0}};
  json["best_drop_free"]["ratio_to_dd_no_fdatasync"] = dd_cached > 0 ? best_rate / dd_cached : 0.0;
  if (!json_path.empty()) std::ofstream(json_path) << json.dump(2) << "\n";
  return 0;
}
