#include "core/catalog_tool.h"

#include "core/catalog_copy.h"
#include "core/catalog_postgres.h"

#include <spdlog/spdlog.h>

#include <cmath>
#include <fstream>
#include <limits>

#include "core/catalog_keypoints.h"
#include "core/catalog_runs.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/evaluate.h"
#include "core/npy.h"
#include "core/safe_text.h"
#include "core/catalog_check.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;

void ExportOptions::Check() const {
  if (sequence.empty() == session.empty()) ThrowInput("export: give exactly one of --sequence NAME and --session NAME");
  if (format != "npz" && format != "json" && format != "trc" && format != "csv")
    ThrowInput("--format: '{}' is not npz, json, trc or csv", format);
  if (!(csv_unit_m > 0) || !std::isfinite(csv_unit_m)) ThrowInput("--csv-unit-m: {} must be positive", csv_unit_m);
  if (out_dir.empty()) ThrowInput("--out: an output folder is required");
}

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

struct ExportArrays {
  std::map<std::string, NpyArray> arrays;
  nlohmann::json schema = nlohmann::json::object();
  void Add(const std::string& key, NpyArray array, const std::string& meaning) {
    schema[key] = {{"dtype", array.descr}, {"shape", array.shape}, {"meaning", meaning}};
    arrays[key] = std::move(array);
  }
};

// "a, b, c" of at most 20 names, with how many more there are.
std::string NameList(const std::vector<std::string>& names) {
  if (names.empty()) return "none";
  std::string out;
  for (size_t i = 0; i < std::min<size_t>(names.size(), 20); ++i) out += (i ? ", " : "") + names[i];
  if (names.size() > 20) out += fmt::format(" and {} more", names.size() - 20);
  return out;
}

// Text written through a temporary file and a rename: a failed export leaves no half-written file.
void WriteText(const fs::path& path, const std::string& text) { WriteFileAtomic(path, text, "export"); }

// A marker name per frame joint: "left_WRIST" ... "right_PINKY_TIP".
std::string MarkerName(int frame_joint) {
  return fmt::format("{}_{}", HandName(static_cast<Hand>(frame_joint / kJointsPerHand)),
                     JointName(static_cast<Joint>(frame_joint % kJointsPerHand)));
}

// A float cell; empty where NaN (what pandas writes for missing values and OpenSim and anipose read back).
void AppendNumber(std::string* out, double v, const char* format) {
  if (std::isfinite(v)) *out += fmt::format(fmt::runtime(format), v);
}

// Pose2Sim's / OpenSim's TRC marker file: a five-line header, then one tab-separated row per frame (frame index,
// time, x y z in metres per joint; empty cells where a joint was not triangulated).
std::string TrcText(const std::string& file_name, double fps, const std::vector<FrameInfo>& frames,
                    const std::map<int64_t, const Keypoints3dRow*>& rows) {
  const size_t F = frames.size();
  const int64_t first = F ? frames.front().index : 0;
  std::string out = fmt::format("PathFileType\t4\t(X/Y/Z)\t{}\n", file_name);
  out += "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n";
  out += fmt::format("{}\t{}\t{}\t{}\tm\t{}\t{}\t{}\n", fps, fps, F, kFrameJoints, fps, first, F);
  out += "Frame#\tTime";
  for (int j = 0; j < kFrameJoints; ++j) out += "\t" + MarkerName(j) + (j + 1 < kFrameJoints ? "\t\t" : "");
  out += "\n\t";
  for (int j = 0; j < kFrameJoints; ++j) out += fmt::format("\tX{0}\tY{0}\tZ{0}", j + 1);
  out += "\n";
  for (const FrameInfo& f : frames) {
    out += fmt::format("{}\t{:.6f}", f.index, f.timestamp_s ? *f.timestamp_s : f.index / fps);
    const auto it = rows.find(f.id.value);
    for (int j = 0; j < kFrameJoints; ++j)
      for (int c = 0; c < 3; ++c) {
        out += '\t';
        if (it != rows.end()) AppendNumber(&out, it->second->joints[j * 5 + c], "{:.6f}");
      }
    out += '\n';
  }
  return out;
}

