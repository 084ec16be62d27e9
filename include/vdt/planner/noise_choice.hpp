// vdt/planner/noise_choice.hpp - the KS statistics composed into the planner: a documented rule
// chooses the policy's noise source from the normality report, and the source is fitted in the
// planner's state (docs/stats.md "The sigma_VLM file and the planner's noise rule").
//
// The rule (version 1):
//   p = Lilliefors pass_both / paths   (a path passes when neither coordinate's normality is rejected
//                                      at alpha; a path with a constant coordinate does not pass)
//   p >= threshold (default 0.85)  -> diffusion::FittedGaussianNoise on sigma_VLM
//   otherwise                      -> diffusion::BootstrapNoise on the residual vectors
// It reads the Lilliefors counts and never the paper's test: KS against a normal fitted to the
// same six values rejects far less often than its nominal alpha, so it would pick the Gaussian for
// almost any data. 0.85, not 0.95: under exact normality a coordinate passes with probability
// 1 - alpha, a path with about (1 - alpha)^2 = 0.9025 at alpha 0.05, so a "95 % of paths" rule
// would reject exactly Gaussian residuals. NoiseChoice::describe() prints the rule, the measured and
// the expected rate and the decision on one line.
//
//   io::SafetensorsArchive<4> a, b;  VDT_TRY(a.open(...sigma...));  VDT_TRY(b.open(...residuals...));
//   planner::SigmaVlm file;  VDT_TRY(planner::read_sigma_vlm(a.file(), b.file(), file));
//   VDT_ASSIGN_OR_RETURN(planner::NoiseChoice choice, planner::choose_noise(file));
//   char line[400];  choice.describe(line, sizeof line);  std::puts(line);
//   planner::PolicyNoise<float, 12> noise(/*seed=*/1);
//   std::vector<double> storage(file.residuals.size());   // the bootstrap views the state residuals
//   VDT_TRY(noise.fit(choice, file, PathRepr::deltas, path_std, storage));   // centred_scaled, 1
//   VDT_ASSIGN_OR_RETURN(double sigma_start, planner::sigma_start_from(file, PathRepr::deltas, path_std));
//   policy.plan_batch(inputs, k, noise, ...);
//
// The residuals are absolute-position residuals r = VLM proposal - ground truth, stacked
// (x0, y0, x1, y1, ...). The planner's state is z = (repr(a) - path_mean) / path_std per
// coordinate, so the state residual is D A r, with A = I (absolute) or the first difference per
// coordinate (deltas: (A r)_j = r_j - r_{j-1}, r_{-1} = 0) and D = diag(1 / path_std); path_mean
// cancels. Its moments are D A mu and D A Sigma A^T D.
//
// Nothing here allocates or throws; every failure is a Status naming the tensor, key or value.
#pragma once

#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>
#include <system_error>
#include <type_traits>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/diffusion/noise.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/planner/config.hpp"
#include "vdt/stats/report.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::planner {

// The noise sources the rule chooses between.
enum class NoiseKind : std::uint8_t { fitted_gaussian, bootstrap };

constexpr std::string_view to_string(NoiseKind k) noexcept {
  return k == NoiseKind::bootstrap ? "bootstrap" : "fitted_gaussian";
}

// The version of the rule and of the sigma_VLM file's count keys (metadata noise_rule_version).
inline constexpr int kNoiseRuleVersion = 1;
inline constexpr double kDefaultNoiseThreshold = 0.85;

// vdt_ks_report's sigma_VLM file (--sigma-out), and optionally its residual vectors
// (--residuals-out), as views into the files' bytes: the file buffers must outlive it.
struct SigmaVlm {
  std::size_t waypoints = 0;         // n
  std::size_t dim = 0;               // 2n
  std::size_t paths = 0;             // paths the moments (and counts) are over, >= 2
  Span<const double> residual_mean;  // [2n]
  Span<const double> residual_cov;   // [2n x 2n] row-major, divided by paths - 1
  Span<const double> residuals;      // [paths x 2n] row-major, or empty (no --residuals-out)
  // The normality counts (metadata); has_counts is false for a file written before the rule.
  bool has_counts = false;
  int noise_rule_version = 0;
  double alpha = 0;
  std::size_t lilliefors_pass_both = 0, lilliefors_pass_x = 0, lilliefors_pass_y = 0;
  std::size_t paper_pass_both = 0, untestable_x = 0, untestable_y = 0;
};

