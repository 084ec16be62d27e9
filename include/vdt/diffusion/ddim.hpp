// vdt/diffusion/ddim.hpp - diffusers' DDIMScheduler (Song et al. 2020), VP form.
//
// The config has diffusers' field names and defaults, and set_timesteps/step/add_noise/
// get_velocity follow diffusers' scheduling_ddim.py (DDIMScheduler; docs/diffusion.md, "DDIM").
// Every scalar coefficient is computed in Scalar from the float32 alphas_cumprod table; for
// Scalar = float this is diffusers' float32 operation sequence, so a float run equals a torch
// float32 run bit for bit when the compiler does not contract a * b + c into an FMA (the default
// on x86-64 without -mfma/-march=native; pass -ffp-contract=off otherwise). For double the same formulas run in
// double (diffusers would round the coefficients to float32 first).
//
// The prev_timestep quirk: diffusers' step() always takes prev = t - T // n, whatever the spacing,
// so with linspace or trailing spacing a step does not land on the next scheduled timestep
// (diffusers issues #12633, #11347; not fixed upstream). That is the default here, so results
// match diffusers. With prev_timestep_from_schedule = true, step() goes to the next entry of
// timesteps() and trailing spacing no longer appends the stray -1 timestep.
//
// Refused where diffusers fails or computes NaN: a leading steps_offset that puts a timestep past
// alphas_cumprod (diffusers' step() raises IndexError), a step from alphas_cumprod = 1 (the
// variance divides by 1 - acp = 0), epsilon prediction at alphas_cumprod = 0 (zero-SNR tables),
// and eta that is negative, not finite, or so large that 1 - acp_prev - std_dev^2 < 0. DDIM's
// own timesteps cannot repeat (their stride is at least 1 for n <= T). set_alpha_to_one = false
// makes the last step one between equal alphas that returns the sample unchanged: that is
// diffusers' documented behaviour, and kept.
//
// Batches: a sample of B items of m elements is stepped at once with batch_size = B; every
// formula is elementwise except thresholding (per item, as diffusers' _threshold_sample does per
// batch row) and the variance noise (drawn per item, in item order).
//
//   vdt::diffusion::Ddim<float> ddim;                       // diffusers' defaults, any sample size
//   VDT_TRY(ddim.set_timesteps(10));
//   for (int t : ddim.timesteps()) {
//     model(x, t, eps);
//     VDT_TRY(ddim.step(eps, t, x, x, x0));                 // prev_sample may alias sample
//   }
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include <Eigen/Core>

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

struct DdimConfig : BetaConfig {
  bool clip_sample = true;
  double clip_sample_range = 1.0;
  bool set_alpha_to_one = true;
  int steps_offset = 0;
  PredictionType prediction_type = PredictionType::epsilon;
  bool thresholding = false;
  double dynamic_thresholding_ratio = 0.995;
  double sample_max_value = 1.0;
  TimestepSpacing timestep_spacing = TimestepSpacing::leading;
  // Not a diffusers field: false reproduces diffusers' prev = t - T // n (see the file comment).
  bool prev_timestep_from_schedule = false;
};

// The optional arguments of DDIMScheduler.step().
template <class Scalar>
struct DdimStepOptions {
  Scalar eta = 0;                          // 0: deterministic DDIM, 1: DDPM-like variance
  bool use_clipped_model_output = false;   // re-derive epsilon from the clipped x0
  Span<const Scalar> variance_noise{};     // z for eta > 0 (diffusers' variance_noise)
  std::size_t batch_size = 1;              // thresholding works per batch item
};

// Template parameters in every scheduler's order (step.hpp): the scalar, the sample capacity
// (kAnySampleSize: DDIM keeps no per-sample state), the step capacity, the training-table size.
template <class Scalar, std::size_t MaxSampleSize = kAnySampleSize, int MaxSteps = 1000, int MaxTrainTimesteps = 1000>
class Ddim {
  static_assert(std::is_floating_point_v<Scalar>, "Ddim<Scalar>: Scalar is float or double");
  static_assert(MaxSampleSize >= 1, "Ddim<Scalar, MaxSampleSize>: the sample capacity is at least 1");
  static_assert(MaxSteps >= 1, "Ddim needs room for at least one inference step");

 public:
  using scalar_type = Scalar;
  using Config = DdimConfig;
  static constexpr int order = 1;
  static constexpr Scalar init_noise_sigma = 1;
  static constexpr std::size_t max_sample_size = MaxSampleSize;

