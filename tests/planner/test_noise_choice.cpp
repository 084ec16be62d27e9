// The planner's noise rule (planner/noise_choice.hpp): the rule on both sides of its threshold,
// its printed line, the residual transform into the planner's state against an explicit matrix
// product, the sigma_VLM files the real vdt_ks_report writes (ctest fixture planner_noise_files)
// and every malformed one, and the draws of PolicyNoise.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/npy.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/planner/noise_choice.hpp"
#include "vdt/stats/report.hpp"

namespace vp = vdt::planner;
namespace vio = vdt::io;
namespace vd = vdt::diffusion;
using vdt::Errc;
using vdt::Span;

namespace {

constexpr std::size_t kW = 6, kD = 2 * kW;

bool contains(const vdt::Status& st, const char* text) { return std::string(st.message()).find(text) != std::string::npos; }

// A symmetric positive definite [d x d] covariance with correlations between waypoints.
std::vector<double> example_cov(std::size_t d, std::uint64_t seed) {
  std::vector<double> g(d * d), c(d * d, 0.0);
  vdt::PhiloxStream(seed).fill_normal(g.data(), g.size());
  for (std::size_t i = 0; i < d; ++i) {
    for (std::size_t j = 0; j < d; ++j) {
      for (std::size_t k = 0; k < d; ++k) c[i * d + j] += g[i * d + k] * g[j * d + k] / static_cast<double>(d);
    }
    c[i * d + i] += 0.5;
  }
  for (std::size_t i = 0; i < d; ++i) {  // exact symmetry (the products above can differ in rounding)
    for (std::size_t j = 0; j < i; ++j) c[j * d + i] = c[i * d + j];
  }
  return c;
}

// The explicit state map M = D A [d x d] (A the first difference per coordinate for deltas, the
// identity for absolute; D = diag(1 / std)), built as a matrix, not by the header's index formula.
std::vector<double> state_map(std::size_t d, vp::PathRepr repr, const double std_xy[2]) {
  std::vector<double> m(d * d, 0.0);
  for (std::size_t i = 0; i < d; ++i) {
    m[i * d + i] = 1.0 / std_xy[i % 2];
    if (repr == vp::PathRepr::deltas && i >= 2) m[i * d + i - 2] = -1.0 / std_xy[i % 2];
  }
  return m;
}

// M S M^T by three loops.
std::vector<double> sandwich(const std::vector<double>& m, const std::vector<double>& s, std::size_t d) {
  std::vector<double> ms(d * d, 0.0), out(d * d, 0.0);
  for (std::size_t i = 0; i < d; ++i)
    for (std::size_t j = 0; j < d; ++j)
      for (std::size_t k = 0; k < d; ++k) ms[i * d + j] += m[i * d + k] * s[k * d + j];
  for (std::size_t i = 0; i < d; ++i)
    for (std::size_t j = 0; j < d; ++j)
      for (std::size_t k = 0; k < d; ++k) out[i * d + j] += ms[i * d + k] * m[j * d + k];
  return out;
}

// ---- in-memory sigma_VLM files, through the library's writer --------------------------------

struct Meta {
  std::string key, value;
};

struct FileSpec {
  std::vector<double> mean, cov, residuals;
  std::vector<std::size_t> mean_shape, cov_shape, residuals_shape;
  bool f32_mean = false, with_mean = true, with_cov = true;
  std::vector<Meta> meta;

  void set(const std::string& key, const std::string& value) {
    for (Meta& m : meta) {
      if (m.key == key) {
        m.value = value;
        return;
      }
    }
    meta.push_back({key, value});
  }
  void drop(const std::string& key) {
    meta.erase(std::remove_if(meta.begin(), meta.end(), [&](const Meta& m) { return m.key == key; }), meta.end());
  }
};

// A consistent file: n = 6, `paths` residual rows from one stream, their exact moments, and the
// count keys vdt_ks_report writes (pass_both of paths given).
FileSpec good_spec(std::size_t paths = 40, std::size_t pass_both = 36, bool residuals = true) {
  FileSpec s;
  std::vector<double> rows(paths * kD);
  vdt::PhiloxStream(11).fill_normal(rows.data(), rows.size());
  s.mean.assign(kD, 0.0);
  for (std::size_t p = 0; p < paths; ++p)
    for (std::size_t i = 0; i < kD; ++i) s.mean[i] += rows[p * kD + i] / static_cast<double>(paths);
  s.cov.assign(kD * kD, 0.0);
  for (std::size_t p = 0; p < paths; ++p)
    for (std::size_t i = 0; i < kD; ++i)
      for (std::size_t j = 0; j < kD; ++j)
        s.cov[i * kD + j] += (rows[p * kD + i] - s.mean[i]) * (rows[p * kD + j] - s.mean[j]) / static_cast<double>(paths - 1);
  for (std::size_t i = 0; i < kD; ++i)
    for (std::size_t j = 0; j < i; ++j) s.cov[j * kD + i] = s.cov[i * kD + j];
  if (residuals) {
    s.residuals = rows;
    s.residuals_shape = {paths, kD};
  }
  s.mean_shape = {kD};
  s.cov_shape = {kD, kD};
  s.meta = {{"paths", std::to_string(paths)},
            {"waypoints", "6"},
            {"layout", "x0,y0,x1,y1,..."},
            {"alpha", "0.05"},
            {"lilliefors_pass_both", std::to_string(pass_both)},
            {"lilliefors_pass_x", std::to_string(pass_both + 1 <= paths ? pass_both + 1 : pass_both)},
            {"lilliefors_pass_y", std::to_string(pass_both)},
            {"paper_pass_both", std::to_string(paths)},
            {"untestable_x", "0"},
            {"untestable_y", "1"},
            {"noise_rule_version", "1"}};
  if (pass_both == paths) s.set("untestable_y", "0");
  return s;
}

vio::TensorInfo tensor(const char* name, const void* data, vio::DType dt, const std::vector<std::size_t>& shape) {
  vio::TensorInfo t;
  t.name = name;
  t.dtype = dt;
  t.rank = shape.size();
  std::uint64_t n = 1;
  for (std::size_t d = 0; d < shape.size(); ++d) {
    t.shape[d] = shape[d];
    n *= shape[d];
  }
  t.data = data;
  t.nbytes = n * vio::dtype_size(dt);
  return t;
}

std::vector<unsigned char> write(const FileSpec& s) {
  std::vector<float> mean32(s.mean.begin(), s.mean.end());
  std::vector<vio::TensorInfo> ts;
  if (s.with_mean) {
    ts.push_back(s.f32_mean ? tensor("residual_mean", mean32.data(), vio::DType::f32, s.mean_shape)
                            : tensor("residual_mean", s.mean.data(), vio::DType::f64, s.mean_shape));
  }
  if (s.with_cov) ts.push_back(tensor("residual_cov", s.cov.data(), vio::DType::f64, s.cov_shape));
  if (!s.residuals_shape.empty()) ts.push_back(tensor("residuals", s.residuals.data(), vio::DType::f64, s.residuals_shape));
  std::vector<vio::MetadataEntry> meta;
  for (const Meta& m : s.meta) meta.push_back({m.key, m.value});
  const std::uint64_t size = vio::safetensors_size(ts.data(), ts.size(), meta.data(), meta.size());
  std::vector<unsigned char> bytes(static_cast<std::size_t>(size));
  std::size_t written = 0;
  const vdt::Status st = vio::write_safetensors(bytes.data(), bytes.size(), &written, ts.data(), ts.size(), meta.data(),
                                                meta.size());
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  return bytes;
}

// Opens bytes (kept alive by the caller) and reads them as a sigma_VLM file.
struct Opened {
  std::vector<unsigned char> bytes;
  vio::SafetensorsArchive<8> archive;
  vdt::Status open_status;
  explicit Opened(std::vector<unsigned char> b) : bytes(std::move(b)) { open_status = archive.open(bytes.data(), bytes.size()); }
};

// The views in `out` dangle after the return: callers read only its counts and sizes.
vdt::Status read(const FileSpec& spec, vp::SigmaVlm& out) {
  Opened f(write(spec));
  REQUIRE(f.open_status.is_ok());
  return vp::read_sigma_vlm(f.archive.file(), out);
}

}  // namespace

