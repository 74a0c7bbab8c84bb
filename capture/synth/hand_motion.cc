#include "capture/synth/hand_motion.h"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>

#include "capture/synth/hand_geometry.h"
#include "core/error.h"

namespace handrig {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;
constexpr double kMaxKeyTurn = 60 * kDeg;        // largest change of a hand's orientation per key
constexpr double kMaxDirectionTurn = 95 * kDeg;  // largest change of the direction between the hands per key

// MANO joint (1..15) of each finger's proximal, middle and distal joint; finger order index, middle, ring,
// pinky, thumb.
constexpr int kFingerJoints[5][3] = {{1, 2, 3}, {4, 5, 6}, {10, 11, 12}, {7, 8, 9}, {13, 14, 15}};
// Mediapipe index of each MANO joint's child (the bone it rotates), for the abduction sign.
constexpr int kMediapipeChildOfMano[kManoJoints] = {9, 6, 7, 8, 10, 11, 12, 18, 19, 20, 14, 15, 16, 2, 3, 4};

Eigen::Vector3d Row(const HandModel& m, int row) {
  return {m.rest[row * 3], m.rest[row * 3 + 1], m.rest[row * 3 + 2]};
}

double SmootherStep(double s) {
  s = std::clamp(s, 0.0, 1.0);
  return s * s * s * (s * (6 * s - 15) + 10);
}

// A hand shape: per finger (index, middle, ring, pinky, thumb) proximal flexion, middle, distal, abduction,
// in degrees. The thumb's first joint also opposes (flexion towards the palm) with `abduction` spreading.
struct Shape {
  double f[5][4];
};

// A shape library covering what the categories use.
enum ShapeId {
  kFlat, kSpread, kRelaxed, kFist, kPoint, kVee, kYou, kEll, kOk, kO, kC, kTable, kClaw, kThumbUp, kThree,
  kPinch, kHook, kNumShapes
};

Shape MakeShape(ShapeId id) {
  auto finger = [](double mcp, double pip, double dip, double abd) { return std::array<double, 4>{mcp, pip, dip, abd}; };
  const auto straight = finger(0, 0, 0, 0);
  const auto curled = finger(85, 100, 60, 0);
  const auto relaxed = finger(20, 30, 15, 0);
  std::array<std::array<double, 4>, 5> f{};
  auto set = [&](std::array<double, 4> i, std::array<double, 4> m, std::array<double, 4> r, std::array<double, 4> p,
                 std::array<double, 4> t) { f = {i, m, r, p, t}; };
  switch (id) {
    case kFlat: set(straight, straight, straight, straight, finger(0, 0, 0, 0)); break;
    case kSpread: set(finger(0, 0, 0, 14), finger(0, 0, 0, 2), finger(0, 0, 0, 8), finger(0, 0, 0, 18),
                      finger(5, 0, 0, 35)); break;
    case kRelaxed: set(relaxed, finger(24, 34, 16, 0), finger(27, 36, 18, 0), finger(30, 38, 20, 0),
                       finger(12, 10, 10, 15)); break;
    case kFist: set(curled, curled, curled, curled, finger(40, 40, 35, 5)); break;
    case kPoint: set(straight, curled, curled, curled, finger(45, 35, 30, 0)); break;
    case kVee: set(finger(0, 0, 0, 12), finger(0, 0, 0, 10), curled, curled, finger(45, 35, 30, 0)); break;
    case kYou: set(curled, curled, curled, finger(0, 0, 0, 15), finger(0, 0, 0, 40)); break;
    case kEll: set(straight, curled, curled, curled, finger(0, 0, 0, 40)); break;
    case kOk: set(finger(45, 60, 35, 0), finger(5, 5, 5, 3), finger(8, 8, 5, 6), finger(10, 10, 5, 12),
                  finger(45, 25, 25, 5)); break;
    case kO: set(finger(45, 60, 35, 0), finger(45, 60, 35, 0), finger(45, 60, 35, 0), finger(45, 60, 35, 0),
                 finger(45, 25, 25, 5)); break;
    case kC: set(finger(30, 45, 30, 0), finger(30, 45, 30, 0), finger(30, 45, 30, 0), finger(30, 45, 30, 0),
                 finger(15, 15, 15, 30)); break;
    case kTable: set(finger(85, 0, 0, 0), finger(85, 0, 0, 0), finger(85, 0, 0, 0), finger(85, 0, 0, 0),
                     finger(0, 0, 0, 40)); break;
    case kClaw: set(finger(0, 90, 70, 5), finger(0, 90, 70, 0), finger(0, 90, 70, 5), finger(0, 90, 70, 10),
                    finger(20, 40, 40, 15)); break;
    case kThumbUp: set(curled, curled, curled, curled, finger(-10, 0, 0, 10)); break;
    case kThree: set(finger(0, 0, 0, 10), finger(0, 0, 0, 0), finger(0, 0, 0, 8), curled, finger(40, 35, 30, 0)); break;
    case kPinch: set(finger(35, 40, 20, 0), finger(20, 25, 10, 0), finger(22, 28, 12, 0), finger(25, 30, 15, 0),
                     finger(40, 20, 25, 0)); break;
    case kHook: set(finger(0, 95, 80, 0), finger(0, 95, 80, 0), curled, curled, finger(30, 30, 30, 10)); break;
    default: HR_CHECK(false, "shape id {}", static_cast<int>(id));
  }
  Shape s;
  for (int i = 0; i < 5; ++i)
    for (int k = 0; k < 4; ++k) s.f[i][k] = f[i][k];
  return s;
}

HandAngles ShapeAngles(const Shape& s) {
  HandAngles a{};
  for (int fi = 0; fi < 5; ++fi) {
    const int* j = kFingerJoints[fi];
    a[j[0] - 1].flexion = s.f[fi][0] * kDeg;
    a[j[0] - 1].abduction = s.f[fi][3] * kDeg;
    a[j[1] - 1].flexion = s.f[fi][1] * kDeg;
    a[j[2] - 1].flexion = s.f[fi][2] * kDeg;
  }
  return a;
}

HandAngles Clamp(HandAngles a, double margin = 0) {
  const auto& limits = HandJointLimits();
  for (int j = 0; j < kManoJoints - 1; ++j) {
    a[j].flexion = std::clamp(a[j].flexion, limits[j].min.flexion + margin, limits[j].max.flexion - margin);
    a[j].abduction = std::clamp(a[j].abduction, limits[j].min.abduction + margin, limits[j].max.abduction - margin);
    a[j].twist = std::clamp(a[j].twist, limits[j].min.twist + margin, limits[j].max.twist - margin);
  }
  return a;
}

HandAngles Perturb(HandAngles a, SynthRandom& rng, double sigma_rad) {
  for (auto& j : a) {
    j.flexion += sigma_rad * rng.Normal();
    j.abduction += 0.4 * sigma_rad * rng.Normal();
    j.twist += 0.2 * sigma_rad * rng.Normal();
  }
  return Clamp(a, 1 * kDeg);
}

HandAngles RandomAngles(SynthRandom& rng) {
  HandAngles a{};
  const auto& limits = HandJointLimits();
  for (int j = 0; j < kManoJoints - 1; ++j) {
    a[j].flexion = rng.Uniform(limits[j].min.flexion, limits[j].max.flexion);
    a[j].abduction = rng.Uniform(limits[j].min.abduction, limits[j].max.abduction) * 0.7;
    a[j].twist = rng.Uniform(limits[j].min.twist, limits[j].max.twist) * 0.5;
  }
  return Clamp(a, 1 * kDeg);
}

HandAngles Mix(const HandAngles& a, const HandAngles& b, double w) {
  HandAngles out;
  for (int j = 0; j < kManoJoints - 1; ++j) {
    out[j].flexion = a[j].flexion + w * (b[j].flexion - a[j].flexion);
    out[j].abduction = a[j].abduction + w * (b[j].abduction - a[j].abduction);
    out[j].twist = a[j].twist + w * (b[j].twist - a[j].twist);
  }
  return out;
}

// An orientation from the direction the fingers point and the direction the palm faces (world frame).
Eigen::Quaterniond PalmFrame(const Eigen::Vector3d& fingers, const Eigen::Vector3d& palm) {
  const Eigen::Vector3d f = fingers.normalized();
  Eigen::Vector3d n = palm - palm.dot(f) * f;
  if (n.norm() < 1e-6) n = f.unitOrthogonal();
  n.normalize();
  Eigen::Matrix3d m;
  m.col(0) = f;
  m.col(1) = n.cross(f);
  m.col(2) = n;
  return Eigen::Quaterniond(m).normalized();
}

// Keyframes of one sequence: a time, per hand a shape and an orientation, the direction from the left to the
// right palm centre, the pair's centre and the target surface gap (0 = touching).
struct Key {
  double frame = 0;
  std::array<HandAngles, 2> angles;
  std::array<Eigen::Quaterniond, 2> orientation;  // world_from_palm frame (fingers, side, palm normal)
  Eigen::Vector3d direction{1, 0, 0};             // left palm centre -> right palm centre, unit
  Eigen::Vector3d centre{0, 0, 0};                // offset of the pair's midpoint from the volume centre
  double gap_m = 0.02;
};

// World directions of the subject: x to the subject's right, y forward (away from the chest), z up.
const Eigen::Vector3d kRight(1, 0, 0), kForward(0, 1, 0), kUp(0, 0, 1);

struct CategorySpec {
  double key_spacing_s;     // time between keyframes
  double contact_prob;      // share of keys in contact
  double shape_sigma_deg;   // perturbation of library shapes
  double orient_sigma_deg;  // wobble of orientations
  double centre_spread_m;   // how far the pair's centre wanders
  std::vector<ShapeId> shapes;
};

CategorySpec SpecOf(MotionCategory c) {
  switch (c) {
    case MotionCategory::kRandomInteraction:
      return {0.55, 0.55, 10, 35, 0.06, {kRelaxed, kFist, kSpread, kClaw, kC, kPinch, kHook, kFlat}};
    case MotionCategory::kDailyCommunication:
      return {0.70, 0.45, 6, 15, 0.05, {kRelaxed, kFlat, kSpread, kPoint, kThumbUp, kOk, kThree, kVee, kC}};
    case MotionCategory::kFingerTutting:
      return {0.50, 0.60, 3, 4, 0.04, {kFlat, kTable, kEll, kPoint, kVee, kHook, kClaw}};
    case MotionCategory::kSignLanguage:
      return {0.45, 0.50, 5, 10, 0.05, {kFist, kFlat, kC, kO, kPoint, kVee, kYou, kEll, kSpread, kThree, kOk}};
  }
  HR_CHECK(false, "category {}", static_cast<int>(c));
  return {};
}

Eigen::Quaterniond Wobble(const Eigen::Quaterniond& q, SynthRandom& rng, double sigma_deg) {
  const Eigen::Vector3d axis = rng.UnitVector();
  return (Eigen::AngleAxisd(sigma_deg * kDeg * rng.Normal(), axis) * q).normalized();
}

// Orientations and directions that make each category's look: palms facing each other, stacked, one in front of
// the other, and crossed over (the right hand on the subject's left).
void PlanKey(MotionCategory category, bool cross, SynthRandom& rng, const CategorySpec& spec,
             Key* key) {
  auto shape = [&]() {
    const ShapeId id = spec.shapes[rng.Index(static_cast<int>(spec.shapes.size()))];
    return Perturb(ShapeAngles(MakeShape(id)), rng, spec.shape_sigma_deg * kDeg);
  };
  key->angles = {shape(), shape()};
  // Default: the hands in front of the chest, fingers forward-up, palms facing each other.
  Eigen::Vector3d fl = (kForward + 0.6 * kUp).normalized(), fr = fl;
  Eigen::Vector3d nl = kRight, nr = -kRight;
  Eigen::Vector3d dir = kRight;
  switch (category) {
    case MotionCategory::kRandomInteraction: {
      fl = (rng.UnitVector() + 0.8 * kForward).normalized();
      fr = (rng.UnitVector() + 0.8 * kForward).normalized();
      nl = rng.UnitVector();
      nr = rng.UnitVector();
      dir = (rng.UnitVector() + 0.9 * kRight).normalized();
      if (rng.Bernoulli(0.5)) key->angles[rng.Index(2)] = RandomAngles(rng);
      break;
    }
    case MotionCategory::kDailyCommunication: {
      const int gesture = rng.Index(4);
      if (gesture == 0) {  // counting on the other hand's fingers
        fl = (kForward + kUp).normalized();
        nl = (-kForward + 0.3 * kRight).normalized();
        fr = (kForward - 0.2 * kRight).normalized();
        nr = -kUp;
        key->angles[1] = Perturb(ShapeAngles(MakeShape(kPoint)), rng, 4 * kDeg);
        dir = (kRight + 0.5 * kUp - 0.6 * kForward).normalized();
      } else if (gesture == 1) {  // palms up, explaining
        fl = (kForward + 0.3 * kRight).normalized();
        fr = (kForward - 0.3 * kRight).normalized();
        nl = kUp;
        nr = kUp;
        dir = kRight;
      } else if (gesture == 2) {  // steepled or clasped hands
        fl = (kUp + 0.5 * kForward).normalized();
        fr = fl;
        nl = kRight;
        nr = -kRight;
        key->angles[0] = Perturb(ShapeAngles(MakeShape(kRelaxed)), rng, 5 * kDeg);
        key->angles[1] = key->angles[0];
        dir = kRight;
      } else {  // one hand on the back of the other
        fl = (kForward + 0.2 * kRight).normalized();
        fr = (kForward - 0.2 * kRight).normalized();
        nl = -kUp;
        nr = -kUp;
        dir = (kUp + 0.4 * kRight).normalized();
      }
      break;
    }
    case MotionCategory::kFingerTutting: {
      // Geometric figures: fingers at right angles, hands rotated in steps of 90 degrees in front of the face.
      const int figure = rng.Index(4);
      const Eigen::Vector3d axes[3] = {kRight, kUp, kForward};
      const Eigen::Vector3d a = axes[rng.Index(3)] * (rng.Bernoulli(0.5) ? 1.0 : -1.0);
      fl = figure % 2 == 0 ? kUp : (kUp + kForward).normalized();
      fr = figure < 2 ? -kRight : kUp;
      nl = a.cross(fl).norm() > 0.5 ? a.cross(fl).normalized() : kRight;
      nr = (-nl).cross(fr).norm() > 0.1 ? -nl : kForward;
      dir = figure == 3 ? (kRight + kUp).normalized() : (figure == 2 ? kUp : kRight);
      key->centre += Eigen::Vector3d(0, 0, 0.06);
      break;
    }
    case MotionCategory::kSignLanguage: {
      // The passive (left) hand holds a flat or fist base; the dominant hand signs on it or next to it.
      key->angles[0] = Perturb(ShapeAngles(MakeShape(rng.Bernoulli(0.6) ? kFlat : kFist)), rng, 3 * kDeg);
      fl = (kForward + 0.5 * kRight).normalized();
      nl = rng.Bernoulli(0.6) ? kUp : (kRight + kUp).normalized();
      fr = (kForward - 0.3 * kRight + 0.4 * kUp).normalized();
      nr = rng.Bernoulli(0.5) ? -kUp : (-kRight - 0.5 * kUp).normalized();
      dir = (kUp + (rng.Uniform() - 0.3) * kRight + 0.3 * rng.Normal() * kForward).normalized();
      break;
    }
  }
  if (cross) {
    // The right hand passes over to the subject's left, one hand in front of / above the other.
    const double depth = rng.Bernoulli(0.5) ? 1.0 : -1.0;
    dir = (-0.75 * kRight + depth * 0.55 * kForward + 0.35 * kUp).normalized();
  }
  key->orientation = {Wobble(PalmFrame(fl, nl), rng, spec.orient_sigma_deg),
                      Wobble(PalmFrame(fr, nr), rng, spec.orient_sigma_deg)};
  key->direction = dir;
  key->centre += spec.centre_spread_m * Eigen::Vector3d(rng.Normal(), 0.5 * rng.Normal(), 0.7 * rng.Normal());
}

// Low-frequency wobble: a uniform cubic B-spline through random control points (C2, bounded by them).
class Wobbler {
 public:
  Wobbler(SynthRandom& rng, int frames, double spacing_frames, int dims, double sigma)
      : spacing_(spacing_frames), dims_(dims) {
    const int n = static_cast<int>(frames / spacing_frames) + 4;
    control_.resize(static_cast<size_t>(n) * dims);
    for (auto& c : control_) c = sigma * rng.Normal();
    count_ = n;
  }
  double At(double frame, int dim) const {
    const double u = frame / spacing_ + 1.0;
    const int i = static_cast<int>(std::floor(u));
    const double s = u - i;
    const double b0 = (1 - s) * (1 - s) * (1 - s) / 6, b1 = (3 * s * s * s - 6 * s * s + 4) / 6,
                 b2 = (-3 * s * s * s + 3 * s * s + 3 * s + 1) / 6, b3 = s * s * s / 6;
    auto c = [&](int k) { return control_[static_cast<size_t>(std::clamp(k, 0, count_ - 1)) * dims_ + dim]; };
    return b0 * c(i - 1) + b1 * c(i) + b2 * c(i + 1) + b3 * c(i + 2);
  }