  // The scratch step_at() takes from the loop's Workspace for a sample of n elements: the sum of
  // its two pieces, x0 and the variance noise (taken only when eta > 0).
  static constexpr std::size_t step_workspace_size(std::size_t n) noexcept {
    return workspace_sum(aligned_count<Scalar>(n), aligned_count<Scalar>(n));
  }

  // diffusers' default config when it fits the capacity; otherwise call configure().
  Ddim() noexcept {
    if constexpr (MaxTrainTimesteps >= 1000) (void)configure(DdimConfig{});
  }

  Status configure(const DdimConfig& config) noexcept {
    num_inference_steps_ = 0;
    num_timesteps_ = 0;
    VDT_TRY(detail::check_vp_config(config, MaxTrainTimesteps, config.thresholding, config.dynamic_thresholding_ratio,
                                    config.sample_max_value, config.steps_offset));
    VDT_TRY(detail::check_finite_field(config.clip_sample_range, "clip_sample_range"));
    if (!(config.clip_sample_range > 0)) {
      return Status(Errc::invalid_argument, "clip_sample_range must be positive, got ", config.clip_sample_range);
    }
    VDT_TRY(schedule_.configure(config));
    config_ = config;
    final_alpha_cumprod_ = config.set_alpha_to_one ? 1.0f : schedule_.alphas_cumprod[0];
    return {};
  }

  const DdimConfig& config() const noexcept { return config_; }
  const TrainSchedule<MaxTrainTimesteps>& schedule() const noexcept { return schedule_; }
  Span<const float> alphas_cumprod() const noexcept {
    return {schedule_.alphas_cumprod.data(), static_cast<std::size_t>(schedule_.num_train_timesteps)};
  }
  float final_alpha_cumprod() const noexcept { return final_alpha_cumprod_; }
  int num_inference_steps() const noexcept { return num_inference_steps_; }
  // The scheduled timesteps, descending. With diffusers' trailing spacing this can hold
  // num_inference_steps + 1 entries, the last being -1 (which indexes alphas_cumprod[T - 1]).
  Span<const int> timesteps() const noexcept { return {timesteps_.data(), static_cast<std::size_t>(num_timesteps_)}; }

  Status set_timesteps(int num_inference_steps) noexcept {
    const int T = schedule_.num_train_timesteps;
    const int n = num_inference_steps;
    num_inference_steps_ = 0;  // a failed call leaves no half-written schedule behind
    num_timesteps_ = 0;
    VDT_TRY(detail::check_num_inference_steps(n, T));
    if (n > MaxSteps) {
      return Status(Errc::capacity_exceeded, "num_inference_steps ", n, " exceeds the capacity ", MaxSteps,
                    " (the MaxSteps template argument)");
    }
    int count = n;
    switch (config_.timestep_spacing) {
      case TimestepSpacing::linspace:
        for (int i = 0; i < n; ++i) {
          timesteps_[at(n - 1 - i)] = static_cast<int>(numpy::round(numpy::linspace_at(0, T - 1, n, i)));
        }
        break;
      case TimestepSpacing::leading:
        VDT_TRY(detail::check_steps_offset(config_.steps_offset, (n - 1) * (T / n) + config_.steps_offset, T));
        for (int i = 0; i < n; ++i) timesteps_[at(n - 1 - i)] = i * (T / n) + config_.steps_offset;
        break;
      case TimestepSpacing::trailing: {
        const double ratio = static_cast<double>(T) / n;
        count = numpy::arange_size(T, 0, -ratio);
        if (config_.prev_timestep_from_schedule && count > n) count = n;  // drop the stray -1
        for (int i = 0; i < count; ++i) {
          timesteps_[at(i)] = static_cast<int>(numpy::round(numpy::arange_at(T, -ratio, i))) - 1;
        }
        break;
      }
    }
    // Steps that would divide by zero: from alphas_cumprod = 1 (1 - acp is a divisor of the
    // variance), and epsilon prediction from alphas_cumprod = 0 (x0 = (x - ...) / sqrt(acp)).
    for (int i = 0; i < count; ++i) {
      const int t = timesteps_[at(i)];
      const float a = schedule_.alphas_cumprod[at(t < 0 ? t + T : t)];
      if (!(a < 1.0f) || (config_.prediction_type == PredictionType::epsilon && !(a > 0.0f))) {
        return Status(Errc::invalid_argument, "timestep ", t, " has alphas_cumprod ", a,
                      a > 0.0f ? ": the DDIM step divides by 1 - alphas_cumprod = 0"
                               : ": epsilon prediction divides by sqrt(alphas_cumprod) = 0");
      }
    }
    num_inference_steps_ = n;
    num_timesteps_ = count;
    return {};
  }