// ---- the rule -------------------------------------------------------------------------------------

TEST_CASE("the rule: Lilliefors pass_both / paths >= threshold -> fitted Gaussian, else bootstrap") {
  vp::SigmaVlm f;
  f.dim = kD;
  f.waypoints = kW;
  f.paths = 1000;
  f.has_counts = true;
  f.alpha = 0.05;
  std::vector<double> rows(2 * kD, 0.0);
  f.residuals = rows;
  // 850 / 1000 is exactly the default threshold 0.85: ">=" takes the Gaussian; one path fewer does not.
  f.lilliefors_pass_both = 850;
  auto at = vp::choose_noise(f);
  REQUIRE(at.has_value());
  CHECK(at->kind == vp::NoiseKind::fitted_gaussian);
  CHECK(at->pass_fraction == 0.85);
  CHECK(at->threshold == 0.85);
  CHECK(at->from_counts);
  f.lilliefors_pass_both = 849;
  auto below = vp::choose_noise(f);
  REQUIRE(below.has_value());
  CHECK(below->kind == vp::NoiseKind::bootstrap);
  // The threshold is the caller's: 0.849 takes the Gaussian again.
  CHECK(vp::choose_noise(f, 0.849)->kind == vp::NoiseKind::fitted_gaussian);
  // The expected rate under exact normality: both coordinates pass with probability (1 - alpha)^2.
  CHECK(below->expected_under_normality == doctest::Approx(0.9025).epsilon(1e-15));
  f.alpha = 0.1;
  CHECK(vp::choose_noise(f)->expected_under_normality == doctest::Approx(0.81).epsilon(1e-15));
  CHECK(vp::choose_noise(f)->alpha == 0.1);
  // A threshold outside [0, 1] is refused by name.
  for (double bad : {-0.1, 1.5, std::nan("")}) {
    const auto r = vp::choose_noise(f, bad);
    REQUIRE_FALSE(r.has_value());
    CHECK(r.status().code() == Errc::invalid_argument);
    CHECK(contains(r.status(), "threshold"));
  }
  // The bootstrap without residual vectors: an error that names --residuals-out.
  f.residuals = {};
  const auto none = vp::choose_noise(f);
  REQUIRE_FALSE(none.has_value());
  CHECK(none.status().code() == Errc::invalid_argument);
  CHECK(contains(none.status(), "--residuals-out"));
  CHECK(contains(none.status(), "Lilliefors passes 0.849 of 1000 paths (< 0.85): the bootstrap"));
  // The Gaussian needs no residual vectors.
  f.lilliefors_pass_both = 900;
  CHECK(vp::choose_noise(f).has_value());
  // No counts (a file from before the rule): the Gaussian, and the line says so.
  f.has_counts = false;
  const auto legacy = vp::choose_noise(f);
  REQUIRE(legacy.has_value());
  CHECK(legacy->kind == vp::NoiseKind::fitted_gaussian);
  CHECK_FALSE(legacy->from_counts);
}

