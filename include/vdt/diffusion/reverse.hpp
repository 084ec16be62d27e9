// vdt/diffusion/reverse.hpp - the generic reverse process, the forward process that builds
// training data, and the standardisation of noised paths.
//
// denoise() runs any scheduler (Ddim, DpmSolverMultistep, ExponentialIntegrator, or a user type
// with the same loop interface) with any noise source and any denoiser callable
//   Status model(Span<const S> x, S model_time, Span<S> out)
// where model_time is the scheduler's model_time(i) (a timestep, or a VE sigma) and out receives
// what the scheduler expects (the prediction_type for the VP schedulers, the denoised x0 for the
// exponential integrator). It starts at options.first_step, so a reverse process can begin from a
// given intermediate state (truncated diffusion: the planner starts from the VLM's proposal,
// which already carries the VLM's residual noise). It never allocates: the caller lends a
// workspace of denoise_workspace_size<Scheduler>(n) values.
//
// The loop interface of a scheduler:
//   int num_steps() const;                 S model_time(int i) const;
//   void begin(int first_step);            // reset multistep history
//   Status step_at(int i, Span<const S> model_output, Span<S> sample, Span<S> workspace,
//                  Noise& noise, S eta);   // sample updated in place
//   static constexpr std::size_t workspace_per_element;
#pragma once

#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/diffusion/noise.hpp"

