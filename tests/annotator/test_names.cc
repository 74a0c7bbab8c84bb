// Issue 19: an annotator's name that is no text (bytes that are not UTF-8, control characters, blank) is refused
// at the door, from --annotator and from $USER, before anything is written; a catalogue that already holds one
// (written by another program or an older handrig) downloads fine, escaped, and handrig-catalog check lists it.
#include <sqlite3.h>

#include <nlohmann/json.hpp>

#include "tests/annotator/annotator_fixture.h"

namespace handrig {
namespace {

using test::TempDir;
namespace fs = std::filesystem;

std::string Quote(const std::string& a) {
  std::string q = "'";
  for (char c : a) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

uint64_t Hash(const fs::path& p) {
  uint64_t h = 1469598103934665603ull;
  for (unsigned char c : test::ReadFile(p)) h = (h ^ c) * 1099511628211ull;
  return h;
}

void Sql(const fs::path& db, const std::string& sql) {
  sqlite3* h = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &h) == SQLITE_OK);
  char* err = nullptr;
  const int rc = sqlite3_exec(h, sql.c_str(), nullptr, nullptr, &err);
  INFO((err ? err : ""));
  sqlite3_free(err);
  sqlite3_exec(h, "PRAGMA wal_checkpoint(TRUNCATE)", nullptr, nullptr, nullptr);
  sqlite3_close(h);
  REQUIRE(rc == SQLITE_OK);
}

TEST_CASE("an annotator name that is no text is refused at the door, from --annotator and from $USER",
          "[annotator][app][names]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  test::WriteFile(dir / "edit.txt", "frame 2\nplace cam03 8 101.5 77.25\n");
  const uint64_t before = Hash(db);
  const std::string bin = "QT_QPA_PLATFORM=offscreen timeout 60 " + test::Bin("handrig-annotate") +
                          " --log-level warn --catalog " + db.string() + " --session ann --script " +
                          (dir / "edit.txt").string();
  std::string out;
  for (const auto& [name, says] : std::vector<std::pair<std::string, std::string>>{
           {"al\xff\xfeice", "not valid UTF-8"},
           {"eve\x1b[2J", "control character"},
           {"tab\there", "control character"},
           {"   ", "blank"},
           {" bob", "start or end with a space"},
           {"mallory\xe2\x80\xae" "gpj", "text-direction"},
           {std::string(65, 'a'), "at most 64"}}) {
    CHECK(test::Run(bin + " --annotator " + Quote(name), &out) == 1);
    INFO(name << ": " << out);
    CHECK_THAT(out, Catch::Contains("--annotator") && Catch::Contains(says));
    CHECK_THAT(out, !Catch::Contains("\x1b"));  // quoted printable, never sent raw to the terminal
    CHECK(Hash(db) == before);
  }
  // From the environment: named as $USER.
  CHECK(test::Run("env USER=" + Quote("r\xc3\x28oot") + " " + bin, &out) == 1);
  CHECK_THAT(out, Catch::Contains("$USER") && Catch::Contains("r\\xC3(oot") && Catch::Contains("UTF-8"));
  CHECK(Hash(db) == before);
  // A good name (UTF-8, not ASCII) is stored as given.
  CHECK(test::Run(bin + " --annotator " + Quote("Zoë Łukasz"), &out) == 0);
  Catalog c(db, OpenMode::kReadOnly);
  const auto frames = c.Frames(c.Sequences()[0].id);
  const auto log = c.AnnotationsOfFrame(frames[2].id);
  REQUIRE_FALSE(log.empty());
  CHECK(log.back().annotator == "Zoë Łukasz");
}

TEST_CASE("stored annotator names that are no text download escaped and handrig-catalog check lists them",
          "[annotator][app][names]") {
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  // Written as another program (or a handrig before issue 19) could: an edit log row, a status and a claim.
  int64_t frame_index = 0;
  {
    Catalog c(db, OpenMode::kReadOnly);
    const auto frames = c.Frames(c.Sequences()[0].id);
    frame_index = frames[1].index;
    const std::string f = std::to_string(frames[1].id.value);
    Sql(db, "INSERT INTO annotations(frame_id, annotator, created_at, action) VALUES(" + f +
                ", CAST(X'6576FF65' AS TEXT), '2026-12-22T10:00:00Z', 'place');"
                "INSERT INTO frame_status(frame_id, state, annotator, updated_at) VALUES(" +
                f + ", 'in_progress', CAST(X'6576FF65' AS TEXT), '2026-12-22T10:00:00Z');"
                "INSERT INTO view_choices(frame_id, slot, camera_id, annotator, chosen_at) SELECT " +
                f + ", 1, min(camera_id), 'bell' || char(7), '2026-12-22T10:00:00Z' FROM cameras;");
  }
  test::WriteFile(dir / "down.txt", "frame 0\ndownload " + (dir / "down").string() + "\n");
  std::string out;
  CHECK(test::Run("QT_QPA_PLATFORM=offscreen timeout 60 " + test::Bin("handrig-annotate") +
                      " --log-level warn --catalog " + db.string() + " --session ann --annotator alice --script " +
                      (dir / "down.txt").string() + " --summary-json " + (dir / "s.json").string(),
                  &out) == 0);
  INFO(out);
  const auto seq = Catalog(db, OpenMode::kReadOnly).Sequences()[0];
  const auto doc = nlohmann::json::parse(test::ReadFile(dir / "down" / (seq.name + ".annotations.json")));
  int found = 0;
  for (const auto& f : doc["frames"]) {
    if (f["frame_index"] != frame_index) continue;
    ++found;
    CHECK(f["annotator"] == "ev\\xFFe");
    REQUIRE(f["log"].size() == 1);
    CHECK(f["log"][0]["annotator"] == "ev\\xFFe");
  }
  CHECK(found == 1);
  CHECK_NOTHROW(nlohmann::json::parse(test::ReadFile(dir / "s.json")));
  // Another annotator, another day: the same Download works (before issue 19 every one of them exited 2).
  CHECK(test::Run("QT_QPA_PLATFORM=offscreen timeout 60 " + test::Bin("handrig-annotate") +
                      " --log-level warn --catalog " + db.string() + " --session ann --annotator bob --script " +
                      (dir / "down.txt").string(),
                  &out) == 0);
  // check lists each bad name once, quoted printable, with the rows that hold it.
  CHECK(test::Run(test::Bin("handrig-catalog") + " check --catalog " + db.string(), &out) == 1);
  CHECK_THAT(out, Catch::Contains("rule annotations.annotator") && Catch::Contains("'ev\\xFFe' is not valid UTF-8"));
  CHECK_THAT(out, Catch::Contains("rule frame_status.annotator"));
  CHECK_THAT(out, Catch::Contains("rule view_choices.annotator") && Catch::Contains("'bell\\x07'") &&
                      Catch::Contains("control character"));
  CHECK_THAT(out, !Catch::Contains("\x07"));
  CHECK_THAT(out, Catch::Contains("3 problem(s)"));
}

}  // namespace
}  // namespace handrig
