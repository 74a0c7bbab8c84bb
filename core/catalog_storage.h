// How a catalogue file is opened given where it lies (core/catalog.cc only, and the tests): read-only opens that
// work on a published dataset (a read-only file, folder or mount), and failures of the file system (a full disk, a
// read-only file) told as what they are, never as corruption; writers kept off network file systems.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

struct sqlite3;

namespace handrig {

// Why this process cannot write the catalogue at `path`, in words, or "" when it can: "it lies on a file system
// mounted read-only", "the file's permissions (0444, owner uid 0) do not let this user (uid 65534) write it",
// "its folder X does not let this user create files (...)". For a missing file: whether it can be created.
std::string CatalogReadOnlyReason(const std::filesystem::path& path);

// A file system by what statfs says of it. `network`: one that machines share (NFS, SMB/CIFS, FUSE file systems
// such as sshfs, cluster file systems), where SQLite's WAL cannot work safely: its index is shared memory of one
// machine and its locks do not hold (or are not kept) between the machines writing the file, so edits are lost or
// the file damaged (SQLite's documentation, "How To Corrupt An SQLite Database File", 2.1).
struct FileSystemKind {
  std::string name;  // "NFS", "SMB/CIFS", "FUSE (sshfs)", ...; empty for a local file system
  bool network = false;
};

// Classifies statfs's f_type (linux/magic.h) and the mount's type as /proc/self/mounts gives it ("nfs4",
// "fuse.sshfs", "fuseblk"; may be empty), which tells FUSE file systems apart: the few known local ones (a block
// device's, fuse-overlayfs, squashfuse, ...) are local, every other FUSE file system counts as network. Pure.
FileSystemKind ClassifyFileSystem(uint32_t f_type, std::string_view mount_type);

// Why a writer must not open (or create) the catalogue at `path`: it lies on a network file system. The sentence
// names the file system and its mount point; "" on a local one, and when HANDRIG_ALLOW_NETWORK_FS=1 (every stage's
// --allow-network-fs sets it), after a warning. Test seam: HANDRIG_TEST_FS_TYPE=F_TYPE[:MOUNT_TYPE] (hex or
// decimal, "0x6969:nfs4") stands in for what statfs and /proc/self/mounts say; only the tests set it.
std::string NetworkFileSystemProblem(const std::filesystem::path& path);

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
