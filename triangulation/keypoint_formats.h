// Detector output formats -> one view's 42x3 keypoints (x, y in pixels, confidence; NaN where absent), in the
// subject's handedness. Formats: Mediapipe legacy solutions JSON (Python's MessageToDict or the web
// solution's JSON.stringify), Mediapipe Tasks JSON (Python and JS field names), OpenPose JSON, the documented CSV and
// DeepLabCut's CSV (its HDF5: triangulation/dlc_h5.h), with the bodypart -> joint map DeepLabCut files need
// (docs/import.md).
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <vector>

#include "core/catalog.h"
#include "triangulation/json_scan.h"

namespace handrig {

enum class KeypointFormat { kAuto, kMediapipe, kTasks, kOpenPose, kCsv, kDlc };
const char* FormatName(KeypointFormat format);
KeypointFormat ParseFormatName(const std::string& name);  // throws InputError

// What the file's hand labels mean: the subject's own hands, or the hands as seen in a mirrored image
// (Mediapipe's legacy solution labels a non-flipped camera image this way).
enum class Handedness { kSubject, kMirrored };

// DeepLabCut / anipose bodypart names -> frame joints (docs/import.md). The default knows the Mediapipe and the
// short names of both hands with a hand prefix or suffix ("left_WRIST", "R_thumb0", "index_tip_l", ...).
struct JointMap {
  std::map<std::string, int> joints;  // bodypart -> frame joint 0..41 (a file's map)
  std::set<std::string> ignore;       // bodyparts that are not hand joints (a file's `ignore`)
  std::string source = "the default map";
  bool use_default = true;  // no file: the default names
  // The frame joint of a bodypart; nullopt when it is ignored. InputError naming the bodypart and `source`.
  std::optional<int> Lookup(const std::string& bodypart) const;
};

// Reads a joint map TOML: `hand = "left" | "right"` (for joints named without a hand), `ignore = [...]`, and a
// table `[bodyparts]` of `name = "left:WRIST"` (or "right:4", "left:thumb0", or "WRIST" with `hand`).
// InputError naming the file and the key.
JointMap ReadJointMap(const std::filesystem::path& path);

struct ParseContext {
  int width = 0, height = 0;  // image size: normalised coordinates -> pixels
  Handedness handedness = Handedness::kSubject;
  KeypointFormat format = KeypointFormat::kAuto;
  const JointMap* joint_map = nullptr;  // DeepLabCut files (null: the default map)
};

struct ParsedView {
  Keypoints2d points;
  std::optional<int64_t> frame;       // "frame" member (JSON Lines) or CSV column
  std::optional<double> timestamp_s;  // "timestamp_s" / "timestamp_ms" member or CSV column
  KeypointFormat format = KeypointFormat::kAuto;
  int hands = 0;                // hands stored
  int duplicate_labels = 0;     // two hands with the same label: the weaker took the free slot
  int dropped_hands = 0;        // hands beyond the two slots (or extra OpenPose people)
  int per_landmark_scores = 0;  // landmarks that carried their own score/visibility/presence
  int zero_confidence_hands = 0;  // hands whose score/visibility/presence were 0 on every landmark: the hand's score
};

// Parses one JSON detection (a per-frame file or one JSON Lines line). Throws InputError whose message names
// the field ("multi_hand_landmarks[1].landmark[4].x: NaN") but not the file: the caller prefixes that.
ParsedView ParseDetectionJson(const JsonDocument& doc, const ParseContext& context);

// One camera's CSV file, grouped by frame (or timestamp) in file order. Errors name "line N, column 'x'". A
// DeepLabCut CSV (three header rows: scorer, bodyparts, coords) is recognised by its first cell and read with
// ParseDlcCsv.
struct CsvFrame {
  ParsedView view;
  int line = 0;  // first line of the frame
};
std::vector<CsvFrame> ParseDetectionCsv(std::string_view text, const ParseContext& context);

// DeepLabCut's CSV: rows scorer / bodyparts / coords (x, y, likelihood per bodypart), then one row per frame
// whose first cell is the frame index; bodyparts become joints through `context.joint_map`; empty cells (and
// NaN) are joints not found.
std::vector<CsvFrame> ParseDlcCsv(std::string_view text, const ParseContext& context);

// One DLC frame table (from a CSV or an HDF5 file) -> views: `bodyparts` and `coords` name the columns of
// `values` (frames x columns, row-major); `frames` are their indices.
std::vector<CsvFrame> DlcTableToViews(const std::vector<std::string>& bodyparts, const std::vector<std::string>& coords,
                                      const std::vector<int64_t>& frames, const std::vector<double>& values,
                                      const ParseContext& context);

// The CSV header the importer writes and documents.
inline constexpr const char* kCsvHeader = "frame,hand,joint,x,y,confidence";

}  // namespace handrig
