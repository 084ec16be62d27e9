// diffusion: the schedulers against diffusers' published expected values and against the torch
// re-implementation in tools/gen_diffusion_reference.py (regenerated in every test run), the
// VE <-> VP equivalences between our own schedulers, the noise sources, allocation and bad input.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/diffusion.hpp"

namespace vd = vdt::diffusion;

namespace {

constexpr std::size_t kDummy = 4 * 3 * 8 * 8;  // diffusers' dummy_sample_deter: (4, 3, 8, 8)

// ---- the generated reference --------------------------------------------------------------------

struct Reference {
  std::vector<std::string> lines;
  static const Reference& get() {
    static Reference ref = [] {
      Reference r;
      std::ifstream in(VDT_GENERATED_DIR "/diffusion_reference.txt");
      std::string line;
      while (std::getline(in, line)) r.lines.push_back(line);
      return r;
    }();
    return ref;
  }
};

std::vector<std::string> words(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

std::vector<double> numbers(const std::vector<std::string>& w, std::size_t from, std::size_t to) {
  std::vector<double> out;
  for (std::size_t i = from; i < to; ++i) out.push_back(std::strtod(w[i].c_str(), nullptr));
  return out;
}

std::size_t index_of(const std::vector<std::string>& w, const char* token, std::size_t from = 0) {
  for (std::size_t i = from; i < w.size(); ++i) {
    if (w[i] == token) return i;
  }
  return w.size();
}

std::vector<float> trained_betas() {
  for (const auto& line : Reference::get().lines) {
    const auto w = words(line);
    if (!w.empty() && w[0] == "trained") {
      const auto v = numbers(w, 1, w.size());
      return std::vector<float>(v.begin(), v.end());
    }
  }
  return {};
}

// ---- configs from the reference's key=value text -----------------------------------------------

struct LoopSettings {
  int n = 10;
  double eta = 0;
  std::uint64_t noise_seed = 0;
  int t_start = 0;
  bool use_clipped_model_output = false;
  std::string noise = "gaussian";
};

template <class E>
void set_enum(const std::string& value, E& out) {
  const vdt::Status st = vd::parse(value, out);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
}

bool apply_loop(LoopSettings& l, const std::string& k, const std::string& v) {
  if (k == "n") l.n = std::stoi(v);
  else if (k == "eta") l.eta = std::stod(v);
  else if (k == "noise_seed") l.noise_seed = std::stoull(v);
  else if (k == "t_start") l.t_start = std::stoi(v);
  else if (k == "use_clipped_model_output") l.use_clipped_model_output = v == "true";
  else if (k == "noise") l.noise = v;
  else return false;
  return true;
}

template <class Config>
Config parse_config(const std::string& text, LoopSettings& loop, const std::vector<float>& trained) {
  Config c;
  c.trained_betas = vdt::Span<const float>(trained.data(), trained.size());
  if (text == "-") return c;
  std::istringstream in(text);
  for (std::string item; std::getline(in, item, ',');) {
    const auto eq = item.find('=');
    const std::string k = item.substr(0, eq), v = item.substr(eq + 1);
    if (apply_loop(loop, k, v)) continue;
    const vdt::Status st = vd::set_field(c, k, v);  // the library's text-to-config path
    REQUIRE_MESSAGE(st.is_ok(), st.message());
  }
  return c;
}

// ---- diffusers' test dummies ----------------------------------------------------------------------

template <class S>
std::vector<S> dummy_sample(bool noise = false) {
  // element [b, c, h, w] = k / 768 with k = ((c * 8 + h) * 8 + w) * 4 + b; the noise uses 767 - k.
  std::vector<S> x(kDummy);
  for (std::size_t b = 0; b < 4; ++b) {
    for (std::size_t chw = 0; chw < 192; ++chw) {
      const std::size_t k = chw * 4 + b;
      x[b * 192 + chw] = static_cast<S>(static_cast<double>(noise ? 767 - k : k) / 768.0);
    }
  }
  // torch computes arange / 768 in float32 before any cast to float64.
  for (S& v : x) v = static_cast<S>(static_cast<float>(v));
  return x;
}

// dummy_model(sample, t) = sample * t / (t + 1), t in the sample's dtype.
template <class S>
vdt::Status dummy_model(vdt::Span<const S> x, S t, vdt::Span<S> out);
// The same model as a denoise() denoiser: it is told the step, and takes its model time.
template <class S>
vdt::Status dummy_step_model(vdt::Span<const S> x, const vd::Step<S>& step, vdt::Span<S> out) {
  return dummy_model<S>(x, step.model_time, out);
}
template <class S>
vdt::Status dummy_model(vdt::Span<const S> x, S t, vdt::Span<S> out) {
  for (std::size_t i = 0; i < x.size(); ++i) out[i] = x[i] * t / (t + 1);
  return {};
}

template <class S>
double sum_abs(const std::vector<S>& x) {
  double s = 0;
  for (S v : x) s += std::fabs(static_cast<double>(v));
  return s;
}

// max |got - want| / max |want|: the error relative to the sample's scale.
template <class S>
double scaled_err(const std::vector<S>& got, const std::vector<double>& want) {
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::max(err, std::fabs(static_cast<double>(got[i]) - want[i]));
    scale = std::max(scale, std::fabs(want[i]));
  }
  return scale > 0 ? err / scale : err;
}

template <class S, class Noise>
std::vector<S> run_ddim_with(const vd::DdimConfig& c, const LoopSettings& loop, Noise& noise) {
  vd::Ddim<S> ddim;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(loop.n).is_ok());
  std::vector<S> x = dummy_sample<S>();
  std::vector<S> work(vd::denoise_workspace_size<vd::Ddim<S>>(kDummy));
  if (loop.t_start > 0) {
    const std::vector<S> eps = dummy_sample<S>(true);
    REQUIRE(ddim.add_noise(x, eps, ddim.timesteps()[static_cast<std::size_t>(loop.t_start)], x).is_ok());
  }
  vd::DenoiseOptions options;
  options.first_step = loop.t_start;
  options.eta = loop.eta;
  if (loop.use_clipped_model_output) {  // the loop has no such option: drive step() directly
    std::vector<S> out(kDummy), x0(kDummy), z(kDummy);
    for (std::size_t i = static_cast<std::size_t>(loop.t_start); i < ddim.timesteps().size(); ++i) {
      const int t = ddim.timesteps()[i];
      REQUIRE(dummy_model<S>(x, static_cast<S>(t), out).is_ok());
      vd::DdimStepOptions<S> o;
      o.eta = static_cast<S>(loop.eta);
      o.use_clipped_model_output = true;
      if (loop.eta > 0) {
        REQUIRE(noise.fill(z).is_ok());
        o.variance_noise = z;
      }
      const vdt::Status st = ddim.step(out, t, x, x, x0, o);
      REQUIRE_MESSAGE(st.is_ok(), st.message());
    }
    return x;
  }
  const vdt::Status st = vd::denoise(ddim, dummy_step_model<S>, noise, vdt::Span<S>(x), vdt::Workspace<S>(work), options);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  return x;
}

// The test sigma_VLM of tools/gen_diffusion_reference.py (noise_mean_cov, noise_residuals), with
// the same arithmetic, so the mirrored sources draw the same values.
constexpr std::size_t kNoiseD = 12;
void noise_mean_cov(std::vector<double>& mean, std::vector<double>& cov) {
  mean.assign(kNoiseD, 0);
  cov.assign(kNoiseD * kNoiseD, 0);
  for (std::size_t i = 0; i < kNoiseD; ++i) {
    mean[i] = 0.05 * static_cast<double>(i % 3) - 0.05;
    for (std::size_t j = 0; j < kNoiseD; ++j) {
      const double d = static_cast<double>(i > j ? i - j : j - i);
      cov[i * kNoiseD + j] = std::pow(0.6, d) * std::pow(0.5 + 0.1 * static_cast<double>(i), 0.5) *
                             std::pow(0.5 + 0.1 * static_cast<double>(j), 0.5);
    }
  }
}
std::vector<double> noise_residuals() {
  std::vector<double> r;
  for (int p = 0; p < 500; ++p) {
    for (int i = 0; i < static_cast<int>(kNoiseD); ++i) r.push_back(std::pow(std::sin(7.0 * p + i), 3) + 0.1 * i);
  }
  return r;
}

// Runs the DDIM loop with the loop settings' variance-noise source.
template <class S>
std::vector<S> run_ddim(const vd::DdimConfig& c, const LoopSettings& loop) {
  if (loop.noise == "empirical") {
    std::vector<double> mean, cov;
    noise_mean_cov(mean, cov);
    vd::FittedGaussianNoise<S, kNoiseD> noise(vd::Whitening::as_fitted, loop.noise_seed);
    REQUIRE(noise.fit(mean, cov).is_ok());
    noise.set_whitening(vd::Whitening::centred_scaled);
    return run_ddim_with<S>(c, loop, noise);
  }
  if (loop.noise == "bootstrap") {
    static const std::vector<double> residuals = noise_residuals();
    vd::BootstrapNoise<S, kNoiseD> noise(vd::Whitening::as_fitted, loop.noise_seed);
    noise.set_whitening(vd::Whitening::centred_scaled);
    REQUIRE(noise.fit(residuals).is_ok());
    return run_ddim_with<S>(c, loop, noise);
  }
  REQUIRE(loop.noise == "gaussian");
  vd::GaussianNoise<S> noise(loop.noise_seed);
  return run_ddim_with<S>(c, loop, noise);
}

template <class S>
std::vector<S> run_dpm(const vd::DpmSolverMultistepConfig& c, const LoopSettings& loop) {
  vd::DpmSolverMultistep<S, kDummy> dpm;
  REQUIRE(dpm.configure(c).is_ok());
  REQUIRE(dpm.set_timesteps(loop.n).is_ok());
  std::vector<S> x = dummy_sample<S>();
  if (loop.t_start > 0) {
    const std::vector<S> noise = dummy_sample<S>(true);
    REQUIRE(dpm.add_noise(x, noise, dpm.timesteps()[static_cast<std::size_t>(loop.t_start)], x).is_ok());
  }
  // diffusers' own calling convention: step by timestep, the scheduler finds its index.
  std::vector<S> out(kDummy);
  for (std::size_t i = static_cast<std::size_t>(loop.t_start); i < dpm.timesteps().size(); ++i) {
    const int t = dpm.timesteps()[i];
    REQUIRE(dummy_model<S>(x, static_cast<S>(t), out).is_ok());
    const vdt::Status st = dpm.step(out, t, x, x, 4);
    REQUIRE_MESSAGE(st.is_ok(), st.message());
  }
  return x;
}

}  // namespace

