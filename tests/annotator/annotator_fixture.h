// A synthetic session for the annotator's tests: handrig-synth (10 cameras, 480x270 FFV1, 6 frames, many
// confident outliers), handrig-import, handrig-triangulate and handrig-fit into a catalogue, made once per test
// process; each test gets its own copy of the catalogue (the footage folder is shared, read only).
#pragma once

#include <QApplication>
#include <catch2/catch.hpp>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>

#include "core/catalog.h"
#include "tests/test_util.h"

namespace handrig::test {

inline std::string Bin(const char* name) { return (BinDir() / name).string(); }

// The one QApplication of the test process (offscreen).
// Never destroyed: a QApplication torn down among the static destructors, after Qt's own globals, crashes.
inline void EnsureQtApp() {
  static QApplication* app = nullptr;
  if (app) return;
  setenv("QT_QPA_PLATFORM", "offscreen", 1);
  static int argc = 1;
  static char name[] = "test_annotator";
  static char* argv[] = {name, nullptr};
  app = new QApplication(argc, argv);
}

struct AnnotatorSession {
  std::filesystem::path folder;   // footage, detections, ground truth
  std::filesystem::path catalog;  // the pristine catalogue (copy it before writing)
};

inline const AnnotatorSession& SharedSession() {
  static TempDir dir;
  static AnnotatorSession s;
  if (!s.catalog.empty()) return s;
  s.folder = dir / "session";
  s.catalog = dir / "pristine.db";
  const std::string db = s.catalog.string();
  std::string out;
  INFO(out);
  REQUIRE(Run(Bin("handrig-synth") + " --log-level warn --out " + s.folder.string() + " --catalog " + db +
                  " --session ann --cameras 10 --frames 6 --resolution 480x270 --calibration-frames 0 --codec ffv1"
                  " --noise-px 1.5 --outlier-rate 0.15 --outlier-confident 0.8 --seed 5",
              &out) == 0);
  REQUIRE(Run(Bin("handrig-import") + " --quiet --catalog " + db + " --input " + s.folder.string(), &out) == 0);
  REQUIRE(Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session ann", &out) == 0);
  REQUIRE(Run(Bin("handrig-fit") + " --log-level warn --catalog " + db + " --session ann", &out) == 0);
  return s;
}

// A writable copy of the shared catalogue in `dir`.
inline std::filesystem::path CopyCatalog(const TempDir& dir, const std::string& name = "c.db") {
  const auto& s = SharedSession();
  const std::filesystem::path to = dir / name;
  std::filesystem::copy_file(s.catalog, to);
  return to;
}

}  // namespace handrig::test
