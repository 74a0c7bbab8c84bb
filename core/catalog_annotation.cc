#include "core/catalog_annotation.h"

#include <libpq-fe.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <unordered_map>

#include "core/catalog_internal.h"
#include "core/safe_text.h"

namespace handrig {

namespace {


AnnotationState StateFrom(const std::string& s) {
  if (s == "in_progress") return AnnotationState::kInProgress;
  if (s == "submitted") return AnnotationState::kSubmitted;
  return AnnotationState::kNone;
}

FrameClaim ReadClaim(const Statement& st) {
  FrameClaim c;
  c.frame = frame_id_t(st.Int(0));
  c.annotator = st.Text(1);
  c.claimed_at = st.Text(2);
  c.heartbeat_at = st.Text(3);
  c.expires_at_s = st.Real(4);
  return c;
}

FrameStatus ReadStatus(const Statement& st) {
  FrameStatus s;
  s.frame = frame_id_t(st.Int(0));
  s.state = StateFrom(st.Text(1));
  s.annotator = st.Text(2);
  s.updated_at = st.Text(3);
  s.submitted_at = st.Text(4);
  s.detector_cleared = st.Int(5) != 0;
  return s;
}

bool AllNaN(const Keypoints2d& p) {
  for (float v : p)
    if (!std::isnan(v)) return false;
  return true;
}

}  // namespace

double UnixNow() { return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count(); }

double CatalogClock(const Catalog& catalog) {
  if (!catalog.postgres()) return UnixNow();
  PgResult r = catalog.pg()->Query("SELECT extract(epoch FROM clock_timestamp())::float8", "reading the server's clock");
  return std::atof(PQgetvalue(r.get(), 0, 0));
}

const char* ToString(AnnotationState state) {
  switch (state) {
    case AnnotationState::kInProgress:
      return "in_progress";
    case AnnotationState::kSubmitted:
      return "submitted";
    case AnnotationState::kNone:
      break;
  }
  return "none";
}

FrameClaim ClaimFrame(Catalog& catalog, frame_id_t frame, const std::string& annotator, double ttl_s, double now_s) {
  HR_CHECK(ttl_s > 0, "claim ttl {}", ttl_s);
  auto tx = catalog.Begin();
  if (now_s == kCatalogClock) now_s = CatalogClock(catalog);  // under the write lock
  {
    // A submitted frame stays its submitter's: nobody else claims it, so nobody else edits or submits it.
    Statement by(catalog,
                 "SELECT annotator, submitted_at FROM frame_status WHERE frame_id = ?1 AND state = 'submitted'");
    by.Bind(1, frame);
    if (by.Step() && by.Text(0) != annotator) {
      FrameClaim c;
      c.frame = frame;
      c.annotator = by.Text(0);
      c.claimed_at = by.Text(1);
      c.submitted = true;
      by.Reset();
      tx.Commit();
      return c;
    }
  }
  {
    Statement held(catalog,
                   "SELECT frame_id, annotator, claimed_at, heartbeat_at, expires_at FROM frame_claims "
                   "WHERE frame_id = ?1");
    held.Bind(1, frame);
    if (held.Step()) {
      FrameClaim c = ReadClaim(held);
      if (c.annotator != annotator && c.expires_at_s > now_s) {
        held.Reset();
        tx.Commit();
        return c;
      }
    }
  }
  const std::string now = NowUtc();
  // A renewal keeps the original claimed_at; a new or expired claim starts again.
  Statement put(catalog,
                "INSERT INTO frame_claims(frame_id, annotator, claimed_at, heartbeat_at, expires_at) "
                "VALUES(?1, ?2, ?3, ?3, ?4) ON CONFLICT(frame_id) DO UPDATE SET "
                "claimed_at = CASE WHEN frame_claims.annotator = excluded.annotator THEN frame_claims.claimed_at ELSE excluded.claimed_at END, "
                "annotator = excluded.annotator, heartbeat_at = excluded.heartbeat_at, "
                "expires_at = excluded.expires_at");
  put.Bind(1, frame).Bind(2, annotator).Bind(3, now).Bind(4, now_s + ttl_s).Run();
  Statement back(catalog,
                 "SELECT frame_id, annotator, claimed_at, heartbeat_at, expires_at FROM frame_claims "
                 "WHERE frame_id = ?1");
  back.Bind(1, frame);
  HR_CHECK(back.Step(), "claim of frame {} not stored", frame.value);
  FrameClaim c = ReadClaim(back);
  back.Reset();
  tx.Commit();
  return c;
}

std::vector<AnnotatedFrame> AnnotatedFramesOf(const Catalog& catalog, std::span<const FrameInfo> frames) {
  std::vector<AnnotatedFrame> out;
  if (frames.empty()) return out;
  int64_t low = frames.front().id.value, high = low;
  std::unordered_map<int64_t, AnnotationState> state_of;
  for (const FrameInfo& f : frames) {
    low = std::min(low, f.id.value);
    high = std::max(high, f.id.value);
    state_of[f.id.value] = AnnotationState::kNone;
  }
  // frame_status holds the annotated frames only: a range scan of its key, the frames of other sequences in the
  // range dropped here.
  Statement st(catalog,
               "SELECT s.frame_id, s.state, k.method FROM frame_status s LEFT JOIN keypoints3d k "
               "ON k.frame_id = s.frame_id WHERE s.frame_id BETWEEN ?1 AND ?2");
  st.Bind(1, low).Bind(2, high);
  while (st.Step()) {
    const auto it = state_of.find(st.Int(0));
    if (it == state_of.end()) continue;
    const AnnotationState state = StateFrom(st.Text(1));
    const bool saved = !st.IsNull(2) && st.Text(2) == kAnnotatedMethod;
    if (state == AnnotationState::kSubmitted || (state == AnnotationState::kInProgress && saved)) it->second = state;
  }
  for (const FrameInfo& f : frames)
    if (const AnnotationState s = state_of[f.id.value]; s != AnnotationState::kNone) out.push_back({f.id, s});
  return out;
}

std::string FrameRefusal::Describe(int64_t frame_index, const std::string& annotator) const {
  switch (reason) {
    case kClaimedByOther:
      return fmt::format("frame {} is in progress by {}", frame_index, SafeText(holder));
    case kSubmittedByOther:
      return fmt::format("frame {} was submitted by {} and stays theirs", frame_index, SafeText(holder));
    case kNotClaimed:
      return fmt::format("frame {} is not claimed by {} (the claim was released or taken over since)", frame_index,
                         SafeText(annotator));
    case kNone:
      break;
  }
  return {};
}

FrameRefusal WriteRefusal(const Catalog& catalog, frame_id_t frame, const std::string& annotator, double now_s) {
  if (now_s == kCatalogClock) now_s = CatalogClock(catalog);
  {
    Statement by(catalog, "SELECT annotator FROM frame_status WHERE frame_id = ?1 AND state = 'submitted'");
    by.Bind(1, frame);
    if (by.Step() && by.Text(0) != annotator) return {FrameRefusal::kSubmittedByOther, by.Text(0)};
  }
  Statement held(catalog, "SELECT annotator, expires_at FROM frame_claims WHERE frame_id = ?1");
  held.Bind(1, frame);
  if (!held.Step()) return {FrameRefusal::kNotClaimed, ""};
  if (held.Text(0) == annotator) return {};
  if (held.Real(1) > now_s) return {FrameRefusal::kClaimedByOther, held.Text(0)};
  return {FrameRefusal::kNotClaimed, ""};
}

FrameRefusal StoreFrame(Catalog& catalog, const FrameStatus& status, const std::function<void()>& write, double now_s) {
  HR_CHECK(status.state != AnnotationState::kNone, "a stored frame has a state");
  auto tx = catalog.Begin();
  const FrameRefusal refused = WriteRefusal(catalog, status.frame, status.annotator, now_s);
  if (refused) {
    tx.Commit();  // nothing was written
    return refused;
  }
  write();
  PutFrameStatus(catalog, status);
  tx.Commit();
  return {};
}

void ReleaseClaim(Catalog& catalog, frame_id_t frame, const std::string& annotator) {
  Statement st(catalog, "DELETE FROM frame_claims WHERE frame_id = ?1 AND annotator = ?2");
  st.Bind(1, frame).Bind(2, annotator).Run();
}

std::vector<FrameClaim> LiveClaimsOfSequence(const Catalog& catalog, sequence_id_t sequence, double now_s) {
  if (now_s == kCatalogClock) now_s = CatalogClock(catalog);
  Statement st(catalog,
               "SELECT c.frame_id, c.annotator, c.claimed_at, c.heartbeat_at, c.expires_at FROM frame_claims c "
               "JOIN frames f ON f.frame_id = c.frame_id WHERE f.sequence_id = ?1 AND c.expires_at > ?2 "
               "ORDER BY f.frame_index");
  st.Bind(1, sequence).Bind(2, now_s);
  std::vector<FrameClaim> out;
  while (st.Step()) out.push_back(ReadClaim(st));
  return out;
}

void PutFrameStatus(Catalog& catalog, const FrameStatus& s) {
  if (s.state == AnnotationState::kNone) {
    Statement st(catalog, "DELETE FROM frame_status WHERE frame_id = ?1");
    st.Bind(1, s.frame).Run();
    return;
  }
  const std::string now = NowUtc();
  std::optional<std::string> submitted;
  if (s.state == AnnotationState::kSubmitted) submitted = s.submitted_at.empty() ? now : s.submitted_at;
  Statement st(catalog,
               "INSERT OR REPLACE INTO frame_status(frame_id, state, annotator, updated_at, submitted_at, "
               "detector_cleared) VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
  st.Bind(1, s.frame)
      .Bind(2, ToString(s.state))
      .Bind(3, s.annotator)
      .Bind(4, s.updated_at.empty() ? now : s.updated_at)
      .Bind(5, submitted)
      .Bind(6, s.detector_cleared ? 1 : 0)
      .Run();
}

std::optional<FrameStatus> FrameStatusOf(const Catalog& catalog, frame_id_t frame) {
  Statement st(catalog,
               "SELECT frame_id, state, annotator, updated_at, submitted_at, detector_cleared FROM frame_status "
               "WHERE frame_id = ?1");
  st.Bind(1, frame);
  if (!st.Step()) return std::nullopt;
  return ReadStatus(st);
}

std::vector<FrameStatus> FrameStatusesOfSequence(const Catalog& catalog, sequence_id_t sequence) {
  Statement st(catalog,
               "SELECT s.frame_id, s.state, s.annotator, s.updated_at, s.submitted_at, s.detector_cleared "
               "FROM frame_status s JOIN frames f ON f.frame_id = s.frame_id WHERE f.sequence_id = ?1 "
               "ORDER BY f.frame_index");
  st.Bind(1, sequence);
  std::vector<FrameStatus> out;
  while (st.Step()) out.push_back(ReadStatus(st));
  return out;
}

void PutViewChoice(Catalog& catalog, const ViewChoice& c) {
  if (c.slot < 1 || c.slot > 6) ThrowInput("view choice of frame {}: slot {} is not 1..6", c.frame.value, c.slot);
  Statement st(catalog,
               "INSERT OR REPLACE INTO view_choices(frame_id, slot, camera_id, annotator, chosen_at) "
               "VALUES(?1, ?2, ?3, ?4, ?5)");
  st.Bind(1, c.frame).Bind(2, c.slot).Bind(3, c.camera).Bind(4, c.annotator);
  st.Bind(5, c.chosen_at.empty() ? NowUtc() : c.chosen_at).Run();
}

std::vector<ViewChoice> ViewChoicesOfFrame(const Catalog& catalog, frame_id_t frame) {
  Statement st(catalog,
               "SELECT frame_id, slot, camera_id, annotator, chosen_at FROM view_choices WHERE frame_id = ?1 "
               "ORDER BY slot");
  st.Bind(1, frame);
  std::vector<ViewChoice> out;
  while (st.Step())
    out.push_back({frame_id_t(st.Int(0)), static_cast<int>(st.Int(1)), camera_id_t(st.Int(2)), st.Text(3), st.Text(4)});
  return out;
}

void PutManualEdit(Catalog& catalog, const Keypoints2dRow& manual, const AnnotationRow& log) {
  HR_CHECK(manual.source == KeypointSource::kManual, "a manual edit must be a source 1 row");
  HR_CHECK(log.frame == manual.frame, "annotation of frame {} logged on frame {}", manual.frame.value, log.frame.value);
  auto tx = catalog.Begin();
  if (AllNaN(manual.points)) {
    Statement st(catalog, "DELETE FROM keypoints2d WHERE frame_id = ?1 AND camera_id = ?2 AND source = 1");
    st.Bind(1, manual.frame).Bind(2, manual.camera).Run();
  } else {
    catalog.PutKeypoints2d(std::span<const Keypoints2dRow>(&manual, 1));
  }
  catalog.AddAnnotation(log);
  tx.Commit();
}

bool TryWrite(Catalog& catalog, int wait_ms, const std::function<void()>& body) {
  HR_CHECK(wait_ms >= 0, "wait {}", wait_ms);
  std::optional<Catalog::Transaction> tx = catalog.TryBegin(wait_ms);
  if (!tx) return false;
  body();
  tx->Commit();
  return true;
}

namespace {
AnnotationProgress ReadProgress(Statement& st) {
  AnnotationProgress p;
  if (st.Step()) {
    p.frames = st.Int(0);
    p.needs_review = st.Int(1);
    p.in_progress = st.Int(2);
    p.submitted = st.Int(3);
    p.to_review = st.Int(4);
  }
  return p;
}
}  // namespace

AnnotationProgress ProgressOfSequence(const Catalog& catalog, sequence_id_t sequence) {
  Statement st(catalog,
               "SELECT count(*), coalesce(sum(CASE WHEN f.needs_review != 0 THEN 1 ELSE 0 END), 0), coalesce(sum(CASE WHEN s.state = 'in_progress' THEN 1 ELSE 0 END), 0), "
               "coalesce(sum(CASE WHEN s.state = 'submitted' THEN 1 ELSE 0 END), 0), "
               "coalesce(sum(CASE WHEN f.needs_review != 0 OR s.state IS NOT NULL THEN 1 ELSE 0 END), 0) "
               "FROM frames f LEFT JOIN frame_status s ON s.frame_id = f.frame_id WHERE f.sequence_id = ?1");
  st.Bind(1, sequence);
  return ReadProgress(st);
}

AnnotationProgress ProgressOfSession(const Catalog& catalog, session_id_t session) {
  Statement st(catalog,
               "SELECT count(*), coalesce(sum(CASE WHEN f.needs_review != 0 THEN 1 ELSE 0 END), 0), coalesce(sum(CASE WHEN s.state = 'in_progress' THEN 1 ELSE 0 END), 0), "
               "coalesce(sum(CASE WHEN s.state = 'submitted' THEN 1 ELSE 0 END), 0), "
               "coalesce(sum(CASE WHEN f.needs_review != 0 OR s.state IS NOT NULL THEN 1 ELSE 0 END), 0) "
               "FROM frames f JOIN sequences q ON q.sequence_id = f.sequence_id "
               "LEFT JOIN frame_status s ON s.frame_id = f.frame_id WHERE q.session_id = ?1");
  st.Bind(1, session);
  return ReadProgress(st);
}

}  // namespace handrig