// ---- published values ---------------------------------------------------------------------------

TEST_CASE_TEMPLATE("diffusers' published DDIM and DPM-Solver expected values", S, float, double) {
  // diffusers' tolerances: 1e-2 on the sum, 1e-3 on the mean (tests/schedulers/test_scheduler_*.py).
  struct Case {
    const char* config;
    double sum, mean;
  };
  const std::vector<float> trained;
  for (const Case& c : {Case{"-", 172.0067, 0.223967}, Case{"prediction_type=v_prediction", 52.5302, 0.0684},
                        Case{"set_alpha_to_one=true,beta_start=0.01", 149.8295, 0.1951},
                        Case{"set_alpha_to_one=false,beta_start=0.01", 149.0784, 0.1941},
                        Case{"t_start=8", 354.5418, 0.4616}}) {
    CAPTURE(c.config);
    LoopSettings loop;
    const auto cfg = parse_config<vd::DdimConfig>(c.config, loop, trained);
    const auto x = run_ddim<S>(cfg, loop);
    CHECK(std::fabs(sum_abs(x) - c.sum) < 1e-2);
    CHECK(std::fabs(sum_abs(x) / kDummy - c.mean) < 1e-3);
  }
  const std::string test = "solver_order=2,lower_order_final=false,final_sigmas_type=sigma_min";
  for (const Case& c : {Case{"", -1, 0.3301}, Case{",prediction_type=v_prediction", -1, 0.2251},
                        Case{",thresholding=true,dynamic_thresholding_ratio=0.87,sample_max_value=0.5", -1, 1.1364},
                        Case{",t_start=5", 318.4111, 0.4146}}) {
    CAPTURE(c.config);
    LoopSettings loop;
    const auto cfg = parse_config<vd::DpmSolverMultistepConfig>(test + c.config, loop, trained);
    const auto x = run_dpm<S>(cfg, loop);
    if (c.sum >= 0) CHECK(std::fabs(sum_abs(x) - c.sum) < 1e-2);
    CHECK(std::fabs(sum_abs(x) / kDummy - c.mean) < 1e-3);
  }
  // test_steps_offset and test_variance (abs 1e-5).
  vd::DdimConfig cfg;
  cfg.steps_offset = 1;
  vd::Ddim<S> ddim;
  REQUIRE(ddim.configure(cfg).is_ok());
  REQUIRE(ddim.set_timesteps(5).is_ok());
  CHECK(std::vector<int>(ddim.timesteps().begin(), ddim.timesteps().end()) == std::vector<int>{801, 601, 401, 201, 1});
  CHECK(std::fabs(ddim.get_variance(0, 0) - 0.0) < 1e-5);
  CHECK(std::fabs(ddim.get_variance(420, 400) - 0.14771) < 1e-5);
  CHECK(std::fabs(ddim.get_variance(980, 960) - 0.32460) < 1e-5);
  CHECK(std::fabs(ddim.get_variance(487, 486) - 0.00979) < 1e-5);
  CHECK(std::fabs(ddim.get_variance(999, 998) - 0.02) < 1e-5);
}

TEST_CASE("the reference file's tables hold (published values)") {
  // reference §1.2, float32 as diffusers computes them.
  vd::TrainSchedule<1000> s;
  vd::BetaConfig c;
  REQUIRE(s.configure(c).is_ok());
  CHECK(s.betas[1] == 0.000119919918f);
  CHECK(s.betas[500] == 0.0100599602f);
  CHECK(s.alphas_cumprod[499] == 0.0785872415f);
  CHECK(s.alphas_cumprod[999] == 4.03583072e-05f);
  c.beta_schedule = vd::BetaSchedule::squaredcos_cap_v2;
  REQUIRE(s.configure(c).is_ok());
  CHECK(s.betas[0] == 4.12842237e-05f);
  CHECK(s.betas[999] == 0.999000013f);
  CHECK(s.alphas_cumprod[999] == 2.42873499e-09f);
  c.beta_schedule = vd::BetaSchedule::linear;
  c.rescale_betas_zero_snr = true;
  REQUIRE(s.configure(c).is_ok());
  CHECK(s.betas[0] == 0.000100016594f);
  CHECK(s.betas[999] == 1.0f);
  CHECK(s.alphas_cumprod[999] == 0.0f);
  CHECK(s.alphas_cumprod[499] == 0.0760287642f);
  // DPM-Solver's test-config sigmas (n = 10, sigma_min), to the 6 decimals printed there.
  vd::DpmSolverMultistepConfig d;
  d.final_sigmas_type = vd::FinalSigmas::sigma_min;
  vd::DpmSolverMultistep<float, 1> dpm;
  REQUIRE(dpm.configure(d).is_ok());
  REQUIRE(dpm.set_timesteps(10).is_ok());
  const double want[] = {157.407257, 60.271412, 25.528482, 11.939520, 6.135210, 3.442967,
                         2.041087,   1.240161,  0.723591,  0.342260,  0.010001};
  REQUIRE(dpm.sigmas().size() == 11);
  for (std::size_t i = 0; i < 11; ++i) CHECK(std::fabs(dpm.sigmas()[i] - want[i]) <= 5e-7 * std::max(1.0, want[i]));
}

// ---- the generated vectors ------------------------------------------------------------------------

TEST_CASE("beta tables and timesteps equal torch and numpy bit for bit") {
  const auto& ref = Reference::get();
  REQUIRE_MESSAGE(!ref.lines.empty(), "run through ctest: diffusion.generate_reference writes the vectors");
  const std::vector<float> trained = trained_betas();
  REQUIRE(trained.size() == 1000);
  int tables = 0, ddim_ts = 0, dpm_ts = 0, alpha_bars = 0, ddim_ts_refused = 0, dpm_ts_refused = 0;
  const std::map<std::string, std::string> schedules = {
      {"linear", "-"},
      {"scaled_linear", "beta_schedule=scaled_linear,beta_start=0.00085,beta_end=0.012"},
      {"squaredcos_cap_v2", "beta_schedule=squaredcos_cap_v2"},
      {"zero_snr", "rescale_betas_zero_snr=true"},
      {"trained", "beta_schedule=trained"},
      {"linear_T37", "num_train_timesteps=37"},
      {"linear_T1001", "num_train_timesteps=1001,beta_start=0.00085,beta_end=0.012"},
      {"scaled_linear_T17", "num_train_timesteps=17,beta_schedule=scaled_linear"},
      {"zero_snr_squaredcos", "beta_schedule=squaredcos_cap_v2,rescale_betas_zero_snr=true"}};
  for (const auto& line : ref.lines) {
    const auto w = words(line);
    if (w[0] == "table") {
      CAPTURE(line.substr(0, 60));
      LoopSettings loop;
      auto c = parse_config<vd::DdimConfig>(schedules.at(w[1]), loop, trained);
      vd::TrainSchedule<1001> s;
      REQUIRE(s.configure(c).is_ok());
      const auto want = numbers(w, 4, w.size());
      REQUIRE(want.size() == static_cast<std::size_t>(s.num_train_timesteps));
      const float* got = w[3] == "betas" ? s.betas.data() : s.alphas_cumprod.data();
      int bad = 0;
      for (std::size_t i = 0; i < want.size(); ++i) bad += static_cast<double>(got[i]) == want[i] ? 0 : 1;
      CHECK(bad == 0);
      ++tables;
    } else if (w[0] == "alpha_bar") {
      vd::AlphaTransform kind{};
      set_enum(w[1], kind);
      const int T = std::stoi(w[2]);
      std::vector<float> betas(static_cast<std::size_t>(T));
      vd::betas_for_alpha_bar(T, betas.data(), 0.999, kind);
      const auto want = numbers(w, 3, w.size());
      for (std::size_t i = 0; i < want.size(); ++i) REQUIRE(static_cast<double>(betas[i]) == want[i]);
      ++alpha_bars;
    } else if (w[0] == "ddim_ts") {
      CAPTURE(line.substr(0, 40));
      vd::DdimConfig c;
      set_enum(w[1], c.timestep_spacing);
      c.steps_offset = std::stoi(w[2]);
      c.prev_timestep_from_schedule = w[3] == "1";
      vd::Ddim<float> ddim;
      REQUIRE(ddim.configure(c).is_ok());
      const vdt::Status st = ddim.set_timesteps(std::stoi(w[4]));
      const auto want = numbers(w, 6, w.size());
      // Where diffusers' table reaches past alphas_cumprod (steps_offset 1 with 1000 steps: its
      // step() raises IndexError), vdt refuses naming steps_offset; everywhere else it is equal.
      if (*std::max_element(want.begin(), want.end()) >= 1000) {
        CHECK(st.code() == vdt::Errc::out_of_range);
        CHECK(std::string(st.message()).find("steps_offset 1 puts timestep 1000 past the end") == 0);
        ++ddim_ts_refused;
        continue;
      }
      REQUIRE(st.is_ok());
      REQUIRE(ddim.timesteps().size() == want.size());
      for (std::size_t i = 0; i < want.size(); ++i) REQUIRE(ddim.timesteps()[i] == static_cast<int>(want[i]));
      ++ddim_ts;
    } else if (w[0] == "dpm_ts") {
      CAPTURE(line.substr(0, 60));
      vd::DpmSolverMultistepConfig c;
      set_enum(w[1], c.beta_schedule);
      set_enum(w[2], c.timestep_spacing);
      c.steps_offset = std::stoi(w[3]);
      c.lambda_min_clipped = std::strtod(w[4].c_str(), nullptr);
      set_enum(w[5], c.final_sigmas_type);
      vd::DpmSolverMultistep<float, 1> dpm;
      REQUIRE(dpm.configure(c).is_ok());
      const vdt::Status st = dpm.set_timesteps(std::stoi(w[6]));
      const std::size_t bar = index_of(w, "|");
      const auto ts = numbers(w, 8, bar), sigmas = numbers(w, bar + 1, w.size());
      // Where diffusers' sigmas do not fall at some step (a repeated timestep, or two timesteps
      // of one sigma), vdt refuses (dpm_solver.hpp); every other table is equal bit for bit.
      bool repeats = false;
      for (std::size_t i = 0; i + 1 < sigmas.size(); ++i) repeats = repeats || !(sigmas[i + 1] < sigmas[i]);
      if (repeats) {
        CAPTURE(st.message());
        CHECK(st.code() == vdt::Errc::invalid_argument);
        CHECK(std::string(st.message()).find("h = 0 does not move or divides by zero") != std::string::npos);
        CHECK(dpm.num_inference_steps() == 0);
        ++dpm_ts_refused;
        continue;
      }
      REQUIRE(st.is_ok());
      REQUIRE(dpm.timesteps().size() == ts.size());
      for (std::size_t i = 0; i < ts.size(); ++i) REQUIRE(dpm.timesteps()[i] == static_cast<int>(ts[i]));
      REQUIRE(dpm.sigmas().size() == sigmas.size());
      for (std::size_t i = 0; i < sigmas.size(); ++i) REQUIRE(static_cast<double>(dpm.sigmas()[i]) == sigmas[i]);
      ++dpm_ts;
    }
  }
  CHECK(tables == 18);
  CHECK(alpha_bars == 6);
  CHECK(ddim_ts > 600);
  CHECK(dpm_ts > 100);
  CHECK(ddim_ts_refused == 2);  // leading, steps_offset 1, n = 1000, with and without from_schedule
  CHECK(dpm_ts_refused == 10);
}

