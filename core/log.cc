#include "core/log.h"

#include "core/error.h"

namespace handrig {

void SetLogLevel(const std::string& level) {
  const auto parsed = spdlog::level::from_str(level);
  if (parsed == spdlog::level::off && level != "off") {
    ThrowInput("--log-level: unknown level '{}' (trace, debug, info, warn, error, off)", level);
  }
  spdlog::set_level(parsed);
  spdlog::set_pattern("[%H:%M:%S.%e] [%^%l%$] %v");
}

}  // namespace handrig
