// One view slot of the main window: the footage image of a camera with the frame's overlays (detector
// points, manual points, reprojected 3D joints, both hands' skeletons, the selected joint's epipolar lines),
// zoom (wheel) and pan (middle or right drag), fit to the hands; clicks and drags become model edits.
#pragma once

#include <QImage>
#include <QStaticText>
#include <QWidget>
#include <array>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <tuple>
#include <vector>

#include "annotator/annotation_model.h"
#include "capture/frame_images.h"

namespace handrig {

class ViewWidget : public QWidget {
  Q_OBJECT

 public:
  ViewWidget(AnnotationModel* model, int slot, QWidget* parent = nullptr);

  int slot() const { return slot_; }
  int view() const { return view_; }  // camera index shown, -1 none
  // Sets what the slot shows: the camera and its image (no image: its `problem` is drawn instead).
  void SetView(int view, const FrameImageResult& image);
  void SetSelectedJoint(int joint);
  void SetActive(bool active);
  // Recomputes the overlays from the model (after a frame change, an edit or a triangulation).
  void UpdateOverlays();
  void FitToHands();  // zoom and pan so that the frame's points fill the view
  void ResetZoom();   // the whole image

  // Image pixel <-> widget position under the current zoom and pan.
  QPointF ToWidget(double x, double y) const;
  QPointF ToImage(const QPointF& widget) const;
  double zoom() const { return scale_; }

  // Drag preview without an edit (the edit is made on release); for the benchmark and tests.
  void PreviewDrag(int joint, const QPointF& image_point);
  void EndDrag();

 Q_SIGNALS:
  void activated(int slot);
  void jointPicked(int joint);

 protected:
  void paintEvent(QPaintEvent* event) override;
  void mousePressEvent(QMouseEvent* event) override;
  void mouseMoveEvent(QMouseEvent* event) override;
  void mouseReleaseEvent(QMouseEvent* event) override;
  void wheelEvent(QWheelEvent* event) override;
  void resizeEvent(QResizeEvent* event) override;

 private:
  struct Marker {
    int joint;
    QPointF image_point;
  };
  void FitRect(const QRectF& image_rect);
  QSize ImageSize() const;
  void PrepareShown();

  AnnotationModel* model_;
  int slot_;
  int view_ = -1;
  cv::Mat image_;                 // the footage image, full resolution (CV_8UC1 or CV_8UC3)
  std::vector<cv::Mat> reduced_;  // image_ reduced by 2, 4, ... (made by the store's decoding thread)
  int64_t image_serial_ = 0;      // counts SetView calls
  // What paint draws: the visible part of the image at the current zoom, as RGB32, rebuilt only when the
  // image, zoom, pan or widget size changed (a drag or a selection repaints with one blit).
  cv::Mat shown_pixels_;
  QImage shown_;  // wraps shown_pixels_
  QRectF shown_rect_;
  std::tuple<int64_t, double, double, double, int, int> shown_key_{-1, 0, 0, 0, 0, 0};
  std::string problem_;
  QStaticText title_static_, zoom_static_;  // the header's texts
  int selected_ = 0;
  bool active_ = false;
  // Overlays in image pixels, rebuilt by UpdateOverlays.
  std::vector<Marker> detected_, detected_low_, manual_, reprojected_;
  std::array<std::vector<std::pair<QPointF, QPointF>>, 2> skeleton_;  // per hand
  std::vector<std::vector<QPointF>> epipolar_;
  std::vector<int> occluded_;
  // Zoom and pan: widget = image * scale_ + offset_.
  double scale_ = 1;
  QPointF offset_;
  bool fitted_once_ = false;
  // Interaction.
  std::optional<int> drag_joint_;
  QPointF drag_point_;
  bool dragged_ = false;
  std::optional<QPointF> pan_from_;
};

// Colours of the two hands (subject's left, right) and the overlay kinds.
QColor HandColour(int hand);

}  // namespace handrig
