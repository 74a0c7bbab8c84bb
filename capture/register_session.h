// Registers a session folder (docs/session-layout.md) in the catalogue: session, cameras, recordings
// (files per camera and segment, frame counts, drops), sequences and frames, and the frame map
// (frame_images: which file and position holds each frame of each camera; holes stay explicit).
// Used by `handrig-record` after a recording, by `handrig-record replay` and `recover`, and by `handrig-synth`.
#pragma once

#include <filesystem>
#include <string>

#include "core/catalog.h"

namespace handrig {

struct RegisterOptions {
  std::string session_name;  // empty: the manifest's name
  bool allow_partial = false;  // recover: accept sidecars whose last line is partial
  void Check() const;
};

struct RegisterResult {
  session_id_t session;
  int cameras = 0;
  int64_t frames = 0;
  int64_t images = 0;
  int64_t holes = 0;          // (frame, camera) pairs with no image
  int64_t dropped_lines = 0;  // partial sidecar lines dropped (after a crash)
  int64_t lost_images = 0;    // sidecar rows whose image is not in the (truncated) video file (recover)
};

// Sequences: "<session>_motion" (or the manifest's single sequence name) for the motion footage, one per
// motion segment when the manifest names several takes; "<session>_calibration" for calibration footage.
// Frames: every group index between a take's first and last, frame index = group index - first. Holes are
// frame_images rows with NULL recording and position. A recording's `dropped` counts the groups of its
// segment's span the camera has no image for. With allow_partial, video files are decoded to find how many
// frames survived a crash, and sidecar rows beyond that are not registered (lost_images).
// One transaction: on any error nothing of the folder is stored. InputError names the file at fault.
RegisterResult RegisterSessionFolder(Catalog& catalog, const std::filesystem::path& dir, const RegisterOptions& options);

}  // namespace handrig
