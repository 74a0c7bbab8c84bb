#include "core/error.h"

#include "core/safe_text.h"

namespace handrig {

void ThrowInputMessage(const std::string& message) { throw InputError(SafeText(message)); }

void ThrowBug(const std::string& message, std::source_location where) {
  throw Bug(SafeText(fmt::format("{}:{}: {}", where.file_name(), where.line(), message)));
}

}  // namespace handrig
