// The planner (issue 16, deliverable 8): one plan of planner::Policy<DefaultConfig> (d = 128, 4
// blocks, 4 heads, 100 BEV tokens, 16 context tokens after CAP, 6 waypoints, 10 EI steps), float,
// one thread, against its LibTorch 1.13 peer composed from ATen ops on the same weights and inputs
// (bench/torch_planner.hpp) and, when a file is given, the frozen TorchScript module that
// `tools/export_weights.py torchscript` wrote from the same weights, all in the same run.
//
// Inputs: VDT_PLANNER_WEIGHTS = a safetensors file of the policy's weights (the state_dict names,
// `tools/export_weights.py random-policy`), else seeded random weights (Philox); VDT_PLANNER_TORCHSCRIPT
// = the frozen module exported from those same weights (skipped, with a message, when absent).
// VDT_PLANNER_FACTS = a JSON file to write the arithmetic (FLOPs and weight bytes per plan, the
// footprint) that tools/bench_report.py divides the measured times by.
//
// Every result is checked before anything is timed: ours against the LibTorch peer on the
// waypoints, the batch against the single plans, TorchScript against ours.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

// torch/script.h brings glog's CHECK; Catch2's, included after it, is the one used here.
#include <torch/script.h>
#include <torch/torch.h>
#undef CHECK
#include <catch2/catch.hpp>
#include <vdt/io.hpp>
#include <vdt/nn.hpp>
#include <vdt/planner.hpp>
#include <vdt/vlm/render.hpp>
#if __has_include(<vdt/planner/pipeline.hpp>)
#include <vdt/bev/camera.hpp>
#include <vdt/planner/pipeline.hpp>
#define VDT_BENCH_HAS_PIPELINE 1
#else
#define VDT_BENCH_HAS_PIPELINE 0
#endif

#include "gemm_inputs.hpp"
#include "torch_planner.hpp"
#include "torch_support.hpp"

namespace nn = vdt::nn;
namespace planner = vdt::planner;

// A Status that must be ok, its message shown when it is not.
#define REQUIRE_OK(expr)               \
  do {                                 \
    const vdt::Status st_ = (expr);    \
    INFO(st_.message());               \
    REQUIRE(st_.is_ok());              \
  } while (0)

