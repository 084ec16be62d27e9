// vdt/stats/lilliefors.hpp - the Lilliefors test: KS for normality with mean and std estimated
// from the sample, with statsmodels' p-values (statsmodels.stats.diagnostic.lilliefors, 0.13).
//
//   z = (x - mean) / std(ddof), D = the two-sided KS statistic of z against N(0, 1).
//   pvalmethod table (the default): statsmodels' TableDist.prob - each alpha column of the
//     simulated critical values linearly interpolated in n (n <= 1600) or the asymptotic
//     exp(b + c1 ln n + c2 ln^2 n) (n > 1600), then alpha linearly interpolated at D; clipped to
//     the table's alpha range [0.001, 0.99] (a D below every critical value gives 0.99).
//   pvalmethod approx: Dallal-Wilkinson (1986), valid below 0.1; above 0.1 the table value, as
//     statsmodels does. For n > 100, D <- D (n/100)^0.49 and n <- 100.
#pragma once

#include <cmath>
#include <cstddef>

#include "vdt/core/expected.hpp"
#include "vdt/detail/lilliefors_table.hpp"
#include "vdt/stats/ks.hpp"

namespace vdt::stats {

enum class LillieforsPvalue { table, approx };

namespace detail {

// statsmodels' TableDist.prob(D, n) for the normal table.
inline double lilliefors_table_prob(double d, double n) noexcept {
  double cv[kLillieforsAlphas];
  if (n > kLillieforsSize[kLillieforsSizes - 1]) {
    const double ln = std::log(n);
    for (int j = 0; j < kLillieforsAlphas; ++j) {
      cv[j] = std::exp(kLillieforsAsymp[j][0] + ln * kLillieforsAsymp[j][1] + ln * ln * kLillieforsAsymp[j][2]);
    }
  } else {
    int i = 0;  // the size interval [size[i], size[i+1]] holding n
    while (i + 2 < kLillieforsSizes && kLillieforsSize[i + 1] < n) ++i;
    const double s0 = kLillieforsSize[i], s1 = kLillieforsSize[i + 1];
    for (int j = 0; j < kLillieforsAlphas; ++j) {
      const double c0 = kLillieforsCrit[i][j], c1 = kLillieforsCrit[i + 1][j];
      cv[j] = (c1 - c0) / (s1 - s0) * (n - s0) + c0;  // scipy interp1d's slope * (x - x0) + y0
    }
  }
  // Critical values fall as alpha grows: walk them in increasing order (alpha descending).
  const int last = kLillieforsAlphas - 1;
  if (d < cv[last]) return kLillieforsAlpha[last];
  if (d > cv[0]) return kLillieforsAlpha[0];
  for (int j = last; j > 0; --j) {
    const double lo = cv[j], hi = cv[j - 1];
    if (d <= hi) {
      const double a_lo = kLillieforsAlpha[j], a_hi = kLillieforsAlpha[j - 1];
      return a_lo + (d - lo) * ((a_hi - a_lo) / (hi - lo));
    }
  }
  return kLillieforsAlpha[0];
}

// Dallal-Wilkinson's approximation (statsmodels pval_lf).
inline double lilliefors_dallal_wilkinson(double d, double n) noexcept {
  if (n > 100) {
    d *= std::pow(n / 100.0, 0.49);
    n = 100;
  }
  return std::exp(-7.01256 * d * d * (n + 2.78019) + 2.99587 * d * std::sqrt(n + 2.78019) - 0.122119 +
                  0.974598 / std::sqrt(n) + 1.67997 / n);
}

}  // namespace detail

struct LillieforsResult {
  double statistic = 0;
  double pvalue = 1;
};

// The Lilliefors normality test of the sample x, at least 4 values. ddof 1 is statsmodels'
// (sample std). scratch: as ks_1samp's.
template <class T>
Expected<LillieforsResult> lilliefors(Span<T> x, int ddof = 1, LillieforsPvalue method = LillieforsPvalue::table,
                                      Span<double> scratch = {}) noexcept {
  VDT_TRY(detail::check_sample(x, 4, "lilliefors"));
  const std::size_t n = x.size();
  VDT_ASSIGN_OR_RETURN(const MeanStd ms, detail::mean_std(x, ddof, "lilliefors"));
  double local[kKsStackSamples];
  VDT_ASSIGN_OR_RETURN(const double* sorted, detail::sorted_copy(x, scratch, local, "lilliefors"));
  // Only the statistic: the Kolmogorov p-value does not apply to fitted parameters.
  const double d =
      detail::ks_statistics(sorted, n, [ms](double v) { return ndtr((v - ms.mean) / ms.std); }).two_sided();
  const double nd = static_cast<double>(n);
  double p = method == LillieforsPvalue::approx ? detail::lilliefors_dallal_wilkinson(d, nd) : 2.0;
  if (p > 0.1) p = detail::lilliefors_table_prob(d, nd);
  return LillieforsResult{d, p};
}

}  // namespace vdt::stats
