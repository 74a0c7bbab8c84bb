// The annotation model: one annotator's view of a sequence (frames, their ranked views, 2D points, 3D
// joints), the edits as QUndoStack commands, each written to the catalogue at once, frame claims, the
// Triangulation, Check Label, Submit and Download actions. No widgets: the window shows it and sends commands.
#pragma once

#include <QObject>
#include <QTimer>
#include <QUndoStack>
#include <array>
#include <deque>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/catalog_annotation.h"
#include "core/catalog_rig.h"
#include "triangulation/frame_triangulation.h"

namespace handrig {

class FrameImageStore;
struct FrameImageResult;

inline constexpr int kAnnotatorViews = 6;  // view slots shown (the paper's six least-occluded views)

struct AnnotationModelOptions {
  std::string session;          // required
  std::string sequence;         // empty: the session's first sequence
  std::string annotator;        // required
  double claim_ttl_s = 120;     // a claim not renewed for this long expires
  double heartbeat_s = 30;      // renewal period of the current frame's claim
  int save_wait_ms = 100;       // how long one write waits for another process's lock before retrying
  int retry_ms = 250;           // retry period of writes that found the catalogue busy
  int watch_ms = 250;           // how often the frame list looks for other annotators' claims and submits
  double check_bone_rel = 0.2;  // Check Label: bone length off the fitted hand by more than this share ...
  double check_bone_mm = 6;     // ... and more than this
  double check_error_px = 0;    // reprojection error limit per view (0: 3x the triangulation threshold)
  double place_margin = 0.1;    // a placed point may lie outside the image by this share of its width / height
  bool images = true;           // open the footage (tests of the model alone may not need it)
  int64_t image_cache_bytes = int64_t{1} << 30;
  int prefetch_threads = 2;
  void Check() const;  // InputError naming the field
};

// What a joint is in one view, for the overlays and the joint list. kOccluded: the annotator marked it
// occluded here; kCleared: Clear Auto took the detector's point away (no manual point).
enum class PointState { kMissing, kDetected, kDetectedLow, kManual, kOccluded, kCleared };

// A frame's 2D state of one camera.
struct ViewPoints {
  int view = 0;  // camera index of the session
  bool has_detector = false;
  Keypoints2d detector;  // NaN where absent
  Keypoints2d manual;    // NaN where absent; (NaN, NaN, kMarkOccluded or kMarkDetectorCleared): marks
  PointState State(int joint, double min_confidence) const;
  // The point that counts for the joint in this view (manual over trusted detector), if any.
  std::optional<std::array<float, 2>> Point(int joint, double min_confidence) const;
};

// What the annotator sees of one frame.
struct FrameState {
  FrameInfo info;
  std::vector<ViewPoints> views;              // one per camera of the session, camera index order
  std::optional<Keypoints3dRow> joints3d;     // stored or re-triangulated joints
  bool triangulated_since_edit = false;       // joints3d reflects the current points
  std::array<int, kAnnotatorViews> slots{};   // camera index per slot (-1: none)
  std::array<int, kAnnotatorViews> ranked{};  // the ranking's camera per slot (-1: none)
  std::vector<double> view_score;             // per camera, NaN when unscored
  FrameStatus status;
  std::optional<FrameClaim> claim;                // the live claim (ours or another's)
  std::vector<std::optional<FrameImage>> images;  // per camera: where its image is stored
  bool Editable(const std::string& annotator) const { return claim && claim->annotator == annotator; }
};

// One Check Label finding.
struct LabelProblem {
  enum Kind { kBoneLength, kReprojection, kLeftRight, kOutsideImage, kNotTriangulated };
  Kind kind;
  int joint = 0;  // frame joint 0..41
  int view = -1;  // camera index, -1 for 3D findings
  std::string message;
};

// The model. Throws InputError for a session or sequence that does not exist or a catalogue it cannot use.
class AnnotationModel : public QObject {
  Q_OBJECT

