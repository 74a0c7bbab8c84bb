// The annotator's main window: the frame list with filters and progress, the six view slots with their
// view pickers, the joint list of both hands, the paper's buttons (Triangulation, Clear current, Clear Auto,
// Clear All, Check Label, Clear cache, Save, Submit, Download), Undo/Redo, shortcuts and a help dialog.
#pragma once

#include <QMainWindow>
#include <array>
#include <vector>

#include "annotator/annotation_model.h"
#include "annotator/view_widget.h"

class QAction;
class QComboBox;
class QLabel;
class QListWidget;
class QPushButton;
class QTreeWidget;
class QTreeWidgetItem;

namespace handrig {

// One shortcut: what it does and its key, as the help dialog lists it.
struct ShortcutInfo {
  QString action;
  QString keys;
};

class MainWindow : public QMainWindow {
  Q_OBJECT

 public:
  explicit MainWindow(AnnotationModel* model, QWidget* parent = nullptr);

  AnnotationModel* model() { return model_; }
  ViewWidget* view_widget(int slot) { return views_[slot]; }
  QComboBox* view_picker(int slot) { return pickers_[slot]; }
  QTreeWidget* joint_list() { return joints_; }
  QTreeWidget* frame_list() { return frames_; }
  QComboBox* frame_filter() { return filter_; }
  QListWidget* check_list() { return checks_; }
  QLabel* saving_label() { return saving_; }
  QPushButton* button(const QString& name);  // by its label ("Triangulation", "Submit", ...)
  int selected_joint() const { return selected_joint_; }
  int active_slot() const { return active_slot_; }
  const std::vector<ShortcutInfo>& shortcuts() const { return shortcuts_; }

  void SelectJoint(int joint);
  void ActivateSlot(int slot);
  void ShowHelp();
  void RunCheckLabel();  // fills the Check Label list
  void RefreshAll();     // frame list, views, joint list, status

 private:
  void BuildUi();
  void AddShortcut(const QString& action, const QKeySequence& keys, const std::function<void()>& f,
                   const QString& extra_keys = QString());
  void RefreshViews();
  void RefreshJoints();
  void RefreshFrames();     // the list, or (catalogue unreachable) a message: the list keeps what it showed
  void RefreshFrameList();
  void RefreshStatus();
  void Download();

  AnnotationModel* model_;
  std::array<ViewWidget*, kAnnotatorViews> views_{};
  std::array<QComboBox*, kAnnotatorViews> pickers_{};
  QTreeWidget* joints_ = nullptr;
  std::array<QTreeWidgetItem*, kFrameJoints> joint_items_{};
  QTreeWidget* frames_ = nullptr;
  QComboBox* filter_ = nullptr;
  QLabel* progress_ = nullptr;
  QLabel* frame_label_ = nullptr;
  QLabel* saving_ = nullptr;
  QLabel* claim_ = nullptr;
  QListWidget* checks_ = nullptr;
  std::vector<LabelProblem> problems_;
  std::vector<QPushButton*> buttons_;
  std::vector<ShortcutInfo> shortcuts_;
  int selected_joint_ = 0;
  int active_slot_ = 0;
  bool refreshing_ = false;
};

}  // namespace handrig
