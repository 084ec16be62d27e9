// vdt/diffusion/dpm_solver.hpp - diffusers' DPMSolverMultistepScheduler, algorithm dpmsolver++
// (Lu et al. 2022), orders 1 and 2, VP form.
//
// Config fields, defaults, timesteps, sigmas and the step logic follow diffusers'
// scheduling_dpmsolver_multistep.py (DPMSolverMultistepScheduler.set_timesteps, .step,
// .convert_model_output, .multistep_dpm_solver_second_order_update; docs/diffusion.md,
// "DPM-Solver++"). The tables are float32 as there: sigmas are the VE sigmas
// sqrt((1 - acp) / acp) rounded to float32, and with zero-SNR betas the last alphas_cumprod is
// patched to 2^-24. The update coefficients are
// computed in Scalar from those float32 sigmas, in diffusers' operation order (which runs them in
// float32 even for double samples; vdt keeps double samples in double).
//   first order  x_t = (s_t / s_s) x - a_t (e^-h - 1) D
//   2M midpoint  ... - 1/2 a_t (e^-h - 1) D1,   heun  ... + a_t ((e^-h - 1) / h + 1) D1
// with D = x0 (data prediction), D1 = (m0 - m1) / r0, lambda = log a - log s, h = lambda_t - lambda_s.
// Schedules with a step that does not move are refused by set_timesteps, where diffusers is not
// well-defined. DPMSolverMultistepScheduler.set_timesteps (scheduling_dpmsolver_multistep.py, the
// step_index releases this file follows) keeps repeated timesteps: linspace spacing with n = 1000
// of 1000 training steps rounds linspace(0, 999, 1001) to timestep 500 twice; leading spacing with
// n + 1 above the unclipped timesteps makes every timestep steps_offset; trailing spacing or
// lambda_min_clipped can end on two timesteps of one sigma (0 and the stray -1, or timestep 0
// then final_sigmas_type sigma_min). Each repeat is a step of h = 0: diffusers' first-order and
// midpoint updates return the sample unchanged, heun computes (e^-h - 1) / h = 0 / 0, and the
// next second-order step divides by r0 = 0 (NaN). Older releases (before timestep_spacing) dropped
// repeats with np.unique, running fewer steps than asked. vdt refuses, naming the repeated
// timestep or sigma; every schedule diffusers computes without a repeat is reproduced bit for bit.
// A leading steps_offset that puts a timestep past the table (diffusers: an IndexError) is refused
// naming steps_offset, that timestep and num_train_timesteps.
// Batches: B items of m elements step at once (batch_size = B); the history holds every item's
// previous data prediction (MaxSampleSize is the whole sample, B x m) and thresholding is per item.
// Not provided: the dpmsolver / sde variants, order 3, Karras/exponential/beta/Lu sigmas (the
// ExponentialIntegrator has Karras and log-uniform sigmas in VE form) and variance_type.
//
//   vdt::diffusion::DpmSolverMultistep<float, 12> dpm;     // history for a 6x2 path
//   VDT_TRY(dpm.set_timesteps(10));
//   for (int t : dpm.timesteps()) { model(x, t, eps); VDT_TRY(dpm.step(eps, t, x, x)); }
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/diffusion/betas.hpp"
#include "vdt/diffusion/options.hpp"
#include "vdt/diffusion/step.hpp"
#include "vdt/diffusion/thresholding.hpp"
#include "vdt/diffusion/timesteps.hpp"

