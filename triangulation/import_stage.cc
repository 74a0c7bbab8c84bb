#include "triangulation/import_stage.h"

#include <dirent.h>
#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_pipeline.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <string_view>
#include <unordered_map>
#include <utility>

#include "core/catalog_import.h"
#include "core/catalog_keypoints.h"
#include "core/catalog_rig.h"
#include "core/catalog_runs.h"
#include "core/catalog_sessions.h"
#include "core/cli.h"
#include "core/error.h"
#include "core/machine.h"
#include "core/paths.h"
#include "core/progress.h"
#include "core/safe_text.h"
#include "core/stop_signals.h"
#include "triangulation/dlc_h5.h"
#include "triangulation/frame_triangulation.h"
#include "triangulation/json_scan.h"
#include "triangulation/session_folder.h"

namespace handrig {

namespace fs = std::filesystem;

void ImportOptions::Check() const {
  if (input.empty() == detections.empty()) ThrowInput("give exactly one of --input SESSION_DIR and --detections DIR");
  if (!detections.empty() && session.empty()) ThrowInput("--detections needs --session");
  if (!session.empty()) CheckName(session, "--session");
  if (!sequence.empty()) CheckName(sequence, "--sequence");
  if (batch_frames < 1) ThrowInput("--batch-frames must be at least 1");
  CheckThreads(threads, "--threads");
  if (handedness_check_every < 0) ThrowInput("--handedness-check-every must not be negative");
  if (handedness_check_frames < 0) ThrowInput("--handedness-check-frames must not be negative");
  if ((image_width > 0) != (image_height > 0) || image_width < 0 || image_height < 0)
    ThrowInput("--image-size: {}x{} is not an image size (WxH, both positive)", image_width, image_height);
  if (!(fps > 0) || !std::isfinite(fps)) ThrowInput("--fps: {} must be a positive frame rate", fps);
}

void ParseImageSize(const std::string& text, int* width, int* height) {
  const auto x = text.find('x');
  int w = 0, h = 0;
  size_t used_w = 0, used_h = 0;
  try {
    if (x != std::string::npos) {
      w = std::stoi(text.substr(0, x), &used_w);
      h = std::stoi(text.substr(x + 1), &used_h);
    }
  } catch (const std::exception&) {
    used_w = 0;
  }
  if (x == std::string::npos || used_w != x || used_h != text.size() - x - 1 || w <= 0 || h <= 0)
    ThrowInput("--image-size '{}': expected WxH in pixels, e.g. 1920x1080", text);
  *width = w;
  *height = h;
}

nlohmann::json ImportOptions::ToJson() const {
  return {{"input", input},
          {"detections", detections},
          {"session", session},
          {"sequence", sequence},
          {"format", FormatName(format)},
          {"handedness", handedness == Handedness::kSubject ? "subject" : "mirrored"},
          {"match", match == FrameMatch::kIndex ? "index" : "timestamp"},
          {"strict", strict},
          {"batch_frames", batch_frames},
          {"threads", threads},
          {"handedness_check_every", handedness_check_every},
          {"handedness_check_frames", handedness_check_frames},
          {"create_session", create_session},
          {"image_size", image_width > 0 ? nlohmann::json({image_width, image_height}) : nlohmann::json()},
          {"fps", fps},
          {"joint_map", joint_map}};
}

namespace {

// One detection to parse: a per-frame file, a JSON Lines line, or a CSV frame (already parsed).
struct Unit {
  int camera = 0;
  int source = 0;           // index in the sources
  int line = 0;             // JSON Lines / CSV line (0 for per-frame files)
  int64_t name_frame = -1;  // frame index from the file name
  size_t file = 0;          // per-frame files: index in the source's frame_files
  std::string_view text;    // JSON Lines: the line (in its batch's text block)
  bool parsed = false;      // CSV: `view` is ready
  ParsedView view;
  std::string error;
};

// A batch in flight through the pipeline: read (in order) -> parsed (in parallel) -> checked and stored (in
// order). Batches are recycled, so their buffers are allocated once per import, not once per detection.
struct Batch {
  std::vector<Unit> units;               // JSON Lines units point into their file's mapping
  std::vector<size_t> jsonl_end;         // JSON Lines: where each file's block of this batch ends
  std::vector<std::string> file_errors;  // whole files that could not be read (CSV), counted as malformed
};

enum class Layout { kFrameFiles, kJsonLines, kCsv, kH5 };
const char* LayoutName(Layout l) {
  return l == Layout::kFrameFiles  ? "per-frame files"
         : l == Layout::kJsonLines ? "json lines"
         : l == Layout::kCsv       ? "csv"
                                   : "hdf5";
}
// Whole-file layouts: one camera's table, read at once and handed out in batches of frames.
bool TableLayout(Layout l) { return l == Layout::kCsv || l == Layout::kH5; }

struct CameraSource {
  int camera = 0;
  Layout layout = Layout::kFrameFiles;
  fs::path path;                                             // folder (per-frame files) or file
  std::vector<std::pair<int64_t, std::string>> frame_files;  // (frame index from the name, file name)
};

// One camera's detections in the input folder, named after the camera.
struct DetectionEntry {
  std::string camera;
  Layout layout = Layout::kFrameFiles;
  fs::path path;
};

// The folder's camera entries in name order: sub-folders (per-frame files), .jsonl / .ndjson, .csv and .h5 files.
// Hidden entries and other files (READMEs, notes) are not cameras.
std::vector<DetectionEntry> ListDetectionEntries(const fs::path& root) {
  std::vector<DetectionEntry> out;
  for (const auto& e : fs::directory_iterator(root)) {
    const std::string name = e.path().filename().string();
    if (name.empty() || name[0] == '.') continue;
    DetectionEntry d;
    d.path = e.path();
    std::error_code ec;
    if (e.is_directory(ec)) {
      // OpenPose and Pose2Sim name a camera's output folder <camera>_json.
      d.camera = name.size() > 5 && name.ends_with("_json") ? name.substr(0, name.size() - 5) : name;
      d.layout = Layout::kFrameFiles;
    } else {
      const std::string ext = e.path().extension().string();
      if (ext == ".jsonl" || ext == ".ndjson")
        d.layout = Layout::kJsonLines;
      else if (ext == ".csv")
        d.layout = Layout::kCsv;
      else if (ext == ".h5" || ext == ".hdf5")
        d.layout = Layout::kH5;
      else
        continue;
      // A camera's file that is a FIFO, a device, a dangling link or a link loop: refused by name, never opened.
      ExpectFile(e.path(), "detections file");
      d.camera = e.path().stem().string();
    }
    out.push_back(std::move(d));
  }
  std::sort(out.begin(), out.end(), [](const auto& a, const auto& b) { return a.path < b.path; });
  return out;
}

// The session or take an import created: deleted again (with everything under it) unless the import finished.
class CreatedRows {
 public:
  explicit CreatedRows(Catalog& catalog) : catalog_(catalog) {}
  ~CreatedRows() {
    if (done_) return;
    try {
      Remove();
    } catch (const std::exception& e) {
      spdlog::error("could not remove what the failed import created: {}", e.what());
    }
  }
  // Removes what was created now (once); returns what it removed ("" when nothing).
  std::string Remove() {
    if (done_) return "";
    done_ = true;
    if (session) {
      DeleteSession(catalog_, *session);
      return "the session this import created was removed again, with everything stored under it";
    }
    if (sequence) {
      DeleteSequence(catalog_, *sequence);
      return "the take this import created was removed again, with the rows stored in it";
    }
    return "";
  }
  CreatedRows(const CreatedRows&) = delete;
  CreatedRows& operator=(const CreatedRows&) = delete;
  void Keep() { done_ = true; }
  std::optional<session_id_t> session;
  std::optional<sequence_id_t> sequence;

