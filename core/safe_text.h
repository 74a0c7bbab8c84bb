// Bytes made safe for messages, logs and JSON: valid UTF-8 passes unchanged, every byte of an invalid
// sequence becomes the four characters \xNN. Used by ThrowInput, RunStage and every JSON the stages write.
#pragma once

#include <nlohmann/json_fwd.hpp>

#include <string>
#include <string_view>

namespace handrig {

// True when `bytes` is well-formed UTF-8 (no overlongs, surrogates or code points above U+10FFFF).
bool IsValidUtf8(std::string_view bytes);

// `bytes` with every byte of an invalid UTF-8 sequence written as \xNN (and NUL as \x00). Idempotent.
std::string SafeText(std::string_view bytes);

// A copy of `value` whose strings and keys went through SafeText: dump() on it cannot throw.
nlohmann::json SafeJson(const nlohmann::json& value);

// SafeJson(value).dump(indent): the text stored in runs rows and written as summaries.
std::string DumpJson(const nlohmann::json& value, int indent = -1);

}  // namespace handrig
