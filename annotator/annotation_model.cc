#include "annotator/annotation_model.h"

#include <unistd.h>

#include <QUndoCommand>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <tuple>

#include "capture/frame_images.h"
#include "core/catalog_runs.h"
#include "core/catalog_tool.h"
#include "core/error.h"
#include "core/machine.h"
#include "core/paths.h"
#include "core/safe_text.h"
#include "triangulation/triangulate_stage.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// Marks without a point (core/catalog_annotation.h): occluded in the view, or the detector cleared.
bool IsMark(const Keypoints2d& p, int j) {
  return std::isnan(p[j * 3]) && std::isnan(p[j * 3 + 1]) && !std::isnan(p[j * 3 + 2]);
}
bool IsCleared(const Keypoints2d& p, int j) { return IsMark(p, j) && p[j * 3 + 2] == kMarkDetectorCleared; }
bool IsOccluded(const Keypoints2d& p, int j) { return IsMark(p, j) && !IsCleared(p, j); }
bool IsPlaced(const Keypoints2d& p, int j) { return std::isfinite(p[j * 3]) && std::isfinite(p[j * 3 + 1]); }
std::array<float, 3> Slot(const Keypoints2d& p, int j) { return {p[j * 3], p[j * 3 + 1], p[j * 3 + 2]}; }
bool SameSlot(const std::array<float, 3>& a, const std::array<float, 3>& b) {
  for (int k = 0; k < 3; ++k)
    if (!(a[k] == b[k] || (std::isnan(a[k]) && std::isnan(b[k])))) return false;
  return true;
}
constexpr std::array<float, 3> kEmpty = {kNaN, kNaN, kNaN};
constexpr std::array<float, 3> kOccludedMark = {kNaN, kNaN, kMarkOccluded};
constexpr std::array<float, 3> kClearedMark = {kNaN, kNaN, kMarkDetectorCleared};

std::optional<std::array<float, 3>> LogValue(const std::array<float, 3>& v) {
  if (std::isnan(v[0]) && std::isnan(v[1]) && std::isnan(v[2])) return std::nullopt;
  return v;
}

Eigen::Vector3d JointOf(const Keypoints3dRow& row, int j) {
  return {row.joints[j * 5], row.joints[j * 5 + 1], row.joints[j * 5 + 2]};
}
bool HasJoint(const Keypoints3dRow& row, int j) { return std::isfinite(row.joints[j * 5]); }

std::string JointLabel(int j) {
  return std::string(HandName(static_cast<Hand>(j / kJointsPerHand))) + " " +
         std::string(JointShortName(static_cast<Joint>(j % kJointsPerHand)));
}

}  // namespace

// An undoable edit of one frame: Undo and Redo check that frame's claim before they apply it.
class FrameCommand : public QUndoCommand {
 public:
  explicit FrameCommand(frame_id_t frame) : frame_(frame) {}
  frame_id_t frame() const { return frame_; }

 protected:
  frame_id_t frame_;
};

namespace {

// One undoable point edit (or a group of them, as one step).
class PointsCommand : public FrameCommand {
 public:
  PointsCommand(AnnotationModel* model, frame_id_t frame, std::vector<AnnotationModel::PointChange> changes,
                std::optional<std::array<bool, 2>> cleared, std::string action)
      : FrameCommand(frame),
        model_(model),
        changes_(std::move(changes)),
        cleared_(cleared),
        action_(std::move(action)) {
    setText(QString::fromStdString(action_));
  }
  void redo() override {
    model_->ApplyChanges(frame_, changes_, true, cleared_ ? std::optional<bool>((*cleared_)[1]) : std::nullopt,
                         action_);
  }
  void undo() override {
    model_->ApplyChanges(frame_, changes_, false, cleared_ ? std::optional<bool>((*cleared_)[0]) : std::nullopt,
                         "undo " + action_);
  }

 private:
  AnnotationModel* model_;
  std::vector<AnnotationModel::PointChange> changes_;
  std::optional<std::array<bool, 2>> cleared_;  // detector_cleared before, after
  std::string action_;
};

class ViewChoiceCommand : public FrameCommand {
 public:
  ViewChoiceCommand(AnnotationModel* model, frame_id_t frame, int slot, int before, int after)
      : FrameCommand(frame), model_(model), slot_(slot), before_(before), after_(after) {
    setText(QString("view %1").arg(slot + 1));
  }
  void redo() override { model_->ApplyViewChoice(frame_, slot_, after_); }
  void undo() override { model_->ApplyViewChoice(frame_, slot_, before_); }

 private:
  AnnotationModel* model_;
  int slot_, before_, after_;
};

}  // namespace

void AnnotationModelOptions::Check() const {
  if (session.empty()) ThrowInput("--session: required");
  CheckName(session, "--session");
  if (!sequence.empty()) CheckName(sequence, "--sequence");
  if (annotator.empty())
    ThrowInput(
        "--annotator: required (defaults to $USER, else the login name of this user, uid {}, which the "
        "password database does not know)",
        geteuid());
  CheckTextName(annotator, "--annotator");
  if (!(claim_ttl_s > 0)) ThrowInput("claim_ttl_s {}: must be > 0", claim_ttl_s);
  if (!(heartbeat_s > 0 && heartbeat_s < claim_ttl_s))
    ThrowInput("heartbeat_s {}: must be > 0 and below claim_ttl_s ({})", heartbeat_s, claim_ttl_s);
  if (save_wait_ms < 0) ThrowInput("save_wait_ms {}: must be >= 0", save_wait_ms);
  if (retry_ms < 1) ThrowInput("retry_ms {}: must be >= 1", retry_ms);
  if (watch_ms < 10) ThrowInput("watch_ms {}: must be >= 10", watch_ms);
  if (!(check_bone_rel > 0)) ThrowInput("check_bone_rel {}: must be > 0", check_bone_rel);
  if (!(check_bone_mm >= 0)) ThrowInput("check_bone_mm {}: must be >= 0", check_bone_mm);
  if (!(check_error_px >= 0)) ThrowInput("check_error_px {}: must be >= 0", check_error_px);
  if (!(place_margin >= 0)) ThrowInput("place_margin {}: must be >= 0", place_margin);
  if (image_cache_bytes < 0) ThrowInput("image_cache_bytes {}: must be >= 0", image_cache_bytes);
  CheckThreads(prefetch_threads, "prefetch_threads");
}

