#include "core/catalog_storage.h"

#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sqlite3.h>
#include <sys/stat.h>
#include <sys/vfs.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "core/error.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

fs::path FolderOf(const fs::path& path) { return path.has_parent_path() ? path.parent_path() : fs::path("."); }

// Whether this process (its effective uid, as the kernel checks it) may do `mode` at `path`; errno on false.
bool Can(const fs::path& path, int mode) { return faccessat(AT_FDCWD, path.c_str(), mode, AT_EACCESS) == 0; }

struct Mount {
  std::string point;  // "" unknown
  std::string type;   // as /proc/self/mounts says ("ext4", "nfs4", "fuse.sshfs")
};

// The mount holding `path` (from /proc/self/mounts: the longest mount path above it; the last such line, as the
// kernel lists mounts over one another in order).
Mount MountOf(const fs::path& path) {
  std::error_code ec;
  const std::string target = fs::weakly_canonical(fs::absolute(path, ec), ec).string();
  std::ifstream in("/proc/self/mounts");
  std::string line;
  Mount best;
  while (std::getline(in, line)) {
    std::istringstream fields(line);
    std::string device, mount, type;
    fields >> device >> mount >> type;
    const bool above = target == mount || mount == "/" ||
                       (target.rfind(mount, 0) == 0 && target.size() > mount.size() && target[mount.size()] == '/');
    if (above && mount.size() >= best.point.size()) best = {mount, type};
  }
  return best;
}

std::string MountPointOf(const fs::path& path) { return MountOf(path).point; }

// The nearest existing folder at or above `path` (statfs needs something that exists).
fs::path ExistingAt(const fs::path& path) {
  std::error_code ec;
  fs::path p = fs::absolute(path, ec);
  while (!p.empty() && !fs::exists(p, ec) && p.has_parent_path() && p.parent_path() != p) p = p.parent_path();
  return p;
}

std::string ReadOnlyMountText(const fs::path& path) {
  const std::string mount = MountPointOf(path);
  return mount.empty() ? "it lies on a file system mounted read-only"
                       : fmt::format("it lies on a file system mounted read-only (at {})", mount);
}

std::string ModeText(const fs::path& path) {
  struct stat st {};
  if (stat(path.c_str(), &st) != 0) return "unknown permissions";
  return fmt::format("permissions {:04o}, owner uid {}", st.st_mode & 07777, st.st_uid);
}

bool Exists(const fs::path& path) {
  std::error_code ec;
  return fs::exists(path, ec);
}

bool HasBytes(const fs::path& path) {
  std::error_code ec;
  return fs::exists(path, ec) && fs::file_size(path, ec) > 0 && !ec;
}

}  // namespace

std::string CatalogReadOnlyReason(const fs::path& path) {
  const fs::path folder = FolderOf(path);
  const bool exists = Exists(path);
  if (OnReadOnlyMount(exists ? path : folder)) return ReadOnlyMountText(folder);
  if (exists && !Can(path, W_OK)) {
    if (errno == EROFS) return ReadOnlyMountText(folder);
    return fmt::format("the file's permissions ({}) do not let this user (uid {}) write it", ModeText(path), geteuid());
  }
  if (!Can(folder, W_OK | X_OK)) {
    if (errno == EROFS) return ReadOnlyMountText(folder);
    if (!exists)
      return fmt::format("its folder {} does not let this user (uid {}) create files ({})", folder.string(), geteuid(),
                         ModeText(folder));
    // A writer needs the -wal and -shm files beside the catalogue; ones that exist and may be written will do.
    const fs::path wal = path.string() + "-wal", shm = path.string() + "-shm";
    if (Exists(wal) && Exists(shm) && Can(wal, W_OK) && Can(shm, W_OK)) return {};
    return fmt::format(
        "its folder {} does not let this user (uid {}) create files ({}), and SQLite keeps {}-wal and "
        "{}-shm beside the catalogue while it writes",
        folder.string(), geteuid(), ModeText(folder), path.filename().string(), path.filename().string());
  }
  return {};
}

