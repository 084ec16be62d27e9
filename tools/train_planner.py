#!/usr/bin/python3
"""Trains the VDT-Auto planner on the sim shards with the paper's recipe (VDT-Auto §II-C, §II-D,
§III-B; docs/training.md), in the PyTorch mirror tools/vdt_torch/planner.py, and exports it in the
layout the C++ programs bind (models/sim_planner.hpp):

  tensors  policy.<state_dict name> F32 (vdt::planner::Policy's binding names), options.sigma_start F64 [1]
  metadata vdt.planner.config (PlannerConfig JSON), vdt.training (the recipe's settings and summary)

The recipe, per batch of scenes (answer_ok, full ground truth):
  z_gt = (deltas(gt) - path_mean) / path_std                          the policy's state
  t ~ U{1 .. t_start}, sigma = ve_sigma(t)  (t_start: the largest t with ve_sigma(t) <= sigma_start)
  eps = L_z g / s,  g ~ N(0, I_12)   sigma_VLM in the state, centred and scaled to unit average
                                     variance (Whitening::centred_scaled; `gaussian_noise`: eps = g)
  x = z_gt + sigma eps (the VE forward process); x_in = x / sqrt(1 + sigma^2) (standardised, VP input)
  x0 = denoiser(x_in, t | BEV tokens, context tokens)                 the model predicts the clean path
  loss = Eq. 2 on absolute waypoints: MSE(deltas) + MSE(cumsum = positions)   (vdt_torch.losses)
sigma_VLM (mean, covariance of the stacked residual proposal - gt) is vdt_ks_report's fit of the
training residuals (the `residuals` subcommand writes its inputs); sigma_start = sqrt(trace(cov_z) / 12),
planner::sigma_start_from, is the level the C++ plan starts the proposal at.

The conditioning is the C++ policy's, batched over scenes: BFC's 5 x 5 average pool is applied once
to the whole data set (it has no weights), the context encoder runs on the parsed answer tensors,
CAP is adaptive_avg_pool1d over each scene's own 1 + detections tokens (as a pooling matrix), and
without CAP the padding tokens are masked out of the cross-attention (and of CAF-off's mean).

usage:
  train_planner.py --data DIR --sigma-vlm FILE --out FILE.safetensors [--variant V] [--steps N]
      [--batch B] [--lr LR] [--seed S] [--threads T] [--val DIR] [--val-every N] [--log FILE.csv]
      [--checkpoint FILE] [--checkpoint-every N] [--resume] [--cache FILE.npz] [--quiet]
  train_planner.py residuals --data DIR --out-dir DIR     vlm.npy and gt.npy (paths, 6, 2) for vdt_ks_report
Variants: default, no_tse, no_caf, no_cap, no_bfc, gaussian_noise (N(0, I) forward noise), ad_mlp
(the ego-status MLP baseline, AD-MLP style: ego status + past poses -> the 6 deltas, Eq. 2 loss).
"""
import argparse
import hashlib
import json
import math
import os
import sys
import time

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sim_shards  # noqa: E402
import vdt_io  # noqa: E402
from vdt_torch import export, losses, modules, planner, schedulers, vlm  # noqa: E402

N_WAYPOINTS = 6
DT = 0.5
VARIANTS = ("default", "no_tse", "no_caf", "no_cap", "no_bfc", "gaussian_noise", "ad_mlp")
# models/sim_planner.hpp SimPlannerConfig (the C++ side compiles exactly these).
SIM_PLANNER = dict(hidden=64, heads=4, depth=4, mlp_hidden=256, frequency_embedding_size=256, bev_channels=8,
                   bev_nx=50, bev_ny=50, bev_token_h=10, bev_token_w=10, max_bev_tokens_without_bfc=2500,
                   context_tokens=8, steps=10)
SWITCH_OFF = {"no_tse": "tse", "no_caf": "caf", "no_cap": "cap", "no_bfc": "bfc"}
AD_MLP_HIDDEN = 256
CACHE_VERSION = 1