TEST_CASE("the rule on a ResidualReport: its Lilliefors totals, untestable paths counted as not passing") {
  vdt::stats::ResidualReport<6> report;
  std::vector<double> gt(kD, 0.0), vlm(kD);
  vdt::PhiloxStream rng(5);
  // 60 Gaussian paths, 10 with one far outlier in x (Lilliefors rejects them: the outlier gives
  // D about 0.4 at n = 6, p < 0.01), 5 with a constant y (untestable).
  for (int k = 0; k < 75; ++k) {
    rng.fill_normal(vlm.data(), vlm.size());
    if (k >= 60 && k < 70) vlm[10] = 40;
    if (k >= 70)
      for (std::size_t w = 0; w < kW; ++w) vlm[2 * w + 1] = 0.25;
    REQUIRE(report.add_path(Span<const double>(vlm), Span<const double>(gt)).is_ok());
  }
  const auto& t = report.totals();
  REQUIRE(t.untestable_y == 5);
  const auto c = vp::choose_noise(report);
  REQUIRE(c.has_value());
  CHECK(c->paths == 75);
  CHECK(c->pass_both == t.lilliefors.pass_both);
  CHECK(c->pass_fraction == static_cast<double>(t.lilliefors.pass_both) / 75.0);
  CHECK(c->untestable_y == 5);
  // At most the 60 Gaussian paths pass: 80 % < 85 %.
  CHECK(t.lilliefors.pass_both <= 60);
  CHECK(c->kind == vp::NoiseKind::bootstrap);
  CHECK(vp::choose_noise(report, 0.5)->kind == vp::NoiseKind::fitted_gaussian);
  // The alpha given is printed and sets the expected rate.
  CHECK(vp::choose_noise(report, 0.85, 0.01)->expected_under_normality == doctest::Approx(0.99 * 0.99));
  CHECK(vp::choose_noise(report, 0.85, 1.0).status().code() == Errc::invalid_argument);
  vdt::stats::ResidualReport<6> empty;
  CHECK(vp::choose_noise(empty).status().code() == Errc::invalid_argument);
}

TEST_CASE("describe(): one line with the decision, the measured and expected rate and the rule") {
  vp::NoiseChoice c;
  c.kind = vp::NoiseKind::fitted_gaussian;
  c.from_counts = true;
  c.paths = 111384;
  c.pass_both = 99800;
  c.pass_fraction = 99800.0 / 111384.0;  // 0.895999...
  c.alpha = 0.05;
  c.expected_under_normality = 0.9025;   // 90.25 % rounds half away from zero (std::llround) to 90.3 %
  c.threshold = 0.85;
  c.untestable_y = 2;
  char line[400];
  const std::size_t n = c.describe(line, sizeof line);
  const std::string want =
      "noise model: fitted Gaussian (sigma_VLM) - Lilliefors at alpha 0.05 does not reject normality for 89.6 % of "
      "111,384 paths (expected 90.3 % if exactly normal; untestable x 0, y 2); rule: >= 85.0 % -> Gaussian, else "
      "bootstrap";
  CHECK(std::string(line) == want);
  CHECK(n == want.size());
  c.kind = vp::NoiseKind::bootstrap;
  c.paths = 999;
  c.describe(line, sizeof line);
  CHECK(std::string(line).rfind("noise model: bootstrap (resampled residuals) - ", 0) == 0);
  CHECK(std::string(line).find(" of 999 paths ") != std::string::npos);
  c.from_counts = false;
  c.kind = vp::NoiseKind::fitted_gaussian;
  c.describe(line, sizeof line);
  CHECK(std::string(line) ==
        "noise model: fitted Gaussian (sigma_VLM) - no test counts in the sigma_VLM file: Gaussian by default "
        "(rule: Lilliefors pass rate >= 85.0 % -> Gaussian, else bootstrap; vdt_ks_report --sigma-out writes the "
        "counts)");
  // A short buffer is cut with "..." and stays terminated.
  char small[24];
  CHECK(c.describe(small, sizeof small) == sizeof small - 1);
  CHECK(std::string(small) == "noise model: fitted ...");
}

// ---- the state transform ----------------------------------------------------------------------------

