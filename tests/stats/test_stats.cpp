// stats: the normal and Kolmogorov-Smirnov distributions and tests against scipy 1.10 (vectors
// generated in this test run by tools/gen_stats_reference.py), the public vectors of scipy's and
// R's tests, and consistency between our own variants.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/stats.hpp"
#include "vdt/stats/ks_2samp.hpp"

namespace {

double unhex(const std::string& s) { return std::strtod(s.c_str(), nullptr); }

double rel_err(double got, double want) {
  if (got == want) return 0;
  if (std::isnan(got) || std::isnan(want)) return INFINITY;
  const double scale = std::max(std::fabs(want), 1e-300);
  return std::fabs(got - want) / scale;
}

struct Worst {
  double err = 0;
  std::string where;
  int count = 0;
};

std::vector<double> sample(const std::string& kind, std::uint64_t seed, std::size_t n) {
  std::vector<double> z(n);
  vdt::PhiloxStream rng(seed);
  rng.fill_normal(z.data(), n);
  for (double& v : z) {
    if (kind == "shifted") v += 0.3;
    if (kind == "lognormal") v = std::exp(v);
    if (kind == "cubed") v = v * v * v;
  }
  return z;
}

vdt::stats::Alternative alternative(const std::string& s) {
  return s == "less" ? vdt::stats::Alternative::less
                     : s == "greater" ? vdt::stats::Alternative::greater : vdt::stats::Alternative::two_sided;
}
vdt::stats::KsMethod method(const std::string& s) {
  using M = vdt::stats::KsMethod;
  return s == "exact" ? M::exact : s == "asymp" ? M::asymp : s == "approx" ? M::approx : M::automatic;
}

}  // namespace

