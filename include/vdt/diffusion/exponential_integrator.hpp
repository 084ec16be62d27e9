// vdt/diffusion/exponential_integrator.hpp - the paper's reverse update, in VE form with data
// prediction, and its second-order multistep variant (k-diffusion's sample_dpmpp_2m).
//
// The state is x = x0 + sigma * eps (variance exploding) and the model returns the denoised
// D(x, sigma) ~ x0. With sigma(t) = e^-t and h = t_{R+1} - t_R, the paper's update
//   A' <- (sigma(t_{R+1}) / sigma(t_R)) A' - (e^-h - 1) A
// is the first-order DPM-Solver++ step (DDIM with eta = 0, in VE form). Order 2 replaces A by
// D_d = (1 + 1/(2r)) D_i - (1/(2r)) D_{i-1}, r = h_{i-1} / h_i, whenever a previous D exists and
// the next sigma is not 0. The step to sigma = 0 returns D itself. Each step computes
// t = -log sigma, h, the ratio exp(-t_next) / exp(-t) and expm1(-h) exactly as k-diffusion does.
//
// Sigma schedules (each ends with sigma = 0 unless set_sigmas is given another final value):
//   set_vp        a VP schedule's VE sigmas sqrt((1 - acp[t]) / acp[t]) at given timesteps,
//                 so a model trained on DDPM timesteps can be driven in VE form
//   set_karras    (sigma_max^(1/rho) + ramp (sigma_min^(1/rho) - sigma_max^(1/rho)))^rho
//   set_log_uniform  exp(linspace(log sigma_max, log sigma_min, n))
// Mixing a VP state with these VE formulas is the classic mistake: a VP sample is x_VE * alpha,
// alpha = 1 / sqrt(1 + sigma^2) (docs/diffusion.md, "VE and VP").
//
// The order is an IntegratorOrder, so no integrator holds an order it cannot run; a number from
// a file or a command line becomes one through integrator_order(int), which refuses 3.
// Batches: every formula is elementwise, so B items of m elements step at once; the previous
// prediction is kept per item (MaxSampleSize is the whole sample, B x m).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/diffusion/betas.hpp"
#include "vdt/diffusion/options.hpp"
#include "vdt/diffusion/step.hpp"
#include "vdt/diffusion/thresholding.hpp"
#include "vdt/diffusion/timesteps.hpp"

namespace vdt::diffusion {

// first: the paper's update (DPM-Solver++ order 1, DDIM eta 0); second: DPM-Solver++(2M).
enum class IntegratorOrder : int { first = 1, second = 2 };

// The IntegratorOrder of a number, or unsupported naming it (only 1 and 2 exist).
inline Expected<IntegratorOrder> integrator_order(int order) noexcept {
  if (order == 1) return IntegratorOrder::first;
  if (order == 2) return IntegratorOrder::second;
  return Status(Errc::unsupported, "ExponentialIntegrator order ", order, " (1 or 2)");
}

template <class Scalar, std::size_t MaxSampleSize, int MaxSteps = 1000>
class ExponentialIntegrator {
  static_assert(std::is_floating_point_v<Scalar>, "ExponentialIntegrator<Scalar>: Scalar is float or double");
  static_assert(MaxSampleSize >= 1, "ExponentialIntegrator needs room for the previous prediction");
  static_assert(MaxSteps >= 1, "ExponentialIntegrator needs room for at least one step");

 public:
  using scalar_type = Scalar;
  static constexpr std::size_t max_sample_size = MaxSampleSize;
  // step_at() takes no scratch: the previous prediction lives in the integrator.
  static constexpr std::size_t step_workspace_size(std::size_t /*n*/) noexcept { return 0; }

  // An order that is neither first nor second (static_cast<IntegratorOrder>(3)) cannot be refused
  // here; it is kept, and every set_*() and step() refuses it (unsupported) until set_order()
  // gives one that exists: it is never run as a different order.
  explicit ExponentialIntegrator(IntegratorOrder order = IntegratorOrder::second) noexcept : order_(order) {}
  // Takes effect at the next step (a second-order step still needs a previous prediction). An
  // order other than first or second is refused and the current one kept.
  Status set_order(IntegratorOrder order) noexcept {
    VDT_TRY(check_order(order));
    order_ = order;
    return {};
  }
  int order() const noexcept { return static_cast<int>(order_); }

