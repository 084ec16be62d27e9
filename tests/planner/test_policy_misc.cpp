// planner::Policy<DefaultConfig> (float, d = 128, 4 blocks, 100 BEV tokens, 16 context tokens,
// 10 steps, K up to 16) with random weights given through visit_weights: no heap allocation in
// plan and plan_batch, workspace_size() exact, batched samples against single plans, the cost
// selection, prepare()'s refusals, and every bad-input class of check_inputs (code and message).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/planner/policy.hpp"

namespace {

namespace planner = vdt::planner;
using Policy = planner::Policy<planner::DefaultConfig>;
using vdt::Errc;
using vdt::Span;
using vdt::Status;

constexpr std::size_t kN2 = Policy::sample_size;

// Random weights (N(0, 0.05^2): adaLN not zero, so every block changes its input) and non-trivial
// path statistics.
std::unique_ptr<Policy> random_policy(std::uint64_t seed = 16) {
  auto p = std::make_unique<Policy>();
  vdt::PhiloxStream rng(seed, 0);
  const Status s = p->visit_weights([&](std::string_view, auto slot, vdt::nn::WeightShape shape) {
    float* data = slot;
    const auto count = static_cast<std::size_t>(shape.numel());
    rng.fill_normal(data, count);
    for (std::size_t i = 0; i < count; ++i) data[i] *= 0.05f;
    return Status{};
  });
  REQUIRE(s.is_ok());
  p->path_mean[0] = 1.5f;
  p->path_mean[1] = 0.0f;
  p->path_std[0] = 2.0f;
  p->path_std[1] = 0.5f;
  REQUIRE(p->prepare().is_ok());
  return p;
}

// One scene: a random BEV grid (only where BFC is under test: 2.56 M cells are slow in the
// sanitizer build) or random BEV tokens, a Response with advice and three detections, a gentle
// left curve.
struct Scene {
  std::vector<float> grid;
  std::vector<float> tokens = std::vector<float>(static_cast<std::size_t>(Policy::bev_tokens) * 128);
  std::unique_ptr<Policy::Response> response = std::make_unique<Policy::Response>();
  std::vector<float> proposal;
  explicit Scene(bool with_grid) {
    vdt::PhiloxStream rng(7, 1);
    if (with_grid) {
      grid.resize(static_cast<std::size_t>(64) * 200 * 200);
      rng.fill_normal(grid.data(), grid.size());
    }
    rng.fill_normal(tokens.data(), tokens.size());
    Policy::Response& r = *response;
    r.advice.speed = vdt::vlm::Speed::decelerate;
    r.advice.direction = vdt::vlm::Direction::left;
    r.num_detections = 3;
    r.detections[0].cls = vdt::vlm::ObjectClass::car;
    r.detections[0].x = 12.5f;
    r.detections[0].y = -3.0f;
    r.detections[1].cls = vdt::vlm::ObjectClass::pedestrian;
    r.detections[1].x = 6.0f;
    r.detections[1].y = 2.5f;
    r.detections[1].has_heading = true;
    r.detections[1].heading = -1.5f;
    r.detections[2].cls = vdt::vlm::ObjectClass::truck;
    r.detections[2].x = 20.0f;
    r.detections[2].y = 4.0f;
    r.detections[2].size_dims = 2;
    r.detections[2].size[0] = 8.0f;
    r.detections[2].size[1] = 2.5f;
    for (int j = 0; j < 6; ++j) {
      proposal.push_back(2.2f * static_cast<float>(j + 1));
      proposal.push_back(0.08f * static_cast<float>((j + 1) * (j + 1)));
    }
  }
  Policy::Inputs inputs() const {
    Policy::Inputs in;
    if (grid.empty()) {
      in.bev_tokens = tokens;
    } else {
      in.bev_grid = grid;
    }
    in.response = response.get();
    in.proposal = proposal;
    return in;
  }
};

double max_abs_diff(const float* a, const float* b, std::size_t n) {
  double m = 0;
  for (std::size_t i = 0; i < n; ++i) m = std::max(m, std::fabs(static_cast<double>(a[i]) - static_cast<double>(b[i])));
  return m;
}

// n floats starting on a 64-byte boundary (so that the Workspace skips nothing and its high water
// is exactly what the pieces take).
struct AlignedBuffer {
  std::vector<float> raw;
  Span<float> span;
  explicit AlignedBuffer(std::size_t n) : raw(n + 16) {
    const auto address = reinterpret_cast<std::uintptr_t>(raw.data());
    const std::size_t skip = (64 - address % 64) % 64 / sizeof(float);
    span = Span<float>(raw.data() + skip, n);
  }
};

void check_error(const Status& s, Errc code, const char* text) {
  CAPTURE(s.message());
  CHECK(s.code() == code);
  CHECK(std::string(s.message()).find(text) != std::string::npos);
}

}  // namespace