TEST_CASE("every function matches scipy 1.10 across its support") {
  std::ifstream in(VDT_GENERATED_DIR "/stats_reference.txt");
  REQUIRE_MESSAGE(in.good(), "run through ctest: stats.generate_reference writes the vectors");
  // Tolerances (relative, against scipy):
  //  - ndtr: 1e-14, widened in the far lower tail to 2.2e-16 x^2: cephes forms exp(-x^2) from
  //    a rounded x^2, an error of x^2 ulp (1.6e-13 at x = -38) that glibc's erfc does not make.
  //  - ndtri: 1e-14 (Halley-refined Acklam vs cephes' rational forms, both within a few ulp).
  //  - kolmogorov, kolmogc, kstwo for n <= 140: 1e-12 (exact branches; the only differences are
  //    summation order in the matrix products and smirnov's log-space sum vs scipy's
  //    double-double).
  //  - smirnov: 1e-12 up to n = 1600 and 1e-10 at n = 10^4, where lgamma(n + 1) ~ 8e4 carries an
  //    absolute error of ~1e-11 into every log term (scipy evaluates in double-double).
  //  - kstwo for n > 140: 1e-10; the same Pelz-Good and Durbin formulas, the smirnov error above.
  //  - the inverses (kolmogi, smirnovi): 1e-12, 1e-10 for smirnovi above n = 140 (it inherits
  //    smirnov's error, amplified where smirnov is flat in d).
  //  - kstwo_sf where it is 1 - cdf (Durbin, Pomeranz): also accepted within 4e-15 absolute,
  //    a few ulp of the cdf near 1 that the subtraction exposes (e.g. n = 100, d = 0.2:
  //    sf 5.55e-4 differs by 6e-16, 1.1e-12 relative).
  //  - ks_1samp: the statistic exactly up to 4 ulp (the same sorted sample and cdf), the p-value
  //    with its distribution's tolerance.
  //  - ks_2samp: 1e-12 (see there).
  //  - lilliefors: 1e-12; the same table, the same interpolation formulas in the same order, and
  //    D from the same standardisation (numpy's pairwise mean differs from ours in the last bit).
  //    Dallal-Wilkinson p-values: max(1e-12, 5e-15 |ln p|), see below.
  std::map<std::string, Worst> worst;
  int lines = 0;
  for (std::string line; std::getline(in, line);) {
    std::istringstream ls(line);
    std::string func;
    ls >> func;
    std::vector<std::string> args, want;
    for (std::string tok; ls >> tok && tok != "=";) args.push_back(tok);
    for (std::string tok; ls >> tok;) want.push_back(tok);
    if (func.rfind("report", 0) == 0) continue;  // checked by the report test case
    ++lines;
    std::vector<double> got;
    double tol = 1e-12;
    std::string key = func;
    double abs_floor = 0;
    if (func == "ndtr") {
      const double xv = unhex(args[0]);
      got = {vdt::stats::ndtr(xv)};
      tol = std::max(1e-14, 2.2e-16 * xv * xv);
    } else if (func == "ndtri") {
      got = {vdt::stats::ndtri(unhex(args[0]))};
      tol = 1e-14;
    } else if (func == "kolmogorov") {
      got = {vdt::stats::kolmogorov(unhex(args[0]))};
    } else if (func == "kolmogc") {
      got = {vdt::stats::kolmogc(unhex(args[0]))};
    } else if (func == "kolmogi") {
      got = {vdt::stats::kolmogi(unhex(args[0]))};
    } else if (func == "smirnov" || func == "smirnovi" || func == "kstwo_cdf" || func == "kstwo_sf") {
      const long n = std::stol(args[0]);
      const double v = unhex(args[1]);
      if (func == "smirnov") got = {vdt::stats::smirnov(n, v)};
      if (func == "smirnovi") got = {vdt::stats::smirnovi(n, v)};
      if (func == "kstwo_cdf") got = {vdt::stats::kstwo_cdf(n, v)};
      if (func == "kstwo_sf") got = {vdt::stats::kstwo_sf(n, v)};
      const bool large = n > 140;
      if (func == "smirnov" && n > 1600) tol = 1e-10;
      if (func == "smirnovi" && large) tol = 1e-10;
      if ((func == "kstwo_cdf" || func == "kstwo_sf") && large) tol = 1e-10;
      if (func == "kstwo_sf") abs_floor = 4e-15;
      key = func + (large ? " n>140" : " n<=140");
    } else if (func.rfind("ks_2samp:", 0) == 0) {
      std::vector<std::string> parts;
      std::stringstream ps(func);
      for (std::string p; std::getline(ps, p, ':');) parts.push_back(p);
      const auto seed = static_cast<std::uint64_t>(std::stoull(args[0]));
      const auto n1 = static_cast<std::size_t>(std::stoul(args[1])), n2 = static_cast<std::size_t>(std::stoul(args[2]));
      const double shift = unhex(args[3]);
      std::vector<double> x(n1), y(n2), scratch(vdt::stats::ks_2samp_scratch_size(n1, n2));
      vdt::PhiloxStream(seed).fill_normal(x.data(), n1);
      vdt::PhiloxStream(seed, 1).fill_normal(y.data(), n2);
      for (double& v : y) v += shift;
      const auto r =
          vdt::stats::ks_2samp(vdt::Span(x.data(), n1), vdt::Span(y.data(), n2),
                               alternative(parts[1]), method(parts[2]), vdt::Span<double>(scratch));
      REQUIRE_MESSAGE(r.has_value(), line << ": " << r.status().message());
      got = {r->statistic, r->pvalue, r->statistic_location};
      CHECK_MESSAGE(r->statistic_sign == std::stoi(want[3]), line);
      want.pop_back();
      key = "ks_2samp";
      // Exact lattice recursions in the same order as scipy; the one-sided unequal-size count
      // uses binomials (scipy's special.binom vs our product) in an alternating sum. 1e-12
      // (measured: 1.3e-13).
      tol = 1e-12;
    } else if (func.rfind("lilliefors:", 0) == 0) {
      std::vector<std::string> parts;
      std::stringstream ps(func);
      for (std::string p; std::getline(ps, p, ':');) parts.push_back(p);
      const auto n = static_cast<std::size_t>(std::stoul(args[1]));
      const std::vector<double> x = sample(parts[1], std::stoull(args[0]), n);
      std::vector<double> scratch(n);
      const auto r =
          vdt::stats::lilliefors(vdt::Span(x.data(), n), 1,
                                 parts[2] == "approx" ? vdt::stats::LillieforsPvalue::approx
                                                      : vdt::stats::LillieforsPvalue::table,
                                 vdt::Span<double>(scratch));
      REQUIRE_MESSAGE(r.has_value(), line << ": " << r.status().message());
      got = {r->statistic, r->pvalue};
      key = "lilliefors";
      // Dallal-Wilkinson's p is exp(f(D)): f's last-bit error grows to |ln p| times that in p.
      if (parts[2] == "approx") tol = std::max(1e-12, 5e-15 * std::fabs(std::log(unhex(want[1]))));
    } else if (func.rfind("ks_1samp:", 0) == 0 || func.rfind("ks_fitted:", 0) == 0) {
      std::vector<std::string> parts;
      std::stringstream ps(func);
      for (std::string p; std::getline(ps, p, ':');) parts.push_back(p);
      const auto seed = static_cast<std::uint64_t>(std::stoull(args[0]));
      const auto n = static_cast<std::size_t>(std::stoul(args[1]));
      const std::vector<double> x = sample(parts[1], seed, n);
      std::vector<double> scratch(n);
      vdt::Expected<vdt::stats::KsResult> r =
          parts[0] == "ks_1samp"
              ? vdt::stats::ks_1samp(
                    vdt::Span(x.data(), n), [](double v) { return vdt::stats::ndtr(v); },
                    alternative(parts[2]), method(parts[3]), vdt::Span<double>(scratch))
              : vdt::stats::ks_normal_fitted(vdt::Span(x.data(), n), std::stoi(parts[2]),
                                             vdt::stats::KsMethod::automatic,
                                             vdt::Span<double>(scratch));
      REQUIRE_MESSAGE(r.has_value(), line << ": " << r.status().message());
      got = {r->statistic, r->pvalue};
      if (parts[0] == "ks_1samp") {
        got.push_back(r->statistic_location);
        CHECK_MESSAGE(r->statistic_sign == std::stoi(want[3]), line);
        want.pop_back();
      }
      tol = n > 140 ? 1e-10 : 1e-12;
      key = parts[0];
    } else {
      FAIL("unknown reference function " << func);
    }
    REQUIRE(got.size() == want.size());
    for (std::size_t i = 0; i < got.size(); ++i) {
      const double e = rel_err(got[i], unhex(want[i]));
      Worst& w = worst[key];
      ++w.count;
      if (e > w.err) {
        w.err = e;
        w.where = line;
      }
      if (!(e <= tol) && !(std::fabs(got[i] - unhex(want[i])) <= abs_floor)) {
        char buf[64];
        std::snprintf(buf, sizeof buf, "%.17g", got[i]);
        FAIL_CHECK(line << " -> got " << buf << " (rel. error " << e << ", tolerance " << tol << ")");
      }
    }
  }
  CHECK(lines > 4000);
  for (const auto& [k, w] : worst) MESSAGE(k << ": " << w.count << " values, worst rel. error " << w.err << " at " << w.where);
}