 private:
  double spacing_;
  int dims_;
  int count_ = 0;
  std::vector<double> control_;
};

Eigen::Vector3d PalmCentre(const double* hand21) {
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (int j : {0, 5, 9, 13, 17}) c += Eigen::Vector3d(hand21[j * 3], hand21[j * 3 + 1], hand21[j * 3 + 2]);
  return c / 5.0;
}

}  // namespace

std::string_view CategoryName(MotionCategory c) {
  switch (c) {
    case MotionCategory::kRandomInteraction: return "random_interaction";
    case MotionCategory::kDailyCommunication: return "daily_communication";
    case MotionCategory::kFingerTutting: return "finger_tutting";
    case MotionCategory::kSignLanguage: return "sign_language";
  }
  return "unknown";
}

MotionCategory ParseCategory(const std::string& name) {
  static const std::pair<const char*, MotionCategory> kNames[] = {
      {"random", MotionCategory::kRandomInteraction}, {"daily", MotionCategory::kDailyCommunication},
      {"tutting", MotionCategory::kFingerTutting},    {"sign", MotionCategory::kSignLanguage}};
  for (const auto& [short_name, c] : kNames)
    if (name == short_name || name == CategoryName(c)) return c;
  ThrowInput("--category: '{}' is not one of random_interaction, daily_communication, finger_tutting, sign_language "
             "(or random, daily, tutting, sign)", name);
}

