#include "annotator/annotate_app.h"

#include <pwd.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <QApplication>
#include <QElapsedTimer>
#include <QPixmap>
#include <QThread>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>
#include <vector>

#include "annotator/annotation_model.h"
#include "annotator/main_window.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/paths.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

void ProcessEventsFor(int ms) {
  QElapsedTimer t;
  t.start();
  do {
    QApplication::processEvents(QEventLoop::AllEvents, 20);
    if (t.elapsed() < ms) QThread::msleep(std::min<qint64>(10, ms - t.elapsed()));
  } while (t.elapsed() < ms);
}

bool SaveScreenshot(MainWindow& window, const fs::path& png) {
  QApplication::processEvents();
  const QPixmap pixmap = window.grab();
  return pixmap.save(QString::fromStdString(png.string()), "PNG");
}

// Runs a script of edits through the model (tests and automation drive the real tool this way).
nlohmann::json RunScript(const fs::path& path, AnnotationModel& model, MainWindow& window) {
  ExpectFile(path, "--script");
  std::ifstream in(path);
  if (!in) ThrowInput("{}: cannot read the script", path.string());
  std::map<std::string, int> view_of;
  for (size_t c = 0; c < model.cameras().size(); ++c) view_of[model.cameras()[c].name] = static_cast<int>(c);
  int applied = 0, refused = 0, line_no = 0;
  nlohmann::json refusals = nlohmann::json::array();
  std::string line;
  auto fail = [&](const std::string& why) { ThrowInput("{}:{}: {}", path.string(), line_no, why); };
  auto camera = [&](std::istringstream& ss) {
    std::string name;
    ss >> name;
    const auto it = view_of.find(name);
    if (it == view_of.end()) fail("no camera named '" + name + "' in the session");
    return it->second;
  };
  auto joint = [&](std::istringstream& ss) {
    int j = -1;
    if (!(ss >> j) || j < 0 || j >= kFrameJoints) fail("joint must be 0..41");
    return j;
  };
  // Each refusal is reported with its own reason (the model's last_refusal, set by the command just run; never a
  // message left over from an earlier line) and the frame the tool is on after it.
  auto count = [&](bool ok) {
    if (ok) {
      ++applied;
    } else {
      ++refused;
      HR_CHECK(!model.last_refusal().empty(), "{}:{}: '{}' was refused without a reason", path.string(), line_no, line);
      refusals.push_back({{"line", line_no},
                          {"command", line},
                          {"frame", model.frame().info.index},
                          {"message", model.last_refusal()}});
    }
  };
  while (std::getline(in, line)) {
    ++line_no;
    std::istringstream ss(line);
    std::string cmd;
    if (!(ss >> cmd) || cmd[0] == '#') continue;
    if (cmd == "frame") {
      int64_t index = -1;
      ss >> index;
      int found = -1;
      for (size_t i = 0; i < model.frames().size(); ++i)
        if (model.frames()[i].index == index) found = static_cast<int>(i);
      if (found < 0) fail("the sequence has no frame " + std::to_string(index));
      model.GoToFrame(found);
    } else if (cmd == "place") {
      const int v = camera(ss), j = joint(ss);
      float x, y;
      if (!(ss >> x >> y)) fail("place CAMERA JOINT X Y");
      count(model.PlacePoint(v, j, x, y));
    } else if (cmd == "delete") {
      const int v = camera(ss), j = joint(ss);
      count(model.DeletePoint(v, j));
    } else if (cmd == "occluded") {
      const int v = camera(ss), j = joint(ss);
      count(model.MarkOccluded(v, j));
    } else if (cmd == "clear-current") {
      count(model.ClearCurrent(joint(ss)));
    } else if (cmd == "clear-auto") {
      count(model.ClearAuto());
    } else if (cmd == "clear-all") {
      count(model.ClearAll());
    } else if (cmd == "choose") {
      int slot = 0;
      if (!(ss >> slot) || slot < 1 || slot > kAnnotatorViews) fail("choose SLOT(1..6) CAMERA");
      count(model.ChooseView(slot - 1, camera(ss)));
    } else if (cmd == "undo") {
      count(model.Undo());
    } else if (cmd == "redo") {
      count(model.Redo());
    } else if (cmd == "triangulate") {
      count(model.Triangulate());
    } else if (cmd == "save") {
      count(model.Save());
    } else if (cmd == "submit") {
      count(model.Submit());
    } else if (cmd == "download") {
      std::string dir;
      ss >> dir;
      model.Download(dir);
    } else if (cmd == "screenshot") {
      std::string png;
      ss >> png;
      if (!SaveScreenshot(window, png)) ThrowInput("{}: cannot write the screenshot", png);
    } else if (cmd == "touch") {
      std::string file;
      ss >> file;
      std::ofstream(file) << "ok\n";
    } else if (cmd == "wait-file") {
      std::string file;
      ss >> file;
      QElapsedTimer t;
      t.start();
      while (!fs::exists(file)) {
        if (t.elapsed() > 60000) fail("waited 60 s for " + file);
        ProcessEventsFor(20);
      }
    } else if (cmd == "sleep") {
      int ms = 0;
      ss >> ms;
      ProcessEventsFor(ms);
    } else if (cmd == "expect-point") {
      // Checks what a reopened tool shows (tests use it to see that nothing was lost).
      const int v = camera(ss), j = joint(ss);
      float x, y;
      if (!(ss >> x >> y)) fail("expect-point CAMERA JOINT X Y");
      const auto& m = model.frame().views[v].manual;
      if (!(std::abs(m[j * 3] - x) < 1e-3f && std::abs(m[j * 3 + 1] - y) < 1e-3f))
        fail(fmt::format("expected joint {} of {} at ({}, {}), the frame has ({}, {})", j, model.cameras()[v].name, x,
                         y, m[j * 3], m[j * 3 + 1]));
    } else if (cmd == "expect-occluded") {
      const int v = camera(ss), j = joint(ss);
      if (model.frame().views[v].State(j, model.min_confidence()) != PointState::kOccluded)
        fail(fmt::format("expected joint {} marked occluded in {}", j, model.cameras()[v].name));
    } else if (cmd == "expect-cleared") {
      const int v = camera(ss), j = joint(ss);
      if (model.frame().views[v].State(j, model.min_confidence()) != PointState::kCleared)
        fail(fmt::format("expected joint {} cleared by Clear Auto in {}", j, model.cameras()[v].name));
    } else if (cmd == "expect-slot") {
      int slot = 0;
      if (!(ss >> slot) || slot < 1 || slot > kAnnotatorViews) fail("expect-slot SLOT(1..6) CAMERA");
      const int v = camera(ss);
      if (model.frame().slots[slot - 1] != v)
        fail(fmt::format("expected {} in slot {}", model.cameras()[v].name, slot));
    } else if (cmd == "expect-state") {
      std::string state;
      ss >> state;
      if (state != ToString(model.frame().status.state))
        fail(fmt::format("expected state {}, the frame is {}", state, ToString(model.frame().status.state)));
    } else if (cmd == "select") {
      window.SelectJoint(joint(ss));
    } else if (cmd == "check-label") {
      window.RunCheckLabel();
    } else if (cmd == "refresh") {
      model.Refresh();
    } else if (cmd == "hold") {
      // Stays up (as an annotator would) until killed or the window closes.
      while (window.isVisible()) ProcessEventsFor(50);
    } else {
      fail("unknown command '" + cmd + "'");
    }
    QApplication::processEvents();
  }
  return {{"applied", applied}, {"refused", refused}, {"refusals", refusals}};
}

