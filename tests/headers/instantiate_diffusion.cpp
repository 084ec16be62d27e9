// diffusion's schedulers, noise sources and the standardiser instantiated explicitly for
// typical arguments, and the reverse loop run through each scheduler, in a TU that the header
// check links (cmake/VdtHeaderCheck.cmake).
#include <vdt/diffusion.hpp>

namespace vd = vdt::diffusion;

template class vd::Ddim<float>;
template class vd::Ddim<double, 24, 50, 1000>;
template class vd::DpmSolverMultistep<float, 12>;
template class vd::ExponentialIntegrator<float, 12>;
template class vd::ExponentialIntegrator<double, 24, 64>;
template class vd::GaussianNoise<float>;
template class vd::FixedNoise<double>;
template class vd::FittedGaussianNoise<float, 12>;
template class vd::BootstrapNoise<double, 12>;
template class vd::Standardizer<float, 12>;

namespace {
template <class Scheduler, class Noise>
vdt::Status run(Scheduler& scheduler, Noise& noise, vdt::Span<typename Scheduler::scalar_type> path,
                vdt::Span<typename Scheduler::scalar_type> work) noexcept {
  using S = typename Scheduler::scalar_type;
  auto model = [](vdt::Span<const S> x, const vd::Step<S>& step, vdt::Span<S> out) noexcept {
    for (std::size_t i = 0; i < x.size(); ++i) out[i] = x[i] * static_cast<S>(step.sigma);
    return vdt::Status{};
  };
  VDT_TRY(noise.fill(path));
  return vd::denoise(scheduler, model, noise, path, vdt::Workspace<S>(work));
}
}  // namespace

vdt::Status vdt_instantiate_diffusion(vdt::Span<float> path, vdt::Span<float> work, vdt::Span<double> path_d,
                                      vdt::Span<double> work_d) noexcept {
  vd::Ddim<float> ddim;
  vd::DdimConfig cfg;
  VDT_TRY(vd::set_fields(cfg, "prediction_type=v_prediction,timestep_spacing=trailing"));
  VDT_TRY(ddim.configure(cfg));
  VDT_TRY(ddim.set_timesteps(10));
  vd::GaussianNoise<float> gaussian(7);
  VDT_TRY(run(ddim, gaussian, path, work));

  vd::DpmSolverMultistep<float, 12> dpm;
  VDT_TRY(dpm.set_timesteps(10));
  vd::FittedGaussianNoise<float, 12> fitted(vd::Whitening::centred_scaled, 7);
  VDT_TRY(run(dpm, fitted, path, work));

  vd::ExponentialIntegrator<double, 24, 64> ei;
  vd::BootstrapNoise<double, 12> bootstrap(vd::Whitening::as_fitted, 3);
  VDT_TRY(run(ei, bootstrap, path_d, work_d));
  static_assert(vd::denoise_workspace_size<vd::Ddim<float>>(12) > 0);
  return vdt::Status{};
}
