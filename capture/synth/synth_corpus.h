// handrig-synth --no-footage: a corpus of many synthetic sequences written straight into a catalogue —
// the motion's ground truth (joints and hand parameters per frame and hand) and the session, sequence and
// frame rows, without cameras, footage or detections — to train and evaluate the generator on.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>

#include "capture/synth/hand_motion.h"
#include "core/catalog.h"

namespace handrig {

struct SynthCorpusOptions {
  std::string session = "corpus";  // one session holds every sequence of the run
  int sequences = 40;
  int frames = 150;              // per sequence
  uint64_t seed = 1;             // sequence k's motion seed is CorpusSequenceSeed(seed, k)
  std::string category = "all";  // all (cycled over the four) or one category (names of ParseCategory)
  double fps = 30.0;
  double shape_sigma = 1.0;  // β ~ N(0, shape_sigma²) per sequence (a subject per sequence)
  int threads = 0;           // motion generation threads; 0: all cores
  void Check() const;        // InputError naming the option
};

// Sequence k's motion seed: seed·1,000,003 + k, so runs with different seeds share no sequence.
uint64_t CorpusSequenceSeed(uint64_t seed, int k);
// Sequence k's category: the given one, or the four in turn for "all".
MotionCategory CorpusSequenceCategory(const SynthCorpusOptions& options, int k);
// Sequence k's name: "<session>_<k, 5 digits>".
std::string CorpusSequenceName(const std::string& session, int k);

// Writes the corpus in one transaction (a session of that name must not exist: InputError, nothing stored)
// and records the run (stage "synth"). Returns the summary: counts, categories, interaction, seconds.
nlohmann::json WriteSynthCorpus(Catalog& catalog, const SynthCorpusOptions& options);

}  // namespace handrig