PointState ViewPoints::State(int joint, double min_confidence) const {
  if (IsPlaced(manual, joint)) return PointState::kManual;
  if (IsOccluded(manual, joint)) return PointState::kOccluded;
  if (IsCleared(manual, joint)) return PointState::kCleared;
  if (has_detector && IsPlaced(detector, joint))
    return detector[joint * 3 + 2] >= min_confidence ? PointState::kDetected : PointState::kDetectedLow;
  return PointState::kMissing;
}

std::optional<std::array<float, 2>> ViewPoints::Point(int joint, double min_confidence) const {
  const PointState s = State(joint, min_confidence);
  if (s == PointState::kManual) return std::array<float, 2>{manual[joint * 3], manual[joint * 3 + 1]};
  if (s == PointState::kDetected) return std::array<float, 2>{detector[joint * 3], detector[joint * 3 + 1]};
  return std::nullopt;
}

AnnotationModel::AnnotationModel(Catalog* catalog, const AnnotationModelOptions& options, QObject* parent)
    : QObject(parent), catalog_(catalog), options_(options) {
  HR_CHECK(catalog_ != nullptr, "no catalogue");
  options_.Check();
  if (catalog_->read_only()) ThrowInput("{}: the annotator needs a writable catalogue", catalog_->path().string());
  const auto session = catalog_->FindSession(options_.session);
  if (!session) ThrowInput("{}: no session named '{}'", catalog_->path().string(), options_.session);
  session_ = *session;
  std::optional<SequenceInfo> seq;
  if (options_.sequence.empty()) {
    const auto seqs = catalog_->Sequences(session_.id);
    if (seqs.empty()) ThrowInput("{}: session '{}' has no sequence", catalog_->path().string(), session_.name);
    seq = seqs.front();
  } else {
    seq = catalog_->FindSequence(options_.sequence);
    if (!seq || seq->session != session_.id)
      ThrowInput("{}: session '{}' has no sequence named '{}'", catalog_->path().string(), session_.name,
                 options_.sequence);
  }
  sequence_ = *seq;
  // The sequence's rows of an import or triangulation that did not complete: shown, with a warning naming them
  // (core/catalog_runs.h); a complete run over the sequence ends the warning.
  unfinished_runs_ = WarnUnfinishedRuns(*catalog_, std::span(&sequence_, 1), "handrig-annotate", {"import", "triangulate"});
  cameras_ = catalog_->Cameras(session_.id);
  if (cameras_.empty()) ThrowInput("{}: session '{}' has no cameras", catalog_->path().string(), session_.name);
  rig_ = LoadPartialRig(*catalog_, session_.id);
  tri_cameras_ = MakeTriangulationCameras(rig_.rig);
  triangulation_.robust.threshold_px = AutoThresholdPx(rig_.rig);
  frames_ = catalog_->Frames(sequence_.id);
  if (frames_.empty()) ThrowInput("{}: sequence '{}' has no frames", catalog_->path().string(), sequence_.name);
  recordings_ = catalog_->Recordings(session_.id);
  if (options_.images) {
    FrameImageStoreOptions io;
    io.cache_bytes = options_.image_cache_bytes;
    io.prefetch_threads = options_.prefetch_threads;
    images_ = std::make_unique<FrameImageStore>(fs::path(session_.root_dir), recordings_, cameras_, io);
  }

  // The fitted hand's bone lengths: the median over the sequence's fits, per hand.
  for (auto& hand : fitted_bone_m_) hand.fill(std::numeric_limits<double>::quiet_NaN());
  const auto fits = catalog_->HandFitsOfSequence(sequence_.id);
  for (int h = 0; h < 2; ++h) {
    for (const Bone& b : Bones()) {
      std::vector<double> lengths;
      for (const auto& fit : fits) {
        if (static_cast<int>(fit.hand) != h) continue;
        const Eigen::Vector3d p(fit.joints[b.parent * 3], fit.joints[b.parent * 3 + 1], fit.joints[b.parent * 3 + 2]);
        const Eigen::Vector3d c(fit.joints[b.child * 3], fit.joints[b.child * 3 + 1], fit.joints[b.child * 3 + 2]);
        const double l = (p - c).norm();
        if (std::isfinite(l)) lengths.push_back(l);
      }
      if (lengths.empty()) continue;
      std::nth_element(lengths.begin(), lengths.begin() + lengths.size() / 2, lengths.end());
      fitted_bone_m_[h][b.child] = lengths[lengths.size() / 2];
    }
  }

  retry_timer_.setInterval(options_.retry_ms);
  connect(&retry_timer_, &QTimer::timeout, this, &AnnotationModel::RetryPending);
  heartbeat_timer_.setInterval(static_cast<int>(options_.heartbeat_s * 1000));
  connect(&heartbeat_timer_, &QTimer::timeout, this, [this] {
    ClaimCurrent();
    Q_EMIT framesChanged();
  });
  heartbeat_timer_.start();
  watch_timer_.setInterval(options_.watch_ms);
  connect(&watch_timer_, &QTimer::timeout, this, [this] {
    try {
      if (catalog_->ChangedElsewhere()) Q_EMIT framesChanged();
    } catch (const std::exception& e) {
      Say(std::string("cannot watch the catalogue: ") + e.what());
    }
  });
  catalog_->ChangedElsewhere();  // starts watching
  watch_timer_.start();
}

AnnotationModel::~AnnotationModel() {
  // Nothing pending may be lost: wait as long as the catalogue's own busy timeout for each write.
  while (!pending_.empty()) {
    try {
      if (!TryWrite(*catalog_, 15000, [&] { pending_.front()(*catalog_); })) break;
      pending_.pop_front();
    } catch (const std::exception&) {
      break;
    }
  }
  if (current_ >= 0) {
    try {
      ReleaseClaim(*catalog_, state_.info.id, options_.annotator);
    } catch (const std::exception&) {
      // The claim expires on its own.
    }
  }
}

