// The scheduler/denoiser contract: the step descriptor, batches, the workspace convention, and the
// running moments the noise fit and the standardisation share.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"

#include "vdt/core/running_moments.hpp"
#include "vdt/diffusion.hpp"

namespace vd = vdt::diffusion;

namespace {

constexpr std::size_t kItem = 12;  // one item: a 6x2 path
constexpr std::size_t kBatch = 4;

// B items that differ in size, so that per-item thresholding takes a different quantile for each.
template <class S>
std::vector<S> batch_sample(std::size_t batch) {
  std::vector<S> x(batch * kItem);
  for (std::size_t b = 0; b < batch; ++b) {
    for (std::size_t k = 0; k < kItem; ++k) {
      x[b * kItem + k] = static_cast<S>((1.0 + 0.7 * static_cast<double>(b)) * std::sin(1.3 * static_cast<double>(k) + static_cast<double>(b)));
    }
  }
  return x;
}

// An elementwise model of (x, model_time, sigma): item b of a batch gets what item b alone gets.
template <class S>
vdt::Status toy_model(vdt::Span<const S> x, const vd::Step<S>& step, vdt::Span<S> out) {
  const S t = step.model_time;
  const S s = std::isfinite(step.sigma) ? step.sigma : S(1);
  for (std::size_t i = 0; i < x.size(); ++i) out[i] = x[i] * t / (t + 1) + S(0.01) * s * x[i] / (1 + s * s) + S(0.3);
  return {};
}

template <class Scheduler, class Noise>
std::vector<typename Scheduler::scalar_type> run(Scheduler& s, Noise& noise, std::vector<typename Scheduler::scalar_type> x,
                                                 std::size_t batch, double eta) {
  using S = typename Scheduler::scalar_type;
  std::vector<S> work(vd::denoise_workspace_size<Scheduler>(x.size()));
  vd::DenoiseOptions o;
  o.batch_size = batch;
  o.eta = eta;
  const vdt::Status st = vd::denoise(s, toy_model<S>, noise, vdt::Span<S>(x), vdt::Workspace<S>(work), o);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  return x;
}

// One item of a batch.
template <class S>
std::vector<S> item(const std::vector<S>& x, std::size_t b) {
  return std::vector<S>(x.begin() + static_cast<std::ptrdiff_t>(b * kItem), x.begin() + static_cast<std::ptrdiff_t>((b + 1) * kItem));
}

}  // namespace

TEST_CASE_TEMPLATE("every scheduler has the same template-parameter order", S, float, double) {
  // Scheduler<Scalar, MaxSampleSize, MaxSteps, ...>: one spelling, one meaning.
  static_assert(vd::Ddim<S, 24, 7>::max_sample_size == 24);
  static_assert(vd::DpmSolverMultistep<S, 24, 7>::max_sample_size == 24);
  static_assert(vd::ExponentialIntegrator<S, 24, 7>::max_sample_size == 24);
  static_assert(vd::Ddim<S>::max_sample_size == vd::kAnySampleSize);
  vd::Ddim<S, 24, 7> ddim;
  CHECK(ddim.set_timesteps(7).is_ok());
  CHECK(ddim.set_timesteps(8).code() == vdt::Errc::capacity_exceeded);  // the third argument is steps
  std::vector<S> x(25, S(0.1)), out(25, S(0)), x0(25);
  const vdt::Status st = ddim.step(out, ddim.timesteps()[0], x, x, x0);  // the second is the sample capacity
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(std::string(st.message()) == "sample has 25 elements, the capacity is 24 (the MaxSampleSize template argument)");
  vd::DpmSolverMultistep<S, 24, 7> dpm;
  CHECK(dpm.set_timesteps(8).code() == vdt::Errc::capacity_exceeded);
  vd::ExponentialIntegrator<S, 24, 7> ei;
  CHECK(ei.set_karras(8, S(0.1), S(10)).code() == vdt::Errc::capacity_exceeded);
  REQUIRE(ei.set_karras(7, S(0.1), S(10)).is_ok());
  CHECK(ei.step(0, vdt::Span<const S>(out), vdt::Span<S>(x)).code() == vdt::Errc::capacity_exceeded);
}

