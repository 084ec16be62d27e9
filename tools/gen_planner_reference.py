#!/usr/bin/python3
"""Parity data for vdt/planner (Policy<Config>): the torch mirror tools/vdt_torch/planner.py with
random weights, its inputs and its plans.

usage: gen_planner_reference.py OUT

Writes OUT/planner/<case>.<f32|f64>.safetensors, computed by torch 1.13 on one thread in that dtype
(the f64 file is the float64 mirror, the f32 file the float32 mirror; both hold the same weights and
inputs, drawn in float64 and rounded to float32 for f32). Run time about 2 s.

Cases (19, all on the tiny config below; the suffix says which switch is on, 1 = on):
  tse{0,1}_caf{0,1}_cap{0,1}_bfc{0,1}  16 switch combinations, EI scheduler (order 2), deltas,
                                       structured context
  ddim_all   all on, SchedulerKind::ddim, steps 20 (so that 3 of the 20 DDIM steps are evaluated
             from sigma_start 0.5, and 4 from the renoised sigma)
  abs_all    all on, PathRepr::absolute
  ext_all    all on, ContextSource::external, context_in_dim 8, 3 embeddings (x.context_embeddings)
Tiny config: waypoints 6, hidden 16, heads 2, depth 2, mlp_hidden 32, frequency_embedding_size 16,
bev_channels 4, bev grid 6 x 6, BFC tokens 3 x 3 (BFC off: 6 x 6 = 36 tokens, one per cell),
max_detections 4, context_tokens (CAP's P) 2, steps 4 (ddim_all: 20), max_batch >= K = 3.
PolicyOptions: sigma_start 0.5, renoise_sigma 0.5 (so the renoised sigma is sqrt(0.5)), order 2,
diffusers' default betas (linear 1e-4 .. 0.02, T = 1000, float32 alphas_cumprod).

Weights ("m." + the Policy's state_dict names, contract §1; the names differ by switch: no
denoiser.t_embedder.* with TSE off, cond_proj.* only with CAF off, cross_attn.* only with CAF on,
context.proj.* for external): every parameter ~ N(0, 0.15^2) (vdt_torch.randomise, so adaLN is
NOT zero and every block changes its input), bev_pos_embed and denoiser.pos_embed included;
path_mean = (1.25, 0.125), path_std = (2.0, 0.5).

Inputs:
  x.bev_grid [C, X, Y] = [4, 6, 6]    N(0, 1)
  x.bev_tokens [T_b, d]               bev(x.bev_grid), WITHOUT bev_pos_embed: the other input form
                                      (Inputs::bev_tokens), which must give the same plans
  x.proposal [6, 2]                   absolute metres (x forward, y left), = the answer's "path"
  x.context_embeddings [3, 8]         ext_all only, N(0, 1)
  x.noise [K, 6, 2] = [3, 6, 2]       N(0, 1): eps_k of plan_batch item k (row k = the k-th fill() of
                                      2n = 12 values, in row-major (waypoint, coordinate) order); the
                                      single plan with noise uses x.noise[0]
Metadata: "vlm_answer" = the answer text in docs/vlm_format.md's canonical JSON (render's order and
separators; every number a multiple of 1/8 with at most 3 decimals, so it is exact in float and
double); its 3 detections and advice feed the structured context encoder, its path equals
x.proposal. "config" = the JSON of the PlannerConfig fields (vdt::planner::DefaultConfig's names)
plus "case", "batch" (K), "context_count", "sigma_start", "renoise_sigma", "order".

Outputs (absolute metres unless said):
  y.plan [6, 2]                 plan(): deterministic, from z_prop at sigma_start
  y.trajectory [S + 1, 6, 2]    plan()'s trajectory: row 0 the start state as a path (EI: the VE
                                state z_prop; DDIM: x_VP / sqrt(acp[first]) ), row s + 1 the x0
                                prediction of evaluated step s; each unnormalised and from_repr'ed
  y.plan_noise [6, 2]           plan(noise) = plan_batch with k = 1 and eps = x.noise[0]
  y.batch [3, 6, 2]             plan_batch(K = 3) with x.noise (item k from x.noise[k])
  y.timesteps [S] int64         the single schedule's evaluated timesteps (the model times)
  y.sigmas [S + 1]              their VE sigmas sqrt((1 - a) / a) in the file's dtype from the
                                float32 alphas_cumprod, then 0 (EI: set_vp's final sigma; DDIM:
                                the final alpha 1 of set_alpha_to_one)
  y.batch_timesteps [S'] int64, y.batch_sigmas [S' + 1]   the renoised schedule
  y.cond [T_b + |S'|, d]        CAF on: the condition tokens [bev tokens + bev_pos_embed; S']
  y.c_cond [1, d]               CAF off: cond_proj([mean_rows(B), mean_rows(S')])
  y.context [n_ctx, d]          the context encoder's tokens S before CAP (structured: advice,
                                then the detections in answer order)
The EI schedules: t_start = the largest t with ve_sigma(t) <= sigma, t_i = t_start (S - i) // S:
single [144, 108, 72, 36], renoised [196, 147, 98, 49]. DDIM (20 steps, leading): single
[100, 50, 0] (first_step 17), renoised [150, 100, 50, 0] (first_step 16).
"""
import copy
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402
from vdt_torch import planner  # noqa: E402