// Eigen's pmadd is one fused instruction (Eigen/src/Core/arch/{NEON,SSE}/PacketMath.h).
#if (defined(EIGEN_VECTORIZE_NEON) && defined(__ARM_FEATURE_FMA)) || defined(EIGEN_VECTORIZE_FMA)
constexpr bool kEigenFusedMadd = true;
#else
constexpr bool kEigenFusedMadd = false;
#endif

TEST_CASE("full loops equal the torch re-implementation of diffusers and k-diffusion") {
  // Tolerances, relative to the largest |value| of the final sample:
  //  - DDIM: bit for bit in float and double. The same IEEE operations in the same order
  //    (+ - * / sqrt are correctly rounded; the tests build without FMA contraction). One
  //    exception: where Eigen's packet multiply-add is a single fused instruction (NEON with FMA,
  //    vfmaq; x86 with -mfma), -ffp-contract=off cannot reach it, and the empirical noise source's
  //    Cholesky factor (Eigen::LLT, vectorised) rounds once where the references, made on x86-64's
  //    SSE2, round twice: 4 ulp of the type there (measured on aarch64: 1.5 ulp; with
  //    EIGEN_DONT_VECTORIZE, 0).
  //  - DPM-Solver: 32 ulp of the type. torch's log and exp (its own vectorised kernels, even on
  //    0-d tensors) differ from glibc's by an ulp in about 0.1 % (float) and 3 % (double) of
  //    arguments here, and h = lambda_t - lambda_s cancels: an ulp of lambda (|lambda| <= 8) is up
  //    to ~10 ulp of h. Measured worst: 5.3 ulp.
  //  - k-diffusion: torch.linspace builds the Karras ramp with its own kernel and vdt with numpy's
  //    formula, and torch.pow(x, rho) is vectorised (SLEEF), so the sigmas differ by an ulp or two;
  //    the final sample is a smooth function of them: 64 ulp of the type.
  const auto& ref = Reference::get();
  REQUIRE(!ref.lines.empty());
  const std::vector<float> trained = trained_betas();
  int cases = 0;
  double worst[3][2] = {};
  for (const auto& line : ref.lines) {
    const auto w = words(line);
    if (w[0] != "ddim" && w[0] != "dpm" && w[0] != "kdiff") continue;
    CAPTURE(w[0] + " " + w[1] + " " + w[2]);
    const bool f32 = w[1] == "f32";
    const double ulp = f32 ? 0x1p-23 : 0x1p-52;
    const auto want = numbers(w, 4, w.size());
    LoopSettings loop;
    double err = 0;
    int kind = 0;
    if (w[0] == "ddim") {
      const auto c = parse_config<vd::DdimConfig>(w[2], loop, trained);
      err = f32 ? scaled_err(run_ddim<float>(c, loop), want) : scaled_err(run_ddim<double>(c, loop), want);
      CHECK(err <= (kEigenFusedMadd && loop.noise == "empirical" ? 4 * ulp : 0.0));
    } else if (w[0] == "dpm") {
      kind = 1;
      const auto c = parse_config<vd::DpmSolverMultistepConfig>(w[2], loop, trained);
      err = f32 ? scaled_err(run_dpm<float>(c, loop), want) : scaled_err(run_dpm<double>(c, loop), want);
      CHECK(err <= 32 * ulp);
    } else {
      kind = 2;
      // k-diffusion case keys: sigmas, order, n, sigma_min, sigma_max, rho.
      std::map<std::string, std::string> kv = {{"sigmas", "karras"}, {"order", "2"},        {"n", "10"},
                                               {"sigma_min", "0.002"}, {"sigma_max", "80.0"}, {"rho", "7.0"}};
      if (w[2] != "-") {
        std::istringstream in(w[2]);
        for (std::string item; std::getline(in, item, ',');) kv[item.substr(0, item.find('='))] = item.substr(item.find('=') + 1);
      }
      const auto run = [&](auto zero) {
        using S = decltype(zero);
        vd::ExponentialIntegrator<S, kDummy> ei(vd::integrator_order(std::stoi(kv["order"])).value());
        const int n = std::stoi(kv["n"]);
        const auto lo = static_cast<S>(std::stod(kv["sigma_min"])), hi = static_cast<S>(std::stod(kv["sigma_max"]));
        const vdt::Status st = kv["sigmas"] == "karras" ? ei.set_karras(n, lo, hi, static_cast<S>(std::stod(kv["rho"])))
                                                        : ei.set_log_uniform(n, lo, hi);
        REQUIRE_MESSAGE(st.is_ok(), st.message());
        std::vector<S> x = dummy_sample<S>();
        for (S& v : x) v *= ei.sigmas()[0];
        std::vector<S> work(vd::denoise_workspace_size<decltype(ei)>(kDummy));
        vd::FixedNoise<S> none;
        const auto model = [](vdt::Span<const S> xs, const vd::Step<S>& sigma_step, vdt::Span<S> out) {
    const S sigma = sigma_step.model_time;
          for (std::size_t i = 0; i < xs.size(); ++i) out[i] = xs[i] / (1 + sigma * sigma) + S(0.25) * sigma / (1 + sigma);
          return vdt::Status{};
        };
        REQUIRE(vd::denoise(ei, model, none, vdt::Span<S>(x), vdt::Workspace<S>(work)).is_ok());
        return x;
      };
      err = f32 ? scaled_err(run(0.0f), want) : scaled_err(run(0.0), want);
      CHECK(err <= 64 * ulp);
    }
    worst[kind][f32 ? 0 : 1] = std::max(worst[kind][f32 ? 0 : 1], err / ulp);
    ++cases;
  }
  MESSAGE("worst error in ulp of the scale, f32/f64: ddim " << worst[0][0] << "/" << worst[0][1] << ", dpm "
                                                            << worst[1][0] << "/" << worst[1][1] << ", kdiff "
                                                            << worst[2][0] << "/" << worst[2][1]);
  CHECK(cases == 2 * (38 + 24 + 7));  // DDIM_CASES, DPM_CASES, KDIFF_CASES of the script
}

TEST_CASE_TEMPLATE("Karras and log-uniform sigmas match k-diffusion", S, float, double) {
  // torch builds them in the given dtype. Tolerance 18 ulp of S, relative: the base of the power
  // differs by up to 2 ulp (torch's linspace kernel vs numpy's formula, and the rounding of
  // sigma^(1/rho)), and x^rho multiplies a relative error by rho = 7.
  const std::string tag = sizeof(S) == 4 ? "f32" : "f64";
  const double ulp = sizeof(S) == 4 ? 0x1p-23 : 0x1p-52;
  int found = 0;
  for (const auto& line : Reference::get().lines) {
    const auto w = words(line);
    if (w[0] != "sigmas" || w[2] != tag) continue;
    CAPTURE(line.substr(0, 50));
    vd::ExponentialIntegrator<S, 1> ei;
    const int n = std::stoi(w[3]);
    const auto lo = static_cast<S>(std::stod(w[4])), hi = static_cast<S>(std::stod(w[5]));
    REQUIRE((w[1] == "karras" ? ei.set_karras(n, lo, hi) : ei.set_log_uniform(n, lo, hi)).is_ok());
    const auto want = numbers(w, 7, w.size());
    REQUIRE(ei.sigmas().size() == want.size());
    for (std::size_t i = 0; i < want.size(); ++i) {
      CHECK(std::fabs(static_cast<double>(ei.sigmas()[i]) - want[i]) <= 18 * ulp * want[i]);
    }
    ++found;
  }
  CHECK(found == 8);
}

// ---- consistency between our own schedulers ---------------------------------------------------------

TEST_CASE_TEMPLATE("exponential integrator order 1 is DDIM (eta 0) under the VE <-> VP map", S, float, double) {
  // x_VE = x_VP / sqrt(acp[t]), sigma = sqrt((1 - acp) / acp); D(x_VE, t) is the x0 the VP
  // epsilon model implies. Both end at sigma = 0 / alpha = 1, where x_VE = x_VP.
  // Tolerance: 1e-12 in double and 2e-6 in float, relative to the sample's scale: the two
  // evaluate algebraically equal expressions in different orders over 10 contracting steps.
  for (const auto spacing : {vd::TimestepSpacing::leading, vd::TimestepSpacing::trailing}) {
    vd::DdimConfig c;
    c.clip_sample = false;
    c.timestep_spacing = spacing;
    c.prev_timestep_from_schedule = true;  // so the VP steps land where the VE sigmas are
    vd::Ddim<S> ddim;
    REQUIRE(ddim.configure(c).is_ok());
    REQUIRE(ddim.set_timesteps(10).is_ok());
    std::vector<S> x_vp = dummy_sample<S>(), work(vd::denoise_workspace_size<vd::Ddim<S>>(kDummy));
    vd::GaussianNoise<S> unused;
    REQUIRE(vd::denoise(ddim, dummy_step_model<S>, unused, vdt::Span<S>(x_vp), vdt::Workspace<S>(work)).is_ok());

    vd::ExponentialIntegrator<S, kDummy> ei(vd::IntegratorOrder::first);
    REQUIRE(ei.set_vp(ddim.schedule(), ddim.timesteps()).is_ok());
    const auto acp = ddim.alphas_cumprod();
    std::vector<S> x_ve = dummy_sample<S>();
    const S a0 = static_cast<S>(acp[static_cast<std::size_t>(ddim.timesteps()[0])]);
    for (S& v : x_ve) v /= std::sqrt(a0);
    const auto denoiser = [&](vdt::Span<const S> x, const vd::Step<S>& t_step, vdt::Span<S> out) {
      const S t = t_step.model_time;
      const S a = static_cast<S>(acp[static_cast<std::size_t>(t)]);
      for (std::size_t i = 0; i < x.size(); ++i) {
        const S xv = x[i] * std::sqrt(a);
        const S eps = xv * t / (t + 1);
        out[i] = (xv - std::sqrt(1 - a) * eps) / std::sqrt(a);
      }
      return vdt::Status{};
    };
    std::vector<S> work2(vd::denoise_workspace_size<decltype(ei)>(kDummy));
    REQUIRE(vd::denoise(ei, denoiser, unused, vdt::Span<S>(x_ve), vdt::Workspace<S>(work2)).is_ok());
    std::vector<double> want(x_vp.begin(), x_vp.end());
    CHECK(scaled_err(x_ve, want) <= (sizeof(S) == 4 ? 2e-6 : 1e-12));
    CHECK(sum_abs(x_vp) > 1);  // a non-trivial result
  }
}