namespace detail {

// The F64 tensor `name` as a view: present, F64, little-endian host order, C order, aligned.
inline Status f64_view(const io::Archive& a, std::string_view name, const char* file, Span<const double>& out,
                       const io::TensorInfo*& info) noexcept {
  info = a.find(name);
  if (info == nullptr) {
    return Status(Errc::invalid_argument, file, ": no tensor '", name, "' (vdt_ks_report ",
                  name == "residuals" ? "--residuals-out" : "--sigma-out", " writes it)");
  }
  if (info->dtype != io::DType::f64) {
    return Status(Errc::invalid_argument, file, ": tensor '", name, "' is ", io::dtype_name(info->dtype),
                  "; the sigma_VLM file holds F64");
  }
  const double* p = info->view<double>();
  if (p == nullptr && info->numel() > 0) {
    return Status(Errc::unsupported, file, ": tensor '", name,
                  "' cannot be viewed as double (not 8-byte aligned in memory, or not in the host's byte order); "
                  "read the file into an aligned buffer (io::FileBuffer is)");
  }
  out = Span<const double>(p, static_cast<std::size_t>(info->numel()));
  return info->check_finite();
}

// A metadata value parsed in full: a decimal unsigned integer, or a finite double.
inline Status meta_text(const io::SafetensorsFile& f, std::string_view key, const char* file, char (&buf)[64],
                        bool& present) noexcept {
  present = f.metadata_value(key, buf, sizeof buf);
  if (!present) {  // absent, or too long for buf: a second probe tells a long value apart
    char probe[1024];
    if (f.metadata_value(key, probe, sizeof probe)) {
      return Status(Errc::parse_error, file, ": metadata '", key, "' is too long for a number");
    }
  }
  return {};
}
inline Status meta_count(const io::SafetensorsFile& f, std::string_view key, const char* file, std::size_t& out,
                         bool& present) noexcept {
  char buf[64];
  VDT_TRY(meta_text(f, key, file, buf, present));
  if (!present) return {};
  const std::string_view t(buf);
  std::uint64_t v = 0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (t.empty() || ec != std::errc() || end != t.data() + t.size() ||
      v > static_cast<std::uint64_t>(static_cast<std::size_t>(-1))) {
    return Status(Errc::parse_error, file, ": metadata '", key, "' is '", t, "', not a count");
  }
  out = static_cast<std::size_t>(v);
  return {};
}
inline Status meta_real(const io::SafetensorsFile& f, std::string_view key, const char* file, double& out,
                        bool& present) noexcept {
  char buf[64];
  VDT_TRY(meta_text(f, key, file, buf, present));
  if (!present) return {};
  const std::string_view t(buf);
  double v = 0;
  const auto [end, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  if (t.empty() || ec != std::errc() || end != t.data() + t.size() || !std::isfinite(v)) {
    return Status(Errc::parse_error, file, ": metadata '", key, "' is '", t, "', not a finite number");
  }
  out = v;
  return {};
}

// The counts one report row holds, checked for consistency (named) and for the rule's version.
inline Status read_counts(const io::SafetensorsFile& f, SigmaVlm& s) noexcept {
  constexpr const char* file = "sigma_VLM file";
  struct Key {
    std::string_view name;
    std::size_t* out;
  };
  const Key keys[] = {{"lilliefors_pass_both", &s.lilliefors_pass_both}, {"lilliefors_pass_x", &s.lilliefors_pass_x},
                      {"lilliefors_pass_y", &s.lilliefors_pass_y},       {"paper_pass_both", &s.paper_pass_both},
                      {"untestable_x", &s.untestable_x},                 {"untestable_y", &s.untestable_y}};
  bool present[8] = {};
  std::size_t version = 0;
  VDT_TRY(meta_real(f, "alpha", file, s.alpha, present[0]));
  VDT_TRY(meta_count(f, "noise_rule_version", file, version, present[1]));
  for (std::size_t i = 0; i < 6; ++i) VDT_TRY(meta_count(f, keys[i].name, file, *keys[i].out, present[2 + i]));
  std::size_t given = 0;
  for (bool p : present) given += p ? 1U : 0U;
  if (given == 0) return {};  // a file from before the rule: no counts
  if (given != 8) {
    const char* names[8] = {"alpha", "noise_rule_version", "lilliefors_pass_both", "lilliefors_pass_x",
                            "lilliefors_pass_y", "paper_pass_both", "untestable_x", "untestable_y"};
    for (std::size_t i = 0; i < 8; ++i) {
      if (!present[i]) {
        return Status(Errc::invalid_argument, file, ": metadata has some test counts but no '", names[i],
                      "' (all of alpha, noise_rule_version, lilliefors_pass_{both,x,y}, paper_pass_both and "
                      "untestable_{x,y} are written together)");
      }
    }
  }
  if (version != static_cast<std::size_t>(kNoiseRuleVersion)) {
    return Status(Errc::unsupported, file, ": noise_rule_version ", version, "; this build reads version ",
                  kNoiseRuleVersion);
  }
  if (!(s.alpha > 0 && s.alpha < 1)) return Status(Errc::invalid_argument, file, ": alpha ", s.alpha, " is outside (0, 1)");
  for (const Key& k : keys) {
    if (*k.out > s.paths) {
      return Status(Errc::invalid_argument, file, ": counts inconsistent: ", k.name, " ", *k.out, " exceeds paths ",
                    s.paths);
    }
  }
  if (s.lilliefors_pass_both > s.lilliefors_pass_x || s.lilliefors_pass_both > s.lilliefors_pass_y) {
    return Status(Errc::invalid_argument, file, ": counts inconsistent: lilliefors_pass_both ", s.lilliefors_pass_both,
                  " exceeds lilliefors_pass_x ", s.lilliefors_pass_x, " or lilliefors_pass_y ", s.lilliefors_pass_y);
  }
  if (s.lilliefors_pass_x + s.untestable_x > s.paths || s.lilliefors_pass_y + s.untestable_y > s.paths) {
    return Status(Errc::invalid_argument, file, ": counts inconsistent: a coordinate's passes (x ", s.lilliefors_pass_x,
                  ", y ", s.lilliefors_pass_y, ") plus its untestable paths (x ", s.untestable_x, ", y ",
                  s.untestable_y, ") exceed paths ", s.paths);
  }
  s.noise_rule_version = kNoiseRuleVersion;
  s.has_counts = true;
  return {};
}

inline Status read_residual_rows(const io::SafetensorsFile& f, const char* file, SigmaVlm& s) noexcept {
  const io::TensorInfo* info = nullptr;
  Span<const double> rows;
  VDT_TRY(f64_view(f.archive, "residuals", file, rows, info));
  if (info->rank != 2 || info->shape[0] != s.paths || info->shape[1] != s.dim) {
    return Status(Errc::shape_mismatch, file, ": tensor 'residuals' has rank ", info->rank, " shape [",
                  info->rank > 0 ? info->shape[0] : 0, ", ", info->rank > 1 ? info->shape[1] : 0,
                  "], expected [paths, 2n] = [", s.paths, ", ", s.dim, "]");
  }
  // The residuals must be the ones the moments were fitted to (the same run of vdt_ks_report):
  // their mean equals residual_mean up to the rounding of two summation orders (Welford's update
  // against this plain sum differ by a few ulp of the largest residual per path, so 1e-9 relative
  // to it is far above rounding and far below any other data set's mean).
  for (std::size_t i = 0; i < s.dim; ++i) {
    double sum = 0, big = 0;
    for (std::size_t p = 0; p < s.paths; ++p) {
      const double v = rows[p * s.dim + i];
      sum += v;
      big = std::fmax(big, std::fabs(v));
    }
    const double mean = sum / static_cast<double>(s.paths);
    if (std::fabs(mean - s.residual_mean[i]) > 1e-9 * big + 1e-300) {
      return Status(Errc::invalid_argument, file, ": residuals do not belong to this sigma_VLM: the mean of component ",
                    i, " is ", mean, " over the rows, residual_mean[", i, "] is ", s.residual_mean[i],
                    " (files from different runs?)");
    }
  }
  s.residuals = rows;
  return {};
}

}  // namespace detail

// Reads the sigma_VLM file: residual_mean [2n] and residual_cov [2n, 2n] (F64, finite, the
// covariance symmetric with a non-negative diagonal), metadata paths >= 2 and waypoints = n, and
// the test counts when present (all of them, consistent; has_counts false when none). A tensor
// `residuals` in the same file is read too (as from --residuals-out).
inline Status read_sigma_vlm(const io::SafetensorsFile& sigma, SigmaVlm& out) noexcept {
  constexpr const char* file = "sigma_VLM file";
  SigmaVlm s;
  const io::TensorInfo* mi = nullptr;
  const io::TensorInfo* ci = nullptr;
  VDT_TRY(detail::f64_view(sigma.archive, "residual_mean", file, s.residual_mean, mi));
  VDT_TRY(detail::f64_view(sigma.archive, "residual_cov", file, s.residual_cov, ci));
  if (mi->rank != 1 || mi->shape[0] < 2 || mi->shape[0] % 2 != 0 || mi->shape[0] > 2 * vlm::Response<>::max_waypoints) {
    return Status(Errc::shape_mismatch, file, ": tensor 'residual_mean' has rank ", mi->rank, " and ",
                  mi->numel(), " values; expected [2n] with n = 1..", vlm::Response<>::max_waypoints, " waypoints");
  }
  s.dim = static_cast<std::size_t>(mi->shape[0]);
  s.waypoints = s.dim / 2;
  if (ci->rank != 2 || ci->shape[0] != s.dim || ci->shape[1] != s.dim) {
    return Status(Errc::shape_mismatch, file, ": tensor 'residual_cov' has rank ", ci->rank, " shape [",
                  ci->rank > 0 ? ci->shape[0] : 0, ", ", ci->rank > 1 ? ci->shape[1] : 0, "], expected [", s.dim, ", ",
                  s.dim, "]");
  }
  for (std::size_t i = 0; i < s.dim; ++i) {
    if (!(s.residual_cov[i * s.dim + i] >= 0)) {
      return Status(Errc::invalid_argument, file, ": residual_cov[", i, ",", i, "] is ", s.residual_cov[i * s.dim + i],
                    "; a variance is not negative");
    }
    for (std::size_t j = 0; j < i; ++j) {
      const double a = s.residual_cov[i * s.dim + j], b = s.residual_cov[j * s.dim + i];
      if (std::fabs(a - b) > 1e-12 * (std::fabs(a) + std::fabs(b))) {
        return Status(Errc::invalid_argument, file, ": residual_cov is not symmetric at [", i, ",", j, "]: ", a,
                      " vs ", b);
      }
    }
  }
  bool present = false;
  VDT_TRY(detail::meta_count(sigma, "paths", file, s.paths, present));
  if (!present) return Status(Errc::invalid_argument, file, ": no metadata 'paths' (vdt_ks_report writes it)");
  if (s.paths < 2) {
    return Status(Errc::invalid_argument, file, ": paths is ", s.paths, "; sigma_VLM needs at least 2 paths");
  }
  std::size_t wps = 0;
  VDT_TRY(detail::meta_count(sigma, "waypoints", file, wps, present));
  if (present && wps != s.waypoints) {
    return Status(Errc::shape_mismatch, file, ": metadata waypoints is ", wps, " but residual_mean holds ", s.dim,
                  " values (", s.waypoints, " waypoints)");
  }
  VDT_TRY(detail::read_counts(sigma, s));
  if (sigma.archive.find("residuals") != nullptr) VDT_TRY(detail::read_residual_rows(sigma, file, s));
  out = s;
  return {};
}

// The sigma_VLM file and the residuals file (--residuals-out) of the same run: its 'residuals'
// [paths, 2n] must match the sigma_VLM file's paths and n, and their mean its residual_mean.
inline Status read_sigma_vlm(const io::SafetensorsFile& sigma, const io::SafetensorsFile& residuals,
                             SigmaVlm& out) noexcept {
  SigmaVlm s;
  VDT_TRY(read_sigma_vlm(sigma, s));
  constexpr const char* file = "residuals file";
  bool present = false;
  std::size_t paths = 0;
  VDT_TRY(detail::meta_count(residuals, "paths", file, paths, present));
  if (present && paths != s.paths) {
    return Status(Errc::invalid_argument, file, ": metadata paths is ", paths, ", the sigma_VLM file's is ", s.paths);
  }
  VDT_TRY(detail::read_residual_rows(residuals, file, s));
  out = s;
  return {};
}

// ---- the rule ----------------------------------------------------------------------------------

struct NoiseChoice {
  NoiseKind kind = NoiseKind::fitted_gaussian;
  bool from_counts = false;               // false: no test counts were given, Gaussian by default
  double pass_fraction = 0;               // Lilliefors pass_both / paths
  double threshold = kDefaultNoiseThreshold;
  double expected_under_normality = 0;    // (1 - alpha)^2, the pass rate of exactly normal residuals
  double alpha = 0;
  std::size_t paths = 0, pass_both = 0, untestable_x = 0, untestable_y = 0;

