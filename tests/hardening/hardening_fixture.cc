#include "tests/hardening/hardening_fixture.h"

#include <catch2/catch.hpp>
#include <fstream>

#include "calibration/calibrate.h"
#include "triangulation/import_stage.h"

namespace handrig::test {

namespace fs = std::filesystem;

int InProcess(int (*run)(int, char**), std::vector<std::string> args) {
  args.insert(args.begin() + 1, {"--log-level", "off"});
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  return run(static_cast<int>(argv.size()), argv.data());
}

int Exec(const std::string& exe, const std::vector<std::string>& args, std::string* output) {
  std::string cmd = "timeout 20 " + (BinDir() / exe).string();
  for (const auto& a : args) {
    std::string q = "'";
    for (char c : a) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
    cmd += " " + q + "'";
  }
  return Run(cmd, output);
}

uint64_t HashFile(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return 0;
  const std::string bytes = ReadFile(path);
  uint64_t h = 1469598103934665603ull;
  for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
  return h;
}

const samples::Sample& Find(const std::vector<samples::Sample>& all, const std::string& name) {
  for (const auto& s : all)
    if (s.name == name) return s;
  FAIL("no sample " << name);
  return all.front();
}

void WriteCameraCsvs(const fs::path& dir) {
  const auto csv = samples::DetectionCsv(SourceDir());
  fs::create_directories(dir);
  WriteFile(dir / "cam00.csv", Find(csv, "cam00.csv").bytes);
  WriteFile(dir / "cam01.csv", Find(csv, "cam17.csv").bytes);
  WriteFile(dir / "cam02.csv", Find(csv, "cam00.csv").bytes);
}

void MakeCatalogue(const fs::path& dir, const fs::path& db) {
  WriteCameraCsvs(dir / "csv");
  REQUIRE(InProcess(RunImport, {"handrig-import", "--quiet", "--catalog", db.string(), "--detections",
                                (dir / "csv").string(), "--session", "hr", "--sequence", "take", "--create-session",
                                "--image-size", "480x270", "--strict"}) == 0);
  const auto calib = samples::CalibrationFiles(SourceDir());
  WriteFile(dir / "calibration.toml", Find(calib, "calibration.anipose.toml").bytes);
  REQUIRE(InProcess(RunCalibrate, {"handrig-calibrate", "import", "--catalog", db.string(), "--session", "hr",
                                   "--format", "anipose", "--file", (dir / "calibration.toml").string()}) == 0);
}

}  // namespace handrig::test
