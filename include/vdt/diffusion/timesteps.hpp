// vdt/diffusion/timesteps.hpp - numpy's linspace, arange and round, as set_timesteps uses them.
//
// diffusers builds its inference timesteps with numpy in double and then truncates to int64, so
// matching it needs numpy's exact semantics (reference/schedulers-and-ks.md §1.3):
//   - np.round rounds half to even (std::nearbyint in the default rounding mode, not std::round);
//   - np.linspace(start, stop, num)[i] = i * ((stop - start) / (num - 1)) + start, and the last
//     element is stop itself;
//   - np.arange(start, stop, step) has ceil((stop - start) / step) elements,
//     start + i * ((start + step) - start), which is why trailing spacing sometimes yields an
//     extra element.
// The products are kept unfused (detail::round_here), as numpy's baseline build computes them.
#pragma once

#include <cmath>

#include "vdt/core/random.hpp"

namespace vdt::diffusion::numpy {

inline double round(double v) noexcept { return std::nearbyint(v); }

inline double linspace_at(double start, double stop, int num, int i) noexcept {
  if (num > 1 && i == num - 1) return stop;
  if (num <= 1) return start;
  const double step = (stop - start) / static_cast<double>(num - 1);
  return vdt::detail::round_here(static_cast<double>(i) * step) + start;
}

inline int arange_size(double start, double stop, double step) noexcept {
  const double len = std::ceil((stop - start) / step);
  return len > 0 ? static_cast<int>(len) : 0;
}

inline double arange_at(double start, double step, int i) noexcept {
  const double delta = (start + step) - start;
  return start + vdt::detail::round_here(static_cast<double>(i) * delta);
}

}  // namespace vdt::diffusion::numpy
