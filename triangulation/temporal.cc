#include "triangulation/temporal.h"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.h"

namespace handrig {

namespace {
constexpr int kPad = 9;  // scipy's padlen for one biquad: 3 * max(len(a), len(b))

struct Biquad {
  double b0, b1, b2, a1, a2;
};

Biquad ButterworthLowPass(double cutoff_hz, double fps) {
  const double k = std::tan(M_PI * cutoff_hz / fps);
  const double norm = 1.0 / (1.0 + std::sqrt(2.0) * k + k * k);
  Biquad q;
  q.b0 = k * k * norm;
  q.b1 = 2 * q.b0;
  q.b2 = q.b0;
  q.a1 = 2 * (k * k - 1) * norm;
  q.a2 = (1 - std::sqrt(2.0) * k + k * k) * norm;
  return q;
}

// Direct form II transposed, states started at the steady state of the first sample.
void Filter(const Biquad& q, std::vector<double>* x) {
  if (x->empty()) return;
  const double x0 = (*x)[0];
  double z1 = (q.b1 - q.a1 + q.b2 - q.a2) * x0, z2 = (q.b2 - q.a2) * x0;
  for (double& v : *x) {
    const double in = v;
    const double out = q.b0 * in + z1;
    z1 = q.b1 * in - q.a1 * out + z2;
    z2 = q.b2 * in - q.a2 * out;
    v = out;
  }
}
}  // namespace

void TemporalOptions::Check(double fps) const {
  if (max_gap_frames < 0) ThrowInput("--fill-gaps must not be negative");
  if (!(cutoff_hz >= 0) || !std::isfinite(cutoff_hz)) ThrowInput("--cutoff-hz must not be negative");
  if (cutoff_hz > 0 && !(cutoff_hz < 0.5 * fps))
    ThrowInput("--cutoff-hz {} must stay below half the frame rate ({} fps)", cutoff_hz, fps);
}

std::vector<double> FiltFilt(const std::vector<double>& signal, double cutoff_hz, double fps) {
  const int n = static_cast<int>(signal.size());
  HR_CHECK(n > kPad, "filtfilt needs more than {} samples, got {}", kPad, n);
  const Biquad q = ButterworthLowPass(cutoff_hz, fps);
  std::vector<double> x;
  x.reserve(n + 2 * kPad);
  for (int i = kPad; i >= 1; --i) x.push_back(2 * signal[0] - signal[i]);
  x.insert(x.end(), signal.begin(), signal.end());
  for (int i = 1; i <= kPad; ++i) x.push_back(2 * signal[n - 1] - signal[n - 1 - i]);
  Filter(q, &x);
  std::reverse(x.begin(), x.end());
  Filter(q, &x);
  std::reverse(x.begin(), x.end());
  return std::vector<double>(x.begin() + kPad, x.begin() + kPad + n);
}

TemporalSummary ApplyTemporal(const std::vector<int64_t>& frame_index, double fps, const TemporalOptions& options,
                              std::vector<Keypoints3dRow>* rows) {
  HR_CHECK(frame_index.size() == rows->size(), "frame indices and rows differ");
  TemporalSummary summary;
  const int n = static_cast<int>(rows->size());
  const float nan = std::numeric_limits<float>::quiet_NaN();
  auto present = [&](int f, int j) { return std::isfinite((*rows)[f].joints[j * 5]); };
  auto position = [&](int f, int j) {
    const float* p = &(*rows)[f].joints[j * 5];
    return Eigen::Vector3d(p[0], p[1], p[2]);
  };
  for (int j = 0; j < kFrameJoints; ++j) {
    if (options.max_gap_frames > 0) {
      int last = -1;  // last frame (position in rows) where the joint is present
      for (int f = 0; f < n; ++f) {
        if (!present(f, j)) continue;
        const int64_t gap = last >= 0 ? frame_index[f] - frame_index[last] - 1 : 0;
        if (last >= 0 && f - last > 1 && gap <= options.max_gap_frames && f - last - 1 == gap) {
          // Cubic Hermite between the two ends; tangents from the neighbours outside the gap.
          const Eigen::Vector3d pa = position(last, j), pb = position(f, j);
          const double span = static_cast<double>(f - last);
          const Eigen::Vector3d chord = (pb - pa) / span;
          const Eigen::Vector3d ma =
              (last > 0 && present(last - 1, j) && frame_index[last] - frame_index[last - 1] == 1)
                  ? Eigen::Vector3d(pa - position(last - 1, j))
                  : chord;
          const Eigen::Vector3d mb = (f + 1 < n && present(f + 1, j) && frame_index[f + 1] - frame_index[f] == 1)
                                         ? Eigen::Vector3d(position(f + 1, j) - pb)
                                         : chord;
          for (int g = last + 1; g < f; ++g) {
            const double t = (g - last) / span, t2 = t * t, t3 = t2 * t;
            const Eigen::Vector3d p = (2 * t3 - 3 * t2 + 1) * pa + (t3 - 2 * t2 + t) * span * ma +
                                      (-2 * t3 + 3 * t2) * pb + (t3 - t2) * span * mb;
            Keypoints3dRow& row = (*rows)[g];
            for (int k = 0; k < 3; ++k) row.joints[j * 5 + k] = static_cast<float>(p[k]);
            row.joints[j * 5 + 3] = nan;
            row.joints[j * 5 + 4] = 0;
            row.inliers[j] = 0;
            row.flags[j] = static_cast<uint8_t>((row.flags[j] & ~kJointMeasured) | kJointFilled);
            ++summary.joints_filled;
          }
        }
        last = f;
      }
    }
    if (options.cutoff_hz > 0) {
      // Filter each run of consecutive frames where the joint is present.
      int f = 0;
      while (f < n) {
        if (!present(f, j)) {
          ++f;
          continue;
        }
        int end = f + 1;
        while (end < n && present(end, j) && frame_index[end] - frame_index[end - 1] == 1) ++end;
        if (end - f > kPad) {
          for (int k = 0; k < 3; ++k) {
            std::vector<double> s(end - f);
            for (int g = f; g < end; ++g) s[g - f] = (*rows)[g].joints[j * 5 + k];
            const std::vector<double> smooth = FiltFilt(s, options.cutoff_hz, fps);
            for (int g = f; g < end; ++g) (*rows)[g].joints[j * 5 + k] = static_cast<float>(smooth[g - f]);
          }
          for (int g = f; g < end; ++g) (*rows)[g].flags[j] |= kJointSmoothed;
          summary.joints_smoothed += end - f;
        } else {
          ++summary.segments_too_short;
        }
        f = end;
      }
    }
  }
  return summary;
}

}  // namespace handrig