  // diffusers' _get_variance(t, prev), in Scalar.
  Scalar get_variance(int timestep, int prev_timestep) const noexcept {
    const Scalar a_t = alpha_at(timestep);
    const Scalar a_prev = prev_timestep >= 0 ? alpha_at(prev_timestep) : static_cast<Scalar>(final_alpha_cumprod_);
    const Scalar b_t = 1 - a_t, b_prev = 1 - a_prev;
    return (b_prev / b_t) * (1 - a_t / a_prev);
  }

  // The timestep step(t) goes to: t - T // n (diffusers), or the next scheduled one.
  Expected<int> prev_timestep(int timestep) const noexcept {
    if (!config_.prev_timestep_from_schedule) return timestep - schedule_.num_train_timesteps / num_inference_steps_;
    for (int i = 0; i < num_timesteps_; ++i) {
      if (timesteps_[at(i)] == timestep) return i + 1 < num_timesteps_ ? timesteps_[at(i + 1)] : -1;
    }
    return Status(Errc::out_of_range, "timestep ", timestep, " is not in the schedule");
  }

  // DDIMScheduler.step: one reverse step from `timestep`. Writes prev_sample (may alias sample or
  // model_output) and pred_original_sample (x0 after clipping or thresholding; must not alias).
  Status step(Span<const Scalar> model_output, int timestep, Span<const Scalar> sample, Span<Scalar> prev_sample,
              Span<Scalar> pred_original_sample, const DdimStepOptions<Scalar>& options = {}) const noexcept {
    const std::size_t n = sample.size();
    VDT_TRY(check_size(model_output.size(), n, "model_output", "sample"));
    VDT_TRY(check_size(prev_sample.size(), n, "prev_sample", "sample"));
    VDT_TRY(check_size(pred_original_sample.size(), n, "pred_original_sample", "sample"));
    if (n > MaxSampleSize) {
      return Status(Errc::capacity_exceeded, "sample has ", n, " elements, the capacity is ", MaxSampleSize,
                    " (the MaxSampleSize template argument)");
    }
    if (num_inference_steps_ == 0) return Status(Errc::invalid_argument, "Ddim: call set_timesteps() before step()");
    if (options.batch_size == 0 || n % options.batch_size != 0) {  // whether or not thresholding uses it
      return Status(Errc::shape_mismatch, "Ddim: ", n, " elements do not split into ", options.batch_size,
                    " batch items");
    }
    const int T = schedule_.num_train_timesteps;
    if (timestep < -T || timestep >= T) {
      return Status(Errc::out_of_range, "timestep ", timestep, " is outside [0, ", T, ")");
    }
    if (overlaps(pred_original_sample, sample) || overlaps(pred_original_sample, model_output)) {
      return Status(Errc::invalid_argument, "pred_original_sample must not alias sample or model_output");
    }
    if (!(options.eta >= 0) || !std::isfinite(options.eta)) {
      return Status(Errc::invalid_argument, "eta must be finite and >= 0, got ", options.eta);
    }
    if (options.eta > 0) {
      if (options.variance_noise.empty()) {
        return Status(Errc::invalid_argument, "eta > 0 needs variance_noise (draw it from a noise source)");
      }
      VDT_TRY(check_size(options.variance_noise.size(), n, "variance_noise", "sample"));
      VDT_TRY(check_finite(options.variance_noise, "variance_noise"));
    }
    VDT_TRY(check_finite(model_output, "model_output"));
    VDT_TRY(check_finite(sample, "sample"));
    VDT_ASSIGN_OR_RETURN(const int prev, prev_timestep(timestep));

    const Scalar a_t = alpha_at(timestep);
    const Scalar a_prev = prev >= 0 ? alpha_at(prev) : static_cast<Scalar>(final_alpha_cumprod_);
    const Scalar b_t = 1 - a_t;
    const Scalar sqrt_a = std::sqrt(a_t), sqrt_b = std::sqrt(b_t);
    const PredictionType kind = config_.prediction_type;

    // 1. The predicted x0. Eigen's packet loops: the same IEEE operations in the same order as the
    // scalar formulas, without relying on the auto-vectoriser (which gives up on these loops).
    using A = Eigen::Array<Scalar, Eigen::Dynamic, 1>;
    const auto size = static_cast<Eigen::Index>(n);
    Scalar* x0 = pred_original_sample.data();
    const Scalar* xs = sample.data();
    const Scalar* mo = model_output.data();
    Eigen::Map<A> x0a(x0, size);
    const Eigen::Map<const A> x(xs, size), m(mo, size);
    switch (kind) {
      case PredictionType::epsilon: x0a = (x - sqrt_b * m) / sqrt_a; break;
      case PredictionType::sample: x0a = m; break;
      case PredictionType::v_prediction: x0a = sqrt_a * x - sqrt_b * m; break;
    }
    // 2. Thresholding, or else clipping (torch.clamp: min first, then max).
    if (config_.thresholding) {
      VDT_TRY(dynamic_threshold(pred_original_sample, options.batch_size, config_.dynamic_thresholding_ratio,
                                config_.sample_max_value));
    } else if (config_.clip_sample) {
      const auto r = static_cast<Scalar>(config_.clip_sample_range);
      x0a = x0a.max(-r).min(r);
    }
    // 3. The variance, the direction to x_t and x_{t-1} (eq. 12 of the DDIM paper).
    const Scalar variance = (((1 - a_prev) / b_t) * (1 - a_t / a_prev));
    const Scalar std_dev = options.eta * std::sqrt(variance);
    const Scalar dir_sq = 1 - a_prev - std_dev * std_dev;
    if (dir_sq < 0) {  // eta > 1 can ask for more variance than 1 - alphas_cumprod_prev holds
      return Status(Errc::invalid_argument, "eta ", options.eta, " is too large at timestep ", timestep,
                    ": 1 - alphas_cumprod_prev - std_dev^2 = ", dir_sq, " < 0");
    }
    const Scalar dir_coef = std::sqrt(dir_sq);
    const Scalar sqrt_a_prev = std::sqrt(a_prev);
    Scalar* dst = prev_sample.data();
    const Scalar* z = options.eta > 0 ? options.variance_noise.data() : nullptr;
    const int eps_kind = options.use_clipped_model_output ? 3 : static_cast<int>(kind);
    direction_step(dst, x0, xs, mo, z, n, sqrt_a, sqrt_b, sqrt_a_prev, dir_coef, std_dev, eps_kind);
    return {};
  }

