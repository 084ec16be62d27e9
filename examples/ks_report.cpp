// vdt_ks_report: the paper's Table I over VLM path residuals, with the paper's test and the
// Lilliefors test side by side, and the fitted residual distribution sigma_VLM.
//
//   vdt_ks_report --vlm vlm.npy --gt gt.npy --sizes 20235,37812,67113,111384 --sigma-out s.safetensors
//                 [--residuals-out r.safetensors]
//
// It also prints the planner's noise-model decision (vdt/planner/noise_choice.hpp): the rule
// that vdt::planner::choose_noise applies to the sigma_VLM file this run writes.
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <vdt/io.hpp>
#include <vdt/planner/noise_choice.hpp>
#include <vdt/stats.hpp>

#include "cli.hpp"

namespace {

constexpr const char* kHelp =
    "usage: vdt_ks_report --vlm FILE --gt FILE [--sizes N1,N2,...] [--alpha A]\n"
    "                     [--sigma-out FILE.safetensors] [--residuals-out FILE.safetensors]\n"
    "\n"
    "Tests the residual (VLM proposal - ground truth) of every path for normality, x and y\n"
    "separately, with the VDT-Auto paper's test (KS against a normal fitted to the same values,\n"
    "ddof 0) and with Lilliefors (ddof 1). A path passes when x and y both pass (p >= alpha).\n"
    "Prints one row per size in --sizes (the first N paths; default: all paths) and fits sigma_VLM,\n"
    "the mean and covariance of the stacked residual (x0, y0, x1, y1, ...). Prints the planner's\n"
    "noise-model decision: the fitted Gaussian when Lilliefors passes >= 85 % of the paths, else\n"
    "the bootstrap (docs/stats.md).\n"
    "\n"
    "Inputs, the same shape for --vlm and --gt:\n"
    "  .npy  float64 or float32 array of shape (paths, waypoints, 2), C or Fortran order\n"
    "  .csv  one path per line: x0,y0,x1,y1,... (2 x waypoints numbers)\n"
    "Waypoints: 4 to 16 (the paper uses 6).\n"
    "Every value must be finite; there must be at least one path.\n"
    "  --sizes      increasing path counts, e.g. 1000,3000 (at most 64 rows, all paths included)\n"
    "  --alpha      the test level, in (0, 1)\n"
    "  --sigma-out  writes residual_mean [2n] and residual_cov [2n, 2n] (F64) as safetensors, with\n"
    "               metadata paths, waypoints, layout and the test counts the noise rule reads\n"
    "               (alpha, lilliefors_pass_{both,x,y}, paper_pass_both, untestable_{x,y},\n"
    "               noise_rule_version); docs/stats.md\n"
    "  --residuals-out  writes residuals [paths, 2n] (F64, x0,y0,x1,y1,... per row) as safetensors,\n"
    "               the vectors the planner's bootstrap noise resamples\n";

// The rows the report holds: --sizes gives at most this many, the total included.
constexpr std::size_t kMaxRows = 64;

struct Paths {
  std::size_t count = 0, waypoints = 0;
  std::vector<double> xy;  // count x waypoints x 2
};

// One path a line, "x0,y0,x1,y1,...": every field one finite number, every line as long as the first.
vdt::Status read_csv(const std::string& path, std::string_view text, Paths& out) {
  std::size_t cols = 0;
  const vdt::Status st = vdt_examples::for_each_line(text, path.c_str(), [&](std::size_t lineno, std::string_view line) {
    if (vdt_examples::trim(line).empty()) return vdt::Status{};
    std::size_t n = 0;
    for (std::string_view rest = line;;) {
      const std::size_t comma = rest.find(',');
      const std::string field(vdt_examples::trim(rest.substr(0, comma)));
      double v = 0;
      if (!vdt_examples::parse_real(field.c_str(), v) || !std::isfinite(v)) {
        return vdt::Status(vdt::Errc::parse_error, path, ":", lineno, ": column ", n + 1, " is not a finite number: '",
                           vdt_examples::printable(field), "'");
      }
      VDT_TRY(vdt_examples::check_buffer(out.xy.size() + 1, path.c_str()));
      out.xy.push_back(v);
      ++n;
      if (comma == std::string_view::npos) break;
      rest.remove_prefix(comma + 1);
    }
    if (cols == 0) cols = n;
    if (n != cols || n % 2 != 0) {
      return vdt::Status(vdt::Errc::shape_mismatch, path, ":", lineno, ": ", n, " values, expected ", cols,
                         " (x,y per waypoint)");
    }
    ++out.count;
    return vdt::Status{};
  });
  out.waypoints = cols / 2;
  return st;
}

// (paths, waypoints, 2) from an .npy, its extents checked before anything is allocated.
vdt::Status read_npy(const std::string& path, const vdt::io::FileBuffer& file, Paths& out) {
  VDT_ASSIGN_OR_RETURN(const vdt::io::TensorInfo t, vdt::io::parse_npy(file.data(), file.size()));
  if (t.rank != 3 || t.shape[2] != 2) {
    return vdt::Status(vdt::Errc::shape_mismatch, path, ": expected shape (paths, waypoints, 2), got rank ", t.rank);
  }
  std::uint64_t n = 0;
  VDT_TRY(vdt::checked_numel(t.shape, t.rank, n, path.c_str()));
  VDT_TRY(vdt_examples::check_buffer(n, path.c_str()));
  out.count = static_cast<std::size_t>(t.shape[0]);  // both bounded by the checks above
  out.waypoints = static_cast<std::size_t>(t.shape[1]);
  out.xy.resize(static_cast<std::size_t>(n));
  return t.copy_to(out.xy.data(), n);
}

bool read_paths(const std::string& path, Paths& out) {
  auto file = vdt::io::FileBuffer::read(path.c_str());
  vdt::Status st = file.status();
  if (st.is_ok()) {
    const bool csv = path.size() > 4 && path.compare(path.size() - 4, 4, ".csv") == 0;
    const std::string_view text(reinterpret_cast<const char*>(file->data()), file->size());
    st = csv ? read_csv(path, text, out) : read_npy(path, *file, out);
  }
  if (st.is_ok() && out.count == 0) st = vdt::Status(vdt::Errc::invalid_argument, path, ": no paths");
  if (st.is_ok() && (out.waypoints < 4 || out.waypoints > 16)) {
    st = vdt::Status(vdt::Errc::unsupported, path, ": ", out.waypoints, " waypoints; 4 to 16 are supported");
  }
  if (st.is_ok()) st = vdt::check_finite(vdt::Span<const double>(out.xy), path.c_str(), 2 * out.waypoints);
  if (!st.is_ok()) {
    char msg[512];
    st.describe(msg, sizeof msg);
    std::fprintf(stderr, "vdt_ks_report: %s\n", msg);
    return false;
  }
  return true;
}

void print_row(const vdt::stats::ReportRow& r) {
  const double n = static_cast<double>(r.paths);
  std::printf("%9zu | %7zu %7zu %7zu %7.2f%% | %7zu %7zu %7zu %7.2f%%\n", r.paths, r.paper.pass_x, r.paper.pass_y,
              r.paper.pass_both, 100.0 * static_cast<double>(r.paper.pass_both) / n, r.lilliefors.pass_x,
              r.lilliefors.pass_y, r.lilliefors.pass_both, 100.0 * static_cast<double>(r.lilliefors.pass_both) / n);
}

// Where the outputs go (nullptr: not written).
struct Outputs {
  const char* sigma = nullptr;
  const char* residuals = nullptr;
};

// A file of F64 tensors with metadata, through the library's writer.
vdt::Status write_tensors(const char* path, vdt::io::TensorInfo* ts, std::size_t n, const vdt::io::MetadataEntry* meta,
                          std::size_t nmeta) {
  return vdt::io::write_file(path, [&](vdt::io::FileSink sink) { return vdt::io::write_safetensors(sink, ts, n, meta, nmeta); });
}

// residuals [paths, 2n] = vlm - gt, the rows the planner's bootstrap resamples.
vdt::Status write_residuals(const char* path, const Paths& vlm, const Paths& gt) {
  std::vector<double> r(vlm.xy.size());
  for (std::size_t i = 0; i < r.size(); ++i) r[i] = vlm.xy[i] - gt.xy[i];  // the report's residual, in double
  vdt::io::TensorInfo t;
  t.name = "residuals";
  t.dtype = vdt::io::DType::f64;
  t.rank = 2;
  t.shape[0] = vlm.count;
  t.shape[1] = 2 * vlm.waypoints;
  t.data = r.data();
  t.nbytes = r.size() * 8;
  const std::string paths = std::to_string(vlm.count), wps = std::to_string(vlm.waypoints);
  const vdt::io::MetadataEntry meta[] = {{"paths", paths}, {"waypoints", wps}, {"layout", "x0,y0,x1,y1,..."}};
  return write_tensors(path, &t, 1, meta, 3);
}

template <int N>
int run(const Paths& vlm, const Paths& gt, const std::vector<std::size_t>& sizes, double alpha, const Outputs& out) {
  vdt::stats::ReportConfig cfg;
  cfg.alpha = alpha;
  vdt::stats::ResidualReport<N, kMaxRows> report(cfg);
  const auto t0 = std::chrono::steady_clock::now();
  std::size_t next = 0;
  for (std::size_t k = 0; k < vlm.count; ++k) {
    const double* v = vlm.xy.data() + k * 2 * N;
    const double* g = gt.xy.data() + k * 2 * N;
    const vdt::Status st = report.add_path(vdt::Span(v, 2 * N), vdt::Span(g, 2 * N));
    if (!st.is_ok()) {
      std::fprintf(stderr, "vdt_ks_report: %s\n", st.message());
      return 1;
    }
    if (next < sizes.size() && k + 1 == sizes[next]) {
      if (!report.snapshot()) {  // main() bounds the sizes; a dropped row would be a partial table
        std::fprintf(stderr, "vdt_ks_report: more than %zu rows\n", kMaxRows);
        return 1;
      }
      ++next;
    }
    if ((k + 1) % 20000 == 0) std::fprintf(stderr, "\r%zu/%zu paths", k + 1, vlm.count);
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (vlm.count >= 20000) std::fprintf(stderr, "\r");
  std::printf("Normality of the VLM residuals, %d waypoints, alpha = %g (pass = p >= alpha, x and y)\n", N, alpha);
  std::printf("%9s | %-40s | %-40s\n", "", "paper: KS, normal fitted (ddof 0)", "Lilliefors (ddof 1, statsmodels table)");
  std::printf("%9s | %7s %7s %7s %8s | %7s %7s %7s %8s\n", "paths", "x", "y", "both", "%", "x", "y", "both", "%");
  for (std::size_t i = 0; i < report.rows(); ++i) print_row(report.row(i));
  const auto& t = report.totals();
  if (t.untestable_x + t.untestable_y > 0) {
    std::printf("untestable (constant residual): x %zu, y %zu\n", t.untestable_x, t.untestable_y);
  }
  std::printf("%zu paths in %.1f ms (%.0f ns per path, both tests, both coordinates)\n", vlm.count, secs * 1e3,
              secs * 1e9 / static_cast<double>(vlm.count));
  // The planner's noise rule on this report (the same decision choose_noise makes on the file).
  if (const auto choice = vdt::planner::choose_noise(report, vdt::planner::kDefaultNoiseThreshold, alpha);
      choice.has_value()) {
    char line[512];
    choice->describe(line, sizeof line);
    std::printf("%s\n", line);
  } else {
    std::printf("noise model: not decided (%s)\n", choice.status().message());
  }
  if (const char* sigma_out = out.sigma; sigma_out != nullptr) {
    typename vdt::stats::ResidualReport<N, kMaxRows>::Vector mean;
    typename vdt::stats::ResidualReport<N, kMaxRows>::Matrix cov;
    if (const vdt::Status fit = report.sigma_vlm(mean, cov); !fit.is_ok()) {  // refuses fewer than 2 paths
      std::fprintf(stderr, "vdt_ks_report: --sigma-out: %s\n", fit.message());
      return 1;
    }
    vdt::io::TensorInfo ts[2];
    ts[0].name = "residual_mean";
    ts[0].dtype = vdt::io::DType::f64;
    ts[0].rank = 1;
    ts[0].shape[0] = 2 * N;
    ts[0].data = mean.data();
    ts[0].nbytes = 2 * N * 8;
    ts[1] = ts[0];
    ts[1].name = "residual_cov";
    ts[1].rank = 2;
    ts[1].shape[1] = 2 * N;
    // C order: Eigen stores column-major, and Welford's m2 is symmetric only up to rounding.
    const Eigen::Matrix<double, 2 * N, 2 * N, Eigen::RowMajor> cov_c = cov;
    ts[1].data = cov_c.data();
    ts[1].nbytes = 4 * N * N * 8;
    // The counts the planner's noise rule reads (vdt/planner/noise_choice.hpp, docs/stats.md);
    // alpha in the shortest form that reads back exactly (std::to_chars).
    char alpha_text[32];
    *std::to_chars(alpha_text, alpha_text + sizeof alpha_text - 1, alpha).ptr = '\0';
    const auto str = [](std::size_t v) { return std::to_string(v); };
    const std::string paths = str(t.paths), wps = std::to_string(N), lb = str(t.lilliefors.pass_both),
                      lx = str(t.lilliefors.pass_x), ly = str(t.lilliefors.pass_y), pb = str(t.paper.pass_both),
                      ux = str(t.untestable_x), uy = str(t.untestable_y),
                      version = std::to_string(vdt::planner::kNoiseRuleVersion);
    const vdt::io::MetadataEntry meta[] = {
        {"paths", paths},       {"waypoints", wps},        {"layout", "x0,y0,x1,y1,..."},
        {"alpha", alpha_text},  {"lilliefors_pass_both", lb}, {"lilliefors_pass_x", lx},
        {"lilliefors_pass_y", ly}, {"paper_pass_both", pb},  {"untestable_x", ux},
        {"untestable_y", uy},   {"noise_rule_version", version}};
    const vdt::Status st = write_tensors(sigma_out, ts, 2, meta, sizeof meta / sizeof meta[0]);
    if (!st.is_ok()) {
      std::fprintf(stderr, "vdt_ks_report: %s\n", st.message());
      return 1;
    }
    std::printf("sigma_VLM (mean and covariance of %d residual components) -> %s\n", 2 * N, sigma_out);
  }
  if (out.residuals != nullptr) {
    if (const vdt::Status st = write_residuals(out.residuals, vlm, gt); !st.is_ok()) {
      std::fprintf(stderr, "vdt_ks_report: %s\n", st.message());
      return 1;
    }
    std::printf("residuals (%zu paths x %d components) -> %s\n", vlm.count, 2 * N, out.residuals);
  }
  return 0;
}

template <int N>
int dispatch(int n, const Paths& v, const Paths& g, const std::vector<std::size_t>& s, double a, const Outputs& o) {
  if constexpr (N > 16) {
    (void)v, (void)g, (void)s, (void)a, (void)o;
    std::fprintf(stderr, "vdt_ks_report: %d waypoints; 4 to 16 are supported\n", n);
    return 1;
  } else {
    return n == N ? run<N>(v, g, s, a, o) : dispatch<N + 1>(n, v, g, s, a, o);
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::string vlm_path, gt_path, sigma_out, residuals_out, sizes_text;
  double alpha = 0.05;
  vdt_examples::Cli cli("vdt_ks_report", kHelp);
  cli.text("--vlm", vlm_path);
  cli.text("--gt", gt_path);
  cli.text("--sigma-out", sigma_out);
  cli.text("--residuals-out", residuals_out);
  cli.text("--sizes", sizes_text);
  cli.real("--alpha", alpha, 0, 1, true, true);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!cli.given("--vlm") || !cli.given("--gt")) return cli.fail("needs --vlm and --gt:", cli.given("--vlm") ? "--gt" : "--vlm");
  if (cli.given("--sigma-out") && sigma_out.empty()) return cli.fail("--sigma-out takes a path, not", sigma_out);
  if (cli.given("--residuals-out") && residuals_out.empty()) {
    return cli.fail("--residuals-out takes a path, not", residuals_out);
  }
  std::vector<std::size_t> sizes;
  for (std::string_view rest = sizes_text; cli.given("--sizes");) {
    const std::size_t comma = rest.find(',');
    const std::string item(rest.substr(0, comma));
    std::uint64_t n = 0;
    if (!vdt_examples::parse_u64(item.c_str(), n) || n == 0 || n > vdt_examples::kMaxBufferElements) {
      return cli.fail("--sizes takes increasing positive integers such as 100,1000, not", sizes_text);
    }
    sizes.push_back(static_cast<std::size_t>(n));
    if (comma == std::string_view::npos) break;
    rest.remove_prefix(comma + 1);
  }
  Paths vlm, gt;
  if (!read_paths(vlm_path, vlm) || !read_paths(gt_path, gt)) return vdt_examples::finish("vdt_ks_report", 1);
  if (vlm.count != gt.count || vlm.waypoints != gt.waypoints) {
    std::fprintf(stderr, "vdt_ks_report: --vlm has %zu paths x %zu waypoints, --gt %zu x %zu\n", vlm.count,
                 vlm.waypoints, gt.count, gt.waypoints);
    return vdt_examples::finish("vdt_ks_report", 1);
  }
  if (sizes.empty() || sizes.back() != vlm.count) sizes.push_back(vlm.count);
  if (sizes.size() > kMaxRows) {
    std::fprintf(stderr, "vdt_ks_report: --sizes asks for %zu rows (the %zu paths included); at most %zu are reported\n",
                 sizes.size(), vlm.count, kMaxRows);
    return 2;
  }
  for (std::size_t i = 0; i < sizes.size(); ++i) {
    if (sizes[i] > vlm.count || (i > 0 && sizes[i] <= sizes[i - 1])) {
      std::fprintf(stderr, "vdt_ks_report: --sizes must increase and stay within the %zu paths\n", vlm.count);
      return 2;
    }
  }
  Outputs outputs;
  outputs.sigma = sigma_out.empty() ? nullptr : sigma_out.c_str();
  outputs.residuals = residuals_out.empty() ? nullptr : residuals_out.c_str();
  const int rc = dispatch<4>(static_cast<int>(vlm.waypoints), vlm, gt, sizes, alpha, outputs);
  return vdt_examples::finish("vdt_ks_report", rc);
}
