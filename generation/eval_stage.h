// handrig-generate eval: the paper's evaluation table (Tables 2 and 4) — FID on the feature extractor's
// features, Diversity, penetration depth, nearest-neighbour distance to the training set, in-betweening
// keyframe error and trajectory adherence — for held-out real motion, each generator given and a noise
// baseline, as Markdown and JSON; and the training of the feature extractor itself (--train-extractor).
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "generation/feature_extractor.h"

namespace handrig {

struct GenerateEvalOptions {
  std::vector<std::string> train_sessions = {"train"};  // the training corpus: FID reference, NN distance
  std::vector<std::string> test_sessions = {"held"};    // held-out real motion: the Real row, conditions
  std::vector<std::filesystem::path> models;            // generator checkpoints, one row each
  std::vector<std::string> labels;                      // row names (default: each checkpoint's name)
  std::filesystem::path extractor = ShippedFeatureExtractorPath();
  std::string source = "auto";    // windows from hand_fits or ground truth (MotionWindowOptions::source)
  int frames = 0;                 // window length; 0: the first model's window (120 without a model)
  int stride = 30;                // between real windows
  int samples = 1000;             // unconstrained samples per model (MDM: 1000)
  int pairs = 200;                // Diversity pairs (MDM: 200)
  int conditions = 100;           // held-out windows conditioning in-betweening and trajectory control
  int penetration_samples = 100;  // samples (and real windows) whose every frame is measured for penetration
  int reference_windows = 0;      // training windows used as the reference (0: all)
  std::vector<std::string> tasks = {"unconstrained", "inbetween", "trajectory"};
  std::string sampler = "ddim";
  int steps = 50;
  int batch = 64;
  uint64_t seed = 1;
  bool noise = true;  // the noise baseline row
  std::string device = "cpu";
  int threads = 0;     // torch threads; 0: all cores
  void Check() const;  // InputError naming the option
};

// Runs the evaluation; returns {options, reference, rows[], markdown}.
nlohmann::json EvaluateGenerators(const Catalog& catalog, const GenerateEvalOptions& options);
// The Markdown table of an evaluation's rows.
std::string EvaluationMarkdown(const nlohmann::json& evaluation);

// `handrig-generate eval [options]`, or `handrig-generate eval --train-extractor OUT`. argv[0] is the
// program; a leading "eval" argument is skipped.
int RunGenerateEval(int argc, char** argv);

}  // namespace handrig