def config_of(variant):
    fields = dict(SIM_PLANNER)
    if variant in SWITCH_OFF:
        fields[SWITCH_OFF[variant]] = False
    return planner.PlannerConfig(**fields)


# ---- data ----------------------------------------------------------------------------------------

def _dataset_key(directory):
    with open(os.path.join(directory, "dataset.json"), "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def load_arrays(directory, full_bev=False, cache=None, log=None):
    """The tensors training needs, over every shard of a dataset directory: the BEV pooled to the
    10 x 10 BFC grid (float32; `full_bev`: also the whole float16 grid), ground truth, proposal,
    parsed answer and ego state. `cache` (.npz) keeps them between runs, keyed by dataset.json."""
    key = _dataset_key(directory)
    full_bev = full_bev or bool(cache)  # a cache serves every variant
    if cache and os.path.exists(cache):
        with np.load(cache) as z:
            if str(z["key"]) == key and int(z["version"]) == CACHE_VERSION and (not full_bev or "bev" in z.files):
                return {k: z[k] for k in z.files if k not in ("key", "version")}
    keep = ("seed", "scenario", "gt_path", "gt_valid", "past_path", "past_valid", "ego_status", "proposal",
            "answer_ok", "det_count", "det_class", "det_xy", "det_distance", "det_heading", "det_size",
            "advice_speed", "advice_direction")
    with open(os.path.join(directory, "dataset.json")) as f:
        info = json.load(f)
    parts = {k: [] for k in keep + ("bev_pooled",) + (("bev",) if full_bev else ())}
    for k, entry in enumerate(info["shards"]):
        tensors, _ = sim_shards.load_shard(os.path.join(directory, entry["file"]))
        if "bev" not in tensors or "proposal" not in tensors:
            raise ValueError(f"{directory}/{entry['file']}: training needs the bev and answer tensors")
        for name in keep:
            parts[name].append(tensors[name])
        grid = torch.from_numpy(tensors["bev"].astype(np.float32))
        parts["bev_pooled"].append(nn.functional.adaptive_avg_pool2d(grid, (SIM_PLANNER["bev_token_h"],
                                                                            SIM_PLANNER["bev_token_w"])).numpy())
        if full_bev:
            parts["bev"].append(tensors["bev"].astype(np.float16))
        if log:
            log(f"loading {directory}: shard {k + 1}/{len(info['shards'])}")
    out = {k: np.concatenate(v) for k, v in parts.items()}
    if out["bev_pooled"].shape[1:] != (8, 10, 10):
        raise ValueError(f"{directory}: the BEV grid pools to {out['bev_pooled'].shape[1:]}, the sim planner "
                         "needs 8 channels on 50 x 50 cells (vdt_synth --grid coarse)")
    if cache:
        np.savez(cache, key=np.array(key), version=np.array(CACHE_VERSION), **out)
    return out


def usable(a):
    """Samples with a parsed answer and the whole ground-truth future (what training uses)."""
    return (a["answer_ok"] == 1) & np.all(a["gt_valid"] == 1, axis=1) & np.all(np.isfinite(a["proposal"]), axis=(1, 2))


def context_inputs(a):
    """(speed [N], direction [N], classes [N, 32], features [N, 32, 12], count [N]) as torch tensors:
    vdt_torch.vlm.detection_features of the parsed detections (absent fields as the C++ encoder reads them)."""
    xy = a["det_xy"]
    dist, head, size = a["det_distance"], a["det_heading"], a["det_size"]
    n, d = a["det_class"].shape
    has_d, has_h = np.isfinite(dist), np.isfinite(head)
    dims = np.where(np.isfinite(size[..., 2]), 3, np.where(np.isfinite(size[..., 0]), 2, 0))
    f = lambda v: torch.from_numpy(np.nan_to_num(v, nan=0.0).astype(np.float32).reshape(-1))  # noqa: E731
    feats = vlm.detection_features(f(xy[..., 0]), f(xy[..., 1]), f(dist), torch.from_numpy(has_d.reshape(-1)),
                                   f(head), torch.from_numpy(has_h.reshape(-1)),
                                   torch.from_numpy(np.nan_to_num(size, nan=0.0).astype(np.float32).reshape(-1, 3)),
                                   torch.from_numpy(dims.reshape(-1)))
    return (torch.from_numpy(np.maximum(a["advice_speed"], 0).astype(np.int64)),
            torch.from_numpy(np.maximum(a["advice_direction"], 0).astype(np.int64)),
            torch.from_numpy(np.maximum(a["det_class"], 0).astype(np.int64)),
            feats.reshape(n, d, -1), torch.from_numpy(a["det_count"].astype(np.int64)))


def cap_matrices(max_tokens, p):
    """M[n] [p, max_tokens]: CAP (adaptive_avg_pool1d to p rows) of the first n tokens, n = 0 .. max_tokens."""
    m = torch.zeros(max_tokens + 1, p, max_tokens)
    for n in range(1, max_tokens + 1):
        for i in range(p):
            lo, hi = (i * n) // p, -((-(i + 1) * n) // p)
            m[n, i, lo:hi] = 1.0 / (hi - lo)
    return m


# ---- the batched policy --------------------------------------------------------------------------

class Batched:
    """Policy's condition and denoiser over B scenes at once (Policy.condition + Policy.denoise),
    with the cross-attention computed batch-first and, for the BEV keys and values, from the 8 BEV
    channels: K_bev = (grid W_p^T + b_p + pos) W_k^T + b_k = grid (W_k W_p)^T + ((b_p + pos) W_k^T + b_k),
    the same function of the same weights at an eighth of the cost. check() compares it with the
    mirror's per-scene graph."""

    def __init__(self, policy):
        self.p = policy
        cfg = policy.config
        self.cap = cap_matrices(1 + cfg.max_detections, cfg.context_tokens) if cfg.cap else None

    def context(self, speed, direction, classes, feats, count):
        """The context tokens after CAP [B, P, d] (or [B, 1 + D, d]) and their validity [B, *]."""
        enc = self.p.context
        advice = enc.speed_embedding(speed) + enc.direction_embedding(direction)  # [B, d]
        dets = enc.detection_proj(feats) + enc.class_embedding(classes)           # [B, D, d]
        s = torch.cat([advice[:, None], dets], dim=1)                             # [B, 1 + D, d]
        valid = torch.arange(s.shape[1])[None, :] < (1 + count)[:, None]
        if self.p.config.cap:
            return torch.einsum("bpn,bnd->bpd", self.cap[1 + count].to(s.dtype), s), None
        return s, valid

    def condition(self, bev, speed, direction, classes, feats, count):
        """bev: [B, 8, 10, 10] pooled (BFC) or [B, 8, 50, 50] (no BFC) -> the condition: with CAF
        (grid rows [B, T_b, 8], context tokens, their validity or None), without (None, c_cond)."""
        p = self.p
        grid = bev.flatten(2).transpose(1, 2)  # [B, T_b, C]: token i * T_w + j = cell (i, j)
        s, valid = self.context(speed, direction, classes, feats, count)
        if p.config.caf:
            return (grid, s, valid), None
        tokens = p.bev.proj(grid) + p.bev_pos_embed
        if valid is None:
            s_mean = s.mean(1)
        else:
            w = valid.to(s.dtype)[..., None]
            s_mean = (s * w).sum(1) / w.sum(1)
        return None, p.cond_proj(torch.cat([tokens.mean(1), s_mean], dim=1))

    def _cross(self, blk, h, cond):
        grid, s, valid = cond
        mha, p = blk.cross_attn, self.p
        d = h.shape[-1]
        heads, hd = mha.num_heads, d // mha.num_heads
        w, b = mha.in_proj_weight, mha.in_proj_bias
        wp, bp = p.bev.proj.weight, p.bev.proj.bias
        base = bp + p.bev_pos_embed[0]  # [T_b, d]

        def keys(wk, bk):
            bev_part = grid @ (wk @ wp).T + (base @ wk.T + bk)
            return torch.cat([bev_part, s @ wk.T + bk], dim=1)  # [B, Nc, d]
        q = nn.functional.linear(h, w[:d], b[:d])
        k, v = keys(w[d:2 * d], b[d:2 * d]), keys(w[2 * d:], b[2 * d:])
        B, T, Nc = h.shape[0], h.shape[1], k.shape[1]
        q = q.reshape(B, T, heads, hd).transpose(1, 2)
        k = k.reshape(B, Nc, heads, hd).transpose(1, 2)
        v = v.reshape(B, Nc, heads, hd).transpose(1, 2)
        scores = (q @ k.transpose(-2, -1)) * hd ** -0.5  # [B, H, T, Nc]
        if valid is not None:
            pad = torch.cat([torch.zeros(B, grid.shape[1], dtype=torch.bool), ~valid], dim=1)
            scores = scores.masked_fill(pad[:, None, None, :], float("-inf"))
        o = (scores.softmax(-1) @ v).transpose(1, 2).reshape(B, T, d)
        return mha.out_proj(o)

    def x0(self, x_in, t, cond, c_cond):
        """The x0 prediction [B, n, 2] of model inputs x_in at VP timesteps t [B] (float): the
        denoiser of vdt_torch.modules.DiT, block by block."""
        den = self.p.denoiser
        h = den.x_embedder(x_in) + den.pos_embed[:, :x_in.shape[-2]]
        if den.t_embedder is not None:
            c = den.t_embedder(t.to(h.dtype))
            if c_cond is not None:
                c = c + c_cond
        else:
            c = c_cond if c_cond is not None else h.new_zeros(h.shape[0], den.hidden)
        for blk in den.blocks:
            if cond is None:
                h = blk(h, c)
                continue
            s1, c1, g1, s2, c2, g2, s3, c3, g3 = modules._chunks(blk.adaLN_modulation, c, 9)
            h = h + g1 * blk.attn(modules.modulate(blk.norm1(h), s1, c1))
            h = h + g2 * self._cross(blk, modules.modulate(blk.norm2(h), s2, c2), cond)
            h = h + g3 * blk.mlp(modules.modulate(blk.norm3(h), s3, c3))
        return den.final_layer(h, c)

    @torch.no_grad()
    def plan(self, proposal, cond_args, sched):
        """Policy.plan's deterministic EI plan of B scenes: absolute waypoints [B, n, 2]."""
        p = self.p
        cond, c_cond = self.condition(*cond_args)
        x = p.normalise(planner.to_repr(proposal, p.config.path))
        previous = None
        for i, t in enumerate(sched.timesteps):
            x_in = x * schedulers.ei_input_scale(sched.sigmas[i])
            x0 = self.x0(x_in, torch.full((x.shape[0],), float(t)), cond, c_cond)
            x = schedulers.ei_step(x, x0, sched.sigmas, i, previous, sched.order)
            previous = x0
        return p.to_path(x)


def check_batched(variant, scenes=3, seed=0):
    """The batched graph against the mirror's per-scene Policy.condition + Policy.denoise, float64,
    on random weights (adaLN not zero) and scenes with 0, 1 and 5 detections. Returns the largest
    difference of the x0 predictions (about 1e-15: the same arithmetic in another order)."""
    cfg = config_of("default" if variant in ("gaussian_noise", "ad_mlp") else variant)
    cfg.scalar = "float64"
    pol = planner.random_policy(cfg, seed=seed).double()
    b = Batched(pol)
    g = torch.Generator().manual_seed(seed)
    grid = torch.randn(scenes, 8, 50, 50, generator=g, dtype=torch.float64)
    count = torch.tensor([0, 1, 5][:scenes])
    speed, direction = torch.tensor([0, 2, 3][:scenes]), torch.tensor([1, 0, 4][:scenes])
    classes = torch.randint(0, len(vlm.CLASSES), (scenes, cfg.max_detections), generator=g)
    feats = torch.randn(scenes, cfg.max_detections, len(vlm.FEATURES), generator=g, dtype=torch.float64)
    x_in = torch.randn(scenes, N_WAYPOINTS, 2, generator=g, dtype=torch.float64)
    t = torch.tensor([3.0, 50.0, 100.0][:scenes], dtype=torch.float64)
    bev = grid if not cfg.bfc else nn.functional.adaptive_avg_pool2d(grid, (cfg.bev_token_h, cfg.bev_token_w))
    cond, c_cond = b.condition(bev, speed, direction, classes, feats, count)
    got = b.x0(x_in, t, cond, c_cond)
    err = 0.0
    for i in range(scenes):
        n = int(count[i])
        ctx = pol.context(speed[i], direction[i], classes[i, :n], feats[i, :n])
        want = pol.denoise(x_in[i:i + 1], t[i], *pol.condition(pol.encode_bev(grid[i]), ctx))
        err = max(err, float((got[i] - want[0]).abs().max()))
    return err


# ---- sigma_VLM -----------------------------------------------------------------------------------

def deltas_matrix(n):
    """A [2n, 2n]: the first difference per coordinate of the stacked (x0, y0, x1, y1, ...) path."""
    a = np.eye(2 * n)
    for k in range(2, 2 * n):
        a[k, k - 2] = -1.0
    return a


def sigma_vlm_state(sigma_file, path_std):
    """(mean_z [12], cov_z [12, 12]) of the residual in the policy's state (noise_choice.hpp's
    residual_to_state: D A mu, D A Sigma A^T D) and sigma_start = sqrt(trace(cov_z) / 12)."""
    t, _ = vdt_io.load_file(sigma_file)
    mean, cov = np.asarray(t["residual_mean"], np.float64), np.asarray(t["residual_cov"], np.float64)
    if mean.shape != (2 * N_WAYPOINTS,) or cov.shape != (2 * N_WAYPOINTS, 2 * N_WAYPOINTS):
        raise ValueError(f"{sigma_file}: residual_mean {mean.shape} / residual_cov {cov.shape}, expected (12,) / (12, 12)")
    d = np.diag(np.tile(1.0 / np.asarray(path_std, np.float64), N_WAYPOINTS)) @ deltas_matrix(N_WAYPOINTS)
    mean_z, cov_z = d @ mean, d @ cov @ d.T
    return mean_z, cov_z, math.sqrt(np.trace(cov_z) / (2 * N_WAYPOINTS))


# ---- progress and logs ---------------------------------------------------------------------------

class Progress:
    def __init__(self, total, quiet, start_step=0):
        self.total, self.quiet, self.t0, self.s0 = total, quiet, time.time(), start_step

    def show(self, step, text):
        if self.quiet:
            return
        done = step / self.total
        rate = (step - self.s0) / max(time.time() - self.t0, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        bar = "#" * int(30 * done) + "." * (30 - int(30 * done))
        eta_text = f"{int(eta // 60)}:{int(eta % 60):02d}" if math.isfinite(eta) else "?"
        sys.stderr.write(f"\r[{bar}] {step}/{self.total} {text} ETA {eta_text}  ")
        sys.stderr.flush()

    def end(self):
        if not self.quiet:
            sys.stderr.write("\n")


LOG_FIELDS = ("step", "epoch", "seconds", "lr", "loss", "mse", "cumsum_mse", "val_loss", "val_l2_avg", "val_l2_3s")


def lr_at(step, total, peak, warmup):
    """Linear warm-up to `peak`, then cosine decay to 0 at `total`."""
    if step < warmup:
        return peak * (step + 1) / warmup
    return 0.5 * peak * (1 + math.cos(math.pi * (step - warmup) / max(total - warmup, 1)))


# ---- training ------------------------------------------------------------------------------------

def ad_mlp_inputs(a):
    past = np.where(a["past_valid"][..., None] == 1, a["past_path"], 0.0).reshape(len(a["seed"]), -1)
    return np.concatenate([a["ego_status"], past], axis=1).astype(np.float32)


class AdMlp(nn.Module):
    """AD-MLP style baseline (Zhai et al. 2023): ego status and past poses -> the 6 deltas."""

    def __init__(self, in_mean, in_std, out_mean, out_std):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(15, AD_MLP_HIDDEN), nn.Linear(AD_MLP_HIDDEN, 2 * N_WAYPOINTS)
        for name, v in (("in_mean", in_mean), ("in_std", in_std), ("out_mean", out_mean), ("out_std", out_std)):
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32))

    def forward(self, x):  # -> absolute waypoints [B, 6, 2]
        v = self.fc2(nn.functional.gelu(self.fc1((x - self.in_mean) / self.in_std)))
        r = (self.out_mean + self.out_std * v).reshape(-1, N_WAYPOINTS, 2)
        return torch.cumsum(r, dim=1)


