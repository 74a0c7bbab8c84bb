// The optional temporal stage over a sequence's 3D joints: gaps of up to N frames filled (flagged as
// filled, never as measured) and a zero-phase low-pass filter (Butterworth, run forward and backward).
#pragma once

#include <cstdint>
#include <vector>

#include "core/catalog.h"

namespace handrig {

struct TemporalOptions {
  int max_gap_frames = 0;  // fill gaps of up to this many frames (0: no filling)
  double cutoff_hz = 0;    // low-pass cutoff (0: no filtering); must stay below half the frame rate
  void Check(double fps) const;
  bool enabled() const { return max_gap_frames > 0 || cutoff_hz > 0; }
};

struct TemporalSummary {
  int64_t joints_filled = 0;
  int64_t joints_smoothed = 0;
  int64_t segments_too_short = 0;  // runs too short to filter (left as measured)
};

// `rows` and `frame_index` run in frame order (frame indices increasing, possibly with holes). A joint
// counts as present when its x is finite. Filled joints: flag kJointFilled (kJointMeasured cleared), error
// NaN, views 0, no inliers. Filtered joints gain kJointSmoothed; the stored error stays the measured one.
TemporalSummary ApplyTemporal(const std::vector<int64_t>& frame_index, double fps, const TemporalOptions& options,
                              std::vector<Keypoints3dRow>* rows);

// 2nd-order Butterworth low-pass run forward and backward (zero phase) with odd-reflection padding and
// steady-state initial conditions, as scipy.signal.filtfilt. Needs at least 10 samples.
std::vector<double> FiltFilt(const std::vector<double>& signal, double cutoff_hz, double fps);

}  // namespace handrig
