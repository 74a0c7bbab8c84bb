// How a catalogue file is opened given where it lies (core/catalog.cc only): read-only opens that work on a
// published dataset (a read-only file, folder or mount), and failures of the file system (a full disk, a
// read-only file) told as what they are, never as corruption.
#pragma once

#include <filesystem>
#include <string>

struct sqlite3;

namespace handrig {

// Why this process cannot write the catalogue at `path`, in words, or "" when it can: "it lies on a file system
// mounted read-only", "the file's permissions (0444, owner uid 0) do not let this user (uid 65534) write it",
// "its folder X does not let this user create files (...)". For a missing file: whether it can be created.
std::string CatalogReadOnlyReason(const std::filesystem::path& path);

// `path` as an SQLite URI ("file:..." with the path percent-encoded) with the query `query` ("mode=ro").
std::string SqliteUri(const std::filesystem::path& path, const std::string& query);

// Opens `path` for reading only (SQLITE_OPEN_READONLY through a `mode=ro` URI) and reads its schema once, so a
// failure shows here. `immutable=1` (no locks, no -shm or -wal made) where SQLite could not make them or must
// not leave them: a read-only mount, a file or folder this user cannot write, or a read of a WAL database on a
// full disk, and only while no -wal or -shm file exists beside it (a live writer or changes not yet merged,
// which immutable would not see). InputError naming the file and why when it cannot be read.
sqlite3* OpenCatalogForReading(const std::filesystem::path& path);

// The message for a failed SQLite call that the file system caused, from SQLite's result code and the errno
// of its last system call: "disk full (...)", "read-only (...)"; "" when the failure is not the file system's.
std::string StorageProblem(sqlite3* db, int rc, const std::filesystem::path& path);

}  // namespace handrig
