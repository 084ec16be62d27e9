// vdt/stats/kolmogorov.hpp - the Kolmogorov-Smirnov distributions, under scipy's names.
//
//   kolmogorov(x)   = scipy.special.kolmogorov  = kstwobign.sf   P(sqrt(n) D_n > x), n -> inf
//   kolmogc(x)      = kstwobign.cdf
//   kolmogi(p)      = scipy.special.kolmogi      inverse of kolmogorov
//   smirnov(n, d)   = scipy.special.smirnov      = ksone.sf       P(D_n^+ >= d), exact
//   smirnovi(n, p)  = scipy.special.smirnovi     inverse in d
//   kstwo_cdf/sf(n, d)                           = scipy.stats.kstwo, P(D_n <= d) and P(D_n > d)
//
// kstwo follows Simard & L'Ecuyer (2011) with the dispatch scipy uses (scipy/stats/_ksstats.py):
// Ruben-Gambino closed forms at both edges, 2 * smirnov where it is exact (d >= 1/2) or the
// Miller approximation, the Durbin matrix (Marsaglia-Tsang-Wang, with binary powering and 2^128
// exponent rescaling, never MTW's quick tail shortcut), Pomeranz's recursion, and Pelz-Good
// above n = 140. Domain errors give NaN, as scipy does.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>
#include <type_traits>
#include <utility>

#include <Eigen/Core>

namespace vdt::stats {

namespace detail {
inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kSqrt2Pi = 2.50662827463100050242;
inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
inline constexpr double kMinLog = -745.13321910194110842;  // log of the smallest denormal

// sf and cdf of the Kolmogorov limit, each computed where it has full relative precision.
struct KolmogorovProbs {
  double sf, cdf;
};
inline KolmogorovProbs kolmogorov_probs(double x) noexcept {
  if (std::isnan(x)) return {x, x};
  if (x <= 0) return {1.0, 0.0};
  if (x <= 0.82) {
    // cdf = sqrt(2 pi)/x * sum_k u^((2k-1)^2), u = exp(-pi^2/(8x^2)): 4 terms u, u^9, u^25, u^49.
    const double w = kSqrt2Pi / x;
    const double logu8 = -kPi * kPi / (x * x);
    const double u = std::exp(logu8 / 8);
    double cdf;
    if (u == 0) {
      cdf = std::exp(logu8 / 8 + std::log(w));
    } else {
      const double u8 = std::exp(logu8);
      const double p = 1 + u8 * (1 + u8 * u8 * (1 + u8 * u8 * u8));
      cdf = w * u * p;
    }
    return {1.0 - cdf, cdf};
  }
  // sf = 2 sum_k (-1)^(k-1) v^(k^2), v = exp(-2x^2): 4 terms v, v^4, v^9, v^16.
  const double v = std::exp(-2 * x * x);
  const double v3 = v * v * v;
  const double p = 1 - v3 * (1 - v3 * v * v * (1 - v3 * v3 * v));
  const double sf = 2 * v * p;
  return {sf, 1.0 - sf};
}

// Solves f(x) = target for a monotone f on [lo, hi] by bisection to the last bit (these
// inverses are not on a hot path; bisection cannot fail to converge).
template <class F>
double bisect(F&& f, double target, double lo, double hi, bool decreasing) noexcept {
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    if (mid <= lo || mid >= hi) break;
    const bool above = decreasing ? f(mid) < target : f(mid) > target;
    (above ? hi : lo) = mid;
  }
  return 0.5 * (lo + hi);
}

// log(n!/n^n) by Stirling's series (Bernoulli terms up to B_16), for n > 140.
inline double log_nfactorial_over_n_pow_n(double n) noexcept {
  const double rn = 1.0 / n, r2 = rn * rn;
  // B_2k / (2k (2k-1)) for k = 1..8: 1/12, -1/360, 1/1260, -1/1680, 1/1188, -691/360360,
  // 1/156, -3617/122400; Horner in 1/n^2.
  const double series =
      rn * (1.0 / 12 +
            r2 * (-1.0 / 360 +
                  r2 * (1.0 / 1260 +
                        r2 * (-1.0 / 1680 +
                              r2 * (1.0 / 1188 +
                                    r2 * (-691.0 / 360360 + r2 * (1.0 / 156 + r2 * (-3617.0 / 122400))))))));
  return 0.5 * std::log(n) - n + 0.5 * std::log(2 * kPi) + series;
}

}  // namespace detail

inline double kolmogorov(double x) noexcept { return detail::kolmogorov_probs(x).sf; }
inline double kolmogc(double x) noexcept { return detail::kolmogorov_probs(x).cdf; }