  // One line: the decision, the measured and the expected rate and the rule; returns the
  // characters written (cut with "..." when capacity is short; 400 bytes always suffice).
  std::size_t describe(char* out, std::size_t capacity) const noexcept {
    vdt::detail::FixedWriter w(out, capacity);
    vdt::detail::format_to(w, "noise model: ",
                           kind == NoiseKind::bootstrap ? "bootstrap (resampled residuals)" : "fitted Gaussian (sigma_VLM)");
    if (!from_counts) {
      vdt::detail::format_to(w, " - no test counts in the sigma_VLM file: Gaussian by default (rule: Lilliefors "
                                "pass rate >= ");
      put_percent(w, threshold);
      vdt::detail::format_to(w, " -> Gaussian, else bootstrap; vdt_ks_report --sigma-out writes the counts)");
      return w.size();
    }
    vdt::detail::format_to(w, " - Lilliefors at alpha ", alpha, " does not reject normality for ");
    put_percent(w, pass_fraction);
    vdt::detail::format_to(w, " of ");
    put_grouped(w, paths);
    vdt::detail::format_to(w, " paths (expected ");
    put_percent(w, expected_under_normality);
    vdt::detail::format_to(w, " if exactly normal; untestable x ", untestable_x, ", y ", untestable_y,
                           "); rule: >= ");
    put_percent(w, threshold);
    vdt::detail::format_to(w, " -> Gaussian, else bootstrap");
    return w.size();
  }

