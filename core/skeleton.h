// Hand skeleton: 21 joints per hand in Mediapipe order, the 42-joint frame layout, and index maps
// to MANO-21 and InterHand2.6M order. The only place these tables live.
#pragma once

#include <array>
#include <string_view>

namespace handrig {

inline constexpr int kJointsPerHand = 21;
inline constexpr int kHands = 2;
inline constexpr int kFrameJoints = kJointsPerHand * kHands;  // left 0-20, right 21-41
inline constexpr int kManoJoints = 16;                       // articulated MANO joints

enum class Hand : int { kLeft = 0, kRight = 1 };

// Mediapipe order (the project's canonical per-hand order).
enum class Joint : int {
  kWrist = 0,
  kThumbCmc, kThumbMcp, kThumbIp, kThumbTip,
  kIndexMcp, kIndexPip, kIndexDip, kIndexTip,
  kMiddleMcp, kMiddlePip, kMiddleDip, kMiddleTip,
  kRingMcp, kRingPip, kRingDip, kRingTip,
  kPinkyMcp, kPinkyPip, kPinkyDip, kPinkyTip,
};

constexpr int Index(Joint j) { return static_cast<int>(j); }
// Index of a hand's joint in the 42-joint frame layout.
constexpr int FrameIndex(Hand hand, Joint j) { return static_cast<int>(hand) * kJointsPerHand + Index(j); }

// Mediapipe names ("WRIST", "THUMB_CMC", ...).
std::string_view JointName(Joint j);
// The seed annotation tool's names ("wrist", "thumb0", ..., "pinky3").
std::string_view JointShortName(Joint j);
std::string_view HandName(Hand h);  // "left" / "right"

// Parent of each joint (Mediapipe order); the wrist's parent is -1.
inline constexpr std::array<int, kJointsPerHand> kJointParent = {
    -1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19};

// The 20 bones (parent, child) of one hand.
struct Bone {
  int parent;
  int child;
};
std::array<Bone, kJointsPerHand - 1> Bones();

// Index maps, dst[i] = src[map[i]] (../shared/reference/joints.md).
inline constexpr std::array<int, 21> kMediapipeFromMano21 = {0,  13, 14, 15, 16, 1,  2, 3, 17, 4, 5,
                                                             6,  18, 10, 11, 12, 19, 7, 8, 9,  20};
inline constexpr std::array<int, 21> kMano21FromMediapipe = {0,  5,  6,  7, 9, 10, 11, 17, 18, 19, 13,
                                                             14, 15, 1,  2, 3, 4,  8,  12, 16, 20};
inline constexpr std::array<int, 21> kInterHandFromMediapipe = {4,  3,  2,  1,  8,  7,  6,  5,  12, 11, 10,
                                                                9,  16, 15, 14, 13, 20, 19, 18, 17, 0};
inline constexpr std::array<int, 21> kMediapipeFromInterHand = {20, 3,  2,  1,  0,  7,  6,  5,  4,  11, 10,
                                                                9,  8,  15, 14, 13, 12, 19, 18, 17, 16};
// MANO's 16-joint kinematic tree (MANO order: wrist, index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3).
inline constexpr std::array<int, kManoJoints> kManoParent = {-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14};

// Applies an index map: dst[i] = src[map[i]].
template <typename T, size_t N>
std::array<T, N> Remap(const std::array<T, N>& src, const std::array<int, N>& map) {
  std::array<T, N> dst{};
  for (size_t i = 0; i < N; ++i) dst[i] = src[map[i]];
  return dst;
}

// InterHand2.6M's 42-joint layout puts the right hand first; ours puts the left first.
// Maps our frame index -> InterHand2.6M frame index.
int InterHandFrameIndexOf(int our_frame_index);

}  // namespace handrig
