#include "annotator/view_widget.h"

#include <QFontMetricsF>
#include <QMouseEvent>
#include <QPainter>
#include <QPainterPath>
#include <QWheelEvent>
#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace handrig {

namespace {
constexpr double kPickRadiusPx = 10;  // widget pixels

bool Finite(double v) { return std::isfinite(v); }
}  // namespace

// Far from the footage's skin tone, blue and grey, so that overlays stand out (and tests can find them).
QColor HandColour(int hand) { return hand == 0 ? QColor(255, 70, 50) : QColor(0, 235, 150); }

ViewWidget::ViewWidget(AnnotationModel* model, int slot, QWidget* parent)
    : QWidget(parent), model_(model), slot_(slot) {
  setMinimumSize(200, 120);
  setMouseTracking(false);
  setFocusPolicy(Qt::ClickFocus);
  setAttribute(Qt::WA_OpaquePaintEvent);
}

void ViewWidget::SetView(int view, const FrameImageResult& image) {
  const QSize old = ImageSize();
  view_ = view;
  const bool usable = image.image.type() == CV_8UC1 || image.image.type() == CV_8UC3;
  image_ = usable ? image.image : cv::Mat();
  reduced_ = usable ? image.reduced : std::vector<cv::Mat>();
  ++image_serial_;
  problem_ = image.problem.empty() && !usable && !image.image.empty() ? "unsupported image type" : image.problem;
  const bool first = !fitted_once_ || ImageSize() != old;
  UpdateOverlays();
  if (first) {
    FitToHands();  // later frames keep the annotator's zoom and pan
    fitted_once_ = true;
  }
}

void ViewWidget::SetSelectedJoint(int joint) {
  selected_ = joint;
  UpdateOverlays();
}

void ViewWidget::SetActive(bool active) {
  active_ = active;
  update();
}

QSize ViewWidget::ImageSize() const {
  if (!image_.empty()) return QSize(image_.cols, image_.rows);
  if (view_ >= 0) {
    const CameraInfo& c = model_->cameras()[view_];
    return QSize(c.width, c.height);
  }
  return QSize(480, 270);
}

QPointF ViewWidget::ToWidget(double x, double y) const {
  // Pixel centres: image pixel (0, 0) covers [-0.5, 0.5) (OpenCV's convention).
  return QPointF((x + 0.5) * scale_ + offset_.x(), (y + 0.5) * scale_ + offset_.y());
}

QPointF ViewWidget::ToImage(const QPointF& w) const {
  return QPointF((w.x() - offset_.x()) / scale_ - 0.5, (w.y() - offset_.y()) / scale_ - 0.5);
}

void ViewWidget::FitRect(const QRectF& r) {
  if (r.width() <= 0 || r.height() <= 0 || width() <= 0 || height() <= 0) return;
  scale_ = std::min(width() / r.width(), height() / r.height());
  offset_ = QPointF((width() - r.width() * scale_) / 2 - r.left() * scale_,
                    (height() - r.height() * scale_) / 2 - r.top() * scale_);
  update();
}

void ViewWidget::ResetZoom() {
  const QSize s = ImageSize();
  FitRect(QRectF(0, 0, s.width(), s.height()));
}

void ViewWidget::FitToHands() {
  double x0 = 1e18, y0 = 1e18, x1 = -1e18, y1 = -1e18;
  int n = 0;
  auto add = [&](const QPointF& p) {
    x0 = std::min(x0, p.x());
    y0 = std::min(y0, p.y());
    x1 = std::max(x1, p.x());
    y1 = std::max(y1, p.y());
    ++n;
  };
  for (const auto* list : {&manual_, &detected_, &reprojected_})
    for (const Marker& m : *list) add(m.image_point);
  if (n < 2) {
    ResetZoom();
    return;
  }
  const double margin = std::max(20.0, 0.15 * std::max(x1 - x0, y1 - y0));
  FitRect(QRectF(x0 - margin, y0 - margin, x1 - x0 + 2 * margin, y1 - y0 + 2 * margin));
}

