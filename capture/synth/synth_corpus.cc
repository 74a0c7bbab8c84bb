#include "capture/synth/synth_corpus.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <memory>

#include "core/error.h"
#include "core/machine.h"
#include "core/hand_model_standin.h"
#include "core/progress.h"

namespace handrig {

void SynthCorpusOptions::Check() const {
  CheckName(session, "--session");
  if (sequences < 1 || sequences > 100000) ThrowInput("--sequences: {} is outside 1..100000", sequences);
  // The longest sequence name is "<session>_<5 digits>": keep it a valid name (64 characters at most).
  if (session.size() > 58) ThrowInput("--session: '{}' is longer than 58 characters (sequence names add 6)", session);
  if (frames < 2 || frames > 100000) ThrowInput("--frames: {} is outside 2..100000", frames);
  if (category != "all") ParseCategory(category);
  if (!(fps > 0 && fps <= 1000)) ThrowInput("--fps: {} must be in (0, 1000]", fps);
  if (!(shape_sigma >= 0 && shape_sigma <= 3)) ThrowInput("--shape-sigma: {} must be in [0, 3]", shape_sigma);
  CheckThreads(threads, "--threads");
}

uint64_t CorpusSequenceSeed(uint64_t seed, int k) { return seed * 1000003ull + static_cast<uint64_t>(k); }

MotionCategory CorpusSequenceCategory(const SynthCorpusOptions& o, int k) {
  if (o.category != "all") return ParseCategory(o.category);
  return static_cast<MotionCategory>(k % kMotionCategories);
}

std::string CorpusSequenceName(const std::string& session, int k) { return fmt::format("{}_{:05d}", session, k); }

nlohmann::json WriteSynthCorpus(Catalog& catalog, const SynthCorpusOptions& o) {
  o.Check();
  const auto t_start = std::chrono::steady_clock::now();
  std::unique_ptr<tbb::global_control> threads;
  if (o.threads > 0)
    threads = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism, o.threads);
  const HandModel left = MakeStandinModel(Hand::kLeft), right = MakeStandinModel(Hand::kRight);
  const nlohmann::json options = {{"no_footage", true},
                                  {"session", o.session},
                                  {"sequences", o.sequences},
                                  {"frames", o.frames},
                                  {"seed", o.seed},
                                  {"category", o.category},
                                  {"fps", o.fps},
                                  {"shape_sigma", o.shape_sigma}};

  auto tx = catalog.Begin();
  SessionInfo session;
  session.name = o.session;
  session.source = "synth";
  session.options_json = options.dump();
  const session_id_t session_id = catalog.AddSession(session);

  // Motions are generated in parallel a chunk at a time (bounded memory) and stored in order.
  constexpr int kChunk = 64;
  std::array<int, kMotionCategories> per_category{};
  std::vector<double> contact_share, closest_median_mm;
  int64_t frames_written = 0;
  double generate_s = 0, store_s = 0;
  Progress progress("synth corpus", o.sequences, "sequences");
  for (int first = 0; first < o.sequences; first += kChunk) {
    const int count = std::min(kChunk, o.sequences - first);
    std::vector<TwoHandMotion> motions(count);
    const auto t0 = std::chrono::steady_clock::now();
    tbb::parallel_for(0, count, [&](int i) {
      MotionOptions m;
      m.category = CorpusSequenceCategory(o, first + i);
      m.frames = o.frames;
      m.fps = o.fps;
      m.seed = CorpusSequenceSeed(o.seed, first + i);
      m.shape_sigma = o.shape_sigma;
      motions[i] = MakeTwoHandMotion(m, left, right);
    });
    const auto t1 = std::chrono::steady_clock::now();
    for (int i = 0; i < count; ++i) {
      const TwoHandMotion& motion = motions[i];
      const int k = first + i;
      SequenceInfo seq;
      seq.session = session_id;
      seq.name = CorpusSequenceName(o.session, k);
      seq.category = std::string(CategoryName(motion.category));
      seq.fps = o.fps;
      const sequence_id_t seq_id = catalog.AddSequence(seq);
      std::vector<FrameInfo> frames(motion.frames());
      for (int f = 0; f < motion.frames(); ++f) {
        frames[f].sequence = seq_id;
        frames[f].index = f;
        frames[f].timestamp_s = f / o.fps;
      }
      const std::vector<frame_id_t> ids = catalog.AddFrames(frames);
      std::vector<GroundTruthFrame> truth(motion.frames());
      for (int f = 0; f < motion.frames(); ++f) {
        GroundTruthFrame& g = truth[f];
        g.frame = ids[f];
        for (int c = 0; c < kFrameJoints * 3; ++c) g.joints[c] = static_cast<float>(motion.joints[f][c]);
        for (int h = 0; h < 2; ++h) {
          const HandState& s = motion.hands[f][h];
          HandParams& p = g.hands[h];
          p.betas.assign(motion.betas.begin(), motion.betas.end());
          for (int a = 0; a < 3; ++a) p.global_orient[a] = static_cast<float>(s.global_orient[a]);
          for (int a = 0; a < kHandPoseDims; ++a) p.hand_pose[a] = static_cast<float>(s.hand_pose[a]);
          for (int a = 0; a < 3; ++a) p.translation[a] = static_cast<float>(s.translation[a]);
        }
      }
      catalog.PutGroundTruthFrames(truth);
      frames_written += motion.frames();
      ++per_category[static_cast<int>(motion.category)];
      const InteractionSummary s = SummariseInteraction(MeasureInteraction(motion));
      contact_share.push_back(s.contact_share);
      closest_median_mm.push_back(s.closest_joint_median_mm);
      progress.Add();
    }
    generate_s += std::chrono::duration<double>(t1 - t0).count();
    store_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
  }
  progress.Finish();
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v.empty() ? 0.0 : v[v.size() / 2];
  };
  nlohmann::json categories = nlohmann::json::object();
  for (int c = 0; c < kMotionCategories; ++c)
    categories[std::string(CategoryName(static_cast<MotionCategory>(c)))] = per_category[c];
  const double total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  nlohmann::json summary = {{"session", o.session},
                            {"sequences", o.sequences},
                            {"frames", frames_written},
                            {"categories", categories},
                            {"contact_share_median", median(contact_share)},
                            {"closest_joint_median_mm_median", median(closest_median_mm)},
                            {"generate_seconds", generate_s},
                            {"store_seconds", store_s},
                            {"seconds", total_s}};
  catalog.AddRun({run_id_t(), "synth", session_id, "", options.dump(), summary.dump()});
  tx.Commit();
  return summary;
}

}  // namespace handrig