TEST_CASE("planner default config: plan and plan_batch allocate nothing, and workspace_size is exact") {
  const auto policy = random_policy();
  const Scene scene(true);  // from the grid: BFC inside the plan
  const Policy::Inputs in = scene.inputs();
  const std::size_t slack = vdt::workspace_slack<float>();

  // plan with the trajectory on an aligned buffer: high water = size - slack, exactly.
  AlignedBuffer work(Policy::workspace_size(1));
  std::vector<float> wp(kN2), traj(Policy::trajectory_size());
  {
    vdt::Workspace<float> ws(work.span);
    Status s;
    const auto counts = vdt::testing::count_allocations([&] { s = policy->plan(in, {wp, traj}, ws); });
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    CHECK(counts.total() == 0);
    CHECK(ws.high_water() + slack == Policy::workspace_size(1));
    for (float v : wp) CHECK(std::isfinite(v));
  }
  // A workspace one aligned piece short fails by name, never overruns.
  {
    AlignedBuffer small(Policy::workspace_size(1) - slack - 1);
    vdt::Workspace<float> ws(small.span);
    check_error(policy->plan(in, {wp, traj}, ws), Errc::capacity_exceeded, "workspace: ");
  }
  // plan_batch(16) with a cost and the trajectory, from the BEV tokens (BFC is covered above; the
  // encoding stage is not the workspace's largest at K = 16, so the exact size is still reached).
  Policy::Inputs from_tokens = in;
  from_tokens.bev_grid = {};
  from_tokens.bev_tokens = scene.tokens;
  AlignedBuffer big(Policy::workspace_size(16));
  std::vector<float> batch(16 * kN2), chosen(kN2), chosen_traj(Policy::trajectory_size());
  {
    vdt::Workspace<float> ws(big.span);
    vdt::diffusion::GaussianNoise<float> noise(3, 0);
    const auto cost = [](Span<const float> path) { return -path[11]; };  // leftmost end point
    std::size_t best = 99;
    Status s;
    const auto counts = vdt::testing::count_allocations(
        [&] { s = policy->plan_batch(from_tokens, 16, noise, batch, {chosen, chosen_traj}, ws, cost, &best); });
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    CHECK(counts.total() == 0);
    CHECK(ws.high_water() + slack == Policy::workspace_size(16));
    // The chosen sample is the argmin of the cost, first on ties, and its path is copied out.
    std::size_t want = 0;
    for (std::size_t k = 1; k < 16; ++k) {
      if (-batch[k * kN2 + 11] < -batch[want * kN2 + 11]) want = k;
    }
    CHECK(best == want);
    CHECK(std::equal(chosen.begin(), chosen.end(), batch.begin() + static_cast<std::ptrdiff_t>(want * kN2)));
    // The chosen trajectory ends on the chosen path (its last row is the last x0 prediction, which
    // the exponential integrator's final step to sigma 0 returns as the sample).
    const std::size_t last = static_cast<std::size_t>(policy->evaluated_steps(true)) * kN2;
    CHECK(max_abs_diff(chosen_traj.data() + last, chosen.data(), kN2) <= 1e-5);
  }
}