TEST_CASE_TEMPLATE("exponential integrator 2M is DPM-Solver++ midpoint order 2 under the VE <-> VP map", S, float,
                   double) {
  // The same VE sigmas (DPM-Solver's float32 table), the VP model wrapped as a denoiser with
  // alpha = 1 / sqrt(1 + sigma^2); DPM-Solver takes first-order steps at the start and at the final
  // sigma = 0, where k-diffusion's 2M does too. Tolerance as above: 1e-12 double, 2e-6 float.
  for (const int n : {10, 25}) {
    vd::DpmSolverMultistep<S, kDummy> dpm;
    REQUIRE(dpm.set_timesteps(n).is_ok());
    std::vector<S> x_vp = dummy_sample<S>(), out(kDummy);
    for (int t : dpm.timesteps()) {
      REQUIRE(dummy_model<S>(x_vp, static_cast<S>(t), out).is_ok());
      REQUIRE(dpm.step(out, t, x_vp, x_vp).is_ok());
    }
    std::vector<S> sigmas(dpm.sigmas().begin(), dpm.sigmas().end());
    std::vector<S> times(dpm.timesteps().begin(), dpm.timesteps().end());
    vd::ExponentialIntegrator<S, kDummy> ei(vd::IntegratorOrder::second);
    REQUIRE(ei.set_sigmas(sigmas, times).is_ok());
    std::vector<S> x_ve = dummy_sample<S>();
    for (S& v : x_ve) v *= std::sqrt(sigmas[0] * sigmas[0] + 1);
    int step = 0;
    const auto denoiser = [&](vdt::Span<const S> x, const vd::Step<S>& t_step, vdt::Span<S> d) {
      const S t = t_step.model_time;
      const S sigma = sigmas[static_cast<std::size_t>(step++)];
      const S alpha = 1 / std::sqrt(sigma * sigma + 1), sigma_t = sigma * alpha;
      for (std::size_t i = 0; i < x.size(); ++i) {
        const S xv = x[i] * alpha;
        d[i] = (xv - sigma_t * (xv * t / (t + 1))) / alpha;
      }
      return vdt::Status{};
    };
    vd::FixedNoise<S> none;
    std::vector<S> work(vd::denoise_workspace_size<decltype(ei)>(kDummy));
    REQUIRE(vd::denoise(ei, denoiser, none, vdt::Span<S>(x_ve), vdt::Workspace<S>(work)).is_ok());
    std::vector<double> want(x_vp.begin(), x_vp.end());
    CAPTURE(n);
    CHECK(scaled_err(x_ve, want) <= (sizeof(S) == 4 ? 2e-6 : 1e-12));
  }
}

TEST_CASE("float and double runs agree, and FixedNoise replays GaussianNoise bit for bit") {
  // float vs double DDIM (eta 1, with variance noise): 1e-5 of the scale, about 80 float ulp; the
  // epsilon-to-x0 division by sqrt(acp) amplifies float rounding by up to 1/sqrt(acp[900]) ~ 20.
  vd::DdimConfig c;
  LoopSettings loop;
  loop.eta = 1.0;
  loop.noise_seed = 5;
  const auto xf = run_ddim<float>(c, loop);
  const auto xd = run_ddim<double>(c, loop);
  CHECK(scaled_err(xf, std::vector<double>(xd.begin(), xd.end())) <= 1e-5);

  // The same run with the noise replayed from a buffer the Gaussian source filled.
  std::vector<float> buffer(kDummy * 10);
  vd::GaussianNoise<float> g(5);
  REQUIRE(g.fill(buffer).is_ok());
  vd::FixedNoise<float> fixed(buffer);
  vd::Ddim<float> ddim;
  REQUIRE(ddim.set_timesteps(10).is_ok());
  std::vector<float> x = dummy_sample<float>(), work(vd::denoise_workspace_size<vd::Ddim<float>>(kDummy));
  vd::DenoiseOptions options;
  options.eta = 1.0;
  REQUIRE(vd::denoise(ddim, dummy_step_model<float>, fixed, vdt::Span<float>(x), vdt::Workspace<float>(work), options).is_ok());
  CHECK(std::memcmp(x.data(), xf.data(), kDummy * sizeof(float)) == 0);
  CHECK(fixed.offset() == buffer.size());
  // Exhausted: an 11th step would need more noise than the buffer holds.
  std::vector<float> more(kDummy);
  const vdt::Status st = fixed.fill(more);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()).find("FixedNoise exhausted") != std::string::npos);
}

TEST_CASE("truncated diffusion starts from a given state at an intermediate step") {
  // The loop started at step 5 from a state equals steps 5.. taken by hand from that state, and
  // its first step is first order (no history from before the start), as k-diffusion's would be.
  const auto model = [](vdt::Span<const double> x, const vd::Step<double>& sigma_step, vdt::Span<double> d) {
    const double sigma = sigma_step.model_time;
    for (std::size_t i = 0; i < x.size(); ++i) d[i] = x[i] / (1 + sigma * sigma) + 0.1 * static_cast<double>(i);
    return vdt::Status{};
  };
  std::vector<double> start(12), out(12);
  for (std::size_t i = 0; i < 12; ++i) start[i] = 3.0 * std::sin(static_cast<double>(i));
  vd::ExponentialIntegrator<double, 12> loop_ei(vd::IntegratorOrder::second), hand(vd::IntegratorOrder::second),
      first(vd::IntegratorOrder::first);
  std::vector<double> work(vd::denoise_workspace_size<decltype(loop_ei)>(12));
  for (auto* ei : {&loop_ei, &hand, &first}) REQUIRE(ei->set_karras(12, 0.01, 10.0).is_ok());
  const int k = loop_ei.step_for_sigma(3.0);  // the first sigma at or below the proposal's noise
  REQUIRE(k > 0);
  CHECK(loop_ei.sigmas()[static_cast<std::size_t>(k)] <= 3.0);
  CHECK(loop_ei.sigmas()[static_cast<std::size_t>(k - 1)] > 3.0);

  std::vector<double> x = start;
  vd::FixedNoise<double> none;
  vd::DenoiseOptions opts;
  opts.first_step = k;
  REQUIRE(vd::denoise(loop_ei, model, none, vdt::Span<double>(x), vdt::Workspace<double>(work), opts).is_ok());

  std::vector<double> y = start, y1 = start;
  hand.begin(k);
  REQUIRE(model(y1, first.step_descriptor(k), out).is_ok());
  REQUIRE(first.step(k, out, y1).is_ok());
  for (int i = k; i < hand.num_steps(); ++i) {
    REQUIRE(model(y, hand.step_descriptor(i), out).is_ok());
    REQUIRE(hand.step(i, out, y).is_ok());
    if (i == k) CHECK(y == y1);  // step k is first order
  }
  CHECK(x == y);
  // The last step goes to sigma = 0 and returns the model's prediction: x = D(x_prev, sigma_last).
  CHECK(loop_ei.sigmas()[static_cast<std::size_t>(loop_ei.num_steps())] == 0.0);
}

TEST_CASE("get_velocity is the v_prediction target, and the step to sigma = 0 returns the prediction") {
  // x_t = add_noise(x0, eps, t) and v = get_velocity(x0, eps, t) make the v_prediction x0 equal
  // x0: sqrt(a) x_t - sqrt(1 - a) v = x0 exactly in real arithmetic; 1e-15 relative in double.
  vd::DdimConfig c;
  c.prediction_type = vd::PredictionType::v_prediction;
  c.clip_sample = false;
  vd::Ddim<double> ddim;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(10).is_ok());
  std::vector<double> x0(12), eps(12), xt(12), v(12), prev(12), got(12);
  vd::GaussianNoise<double> g(8);
  REQUIRE(g.fill(eps).is_ok());
  for (std::size_t i = 0; i < 12; ++i) x0[i] = 0.3 * static_cast<double>(i) - 1.0;
  for (const int t : {900, 500, 100}) {
    REQUIRE(ddim.add_noise(x0, eps, t, xt).is_ok());
    REQUIRE(ddim.get_velocity(x0, eps, t, v).is_ok());
    REQUIRE(ddim.step(v, t, xt, prev, got).is_ok());
    for (std::size_t i = 0; i < 12; ++i) CHECK(std::fabs(got[i] - x0[i]) <= 1e-15 * 4);
  }
  // The exponential integrator's last step (to sigma = 0) and DPM-Solver's (final zero) return D.
  vd::ExponentialIntegrator<double, 12> ei(vd::IntegratorOrder::second);
  REQUIRE(ei.set_karras(5, 0.1, 10.0).is_ok());
  std::vector<double> x(12, 1.0), d(12);
  for (int i = 0; i < 4; ++i) {
    for (std::size_t k = 0; k < 12; ++k) d[k] = 0.5 * x[k] + 0.01 * static_cast<double>(i);
    REQUIRE(ei.step(i, d, x).is_ok());
  }
  for (std::size_t k = 0; k < 12; ++k) d[k] = 0.25 * x[k] - 0.125;
  REQUIRE(ei.step(4, d, x).is_ok());
  CHECK(x == d);
}

