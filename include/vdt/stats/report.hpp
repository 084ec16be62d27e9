// vdt/stats/report.hpp - the paper's Table I normality report over VLM path residuals, and the
// fit of the residual distribution sigma_VLM that the diffusion noise source samples from.
//
// For every path the residual r = VLM proposal - ground truth (n waypoints, x and y) is tested
// per coordinate with two tests side by side:
//   - the paper's: KS against N(mean, std^2) fitted to the same n values (ddof 0 by default, as
//     np.std and the paper's "same mean and standard deviation"), plain kstwo p-value;
//   - Lilliefors (statsmodels, ddof 1), the correct test when the parameters are estimated.
// A coordinate passes when normality_not_rejected(p, alpha); a path passes when x and y both
// pass. snapshot() records the counts so far as one Table I row (the paper's rows are growing
// prefixes of the data: 20,235 ... 111,384 paths).
//
// The residuals are also accumulated into the per-component mean and the full covariance of the
// stacked residual vector (x0, y0, x1, y1, ...) by vdt::RunningMoments (Welford's update, shared
// with the diffusion noise fit); that is sigma_VLM. Nothing
// here allocates. The decisions equal what ks_normal_fitted() and lilliefors() with the same
// settings decide (tested against scipy and statsmodels); the per-path cdf and p-value
// evaluations are replaced by precomputed bounds (see the constructor).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>

#include <Eigen/Core>

#include "vdt/core/running_moments.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/stats/ks.hpp"
#include "vdt/stats/lilliefors.hpp"

namespace vdt::stats {

struct ReportConfig {
  double alpha = 0.05;
  int paper_ddof = 0;      // the paper's fitted test: np.std's default
  int lilliefors_ddof = 1;  // statsmodels' choice
  KsMethod paper_method = KsMethod::automatic;
  LillieforsPvalue lilliefors_pvalue = LillieforsPvalue::table;
};

// Counts over the paths seen so far. "pass" means normality not rejected at alpha; a
// coordinate whose residuals are all equal cannot be tested and is counted as untestable (it
// neither passes nor fails, and its path does not pass).
struct TestCounts {
  std::size_t pass_x = 0, pass_y = 0, pass_both = 0;
};
struct ReportRow {
  std::size_t paths = 0;
  std::size_t untestable_x = 0, untestable_y = 0;
  TestCounts paper, lilliefors;
};

template <int Waypoints, std::size_t MaxRows = 16>
class ResidualReport {
  static_assert(Waypoints >= 4, "Lilliefors needs at least 4 waypoints per coordinate");

 public:
  static constexpr int kDim = 2 * Waypoints;
  using Vector = Eigen::Matrix<double, kDim, 1>;
  using Matrix = Eigen::Matrix<double, kDim, kDim>;

  // A bad config (alpha outside (0, 1) or NaN, a ddof outside [0, Waypoints)) cannot be reported
  // by a constructor: status() holds it and add_path() returns it, so no path is ever counted
  // under it.
  explicit ResidualReport(const ReportConfig& config = {}) noexcept : config_(config) {
    config_status_ = check_config(config);
    // Both p-values fall monotonically in D, so "p >= alpha" is "D <= the critical D", found
    // once here by bisection on the very p-value functions. And D <= Dc is a bound on each
    // sorted standardised value: i/n - Phi(z_i) <= Dc and Phi(z_i) - (i-1)/n <= Dc, i.e.
    // ndtri(i/n - Dc) <= z_i <= ndtri((i-1)/n + Dc). So a path needs no cdf evaluation at all;
    // within a guard band around a bound the p-value is computed the direct way.
    paper_ = bounds(critical_d([this](double d) { return paper_pvalue(d); }));
    lilliefors_ = bounds(critical_d([this](double d) { return lilliefors_pvalue(d); }));
  }