def prepare(args, log):
    full = args.variant == "no_bfc"
    a = load_arrays(args.data, full_bev=full, cache=args.cache, log=log)
    keep = np.nonzero(usable(a))[0]
    if len(keep) < 2:
        raise SystemExit(f"train_planner: {args.data} has {len(keep)} usable samples (answer_ok, full ground truth)")
    gt = torch.from_numpy(a["gt_path"][keep].astype(np.float32))
    return a, keep, gt


def validation_set(args, log, limit=512):
    if not args.val:
        return None
    v = load_arrays(args.val, full_bev=args.variant == "no_bfc", log=None)
    idx = np.nonzero(usable(v))[0][:limit]
    return v, idx


def train(args):
    torch.set_num_threads(args.threads)
    log = (lambda m: None) if args.quiet else (lambda m: sys.stderr.write(f"train_planner: {m}\n"))
    gen = torch.Generator().manual_seed(args.seed)
    torch.manual_seed(args.seed)
    a, keep, gt = prepare(args, log)
    n = len(keep)
    repr_gt = planner.to_repr(gt, "deltas").reshape(-1, 2)
    path_mean, path_std = repr_gt.mean(0), repr_gt.std(0)  # ddof 1 (diffusion::Standardizer)
    state = None
    if args.resume:
        if not args.checkpoint or not os.path.exists(args.checkpoint):
            raise SystemExit(f"train_planner: --resume needs an existing --checkpoint ({args.checkpoint})")
        state = torch.load(args.checkpoint)
        if state["variant"] != args.variant or state["steps"] != args.steps:
            raise SystemExit(f"train_planner: checkpoint {args.checkpoint} is variant {state['variant']} with "
                             f"{state['steps']} steps, not {args.variant} with {args.steps}")

    if args.variant == "ad_mlp":
        x_all = torch.from_numpy(ad_mlp_inputs(a)[keep])
        model = AdMlp(x_all.mean(0), x_all.std(0).clamp_min(1e-6), path_mean.repeat(N_WAYPOINTS),
                      path_std.repeat(N_WAYPOINTS))
        sigma_start, noise_name, cfg = None, None, None
    else:
        cfg = config_of(args.variant)
        model = planner.Policy(cfg)
        with torch.no_grad():
            model.path_mean.copy_(path_mean)
            model.path_std.copy_(path_std)
        mean_z, cov_z, sigma_start = sigma_vlm_state(args.sigma_vlm, path_std.double().numpy())
        chol = torch.from_numpy(np.linalg.cholesky(cov_z) / sigma_start).float()  # L_z / s
        noise_name = "standard_normal" if args.variant == "gaussian_noise" else "sigma_vlm"
        acp = schedulers.train_alphas_cumprod()
        t_start = schedulers.largest_t_below(acp, sigma_start, torch.float32)
        ve = torch.sqrt((1 - acp) / acp)  # float32, as ve_sigma in the C++ float policy
        batched = Batched(model)
        cin = context_inputs(a)
        cin = tuple(c[keep] for c in cin)
        bev = torch.from_numpy(a["bev"][keep]) if cfg.bfc is False else torch.from_numpy(a["bev_pooled"][keep])
        log(f"{args.variant}: {n} scenes, sigma_start {sigma_start:.4f} (t_start {t_start}), noise {noise_name}, "
            f"{sum(p.numel() for p in model.parameters())} parameters")
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    step0, records = 0, []
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["generator"])
        step0, records = state["step"], state["records"]
        log(f"resumed from {args.checkpoint} at step {step0}")

    val = validation_set(args, log)
    if val is not None and args.variant != "ad_mlp":
        v, vidx = val
        vcin = tuple(c[vidx] for c in context_inputs(v))
        vbev = torch.from_numpy(v["bev"][vidx].astype(np.float32)) if not cfg.bfc else torch.from_numpy(v["bev_pooled"][vidx])
        vprop = torch.from_numpy(v["proposal"][vidx])
        vgt = torch.from_numpy(v["gt_path"][vidx])
        sched = model.schedule(planner.PolicyOptions(sigma_start=sigma_start))
    elif val is not None:
        v, vidx = val
        vx = torch.from_numpy(ad_mlp_inputs(v)[vidx])
        vgt = torch.from_numpy(v["gt_path"][vidx])

    def validate():
        if val is None:
            return None
        model.eval()
        with torch.no_grad():
            if args.variant == "ad_mlp":
                pred = model(vx)
            else:
                bev_args = (vbev.float(),) + vcin
                pred = batched.plan(vprop, bev_args, sched)
        model.train()
        l2 = torch.linalg.norm(pred - vgt, dim=-1)  # [B, 6]
        return float(losses.eq2_loss_from_waypoints(pred, vgt)), float(l2.mean()), float(l2[:, -1].mean())

    progress = Progress(args.steps, args.quiet, step0)
    t_begin = time.time() - (records[-1]["seconds"] if records else 0.0)
    acc = [0.0, 0.0, 0.0, 0]
    model.train()
    for step in range(step0, args.steps):
        lr = lr_at(step, args.steps, args.lr, args.warmup)
        for g in opt.param_groups:
            g["lr"] = lr
        idx = torch.randint(0, n, (args.batch,), generator=gen)
        gt_b = gt[idx]
        if args.variant == "ad_mlp":
            pred = model(x_all[idx])
        else:
            t = torch.randint(1, t_start + 1, (args.batch,), generator=gen)
            sigma = ve[t][:, None, None]
            g = torch.randn(args.batch, 2 * N_WAYPOINTS, generator=gen)
            eps = g if noise_name == "standard_normal" else g @ chol.T
            z = model.normalise(planner.to_repr(gt_b, cfg.path))
            x = z + sigma * eps.reshape(-1, N_WAYPOINTS, 2)
            x_in = x / torch.sqrt(1 + sigma * sigma)
            cond, c_cond = batched.condition(bev[idx].float(), *(c[idx] for c in cin))
            pred = model.to_path(batched.x0(x_in, t.float(), cond, c_cond))
        mse, cum = losses.eq2_terms_from_waypoints(pred, gt_b, "deltas")
        loss = mse + cum
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if args.clip > 0:
            torch.nn.utils.clip_grad_norm_(params, args.clip)
        opt.step()
        acc[0] += float(loss); acc[1] += float(mse); acc[2] += float(cum); acc[3] += 1  # noqa: E702
        last = step + 1 == args.steps
        if (step + 1) % args.log_every == 0 or last:
            row = dict(step=step + 1, epoch=(step + 1) * args.batch / n, seconds=time.time() - t_begin, lr=lr,
                       loss=acc[0] / acc[3], mse=acc[1] / acc[3], cumsum_mse=acc[2] / acc[3])
            acc = [0.0, 0.0, 0.0, 0]
            if (step + 1) % args.val_every == 0 or last:
                vr = validate()
                if vr is not None:
                    row.update(val_loss=vr[0], val_l2_avg=vr[1], val_l2_3s=vr[2])
            records.append(row)
            extra = f" val L2 {row['val_l2_avg']:.3f} m" if "val_l2_avg" in row else ""
            progress.show(step + 1, f"loss {row['loss']:.4f}{extra}")
        if args.checkpoint and ((step + 1) % args.checkpoint_every == 0 or last):
            torch.save(dict(model=model.state_dict(), optimizer=opt.state_dict(), generator=gen.get_state(),
                            step=step + 1, records=records, variant=args.variant, steps=args.steps), args.checkpoint)
    progress.end()
    seconds = records[-1]["seconds"] if records else 0.0
    summary = dict(variant=args.variant, noise=noise_name, steps=args.steps, batch=args.batch, lr=args.lr,
                   warmup=args.warmup, clip=args.clip, seed=args.seed, threads=args.threads,
                   data=os.path.abspath(args.data), dataset_sha256=_dataset_key(args.data), samples=int(n),
                   train_seconds=round(seconds, 1), final_loss=records[-1]["loss"] if records else None,
                   torch=torch.__version__, recipe="docs/training.md")
    if sigma_start is not None:
        summary.update(sigma_start=sigma_start, t_start=t_start, sigma_vlm=os.path.basename(args.sigma_vlm))
    for k in ("val_loss", "val_l2_avg", "val_l2_3s"):
        if records and k in records[-1]:
            summary["final_" + k] = records[-1][k]
    model.eval()
    if args.variant == "ad_mlp":
        sd = {k: v for k, v in model.state_dict().items()}
        export.save_state_dict(args.out, sd, prefix="ad_mlp.", metadata={"vdt.training": json.dumps(summary, sort_keys=True)})
    else:
        tensors = export.to_numpy(model.state_dict())
        tensors = {"policy." + k: v for k, v in tensors.items()}
        tensors["options.sigma_start"] = np.array([sigma_start], dtype=np.float64)
        vdt_io.save_file(args.out, tensors, {export.PLANNER_CONFIG_KEY: cfg.to_json(),
                                             "vdt.training": json.dumps(summary, sort_keys=True)})
    if args.log:
        with open(args.log, "w") as f:
            f.write(",".join(LOG_FIELDS) + "\n")
            for r in records:
                f.write(",".join("" if k not in r else (f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]))
                                 for k in LOG_FIELDS) + "\n")
    log(f"wrote {args.out} ({seconds:.0f} s of training)")
    return summary


