// vdt/diffusion/reverse.hpp - the generic reverse process, the forward process that builds
// training data, and the standardisation of noised paths.
//
// denoise() runs any scheduler (Ddim, DpmSolverMultistep, ExponentialIntegrator, or a user type
// with the same loop interface) with any noise source and any denoiser callable
//   Status model(Span<const S> x, const Step<S>& step, Span<S> out, Workspace<S>& workspace)
// (or, for a model that needs no scratch, the same without the workspace) told the step's index,
// model time and VE sigma (step.hpp), so no denoiser searches a sigma table. The workspace is
// denoise()'s own, so a network (an nn::DiT) runs from the same arena; what the model takes is
// given back before the scheduler steps. out receives what the scheduler expects (the prediction_type for the VP schedulers, the
// denoised x0 for the exponential integrator). The sample holds options.batch_size items one
// after another; the model is called once per step for all of them, and each item is stepped as
// if alone (bit for bit: thresholding per item, noise drawn per item in item order, multistep
// history per item). It starts at options.first_step, so a reverse process can begin from a given
// intermediate state (truncated diffusion: the planner starts from the VLM's proposal, which
// already carries the VLM's residual noise). It never allocates: its scratch comes from a
// vdt::Workspace (core/workspace.hpp) of denoise_workspace_size<Scheduler>(n, model_workspace)
// scalars.
//
// The loop interface of a scheduler:
//   int num_steps() const;
//   Step<S> step_descriptor(int i, std::size_t batch_size) const;
//   void begin(int first_step);            // reset multistep history
//   Status step_at(int i, Span<const S> model_output, Span<S> sample, Workspace<S>& workspace,
//                  Noise& noise, S eta, std::size_t batch_size);   // sample updated in place
//   static constexpr std::size_t step_workspace_size(std::size_t n);  // what step_at takes
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/running_moments.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/diffusion/noise.hpp"
#include "vdt/diffusion/step.hpp"

namespace vdt::diffusion {

struct DenoiseOptions {
  int first_step = 0;          // start here (truncated diffusion); the sample is the state at that step
  double eta = 0;              // DDIM's eta; the other schedulers ignore it
  std::size_t batch_size = 1;  // items in the sample, each of sample.size() / batch_size elements
};

// Scalars of workspace denoise() needs for a sample of n elements (all items), with a denoiser
// that takes model_workspace scalars (its own workspace_size(), alignment included; 0 for one that
// takes none): the alignment slack, the model output, and the larger of the model's scratch and
// the scheduler step's (the model's pieces are given back before step_at takes its own). Exact:
// over an aligned buffer the loop's high-water mark is this minus the slack (for DDIM, when
// eta > 0; with eta = 0 its noise piece is not taken).
template <class Scheduler>
constexpr std::size_t denoise_workspace_size(std::size_t n, std::size_t model_workspace = 0) noexcept {
  using S = typename Scheduler::scalar_type;
  return workspace_sum(workspace_slack<S>(), aligned_count<S>(n),
                       workspace_max(model_workspace, Scheduler::step_workspace_size(n)));
}

namespace detail {
template <class S, class Denoiser>
inline constexpr bool denoiser_takes_workspace_v =
    std::is_invocable_r_v<Status, Denoiser&, Span<const S>, const Step<S>&, Span<S>, Workspace<S>&>;
template <class S, class Denoiser>
inline constexpr bool denoiser_v = denoiser_takes_workspace_v<S, Denoiser> ||
                                   std::is_invocable_r_v<Status, Denoiser&, Span<const S>, const Step<S>&, Span<S>>;

// One model call; every piece the model takes from the workspace is given back when it returns.
template <class S, class Denoiser>
Status call_denoiser(Denoiser& model, Span<const S> x, const Step<S>& step, Span<S> out,
                     Workspace<S>& workspace) noexcept {
  ScopedMark<S> mark(workspace);
  if constexpr (denoiser_takes_workspace_v<S, Denoiser>) {
    return model(x, step, out, workspace);
  } else {
    return model(x, step, out);
  }
}
}  // namespace detail

template <class Scheduler, class Denoiser, class Noise>
Status denoise(Scheduler& scheduler, Denoiser&& model, Noise& noise, Span<typename Scheduler::scalar_type> sample,
               Workspace<typename Scheduler::scalar_type>& workspace, const DenoiseOptions& options = {}) noexcept {
  using S = typename Scheduler::scalar_type;
  VDT_CHECK_NOISE_SOURCE(Noise);
  static_assert(std::is_same_v<typename Noise::scalar_type, S>, "the noise source's scalar_type must be the scheduler's");
  static_assert(detail::denoiser_v<S, Denoiser>,
                "the denoiser must be callable as Status(Span<const S> x, const Step<S>& step, Span<S> out, "
                "Workspace<S>& workspace) or Status(Span<const S> x, const Step<S>& step, Span<S> out)");
  const std::size_t n = sample.size();
  const int steps = scheduler.num_steps();
  if (steps == 0) return Status(Errc::invalid_argument, "denoise: the scheduler has no steps (set its timesteps first)");
  if (!(options.eta >= 0) || !std::isfinite(options.eta)) {
    return Status(Errc::invalid_argument, "denoise: eta must be finite and >= 0, got ", options.eta);
  }
  if (options.first_step < 0 || options.first_step >= steps) {
    return Status(Errc::out_of_range, "first_step ", options.first_step, " is outside [0, ", steps, ")");
  }
  if (options.batch_size == 0 || n % options.batch_size != 0) {
    return Status(Errc::shape_mismatch, "denoise: a sample of ", n, " elements does not split into ",
                  options.batch_size, " batch items");
  }
  ScopedMark<S> mark(workspace);
  Span<S> out;
  VDT_TRY(workspace.take(n, out, "denoise model output"));
  scheduler.begin(options.first_step);
  for (int i = options.first_step; i < steps; ++i) {
    VDT_TRY(detail::call_denoiser<S>(model, Span<const S>(sample), scheduler.step_descriptor(i, options.batch_size),
                                     out, workspace));
    VDT_TRY(scheduler.step_at(i, Span<const S>(out), sample, workspace, noise, static_cast<S>(options.eta),
                              options.batch_size));
  }
  return {};
}
// The same over a temporary Workspace: denoise(s, model, noise, x, vdt::Workspace<float>(scratch)).
template <class Scheduler, class Denoiser, class Noise>
Status denoise(Scheduler& scheduler, Denoiser&& model, Noise& noise, Span<typename Scheduler::scalar_type> sample,
               Workspace<typename Scheduler::scalar_type>&& workspace, const DenoiseOptions& options = {}) noexcept {
  return denoise(scheduler, static_cast<Denoiser&&>(model), noise, sample, workspace, options);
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
    RunningMoments<double, D, Moments::variance> moments;
    std::array<double, D> row{};
    for (std::size_t p = 0; p < count; ++p) {
      for (std::size_t i = 0; i < D; ++i) {
        row[i] = static_cast<double>(batch[p * D + i]);
        if (!std::isfinite(row[i])) return Status(Errc::not_finite, "batch[", p, "][", i, "] is ", row[i]);
      }
      VDT_TRY(moments.add(Span<const double>(row)));
    }
    for (std::size_t i = 0; i < D; ++i) {
      const double sd = std::sqrt(moments.variance(i, 1));
      if (!(sd > 0)) return Status(Errc::invalid_argument, "component ", i, " has zero spread; cannot standardise");
      mean_[i] = static_cast<Scalar>(moments.mean()[i]);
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
