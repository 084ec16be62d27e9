// vdt/stats/ks.hpp - Kolmogorov-Smirnov tests with scipy's semantics, and the decision rule.
//
// ks_1samp mirrors scipy.stats.ks_1samp (scipy 1.10): the sample is sorted, D+ = max(i/n - F)
// and D- = max(F - (i-1)/n); two-sided D is D+ when D+ > D- (so a tie reports D- and sign -1).
// One-sided p-values are smirnov(n, D) whatever the method; two-sided 'auto' is 'exact'
// (kstwo_sf), 'asymp' is kolmogorov(D sqrt(n)), 'approx' is 2 smirnov(n, D), clipped to [0, 1].
//
// ks_normal_fitted is the check the VDT-Auto paper runs: mean and std estimated from the very
// sample (ddof explicit), then the plain Kolmogorov distribution. It is far too lenient at small
// n (size ~0.01-0.03 % at 5 %); use lilliefors for the correct test.
//
// Samples are Spans of float or double (const or not), as everywhere in vdt; every computation
// runs in double (float widens exactly). Scratch buffers are Spans of double, checked for size.
//
// H0 is "the sample comes from the distribution". The decision is normality_not_rejected(p,
// alpha), true when p >= alpha: consistent with normal, not proof of it.
//
// Bad input is refused in the order that names the root cause: an empty or null sample (or too
// few observations), then a parameter that is not finite or out of range (loc, scale, ddof), then
// the first NaN or infinity in the sample with its index, then what follows from the data (zero
// spread, a cdf value outside [0, 1]).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/stats/kolmogorov.hpp"
#include "vdt/stats/normal.hpp"