// The default of --annotator and where it came from (for the text check's message).
struct NameFrom {
  std::string name;  // empty: none
  std::string from;
};

// $USER, else (cron, systemd units, env -i leave it unset) the login name of the effective user in the password
// database, as id -un prints it; empty when neither is known.
NameFrom DefaultAnnotator() {
  if (const char* user = std::getenv("USER"); user && *user)
    return {user, "$USER (the default of --annotator; give --annotator NAME)"};
  const uid_t uid = geteuid();
  long size = sysconf(_SC_GETPW_R_SIZE_MAX);
  std::vector<char> buffer(size > 0 ? static_cast<size_t>(size) : 16384);
  struct passwd entry {};
  struct passwd* found = nullptr;
  while (getpwuid_r(uid, &entry, buffer.data(), buffer.size(), &found) == ERANGE && buffer.size() < (1u << 20))
    buffer.resize(buffer.size() * 2);
  if (!found || !found->pw_name || !*found->pw_name) return {};
  return {found->pw_name, fmt::format("the login name of uid {} in the password database (the default of --annotator "
                                      "when $USER is not set; give --annotator NAME)",
                                      uid)};
}

}  // namespace

int RunAnnotate(int argc, char** argv) {
  CLI::App app{"handrig-annotate: fix occluded frames over the six least-occluded views (docs/annotator.md)"};
  CommonOptions common;
  AddCommonOptions(app, &common);
  AnnotationModelOptions options;
  const NameFrom default_name = DefaultAnnotator();
  options.annotator = default_name.name;
  std::optional<int64_t> frame;
  std::string screenshot, script;
  app.add_option("--session", options.session, "Session to annotate")->required();
  app.add_option("--sequence", options.sequence, "Sequence (default: the session's first)");
  app.add_option("--frame", frame, "Frame index to open (default: the first needing review)");
  auto* annotator = app.add_option("--annotator", options.annotator,
                                   "Your name in the catalogue (default: $USER, else your login name from the password "
                                   "database): UTF-8, no control characters, at most 64 bytes");
  app.add_option("--screenshot", screenshot, "Render the main window for --frame into this PNG and exit");
  app.add_option("--script", script, "Apply the edits of this file through the tool, then exit (docs/annotator.md)");
  app.add_option("--claim-ttl", options.claim_ttl_s, "Seconds before an unrenewed frame claim expires")
      ->capture_default_str();
  return RunStage(app, argc, argv, common, [&]() -> int {
    // A name from the environment is checked as one typed: it is stored with every edit and read by everyone.
    if (annotator->count() == 0 && !options.annotator.empty()) CheckTextName(options.annotator, default_name.from);
    options.Check();
    const bool headless = !screenshot.empty() || !script.empty();
    if (!std::getenv("QT_QPA_PLATFORM") && !std::getenv("DISPLAY") && !std::getenv("WAYLAND_DISPLAY")) {
      if (!headless) ThrowInput("no display: set DISPLAY, or QT_QPA_PLATFORM=offscreen with --screenshot/--script");
      setenv("QT_QPA_PLATFORM", "offscreen", 1);
    }
    int qt_argc = 1;
    char* qt_argv[] = {argv[0], nullptr};
    QApplication qapp(qt_argc, qt_argv);
    QApplication::setApplicationName("handrig-annotate");
    Catalog catalog(common.catalog, OpenMode::kReadWrite);  // a v1 catalogue migrates to v2 here
    AnnotationModel model(&catalog, options);
    int start = -1;
    if (frame) {
      for (size_t i = 0; i < model.frames().size(); ++i)
        if (model.frames()[i].index == *frame) start = static_cast<int>(i);
      if (start < 0) ThrowInput("--frame {}: sequence '{}' has no such frame", *frame, model.sequence().name);
    } else {
      start = model.NextNeedingReview();
      if (start < 0) start = 0;
      if (model.frames().size() > 1 && start != 0 && model.frames()[0].needs_review) start = 0;
    }
    model.GoToFrame(start);
    MainWindow window(&model);
    window.resize(1680, 1000);
    window.show();
    QApplication::processEvents();
    nlohmann::json summary = {{"session", options.session},
                              {"sequence", model.sequence().name},
                              {"annotator", options.annotator},
                              {"frame", model.frame().info.index}};
    if (!script.empty()) summary["script"] = RunScript(script, model, window);
    if (!screenshot.empty()) {
      if (!SaveScreenshot(window, screenshot)) ThrowInput("{}: cannot write the screenshot", screenshot);
      summary["screenshot"] = screenshot;
    }
    if (headless) {
      model.RetryPending();
      summary["pending_writes"] = model.pending_writes();
      WriteSummaryJson(common.summary_json, summary);
      spdlog::info("handrig-annotate: {}", DumpJson(summary));
      return 0;
    }
    const int rc = qapp.exec();
    WriteSummaryJson(common.summary_json, summary);
    return rc;
  });
}

}  // namespace handrig