FileSystemKind ClassifyFileSystem(uint32_t f_type, std::string_view mount_type) {
  switch (f_type) {
    case 0x6969:  // NFS_SUPER_MAGIC (NFS 2, 3 and 4)
      return {"NFS", true};
    case 0x517B:      // SMB_SUPER_MAGIC
    case 0xFF534D42:  // CIFS_SUPER_MAGIC
    case 0xFE534D42:  // SMB2_SUPER_MAGIC (cifs.ko mounting SMB 2/3)
      return {"SMB/CIFS", true};
    case 0x564C:  // NCP_SUPER_MAGIC
      return {"NCP (NetWare)", true};
    case 0x73757245:  // CODA_SUPER_MAGIC
      return {"Coda", true};
    case 0x5346414F:  // AFS_SUPER_MAGIC
    case 0x6B414653:  // AFS_FS_MAGIC (kAFS)
      return {"AFS", true};
    case 0x01021997:  // V9FS_MAGIC (9P: virtual machines' shared folders, WSL's Windows drives)
      return {"9P", true};
    case 0x00C36400:  // CEPH_SUPER_MAGIC
      return {"CephFS", true};
    case 0x01161970:  // GFS2_MAGIC
      return {"GFS2", true};
    case 0x7461636F:  // OCFS2_SUPER_MAGIC
      return {"OCFS2", true};
    case 0x0BD00BD0:  // Lustre
      return {"Lustre", true};
    case 0x47504653:  // GPFS (IBM Spectrum Scale)
      return {"GPFS", true};
    case 0x65735546: {  // FUSE_SUPER_MAGIC: the mount type says which
      std::string_view sub = mount_type;
      if (sub.rfind("fuse.", 0) == 0) sub.remove_prefix(5);
      // FUSE file systems of one machine's own storage; every other one (sshfs, rclone, s3fs, gcsfuse, GlusterFS,
      // a kind this list does not know) is treated as shared.
      for (std::string_view local : {"fuseblk", "fuse-overlayfs", "squashfuse", "squashfuse_ll", "bindfs", "ntfs-3g",
                                     "lxcfs", "gocryptfs", "encfs", "apfs-fuse", "exfat-fuse"})
        if (sub == local) return {};
      if (sub.empty() || sub == "fuse") return {"FUSE", true};
      return {fmt::format("FUSE ({})", sub), true};
    }
    default:
      return {};
  }
}

std::string NetworkFileSystemProblem(const fs::path& path) {
  const fs::path at = ExistingAt(path);
  uint32_t f_type = 0;
  std::string mount_type;
  if (const char* seam = std::getenv("HANDRIG_TEST_FS_TYPE"); seam && *seam) {
    const std::string spec = seam;
    const size_t colon = spec.find(':');
    try {
      f_type = static_cast<uint32_t>(std::stoul(spec.substr(0, colon), nullptr, 0));
    } catch (const std::exception&) {
      ThrowInput("HANDRIG_TEST_FS_TYPE={}: not F_TYPE[:MOUNT_TYPE]", spec);
    }
    if (colon != std::string::npos) mount_type = spec.substr(colon + 1);
  } else {
    struct statfs st {};
    if (statfs(at.c_str(), &st) != 0) return {};  // unknown: the open itself will tell what is wrong
    f_type = static_cast<uint32_t>(st.f_type);
    mount_type = MountOf(at).type;
  }
  const FileSystemKind kind = ClassifyFileSystem(f_type, mount_type);
  if (!kind.network) return {};
  const std::string mount = MountPointOf(at);
  const std::string where = mount.empty() ? fmt::format("a network file system ({})", kind.name)
                                          : fmt::format("a network file system ({}, mounted at {})", kind.name, mount);
  const char* allow = std::getenv("HANDRIG_ALLOW_NETWORK_FS");
  if (allow && std::string_view(allow) == "1") {
    spdlog::warn(
        "{}: lies on {}; opened for writing anyway (HANDRIG_ALLOW_NETWORK_FS=1): let one machine at a time "
        "use it",
        path.string(), where);
    return {};
  }
  return fmt::format(
      "it lies on {}, where SQLite's locking does not hold between machines: edits could be lost or "
      "the file damaged. Keep the catalogue on a local disk, or share it through a PostgreSQL server; "
      "to write it here anyway (one machine at a time), give --allow-network-fs or set "
      "HANDRIG_ALLOW_NETWORK_FS=1",
      where);
}

std::string SqliteUri(const fs::path& path, const std::string& query) {
  const std::string p = path.string();
  std::string out = path.is_absolute() ? "file://" : "file:";
  for (const unsigned char c : p) {
    const bool plain = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-' ||
                       c == '.' || c == '_' || c == '~' || c == '/';
    out += plain ? std::string(1, static_cast<char>(c)) : fmt::format("%{:02X}", c);
  }
  return query.empty() ? out : out + "?" + query;
}