namespace vdt::stats {

enum class Alternative { two_sided, less, greater };
enum class KsMethod { automatic, exact, asymp, approx };  // scipy's 'auto', 'exact', ...

struct KsResult {
  double statistic = 0;
  double pvalue = 1;
  double statistic_location = 0;  // the sample value where the statistic is attained
  int statistic_sign = 1;         // +1 for D+, -1 for D-
};

// p >= alpha: the data are consistent with H0 at level alpha. Named so that it cannot be read
// as "the data are normal".
constexpr bool normality_not_rejected(double pvalue, double alpha) noexcept { return pvalue >= alpha; }

// A significance level must lie in (0, 1): alpha = 0 never rejects, alpha = 1 always does, and a
// NaN alpha makes every p >= alpha false.
inline Status check_alpha(double alpha) noexcept {
  if (std::isnan(alpha) || !(alpha > 0 && alpha < 1)) {
    return Status(Errc::invalid_argument, "alpha must be in (0, 1), got ", alpha);
  }
  return {};
}

// Samples up to this size are sorted on the stack; larger ones need a caller scratch buffer.
inline constexpr std::size_t kKsStackSamples = 256;

namespace detail {
template <class T>
Status check_sample(Span<T> sample, std::size_t min_n, const char* test) noexcept {
  static_assert(std::is_floating_point_v<std::remove_const_t<T>>, "samples are float or double");
  const T* x = sample.data();
  const std::size_t n = sample.size();
  if (n == 0) return Status(Errc::invalid_argument, test, ": the sample is empty");
  if (x == nullptr) return Status(Errc::invalid_argument, test, ": the sample is a null pointer with ", n, " values");
  if (n < min_n) {
    return Status(Errc::invalid_argument, test, ": needs at least ", min_n, " observations, got ", n);
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(x[i])) return Status(Errc::not_finite, test, ": sample[", i, "] is ", static_cast<double>(x[i]));
  }
  return Status{};
}

// D+ and D- over sorted x with cdf values F(x), and where each is attained. bad_x is the first
// x whose F(x) is NaN or outside [0, 1] (a NaN would drop out of every comparison below and leave a
// wrong statistic), with bad_f its value.
struct KsStatistics {
  double dplus = -1, dminus = -1, loc_plus = 0, loc_minus = 0;
  bool cdf_ok = true;
  double bad_x = 0, bad_f = 0;
  double two_sided() const noexcept { return dplus > dminus ? dplus : dminus; }
};
template <class Cdf>
KsStatistics ks_statistics(const double* sorted, std::size_t n, Cdf&& cdf) noexcept {
  const double nd = static_cast<double>(n);
  KsStatistics s;
  for (std::size_t i = 0; i < n; ++i) {
    const double f = cdf(sorted[i]);
    if (!(f >= 0.0 && f <= 1.0) && s.cdf_ok) s.cdf_ok = false, s.bad_x = sorted[i], s.bad_f = f;
    const double up = (static_cast<double>(i) + 1.0) / nd - f;
    const double down = f - static_cast<double>(i) / nd;
    if (up > s.dplus) s.dplus = up, s.loc_plus = sorted[i];  // first maximum, as numpy's argmax
    if (down > s.dminus) s.dminus = down, s.loc_minus = sorted[i];
  }
  return s;
}

template <class Cdf>
Expected<KsResult> ks_sorted(const double* sorted, std::size_t n, Cdf&& cdf, Alternative alt, KsMethod method,
                             const char* test) noexcept {
  const double nd = static_cast<double>(n);
  const KsStatistics st = ks_statistics(sorted, n, cdf);
  if (!st.cdf_ok) {
    return Status(st.bad_f == st.bad_f ? Errc::invalid_argument : Errc::not_finite, test, ": the cdf at ", st.bad_x,
                  " is ", st.bad_f, ", not a probability in [0, 1]");
  }
  const double dplus = st.dplus, dminus = st.dminus, loc_plus = st.loc_plus, loc_minus = st.loc_minus;
  const long ln = static_cast<long>(n);
  KsResult r;
  if (alt == Alternative::greater) {
    r = {dplus, smirnov(ln, dplus), loc_plus, 1};
  } else if (alt == Alternative::less) {
    r = {dminus, smirnov(ln, dminus), loc_minus, -1};
  } else {
    r = dplus > dminus ? KsResult{dplus, 0, loc_plus, 1} : KsResult{dminus, 0, loc_minus, -1};
    switch (method) {
      case KsMethod::automatic:
      case KsMethod::exact: r.pvalue = kstwo_sf(ln, r.statistic); break;
      case KsMethod::asymp: r.pvalue = kolmogorov(r.statistic * std::sqrt(nd)); break;
      case KsMethod::approx: r.pvalue = 2 * smirnov(ln, r.statistic); break;
    }
  }
  r.pvalue = std::clamp(r.pvalue, 0.0, 1.0);
  return r;
}
// Copies x into scratch (or `local`, kKsStackSamples doubles, when scratch is empty) and sorts it.
template <class T>
Expected<const double*> sorted_copy(Span<T> x, Span<double> scratch, double* local, const char* test) noexcept {
  const std::size_t n = x.size();
  if (scratch.empty() && n > kKsStackSamples) {
    return Status(Errc::capacity_exceeded, test, ": ", n, " observations need a scratch buffer (the stack holds ",
                  kKsStackSamples, ")");
  }
  if (!scratch.empty() && scratch.size() < n) {
    return Status(Errc::capacity_exceeded, test, ": the scratch buffer holds ", scratch.size(), " doubles, ", n,
                  " observations need ", n);
  }
  double* buf = !scratch.empty() ? scratch.data() : local;
  for (std::size_t i = 0; i < n; ++i) buf[i] = static_cast<double>(x[i]);  // float samples widen exactly
  std::sort(buf, buf + n);
  return static_cast<const double*>(buf);
}
}  // namespace detail

// One-sample KS test of the sample x against `cdf` (a callable double -> double). The sample is
// copied and sorted into `scratch` (at least x.size() doubles) or, when scratch is empty and
// x.size() <= 256, on the stack; it never allocates.
template <class T, class Cdf>
Expected<KsResult> ks_1samp(Span<T> x, Cdf&& cdf, Alternative alt = Alternative::two_sided,
                            KsMethod method = KsMethod::automatic, Span<double> scratch = {}) noexcept {
  VDT_TRY(detail::check_sample(x, 1, "ks_1samp"));
  const std::size_t n = x.size();
  double local[kKsStackSamples];
  VDT_ASSIGN_OR_RETURN(const double* sorted, detail::sorted_copy(x, scratch, local, "ks_1samp"));
  VDT_ASSIGN_OR_RETURN(const KsResult r, detail::ks_sorted(sorted, n, cdf, alt, method, "ks_1samp"));
  if (!std::isfinite(r.pvalue)) return Status(Errc::not_finite, "ks_1samp: the p-value is not finite");
  return r;
}

