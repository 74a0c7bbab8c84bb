// Catalogue queries of the triangulation stages: 2D keypoints and view scores by frame range, so that
// a 250,000-frame sequence streams through memory in chunks.
#pragma once

#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "core/catalog.h"

namespace handrig {

// 2D keypoint rows of the frames of `sequence` with first_index <= frame_index <= last_index, of one source
// (or both when nullopt), ordered by frame index, camera id, source.
std::vector<Keypoints2dRow> Keypoints2dOfFrameRange(const Catalog& catalog, sequence_id_t sequence, int64_t first_index,
                                                    int64_t last_index, std::optional<KeypointSource> source);

// Deletes the rows of one source of these frames; returns how many went.
int64_t DeleteKeypoints2dOfFrames(Catalog& catalog, std::span<const frame_id_t> frames, KeypointSource source);

// Deletes the view scores of these frames (before a re-triangulation writes new ones).
int64_t DeleteViewScoresOfFrames(Catalog& catalog, std::span<const frame_id_t> frames);

// Number of 2D keypoint rows of a sequence per source.
int64_t CountKeypoints2d(const Catalog& catalog, sequence_id_t sequence, KeypointSource source);

}  // namespace handrig
