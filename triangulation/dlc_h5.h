// DeepLabCut's HDF5 output (pandas' "table" format, as DLC and anipose write it with to_hdf) -> views, read with
// the HDF5 C++ library: the frame table's index and values, and the column names pandas keeps as a pickled
// attribute.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "triangulation/keypoint_formats.h"

namespace handrig {

// The bodyparts and coordinates (x, y, likelihood) of the columns, the frame indices and the values (frames x
// columns) of the first pandas frame table in the file (DLC's key is "df_with_missing").
struct DlcTable {
  std::string key;  // the table's group, e.g. "df_with_missing"
  std::vector<std::string> bodyparts, coords;
  std::vector<int64_t> frames;
  std::vector<double> values;
};

// InputError naming the file (a file that is not HDF5, has no pandas table, or a multi-animal table).
DlcTable ReadDlcH5Table(const std::filesystem::path& path);

// The file's detections, as ParseDlcCsv gives them for DLC's CSV.
std::vector<CsvFrame> ReadDlcH5(const std::filesystem::path& path, const ParseContext& context);

}  // namespace handrig
