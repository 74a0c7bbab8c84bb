#include "core/catalog_triangulation.h"

#include <filesystem>
#include <string>

#include "core/catalog_internal.h"

namespace handrig {

bool ConsecutiveFrameIds(std::span<const FrameInfo> frames) {
  for (size_t i = 1; i < frames.size(); ++i)
    if (frames[i].id.value != frames[i - 1].id.value + 1) return false;
  return true;
}

std::unique_ptr<Catalog> OpenConcurrentReader(const Catalog& catalog) {
  // PostgreSQL serves every connection's reads beside the writer anyway; the file's reader is SQLite's.
  if (catalog.postgres() || catalog.InTransaction()) return nullptr;
  const std::string path = catalog.path().string();
  if (path.empty() || path == ":memory:" || path.rfind("file:", 0) == 0) return nullptr;
  std::error_code ec;
  if (!std::filesystem::is_regular_file(catalog.path(), ec)) return nullptr;
  // Only a catalogue in WAL mode lets a reader run beside the writer.
  sqlite3_stmt* st = nullptr;
  bool wal = false;
  if (sqlite3_prepare_v2(catalog.handle(), "PRAGMA journal_mode", -1, &st, nullptr) == SQLITE_OK &&
      sqlite3_step(st) == SQLITE_ROW)
    wal = std::string(reinterpret_cast<const char*>(sqlite3_column_text(st, 0))) == "wal";
  sqlite3_finalize(st);
  if (!wal) return nullptr;
  auto reader = std::make_unique<Catalog>(catalog.path(), OpenMode::kReadOnly);
  // Pages straight from the mapped file: no copy into the page cache of the connection (the 2D rows are the
  // bulk of a catalogue and are read once).
  sqlite3_exec(reader->handle(), "PRAGMA mmap_size=1099511627776", nullptr, nullptr, nullptr);
  return reader;
}

void ReadKeypoints2dOfFrames(const Catalog& catalog, std::span<const FrameInfo> frames,
                             std::vector<Keypoints2dRow>* out) {
  out->clear();
  if (frames.empty()) return;
  auto read = [&](Statement& st) {
    while (st.Step()) {
      Keypoints2dRow& r = out->emplace_back();
      r.frame = frame_id_t(st.Int(0));
      r.camera = camera_id_t(st.Int(1));
      r.source = static_cast<KeypointSource>(st.Int(2));
      st.BlobInto(3, r.points, "keypoints2d.points");
    }
  };
  if (ConsecutiveFrameIds(frames)) {
    // Every id of the range is one of these frames: keypoints2d's own key order is the wanted order.
    Statement st(catalog,
                 "SELECT frame_id, camera_id, source, points FROM keypoints2d WHERE frame_id BETWEEN ?1 AND ?2 "
                 "ORDER BY frame_id, camera_id, source");
    st.Bind(1, frames.front().id).Bind(2, frames.back().id);
    read(st);
    return;
  }
  Statement st(catalog,
               "SELECT k.frame_id, k.camera_id, k.source, k.points FROM frames f JOIN keypoints2d k "
               "ON k.frame_id = f.frame_id WHERE f.sequence_id = ?1 AND f.frame_index BETWEEN ?2 AND ?3 "
               "ORDER BY f.frame_index, k.camera_id, k.source");
  st.Bind(1, frames.front().sequence).Bind(2, frames.front().index).Bind(3, frames.back().index);
  read(st);
}

namespace {

constexpr int kScoresPerInsert = 64;  // rows per multi-row INSERT: 448 parameters

// "INSERT ... VALUES (?, ..., ?), ..." for `rows` rows; built once, the statement cache keys on the pointer.
const char* ScoreInsertSql() {
  static const std::string sql = [] {
    std::string s =
        "INSERT OR REPLACE INTO view_scores(frame_id, camera_id, occlusion, agreement_px, overlap, score, rank) VALUES";
    for (int i = 0; i < kScoresPerInsert; ++i) s += i ? ",(?,?,?,?,?,?,?)" : "(?,?,?,?,?,?,?)";
    return s;
  }();
  return sql.c_str();
}

void BindScore(Statement& st, int first, const ViewScore& s) {
  st.Bind(first, s.frame).Bind(first + 1, s.camera).Bind(first + 2, s.occlusion).Bind(first + 3, s.agreement_px);
  st.Bind(first + 4, s.overlap).Bind(first + 5, s.score).Bind(first + 6, s.rank);
}

}  // namespace

void ReplaceViewScores(Catalog& catalog, std::span<const FrameInfo> frames, std::span<const ViewScore> scores) {
  auto tx = catalog.Begin();
  if (ConsecutiveFrameIds(frames) && !frames.empty()) {
    Statement st(catalog, "DELETE FROM view_scores WHERE frame_id BETWEEN ?1 AND ?2");
    st.Bind(1, frames.front().id).Bind(2, frames.back().id).Run();
  } else {
    Statement st(catalog, "DELETE FROM view_scores WHERE frame_id = ?1");
    for (const FrameInfo& f : frames) st.Bind(1, f.id).Run();
  }
  if (catalog.postgres()) {
    PgCopyRows copy;
    for (const ViewScore& v : scores) {
      copy.Row(7).Int(v.frame.value).Int(v.camera.value).Real(v.occlusion).OptReal(v.agreement_px).OptReal(v.overlap);
      copy.Real(v.score).OptInt(v.rank ? std::optional<int64_t>(*v.rank) : std::nullopt);
    }
    UpsertByCopy(*catalog.pg(), "view_scores", copy);
    tx.Commit();
    return;
  }
  size_t i = 0;
  if (scores.size() >= kScoresPerInsert) {
    Statement st(catalog, ScoreInsertSql());
    for (; i + kScoresPerInsert <= scores.size(); i += kScoresPerInsert) {
      for (int k = 0; k < kScoresPerInsert; ++k) BindScore(st, 1 + 7 * k, scores[i + k]);
      st.Run();
    }
  }
  if (i < scores.size()) {
    Statement st(
        catalog,
        "INSERT OR REPLACE INTO view_scores(frame_id, camera_id, occlusion, agreement_px, overlap, score, rank) "
        "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7)");
    for (; i < scores.size(); ++i) {
      BindScore(st, 1, scores[i]);
      st.Run();
    }
  }
  tx.Commit();
}

}  // namespace handrig
