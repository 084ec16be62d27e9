// vdt/stats/ks_2samp.hpp - the two-sample Kolmogorov-Smirnov test with scipy's semantics
// (scipy.stats.ks_2samp, scipy 1.10).
//
// D is computed as scipy does: both samples sorted, the ECDF difference F1 - F2 evaluated at
// every observation of sample 1 then sample 2 (in that order, so ties resolve to the same
// location), D+ = max, D- = max(0, -min). method 'automatic' is 'exact' when max(n1, n2) <= 10000.
// exact (on the lattice, D rounded to h / lcm(n1, n2)):
//   two-sided, n1 == n2: the reflection sum for paths outside the square band;
//   two-sided, n1 != n2: the "inside method" recursion for 1 - p (Viehmann 2021);
//   one-sided, n1 == n2: prod_{j<h} (n - j) / (n + j + 1);
//   one-sided, n1 != n2: Hodges' count of paths going low, over binom(n1 + n2, n1).
// An exact computation that overflows falls back to 'asymp', as scipy does:
//   two-sided kstwo_sf(round(en), D), one-sided exp(-2z^2 - 2z(m + 2n)/sqrt(mn(m + n))/3),
//   en = mn/(m + n), z = sqrt(en) D, m >= n.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <numeric>
#include <type_traits>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/stats/ks.hpp"