torch.set_num_threads(1)

K = 3
STD = 0.15
PATH_MEAN, PATH_STD = (1.25, 0.125), (2.0, 0.5)
OPTIONS = planner.PolicyOptions(sigma_start=0.5, renoise_sigma=0.5, order=2)
TINY = dict(waypoints=6, hidden=16, heads=2, depth=2, mlp_hidden=32, frequency_embedding_size=16, bev_channels=4,
            bev_nx=6, bev_ny=6, bev_token_h=3, bev_token_w=3, max_detections=4, context_tokens=2, steps=4,
            max_batch=16)
EXT_COUNT, EXT_DIM = 3, 8

ANSWER = {
    "detections": [
        {"class": "car", "x": 12.5, "y": -3.25, "distance": 12.875, "heading": 0.125, "size": [4.5, 1.875]},
        {"class": "pedestrian", "x": 6.25, "y": 2.5, "heading": -1.5, "size": [0.75, 0.625, 1.75]},
        {"class": "truck", "x": 20.0, "y": 4.75},
    ],
    "advice": {"speed": "decelerate", "direction": "left"},
    "path": [[2.25, 0.125], [4.5, 0.375], [6.75, 0.75], [9.0, 1.25], [11.125, 1.875], [13.25, 2.625]],
}


def cases():
    i = 0
    for tse in (0, 1):
        for caf in (0, 1):
            for cap in (0, 1):
                for bfc in (0, 1):
                    yield f"tse{tse}_caf{caf}_cap{cap}_bfc{bfc}", dict(tse=bool(tse), caf=bool(caf), cap=bool(cap),
                                                                         bfc=bool(bfc)), i
                    i += 1
    yield "ddim_all", dict(scheduler="ddim", steps=20), i
    yield "abs_all", dict(path="absolute"), i + 1
    yield "ext_all", dict(context="external", context_in_dim=EXT_DIM), i + 2


def inputs():
    g = torch.Generator().manual_seed(16016)
    return dict(bev_grid=torch.randn(TINY["bev_channels"], TINY["bev_nx"], TINY["bev_ny"], generator=g,
                                     dtype=torch.float64),
                noise=torch.randn(K, TINY["waypoints"], 2, generator=g, dtype=torch.float64),
                context_embeddings=torch.randn(EXT_COUNT, EXT_DIM, generator=g, dtype=torch.float64),
                proposal=torch.tensor(ANSWER["path"], dtype=torch.float64))


def answer_text():
    """The canonical JSON of docs/vlm_format.md ("class", "x", "y", "distance", "heading", "size";
    "speed", "direction"; separators ", " and ": ")."""
    return json.dumps(ANSWER)


