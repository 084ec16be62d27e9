"""k-diffusion's sigma schedules and DPM-Solver++(2M) loop (crowsonkb/k-diffusion, sampling.py:
get_sigmas_karras, get_sigmas_exponential, sample_dpmpp_2m), transcribed in its operation order.

This is a reference, kept apart from the planner's torch mirror (tools/vdt_torch): it feeds the
C++ diffusion parity data (tools/gen_diffusion_reference.py) and is what the mirror's ei_step is
checked against (tools/vdt_torch/test_mirror.py), so an edit to the mirror cannot move it.
k-diffusion is not installable here (no PyPI), hence the transcription.
"""
import math

import torch


def karras_sigmas(n, sigma_min, sigma_max, rho, dtype):
    ramp = torch.linspace(0, 1, n, dtype=dtype)
    lo, hi = sigma_min ** (1 / rho), sigma_max ** (1 / rho)
    return torch.cat([(hi + ramp * (lo - hi)) ** rho, torch.zeros(1, dtype=dtype)])


def log_uniform_sigmas(n, sigma_min, sigma_max, dtype):
    s = torch.linspace(math.log(sigma_max), math.log(sigma_min), n, dtype=dtype).exp()
    return torch.cat([s, torch.zeros(1, dtype=dtype)])


def sample_dpmpp_2m(model, x, sigmas, order):
    old = None
    for i in range(len(sigmas) - 1):
        denoised = model(x, sigmas[i])
        t, t_next = -sigmas[i].log(), -sigmas[i + 1].log()
        hh = t_next - t
        if old is None or sigmas[i + 1] == 0 or order == 1:
            x = ((-t_next).exp() / (-t).exp()) * x - (-hh).expm1() * denoised
        else:
            h_last = t - -sigmas[i - 1].log()
            r = h_last / hh
            d = (1 + 1 / (2 * r)) * denoised - (1 / (2 * r)) * old
            x = ((-t_next).exp() / (-t).exp()) * x - (-hh).expm1() * d
        old = denoised
    return x
