#include "core/number.h"

#include <charconv>
#include <string>

namespace handrig {

double CheckRange(double value, std::string_view what, double lo, double hi) {
  if (std::isnan(value)) ThrowInput("{}: NaN is not a number in [{}, {}]", what, lo, hi);
  if (!std::isfinite(value) || value < lo || value > hi)
    ThrowInput("{}: {} is outside the accepted range [{}, {}]", what, value, lo, hi);
  return value;
}

double ParseDouble(std::string_view text, std::string_view what, double lo, double hi) {
  double value = 0;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, value);
  const std::string shown(text.substr(0, 40));
  if (ec == std::errc::result_out_of_range)
    ThrowInput("{}: '{}' is beyond the range of a double (accepted: [{}, {}])", what, shown, lo, hi);
  if (ec != std::errc() || ptr != end) ThrowInput("{}: '{}' is not a number", what, shown);
  return CheckRange(value, what, lo, hi);
}

int64_t ParseInt(std::string_view text, std::string_view what, int64_t lo, int64_t hi) {
  int64_t value = 0;
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, value);
  if (ec == std::errc() && ptr == end) {
    if (value < lo || value > hi) ThrowInput("{}: {} is outside [{}, {}]", what, value, lo, hi);
    return value;
  }
  if (ec == std::errc::result_out_of_range)
    ThrowInput("{}: '{}' is beyond a 64-bit integer (accepted: [{}, {}])", what, std::string(text.substr(0, 40)), lo,
               hi);
  // "3.0" or "1e3": a double that holds an integer.
  const double d = ParseDouble(text, what);
  return CheckedInt<int64_t>(d, what, lo, hi);
}

}  // namespace handrig
