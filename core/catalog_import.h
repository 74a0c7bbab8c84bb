// Bulk loading of detector keypoints for handrig-import: the same rows as Catalog::PutKeypoints2d, written
// without the per-row foreign-key lookups (frames, cameras), which cost about a third of an insert into
// keypoints2d. Only for rows whose frame and camera ids the caller has just read from this catalogue.
#pragma once

#include <functional>
#include <optional>
#include <span>

#include "core/catalog.h"

namespace handrig {

// One transaction: deletes the rows of `replace_source` of every frame of `replace_sequence` first when given
// (re-import), then inserts `rows` (INSERT OR REPLACE, as PutKeypoints2d). Must be called outside any
// transaction (the foreign-key switch is a no-op inside one; then the checks simply stay on). Returns the
// number of rows deleted. `in_transaction` (when given) runs inside the same transaction after the rows, with the
// number deleted: the stage's run marker (core/catalog_runs.h) commits with them. On any error nothing of this
// call is stored and the checks are on again.
int64_t BulkPutKeypoints2d(Catalog& catalog, std::span<const Keypoints2dRow> rows,
                           std::optional<sequence_id_t> replace_sequence, KeypointSource replace_source,
                           const std::function<void(int64_t deleted)>& in_transaction = nullptr);

}  // namespace handrig
