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
//   sigma       the VE noise level the update assumes x is at: the exponential integrator's own
//               sigmas[index]; DpmSolverMultistep's sigmas()[index] (diffusers' `sigmas`, float32);
//               for Ddim sqrt((1 - acp) / acp) of model_time (the VP state is x_VE / sqrt(1 + sigma^2)).
//               For Ddim that is the sigma of the timestep the model is called at, not always of
//               the state: with diffusers' prev = t - T // n (ddim.hpp) a step of linspace or
//               trailing spacing lands between scheduled timesteps, and the next step still
//               reports its scheduled timestep's sigma. The stray trailing timestep -1 reads
//               alphas_cumprod[-1] = entry T - 1, as diffusers' Python indexing does, and a
//               zero-SNR acp = 0 is read as 2^-24 (DpmSolverMultistep's floor), so sigma is finite.
//   batch_size  the number of items in x (each of x.size() / batch_size elements)
template <class S>
struct Step {
  int index = 0;
  S model_time = 0;
  S sigma = 0;
  std::size_t batch_size = 1;
};

}  // namespace vdt::diffusion
