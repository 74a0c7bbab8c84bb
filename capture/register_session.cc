#include "capture/register_session.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <fstream>
#include <map>
#include <regex>
#include <set>

#include "capture/session_layout.h"
#include "capture/video_io.h"
#include "core/error.h"
#include "core/safe_text.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;

void RegisterOptions::Check() const {
  if (!session_name.empty()) CheckName(session_name, "session_name");
}

namespace {

int ChannelsOf(const std::string& pixel_format) {
  static const std::set<std::string> colour = {"BGR8", "RGB8", "BGR8Packed", "RGB8Packed", "BayerRG8", "BGR"};
  return colour.count(pixel_format) ? 3 : 1;
}

struct Segment {
  int number = 0;
  fs::path video;    // relative to the session folder
  fs::path sidecar;  // relative
  std::vector<SidecarRow> rows;
  int64_t lost = 0;  // sidecar rows whose image is not in the (truncated) file
  bool complete = true;
};

// Segments of one camera and kind, in order: every <kind>_NNNN.csv in the camera's folder.
std::vector<Segment> FindSegments(const fs::path& dir, const SessionCamera& camera, const std::string& kind,
                                  const std::string& codec, const RegisterOptions& options, RegisterResult* result) {
  std::vector<Segment> segments;
  const fs::path cam_dir = dir / CameraDir(camera.name);
  if (!fs::is_directory(cam_dir)) return segments;
  const std::regex pattern(kind + "_([0-9]{4})\\.csv");
  for (const auto& entry : fs::directory_iterator(cam_dir)) {
    std::smatch m;
    const std::string name = entry.path().filename().string();
    if (!std::regex_match(name, m, pattern)) continue;
    Segment s;
    s.number = std::stoi(m[1].str());
    s.sidecar = SidecarPath(camera.name, kind, s.number);
    s.video = VideoPath(camera.name, kind, s.number, codec);
    segments.push_back(std::move(s));
  }
  std::sort(segments.begin(), segments.end(), [](const Segment& a, const Segment& b) { return a.number < b.number; });
  const int channels = ChannelsOf(camera.pixel_format);
  for (auto& s : segments) {
    const fs::path sidecar = dir / s.sidecar;
    const fs::path video = dir / s.video;
    int dropped = 0;
    s.rows = ReadSidecar(sidecar, &dropped);
    if (dropped && !options.allow_partial)
      ThrowInput("{}: the last line is partial (the recorder did not finish); run `handrig-record recover {}`",
                 sidecar.string(), dir.string());
    result->dropped_lines += dropped;
    if (dropped) s.complete = false;
    if (!fs::exists(video)) {
      if (!options.allow_partial || !s.rows.empty())
        ThrowInput("{}: the video of sidecar {} is missing", video.string(), sidecar.string());
      continue;
    }
    for (size_t i = 0; i < s.rows.size(); ++i)
      if (s.rows[i].position != static_cast<int64_t>(i))
        ThrowInput("{}:{}: position {} out of order (expected {})", sidecar.string(), i + 2, s.rows[i].position, i);
    int64_t in_file = -1;
    if (codec == "raw") {
      in_file = static_cast<int64_t>(fs::file_size(video)) / (static_cast<int64_t>(camera.width) * camera.height * channels);
    } else if (options.allow_partial) {
      in_file = CountVideoFrames(video);  // decoding is what tells how much of a crashed file is sound
    }
    if (in_file >= 0 && in_file < static_cast<int64_t>(s.rows.size())) {
      if (!options.allow_partial)
        ThrowInput("{}: holds {} frames, its sidecar {} lists {}; run `handrig-record recover`", video.string(),
                   in_file, sidecar.string(), s.rows.size());
      s.lost = static_cast<int64_t>(s.rows.size()) - in_file;
      s.rows.resize(in_file);
      s.complete = false;
    }
  }
  return segments;
}

// recording.json (written by the recorder when it stops in order): cameras that stopped delivering.
std::set<std::string> StoppedCameras(const fs::path& dir) {
  std::set<std::string> stopped;
  const fs::path path = dir / "recording.json";
  if (!fs::exists(path)) return stopped;
  std::ifstream in(path);
  nlohmann::json j;
  try {
    in >> j;
  } catch (const nlohmann::json::exception& e) {
    ThrowInput("{}: not valid JSON: {}", path.string(), e.what());
  }
  if (j.contains("cameras") && j["cameras"].is_array())
    for (const auto& c : j["cameras"])
      if (c.value("stopped", false)) stopped.insert(c.value("name", ""));
  return stopped;
}

nlohmann::json ManifestJson(const SessionManifest& m) {
  nlohmann::json cams = nlohmann::json::array();
  for (const auto& c : m.cameras)
    cams.push_back({{"name", c.name}, {"width", c.width}, {"height", c.height}, {"backend", c.backend},
                    {"serial", c.serial}, {"pixel_format", c.pixel_format}});
  return {{"name", m.name}, {"source", m.source}, {"fps", m.fps}, {"codec", m.codec}, {"created_at", m.created_at},
          {"category", m.category}, {"sequences", m.sequences}, {"cameras", cams}};
}

}  // namespace