TEST_CASE("public vectors: scipy's and R's KS tests, and the closed forms") {
  using namespace vdt::stats;
  auto ndtr_cdf = [](double v) { return ndtr(v); };
  // scipy TestKSOneSample.test_agree_with_r (values from R), rtol 1e-12 here.
  std::vector<double> x(9);
  for (int i = 0; i < 9; ++i) x[static_cast<std::size_t>(i)] = -1.0 + 0.25 * i;
  auto r = ks_1samp(vdt::Span(x.data(), x.size()), ndtr_cdf);
  REQUIRE(r.has_value());
  CHECK(r->statistic == doctest::Approx(0.15865525393145705).epsilon(1e-12));
  CHECK(r->pvalue == doctest::Approx(0.95164069201518386).epsilon(1e-12));
  for (int i = 0; i < 9; ++i) x[static_cast<std::size_t>(i)] = -15.0 + 3.75 * i;
  r = ks_1samp(vdt::Span(x.data(), x.size()), ndtr_cdf);
  CHECK(r->statistic == doctest::Approx(0.44435602715924361).epsilon(1e-12));
  CHECK(r->pvalue == doctest::Approx(0.038850140086788665).epsilon(1e-12));
  const double y[] = {-1.23, 0.06, -0.60, 0.17, 0.66, -0.17, -0.08, 0.27, -0.98, -0.99};
  r = ks_1samp(vdt::Span(y, 10), ndtr_cdf);
  CHECK(r->statistic == doctest::Approx(0.293580126801961).epsilon(1e-12));
  CHECK(r->pvalue == doctest::Approx(0.293408463684361).epsilon(1e-12));
  r = ks_1samp(vdt::Span(y, 10), ndtr_cdf, Alternative::greater);
  CHECK(r->pvalue == doctest::Approx(0.146988835042376).epsilon(1e-12));
  r = ks_1samp(vdt::Span(y, 10), ndtr_cdf, Alternative::less);
  CHECK(r->statistic == doctest::Approx(0.109348552425692).epsilon(1e-12));
  CHECK(r->pvalue == doctest::Approx(0.732768892470675).epsilon(1e-12));

  // scipy test_ks1samp_allpaths: one value per kstwo branch.
  CHECK(kstwo_cdf(32, 1.0 / 64) == 0.0);
  CHECK(kstwo_sf(32, 1.0 / 64) == 1.0);
  CHECK(kstwo_cdf(32, 0.5) == doctest::Approx(0.9999999363163307).epsilon(1e-12));
  CHECK(kstwo_sf(32, 0.5) == doctest::Approx(6.368366937916623e-08).epsilon(1e-12));
  CHECK(kstwo_cdf(32, 1.0 / 8) == doctest::Approx(0.34624229979775223).epsilon(1e-12));   // Durbin
  CHECK(kstwo_cdf(32, 1.0 / 4) == doctest::Approx(0.9699508336558085).epsilon(1e-12));    // Pomeranz
  CHECK(kstwo_sf(1600, 0.49) == 0.0);
  CHECK(kstwo_sf(1600, 1.0 / 16) == doctest::Approx(7.0837876229702195e-06).epsilon(1e-10));  // 2 smirnov
  CHECK(kstwo_sf(1600, 14.0 / 1600) == doctest::Approx(0.99962357317602).epsilon(1e-12));    // Durbin
  CHECK(kstwo_sf(1600, 1.0 / 32) == doctest::Approx(0.08603386296651416).epsilon(1e-10));    // Pelz-Good
  CHECK(kstwo_cdf(101, 1.1) == 1.0);
  CHECK(kstwo_cdf(101, -0.1) == 0.0);

  // Closed forms (scipy TestKSTwo): cdf(1/n) = n!/n^n, cdf(1 - 1/n) = 1 - 2/n^n.
  for (long n = 2; n <= 20; ++n) {
    double f = 1;
    for (long i = 1; i <= n; ++i) f *= static_cast<double>(i) / static_cast<double>(n);
    CHECK(kstwo_cdf(n, 1.0 / static_cast<double>(n)) == doctest::Approx(f).epsilon(1e-13));
    CHECK(kstwo_cdf(n, 1.0 - 1.0 / static_cast<double>(n)) ==
          doctest::Approx(std::max(1.0 - 2.0 / std::pow(static_cast<double>(n), static_cast<double>(n)), 0.0)).epsilon(1e-13));
  }
  // kolmogorov and kolmogi (scipy special tests).
  CHECK(kolmogorov(0.5) == doctest::Approx(0.96394524366487511).epsilon(1e-13));
  CHECK(kolmogorov(1.0) == doctest::Approx(0.26999967167735456).epsilon(1e-13));
  CHECK(kolmogorov(2.0) == doctest::Approx(0.00067092525577969533).epsilon(1e-13));
  CHECK(kolmogc(0.1) == doctest::Approx(6.609305242245699e-53).epsilon(1e-12));
  CHECK(kolmogi(0.05) == doctest::Approx(1.3580986393225507).epsilon(1e-14));
  CHECK(kolmogi(0.5) == doctest::Approx(0.8275735551899077).epsilon(1e-14));
  // smirnov at d = 0.5 for n = 1..10, and smirnovi at p = 0.5.
  const double half[] = {0.5, 0.25, 0.166666666667, 0.09375, 0.056, 0.0327932098765, 0.0191958707681,
                         0.0112953186035, 0.00661933257355, 0.003888705};
  for (long n = 1; n <= 10; ++n) CHECK(smirnov(n, 0.5) == doctest::Approx(half[n - 1]).epsilon(1e-10));
  CHECK(smirnov(1600, 1.0 / 16) == doctest::Approx(3.54189381148511e-06).epsilon(1e-10));
  CHECK(smirnovi(2, 0.5) == doctest::Approx(0.366025403784).epsilon(1e-10));
  CHECK(smirnovi(10, 0.5) == doctest::Approx(0.17157867006).epsilon(1e-10));
}