 private:
  // f as a percentage with one decimal ("89.6 %").
  static void put_percent(vdt::detail::FixedWriter& w, double f) noexcept {
    const long long tenths = std::llround(f * 1000.0);
    w.put_signed(tenths / 10);
    w.put('.');
    w.put(static_cast<char>('0' + static_cast<int>(tenths % 10)));
    w.put(std::string_view(" %"));
  }
  // n with thousands separators ("111,384").
  static void put_grouped(vdt::detail::FixedWriter& w, std::size_t n) noexcept {
    char digits[24];
    int k = 0;
    do {
      digits[k++] = static_cast<char>('0' + static_cast<int>(n % 10U));
      n /= 10U;
    } while (n != 0U);
    for (int i = k - 1; i >= 0; --i) {
      w.put(digits[i]);
      if (i > 0 && i % 3 == 0) w.put(',');
    }
  }
};

namespace detail {

inline Status check_threshold(double threshold) noexcept {
  if (std::isnan(threshold) || threshold < 0 || threshold > 1) {
    return Status(Errc::invalid_argument, "noise rule: threshold ", threshold, " is outside [0, 1]");
  }
  return {};
}

inline NoiseChoice decide(std::size_t paths, std::size_t pass_both, std::size_t untestable_x,
                          std::size_t untestable_y, double alpha, double threshold) noexcept {
  NoiseChoice c;
  c.from_counts = true;
  c.paths = paths;
  c.pass_both = pass_both;
  c.untestable_x = untestable_x;
  c.untestable_y = untestable_y;
  c.alpha = alpha;
  c.threshold = threshold;
  c.pass_fraction = static_cast<double>(pass_both) / static_cast<double>(paths);
  c.expected_under_normality = (1 - alpha) * (1 - alpha);
  c.kind = c.pass_fraction >= threshold ? NoiseKind::fitted_gaussian : NoiseKind::bootstrap;
  return c;
}

}  // namespace detail

// The rule on a report. ResidualReport does not expose its config: pass the alpha it was built
// with (ReportConfig::alpha, 0.05 by default); it is printed and gives the expected rate.
template <int W, std::size_t R>
Expected<NoiseChoice> choose_noise(const stats::ResidualReport<W, R>& report,
                                   double threshold = kDefaultNoiseThreshold,
                                   double alpha = stats::ReportConfig{}.alpha) noexcept {
  VDT_TRY(report.status());
  VDT_TRY(detail::check_threshold(threshold));
  if (!(alpha > 0 && alpha < 1)) return Status(Errc::invalid_argument, "noise rule: alpha ", alpha, " is outside (0, 1)");
  const stats::ReportRow& t = report.totals();
  if (t.paths < 2) {
    return Status(Errc::invalid_argument, "noise rule: the report has ", t.paths, " paths; it needs at least 2");
  }
  return detail::decide(t.paths, t.lilliefors.pass_both, t.untestable_x, t.untestable_y, alpha, threshold);
}

// The rule on a sigma_VLM file. Without counts: the Gaussian, and the line says so. When the rule
// picks the bootstrap and the file has no residual vectors: invalid_argument naming --residuals-out.
inline Expected<NoiseChoice> choose_noise(const SigmaVlm& file, double threshold = kDefaultNoiseThreshold) noexcept {
  VDT_TRY(detail::check_threshold(threshold));
  if (file.dim == 0 || file.paths < 2) {
    return Status(Errc::invalid_argument, "noise rule: the sigma_VLM file is empty (read it with read_sigma_vlm)");
  }
  if (!file.has_counts) {
    NoiseChoice c;
    c.threshold = threshold;
    c.paths = file.paths;
    return c;
  }
  const NoiseChoice c = detail::decide(file.paths, file.lilliefors_pass_both, file.untestable_x, file.untestable_y,
                                       file.alpha, threshold);
  if (c.kind == NoiseKind::bootstrap && file.residuals.empty()) {
    return Status(Errc::invalid_argument, "noise rule: Lilliefors passes ", c.pass_fraction, " of ", c.paths,
                  " paths (< ", threshold, "): the bootstrap, which needs the residual vectors; write them with "
                  "vdt_ks_report --residuals-out and read both files");
  }
  return c;
}

// ---- the state transform -----------------------------------------------------------------------

namespace detail {

template <class T>
Status check_path_std(Span<const T> path_std) noexcept {
  if (path_std.size() != 2) {
    return Status(Errc::shape_mismatch, "path_std has ", path_std.size(), " values, expected 2 (x, y)");
  }
  for (std::size_t c = 0; c < 2; ++c) {
    const double v = static_cast<double>(path_std[c]);
    if (!std::isfinite(v) || !(v > 0)) {
      return Status(Errc::invalid_argument, "path_std[", c, "] is ", v, "; it must be finite and positive");
    }
  }
  return {};
}

inline bool overlap(const double* a, std::size_t na, const double* b, std::size_t nb) noexcept {
  if (na == 0 || nb == 0) return false;
  const auto pa = reinterpret_cast<std::uintptr_t>(a), pb = reinterpret_cast<std::uintptr_t>(b);
  return pa < pb + nb * sizeof(double) && pb < pa + na * sizeof(double);
}

}  // namespace detail

// The residual moments (mean [2n], cov [2n x 2n] row-major, absolute positions, x0,y0,x1,y1,...)
// in the planner's state: out_mean = D A mean, out_cov = D A cov A^T D (see the top comment).
// The outputs must not overlap the inputs.
template <class T>
Status residual_to_state(Span<const double> mean, Span<const double> cov, PathRepr repr, Span<const T> path_std,
                         Span<double> out_mean, Span<double> out_cov) noexcept {
  static_assert(std::is_floating_point_v<T>, "residual_to_state: path_std is float or double");
  VDT_TRY(detail::check_path_std(path_std));
  const std::size_t d = mean.size();
  if (d < 2 || d % 2 != 0) return Status(Errc::shape_mismatch, "residual mean has ", d, " values, expected 2n");
  if (cov.size() != d * d) return Status(Errc::shape_mismatch, "residual cov has ", cov.size(), " values, expected ", d, "x", d);
  if (out_mean.size() != d || out_cov.size() != d * d) {
    return Status(Errc::shape_mismatch, "state moments: out_mean has ", out_mean.size(), " and out_cov ",
                  out_cov.size(), " values, expected ", d, " and ", d * d);
  }
  if (detail::overlap(out_mean.data(), d, mean.data(), d) || detail::overlap(out_mean.data(), d, cov.data(), d * d) ||
      detail::overlap(out_cov.data(), d * d, mean.data(), d) || detail::overlap(out_cov.data(), d * d, cov.data(), d * d) ||
      detail::overlap(out_mean.data(), d, out_cov.data(), d * d)) {
    return Status(Errc::invalid_argument, "residual_to_state: the outputs overlap the inputs or each other");
  }
  const bool deltas = repr == PathRepr::deltas;
  // (A x)_i = x_i - x_{i-2} (the same coordinate of the previous waypoint), absent for the first.
  const auto a_mean = [&](std::size_t i) { return mean[i] - (deltas && i >= 2 ? mean[i - 2] : 0.0); };
  const auto c = [&](std::size_t i, std::size_t j) { return cov[i * d + j]; };
  for (std::size_t i = 0; i < d; ++i) {
    const double si = 1.0 / static_cast<double>(path_std[i % 2]);
    out_mean[i] = a_mean(i) * si;
    for (std::size_t j = 0; j < d; ++j) {
      const double sj = 1.0 / static_cast<double>(path_std[j % 2]);
      double v = c(i, j);
      if (deltas) {  // (A cov A^T)_ij = (c_ij + c_{i-2,j-2}) - (c_{i-2,j} + c_{i,j-2})
        // Grouped so that swapping i and j gives the same sums: the result is exactly symmetric
        // (FittedGaussianNoise refuses an asymmetric covariance; subtracting one term at a time
        // left ulp asymmetries where the terms cancel, as for random-walk residuals).
        const double same = v + (i >= 2 && j >= 2 ? c(i - 2, j - 2) : 0.0);
        const double cross = (i >= 2 ? c(i - 2, j) : 0.0) + (j >= 2 ? c(i, j - 2) : 0.0);
        v = same - cross;
      }
      out_cov[i * d + j] = v * (si * sj);
    }
  }
  return {};
}

// The residual vectors [rows x dim] in the planner's state, row by row (D A r). out may be the
// same buffer as residuals (in place) or a disjoint one.
template <class T>
Status residuals_to_state(Span<const double> residuals, std::size_t dim, PathRepr repr, Span<const T> path_std,
                          Span<double> out) noexcept {
  static_assert(std::is_floating_point_v<T>, "residuals_to_state: path_std is float or double");
  VDT_TRY(detail::check_path_std(path_std));
  if (dim < 2 || dim % 2 != 0) return Status(Errc::shape_mismatch, "residual dimension ", dim, " is not 2n");
  if (residuals.size() % dim != 0) {
    return Status(Errc::shape_mismatch, "residuals have ", residuals.size(), " values, not whole ", dim, "-vectors");
  }
  if (out.size() != residuals.size()) {
    return Status(Errc::shape_mismatch, "state residuals: out has ", out.size(), " values, expected ", residuals.size());
  }
  if (out.data() != residuals.data() && detail::overlap(out.data(), out.size(), residuals.data(), residuals.size())) {
    return Status(Errc::invalid_argument, "residuals_to_state: out overlaps residuals without being the same buffer");
  }
  const double s[2] = {1.0 / static_cast<double>(path_std[0]), 1.0 / static_cast<double>(path_std[1])};
  const bool deltas = repr == PathRepr::deltas;
  for (std::size_t p = 0; p < residuals.size(); p += dim) {
    for (std::size_t k = dim; k-- > 0;) {  // from the last component, so that in place reads unscaled values
      const double prev = deltas && k >= 2 ? residuals[p + k - 2] : 0.0;
      out[p + k] = (residuals[p + k] - prev) * s[k % 2];
    }
  }
  return {};
}

// sigma_start from the state covariance: sqrt(trace(cov_z) / 2n), the RMS over the 2n state
// components of the residual standard deviation. Reading: the proposal is the ground truth plus
// a residual; in normalised units that residual is the noise the proposal carries, and an
// isotropic VE noise level with the same total variance is this sigma (it is also the scale s of
// Whitening::centred_scaled).
inline Expected<double> sigma_start_from(Span<const double> cov_z) noexcept {
  std::size_t d = 0;
  while (d * d < cov_z.size()) ++d;
  if (d == 0 || d * d != cov_z.size()) {
    return Status(Errc::shape_mismatch, "sigma_start_from: the covariance has ", cov_z.size(), " values, not d x d");
  }
  double trace = 0;
  for (std::size_t i = 0; i < d; ++i) trace += cov_z[i * d + i];
  if (!std::isfinite(trace) || !(trace > 0)) {
    return Status(Errc::invalid_argument, "sigma_start_from: the covariance's trace is ", trace, "; it must be positive");
  }
  return std::sqrt(trace / static_cast<double>(d));
}

// The same from a sigma_VLM file, transformed to the state first.
template <class T>
Expected<double> sigma_start_from(const SigmaVlm& file, PathRepr repr, Span<const T> path_std) noexcept {
  constexpr std::size_t kMax = 2 * vlm::Response<>::max_waypoints;
  if (file.dim == 0 || file.dim > kMax) return Status(Errc::invalid_argument, "sigma_start_from: the sigma_VLM file is empty");
  double mean[kMax], cov[kMax * kMax];
  VDT_TRY(residual_to_state(file.residual_mean, file.residual_cov, repr, path_std, Span<double>(mean, file.dim),
                            Span<double>(cov, file.dim * file.dim)));
  return sigma_start_from(Span<const double>(cov, file.dim * file.dim));
}

// ---- the policy's noise source -----------------------------------------------------------------

// The noise source the rule chose, as one type Policy::plan / plan_batch take: it holds both
// diffusion::FittedGaussianNoise and diffusion::BootstrapNoise over D = 2n state components and
// fill() draws from the one fit() was told to use. For the policy's re-noising use
// Whitening::centred_scaled with target 1 (the default): zero mean, average variance 1, the
// residuals' correlation kept; the policy multiplies by renoise_sigma.
template <class S, std::size_t D>
class PolicyNoise {
  static_assert(std::is_floating_point_v<S>, "PolicyNoise<S, D>: S is float or double");
  static_assert(D >= 2 && D % 2 == 0, "PolicyNoise<S, D>: D = 2 x waypoints state components");

