#include "triangulation/keypoint_formats.h"

#include <fmt/format.h>
#include <toml++/toml.h>

#include <algorithm>
#include <array>
#include <bit>
#include <charconv>
#include <cmath>
#include <limits>
#include <map>

#include "core/error.h"
#include "core/number.h"
#include "core/paths.h"
#include "core/skeleton.h"

namespace handrig {

const char* FormatName(KeypointFormat format) {
  switch (format) {
    case KeypointFormat::kAuto:
      return "auto";
    case KeypointFormat::kMediapipe:
      return "mediapipe";
    case KeypointFormat::kTasks:
      return "tasks";
    case KeypointFormat::kOpenPose:
      return "openpose";
    case KeypointFormat::kCsv:
      return "csv";
    case KeypointFormat::kDlc:
      return "dlc";
  }
  return "?";
}

KeypointFormat ParseFormatName(const std::string& name) {
  for (auto f : {KeypointFormat::kAuto, KeypointFormat::kMediapipe, KeypointFormat::kTasks, KeypointFormat::kOpenPose,
                 KeypointFormat::kCsv, KeypointFormat::kDlc})
    if (name == FormatName(f)) return f;
  ThrowInput("--format '{}': expected auto, mediapipe, tasks, openpose, csv or dlc", name);
}

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// Accepted range of a detected coordinate in pixels (|x|, |y|): points may lie off the image, not a million
// pixels off it. Larger values (1e308, a file in another unit) are refused before they are cast to f32.
constexpr double kMaxPixel = 1e6;

// A coordinate as stored (f32 pixels): checked against the accepted range before the cast, naming the field
// only when it is out of range (the hot path builds no strings).
template <typename Name>
inline float Pixel(double v, Name&& name) {
  if (v >= -kMaxPixel && v <= kMaxPixel) [[likely]]
    return static_cast<float>(v);
  CheckRange(v, std::string(name()) + " (pixels)", -kMaxPixel, kMaxPixel);
  return kNaN;  // not reached: CheckRange throws
}

struct HandIn {
  std::array<float, kJointsPerHand * 3> xyc;
  double score = 1;
  int label = -1;                // as written in the file: 0 "Left", 1 "Right"
  int per_landmark = 0;          // landmarks with their own confidence
  bool zero_confidence = false;  // confidence members 0 on every landmark (a fill): the hand's score instead
};

// A field name for error messages, formatted only when there is an error: "<array>[<index>]<suffix>".
struct FieldRef {
  const char* array;
  size_t index;
  const char* suffix;
};
inline std::string Str(const FieldRef& f) { return fmt::format("{}[{}]{}", f.array, f.index, f.suffix); }
inline std::string Str(std::string_view s) { return std::string(s); }

// Short keys compared without a memcmp call.
inline bool KeyIs(std::string_view key, std::string_view want) {
  if (key.size() != want.size()) return false;
  for (size_t i = 0; i < key.size(); ++i)
    if (key[i] != want[i]) return false;
  return true;
}

template <typename Name>
int LabelOf(std::string_view label, Name&& name) {
  if (label == "Left" || label == "left" || label == "LEFT") return 0;
  if (label == "Right" || label == "right" || label == "RIGHT") return 1;
  ThrowInput("{}: label '{}' is neither Left nor Right", name(), label);
}

double NumberOf(const JsonDocument& doc, const JsonNode& n, std::string_view field) {
  if (n.kind != JsonNode::kNumber) ThrowInput("{}: expected a number, found {}", field, JsonKindName(n.kind));
  if (!std::isfinite(n.number)) ThrowInput("{}: {} is not a finite number", field, doc.String(n));
  return n.number;
}

// The same, naming the field only when something is wrong (the hot path builds no strings).
template <typename Name>
inline double NumberAt(const JsonDocument& doc, const JsonNode& n, Name&& name) {
  if (n.kind == JsonNode::kNumber && std::isfinite(n.number)) [[likely]]
    return n.number;
  return NumberOf(doc, n, name());
}

template <typename F>
const JsonNode& Member(const JsonDocument& doc, const JsonNode& object, std::string_view key, const F& field,
                       JsonNode::Kind kind) {
  const JsonNode* n = doc.Find(object, key);
  if (!n) ThrowInput("{}: member '{}' is missing", Str(field), key);
  if (n->kind != kind)
    ThrowInput("{}.{}: expected {}, found {}", Str(field), key, JsonKindName(kind), JsonKindName(n->kind));
  return *n;
}

template <typename F>
double Confidence(double c, const F& field) {
  if (!(c >= 0 && c <= 1)) ThrowInput("{}: confidence {} is outside [0, 1]", Str(field), c);
  return c;
}

// The landmarks' own confidence members, the most trusted first.
constexpr std::array<std::string_view, 3> kConfidenceKeys = {"score", "visibility", "presence"};

// 21 landmark objects {x, y[, z][, score|visibility|presence]} in normalised coordinates. A confidence member
// that is exactly 0 on every landmark of the hand is a fill, not a measurement (MediaPipe's hand model computes
// no visibility or presence; its Tasks API writes 0 for both): the next member counts, else the hand's score.
template <typename F>
void ReadLandmarks(const JsonDocument& doc, const JsonNode& array, const ParseContext& ctx, const F& field,
                   HandIn* hand) {
  if (array.kind != JsonNode::kArray) ThrowInput("{}: expected an array of landmarks", Str(field));
  if (array.count != kJointsPerHand)
    ThrowInput("{}: {} landmarks, expected {}", Str(field), array.count, kJointsPerHand);
  auto name = [&](int j, std::string_view member) { return fmt::format("{}[{}]{}", Str(field), j, member); };
  std::array<std::array<double, kConfidenceKeys.size()>, kJointsPerHand> conf;
  std::array<uint8_t, kJointsPerHand> has{};  // bit k: landmark j has member k
  unsigned seen = 0, nonzero = 0;             // bit k: some landmark has member k (non-zero)
  int j = 0;
  for (uint32_t i = array.first; i; i = doc.node(i).next, ++j) {
    const JsonNode& lm = doc.node(i);
    if (lm.kind != JsonNode::kObject) ThrowInput("{}: expected a landmark object", name(j, ""));
    const JsonNode *x = nullptr, *y = nullptr;
    std::array<const JsonNode*, kConfidenceKeys.size()> c{};
    for (uint32_t m = lm.first; m; m = doc.node(m).next) {
      const JsonNode& member = doc.node(m);
      const std::string_view key = doc.Key(member);
      switch (key.size()) {  // x, y, z, score, presence, visibility
        case 1:
          if (key[0] == 'x') x = &member;
          if (key[0] == 'y') y = &member;
          break;
        case 5:
          if (KeyIs(key, kConfidenceKeys[0])) c[0] = &member;
          break;
        case 10:
          if (KeyIs(key, kConfidenceKeys[1])) c[1] = &member;
          break;
        case 8:
          if (KeyIs(key, kConfidenceKeys[2])) c[2] = &member;
          break;
      }
    }
    if (!x || !y) ThrowInput("{}: x or y is missing", name(j, ""));
    const double xn = NumberAt(doc, *x, [&] { return name(j, ".x"); });
    const double yn = NumberAt(doc, *y, [&] { return name(j, ".y"); });
    for (size_t k = 0; k < c.size(); ++k)
      if (c[k]) {
        const double v = NumberAt(doc, *c[k], [&] { return name(j, fmt::format(".{}", kConfidenceKeys[k])); });
        conf[j][k] = v;
        has[j] |= 1u << k;
        nonzero |= static_cast<unsigned>(v != 0) << k;
      }
    seen |= has[j];
    hand->xyc[j * 3] = Pixel(xn * ctx.width - 0.5, [&] { return name(j, ".x"); });
    hand->xyc[j * 3 + 1] = Pixel(yn * ctx.height - 0.5, [&] { return name(j, ".y"); });
  }
  for (j = 0; j < kJointsPerHand; ++j) {
    const unsigned usable = has[j] & nonzero;  // members 0 on every landmark are passed over
    if (!usable) {
      hand->xyc[j * 3 + 2] = kNaN;  // the hand's score fills it in
      continue;
    }
    const int k = std::countr_zero(usable);
    const double v = conf[j][k];
    if (!(v >= 0 && v <= 1)) Confidence(v, name(j, fmt::format(".{}", kConfidenceKeys[k])));
    hand->xyc[j * 3 + 2] = static_cast<float>(v);
    ++hand->per_landmark;
  }
  hand->zero_confidence = hand->per_landmark == 0 && seen != 0;
}

// {index, score, label | category_name | categoryName | display_name | displayName}
template <typename F>
void ReadCategory(const JsonDocument& doc, const JsonNode& cat, const F& field, HandIn* hand) {
  if (cat.kind != JsonNode::kObject) ThrowInput("{}: expected a classification object", Str(field));
  if (const JsonNode* s = doc.Find(cat, "score"))
    hand->score = Confidence(NumberAt(doc, *s, [&] { return Str(field) + ".score"; }), field);
  for (const char* key : {"label", "category_name", "categoryName", "display_name", "displayName"}) {
    if (const JsonNode* l = doc.Find(cat, key)) {
      if (l->kind != JsonNode::kString) ThrowInput("{}.{}: expected a string", Str(field), key);
      hand->label = LabelOf(doc.String(*l), [&] { return Str(field) + "." + key; });
      return;
    }
  }
  ThrowInput("{}: no label (label, category_name or categoryName)", Str(field));
}

// Puts the hands into the two slots by label (after the convention), the higher score first.
void Assign(std::vector<HandIn>& hands, const ParseContext& ctx, ParsedView* out) {
  std::stable_sort(hands.begin(), hands.end(), [](const HandIn& a, const HandIn& b) { return a.score > b.score; });
  std::array<bool, 2> used{};
  for (HandIn& h : hands) {
    int slot = ctx.handedness == Handedness::kMirrored ? 1 - h.label : h.label;
    if (used[slot]) {
      if (used[1 - slot]) {
        ++out->dropped_hands;
        continue;
      }
      slot = 1 - slot;
      ++out->duplicate_labels;
    }
    used[slot] = true;
    ++out->hands;
    out->per_landmark_scores += h.per_landmark;
    out->zero_confidence_hands += h.zero_confidence;
    for (int j = 0; j < kJointsPerHand; ++j) {
      float* p = &out->points[(slot * kJointsPerHand + j) * 3];
      p[0] = h.xyc[j * 3];
      p[1] = h.xyc[j * 3 + 1];
      p[2] = std::isnan(h.xyc[j * 3 + 2]) ? static_cast<float>(h.score) : h.xyc[j * 3 + 2];
      if (std::isnan(p[0]) || std::isnan(p[1])) p[0] = p[1] = p[2] = kNaN;
    }
  }
}

void ReadFrameFields(const JsonDocument& doc, const JsonNode& root, ParsedView* out) {
  if (const JsonNode* f = doc.Find(root, "frame")) {
    const double v = NumberOf(doc, *f, "frame");
    if (v != std::floor(v) || v < 0) ThrowInput("frame: {} is not a frame index", doc.String(*f));
    out->frame = CheckedInt<int64_t>(v, "frame", 0, kMaxFrameIndex);
  }
  if (const JsonNode* t = doc.Find(root, "timestamp_s")) out->timestamp_s = NumberOf(doc, *t, "timestamp_s");
  if (const JsonNode* t = doc.Find(root, "timestamp_ms")) out->timestamp_s = NumberOf(doc, *t, "timestamp_ms") / 1000.0;
}

// An object without the member that names its layout: "no hands" when each of its members is a frame field
// or a layout's other member with nothing in it ({}, {"image": {}}, {"handedness": []}); anything else is no
// known layout, an error naming the keys (never an empty frame).
void CheckNoHands(const JsonDocument& doc, const JsonNode& root) {
  static constexpr std::array<std::pair<std::string_view, std::string_view>, 8> kOthers = {{
      {"multi_handedness", "multi_hand_landmarks"},
      {"multi_hand_world_landmarks", "multi_hand_landmarks"},
      {"multiHandedness", "multiHandLandmarks"},
      {"multiHandWorldLandmarks", "multiHandLandmarks"},
      {"handedness", "landmarks (hand_landmarks or landmarks)"},
      {"handednesses", "landmarks (hand_landmarks or landmarks)"},
      {"hand_world_landmarks", "landmarks (hand_landmarks or landmarks)"},
      {"worldLandmarks", "landmarks (hand_landmarks or landmarks)"},
  }};
  bool unknown = false;
  for (uint32_t m = root.first; m; m = doc.node(m).next) {
    const JsonNode& member = doc.node(m);
    const std::string_view key = doc.Key(member);
    // Frame fields, and the legacy web solution's `image` (an ImageBitmap or canvas: JSON.stringify gives {}).
    if (key == "frame" || key == "timestamp_s" || key == "timestamp_ms" || key == "image") continue;
    const auto other = std::find_if(kOthers.begin(), kOthers.end(), [&](const auto& o) { return o.first == key; });
    if (other == kOthers.end()) {
      unknown = true;
    } else if (member.kind == JsonNode::kArray && member.count > 0) {
      ThrowInput("{}: {} entries but no {}", key, member.count, other->second);
    }
  }
  if (!unknown) return;
  std::string keys;
  int n = 0;
  for (uint32_t m = root.first; m; m = doc.node(m).next, ++n)
    if (n < 12) keys += fmt::format("{}\"{}\"", n ? ", " : "", doc.Key(doc.node(m)));
  if (n > 12) keys += fmt::format(" and {} more", n - 12);
  ThrowInput(
      "no known detection layout: the object's keys are {} (Mediapipe legacy: multi_hand_landmarks or "
      "multiHandLandmarks; Mediapipe Tasks: hand_landmarks or landmarks; OpenPose: people; no hands: {{}} or empty "
      "lists)",
      keys);
}

// The legacy solution: Python's MessageToDict (`multi_hand_landmarks[h].landmark[i]`,
// `multi_handedness[h].classification[0]`) or the web solution's JSON.stringify (`multiHandLandmarks[h][i]`,
// `multiHandedness[h]`).
void ParseMediapipe(const JsonDocument& doc, const JsonNode& root, const ParseContext& ctx, ParsedView* out) {
  std::vector<HandIn> hands;
  const JsonNode* landmarks = doc.Find(root, "multi_hand_landmarks");
  const bool web = !landmarks && (landmarks = doc.Find(root, "multiHandLandmarks"));
  const char* lm_key = web ? "multiHandLandmarks" : "multi_hand_landmarks";
  const char* hd_key = web ? "multiHandedness" : "multi_handedness";
  if (!landmarks) CheckNoHands(doc, root);
  if (landmarks && landmarks->kind != JsonNode::kNull) {
    if (landmarks->kind != JsonNode::kArray) ThrowInput("{}: expected an array", lm_key);
    const JsonNode* labels = doc.Find(root, hd_key);
    if (!labels || labels->kind != JsonNode::kArray) ThrowInput("{}: missing; the hands cannot be told apart", hd_key);
    if (labels->count != landmarks->count)
      ThrowInput("{}: {} entries for {} hands", hd_key, labels->count, landmarks->count);
    const auto lms = doc.Children(*landmarks);
    const auto cls = doc.Children(*labels);
    for (size_t h = 0; h < lms.size(); ++h) {
      HandIn hand;
      const FieldRef hf{lm_key, h, ""};
      const FieldRef cf{hd_key, h, ""};
      if (web) {
        ReadLandmarks(doc, *lms[h], ctx, hf, &hand);
        ReadCategory(doc, *cls[h], cf, &hand);
      } else {
        if (lms[h]->kind != JsonNode::kObject) ThrowInput("{}: expected an object", Str(hf));
        ReadLandmarks(doc, Member(doc, *lms[h], "landmark", hf, JsonNode::kArray), ctx,
                      FieldRef{lm_key, h, ".landmark"}, &hand);
        if (cls[h]->kind != JsonNode::kObject) ThrowInput("{}: expected an object", Str(cf));
        const JsonNode& classification = Member(doc, *cls[h], "classification", cf, JsonNode::kArray);
        if (classification.count < 1) ThrowInput("{}.classification: empty", Str(cf));
        ReadCategory(doc, doc.node(classification.first), FieldRef{hd_key, h, ".classification[0]"}, &hand);
      }
      hands.push_back(hand);
    }
  }
  Assign(hands, ctx, out);
}

void ParseTasks(const JsonDocument& doc, const JsonNode& root, const ParseContext& ctx, ParsedView* out) {
  const char* lm_key = doc.Find(root, "hand_landmarks") ? "hand_landmarks" : "landmarks";
  const JsonNode* landmarks = doc.Find(root, lm_key);
  if (!landmarks) CheckNoHands(doc, root);
  std::vector<HandIn> hands;
  if (landmarks && landmarks->kind != JsonNode::kNull) {
    if (landmarks->kind != JsonNode::kArray) ThrowInput("{}: expected an array", lm_key);
    const char* hd_key = doc.Find(root, "handedness") ? "handedness" : "handednesses";
    const JsonNode* labels = doc.Find(root, hd_key);
    if (!labels || labels->kind != JsonNode::kArray) ThrowInput("handedness: missing; the hands cannot be told apart");
    if (labels->count != landmarks->count)
      ThrowInput("{}: {} entries for {} hands", hd_key, labels->count, landmarks->count);
    const auto lms = doc.Children(*landmarks);
    const auto cls = doc.Children(*labels);
    for (size_t h = 0; h < lms.size(); ++h) {
      HandIn hand;
      ReadLandmarks(doc, *lms[h], ctx, FieldRef{lm_key, h, ""}, &hand);
      const FieldRef cf{hd_key, h, ""};
      if (cls[h]->kind != JsonNode::kArray || cls[h]->count < 1) ThrowInput("{}: expected a non-empty array", Str(cf));
      ReadCategory(doc, doc.node(cls[h]->first), FieldRef{hd_key, h, "[0]"}, &hand);
      hands.push_back(hand);
    }
  }
  Assign(hands, ctx, out);
}

void ParseOpenPose(const JsonDocument& doc, const JsonNode& root, const ParseContext& ctx, ParsedView* out) {
  const JsonNode& people = Member(doc, root, "people", "(root)", JsonNode::kArray);
  std::vector<std::vector<HandIn>> persons;
  std::vector<double> totals;
  int p = 0;
  for (uint32_t i = people.first; i; i = doc.node(i).next, ++p) {
    const JsonNode& person = doc.node(i);
    const std::string pf = fmt::format("people[{}]", p);
    if (person.kind != JsonNode::kObject) ThrowInput("{}: expected an object", pf);
    std::vector<HandIn> hands;
    double total = 0;
    for (int label = 0; label < 2; ++label) {
      const char* key = label == 0 ? "hand_left_keypoints_2d" : "hand_right_keypoints_2d";
      const JsonNode* arr = doc.Find(person, key);
      if (!arr || arr->kind == JsonNode::kNull || (arr->kind == JsonNode::kArray && arr->count == 0)) continue;
      const std::string f = pf + "." + key;
      if (arr->kind != JsonNode::kArray) ThrowInput("{}: expected an array", f);
      if (arr->count != kJointsPerHand * 3) ThrowInput("{}: {} values, expected {}", f, arr->count, kJointsPerHand * 3);
      HandIn hand;
      hand.label = label;
      int k = 0, present = 0;
      double sum = 0;
      for (uint32_t v = arr->first; v; v = doc.node(v).next, ++k)
        hand.xyc[k] = Pixel(NumberAt(doc, doc.node(v), [&] { return fmt::format("{}[{}]", f, k); }),
                            [&] { return fmt::format("{}[{}]", f, k); });
      for (int j = 0; j < kJointsPerHand; ++j) {
        float* q = &hand.xyc[j * 3];
        if (q[0] == 0 && q[1] == 0 && q[2] == 0) {  // OpenPose writes zeros for a joint it did not find
          q[0] = q[1] = q[2] = kNaN;
          continue;
        }
        if (!(q[2] >= 0 && q[2] <= 1)) Confidence(q[2], fmt::format("{}[{}]", f, j * 3 + 2));
        sum += q[2];
        ++present;
      }
      if (present == 0) continue;
      hand.score = sum / present;
      hand.per_landmark = kJointsPerHand;
      total += sum;
      hands.push_back(hand);
    }
    persons.push_back(std::move(hands));
    totals.push_back(total);
  }
  if (persons.empty()) return;
  // One subject per session: the most confident person; the others' hands are dropped (and counted).
  const size_t best = std::max_element(totals.begin(), totals.end()) - totals.begin();
  for (size_t i = 0; i < persons.size(); ++i)
    if (i != best) out->dropped_hands += static_cast<int>(persons[i].size());
  (void)ctx;
  Assign(persons[best], ctx, out);
}

}  // namespace

