#include "core/hand_model_standin.h"

#include <Eigen/Core>
#include <Eigen/SVD>

#include <cmath>
#include <numbers>

#include "core/error.h"

namespace handrig {

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// Mean adult dimensions (mm), Buryanov & Kotiuk 2010 (radiographic bone lengths); the last finger
// segment adds the soft tissue beyond the distal phalanx so the tip is the finger's end.
struct Finger {
  double metacarpal;      // bone length; the wrist-to-MCP distance adds the carpal offset
  double carpal_offset;   // wrist joint centre to the metacarpal base along the finger
  double proximal, middle, distal_and_tip;
  double mcp_z;           // across the palm (thumb side is -z on the right hand)
  double mcp_y;           // the dorsal arch of the MCP row
  double angle;           // finger direction in the x-z plane, degrees from +x towards +z
};
// Index, middle, ring, little (MANO finger order is index, middle, pinky, ring; handled below).
constexpr Finger kFingers[4] = {
    {68.12, 17.0, 39.78, 22.38, 15.82 + 3.84, -25.0, 0.0, -6.0},
    {64.60, 21.0, 44.63, 26.33, 17.40 + 3.95, -6.0, 1.0, -1.0},
    {58.00, 22.0, 41.37, 25.65, 17.30 + 3.95, 12.0, -1.0, 4.0},
    {53.69, 22.0, 32.57, 18.11, 15.96 + 3.73, 28.0, -4.0, 10.0},
};
// Thumb: CMC position (mm) and the direction of each segment (angle towards -z from +x in the palm
// plane, and tilt towards the palm, -y), lengths metacarpal, proximal, distal + tip.
constexpr double kThumbCmc[3] = {22.0, -10.0, -18.0};
constexpr double kThumbLengths[3] = {46.22, 31.57, 21.67 + 5.67};
constexpr double kThumbAngle[3] = {45.0, 32.0, 25.0};
constexpr double kThumbTilt[3] = {25.0, 15.0, 10.0};

// Population standard deviations of the factors (fractions, or mm / degrees for the thumb placement),
// from the spread of the published surface lengths and breadths once overall size is taken out.
constexpr double kSizeSd = 0.065, kBreadthSd = 0.045, kPalmLengthSd = 0.035, kThumbLengthSd = 0.05;
constexpr double kFingerLengthSd[4] = {0.04, 0.04, 0.04, 0.045};
constexpr double kThumbBaseSd = 3.0, kThumbAbductionSd = 5.0;

// MANO joint rows of each finger's three joints and its tip row (MANO-21).
constexpr int kManoFingerRows[4][4] = {{1, 2, 3, 17}, {4, 5, 6, 18}, {10, 11, 12, 19}, {7, 8, 9, 20}};
constexpr int kManoThumbRows[4] = {13, 14, 15, 16};

void Put(std::array<double, kModelCoords>& out, int row, const Eigen::Vector3d& p_mm) {
  for (int a = 0; a < 3; ++a) out[row * 3 + a] = p_mm[a] * 1e-3;
}

}  // namespace

std::array<double, kModelCoords> StandinJoints(const std::array<double, kStandinFactors>& f) {
  auto F = [&](StandinFactor k) { return f[static_cast<int>(k)]; };
  const double scale = 1.0 + kSizeSd * F(StandinFactor::kSize);
  const double breadth = 1.0 + kBreadthSd * F(StandinFactor::kPalmBreadth);
  const double palm_length = 1.0 + kPalmLengthSd * F(StandinFactor::kPalmLength);
  std::array<double, kModelCoords> out{};
  Put(out, 0, Eigen::Vector3d::Zero());
  for (int i = 0; i < 4; ++i) {
    const Finger& fg = kFingers[i];
    const double length = 1.0 + kFingerLengthSd[i] * f[static_cast<int>(StandinFactor::kIndexLength) + i];
    const double z = fg.mcp_z * breadth;
    const double y = fg.mcp_y;
    const double reach = (fg.metacarpal + fg.carpal_offset) * palm_length;
    Eigen::Vector3d p(std::sqrt(reach * reach - z * z - y * y), y, z);
    const Eigen::Vector3d dir(std::cos(fg.angle * kDeg), 0.0, std::sin(fg.angle * kDeg));
    Put(out, kManoFingerRows[i][0], p * scale);
    const double segments[3] = {fg.proximal, fg.middle, fg.distal_and_tip};
    for (int s = 0; s < 3; ++s) {
      p += dir * segments[s] * length;
      Put(out, kManoFingerRows[i][s + 1], p * scale);
    }
  }
  const double thumb_length = 1.0 + kThumbLengthSd * F(StandinFactor::kThumbLength);
  const double thumb_shift = kThumbBaseSd * F(StandinFactor::kThumbBase);
  const double thumb_abduction = kThumbAbductionSd * F(StandinFactor::kThumbAbduction);
  Eigen::Vector3d p(kThumbCmc[0] * palm_length + thumb_shift, kThumbCmc[1], kThumbCmc[2] * breadth);
  Put(out, kManoThumbRows[0], p * scale);
  for (int s = 0; s < 3; ++s) {
    const double angle = (kThumbAngle[s] + thumb_abduction) * kDeg;
    const double tilt = kThumbTilt[s] * kDeg;
    const Eigen::Vector3d dir(std::cos(tilt) * std::cos(angle), -std::sin(tilt), -std::cos(tilt) * std::sin(angle));
    p += dir * kThumbLengths[s] * thumb_length;
    Put(out, kManoThumbRows[s + 1], p * scale);
  }
  return out;
}

HandModel MakeStandinModel(Hand hand) {
  HandModel model;
  model.name = "handrig-standin-right";
  model.hand = Hand::kRight;
  model.rest = StandinJoints({});
  // Jacobian of the joints with respect to the factors (central differences; the map is smooth and
  // nearly linear over ±1 sd), then its SVD: D = U Σ Vᵀ, basis = U Σ.
  Eigen::Matrix<double, kModelCoords, kStandinFactors> D;
  constexpr double h = 1e-4;
  for (int k = 0; k < kStandinFactors; ++k) {
    std::array<double, kStandinFactors> plus{}, minus{};
    plus[k] = h;
    minus[k] = -h;
    const auto jp = StandinJoints(plus);
    const auto jm = StandinJoints(minus);
    for (int i = 0; i < kModelCoords; ++i) D(i, k) = (jp[i] - jm[i]) / (2 * h);
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(D, Eigen::ComputeThinU);
  const Eigen::MatrixXd U = svd.matrixU();
  const Eigen::VectorXd sigma = svd.singularValues();
  HR_CHECK(sigma[kStandinBetas - 1] > 1e-6, "stand-in shape factors are degenerate");
  model.num_betas = kStandinBetas;
  model.shape_basis.assign(static_cast<size_t>(kModelCoords) * kStandinBetas, 0.0);
  for (int b = 0; b < kStandinBetas; ++b) {
    // Sign: the entry of largest magnitude is positive, so the basis is reproducible.
    Eigen::Index arg = 0;
    U.col(b).cwiseAbs().maxCoeff(&arg);
    const double sign = U(arg, b) < 0 ? -1.0 : 1.0;
    for (int i = 0; i < kModelCoords; ++i) model.shape_basis[i * kStandinBetas + b] = sign * U(i, b) * sigma[b];
  }
  model.Validate("stand-in model");
  return hand == Hand::kRight ? model : MirrorHandModel(model);
}

}  // namespace handrig