const std::array<JointLimit, kManoJoints - 1>& HandJointLimits() {
  static const std::array<JointLimit, kManoJoints - 1> limits = [] {
    auto L = [](double f0, double f1, double a0, double a1, double t0, double t1) {
      return JointLimit{{f0 * kDeg, a0 * kDeg, t0 * kDeg}, {f1 * kDeg, a1 * kDeg, t1 * kDeg}};
    };
    const JointLimit mcp = L(-25, 95, -25, 25, -10, 10), pip = L(-5, 110, -5, 5, -5, 5),
                     dip = L(-10, 90, -5, 5, -5, 5);
    std::array<JointLimit, kManoJoints - 1> l{};
    for (int f = 0; f < 4; ++f) {
      l[kFingerJoints[f][0] - 1] = mcp;
      l[kFingerJoints[f][1] - 1] = pip;
      l[kFingerJoints[f][2] - 1] = dip;
    }
    l[13 - 1] = L(-25, 65, -45, 45, -35, 35);  // thumb CMC
    l[14 - 1] = L(-15, 70, -15, 15, -10, 10);  // thumb MCP
    l[15 - 1] = L(-25, 90, -5, 5, -5, 5);      // thumb IP
    return l;
  }();
  return limits;
}

HandPoseMapper::HandPoseMapper(const HandModel& model) {
  for (int j = 1; j < kManoJoints; ++j) {
    const JointAxes axes = RestJointAxes(model, j);
    Eigen::Vector3d flexion(axes.flexion.data()), abduction(axes.abduction.data()), twist(axes.twist.data());
    // Positive abduction spreads: the bone's child moves away from the middle finger (thumb: from the index).
    const Eigen::Vector3d joint = Row(model, j);
    const int child_mp = kMediapipeChildOfMano[j];
    const Eigen::Vector3d child = Row(model, kMediapipeFromMano21[child_mp]);
    const Eigen::Vector3d reference = (j >= 13) ? Row(model, 1) : Row(model, 4);  // index1 or middle1
    const Eigen::Vector3d moved = Eigen::AngleAxisd(0.1, abduction) * (child - joint) + joint;
    const Eigen::Vector3d away = (joint - reference) - (joint - reference).dot(twist) * twist;
    // The middle finger itself has no "away": spread it towards the ring finger side, as the others do.
    const Eigen::Vector3d away_dir = away.norm() > 1e-4 ? away : (Row(model, 10) - Row(model, 4));
    if ((moved - child).dot(away_dir) < 0) abduction = -abduction;
    Eigen::Matrix3d m;
    m.row(0) = flexion.transpose();
    m.row(1) = abduction.transpose();
    m.row(2) = twist.transpose();
    axes_[j - 1] = m;
  }
}