TEST_CASE("forward process with custom noise, then standardised") {
  vd::Ddim<double> ddim;
  std::vector<double> x0(12), eps(12), noisy(12);
  for (std::size_t i = 0; i < 12; ++i) x0[i] = static_cast<double>(i) * 0.5;
  vd::GaussianNoise<double> g(3);
  REQUIRE(vd::forward_noise(ddim, vdt::Span<const double>(x0), 500, g, vdt::Span<double>(eps),
                            vdt::Span<double>(noisy)).is_ok());
  const double a = static_cast<double>(ddim.alphas_cumprod()[500]);
  for (std::size_t i = 0; i < 12; ++i) CHECK(noisy[i] == doctest::Approx(std::sqrt(a) * x0[i] + std::sqrt(1 - a) * eps[i]));
  // Standardise a batch of noised paths per component: mean 0, std 1 afterwards; the inverse restores.
  std::vector<double> batch(12 * 64);
  for (std::size_t p = 0; p < 64; ++p) {
    REQUIRE(vd::forward_noise(ddim, vdt::Span<const double>(x0), 300, g, vdt::Span<double>(eps),
                              vdt::Span<double>(batch.data() + p * 12, 12)).is_ok());
  }
  const std::vector<double> original = batch;
  vd::Standardizer<double, 12> z;
  REQUIRE(z.fit(batch).is_ok());
  REQUIRE(z.standardize(batch).is_ok());
  for (std::size_t i = 0; i < 12; ++i) {
    double m = 0, ss = 0;
    for (std::size_t p = 0; p < 64; ++p) m += batch[p * 12 + i];
    m /= 64;
    for (std::size_t p = 0; p < 64; ++p) ss += (batch[p * 12 + i] - m) * (batch[p * 12 + i] - m);
    CHECK(std::fabs(m) < 1e-12);
    CHECK(std::sqrt(ss / 63) == doctest::Approx(1.0).epsilon(1e-12));
  }
  REQUIRE(z.unstandardize(batch).is_ok());
  for (std::size_t k = 0; k < batch.size(); ++k) CHECK(batch[k] == doctest::Approx(original[k]).epsilon(1e-12));
}

// ---- noise sources ------------------------------------------------------------------------------------

namespace {

struct Moments {
  std::vector<double> mean, cov;
};

template <class Source>
Moments sample_moments(Source& source, std::size_t D, std::size_t count) {
  std::vector<double> draws(D * count);
  std::vector<typename Source::scalar_type> buf(D * 1000);
  for (std::size_t done = 0; done < count; done += 1000) {
    REQUIRE(source.fill(buf).is_ok());
    for (std::size_t k = 0; k < buf.size(); ++k) draws[done * D + k] = static_cast<double>(buf[k]);
  }
  Moments m{std::vector<double>(D), std::vector<double>(D * D)};
  for (std::size_t p = 0; p < count; ++p) {
    for (std::size_t i = 0; i < D; ++i) m.mean[i] += draws[p * D + i] / static_cast<double>(count);
  }
  for (std::size_t p = 0; p < count; ++p) {
    for (std::size_t i = 0; i < D; ++i) {
      for (std::size_t j = 0; j < D; ++j) {
        m.cov[i * D + j] +=
            (draws[p * D + i] - m.mean[i]) * (draws[p * D + j] - m.mean[j]) / static_cast<double>(count - 1);
      }
    }
  }
  return m;
}

// Sampling bounds at 5 standard errors: mean_i within 5 sqrt(S_ii / N), cov_ij within
// 5 sqrt((S_ii S_jj + S_ij^2) / N) (the Gaussian variance of a sample covariance).
void check_moments(const Moments& got, const std::vector<double>& mean, const std::vector<double>& cov,
                   std::size_t D, std::size_t N) {
  for (std::size_t i = 0; i < D; ++i) {
    CHECK(std::fabs(got.mean[i] - mean[i]) <= 5 * std::sqrt(cov[i * D + i] / static_cast<double>(N)));
    for (std::size_t j = 0; j < D; ++j) {
      const double se = std::sqrt((cov[i * D + i] * cov[j * D + j] + cov[i * D + j] * cov[i * D + j]) /
                                  static_cast<double>(N));
      CHECK(std::fabs(got.cov[i * D + j] - cov[i * D + j]) <= 5 * se);
    }
  }
}

// A correlated 12-dimensional sigma_VLM: residuals that grow along the path, x and y correlated.
std::vector<double> example_covariance(std::vector<double>& mean) {
  constexpr std::size_t D = 12;
  std::vector<double> L(D * D), cov(D * D);
  vdt::PhiloxStream rng(2024);
  for (std::size_t i = 0; i < D; ++i) {
    for (std::size_t j = 0; j <= i; ++j) L[i * D + j] = (i == j ? 0.2 + 0.1 * static_cast<double>(i) : 0.05 * rng.normal<double>());
  }
  for (std::size_t i = 0; i < D; ++i) {
    for (std::size_t j = 0; j < D; ++j) {
      for (std::size_t k = 0; k < D; ++k) cov[i * D + j] += L[i * D + k] * L[j * D + k];
    }
  }
  mean.assign(D, 0);
  for (std::size_t i = 0; i < D; ++i) mean[i] = (i % 2 == 0 ? 0.1 : -0.1) * static_cast<double>(i);
  return cov;
}

}  // namespace

TEST_CASE("FittedGaussianNoise reproduces its fitted mean and covariance") {
  constexpr std::size_t D = 12, N = 100000;
  std::vector<double> mean;
  const std::vector<double> cov = example_covariance(mean);
  vd::FittedGaussianNoise<double, D> noise(vd::Whitening::as_fitted, 77);
  REQUIRE(noise.fit(mean, cov).is_ok());
  check_moments(sample_moments(noise, D, N), mean, cov, D, N);

  // Whitening::centred_scaled: zero mean, covariance / s^2 * target^2 with s^2 = trace / D.
  double trace = 0;
  for (std::size_t i = 0; i < D; ++i) trace += cov[i * D + i];
  const double target = 0.5, k = target * target / (trace / D);
  std::vector<double> scaled(D * D), zero(D, 0.0), identity(D * D, 0.0);
  for (std::size_t i = 0; i < D * D; ++i) scaled[i] = cov[i] * k;
  noise.set_whitening(vd::Whitening::centred_scaled, target);
  check_moments(sample_moments(noise, D, N), zero, scaled, D, N);
  // Whitening::centred_whitened: N(0, I).
  for (std::size_t i = 0; i < D; ++i) identity[i * D + i] = 1;
  noise.set_whitening(vd::Whitening::centred_whitened);
  check_moments(sample_moments(noise, D, N), zero, identity, D, N);
  // The float source rounds the same draws.
  vd::FittedGaussianNoise<float, D> nf(vd::Whitening::as_fitted, 77);
  vd::FittedGaussianNoise<double, D> nd(vd::Whitening::as_fitted, 77);
  REQUIRE(nf.fit(mean, cov).is_ok());
  REQUIRE(nd.fit(mean, cov).is_ok());
  std::vector<float> bf(D * 3);
  std::vector<double> bd(D * 3);
  REQUIRE(nf.fill(bf).is_ok());
  REQUIRE(nd.fill(bd).is_ok());
  for (std::size_t i = 0; i < bf.size(); ++i) CHECK(bf[i] == static_cast<float>(bd[i]));
}

TEST_CASE("BootstrapNoise resamples the observed residuals") {
  constexpr std::size_t D = 12, M = 4000, N = 100000;
  std::vector<double> mean;
  const std::vector<double> cov = example_covariance(mean);
  vd::FittedGaussianNoise<double, D> source(vd::Whitening::as_fitted, 5);
  REQUIRE(source.fit(mean, cov).is_ok());
  std::vector<double> residuals(D * M);
  REQUIRE(source.fill(residuals).is_ok());
  // Heavy-tail half the components so the bootstrap is not Gaussian.
  for (std::size_t p = 0; p < M; ++p) residuals[p * D + 3] = std::pow(residuals[p * D + 3], 3);
  vd::BootstrapNoise<double, D> boot(vd::Whitening::as_fitted, 9);
  REQUIRE(boot.fit(residuals).is_ok());
  // Every draw is one of the observed vectors.
  std::vector<double> one(D);
  for (int rep = 0; rep < 50; ++rep) {
    REQUIRE(boot.fill(one).is_ok());
    bool found = false;
    for (std::size_t p = 0; p < M && !found; ++p) found = std::equal(one.begin(), one.end(), residuals.begin() + static_cast<std::ptrdiff_t>(p * D));
    CHECK(found);
  }
  // The resampled moments are the data's (the empirical distribution's) within sampling bounds.
  vd::FittedGaussianNoise<double, D> dummy(vd::Whitening::as_fitted);
  Moments data{std::vector<double>(D), std::vector<double>(D * D)};
  for (std::size_t i = 0; i < D; ++i) data.mean[i] = boot.mean()[i];
  for (std::size_t p = 0; p < M; ++p) {
    for (std::size_t i = 0; i < D; ++i) {
      for (std::size_t j = 0; j < D; ++j) {
        data.cov[i * D + j] += (residuals[p * D + i] - data.mean[i]) * (residuals[p * D + j] - data.mean[j]) / M;
      }
    }
  }
  const Moments got = sample_moments(boot, D, N);
  for (std::size_t i = 0; i < D; ++i) {
    if (i == 3) continue;  // the cubed component's covariance error is not Gaussian; its mean is checked below
    for (std::size_t j = 0; j < D; ++j) {
      if (j == 3) continue;
      const double se = std::sqrt((data.cov[i * D + i] * data.cov[j * D + j] + data.cov[i * D + j] * data.cov[i * D + j]) / N);
      CHECK(std::fabs(got.cov[i * D + j] - data.cov[i * D + j]) <= 5 * se);
    }
  }
  for (std::size_t i = 0; i < D; ++i) CHECK(std::fabs(got.mean[i] - data.mean[i]) <= 5 * std::sqrt(data.cov[i * D + i] / N));
}

namespace {
struct UserNoise {  // a user type that meets the requirements
  using scalar_type = float;
  vdt::Status fill(vdt::Span<float> out) {
    for (float& v : out) v = 0.25f;
    return {};
  }
};
struct NotNoise {
  using scalar_type = float;
  void fill(vdt::Span<float>) {}
};
}  // namespace