int AnnotationModel::IndexOfFrame(frame_id_t frame) const {
  for (size_t i = 0; i < frames_.size(); ++i)
    if (frames_[i].id == frame) return static_cast<int>(i);
  return -1;
}

void AnnotationModel::Say(const std::string& text) {
  message_ = text;
  Q_EMIT message(QString::fromStdString(text));
}

void AnnotationModel::GoToFrame(int index) {
  HR_CHECK(index >= 0 && index < static_cast<int>(frames_.size()), "frame {} of {}", index, frames_.size());
  if (index == current_) return;
  std::optional<frame_id_t> release;
  if (current_ >= 0 && state_.Editable(options_.annotator)) release = state_.info.id;
  current_ = index;
  LoadFrame(index);
  ClaimCurrent(release);
  if (images_) {
    // This frame's six views at once (decoded beside the window's own Get, which waits for one in flight);
    // the neighbours' a moment later, so that their decoding does not compete with drawing this frame.
    images_->Prefetch(ViewsOfSlots(index));
    QTimer::singleShot(40, this, [this, index] {
      if (current_ != index || !images_) return;
      std::vector<FrameImage> ahead;
      for (int d : {1, -1, 2}) {
        const int n = index + d;
        if (n < 0 || n >= static_cast<int>(frames_.size())) continue;
        for (const FrameImage& fi : ViewsOfSlots(n)) ahead.push_back(fi);
      }
      images_->Prefetch(std::move(ahead));
    });
  }
  Q_EMIT frameChanged();
  Q_EMIT framesChanged();
}

namespace {
// Slots of a frame: the ranking's views 1..6 (filled up by score, then camera order), then the picker's.
std::pair<std::array<int, kAnnotatorViews>, std::array<int, kAnnotatorViews>> SlotsOf(
    const Catalog& catalog, frame_id_t frame, const std::map<int64_t, int>& index_of, int num_cameras,
    std::vector<double>* scores) {
  std::array<int, kAnnotatorViews> ranked;
  ranked.fill(-1);
  std::vector<std::pair<double, int>> rest;
  std::vector<bool> used(num_cameras, false);
  if (scores) scores->assign(num_cameras, std::numeric_limits<double>::quiet_NaN());
  for (const ViewScore& s : catalog.ViewScoresOfFrame(frame)) {
    const auto it = index_of.find(s.camera.value);
    if (it == index_of.end()) continue;
    if (scores) (*scores)[it->second] = s.score;
    if (s.rank && *s.rank >= 1 && *s.rank <= kAnnotatorViews && ranked[*s.rank - 1] < 0) {
      ranked[*s.rank - 1] = it->second;
      used[it->second] = true;
    } else {
      rest.push_back({-s.score, it->second});
    }
  }
  std::sort(rest.begin(), rest.end());
  for (int c = 0; c < num_cameras; ++c)
    if (std::none_of(rest.begin(), rest.end(), [c](const auto& r) { return r.second == c; })) rest.push_back({0, c});
  size_t next = 0;
  for (int& slot : ranked) {
    while (slot < 0 && next < rest.size()) {
      if (!used[rest[next].second]) {
        slot = rest[next].second;
        used[slot] = true;
      }
      ++next;
    }
  }
  std::array<int, kAnnotatorViews> slots = ranked;
  for (const ViewChoice& c : ViewChoicesOfFrame(catalog, frame)) {
    const auto it = index_of.find(c.camera.value);
    if (it != index_of.end()) slots[c.slot - 1] = it->second;
  }
  return {slots, ranked};
}
}  // namespace

std::vector<FrameImage> AnnotationModel::ViewsOfSlots(int index) const {
  std::map<int64_t, int> index_of;
  for (size_t c = 0; c < cameras_.size(); ++c) index_of[cameras_[c].id.value] = static_cast<int>(c);
  const auto [slots, ranked] =
      SlotsOf(*catalog_, frames_[index].id, index_of, static_cast<int>(cameras_.size()), nullptr);
  const auto images = catalog_->FrameImagesOfFrame(frames_[index].id);
  std::vector<FrameImage> out;
  for (int view : slots) {
    if (view < 0) continue;
    for (const FrameImage& fi : images)
      if (fi.camera == cameras_[view].id) out.push_back(fi);
  }
  return out;
}

void AnnotationModel::LoadFrame(int index) {
  FrameState s;
  s.info = frames_[index];
  std::map<int64_t, int> index_of;
  for (size_t c = 0; c < cameras_.size(); ++c) index_of[cameras_[c].id.value] = static_cast<int>(c);
  s.views.resize(cameras_.size());
  for (size_t c = 0; c < cameras_.size(); ++c) {
    s.views[c].view = static_cast<int>(c);
    s.views[c].detector.fill(kNaN);
    s.views[c].manual.fill(kNaN);
  }
  for (const auto& row : catalog_->Keypoints2dOfFrame(s.info.id, KeypointSource::kDetector)) {
    const auto it = index_of.find(row.camera.value);
    if (it == index_of.end()) continue;
    s.views[it->second].detector = row.points;
    s.views[it->second].has_detector = true;
  }
  for (const auto& row : catalog_->Keypoints2dOfFrame(s.info.id, KeypointSource::kManual)) {
    const auto it = index_of.find(row.camera.value);
    if (it != index_of.end()) s.views[it->second].manual = row.points;
  }
  s.images.resize(cameras_.size());
  for (const FrameImage& fi : catalog_->FrameImagesOfFrame(s.info.id)) {
    const auto it = index_of.find(fi.camera.value);
    if (it != index_of.end()) s.images[it->second] = fi;
  }
  s.joints3d = catalog_->Keypoints3dOfFrame(s.info.id);
  s.triangulated_since_edit = s.joints3d.has_value();
  std::tie(s.slots, s.ranked) =
      SlotsOf(*catalog_, s.info.id, index_of, static_cast<int>(cameras_.size()), &s.view_score);
  s.status.frame = s.info.id;
  if (auto st = FrameStatusOf(*catalog_, s.info.id)) s.status = *st;
  state_ = std::move(s);
}