ParsedView ParseDetectionJson(const JsonDocument& doc, const ParseContext& ctx) {
  ParsedView out;
  out.points.fill(kNaN);
  const JsonNode& root = doc.root();
  if (root.kind != JsonNode::kObject) ThrowInput("(root): expected an object, found {}", JsonKindName(root.kind));
  KeypointFormat format = ctx.format;
  if (format == KeypointFormat::kAuto || format == KeypointFormat::kCsv || format == KeypointFormat::kDlc) {
    // CSV and DeepLabCut name the tables; a JSON entry is detected from its content as with auto.
    if (doc.Find(root, "people"))
      format = KeypointFormat::kOpenPose;
    else if (doc.Find(root, "hand_landmarks") || doc.Find(root, "landmarks"))
      format = KeypointFormat::kTasks;
    else
      format = KeypointFormat::kMediapipe;  // Python or web; also "no hands" ({}) and no known layout (an error)
  }
  out.format = format;
  ReadFrameFields(doc, root, &out);
  switch (format) {
    case KeypointFormat::kOpenPose:
      ParseOpenPose(doc, root, ctx, &out);
      break;
    case KeypointFormat::kTasks:
      ParseTasks(doc, root, ctx, &out);
      break;
    default:
      ParseMediapipe(doc, root, ctx, &out);
      break;
  }
  return out;
}

