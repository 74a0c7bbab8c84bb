// handrig-catalog copy: one catalogue into another, SQLite or PostgreSQL either side (a lab moving its file onto
// the team's server, or a server's catalogue into a file to publish). Every table, ids kept, blobs bit-exact, in one
// transaction of the destination, then verified by a digest of each table's rows on both sides.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/catalog.h"

namespace handrig {

struct TableDigest {
  std::string table;
  int64_t rows = 0;
  uint64_t digest = 0;  // FNV-1a 64 over the rows in key order: each value's kind and bytes (docs/team.md)
};

// Every table's rows and digest, in schema order. The same rows give the same digests on both engines.
std::vector<TableDigest> DigestCatalog(const Catalog& catalog);
// The digests' hexadecimal form, 16 digits.
std::string DigestText(uint64_t digest);

struct CopyResult {
  std::vector<TableDigest> source, destination;
  bool identical = false;
};

// Copies `source` into `destination` (created when missing; it must hold no rows). InputError when the source is
// of another schema version than this handrig's, the destination is not empty, or a write fails; the destination is
// then left as it was (the copy is one transaction). The digests are read again from both after the commit.
CopyResult CopyCatalog(const std::string& source, const std::string& destination);

}  // namespace handrig
