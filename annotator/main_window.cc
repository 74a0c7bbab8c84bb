#include "annotator/main_window.h"

#include <QAction>
#include <QApplication>
#include <QComboBox>
#include <QDialog>
#include <QDialogButtonBox>
#include <QDockWidget>
#include <QFileDialog>
#include <QFontMetrics>
#include <QGridLayout>
#include <QHBoxLayout>
#include <QHeaderView>
#include <QLabel>
#include <QListWidget>
#include <QPushButton>
#include <QSplitter>
#include <QStatusBar>
#include <QTableWidget>
#include <QTreeWidget>
#include <QVBoxLayout>
#include <cmath>
#include <map>
#include <vector>

#include "capture/frame_images.h"
#include "core/error.h"

namespace handrig {

namespace {

// Column widths from the longest text each column shows, set once: a header that resizes to its contents
// lays out every row's text again whenever one changes, and the joint and frame lists change on every
// frame switch. The user may still drag them.
void FixColumns(QTreeWidget* tree, const std::vector<QString>& longest) {
  const QFontMetrics fm(tree->font());
  tree->header()->setSectionResizeMode(QHeaderView::Interactive);
  for (size_t c = 0; c < longest.size(); ++c)
    tree->header()->resizeSection(static_cast<int>(c), fm.horizontalAdvance(longest[c]) + 24);
}

}  // namespace

MainWindow::MainWindow(AnnotationModel* model, QWidget* parent) : QMainWindow(parent), model_(model) {
  BuildUi();
  connect(model_, &AnnotationModel::frameChanged, this, [this] {
    RefreshViews();
    RefreshJoints();
    RefreshStatus();
  });
  connect(model_, &AnnotationModel::framesChanged, this, [this] {
    RefreshFrames();
    RefreshStatus();
  });
  connect(model_, &AnnotationModel::savingChanged, this, [this](bool) { RefreshStatus(); });
  connect(model_, &AnnotationModel::message, this,
          [this](const QString& text) { statusBar()->showMessage(text, 8000); });
  RefreshAll();
}

QPushButton* MainWindow::button(const QString& name) {
  for (QPushButton* b : buttons_)
    if (b->text() == name) return b;
  return nullptr;
}

void MainWindow::AddShortcut(const QString& action, const QKeySequence& keys, const std::function<void()>& f,
                             const QString& extra_keys) {
  auto* a = new QAction(action, this);
  a->setShortcut(keys);
  a->setShortcutContext(Qt::WindowShortcut);
  connect(a, &QAction::triggered, this, f);
  addAction(a);
  QString shown = keys.toString(QKeySequence::NativeText);
  if (!extra_keys.isEmpty()) shown += ", " + extra_keys;
  shortcuts_.push_back({action, shown});
}

void MainWindow::BuildUi() {
  setWindowTitle(QString("handrig-annotate — %1 / %2 — %3")
                     .arg(QString::fromStdString(model_->session().name),
                          QString::fromStdString(model_->sequence().name),
                          QString::fromStdString(model_->options().annotator)));
  // Centre: six view slots, each with its picker.
  auto* centre = new QWidget;
  auto* grid = new QGridLayout(centre);
  grid->setContentsMargins(4, 4, 4, 4);
  grid->setSpacing(4);
  for (int s = 0; s < kAnnotatorViews; ++s) {
    auto* cell = new QWidget;
    auto* v = new QVBoxLayout(cell);
    v->setContentsMargins(0, 0, 0, 0);
    v->setSpacing(2);
    auto* picker = new QComboBox;
    picker->setObjectName(QString("view_picker_%1").arg(s + 1));
    for (const CameraInfo& c : model_->cameras()) picker->addItem(QString::fromStdString(c.name));
    picker->setToolTip("View picker: show another camera in this slot (kept for the frame)");
    auto* view = new ViewWidget(model_, s);
    view->setObjectName(QString("view_%1").arg(s + 1));
    v->addWidget(picker);
    v->addWidget(view, 1);
    grid->addWidget(cell, s / 3, s % 3);
    views_[s] = view;
    pickers_[s] = picker;
    connect(picker, qOverload<int>(&QComboBox::activated), this,
            [this, s](int camera) { model_->ChooseView(s, camera); });
    connect(view, &ViewWidget::activated, this, [this](int slot) { ActivateSlot(slot); });
    connect(view, &ViewWidget::jointPicked, this, [this](int j) { SelectJoint(j); });
  }
  setCentralWidget(centre);

  // Left: frames.
  auto* left = new QWidget;
  auto* lv = new QVBoxLayout(left);
  lv->setContentsMargins(4, 4, 4, 4);
  frame_label_ = new QLabel;
  frame_label_->setObjectName("frame_label");
  QFont bold = frame_label_->font();
  bold.setBold(true);
  frame_label_->setFont(bold);
  lv->addWidget(frame_label_);
  filter_ = new QComboBox;
  filter_->setObjectName("frame_filter");
  filter_->addItems({"needs review", "in progress", "submitted", "all"});
  filter_->setCurrentIndex(3);
  lv->addWidget(filter_);
  frames_ = new QTreeWidget;
  frames_->setObjectName("frame_list");
  frames_->setHeaderLabels({"frame", "state", "by"});
  frames_->setRootIsDecorated(false);
  frames_->setUniformRowHeights(true);
  FixColumns(frames_, {"00000000", "in progress by annotator", "annotator"});
  lv->addWidget(frames_, 1);
  progress_ = new QLabel;
  progress_->setObjectName("progress");
  progress_->setWordWrap(true);
  lv->addWidget(progress_);
  auto* ldock = new QDockWidget("Frames", this);
  ldock->setObjectName("frames_dock");
  ldock->setFeatures(QDockWidget::NoDockWidgetFeatures);
  ldock->setWidget(left);
  addDockWidget(Qt::LeftDockWidgetArea, ldock);
  connect(filter_, qOverload<int>(&QComboBox::currentIndexChanged), this, [this](int) { RefreshFrames(); });
  connect(frames_, &QTreeWidget::itemActivated, this,
          [this](QTreeWidgetItem* item, int) { model_->GoToFrame(item->data(0, Qt::UserRole).toInt()); });
  connect(frames_, &QTreeWidget::itemClicked, this, [this](QTreeWidgetItem* item, int) {
    if (!refreshing_) model_->GoToFrame(item->data(0, Qt::UserRole).toInt());
  });

  // Right: joints, buttons, Check Label findings.
  auto* right = new QWidget;
  auto* rv = new QVBoxLayout(right);
  rv->setContentsMargins(4, 4, 4, 4);
  joints_ = new QTreeWidget;
  joints_->setObjectName("joint_list");
  joints_->setHeaderLabels({"joint", "state", "err px", "views"});
  joints_->setUniformRowHeights(true);
  joints_->setIndentation(10);
  for (int h = 0; h < 2; ++h) {
    auto* hand = new QTreeWidgetItem(joints_, {h == 0 ? "left hand" : "right hand"});
    hand->setForeground(0, HandColour(h).darker(130));
    hand->setFlags(Qt::ItemIsEnabled);
    for (int j = 0; j < kJointsPerHand; ++j) {
      auto* item = new QTreeWidgetItem(hand, {QString::fromUtf8(JointShortName(static_cast<Joint>(j)).data(),
                                                                JointShortName(static_cast<Joint>(j)).size())});
      item->setData(0, Qt::UserRole, h * kJointsPerHand + j);
      joint_items_[h * kJointsPerHand + j] = item;
    }
    hand->setExpanded(true);
  }
  FixColumns(joints_, {"left hand", "manual, triangulated ⚠", "err px", "10m 10d"});
  rv->addWidget(joints_, 3);
  connect(joints_, &QTreeWidget::currentItemChanged, this, [this](QTreeWidgetItem* item, QTreeWidgetItem*) {
    if (refreshing_ || !item || !item->parent()) return;
    SelectJoint(item->data(0, Qt::UserRole).toInt());
  });

  auto* buttons = new QGridLayout;
  buttons->setSpacing(3);
  auto add_button = [&](const QString& name, const QString& tip, int row, int col, const std::function<void()>& f) {
    auto* b = new QPushButton(name);
    b->setToolTip(tip);
    b->setFocusPolicy(Qt::NoFocus);
    connect(b, &QPushButton::clicked, this, f);
    buttons->addWidget(b, row, col);
    buttons_.push_back(b);
  };
  add_button("Triangulation", "Triangulate the frame's joints again from manual points and trusted detections (T)", 0,
             0, [this] { model_->Triangulate(); });
  add_button("Check Label", "Bone lengths, reprojection errors, left/right, outside the image (C)", 0, 1,
             [this] { RunCheckLabel(); });
  add_button("Clear current", "Remove the selected joint's manual points in this frame", 1, 0,
             [this] { model_->ClearCurrent(selected_joint_); });
  add_button("Clear Auto", "Stop using the detector's points of this frame (rows stay stored)", 1, 1,
             [this] { model_->ClearAuto(); });
  add_button("Clear All", "Remove every manual point and mark of this frame", 2, 0, [this] { model_->ClearAll(); });
  add_button("Clear cache", "Drop the decoded images", 2, 1, [this] { model_->ClearImageCache(); });
  add_button("Undo", "Undo the last edit (Ctrl+Z)", 3, 0, [this] { model_->Undo(); });
  add_button("Redo", "Redo (Ctrl+Shift+Z)", 3, 1, [this] { model_->Redo(); });
  add_button("Save", "Store the frame's joints as annotated; it stays in progress (Ctrl+S)", 4, 0,
             [this] { model_->Save(); });
  add_button("Submit", "Store the joints, mark the frame submitted and clear needs-review (Ctrl+Return)", 4, 1,
             [this] { model_->Submit(); });
  add_button("Download", "Export the sequence's annotations and joints (JSON/NPZ)", 5, 0, [this] { Download(); });
  add_button("Help", "Every shortcut (F1)", 5, 1, [this] { ShowHelp(); });
  rv->addLayout(buttons);
  auto* checks_label = new QLabel("Check Label");
  checks_label->setFont(bold);
  rv->addWidget(checks_label);
  checks_ = new QListWidget;
  checks_->setObjectName("check_list");
  rv->addWidget(checks_, 1);
  connect(checks_, &QListWidget::currentRowChanged, this, [this](int row) {
    if (row < 0 || row >= static_cast<int>(problems_.size())) return;
    const LabelProblem& p = problems_[row];
    SelectJoint(p.joint);
    if (p.view >= 0)
      for (int s = 0; s < kAnnotatorViews; ++s)
        if (model_->frame().slots[s] == p.view) ActivateSlot(s);
  });
  auto* rdock = new QDockWidget("Joints", this);
  rdock->setObjectName("joints_dock");
  rdock->setFeatures(QDockWidget::NoDockWidgetFeatures);
  rdock->setWidget(right);
  right->setMinimumWidth(340);
  addDockWidget(Qt::RightDockWidgetArea, rdock);

  saving_ = new QLabel;
  saving_->setObjectName("saving");
  claim_ = new QLabel;
  claim_->setObjectName("claim");
  statusBar()->addPermanentWidget(claim_);
  statusBar()->addPermanentWidget(saving_);

  connect(model_->undo_stack(), &QUndoStack::indexChanged, this, [this](int) { RefreshStatus(); });

  // Shortcuts (every one is listed by the help dialog).
  AddShortcut("Next frame", QKeySequence(Qt::Key_D), [this] { model_->NextFrame(); });
  AddShortcut("Previous frame", QKeySequence(Qt::Key_A), [this] { model_->PreviousFrame(); });
  AddShortcut("Next frame needing review", QKeySequence(Qt::Key_N), [this] {
    const int i = model_->NextNeedingReview();
    if (i >= 0) model_->GoToFrame(i);
  });
  AddShortcut("Next joint", QKeySequence(Qt::Key_S), [this] { SelectJoint((selected_joint_ + 1) % kFrameJoints); });
  AddShortcut("Previous joint", QKeySequence(Qt::Key_W),
              [this] { SelectJoint((selected_joint_ + kFrameJoints - 1) % kFrameJoints); });
  AddShortcut("Same joint, other hand", QKeySequence(Qt::Key_H),
              [this] { SelectJoint(OtherHandJoint(selected_joint_)); });
  AddShortcut("Next view", QKeySequence(Qt::Key_V), [this] { ActivateSlot((active_slot_ + 1) % kAnnotatorViews); });
  AddShortcut("Undo", QKeySequence::Undo, [this] { model_->Undo(); });
  AddShortcut("Redo", QKeySequence(Qt::CTRL | Qt::SHIFT | Qt::Key_Z), [this] { model_->Redo(); });
  AddShortcut("Triangulation", QKeySequence(Qt::Key_T), [this] { model_->Triangulate(); });
  AddShortcut("Check Label", QKeySequence(Qt::Key_C), [this] { RunCheckLabel(); });
  AddShortcut("Mark selected joint occluded in the active view", QKeySequence(Qt::Key_O), [this] {
    const int view = model_->frame().slots[active_slot_];
    if (view >= 0) model_->MarkOccluded(view, selected_joint_);
  });
  AddShortcut("Delete selected joint's point in the active view", QKeySequence(Qt::Key_Delete), [this] {
    const int view = model_->frame().slots[active_slot_];
    if (view >= 0) model_->DeletePoint(view, selected_joint_);
  });
  AddShortcut("Fit the active view to the hands", QKeySequence(Qt::Key_F),
              [this] { views_[active_slot_]->FitToHands(); });
  AddShortcut("Whole image in the active view", QKeySequence(Qt::Key_0), [this] { views_[active_slot_]->ResetZoom(); });
  AddShortcut("Save", QKeySequence(Qt::CTRL | Qt::Key_S), [this] { model_->Save(); });
  AddShortcut("Submit", QKeySequence(Qt::CTRL | Qt::Key_Return), [this] { model_->Submit(); });
  AddShortcut("Help", QKeySequence(Qt::Key_F1), [this] { ShowHelp(); });
  shortcuts_.push_back({"Place or move the selected joint", "left click / drag in a view"});
  shortcuts_.push_back({"Pick the nearest joint", "Shift + left click"});
  shortcuts_.push_back({"Delete the nearest manual point", "right click"});
  shortcuts_.push_back({"Pan", "middle or right drag"});
  shortcuts_.push_back({"Zoom", "mouse wheel"});
}

void MainWindow::ShowHelp() {
  QDialog dialog(this);
  dialog.setObjectName("help_dialog");
  dialog.setWindowTitle("handrig-annotate shortcuts");
  auto* layout = new QVBoxLayout(&dialog);
  auto* table = new QTableWidget(static_cast<int>(shortcuts_.size()), 2);
  table->setObjectName("shortcut_table");
  table->setHorizontalHeaderLabels({"action", "keys"});
  for (size_t i = 0; i < shortcuts_.size(); ++i) {
    table->setItem(static_cast<int>(i), 0, new QTableWidgetItem(shortcuts_[i].action));
    table->setItem(static_cast<int>(i), 1, new QTableWidgetItem(shortcuts_[i].keys));
  }
  table->horizontalHeader()->setSectionResizeMode(QHeaderView::ResizeToContents);
  table->verticalHeader()->hide();
  layout->addWidget(table);
  auto* ok = new QDialogButtonBox(QDialogButtonBox::Close);
  connect(ok, &QDialogButtonBox::rejected, &dialog, &QDialog::reject);
  layout->addWidget(ok);
  dialog.resize(520, 560);
  dialog.exec();
}

void MainWindow::SelectJoint(int joint) {
  selected_joint_ = joint;
  for (ViewWidget* v : views_) v->SetSelectedJoint(joint);
  refreshing_ = true;
  joints_->setCurrentItem(joint_items_[joint]);
  refreshing_ = false;
}

void MainWindow::ActivateSlot(int slot) {
  active_slot_ = slot;
  for (ViewWidget* v : views_) v->SetActive(v->slot() == slot);
}

void MainWindow::RefreshAll() {
  RefreshFrames();
  RefreshViews();
  RefreshJoints();
  RefreshStatus();
  ActivateSlot(active_slot_);
  SelectJoint(selected_joint_);
}

void MainWindow::RefreshViews() {
  if (model_->current() < 0) return;
  const FrameState& f = model_->frame();
  for (int s = 0; s < kAnnotatorViews; ++s) {
    const int view = f.slots[s];
    pickers_[s]->blockSignals(true);
    pickers_[s]->setCurrentIndex(view);
    pickers_[s]->blockSignals(false);
    if (view < 0) {
      FrameImageResult none;
      none.problem = "no camera";
      views_[s]->SetView(-1, none);
      continue;
    }
    if (views_[s]->view() != view || f.info.index != views_[s]->property("frame").toLongLong() ||
        views_[s]->property("frame_id").toLongLong() != f.info.id.value) {
      views_[s]->setProperty("frame", QVariant::fromValue<qlonglong>(f.info.index));
      views_[s]->setProperty("frame_id", QVariant::fromValue<qlonglong>(f.info.id.value));
      views_[s]->SetView(view, model_->Image(view));
    } else {
      views_[s]->UpdateOverlays();
    }
  }
}

void MainWindow::RefreshJoints() {
  if (model_->current() < 0) return;
  const FrameState& f = model_->frame();
  const int active_view = f.slots[active_slot_];
  const double min_conf = model_->min_confidence();
  for (int j = 0; j < kFrameJoints; ++j) {
    int manual = 0, detected = 0, occluded = 0, cleared = 0;
    for (const ViewPoints& v : f.views) {
      const PointState s = v.State(j, min_conf);
      manual += s == PointState::kManual;
      detected += s == PointState::kDetected;
      occluded += s == PointState::kOccluded;
      cleared += s == PointState::kCleared;
    }
    QString state;
    const bool triangulated = f.joints3d && std::isfinite(f.joints3d->joints[j * 5]);
    if (active_view >= 0 && f.views[active_view].State(j, min_conf) == PointState::kOccluded)
      state = "occluded";
    else if (manual > 0)
      state = triangulated ? "manual, triangulated" : "manual";
    else if (triangulated)
      state = "triangulated";
    else if (detected > 0)
      state = "detected";
    else if (occluded > 0)
      state = "occluded";
    else if (cleared > 0)
      state = "cleared (Clear Auto)";
    else
      state = "missing";
    if (triangulated && (f.joints3d->flags[j] & kJointNeedsReview)) state += " ⚠";
    QTreeWidgetItem* item = joint_items_[j];
    const QString error = triangulated ? QString::number(f.joints3d->joints[j * 5 + 3], 'f', 1) : QString("–");
    const QString views = QString("%1m %2d").arg(manual).arg(detected);
    if (item->text(1) != state) item->setText(1, state);
    if (item->text(2) != error) item->setText(2, error);
    if (item->text(3) != views) item->setText(3, views);
    QColor c = state.startsWith("missing")    ? QColor(170, 60, 60)
               : state.startsWith("manual")   ? QColor(30, 120, 30)
               : state.startsWith("occluded") ? QColor(120, 100, 40)
               : state.startsWith("cleared")  ? QColor(110, 110, 140)
                                              : QColor(40, 40, 40);
    if (item->foreground(1).color() != c) item->setForeground(1, c);
  }
}

void MainWindow::RefreshFrames() {
  try {
    RefreshFrameList();
  } catch (const InputError& e) {
    refreshing_ = false;
    statusBar()->showMessage(QString::fromStdString(std::string("frame list not updated: ") + e.what()), 8000);
  }
}

void MainWindow::RefreshFrameList() {
  refreshing_ = true;
  const auto statuses = model_->Statuses();
  const auto claims = model_->Claims();
  std::map<int64_t, FrameStatus> status_of;
  for (const auto& s : statuses) status_of[s.frame.value] = s;
  std::map<int64_t, FrameClaim> claim_of;
  for (const auto& c : claims) claim_of[c.frame.value] = c;
  const auto frames = model_->catalog().Frames(model_->sequence().id);
  if (frames_->topLevelItemCount() != static_cast<int>(frames.size())) {
    frames_->clear();
    for (size_t i = 0; i < frames.size(); ++i) {
      auto* item = new QTreeWidgetItem(frames_);
      item->setData(0, Qt::UserRole, static_cast<int>(i));
    }
  }
  const int filter = filter_->currentIndex();
  for (size_t i = 0; i < frames.size(); ++i) {
    QTreeWidgetItem* item = frames_->topLevelItem(static_cast<int>(i));
    const auto st = status_of.find(frames[i].id.value);
    const auto cl = claim_of.find(frames[i].id.value);
    const AnnotationState state = st == status_of.end() ? AnnotationState::kNone : st->second.state;
    QString text, by;
    if (state == AnnotationState::kSubmitted)
      text = "submitted", by = QString::fromStdString(st->second.annotator);
    else if (cl != claim_of.end() && cl->second.annotator != model_->options().annotator)
      text = "in progress by " + QString::fromStdString(cl->second.annotator),
      by = QString::fromStdString(cl->second.annotator);
    else if (state == AnnotationState::kInProgress)
      text = "in progress", by = QString::fromStdString(st->second.annotator);
    else if (frames[i].needs_review)
      text = "needs review";
    else
      text = "ok";
    // Only what changed is set: every frame switch refreshes the list, and each change of an item makes the
    // tree do work (a long take has thousands of rows).
    const QString index = QString::number(frames[i].index);
    if (item->text(0) != index) item->setText(0, index);
    if (item->text(1) != text) item->setText(1, text);
    if (item->text(2) != by) item->setText(2, by);
    const QColor colour = state == AnnotationState::kSubmitted ? QColor(30, 130, 30)
                          : text.startsWith("in progress")     ? QColor(170, 110, 0)
                          : frames[i].needs_review             ? QColor(190, 40, 40)
                                                               : QColor(90, 90, 90);
    if (item->foreground(1).color() != colour) item->setForeground(1, colour);
    bool shown = true;
    if (filter == 0) shown = frames[i].needs_review && state != AnnotationState::kSubmitted;
    if (filter == 1) shown = text.startsWith("in progress");
    if (filter == 2) shown = state == AnnotationState::kSubmitted;
    const bool hidden = !shown && static_cast<int>(i) != model_->current();
    if (item->isHidden() != hidden) item->setHidden(hidden);
  }
  if (model_->current() >= 0 && model_->current() < frames_->topLevelItemCount())
    frames_->setCurrentItem(frames_->topLevelItem(model_->current()));
  const AnnotationProgress seq = model_->SequenceProgress();
  const AnnotationProgress ses = model_->SessionProgress();
  progress_->setText(QString("sequence: %1 submitted / %2 needing review (%3 left)\nsession: %4 submitted / %5 needing "
                             "review (%6 frames)")
                         .arg(seq.submitted)
                         .arg(seq.to_review)
                         .arg(seq.to_review - seq.submitted)
                         .arg(ses.submitted)
                         .arg(ses.to_review)
                         .arg(ses.frames));
  refreshing_ = false;
}

void MainWindow::RefreshStatus() {
  if (model_->current() < 0) return;
  const FrameState& f = model_->frame();
  QString label = QString("frame %1 / %2").arg(f.info.index).arg(model_->frames().back().index);
  label += f.status.state == AnnotationState::kNone ? QString("  ·  not annotated")
                                                    : QString("  ·  %1").arg(ToString(f.status.state));
  if (f.info.needs_review) label += "  ·  needs review";
  if (f.status.detector_cleared) label += "  ·  detector cleared";
  frame_label_->setText(label);
  if (model_->saving()) {
    saving_->setText(QString("saving… (%1 waiting)").arg(model_->pending_writes()));
    saving_->setStyleSheet("color: #b36b00; font-weight: bold;");
  } else {
    saving_->setText("all edits saved");
    saving_->setStyleSheet("color: #2a7a2a;");
  }
  if (f.claim && f.claim->submitted)
    claim_->setText("submitted by " + QString::fromStdString(f.claim->annotator) + " (read only)");
  else if (f.claim && f.claim->annotator != model_->options().annotator)
    claim_->setText("in progress by " + QString::fromStdString(f.claim->annotator) + " (read only)");
  else
    claim_->setText("claimed by " + QString::fromStdString(model_->options().annotator));
}

void MainWindow::RunCheckLabel() {
  problems_ = model_->CheckLabel();
  checks_->clear();
  for (const LabelProblem& p : problems_) checks_->addItem(QString::fromStdString(p.message));
  if (problems_.empty()) checks_->addItem(model_->frame().joints3d ? "no problems found" : "not triangulated yet");
}

void MainWindow::Download() {
  const QString dir = QFileDialog::getExistingDirectory(this, "Download annotations into");
  if (dir.isEmpty()) return;
  try {
    model_->Download(dir.toStdString());
  } catch (const InputError& e) {
    statusBar()->showMessage(e.what(), 10000);
  }
}

}  // namespace handrig
