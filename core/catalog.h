// The dataset catalogue: one SQLite file per dataset, shared by every stage. The only code that speaks SQL.
// Schema and blob contract: docs/catalogue.md.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/camera.h"
#include "core/ids.h"
#include "core/skeleton.h"

struct sqlite3;
struct sqlite3_stmt;

namespace handrig {

class PgConnection;
class PgStatement;

inline constexpr int kCatalogSchemaVersion = 3;
inline constexpr int kCatalogApplicationId = 0x48524947;  // "HRIG"

// Session and sequence names are data that may become folder names: 1-64 characters of
// [A-Za-z0-9_.-], not starting with '.' or '-'. Throws InputError naming `what` otherwise.
void CheckName(const std::string& name, const std::string& what);

enum class OpenMode {
  kCreate,     // create the file when missing
  kReadWrite,  // the file must exist
  kReadOnly,   // the file must exist; nothing is ever written
};

enum class KeypointSource : int { kDetector = 0, kManual = 1 };

struct SessionInfo {
  session_id_t id;
  std::string name;
  std::string root_dir;     // footage folder (may be empty)
  std::string source;       // "record", "synth", "replay", "import", ...
  std::string created_at;   // ISO 8601 UTC, set by the catalogue
  std::string options_json; // the producing run's options
};

struct CameraInfo {
  camera_id_t id;
  session_id_t session;
  std::string name;
  int width = 0;
  int height = 0;
  std::string backend;  // "aravis", "v4l2", "libcamera", "replay", "synthetic", "" if unknown
  std::string serial;
};

struct CalibrationInfo {
  calibration_id_t id;
  session_id_t session;
  int version = 0;  // 1, 2, ... per session, assigned by the catalogue
  std::string method;
  std::optional<double> rms_px;
  std::string created_at;
  std::string options_json;
};

// Per-camera parameters of one calibration.
struct CameraParameters {
  camera_id_t camera;
  std::string model = "opencv5";      // pinhole + k1 k2 p1 p2 k3
  std::array<double, 4> intrinsics{}; // fx fy cx cy
  std::vector<double> distortion;     // model-dependent length
  Rigid3d cam_from_world;
  std::optional<double> rms_px;
};
// The stored parameters of a core camera (its model's distortion values only).
CameraParameters ParametersOf(camera_id_t camera, const Camera& c);

struct RecordingInfo {
  recording_id_t id;
  session_id_t session;
  camera_id_t camera;
  std::string kind = "motion";  // "motion" or "calibration"
  int segment = 0;
  std::string path;          // relative to the session's root_dir
  std::string sidecar_path;  // per-frame metadata (CSV), relative to root_dir
  std::string codec;
  int64_t frame_count = 0;
  int64_t dropped = 0;
  bool complete = true;      // false: the camera stopped or the file was recovered partially
};

struct SequenceInfo {
  sequence_id_t id;
  session_id_t session;
  std::string name;
  std::string category;
  double fps = 30.0;
  int64_t frame_count = 0;  // filled by queries
};

struct FrameInfo {
  frame_id_t id;
  sequence_id_t sequence;
  int64_t index = 0;
  std::optional<double> timestamp_s;
  bool needs_review = false;
};

// Where a frame's image of one camera is stored (the recorder's frame map); NULL position = a hole.
struct FrameImage {
  frame_id_t frame;
  camera_id_t camera;
  std::optional<recording_id_t> recording;
  std::optional<int64_t> position;       // index of the image in the recording file
  std::optional<int64_t> camera_frame_id;
  std::optional<int64_t> device_timestamp_ns;
  std::optional<int64_t> host_timestamp_ns;
};

// 42 joints x (x, y, confidence) in pixels, NaN where absent.
using Keypoints2d = std::array<float, kFrameJoints * 3>;
struct Keypoints2dRow {
  frame_id_t frame;
  camera_id_t camera;
  KeypointSource source = KeypointSource::kDetector;
  Keypoints2d points;
};

// Per-joint flags of a 3D joint.
enum Joint3dFlag : uint8_t {
  kJointMeasured = 1,     // triangulated from inlier views
  kJointFilled = 2,       // interpolated by the temporal stage, not measured
  kJointNeedsReview = 4,  // too few inlier views or high error
  kJointSmoothed = 8,     // passed through the temporal filter
  kJointAnnotated = 16,   // re-triangulated from manual annotations
};

// 42 joints x (x, y, z in metres, reprojection error px, views used); NaN xyz where not triangulated.
struct Keypoints3dRow {
  frame_id_t frame;
  std::array<float, kFrameJoints * 5> joints;
  std::array<uint8_t, kFrameJoints> flags{};
  std::array<uint64_t, kFrameJoints> inliers{};  // bit i = camera index i of the session
  std::string method;
};

struct ViewScore {
  frame_id_t frame;
  camera_id_t camera;
  double occlusion = 0;                // 0 visible .. 1 fully occluded
  std::optional<double> agreement_px;  // median reprojection error against the 3D joints
  std::optional<double> overlap;       // overlap of the two hands' boxes, 0..1
  double score = 0;                    // higher is better for annotation
  std::optional<int> rank;             // 1..6 for the six least-occluded views, else NULL
};

// MANO-layout parameters of one hand in one frame.
struct HandParams {
  std::vector<float> betas;                // B
  std::array<float, 3> global_orient{};    // axis-angle
  std::array<float, 45> hand_pose{};       // 15 x 3 axis-angle, MANO joint order
  std::array<float, 3> translation{};      // metres
};

struct HandFitRow {
  frame_id_t frame;
  Hand hand = Hand::kLeft;
  std::optional<model_id_t> model;
  HandParams params;
  std::array<float, kJointsPerHand * 3> joints{};       // fitted joints, Mediapipe order, metres
  std::array<float, kJointsPerHand> joint_residuals{};  // |fit - triangulated| in metres, NaN if missing
  double residual_mm = 0;  // mean joint residual
  int iterations = 0;
  bool converged = false;
  std::string summary;     // solver summary line
};

struct AnnotationRow {
  int64_t id = -1;
  frame_id_t frame;
  std::optional<camera_id_t> camera;
  std::optional<int> joint;  // frame joint index 0..41
  std::string annotator;
  std::string created_at;    // set by the catalogue when empty
  std::string action;        // "place", "move", "delete", "occluded", ...
  std::optional<std::array<float, 3>> before;
  std::optional<std::array<float, 3>> after;
  std::string note;
};

struct ModelInfo {
  model_id_t id;
  std::string name;
  std::string kind;  // "hand_model", "generator", ...
  std::string path;
  std::vector<uint8_t> data;  // optional inline payload
  std::string options_json;
  std::string metrics_json;
  std::string created_at;
};

struct GeneratedMotion {
  int64_t id = -1;
  model_id_t model;
  std::string task;  // "unconstrained", "inbetween", "trajectory"
  int64_t seed = 0;
  int num_frames = 0;
  std::vector<float> joints;  // num_frames x 42 x 3
  std::string condition_json;
  std::string created_at;
};

// Ground truth of a synthetic session.
struct GroundTruthFrame {
  frame_id_t frame;
  std::array<float, kFrameJoints * 3> joints;  // metres
  std::array<HandParams, 2> hands;             // left, right
};

struct GroundTruthView {
  frame_id_t frame;
  camera_id_t camera;
  std::array<float, kFrameJoints> occlusion{};  // 0 visible .. 1 hidden, per joint
};

struct RunInfo {
  run_id_t id;
  std::string stage;
  std::optional<session_id_t> session;
  std::string started_at;
  std::string options_json;
  std::string summary_json;
};

struct CheckReport {
  std::vector<std::string> problems;  // empty: the catalogue is sound
  int64_t blobs_checked = 0;
};

class Catalog {
 public:
  // Opens (or creates) a catalogue: an SQLite file, or a PostgreSQL database given as a postgresql:// URI
  // (docs/team.md). A file or database that is not a handrig catalogue, of a newer schema, or corrupt raises
  // InputError naming it, and it is left byte-for-byte as it was.
  explicit Catalog(const std::filesystem::path& path, OpenMode mode = OpenMode::kReadWrite);
  ~Catalog();
  Catalog(const Catalog&) = delete;
  Catalog& operator=(const Catalog&) = delete;

