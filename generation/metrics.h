// Evaluation metrics of generated two-hand motion (docs/generation.md, Evaluation): FID and Diversity on
// feature vectors, penetration depth on the full-mesh hand model, nearest-neighbour distance to the training
// set, in-betweening keyframe error and trajectory adherence on joints.
#pragma once

#include <ATen/core/Tensor.h>

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "core/catalog.h"
#include "core/hand_mesh.h"

namespace handrig {

// Mean and covariance (unbiased, float64) of feature vectors [N, D], N >= 2.
struct FeatureStats {
  at::Tensor mean;  // [D] float64
  at::Tensor cov;   // [D, D] float64
};
FeatureStats ComputeFeatureStats(const at::Tensor& features);

// Fréchet distance ‖μ1−μ2‖² + Tr(Σ1 + Σ2 − 2(Σ1Σ2)^½), in float64; Tr((Σ1Σ2)^½) = Σ √λ of the symmetric
// Σ1^½ Σ2 Σ1^½ (both roots by eigendecomposition, negative round-off eigenvalues clamped to 0).
double FrechetDistance(const FeatureStats& a, const FeatureStats& b);
// FID of two feature sets [N1, D] and [N2, D].
double Fid(const at::Tensor& features_a, const at::Tensor& features_b);

// MDM's Diversity: the mean Euclidean distance between the features of `pairs` pairs of samples, both sides
// drawn uniformly with replacement from the N samples [N, D] with a seeded generator.
double Diversity(const at::Tensor& features, int pairs = 200, uint64_t seed = 0);

// Penetration of one frame: vertices of each hand's mesh inside the other hand's mesh.
struct FramePenetration {
  int vertices_inside = 0;  // both directions together
  double mean_depth_m = 0;  // φ = −min(SDF, 0) averaged over the vertices inside (0 when none)
  double max_depth_m = 0;
};

// Penetration over a set of frames: the paper's SDF measure is the mean depth over frames with penetration.
struct PenetrationStats {
  int64_t frames = 0;
  int64_t frames_penetrating = 0;
  double mean_depth_mm = 0;      // mean over penetrating frames of the frame's mean vertex depth
  double mean_max_depth_mm = 0;  // mean over penetrating frames of the frame's deepest vertex
  double share_penetrating() const { return frames > 0 ? double(frames_penetrating) / frames : 0.0; }
};

// The signed distance of points to a hand mesh (MANO layout, e.g. the full-mesh stand-in), posed per frame.
// The mesh's faces split into connected surface pieces (the stand-in: palm and finger tubes, the wrist
// disc); a point is inside a piece when its generalised winding number (the solid angle the piece's faces
// subtend, over 4π) exceeds 1/2 in magnitude, which holds for open tubes as well as for closed surfaces, and its depth
// is its distance to that piece's surface. The hand is the union of its pieces: depth = the largest.
class PenetrationMeter {
 public:
  PenetrationMeter(HandMesh left, HandMesh right);
  // The full-mesh stand-ins of core/hand_model_standin.h.
  static PenetrationMeter Standin();

  // Posed vertices (V × 3, metres) of one hand for its parameters.
  std::vector<double> Pose(Hand hand, const HandParams& params) const;
  // Penetration depth (metres, 0 outside) of each point [P × 3] in the posed mesh `vertices` of `hand`.
  std::vector<double> DepthInside(Hand hand, std::span<const double> vertices, std::span<const double> points) const;
  FramePenetration Frame(const std::array<HandParams, 2>& hands) const;
  PenetrationStats Frames(std::span<const std::array<HandParams, 2>> frames) const;

 private:
  struct Piece {
    std::vector<std::array<int, 3>> faces;
  };
  std::array<HandMesh, 2> meshes_;
  std::array<std::vector<Piece>, 2> pieces_;
};

// Per-sample nearest-neighbour distance to a reference set (memorisation check): for each sample [S, F, 42, 3]
// the smallest RMS joint distance (metres) to any reference window [W, F, 42, 3] (both in the same frame).
at::Tensor NearestNeighbourDistance(const at::Tensor& samples, const at::Tensor& reference);

// Mean joint distance (metres) of the samples [S, F, 42, 3] to the conditioning motion ([S, F, 42, 3] or
// [F, 42, 3]) over the given frames: in-betweening's kept keyframes.
double KeyframeError(const at::Tensor& samples, const at::Tensor& given, std::span<const int> frames);

// Trajectory adherence: how well samples [S, F, 42, 3] follow the conditioning motion's wrists (joints 0
// and 21) in its own world frame.
struct TrajectoryAdherence {
  double wrist_position_mm = 0;  // mean wrist distance over frames and both hands
  double wrist_velocity_mm = 0;  // mean per-frame wrist velocity difference (mm per frame)
};
TrajectoryAdherence TrajectoryError(const at::Tensor& samples, const at::Tensor& given);

}  // namespace handrig