 private:
  Catalog& catalog_;
  bool done_ = false;
};

bool ParseDigits(std::string_view digits, int64_t* out) {
  if (digits.empty() || digits.size() > 12) return false;
  int64_t v = 0;
  for (char c : digits) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  *out = v;
  return true;
}

// The frame number of a per-frame file's stem: "000012", or OpenPose's own "NAME_000000000012_keypoints".
bool ParseFrameNumber(std::string_view stem, int64_t* out) {
  if (ParseDigits(stem, out)) return true;
  constexpr std::string_view kOpenPoseSuffix = "_keypoints";
  if (stem.size() <= kOpenPoseSuffix.size() || !stem.ends_with(kOpenPoseSuffix)) return false;
  stem.remove_suffix(kOpenPoseSuffix.size());
  const size_t underscore = stem.rfind('_');
  return ParseDigits(underscore == std::string_view::npos ? stem : stem.substr(underscore + 1), out);
}

// A file descriptor that closes itself.
class Fd {
 public:
  Fd() = default;
  explicit Fd(int fd) : fd_(fd) {}
  ~Fd() {
    if (fd_ >= 0) ::close(fd_);
  }
  Fd(Fd&& o) noexcept : fd_(std::exchange(o.fd_, -1)) {}
  Fd& operator=(Fd&& o) noexcept {
    std::swap(fd_, o.fd_);
    return *this;
  }
  int get() const { return fd_; }

 private:
  int fd_ = -1;
};

// Grows *buffer to at least `size` bytes (doubling), never shrinks it: buffers keep their size as capacity and
// the bytes in use are counted apart, so nothing is zero-filled twice.
void Grow(std::string* buffer, size_t size) {
  if (buffer->size() < size) buffer->resize(std::max(size, 2 * buffer->size()));
}

// Reads the whole file `name` in the folder `dir` into *buffer (reused: no allocation once warm) and returns
// the text. Plain POSIX calls relative to the folder: no stream objects, no path lookup from the root per file.
// `folder` names `dir` in error messages (the path is only built then).
std::string_view ReadFileInto(int dir, const char* name, const fs::path& folder, std::string* buffer) {
  Fd fd(::openat(dir, name, O_RDONLY | O_CLOEXEC));
  if (fd.get() < 0) ThrowInput("{}: cannot open ({})", (folder / name).string(), std::strerror(errno));
  size_t size = 0;
  while (true) {
    Grow(buffer, size + 16384);
    const ssize_t n = ::read(fd.get(), buffer->data() + size, buffer->size() - size);
    if (n < 0) {
      if (errno == EINTR) continue;
      ThrowInput("{}: read failed ({})", (folder / name).string(), std::strerror(errno));
    }
    size += static_cast<size_t>(n);
    // A regular file returns what was asked unless it ends: a short read is the end (one syscall saved).
    if (n == 0 || size < buffer->size()) break;
  }
  return {buffer->data(), size};
}

std::string ReadWhole(const fs::path& path) {
  std::string s;
  s.resize(ReadFileInto(AT_FDCWD, path.c_str(), fs::path(), &s).size());
  return s;
}

// A JSON Lines file, mapped into memory and handed out in blocks of whole lines: no copy of the text, no
// buffers to allocate (the pages are the kernel's page cache), and the blocks stay valid until the object goes.
class LineBlocks {
 public:
  explicit LineBlocks(const fs::path& path) : path_(path) {
    Fd fd(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
    if (fd.get() < 0) ThrowInput("{}: cannot open ({})", path.string(), std::strerror(errno));
    struct stat st {};
    if (::fstat(fd.get(), &st) != 0) ThrowInput("{}: cannot stat ({})", path.string(), std::strerror(errno));
    size_ = static_cast<size_t>(st.st_size);
    if (size_ == 0) return;
    void* map = ::mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd.get(), 0);
    if (map == MAP_FAILED) ThrowInput("{}: cannot map ({})", path.string(), std::strerror(errno));
    data_ = static_cast<const char*>(map);
    ::madvise(map, size_, MADV_SEQUENTIAL);
  }
  ~LineBlocks() {
    if (data_) ::munmap(const_cast<char*>(data_), size_);
  }
  LineBlocks(const LineBlocks&) = delete;
  LineBlocks& operator=(const LineBlocks&) = delete;

  // Unmaps (MADV_DONTNEED) the whole pages before `offset`, text that has been parsed: at the full scale the
  // files are far larger than memory, and pages this process no longer maps are the cheapest to reclaim.
  void Release(size_t offset) {
    const size_t page = static_cast<size_t>(::sysconf(_SC_PAGESIZE));
    const size_t end = std::min(offset, size_) / page * page;
    if (!data_ || end <= released_) return;
    ::madvise(const_cast<char*>(data_) + released_, end - released_, MADV_DONTNEED);
    released_ = end;
  }
  size_t position() const { return pos_; }

  // The next `lines` lines (fewer at the end of the file; the last may lack its '\n'); empty at the end.
  std::string_view Next(int lines) {
    const size_t begin = pos_;
    for (int found = 0; found < lines && pos_ < size_; ++found) {
      const void* nl = std::memchr(data_ + pos_, '\n', size_ - pos_);
      pos_ = nl ? static_cast<const char*>(nl) - data_ + 1 : size_;
    }
    return {data_ + begin, pos_ - begin};
  }

