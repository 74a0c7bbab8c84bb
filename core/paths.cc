#include "core/paths.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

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
  if (ec) ThrowInput("{}: cannot create the folder {}: {}", what, path.string(), WriteErrorText(path, ec.value()));
}

void ExpectWritableOutputDirectory(const fs::path& path, const std::string& what) {
  ExpectOutputDirectory(path, what);
  // A file made and removed in it: the only test that is true for root, for mounts and for ACLs alike.
  std::string probe = (path / ".handrig-probe-XXXXXX").string();
  const int fd = mkstemp(probe.data());
  if (fd < 0) {
    const int error = errno;
    ThrowInput("{}: cannot write into {}: {}", what, path.string(), WriteErrorText(path / "x", error));
  }
  close(fd);
  unlink(probe.c_str());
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

namespace {

// The nearest existing ancestor of `path` (itself when it exists); "." for a relative path with none.
fs::path ExistingAncestor(const fs::path& path) {
  std::error_code ec;
  fs::path p = path.empty() ? fs::path(".") : path;
  while (!fs::exists(p, ec)) {
    if (!p.has_parent_path() || p.parent_path() == p) return fs::path(".");
    p = p.parent_path();
  }
  return p;
}

std::string Bytes(double n) {
  const char* units[] = {"bytes", "KiB", "MiB", "GiB", "TiB"};
  int u = 0;
  while (n >= 1024 && u < 4) n /= 1024, ++u;
  return u == 0 ? fmt::format("{:.0f} bytes", n) : fmt::format("{:.1f} {}", n, units[u]);
}

// A temporary name beside `path`: ".<name>.tmp-XXXXXX" for mkstemp.
std::string TempTemplate(const fs::path& path) {
  const fs::path folder = path.has_parent_path() ? path.parent_path() : fs::path(".");
  return (folder / ("." + path.filename().string() + ".tmp-XXXXXX")).string();
}

// The process's umask, read without changing it (umask(2) would, for every thread, for a moment).
mode_t ProcessUmask() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("Umask:", 0) == 0) return static_cast<mode_t>(std::strtoul(line.c_str() + 6, nullptr, 8));
  return 022;
}

}  // namespace

std::string FreeSpaceText(const fs::path& path) {
  struct statvfs st {};
  if (statvfs(ExistingAncestor(path).c_str(), &st) != 0) return "unknown";
  return Bytes(static_cast<double>(st.f_bavail) * static_cast<double>(st.f_frsize));
}

bool OnReadOnlyMount(const fs::path& path) {
  struct statvfs st {};
  return statvfs(ExistingAncestor(path).c_str(), &st) == 0 && (st.f_flag & ST_RDONLY) != 0;
}

std::string WriteErrorText(const fs::path& path, int error) {
  const fs::path where = ExistingAncestor(path.has_parent_path() ? path.parent_path() : fs::path("."));
  switch (error) {
    case ENOSPC:
    case EDQUOT:
      return fmt::format("disk full ({} free on the file system of {})", FreeSpaceText(where), where.string());
    case EROFS:
      return fmt::format("read-only: {} is on a file system mounted read-only", where.string());
    case EACCES:
    case EPERM:
      return fmt::format(
          "read-only: permission denied (the permissions of {} or of its folder {} do not let "
          "this user write)",
          path.string(), where.string());
    default:
      return std::strerror(error);
  }
}

int CreateTempBeside(const fs::path& path, std::string* temp_path) {
  *temp_path = TempTemplate(path);
  const int fd = mkstemp(temp_path->data());
  // mkstemp makes the file 0600; the file it becomes gets the permissions any new file of this user gets.
  if (fd >= 0) fchmod(fd, 0666 & ~ProcessUmask());
  return fd;
}

void ExpectWritableOutputFile(const fs::path& path, const std::string& what) {
  ExpectOutputFile(path, what);
  std::string tmpl = TempTemplate(path);
  const int fd = mkstemp(tmpl.data());
  if (fd < 0) ThrowInput("{}: cannot write {}: {}", what, path.string(), WriteErrorText(path, errno));
  close(fd);
  unlink(tmpl.c_str());
  if (access(path.c_str(), F_OK) == 0 && access(path.c_str(), W_OK) != 0)
    ThrowInput("{}: cannot replace {}: {}", what, path.string(), WriteErrorText(path, errno));
}

void WriteFileAtomic(const fs::path& path, std::string_view bytes, const std::string& what) {
  std::string tmp;
  const int fd = CreateTempBeside(path, &tmp);
  if (fd < 0) ThrowInput("{}: cannot write {}: {}", what, path.string(), WriteErrorText(path, errno));
  int error = 0;
  for (size_t done = 0; done < bytes.size() && error == 0;) {
    const ssize_t n = write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0)
      error = n < 0 ? errno : ENOSPC;
    else
      done += static_cast<size_t>(n);
  }
  if (error == 0 && fsync(fd) != 0) error = errno;
  if (close(fd) != 0 && error == 0) error = errno;
  if (error == 0 && std::rename(tmp.c_str(), path.c_str()) != 0) error = errno;
  if (error != 0) {
    unlink(tmp.c_str());
    ThrowInput("{}: cannot write {}: {}; nothing was written there", what, path.string(), WriteErrorText(path, error));
  }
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