TEST_CASE_TEMPLATE("the step descriptor is the scheduler's table entry, and denoise passes exactly it", S, float,
                   double) {
  // A model that records what it is told.
  struct Recorder {
    std::vector<vd::Step<S>>* seen;
    vdt::Status operator()(vdt::Span<const S> x, const vd::Step<S>& step, vdt::Span<S> out) const {
      seen->push_back(step);
      for (std::size_t i = 0; i < x.size(); ++i) out[i] = S(0.5) * x[i];
      return {};
    }
  };
  vd::FixedNoise<S> none;
  std::vector<S> x = batch_sample<S>(2), work(vd::denoise_workspace_size<vd::Ddim<S>>(2 * kItem));
  vd::DenoiseOptions o;
  o.batch_size = 2;
  o.first_step = 3;

  SUBCASE("Ddim: the timestep and sqrt((1 - acp) / acp) at it") {
    vd::DdimConfig c;
    c.timestep_spacing = vd::TimestepSpacing::trailing;
    vd::Ddim<S> ddim;
    REQUIRE(ddim.configure(c).is_ok());
    REQUIRE(ddim.set_timesteps(10).is_ok());
    std::vector<vd::Step<S>> seen;
    REQUIRE(vd::denoise(ddim, Recorder{&seen}, none, vdt::Span<S>(x), vdt::Workspace<S>(work), o).is_ok());
    REQUIRE(seen.size() == ddim.timesteps().size() - 3);
    for (std::size_t k = 0; k < seen.size(); ++k) {
      const int i = static_cast<int>(k) + 3;
      const int t = ddim.timesteps()[static_cast<std::size_t>(i)];
      const auto T = ddim.alphas_cumprod().size();
      const auto a = static_cast<S>(ddim.alphas_cumprod()[t < 0 ? T - 1 : static_cast<std::size_t>(t)]);
      CHECK(seen[k].index == i);
      CHECK(seen[k].model_time == static_cast<S>(t));
      CHECK(seen[k].sigma == std::sqrt((1 - a) / a));
      CHECK(seen[k].batch_size == 2);
    }
  }
  SUBCASE("DpmSolverMultistep: the timestep and its sigmas() entry") {
    vd::DpmSolverMultistep<S, 2 * kItem> dpm;
    REQUIRE(dpm.set_timesteps(10).is_ok());
    std::vector<vd::Step<S>> seen;
    REQUIRE(vd::denoise(dpm, Recorder{&seen}, none, vdt::Span<S>(x), vdt::Workspace<S>(work), o).is_ok());
    REQUIRE(seen.size() == 7);
    for (std::size_t k = 0; k < seen.size(); ++k) {
      const std::size_t i = k + 3;
      CHECK(seen[k].index == static_cast<int>(i));
      CHECK(seen[k].model_time == static_cast<S>(dpm.timesteps()[i]));
      CHECK(seen[k].sigma == static_cast<S>(dpm.sigmas()[i]));
      // diffusers' sigmas are the VE sigmas of the timesteps, in float32.
      const float a = dpm.schedule().alphas_cumprod[static_cast<std::size_t>(dpm.timesteps()[i])];
      CHECK(dpm.sigmas()[i] == std::sqrt((1.0f - a) / a));
    }
  }
  SUBCASE("ExponentialIntegrator: sigmas()[i], and the timestep after set_vp") {
    vd::Ddim<S> vp;
    REQUIRE(vp.set_timesteps(10).is_ok());
    vd::ExponentialIntegrator<S, 2 * kItem> ei;
    REQUIRE(ei.set_vp(vp.schedule(), vp.timesteps()).is_ok());
    std::vector<vd::Step<S>> seen;
    REQUIRE(vd::denoise(ei, Recorder{&seen}, none, vdt::Span<S>(x), vdt::Workspace<S>(work), o).is_ok());
    REQUIRE(seen.size() == 7);
    for (std::size_t k = 0; k < seen.size(); ++k) {
      const std::size_t i = k + 3;
      CHECK(seen[k].index == static_cast<int>(i));
      CHECK(seen[k].model_time == static_cast<S>(vp.timesteps()[i]));
      CHECK(seen[k].sigma == ei.sigmas()[i]);
      // The same VE sigma the VP scheduler's descriptor gives for that timestep.
      CHECK(seen[k].sigma == vp.step_descriptor(static_cast<int>(i)).sigma);
    }
    REQUIRE(ei.set_karras(6, S(0.1), S(10)).is_ok());  // without timesteps the model time is sigma
    for (int i = 0; i < 6; ++i) {
      CHECK(ei.step_descriptor(i).model_time == ei.sigmas()[static_cast<std::size_t>(i)]);
      CHECK(ei.step_descriptor(i).sigma == ei.sigmas()[static_cast<std::size_t>(i)]);
    }
  }
}

