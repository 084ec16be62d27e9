// The stats functions take Spans: a view reads exactly its elements, const and mutable views of
// float and double agree, a scratch Span is checked for size, and the report's sigma_VLM is the
// previous Eigen Welford loop bit for bit.
#include <cmath>
#include <cstddef>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <doctest/doctest.h>

#include "vdt/core/random.hpp"
#include "vdt/stats.hpp"

namespace vs = vdt::stats;

TEST_CASE("a Span views exactly its elements: a window of a buffer equals a copy of it") {
  std::vector<double> buffer(100);
  vdt::PhiloxStream(3).fill_normal(buffer.data(), buffer.size());
  // Poison what lies around the window: a test that read past it would see NaN.
  buffer[19] = NAN;
  buffer[60] = NAN;
  const vdt::Span<const double> window = vdt::Span<const double>(buffer).subspan(20, 40);
  const std::vector<double> copy(buffer.begin() + 20, buffer.begin() + 60);
  const auto cdf = [](double v) { return vs::ndtr(v); };
  const auto a = vs::ks_1samp(window, cdf);
  const auto b = vs::ks_1samp(vdt::Span<const double>(copy), cdf);
  REQUIRE(a.has_value());
  CHECK(a->statistic == b->statistic);
  CHECK(a->pvalue == b->pvalue);
  CHECK(vs::lilliefors(window)->pvalue == vs::lilliefors(vdt::Span<const double>(copy))->pvalue);
  CHECK(vs::ks_normal_fitted(window, 0)->statistic == vs::ks_normal_fitted(vdt::Span<const double>(copy), 0)->statistic);
  CHECK(vs::ks_1samp_norm(window, 0.1, 2.0)->pvalue == vs::ks_1samp_norm(vdt::Span<const double>(copy), 0.1, 2.0)->pvalue);
  const auto ms = vs::mean_std(window, 1);
  REQUIRE(ms.has_value());
  double mean = 0;
  for (const double v : copy) mean += v;
  CHECK(ms->mean == doctest::Approx(mean / 40).epsilon(1e-15));
  const auto two = vs::ks_2samp(window.subspan(0, 20), window.subspan(20, 20));
  const auto two_copy = vs::ks_2samp(vdt::Span<const double>(copy.data(), 20), vdt::Span<const double>(copy.data() + 20, 20));
  REQUIRE(two.has_value());
  CHECK(two->pvalue == two_copy->pvalue);
  // One element wider and the NaN is named with its index in the view.
  const auto wide = vs::ks_1samp(vdt::Span<const double>(buffer).subspan(20, 41), cdf);
  CHECK(wide.status().code() == vdt::Errc::not_finite);
  CHECK(std::string(wide.status().message()) == "ks_1samp: sample[40] is nan");
}

TEST_CASE("mutable and const Spans of float and double give the same results") {
  std::vector<double> d(30);
  vdt::PhiloxStream(8).fill_normal(d.data(), d.size());
  std::vector<float> f(d.size());
  for (std::size_t i = 0; i < d.size(); ++i) f[i] = static_cast<float>(d[i]);
  std::vector<double> fd(f.begin(), f.end());  // the float sample widened
  const auto cdf = [](double v) { return vs::ndtr(v); };
  CHECK(vs::ks_1samp(vdt::Span<float>(f), cdf)->pvalue == vs::ks_1samp(vdt::Span<const double>(fd), cdf)->pvalue);
  CHECK(vs::ks_1samp(vdt::Span<double>(d), cdf)->pvalue == vs::ks_1samp(vdt::Span<const double>(d), cdf)->pvalue);
  CHECK(vs::lilliefors(vdt::Span<const float>(f))->statistic == vs::lilliefors(vdt::Span<double>(fd))->statistic);
  CHECK(vs::ks_2samp(vdt::Span<float>(f), vdt::Span<const float>(f))->statistic == 0);
}

TEST_CASE("a scratch Span is checked for size") {
  std::vector<double> x(300), small(299), enough(300);
  vdt::PhiloxStream(9).fill_normal(x.data(), x.size());
  const auto cdf = [](double v) { return vs::ndtr(v); };
  const vdt::Span<const double> sx(x);
  // 300 values do not fit the stack: without scratch, and with too little, capacity_exceeded.
  CHECK(vs::ks_1samp(sx, cdf).status().code() == vdt::Errc::capacity_exceeded);
  const auto st = vs::ks_1samp(sx, cdf, vs::Alternative::two_sided, vs::KsMethod::automatic, vdt::Span<double>(small));
  CHECK(st.status().code() == vdt::Errc::capacity_exceeded);
  CHECK(std::string(st.status().message()) == "ks_1samp: the scratch buffer holds 299 doubles, 300 observations need 300");
  CHECK(vs::ks_1samp(sx, cdf, vs::Alternative::two_sided, vs::KsMethod::automatic, vdt::Span<double>(enough)).has_value());
  CHECK(vs::lilliefors(sx, 1, vs::LillieforsPvalue::table, vdt::Span<double>(small)).status().code() ==
        vdt::Errc::capacity_exceeded);
  CHECK(vs::lilliefors(sx, 1, vs::LillieforsPvalue::table, vdt::Span<double>(enough)).has_value());
  std::vector<double> two_small(vs::ks_2samp_scratch_size(300, 300) - 1), two(vs::ks_2samp_scratch_size(300, 300));
  CHECK(vs::ks_2samp(sx, sx, vs::Alternative::two_sided, vs::KsMethod::automatic, vdt::Span<double>(two_small))
            .status()
            .code() == vdt::Errc::capacity_exceeded);
  CHECK(vs::ks_2samp(sx, sx, vs::Alternative::two_sided, vs::KsMethod::automatic, vdt::Span<double>(two))->statistic ==
        0);
}

TEST_CASE("the report's sigma_VLM is the previous Eigen Welford loop bit for bit, and add_path checks its Spans") {
  constexpr int W = 6, D = 2 * W;
  vs::ResidualReport<W> report;
  Eigen::Matrix<double, D, 1> mean = Eigen::Matrix<double, D, 1>::Zero();
  Eigen::Matrix<double, D, D> m2 = Eigen::Matrix<double, D, D>::Zero();
  vdt::PhiloxStream rng(21);
  std::vector<double> vlm(D), gt(D);
  for (int p = 1; p <= 300; ++p) {
    rng.fill_normal(vlm.data(), D);
    rng.fill_normal(gt.data(), D);
    for (double& v : vlm) v = 3 * v + 0.5;
    REQUIRE(report.add_path(vdt::Span<const double>(vlm), vdt::Span<double>(gt)).is_ok());
    // The loop ResidualReport ran before RunningMoments.
    Eigen::Matrix<double, D, 1> r;
    for (int i = 0; i < D; ++i) r(i) = vlm[static_cast<std::size_t>(i)] - gt[static_cast<std::size_t>(i)];
    const Eigen::Matrix<double, D, 1> delta = r - mean;
    mean += delta / static_cast<double>(p);
    m2.noalias() += delta * (r - mean).transpose();
  }
  Eigen::Matrix<double, D, 1> got_mean;
  Eigen::Matrix<double, D, D> got_cov;
  REQUIRE(report.sigma_vlm(got_mean, got_cov).is_ok());
  CHECK(got_mean == mean);
  CHECK(got_cov == m2 / 299.0);
  const vdt::Status st = report.add_path(vdt::Span<const double>(vlm).subspan(0, 10), vdt::Span<const double>(gt));
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()) ==
        "residual report: path 300 has 10 VLM and 12 ground-truth values, expected 12 (6 waypoints x 2)");
}
