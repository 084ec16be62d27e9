// core/checks.hpp at its boundaries: the checked size arithmetic at the largest values of 64-
// and 32-bit types, zero extents next to huge ones, and the order of the extent checks.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>

#include <doctest/doctest.h>

#include "vdt/core/checks.hpp"

namespace {

constexpr std::uint64_t kU64Max = std::numeric_limits<std::uint64_t>::max();
constexpr std::uint32_t kU32Max = std::numeric_limits<std::uint32_t>::max();
constexpr std::uint64_t p2(int e) { return std::uint64_t{1} << e; }

bool contains(const vdt::Status& s, const std::string& text) {
  return std::string(s.message()).find(text) != std::string::npos;
}

}  // namespace

TEST_CASE("checked_mul: exact up to the type's maximum, false past it, out untouched") {
  std::uint64_t out = 7;
  CHECK(vdt::checked_mul<std::uint64_t>(kU64Max, 1, out));
  CHECK(out == kU64Max);
  CHECK(vdt::checked_mul<std::uint64_t>(0, kU64Max, out));
  CHECK(out == 0);
  CHECK(vdt::checked_mul<std::uint64_t>(kU64Max, 0, out));
  CHECK(out == 0);
  // 2^64 - 1 = (2^32 - 1)(2^32 + 1): the largest product, exactly.
  CHECK(vdt::checked_mul<std::uint64_t>(p2(32) - 1, p2(32) + 1, out));
  CHECK(out == kU64Max);
  out = 7;
  CHECK_FALSE(vdt::checked_mul<std::uint64_t>(p2(32), p2(32), out));  // 2^64 would wrap to 0
  CHECK(out == 7);
  CHECK_FALSE(vdt::checked_mul<std::uint64_t>(kU64Max, 2, out));
  CHECK_FALSE(vdt::checked_mul<std::uint64_t>(p2(61), 8, out));
  CHECK(out == 7);
  CHECK(vdt::checked_mul<std::uint64_t>(p2(61), 7, out));
  CHECK(out == 7 * p2(61));
}

TEST_CASE("checked_mul and checked_add on 32-bit sizes (a 32-bit size_t)") {
  std::uint32_t out = 3;
  CHECK(vdt::checked_mul<std::uint32_t>(65535, 65537, out));
  CHECK(out == kU32Max);
  out = 3;
  CHECK_FALSE(vdt::checked_mul<std::uint32_t>(65536, 65536, out));
  CHECK(out == 3);
  CHECK_FALSE(vdt::checked_mul<std::uint32_t>(kU32Max, 2, out));
  CHECK(vdt::checked_add<std::uint32_t>(kU32Max - 1, 1, out));
  CHECK(out == kU32Max);
  out = 3;
  CHECK_FALSE(vdt::checked_add<std::uint32_t>(kU32Max, 1, out));
  CHECK_FALSE(vdt::checked_add<std::uint32_t>(1, kU32Max, out));
  CHECK(out == 3);
  // Narrow types promote to int inside; the check still uses the narrow type's range.
  std::uint8_t b = 9;
  CHECK(vdt::checked_mul<std::uint8_t>(15, 17, b));
  CHECK(b == 255);
  CHECK_FALSE(vdt::checked_mul<std::uint8_t>(16, 16, b));
  CHECK_FALSE(vdt::checked_add<std::uint8_t>(255, 1, b));
  CHECK(b == 255);
}

TEST_CASE("checked_add: exact up to the maximum, false past it") {
  std::uint64_t out = 5;
  CHECK(vdt::checked_add<std::uint64_t>(kU64Max, 0, out));
  CHECK(out == kU64Max);
  CHECK(vdt::checked_add<std::uint64_t>(kU64Max - 10, 10, out));
  CHECK(out == kU64Max);
  out = 5;
  CHECK_FALSE(vdt::checked_add<std::uint64_t>(kU64Max, 1, out));
  CHECK_FALSE(vdt::checked_add<std::uint64_t>(kU64Max - 10, 11, out));
  CHECK_FALSE(vdt::checked_add<std::uint64_t>(p2(63), p2(63), out));
  CHECK(out == 5);
}