TEST_CASE("a user noise type is accepted when it meets the requirements") {
  static_assert(vd::is_noise_source_v<UserNoise>);
  static_assert(!vd::is_noise_source_v<NotNoise>);
  static_assert(!vd::is_noise_source_v<int>);
  static_assert(vd::is_noise_source_v<vd::GaussianNoise<double>> && vd::is_noise_source_v<vd::FixedNoise<float>> &&
                vd::is_noise_source_v<vd::FittedGaussianNoise<float, 12>> && vd::is_noise_source_v<vd::BootstrapNoise<float, 2>>);
#if defined(__cpp_concepts) && __cpp_concepts >= 201907L
  static_assert(vd::NoiseSource<UserNoise> && !vd::NoiseSource<NotNoise>);
#endif
  vd::Ddim<float> ddim;
  REQUIRE(ddim.set_timesteps(5).is_ok());
  std::vector<float> x(12, 0.5f), work(vd::denoise_workspace_size<vd::Ddim<float>>(12));
  UserNoise user;
  vd::DenoiseOptions o;
  o.eta = 1.0;
  const auto model = [](vdt::Span<const float> xs, const vd::Step<float>&, vdt::Span<float> out) {
    for (std::size_t i = 0; i < xs.size(); ++i) out[i] = 0.1f * xs[i];
    return vdt::Status{};
  };
  REQUIRE(vd::denoise(ddim, model, user, vdt::Span<float>(x), vdt::Workspace<float>(work), o).is_ok());
  CHECK(std::isfinite(x[0]));
}

// ---- allocation and bad input ---------------------------------------------------------------------

TEST_CASE("set_timesteps, step and the reverse loop never allocate") {
  vd::Ddim<float, vd::kAnySampleSize, 100> ddim;
  vd::DpmSolverMultistep<float, 12, 100> dpm;
  vd::ExponentialIntegrator<float, 12, 100> ei;
  std::vector<double> mean;
  const std::vector<double> cov = example_covariance(mean);
  vd::FittedGaussianNoise<float, 12> noise(vd::Whitening::as_fitted, 1);
  REQUIRE(noise.fit(mean, cov).is_ok());
  std::array<float, 12> x{}, out{}, x0{};
  std::array<float, vd::denoise_workspace_size<decltype(ddim)>(12)> work{};
  for (std::size_t i = 0; i < 12; ++i) x[i] = 0.1f * static_cast<float>(i);
  const auto model = [](vdt::Span<const float> xs, const vd::Step<float>&, vdt::Span<float> o) {
    for (std::size_t i = 0; i < xs.size(); ++i) o[i] = 0.5f * xs[i];
    return vdt::Status{};
  };
  vdt::testing::AllocationScope scope;
  CHECK(ddim.set_timesteps(50).is_ok());
  CHECK(ddim.step(out, ddim.timesteps()[0], x, x, x0).is_ok());
  vd::DenoiseOptions o;
  o.eta = 0.5;
  CHECK(vd::denoise(ddim, model, noise, vdt::Span<float>(x), vdt::Workspace<float>(work), o).is_ok());
  CHECK(dpm.set_timesteps(20).is_ok());
  CHECK(dpm.step(out, dpm.timesteps()[0], x, x).is_ok());
  CHECK(vd::denoise(dpm, model, noise, vdt::Span<float>(x), vdt::Workspace<float>(work)).is_ok());
  CHECK(ei.set_karras(20, 0.01f, 20.0f).is_ok());
  CHECK(vd::denoise(ei, model, noise, vdt::Span<float>(x), vdt::Workspace<float>(work)).is_ok());
  CHECK(ei.set_vp(ddim.schedule(), ddim.timesteps()).is_ok());
  CHECK(noise.fill(vdt::Span<float>(work.data(), 36)).is_ok());
  CHECK(scope.counts().total() == 0);
}

TEST_CASE("bad input gets a Status naming what and where") {
  vd::Ddim<float> ddim;
  vdt::Status st = ddim.set_timesteps(1001);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()) == "num_inference_steps (1001) cannot be larger than num_train_timesteps (1000)");
  vd::Ddim<float, vd::kAnySampleSize, 10> small;
  CHECK(small.set_timesteps(11).code() == vdt::Errc::capacity_exceeded);
  CHECK(vd::DpmSolverMultistep<float, 4>().set_timesteps(2000).code() == vdt::Errc::out_of_range);

  vd::PredictionType p{};
  st = vd::parse("eps", p);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "prediction_type 'eps' is not one of epsilon, sample, v_prediction");
  vd::TimestepSpacing s{};
  CHECK(std::string(vd::parse("Leading", s).message()) ==
        "timestep_spacing 'Leading' is not one of leading, trailing, linspace");
  CHECK(vd::parse("squaredcos_cap_v2", p).code() == vdt::Errc::invalid_argument);
  vd::BetaSchedule b{};
  CHECK(vd::parse("squaredcos_cap_v2", b).is_ok());
  CHECK(b == vd::BetaSchedule::squaredcos_cap_v2);
  CHECK(vd::to_string(vd::PredictionType::v_prediction) == "v_prediction");

  REQUIRE(ddim.set_timesteps(10).is_ok());
  std::array<float, 12> x{}, out{}, x0{};
  out[7] = NAN;
  st = ddim.step(out, 900, x, x, x0);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(std::string(st.message()) == "model_output[7] is nan");
  vd::DpmSolverMultistep<float, 12> dpm;
  REQUIRE(dpm.set_timesteps(10).is_ok());
  CHECK(dpm.step(out, 999, x, x).code() == vdt::Errc::not_finite);
  vd::ExponentialIntegrator<float, 12> ei;
  REQUIRE(ei.set_karras(5, 0.1f, 10.0f).is_ok());
  CHECK(ei.step(0, out, x).code() == vdt::Errc::not_finite);
  out[7] = 0;
  std::array<float, 11> short_x{};
  CHECK(std::string(ddim.step(out, 900, short_x, short_x, x0).message()) ==
        "model_output has 12 elements, sample has 11");
  CHECK(ddim.step(out, 1000, x, x, x0).code() == vdt::Errc::out_of_range);
  CHECK(ddim.step(out, 900, x, x, x).code() == vdt::Errc::invalid_argument);  // x0 aliases sample
  vd::DdimStepOptions<float> eta;
  eta.eta = 1;
  CHECK(ddim.step(out, 900, x, x, x0, eta).code() == vdt::Errc::invalid_argument);  // no variance noise
  std::array<float, 24> big{};
  CHECK(dpm.step(big, 999, big, big).code() == vdt::Errc::capacity_exceeded);

  // Covariances FittedGaussianNoise refuses.
  vd::FittedGaussianNoise<double, 2> noise(vd::Whitening::as_fitted);
  const double mean[2] = {0, 0};
  const double indefinite[4] = {1, 2, 2, 1};
  st = noise.fit(mean, indefinite);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) ==
        "covariance (2x2) is not positive definite: its Cholesky factorisation (Eigen::LLT) fails at column 1, "
        "whose pivot cov[1,1] - sum_j L[1,j]^2 is -3");
  const double asymmetric[4] = {1, 0.5, 0.2, 1};
  CHECK(std::string(noise.fit(mean, asymmetric).message()).find("not symmetric at [0,1]") != std::string::npos);
  const double nan_cov[4] = {1, 0, 0, NAN};
  CHECK(noise.fit(mean, nan_cov).code() == vdt::Errc::not_finite);
  std::array<double, 3> odd{};
  CHECK(noise.fill(odd).code() == vdt::Errc::invalid_argument);  // not fitted
  const double good[4] = {1, 0, 0, 1};
  REQUIRE(noise.fit(mean, good).is_ok());
  CHECK(noise.fill(odd).code() == vdt::Errc::shape_mismatch);

  // Config text.
  vd::DdimConfig text;
  CHECK(vd::set_fields(text, "prediction_type=v_prediction,timestep_spacing=trailing,beta_end=1e-2").is_ok());
  CHECK((text.prediction_type == vd::PredictionType::v_prediction && text.timestep_spacing == vd::TimestepSpacing::trailing &&
         text.beta_end == 1e-2));
  CHECK(std::string(vd::set_fields(text, "clip_sample=maybe").message()) == "clip_sample: 'maybe' is not true or false");
  CHECK(std::string(vd::set_fields(text, "beta_end=0.02x").message()) == "beta_end: '0.02x' is not a number");
  CHECK(std::string(vd::set_fields(text, "steps_offset=1.5").message()) == "steps_offset: '1.5' is not an integer");
  CHECK(std::string(vd::set_fields(text, "solver_order=2").message()) == "unknown DDIMScheduler field 'solver_order'");
  CHECK(std::string(vd::set_fields(text, "clip_sample").message()) == "config item 'clip_sample' has no '='");
  // A repeated key is refused, not last-wins; the first value has already been set.
  vd::DdimConfig twice;
  const vdt::Status repeated = vd::set_fields(twice, "steps_offset=1,clip_sample=false,steps_offset=2");
  CHECK(std::string(repeated.message()) == "config field 'steps_offset' given twice");
  CHECK(twice.steps_offset == 1);
  vd::DpmSolverMultistepConfig dpm_text;
  CHECK(vd::set_fields(dpm_text, "lambda_min_clipped=-inf,solver_type=heun").is_ok());
  CHECK((std::isinf(dpm_text.lambda_min_clipped) && dpm_text.solver_type == vd::SolverType::heun));
  CHECK(vd::set_fields(dpm_text, "solver_type=bdf").code() == vdt::Errc::invalid_argument);

  // Schedules and configs.
  vd::DdimConfig c;
  c.beta_schedule = vd::BetaSchedule::trained;
  CHECK(ddim.configure(c).code() == vdt::Errc::shape_mismatch);
  c.beta_schedule = vd::BetaSchedule::linear;
  c.num_train_timesteps = 2000;
  CHECK(ddim.configure(c).code() == vdt::Errc::capacity_exceeded);
  CHECK(ei.set_karras(5, 10.0f, 1.0f).code() == vdt::Errc::invalid_argument);
  c.num_train_timesteps = 1000;
  c.beta_end = 2.0;
  CHECK(std::string(ddim.configure(c).message()).find("is outside [0, 1] (beta_start 0.0001, beta_end 2)") !=
        std::string::npos);
  c.beta_end = 0.02;
  c.steps_offset = 1000;
  CHECK(ddim.configure(c).code() == vdt::Errc::invalid_argument);
  const float rising[3] = {1, 2, 0};
  CHECK(std::string(ei.set_sigmas(rising).message()) == "sigmas must decrease: sigmas[1] = 2 after 1");
  vd::DenoiseOptions o;
  o.first_step = 99;
  std::array<float, 36> work{};
  vd::FixedNoise<float> none;
  REQUIRE(ddim.configure(vd::DdimConfig{}).is_ok());
  REQUIRE(ddim.set_timesteps(10).is_ok());
  const auto model = [](vdt::Span<const float>, const vd::Step<float>&, vdt::Span<float>) { return vdt::Status{}; };
  CHECK(vd::denoise(ddim, model, none, vdt::Span<float>(x), vdt::Workspace<float>(work), o).code() ==
        vdt::Errc::out_of_range);
}

