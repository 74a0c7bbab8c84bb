// handrig-record as users run it: record until SIGINT, exit codes, recover and replay registration.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "capture/session_layout.h"
#include "core/catalog.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

const char* kRig = R"([rig]
name = "cli"
sync = "software"
fps = 30
[output]
codec = "ffv1"
segment_s = 1
[disk]
min_free_mb = 1
max_used_percent = 100
[defaults]
backend = "synthetic"
width = 64
height = 48
[[cameras]]
name = "c"
count = 3
)";

}  // namespace

TEST_CASE("handrig-record stops in order on SIGINT and registers the recording", "[record_cli]") {
  test::TempDir dir;
  test::WriteFile(dir / "rig.toml", kRig);
  const std::string exe = (test::BinDir() / "handrig-record").string();
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    const std::string config = (dir / "rig.toml").string(), out = (dir / "s").string(),
                      catalog = (dir / "c.db").string(), summary = (dir / "sum.json").string();
    freopen("/dev/null", "w", stderr);
    execl(exe.c_str(), exe.c_str(), "record", "--config", config.c_str(), "--out", out.c_str(), "--catalog",
          catalog.c_str(), "--session", "cli_take", "--summary-json", summary.c_str(), nullptr);
    _exit(127);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(2500));
  kill(pid, SIGINT);
  int status = 0;
  waitpid(pid, &status, 0);
  REQUIRE(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "sum.json"));
  CHECK(summary["stop_reason"] == "signal");
  CHECK(summary["registered"]["holes"] == 0);
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  const auto session = catalog.FindSession("cli_take");
  REQUIRE(session);
  CHECK(catalog.Cameras(session->id).size() == 3);
  CHECK(catalog.Recordings(session->id).size() >= 6);  // 1 s segments
  const auto runs = catalog.Runs();
  REQUIRE(runs.size() == 1);
  CHECK(runs[0].stage == "record");
  CHECK(nlohmann::json::parse(runs[0].options_json)["rig"]["cameras"] == 3);
}

TEST_CASE("handrig-record: bad config exits 1 naming it, recover and replay register folders", "[record_cli]") {
  test::TempDir dir;
  const std::string exe = (test::BinDir() / "handrig-record").string();
  test::WriteFile(dir / "bad.toml", std::string(kRig) + "colour = 1\n");
  std::string out;
  CHECK(test::Run(exe + " record --config " + (dir / "bad.toml").string() + " --out " + (dir / "x").string() +
                      " --catalog " + (dir / "c.db").string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("bad.toml") && Catch::Contains("colour"));
  CHECK_FALSE(fs::exists(dir / "x"));
  test::WriteFile(dir / "rig.toml", kRig);
  CHECK(test::Run(exe + " check --config " + (dir / "rig.toml").string(), &out) == 0);
  CHECK(test::Run(exe + " record --config " + (dir / "rig.toml").string() + " --out " + (dir / "s").string() +
                      " --frames 20 --no-register",
                  &out) == 0);
  // A crashed-looking folder: a partial sidecar line. replay refuses it, recover registers it.
  {
    std::ofstream sidecar(dir / "s" / SidecarPath("c01", "motion", 0), std::ios::app);
    sidecar << "20,21,5";
  }
  CHECK(test::Run(exe + " replay --input " + (dir / "s").string() + " --catalog " + (dir / "c.db").string(), &out) ==
        1);
  CHECK_THAT(out, Catch::Contains("recover"));
  CHECK(test::Run(exe + " recover " + (dir / "s").string() + " --catalog " + (dir / "c.db").string() +
                      " --summary-json " + (dir / "r.json").string(),
                  &out) == 0);
  const auto r = nlohmann::json::parse(test::ReadFile(dir / "r.json"));
  CHECK(r["frames"] == 20);
  CHECK(r["dropped_lines"] == 1);
  CHECK(r["holes"] == 0);
  // The same footage registered again for replay, under another name.
  fs::resize_file(dir / "s" / SidecarPath("c01", "motion", 0),
                  fs::file_size(dir / "s" / SidecarPath("c01", "motion", 0)) - 7);
  CHECK(test::Run(
            exe + " replay --session " + (dir / "s").string() + " --name again --catalog " + (dir / "c.db").string(),
            &out) == 0);
  // The old spelling (--session DIR) still registers, with a deprecation warning.
  CHECK_THAT(out, Catch::Contains("deprecated") && Catch::Contains("--input"));
  // --input DIR with --session NAME: the catalogue name, as in the other stages.
  CHECK(test::Run(
            exe + " replay --input " + (dir / "s").string() + " --session third --catalog " + (dir / "c.db").string(),
            &out) == 0);
  CHECK_THAT(out, !Catch::Contains("deprecated"));
  CHECK(test::Run(exe + " replay --input " + (dir / "s").string() + " --session fourth --name fifth --catalog " +
                      (dir / "c.db").string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("two sessions"));
  Catalog catalog(dir / "c.db", OpenMode::kReadOnly);
  CHECK(catalog.Sessions().size() == 3);
  CHECK(catalog.FindSequence("again_motion"));
  CHECK(catalog.FindSequence("third_motion"));
}
