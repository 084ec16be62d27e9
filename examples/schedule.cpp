// vdt_schedule: print a scheduler's timesteps, alphas and sigmas, and denoise a 2-D toy
// distribution from each noise source into an SVG.
//
//   vdt_schedule --scheduler ddim --steps 10 --config timestep_spacing=trailing
//   vdt_schedule --scheduler ei --sigmas karras --steps 20 --demo ring --svg ring.svg
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iterator>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <vdt/diffusion.hpp>
#include <vdt/io/file.hpp>
#include <vdt/io/npy.hpp>
#include <vdt/io/safetensors.hpp>

#include "cli.hpp"

namespace {

namespace vd = vdt::diffusion;

constexpr const char* kHelp =
    "usage: vdt_schedule [--scheduler ddim|dpm|ei] [--steps N] [--config KEY=VALUE,...]\n"
    "                    [--sigmas vp|karras|log_uniform] [--sigma-min S] [--sigma-max S] [--order 1|2]\n"
    "                    [--demo ring|moons] [--samples N] [--seed S] [--eta E] [--svg FILE]\n"
    "                    [--sigma-vlm FILE.safetensors] [--noise FILE.npy] [--check]\n"
    "\n"
    "Prints the scheduler's inference steps: index, timestep, alphas_cumprod at it, and the\n"
    "VE sigma sqrt((1 - acp) / acp) that the step starts from.\n"
    "  --scheduler   ddim (diffusers DDIMScheduler), dpm (DPMSolverMultistepScheduler,\n"
    "                dpmsolver++), ei (the paper's exponential integrator, VE form; default)\n"
    "  --config      diffusers config fields, e.g. prediction_type=v_prediction,timestep_spacing=trailing\n"
    "  --sigmas      for ei: the VP schedule's VE sigmas at DDIM-leading timesteps (vp), Karras\n"
    "                (rho 7), or log-uniform, between --sigma-min and --sigma-max (0.002, 80)\n"
    "  --order       for ei: 1 (the paper's update) or 2 (DPM-Solver++ 2M; default)\n"
    "With --sigmas vp, --config takes only the schedule's fields (num_train_timesteps, beta_*,\n"
    "rescale_betas_zero_snr, steps_offset, timestep_spacing); the demo's model answers in the\n"
    "scheduler's prediction_type.\n"
    "\n"
    "With --demo, draws --samples starting points (default 400) from each noise source and\n"
    "denoises them with the exact denoiser of the toy data set (the posterior mean over its\n"
    "points), then prints how many land on the data and writes an SVG with one panel per source:\n"
    "  gaussian   N(0, I) from vdt's Philox stream (--seed)\n"
    "  empirical  a fitted correlated sigma_VLM (or the first waypoint's 2x2 block of\n"
    "             residual_mean/residual_cov from --sigma-vlm, as vdt_ks_report --sigma-out\n"
    "             writes), whitened by scale\n"
    "  bootstrap  resampled heavy-tailed residual vectors, whitened by scale\n"
    "  fixed      a replayed buffer: --noise FILE.npy (float64, at least 2 x samples values),\n"
    "             or a buffer drawn once from the Gaussian source\n"
    "  --check    exit with status 1 unless every source puts 90% of its samples on the data\n"
    "Progress goes to stderr. --steps is 1 to 1000, --eta (ddim only) in [0, 1]; flags that the\n"
    "chosen scheduler or mode does not use are refused. A schedule the scheduler refuses (a bad\n"
    "--config value, say) is a usage error.\n";

constexpr std::size_t kMaxSteps = 1000;
constexpr std::size_t kDims = 2;

// ---- the toy data set and its exact denoiser -------------------------------------------------------

struct Toy {
  std::vector<double> points;  // [count x 2]
  double scale = 1;            // the data's typical radius, for the "on the data" test