namespace {

using Config = planner::DefaultConfig;
using Policy = planner::Policy<Config>;
using S = Config::scalar;
constexpr int D = Config::hidden, N = Config::waypoints, K = Config::max_batch;
constexpr std::size_t kSample = 2 * static_cast<std::size_t>(N);
constexpr std::size_t kDetections = 8;  // the answer's detections: 1 + 8 context tokens, CAP to 16

using vdt_bench::fill;
using vdt_bench::openblas_threads;
using vdt_bench::view;

std::string env(const char* name) {
  const char* v = std::getenv(name);
  return v != nullptr ? v : "";
}

// Seeded weights, std 0.05 as tools/run_benchmarks.sh asks of `random-policy`, adaLN included (so
// the gates are not zero), and normalisation statistics of the parity fixtures' kind (std > 0).
vdt::Status randomise(Policy& p) {
  std::uint64_t seed = 1600;
  return p.visit_weights([&](std::string_view name, auto slot, nn::WeightShape shape) {
    S* data = slot;  // an Owned slot converts to its array
    const auto n = static_cast<std::size_t>(shape.numel());
    if (name == "path_mean") {
      data[0] = 2.5f, data[1] = 0.0f;  // deltas of ~5 m/s at 0.5 s
    } else if (name == "path_std") {
      data[0] = 1.0f, data[1] = 0.3f;
    } else {
      fill(data, n, seed++, 0.05f);
    }
    return vdt::Status{};
  });
}

// The weights from VDT_PLANNER_WEIGHTS (the mirror's state_dict names; "m." for the parity
// fixtures' layout), else random. Returns where they came from.
std::string load_weights(Policy& p) {
  const std::string path = env("VDT_PLANNER_WEIGHTS");
  if (path.empty()) {
    REQUIRE(randomise(p).is_ok());
    return "seeded random weights (VDT_PLANNER_WEIGHTS not set)";
  }
  auto file = vdt::io::FileBuffer::read(path.c_str());
  INFO(path << ": " << file.status().message());
  REQUIRE(file.has_value());
  vdt::io::SafetensorsArchive<512> archive;
  const vdt::Status opened = archive.open(file->data(), file->size());
  INFO(opened.message());
  REQUIRE(opened.is_ok());
  vdt::io::BindReport<> report;
  vdt::Status st = vdt::io::bind(p, archive.archive(), "", report);
  if (!st.is_ok()) st = vdt::io::bind(p, archive.archive(), "m.", report);
  INFO(st.message());
  REQUIRE(st.is_ok());
  return path;
}

// The name -> tensor map of the peer: views of our (torch-layout) weight arrays.
vdt_bench::TorchPlanner::Weights torch_weights(Policy& p, std::size_t& numel) {
  vdt_bench::TorchPlanner::Weights w;
  numel = 0;
  REQUIRE(p.visit_weights([&](std::string_view name, auto slot, nn::WeightShape shape) {
              const S* data = slot;
              std::vector<int64_t> dims;
              for (std::size_t i = 0; i < shape.rank; ++i) dims.push_back(static_cast<int64_t>(shape.dims[i]));
              w[std::string(name)] = view(data, dims);
              numel += static_cast<std::size_t>(shape.numel());
              return vdt::Status{};
            }).is_ok());
  return w;
}

// A busy front view: decelerate, straight on, 8 detections with every optional field.
Policy::Response answer() {
  Policy::Response r;
  r.advice.speed = vdt::vlm::Speed::decelerate;
  r.advice.direction = vdt::vlm::Direction::straight;
  r.num_detections = kDetections;
  for (std::size_t i = 0; i < kDetections; ++i) {
    auto& d = r.detections[i];
    d.cls = static_cast<vdt::vlm::ObjectClass>(i % vdt::vlm::num_classes);
    d.x = 4.0f + 3.5f * static_cast<float>(i);
    d.y = (i % 2 == 0 ? -1.0f : 1.0f) * (1.5f + 0.5f * static_cast<float>(i));
    d.has_distance = true;
    d.distance = std::hypot(d.x, d.y);
    d.has_heading = true;
    d.heading = 0.1f * static_cast<float>(i);
    d.size_dims = 3;
    d.size[0] = 4.5f, d.size[1] = 1.9f, d.size[2] = 1.6f;
  }
  r.num_waypoints = N;
  for (int j = 0; j < N; ++j) {
    r.path[j].x = 2.4f * static_cast<float>(j + 1);
    r.path[j].y = 0.05f * static_cast<float>((j + 1) * (j + 1));
  }
  return r;
}

double max_abs(const float* a, const float* b, std::size_t n) {
  double e = 0;
  for (std::size_t i = 0; i < n; ++i) e = std::max(e, static_cast<double>(std::fabs(a[i] - b[i])));
  return e;
}

vdt_bench::TorchSchedule torch_schedule(const Policy& p, bool renoised) {
  vdt_bench::TorchSchedule s;
  for (const int t : p.timesteps(renoised)) s.timesteps.push_back(static_cast<double>(t));
  for (const S v : p.sigmas(renoised)) s.sigmas.push_back(static_cast<double>(v));
  return s;
}

// ---- the arithmetic of one plan at this Config (2 FLOPs per multiply-add) ------------------------

struct Facts {
  double step_flops = 0;      // one step as run: blocks without adaLN (precomputed), final linear, x_embedder
  double adaln_flops = 0;     // one step's adaLN + TSE products (what the precompute removes)
  double kv_flops = 0;        // the condition K/V, once per plan
  double bfc_flops = 0;       // BfcPool's Linear (the pooling is adds)
  double step_weight_bytes = 0;   // weights a step reads: the blocks' Linears, final layer, x_embedder
  double step_cache_bytes = 0;    // the K/V caches a step reads
  double adaln_weight_bytes = 0;  // what the adaLN/TSE products would read per step without the precompute
};

Facts arithmetic() {
  const double d = D, n = N, m = Config::mlp_hidden, nc = Config::bev_token_h * Config::bev_token_w + Config::context_tokens;
  const double f = Config::frequency_embedding_size, depth = Config::depth, b = sizeof(S);
  Facts x;
  const double block = 2 * n * d * 3 * d + 2 * 2 * n * n * d + 2 * n * d * d + 2 * 2 * n * d * d + 2 * 2 * n * nc * d +
                       2 * 2 * n * d * m;
  x.step_flops = depth * block + 2 * n * d * 2 + 2 * n * 2 * d;
  x.adaln_flops = depth * 2 * d * 9 * d + 2 * d * 2 * d + 2 * (f * d + d * d);
  x.kv_flops = depth * 2 * nc * d * 2 * d;
  x.bfc_flops = 2.0 * Config::bev_token_h * Config::bev_token_w * Config::bev_channels * d;
  x.step_weight_bytes = b * (depth * (3 * d * d + d * d + 2 * d * d + 2 * d * m) + 2 * d + 2 * d);
  x.step_cache_bytes = b * depth * nc * 2 * d;
  x.adaln_weight_bytes = b * (depth * 9 * d * d + 2 * d * d + f * d + d * d);
  return x;
}

void write_facts(const Facts& x, std::size_t weights_numel) {
  const std::string path = env("VDT_PLANNER_FACTS");
  if (path.empty()) return;
  std::ofstream o(path);
  o << "{\n  \"config\": \"d " << D << ", " << Config::depth << " blocks, " << Config::heads << " heads, mlp "
    << Config::mlp_hidden << ", " << Config::bev_token_h * Config::bev_token_w << " BEV tokens, "
    << Config::context_tokens << " context tokens, " << N << " waypoints, " << Config::steps << " steps\",\n"
    << "  \"steps\": " << Config::steps << ",\n  \"batch\": " << K << ",\n"
    << "  \"step_flops\": " << x.step_flops << ",\n  \"adaln_flops\": " << x.adaln_flops << ",\n"
    << "  \"kv_flops\": " << x.kv_flops << ",\n  \"bfc_flops\": " << x.bfc_flops << ",\n"
    << "  \"step_weight_bytes\": " << x.step_weight_bytes << ",\n  \"step_cache_bytes\": " << x.step_cache_bytes << ",\n"
    << "  \"adaln_weight_bytes\": " << x.adaln_weight_bytes << ",\n"
    << "  \"weights_bytes\": " << weights_numel * sizeof(S) << ",\n  \"policy_bytes\": " << sizeof(Policy) << ",\n"
    << "  \"workspace_1_bytes\": " << Policy::workspace_size(1) * sizeof(S) << ",\n"
    << "  \"workspace_16_bytes\": " << Policy::workspace_size(K) * sizeof(S) << "\n}\n";
}

#if VDT_BENCH_HAS_PIPELINE
// The whole frame, stage by stage, at LSS's default configuration (6 nuScenes cameras with LSS's
// test-time augmentation, D = 41, 8 x 22 features, C = 64, the 200 x 200 grid the policy reads):
// lift-splat, the answer parsed, the context encoded, BFC, the policy's plan from the grid, and
// run() composing them. Seeded logits and features; the answer is `response` rendered.
void pipeline_stages(const Policy& policy, const Policy::Response& response) {
  std::vector<vdt::bev::Camera<S>> cams;
  const vdt::bev::GridSpec grid_spec{};
  for (vdt::bev::Camera<S> cam : vdt::bev::nuscenes_rig<S>()) {
    vdt::bev::lss_test_augmentation(cam, 900, 1600, grid_spec.final_h, grid_spec.final_w);
    cams.push_back(cam);
  }
  auto created = planner::Pipeline<Config>::create(policy, grid_spec, vdt::Span<const vdt::bev::Camera<S>>(cams),
                                                   vdt::bev::Voxelize::trunc);
  INFO(created.status().message());
  REQUIRE(created.has_value());
  auto& pipe = *created;
  const vdt::bev::SplatShape shape = pipe.shape();
  std::vector<S> features(shape.feature_size()), logits(shape.points());
  fill(features.data(), features.size(), 21, 1.0f);
  fill(logits.data(), logits.size(), 22, 1.0f);
  std::vector<char> text(vdt::vlm::max_rendered_size<Policy::Response>(vdt::vlm::RenderOptions{}));
  const auto rendered = vdt::vlm::render(response, vdt::Span<char>(text));
  INFO(rendered.status().message());
  REQUIRE(rendered.has_value());
  const std::string_view answer(text.data(), *rendered);
  std::vector<S> memory(pipe.workspace_size()), grid(planner::Pipeline<Config>::grid_size), wp(kSample), wp_run(kSample),
      ctx(Policy::max_context_tokens * D), bev(static_cast<std::size_t>(Policy::bev_tokens) * D);
  vdt::Workspace<S> ws{vdt::Span<S>(memory)};
  Policy::Response parsed;
  REQUIRE_OK(pipe.lift_splat(features, logits, grid, ws));
  REQUIRE_OK(pipe.parse(answer, parsed));
  REQUIRE_OK(pipe.plan(grid, parsed, Policy::Plan{vdt::Span<S>(wp)}, ws));
  const planner::Pipeline<Config>::Inputs frame{features, logits, answer};
  REQUIRE_OK(pipe.run(frame, Policy::Plan{vdt::Span<S>(wp_run)}, ws));
  CHECK(max_abs(wp.data(), wp_run.data(), kSample) == 0.0);  // run() is exactly the stages' composition
  Policy::Inputs in;
  in.bev_grid = grid;
  in.response = &parsed;
  in.proposal = vdt::Span<const S>(wp);  // any finite proposal: the stages below do not read it
  BENCHMARK("pipeline lift-splat (LSS config)") { return pipe.lift_splat(features, logits, grid, ws).is_ok(); };
  BENCHMARK("pipeline parse (the answer text)") { return pipe.parse(answer, parsed).is_ok(); };
  BENCHMARK("pipeline context encoder + CAP") { return policy.encode_context(in, ctx, ws).has_value(); };
  BENCHMARK("pipeline BFC (grid to tokens)") { return policy.encode_bev(in, bev, ws).is_ok(); };
  BENCHMARK("pipeline plan (policy from the grid)") {
    return pipe.plan(grid, parsed, Policy::Plan{vdt::Span<S>(wp)}, ws).is_ok();
  };
  BENCHMARK("pipeline run (whole frame)") { return pipe.run(frame, Policy::Plan{vdt::Span<S>(wp_run)}, ws).is_ok(); };
}
#endif

}  // namespace

