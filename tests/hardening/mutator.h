// A deterministic mutator of sample inputs for the mutation tests: bit flips, truncation, byte insertion,
// numbers swapped for 1e400 / -1 / NaN / 2^63 / 1e308, invalid UTF-8, deleted and duplicated ranges. The
// same seed gives the same mutations on every machine (its own generator, no std distributions).
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

namespace handrig::test {

class Mutator {
 public:
  explicit Mutator(uint64_t seed) : state_(seed) {}

  // One mutated copy of `input` (one to three edits).
  std::string Mutate(std::string_view input) {
    std::string s(input);
    const int edits = 1 + static_cast<int>(Next() % 3);
    for (int e = 0; e < edits; ++e) Edit(&s);
    return s;
  }

 private:
  uint64_t Next() {  // splitmix64
    uint64_t z = (state_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  size_t Pos(const std::string& s) { return s.empty() ? 0 : Next() % (s.size() + 1); }

  void Edit(std::string* s) {
    static constexpr const char* kNumbers[] = {"1e400", "-1",     "NaN",        "nan", "9223372036854775808",
                                               "1e308", "-1e308", "4294967936", "0",   "-0",
                                               "inf",   "1e-400", "2147483648"};
    static constexpr const char* kBytes[] = {"\xff",
                                             "\xfe\xff",
                                             "\xc3\x28",
                                             "\xed\xa0\x80",
                                             "\xf4\x90\x80\x80",
                                             "\xc0\xaf",
                                             std::string_view("\0", 1).data(),
                                             "\"",
                                             ",",
                                             "{",
                                             "}",
                                             "[",
                                             "]",
                                             "\n",
                                             "=",
                                             ":",
                                             "'",
                                             "\\",
                                             "%YAML"};
    switch (Next() % 8) {
      case 0:  // bit flip
        if (!s->empty()) (*s)[Next() % s->size()] ^= static_cast<char>(1u << (Next() % 8));
        break;
      case 1:  // truncation
        s->resize(Pos(*s));
        break;
      case 2:  // byte insertion
        s->insert(Pos(*s), 1, static_cast<char>(Next() & 0xff));
        break;
      case 3:
      case 4: {  // a number swapped for an extreme one
        const size_t start = Pos(*s);
        const size_t first = s->find_first_of("-0123456789", start);
        if (first == std::string::npos) break;
        size_t end = first + 1;
        while (end < s->size() && std::string_view("0123456789.eE+-").find((*s)[end]) != std::string_view::npos) ++end;
        s->replace(first, end - first, kNumbers[Next() % std::size(kNumbers)]);
        break;
      }
      case 5: {  // invalid UTF-8 or a structural character
        const size_t k = Next() % std::size(kBytes);
        const std::string piece = k == 6 ? std::string(1, '\0') : std::string(kBytes[k]);
        s->insert(Pos(*s), piece);
        break;
      }
      case 6: {  // a range deleted
        const size_t a = Pos(*s), n = Next() % 64;
        if (a < s->size()) s->erase(a, n);
        break;
      }
      default: {  // a range duplicated
        const size_t a = Pos(*s), n = Next() % 64;
        if (a < s->size()) s->insert(a, s->substr(a, n));
        break;
      }
    }
  }

  uint64_t state_;
};

}  // namespace handrig::test