namespace {

// Line by line over a CSV text: the line without its '\r', its 1-based number, and whether it ran to the
// end of the text without a newline (a truncated last line, named in errors).
struct CsvLines {
  std::string_view text;
  size_t pos = 0;
  int line_no = 0;
  bool Next(std::string_view* line, bool* last_line) {
    if (pos >= text.size()) return false;
    size_t end = text.find('\n', pos);
    *last_line = end == std::string_view::npos;
    if (*last_line) end = text.size();
    *line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
    return true;
  }
};

std::vector<std::string_view> SplitCsv(std::string_view line) {
  std::vector<std::string_view> out;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    std::string_view cell =
        line.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start);
    while (!cell.empty() && (cell.front() == ' ' || cell.front() == '\t')) cell.remove_prefix(1);
    while (!cell.empty() && (cell.back() == ' ' || cell.back() == '\t' || cell.back() == '\r')) cell.remove_suffix(1);
    out.push_back(cell);
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  return out;
}

double CsvNumber(std::string_view cell, int line, const char* column) {
  double v = 0;
  const auto [end, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), v);
  if (cell.empty() || ec != std::errc() || end != cell.data() + cell.size())
    ThrowInput("line {}, column '{}': '{}' is not a number", line, column, cell);
  if (!std::isfinite(v)) ThrowInput("line {}, column '{}': {} is not a finite number", line, column, cell);
  return v;
}

