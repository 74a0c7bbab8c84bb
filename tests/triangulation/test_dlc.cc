// DeepLabCut detections: its CSV (three header rows) and its HDF5 (pandas table), made by pandas itself, with the
// default bodypart names and with a --joint-map file; through handrig-import into a detections-only session,
// triangulated against the truth.
#include <fmt/format.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>

#include "core/catalog.h"
#include "core/error.h"
#include "tests/test_util.h"
#include "tests/triangulation/synthetic_views.h"
#include "triangulation/dlc_h5.h"
#include "triangulation/keypoint_formats.h"

namespace handrig {
namespace {

namespace fs = std::filesystem;
using test::TempDir;

std::string Bin(const char* name) { return (test::BinDir() / name).string(); }

// Writes every camera's views as a DeepLabCut file `dir`/<camera>.`ext` (csv or h5) through pandas, in one
// Python run, with `names[j]` the bodypart of frame joint j and one extra bodypart ("nose") that is not a hand
// joint when `extra`.
void WriteDlcFiles(const fs::path& dir, const Rig& rig, const std::vector<std::vector<Keypoints2d>>& views,
                   const std::vector<std::string>& names, bool extra, const std::string& ext) {
  fs::create_directories(dir);
  std::string parts;
  for (int j = 0; j < kFrameJoints; ++j)
    if (!names[j].empty()) parts += names[j] + "\n";
  if (extra) parts += "nose\n";
  test::WriteFile(dir / "parts.txt", parts);
  std::string cameras;
  for (int c = 0; c < rig.size(); ++c) {
    std::string values;
    for (const auto& v : views[c]) {
      for (int j = 0; j < kFrameJoints; ++j)
        if (!names[j].empty())
          values += std::isfinite(v[j * 3]) ? fmt::format("{:.9g} {:.9g} {:.9g} ", v[j * 3], v[j * 3 + 1], v[j * 3 + 2])
                                            : std::string("nan nan nan ");
      if (extra) values += "1.0 2.0 0.5 ";
      values += "\n";
    }
    test::WriteFile(dir / (rig.cameras[c].name + ".values"), values);
    cameras += fmt::format("'{}', ", rig.cameras[c].name);
  }
  const std::string py = fmt::format(
      "import os, numpy as np, pandas as pd\n"
      "d = '{0}'\n"
      "parts = open(os.path.join(d, 'parts.txt')).read().split()\n"
      "cols = pd.MultiIndex.from_product([['DLC_resnet50_handsDec17shuffle1_100000'], parts, ['x', 'y', "
      "'likelihood']], names=['scorer', 'bodyparts', 'coords'])\n"
      "for cam in [{1}]:\n"
      "    df = pd.DataFrame(np.loadtxt(os.path.join(d, cam + '.values'), ndmin=2), columns=cols)\n"
      "    out = os.path.join(d, cam + '.{2}')\n"
      "    if out.endswith('.h5'):\n"
      "        df.to_hdf(out, 'df_with_missing', format='table', mode='w')\n"
      "    else:\n"
      "        df.to_csv(out)\n"
      "    os.remove(os.path.join(d, cam + '.values'))\n"
      "os.remove(os.path.join(d, 'parts.txt'))\n",
      dir.string(), cameras, ext);
  const fs::path script = dir.parent_path() / "write_dlc.py";
  test::WriteFile(script, py);
  std::string out;
  INFO(out);
  REQUIRE(test::Run("/usr/bin/python3 " + script.string(), &out) == 0);
  fs::remove(script);
}

struct DlcTake {
  Rig rig;
  std::vector<std::array<Eigen::Vector3d, kFrameJoints>> truth;
  std::vector<std::vector<Keypoints2d>> views;  // [camera][frame]
};

DlcTake MakeDlcTake(int cameras, int frames) {
  DlcTake t;
  t.rig = test::TestRig(cameras);
  test::NoiseModel m;
  m.outlier_view_rate = 0;
  m.swap_rate = 0;
  m.miss_rate = 0;
  std::mt19937_64 rng(11);
  t.views.resize(cameras);
  for (int f = 0; f < frames; ++f) {
    t.truth.push_back(test::RandomTwoHands(rng, Eigen::Vector3d(0, 0, 1)));
    for (int c = 0; c < cameras; ++c)
      t.views[c].push_back(test::MakeView(t.rig.cameras[c], t.truth.back(), m, rng).points);
  }
  return t;
}

std::string AniposeToml(const Rig& rig) {
  std::string out;
  for (int i = 0; i < rig.size(); ++i) {
    const Camera& c = rig.cameras[i];
    const Eigen::Vector3d r = c.cam_from_world.RotationVector(), t = 1000 * c.cam_from_world.translation;
    out += fmt::format(
        "[cam_{}]\nname = \"{}\"\nsize = [ {}, {} ]\nmatrix = [ [ {:.17g}, 0.0, {:.17g} ], [ 0.0, {:.17g}, {:.17g} ], "
        "[ 0.0, 0.0, 1.0 ] ]\ndistortions = [ {:.17g}, {:.17g}, {:.17g}, {:.17g}, {:.17g} ]\n"
        "rotation = [ {:.17g}, {:.17g}, {:.17g} ]\ntranslation = [ {:.17g}, {:.17g}, {:.17g} ]\n\n",
        i, c.name, c.width, c.height, c.fx(), c.cx(), c.fy(), c.cy(), c.distortion[0], c.distortion[1], c.distortion[2],
        c.distortion[3], c.distortion[4], r.x(), r.y(), r.z(), t.x(), t.y(), t.z());
  }
  return out;
}

double WorstError(const fs::path& db, const std::string& sequence, const DlcTake& t, double* coverage) {
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto seq = catalog.FindSequence(sequence);
  REQUIRE(seq);
  const auto frames = catalog.Frames(seq->id);
  REQUIRE(frames.size() == t.truth.size());
  double worst = 0;
  int64_t measured = 0;
  for (const auto& row : catalog.Keypoints3dOfSequence(seq->id)) {
    const size_t f = static_cast<size_t>(row.frame.value - frames.front().id.value);
    for (int j = 0; j < kFrameJoints; ++j) {
      if (!(row.flags[j] & kJointMeasured)) continue;
      ++measured;
      worst = std::max(worst, 1000 * (Eigen::Vector3d(row.joints[j * 5], row.joints[j * 5 + 1], row.joints[j * 5 + 2]) -
                                      t.truth[f][j])
                                         .norm());
    }
  }
  *coverage = double(measured) / (t.truth.size() * kFrameJoints);
  return worst;
}

std::vector<std::string> DefaultNames() {
  std::vector<std::string> names;
  for (int j = 0; j < kFrameJoints; ++j)
    names.push_back(
        fmt::format("{}_{}", j < kJointsPerHand ? "left" : "right", JointName(static_cast<Joint>(j % kJointsPerHand))));
  return names;
}

TEST_CASE("DeepLabCut CSV files with the default left_/right_ Mediapipe names import and triangulate within 1 mm",
          "[dlc][detections-only]") {
  TempDir dir;
  const DlcTake t = MakeDlcTake(8, 10);
  WriteDlcFiles(dir / "dlc", t.rig, t.views, DefaultNames(), false, "csv");
  test::WriteFile(dir / "calibration.toml", AniposeToml(t.rig));
  const std::string db = (dir / "c.db").string();
  std::string out;
  REQUIRE(test::Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session dlc --file " +
                        (dir / "calibration.toml").string(),
                    &out) == 0);
  INFO(out);
  REQUIRE(test::Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session dlc --detections " +
                        (dir / "dlc").string() + " --summary-json " + (dir / "i.json").string(),
                    &out) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(summary["formats"]["dlc"] == 8 * 10);
  CHECK(summary["rows_stored"] == 8 * 10);
  CHECK(summary["confidence_source"] == "per-landmark");
  CHECK(summary["handedness_check"]["ran"] == true);
  // The stored rows are the file's values.
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    const auto seq = catalog.FindSequence("dlc_motion");
    REQUIRE(seq);
    const auto rows = catalog.Keypoints2dOfSequence(seq->id, KeypointSource::kDetector);
    REQUIRE(rows.size() == 80);
    const auto cams = catalog.Cameras(seq->session);
    for (const auto& r : rows) {
      const size_t c = static_cast<size_t>(r.camera.value - cams.front().id.value);
      const size_t f = static_cast<size_t>(r.frame.value - rows.front().frame.value);
      for (int k = 0; k < kFrameJoints * 3; ++k) {
        const float want = t.views[c][f][k];
        if (std::isfinite(want))
          REQUIRE(r.points[k] == Approx(want).epsilon(1e-7));
        else
          REQUIRE(std::isnan(r.points[k]));
      }
    }
  }
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session dlc", &out) == 0);
  double coverage = 0;
  CHECK(WorstError(dir / "c.db", "dlc_motion", t, &coverage) < 1.0);
  CHECK(coverage > 0.95);
}