void ViewWidget::UpdateOverlays() {
  detected_.clear();
  detected_low_.clear();
  manual_.clear();
  reprojected_.clear();
  occluded_.clear();
  for (auto& s : skeleton_) s.clear();
  epipolar_.clear();
  if (view_ < 0 || model_->current() < 0) {
    update();
    return;
  }
  const FrameState& f = model_->frame();
  const ViewPoints& v = f.views[view_];
  const double min_conf = model_->min_confidence();
  for (int j = 0; j < kFrameJoints; ++j) {
    const PointState s = v.State(j, min_conf);
    if (v.has_detector && Finite(v.detector[j * 3]) && Finite(v.detector[j * 3 + 1])) {
      // Dimmed when it does not count: below the confidence filter, or an occluded or Clear Auto mark.
      const QPointF p(v.detector[j * 3], v.detector[j * 3 + 1]);
      const bool marked = s == PointState::kOccluded || s == PointState::kCleared;
      (v.detector[j * 3 + 2] >= min_conf && !marked ? detected_ : detected_low_).push_back({j, p});
    }
    if (s == PointState::kManual) manual_.push_back({j, QPointF(v.manual[j * 3], v.manual[j * 3 + 1])});
    if (s == PointState::kOccluded) occluded_.push_back(j);
  }
  const bool calibrated = model_->calibrated(view_);
  const Camera& cam = model_->rig().cameras[view_];
  std::array<std::optional<QPointF>, kFrameJoints> projected;
  if (calibrated && f.joints3d) {
    for (int j = 0; j < kFrameJoints; ++j) {
      const float* X = &f.joints3d->joints[j * 5];
      if (!Finite(X[0])) continue;
      if (auto p = cam.ProjectIfInFront(Eigen::Vector3d(X[0], X[1], X[2]))) {
        projected[j] = QPointF(p->x(), p->y());
        reprojected_.push_back({j, *projected[j]});
      }
    }
  }
  // Skeleton: reprojected joints where triangulated, else the point that counts in this view.
  for (int h = 0; h < 2; ++h) {
    for (const Bone& b : Bones()) {
      const int p = h * kJointsPerHand + b.parent, c = h * kJointsPerHand + b.child;
      auto at = [&](int j) -> std::optional<QPointF> {
        if (projected[j]) return projected[j];
        if (auto pt = v.Point(j, min_conf)) return QPointF((*pt)[0], (*pt)[1]);
        return std::nullopt;
      };
      const auto a = at(p), z = at(c);
      if (a && z) skeleton_[h].push_back({*a, *z});
    }
  }
  // Epipolar lines of the selected joint from every other calibrated view where it is placed or trusted.
  if (calibrated) {
    for (const ViewPoints& other : f.views) {
      if (other.view == view_ || !model_->calibrated(other.view)) continue;
      const auto pt = other.Point(selected_, min_conf);
      if (!pt) continue;
      std::vector<QPointF> line;
      for (const auto& q : EpipolarCurve(cam, model_->rig().cameras[other.view], (*pt)[0], (*pt)[1]))
        line.push_back(QPointF(q[0], q[1]));
      if (line.size() >= 2) epipolar_.push_back(std::move(line));
    }
  }
  update();
}

void ViewWidget::PreviewDrag(int joint, const QPointF& image_point) {
  drag_joint_ = joint;
  drag_point_ = image_point;
  dragged_ = true;
  update();
}

void ViewWidget::EndDrag() {
  if (drag_joint_ && view_ >= 0)
    model_->PlacePoint(view_, *drag_joint_, static_cast<float>(drag_point_.x()), static_cast<float>(drag_point_.y()));
  drag_joint_.reset();
  dragged_ = false;
  update();
}