TEST_CASE_TEMPLATE("Ddim's step descriptor: the stray trailing -1 reads entry T - 1, zero SNR gives a finite sigma", S, float,
                   double) {
  // Trailing n = 61: numpy's arange(1000, 0, -1000 / 61) has 62 entries, the last rounds to 0,
  // so diffusers' timesteps end in -1 and its step reads alphas_cumprod[-1].
  vd::DdimConfig c;
  c.timestep_spacing = vd::TimestepSpacing::trailing;
  vd::Ddim<S> ddim;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(61).is_ok());
  REQUIRE(ddim.timesteps().size() == 62);
  CHECK(ddim.timesteps()[0] == 999);
  CHECK(ddim.timesteps()[61] == -1);
  const vd::Step<S> last = ddim.step_descriptor(61);
  const auto a_last = static_cast<S>(ddim.alphas_cumprod()[999]);
  CHECK(last.model_time == S(-1));
  CHECK(last.sigma == std::sqrt((1 - a_last) / a_last));
  CHECK(last.sigma == ddim.step_descriptor(0).sigma);  // the same entry as t = 999
  // rescale_betas_zero_snr: acp[T - 1] = 0 would give sigma = +inf at t = 999 and at -1; both
  // read DpmSolverMultistep's 2^-24 floor instead, and every other step is unchanged.
  c.rescale_betas_zero_snr = true;
  c.prediction_type = vd::PredictionType::v_prediction;
  REQUIRE(ddim.configure(c).is_ok());
  REQUIRE(ddim.set_timesteps(61).is_ok());
  REQUIRE(ddim.alphas_cumprod()[999] == 0.0f);
  const S floor = static_cast<S>(0x1p-24f);
  const S expected = std::sqrt((1 - floor) / floor);
  for (const int i : {0, 61}) {
    CAPTURE(i);
    CHECK(std::isfinite(ddim.step_descriptor(i).sigma));
    CHECK(ddim.step_descriptor(i).sigma == expected);
  }
  for (int i = 1; i < 61; ++i) {
    const int t = ddim.timesteps()[static_cast<std::size_t>(i)];
    const auto a = static_cast<S>(ddim.alphas_cumprod()[static_cast<std::size_t>(t)]);
    CHECK(ddim.step_descriptor(i).sigma == std::sqrt((1 - a) / a));
  }
  vd::DpmSolverMultistepConfig dc;
  dc.timestep_spacing = vd::TimestepSpacing::trailing;
  dc.rescale_betas_zero_snr = true;
  dc.prediction_type = vd::PredictionType::v_prediction;
  vd::DpmSolverMultistep<S, 4> dpm;
  REQUIRE(dpm.configure(dc).is_ok());
  REQUIRE(dpm.set_timesteps(61).is_ok());
  REQUIRE(dpm.timesteps()[0] == 999);
  if constexpr (std::is_same_v<S, float>) CHECK(ddim.step_descriptor(0).sigma == dpm.step_descriptor(0).sigma);
}

