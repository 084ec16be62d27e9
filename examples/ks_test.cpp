// vdt_ks_test: a one-sample Kolmogorov-Smirnov test of stdin against a normal distribution,
// with the flags of scipy.stats.kstest(x, 'norm', args=(loc, scale), alternative, method).
//
//   seq 1 20 | awk '{print sin($1)}' | vdt_ks_test --scale 0.7
//   vdt_ks_test --fit lilliefors < residuals.txt
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/stats.hpp>

#include "cli.hpp"

namespace {

constexpr const char* kHelp =
    "usage: vdt_ks_test [--loc L] [--scale S] [--alternative two-sided|less|greater]\n"
    "                   [--method auto|exact|asymp|approx] [--fit plain|lilliefors] [--ddof D]\n"
    "\n"
    "Reads one number per line on stdin and tests it against a normal distribution, as\n"
    "scipy.stats.kstest(x, 'norm', args=(loc, scale), alternative=..., method=...) does.\n"
    "Prints one JSON object: statistic, pvalue, statistic_location, statistic_sign, n and the\n"
    "decision normality_not_rejected (p >= --alpha, default 0.05).\n"
    "\n"
    "  --loc, --scale  the normal's mean and standard deviation (default 0 and 1)\n"
    "  --fit plain     estimate loc and scale from the sample (ddof 0 unless --ddof) and use the\n"
    "                  plain KS p-value, as the VDT-Auto paper does (far too lenient)\n"
    "  --fit lilliefors  the Lilliefors test (statsmodels' table; ddof 1 unless --ddof)\n"
    "  --alpha A       the level of the decision, in (0, 1)\n"
    "--loc, --scale and --alternative are only used without --fit, --ddof only with it, and\n"
    "--method not with --fit lilliefors. Lines may be of any length; a line holding anything\n"
    "but one number (or a NUL byte) is an error naming the line.\n";

}  // namespace

int main(int argc, char** argv) {
  double loc = 0, scale = 1, alpha = 0.05;
  int ddof = -1;
  std::string alt = "two-sided", method = "auto", fit;
  vdt_examples::Cli cli("vdt_ks_test", kHelp);
  cli.real("--loc", loc);
  cli.real("--scale", scale, 0, HUGE_VAL, true);
  cli.real("--alpha", alpha, 0, 1, true, true);
  cli.integer("--ddof", ddof, 0, 1000000);
  cli.choice("--alternative", alt, "two-sided|less|greater");
  cli.choice("--method", method, "auto|exact|asymp|approx");
  cli.choice("--fit", fit, "plain|lilliefors");
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  for (const int rc : {cli.only_with("--loc|--scale|--alternative", fit.empty(), "without --fit (--fit estimates the normal)"),
                       cli.only_with("--ddof", !fit.empty(), "with --fit"),
                       cli.only_with("--method", fit != "lilliefors", "for the KS p-value (not with --fit lilliefors)")}) {
    if (rc != vdt_examples::Cli::kGoOn) return rc;
  }
  using namespace vdt::stats;
  const Alternative alternative = alt == "less" ? Alternative::less : alt == "greater" ? Alternative::greater : Alternative::two_sided;
  const KsMethod m = method == "exact" ? KsMethod::exact : method == "asymp" ? KsMethod::asymp
                     : method == "approx" ? KsMethod::approx : KsMethod::automatic;

  // One number a line; blank lines are skipped. nan and inf are numbers here: the test reports them.
  std::vector<double> x;
  std::string input;
  vdt::Status st = vdt_examples::read_all(stdin, "standard input", input);
  if (st.is_ok()) st = vdt_examples::for_each_line(input, "standard input", [&](std::size_t lineno, std::string_view raw) {
    const std::string s(vdt_examples::trim(raw));
    if (s.empty()) return vdt::Status{};
    double v = 0;
    if (!vdt_examples::parse_real(s.c_str(), v)) {
      return vdt::Status(vdt::Errc::parse_error, "line ", lineno, " is not a number: '", vdt_examples::printable(s), "'");
    }
    VDT_TRY(vdt_examples::check_buffer(x.size() + 1, "standard input"));
    x.push_back(v);
    return vdt::Status{};
  });
  std::vector<double> scratch(x.size());
  KsResult r;
  if (!st.is_ok()) {
    // the input's error is reported below
  } else if (fit == "lilliefors") {
    const auto l = lilliefors(vdt::Span(x.data(), x.size()), ddof < 0 ? 1 : ddof,
                              LillieforsPvalue::table, vdt::Span<double>(scratch));
    st = l.status();
    if (l.has_value()) r.statistic = l->statistic, r.pvalue = l->pvalue;
  } else if (fit == "plain") {
    const auto k = ks_normal_fitted(vdt::Span(x.data(), x.size()), ddof < 0 ? 0 : ddof, m,
                                    vdt::Span<double>(scratch));
    st = k.status();
    if (k.has_value()) r = *k;
  } else {
    const auto k = ks_1samp_norm(vdt::Span(x.data(), x.size()), loc, scale, alternative, m,
                                 vdt::Span<double>(scratch));
    st = k.status();
    if (k.has_value()) r = *k;
  }
  if (st.is_ok() && !(std::isfinite(r.statistic) && std::isfinite(r.pvalue))) {
    st = vdt::Status(vdt::Errc::not_finite, "the test gave statistic ", r.statistic, " and p-value ", r.pvalue);
  }
  if (!st.is_ok()) {
    char msg[512];
    st.describe(msg, sizeof msg);
    std::fprintf(stderr, "vdt_ks_test: %s\n", msg);
    return 1;
  }
  std::printf("{\"statistic\": %.17g, \"pvalue\": %.17g, ", r.statistic, r.pvalue);
  if (fit != "lilliefors") {
    std::printf("\"statistic_location\": %.17g, \"statistic_sign\": %d, ", r.statistic_location, r.statistic_sign);
  }
  std::printf("\"n\": %zu, \"normality_not_rejected\": %s}\n", x.size(),
              normality_not_rejected(r.pvalue, alpha) ? "true" : "false");
  return vdt_examples::finish("vdt_ks_test", 0);
}