TEST_CASE("Lilliefors: statsmodels' bound test, the clips, and the paper's test's leniency") {
  using namespace vdt::stats;
  // statsmodels test_pval_bounds: x = norm.ppf((arange(10) + 0.5) / 10) gives p = 0.99.
  double x[10];
  for (int i = 0; i < 10; ++i) x[i] = ndtri((i + 0.5) / 10);
  for (auto m : {LillieforsPvalue::table, LillieforsPvalue::approx}) {
    const auto r = lilliefors(vdt::Span(x, 10), 1, m);
    REQUIRE(r.has_value());
    CHECK(r->pvalue == doctest::Approx(0.99).epsilon(1e-12));
  }
  const double three[] = {1, 2, 3};
  CHECK(lilliefors(vdt::Span(three, 3)).status().code() == vdt::Errc::invalid_argument);
  // Size and power at alpha = 5 %, n = 10, 4000 Philox samples each. Under normal data the
  // paper's plain test (ddof 0) rejects almost never (its real size is ~0.01-0.03 %), while
  // Lilliefors holds its 5 % (4 sigma band: 3.6-6.4 %). Against lognormal data the plain test
  // has ~3 % power and Lilliefors ~46 % (docs/stats.md, "One-sample tests"; Lilliefors 1967).
  int plain_normal = 0, lil_normal = 0, plain_logn = 0, lil_logn = 0;
  constexpr int trials = 4000;
  vdt::PhiloxStream rng(4242);
  double s10[10];
  for (int t = 0; t < trials; ++t) {
    rng.fill_normal(s10, 10);
    plain_normal += !normality_not_rejected(ks_normal_fitted(vdt::Span(s10, 10), 0)->pvalue, 0.05);
    lil_normal += !normality_not_rejected(lilliefors(vdt::Span(s10, 10))->pvalue, 0.05);
    for (double& v : s10) v = std::exp(v);
    plain_logn += !normality_not_rejected(ks_normal_fitted(vdt::Span(s10, 10), 0)->pvalue, 0.05);
    lil_logn += !normality_not_rejected(lilliefors(vdt::Span(s10, 10))->pvalue, 0.05);
  }
  MESSAGE("n=10, 5 %: size plain " << 100.0 * plain_normal / trials << " %, Lilliefors " << 100.0 * lil_normal / trials
                                   << " %; power vs lognormal plain " << 100.0 * plain_logn / trials << " %, Lilliefors "
                                   << 100.0 * lil_logn / trials << " %");
  CHECK(plain_normal < trials / 200);  // below 0.5 %
  CHECK(lil_normal > trials * 36 / 1000);
  CHECK(lil_normal < trials * 64 / 1000);
  CHECK(plain_logn < trials / 10);
  CHECK(lil_logn > trials * 35 / 100);
}

