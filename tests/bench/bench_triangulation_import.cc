// handrig-import benchmark: Mediapipe legacy JSON of F frames x C cameras (1 px noise, 20 % outlier views,
// 5 % swapped views, 5 % missed hands; the landmark layout of the detector: x, y, z, visibility), in both
// layouts (one file per frame and camera; one JSON Lines file per camera), imported with and without the
// cross-view handedness check into a fresh catalogue each time. Prints frame-views/s (wall), the process's
// user and system CPU seconds, the load average, and checks the stored rows against the generated ones.
//   bench_triangulation_import [--frames N] [--cameras C] [--layouts files,jsonl] [--checks 10,0]
//                              [--threads T] [--batch-frames B] [--dir DIR] [--json PATH] [--keep] [--reuse]
//                              [--no-parse-only] [--no-store-only] [--catalog postgresql://...]
// --catalog: store into that PostgreSQL database (emptied before each run: its schema public is dropped) instead
// of an SQLite file in --dir, for the two backends' figures side by side (docs/benchmarks.md).
// The full HandDiffuse12.5M scale is `--frames 250000` (JSON Lines only by default: 12.5M per-frame files are
// not a layout anyone keeps; about 38 GB of JSON plus a 7 GB catalogue; the free space is checked first).
#include <fmt/format.h>
#include <sys/resource.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/catalog_postgres.h"
#include "tests/bench/bench_dome.h"
#include "core/catalog_import.h"
#include "core/catalog_keypoints.h"
#include "triangulation/import_stage.h"
#include "triangulation/json_scan.h"
#include "triangulation/keypoint_formats.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

constexpr int kWidth = 1920, kHeight = 1080;

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

struct CpuTimes {
  double user = 0, sys = 0;
};
// CPU seconds of the whole process (every thread): on a shared machine the wall clock also counts the others.
CpuTimes Cpu() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return {u.ru_utime.tv_sec + 1e-6 * u.ru_utime.tv_usec, u.ru_stime.tv_sec + 1e-6 * u.ru_stime.tv_usec};
}

double ThreadCpu() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

std::string LoadAverage() {
  std::ifstream in("/proc/loadavg");
  std::string a, b, c;
  in >> a >> b >> c;
  return a.empty() ? "?" : a + " " + b + " " + c;
}

using bench::Dome;

// One frame's views, deterministic per frame index (any chunk can be generated on its own). Hands are complete
// or absent, as Mediapipe reports them.
std::vector<Keypoints2d> MakeViews(const Rig& rig, int64_t index) {
  std::mt19937_64 rng(1000003 * index + 17);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n(0, 1);
  std::array<Eigen::Vector3d, kFrameJoints> truth;
  for (int h = 0; h < kHands; ++h) {
    const Eigen::Quaterniond rot = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
    const Eigen::Vector3d at(h == 0 ? -0.12 : 0.12, 0.04 * (u(rng) - 0.5), 1.0 + 0.04 * (u(rng) - 0.5));
    for (int j = 0; j < kJointsPerHand; ++j) {
      const int finger = j == 0 ? 0 : (j - 1) / 4, seg = j == 0 ? 0 : (j - 1) % 4 + 1;
      const double angle = (finger - 2) * 0.3;
      Eigen::Vector3d p(std::sin(angle) * 0.025 * seg, std::cos(angle) * 0.025 * seg, 0.01 * seg * u(rng));
      if (h == 0) p.x() = -p.x();
      truth[h * kJointsPerHand + j] = rot * p + at;
    }
  }
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<Keypoints2d> views;
  for (const Camera& cam : rig.cameras) {
    Keypoints2d k;
    k.fill(nan);
    const bool outlier = u(rng) < 0.2, confident = u(rng) < 0.5, swapped = !outlier && u(rng) < 0.05;
    const int missed = u(rng) < 0.05 ? (u(rng) < 0.5 ? 0 : 1) : -1;
    const double dir = 2 * M_PI * u(rng), shift = 40 + 300 * u(rng);
    for (int h = 0; h < kHands; ++h) {
      if (h == missed) continue;
      bool in_front = true;
      for (int j = 0; j < kJointsPerHand; ++j)
        in_front &= cam.ProjectIfInFront(truth[h * kJointsPerHand + j]).has_value();
      if (!in_front) continue;
      for (int j = 0; j < kJointsPerHand; ++j) {
        const int joint = h * kJointsPerHand + j;
        Eigen::Vector2d p = *cam.ProjectIfInFront(truth[joint]) + Eigen::Vector2d(n(rng), n(rng));
        double c = 0.96 + 0.04 * u(rng);
        if (outlier) {
          p += shift * Eigen::Vector2d(std::cos(dir), std::sin(dir));
          c = confident ? 0.96 + 0.04 * u(rng) : 0.3 + 0.6 * u(rng);
        }
        const int slot = swapped ? (joint + kJointsPerHand) % kFrameJoints : joint;  // the other hand
        k[slot * 3] = static_cast<float>(p.x());
        k[slot * 3 + 1] = static_cast<float>(p.y());
        k[slot * 3 + 2] = static_cast<float>(c);
      }
    }
    views.push_back(k);
  }
  return views;
}