TEST_CASE("mul_sat and add_sat saturate, and work in constant expressions") {
  static_assert(vdt::mul_sat<std::uint64_t>(p2(32), p2(32)) == kU64Max, "2^64 saturates");
  static_assert(vdt::mul_sat<std::uint64_t>(p2(31), p2(32)) == p2(63), "2^63 is exact");
  static_assert(vdt::add_sat<std::uint64_t>(kU64Max, 1) == kU64Max, "saturates");
  static_assert(vdt::add_sat<std::uint32_t>(kU32Max - 1, 1) == kU32Max, "exact at the maximum");
  static_assert(vdt::mul_sat<std::uint32_t>(65536, 65536) == kU32Max, "32-bit saturates");
  CHECK(vdt::mul_sat<std::uint64_t>(0, kU64Max) == 0);
  CHECK(vdt::add_sat<std::uint64_t>(kU64Max - 1, 2) == kU64Max);
}

TEST_CASE("round_up_sat pads to a multiple and saturates instead of wrapping") {
  static_assert(vdt::round_up_sat<std::uint64_t>(0, 16) == 0, "zero stays zero");
  static_assert(vdt::round_up_sat<std::uint64_t>(17, 16) == 32, "rounds up");
  static_assert(vdt::round_up_sat<std::uint64_t>(32, 16) == 32, "a multiple stays");
  CHECK(vdt::round_up_sat<std::uint64_t>(kU64Max - 15, 16) == kU64Max - 15);  // 2^64 - 16, exact
  CHECK(vdt::round_up_sat<std::uint64_t>(kU64Max - 14, 16) == kU64Max);      // would wrap to 0
  CHECK(vdt::round_up_sat<std::uint32_t>(kU32Max - 2, 4) == kU32Max);
  CHECK(vdt::round_up_sat<std::uint64_t>(5, 1) == 5);
}

TEST_CASE("max_elements: the byte size of any element type fits Eigen's signed Index") {
  CHECK(vdt::max_elements == static_cast<std::uint64_t>(PTRDIFF_MAX) / 16);
  std::uint64_t bytes = 0;
  REQUIRE(vdt::checked_mul<std::uint64_t>(vdt::max_elements, 16, bytes));
  CHECK(bytes <= static_cast<std::uint64_t>(PTRDIFF_MAX));
  CHECK(vdt::max_elements <= static_cast<std::uint64_t>(std::numeric_limits<std::size_t>::max()));
}

TEST_CASE("checked_numel: a zero extent does not excuse a huge one") {
  std::uint64_t n = 42;
  {
    const std::uint64_t s[2] = {p2(61), 0};  // the issue's .npy shape
    const vdt::Status st = vdt::checked_numel(s, 2, n, "x");
    CHECK(st.code() == vdt::Errc::capacity_exceeded);
    CHECK(std::string(st.message()) ==
          "x: extent 2305843009213693952 at dimension 0 takes the element count past the limit of " +
              std::to_string(vdt::max_elements));
    CHECK(n == 42);
  }
  {
    const std::uint64_t s[2] = {0, p2(61)};
    const vdt::Status st = vdt::checked_numel(s, 2, n, "x");
    CHECK(st.code() == vdt::Errc::capacity_exceeded);
    CHECK(contains(st, "at dimension 1"));
  }
  {
    // 2^32 x 2^32 wraps to 0 in 64 bits; with or without a zero extent it is refused.
    const std::uint64_t s[3] = {p2(32), p2(32), 0};
    CHECK(vdt::checked_numel(s, 3, n, "x").code() == vdt::Errc::capacity_exceeded);
    CHECK(vdt::checked_numel(s, 2, n, "x").code() == vdt::Errc::capacity_exceeded);
    CHECK(n == 42);
  }
  {
    const std::uint64_t s[2] = {p2(57), 0};  // the other shape: within the limit, so empty
    REQUIRE(vdt::checked_numel(s, 2, n, "x").is_ok());
    CHECK(n == 0);
  }
  {
    const std::uint64_t at[2] = {vdt::max_elements, 0}, past[2] = {vdt::max_elements + 1, 0};
    CHECK(vdt::checked_numel(at, 2, n, "x").is_ok());
    CHECK(n == 0);
    CHECK(vdt::checked_numel(past, 2, n, "x").code() == vdt::Errc::capacity_exceeded);
    const std::uint64_t one[2] = {vdt::max_elements, 1}, two[2] = {vdt::max_elements, 2};
    CHECK(vdt::checked_numel(one, 2, n, "x").is_ok());
    CHECK(n == vdt::max_elements);
    CHECK(vdt::checked_numel(two, 2, n, "x").code() == vdt::Errc::capacity_exceeded);
  }
  {
    const std::uint64_t s[4] = {3, 0, 5, 7};
    REQUIRE(vdt::checked_numel(s, 4, n, "x").is_ok());
    CHECK(n == 0);
    REQUIRE(vdt::checked_numel(s + 2, 2, n, "x").is_ok());
    CHECK(n == 35);
    REQUIRE(vdt::checked_numel(s, 0, n, "x").is_ok());  // a scalar
    CHECK(n == 1);
  }
}

