#include <fmt/format.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <fstream>
#include <sstream>
#include <thread>

#include "capture/video_io.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/npy.h"
#include "generation/model.h"
#include "motion_fixture.h"
#include "tests/test_util.h"

// libtorch brings glog's CHECK macro: Catch's must win.
#undef CHECK
#include <catch2/catch.hpp>

namespace handrig {
namespace {
namespace fs = std::filesystem;

std::string Exe() { return (test::BinDir() / "handrig-generate").string(); }

// A small training command on `catalog`, writing `out`.
std::string TrainCommand(const fs::path& catalog, const fs::path& out, int steps) {
  return fmt::format(
      "{} train --catalog {} --out {} --window 16 --stride 8 --d-model 32 --layers 2 --heads 2 --ff 64 "
      "--diffusion-steps 100 --batch 4 --steps {} --threads 1 --checkpoint-steps 5 --checkpoint-minutes 0 "
      "--progress-seconds 0 --seed 9 --representation local --name resumable",
      Exe(), catalog.string(), out.string(), steps);
}

std::map<std::string, torch::Tensor> Weights(const fs::path& path) {
  LoadedCheckpoint c = LoadCheckpoint(path, torch::kCPU);
  std::map<std::string, torch::Tensor> w;
  for (const auto& p : c.model->named_parameters()) w[p.key()] = p.value().clone();
  return w;
}

int64_t StepOf(const fs::path& path) { return LoadCheckpoint(path, torch::kCPU).meta.step; }

TEST_CASE("a training run killed with SIGKILL and resumed continues the same run", "[train][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "synthK", 2, 32, 3);
  }
  // The reference: one uninterrupted run of 60 steps.
  std::string log;
  REQUIRE(test::Run(TrainCommand(catalog, dir / "straight.pt", 60), &log) == 0);
  INFO(log);
  CHECK(log.find("steps/s") != std::string::npos);  // the progress line
  CHECK(log.find("left") != std::string::npos);