  const std::filesystem::path& path() const { return path_; }
  int schema_version() const;
  bool read_only() const { return mode_ == OpenMode::kReadOnly; }

  // Scoped write transaction (BEGIN IMMEDIATE): commits on Commit(), rolls back when destroyed without.
  // Nested Begin() calls join the outer transaction.
  class Transaction {
   public:
    explicit Transaction(Catalog* catalog);
    ~Transaction();
    Transaction(Transaction&& other) noexcept;
    Transaction(const Transaction&) = delete;
    Transaction& operator=(const Transaction&) = delete;
    void Commit();

   private:
    friend class Catalog;
    struct Adopt {};
    Transaction(Catalog* catalog, Adopt);  // BEGIN was run by the caller
    Catalog* catalog_;
    bool owner_;
    bool done_ = false;
  };
  Transaction Begin() { return Transaction(this); }
  // Begin, waiting at most `wait_ms` for another writer's lock: nullopt when it was held all that time.
  std::optional<Transaction> TryBegin(int wait_ms);

  // Sessions.
  session_id_t AddSession(const SessionInfo& session);  // InputError if the name exists
  std::optional<SessionInfo> FindSession(const std::string& name) const;
  SessionInfo GetSession(session_id_t id) const;
  std::vector<SessionInfo> Sessions() const;
  void SetSessionRoot(session_id_t id, const std::string& root_dir);