TEST_CASE("DeepLabCut HDF5 files with a --joint-map of their own names import and triangulate within 1 mm",
          "[dlc][detections-only]") {
  TempDir dir;
  const DlcTake t = MakeDlcTake(8, 10);
  // A lab's own names: "L1".."L21", "R1".."R21", and a "nose" that is no hand joint.
  std::vector<std::string> names;
  std::string map = "# bodypart = \"hand:joint\"\nignore = [\"nose\"]\n\n[bodyparts]\n";
  for (int j = 0; j < kFrameJoints; ++j) {
    names.push_back(fmt::format("{}{}", j < kJointsPerHand ? 'L' : 'R', j % kJointsPerHand + 1));
    map += fmt::format("{} = \"{}:{}\"\n", names.back(), j < kJointsPerHand ? "left" : "right",
                       j % 2 ? std::string(JointShortName(static_cast<Joint>(j % kJointsPerHand)))
                             : std::to_string(j % kJointsPerHand));
  }
  test::WriteFile(dir / "joints.toml", map);
  WriteDlcFiles(dir / "dlc", t.rig, t.views, names, true, "h5");
  // The reader alone: the table pandas wrote, column names from its pickled attribute.
  const DlcTable table = ReadDlcH5Table(dir / "dlc" / "cam00.h5");
  CHECK(table.key == "df_with_missing");
  REQUIRE(table.bodyparts.size() == 3 * (kFrameJoints + 1));
  CHECK(table.bodyparts[0] == "L1");
  CHECK(table.coords[2] == "likelihood");
  CHECK(table.bodyparts.back() == "nose");
  CHECK(table.frames.size() == 10);
  CHECK(table.frames[9] == 9);
  test::WriteFile(dir / "calibration.toml", AniposeToml(t.rig));
  const std::string db = (dir / "c.db").string();
  std::string out;
  REQUIRE(test::Run(Bin("handrig-calibrate") + " import --catalog " + db + " --session h5 --file " +
                        (dir / "calibration.toml").string(),
                    &out) == 0);
  // Without the map the lab's names are not joints: named, nothing stored.
  CHECK(test::Run(Bin("handrig-import") + " --quiet --strict --catalog " + db + " --session h5 --detections " +
                      (dir / "dlc").string(),
                  &out) == 1);
  CHECK_THAT(out, Catch::Contains("bodypart 'L1'") && Catch::Contains("--joint-map"));
  {
    Catalog catalog(db, OpenMode::kReadOnly);
    CHECK_FALSE(catalog.FindSequence("h5_motion"));
  }
  INFO(out);
  REQUIRE(test::Run(Bin("handrig-import") + " --quiet --catalog " + db + " --session h5 --joint-map " +
                        (dir / "joints.toml").string() + " --detections " + (dir / "dlc").string() +
                        " --summary-json " + (dir / "i.json").string(),
                    &out) == 0);
  const auto summary = nlohmann::json::parse(test::ReadFile(dir / "i.json"));
  CHECK(summary["formats"]["dlc"] == 8 * 10);
  CHECK(summary["layouts"] == nlohmann::json::array({"hdf5"}));
  REQUIRE(test::Run(Bin("handrig-triangulate") + " --quiet --catalog " + db + " --session h5", &out) == 0);
  double coverage = 0;
  CHECK(WorstError(dir / "c.db", "h5_motion", t, &coverage) < 1.0);
  CHECK(coverage > 0.95);
}