  // n + 1 sigmas: positive and strictly decreasing, the last one 0 or positive. model_times, if
  // given (n values), is what the model is called with at each step instead of the sigma, e.g. the
  // timesteps a VP-trained model expects.
  Status set_sigmas(Span<const Scalar> sigmas, Span<const Scalar> model_times = {}) noexcept {
    num_steps_ = 0;
    VDT_TRY(check_order(order_));
    if (!model_times.empty() && model_times.size() + 1 != sigmas.size()) {
      return Status(Errc::shape_mismatch, "model_times has ", model_times.size(), " entries for ", sigmas.size(),
                    " sigmas; it needs one per step");
    }
    if (sigmas.size() < 2) return Status(Errc::invalid_argument, "sigmas needs at least 2 entries, got ", sigmas.size());
    if (sigmas.size() > static_cast<std::size_t>(MaxSteps) + 1) {
      return Status(Errc::capacity_exceeded, sigmas.size() - 1, " steps exceed the capacity ", MaxSteps,
                    " (the MaxSteps template argument)");
    }
    VDT_TRY(check_finite(sigmas, "sigmas"));
    VDT_TRY(check_finite(model_times, "model_times"));
    for (std::size_t i = 0; i < sigmas.size(); ++i) {
      const bool last = i + 1 == sigmas.size();
      if (!(sigmas[i] > 0) && !(last && sigmas[i] == 0)) {
        return Status(Errc::invalid_argument, "sigmas[", i, "] = ", sigmas[i], " must be positive");
      }
      if (i > 0 && !(sigmas[i] < sigmas[i - 1])) {
        return Status(Errc::invalid_argument, "sigmas must decrease: sigmas[", i, "] = ", sigmas[i],
                      " after ", sigmas[i - 1]);
      }
      sigmas_[i] = sigmas[i];
      model_times_[i] = model_times.empty() || last ? sigmas[i] : model_times[i];
    }
    num_steps_ = static_cast<int>(sigmas.size()) - 1;
    has_timesteps_ = !model_times.empty();
    return {};
  }

  // The VE sigmas of a VP schedule at the given (descending) timesteps, computed in Scalar from the
  // float32 alphas_cumprod; the model is then called with the timestep. final_sigma: zero or the
  // sigma of timestep 0 (diffusers' final_sigmas_type).
  template <int MaxT>
  Status set_vp(const TrainSchedule<MaxT>& schedule, Span<const int> timesteps,
                FinalSigmas final_sigma = FinalSigmas::zero) noexcept {
    num_steps_ = 0;
    VDT_TRY(check_order(order_));
    if (schedule.num_train_timesteps == 0) return Status(Errc::invalid_argument, "set_vp: the schedule is not configured");
    if (timesteps.empty()) return Status(Errc::invalid_argument, "set_vp needs at least one timestep");
    if (timesteps.size() > static_cast<std::size_t>(MaxSteps)) {
      return Status(Errc::capacity_exceeded, timesteps.size(), " steps exceed the capacity ", MaxSteps);
    }
    std::array<Scalar, MaxSteps + 1>& s = sigmas_;
    for (std::size_t i = 0; i < timesteps.size(); ++i) {
      const int t = timesteps[i];
      if (t < 0 || t >= schedule.num_train_timesteps) {
        return Status(Errc::out_of_range, "timesteps[", i, "] = ", t, " is outside [0, ", schedule.num_train_timesteps, ")");
      }
      // The root cause of a sigma that does not fall: a repeated (or rising) timestep.
      if (i > 0 && !(t < timesteps[i - 1])) {
        return Status(Errc::invalid_argument, "timesteps must decrease: timesteps[", i, "] = ", t, " after ",
                      timesteps[i - 1], " (a step of h = 0 does not move)");
      }
      s[i] = ve_sigma(schedule, t);
      model_times_[i] = static_cast<Scalar>(t);
    }
    s[timesteps.size()] = final_sigma == FinalSigmas::zero ? Scalar(0) : ve_sigma(schedule, 0);
    return set_sigmas(Span<const Scalar>(s.data(), timesteps.size() + 1),
                      Span<const Scalar>(model_times_.data(), timesteps.size()));
  }