namespace vdt::diffusion {

struct DenoiseOptions {
  int first_step = 0;  // start here (truncated diffusion); the sample is the state at that step
  double eta = 0;      // DDIM's eta; the other schedulers ignore it
};

// Values of workspace denoise() needs for a sample of n elements.
template <class Scheduler>
constexpr std::size_t denoise_workspace_size(std::size_t n) noexcept {
  return (1 + Scheduler::workspace_per_element) * n;
}

template <class Scheduler, class Denoiser, class Noise>
Status denoise(Scheduler& scheduler, Denoiser&& model, Noise& noise, Span<typename Scheduler::scalar_type> sample,
               Span<typename Scheduler::scalar_type> workspace, const DenoiseOptions& options = {}) noexcept {
  using S = typename Scheduler::scalar_type;
  VDT_CHECK_NOISE_SOURCE(Noise);
  static_assert(std::is_same_v<typename Noise::scalar_type, S>, "the noise source's scalar_type must be the scheduler's");
  static_assert(std::is_invocable_r_v<Status, Denoiser&, Span<const S>, S, Span<S>>,
                "the denoiser must be callable as Status(Span<const S> x, S model_time, Span<S> out)");
  const std::size_t n = sample.size();
  const int steps = scheduler.num_steps();
  if (steps == 0) return Status(Errc::invalid_argument, "denoise: the scheduler has no steps (set its timesteps first)");
  if (!(options.eta >= 0) || !std::isfinite(options.eta)) {
    return Status(Errc::invalid_argument, "denoise: eta must be finite and >= 0, got ", options.eta);
  }
  if (options.first_step < 0 || options.first_step >= steps) {
    return Status(Errc::out_of_range, "first_step ", options.first_step, " is outside [0, ", steps, ")");
  }
  if (workspace.size() < denoise_workspace_size<Scheduler>(n)) {
    return Status(Errc::capacity_exceeded, "denoise workspace has ", workspace.size(), " values, needs ",
                  denoise_workspace_size<Scheduler>(n));
  }
  const Span<S> out = workspace.subspan(0, n);
  const Span<S> rest = workspace.subspan(n, workspace.size() - n);
  scheduler.begin(options.first_step);
  for (int i = options.first_step; i < steps; ++i) {
    VDT_TRY(model(Span<const S>(sample), scheduler.model_time(i), out));
    VDT_TRY(scheduler.step_at(i, Span<const S>(out), sample, rest, noise, static_cast<S>(options.eta)));
  }
  return {};
}

// The forward process with a custom noise source: draws noise into `noise_out` (the training
// target for epsilon prediction) and writes scheduler.add_noise(x0, noise, at) into `noisy`.
// `at` is a timestep for the VP schedulers and a step index for the exponential integrator.
template <class Scheduler, class Noise>
Status forward_noise(const Scheduler& scheduler, Span<const typename Scheduler::scalar_type> x0, int at, Noise& noise,
                     Span<typename Scheduler::scalar_type> noise_out,
                     Span<typename Scheduler::scalar_type> noisy) noexcept {
  VDT_CHECK_NOISE_SOURCE(Noise);
  if (noise_out.size() != x0.size()) {
    return Status(Errc::shape_mismatch, "noise_out has ", noise_out.size(), " elements, x0 has ", x0.size());
  }
  VDT_TRY(noise.fill(noise_out));
  return scheduler.add_noise(x0, Span<const typename Scheduler::scalar_type>(noise_out), at, noisy);
}

// Per-component standardisation of D-vectors (a path's stacked coordinates): z = (x - mean) / std,
// with the mean and the standard deviation (ddof = 1, as torch.std) of a training batch.
template <class Scalar, std::size_t D>
class Standardizer {
 public:
  // Fits to `count x D` row-major values (count >= 2). A component with zero spread is refused.
  Status fit(Span<const Scalar> batch) noexcept {
    if (batch.size() < 2 * D || batch.size() % D != 0) {
      return Status(Errc::shape_mismatch, "batch has ", batch.size(), " values; need at least two whole ", D,
                    "-vectors");
    }
    const std::size_t count = batch.size() / D;
    for (std::size_t i = 0; i < D; ++i) {
      double mean = 0, m2 = 0;
      for (std::size_t p = 0; p < count; ++p) {  // Welford
        const double x = static_cast<double>(batch[p * D + i]);
        if (!std::isfinite(x)) return Status(Errc::not_finite, "batch[", p, "][", i, "] is ", x);
        const double delta = x - mean;
        mean += delta / static_cast<double>(p + 1);
        m2 += delta * (x - mean);
      }
      const double sd = std::sqrt(m2 / static_cast<double>(count - 1));
      if (!(sd > 0)) return Status(Errc::invalid_argument, "component ", i, " has zero spread; cannot standardise");
      mean_[i] = static_cast<Scalar>(mean);
      std_[i] = static_cast<Scalar>(sd);
    }
    return {};
  }
  Status set(Span<const Scalar> mean, Span<const Scalar> std_dev) noexcept {
    if (mean.size() != D || std_dev.size() != D) {
      return Status(Errc::shape_mismatch, "mean and std need ", D, " entries, got ", mean.size(), " and ",
                    std_dev.size());
    }
    for (std::size_t i = 0; i < D; ++i) {
      if (!(std_dev[i] > 0) || !std::isfinite(std_dev[i]) || !std::isfinite(mean[i])) {
        return Status(Errc::invalid_argument, "std[", i, "] = ", std_dev[i], " (mean ", mean[i], ") is not usable");
      }
      mean_[i] = mean[i];
      std_[i] = std_dev[i];
    }
    return {};
  }
  // In place; x holds whole D-vectors.
  Status standardize(Span<Scalar> x) const noexcept {
    VDT_TRY(detail::check_multiple<D>(x.size()));
    for (std::size_t k = 0; k < x.size(); ++k) x[k] = (x[k] - mean_[k % D]) / std_[k % D];
    return {};
  }
  Status unstandardize(Span<Scalar> z) const noexcept {
    VDT_TRY(detail::check_multiple<D>(z.size()));
    for (std::size_t k = 0; k < z.size(); ++k) z[k] = z[k] * std_[k % D] + mean_[k % D];
    return {};
  }
  const std::array<Scalar, D>& mean() const noexcept { return mean_; }
  const std::array<Scalar, D>& std_dev() const noexcept { return std_; }

 private:
  std::array<Scalar, D> mean_{};
  std::array<Scalar, D> std_{};
};

}  // namespace vdt::diffusion
