// OpenCV FileStorage YAML, read with libyaml instead of OpenCV's own parser. OpenCV 4.6's reader loops forever
// on some damaged files (three such inputs found by fuzz_calibration, docs/hardening.md) and allocates what a
// matrix header claims before reading its data; libyaml is a complete YAML 1.1 parser, fuzzed upstream, whose
// events are built here into a small tree under limits (depth, node count, no aliases). Writing stays with
// OpenCV (calibration/formats.cc), so the files handrig writes are OpenCV's own.
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace handrig {

struct YamlNode {
  enum class Kind { kScalar, kSequence, kMap };
  Kind kind = Kind::kScalar;
  std::string tag;     // as resolved by libyaml: "!!opencv-matrix" is "tag:yaml.org,2002:opencv-matrix"
  std::string text;    // a scalar's text
  bool plain = true;   // a scalar written without quotes (only those can be numbers)
  int line = 0;        // 1-based line where the node starts
  std::vector<YamlNode> items;                             // a sequence's items
  std::vector<std::string> keys;   // a map's keys, in file order, unique
  std::vector<YamlNode> values;    // and their values (two vectors: std::pair of an incomplete type is not allowed)

  bool IsScalar() const { return kind == Kind::kScalar; }
  bool IsSequence() const { return kind == Kind::kSequence; }
  bool IsMap() const { return kind == Kind::kMap; }
  // The value of `key` in a map; nullptr when absent or when this is not a map.
  const YamlNode* Find(std::string_view key) const;
};

// Limits of the tree: a calibration file needs depth 3 and a few thousand nodes.
inline constexpr int kYamlMaxDepth = 32;
inline constexpr size_t kYamlMaxNodes = 2'000'000;

// Parses one YAML document. OpenCV's first line "%YAML:1.0" (not a YAML 1.1 directive) is accepted as its
// header. Throws InputError naming `path`, the line and the problem (libyaml's own words for syntax errors); a
// second document, an alias, a key that is not a scalar, a repeated key, or a tree over the limits is refused.
YamlNode ParseOpenCvYaml(const std::string& text, const std::string& path);

// A scalar as a finite double / an integer in [lo, hi] / text; `where` names the key for the error, which also
// gives the node's line.
double YamlDouble(const YamlNode& node, const std::string& where);
long long YamlInt(const YamlNode& node, const std::string& where, long long lo, long long hi);
std::string YamlText(const YamlNode& node, const std::string& where);

}  // namespace handrig
