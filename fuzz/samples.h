// Sample inputs for the fuzz targets' seed corpora and the mutation tests, made from data-samples/: the
// session's detections (also as CSV and DeepLabCut CSV), its true cameras as anipose, Pose2Sim and OpenCV
// calibration files, the recorder rigs, the ground truth .npy arrays and the stand-in .npz, and catalogue
// blobs in the layout FuzzCatalogBlobs reads.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace handrig::samples {

struct Sample {
  std::string name;  // file name the sample would have (its extension says the format)
  std::string bytes;
};

std::vector<Sample> DetectionJson(const std::filesystem::path& source_dir);
std::vector<Sample> DetectionCsv(const std::filesystem::path& source_dir);      // plain and DeepLabCut CSV
std::vector<Sample> CalibrationFiles(const std::filesystem::path& source_dir);  // .anipose.toml .pose2sim.toml .yml
std::vector<Sample> RigConfigs(const std::filesystem::path& source_dir);
std::vector<Sample> NpyFiles(const std::filesystem::path& source_dir);  // .npy under 64 KiB and the small .npz
std::vector<Sample> CatalogBlobs(const std::filesystem::path& source_dir);
std::vector<Sample> NodeMessages(const std::filesystem::path& source_dir);  // node conversations (fuzz_node_messages)

// The catalogue blob columns CatalogBlobs fills, in order; an input is, per column, a little-endian u16
// length and that many bytes (missing columns keep the sample's value).
inline constexpr int kBlobColumns = 12;

}  // namespace handrig::samples