TEST_CASE("residual_to_state: n = 2 by hand, and n = 6 against the explicit D A S A^T D") {
  // n = 2, layout (x0, y0, x1, y1), deltas (x0, y0, x1 - x0, y1 - y0), std (2, 0.5):
  //   var(x1 - x0) = S[2,2] - 2 S[0,2] + S[0,0] = 4 - 2 + 1 = 3, / 2^2 = 0.75
  //   cov(x0, x1 - x0) = S[0,2] - S[0,0] = 1 - 1 = 0
  //   cov(y0, y1 - y0) = S[1,3] - S[1,1] = 0.5 - 2 = -1.5, / 0.5^2 = -6
  //   cov(x1 - x0, y1 - y0) = S[2,3] - S[2,1] - S[0,3] + S[0,1] = 0.2 - 0 - 0 + 0.1 = 0.3, / (2 * 0.5) = 0.3
  const double s[16] = {1, 0.1, 1, 0,  //
                        0.1, 2, 0, 0.5,  //
                        1, 0, 4, 0.2,  //
                        0, 0.5, 0.2, 3};
  const double mu[4] = {1, 2, 4, 3};
  const double sd[2] = {2, 0.5};
  double m[4], c[16];
  REQUIRE(vp::residual_to_state(Span<const double>(mu, 4), Span<const double>(s, 16), vp::PathRepr::deltas,
                                Span<const double>(sd, 2), Span<double>(m, 4), Span<double>(c, 16))
              .is_ok());
  CHECK(m[0] == 0.5);   // 1 / 2
  CHECK(m[1] == 4.0);   // 2 / 0.5
  CHECK(m[2] == 1.5);   // (4 - 1) / 2
  CHECK(m[3] == 2.0);   // (3 - 2) / 0.5
  CHECK(c[2 * 4 + 2] == 0.75);
  CHECK(c[0 * 4 + 2] == 0.0);
  CHECK(c[1 * 4 + 3] == -6.0);
  CHECK(c[3 * 4 + 1] == -6.0);
  CHECK(c[2 * 4 + 3] == doctest::Approx(0.3).epsilon(1e-15));
  CHECK(c[0] == 0.25);  // 1 / 2^2
  // var(y1 - y0) = 3 - 1 + 2 = 4, / 0.25 = 16
  CHECK(c[15] == 16.0);

  // n = 6, both representations, against the explicit product (float path_std too).
  const std::vector<double> cov = example_cov(kD, 3);
  std::vector<double> mean(kD);
  vdt::PhiloxStream(4).fill_normal(mean.data(), mean.size());
  const double std_xy[2] = {1.7, 0.3};
  const float std_f[2] = {1.7f, 0.3f};
  for (vp::PathRepr repr : {vp::PathRepr::deltas, vp::PathRepr::absolute}) {
    const std::vector<double> mm = state_map(kD, repr, std_xy);
    const std::vector<double> want = sandwich(mm, cov, kD);
    std::vector<double> got_m(kD), got_c(kD * kD);
    REQUIRE(vp::residual_to_state(Span<const double>(mean), Span<const double>(cov), repr, Span<const double>(std_xy, 2),
                                  Span<double>(got_m), Span<double>(got_c))
                .is_ok());
    for (std::size_t i = 0; i < kD; ++i) {
      double wm = 0;
      for (std::size_t k = 0; k < kD; ++k) wm += mm[i * kD + k] * mean[k];
      // Tolerance: the two computations sum at most four products in different orders: a few ulp.
      CHECK(got_m[i] == doctest::Approx(wm).epsilon(1e-14));
      for (std::size_t j = 0; j < kD; ++j) CHECK(got_c[i * kD + j] == doctest::Approx(want[i * kD + j]).epsilon(1e-13).scale(1));
    }
    // float path_std: the same map with the float values widened.
    const double std_fd[2] = {static_cast<double>(std_f[0]), static_cast<double>(std_f[1])};
    const std::vector<double> want_f = sandwich(state_map(kD, repr, std_fd), cov, kD);
    REQUIRE(vp::residual_to_state(Span<const double>(mean), Span<const double>(cov), repr, Span<const float>(std_f, 2),
                                  Span<double>(got_m), Span<double>(got_c))
                .is_ok());
    CHECK(got_c[5 * kD + 7] == doctest::Approx(want_f[5 * kD + 7]).epsilon(1e-13).scale(1));
  }
  // A random-walk residual (r_j = e_0 + .. + e_j per coordinate, the realistic shape) cancels almost
  // completely under deltas; the state covariance must still be exactly symmetric, bit for bit
  // (FittedGaussianNoise::fit refuses an asymmetric one), and fit must take it.
  {
    std::vector<double> walk(kD * kD, 0.0);
    const double step_var[kD] = {0.021, 0.013, 0.034, 0.017, 0.026, 0.011, 0.029, 0.019, 0.023, 0.015, 0.031, 0.012};
    for (std::size_t i = 0; i < kD; ++i) {
      for (std::size_t j = i % 2; j < kD; j += 2) {  // cov(r_i, r_j) = sum of the shared steps' variances
        for (std::size_t k = i % 2; k <= std::min(i, j); k += 2) walk[i * kD + j] += step_var[k];
      }
    }
    std::vector<double> wm(kD, 0.0), wc(kD * kD);
    REQUIRE(vp::residual_to_state(Span<const double>(wm), Span<const double>(walk), vp::PathRepr::deltas,
                                  Span<const double>(std_xy, 2), Span<double>(mean), Span<double>(wc))
                .is_ok());
    for (std::size_t i = 0; i < kD; ++i) {
      for (std::size_t j = 0; j < kD; ++j) CHECK(wc[i * kD + j] == wc[j * kD + i]);
    }
    vdt::diffusion::FittedGaussianNoise<double, kD> noise(vdt::diffusion::Whitening::centred_scaled);
    CHECK(noise.fit(Span<const double>(mean), Span<const double>(wc)).is_ok());
  }
  // Refusals, by name.
  std::vector<double> om(kD), oc(kD * kD);
  const double bad_sd[2] = {1, 0};
  auto st = vp::residual_to_state(Span<const double>(mean), Span<const double>(cov), vp::PathRepr::deltas,
                                  Span<const double>(bad_sd, 2), Span<double>(om), Span<double>(oc));
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "path_std[1]"));
  st = vp::residual_to_state(Span<const double>(mean), Span<const double>(cov).subspan(0, 143), vp::PathRepr::deltas,
                             Span<const double>(std_xy, 2), Span<double>(om), Span<double>(oc));
  CHECK(st.code() == Errc::shape_mismatch);
  st = vp::residual_to_state(Span<const double>(mean), Span<const double>(cov), vp::PathRepr::deltas,
                             Span<const double>(std_xy, 1), Span<double>(om), Span<double>(oc));
  CHECK(st.code() == Errc::shape_mismatch);
  std::vector<double> alias = cov;
  st = vp::residual_to_state(Span<const double>(mean), Span<const double>(alias), vp::PathRepr::deltas,
                             Span<const double>(std_xy, 2), Span<double>(om), Span<double>(alias));
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "overlap"));
}

