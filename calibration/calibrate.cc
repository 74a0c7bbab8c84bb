#include "calibration/calibrate.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <fstream>
#include <iostream>
#include <map>

#include "core/cli.h"
#include "core/error.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

void CalibrateRunOptions::Check() const {
  if (session.empty() && out.empty())
    ThrowInput("--session (with --catalog) or --out is needed: there is nowhere to put the calibration");
  if (!session.empty()) CheckName(session, "--session");
  if (images.empty() && session.empty()) ThrowInput("--images NAME=DIR per camera, or --session with footage");
  for (const auto& spec : images) {
    const auto eq = spec.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == spec.size())
      ThrowInput("--images '{}': expected NAME=DIR", spec);
    CheckName(spec.substr(0, eq), "--images camera name");
  }
  if (!images.empty() && board.empty()) ThrowInput("--board is required with --images");
  ParseLensModel(model, "--model");
  detect.Check();
  rig.Check();
  if (!out.empty()) ParseCalibrationFormat(format);
  FormatOptions{anipose_unit_m, {}}.Check();
}

nlohmann::json CalibrateRunOptions::ToJson() const {
  return {{"session", session},
          {"images", images},
          {"board", board},
          {"model", model},
          {"detect", detect.ToJson()},
          {"rig", rig.ToJson()},
          {"out", out},
          {"format", format},
          {"anipose_unit_m", anipose_unit_m},
          {"allow_excluded", allow_excluded},
          {"corners_out", corners_out}};
}

void CalibrationExportOptions::Check() const {
  CheckName(session, "--session");
  if (version < 0) ThrowInput("--version: {} must be >= 1 (0: the newest)", version);
  ParseCalibrationFormat(format);
  if (out.empty()) ThrowInput("--out: the file to write is required");
  FormatOptions{anipose_unit_m, {}}.Check();
}

void CalibrationImportOptions::Check() const {
  CheckName(session, "--session");
  ParseCalibrationFormat(format);
  if (file.empty()) ThrowInput("--file: the calibration file to read is required");
  FormatOptions{anipose_unit_m, {}}.Check();
  if (!camera_name.empty()) CheckName(camera_name, "--camera");
  plausibility.Check();
}

nlohmann::json CalibrationImportOptions::ToJson() const {
  return {{"session", session},
          {"format", format},
          {"file", file},
          {"anipose_unit_m", anipose_unit_m},
          {"camera_name", camera_name},
          {"force", force},
          {"min_spread_m", plausibility.min_spread_m},
          {"max_spread_m", plausibility.max_spread_m}};
}