TEST_CASE("planner: one plan, vdt against LibTorch and TorchScript, one thread", "[peer][planner]") {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  REQUIRE(at::get_num_threads() == 1);
  REQUIRE(openblas_threads() <= 1);

  auto policy = std::make_unique<Policy>();
  const std::string source = load_weights(*policy);
  WARN("planner weights: " << source);
  // The peer's views first: visiting the weights marks the modulation tables stale, so prepare() follows.
  std::size_t numel = 0;
  const vdt_bench::TorchPlanner peer(torch_weights(*policy, numel), vdt_bench::TorchPlannerShape{});
  REQUIRE_OK(policy->prepare());
  write_facts(arithmetic(), numel);

  // Inputs: a seeded grid (C, X, Y), the answer, its path as the proposal; the BEV tokens are
  // BfcPool's output for that grid (the "given tokens" input form skips BFC).
  std::vector<S> grid(static_cast<std::size_t>(Config::bev_channels) * Config::bev_nx * Config::bev_ny);
  fill(grid.data(), grid.size(), 7, 1.0f);
  const Policy::Response response = answer();
  std::vector<S> proposal(kSample);
  for (int j = 0; j < N; ++j) {
    proposal[2 * static_cast<std::size_t>(j)] = response.path[j].x;
    proposal[2 * static_cast<std::size_t>(j) + 1] = response.path[j].y;
  }
  std::vector<S> memory(Policy::workspace_size(K));
  vdt::Workspace<S> ws{vdt::Span<S>(memory)};
  std::vector<S> tokens(static_cast<std::size_t>(Policy::bev_tokens) * D);
  Policy::Inputs from_grid;
  from_grid.bev_grid = grid;
  from_grid.response = &response;
  from_grid.proposal = proposal;
  REQUIRE_OK(policy->bev.forward(grid, tokens, ws));  // BfcPool alone: encode_bev also adds bev_pos_embed
  Policy::Inputs from_tokens = from_grid;
  from_tokens.bev_grid = {};
  from_tokens.bev_tokens = tokens;

  std::vector<S> wp(kSample), wp_grid(kSample);
  REQUIRE_OK(policy->plan(from_tokens, Policy::Plan{vdt::Span<S>(wp)}, ws));
  REQUIRE_OK(policy->plan(from_grid, Policy::Plan{vdt::Span<S>(wp_grid)}, ws));
  // Given tokens equal to BfcPool's own output, the two input forms are the same plan.
  INFO("plan from the grid vs from BfcPool's tokens: max |diff| " << max_abs(wp.data(), wp_grid.data(), kSample));
  CHECK(max_abs(wp.data(), wp_grid.data(), kSample) == 0.0);

  // The peer's inputs: our grid and tokens, the answer's feature rows and classes.
  const auto t_grid = view(grid.data(), {Config::bev_channels, Config::bev_nx, Config::bev_ny});
  const auto t_tokens = view(tokens.data(), {Policy::bev_tokens, D});
  const auto t_proposal = view(proposal.data(), {N, 2});
  std::vector<S> features(kDetections * vdt::vlm::num_detection_features);
  std::vector<int64_t> classes(kDetections);
  for (std::size_t i = 0; i < kDetections; ++i) {
    REQUIRE(vdt::vlm::detection_features(response.detections[i], i,
                                         features.data() + i * vdt::vlm::num_detection_features)
                .is_ok());
    classes[i] = static_cast<int64_t>(response.detections[i].cls);
  }
  const auto t_features = view(features.data(), {static_cast<int64_t>(kDetections),
                                                 static_cast<int64_t>(vdt::vlm::num_detection_features)});
  const auto t_classes = torch::from_blob(classes.data(), {static_cast<int64_t>(kDetections)}, torch::kInt64);
  const auto speed = static_cast<int64_t>(response.advice.speed);
  const auto direction = static_cast<int64_t>(response.advice.direction);
  const auto single = torch_schedule(*policy, false), renoised = torch_schedule(*policy, true);
  const auto torch_plan_tokens = [&] {
    return peer.plan(t_tokens, peer.context(speed, direction, t_features, t_classes), t_proposal, single);
  };
  const auto torch_plan_grid = [&] {
    return peer.plan(peer.bev_tokens(t_grid), peer.context(speed, direction, t_features, t_classes), t_proposal, single);
  };

  // Ours against the peer. Tolerance: 1e-4 relative to the largest waypoint coordinate (~15 m
  // here), i.e. ~1.5 mm: float accumulation over 10 steps x 4 blocks of 128..512-long dot products,
  // in a different order (OpenBLAS vs our kernels), measured ~1e-6 relative; the contract's 1e-4
  // absolute is at the tiny parity config, whose paths are ~1 m.
  const auto scale = [](const std::vector<S>& v) {
    double s = 0;
    for (const S x : v) s = std::max(s, static_cast<double>(std::fabs(x)));
    return s;
  };
  const double tol = 1e-4 * scale(wp);
  {
    const auto got = torch_plan_tokens().contiguous();
    const double err = max_abs(got.data_ptr<float>(), wp.data(), kSample);
    INFO("vdt vs LibTorch, plan from tokens: max |diff| " << err << " m, tolerance " << tol);
    CHECK(err <= tol);
    const auto got_grid = torch_plan_grid().contiguous();
    const double err_grid = max_abs(got_grid.data_ptr<float>(), wp_grid.data(), kSample);
    INFO("vdt vs LibTorch, plan from the grid: max |diff| " << err_grid << " m, tolerance " << tol);
    CHECK(err_grid <= tol);
    WARN("vdt vs LibTorch on the waypoints: max |diff| " << err << " m (tokens), " << err_grid << " m (grid)");
  }

  // K = 16 renoised samples: one plan_batch against 16 plan(noise) calls and the peer's batch.
  std::vector<S> eps(static_cast<std::size_t>(K) * kSample), batch(eps.size()), singles(eps.size()), best(kSample);
  fill(eps.data(), eps.size(), 11, 1.0f);
  vdt::diffusion::FixedNoise<S> noise{vdt::Span<const S>(eps)};
  const auto plan_batch = [&] {
    noise.rewind();
    return policy->plan_batch(from_tokens, K, noise, vdt::Span<S>(batch), Policy::Plan{vdt::Span<S>(best)}, ws);
  };
  const auto plan_singles = [&] {
    noise.rewind();
    vdt::Status st;
    for (std::size_t k = 0; k < K && st.is_ok(); ++k) {
      st = policy->plan(from_tokens, noise, Policy::Plan{vdt::Span<S>(singles.data() + k * kSample, kSample)}, ws);
    }
    return st;
  };
  REQUIRE_OK(plan_batch());
  REQUIRE_OK(plan_singles());
  // The batch is K single plans through the batch dimension: the same products row by row, so the
  // contract asks equality up to the kernels' row-blocking (1e-5 relative, the nn batch tests').
  CHECK(max_abs(batch.data(), singles.data(), batch.size()) <= 1e-5 * scale(singles));
  const double renoise = planner::PolicyOptions{}.sigma_start;  // renoise_sigma < 0 (default): = sigma_start
  const auto t_eps = view(eps.data(), {K, N, 2});
  const auto torch_batch = [&] {
    return peer.plan(t_tokens, peer.context(speed, direction, t_features, t_classes), t_proposal, renoised, t_eps, renoise);
  };
  {
    const auto got = torch_batch().contiguous();
    const double err = max_abs(got.data_ptr<float>(), batch.data(), batch.size());
    INFO("vdt vs LibTorch, K = 16: max |diff| " << err << " m, tolerance " << 1e-4 * scale(batch));
    CHECK(err <= 1e-4 * scale(batch));
  }

  // The frozen TorchScript module of the same weights.
  const std::string script_path = env("VDT_PLANNER_TORCHSCRIPT");
  torch::jit::Module script;
  bool have_script = false;
  if (script_path.empty()) {
    WARN("VDT_PLANNER_TORCHSCRIPT not set: the TorchScript peer is skipped (tools/run_benchmarks.sh planner exports it)");
  } else if (source == "seeded random weights (VDT_PLANNER_WEIGHTS not set)") {
    WARN("VDT_PLANNER_TORCHSCRIPT given without VDT_PLANNER_WEIGHTS: its weights are not ours, skipped");
  } else {
    script = torch::jit::load(script_path);
    script.eval();
    have_script = true;
  }
  const auto script_plan = [&] {
    return script.forward({t_tokens, peer.context(speed, direction, t_features, t_classes), t_proposal}).toTensor();
  };
  if (have_script) {
    const auto got = script_plan().contiguous();
    REQUIRE(static_cast<std::size_t>(got.numel()) == kSample);
    const double err = max_abs(got.data_ptr<float>(), wp.data(), kSample);
    INFO("vdt vs TorchScript: max |diff| " << err << " m, tolerance " << tol);
    CHECK(err <= tol);
  }

  // ---- timing --------------------------------------------------------------------------------
  {  // the machine's GEMM peak and our Linear's, in this run
    vdt_bench::GemmInputs in(256);
    BENCHMARK("eigen gemm 256") {
      in.c.noalias() = in.a * in.b;
      return in.c(0, 0);
    };
    auto lin = std::make_unique<nn::Linear<float, 256, 256>>();
    fill(lin->weight.data(), 256 * 256, 3, 0.05f);
    lin->pack();
    std::vector<float> x(64 * 256), y(64 * 256), lws(lin->workspace_size(64));
    fill(x.data(), x.size(), 4, 1.0f);
    vdt::Workspace<float> lw{vdt::Span<float>(lws)};
    BENCHMARK("vdt linear 256x256, 64 tokens") { return lin->forward(x, 64, y, lw).is_ok(); };
  }
  {  // the cache-resident read rate (4 MiB, as machine_limits.cpp): a step streams ~4.2 MB of weights
    std::vector<std::uint64_t> src((std::size_t{4} << 20) / 8);
    for (std::size_t i = 0; i < src.size(); ++i) src[i] = i * 0x9E3779B97F4A7C15ull;
    BENCHMARK("read 4MiB (L3)") {
      std::uint64_t acc = 0;
      for (const std::uint64_t w : src) acc ^= w;
      return acc;
    };
  }
  BENCHMARK("vdt plan from BEV tokens") { return policy->plan(from_tokens, Policy::Plan{vdt::Span<S>(wp)}, ws).is_ok(); };
  BENCHMARK("vdt plan from BEV grid (BFC inside)") {
    return policy->plan(from_grid, Policy::Plan{vdt::Span<S>(wp_grid)}, ws).is_ok();
  };
  std::vector<S> encoded(tokens.size());
  BENCHMARK("vdt BFC alone (grid to tokens)") { return policy->encode_bev(from_grid, encoded, ws).is_ok(); };
  BENCHMARK("vdt plan_batch K=16") { return plan_batch().is_ok(); };
  BENCHMARK("vdt 16 single plans (renoised)") { return plan_singles().is_ok(); };
  BENCHMARK("torch plan from BEV tokens") { return torch_plan_tokens(); };
  BENCHMARK("torch plan from BEV grid") { return torch_plan_grid(); };
  BENCHMARK("torch plan K=16 (one batched call)") { return torch_batch(); };
  if (have_script) {
    BENCHMARK("torchscript frozen plan from BEV tokens") { return script_plan(); };
  }
#if VDT_BENCH_HAS_PIPELINE
  pipeline_stages(*policy, response);
#endif
}
