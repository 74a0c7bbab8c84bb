#include <catch2/catch.hpp>

#include <nlohmann/json.hpp>

#include <cmath>

#include "core/catalog.h"
#include "core/error.h"
#include "core/evaluate.h"
#include "tests/core/catalog_fixture.h"
#include "tests/test_util.h"

using namespace handrig;
namespace fs = std::filesystem;

namespace {

struct GtSession {
  session_id_t session;
  std::vector<camera_id_t> cameras;
  sequence_id_t sequence;
  std::vector<frame_id_t> frames;
  std::vector<GroundTruthFrame> truth;
};

float GtCoord(int f, int j, int c) { return 0.01f * j + 0.1f * c + 0.002f * f; }

GtSession MakeGtSession(Catalog& catalog, int num_frames = 6) {
  GtSession out;
  auto tx = catalog.Begin();
  const auto small = test::FillSmallCatalog(catalog, 4, num_frames, "gt");
  out.session = small.session;
  out.cameras = small.cameras;
  out.sequence = small.sequence;
  out.frames = small.frames;
  for (int f = 0; f < num_frames; ++f) {
    GroundTruthFrame g;
    g.frame = out.frames[f];
    for (int j = 0; j < kFrameJoints; ++j)
      for (int c = 0; c < 3; ++c) g.joints[j * 3 + c] = GtCoord(f, j, c);
    for (int h = 0; h < 2; ++h) {
      g.hands[h].betas = std::vector<float>(10, 0.1f * h);
      g.hands[h].global_orient = {0.1f, 0.2f, 0.3f};
      for (int k = 0; k < 45; ++k) g.hands[h].hand_pose[k] = 0.01f * k;
      g.hands[h].translation = {0.0f, 0.1f * h, 1.0f};
    }
    out.truth.push_back(g);
  }
  catalog.PutGroundTruthFrames(out.truth);
  tx.Commit();
  return out;
}

void PutKeypointsWithOffset(Catalog& catalog, const GtSession& s, float dx_m, bool drop_some = false) {
  std::vector<Keypoints3dRow> rows;
  for (size_t f = 0; f < s.frames.size(); ++f) {
    Keypoints3dRow k;
    k.frame = s.frames[f];
    for (int j = 0; j < kFrameJoints; ++j) {
      for (int c = 0; c < 3; ++c) k.joints[j * 5 + c] = s.truth[f].joints[j * 3 + c] + (c == 0 ? dx_m : 0.0f);
      k.joints[j * 5 + 3] = 0.5f;
      k.joints[j * 5 + 4] = 10;
      if (drop_some && j == 7) k.joints[j * 5 + 0] = std::nanf("");
    }
    rows.push_back(k);
  }
  catalog.PutKeypoints3d(rows);
}

}  // namespace

TEST_CASE("evaluate: ground truth as keypoints3d gives 0 mm and full PCK", "[evaluate]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const auto s = MakeGtSession(catalog);
  PutKeypointsWithOffset(catalog, s, 0.0f);
  const auto r = EvaluateSession(catalog, {"gt", "", 20.0});
  REQUIRE(r["keypoints3d"].is_object());
  CHECK(r["keypoints3d"]["mpjpe_mm"].get<double>() == Approx(0.0).margin(1e-9));
  CHECK(r["keypoints3d"]["pck"].get<double>() == 1.0);
  CHECK(r["keypoints3d"]["frames"] == 6);
  CHECK(r["keypoints3d"]["joints_evaluated"] == 6 * kFrameJoints);
  CHECK(r["hand_fits"].is_null());
  CHECK(r["calibration"].is_null());
}

TEST_CASE("evaluate: a known offset gives its size per joint and overall and missing joints lower PCK", "[evaluate]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const auto s = MakeGtSession(catalog);
  PutKeypointsWithOffset(catalog, s, 0.025f, /*drop_some=*/true);
  const auto r = EvaluateSession(catalog, {"gt", "", 20.0});
  const auto& k = r["keypoints3d"];
  CHECK(k["mpjpe_mm"].get<double>() == Approx(25.0).epsilon(1e-4));
  CHECK(k["per_joint_mm"][0].get<double>() == Approx(25.0).epsilon(1e-4));
  CHECK(k["per_joint_mm"][7].is_null());  // never estimated
  CHECK(k["joints_missing"] == 6);
  CHECK(k["pck"].get<double>() == 0.0);   // 25 mm > 20 mm everywhere
  const auto r30 = EvaluateSession(catalog, {"gt", "", 30.0});
  CHECK(r30["keypoints3d"]["pck"].get<double>() == Approx(41.0 / 42.0));
  CHECK(r30["keypoints3d"]["coverage"].get<double>() == Approx(41.0 / 42.0));
}