void AnnotationModel::ClaimCurrent(std::optional<frame_id_t> release) {
  if (current_ < 0) return;
  if (release && !pending_.empty()) {
    // Edits of the frame left are still waiting: the release goes after them, in order.
    Enqueue([frame = *release, who = options_.annotator](Catalog& c) { ReleaseClaim(c, frame, who); });
    release.reset();
  }
  try {
    // The frame left and the frame entered in one transaction (one commit per frame switch).
    auto tx = catalog_->Begin();
    if (release) ReleaseClaim(*catalog_, *release, options_.annotator);
    state_.claim = ClaimFrame(*catalog_, state_.info.id, options_.annotator, options_.claim_ttl_s);
    tx.Commit();
    claim_error_.clear();
  } catch (const InputError& e) {
    claim_error_ = e.what();
    if (release) Enqueue([frame = *release, who = options_.annotator](Catalog& c) { ReleaseClaim(c, frame, who); });
    // A busy catalogue: keep the claim we had; the heartbeat tries again.
    Say(std::string("claim not renewed: ") + e.what());
  }
}

void AnnotationModel::Refresh() {
  if (current_ < 0) return;
  ClaimCurrent();
  if (auto st = FrameStatusOf(*catalog_, state_.info.id)) state_.status = *st;
  Q_EMIT framesChanged();
  Q_EMIT frameChanged();
}

int AnnotationModel::NextNeedingReview() const {
  const auto statuses = Statuses();
  std::map<int64_t, AnnotationState> state_of;
  for (const auto& s : statuses) state_of[s.frame.value] = s.state;
  const auto frames = catalog_->Frames(sequence_.id);  // needs_review may have changed under us
  const int n = static_cast<int>(frames.size());
  for (int d = 1; d <= n; ++d) {
    const int i = (std::max(current_, 0) + d) % n;
    const auto it = state_of.find(frames[i].id.value);
    if (frames[i].needs_review && (it == state_of.end() || it->second != AnnotationState::kSubmitted)) return i;
  }
  return -1;
}

std::vector<FrameStatus> AnnotationModel::Statuses() const { return FrameStatusesOfSequence(*catalog_, sequence_.id); }
std::vector<FrameClaim> AnnotationModel::Claims() const { return LiveClaimsOfSequence(*catalog_, sequence_.id); }
AnnotationProgress AnnotationModel::SequenceProgress() const { return ProgressOfSequence(*catalog_, sequence_.id); }
AnnotationProgress AnnotationModel::SessionProgress() const { return ProgressOfSession(*catalog_, session_.id); }

bool AnnotationModel::Refuse(const std::string& why) {
  HR_CHECK(!why.empty(), "a refusal without a reason");
  refusal_ = why;
  Say(why);
  return false;
}

void AnnotationModel::StoreRefused(frame_id_t frame, const std::string& why) {
  Refuse(why);
  refused_in_queue_ = true;
  // What the window shows goes back to what the catalogue holds (the Save or Submit did not happen).
  const int index = IndexOfFrame(frame);
  if (index >= 0) {
    for (const FrameInfo& f : catalog_->Frames(sequence_.id))
      if (f.id == frame) frames_[index].needs_review = f.needs_review;
    if (index == current_) {
      state_.info.needs_review = frames_[index].needs_review;
      FrameStatus none;
      none.frame = frame;
      state_.status = FrameStatusOf(*catalog_, frame).value_or(none);
    }
  }
  Q_EMIT framesChanged();
  Q_EMIT frameChanged();
}

bool AnnotationModel::Editable(const char* what) {
  if (current_ < 0) return Refuse(fmt::format("{}: no frame is open", what));
  if (state_.Editable(options_.annotator)) return true;
  ClaimCurrent();  // the other's claim may have expired
  if (state_.Editable(options_.annotator)) return true;
  const int64_t index = state_.info.index;
  if (!state_.claim) return Refuse(fmt::format("{}: frame {} could not be claimed ({})", what, index, claim_error_));
  if (state_.claim->submitted)
    return Refuse(fmt::format(
        "{}: {}", what,
        FrameRefusal{FrameRefusal::kSubmittedByOther, state_.claim->annotator}.Describe(index, options_.annotator)));
  return Refuse(fmt::format(
      "{}: {}", what,
      FrameRefusal{FrameRefusal::kClaimedByOther, state_.claim->annotator}.Describe(index, options_.annotator)));
}

bool AnnotationModel::PushPointChanges(std::vector<PointChange> changes, std::optional<std::array<bool, 2>> cleared,
                                       const std::string& action) {
  std::erase_if(changes, [](const PointChange& c) { return SameSlot(c.before, c.after); });
  if (changes.empty() && !(cleared && (*cleared)[0] != (*cleared)[1]))
    return Refuse(fmt::format("{}: nothing to change in frame {}", action, state_.info.index));
  undo_.push(new PointsCommand(this, state_.info.id, std::move(changes), cleared, action));
  return true;
}

bool AnnotationModel::PlacePoint(int view, int joint, float x, float y) {
  refusal_.clear();
  HR_CHECK(view >= 0 && view < static_cast<int>(cameras_.size()) && joint >= 0 && joint < kFrameJoints,
           "view {} joint {}", view, joint);
  if (!std::isfinite(x) || !std::isfinite(y))
    return Refuse(fmt::format("place: ({}, {}) is no point (frame {})", x, y, state_.info.index));
  // A point far outside the image is a slip (a click beside the view, a wrong script line), not a joint.
  const CameraInfo& camera = cameras_[view];
  const double margin_x = options_.place_margin * camera.width, margin_y = options_.place_margin * camera.height;
  if (camera.width > 0 && camera.height > 0 &&
      (x < -0.5 - margin_x || x > camera.width - 0.5 + margin_x || y < -0.5 - margin_y ||
       y > camera.height - 0.5 + margin_y))
    return Refuse(fmt::format(
        "place: frame {}, {}, {}: ({}, {}) lies outside the {}x{} image (by more than {:g} % of its width or height)",
        state_.info.index, camera.name, JointLabel(joint), x, y, camera.width, camera.height,
        100 * options_.place_margin));
  if (!Editable("place")) return false;
  const auto before = Slot(state_.views[view].manual, joint);
  const char* action = IsPlaced(state_.views[view].manual, joint) ? "move" : "place";
  return PushPointChanges({{view, joint, before, {x, y, 1.0f}}}, std::nullopt, action);
}

