// vdt/diffusion/noise.hpp - noise sources: where the forward process and the stochastic steps
// draw their noise from.
//
// A noise source is any type N with
//   using scalar_type = float or double;
//   vdt::Status fill(vdt::Span<scalar_type> out);   // fills every element of out, or says why not
// checked by vdt::diffusion::is_noise_source_v<N> (and the NoiseSource concept in C++20).
// The library's sources:
//   GaussianNoise        standard normal from vdt's Philox stream (tools/vdt_random.py mirrors it)
//   FittedGaussianNoise  sigma_VLM: the Gaussian N(mean, cov) fitted to D-vectors (a path's
//                        stacked residuals x0, y0, x1, y1, ...), sampled as mean + L z through the
//                        Cholesky factor L of the covariance (Eigen::LLT)
//   BootstrapNoise       resamples the observed residual vectors themselves, uniformly with
//                        replacement
//   FixedNoise           replays a caller buffer, so a run can use exactly a PyTorch run's noise
// FittedGaussianNoise and BootstrapNoise draw whole D-vectors (out.size() must be a multiple of D)
// and transform each one r by the Whitening their constructor is given (so whether the draws are
// centred is written at every construction), then multiply by target_sigma:
//   as_fitted         r                        not centred: the residual distribution as fitted,
//                                              mean included
//   centred_scaled    (r - mean) / s, s^2 = trace(cov) / D    zero mean, average variance 1,
//                                              the correlation shape kept
//   centred_whitened  L^-1 (r - mean)          zero mean, identity covariance (for
//                                              FittedGaussianNoise this is N(0, I))
// The paper's training noise is sigma_VLM "whitened and rescaled": centred_scaled keeps the
// residuals' correlation between waypoints, and target_sigma sets the overall size.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <type_traits>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include "vdt/core/random.hpp"
#include "vdt/core/running_moments.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::diffusion {

template <class N, class = void>
struct is_noise_source : std::false_type {};
template <class N>
struct is_noise_source<N, std::void_t<typename N::scalar_type>>
    : std::bool_constant<std::is_floating_point_v<typename N::scalar_type> &&
                         std::is_same_v<decltype(std::declval<N&>().fill(
                                            std::declval<Span<typename N::scalar_type>>())),
                                        Status>> {};
template <class N>
inline constexpr bool is_noise_source_v = is_noise_source<N>::value;

#if defined(__cpp_concepts) && __cpp_concepts >= 201907L
template <class N>
concept NoiseSource = is_noise_source_v<N>;
#endif

// A readable compile-time check for templates that take a noise source.
#define VDT_CHECK_NOISE_SOURCE(N)                                                                   \
  static_assert(::vdt::diffusion::is_noise_source_v<N>,                                           \
                "not a noise source: it needs `using scalar_type = float|double;` and "          \
                "`vdt::Status fill(vdt::Span<scalar_type>)` (see vdt/diffusion/noise.hpp)")

template <class Scalar>
class GaussianNoise {
 public:
  using scalar_type = Scalar;
  explicit GaussianNoise(std::uint64_t seed = 0, std::uint64_t stream = 0) noexcept : rng_(seed, stream) {}
  Status fill(Span<Scalar> out) noexcept {
    rng_.fill_normal(out.data(), out.size());
    return {};
  }
  PhiloxStream& stream() noexcept { return rng_; }

 private:
  PhiloxStream rng_;
};

template <class Scalar>
class FixedNoise {
 public:
  using scalar_type = Scalar;
  explicit FixedNoise(Span<const Scalar> values = {}) noexcept : values_(values) {}
  Status fill(Span<Scalar> out) noexcept {
    if (out.size() > values_.size() - offset_) {
      return Status(Errc::out_of_range, "FixedNoise exhausted: ", out.size(), " values requested at offset ", offset_,
                    " of ", values_.size());
    }
    for (std::size_t i = 0; i < out.size(); ++i) out[i] = values_[offset_ + i];
    offset_ += out.size();
    return {};
  }
  void rewind() noexcept { offset_ = 0; }
  std::size_t offset() const noexcept { return offset_; }

