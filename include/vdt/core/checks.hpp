// vdt/core/checks.hpp - the argument checks every module shares: sizes, extents and finiteness,
// each returning a Status that names the argument and the position.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt {

// shape_mismatch unless got == want: "model_output has 10 elements, sample has 12".
inline Status check_size(std::size_t got, std::size_t want, const char* what, const char* reference) noexcept {
  if (got == want) return {};
  return Status(Errc::shape_mismatch, what, " has ", got, " elements, ", reference, " has ", want);
}

// shape_mismatch unless a [rows x cols] view has rows * cols elements:
// "attention input has 1023 elements, expected 8 x 128".
inline Status check_extents(std::size_t size, std::size_t rows, std::size_t cols, const char* what) noexcept {
  if (size == rows * cols) return {};
  return Status(Errc::shape_mismatch, what, " has ", size, " elements, expected ", rows, " x ", cols);
}

// not_finite naming the first NaN or infinity: "model_output[17] is nan", or "x[5, 17] is nan"
// for a row-major view with cols > 0 columns. The scan ORs the exponent bits (an integer
// reduction the compiler vectorises); only a failure walks the values again.
template <class S>
Status check_finite(Span<const S> x, const char* what, std::size_t cols = 0) noexcept {
  static_assert(std::is_floating_point_v<S> && (sizeof(S) == 4 || sizeof(S) == 8), "check_finite: float or double");
  using U = std::conditional_t<sizeof(S) == 4, std::uint32_t, std::uint64_t>;
  constexpr auto exponent = static_cast<U>(sizeof(S) == 4 ? 0x7F800000ULL : 0x7FF0000000000000ULL);
  U any = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    U u;
    std::memcpy(&u, &x[i], sizeof u);
    any |= static_cast<U>((u & exponent) == exponent);
  }
  if (any == 0) return {};
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (std::isfinite(x[i])) continue;
    if (cols == 0) return Status(Errc::not_finite, what, "[", i, "] is ", x[i]);
    return Status(Errc::not_finite, what, "[", i / cols, ", ", i % cols, "] is ", x[i]);
  }
  return {};
}

}  // namespace vdt