 public:
  using scalar_type = S;
  static constexpr std::size_t dimension = D;

  explicit PolicyNoise(std::uint64_t seed = 0, std::uint64_t stream = 0) noexcept
      : gauss_(diffusion::Whitening::centred_scaled, seed, stream),
        boot_(diffusion::Whitening::centred_scaled, seed, stream) {}

  // Fits the chosen source on the state moments (Gaussian) or the state residuals [rows x D]
  // (bootstrap; viewed, not copied: they must outlive this object).
  Status fit(const NoiseChoice& choice, Span<const double> mean_z, Span<const double> cov_z,
             Span<const double> residuals_z, diffusion::Whitening whitening = diffusion::Whitening::centred_scaled,
             double target_sigma = 1.0) noexcept {
    fitted_ = false;
    if (!std::isfinite(target_sigma) || !(target_sigma > 0)) {
      return Status(Errc::invalid_argument, "PolicyNoise: target_sigma ", target_sigma, " must be finite and positive");
    }
    kind_ = choice.kind;
    if (kind_ == NoiseKind::fitted_gaussian) {
      gauss_.set_whitening(whitening, target_sigma);
      VDT_TRY(gauss_.fit(mean_z, cov_z));
    } else {
      if (residuals_z.empty()) {
        return Status(Errc::invalid_argument,
                      "PolicyNoise: the rule chose the bootstrap, which resamples the residual vectors, and none "
                      "were given (vdt_ks_report --residuals-out writes them)");
      }
      boot_.set_whitening(whitening, target_sigma);
      VDT_TRY(boot_.fit(residuals_z));
    }
    fitted_ = true;
    return {};
  }

