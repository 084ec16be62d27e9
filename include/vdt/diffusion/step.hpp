// vdt/diffusion/step.hpp - what a denoiser is told about the step it is called for, and the
// template-parameter order every scheduler shares.
//
// Every scheduler is spelled Scheduler<Scalar, MaxSampleSize, MaxSteps, ...>: the scalar type,
// the sample capacity (elements of the whole sample, all B items), the step capacity, then what
// is particular to it (MaxTrainTimesteps for the VP schedulers). Ddim keeps no per-sample state,
// so its sample capacity defaults to kAnySampleSize (no bound).
//
// A denoiser is any callable
//   vdt::Status model(vdt::Span<const S> x, const vdt::diffusion::Step<S>& step, vdt::Span<S> out,
//                     vdt::Workspace<S>& workspace)
// or the same without the workspace (a model that needs no scratch); the workspace is denoise()'s,
// sized by denoise_workspace_size<Scheduler>(n, model_workspace) (reverse.hpp).
// x holds step.batch_size items one after another; out receives what the scheduler expects (the
// prediction_type of a VP scheduler, the denoised x0 for the exponential integrator).
#pragma once

#include <cstddef>
#include <cstdint>

namespace vdt::diffusion {

// No bound on the sample size (Ddim's default sample capacity).
inline constexpr std::size_t kAnySampleSize = SIZE_MAX;

// One reverse step as the denoiser sees it.
//   index       the step's position in the scheduler's schedule (0 is the noisiest)
//   model_time  what a model conditioned on time takes: the training timestep for Ddim,
//               DpmSolverMultistep and ExponentialIntegrator::set_vp, else the VE sigma
//   sigma       the VE noise level of the state at this step, sigma = sqrt((1 - acp) / acp) for
//               the VP schedulers (k-diffusion's and diffusers' `sigmas`; the VP state is
//               x_VE / sqrt(1 + sigma^2)); the exponential integrator's own sigmas[index]
//   batch_size  the number of items in x (each of x.size() / batch_size elements)
template <class S>
struct Step {
  int index = 0;
  S model_time = 0;
  S sigma = 0;
  std::size_t batch_size = 1;
};

}  // namespace vdt::diffusion