namespace {

CameraParameters ToParameters(const CalibratedCamera& c, camera_id_t id) {
  CameraParameters p;
  p.camera = id;
  p.model = LensModelName(c.model);
  p.intrinsics = c.intrinsics;
  p.distortion = c.distortion;
  p.cam_from_world = c.cam_from_world;
  p.rms_px = c.rms_px;
  return p;
}

// Where a calibration is stored: the session (found or created), the cameras' ids (created for a new session
// or, with `add_cameras`, for any camera the session lacks) and the new calibration version. Runs inside the
// caller's transaction.
struct StoreTarget {
  std::string session;       // name
  std::string source;        // SessionInfo::source of a new session
  std::string backend;       // CameraInfo::backend of a new camera
  bool add_cameras = false;  // true: a camera the existing session lacks is added; false: refused
  std::string where;         // what the cameras came from, for messages
  std::string method;        // CalibrationInfo::method
  std::string options_json;
};
struct StoredCalibration {
  session_id_t session;
  calibration_id_t id;
  int version = 0;
  size_t cameras = 0;
};

StoredCalibration StoreCalibration(Catalog& catalog, const StoreTarget& target,
                                   const std::vector<CalibratedCamera>& cameras, std::optional<double> rms_px) {
  const auto existing = catalog.FindSession(target.session);
  StoredCalibration out;
  if (existing) {
    out.session = existing->id;
  } else {
    SessionInfo s;
    s.name = target.session;
    s.source = target.source;
    s.options_json = target.options_json;
    out.session = catalog.AddSession(s);
  }
  const auto cams = catalog.Cameras(out.session);
  std::vector<CameraParameters> params;
  for (const auto& c : cameras) {
    auto it = std::find_if(cams.begin(), cams.end(), [&](const CameraInfo& x) { return x.name == c.name; });
    camera_id_t id;
    if (it == cams.end()) {
      if (existing && !target.add_cameras)
        ThrowInput("{}: camera '{}' is not a camera of session '{}'", target.where, c.name, target.session);
      CheckName(c.name, target.where + ": camera name");
      CameraInfo info;
      info.session = out.session;
      info.name = c.name;
      info.width = c.width;
      info.height = c.height;
      info.backend = target.backend;
      id = catalog.AddCamera(info);
    } else {
      if (it->width != c.width || it->height != c.height)
        ThrowInput("{}: camera '{}' is {}x{} there, {}x{} in session '{}' of {}", target.where, c.name, c.width,
                   c.height, it->width, it->height, target.session, catalog.path().string());
      id = it->id;
    }
    params.push_back(ToParameters(c, id));
  }
  if (existing) {
    for (const auto& c : cams)
      if (std::none_of(cameras.begin(), cameras.end(), [&](const CalibratedCamera& x) { return x.name == c.name; }))
        spdlog::warn(
            "{}: session camera '{}' is not calibrated there; handrig-triangulate and the handedness check leave it "
            "out",
            target.where, c.name);
  }
  CalibrationInfo info;
  info.session = out.session;
  info.method = target.method;
  info.rms_px = rms_px;
  info.options_json = target.options_json;
  out.id = catalog.AddCalibration(info, params);
  for (const auto& c : catalog.Calibrations(out.session))
    if (c.id == out.id) out.version = c.version;
  out.cameras = params.size();
  return out;
}

// Sources of a session's calibration footage, in camera order; cameras without footage get none.
std::vector<CameraSource> SessionSources(const Catalog& catalog, const SessionInfo& session,
                                         std::vector<std::string>* without_footage) {
  if (session.root_dir.empty())
    ThrowInput("{}: session '{}' has no footage folder (root_dir); use --images", catalog.path().string(),
               session.name);
  const fs::path root(session.root_dir);
  const auto cameras = catalog.Cameras(session.id);
  if (cameras.empty()) ThrowInput("{}: session '{}' has no cameras", catalog.path().string(), session.name);
  std::map<int64_t, std::vector<RecordingInfo>> by_camera;
  for (const auto& r : catalog.Recordings(session.id))
    if (r.kind == "calibration") by_camera[r.camera.value].push_back(r);
  std::vector<CameraSource> sources;
  for (const auto& cam : cameras) {
    auto& recs = by_camera[cam.id.value];
    if (recs.empty()) {
      without_footage->push_back(cam.name);
      continue;
    }
    std::sort(recs.begin(), recs.end(),
              [](const RecordingInfo& a, const RecordingInfo& b) { return a.segment < b.segment; });
    CameraSource s;
    s.camera = cam.name;
    s.width = cam.width;
    s.height = cam.height;
    for (const auto& r : recs) {
      s.videos.push_back(root / r.path);
      s.sidecars.push_back(r.sidecar_path.empty() ? fs::path() : root / r.sidecar_path);
    }
    sources.push_back(s);
  }
  if (sources.empty())
    ThrowInput("{}: session '{}' has no calibration recordings (kind 'calibration')", catalog.path().string(),
               session.name);
  return sources;
}

// The corners as mrcal's corners cache ("filename x y level", every corner of the board per view, "- - -"
// for one not seen), so mrcal-calibrate-cameras can solve from exactly handrig's detections. Footage
// frames have no file: they are named CAMERA/frameNNNNNN (mrcal needs no image with a cache).
void WriteMrcalCorners(const fs::path& path, const BoardSpec& board, const std::vector<CameraSource>& sources,
                       const std::vector<CameraDetections>& detections) {
  std::ofstream out(path);
  if (!out) ThrowInput("{}: --corners-out cannot be written", path.string());
  out << "# filename x y level\n";
  for (size_t c = 0; c < detections.size(); ++c) {
    const CameraDetections& det = detections[c];
    const fs::path dir = c < sources.size() ? sources[c].image_dir : fs::path();
    for (const auto& d : det.detections) {
      const auto it = det.images.find(d.frame);
      const std::string name = !dir.empty() && it != det.images.end()
                                   ? fs::absolute(dir / it->second).lexically_normal().string()
                                   : fmt::format("{}/frame{:06d}", det.camera, d.frame);
      size_t k = 0;
      for (int id = 0; id < board.num_corners(); ++id) {
        if (k < d.ids.size() && d.ids[k] == id) {
          out << fmt::format("{} {:.6f} {:.6f} 0\n", name, d.pixels[k].x(), d.pixels[k].y());
          ++k;
        } else {
          out << name << " - - -\n";
        }
      }
    }
  }
  if (!out) ThrowInput("{}: --corners-out: writing failed", path.string());
}

}  // namespace

