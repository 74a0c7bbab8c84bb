#include "core/paths.h"

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

const char* KindName(fs::file_type type) {
  switch (type) {
    case fs::file_type::regular:
      return "a regular file";
    case fs::file_type::directory:
      return "a directory";
    case fs::file_type::fifo:
      return "a FIFO (named pipe)";
    case fs::file_type::character:
      return "a character device";
    case fs::file_type::block:
      return "a block device";
    case fs::file_type::socket:
      return "a socket";
    case fs::file_type::symlink:
      return "a symlink";
    case fs::file_type::not_found:
      return "nothing (no such file or directory)";
    default:
      return "a file of unknown type";
  }
}

// The type at `path` after following symlinks; `description` says what is there in words.
fs::file_type Inspect(const fs::path& path, std::string* description) {
  std::error_code ec;
  const fs::file_status link = fs::symlink_status(path, ec);
  if (ec && link.type() != fs::file_type::not_found) {
    *description = fmt::format("unreadable ({})", ec.message());
    return fs::file_type::unknown;
  }
  if (link.type() != fs::file_type::symlink) {
    *description = KindName(link.type());
    return link.type();
  }
  const fs::file_status target = fs::status(path, ec);
  if (ec) {
    if (ec == std::errc::too_many_symbolic_link_levels) {
      *description = "a symlink loop";
      return fs::file_type::unknown;
    }
    std::error_code ec2;
    const fs::path to = fs::read_symlink(path, ec2);
    *description = target.type() == fs::file_type::not_found
                       ? fmt::format("a dangling symlink (to '{}', which does not exist)", to.string())
                       : fmt::format("a symlink that cannot be followed ({})", ec.message());
    return fs::file_type::unknown;
  }
  *description = fmt::format("a symlink to {}", KindName(target.type()));
  return target.type();
}

}  // namespace

std::string DescribePath(const fs::path& path) {
  std::string d;
  Inspect(path, &d);
  return d;
}

void ExpectFile(const fs::path& path, const std::string& what) {
  if (path.empty()) ThrowInput("{}: no path given", what);
  std::string d;
  if (Inspect(path, &d) != fs::file_type::regular)
    ThrowInput("{}: {} is {}, not a regular file", what, path.string(), d);
}

void ExpectDirectory(const fs::path& path, const std::string& what) {
  if (path.empty()) ThrowInput("{}: no path given", what);
  std::string d;
  if (Inspect(path, &d) != fs::file_type::directory)
    ThrowInput("{}: {} is {}, not a directory", what, path.string(), d);
}

void ExpectOutputDirectory(const fs::path& path, const std::string& what) {
  if (path.empty()) ThrowInput("{}: no path given", what);
  std::string d;
  const fs::file_type type = Inspect(path, &d);
  if (type == fs::file_type::directory) return;
  if (type != fs::file_type::not_found) ThrowInput("{}: {} is {}, not a directory", what, path.string(), d);
  // Walk up to the nearest thing that exists: it must be a directory we can create folders in.
  fs::path parent = path.parent_path();
  while (!parent.empty()) {
    const fs::file_type t = Inspect(parent, &d);
    if (t == fs::file_type::directory) break;
    if (t != fs::file_type::not_found)
      ThrowInput("{}: cannot create {}: {} is {}, not a directory", what, path.string(), parent.string(), d);
    if (parent == parent.parent_path()) break;
    parent = parent.parent_path();
  }
  std::error_code ec;
  fs::create_directories(path, ec);
  if (ec) ThrowInput("{}: cannot create the folder {} ({})", what, path.string(), ec.message());
}

void ExpectOutputFile(const fs::path& path, const std::string& what) {
  if (path.empty()) ThrowInput("{}: no path given", what);
  std::string d;
  const fs::file_type type = Inspect(path, &d);
  if (type != fs::file_type::regular && type != fs::file_type::not_found)
    ThrowInput("{}: {} is {}, not a file that can be written", what, path.string(), d);
  const fs::path parent = path.has_parent_path() ? path.parent_path() : fs::path(".");
  if (Inspect(parent, &d) != fs::file_type::directory)
    ThrowInput("{}: cannot write {}: its folder {} is {}", what, path.string(), parent.string(), d);
}

std::string ReadFileBytes(const fs::path& path, const std::string& what) {
  ExpectFile(path, what);
  std::ifstream in(path, std::ios::binary);
  if (!in) ThrowInput("{}: cannot read {} ({})", what, path.string(), std::strerror(errno));
  std::ostringstream s;
  s << in.rdbuf();
  if (in.bad()) ThrowInput("{}: cannot read {} ({})", what, path.string(), std::strerror(errno));
  return s.str();
}

}  // namespace handrig
