// A synthetic session in a catalogue: the virtual rig as cameras and calibration, one sequence, ground truth
// joints, and the 2D detections of every frame and camera (for the importer's files or as catalogue rows).
#pragma once

#include <random>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "tests/triangulation/synthetic_views.h"

namespace handrig::test {

struct SyntheticSession {
  Rig rig;
  session_id_t session;
  sequence_id_t sequence;
  std::vector<camera_id_t> cameras;
  std::vector<frame_id_t> frames;
  std::vector<std::array<Eigen::Vector3d, kFrameJoints>> truth;
  std::vector<std::vector<SyntheticView>> views;  // [frame][camera]
};

inline SyntheticSession MakeSyntheticSession(Catalog& catalog, const std::string& name, int num_cameras, int num_frames,
                                             const NoiseModel& noise, uint64_t seed = 1) {
  SyntheticSession s;
  s.rig = TestRig(num_cameras);
  std::mt19937_64 rng(seed);
  auto tx = catalog.Begin();
  s.session = catalog.AddSession({session_id_t(), name, "", "synth", "", "{}"});
  std::vector<CameraParameters> params;
  for (const Camera& cam : s.rig.cameras) {
    CameraInfo info;
    info.session = s.session;
    info.name = cam.name;
    info.width = cam.width;
    info.height = cam.height;
    info.backend = "synthetic";
    s.cameras.push_back(catalog.AddCamera(info));
    params.push_back(ParametersOf(s.cameras.back(), cam));
  }
  CalibrationInfo calib;
  calib.session = s.session;
  calib.method = "synthetic";
  catalog.AddCalibration(calib, params);
  SequenceInfo seq;
  seq.session = s.session;
  seq.name = name + "_seq";
  seq.fps = 30;
  s.sequence = catalog.AddSequence(seq);
  std::vector<FrameInfo> frames;
  for (int f = 0; f < num_frames; ++f) frames.push_back({frame_id_t(), s.sequence, f, f / 30.0, false});
  s.frames = catalog.AddFrames(frames);
  std::vector<GroundTruthFrame> gt;
  for (int f = 0; f < num_frames; ++f) {
    s.truth.push_back(RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1)));
    GroundTruthFrame g;
    g.frame = s.frames[f];
    for (int j = 0; j < kFrameJoints; ++j)
      for (int k = 0; k < 3; ++k) g.joints[j * 3 + k] = static_cast<float>(s.truth.back()[j][k]);
    gt.push_back(g);
    std::vector<SyntheticView> views;
    for (const Camera& cam : s.rig.cameras) views.push_back(MakeView(cam, s.truth.back(), noise, rng));
    s.views.push_back(std::move(views));
  }
  catalog.PutGroundTruthFrames(gt);
  tx.Commit();
  return s;
}

inline void StoreDetections(Catalog& catalog, const SyntheticSession& s) {
  std::vector<Keypoints2dRow> rows;
  for (size_t f = 0; f < s.frames.size(); ++f)
    for (size_t c = 0; c < s.cameras.size(); ++c)
      rows.push_back({s.frames[f], s.cameras[c], KeypointSource::kDetector, s.views[f][c].points});
  catalog.PutKeypoints2d(rows);
}

}  // namespace handrig::test