void ViewWidget::paintEvent(QPaintEvent*) {
  QPainter p(this);
  p.fillRect(rect(), QColor(24, 26, 30));
  const QSize size = ImageSize();
  const QRectF image_rect(ToWidget(-0.5, -0.5), ToWidget(size.width() - 0.5, size.height() - 0.5));
  if (!image_.empty()) {
    PrepareShown();
    if (!shown_.isNull()) {
      if (shown_rect_.size() == QSizeF(shown_.size()))
        p.drawImage(shown_rect_.topLeft(), shown_);
      else
        p.drawImage(shown_rect_, shown_);  // magnified: nearest pixels
    }
  } else {
    p.fillRect(image_rect, QColor(48, 40, 40));
    p.setPen(QPen(QColor(200, 80, 80), 1, Qt::DashLine));
    p.drawRect(image_rect);
    p.drawLine(image_rect.topLeft(), image_rect.bottomRight());
    p.drawLine(image_rect.topRight(), image_rect.bottomLeft());
    p.setPen(QColor(255, 210, 210));
    QFont font = p.font();
    font.setPointSizeF(9);
    p.setFont(font);
    const QString text = view_ < 0 ? QString("no camera") : QString::fromStdString("no image: " + problem_);
    const QRectF box = image_rect.adjusted(12, 12, -12, -12);
    p.fillRect(QRectF(box.left(), box.center().y() - 28, box.width(), 56), QColor(24, 20, 20, 220));
    p.drawText(QRectF(box.left() + 6, box.center().y() - 26, box.width() - 12, 52), Qt::AlignCenter | Qt::TextWordWrap,
               text);
  }
  p.setRenderHint(QPainter::Antialiasing, true);
  // Epipolar lines.
  p.setPen(QPen(QColor(255, 235, 80, 150), 1.2));
  for (const auto& line : epipolar_) {
    QPainterPath path(ToWidget(line[0].x(), line[0].y()));
    for (size_t i = 1; i < line.size(); ++i) path.lineTo(ToWidget(line[i].x(), line[i].y()));
    p.drawPath(path);
  }
  // Skeletons.
  for (int h = 0; h < 2; ++h) {
    QColor c = HandColour(h);
    c.setAlpha(190);
    p.setPen(QPen(c, 1.6));
    for (const auto& [a, b] : skeleton_[h]) p.drawLine(ToWidget(a.x(), a.y()), ToWidget(b.x(), b.y()));
  }
  // Detector points: trusted ones solid, those below the confidence filter dimmed.
  for (const Marker& m : detected_low_) {
    QColor c = HandColour(m.joint / kJointsPerHand);
    c.setAlpha(70);
    p.setPen(QPen(c, 1));
    p.setBrush(Qt::NoBrush);
    p.drawEllipse(ToWidget(m.image_point.x(), m.image_point.y()), 2.5, 2.5);
  }
  for (const Marker& m : detected_) {
    p.setPen(QPen(QColor(20, 20, 20, 200), 0.8));
    p.setBrush(HandColour(m.joint / kJointsPerHand));
    p.drawEllipse(ToWidget(m.image_point.x(), m.image_point.y()), 2.6, 2.6);
  }
  // Reprojected 3D joints: crosses.
  p.setBrush(Qt::NoBrush);
  for (const Marker& m : reprojected_) {
    const QPointF w = ToWidget(m.image_point.x(), m.image_point.y());
    p.setPen(QPen(QColor(235, 235, 235, 220), 1.1));
    p.drawLine(w + QPointF(-3.5, -3.5), w + QPointF(3.5, 3.5));
    p.drawLine(w + QPointF(-3.5, 3.5), w + QPointF(3.5, -3.5));
  }
  // Manual points: squares with a white rim.
  for (const Marker& m : manual_) {
    if (drag_joint_ && *drag_joint_ == m.joint) continue;
    const QPointF w = ToWidget(m.image_point.x(), m.image_point.y());
    p.setPen(QPen(Qt::white, 1.2));
    p.setBrush(HandColour(m.joint / kJointsPerHand).lighter(120));
    p.drawRect(QRectF(w.x() - 3.5, w.y() - 3.5, 7, 7));
  }
  // The selected joint.
  auto ring = [&](const QPointF& image_point) {
    p.setPen(QPen(QColor(255, 60, 200), 2));
    p.setBrush(Qt::NoBrush);
    p.drawEllipse(ToWidget(image_point.x(), image_point.y()), 7, 7);
  };
  if (drag_joint_) {
    ring(drag_point_);
    const QPointF w = ToWidget(drag_point_.x(), drag_point_.y());
    p.setPen(QPen(Qt::white, 1.2));
    p.setBrush(HandColour(*drag_joint_ / kJointsPerHand).lighter(120));
    p.drawRect(QRectF(w.x() - 3.5, w.y() - 3.5, 7, 7));
  } else {
    bool shown = false;
    for (const Marker& m : manual_)
      if (m.joint == selected_) ring(m.image_point), shown = true;
    if (!shown)
      for (const Marker& m : detected_)
        if (m.joint == selected_) ring(m.image_point), shown = true;
    if (!shown)
      for (const Marker& m : reprojected_)
        if (m.joint == selected_) ring(m.image_point);
  }
  p.setRenderHint(QPainter::Antialiasing, false);
  // Header: camera, rank, score; a frame around the active slot.
  const FrameState& f = model_->frame();
  QString title = QString("%1").arg(slot_ + 1);
  if (view_ >= 0 && model_->current() >= 0) {
    title += "  " + QString::fromStdString(model_->cameras()[view_].name);
    const int ranked = f.ranked[slot_];
    if (ranked != view_)
      title += "  (picked)";
    else
      title += QString("  rank %1").arg(slot_ + 1);
    const double score = f.view_score[view_];
    if (std::isfinite(score)) title += QString("  score %1").arg(score, 0, 'f', 2);
    if (std::find(occluded_.begin(), occluded_.end(), selected_) != occluded_.end()) title += "  · selected: occluded";
    if (!model_->calibrated(view_)) title += "  · not calibrated";
  }
  QFont font = p.font();
  font.setPointSizeF(8.5);
  p.setFont(font);
  p.fillRect(QRect(0, 0, width(), 18), QColor(0, 0, 0, 170));
  p.setPen(QColor(230, 230, 230));
  // Laid out once per text (QStaticText), not on every repaint of a drag.
  const QString zoom = QString("%1x").arg(scale_, 0, 'f', 2);
  if (title_static_.text() != title) title_static_ = QStaticText(title);
  if (zoom_static_.text() != zoom) zoom_static_ = QStaticText(zoom);
  const double text_y = (18 - QFontMetricsF(font).height()) / 2;
  p.save();
  p.setClipRect(QRect(6, 0, width() - 12, 18));
  p.drawStaticText(QPointF(6, text_y), title_static_);
  p.drawStaticText(QPointF(width() - 6 - zoom_static_.size().width(), text_y), zoom_static_);
  p.restore();
  p.setPen(QPen(active_ ? QColor(255, 60, 200) : QColor(70, 74, 82), active_ ? 2 : 1));
  p.setBrush(Qt::NoBrush);
  p.drawRect(rect().adjusted(0, 0, -1, -1));
}