namespace vdt::stats {

struct Ks2Result {
  double statistic = 0;
  double pvalue = 1;
  double statistic_location = 0;
  int statistic_sign = 1;
  bool exact = false;  // false when the asymptotic distribution gave the p-value
};

// Doubles of scratch ks_2samp needs for these sample sizes (without scratch, samples whose
// need fits 512 doubles use the stack).
constexpr std::size_t ks_2samp_scratch_size(std::size_t n1, std::size_t n2) noexcept {
  return n1 + n2 + std::min(n1, n2) + 2;
}

namespace detail {

// binom(n, k) as a double, by the multiplicative formula (exact while it fits 53 bits).
inline double binom(double n, double k) noexcept {
  if (k < 0 || k > n) return 0.0;
  k = std::min(k, n - k);
  double r = 1.0;
  for (double i = 1; i <= k; ++i) r = r * (n - k + i) / i;
  return r;
}

inline double ks2_prob_outside_square(long n, long h) noexcept {
  double p = 0.0;
  for (long k = n / h; k >= 0; --k) {
    double p1 = 1.0;
    for (long j = 0; j < h; ++j) {
      p1 = static_cast<double>(n - k * h - j) * p1 / static_cast<double>(n + k * h + j + 1);
    }
    p = p1 * (1.0 - p);
  }
  return 2 * p;
}

// 1 - P(path stays strictly inside |x/m - y/n| < h/lcm), one column at a time; a holds n + 1.
inline double ks2_outer_prob_inside(long m, long n, long g, long h, double* a) noexcept {
  if (m < n) std::swap(m, n);
  const long mg = m / g, ng = n / g;
  long minj = 0;
  long maxj = std::min(static_cast<long>(std::ceil(static_cast<double>(h) / static_cast<double>(mg))), n + 1);
  long curlen = maxj - minj;
  const long len = std::min(2 * maxj + 2, n + 1);
  for (long i = 0; i < len; ++i) a[i] = 1.0;
  for (long i = minj; i < maxj; ++i) a[i] = 0.0;
  for (long i = 1; i <= m; ++i) {
    const long lastminj = minj, lastlen = curlen;
    minj = std::max(static_cast<long>(std::floor(static_cast<double>(ng * i - h) / static_cast<double>(mg))) + 1, 0L);
    minj = std::min(minj, n);
    maxj = std::min(static_cast<long>(std::ceil(static_cast<double>(ng * i + h) / static_cast<double>(mg))), n + 1);
    if (maxj <= minj) return 1.0;
    double val = minj == 0 ? 0.0 : 1.0;
    for (long jj = 0; jj < maxj - minj; ++jj) {
      const long j = jj + minj;
      val = (a[jj + minj - lastminj] * static_cast<double>(i) + val * static_cast<double>(j)) /
            static_cast<double>(i + j);
      a[jj] = val;
    }
    curlen = maxj - minj;
    if (lastlen > curlen) {
      for (long q = maxj - minj; q < maxj - minj + (lastlen - curlen); ++q) a[q] = 1.0;
    }
  }
  return a[maxj - minj - 1];
}

// Hodges: the number of lattice paths from (0,0) to (m,n) that go below m y <= n x - h g.
// b holds n + 1 doubles.
inline double ks2_count_paths_outside(long m, long n, long g, long h, double* b) noexcept {
  if (m < n) std::swap(m, n);
  const long mg = m / g, ng = n / g;
  const long lxj = n + (mg - h) / mg;
  if (lxj <= 0) return binom(static_cast<double>(m + n), static_cast<double>(n));
  auto xj = [&](long j) { return (h + mg * j + ng - 1) / ng; };
  b[0] = 1;
  for (long j = 1; j < lxj; ++j) {
    double bj = binom(static_cast<double>(xj(j) + j), static_cast<double>(j));
    for (long i = 0; i < j; ++i) {
      bj -= binom(static_cast<double>(xj(j) - xj(i) + j - i), static_cast<double>(j - i)) * b[i];
    }
    b[j] = bj;
  }
  double paths = 0;
  for (long j = 0; j < lxj; ++j) {
    paths += b[j] * binom(static_cast<double>((m - xj(j)) + (n - j)), static_cast<double>(n - j));
  }
  return paths;
}

}  // namespace detail

// Two-sample KS test of the sample x against the sample y. scratch: ks_2samp_scratch_size(n1, n2)
// doubles, or empty for small samples (see ks_2samp_scratch_size).
template <class T, class U>
Expected<Ks2Result> ks_2samp(Span<T> x, Span<U> y, Alternative alt = Alternative::two_sided,
                             KsMethod method = KsMethod::automatic, Span<double> scratch = {}) noexcept {
  static_assert(std::is_same_v<std::remove_const_t<T>, std::remove_const_t<U>>, "both samples have one type");
  VDT_TRY(detail::check_sample(x, 1, "ks_2samp (first sample)"));
  VDT_TRY(detail::check_sample(y, 1, "ks_2samp (second sample)"));
  const std::size_t n1 = x.size(), n2 = y.size();
  if (method == KsMethod::approx) {
    return Status(Errc::invalid_argument, "ks_2samp: method approx does not exist for two samples (auto, exact, asymp)");
  }
  constexpr std::size_t kStack = 512;
  double local[kStack];
  const std::size_t need = ks_2samp_scratch_size(n1, n2);
  if (scratch.empty() ? need > kStack : scratch.size() < need) {
    return Status(Errc::capacity_exceeded, "ks_2samp: samples of ", n1, " and ", n2, " need a scratch buffer of ",
                  need, " doubles", scratch.empty() ? "" : ", it holds fewer");
  }
  double* s1 = !scratch.empty() ? scratch.data() : local;
  double* s2 = s1 + n1;
  double* work = s2 + n2;
  for (std::size_t i = 0; i < n1; ++i) s1[i] = static_cast<double>(x[i]);
  for (std::size_t i = 0; i < n2; ++i) s2[i] = static_cast<double>(y[i]);
  std::sort(s1, s1 + n1);
  std::sort(s2, s2 + n2);
  const double d1 = static_cast<double>(n1), d2 = static_cast<double>(n2);
  double maxs = -2, mins = 2, loc_max = 0, loc_min = 0;
  for (std::size_t i = 0; i < n1 + n2; ++i) {
    const double v = i < n1 ? s1[i] : s2[i - n1];
    const double c1 = static_cast<double>(std::upper_bound(s1, s1 + n1, v) - s1) / d1;
    const double c2 = static_cast<double>(std::upper_bound(s2, s2 + n2, v) - s2) / d2;
    const double diff = c1 - c2;
    if (diff > maxs) maxs = diff, loc_max = v;  // the first extreme, as numpy's argmax/argmin
    if (diff < mins) mins = diff, loc_min = v;
  }
  const double min_s = std::clamp(-mins, 0.0, 1.0);
  Ks2Result r;
  if (alt == Alternative::less || (alt == Alternative::two_sided && min_s > maxs)) {
    r.statistic = min_s, r.statistic_location = loc_min, r.statistic_sign = -1;
  } else {
    r.statistic = maxs, r.statistic_location = loc_max, r.statistic_sign = 1;
  }
  const long a = static_cast<long>(n1), b = static_cast<long>(n2);
  const long g = std::gcd(a, b);
  bool exact = method == KsMethod::exact || (method == KsMethod::automatic && std::max(n1, n2) <= 10000);
  if (exact && method == KsMethod::exact && static_cast<double>(a / g) >= 2147483647.0 / static_cast<double>(b / g)) {
    exact = false;
  }
  if (exact) {
    const long lcm = (a / g) * b;
    const long h = static_cast<long>(std::nearbyint(r.statistic * static_cast<double>(lcm)));
    r.statistic = static_cast<double>(h) / static_cast<double>(lcm);
    double p = 1.0;
    bool ok = true;
    if (h != 0) {
      if (alt == Alternative::two_sided) {
        p = a == b ? detail::ks2_prob_outside_square(a, h) : detail::ks2_outer_prob_inside(a, b, g, h, work);
      } else if (a == b) {
        p = 1.0;
        for (long j = 0; j < h; ++j) p *= static_cast<double>(a - j) / (static_cast<double>(a + j) + 1.0);
      } else {
        const double paths = detail::ks2_count_paths_outside(a, b, g, h, work);
        const double all = detail::binom(static_cast<double>(a + b), static_cast<double>(a));
        ok = std::isfinite(paths) && std::isfinite(all) && paths <= all;
        if (ok) p = paths / all;
      }
      ok = ok && p >= 0 && p <= 1;
    }
    if (ok) {
      r.pvalue = p;
      r.exact = true;
      return r;
    }
  }
  const double m = std::max(d1, d2), n = std::min(d1, d2);
  const double en = m * n / (m + n);
  if (alt == Alternative::two_sided) {
    r.pvalue = kstwo_sf(static_cast<long>(std::nearbyint(en)), r.statistic);
  } else {
    const double z = std::sqrt(en) * r.statistic;
    r.pvalue = std::exp(-2 * z * z - 2 * z * (m + 2 * n) / std::sqrt(m * n * (m + n)) / 3.0);
  }
  r.pvalue = std::clamp(r.pvalue, 0.0, 1.0);
  return r;
}

}  // namespace vdt::stats
