// Issue 19's honest refusals, through the executables: a catalogue that cannot be written (a read-only file,
// folder or mount: a published dataset) is read by every command that only reads and refused by writers as
// read-only, never corrupt; a full disk is "disk full" with the free space and leaves the catalogue sound; a
// failed init leaves nothing; an unwritable --summary-json is refused before any work; thread counts are bounded.
//
// Root ignores file permissions, so the permission cases run the executables as `nobody` (setpriv) when the
// tests run as root, and as the user otherwise; the mount cases need root (tmpfs mounts) and say so when skipped.
#include <sys/stat.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <fstream>
#include <nlohmann/json.hpp>

#include "calibration/bundle.h"
#include "core/catalog.h"
#include "core/machine.h"
#include "tests/hardening/hardening_fixture.h"

using namespace handrig;
using namespace handrig::test;
namespace fs = std::filesystem;

namespace {

constexpr uid_t kNobody = 65534;

bool IsRoot() { return geteuid() == 0; }

std::string Quote(const std::string& a) {
  std::string q = "'";
  for (char c : a) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

// Runs an executable of build/bin under `timeout 60`; as `nobody` when `unprivileged` and the tests run as root
// (root may write any file whatever its permissions).
int ExecAs(bool unprivileged, const std::string& exe, const std::vector<std::string>& args, std::string* output) {
  std::string cmd = "timeout 60 ";
  if (unprivileged && IsRoot()) cmd += "setpriv --reuid=65534 --regid=65534 --clear-groups ";
  cmd += (BinDir() / exe).string();
  for (const auto& a : args) cmd += " " + Quote(a);
  return Run(cmd, output);
}

// Who the unprivileged runs are: `nobody` under root, the user otherwise.
uid_t RunnerUid() { return IsRoot() ? kNobody : geteuid(); }

void Own(const fs::path& p, uid_t uid, mode_t mode) {
  if (IsRoot()) REQUIRE(chown(p.c_str(), uid, static_cast<gid_t>(uid == 0 ? 0 : kNobody)) == 0);
  REQUIRE(chmod(p.c_str(), mode) == 0);
}

std::vector<std::string> Names(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  return out;
}

size_t Runs(const fs::path& db) { return Catalog(db, OpenMode::kReadOnly).Runs().size(); }

// A tmpfs mounted at `dir` for the test's life (root only); `ok` false, with `why`, where it cannot be mounted.
class Tmpfs {
 public:
  Tmpfs(const fs::path& dir, const std::string& size) : dir_(dir) {
    fs::create_directories(dir);
    if (!IsRoot()) {
      why = "not root: tmpfs mounts need root";
      return;
    }
    std::string out;
    ok = Run("mount -t tmpfs -o size=" + size + " tmpfs " + Quote(dir.string()), &out) == 0;
    if (!ok) why = "mount -t tmpfs failed: " + out;
  }
  ~Tmpfs() {
    if (ok) Run("umount " + Quote(dir_.string()));
  }
  void ReadOnly() { REQUIRE(Run("mount -o remount,ro " + Quote(dir_.string())) == 0); }
  void ReadWrite() { REQUIRE(Run("mount -o remount,rw " + Quote(dir_.string())) == 0); }
  // Writes a filler file until the file system takes no byte more.
  void Fill(const std::string& name = "filler") {
    std::ofstream out(dir_ / name, std::ios::binary);
    const std::string block(4096, 'x');
    while (out.write(block.data(), block.size()) && out.flush()) {
    }
    out.close();
    // Partial pages: fill byte by byte what is left.
    for (int i = 0; i < 8192; ++i) {
      std::ofstream more(dir_ / name, std::ios::binary | std::ios::app);
      if (!(more.put('x') && more.flush())) break;
    }
  }
  bool ok = false;
  std::string why;

 private:
  fs::path dir_;
};

// The reading commands on `db` (as `unprivileged` says), each exit 0; export writes into `out`.
void ReadersWork(bool unprivileged, const fs::path& db, const fs::path& out) {
  std::string text;
  INFO(text);
  CHECK(ExecAs(unprivileged, "handrig-catalog", {"info", "--catalog", db.string()}, &text) == 0);
  CHECK_THAT(text, Catch::Contains("keypoints2d"));
  CHECK(ExecAs(unprivileged, "handrig-catalog", {"check", "--catalog", db.string()}, &text) == 0);
  CHECK_THAT(text, Catch::Contains("0 problem(s)"));
  CHECK(ExecAs(unprivileged, "handrig-catalog", {"list", "sessions", "--catalog", db.string()}, &text) == 0);
  CHECK_THAT(text, Catch::Contains("hr"));
  CHECK(ExecAs(unprivileged, "handrig-catalog",
               {"export", "--catalog", db.string(), "--sequence", "take", "--format", "csv", "--out", out.string()},
               &text) == 0);
  CHECK(fs::exists(out / "take.csv"));
  CHECK_THAT(text, !Catch::Contains("corrupt"));
}

// A writer (handrig-triangulate) on `db`: exit 1, "read-only" with `reason`, never "corrupt"; the file unchanged.
void WriterSaysReadOnly(bool unprivileged, const fs::path& db, const std::string& reason) {
  const uint64_t before = HashFile(db);
  std::string text;
  CHECK(ExecAs(unprivileged, "handrig-triangulate", {"--quiet", "--catalog", db.string(), "--session", "hr"}, &text) ==
        1);
  INFO(text);
  CHECK_THAT(text, Catch::Contains("read-only") && Catch::Contains(reason) && Catch::Contains(db.string()));
  CHECK_THAT(text, !Catch::Contains("corrupt"));
  CHECK(HashFile(db) == before);
}

}  // namespace

TEST_CASE("A catalogue whose file cannot be written is read by info, check, list and export, writers say read-only",
          "[hardening][readonly]") {
  TempDir dir;
  Own(dir.path(), 0, 0755);
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  // The published dataset: the file read-only to the runner, its folder theirs (so only the file's permission
  // stops a writer); the -wal and -shm files a reader would leave are not made.
  const fs::path pub = dir / "pub";
  fs::create_directory(pub);
  fs::copy_file(db, pub / "c.db");
  Own(pub, RunnerUid(), 0755);
  Own(pub / "c.db", 0, 0444);
  const fs::path out = dir / "out";
  fs::create_directory(out);
  Own(out, RunnerUid(), 0755);
  ReadersWork(true, pub / "c.db", out);
  CHECK(Names(pub) == std::vector<std::string>{"c.db"});
  WriterSaysReadOnly(true, pub / "c.db", "the file's permissions (permissions 0444");
  CHECK(Names(pub) == std::vector<std::string>{"c.db"});
  Own(pub / "c.db", 0, 0644);
}

TEST_CASE("A catalogue in a folder that cannot be written is read by every reader, writers say read-only",
          "[hardening][readonly]") {
  TempDir dir;
  Own(dir.path(), 0, 0755);
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  // The file the runner's own, its folder not: SQLite could not make the -wal and -shm a WAL database needs.
  const fs::path pub = dir / "pub";
  fs::create_directory(pub);
  fs::copy_file(db, pub / "c.db");
  Own(pub / "c.db", RunnerUid(), 0644);
  Own(pub, 0, 0555);
  if (!IsRoot()) Own(pub, geteuid(), 0555);
  const fs::path out = dir / "out";
  fs::create_directory(out);
  Own(out, RunnerUid(), 0755);
  ReadersWork(true, pub / "c.db", out);
  WriterSaysReadOnly(true, pub / "c.db", "its folder " + pub.string() + " does not let this user");
  // A new catalogue in such a folder: refused as read-only, nothing made.
  std::string text;
  CHECK(ExecAs(true, "handrig-catalog", {"init", "--catalog", (pub / "new.db").string()}, &text) == 1);
  CHECK_THAT(text, Catch::Contains("read-only") && Catch::Contains("new.db"));
  CHECK(Names(pub) == std::vector<std::string>{"c.db"});
  Own(pub, IsRoot() ? 0 : geteuid(), 0755);
}

TEST_CASE("A catalogue on a read-only mount is read, writers say read-only naming the mount", "[hardening][readonly]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  Tmpfs mount(dir / "ro", "16m");
  if (!mount.ok) {
    WARN("skipped: " << mount.why);
    return;
  }
  fs::copy_file(db, dir / "ro" / "c.db");
  mount.ReadOnly();
  const fs::path pub = dir / "ro" / "c.db";
  ReadersWork(false, pub, dir / "out");
  {
    // In-process too: the stages' read-only open.
    Catalog c(pub, OpenMode::kReadOnly);
    CHECK(c.FindSession("hr"));
  }
  WriterSaysReadOnly(false, pub, "mounted read-only (at " + (dir / "ro").string() + ")");
  std::string text;
  CHECK(ExecAs(false, "handrig-catalog", {"init", "--catalog", (dir / "ro" / "new.db").string()}, &text) == 1);
  CHECK_THAT(text, Catch::Contains("read-only") && Catch::Contains("mounted read-only"));
  // A summary on the read-only mount: refused before the run, nothing committed.
  const uint64_t before = HashFile(db);
  const size_t runs = Runs(db);
  CHECK(ExecAs(false, "handrig-triangulate",
               {"--quiet", "--catalog", db.string(), "--session", "hr", "--summary-json",
                (dir / "ro" / "s.json").string()},
               &text) == 1);
  CHECK_THAT(text, Catch::Contains("--summary-json") && Catch::Contains("read-only"));
  CHECK(HashFile(db) == before);
  CHECK(Runs(db) == runs);
  // Output folders and files on the read-only mount: refused before any work, naming the option and why.
  for (const fs::path& out : {dir / "ro", dir / "ro" / "new-folder"}) {
    CHECK(ExecAs(false, "handrig-catalog",
                 {"export", "--catalog", db.string(), "--sequence", "take", "--format", "csv", "--out", out.string()},
                 &text) == 1);
    INFO(text);
    CHECK_THAT(text, Catch::Contains("--out") && Catch::Contains(out.string()) && Catch::Contains("read-only"));
  }
  CHECK(ExecAs(false, "handrig-generate", {"train", "--catalog", db.string(), "--out", (dir / "ro" / "m.pt").string()},
               &text) == 1);
  CHECK_THAT(text, Catch::Contains("--out") && Catch::Contains("m.pt") && Catch::Contains("read-only"));
  CHECK(Names(dir / "ro") == std::vector<std::string>{"c.db"});
  mount.ReadWrite();
}

TEST_CASE("A full disk says disk full with the free space, the catalogue stays sound, a freed disk works",
          "[hardening][diskfull]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  const auto size = fs::file_size(db);
  Tmpfs mount(dir / "full", std::to_string(size / 1024 + 512) + "k");
  if (!mount.ok) {
    WARN("skipped: " << mount.why);
    return;
  }
  const fs::path full = dir / "full" / "c.db";
  fs::copy_file(db, full);
  mount.Fill();
  std::string text;
  // A writer: disk full, with the free space and the file; never corrupt.
  CHECK(ExecAs(false, "handrig-triangulate", {"--quiet", "--catalog", full.string(), "--session", "hr"}, &text) == 1);
  {
    INFO(text);
    CHECK_THAT(text, Catch::Contains("disk full") && Catch::Contains("free on the file system of") &&
                         Catch::Contains(full.string()));
    CHECK_THAT(text, !Catch::Contains("corrupt"));
  }
  // Still sound, and readable on the full disk.
  CHECK(ExecAs(false, "handrig-catalog", {"check", "--catalog", full.string()}, &text) == 0);
  CHECK_THAT(text, Catch::Contains("0 problem(s)"));
  // A disk that fills during the run: the writer starts, its write-ahead log cannot grow.
  fs::remove(dir / "full" / "filler");
  {
    std::ofstream keep(dir / "full" / "filler2", std::ios::binary);
    const std::string block(64 * 1024, 'y');
    const auto space = fs::space(dir / "full");
    for (uintmax_t left = space.available; left > 96 * 1024; left -= block.size())
      keep.write(block.data(), block.size());
  }
  const int rc =
      ExecAs(false, "handrig-triangulate", {"--quiet", "--catalog", full.string(), "--session", "hr"}, &text);
  INFO(text);
  if (rc != 0) {
    CHECK(rc == 1);
    CHECK_THAT(text, Catch::Contains("disk full") && Catch::Contains("free on the file system of"));
    CHECK_THAT(text, !Catch::Contains("corrupt"));
  }
  CHECK(ExecAs(false, "handrig-catalog", {"check", "--catalog", full.string()}, &text) == 0);
  // Freed: the same writer works.
  fs::remove(dir / "full" / "filler2");
  CHECK(ExecAs(false, "handrig-triangulate", {"--quiet", "--catalog", full.string(), "--session", "hr"}, &text) == 0);
  CHECK(ExecAs(false, "handrig-catalog", {"check", "--catalog", full.string()}, &text) == 0);
}

TEST_CASE("init on a full disk leaves nothing, and a retry on the freed disk makes the catalogue",
          "[hardening][diskfull]") {
  TempDir dir;
  Tmpfs mount(dir / "full", "256k");
  if (!mount.ok) {
    WARN("skipped: " << mount.why);
    return;
  }
  mount.Fill();
  const fs::path db = dir / "full" / "new.db";
  std::string text;
  CHECK(ExecAs(false, "handrig-catalog", {"init", "--catalog", db.string()}, &text) == 1);
  {
    INFO(text);
    CHECK_THAT(text, Catch::Contains("disk full") && Catch::Contains("new.db") && Catch::Contains("free"));
  }
  CHECK(Names(dir / "full") == std::vector<std::string>{"filler"});
  fs::remove(dir / "full" / "filler");
  CHECK(ExecAs(false, "handrig-catalog", {"init", "--catalog", db.string()}, &text) == 0);
  CHECK(ExecAs(false, "handrig-catalog", {"check", "--catalog", db.string()}, &text) == 0);
  CHECK(Names(dir / "full") == std::vector<std::string>{"new.db"});
}

TEST_CASE("An unwritable --summary-json is refused before any work, a summary that fails after the commit says so",
          "[hardening][summary]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  fs::create_directory(dir / "adir");
  WriteFile(dir / "afile", "x");
  const uint64_t before = HashFile(db);
  const size_t runs = Runs(db);
  std::string text;
  for (const auto& [summary, says] :
       std::vector<std::pair<fs::path, std::string>>{{dir / "missing" / "s.json", "missing is nothing"},
                                                     {dir / "adir", "is a directory"},
                                                     {dir / "afile" / "s.json", "afile is a regular file"}}) {
    CHECK(ExecAs(false, "handrig-triangulate",
                 {"--quiet", "--catalog", db.string(), "--session", "hr", "--summary-json", summary.string()},
                 &text) == 1);
    INFO(text);
    CHECK_THAT(text, Catch::Contains("--summary-json") && Catch::Contains(says));
    CHECK(HashFile(db) == before);
    CHECK(Runs(db) == runs);
  }
  // A folder the runner may not write (as nobody under root; the user's own 0555 folder otherwise).
  fs::create_directory(dir / "closed");
  Own(dir / "closed", IsRoot() ? 0 : geteuid(), 0555);
  Own(dir.path(), 0, 0755);
  CHECK(ExecAs(true, "handrig-catalog",
               {"info", "--catalog", db.string(), "--summary-json", (dir / "closed" / "s.json").string()}, &text) == 1);
  CHECK_THAT(text, Catch::Contains("--summary-json") && Catch::Contains("permission denied"));
  CHECK(Names(dir / "closed").empty());
  Own(dir / "closed", IsRoot() ? 0 : geteuid(), 0755);

  // The disk fills during the run: the run is committed, the message says only the summary is missing, and no
  // temporary file is left.
  Tmpfs mount(dir / "full", "64k");
  if (!mount.ok) {
    WARN("skipped (the summary on a full disk): " << mount.why);
    return;
  }
  mount.Fill();
  CHECK(ExecAs(false, "handrig-triangulate",
               {"--quiet", "--catalog", db.string(), "--session", "hr", "--summary-json",
                (dir / "full" / "s.json").string()},
               &text) == 1);
  INFO(text);
  CHECK_THAT(text, Catch::Contains("disk full") && Catch::Contains("committed") &&
                       Catch::Contains("only the summary is missing"));
  CHECK(Runs(db) == runs + 1);
  CHECK(Names(dir / "full") == std::vector<std::string>{"filler"});
}

TEST_CASE("Thread counts beyond the machine are refused naming the option, the value and the bound",
          "[hardening][threads]") {
  TempDir dir;
  const fs::path db = dir / "c.db";
  MakeCatalogue(dir.path(), db);
  const uint64_t before = HashFile(db);
  const std::string bound = std::to_string(MaxThreads());
  std::string text;
  for (const auto& [exe, args] : std::vector<std::pair<std::string, std::vector<std::string>>>{
           {"handrig-triangulate", {"--session", "hr"}},
           {"handrig-fit", {"--session", "hr"}},
           {"handrig-import", {"--detections", (dir / "csv").string(), "--session", "hr", "--sequence", "take9"}}}) {
    std::vector<std::string> all = {"--catalog", db.string(), "--threads", "100000"};
    all.insert(all.end(), args.begin(), args.end());
    CHECK(ExecAs(false, exe, all, &text) == 1);
    INFO(exe << ": " << text);
    CHECK_THAT(text, Catch::Contains("--threads 100000") && Catch::Contains("at most " + bound));
    CHECK(HashFile(db) == before);
  }
  BundleOptions bundle;
  bundle.threads = 100000;
  CHECK_THROWS_WITH(bundle.Check(), Catch::Contains("--threads 100000") && Catch::Contains("at most " + bound));
  bundle.threads = MaxThreads();
  CHECK_NOTHROW(bundle.Check());
  // handrig-synth's corpus mode (motions only): one beyond the bound is refused too.
  CHECK(ExecAs(false, "handrig-synth",
               {"--catalog", (dir / "synth.db").string(), "--no-footage", "--session", "corpus", "--threads",
                std::to_string(MaxThreads() + 1)},
               &text) == 1);
  CHECK_THAT(text,
             Catch::Contains("--threads " + std::to_string(MaxThreads() + 1)) && Catch::Contains("at most " + bound));
  CHECK_FALSE(fs::exists(dir / "synth.db"));
}
