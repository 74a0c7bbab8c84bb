// The one check every user-given path goes through before it is opened: what is at the path (without
// following it first), so a FIFO is never opened for reading (no hang), and a device, socket, symlink loop,
// dangling link or a folder where a file belongs is refused with the path and what it is (InputError).
#pragma once

#include <filesystem>
#include <string>
#include <string_view>

namespace handrig {

// What is at `path`, in words ("a FIFO (named pipe)", "a symlink loop", "a dangling symlink to X",
// "a directory", "a regular file", "nothing"); symlinks are followed.
std::string DescribePath(const std::filesystem::path& path);

// `path` (after symlinks) is a regular file. `what` names the role ("detections file", "--config").
void ExpectFile(const std::filesystem::path& path, const std::string& what);
// `path` (after symlinks) is a directory.
void ExpectDirectory(const std::filesystem::path& path, const std::string& what);
// `path` is a directory or can be created as one (its nearest existing ancestor is a directory); creates it.
void ExpectOutputDirectory(const std::filesystem::path& path, const std::string& what);
// ExpectOutputDirectory, then proves a file can be made in it (one is created and removed): an output folder
// on a read-only mount or without write permission is refused before any work.
void ExpectWritableOutputDirectory(const std::filesystem::path& path, const std::string& what);
// `path` is a regular file or nothing, in an existing directory: a file the stage may create or replace.
void ExpectOutputFile(const std::filesystem::path& path, const std::string& what);
// ExpectOutputFile, then proves the stage may write it: a file can be made in its folder (one is created and
// removed again) and an existing file may be replaced. Refuses before any work is done, naming why (the
// folder's permissions, a read-only mount, a disk without space).
void ExpectWritableOutputFile(const std::filesystem::path& path, const std::string& what);
// Writes `bytes` to `path` through a temporary file in the same folder (created exclusively, written, flushed to
// disk, renamed over `path`): `path` holds the old bytes or the new ones, never a part, and the temporary is
// removed when anything fails. InputError naming `what`, the path and why (disk full with the free space).
void WriteFileAtomic(const std::filesystem::path& path, std::string_view bytes, const std::string& what);

// Creates a new empty file with a unique temporary name beside `path` (".<name>.tmp-XXXXXX", exclusively, with
// the permissions the umask gives new files) and returns its descriptor; its name in *temp_path. -1 and errno
// set when it cannot be made.
int CreateTempBeside(const std::filesystem::path& path, std::string* temp_path);

// What is wrong with writing at `path` given the errno of the failed call, in words: "disk full (12 KiB free on
// the file system of /data)", "read-only file system (/data is mounted read-only)", "permission denied", ...
std::string WriteErrorText(const std::filesystem::path& path, int error);
// Free space for unprivileged users on the file system holding `path` (or its nearest existing ancestor), in
// words ("12.0 KiB"); "unknown" when statvfs fails.
std::string FreeSpaceText(const std::filesystem::path& path);
// True when the file system holding `path` (or its nearest existing ancestor) is mounted read-only.
bool OnReadOnlyMount(const std::filesystem::path& path);

// The file's bytes, after ExpectFile: never blocks on a FIFO.
std::string ReadFileBytes(const std::filesystem::path& path, const std::string& what);

}  // namespace handrig
