#include "core/safe_text.h"

#include <fmt/format.h>

#include <nlohmann/json.hpp>

#include "core/error.h"

namespace handrig {

namespace {

// Length of the valid UTF-8 sequence starting at bytes[i], or 0 when it is not one.
size_t ValidSequence(std::string_view bytes, size_t i) {
  const auto b = [&](size_t k) { return static_cast<unsigned char>(bytes[k]); };
  const unsigned char c = b(i);
  if (c < 0x80) return c == 0 ? 0 : 1;
  size_t n = 0;
  unsigned char lo = 0x80, hi = 0xBF;  // the allowed range of the second byte
  if (c >= 0xC2 && c <= 0xDF) {
    n = 2;
  } else if (c >= 0xE0 && c <= 0xEF) {
    n = 3;
    if (c == 0xE0) lo = 0xA0;  // overlong
    if (c == 0xED) hi = 0x9F;  // surrogates
  } else if (c >= 0xF0 && c <= 0xF4) {
    n = 4;
    if (c == 0xF0) lo = 0x90;  // overlong
    if (c == 0xF4) hi = 0x8F;  // above U+10FFFF
  } else {
    return 0;
  }
  if (i + n > bytes.size()) return 0;
  if (b(i + 1) < lo || b(i + 1) > hi) return 0;
  for (size_t k = 2; k < n; ++k)
    if (b(i + k) < 0x80 || b(i + k) > 0xBF) return 0;
  return n;
}

}  // namespace

bool IsValidUtf8(std::string_view bytes) {
  for (size_t i = 0; i < bytes.size();) {
    if (bytes[i] == '\0') {
      ++i;
      continue;
    }
    const size_t n = ValidSequence(bytes, i);
    if (n == 0) return false;
    i += n;
  }
  return true;
}

std::string SafeText(std::string_view bytes) {
  std::string out;
  out.reserve(bytes.size());
  for (size_t i = 0; i < bytes.size();) {
    const size_t n = ValidSequence(bytes, i);
    if (n == 0) {
      out += fmt::format("\\x{:02X}", static_cast<unsigned char>(bytes[i]));
      ++i;
    } else {
      out.append(bytes.substr(i, n));
      i += n;
    }
  }
  return out;
}

namespace {

// The code point of the valid sequence of `n` bytes at bytes[i].
char32_t CodePoint(std::string_view bytes, size_t i, size_t n) {
  const auto b = [&](size_t k) { return static_cast<unsigned char>(bytes[i + k]); };
  if (n == 1) return b(0);
  char32_t c = b(0) & (n == 2 ? 0x1F : n == 3 ? 0x0F : 0x07);
  for (size_t k = 1; k < n; ++k) c = (c << 6) | (b(k) & 0x3F);
  return c;
}

bool IsControl(char32_t c) { return c < 0x20 || (c >= 0x7F && c <= 0x9F); }

// Format characters that change how the text around them is shown: the bidirectional embeddings, overrides and
// isolates (the "Trojan source" characters), the marks, and the line and paragraph separators.
bool IsLayoutFormat(char32_t c) {
  return (c >= 0x202A && c <= 0x202E) || (c >= 0x2066 && c <= 0x2069) || c == 0x200E || c == 0x200F ||
         c == 0x061C || c == 0x2028 || c == 0x2029;
}

}  // namespace

std::string PrintableText(std::string_view bytes) {
  std::string out;
  out.reserve(bytes.size());
  for (size_t i = 0; i < bytes.size();) {
    const size_t n = ValidSequence(bytes, i);
    if (n == 0) {
      out += fmt::format("\\x{:02X}", static_cast<unsigned char>(bytes[i]));
      ++i;
      continue;
    }
    const char32_t c = CodePoint(bytes, i, n);
    if (c < 0x80 && IsControl(c))
      out += fmt::format("\\x{:02X}", static_cast<unsigned>(c));
    else if (IsControl(c) || IsLayoutFormat(c))
      out += fmt::format("\\u{{{:04X}}}", static_cast<unsigned>(c));
    else
      out.append(bytes.substr(i, n));
    i += n;
  }
  return out;
}

std::string TextNameProblem(std::string_view text, size_t max_bytes) {
  if (text.empty()) return "must not be empty";
  if (text.size() > max_bytes) return fmt::format("is {} bytes long, at most {} are allowed", text.size(), max_bytes);
  bool blank = true;
  for (size_t i = 0; i < text.size();) {
    if (text[i] == '\0') return fmt::format("contains a control character (U+0000 at offset {})", i);
    const size_t n = ValidSequence(text, i);
    if (n == 0)
      return fmt::format("is not valid UTF-8 (byte {:#04x} at offset {})", static_cast<unsigned char>(text[i]), i);
    const char32_t c = CodePoint(text, i, n);
    if (IsControl(c)) return fmt::format("contains a control character (U+{:04X} at offset {})", static_cast<unsigned>(c), i);
    if (IsLayoutFormat(c))
      return fmt::format("contains a text-direction or line-separator character (U+{:04X} at offset {})",
                         static_cast<unsigned>(c), i);
    if (c != ' ' && c != 0xA0 && c != 0x3000 && !(c >= 0x2000 && c <= 0x200B)) blank = false;
    i += n;
  }
  if (blank) return "is blank (only spaces)";
  if (text.front() == ' ' || text.back() == ' ') return "must not start or end with a space";
  return {};
}

void CheckTextName(std::string_view text, const std::string& what, size_t max_bytes) {
  const std::string problem = TextNameProblem(text, max_bytes);
  if (!problem.empty()) ThrowInput("{} '{}': {}", what, PrintableText(text), problem);
}

nlohmann::json SafeJson(const nlohmann::json& value) {
  if (value.is_string()) {
    const auto& s = value.get_ref<const std::string&>();
    return IsValidUtf8(s) ? value : nlohmann::json(SafeText(s));
  }
  if (value.is_array()) {
    nlohmann::json out = nlohmann::json::array();
    for (const auto& v : value) out.push_back(SafeJson(v));
    return out;
  }
  if (value.is_object()) {
    nlohmann::json out = nlohmann::json::object();
    for (auto it = value.begin(); it != value.end(); ++it) out[SafeText(it.key())] = SafeJson(it.value());
    return out;
  }
  return value;
}

std::string DumpJson(const nlohmann::json& value, int indent) { return SafeJson(value).dump(indent); }

}  // namespace handrig
