// vdt/planner/path.hpp - the path representation the denoiser works in: absolute waypoints or
// deltas, normalised per coordinate by the training statistics (docs/planner.md, "State").
//
//   deltas:   r_j = a_j - a_{j-1}, a_{-1} = (0, 0) (the ego origin); inverse: the cumulative sum
//   absolute: r_j = a_j
//   normalised z = (r - mean) / std per coordinate (x, y); inverse r = z * std + mean
// A path is [n x 2] row-major (x forward, y left, metres). Nothing here allocates; in and out may
// alias.
#pragma once

#include <cstddef>

#include "vdt/core/span.hpp"
#include "vdt/planner/config.hpp"

namespace vdt::planner {

// out = the representation of the absolute path a ([n x 2], n = a.size() / 2).
template <class S>
void to_repr(PathRepr repr, Span<const S> a, Span<S> out) noexcept {
  const std::size_t n = a.size() / 2;
  if (repr == PathRepr::absolute) {
    for (std::size_t i = 0; i < 2 * n; ++i) out[i] = a[i];
    return;
  }
  // Backwards, so that out may alias a.
  for (std::size_t j = n; j-- > 0;) {
    for (std::size_t c = 0; c < 2; ++c) out[2 * j + c] = a[2 * j + c] - (j > 0 ? a[2 * (j - 1) + c] : S(0));
  }
}

// out = the absolute path of the representation r.
template <class S>
void from_repr(PathRepr repr, Span<const S> r, Span<S> out) noexcept {
  const std::size_t n = r.size() / 2;
  S acc[2] = {S(0), S(0)};
  for (std::size_t j = 0; j < n; ++j) {
    for (std::size_t c = 0; c < 2; ++c) {
      if (repr == PathRepr::absolute) {
        out[2 * j + c] = r[2 * j + c];
      } else {
        acc[c] += r[2 * j + c];
        out[2 * j + c] = acc[c];
      }
    }
  }
}

// z = (r - mean) / std per coordinate, in place over whole (x, y) pairs.
template <class S>
void normalise(Span<S> r, const S* mean, const S* std_dev) noexcept {
  for (std::size_t k = 0; k < r.size(); ++k) r[k] = (r[k] - mean[k % 2]) / std_dev[k % 2];
}
// r = z * std + mean per coordinate, in place.
template <class S>
void unnormalise(Span<S> z, const S* mean, const S* std_dev) noexcept {
  for (std::size_t k = 0; k < z.size(); ++k) z[k] = z[k] * std_dev[k % 2] + mean[k % 2];
}

}  // namespace vdt::planner
