// A session's rig when its calibration may have left cameras out (handrig-calibrate excludes a camera it
// cannot calibrate). Catalog::LoadRig refuses such a calibration; stages that can work with the calibrated
// cameras alone load it here and name the others.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "core/camera.h"
#include "core/catalog.h"

namespace handrig {

struct PartialRig {
  // Every camera of the session, in the session's order (the index used in bit masks). A camera the
  // calibration lacks keeps its name and size with nominal parameters (pinhole, focal length = width, identity
  // pose) so that Rig::Check holds; they describe no real camera, and no stage projects with them.
  Rig rig;
  std::vector<bool> calibrated;           // per camera of `rig`
  std::vector<std::string> uncalibrated;  // names of the cameras left out, in order
  calibration_id_t calibration;
  int num_calibrated() const;
};

// The newest calibration of the session, or `calibration`. InputError (naming the catalogue) when the session
// has none, or a stored row does not fit its lens model.
PartialRig LoadPartialRig(const Catalog& catalog, session_id_t session,
                          std::optional<calibration_id_t> calibration = std::nullopt);

}  // namespace handrig