TEST_CASE_TEMPLATE("B items in one call equal B single-item calls bit for bit", S, float, double) {
  const std::vector<S> x = batch_sample<S>(kBatch);

  SUBCASE("Ddim with dynamic thresholding, per item") {
    vd::DdimConfig c;
    c.thresholding = true;
    c.dynamic_thresholding_ratio = 0.8;
    c.sample_max_value = 1.5;
    vd::Ddim<S> ddim;
    REQUIRE(ddim.configure(c).is_ok());
    REQUIRE(ddim.set_timesteps(8).is_ok());
    vd::FixedNoise<S> none;
    const std::vector<S> all = run(ddim, none, x, kBatch, 0.0);
    const std::vector<S> as_one = run(ddim, none, x, 1, 0.0);  // one item of 48 values: one quantile
    bool differs = false;
    for (std::size_t b = 0; b < kBatch; ++b) {
      const std::vector<S> single = run(ddim, none, item(x, b), 1, 0.0);
      CHECK(std::memcmp(single.data(), all.data() + b * kItem, kItem * sizeof(S)) == 0);
      differs = differs || std::memcmp(as_one.data() + b * kItem, single.data(), kItem * sizeof(S)) != 0;
    }
    CHECK(differs);  // thresholding the batch as one item would not give the singles
  }
  SUBCASE("Ddim with eta > 0: the noise is drawn per item, in item order") {
    vd::Ddim<S> ddim;
    REQUIRE(ddim.set_timesteps(6).is_ok());
    const std::size_t steps = 6;
    std::vector<S> drawn(steps * kBatch * kItem);
    vd::GaussianNoise<S> gaussian(11);
    REQUIRE(gaussian.fill(drawn).is_ok());
    vd::FixedNoise<S> batch_noise(drawn);
    const std::vector<S> all = run(ddim, batch_noise, x, kBatch, 1.0);
    CHECK(batch_noise.offset() == drawn.size());
    for (std::size_t b = 0; b < kBatch; ++b) {
      std::vector<S> own;  // item b's draws: its slice of every step
      for (std::size_t s = 0; s < steps; ++s) {
        const auto* first = drawn.data() + (s * kBatch + b) * kItem;
        own.insert(own.end(), first, first + kItem);
      }
      vd::FixedNoise<S> item_noise(own);
      const std::vector<S> single = run(ddim, item_noise, item(x, b), 1, 1.0);
      CHECK(std::memcmp(single.data(), all.data() + b * kItem, kItem * sizeof(S)) == 0);
    }
  }
  SUBCASE("DpmSolverMultistep order 2 with thresholding: history and thresholds per item") {
    vd::DpmSolverMultistepConfig c;
    c.thresholding = true;
    c.dynamic_thresholding_ratio = 0.8;
    c.sample_max_value = 1.5;
    c.prediction_type = vd::PredictionType::sample;
    vd::DpmSolverMultistep<S, kBatch * kItem> dpm;
    REQUIRE(dpm.configure(c).is_ok());
    REQUIRE(dpm.set_timesteps(8).is_ok());
    vd::FixedNoise<S> none;
    const std::vector<S> all = run(dpm, none, x, kBatch, 0.0);
    for (std::size_t b = 0; b < kBatch; ++b) {
      vd::DpmSolverMultistep<S, kItem> one;
      REQUIRE(one.configure(c).is_ok());
      REQUIRE(one.set_timesteps(8).is_ok());
      const std::vector<S> single = run(one, none, item(x, b), 1, 0.0);
      CHECK(std::memcmp(single.data(), all.data() + b * kItem, kItem * sizeof(S)) == 0);
    }
  }
  SUBCASE("ExponentialIntegrator 2M: the previous prediction per item") {
    vd::ExponentialIntegrator<S, kBatch * kItem> ei;
    REQUIRE(ei.set_karras(8, S(0.02), S(20)).is_ok());
    vd::FixedNoise<S> none;
    const std::vector<S> all = run(ei, none, x, kBatch, 0.0);
    for (std::size_t b = 0; b < kBatch; ++b) {
      vd::ExponentialIntegrator<S, kItem> one;
      REQUIRE(one.set_karras(8, S(0.02), S(20)).is_ok());
      const std::vector<S> single = run(one, none, item(x, b), 1, 0.0);
      CHECK(std::memcmp(single.data(), all.data() + b * kItem, kItem * sizeof(S)) == 0);
    }
  }
  SUBCASE("a sample that does not split into batch_size items is refused") {
    vd::Ddim<S> ddim;
    REQUIRE(ddim.set_timesteps(4).is_ok());
    std::vector<S> y(13, S(0)), work(vd::denoise_workspace_size<vd::Ddim<S>>(13));
    vd::FixedNoise<S> none;
    vd::DenoiseOptions o;
    o.batch_size = 4;
    const vdt::Status st = vd::denoise(ddim, toy_model<S>, none, vdt::Span<S>(y), vdt::Workspace<S>(work), o);
    CHECK(st.code() == vdt::Errc::shape_mismatch);
    CHECK(std::string(st.message()) == "denoise: a sample of 13 elements does not split into 4 batch items");
  }
  SUBCASE("Ddim::step and DpmSolverMultistep::step refuse such a batch_size without thresholding too") {
    for (const std::size_t batch : {std::size_t{4}, std::size_t{0}}) {
      CAPTURE(batch);
      const std::string split = "13 elements do not split into " + std::to_string(batch) + " batch items";
      std::vector<S> y(13, S(0.5)), out(13, S(0.1)), x0(13);
      vd::Ddim<S> ddim;
      REQUIRE(ddim.set_timesteps(4).is_ok());
      vd::DdimStepOptions<S> opts;
      opts.batch_size = batch;
      const vdt::Status a = ddim.step(out, ddim.timesteps()[0], y, y, x0, opts);
      CHECK(a.code() == vdt::Errc::shape_mismatch);
      CHECK(std::string(a.message()) == "Ddim: " + split);
      vd::DpmSolverMultistep<S, 13> dpm;
      REQUIRE(dpm.set_timesteps(4).is_ok());
      const vdt::Status b = dpm.step(out, dpm.timesteps()[0], y, y, batch);
      CHECK(b.code() == vdt::Errc::shape_mismatch);
      CHECK(std::string(b.message()) == "DpmSolverMultistep: " + split);
      CHECK(y == std::vector<S>(13, S(0.5)));  // nothing was written
    }
  }
}

