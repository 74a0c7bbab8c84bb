#include <catch2/catch.hpp>

#include <numeric>
#include <set>

#include "core/skeleton.h"

using namespace handrig;

TEST_CASE("joint names and the frame layout", "[skeleton]") {
  CHECK(JointName(Joint::kWrist) == "WRIST");
  CHECK(JointName(Joint::kPinkyTip) == "PINKY_TIP");
  CHECK(JointName(Joint::kIndexDip) == "INDEX_FINGER_DIP");
  CHECK(JointShortName(Joint::kThumbCmc) == "thumb0");
  CHECK(JointShortName(Joint::kRingTip) == "ring3");
  CHECK(FrameIndex(Hand::kLeft, Joint::kWrist) == 0);
  CHECK(FrameIndex(Hand::kRight, Joint::kWrist) == 21);
  CHECK(FrameIndex(Hand::kRight, Joint::kPinkyTip) == 41);
}

TEST_CASE("bones form a tree rooted at the wrist with five chains of four", "[skeleton]") {
  const auto bones = Bones();
  CHECK(bones.size() == 20);
  int wrist_children = 0;
  for (const auto& b : bones) {
    CHECK(b.parent < b.child);
    if (b.parent == 0) ++wrist_children;
  }
  CHECK(wrist_children == 5);
  // Each fingertip is four bones from the wrist.
  for (Joint tip : {Joint::kThumbTip, Joint::kIndexTip, Joint::kMiddleTip, Joint::kRingTip, Joint::kPinkyTip}) {
    int depth = 0;
    for (int j = Index(tip); j != 0; j = kJointParent[j]) ++depth;
    CHECK(depth == 4);
  }
}

TEST_CASE("index maps are permutations and invert each other", "[skeleton]") {
  std::array<int, 21> identity;
  std::iota(identity.begin(), identity.end(), 0);
  CHECK(Remap(Remap(identity, kMano21FromMediapipe), kMediapipeFromMano21) == identity);
  CHECK(Remap(Remap(identity, kMediapipeFromMano21), kMano21FromMediapipe) == identity);
  CHECK(Remap(Remap(identity, kInterHandFromMediapipe), kMediapipeFromInterHand) == identity);
  CHECK(Remap(Remap(identity, kMediapipeFromInterHand), kInterHandFromMediapipe) == identity);
  for (const auto& map : {kMano21FromMediapipe, kMediapipeFromMano21, kInterHandFromMediapipe, kMediapipeFromInterHand})
    CHECK(std::set<int>(map.begin(), map.end()).size() == 21);
}

TEST_CASE("the maps put named joints where the other orders expect them", "[skeleton]") {
  std::array<int, 21> mp;
  std::iota(mp.begin(), mp.end(), 0);
  const auto mano = Remap(mp, kMano21FromMediapipe);
  CHECK(mano[0] == Index(Joint::kWrist));
  CHECK(mano[1] == Index(Joint::kIndexMcp));      // MANO 1-3 index
  CHECK(mano[7] == Index(Joint::kPinkyMcp));      // MANO 7-9 pinky
  CHECK(mano[10] == Index(Joint::kRingMcp));      // MANO 10-12 ring
  CHECK(mano[13] == Index(Joint::kThumbCmc));     // MANO 13-15 thumb
  CHECK(mano[16] == Index(Joint::kThumbTip));     // fingertips thumb..pinky
  CHECK(mano[20] == Index(Joint::kPinkyTip));
  const auto ih = Remap(mp, kInterHandFromMediapipe);
  CHECK(ih[0] == Index(Joint::kThumbTip));
  CHECK(ih[3] == Index(Joint::kThumbCmc));
  CHECK(ih[20] == Index(Joint::kWrist));
  // MANO's parents, read through the map, match the Mediapipe tree on the 16 articulated joints.
  for (int m = 1; m < kManoJoints; ++m) {
    const int child = mano[m];
    const int parent = mano[kManoParent[m]];
    // Mediapipe's thumb CMC hangs on the wrist, as MANO's thumb1 does.
    CHECK(kJointParent[child] == parent);
  }
}

TEST_CASE("InterHand2.6M's 42-joint layout puts the right hand first", "[skeleton]") {
  CHECK(InterHandFrameIndexOf(FrameIndex(Hand::kRight, Joint::kThumbTip)) == 0);
  CHECK(InterHandFrameIndexOf(FrameIndex(Hand::kRight, Joint::kWrist)) == 20);
  CHECK(InterHandFrameIndexOf(FrameIndex(Hand::kLeft, Joint::kThumbTip)) == 21);
  CHECK(InterHandFrameIndexOf(FrameIndex(Hand::kLeft, Joint::kWrist)) == 41);
  std::set<int> all;
  for (int i = 0; i < kFrameJoints; ++i) all.insert(InterHandFrameIndexOf(i));
  CHECK(all.size() == 42);
}