int CsvJoint(std::string_view cell, int line) {
  for (int j = 0; j < kJointsPerHand; ++j)
    if (cell == JointName(static_cast<Joint>(j)) || cell == JointShortName(static_cast<Joint>(j))) return j;
  const double v = CsvNumber(cell, line, "joint");
  if (v != std::floor(v) || v < 0 || v >= kJointsPerHand)
    ThrowInput("line {}, column 'joint': '{}' is not a joint (0..20 or a Mediapipe name)", line, cell);
  return static_cast<int>(v);
}

}  // namespace

namespace {

std::string Lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

// A hand joint 0..20 from a Mediapipe name, a short name (any case) or a number.
std::optional<int> HandJoint(std::string_view name) {
  const std::string n = Lower(name);
  for (int j = 0; j < kJointsPerHand; ++j)
    if (n == Lower(JointName(static_cast<Joint>(j))) || n == Lower(JointShortName(static_cast<Joint>(j)))) return j;
  int v = -1;
  const auto [end, ec] = std::from_chars(n.data(), n.data() + n.size(), v);
  if (!n.empty() && ec == std::errc() && end == n.data() + n.size() && v >= 0 && v < kJointsPerHand) return v;
  return std::nullopt;
}

// "left_WRIST", "L-thumb0", "wrist_r", "Right.INDEX_FINGER_TIP" -> frame joint.
std::optional<int> DefaultJoint(std::string_view bodypart) {
  const std::string b = Lower(bodypart);
  for (const auto& [hand, names] :
       {std::pair{0, std::array<const char*, 2>{"left", "l"}}, std::pair{1, std::array<const char*, 2>{"right", "r"}}})
    for (const char* name : names)
      for (char sep : {'_', '-', '.', ' '}) {
        const std::string prefix = std::string(name) + sep, suffix = std::string(1, sep) + name;
        std::optional<int> j;
        if (b.size() > prefix.size() && b.starts_with(prefix)) j = HandJoint(b.substr(prefix.size()));
        if (!j && b.size() > suffix.size() && b.ends_with(suffix)) j = HandJoint(b.substr(0, b.size() - suffix.size()));
        if (j) return hand * kJointsPerHand + *j;
      }
  return std::nullopt;
}

}  // namespace