// The x with kolmogorov(x) = p, for p in [0, 1] (kolmogi(1) = 0, kolmogi(0) = inf).
inline double kolmogi(double p) noexcept {
  if (!(p >= 0 && p <= 1)) return detail::kNaN;
  if (p == 1) return 0.0;
  if (p == 0) return std::numeric_limits<double>::infinity();
  // Bisect on whichever of sf or cdf is the precise one.
  if (p < 0.5) return detail::bisect(kolmogorov, p, 0.0, 40.0, true);
  return detail::bisect(kolmogc, 1.0 - p, 0.0, 40.0, false);
}

// P(D_n^+ >= d), the one-sided statistic's survival function: the Birnbaum-Tingey sum
//   d * sum_{j=0}^{floor(n(1-d))} C(n, j) (1 - d - j/n)^(n-j) (d + j/n)^(j-1)
// in log space (every term is positive, so nothing cancels), with scipy's closed forms at the
// edges and its asymptotic form above n = 10^6.
inline double smirnov(long n, double d) noexcept {
  if (n <= 0 || !(d >= 0 && d <= 1)) return detail::kNaN;
  const double nd = static_cast<double>(n);
  if (d == 0) return 1.0;
  if (d == 1) return 0.0;
  if (n == 1) return 1.0 - d;
  if (nd * d <= 1) return 1.0 - d * std::pow(1 + d, nd - 1);
  if (d >= 1.0 - 1.0 / nd) return std::pow(1 - d, nd);
  if (-2 * nd * d * d < detail::kMinLog) return 0.0;
  if (n > 1000000) return std::exp(-(6 * nd * d + 1) * (6 * nd * d + 1) / (18 * nd));
  const long jmax = static_cast<long>(std::floor(nd * (1 - d)));
  const double lgn1 = std::lgamma(nd + 1);
  double maxlog = -std::numeric_limits<double>::infinity();
  // Two passes: the largest log term, then the shifted sum (log-sum-exp).
  auto log_term = [&](long j) {
    const double jd = static_cast<double>(j);
    const double a = (nd * (1 - d) - jd) / nd;  // 1 - d - j/n
    const double b = d + jd / nd;
    return lgn1 - std::lgamma(jd + 1) - std::lgamma(nd - jd + 1) + (nd - jd) * std::log(a) +
           (jd - 1) * std::log(b);
  };
  for (long j = 0; j <= jmax; ++j) {
    const double l = log_term(j);
    if (l > maxlog) maxlog = l;
  }
  double sum = 0;
  for (long j = 0; j <= jmax; ++j) sum += std::exp(log_term(j) - maxlog);
  const double p = d * std::exp(maxlog) * sum;
  return p < 0 ? 0.0 : (p > 1 ? 1.0 : p);
}

// The d with smirnov(n, d) = p.
inline double smirnovi(long n, double p) noexcept {
  if (n <= 0 || !(p >= 0 && p <= 1)) return detail::kNaN;
  if (p == 1) return 0.0;
  if (p == 0) return 1.0;
  return detail::bisect([n](double d) { return smirnov(n, d); }, p, 0.0, 1.0, true);
}