 private:
  fs::path path_;
  const char* data_ = nullptr;
  size_t size_ = 0, pos_ = 0, released_ = 0;
};

struct Context {
  const ImportOptions* options;
  std::vector<CameraInfo> cameras;
  std::vector<ParseContext> parse;  // per camera
  std::vector<FrameInfo> frames;
  std::unordered_map<int64_t, size_t> frame_of_index;  // frame index -> position in frames
  std::vector<double> times;                           // sorted timestamps and their positions
  std::vector<size_t> time_position;
  double tolerance_s = 0;
  std::optional<Rig> rig;
  std::vector<bool> calibrated;  // per camera of `rig`: a camera the calibration left out is not checked
  std::vector<TriangulationCamera> tri_cameras;
};

constexpr int kFormats = static_cast<int>(KeypointFormat::kDlc) + 1;

struct Stats {
  int64_t units = 0, rows = 0, hands = 0, duplicate_labels = 0, dropped_hands = 0, malformed = 0, out_of_range = 0;
  int64_t duplicates = 0, per_landmark_scores = 0, landmarks = 0, deleted = 0, zero_confidence_hands = 0;
  std::array<int64_t, kFormats> formats{};
  std::vector<std::string> errors;  // the first 100
  int64_t checked_frames = 0, checked_views = 0, inconsistent_views = 0;
  std::vector<int64_t> checked_per_camera, inconsistent_per_camera;
  void Error(const std::string& e) {
    if (errors.size() < 100) errors.push_back(e);
  }
};

std::string Where(const CameraSource& src, const Unit& u) {
  if (src.layout == Layout::kFrameFiles) return (src.path / src.frame_files[u.file].second).string();
  return fmt::format("{}:{}", src.path.string(), u.line);
}

// What a parsing thread keeps between detections.
struct Worker {
  JsonDocument doc;
  std::string text, error;
};

// Parses the units in parallel (reading per-frame files on the way).
void ParseUnits(const Context& ctx, const std::vector<CameraSource>& sources, const std::vector<Fd>& dirs,
                tbb::enumerable_thread_specific<Worker>& workers, std::vector<Unit>* units) {
  tbb::parallel_for(tbb::blocked_range<size_t>(0, units->size(), 16), [&](const tbb::blocked_range<size_t>& r) {
    Worker& w = workers.local();
    for (size_t i = r.begin(); i < r.end(); ++i) {
      Unit& u = (*units)[i];
      if (u.parsed) continue;
      const CameraSource& src = sources[u.source];
      try {
        std::string_view json = u.text;
        if (src.layout == Layout::kFrameFiles) {
          const std::string& name = src.frame_files[u.file].second;
          json = ReadFileInto(dirs[u.source].get(), name.c_str(), src.path, &w.text);
        }
        if (!w.doc.Parse(json, &w.error)) {
          u.error = fmt::format("{}: {}", Where(src, u), w.error);
          continue;
        }
        u.view = ParseDetectionJson(w.doc, ctx.parse[u.camera]);
        u.parsed = true;
      } catch (const InputError& e) {
        u.error = fmt::format("{}: {}", Where(src, u), e.what());
      }
    }
  });
}

}  // namespace

nlohmann::json ImportKeypoints(Catalog& catalog, const ImportOptions& options) {
  options.Check();
  const auto start = std::chrono::steady_clock::now();
  const std::string started_at = NowUtc();
  fs::path root;
  std::string session_name = options.session;
  std::optional<SessionFolder> folder;
  if (!options.input.empty()) {
    folder = ReadSessionFolder(options.input);
    root = fs::path(options.input) / "detections";
    if (session_name.empty()) session_name = folder->name;
    if (!fs::is_directory(root)) ThrowInput("{}: no detections/ folder in the session", options.input);
    ExpectDirectory(root, "--input detections/");
  } else {
    root = options.detections;
    ExpectDirectory(root, "--detections");
  }
  // One entry per camera: a folder of per-frame files, or a .jsonl / .ndjson / .csv / .h5 file.
  const std::vector<DetectionEntry> entries = ListDetectionEntries(root);
  if (entries.empty()) ThrowInput("{}: no detections (per-camera folders, .jsonl, .csv or .h5 files)", root.string());

  // What this import creates (a session, a take) is removed again when it fails: nothing half-made stays.
  CreatedRows created(catalog);
  // --strict: what the import creates (a session, a take) stays in one open transaction until every detection
  // passed the check, so a refusal rolls it back and leaves the catalogue byte for byte as it was.
  std::optional<Catalog::Transaction> strict_pending;
  if (options.strict) strict_pending.emplace(&catalog);
  std::optional<SessionInfo> session = catalog.FindSession(session_name);
  if (!session) {
    if (!options.create_session)
      ThrowInput(
          "{}: no session '{}': import its calibration first (handrig-calibrate import creates the session with the "
          "file's cameras), or create it from the detections with --create-session --image-size WxH (sessions with "
          "footage come from handrig-synth or handrig-record replay)",
          catalog.path().string(), session_name);
    if (options.image_width <= 0)
      ThrowInput(
          "--create-session needs --image-size WxH: the catalogue keeps every camera's image size (or import the "
          "calibration first: handrig-calibrate import creates session '{}' with the sizes its file gives)",
          session_name);
    auto tx = catalog.Begin();
    SessionInfo info;
    info.name = session_name;
    info.source = "import";
    info.options_json = DumpJson(options.ToJson());
    const session_id_t id = catalog.AddSession(info);
    for (const DetectionEntry& e : entries) {
      CheckName(e.camera, e.path.string() + ": camera name");
      CameraInfo c;
      c.session = id;
      c.name = e.camera;
      c.width = options.image_width;
      c.height = options.image_height;
      catalog.AddCamera(c);
    }
    tx.Commit();
    created.session = id;
    session = catalog.GetSession(id);
    spdlog::info("created session '{}' with {} cameras ({}x{}) named by the detection files", session_name,
                 entries.size(), options.image_width, options.image_height);
  }
  // Without --sequence: the session's only motion take (calibration takes have no hand detections). A session
  // without one (or, without footage, a --sequence it lacks) gets the take, its frames from the detections.
  std::vector<SequenceInfo> sequences;
  for (const auto& s : catalog.Sequences(session->id))
    if (!options.sequence.empty() || s.category != "calibration") sequences.push_back(s);
  std::optional<SequenceInfo> sequence;
  for (const auto& s : sequences)
    if (options.sequence.empty() ? sequences.size() == 1 : s.name == options.sequence) sequence = s;
  std::string new_sequence;
  if (!sequence) {
    const bool footage = !session->root_dir.empty() || !catalog.Recordings(session->id).empty();
    std::vector<std::string> names;
    for (const auto& s : sequences) names.push_back(s.name);
    if (sequences.empty() || (!options.sequence.empty() && !footage)) {
      new_sequence = options.sequence.empty() ? session->name + "_motion" : options.sequence;
      CheckName(new_sequence, "--sequence");
      if (const auto other = catalog.FindSequence(new_sequence))
        ThrowInput(
            "--sequence: '{}' is already a sequence of session '{}' (sequence names are unique in the "
            "catalogue): choose another with --sequence",
            new_sequence, catalog.GetSession(other->session).name);
    } else if (options.sequence.empty()) {
      ThrowInput("session '{}' has {} sequences ({}): choose one with --sequence", session->name, sequences.size(),
                 fmt::join(names, ", "));
    } else {
      ThrowInput(
          "--sequence: session '{}' has no sequence '{}'; it has {} (a session with footage gets its takes "
          "from the recording)",
          session->name, options.sequence, fmt::join(names, ", "));
    }
  }
  const std::string sequence_name = sequence ? sequence->name : new_sequence;

  // DeepLabCut bodyparts -> joints: the --joint-map file, or the default names.
  const JointMap joint_map = options.joint_map.empty() ? JointMap() : ReadJointMap(options.joint_map);
  Context ctx;
  ctx.options = &options;
  ctx.cameras = catalog.Cameras(session->id);
  std::unordered_map<std::string, int> camera_index;
  for (size_t i = 0; i < ctx.cameras.size(); ++i) {
    const CameraInfo& c = ctx.cameras[i];
    camera_index[c.name] = static_cast<int>(i);
    ParseContext p;
    p.width = c.width;
    p.height = c.height;
    p.handedness = options.handedness;
    p.format = options.format;
    p.joint_map = &joint_map;
    ctx.parse.push_back(p);
  }

  // Sources: <root>/<cam>/ (per-frame files; <root>/<cam>/<sequence>/ when present), <root>/<cam>.jsonl,
  // <root>/<cam>.csv, <root>/<cam>.h5.
  std::vector<CameraSource> sources;
  for (const DetectionEntry& e : entries) {
    CameraSource src;
    const std::string& camera = e.camera;
    src.layout = e.layout;
    src.path = e.path;
    if (src.layout == Layout::kFrameFiles && fs::is_directory(e.path / sequence_name))
      src.path = e.path / sequence_name;
    const auto it = camera_index.find(camera);
    if (it == camera_index.end()) {
      std::string known;
      for (const auto& c : ctx.cameras) known += (known.empty() ? "" : ", ") + c.name;
      ThrowInput("{}: unknown camera '{}': session '{}' has cameras {}", e.path.string(), camera, session->name, known);
    }
    src.camera = it->second;
    if (src.layout == Layout::kFrameFiles) {
      // readdir rather than directory_iterator: no path objects for each of a camera's ~10^5 files.
      std::unique_ptr<DIR, int (*)(DIR*)> dir(::opendir(src.path.c_str()), &::closedir);
      if (!dir) ThrowInput("{}: cannot open ({})", src.path.string(), std::strerror(errno));
      while (const dirent* d = ::readdir(dir.get())) {
        const std::string_view name = d->d_name;
        if (name.size() <= 5 || name.substr(name.size() - 5) != ".json") continue;
        bool regular = d->d_type == DT_REG;
        if (d->d_type == DT_LNK || d->d_type == DT_UNKNOWN) {  // follows links, as a directory listing does
          struct stat st {};
          regular = ::fstatat(::dirfd(dir.get()), d->d_name, &st, 0) == 0 && S_ISREG(st.st_mode);
        }
        if (!regular) continue;
        int64_t index = -1;
        if (!ParseFrameNumber(name.substr(0, name.size() - 5), &index))
          ThrowInput(
              "{}: the file name is not a frame number (expected NNNNNN.json, or OpenPose's "
              "NAME_NNNNNNNNNNNN_keypoints.json)",
              (src.path / name).string());
        src.frame_files.push_back({index, std::string(name)});
      }
      std::sort(src.frame_files.begin(), src.frame_files.end());
    }
    sources.push_back(std::move(src));
  }
  for (size_t a = 0; a < sources.size(); ++a)
    for (size_t b = 0; b < a; ++b)
      if (sources[a].camera == sources[b].camera)
        ThrowInput("{} and {}: two detection sources for camera '{}'", sources[b].path.string(),
                   sources[a].path.string(), ctx.cameras[sources[a].camera].name);

  std::unique_ptr<tbb::global_control> threads;
  if (options.threads > 0)
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, options.threads);

