#include "triangulation/triangulate_stage.h"

#include <spdlog/spdlog.h>
#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_pipeline.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <thread>
#include <unordered_map>
#include <unordered_set>

#include "core/catalog_annotation.h"
#include "core/catalog_keypoints.h"
#include "core/catalog_rig.h"
#include "core/catalog_runs.h"
#include "core/catalog_triangulation.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/machine.h"
#include "core/progress.h"
#include "core/safe_text.h"
#include "core/stop_signals.h"

namespace handrig {

namespace {
const char* MethodName(TriangulationMethod m) { return m == TriangulationMethod::kRobust ? "robust" : "dlt"; }
}  // namespace

void TriangulateOptions::Check() const {
  if (session.empty()) ThrowInput("--session is required");
  CheckName(session, "--session");
  if (!sequence.empty()) CheckName(sequence, "--sequence");
  if (calibration_version && *calibration_version < 1) ThrowInput("--calibration must be a version >= 1");
  frame.Check();
  temporal.Check(1e9);  // the cutoff is checked against each sequence's frame rate later
  if (batch_frames < 0) ThrowInput("--batch-frames must not be negative (0: sized from the take and the threads)");
  CheckThreads(threads, "--threads");
}

size_t BatchFrames(const TriangulateOptions& options, size_t frames) {
  if (options.batch_frames > 0) return static_cast<size_t>(options.batch_frames);
  // Reading and writing a batch are serial steps that overlap only with other batches' triangulation: a take in
  // one batch runs them back to back with the parallel part. About four batches per thread keep every thread
  // busy; 32 frames keep the per-batch transaction cheap, 512 the memory of a batch small.
  const size_t threads = options.threads > 0 ? static_cast<size_t>(options.threads)
                                             : static_cast<size_t>(std::max(1u, std::thread::hardware_concurrency()));
  return std::clamp<size_t>((frames + 4 * threads - 1) / (4 * threads), 32, 512);
}

double AutoThresholdPx(const Rig& rig) {
  std::vector<int> widths;
  for (const Camera& c : rig.cameras) widths.push_back(c.width);
  if (widths.empty()) return 10.0;
  std::nth_element(widths.begin(), widths.begin() + widths.size() / 2, widths.end());
  return std::max(4.0, 0.005 * widths[widths.size() / 2]);
}

nlohmann::json TriangulateOptions::ToJson() const {
  const auto& r = frame.robust;
  return {{"session", session},
          {"auto_threshold", auto_threshold},
          {"sequence", sequence},
          {"calibration_version", calibration_version ? nlohmann::json(*calibration_version) : nlohmann::json()},
          {"method", MethodName(frame.method)},
          {"min_confidence", frame.min_confidence},
          {"threshold_px", r.threshold_px},
          {"min_views", r.min_views},
          {"max_hypotheses", r.max_hypotheses},
          {"ransac_confidence", r.confidence},
          {"min_angle_deg", r.min_angle_deg},
          {"refine_rounds", r.refine_rounds},
          {"max_iterations", r.max_iterations},
          {"swap_test", frame.swap_test},
          {"review_min_views", frame.review_min_views},
          {"review_error_px", frame.review_error_px},
          {"use_manual", frame.use_manual},
          {"overwrite_annotated", overwrite_annotated},
          {"ranked_views", frame.ranked_views},
          {"seed", frame.seed},
          {"fill_gaps", temporal.max_gap_frames},
          {"cutoff_hz", temporal.cutoff_hz},
          {"batch_frames", batch_frames},
          {"threads", threads}};
}

namespace {

struct Batch {
  std::vector<FrameInfo> frames;
  std::vector<Keypoints2dRow> rows;
  std::vector<std::vector<ViewKeypoints>> views;  // per frame
  std::vector<FrameTriangulation> results;
};

struct Totals {
  int64_t frames = 0, joints_measured = 0, joints_review = 0, frames_review = 0, swaps = 0, hypotheses = 0;
  int64_t views_used = 0, rows_2d = 0, manual_rows = 0;
  int64_t kept_submitted = 0, kept_in_progress = 0;  // annotated frames left as they were
  std::vector<int64_t> swaps_per_camera;
  std::vector<int64_t> detections_per_camera, low_confidence_per_camera;  // the confidence filter's input, drops
  nlohmann::json swapped_views = nlohmann::json::array();                 // [frame_index, camera], the first 1000
  std::vector<float> errors;                                              // a sample of joint errors for the quantiles
};

// CPU seconds of the calling thread: on a shared machine the wall clock also counts the others' work.
double ThreadCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// Adds the calling thread's CPU time from construction to destruction to *total.
class CpuTimer {
 public:
  explicit CpuTimer(std::atomic<double>* total) : total_(total), start_(ThreadCpuSeconds()) {}
  ~CpuTimer() { total_->fetch_add(ThreadCpuSeconds() - start_); }
  CpuTimer(const CpuTimer&) = delete;
  CpuTimer& operator=(const CpuTimer&) = delete;

