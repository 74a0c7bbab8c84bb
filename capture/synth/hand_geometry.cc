#include "capture/synth/hand_geometry.h"

#include <algorithm>
#include <limits>

namespace handrig {

namespace {

struct CapsuleSpec {
  int a, b;       // hand joints; b < 0: the midpoint of joints -b-1 and -b-1+4 (palm fill between MCPs)
  double radius;  // metres
};

// Finger radii taper from the proximal phalanx (about 19 mm wide) to the distal one (about 15 mm); the palm is
// about 26 mm thick.
constexpr CapsuleSpec kSpecs[] = {
    {0, 1, 0.0125},  {1, 2, 0.0115},  {2, 3, 0.0100},  {3, 4, 0.0088},                     // thumb
    {0, 5, 0.0125},  {5, 6, 0.0095},  {6, 7, 0.0085},  {7, 8, 0.0076},                     // index
    {0, 9, 0.0130},  {9, 10, 0.0098}, {10, 11, 0.0088}, {11, 12, 0.0078},                  // middle
    {0, 13, 0.0125}, {13, 14, 0.0093}, {14, 15, 0.0083}, {15, 16, 0.0074},                 // ring
    {0, 17, 0.0115}, {17, 18, 0.0085}, {18, 19, 0.0076}, {19, 20, 0.0068},                 // pinky
    {5, 9, 0.0105},  {9, 13, 0.0105}, {13, 17, 0.0100}, {1, 5, 0.0115},                    // knuckles, thenar
    {0, -6, 0.0128}, {0, -10, 0.0128}, {0, -14, 0.0122},                                   // palm fill
};

}  // namespace

double JointRadius(int j) {
  static const double kRadius[kJointsPerHand] = {0.0125, 0.0120, 0.0110, 0.0094, 0.0080, 0.0100, 0.0090,
                                                 0.0080, 0.0072, 0.0100, 0.0093, 0.0083, 0.0074, 0.0098,
                                                 0.0088, 0.0079, 0.0070, 0.0090, 0.0080, 0.0072, 0.0064};
  return kRadius[j];
}

std::vector<Capsule> HandCapsules(const double* joints42) {
  std::vector<Capsule> out;
  out.reserve(2 * std::size(kSpecs));
  for (int h = 0; h < kHands; ++h) {
    const double* J = joints42 + h * kJointsPerHand * 3;
    auto P = [&](int j) { return Eigen::Vector3d(J[j * 3], J[j * 3 + 1], J[j * 3 + 2]); };
    for (const auto& s : kSpecs) {
      Capsule c;
      c.hand = h;
      c.radius = s.radius;
      c.a = P(s.a);
      c.joint_mask = 1u << s.a;
      if (s.b >= 0) {
        c.b = P(s.b);
        c.joint_mask |= 1u << s.b;
      } else {
        const int m0 = -s.b - 1, m1 = m0 + 4;
        c.b = 0.5 * (P(m0) + P(m1));
        c.joint_mask |= (1u << m0) | (1u << m1);
      }
      out.push_back(c);
    }
  }
  return out;
}

double SegmentDistance(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& q0,
                       const Eigen::Vector3d& q1) {
  // Closest points of two segments (Ericson, Real-Time Collision Detection 5.1.9).
  const Eigen::Vector3d d1 = p1 - p0, d2 = q1 - q0, r = p0 - q0;
  const double a = d1.squaredNorm(), e = d2.squaredNorm(), f = d2.dot(r);
  double s = 0, t = 0;
  constexpr double kEps = 1e-14;
  if (a <= kEps && e <= kEps) return r.norm();
  if (a <= kEps) {
    t = std::clamp(f / e, 0.0, 1.0);
  } else {
    const double c = d1.dot(r);
    if (e <= kEps) {
      s = std::clamp(-c / a, 0.0, 1.0);
    } else {
      const double b = d1.dot(d2), denom = a * e - b * b;
      s = denom > kEps ? std::clamp((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
      t = (b * s + f) / e;
      if (t < 0) {
        t = 0;
        s = std::clamp(-c / a, 0.0, 1.0);
      } else if (t > 1) {
        t = 1;
        s = std::clamp((b - c) / a, 0.0, 1.0);
      }
    }
  }
  return ((p0 + s * d1) - (q0 + t * d2)).norm();
}

std::optional<double> IntersectCapsule(const Eigen::Vector3d& ro, const Eigen::Vector3d& rd, const Capsule& c) {
  // Ray against the cylinder body, then the cap spheres (after Inigo Quilez's capsule intersector).
  const Eigen::Vector3d ba = c.b - c.a, oa = ro - c.a;
  const double baba = ba.dot(ba), bard = ba.dot(rd), baoa = ba.dot(oa), rdoa = rd.dot(oa), oaoa = oa.dot(oa);
  const double r2 = c.radius * c.radius;
  const double qa = baba - bard * bard;
  double best = std::numeric_limits<double>::infinity();
  if (qa > 1e-12 * std::max(baba, 1e-12)) {
    const double qb = baba * rdoa - baoa * bard;
    const double qc = baba * oaoa - baoa * baoa - r2 * baba;
    const double h = qb * qb - qa * qc;
    if (h < 0) return std::nullopt;  // misses the infinite cylinder, hence the capsule
    const double t = (-qb - std::sqrt(h)) / qa;
    const double y = baoa + t * bard;
    if (y > 0 && y < baba && t > 0) return t;
  }
  // Caps: nearest hit on either end sphere.
  for (const Eigen::Vector3d* centre : {&c.a, &c.b}) {
    const Eigen::Vector3d oc = ro - *centre;
    const double b = rd.dot(oc), cc = oc.dot(oc) - r2;
    const double h = b * b - cc;
    if (h < 0) continue;
    const double t = -b - std::sqrt(h);
    if (t > 0 && t < best) best = t;
  }
  if (std::isfinite(best)) return best;
  return std::nullopt;
}

double HandGap(const std::vector<Capsule>& capsules) {
  double gap = std::numeric_limits<double>::infinity();
  for (const auto& p : capsules) {
    if (p.hand != 0) continue;
    for (const auto& q : capsules) {
      if (q.hand != 1) continue;
      gap = std::min(gap, SegmentDistance(p.a, p.b, q.a, q.b) - p.radius - q.radius);
    }
  }
  return gap;
}

}  // namespace handrig