std::array<double, kHandPoseDims> HandPoseMapper::ToHandPose(const HandAngles& angles) const {
  std::array<double, kHandPoseDims> pose{};
  for (int j = 0; j < kManoJoints - 1; ++j) {
    const Eigen::Vector3d a(angles[j].flexion, angles[j].abduction, angles[j].twist);
    const Eigen::Vector3d aa = axes_[j].transpose() * a;
    for (int c = 0; c < 3; ++c) pose[j * 3 + c] = aa[c];
  }
  return pose;
}

HandAngles HandPoseMapper::FromHandPose(const double* hand_pose) const {
  HandAngles out;
  for (int j = 0; j < kManoJoints - 1; ++j) {
    const Eigen::Vector3d a = axes_[j] * Eigen::Vector3d(hand_pose[j * 3], hand_pose[j * 3 + 1], hand_pose[j * 3 + 2]);
    out[j] = {a[0], a[1], a[2]};
  }
  return out;
}

void MotionOptions::Check() const {
  if (frames < 2 || frames > 1000000) ThrowInput("--frames: {} is outside 2..1000000", frames);
  if (!(fps > 0 && fps <= 1000)) ThrowInput("--fps: {} must be in (0, 1000]", fps);
  if (!(shape_sigma >= 0 && shape_sigma <= 3)) ThrowInput("shape_sigma: {} must be in [0, 3]", shape_sigma);
  if (!centre.allFinite()) ThrowInput("motion centre must be finite");
}