nlohmann::json CalibrateAndStore(Catalog* catalog, const CalibrateRunOptions& options) {
  options.Check();
  if (!options.session.empty() && !catalog) ThrowInput("--session needs --catalog");
  std::optional<SessionInfo> session;
  if (catalog && !options.session.empty()) session = catalog->FindSession(options.session);
  if (options.images.empty() && !session)
    ThrowInput("{}: no session '{}'", catalog ? catalog->path().string() : std::string("--catalog"), options.session);

  std::vector<CameraSource> sources;
  std::vector<std::string> without_footage;
  BoardSpec board;
  if (!options.images.empty()) {
    for (const auto& spec : options.images) {
      const auto eq = spec.find('=');
      CameraSource s;
      s.camera = spec.substr(0, eq);
      s.image_dir = spec.substr(eq + 1);
      if (std::any_of(sources.begin(), sources.end(), [&](const CameraSource& x) { return x.camera == s.camera; }))
        ThrowInput("--images: camera '{}' is given twice", s.camera);
      sources.push_back(s);
    }
    if (session) {
      const auto cams = catalog->Cameras(session->id);
      for (const auto& s : sources)
        if (std::none_of(cams.begin(), cams.end(), [&](const CameraInfo& c) { return c.name == s.camera; }))
          ThrowInput("{}: session '{}' has no camera '{}'", catalog->path().string(), session->name, s.camera);
    }
    board = ParseBoardSpec(options.board);
  } else {
    sources = SessionSources(*catalog, *session, &without_footage);
    board = options.board.empty() ? ReadBoardToml(fs::path(session->root_dir) / "calibration" / "board.toml")
                                  : ParseBoardSpec(options.board);
  }
  if (board.type == BoardType::kCharuco && board.squares_y % 2 == 0)
    spdlog::warn(
        "board {}: an even number of rows; OpenCV 4.6 lays such ChArUco boards out differently from other "
        "versions (docs/calibration.md): a board printed elsewhere may not be detected",
        board.ToString());
  spdlog::info("calibrating {} cameras with board {}", sources.size(), board.ToString());

  std::vector<CameraDetections> detections = DetectAll(sources, board, options.detect);
  if (!options.corners_out.empty()) {
    WriteMrcalCorners(options.corners_out, board, sources, detections);
    spdlog::info("wrote the corners to {} (mrcal's corners cache)", options.corners_out);
  }
  for (const auto& name : without_footage) {
    CameraDetections d;
    d.camera = name;
    d.unreadable.push_back("no calibration recording in the catalogue");
    detections.push_back(d);
  }
  RigCalibrationOptions rig_options = options.rig;
  rig_options.intrinsics.model = ParseLensModel(options.model, "--model");
  // A camera left out is a failed run unless the user said it may be: a rig silently one camera short
  // is found out only at triangulation.
  rig_options.strict = options.rig.strict || !options.allow_excluded;
  const RigCalibration rig = CalibrateRig(board, detections, rig_options);
  std::cout << FormatReport(rig);

  nlohmann::json summary = rig.report;
  summary["stage"] = "calibrate";
  if (!options.images.empty() && !detections.empty()) summary["pair_by"] = detections.front().pair_by;
  if (!options.out.empty()) {
    CalibrationFile file{rig.cameras, rig.rms_px};
    WriteCalibrationFile(options.out, ParseCalibrationFormat(options.format), file, {options.anipose_unit_m, {}});
    summary["file"] = options.out;
    spdlog::info("wrote {} ({})", options.out, options.format);
  }
  if (catalog && !options.session.empty()) {
    auto tx = catalog->Begin();
    const StoreTarget target{options.session,
                             "images",
                             "images",
                             true,
                             options.images.empty() ? "session '" + options.session + "' footage" : "--images",
                             "handrig-calibrate",
                             DumpJson(options.ToJson())};
    const StoredCalibration stored = StoreCalibration(*catalog, target, rig.cameras, rig.rms_px);
    const session_id_t sid = stored.session;
    const calibration_id_t cid = stored.id;
    const int version = stored.version;
    summary["calibration_id"] = cid.value;
    summary["calibration_version"] = version;
    summary["session"] = options.session;
    RunInfo run;
    run.stage = "calibrate";
    run.session = sid;
    run.options_json = DumpJson(options.ToJson());
    run.summary_json = DumpJson(summary);
    catalog->AddRun(run);
    tx.Commit();
    spdlog::info("stored calibration version {} of session '{}' ({} cameras, RMS {:.3f} px)", version, options.session,
                 stored.cameras, rig.rms_px);
  }
  return summary;
}