def run_case(name, switches, index, ins, text):
    files = {}
    master = None
    for tag, dtype in (("f64", torch.float64), ("f32", torch.float32)):
        cfg = planner.PlannerConfig(**dict(TINY, **switches), scalar=str(dtype).split(".")[1])
        if master is None:  # the weights: drawn once in float64
            master = planner.random_policy(dataclass_replace(cfg, "float64"), seed=1600 + index, std=STD,
                                           path_mean=PATH_MEAN, path_std=PATH_STD)
        policy = copy.deepcopy(master).to(dtype)
        policy.config = cfg
        structured = cfg.context == "structured"
        ctx = ANSWER if structured else ins["context_embeddings"].to(dtype)
        grid, prop, noise = ins["bev_grid"].to(dtype), ins["proposal"].to(dtype), ins["noise"].to(dtype)
        single = policy.plan(prop, bev_grid=grid, context=ctx, options=OPTIONS, trajectory=True)
        one = policy.plan(prop, bev_grid=grid, context=ctx, noise=noise[:1], options=OPTIONS)
        batch = policy.plan(prop, bev_grid=grid, context=ctx, noise=noise, options=OPTIONS)
        # The other input form gives the same plan.
        again = policy.plan(prop, bev_tokens=single["bev_tokens"], context=ctx, options=OPTIONS)
        assert torch.equal(again["waypoints"], single["waypoints"]), name
        if dtype == torch.float64:
            inputs_matter(name, policy, cfg, grid, ctx, prop, single)
        with torch.no_grad():
            context_tokens = policy.encode_context(ctx)
        np_dtype = np.float64 if dtype == torch.float64 else np.float32
        t = {"m." + k: v.detach().numpy().astype(np_dtype) for k, v in policy.state_dict().items()}
        t.update({
            "x.bev_grid": grid.numpy(), "x.bev_tokens": single["bev_tokens"].numpy(), "x.proposal": prop.numpy(),
            "x.noise": noise.numpy(),
            "y.plan": single["waypoints"].numpy(), "y.trajectory": single["trajectory"].numpy(),
            "y.plan_noise": one["waypoints"][0].numpy(), "y.batch": batch["waypoints"].numpy(),
            "y.timesteps": np.array(single["schedule"].timesteps, dtype=np.int64),
            "y.sigmas": single["schedule"].sigmas.numpy(),
            "y.batch_timesteps": np.array(batch["schedule"].timesteps, dtype=np.int64),
            "y.batch_sigmas": batch["schedule"].sigmas.numpy(),
            "y.context": context_tokens.numpy(),
        })
        if not structured:
            t["x.context_embeddings"] = ctx.numpy()
        if cfg.caf:
            t["y.cond"] = single["cond"].numpy()
        else:
            t["y.c_cond"] = single["c_cond"].numpy()
        for k, v in t.items():
            if v.dtype.kind == "f":
                assert v.dtype == np_dtype and np.all(np.isfinite(v)), (name, k)
        meta_cfg = json.loads(cfg.to_json())
        meta_cfg.update(case=name, batch=K, context_count=(EXT_COUNT if not structured else
                                                           1 + len(ANSWER["detections"])),
                        sigma_start=OPTIONS.sigma_start, renoise_sigma=OPTIONS.renoise_sigma, order=OPTIONS.order)
        files[tag] = (t, {"vlm_answer": text, "config": json.dumps(meta_cfg, sort_keys=True)})
    return files


# A plan "moves" when some waypoint changes by more than this (metres). The two float64 plans
# differ only by the changed input, so an ignored input leaves them within rounding (~1e-15 m);
# the smallest real movement over all cases is 1.65e-3 m (the advice; MOVED_MIN prints each kind),
# 16x above this threshold.
MOVED = 1e-4
MOVED_MIN = {}


