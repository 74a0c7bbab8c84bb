// Fits the hand model to triangulated joints (docs/fitting.md): per sequence and hand, the shape from
// bone lengths; per frame the pose by Levenberg-Marquardt (fitting/pose_solver.h, or ceres::Solve) with
// confidence-weighted, robust joint residuals, a pose prior and a temporal term; palm alignment (Kabsch)
// to start, warm starts after.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "fitting/hand_evaluator.h"

namespace handrig {

struct FitOptions {
  // L = Σ_j ρ(w_j·|J_j − J_obs,j|²) + λ·|θl|² + temporal·|θl − θl_prev|², joint errors in millimetres.
  double pose_prior = 1.0;       // λ, mm² per rad²
  double temporal = 10.0;        // mm² per rad² towards the previous frame's θl; 0 = off
  std::string loss = "cauchy";   // cauchy | huber | none
  double loss_scale_mm = 5.0;    // where the robust loss starts to discount a joint
  std::string shape = "bones";   // bones (from median bone lengths, then fixed) | refine | zero
  double shape_prior = 1.0;      // mm² per unit β² in the shape fits (β ~ N(0, I))
  int min_shape_frames = 3;      // frames with a bone measured needed to use that bone
  int pca = 0;                   // 0: the full 45 hand-pose values; k > 0: k pose PCA coefficients
  // lm: handrig's Levenberg-Marquardt (fitting/pose_solver.h, Ceres' algorithm on the sparse normal
  // equations) | ceres: ceres::Solve, the reference | tiny: ceres::TinySolver, a cross-check.
  std::string solver = "lm";
  int max_iterations = 50;
  double function_tolerance = 1e-7;
  double parameter_tolerance = 1e-9;
  double gradient_tolerance = 1e-10;
  double max_residual_mm = 15.0;  // a fit whose mean joint residual exceeds this is flagged failed
  int min_joints = 6;             // fewer usable joints: the frame is not fitted (flagged failed)
  // Joint weights from the triangulation: 1 for measured or annotated joints, `filled_weight` for
  // interpolated ones, times `review_weight` when flagged for review, times 1/(1 + (err/error_scale)²)
  // for a reprojection error err in pixels; 0 for missing joints or fewer than `min_views` views.
  double filled_weight = 0.3;
  double review_weight = 0.5;
  double error_scale_px = 5.0;
  int min_views = 2;
  int chunk_frames = 256;  // frames per parallel chunk; each chunk starts cold
  int threads = 0;         // 0: all cores (the calling task arena)

  void Check() const;  // InputError naming the field
  nlohmann::json ToJson() const;
};

// One hand in one frame: 21 joints (Mediapipe order, metres) and their weights (0 = missing). `pinned`:
// manual points (annotated joints) the temporal fit holds as strong constraints (fitting/temporal_fitter.h);
// the per-frame fit uses their weight only.
struct HandObservation {
  std::array<double, kJointsPerHand * 3> joints{};
  std::array<double, kJointsPerHand> weights{};
  std::array<uint8_t, kJointsPerHand> pinned{};
  int usable() const;
};

// Weights of one hand's joints from a keypoints3d row's values (21 x 5: x, y, z, error_px, views) and flags;
// annotated joints (kJointAnnotated) are pinned.
HandObservation ObservationFromKeypoints(const float* joints5, const uint8_t* flags, const FitOptions& options);

struct HandFrameFit {
  bool attempted = false;  // false: too few joints
  bool converged = false;
  bool filled = false;     // temporal fit only: placed by its neighbours (too few or rejected joints)
  std::array<double, kPoseParams> pose{};  // global_orient, hand_pose (45, full), translation
  std::vector<double> pca;                 // PCA coefficients when options.pca > 0
  std::array<double, kJointsPerHand * 3> joints{};
  std::array<double, kJointsPerHand> residual_m{};  // NaN where the joint was missing
  double residual_mm = std::numeric_limits<double>::quiet_NaN();  // mean over observed joints
  int iterations = 0;
  bool warm_start = false;
  double initial_cost = 0, final_cost = 0;
  std::string summary;
};

struct ShapeEstimate {
  std::vector<double> betas;
  int bones_used = 0;
  double bone_rms_mm = 0;  // model bone length vs the measured median, after the fit
  std::string method;
};

// β from the median bone lengths of the frames (ShapeEstimate::method "bones"), or zero.
ShapeEstimate EstimateShape(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                            const FitOptions& options);

// Closed-form rigid alignment (weighted Kabsch) of the shaped rest palm (wrist and four MCPs) to the
// observed palm: returns the pose (θg, θl = 0, translation); false when fewer than 3 palm joints are usable.
bool AlignPalm(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
               std::array<double, kPoseParams>* pose);

// Fits one frame. `previous` (may be null) is a converged fit of the frame before: warm start and the
// temporal term; a failed warm start is retried from the palm alignment.
HandFrameFit FitFrame(const HandEvaluator& model, const std::vector<double>& betas, const HandObservation& obs,
                      const HandFrameFit* previous, const FitOptions& options);

struct SequenceFit {
  ShapeEstimate shape;
  std::vector<HandFrameFit> frames;  // one per observation, in order
  double seconds = 0;
};

// Fits a sequence of one hand: shape, then frames in chunks in parallel (oneTBB) with warm starts
// within a chunk; with shape = "refine", alternates β (poses fixed, many frames) and pose refits.
SequenceFit FitSequence(const HandEvaluator& model, const std::vector<HandObservation>& frames,
                        const FitOptions& options);

// β minimising the joint residuals of the given frames with their poses fixed.
std::vector<double> RefineShape(const HandEvaluator& model, const std::vector<double>& betas,
                                const std::vector<HandObservation>& frames, const std::vector<HandFrameFit>& fits,
                                const FitOptions& options);

}  // namespace handrig
