// stats' function templates called for float and double samples and the report instantiated,
// in a TU that the header check links (cmake/VdtHeaderCheck.cmake).
#include <vdt/stats.hpp>

template class vdt::stats::ResidualReport<6>;

vdt::Status vdt_instantiate_stats(vdt::Span<const float> xf, vdt::Span<const double> xd) noexcept {
  namespace st = vdt::stats;
  VDT_TRY(st::ks_1samp_norm(xf).status());
  VDT_TRY(st::ks_1samp_norm(xd, 0.0, 2.0).status());
  VDT_TRY(st::ks_1samp(xd, [](double v) { return st::ndtr(v); }).status());
  VDT_TRY(st::ks_normal_fitted(xf, 0).status());
  VDT_TRY(st::lilliefors(xd).status());
  VDT_TRY(st::lilliefors(xf, 1, st::LillieforsPvalue::approx).status());
  VDT_TRY(st::ks_2samp(xd, xd).status());
  VDT_TRY(st::ks_2samp(xf, xf).status());
  const double p = st::kstwo_sf(10, 0.3) + st::kolmogorov(1.0) + st::smirnov(5, 0.2) + st::ndtri(0.3);
  if (!st::normality_not_rejected(p, 0.05)) return vdt::Status(vdt::Errc::invalid_argument, "p ", p);
  st::ResidualReport<6> report;
  VDT_TRY(report.add_path(xf, xf));
  return report.add_path(xd, xd);
}