TEST_CASE("planner default config: batch item k equals plan(noise) with the same eps") {
  const auto policy = random_policy();
  const Scene scene(false);
  const Policy::Inputs in = scene.inputs();
  std::vector<float> work(Policy::workspace_size(8));
  vdt::Workspace<float> ws(work);
  // eps for 8 items, then some items' eps replayed alone.
  std::vector<float> eps(8 * kN2);
  vdt::PhiloxStream rng(11, 2);
  rng.fill_normal(eps.data(), eps.size());
  std::vector<float> batch(8 * kN2), chosen(kN2);
  vdt::diffusion::FixedNoise<float> all(eps);
  REQUIRE(policy->plan_batch(in, 8, all, batch, {chosen}, ws).is_ok());
  double worst = 0, spread = 0;
  for (std::size_t k = 0; k < 8; ++k) {
    spread = std::max(spread, max_abs_diff(batch.data(), batch.data() + k * kN2, kN2));
  }
  // Items at the start, inside and at the end of the 48 waypoint rows (the GEMM tiles differ).
  for (std::size_t k : {std::size_t{0}, std::size_t{3}, std::size_t{7}}) {
    vdt::diffusion::FixedNoise<float> one(Span<const float>(eps.data() + k * kN2, kN2));
    std::vector<float> wp(kN2);
    REQUIRE(policy->plan(in, one, {wp}, ws).is_ok());
    worst = std::max(worst, max_abs_diff(wp.data(), batch.data() + k * kN2, kN2));
  }
  CAPTURE(worst);
  CAPTURE(spread);
  // The same graph on 8 items instead of 1: the condition K/V and the modulation rows are the
  // same memory, only the GEMM row tiling of the waypoint tokens differs (48 rows vs 6: the panel
  // kernel's partial sums split differently for a tail tile), a few float roundings per product:
  // 1e-4 m, the parity bound.
  CHECK(worst <= 1e-4);
  CHECK(spread > 1e-3);  // the samples differ (the check above is not vacuous)
  // The deterministic plan is not a batch item: it starts from the proposal at sigma_start.
  std::vector<float> det(kN2), det2(kN2);
  REQUIRE(policy->plan(in, {det}, ws).is_ok());
  REQUIRE(policy->plan(in, {det2}, ws).is_ok());
  CHECK(det == det2);  // deterministic, bit for bit
}

TEST_CASE("planner default config: prepare refuses what no schedule can start from") {
  auto policy = random_policy();
  planner::PolicyOptions o;
  o.sigma_start = 0.001;  // below the VE sigma of timestep 0 (~0.01)
  check_error(policy->prepare(o), Errc::invalid_argument, "fewer than the 10 steps");
  CHECK(!policy->prepared());
  const Scene scene(false);
  std::vector<float> work(Policy::workspace_size(1)), wp(kN2);
  vdt::Workspace<float> ws(work);
  check_error(policy->plan(scene.inputs(), {wp}, ws), Errc::invalid_argument, "prepare() has not run");
  o.sigma_start = -1;
  check_error(policy->prepare(o), Errc::invalid_argument, "sigma_start = -1");
  o.sigma_start = 0.5;
  o.renoise_sigma = std::nan("");
  check_error(policy->prepare(o), Errc::invalid_argument, "renoise_sigma");
  o.renoise_sigma = -1;
  policy->path_std[1] = 0.0f;
  check_error(policy->prepare(o), Errc::invalid_argument, "path_std[1] = 0");
  policy->path_std[1] = 0.5f;
  REQUIRE(policy->prepare(o).is_ok());
  // The schedules of the contract: t_start(0.5) and t_start(sqrt(0.5)), 10 EI steps each.
  CHECK(policy->evaluated_steps(false) == 10);
  CHECK(policy->timesteps(false)[0] > policy->timesteps(false)[9]);
  CHECK(policy->timesteps(true)[0] > policy->timesteps(false)[0]);
  CHECK(policy->sigmas(false)[0] <= 0.5f);
  CHECK(policy->sigmas(false)[10] == 0.0f);
}

