// Catalogue queries of the fitting stage.
#pragma once

#include <cstdint>

#include "core/catalog.h"

namespace handrig {

// Deletes the hand fits of every frame of `sequence` (before a re-fit writes new ones); returns how many went.
int64_t DeleteHandFitsOfSequence(Catalog& catalog, sequence_id_t sequence);

}  // namespace handrig
