// libFuzzer: the catalogue's blob decoders. One in-memory catalogue holds a session with one camera, a
// calibration, a frame with 2D and 3D keypoints, a hand fit and a generated motion; each input replaces those
// rows' blobs (samples.h: u16 length + bytes per column) and everything is read back through the Catalog API
// and checked by Catalog::Check.
#include <sqlite3.h>

#include <cstdint>
#include <cstring>
#include <memory>
#include <string>

#include "core/catalog.h"
#include "core/error.h"
#include "fuzz/samples.h"

namespace {

using namespace handrig;

struct World {
  std::unique_ptr<Catalog> catalog;
  session_id_t session;
  sequence_id_t sequence;
  frame_id_t frame;
  model_id_t model;
};

World& TheWorld() {
  static World w = [] {
    World w;
    w.catalog = std::make_unique<Catalog>(":memory:", OpenMode::kCreate);
    Catalog& c = *w.catalog;
    w.session = c.AddSession({session_id_t(), "fuzz", "", "synth", "", ""});
    CameraInfo cam;
    cam.session = w.session;
    cam.name = "cam00";
    cam.width = 480;
    cam.height = 270;
    const camera_id_t cam_id = c.AddCamera(cam);
    CameraParameters p;
    p.camera = cam_id;
    p.intrinsics = {800, 800, 240, 135};
    p.distortion = {0, 0, 0, 0, 0};
    CalibrationInfo info;
    info.session = w.session;
    info.method = "fuzz";
    c.AddCalibration(info, {p});
    SequenceInfo seq;
    seq.session = w.session;
    seq.name = "fuzz_seq";
    w.sequence = c.AddSequence(seq);
    FrameInfo f;
    f.sequence = w.sequence;
    w.frame = c.AddFrames(std::span<const FrameInfo>(&f, 1)).at(0);
    Keypoints2dRow k2;
    k2.frame = w.frame;
    k2.camera = cam_id;
    k2.points.fill(1.0f);
    c.PutKeypoints2d(std::span<const Keypoints2dRow>(&k2, 1));
    Keypoints3dRow k3;
    k3.frame = w.frame;
    k3.joints.fill(0.5f);
    k3.method = "fuzz";
    c.PutKeypoints3d(std::span<const Keypoints3dRow>(&k3, 1));
    HandFitRow fit;
    fit.frame = w.frame;
    fit.params.betas.assign(10, 0.0f);
    c.PutHandFits(std::span<const HandFitRow>(&fit, 1));
    ModelInfo m;
    m.name = "fuzz_model";
    m.kind = "generator";
    w.model = c.AddModel(m);
    GeneratedMotion g;
    g.model = w.model;
    g.task = "unconstrained";
    g.num_frames = 1;
    g.joints.assign(kFrameJoints * 3, 0.0f);
    c.AddGeneratedMotion(g);
    return w;
  }();
  return w;
}

constexpr const char* kUpdates[samples::kBlobColumns] = {
    "UPDATE camera_parameters SET intrinsics = ?1",
    "UPDATE camera_parameters SET distortion = ?1",
    "UPDATE camera_parameters SET cam_from_world = ?1",
    "UPDATE keypoints2d SET points = ?1",
    "UPDATE keypoints3d SET joints = ?1",
    "UPDATE keypoints3d SET flags = ?1",
    "UPDATE keypoints3d SET inliers = ?1",
    "UPDATE hand_fits SET betas = ?1",
    "UPDATE hand_fits SET global_orient = ?1",
    "UPDATE hand_fits SET hand_pose = ?1",
    "UPDATE hand_fits SET translation = ?1",
    "UPDATE generated_motions SET joints = ?1",
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  World& w = TheWorld();
  Catalog& c = *w.catalog;
  size_t pos = 0;
  for (int col = 0; col < samples::kBlobColumns && pos + 2 <= size; ++col) {
    const size_t n = std::min<size_t>(data[pos] | (data[pos + 1] << 8), size - pos - 2);
    pos += 2;
    // Raw SQL through the catalogue's handle (its escape hatch for tools and tests): the rows are damaged
    // behind the API's back, as another program could.
    sqlite3_stmt* st = nullptr;
    sqlite3_prepare_v2(c.handle(), kUpdates[col], -1, &st, nullptr);
    sqlite3_bind_blob(st, 1, n ? static_cast<const void*>(data + pos) : "", static_cast<int>(n), SQLITE_TRANSIENT);
    sqlite3_step(st);
    sqlite3_finalize(st);
    pos += n;
  }
  auto guarded = [](auto&& f) {
    try {
      f();
    } catch (const InputError&) {
    }
  };
  guarded([&] {
    for (const auto& cal : c.Calibrations(w.session)) c.CalibrationCameras(cal.id);
  });
  guarded([&] { c.LoadRig(w.session); });
  guarded([&] { c.Keypoints2dOfSequence(w.sequence, KeypointSource::kDetector); });
  guarded([&] { c.Keypoints2dOfFrame(w.frame); });
  guarded([&] { c.Keypoints3dOfSequence(w.sequence); });
  guarded([&] { c.HandFitsOfSequence(w.sequence); });
  guarded([&] { c.GeneratedMotions(w.model); });
  guarded([&] { c.Check(); });
  return 0;
}