TEST_CASE("residuals_to_state: every row is D A r, in place too, and the rows' covariance transforms as sigma_VLM") {
  constexpr std::size_t kRows = 500;
  std::vector<double> rows(kRows * kD);
  vdt::PhiloxStream(21).fill_normal(rows.data(), rows.size());
  const double sd[2] = {2.5, 0.4};
  const std::vector<double> mm = state_map(kD, vp::PathRepr::deltas, sd);
  std::vector<double> out(rows.size());
  REQUIRE(vp::residuals_to_state(Span<const double>(rows), kD, vp::PathRepr::deltas, Span<const double>(sd, 2),
                                 Span<double>(out))
              .is_ok());
  for (std::size_t p = 0; p < kRows; p += 37) {
    for (std::size_t i = 0; i < kD; ++i) {
      double w = 0;
      for (std::size_t k = 0; k < kD; ++k) w += mm[i * kD + k] * rows[p * kD + k];
      CHECK(out[p * kD + i] == doctest::Approx(w).epsilon(1e-15));  // one subtraction and one product: 1 ulp
    }
  }
  std::vector<double> inplace = rows;
  REQUIRE(vp::residuals_to_state(Span<const double>(inplace), kD, vp::PathRepr::deltas, Span<const double>(sd, 2),
                                 Span<double>(inplace))
              .is_ok());
  CHECK(inplace == out);
  // The sample covariance of the transformed rows equals the transformed sample covariance (the
  // map is linear): the moments path and the residuals path agree.
  std::vector<double> mean(kD, 0.0), cov(kD * kD, 0.0), tmean(kD, 0.0), tcov(kD * kD, 0.0);
  for (std::size_t p = 0; p < kRows; ++p)
    for (std::size_t i = 0; i < kD; ++i) {
      mean[i] += rows[p * kD + i] / kRows;
      tmean[i] += out[p * kD + i] / kRows;
    }
  for (std::size_t p = 0; p < kRows; ++p)
    for (std::size_t i = 0; i < kD; ++i)
      for (std::size_t j = 0; j < kD; ++j) {
        cov[i * kD + j] += (rows[p * kD + i] - mean[i]) * (rows[p * kD + j] - mean[j]) / (kRows - 1);
        tcov[i * kD + j] += (out[p * kD + i] - tmean[i]) * (out[p * kD + j] - tmean[j]) / (kRows - 1);
      }
  for (std::size_t i = 0; i < kD; ++i)
    for (std::size_t j = 0; j < i; ++j) cov[j * kD + i] = cov[i * kD + j];
  std::vector<double> zm(kD), zc(kD * kD);
  REQUIRE(vp::residual_to_state(Span<const double>(mean), Span<const double>(cov), vp::PathRepr::deltas,
                                Span<const double>(sd, 2), Span<double>(zm), Span<double>(zc))
              .is_ok());
  // Tolerance: 500-term sums in two orders of values up to about 40 (2.5^2 x products of
  // normals): the rounding is about 1e-13; 1e-11 absolute bounds it with room, and a wrong entry
  // of the map (a missing term) would be off by O(1).
  for (std::size_t i = 0; i < kD * kD; ++i) CHECK(std::fabs(zc[i] - tcov[i]) < 1e-11);
  for (std::size_t i = 0; i < kD; ++i) CHECK(std::fabs(zm[i] - tmean[i]) < 1e-12);
  // sigma_start_from: sqrt(trace / 2n).
  double trace = 0;
  for (std::size_t i = 0; i < kD; ++i) trace += zc[i * kD + i];
  const auto s0 = vp::sigma_start_from(Span<const double>(zc));
  REQUIRE(s0.has_value());
  CHECK(*s0 == doctest::Approx(std::sqrt(trace / kD)).epsilon(1e-15));
  CHECK(vp::sigma_start_from(Span<const double>(zc).subspan(0, 10)).status().code() == Errc::shape_mismatch);
  std::vector<double> zero(kD * kD, 0.0);
  CHECK(vp::sigma_start_from(Span<const double>(zero)).status().code() == Errc::invalid_argument);
  // Partial overlap is refused; a row count that is not whole is refused.
  CHECK(vp::residuals_to_state(Span<const double>(rows).subspan(0, 24), kD, vp::PathRepr::deltas,
                               Span<const double>(sd, 2), Span<double>(rows).subspan(1, 24))
            .code() == Errc::invalid_argument);
  CHECK(vp::residuals_to_state(Span<const double>(rows).subspan(0, 23), kD, vp::PathRepr::deltas,
                               Span<const double>(sd, 2), Span<double>(out).subspan(0, 23))
            .code() == Errc::shape_mismatch);
}

// ---- the files vdt_ks_report writes ----------------------------------------------------------------