TEST_CASE("planner default config: every bad input is refused by name before any compute") {
  const auto policy = random_policy();
  Scene scene(true);
  std::vector<float> work(Policy::workspace_size(2)), wp(kN2), traj(Policy::trajectory_size());
  vdt::Workspace<float> ws(work);
  const auto refuse = [&](const Policy::Inputs& in, Errc code, const char* text) {
    check_error(policy->check_inputs(in), code, text);
    // plan refuses the same way, and touches no workspace.
    vdt::Workspace<float> fresh(work);
    check_error(policy->plan(in, {wp}, fresh), code, text);
    CHECK(fresh.high_water() <= vdt::workspace_slack<float>());
  };
  REQUIRE(policy->check_inputs(scene.inputs()).is_ok());

  std::vector<float> five(scene.proposal.begin(), scene.proposal.end() - 2);
  Policy::Inputs in = scene.inputs();
  in.proposal = five;
  refuse(in, Errc::shape_mismatch, "proposal has 5 waypoints, the policy plans 6");
  std::vector<float> odd(scene.proposal.begin(), scene.proposal.end() - 1);
  in.proposal = odd;
  refuse(in, Errc::shape_mismatch, "proposal has 11 values");

  in = scene.inputs();
  in.bev_grid = {};
  refuse(in, Errc::invalid_argument, "neither bev_grid nor bev_tokens");
  std::vector<float> tokens(static_cast<std::size_t>(Policy::bev_tokens) * 128, 0.5f);
  in = scene.inputs();
  in.bev_tokens = tokens;
  refuse(in, Errc::invalid_argument, "both bev_grid and bev_tokens");
  in = scene.inputs();
  in.bev_grid = Span<const float>(scene.grid.data(), scene.grid.size() - 200);
  refuse(in, Errc::shape_mismatch, "the BEV grid has 2559800 elements");
  in.bev_grid = {};
  in.bev_tokens = Span<const float>(tokens.data(), tokens.size() - 128);
  refuse(in, Errc::shape_mismatch, "bev_tokens has 12672 elements, expected 100 x 128");

  in = scene.inputs();
  in.response = nullptr;
  refuse(in, Errc::invalid_argument, "no response");
  std::vector<float> emb(8, 0.0f);
  in = scene.inputs();
  in.context_embeddings = emb;
  in.context_count = 1;
  refuse(in, Errc::invalid_argument, "context_embeddings are given, the policy's context is structured");
  {
    auto r = std::make_unique<Policy::Response>(*scene.response);
    r->num_detections = 33;
    in = scene.inputs();
    in.response = r.get();
    refuse(in, Errc::out_of_range, "num_detections is 33, its capacity is 32");
  }

  // Values: NaN or infinity named with the index, the proposal first.
  std::vector<float> bad(scene.proposal);
  bad[7] = std::nanf("");
  in = scene.inputs();
  in.proposal = bad;
  refuse(in, Errc::not_finite, "proposal[3, 1] is nan");
  {
    float& cell = scene.grid[(static_cast<std::size_t>(5) * 200 + 17) * 200 + 42];
    const float kept = cell;
    cell = INFINITY;
    refuse(scene.inputs(), Errc::not_finite, "at channel 5, cell (x 17, y 42)");
    cell = kept;
  }
  tokens[130] = -INFINITY;
  in = scene.inputs();
  in.bev_grid = {};
  in.bev_tokens = tokens;
  refuse(in, Errc::not_finite, "bev_tokens[1, 2] is -inf");
  {
    auto r = std::make_unique<Policy::Response>(*scene.response);
    r->detections[1].heading = NAN;
    in = scene.inputs();
    in.response = r.get();
    refuse(in, Errc::not_finite, "detections[1].heading is nan");
  }

  // Plan-level: k and the output spans (from the tokens: the failing costs run whole plans).
  in = scene.inputs();
  in.bev_grid = {};
  in.bev_tokens = scene.tokens;
  vdt::diffusion::GaussianNoise<float> noise(1, 0);
  std::vector<float> out_k(17 * kN2);
  check_error(policy->plan_batch(in, 0, noise, out_k, {wp}, ws), Errc::invalid_argument, "k = 0 samples");
  check_error(policy->plan_batch(in, 17, noise, out_k, {wp}, ws), Errc::invalid_argument, "k = 17 samples");
  check_error(policy->plan_batch(in, 2, noise, Span<float>(out_k.data(), kN2), {wp}, ws), Errc::shape_mismatch,
              "out_k has 12 values, 2 samples");
  check_error(policy->plan(in, {Span<float>(wp.data(), 10)}, ws), Errc::shape_mismatch, "waypoints has 10 values");
  check_error(policy->plan(in, {wp, Span<float>(traj.data(), 12)}, ws), Errc::shape_mismatch, "trajectory has 12 values");
  // A cost that fails names the sample; a non-finite cost is refused.
  const auto failing = [](Span<const float>) -> vdt::Expected<float> {
    return Status(Errc::invalid_argument, "cost raster missing");
  };
  check_error(policy->plan_batch(in, 2, noise, out_k, {wp}, ws, failing), Errc::invalid_argument,
              "cost raster missing (the cost of sample 0)");
  const auto nan_cost = [](Span<const float>) { return std::nanf(""); };
  check_error(policy->plan_batch(in, 2, noise, out_k, {wp}, ws, nan_cost), Errc::not_finite, "the cost of sample 0 is nan");
  // A noise source that fails stops the plan with its message.
  vdt::diffusion::FixedNoise<float> short_noise(Span<const float>(out_k.data(), 5));
  check_error(policy->plan(in, short_noise, {wp}, ws), Errc::out_of_range, "FixedNoise exhausted");
}

