// vdt/diffusion/betas.hpp - beta schedules and the cumulative alpha table, as diffusers makes them.
//
// diffusers stores every table as a float32 torch tensor, whatever the sample dtype, and so does
// vdt: TrainSchedule holds float betas, alphas and alphas_cumprod that equal diffusers' bit for
// bit (tests/diffusion checks them against torch in every test run). The schedulers convert an
// entry to their Scalar before using it.
//   linear            torch.linspace(beta_start, beta_end, T, dtype=float32)
//   scaled_linear     torch.linspace(sqrt(beta_start), sqrt(beta_end), T, dtype=float32) ** 2
//   squaredcos_cap_v2 betas_for_alpha_bar(T) in double, then rounded to float32
//   trained           the caller's table (diffusers' trained_betas)
// then optionally rescale_zero_terminal_snr (Lin et al. 2023, Alg. 1) in float32, and
// alphas = 1 - betas, alphas_cumprod = torch.cumprod(alphas) (a double accumulator rounded to
// float32 at each entry, as torch's CPU cumprod does).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>

#include "vdt/core/random.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/diffusion/options.hpp"

namespace vdt::diffusion {

// torch.linspace(start, end, steps) in float32, as torch 1.13's x86-64 CPU kernel computes it:
// step = (end - start) / (steps - 1); indices below steps / 2 count up from start and the rest
// count down from end. Blocks of 16 run as two 8-lane vectors whose first lane is a fused
// start + step * i (or end - step * (steps - 1 - i)) and whose lane j adds the rounded j * step;
// the elements after the last whole block use the fused form each.
inline void torch_linspace_f32(float start, float end, int steps, float* out) noexcept {
  if (steps <= 0) return;
  if (steps == 1) {
    out[0] = start;
    return;
  }
  const float step = (end - start) / static_cast<float>(steps - 1);
  const int halfway = steps / 2;
  const auto fused = [&](int i) {
    return i < halfway ? std::fma(step, static_cast<float>(i), start)
                       : std::fma(-step, static_cast<float>(steps - 1 - i), end);
  };
  int i = 0;
  for (; i + 16 <= steps; i += 16) {
    for (int i0 = i; i0 < i + 16; i0 += 8) {
      const float base = fused(i0);
      out[i0] = base;
      for (int j = 1; j < 8; ++j) out[i0 + j] = base + vdt::detail::round_here(static_cast<float>(j) * step);
    }
  }
  for (; i < steps; ++i) out[i] = fused(i);
}

// diffusers' betas_for_alpha_bar(num_diffusion_timesteps, max_beta, alpha_transform_type):
// beta_i = min(1 - abar((i + 1) / n) / abar(i / n), max_beta) in double, stored as float32.
//   cosine  abar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2      (squaredcos_cap_v2)
//   exp     abar(t) = exp(-12 t)
//   laplace lambda = -0.5 sign(0.5 - t) log(1 - 2|0.5 - t| + 1e-6), abar = sqrt(e^l / (1 + e^l))
inline void betas_for_alpha_bar(int n, float* betas, double max_beta = 0.999,
                                AlphaTransform transform = AlphaTransform::cosine) noexcept {
  const auto alpha_bar = [transform](double t) {
    switch (transform) {
      case AlphaTransform::exp: return std::exp(t * -12.0);
      case AlphaTransform::laplace: {
        const double lmb = -0.5 * std::copysign(1.0, 0.5 - t) * std::log(1.0 - 2.0 * std::fabs(0.5 - t) + 1e-6);
        const double snr = std::exp(lmb);
        return std::sqrt(snr / (1.0 + snr));
      }
      case AlphaTransform::cosine: break;
    }
    const double c = std::cos((t + 0.008) / 1.008 * 3.141592653589793 / 2.0);
    return c * c;
  };
  for (int i = 0; i < n; ++i) {
    const double t1 = static_cast<double>(i) / n;
    const double t2 = static_cast<double>(i + 1) / n;
    const double beta = 1.0 - alpha_bar(t2) / alpha_bar(t1);
    betas[i] = static_cast<float>(beta < max_beta ? beta : max_beta);
  }
}

// torch.cumprod over float32: the running product is kept in double and rounded per entry.
inline void cumprod_f32(const float* in, float* out, int n) noexcept {
  double acc = 1.0;
  for (int i = 0; i < n; ++i) {
    acc *= static_cast<double>(in[i]);
    out[i] = static_cast<float>(acc);
  }
}

// diffusers' rescale_zero_terminal_snr(betas), in float32 as it runs there. The last beta becomes
// exactly 1 and the last alphas_cumprod exactly 0 (zero terminal SNR).
inline void rescale_zero_terminal_snr(float* betas, int n) noexcept {
  if (n < 2) return;
  for (int i = 0; i < n; ++i) betas[i] = 1.0f - betas[i];  // alphas
  cumprod_f32(betas, betas, n);                               // alphas_cumprod
  for (int i = 0; i < n; ++i) betas[i] = std::sqrt(betas[i]);
  const float s0 = betas[0], sT = betas[n - 1];
  const float gain = s0 / (s0 - sT);
  for (int i = 0; i < n; ++i) betas[i] = (betas[i] - sT) * gain;
  for (int i = 0; i < n; ++i) betas[i] = betas[i] * betas[i];  // alphas_bar
  for (int i = n - 1; i >= 1; --i) betas[i] = 1.0f - betas[i] / betas[i - 1];
  betas[0] = 1.0f - betas[0];
}

// The beta fields shared by every VP scheduler config (diffusers' names and defaults).
struct BetaConfig {
  int num_train_timesteps = 1000;
  double beta_start = 0.0001;
  double beta_end = 0.02;
  BetaSchedule beta_schedule = BetaSchedule::linear;
  Span<const float> trained_betas{};  // used when beta_schedule == trained; size T
  bool rescale_betas_zero_snr = false;
};

// The training noise schedule: betas, alphas = 1 - betas and alphas_cumprod, T <= MaxTrainTimesteps.
template <int MaxTrainTimesteps = 1000>
struct TrainSchedule {
  static_assert(MaxTrainTimesteps >= 1, "TrainSchedule needs room for at least one timestep");
  static constexpr int capacity = MaxTrainTimesteps;