TEST_CASE("numel_or_max follows checked_numel in constant expressions") {
  constexpr std::uint64_t ok[3] = {2, 3, 4}, empty[2] = {p2(40), 0}, huge[2] = {p2(61), 0}, wraps[2] = {p2(32), p2(32)};
  static_assert(vdt::numel_or_max(ok, 3) == 24, "product");
  static_assert(vdt::numel_or_max(empty, 2) == 0, "a zero extent within the limit");
  static_assert(vdt::numel_or_max(huge, 2) == kU64Max, "refused, not 0");
  static_assert(vdt::numel_or_max(wraps, 2) == kU64Max, "refused, not the wrapped 0");
  CHECK(vdt::numel_or_max(ok, 0) == 1);
}

TEST_CASE("check_extents: overflowing extents are refused as such, before the size comparison") {
  CHECK(vdt::check_extents(1024, 8, 128, "x").is_ok());
  vdt::Status st = vdt::check_extents(1023, 8, 128, "attention input");
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()) == "attention input has 1023 elements, expected 8 x 128");
  // 2^57 x 128 = 2^64 would wrap to 0 and match an empty span.
  st = vdt::check_extents(0, static_cast<std::size_t>(p2(57)), 128, "attention context");
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(contains(st, "attention context: the extents 144115188075855872 x 128 exceed the limit"));
  // A zero extent next to a huge one.
  CHECK(vdt::check_extents(0, static_cast<std::size_t>(p2(61)), 0, "x").code() == vdt::Errc::capacity_exceeded);
  CHECK(vdt::check_extents(0, 0, static_cast<std::size_t>(p2(61)), "x").code() == vdt::Errc::capacity_exceeded);
  CHECK(vdt::check_extents(0, static_cast<std::size_t>(p2(57)), 0, "x").is_ok());  // empty, within the limit
  // 32-bit-like limits: 2^32 x 2^32 and 65536 x 65536 x 2^32 wrap a 64-bit size to 0.
  CHECK(vdt::check_extents(0, static_cast<std::size_t>(p2(32)), static_cast<std::size_t>(p2(32)), "x").code() ==
        vdt::Errc::capacity_exceeded);
  CHECK(vdt::check_extents(static_cast<std::size_t>(vdt::max_elements), static_cast<std::size_t>(vdt::max_elements), 1,
                           "x")
            .is_ok());
  CHECK(vdt::check_extents(SIZE_MAX, SIZE_MAX, 1, "x").code() == vdt::Errc::capacity_exceeded);
}

TEST_CASE("check_rows names zero rows first, then the extents") {
  vdt::Status st = vdt::check_rows(0, 0, 128, "attention input");
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "attention input has zero rows");
  st = vdt::check_rows(5, 0, 128, "x");  // zero rows is the root cause, not the 5 elements
  CHECK(std::string(st.message()) == "x has zero rows");
  st = vdt::check_rows(0, static_cast<std::size_t>(p2(61)), 128, "x");
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(vdt::check_rows(256, 2, 128, "x").is_ok());
  CHECK(vdt::check_rows(255, 2, 128, "x").code() == vdt::Errc::shape_mismatch);
}

TEST_CASE("check_size and check_finite name the argument and the position") {
  CHECK(vdt::check_size(12, 12, "a", "b").is_ok());
  CHECK(std::string(vdt::check_size(10, 12, "model_output", "sample").message()) ==
        "model_output has 10 elements, sample has 12");
  float x[6] = {0, 1, 2, 3, 4, 5};
  CHECK(vdt::check_finite<float>(x, "x").is_ok());
  x[4] = std::numeric_limits<float>::quiet_NaN();
  CHECK(std::string(vdt::check_finite<float>(x, "x").message()) == "x[4] is nan");
  CHECK(std::string(vdt::check_finite<float>(x, "x", 3).message()) == "x[1, 1] is nan");
  x[4] = 0;
  x[0] = -std::numeric_limits<float>::infinity();
  CHECK(std::string(vdt::check_finite<float>(x, "x").message()) == "x[0] is -inf");
  double d[2] = {std::numeric_limits<double>::denorm_min(), std::numeric_limits<double>::max()};
  CHECK(vdt::check_finite<double>(d, "d").is_ok());
}
