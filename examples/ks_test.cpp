// vdt_ks_test: a one-sample Kolmogorov-Smirnov test of stdin against a normal distribution,
// with the flags of scipy.stats.kstest(x, 'norm', args=(loc, scale), alternative, method).
//
//   seq 1 20 | awk '{print sin($1)}' | vdt_ks_test --scale 0.7
//   vdt_ks_test --fit lilliefors < residuals.txt
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/stats.hpp>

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
    "  --fit lilliefors  the Lilliefors test (statsmodels' table; ddof 1 unless --ddof)\n";

bool parse_double(const char* s, double& out) {
  if (s == nullptr) return false;
  errno = 0;
  char* end = nullptr;
  out = std::strtod(s, &end);
  return errno == 0 && end != s && *end == '\0';
}

}  // namespace

int main(int argc, char** argv) {
  double loc = 0, scale = 1, alpha = 0.05;
  int ddof = -1;
  std::string alt = "two-sided", method = "auto", fit;
  for (int i = 1; i < argc; i += 2) {  // every flag but --help takes a value
    const std::string_view a = argv[i];
    const char* v = i + 1 < argc ? argv[i + 1] : nullptr;
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    }
    double num = 0;
    if ((a == "--loc" || a == "--scale" || a == "--alpha" || a == "--ddof") && !parse_double(v, num)) {
      std::fprintf(stderr, "vdt_ks_test: %s needs a number (see --help)\n", argv[i]);
      return 2;
    }
    if (a == "--loc") loc = num;
    else if (a == "--scale") scale = num;
    else if (a == "--alpha") alpha = num;
    else if (a == "--ddof") ddof = static_cast<int>(num);
    else if (a == "--alternative" && v != nullptr) alt = v;
    else if (a == "--method" && v != nullptr) method = v;
    else if (a == "--fit" && v != nullptr) fit = v;
    else {
      std::fprintf(stderr, "vdt_ks_test: unknown or incomplete argument '%s' (see --help)\n", argv[i]);
      return 2;
    }
  }
  using namespace vdt::stats;
  const Alternative alternative = alt == "less" ? Alternative::less : alt == "greater" ? Alternative::greater : Alternative::two_sided;
  if (alt != "two-sided" && alt != "less" && alt != "greater") {
    std::fprintf(stderr, "vdt_ks_test: unknown alternative '%s'\n", alt.c_str());
    return 2;
  }
  const KsMethod m = method == "exact" ? KsMethod::exact : method == "asymp" ? KsMethod::asymp
                     : method == "approx" ? KsMethod::approx : KsMethod::automatic;
  if (method != "auto" && method != "exact" && method != "asymp" && method != "approx") {
    std::fprintf(stderr, "vdt_ks_test: unknown method '%s'\n", method.c_str());
    return 2;
  }
  if (!fit.empty() && fit != "plain" && fit != "lilliefors") {
    std::fprintf(stderr, "vdt_ks_test: --fit is plain or lilliefors, not '%s'\n", fit.c_str());
    return 2;
  }
  if (!(scale > 0)) {
    std::fprintf(stderr, "vdt_ks_test: --scale must be positive\n");
    return 2;
  }

  std::vector<double> x;
  char line[256];
  for (std::size_t lineno = 1; std::fgets(line, sizeof line, stdin) != nullptr; ++lineno) {
    std::string s(line);
    while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
    if (s.empty()) continue;
    double v = 0;
    if (!parse_double(s.c_str(), v)) {
      std::fprintf(stderr, "vdt_ks_test: line %zu is not a number: '%s'\n", lineno, s.c_str());
      return 1;
    }
    x.push_back(v);
  }
  std::vector<double> scratch(x.size());
  vdt::Status st;
  KsResult r;
  if (fit == "lilliefors") {
    const auto l = lilliefors(x.data(), x.size(), ddof < 0 ? 1 : ddof, LillieforsPvalue::table, scratch.data());
    st = l.status();
    if (l.has_value()) r.statistic = l->statistic, r.pvalue = l->pvalue;
  } else if (fit == "plain") {
    const auto k = ks_normal_fitted(x.data(), x.size(), ddof < 0 ? 0 : ddof, m, scratch.data());
    st = k.status();
    if (k.has_value()) r = *k;
  } else {
    const auto k = ks_1samp(x.data(), x.size(), [&](double v) { return ndtr((v - loc) / scale); }, alternative, m,
                            scratch.data());
    st = k.status();
    if (k.has_value()) r = *k;
  }
  if (!st.is_ok()) {
    char msg[256];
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
  return 0;
}