  static Toy make(const std::string& kind, std::size_t count) {
    Toy t;
    const double pi = 3.141592653589793;
    for (std::size_t i = 0; i < count; ++i) {
      const double u = static_cast<double>(i) / static_cast<double>(count);
      if (kind == "ring") {
        t.points.push_back(std::cos(2 * pi * u));
        t.points.push_back(std::sin(2 * pi * u));
      } else {  // two moons
        const double a = pi * (2 * u - static_cast<double>(i % 2));
        const bool upper = i % 2 == 0;
        t.points.push_back(upper ? std::cos(a) - 0.5 : 0.5 - std::cos(a));
        t.points.push_back(upper ? std::sin(a) - 0.25 : 0.25 - std::sin(a));
      }
    }
    return t;
  }

  // D(x, sigma) = sum_j w_j y_j, w_j proportional to exp(-|x - y_j|^2 / (2 sigma^2)).
  void denoise(const double* x, double sigma, double* d) const {
    const std::size_t n = points.size() / 2;
    double best = INFINITY;
    for (std::size_t j = 0; j < n; ++j) best = std::fmin(best, dist2(x, j));
    double w_sum = 0, d0 = 0, d1 = 0;
    for (std::size_t j = 0; j < n; ++j) {
      const double w = std::exp(-(dist2(x, j) - best) / (2 * sigma * sigma));
      w_sum += w;
      d0 += w * points[2 * j];
      d1 += w * points[2 * j + 1];
    }
    d[0] = d0 / w_sum;
    d[1] = d1 / w_sum;
  }
  double dist2(const double* x, std::size_t j) const {
    const double a = x[0] - points[2 * j], b = x[1] - points[2 * j + 1];
    return a * a + b * b;
  }
  double distance_to_data(const double* x) const {
    double best = INFINITY;
    for (std::size_t j = 0; j < points.size() / 2; ++j) best = std::fmin(best, dist2(x, j));
    return std::sqrt(best);
  }
};

// ---- schedulers ----------------------------------------------------------------------------------

struct Options {
  std::string scheduler = "ei", sigmas = "karras", config, demo, svg, sigma_vlm, noise_file;
  int steps = 20, order = 2, samples = 400;
  double sigma_min = 0.002, sigma_max = 80, eta = 0;
  std::uint64_t seed = 0;
  bool check = false;
};

// The alphas_cumprod entry of a timestep (negative ones count from the end, as in numpy), or an
// error when the schedule has no such entry.
vdt::Status acp_at(vdt::Span<const float> acp, double t, double& a) {
  const double i = t < 0 ? t + static_cast<double>(acp.size()) : t;
  if (!(i >= 0 && i < static_cast<double>(acp.size()))) {
    return vdt::Status(vdt::Errc::out_of_range, "timestep ", t, " is outside the ", acp.size(), " entries of alphas_cumprod");
  }
  a = static_cast<double>(acp[static_cast<std::size_t>(i)]);
  return {};
}

// Prints "index timestep acp sigma" rows for the VP schedulers.
vdt::Status print_vp(vdt::Span<const int> timesteps, vdt::Span<const float> acp) {
  std::printf("%5s %9s %16s %16s\n", "step", "timestep", "alphas_cumprod", "sigma");
  for (std::size_t i = 0; i < timesteps.size(); ++i) {
    double a = 0;
    VDT_TRY(acp_at(acp, timesteps[i], a));
    std::printf("%5zu %9d %16.9g %16.9g\n", i, timesteps[i], a, std::sqrt((1 - a) / a));
  }
  return {};
}

// The VP schedulers take a model of their --config prediction_type; this wraps the toy's
// denoiser (VE) as one: epsilon, the sample x0 itself, or v = sqrt(a) eps - sqrt(1 - a) x0.
struct VpModel {
  const Toy* toy;
  vdt::Span<const float> acp;
  vd::PredictionType kind;
  vdt::Status operator()(vdt::Span<const double> x, const vd::Step<double>& step, vdt::Span<double> out) const {
    double a = 0;
    VDT_TRY(acp_at(acp, step.model_time, a));
    const double sigma = std::sqrt((1 - a) / a);
    for (std::size_t k = 0; k < x.size(); k += 2) {
      const double ve[2] = {x[k] / std::sqrt(a), x[k + 1] / std::sqrt(a)};
      double d[2];
      toy->denoise(ve, sigma, d);
      for (std::size_t j = 0; j < 2; ++j) {
        const double eps = (x[k + j] - std::sqrt(a) * d[j]) / std::sqrt(1 - a);
        out[k + j] = kind == vd::PredictionType::sample         ? d[j]
                     : kind == vd::PredictionType::v_prediction ? std::sqrt(a) * eps - std::sqrt(1 - a) * d[j]
                                                                : eps;
      }
    }
    return {};
  }
};

struct VeModel {
  const Toy* toy;
  // The step says its VE sigma, after set_vp too (where the model time is the timestep).
  vdt::Status operator()(vdt::Span<const double> x, const vd::Step<double>& step, vdt::Span<double> d) const {
    toy->denoise(x.data(), step.sigma, d.data());
    return {};
  }
};

// One sample: x holds the noise drawn from the source; the scheduler turns it into a data point.
struct Runner {
  Options opt;
  vd::Ddim<double, kDims, kMaxSteps> ddim;
  vd::DpmSolverMultistep<double, kDims, kMaxSteps> dpm;
  vd::ExponentialIntegrator<double, kDims, kMaxSteps> ei;

