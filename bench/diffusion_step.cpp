// One scheduler step on the planner's 6x2 path and on diffusers' 4x3x8x8 test sample, float,
// DDIM's set_timesteps, and a batch of 16 paths stepped at once against 16 single steps. The peers, tools/bench_diffusion_peer.py, time the same steps in torch
// (the re-implementation of diffusers' and k-diffusion's formulas the parity tests use).
#include <algorithm>
#include <cstddef>
#include <string>
#include <vector>

#include <catch2/catch.hpp>
#include <vdt/diffusion.hpp>

namespace vd = vdt::diffusion;

namespace {

template <std::size_t N>
void bench_steps(const char* shape) {
  std::vector<float> x(N), out(N), x0(N), prev(N);
  for (std::size_t i = 0; i < N; ++i) {
    x[i] = static_cast<float>(i % 17) / 17.0f - 0.5f;
    out[i] = static_cast<float>(i % 5) / 5.0f - 0.4f;
  }
  vd::Ddim<float, N, 50> ddim;
  REQUIRE(ddim.set_timesteps(50).is_ok());
  const int t = ddim.timesteps()[25];
  BENCHMARK(std::string("ddim step, ") + shape) {
    return ddim.step(out, t, x, prev, x0).is_ok();
  };
  vd::DdimStepOptions<float> eta;
  eta.eta = 1.0f;
  eta.variance_noise = out;
  BENCHMARK(std::string("ddim step eta=1, ") + shape) {
    return ddim.step(out, t, x, prev, x0, eta).is_ok();
  };

  vd::FixedNoise<float> none;  // the deterministic steps draw no noise
  vdt::Workspace<float> no_scratch(vdt::Span<float>{});  // DPM-Solver's and the EI's steps take none
  vd::DpmSolverMultistep<float, N, 50> dpm;
  REQUIRE(dpm.set_timesteps(50).is_ok());
  for (int i = 0; i < 25; ++i) REQUIRE(dpm.step_at(i, out, prev, no_scratch, none, 0.0f).is_ok());
  // The multistep schedulers step in place: each iteration first copies the state back in, so a
  // repeated step does not feed on itself (the copy is included in the time).
  std::vector<float> state(N);
  BENCHMARK(std::string("dpmsolver++ 2M step, ") + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    return dpm.step_at(25, out, state, no_scratch, none, 0.0f).is_ok();
  };

  vd::ExponentialIntegrator<float, N, 50> ei(vd::IntegratorOrder::second);
  REQUIRE(ei.set_karras(50, 0.002f, 80.0f).is_ok());
  REQUIRE(ei.step(24, out, prev).is_ok());
  BENCHMARK(std::string("exponential integrator 2M step, ") + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    return ei.step(25, out, state).is_ok();
  };
}

// B items in one step_at against B calls of one item, DDIM with dynamic thresholding (per item)
// and eta = 1 (noise drawn per item): the batch saves only the per-call checks, a scheduler step
// being elementwise; what batching buys is one model call for all items.
void bench_batch() {
  constexpr std::size_t B = 16, n = 12;
  vd::DdimConfig c;
  c.thresholding = true;
  vd::Ddim<float, B * n, 50> ddim;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(50).is_ok());
  std::vector<float> x(B * n), out(B * n), scratch(vd::Ddim<float, B * n, 50>::step_workspace_size(B * n) + 64);
  for (std::size_t i = 0; i < x.size(); ++i) out[i] = static_cast<float>(i % 5) / 5.0f - 0.4f;
  vd::GaussianNoise<float> noise(1);
  vdt::Workspace<float> ws(scratch);
  BENCHMARK("ddim step_at thresholding eta=1, 16 items of 6x2 in one call") {
    for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<float>(i % 17) / 17.0f - 0.5f;
    return ddim.step_at(25, out, x, ws, noise, 1.0f, B).is_ok();
  };
  BENCHMARK("ddim step_at thresholding eta=1, 16 calls of one 6x2 item") {
    for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<float>(i % 17) / 17.0f - 0.5f;
    bool ok = true;
    for (std::size_t b = 0; b < B; ++b) {
      ok = ddim.step_at(25, vdt::Span<const float>(out.data() + b * n, n), vdt::Span<float>(x.data() + b * n, n), ws,
                        noise, 1.0f, 1)
               .is_ok() &&
           ok;
    }
    return ok;
  };
}

}  // namespace

TEST_CASE("scheduler steps", "[diffusion]") {
  bench_steps<12>("6x2");
  bench_steps<4 * 3 * 8 * 8>("4x3x8x8");
  vd::Ddim<float, vd::kAnySampleSize, 1000> ddim;
  BENCHMARK("ddim set_timesteps(50)") { return ddim.set_timesteps(50).is_ok(); };
  bench_batch();
}
