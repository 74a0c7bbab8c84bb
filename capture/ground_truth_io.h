// Ground truth of a synthetic session folder (ground_truth/): true cameras, 3D joints, hand parameters and
// per-view occlusion, written by handrig-synth and registered into the catalogue by handrig-synth and by
// `handrig-record replay`, so a replayed synthetic session can be evaluated.
#pragma once

#include <filesystem>

#include "core/catalog.h"

namespace handrig {

// True when dir/ground_truth/ exists.
bool HasGroundTruth(const std::filesystem::path& dir);

// Registers the folder's ground truth for a session already registered by RegisterSessionFolder (its cameras,
// sequences and frames must exist): ground_truth_cameras/joints/hands/views, and the true cameras as a
// calibration ("synthetic-truth") when the session has none. One transaction; InputError names the file at fault.
void RegisterGroundTruth(Catalog& catalog, session_id_t session, const std::filesystem::path& dir);

}  // namespace handrig