TEST_CASE("consistency: cdf + sf = 1, inverses invert, ndtri inverts ndtr") {
  using namespace vdt::stats;
  // Up to n = 140 cdf and sf come from one computation; above, as in scipy, they take different
  // branches (Pelz-Good vs the Miller approximation), which agree to their accuracy, ~1e-5.
  for (long n : {1L, 5L, 40L, 140L, 141L, 1000L}) {
    for (double d = 0.01; d < 1.0; d += 0.0371) {
      CHECK(kstwo_cdf(n, d) + kstwo_sf(n, d) == doctest::Approx(1.0).epsilon(n <= 140 ? 1e-12 : 1e-5));
      const double s = smirnov(n, d);
      if (s > 1e-300 && s < 1) CHECK(smirnov(n, smirnovi(n, s)) == doctest::Approx(s).epsilon(1e-9));
    }
  }
  for (double p = 1e-300; p < 1; p = p * 7.3 + 1e-17) {
    const double xq = ndtri(p);
    CHECK(ndtr(xq) == doctest::Approx(p).epsilon(1e-14));
  }
  for (double p = 0.001; p < 1; p += 0.0531) CHECK(kolmogorov(kolmogi(p)) == doctest::Approx(p).epsilon(1e-13));
}

TEST_CASE("the decision rule and bad input") {
  using namespace vdt::stats;
  CHECK(normality_not_rejected(0.05, 0.05));
  CHECK(normality_not_rejected(0.8, 0.05));
  CHECK_FALSE(normality_not_rejected(0.049, 0.05));
  auto ndtr_cdf = [](double v) { return ndtr(v); };
  CHECK(ks_1samp(vdt::Span(static_cast<const double*>(nullptr), 0), ndtr_cdf).status().code() ==
        vdt::Errc::invalid_argument);
  const float fnan[] = {0.1f, NAN};
  CHECK(ks_1samp(vdt::Span(fnan, 2), ndtr_cdf).status().code() == vdt::Errc::not_finite);
  const double bad[] = {0.1, NAN, 0.3};
  const auto r = ks_1samp(vdt::Span(bad, 3), ndtr_cdf);
  CHECK(r.status().code() == vdt::Errc::not_finite);
  CHECK(std::string(r.status().message()) == "ks_1samp: sample[1] is nan");
  const double flat[] = {2.0, 2.0, 2.0};
  CHECK(ks_normal_fitted(vdt::Span(flat, 3), 1).status().code() == vdt::Errc::invalid_argument);
  const double one[] = {1.0};
  CHECK(ks_normal_fitted(vdt::Span(one, 1), 1).status().code() == vdt::Errc::invalid_argument);
  std::vector<double> big(300, 0.5);
  CHECK(ks_1samp(vdt::Span(big.data(), big.size()), ndtr_cdf).status().code() ==
        vdt::Errc::capacity_exceeded);
}

TEST_CASE("float samples give the results of their exact double values") {
  using namespace vdt::stats;
  float xf[40];
  double xd[40];
  vdt::PhiloxStream(77).fill_normal(xf, 40);
  for (int i = 0; i < 40; ++i) xd[i] = static_cast<double>(xf[i]);
  auto cdf = [](double v) { return ndtr(v); };
  CHECK(ks_1samp(vdt::Span(xf, 40), cdf)->pvalue == ks_1samp(vdt::Span(xd, 40), cdf)->pvalue);
  CHECK(lilliefors(vdt::Span(xf, 40))->pvalue == lilliefors(vdt::Span(xd, 40))->pvalue);
  CHECK(ks_normal_fitted(vdt::Span(xf, 40), 0)->statistic ==
        ks_normal_fitted(vdt::Span(xd, 40), 0)->statistic);
  CHECK(ks_2samp(vdt::Span(xf, 20), vdt::Span(xf + 20, 20))->pvalue ==
        ks_2samp(vdt::Span(xd, 20), vdt::Span(xd + 20, 20))->pvalue);
  ResidualReport<6> rf, rd;
  float zf[12] = {};
  double zd[12] = {};
  REQUIRE(rf.add_path(vdt::Span(xf, 12), vdt::Span(zf, 12)).is_ok());
  REQUIRE(rd.add_path(vdt::Span(xd, 12), vdt::Span(zd, 12)).is_ok());
  CHECK(rf.totals().lilliefors.pass_both == rd.totals().lilliefors.pass_both);
  CHECK(rf.residual_mean() == rd.residual_mean());
}

TEST_CASE("ks_2samp: closed forms and bad input") {
  using namespace vdt::stats;
  // Disjoint samples of 3 and 3: D = 1, exact two-sided p = 2 / binom(6, 3) = 0.1.
  const double a[] = {1, 2, 3}, b[] = {4, 5, 6};
  const auto r = ks_2samp(vdt::Span(a, 3), vdt::Span(b, 3));
  REQUIRE(r.has_value());
  CHECK(r->statistic == 1.0);
  CHECK(r->pvalue == doctest::Approx(0.1).epsilon(1e-15));
  CHECK(r->exact);
  const auto same = ks_2samp(vdt::Span(a, 3), vdt::Span(a, 3));
  CHECK(same->pvalue == 1.0);
  CHECK(ks_2samp(vdt::Span(a, 3), vdt::Span(b, 0)).status().code() == vdt::Errc::invalid_argument);
  CHECK(ks_2samp(vdt::Span(a, 3), vdt::Span(b, 3), Alternative::two_sided, KsMethod::approx)
            .status()
            .code() == vdt::Errc::invalid_argument);
  const double nan_b[] = {4, NAN};
  CHECK(ks_2samp(vdt::Span(a, 3), vdt::Span(nan_b, 2)).status().code() == vdt::Errc::not_finite);
  std::vector<double> big(400, 1.0);
  CHECK(ks_2samp(vdt::Span(big.data(), big.size()), vdt::Span(big.data(), big.size()))
            .status()
            .code() == vdt::Errc::capacity_exceeded);
}