  // k-diffusion get_sigmas_karras(n, sigma_min, sigma_max, rho) with a final 0.
  Status set_karras(int n, Scalar sigma_min, Scalar sigma_max, Scalar rho = 7) noexcept {
    num_steps_ = 0;
    VDT_TRY(check_order(order_));
    VDT_TRY(check_range(n, sigma_min, sigma_max));
    if (!std::isfinite(rho)) return Status(Errc::not_finite, "rho is ", rho, "; it must be finite");
    if (!(rho > 0)) return Status(Errc::invalid_argument, "rho must be positive, got ", rho);
    std::array<Scalar, MaxSteps + 1>& s = sigmas_;
    const Scalar min_inv_rho = std::pow(sigma_min, Scalar(1) / rho);
    const Scalar max_inv_rho = std::pow(sigma_max, Scalar(1) / rho);
    for (int i = 0; i < n; ++i) {
      const auto ramp = static_cast<Scalar>(numpy::linspace_at(0, 1, n, i));
      s[at(i)] = std::pow(max_inv_rho + ramp * (min_inv_rho - max_inv_rho), rho);
    }
    s[at(n)] = 0;
    return set_sigmas(Span<const Scalar>(s.data(), at(n) + 1));
  }

  // k-diffusion get_sigmas_exponential(n, sigma_min, sigma_max): log-uniform, with a final 0.
  Status set_log_uniform(int n, Scalar sigma_min, Scalar sigma_max) noexcept {
    num_steps_ = 0;
    VDT_TRY(check_order(order_));
    VDT_TRY(check_range(n, sigma_min, sigma_max));
    std::array<Scalar, MaxSteps + 1>& s = sigmas_;
    const double lo = std::log(static_cast<double>(sigma_min)), hi = std::log(static_cast<double>(sigma_max));
    for (int i = 0; i < n; ++i) s[at(i)] = static_cast<Scalar>(std::exp(numpy::linspace_at(hi, lo, n, i)));
    s[at(n)] = 0;
    return set_sigmas(Span<const Scalar>(s.data(), at(n) + 1));
  }

  int num_steps() const noexcept { return num_steps_; }
  Span<const Scalar> sigmas() const noexcept { return {sigmas_.data(), at(num_steps_ + (num_steps_ > 0 ? 1 : 0))}; }
  bool has_timesteps() const noexcept { return has_timesteps_; }
  // What the model is called with at step i: the VP timestep after set_vp, else sigma_i.
  Scalar model_time(int i) const noexcept { return model_times_[at(i)]; }

  // The first step whose sigma is at most sigma_start: where a reverse process that starts from a
  // sample already noised to sigma_start (the VLM proposal) begins. num_steps() if none is.
  int step_for_sigma(Scalar sigma_start) const noexcept {
    int i = 0;
    while (i < num_steps_ && sigmas_[at(i)] > sigma_start) ++i;
    return i;
  }

  // Forgets the previous prediction, so step first_step is first order.
  void begin(int /*first_step*/) noexcept { has_previous_ = false; }

  // Step i in place: x is the VE state at sigmas[i], denoised = D(x, sigmas[i]).
  Status step(int i, Span<const Scalar> denoised, Span<Scalar> x) noexcept {
    VDT_TRY(check_order(order_));
    const std::size_t n = x.size();
    VDT_TRY(check_size(denoised.size(), n, "denoised", "x"));
    if (n > MaxSampleSize) {
      return Status(Errc::capacity_exceeded, "x has ", n, " elements, the history holds ", MaxSampleSize,
                    " (the MaxSampleSize template argument)");
    }
    if (i < 0 || i >= num_steps_) return Status(Errc::out_of_range, "step ", i, " is outside [0, ", num_steps_, ")");
    VDT_TRY(check_finite(denoised, "denoised"));
    VDT_TRY(check_finite(Span<const Scalar>(x), "x"));
    const Scalar sigma = sigmas_[at(i)], sigma_next = sigmas_[at(i + 1)];
    const Scalar t = -std::log(sigma), t_next = -std::log(sigma_next);  // sigma_next = 0: +inf
    const Scalar h = t_next - t;
    const Scalar ratio = std::exp(-t_next) / std::exp(-t);
    const Scalar em = std::expm1(-h);
    const bool second = order_ == IntegratorOrder::second && has_previous_ && i > 0 && sigma_next != 0;
    if (!second) {
      for (std::size_t k = 0; k < n; ++k) x[k] = ratio * x[k] - em * denoised[k];
    } else {
      const Scalar h_last = t - -std::log(sigmas_[at(i - 1)]);
      const Scalar r = h_last / h;
      const Scalar w_new = 1 + 1 / (2 * r), w_old = 1 / (2 * r);
      for (std::size_t k = 0; k < n; ++k) {
        const Scalar d = w_new * denoised[k] - w_old * previous_[k];
        x[k] = ratio * x[k] - em * d;
      }
    }
    for (std::size_t k = 0; k < n; ++k) previous_[k] = denoised[k];
    has_previous_ = true;
    return {};
  }

