// vdt_ks_report: the paper's Table I over VLM path residuals, with the paper's test and the
// Lilliefors test side by side, and the fitted residual distribution sigma_VLM.
//
//   vdt_ks_report --vlm vlm.npy --gt gt.npy --sizes 20235,37812,67113,111384 --sigma-out s.safetensors
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/io.hpp>
#include <vdt/stats.hpp>

namespace {

constexpr const char* kHelp =
    "usage: vdt_ks_report --vlm FILE --gt FILE [--sizes N1,N2,...] [--alpha A]\n"
    "                     [--sigma-out FILE.safetensors]\n"
    "\n"
    "Tests the residual (VLM proposal - ground truth) of every path for normality, x and y\n"
    "separately, with the VDT-Auto paper's test (KS against a normal fitted to the same values,\n"
    "ddof 0) and with Lilliefors (ddof 1). A path passes when x and y both pass (p >= alpha).\n"
    "Prints one row per size in --sizes (the first N paths; default: all paths) and fits sigma_VLM,\n"
    "the mean and covariance of the stacked residual (x0, y0, x1, y1, ...).\n"
    "\n"
    "Inputs, the same shape for --vlm and --gt:\n"
    "  .npy  float64 or float32 array of shape (paths, waypoints, 2), C or Fortran order\n"
    "  .csv  one path per line: x0,y0,x1,y1,... (2 x waypoints numbers)\n"
    "Waypoints: 4 to 16 (the paper uses 6).\n"
    "  --sigma-out  writes residual_mean [2n] and residual_cov [2n, 2n] (F64) as safetensors\n";

struct Paths {
  std::size_t count = 0, waypoints = 0;
  std::vector<double> xy;  // count x waypoints x 2
};

bool read_paths(const char* path, Paths& out) {
  const std::string p(path);
  if (p.size() > 4 && p.substr(p.size() - 4) == ".csv") {
    std::FILE* f = std::fopen(path, "r");
    if (f == nullptr) {
      std::fprintf(stderr, "vdt_ks_report: cannot open '%s'\n", path);
      return false;
    }
    std::string line;
    std::size_t lineno = 0, cols = 0;
    for (int c; (c = std::fgetc(f)) != EOF || !line.empty();) {
      if (c != '\n' && c != EOF) {
        line += static_cast<char>(c);
        continue;
      }
      ++lineno;
      if (!line.empty()) {
        std::size_t n = 0;
        const char* s = line.c_str();
        while (*s != '\0') {
          char* end = nullptr;
          const double v = std::strtod(s, &end);
          if (end == s) {
            std::fprintf(stderr, "vdt_ks_report: %s:%zu: not a number at column %zu\n", path, lineno, n + 1);
            std::fclose(f);
            return false;
          }
          out.xy.push_back(v);
          ++n;
          s = end;
          while (*s == ',' || *s == ' ' || *s == '\r') ++s;
        }
        if (cols == 0) cols = n;
        if (n != cols || n % 2 != 0) {
          std::fprintf(stderr, "vdt_ks_report: %s:%zu: %zu values, expected %zu (x,y per waypoint)\n", path, lineno, n,
                       cols);
          std::fclose(f);
          return false;
        }
        ++out.count;
      }
      line.clear();
      if (c == EOF) break;
    }
    std::fclose(f);
    out.waypoints = cols / 2;
    return true;
  }
  auto file = vdt::io::FileBuffer::read(path);
  if (!file.has_value()) {
    std::fprintf(stderr, "vdt_ks_report: %s\n", file.status().message());
    return false;
  }
  auto t = vdt::io::parse_npy(file->data(), file->size());
  if (!t.has_value()) {
    std::fprintf(stderr, "vdt_ks_report: %s: %s\n", path, t.status().message());
    return false;
  }
  if (t->rank != 3 || t->shape[2] != 2) {
    std::fprintf(stderr, "vdt_ks_report: %s: expected shape (paths, waypoints, 2), got rank %zu\n", path, t->rank);
    return false;
  }
  out.count = static_cast<std::size_t>(t->shape[0]);
  out.waypoints = static_cast<std::size_t>(t->shape[1]);
  out.xy.resize(static_cast<std::size_t>(t->numel()));
  const vdt::Status st = t->copy_to(out.xy.data(), t->numel());
  if (!st.is_ok()) {
    std::fprintf(stderr, "vdt_ks_report: %s: %s\n", path, st.message());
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

template <int N>
int run(const Paths& vlm, const Paths& gt, const std::vector<std::size_t>& sizes, double alpha, const char* sigma_out) {
  vdt::stats::ReportConfig cfg;
  cfg.alpha = alpha;
  vdt::stats::ResidualReport<N, 64> report(cfg);
  const auto t0 = std::chrono::steady_clock::now();
  std::size_t next = 0;
  for (std::size_t k = 0; k < vlm.count; ++k) {
    const double* v = vlm.xy.data() + k * 2 * N;
    const double* g = gt.xy.data() + k * 2 * N;
    const vdt::Status st = report.add_path(v, 2 * N, g, 2 * N);
    if (!st.is_ok()) {
      std::fprintf(stderr, "vdt_ks_report: %s\n", st.message());
      return 1;
    }
    if (next < sizes.size() && k + 1 == sizes[next]) {
      report.snapshot();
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
  if (sigma_out != nullptr) {
    const auto mean = report.residual_mean();
    const auto cov = report.residual_covariance();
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
    ts[1].data = cov.data();  // symmetric, so column-major storage is also C order
    ts[1].nbytes = 4 * N * N * 8;
    const std::string paths = std::to_string(t.paths), wps = std::to_string(N);
    const vdt::io::MetadataEntry meta[] = {{"paths", paths}, {"waypoints", wps}, {"layout", "x0,y0,x1,y1,..."}};
    const vdt::Status st = vdt::io::write_file(sigma_out, [&](vdt::io::FileSink sink) {
      return vdt::io::write_safetensors(sink, ts, 2, meta, 3);
    });
    if (!st.is_ok()) {
      std::fprintf(stderr, "vdt_ks_report: %s\n", st.message());
      return 1;
    }
    std::printf("sigma_VLM (mean and covariance of %d residual components) -> %s\n", 2 * N, sigma_out);
  }
  return 0;
}

template <int N>
int dispatch(int n, const Paths& v, const Paths& g, const std::vector<std::size_t>& s, double a, const char* o) {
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
  const char *vlm_path = nullptr, *gt_path = nullptr, *sigma_out = nullptr;
  std::vector<std::size_t> sizes;
  double alpha = 0.05;
  for (int i = 1; i < argc; i += 2) {  // every flag but --help takes a value
    const std::string_view a = argv[i];
    const char* v = i + 1 < argc ? argv[i + 1] : nullptr;
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    }
    if (v == nullptr) {
      std::fprintf(stderr, "vdt_ks_report: %s needs a value (see --help)\n", argv[i]);
      return 2;
    }
    if (a == "--vlm") vlm_path = v;
    else if (a == "--gt") gt_path = v;
    else if (a == "--sigma-out") sigma_out = v;
    else if (a == "--alpha") alpha = std::strtod(v, nullptr);
    else if (a == "--sizes") {
      for (const char* s = v; *s != '\0';) {
        char* end = nullptr;
        const unsigned long long n = std::strtoull(s, &end, 10);
        if (end == s || n == 0) {
          std::fprintf(stderr, "vdt_ks_report: --sizes takes positive integers, e.g. 100,1000\n");
          return 2;
        }
        sizes.push_back(static_cast<std::size_t>(n));
        s = *end == ',' ? end + 1 : end;
      }
    } else {
      std::fprintf(stderr, "vdt_ks_report: unknown argument '%s' (see --help)\n", argv[i]);
      return 2;
    }
  }
  if (vlm_path == nullptr || gt_path == nullptr) {
    std::fputs(kHelp, stderr);
    return 2;
  }
  Paths vlm, gt;
  if (!read_paths(vlm_path, vlm) || !read_paths(gt_path, gt)) return 1;
  if (vlm.count != gt.count || vlm.waypoints != gt.waypoints) {
    std::fprintf(stderr, "vdt_ks_report: --vlm has %zu paths x %zu waypoints, --gt %zu x %zu\n", vlm.count,
                 vlm.waypoints, gt.count, gt.waypoints);
    return 1;
  }
  if (sizes.empty() || sizes.back() != vlm.count) sizes.push_back(vlm.count);
  for (std::size_t i = 0; i < sizes.size(); ++i) {
    if (sizes[i] > vlm.count || (i > 0 && sizes[i] <= sizes[i - 1])) {
      std::fprintf(stderr, "vdt_ks_report: --sizes must increase and stay within the %zu paths\n", vlm.count);
      return 2;
    }
  }
  return dispatch<4>(static_cast<int>(vlm.waypoints), vlm, gt, sizes, alpha, sigma_out);
}
