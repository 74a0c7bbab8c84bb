#include "capture/session_layout.h"

#include <toml++/toml.h>

#include <fstream>
#include <sstream>

#include "core/catalog.h"
#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;

void WriteManifest(const fs::path& dir, const SessionManifest& m) {
  toml::table session{{"name", m.name}, {"source", m.source}, {"fps", m.fps}, {"codec", m.codec},
                      {"created_at", m.created_at.empty() ? NowUtc() : m.created_at}, {"category", m.category}};
  toml::array sequences;
  for (const auto& s : m.sequences) sequences.push_back(s);
  session.insert("sequences", sequences);
  toml::array cameras;
  for (const auto& c : m.cameras) {
    cameras.push_back(toml::table{{"name", c.name}, {"width", c.width}, {"height", c.height}, {"backend", c.backend},
                                  {"serial", c.serial}, {"pixel_format", c.pixel_format}});
  }
  toml::table root{{"session", session}, {"cameras", cameras}};
  const fs::path path = dir / "session.toml";
  const fs::path tmp = path.string() + ".partial";
  {
    std::ofstream out(tmp);
    out << "# handrig session manifest (docs/session-layout.md)\n" << root << "\n";
    if (!out) ThrowInput("{}: cannot write (disk full?)", path.string());
  }
  fs::rename(tmp, path);
}

SessionManifest ReadManifest(const fs::path& dir) {
  const fs::path path = dir / "session.toml";
  if (!fs::exists(path)) ThrowInput("{}: no session manifest (is {} a session folder?)", path.string(), dir.string());
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}:{}: {}", path.string(), e.source().begin.line, e.description());
  }
  SessionManifest m;
  const auto* session = root["session"].as_table();
  if (!session) ThrowInput("{}: missing [session] table", path.string());
  auto need_str = [&](const toml::table& t, const char* key, const std::string& where) {
    const auto v = t[key].value<std::string>();
    if (!v) ThrowInput("{}: {}.{} is missing or not a string", path.string(), where, key);
    return *v;
  };
  m.name = need_str(*session, "name", "session");
  CheckName(m.name, path.string() + ": session.name");
  m.source = need_str(*session, "source", "session");
  m.fps = (*session)["fps"].value<double>().value_or(30.0);
  if (!(m.fps > 0)) ThrowInput("{}: session.fps must be positive", path.string());
  m.codec = (*session)["codec"].value<std::string>().value_or("ffv1");
  m.created_at = (*session)["created_at"].value<std::string>().value_or("");
  m.category = (*session)["category"].value<std::string>().value_or("");
  if (const auto* seqs = (*session)["sequences"].as_array())
    for (const auto& s : *seqs)
      if (auto v = s.value<std::string>()) m.sequences.push_back(*v);
  const auto* cameras = root["cameras"].as_array();
  if (!cameras || cameras->empty()) ThrowInput("{}: no [[cameras]] entries", path.string());
  for (size_t i = 0; i < cameras->size(); ++i) {
    const auto* t = (*cameras)[i].as_table();
    const std::string where = "cameras[" + std::to_string(i) + "]";
    if (!t) ThrowInput("{}: {} is not a table", path.string(), where);
    SessionCamera c;
    c.name = need_str(*t, "name", where);
    CheckName(c.name, path.string() + ": " + where + ".name");
    c.width = static_cast<int>((*t)["width"].value<int64_t>().value_or(0));
    c.height = static_cast<int>((*t)["height"].value<int64_t>().value_or(0));
    if (c.width <= 0 || c.height <= 0) ThrowInput("{}: camera '{}': width and height must be positive", path.string(), c.name);
    c.backend = (*t)["backend"].value<std::string>().value_or("");
    c.serial = (*t)["serial"].value<std::string>().value_or("");
    c.pixel_format = (*t)["pixel_format"].value<std::string>().value_or("Mono8");
    for (const auto& other : m.cameras)
      if (other.name == c.name) ThrowInput("{}: camera '{}' appears twice", path.string(), c.name);
    m.cameras.push_back(c);
  }
  return m;
}

fs::path CameraDir(const std::string& camera) { return fs::path("cameras") / camera; }

fs::path VideoPath(const std::string& camera, const std::string& kind, int segment, const std::string& codec) {
  char name[64];
  std::snprintf(name, sizeof(name), "%s_%04d.%s", kind.c_str(), segment, codec == "raw" ? "raw" : "mkv");
  return CameraDir(camera) / name;
}

fs::path SidecarPath(const std::string& camera, const std::string& kind, int segment) {
  char name[64];
  std::snprintf(name, sizeof(name), "%s_%04d.csv", kind.c_str(), segment);
  return CameraDir(camera) / name;
}

fs::path DetectionsDir(const std::string& camera) { return fs::path("detections") / camera; }
fs::path GroundTruthDir() { return "ground_truth"; }

std::string SidecarHeader() { return "group_index,camera_frame_id,device_timestamp_ns,host_timestamp_ns,position"; }

std::string FormatSidecarRow(const SidecarRow& r) {
  return fmt::format("{},{},{},{},{}", r.group_index, r.camera_frame_id, r.device_timestamp_ns, r.host_timestamp_ns,
                     r.position);
}

std::vector<SidecarRow> ReadSidecar(const fs::path& path, int* dropped_lines) {
  std::ifstream in(path);
  if (!in) ThrowInput("{}: cannot read sidecar", path.string());
  std::string line;
  if (!std::getline(in, line) || line != SidecarHeader())
    ThrowInput("{}:1: not a handrig sidecar (expected header '{}')", path.string(), SidecarHeader());
  std::vector<SidecarRow> rows;
  int dropped = 0, lineno = 1;
  std::string content;
  while (std::getline(in, line)) {
    ++lineno;
    const bool complete_line = !in.eof();  // the last line of a crashed file has no newline
    SidecarRow r;
    char extra = 0;
    const int n = std::sscanf(line.c_str(), "%ld,%ld,%ld,%ld,%ld%c", &r.group_index, &r.camera_frame_id,
                              &r.device_timestamp_ns, &r.host_timestamp_ns, &r.position, &extra);
    if (n != 5 || !complete_line) {
      if (!complete_line) {
        ++dropped;
        break;
      }
      ThrowInput("{}:{}: malformed sidecar line '{}'", path.string(), lineno, line);
    }
    rows.push_back(r);
  }
  if (dropped_lines) *dropped_lines = dropped;
  return rows;
}

}  // namespace handrig