std::optional<int> JointMap::Lookup(const std::string& bodypart) const {
  if (ignore.count(bodypart)) return std::nullopt;
  const auto it = joints.find(bodypart);
  if (it != joints.end()) return it->second;
  if (use_default)
    if (const auto j = DefaultJoint(bodypart)) return j;
  ThrowInput(
      "bodypart '{}' is not a hand joint in {}: map it in a --joint-map file ([bodyparts] {} = \"left:WRIST\") "
      "or list it in its ignore",
      bodypart, source, bodypart);
}

JointMap ReadJointMap(const std::filesystem::path& path) {
  ExpectFile(path, "--joint-map");
  toml::table root;
  try {
    root = toml::parse_file(path.string());
  } catch (const toml::parse_error& e) {
    ThrowInput("{}:{}: {}", path.string(), e.source().begin.line, e.description());
  }
  JointMap map;
  map.source = path.string();
  map.use_default = root["default_names"].value<bool>().value_or(false);
  std::optional<int> hand;
  if (const auto* h = root.get("hand")) {
    const auto v = h->value<std::string>();
    if (!v || (*v != "left" && *v != "right")) ThrowInput("{}: hand: must be \"left\" or \"right\"", path.string());
    hand = *v == "left" ? 0 : 1;
  }
  if (const auto* ignore = root.get("ignore")) {
    const auto* arr = ignore->as_array();
    if (!arr) ThrowInput("{}: ignore: must be an array of bodypart names", path.string());
    for (const auto& e : *arr) {
      const auto v = e.value<std::string>();
      if (!v) ThrowInput("{}: ignore: must be an array of bodypart names", path.string());
      map.ignore.insert(*v);
    }
  }
  const auto* parts = root["bodyparts"].as_table();
  if (!parts && !map.use_default) ThrowInput("{}: no [bodyparts] table (bodypart = \"left:WRIST\")", path.string());
  if (parts)
    for (const auto& [key, node] : *parts) {
      const std::string where = fmt::format("{}: bodyparts.{}", path.string(), key.str());
      const auto v = node.value<std::string>();
      if (!v) ThrowInput("{}: must be a string such as \"left:WRIST\"", where);
      const auto colon = v->find(':');
      int h = -1;
      std::string joint = *v;
      if (colon != std::string::npos) {
        const std::string hand_name = Lower(v->substr(0, colon));
        h = hand_name == "left" ? 0 : hand_name == "right" ? 1 : -2;
        if (h == -2) ThrowInput("{}: '{}' names no hand (left or right)", where, *v);
        joint = v->substr(colon + 1);
      } else if (hand) {
        h = *hand;
      } else {
        ThrowInput("{}: '{}' names no hand: write \"left:{}\" or set hand = \"left\" at the top", where, *v, *v);
      }
      const auto j = HandJoint(joint);
      if (!j)
        ThrowInput("{}: '{}' is not a joint (a Mediapipe name, a short name such as thumb0, or 0..20)", where, joint);
      map.joints[std::string(key.str())] = h * kJointsPerHand + *j;
    }
  return map;
}

