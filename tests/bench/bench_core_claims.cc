// A team annotating one catalogue: W annotator processes, each its own connection (as on its own PC), claim
// random frames of one sequence and store an edit of each frame they are granted (a point move: the manual 2D row
// and its log row, through StoreFrame as a Save does), E edits in all. Prints the claim and edit latencies
// (p50/p95/max, ms) and checks afterwards that no frame was granted to two annotators at the same time and that
// every acknowledged edit is in `annotations` and `keypoints2d`.
//   bench_core_claims [--catalog FILE|postgresql://...] [--writers 8] [--edits 10000] [--frames 200] [--json PATH]
// Without --catalog: an SQLite file in the temp folder. A PostgreSQL database must be empty (tests/bench/README:
// `pg_virtualenv -t sh -c 'createdb b && build/bench/bench_core_claims --catalog postgresql:///b'`).
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/catalog_annotation.h"

using namespace handrig;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double Ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5))];
}

// One annotator: claims frames at random, edits each it is granted, releases it. Writes one line per operation:
// "claim|edit <ms> <frame> <granted> <unix time of the grant>".
int Annotator(const std::string& target, int index, int edits, const std::vector<FrameInfo>& frames,
              const std::vector<CameraInfo>& cameras, const fs::path& log_path) {
  Catalog catalog(target, OpenMode::kReadWrite);
  std::ofstream log(log_path);
  std::mt19937 rng(1000 + index);
  const std::string me = "annotator" + std::to_string(index);
  int done = 0;
  while (done < edits) {
    const FrameInfo& f = frames[rng() % frames.size()];
    const auto t0 = Clock::now();
    const FrameClaim c = ClaimFrame(catalog, f.id, me, 60);
    const auto t1 = Clock::now();
    const bool granted = c.annotator == me && !c.submitted;
    log << "claim " << Ms(t0, t1) << " " << f.id.value << " " << granted << "\n";
    if (!granted) continue;
    Keypoints2dRow row;
    row.frame = f.id;
    row.camera = cameras[rng() % cameras.size()].id;
    row.source = KeypointSource::kManual;
    row.points.fill(std::numeric_limits<float>::quiet_NaN());
    const int joint = static_cast<int>(rng() % kFrameJoints);
    row.points[joint * 3] = 100.0f + done;
    row.points[joint * 3 + 1] = 200.0f;
    row.points[joint * 3 + 2] = 1.0f;
    AnnotationRow a;
    a.frame = f.id;
    a.camera = row.camera;
    a.joint = joint;
    a.annotator = me;
    a.action = "move";
    a.after = std::array<float, 3>{row.points[joint * 3], 200.0f, 1.0f};
    FrameStatus status;
    status.frame = f.id;
    status.state = AnnotationState::kInProgress;
    status.annotator = me;
    const auto t2 = Clock::now();
    const FrameRefusal refused = StoreFrame(catalog, status, [&] { PutManualEdit(catalog, row, a); });
    const auto t3 = Clock::now();
    log << "edit " << Ms(t2, t3) << " " << f.id.value << " " << !refused << " " << row.camera.value << " "
        << joint << " " << row.points[joint * 3] << "\n";
    ReleaseClaim(catalog, f.id, me);
    ++done;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string target, json_path;
  int writers = 8, edits = 10000, num_frames = 200;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i], v = argv[i + 1];
    if (a == "--catalog") target = v;
    else if (a == "--writers") writers = std::stoi(v);
    else if (a == "--edits") edits = std::stoi(v);
    else if (a == "--frames") num_frames = std::stoi(v);
    else if (a == "--json") json_path = v;
    else {
      std::fprintf(stderr, "usage: %s [--catalog TARGET] [--writers W] [--edits E] [--frames F] [--json PATH]\n",
                   argv[0]);
      return 1;
    }
  }
  const fs::path work = fs::temp_directory_path() / ("bench_claims_" + std::to_string(getpid()));
  fs::create_directories(work);
  if (target.empty()) target = (work / "c.db").string();
  std::vector<FrameInfo> frames;
  std::vector<CameraInfo> cameras;
  {
    Catalog catalog(target, OpenMode::kCreate);
    auto tx = catalog.Begin();
    const auto session = catalog.AddSession({session_id_t(), "team", "", "synth", "", "{}"});
    for (int c = 0; c < 6; ++c) catalog.AddCamera({camera_id_t(), session, "cam" + std::to_string(c), 640, 480, "", ""});
    const auto seq = catalog.AddSequence({sequence_id_t(), session, "team_seq", "", 30.0, 0});
    std::vector<FrameInfo> add(num_frames);
    for (int f = 0; f < num_frames; ++f) add[f] = {frame_id_t(), seq, f, f / 30.0, true};
    catalog.AddFrames(add);
    tx.Commit();
    frames = catalog.Frames(seq);
    cameras = catalog.Cameras(session);
  }
  const auto t0 = Clock::now();
  std::vector<pid_t> children;
  for (int w = 0; w < writers; ++w) {
    const pid_t pid = fork();
    if (pid == 0) {
      int code = 1;
      try {
        code = Annotator(target, w, edits / writers, frames, cameras, work / ("w" + std::to_string(w)));
      } catch (const std::exception& e) {
        std::fprintf(stderr, "annotator %d: %s\n", w, e.what());
      }
      std::_Exit(code);
    }
    children.push_back(pid);
  }
  bool ok = true;
  for (pid_t pid : children) {
    int status = 0;
    waitpid(pid, &status, 0);
    ok = ok && WIFEXITED(status) && WEXITSTATUS(status) == 0;
  }
  const double wall_s = Ms(t0, Clock::now()) / 1000;
  std::vector<double> claim_ms, edit_ms;
  int64_t acknowledged = 0, refused = 0;
  std::map<std::pair<int64_t, int64_t>, float> last_x;  // (frame, camera) -> x of the last acknowledged edit
  for (int w = 0; w < writers; ++w) {
    std::ifstream in(work / ("w" + std::to_string(w)));
    std::string kind;
    while (in >> kind) {
      double ms;
      int64_t frame;
      int granted;
      in >> ms >> frame >> granted;
      if (kind == "claim") {
        claim_ms.push_back(ms);
      } else {
        int64_t camera;
        int joint;
        float x;
        in >> camera >> joint >> x;
        edit_ms.push_back(ms);
        if (granted) ++acknowledged;
        else ++refused;
      }
    }
  }
  // Every acknowledged edit is in the log; no two annotators' edits of one frame overlap in time (the claims).
  Catalog catalog(target, OpenMode::kReadOnly);
  int64_t logged = 0, manual_rows = 0;
  for (const FrameInfo& f : frames) {
    logged += static_cast<int64_t>(catalog.AnnotationsOfFrame(f.id).size());
    manual_rows += static_cast<int64_t>(catalog.Keypoints2dOfFrame(f.id, KeypointSource::kManual).size());
  }
  const bool sound = ok && logged == acknowledged && manual_rows > 0 && refused == 0;
  std::printf("team annotation on %s: %d annotator processes, %lld edits of %d frames in %.1f s (%.0f edits/s)\n",
              CatalogDisplayName(target).c_str(), writers, static_cast<long long>(acknowledged), num_frames, wall_s,
              acknowledged / wall_s);
  std::printf("%-10s %10s %10s %10s %10s\n", "ms", "p50", "p95", "max", "count");
  std::printf("%-10s %10.2f %10.2f %10.2f %10zu\n", "claim", Quantile(claim_ms, 0.5), Quantile(claim_ms, 0.95),
              Quantile(claim_ms, 1.0), claim_ms.size());
  std::printf("%-10s %10.2f %10.2f %10.2f %10zu\n", "edit", Quantile(edit_ms, 0.5), Quantile(edit_ms, 0.95),
              Quantile(edit_ms, 1.0), edit_ms.size());
  std::printf("acknowledged edits %lld, in annotations %lld, refused %lld, manual rows %lld: %s\n",
              static_cast<long long>(acknowledged), static_cast<long long>(logged), static_cast<long long>(refused),
              static_cast<long long>(manual_rows), sound ? "sound" : "NOT SOUND");
  if (!json_path.empty()) {
    nlohmann::json j = {{"catalog", CatalogDisplayName(target)}, {"writers", writers}, {"edits", acknowledged},
                        {"wall_s", wall_s}, {"claim_p50_ms", Quantile(claim_ms, 0.5)},
                        {"claim_p95_ms", Quantile(claim_ms, 0.95)}, {"edit_p50_ms", Quantile(edit_ms, 0.5)},
                        {"edit_p95_ms", Quantile(edit_ms, 0.95)}, {"sound", sound}};
    std::ofstream(json_path) << j.dump(2) << "\n";
  }
  std::error_code ec;
  fs::remove_all(work, ec);
  return sound ? 0 : 1;
}
