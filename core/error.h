// Errors: InputError for bad user input (exit 1), Bug for broken invariants (exit 2).
#pragma once

#include <fmt/format.h>

#include <source_location>
#include <stdexcept>
#include <string>

namespace handrig {

// The user's input is wrong: a file, field or camera. The message names it. Exit code 1.
class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& what) : std::runtime_error(what) {}
};

// The catalogue's server cannot be reached now (it went away, or does not answer): nothing of the transaction
// was stored; the same write may succeed once it is back (the next transaction reconnects). Exit code 1.
class CatalogOffline : public InputError {
 public:
  using InputError::InputError;
};

// An invariant of the program is broken. Carries file:line. Exit code 2.
class Bug : public std::logic_error {
 public:
  explicit Bug(const std::string& what) : std::logic_error(what) {}
};

[[noreturn]] void ThrowBug(const std::string& message,
                           std::source_location where = std::source_location::current());

// Throws InputError(message) with invalid UTF-8 in it escaped (SafeText): a message quoting the user's bytes
// can be logged, stored and written as JSON by any sink.
[[noreturn]] void ThrowInputMessage(const std::string& message);

// Builds an InputError message "<source>: <problem>" where source is a file, field or camera.
template <typename... Args>
[[noreturn]] void ThrowInput(fmt::format_string<Args...> format, Args&&... args) {
  ThrowInputMessage(fmt::format(format, std::forward<Args>(args)...));
}

}  // namespace handrig

// Invariant check: throws handrig::Bug with file and line.
#define HR_CHECK(cond, ...)                                                       \
  do {                                                                            \
    if (!(cond)) {                                                                \
      ::handrig::ThrowBug(std::string("check failed: " #cond " ") +               \
                          ::fmt::format("" __VA_ARGS__));                          \
    }                                                                             \
  } while (0)