TEST_CASE("joint maps and DeepLabCut files that do not fit are refused by name", "[dlc]") {
  TempDir dir;
  test::WriteFile(dir / "a.toml", "[bodyparts]\nwrist = \"WRIST\"\n");
  CHECK_THROWS_WITH(ReadJointMap(dir / "a.toml"), Catch::Contains("bodyparts.wrist") && Catch::Contains("no hand"));
  test::WriteFile(dir / "b.toml", "hand = \"right\"\n[bodyparts]\nwrist = \"WRIST\"\ntip = \"pinky9\"\n");
  CHECK_THROWS_WITH(ReadJointMap(dir / "b.toml"), Catch::Contains("bodyparts.tip") && Catch::Contains("pinky9"));
  test::WriteFile(dir / "c.toml", "hand = \"right\"\n[bodyparts]\nwrist = \"WRIST\"\nthumb = \"left:thumb3\"\n");
  const JointMap map = ReadJointMap(dir / "c.toml");
  CHECK(map.Lookup("wrist") == kJointsPerHand);
  CHECK(map.Lookup("thumb") == 4);
  CHECK_THROWS_WITH(map.Lookup("left_WRIST"), Catch::Contains("c.toml"));  // a file's map has no defaults ...
  JointMap defaults;
  CHECK(defaults.Lookup("Left_Wrist") == 0);  // ... the default knows either case, prefixes and suffixes
  CHECK(defaults.Lookup("R-index3") == kJointsPerHand + 8);
  CHECK(defaults.Lookup("pinky_tip_l") == 20);
  CHECK_THROWS_WITH(defaults.Lookup("nose"), Catch::Contains("'nose'"));
  ParseContext ctx;
  const std::string header =
      "scorer,s,s,s,s,s,s\nbodyparts,left_WRIST,left_WRIST,left_WRIST,right_WRIST,right_WRIST,right_WRIST\n"
      "coords,x,y,likelihood,x,y,likelihood\n";
  const auto views = ParseDlcCsv(header + "0,10,20,0.5,,,\n1,11,21,0.75,30,40,1\n", ctx);
  REQUIRE(views.size() == 2);
  CHECK(views[0].view.points[0] == 10);
  CHECK(views[0].view.points[2] == 0.5f);
  CHECK(std::isnan(views[0].view.points[kJointsPerHand * 3]));
  CHECK(views[0].view.hands == 1);
  CHECK(views[1].view.hands == 2);
  CHECK(*views[1].view.frame == 1);
  CHECK_THROWS_WITH(ParseDlcCsv(header + "0,10,abc,0.5,,,\n", ctx),
                    Catch::Contains("line 4") && Catch::Contains("left_WRIST y"));
  CHECK_THROWS_WITH(ParseDlcCsv("scorer,s\nindividuals,a\n", ctx), Catch::Contains("multi-animal"));
  CHECK_THROWS_WITH(ParseDlcCsv(header + "0,10,20,1.5,,,\n", ctx), Catch::Contains("outside [0, 1]"));
  test::WriteFile(dir / "x.h5", "not hdf5");
  CHECK_THROWS_WITH(ReadDlcH5Table(dir / "x.h5"), Catch::Contains("x.h5") && Catch::Contains("not an HDF5 file"));
}

}  // namespace
}  // namespace handrig