bool AnnotationModel::DeletePoint(int view, int joint) {
  refusal_.clear();
  if (!Editable("delete")) return false;
  return PushPointChanges(
      {{view, joint, Slot(state_.views[view].manual, joint), state_.status.detector_cleared ? kClearedMark : kEmpty}},
      std::nullopt, "delete");
}

bool AnnotationModel::MarkOccluded(int view, int joint) {
  refusal_.clear();
  if (!Editable("occluded")) return false;
  return PushPointChanges({{view, joint, Slot(state_.views[view].manual, joint), kOccludedMark}}, std::nullopt,
                          "occluded");
}

bool AnnotationModel::ClearCurrent(int joint) {
  refusal_.clear();
  if (!Editable("clear current")) return false;
  std::vector<PointChange> changes;
  const auto empty = state_.status.detector_cleared ? kClearedMark : kEmpty;
  for (const ViewPoints& v : state_.views)
    if (IsPlaced(v.manual, joint)) changes.push_back({v.view, joint, Slot(v.manual, joint), empty});
  return PushPointChanges(std::move(changes), std::nullopt, "clear current");
}

bool AnnotationModel::ClearAuto() {
  refusal_.clear();
  if (!Editable("clear auto")) return false;
  // Every joint without a manual point or an occluded mark gets the "detector cleared" mark in every view
  // the detector saw, so that handrig-triangulate, re-run later, ignores the detector here too; the mark
  // differs from "occluded", so a reopened frame shows which joints the annotator saw occluded.
  std::vector<PointChange> changes;
  for (const ViewPoints& v : state_.views) {
    if (!v.has_detector) continue;
    for (int j = 0; j < kFrameJoints; ++j)
      if (!IsPlaced(v.manual, j) && !IsMark(v.manual, j))
        changes.push_back({v.view, j, Slot(v.manual, j), kClearedMark});
  }
  return PushPointChanges(std::move(changes), std::array<bool, 2>{state_.status.detector_cleared, true}, "clear auto");
}

bool AnnotationModel::ClearAll() {
  refusal_.clear();
  if (!Editable("clear all")) return false;
  // Points and occluded marks go; the detector-cleared marks stay while Clear Auto holds (undo it to bring
  // the detector back), and take the place of what went.
  std::vector<PointChange> changes;
  const bool cleared = state_.status.detector_cleared;
  const auto empty = cleared ? kClearedMark : kEmpty;
  for (const ViewPoints& v : state_.views)
    for (int j = 0; j < kFrameJoints; ++j)
      if (IsPlaced(v.manual, j) || IsOccluded(v.manual, j) || (IsCleared(v.manual, j) && !cleared))
        changes.push_back({v.view, j, Slot(v.manual, j), empty});
  return PushPointChanges(std::move(changes), std::nullopt, "clear all");
}

bool AnnotationModel::ChooseView(int slot, int view) {
  refusal_.clear();
  HR_CHECK(slot >= 0 && slot < kAnnotatorViews, "slot {}", slot);
  HR_CHECK(view >= 0 && view < static_cast<int>(cameras_.size()), "view {}", view);
  if (!Editable("choose view")) return false;
  if (state_.slots[slot] == view)
    return Refuse(fmt::format("choose view: slot {} of frame {} already shows {}", slot + 1, state_.info.index,
                              cameras_[view].name));
  undo_.push(new ViewChoiceCommand(this, state_.info.id, slot, state_.slots[slot], view));
  return true;
}

bool AnnotationModel::Undo() { return UndoRedo(true); }
bool AnnotationModel::Redo() { return UndoRedo(false); }

bool AnnotationModel::UndoRedo(bool undo) {
  refusal_.clear();
  const int at = undo ? undo_.index() - 1 : undo_.index();
  if (at < 0 || at >= undo_.count())
    return Refuse(current_ < 0
                      ? fmt::format("{0}: nothing to {0}", undo ? "undo" : "redo")
                      : fmt::format("{0}: nothing to {0} (at frame {1})", undo ? "undo" : "redo", state_.info.index));
  const auto* command = dynamic_cast<const FrameCommand*>(undo_.command(at));
  HR_CHECK(command != nullptr, "undo step {} is not an edit of a frame", at);
  const int index = IndexOfFrame(command->frame());
  HR_CHECK(index >= 0, "frame {} not in the sequence", command->frame().value);
  // The edit's frame may have been claimed by someone else since (we left it, our claim went): go there
  // (which claims it when free) and apply the step only if it is ours.
  if (index != current_) GoToFrame(index);
  const std::string what = (undo ? "undo " : "redo ") + command->text().toStdString();
  if (!Editable(what.c_str())) return false;
  if (undo)
    undo_.undo();
  else
    undo_.redo();
  return true;
}

void AnnotationModel::ApplyViewChoice(frame_id_t frame, int slot, int view) {
  const int index = IndexOfFrame(frame);
  HR_CHECK(index >= 0, "frame {} not in the sequence", frame.value);
  if (index != current_) GoToFrame(index);
  state_.slots[slot] = view;
  Enqueue([frame, slot, camera = cameras_[view].id, who = options_.annotator](Catalog& c) {
    PutViewChoice(c, {frame, slot + 1, camera, who, ""});
  });
  Q_EMIT frameChanged();
}