// Mediapipe legacy (MessageToDict) with 7 decimals, as Python's json module writes detector output.
void AppendMediapipe(std::string* out, const Keypoints2d& p, const std::string& extra) {
  fmt::format_to(std::back_inserter(*out), "{{{}\"multi_hand_landmarks\": [", extra);
  bool first = true;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!std::isfinite(p[hand * kJointsPerHand * 3])) continue;
    out->append(first ? "{\"landmark\": [" : ", {\"landmark\": [");
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      fmt::format_to(std::back_inserter(*out),
                     "{}{{\"x\": {:.7f}, \"y\": {:.7f}, \"z\": -0.0123, \"visibility\": {:.4f}}}", j ? ", " : "",
                     (q[0] + 0.5) / kWidth, (q[1] + 0.5) / kHeight, q[2]);
    }
    out->append("]}");
    first = false;
  }
  out->append("], \"multi_handedness\": [");
  first = true;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!std::isfinite(p[hand * kJointsPerHand * 3])) continue;
    fmt::format_to(std::back_inserter(*out),
                   "{}{{\"classification\": [{{\"index\": {}, \"score\": 0.97, \"label\": \"{}\"}}]}}",
                   first ? "" : ", ", hand, hand == 0 ? "Left" : "Right");
    first = false;
  }
  out->append("]}");
}

// What the importer must store for a generated view: the 7-decimal coordinates back in pixels.
Keypoints2d Expected(const Keypoints2d& p) {
  Keypoints2d e = p;
  for (int j = 0; j < kFrameJoints; ++j) {
    if (!std::isfinite(p[j * 3])) continue;
    e[j * 3] = static_cast<float>(std::round((p[j * 3] + 0.5) / kWidth * 1e7) / 1e7 * kWidth - 0.5);
    e[j * 3 + 1] = static_cast<float>(std::round((p[j * 3 + 1] + 0.5) / kHeight * 1e7) / 1e7 * kHeight - 0.5);
    e[j * 3 + 2] = static_cast<float>(std::round(p[j * 3 + 2] * 1e4) / 1e4);
  }
  return e;
}

void Usage(const char* argv0) {
  std::fprintf(stderr,
               "usage: %s [--frames N] [--cameras C] [--layouts files,jsonl] [--checks 10,0] [--threads T]\n"
               "          [--batch-frames B] [--dir DIR] [--json PATH] [--keep] [--reuse] [--no-parse-only]\n          "
               "[--no-store-only]\n",
               argv0);
}