 private:
  Span<const Scalar> values_;
  std::size_t offset_ = 0;
};

enum class Whitening { as_fitted, centred_scaled, centred_whitened };

namespace detail {

// The fitted Gaussian shape shared by FittedGaussianNoise and BootstrapNoise: mean, the lower
// Cholesky factor L of the covariance (Eigen::LLT, and a row-major copy for the draws), and the
// scale s = sqrt(trace / D).
template <std::size_t D>
struct ResidualShape {
  using Matrix = Eigen::Matrix<double, static_cast<int>(D), static_cast<int>(D)>;
  using Vector = Eigen::Matrix<double, static_cast<int>(D), 1>;
  std::array<double, D> mean{};
  std::array<double, D * D> chol{};
  Eigen::LLT<Matrix> llt;
  double scale = 1;
  bool has_chol = false;

  Status fit(Span<const double> m, Span<const double> cov, bool need_chol) noexcept {
    has_chol = false;
    if (m.size() != D) return Status(Errc::shape_mismatch, "mean has ", m.size(), " entries, expected ", D);
    if (cov.size() != D * D) {
      return Status(Errc::shape_mismatch, "covariance has ", cov.size(), " entries, expected ", D, "x", D);
    }
    double trace = 0;
    for (std::size_t i = 0; i < D; ++i) {
      if (!std::isfinite(m[i])) return Status(Errc::not_finite, "mean[", i, "] is ", m[i]);
      mean[i] = m[i];
      for (std::size_t j = 0; j < D; ++j) {
        const double a = cov[i * D + j], b = cov[j * D + i];
        if (!std::isfinite(a)) return Status(Errc::not_finite, "covariance[", i, ",", j, "] is ", a);
        if (std::fabs(a - b) > 1e-12 * (std::fabs(a) + std::fabs(b))) {
          return Status(Errc::invalid_argument, "covariance is not symmetric at [", i, ",", j, "]: ", a, " vs ", b);
        }
      }
      trace += cov[i * D + i];
    }
    if (!(trace > 0)) return Status(Errc::invalid_argument, "covariance has trace ", trace, "; it must be positive");
    scale = std::sqrt(trace / static_cast<double>(D));
    if (!need_chol) return {};
    // LLT reads the lower triangle (the symmetry is checked above).
    llt.compute(Eigen::Map<const Eigen::Matrix<double, static_cast<int>(D), static_cast<int>(D), Eigen::RowMajor>>(
        cov.data()));
    if (llt.info() != Eigen::Success) {
      // Name the pivot that failed: Eigen stops at the first column k whose pivot
      // cov[k,k] - sum_j<k L[k,j]^2 is not positive, with the columns before it already factored.
      const Matrix& partial = llt.matrixLLT();
      for (std::size_t k = 0; k < D; ++k) {
        double pivot = cov[k * D + k];
        for (std::size_t j = 0; j < k; ++j) {
          const double l = partial(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(j));
          pivot -= l * l;
        }
        if (!(pivot > 0) || !std::isfinite(pivot)) {
          return Status(Errc::invalid_argument, "covariance (", D, "x", D,
                        ") is not positive definite: its Cholesky factorisation (Eigen::LLT) fails at column ", k,
                        ", whose pivot cov[", k, ",", k, "] - sum_j L[", k, ",j]^2 is ", pivot);
        }
      }
      return Status(Errc::invalid_argument, "covariance (", D, "x", D,
                    ") is not positive definite: its Cholesky factorisation (Eigen::LLT) fails");
    }
    const Matrix l = llt.matrixL();
    for (std::size_t i = 0; i < D; ++i) {
      for (std::size_t j = 0; j < D; ++j) {
        chol[i * D + j] = l(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j));
      }
    }
    has_chol = true;
    return {};
  }

