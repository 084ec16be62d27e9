// VDT_FREESTANDING=1 (this executable only; docs/embedding.md): Status messages format floats with
// vdt's own digits (detail::digits7_portable) instead of std::to_chars. They read as the hosted ones
// do; their digits are to_chars's (correctly rounded) for 1e-16 <= v < 1e29, and elsewhere differ
// only within a few ulps of a rounding tie.
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>

#include <doctest/doctest.h>

#include <vdt/vdt.hpp>

#include "number_text.hpp"

static_assert(VDT_FREESTANDING == 1, "tests/firmware/CMakeLists.txt builds this with VDT_FREESTANDING=1");
#ifdef VDT_IO_POSIX
#error "vdt/io/file.hpp came in through an umbrella in a freestanding build"
#endif

namespace {

// to_chars's 7 digits and exponent, and the 17-digit expansion the tie test reads.
vdt::detail::Digits7 reference(double v, double& beyond) {
  char sci[40];
  const auto r = std::to_chars(sci, sci + sizeof sci - 1, v, std::chars_format::scientific, 6);
  *r.ptr = '\0';
  vdt::detail::Digits7 out{};
  out.d[0] = sci[0];
  for (int i = 1; i < 7; ++i) out.d[i] = sci[i + 1];
  out.exp10 = std::atoi(std::strchr(sci, 'e') + 1);
  // v / 10^(exp10 - 6) - floor(...): where v lies between two 7-digit neighbours (0.5 = a tie).
  char wide[40];
  *std::to_chars(wide, wide + sizeof wide - 1, v, std::chars_format::scientific, 16).ptr = '\0';
  double digits = 0;
  for (int i = 0, seen = 0; seen < 17; ++i) {
    if (wide[i] == '.') continue;
    digits = digits * 10 + (wide[i] - '0');
    ++seen;
  }
  beyond = std::fmod(digits, 1e10) / 1e10;  // digits 8..17 as a fraction of the 7th digit's unit
  return out;
}

}  // namespace

TEST_CASE("freestanding numbers render as the hosted ones") {
  vdt::testing::check_number_text();  // tests/support/number_text.hpp, as tests/core/test_status.cpp
}

TEST_CASE("freestanding digits are to_chars's, and outside 1e-16..1e29 only differ at a tie") {
  // Log-uniform over every binade, and a dense run through the messages' usual range.
  vdt::PhiloxStream rng(2026, 19);
  long total = 0, near_tie = 0, exact_range = 0;
  for (int i = 0; i < 200000; ++i) {
    const std::uint64_t bits = (static_cast<std::uint64_t>(rng.next_u32()) << 32) | rng.next_u32();
    double v;
    if (i % 2 == 0) {
      std::uint64_t b = bits & 0x7fefffffffffffffULL;  // finite, positive (exponent field < 2047)
      std::memcpy(&v, &b, sizeof v);
    } else {
      v = std::ldexp(static_cast<double>(bits >> 11) / 9007199254740992.0 + 0.5, static_cast<int>(bits % 60) - 20);
    }
    if (!(v > 0)) continue;
    ++total;
    double beyond = 0;
    const vdt::detail::Digits7 want = reference(v, beyond);
    const vdt::detail::Digits7 got = vdt::detail::digits7_portable(v);
    const bool same = want.exp10 == got.exp10 && std::memcmp(want.d, got.d, 7) == 0;
    const bool exact = got.exp10 >= -16 && got.exp10 <= 28;  // 10^|6 - exp10| is exact: one rounding
    exact_range += exact ? 1 : 0;
    if (same) continue;
    // Correctly rounded where the power of ten is exact; elsewhere a difference must sit at a value
    // that is (to 17 digits) a tie.
    ++near_tie;
    INFO("v = " << v << " exp10 " << want.exp10 << " / " << got.exp10);
    CHECK_FALSE(exact);
    CHECK(std::fabs(beyond - 0.5) < 1e-3);
  }
  MESSAGE(total << " values (" << exact_range << " where the power of ten is exact): " << near_tie
                << " differ from to_chars, each at a tie");
  CHECK(total > 190000);
  CHECK(near_tie * 10000 < total);  // ties are rare: under 1 in 10,000
}
