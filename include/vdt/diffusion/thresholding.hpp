// vdt/diffusion/thresholding.hpp - diffusers' dynamic thresholding.
//
// Dynamic thresholding (Imagen; diffusers' _threshold_sample): per batch item, s is the
// dynamic_thresholding_ratio quantile of |x0| (torch.quantile: linear interpolation at
// ratio * (N - 1) of the sorted values), s = clamp(s, min = 1, max = sample_max_value) with torch's
// rule that max wins when min > max, and x0 = clamp(x0, -s, s) / s.
// The quantile is found without sorting or scratch memory: a bisection over the bit patterns of
// the non-negative values (ordered like unsigned integers), one counting pass per bit.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::diffusion {
namespace detail {

template <class S>
using Bits = std::conditional_t<sizeof(S) == 4, std::uint32_t, std::uint64_t>;

// The k-th smallest (0-based) of |x_i|, x finite.
template <class S>
S kth_smallest_abs(Span<const S> x, std::size_t k) noexcept {
  using U = Bits<S>;
  const auto from_bits = [](U u) {
    S v;
    std::memcpy(&v, &u, sizeof v);
    return v;
  };
  const S inf = static_cast<S>(INFINITY);
  U lo = 0, hi;
  std::memcpy(&hi, &inf, sizeof hi);
  // Invariant: count(|x| <= from_bits(hi)) > k; find the least such pattern.
  while (lo < hi) {
    const U mid = lo + (hi - lo) / 2;
    const S v = from_bits(mid);
    std::size_t count = 0;
    for (const S e : x) count += std::fabs(e) <= v ? 1U : 0U;
    if (count > k) {
      hi = mid;
    } else {
      lo = mid + 1;
    }
  }
  return from_bits(lo);
}

}  // namespace detail

// torch.quantile(|x|, q) with linear interpolation, q in [0, 1], x non-empty and finite.
template <class S>
S quantile_abs(Span<const S> x, S q) noexcept {
  const S rank = q * static_cast<S>(x.size() - 1);
  const auto below = static_cast<std::size_t>(rank);
  const auto above = static_cast<std::size_t>(std::ceil(rank));
  const S lo = detail::kth_smallest_abs(x, below);
  const S hi = above == below ? lo : detail::kth_smallest_abs(x, above);
  const S w = rank - static_cast<S>(below);
  return w < static_cast<S>(0.5) ? lo + w * (hi - lo) : hi - (hi - lo) * (static_cast<S>(1) - w);  // torch.lerp
}

// Applies dynamic thresholding in place to each of batch_size equal parts of x0.
template <class S>
Status dynamic_threshold(Span<S> x0, std::size_t batch_size, double ratio, double sample_max_value) noexcept {
  if (batch_size == 0 || x0.size() % batch_size != 0) {
    return Status(Errc::shape_mismatch, "thresholding: ", x0.size(), " elements do not split into ", batch_size,
                  " batch items");
  }
  const std::size_t m = x0.size() / batch_size;
  if (m == 0) return {};
  for (std::size_t b = 0; b < batch_size; ++b) {
    const Span<S> item = x0.subspan(b * m, m);
    S s = quantile_abs(Span<const S>(item), static_cast<S>(ratio));
    s = std::fmin(std::fmax(s, static_cast<S>(1)), static_cast<S>(sample_max_value));
    for (S& v : item) v = std::fmin(std::fmax(v, -s), s) / s;
  }
  return {};
}

}  // namespace vdt::diffusion
