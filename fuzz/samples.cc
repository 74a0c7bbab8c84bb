#include "fuzz/samples.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "calibration/formats.h"
#include "core/npy.h"
#include "core/skeleton.h"
#include "triangulation/keypoint_formats.h"

namespace handrig::samples {

namespace fs = std::filesystem;

namespace {

std::string Read(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

fs::path Session(const fs::path& root) { return root / "data-samples" / "session"; }

// The first `frames` detections of `cameras` cameras, parsed.
std::vector<std::pair<int, Keypoints2d>> ParsedFrames(const fs::path& root, const std::string& camera, int frames) {
  std::vector<std::pair<int, Keypoints2d>> out;
  ParseContext ctx;
  ctx.width = 480;
  ctx.height = 270;
  for (int f = 0; f < frames; ++f) {
    const std::string text = Read(Session(root) / "detections" / camera / fmt::format("{:06d}.json", f));
    JsonDocument doc;
    std::string error;
    if (text.empty() || !doc.Parse(text, &error)) continue;
    out.push_back({f, ParseDetectionJson(doc, ctx).points});
  }
  return out;
}

void AppendBlob(std::string* out, const void* data, size_t bytes) {
  const uint16_t n = static_cast<uint16_t>(bytes);
  out->push_back(static_cast<char>(n & 0xff));
  out->push_back(static_cast<char>(n >> 8));
  out->append(static_cast<const char*>(data), bytes);
}

}  // namespace

std::vector<Sample> DetectionJson(const fs::path& root) {
  std::vector<Sample> out;
  for (const char* cam : {"cam00", "cam17", "cam33"})
    for (int f : {0, 5, 11, 23}) {
      const std::string name = fmt::format("{:06d}.json", f);
      out.push_back({fmt::format("{}_{}", cam, name), Read(Session(root) / "detections" / cam / name)});
    }
  // MediaPipe's Tasks (Python, web) and legacy web layouts as the importer's tests hold them.
  std::vector<fs::path> mediapipe;  // in name order: the mutation tests cycle through the samples
  for (const auto& e : fs::directory_iterator(root / "tests" / "triangulation" / "samples"))
    if (e.path().extension() == ".json") mediapipe.push_back(e.path());
  std::sort(mediapipe.begin(), mediapipe.end());
  for (const auto& path : mediapipe) out.push_back({path.filename().string(), Read(path)});
  return out;
}

std::vector<Sample> DetectionCsv(const fs::path& root) {
  std::vector<Sample> out;
  for (const char* cam : {"cam00", "cam17"}) {
    const auto frames = ParsedFrames(root, cam, 6);
    std::string csv = std::string(kCsvHeader) + "\n";
    std::string dlc = "scorer";
    std::string parts = "bodyparts", coords = "coords";
    for (int j = 0; j < kFrameJoints; ++j) {
      const std::string part = fmt::format("{}_{}", HandName(static_cast<Hand>(j / kJointsPerHand)),
                                           JointName(static_cast<Joint>(j % kJointsPerHand)));
      for (const char* c : {"x", "y", "likelihood"}) {
        dlc += ",DLC_resnet50";
        parts += "," + part;
        coords += fmt::format(",{}", c);
      }
    }
    dlc += "\n" + parts + "\n" + coords + "\n";
    for (const auto& [f, pts] : frames) {
      bool any = false;
      dlc += fmt::format("{}", f);
      for (int j = 0; j < kFrameJoints; ++j) {
        const float x = pts[j * 3], y = pts[j * 3 + 1], c = pts[j * 3 + 2];
        if (std::isnan(x)) {
          dlc += ",,,";
          continue;
        }
        any = true;
        csv += fmt::format("{},{},{},{:.3f},{:.3f},{:.4f}\n", f, HandName(static_cast<Hand>(j / kJointsPerHand)),
                           j % kJointsPerHand, x, y, std::isnan(c) ? 1.0f : c);
        dlc += fmt::format(",{:.3f},{:.3f},{:.4f}", x, y, std::isnan(c) ? 1.0f : c);
      }
      dlc += "\n";
      if (!any) csv += fmt::format("{},,,,,\n", f);
    }
    out.push_back({fmt::format("{}.csv", cam), csv});
    out.push_back({fmt::format("{}_dlc.csv", cam), dlc});
  }
  return out;
}

std::vector<Sample> CalibrationFiles(const fs::path& root) {
  const auto cams = nlohmann::json::parse(Read(Session(root) / "ground_truth" / "cameras.json"))["cameras"];
  CalibrationFile file;
  for (size_t i = 0; i < 3 && i < cams.size(); ++i) {
    const auto& j = cams[i];
    CalibratedCamera c;
    c.name = j["name"].get<std::string>();
    c.width = j["width"].get<int>();
    c.height = j["height"].get<int>();
    c.model = LensModel::kOpenCV5;
    for (int k = 0; k < 4; ++k) c.intrinsics[k] = j["intrinsics"][k].get<double>();
    c.distortion = j["distortion"].get<std::vector<double>>();
    const auto q = j["cam_from_world_quaternion"].get<std::vector<double>>();
    const auto t = j["cam_from_world_translation"].get<std::vector<double>>();
    c.cam_from_world.rotation = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized();
    c.cam_from_world.translation = Eigen::Vector3d(t[0], t[1], t[2]);
    c.rms_px = 0.25;
    file.cameras.push_back(c);
  }
  file.error_px = 0.3;
  std::vector<Sample> out;
  const fs::path dir = fs::temp_directory_path() / fmt::format("handrig-samples-{}", ::getpid());
  fs::create_directories(dir);
  for (const auto& [format, name] : {std::pair{CalibrationFormat::kAnipose, "calibration.anipose.toml"},
                                     std::pair{CalibrationFormat::kPose2Sim, "Calib.pose2sim.toml"},
                                     std::pair{CalibrationFormat::kOpenCV, "calibration.yml"}}) {
    WriteCalibrationFile(dir / name, format, file);
    out.push_back({name, Read(dir / name)});
  }
  fs::remove_all(dir);
  return out;
}

std::vector<Sample> RigConfigs(const fs::path& root) {
  std::vector<Sample> out;
  for (const auto& e : fs::directory_iterator(root / "data-samples" / "rigs"))
    if (e.path().extension() == ".toml") out.push_back({e.path().filename().string(), Read(e.path())});
  std::sort(out.begin(), out.end(), [](const Sample& a, const Sample& b) { return a.name < b.name; });
  return out;
}

std::vector<Sample> NpyFiles(const fs::path& root) {
  std::vector<Sample> out;
  for (const auto& e : fs::directory_iterator(Session(root) / "ground_truth"))
    if (e.path().extension() == ".npy" && fs::file_size(e.path()) < 65536)
      out.push_back({e.path().filename().string(), Read(e.path())});
  for (const auto& e : fs::directory_iterator(root / "data-samples" / "models"))
    if (e.path().extension() == ".npz" && fs::file_size(e.path()) < 65536)
      out.push_back({e.path().filename().string(), Read(e.path())});
  std::sort(out.begin(), out.end(), [](const Sample& a, const Sample& b) { return a.name < b.name; });
  return out;
}

std::vector<Sample> CatalogBlobs(const fs::path& root) {
  const auto cams = nlohmann::json::parse(Read(Session(root) / "ground_truth" / "cameras.json"))["cameras"];
  const fs::path gt = Session(root) / "ground_truth";
  auto floats = [&](const char* name) {
    const auto d = DecodeNpy(Read(gt / name), name).ToDoubles();
    return std::vector<float>(d.begin(), d.end());
  };
  const auto joints = floats("joints.npy");   // F x 42 x 3
  const auto pose = floats("hand_pose.npy");  // F x 2 x 45
  const auto betas = floats("betas.npy");     // 2 x 10
  const auto frames = ParsedFrames(root, "cam00", 3);
  std::vector<Sample> out;
  for (size_t s = 0; s < frames.size(); ++s) {
    const auto& cam = cams[s];
    std::string in;
    const auto intr = cam["intrinsics"].get<std::vector<double>>();
    const auto dist = cam["distortion"].get<std::vector<double>>();
    auto pose7 = cam["cam_from_world_quaternion"].get<std::vector<double>>();
    for (double t : cam["cam_from_world_translation"].get<std::vector<double>>()) pose7.push_back(t);
    AppendBlob(&in, intr.data(), intr.size() * 8);                  // camera_parameters.intrinsics
    AppendBlob(&in, dist.data(), dist.size() * 8);                  // camera_parameters.distortion
    AppendBlob(&in, pose7.data(), pose7.size() * 8);                // camera_parameters.cam_from_world
    AppendBlob(&in, frames[s].second.data(), sizeof(Keypoints2d));  // keypoints2d.points
    std::vector<float> j5(kFrameJoints * 5);
    const float* jf = joints.data() + s * kFrameJoints * 3;
    for (int j = 0; j < kFrameJoints; ++j) {
      for (int k = 0; k < 3; ++k) j5[j * 5 + k] = jf[j * 3 + k];
      j5[j * 5 + 3] = 0.8f;
      j5[j * 5 + 4] = 12;
    }
    AppendBlob(&in, j5.data(), j5.size() * 4);  // keypoints3d.joints
    std::vector<uint8_t> flags(kFrameJoints, 1);
    AppendBlob(&in, flags.data(), flags.size());  // keypoints3d.flags
    std::vector<uint64_t> inl(kFrameJoints, 0xfff);
    AppendBlob(&in, inl.data(), inl.size() * 8);  // keypoints3d.inliers
    AppendBlob(&in, betas.data(), 10 * 4);        // hand_fits.betas
    const float* pf = pose.data() + s * 2 * 45;
    AppendBlob(&in, pf, 12);                    // hand_fits.global_orient
    AppendBlob(&in, pf, 180);                   // hand_fits.hand_pose
    AppendBlob(&in, jf, 12);                    // hand_fits.translation
    AppendBlob(&in, jf, kFrameJoints * 3 * 4);  // generated_motions.joints (one frame)
    out.push_back({fmt::format("blobs_{}.bin", s), in});
  }
  return out;
}

std::vector<Sample> NodeMessages(const fs::path&) {
  // Conversations of a controller with a node: messages split at 0x1e (fuzz/fuzz_node_messages.cc).
  const std::string t = R"("protocol": 2, "controller": "00112233445566778899aabbccddeeff", "seq": 1)";
  const std::string rig =
      R"({"schema": 2, "name": "f", "sync": "software", "fps": 30.0, "codec": "ffv1", "mjpeg_quality": 90, )"
      R"("segment_s": 10.0, "queue_frames": 64, "writer_threads": 0, "sync_tolerance_ms": -1.0, )"
      R"("stall_timeout_s": 2.0, "heartbeat_timeout_s": 3.0, "disk": {"min_free_mb": 0.0, "max_used_percent": )"
      R"(100.0}, "cameras": [{"name": "c0", "backend": "synthetic", "id": "", "replay_camera": "", "width": 64, )"
      R"("height": 48, "pixel_format": "Mono8", "fps": 30.0, "trigger": "software", "trigger_source": "Line0", )"
      R"("buffers": 16, "replay_paced": true, "host": ""}], "hosts": []})";
  auto m = [&](const std::string& type, const std::string& extra = "") {
    return "{" + t + R"(, "type": ")" + type + "\"" + (extra.empty() ? "" : ", " + extra) + "}";
  };
  const std::string hello = m("hello", R"("controller_name": "ctl")");
  std::vector<Sample> out;
  out.push_back({"hello", hello});
  out.push_back({"files", hello + "\x1e" + m("status") + "\x1e" + m("list", R"("session": "s1")") + "\x1e" +
                              m("fetch", R"("session": "s1", "path": "a.txt", "offset": 2, "length": 4)") + "\x1e" +
                              m("fetch", R"("session": "s1", "path": "link", "offset": 0, "length": 4)") + "\x1e" +
                              m("bye")});
  out.push_back({"take", hello + "\x1e" + m("prepare", R"("session": "", "rig": )" + rig) + "\x1e" +
                             m("arm", R"("session": "t1", "frames": 30, "rig": )" + rig) + "\x1e" +
                             m("start", R"("start_at_ns": 1000)") + "\x1e" + m("status") + "\x1e" + "\x01" + hello +
                             "\x1e" + m("stop", R"("reason": "done")") + "\x1e" + m("status") + "\x1e" + m("bye")});
  out.push_back({"fetch_negative",
                 hello + "\x1e" + m("fetch", R"("session": "s1", "path": "a.txt", "offset": 0, "length": -1)")});
  out.push_back({"frames", m("status") + "\x1f" + "extra"});
  out.push_back({"garbage", std::string("\xff\x00{[\"", 5)});
  return out;
}

}  // namespace handrig::samples