  // add_noise(x0, noise, t) = sqrt(acp[t]) x0 + sqrt(1 - acp[t]) noise; out may alias either input.
  Status add_noise(Span<const Scalar> original_samples, Span<const Scalar> noise, int timestep,
                   Span<Scalar> out) const noexcept {
    return mix(original_samples, noise, timestep, out, 1);
  }

  // get_velocity(x, noise, t) = sqrt(acp[t]) noise - sqrt(1 - acp[t]) x, the v_prediction target.
  Status get_velocity(Span<const Scalar> sample, Span<const Scalar> noise, int timestep,
                      Span<Scalar> out) const noexcept {
    return mix(noise, sample, timestep, out, -1);
  }

  // ---- the reverse loop's interface (reverse.hpp) ----
  int num_steps() const noexcept { return num_timesteps_; }
  void begin(int /*first_step*/) noexcept {}  // DDIM keeps no state between steps
  Scalar model_time(int i) const noexcept { return static_cast<Scalar>(timesteps_[at(i)]); }
  // What the denoiser is told at step i: the timestep and its VE sigma sqrt((1 - acp) / acp),
  // computed in Scalar from the float32 alphas_cumprod (the trailing -1 reads entry T - 1). A
  // zero-SNR table's acp = 0 (rescale_betas_zero_snr, entry T - 1) is read as 2^-24, the floor
  // DpmSolverMultistep puts there, so the sigma is finite (about 4096) and the same as its sigmas().
  Step<Scalar> step_descriptor(int i, std::size_t batch_size = 1) const noexcept {
    const int t = timesteps_[at(i)];
    const Scalar acp = alpha_at(t);
    const Scalar a = acp > 0 ? acp : static_cast<Scalar>(0x1p-24f);
    return {i, static_cast<Scalar>(t), std::sqrt((1 - a) / a), batch_size};
  }
  // Step i of the schedule in place on batch_size items; takes x0 (and, for eta > 0, the
  // variance noise, drawn per item in item order) from the workspace and gives them back.
  template <class Noise>
  Status step_at(int i, Span<const Scalar> model_output, Span<Scalar> sample, Workspace<Scalar>& workspace,
                 Noise& noise, Scalar eta, std::size_t batch_size = 1) const noexcept {
    const std::size_t n = sample.size();
    if (batch_size == 0 || n % batch_size != 0) {
      return Status(Errc::shape_mismatch, "Ddim: ", n, " elements do not split into ", batch_size, " batch items");
    }
    ScopedMark<Scalar> mark(workspace);
    Span<Scalar> x0;
    VDT_TRY(workspace.take(n, x0, "Ddim step x0"));
    DdimStepOptions<Scalar> options;
    options.eta = eta;
    options.batch_size = batch_size;
    if (eta > 0) {
      Span<Scalar> z;
      VDT_TRY(workspace.take(n, z, "Ddim step variance noise"));
      const std::size_t m = n / batch_size;
      for (std::size_t b = 0; b < batch_size; ++b) VDT_TRY(noise.fill(z.subspan(b * m, m)));
      options.variance_noise = z;
    }
    return step(model_output, timesteps_[at(i)], sample, sample, x0, options);
  }