  vdt::Status setup() {
    if (opt.scheduler == "ddim") {
      vd::DdimConfig c;
      c.clip_sample = false;  // the toy's data is not in [-1, 1]-normalised image space
      VDT_TRY(vd::set_fields(c, opt.config));
      VDT_TRY(ddim.configure(c));
      return ddim.set_timesteps(opt.steps);
    }
    if (opt.scheduler == "dpm") {
      vd::DpmSolverMultistepConfig c;
      VDT_TRY(vd::set_fields(c, opt.config));
      VDT_TRY(dpm.configure(c));
      return dpm.set_timesteps(opt.steps);
    }
    if (opt.scheduler != "ei") return vdt::Status(vdt::Errc::invalid_argument, "unknown --scheduler '", opt.scheduler, "'");
    VDT_ASSIGN_OR_RETURN(const vd::IntegratorOrder order, vd::integrator_order(opt.order));
    VDT_TRY(ei.set_order(order));
    if (opt.sigmas == "karras") return ei.set_karras(opt.steps, opt.sigma_min, opt.sigma_max);
    if (opt.sigmas == "log_uniform") return ei.set_log_uniform(opt.steps, opt.sigma_min, opt.sigma_max);
    if (opt.sigmas != "vp") return vdt::Status(vdt::Errc::invalid_argument, "unknown --sigmas '", opt.sigmas, "'");
    // A VP-trained model driven in VE form: the DDIM (leading) timesteps of the --config schedule.
    vd::DdimConfig c;
    VDT_TRY(vd::set_fields(c, opt.config));
    VDT_TRY(ddim.configure(c));
    VDT_TRY(ddim.set_timesteps(opt.steps));
    return ei.set_vp(ddim.schedule(), ddim.timesteps());
  }