// ---- semantic checks (issue 11): each refusal names its field, in root-cause order ---------------

TEST_CASE("a steps_offset that walks past the schedule table is refused naming it") {
  vd::DdimConfig c;
  c.steps_offset = 950;  // valid on its own (< num_train_timesteps), but 9 * 100 + 950 = 1850
  vd::Ddim<double> ddim;
  REQUIRE(ddim.configure(c).is_ok());
  vdt::Status st = ddim.set_timesteps(10);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()) ==
        "steps_offset 950 puts timestep 1850 past the end of the schedule table (num_train_timesteps = 1000)");
  CHECK(ddim.timesteps().empty());
  CHECK(ddim.num_inference_steps() == 0);
  // The largest offset that fits: 900 + 99 = 999, the last entry of alphas_cumprod.
  c.steps_offset = 99;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(10).is_ok());
  CHECK(ddim.timesteps()[0] == 999);
  c.steps_offset = 100;
  REQUIRE(ddim.configure(c).is_ok());
  CHECK(std::string(ddim.set_timesteps(10).message()).find("steps_offset 100 puts timestep 1000 past") == 0);
  // The exponential integrator driven by DDIM's timesteps never sees the bad table.
  vd::ExponentialIntegrator<double, 2> ei;
  CHECK(ei.set_vp(ddim.schedule(), ddim.timesteps()).code() == vdt::Errc::invalid_argument);  // no timesteps

  vd::DpmSolverMultistepConfig d;
  d.timestep_spacing = vd::TimestepSpacing::leading;
  d.steps_offset = 950;  // 10 * (1000 / 11) + 950
  vd::DpmSolverMultistep<double, 2> dpm;
  REQUIRE(dpm.configure(d).is_ok());
  st = dpm.set_timesteps(10);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()) ==
        "steps_offset 950 puts timestep 1850 past the end of the schedule table (num_train_timesteps = 1000)");
  CHECK(dpm.sigmas().empty());
  d.steps_offset = 99;  // 900 + 99
  REQUIRE(dpm.configure(d).is_ok());
  REQUIRE(dpm.set_timesteps(10).is_ok());
  CHECK(dpm.timesteps()[0] == 999);
}

TEST_CASE("repeated timesteps and sigmas (a step of h = 0) are refused by every scheduler") {
  // diffusers' linspace spacing with 1000 of 1000 steps: round(linspace(0, 999, 1001)) holds 500
  // twice (numpy rounds 499.5 to even).
  vd::DpmSolverMultistep<double, 2> dpm;
  vdt::Status st = dpm.set_timesteps(1000);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) ==
        "num_inference_steps 1000 with linspace spacing repeats timestep 500 (timesteps[499] and [500]): a step of h = "
        "0 does not move or divides by zero");
  CHECK(dpm.num_inference_steps() == 0);
  REQUIRE(dpm.set_timesteps(999).is_ok());  // 999, 998, ..., 1: no repeat
  CHECK(dpm.timesteps().size() == 999);

  // leading spacing with n + 1 > T: step_ratio = T // (n + 1) = 0 makes every timestep 0.
  vd::DpmSolverMultistepConfig c;
  c.timestep_spacing = vd::TimestepSpacing::leading;
  REQUIRE(dpm.configure(c).is_ok());
  CHECK(std::string(dpm.set_timesteps(1000).message()).find("leading spacing repeats timestep 0 (timesteps[0] and [1])") !=
        std::string::npos);

  // trailing spacing ends at timestep 0; final_sigmas_type sigma_min is the sigma of timestep 0.
  c.timestep_spacing = vd::TimestepSpacing::trailing;
  c.final_sigmas_type = vd::FinalSigmas::sigma_min;
  REQUIRE(dpm.configure(c).is_ok());
  st = dpm.set_timesteps(1000);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()).find("the final sigma ") == 0);
  CHECK(std::string(st.message()).find("(final_sigmas_type sigma_min) does not fall below") != std::string::npos);
  c.final_sigmas_type = vd::FinalSigmas::zero;
  REQUIRE(dpm.configure(c).is_ok());
  CHECK(dpm.set_timesteps(1000).is_ok());

  // Distinct timesteps of one sigma: trained betas that are 0 on (500, 599] keep alphas_cumprod
  // constant there, so linspace's 599 -> 500 step does not move.
  std::vector<float> betas(1000, 0.01f);
  for (int t = 501; t <= 599; ++t) betas[static_cast<std::size_t>(t)] = 0.0f;
  vd::DpmSolverMultistepConfig trained;
  trained.beta_schedule = vd::BetaSchedule::trained;
  trained.trained_betas = vdt::Span<const float>(betas.data(), betas.size());
  REQUIRE(dpm.configure(trained).is_ok());
  st = dpm.set_timesteps(10);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()).find("(timestep 500) does not fall below sigmas[4] = ") != std::string::npos);
  CHECK(std::string(st.message()).find("(timestep 599)") != std::string::npos);
  CHECK(dpm.set_timesteps(9).is_ok());  // 999, 888, ..., 111: 555 is the only timestep in the flat stretch

  // The exponential integrator: a repeated VP timestep is named before the sigma it repeats.
  vd::ExponentialIntegrator<double, 2> ei;
  const vd::Ddim<double> vp;
  const vd::TrainSchedule<1000>& sched = vp.schedule();
  const int repeated[4] = {900, 500, 500, 100};
  st = ei.set_vp(sched, vdt::Span<const int>(repeated, 4));
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "timesteps must decrease: timesteps[2] = 500 after 500 (a step of h = 0 does not move)");
  CHECK(ei.num_steps() == 0);
  const double flat[4] = {2, 1, 1, 0};
  CHECK(std::string(ei.set_sigmas(vdt::Span<const double>(flat, 4)).message()) ==
        "sigmas must decrease: sigmas[2] = 1 after 1");

  // DDIM: its timesteps cannot repeat, but a step from alphas_cumprod = 1 divides by 1 - acp = 0
  // (beta_start = 0: diffusers computes 0 / 0 = NaN there), and epsilon prediction from a
  // zero-SNR table's alphas_cumprod = 0 divides by sqrt(acp) = 0.
  vd::DdimConfig z;
  z.beta_start = 0;
  z.clip_sample = false;
  vd::Ddim<double> ddim;
  REQUIRE(ddim.configure(z).is_ok());
  st = ddim.set_timesteps(10);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "timestep 0 has alphas_cumprod 1: the DDIM step divides by 1 - alphas_cumprod = 0");
  z.steps_offset = 1;  // the last step is now from timestep 1, where beta_1 > 0
  REQUIRE(ddim.configure(z).is_ok());
  CHECK(ddim.set_timesteps(10).is_ok());
  vd::DdimConfig snr;
  snr.rescale_betas_zero_snr = true;
  snr.timestep_spacing = vd::TimestepSpacing::trailing;
  REQUIRE(ddim.configure(snr).is_ok());
  st = ddim.set_timesteps(10);
  CHECK(std::string(st.message()) ==
        "timestep 999 has alphas_cumprod 0: epsilon prediction divides by sqrt(alphas_cumprod) = 0");
  snr.prediction_type = vd::PredictionType::v_prediction;  // diffusers' advice for zero SNR
  REQUIRE(ddim.configure(snr).is_ok());
  CHECK(ddim.set_timesteps(10).is_ok());
}

TEST_CASE("num_train_timesteps <= 0 is named before anything derived from it") {
  for (const int T : {0, -3}) {
    CAPTURE(T);
    vd::DdimConfig c;
    c.num_train_timesteps = T;
    c.beta_start = NAN;  // also wrong, but the table size is the root cause
    const std::string want = "num_train_timesteps must be positive, got " + std::to_string(T);
    vd::Ddim<double> ddim;
    vdt::Status st = ddim.configure(c);
    CHECK(st.code() == vdt::Errc::invalid_argument);
    CHECK(std::string(st.message()) == want);
    vd::DpmSolverMultistepConfig d;
    d.num_train_timesteps = T;
    vd::DpmSolverMultistep<double, 2> dpm;
    st = dpm.configure(d);
    CHECK(std::string(st.message()) == want);
    vd::TrainSchedule<16> s;
    CHECK(std::string(s.configure(d).message()) == want);
    CHECK(vd::set_fields(c, "num_train_timesteps=" + std::to_string(T)).is_ok());  // text is checked by configure
  }
  vd::DdimConfig big;
  big.num_train_timesteps = 2000;
  big.beta_end = INFINITY;
  CHECK(vd::Ddim<double>().configure(big).code() == vdt::Errc::capacity_exceeded);  // size before finiteness
}