  // One path: vlm and gt hold 2 x Waypoints values each (float or double), Waypoints rows of
  // (x, y), row-major. The residual is formed in double.
  template <class T, class U>
  Status add_path(Span<T> vlm_path, Span<U> gt_path) noexcept {
    static_assert(std::is_same_v<std::remove_const_t<T>, std::remove_const_t<U>>, "both paths have one type");
    VDT_TRY(config_status_);
    const T* vlm = vlm_path.data();
    const U* gt = gt_path.data();
    const std::size_t vlm_count = vlm_path.size(), gt_count = gt_path.size();
    if (vlm_count != static_cast<std::size_t>(kDim) || gt_count != static_cast<std::size_t>(kDim)) {
      return Status(Errc::shape_mismatch, "residual report: path ", row_.paths, " has ", vlm_count,
                    " VLM and ", gt_count, " ground-truth values, expected ", kDim, " (", Waypoints,
                    " waypoints x 2)");
    }
    if (vlm == nullptr || gt == nullptr) {
      return Status(Errc::invalid_argument, "residual report: path ", row_.paths, ": a null ",
                    vlm == nullptr ? "VLM" : "ground-truth", " pointer");
    }
    Vector r;
    for (int i = 0; i < kDim; ++i) {
      const double v = static_cast<double>(vlm[i]), g = static_cast<double>(gt[i]);
      r(i) = v - g;
      if (!std::isfinite(r(i))) {  // name the input that is not finite, or the overflow
        const char* xy = i % 2 == 0 ? " x" : " y";
        if (!std::isfinite(v)) {
          return Status(Errc::not_finite, "residual report: path ", row_.paths, " waypoint ", i / 2, xy,
                        ": the VLM value is ", v);
        }
        if (!std::isfinite(g)) {
          return Status(Errc::not_finite, "residual report: path ", row_.paths, " waypoint ", i / 2, xy,
                        ": the ground-truth value is ", g);
        }
        return Status(Errc::not_finite, "residual report: path ", row_.paths, " waypoint ", i / 2, xy,
                      ": the residual ", v, " - ", g, " overflows");
      }
    }
    bool paper_ok[2] = {false, false}, lil_ok[2] = {false, false};
    for (int c = 0; c < 2; ++c) {
      double v[Waypoints];
      for (int w = 0; w < Waypoints; ++w) v[w] = r(2 * w + c);
      // The same mean and sum of squares as mean_std(), shared by both tests.
      const auto [mean, ss] = detail::mean_ss(Span<const double>(v, Waypoints));
      const double sd_paper = std::sqrt(ss / (Waypoints - config_.paper_ddof));
      const double sd_lil = std::sqrt(ss / (Waypoints - config_.lilliefors_ddof));
      if (!(sd_paper > 0) || !(sd_lil > 0)) {  // zero spread: not testable
        ++(c == 0 ? row_.untestable_x : row_.untestable_y);
        continue;
      }
      std::sort(v, v + Waypoints);
      paper_ok[c] = decide(v, mean, sd_paper, paper_, [this](double d) { return paper_pvalue(d); });
      lil_ok[c] = decide(v, mean, sd_lil, lilliefors_, [this](double d) { return lilliefors_pvalue(d); });
    }
    count(row_.paper, paper_ok);
    count(row_.lilliefors, lil_ok);
    ++row_.paths;
    VDT_TRY(moments_.add(Span<const double>(r.data(), static_cast<std::size_t>(kDim))));  // kDim values: cannot fail
    return Status{};
  }

  // Records the counts so far as a Table I row; false when MaxRows rows are taken.
  bool snapshot() noexcept {
    if (rows_used_ == MaxRows) return false;
    rows_[rows_used_++] = row_;
    return true;
  }

  const ReportRow& totals() const noexcept { return row_; }
  std::size_t rows() const noexcept { return rows_used_; }
  const ReportRow& row(std::size_t i) const noexcept { return rows_[i]; }

  // The config's check (see the constructor); add_path() returns it when it is an error.
  const Status& status() const noexcept { return config_status_; }

  // sigma_VLM: the mean of the stacked residual vector and its covariance (divided by paths - 1).
  // These two are zero below two paths; sigma_vlm() refuses that instead.
  Vector residual_mean() const noexcept { return Vector(moments_.mean().data()); }
  Matrix residual_covariance() const noexcept {
    return row_.paths > 1 ? Matrix(m2() / static_cast<double>(row_.paths - 1)) : Matrix(Matrix::Zero());
  }
  // sigma_VLM into mean and cov, or an error naming the number of paths when there are fewer than
  // two (an empty report has no residual distribution to fit).
  Status sigma_vlm(Vector& mean, Matrix& cov) const noexcept {
    VDT_TRY(config_status_);
    if (row_.paths < 2) {
      return Status(Errc::invalid_argument, "residual report: sigma_VLM needs at least 2 paths, got ", row_.paths);
    }
    mean = residual_mean();
    cov = m2() / static_cast<double>(row_.paths - 1);
    return {};
  }