TEST_CASE("read_sigma_vlm on the files the real vdt_ks_report wrote (fixture planner_noise_files)") {
  const std::string dir = std::string(VDT_GENERATED_DIR) + "/planner_noise/";
  auto sigma_buf = vio::FileBuffer::read((dir + "sigma.safetensors").c_str());
  auto resid_buf = vio::FileBuffer::read((dir + "residuals.safetensors").c_str());
  auto vlm_buf = vio::FileBuffer::read((dir + "vlm.npy").c_str());
  auto gt_buf = vio::FileBuffer::read((dir + "gt.npy").c_str());
  REQUIRE_MESSAGE(sigma_buf.has_value(), "run the fixture: ctest -L planner (planner.noise_ks_report)");
  REQUIRE(resid_buf.has_value());
  REQUIRE(vlm_buf.has_value());
  REQUIRE(gt_buf.has_value());
  vio::SafetensorsArchive<4> sa, ra;
  REQUIRE(sa.open(sigma_buf->data(), sigma_buf->size()).is_ok());
  REQUIRE(ra.open(resid_buf->data(), resid_buf->size()).is_ok());
  const auto vlm_t = vio::parse_npy(vlm_buf->data(), vlm_buf->size());
  const auto gt_t = vio::parse_npy(gt_buf->data(), gt_buf->size());
  REQUIRE(vlm_t.has_value());
  REQUIRE(gt_t.has_value());
  const std::size_t paths = static_cast<std::size_t>(vlm_t->shape[0]);
  REQUIRE(vlm_t->shape[1] == kW);
  std::vector<double> vlm(paths * kD), gt(paths * kD);
  REQUIRE(vlm_t->copy_to(vlm.data(), vlm.size()).is_ok());
  REQUIRE(gt_t->copy_to(gt.data(), gt.size()).is_ok());

  vp::SigmaVlm file;
  {
    vdt::testing::AllocationScope scope;  // reading, choosing and fitting allocate nothing
    REQUIRE(vp::read_sigma_vlm(sa.file(), ra.file(), file).is_ok());
    CHECK(scope.counts().total() == 0);
  }
  CHECK(file.waypoints == kW);
  CHECK(file.dim == kD);
  CHECK(file.paths == paths);
  REQUIRE(file.residuals.size() == paths * kD);
  // The residual rows are vlm - gt of the inputs, exactly (both are formed in double).
  for (std::size_t i = 0; i < vlm.size(); ++i) REQUIRE(file.residuals[i] == vlm[i] - gt[i]);
  // The counts are what the library's report counts on the same inputs, at the default alpha.
  vdt::stats::ResidualReport<6> report;
  for (std::size_t p = 0; p < paths; ++p) {
    REQUIRE(report.add_path(Span<const double>(vlm.data() + p * kD, kD), Span<const double>(gt.data() + p * kD, kD)).is_ok());
  }
  const auto& t = report.totals();
  REQUIRE(file.has_counts);
  CHECK(file.noise_rule_version == 1);
  CHECK(file.alpha == 0.05);
  CHECK(file.lilliefors_pass_both == t.lilliefors.pass_both);
  CHECK(file.lilliefors_pass_x == t.lilliefors.pass_x);
  CHECK(file.lilliefors_pass_y == t.lilliefors.pass_y);
  CHECK(file.paper_pass_both == t.paper.pass_both);
  CHECK(file.untestable_x == t.untestable_x);
  CHECK(file.untestable_y == t.untestable_y);
  // sigma_VLM equals the report's (the same Welford pass).
  const auto mean = report.residual_mean();
  const auto cov = report.residual_covariance();
  for (std::size_t i = 0; i < kD; ++i) {
    CHECK(file.residual_mean[i] == mean(static_cast<int>(i)));
    for (std::size_t j = 0; j < kD; ++j) CHECK(file.residual_cov[i * kD + j] == cov(static_cast<int>(i), static_cast<int>(j)));
  }
  // The rule on the file is the rule on the report. The synthetic data (tools/stats_check.py)
  // cubes every 5th path's residuals, so Lilliefors passes about 76 %: the bootstrap.
  const auto from_file = vp::choose_noise(file);
  const auto from_report = vp::choose_noise(report);
  REQUIRE(from_file.has_value());
  REQUIRE(from_report.has_value());
  CHECK(from_file->kind == from_report->kind);
  CHECK(from_file->pass_fraction == from_report->pass_fraction);
  CHECK(from_file->kind == vp::NoiseKind::bootstrap);
  // The bootstrap fitted through the whole chain: every draw is a state residual row, centred and
  // scaled (Whitening::centred_scaled, target 1).
  std::vector<double> storage(file.residuals.size());
  const double sd[2] = {2.0, 0.5};
  vp::PolicyNoise<double, kD> noise(7);
  std::vector<double> draw(kD);
  {
    vdt::testing::AllocationScope scope;
    REQUIRE(noise.fit(*from_file, file, vp::PathRepr::deltas, Span<const double>(sd, 2), Span<double>(storage)).is_ok());
    REQUIRE(noise.fill(Span<double>(draw)).is_ok());
    CHECK(scope.counts().total() == 0);
  }
  CHECK(noise.kind() == vp::NoiseKind::bootstrap);
  // Without the residual file, the bootstrap is an error naming --residuals-out.
  vp::SigmaVlm alone;
  REQUIRE(vp::read_sigma_vlm(sa.file(), alone).is_ok());
  CHECK(alone.residuals.empty());
  const auto refused = vp::choose_noise(alone);
  CHECK(refused.status().code() == Errc::invalid_argument);
  CHECK(contains(refused.status(), "--residuals-out"));
  // sigma_start from the file, in the state: sqrt(trace(D A S A^T D) / 12).
  const auto s0 = vp::sigma_start_from(file, vp::PathRepr::deltas, Span<const double>(sd, 2));
  REQUIRE(s0.has_value());
  std::vector<double> scov(file.residual_cov.begin(), file.residual_cov.end());
  const std::vector<double> zc = sandwich(state_map(kD, vp::PathRepr::deltas, sd), scov, kD);
  double trace = 0;
  for (std::size_t i = 0; i < kD; ++i) trace += zc[i * kD + i];
  CHECK(*s0 == doctest::Approx(std::sqrt(trace / kD)).epsilon(1e-13));
}

TEST_CASE("read_sigma_vlm: a file without counts (before the rule) reads, and the rule takes the Gaussian") {
  FileSpec s = good_spec(40, 36, false);
  for (const char* k : {"alpha", "lilliefors_pass_both", "lilliefors_pass_x", "lilliefors_pass_y", "paper_pass_both",
                        "untestable_x", "untestable_y", "noise_rule_version"}) {
    s.drop(k);
  }
  vp::SigmaVlm f;
  REQUIRE(read(s, f).is_ok());
  CHECK_FALSE(f.has_counts);
  const auto c = vp::choose_noise(f);
  REQUIRE(c.has_value());
  CHECK(c->kind == vp::NoiseKind::fitted_gaussian);
  char line[400];
  c->describe(line, sizeof line);
  CHECK(std::string(line).find("no test counts") != std::string::npos);
  // A good file with counts and residuals in the same file reads them all.
  vp::SigmaVlm g;
  REQUIRE(read(good_spec(), g).is_ok());
  CHECK(g.has_counts);
  CHECK(g.lilliefors_pass_both == 36);
  CHECK(g.untestable_y == 1);
  CHECK(g.residuals.size() == 40 * kD);
}

