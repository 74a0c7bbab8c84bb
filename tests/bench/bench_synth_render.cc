// Synthetic footage speed: per frame of a 50-camera rig, rendering the hands, the board, simulating the detector
// (occlusion rays included) and encoding FFV1, at the sample's resolution. Usage: bench_synth_render [--json PATH]
#include <nlohmann/json.hpp>
#include <tbb/parallel_for.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>

#include "capture/synth/detector.h"
#include "capture/synth/hand_motion.h"
#include "capture/synth/render.h"
#include "capture/synth/virtual_rig.h"
#include "capture/video_io.h"
#include "core/hand_model_standin.h"

using namespace handrig;

int main(int argc, char** argv) {
  std::string json_path;
  for (int i = 1; i + 1 < argc; ++i)
    if (std::strcmp(argv[i], "--json") == 0) json_path = argv[i + 1];
  using Clock = std::chrono::steady_clock;
  const int frames = 8;
  nlohmann::json rows = nlohmann::json::array();
  std::printf("%-10s %8s %7s %12s %12s %12s %12s %12s\n", "resolution", "cameras", "colour", "hands ms/f", "board ms/f",
              "detect ms/f", "ffv1 ms/f", "total ms/f");
  for (auto [w, h] : {std::pair{320, 180}, std::pair{480, 270}}) {
    for (bool color : {false, true}) {
      DomeRigOptions ro;
      ro.width = w;
      ro.height = h;
      const Rig rig = MakeDomeRig(ro);
      MotionOptions mo;
      mo.frames = frames;
      const TwoHandMotion motion = MakeTwoHandMotion(mo, MakeStandinModel(Hand::kLeft), MakeStandinModel(Hand::kRight));
      std::vector<RayGrid> grids;
      for (const auto& c : rig.cameras) grids.emplace_back(c);
      CharucoPattern board;
      Rigid3d pose;
      pose.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitX()));
      pose.translation = Eigen::Vector3d(-0.17, 0, 0.9);
      std::vector<cv::Mat> images(rig.size());
      double t_hands = 0, t_board = 0, t_detect = 0, t_encode = 0;
      const std::string tmp = "/tmp/bench_synth_render.mkv";
      for (int f = 0; f < frames; ++f) {
        const auto capsules = HandCapsules(motion.joints[f].data());
        auto t0 = Clock::now();
        tbb::parallel_for(0, rig.size(), [&](int c) { images[c] = RenderHands(rig.cameras[c], grids[c], capsules, {color}); });
        auto t1 = Clock::now();
        tbb::parallel_for(0, rig.size(), [&](int c) { RenderBoard(rig.cameras[c], grids[c], board, pose, {color}); });
        auto t2 = Clock::now();
        tbb::parallel_for(0, rig.size(), [&](int c) {
          SimulateDetection(rig.cameras[c], motion.joints[f].data(), capsules, DetectorOptions{}, 1, c, f);
        });
        auto t3 = Clock::now();
        {
          VideoWriterOptions vo;
          vo.width = w;
          vo.height = h;
          vo.channels = color ? 3 : 1;
          VideoWriter writer(tmp, vo);
          for (const auto& im : images) writer.Write(im);  // 50 images: one frame of every camera
          writer.Close();
        }
        auto t4 = Clock::now();
        t_hands += std::chrono::duration<double, std::milli>(t1 - t0).count();
        t_board += std::chrono::duration<double, std::milli>(t2 - t1).count();
        t_detect += std::chrono::duration<double, std::milli>(t3 - t2).count();
        t_encode += std::chrono::duration<double, std::milli>(t4 - t3).count();
      }
      const double total = (t_hands + t_board + t_detect + t_encode) / frames;
      std::printf("%4dx%-5d %8d %7s %12.1f %12.1f %12.1f %12.1f %12.1f\n", w, h, rig.size(), color ? "yes" : "no",
                  t_hands / frames, t_board / frames, t_detect / frames, t_encode / frames, total);
      rows.push_back({{"width", w}, {"height", h}, {"cameras", rig.size()}, {"color", color},
                      {"hands_ms_per_frame", t_hands / frames}, {"board_ms_per_frame", t_board / frames},
                      {"detect_ms_per_frame", t_detect / frames}, {"ffv1_ms_per_frame", t_encode / frames},
                      {"total_ms_per_frame", total}});
      std::remove(tmp.c_str());
    }
  }
  if (!json_path.empty()) std::ofstream(json_path) << nlohmann::json{{"bench", "synth_render"}, {"rows", rows}}.dump(2) << "\n";
  return 0;
}