TEST_CASE("planner default config: the start_timestep policy equals sigma_start = ve_sigma(t)") {
  // ve_sigma(t) = sqrt((1 - acp[t]) / acp[t]) from the float32 training table, in float, as
  // PolicyOptions::start_timestep documents: the two options must give the same schedules and
  // the same plans, bit for bit.
  vdt::diffusion::TrainSchedule<1000> train;
  REQUIRE(train.configure(vdt::diffusion::BetaConfig{}).is_ok());
  const int t = 120;
  const float a = train.alphas_cumprod[static_cast<std::size_t>(t)];
  const float ve = std::sqrt((1.0f - a) / a);
  auto by_t = random_policy();
  auto by_sigma = random_policy();
  planner::PolicyOptions ot;
  ot.start_timestep = t;
  planner::PolicyOptions os;
  os.sigma_start = static_cast<double>(ve);
  REQUIRE(by_t->prepare(ot).is_ok());
  REQUIRE(by_sigma->prepare(os).is_ok());
  CHECK(by_t->timesteps(false)[0] == t);  // t_start is t itself
  CHECK(by_t->sigma_start(false) == by_sigma->sigma_start(false));
  CHECK(by_t->renoise_sigma() == ve);  // the renoise default follows the start
  for (bool renoised : {false, true}) {
    REQUIRE(by_t->evaluated_steps(renoised) == by_sigma->evaluated_steps(renoised));
    for (int i = 0; i < by_t->evaluated_steps(renoised); ++i) {
      CHECK(by_t->timesteps(renoised)[static_cast<std::size_t>(i)] == by_sigma->timesteps(renoised)[static_cast<std::size_t>(i)]);
    }
  }
  const Scene scene(false);
  std::vector<float> work(Policy::workspace_size(1)), wa(kN2), wb(kN2);
  vdt::Workspace<float> ws(work);
  REQUIRE(by_t->plan(scene.inputs(), {wa}, ws).is_ok());
  REQUIRE(by_sigma->plan(scene.inputs(), {wb}, ws).is_ok());
  CHECK(std::memcmp(wa.data(), wb.data(), kN2 * sizeof(float)) == 0);
  // Out of range: named, and the policy is left unprepared.
  ot.start_timestep = 1000;
  check_error(by_t->prepare(ot), Errc::out_of_range, "start_timestep = 1000 is outside 0..999");
  CHECK(!by_t->prepared());
  ot.start_timestep = -2;
  check_error(by_t->prepare(ot), Errc::out_of_range, "start_timestep = -2 is outside 0..999");
  ot.start_timestep = 5;  // in range, but fewer timesteps than the 10 steps
  check_error(by_t->prepare(ot), Errc::invalid_argument, "fewer than the 10 steps");
}

TEST_CASE("planner default config: the footprint docs/planner.md quotes") {
  // docs/planner.md, "Planning calls": workspace_size(1) and workspace_size(16) in floats. Without
  // packed weights (VDT_NN_PACKED_WEIGHTS=0) a Linear packs its weight per product in the workspace
  // (nn/gemm.hpp linear_workspace_size), so the sizes are larger; the docs quote both.
#if VDT_NN_PACKED_WEIGHTS
  CHECK(Policy::workspace_size(1) == 148656);
  CHECK(Policy::workspace_size(16) == 207568);
#else
  CHECK(Policy::workspace_size(1) == 179888);
  CHECK(Policy::workspace_size(16) == 264848);
#endif
  char line[160];
  std::snprintf(line, sizeof line, "workspace_size(1) = %zu, workspace_size(16) = %zu floats, sizeof(Policy) = %zu bytes",
                Policy::workspace_size(1), Policy::workspace_size(16), sizeof(Policy));
  MESSAGE(line);
}
