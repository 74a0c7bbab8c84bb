// handrig-synth: writes a complete synthetic session folder (docs/session-layout.md, docs/synthetic.md) —
// per-camera footage of the two hands and of a ChArUco board, Mediapipe-style detections, and the ground
// truth — and registers it in a catalogue.
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <filesystem>
#include <string>

#include "capture/synth/detector.h"
#include "capture/synth/hand_motion.h"
#include "capture/synth/render.h"
#include "capture/synth/virtual_rig.h"

namespace handrig {

struct SynthOptions {
  std::filesystem::path out_dir;     // the session folder (created; must be empty or absent unless overwrite)
  std::string session = "synth";     // session name (also the folder's manifest name)
  int cameras = 50;
  int frames = 60;
  uint64_t seed = 1;
  std::string category = "random_interaction";  // or random, daily, tutting, sign
  int width = 480;                   // scaled down from the seed rig's 3840x2160
  int height = 270;
  double fps = 30.0;
  std::string codec = "ffv1";        // ffv1 | mjpeg | raw
  bool color = true;                 // BGR footage (the hands in two colours) or gray
  double distortion_scale = 1.0;     // the rig's mild distortion; 0 for none
  DetectorOptions detector;
  int calibration_frames = 30;       // board poses of the calibration footage; 0: none
  CharucoPattern board;              // 7x5 squares of 50 mm, 37.5 mm markers, DICT_4X4_50
  bool overwrite = false;
  void Check() const;                // InputError naming the option
};

// Writes the folder; returns the summary (interaction distribution, detection counts, timings, sizes).
nlohmann::json WriteSynthSession(const SynthOptions& options);

int RunSynth(int argc, char** argv);

}  // namespace handrig