  // add_noise in VE form: x = x0 + sigma_i noise; out may alias either input.
  Status add_noise(Span<const Scalar> original_samples, Span<const Scalar> noise, int i, Span<Scalar> out) const noexcept {
    VDT_TRY(check_size(noise.size(), original_samples.size(), "noise", "original_samples"));
    VDT_TRY(check_size(out.size(), original_samples.size(), "out", "original_samples"));
    if (i < 0 || i > num_steps_) return Status(Errc::out_of_range, "step ", i, " is outside [0, ", num_steps_, "]");
    const Scalar sigma = sigmas_[at(i)];
    for (std::size_t k = 0; k < out.size(); ++k) out[k] = original_samples[k] + sigma * noise[k];
    return {};
  }

  // ---- the reverse loop's interface (reverse.hpp) ----
  // What the denoiser is told at step i: model_time(i) and sigmas()[i].
  Step<Scalar> step_descriptor(int i, std::size_t batch_size = 1) const noexcept {
    return {i, model_times_[at(i)], sigmas_[at(i)], batch_size};
  }
  template <class Noise>
  Status step_at(int i, Span<const Scalar> model_output, Span<Scalar> sample, Workspace<Scalar>& /*workspace*/,
                 Noise& /*noise*/, Scalar /*eta*/, std::size_t /*batch_size*/ = 1) noexcept {
    return step(i, model_output, sample);
  }

 private:
  static constexpr std::size_t at(int i) noexcept { return static_cast<std::size_t>(i); }
  static Status check_order(IntegratorOrder order) noexcept {
    if (order == IntegratorOrder::first || order == IntegratorOrder::second) return {};
    return integrator_order(static_cast<int>(order)).status();
  }
  template <int MaxT>
  static Scalar ve_sigma(const TrainSchedule<MaxT>& schedule, int t) noexcept {
    const auto a = static_cast<Scalar>(schedule.alphas_cumprod[at(t)]);
    return std::sqrt((1 - a) / a);
  }
  static Status check_range(int n, Scalar sigma_min, Scalar sigma_max) noexcept {
    if (n < 1) return Status(Errc::invalid_argument, "the number of steps must be positive, got ", n);
    if (n > MaxSteps) return Status(Errc::capacity_exceeded, n, " steps exceed the capacity ", MaxSteps);
    if (!std::isfinite(sigma_min)) return Status(Errc::not_finite, "sigma_min is ", sigma_min, "; it must be finite");
    if (!std::isfinite(sigma_max)) return Status(Errc::not_finite, "sigma_max is ", sigma_max, "; it must be finite");
    if (!(sigma_min > 0) || !(sigma_max > sigma_min)) {
      return Status(Errc::invalid_argument, "need 0 < sigma_min < sigma_max, got ", sigma_min, " and ", sigma_max);
    }
    return {};
  }

  std::array<Scalar, MaxSteps + 1> sigmas_{};
  std::array<Scalar, MaxSteps + 1> model_times_{};
  std::array<Scalar, MaxSampleSize> previous_{};
  IntegratorOrder order_ = IntegratorOrder::second;
  int num_steps_ = 0;
  bool has_timesteps_ = false;
  bool has_previous_ = false;
};

}  // namespace vdt::diffusion