void ViewWidget::PrepareShown() {
  const auto key = std::make_tuple(image_serial_, scale_, offset_.x(), offset_.y(), width(), height());
  if (key == shown_key_) return;
  shown_key_ = key;
  shown_ = QImage();
  if (image_.empty() || !(scale_ > 0)) return;
  // The visible part in image edge coordinates (pixel i covers [i, i + 1)).
  const double ex0 = std::max(0.0, -offset_.x() / scale_), ey0 = std::max(0.0, -offset_.y() / scale_);
  const double ex1 = std::min<double>(image_.cols, (width() - offset_.x()) / scale_);
  const double ey1 = std::min<double>(image_.rows, (height() - offset_.y()) / scale_);
  if (ex1 <= ex0 || ey1 <= ey0) return;
  // The coarsest reduced copy whose pixels are still no larger than a widget pixel: scaling it touches
  // about as many pixels as the view shows, whatever the footage's resolution.
  size_t level = 0;
  double factor = 1;
  while (level < reduced_.size() && 2 * factor * scale_ <= 1.0) ++level, factor *= 2;
  const cv::Mat& src = level == 0 ? image_ : reduced_[level - 1];
  const int x0 = std::clamp(static_cast<int>(std::floor(ex0 / factor)), 0, src.cols - 1);
  const int y0 = std::clamp(static_cast<int>(std::floor(ey0 / factor)), 0, src.rows - 1);
  const int x1 = std::clamp(static_cast<int>(std::ceil(ex1 / factor)), x0 + 1, src.cols);
  const int y1 = std::clamp(static_cast<int>(std::ceil(ey1 / factor)), y0 + 1, src.rows);
  cv::Mat roi = src(cv::Rect(x0, y0, x1 - x0, y1 - y0));
  const double s = scale_ * factor;  // widget pixels per source pixel
  const QPointF top_left(x0 * s + offset_.x(), y0 * s + offset_.y());
  cv::Mat out = roi;
  if (s < 1) {
    // Smaller than the source: to the exact size on screen, by area averaging over a whole factor (OpenCV's
    // fast path; only when no reduced copy is small enough) and then bilinear.
    const int k = static_cast<int>(std::floor(1 / s));
    if (k >= 2 && roi.cols >= k && roi.rows >= k) {
      roi = roi(cv::Rect(0, 0, roi.cols / k * k, roi.rows / k * k));
      cv::resize(roi, out, cv::Size(roi.cols / k, roi.rows / k), 0, 0, cv::INTER_AREA);
    }
    const cv::Size size(std::max(1, static_cast<int>(std::lround(roi.cols * s))),
                        std::max(1, static_cast<int>(std::lround(roi.rows * s))));
    if (out.size() != size) cv::resize(cv::Mat(out), out, size, 0, 0, cv::INTER_LINEAR);
    shown_rect_ = QRectF(top_left, QSizeF(size.width, size.height));
  } else {
    shown_rect_ = QRectF(top_left, QSizeF(roi.cols * s, roi.rows * s));
  }
  // RGB32 (B, G, R, 255 in memory): what the backing store holds, so drawing is a plain copy.
  cv::cvtColor(out, shown_pixels_, out.channels() == 1 ? cv::COLOR_GRAY2BGRA : cv::COLOR_BGR2BGRA);
  shown_ = QImage(shown_pixels_.data, shown_pixels_.cols, shown_pixels_.rows,
                  static_cast<qsizetype>(shown_pixels_.step), QImage::Format_RGB32);
}

