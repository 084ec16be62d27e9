// vdt_plan: one plan of the VDT-Auto policy (planner::Policy<DefaultConfig>) from a weights file and
// an input case file; prints the waypoints, the time per plan and (with --sigma-vlm) the noise
// model the rule chose, and writes an SVG of the denoising steps.
//
//   tools/export_weights.py random-policy --out policy.safetensors
//   vdt_plan --weights policy.safetensors case.safetensors --svg steps.svg
//   vdt_plan --weights policy.safetensors case.safetensors --sigma-vlm sigma.safetensors --samples 8
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <initializer_list>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/diffusion/noise.hpp>
#include <vdt/io.hpp>
#include <vdt/planner/noise_choice.hpp>
#include <vdt/planner/policy.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"
#include "planner_config.hpp"

namespace {

namespace planner = vdt::planner;
using Config = planner::DefaultConfig;
using Policy = planner::Policy<Config>;
using S = Config::scalar;
constexpr std::size_t kN = static_cast<std::size_t>(Config::waypoints);

constexpr const char* kHelp =
    "usage: vdt_plan (--weights FILE | --random-weights SEED) CASE.safetensors [--prefix P]\n"
    "                [--sigma-start S] [--sigma-vlm FILE [--residuals FILE]] [--samples K [--seed N]]\n"
    "                [--svg FILE] [--repeat N]\n"
    "\n"
    "Plans one scene with the VDT-Auto policy compiled for planner::DefaultConfig (float, 6 waypoints,\n"
    "d = 128, 4 layers, 4 heads, a 64 x 200 x 200 BEV grid compressed to 10 x 10 tokens, 16 pooled\n"
    "context tokens, TSE, CAF, CAP and BFC on, 10 exponential-integrator steps), one thread.\n"
    "\n"
    "  --weights FILE       the policy's weights (safetensors, torch's state_dict names, e.g. from\n"
    "                       tools/export_weights.py random-policy). Its metadata vdt.planner.config, when\n"
    "                       present, must agree with DefaultConfig field by field\n"
    "  --random-weights SEED  seeded random weights instead (N(0, 0.1^2); a demo, not a trained policy)\n"
    "  --prefix P           the weights' name prefix (default none)\n"
    "  CASE.safetensors     the scene: tensor bev_grid (64, 200, 200) or bev_tokens (100, 128) (F32 or\n"
    "                       F64), metadata vlm_answer (the VLM's answer text, docs/vlm_format.md: the\n"
    "                       context), and tensor proposal (6, 2) in metres (x forward, y left); without\n"
    "                       proposal, the answer's path is the proposal\n"
    "  --sigma-start S      the proposal's noise level in normalised units (default 0.5, or the one the\n"
    "                       sigma_VLM file gives)\n"
    "  --sigma-vlm FILE     vdt_ks_report's sigma_VLM file: prints the noise model the documented rule\n"
    "                       chooses (docs/planner.md), sets sigma_start from it, and is the noise of\n"
    "                       --samples; --residuals FILE adds the residual vectors (the bootstrap's)\n"
    "  --samples K          plan K re-noised samples at once (plan_batch, 1..16) instead of the\n"
    "                       deterministic plan; sample 0 is reported first. Noise: the chosen model with\n"
    "                       --sigma-vlm, else i.i.d. standard normal; --seed N (default 0)\n"
    "  --svg FILE           the denoising steps: the start state and the policy's x0 prediction at every\n"
    "                       step as paths (ego view, x forward up, y left to the left), with the proposal\n"
    "  --repeat N           plans timed (median and minimum; default 20)\n"
    "A bad weights or case file, a config that disagrees, a NaN, a wrong shape or an unparsable answer\n"
    "is named on stderr.\n";

struct Options {
  std::string weights, input, prefix, sigma_vlm, residuals, svg;
  std::uint64_t random_seed = 0, seed = 0;
  double sigma_start = 0.5;
  int samples = 0, repeat = 20;
  bool sigma_start_given = false;
};

int fail(const vdt::Status& st) {
  std::fprintf(stderr, "vdt_plan: %s\n", st.message());
  return vdt_examples::kFailed;
}

// ---- the weights ---------------------------------------------------------------------------------

vdt::Status load_weights(const Options& o, Policy& policy, vdt::io::FileBuffer& file) {
  if (o.weights.empty()) {
    // The binder's visit with seeded values: N(0, 0.1^2) everywhere, path_mean (1, 0) and
    // path_std (2, 0.5) (positive, as the normalisation needs).
    vdt::PhiloxStream rng(o.random_seed);
    return policy.visit_weights([&](std::string_view name, S* data, vdt::nn::WeightShape shape) {
      const auto n = static_cast<std::size_t>(shape.numel());
      for (std::size_t k = 0; k < n; ++k) data[k] = S(0.1) * rng.normal<S>();
      if (name == "path_mean") data[0] += S(1);
      if (name == "path_std") {
        data[0] = S(2) + S(0.1) * data[0];
        data[1] = S(0.5) + S(0.1) * data[1];
      }
      return vdt::Status{};
    });
  }
  const std::string where = "weights '" + vdt_examples::printable(o.weights) + "'";
  auto f = vdt::io::FileBuffer::read(o.weights.c_str());
  if (!f.has_value()) return vdt::Status(f.status().code(), where, ": ", f.status().message());
  file = std::move(*f);
  vdt::io::SafetensorsArchive<256> st;
  if (vdt::Status s = st.open(file.data(), file.size()); !s.is_ok()) {
    return vdt::Status(s.code(), where, ": ", s.message());
  }
  const std::string_view meta = st.file().metadata;
  std::vector<char> config(meta.size() + 1);
  if (st.file().metadata_value("vdt.planner.config", config.data(), config.size())) {
    VDT_TRY(vdt_examples::check_config<Config>(config.data(), o.weights, "planner::DefaultConfig",
                                               " (vdt_plan plans only with the Config it was built with)"));
  } else {
    std::fprintf(stderr, "vdt_plan: note: %s has no metadata vdt.planner.config; binding it as DefaultConfig\n",
                 where.c_str());
  }
  vdt::io::BindReport<> report;
  if (vdt::Status s = vdt::io::bind(policy, st.archive(), o.prefix, report); !s.is_ok()) {
    return vdt::Status(s.code(), where, ": ", s.message());
  }
  return {};
}

// ---- the case file -------------------------------------------------------------------------------

struct Case {
  vdt::io::FileBuffer file;
  std::vector<S> bev_grid, bev_tokens, proposal;
  std::string answer;
  Policy::Response response{};
  bool proposal_from_answer = false;
};

std::string shape_text(const vdt::io::TensorInfo& t) {
  std::string s = "(";
  for (std::size_t d = 0; d < t.rank; ++d) s += (d ? ", " : "") + std::to_string(t.shape[d]);
  return s + ")";
}

// Tensor `name` as S values, its extents checked against `want` (0: any extent). F32 and F64 only;
// non-finite values are kept, for the policy's own checks to name.
vdt::Status read_tensor(const vdt::io::TensorInfo& t, std::initializer_list<std::uint64_t> want, std::vector<S>& out) {
  const std::string name(t.name);
  bool ok = t.rank == want.size();
  std::string want_text = "(";
  std::size_t d = 0;
  for (std::uint64_t w : want) {
    want_text += (d ? ", " : "") + (w ? std::to_string(w) : std::string("any"));
    if (ok && w != 0 && t.shape[d] != w) ok = false;
    ++d;
  }
  want_text += ")";
  if (!ok) {
    return vdt::Status(vdt::Errc::shape_mismatch, "case file: tensor '", name, "' has shape ", shape_text(t),
                       ", the policy reads ", want_text);
  }
  if (t.dtype != vdt::io::DType::f32 && t.dtype != vdt::io::DType::f64) {
    return vdt::Status(vdt::Errc::unsupported, "case file: tensor '", name, "' is ", vdt::io::dtype_name(t.dtype),
                       ", not F32 or F64");
  }
  VDT_TRY(vdt_examples::check_buffer(t.numel(), name.c_str()));
  out.resize(static_cast<std::size_t>(t.numel()));
  if (vdt::Status s = t.copy_to(out.data(), t.numel()); !s.is_ok()) {  // an F64 value past float is refused
    return vdt::Status(s.code(), "case file: ", s.message());
  }
  return {};
}

vdt::Status read_case(const std::string& path, Case& c) {
  const std::string where = "case file '" + vdt_examples::printable(path) + "'";
  auto f = vdt::io::FileBuffer::read(path.c_str());
  if (!f.has_value()) return vdt::Status(f.status().code(), where, ": ", f.status().message());
  c.file = std::move(*f);
  vdt::io::SafetensorsArchive<16> st;
  if (vdt::Status s = st.open(c.file.data(), c.file.size()); !s.is_ok()) {
    return vdt::Status(s.code(), where, ": ", s.message());
  }
  const vdt::io::Archive& a = st.archive();
  for (std::size_t k = 0; k < a.count; ++k) {
    const std::string_view n = a.tensors[k].name;
    if (n != "bev_grid" && n != "bev_tokens" && n != "proposal" && n != "context_embeddings") {
      return vdt::Status(vdt::Errc::invalid_argument, where, ": unknown tensor '", vdt_examples::printable(n),
                         "' (a case holds bev_grid or bev_tokens, proposal, and metadata vlm_answer)");
    }
  }
  if (a.find("context_embeddings") != nullptr) {
    return vdt::Status(vdt::Errc::unsupported, where,
                       ": context_embeddings are external context; the compiled DefaultConfig reads its context from "
                       "the VLM's answer (metadata vlm_answer)");
  }
  const vdt::io::TensorInfo* grid = a.find("bev_grid");
  const vdt::io::TensorInfo* tokens = a.find("bev_tokens");
  if ((grid == nullptr) == (tokens == nullptr)) {
    return vdt::Status(vdt::Errc::invalid_argument, where, grid ? ": both bev_grid and bev_tokens; give one"
                                                                : ": no bev_grid (64, 200, 200) or bev_tokens (100, 128)");
  }
  if (grid != nullptr) {
    VDT_TRY(read_tensor(*grid, {Config::bev_channels, Config::bev_nx, Config::bev_ny}, c.bev_grid));
  } else {
    VDT_TRY(read_tensor(*tokens, {static_cast<std::uint64_t>(Policy::bev_tokens), Config::hidden}, c.bev_tokens));
  }
  const std::string_view meta = st.file().metadata;
  std::vector<char> text(meta.size() + 1);
  if (!st.file().metadata_value("vlm_answer", text.data(), text.size())) {
    return vdt::Status(vdt::Errc::invalid_argument, where,
                       ": no metadata vlm_answer (the VLM's answer text, the policy's context)");
  }
  c.answer = text.data();
  vdt::vlm::ParseOptions po;
  po.waypoints = kN;
  if (vdt::Status s = vdt::vlm::parse(c.answer, c.response, po); !s.is_ok()) {
    return vdt::Status(s.code(), where, ": metadata vlm_answer: ", s.message());
  }
  if (const vdt::io::TensorInfo* p = a.find("proposal")) {
    VDT_TRY(read_tensor(*p, {0, 2}, c.proposal));  // the count is the policy's check (it names both)
  } else {
    c.proposal_from_answer = true;
    for (std::size_t j = 0; j < kN; ++j) {
      c.proposal.push_back(c.response.path[j].x);
      c.proposal.push_back(c.response.path[j].y);
    }
  }
  return {};
}

// ---- the sigma_VLM file --------------------------------------------------------------------------

struct SigmaFiles {
  vdt::io::FileBuffer sigma_file, residual_file;
  vdt::io::SafetensorsArchive<8> sigma, residuals;
  planner::SigmaVlm vlm;
};

vdt::Status read_sigma(const Options& o, SigmaFiles& f) {
  const auto open = [](const std::string& path, vdt::io::FileBuffer& buf, vdt::io::SafetensorsArchive<8>& st) {
    const std::string where = "'" + vdt_examples::printable(path) + "'";
    auto r = vdt::io::FileBuffer::read(path.c_str());
    if (!r.has_value()) return vdt::Status(r.status().code(), where, ": ", r.status().message());
    buf = std::move(*r);
    if (vdt::Status s = st.open(buf.data(), buf.size()); !s.is_ok()) return vdt::Status(s.code(), where, ": ", s.message());
    return vdt::Status{};
  };
  VDT_TRY(open(o.sigma_vlm, f.sigma_file, f.sigma));
  if (o.residuals.empty()) return planner::read_sigma_vlm(f.sigma.file(), f.vlm);
  VDT_TRY(open(o.residuals, f.residual_file, f.residuals));
  return planner::read_sigma_vlm(f.sigma.file(), f.residuals.file(), f.vlm);
}

// ---- the SVG -------------------------------------------------------------------------------------

// The denoising steps in the ego view (x forward up, y left to the left): the proposal, the start
// state and each step's x0 prediction (light to dark), the plan on top.
vdt::Status write_svg(const std::string& path, const std::vector<S>& traj, std::size_t rows, const std::vector<S>& proposal,
                      const std::vector<S>& plan) {
  double xmin = 0, xmax = 1, ymin = -1, ymax = 1;  // the ego origin is always in view
  auto grow = [&](const std::vector<S>& v) {
    for (std::size_t k = 0; k + 1 < v.size(); k += 2) {
      const double x = v[k], y = v[k + 1];
      if (!std::isfinite(x) || !std::isfinite(y)) continue;
      xmin = std::min(xmin, x), xmax = std::max(xmax, x), ymin = std::min(ymin, y), ymax = std::max(ymax, y);
    }
  };
  grow(traj), grow(proposal), grow(plan);
  const double span = std::max({xmax - xmin, ymax - ymin, 2.0}) * 1.15;  // metres shown on each side
  const double cx = (xmin + xmax) / 2, cy = (ymin + ymax) / 2, W = 560, H = 600, top = 40, side = 520;
  auto sx = [&](double y) { return 20 + side * (0.5 - (y - cy) / span); };  // y left -> screen left
  auto sy = [&](double x) { return top + side * (0.5 - (x - cx) / span); };
  vdt_examples::Output out;
  VDT_TRY(out.open(path));
  std::FILE* f = out.get();
  // A light metre grid at a round step.
  double step = 1;
  for (double s : {1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0}) {
    step = s;
    if (span / s <= 12) break;
  }
  std::fprintf(f, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%g\" "
               "height=\"%g\" viewBox=\"0 0 %g %g\" font-family=\"sans-serif\" font-size=\"12\">\n"
               "<rect width=\"100%%\" height=\"100%%\" fill=\"white\"/>\n"
               "<text x=\"%g\" y=\"24\" text-anchor=\"middle\" font-size=\"14\">vdt_plan: %zu denoising steps "
               "(x forward up, y left; grid %g m)</text>\n", W, H, W, H, W / 2, rows > 0 ? rows - 1 : 0, step);
  std::fprintf(f, "<g stroke=\"#e0e0e0\">\n");
  for (double g = std::ceil((cx - span / 2) / step) * step; g <= cx + span / 2; g += step) {
    std::fprintf(f, "<line x1=\"20\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\"/>\n", sy(g), 20 + side, sy(g));
  }
  for (double g = std::ceil((cy - span / 2) / step) * step; g <= cy + span / 2; g += step) {
    std::fprintf(f, "<line x1=\"%.2f\" y1=\"%g\" x2=\"%.2f\" y2=\"%g\"/>\n", sx(g), top, sx(g), top + side);
  }
  std::fprintf(f, "</g>\n");
  auto polyline = [&](const S* p, std::size_t n, const char* stroke, double width, const char* extra) {
    std::fprintf(f, "<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"%g\" %s points=\"%.2f,%.2f", stroke, width, extra,
                 sx(0), sy(0));
    for (std::size_t j = 0; j < n; ++j) {
      if (std::isfinite(p[2 * j]) && std::isfinite(p[2 * j + 1])) std::fprintf(f, " %.2f,%.2f", sx(p[2 * j + 1]), sy(p[2 * j]));
    }
    std::fprintf(f, "\"/>\n");
  };
  polyline(proposal.data(), proposal.size() / 2, "#ff7f0e", 2, "stroke-dasharray=\"6 4\"");
  for (std::size_t r = 0; r < rows; ++r) {
    // Row 0 is the start state; later rows darken towards the final prediction.
    const int shade = rows > 1 ? static_cast<int>(200 - 160 * static_cast<double>(r) / static_cast<double>(rows - 1)) : 40;
    char colour[16];
    std::snprintf(colour, sizeof colour, "#%02x%02xff", shade, shade);
    polyline(traj.data() + r * 2 * kN, kN, colour, 1.2, r == 0 ? "stroke-dasharray=\"2 3\"" : "");
  }
  polyline(plan.data(), plan.size() / 2, "#d62728", 2.5, "");
  for (std::size_t j = 0; j + 1 < plan.size(); j += 2) {
    if (std::isfinite(plan[j]) && std::isfinite(plan[j + 1])) {
      std::fprintf(f, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"3\" fill=\"#d62728\"/>\n", sx(plan[j + 1]), sy(plan[j]));
    }
  }
  std::fprintf(f, "<path d=\"M %.2f %.2f l -6 12 l 12 0 z\" fill=\"black\"/>\n", sx(0), sy(0) - 6);  // the ego
  const double ly = top + side + 18;
  std::fprintf(f, "<g font-size=\"11\"><line x1=\"24\" y1=\"%g\" x2=\"44\" y2=\"%g\" stroke=\"#ff7f0e\" stroke-width=\"2\" "
               "stroke-dasharray=\"6 4\"/><text x=\"48\" y=\"%g\">proposal</text>\n", ly, ly, ly + 4);
  std::fprintf(f, "<line x1=\"124\" y1=\"%g\" x2=\"144\" y2=\"%g\" stroke=\"#c8c8ff\" stroke-width=\"1.2\" "
               "stroke-dasharray=\"2 3\"/><text x=\"148\" y=\"%g\">start state</text>\n", ly, ly, ly + 4);
  std::fprintf(f, "<line x1=\"234\" y1=\"%g\" x2=\"254\" y2=\"%g\" stroke=\"#2828ff\" stroke-width=\"1.2\"/>"
               "<text x=\"258\" y=\"%g\">x0 prediction per step (light to dark)</text>\n", ly, ly, ly + 4);
  std::fprintf(f, "<line x1=\"460\" y1=\"%g\" x2=\"480\" y2=\"%g\" stroke=\"#d62728\" stroke-width=\"2.5\"/>"
               "<text x=\"484\" y=\"%g\">plan</text></g>\n</svg>\n", ly, ly, ly + 4);
  return out.close();
}

// ---- the plan ------------------------------------------------------------------------------------

template <class F>
void time_ms(int repeat, F&& f, double& median, double& best) {
  std::vector<double> t(static_cast<std::size_t>(repeat));
  for (double& e : t) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    e = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  std::sort(t.begin(), t.end());
  median = t[t.size() / 2];
  best = t.front();
}

void print_path(const char* label, const S* p) {
  std::printf("%s", label);
  for (std::size_t j = 0; j < kN; ++j) std::printf(" (%.3f, %.3f)", static_cast<double>(p[2 * j]), static_cast<double>(p[2 * j + 1]));
  std::printf("\n");
}

int run(const Options& o) {
  auto policy = std::make_unique<Policy>();
  vdt::io::FileBuffer weights_file;
  if (vdt::Status s = load_weights(o, *policy, weights_file); !s.is_ok()) return fail(s);

  Case c;
  if (vdt::Status s = read_case(o.input, c); !s.is_ok()) return fail(s);

  planner::PolicyOptions options;
  options.sigma_start = o.sigma_start;
  const char* sigma_source = "default";
  SigmaFiles sigma;
  planner::NoiseChoice choice;
  planner::PolicyNoise<S, Policy::sample_size> fitted(o.seed);
  std::vector<double> residual_storage;
  const vdt::Span<const S> path_std(policy->path_std.data(), 2);
  if (!o.sigma_vlm.empty()) {
    if (vdt::Status s = read_sigma(o, sigma); !s.is_ok()) return fail(s);
    auto chosen = planner::choose_noise(sigma.vlm);
    if (!chosen.has_value()) return fail(chosen.status());
    choice = *chosen;
    if (sigma.vlm.waypoints != kN) {
      return fail(vdt::Status(vdt::Errc::shape_mismatch, "sigma_VLM file: ", sigma.vlm.waypoints,
                              " waypoints, the policy plans ", kN));
    }
    auto start = planner::sigma_start_from(sigma.vlm, Config::path, path_std);
    if (!start.has_value()) return fail(start.status());
    if (o.sigma_start_given) {
      sigma_source = "--sigma-start";
    } else {
      options.sigma_start = *start;
      sigma_source = "the sigma_VLM file";
    }
    if (o.samples > 0) {
      residual_storage.resize(sigma.vlm.residuals.size());
      if (vdt::Status s = fitted.fit(choice, sigma.vlm, Config::path, path_std, vdt::Span<double>(residual_storage));
          !s.is_ok()) {
        return fail(s);
      }
    }
  } else if (o.sigma_start_given) {
    sigma_source = "--sigma-start";
  }
  if (vdt::Status s = policy->prepare(options); !s.is_ok()) return fail(s);

  Policy::Inputs in;
  in.bev_grid = c.bev_grid;
  in.bev_tokens = c.bev_tokens;
  in.response = &c.response;
  in.proposal = c.proposal;

  const std::size_t k = o.samples > 0 ? static_cast<std::size_t>(o.samples) : 1;
  std::vector<S> scratch(Policy::workspace_size(k)), plan(2 * kN), traj(Policy::trajectory_size()), batch(k * 2 * kN);
  vdt::Workspace<S> ws{vdt::Span<S>(scratch)};
  const Policy::Plan out{vdt::Span<S>(plan), vdt::Span<S>(traj)};
  vdt::diffusion::GaussianNoise<S> gaussian(o.seed);
  std::size_t best = 0;
  auto once = [&]() -> vdt::Status {
    if (o.samples == 0) return policy->plan(in, out, ws);
    if (!o.sigma_vlm.empty()) return policy->plan_batch(in, k, fitted, vdt::Span<S>(batch), out, ws, planner::NoCost{}, &best);
    return policy->plan_batch(in, k, gaussian, vdt::Span<S>(batch), out, ws, planner::NoCost{}, &best);
  };
  if (vdt::Status s = once(); !s.is_ok()) return fail(s);
  const std::vector<S> first_plan = plan, first_traj = traj, first_batch = batch;
  double median = 0, fastest = 0;
  time_ms(o.repeat, [&] { (void)once(); }, median, fastest);

  std::printf("weights: %s\n", o.weights.empty() ? ("random (seed " + std::to_string(o.random_seed) + ", not a trained policy)").c_str()
                                                  : vdt_examples::printable(o.weights, 200).c_str());
  std::printf("case: %s: %s, detections %zu, proposal %s\n", vdt_examples::printable(o.input, 200).c_str(),
              c.bev_grid.empty() ? "bev_tokens (100, 128)" : "bev_grid (64, 200, 200)", c.response.num_detections,
              c.proposal_from_answer ? "from the answer's path" : "from the tensor");
  if (!o.sigma_vlm.empty()) {
    char line[400];
    choice.describe(line, sizeof line);
    std::printf("%s\n", line);
  }
  std::printf("sigma_start %.4g (normalised units, %s)", options.sigma_start, sigma_source);
  if (o.samples > 0) {
    std::printf(", re-noised by %.4g to %.4g", static_cast<double>(policy->renoise_sigma()),
                static_cast<double>(policy->sigma_start(true)));
  }
  // The first evaluated step's sigma: EI starts at sigma_start, DDIM at its first leading timestep
  // at or below it, which can be well below sigma_start (docs/planner.md).
  const auto sigmas = policy->sigmas(o.samples > 0);
  if (!sigmas.empty()) std::printf("; first step at sigma %.4g", static_cast<double>(sigmas[0]));
  std::printf("; %d evaluated steps, timesteps", policy->evaluated_steps(o.samples > 0));
  for (int t : policy->timesteps(o.samples > 0)) std::printf(" %d", t);
  std::printf("\n");
  print_path("proposal (m):", c.proposal.data());
  if (o.samples > 0) {
    std::printf("%d samples (%s noise):\n", o.samples, o.sigma_vlm.empty() ? "standard normal" : std::string(planner::to_string(choice.kind)).c_str());
    for (std::size_t i = 0; i < k; ++i) {
      const std::string label = "  sample " + std::to_string(i) + ":";
      print_path(label.c_str(), first_batch.data() + i * 2 * kN);
    }
  }
  print_path(o.samples > 0 ? "waypoints (m, sample 0):" : "waypoints (m):", first_plan.data());
  std::printf("time: median %.3f ms, min %.3f ms per %s over %d runs (one thread)\n", median, fastest,
              o.samples > 0 ? "batch" : "plan", o.repeat);
  if (!o.svg.empty()) {
    const std::size_t rows = static_cast<std::size_t>(policy->evaluated_steps(o.samples > 0)) + 1;
    if (vdt::Status s = write_svg(o.svg, first_traj, rows, c.proposal, first_plan); !s.is_ok()) return fail(s);
    std::printf("svg: %s (%zu denoising steps)\n", vdt_examples::printable(o.svg, 200).c_str(), rows - 1);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  vdt_examples::Cli cli("vdt_plan", kHelp);
  cli.positional("CASE.safetensors", o.input);
  cli.text("--weights", o.weights);
  cli.integer("--random-weights", o.random_seed, 0, UINT64_MAX);
  cli.text("--prefix", o.prefix);
  cli.real("--sigma-start", o.sigma_start, 0, 1e6, true, false);
  cli.text("--sigma-vlm", o.sigma_vlm);
  cli.text("--residuals", o.residuals);
  cli.integer("--samples", o.samples, 1, Config::max_batch);
  cli.integer("--seed", o.seed, 0, UINT64_MAX);
  cli.text("--svg", o.svg);
  cli.integer("--repeat", o.repeat, 1, 100000);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (cli.given("--weights") == cli.given("--random-weights")) {
    std::fprintf(stderr, "vdt_plan: give one of --weights FILE and --random-weights SEED (see --help)\n");
    return vdt_examples::kUsage;
  }
  for (const char* flag : {"--weights", "--sigma-vlm", "--residuals", "--svg"}) {
    const std::string& v = std::strcmp(flag, "--weights") == 0     ? o.weights
                           : std::strcmp(flag, "--sigma-vlm") == 0 ? o.sigma_vlm
                           : std::strcmp(flag, "--residuals") == 0 ? o.residuals
                                                                   : o.svg;
    if (cli.given(flag) && v.empty()) return cli.fail("needs a path:", flag);
  }
  if (int rc = cli.only_with("--prefix", cli.given("--weights"), "with --weights"); rc != vdt_examples::Cli::kGoOn) return rc;
  if (int rc = cli.only_with("--residuals", cli.given("--sigma-vlm"), "with --sigma-vlm"); rc != vdt_examples::Cli::kGoOn) {
    return rc;
  }
  if (int rc = cli.only_with("--seed", cli.given("--samples"), "with --samples"); rc != vdt_examples::Cli::kGoOn) return rc;
  o.sigma_start_given = cli.given("--sigma-start");
  return vdt_examples::finish("vdt_plan", run(o));
}
