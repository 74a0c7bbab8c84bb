#include "capture/record/rig_config.h"

#include <toml++/toml.h>

#include <cmath>
#include <cstdlib>
#include <set>
#include <thread>

#include "capture/record/node_protocol.h"
#include "capture/video_io.h"
#include "core/catalog.h"
#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {
// Accepted frame rates of a rig (rig.fps).
constexpr double kMinRigFps = 1.0, kMaxRigFps = 1000.0;
}  // namespace

bool IsLoopbackHost(const std::string& address) {
  const size_t colon = address.rfind(':');
  std::string host = colon == std::string::npos ? address : address.substr(0, colon);
  if (host.size() > 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
  if (host == "localhost" || host == "::1") return true;
  // 127.a.b.c, each part a decimal 0..255
  if (host.rfind("127.", 0) != 0) return false;
  int parts = 0;
  size_t pos = 0;
  while (pos <= host.size()) {
    size_t end = host.find('.', pos);
    if (end == std::string::npos) end = host.size();
    const std::string part = host.substr(pos, end - pos);
    if (part.empty() || part.size() > 3 || part.find_first_not_of("0123456789") != std::string::npos ||
        std::stoi(part) > 255)
      return false;
    ++parts;
    pos = end + 1;
  }
  return parts == 4;
}

int64_t RigConfig::frames_per_segment() const { return std::max<int64_t>(1, std::llround(segment_s * fps)); }

int RigConfig::resolved_writer_threads() const {
  const int cameras_n = std::max<int>(1, static_cast<int>(cameras.size()));
  if (writer_threads > 0) return std::min(writer_threads, cameras_n);
  const int cores = std::max(2, static_cast<int>(std::thread::hardware_concurrency()));
  // Encoders are CPU-bound: one per core. Raw writers mostly wait in write(2) (page cache, dirty-page
  // throttling): a few per core keep the disk busy while some wait.
  return std::min(cameras_n, codec == "raw" ? 4 * cores : cores);
}

void RigConfig::Check() const {
  CheckName(name, "rig.name");
  if (sync != "software" && sync != "hardware" && sync != "free" && sync != "replay")
    ThrowInput("rig.sync: '{}' is not software, hardware, free or replay", sync);
  if (!(fps >= kMinRigFps && fps <= kMaxRigFps))
    ThrowInput("rig.fps: {} must be in [{}, {}]", fps, kMinRigFps, kMaxRigFps);
  if (codec != "ffv1" && codec != "mjpeg" && codec != "raw")
    ThrowInput("output.codec: '{}' is not ffv1, mjpeg or raw", codec);
  if (mjpeg_quality < 1 || mjpeg_quality > 100) ThrowInput("output.mjpeg_quality: {} must be in 1..100", mjpeg_quality);
  if (!(segment_s > 0 && segment_s <= 86400))
    ThrowInput("output.segment_s: {} must be in (0, 86400] seconds", segment_s);
  if (queue_frames < 2 || queue_frames > 100000)
    ThrowInput("rig.queue_frames: {} must be within 2..100000", queue_frames);
  if (writer_threads < 0 || writer_threads > 1024)
    ThrowInput("output.writer_threads: {} must be within 0..1024 (0: one per CPU core)", writer_threads);
  if (!(stall_timeout_s > 0 && stall_timeout_s <= 3600))
    ThrowInput("rig.stall_timeout_s: {} must be in (0, 3600] seconds", stall_timeout_s);
  // Negative means "not given" (0.45 period); NaN is no tolerance at all.
  if (std::isnan(sync_tolerance_ms) || sync_tolerance_ms > 1e6)
    ThrowInput("rig.sync_tolerance_ms: {} must be in [0, half the frame period] ms", sync_tolerance_ms);
  if (sync == "free" && sync_tolerance_ms >= 0 && sync_tolerance_ms * 1e-3 > period_s() / 2)
    ThrowInput("rig.sync_tolerance_ms: {} ms exceeds half the frame period ({:.1f} ms): groups would overlap",
               sync_tolerance_ms, period_s() * 500);
  if (!(disk.min_free_mb >= 0 && disk.min_free_mb <= 1e9))
    ThrowInput("disk.min_free_mb: {} must be in [0, 1e9] MB", disk.min_free_mb);
  if (!(disk.max_used_percent > 0 && disk.max_used_percent <= 100))
    ThrowInput("disk.max_used_percent: {} must be in (0, 100]", disk.max_used_percent);
  if (cameras.empty()) ThrowInput("cameras: the rig has no cameras");
  if (cameras.size() > 64) ThrowInput("cameras: {} cameras; a session holds at most 64", cameras.size());
  std::set<std::string> host_names, addresses;
  for (const auto& h : hosts) {
    CheckName(h.name, "host '" + h.name + "': name");
    if (!host_names.insert(h.name).second) ThrowInput("host '{}': name appears twice", h.name);
    const size_t colon = h.address.rfind(':');
    if (h.address.empty() || colon == std::string::npos || colon == 0 || colon + 1 == h.address.size() ||
        h.address.find_first_not_of("0123456789", colon + 1) != std::string::npos ||
        std::stol(h.address.substr(colon + 1)) < 1 || std::stol(h.address.substr(colon + 1)) > 65535)
      ThrowInput("host '{}': address '{}' is not ADDR:PORT (port 1..65535)", h.name, h.address);
    if (!addresses.insert(h.address).second)
      ThrowInput("host '{}': address {} is used by another host", h.name, h.address);
  }
  // Keys: every host has one and the controller has its own, or (an insecure rig) none and loopback only.
  size_t keyed = 0;
  for (const auto& h : hosts) keyed += !h.public_key.empty();
  if (!hosts.empty() && (keyed > 0 || !controller_key.empty())) {
    for (const auto& h : hosts)
      if (h.public_key.empty())
        ThrowInput("host '{}': public_key is required when the rig uses keys (the node's keygen .pub file)", h.name);
    if (controller_key.empty())
      ThrowInput("security.controller_key: required when hosts have keys (handrig-record keygen makes one)");
  } else {
    for (const auto& h : hosts)
      if (!IsLoopbackHost(h.address))
        ThrowInput(
            "host '{}': address {} is not a loopback address and the rig has no keys: a rig over a network "
            "authenticates ([security] controller_key and each host's public_key; handrig-record keygen makes "
            "them)",
            h.name, h.address);
  }
  if (!hosts.empty() && sync == "replay") ThrowInput("rig.sync: replay is for one host; remove [[hosts]]");
  if (!(heartbeat_timeout_s >= 0.5 && heartbeat_timeout_s <= 600))
    ThrowInput("rig.heartbeat_timeout_s: {} must be within 0.5..600", heartbeat_timeout_s);
  std::set<std::string> names, ids;
  for (const auto& c : cameras) {
    if (hosts.empty() && !c.host.empty())
      ThrowInput("camera '{}': host '{}' but the config has no [[hosts]]", c.name, c.host);
    if (!hosts.empty() && c.host.empty()) ThrowInput("camera '{}': host is required in a rig with [[hosts]]", c.name);
    if (!hosts.empty() && !host_names.count(c.host))
      ThrowInput("camera '{}': host '{}' is not one of the [[hosts]]", c.name, c.host);
    CheckName(c.name, "camera '" + c.name + "': name");
    c.Check();
    if (!names.insert(c.name).second) ThrowInput("camera '{}': name appears twice", c.name);
    // Device ids are per host: two capture PCs may each have a /dev/video0.
    if (c.backend != "synthetic" && c.backend != "replay" && !ids.insert(c.host + "/" + c.backend + ":" + c.id).second)
      ThrowInput("camera '{}': id '{}' is used by another camera{}", c.name, c.id,
                 c.host.empty() ? "" : " of host '" + c.host + "'");
    if (std::abs(c.fps - fps) > 1e-9) ThrowInput("camera '{}': fps {} differs from rig.fps {}", c.name, c.fps, fps);
    const bool replay = c.backend == "replay";
    if (replay != (sync == "replay"))
      ThrowInput("camera '{}': backend '{}' needs rig.sync = {}", c.name, c.backend,
                 replay ? "\"replay\"" : "software, hardware or free");
    if (sync == "software" && (c.backend == "v4l2" || c.backend == "libcamera"))
      ThrowInput("camera '{}': backend {} has no software trigger; use rig.sync = \"free\"", c.name, c.backend);
    if (sync == "hardware" && c.backend != "aravis")
      ThrowInput("camera '{}': backend {} has no hardware trigger input", c.name, c.backend);
    if (codec == "mjpeg" && (c.width % 2 || c.height % 2))
      ThrowInput("camera '{}': width/height {}x{} must be even for mjpeg", c.name, c.width, c.height);
  }
}

namespace {

struct Reader {
  fs::path path;

  [[noreturn]] void Fail(const std::string& where, const std::string& what) const {
    ThrowInput("{}: {}: {}", path.string(), where, what);
  }
  void KnownKeys(const toml::table& t, const std::string& where, std::initializer_list<const char*> keys) const {
    for (const auto& [key, value] : t) {
      bool known = false;
      for (const char* k : keys) known = known || key.str() == k;
      if (!known) Fail(where, "unknown key '" + std::string(key.str()) + "'");
    }
  }
  template <typename T>
  void Get(const toml::table& t, const char* key, const std::string& where, T* out) const {
    const toml::node* node = t.get(key);
    if (!node) return;
    if constexpr (std::is_same_v<T, std::string>) {
      if (!node->is_string()) Fail(where + "." + key, "must be a string");
      *out = *node->value<std::string>();
    } else if constexpr (std::is_same_v<T, bool>) {
      if (!node->is_boolean()) Fail(where + "." + key, "must be true or false");
      *out = *node->value<bool>();
    } else if constexpr (std::is_integral_v<T>) {
      if (!node->is_integer()) Fail(where + "." + key, "must be an integer");
      *out = CheckedNarrow<T>(*node->value<int64_t>(), fmt::format("{}: {}.{}", path.string(), where, key));
    } else {
      if (!node->is_number()) Fail(where + "." + key, "must be a number");
      *out = *node->value<double>();
      if (!std::isfinite(*out)) Fail(where + "." + key, fmt::format("{} is not a finite number", *out));
    }
  }
  void GetOpt(const toml::table& t, const char* key, const std::string& where, std::optional<double>* out) const {
    if (!t.get(key)) return;
    double v = 0;
    Get(t, key, where, &v);
    *out = v;
  }
  void Camera(const toml::table& t, const std::string& where, CameraSettings* c) const {
    Get(t, "name", where, &c->name);
    Get(t, "backend", where, &c->backend);
    Get(t, "id", where, &c->id);
    Get(t, "replay_camera", where, &c->replay_camera);
    Get(t, "width", where, &c->width);
    Get(t, "height", where, &c->height);
    Get(t, "pixel_format", where, &c->pixel_format);
    Get(t, "fps", where, &c->fps);
    GetOpt(t, "exposure_us", where, &c->exposure_us);
    GetOpt(t, "gain", where, &c->gain);
    Get(t, "trigger_source", where, &c->trigger_source);
    Get(t, "buffers", where, &c->buffers);
    Get(t, "replay_paced", where, &c->replay_paced);
    Get(t, "host", where, &c->host);
  }
};

constexpr std::initializer_list<const char*> kCameraKeys = {
    "name", "backend",        "id",      "replay_camera", "width", "height", "pixel_format", "fps", "exposure_us",
    "gain", "trigger_source", "buffers", "replay_paced",  "count", "host"};

}  // namespace

RigConfig ReadRigConfig(const fs::path& path) {
  ExpectFile(path, "rig config");
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}:{}: {}", path.string(), e.source().begin.line, e.description());
  }
  Reader r{path};
  r.KnownKeys(root, "top level", {"rig", "output", "disk", "defaults", "cameras", "hosts", "security"});
  // Key files named relative to the rig file's folder (or ~/ for the home folder).
  auto key_path = [&](const std::string& value) {
    fs::path p = value;
    if (value.rfind("~/", 0) == 0 && std::getenv("HOME")) p = fs::path(std::getenv("HOME")) / value.substr(2);
    if (p.is_relative()) p = fs::absolute(path).parent_path() / p;
    return p.lexically_normal();
  };
  RigConfig config;
  if (const auto* rig = root["rig"].as_table()) {
    r.KnownKeys(*rig, "rig",
                {"name", "sync", "fps", "queue_frames", "sync_tolerance_ms", "stall_timeout_s", "heartbeat_timeout_s"});
    r.Get(*rig, "heartbeat_timeout_s", "rig", &config.heartbeat_timeout_s);
    r.Get(*rig, "name", "rig", &config.name);
    r.Get(*rig, "sync", "rig", &config.sync);
    r.Get(*rig, "fps", "rig", &config.fps);
    r.Get(*rig, "queue_frames", "rig", &config.queue_frames);
    r.Get(*rig, "sync_tolerance_ms", "rig", &config.sync_tolerance_ms);
    if (rig->get("sync_tolerance_ms") && !(config.sync_tolerance_ms >= 0))
      r.Fail("rig.sync_tolerance_ms", fmt::format("{} must be in [0, half the frame period] ms (leave it out for 0.45 "
                                                  "of the period)",
                                                  config.sync_tolerance_ms));
    r.Get(*rig, "stall_timeout_s", "rig", &config.stall_timeout_s);
  } else {
    r.Fail("rig", "missing [rig] table");
  }
  if (const auto* out = root["output"].as_table()) {
    r.KnownKeys(*out, "output", {"codec", "mjpeg_quality", "segment_s", "writer_threads"});
    r.Get(*out, "writer_threads", "output", &config.writer_threads);
    r.Get(*out, "codec", "output", &config.codec);
    r.Get(*out, "mjpeg_quality", "output", &config.mjpeg_quality);
    r.Get(*out, "segment_s", "output", &config.segment_s);
  }
  if (const auto* disk = root["disk"].as_table()) {
    r.KnownKeys(*disk, "disk", {"min_free_mb", "max_used_percent"});
    r.Get(*disk, "min_free_mb", "disk", &config.disk.min_free_mb);
    r.Get(*disk, "max_used_percent", "disk", &config.disk.max_used_percent);
  }
  if (const toml::node* hosts = root.get("hosts")) {
    const toml::array* list = hosts->as_array();
    if (!list) r.Fail("hosts", "must be [[hosts]] tables");
    for (size_t i = 0; i < list->size(); ++i) {
      const auto* t = (*list)[i].as_table();
      std::string where = "hosts[" + std::to_string(i) + "]";
      if (!t) r.Fail(where, "not a table");
      if (const auto name = (*t)["name"].value<std::string>()) where = "host '" + *name + "'";
      r.KnownKeys(*t, where, {"name", "address", "root", "public_key"});
      HostSettings h;
      std::string host_root, key_file;
      r.Get(*t, "name", where, &h.name);
      r.Get(*t, "address", where, &h.address);
      r.Get(*t, "root", where, &host_root);
      r.Get(*t, "public_key", where, &key_file);
      if (h.name.empty()) r.Fail(where, "name is required");
      if (h.address.empty()) r.Fail(where, "address is required");
      // A node writes and serves only under its own --root: the controller does not choose a folder there.
      if (!host_root.empty())
        r.Fail(where + ".root", "'" + host_root +
                                    "': a node keeps its parts under its own --root only; remove root (or leave it "
                                    "empty) and start the node with --root DIR");
      if (!key_file.empty()) {
        try {
          h.public_key = ReadPublicKeyFile(key_path(key_file));
        } catch (const InputError& e) {
          r.Fail(where + ".public_key", e.what());
        }
      }
      config.hosts.push_back(h);
    }
  }
  if (const toml::node* sec = root.get("security")) {
    const toml::table* t = sec->as_table();
    if (!t) r.Fail("security", "must be a [security] table");
    r.KnownKeys(*t, "security", {"controller_key"});
    std::string key;
    r.Get(*t, "controller_key", "security", &key);
    if (key.empty()) r.Fail("security.controller_key", "must name the controller's secret key file");
    config.controller_key = key_path(key).string();
  }
  CameraSettings defaults;
  defaults.fps = config.fps;
  if (const auto* d = root["defaults"].as_table()) {
    r.KnownKeys(*d, "defaults", kCameraKeys);
    if (d->get("name") || d->get("id") || d->get("count")) r.Fail("defaults", "name, id and count belong to a camera");
    r.Camera(*d, "defaults", &defaults);
  }
  const toml::array* cameras = root["cameras"].as_array();
  if (!cameras || cameras->empty()) r.Fail("cameras", "no [[cameras]] entries");
  for (size_t i = 0; i < cameras->size(); ++i) {
    const auto* t = (*cameras)[i].as_table();
    std::string where = "cameras[" + std::to_string(i) + "]";
    if (!t) r.Fail(where, "not a table");
    if (const auto name = (*t)["name"].value<std::string>()) where = "camera '" + *name + "'";
    r.KnownKeys(*t, where, kCameraKeys);
    CameraSettings c = defaults;
    r.Camera(*t, where, &c);
    if (c.name.empty()) r.Fail(where, "name is required");
    int count = 1;
    r.Get(*t, "count", where, &count);
    if (count < 1 || count > 64) r.Fail(where + ".count", std::to_string(count) + " must be within 1..64");
    // count = N expands to N cameras: name00.., id00.. (ids get the same two-digit suffix).
    for (int k = 0; k < count; ++k) {
      CameraSettings ck = c;
      if (count > 1) {
        char suffix[8];
        std::snprintf(suffix, sizeof(suffix), "%02d", k);
        ck.name += suffix;
        if (!ck.id.empty() && ck.backend != "replay") ck.id += suffix;
      }
      switch (config.sync == "software" ? 0 : config.sync == "hardware" ? 1 : 2) {
        case 0:
          ck.trigger = "software";
          break;
        case 1:
          ck.trigger = "hardware";
          break;
        default:
          ck.trigger = "off";
          break;
      }
      config.cameras.push_back(ck);
    }
  }
  try {
    config.Check();
  } catch (const InputError& e) {
    ThrowInput("{}: {}", path.string(), e.what());
  }
  return config;
}

}  // namespace handrig
