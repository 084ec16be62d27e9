// vdt/diffusion.hpp - the diffusion module: beta schedules, DDIM, DPM-Solver++ (multistep), the
// paper's exponential integrator in VE form, noise sources and the generic reverse process.
#pragma once

#include "vdt/diffusion/betas.hpp"
#include "vdt/diffusion/config_fields.hpp"
#include "vdt/diffusion/ddim.hpp"
#include "vdt/diffusion/dpm_solver.hpp"
#include "vdt/diffusion/exponential_integrator.hpp"
#include "vdt/diffusion/noise.hpp"
#include "vdt/diffusion/options.hpp"
#include "vdt/diffusion/reverse.hpp"
#include "vdt/diffusion/step.hpp"
#include "vdt/diffusion/thresholding.hpp"
#include "vdt/diffusion/timesteps.hpp"