void AnnotationModel::ApplyChanges(frame_id_t frame, const std::vector<PointChange>& changes, bool use_after,
                                   std::optional<bool> detector_cleared, const std::string& action) {
  const int index = IndexOfFrame(frame);
  HR_CHECK(index >= 0, "frame {} not in the sequence", frame.value);
  if (index != current_) GoToFrame(index);  // undo across frames shows the frame it changes
  std::map<int, std::vector<AnnotationRow>> logs_of_view;
  for (const PointChange& c : changes) {
    const auto& value = use_after ? c.after : c.before;
    const auto& old = use_after ? c.before : c.after;
    for (int k = 0; k < 3; ++k) state_.views[c.view].manual[c.joint * 3 + k] = value[k];
    AnnotationRow log;
    log.frame = frame;
    log.camera = cameras_[c.view].id;
    log.joint = c.joint;
    log.annotator = options_.annotator;
    log.action = action;
    log.before = LogValue(old);
    log.after = LogValue(value);
    logs_of_view[c.view].push_back(log);
  }
  if (detector_cleared) state_.status.detector_cleared = *detector_cleared;
  if (state_.status.state == AnnotationState::kNone) state_.status.state = AnnotationState::kInProgress;
  if (state_.status.state == AnnotationState::kSubmitted) state_.status.state = AnnotationState::kInProgress;
  state_.status.annotator = options_.annotator;
  state_.status.updated_at.clear();
  state_.triangulated_since_edit = false;

  std::vector<std::pair<Keypoints2dRow, std::vector<AnnotationRow>>> rows;
  for (auto& [view, logs] : logs_of_view)
    rows.push_back({{frame, cameras_[view].id, KeypointSource::kManual, state_.views[view].manual}, std::move(logs)});
  AnnotationRow frame_log;
  if (rows.empty()) {
    frame_log.frame = frame;
    frame_log.annotator = options_.annotator;
    frame_log.action = action;
  }
  FrameStatus status = state_.status;
  Enqueue([rows = std::move(rows), frame_log, status](Catalog& c) {
    for (const auto& [row, logs] : rows) {
      PutManualEdit(c, row, logs.front());
      for (size_t i = 1; i < logs.size(); ++i) c.AddAnnotation(logs[i]);
    }
    if (rows.empty()) c.AddAnnotation(frame_log);
    PutFrameStatus(c, status);
  });
  Q_EMIT frameChanged();
}

void AnnotationModel::Enqueue(std::function<void(Catalog&)> write) {
  pending_.push_back(std::move(write));
  RetryPending();
}

void AnnotationModel::RetryPending() {
  const bool was_saving = retry_timer_.isActive();
  while (!pending_.empty()) {
    bool written = false;
    try {
      written = TryWrite(*catalog_, options_.save_wait_ms, [&] { pending_.front()(*catalog_); });
    } catch (const CatalogOffline& e) {
      // The server went away: the edits wait, in order, and are written when it is back (each retry reconnects).
      Say(fmt::format("offline — {} edit(s) waiting: {}", pending_.size(), e.what()));
    } catch (const InputError& e) {
      // Kept and retried: an edit is never dropped (a full disk may be freed, a lock released).
      Say(std::string("saving… failed, will retry: ") + e.what());
    }
    if (!written) {
      if (!retry_timer_.isActive()) {
        retry_timer_.start();
        if (message_.rfind("saving… failed", 0) != 0 && message_.rfind("offline", 0) != 0)
          Say(fmt::format("saving… (catalogue busy, {} edit(s) waiting)", pending_.size()));
        Q_EMIT savingChanged(true);
      }
      return;
    }
    pending_.pop_front();
  }
  if (was_saving) {
    retry_timer_.stop();
    if (!refused_in_queue_) Say("saved");  // else the refusal stays in the status bar
    Q_EMIT savingChanged(false);
  }
  refused_in_queue_ = false;
}

bool AnnotationModel::Triangulate() {
  refusal_.clear();
  if (current_ < 0) return Refuse("triangulate: no frame is open");
  std::vector<ViewKeypoints> views;
  for (const ViewPoints& v : state_.views) {
    if (!rig_.calibrated[v.view]) continue;
    bool any_manual = false;
    for (float x : v.manual) any_manual |= !std::isnan(x);
    if (!v.has_detector && !any_manual) continue;
    views.push_back({v.view, v.has_detector ? &v.detector : nullptr, any_manual ? &v.manual : nullptr});
  }
  const FrameTriangulation t = TriangulateFrame(rig_.rig, tri_cameras_, views, state_.info.index, triangulation_);
  Keypoints3dRow row;
  row.frame = state_.info.id;
  row.joints = t.joints;
  row.flags = t.flags;
  row.inliers = t.inliers;
  row.method = kAnnotatedMethod;
  state_.joints3d = row;
  state_.triangulated_since_edit = true;
  Say(fmt::format("triangulated {} joints ({} need review)", t.joints_measured, t.joints_review));
  Q_EMIT frameChanged();
  return true;
}

bool AnnotationModel::StoreJoints(bool submit) {
  refusal_.clear();
  if (!Editable(submit ? "submit" : "save")) return false;
  if (!state_.triangulated_since_edit || !state_.joints3d || state_.joints3d->method != kAnnotatedMethod) Triangulate();
  if (submit) {
    // A fixed joint that could not be triangulated would be exported as NaN: Check Label's finding refuses it.
    const std::vector<LabelProblem> lacking = NotTriangulated(*state_.joints3d);
    if (!lacking.empty()) {
      std::vector<std::string> joints;
      for (const LabelProblem& p : lacking) joints.push_back(p.message);
      return Refuse(fmt::format(
          "submit: frame {}: {}; a joint needs points in {} views to be triangulated: place it in more views, or "
          "delete its points",
          state_.info.index, fmt::join(joints, ", "), triangulation_.robust.min_views));
    }
  }
  Keypoints3dRow row = *state_.joints3d;
  if (submit)
    for (int j = 0; j < kFrameJoints; ++j)
      if (row.flags[j] & kJointMeasured) row.flags[j] |= kJointAnnotated;  // a person checked it
  state_.joints3d = row;
  state_.status.state = submit ? AnnotationState::kSubmitted : AnnotationState::kInProgress;
  state_.status.annotator = options_.annotator;
  state_.status.updated_at.clear();
  state_.status.submitted_at.clear();
  if (submit) state_.info.needs_review = false;
  frames_[current_].needs_review = state_.info.needs_review;
  AnnotationRow log;
  log.frame = state_.info.id;
  log.annotator = options_.annotator;
  log.action = submit ? "submit" : "save";
  FrameStatus status = state_.status;
  // The catalogue decides (core/catalog_annotation.h StoreFrame): a write that waited for the lock may find the
  // frame taken over or submitted by someone else meanwhile, and is then refused, naming frame and holder.
  const std::string what = submit ? "submit" : "save";
  Enqueue([this, row, log, status, submit, what, index = state_.info.index](Catalog& c) {
    const FrameRefusal refused = StoreFrame(c, status, [&] {
      c.PutKeypoints3d(std::span<const Keypoints3dRow>(&row, 1));
      if (submit) c.SetNeedsReview(row.frame, false);
      c.AddAnnotation(log);
    });
    if (refused) StoreRefused(row.frame, what + ": " + refused.Describe(index, options_.annotator));
  });
  if (!refusal_.empty()) return false;  // written at once, and refused
  Say(submit ? fmt::format("frame {} submitted", state_.info.index) : fmt::format("frame {} saved", state_.info.index));
  Q_EMIT frameChanged();
  Q_EMIT framesChanged();
  return true;
}