  // Cameras, in id order (the session's camera index order).
  camera_id_t AddCamera(const CameraInfo& camera);
  std::vector<CameraInfo> Cameras(session_id_t session) const;
  std::vector<CameraInfo> AllCameras() const;

  // Calibrations: versioned per session; the newest is the one stages use unless told otherwise.
  calibration_id_t AddCalibration(const CalibrationInfo& info, const std::vector<CameraParameters>& cameras);
  std::vector<CalibrationInfo> Calibrations(session_id_t session) const;
  std::optional<CalibrationInfo> LatestCalibration(session_id_t session) const;
  std::vector<CameraParameters> CalibrationCameras(calibration_id_t calibration) const;
  // The session's rig (names and sizes from cameras, parameters from the calibration), in camera order.
  // Throws InputError when the session has no calibration or a camera lacks parameters.
  Rig LoadRig(session_id_t session, std::optional<calibration_id_t> calibration = std::nullopt) const;

  // Recordings and the frame map.
  recording_id_t AddRecording(const RecordingInfo& recording);
  std::vector<RecordingInfo> Recordings(session_id_t session) const;
  void PutFrameImages(std::span<const FrameImage> images);
  std::vector<FrameImage> FrameImagesOfFrame(frame_id_t frame) const;

  // Sequences and frames.
  sequence_id_t AddSequence(const SequenceInfo& sequence);  // InputError if the name exists
  std::optional<SequenceInfo> FindSequence(const std::string& name) const;
  std::vector<SequenceInfo> Sequences(std::optional<session_id_t> session = std::nullopt) const;
  // Inserts frames (batched); returns their ids in order.
  std::vector<frame_id_t> AddFrames(std::span<const FrameInfo> frames);
  std::vector<FrameInfo> Frames(sequence_id_t sequence) const;
  void SetNeedsReview(frame_id_t frame, bool needs_review);

  // 2D keypoints: one row per (frame, camera, source). Put replaces existing rows of the same key.
  void PutKeypoints2d(std::span<const Keypoints2dRow> rows);
  std::vector<Keypoints2dRow> Keypoints2dOfFrame(frame_id_t frame,
                                                 KeypointSource source = KeypointSource::kDetector) const;
  // Every row of a sequence for one source, ordered by frame index then camera id.
  std::vector<Keypoints2dRow> Keypoints2dOfSequence(sequence_id_t sequence, KeypointSource source) const;
  int64_t DeleteKeypoints2d(sequence_id_t sequence, KeypointSource source);

  // 3D joints, one row per frame.
  void PutKeypoints3d(std::span<const Keypoints3dRow> rows);
  std::optional<Keypoints3dRow> Keypoints3dOfFrame(frame_id_t frame) const;
  std::vector<Keypoints3dRow> Keypoints3dOfSequence(sequence_id_t sequence) const;