def inputs_matter(name, policy, cfg, grid, ctx, prop, single):
    """Each input the case's switches route into the model changes its plan (float64, the same
    weights, one input changed at a time): the grid through BFC or one token per cell, the BEV
    tokens themselves, the context (the advice, or the external embeddings) and, with TSE on, the
    timestep embedding (t_embedder's output zeroed). An input that both sides ignored would pass
    parity; here it fails the generator."""
    base = single["waypoints"]

    def moved(kind, out):
        d = float((out["waypoints"] - base).abs().max())
        MOVED_MIN[kind] = min(MOVED_MIN.get(kind, float("inf")), d)
        assert d > MOVED, f"{name}: the plan ignores {kind} (moved {d:.3g} m)"

    moved("the BEV grid", policy.plan(prop, bev_grid=grid * 2, context=ctx, options=OPTIONS))
    moved("the BEV tokens", policy.plan(prop, bev_tokens=single["bev_tokens"] * 2, context=ctx, options=OPTIONS))
    if cfg.context == "structured":
        other = dict(ctx, advice={"speed": "accelerate", "direction": "right"})
        assert other["advice"] != ctx["advice"]
        moved("the advice", policy.plan(prop, bev_grid=grid, context=other, options=OPTIONS))
    else:
        moved("the context embeddings", policy.plan(prop, bev_grid=grid, context=ctx * 2, options=OPTIONS))
    if cfg.tse:
        hook = policy.denoiser.t_embedder.register_forward_hook(lambda module, args, out: torch.zeros_like(out))
        try:
            moved("the timestep embedding", policy.plan(prop, bev_grid=grid, context=ctx, options=OPTIONS))
        finally:
            hook.remove()
        again = policy.plan(prop, bev_grid=grid, context=ctx, options=OPTIONS)
        assert torch.equal(again["waypoints"], base), name  # the hook is gone


def dataclass_replace(cfg, scalar):
    d = json.loads(cfg.to_json())
    d["scalar"] = scalar
    return planner.PlannerConfig(**d)


def self_check(results):
    """The parity data is not vacuous: the trajectory moves, the batch items differ from each other,
    and the cases' plans differ (each case draws its own weights, so that last check says little
    about the switches; inputs_matter, run for every case, is the check that each input is used)."""
    def plan(name):
        return results[name]["f64"][0]["y.plan"]
    base = plan("tse1_caf1_cap1_bfc1")
    for other in ("tse0_caf1_cap1_bfc1", "tse1_caf0_cap1_bfc1", "tse1_caf1_cap0_bfc1", "tse1_caf1_cap1_bfc0",
                  "ddim_all", "abs_all", "ext_all"):
        assert np.abs(plan(other) - base).max() > 1e-2, other
    for name, files in results.items():
        t = files["f64"][0]
        traj = t["y.trajectory"]
        assert np.abs(np.diff(traj, axis=0)).max() > 1e-3, name
        assert np.abs(t["y.batch"][1] - t["y.batch"][0]).max() > 1e-3, name
        np.testing.assert_allclose(t["y.plan_noise"], t["y.batch"][0], rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(traj[-1], t["y.plan"], err_msg=name)  # the last step returns x0
        f32 = files["f32"][0]
        np.testing.assert_allclose(f32["y.plan"], t["y.plan"], rtol=0, atol=1e-4, err_msg=name)
        np.testing.assert_allclose(f32["y.batch"], t["y.batch"], rtol=0, atol=1e-4, err_msg=name)


def main(argv):
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    start = time.perf_counter()
    out = os.path.join(argv[1], "planner")
    os.makedirs(out, exist_ok=True)
    ins, text = inputs(), answer_text()
    results = {name: run_case(name, sw, i, ins, text) for name, sw, i in cases()}
    self_check(results)
    print("smallest plan movement per changed input (float64, every case): " +
          ", ".join(f"{k} {v:.3g} m" for k, v in sorted(MOVED_MIN.items())))
    for name, files in results.items():
        for tag, (tensors, meta) in files.items():
            vdt_io.save_file(os.path.join(out, f"{name}.{tag}.safetensors"), tensors, meta)
    print(f"{2 * len(results)} planner reference files in {out} ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