std::vector<CsvFrame> DlcTableToViews(const std::vector<std::string>& bodyparts, const std::vector<std::string>& coords,
                                      const std::vector<int64_t>& frames, const std::vector<double>& values,
                                      const ParseContext& ctx) {
  static const JointMap kDefault;
  const JointMap& map = ctx.joint_map ? *ctx.joint_map : kDefault;
  const size_t columns = bodyparts.size();
  HR_CHECK(coords.size() == columns && values.size() == frames.size() * columns, "DLC table shape");
  // Per column: the frame joint and which of x, y, likelihood it holds (-1: a bodypart that is not a joint).
  std::vector<int> joint(columns, -1), coord(columns, -1);
  std::map<std::pair<int, int>, std::string> seen;  // (joint, coord) -> bodypart
  for (size_t c = 0; c < columns; ++c) {
    const auto j = map.Lookup(bodyparts[c]);
    if (!j) continue;
    const int k = coords[c] == "x" ? 0 : coords[c] == "y" ? 1 : coords[c] == "likelihood" ? 2 : -1;
    if (k < 0) ThrowInput("bodypart '{}': coordinate '{}' is not x, y or likelihood", bodyparts[c], coords[c]);
    const auto [it, fresh] = seen.emplace(std::pair{*j, k}, bodyparts[c]);
    if (!fresh)
      ThrowInput("bodyparts '{}' and '{}' both map to joint {} ({})", it->second, bodyparts[c], *j,
                 JointName(static_cast<Joint>(*j % kJointsPerHand)));
    joint[c] = ctx.handedness == Handedness::kMirrored ? (*j + kJointsPerHand) % kFrameJoints : *j;
    coord[c] = k;
  }
  for (const auto& [key, name] : seen)
    if (key.second < 2 && !seen.count({key.first, 1 - key.second}))
      ThrowInput("bodypart '{}' has {} but no {}", name, key.second ? "y" : "x", key.second ? "x" : "y");
  std::vector<CsvFrame> out(frames.size());
  for (size_t f = 0; f < frames.size(); ++f) {
    CsvFrame& cf = out[f];
    cf.view.points.fill(kNaN);
    cf.view.format = KeypointFormat::kDlc;
    cf.view.frame = frames[f];
    for (size_t c = 0; c < columns; ++c)
      if (joint[c] >= 0) {
        const double v = values[f * columns + c];
        float& slot = cf.view.points[joint[c] * 3 + coord[c]];
        auto name = [&] { return fmt::format("frame {}, bodypart '{}' {}", frames[f], bodyparts[c], coords[c]); };
        if (std::isnan(v)) {
          slot = kNaN;  // not found
        } else if (coord[c] == 2) {
          if (!(v >= 0 && v <= 1)) ThrowInput("{}: {} is outside [0, 1]", name(), v);
          slot = static_cast<float>(v);
        } else {
          slot = Pixel(v, name);
        }
      }
    // A joint needs both coordinates; a missing likelihood counts as certain (as the importer's CSV).
    std::array<bool, kHands> hand{};
    int present = 0, scored = 0;
    for (int j = 0; j < kFrameJoints; ++j) {
      float* p = &cf.view.points[j * 3];
      if (!std::isfinite(p[0]) || !std::isfinite(p[1])) {
        p[0] = p[1] = p[2] = kNaN;
        continue;
      }
      ++present;
      if (std::isfinite(p[2]))
        ++scored;
      else
        p[2] = 1.0f;
      if (!(p[2] >= 0 && p[2] <= 1))
        ThrowInput("frame {}: the likelihood {} of joint {} is outside [0, 1]", frames[f], p[2], j);
      hand[j / kJointsPerHand] = true;
    }
    cf.view.hands = hand[0] + hand[1];
    // Every joint found has its own likelihood (joints DLC did not find are absent, not scored by the hand).
    cf.view.per_landmark_scores = present > 0 && scored == present ? cf.view.hands * kJointsPerHand : scored;
  }
  return out;
}