TEST_CASE("a per-path test (n = 6) allocates nothing") {
  using namespace vdt::stats;
  double path[6];
  vdt::PhiloxStream(3).fill_normal(path, 6);
  const auto counts = vdt::testing::count_allocations([&] {
    for (int i = 0; i < 100; ++i) {
      auto r = ks_normal_fitted(vdt::Span(path, 6), 1);
      CHECK(r.has_value());
      auto s = ks_1samp(
          vdt::Span(path, 6), [](double v) { return ndtr(v); }, Alternative::two_sided,
          KsMethod::exact);
      CHECK(s.has_value());
    }
  });
  CHECK(counts.total() == 0);
}

namespace {
// tools/gen_stats_reference.py report_paths(), element for element.
void report_path(int k, double vlm[12], double gt[12]) {
  double r[12];
  vdt::PhiloxStream(7, static_cast<std::uint64_t>(k)).fill_normal(r, 12);
  for (int w = 0; w < 6; ++w) {
    for (int c = 0; c < 2; ++c) {
      double v = r[2 * w + c] * 0.5;
      if (k % 5 == 0) v = v * v * v;
      if (k % 97 == 0 && c == 0) v = 0.0;
      const double i = static_cast<double>(w);
      gt[2 * w + c] = c == 0 ? i * 2.0 + k * 0.01 : 0.1 * i * i;
      vlm[2 * w + c] = gt[2 * w + c] + v;
    }
  }
}

std::map<std::string, std::vector<std::string>> reference_lines(const std::string& prefix) {
  std::ifstream in(VDT_GENERATED_DIR "/stats_reference.txt");
  std::map<std::string, std::vector<std::string>> out;
  for (std::string line; std::getline(in, line);) {
    if (line.rfind(prefix, 0) != 0) continue;
    std::istringstream ls(line);
    std::string func, tok;
    ls >> func;
    while (ls >> tok && tok != "=") {}
    std::vector<std::string> vals;
    while (ls >> tok) vals.push_back(tok);
    out[func] = vals;
  }
  return out;
}
}  // namespace

TEST_CASE("the Table I report counts what scipy and statsmodels count, and fits sigma_VLM like numpy") {
  using namespace vdt::stats;
  ResidualReport<6> report;
  double vlm[12], gt[12];
  const auto counts = vdt::testing::count_allocations([&] {
    for (int k = 0; k < 400; ++k) {
      report_path(k, vlm, gt);
      REQUIRE(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).is_ok());
      if (k == 199) report.snapshot();
    }
  });
  CHECK(counts.total() == 0);  // the per-path work does not allocate
  report.snapshot();
  const auto ref = reference_lines("report");
  REQUIRE(ref.count("report") == 1);
  const auto& c = ref.at("report");
  const ReportRow& t = report.totals();
  CHECK(t.paths == 400);
  CHECK(t.untestable_x == std::stoul(c[0]));
  CHECK(t.untestable_y == std::stoul(c[1]));
  CHECK(t.paper.pass_x == std::stoul(c[2]));
  CHECK(t.paper.pass_y == std::stoul(c[3]));
  CHECK(t.paper.pass_both == std::stoul(c[4]));
  CHECK(t.lilliefors.pass_x == std::stoul(c[5]));
  CHECK(t.lilliefors.pass_y == std::stoul(c[6]));
  CHECK(t.lilliefors.pass_both == std::stoul(c[7]));
  MESSAGE("400 paths: paper passes " << t.paper.pass_both << ", Lilliefors passes " << t.lilliefors.pass_both);
  CHECK(t.lilliefors.pass_both < t.paper.pass_both);  // the cubed residuals are caught
  REQUIRE(report.rows() == 2);
  CHECK(report.row(0).paths == 200);
  // Mean and covariance: numpy's pairwise sums and Welford's update differ in rounding only
  // (relative 1e-12 on entries of size ~0.1).
  const auto& m = ref.at("report_mean");
  const auto& cv = ref.at("report_cov");
  const auto cov = report.residual_covariance();
  for (int i = 0; i < 12; ++i) {
    CHECK(report.residual_mean()(i) == doctest::Approx(unhex(m[static_cast<std::size_t>(i)])).epsilon(1e-12).scale(1e-3));
    for (int j = 0; j < 12; ++j) {
      CHECK(cov(i, j) == doctest::Approx(unhex(cv[static_cast<std::size_t>(i * 12 + j)])).epsilon(1e-12).scale(1e-3));
    }
  }
}