bool AnnotationModel::Save() { return StoreJoints(false); }
bool AnnotationModel::Submit() { return StoreJoints(true); }

FrameImageResult AnnotationModel::Image(int view) {
  HR_CHECK(view >= 0 && view < static_cast<int>(cameras_.size()), "view {}", view);
  FrameImageResult r;
  if (!images_) {
    r.problem = "footage not opened";
  } else if (current_ < 0 || !state_.images[view]) {
    r.problem = fmt::format("{}: frame {} has no entry in the frame map", cameras_[view].name, state_.info.index);
  } else {
    r = images_->Get(*state_.images[view]);
  }
  return r;
}

void AnnotationModel::ClearImageCache() {
  if (images_) images_->Clear();
  Say("image cache cleared");
}

std::vector<LabelProblem> AnnotationModel::CheckLabel() const {
  std::vector<LabelProblem> out;
  if (current_ < 0 || !state_.joints3d) return out;
  const Keypoints3dRow& k = *state_.joints3d;
  const double limit_px =
      options_.check_error_px > 0 ? options_.check_error_px : 3 * triangulation_.robust.threshold_px;
  // Bone lengths against the fitted hand.
  for (int h = 0; h < 2; ++h) {
    for (const Bone& b : Bones()) {
      const double fitted = fitted_bone_m_[h][b.child];
      const int p = h * kJointsPerHand + b.parent, c = h * kJointsPerHand + b.child;
      if (!std::isfinite(fitted) || !HasJoint(k, p) || !HasJoint(k, c)) continue;
      const double l = (JointOf(k, p) - JointOf(k, c)).norm();
      const double d = std::abs(l - fitted);
      if (d > options_.check_bone_rel * fitted && d * 1000 > options_.check_bone_mm) {
        for (int j : {c, p})
          out.push_back(
              {LabelProblem::kBoneLength, j, -1,
               fmt::format("{}: bone {}-{} is {:.1f} mm, the fitted hand's {:.1f} mm", JointLabel(j), JointLabel(p),
                           std::string(JointShortName(static_cast<Joint>(b.child))), l * 1000, fitted * 1000)});
      }
    }
  }
  for (const ViewPoints& v : state_.views) {
    if (!rig_.calibrated[v.view]) continue;
    const Camera& cam = rig_.rig.cameras[v.view];
    for (int j = 0; j < kFrameJoints; ++j) {
      const bool manual = IsPlaced(v.manual, j);
      const auto pt = v.Point(j, triangulation_.min_confidence);
      if (manual && !cam.InImage({v.manual[j * 3], v.manual[j * 3 + 1]}))
        out.push_back({LabelProblem::kOutsideImage, j, v.view,
                       fmt::format("{} in {}: the point lies outside the image", JointLabel(j), cam.name)});
      if (!pt) continue;
      const Eigen::Vector2d xy((*pt)[0], (*pt)[1]);
      // Left/right consistency: a manual point on the other hand's joint rather than its own.
      const int o = OtherHandJoint(j);
      if (manual && HasJoint(k, o)) {
        const auto other = cam.ProjectIfInFront(JointOf(k, o));
        const auto own = HasJoint(k, j) ? cam.ProjectIfInFront(JointOf(k, j)) : std::nullopt;
        const double d_other = other ? (*other - xy).norm() : 1e9;
        const double d_own = own ? (*own - xy).norm() : 1e9;
        if (d_other < limit_px && d_own > limit_px) {
          out.push_back({LabelProblem::kLeftRight, j, v.view,
                         fmt::format("{} in {}: placed on the {} hand's joint (left/right mix-up?)", JointLabel(j),
                                     cam.name, j < kJointsPerHand ? "right" : "left")});
          continue;
        }
      }
      if (!HasJoint(k, j)) continue;
      const auto proj = cam.ProjectIfInFront(JointOf(k, j));
      if (!proj) continue;
      const double e = (*proj - xy).norm();
      if (e > limit_px && (manual || (k.inliers[j] >> v.view & 1)))
        out.push_back({LabelProblem::kReprojection, j, v.view,
                       fmt::format("{} in {}: {:.1f} px from the 3D joint", JointLabel(j), cam.name, e)});
      if (!cam.InImage(*proj) && manual)
        out.push_back({LabelProblem::kOutsideImage, j, v.view,
                       fmt::format("{} in {}: the 3D joint projects outside the image", JointLabel(j), cam.name)});
    }
  }
  for (LabelProblem& p : NotTriangulated(k)) out.push_back(std::move(p));
  return out;
}

std::vector<LabelProblem> AnnotationModel::NotTriangulated(const Keypoints3dRow& k) const {
  std::vector<LabelProblem> out;
  for (int j = 0; j < kFrameJoints; ++j) {
    int placed = 0;
    for (const ViewPoints& v : state_.views) placed += IsPlaced(v.manual, j);
    // One manual point alone is a correction of one view, which the detections of the others may or may not
    // support; two or more are the annotator's own triangulation.
    if (placed >= 2 && !HasJoint(k, j))
      out.push_back({LabelProblem::kNotTriangulated, j, -1,
                     fmt::format("{}: placed in {} views but not triangulated", JointLabel(j), placed)});
  }
  return out;
}