// anipose's points3d.csv layout: per joint <name>_x, _y, _z (in units of `unit_m` metres), _error (RMS
// reprojection error over the inlier views, px), _ncams (inlier views), _score (mean detection confidence of the
// inlier views); then fnum, the frame index. Empty cells where a joint was not triangulated.
std::string AniposeCsvText(const Catalog& catalog, const SequenceInfo& seq, const std::vector<FrameInfo>& frames,
                           const std::map<int64_t, const Keypoints3dRow*>& rows, double unit_m) {
  // Camera index (the inlier masks' bit) of each camera id.
  std::map<int64_t, int> camera_index;
  const auto cameras = catalog.Cameras(seq.session);
  for (size_t i = 0; i < cameras.size(); ++i) camera_index[cameras[i].id.value] = static_cast<int>(i);
  std::string out;
  for (int j = 0; j < kFrameJoints; ++j) {
    const std::string n = MarkerName(j);
    out += fmt::format("{0}_x,{0}_y,{0}_z,{0}_error,{0}_ncams,{0}_score,", n);
  }
  out += "fnum\n";
  // The scores need the 2D rows: read a run of frames at a time (a whole take's rows need not fit in memory).
  constexpr size_t kChunk = 512;
  for (size_t b = 0; b < frames.size(); b += kChunk) {
    const size_t e = std::min(frames.size(), b + kChunk);
    const auto rows2d = Keypoints2dOfFrameRange(catalog, seq.id, frames[b].index, frames[e - 1].index, std::nullopt);
    // Per frame and camera: the detector's points, the manual ones overriding them joint by joint (as
    // handrig-triangulate uses them).
    std::map<std::pair<int64_t, int>, std::pair<const Keypoints2d*, const Keypoints2d*>> views;
    for (const auto& r : rows2d) {
      const auto c = camera_index.find(r.camera.value);
      if (c == camera_index.end()) continue;
      auto& v = views[{r.frame.value, c->second}];
      (r.source == KeypointSource::kDetector ? v.first : v.second) = &r.points;
    }
    for (size_t i = b; i < e; ++i) {
      const FrameInfo& f = frames[i];
      const auto it = rows.find(f.id.value);
      for (int j = 0; j < kFrameJoints; ++j) {
        const Keypoints3dRow* row = it == rows.end() ? nullptr : it->second;
        const bool measured = row && std::isfinite(row->joints[j * 5]);
        if (measured) {
          for (int c = 0; c < 3; ++c) out += fmt::format("{:.6f},", row->joints[j * 5 + c] / unit_m);
          AppendNumber(&out, row->joints[j * 5 + 3], "{:.4f}");
          out += fmt::format(",{},", static_cast<int>(row->joints[j * 5 + 4]));
          double sum = 0;
          int n = 0;
          for (int v = 0; v < 64; ++v) {
            if (!(row->inliers[j] >> v & 1)) continue;
            const auto view = views.find({f.id.value, v});
            if (view == views.end()) continue;
            const Keypoints2d* manual = view->second.second;
            const Keypoints2d* p = manual && std::isfinite((*manual)[j * 3]) ? manual : view->second.first;
            if (!p) continue;
            const float c = (*p)[j * 3 + 2];
            sum += std::isfinite(c) ? c : 1.0;  // a manual point without a confidence counts as certain
            ++n;
          }
          if (n) AppendNumber(&out, sum / n, "{:.4f}");
          out += ',';
        } else {
          out += ",,,,0,,";
        }
      }
      out += fmt::format("{}\n", f.index);
    }
  }
  return out;
}

nlohmann::json ToJsonValue(const NpyArray& a) {
  const auto values = a.ToDoubles();
  nlohmann::json flat = nlohmann::json::array();
  for (double v : values) flat.push_back(std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr));
  return {{"shape", a.shape}, {"dtype", a.descr}, {"data", flat}};
}

}  // namespace

