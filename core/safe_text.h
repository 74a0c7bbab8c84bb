// Bytes made safe for messages, logs and JSON: valid UTF-8 passes unchanged, every byte of an invalid
// sequence becomes the four characters \xNN. Used by ThrowInput, RunStage and every JSON the stages write.
#pragma once

#include <nlohmann/json_fwd.hpp>

#include <string>
#include <string_view>

namespace handrig {

// The longest name a person types (an annotator, a label) the catalogue accepts, in bytes.
inline constexpr size_t kMaxTextNameBytes = 64;

// True when `bytes` is well-formed UTF-8 (no overlongs, surrogates or code points above U+10FFFF).
bool IsValidUtf8(std::string_view bytes);

// `bytes` with every byte of an invalid UTF-8 sequence written as \xNN (and NUL as \x00). Idempotent.
std::string SafeText(std::string_view bytes);

// `bytes` as SafeText, with control characters (C0, DEL, C1) and the bidirectional and line-separator format
// characters also written as \xNN / \u{NNNN}: what a name is quoted as in messages and the check's report, so
// it cannot move a terminal's cursor or reorder the text around it.
std::string PrintableText(std::string_view bytes);

// Why `text` is not acceptable as a name a person typed (an annotator, a label): empty when it is. The rule:
// valid UTF-8, no control characters (C0, DEL, C1) and no bidirectional or line-separator format characters,
// not blank (only spaces), no space at either end, at most `max_bytes` bytes.
std::string TextNameProblem(std::string_view text, size_t max_bytes = kMaxTextNameBytes);

// Throws InputError "<what> '<text>': <problem>" (the text quoted with PrintableText) when TextNameProblem
// finds one. For names that enter from the command line or the environment ($USER).
void CheckTextName(std::string_view text, const std::string& what, size_t max_bytes = kMaxTextNameBytes);

// A copy of `value` whose strings and keys went through SafeText: dump() on it cannot throw.
nlohmann::json SafeJson(const nlohmann::json& value);

// SafeJson(value).dump(indent): the text stored in runs rows and written as summaries.
std::string DumpJson(const nlohmann::json& value, int indent = -1);

}  // namespace handrig