TEST_CASE("denoise_workspace_size is exact: the loop's high-water mark, and one scalar less fails") {
  // An aligned buffer needs no slack: the loop must fit in size - slack and not in one scalar less.
  constexpr std::size_t n = 2 * kItem + 3;  // not a multiple of the alignment
  alignas(64) static float buffer[1024];
  const auto check = [&](auto& scheduler, double eta) {
    using Sched = std::remove_reference_t<decltype(scheduler)>;
    const std::size_t need = vd::denoise_workspace_size<Sched>(n) - vdt::workspace_slack<float>();
    CAPTURE(need);
    std::vector<float> x(n, 0.25f);
    vd::GaussianNoise<float> noise(3);
    vd::DenoiseOptions o;
    o.eta = eta;
    vdt::Workspace<float> exact(vdt::Span<float>(buffer, need));
    const vdt::Status ok = vd::denoise(scheduler, toy_model<float>, noise, vdt::Span<float>(x), exact, o);
    REQUIRE_MESSAGE(ok.is_ok(), ok.message());
    CHECK(exact.high_water() == need);
    vdt::Workspace<float> short_by_one(vdt::Span<float>(buffer, need - 1));
    CHECK(vd::denoise(scheduler, toy_model<float>, noise, vdt::Span<float>(x), short_by_one, o).code() ==
          vdt::Errc::capacity_exceeded);
  };
  vd::Ddim<float> ddim;
  REQUIRE(ddim.set_timesteps(5).is_ok());
  check(ddim, 1.0);  // the model output, x0 and the variance noise
  static_assert(vd::denoise_workspace_size<vd::Ddim<float>>(n) ==
                vdt::workspace_sum(vdt::workspace_slack<float>(), 3 * vdt::aligned_count<float>(n)));
  vd::DpmSolverMultistep<float, n> dpm;
  REQUIRE(dpm.set_timesteps(5).is_ok());
  check(dpm, 0.0);  // only the model output
  static_assert(vd::denoise_workspace_size<decltype(dpm)>(n) ==
                vdt::workspace_slack<float>() + vdt::aligned_count<float>(n));
  vd::ExponentialIntegrator<float, n> ei;
  REQUIRE(ei.set_karras(5, 0.1f, 10.0f).is_ok());
  check(ei, 0.0);
  // Saturating: a size that overflows is SIZE_MAX, which check_workspace_size refuses.
  CHECK(vd::denoise_workspace_size<vd::Ddim<float>>(SIZE_MAX / 2) == SIZE_MAX);
  CHECK(vdt::check_workspace_size(vd::denoise_workspace_size<vd::Ddim<float>>(SIZE_MAX / 2), "denoise").code() ==
        vdt::Errc::capacity_exceeded);
}