std::vector<CsvFrame> ParseDlcCsv(std::string_view text, const ParseContext& ctx) {
  std::vector<std::vector<std::string_view>> header;
  std::vector<int64_t> frames;
  std::vector<double> values;
  std::vector<int> lines;
  CsvLines lines_in{text};
  const int& line_no = lines_in.line_no;
  std::string_view line;
  bool last_line = false;
  while (lines_in.Next(&line, &last_line)) {
    if (line.empty()) continue;
    const auto cells = SplitCsv(line);
    if (header.size() < 3) {
      static constexpr const char* kRows[] = {"scorer", "bodyparts", "coords"};
      if (cells[0] != kRows[header.size()]) {
        if (header.size() == 1 && cells[0] == "individuals")
          ThrowInput(
              "line {}: a multi-animal DeepLabCut file (individuals row) is not supported: export one "
              "individual per file",
              line_no);
        ThrowInput("line {}: DeepLabCut's header row '{}' expected, got '{}'", line_no, kRows[header.size()], cells[0]);
      }
      if (!header.empty() && cells.size() != header[0].size())
        ThrowInput("line {}: {} cells, the scorer row has {}", line_no, cells.size(), header[0].size());
      header.push_back(cells);
      continue;
    }
    if (cells.size() != header[0].size())
      ThrowInput("line {}: {} cells, the header has {}{}", line_no, cells.size(), header[0].size(),
                 last_line ? " (truncated last line?)" : "");
    // The index column: a frame number (analysed videos) or an image path ending in digits (labelled frames).
    std::string_view index = cells[0];
    const size_t dot = index.rfind('.');
    if (dot != std::string_view::npos && index.find_first_not_of("0123456789") != std::string_view::npos)
      index = index.substr(0, dot);
    size_t digits = index.size();
    while (digits > 0 && index[digits - 1] >= '0' && index[digits - 1] <= '9') --digits;
    if (digits == index.size()) ThrowInput("line {}, column 1: '{}' is not a frame number", line_no, cells[0]);
    const int64_t frame = ParseInt(index.substr(digits), fmt::format("line {}, column 1 (frame)", line_no), 0,
                                   kMaxFrameIndex);
    frames.push_back(frame);
    lines.push_back(line_no);
    for (size_t c = 1; c < cells.size(); ++c) {
      const std::string_view cell = cells[c];
      if (cell.empty() || cell == "nan" || cell == "NaN") {
        values.push_back(std::numeric_limits<double>::quiet_NaN());
        continue;
      }
      double v = 0;
      const auto [end_ptr, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), v);
      if (ec != std::errc() || end_ptr != cell.data() + cell.size() || !std::isfinite(v))
        ThrowInput("line {}, column {} ({} {}): '{}' is not a number", line_no, c + 1, header[1][c], header[2][c],
                   cell);
      values.push_back(v);
    }
  }
  if (header.size() < 3) ThrowInput("line {}: the file ends inside DeepLabCut's three header rows", line_no);
  std::vector<std::string> bodyparts, coords;
  for (size_t c = 1; c < header[0].size(); ++c) {
    bodyparts.emplace_back(header[1][c]);
    coords.emplace_back(header[2][c]);
  }
  std::vector<CsvFrame> out = DlcTableToViews(bodyparts, coords, frames, values, ctx);
  for (size_t i = 0; i < out.size(); ++i) out[i].line = lines[i];
  return out;
}

