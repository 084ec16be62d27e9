#!/usr/bin/python3
"""Python torch peers of bench/diffusion_step.cpp: the same scheduler steps on the same shapes.

usage: bench_diffusion_peer.py OUT.json

The steps are those of tools/gen_diffusion_reference.py (the torch re-implementation of
diffusers' DDIMScheduler and DPMSolverMultistepScheduler and k-diffusion's sample_dpmpp_2m that
the parity tests compare against), in float32 on one thread. Each is timed with timeit and the
median over repeats of the per-call time is written as {name: seconds}.
"""
import json
import os
import statistics
import sys
import timeit

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gen_diffusion_reference as ref  # noqa: E402


def per_call(fn, number, repeat=7):
    fn()
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number


def steps(shape, label):
    n = 1
    for d in shape:
        n *= d
    x = (torch.arange(n, dtype=torch.float32) % 17 / 17 - 0.5).reshape(shape)
    out = (torch.arange(n, dtype=torch.float32) % 5 / 5 - 0.4).reshape(shape)
    results = {}
    ddim = ref.Ddim(dict(ref.DDIM_DEFAULTS), torch.float32)
    ddim.set_timesteps(50)
    t = int(ddim.timesteps[25])
    results[f"ddim step, {label}"] = per_call(lambda: ddim.step(out, t, x), 2000)
    results[f"ddim step eta=1, {label}"] = per_call(lambda: ddim.step(out, t, x, 1.0, False, out), 2000)

    dpm = ref.Dpm(dict(ref.DPM_DEFAULTS), torch.float32)
    dpm.set_timesteps(50)
    for i in range(26):
        dpm.step_index = i
        dpm.step(out, int(dpm.timesteps[i]), x)

    def dpm_step():
        dpm.step_index = 25
        dpm.lower_order_nums = 2
        return dpm.step(out, int(dpm.timesteps[25]), x)
    results[f"dpmsolver++ 2M step, {label}"] = per_call(dpm_step, 1000)

    sigmas = ref.karras_sigmas(50, 0.002, 80.0, 7.0, torch.float32)
    old = out.clone()

    def ei_step(i=25):  # one iteration of sample_dpmpp_2m's loop body
        t_, t_next = -sigmas[i].log(), -sigmas[i + 1].log()
        hh = t_next - t_
        r = (t_ - -sigmas[i - 1].log()) / hh
        d = (1 + 1 / (2 * r)) * out - (1 / (2 * r)) * old
        return ((-t_next).exp() / (-t_).exp()) * x - (-hh).expm1() * d
    results[f"exponential integrator 2M step, {label}"] = per_call(ei_step, 2000)
    return results


def main(out_path):
    torch.set_num_threads(1)
    results = {}
    results.update(steps((6, 2), "6x2"))
    results.update(steps((4, 3, 8, 8), "4x3x8x8"))
    ddim = ref.Ddim(dict(ref.DDIM_DEFAULTS), torch.float32)
    results["ddim set_timesteps(50)"] = per_call(lambda: ddim.set_timesteps(50), 2000)
    json.dump(results, open(out_path, "w"), indent=1)
    for k, v in results.items():
        print(f"{k}: {v * 1e6:.2f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
