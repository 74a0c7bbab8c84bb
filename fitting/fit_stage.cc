#include "fitting/fit_stage.h"

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>

#include "core/catalog_fits.h"
#include "core/catalog_runs.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/hand_model_standin.h"
#include "core/log.h"
#include "core/paths.h"
#include "core/safe_text.h"
#include "core/progress.h"

namespace handrig {

namespace {

std::vector<uint8_t> ModelBytes(const HandModel& model) {
  static std::atomic<int> counter{0};
  const auto tmp = std::filesystem::temp_directory_path() /
                   fmt::format("handrig-model-{}-{}.npz", static_cast<long>(getpid()), counter++);
  SaveHandModel(model, tmp);
  std::ifstream in(tmp, std::ios::binary);
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::error_code ec;
  std::filesystem::remove(tmp, ec);
  return bytes;
}

HandMesh MirrorMesh(const HandMesh& mesh) {
  HandMesh m = mesh;
  m.hand = mesh.hand == Hand::kLeft ? Hand::kRight : Hand::kLeft;
  m.name = mesh.name + "-mirrored";
  const int B = mesh.num_betas;
  for (int v = 0; v < mesh.num_vertices; ++v) {
    m.v_template[v * 3] = -m.v_template[v * 3];
    for (int b = 0; b < B; ++b) m.shapedirs[(static_cast<size_t>(v) * 3) * B + b] *= -1.0;
  }
  for (size_t f = 0; f + 2 < m.faces.size(); f += 3) std::swap(m.faces[f + 1], m.faces[f + 2]);
  m.Finalize(m.name);
  return m;
}

// Names must satisfy CheckName; a mirrored model whose name does not say its hand gets a suffix.
std::string MirroredName(const HandModel& source, const HandModel& mirrored) {
  if (mirrored.name != source.name) return mirrored.name;
  return source.name + "-mirrored-" + std::string(HandName(mirrored.hand));
}

struct Stats {
  int present = 0, converged = 0, failed = 0, too_few = 0;
  int filled = 0;  // temporal fit: of the converged, the frames placed by their neighbours
  int64_t iterations = 0;
  std::vector<double> residuals_mm;  // per observed joint of converged fits
  double seconds = 0;
  nlohmann::json ToJson() const {
    std::vector<double> r = residuals_mm;
    std::sort(r.begin(), r.end());
    auto q = [&](double p) -> nlohmann::json {
      if (r.empty()) return nullptr;
      return r[std::min(r.size() - 1, static_cast<size_t>(p * (r.size() - 1) + 0.5))];
    };
    double mean = 0;
    for (double x : r) mean += x;
    const int attempted = converged + failed;
    return {{"frames_present", present},
            {"converged", converged},
            {"failed", failed},
            {"too_few_joints", too_few},
            {"filled", filled},
            {"mpjpe_mm", r.empty() ? nlohmann::json(nullptr) : nlohmann::json(mean / r.size())},
            {"median_mm", q(0.5)},
            {"p95_mm", q(0.95)},
            {"mean_iterations", attempted ? nlohmann::json(static_cast<double>(iterations) / attempted) : nlohmann::json(nullptr)},
            {"ms_per_hand_frame", attempted ? nlohmann::json(seconds * 1000.0 / attempted) : nlohmann::json(nullptr)}};
  }
  void Add(const Stats& o) {
    present += o.present;
    converged += o.converged;
    failed += o.failed;
    too_few += o.too_few;
    filled += o.filled;
    iterations += o.iterations;
    residuals_mm.insert(residuals_mm.end(), o.residuals_mm.begin(), o.residuals_mm.end());
    seconds += o.seconds;
  }
};

std::string Cell(const nlohmann::json& v, const char* fmt_spec = "{:.2f}") {
  if (v.is_null()) return "-";
  return fmt::format(fmt::runtime(fmt_spec), v.get<double>());
}

}  // namespace

void FitStageOptions::Check() const {
  if (session.empty()) ThrowInput("--session: required");
  CheckName(session, "--session");
  if (!sequence.empty()) CheckName(sequence, "--sequence");
  if (reference != "compressed" && reference != "mesh") ThrowInput("--reference: '{}' is not compressed or mesh", reference);
  if (!model.empty()) ExpectFile(model, "--model");
  if (!left_model.empty()) ExpectFile(left_model, "--left-model");
  if (!mesh.empty()) ExpectFile(mesh, "--mesh");
  if (reference == "compressed" && !mesh.empty()) ThrowInput("--mesh: only used with --reference mesh");
  if (reference == "mesh" && (!model.empty() || !left_model.empty())) {
    ThrowInput("--reference mesh: give the full model with --mesh, not --model/--left-model");
  }
  fit.Check();
  temporal.Check(fit);
}

nlohmann::json FitStageOptions::ToJson() const {
  return {{"session", session}, {"sequence", sequence}, {"model", model}, {"left_model", left_model},
          {"reference", reference}, {"mesh", mesh}, {"fit", fit.ToJson()}, {"temporal", temporal.ToJson()}};
}

FitModels LoadFitModels(const FitStageOptions& options) {
  FitModels out;
  const int L = static_cast<int>(Hand::kLeft), R = static_cast<int>(Hand::kRight);
  if (options.reference == "mesh") {
    std::array<HandMesh, 2> meshes;
    if (options.mesh.empty()) {
      meshes[L] = MakeStandinMesh(Hand::kLeft);
      meshes[R] = MakeStandinMesh(Hand::kRight);
      out.paths[L] = "builtin:" + meshes[L].name;
      out.paths[R] = "builtin:" + meshes[R].name;
    } else {
      HandMesh m = ReadManoNpz(options.mesh);
      const int h = static_cast<int>(m.hand);
      meshes[1 - h] = MirrorMesh(m);
      meshes[h] = std::move(m);
      out.paths[h] = options.mesh;
      out.paths[1 - h] = options.mesh + " (mirrored)";
    }
    for (int h = 0; h < 2; ++h) {
      out.compressed[h] = CompressHandMesh(meshes[h]);
      out.evaluators[h] = std::make_unique<MeshEvaluator>(std::move(meshes[h]));
    }
    return out;
  }
  if (options.model.empty()) {
    out.compressed[L] = MakeStandinModel(Hand::kLeft);
    out.compressed[R] = MakeStandinModel(Hand::kRight);
    out.paths[L] = "builtin:" + out.compressed[L].name;
    out.paths[R] = "builtin:" + out.compressed[R].name;
  } else {
    HandModel m = LoadHandModel(options.model);
    const int h = static_cast<int>(m.hand);
    HandModel other = MirrorHandModel(m);
    other.name = MirroredName(m, other);
    out.paths[h] = options.model;
    out.paths[1 - h] = options.model + " (mirrored)";
    out.compressed[1 - h] = std::move(other);
    out.compressed[h] = std::move(m);
  }
  if (!options.left_model.empty()) {
    HandModel m = LoadHandModel(options.left_model);
    if (m.hand != Hand::kLeft) ThrowInput("{}: --left-model: the file holds a right-hand model", options.left_model);
    out.compressed[L] = std::move(m);
    out.paths[L] = options.left_model;
  }
  for (int h = 0; h < 2; ++h) out.evaluators[h] = std::make_unique<CompressedEvaluator>(out.compressed[h]);
  return out;
}

nlohmann::json FitSession(Catalog& catalog, const FitStageOptions& options) {
  options.Check();
  const auto session = catalog.FindSession(options.session);
  if (!session) ThrowInput("{}: no session named '{}'", catalog.path().string(), options.session);
  std::vector<SequenceInfo> sequences;
  for (const auto& s : catalog.Sequences(session->id)) {
    if (options.sequence.empty() || s.name == options.sequence) sequences.push_back(s);
  }
  if (sequences.empty()) {
    ThrowInput("{}: session '{}' has no sequence{}", catalog.path().string(), options.session,
               options.sequence.empty() ? "" : " named '" + options.sequence + "'");
  }
  // 3D joints of a triangulation that did not complete are a mix of two runs: not fitted (core/catalog_runs.h).
  RefuseUnfinishedRuns(catalog, sequences, "handrig-fit", {"triangulate"});
  const FitModels models = LoadFitModels(options);

  // Observations of every sequence and hand.
  struct Chain {
    size_t sequence;
    Hand hand;
    std::vector<frame_id_t> frames;
    std::vector<HandObservation> observations;
    SequenceFit fit;
    Stats stats;
  };
  std::vector<Chain> chains;
  int64_t total_present = 0;
  bool any_rows = false;
  for (size_t s = 0; s < sequences.size(); ++s) {
    const auto frames = catalog.Frames(sequences[s].id);
    std::map<int64_t, Keypoints3dRow> rows;
    for (auto& r : catalog.Keypoints3dOfSequence(sequences[s].id)) rows.emplace(r.frame.value, std::move(r));
    any_rows |= !rows.empty();
    for (Hand hand : {Hand::kLeft, Hand::kRight}) {
      Chain c;
      c.sequence = s;
      c.hand = hand;
      for (const auto& f : frames) {
        c.frames.push_back(f.id);
        const auto it = rows.find(f.id.value);
        if (it == rows.end()) {
          c.observations.emplace_back();
          continue;
        }
        const int first = FrameIndex(hand, Joint::kWrist);
        c.observations.push_back(
            ObservationFromKeypoints(it->second.joints.data() + first * 5, it->second.flags.data() + first, options.fit));
        total_present += c.observations.back().usable() > 0;
      }
      chains.push_back(std::move(c));
    }
  }
  // Nothing to fit is the user's mistake (a forgotten triangulation), not a run of zero hand-frames.
  if (!any_rows) {
    ThrowInput("{}: {} of session '{}' {} no 3D joints: triangulate first (handrig-triangulate)",
               catalog.path().string(),
               sequences.size() == 1 ? "sequence '" + sequences[0].name + "'" : "the sequences", options.session,
               sequences.size() == 1 ? "has" : "have");
  }

  const auto start = std::chrono::steady_clock::now();
  {
    Progress progress("fitting", total_present, "hand-frames");
    FitOptions inner = options.fit;
    inner.threads = 0;  // the chains share the arena below
    tbb::task_arena arena(options.fit.threads > 0 ? options.fit.threads : tbb::task_arena::automatic);
    arena.execute([&] {
      tbb::parallel_for(size_t{0}, chains.size(), [&](size_t i) {
        Chain& c = chains[i];
        const HandEvaluator& evaluator = *models.evaluators[static_cast<int>(c.hand)];
        if (options.temporal.enabled()) {
          TemporalFitOptions temporal = options.temporal;
          temporal.threads = 0;
          TemporalSequenceFit t = FitSequenceTemporal(evaluator, c.observations, inner, temporal);
          c.fit.shape = std::move(t.shape);
          c.fit.frames = std::move(t.frames);
          c.fit.seconds = t.seconds;
        } else {
          c.fit = FitSequence(evaluator, c.observations, inner);
        }
        int64_t present = 0;
        for (size_t f = 0; f < c.observations.size(); ++f) {
          const HandFrameFit& r = c.fit.frames[f];
          const int usable = c.observations[f].usable();
          if (usable == 0 && !r.filled) continue;
          ++present;
          ++c.stats.present;
          if (!r.attempted) {
            ++c.stats.too_few;
            continue;
          }
          c.stats.iterations += r.iterations;
          if (r.converged) {
            ++c.stats.converged;
            c.stats.filled += r.filled ? 1 : 0;
            for (double m : r.residual_m) {
              if (std::isfinite(m)) c.stats.residuals_mm.push_back(m * 1000.0);
            }
          } else {
            ++c.stats.failed;
          }
        }
        c.stats.seconds = c.fit.seconds;
        progress.Add(present);
      });
    });
    progress.Finish();
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  // Store, after everything was read and validated (a refused input leaves the catalogue as it was): the
  // models and, per sequence, the old fits out and the new ones in, all in one transaction.
  auto tx = catalog.Begin();
  std::array<model_id_t, 2> model_ids;
  for (int h = 0; h < 2; ++h) {
    const HandModel& m = models.compressed[h];
    ModelInfo info;
    info.name = m.name;
    info.kind = "hand_model";
    info.path = models.paths[h];
    info.data = ModelBytes(m);
    info.options_json = DumpJson({{"hand", HandName(m.hand)}, {"num_betas", m.num_betas}, {"num_pca", m.num_pca},
                                  {"format", "handrig compressed hand model v1 (docs/hand-model.md)"}});
    model_ids[h] = catalog.AddModel(info);
  }
  int64_t rows_written = 0;
  for (size_t s = 0; s < sequences.size(); ++s) {
    std::vector<HandFitRow> rows;
    for (const Chain& c : chains) {
      if (c.sequence != s) continue;
      for (size_t f = 0; f < c.frames.size(); ++f) {
        const HandFrameFit& r = c.fit.frames[f];
        // Frames without enough joints to fit (or without a start) get no row: there is no fit to store. A
        // frame the temporal fit filled is stored, its summary saying so ("temporal filled: ..."); without an
        // observed joint its residual_mm (NOT NULL in the schema) is stored as 0.
        if (!r.attempted || (!std::isfinite(r.residual_mm) && !r.filled)) continue;
        HandFitRow row;
        row.frame = c.frames[f];
        row.hand = c.hand;
        row.model = model_ids[static_cast<int>(c.hand)];
        row.params.betas.assign(c.fit.shape.betas.begin(), c.fit.shape.betas.end());
        for (int a = 0; a < 3; ++a) {
          row.params.global_orient[a] = static_cast<float>(r.pose[a]);
          row.params.translation[a] = static_cast<float>(r.pose[3 + kHandPoseDims + a]);
        }
        for (int d = 0; d < kHandPoseDims; ++d) row.params.hand_pose[d] = static_cast<float>(r.pose[3 + d]);
        for (int i = 0; i < kJointsPerHand * 3; ++i) row.joints[i] = static_cast<float>(r.joints[i]);
        for (int j = 0; j < kJointsPerHand; ++j) row.joint_residuals[j] = static_cast<float>(r.residual_m[j]);
        row.residual_mm = std::isfinite(r.residual_mm) ? r.residual_mm : 0.0;
        row.iterations = r.iterations;
        row.converged = r.converged;
        row.summary = r.summary;
        rows.push_back(std::move(row));
      }
    }
    DeleteHandFitsOfSequence(catalog, sequences[s].id);
    catalog.PutHandFits(rows);
    rows_written += static_cast<int64_t>(rows.size());
  }
  tx.Commit();

  // Summary and report.
  nlohmann::json summary;
  summary["session"] = options.session;
  summary["reference"] = options.reference;
  summary["models"] = {{"left", models.compressed[0].name}, {"right", models.compressed[1].name}};
  Stats total;
  nlohmann::json seq_json = nlohmann::json::array();
  const bool temporal = options.temporal.enabled();
  summary["temporal_window"] = options.temporal.window;
  fmt::print("handrig-fit: session {}, {} fitter, {}, models {} / {}, {:.2f} s\n", options.session, options.reference,
             temporal ? fmt::format("temporal fit in windows of {} frames", options.temporal.window) : "per-frame fit",
             models.compressed[0].name, models.compressed[1].name, seconds);
  fmt::print("{:<24} {:<5} {:>7} {:>9} {:>6} {:>6} {:>7} {:>9} {:>9} {:>9} {:>6} {:>8} {:>9}\n", "sequence", "hand",
             "frames", "converged", "filled", "failed", "too few", "mpjpe mm", "median", "p95", "iters", "ms/frame",
             "bones mm");
  for (size_t s = 0; s < sequences.size(); ++s) {
    nlohmann::json hands;
    for (const Chain& c : chains) {
      if (c.sequence != s) continue;
      nlohmann::json j = c.stats.ToJson();
      j["betas"] = c.fit.shape.betas;
      j["shape_method"] = c.fit.shape.method;
      j["bones_used"] = c.fit.shape.bones_used;
      j["bone_rms_mm"] = c.fit.shape.bone_rms_mm;
      hands[std::string(HandName(c.hand))] = j;
      total.Add(c.stats);
      fmt::print("{:<24} {:<5} {:>7} {:>9} {:>6} {:>6} {:>7} {:>9} {:>9} {:>9} {:>6} {:>8} {:>9}\n", sequences[s].name,
                 HandName(c.hand), c.stats.present, c.stats.converged, c.stats.filled, c.stats.failed, c.stats.too_few,
                 Cell(j["mpjpe_mm"]), Cell(j["median_mm"]), Cell(j["p95_mm"]), Cell(j["mean_iterations"], "{:.1f}"),
                 Cell(j["ms_per_hand_frame"], "{:.3f}"),
                 c.fit.shape.bones_used > 0 ? fmt::format("{:.2f}", c.fit.shape.bone_rms_mm) : std::string("-"));
    }
    seq_json.push_back({{"name", sequences[s].name}, {"hands", hands}});
  }
  nlohmann::json totals = total.ToJson();
  totals["rows_written"] = rows_written;
  totals["seconds"] = seconds;
  fmt::print("{:<24} {:<5} {:>7} {:>9} {:>6} {:>6} {:>7} {:>9} {:>9} {:>9} {:>6} {:>8}\n", "total", "", total.present,
             total.converged, total.filled, total.failed, total.too_few, Cell(totals["mpjpe_mm"]), Cell(totals["median_mm"]),
             Cell(totals["p95_mm"]), Cell(totals["mean_iterations"], "{:.1f}"), Cell(totals["ms_per_hand_frame"], "{:.3f}"));
  fmt::print("mpjpe: fitted vs triangulated joints of converged fits; ms/frame: {} per fitted hand-frame "
             "(one core); failed fits are stored with converged = 0{}\n",
             temporal ? "per-frame start and temporal windows" : "solver time",
             temporal ? "; filled: converged frames placed by their neighbours (too few or rejected joints), stored "
                        "with converged = 1 and a summary starting \"temporal filled\""
                      : "");
  summary["sequences"] = seq_json;
  summary["totals"] = totals;
  catalog.AddRun({run_id_t(), "fit", session->id, "", DumpJson(options.ToJson()), DumpJson(summary)});
  return summary;
}

int RunFit(int argc, char** argv) {
  CLI::App app{"handrig-fit: fit the hand model to a session's triangulated joints; model tools"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);
  FitStageOptions options;
  FitOptions& f = options.fit;
  app.add_option("--session", options.session, "Session to fit (every sequence)");
  app.add_option("--sequence", options.sequence, "Fit only this sequence of the session");
  app.add_option("--model", options.model, "Compressed hand model (.npz) of one hand, mirrored for the other "
                                           "(default: the built-in stand-in)");
  app.add_option("--left-model", options.left_model, "The left hand's own compressed model");
  app.add_option("--reference", options.reference, "compressed | mesh (the full-mesh reference fitter)")->capture_default_str();
  app.add_option("--mesh", options.mesh, "Full mesh (.npz, MANO keys) for --reference mesh (default: the stand-in)");
  app.add_option("--lambda", f.pose_prior, "Pose prior weight λ on |θl|² (mm² per rad²)")->capture_default_str();
  app.add_option("--temporal", f.temporal, "Weight of |θl − θl_prev|² (mm² per rad²), 0 = off")->capture_default_str();
  app.add_option("--loss", f.loss, "Robust loss: cauchy | huber | none")->capture_default_str();
  app.add_option("--loss-scale-mm", f.loss_scale_mm, "Robust loss scale (mm)")->capture_default_str();
  app.add_option("--shape", f.shape, "bones | refine | zero")->capture_default_str();
  app.add_option("--shape-prior", f.shape_prior, "Shape prior weight on |β|² (mm²)")->capture_default_str();
  app.add_option("--pca", f.pca, "Fit k pose PCA coefficients instead of 45 values (model must have them)")->capture_default_str();
  app.add_option("--solver", f.solver, "lm (handrig's LM, default) | ceres (ceres::Solve, the reference) | tiny (ceres::TinySolver)")->capture_default_str();
  app.add_option("--max-iterations", f.max_iterations, "Solver iterations per start")->capture_default_str();
  app.add_option("--max-residual-mm", f.max_residual_mm, "Mean joint residual above which a fit failed")->capture_default_str();
  app.add_option("--min-joints", f.min_joints, "Usable joints needed to fit a hand")->capture_default_str();
  app.add_option("--filled-weight", f.filled_weight, "Weight of interpolated joints")->capture_default_str();
  app.add_option("--review-weight", f.review_weight, "Weight factor of joints flagged for review")->capture_default_str();
  app.add_option("--error-scale-px", f.error_scale_px, "Reprojection error (px) that halves a joint's weight")->capture_default_str();
  app.add_option("--min-views", f.min_views, "Views a measured joint needs")->capture_default_str();
  app.add_option("--chunk-frames", f.chunk_frames, "Frames per parallel chunk")->capture_default_str();
  app.add_option("--threads", f.threads, "Worker threads (0 = all cores)")->capture_default_str();
  TemporalFitOptions& t = options.temporal;
  app.add_option("--temporal-window", t.window,
                 "Temporal fit over windows of N frames (smoothness prior, one shape, gaps filled); 0 = the "
                 "per-frame fit")->capture_default_str();
  app.add_option("--max-fill-frames", t.max_fill_frames,
                 "Temporal fit: longest run of frames with too few joints filled from its neighbours")->capture_default_str();
  app.add_option("--smooth-velocity", t.velocity, "Temporal fit: weight of |Δθ|² (mm² per rad²)")->capture_default_str();
  app.add_option("--smooth-acceleration", t.acceleration, "Temporal fit: weight of |Δ²θ|² (mm² per rad²)")->capture_default_str();
  app.add_option("--smooth-wrist-velocity", t.wrist_velocity, "Temporal fit: weight of |Δt|² (translation in mm)")->capture_default_str();
  app.add_option("--smooth-wrist-acceleration", t.wrist_acceleration, "Temporal fit: weight of |Δ²t|² (translation in mm)")->capture_default_str();
  app.add_option("--pin-weight", t.pin_weight, "Temporal fit: weight factor of annotated (pinned) joints, not robustified")->capture_default_str();
  app.add_option("--temporal-max-iterations", t.max_iterations, "Temporal fit: solver iterations per window")->capture_default_str();

  auto* standin = app.add_subcommand("make-standin", "Write the stand-in model files (compressed and full mesh, both hands)");
  std::string standin_out;
  standin->add_option("--out", standin_out, "Output folder")->required();

  auto* convert = app.add_subcommand("convert-mano", "Compress a MANO .npz into a handrig hand model file");
  std::string npz, out;
  ManoReadOptions mano;
  convert->add_option("--npz", npz, "MANO model as .npz (formats.md keys)")->required();
  convert->add_option("--out", out, "Compressed model to write (.npz)")->required();
  convert->add_option("--hand", mano.hand, "auto | left | right")->capture_default_str();
  convert->add_option("--left-fix", mano.left_fix, "auto | yes | no: the left model's shapedirs fix")->capture_default_str();
  convert->add_option("--right-npz", mano.right_reference, "The right MANO .npz, to decide the left fix by comparison");
  convert->add_option("--tips", mano.tips, "auto | manopth | smplx | five vertex ids")->capture_default_str();

  return RunStage(app, argc, argv, common, [&]() -> int {
    if (standin->parsed()) {
      ExpectWritableOutputDirectory(standin_out, "--out");
      WriteStandinFiles(standin_out);
      fmt::print("wrote the stand-in models to {}\n", standin_out);
      WriteSummaryJson(common.summary_json, {{"out", standin_out}});
      return 0;
    }
    if (convert->parsed()) {
      ExpectFile(npz, "--npz");
      if (!mano.right_reference.empty()) ExpectFile(mano.right_reference, "--right-npz");
      ExpectOutputFile(out, "--out");
      ManoReadReport report;
      const HandMesh mesh = ReadManoNpz(npz, mano, &report);
      HandModel model = CompressHandMesh(mesh);
      model.name = std::filesystem::path(out).stem().string();
      SaveHandModel(model, out);
      fmt::print("{}: {} hand ({}), {} vertices, {} shape parameters, {} pose PCA components, fingertips {}\n", npz,
                 HandName(report.hand), report.hand_source, mesh.num_vertices, mesh.num_betas, mesh.num_pca,
                 fmt::join(mesh.tip_vertex_ids, ","));
      if (report.hand == Hand::kLeft) {
        fmt::print("left shapedirs fix: {} ({})\n", report.left_fix_applied ? "applied" : "not applied",
                   report.left_fix_reason.empty() ? "--left-fix no" : report.left_fix_reason);
      }
      fmt::print("wrote {}\n", out);
      WriteSummaryJson(common.summary_json, {{"npz", npz},
                                             {"out", out},
                                             {"hand", HandName(report.hand)},
                                             {"hand_source", report.hand_source},
                                             {"left_fix_applied", report.left_fix_applied},
                                             {"left_fix_reason", report.left_fix_reason},
                                             {"num_vertices", mesh.num_vertices},
                                             {"num_betas", mesh.num_betas},
                                             {"num_pca", mesh.num_pca},
                                             {"tip_vertex_ids", mesh.tip_vertex_ids}});
      return 0;
    }
    if (common.catalog.empty()) ThrowInput("--catalog: required to fit a session");
    Catalog catalog(common.catalog, OpenMode::kReadWrite);
    const nlohmann::json summary = FitSession(catalog, options);
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
