// The stand-in hand model shipped instead of MANO (licence-restricted), built from published adult hand
// dimensions (../shared/reference/hand_dimensions.md): rest joints in a MANO-like frame and a 10-component
// joint shape basis. Construction and frame: docs/hand-model.md.
#pragma once

#include <array>
#include <vector>

#include "core/hand_mesh.h"
#include "core/hand_model.h"

namespace handrig {

inline constexpr int kStandinBetas = 10;

// The anthropometric parameters the stand-in's shape basis spans, in units of their population standard
// deviation (0 = the mean hand). Order of `StandinJoints`' argument.
enum class StandinFactor : int {
  kSize = 0,          // overall size, 6.5 %
  kPalmBreadth,       // spread of the MCPs across the palm, 4.5 %
  kPalmLength,        // wrist-to-MCP length, 3.5 %
  kThumbLength,       // thumb bones, 5 %
  kIndexLength,       // phalanges of each finger, 4 %
  kMiddleLength,
  kRingLength,
  kLittleLength,      // 4.5 %
  kThumbBase,         // thumb CMC position along the palm, 3 mm
  kThumbAbduction,    // thumb angle away from the palm axis, 5 degrees
};
inline constexpr int kStandinFactors = 10;

// Rest joints (MANO-21 rows, metres) of the right stand-in hand for the given factors.
std::array<double, kModelCoords> StandinJoints(const std::array<double, kStandinFactors>& factors);

// The compressed stand-in model of one hand: rest = StandinJoints(0); shape basis = U·Σ from the SVD of
// the factors' Jacobian (orthogonal columns in the 63-dimensional joint space, ordered by the standard
// deviation σ_k they explain, so β ~ N(0, I) as MANO's). The left hand is the right mirrored in x.
HandModel MakeStandinModel(Hand hand);

// The full-mesh version of the same stand-in: 778 vertices on capsule surfaces around the 20 bones and a
// wrist disc, each vertex an affine combination of two joints plus a fixed offset (so its blend shapes
// are combinations of the joint basis rows), linear-blend skinning weights, a joint regressor averaging
// a ring of vertices centred on each joint (so J_regressor·(v_template + shapedirs·β) = the compressed
// joints exactly), and a vertex at each fingertip skinned fully to its distal joint.
HandMesh MakeStandinMesh(Hand hand);

// Writes the stand-in files (compressed and full mesh, both hands) into `dir`:
// handrig_standin_{right,left}.npz and handrig_standin_mesh_{right,left}.npz. Bit-for-bit reproducible.
void WriteStandinFiles(const std::filesystem::path& dir);

}  // namespace handrig
