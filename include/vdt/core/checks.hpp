// vdt/core/checks.hpp - the argument checks every module shares: size arithmetic that cannot
// wrap, sizes, extents and finiteness, each returning a Status that names the argument and the
// position.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt {

// --- Size arithmetic ---------------------------------------------------------------------------
// Every product or sum of sizes, shapes, offsets and strides in vdt goes through these. They
// return false on overflow and leave `out` untouched, so a wrapped value can never be used.
// Inside a view whose extents were checked against its span (check_extents), index arithmetic
// is bounded by the span's size and needs no further check.
template <class U>
constexpr bool checked_mul(U a, U b, U& out) noexcept {
  static_assert(std::is_unsigned_v<U>, "checked_mul: sizes are unsigned");
  if (a != 0 && b > std::numeric_limits<U>::max() / a) return false;
  out = static_cast<U>(a * b);
  return true;
}

template <class U>
constexpr bool checked_add(U a, U b, U& out) noexcept {
  static_assert(std::is_unsigned_v<U>, "checked_add: sizes are unsigned");
  if (b > std::numeric_limits<U>::max() - a) return false;
  out = static_cast<U>(a + b);
  return true;
}

// C++26's std::mul_sat / std::add_sat for sizes: the largest value instead of a wrapped one. For
// the constexpr size helpers (workspace_size(), kv_cache_size()), whose overflowing result must
// stay an impossible size that no buffer has and no Workspace satisfies.
template <class U>
constexpr U mul_sat(U a, U b) noexcept {
  U out = 0;
  return checked_mul(a, b, out) ? out : std::numeric_limits<U>::max();
}

template <class U>
constexpr U add_sat(U a, U b) noexcept {
  U out = 0;
  return checked_add(a, b, out) ? out : std::numeric_limits<U>::max();
}

// n rounded up to a multiple of m (m > 0), saturating like mul_sat: padding to SIMD packets and
// cache lines.
template <class U>
constexpr U round_up_sat(U n, U m) noexcept {
  U out = 0;
  return checked_add(n, static_cast<U>(m - 1), out) ? static_cast<U>(out / m * m) : std::numeric_limits<U>::max();
}

// The largest element count vdt accepts for any tensor, view or buffer: the byte size of any
// dtype (at most 16 bytes an element) still fits Eigen's signed Index and std::size_t.
inline constexpr std::uint64_t max_elements = static_cast<std::uint64_t>(PTRDIFF_MAX) / 16;

namespace detail {
// The dimension at which a shape's element count breaks checked_numel's rule, or rank when it
// does not; numel is the count (0 with any zero extent). constexpr, for the numel() members.
constexpr std::size_t first_excess_extent(const std::uint64_t* shape, std::size_t rank, std::uint64_t& numel) noexcept {
  std::uint64_t nonzero = 1;
  bool any_zero = false;
  for (std::size_t d = 0; d < rank; ++d) {
    if (shape[d] == 0) {
      any_zero = true;
      continue;
    }
    if (!checked_mul(nonzero, shape[d], nonzero) || nonzero > max_elements) return d;
  }
  numel = any_zero ? 0 : nonzero;
  return rank;
}
}  // namespace detail

// The element count of a shape, checked. A zero extent makes the count 0 but does not excuse the
// others: the product of the non-zero extents must also be at most max_elements, so that no
// single extent (a row count of 2^61 over zero columns) can drive a loop or a size computation
// past what a real tensor could hold. Fails with capacity_exceeded naming `what`.
inline Status checked_numel(const std::uint64_t* shape, std::size_t rank, std::uint64_t& numel,
                            const char* what) noexcept {
  std::uint64_t n = 0;
  const std::size_t d = detail::first_excess_extent(shape, rank, n);
  if (d < rank) {
    return Status(Errc::capacity_exceeded, what, ": extent ", shape[d], " at dimension ", d,
                  " takes the element count past the limit of ", max_elements);
  }
  numel = n;
  return {};
}

// checked_numel's count, or UINT64_MAX (a count no buffer matches) where it fails: what the
// numel() members return.
constexpr std::uint64_t numel_or_max(const std::uint64_t* shape, std::size_t rank) noexcept {
  std::uint64_t n = 0;
  return detail::first_excess_extent(shape, rank, n) == rank ? n : UINT64_MAX;
}

// shape_mismatch unless got == want: "model_output has 10 elements, sample has 12".
inline Status check_size(std::size_t got, std::size_t want, const char* what, const char* reference) noexcept {
  if (got == want) return {};
  return Status(Errc::shape_mismatch, what, " has ", got, " elements, ", reference, " has ", want);
}

// A [rows x cols] view of `size` elements. capacity_exceeded when the extents themselves are
// past max_elements (checked_numel's rule: a zero extent does not excuse the other), which is the
// root cause when a wrapped product would have matched; otherwise shape_mismatch unless the view
// has rows * cols elements: "attention input has 1023 elements, expected 8 x 128".
inline Status check_extents(std::size_t size, std::size_t rows, std::size_t cols, const char* what) noexcept {
  const std::uint64_t shape[2] = {rows, cols};
  std::uint64_t want = 0;
  if (!checked_numel(shape, 2, want, what).is_ok()) {
    return Status(Errc::capacity_exceeded, what, ": the extents ", rows, " x ", cols, " exceed the limit of ",
                  max_elements, " elements");
  }
  if (size == want) return {};
  return Status(Errc::shape_mismatch, what, " has ", size, " elements, expected ", rows, " x ", cols);
}

// check_extents for a view that must hold at least one row (a module's tokens, an attention
// context): invalid_argument "attention context has zero rows" first, the extents after.
inline Status check_rows(std::size_t size, std::size_t rows, std::size_t cols, const char* what) noexcept {
  if (rows == 0) return Status(Errc::invalid_argument, what, " has zero rows");
  return check_extents(size, rows, cols, what);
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
