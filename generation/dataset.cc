#include "generation/dataset.h"

#include <torch/torch.h>

#include <algorithm>
#include <map>
#include <set>

#include "core/error.h"

namespace handrig {
namespace {

struct SequenceFrames {
  std::vector<int64_t> index;  // frame index per usable frame, ascending
  std::vector<std::array<HandParams, 2>> hands;
};

void CheckBetas(const HandParams& p, const HandModel& model, const std::string& sequence) {
  if (static_cast<int>(p.betas.size()) != model.num_betas) {
    ThrowInput("sequence {}: hand parameters carry {} betas, the hand model {} has {}", sequence, p.betas.size(),
               model.name, model.num_betas);
  }
}

SequenceFrames ReadSequence(const Catalog& catalog, const SequenceInfo& seq, const std::string& source,
                            const HandModels& models) {
  std::map<int64_t, int64_t> index_of;  // frame id -> index
  for (const FrameInfo& f : catalog.Frames(seq.id)) index_of[f.id.value] = f.index;
  std::map<int64_t, std::array<HandParams, 2>> by_index;
  std::map<int64_t, int> have;  // bit 0 left, bit 1 right
  bool use_fits = source == "fits";
  std::vector<HandFitRow> fits;
  if (source != "ground_truth") fits = catalog.HandFitsOfSequence(seq.id);
  if (source == "auto") use_fits = !fits.empty();
  if (use_fits) {
    for (const HandFitRow& fit : fits) {
      const int64_t i = index_of.at(fit.frame.value);
      const int h = static_cast<int>(fit.hand);
      CheckBetas(fit.params, models[h], seq.name);
      by_index[i][h] = fit.params;
      have[i] |= 1 << h;
    }
  } else {
    for (const GroundTruthFrame& gt : catalog.GroundTruthOfSequence(seq.id)) {
      const int64_t i = index_of.at(gt.frame.value);
      for (int h = 0; h < 2; ++h) CheckBetas(gt.hands[h], models[h], seq.name);
      by_index[i] = gt.hands;
      have[i] = 3;
    }
  }
  SequenceFrames out;
  for (const auto& [i, hands] : by_index) {
    if (have[i] != 3) continue;
    out.index.push_back(i);
    out.hands.push_back(hands);
  }
  return out;
}

std::vector<SequenceInfo> SelectSequences(const Catalog& catalog, const MotionWindowOptions& options) {
  std::vector<SequenceInfo> out;
  std::set<int64_t> sessions;
  for (const std::string& name : options.sessions) {
    const auto s = catalog.FindSession(name);
    if (!s) ThrowInput("{}: no session named '{}'", catalog.path().string(), name);
    sessions.insert(s->id.value);
  }
  if (!options.sequences.empty()) {
    for (const std::string& name : options.sequences) {
      const auto q = catalog.FindSequence(name);
      if (!q) ThrowInput("{}: no sequence named '{}'", catalog.path().string(), name);
      out.push_back(*q);
    }
    return out;
  }
  for (const SequenceInfo& q : catalog.Sequences()) {
    if (sessions.empty() || sessions.count(q.session.value)) out.push_back(q);
  }
  return out;
}

}  // namespace

void MotionWindowOptions::Check() const {
  if (source != "auto" && source != "fits" && source != "ground_truth") {
    ThrowInput("--source: '{}' is not auto, fits or ground_truth", source);
  }
  if (frames < 2 || frames > 1000) ThrowInput("--window: {} frames is outside 2..1000", frames);
  if (stride < 1) ThrowInput("--stride: {} must be at least 1", stride);
}

TwoHandMotionClip MotionWindows::Clip(int64_t w) const {
  HR_CHECK(w >= 0 && w < count());
  TwoHandMotionClip clip;
  clip.frames = static_cast<int>(joints.size(1));
  const at::Tensor j = joints[w].contiguous();
  clip.joints.assign(j.data_ptr<float>(), j.data_ptr<float>() + j.numel());
  clip.hands = hands[w];
  return clip;
}

MotionWindows LoadMotionWindows(const Catalog& catalog, const MotionWindowOptions& options, const HandModels& models) {
  options.Check();
  const int N = options.frames;
  std::vector<float> joints;
  MotionWindows out;
  for (const SequenceInfo& seq : SelectSequences(catalog, options)) {
    const SequenceFrames frames = ReadSequence(catalog, seq, options.source, models);
    // Windows within runs of consecutive frame indices.
    size_t run_start = 0;
    for (size_t k = 1; k <= frames.index.size(); ++k) {
      if (k < frames.index.size() && frames.index[k] == frames.index[k - 1] + 1) continue;
      for (size_t s = run_start; s + N <= k; s += options.stride) {
        std::vector<std::array<HandParams, 2>> hands(frames.hands.begin() + s, frames.hands.begin() + s + N);
        const std::vector<float> j = JointsOfParams(hands, models);
        joints.insert(joints.end(), j.begin(), j.end());
        out.hands.push_back(std::move(hands));
        out.sources.push_back({seq.name, seq.category, frames.index[s]});
      }
      run_start = k;
    }
  }
  if (out.count() == 0) {
    ThrowInput("{}: no run of {} consecutive frames with both hands (source {}) in the selected sequences",
               catalog.path().string(), N, options.source);
  }
  out.joints = torch::from_blob(joints.data(), {out.count(), N, kFrameJoints, 3}, torch::kFloat32).clone();
  return out;
}

TwoHandMotionClip LoadSequenceClip(const Catalog& catalog, const std::string& sequence, const std::string& source,
                                   const HandModels& models) {
  const auto seq = catalog.FindSequence(sequence);
  if (!seq) ThrowInput("{}: no sequence named '{}'", catalog.path().string(), sequence);
  const SequenceFrames frames = ReadSequence(catalog, *seq, source, models);
  // The longest run of consecutive frames with both hands.
  size_t best_start = 0, best_len = 0, run_start = 0;
  for (size_t k = 1; k <= frames.index.size(); ++k) {
    if (k < frames.index.size() && frames.index[k] == frames.index[k - 1] + 1) continue;
    if (k - run_start > best_len) best_len = k - run_start, best_start = run_start;
    run_start = k;
  }
  if (best_len == 0) ThrowInput("sequence {}: no frame has both hands (source {})", sequence, source);
  TwoHandMotionClip clip;
  clip.frames = static_cast<int>(best_len);
  clip.hands.assign(frames.hands.begin() + best_start, frames.hands.begin() + best_start + best_len);
  clip.joints = JointsOfParams(clip.hands, models);
  return clip;
}

}  // namespace handrig
