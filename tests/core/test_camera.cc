#include <catch2/catch.hpp>

#include <random>

#include "core/camera.h"
#include "core/error.h"

using namespace handrig;

namespace {
Camera TestCamera() {
  Camera c;
  c.name = "cam00";
  c.width = 1920;
  c.height = 1080;
  c.intrinsics = {1500.0, 1490.0, 955.3, 541.7};
  c.distortion = {-0.12, 0.05, 0.0008, -0.0005, -0.01};
  c.cam_from_world = Rigid3d::FromRotationVector({0.1, -0.3, 0.05}, {0.02, -0.05, 1.4});
  return c;
}
}  // namespace

TEST_CASE("projection and undistortion round trip to 1e-6 px over the whole image", "[camera]") {
  const Camera cam = TestCamera();
  double worst = 0;
  for (int v = 0; v < cam.height; v += 20) {
    for (int u = 0; u < cam.width; u += 20) {
      const Eigen::Vector2d pixel(u, v);
      const Eigen::Vector2d n = cam.PixelToNormalized(pixel);
      const Eigen::Vector2d back = cam.NormalizedToPixel(n);
      worst = std::max(worst, (back - pixel).norm());
    }
  }
  CHECK(worst < 1e-6);
}

TEST_CASE("a world point projects where its undistorted ray points", "[camera]") {
  const Camera cam = TestCamera();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-0.2, 0.2);
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d p(u(rng), u(rng), u(rng));
    const Eigen::Vector2d px = cam.Project(p);
    const Eigen::Vector2d ray = cam.PixelToNormalized(px);
    const Eigen::Vector3d in_cam = cam.cam_from_world * p;
    CHECK((ray - in_cam.hnormalized()).norm() < 1e-9);
  }
}

TEST_CASE("a point behind the camera does not project", "[camera]") {
  const Camera cam = TestCamera();
  const Eigen::Vector3d behind = cam.Center() - 0.5 * (cam.cam_from_world.rotation.conjugate() * Eigen::Vector3d::UnitZ());
  CHECK_FALSE(cam.ProjectIfInFront(behind).has_value());
  CHECK(cam.ProjectIfInFront(Eigen::Vector3d::Zero()).has_value());
}

TEST_CASE("camera centre and inverse pose agree", "[camera]") {
  const Camera cam = TestCamera();
  CHECK((cam.cam_from_world * cam.Center()).norm() < 1e-12);
  const Rigid3d id = cam.cam_from_world * cam.cam_from_world.Inverse();
  CHECK(id.translation.norm() < 1e-12);
  CHECK(std::abs(std::abs(id.rotation.w()) - 1) < 1e-12);
  const Eigen::Vector3d r = cam.cam_from_world.RotationVector();
  CHECK((r - Eigen::Vector3d(0.1, -0.3, 0.05)).norm() < 1e-12);
}

TEST_CASE("camera and rig checks name the camera at fault", "[camera]") {
  Rig rig;
  rig.cameras = {TestCamera(), TestCamera()};
  rig.cameras[1].name = "cam01";
  REQUIRE_NOTHROW(rig.Check());
  CHECK(rig.IndexOf("cam01") == 1);
  CHECK(rig.IndexOf("nope") == -1);
  CHECK_THROWS_WITH(rig.at("nope"), Catch::Contains("nope"));
  rig.cameras[1].intrinsics[0] = std::nan("");
  CHECK_THROWS_WITH(rig.Check(), Catch::Contains("cam01") && Catch::Contains("intrinsics"));
  rig.cameras[1] = TestCamera();
  CHECK_THROWS_WITH(rig.Check(), Catch::Contains("twice"));
}

TEST_CASE("every lens model projects and undistorts consistently", "[camera]") {
  struct Case {
    LensModel model;
    std::array<double, kMaxDistortion> d;
  };
  const Case cases[] = {
      {LensModel::kOpenCV5, {-0.12, 0.05, 0.0008, -0.0005, -0.01}},
      {LensModel::kRational8, {0.4, -0.1, 0.0007, -0.0004, 0.02, 0.5, -0.05, 0.01}},
      {LensModel::kFisheye4, {-0.03, 0.004, -0.001, 0.0002}},
  };
  for (const Case& c : cases) {
    INFO(LensModelName(c.model));
    Camera cam = TestCamera();
    cam.model = c.model;
    cam.distortion = c.d;
    REQUIRE_NOTHROW(cam.Check());
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> u(-0.3, 0.3);
    double worst_ray = 0, worst_px = 0;
    for (int i = 0; i < 300; ++i) {
      const Eigen::Vector3d in_cam(u(rng), u(rng), 1.0);
      const Eigen::Vector3d p = cam.cam_from_world.Inverse() * in_cam;
      const Eigen::Vector2d px = cam.Project(p);
      worst_ray = std::max(worst_ray, (cam.PixelToNormalized(px) - in_cam.hnormalized()).norm());
      worst_px = std::max(worst_px, (cam.NormalizedToPixel(in_cam.hnormalized()) - px).norm());
    }
    CHECK(worst_ray < 1e-9);
    CHECK(worst_px < 1e-9);
    // The model matters: the same values read as another model project elsewhere.
    Camera other = cam;
    other.model = c.model == LensModel::kFisheye4 ? LensModel::kOpenCV5 : LensModel::kFisheye4;
    for (int i = NumDistortion(other.model); i < kMaxDistortion; ++i) other.distortion[i] = 0;
    const Eigen::Vector3d corner = cam.cam_from_world.Inverse() * Eigen::Vector3d(0.3, 0.25, 1.0);
    CHECK((other.Project(corner) - cam.Project(corner)).norm() > 1.0);
  }
}

TEST_CASE("a distortion value beyond the model's count is refused", "[camera]") {
  Camera cam = TestCamera();
  cam.model = LensModel::kFisheye4;
  cam.distortion = {0.01, 0.0, 0.0, 0.0, 0.02};
  CHECK_THROWS_WITH(cam.Check(), Catch::Contains("cam00") && Catch::Contains("fisheye4"));
  CHECK_THROWS_WITH(ParseLensModel("kannala", "rig.toml"), Catch::Contains("rig.toml") && Catch::Contains("kannala"));
}
