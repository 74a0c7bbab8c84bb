// Catalogue queries of 2D keypoints by frame range and per source (the stages' bulk paths are in
// core/catalog_import.h and core/catalog_triangulation.h).
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include "core/catalog.h"

namespace handrig {

// 2D keypoint rows of the frames of `sequence` with first_index <= frame_index <= last_index, of one source
// (or both when nullopt), ordered by frame index, camera id, source.
std::vector<Keypoints2dRow> Keypoints2dOfFrameRange(const Catalog& catalog, sequence_id_t sequence, int64_t first_index,
                                                    int64_t last_index, std::optional<KeypointSource> source);

// Number of 2D keypoint rows of a sequence per source.
int64_t CountKeypoints2d(const Catalog& catalog, sequence_id_t sequence, KeypointSource source);
// Whether any frame of `sequence` has a 2D keypoint row (of any source); stops at the first.
bool HasKeypoints2d(const Catalog& catalog, sequence_id_t sequence);

}  // namespace handrig
