// The paper's Table I report over 111,384 synthetic 6-waypoint paths x 2 coordinates (both
// tests), on the data tools/stats_check.py writes; its Python peers (scipy's kstest loop,
// statsmodels' lilliefors loop, a vectorised numpy statistic) are timed by the same script.
#include <cstdlib>
#include <string>
#include <vector>

#include <catch2/catch.hpp>
#include <vdt/io.hpp>
#include <vdt/stats.hpp>

namespace {
std::vector<double> load(const std::string& path, std::size_t& paths) {
  auto f = vdt::io::FileBuffer::read(path.c_str());
  REQUIRE(f.has_value());
  auto t = vdt::io::parse_npy(f->data(), f->size());
  REQUIRE(t.has_value());
  REQUIRE(t->rank == 3);
  paths = static_cast<std::size_t>(t->shape[0]);
  std::vector<double> v(static_cast<std::size_t>(t->numel()));
  REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
  return v;
}
}  // namespace

TEST_CASE("Table I report, 6 waypoints", "[stats][report]") {
  const char* env = std::getenv("VDT_REPORT_DATA");
  const std::string dir = env != nullptr ? env : ".";
  std::size_t n_vlm = 0, n_gt = 0;
  const auto vlm = load(dir + "/vlm.npy", n_vlm);
  const auto gt = load(dir + "/gt.npy", n_gt);
  REQUIRE(n_vlm == n_gt);
  auto run = [&](bool paper, bool lil) {
    vdt::stats::ResidualReport<6> report;
    std::size_t passed = 0;
    for (std::size_t k = 0; k < n_vlm; ++k) {
      if (paper && lil) {
        (void)report.add_path(vdt::Span(vlm.data() + 12 * k, 12),
                              vdt::Span(gt.data() + 12 * k, 12));
        continue;
      }
      for (int c = 0; c < 2; ++c) {
        double x[6];
        for (int w = 0; w < 6; ++w) x[w] = vlm[12 * k + 2 * w + c] - gt[12 * k + 2 * w + c];
        if (paper) passed += vdt::stats::ks_normal_fitted(vdt::Span(x, 6), 0)->pvalue >= 0.05;
        if (lil) passed += vdt::stats::lilliefors(vdt::Span(x, 6))->pvalue >= 0.05;
      }
    }
    return paper && lil ? report.totals().lilliefors.pass_both : passed;
  };
  BENCHMARK("vdt report, both tests (" + std::to_string(n_vlm) + " paths)") { return run(true, true); };
  BENCHMARK("vdt paper's test only") { return run(true, false); };
  BENCHMARK("vdt lilliefors only") { return run(false, true); };
}