namespace detail {

// Durbin's matrix formula for P(D_n <= d) (Marsaglia-Tsang-Wang), k = ceil(n d), h = k - n d,
// m = 2k - 1: P = n!/n^n (H^n)[k-1][k-1], with H^n by binary powering and 2^128 rescaling.
// Up to m = 32 the matrices live on the stack; beyond (only for n > 140) they are heap Eigen
// matrices.
template <class Matrix>
double kolmogn_dmtw_impl(long n, double d, Matrix& H, Matrix& P, Matrix& T) noexcept {
  const double nd = static_cast<double>(n) * d;
  const long k = static_cast<long>(std::ceil(nd));
  const double h = static_cast<double>(k) - nd;
  const Eigen::Index m = 2 * k - 1;
  H.setZero(m, m);
  // H[i][j] = 1/(i-j+1)! for i-j+1 >= 0; the first column and last row carry the h terms.
  double fact = 1.0;
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 256, 1> w(m), v(m);
  for (Eigen::Index j = 1; j <= m; ++j) {
    w(j - 1) = fact;
    fact /= static_cast<double>(j);
    v(j - 1) = (1.0 - std::pow(h, static_cast<double>(j))) * fact;
  }
  const double tt = std::pow(std::fmax(2 * h - 1, 0.0), static_cast<double>(m)) - 2 * std::pow(h, static_cast<double>(m));
  v(m - 1) = (1.0 + tt) * fact;
  for (Eigen::Index i = 1; i < m; ++i) {
    for (Eigen::Index r = i - 1; r < m; ++r) H(r, i) = w(r - (i - 1));
  }
  for (Eigen::Index r = 0; r < m; ++r) H(r, 0) = v(r);
  for (Eigen::Index c = 0; c < m; ++c) H(m - 1, c) = v(m - 1 - c);

  P.setIdentity(m, m);
  long nn = n;
  int expnt = 0, hexpnt = 0;
  constexpr double kE128 = 3.4028236692093846346e38;  // 2^128
  while (nn > 0) {
    if (nn % 2 != 0) {
      T.noalias() = P * H;
      P = T;
      expnt += hexpnt;
    }
    T.noalias() = H * H;
    H = T;
    hexpnt *= 2;
    if (std::fabs(H(k - 1, k - 1)) > kE128) {
      H /= kE128;
      hexpnt += 128;
    }
    nn /= 2;
  }
  double p = P(k - 1, k - 1);
  for (long i = 1; i <= n; ++i) {
    p = static_cast<double>(i) * p / static_cast<double>(n);
    if (std::fabs(p) < 1.0 / kE128) {
      p *= kE128;
      expnt -= 128;
    }
  }
  return expnt != 0 ? std::ldexp(p, expnt) : p;
}

template <int M>
double kolmogn_dmtw_fixed(long n, double d) noexcept {
  Eigen::Matrix<double, M, M> H, P, T;
  return kolmogn_dmtw_impl(n, d, H, P, T);
}

template <class Real>  // a template only to defer the Eigen products (see kstwo_cdf)
double kolmogn_dmtw(long n, double d) noexcept {
  if (d >= 1.0) return 1.0;
  const double nd = static_cast<double>(n) * d;
  if (nd <= 0.5) return 0.0;
  const long m = 2 * static_cast<long>(std::ceil(nd)) - 1;
  if (m > 255) return kNaN;  // beyond what kstwo's dispatch ever asks for (m <= 117)
  // Small fixed sizes (short paths: n = 6 gives m <= 11) get unrolled fixed-size products.
  switch (m) {
    case 1: return kolmogn_dmtw_fixed<1>(n, d);
    case 3: return kolmogn_dmtw_fixed<3>(n, d);
    case 5: return kolmogn_dmtw_fixed<5>(n, d);
    case 7: return kolmogn_dmtw_fixed<7>(n, d);
    case 9: return kolmogn_dmtw_fixed<9>(n, d);
    case 11: return kolmogn_dmtw_fixed<11>(n, d);
    default: break;
  }
  if (m <= 32) {
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 32, 32> H, P, T;
    return kolmogn_dmtw_impl(n, d, H, P, T);
  }
  Eigen::MatrixXd H, P, T;
  return kolmogn_dmtw_impl(n, d, H, P, T);
}

// Pomeranz's recursion for P(D_n <= x) (used for n <= 140 and n x^2 <= 4, so n x <= 24).
inline void pomeranz_window(long i, long n, long ll, long ceilf, long roundf, long& j1, long& j2) noexcept {
  long a, b;
  if (i == 0) {
    a = -ll - ceilf - 1;
    b = ll + ceilf - 1;
  } else {
    const long half = (i + 1) / 2;
    if ((i + 1) % 2 == 0) {  // i odd
      if (half == n + 1) {
        a = n - ll - ceilf - 1;
        b = n + ll + ceilf - 1;
      } else {
        a = half - 1 - ll - roundf - 1;
        b = half + ll - 1 + ceilf - 1;
      }
    } else {
      a = half - 1 - ll - 1;
      b = half + ll + roundf - 1;
    }
  }
  j1 = a + 2 > 0 ? a + 2 : 0;
  j2 = b < n ? b : n;
}

inline double kolmogn_pomeranz(long n, double x) noexcept {
  const double t = static_cast<double>(n) * x;
  const long ll = static_cast<long>(std::floor(t));
  const double f = t - static_cast<double>(ll);
  const double g = std::fmin(f, 1.0 - f);
  const long ceilf = f > 0 ? 1 : 0, roundf = f > 0.5 ? 1 : 0;
  const long npwrs = 2 * (ll + 1);
  constexpr long kMax = 64;
  if (npwrs > kMax) return kNaN;  // outside the band kstwo sends here
  double gp[kMax], g2p[kMax], g12p[kMax];  // (g/n)^m/m!, (2g/n)^m/m!, ((1-2g)/n)^m/m!
  gp[0] = g2p[0] = g12p[0] = 1.0;
  const double nn = static_cast<double>(n);
  for (long m = 1; m < npwrs; ++m) {
    const double md = static_cast<double>(m);
    gp[m] = gp[m - 1] * (g / nn) / md;
    g2p[m] = g2p[m - 1] * (2 * g / nn) / md;
    g12p[m] = g12p[m - 1] * ((1 - 2 * g) / nn) / md;
  }
  double va[kMax] = {}, vb[kMax] = {};
  double* v0 = va;
  double* v1 = vb;
  v1[0] = 1.0;
  long v0s = 0, v1s = 0;
  long j1 = 0, j2 = 0;
  pomeranz_window(0, n, ll, ceilf, roundf, j1, j2);
  int expnt = 0;
  constexpr double kE128 = 3.4028236692093846346e38;
  for (long i = 1; i <= 2 * n + 1; ++i) {
    const long k1 = j1;
    double* tmp = v0;
    v0 = v1;
    v1 = tmp;
    std::swap(v0s, v1s);
    for (long q = 0; q < npwrs; ++q) v1[q] = 0.0;
    pomeranz_window(i, n, ll, ceilf, roundf, j1, j2);
    const double* pw = (i == 1 || i == 2 * n + 1) ? gp : (i % 2 != 0 ? g2p : g12p);
    const long len = j2 - k1 + 1;
    if (len > 0) {
      // The convolution of v0[k1 - v0s ..] with pw[0 .. len), entries j1 - k1 .. j2 - k1.
      const long start = j1 - k1, count = j2 - j1 + 1;
      double vmax = 0;
      for (long c = 0; c < count; ++c) {
        const long idx = start + c;
        double s = 0;
        for (long a = 0; a <= idx && a < len; ++a) {
          if (idx - a < len) s += v0[k1 - v0s + a] * pw[idx - a];
        }
        v1[c] = s;
        vmax = std::fmax(vmax, s);
      }
      if (vmax > 0 && vmax < 1.0 / kE128) {
        for (long c = 0; c < count; ++c) v1[c] *= kE128;
        expnt -= 128;
      }
      v1s = v0s + j1 - k1;
    }
  }
  double ans = v1[n - v1s];
  for (long m = 1; m <= n; ++m) {
    if (std::fabs(ans) > kE128) {
      ans /= kE128;
      expnt += 128;
    }
    ans *= static_cast<double>(m);
  }
  return expnt != 0 ? std::ldexp(ans, expnt) : ans;
}

// Pelz-Good: Li-Chien/Korolyuk's K0 + K1/sqrt(n) + K2/n + K3/n^1.5, theta-transformed for small
// z = x sqrt(n).
inline double kolmogn_pelz_good(long n, double x, bool cdf) noexcept {
  if (x <= 0) return cdf ? 0.0 : 1.0;
  if (x >= 1) return cdf ? 1.0 : 0.0;
  const double nd = static_cast<double>(n);
  const double z = std::sqrt(nd) * x;
  const double z2 = z * z, z3 = z2 * z, z4 = z2 * z2, z6 = z4 * z2;
  const double pi2 = kPi * kPi, pi4 = pi2 * pi2, pi6 = pi4 * pi2;
  const double qlog = -pi2 / 8 / z2;
  if (qlog < -708) return cdf ? 0.0 : 1.0;
  double q = std::exp(qlog);
  const double k1a = -z2, k1b = pi2 / 4;
  const double k2a = 6 * z6 + 2 * z4, k2b = (2 * z4 - 5 * z2) * pi2 / 4, k2c = pi4 * (1 - 2 * z2) / 16;
  const double k3d = pi6 * (5 - 30 * z2) / 64, k3c = pi4 * (-60 * z2 + 212 * z4) / 16;
  const double k3b = pi2 * (135 * z4 - 96 * z6) / 4, k3a = -30 * z6 - 90 * z4 * z4;
  double K[4] = {0, 0, 0, 0};
  const long maxk = static_cast<long>(std::ceil(16 * z / kPi));
  for (long k = maxk; k > 0; --k) {
    const double m = static_cast<double>(2 * k - 1);
    const double m2 = m * m, m4 = m2 * m2, m6 = m4 * m2;
    const double qp = std::pow(q, static_cast<double>(8 * k));
    const double c[4] = {1.0, k1a + k1b * m2, k2a + k2b * m2 + k2c * m4,
                         k3a + k3b * m2 + k3c * m4 + k3d * m6};
    for (int i = 0; i < 4; ++i) K[i] = K[i] * qp + c[i];
  }
  const double div[4] = {z, 6 * z4, 72 * z4 * z3, 6480 * z4 * z6};
  for (int i = 0; i < 4; ++i) K[i] = K[i] * q * kSqrt2Pi / div[i];
  // The second sum, over all integers k, for K2 and K3.
  q = std::exp(-pi2 / 2 / z2);
  double k2extra = 0, k3extra = 0;
  const double sqrt3z = 1.7320508075688772935 * z;
  for (long k = maxk; k > 0; --k) {
    const double kd = static_cast<double>(k);
    const double k2 = kd * kd;
    const double qp = std::pow(q, k2);
    const double kspi = kPi * kd;
    k2extra += k2 * qp;
    k3extra += (sqrt3z + kspi) * (sqrt3z - kspi) * k2 * qp;
  }
  K[2] += k2extra * pi2 * kSqrt2Pi / (-36 * z3);
  K[3] += k3extra * pi2 * kSqrt2Pi / (216 * z6);
  const double sn = std::sqrt(nd);
  K[1] /= sn;
  K[2] /= nd;
  K[3] /= nd * sn;
  if (!cdf) {  // the sf summed term by term, as scipy sums it, rather than 1 - cdf
    for (double& k : K) k = -k;
    K[0] += 1;
  }
  return ((K[0] + K[1]) + K[2]) + K[3];
}

// P(D_n <= x) (cdf = true) or P(D_n > x), by scipy's _kolmogn dispatch.
template <class Real>
double kolmogn(long n, Real x_arg, bool cdf) noexcept {
  const double x = static_cast<double>(x_arg);
  if (n <= 0 || std::isnan(x)) return kNaN;
  auto pick = [cdf](double c, double s) {
    const double p = cdf ? c : s;
    return p < 0 ? 0.0 : (p > 1 ? 1.0 : p);
  };
  if (x >= 1.0) return pick(1.0, 0.0);
  if (x <= 0.0) return pick(0.0, 1.0);
  const double nd = static_cast<double>(n);
  const double t = nd * x;
  if (t <= 1.0) {  // Ruben-Gambino: 1/(2n) <= x <= 1/n
    if (t <= 0.5) return pick(0.0, 1.0);
    double prob;
    if (n <= 140) {
      prob = 1.0;
      for (long i = 1; i <= n; ++i) prob *= static_cast<double>(i) * (1.0 / nd) * (2 * t - 1);
    } else {
      prob = std::exp(log_nfactorial_over_n_pow_n(nd) + nd * std::log(2 * t - 1));
    }
    return pick(prob, 1.0 - prob);
  }
  if (t >= nd - 1) {  // Ruben-Gambino at the top
    const double prob = 2 * std::pow(1.0 - x, nd);
    return pick(1 - prob, prob);
  }
  if (x >= 0.5) {  // exact: D+ >= x and D- >= x cannot both hold
    const double prob = 2 * smirnov(n, x);
    return pick(1.0 - prob, prob);
  }
  const double nx2 = t * x;
  if (n <= 140) {
    if (nx2 <= 0.754693) {
      const double prob = kolmogn_dmtw<Real>(n, x);
      return pick(prob, 1.0 - prob);
    }
    if (nx2 <= 4) {
      const double prob = kolmogn_pomeranz(n, x);
      return pick(prob, 1.0 - prob);
    }
    const double prob = 2 * smirnov(n, x);  // Miller
    return pick(1.0 - prob, prob);
  }
  if (!cdf) {
    if (nx2 >= 370.0) return 0.0;
    if (nx2 >= 2.2) {
      const double prob = 2 * smirnov(n, x);
      return prob < 0 ? 0.0 : (prob > 1 ? 1.0 : prob);
    }
  }
  if (nx2 >= 18.0) return pick(1.0, 0.0);
  if (n <= 100000 && nd * std::pow(x, 1.5) <= 1.4) {
    const double c = kolmogn_dmtw<Real>(n, x);
    return pick(c, 1.0 - c);
  }
  const double pg = kolmogn_pelz_good(n, x, cdf);
  return pg < 0 ? 0.0 : (pg > 1 ? 1.0 : pg);
}

}  // namespace detail

// kstwo_cdf / kstwo_sf are templates (any arithmetic d, computed in double) only so that Durbin's
// Eigen matrix powers are compiled in the translation units that call them: as plain inline
// functions they cost about 3 s of compile time in every file that includes vdt/stats.
template <class Real = double>
double kstwo_cdf(long n, Real d) noexcept {
  static_assert(std::is_arithmetic_v<Real>, "kstwo_cdf: d must be a number");
  return detail::kolmogn(n, d, true);
}
template <class Real = double>
double kstwo_sf(long n, Real d) noexcept {
  static_assert(std::is_arithmetic_v<Real>, "kstwo_sf: d must be a number");
  return detail::kolmogn(n, d, false);
}

}  // namespace vdt::stats