  // out[0..D) = target * whiten(r) (r is overwritten).
  template <class S>
  void emit(std::array<double, D>& r, Whitening w, double target, S* out) const noexcept {
    if (w != Whitening::as_fitted) {
      for (std::size_t i = 0; i < D; ++i) r[i] -= mean[i];
    }
    if (w == Whitening::centred_scaled) {
      for (double& v : r) v /= scale;
    } else if (w == Whitening::centred_whitened) {
      Eigen::Map<Vector> y(r.data());
      llt.matrixL().solveInPlace(y);  // L y = r - mean
    }
    for (std::size_t i = 0; i < D; ++i) out[i] = static_cast<S>(r[i] * target);
  }
};

template <std::size_t D>
Status check_multiple(std::size_t n) noexcept {
  if (n % D == 0) return {};
  return Status(Errc::shape_mismatch, "noise of ", n, " values is not a whole number of ", D, "-vectors");
}

// What the two fitted sources share: the fitted shape, their stream, the whitening and the target
// sigma.
template <class Scalar, std::size_t D>
class FittedNoise {
 public:
  using scalar_type = Scalar;
  static constexpr std::size_t dimension = D;

  void set_whitening(Whitening w, double target_sigma = 1.0) noexcept {
    whitening_ = w;
    target_sigma_ = target_sigma;
  }
  Whitening whitening() const noexcept { return whitening_; }
  const std::array<double, D>& mean() const noexcept { return shape_.mean; }

 protected:
  FittedNoise(Whitening w, std::uint64_t seed, std::uint64_t stream) noexcept : rng_(seed, stream), whitening_(w) {}
  // A NaN or infinite target_sigma would turn every draw into NaN or inf.
  Status check_target() const noexcept {
    if (std::isfinite(target_sigma_)) return {};
    return Status(Errc::not_finite, "target_sigma is ", target_sigma_, "; it must be finite");
  }
  // out[0..D) = target sigma * whiten(r) (r is overwritten).
  void emit(std::array<double, D>& r, Scalar* out) const noexcept { shape_.emit(r, whitening_, target_sigma_, out); }

  ResidualShape<D> shape_{};
  PhiloxStream rng_;
  Whitening whitening_ = Whitening::as_fitted;
  double target_sigma_ = 1.0;
};

}  // namespace detail

// N(mean, cov) fitted to D-vectors, drawn as mean + L z (and then whitened as constructed):
//   vdt::diffusion::FittedGaussianNoise<float, 12> sigma_vlm(Whitening::as_fitted, /*seed=*/7);
template <class Scalar, std::size_t D>
class FittedGaussianNoise : public detail::FittedNoise<Scalar, D> {
  static_assert(D >= 1, "FittedGaussianNoise<Scalar, D>: D is the dimension of one residual vector");
  using Base = detail::FittedNoise<Scalar, D>;

 public:
  explicit FittedGaussianNoise(Whitening whitening, std::uint64_t seed = 0, std::uint64_t stream = 0) noexcept
      : Base(whitening, seed, stream) {}

  // sigma_VLM from its mean [D] and row-major covariance [D x D] (the stats report's output,
  // `vdt_ks_report --sigma-out`). A covariance that is not symmetric positive definite is refused.
  Status fit(Span<const double> mean, Span<const double> covariance) noexcept {
    return this->shape_.fit(mean, covariance, /*need_chol=*/true);
  }
  // The lower Cholesky factor L (row-major): covariance = L L^T.
  const std::array<double, D * D>& cholesky() const noexcept { return this->shape_.chol; }

  Status fill(Span<Scalar> out) noexcept {
    const auto& shape = this->shape_;
    if (!shape.has_chol) return Status(Errc::invalid_argument, "FittedGaussianNoise: fit() has not succeeded");
    VDT_TRY(detail::check_multiple<D>(out.size()));
    VDT_TRY(this->check_target());
    std::array<double, D> z{}, r{};
    for (std::size_t v = 0; v < out.size(); v += D) {
      this->rng_.fill_normal(z.data(), D);
      // mean + L z summed in index order. tools/gen_diffusion_reference.py mirrors it and Eigen's
      // LLT: bit for bit in the default x86-64 build (SSE2, no FMA); where Eigen's packets use FMA
      // (-march=native on a CPU that has it) the factor, and so the draws, agree to about 1e-15.
      for (std::size_t i = 0; i < D; ++i) {
        double s = shape.mean[i];
        for (std::size_t k = 0; k <= i; ++k) s += shape.chol[i * D + k] * z[k];
        r[i] = s;
      }
      this->emit(r, out.data() + v);
    }
    return {};
  }
};