  // View scores and ranks.
  void PutViewScores(std::span<const ViewScore> scores);
  std::vector<ViewScore> ViewScoresOfFrame(frame_id_t frame) const;

  // Hand fits, one row per frame and hand.
  void PutHandFits(std::span<const HandFitRow> fits);
  std::vector<HandFitRow> HandFitsOfSequence(sequence_id_t sequence) const;

  // Annotations (an append-only log).
  int64_t AddAnnotation(const AnnotationRow& annotation);
  std::vector<AnnotationRow> AnnotationsOfFrame(frame_id_t frame) const;

  // Ground truth (synthetic sessions).
  void PutGroundTruthFrames(std::span<const GroundTruthFrame> frames);
  std::vector<GroundTruthFrame> GroundTruthOfSequence(sequence_id_t sequence) const;
  void PutGroundTruthCameras(session_id_t session, const std::vector<CameraParameters>& cameras);
  std::vector<CameraParameters> GroundTruthCameras(session_id_t session) const;
  void PutGroundTruthViews(std::span<const GroundTruthView> views);
  std::vector<GroundTruthView> GroundTruthViewsOfFrame(frame_id_t frame) const;

  // Models and generated motions.
  model_id_t AddModel(const ModelInfo& model);  // replaces a model of the same name
  std::optional<ModelInfo> FindModel(const std::string& name) const;
  std::vector<ModelInfo> Models() const;
  int64_t AddGeneratedMotion(const GeneratedMotion& motion);
  std::vector<GeneratedMotion> GeneratedMotions(std::optional<model_id_t> model = std::nullopt) const;

  // Runs: every stage records its resolved options and its summary.
  run_id_t AddRun(const RunInfo& run);
  std::vector<RunInfo> Runs() const;

  // Row counts per table, in schema order.
  std::vector<std::pair<std::string, int64_t>> TableCounts() const;
  // Integrity check, foreign-key check and blob shape check.
  CheckReport Check() const;

  // Escape hatch for the catalogue's own tools and tests; not for stage code. nullptr on PostgreSQL.
  sqlite3* handle() const { return db_; }
  // True when the catalogue is a PostgreSQL database (a postgresql:// URI), false for an SQLite file.
  bool postgres() const { return pg_ != nullptr; }
  PgConnection* pg() const { return pg_.get(); }  // the catalogue's own code only (core/)

  // Whether another connection (another process, another PC) committed a change since the last call: SQLite's
  // data_version, PostgreSQL's NOTIFY on the channel every committing writer signals. Cheap: poll it from a timer
  // (the annotator's frame list, 250 ms). The first call only starts watching and returns false.
  bool ChangedElsewhere();

  // The id the last INSERT gave its row, the rows the last statement changed, whether a transaction is open.
  int64_t LastInsertId() const;
  int64_t Changes() const;
  bool InTransaction() const { return transaction_depth_ > 0; }

 private:
  friend class Statement;
  class StatementCache;
  sqlite3_stmt* Prepare(const char* sql) const;
  PgStatement* PreparePg(const char* sql) const;
  void Exec(const char* sql) const;
  void Migrate();
  void OpenPostgres(const std::string& uri);
  void Reconnect() const;  // PostgreSQL, outside a transaction: a new session when the server went away

  std::filesystem::path path_;  // the file, or the URI with its password masked
  OpenMode mode_;
  sqlite3* db_ = nullptr;
  std::unique_ptr<PgConnection> pg_;
  int transaction_depth_ = 0;
  mutable bool watching_ = false;
  mutable bool missed_changes_ = false;
  int64_t data_version_ = 0;
  std::unique_ptr<StatementCache> cache_;
};

// A --catalog value as messages and logs show it: the file's path, or the PostgreSQL URI with its password masked.
std::string CatalogDisplayName(const std::string& target);
// The server and database of a PostgreSQL catalogue ("host:port/database"); "" for an SQLite file.
std::string CatalogServer(const Catalog& catalog);

// The current time as ISO 8601 UTC ("2026-12-14T17:43:50Z").
std::string NowUtc();

}  // namespace handrig