TEST_CASE("read_sigma_vlm: every malformed file is a named Status") {
  struct Bad {
    const char* what;
    void (*edit)(FileSpec&);
    Errc code;
    const char* text;
  };
  const Bad cases[] = {
      {"no mean", [](FileSpec& s) { s.with_mean = false; }, Errc::invalid_argument, "no tensor 'residual_mean'"},
      {"no cov", [](FileSpec& s) { s.with_cov = false; }, Errc::invalid_argument, "no tensor 'residual_cov'"},
      {"f32 mean", [](FileSpec& s) { s.f32_mean = true; }, Errc::invalid_argument, "'residual_mean' is F32"},
      {"mean rank 2", [](FileSpec& s) { s.mean_shape = {6, 2}; }, Errc::shape_mismatch, "'residual_mean' has rank 2"},
      {"odd mean",
       [](FileSpec& s) {
         s.mean.resize(11);
         s.mean_shape = {11};
       },
       Errc::shape_mismatch, "'residual_mean'"},
      {"cov shape",
       [](FileSpec& s) {
         s.cov.resize(12 * 11);
         s.cov_shape = {12, 11};
       },
       Errc::shape_mismatch, "'residual_cov' has rank 2 shape [12, 11]"},
      {"nan mean", [](FileSpec& s) { s.mean[3] = std::nan(""); }, Errc::not_finite, "residual_mean"},
      {"inf cov", [](FileSpec& s) { s.cov[20] = INFINITY; }, Errc::not_finite, "residual_cov"},
      {"asymmetric", [](FileSpec& s) { s.cov[1] += 0.5; }, Errc::invalid_argument, "not symmetric at [1,0]"},
      {"negative variance", [](FileSpec& s) { s.cov[13] = -1; }, Errc::invalid_argument, "residual_cov[1,1] is -1"},
      {"no paths", [](FileSpec& s) { s.drop("paths"); }, Errc::invalid_argument, "no metadata 'paths'"},
      {"paths 1", [](FileSpec& s) { s.set("paths", "1"); }, Errc::invalid_argument, "at least 2 paths"},
      {"paths text", [](FileSpec& s) { s.set("paths", "40x"); }, Errc::parse_error, "metadata 'paths' is '40x'"},
      {"paths negative", [](FileSpec& s) { s.set("paths", "-40"); }, Errc::parse_error, "not a count"},
      {"paths long", [](FileSpec& s) { s.set("paths", std::string(100, '4')); }, Errc::parse_error, "too long"},
      {"waypoints", [](FileSpec& s) { s.set("waypoints", "5"); }, Errc::shape_mismatch, "metadata waypoints is 5"},
      {"partial counts", [](FileSpec& s) { s.drop("untestable_x"); }, Errc::invalid_argument, "no 'untestable_x'"},
      {"version", [](FileSpec& s) { s.set("noise_rule_version", "2"); }, Errc::unsupported, "noise_rule_version 2"},
      {"alpha 1.5", [](FileSpec& s) { s.set("alpha", "1.5"); }, Errc::invalid_argument, "alpha 1.5"},
      {"alpha nan", [](FileSpec& s) { s.set("alpha", "nan"); }, Errc::parse_error, "not a finite number"},
      {"both > x", [](FileSpec& s) { s.set("lilliefors_pass_x", "30"); }, Errc::invalid_argument, "exceeds lilliefors_pass_x"},
      {"count > paths", [](FileSpec& s) { s.set("paper_pass_both", "41"); }, Errc::invalid_argument,
       "paper_pass_both 41 exceeds paths 40"},
      {"x + untestable > paths", [](FileSpec& s) { s.set("untestable_x", "4"); }, Errc::invalid_argument,
       "plus its untestable paths"},
      {"residual rows", [](FileSpec& s) { s.residuals_shape = {39, 12}; s.residuals.resize(39 * 12); },
       Errc::shape_mismatch, "'residuals' has rank 2 shape [39, 12], expected [paths, 2n] = [40, 12]"},
      {"residual nan", [](FileSpec& s) { s.residuals[100] = std::nan(""); }, Errc::not_finite, "residuals"},
      {"other run", [](FileSpec& s) { s.residuals[5] += 1.0; }, Errc::invalid_argument, "do not belong to this sigma_VLM"},
  };
  for (const Bad& b : cases) {
    CAPTURE(b.what);
    FileSpec s = good_spec();
    b.edit(s);
    vp::SigmaVlm f;
    f.paths = 12345;  // a refused read leaves its output alone
    const vdt::Status st = read(s, f);
    CHECK(st.code() == b.code);
    CHECK_MESSAGE(contains(st, b.text), st.message());
    CHECK(f.paths == 12345);
  }
  // A file whose bytes are not 8-byte aligned in memory cannot be viewed: named, not misread.
  const std::vector<unsigned char> bytes = write(good_spec());
  std::vector<unsigned char> shifted(bytes.size() + 1);
  std::memcpy(shifted.data() + 1, bytes.data(), bytes.size());
  vio::SafetensorsArchive<8> a;
  REQUIRE(a.open(shifted.data() + 1, bytes.size()).is_ok());
  vp::SigmaVlm f;
  const vdt::Status st = vp::read_sigma_vlm(a.file(), f);
  CHECK(st.code() == Errc::unsupported);
  CHECK(contains(st, "aligned"));
  // The residuals file of another run: its paths disagree.
  Opened sigma(write(good_spec(40, 36, false)));
  FileSpec other = good_spec();
  other.with_mean = other.with_cov = false;
  other.meta = {{"paths", "41"}};
  Opened resid(write(other));
  vp::SigmaVlm g;
  const vdt::Status st2 = vp::read_sigma_vlm(sigma.archive.file(), resid.archive.file(), g);
  CHECK(st2.code() == Errc::invalid_argument);
  CHECK(contains(st2, "residuals file: metadata paths is 41"));
  // A residuals file without the tensor.
  FileSpec empty = good_spec(40, 36, false);
  empty.with_cov = false;
  Opened no_rows(write(empty));
  const vdt::Status st3 = vp::read_sigma_vlm(sigma.archive.file(), no_rows.archive.file(), g);
  CHECK(st3.code() == Errc::invalid_argument);
  CHECK(contains(st3, "no tensor 'residuals' (vdt_ks_report --residuals-out writes it)"));
}

// ---- PolicyNoise ---------------------------------------------------------------------------------

