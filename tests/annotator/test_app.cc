// handrig-annotate as a process: scripted edits persisted for a new process, kill -9 after an edit, two
// annotators on one catalogue, --screenshot, bad input.
#include <pwd.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <QImage>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <thread>
#include <tuple>

#include "core/catalog_annotation.h"
#include "tests/annotator/annotator_fixture.h"

namespace handrig {
namespace {

using test::TempDir;
namespace fs = std::filesystem;

std::string Annotate(const fs::path& db, const std::string& who) {
  return "env QT_QPA_PLATFORM=offscreen " + test::Bin("handrig-annotate") + " --log-level warn --catalog " + db.string() +
         " --session ann --annotator " + who;
}

// Starts a command in the background; returns its pid (the shell's exec'd process).
pid_t Spawn(const std::string& command) {
  const pid_t pid = fork();
  if (pid == 0) {
    execl("/bin/sh", "sh", "-c", ("exec " + command).c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  return pid;
}

bool WaitForFile(const fs::path& p, int seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(seconds);
  while (!fs::exists(p)) {
    if (std::chrono::steady_clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return true;
}

Keypoints2dRow ManualRow(const Catalog& c, int frame_index, const std::string& camera) {
  const auto seq = c.Sequences()[0];
  const auto frames = c.Frames(seq.id);
  camera_id_t cam;
  for (const auto& ci : c.Cameras(seq.session))
    if (ci.name == camera) cam = ci.id;
  for (const auto& row : c.Keypoints2dOfFrame(frames[frame_index].id, KeypointSource::kManual))
    if (row.camera == cam) return row;
  Keypoints2dRow none;
  none.points.fill(std::nanf(""));
  return none;
}

TEST_CASE("handrig-annotate: move, undo, redo, triangulate, submit, a new process finds it all", "[annotator][app]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  test::WriteFile(dir / "edit.txt",
                  "frame 2\n"
                  "place cam03 8 101.5 77.25\n"
                  "place cam03 8 120 90\n"  // move
                  "undo\n"                  // back to 101.5, 77.25
                  "redo\n"                  // 120, 90 again
                  "place cam05 29 64 32\n"
                  "occluded cam05 30\n"
                  "choose 2 cam09\n"
                  "triangulate\n"
                  "submit\n");
  std::string out;
  INFO(out);
  REQUIRE(test::Run(Annotate(db, "alice") + " --script " + (dir / "edit.txt").string() + " --summary-json " +
                        (dir / "s.json").string(),
                    &out) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  CHECK(summary["script"]["refused"] == 0);
  CHECK(summary["pending_writes"] == 0);
  {
    Catalog c(db, OpenMode::kReadOnly);
    const Keypoints2dRow row = ManualRow(c, 2, "cam03");
    CHECK(row.points[8 * 3] == 120.0f);
    CHECK(row.points[8 * 3 + 1] == 90.0f);
    const Keypoints2dRow row5 = ManualRow(c, 2, "cam05");
    CHECK(row5.points[29 * 3] == 64.0f);
    CHECK(row5.points[30 * 3 + 2] == 0.0f);
    const auto frames = c.Frames(c.Sequences()[0].id);
    CHECK_FALSE(frames[2].needs_review);
    const auto k = c.Keypoints3dOfFrame(frames[2].id);
    REQUIRE(k);
    CHECK(k->method == "annotated");
    const auto st = FrameStatusOf(c, frames[2].id);
    REQUIRE(st);
    CHECK(st->state == AnnotationState::kSubmitted);
    CHECK(st->annotator == "alice");
    const auto log = c.AnnotationsOfFrame(frames[2].id);
    std::vector<std::string> actions;
    for (const auto& a : log) actions.push_back(a.action);
    CHECK(actions == std::vector<std::string>{"place", "move", "undo move", "move", "place", "occluded", "submit"});
    const auto choices = ViewChoicesOfFrame(c, frames[2].id);
    REQUIRE(choices.size() == 1);
    CHECK(choices[0].slot == 2);
  }
  // A new annotator process shows the frame as it was left.
  test::WriteFile(dir / "check.txt",
                  "frame 2\nexpect-point cam03 8 120 90\nexpect-point cam05 29 64 32\n"
                  "expect-occluded cam05 30\nexpect-slot 2 cam09\nexpect-state submitted\n");
  CHECK(test::Run(Annotate(db, "bob") + " --script " + (dir / "check.txt").string(), &out) == 0);
  test::WriteFile(dir / "wrong.txt", "frame 2\nexpect-point cam03 8 101.5 77.25\n");
  CHECK(test::Run(Annotate(db, "bob") + " --script " + (dir / "wrong.txt").string(), &out) == 1);
}

TEST_CASE("a script's Submit of a joint placed in too few views and its point far outside the image are refused",
          "[annotator][app][submit]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  std::string out;
  INFO(out);
  test::WriteFile(dir / "s.txt",
                  "frame 1\n"
                  "clear-auto\n"             // only manual points count
                  "place cam03 29 100 80\n"  // right index3 in two views: too few for three
                  "place cam04 29 110 85\n"
                  "place cam05 29 2000 85\n"  // 5: far outside the 480x270 image
                  "submit\n"                  // 6
                  "expect-state in_progress\n");
  REQUIRE(test::Run(Annotate(db, "alice") + " --script " + (dir / "s.txt").string() + " --summary-json " +
                        (dir / "s.json").string(),
                    &out) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "s.json"));
  INFO(summary.dump(1));
  const auto& refusals = summary["script"]["refusals"];
  REQUIRE(refusals.size() == 2);
  CHECK(refusals[0]["line"] == 5);
  CHECK(refusals[0]["message"] ==
        "place: frame 1, cam05, right index3: (2000, 85) lies outside the 480x270 image (by more than 10 % of its "
        "width or height)");
  CHECK(refusals[1]["line"] == 6);
  CHECK(refusals[1]["message"].get<std::string>().find(
            "submit: frame 1: right index3: placed in 2 views but not triangulated") == 0);
  Catalog c(db, OpenMode::kReadOnly);
  const auto frames = c.Frames(c.Sequences()[0].id);
  CHECK(FrameStatusOf(c, frames[1].id)->state == AnnotationState::kInProgress);
  CHECK(std::isnan(ManualRow(c, 1, "cam05").points[29 * 3]));
}

TEST_CASE("an edit followed by kill -9 of the annotator is in the catalogue", "[annotator][app][kill]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  test::WriteFile(dir / "edit.txt", "frame 1\nplace cam02 12 140.5 66\nplace cam04 13 150 70\ntouch " +
                                        (dir / "edited").string() + "\nhold\n");
  const pid_t pid = Spawn(Annotate(db, "alice") + " --script " + (dir / "edit.txt").string());
  REQUIRE(WaitForFile(dir / "edited", 60));
  REQUIRE(kill(pid, SIGKILL) == 0);
  int status = 0;
  waitpid(pid, &status, 0);
  CHECK(WIFSIGNALED(status));
  Catalog c(db, OpenMode::kReadWrite);
  CHECK(ManualRow(c, 1, "cam02").points[12 * 3] == 140.5f);
  CHECK(ManualRow(c, 1, "cam04").points[13 * 3] == 150.0f);
  const auto frames = c.Frames(c.Sequences()[0].id);
  CHECK(c.AnnotationsOfFrame(frames[1].id).size() == 2);
  // The dead process's claim stays until it expires.
  const auto claims = LiveClaimsOfSequence(c, c.Sequences()[0].id);
  REQUIRE(claims.size() == 1);
  CHECK(claims[0].annotator == "alice");
}

TEST_CASE("two annotator processes on one catalogue: both edits kept, claims respected", "[annotator][app][two]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  const std::string a_ready = (dir / "a_ready").string(), b_done = (dir / "b_done").string();
  test::WriteFile(dir / "a.txt", "frame 0\nplace cam01 3 80 40\ntouch " + a_ready + "\nwait-file " + b_done +
                                     "\nplace cam01 4 81 41\nsubmit\n");
  test::WriteFile(dir / "b.txt", "wait-file " + a_ready +
                                     "\nframe 0\nplace cam01 3 10 10\nframe 1\n"
                                     "place cam01 3 90 45\nsubmit\ntouch " +
                                     b_done + "\n");
  const pid_t a = Spawn(Annotate(db, "alice") + " --script " + (dir / "a.txt").string() + " --summary-json " +
                        (dir / "a.json").string());
  // Bob opens on another frame: at start-up the tool claims its first frame, which must not race Alice's.
  const pid_t b = Spawn(Annotate(db, "bob") + " --frame 5 --script " + (dir / "b.txt").string() + " --summary-json " +
                        (dir / "b.json").string());
  int sa = 0, sb = 0;
  waitpid(b, &sb, 0);
  waitpid(a, &sa, 0);
  REQUIRE(WIFEXITED(sa));
  REQUIRE(WIFEXITED(sb));
  CHECK(WEXITSTATUS(sa) == 0);
  CHECK(WEXITSTATUS(sb) == 0);
  const auto bs = nlohmann::json::parse(test::ReadFile(dir / "b.json"));
  CHECK(bs["script"]["refused"] == 1);  // frame 0 was alice's
  REQUIRE(bs["script"]["refusals"].size() == 1);
  CHECK(bs["script"]["refusals"][0]["message"].get<std::string>().find("in progress by alice") != std::string::npos);
  const auto as = nlohmann::json::parse(test::ReadFile(dir / "a.json"));
  CHECK(as["script"]["refused"] == 0);
  Catalog c(db, OpenMode::kReadOnly);
  const Keypoints2dRow f0 = ManualRow(c, 0, "cam01");
  CHECK(f0.points[3 * 3] == 80.0f);  // not bob's 10
  CHECK(f0.points[4 * 3] == 81.0f);
  CHECK(ManualRow(c, 1, "cam01").points[3 * 3] == 90.0f);
  const auto statuses = FrameStatusesOfSequence(c, c.Sequences()[0].id);
  REQUIRE(statuses.size() == 2);
  CHECK(statuses[0].annotator == "alice");
  CHECK(statuses[1].annotator == "bob");
  CHECK(statuses[0].state == AnnotationState::kSubmitted);
  CHECK(statuses[1].state == AnnotationState::kSubmitted);
}

TEST_CASE(
    "a submitted frame stays its submitter's: another annotator's edits and Submit are refused, each refusal "
    "naming its own frame and reason",
    "[annotator][app][submitted]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  std::string out;
  INFO(out);
  test::WriteFile(dir / "alice.txt", "frame 2\nplace cam03 8 101.5 77.25\nsubmit\n");
  REQUIRE(test::Run(Annotate(db, "alice") + " --script " + (dir / "alice.txt").string(), &out) == 0);
  // Alice has left (her claim is released); Bob opens her submitted frame.
  test::WriteFile(dir / "bob.txt",
                  "frame 3\n"
                  "delete cam03 8\n"  // 2: nothing there to delete
                  "frame 2\n"
                  "place cam03 8 120 90\n"  // 4
                  "occluded cam05 30\n"     // 5
                  "submit\n"                // 6
                  "frame 4\n"
                  "delete cam03 8\n");  // 8
  REQUIRE(test::Run(Annotate(db, "bob") + " --script " + (dir / "bob.txt").string() + " --summary-json " +
                        (dir / "bob.json").string(),
                    &out) == 0);
  const auto bs = nlohmann::json::parse(test::ReadFile(dir / "bob.json"));
  INFO(bs.dump(1));
  CHECK(bs["script"]["applied"] == 0);
  CHECK(bs["script"]["refused"] == 5);
  const std::vector<std::tuple<int, int, std::string>> expected = {
      {2, 3, "delete: nothing to change in frame 3"},
      {4, 2, "place: frame 2 was submitted by alice and stays theirs"},
      {5, 2, "occluded: frame 2 was submitted by alice and stays theirs"},
      {6, 2, "submit: frame 2 was submitted by alice and stays theirs"},
      {8, 4, "delete: nothing to change in frame 4"}};
  const auto& refusals = bs["script"]["refusals"];
  REQUIRE(refusals.size() == expected.size());
  for (size_t i = 0; i < expected.size(); ++i) {
    CHECK(refusals[i]["line"] == std::get<0>(expected[i]));
    CHECK(refusals[i]["frame"] == std::get<1>(expected[i]));
    CHECK(refusals[i]["message"] == std::get<2>(expected[i]));
  }
  {
    Catalog c(db, OpenMode::kReadOnly);
    const auto frames = c.Frames(c.Sequences()[0].id);
    const auto st = FrameStatusOf(c, frames[2].id);
    REQUIRE(st);
    CHECK(st->state == AnnotationState::kSubmitted);
    CHECK(st->annotator == "alice");
    const Keypoints2dRow row = ManualRow(c, 2, "cam03");
    CHECK(row.points[8 * 3] == 101.5f);
    CHECK(std::isnan(ManualRow(c, 2, "cam05").points[30 * 3 + 2]));
    for (const auto& f : frames)
      for (const auto& a : c.AnnotationsOfFrame(f.id)) CHECK(a.annotator == "alice");
    CHECK(c.AnnotationsOfFrame(frames[2].id).size() == 2);  // place, submit
  }
  // The frame is still Alice's own: she may reopen and change it.
  test::WriteFile(dir / "alice2.txt", "frame 2\nplace cam03 8 100 70\nexpect-state in_progress\n");
  CHECK(test::Run(Annotate(db, "alice") + " --script " + (dir / "alice2.txt").string(), &out) == 0);
}

TEST_CASE("without --annotator and without $USER (env -i) the login name from the password database is used",
          "[annotator][app][names]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  const struct passwd* pw = getpwuid(geteuid());
  REQUIRE(pw != nullptr);  // the test runs as a user the password database knows
  const std::string login = pw->pw_name;
  test::WriteFile(dir / "edit.txt", "frame 2\nplace cam03 8 101.5 77.25\n");
  std::string out;
  INFO(out);
  // Nothing of the environment: no USER, no DISPLAY, no QT_QPA_PLATFORM (the tool picks offscreen itself).
  REQUIRE(test::Run("env -i " + test::Bin("handrig-annotate") + " --log-level warn --catalog " + db.string() +
                        " --session ann --script " + (dir / "edit.txt").string() + " --summary-json " +
                        (dir / "s.json").string(),
                    &out) == 0);
  CHECK(nlohmann::json::parse(test::ReadFile(dir / "s.json"))["annotator"] == login);
  Catalog c(db, OpenMode::kReadOnly);
  const auto frames = c.Frames(c.Sequences()[0].id);
  const auto log = c.AnnotationsOfFrame(frames[2].id);
  REQUIRE(log.size() == 1);
  CHECK(log[0].annotator == login);
  const auto st = FrameStatusOf(c, frames[2].id);
  REQUIRE(st);
  CHECK(st->annotator == login);
  // An empty $USER counts as none.
  test::WriteFile(dir / "edit2.txt", "frame 2\nplace cam03 8 110 80\n");
  CHECK(test::Run("env -i USER= " + test::Bin("handrig-annotate") + " --log-level warn --catalog " + db.string() +
                      " --session ann --script " + (dir / "edit2.txt").string(),
                  &out) == 0);
  const auto log2 = c.AnnotationsOfFrame(frames[2].id);
  REQUIRE(log2.size() == 2);
  CHECK(log2[1].annotator == login);
  CHECK(log2[1].action == "move");
}

TEST_CASE("handrig-annotate --screenshot writes the main window as PNG", "[annotator][app][screenshot]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  std::string out;
  INFO(out);
  REQUIRE(test::Run(Annotate(db, "alice") + " --frame 3 --screenshot " + (dir / "shot.png").string(), &out) == 0);
  const QImage shot((dir / "shot.png").c_str());
  REQUIRE_FALSE(shot.isNull());
  CHECK(shot.width() >= 1200);
  int orange = 0, blue = 0;
  for (int y = 0; y < shot.height(); y += 2)
    for (int x = 0; x < shot.width(); x += 2) {
      const QColor c = shot.pixelColor(x, y);
      orange += c.red() > 215 && c.green() < 110 && c.blue() < 90 && c.green() > 30;  // left-hand overlays
      blue += c.red() < 40 && c.green() > 195 && c.blue() > 110 && c.blue() < 190;    // right-hand overlays
    }
  CHECK(orange > 50);
  CHECK(blue > 50);
}

TEST_CASE("handrig-annotate refuses bad input with exit 1 and a message naming it", "[annotator][app][errors]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  std::string out;
  const std::string bin = "QT_QPA_PLATFORM=offscreen " + test::Bin("handrig-annotate") + " --catalog " + db.string();
  CHECK(test::Run(bin + " --annotator alice --screenshot x.png --session nope", &out) == 1);
  CHECK(out.find("nope") != std::string::npos);
  CHECK(test::Run(Annotate(db, "alice") + " --screenshot x.png --frame 999", &out) == 1);
  CHECK(out.find("999") != std::string::npos);
  CHECK(test::Run(Annotate(dir / "missing.db", "alice") + " --screenshot x.png", &out) == 1);
  CHECK(out.find("missing.db") != std::string::npos);
  test::WriteFile(dir / "bad.txt", "frame 0\nplace camXX 3 1 1\n");
  CHECK(test::Run(Annotate(db, "alice") + " --script " + (dir / "bad.txt").string(), &out) == 1);
  CHECK(out.find("bad.txt:2") != std::string::npos);
  CHECK(out.find("camXX") != std::string::npos);
  // A FIFO given as the script is refused by name, never opened (it would block forever).
  REQUIRE(::mkfifo((dir / "pipe").c_str(), 0600) == 0);
  CHECK(test::Run(Annotate(db, "alice") + " --script " + (dir / "pipe").string(), &out) == 1);
  CHECK(out.find("pipe is a FIFO") != std::string::npos);
}

}  // namespace
}  // namespace handrig
