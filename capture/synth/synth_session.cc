#include "capture/synth/synth_session.h"

#include <spdlog/spdlog.h>
#include <tbb/parallel_for.h>

#include <chrono>
#include <cmath>
#include <fstream>

#include "capture/ground_truth_io.h"
#include "capture/register_session.h"
#include "capture/session_layout.h"
#include "capture/synth/synth_corpus.h"
#include "capture/video_io.h"
#include "core/catalog.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/hand_model_standin.h"
#include "core/npy.h"
#include "core/paths.h"
#include "core/progress.h"

namespace handrig {

namespace fs = std::filesystem;

void SynthOptions::Check() const {
  if (out_dir.empty()) ThrowInput("--out: a session folder is required");
  CheckName(session, "--session");
  if (cameras < 1 || cameras > 64) ThrowInput("--cameras: {} is outside 1..64 (the catalogue's inlier masks hold 64)", cameras);
  if (frames < 2 || frames > 100000) ThrowInput("--frames: {} is outside 2..100000", frames);
  ParseCategory(category);
  if (width < 32 || height < 32 || width > 7680 || height > 4320)
    ThrowInput("--resolution: {}x{} is outside 32x32..7680x4320", width, height);
  if (!(fps > 0 && fps <= 1000)) ThrowInput("--fps: {} must be in (0, 1000]", fps);
  if (codec != "ffv1" && codec != "mjpeg" && codec != "raw") ThrowInput("--codec: '{}' is not ffv1, mjpeg or raw", codec);
  if (!(distortion_scale >= 0 && distortion_scale <= 3)) ThrowInput("--distortion: {} must be in [0, 3]", distortion_scale);
  if (calibration_frames < 0 || calibration_frames > 10000)
    ThrowInput("--calibration-frames: {} is outside 0..10000", calibration_frames);
  detector.Check();
  board.Check();
}

namespace {

// Fixed so that the same options give the same bytes.
constexpr const char* kSynthCreatedAt = "2026-01-01T00:00:00Z";

void WriteText(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".partial";
  {
    std::ofstream out(tmp, std::ios::binary);
    out << text;
    if (!out) ThrowInput("{}: cannot write (disk full?)", path.string());
  }
  fs::rename(tmp, path);
}

void WriteNpy(const fs::path& path, const NpyArray& array) { WriteText(path, EncodeNpy(array)); }

void PrepareFolder(const SynthOptions& o) {
  std::error_code ec;
  // Something at the path must be a folder (a FIFO, a link loop or a file is refused by name).
  if (fs::symlink_status(o.out_dir, ec).type() != fs::file_type::not_found) ExpectDirectory(o.out_dir, "--out");
  if (fs::exists(o.out_dir) && !fs::is_empty(o.out_dir)) {
    if (!o.overwrite) ThrowInput("{}: folder exists and is not empty (use --overwrite to replace a synthetic session)", o.out_dir.string());
    if (!fs::exists(o.out_dir / "session.toml") || !fs::exists(o.out_dir / GroundTruthDir()))
      ThrowInput("{}: not a synthetic session folder; refusing to overwrite it", o.out_dir.string());
    fs::remove_all(o.out_dir, ec);
    if (ec) ThrowInput("{}: cannot remove ({})", o.out_dir.string(), ec.message());
  }
  ExpectWritableOutputDirectory(o.out_dir, "--out");
}

// Board poses moved through the volume: the printed face turned towards one part of the dome after another
// (so every camera sees it frontally in some frames and obliquely in others), tilted and rotated in plane.
std::vector<Rigid3d> BoardPoses(const CharucoPattern& board, int count, const Eigen::Vector3d& centre, uint64_t seed) {
  SynthRandom rng(seed, 0x626f617264ull);
  std::vector<Rigid3d> poses;
  const double golden = 3.14159265358979323846 * (3.0 - std::sqrt(5.0));
  for (int k = 0; k < count; ++k) {
    // Facing directions on the dome's band (elevation -20..70 degrees), in a Fibonacci order.
    const double s = std::sin((-20.0 + 90.0 * (k + 0.5) / count) * 3.14159265358979323846 / 180);
    const double ring = std::sqrt(1 - s * s), az = golden * k * 7.0;
    Eigen::Vector3d facing(ring * std::cos(az), ring * std::sin(az), s);
    facing = (facing + 0.25 * rng.UnitVector()).normalized();
    // Board z points into the printed face: away from the cameras it faces.
    const Eigen::Vector3d z = -facing;
    Eigen::Vector3d x = z.unitOrthogonal();
    const double spin = rng.Uniform(0, 2 * 3.14159265358979323846);
    x = Eigen::AngleAxisd(spin, z) * x;
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d world_from_board_rotation;
    world_from_board_rotation << x, y, z;
    const Eigen::Vector3d board_centre(0.5 * board.squares_x * board.square_m, 0.5 * board.squares_y * board.square_m, 0);
    const Eigen::Vector3d where = centre + Eigen::Vector3d(0.05 * rng.Normal(), 0.05 * rng.Normal(), 0.03 * rng.Normal());
    Rigid3d pose;
    pose.rotation = Eigen::Quaterniond(world_from_board_rotation).normalized();
    pose.translation = where - pose.rotation * board_centre;
    poses.push_back(pose);
  }
  return poses;
}

nlohmann::json CameraJson(const Camera& c) {
  const auto& q = c.cam_from_world.rotation;
  const auto& t = c.cam_from_world.translation;
  const Eigen::Vector3d rvec = c.cam_from_world.RotationVector();
  return {{"name", c.name},
          {"width", c.width},
          {"height", c.height},
          {"model", LensModelName(c.model)},
          {"intrinsics", {c.intrinsics[0], c.intrinsics[1], c.intrinsics[2], c.intrinsics[3]}},
          {"distortion", std::vector<double>(c.distortion.begin(), c.distortion.begin() + NumDistortion(c.model))},
          {"cam_from_world_quaternion", {q.w(), q.x(), q.y(), q.z()}},
          {"cam_from_world_translation", {t.x(), t.y(), t.z()}},
          {"cam_from_world_rotation_vector", {rvec.x(), rvec.y(), rvec.z()}}};
}

std::string BoardToml(const CharucoPattern& b) {
  return fmt::format(
      "# The board of this session's calibration footage (written by handrig-synth)\n"
      "[board]\ntype = \"charuco\"\nsquares_x = {}\nsquares_y = {}\nsquare_m = {}\nmarker_m = {}\ndictionary = "
      "\"DICT_4X4_50\"\n",
      b.squares_x, b.squares_y, b.square_m, b.marker_m);
}

}  // namespace

nlohmann::json WriteSynthSession(const SynthOptions& o) {
  o.Check();
  const auto t_start = std::chrono::steady_clock::now();
  const MotionCategory category = ParseCategory(o.category);
  DomeRigOptions rig_options;
  rig_options.num_cameras = o.cameras;
  rig_options.width = o.width;
  rig_options.height = o.height;
  rig_options.distortion_scale = o.distortion_scale;
  rig_options.seed = o.seed;
  const Rig rig = MakeDomeRig(rig_options);

  MotionOptions motion_options;
  motion_options.category = category;
  motion_options.frames = o.frames;
  motion_options.fps = o.fps;
  motion_options.seed = o.seed;
  motion_options.centre = rig_options.centre;
  const HandModel left = MakeStandinModel(Hand::kLeft), right = MakeStandinModel(Hand::kRight);
  const TwoHandMotion motion = MakeTwoHandMotion(motion_options, left, right);
  const InteractionSummary interaction = SummariseInteraction(MeasureInteraction(motion));
  const std::vector<Rigid3d> board_poses = BoardPoses(o.board, o.calibration_frames, rig_options.centre, o.seed);

  PrepareFolder(o);
  const fs::path& dir = o.out_dir;
  const std::string sequence = o.session + "_motion";
  SessionManifest manifest;
  manifest.name = o.session;
  manifest.source = "synth";
  manifest.fps = o.fps;
  manifest.codec = o.codec;
  manifest.created_at = kSynthCreatedAt;
  manifest.category = std::string(CategoryName(category));
  manifest.sequences = {sequence};
  for (const auto& c : rig.cameras) {
    fs::create_directories(dir / CameraDir(c.name));
    fs::create_directories(dir / DetectionsDir(c.name));
    manifest.cameras.push_back({c.name, c.width, c.height, "synthetic", fmt::format("synth-{}-{}", o.seed, c.name),
                                o.color ? "BGR8" : "Mono8"});
  }
  fs::create_directories(dir / GroundTruthDir());
  if (o.calibration_frames > 0) {
    fs::create_directories(dir / "calibration");
    WriteText(dir / "calibration" / "board.toml", BoardToml(o.board));
  }

  std::vector<std::vector<Capsule>> capsules(o.frames);
  for (int f = 0; f < o.frames; ++f) capsules[f] = HandCapsules(motion.joints[f].data());

  const int C = rig.size(), F = o.frames, K = o.calibration_frames;
  std::vector<float> occlusion(static_cast<size_t>(F) * C * kFrameJoints), projected(static_cast<size_t>(F) * C * kFrameJoints * 2);
  std::vector<uint8_t> outlier(static_cast<size_t>(F) * C * kFrameJoints), missed(static_cast<size_t>(F) * C * 2),
      swapped(static_cast<size_t>(F) * C), board_visible(static_cast<size_t>(K) * C);
  std::vector<double> render_seconds(C, 0.0);
  const RenderOptions render_options{o.color};
  VideoWriterOptions video;
  video.codec = o.codec;
  video.fps = o.fps;
  video.width = o.width;
  video.height = o.height;
  video.channels = o.color ? 3 : 1;
  Progress progress("synth", static_cast<int64_t>(C) * (F + K), "images");
  tbb::parallel_for(0, C, [&](int c) {
    const Camera& cam = rig.cameras[c];
    const RayGrid rays(cam);
    auto write_segment = [&](const std::string& kind, int count, const std::function<cv::Mat(int)>& render) {
      VideoWriter writer(dir / VideoPath(cam.name, kind, 0, o.codec), video);
      std::string sidecar = SidecarHeader() + "\n";
      for (int i = 0; i < count; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        const cv::Mat image = render(i);
        render_seconds[c] += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        writer.Write(image);
        SidecarRow row;
        row.group_index = i;
        row.camera_frame_id = i + 1;
        row.device_timestamp_ns = std::llround(i * 1e9 / o.fps) + 1000 * c;
        row.host_timestamp_ns = row.device_timestamp_ns + 2'000'000 + 150 * c;
        row.position = i;
        sidecar += FormatSidecarRow(row) + "\n";
        progress.Add();
      }
      writer.Close();
      WriteText(dir / SidecarPath(cam.name, kind, 0), sidecar);
    };
    write_segment("motion", F, [&](int f) {
      const cv::Mat image = RenderHands(cam, rays, capsules[f], render_options);
      const ViewDetection det = SimulateDetection(cam, motion.joints[f].data(), capsules[f], o.detector, o.seed, c, f);
      char name[32];
      std::snprintf(name, sizeof(name), "%06d.json", f);
      WriteText(dir / DetectionsDir(cam.name) / name, det.json.dump() + "\n");
      const size_t view = static_cast<size_t>(f) * C + c;
      std::copy(det.occlusion.begin(), det.occlusion.end(), occlusion.begin() + view * kFrameJoints);
      std::copy(det.projected.begin(), det.projected.end(), projected.begin() + view * kFrameJoints * 2);
      std::copy(det.outlier.begin(), det.outlier.end(), outlier.begin() + view * kFrameJoints);
      missed[view * 2] = det.missed[0];
      missed[view * 2 + 1] = det.missed[1];
      swapped[view] = det.swapped ? 1 : 0;
      return image;
    });
    if (K > 0) {
      write_segment("calibration", K, [&](int k) {
        // Ground truth: the printed face towards the camera and every corner of the squares in the image.
        const Rigid3d& pose = board_poses[k];
        const Eigen::Vector3d centre_in_board = (pose.Inverse() * cam.Center());
        bool visible = centre_in_board.z() < 0;
        for (int cy = 0; cy <= o.board.squares_y && visible; cy += o.board.squares_y)
          for (int cx = 0; cx <= o.board.squares_x && visible; cx += o.board.squares_x) {
            const auto px = cam.ProjectIfInFront(pose * Eigen::Vector3d(cx * o.board.square_m, cy * o.board.square_m, 0));
            visible = px && cam.InImage(*px);
          }
        board_visible[static_cast<size_t>(k) * C + c] = visible ? 1 : 0;
        return RenderBoard(cam, rays, o.board, pose, render_options);
      });
    }
  });
  progress.Finish();

  // Ground truth beside the footage (docs/synthetic.md): .npy arrays (deterministic bytes) and JSON.
  const fs::path gt = dir / GroundTruthDir();
  nlohmann::json cameras_json = nlohmann::json::array();
  for (const auto& c : rig.cameras) cameras_json.push_back(CameraJson(c));
  WriteText(gt / "cameras.json", nlohmann::json{{"cameras", cameras_json}}.dump(1) + "\n");
  const size_t B = motion.betas.size();
  std::vector<double> joints(static_cast<size_t>(F) * kFrameJoints * 3), orient(static_cast<size_t>(F) * 6),
      pose(static_cast<size_t>(F) * 2 * kHandPoseDims), trans(static_cast<size_t>(F) * 6);
  for (int f = 0; f < F; ++f) {
    std::copy(motion.joints[f].begin(), motion.joints[f].end(), joints.begin() + static_cast<size_t>(f) * kFrameJoints * 3);
    for (int h = 0; h < 2; ++h) {
      const HandState& s = motion.hands[f][h];
      std::copy(s.global_orient.begin(), s.global_orient.end(), orient.begin() + (f * 2 + h) * 3);
      std::copy(s.hand_pose.begin(), s.hand_pose.end(), pose.begin() + (f * 2 + h) * kHandPoseDims);
      std::copy(s.translation.begin(), s.translation.end(), trans.begin() + (f * 2 + h) * 3);
    }
  }
  const size_t Fs = F, Cs = C, Ks = K, J = kFrameJoints;
  WriteNpy(gt / "joints.npy", NpyArray::Float64({Fs, J, 3}, joints));
  WriteNpy(gt / "betas.npy", NpyArray::Float64({2, B}, [&] {
             std::vector<double> b(motion.betas);
             b.insert(b.end(), motion.betas.begin(), motion.betas.end());
             return b;
           }()));
  WriteNpy(gt / "global_orient.npy", NpyArray::Float64({Fs, 2, 3}, orient));
  WriteNpy(gt / "hand_pose.npy", NpyArray::Float64({Fs, 2, size_t(kHandPoseDims)}, pose));
  WriteNpy(gt / "translation.npy", NpyArray::Float64({Fs, 2, 3}, trans));
  WriteNpy(gt / "occlusion.npy", NpyArray::Float32({Fs, Cs, J}, occlusion));
  WriteNpy(gt / "projected.npy", NpyArray::Float32({Fs, Cs, J, 2}, projected));
  WriteNpy(gt / "outlier.npy", NpyArray::UInt8({Fs, Cs, J}, outlier));
  WriteNpy(gt / "missed.npy", NpyArray::UInt8({Fs, Cs, 2}, missed));
  WriteNpy(gt / "swapped.npy", NpyArray::UInt8({Fs, Cs}, swapped));
  if (K > 0) {
    std::vector<double> poses;
    for (const auto& p : board_poses) {
      poses.insert(poses.end(), {p.rotation.w(), p.rotation.x(), p.rotation.y(), p.rotation.z(), p.translation.x(),
                                 p.translation.y(), p.translation.z()});
    }
    WriteNpy(gt / "board_poses.npy", NpyArray::Float64({Ks, 7}, poses));
    WriteNpy(gt / "board_visible.npy", NpyArray::UInt8({Ks, Cs}, board_visible));
  }
  int64_t outliers = 0, misses = 0, swaps = 0;
  for (auto v : outlier) outliers += v;
  for (auto v : missed) misses += v;
  for (auto v : swapped) swaps += v;
  int64_t board_views = 0;
  for (auto v : board_visible) board_views += v;
  const nlohmann::json interaction_json = {
      {"closest_joint_mm", {{"min", interaction.closest_joint_min_mm}, {"median", interaction.closest_joint_median_mm},
                            {"p90", interaction.closest_joint_p90_mm}, {"max", interaction.closest_joint_max_mm}}},
      {"surface_gap_mm", {{"min", interaction.gap_min_mm}, {"median", interaction.gap_median_mm}}},
      {"contact_share", interaction.contact_share},
      {"crossings", interaction.crossings}};
  const nlohmann::json counts = {{"views", F * C},       {"joint_outliers", outliers}, {"missed_hands", misses},
                                 {"swapped_views", swaps}, {"board_views_visible", board_views}};
  nlohmann::json truth = {
      {"format_version", 1},
      {"session", o.session},
      {"sequence", sequence},
      {"calibration_sequence", K > 0 ? nlohmann::json(o.session + "_calibration") : nlohmann::json(nullptr)},
      {"category", CategoryName(category)},
      {"seed", o.seed},
      {"fps", o.fps},
      {"frames", F},
      {"calibration_frames", K},
      {"cameras", rig.size()},
      {"models", {{"left", left.name}, {"right", right.name}, {"num_betas", B}}},
      {"pixel_convention", "OpenCV: the centre of the upper-left pixel is (0, 0); Mediapipe x = u / width, y = v / height"},
      {"detector", {{"noise_px", o.detector.noise_px}, {"outlier_rate", o.detector.outlier_rate},
                    {"outlier_confident", o.detector.outlier_confident}, {"swap_rate", o.detector.swap_rate},
                    {"miss_rate", o.detector.miss_rate}, {"mirrored", o.detector.mirrored}, {"format", o.detector.format}}},
      {"board", {{"squares_x", o.board.squares_x}, {"squares_y", o.board.squares_y}, {"square_m", o.board.square_m},
                 {"marker_m", o.board.marker_m}, {"margin_m", o.board.margin_m}, {"dictionary", "DICT_4X4_50"}}},
      {"interaction", interaction_json},
      {"counts", counts}};
  WriteText(gt / "truth.json", truth.dump(1) + "\n");
  WriteManifest(dir, manifest);

  const double total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  double render_s = 0;
  for (double s : render_seconds) render_s += s;
  uint64_t bytes = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) bytes += e.file_size();
  return {{"session", o.session},
          {"folder", dir.string()},
          {"sequence", sequence},
          {"category", CategoryName(category)},
          {"cameras", C},
          {"frames", F},
          {"calibration_frames", K},
          {"resolution", fmt::format("{}x{}", o.width, o.height)},
          {"interaction", interaction_json},
          {"counts", counts},
          {"seconds", total_s},
          {"render_and_detect_seconds_per_frame_all_cameras", (F + K) > 0 ? render_s / (F + K) : 0.0},
          {"bytes", bytes}};
}

