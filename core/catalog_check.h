// `handrig-catalog check` on a file: opens a catalogue that the stages would refuse as damaged (a missing
// table, a lost version, rows of a deleted camera, blobs of the wrong size or type) and lists every problem.
#pragma once

#include <filesystem>

#include "core/catalog.h"

namespace handrig {

// The integrity check, the schema of the file's version, foreign keys, the blob contract (size and type) and
// the project's rules (camera sizes > 0, names CheckName accepts). InputError for what is no handrig
// catalogue at all (not SQLite, another application, a newer schema, truncated); never writes.
CheckReport CheckCatalogFile(const std::filesystem::path& path);

}  // namespace handrig
