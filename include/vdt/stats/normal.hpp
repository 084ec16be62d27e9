// vdt/stats/normal.hpp - the standard normal distribution at full double precision.
//
// Names and semantics follow scipy.special: ndtr(x) = P(Z <= x), ndtri(p) its inverse. Domain
// errors give NaN as scipy does; the tests in vdt/stats/ks.hpp turn bad input into a Status.
#pragma once

#include <cmath>
#include <limits>

namespace vdt::stats {

// P(Z <= x). erf near the centre and erfc in the tails, as cephes' ndtr, so both tails keep
// full relative precision.
inline double ndtr(double x) noexcept {
  if (std::isnan(x)) return x;
  constexpr double kSqrtHalf = 0.70710678118654752440;
  const double t = x * kSqrtHalf;
  const double z = std::fabs(t);
  if (z < kSqrtHalf) return 0.5 + 0.5 * std::erf(t);
  const double y = 0.5 * std::erfc(z);
  return t > 0 ? 1.0 - y : y;
}

// P(Z > x) = ndtr(-x), exact by symmetry.
inline double ndtr_sf(double x) noexcept { return ndtr(-x); }

// The normal density.
inline double normal_pdf(double x) noexcept {
  constexpr double kInvSqrt2Pi = 0.39894228040143267794;
  return kInvSqrt2Pi * std::exp(-0.5 * x * x);
}

namespace detail {
// Acklam's rational approximation of the lower half (relative error below 1.2e-9), the start of
// the Newton-Halley refinement in ndtri.
inline double acklam_lower(double p) noexcept {
  constexpr double a[] = {-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
                          1.383577518672690e+02,  -3.066479806614716e+01, 2.506628277459239e+00};
  constexpr double b[] = {-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
                          6.680131188771972e+01,  -1.328068155288572e+01};
  constexpr double c[] = {-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
                          -2.549732539343734e+00, 4.374664141464968e+00,  2.938163982698783e+00};
  constexpr double d[] = {7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
                          3.754408661907416e+00};
  if (p < 0.02425) {
    const double q = std::sqrt(-2 * std::log(p));
    return (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) /
           ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1);
  }
  const double q = p - 0.5, r = q * q;
  return (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q /
         (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1);
}
}  // namespace detail

// The p-quantile of the standard normal (scipy.special.ndtri): -inf at 0, +inf at 1, NaN
// outside [0, 1]. Above 1/2 it returns -ndtri(1 - p), where 1 - p is exact, so the upper tail
// is as precise as the lower. Two Halley steps on ndtr take Acklam's start to full precision.
inline double ndtri(double p) noexcept {
  if (!(p >= 0.0 && p <= 1.0)) return std::numeric_limits<double>::quiet_NaN();
  if (p == 0.0) return -std::numeric_limits<double>::infinity();
  if (p == 1.0) return std::numeric_limits<double>::infinity();
  if (p > 0.5) return -ndtri(1.0 - p);
  if (p == 0.5) return 0.0;
  double x = detail::acklam_lower(p);
  for (int it = 0; it < 2; ++it) {
    // e / phi(x), written so that phi never underflows for the p >= 1e-300 that matter.
    const double e = ndtr(x) - p;
    const double u = e * 2.50662827463100050242 * std::exp(0.5 * x * x);
    if (!std::isfinite(u)) break;
    x = x - u / (1.0 + 0.5 * x * u);
  }
  return x;
}

}  // namespace vdt::stats
