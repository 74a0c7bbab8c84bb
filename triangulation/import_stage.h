// handrig-import: 2D detector output (Mediapipe legacy / Tasks JSON, OpenPose JSON, CSV, DeepLabCut CSV / HDF5;
// per-frame files, JSON Lines or a table per camera) -> keypoints2d rows of a catalogue sequence, which it creates
// (with the session, when asked) for detections without footage. docs/import.md.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "core/catalog.h"
#include "triangulation/keypoint_formats.h"

namespace handrig {

enum class FrameMatch { kIndex, kTimestamp };

struct ImportOptions {
  std::string input;       // a session folder (its detections/ are imported); or
  std::string detections;  // a folder of per-camera detections (needs `session`)
  std::string session;     // catalogue session (default with `input`: the name in its session.toml)
  std::string sequence;    // default: the session's only sequence
  KeypointFormat format = KeypointFormat::kAuto;
  Handedness handedness = Handedness::kSubject;
  FrameMatch match = FrameMatch::kIndex;
  bool strict = false;                    // any malformed input: exit 1, nothing stored
  int batch_frames = 256;                 // frames per batch (per camera for JSON Lines and CSV) and transaction
  int threads = 0;                        // 0: every core
  int handedness_check_every = 10;        // triangulate every N-th frame to test the labels across views (0: off)
  int handedness_check_frames = 2000;     // ... but at most about this many frames, spread evenly (0: no limit)
  std::string joint_map;                  // DeepLabCut bodyparts -> joints (TOML); empty: the default names
  bool create_session = false;            // a missing session is created, with cameras named by the detections
  int image_width = 0, image_height = 0;  // their image size (--image-size WxH), needed to create them
  double fps = 30;                        // frame rate of a take created from the detections
  bool progress = true;
  void Check() const;
  nlohmann::json ToJson() const;
};

// "WxH" -> width, height (both positive); InputError naming --image-size otherwise.
void ParseImageSize(const std::string& text, int* width, int* height);

// Imports and returns the summary. A session without a motion take (or, without footage, a --sequence it
// lacks) gets the take, its frames from the frame indices or timestamps of the detections. Throws InputError for an
// unknown session, sequence or camera, and in strict mode for any malformed input (before anything is stored).
nlohmann::json ImportKeypoints(Catalog& catalog, const ImportOptions& options);

int RunImport(int argc, char** argv);

}  // namespace handrig
