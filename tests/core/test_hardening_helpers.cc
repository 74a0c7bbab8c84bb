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

#include "core/error.h"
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
