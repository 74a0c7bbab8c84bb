// The guarded helpers every stage uses for bad input: SafeText (any bytes into messages and JSON), the path
// checks (special files refused, never opened), and checked numbers (range before any cast).
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "core/error.h"
#include "core/machine.h"
#include "core/number.h"
#include "core/paths.h"
#include "core/safe_text.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

TEST_CASE("SafeText escapes every invalid UTF-8 byte and keeps valid text", "[hardening]") {
  CHECK(SafeText("caméra ✓ 手") == "caméra ✓ 手");
  CHECK(SafeText("cam\xff") == "cam\\xFF");
  CHECK(SafeText("\xc3\x28") == "\\xC3(");                        // a lead byte without its continuation
  CHECK(SafeText("\xed\xa0\x80") == "\\xED\\xA0\\x80");           // a UTF-16 surrogate
  CHECK(SafeText("\xc0\xaf") == "\\xC0\\xAF");                    // an overlong '/'
  CHECK(SafeText("\xf4\x90\x80\x80") == "\\xF4\\x90\\x80\\x80");  // above U+10FFFF
  CHECK(SafeText(std::string("a\0b", 3)) == "a\\x00b");
  CHECK(SafeText("\xe2\x9c") == "\\xE2\\x9C");  // truncated at the end
  // Idempotent: an escaped message stays as it is.
  CHECK(SafeText(SafeText("x\xfe")) == SafeText("x\xfe"));
  CHECK(IsValidUtf8("ok ✓"));
  CHECK_FALSE(IsValidUtf8("no\x80"));
  // ThrowInput escapes the message it builds: what() of any refusal is valid UTF-8, and valid text is kept.
  try {
    ThrowInput("{}: camera '{}' ✓", "f\xff.csv", std::string("c\xc3"));
  } catch (const InputError& e) {
    CHECK(std::string(e.what()) == "f\\xFF.csv: camera 'c\\xC3' ✓");
    CHECK(IsValidUtf8(e.what()));
  }
}

TEST_CASE("Any bytes in a JSON summary dump without throwing", "[hardening]") {
  nlohmann::json j;
  j["camera"] = "cam\xff\xfe";
  j["bad\xc3key"] = {"v\xe9rifi\xe9", 1, nullptr};
  CHECK_THROWS(j.dump());  // what the writers did before
  const std::string text = DumpJson(j, 2);
  const auto back = nlohmann::json::parse(text);
  CHECK(back["camera"] == "cam\\xFF\\xFE");
  CHECK(back["bad\\xC3key"][0] == "v\\xE9rifi\\xE9");
  // A message quoting the bytes goes into a summary (RunStage logs it through SafeText too).
  try {
    ThrowInput("{}: label '{}' is neither Left nor Right", "cam00/000001.json",
               "L\xe9"
               "ft");
  } catch (const InputError& e) {
    CHECK(SafeText(e.what()) == "cam00/000001.json: label 'L\\xE9ft' is neither Left nor Right");
    CHECK(nlohmann::json::parse(DumpJson({{"error", e.what()}}))["error"] ==
          "cam00/000001.json: label 'L\\xE9ft' is neither Left nor Right");
  }
}