nlohmann::json ExportSequence(const Catalog& catalog, const ExportOptions& options) {
  options.Check();
  if (options.sequence.empty()) ThrowInput("export: --sequence is required here");
  const auto seq = catalog.FindSequence(options.sequence);
  if (!seq) {
    std::vector<std::string> names;
    for (const auto& s : catalog.Sequences()) names.push_back(s.name);
    ThrowInput("{}: no sequence named '{}'; the catalogue has {}", catalog.path().string(), options.sequence,
               NameList(names));
  }
  // Rows of an import or triangulation that did not complete are a mix of two runs: not exported
  // (core/catalog_runs.h).
  RefuseUnfinishedRuns(catalog, std::span(&*seq, 1), "handrig-catalog export", {"import", "triangulate"});
  const auto frames = catalog.Frames(seq->id);
  ExpectWritableOutputDirectory(options.out_dir, "--out");
  if (options.format == "trc" || options.format == "csv") {
    const auto k3d = catalog.Keypoints3dOfSequence(seq->id);
    std::map<int64_t, const Keypoints3dRow*> by_frame;
    for (const auto& r : k3d) by_frame[r.frame.value] = &r;
    const fs::path path = options.out_dir / (seq->name + "." + options.format);
    const double fps = seq->fps > 0 ? seq->fps : 30.0;
    WriteText(path, options.format == "trc" ? TrcText(path.filename().string(), fps, frames, by_frame)
                                            : AniposeCsvText(catalog, *seq, frames, by_frame, options.csv_unit_m));
    return {{"sequence", seq->name}, {"frames", frames.size()}, {"keypoints3d_rows", k3d.size()},
            {"hand_fit_rows", 0},    {"file", path.string()},   {"format", options.format}};
  }
  const size_t F = frames.size();
  std::map<int64_t, size_t> row_of;
  std::vector<int64_t> frame_index(F);
  std::vector<double> timestamps(F, std::numeric_limits<double>::quiet_NaN());
  for (size_t i = 0; i < F; ++i) {
    row_of[frames[i].id.value] = i;
    frame_index[i] = frames[i].index;
    if (frames[i].timestamp_s) timestamps[i] = *frames[i].timestamp_s;
  }
  ExportArrays ex;
  ex.Add("frame_index", NpyArray::Int64({F}, frame_index), "frame index within the sequence");
  ex.Add("timestamp_s", NpyArray::Float64({F}, timestamps), "frame time in seconds, NaN where unknown");

  const auto k3d = catalog.Keypoints3dOfSequence(seq->id);
  if (!k3d.empty()) {
    std::vector<float> joints(F * kFrameJoints * 3, kNaN), error(F * kFrameJoints, kNaN), views(F * kFrameJoints, 0);
    std::vector<uint8_t> flags(F * kFrameJoints, 0);
    for (const auto& row : k3d) {
      const size_t f = row_of.at(row.frame.value);
      for (int j = 0; j < kFrameJoints; ++j) {
        for (int c = 0; c < 3; ++c) joints[(f * kFrameJoints + j) * 3 + c] = row.joints[j * 5 + c];
        error[f * kFrameJoints + j] = row.joints[j * 5 + 3];
        views[f * kFrameJoints + j] = row.joints[j * 5 + 4];
        flags[f * kFrameJoints + j] = row.flags[j];
      }
    }
    ex.Add("joints3d", NpyArray::Float32({F, kFrameJoints, 3}, joints),
           "triangulated joints in metres, world frame; joints 0-20 left hand, 21-41 right, Mediapipe order; NaN "
           "where not triangulated");
    ex.Add("joints3d_error_px", NpyArray::Float32({F, kFrameJoints}, error),
           "RMS reprojection error over the inlier views, in pixels; NaN where not triangulated or filled");
    ex.Add("joints3d_views", NpyArray::Float32({F, kFrameJoints}, views), "number of inlier views");
    ex.Add("joints3d_flags", NpyArray::UInt8({F, kFrameJoints}, flags),
           "bit flags: 1 measured, 2 filled (interpolated), 4 needs review, 8 smoothed, 16 annotated");
  }

  const auto fits = catalog.HandFitsOfSequence(seq->id);
  if (!fits.empty()) {
    size_t B = 0;
    for (const auto& fit : fits) B = std::max(B, fit.params.betas.size());
    std::vector<float> betas(F * 2 * B, kNaN), orient(F * 2 * 3, kNaN), pose(F * 2 * 45, kNaN), trans(F * 2 * 3, kNaN),
        fj(F * 2 * kJointsPerHand * 3, kNaN), residual(F * 2, kNaN);
    std::vector<uint8_t> converged(F * 2, 0);
    for (const auto& fit : fits) {
      const size_t f = row_of.at(fit.frame.value), h = static_cast<size_t>(fit.hand), k = f * 2 + h;
      for (size_t b = 0; b < fit.params.betas.size(); ++b) betas[k * B + b] = fit.params.betas[b];
      for (int c = 0; c < 3; ++c) orient[k * 3 + c] = fit.params.global_orient[c];
      for (int c = 0; c < 45; ++c) pose[k * 45 + c] = fit.params.hand_pose[c];
      for (int c = 0; c < 3; ++c) trans[k * 3 + c] = fit.params.translation[c];
      for (int c = 0; c < kJointsPerHand * 3; ++c) fj[k * kJointsPerHand * 3 + c] = fit.joints[c];
      residual[k] = static_cast<float>(fit.residual_mm);
      converged[k] = fit.converged ? 1 : 0;
    }
    ex.Add("betas", NpyArray::Float32({F, 2, B}, betas), "MANO shape parameters per frame and hand (0 left, 1 right)");
    ex.Add("global_orient", NpyArray::Float32({F, 2, 3}, orient), "MANO global rotation, axis-angle");
    ex.Add("hand_pose", NpyArray::Float32({F, 2, 45}, pose), "MANO local pose, 15 joints x axis-angle, MANO order");
    ex.Add("transl", NpyArray::Float32({F, 2, 3}, trans), "hand translation in metres");
    ex.Add("fit_joints", NpyArray::Float32({F, 2, kJointsPerHand, 3}, fj),
           "joints of the fitted model, Mediapipe order");
    ex.Add("fit_residual_mm", NpyArray::Float32({F, 2}, residual), "mean joint residual of the fit in mm");
    ex.Add("fit_converged", NpyArray::UInt8({F, 2}, converged), "1 where the solver converged");
  }

  const fs::path data_path = options.out_dir / (seq->name + "." + options.format);
  if (options.format == "npz") {
    WriteNpz(data_path, ex.arrays);
  } else {
    nlohmann::json doc = nlohmann::json::object();
    for (const auto& [key, array] : ex.arrays) doc[key] = ToJsonValue(array);
    WriteText(data_path, DumpJson(doc) + "\n");
  }
  nlohmann::json schema = {{"sequence", seq->name},
                           {"category", seq->category},
                           {"fps", seq->fps},
                           {"frames", F},
                           {"file", data_path.filename().string()},
                           {"units", "metres, seconds, pixels; rotations axis-angle"},
                           {"joint_layout", "42 joints per frame: left hand 0-20, right hand 21-41, Mediapipe order"},
                           {"arrays", ex.schema}};
  const fs::path schema_path = options.out_dir / (seq->name + ".schema.json");
  WriteText(schema_path, DumpJson(schema, 2) + "\n");
  return {{"sequence", seq->name},          {"frames", F},
          {"keypoints3d_rows", k3d.size()}, {"hand_fit_rows", fits.size()},
          {"file", data_path.string()},     {"schema", schema_path.string()},
          {"format", options.format}};
}

