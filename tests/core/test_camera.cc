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