TEST_CASE("a denoiser that takes scratch from denoise()'s workspace: exactly model_workspace more, given back") {
  // The model runs before step_at and gives its pieces back, so the two share one region: the
  // size is the output plus the larger of the two, and one scalar less fails.
  constexpr std::size_t n = 2 * kItem + 3;
  alignas(64) static float buffer[2048];
  const auto run = [&](auto& scheduler, std::size_t model_workspace, double eta) {
    using Sched = std::remove_reference_t<decltype(scheduler)>;
    CAPTURE(model_workspace);
    std::size_t calls = 0;
    // toy_model's output, computed through a scratch piece of exactly model_workspace scalars.
    const auto model = [&](vdt::Span<const float> x, const vd::Step<float>& step, vdt::Span<float> out,
                           vdt::Workspace<float>& ws) -> vdt::Status {
      vdt::Span<float> scratch;
      VDT_TRY(ws.take(model_workspace, scratch, "test model scratch"));
      VDT_TRY(toy_model<float>(x, step, vdt::Span<float>(scratch.data(), x.size())));
      for (std::size_t k = 0; k < x.size(); ++k) out[k] = scratch[k];
      ++calls;
      return {};
    };
    const std::size_t need = vd::denoise_workspace_size<Sched>(n, model_workspace) - vdt::workspace_slack<float>();
    CHECK(need == vdt::aligned_count<float>(n) + std::max(model_workspace, Sched::step_workspace_size(n)));
    std::vector<float> x(n, 0.25f), y(n, 0.25f);
    vd::DenoiseOptions o;
    o.eta = eta;
    vd::GaussianNoise<float> noise(3), noise2(3);
    vdt::Workspace<float> exact(vdt::Span<float>(buffer, need));
    const vdt::Status ok = vd::denoise(scheduler, model, noise, vdt::Span<float>(x), exact, o);
    REQUIRE_MESSAGE(ok.is_ok(), ok.message());
    CHECK(calls == static_cast<std::size_t>(scheduler.num_steps()));
    CHECK(exact.high_water() == need);
    // The same result as the three-argument form of the same model.
    std::vector<float> work(vd::denoise_workspace_size<Sched>(n));
    REQUIRE(vd::denoise(scheduler, toy_model<float>, noise2, vdt::Span<float>(y), vdt::Workspace<float>(work), o).is_ok());
    CHECK(std::memcmp(x.data(), y.data(), n * sizeof(float)) == 0);
    vdt::Workspace<float> short_by_one(vdt::Span<float>(buffer, need - 1));
    std::fill(x.begin(), x.end(), 0.25f);
    const vdt::Status st = vd::denoise(scheduler, model, noise, vdt::Span<float>(x), short_by_one, o);
    CHECK(st.code() == vdt::Errc::capacity_exceeded);
  };
  const std::size_t big = vdt::aligned_count<float>(5 * n);  // more than any step takes
  const std::size_t small = vdt::aligned_count<float>(n);    // less than DDIM's step (x0 and noise)
  vd::Ddim<float> ddim;
  REQUIRE(ddim.set_timesteps(5).is_ok());
  run(ddim, big, 1.0);
  run(ddim, small, 1.0);
  vd::DpmSolverMultistep<float, n> dpm;
  REQUIRE(dpm.set_timesteps(5).is_ok());
  run(dpm, big, 0.0);
  vd::ExponentialIntegrator<float, n> ei;
  REQUIRE(ei.set_karras(5, 0.1f, 10.0f).is_ok());
  run(ei, small, 0.0);
  static_assert(vd::denoise_workspace_size<vd::Ddim<float>>(n, 0) == vd::denoise_workspace_size<vd::Ddim<float>>(n));
}

