// The main window driven by QTest under QT_QPA_PLATFORM=offscreen: clicks and drags in a view become edits,
// shortcuts, the view picker, the help dialog, the saving state, and the pixels of a screenshot.
#include <sqlite3.h>

#include <QComboBox>
#include <QLabel>
#include <QListWidget>
#include <QPushButton>
#include <QTest>
#include <QTreeWidget>
#include <QWheelEvent>
#include <algorithm>
#include <cmath>
#include <vector>

#include "annotator/annotation_model.h"
#include "annotator/main_window.h"
#include "capture/frame_images.h"
#include "core/catalog_annotation.h"
#include "tests/annotator/annotator_fixture.h"

namespace handrig {
namespace {

using test::TempDir;
namespace fs = std::filesystem;

AnnotationModelOptions Options() {
  AnnotationModelOptions o;
  o.session = "ann";
  o.annotator = "alice";
  o.save_wait_ms = 20;
  o.retry_ms = 20;
  return o;
}

struct Window {
  explicit Window(const fs::path& db) : catalog(db, OpenMode::kReadWrite), model(&catalog, Options()) {
    model.GoToFrame(1);
    window = std::make_unique<MainWindow>(&model);
    window->resize(1600, 1000);
    window->show();
    REQUIRE(QTest::qWaitForWindowExposed(window.get()));
  }
  Catalog catalog;
  AnnotationModel model;
  std::unique_ptr<MainWindow> window;
};

TEST_CASE("a click in a view places the selected joint there, a drag moves it, a right click deletes it",
          "[annotator][window]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  const int joint = FrameIndex(Hand::kRight, Joint::kMiddlePip);
  w.window->SelectJoint(joint);
  CHECK(w.window->joint_list()->currentItem()->data(0, Qt::UserRole).toInt() == joint);
  ViewWidget* view = w.window->view_widget(2);
  const int cam = view->view();
  REQUIRE(cam == w.model.frame().slots[2]);
  // Somewhere inside the view (it starts fitted to the hands).
  const QPointF centre = view->ToImage(QPointF(view->width() / 2.0, view->height() / 2.0));
  const QPointF target_image(std::round(centre.x()), std::round(centre.y()));
  const QPointF moved_image = target_image + QPointF(15, 10);
  const QPoint click = view->ToWidget(target_image.x(), target_image.y()).toPoint();
  QTest::mouseClick(view, Qt::LeftButton, Qt::NoModifier, click);
  const auto& manual = w.model.frame().views[cam].manual;
  REQUIRE(std::isfinite(manual[joint * 3]));
  CHECK(std::abs(manual[joint * 3] - target_image.x()) < 1.0 / view->zoom() + 0.01);
  CHECK(std::abs(manual[joint * 3 + 1] - target_image.y()) < 1.0 / view->zoom() + 0.01);
  // Drag to another place: one edit at the release point.
  const QPoint to = view->ToWidget(moved_image.x(), moved_image.y()).toPoint();
  QTest::mousePress(view, Qt::LeftButton, Qt::NoModifier, click);
  QMouseEvent move(QEvent::MouseMove, QPointF(to), view->mapToGlobal(QPointF(to)), Qt::NoButton, Qt::LeftButton,
                   Qt::NoModifier);
  QApplication::sendEvent(view, &move);
  QTest::mouseRelease(view, Qt::LeftButton, Qt::NoModifier, to);
  CHECK(std::abs(manual[joint * 3] - moved_image.x()) < 1.0 / view->zoom() + 0.01);
  CHECK(w.model.undo_stack()->count() == 2);
  const auto rows = w.catalog.Keypoints2dOfFrame(w.model.frame().info.id, KeypointSource::kManual);
  REQUIRE(rows.size() == 1);
  CHECK(std::abs(rows[0].points[joint * 3] - moved_image.x()) < 1.0 / view->zoom() + 0.01);
  // Right click on it deletes it.
  QTest::mouseClick(view, Qt::RightButton, Qt::NoModifier, to);
  CHECK(std::isnan(manual[joint * 3]));
  // Ctrl+Z brings it back, Ctrl+Shift+Z removes it again.
  QTest::keyClick(w.window.get(), Qt::Key_Z, Qt::ControlModifier);
  CHECK(std::isfinite(w.model.frame().views[cam].manual[joint * 3]));
  QTest::keyClick(w.window.get(), Qt::Key_Z, Qt::ControlModifier | Qt::ShiftModifier);
  CHECK(std::isnan(w.model.frame().views[cam].manual[joint * 3]));
}

TEST_CASE("shortcuts: frames, joints, views, triangulate, occluded, submit, the help dialog lists them",
          "[annotator][window][shortcuts]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  QTest::keyClick(w.window.get(), Qt::Key_D);
  CHECK(w.model.current() == 2);
  QTest::keyClick(w.window.get(), Qt::Key_A);
  CHECK(w.model.current() == 1);
  const int j0 = w.window->selected_joint();
  QTest::keyClick(w.window.get(), Qt::Key_S);
  CHECK(w.window->selected_joint() == j0 + 1);
  QTest::keyClick(w.window.get(), Qt::Key_W);
  CHECK(w.window->selected_joint() == j0);
  QTest::keyClick(w.window.get(), Qt::Key_H);
  CHECK(w.window->selected_joint() == OtherHandJoint(j0));
  QTest::keyClick(w.window.get(), Qt::Key_V);
  CHECK(w.window->active_slot() == 1);
  QTest::keyClick(w.window.get(), Qt::Key_O);
  const int view = w.model.frame().slots[1];
  CHECK(w.model.frame().views[view].State(w.window->selected_joint(), w.model.min_confidence()) ==
        PointState::kOccluded);
  QTest::keyClick(w.window.get(), Qt::Key_T);
  CHECK(w.model.frame().triangulated_since_edit);
  QTest::keyClick(w.window.get(), Qt::Key_Return, Qt::ControlModifier);
  CHECK(w.model.frame().status.state == AnnotationState::kSubmitted);
  CHECK(w.window->frame_list()->topLevelItem(1)->text(1) == "submitted");
  // Every shortcut has an entry; the frequent actions the issue names are there.
  std::vector<QString> names;
  for (const auto& s : w.window->shortcuts()) names.push_back(s.action);
  for (const char* must : {"Next frame", "Previous frame", "Next joint", "Previous joint", "Next view", "Undo", "Redo",
                           "Triangulation", "Submit", "Next frame needing review"})
    CHECK(std::find(names.begin(), names.end(), QString(must)) != names.end());
  for (const auto& s : w.window->shortcuts()) CHECK_FALSE(s.keys.isEmpty());
}

TEST_CASE("the view picker swaps a camera into a slot and the window shows it", "[annotator][window][views]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  const auto& slots = w.model.frame().slots;
  int unused = -1;
  for (size_t c = 0; c < w.model.cameras().size(); ++c)
    if (std::find(slots.begin(), slots.end(), static_cast<int>(c)) == slots.end()) unused = static_cast<int>(c);
  REQUIRE(unused >= 0);
  QComboBox* picker = w.window->view_picker(4);
  CHECK(picker->currentIndex() == slots[4]);
  picker->setCurrentIndex(unused);
  Q_EMIT picker->activated(unused);
  CHECK(w.window->view_widget(4)->view() == unused);
  const auto choices = ViewChoicesOfFrame(w.catalog, w.model.frame().info.id);
  REQUIRE(choices.size() == 1);
  CHECK(choices[0].slot == 5);
  CHECK(choices[0].camera == w.model.cameras()[unused].id);
}

TEST_CASE("the status bar shows 'saving…' while the catalogue is busy", "[annotator][window][busy]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  Window w(db);
  sqlite3* other = nullptr;
  REQUIRE(sqlite3_open(db.c_str(), &other) == SQLITE_OK);
  REQUIRE(sqlite3_exec(other, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) == SQLITE_OK);
  REQUIRE(w.model.PlacePoint(w.model.frame().slots[0], 4, 50, 50));
  CHECK(w.window->saving_label()->text().startsWith("saving"));
  REQUIRE(sqlite3_exec(other, "COMMIT", nullptr, nullptr, nullptr) == SQLITE_OK);
  sqlite3_close(other);
  QTRY_VERIFY_WITH_TIMEOUT(!w.model.saving(), 5000);
  CHECK(w.window->saving_label()->text() == "all edits saved");
}

TEST_CASE("Check Label lists the failing joints and selecting one selects the joint", "[annotator][window][check]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  const int view = w.model.frame().slots[0];
  REQUIRE(w.model.PlacePoint(view, 10, -30, 20));  // outside the image
  QTest::mouseClick(w.window->button("Triangulation"), Qt::LeftButton);
  QTest::mouseClick(w.window->button("Check Label"), Qt::LeftButton);
  QListWidget* list = w.window->check_list();
  int row = -1;
  for (int i = 0; i < list->count(); ++i)
    if (list->item(i)->text().contains("outside the image")) row = i;
  REQUIRE(row >= 0);
  list->setCurrentRow(row);
  CHECK(w.window->selected_joint() == 10);
  CHECK(w.window->active_slot() == 0);
}

QString JointState(MainWindow& w, int joint) {
  return w.joint_list()->topLevelItem(joint / kJointsPerHand)->child(joint % kJointsPerHand)->text(1);
}

TEST_CASE("the joint list tells an occluded joint from one Clear Auto cleared, also after reopening",
          "[annotator][window][clear]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  int hidden = -1, other = -1;
  for (int round = 0; round < 2; ++round) {
    INFO("round " << round);
    Window w(db);
    const int view = w.model.frame().slots[0];
    w.window->ActivateSlot(0);
    if (round == 0) {
      for (int j = 0; j < kFrameJoints; ++j) {
        if (w.model.frame().views[view].State(j, w.model.min_confidence()) == PointState::kMissing) continue;
        if (hidden < 0)
          hidden = j;
        else if (other < 0)
          other = j;
      }
      REQUIRE(other >= 0);
      REQUIRE(w.model.MarkOccluded(view, hidden));
      REQUIRE(w.model.ClearAuto());
      REQUIRE(w.model.Save());  // the joints again without the detector, stored
    }
    w.window->RefreshAll();
    CHECK(JointState(*w.window, hidden) == "occluded");
    CHECK(JointState(*w.window, other) == "cleared (Clear Auto)");
  }
}

// Smooth colours (periods of hundreds of pixels): what a view shows at any zoom can be compared with the
// formula at the image point under each screen pixel.
cv::Vec3b Smooth(double x, double y) {
  auto v = [](double a) { return static_cast<uint8_t>(std::clamp(std::lround(128 + 100 * std::sin(a)), 0L, 255L)); };
  return {v(x / 150), v(y / 120 + 1), v((x + y) / 200 + 2)};
}

TEST_CASE("a view shows the footage where it is at any zoom, drawn small from the reduced copies",
          "[annotator][window][zoom]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  ViewWidget* view = w.window->view_widget(0);
  // A 3840x2160 image (as from 4K footage) with the store's reduced copies.
  FrameImageResult big;
  big.image.create(2160, 3840, CV_8UC3);
  for (int y = 0; y < big.image.rows; ++y)
    for (int x = 0; x < big.image.cols; ++x) big.image.at<cv::Vec3b>(y, x) = Smooth(x, y);
  big.reduced = ReducedCopies(big.image, 240);
  REQUIRE(big.reduced.size() == 3);
  view->SetView(view->view(), big);
  view->ResetZoom();
  // Whole image (about 0.1x: drawn from the copy reduced by 8), a middle zoom (from the full image) and
  // magnified (nearest pixels of the full image).
  for (int wheel : {0, 9, 14}) {
    if (wheel > 0) {
      const QPointF at(view->width() / 2.0, view->height() / 2.0);
      QWheelEvent e(at, view->mapToGlobal(at), QPoint(), QPoint(0, 120 * wheel), Qt::NoButton, Qt::NoModifier,
                    Qt::NoScrollPhase, false);
      QApplication::sendEvent(view, &e);
    }
    INFO("zoom " << view->zoom());
    const QImage shot = view->grab().toImage().convertToFormat(QImage::Format_RGB32);
    std::vector<int> diffs;
    for (int y = 20; y < shot.height(); y += 3)
      for (int x = 0; x < shot.width(); x += 3) {
        const QPointF ip = view->ToImage(QPointF(x + 0.5, y + 0.5));
        if (ip.x() < 2 || ip.y() < 2 || ip.x() > big.image.cols - 3 || ip.y() > big.image.rows - 3) continue;
        const cv::Vec3b want = Smooth(std::round(ip.x()), std::round(ip.y()));
        const QColor got = shot.pixelColor(x, y);
        diffs.push_back(
            std::max({std::abs(got.blue() - want[0]), std::abs(got.green() - want[1]), std::abs(got.red() - want[2])}));
      }
    REQUIRE(diffs.size() > 1000);
    std::sort(diffs.begin(), diffs.end());
    // Overlays (markers, lines) cover a few percent of the view; everywhere else the footage is where it
    // belongs, within rounding and resampling.
    CHECK(diffs[diffs.size() / 2] <= 4);
    CHECK(diffs[diffs.size() * 9 / 10] <= 10);
  }
  CHECK(view->zoom() > 1);
}

TEST_CASE("a screenshot shows the six views with footage and overlays, and the joint list",
          "[annotator][window][screenshot]") {
  test::EnsureQtApp();
  TempDir dir;
  Window w(test::CopyCatalog(dir));
  w.model.Triangulate();
  w.window->SelectJoint(FrameIndex(Hand::kLeft, Joint::kIndexTip));
  QApplication::processEvents();
  const QImage shot = w.window->grab().toImage().convertToFormat(QImage::Format_RGB32);
  REQUIRE(shot.width() == w.window->width());
  for (int s = 0; s < kAnnotatorViews; ++s) {
    ViewWidget* v = w.window->view_widget(s);
    const QRect r(v->mapTo(w.window.get(), QPoint(0, 0)), v->size());
    INFO("slot " << s);
    // Footage: the synthetic background grey (0.18 -> ~46 after gamma-free 8 bit) fills most of the view...
    int varied = 0;
    for (int y = r.top() + 30; y < r.bottom(); y += 7)
      for (int x = r.left() + 5; x < r.right(); x += 7) varied += shot.pixelColor(x, y).value() > 30;
    CHECK(varied > 100);
    // ... and both hands' overlays are drawn in their colours, which the footage itself does not contain.
    const cv::Mat footage = w.model.Image(v->view()).image;
    REQUIRE_FALSE(footage.empty());
    for (int h = 0; h < 2; ++h) {
      const QColor want = HandColour(h);
      auto near = [&](int r, int g, int b) {
        return std::abs(r - want.red()) < 40 && std::abs(g - want.green()) < 40 && std::abs(b - want.blue()) < 40;
      };
      int in_view = 0, in_footage = 0;
      for (int y = r.top() + 20; y <= r.bottom(); ++y)
        for (int x = r.left(); x <= r.right(); ++x) {
          const QColor c = shot.pixelColor(x, y);
          in_view += near(c.red(), c.green(), c.blue());
        }
      for (int y = 0; y < footage.rows; ++y)
        for (int x = 0; x < footage.cols; ++x) {
          const int g = footage.channels() == 1 ? footage.at<uint8_t>(y, x) : -1;
          const cv::Vec3b c = footage.channels() == 3 ? footage.at<cv::Vec3b>(y, x) : cv::Vec3b(g, g, g);
          in_footage += near(c[2], c[1], c[0]);
        }
      INFO("hand " << h);
      CHECK(in_view > 15);
      CHECK(in_footage < 5);
    }
  }
  // The joint list holds 2 x 21 joints with a state each.
  QTreeWidget* joints = w.window->joint_list();
  REQUIRE(joints->topLevelItemCount() == 2);
  for (int h = 0; h < 2; ++h) {
    REQUIRE(joints->topLevelItem(h)->childCount() == kJointsPerHand);
    for (int j = 0; j < kJointsPerHand; ++j) CHECK_FALSE(joints->topLevelItem(h)->child(j)->text(1).isEmpty());
  }
  CHECK(joints->topLevelItem(0)->child(0)->text(0) == "wrist");
  const QRect jr(joints->mapTo(w.window.get(), QPoint(0, 0)), joints->size());
  int dark = 0;
  for (int y = jr.top(); y < jr.bottom(); ++y)
    for (int x = jr.left(); x < jr.right(); ++x) dark += shot.pixelColor(x, y).value() < 100;
  CHECK(dark > 500);  // text is drawn
}

TEST_CASE("another annotator's claim and submit show in the frame list within a second", "[annotator][window][live]") {
  test::EnsureQtApp();
  TempDir dir;
  const fs::path db = test::CopyCatalog(dir);
  Window w(db);
  auto* list = w.window->findChild<QTreeWidget*>("frame_list");
  REQUIRE(list);
  // Frame 3 (list row 3: the list shows every frame by default) claimed by bob on his PC: his own connection.
  Catalog bob(db, OpenMode::kReadWrite);
  const auto frames = bob.Frames(bob.Sequences()[0].id);
  REQUIRE(frames.size() > 3);
  auto shows = [&](const QString& text) {
    for (int waited = 0; waited < 1000; waited += 20) {
      if (list->topLevelItem(3)->text(1) == text) return true;
      QTest::qWait(20);
    }
    return false;
  };
  CHECK_FALSE(list->topLevelItem(3)->text(1).startsWith("in progress"));
  REQUIRE(ClaimFrame(bob, frames[3].id, "bob", 60).annotator == "bob");
  CHECK(shows("in progress by bob"));
  FrameStatus status;
  status.frame = frames[3].id;
  status.state = AnnotationState::kSubmitted;
  status.annotator = "bob";
  REQUIRE_FALSE(StoreFrame(bob, status, [] {}));
  CHECK(shows("submitted"));
  CHECK(list->topLevelItem(3)->text(2) == "bob");
}

}  // namespace
}  // namespace handrig
