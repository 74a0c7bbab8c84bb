// The one check every user-given path goes through before it is opened: what is at the path (without
// following it first), so a FIFO is never opened for reading (no hang), and a device, socket, symlink loop,
// dangling link or a folder where a file belongs is refused with the path and what it is (InputError).
#pragma once

#include <filesystem>
#include <string>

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
// `path` is a regular file or nothing, in an existing directory: a file the stage may create or replace.
void ExpectOutputFile(const std::filesystem::path& path, const std::string& what);
// The file's bytes, after ExpectFile: never blocks on a FIFO.
std::string ReadFileBytes(const std::filesystem::path& path, const std::string& what);

}  // namespace handrig
