// Shared by the example programs: strict number parsing for command-line flags.
#pragma once

#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstdlib>

namespace vdt_examples {

// Parses a whole decimal (or 0x-prefixed hex) unsigned 64-bit number; false on any junk.
inline bool parse_u64(const char* text, std::uint64_t& out) {
  if (text == nullptr || *text < '0' || *text > '9') return false;  // no sign, no space
  const bool hex = text[0] == '0' && (text[1] == 'x' || text[1] == 'X');
  errno = 0;
  char* end = nullptr;
  const unsigned long long v = std::strtoull(text, &end, hex ? 16 : 10);
  if (errno != 0 || end == text || *end != '\0') return false;
  out = static_cast<std::uint64_t>(v);
  return true;
}

// Reports a bad flag and returns the conventional usage-error exit code.
inline int usage_error(const char* program, const char* what, const char* value) {
  std::fprintf(stderr, "%s: %s '%s' (see --help)\n", program, what, value != nullptr ? value : "");
  return 2;
}

}  // namespace vdt_examples