 private:
  std::atomic<double>* total_;
  double start_;
};

double Quantile(std::vector<float> v, double q) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

// The confidence filter's drops per camera and overall; warns when it drops more than a third of the detections
// (scores that are not per-joint probabilities, e.g. uniform in 0.9-1, lose good views at the paper's 0.95).
nlohmann::json ConfidenceFilterReport(const Rig& rig, double min_confidence, const std::vector<int64_t>& detections,
                                      const std::vector<int64_t>& dropped, const std::string& what, bool warn) {
  int64_t all = 0, all_dropped = 0;
  nlohmann::json per_camera = nlohmann::json::object();
  for (int v = 0; v < rig.size(); ++v) {
    all += detections[v];
    all_dropped += dropped[v];
    if (detections[v] == 0) continue;
    per_camera[rig.cameras[v].name] = {
        {"detections", detections[v]}, {"dropped", dropped[v]}, {"dropped_share", double(dropped[v]) / detections[v]}};
  }
  const double share = all ? double(all_dropped) / all : 0.0;
  if (warn && share > 1.0 / 3.0)
    spdlog::warn(
        "{}: the confidence filter dropped {:.0f}% of {} detections (below --min-confidence {}); if the detector's "
        "scores are not per-joint probabilities, lower --min-confidence to use more views",
        what, 100 * share, all, min_confidence);
  return {{"min_confidence", min_confidence},
          {"detections", all},
          {"dropped", all_dropped},
          {"dropped_share", share},
          {"per_camera", per_camera}};
}

// The confidence filter's table: per camera, detections and the share dropped.
void PrintConfidenceTable(const nlohmann::json& filter) {
  std::printf("confidence filter (--min-confidence %.3g): dropped %.1f %% of %lld detections\n",
              filter["min_confidence"].get<double>(), 100 * filter["dropped_share"].get<double>(),
              static_cast<long long>(filter["detections"].get<int64_t>()));
  std::printf("  %-16s %12s %9s\n", "camera", "detections", "dropped");
  for (const auto& [camera, c] : filter["per_camera"].items())
    std::printf("  %-16s %12lld %8.1f%%\n", camera.c_str(), static_cast<long long>(c["detections"].get<int64_t>()),
                100 * c["dropped_share"].get<double>());
}

nlohmann::json TriangulateSequence(Catalog& catalog, const SequenceInfo& sequence, const Rig& rig,
                                   const std::vector<TriangulationCamera>& cameras,
                                   const std::vector<camera_id_t>& camera_ids,
                                   const std::unordered_map<int64_t, int>& camera_index,
                                   const TriangulateOptions& options, StageRun* run, nlohmann::json* sequences_done,
                                   Totals* totals) {
  options.temporal.Check(sequence.fps);
  const std::vector<FrameInfo> frames = catalog.Frames(sequence.id);
  const auto start = std::chrono::steady_clock::now();
  std::unique_ptr<Progress> progress_bar;
  if (options.progress && !frames.empty())
    progress_bar = std::make_unique<Progress>("triangulate " + sequence.name, frames.size(), "frames");

  const bool temporal = options.temporal.enabled();
  std::vector<Keypoints3dRow> kept_rows;  // the temporal stage needs the whole sequence
  // The read step has a connection of its own where it can (then reads never wait for the writes); else the read
  // and write steps share the caller's connection, one at a time.
  const std::unique_ptr<Catalog> reader = OpenConcurrentReader(catalog);
  std::mutex catalog_mutex;
  size_t next = 0;
  size_t rows_per_batch = 0;
  // CPU seconds of the three steps, summed over threads: on a shared machine they show where the time goes.
  std::atomic<double> read_cpu = 0, compute_cpu = 0, write_cpu = 0;
  const std::string method = std::string(MethodName(options.frame.method)) + (options.frame.swap_test ? "+swap" : "");
  Totals seq;
  seq.swaps_per_camera.assign(rig.size(), 0);
  seq.detections_per_camera.assign(rig.size(), 0);
  seq.low_confidence_per_camera.assign(rig.size(), 0);
  const size_t batch_frames = BatchFrames(options, frames.size());
  // What the run has committed of this sequence, in its row (core/catalog_runs.h): batches commit in frame order,
  // so frames[0 .. frames_written) are this run's and the rest the run before's.
  size_t frames_written = 0;
  auto progress = [&](bool sequence_done) {
    nlohmann::json current = nullptr;
    if (sequence_done)
      sequences_done->push_back(sequence.id.value);
    else
      current = {{"sequence", sequence.id.value},
                 {"frames_done", frames_written},
                 {"frames_total", frames.size()},
                 {"first_index", frames.front().index},
                 {"last_index", frames[frames_written - 1].index},
                 {"joints_at_end", temporal}};
    return nlohmann::json{{"sequences_done", *sequences_done}, {"current", current}};
  };
  auto check_stop = [] {
    if (const int signal = PendingStopSignal())
      throw Interrupted(signal, fmt::format("stopped by {} before anything was stored: the catalogue holds what it "
                                            "held before",
                                            SignalName(signal)));
  };

  tbb::parallel_pipeline(
      3,
      tbb::make_filter<void, std::shared_ptr<Batch>>(
          tbb::filter_mode::serial_in_order,
          [&](tbb::flow_control& fc) -> std::shared_ptr<Batch> {
            if (next >= frames.size()) {
              fc.stop();
              return nullptr;
            }
            check_stop();
            CpuTimer timer(&read_cpu);
            auto batch = std::make_shared<Batch>();
            const size_t end = std::min(frames.size(), next + batch_frames);
            batch->frames.assign(frames.begin() + next, frames.begin() + end);
            next = end;
            batch->rows.reserve(rows_per_batch);
            {
              std::unique_lock lock(catalog_mutex, std::defer_lock);
              if (!reader) lock.lock();
              ReadKeypoints2dOfFrames(reader ? *reader : catalog, batch->frames, &batch->rows);
            }
            rows_per_batch = std::max(rows_per_batch, batch->rows.size());
            std::unordered_map<int64_t, size_t> position;
            for (size_t i = 0; i < batch->frames.size(); ++i) position[batch->frames[i].id.value] = i;
            batch->views.resize(batch->frames.size());
            for (const Keypoints2dRow& row : batch->rows) {
              const auto f = position.find(row.frame.value);
              const auto c = camera_index.find(row.camera.value);
              HR_CHECK(f != position.end(), "keypoints2d row of frame {} outside the batch", row.frame.value);
              HR_CHECK(c != camera_index.end(), "keypoints2d row of camera {} outside the session", row.camera.value);
              if (c->second < 0) continue;  // a camera the calibration left out
              auto& views = batch->views[f->second];
              if (views.empty() || views.back().view != c->second) views.push_back({c->second, nullptr, nullptr});
              if (row.source == KeypointSource::kDetector)
                views.back().detector = &row.points;
              else
                views.back().manual = &row.points;
            }
            return batch;
          }) &
          tbb::make_filter<std::shared_ptr<Batch>, std::shared_ptr<Batch>>(
              tbb::filter_mode::parallel,
              [&](std::shared_ptr<Batch> batch) {
                batch->results.resize(batch->frames.size());
                tbb::parallel_for(
                    tbb::blocked_range<size_t>(0, batch->frames.size()), [&](const tbb::blocked_range<size_t>& range) {
                      CpuTimer timer(&compute_cpu);
                      for (size_t i = range.begin(); i != range.end(); ++i)
                        batch->results[i] =
                            TriangulateFrame(rig, cameras, batch->views[i], batch->frames[i].index, options.frame);
                    });
                return batch;
              }) &
          tbb::make_filter<std::shared_ptr<Batch>, void>(
              tbb::filter_mode::serial_in_order, [&](std::shared_ptr<Batch> batch) {
                CpuTimer timer(&write_cpu);
                for (const auto& vk : batch->views)
                  for (const auto& v : vk) {
                    seq.rows_2d += v.detector != nullptr;
                    seq.manual_rows += v.manual != nullptr;
                  }
                std::vector<Keypoints3dRow> ordered_rows;  // every frame's, for the temporal stage
                {
                  // SIGINT/SIGTERM: this batch is not written (WriteRun marks the run and says what is).
                  check_stop();
                  std::lock_guard lock(catalog_mutex);
                  auto tx = catalog.Begin();
                  // Frames the annotators made (submitted, or in progress with joints saved) keep their joints, review
                  // flag and view scores; decided in this transaction, so a Submit committed meanwhile counts too.
                  std::vector<AnnotationState> annotated(batch->frames.size(), AnnotationState::kNone);
                  if (!options.overwrite_annotated) {
                    size_t i = 0;
                    for (const AnnotatedFrame& a : AnnotatedFramesOf(catalog, batch->frames)) {
                      while (batch->frames[i].id != a.frame) ++i;
                      annotated[i] = a.state;
                    }
                  }
                  std::vector<Keypoints3dRow> rows;  // written now (without the temporal stage)
                  std::vector<ViewScore> scores;
                  rows.reserve(batch->frames.size());
                  scores.reserve(batch->rows.size());
                  for (size_t i = 0; i < batch->frames.size(); ++i) {
                    const frame_id_t id = batch->frames[i].id;
                    if (annotated[i] != AnnotationState::kNone) {
                      ++(annotated[i] == AnnotationState::kSubmitted ? seq.kept_submitted : seq.kept_in_progress);
                      for (const ViewScore& s : catalog.ViewScoresOfFrame(id)) scores.push_back(s);
                      if (temporal) {
                        // The annotated joints take part in the neighbours' smoothing; they are not rewritten.
                        Keypoints3dRow stored;
                        stored.frame = id;
                        stored.joints.fill(std::numeric_limits<float>::quiet_NaN());
                        stored.flags.fill(0);
                        stored.inliers.fill(0);
                        ordered_rows.push_back(catalog.Keypoints3dOfFrame(id).value_or(stored));
                      }
                      continue;
                    }
                    const FrameTriangulation& r = batch->results[i];
                    Keypoints3dRow row;
                    row.frame = id;
                    row.joints = r.joints;
                    row.flags = r.flags;
                    row.inliers = r.inliers;
                    row.method = method;
                    if (temporal)
                      ordered_rows.push_back(row);
                    else
                      rows.push_back(row);
                    for (const ViewScoreResult& s : r.view_scores) {
                      scores.push_back(
                          {row.frame, camera_ids[s.view], s.occlusion, s.agreement_px, s.overlap, s.score, s.rank});
                      seq.detections_per_camera[s.view] += s.detections;
                      seq.low_confidence_per_camera[s.view] += s.low_confidence;
                    }
                    ++seq.frames;
                    seq.joints_measured += r.joints_measured;
                    seq.joints_review += r.joints_review;
                    seq.frames_review += r.needs_review;
                    seq.hypotheses += r.hypotheses;
                    seq.swaps += r.swapped_views.size();
                    for (int v : r.swapped_views) {
                      ++seq.swaps_per_camera[v];
                      if (totals->swapped_views.size() + seq.swapped_views.size() < 1000)
                        seq.swapped_views.push_back({batch->frames[i].index, rig.cameras[v].name});
                    }
                    for (int j = 0; j < kFrameJoints; ++j) {
                      if (!(r.flags[j] & kJointMeasured)) continue;
                      seq.views_used += static_cast<int64_t>(r.joints[j * 5 + 4]);
                      seq.errors.push_back(r.joints[j * 5 + 3]);
                    }
                    if (batch->frames[i].needs_review != r.needs_review) catalog.SetNeedsReview(id, r.needs_review);
                  }
                  if (!temporal) catalog.PutKeypoints3d(rows);
                  ReplaceViewScores(catalog, batch->frames, scores);
                  frames_written += batch->frames.size();
                  // The sequence's last batch completes it, unless its joints come at the end (temporal).
                  run->Mark(progress(!temporal && frames_written == frames.size()));
                  tx.Commit();
                }
                TestSignalAfterBatch(run->batches());
                if (temporal) kept_rows.insert(kept_rows.end(), ordered_rows.begin(), ordered_rows.end());
                if (progress_bar) progress_bar->Add(batch->frames.size());
              }));
  if (progress_bar) progress_bar->Finish();

  nlohmann::json temporal_json = nullptr;
  if (temporal) {
    std::vector<int64_t> index;
    for (const FrameInfo& f : frames) index.push_back(f.index);
    const TemporalSummary t = ApplyTemporal(index, sequence.fps, options.temporal, &kept_rows);
    CpuTimer timer(&write_cpu);
    check_stop();
    // The smoothed joints of the whole sequence in one transaction, with the mark that the sequence is done: its
    // frames never hold a mix of this run's joints and the run before's.
    auto tx = catalog.Begin();
    // The annotated frames (as this transaction finds them) keep their joints.
    if (!options.overwrite_annotated) {
      std::unordered_set<int64_t> annotated;
      for (const AnnotatedFrame& a : AnnotatedFramesOf(catalog, frames)) annotated.insert(a.frame.value);
      std::erase_if(kept_rows, [&](const Keypoints3dRow& r) { return annotated.count(r.frame.value) > 0; });
    }
    for (size_t b = 0; b < kept_rows.size(); b += batch_frames) {
      const size_t n = std::min<size_t>(batch_frames, kept_rows.size() - b);
      catalog.PutKeypoints3d(std::span(kept_rows).subspan(b, n));
    }
    if (!frames.empty()) run->Mark(progress(true));
    tx.Commit();
    if (!frames.empty()) TestSignalAfterBatch(run->batches());
    temporal_json = {{"joints_filled", t.joints_filled},
                     {"joints_smoothed", t.joints_smoothed},
                     {"segments_too_short", t.segments_too_short}};
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  nlohmann::json swaps_per_camera = nlohmann::json::object();
  for (int v = 0; v < rig.size(); ++v)
    if (seq.swaps_per_camera[v]) swaps_per_camera[rig.cameras[v].name] = seq.swaps_per_camera[v];
  const int64_t joints = seq.frames * kFrameJoints;
  const nlohmann::json filter = ConfidenceFilterReport(rig, options.frame.min_confidence, seq.detections_per_camera,
                                                       seq.low_confidence_per_camera, sequence.name, false);
  nlohmann::json out = {
      {"sequence", sequence.name},
      {"frames", seq.frames},
      {"rows_2d", seq.rows_2d},
      {"manual_rows", seq.manual_rows},
      {"joints", joints},
      {"joints_measured", seq.joints_measured},
      {"joints_review", seq.joints_review},
      {"frames_needs_review", seq.frames_review},
      {"frames_kept_annotated", seq.kept_submitted + seq.kept_in_progress},
      {"frames_kept_submitted", seq.kept_submitted},
      {"frames_kept_in_progress", seq.kept_in_progress},
      {"swapped_views", seq.swaps},
      {"swaps_per_camera", swaps_per_camera},
      {"mean_views_per_joint", seq.joints_measured ? double(seq.views_used) / seq.joints_measured : 0.0},
      {"hypotheses_per_joint", seq.joints_measured ? double(seq.hypotheses) / seq.joints_measured : 0.0},
      {"error_px", {{"median", Quantile(seq.errors, 0.5)}, {"p95", Quantile(seq.errors, 0.95)}}},
      {"confidence_filter", filter},
      {"temporal", temporal_json},
      {"batch_frames", batch_frames},
      {"seconds", seconds},
      {"cpu_seconds", {{"read", read_cpu.load()}, {"triangulate", compute_cpu.load()}, {"write", write_cpu.load()}}},
      {"joints_per_second", seconds > 0 ? joints / seconds : 0.0}};
  spdlog::info(
      "{}: {} frames, {}/{} joints measured, {} need review ({} frames), {} swapped views fixed, "
      "median error {:.2f} px, {:.0f} joints/s",
      sequence.name, seq.frames, seq.joints_measured, joints, seq.joints_review, seq.frames_review, seq.swaps,
      Quantile(seq.errors, 0.5), seconds > 0 ? joints / seconds : 0.0);
  if (seq.kept_submitted + seq.kept_in_progress > 0)
    spdlog::info(
        "{}: kept {} frames as annotated ({} submitted, {} in progress with saved joints): their joints, review flags "
        "and view scores are the annotators'; --overwrite-annotated recomputes them",
        sequence.name, seq.kept_submitted + seq.kept_in_progress, seq.kept_submitted, seq.kept_in_progress);
  totals->frames += seq.frames;
  totals->kept_submitted += seq.kept_submitted;
  totals->kept_in_progress += seq.kept_in_progress;
  totals->joints_measured += seq.joints_measured;
  totals->joints_review += seq.joints_review;
  totals->frames_review += seq.frames_review;
  totals->swaps += seq.swaps;
  totals->detections_per_camera.resize(rig.size(), 0);
  totals->low_confidence_per_camera.resize(rig.size(), 0);
  for (int v = 0; v < rig.size(); ++v) {
    totals->detections_per_camera[v] += seq.detections_per_camera[v];
    totals->low_confidence_per_camera[v] += seq.low_confidence_per_camera[v];
  }
  for (auto& s : seq.swapped_views) totals->swapped_views.push_back(s);
  return out;
}

}  // namespace

nlohmann::json TriangulateSession(Catalog& catalog, const TriangulateOptions& options_in) {
  options_in.Check();
  const std::string started_at = NowUtc();
  TriangulateOptions options = options_in;
  const auto session = catalog.FindSession(options.session);
  if (!session) {
    std::vector<std::string> names;
    for (const auto& s : catalog.Sessions()) names.push_back(s.name);
    ThrowInput("{}: no session '{}'; the catalogue has {}", catalog.path().string(), options.session,
               names.empty() ? std::string("none") : fmt::format("{}", fmt::join(names, ", ")));
  }
  std::optional<calibration_id_t> calibration;
  if (options.calibration_version) {
    for (const auto& c : catalog.Calibrations(session->id))
      if (c.version == *options.calibration_version) calibration = c.id;
    if (!calibration)
      ThrowInput("--calibration: session '{}' has no calibration version {}", session->name,
                 *options.calibration_version);
  }
  // A camera the calibration left out is named and its views are not used; the others go on.
  const PartialRig partial = LoadPartialRig(catalog, session->id, calibration);
  const Rig& rig = partial.rig;
  rig.Check();
  if (partial.num_calibrated() < 2)
    ThrowInput("{}: calibration {} of session '{}' has {} calibrated camera(s); triangulation needs 2",
               catalog.path().string(), partial.calibration.value, session->name, partial.num_calibrated());
  if (!partial.uncalibrated.empty())
    spdlog::warn("session '{}': {} camera(s) without parameters in calibration {} are not used: {}", session->name,
                 partial.uncalibrated.size(), partial.calibration.value, fmt::join(partial.uncalibrated, ", "));
  if (options.auto_threshold) options.frame.robust.threshold_px = AutoThresholdPx(rig);
  if (rig.size() > 64) ThrowInput("session '{}' has {} cameras; inlier masks hold 64", session->name, rig.size());
  const std::vector<CameraInfo> camera_infos = catalog.Cameras(session->id);
  std::vector<camera_id_t> camera_ids;
  std::unordered_map<int64_t, int> camera_index;
  for (size_t i = 0; i < camera_infos.size(); ++i) {
    camera_ids.push_back(camera_infos[i].id);
    camera_index[camera_infos[i].id.value] = partial.calibrated[i] ? static_cast<int>(i) : -1;  // -1: not used
  }
  HR_CHECK(static_cast<int>(camera_ids.size()) == rig.size(), "rig and cameras of session '{}' differ", session->name);
  const std::vector<TriangulationCamera> cameras = MakeTriangulationCameras(rig);

  std::vector<SequenceInfo> sequences;
  // Without --sequence: every motion take (calibration takes hold boards, not hands).
  for (const SequenceInfo& s : catalog.Sequences(session->id))
    if (options.sequence.empty() ? s.category != "calibration" : s.name == options.sequence) sequences.push_back(s);
  if (sequences.empty()) {
    if (options.sequence.empty()) ThrowInput("session '{}' has no sequences", session->name);
    std::vector<std::string> names;
    for (const SequenceInfo& s : catalog.Sequences(session->id)) names.push_back(s.name);
    ThrowInput("--sequence: session '{}' has no sequence '{}'; it has {}", session->name, options.sequence,
               names.empty() ? std::string("none") : fmt::format("{}", fmt::join(names, ", ")));
  }

  std::unique_ptr<tbb::global_control> threads;
  if (options.threads > 0)
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, options.threads);
  const auto start = std::chrono::steady_clock::now();
  Totals totals;
  nlohmann::json per_sequence = nlohmann::json::array();
  // Rows of an import that did not complete are not triangulated (core/catalog_runs.h).
  RefuseUnfinishedRuns(catalog, sequences, "handrig-triangulate", {"import"});
  // Nothing to triangulate is the user's mistake (a forgotten import), not a run of zero frames.
  if (std::none_of(sequences.begin(), sequences.end(),
                   [&](const SequenceInfo& s) { return HasKeypoints2d(catalog, s.id); })) {
    ThrowInput("{}: {} of session '{}' {} no 2D keypoints: import the detections first (handrig-import)",
               catalog.path().string(),
               sequences.size() == 1 ? "sequence '" + sequences[0].name + "'" : "the sequences", session->name,
               sequences.size() == 1 ? "has" : "have");
  }
  RunInfo run_info;
  run_info.stage = "triangulate";
  run_info.session = session->id;
  run_info.started_at = started_at;
  run_info.options_json = DumpJson(options.ToJson());
  StageRun run(catalog, run_info, sequences);
  nlohmann::json sequences_done = nlohmann::json::array();
  WriteRun(run, [&] {
    TestSignalAfterBatch(0);  // the test hook's "before the first batch"
    for (const SequenceInfo& s : sequences)
      per_sequence.push_back(TriangulateSequence(catalog, s, rig, cameras, camera_ids, camera_index, options, &run,
                                                 &sequences_done, &totals));
  });
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const int64_t joints = totals.frames * kFrameJoints;
  totals.detections_per_camera.resize(rig.size(), 0);
  totals.low_confidence_per_camera.resize(rig.size(), 0);
  const nlohmann::json filter =
      ConfidenceFilterReport(rig, options.frame.min_confidence, totals.detections_per_camera,
                             totals.low_confidence_per_camera, "session '" + session->name + "'", true);
  if (options.print_table) PrintConfidenceTable(filter);
  nlohmann::json summary = {{"session", session->name},
                            {"cameras", rig.size()},
                            {"uncalibrated_cameras", partial.uncalibrated},
                            {"threshold_px", options.frame.robust.threshold_px},
                            {"frames", totals.frames},
                            {"joints", joints},
                            {"joints_measured", totals.joints_measured},
                            {"joints_review", totals.joints_review},
                            {"frames_needs_review", totals.frames_review},
                            {"frames_kept_annotated", totals.kept_submitted + totals.kept_in_progress},
                            {"swapped_views", totals.swaps},
                            {"swapped_views_list", totals.swapped_views},
                            {"confidence_filter", filter},
                            {"seconds", seconds},
                            {"joints_per_second", seconds > 0 ? joints / seconds : 0.0},
                            {"sequences", per_sequence}};
  // The run is complete: its row (in progress since the first batch) says so, with the summary.
  summary["run_id"] = run.Complete(summary).value;
  return summary;
}

int RunTriangulate(int argc, char** argv) {
  CLI::App app{"Triangulates a session's 2D keypoints into 3D joints, with diagnostics, view scores and ranks"};
  CommonOptions common;
  AddCommonOptions(app, &common);
  TriangulateOptions o;
  std::string method = "robust";
  int calibration = 0;
  bool no_swap = false, ignore_manual = false, quiet = false;
  app.add_option("--session", o.session, "Session name")->required();
  app.add_option("--sequence", o.sequence, "Only this sequence (default: every sequence of the session)");
  app.add_option("--calibration", calibration, "Calibration version (default: the newest)");
  app.add_option("--method", method, "robust (view selection + refinement) or dlt (plain weighted DLT)")
      ->check(CLI::IsMember({"robust", "dlt"}))
      ->capture_default_str();
  app.add_option("--min-confidence", o.frame.min_confidence, "Per-joint confidence filter")->capture_default_str();
  double threshold_px = 0;
  app.add_option("--threshold-px", threshold_px,
                 "Inlier threshold on each view's reprojection error (0: 0.5 % of the image width, at least 4 px)")
      ->capture_default_str();
  app.add_option("--min-views", o.frame.robust.min_views, "Fewest inlier views of a triangulated joint")
      ->capture_default_str();
  app.add_option("--max-hypotheses", o.frame.robust.max_hypotheses, "View pairs sampled at most per joint")
      ->capture_default_str();
  bool swap_test = false;
  app.add_flag("--no-swap-test", no_swap, "Do not test views for exchanged hands");
  app.add_flag("--swap-test", swap_test, "Test views for exchanged hands with --method dlt too (robust: always)");
  app.add_option("--review-min-views", o.frame.review_min_views, "A joint with fewer inlier views needs review")
      ->capture_default_str();
  app.add_option("--review-error-px", o.frame.review_error_px, "A joint with a larger RMS error needs review")
      ->capture_default_str();
  app.add_flag("--ignore-manual", ignore_manual, "Use the detector's points only, not the annotators'");
  app.add_flag("--overwrite-annotated", o.overwrite_annotated,
               "Recompute the frames annotators submitted or saved too (default: they keep their joints, review "
               "flag and view scores)");
  app.add_option("--ranked-views", o.frame.ranked_views, "Views ranked for the annotator")->capture_default_str();
  app.add_option("--seed", o.frame.seed, "Seed of the view-pair sampling")->capture_default_str();
  app.add_option("--fill-gaps", o.temporal.max_gap_frames, "Fill gaps of up to N frames (0: off)")
      ->capture_default_str();
  app.add_option("--cutoff-hz", o.temporal.cutoff_hz, "Zero-phase low-pass cutoff in Hz (0: off)")
      ->capture_default_str();
  app.add_option("--batch-frames", o.batch_frames,
                 "Frames per batch and transaction (0: from the take and the threads, 32-512)")
      ->capture_default_str();
  app.add_option("--threads", o.threads, "Worker threads (0: every core)")->capture_default_str();
  app.add_flag("--quiet", quiet, "No progress bar");
  return RunStage(app, argc, argv, common, [&] {
    o.auto_threshold = threshold_px == 0;
    if (threshold_px != 0) o.frame.robust.threshold_px = threshold_px;
    o.frame.method = method == "dlt" ? TriangulationMethod::kWeightedDlt : TriangulationMethod::kRobust;
    if (calibration != 0) o.calibration_version = calibration;
    if (no_swap && swap_test) ThrowInput("--swap-test and --no-swap-test contradict each other");
    // The plain DLT is the comparison baseline: it does not fix labels unless asked.
    o.frame.swap_test = !no_swap && (o.frame.method == TriangulationMethod::kRobust || swap_test);
    o.print_table = !quiet;
    o.frame.use_manual = !ignore_manual;
    o.progress = !quiet;
    o.Check();
    Catalog catalog(common.catalog, OpenMode::kReadWrite);
    // SIGINT/SIGTERM: the batch in hand is not written, the run is marked interrupted, exit 130/143.
    StopSignals signals;
    nlohmann::json summary;
    try {
      summary = TriangulateSession(catalog, o);  // records its run (core/catalog_runs.h)
    } catch (const Interrupted& e) {
      spdlog::error("handrig-triangulate {}", e.what());
      return e.exit_code();
    }
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
