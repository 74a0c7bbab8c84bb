// Schema of the catalogue: v1 and the v2 and v3 migrations (docs/catalogue.md is its reference).
#pragma once

namespace handrig::schema {

inline constexpr const char* kV1 = R"SQL(
CREATE TABLE sessions(
  session_id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  root_dir TEXT NOT NULL DEFAULT '',
  source TEXT NOT NULL,
  created_at TEXT NOT NULL,
  options_json TEXT NOT NULL DEFAULT '{}');
CREATE TABLE cameras(
  camera_id INTEGER PRIMARY KEY,
  session_id INTEGER NOT NULL REFERENCES sessions(session_id) ON DELETE CASCADE,
  name TEXT NOT NULL,
  width INTEGER NOT NULL CHECK(width > 0),
  height INTEGER NOT NULL CHECK(height > 0),
  backend TEXT NOT NULL DEFAULT '',
  serial TEXT NOT NULL DEFAULT '',
  UNIQUE(session_id, name));
CREATE TABLE calibrations(
  calibration_id INTEGER PRIMARY KEY,
  session_id INTEGER NOT NULL REFERENCES sessions(session_id) ON DELETE CASCADE,
  version INTEGER NOT NULL,
  method TEXT NOT NULL,
  rms_px REAL,
  created_at TEXT NOT NULL,
  options_json TEXT NOT NULL DEFAULT '{}',
  UNIQUE(session_id, version));
CREATE TABLE camera_parameters(
  calibration_id INTEGER NOT NULL REFERENCES calibrations(calibration_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  model TEXT NOT NULL,
  intrinsics BLOB NOT NULL,
  distortion BLOB NOT NULL,
  cam_from_world BLOB NOT NULL,
  rms_px REAL,
  PRIMARY KEY(calibration_id, camera_id));
CREATE TABLE recordings(
  recording_id INTEGER PRIMARY KEY,
  session_id INTEGER NOT NULL REFERENCES sessions(session_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  kind TEXT NOT NULL CHECK(kind IN ('motion', 'calibration')),
  segment INTEGER NOT NULL DEFAULT 0,
  path TEXT NOT NULL,
  sidecar_path TEXT NOT NULL DEFAULT '',
  codec TEXT NOT NULL DEFAULT '',
  frame_count INTEGER NOT NULL,
  dropped INTEGER NOT NULL DEFAULT 0,
  complete INTEGER NOT NULL DEFAULT 1,
  UNIQUE(camera_id, kind, segment));
CREATE TABLE sequences(
  sequence_id INTEGER PRIMARY KEY,
  session_id INTEGER NOT NULL REFERENCES sessions(session_id) ON DELETE CASCADE,
  name TEXT NOT NULL UNIQUE,
  category TEXT NOT NULL DEFAULT '',
  fps REAL NOT NULL DEFAULT 30.0);
CREATE TABLE frames(
  frame_id INTEGER PRIMARY KEY,
  sequence_id INTEGER NOT NULL REFERENCES sequences(sequence_id) ON DELETE CASCADE,
  frame_index INTEGER NOT NULL,
  timestamp_s REAL,
  needs_review INTEGER NOT NULL DEFAULT 0,
  UNIQUE(sequence_id, frame_index));
CREATE TABLE frame_images(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  recording_id INTEGER REFERENCES recordings(recording_id) ON DELETE SET NULL,
  position INTEGER,
  camera_frame_id INTEGER,
  device_timestamp_ns INTEGER,
  host_timestamp_ns INTEGER,
  PRIMARY KEY(frame_id, camera_id)) WITHOUT ROWID;
CREATE TABLE keypoints2d(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  source INTEGER NOT NULL CHECK(source IN (0, 1)),
  points BLOB NOT NULL,
  PRIMARY KEY(frame_id, camera_id, source)) WITHOUT ROWID;
CREATE TABLE keypoints3d(
  frame_id INTEGER PRIMARY KEY REFERENCES frames(frame_id) ON DELETE CASCADE,
  joints BLOB NOT NULL,
  flags BLOB NOT NULL,
  inliers BLOB NOT NULL,
  method TEXT NOT NULL DEFAULT '');
CREATE TABLE view_scores(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  occlusion REAL NOT NULL,
  agreement_px REAL,
  overlap REAL,
  score REAL NOT NULL,
  rank INTEGER,
  PRIMARY KEY(frame_id, camera_id)) WITHOUT ROWID;
CREATE TABLE models(
  model_id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  kind TEXT NOT NULL,
  path TEXT NOT NULL DEFAULT '',
  data BLOB,
  options_json TEXT NOT NULL DEFAULT '{}',
  metrics_json TEXT NOT NULL DEFAULT '{}',
  created_at TEXT NOT NULL);
CREATE TABLE hand_fits(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  hand INTEGER NOT NULL CHECK(hand IN (0, 1)),
  model_id INTEGER REFERENCES models(model_id) ON DELETE SET NULL,
  betas BLOB NOT NULL,
  global_orient BLOB NOT NULL,
  hand_pose BLOB NOT NULL,
  translation BLOB NOT NULL,
  joints BLOB NOT NULL,
  joint_residuals BLOB NOT NULL,
  residual_mm REAL NOT NULL,
  iterations INTEGER NOT NULL,
  converged INTEGER NOT NULL,
  summary TEXT NOT NULL DEFAULT '',
  PRIMARY KEY(frame_id, hand));
CREATE TABLE annotations(
  annotation_id INTEGER PRIMARY KEY,
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  camera_id INTEGER REFERENCES cameras(camera_id) ON DELETE CASCADE,
  joint INTEGER CHECK(joint IS NULL OR (joint >= 0 AND joint < 42)),
  annotator TEXT NOT NULL,
  created_at TEXT NOT NULL,
  action TEXT NOT NULL,
  before BLOB,
  after BLOB,
  note TEXT NOT NULL DEFAULT '');
CREATE INDEX annotations_frame ON annotations(frame_id);
CREATE TABLE ground_truth_joints(
  frame_id INTEGER PRIMARY KEY REFERENCES frames(frame_id) ON DELETE CASCADE,
  joints BLOB NOT NULL);
CREATE TABLE ground_truth_hands(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  hand INTEGER NOT NULL CHECK(hand IN (0, 1)),
  betas BLOB NOT NULL,
  global_orient BLOB NOT NULL,
  hand_pose BLOB NOT NULL,
  translation BLOB NOT NULL,
  PRIMARY KEY(frame_id, hand));
CREATE TABLE ground_truth_cameras(
  session_id INTEGER NOT NULL REFERENCES sessions(session_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  model TEXT NOT NULL,
  intrinsics BLOB NOT NULL,
  distortion BLOB NOT NULL,
  cam_from_world BLOB NOT NULL,
  PRIMARY KEY(session_id, camera_id));
CREATE TABLE ground_truth_views(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  occlusion BLOB NOT NULL,
  PRIMARY KEY(frame_id, camera_id)) WITHOUT ROWID;
CREATE TABLE generated_motions(
  motion_id INTEGER PRIMARY KEY,
  model_id INTEGER NOT NULL REFERENCES models(model_id) ON DELETE CASCADE,
  task TEXT NOT NULL,
  seed INTEGER NOT NULL,
  num_frames INTEGER NOT NULL,
  joints BLOB NOT NULL,
  condition_json TEXT NOT NULL DEFAULT '{}',
  created_at TEXT NOT NULL);
CREATE TABLE runs(
  run_id INTEGER PRIMARY KEY,
  stage TEXT NOT NULL,
  session_id INTEGER REFERENCES sessions(session_id) ON DELETE SET NULL,
  started_at TEXT NOT NULL,
  options_json TEXT NOT NULL DEFAULT '{}',
  summary_json TEXT NOT NULL DEFAULT '{}');
)SQL";

// v2: the annotator's tables. Applied to a v1 catalogue in the same transaction that sets user_version.
inline constexpr const char* kV2 = R"SQL(
CREATE TABLE frame_claims(
  frame_id INTEGER PRIMARY KEY REFERENCES frames(frame_id) ON DELETE CASCADE,
  annotator TEXT NOT NULL,
  claimed_at TEXT NOT NULL,
  heartbeat_at TEXT NOT NULL,
  expires_at REAL NOT NULL);
CREATE TABLE frame_status(
  frame_id INTEGER PRIMARY KEY REFERENCES frames(frame_id) ON DELETE CASCADE,
  state TEXT NOT NULL CHECK(state IN ('in_progress', 'submitted')),
  annotator TEXT NOT NULL,
  updated_at TEXT NOT NULL,
  submitted_at TEXT,
  detector_cleared INTEGER NOT NULL DEFAULT 0);
CREATE TABLE view_choices(
  frame_id INTEGER NOT NULL REFERENCES frames(frame_id) ON DELETE CASCADE,
  slot INTEGER NOT NULL CHECK(slot >= 1 AND slot <= 6),
  camera_id INTEGER NOT NULL REFERENCES cameras(camera_id) ON DELETE CASCADE,
  annotator TEXT NOT NULL,
  chosen_at TEXT NOT NULL,
  PRIMARY KEY(frame_id, slot)) WITHOUT ROWID;
)SQL";

// v3: a run's state, so that a stage that writes in batches (handrig-import, handrig-triangulate) marks what it
// has committed until it is complete (core/catalog_runs.h). Rows of earlier versions are runs that completed (a
// stage recorded its run at its end). Applied in the same transaction that sets user_version, to v1 and v2 files
// and to new ones alike (after kV1 and kV2).
inline constexpr const char* kV3 = R"SQL(
ALTER TABLE runs ADD COLUMN state TEXT NOT NULL DEFAULT 'complete'
  CHECK(state IN ('in_progress', 'complete', 'failed', 'interrupted'));
ALTER TABLE runs ADD COLUMN progress_json TEXT NOT NULL DEFAULT '{}';
ALTER TABLE runs ADD COLUMN finished_at TEXT;
)SQL";

// Columns a version adds to existing tables: (first version, table, column), checked by open and `check`.
struct AddedColumn {
  int version;
  const char* table;
  const char* column;
};
inline constexpr AddedColumn kAddedColumns[] = {
    {3, "runs", "state"}, {3, "runs", "progress_json"}, {3, "runs", "finished_at"}};

// Tables in schema order (for info and check).
inline constexpr const char* kTables[] = {
    "sessions",       "cameras",     "calibrations", "camera_parameters", "recordings",
    "sequences",      "frames",      "frame_images", "keypoints2d",       "keypoints3d",
    "view_scores",    "models",      "hand_fits",    "annotations",       "ground_truth_joints",
    "ground_truth_hands", "ground_truth_cameras", "ground_truth_views", "generated_motions", "runs",
    "frame_claims",   "frame_status", "view_choices"};

}  // namespace handrig::schema
