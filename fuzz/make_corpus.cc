// Writes the fuzz targets' seed corpora from data-samples/: make_corpus SOURCE_DIR OUT_DIR gives
// OUT_DIR/<target>/<sample> for every target (fuzz/samples.h).
#include <fmt/format.h>

#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>

#include "fuzz/samples.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: make_corpus SOURCE_DIR OUT_DIR\n";
    return 1;
  }
  namespace fs = std::filesystem;
  using namespace handrig::samples;
  const fs::path root = argv[1], out = argv[2];
  const std::pair<const char*, std::function<std::vector<Sample>(const fs::path&)>> targets[] = {
      {"fuzz_detection_json", DetectionJson},
      {"fuzz_detection_csv", DetectionCsv},
      {"fuzz_calibration", CalibrationFiles},
      {"fuzz_rig_config", RigConfigs},
      {"fuzz_npy", NpyFiles},
      {"fuzz_catalog_blobs", CatalogBlobs},
      {"fuzz_node_messages", NodeMessages},
  };
  for (const auto& [target, make] : targets) {
    const auto samples = make(root);
    fs::create_directories(out / target);
    for (const auto& s : samples) std::ofstream(out / target / s.name, std::ios::binary) << s.bytes;
    std::cout << fmt::format("{}: {} seeds\n", target, samples.size());
  }
  return 0;
}