TEST_CASE("PolicyNoise: the fitted Gaussian draws the state covariance, the bootstrap draws whitened rows") {
  static_assert(vd::is_noise_source_v<vp::PolicyNoise<float, kD>>, "PolicyNoise is a noise source");
  vp::NoiseChoice gauss, boot;
  gauss.kind = vp::NoiseKind::fitted_gaussian;
  boot.kind = vp::NoiseKind::bootstrap;
  const std::vector<double> cov = example_cov(kD, 9);
  std::vector<double> mean(kD);
  vdt::PhiloxStream(10).fill_normal(mean.data(), mean.size());

  // Fitted: as_fitted, target 1 draws N(mean, cov). The sample covariance over N draws has, per
  // entry, standard error sqrt((S_ii S_jj + S_ij^2) / N); 5 of them bound it (a false alarm
  // about 6e-7 per entry, 78 entries checked).
  constexpr std::size_t N = 40000;
  vp::PolicyNoise<double, kD> g(3);
  REQUIRE(g.fit(gauss, Span<const double>(mean), Span<const double>(cov), {}, vd::Whitening::as_fitted, 1.0).is_ok());
  CHECK(g.kind() == vp::NoiseKind::fitted_gaussian);
  std::vector<double> draws(N * kD);
  REQUIRE(g.fill(Span<double>(draws)).is_ok());
  std::vector<double> sm(kD, 0.0), sc(kD * kD, 0.0);
  for (std::size_t p = 0; p < N; ++p)
    for (std::size_t i = 0; i < kD; ++i) sm[i] += draws[p * kD + i] / N;
  for (std::size_t p = 0; p < N; ++p)
    for (std::size_t i = 0; i < kD; ++i)
      for (std::size_t j = 0; j <= i; ++j) sc[i * kD + j] += (draws[p * kD + i] - sm[i]) * (draws[p * kD + j] - sm[j]) / (N - 1);
  for (std::size_t i = 0; i < kD; ++i) {
    CHECK(std::fabs(sm[i] - mean[i]) < 5 * std::sqrt(cov[i * kD + i] / N));
    for (std::size_t j = 0; j <= i; ++j) {
      const double se = std::sqrt((cov[i * kD + i] * cov[j * kD + j] + cov[i * kD + j] * cov[i * kD + j]) / N);
      CHECK(std::fabs(sc[i * kD + j] - cov[i * kD + j]) < 5 * se);
    }
  }
  // centred_scaled with a target: zero mean, cov * target^2 / s^2, s^2 = trace / 12.
  vp::PolicyNoise<float, kD> gs(4);
  REQUIRE(gs.fit(gauss, Span<const double>(mean), Span<const double>(cov), {}, vd::Whitening::centred_scaled, 0.5).is_ok());
  std::vector<float> fd(N * kD);
  REQUIRE(gs.fill(Span<float>(fd)).is_ok());
  double trace = 0;
  for (std::size_t i = 0; i < kD; ++i) trace += cov[i * kD + i];
  const double k2 = 0.25 / (trace / kD);
  double m0 = 0, v0 = 0;
  for (std::size_t p = 0; p < N; ++p) m0 += static_cast<double>(fd[p * kD]) / N;
  for (std::size_t p = 0; p < N; ++p) v0 += (fd[p * kD] - m0) * (fd[p * kD] - m0) / (N - 1);
  CHECK(std::fabs(m0) < 5 * std::sqrt(cov[0] * k2 / N));
  CHECK(std::fabs(v0 - cov[0] * k2) < 5 * std::sqrt(2.0 / N) * cov[0] * k2);

  // Bootstrap: every draw is one residual row r, as (r - mean_rows) / s * target.
  constexpr std::size_t M = 50;
  std::vector<double> rows(M * kD);
  vdt::PhiloxStream(12).fill_normal(rows.data(), rows.size());
  for (std::size_t p = 0; p < M; ++p) rows[p * kD + 4] = std::pow(rows[p * kD + 4], 3);  // not Gaussian
  std::vector<double> rm(kD, 0.0);
  for (std::size_t p = 0; p < M; ++p)
    for (std::size_t i = 0; i < kD; ++i) rm[i] += rows[p * kD + i] / M;
  double rtrace = 0;
  for (std::size_t p = 0; p < M; ++p)
    for (std::size_t i = 0; i < kD; ++i) rtrace += (rows[p * kD + i] - rm[i]) * (rows[p * kD + i] - rm[i]) / (M - 1);
  const double s = std::sqrt(rtrace / kD), target = 0.7;
  vp::PolicyNoise<double, kD> b(5);
  REQUIRE(b.fit(boot, {}, {}, Span<const double>(rows), vd::Whitening::centred_scaled, target).is_ok());
  CHECK(b.kind() == vp::NoiseKind::bootstrap);
  std::vector<double> one(kD);
  std::vector<int> seen(M, 0);
  for (int rep = 0; rep < 200; ++rep) {
    REQUIRE(b.fill(Span<double>(one)).is_ok());
    int match = -1;
    for (std::size_t p = 0; p < M && match < 0; ++p) {
      bool eq = true;
      // Tolerance: the test's mean and trace sum in another order than RunningMoments: 1e-12.
      for (std::size_t i = 0; i < kD && eq; ++i) eq = std::fabs(one[i] - (rows[p * kD + i] - rm[i]) / s * target) < 1e-12;
      if (eq) match = static_cast<int>(p);
    }
    REQUIRE(match >= 0);
    ++seen[static_cast<std::size_t>(match)];
  }
  // 200 uniform draws from 50 rows: a row is missed with probability (49/50)^200 = 1.8 %, so most are seen.
  CHECK(std::count(seen.begin(), seen.end(), 0) < 10);

  // Refusals.
  vp::PolicyNoise<double, kD> u;
  CHECK(u.fill(Span<double>(one)).code() == Errc::invalid_argument);
  const vdt::Status no_rows = u.fit(boot, Span<const double>(mean), Span<const double>(cov), {});
  CHECK(no_rows.code() == Errc::invalid_argument);
  CHECK(contains(no_rows, "--residuals-out"));
  CHECK_FALSE(u.fitted());
  CHECK(u.fit(gauss, Span<const double>(mean), Span<const double>(cov), {}, vd::Whitening::centred_scaled, 0.0).code() ==
        Errc::invalid_argument);
  std::vector<double> odd(kD + 1);
  REQUIRE(u.fit(gauss, Span<const double>(mean), Span<const double>(cov), {}).is_ok());
  CHECK(u.fill(Span<double>(odd)).code() == Errc::shape_mismatch);  // whole 12-vectors only
  // A file of another dimension.
  vp::SigmaVlm f8;
  REQUIRE(read(good_spec(), f8).is_ok());
  vp::PolicyNoise<double, 8> p8;
  const double sd[2] = {1, 1};
  const vdt::Status dim = p8.fit(gauss, f8, vp::PathRepr::deltas, Span<const double>(sd, 2));
  CHECK(dim.code() == Errc::shape_mismatch);
  CHECK(contains(dim, "12 components"));
}