namespace vdt::diffusion {

struct DpmSolverMultistepConfig : BetaConfig {
  int solver_order = 2;  // 1 or 2
  PredictionType prediction_type = PredictionType::epsilon;
  bool thresholding = false;
  double dynamic_thresholding_ratio = 0.995;
  double sample_max_value = 1.0;
  SolverType solver_type = SolverType::midpoint;
  bool lower_order_final = true;
  bool euler_at_final = false;
  FinalSigmas final_sigmas_type = FinalSigmas::zero;
  double lambda_min_clipped = -INFINITY;
  TimestepSpacing timestep_spacing = TimestepSpacing::linspace;
  int steps_offset = 0;
};

template <class Scalar, std::size_t MaxSampleSize, int MaxSteps = 1000, int MaxTrainTimesteps = 1000>
class DpmSolverMultistep {
  static_assert(std::is_floating_point_v<Scalar>, "DpmSolverMultistep<Scalar>: Scalar is float or double");
  static_assert(MaxSampleSize >= 1, "DpmSolverMultistep needs room for the model-output history");
  static_assert(MaxSteps >= 1, "DpmSolverMultistep needs room for at least one inference step");

 public:
  using scalar_type = Scalar;
  using Config = DpmSolverMultistepConfig;
  static constexpr std::size_t max_sample_size = MaxSampleSize;
  // step_at() takes no scratch: the history lives in the scheduler.
  static constexpr std::size_t step_workspace_size(std::size_t /*n*/) noexcept { return 0; }

  DpmSolverMultistep() noexcept {
    if constexpr (MaxTrainTimesteps >= 1000) (void)configure(DpmSolverMultistepConfig{});
  }

  Status configure(const DpmSolverMultistepConfig& config) noexcept {
    num_steps_ = 0;
    if (config.solver_order != 1 && config.solver_order != 2) {
      return Status(Errc::unsupported, "solver_order ", config.solver_order, " (orders 1 and 2 are provided)");
    }
    VDT_TRY(detail::check_vp_config(config, MaxTrainTimesteps, config.thresholding, config.dynamic_thresholding_ratio,
                                    config.sample_max_value, config.steps_offset));
    if (std::isnan(config.lambda_min_clipped) || config.lambda_min_clipped == INFINITY) {
      return Status(Errc::not_finite, "lambda_min_clipped is ", config.lambda_min_clipped,
                    "; it must be finite or -inf (no clipping)");
    }
    VDT_TRY(schedule_.configure(config));
    if (config.rescale_betas_zero_snr) {
      schedule_.alphas_cumprod[at(schedule_.num_train_timesteps - 1)] = 0x1p-24f;  // avoid an infinite sigma
    }
    config_ = config;
    return {};
  }

  const DpmSolverMultistepConfig& config() const noexcept { return config_; }
  const TrainSchedule<MaxTrainTimesteps>& schedule() const noexcept { return schedule_; }
  int num_inference_steps() const noexcept { return num_steps_; }
  Span<const int> timesteps() const noexcept { return {timesteps_.data(), at(num_steps_)}; }
  // num_inference_steps + 1 VE sigmas, the last one 0 or sigma_min (final_sigmas_type).
  Span<const float> sigmas() const noexcept { return {sigmas_.data(), at(num_steps_ + (num_steps_ > 0 ? 1 : 0))}; }
  int step_index() const noexcept { return step_index_; }
  void set_begin_index(int begin_index) noexcept { begin_index_ = begin_index; }