std::vector<CsvFrame> ParseDetectionCsv(std::string_view text, const ParseContext& ctx) {
  if (text.starts_with("scorer,") || ctx.format == KeypointFormat::kDlc) return ParseDlcCsv(text, ctx);
  std::vector<CsvFrame> out;
  CsvLines lines_in{text};
  const int& line_no = lines_in.line_no;
  int col_frame = -1, col_time = -1, col_hand = -1, col_joint = -1, col_x = -1, col_y = -1, col_conf = -1;
  size_t columns = 0;
  std::map<std::pair<int64_t, double>, size_t> index;  // (frame, timestamp) -> position in out
  std::string_view line;
  bool last_line = false;
  while (lines_in.Next(&line, &last_line)) {
    if (line.empty() || line.front() == '#') continue;
    const auto cells = SplitCsv(line);
    if (columns == 0) {
      columns = cells.size();
      for (size_t c = 0; c < cells.size(); ++c) {
        const std::string_view h = cells[c];
        int* slot = h == "frame"         ? &col_frame
                    : h == "timestamp_s" ? &col_time
                    : h == "hand"        ? &col_hand
                    : h == "joint"       ? &col_joint
                    : h == "x"           ? &col_x
                    : h == "y"           ? &col_y
                    : h == "confidence"  ? &col_conf
                                         : nullptr;
        if (!slot) ThrowInput("line 1: unknown column '{}' (the header is {})", h, kCsvHeader);
        *slot = static_cast<int>(c);
      }
      if ((col_frame < 0 && col_time < 0) || col_hand < 0 || col_joint < 0 || col_x < 0 || col_y < 0)
        ThrowInput("line 1: the header needs frame (or timestamp_s), hand, joint, x and y (got '{}')", line);
      continue;
    }
    if (cells.size() != columns) {
      ThrowInput("line {}: {} cells, the header has {}{}", line_no, cells.size(), columns,
                 last_line ? " (truncated last line?)" : "");
    }
    int64_t frame = -1;
    double time = std::numeric_limits<double>::quiet_NaN();
    if (col_frame >= 0) {
      const double f = CsvNumber(cells[col_frame], line_no, "frame");
      if (f != std::floor(f) || f < 0)
        ThrowInput("line {}, column 'frame': '{}' is not a frame index", line_no, cells[col_frame]);
      frame = CheckedInt<int64_t>(f, fmt::format("line {}, column 'frame'", line_no), 0, kMaxFrameIndex);
    }
    if (col_time >= 0) time = CsvNumber(cells[col_time], line_no, "timestamp_s");
    const std::string_view hand_cell = cells[col_hand];
    const auto key = std::make_pair(frame, std::isnan(time) ? -1.0 : time);
    auto it = index.find(key);
    if (it == index.end()) {
      CsvFrame f;
      f.view.points.fill(kNaN);
      f.view.format = KeypointFormat::kCsv;
      if (frame >= 0) f.view.frame = frame;
      if (!std::isnan(time)) f.view.timestamp_s = time;
      f.line = line_no;
      it = index.emplace(key, out.size()).first;
      out.push_back(f);
    }
    if (hand_cell.empty()) continue;  // "frame,,,,," : the detector ran on this frame and found no hand
    int label;
    if (hand_cell == "left" || hand_cell == "Left" || hand_cell == "L")
      label = 0;
    else if (hand_cell == "right" || hand_cell == "Right" || hand_cell == "R")
      label = 1;
    else
      ThrowInput("line {}, column 'hand': '{}' is neither left nor right", line_no, hand_cell);
    const int joint = CsvJoint(cells[col_joint], line_no);
    const double x = CsvNumber(cells[col_x], line_no, "x");
    const double y = CsvNumber(cells[col_y], line_no, "y");
    double c = 1.0;
    if (col_conf >= 0 && !cells[col_conf].empty()) {
      c = CsvNumber(cells[col_conf], line_no, "confidence");
      if (!(c >= 0 && c <= 1)) ThrowInput("line {}, column 'confidence': {} is outside [0, 1]", line_no, c);
    }
    ParsedView& v = out[it->second].view;
    const int slot = ctx.handedness == Handedness::kMirrored ? 1 - label : label;
    float* p = &v.points[(slot * kJointsPerHand + joint) * 3];
    if (!std::isnan(p[0]))
      ThrowInput("line {}: {} {} {} appears twice in this frame", line_no, hand_cell, "joint", joint);
    p[0] = Pixel(x, [&] { return fmt::format("line {}, column 'x'", line_no); });
    p[1] = Pixel(y, [&] { return fmt::format("line {}, column 'y'", line_no); });
    p[2] = static_cast<float>(c);
    ++v.per_landmark_scores;
  }
  if (columns == 0) ThrowInput("line 1: the header is missing (expected {})", kCsvHeader);
  for (CsvFrame& f : out) {
    for (int h = 0; h < kHands; ++h) {
      bool any = false;
      for (int j = 0; j < kJointsPerHand; ++j) any |= !std::isnan(f.view.points[(h * kJointsPerHand + j) * 3]);
      f.view.hands += any;
    }
  }
  return out;
}

}  // namespace handrig