// Whitening::centred_whitened needs the Cholesky factor: construct with it (or set_whitening)
// before fit().
template <class Scalar, std::size_t D>
class BootstrapNoise : public detail::FittedNoise<Scalar, D> {
  static_assert(D >= 1, "BootstrapNoise<Scalar, D>: D is the dimension of one residual vector");
  using Base = detail::FittedNoise<Scalar, D>;

 public:
  explicit BootstrapNoise(Whitening whitening, std::uint64_t seed = 0, std::uint64_t stream = 0) noexcept
      : Base(whitening, seed, stream) {}

  // The observed residual vectors, row-major [count x D]; they are viewed, not copied. Their mean
  // and covariance (divided by count - 1) are computed for the whitening.
  Status fit(Span<const double> residuals) noexcept {
    count_ = 0;
    if (residuals.size() < 2 * D || residuals.size() % D != 0) {
      return Status(Errc::shape_mismatch, "residuals have ", residuals.size(), " values; need at least two whole ", D,
                    "-vectors");
    }
    VDT_TRY(check_residuals(residuals));
    const std::size_t count = residuals.size() / D;
    if (static_cast<std::uint64_t>(count) > 0xFFFFFFFFULL) return Status(Errc::capacity_exceeded, "more than 2^32 - 1 residual vectors");
    RunningMoments<double, D> moments;
    for (std::size_t p = 0; p < count; ++p) VDT_TRY(moments.add(residuals.subspan(p * D, D)));
    std::array<double, D * D> cov = moments.m2();
    for (std::size_t i = 0; i < D; ++i) {  // symmetrise the rounding and divide by count - 1
      for (std::size_t j = 0; j < i; ++j) cov[i * D + j] = cov[j * D + i] = 0.5 * (cov[i * D + j] + cov[j * D + i]);
    }
    for (double& c : cov) c /= static_cast<double>(count - 1);
    residuals_ = residuals;
    count_ = count;
    return this->shape_.fit(Span<const double>(moments.mean()), Span<const double>(cov),
                            this->whitening_ == Whitening::centred_whitened);
  }

  Status fill(Span<Scalar> out) noexcept {
    if (count_ == 0) return Status(Errc::invalid_argument, "BootstrapNoise: fit() has not succeeded");
    if (this->whitening_ == Whitening::centred_whitened && !this->shape_.has_chol) {
      return Status(Errc::invalid_argument, "BootstrapNoise: Whitening::centred_whitened was set after fit(); fit again");
    }
    VDT_TRY(detail::check_multiple<D>(out.size()));
    VDT_TRY(this->check_target());
    std::array<double, D> r{};
    for (std::size_t v = 0; v < out.size(); v += D) {
      const std::size_t p = uniform_index(count_);
      for (std::size_t i = 0; i < D; ++i) r[i] = residuals_[p * D + i];
      this->emit(r, out.data() + v);
    }
    return {};
  }

 private:
  static Status check_residuals(Span<const double> residuals) noexcept {
    for (std::size_t i = 0; i < residuals.size(); ++i) {
      if (!std::isfinite(residuals[i])) {
        return Status(Errc::not_finite, "residual ", i / D, " component ", i % D, " is ", residuals[i]);
      }
    }
    return {};
  }
  // Uniform in [0, n), n < 2^32, without modulo bias (Lemire's multiply-and-reject).
  std::size_t uniform_index(std::size_t n) noexcept {
    const auto bound = static_cast<std::uint32_t>(n);
    const std::uint32_t threshold = static_cast<std::uint32_t>(0U - bound) % bound;
    for (;;) {
      const std::uint64_t m = std::uint64_t{this->rng_.next_u32()} * bound;
      if (static_cast<std::uint32_t>(m) >= threshold) return static_cast<std::size_t>(m >> 32);
    }
  }

  Span<const double> residuals_{};
  std::size_t count_ = 0;
};

}  // namespace vdt::diffusion
