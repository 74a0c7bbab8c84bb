// handrig-fit: fits the hand model to a session's triangulated joints and stores the fits; also the
// model tools `make-standin` and `convert-mano`. docs/fitting.md.
#pragma once

#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "core/catalog.h"
#include "fitting/hand_evaluator.h"
#include "fitting/hand_fitter.h"
#include "fitting/temporal_fitter.h"

namespace handrig {

int RunFit(int argc, char** argv);

struct FitStageOptions {
  std::string session;
  std::string sequence;    // empty: every sequence of the session
  std::string model;       // compressed model (.npz) of one hand, mirrored for the other; empty: the stand-in
  std::string left_model;  // optional: the left hand's own model (e.g. a converted MANO_LEFT)
  std::string reference = "compressed";  // compressed | mesh (the full-mesh reference fitter)
  std::string mesh;        // full mesh (.npz, MANO keys) of one hand for --reference mesh; empty: the stand-in
  FitOptions fit;
  TemporalFitOptions temporal;  // window 0: the per-frame fit; N > 0: the temporal fit in windows of N frames
  void Check() const;
  nlohmann::json ToJson() const;
};

// The models (one per hand) a run uses, resolved from the options.
struct FitModels {
  std::array<std::unique_ptr<HandEvaluator>, 2> evaluators;  // left, right
  std::array<HandModel, 2> compressed;                        // what is registered in the catalogue
  std::array<std::string, 2> paths;                           // file, or "builtin:<name>"
};
FitModels LoadFitModels(const FitStageOptions& options);

// Fits every sequence of the session (or the one named), replaces their hand fits in one transaction per
// sequence, registers the models and the run; returns the summary (also what --summary-json writes).
nlohmann::json FitSession(Catalog& catalog, const FitStageOptions& options);

}  // namespace handrig