  Status set_timesteps(int num_inference_steps) noexcept {
    const int T = schedule_.num_train_timesteps;
    const int n = num_inference_steps;
    num_steps_ = 0;  // a failed call leaves no half-written schedule behind
    VDT_TRY(detail::check_num_inference_steps(n, T));
    // lambda_min_clipped: drop the trailing timesteps whose log-SNR is below it.
    int clipped = 0;
    for (int t = 0; t < T; ++t) clipped += lambda_f32(t) < config_.lambda_min_clipped ? 1 : 0;
    const int last = T - clipped;
    if (last < 1) {
      return Status(Errc::invalid_argument, "lambda_min_clipped ", config_.lambda_min_clipped,
                    " clips every timestep (the largest log-SNR is ", lambda_f32(0), ")");
    }
    int count = n;
    switch (config_.timestep_spacing) {
      case TimestepSpacing::linspace:
        for (int k = 0; k < n && k < MaxSteps; ++k) {
          timesteps_[at(k)] = static_cast<int>(numpy::round(numpy::linspace_at(0, last - 1, n + 1, n - k)));
        }
        break;
      case TimestepSpacing::leading:
        VDT_TRY(detail::check_steps_offset(config_.steps_offset, n * (last / (n + 1)) + config_.steps_offset, T));
        for (int k = 0; k < n && k < MaxSteps; ++k) timesteps_[at(k)] = (n - k) * (last / (n + 1)) + config_.steps_offset;
        break;
      case TimestepSpacing::trailing: {
        const double ratio = static_cast<double>(T) / n;
        count = numpy::arange_size(last, 0, -ratio);
        for (int k = 0; k < count && k < MaxSteps; ++k) {
          timesteps_[at(k)] = static_cast<int>(numpy::round(numpy::arange_at(last, -ratio, k))) - 1;
        }
        break;
      }
    }
    if (count > MaxSteps) {
      return Status(Errc::capacity_exceeded, "num_inference_steps ", count, " exceeds the capacity ", MaxSteps,
                    " (the MaxSteps template argument)");
    }
    for (int k = 0; k < count; ++k) {
      const int t = timesteps_[at(k)];
      sigmas_[at(k)] = ve_sigma(t < 0 ? 0 : t);  // np.interp clamps below the first grid point
    }
    sigmas_[at(count)] = config_.final_sigmas_type == FinalSigmas::zero ? 0.0f : ve_sigma(0);
    VDT_TRY(check_steps_move(n, count));
    num_steps_ = count;
    step_index_ = -1;
    begin_index_ = -1;
    lower_order_nums_ = 0;
    return {};
  }

  // DPMSolverMultistepScheduler.step: writes prev_sample (may alias sample or model_output).
  Status step(Span<const Scalar> model_output, int timestep, Span<const Scalar> sample, Span<Scalar> prev_sample,
              std::size_t batch_size = 1) noexcept {
    const std::size_t n = sample.size();
    VDT_TRY(check_size(model_output.size(), n, "model_output", "sample"));
    VDT_TRY(check_size(prev_sample.size(), n, "prev_sample", "sample"));
    if (n > MaxSampleSize) {
      return Status(Errc::capacity_exceeded, "sample has ", n, " elements, the history holds ", MaxSampleSize,
                    " (the MaxSampleSize template argument)");
    }
    if (num_steps_ == 0) return Status(Errc::invalid_argument, "DpmSolverMultistep: call set_timesteps() before step()");
    VDT_TRY(check_finite(model_output, "model_output"));
    VDT_TRY(check_finite(sample, "sample"));
    if (batch_size == 0 || n % batch_size != 0) {  // whether or not thresholding uses it
      return Status(Errc::shape_mismatch, "DpmSolverMultistep: ", n, " elements do not split into ", batch_size,
                    " batch items");
    }
    if (step_index_ < 0) init_step_index(timestep);
    if (step_index_ >= num_steps_) {
      return Status(Errc::out_of_range, "step ", step_index_, " is past the last of ", num_steps_, " steps");
    }
    const int i = step_index_, N = num_steps_;
    const bool lower_order_final =
        i == N - 1 && (config_.euler_at_final || (config_.lower_order_final && N < 15) ||
                       config_.final_sigmas_type == FinalSigmas::zero);
    const bool lower_order_second = i == N - 2 && config_.lower_order_final && N < 15;

    // convert_model_output: the data prediction x0, into the newer history slot.
    newest_ ^= 1;
    Scalar* m0 = history(newest_);
    const Scalar* m1 = history(newest_ ^ 1);
    Scalar alpha_s0, sigma_s0;
    alpha_sigma(sigmas_[at(i)], alpha_s0, sigma_s0);
    for (std::size_t k = 0; k < n; ++k) {
      const Scalar x = sample[k], out = model_output[k];
      m0[k] = config_.prediction_type == PredictionType::epsilon ? (x - sigma_s0 * out) / alpha_s0
              : config_.prediction_type == PredictionType::sample ? out
                                                                  : alpha_s0 * x - sigma_s0 * out;
    }
    if (config_.thresholding) {
      VDT_TRY(dynamic_threshold(Span<Scalar>(m0, n), batch_size, config_.dynamic_thresholding_ratio,
                                config_.sample_max_value));
    }

    Scalar alpha_t, sigma_t;
    alpha_sigma(sigmas_[at(i + 1)], alpha_t, sigma_t);
    const Scalar lambda_t = std::log(alpha_t) - std::log(sigma_t);
    const Scalar lambda_s0 = std::log(alpha_s0) - std::log(sigma_s0);
    const Scalar h = lambda_t - lambda_s0;
    const Scalar ratio = sigma_t / sigma_s0;
    const Scalar c0 = alpha_t * (std::exp(-h) - Scalar(1));
    if (config_.solver_order == 1 || lower_order_nums_ < 1 || lower_order_final) {
      for (std::size_t k = 0; k < n; ++k) prev_sample[k] = ratio * sample[k] - c0 * m0[k];
    } else {
      (void)lower_order_second;  // order 2 is the highest provided, so it changes nothing here
      Scalar alpha_s1, sigma_s1;
      alpha_sigma(sigmas_[at(i - 1)], alpha_s1, sigma_s1);
      const Scalar lambda_s1 = std::log(alpha_s1) - std::log(sigma_s1);
      const Scalar r0 = (lambda_s0 - lambda_s1) / h;
      const Scalar inv_r0 = Scalar(1) / r0;
      if (config_.solver_type == SolverType::midpoint) {
        const Scalar c1 = Scalar(0.5) * c0;
        for (std::size_t k = 0; k < n; ++k) {
          const Scalar d1 = inv_r0 * (m0[k] - m1[k]);
          prev_sample[k] = ratio * sample[k] - c0 * m0[k] - c1 * d1;
        }
      } else {
        const Scalar c1 = alpha_t * ((std::exp(-h) - Scalar(1)) / h + Scalar(1));
        for (std::size_t k = 0; k < n; ++k) {
          const Scalar d1 = inv_r0 * (m0[k] - m1[k]);
          prev_sample[k] = ratio * sample[k] - c0 * m0[k] + c1 * d1;
        }
      }
    }
    lower_order_nums_ = lower_order_nums_ + 1 < config_.solver_order ? lower_order_nums_ + 1 : config_.solver_order;
    ++step_index_;
    return {};
  }

