// Detector output formats -> one view's 42x3 keypoints (x, y in pixels, confidence; NaN where absent), in the
// subject's handedness. Formats: Mediapipe legacy solutions JSON, Mediapipe Tasks JSON (Python and JS field
// names), OpenPose JSON, and the documented CSV (docs/import.md).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/catalog.h"
#include "triangulation/json_scan.h"

namespace handrig {

enum class KeypointFormat { kAuto, kMediapipe, kTasks, kOpenPose, kCsv };
const char* FormatName(KeypointFormat format);
KeypointFormat ParseFormatName(const std::string& name);  // throws InputError

// What the file's hand labels mean: the subject's own hands, or the hands as seen in a mirrored image
// (Mediapipe's legacy solution labels a non-flipped camera image this way).
enum class Handedness { kSubject, kMirrored };

struct ParseContext {
  int width = 0, height = 0;  // image size: normalised coordinates -> pixels
  Handedness handedness = Handedness::kSubject;
  KeypointFormat format = KeypointFormat::kAuto;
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
};

// Parses one JSON detection (a per-frame file or one JSON Lines line). Throws InputError whose message names
// the field ("multi_hand_landmarks[1].landmark[4].x: NaN") but not the file: the caller prefixes that.
ParsedView ParseDetectionJson(const JsonDocument& doc, const ParseContext& context);

// One camera's CSV file, grouped by frame (or timestamp) in file order. Errors name "line N, column 'x'".
struct CsvFrame {
  ParsedView view;
  int line = 0;  // first line of the frame
};
std::vector<CsvFrame> ParseDetectionCsv(std::string_view text, const ParseContext& context);

// The CSV header the importer writes and documents.
inline constexpr const char* kCsvHeader = "frame,hand,joint,x,y,confidence";

}  // namespace handrig