TwoHandMotion MakeTwoHandMotion(const MotionOptions& o, const HandModel& left, const HandModel& right) {
  o.Check();
  HR_CHECK(left.hand == Hand::kLeft && right.hand == Hand::kRight, "models must be left then right");
  HR_CHECK(left.num_betas == right.num_betas, "left and right models differ in shape dimensions");
  const CategorySpec spec = SpecOf(o.category);
  SynthRandom rng(o.seed, 0x6d6f74696f6e ^ static_cast<uint64_t>(o.category));

  TwoHandMotion motion;
  motion.category = o.category;
  motion.fps = o.fps;
  motion.models = {left, right};
  motion.betas.resize(left.num_betas);
  for (auto& b : motion.betas) b = o.shape_sigma * std::clamp(rng.Normal(), -2.5, 2.5);

  // Keyframes: spacing from the category, at least 3 so a short take still moves, contacts and crosses.
  const double spacing = std::max(6.0, spec.key_spacing_s * o.fps);
  const int num_keys = std::max(3, static_cast<int>(std::ceil((o.frames - 1) / spacing)) + 1);
  const double key_step = (o.frames - 1) / double(num_keys - 1);
  // Where the mandatory contact and crossing happen: contact on the middle key, crossing on another one.
  const int contact_key = num_keys / 2;
  const int cross_key = num_keys >= 4 ? (contact_key + 1 + rng.Index(num_keys - contact_key - 1)) % num_keys
                                      : (contact_key + 1) % num_keys;
  std::vector<Key> keys(num_keys);
  for (int k = 0; k < num_keys; ++k) {
    keys[k].frame = k * key_step;
    PlanKey(o.category, k == cross_key || (num_keys > 8 && rng.Bernoulli(0.12)), rng, spec, &keys[k]);
    if (k > 0 && keys[k].direction.x() < -0.3 && keys[k - 1].direction.x() > -0.3) {
      // Crossing over: the key before has the hands one in front of (or above) the other, so the pair turns
      // through that instead of through each other.
      const double depth = keys[k].direction.y() >= 0 ? 1.0 : -1.0;
      keys[k - 1].direction = (0.1 * kRight + depth * 0.75 * kForward + 0.65 * kUp).normalized();
    }
    const bool contact = k == contact_key || k == cross_key || rng.Bernoulli(spec.contact_prob);
    keys[k].gap_m = contact ? rng.Uniform(0.0, 0.0015) : rng.Uniform(0.006, 0.05);
    if (k > 0) {
      // Never reverse the pair's direction between two keys (the palms would pass through one point): go over.
      if (keys[k].direction.dot(keys[k - 1].direction) < -0.3)
        keys[k].direction = (keys[k].direction + 1.5 * kUp).normalized();
      // Real hands turn by at most about a quarter turn between keys: limit the rotation from the previous key,
      // which also keeps the interpolation on the short way round.
      for (int h = 0; h < 2; ++h) {
        Eigen::Quaterniond& q = keys[k].orientation[h];
        const Eigen::Quaterniond& prev = keys[k - 1].orientation[h];
        if (q.dot(prev) < 0) q.coeffs() *= -1;
        const double angle = prev.angularDistance(q);
        if (angle > kMaxKeyTurn) q = prev.slerp(kMaxKeyTurn / angle, q).normalized();
      }
      const double turn = std::acos(std::clamp(keys[k].direction.dot(keys[k - 1].direction), -1.0, 1.0));
      if (turn > kMaxDirectionTurn) {
        const Eigen::Quaterniond from_to = Eigen::Quaterniond::FromTwoVectors(keys[k - 1].direction, keys[k].direction);
        keys[k].direction = (Eigen::Quaterniond::Identity().slerp(kMaxDirectionTurn / turn, from_to) * keys[k - 1].direction).normalized();
      }
    }
  }

  // The model's palm frame at rest (fingers, side, palm normal), so orientations can be given in world terms.
  std::array<Eigen::Quaterniond, 2> palm_from_model;
  std::array<HandPoseMapper, 2> mappers = {HandPoseMapper(left), HandPoseMapper(right)};
  for (int h = 0; h < 2; ++h) {
    const HandModel& m = motion.models[h];
    const JointAxes axes = RestJointAxes(m, 0);
    const Eigen::Vector3d twist(axes.twist.data());
    const Eigen::Vector3d wrist = Row(m, 0);
    Eigen::Vector3d normal = (Row(m, 1) - wrist).cross(Row(m, 7) - wrist);
    if (m.hand == Hand::kLeft) normal = -normal;
    // The palm frame of the model in model coordinates; global_orient = world_from_palm * palm_from_model.
    palm_from_model[h] = PalmFrame(twist, normal).conjugate();
  }

  // Wobble on top of the keys: finger angles, orientation and position, a few times slower than the keys.
  Wobbler finger_wobble(rng, o.frames, spacing * 0.8, 2 * 45, spec.shape_sigma_deg * 0.35 * kDeg);
  Wobbler orient_wobble(rng, o.frames, spacing * 1.3, 6, spec.orient_sigma_deg * 0.25 * kDeg);
  Wobbler centre_wobble(rng, o.frames, spacing * 1.5, 3, 0.2 * spec.centre_spread_m);

  motion.hands.resize(o.frames);
  motion.joints.resize(o.frames);
  // Pass 1: poses at zero translation, the pair's centre and direction, and per frame the largest separation of
  // the palm centres at which the surface gap is the target (the hands approach from outside and just touch).
  struct Placement {
    std::array<std::array<double, kJointsPerHand * 3>, 2> posed;
    Eigen::Vector3d centre, dir;
    double separation = 0;
  };
  std::vector<Placement> placements(o.frames);
  auto place = [&](const Placement& p, double separation, std::array<HandState, 2>* state,
                   std::array<double, kFrameJoints * 3>* joints) {
    for (int h = 0; h < 2; ++h) {
      const Eigen::Vector3d target = p.centre + (h == 0 ? -0.5 : 0.5) * separation * p.dir;
      const Eigen::Vector3d t = target - PalmCentre(p.posed[h].data());
      for (int c = 0; c < 3; ++c) (*state)[h].translation[c] = t[c];
      for (int j = 0; j < kJointsPerHand; ++j)
        for (int c = 0; c < 3; ++c) (*joints)[(h * kJointsPerHand + j) * 3 + c] = p.posed[h][j * 3 + c] + t[c];
    }
    return HandGap(HandCapsules(joints->data()));
  };
  for (int f = 0; f < o.frames; ++f) {
    const int k0 = std::min(num_keys - 2, static_cast<int>(f / key_step));
    const double w = SmootherStep((f - keys[k0].frame) / key_step);
    const Key& a = keys[k0];
    const Key& b = keys[k0 + 1];
    Placement& p = placements[f];
    std::array<HandState, 2>& state = motion.hands[f];
    for (int h = 0; h < 2; ++h) {
      HandAngles angles = Mix(a.angles[h], b.angles[h], w);
      for (int j = 0; j < kManoJoints - 1; ++j) {
        angles[j].flexion += finger_wobble.At(f, h * 45 + j * 3);
        angles[j].abduction += 0.5 * finger_wobble.At(f, h * 45 + j * 3 + 1);
        angles[j].twist += 0.2 * finger_wobble.At(f, h * 45 + j * 3 + 2);
      }
      state[h].hand_pose = mappers[h].ToHandPose(Clamp(angles));
      const Eigen::Vector3d wob(orient_wobble.At(f, h * 3), orient_wobble.At(f, h * 3 + 1), orient_wobble.At(f, h * 3 + 2));
      const Eigen::Quaterniond world_from_palm =
          Eigen::Quaterniond(Eigen::AngleAxisd(wob.norm(), wob.norm() > 1e-12 ? Eigen::Vector3d(wob.normalized())
                                                                                : Eigen::Vector3d::UnitX())) *
          a.orientation[h].slerp(w, b.orientation[h]);
      const Eigen::AngleAxisd global(world_from_palm * palm_from_model[h]);
      const Eigen::Vector3d g = global.angle() * global.axis();
      state[h].global_orient = {g[0], g[1], g[2]};
      const double zero[3] = {0, 0, 0};
      ForwardKinematics(motion.models[h], motion.betas.data(), state[h].global_orient.data(), state[h].hand_pose.data(),
                        zero, p.posed[h].data());
    }
    p.dir = (1 - w) * a.direction + w * b.direction;
    if (p.dir.norm() < 1e-3) p.dir = a.direction;
    p.dir.normalize();
    p.centre = o.centre + (1 - w) * a.centre + w * b.centre +
               Eigen::Vector3d(centre_wobble.At(f, 0), centre_wobble.At(f, 1), centre_wobble.At(f, 2));
    const double target_gap = (1 - w) * a.gap_m + w * b.gap_m;
    std::array<double, kFrameJoints * 3> joints;
    constexpr double kMax = 0.45;
    double lo = kMax;
    while (lo > 0.0 && place(p, lo, &state, &joints) > target_gap) lo -= 0.01;
    lo = std::max(lo, 0.0);
    double hi = std::min(lo + 0.01, kMax);
    for (int it = 0; it < 30; ++it) {
      const double mid = 0.5 * (lo + hi);
      if (place(p, mid, &state, &joints) > target_gap) hi = mid;
      else lo = mid;
    }
    p.separation = hi;
  }
  // Pass 2: the separation jumps where a new part of a hand comes into reach. Smooth it; where smoothing
  // brought the hands closer than the solution (they would overlap), add back a smooth bump covering the deficit.
  auto gauss = [&](const std::vector<double>& v, double sigma) {
    std::vector<double> out(v.size());
    const int reach = static_cast<int>(std::ceil(3 * sigma));
    for (int f = 0; f < o.frames; ++f) {
      double sum = 0, weight = 0;
      for (int g = std::max(0, f - reach); g <= std::min(o.frames - 1, f + reach); ++g) {
        const double wgt = std::exp(-0.5 * (g - f) * (g - f) / (sigma * sigma));
        sum += wgt * v[g];
        weight += wgt;
      }
      out[f] = sum / weight;
    }
    return out;
  };
  std::vector<double> separation(o.frames);
  for (int f = 0; f < o.frames; ++f) separation[f] = placements[f].separation;
  const std::vector<double> smoothed = gauss(separation, 1.5);
  std::vector<double> deficit(o.frames, 0.0);
  for (int f = 0; f < o.frames; ++f) {
    for (int g = std::max(0, f - 3); g <= std::min(o.frames - 1, f + 3); ++g)
      deficit[f] = std::max(deficit[f], separation[g] - smoothed[g]);
  }
  const std::vector<double> bump = gauss(deficit, 1.5);
  std::vector<double> smooth(o.frames);
  for (int f = 0; f < o.frames; ++f) smooth[f] = smoothed[f] + bump[f];
  for (int f = 0; f < o.frames; ++f) {
    std::array<double, kFrameJoints * 3> joints;
    place(placements[f], smooth[f], &motion.hands[f], &joints);
    // The stored joints are the model's forward kinematics of the stored parameters, exactly.
    for (int h = 0; h < 2; ++h) {
      const HandState& st = motion.hands[f][h];
      ForwardKinematics(motion.models[h], motion.betas.data(), st.global_orient.data(), st.hand_pose.data(),
                        st.translation.data(), joints.data() + h * kJointsPerHand * 3);
    }
    motion.joints[f] = joints;
  }
  return motion;
}