// scipy.stats.kstest(x, 'norm', args=(loc, scale)): ks_1samp against N(loc, scale^2), with loc
// and scale checked first (finite, scale > 0) so that a bad parameter is named as such.
template <class T>
Expected<KsResult> ks_1samp_norm(Span<T> x, double loc = 0, double scale = 1, Alternative alt = Alternative::two_sided,
                                 KsMethod method = KsMethod::automatic, Span<double> scratch = {}) noexcept {
  if (x.empty()) return Status(Errc::invalid_argument, "ks_1samp: the sample is empty");
  if (!std::isfinite(loc)) return Status(Errc::not_finite, "ks_1samp: loc is ", loc, "; it must be finite");
  if (!std::isfinite(scale)) return Status(Errc::not_finite, "ks_1samp: scale is ", scale, "; it must be finite");
  if (!(scale > 0)) return Status(Errc::invalid_argument, "ks_1samp: scale must be positive, got ", scale);
  return ks_1samp(x, [loc, scale](double v) { return ndtr((v - loc) / scale); }, alt, method, scratch);
}

// The sample mean and standard deviation with the given delta degrees of freedom (np.std's
// ddof: 0 divides by n, 1 by n - 1).
struct MeanStd {
  double mean, std;
};
namespace detail {
// The mean and the sum of squared deviations, in double, summed in order (two passes).
struct MeanSs {
  double mean, ss;
};
template <class T>
MeanSs mean_ss(Span<T> sample) noexcept {
  const T* x = sample.data();
  const std::size_t n = sample.size();
  double mean = 0;
  for (std::size_t i = 0; i < n; ++i) mean += static_cast<double>(x[i]);
  mean /= static_cast<double>(n);
  double ss = 0;
  for (std::size_t i = 0; i < n; ++i) ss += (static_cast<double>(x[i]) - mean) * (static_cast<double>(x[i]) - mean);
  return {mean, ss};
}
}  // namespace detail

namespace detail {
template <class T>
Expected<MeanStd> mean_std(Span<T> x, int ddof, const char* test) noexcept {
  const std::size_t n = x.size();
  if (n == 0) return Status(Errc::invalid_argument, test, ": the sample is empty");
  if (ddof < 0) return Status(Errc::invalid_argument, test, ": ddof must be >= 0, got ", ddof);
  VDT_TRY(check_sample(x, 1, test));
  if (n <= static_cast<std::size_t>(ddof)) {
    return Status(Errc::invalid_argument, test, ": ddof ", ddof, " needs more than ", ddof, " observations, got ", n);
  }
  const auto [mean, ss] = mean_ss(x);
  const double sd = std::sqrt(ss / (static_cast<double>(n) - ddof));
  if (!(sd > 0)) return Status(Errc::invalid_argument, test, ": the sample has zero spread");
  if (!std::isfinite(sd) || !std::isfinite(mean)) {
    return Status(Errc::not_finite, test, ": the sample's mean or standard deviation overflows");
  }
  return MeanStd{mean, sd};
}
}  // namespace detail

template <class T>
Expected<MeanStd> mean_std(Span<T> x, int ddof) noexcept {
  return detail::mean_std(x, ddof, "mean_std");
}

// The paper's check: KS against N(mean, std^2) fitted to the same sample, plain Kolmogorov-
// Smirnov p-value (kstwo for 'exact'). Kept for reproducing Table I; it hardly ever rejects.
template <class T>
Expected<KsResult> ks_normal_fitted(Span<T> x, int ddof, KsMethod method = KsMethod::automatic,
                                    Span<double> scratch = {}) noexcept {
  VDT_ASSIGN_OR_RETURN(const MeanStd ms, detail::mean_std(x, ddof, "ks_normal_fitted"));
  return ks_1samp(x, [ms](double v) { return ndtr((v - ms.mean) / ms.std); }, Alternative::two_sided, method,
                  scratch);
}

}  // namespace vdt::stats