RegisterResult RegisterSessionFolder(Catalog& catalog, const fs::path& dir_in, const RegisterOptions& options) {
  options.Check();
  ExpectDirectory(dir_in, "--input (session folder)");
  const fs::path dir = fs::absolute(dir_in).lexically_normal();
  const SessionManifest manifest = ReadManifest(dir);
  const std::string session_name = options.session_name.empty() ? manifest.name : options.session_name;
  const std::set<std::string> stopped = StoppedCameras(dir);

  RegisterResult result;
  // Read and check every file before the first catalogue write: a bad file stores nothing.
  const std::vector<std::string> kinds = {"motion", "calibration"};
  // segments[kind][camera index]
  std::map<std::string, std::vector<std::vector<Segment>>> segments;
  for (const auto& kind : kinds) {
    auto& per_camera = segments[kind];
    for (const auto& cam : manifest.cameras)
      per_camera.push_back(FindSegments(dir, cam, kind, manifest.codec, options, &result));
  }
  // Motion takes: one sequence, or one per segment number when the manifest names several.
  const auto& motion = segments["motion"];
  std::set<int> motion_segment_numbers;
  for (const auto& cam_segments : motion)
    for (const auto& s : cam_segments) motion_segment_numbers.insert(s.number);
  if (manifest.sequences.size() > 1 && manifest.sequences.size() != motion_segment_numbers.size())
    ThrowInput("{}: session.sequences names {} takes but the cameras hold {} motion segments",
               (dir / "session.toml").string(), manifest.sequences.size(), motion_segment_numbers.size());

  auto transaction = catalog.Begin();
  SessionInfo session_info;
  session_info.name = session_name;
  session_info.root_dir = dir.string();
  session_info.source = manifest.source;
  session_info.options_json = DumpJson(ManifestJson(manifest));
  result.session = catalog.AddSession(session_info);

  std::vector<camera_id_t> camera_ids;
  for (const auto& cam : manifest.cameras) {
    CameraInfo info;
    info.session = result.session;
    info.name = cam.name;
    info.width = cam.width;
    info.height = cam.height;
    info.backend = cam.backend;
    info.serial = cam.serial;
    camera_ids.push_back(catalog.AddCamera(info));
  }
  result.cameras = static_cast<int>(camera_ids.size());

  for (const auto& kind : kinds) {
    const auto& per_camera = segments[kind];
    bool any = false;
    for (const auto& cam_segments : per_camera) any = any || !cam_segments.empty();
    if (!any) continue;
    // A take is a set of segment numbers; group indices are per take.
    std::vector<std::pair<std::string, std::set<int>>> takes;
    if (kind == "motion" && manifest.sequences.size() > 1) {
      int i = 0;
      for (int number : motion_segment_numbers) takes.push_back({manifest.sequences[i++], {number}});
    } else {
      std::set<int> all;
      for (const auto& cam_segments : per_camera)
        for (const auto& s : cam_segments) all.insert(s.number);
      std::string name = session_name + "_" + kind;
      if (kind == "motion" && manifest.sequences.size() == 1) name = manifest.sequences[0];
      takes.push_back({name, all});
    }
    for (const auto& [take_name, numbers] : takes) {
      // The take's group range and, per camera, the row of each group.
      int64_t first = INT64_MAX, last = INT64_MIN;
      std::vector<std::map<int64_t, std::pair<int, const SidecarRow*>>> by_group(per_camera.size());
      for (size_t c = 0; c < per_camera.size(); ++c)
        for (size_t si = 0; si < per_camera[c].size(); ++si) {
          const Segment& s = per_camera[c][si];
          if (!numbers.count(s.number)) continue;
          for (const auto& row : s.rows) {
            if (!by_group[c].emplace(row.group_index, std::make_pair(static_cast<int>(si), &row)).second)
              ThrowInput("{}: group {} appears twice for camera '{}'", (dir / s.sidecar).string(), row.group_index,
                         manifest.cameras[c].name);
            first = std::min(first, row.group_index);
            last = std::max(last, row.group_index);
          }
        }
      if (first > last) continue;  // every file of the take is empty
      // Recordings: one per camera and segment; dropped = groups of the segment's span this camera lacks.
      std::vector<std::vector<recording_id_t>> recording_ids(per_camera.size());
      std::map<int, std::pair<int64_t, int64_t>> segment_span;  // segment number -> [first, last] group
      for (size_t c = 0; c < per_camera.size(); ++c)
        for (const auto& s : per_camera[c]) {
          if (!numbers.count(s.number) || s.rows.empty()) continue;
          auto [it, inserted] = segment_span.emplace(s.number, std::make_pair(s.rows.front().group_index,
                                                                              s.rows.back().group_index));
          if (!inserted) {
            it->second.first = std::min(it->second.first, s.rows.front().group_index);
            it->second.second = std::max(it->second.second, s.rows.back().group_index);
          }
        }
      for (size_t c = 0; c < per_camera.size(); ++c) {
        for (size_t si = 0; si < per_camera[c].size(); ++si) {
          const Segment& s = per_camera[c][si];
          if (!numbers.count(s.number)) {
            recording_ids[c].push_back(recording_id_t());
            continue;
          }
          RecordingInfo rec;
          rec.session = result.session;
          rec.camera = camera_ids[c];
          rec.kind = kind;
          rec.segment = s.number;
          rec.path = s.video.string();
          rec.sidecar_path = s.sidecar.string();
          rec.codec = manifest.codec;
          rec.frame_count = static_cast<int64_t>(s.rows.size());
          const auto span = segment_span.find(s.number);
          if (span != segment_span.end())
            rec.dropped = (span->second.second - span->second.first + 1) - rec.frame_count;
          const bool last_segment = si + 1 == per_camera[c].size();
          rec.complete = s.complete && !(last_segment && stopped.count(manifest.cameras[c].name));
          recording_ids[c].push_back(catalog.AddRecording(rec));
          result.lost_images += s.lost;
        }
      }
      SequenceInfo seq;
      seq.session = result.session;
      seq.name = take_name;
      seq.category = kind == "calibration" ? "calibration" : manifest.category;
      seq.fps = manifest.fps;
      const sequence_id_t sequence = catalog.AddSequence(seq);
      // Frames: every group of the take's range, even one no camera delivered (all holes).
      std::vector<FrameInfo> frames;
      frames.reserve(last - first + 1);
      int64_t t0 = -1;
      for (int64_t g = first; g <= last; ++g) {
        FrameInfo f;
        f.sequence = sequence;
        f.index = g - first;
        int64_t sum = 0, n = 0;
        for (const auto& cam_rows : by_group) {
          const auto it = cam_rows.find(g);
          if (it != cam_rows.end() && it->second.second->host_timestamp_ns > 0) {
            sum += it->second.second->host_timestamp_ns;
            ++n;
          }
        }
        if (n > 0) {
          const int64_t mean = sum / n;
          if (t0 < 0) t0 = mean - static_cast<int64_t>((g - first) / manifest.fps * 1e9);
          f.timestamp_s = (mean - t0) * 1e-9;
        } else {
          f.timestamp_s = (g - first) / manifest.fps;
        }
        frames.push_back(f);
      }
      const std::vector<frame_id_t> frame_ids = catalog.AddFrames(frames);
      result.frames += static_cast<int64_t>(frame_ids.size());
      std::vector<FrameImage> images;
      images.reserve(frame_ids.size() * per_camera.size());
      for (int64_t g = first; g <= last; ++g) {
        for (size_t c = 0; c < per_camera.size(); ++c) {
          FrameImage im;
          im.frame = frame_ids[g - first];
          im.camera = camera_ids[c];
          const auto it = by_group[c].find(g);
          if (it != by_group[c].end()) {
            const SidecarRow& row = *it->second.second;
            im.recording = recording_ids[c][it->second.first];
            im.position = row.position;
            im.camera_frame_id = row.camera_frame_id;
            im.device_timestamp_ns = row.device_timestamp_ns;
            im.host_timestamp_ns = row.host_timestamp_ns;
            ++result.images;
          } else {
            ++result.holes;  // an explicit hole: a row with NULL position and recording
          }
          images.push_back(im);
        }
        if (images.size() >= 20000) {
          catalog.PutFrameImages(images);
          images.clear();
        }
      }
      catalog.PutFrameImages(images);
    }
  }
  transaction.Commit();
  return result;
}

}  // namespace handrig