 private:
  static constexpr std::size_t at(int i) noexcept { return static_cast<std::size_t>(i); }
  // alphas_cumprod[t] with Python's negative indexing (the trailing -1 reads entry T - 1).
  Scalar alpha_at(int t) const noexcept {
    return static_cast<Scalar>(schedule_.alphas_cumprod[at(t < 0 ? t + schedule_.num_train_timesteps : t)]);
  }
  // prev = sqrt(a_prev) x0 + dir eps (+ std z), with eps from the prediction type (0 epsilon,
  // 1 sample, 2 v_prediction) or re-derived from the clipped x0 (3). dst may alias xs or mo:
  // each packet is read before it is written.
  static void direction_step(Scalar* dst, const Scalar* x0, const Scalar* xs, const Scalar* mo, const Scalar* z,
                             std::size_t n, Scalar sqrt_a, Scalar sqrt_b, Scalar sqrt_a_prev, Scalar dir,
                             Scalar std_dev, int eps_kind) noexcept {
    using A = Eigen::Array<Scalar, Eigen::Dynamic, 1>;
    const auto size = static_cast<Eigen::Index>(n);
    Eigen::Map<A> out(dst, size);
    const Eigen::Map<const A> x0a(x0, size), x(xs, size), m(mo, size);
    switch (eps_kind) {
      case 0: out = sqrt_a_prev * x0a + dir * m; break;
      case 1: out = sqrt_a_prev * x0a + dir * ((x - sqrt_a * m) / sqrt_b); break;
      case 2: out = sqrt_a_prev * x0a + dir * (sqrt_a * m + sqrt_b * x); break;
      default: out = sqrt_a_prev * x0a + dir * ((x - sqrt_a * x0a) / sqrt_b); break;
    }
    if (z != nullptr) out = out + std_dev * Eigen::Map<const A>(z, size);
  }

  // out = sqrt(acp[t]) p + sign sqrt(1 - acp[t]) q (negating the coefficient is exact, so this is
  // torch's `a * p - b * q` bit for bit).
  Status mix(Span<const Scalar> p, Span<const Scalar> q, int t, Span<Scalar> out, int sign) const noexcept {
    VDT_TRY(check_size(q.size(), p.size(), sign > 0 ? "noise" : "sample", sign > 0 ? "original_samples" : "noise"));
    VDT_TRY(check_size(out.size(), p.size(), "out", "the input"));
    if (t < 0 || t >= schedule_.num_train_timesteps) {
      return Status(Errc::out_of_range, "timestep ", t, " is outside [0, ", schedule_.num_train_timesteps, ")");
    }
    const Scalar a = alpha_at(t);
    const Scalar sa = std::sqrt(a), sb = static_cast<Scalar>(sign) * std::sqrt(1 - a);
    for (std::size_t i = 0; i < out.size(); ++i) out[i] = sa * p[i] + sb * q[i];
    return {};
  }
  template <class A, class B>
  static bool overlaps(Span<A> a, Span<B> b) noexcept {
    const auto* a0 = reinterpret_cast<const char*>(a.data());
    const auto* b0 = reinterpret_cast<const char*>(b.data());
    return a.size() > 0 && b.size() > 0 && a0 < b0 + b.size() * sizeof(B) && b0 < a0 + a.size() * sizeof(A);
  }

  DdimConfig config_{};
  TrainSchedule<MaxTrainTimesteps> schedule_{};
  float final_alpha_cumprod_ = 1.0f;
  std::array<int, MaxSteps + 1> timesteps_{};  // + 1: diffusers' trailing spacing may add -1
  int num_inference_steps_ = 0;
  int num_timesteps_ = 0;
};

}  // namespace vdt::diffusion