  int num_train_timesteps = 0;  // 0 until configure() succeeds
  std::array<float, MaxTrainTimesteps> betas{};
  std::array<float, MaxTrainTimesteps> alphas{};
  std::array<float, MaxTrainTimesteps> alphas_cumprod{};

  Status configure(const BetaConfig& c) noexcept {
    num_train_timesteps = 0;
    const int T = c.num_train_timesteps;
    if (T < 1) return Status(Errc::invalid_argument, "num_train_timesteps must be positive, got ", T);
    if (T > MaxTrainTimesteps) {
      return Status(Errc::capacity_exceeded, "num_train_timesteps ", T, " exceeds the capacity ",
                    MaxTrainTimesteps, " (the MaxTrainTimesteps template argument)");
    }
    if (!std::isfinite(c.beta_start) || !std::isfinite(c.beta_end)) {
      return Status(Errc::not_finite, "beta_start/beta_end must be finite, got ", c.beta_start, " and ", c.beta_end);
    }
    switch (c.beta_schedule) {
      case BetaSchedule::linear:
        torch_linspace_f32(static_cast<float>(c.beta_start), static_cast<float>(c.beta_end), T, betas.data());
        break;
      case BetaSchedule::scaled_linear:
        if (c.beta_start < 0 || c.beta_end < 0) {
          return Status(Errc::invalid_argument, "scaled_linear needs beta_start, beta_end >= 0");
        }
        torch_linspace_f32(static_cast<float>(std::sqrt(c.beta_start)), static_cast<float>(std::sqrt(c.beta_end)), T,
                           betas.data());
        for (int i = 0; i < T; ++i) betas[idx(i)] = betas[idx(i)] * betas[idx(i)];
        break;
      case BetaSchedule::squaredcos_cap_v2: betas_for_alpha_bar(T, betas.data()); break;
      case BetaSchedule::trained:
        if (c.trained_betas.size() != static_cast<std::size_t>(T)) {
          return Status(Errc::shape_mismatch, "trained_betas has ", c.trained_betas.size(),
                        " entries, num_train_timesteps is ", T);
        }
        for (int i = 0; i < T; ++i) betas[idx(i)] = c.trained_betas[idx(i)];
        break;
    }
    for (int i = 0; i < T; ++i) {
      const float b = betas[idx(i)];
      if (!(b >= 0.0f && b <= 1.0f)) {
        return Status(Errc::invalid_argument, "beta[", i, "] = ", b, " is outside [0, 1] (beta_start ", c.beta_start,
                      ", beta_end ", c.beta_end, ")");
      }
    }
    if (c.rescale_betas_zero_snr) rescale_zero_terminal_snr(betas.data(), T);
    for (int i = 0; i < T; ++i) alphas[idx(i)] = 1.0f - betas[idx(i)];
    cumprod_f32(alphas.data(), alphas_cumprod.data(), T);
    num_train_timesteps = T;
    return {};
  }

 private:
  static constexpr std::size_t idx(int i) noexcept { return static_cast<std::size_t>(i); }
};

}  // namespace vdt::diffusion