def residuals(args):
    """vlm.npy and gt.npy: the proposals and ground truths (paths, 6, 2) float64 of the usable samples."""
    a = load_arrays(args.data)
    keep = usable(a)
    os.makedirs(args.out_dir, exist_ok=True)
    np.save(os.path.join(args.out_dir, "vlm.npy"), a["proposal"][keep].astype(np.float64))
    np.save(os.path.join(args.out_dir, "gt.npy"), a["gt_path"][keep].astype(np.float64))
    print(f"{int(keep.sum())} paths of {len(keep)} samples (answer parsed, full ground truth) -> {args.out_dir}")


def main(argv):
    if argv[:1] == ["residuals"]:
        p = argparse.ArgumentParser(prog="train_planner.py residuals")
        p.add_argument("--data", required=True)
        p.add_argument("--out-dir", required=True)
        return residuals(p.parse_args(argv[1:]))
    p = argparse.ArgumentParser(prog="train_planner.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="training shards (vdt_synth --grid coarse)")
    p.add_argument("--sigma-vlm", help="vdt_ks_report --sigma-out of the training residuals (planner variants)")
    p.add_argument("--out", required=True, help="the weights file (.safetensors)")
    p.add_argument("--variant", default="default", choices=VARIANTS)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--clip", type=float, default=1.0, help="gradient norm clip (0: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (1: on a 2-core machine two threads and OpenBLAS's spin cost 4x)")
    p.add_argument("--val", help="held-out shards: the deterministic plan's L2 every --val-every steps")
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--log", help="training log (CSV)")
    p.add_argument("--checkpoint", help="checkpoint file (torch.save), written every --checkpoint-every steps")
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    p.add_argument("--cache", help=".npz cache of the extracted training arrays")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.variant != "ad_mlp" and not args.sigma_vlm:
        p.error("--sigma-vlm is required for the planner variants")
    if args.steps < 1 or args.batch < 1:
        p.error("--steps and --batch must be positive")
    train(args)


if __name__ == "__main__":
    main(sys.argv[1:])
