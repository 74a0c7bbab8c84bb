// Logging through spdlog, one configuration for every executable.
#pragma once

#include <spdlog/spdlog.h>

#include <string>

namespace handrig {

// Sets the global level from "trace|debug|info|warn|error|off"; throws InputError otherwise.
void SetLogLevel(const std::string& level);

}  // namespace handrig