  // Per-frame folders, opened once: files are opened relative to them.
  std::vector<Fd> dirs(sources.size());
  for (size_t s = 0; s < sources.size(); ++s)
    if (sources[s].layout == Layout::kFrameFiles) {
      dirs[s] = Fd(::open(sources[s].path.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC));
      if (dirs[s].get() < 0) ThrowInput("{}: cannot open ({})", sources[s].path.string(), std::strerror(errno));
    }
  tbb::enumerable_thread_specific<Worker> workers;

  // A take created from the detections: the frame indices (and times) they name, collected by a first pass.
  std::map<int64_t, std::optional<double>> found_frames;
  bool collecting = false;
  // CSV files come one camera at a time, so a batch never holds a frame's other views: the handedness check of
  // such an import keeps the checked frames' rows of every batch and runs once all are read.
  const bool defer_check =
      std::any_of(sources.begin(), sources.end(), [](const CameraSource& s) { return TableLayout(s.layout); });
  int64_t check_every = 1;
  // Triangulates the checked frames and counts the views the swap test flips.
  auto check_handedness = [&](std::vector<std::pair<size_t, std::vector<ViewKeypoints>>>& work, Stats* stats) {
    std::vector<FrameTriangulation> results(work.size());
    FrameTriangulationOptions fo;
    tbb::parallel_for(size_t(0), work.size(), [&](size_t i) {
      std::sort(work[i].second.begin(), work[i].second.end(),
                [](const ViewKeypoints& a, const ViewKeypoints& b) { return a.view < b.view; });
      if (work[i].second.size() >= 3)
        results[i] = TriangulateFrame(*ctx.rig, ctx.tri_cameras, work[i].second, ctx.frames[work[i].first].index, fo);
    });
    for (size_t i = 0; i < work.size(); ++i) {
      if (work[i].second.size() < 3) continue;
      ++stats->checked_frames;
      for (const auto& v : work[i].second) {
        if (results[i].view_scores.empty()) break;
        ++stats->checked_views;
        ++stats->checked_per_camera[v.view];
      }
      for (int v : results[i].swapped_views) {
        ++stats->inconsistent_views;
        ++stats->inconsistent_per_camera[v];
      }
    }
  };

  // The storing pass's run (core/catalog_runs.h): its row commits with the first batch and says, batch by batch,
  // what is stored, until the import completes.
  std::optional<StageRun> stage_run;
  int64_t old_rows_deleted = 0;
  auto mark = [&](int64_t rows_stored) {
    stage_run->Mark({{"rows_stored", rows_stored}, {"old_rows_deleted", old_rows_deleted}});
  };