CalibrationFile LoadCalibration(const Catalog& catalog, session_id_t session, calibration_id_t calibration) {
  const auto cams = catalog.Cameras(session);
  CalibrationFile file;
  for (const auto& c : catalog.Calibrations(session))
    if (c.id == calibration) file.error_px = c.rms_px;
  for (const auto& p : catalog.CalibrationCameras(calibration)) {
    const auto it = std::find_if(cams.begin(), cams.end(), [&](const CameraInfo& c) { return c.id == p.camera; });
    HR_CHECK(it != cams.end(), "calibration {} names camera {} outside its session", calibration.value, p.camera.value);
    CalibratedCamera c;
    c.name = it->name;
    c.width = it->width;
    c.height = it->height;
    c.model = ParseLensModel(p.model, catalog.path().string() + ": camera '" + it->name + "'");
    c.intrinsics = p.intrinsics;
    c.distortion = p.distortion;
    c.cam_from_world = p.cam_from_world;
    c.rms_px = p.rms_px;
    file.cameras.push_back(c);
  }
  return file;
}

nlohmann::json ExportCalibration(const Catalog& catalog, const CalibrationExportOptions& options) {
  options.Check();
  const auto session = catalog.FindSession(options.session);
  if (!session) ThrowInput("{}: no session '{}'", catalog.path().string(), options.session);
  std::optional<CalibrationInfo> chosen;
  for (const auto& c : catalog.Calibrations(session->id))
    if (options.version == 0 ? (!chosen || c.version > chosen->version) : c.version == options.version) chosen = c;
  if (!chosen)
    ThrowInput("{}: session '{}' has no calibration{}", catalog.path().string(), options.session,
               options.version ? fmt::format(" version {}", options.version) : std::string());
  const CalibrationFile file = LoadCalibration(catalog, session->id, chosen->id);
  WriteCalibrationFile(options.out, ParseCalibrationFormat(options.format), file, {options.anipose_unit_m, {}});
  spdlog::info("wrote calibration version {} of session '{}' ({} cameras) to {} ({})", chosen->version, options.session,
               file.cameras.size(), options.out, options.format);
  return {{"stage", "calibrate export"},    {"session", options.session}, {"version", chosen->version},
          {"cameras", file.cameras.size()}, {"file", options.out},        {"format", options.format}};
}

nlohmann::json ImportCalibration(Catalog& catalog, const CalibrationImportOptions& options) {
  options.Check();
  FormatOptions fo{options.anipose_unit_m, options.camera_name};
  const CalibrationFormat format = ParseCalibrationFormat(options.format);
  const CalibrationFile file = ReadCalibrationFile(options.file, format, fo);
  // A rig of implausible size is refused before anything is stored: a unit mix-up gives joints 1000x off with
  // reprojection errors that look healthy.
  const std::string unit_hint =
      format == CalibrationFormat::kAnipose
          ? fmt::format("--anipose-unit-m {} (metres per file unit; 0.001 = mm, 1 = m)", options.anipose_unit_m)
          : fmt::format("the {} format's unit, metres", CalibrationFormatName(format));
  const RigPlausibility plausible = CheckRigPlausibility(file, options.plausibility, unit_hint);
  if (!plausible.problems.empty()) {
    const std::string list = fmt::format("{}", fmt::join(plausible.problems, "; "));
    if (!options.force)
      ThrowInput("{}: implausible rig, nothing imported: {} (--force imports it anyway)", options.file, list);
    spdlog::warn("{}: implausible rig, imported because of --force: {}", options.file, list);
  }
  auto tx = catalog.Begin();
  const StoreTarget target{options.session,        "import", "", false, options.file, "import:" + options.format,
                           DumpJson(options.ToJson())};
  const StoredCalibration stored = StoreCalibration(catalog, target, file.cameras, file.error_px);
  const session_id_t sid = stored.session;
  const calibration_id_t cid = stored.id;
  const int version = stored.version;
  nlohmann::json summary = {{"stage", "calibrate import"},
                            {"session", options.session},
                            {"file", options.file},
                            {"format", options.format},
                            {"cameras", stored.cameras},
                            {"calibration_id", cid.value},
                            {"calibration_version", version},
                            {"camera_spread_m", plausible.spread_m},
                            {"plausibility_problems", plausible.problems}};
  RunInfo run;
  run.stage = "calibrate import";
  run.session = sid;
  run.options_json = DumpJson(options.ToJson());
  run.summary_json = DumpJson(summary);
  catalog.AddRun(run);
  tx.Commit();
  spdlog::info("imported {} cameras from {} as calibration version {} of session '{}'", stored.cameras, options.file,
               version, options.session);
  return summary;
}