TEST_CASE("FittedGaussianNoise: Eigen::LLT's factor, and a covariance it refuses by name") {
  constexpr std::size_t D = 3;
  const double mean[D] = {0.5, -1, 2};
  const double cov[D * D] = {4, 2, 0.4, 2, 3, 0.3, 0.4, 0.3, 1};
  vd::FittedGaussianNoise<double, D> noise(vd::Whitening::as_fitted, 5);
  REQUIRE(noise.fit(mean, cov).is_ok());
  CHECK(noise.whitening() == vd::Whitening::as_fitted);
  // L is lower triangular with L L^T = cov.
  const auto& l = noise.cholesky();
  for (std::size_t i = 0; i < D; ++i) {
    for (std::size_t j = 0; j < D; ++j) {
      double s = 0;
      for (std::size_t k = 0; k < D; ++k) s += l[i * D + k] * l[j * D + k];
      CHECK(s == doctest::Approx(cov[i * D + j]).epsilon(1e-14));
      if (j > i) CHECK(l[i * D + j] == 0);
    }
  }
  // centred_whitened inverts the draw: the same stream, whitened, is the standard normal z.
  vd::FittedGaussianNoise<double, D> white(vd::Whitening::centred_whitened, 5);
  REQUIRE(white.fit(mean, cov).is_ok());
  std::array<double, D> w{}, z{};
  REQUIRE(white.fill(w).is_ok());
  vdt::PhiloxStream(5, 0).fill_normal(z.data(), D);
  for (std::size_t i = 0; i < D; ++i) CHECK(w[i] == doctest::Approx(z[i]).epsilon(1e-13));
  // Not positive definite (semi-definite, and indefinite): refused, nothing drawn.
  const double singular[D * D] = {1, 1, 0, 1, 1, 0, 0, 0, 1};
  const double indefinite[D * D] = {1, 0, 0, 0, -1, 0, 0, 0, 1};
  const double late[D * D] = {4, 2, 0, 2, 2, 1, 0, 1, 0.25};  // pivots 4, 1, then 0.25 - 1 = -0.75
  const std::pair<const double*, std::string> cases[] = {{singular, "1, whose pivot cov[1,1] - sum_j L[1,j]^2 is 0"},
                                                         {indefinite, "1, whose pivot cov[1,1] - sum_j L[1,j]^2 is -1"},
                                                         {late, "2, whose pivot cov[2,2] - sum_j L[2,j]^2 is -0.75"}};
  for (const auto& [bad, where] : cases) {
    vd::FittedGaussianNoise<double, D> refused(vd::Whitening::as_fitted);
    const vdt::Status st = refused.fit(mean, vdt::Span<const double>(bad, D * D));
    CHECK(st.code() == vdt::Errc::invalid_argument);
    CHECK(std::string(st.message()) ==
          "covariance (3x3) is not positive definite: its Cholesky factorisation (Eigen::LLT) fails at column " + where);
    std::array<double, D> out{};
    CHECK(refused.fill(out).code() == vdt::Errc::invalid_argument);
  }
}

namespace {
// The Welford loop BootstrapNoise::fit ran before RunningMoments (mean += delta * (1 / n)).
template <std::size_t D>
void previous_bootstrap_loop(const std::vector<double>& r, std::array<double, D>& mean, std::array<double, D * D>& m2) {
  mean = {};
  m2 = {};
  for (std::size_t p = 0; p < r.size() / D; ++p) {
    const double w = 1.0 / static_cast<double>(p + 1);
    std::array<double, D> delta{};
    for (std::size_t i = 0; i < D; ++i) {
      delta[i] = r[p * D + i] - mean[i];
      mean[i] += delta[i] * w;
    }
    for (std::size_t i = 0; i < D; ++i) {
      for (std::size_t j = 0; j < D; ++j) m2[i * D + j] += delta[i] * (r[p * D + j] - mean[j]);
    }
  }
}
}  // namespace

