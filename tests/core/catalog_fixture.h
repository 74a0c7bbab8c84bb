// A small catalogue with one session, cameras, a sequence and frames, for tests.
#pragma once

#include <cmath>
#include <limits>

#include "core/catalog.h"

namespace handrig::test {

struct SmallCatalog {
  session_id_t session;
  std::vector<camera_id_t> cameras;
  sequence_id_t sequence;
  std::vector<frame_id_t> frames;
};

inline SmallCatalog FillSmallCatalog(Catalog& catalog, int num_cameras = 4, int num_frames = 10,
                                     const std::string& name = "s1") {
  SmallCatalog out;
  auto tx = catalog.Begin();
  out.session = catalog.AddSession({session_id_t(), name, "", "synth", "", "{}"});
  for (int c = 0; c < num_cameras; ++c) {
    CameraInfo cam;
    cam.session = out.session;
    cam.name = "cam" + std::to_string(c);
    cam.width = 640;
    cam.height = 480;
    out.cameras.push_back(catalog.AddCamera(cam));
  }
  SequenceInfo seq;
  seq.session = out.session;
  seq.name = name + "_seq";
  seq.category = "random";
  out.sequence = catalog.AddSequence(seq);
  std::vector<FrameInfo> frames;
  for (int f = 0; f < num_frames; ++f) {
    FrameInfo fi;
    fi.sequence = out.sequence;
    fi.index = f;
    fi.timestamp_s = f / 30.0;
    frames.push_back(fi);
  }
  out.frames = catalog.AddFrames(frames);
  tx.Commit();
  return out;
}

inline Keypoints2d MakePoints(float base) {
  Keypoints2d p;
  for (int j = 0; j < kFrameJoints; ++j) {
    p[j * 3 + 0] = base + j;
    p[j * 3 + 1] = base - j;
    p[j * 3 + 2] = j % 7 == 0 ? std::numeric_limits<float>::quiet_NaN() : 0.97f;
  }
  return p;
}

}  // namespace handrig::test