int RunCalibrate(int argc, char** argv) {
  CLI::App app{
      "handrig-calibrate: intrinsics and extrinsics of the rig from board footage or images; calibration "
      "files in and out (docs/calibration.md)"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);
  app.require_subcommand(1, 1);

  CalibrateRunOptions ro;
  auto* run = app.add_subcommand("run", "Calibrate from a session's calibration footage or from image folders");
  run->add_option("--session", ro.session, "Session in the catalogue (created for --images when missing)");
  run->add_option("--images", ro.images, "NAME=DIR: a camera's folder of board images (repeat per camera)");
  run->add_option("--board", ro.board,
                  "checkerboard:COLSxROWS:SQUARE_M or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] (squares; "
                  "default: the session's calibration/board.toml)");
  run->add_option("--model", ro.model, "Lens model: opencv5 (pinhole + k1 k2 p1 p2 k3), opencv8 (rational), fisheye4")
      ->capture_default_str();
  run->add_option("--world", ro.rig.world, "World frame: camera:NAME or board:FRAME (floor = board plane, z up)");
  run->add_option("--reference-camera", ro.rig.extrinsics.reference_camera, "Camera held fixed in the solve");
  run->add_flag("--allow-excluded", ro.allow_excluded,
                "Calibrate the other cameras when one cannot be (it is named in the log and the summary); without "
                "it, such a run fails");
  run->add_flag("--strict", ro.rig.strict, "A camera that has to be excluded is an error (the default now)");
  run->add_option("--pair-by", ro.detect.pair_by,
                  "Image folders: which images show the same moment: name (same file name), number (same number "
                  "in the name: left01/right01), order (k-th image of each folder), auto (name, else number)")
      ->capture_default_str();
  run->add_option("--min-detections", ro.rig.min_detections, "Fewer board detections exclude a camera")
      ->capture_default_str();
  run->add_option("--min-shared-frames", ro.rig.extrinsics.min_shared_frames,
                  "Frames two cameras must share to be linked")
      ->capture_default_str();
  run->add_option("--max-rms", ro.rig.max_rms_px, "A final RMS above this (px) fails the run")->capture_default_str();
  run->add_option("--max-view-rms", ro.rig.intrinsics.max_view_rms_px,
                  "Views above max(this, 3 x median) RMS are rejected")
      ->capture_default_str();
  run->add_option("--max-views", ro.rig.intrinsics.max_views, "Views per camera for the intrinsics")
      ->capture_default_str();
  run->add_option("--min-corners", ro.detect.min_corners, "Detections with fewer corners are dropped")
      ->capture_default_str();
  run->add_option("--min-sharpness", ro.detect.min_sharpness, "Detections blurrier than this are dropped (0: keep)")
      ->capture_default_str();
  run->add_option("--corner-refine", ro.detect.corner_refine,
                  "Checkerboard corners: sb (findChessboardCornersSB's accuracy refinement) or subpix (then "
                  "cornerSubPix in a window of a quarter square)")
      ->capture_default_str();
  run->add_option("--frame-step", ro.detect.frame_step, "Use every n-th video frame")->capture_default_str();
  run->add_option("--max-frames", ro.detect.max_frames, "Frames per camera (0: all)")->capture_default_str();
  bool fix_intrinsics = false, fix_distortion = false;
  run->add_flag("--fix-intrinsics", fix_intrinsics, "Bundle adjustment keeps the per-camera intrinsics");
  run->add_flag("--fix-distortion", fix_distortion, "Bundle adjustment keeps the distortion");
  bool no_board_warp = false;
  run->add_flag("--no-board-warp", no_board_warp,
                "Bundle adjustment takes the board as flat (default: a two-parameter bow, as mrcal)");
  run->add_option("--loss", ro.rig.bundle.loss, "huber, soft_l1, cauchy or none")->capture_default_str();
  run->add_option("--loss-scale", ro.rig.bundle.loss_scale_px, "Robust loss scale (px)")->capture_default_str();
  run->add_option("--outlier-rounds", ro.rig.bundle.outlier_rounds, "Solve / drop outliers rounds")
      ->capture_default_str();
  run->add_option("--solver", ro.rig.bundle.solver, "sparse_schur, iterative_schur or dense_schur")
      ->capture_default_str();
  run->add_option("--max-iterations", ro.rig.bundle.max_iterations, "Ceres iterations per round")
      ->capture_default_str();
  run->add_option("--threads", ro.rig.bundle.threads, "Ceres threads (0: all cores)")->capture_default_str();
  run->add_option("--out", ro.out, "Also write the calibration to this file");
  run->add_option("--corners-out", ro.corners_out,
                  "Also write the detected corners as mrcal's corners cache (mrcal-calibrate-cameras --corners-cache)");
  run->add_option("--format", ro.format, "Format of --out: anipose, pose2sim or opencv")->capture_default_str();
  run->add_option("--anipose-unit-m", ro.anipose_unit_m, "anipose translation unit in metres (0.001 = mm)")
      ->capture_default_str();

  CalibrationExportOptions eo;
  auto* exp = app.add_subcommand("export", "Write a stored calibration as an anipose, Pose2Sim or OpenCV file");
  exp->add_option("--session", eo.session, "Session")->required();
  exp->add_option("--version", eo.version, "Calibration version (default: the newest)");
  exp->add_option("--format", eo.format, "anipose, pose2sim or opencv")->capture_default_str();
  exp->add_option("--out", eo.out, "File to write")->required();
  exp->add_option("--anipose-unit-m", eo.anipose_unit_m, "anipose translation unit in metres")->capture_default_str();

  CalibrationImportOptions io;
  auto* imp = app.add_subcommand("import", "Store an anipose, Pose2Sim or OpenCV calibration file for a session");
  imp->add_option("--session", io.session, "Session (created with the file's cameras when missing)")->required();
  imp->add_option("--format", io.format, "anipose, pose2sim or opencv")->capture_default_str();
  imp->add_option("--file", io.file, "File to read")->required();
  imp->add_option("--anipose-unit-m", io.anipose_unit_m, "anipose translation unit in metres")->capture_default_str();
  imp->add_option("--camera", io.camera_name, "Single-camera OpenCV file: the camera's name");
  imp->add_flag("--force", io.force,
                "Import a rig whose size is implausible (camera centres within 2 cm or over 100 m apart, focal "
                "length outside 0.05-50 image widths)");

  return RunStage(app, argc, argv, common, [&]() -> int {
    nlohmann::json summary;
    if (*run) {
      ro.rig.bundle.refine_intrinsics = !fix_intrinsics;
      ro.rig.bundle.refine_distortion = !fix_distortion;
      ro.rig.bundle.board_warp = !no_board_warp;
      std::unique_ptr<Catalog> catalog;
      if (!common.catalog.empty())
        catalog = std::make_unique<Catalog>(common.catalog, OpenMode::kCreate);
      else if (!ro.session.empty())
        ThrowInput("--session needs --catalog");
      summary = CalibrateAndStore(catalog.get(), ro);
    } else if (*exp) {
      if (common.catalog.empty()) ThrowInput("--catalog is required");
      const Catalog catalog(common.catalog, OpenMode::kReadOnly);
      summary = ExportCalibration(catalog, eo);
    } else {
      if (common.catalog.empty()) ThrowInput("--catalog is required");
      Catalog catalog(common.catalog, OpenMode::kCreate);
      summary = ImportCalibration(catalog, io);
    }
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