  // The same run, killed with SIGKILL once a checkpoint is stored, then resumed to 60 steps.
  const fs::path killed = dir / "killed.pt";
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    // Far more steps than it will live for; --steps is not part of the run's identity.
    execl("/bin/sh", "sh", "-c", (TrainCommand(catalog, killed, 100000) + " >/dev/null 2>&1").c_str(), nullptr);
    _exit(127);
  }
  const fs::path resume = killed.string() + ".resume";
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  int64_t stored = 0;
  while (std::chrono::steady_clock::now() < deadline) {
    if (fs::exists(resume)) {
      try {
        stored = StepOf(resume);
      } catch (const InputError&) {
        stored = 0;  // mid-rename is impossible (atomic), but be tolerant of a racing first write
      }
      if (stored >= 10) break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  // The shell's child is the trainer (or the shell became it): SIGKILL both.
  std::string pids;
  test::Run(fmt::format("pgrep -P {}", pid), &pids);
  for (std::istringstream in(pids); in;) {
    int child = 0;
    if (in >> child) kill(child, SIGKILL);
  }
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  REQUIRE(stored >= 10);
  const int64_t at_kill = StepOf(resume);
  INFO("killed after step " << at_kill);
  REQUIRE(at_kill < 60);

  // Without --resume the stored run is protected.
  std::string out;
  CHECK(test::Run(TrainCommand(catalog, killed, 60), &out) == 1);
  CHECK(out.find("--resume") != std::string::npos);
  // A different run cannot resume it.
  CHECK(test::Run(TrainCommand(catalog, killed, 60) + " --resume --lr 0.01", &out) == 1);
  REQUIRE(test::Run(TrainCommand(catalog, killed, 60) + " --resume", &out) == 0);
  INFO(out);
  CHECK(StepOf(killed) == 60);
  const auto a = Weights(dir / "straight.pt"), b = Weights(killed);
  REQUIRE(a.size() == b.size());
  for (const auto& [k, v] : a) {
    INFO(k);
    CHECK(torch::allclose(v, b.at(k), 1e-5, 1e-6));
  }
  Catalog c(catalog, OpenMode::kReadOnly);
  const auto row = c.FindModel("resumable");
  REQUIRE(row);
  CHECK(nlohmann::json::parse(row->metrics_json)["step"] == 60);
}

TEST_CASE("Ctrl-C during training checkpoints the step reached and exits 130", "[train][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "synthI", 2, 32, 4);
  }
  const fs::path out = dir / "interrupted.pt", resume = out.string() + ".resume", summary = dir / "summary.json";
  const pid_t pid = fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    const std::string cmd =
        "exec " + TrainCommand(catalog, out, 100000) + " --summary-json " + summary.string() + " >/dev/null 2>&1";
    execl("/bin/sh", "sh", "-c", cmd.c_str(), nullptr);
    _exit(127);
  }
  // Once a few steps are stored (the run is in its training loop), press Ctrl-C.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  int64_t stored = 0;
  while (std::chrono::steady_clock::now() < deadline && stored < 10) {
    if (fs::exists(resume)) {
      try {
        stored = StepOf(resume);
      } catch (const InputError&) {
        stored = 0;
      }
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  kill(pid, SIGINT);
  int status = 0;
  waitpid(pid, &status, 0);
  REQUIRE(stored >= 10);
  REQUIRE(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 130);
  // The checkpoint holds the step it stopped at (past the last periodic one), as does the summary.
  std::ifstream in(summary);
  const auto j = nlohmann::json::parse(in);
  const int64_t end = j.at("end_step");
  CHECK(j.at("interrupted") == true);
  CHECK(end >= stored);
  CHECK(StepOf(out) == end);
  CHECK(StepOf(resume) == end);
  // And the run continues from there.
  std::string log;
  REQUIRE(test::Run(TrainCommand(catalog, out, end + 3) + " --resume", &log) == 0);
  CHECK(StepOf(out) == end + 3);
}

TEST_CASE("handrig-generate samples the three tasks to the catalogue, NPZ files and videos", "[sample][cli]") {
  test::TempDir dir;
  const fs::path catalog = dir / "c.sqlite";
  std::vector<std::string> names;
  {
    Catalog c(catalog, OpenMode::kCreate);
    names = test::AddSyntheticSession(c, "synthS", 2, 24, 5);
  }
  std::string out;
  REQUIRE(test::Run(TrainCommand(catalog, dir / "m.pt", 5), &out) == 0);
  REQUIRE(test::Run(fmt::format("{} info --model {}", Exe(), (dir / "m.pt").string()), &out) == 0);
  CHECK(out.find("local (393 features per frame)") != std::string::npos);
  CHECK(out.find("trained steps   5") != std::string::npos);

  for (const std::string task : {"unconstrained", "inbetween", "trajectory"}) {
    INFO(task);
    const fs::path folder = dir / task;
    const std::string cmd = fmt::format(
        "{} sample --catalog {} --model {} --task {} --sequence {} --count 2 --steps 5 --seed 3 --out {} "
        "--summary-json {}",
        Exe(), catalog.string(), (dir / "m.pt").string(), task, names[1], folder.string(), (dir / "s.json").string());
    REQUIRE(test::Run(cmd, &out) == 0);
    const auto npz = ReadNpz(folder / fmt::format("resumable_{}_seed3_000.npz", task));
    const size_t F = 16;  // the window; the 24-frame sequence is longer
    CHECK(npz.at("fit_joints").shape == std::vector<size_t>({F, 2, 21, 3}));
    CHECK(npz.at("global_orient").shape == std::vector<size_t>({F, 2, 3}));
    CHECK(npz.at("hand_pose").shape == std::vector<size_t>({F, 2, 45}));
    CHECK(npz.at("transl").shape == std::vector<size_t>({F, 2, 3}));
    CHECK(npz.at("betas").shape == std::vector<size_t>({F, 2, 10}));
    CHECK(npz.at("fit_joints").descr == "<f4");
    // The video: one frame per motion frame, three panels.
    VideoReader video(folder / fmt::format("resumable_{}_seed3_000.mkv", task));
    CHECK(video.width() == 960);
    CHECK(CountVideoFrames(folder / fmt::format("resumable_{}_seed3_000.mkv", task)) == int64_t(F));
    CHECK_FALSE(fs::exists(folder / fmt::format("resumable_{}_seed3_001.mkv", task)));  // --videos 1
  }
  Catalog c(catalog, OpenMode::kReadOnly);
  const auto motions = c.GeneratedMotions();
  REQUIRE(motions.size() == 6);
  CHECK(motions[2].task == "inbetween");
  CHECK(motions[2].num_frames == 16);
  CHECK(motions[2].joints.size() == 16u * 42 * 3);
  CHECK(nlohmann::json::parse(motions[2].condition_json)["sequence"] == names[1]);
}

TEST_CASE("handrig-generate refuses bad input with exit 1 naming it", "[cli]") {
  test::TempDir dir;
  std::string out;
  CHECK(test::Run(fmt::format("{} info --model {}", Exe(), (dir / "missing.pt").string()), &out) == 1);
  CHECK(out.find("missing.pt") != std::string::npos);
  test::WriteFile(dir / "junk.pt", "not a checkpoint");
  CHECK(test::Run(fmt::format("{} info --model {}", Exe(), (dir / "junk.pt").string()), &out) == 1);
  CHECK(out.find("junk.pt") != std::string::npos);
  const fs::path catalog = dir / "c.sqlite";
  {
    Catalog c(catalog, OpenMode::kCreate);
    test::AddSyntheticSession(c, "synthB", 1, 20, 5);
  }
  CHECK(test::Run(
            fmt::format("{} train --catalog {} --out {} --window 30", Exe(), catalog.string(), (dir / "x.pt").string()),
            &out) == 1);
  CHECK(out.find("30 consecutive frames") != std::string::npos);
  CHECK(test::Run(fmt::format("{} train --catalog {} --out {} --session nosuch", Exe(), catalog.string(),
                              (dir / "x.pt").string()),
                  &out) == 1);
  CHECK(out.find("nosuch") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "x.pt"));
}

}  // namespace
}  // namespace handrig
