// Catalogue reads and writes of handrig-triangulate, shaped for its batches: the 2D rows of a run of frames in
// one range scan, and view scores replaced for a run of frames with one delete and multi-row inserts.
#pragma once

#include <memory>
#include <span>
#include <vector>

#include "core/catalog.h"

namespace handrig {

// The 2D keypoint rows (both sources) of `frames` (frames of one sequence, in increasing frame index), ordered
// by frame (as given), camera id, source. `out` is cleared first; its capacity is kept for the next batch.
// When the frames' ids increase by one from frame to frame (as AddFrames gives them) the rows come from one
// range scan of keypoints2d's primary key, else through the frames' sequence and index range.
void ReadKeypoints2dOfFrames(const Catalog& catalog, std::span<const FrameInfo> frames,
                             std::vector<Keypoints2dRow>* out);

// Replaces every view score of `frames` by `scores` (each of them of one of `frames`), in one transaction
// (joining the caller's when one is open).
void ReplaceViewScores(Catalog& catalog, std::span<const FrameInfo> frames, std::span<const ViewScore> scores);

// A second, read-only connection to the catalogue's file, so that a reader thread does not wait for the writer
// (WAL: readers see the last commit while a write transaction runs). Null where it could not see the same data:
// a transaction is open on `catalog` (its uncommitted rows would be invisible) or the catalogue is not a file.
std::unique_ptr<Catalog> OpenConcurrentReader(const Catalog& catalog);

// Whether the frames' ids increase by one from each frame to the next.
bool ConsecutiveFrameIds(std::span<const FrameInfo> frames);

}  // namespace handrig