  // The checks the constructor runs: alpha in (0, 1), each ddof in [0, Waypoints) (the standard
  // deviation divides by Waypoints - ddof).
  static Status check_config(const ReportConfig& c) noexcept {
    if (std::isnan(c.alpha) || !(c.alpha > 0 && c.alpha < 1)) {
      return Status(Errc::invalid_argument, "residual report: alpha must be in (0, 1), got ", c.alpha);
    }
    if (c.paper_ddof < 0 || c.paper_ddof >= Waypoints) {
      return Status(Errc::invalid_argument, "residual report: paper_ddof ", c.paper_ddof, " is outside [0, ",
                    Waypoints, ") for ", Waypoints, " waypoints");
    }
    if (c.lilliefors_ddof < 0 || c.lilliefors_ddof >= Waypoints) {
      return Status(Errc::invalid_argument, "residual report: lilliefors_ddof ", c.lilliefors_ddof,
                    " is outside [0, ", Waypoints, ") for ", Waypoints, " waypoints");
    }
    return {};
  }

 private:
  // The running sum of outer products, row-major as RunningMoments keeps it.
  Eigen::Map<const Eigen::Matrix<double, kDim, kDim, Eigen::RowMajor>> m2() const noexcept {
    return Eigen::Map<const Eigen::Matrix<double, kDim, kDim, Eigen::RowMajor>>(moments_.m2().data());
  }
  double paper_pvalue(double d) const noexcept {
    switch (config_.paper_method) {
      case KsMethod::asymp: return std::fmin(1.0, kolmogorov(d * std::sqrt(static_cast<double>(Waypoints))));
      case KsMethod::approx: return std::fmin(1.0, 2 * smirnov(Waypoints, d));
      default: return kstwo_sf(Waypoints, d);
    }
  }
  double lilliefors_pvalue(double d) const noexcept {
    double p = config_.lilliefors_pvalue == LillieforsPvalue::approx
                   ? detail::lilliefors_dallal_wilkinson(d, Waypoints)
                   : 2.0;
    if (p > 0.1) p = detail::lilliefors_table_prob(d, Waypoints);
    return p;
  }
  // The largest D whose p-value is still >= alpha (D lies in [0, 1]).
  template <class P>
  double critical_d(P&& pvalue) const noexcept {
    double lo = 0.0, hi = 1.0;
    if (pvalue(hi) >= config_.alpha) return hi;
    for (int it = 0; it < 200 && hi - lo > 0; ++it) {
      const double mid = 0.5 * (lo + hi);
      if (mid <= lo || mid >= hi) break;
      (pvalue(mid) >= config_.alpha ? lo : hi) = mid;
    }
    return lo;
  }
  struct Bounds {
    double crit = 0;
    double lower[Waypoints], upper[Waypoints];
  };
  static Bounds bounds(double crit) noexcept {
    Bounds b;
    b.crit = crit;
    for (int i = 0; i < Waypoints; ++i) {
      b.lower[i] = ndtri(std::fmax(0.0, (i + 1.0) / Waypoints - crit));
      b.upper[i] = ndtri(std::fmin(1.0, static_cast<double>(i) / Waypoints + crit));
    }
    return b;
  }
  // p >= alpha for the sorted sample v standardised by (mean, sd).
  template <class P>
  bool decide(const double* v, double mean, double sd, const Bounds& b, P&& pvalue) const noexcept {
    bool inside = true, near = false;
    for (int i = 0; i < Waypoints; ++i) {
      const double z = (v[i] - mean) / sd;
      inside = inside && z >= b.lower[i] && z <= b.upper[i];
      near = near || std::fabs(z - b.lower[i]) <= 1e-9 * (1 + std::fabs(z)) ||
             std::fabs(z - b.upper[i]) <= 1e-9 * (1 + std::fabs(z));
    }
    if (!near) return inside;
    const double d = detail::ks_statistics(v, Waypoints, [&](double e) { return ndtr((e - mean) / sd); }).two_sided();
    return normality_not_rejected(pvalue(d), config_.alpha);
  }

  static void count(TestCounts& t, const bool ok[2]) noexcept {
    t.pass_x += ok[0] ? 1U : 0U;
    t.pass_y += ok[1] ? 1U : 0U;
    t.pass_both += ok[0] && ok[1] ? 1U : 0U;
  }

  ReportConfig config_;
  Status config_status_;
  Bounds paper_, lilliefors_;
  ReportRow row_;
  std::array<ReportRow, MaxRows> rows_{};
  std::size_t rows_used_ = 0;
  RunningMoments<double, static_cast<std::size_t>(kDim)> moments_;
};

}  // namespace vdt::stats
