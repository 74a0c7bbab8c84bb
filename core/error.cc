#include "core/error.h"

namespace handrig {

void ThrowBug(const std::string& message, std::source_location where) {
  throw Bug(fmt::format("{}:{}: {}", where.file_name(), where.line(), message));
}

}  // namespace handrig