 public:
  AnnotationModel(Catalog* catalog, const AnnotationModelOptions& options, QObject* parent = nullptr);
  ~AnnotationModel() override;

  const AnnotationModelOptions& options() const { return options_; }
  const SessionInfo& session() const { return session_; }
  const SequenceInfo& sequence() const { return sequence_; }
  // Runs of import or triangulate over this sequence that did not complete (Describe lines; warned on load).
  const std::vector<std::string>& unfinished_runs() const { return unfinished_runs_; }
  const std::vector<CameraInfo>& cameras() const { return cameras_; }
  const Rig& rig() const { return rig_.rig; }
  bool calibrated(int view) const { return rig_.calibrated[view]; }
  const std::vector<FrameInfo>& frames() const { return frames_; }
  double min_confidence() const { return triangulation_.min_confidence; }
  Catalog& catalog() { return *catalog_; }
  QUndoStack* undo_stack() { return &undo_; }
  FrameImageStore* images() { return images_.get(); }

  // Navigation. GoToFrame loads the frame, claims it (releasing the previous one) and prefetches neighbours.
  int current() const { return current_; }
  const FrameState& frame() const { return state_; }
  void GoToFrame(int index);
  void NextFrame() { GoToFrame(std::min<int>(current_ + 1, static_cast<int>(frames_.size()) - 1)); }
  void PreviousFrame() { GoToFrame(std::max(current_ - 1, 0)); }
  // Index of the next frame (after the current, wrapping) that needs review and is not submitted; -1: none.
  int NextNeedingReview() const;
  // Per frame of the sequence: status and live claims (re-read from the catalogue; other annotators' work).
  std::vector<FrameStatus> Statuses() const;
  std::vector<FrameClaim> Claims() const;
  AnnotationProgress SequenceProgress() const;
  AnnotationProgress SessionProgress() const;
  void Refresh();  // re-reads the current frame's claim and the other annotators' state; emits framesChanged

  // Edits (undoable, written at once). Views are camera indices; joints frame joints 0..41.
  bool PlacePoint(int view, int joint, float x, float y);  // place or move a manual point
  bool DeletePoint(int view, int joint);                   // the manual point or mark goes
  bool MarkOccluded(int view, int joint);                  // no point of this joint in this view
  bool ClearCurrent(int joint);                            // the joint's manual points in this frame
  bool ClearAuto();                                        // the detector's points of this frame stop counting
  bool ClearAll();                                         // every manual point and mark of this frame
  bool ChooseView(int slot, int view);                     // view picker (slot 0..5)
  // Undo / redo the last edit (of any frame of the session: it goes to that frame first). Refused, with a
  // message naming who, when another annotator holds that frame now; the stack then stays where it is.
  bool Undo();
  bool Redo();

  // Actions.
  bool Triangulate();  // joints again from manual points + trusted detections (not stored until Save/Submit)
  std::vector<LabelProblem> CheckLabel() const;
  bool Save();  // stores the current joints as annotated (frame stays in progress)
  // Save + the frame marked submitted, needs_review cleared. Refused, nothing stored, while a joint placed in 2+
  // views has no 3D joint (Check Label's kNotTriangulated): its exported joint would stay NaN.
  bool Submit();
  // Writes the sequence's annotations, manual points and joints (JSON, plus handrig-catalog export's NPZ or
  // JSON of the joints and fits) into `dir`. Returns the files written.
  std::vector<std::filesystem::path> Download(const std::filesystem::path& dir, const std::string& format = "npz");
  void ClearImageCache();
  // The current frame's image of a camera (decoded now unless cached or prefetched); `problem` says why not.
  FrameImageResult Image(int view);