std::vector<InteractionFrame> MeasureInteraction(const TwoHandMotion& motion) {
  std::vector<InteractionFrame> out;
  out.reserve(motion.joints.size());
  for (const auto& J : motion.joints) {
    InteractionFrame f;
    double best = std::numeric_limits<double>::infinity();
    for (int i = 0; i < kJointsPerHand; ++i) {
      for (int j = 0; j < kJointsPerHand; ++j) {
        const double* p = &J[i * 3];
        const double* q = &J[(kJointsPerHand + j) * 3];
        best = std::min(best, std::sqrt((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]) +
                                        (p[2] - q[2]) * (p[2] - q[2])));
      }
    }
    f.closest_joint_m = best;
    f.surface_gap_m = HandGap(HandCapsules(J.data()));
    f.lateral_m = (PalmCentre(&J[kJointsPerHand * 3]) - PalmCentre(&J[0])).x();
    out.push_back(f);
  }
  return out;
}

InteractionSummary SummariseInteraction(const std::vector<InteractionFrame>& frames) {
  InteractionSummary s;
  if (frames.empty()) return s;
  std::vector<double> joint_mm, gap_mm;
  for (const auto& f : frames) {
    joint_mm.push_back(1000 * f.closest_joint_m);
    gap_mm.push_back(1000 * f.surface_gap_m);
  }
  auto quantile = [](std::vector<double> v, double q) {
    std::sort(v.begin(), v.end());
    return v[std::min(v.size() - 1, static_cast<size_t>(std::floor(q * (v.size() - 1) + 0.5)))];
  };
  s.closest_joint_min_mm = quantile(joint_mm, 0);
  s.closest_joint_median_mm = quantile(joint_mm, 0.5);
  s.closest_joint_p90_mm = quantile(joint_mm, 0.9);
  s.closest_joint_max_mm = quantile(joint_mm, 1);
  s.gap_min_mm = quantile(gap_mm, 0);
  s.gap_median_mm = quantile(gap_mm, 0.5);
  s.contact_share = std::count_if(gap_mm.begin(), gap_mm.end(), [](double g) { return g < 3.0; }) / double(frames.size());
  int side = 0;
  for (const auto& f : frames) {
    const int now = f.lateral_m > 0.01 ? 1 : (f.lateral_m < -0.01 ? -1 : 0);
    if (now != 0 && side != 0 && now != side) ++s.crossings;
    if (now != 0) side = now;
  }
  return s;
}

}  // namespace handrig