  // The whole import, as a function of whether it stores: strict mode runs it once without storing first, and a
  // new take's frames are collected (`collecting`) before either.
  auto run = [&](bool store, Stats* stats) {
    std::map<size_t, std::vector<std::pair<int, Keypoints2d>>> deferred;  // frame position -> (camera, points)
    stats->checked_per_camera.assign(ctx.cameras.size(), 0);
    stats->inconsistent_per_camera.assign(ctx.cameras.size(), 0);
    std::vector<std::vector<bool>> seen(ctx.cameras.size(), std::vector<bool>(ctx.frames.size(), false));
    int64_t total = 0;  // per-frame files are counted; JSON Lines and CSV are assumed to cover every frame
    for (const auto& s : sources) total += s.layout == Layout::kFrameFiles ? s.frame_files.size() : ctx.frames.size();
    std::unique_ptr<Progress> progress;
    if (options.progress && store) progress = std::make_unique<Progress>("import " + sequence->name, total, "views");
    bool deleted = false;
    std::vector<Keypoints2dRow> rows, sorted;
    std::vector<size_t> row_frame;  // position in ctx.frames of each row
    std::vector<int> row_camera;    // camera index of each row

    // Checks a parsed batch (frames, duplicates), tests the handedness across views, stores it: in batch order.
    auto store_batch = [&](Batch& batch) {
      // SIGINT/SIGTERM: this batch is not stored (WriteRun marks the run and says what is).
      if (const int signal = PendingStopSignal())
        throw Interrupted(signal, fmt::format("stopped by {} before anything was stored: the catalogue holds what it "
                                              "held before", SignalName(signal)));
      rows.clear();
      row_frame.clear();
      row_camera.clear();
      for (const std::string& e : batch.file_errors) {
        ++stats->malformed;
        stats->Error(e);
      }
      for (Unit& u : batch.units) {
        ++stats->units;
        const CameraSource& src = sources[u.source];
        if (!u.error.empty()) {
          ++stats->malformed;
          stats->Error(u.error);
          continue;
        }
        if (collecting) {
          if (options.match == FrameMatch::kIndex) {
            if (u.view.frame && u.name_frame >= 0 && *u.view.frame != u.name_frame) continue;  // malformed later
            const int64_t index = u.view.frame ? *u.view.frame : u.name_frame >= 0 ? u.name_frame : u.line - 1;
            auto& time = found_frames[index];
            if (!time && u.view.timestamp_s) time = *u.view.timestamp_s;
          } else if (u.view.timestamp_s) {
            const int64_t index = std::llround(*u.view.timestamp_s * options.fps);
            found_frames[index] = index / options.fps;
          }
          continue;
        }
        // Which frame: by index (file name, "frame" member, or line order) or by timestamp.
        std::optional<size_t> pos;
        int64_t index = -1;
        if (options.match == FrameMatch::kIndex) {
          index = u.view.frame ? *u.view.frame : u.name_frame;
          if (u.view.frame && u.name_frame >= 0 && *u.view.frame != u.name_frame) {
            ++stats->malformed;
            stats->Error(
                fmt::format("{}: frame {} inside, {} in the file name", Where(src, u), *u.view.frame, u.name_frame));
            continue;
          }
          if (index < 0) index = u.line - 1;  // JSON Lines without "frame": line n is frame n-1
          const auto it = ctx.frame_of_index.find(index);
          if (it != ctx.frame_of_index.end()) pos = it->second;
        } else {
          if (!u.view.timestamp_s) {
            ++stats->malformed;
            stats->Error(fmt::format("{}: --match timestamp but no timestamp_s/timestamp_ms", Where(src, u)));
            continue;
          }
          const double t = *u.view.timestamp_s;
          const auto it = std::lower_bound(ctx.times.begin(), ctx.times.end(), t);
          double best = ctx.tolerance_s;
          for (auto cand : {it, it == ctx.times.begin() ? it : it - 1}) {
            if (cand == ctx.times.end()) continue;
            if (std::abs(*cand - t) <= best) {
              best = std::abs(*cand - t);
              pos = ctx.time_position[cand - ctx.times.begin()];
            }
          }
        }
        if (!pos) {
          ++stats->out_of_range;
          const std::string what = options.match == FrameMatch::kIndex
                                       ? fmt::format("frame {}", index)
                                       : fmt::format("timestamp {:.6f} s", *u.view.timestamp_s);
          stats->Error(fmt::format("{}: {} is not in sequence '{}' (frames {}..{})", Where(src, u), what,
                                   sequence->name, ctx.frames.front().index, ctx.frames.back().index));
          continue;
        }
        if (seen[u.camera][*pos]) {
          ++stats->duplicates;
          stats->Error(fmt::format("{}: frame {} of camera '{}' was already imported from another line or file",
                                   Where(src, u), ctx.frames[*pos].index, ctx.cameras[u.camera].name));
          continue;
        }
        seen[u.camera][*pos] = true;
        ++stats->formats[static_cast<int>(u.view.format)];
        stats->hands += u.view.hands;
        stats->duplicate_labels += u.view.duplicate_labels;
        stats->dropped_hands += u.view.dropped_hands;
        stats->per_landmark_scores += u.view.per_landmark_scores;
        stats->zero_confidence_hands += u.view.zero_confidence_hands;
        stats->landmarks += u.view.hands * kJointsPerHand;
        Keypoints2dRow& row = rows.emplace_back();
        row.frame = ctx.frames[*pos].id;
        row.camera = ctx.cameras[u.camera].id;
        row.source = KeypointSource::kDetector;
        row.points = u.view.points;
        row_frame.push_back(*pos);
        row_camera.push_back(u.camera);
      }
      // Handedness across views: triangulate every N-th frame and count the views the swap test flips.
      if (ctx.rig && store) {  // the strict mode's checking pass leaves it to the storing pass
        std::map<size_t, std::vector<ViewKeypoints>> by_frame;
        for (size_t r = 0; r < rows.size(); ++r) {
          if (ctx.frames[row_frame[r]].index % check_every != 0 || !ctx.calibrated[row_camera[r]]) continue;
          if (defer_check)
            deferred[row_frame[r]].push_back({row_camera[r], rows[r].points});
          else
            by_frame[row_frame[r]].push_back({row_camera[r], &rows[r].points, nullptr});
        }
        std::vector<std::pair<size_t, std::vector<ViewKeypoints>>> work(by_frame.begin(), by_frame.end());
        check_handedness(work, stats);
      }
      if (store) {
        // Key order (frame, camera) for the catalogue's b-tree: appends instead of page splits in the middle.
        std::vector<uint32_t> order(rows.size());
        for (size_t i = 0; i < order.size(); ++i) order[i] = static_cast<uint32_t>(i);
        std::sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) {
          return rows[a].frame != rows[b].frame ? rows[a].frame < rows[b].frame : rows[a].camera < rows[b].camera;
        });
        sorted.resize(rows.size());
        for (size_t i = 0; i < order.size(); ++i) sorted[i] = rows[order[i]];
        // Re-importing replaces the detector's rows of the sequence (in the first batch's transaction); manual
        // rows are never touched. The ids are the catalogue's own (ctx.frames, ctx.cameras): bulk path.
        const int64_t stored = stats->rows + static_cast<int64_t>(rows.size());
        const int64_t removed = BulkPutKeypoints2d(
            catalog, sorted, deleted ? std::nullopt : std::optional(sequence->id), KeypointSource::kDetector,
            [&](int64_t deleted_now) {
              if (!deleted) old_rows_deleted = deleted_now;
              mark(stored);
            });
        if (!deleted) stats->deleted = removed;
        deleted = true;
        TestSignalAfterBatch(stage_run->batches());
      }
      stats->rows += static_cast<int64_t>(rows.size());
      if (progress) progress->Add(static_cast<int64_t>(batch.units.size()));
    };

    // Recycled batches: as many as the pipeline has tokens.
    std::vector<std::unique_ptr<Batch>> all_batches;
    std::vector<Batch*> free_batches;
    std::mutex free_mutex;
    auto take_batch = [&]() -> Batch* {
      std::lock_guard lock(free_mutex);
      if (free_batches.empty()) {
        all_batches.push_back(std::make_unique<Batch>());
        free_batches.push_back(all_batches.back().get());
      }
      Batch* b = free_batches.back();
      free_batches.pop_back();
      b->units.clear();
      b->file_errors.clear();
      b->jsonl_end.clear();
      return b;
    };
    auto give_batch = [&](Batch* b) {
      std::lock_guard lock(free_mutex);
      free_batches.push_back(b);
    };

    // The input, batch by batch: per-frame files (all cameras together, frame-major), then the JSON Lines files
    // (in lockstep, batch_frames lines of each), then the CSV files (one at a time).
    std::vector<std::pair<int64_t, int>> keys;  // per-frame files: (frame index, source)
    for (size_t s = 0; s < sources.size(); ++s)
      if (sources[s].layout == Layout::kFrameFiles)
        for (const auto& f : sources[s].frame_files) keys.push_back({f.first, static_cast<int>(s)});
    std::sort(keys.begin(), keys.end());
    std::vector<size_t> next_file(sources.size(), 0);
    size_t next_key = 0;
    std::vector<int> jsonl;  // JSON Lines sources
    std::vector<std::unique_ptr<LineBlocks>> line_blocks;
    std::vector<int> line_no;
    for (size_t s = 0; s < sources.size(); ++s) {
      if (sources[s].layout != Layout::kJsonLines) continue;
      jsonl.push_back(static_cast<int>(s));
      line_blocks.push_back(std::make_unique<LineBlocks>(sources[s].path));
      line_no.push_back(0);
    }
    bool jsonl_more = !jsonl.empty();
    size_t csv_source = 0;
    std::vector<CsvFrame> csv_frames;
    size_t csv_next = 0;
    const size_t frame_batch = static_cast<size_t>(options.batch_frames) * std::max<size_t>(1, sources.size());

    auto fill = [&](Batch* b) -> bool {
      if (next_key < keys.size()) {
        while (next_key < keys.size() && b->units.size() < frame_batch) {
          const int s = keys[next_key].second;
          Unit& u = b->units.emplace_back();
          u.camera = sources[s].camera;
          u.source = s;
          u.name_frame = keys[next_key].first;
          u.file = next_file[s]++;
          ++next_key;
        }
        return true;
      }
      while (jsonl_more) {
        jsonl_more = false;
        for (size_t i = 0; i < jsonl.size(); ++i) {
          const std::string_view block = line_blocks[i]->Next(options.batch_frames);
          b->jsonl_end.resize(jsonl.size(), 0);
          b->jsonl_end[i] = line_blocks[i]->position();
          if (block.empty()) continue;
          jsonl_more = true;
          size_t pos = 0;
          while (pos < block.size()) {
            const void* nl = std::memchr(block.data() + pos, '\n', block.size() - pos);
            const size_t end = nl ? static_cast<const char*>(nl) - block.data() : block.size();
            std::string_view line(block.data() + pos, end - pos);
            pos = end + 1;
            ++line_no[i];
            if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
            if (line.find_first_not_of(" \t") == std::string_view::npos) continue;
            Unit& u = b->units.emplace_back();
            u.camera = sources[jsonl[i]].camera;
            u.source = jsonl[i];
            u.line = line_no[i];
            u.text = line;
          }
        }
        if (!b->units.empty()) return true;
      }
      while (csv_source < sources.size()) {
        const CameraSource& src = sources[csv_source];
        if (!TableLayout(src.layout)) {
          ++csv_source;
          continue;
        }
        if (csv_next == 0 && csv_frames.empty()) {
          try {
            csv_frames = src.layout == Layout::kH5 ? ReadDlcH5(src.path, ctx.parse[src.camera])
                                                   : ParseDetectionCsv(ReadWhole(src.path), ctx.parse[src.camera]);
          } catch (const InputError& e) {
            b->file_errors.push_back(fmt::format("{}: {}", src.path.string(), e.what()));
            ++csv_source;
            return true;
          }
        }
        if (csv_next >= csv_frames.size()) {
          csv_frames.clear();
          csv_next = 0;
          ++csv_source;
          continue;
        }
        for (; csv_next < csv_frames.size() && b->units.size() < static_cast<size_t>(options.batch_frames);
             ++csv_next) {
          Unit& u = b->units.emplace_back();
          u.camera = src.camera;
          u.source = static_cast<int>(csv_source);
          u.line = csv_frames[csv_next].line;
          u.view = csv_frames[csv_next].view;
          u.parsed = true;
        }
        return true;
      }
      return false;
    };

    // Reading, parsing (in parallel, several batches at once) and storing (one thread at a time) overlap.
    tbb::parallel_pipeline(
        4, tbb::make_filter<void, Batch*>(tbb::filter_mode::serial_in_order, [&](tbb::flow_control& fc) -> Batch* {
             Batch* b = take_batch();
             if (fill(b)) return b;
             give_batch(b);
             fc.stop();
             return nullptr;
           }) & tbb::make_filter<Batch*, Batch*>(tbb::filter_mode::parallel, [&](Batch* b) {
             ParseUnits(ctx, sources, dirs, workers, &b->units);
             return b;
           }) & tbb::make_filter<Batch*, void>(tbb::filter_mode::serial_in_order, [&](Batch* b) {
             store_batch(*b);
             for (size_t i = 0; i < b->jsonl_end.size(); ++i) line_blocks[i]->Release(b->jsonl_end[i]);
             give_batch(b);
           }));
    if (store && !deleted) {
      auto tx = catalog.Begin();
      stats->deleted = old_rows_deleted = catalog.DeleteKeypoints2d(sequence->id, KeypointSource::kDetector);
      mark(0);
      tx.Commit();
    }
    if (!deferred.empty()) {
      std::vector<std::pair<size_t, std::vector<ViewKeypoints>>> work;
      for (const auto& [pos, views] : deferred) {
        auto& w = work.emplace_back(pos, std::vector<ViewKeypoints>());
        for (const auto& [camera, points] : views) w.second.push_back({camera, &points, nullptr});
      }
      check_handedness(work, stats);
    }
    if (progress) progress->Finish();
  };

  if (!new_sequence.empty()) {
    Stats scan;
    collecting = true;
    run(false, &scan);
    collecting = false;
    if (found_frames.empty())
      ThrowInput("{}: no detection names a frame{} ({} of {} detections malformed{}): nothing to make take '{}' of",
                 root.string(), options.match == FrameMatch::kTimestamp ? " time (--match timestamp)" : "",
                 scan.malformed, scan.units, scan.errors.empty() ? "" : ", the first: " + scan.errors.front(),
                 new_sequence);
    auto tx = catalog.Begin();
    SequenceInfo info;
    info.session = session->id;
    info.name = new_sequence;
    info.category = "motion";
    info.fps = options.fps;
    const sequence_id_t id = catalog.AddSequence(info);
    std::vector<FrameInfo> frames;
    frames.reserve(found_frames.size());
    for (const auto& [index, time] : found_frames)
      frames.push_back({frame_id_t(), id, index, time ? *time : index / options.fps, false});
    catalog.AddFrames(frames);
    tx.Commit();
    if (!created.session) created.sequence = id;
    sequence = catalog.FindSequence(new_sequence);
    spdlog::info("created sequence '{}' of session '{}': {} frames ({}..{}) at {} fps from the detections",
                 new_sequence, session->name, frames.size(), frames.front().index, frames.back().index, options.fps);
  }

  ctx.frames = catalog.Frames(sequence->id);
  if (ctx.frames.empty()) ThrowInput("sequence '{}' has no frames", sequence->name);
  for (size_t i = 0; i < ctx.frames.size(); ++i) ctx.frame_of_index[ctx.frames[i].index] = i;
  if (options.match == FrameMatch::kTimestamp) {
    std::vector<std::pair<double, size_t>> t;
    for (size_t i = 0; i < ctx.frames.size(); ++i)
      if (ctx.frames[i].timestamp_s) t.push_back({*ctx.frames[i].timestamp_s, i});
    if (t.empty()) ThrowInput("--match timestamp: the frames of sequence '{}' have no timestamps", sequence->name);
    std::sort(t.begin(), t.end());
    for (auto& [time, pos] : t) {
      ctx.times.push_back(time);
      ctx.time_position.push_back(pos);
    }
    ctx.tolerance_s = 0.5 / (sequence->fps > 0 ? sequence->fps : 30.0);
  }
  // The check's stride: every N-th frame, widened on long sequences so that about handedness_check_frames are
  // triangulated (a 250,000-frame take: every 125th, 2,000 frames, plenty for a per-camera share).
  check_every = options.handedness_check_every;
  if (check_every > 0 && options.handedness_check_frames > 0)
    check_every =
        std::max<int64_t>(check_every, (static_cast<int64_t>(ctx.frames.size()) + options.handedness_check_frames - 1) /
                                           options.handedness_check_frames);
  const bool calibrated = catalog.LatestCalibration(session->id).has_value();
  if (options.handedness_check_every > 0 && calibrated) {
    PartialRig partial = LoadPartialRig(catalog, session->id);
    ctx.rig = std::move(partial.rig);
    ctx.calibrated = std::move(partial.calibrated);
    ctx.tri_cameras = MakeTriangulationCameras(*ctx.rig);
  }

  Stats stats;
  if (options.strict) {
    Stats check;
    run(false, &check);
    const int64_t bad = check.malformed + check.out_of_range + check.duplicates;
    if (bad > 0) {
      std::string list;
      for (size_t i = 0; i < std::min<size_t>(check.errors.size(), 10); ++i) list += "\n  " + check.errors[i];
      ThrowInput("--strict: {} malformed, {} out of range, {} duplicated of {} detections; nothing was stored:{}",
                 check.malformed, check.out_of_range, check.duplicates, check.units, list);
    }
  }
  if (strict_pending) strict_pending->Commit();
  RunInfo run_info;
  run_info.stage = "import";
  run_info.session = session->id;
  run_info.started_at = started_at;
  run_info.options_json = DumpJson(options.ToJson());
  stage_run.emplace(catalog, run_info, std::vector<SequenceInfo>{*sequence});
  WriteRun(
      *stage_run,
      [&] {
        TestSignalAfterBatch(0);  // the test hook's "before the first batch"
        run(true, &stats);
      },
      [&] { return created.Remove(); });
  created.Keep();
  for (size_t i = 0; i < std::min<size_t>(stats.errors.size(), 20); ++i) spdlog::warn("skipped {}", stats.errors[i]);
  if (stats.errors.size() > 20) spdlog::warn("... and more skipped inputs (see the summary)");

  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  nlohmann::json cameras_json = nlohmann::json::object();
  nlohmann::json mostly_swapped = nlohmann::json::array();
  for (size_t c = 0; c < ctx.cameras.size(); ++c) {
    if (stats.checked_per_camera[c] == 0) continue;
    const double share = double(stats.inconsistent_per_camera[c]) / stats.checked_per_camera[c];
    if (stats.inconsistent_per_camera[c] > 0) cameras_json[ctx.cameras[c].name] = share;
    if (share > 0.5 && stats.checked_per_camera[c] >= 3) {
      mostly_swapped.push_back(ctx.cameras[c].name);
      spdlog::warn(
          "camera '{}' labels the hands the other way round in {:.0f}% of the checked frames: is its image "
          "mirrored, or its --handedness convention different?",
          ctx.cameras[c].name, 100 * share);
    }
  }
  // Whether the cross-view check ran, and why not: a silent skip reads as "no camera is swapped".
  std::string not_run;
  if (options.handedness_check_every == 0)
    not_run = "turned off (--handedness-check-every 0)";
  else if (!calibrated)
    not_run = fmt::format("session '{}' has no calibration to triangulate with (import one: handrig-calibrate import)",
                          session->name);
  else if (stats.checked_frames == 0)
    not_run = fmt::format("no checked frame (every {}th) had detections in 3 or more calibrated cameras", check_every);
  nlohmann::json handedness_check = {{"ran", not_run.empty()}};
  if (!not_run.empty()) {
    handedness_check["reason"] = not_run;
    spdlog::warn("the cross-view handedness check did not run: {}", not_run);
  }
  if (ctx.rig) {
    handedness_check["every_nth_frame"] = check_every;
    handedness_check["checked_frames"] = stats.checked_frames;
    handedness_check["checked_views"] = stats.checked_views;
    handedness_check["inconsistent_views"] = stats.inconsistent_views;
    handedness_check["inconsistent_share_per_camera"] = cameras_json;
    handedness_check["cameras_mostly_swapped"] = mostly_swapped;
  }
  std::string confidence_source = "none";
  if (stats.landmarks > 0)
    confidence_source = stats.per_landmark_scores == 0                 ? "hand score"
                        : stats.per_landmark_scores >= stats.landmarks ? "per-landmark"
                                                                       : "mixed";
  std::map<std::string, int64_t> formats;
  for (int f = 0; f < kFormats; ++f)
    if (stats.formats[f] > 0) formats[FormatName(static_cast<KeypointFormat>(f))] = stats.formats[f];
  std::vector<std::string> layouts;
  for (const auto& s : sources)
    if (std::find(layouts.begin(), layouts.end(), LayoutName(s.layout)) == layouts.end())
      layouts.push_back(LayoutName(s.layout));
  nlohmann::json summary = {{"session", session->name},
                            {"sequence", sequence->name},
                            {"created_session", created.session.has_value()},
                            {"created_sequence", !new_sequence.empty()},
                            {"root", root.string()},
                            {"layouts", layouts},
                            {"formats", formats},
                            {"cameras_with_detections", sources.size()},
                            {"cameras", ctx.cameras.size()},
                            {"frames", ctx.frames.size()},
                            {"detections", stats.units},
                            {"rows_stored", stats.rows},
                            {"rows_replaced", stats.deleted},
                            {"hands", stats.hands},
                            {"duplicate_labels", stats.duplicate_labels},
                            {"dropped_hands", stats.dropped_hands},
                            {"malformed", stats.malformed},
                            {"out_of_range", stats.out_of_range},
                            {"duplicates", stats.duplicates},
                            {"skipped", stats.errors},
                            {"confidence_source", confidence_source},
                            {"zero_confidence_hands", stats.zero_confidence_hands},
                            {"handedness", options.handedness == Handedness::kSubject ? "subject" : "mirrored"},
                            {"handedness_check", handedness_check},
                            {"seconds", seconds},
                            {"frame_views_per_second", seconds > 0 ? stats.rows / seconds : 0.0}};
  // The run is complete: its row (in progress since the first batch) says so, with the summary.
  summary["run_id"] = stage_run->Complete(summary).value;
  if (stats.zero_confidence_hands > 0)
    spdlog::info(
        "{} hands had visibility/presence 0 on every landmark (MediaPipe's fill: its hand model computes neither): "
        "their joints take the hand's handedness score",
        stats.zero_confidence_hands);
  spdlog::info(
      "import {}: {} rows from {} detections of {} cameras ({} malformed, {} out of range skipped), "
      "{:.0f} frame-views/s",
      sequence->name, stats.rows, stats.units, sources.size(), stats.malformed, stats.out_of_range,
      seconds > 0 ? stats.rows / seconds : 0.0);
  return summary;
}

