"""The planner's reverse-process arithmetic in torch, batch-first and float64-capable, in the
operation order of include/vdt/diffusion/{betas,exponential_integrator,ddim}.hpp (whose own
parity with diffusers / k-diffusion tools/gen_diffusion_reference.py proves).

Every coefficient is a 0-d tensor of the sample's dtype computed from the float32 alphas_cumprod
(diffusers' torch.cumprod of 1 - torch.linspace(beta_start, beta_end, T) in float32), as the C++
schedulers compute theirs in Scalar from the float table.

  train_alphas_cumprod()          TrainSchedule's float32 alphas_cumprod (linear betas)
  ve_sigma(acp, t, dtype)         sqrt((1 - a) / a), a = acp[t] in dtype (ExponentialIntegrator::ve_sigma)
  EiSchedule / ei_schedule()      set_vp at the timesteps t_i = (t_start (steps - i)) // steps, final sigma 0
  ei_step()                       one step of k-diffusion's sample_dpmpp_2m (ExponentialIntegrator::step)
  DdimSchedule / ddim_schedule()  diffusers' DDIM (leading spacing, offset 0), truncated at sigma_start
  ddim_step_sample()              DDIMScheduler.step with prediction_type "sample", eta 0, no clipping

k-diffusion's own loop (sample_dpmpp_2m, the reference ei_step is checked against) is not here but
in tools/kdiffusion_ref.py, so that an edit to the mirror cannot change its reference too.
"""
from dataclasses import dataclass
from typing import List

import torch


def train_alphas_cumprod(num_train_timesteps=1000, beta_start=0.0001, beta_end=0.02):
    """diffusers' linear betas and alphas_cumprod, float32 (diffusion::TrainSchedule)."""
    betas = torch.linspace(beta_start, beta_end, num_train_timesteps, dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


def ve_sigma(acp, t, dtype):
    a = acp[int(t)].to(dtype)
    return torch.sqrt((1 - a) / a)


def largest_t_below(acp, sigma, dtype):
    """The largest t in [0, T) with ve_sigma(t) <= sigma (compared in dtype), or -1 if none."""
    sig = torch.sqrt((1 - acp.to(dtype)) / acp.to(dtype))
    ok = torch.nonzero(sig <= torch.tensor(sigma, dtype=dtype)).reshape(-1)
    return int(ok[-1]) if ok.numel() else -1


@dataclass
class EiSchedule:
    timesteps: List[int]   # the VP timesteps the model sees, one per step
    sigmas: torch.Tensor   # [steps + 1] VE sigmas in dtype, the last 0
    order: int = 2
    kind: str = "exponential_integrator"

    @property
    def steps(self):
        return len(self.timesteps)


def ei_schedule(acp, sigma_start, steps, dtype, order=2):
    """The planner's EI schedule (contract §1): t_start = the largest t with ve_sigma(t) <=
    sigma_start, t_i = (t_start (steps - i)) // steps for i < steps, then set_vp with final 0."""
    t_start = largest_t_below(acp, sigma_start, dtype)
    if t_start < steps:
        raise ValueError(f"sigma_start {sigma_start} gives t_start {t_start} < steps {steps}: "
                         "the timesteps would repeat")
    ts = [(t_start * (steps - i)) // steps for i in range(steps)]
    sig = torch.stack([ve_sigma(acp, t, dtype) for t in ts] + [torch.zeros((), dtype=dtype)])
    return EiSchedule(ts, sig, order)


def ei_step(x, denoised, sigmas, i, previous, order=2):
    """x at sigmas[i] -> x at sigmas[i + 1] (VE form, data prediction). previous is the last
    step's denoised or None; returns the new x. Second order iff order 2, a previous prediction,
    i > 0 and sigmas[i + 1] != 0 (ExponentialIntegrator::step)."""
    sigma, sigma_next = sigmas[i], sigmas[i + 1]
    t, t_next = -torch.log(sigma), -torch.log(sigma_next)  # sigma_next = 0: +inf
    h = t_next - t
    ratio = torch.exp(-t_next) / torch.exp(-t)
    em = torch.expm1(-h)
    if order == 2 and previous is not None and i > 0 and float(sigma_next) != 0:
        h_last = t - -torch.log(sigmas[i - 1])
        r = h_last / h
        w_new, w_old = 1 + 1 / (2 * r), 1 / (2 * r)
        d = w_new * denoised - w_old * previous
        return ratio * x - em * d
    return ratio * x - em * denoised


def ei_input_scale(sigma):
    """1 / sqrt(1 + sigma^2): the VP input x_VE * alpha of the VE state (docs/diffusion.md)."""
    return 1 / torch.sqrt(1 + sigma * sigma)


@dataclass
class DdimSchedule:
    timesteps: List[int]    # the evaluated timesteps (from first_step on)
    sigmas: torch.Tensor    # [S + 1] VE sigmas of the evaluated timesteps, the last 0 (alpha 1)
    first_step: int
    all_timesteps: List[int]
    acp: torch.Tensor       # the float32 table
    num_train_timesteps: int
    num_inference_steps: int
    kind: str = "ddim"

    @property
    def steps(self):
        return len(self.timesteps)

    def alpha(self, t, dtype):
        return self.acp[t].to(dtype) if t >= 0 else torch.ones((), dtype=dtype)  # set_alpha_to_one

    def prev(self, t):
        return t - self.num_train_timesteps // self.num_inference_steps


def ddim_schedule(acp, sigma_start, steps, dtype):
    """DDIM set_timesteps(steps) with leading spacing (i * (T // steps), descending), truncated at
    the first i with ve_sigma(timesteps[i]) <= sigma_start (compared in dtype)."""
    T = acp.shape[0]
    ts = [i * (T // steps) for i in range(steps)][::-1]
    limit = torch.tensor(sigma_start, dtype=dtype)
    first = next((i for i, t in enumerate(ts) if bool(ve_sigma(acp, t, dtype) <= limit)), None)
    if first is None:
        raise ValueError(f"no DDIM timestep of {steps} steps has a sigma <= {sigma_start}")
    ev = ts[first:]
    sig = torch.stack([ve_sigma(acp, t, dtype) for t in ev] + [torch.zeros((), dtype=dtype)])
    return DdimSchedule(ev, sig, first, ts, acp, T, steps)


def ddim_step_sample(x, x0, a_t, a_prev):
    """DDIMScheduler.step for prediction_type "sample", eta 0, clip_sample False, in Ddim::step's
    order: eps = (x - sqrt(a_t) x0) / sqrt(1 - a_t); prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps."""
    b_t = 1 - a_t
    sqrt_a, sqrt_b = torch.sqrt(a_t), torch.sqrt(b_t)
    std_dev = 0 * torch.sqrt(((1 - a_prev) / b_t) * (1 - a_t / a_prev))  # eta = 0
    dir_coef = torch.sqrt(1 - a_prev - std_dev * std_dev)
    sqrt_a_prev = torch.sqrt(a_prev)
    return sqrt_a_prev * x0 + dir_coef * ((x - sqrt_a * x0) / sqrt_b)
