// Evaluation of a session's results against its ground truth (synthetic sessions): 3D joints, hand fits and
// the calibration. Used by `handrig-catalog evaluate` and by the stages' end-to-end tests.
#pragma once

#include <nlohmann/json.hpp>

#include <string>

#include "core/catalog.h"

namespace handrig {

struct EvaluateOptions {
  std::string session;              // required
  std::string sequence;             // empty: every sequence of the session that has ground truth
  double pck_threshold_mm = 20.0;   // PCK@threshold
  void Check() const;               // InputError naming the field
};

// Compares keypoints3d and hand_fits (whatever the catalogue holds) with ground_truth_joints/hands, and the
// newest calibration with ground_truth_cameras. The summary holds `keypoints3d`, `hand_fits` and
// `calibration` objects, each null where the catalogue has nothing to compare:
//   keypoints3d: frames, joints_evaluated, joints_missing, coverage, mpjpe_mm, median_mm, p95_mm, max_mm,
//                pck (share of the ground-truth joints within the threshold; missing joints count as misses),
//                per_joint_mm (42, null where never estimated), per_hand_mm {left, right}
//   hand_fits:   fits, mpjpe_mm, median_mm, p95_mm, max_mm, pck, per_joint_mm, per_hand_mm,
//                betas_mae, global_orient_deg, hand_pose_deg (mean angle of the relative rotation per MANO
//                joint), translation_mm
//   calibration: version, method, cameras, centre_mm {median,max}, rotation_deg {median,max},
//                focal_rel {median,max}, after a similarity alignment of the estimated to the true centres
// Throws InputError when the session is unknown or has no ground truth.
nlohmann::json EvaluateSession(const Catalog& catalog, const EvaluateOptions& options);

}  // namespace handrig