int RunImport(int argc, char** argv) {
  CLI::App app{
      "Imports 2D hand keypoints (Mediapipe, Mediapipe Tasks, OpenPose JSON, CSV, DeepLabCut CSV/HDF5) into the "
      "catalogue; a session without a take gets one from the detections (docs/import.md)"};
  CommonOptions common;
  AddCommonOptions(app, &common);
  ImportOptions o;
  std::string format = "auto", handedness = "subject", match = "index";
  bool quiet = false;
  app.add_option("--input", o.input, "A session folder: its detections/<cam>/... are imported");
  app.add_option("--detections", o.detections,
                 "A folder of per-camera detections (<cam>/NNNNNN.json, <cam>.jsonl, <cam>.csv, DeepLabCut <cam>.csv "
                 "or <cam>.h5)");
  app.add_option("--session", o.session, "Catalogue session (default with --input: the name in session.toml)");
  app.add_option("--sequence", o.sequence,
                 "Sequence (default: the session's only one; a session without one gets <session>_motion, its "
                 "frames from the detections)");
  std::string image_size;
  app.add_flag("--create-session", o.create_session,
               "Create a missing session, with one camera per detection entry (needs --image-size)");
  app.add_option("--image-size", image_size, "WxH: the image size of the cameras --create-session creates");
  app.add_option("--fps", o.fps, "Frame rate of a sequence created from the detections")->capture_default_str();
  app.add_option("--format", format, "auto, mediapipe, tasks, openpose, csv or dlc")->capture_default_str();
  app.add_option("--joint-map", o.joint_map,
                 "DeepLabCut files: a TOML mapping bodyparts to joints (default: left_/right_ + Mediapipe names)");
  app.add_option("--handedness", handedness, "What the labels mean: subject (the person's own hands) or mirrored")
      ->check(CLI::IsMember({"subject", "mirrored"}))
      ->capture_default_str();
  app.add_option("--match", match, "Match frames by index or timestamp")
      ->check(CLI::IsMember({"index", "timestamp"}))
      ->capture_default_str();
  app.add_flag("--strict", o.strict, "Stop at any malformed input (exit 1) and store nothing");
  app.add_option("--batch-frames", o.batch_frames, "Frames per batch and transaction")->capture_default_str();
  app.add_option("--threads", o.threads, "Worker threads (0: every core)")->capture_default_str();
  app.add_option("--handedness-check-every", o.handedness_check_every,
                 "Test the labels across views on every N-th frame (needs a calibration; 0: off)")
      ->capture_default_str();
  app.add_option("--handedness-check-frames", o.handedness_check_frames,
                 "At most about this many frames checked, spread over the sequence (0: no limit)")
      ->capture_default_str();
  app.add_flag("--quiet", quiet, "No progress bar");
  return RunStage(app, argc, argv, common, [&] {
    o.format = ParseFormatName(format);
    o.handedness = handedness == "mirrored" ? Handedness::kMirrored : Handedness::kSubject;
    o.match = match == "timestamp" ? FrameMatch::kTimestamp : FrameMatch::kIndex;
    o.progress = !quiet;
    if (!image_size.empty()) ParseImageSize(image_size, &o.image_width, &o.image_height);
    o.Check();
    Catalog catalog(common.catalog, o.create_session ? OpenMode::kCreate : OpenMode::kReadWrite);
    // SIGINT/SIGTERM: the batch in hand is not stored, the run is marked interrupted, exit 130/143.
    StopSignals signals;
    nlohmann::json summary;
    try {
      summary = ImportKeypoints(catalog, o);  // records its run (core/catalog_runs.h)
    } catch (const Interrupted& e) {
      spdlog::error("handrig-import {}", e.what());
      return e.exit_code();
    }
    WriteSummaryJson(common.summary_json, summary);
    return 0;
  });
}

}  // namespace handrig