void ViewWidget::mousePressEvent(QMouseEvent* e) {
  Q_EMIT activated(slot_);
  if (view_ < 0) return;
  const QPointF image_point = ToImage(e->position());
  if (e->button() == Qt::LeftButton) {
    if (e->modifiers() & Qt::ShiftModifier) {
      // Shift-click picks the nearest joint.
      const int j = NearestJoint(model_->frame().views[view_], model_->frame().joints3d, model_->rig().cameras[view_],
                                 image_point.x(), image_point.y(), kPickRadiusPx / scale_);
      if (j >= 0) Q_EMIT jointPicked(j);
      return;
    }
    drag_joint_ = selected_;
    drag_point_ = image_point;
    dragged_ = false;
    update();
  } else if (e->button() == Qt::MiddleButton || e->button() == Qt::RightButton) {
    pan_from_ = e->position();
    dragged_ = false;
  }
}

void ViewWidget::mouseMoveEvent(QMouseEvent* e) {
  if (drag_joint_) {
    drag_point_ = ToImage(e->position());
    dragged_ = true;
    update();
  } else if (pan_from_) {
    const QPointF d = e->position() - *pan_from_;
    if (d.manhattanLength() > 2) dragged_ = true;
    offset_ += d;
    pan_from_ = e->position();
    update();
  }
}

void ViewWidget::mouseReleaseEvent(QMouseEvent* e) {
  if (drag_joint_ && e->button() == Qt::LeftButton) {
    drag_point_ = ToImage(e->position());
    EndDrag();
  } else if (pan_from_) {
    pan_from_.reset();
    if (e->button() == Qt::RightButton && !dragged_ && view_ >= 0) {
      // A right click (no drag) deletes the nearest manual point.
      const QPointF ip = ToImage(e->position());
      const ViewPoints& v = model_->frame().views[view_];
      int best = -1;
      double best_d = kPickRadiusPx / scale_;
      for (int j = 0; j < kFrameJoints; ++j) {
        if (!Finite(v.manual[j * 3])) continue;
        const double d = std::hypot(v.manual[j * 3] - ip.x(), v.manual[j * 3 + 1] - ip.y());
        if (d < best_d) best_d = d, best = j;
      }
      if (best >= 0) model_->DeletePoint(view_, best);
    }
  }
}

void ViewWidget::wheelEvent(QWheelEvent* e) {
  const double steps = e->angleDelta().y() / 120.0;
  if (steps == 0) return;
  const double factor = std::pow(1.25, steps);
  const QPointF at = e->position();
  const QPointF image_at = ToImage(at);
  scale_ = std::clamp(scale_ * factor, 0.05, 64.0);
  offset_ = at - QPointF((image_at.x() + 0.5) * scale_, (image_at.y() + 0.5) * scale_);
  update();
}

void ViewWidget::resizeEvent(QResizeEvent*) { FitToHands(); }

}  // namespace handrig