TEST_CASE("the report rejects paths of the wrong length and non-finite values") {
  using namespace vdt::stats;
  ResidualReport<6> report;
  double vlm[12] = {}, gt[12] = {};
  const vdt::Status st = report.add_path(vdt::Span(vlm, 10), vdt::Span(gt, 12));
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()) ==
        "residual report: path 0 has 10 VLM and 12 ground-truth values, expected 12 (6 waypoints x 2)");
  vlm[7] = NAN;
  const vdt::Status nan = report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12));
  CHECK(nan.code() == vdt::Errc::not_finite);
  CHECK(std::string(nan.message()) == "residual report: path 0 waypoint 3 y: the VLM value is nan");
  CHECK(report.totals().paths == 0);
}

// ---- semantic checks (issue 11): parameters, empty inputs and NaN data named, root cause first ---

TEST_CASE("non-finite or out-of-range parameters are refused by name") {
  using namespace vdt::stats;
  double x[20];
  vdt::PhiloxStream(5).fill_normal(x, 20);
  // kstest(x, 'norm', args=(loc, scale)).
  const auto want = ks_1samp(vdt::Span(x, 20), [](double v) { return ndtr((v - 0.5) / 2.0); });
  const auto got = ks_1samp_norm(vdt::Span(x, 20), 0.5, 2.0);
  REQUIRE(got.has_value());
  CHECK(got->statistic == want->statistic);
  CHECK(got->pvalue == want->pvalue);
  vdt::Status st = ks_1samp_norm(vdt::Span(x, 20), NAN, 1.0).status();
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(std::string(st.message()) == "ks_1samp: loc is nan; it must be finite");
  CHECK(std::string(ks_1samp_norm(vdt::Span(x, 20), -INFINITY, 1.0).status().message()) ==
        "ks_1samp: loc is -inf; it must be finite");
  CHECK(std::string(ks_1samp_norm(vdt::Span(x, 20), 0.0, NAN).status().message()) ==
        "ks_1samp: scale is nan; it must be finite");
  CHECK(std::string(ks_1samp_norm(vdt::Span(x, 20), 0.0, INFINITY).status().message()) ==
        "ks_1samp: scale is inf; it must be finite");
  st = ks_1samp_norm(vdt::Span(x, 20), 0.0, 0.0).status();
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "ks_1samp: scale must be positive, got 0");
  CHECK(std::string(ks_1samp_norm(vdt::Span(x, 20), 0.0, -1.0).status().message()) ==
        "ks_1samp: scale must be positive, got -1");
  // A user cdf that returns NaN (here a normal with loc = NaN) is named, not turned into a statistic.
  const double loc = NAN;
  st = ks_1samp(vdt::Span(x, 20), [loc](double v) { return ndtr(v - loc); }).status();
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(std::string(st.message()).find("ks_1samp: the cdf at ") == 0);
  CHECK(std::string(st.message()).find(" is nan, not a probability in [0, 1]") != std::string::npos);
  st =
      ks_1samp(vdt::Span(x, 20), [](double v) { return v; }).status();  // not a cdf: values below 0
  CHECK(st.code() == vdt::Errc::invalid_argument);

  // alpha.
  CHECK(check_alpha(0.05).is_ok());
  for (const double a : {0.0, 1.0, -0.1, 1.5, double(NAN), double(INFINITY)}) {
    CAPTURE(a);
    CHECK(check_alpha(a).code() == vdt::Errc::invalid_argument);
    CHECK(std::string(check_alpha(a).message()).find("alpha must be in (0, 1), got ") == 0);
  }

  // ddof.
  st = mean_std(vdt::Span(x, 20), -1).status();
  CHECK(std::string(st.message()) == "mean_std: ddof must be >= 0, got -1");
  CHECK(std::string(mean_std(vdt::Span(x, 20), -2).status().message()) ==
        "mean_std: ddof must be >= 0, got -2");
  CHECK(std::string(mean_std(vdt::Span(x, 3), 3).status().message()) ==
        "mean_std: ddof 3 needs more than 3 observations, got 3");
  CHECK(std::string(ks_normal_fitted(vdt::Span(x, 20), -1).status().message()) ==
        "ks_normal_fitted: ddof must be >= 0, got -1");
  CHECK(std::string(lilliefors(vdt::Span(x, 20), -1).status().message()) ==
        "lilliefors: ddof must be >= 0, got -1");
  CHECK(std::string(lilliefors(vdt::Span(x, 5), 5).status().message()) ==
        "lilliefors: ddof 5 needs more than 5 observations, got 5");
  CHECK(mean_std(vdt::Span(x, 20), 0).has_value());
  // A mean that overflows from finite values is not a standardisation.
  const double huge[4] = {1.7e308, 1.7e308, -1e308, 1.6e308};
  CHECK(ks_normal_fitted(vdt::Span(huge, 4), 0).status().code() == vdt::Errc::not_finite);

  // The report's config: refused by status() and by every add_path(), so nothing is counted.
  ReportConfig bad;
  bad.alpha = NAN;
  ResidualReport<6> r1(bad);
  double vlm[12] = {}, gt[12] = {};
  vdt::PhiloxStream(9).fill_normal(vlm, 12);
  CHECK(std::string(r1.status().message()) == "residual report: alpha must be in (0, 1), got nan");
  CHECK(std::string(r1.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).message()) ==
        "residual report: alpha must be in (0, 1), got nan");
  CHECK(r1.totals().paths == 0);
  bad.alpha = 1.0;
  CHECK(ResidualReport<6>(bad).status().code() == vdt::Errc::invalid_argument);
  bad.alpha = 0.05;
  bad.paper_ddof = -1;
  CHECK(std::string(ResidualReport<6>(bad).status().message()) ==
        "residual report: paper_ddof -1 is outside [0, 6) for 6 waypoints");
  bad.paper_ddof = 0;
  bad.lilliefors_ddof = 6;  // sd = sqrt(ss / 0): every path would be counted untestable
  ResidualReport<6> r2(bad);
  CHECK(std::string(r2.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).message()) ==
        "residual report: lilliefors_ddof 6 is outside [0, 6) for 6 waypoints");
  CHECK(r2.totals().untestable_x == 0);
  ResidualReport<6> good;
  CHECK(good.status().is_ok());
  CHECK(good.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).is_ok());
}