  // Persistence.
  bool saving() const { return !pending_.empty(); }
  size_t pending_writes() const { return pending_.size(); }
  void RetryPending();  // also run by a timer while writes are pending
  const std::string& last_message() const { return message_; }
  // Why the last edit or action (the methods above that return bool) was refused: its own frame and reason
  // ("place: frame 3 was submitted by alice and stays theirs"); empty when it was applied. A Save or Submit
  // that had to wait for the catalogue and was refused when written sets it too.
  const std::string& last_refusal() const { return refusal_; }

  // Internal, for the undo commands: applies points (and the detector-cleared flag) to a frame and writes them.
  struct PointChange {
    int view;
    int joint;
    std::array<float, 3> before, after;
  };
  void ApplyChanges(frame_id_t frame, const std::vector<PointChange>& changes, bool use_after,
                    std::optional<bool> detector_cleared, const std::string& action);
  void ApplyViewChoice(frame_id_t frame, int slot, int view);

 Q_SIGNALS:
  void frameChanged();   // another frame, or the frame's points or joints changed
  void framesChanged();  // statuses, claims or progress of the sequence changed
  void savingChanged(bool saving);
  void message(const QString& text);

 private:
  struct PendingWrite;
  int IndexOfFrame(frame_id_t frame) const;
  void LoadFrame(int index);
  void ClaimCurrent(std::optional<frame_id_t> release = std::nullopt);  // and release the frame left
  bool Editable(const char* what);
  bool Refuse(const std::string& why);                          // records and shows why; returns false
  void StoreRefused(frame_id_t frame, const std::string& why);  // a Save/Submit the catalogue refused
  bool UndoRedo(bool undo);
  void Enqueue(std::function<void(Catalog&)> write);
  void Say(const std::string& text);
  std::vector<FrameImage> ViewsOfSlots(int index) const;
  bool PushPointChanges(std::vector<PointChange> changes, std::optional<std::array<bool, 2>> cleared,
                        const std::string& action);
  bool StoreJoints(bool submit);
  // Check Label's kNotTriangulated findings over `joints`: joints placed in 2+ views but without a 3D joint.
  std::vector<LabelProblem> NotTriangulated(const Keypoints3dRow& joints) const;

  Catalog* catalog_;
  AnnotationModelOptions options_;
  SessionInfo session_;
  SequenceInfo sequence_;
  std::vector<std::string> unfinished_runs_;
  std::vector<CameraInfo> cameras_;
  PartialRig rig_;
  std::vector<TriangulationCamera> tri_cameras_;
  FrameTriangulationOptions triangulation_;
  std::vector<FrameInfo> frames_;
  std::unique_ptr<FrameImageStore> images_;
  std::vector<RecordingInfo> recordings_;
  int current_ = -1;
  FrameState state_;
  QUndoStack undo_;
  std::deque<std::function<void(Catalog&)>> pending_;
  QTimer retry_timer_;
  QTimer heartbeat_timer_;
  QTimer watch_timer_;  // other annotators' claims and submits reach the frame list (Catalog::ChangedElsewhere)
  std::string message_;
  std::string refusal_;
  bool refused_in_queue_ = false;  // a queued Save/Submit was refused while the queue drained
  std::string claim_error_;        // why the last claim could not be made (a busy catalogue); empty when it was
  // Fitted bone lengths of the sequence (median over hand_fits), per hand and bone; NaN when unfitted.
  std::array<std::array<double, kJointsPerHand>, 2> fitted_bone_m_{};
};

// The joint whose manual point, detection or reprojected 3D joint lies nearest to pixel (x, y) of a view,
// within radius_px; -1 when none.
int NearestJoint(const ViewPoints& view, const std::optional<Keypoints3dRow>& joints3d, const Camera& camera, double x,
                 double y, double radius_px);
// The epipolar line in `view` of pixel (x, y) of `other`: the ray sampled from 0.1 to 5 m and projected, so
// lens distortion bends it as the image does.
std::vector<std::array<double, 2>> EpipolarCurve(const Camera& view, const Camera& other, double x, double y);

}  // namespace handrig