TEST_CASE("RunningMoments: the two-pass moments, the previous loops, and no allocation") {
  constexpr std::size_t D = 5, N = 2000;
  std::vector<double> r(N * D);
  for (std::size_t p = 0; p < N; ++p) {
    for (std::size_t i = 0; i < D; ++i) r[p * D + i] = 1e3 + std::pow(std::sin(7.0 * static_cast<double>(p) + static_cast<double>(i)), 3) * static_cast<double>(i + 1);
  }
  vdt::RunningMoments<double, D> full;
  vdt::RunningMoments<double, D, vdt::Moments::variance> diag;
  {
    vdt::testing::AllocationScope scope;
    bool all_ok = true;
    for (std::size_t p = 0; p < N; ++p) {
      all_ok = full.add(vdt::Span<const double>(r.data() + p * D, D)).is_ok() && all_ok;
      all_ok = diag.add(vdt::Span<const double>(r.data() + p * D, D)).is_ok() && all_ok;
    }
    const std::size_t allocations = scope.counts().total();
    CHECK(allocations == 0);
    CHECK(all_ok);
  }
  CHECK(full.count() == N);
  // An observation of any other size is refused by name, and nothing is added.
  for (const std::size_t size : {D - 1, D + 1, std::size_t{0}}) {
    CAPTURE(size);
    const auto before = full.m2();
    const vdt::Status st = full.add(vdt::Span<const double>(r.data(), size));
    CHECK(st.code() == vdt::Errc::shape_mismatch);
    CHECK(std::string(st.message()) ==
          "RunningMoments::add: an observation of " + std::to_string(size) + " values, the dimension is 5");
    CHECK(diag.add(vdt::Span<const double>(r.data(), size)).code() == vdt::Errc::shape_mismatch);
    CHECK(full.count() == N);
    CHECK(diag.count() == N);
    CHECK(full.m2() == before);
  }
  // Two passes in long double: the mean, then the centred sums (numpy's np.cov is the same).
  for (std::size_t i = 0; i < D; ++i) {
    long double m = 0;
    for (std::size_t p = 0; p < N; ++p) m += r[p * D + i];
    m /= N;
    CHECK(full.mean()[i] == doctest::Approx(static_cast<double>(m)).epsilon(1e-15));
    CHECK(diag.mean()[i] == full.mean()[i]);
    for (std::size_t j = 0; j < D; ++j) {
      long double mj = 0, c = 0;
      for (std::size_t p = 0; p < N; ++p) mj += r[p * D + j];
      mj /= N;
      for (std::size_t p = 0; p < N; ++p) c += (r[p * D + i] - m) * (r[p * D + j] - mj);
      CHECK(full.covariance(i, j, 1) == doctest::Approx(static_cast<double>(c / (N - 1))).epsilon(1e-11));
      if (i == j) {
        CHECK(diag.variance(i, 1) == full.covariance(i, i, 1));  // the diagonal form is the same sum
        CHECK(diag.variance(i, 0) == doctest::Approx(static_cast<double>(c / N)).epsilon(1e-11));
      }
    }
  }
  // The previous BootstrapNoise loop multiplied by 1 / n where RunningMoments divides by n:
  // within a few ulp of each other.
  std::array<double, D> mean{};
  std::array<double, D * D> m2{};
  previous_bootstrap_loop<D>(r, mean, m2);
  for (std::size_t i = 0; i < D; ++i) CHECK(full.mean()[i] == doctest::Approx(mean[i]).epsilon(1e-14));
  for (std::size_t k = 0; k < D * D; ++k) CHECK(full.m2()[k] == doctest::Approx(m2[k]).epsilon(1e-12));
  full.reset();
  CHECK(full.count() == 0);
  CHECK(full.mean()[0] == 0);
}

TEST_CASE("Standardizer fits with the running moments: torch.std (ddof 1) of each component") {
  constexpr std::size_t D = 3, N = 50;
  std::vector<double> batch(N * D);
  for (std::size_t k = 0; k < batch.size(); ++k) batch[k] = std::cos(0.37 * static_cast<double>(k)) * static_cast<double>(k % D + 1);
  vd::Standardizer<double, D> z;
  REQUIRE(z.fit(batch).is_ok());
  for (std::size_t i = 0; i < D; ++i) {
    // The Welford loop Standardizer::fit ran before, one component at a time.
    double mean = 0, m2 = 0;
    for (std::size_t p = 0; p < N; ++p) {
      const double x = batch[p * D + i];
      const double delta = x - mean;
      mean += delta / static_cast<double>(p + 1);
      m2 += delta * (x - mean);
    }
    CHECK(z.mean()[i] == mean);  // the same operations in the same order: bit for bit
    CHECK(z.std_dev()[i] == std::sqrt(m2 / static_cast<double>(N - 1)));
  }
}
