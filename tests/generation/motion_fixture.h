// Synthetic two-hand motion in a catalogue for the generator's tests: the synthetic rig's motion model
// (capture/synth/hand_motion.h) with the stand-in hands, stored as ground-truth rows of a synthetic session.
#pragma once

#include <string>
#include <vector>

#include "capture/synth/hand_motion.h"
#include "core/catalog.h"
#include "generation/representation.h"

namespace handrig::test {

// A clip of `frames` frames of synthetic motion (world frame; joints by forward kinematics).
inline TwoHandMotionClip SyntheticClip(int frames, uint64_t seed,
                                       MotionCategory category = MotionCategory::kRandomInteraction) {
  const HandModels models = StandinHandModels();
  MotionOptions mo;
  mo.category = category;
  mo.frames = frames;
  mo.seed = seed;
  const TwoHandMotion motion = MakeTwoHandMotion(mo, models[0], models[1]);
  TwoHandMotionClip clip;
  clip.frames = frames;
  for (int f = 0; f < frames; ++f) {
    std::array<HandParams, 2> hands;
    for (int h = 0; h < 2; ++h) {
      const HandState& st = motion.hands[f][h];
      hands[h].betas.assign(motion.betas.begin(), motion.betas.end());
      for (int a = 0; a < 3; ++a) hands[h].global_orient[a] = static_cast<float>(st.global_orient[a]);
      for (int a = 0; a < kHandPoseDims; ++a) hands[h].hand_pose[a] = static_cast<float>(st.hand_pose[a]);
      for (int a = 0; a < 3; ++a) hands[h].translation[a] = static_cast<float>(st.translation[a]);
    }
    clip.hands.push_back(hands);
  }
  clip.joints = JointsOfParams(clip.hands, models);
  return clip;
}

// Adds a synthetic session `session` with sequences `<session>_<k>` of `frames` frames each, stored as
// ground truth. Returns the sequence names.
inline std::vector<std::string> AddSyntheticSession(Catalog& catalog, const std::string& session, int sequences,
                                                    int frames, uint64_t seed) {
  std::vector<std::string> names;
  auto tx = catalog.Begin();
  const session_id_t sid = catalog.AddSession({session_id_t(), session, "", "synth", "", "{}"});
  for (int k = 0; k < sequences; ++k) {
    const auto category = static_cast<MotionCategory>(k % kMotionCategories);
    const TwoHandMotionClip clip = SyntheticClip(frames, seed + k, category);
    SequenceInfo seq;
    seq.session = sid;
    seq.name = session + "_" + std::to_string(k);
    seq.category = std::string(CategoryName(category));
    const sequence_id_t qid = catalog.AddSequence(seq);
    std::vector<FrameInfo> infos(frames);
    for (int f = 0; f < frames; ++f) infos[f].sequence = qid, infos[f].index = f;
    const std::vector<frame_id_t> ids = catalog.AddFrames(infos);
    std::vector<GroundTruthFrame> gt(frames);
    for (int f = 0; f < frames; ++f) {
      gt[f].frame = ids[f];
      std::copy(clip.joint(f, 0), clip.joint(f, 0) + kFrameJoints * 3, gt[f].joints.begin());
      gt[f].hands = clip.hands[f];
    }
    catalog.PutGroundTruthFrames(gt);
    names.push_back(seq.name);
  }
  tx.Commit();
  return names;
}

}  // namespace handrig::test