  // The whole chain from a sigma_VLM file: the moments (or the residuals, into residual_storage
  // [paths x D], which must outlive this object) transformed to the state, then fit().
  template <class T>
  Status fit(const NoiseChoice& choice, const SigmaVlm& file, PathRepr repr, Span<const T> path_std,
             Span<double> residual_storage = {}, diffusion::Whitening whitening = diffusion::Whitening::centred_scaled,
             double target_sigma = 1.0) noexcept {
    fitted_ = false;
    if (file.dim != D) {
      return Status(Errc::shape_mismatch, "PolicyNoise<", D, ">: the sigma_VLM file has ", file.dim,
                    " components (", file.waypoints, " waypoints)");
    }
    if (choice.kind == NoiseKind::bootstrap) {
      if (file.residuals.empty()) {
        return Status(Errc::invalid_argument,
                      "PolicyNoise: the rule chose the bootstrap, and the sigma_VLM file has no residual vectors "
                      "(vdt_ks_report --residuals-out writes them)");
      }
      VDT_TRY(residuals_to_state(file.residuals, D, repr, path_std, residual_storage));
      return fit(choice, {}, {}, Span<const double>(residual_storage.data(), residual_storage.size()), whitening,
                 target_sigma);
    }
    double mean[D], cov[D * D];
    VDT_TRY(residual_to_state(file.residual_mean, file.residual_cov, repr, path_std, Span<double>(mean, D),
                              Span<double>(cov, D * D)));
    return fit(choice, Span<const double>(mean, D), Span<const double>(cov, D * D), {}, whitening, target_sigma);
  }

  Status fill(Span<S> out) noexcept {
    if (!fitted_) return Status(Errc::invalid_argument, "PolicyNoise: fit() has not succeeded");
    return kind_ == NoiseKind::fitted_gaussian ? gauss_.fill(out) : boot_.fill(out);
  }

  NoiseKind kind() const noexcept { return kind_; }
  bool fitted() const noexcept { return fitted_; }
  const diffusion::FittedGaussianNoise<S, D>& gaussian() const noexcept { return gauss_; }
  const diffusion::BootstrapNoise<S, D>& bootstrap() const noexcept { return boot_; }

 private:
  diffusion::FittedGaussianNoise<S, D> gauss_;
  diffusion::BootstrapNoise<S, D> boot_;
  NoiseKind kind_ = NoiseKind::fitted_gaussian;
  bool fitted_ = false;
};

static_assert(diffusion::is_noise_source_v<PolicyNoise<float, 12>> && diffusion::is_noise_source_v<PolicyNoise<double, 12>>,
              "PolicyNoise is a noise source (diffusion/noise.hpp)");

}  // namespace vdt::planner