  vdt::Status print() const {
    if (opt.scheduler == "ddim") return print_vp(ddim.timesteps(), ddim.alphas_cumprod());
    if (opt.scheduler == "dpm") {
      std::printf("%5s %9s %16s\n", "step", "timestep", "sigma");
      for (std::size_t i = 0; i < dpm.sigmas().size(); ++i) {
        if (i < dpm.timesteps().size()) {
          std::printf("%5zu %9d %16.9g\n", i, dpm.timesteps()[i], static_cast<double>(dpm.sigmas()[i]));
        } else {
          std::printf("%5s %9s %16.9g\n", "end", "-", static_cast<double>(dpm.sigmas()[i]));
        }
      }
      return {};
    }
    std::printf("%5s %16s %16s\n", "step", "sigma", "model_time");
    for (int i = 0; i <= ei.num_steps(); ++i) {
      const double s = ei.sigmas()[static_cast<std::size_t>(i)];
      if (i < ei.num_steps()) std::printf("%5d %16.9g %16.9g\n", i, s, ei.model_time(i));
      else std::printf("%5s %16.9g %16s\n", "end", s, "-");
    }
    return {};
  }
};

// ---- the demo ---------------------------------------------------------------------------------------

struct Panel {
  std::string name;
  std::vector<double> xy;  // [samples x 2]
  double on_data = 0;      // fraction within 0.1 of a data point
};

// Denoises one sample (x holds the source's draw on entry) with the chosen scheduler.
template <class Noise>
vdt::Status denoise_one(Runner& run, const Toy& toy, Noise& noise, double* x) {
  double work[vd::denoise_workspace_size<decltype(run.ddim)>(kDims)];  // the largest of the three
  static_assert(vd::denoise_workspace_size<decltype(run.dpm)>(kDims) <= sizeof work / sizeof *work &&
                vd::denoise_workspace_size<decltype(run.ei)>(kDims) <= sizeof work / sizeof *work);
  const vdt::Span<double> xs(x, kDims);
  vdt::Workspace<double> ws(work);
  vd::DenoiseOptions o;
  o.eta = run.opt.eta;
  if (run.opt.scheduler == "ddim") {
    return vd::denoise(run.ddim, VpModel{&toy, run.ddim.alphas_cumprod(), run.ddim.config().prediction_type}, noise,
                       xs, ws, o);
  }
  if (run.opt.scheduler == "dpm") {
    vd::DpmSolverMultistepConfig c;
    VDT_TRY(vd::set_fields(c, run.opt.config));
    vd::TrainSchedule<1000> sched;
    VDT_TRY(sched.configure(c));
    return vd::denoise(run.dpm, VpModel{&toy, {sched.alphas_cumprod.data(), 1000}, c.prediction_type}, noise, xs, ws, o);
  }
  const double s0 = run.ei.sigmas()[0];
  x[0] *= s0;  // the VE start: x_T = sigma_max * noise
  x[1] *= s0;
  return vd::denoise(run.ei, VeModel{&toy}, noise, xs, ws, o);
}

template <class Noise>
vdt::Status run_source(Runner& run, const Toy& toy, Noise& noise, Panel& panel) {
  panel.xy.assign(2 * static_cast<std::size_t>(run.opt.samples), 0.0);
  std::size_t hits = 0;
  for (int k = 0; k < run.opt.samples; ++k) {
    double* x = panel.xy.data() + 2 * k;
    VDT_TRY(noise.fill(vdt::Span<double>(x, kDims)));
    VDT_TRY(denoise_one(run, toy, noise, x));
    hits += toy.distance_to_data(x) < 0.1 ? 1 : 0;
    if ((k + 1) % 100 == 0 || k + 1 == run.opt.samples) {
      std::fprintf(stderr, "\r%-10s %d/%d", panel.name.c_str(), k + 1, run.opt.samples);
    }
  }
  std::fputc('\n', stderr);
  panel.on_data = static_cast<double>(hits) / run.opt.samples;
  return {};
}

// The first waypoint's mean and 2x2 covariance from vdt_ks_report's sigma_VLM file.
vdt::Status read_sigma_vlm(const std::string& path, double mean[2], double cov[4]) {
  VDT_ASSIGN_OR_RETURN(const vdt::io::FileBuffer file, vdt::io::FileBuffer::read(path.c_str()));
  vdt::io::SafetensorsArchive<8> st;
  VDT_TRY(st.open(file.data(), file.size()));
  const vdt::io::TensorInfo* m = st.archive().find("residual_mean");
  const vdt::io::TensorInfo* c = st.archive().find("residual_cov");
  if (m == nullptr || c == nullptr) return vdt::Status(vdt::Errc::invalid_argument, path, ": needs residual_mean and residual_cov");
  std::uint64_t n = 0, nc = 0, nn = 0;
  VDT_TRY(vdt::checked_numel(m->shape, m->rank, n, "residual_mean"));
  VDT_TRY(vdt::checked_numel(c->shape, c->rank, nc, "residual_cov"));
  if (n < 2 || !vdt::checked_mul(n, n, nn) || nc != nn) {
    return vdt::Status(vdt::Errc::shape_mismatch, path, ": residual_cov is not ", n, "x", n);
  }
  std::vector<double> mv(n), cv(nn);  // both within the file's size
  VDT_TRY(m->copy_to(mv.data(), n));
  VDT_TRY(c->copy_to(cv.data(), nn));
  VDT_TRY(vdt::check_finite(vdt::Span<const double>(cv), "residual_cov"));
  VDT_TRY(vdt::check_finite(vdt::Span<const double>(mv), "residual_mean"));
  mean[0] = mv[0], mean[1] = mv[1];
  cov[0] = cv[0], cov[1] = cv[1], cov[2] = cv[n], cov[3] = cv[n + 1];
  return {};
}

vdt::Status write_svg(const std::string& path, const Toy& toy, const std::vector<Panel>& panels) {
  vdt_examples::Output out;
  VDT_TRY(out.open(path));
  std::FILE* f = out.get();
  const int size = 260;
  std::fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%zu\" height=\"%d\" font-family=\"sans-serif\">\n",
               panels.size() * size, size + 24);
  for (std::size_t p = 0; p < panels.size(); ++p) {
    const double ox = static_cast<double>(p * size);
    const auto px = [&](double v) { return ox + size / 2.0 + v * size / 4.4; };
    const auto py = [&](double v) { return size / 2.0 + 24 - v * size / 4.4; };
    std::fprintf(f, "<rect x=\"%g\" y=\"24\" width=\"%d\" height=\"%d\" fill=\"none\" stroke=\"#ccc\"/>\n", ox, size, size);
    std::fprintf(f, "<text x=\"%g\" y=\"16\" font-size=\"13\">%s: %.0f%% on the data</text>\n", ox + 6,
                 panels[p].name.c_str(), 100 * panels[p].on_data);
    for (std::size_t j = 0; j < toy.points.size(); j += 2) {
      std::fprintf(f, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"1.5\" fill=\"#ddd\"/>\n", px(toy.points[j]), py(toy.points[j + 1]));
    }
    for (std::size_t k = 0; k < panels[p].xy.size(); k += 2) {
      std::fprintf(f, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"1.8\" fill=\"#1f77b4\" fill-opacity=\"0.6\"/>\n",
                   px(panels[p].xy[k]), py(panels[p].xy[k + 1]));
    }
  }
  std::fputs("</svg>\n", f);
  return out.close();
}

