// A small, fast JSON reader for detector output: parses a document into a flat node array (no allocation per
// node once warm), reports errors with line and column, and accepts the NaN/Infinity tokens Python's json
// module writes so that the importer can name the field that holds them.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace handrig {

struct JsonNode {
  enum Kind : uint8_t { kNull, kFalse, kTrue, kNumber, kString, kArray, kObject };
  Kind kind = kNull;
  uint32_t key_offset = 0, key_length = 0;  // member name (raw, escapes kept) when inside an object
  uint32_t offset = 0, length = 0;          // string contents (raw) or the value's text
  uint32_t first = 0;                       // first child (0: none; node 0 is the root, never a child)
  uint32_t next = 0;                        // next sibling (0: none)
  uint32_t count = 0;                       // number of children
  double number = 0;
};

class JsonDocument {
 public:
  // Parses `text` (kept by reference: it must outlive the document). Returns false and sets *error to
  // "line L, column C: reason" when the text is not JSON.
  bool Parse(std::string_view text, std::string* error);

  const JsonNode& root() const { return nodes_[0]; }
  const JsonNode& node(uint32_t i) const { return nodes_[i]; }
  // Member `key` of an object node, or nullptr.
  const JsonNode* Find(const JsonNode& object, std::string_view key) const;
  std::string_view Key(const JsonNode& n) const { return text_.substr(n.key_offset, n.key_length); }
  std::string_view String(const JsonNode& n) const { return text_.substr(n.offset, n.length); }
  // Children of an array or object, in order.
  std::vector<const JsonNode*> Children(const JsonNode& n) const;
  // Line and column (1-based) of a byte offset.
  std::pair<int, int> Position(uint32_t offset) const;

 private:
  bool Value(uint32_t* index, int depth);
  bool Fail(const char* reason);
  void SkipSpace() {
    while (pos_ < text_.size() &&
           (text_[pos_] == ' ' || text_[pos_] == '\n' || text_[pos_] == '\r' || text_[pos_] == '\t'))
      ++pos_;
  }
  bool StringToken(uint32_t* offset, uint32_t* length);

  std::string_view text_;
  size_t pos_ = 0;
  std::vector<JsonNode> nodes_;
  std::string* error_ = nullptr;
};

const char* JsonKindName(JsonNode::Kind kind);

}  // namespace handrig