TEST_CASE("empty inputs and NaN data are named, with the index of the NaN") {
  using namespace vdt::stats;
  const auto cdf = [](double v) { return ndtr(v); };
  const double some[3] = {0.1, 0.2, 0.3};
  CHECK(std::string(ks_1samp(vdt::Span(some, 0), cdf).status().message()) ==
        "ks_1samp: the sample is empty");
  CHECK(std::string(
            ks_1samp(vdt::Span(static_cast<const double*>(nullptr), 4), cdf).status().message()) ==
        "ks_1samp: the sample is a null pointer with 4 values");
  CHECK(std::string(ks_1samp_norm(vdt::Span(some, 0), NAN, 1.0).status().message()) ==
        "ks_1samp: the sample is empty");  // first
  CHECK(std::string(mean_std(vdt::Span(some, 0), -1).status().message()) ==
        "mean_std: the sample is empty");
  CHECK(std::string(ks_2samp(vdt::Span(some, 3), vdt::Span(some, 0)).status().message()) ==
        "ks_2samp (second sample): the sample is empty");
  // NaN data: reported as NaN with its index, before what follows from the data.
  const double nan_at_2[4] = {0.1, 0.2, NAN, 0.4};
  CHECK(std::string(ks_1samp_norm(vdt::Span(nan_at_2, 4), 0.0, 1.0).status().message()) ==
        "ks_1samp: sample[2] is nan");
  CHECK(std::string(ks_normal_fitted(vdt::Span(nan_at_2, 4), 0).status().message()) ==
        "ks_normal_fitted: sample[2] is nan");
  CHECK(std::string(lilliefors(vdt::Span(nan_at_2, 4)).status().message()) ==
        "lilliefors: sample[2] is nan");
  const double inf_at_1[3] = {0.1, INFINITY, 0.2};
  CHECK(std::string(ks_2samp(vdt::Span(some, 3), vdt::Span(inf_at_1, 3)).status().message()) ==
        "ks_2samp (second sample): sample[1] is inf");
  const double flat_nan[3] = {2.0, 2.0, NAN};  // zero spread would also be wrong; NaN is the root cause
  CHECK(ks_normal_fitted(vdt::Span(flat_nan, 3), 0).status().code() == vdt::Errc::not_finite);

  // The report: no paths is no sigma_VLM; mismatched shapes and non-finite inputs named.
  ResidualReport<6> report;
  ResidualReport<6>::Vector mean;
  ResidualReport<6>::Matrix cov;
  vdt::Status st = report.sigma_vlm(mean, cov);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "residual report: sigma_VLM needs at least 2 paths, got 0");
  double vlm[12], gt[12] = {};
  vdt::PhiloxStream(21).fill_normal(vlm, 12);
  REQUIRE(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).is_ok());
  CHECK(std::string(report.sigma_vlm(mean, cov).message()) == "residual report: sigma_VLM needs at least 2 paths, got 1");
  CHECK(std::string(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 0)).message()) ==
        "residual report: path 1 has 12 VLM and 0 ground-truth values, expected 12 (6 waypoints x "
        "2)");
  CHECK(std::string(
            report.add_path(vdt::Span(vlm, 12), vdt::Span(static_cast<const double*>(nullptr), 12))
                .message()) == "residual report: path 1: a null ground-truth pointer");
  gt[4] = -INFINITY;
  CHECK(std::string(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).message()) ==
        "residual report: path 1 waypoint 2 x: the ground-truth value is -inf");
  gt[4] = -1.7e308;
  vlm[4] = 1.7e308;
  CHECK(std::string(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).message())
            .find("residual report: path 1 waypoint 2 x: the residual ") == 0);
  gt[4] = 0;
  vdt::PhiloxStream(22).fill_normal(vlm, 12);
  REQUIRE(report.add_path(vdt::Span(vlm, 12), vdt::Span(gt, 12)).is_ok());
  REQUIRE(report.sigma_vlm(mean, cov).is_ok());
  CHECK(mean == report.residual_mean());
  CHECK(cov == report.residual_covariance());
}
