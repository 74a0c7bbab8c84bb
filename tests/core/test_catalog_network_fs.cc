// Issue 23: a SQLite catalogue on a network file system (NFS, SMB/CIFS, FUSE such as sshfs) is refused for
// writing, naming the file and the file system and pointing at a PostgreSQL server, unless overridden
// (HANDRIG_ALLOW_NETWORK_FS=1, --allow-network-fs); readers are not refused.
#include <catch2/catch.hpp>
#include <cstdlib>
#include <optional>
#include <string>

#include "core/catalog.h"
#include "core/catalog_storage.h"
#include "core/error.h"
#include "tests/core/catalog_fixture.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

// Sets (or unsets, with nullopt) an environment variable for a scope, restoring what was there.
class ScopedEnv {
 public:
  ScopedEnv(const char* name, std::optional<std::string> value) : name_(name) {
    if (const char* old = std::getenv(name)) old_ = old;
    Set(value);
  }
  ~ScopedEnv() { Set(old_); }
  void Set(const std::optional<std::string>& value) {
    if (value)
      setenv(name_, value->c_str(), 1);
    else
      unsetenv(name_);
  }

 private:
  const char* name_;
  std::optional<std::string> old_;
};

std::string OpenError(const fs::path& path, OpenMode mode) {
  try {
    Catalog c(path, mode);
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

int FilesIn(const fs::path& dir) {
  int n = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir)) ++n;
  return n;
}

}  // namespace

TEST_CASE("statfs f_type values are classified: network file systems by magic number, FUSE by the mount's type",
          "[catalog][storage][network]") {
  // Local file systems (and tmpfs, a near neighbour of 9P's number).
  for (const uint32_t local : {0xEF53u, 0x58465342u, 0x9123683Eu, 0x794C7630u, 0x01021994u, 0x2FC12FC1u, 0x4D44u}) {
    INFO(std::hex << local);
    const FileSystemKind k = ClassifyFileSystem(local, "ext4");
    CHECK_FALSE(k.network);
    CHECK(k.name.empty());
  }
  auto network = [](uint32_t f_type, const char* mount_type) {
    const FileSystemKind k = ClassifyFileSystem(f_type, mount_type);
    return k.network ? k.name : std::string("local");
  };
  CHECK(network(0x6969, "nfs4") == "NFS");
  CHECK(network(0x6969, "") == "NFS");
  CHECK(network(0x517B, "smbfs") == "SMB/CIFS");
  CHECK(network(0xFF534D42, "cifs") == "SMB/CIFS");
  CHECK(network(0xFE534D42, "smb3") == "SMB/CIFS");
  CHECK(network(0x01021997, "9p") == "9P");
  CHECK(network(0x00C36400, "ceph") == "CephFS");
  CHECK(network(0x5346414F, "afs") == "AFS");
  CHECK(network(0x0BD00BD0, "lustre") == "Lustre");
  // FUSE: the mount's type tells sshfs from a local FUSE file system; one it does not know counts as shared.
  CHECK(network(0x65735546, "fuse.sshfs") == "FUSE (sshfs)");
  CHECK(network(0x65735546, "fuse.rclone") == "FUSE (rclone)");
  CHECK(network(0x65735546, "fuse.glusterfs") == "FUSE (glusterfs)");
  CHECK(network(0x65735546, "fuse") == "FUSE");
  CHECK(network(0x65735546, "") == "FUSE");
  CHECK(network(0x65735546, "fuseblk") == "local");
  CHECK(network(0x65735546, "fuse.fuse-overlayfs") == "local");
  CHECK(network(0x65735546, "fuse.squashfuse") == "local");
}

TEST_CASE("a catalogue on a network file system is refused for writing, naming it, unless overridden",
          "[catalog][storage][network]") {
  // A mock, only because no NFS server (nor SMB share, nor sshfs) can be mounted where the tests run: the file
  // system's kind is injected through the test seam HANDRIG_TEST_FS_TYPE in place of what statfs and
  // /proc/self/mounts say; the open itself is the real one.
  test::TempDir dir;
  const fs::path db = dir / "c.db";
  {
    Catalog c(db, OpenMode::kCreate);
    test::FillSmallCatalog(c);
  }
  ScopedEnv allow("HANDRIG_ALLOW_NETWORK_FS", std::nullopt);
  ScopedEnv seam("HANDRIG_TEST_FS_TYPE", "0x6969:nfs4");
  const int files = FilesIn(dir.path());
  for (const OpenMode mode : {OpenMode::kReadWrite, OpenMode::kCreate}) {
    const std::string e = OpenError(db, mode);
    INFO(e);
    CHECK_THAT(e, Catch::StartsWith(db.string() + ": refused for writing: it lies on a network file system (NFS"));
    CHECK_THAT(e, Catch::Contains("a PostgreSQL server") && Catch::Contains("--allow-network-fs") &&
                      Catch::Contains("HANDRIG_ALLOW_NETWORK_FS=1"));
  }
  // A new catalogue there is refused before anything is made.
  const std::string created = OpenError(dir / "new.db", OpenMode::kCreate);
  CHECK_THAT(created, Catch::StartsWith((dir / "new.db").string() + ": cannot create the catalogue: it lies on a "
                                                                    "network file system (NFS"));
  CHECK(FilesIn(dir.path()) == files);
  // Readers are not refused.
  {
    const Catalog ro(db, OpenMode::kReadOnly);
    CHECK(ro.Sessions().size() == 1);
  }
  seam.Set("0x65735546:fuse.sshfs");
  CHECK_THAT(OpenError(db, OpenMode::kReadWrite), Catch::Contains("network file system (FUSE (sshfs)"));
  seam.Set("0xFF534D42:cifs");
  CHECK_THAT(OpenError(db, OpenMode::kReadWrite), Catch::Contains("network file system (SMB/CIFS"));
  // A local FUSE file system is not refused.
  seam.Set("0x65735546:fuseblk");
  CHECK(OpenError(db, OpenMode::kReadWrite).empty());
  // The override: written anyway.
  seam.Set("0x6969:nfs");
  allow.Set("1");
  CHECK(OpenError(db, OpenMode::kReadWrite).empty());
  CHECK(OpenError(dir / "new.db", OpenMode::kCreate).empty());
  CHECK(fs::exists(dir / "new.db"));
  allow.Set("0");  // only 1 overrides
  CHECK_FALSE(OpenError(db, OpenMode::kReadWrite).empty());
}

TEST_CASE("every stage's --allow-network-fs overrides the network file system refusal", "[catalog][cli][network]") {
  // A mock, as above: no network file system can be mounted here, so HANDRIG_TEST_FS_TYPE says NFS.
  test::TempDir dir;
  const std::string tool = "env -u HANDRIG_ALLOW_NETWORK_FS HANDRIG_TEST_FS_TYPE=0x6969:nfs " +
                           (test::BinDir() / "handrig-catalog").string();
  const fs::path db = dir / "c.db";
  std::string out;
  CHECK(test::Run(tool + " init --catalog " + db.string(), &out) == 1);
  INFO(out);
  CHECK_THAT(out, Catch::Contains(db.string()) && Catch::Contains("NFS") && Catch::Contains("a PostgreSQL server"));
  CHECK_FALSE(fs::exists(db));
  CHECK(test::Run(tool + " init --catalog " + db.string() + " --allow-network-fs", &out) == 0);
  CHECK(fs::exists(db));
  // Commands that only read work without it.
  CHECK(test::Run(tool + " info --catalog " + db.string(), &out) == 0);
  CHECK(test::Run(tool + " check --catalog " + db.string(), &out) == 0);
}