int RunSynth(int argc, char** argv) {
  CLI::App app{"handrig-synth: write a synthetic two-hand session (footage, detections, ground truth) and register it"};
  CommonOptions common;
  AddCommonOptions(app, &common, /*catalog_required=*/false);
  SynthOptions o;
  std::string out, resolution = fmt::format("{}x{}", o.width, o.height);
  app.add_option("--out", out, "Session folder to write (not with --no-footage)");
  app.add_option("--session", o.session, "Session name")->capture_default_str();
  app.add_option("--cameras", o.cameras, "Number of cameras on the dome")->capture_default_str();
  app.add_option("--frames", o.frames, "Motion frames")->capture_default_str();
  app.add_option("--seed", o.seed, "Random seed (same seed, same bytes)")->capture_default_str();
  app.add_option("--category", o.category,
                 "random_interaction | daily_communication | finger_tutting | sign_language (with --no-footage also "
                 "all, the default there)")
      ->capture_default_str();
  app.add_option("--resolution", resolution, "WIDTHxHEIGHT of every camera")->capture_default_str();
  app.add_option("--fps", o.fps, "Frame rate")->capture_default_str();
  app.add_option("--codec", o.codec, "ffv1 | mjpeg | raw")->capture_default_str();
  bool gray = false;
  app.add_flag("--gray", gray, "Gray footage instead of colour (the hands in two brightness levels)");
  app.add_option("--distortion", o.distortion_scale, "Lens distortion scale (0: none, 1: mild)")->capture_default_str();
  app.add_option("--noise-px", o.detector.noise_px, "Detector pixel noise (sigma)")->capture_default_str();
  app.add_option("--outlier-rate", o.detector.outlier_rate, "Share of joints that are gross outliers")->capture_default_str();
  app.add_option("--outlier-confident", o.detector.outlier_confident, "Share of outliers with high confidence")
      ->capture_default_str();
  app.add_option("--swap-rate", o.detector.swap_rate, "Share of views with left/right swapped")->capture_default_str();
  app.add_option("--miss-rate", o.detector.miss_rate, "Share of hands missed")->capture_default_str();
  app.add_flag("--mirrored", o.detector.mirrored, "Label hands in the legacy selfie convention");
  app.add_option("--detections-format", o.detector.format, "legacy | tasks")->capture_default_str();
  app.add_option("--calibration-frames", o.calibration_frames, "Board poses of the calibration footage (0: none)")
      ->capture_default_str();
  app.add_flag("--overwrite", o.overwrite, "Replace an existing synthetic session folder");
  bool no_footage = false;
  SynthCorpusOptions corpus;
  app.add_flag("--no-footage", no_footage,
               "Write only motion, ground truth and catalogue rows (no folder, cameras or detections) into --catalog: "
               "a generator training corpus of --sequences sequences");
  app.add_option("--sequences", corpus.sequences, "With --no-footage: sequences in the session")->capture_default_str();
  app.add_option("--shape-sigma", corpus.shape_sigma, "With --no-footage: spread of each sequence's subject shape (β sigma)")
      ->capture_default_str();
  app.add_option("--threads", corpus.threads, "With --no-footage: motion generation threads (0: all cores)")
      ->capture_default_str();
  return RunStage(app, argc, argv, common, [&]() -> int {
    if (no_footage) {
      if (!out.empty()) ThrowInput("--out: --no-footage writes no session folder; leave --out out");
      if (common.catalog.empty()) ThrowInput("--catalog: --no-footage writes into a catalogue; give --catalog PATH");
      corpus.session = o.session;
      if (app.count("--frames")) corpus.frames = o.frames;  // else the corpus default (150)
      corpus.seed = o.seed;
      // The corpus cycles through the four categories unless one is named.
      corpus.category = app.count("--category") ? o.category : "all";
      corpus.fps = o.fps;
      corpus.Check();
      Catalog catalog(common.catalog, OpenMode::kCreate);
      nlohmann::json summary = WriteSynthCorpus(catalog, corpus);
      spdlog::info("{}: session '{}', {} sequences x {} frames ({} frames) in {:.1f} s", CatalogDisplayName(common.catalog), corpus.session,
                   corpus.sequences, corpus.frames, summary["frames"].get<int64_t>(), summary["seconds"].get<double>());
      WriteSummaryJson(common.summary_json, summary);
      return 0;
    }
    if (out.empty()) ThrowInput("--out: a session folder is required (or --no-footage with --catalog)");
    if (app.count("--sequences") && corpus.sequences != 1)
      ThrowInput("--sequences: a session with footage holds one motion sequence; use --no-footage for a corpus");
    o.color = !gray;
    o.out_dir = out;
    int w = 0, h = 0;
    char extra = 0;
    if (std::sscanf(resolution.c_str(), "%dx%d%c", &w, &h, &extra) != 2)
      ThrowInput("--resolution: '{}' is not WIDTHxHEIGHT", resolution);
    o.width = w;
    o.height = h;
    o.Check();
    nlohmann::json summary = WriteSynthSession(o);
    spdlog::info("{}: {} cameras x {} frames ({}), closest joints min {:.1f} / median {:.1f} mm, {} crossings, {:.1f} MB",
                 out, o.cameras, o.frames, summary["category"].get<std::string>(),
                 summary["interaction"]["closest_joint_mm"]["min"].get<double>(),
                 summary["interaction"]["closest_joint_mm"]["median"].get<double>(),
                 summary["interaction"]["crossings"].get<int>(), summary["bytes"].get<uint64_t>() / 1e6);
    if (!common.catalog.empty()) {
      Catalog catalog(common.catalog, OpenMode::kCreate);
      auto tx = catalog.Begin();
      RegisterOptions reg;
      reg.session_name = o.session;
      const RegisterResult result = RegisterSessionFolder(catalog, o.out_dir, reg);
      RegisterGroundTruth(catalog, result.session, o.out_dir);
      summary["registered"] = {{"catalog", CatalogDisplayName(common.catalog)}, {"frames", result.frames}, {"images", result.images}};
      const nlohmann::json options = {
          {"out", out}, {"session", o.session}, {"cameras", o.cameras}, {"frames", o.frames}, {"seed", o.seed},
          {"category", o.category}, {"resolution", resolution}, {"fps", o.fps}, {"codec", o.codec}, {"color", o.color},
          {"distortion", o.distortion_scale}, {"noise_px", o.detector.noise_px}, {"outlier_rate", o.detector.outlier_rate},
          {"outlier_confident", o.detector.outlier_confident}, {"swap_rate", o.detector.swap_rate},
          {"miss_rate", o.detector.miss_rate}, {"mirrored", o.detector.mirrored},
          {"detections_format", o.detector.format}, {"calibration_frames", o.calibration_frames}};
      catalog.AddRun({run_id_t(), "synth", result.session, "", options.dump(), summary.dump()});
      tx.Commit();
      spdlog::info("registered session '{}' in {}", o.session, CatalogDisplayName(common.catalog));
    }
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
