// Writes one view's 42x3 keypoints (pixels, subject's hands) in the detector formats the importer reads.
#pragma once

#include <fmt/format.h>

#include <cmath>
#include <string>

#include "core/catalog.h"
#include "core/skeleton.h"

namespace handrig::test {

inline bool HandPresent(const Keypoints2d& p, int hand) { return std::isfinite(p[hand * kJointsPerHand * 3]); }
// The label a file written in `mirrored` convention gives the subject's hand `hand`.
inline const char* Label(int hand, bool mirrored) { return (hand == 0) != mirrored ? "Left" : "Right"; }

inline std::string MediapipeJson(const Keypoints2d& p, int w, int h, bool mirrored = false, bool per_landmark = true,
                                 const std::string& extra = "") {
  std::string lms, cls;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!HandPresent(p, hand)) continue;
    std::string l;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      l += fmt::format("{}{{\"x\": {:.17g}, \"y\": {:.17g}, \"z\": -0.01{}}}", j ? ", " : "", (q[0] + 0.5) / w,
                       (q[1] + 0.5) / h, per_landmark ? fmt::format(", \"visibility\": {:.9g}", q[2]) : "");
    }
    lms += fmt::format("{}{{\"landmark\": [{}]}}", lms.empty() ? "" : ", ", l);
    cls += fmt::format("{}{{\"classification\": [{{\"index\": {}, \"score\": 0.97, \"label\": \"{}\"}}]}}",
                       cls.empty() ? "" : ", ", hand, Label(hand, mirrored));
  }
  if (lms.empty()) return "{" + extra + "}";
  return fmt::format("{{{}\"multi_hand_landmarks\": [{}],\n \"multi_handedness\": [{}]}}",
                     extra.empty() ? "" : extra + ", ", lms, cls);
}

inline std::string TasksJson(const Keypoints2d& p, int w, int h) {
  std::string lms, cls;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!HandPresent(p, hand)) continue;
    std::string l;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      l += fmt::format("{}{{\"x\":{:.17g},\"y\":{:.17g},\"z\":0.0,\"presence\":{:.9g}}}", j ? "," : "",
                       (q[0] + 0.5) / w, (q[1] + 0.5) / h, q[2]);
    }
    lms += fmt::format("{}[{}]", lms.empty() ? "" : ",", l);
    cls += fmt::format("{}[{{\"index\":{},\"score\":0.9,\"category_name\":\"{}\",\"display_name\":\"{}\"}}]",
                       cls.empty() ? "" : ",", hand, Label(hand, false), Label(hand, false));
  }
  return fmt::format("{{\"handedness\":[{}],\"hand_landmarks\":[{}],\"hand_world_landmarks\":[]}}", cls, lms);
}

// MediaPipe Tasks for the web (tasks-vision): JSON.stringify of a HandLandmarkerResult. Its landmarks carry
// `visibility: 0` (the hand model computes none; the wrapper fills 0), its categories JS names and the same
// list twice (`handednesses` and the deprecated `handedness`); the world landmarks are metres around the hand.
inline std::string TasksWebJson(const Keypoints2d& p, int w, int h, double hand_score = 0.96) {
  std::string lms, world, cls;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!HandPresent(p, hand)) continue;
    std::string l, wl;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      l += fmt::format("{}{{\"x\":{:.17g},\"y\":{:.17g},\"z\":-0.0312,\"visibility\":0}}", j ? "," : "",
                       (q[0] + 0.5) / w, (q[1] + 0.5) / h);
      wl += fmt::format("{}{{\"x\":0.01{},\"y\":-0.02,\"z\":0.003,\"visibility\":0}}", j ? "," : "", j);
    }
    lms += fmt::format("{}[{}]", lms.empty() ? "" : ",", l);
    world += fmt::format("{}[{}]", world.empty() ? "" : ",", wl);
    cls += fmt::format("{}[{{\"score\":{},\"index\":{},\"categoryName\":\"{}\",\"displayName\":\"{}\"}}]",
                       cls.empty() ? "" : ",", hand_score, hand, Label(hand, false), Label(hand, false));
  }
  return fmt::format("{{\"landmarks\":[{}],\"worldLandmarks\":[{}],\"handednesses\":[{}],\"handedness\":[{}]}}", lms,
                     world, cls, cls);
}