TEST_CASE("NaN and infinity in a floating config field are refused by name") {
  const auto ddim_refuses = [](double vd::DdimConfig::*field, const char* name) {
    for (const double bad : {double(NAN), double(INFINITY), -double(INFINITY)}) {
      vd::DdimConfig c;
      c.*field = bad;
      const vdt::Status st = vd::Ddim<double>().configure(c);
      CAPTURE(name);
      CAPTURE(st.message());
      CHECK(st.code() == vdt::Errc::not_finite);
      CHECK(std::string(st.message()).find(std::string(name) + " is ") == 0);
    }
  };
  ddim_refuses(&vd::DdimConfig::beta_start, "beta_start");
  ddim_refuses(&vd::DdimConfig::beta_end, "beta_end");
  ddim_refuses(&vd::DdimConfig::clip_sample_range, "clip_sample_range");
  ddim_refuses(&vd::DdimConfig::dynamic_thresholding_ratio, "dynamic_thresholding_ratio");  // even unused
  ddim_refuses(&vd::DdimConfig::sample_max_value, "sample_max_value");
  const auto dpm_refuses = [](double vd::DpmSolverMultistepConfig::*field, const char* name, double bad) {
    vd::DpmSolverMultistepConfig c;
    c.*field = bad;
    const vdt::Status st = vd::DpmSolverMultistep<double, 2>().configure(c);
    CAPTURE(st.message());
    CHECK(st.code() == vdt::Errc::not_finite);
    CHECK(std::string(st.message()).find(std::string(name) + " is ") == 0);
  };
  dpm_refuses(&vd::DpmSolverMultistepConfig::sample_max_value, "sample_max_value", NAN);
  dpm_refuses(&vd::DpmSolverMultistepConfig::dynamic_thresholding_ratio, "dynamic_thresholding_ratio", INFINITY);
  dpm_refuses(&vd::DpmSolverMultistepConfig::lambda_min_clipped, "lambda_min_clipped", NAN);
  dpm_refuses(&vd::DpmSolverMultistepConfig::lambda_min_clipped, "lambda_min_clipped", INFINITY);
  vd::DpmSolverMultistepConfig ok;
  ok.lambda_min_clipped = -INFINITY;  // the default: no clipping
  CHECK(vd::DpmSolverMultistep<double, 2>().configure(ok).is_ok());
  ok.lambda_min_clipped = 100;  // finite, but above every log-SNR
  vd::DpmSolverMultistep<double, 2> clipped;
  REQUIRE(clipped.configure(ok).is_ok());
  CHECK(std::string(clipped.set_timesteps(10).message()).find("lambda_min_clipped 100 clips every timestep") == 0);
  // A thresholding divisor of clamp(s, 1, sample_max_value) <= 0.
  vd::DdimConfig th;
  th.thresholding = true;
  th.sample_max_value = 0;
  CHECK(std::string(vd::Ddim<double>().configure(th).message()) == "sample_max_value must be positive, got 0");

  // Config text: from_chars reads nan and inf, so set_fields refuses them before configure.
  vd::DdimConfig text;
  vdt::Status st = vd::set_fields(text, "beta_start=nan");
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(std::string(st.message()) == "beta_start: 'nan' is not a finite number");
  CHECK(text.beta_start == 0.0001);  // untouched
  CHECK(std::string(vd::set_fields(text, "sample_max_value=-inf").message()) ==
        "sample_max_value: '-inf' is not a finite number");
  CHECK(std::string(vd::set_fields(text, "clip_sample_range=infinity").message()) ==
        "clip_sample_range: 'infinity' is not a finite number");
  CHECK(std::string(vd::set_fields(text, "beta_end=1e999").message()) == "beta_end: '1e999' is out of the range of a double");
  CHECK(std::string(vd::set_fields(text, "steps_offset=99999999999").message()) ==
        "steps_offset: '99999999999' is out of the range of an int");
  vd::DpmSolverMultistepConfig dtext;
  CHECK(vd::set_fields(dtext, "lambda_min_clipped=-inf").is_ok());
  CHECK(std::string(vd::set_fields(dtext, "lambda_min_clipped=inf").message()) ==
        "lambda_min_clipped: 'inf' is not a finite number");
  CHECK(std::string(vd::set_fields(dtext, "dynamic_thresholding_ratio=nan").message()) ==
        "dynamic_thresholding_ratio: 'nan' is not a finite number");
  CHECK(vd::set_fields(dtext, "beta_end=4.9e-324").is_ok());  // a subnormal is a number
  CHECK(dtext.beta_end == 4.9e-324);

  // eta: DDIM's step option and the reverse loop's.
  vd::Ddim<double> ddim;
  REQUIRE(ddim.set_timesteps(10).is_ok());
  std::array<double, 4> x{0.1, -0.2, 0.3, 0.0}, eps{0.5, 0.1, -0.4, 0.2}, x0{}, z{1, -1, 0.5, 0.25};
  vd::DdimStepOptions<double> o;
  o.variance_noise = z;
  for (const double bad : {double(NAN), double(INFINITY), -0.5}) {
    o.eta = bad;
    CAPTURE(bad);
    CHECK(std::string(ddim.step(eps, 900, x, x, x0, o).message()).find("eta must be finite and >= 0, got ") == 0);
  }
  CHECK(x[0] == 0.1);  // not stepped
  o.eta = 50;          // std_dev^2 = 2500 variance: 1 - acp_prev - std_dev^2 < 0 (sqrt would give NaN)
  st = ddim.step(eps, 900, x, x, x0, o);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()).find("eta 50 is too large at timestep 900") == 0);
  o.eta = 1;
  CHECK(ddim.step(eps, 900, x, x, x0, o).is_ok());
  vd::DenoiseOptions loop;
  loop.eta = NAN;  // DPM-Solver ignores eta, but a NaN there is still a caller's mistake
  vd::DpmSolverMultistep<double, 4> dpm;
  REQUIRE(dpm.set_timesteps(10).is_ok());
  std::array<double, 4> work{};
  vd::GaussianNoise<double> noise(1);
  const auto model = [](vdt::Span<const double>, const vd::Step<double>&, vdt::Span<double> out) {
    for (double& v : out) v = 0.1;
    return vdt::Status{};
  };
  CHECK(std::string(vd::denoise(dpm, model, noise, vdt::Span<double>(x), vdt::Workspace<double>(work), loop).message()) ==
        "denoise: eta must be finite and >= 0, got nan");

  // The exponential integrator's sigma range and rho.
  vd::ExponentialIntegrator<double, 2> ei;
  CHECK(std::string(ei.set_karras(10, NAN, 80.0).message()) == "sigma_min is nan; it must be finite");
  CHECK(std::string(ei.set_karras(10, 0.002, INFINITY).message()) == "sigma_max is inf; it must be finite");
  CHECK(std::string(ei.set_log_uniform(10, 0.002, NAN).message()) == "sigma_max is nan; it must be finite");
  CHECK(std::string(ei.set_karras(10, 0.002, 80.0, INFINITY).message()) == "rho is inf; it must be finite");
  CHECK(std::string(ei.set_karras(10, 0.002, 80.0, NAN).message()) == "rho is nan; it must be finite");
  const double two_sigmas[3] = {2, 1, 0}, nan_time[2] = {900, NAN};
  CHECK(std::string(ei.set_sigmas(vdt::Span<const double>(two_sigmas, 3), vdt::Span<const double>(nan_time, 2)).message()) ==
        "model_times[1] is nan");
  CHECK(ei.set_karras(10, 0.002, 80.0, 7.0).is_ok());

  // A fitted noise source's target_sigma.
  vd::FittedGaussianNoise<double, 2> empirical(vd::Whitening::as_fitted);
  const double mean[2] = {0, 0}, cov[4] = {1, 0, 0, 1};
  REQUIRE(empirical.fit(mean, cov).is_ok());
  empirical.set_whitening(vd::Whitening::centred_scaled, NAN);
  std::array<double, 2> draw{};
  CHECK(std::string(empirical.fill(draw).message()) == "target_sigma is nan; it must be finite");
  vd::BootstrapNoise<double, 2> bootstrap(vd::Whitening::as_fitted);
  const double residuals[6] = {0.1, 0.2, -0.3, 0.1, 0.2, -0.2};
  REQUIRE(bootstrap.fit(residuals).is_ok());
  bootstrap.set_whitening(vd::Whitening::as_fitted, INFINITY);
  CHECK(bootstrap.fill(draw).code() == vdt::Errc::not_finite);
  bootstrap.set_whitening(vd::Whitening::as_fitted, 1.0);
  CHECK(bootstrap.fill(draw).is_ok());
}

TEST_CASE("an ExponentialIntegrator order other than 1 or 2 is refused: cast from an int, constructed or set") {
  // The order is an IntegratorOrder; a number becomes one only through integrator_order(), which
  // refuses every number but 1 and 2 by name.
  static_assert(!std::is_constructible_v<vd::ExponentialIntegrator<double, 2>, int>,
                "an int order must go through integrator_order()");
  for (const int order : {3, 0, -1}) {
    CAPTURE(order);
    const auto o = vd::integrator_order(order);
    REQUIRE(!o.has_value());
    CHECK(o.status().code() == vdt::Errc::unsupported);
    CHECK(std::string(o.status().message()) == "ExponentialIntegrator order " + std::to_string(order) + " (1 or 2)");
  }
  CHECK(vd::integrator_order(1).value() == vd::IntegratorOrder::first);
  CHECK(vd::integrator_order(2).value() == vd::IntegratorOrder::second);
  // The order runs as given: a second-order integrator set to first order steps as a first-order one.
  vd::ExponentialIntegrator<double, 2> a(vd::IntegratorOrder::second), b(vd::IntegratorOrder::first);
  CHECK(a.order() == 2);
  REQUIRE(a.set_order(vd::IntegratorOrder::first).is_ok());
  CHECK(a.order() == 1);
  // An IntegratorOrder cast from any other int: set_order refuses it and keeps the order it had;
  // an integrator constructed with one refuses every set_*() and step() until set_order fixes it.
  for (const int order : {3, 0, -1}) {
    CAPTURE(order);
    const auto bad = static_cast<vd::IntegratorOrder>(order);
    const std::string why = "ExponentialIntegrator order " + std::to_string(order) + " (1 or 2)";
    const vdt::Status set = a.set_order(bad);
    CHECK(set.code() == vdt::Errc::unsupported);
    CHECK(std::string(set.message()) == why);
    CHECK(a.order() == 1);
    vd::ExponentialIntegrator<double, 2> c(bad);
    std::array<double, 2> x{1, 2};
    const std::array<double, 2> d{0.5, 0.5};
    const std::array<double, 3> sig{2.0, 1.0, 0.0};
    const int ts[2] = {900, 400};
    vd::TrainSchedule<1000> sched;
    REQUIRE(sched.configure(vd::BetaConfig{}).is_ok());
    for (const vdt::Status& st : {c.set_karras(5, 0.1, 10.0), c.set_log_uniform(5, 0.1, 10.0),
                                 c.set_sigmas(sig), c.set_vp(sched, vdt::Span<const int>(ts, 2)), c.step(0, d, x)}) {
      CHECK(st.code() == vdt::Errc::unsupported);
      CHECK(std::string(st.message()) == why);
    }
    CHECK(c.num_steps() == 0);
    CHECK(x == std::array<double, 2>{1, 2});
    REQUIRE(c.set_order(vd::IntegratorOrder::second).is_ok());
    CHECK(c.set_karras(5, 0.1, 10.0).is_ok());
    CHECK(c.step(0, d, x).is_ok());
  }
  for (auto* ei : {&a, &b}) REQUIRE(ei->set_karras(5, 0.1, 10.0).is_ok());
  std::array<double, 2> xa{1, 2}, xb{1, 2};
  for (int i = 0; i < 5; ++i) {
    const std::array<double, 2> d{0.5 * xa[0], 0.25 * xa[1]};
    const std::array<double, 2> e{0.5 * xb[0], 0.25 * xb[1]};
    REQUIRE(a.step(i, d, xa).is_ok());
    REQUIRE(b.step(i, e, xb).is_ok());
  }
  CHECK(xa == xb);
}