std::vector<fs::path> AnnotationModel::Download(const fs::path& dir, const std::string& format) {
  RetryPending();
  ExportOptions eo;
  eo.sequence = sequence_.name;
  eo.format = format;
  eo.out_dir = dir;
  const nlohmann::json summary = ExportSequence(*catalog_, eo);
  std::vector<fs::path> files{dir / (sequence_.name + "." + format), dir / (sequence_.name + ".schema.json")};
  nlohmann::json doc;
  doc["session"] = session_.name;
  doc["sequence"] = sequence_.name;
  doc["cameras"] = nlohmann::json::array();
  for (const CameraInfo& c : cameras_) doc["cameras"].push_back(c.name);
  std::map<int64_t, std::string> camera_name;
  for (const CameraInfo& c : cameras_) camera_name[c.id.value] = c.name;
  std::map<int64_t, FrameStatus> status_of;
  for (const auto& s : Statuses()) status_of[s.frame.value] = s;
  auto slot_json = [](const std::optional<std::array<float, 3>>& v) -> nlohmann::json {
    if (!v) return nullptr;
    nlohmann::json a = nlohmann::json::array();
    for (float x : *v) a.push_back(std::isfinite(x) ? nlohmann::json(x) : nlohmann::json(nullptr));
    return a;
  };
  nlohmann::json frames = nlohmann::json::array();
  for (const FrameInfo& f : frames_) {
    const auto manual = catalog_->Keypoints2dOfFrame(f.id, KeypointSource::kManual);
    const auto log = catalog_->AnnotationsOfFrame(f.id);
    const auto st = status_of.find(f.id.value);
    if (manual.empty() && log.empty() && st == status_of.end()) continue;
    nlohmann::json jf;
    jf["frame_index"] = f.index;
    jf["needs_review"] = f.needs_review;
    if (st != status_of.end()) {
      jf["state"] = ToString(st->second.state);
      jf["annotator"] = st->second.annotator;
      jf["updated_at"] = st->second.updated_at;
      jf["submitted_at"] = st->second.submitted_at;
      jf["detector_cleared"] = st->second.detector_cleared;
    }
    jf["points"] = nlohmann::json::array();
    for (const auto& row : manual)
      for (int j = 0; j < kFrameJoints; ++j) {
        if (IsPlaced(row.points, j))
          jf["points"].push_back({{"camera", camera_name[row.camera.value]},
                                  {"joint", j},
                                  {"x", row.points[j * 3]},
                                  {"y", row.points[j * 3 + 1]}});
        else if (IsMark(row.points, j))
          jf["points"].push_back({{"camera", camera_name[row.camera.value]},
                                  {"joint", j},
                                  {"mark", IsCleared(row.points, j) ? "detector_cleared" : "occluded"}});
      }
    jf["log"] = nlohmann::json::array();
    for (const auto& a : log)
      jf["log"].push_back({{"annotator", a.annotator},
                           {"created_at", a.created_at},
                           {"action", a.action},
                           {"camera", a.camera ? nlohmann::json(camera_name[a.camera->value]) : nlohmann::json()},
                           {"joint", a.joint ? nlohmann::json(*a.joint) : nlohmann::json()},
                           {"before", slot_json(a.before)},
                           {"after", slot_json(a.after)}});
    frames.push_back(jf);
  }
  doc["frames"] = frames;
  doc["export"] = summary;
  const fs::path path = dir / (sequence_.name + ".annotations.json");
  // Stored text (an annotator's name written by an older version or another program) may be any bytes: DumpJson
  // escapes what is not UTF-8 where dump() would throw.
  WriteFileAtomic(path, DumpJson(doc, 1) + "\n", "download");
  files.push_back(path);
  Say(fmt::format("downloaded {} annotated frames into {}", frames.size(), dir.string()));
  return files;
}

int NearestJoint(const ViewPoints& view, const std::optional<Keypoints3dRow>& joints3d, const Camera& camera, double x,
                 double y, double radius_px) {
  int best = -1;
  double best_d2 = radius_px * radius_px;
  auto consider = [&](int j, double px, double py) {
    const double d2 = (px - x) * (px - x) + (py - y) * (py - y);
    if (d2 < best_d2) {
      best_d2 = d2;
      best = j;
    }
  };
  for (int j = 0; j < kFrameJoints; ++j) {
    if (IsPlaced(view.manual, j))
      consider(j, view.manual[j * 3], view.manual[j * 3 + 1]);
    else if (view.has_detector && IsPlaced(view.detector, j))
      consider(j, view.detector[j * 3], view.detector[j * 3 + 1]);
    if (joints3d && HasJoint(*joints3d, j))
      if (auto p = camera.ProjectIfInFront(JointOf(*joints3d, j))) consider(j, p->x(), p->y());
  }
  return best;
}

std::vector<std::array<double, 2>> EpipolarCurve(const Camera& view, const Camera& other, double x, double y) {
  std::vector<std::array<double, 2>> out;
  const Eigen::Vector2d n = other.PixelToNormalized({x, y});
  const Eigen::Vector3d dir(n.x(), n.y(), 1.0);
  const Eigen::Matrix3d r_t = other.cam_from_world.rotation.toRotationMatrix().transpose();
  const Eigen::Vector3d& t = other.cam_from_world.translation;
  // Depths 0.1..5 m, geometric: the rig's volume lies around 1 m from every camera.
  constexpr int kSamples = 48;
  for (int i = 0; i < kSamples; ++i) {
    const double depth = 0.1 * std::pow(50.0, i / double(kSamples - 1));
    const Eigen::Vector3d point_in_world = r_t * (depth * dir - t);
    if (auto p = view.ProjectIfInFront(point_in_world)) out.push_back({p->x(), p->y()});
  }
  return out;
}

}  // namespace handrig
