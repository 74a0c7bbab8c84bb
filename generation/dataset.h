// Training windows from the catalogue: fixed-length clips of two-hand motion from the fitted sequences
// of a lab's sessions (hand_fits) or the ground truth of synthetic ones (ground_truth_hands).
#pragma once

#include <ATen/core/Tensor.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "generation/representation.h"

namespace handrig {

struct MotionWindowOptions {
  std::vector<std::string> sessions;   // empty: every session of the catalogue
  std::vector<std::string> sequences;  // empty: every sequence of those sessions
  // "auto": hand_fits where a sequence has them, else its ground truth; "fits"; "ground_truth".
  std::string source = "auto";
  int frames = 120;    // window length N
  int stride = 30;     // frames between window starts
  void Check() const;  // InputError naming the field
};

// Where a window came from.
struct WindowSource {
  std::string sequence;
  std::string category;
  int64_t start_frame = 0;  // frame index of the window's first frame in the sequence
};

// Windows of N frames. Joints come from the hand model's forward kinematics of the parameters (so joints
// and parameters always agree), in the catalogue's world frame.
struct MotionWindows {
  at::Tensor joints;                                          // [W, F, 42, 3] float32, metres, world frame
  std::vector<std::vector<std::array<HandParams, 2>>> hands;  // [W][F] left, right
  std::vector<WindowSource> sources;                          // [W]
  int64_t count() const { return static_cast<int64_t>(sources.size()); }
  // Window w as a clip (world frame).
  TwoHandMotionClip Clip(int64_t w) const;
};

// Reads the windows. Frames lacking a hand end a run of frames (windows never span a gap). InputError
// naming the session or sequence when one is missing, or when nothing usable is found.
MotionWindows LoadMotionWindows(const Catalog& catalog, const MotionWindowOptions& options,
                                const HandModels& models = StandinHandModels());

// The frames of one sequence as a clip (both hands in every frame), from `source` as above; InputError
// when the sequence lacks frames with both hands.
TwoHandMotionClip LoadSequenceClip(const Catalog& catalog, const std::string& sequence, const std::string& source,
                                   const HandModels& models = StandinHandModels());

}  // namespace handrig