std::vector<std::string> SplitList(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');)
    if (!item.empty()) out.push_back(item);
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  int64_t frames = 2000;
  int cameras = 50, threads = 0, batch_frames = 0;
  std::string dir = fs::temp_directory_path().string(), json_path, layouts_arg, checks_arg = "10,0";
  bool keep = false, reuse = false, parse_only = true, store_only = true;
  std::string pg_target;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        Usage(argv[0]);
        std::exit(1);
      }
      return argv[++i];
    };
    if (a == "--frames")
      frames = std::stoll(next());
    else if (a == "--cameras")
      cameras = std::stoi(next());
    else if (a == "--layouts")
      layouts_arg = next();
    else if (a == "--checks")
      checks_arg = next();
    else if (a == "--threads")
      threads = std::stoi(next());
    else if (a == "--batch-frames")
      batch_frames = std::stoi(next());
    else if (a == "--dir")
      dir = next();
    else if (a == "--json")
      json_path = next();
    else if (a == "--no-parse-only")
      parse_only = false;
    else if (a == "--no-store-only")
      store_only = false;
    else if (a == "--catalog")
      pg_target = next();
    else if (a == "--keep")
      keep = true;
    else if (a == "--reuse")
      reuse = keep = true;
    else {
      Usage(argv[0]);
      return a == "--help" || a == "-h" ? 0 : 1;
    }
  }
  if (frames < 1 || cameras < 3) {
    std::fprintf(stderr, "--frames must be at least 1 and --cameras at least 3\n");
    return 1;
  }
  if (layouts_arg.empty()) layouts_arg = frames <= 20000 ? "files,jsonl" : "jsonl";
  const std::vector<std::string> layouts = SplitList(layouts_arg);
  std::vector<int> checks;
  for (const auto& c : SplitList(checks_arg)) checks.push_back(std::stoi(c));
  for (const auto& l : layouts)
    if (l != "files" && l != "jsonl") {
      std::fprintf(stderr, "--layouts: '%s' is neither files nor jsonl\n", l.c_str());
      return 1;
    }
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0) limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, threads);

  const fs::path work = fs::path(dir) / fmt::format("bench_import_{}x{}", frames, cameras);
  const fs::path files = work / "frames", lines = work / "jsonl";
  const Rig rig = Dome(cameras);
  const int64_t views = frames * cameras;
  // --reuse: the data of an earlier --keep run, when it has every layout asked for ("done": bytes, layouts).
  bool generated = false;
  int64_t bytes = 0;
  if (reuse) {
    std::ifstream in(work / "done");
    std::string have;
    if (in >> bytes >> have) {
      generated = true;
      for (const auto& l : layouts) generated &= ("," + have + ",").find("," + l + ",") != std::string::npos;
    }
  }

  // Disk: ~3.1 kB of JSON per view and layout, ~0.6 kB per catalogue row (one catalogue at a time) plus WAL.
  {
    fs::create_directories(dir);
    const double need = views * (3150.0 * layouts.size() + 700.0) + 64e6;
    const double have = static_cast<double>(fs::space(dir).available);
    if (!generated && need > have) {
      std::fprintf(stderr,
                   "not enough disk space in %s: %lld frame-views need about %.1f GB (JSON and catalogue), %.1f GB "
                   "are free; choose another --dir or fewer --frames\n",
                   dir.c_str(), static_cast<long long>(views), need / 1e9, have / 1e9);
      return 1;
    }
  }

  nlohmann::json out = {{"frames", frames}, {"cameras", cameras}, {"threads", threads}, {"load_start", LoadAverage()}};
  // 1. Generate, streaming: chunks of frames formatted in parallel, appended to the files.
  if (!generated) {
    bytes = 0;
    fs::remove_all(work);
    bool want_files = false, want_lines = false;
    for (const auto& l : layouts) (l == "files" ? want_files : want_lines) = true;
    if (want_files)
      for (const Camera& c : rig.cameras) fs::create_directories(files / c.name);
    if (want_lines) fs::create_directories(lines);
    std::vector<std::unique_ptr<std::ofstream>> jsonl;
    if (want_lines)
      for (const Camera& c : rig.cameras)
        jsonl.push_back(std::make_unique<std::ofstream>(lines / (c.name + ".jsonl"), std::ios::binary));
    const auto t0 = Clock::now();
    const int64_t chunk = 1000;
    for (int64_t f0 = 0; f0 < frames; f0 += chunk) {
      const int64_t m = std::min(chunk, frames - f0);
      std::vector<std::string> per_camera_lines(cameras);
      std::vector<std::vector<std::string>> per_frame(m);
      std::vector<std::vector<std::string>> line_parts(m);
      tbb::parallel_for(int64_t(0), m, [&](int64_t i) {
        const auto v = MakeViews(rig, f0 + i);
        line_parts[i].resize(cameras);
        if (want_files) per_frame[i].resize(cameras);
        for (int c = 0; c < cameras; ++c) {
          if (want_files) AppendMediapipe(&per_frame[i][c], v[c], "");
          if (want_lines) {
            AppendMediapipe(&line_parts[i][c], v[c], fmt::format("\"frame\": {}, ", f0 + i));
            line_parts[i][c] += '\n';
          }
        }
      });
      for (int64_t i = 0; i < m; ++i)
        for (int c = 0; c < cameras; ++c) {
          if (want_files) {
            std::ofstream(files / rig.cameras[c].name / fmt::format("{:06d}.json", f0 + i), std::ios::binary)
                << per_frame[i][c];
            bytes += per_frame[i][c].size();
          }
          if (want_lines) {
            jsonl[c]->write(line_parts[i][c].data(), static_cast<std::streamsize>(line_parts[i][c].size()));
            if (!want_files) bytes += line_parts[i][c].size();
          }
        }
      if (frames >= 20000 && (f0 / chunk) % 10 == 0)
        std::fprintf(stderr, "\rgenerating: %lld of %lld frames", static_cast<long long>(f0 + m),
                     static_cast<long long>(frames));
    }
    for (auto& s : jsonl) {
      s->close();
      if (!*s) {
        std::fprintf(stderr, "writing the JSON Lines files failed (disk full?)\n");
        return 1;
      }
    }
    std::ofstream(work / "done") << bytes << " " << layouts_arg << "\n";
    std::printf("generated %lld frame-views, %.0f MB of JSON per layout, in %.1f s\n", static_cast<long long>(views),
                bytes / 1e6, Seconds(t0, Clock::now()));
  } else {
    std::printf("reusing %s (%.0f MB of JSON per layout)\n", work.c_str(), bytes / 1e6);
  }
  out["mb_per_layout"] = bytes / 1e6;

  // 2. The parser alone, on one thread, in memory: the first camera's lines, parsed over and over for ~1 s.
  if (parse_only && fs::exists(lines / (rig.cameras[0].name + ".jsonl"))) {
    std::ifstream in(lines / (rig.cameras[0].name + ".jsonl"), std::ios::binary);
    std::vector<std::string> text;
    for (std::string l; std::getline(in, l) && text.size() < 2000;) text.push_back(l);
    ParseContext pc;
    pc.width = kWidth;
    pc.height = kHeight;
    JsonDocument doc;
    std::string error;
    int64_t parsed = 0;
    double sum = 0;
    const double t0 = ThreadCpu();
    while (ThreadCpu() - t0 < 1.0)
      for (const auto& l : text) {
        if (!doc.Parse(l, &error)) throw std::runtime_error(error);
        sum += ParseDetectionJson(doc, pc).points[0];
        ++parsed;
      }
    const double s = ThreadCpu() - t0;
    std::printf("%-34s %11.0f views/cpu-s on one thread (%.0f MB/cpu-s)%s\n", "parse only (JSON -> 42x3)", parsed / s,
                parsed / s * bytes / views / 1e6, std::isnan(sum) ? "" : " ");
    out["parse_only_views_per_cpu_s"] = parsed / s;
  }

  // A fresh catalogue: session, calibrated cameras, one sequence of `frames` frames.
  auto MakeCatalogue = [&](fs::path& db) {
    if (!pg_target.empty()) {
      db = pg_target;
      PgConnection(pg_target, false).Exec("DROP SCHEMA public CASCADE; CREATE SCHEMA public", "emptying");
    } else {
      for (const char* suffix : {"", "-wal", "-shm"}) fs::remove(db.string() + suffix);
    }
    Catalog catalog(db, OpenMode::kCreate);
    bench::AddBenchSession(catalog, rig, frames);
  };

  // 2b. The catalogue's store alone (one thread): PutKeypoints2d and the importer's bulk path.
  if (store_only) {
    const int64_t n = std::min<int64_t>(frames, 2000);
    std::vector<std::vector<Keypoints2d>> data(n);
    tbb::parallel_for(int64_t(0), n, [&](int64_t i) { data[i] = MakeViews(rig, i); });
    for (int bulk : {0, 1}) {
      fs::path db = work / "store.db";
      MakeCatalogue(db);
      Catalog catalog(db, OpenMode::kReadWrite);
      const auto cams = catalog.Cameras(catalog.FindSession("bench")->id);
      const auto fr = catalog.Frames(catalog.Sequences(catalog.FindSession("bench")->id)[0].id);
      std::vector<Keypoints2dRow> rows;
      double cpu = 0;
      for (int64_t f0 = 0; f0 < n; f0 += 256) {
        rows.clear();
        for (int64_t i = f0; i < std::min(n, f0 + 256); ++i)
          for (int c = 0; c < cameras; ++c)
            rows.push_back({fr[i].id, cams[c].id, KeypointSource::kDetector, data[i][c]});
        const double t0 = ThreadCpu();
        if (bulk)
          BulkPutKeypoints2d(catalog, rows, std::nullopt, KeypointSource::kDetector);
        else
          catalog.PutKeypoints2d(rows);
        cpu += ThreadCpu() - t0;
      }
      std::printf("%-34s %11.0f rows/cpu-s on one thread (%lld rows)\n",
                  bulk ? "store only: importer's bulk path" : "store only: Catalog::PutKeypoints2d", n * cameras / cpu,
                  static_cast<long long>(n * cameras));
      out[bulk ? "store_bulk_rows_per_cpu_s" : "store_rows_per_cpu_s"] = n * cameras / cpu;
    }
    for (const char* suffix : {"", "-wal", "-shm"}) fs::remove(work / (std::string("store.db") + suffix));
  }

  // 3. Import into a fresh catalogue (session, calibrated cameras, one sequence) each time.
  std::printf("%-34s %11s %8s %8s %8s %12s  %s\n", "import (Mediapipe JSON)", "views/s", "wall s", "user s", "sys s",
              "views/cpu-s", "load (1/5/15 min)");
  bool all_ok = true;
  for (const auto& layout : layouts) {
    for (int check : checks) {
      fs::path db = work / "c.db";
      MakeCatalogue(db);
      Catalog catalog(db, OpenMode::kReadWrite);
      ImportOptions o;
      o.detections = (layout == "files" ? files : lines).string();
      o.session = "bench";
      o.progress = frames >= 20000;
      o.threads = threads;
      if (batch_frames > 0) o.batch_frames = batch_frames;
      o.handedness_check_every = check;
      const std::string load = LoadAverage();
      const CpuTimes c0 = Cpu();
      const auto t0 = Clock::now();
      const nlohmann::json summary = ImportKeypoints(catalog, o);
      const double s = Seconds(t0, Clock::now());
      const CpuTimes c1 = Cpu();
      const double user = c1.user - c0.user, sys = c1.sys - c0.sys;
      const int64_t rows = summary["rows_stored"].get<int64_t>();
      const double rate = rows / s;

      // The rows must be the generated ones: every row of up to 200 frames spread over the sequence.
      bool ok = rows == views && summary["malformed"].get<int64_t>() == 0;
      const sequence_id_t seq = catalog.Sequences(catalog.FindSession("bench")->id)[0].id;
      for (int64_t k = 0; k < std::min<int64_t>(frames, 200) && ok; ++k) {
        const int64_t f = k * frames / std::min<int64_t>(frames, 200);
        const auto got = Keypoints2dOfFrameRange(catalog, seq, f, f, KeypointSource::kDetector);
        const auto want = MakeViews(rig, f);
        ok = got.size() == static_cast<size_t>(cameras);
        for (int c = 0; c < cameras && ok; ++c) {
          const Keypoints2d e = Expected(want[c]);
          for (int j = 0; j < kFrameJoints * 3 && ok; ++j) {
            const float a = got[c].points[j], b = e[j];
            ok = std::isnan(a) ? std::isnan(b) : std::abs(a - b) <= 2e-3f;
          }
        }
      }
      all_ok &= ok;
      const std::string label = fmt::format("{}{}", layout == "files" ? "per-frame files" : "json lines",
                                            check ? fmt::format(" +handedness/{}", check) : "");
      std::printf("%-34s %11.0f %8.2f %8.2f %8.2f %12.0f  %s%s\n", label.c_str(), rate, s, user, sys,
                  rows / (user + sys), load.c_str(), ok ? "" : "  ROWS DIFFER FROM THE GENERATED ONES");
      std::fflush(stdout);
      out[fmt::format("{}{}", layout, check ? "_checked" : "")] = {{"frame_views_per_s", rate},
                                                                   {"seconds", s},
                                                                   {"user_s", user},
                                                                   {"sys_s", sys},
                                                                   {"rows", rows},
                                                                   {"rows_match", ok},
                                                                   {"load_before", load},
                                                                   {"check_every", check},
                                                                   {"batch_frames", o.batch_frames},
                                                                   {"handedness_check", summary["handedness_check"]}};
    }
  }
  out["load_end"] = LoadAverage();
  if (!keep) fs::remove_all(work);
  if (!json_path.empty()) std::ofstream(json_path) << out.dump(2) << "\n";
  return all_ok ? 0 : 3;
}