// MediaPipe's legacy web solution (@mediapipe/hands): JSON.stringify of its Results. Landmarks are plain arrays
// of {x, y, z} (visibility optional), `multiHandedness` plain {index, score, label} objects (or, with `js_names`,
// {index, score, categoryName, displayName}); `image` (an ImageBitmap or canvas) stringifies as {}. No hands:
// the solution leaves the lists undefined, so only `image` remains.
inline std::string MediapipeWebJson(const Keypoints2d& p, int w, int h, bool mirrored = false, bool per_landmark = true,
                                    bool js_names = false) {
  std::string lms, world, cls;
  for (int hand = 0; hand < kHands; ++hand) {
    if (!HandPresent(p, hand)) continue;
    std::string l, wl;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      l += fmt::format("{}{{\"x\":{:.17g},\"y\":{:.17g},\"z\":-0.0205{}}}", j ? "," : "", (q[0] + 0.5) / w,
                       (q[1] + 0.5) / h, per_landmark ? fmt::format(",\"visibility\":{:.9g}", q[2]) : "");
      wl += fmt::format("{}{{\"x\":0.01{},\"y\":-0.02,\"z\":0.003}}", j ? "," : "", j);
    }
    lms += fmt::format("{}[{}]", lms.empty() ? "" : ",", l);
    world += fmt::format("{}[{}]", world.empty() ? "" : ",", wl);
    const char* label = Label(hand, mirrored);
    cls += js_names
               ? fmt::format("{}{{\"index\":{},\"score\":0.97,\"categoryName\":\"{}\",\"displayName\":\"{}\"}}",
                             cls.empty() ? "" : ",", hand, label, label)
               : fmt::format("{}{{\"index\":{},\"score\":0.97,\"label\":\"{}\"}}", cls.empty() ? "" : ",", hand, label);
  }
  if (lms.empty()) return "{\"image\":{}}";
  return fmt::format(
      "{{\"image\":{{}},\"multiHandLandmarks\":[{}],\"multiHandWorldLandmarks\":[{}],"
      "\"multiHandedness\":[{}]}}",
      lms, world, cls);
}

inline std::string OpenPoseJson(const Keypoints2d& p) {
  std::string person;
  for (int hand = 0; hand < kHands; ++hand) {
    std::string v;
    for (int j = 0; j < kJointsPerHand; ++j) {
      const float* q = &p[(hand * kJointsPerHand + j) * 3];
      if (std::isfinite(q[0]))
        v += fmt::format("{}{:.9g},{:.9g},{:.9g}", j ? "," : "", q[0], q[1], q[2]);
      else
        v += fmt::format("{}0,0,0", j ? "," : "");
    }
    person += fmt::format("{}\"hand_{}_keypoints_2d\":[{}]", hand ? "," : "", hand == 0 ? "left" : "right", v);
  }
  return fmt::format("{{\"version\":1.3,\"people\":[{{\"person_id\":[-1],{}}}]}}", person);
}

inline std::string CsvRows(const Keypoints2d& p, int64_t frame) {
  std::string out;
  for (int j = 0; j < kFrameJoints; ++j) {
    const float* q = &p[j * 3];
    if (!std::isfinite(q[0])) continue;
    out += fmt::format("{},{},{},{:.9g},{:.9g},{:.9g}\n", frame, j < kJointsPerHand ? "left" : "right",
                       j % kJointsPerHand, q[0], q[1], q[2]);
  }
  if (out.empty()) out = fmt::format("{},,,,,\n", frame);  // processed, no hand found
  return out;
}

}  // namespace handrig::test
