// Catalogue benchmark: batched inserts of 2D keypoint rows (one per frame x camera, 42x3 float32) and
// reads of the 50 views of random frames. Prints a table; --json PATH writes the figures.
//   bench_core_catalog [--rows N] [--cameras C] [--batch B] [--reads R] [--dir DIR] [--json PATH] [--keep]
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <algorithm>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/catalog.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {
double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }
}  // namespace

int main(int argc, char** argv) {
  int64_t rows = 1'000'000;
  int cameras = 50;
  int batch = 5000;
  int reads = 2000;
  std::string dir = fs::temp_directory_path().string();
  std::string json_path;
  bool keep = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(1);
      }
      return argv[++i];
    };
    if (a == "--rows") rows = std::stoll(next());
    else if (a == "--cameras") cameras = std::stoi(next());
    else if (a == "--batch") batch = std::stoi(next());
    else if (a == "--reads") reads = std::stoi(next());
    else if (a == "--dir") dir = next();
    else if (a == "--json") json_path = next();
    else if (a == "--keep") keep = true;
    else {
      std::fprintf(stderr, "usage: %s [--rows N] [--cameras C] [--batch B] [--reads R] [--dir DIR] [--json PATH] [--keep]\n", argv[0]);
      return 1;
    }
  }
  const int64_t frames = rows / cameras;
  const fs::path path = fs::path(dir) / ("bench_catalog_" + std::to_string(rows) + ".db");
  fs::remove(path);
  fs::remove(path.string() + "-wal");
  fs::remove(path.string() + "-shm");

  auto catalog_ptr = std::make_unique<Catalog>(path, OpenMode::kCreate);
  Catalog& catalog = *catalog_ptr;
  std::vector<camera_id_t> cams;
  sequence_id_t seq;
  {
    auto tx = catalog.Begin();
    const auto session = catalog.AddSession({session_id_t(), "bench", "", "bench", "", ""});
    for (int c = 0; c < cameras; ++c) {
      CameraInfo info;
      info.session = session;
      info.name = "cam" + std::to_string(c);
      info.width = 3840;
      info.height = 2160;
      cams.push_back(catalog.AddCamera(info));
    }
    seq = catalog.AddSequence({sequence_id_t(), session, "bench_seq", "random", 30.0, 0});
    tx.Commit();
  }
  std::vector<frame_id_t> frame_ids;
  {
    std::vector<FrameInfo> infos(frames);
    for (int64_t f = 0; f < frames; ++f) {
      infos[f].sequence = seq;
      infos[f].index = f;
      infos[f].timestamp_s = f / 30.0;
    }
    frame_ids = catalog.AddFrames(infos);
  }

  // Insert.
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> px(0, 3840);
  Keypoints2d points;
  for (auto& v : points) v = px(rng);
  std::vector<Keypoints2dRow> buffer;
  buffer.reserve(batch);
  const auto t0 = Clock::now();
  int64_t inserted = 0;
  for (int64_t f = 0; f < frames; ++f) {
    for (int c = 0; c < cameras; ++c) {
      points[0] = static_cast<float>(f);
      points[1] = static_cast<float>(c);
      buffer.push_back({frame_ids[f], cams[c], KeypointSource::kDetector, points});
      if (static_cast<int>(buffer.size()) == batch) {
        catalog.PutKeypoints2d(buffer);
        inserted += buffer.size();
        buffer.clear();
      }
    }
    if (f % (frames / 20 + 1) == 0)
      std::fprintf(stderr, "\rinserting %5.1f%%", 100.0 * f / frames);
  }
  if (!buffer.empty()) {
    catalog.PutKeypoints2d(buffer);
    inserted += buffer.size();
  }
  const double insert_s = Seconds(t0, Clock::now());
  std::fprintf(stderr, "\r");

  // Reads of the 50 views of random frames.
  std::uniform_int_distribution<int64_t> pick(0, frames - 1);
  std::vector<double> latencies;
  latencies.reserve(reads);
  int64_t bad = 0;
  for (int r = 0; r < reads; ++r) {
    const int64_t f = pick(rng);
    const auto a = Clock::now();
    const auto views = catalog.Keypoints2dOfFrame(frame_ids[f]);
    latencies.push_back(Seconds(a, Clock::now()) * 1e3);
    if (static_cast<int>(views.size()) != cameras || views[0].points[0] != static_cast<float>(f)) ++bad;
  }
  std::sort(latencies.begin(), latencies.end());
  double mean = 0;
  for (double l : latencies) mean += l;
  mean /= latencies.size();
  const double p50 = latencies[latencies.size() / 2];
  const double p99 = latencies[static_cast<size_t>(latencies.size() * 0.99)];
  // Opening an existing catalogue: the probe (header, schema, and on files under 64 MiB quick_check and one
  // row of each content rule) and, read-write, the migration check. Median of 5 opens each.
  catalog_ptr.reset();
  auto median_open_ms = [&](OpenMode mode) {
    std::vector<double> ms;
    for (int i = 0; i < 5; ++i) {
      const auto a = Clock::now();
      Catalog c(path, mode);
      ms.push_back(Seconds(a, Clock::now()) * 1e3);
    }
    std::sort(ms.begin(), ms.end());
    return ms[ms.size() / 2];
  };
  const double open_ro_ms = median_open_ms(OpenMode::kReadOnly);
  const double open_rw_ms = median_open_ms(OpenMode::kReadWrite);
  const double size_mb = (fs::file_size(path) + (fs::exists(path.string() + "-wal") ? fs::file_size(path.string() + "-wal") : 0)) / 1e6;

  std::printf("catalogue benchmark (%s)\n", path.c_str());
  std::printf("| %-34s | %14s |\n", "figure", "value");
  std::printf("|%s|%s|\n", std::string(36, '-').c_str(), std::string(16, '-').c_str());
  std::printf("| %-34s | %14lld |\n", "rows (frame x camera, 42x3 f32)", static_cast<long long>(inserted));
  std::printf("| %-34s | %14d |\n", "rows per transaction", batch);
  std::printf("| %-34s | %14.1f |\n", "insert time (s)", insert_s);
  std::printf("| %-34s | %14.0f |\n", "insert rate (rows/s)", inserted / insert_s);
  std::printf("| %-34s | %14.3f |\n", "read 50 views: mean (ms)", mean);
  std::printf("| %-34s | %14.3f |\n", "read 50 views: p50 (ms)", p50);
  std::printf("| %-34s | %14.3f |\n", "read 50 views: p99 (ms)", p99);
  std::printf("| %-34s | %14.1f |\n", "file size (MB)", size_mb);
  std::printf("| %-34s | %14.1f |\n", "open read-only: median (ms)", open_ro_ms);
  std::printf("| %-34s | %14.1f |\n", "open read-write: median (ms)", open_rw_ms);
  std::printf("| %-34s | %14lld |\n", "wrong reads", static_cast<long long>(bad));
  if (!json_path.empty()) {
    nlohmann::json j = {{"rows", inserted},         {"cameras", cameras},  {"batch", batch},
                        {"insert_s", insert_s},     {"insert_rows_per_s", inserted / insert_s},
                        {"read_mean_ms", mean},     {"read_p50_ms", p50},  {"read_p99_ms", p99},
                        {"file_size_mb", size_mb},  {"wrong_reads", bad},
                        {"open_read_only_ms", open_ro_ms}, {"open_read_write_ms", open_rw_ms}};
    std::ofstream(json_path) << j.dump(2) << "\n";
  }
  if (!keep) {
    fs::remove(path);
    fs::remove(path.string() + "-wal");
    fs::remove(path.string() + "-shm");
  }
  return bad == 0 ? 0 : 2;
}