nlohmann::json ExportSession(const Catalog& catalog, const ExportOptions& options) {
  options.Check();
  const auto session = catalog.FindSession(options.session);
  if (!session) {
    std::vector<std::string> names;
    for (const auto& s : catalog.Sessions()) names.push_back(s.name);
    ThrowInput("{}: no session named '{}'; the catalogue has {}", catalog.path().string(), options.session,
               NameList(names));
  }
  // Every sequence is checked before the first is written: a refusal leaves no part of the session exported.
  RefuseUnfinishedRuns(catalog, catalog.Sequences(session->id), "handrig-catalog export", {"import", "triangulate"});
  nlohmann::json sequences = nlohmann::json::array();
  for (const auto& s : catalog.Sequences(session->id)) {
    if (s.category == "calibration") continue;
    ExportOptions one = options;
    one.session.clear();
    one.sequence = s.name;
    sequences.push_back(ExportSequence(catalog, one));
  }
  if (sequences.empty()) ThrowInput("session '{}' has no motion sequences to export", session->name);
  return {{"session", session->name}, {"format", options.format}, {"sequences", sequences}};
}

int RunCatalog(int argc, char** argv) {
  CLI::App app{"handrig-catalog: create, inspect, check and export a handrig dataset catalogue"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);  // copy names its two catalogues itself
  app.require_subcommand(1);
  auto* init = app.add_subcommand("init", "Create an empty catalogue at --catalog (a file or a postgresql:// URI)");
  auto* copy = app.add_subcommand("copy",
                                  "Copy every table of catalogue SRC into the empty catalogue DST (SQLite or "
                                  "PostgreSQL either side), ids kept, blobs bit-exact, verified by digests");
  std::string copy_src, copy_dst;
  copy->add_option("SRC", copy_src, "Source catalogue: a file or a postgresql:// URI")->required();
  copy->add_option("DST", copy_dst, "Destination: a new file, or an empty PostgreSQL database")->required();
  auto* info = app.add_subcommand("info", "Row counts per table, file size and schema version");
  auto* check = app.add_subcommand("check", "Integrity, foreign-key and blob-shape check; exit 1 on problems");
  auto* list = app.add_subcommand("list", "List sessions, sequences or cameras");
  std::string what;
  list->add_option("what", what, "sessions | sequences | cameras")
      ->required()
      ->check(CLI::IsMember({"sessions", "sequences", "cameras"}));
  auto* exp = app.add_subcommand("export",
                                 "Export 3D joints (and hand fits) of a sequence or of every sequence of a session as "
                                 "NPZ, JSON, TRC (Pose2Sim/OpenSim markers) or CSV (anipose points3d)");
  ExportOptions export_options;
  std::string out_dir;
  exp->add_option("--sequence", export_options.sequence, "Sequence name");
  exp->add_option("--session", export_options.session, "Session name: every motion sequence of it");
  exp->add_option("--format", export_options.format, "npz, json, trc or csv")->capture_default_str();
  exp->add_option("--csv-unit-m", export_options.csv_unit_m,
                  "csv: coordinates in units of this many metres (anipose's calibration unit; 0.001 = mm)")
      ->capture_default_str();
  exp->add_option("--out", out_dir, "Output folder")->required();
  auto* eval = app.add_subcommand("evaluate",
                                  "Compare a synthetic session's 3D joints, hand fits and calibration "
                                  "with its ground truth (MPJPE, PCK); the run is recorded");
  EvaluateOptions evaluate_options;
  eval->add_option("--session", evaluate_options.session, "Session name")->required();
  eval->add_option("--sequence", evaluate_options.sequence, "Only this sequence (default: all with ground truth)");
  eval->add_option("--pck-mm", evaluate_options.pck_threshold_mm, "PCK threshold in mm")->capture_default_str();

  return RunStage(app, argc, argv, common, [&]() -> int {
    if (!*copy && common.catalog.empty())
      ThrowInput("--catalog is required (a file or a postgresql:// URI; or set HANDRIG_CATALOG)");
    const std::string shown = CatalogDisplayName(common.catalog);
    nlohmann::json summary = {{"catalog", shown}};
    if (*init) {
      bool existed = fs::exists(common.catalog);
      if (IsPostgresUri(common.catalog)) {
        try {
          Catalog probe(common.catalog, OpenMode::kReadOnly);
          existed = true;
        } catch (const InputError&) {
          // No catalogue in the database yet (anything else, as an unreachable server, fails the open below too).
        }
      }
      Catalog catalog(common.catalog, OpenMode::kCreate);
      spdlog::info("{}: {} catalogue, schema v{}", shown, existed ? "existing" : "new", catalog.schema_version());
      summary["schema_version"] = catalog.schema_version();
      summary["created"] = !existed;
    } else if (*info) {
      Catalog catalog(common.catalog, OpenMode::kReadOnly);
      std::printf("catalogue       %s\nschema version  %d\n", shown.c_str(), catalog.schema_version());
      if (catalog.postgres()) {
        std::printf("server          %s (PostgreSQL)\n", CatalogServer(catalog).c_str());
        summary["server"] = CatalogServer(catalog);
      } else {
        const auto size = fs::file_size(common.catalog);
        std::printf("file size       %.1f MB\n", size / 1e6);
        summary["file_size_bytes"] = size;
      }
      nlohmann::json counts = nlohmann::json::object();
      for (const auto& [table, n] : catalog.TableCounts()) {
        std::printf("  %-22s %12lld\n", table.c_str(), static_cast<long long>(n));
        counts[table] = n;
      }
      summary["schema_version"] = catalog.schema_version();
      summary["counts"] = counts;
    } else if (*copy) {
      const CopyResult r = CopyCatalog(copy_src, copy_dst);
      const std::string src = CatalogDisplayName(copy_src), dst = CatalogDisplayName(copy_dst);
      std::printf("%-22s %12s %18s %18s\n", "table", "rows", "digest (source)", "digest (copy)");
      nlohmann::json tables = nlohmann::json::array();
      int64_t rows = 0;
      for (size_t i = 0; i < r.source.size(); ++i) {
        const auto& a = r.source[i];
        const auto& b = i < r.destination.size() ? r.destination[i] : TableDigest{};
        const bool same = a.rows == b.rows && a.digest == b.digest;
        std::printf("%-22s %12lld %18s %18s%s\n", a.table.c_str(), static_cast<long long>(a.rows),
                    DigestText(a.digest).c_str(), DigestText(b.digest).c_str(), same ? "" : "  DIFFERENT");
        tables.push_back({{"table", a.table}, {"rows", a.rows}, {"source_digest", DigestText(a.digest)},
                          {"copy_rows", b.rows}, {"copy_digest", DigestText(b.digest)}});
        rows += a.rows;
      }
      summary["source"] = src;
      summary["destination"] = dst;
      summary["tables"] = tables;
      summary["rows"] = rows;
      summary["identical"] = r.identical;
      WriteSummaryJson(common.summary_json, summary);
      if (!r.identical) {
        spdlog::error("copy: {} differs from {} after the copy (the tables marked DIFFERENT)", dst, src);
        return 1;
      }
      spdlog::info("copied {} rows of {} into {}: every table's rows and digest match", rows, src, dst);
      return 0;
    } else if (*check) {
      const auto report = CheckCatalogFile(common.catalog);
      for (const auto& p : report.problems) std::printf("problem: %s\n", p.c_str());
      std::printf("%s: %zu problem(s); %lld blob rows checked\n", shown.c_str(), report.problems.size(),
                  static_cast<long long>(report.blobs_checked));
      summary["problems"] = report.problems;
      summary["blob_rows_checked"] = report.blobs_checked;
      WriteSummaryJson(common.summary_json, summary);
      return report.problems.empty() ? 0 : 1;
    } else if (*list) {
      Catalog catalog(common.catalog, OpenMode::kReadOnly);
      nlohmann::json rows = nlohmann::json::array();
      if (what == "sessions") {
        for (const auto& s : catalog.Sessions()) {
          const auto cams = catalog.Cameras(s.id).size();
          const auto seqs = catalog.Sequences(s.id).size();
          std::printf("%-24s %-8s %3zu cameras %3zu sequences  %s  %s\n", s.name.c_str(), s.source.c_str(), cams, seqs,
                      s.created_at.c_str(), s.root_dir.c_str());
          rows.push_back({{"name", s.name},
                          {"source", s.source},
                          {"cameras", cams},
                          {"sequences", seqs},
                          {"root_dir", s.root_dir},
                          {"created_at", s.created_at}});
        }
      } else if (what == "sequences") {
        for (const auto& q : catalog.Sequences()) {
          const auto session = catalog.GetSession(q.session);
          std::printf("%-28s %-20s %-14s %6lld frames @ %.1f fps\n", q.name.c_str(), session.name.c_str(),
                      q.category.c_str(), static_cast<long long>(q.frame_count), q.fps);
          rows.push_back({{"name", q.name},
                          {"session", session.name},
                          {"category", q.category},
                          {"frames", q.frame_count},
                          {"fps", q.fps}});
        }
      } else {
        for (const auto& c : catalog.AllCameras()) {
          const auto session = catalog.GetSession(c.session);
          std::printf("%-20s %-12s %5dx%-5d %-10s %s\n", session.name.c_str(), c.name.c_str(), c.width, c.height,
                      c.backend.c_str(), c.serial.c_str());
          rows.push_back({{"session", session.name},
                          {"name", c.name},
                          {"width", c.width},
                          {"height", c.height},
                          {"backend", c.backend},
                          {"serial", c.serial}});
        }
      }
      summary[what] = rows;
    } else if (*exp) {
      Catalog catalog(common.catalog, OpenMode::kReadOnly);
      export_options.out_dir = out_dir;
      if (export_options.session.empty()) {
        summary["export"] = ExportSequence(catalog, export_options);
        spdlog::info("exported {} ({} frames) to {}", export_options.sequence,
                     summary["export"]["frames"].get<size_t>(), summary["export"]["file"].get<std::string>());
      } else {
        summary["export"] = ExportSession(catalog, export_options);
        for (const auto& s : summary["export"]["sequences"])
          spdlog::info("exported {} ({} frames) to {}", s["sequence"].get<std::string>(), s["frames"].get<size_t>(),
                       s["file"].get<std::string>());
      }
    } else if (*eval) {
      Catalog catalog(common.catalog, OpenMode::kReadWrite);
      const auto result = EvaluateSession(catalog, evaluate_options);
      for (const char* part : {"keypoints3d", "hand_fits"}) {
        const auto& r = result[part];
        if (r.is_null()) {
          std::printf("%-12s none in the catalogue\n", part);
        } else {
          std::printf("%-12s MPJPE %8.3f mm  median %8.3f mm  PCK@%.0fmm %6.1f %%  coverage %6.1f %%\n", part,
                      r["mpjpe_mm"].is_null() ? NAN : r["mpjpe_mm"].get<double>(),
                      r["median_mm"].is_null() ? NAN : r["median_mm"].get<double>(), evaluate_options.pck_threshold_mm,
                      100.0 * r["pck"].get<double>(), 100.0 * r["coverage"].get<double>());
        }
      }
      if (!result["calibration"].is_null()) {
        const auto& c = result["calibration"];
        std::printf("calibration  v%d %s: centre median %.2f mm, rotation median %.4f deg\n", c["version"].get<int>(),
                    c["method"].get<std::string>().c_str(), c["centre_mm"]["median"].get<double>(),
                    c["rotation_deg"]["median"].get<double>());
      }
      for (const auto& [key, value] : result.items()) summary[key] = value;
      const nlohmann::json resolved = {{"session", evaluate_options.session},
                                       {"sequence", evaluate_options.sequence},
                                       {"pck_mm", evaluate_options.pck_threshold_mm}};
      auto tx = catalog.Begin();
      catalog.AddRun({run_id_t(), "evaluate", catalog.FindSession(evaluate_options.session)->id, "", DumpJson(resolved),
                      DumpJson(result)});
      tx.Commit();
    }
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
