// Calibration speed: board detection per image (ChArUco and checkerboard, rendered views) and the rig
// calibration of 50 cameras x 200 board poses (intrinsics, camera-graph init, Ceres bundle adjustment).
// Usage: bench_calibration_speed [--json PATH] [--cameras N] [--poses N] [--images N]
#include <spdlog/spdlog.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "calibration/detect.h"
#include "calibration/rig_calibration.h"
#include "tests/calibration/render_board.h"
#include "tests/calibration/synthetic_boards.h"

using namespace handrig;

namespace {

// Process CPU seconds (all threads): comparable on a shared, loaded machine where wall time is not.
double CpuSeconds() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

double Seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

// A dome of cameras looking at (0, 0, 1) (the virtual rig's layout, without linking the synthetic module).
std::vector<CalibratedCamera> Dome(int n) {
  std::vector<CalibratedCamera> cams;
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  const double s_min = std::sin(-25 * M_PI / 180), s_max = std::sin(75 * M_PI / 180);
  for (int i = 0; i < n; ++i) {
    const double s = s_min + (s_max - s_min) * (i + 0.5) / n;
    const double ring = std::sqrt(1 - s * s);
    const Eigen::Vector3d dir(ring * std::cos(golden * i), ring * std::sin(golden * i), s);
    const Eigen::Vector3d centre = Eigen::Vector3d(0, 0, 1) + 1.1 * dir;
    const Eigen::Vector3d z = -dir;
    Eigen::Vector3d x = z.cross(std::abs(dir.z()) > 0.97 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitZ());
    x.normalize();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d world_from_cam;
    world_from_cam << x, y, z;
    CalibratedCamera c;
    c.name = fmt::format("cam{:02d}", i);
    c.width = 1920;
    c.height = 1080;
    const double f = 0.5 * 1920 / std::tan(0.5 * 34 * M_PI / 180);
    c.intrinsics = {f, f, 959.5, 539.5};
    c.distortion = {0.03 * std::sin(i), 0.01 * std::cos(i), 0, 0, 0};
    c.cam_from_world.rotation = Eigen::Quaterniond(world_from_cam.transpose()).normalized();
    c.cam_from_world.translation = -(c.cam_from_world.rotation * centre);
    cams.push_back(c);
  }
  return cams;
}

}  // namespace

int main(int argc, char** argv) {
  std::string json_path;
  int cameras = 50, poses = 200, images = 20;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--json") json_path = argv[i + 1];
    else if (a == "--cameras") cameras = std::stoi(argv[i + 1]);
    else if (a == "--poses") poses = std::stoi(argv[i + 1]);
    else if (a == "--images") images = std::stoi(argv[i + 1]);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 1;
    }
  }
  spdlog::set_level(spdlog::level::warn);
  nlohmann::json out = {{"machine_threads", std::thread::hardware_concurrency()}};
  std::printf("%-44s %12s %12s %8s\n", "case", "wall", "cpu", "items");

  // Detection per image: a 1920x1080 view, the board about a third of the image wide.
  const test::PinholeView view{1920, 1080, 1500};
  for (const std::string spec : {"charuco:7x5:0.04:0.03", "checkerboard:9x6:0.03"}) {
    const BoardSpec board = ParseBoardSpec(spec);
    std::vector<cv::Mat> frames;
    for (int k = 0; k < images; ++k)
      frames.push_back(test::RenderBoardView(
                           board, test::BoardInFront({0.3 * std::sin(k), 0.3 * std::cos(k), 0.2 * k}, board, 0.9), view)
                           .image);
    const BoardDetector detector(board);
    int found = 0;
    const auto t0 = std::chrono::steady_clock::now();
    const double c0 = CpuSeconds();
    for (const auto& f : frames) found += detector.Detect(f, 0).has_value() ? 1 : 0;
    const double per = Seconds(t0) / images, cpu = (CpuSeconds() - c0) / images;
    std::printf("%-44s %9.1f ms %9.1f ms %8d\n", ("detect/image " + spec + " 1920x1080").c_str(), per * 1e3,
                cpu * 1e3, images);
    out["detect"][board.type == BoardType::kCharuco ? "charuco" : "checkerboard"] = {
        {"board", spec}, {"image", "1920x1080"}, {"ms_per_image", per * 1e3}, {"cpu_ms_per_image", cpu * 1e3},
        {"found", found}, {"images", images}};
  }

  // The rig: 50 cameras x 200 board poses, 0.2 px corner noise.
  const auto truth = Dome(cameras);
  const BoardSpec board = ParseBoardSpec("charuco:7x5:0.05:0.037");
  test::SyntheticBoardOptions so;
  so.num_poses = poses;
  const auto synth = test::MakeBoardObservations(truth, board, so);
  int64_t corners = 0;
  for (const auto& d : synth.detections)
    for (const auto& det : d.detections) corners += static_cast<int64_t>(det.ids.size());
  RigCalibrationOptions options;
  options.world = "camera:cam00";
  const auto t0 = std::chrono::steady_clock::now();
  const double c0 = CpuSeconds();
  const RigCalibration rig = CalibrateRig(board, synth.detections, options);
  const double total = Seconds(t0), total_cpu = CpuSeconds() - c0;
  double ba_time = 0;
  int iterations = 0;
  for (const auto& r : rig.report["bundle_adjustment"]["rounds"]) {
    ba_time += r["time_s"].get<double>();
    iterations += r["iterations"].get<int>();
  }
  std::printf("%-44s %10.2f s %10.2f s %8d\n",
              fmt::format("calibrate {} cams x {} poses (all stages)", cameras, poses).c_str(), total, total_cpu, 1);
  std::printf("%-44s %10.2f s %12s %8d\n", "  of which bundle adjustment (Ceres time)", ba_time, "", iterations);
  std::printf("%-44s %12lld\n", "  corners observed", static_cast<long long>(corners));
  std::printf("%-44s %9.3f px\n", "  final RMS", rig.rms_px);
  out["rig"] = {{"cameras", cameras},        {"board_poses", poses},
                {"detections", synth.total_detections}, {"corners", corners},
                {"total_s", total}, {"total_cpu_s", total_cpu},          {"bundle_adjustment_s", ba_time},
                {"iterations", iterations},  {"rms_px", rig.rms_px},
                {"linear_solver", rig.report["bundle_adjustment"]["linear_solver"]},
                {"calibrated", rig.cameras.size()}};
  if (!json_path.empty()) {
    std::ofstream f(json_path);
    f << out.dump(2) << "\n";
  }
  return 0;
}
