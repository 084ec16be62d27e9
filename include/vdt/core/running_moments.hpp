// vdt/core/running_moments.hpp - the running mean and (co)variance of D-vectors in one pass, by
// Welford's update (B. P. Welford, Technometrics 4(3), 1962), one observation at a time:
//   n += 1;  delta = x - mean;  mean += delta / n;  m2 += delta (x - mean)^T
// m2 is the sum of outer products of deviations: the full D x D matrix (Moments::covariance,
// row-major) or only its diagonal (Moments::variance). Fixed size, no allocation, no Eigen.
// The noise fit (diffusion/noise.hpp BootstrapNoise), the standardisation (diffusion/reverse.hpp
// Standardizer) and the stats report's sigma_VLM (stats/report.hpp) all accumulate with it.
//   vdt::RunningMoments<double, 12> m;
//   for (const auto& r : residuals) VDT_TRY(m.add(r));  // shape_mismatch unless r has 12 values
//   double c01 = m.covariance(0, 1, /*ddof=*/1);
#pragma once

#include <array>
#include <cstddef>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt {

enum class Moments { variance, covariance };

template <class T, std::size_t D, Moments Kind = Moments::covariance>
class RunningMoments {
  static_assert(D >= 1, "RunningMoments<T, D>: D is the dimension of one observation");

 public:
  static constexpr std::size_t dimension = D;
  static constexpr bool full = Kind == Moments::covariance;
  using M2 = std::array<T, full ? D * D : D>;

  // One observation of D values. Any other size is refused (shape_mismatch naming both sizes)
  // and nothing is added.
  Status add(Span<const T> x) noexcept {
    if (x.size() != D) {
      return Status(Errc::shape_mismatch, "RunningMoments::add: an observation of ", x.size(),
                    " values, the dimension is ", D);
    }
    ++count_;
    const T n = static_cast<T>(count_);
    std::array<T, D> delta;
    for (std::size_t i = 0; i < D; ++i) {
      delta[i] = x[i] - mean_[i];
      mean_[i] += delta[i] / n;
    }
    if constexpr (full) {
      for (std::size_t i = 0; i < D; ++i) {
        for (std::size_t j = 0; j < D; ++j) m2_[i * D + j] += delta[i] * (x[j] - mean_[j]);
      }
    } else {
      for (std::size_t i = 0; i < D; ++i) m2_[i] += delta[i] * (x[i] - mean_[i]);
    }
    return {};
  }

  void reset() noexcept { *this = RunningMoments{}; }

  std::size_t count() const noexcept { return count_; }
  const std::array<T, D>& mean() const noexcept { return mean_; }
  // The sums of (outer) products of deviations: D x D row-major, or the D diagonal entries.
  const M2& m2() const noexcept { return m2_; }

  // m2 / (count - ddof): ddof 0 is np.var's default, 1 torch.var's. NaN-free only for
  // count > ddof; the caller checks (a division by zero gives inf or NaN, as numpy's does).
  T variance(std::size_t i, int ddof) const noexcept {
    return (full ? m2_[i * D + i] : m2_[i]) / (static_cast<T>(count_) - static_cast<T>(ddof));
  }
  template <bool F = full, class = std::enable_if_t<F>>
  T covariance(std::size_t i, std::size_t j, int ddof) const noexcept {
    return m2_[i * D + j] / (static_cast<T>(count_) - static_cast<T>(ddof));
  }

 private:
  std::size_t count_ = 0;
  std::array<T, D> mean_{};
  M2 m2_{};
};

}  // namespace vdt