int demo(Runner& run, const Options& opt) {
  const Toy toy = Toy::make(opt.demo, 256);
  std::vector<Panel> panels(4);
  panels[0].name = "gaussian";
  panels[1].name = "empirical";
  panels[2].name = "bootstrap";
  panels[3].name = "fixed";
  vdt::Status st;

  vd::GaussianNoise<double> gaussian(opt.seed);
  st = run_source(run, toy, gaussian, panels[0]);

  // sigma_VLM: correlated, offset residuals (or the file's), whitened by scale so that the
  // reverse process starts at its usual size with the residuals' correlation kept.
  double mean[2] = {0.3, -0.2}, cov[4] = {1.0, 0.6, 0.6, 0.5};
  if (st.is_ok() && !opt.sigma_vlm.empty()) st = read_sigma_vlm(opt.sigma_vlm, mean, cov);
  vd::FittedGaussianNoise<double, 2> empirical(vd::Whitening::centred_scaled, opt.seed, 1);
  if (st.is_ok()) st = empirical.fit(mean, cov);
  if (st.is_ok()) st = run_source(run, toy, empirical, panels[1]);

  // Heavy-tailed observed residuals: cubed normals in x, normals in y.
  std::vector<double> residuals(2 * 2000);
  vdt::PhiloxStream rng(opt.seed, 2);
  for (std::size_t i = 0; i < residuals.size(); i += 2) {
    const double z = rng.normal<double>();
    residuals[i] = z * z * z;
    residuals[i + 1] = rng.normal<double>();
  }
  vd::BootstrapNoise<double, 2> bootstrap(vd::Whitening::centred_scaled, opt.seed, 3);
  if (st.is_ok()) st = bootstrap.fit(residuals);
  if (st.is_ok()) st = run_source(run, toy, bootstrap, panels[2]);

  // A replayed buffer: the file's values, or one Gaussian draw of the size the run consumes.
  const int steps_with_noise = opt.scheduler == "ddim" && opt.eta > 0 ? run.ddim.num_steps() : 0;
  const std::size_t per_sample = kDims * static_cast<std::size_t>(1 + steps_with_noise);
  std::vector<double> buffer;
  vdt::Expected<vdt::io::FileBuffer> file = vdt::Status{};
  if (st.is_ok() && !opt.noise_file.empty()) {
    file = vdt::io::FileBuffer::read(opt.noise_file.c_str());
    vdt::Expected<vdt::io::TensorInfo> t = file.has_value() ? vdt::io::parse_npy(file->data(), file->size())
                                                            : vdt::Expected<vdt::io::TensorInfo>(file.status());
    std::uint64_t n = 0;
    if (t.has_value()) st = vdt::checked_numel(t->shape, t->rank, n, opt.noise_file.c_str());
    if (t.has_value() && st.is_ok()) st = vdt_examples::check_buffer(n, opt.noise_file.c_str());
    if (t.has_value() && st.is_ok()) {
      buffer.resize(static_cast<std::size_t>(n));
      st = t->copy_to(buffer.data(), n);
    } else if (!t.has_value()) {
      st = t.status();
    }
  } else {
    buffer.resize(per_sample * static_cast<std::size_t>(opt.samples));
    vd::GaussianNoise<double>(opt.seed + 99).stream().fill_normal(buffer.data(), buffer.size());
  }
  vd::FixedNoise<double> fixed(buffer);
  if (st.is_ok()) st = run_source(run, toy, fixed, panels[3]);
  if (!st.is_ok()) {
    std::fprintf(stderr, "vdt_schedule: %s\n", st.message());
    return 1;
  }

  std::printf("\n%-10s %10s %12s %12s\n", "source", "on data", "mean x", "mean y");
  bool all_good = true;
  for (const Panel& p : panels) {
    double mx = 0, my = 0;
    for (std::size_t k = 0; k < p.xy.size(); k += 2) mx += p.xy[k], my += p.xy[k + 1];
    const double n = static_cast<double>(p.xy.size() / 2);
    std::printf("%-10s %9.1f%% %12.4f %12.4f\n", p.name.c_str(), 100 * p.on_data, mx / n, my / n);
    all_good = all_good && p.on_data >= 0.9;
  }
  if (!opt.svg.empty()) {
    if (const vdt::Status w = write_svg(opt.svg, toy, panels); !w.is_ok()) {
      std::fprintf(stderr, "vdt_schedule: %s\n", w.message());
      return 1;
    }
    std::printf("samples -> %s\n", opt.svg.c_str());
  }
  if (opt.check && !all_good) {
    std::fprintf(stderr, "vdt_schedule: a noise source put fewer than 90%% of its samples on the data\n");
    return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options opt;
  vdt_examples::Cli cli("vdt_schedule", kHelp);
  cli.choice("--scheduler", opt.scheduler, "ddim|dpm|ei");
  cli.integer("--steps", opt.steps, 1, static_cast<int>(kMaxSteps));
  cli.text("--config", opt.config);
  cli.choice("--sigmas", opt.sigmas, "vp|karras|log_uniform");
  cli.real("--sigma-min", opt.sigma_min, 0, HUGE_VAL, true);
  cli.real("--sigma-max", opt.sigma_max, 0, HUGE_VAL, true);
  cli.integer("--order", opt.order, 1, 2);
  cli.choice("--demo", opt.demo, "ring|moons");
  cli.integer("--samples", opt.samples, 1, 1000000);
  cli.integer("--seed", opt.seed, 0, UINT64_MAX);
  cli.real("--eta", opt.eta, 0, 1);
  cli.text("--svg", opt.svg);
  cli.text("--sigma-vlm", opt.sigma_vlm);
  cli.text("--noise", opt.noise_file);
  cli.flag("--check", opt.check);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  const bool ei = opt.scheduler == "ei", demo_mode = !opt.demo.empty();
  for (const int rc : {cli.only_with("--sigmas|--order", ei, "with --scheduler ei"),
                       cli.only_with("--sigma-min|--sigma-max", ei && opt.sigmas != "vp",
                                     "with --scheduler ei and --sigmas karras or log_uniform"),
                       cli.only_with("--config", !ei || opt.sigmas == "vp", "with --scheduler ddim, dpm, or ei with --sigmas vp"),
                       cli.only_with("--samples|--seed|--svg|--sigma-vlm|--noise|--check|--eta", demo_mode, "with --demo"),
                       cli.only_with("--eta", opt.scheduler == "ddim", "with --scheduler ddim")}) {
    if (rc != vdt_examples::Cli::kGoOn) return rc;
  }
  const std::pair<const char*, const std::string*> files[] = {
      {"--svg", &opt.svg}, {"--sigma-vlm", &opt.sigma_vlm}, {"--noise", &opt.noise_file}};
  for (const auto& [flag, path] : files) {
    if (cli.given(flag) && path->empty()) return cli.fail("needs a path:", flag);
  }
  Runner run;
  run.opt = opt;
  if (const vdt::Status st = run.setup(); !st.is_ok()) {
    std::fprintf(stderr, "vdt_schedule: %s\n", st.message());
    return 2;  // the flags asked for a schedule the scheduler refuses
  }
  // Every --config key is a valid DDIM field by now. With --sigmas vp only the schedule's fields
  // matter: the EI takes the toy's x0 itself, so a prediction_type (or DDIM's clipping or final
  // step) would be silently ignored.
  for (std::string_view rest = opt.config; ei && opt.sigmas == "vp" && !rest.empty();) {
    const std::size_t comma = rest.find(',');
    const std::string_view key = rest.substr(0, std::min(comma, rest.find('=')));
    static constexpr std::string_view used[] = {"num_train_timesteps", "beta_start", "beta_end", "beta_schedule",
                                                "rescale_betas_zero_snr", "steps_offset", "timestep_spacing"};
    if (std::find(std::begin(used), std::end(used), key) == std::end(used)) {
      std::fprintf(stderr,
                   "vdt_schedule: --config %s is not used with --sigmas vp (only the schedule's fields are: "
                   "num_train_timesteps, beta_*, rescale_betas_zero_snr, steps_offset, timestep_spacing)\n",
                   vdt_examples::printable(key).c_str());
      return vdt_examples::kUsage;
    }
    rest = comma == std::string_view::npos ? std::string_view{} : rest.substr(comma + 1);
  }
  std::printf("# %s, %d steps%s%s\n", opt.scheduler.c_str(), opt.steps, opt.config.empty() ? "" : ", ",
              opt.config.c_str());
  if (const vdt::Status st = run.print(); !st.is_ok()) {
    std::fprintf(stderr, "vdt_schedule: %s\n", st.message());
    return vdt_examples::finish("vdt_schedule", 1);
  }
  return vdt_examples::finish("vdt_schedule", demo_mode ? demo(run, opt) : 0);
}