namespace {

// A UNIX socket bound at `path` (closed at the end of the test; the file stays until the folder goes).
int BindSocket(const fs::path& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  std::snprintf(addr.sun_path, sizeof(addr.sun_path), "%s", path.c_str());
  REQUIRE(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0);
  return fd;
}

std::string Refusal(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST_CASE("Special files are refused by name, a FIFO never opened", "[hardening]") {
  test::TempDir dir;
  const fs::path fifo = dir / "fifo.csv", loop = dir / "loop.toml", dangling = dir / "dangling.yml",
                 folder = dir / "folder.npz", file = dir / "file.txt", sock = dir / "s.sock";
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  fs::create_symlink(loop, loop);
  fs::create_symlink(dir / "missing", dangling);
  fs::create_directory(folder);
  test::WriteFile(file, "x");
  const int s = BindSocket(sock);

  const auto start = std::chrono::steady_clock::now();
  CHECK_THAT(Refusal([&] { ExpectFile(fifo, "detections file"); }),
             Catch::Contains("detections file") && Catch::Contains("fifo.csv") && Catch::Contains("FIFO"));
  // Reading goes through the same check: no open(2) on the FIFO, so no hang.
  CHECK_THAT(Refusal([&] { ReadFileBytes(fifo, "--config"); }), Catch::Contains("FIFO"));
  CHECK(std::chrono::steady_clock::now() - start < std::chrono::seconds(2));
  CHECK_THAT(Refusal([&] { ExpectFile("/dev/null", "--model"); }), Catch::Contains("character device"));
  CHECK_THAT(Refusal([&] { ExpectFile(sock, "--file"); }), Catch::Contains("socket"));
  CHECK_THAT(Refusal([&] { ExpectFile(loop, "rig config"); }), Catch::Contains("symlink loop"));
  CHECK_THAT(Refusal([&] { ExpectFile(dangling, "calibration file"); }),
             Catch::Contains("dangling symlink") && Catch::Contains("missing"));
  CHECK_THAT(Refusal([&] { ExpectFile(folder, ".npz archive"); }), Catch::Contains("a directory, not a regular file"));
  CHECK_THAT(Refusal([&] { ExpectFile(dir / "nothing", "--npz"); }), Catch::Contains("no such file"));
  CHECK(Refusal([&] { ExpectFile(file, "x"); }).empty());
  CHECK(ReadFileBytes(file, "x") == "x");

  CHECK_THAT(Refusal([&] { ExpectDirectory(file, "--detections"); }), Catch::Contains("regular file, not a directory"));
  CHECK_THAT(Refusal([&] { ExpectDirectory(loop, "--input"); }), Catch::Contains("symlink loop"));
  CHECK(Refusal([&] { ExpectDirectory(folder, "x"); }).empty());

  // Output folders: created when they can be, refused when something else is in the way.
  CHECK(Refusal([&] { ExpectOutputDirectory(dir / "new" / "deeper", "--out"); }).empty());
  CHECK(fs::is_directory(dir / "new" / "deeper"));
  CHECK_THAT(Refusal([&] { ExpectOutputDirectory(fifo, "--out"); }), Catch::Contains("FIFO"));
  CHECK_THAT(Refusal([&] { ExpectOutputDirectory(file / "sub", "--out"); }),
             Catch::Contains("cannot create") && Catch::Contains("regular file"));
  CHECK_THAT(Refusal([&] { ExpectOutputFile(folder, "--summary-json"); }), Catch::Contains("directory"));
  CHECK_THAT(Refusal([&] { ExpectOutputFile(dir / "nofolder" / "x.json", "--summary-json"); }),
             Catch::Contains("its folder"));
  CHECK(Refusal([&] { ExpectOutputFile(dir / "fresh.json", "--summary-json"); }).empty());
  ::close(s);
}

TEST_CASE("Checked numbers refuse overflow, NaN and ranges before a cast", "[hardening]") {
  CHECK(ParseDouble("1.5", "x") == 1.5);
  CHECK_THAT(Refusal([] { ParseDouble("1e400", "line 3, column 'x'"); }),
             Catch::Contains("line 3, column 'x'") && Catch::Contains("beyond the range of a double"));
  CHECK_THAT(Refusal([] { ParseDouble("nan", "x"); }), Catch::Contains("NaN"));
  CHECK_THAT(Refusal([] { ParseDouble("12abc", "x"); }), Catch::Contains("not a number"));
  CHECK_THAT(Refusal([] { ParseDouble("5", "fps", 1, 4); }), Catch::Contains("[1, 4]"));
  CHECK(ParseInt("42", "n") == 42);
  CHECK(ParseInt("3e2", "n") == 300);
  CHECK_THAT(Refusal([] { ParseInt("3.5", "frame"); }), Catch::Contains("not an integer"));
  CHECK_THAT(Refusal([] { ParseInt("99999999999999999999", "frame"); }), Catch::Contains("beyond a 64-bit integer"));
  CHECK_THAT(Refusal([] { ParseInt("-1", "frame", 0, kMaxFrameIndex); }), Catch::Contains("outside [0, 2147483647]"));
  CHECK(CheckedInt<int>(640.0, "width") == 640);
  CHECK_THAT(Refusal([] { CheckedInt<int>(1e300, "width"); }), Catch::Contains("width"));
  CHECK_THAT(Refusal([] { CheckedInt<int>(2147483648.0, "width"); }), Catch::Contains("[-2147483648, 2147483647]"));
  CHECK_THAT(Refusal([] { CheckedInt<int64_t>(9223372036854775808.0, "frame"); }), Catch::Contains("not an integer"));
  CHECK_THAT(Refusal([] { CheckedInt<int>(std::numeric_limits<double>::quiet_NaN(), "height"); }),
             Catch::Contains("height"));
  CHECK(CheckedNarrow<int>(int64_t{7}, "count") == 7);
  CHECK_THAT(Refusal([] { CheckedNarrow<int>(int64_t{4294967936}, "width"); }), Catch::Contains("4294967936"));
  CHECK_THAT(Refusal([] { CheckRange(1e308, "focal length fx (px)", 1e-3, 1e7); }),
             Catch::Contains("outside the accepted range [0.001, 10000000]"));
}

TEST_CASE("Names people type: UTF-8, no control or direction characters, not blank, at most 64 bytes",
          "[hardening][names]") {
  CHECK(TextNameProblem("alice").empty());
  CHECK(TextNameProblem("Zoë Łukasz").empty());
  CHECK(TextNameProblem("山田 太郎").empty());
  CHECK(TextNameProblem(std::string(64, 'a')).empty());
  CHECK_THAT(TextNameProblem(""), Catch::Contains("empty"));
  CHECK_THAT(TextNameProblem(std::string(65, 'a')), Catch::Contains("65 bytes") && Catch::Contains("at most 64"));
  CHECK_THAT(TextNameProblem("al\xffice"), Catch::Contains("not valid UTF-8") && Catch::Contains("offset 2"));
  CHECK_THAT(TextNameProblem("\xed\xa0\x80"), Catch::Contains("not valid UTF-8"));
  CHECK_THAT(TextNameProblem(std::string("a\0b", 3)), Catch::Contains("control character (U+0000"));
  CHECK_THAT(TextNameProblem("a\nb"), Catch::Contains("control character (U+000A"));
  CHECK_THAT(TextNameProblem("a\x7f"), Catch::Contains("control character (U+007F"));
  CHECK_THAT(TextNameProblem("a\xc2\x85"), Catch::Contains("control character (U+0085"));  // C1 NEL
  CHECK_THAT(TextNameProblem("a\xe2\x80\xae" "b"), Catch::Contains("text-direction"));    // U+202E
  CHECK_THAT(TextNameProblem("a\xe2\x80\xa8" "b"), Catch::Contains("U+2028"));
  CHECK_THAT(TextNameProblem("   "), Catch::Contains("blank"));
  CHECK_THAT(TextNameProblem("\xe3\x80\x80"), Catch::Contains("blank"));  // an ideographic space only
  CHECK_THAT(TextNameProblem(" bob"), Catch::Contains("start or end with a space"));
  CHECK_THROWS_WITH(CheckTextName("ev\x1b[2Je", "--annotator"),
                    Catch::Contains("--annotator 'ev\\x1B[2Je'") && Catch::Contains("control character"));
  CHECK_NOTHROW(CheckTextName("eve", "--annotator"));
  // Printable quoting: controls and direction marks escaped, invalid bytes as SafeText writes them, idempotent.
  CHECK(PrintableText("a\tb\xff\xe2\x80\xae") == "a\\x09b\\xFF\\u{202E}");
  CHECK(PrintableText(PrintableText("a\tb\xff")) == PrintableText("a\tb\xff"));
  CHECK(PrintableText("caméra ✓") == "caméra ✓");
}

TEST_CASE("WriteFileAtomic replaces a file whole and leaves no temporary, a refused output path is named",
          "[hardening][paths]") {
  test::TempDir dir;
  const fs::path p = dir / "s.json";
  WriteFileAtomic(p, "one\n", "--summary-json");
  WriteFileAtomic(p, "two\n", "--summary-json");
  CHECK(test::ReadFile(p) == "two\n");
  size_t files = 0;
  for (const auto& e : fs::directory_iterator(dir.path())) files += e.is_regular_file();
  CHECK(files == 1);
  // The umask's permissions, not mkstemp's 0600.
  struct stat st {};
  REQUIRE(stat(p.c_str(), &st) == 0);
  const mode_t mask = umask(022);
  umask(mask);
  CHECK((st.st_mode & 0777) == (0666 & ~mask));
  CHECK_THROWS_WITH(WriteFileAtomic(dir / "no" / "s.json", "x", "--summary-json"),
                    Catch::Contains("--summary-json") && Catch::Contains("s.json"));
  CHECK_NOTHROW(ExpectWritableOutputFile(dir / "new.json", "--summary-json"));
  CHECK_FALSE(fs::exists(dir / "new.json"));
  CHECK_THROWS_WITH(ExpectWritableOutputFile(dir / "no" / "s.json", "--summary-json"),
                    Catch::Contains("its folder") && Catch::Contains("nothing"));
  CHECK_THROWS_WITH(ExpectWritableOutputFile(dir.path(), "--summary-json"), Catch::Contains("is a directory"));
  CHECK_THAT(WriteErrorText(p, ENOSPC), Catch::Contains("disk full") && Catch::Contains("free on the file system of"));
  CHECK_THAT(WriteErrorText(p, EROFS), Catch::Contains("read-only"));
}

TEST_CASE("Thread counts are bounded by the machine's cores", "[hardening][threads]") {
  CHECK(AvailableCores() >= 1);
  CHECK(MaxThreads() == kThreadsPerCore * AvailableCores());
  CHECK_NOTHROW(CheckThreads(0, "--threads"));
  CHECK_NOTHROW(CheckThreads(MaxThreads(), "--threads"));
  CHECK_THROWS_WITH(CheckThreads(MaxThreads() + 1, "--threads"),
                    Catch::Contains(fmt::format("--threads {}: at most {}", MaxThreads() + 1, MaxThreads())));
  CHECK_THROWS_WITH(CheckThreads(-1, "--threads"), Catch::Contains("must not be negative"));
  CHECK_THROWS_WITH(CheckThreads(100000, "prefetch_threads"), Catch::Contains("prefetch_threads 100000"));
}

TEST_CASE("A new catalogue is made at a temporary name and linked into place: only the file remains",
          "[hardening][catalog]") {
  test::TempDir dir;
  const fs::path db = dir / "c.db";
  {
    Catalog a(db, OpenMode::kCreate);
    CHECK(a.schema_version() == kCatalogSchemaVersion);
    Catalog b(db, OpenMode::kCreate);  // opens the one made
    CHECK(b.schema_version() == kCatalogSchemaVersion);
  }
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir.path())) names.push_back(e.path().filename().string());
  CHECK(names == std::vector<std::string>{"c.db"});
  struct stat st {};
  REQUIRE(stat(db.c_str(), &st) == 0);
  const mode_t mask = umask(022);
  umask(mask);
  CHECK((st.st_mode & 0777) == (0666 & ~mask));
  // A read-only open of it reads; the in-memory catalogue of the tests and the fuzzer still opens.
  CHECK(Catalog(db, OpenMode::kReadOnly).Sessions().empty());
  CHECK(Catalog(":memory:", OpenMode::kCreate).schema_version() == kCatalogSchemaVersion);
}
