// Checked numbers from user input: text or doubles become the field's type only when they are finite and
// inside the field's accepted range, checked before any cast (no wrap, no silent 0, no UB). Errors are
// InputError naming the field and the range.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>

#include "core/error.h"

namespace handrig {

// Frame indices read from files: 0 .. 2^31 - 1 (two years at 30 fps), so every stage may hold one in an int.
inline constexpr int64_t kMaxFrameIndex = std::numeric_limits<int32_t>::max();
// Image width and height in pixels: 1 .. 65536 (no camera sensor is wider).
inline constexpr int kMaxImageSide = 65536;

// Parses the whole of `text` as a finite double in [lo, hi] ("1e400", "nan", "12abc" refused).
double ParseDouble(std::string_view text, std::string_view what, double lo = -std::numeric_limits<double>::max(),
                   double hi = std::numeric_limits<double>::max());
// Parses the whole of `text` as an integer in [lo, hi] (no rounding: "3.5" is refused; "3.0", "3e2" accepted).
int64_t ParseInt(std::string_view text, std::string_view what, int64_t lo = std::numeric_limits<int64_t>::min(),
                 int64_t hi = std::numeric_limits<int64_t>::max());

// `value` when finite and in [lo, hi]; InputError "<what>: <value> is outside [lo, hi]" otherwise.
double CheckRange(double value, std::string_view what, double lo, double hi);

// `value` as the integer type T when it is an integer within [lo, hi] (by default T's own range).
template <typename T>
T CheckedInt(double value, std::string_view what, T lo = std::numeric_limits<T>::min(),
             T hi = std::numeric_limits<T>::max()) {
  static_assert(std::is_integral_v<T>);
  // Compared as doubles before the cast; T's max may round up to 2^digits in double, which T cannot hold.
  if (!std::isfinite(value) || value != std::floor(value) || value < static_cast<double>(lo) ||
      value > static_cast<double>(hi) || value >= std::ldexp(1.0, std::numeric_limits<T>::digits))
    ThrowInput("{}: {} is not an integer in [{}, {}]", what, value, lo, hi);
  return static_cast<T>(value);
}

// An integer of one type into another (e.g. int64 from a file into an int field) within [lo, hi].
template <typename T, typename U>
T CheckedNarrow(U value, std::string_view what, T lo = std::numeric_limits<T>::min(),
                T hi = std::numeric_limits<T>::max()) {
  static_assert(std::is_integral_v<T> && std::is_integral_v<U>);
  if (!std::in_range<T>(value) || static_cast<T>(value) < lo || static_cast<T>(value) > hi)
    ThrowInput("{}: {} is outside [{}, {}]", what, value, lo, hi);
  return static_cast<T>(value);
}

}  // namespace handrig