  // add_noise(x0, noise, t) = alpha_t x0 + sigma_t noise at sigmas[index of t] (VP quantities).
  Status add_noise(Span<const Scalar> original_samples, Span<const Scalar> noise, int timestep,
                   Span<Scalar> out) const noexcept {
    VDT_TRY(check_size(noise.size(), original_samples.size(), "noise", "original_samples"));
    VDT_TRY(check_size(out.size(), original_samples.size(), "out", "original_samples"));
    if (num_steps_ == 0) return Status(Errc::invalid_argument, "DpmSolverMultistep: call set_timesteps() first");
    const int k = begin_index_ >= 0 ? begin_index_ : index_for_timestep(timestep);
    Scalar alpha_t, sigma_t;
    alpha_sigma(sigmas_[at(k)], alpha_t, sigma_t);
    for (std::size_t e = 0; e < out.size(); ++e) out[e] = alpha_t * original_samples[e] + sigma_t * noise[e];
    return {};
  }

  // ---- the reverse loop's interface (reverse.hpp) ----
  int num_steps() const noexcept { return num_steps_; }
  Scalar model_time(int i) const noexcept { return static_cast<Scalar>(timesteps_[at(i)]); }
  void begin(int first_step) noexcept {
    step_index_ = first_step;
    lower_order_nums_ = 0;
  }
  // What the denoiser is told at step i: the timestep and sigmas()[i] (the float32 table).
  Step<Scalar> step_descriptor(int i, std::size_t batch_size = 1) const noexcept {
    return {i, static_cast<Scalar>(timesteps_[at(i)]), static_cast<Scalar>(sigmas_[at(i)]), batch_size};
  }
  template <class Noise>
  Status step_at(int i, Span<const Scalar> model_output, Span<Scalar> sample, Workspace<Scalar>& /*workspace*/,
                 Noise& /*noise*/, Scalar /*eta*/, std::size_t batch_size = 1) noexcept {
    step_index_ = i;
    return step(model_output, timesteps_[at(i)], sample, sample, batch_size);
  }

