#include "core/skeleton.h"

#include "core/error.h"

namespace handrig {

namespace {
constexpr std::array<std::string_view, kJointsPerHand> kNames = {
    "WRIST",          "THUMB_CMC",         "THUMB_MCP",         "THUMB_IP",         "THUMB_TIP",
    "INDEX_FINGER_MCP", "INDEX_FINGER_PIP",  "INDEX_FINGER_DIP",  "INDEX_FINGER_TIP", "MIDDLE_FINGER_MCP",
    "MIDDLE_FINGER_PIP", "MIDDLE_FINGER_DIP", "MIDDLE_FINGER_TIP", "RING_FINGER_MCP",  "RING_FINGER_PIP",
    "RING_FINGER_DIP",  "RING_FINGER_TIP",   "PINKY_MCP",         "PINKY_PIP",        "PINKY_DIP",
    "PINKY_TIP"};
constexpr std::array<std::string_view, kJointsPerHand> kShortNames = {
    "wrist",   "thumb0",  "thumb1",  "thumb2", "thumb3", "index0", "index1",
    "index2",  "index3",  "middle0", "middle1", "middle2", "middle3", "ring0",
    "ring1",   "ring2",   "ring3",   "pinky0", "pinky1", "pinky2", "pinky3"};
}  // namespace

std::string_view JointName(Joint j) { return kNames.at(Index(j)); }
std::string_view JointShortName(Joint j) { return kShortNames.at(Index(j)); }
std::string_view HandName(Hand h) { return h == Hand::kLeft ? "left" : "right"; }

std::array<Bone, kJointsPerHand - 1> Bones() {
  std::array<Bone, kJointsPerHand - 1> bones{};
  for (int j = 1; j < kJointsPerHand; ++j) bones[j - 1] = {kJointParent[j], j};
  return bones;
}

int InterHandFrameIndexOf(int our_frame_index) {
  HR_CHECK(our_frame_index >= 0 && our_frame_index < kFrameJoints);
  const int hand = our_frame_index / kJointsPerHand;
  const int joint = our_frame_index % kJointsPerHand;
  // Position of our Mediapipe joint in InterHand's per-hand order.
  int ih_joint = -1;
  for (int i = 0; i < kJointsPerHand; ++i)
    if (kInterHandFromMediapipe[i] == joint) ih_joint = i;
  const int ih_hand_offset = hand == 0 ? kJointsPerHand : 0;  // InterHand: right 0-20, left 21-41
  return ih_hand_offset + ih_joint;
}

}  // namespace handrig
