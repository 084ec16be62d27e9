// vdt/diffusion/timesteps.hpp - numpy's linspace, arange and round, as set_timesteps uses them.
//
// diffusers builds its inference timesteps with numpy in double and then truncates to int64, so
// matching it needs numpy's exact semantics (docs/diffusion.md, "Inference timesteps"):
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
#include "vdt/core/status.hpp"
#include "vdt/diffusion/betas.hpp"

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

namespace vdt::diffusion::detail {

// A floating config field that must be finite: "beta_start is nan".
inline Status check_finite_field(double value, const char* name) noexcept {
  if (std::isfinite(value)) return {};
  return Status(Errc::not_finite, name, " is ", value, "; it must be finite");
}

// The config checks both VP schedulers (Ddim, DpmSolverMultistep) share, in the order that names
// the root cause first: the table size, then every floating field finite, then the ranges (a
// derived message such as "steps_offset is outside [0, 0)" never hides num_train_timesteps = 0).
inline Status check_vp_config(const BetaConfig& c, int capacity, bool thresholding, double ratio,
                              double sample_max_value, int steps_offset) noexcept {
  const int T = c.num_train_timesteps;
  if (T < 1) return Status(Errc::invalid_argument, "num_train_timesteps must be positive, got ", T);
  if (T > capacity) {
    return Status(Errc::capacity_exceeded, "num_train_timesteps ", T, " exceeds the capacity ", capacity,
                  " (the MaxTrainTimesteps template argument)");
  }
  VDT_TRY(check_finite_field(c.beta_start, "beta_start"));
  VDT_TRY(check_finite_field(c.beta_end, "beta_end"));
  VDT_TRY(check_finite_field(ratio, "dynamic_thresholding_ratio"));
  VDT_TRY(check_finite_field(sample_max_value, "sample_max_value"));
  if (thresholding && !(ratio >= 0 && ratio <= 1)) {
    return Status(Errc::invalid_argument, "dynamic_thresholding_ratio must be in [0, 1], got ", ratio);
  }
  // x0 is divided by clamp(s, 1, sample_max_value), which is sample_max_value when that is below 1.
  if (thresholding && !(sample_max_value > 0)) {
    return Status(Errc::invalid_argument, "sample_max_value must be positive, got ", sample_max_value);
  }
  if (steps_offset < 0 || steps_offset >= T) {
    return Status(Errc::invalid_argument, "steps_offset ", steps_offset, " is outside [0, num_train_timesteps = ", T,
                  ")");
  }
  return {};
}

// Leading spacing adds steps_offset to the largest timestep `top`; diffusers would then index
// alphas_cumprod past its end (an IndexError), so it is refused here.
inline Status check_steps_offset(int steps_offset, int top, int T) noexcept {
  if (top < T) return {};
  return Status(Errc::out_of_range, "steps_offset ", steps_offset, " puts timestep ", top,
                " past the end of the schedule table (num_train_timesteps = ", T, ")");
}

// set_timesteps(n) on a schedule of T training steps (T = 0: not configured).
inline Status check_num_inference_steps(int n, int T) noexcept {
  if (T == 0) return Status(Errc::invalid_argument, "the scheduler's configure() has not succeeded");
  if (n < 1) return Status(Errc::invalid_argument, "num_inference_steps must be positive, got ", n);
  if (n > T) {
    return Status(Errc::out_of_range, "num_inference_steps (", n, ") cannot be larger than num_train_timesteps (", T,
                  ")");
  }
  return {};
}

}  // namespace vdt::diffusion::detail
