#include "triangulation/json_scan.h"

#include <fmt/format.h>

#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>

namespace handrig {

namespace {
constexpr int kMaxDepth = 64;

// Exact powers of ten (every one up to 1e22 is a double).
constexpr double kPow10[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                             1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

// A JSON number -?(0|[1-9][0-9]*)(.[0-9]+)?([eE][+-]?[0-9]+)? whose digits make an integer m < 2^53 and whose
// decimal exponent e has |e| <= 22: then m and 10^|e| are exact doubles and one IEEE multiplication or division
// gives the correctly rounded value, the same as std::from_chars (Clinger's fast path). That covers what
// detectors write (7 to 16 significant digits) at a fraction of from_chars' cost. Returns the end of the number,
// or nullptr for anything else (the caller falls back to from_chars).
const char* FastNumber(const char* p, const char* end, double* out) {
  const bool negative = p < end && *p == '-';
  if (negative) ++p;
  uint64_t m = 0;
  int digits = 0, exponent = 0;
  auto digit = [&](const char* q) { return q < end && *q >= '0' && *q <= '9'; };
  if (!digit(p)) return nullptr;
  if (*p == '0') {
    ++p;
    if (digit(p)) return nullptr;  // a leading zero: not JSON; from_chars decides what it is
  } else {
    while (digit(p)) {
      if (++digits > 19) return nullptr;
      m = m * 10 + static_cast<uint64_t>(*p++ - '0');
    }
  }
  if (p < end && *p == '.') {
    ++p;
    if (!digit(p)) return nullptr;
    while (digit(p)) {
      if (m == 0 && *p == '0') {  // leading zeros of the fraction add no significant digit
        --exponent;
        ++p;
        continue;
      }
      if (++digits > 19) return nullptr;
      m = m * 10 + static_cast<uint64_t>(*p++ - '0');
      --exponent;
    }
  }
  if (p < end && (*p == 'e' || *p == 'E')) {
    ++p;
    const bool minus = p < end && *p == '-';
    if (p < end && (*p == '-' || *p == '+')) ++p;
    if (!digit(p)) return nullptr;
    int e = 0;
    while (digit(p)) {
      if (e > 10000) return nullptr;
      e = e * 10 + (*p++ - '0');
    }
    exponent += minus ? -e : e;
  }
  if (m > (uint64_t(1) << 53)) return nullptr;
  double v = static_cast<double>(m);
  if (m != 0) {
    if (exponent < -22 || exponent > 22) return nullptr;
    v = exponent < 0 ? v / kPow10[-exponent] : v * kPow10[exponent];
  }
  *out = negative ? -v : v;
  return p;
}

}  // namespace

const char* JsonKindName(JsonNode::Kind kind) {
  switch (kind) {
    case JsonNode::kNull:
      return "null";
    case JsonNode::kFalse:
    case JsonNode::kTrue:
      return "a boolean";
    case JsonNode::kNumber:
      return "a number";
    case JsonNode::kString:
      return "a string";
    case JsonNode::kArray:
      return "an array";
    case JsonNode::kObject:
      return "an object";
  }
  return "?";
}

std::pair<int, int> JsonDocument::Position(uint32_t offset) const {
  int line = 1, column = 1;
  for (size_t i = 0; i < offset && i < text_.size(); ++i) {
    if (text_[i] == '\n') {
      ++line;
      column = 1;
    } else {
      ++column;
    }
  }
  return {line, column};
}

bool JsonDocument::Fail(const char* reason) {
  const auto [line, column] = Position(static_cast<uint32_t>(pos_));
  if (pos_ >= text_.size())
    *error_ = fmt::format("line {}, column {}: {} (the text ends here: truncated?)", line, column, reason);
  else
    *error_ = fmt::format("line {}, column {}: {}", line, column, reason);
  return false;
}

bool JsonDocument::Parse(std::string_view text, std::string* error) {
  text_ = text;
  pos_ = 0;
  error_ = error;
  nodes_.clear();
  uint32_t root = 0;
  if (!Value(&root, 0)) return false;
  SkipSpace();
  if (pos_ != text_.size()) return Fail("unexpected text after the JSON value");
  return true;
}

bool JsonDocument::StringToken(uint32_t* offset, uint32_t* length) {
  // At the opening quote. Member names and labels are short: a byte loop beats memchr's call overhead.
  ++pos_;
  const size_t start = pos_;
  const char* data = text_.data();
  const size_t size = text_.size();
  size_t i = pos_;
  while (true) {
    while (i < size) {
      const unsigned char ch = static_cast<unsigned char>(data[i]);
      if (ch == '"' || ch == '\\' || ch < 0x20) break;
      ++i;
    }
    if (i >= size) {
      pos_ = size;
      return Fail("unterminated string");
    }
    const char ch = data[i];
    if (ch == '"') break;
    if (ch == '\\') {
      i += 2;  // the escaped character, whatever it is, is part of the string
      continue;
    }
    pos_ = i;
    return Fail("control character inside a string");
  }
  *offset = static_cast<uint32_t>(start);
  *length = static_cast<uint32_t>(i - start);
  pos_ = i + 1;
  return true;
}

bool JsonDocument::Value(uint32_t* index, int depth) {
  if (depth > kMaxDepth) return Fail("nested too deeply");
  SkipSpace();
  if (pos_ >= text_.size()) return Fail("a value is missing");
  *index = static_cast<uint32_t>(nodes_.size());
  nodes_.emplace_back();
  nodes_[*index].offset = static_cast<uint32_t>(pos_);
  const char c = text_[pos_];
  auto literal = [&](const char* word, JsonNode::Kind kind, double number) {
    const size_t n = std::strlen(word);
    if (text_.compare(pos_, n, word) != 0) return Fail("invalid literal");
    nodes_[*index].kind = kind;
    nodes_[*index].number = number;
    nodes_[*index].length = static_cast<uint32_t>(n);
    pos_ += n;
    return true;
  };
  switch (c) {
    case '{':
    case '[': {
      const bool object = c == '{';
      const char close = object ? '}' : ']';
      nodes_[*index].kind = object ? JsonNode::kObject : JsonNode::kArray;
      ++pos_;
      SkipSpace();
      if (pos_ < text_.size() && text_[pos_] == close) {
        ++pos_;
        return true;
      }
      uint32_t last = 0, count = 0;
      while (true) {
        SkipSpace();
        uint32_t key_offset = 0, key_length = 0;
        if (object) {
          if (pos_ >= text_.size() || text_[pos_] != '"') return Fail("expected a member name in quotes");
          if (!StringToken(&key_offset, &key_length)) return false;
          SkipSpace();
          if (pos_ >= text_.size() || text_[pos_] != ':') return Fail("expected ':' after the member name");
          ++pos_;
        }
        uint32_t child = 0;
        if (!Value(&child, depth + 1)) return false;
        nodes_[child].key_offset = key_offset;
        nodes_[child].key_length = key_length;
        if (count == 0)
          nodes_[*index].first = child;
        else
          nodes_[last].next = child;
        last = child;
        ++count;
        SkipSpace();
        if (pos_ >= text_.size()) return Fail(object ? "expected ',' or '}'" : "expected ',' or ']'");
        if (text_[pos_] == ',') {
          ++pos_;
          continue;
        }
        if (text_[pos_] == close) {
          ++pos_;
          break;
        }
        return Fail(object ? "expected ',' or '}'" : "expected ',' or ']'");
      }
      nodes_[*index].count = count;
      nodes_[*index].length = static_cast<uint32_t>(pos_ - nodes_[*index].offset);
      return true;
    }
    case '"': {
      uint32_t offset = 0, length = 0;
      if (!StringToken(&offset, &length)) return false;
      nodes_[*index].kind = JsonNode::kString;
      nodes_[*index].offset = offset;
      nodes_[*index].length = length;
      return true;
    }
    case 't':
      return literal("true", JsonNode::kTrue, 1);
    case 'f':
      return literal("false", JsonNode::kFalse, 0);
    case 'n':
      return literal("null", JsonNode::kNull, 0);
    case 'N':
      return literal("NaN", JsonNode::kNumber, std::numeric_limits<double>::quiet_NaN());
    case 'I':
      return literal("Infinity", JsonNode::kNumber, std::numeric_limits<double>::infinity());
    default: {
      if (c == '-' && text_.compare(pos_, 9, "-Infinity") == 0)
        return literal("-Infinity", JsonNode::kNumber, -std::numeric_limits<double>::infinity());
      if (c != '-' && (c < '0' || c > '9')) return Fail("unexpected character");
      double v = 0;
      const char* begin = text_.data() + pos_;
      const char* end = FastNumber(begin, text_.data() + text_.size(), &v);
      if (!end) {
        const auto r = std::from_chars(begin, text_.data() + text_.size(), v);
        if (r.ec != std::errc() && r.ec != std::errc::result_out_of_range) return Fail("invalid number");
        end = r.ptr;
      }
      nodes_[*index].kind = JsonNode::kNumber;
      nodes_[*index].number = v;
      nodes_[*index].length = static_cast<uint32_t>(end - begin);
      pos_ += end - begin;
      return true;
    }
  }
}

const JsonNode* JsonDocument::Find(const JsonNode& object, std::string_view key) const {
  if (object.kind != JsonNode::kObject) return nullptr;
  for (uint32_t i = object.first; i; i = nodes_[i].next) {
    const JsonNode& n = nodes_[i];
    if (n.key_length != key.size()) continue;
    const char* k = text_.data() + n.key_offset;
    size_t c = 0;
    while (c < key.size() && k[c] == key[c]) ++c;  // short keys: no memcmp call
    if (c == key.size()) return &n;
  }
  return nullptr;
}

std::vector<const JsonNode*> JsonDocument::Children(const JsonNode& n) const {
  std::vector<const JsonNode*> out;
  out.reserve(n.count);
  for (uint32_t i = n.first; i; i = nodes_[i].next) out.push_back(&nodes_[i]);
  return out;
}

}  // namespace handrig
