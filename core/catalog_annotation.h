// Catalogue queries of the annotator (schema v2): frame claims, annotation status, view-picker choices,
// manual edits written with their log row, and progress counts.
#pragma once

#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/catalog.h"

namespace handrig {

// A manual keypoints2d slot without a point (x, y NaN) and with a number as its confidence is an
// annotator's mark: the detector's point of that joint in that view is not used. The number says why.
inline constexpr float kMarkOccluded = 0.0f;          // the joint is occluded in this view
inline constexpr float kMarkDetectorCleared = -1.0f;  // Clear Auto: the frame's detector points are not used

// The method of the keypoints3d rows an annotator stores (Save, Submit).
inline constexpr char kAnnotatedMethod[] = "annotated";

// Seconds since the Unix epoch on this machine's clock.
double UnixNow();
// The clock claims expire on: the server's on PostgreSQL (annotators' PCs may disagree by minutes), this
// machine's for an SQLite file. kCatalogClock as a `now_s` below means "read it at the write".
double CatalogClock(const Catalog& catalog);
inline constexpr double kCatalogClock = -1;

// Who holds a frame. A claim lives until expires_at_s unless renewed (a heartbeat) or released.
struct FrameClaim {
  frame_id_t frame;
  std::string annotator;
  std::string claimed_at;    // ISO 8601 UTC
  std::string heartbeat_at;  // ISO 8601 UTC, last renewal
  double expires_at_s = 0;   // CatalogClock() clock
  // `annotator` submitted the frame: it stays theirs and nobody else may claim it (no claim row; the times are
  // empty, submitted_at in claimed_at).
  bool submitted = false;
};

// Claims `frame` for `annotator` for ttl_s seconds (renews the caller's own claim). Returns the claim that
// holds afterwards: the caller's when granted, another annotator's live claim otherwise, or (`submitted`) the
// annotator who submitted the frame when that is someone else: a submitted frame stays its submitter's.
FrameClaim ClaimFrame(Catalog& catalog, frame_id_t frame, const std::string& annotator, double ttl_s,
                      double now_s = kCatalogClock);
// Drops `annotator`'s claim on `frame` (another's claim stays).
void ReleaseClaim(Catalog& catalog, frame_id_t frame, const std::string& annotator);
// Claims of a sequence's frames that have not expired at now_s.
std::vector<FrameClaim> LiveClaimsOfSequence(const Catalog& catalog, sequence_id_t sequence, double now_s = kCatalogClock);

enum class AnnotationState { kNone, kInProgress, kSubmitted };
const char* ToString(AnnotationState state);

struct FrameStatus {
  frame_id_t frame;
  AnnotationState state = AnnotationState::kNone;
  std::string annotator;  // who last changed it
  std::string updated_at;
  std::string submitted_at;       // empty unless submitted
  bool detector_cleared = false;  // Clear Auto: the detector's points of this frame are not used
};

// Sets a frame's status (kNone deletes the row); updated_at (and submitted_at) are set when empty.
void PutFrameStatus(Catalog& catalog, const FrameStatus& status);
std::optional<FrameStatus> FrameStatusOf(const Catalog& catalog, frame_id_t frame);
std::vector<FrameStatus> FrameStatusesOfSequence(const Catalog& catalog, sequence_id_t sequence);

// A frame whose 3D joints the annotators made: submitted, or in progress with joints saved (its keypoints3d row
// of method kAnnotatedMethod). handrig-triangulate leaves such frames as they are.
struct AnnotatedFrame {
  frame_id_t frame;
  AnnotationState state = AnnotationState::kNone;
};
// The annotated frames among `frames` (frames of one sequence), in the order of `frames`.
std::vector<AnnotatedFrame> AnnotatedFramesOf(const Catalog& catalog, std::span<const FrameInfo> frames);

// Why the catalogue refuses an annotator a write of a frame's result (Save, Submit); kNone: it does not.
struct FrameRefusal {
  enum Reason { kNone, kClaimedByOther, kSubmittedByOther, kNotClaimed };
  Reason reason = kNone;
  std::string holder;  // the other annotator (kClaimedByOther, kSubmittedByOther)
  explicit operator bool() const { return reason != kNone; }
  // "frame 12 is in progress by alice", "frame 12 was submitted by alice and stays theirs", "frame 12 is not
  // claimed by bob (...)".
  std::string Describe(int64_t frame_index, const std::string& annotator) const;
};

// Whether `annotator` may store `frame`'s result now: nobody else submitted it and they hold its claim (their
// claim row; one past its expiry still counts while nobody took it over: nobody else can have written since).
FrameRefusal WriteRefusal(const Catalog& catalog, frame_id_t frame, const std::string& annotator,
                          double now_s = kCatalogClock);

// An annotator's Save (status.state kInProgress) or Submit (kSubmitted) of status.frame, by status.annotator, in
// one transaction, decided here so that a write that waited (a busy catalogue) is judged when it is made:
// refused as WriteRefusal says, nothing written; granted, `write` runs (the joints, needs_review, the log row)
// and the status is put.
FrameRefusal StoreFrame(Catalog& catalog, const FrameStatus& status, const std::function<void()>& write,
                        double now_s = kCatalogClock);

// The view picker: camera shown in slot 1..6 of a frame instead of the ranked one.
struct ViewChoice {
  frame_id_t frame;
  int slot = 1;
  camera_id_t camera;
  std::string annotator;
  std::string chosen_at;  // set when empty
};
void PutViewChoice(Catalog& catalog, const ViewChoice& choice);
std::vector<ViewChoice> ViewChoicesOfFrame(const Catalog& catalog, frame_id_t frame);

// One annotator edit in one transaction: the frame × camera manual row (source must be kManual; a row with
// no point and no mark, every value NaN, is deleted) and its annotations log row.
void PutManualEdit(Catalog& catalog, const Keypoints2dRow& manual, const AnnotationRow& log);

// Runs `body` in one write transaction, waiting at most wait_ms for another process's write lock. Returns
// false (nothing written) when the lock stayed taken; other errors propagate.
bool TryWrite(Catalog& catalog, int wait_ms, const std::function<void()>& body);

struct AnnotationProgress {
  int64_t frames = 0;
  int64_t to_review = 0;  // frames flagged needs_review or already annotated (submit clears the flag)
  int64_t needs_review = 0;
  int64_t in_progress = 0;
  int64_t submitted = 0;
};
AnnotationProgress ProgressOfSequence(const Catalog& catalog, sequence_id_t sequence);
AnnotationProgress ProgressOfSession(const Catalog& catalog, session_id_t session);

}  // namespace handrig
