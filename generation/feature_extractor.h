// The FID feature extractor (HandDiffuse appendix 7.1, after MotionCLIP): a self-supervised transformer
// autoencoder on the global representation. The encoder reads a learned z token followed by the clip's
// frames and its output at the z token is the clip's feature; the decoder reconstructs the frames from
// that feature alone (memory) with positionally encoded zero vectors as its queries; trained by L2
// reconstruction. Its weights are a model of their own (stored, shipped, loaded for every evaluation).
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "generation/representation.h"

namespace handrig {

struct FeatureExtractorOptions {
  int d_model = 64;  // width of the transformer; the feature has this many dimensions
  int heads = 4;
  int layers = 2;  // encoder layers; the decoder has as many
  int feedforward = 128;
  double dropout = 0.1;  // training only; features are computed without
  int max_frames = 240;  // longest clip it accepts (positional table)
  int min_crop = 30;     // training crops are prefixes of min_crop up to the window length
  int steps = 1500;
  int batch = 32;
  double learning_rate = 1e-3;
  double weight_decay = 1e-4;
  double validation_share = 0.1;  // windows held out for the reported reconstruction error
  uint64_t seed = 1;
  int threads = 0;     // torch threads; 0: all cores
  void Check() const;  // InputError naming the field
};

class FeatureExtractor {
 public:
  // Loads weights saved by Save(); InputError naming the file when it is missing, damaged or not an
  // extractor.
  static FeatureExtractor Load(const std::filesystem::path& path);
  // Trains on the global representation of the given clips (world frame; each is aligned first) and
  // reports losses, validation reconstruction error, steps/s and seconds into *report.
  static FeatureExtractor Train(const std::vector<TwoHandMotionClip>& clips, const FeatureExtractorOptions& options,
                                const HandModels& models, nlohmann::json* report);
  ~FeatureExtractor();
  FeatureExtractor(FeatureExtractor&&) noexcept;
  FeatureExtractor& operator=(FeatureExtractor&&) noexcept;

  // Writes weights, normalisation statistics and options in one file (atomically: a temporary, renamed).
  void Save(const std::filesystem::path& path) const;

  const FeatureExtractorOptions& options() const;
  int feature_dims() const;
  const nlohmann::json& training_report() const;  // what Train reported (stored in the file)

  // Features [N, D] (float32) of clips (world frame, aligned here); deterministic. Clips may differ in
  // length (each 2..max_frames frames); features of clips of one length compare best.
  at::Tensor Features(const std::vector<TwoHandMotionClip>& clips, const HandModels& models) const;
  // Features of global-representation frames [N, F, kGlobalFeatures] (unnormalised, as EncodeMotion gives).
  at::Tensor FeaturesOfEncoded(const at::Tensor& encoded) const;
  // Per-channel mean and standard deviation of the training features (the noise baseline draws from them).
  at::Tensor channel_mean() const;
  at::Tensor channel_std() const;

 private:
  struct Impl;
  explicit FeatureExtractor(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Training from a catalogue: windows of the sessions' motion (LoadMotionWindows).
struct ExtractorTrainOptions {
  std::vector<std::string> sessions = {"train"};
  std::string source = "auto";
  int frames = 120;  // training window length (the longest crop)
  int stride = 30;
  FeatureExtractorOptions extractor;
  void Check() const;
};
// Trains the extractor on the sessions' windows; returns it with its report in *report.
FeatureExtractor TrainExtractorFromCatalog(const Catalog& catalog, const ExtractorTrainOptions& options,
                                           nlohmann::json* report);

// data-samples/models/handdiffuse_feature_extractor.pt of the source tree: the shipped extractor.
std::filesystem::path ShippedFeatureExtractorPath();

// The global representation of an aligned copy of each clip, [N, F, kGlobalFeatures]; every clip must
// have F frames.
at::Tensor EncodeGlobal(const std::vector<TwoHandMotionClip>& clips, const HandModels& models);

}  // namespace handrig