TEST_CASE("evaluate: hand fits give joint, shape and pose errors", "[evaluate]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const auto s = MakeGtSession(catalog);
  std::vector<HandFitRow> fits;
  for (size_t f = 0; f < s.frames.size(); ++f) {
    for (int h = 0; h < 2; ++h) {
      HandFitRow fit;
      fit.frame = s.frames[f];
      fit.hand = static_cast<Hand>(h);
      fit.params = s.truth[f].hands[h];
      for (auto& b : fit.params.betas) b += 0.5f;
      fit.params.translation[2] += 0.004f;
      // The first MANO joint of the fit is unrotated; the truth has a known small rotation there.
      fit.params.hand_pose[0] = 0.0f;
      fit.params.hand_pose[1] = 0.0f;
      fit.params.hand_pose[2] = 0.0f;
      for (int j = 0; j < kJointsPerHand; ++j)
        for (int c = 0; c < 3; ++c)
          fit.joints[j * 3 + c] = s.truth[f].joints[(h * kJointsPerHand + j) * 3 + c] + (c == 2 ? 0.004f : 0.0f);
      fits.push_back(fit);
    }
  }
  catalog.PutHandFits(fits);
  const auto r = EvaluateSession(catalog, {"gt", "", 20.0});
  CHECK(r["keypoints3d"].is_null());
  const auto& h = r["hand_fits"];
  REQUIRE(h.is_object());
  CHECK(h["fits"] == 12);
  CHECK(h["mpjpe_mm"].get<double>() == Approx(4.0).epsilon(1e-4));
  CHECK(h["pck"].get<double>() == 1.0);
  CHECK(h["betas_mae"].get<double>() == Approx(0.5).epsilon(1e-5));
  CHECK(h["translation_mm"].get<double>() == Approx(4.0).epsilon(1e-4));
  CHECK(h["global_orient_deg"].get<double>() == Approx(0.0).margin(1e-3));
  // MANO joint 0 of the truth is (0, 0.01, 0.02) rad; the fit has zero: 0.02236 rad on one of 15 joints.
  CHECK(h["hand_pose_deg"].get<double>() == Approx(std::sqrt(0.01 * 0.01 + 0.02 * 0.02) * 180 / M_PI / 15).epsilon(1e-3));
}

TEST_CASE("evaluate: a calibration equal to the truth up to a similarity has zero error", "[evaluate]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  const auto s = MakeGtSession(catalog);
  std::vector<CameraParameters> truth, estimated;
  // Estimated world = board frame: world_true = S * world_est with a rotation, a scale of 2 and a shift.
  const Eigen::Quaterniond q_true_from_est(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()));
  const Eigen::Vector3d t_true_from_est(0.3, -0.2, 1.0);
  const double scale = 2.0;
  for (int c = 0; c < 4; ++c) {
    CameraParameters p;
    p.camera = s.cameras[c];
    p.intrinsics = {300, 300, 160, 90};
    p.distortion = {0, 0, 0, 0, 0};
    p.cam_from_world = Rigid3d::FromRotationVector(Eigen::Vector3d(0.1 * c, 0.5, -0.2 * c),
                                                   Eigen::Vector3d(0.1, 0.2 * c, 1.0 + 0.1 * c));
    truth.push_back(p);
    // x_true = s R x_est + t  =>  cam_from_est = cam_from_true * true_from_est, translation rescaled.
    CameraParameters e = p;
    const Eigen::Quaterniond r = p.cam_from_world.rotation * q_true_from_est;
    const Eigen::Vector3d t = (p.cam_from_world.rotation * t_true_from_est + p.cam_from_world.translation) / scale;
    e.cam_from_world = {r, t};
    estimated.push_back(e);
  }
  catalog.PutGroundTruthCameras(s.session, truth);
  catalog.AddCalibration({calibration_id_t(), s.session, 0, "bundle", 0.3, "", "{}"}, estimated);
  const auto r = EvaluateSession(catalog, {"gt", "", 20.0});
  const auto& c = r["calibration"];
  REQUIRE(c.is_object());
  CHECK(c["cameras"] == 4);
  CHECK(c["scale"].get<double>() == Approx(2.0).epsilon(1e-9));
  CHECK(c["centre_mm"]["max"].get<double>() < 1e-6);
  CHECK(c["rotation_deg"]["max"].get<double>() < 1e-5);
}

TEST_CASE("evaluate: unknown session or no ground truth is an input error", "[evaluate]") {
  test::TempDir dir;
  Catalog catalog(dir / "c.db", OpenMode::kCreate);
  CHECK_THROWS_AS(EvaluateSession(catalog, {"nope", "", 20.0}), InputError);
  catalog.AddSession({session_id_t(), "empty", "", "record", "", "{}"});
  CHECK_THROWS_WITH(EvaluateSession(catalog, {"empty", "", 20.0}), Catch::Contains("no ground truth"));
  CHECK_THROWS_AS(EvaluateSession(catalog, {"gt", "", -1.0}), InputError);
}

TEST_CASE("handrig-catalog evaluate writes keypoints3d.mpjpe_mm and hand_fits.mpjpe_mm and records the run",
          "[evaluate][cli]") {
  test::TempDir dir;
  const auto db = dir / "c.db";
  {
    Catalog catalog(db, OpenMode::kCreate);
    const auto s = MakeGtSession(catalog);
    PutKeypointsWithOffset(catalog, s, 0.003f);
  }
  std::string out;
  const std::string tool = (test::BinDir() / "handrig-catalog").string();
  REQUIRE(test::Run(tool + " evaluate --session gt --catalog " + db.string() + " --summary-json " +
                        (dir / "e.json").string(), &out) == 0);
  CHECK_THAT(out, Catch::Contains("MPJPE"));
  const auto j = nlohmann::json::parse(test::ReadFile(dir / "e.json"));
  CHECK(j["keypoints3d"]["mpjpe_mm"].get<double>() == Approx(3.0).epsilon(1e-3));
  CHECK(j.contains("hand_fits"));
  CHECK(j["hand_fits"].is_null());
  Catalog catalog(db, OpenMode::kReadOnly);
  const auto runs = catalog.Runs();
  REQUIRE(runs.size() == 1);
  CHECK(runs[0].stage == "evaluate");
  CHECK(test::Run(tool + " evaluate --session missing --catalog " + db.string(), &out) == 1);
  CHECK_THAT(out, Catch::Contains("no session named 'missing'"));
}