 private:
  static constexpr std::size_t at(int i) noexcept { return static_cast<std::size_t>(i); }
  Scalar* history(int slot) noexcept { return history_.data() + static_cast<std::size_t>(slot) * MaxSampleSize; }

  // Every step must lower the sigma. A repeated timestep or sigma is a step of size h = 0, where
  // diffusers' update does not move (order 1, midpoint), computes (e^-h - 1) / h = 0 / 0 (heun),
  // and makes the next second-order step divide by r0 = 0: refused rather than imitated.
  Status check_steps_move(int n, int count) const noexcept {
    for (int k = 0; k < count; ++k) {
      const int t = timesteps_[at(k)];
      if (k + 1 < count && timesteps_[at(k + 1)] == t) {
        return Status(Errc::invalid_argument, "num_inference_steps ", n, " with ", to_string(config_.timestep_spacing),
                      " spacing repeats timestep ", t, " (timesteps[", k, "] and [", k + 1,
                      "]): a step of h = 0 does not move or divides by zero");
      }
      if (sigmas_[at(k + 1)] < sigmas_[at(k)]) continue;
      if (k + 1 == count) {
        return Status(Errc::invalid_argument, "the final sigma ", sigmas_[at(k + 1)], " (final_sigmas_type ",
                      to_string(config_.final_sigmas_type), ") does not fall below ", sigmas_[at(k)],
                      ", the sigma of the last timestep ", t, ": a step of h = 0 does not move or divides by zero");
      }
      return Status(Errc::invalid_argument, "sigmas[", k + 1, "] = ", sigmas_[at(k + 1)], " (timestep ",
                    timesteps_[at(k + 1)], ") does not fall below sigmas[", k, "] = ", sigmas_[at(k)], " (timestep ", t,
                    "): a step of h = 0 does not move or divides by zero");
    }
    return {};
  }

  // sqrt((1 - acp) / acp) in float32, as diffusers' numpy line computes it.
  float ve_sigma(int t) const noexcept {
    const float a = schedule_.alphas_cumprod[at(t)];
    return std::sqrt((1.0f - a) / a);
  }
  double lambda_f32(int t) const noexcept {
    const float a = schedule_.alphas_cumprod[at(t)];
    return static_cast<double>(std::log(std::sqrt(a)) - std::log(std::sqrt(1.0f - a)));
  }
  // _sigma_to_alpha_sigma_t: the VP alpha and sigma of a VE sigma.
  static void alpha_sigma(float ve, Scalar& alpha, Scalar& sigma) noexcept {
    const auto s = static_cast<Scalar>(ve);
    alpha = Scalar(1) / std::sqrt(s * s + Scalar(1));
    sigma = s * alpha;
  }
  // The second occurrence of t if it occurs twice, the last index if it does not occur.
  int index_for_timestep(int t) const noexcept {
    int first = -1;
    for (int k = 0; k < num_steps_; ++k) {
      if (timesteps_[at(k)] != t) continue;
      if (first >= 0) return k;
      first = k;
    }
    return first >= 0 ? first : num_steps_ - 1;
  }
  void init_step_index(int t) noexcept { step_index_ = begin_index_ >= 0 ? begin_index_ : index_for_timestep(t); }

  DpmSolverMultistepConfig config_{};
  TrainSchedule<MaxTrainTimesteps> schedule_{};
  std::array<int, MaxSteps> timesteps_{};
  std::array<float, MaxSteps + 1> sigmas_{};
  std::array<Scalar, 2 * MaxSampleSize> history_{};  // the last two data predictions
  int newest_ = 0;
  int num_steps_ = 0;
  int step_index_ = -1;
  int begin_index_ = -1;
  int lower_order_nums_ = 0;
};

}  // namespace vdt::diffusion
