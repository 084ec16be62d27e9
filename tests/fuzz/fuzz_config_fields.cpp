// libFuzzer target: diffusers config text into DDIM and DPM-Solver configs, then whatever
// configures is run: set_timesteps with a step count from the input, and a few steps on a path.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "vdt/diffusion.hpp"

namespace vd = vdt::diffusion;

namespace {
template <class Sched>
void exercise(Sched& s, int steps) {
  if (!s.set_timesteps(steps).is_ok()) return;
  float x[12] = {0.5f, -0.25f, 1.0f, 0.0f, 2.0f, -1.0f, 0.125f, 0.75f, -0.5f, 0.25f, 1.5f, -2.0f};
  float work[vd::denoise_workspace_size<Sched>(12)];
  vd::GaussianNoise<float> noise(1);
  const auto model = [](vdt::Span<const float> xs, const vd::Step<float>& step, vdt::Span<float> out) {
    const float t = step.model_time;
    for (std::size_t i = 0; i < xs.size(); ++i) out[i] = xs[i] * t / (t + 1);
    return vdt::Status{};
  };
  vd::DenoiseOptions o;
  o.eta = 0.5;
  (void)vd::denoise(s, model, noise, vdt::Span<float>(x), vdt::Workspace<float>(work), o);
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const int steps = size > 0 ? 1 + data[size - 1] % 64 : 10;
  static vd::Ddim<float, 12, 64> ddim;
  static vd::DpmSolverMultistep<float, 12, 64> dpm;
  vd::DdimConfig c;
  if (vd::set_fields(c, text).is_ok() && ddim.configure(c).is_ok()) exercise(ddim, steps);
  vd::DpmSolverMultistepConfig d;
  if (vd::set_fields(d, text).is_ok() && dpm.configure(d).is_ok()) exercise(dpm, steps);
  return 0;
}
