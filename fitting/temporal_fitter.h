// The temporal fit of the hand model (docs/fitting.md, "Temporal fit"): one Ceres problem over a window of
// frames with a pose per frame (θg, θl, translation), a smoothness prior on the velocity and acceleration of
// θ and of the wrist, the sequence's one shape β, the per-frame fit's robust joint terms, pinned (manual)
// joints as strong constraints, and frames with too few joints filled from their neighbours and marked so.
// FitWindow is the building block (the annotator's propagation calls it over the frames around a fix);
// FitSequenceTemporal covers a whole sequence in overlapping windows.
#pragma once

#include <cstdint>
#include <vector>

#include <nlohmann/json.hpp>

#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"

namespace handrig {

struct TemporalFitOptions {
  // Frames per window; 0: no temporal fit (handrig-fit's per-frame fit). A sequence no longer than the window
  // is one window; longer ones are covered by windows overlapping by max_fill_frames + 2 frames (so that every
  // fillable gap and its two bounding frames lie inside one window), each frame taken from the window where it
  // lies farthest from an inner window edge.
  int window = 0;
  // Smoothness, summed over consecutive frames of the window, in mm² (the joint terms' unit):
  //   velocity·|θ_t − θ_t−1|² + acceleration·|θ_t+1 − 2θ_t + θ_t−1|² over θg and θl (per rad²), and
  //   wrist_velocity·|Δt|² + wrist_acceleration·|Δ²t|² over the translation (per mm², translation in mm).
  double velocity = 10.0;
  double acceleration = 2000.0;
  double wrist_velocity = 0.05;
  double wrist_acceleration = 10.0;
  // A pinned joint (HandObservation::pinned: an annotated joint) weighs pin_weight times its own weight and
  // is not discounted by the robust loss: the fit goes through it.
  double pin_weight = 100.0;
  // Frames with fewer than FitOptions::min_joints usable joints, and frames whose joints the first solve
  // rejects (mean residual above FitOptions::max_residual_mm), are filled from their neighbours when they lie
  // in a run of at most max_fill_frames such frames with a fitted frame on both sides; they are marked filled.
  // Runs that are longer, or open at the sequence's start or end, stay unfitted (no extrapolation).
  int max_fill_frames = 30;
  // Starting poses: converged per-frame fits of frames with at least anchor_joints usable joints are the
  // anchors; the frames between them start from the anchors' interpolation (FitWindow).
  int anchor_joints = 15;
  bool reject_outlier_frames = true;  // the second solve after rejecting frames, as above
  int max_iterations = 100;
  double function_tolerance = 1e-8;
  double parameter_tolerance = 1e-9;
  double gradient_tolerance = 1e-10;
  int threads = 0;  // windows in parallel (0: all cores of the calling task arena)

  bool enabled() const { return window > 0; }
  int overlap() const { return max_fill_frames + 2; }
  // InputError naming the option; `fit` is the per-frame options the temporal fit shares (loss, λ, ...).
  void Check(const FitOptions& fit) const;
  nlohmann::json ToJson() const;
};

// What became of one frame in the temporal fit.
enum class TemporalFrameState : uint8_t {
  kNone = 0,    // not in the solve (too few joints and not fillable): no fit
  kFitted = 1,  // fitted to its own joints, with the smoothness prior
  kFilled = 2,  // too few (or rejected) joints: placed by its neighbours through the smoothness prior
};

struct TemporalWindowFit {
  // One per input frame: pose, joints, residual_m (to the observed joints; NaN where not observed or where
  // the frame's joints were rejected), residual_mm, converged (a usable fit), filled, summary.
  std::vector<HandFrameFit> frames;
  std::vector<TemporalFrameState> state;
  int iterations = 0;
  bool solver_converged = false;
  double initial_cost = 0, final_cost = 0;
  int rejected_frames = 0;  // frames whose joints the first solve rejected (then filled or left out)
};

// Fits frames[0..n) of one hand as one problem with shape `betas` fixed. `initial` (may be null; else one per
// frame) gives starting poses: its converged fits of frames with anchor_joints usable joints (else all its
// converged fits) are the anchors, frames between anchors start from their
// linear interpolation, frames outside from the nearest anchor. Without any anchor every frame starts from a
// per-frame fit of its own (FitFrame, warm-started down the window). Only gaps with a fitted frame on both
// sides inside the window are filled: a gap at a window edge is left out (kNone), its far side unknown.
TemporalWindowFit FitWindow(const HandEvaluator& model, const std::vector<double>& betas,
                            const std::vector<HandObservation>& frames, const std::vector<HandFrameFit>* initial,
                            const FitOptions& fit, const TemporalFitOptions& options);

struct TemporalSequenceFit {
  ShapeEstimate shape;
  std::vector<HandFrameFit> frames;  // one per observation
  std::vector<TemporalFrameState> state;
  int windows = 0;
  int filled = 0, fitted = 0, rejected = 0;
  double seconds = 0;
};

// A whole sequence of one hand: the shape and per-frame fits of FitSequence (the starting point; with
// shape = "refine" β is refined once more on the temporal fits and the windows solved again), then the
// overlapping windows in parallel (oneTBB).
TemporalSequenceFit FitSequenceTemporal(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                                        const FitOptions& fit, const TemporalFitOptions& options);

}  // namespace handrig