std::string StorageProblem(sqlite3* db, int rc, const fs::path& path) {
  const int primary = rc & 0xff;
  if (primary != SQLITE_FULL && primary != SQLITE_READONLY && primary != SQLITE_IOERR && primary != SQLITE_CANTOPEN &&
      primary != SQLITE_PERM)
    return {};
  const int error = db ? sqlite3_system_errno(db) : 0;
  const fs::path folder = FolderOf(path);
  if (primary == SQLITE_FULL || error == ENOSPC || error == EDQUOT)
    return fmt::format("disk full ({} free on the file system of {})", FreeSpaceText(folder), folder.string());
  if (primary == SQLITE_READONLY || error == EROFS || error == EACCES || error == EPERM) {
    const std::string reason = CatalogReadOnlyReason(path);
    return fmt::format("read-only ({})", reason.empty() ? std::string(db ? sqlite3_errmsg(db) : "") : reason);
  }
  return {};
}

sqlite3* OpenCatalogForReading(const fs::path& path) {
  const fs::path wal = path.string() + "-wal", shm = path.string() + "-shm";
  // Every connection reading a WAL catalogue maps at least one 32 KiB region of the -shm; a smaller one (SQLite
  // makes it 3 bytes before it maps it) was left by a connection that could not grow it (a full disk).
  std::error_code ec;
  const bool wal_data = HasBytes(wal), shm_in_use = Exists(shm) && fs::file_size(shm, ec) >= 32768 && !ec;
  // Without a -wal holding data and without a -shm in use (no connection is open on the file), immutable reads
  // exactly what the file holds; with them, only SQLite's locking protocol sees the newest committed state.
  const bool quiet_file = !wal_data && !shm_in_use;
  const std::string cannot_write = CatalogReadOnlyReason(path);
  // Where this user may write the catalogue, it is opened read-write with query_only on: nothing can be written
  // through it, and the last connection to close merges and removes the -wal and -shm, as a writer's does (a
  // mode=ro connection leaves both behind, owned by the reader, where another user's writer may not open them).
  const bool writable = cannot_write.empty();
  auto open = [&](bool immutable, sqlite3** db) {
    const std::string uri = SqliteUri(path, immutable ? "mode=ro&immutable=1" : writable ? "mode=rw" : "mode=ro");
    const int flags =
        (writable && !immutable ? SQLITE_OPEN_READWRITE : SQLITE_OPEN_READONLY) | SQLITE_OPEN_URI | SQLITE_OPEN_NOMUTEX;
    int rc = sqlite3_open_v2(uri.c_str(), db, flags, nullptr);
    if (rc != SQLITE_OK) return rc;
    // Another process may be opening (recovering the WAL, migrating) at the same moment: wait as writes do.
    sqlite3_busy_timeout(*db, 15000);
    rc = sqlite3_exec(*db, "PRAGMA query_only = ON", nullptr, nullptr, nullptr);
    if (rc != SQLITE_OK) return rc;
    return sqlite3_exec(*db, "SELECT count(*) FROM sqlite_master", nullptr, nullptr, nullptr);
  };
  sqlite3* db = nullptr;
  bool immutable = quiet_file && !writable;
  int rc = open(immutable, &db);
  if (rc != SQLITE_OK && !immutable && quiet_file && !StorageProblem(db, rc, path).empty()) {
    // A full disk (the -shm cannot be made) or a file system that refuses the -shm: nothing else has the file
    // open, so it is read as it is.
    sqlite3_close(db);
    db = nullptr;
    immutable = true;
    rc = open(true, &db);
  }
  if (rc == SQLITE_OK) return db;
  const std::string msg = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  const std::string storage = StorageProblem(db, rc, path);
  sqlite3_close(db);
  if ((rc & 0xff) == SQLITE_CORRUPT || (rc & 0xff) == SQLITE_NOTADB)
    ThrowInput("{}: corrupt catalogue ({}); the file was left as it is", path.string(), msg);
  if (wal_data && !cannot_write.empty())
    ThrowInput(
        "{}: cannot be read here: {} holds changes not yet merged into it, which SQLite reads only through {} "
        "and cannot make that file here: {}. Open it once where it can be written (any stage that writes "
        "merges them) and publish the file without the -wal",
        path.string(), wal.string(), shm.filename().string(), cannot_write);
  if (!storage.empty()) ThrowInput("{}: cannot read the catalogue: {}", path.string(), storage);
  ThrowInput("{}: cannot open the catalogue ({})", path.string(), msg);
}

}  // namespace handrig
