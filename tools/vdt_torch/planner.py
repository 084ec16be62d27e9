"""The VDT-Auto planner policy pi_theta(A_t | G_t, S_t) in torch: the mirror of
include/vdt/planner/policy.hpp (vdt::planner::Policy<Config>), batched over K samples, float32
and float64, with the C++ binding names as its state_dict names (docs/planner.md).

    import sys; sys.path.insert(0, "tools")
    import torch
    from vdt_torch import planner
    cfg = planner.PlannerConfig(hidden=16, heads=2, depth=2, mlp_hidden=32, frequency_embedding_size=16,
                                bev_channels=4, bev_nx=6, bev_ny=6, bev_token_h=3, bev_token_w=3,
                                max_detections=4, context_tokens=2, steps=4)
    policy = planner.Policy(cfg).eval()
    out = policy.plan(bev_grid=torch.randn(4, 6, 6), context=answer_dict, proposal=path_6x2)
    out["waypoints"]   # [6, 2] absolute metres; out["trajectory"] [S + 1, 6, 2]

The graph (contract of issue 16; every op order is the C++ one):
  1. B = bev(grid) + bev_pos_embed             (or given BEV tokens + bev_pos_embed)
  2. S = context(answer or embeddings); S' = CAP(S, context_tokens) when cap, else S
  3. caf:  cond = [B; S'] (rows), the cross-attention's keys and values in every block
     else: c_cond = cond_proj([mean_rows(B), mean_rows(S')])            [1, d]
  4. per step, model time t (the VP timestep): c = (tse ? t_embedder(t) : 0) + (caf ? 0 : c_cond);
     x_in = x / sqrt(1 + sigma^2) (EI: the VP input of the VE state) or x (DDIM);
     x0 = denoiser(x_in, c, cond): x_embedder + pos_embed, blocks, final_layer
  5. the scheduler steps with x0 as the "sample" prediction.
The state is the normalised path representation z = (repr(path) - path_mean) / path_std; the
proposal's z is the VE state at sigma_start (plan) or, renoised, z + renoise_sigma * eps_k
at sqrt(sigma_start^2 + renoise_sigma^2) (plan with noise; K samples at once).
"""
import json
import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from . import bev as bev_mod
from . import modules, schedulers, vlm

PATHS = ("absolute", "deltas")
CONTEXTS = ("structured", "external")
SCHEDULERS = ("exponential_integrator", "ddim")


@dataclass
class PlannerConfig:
    """vdt::planner::DefaultConfig's fields and defaults (include/vdt/planner/config.hpp)."""
    scalar: str = "float32"                 # or "float64"
    waypoints: int = 6
    path: str = "deltas"                    # PathRepr: "deltas" or "absolute"
    hidden: int = 128
    heads: int = 4
    depth: int = 4
    mlp_hidden: int = 512
    frequency_embedding_size: int = 256
    bev_channels: int = 64
    bev_nx: int = 200
    bev_ny: int = 200
    bev_token_h: int = 10                   # BFC on
    bev_token_w: int = 10
    max_bev_tokens_without_bfc: int = 1024
    context: str = "structured"             # ContextSource: "structured" or "external"
    context_in_dim: int = 0                 # external only
    max_detections: int = 32
    context_tokens: int = 16                # CAP's P
    tse: bool = True
    caf: bool = True
    cap: bool = True
    bfc: bool = True
    scheduler: str = "exponential_integrator"   # or "ddim"
    steps: int = 10
    max_batch: int = 16

    def __post_init__(self):
        if self.path not in PATHS:
            raise ValueError(f"path is {self.path!r}, not one of {PATHS}")
        if self.context not in CONTEXTS:
            raise ValueError(f"context is {self.context!r}, not one of {CONTEXTS}")
        if self.scheduler not in SCHEDULERS:
            raise ValueError(f"scheduler is {self.scheduler!r}, not one of {SCHEDULERS}")
        if self.scalar not in ("float32", "float64"):
            raise ValueError(f"scalar is {self.scalar!r}, not float32 or float64")
        if self.hidden % self.heads:
            raise ValueError(f"heads {self.heads} must divide hidden {self.hidden}")
        if not self.bfc and self.bev_nx * self.bev_ny > self.max_bev_tokens_without_bfc:
            raise ValueError(f"BFC off attends to every BEV cell: bev_nx * bev_ny = {self.bev_nx * self.bev_ny} > "
                             f"max_bev_tokens_without_bfc {self.max_bev_tokens_without_bfc}")
        if self.context == "external" and self.context_in_dim <= 0:
            raise ValueError("context_in_dim must be > 0 for external context")

    @property
    def token_hw(self):
        return (self.bev_token_h, self.bev_token_w) if self.bfc else (self.bev_nx, self.bev_ny)

    @property
    def bev_tokens(self):
        h, w = self.token_hw
        return h * w

    @property
    def dtype(self):
        return torch.float64 if self.scalar == "float64" else torch.float32

    def to_json(self):
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text):
        d = json.loads(text) if isinstance(text, str) else dict(text)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown planner config field {unknown[0]!r}")
        return cls(**d)


@dataclass
class PolicyOptions:
    """vdt::planner::PolicyOptions: the start policy and the schedule's parameters."""
    sigma_start: float = 0.5
    renoise_sigma: float = -1.0             # < 0: = sigma_start
    order: int = 2                          # the EI's IntegratorOrder
    num_train_timesteps: int = 1000         # diffusers' default linear betas
    beta_start: float = 0.0001
    beta_end: float = 0.02

    @property
    def renoise(self):
        return self.sigma_start if self.renoise_sigma < 0 else self.renoise_sigma

    @property
    def sigma_renoised(self):
        """sqrt(sigma_start^2 + renoise_sigma^2), in double as PolicyOptions holds them."""
        return math.sqrt(self.sigma_start * self.sigma_start + self.renoise * self.renoise)


# ---- the path representation (include/vdt/planner/path.hpp) -------------------------------------

def to_repr(path, repr):
    """Absolute [..., n, 2] -> its representation (deltas: r_j = a_j - a_{j-1}, a_{-1} = 0)."""
    if repr == "absolute":
        return path
    return torch.cat([path[..., :1, :], path[..., 1:, :] - path[..., :-1, :]], dim=-2)


def from_repr(r, repr):
    return r if repr == "absolute" else torch.cumsum(r, dim=-2)


class Policy(nn.Module):
    """vdt::planner::Policy<Config>. Submodules (= the C++ public members and binding names):
    bev (PoolBfc: proj.*), bev_pos_embed [1, T_b, d], context (StructuredContextEncoder or
    ExternalContextEncoder), cond_proj (CAF off), path_mean / path_std [2] (buffers), denoiser
    (modules.DiT over the waypoint tokens: x_embedder, pos_embed, t_embedder (TSE on),
    blocks.<i> (CrossDiTBlock with CAF, DiTBlock without), final_layer)."""

    def __init__(self, config=None):
        super().__init__()
        cfg = self.config = config if config is not None else PlannerConfig()
        d = cfg.hidden
        h, w = cfg.token_hw
        self.bev = bev_mod.PoolBfc(cfg.bev_channels, (h, w), d)
        self.bev_pos_embed = nn.Parameter(torch.from_numpy(bev_mod.bev_pos_embed(d, h, w)).float()[None],
                                          requires_grad=False)
        if cfg.context == "structured":
            self.context = vlm.StructuredContextEncoder(d)
        else:
            self.context = vlm.ExternalContextEncoder(cfg.context_in_dim, d)
        self.cond_proj = None if cfg.caf else nn.Linear(2 * d, d)
        self.register_buffer("path_mean", torch.zeros(2))
        self.register_buffer("path_std", torch.ones(2))
        self.denoiser = modules.DiT(in_channels=2, tokens=cfg.waypoints, hidden=d, heads=cfg.heads, depth=cfg.depth,
                                    mlp_hidden=cfg.mlp_hidden, out_channels=2,
                                    frequency_embedding_size=cfg.frequency_embedding_size,
                                    cross_attention=cfg.caf, timestep_embedder=cfg.tse)
        self.to(cfg.dtype)

    @property
    def dtype(self):
        return self.bev_pos_embed.dtype

    # ---- stages ----------------------------------------------------------------------------------

    def encode_bev(self, bev_grid):
        """(C, X, Y) -> the BEV tokens [T_b, d] (without bev_pos_embed)."""
        return self.bev(bev_grid)

    def encode_context(self, context):
        """S [n_ctx, d]: an answer dict (structured) or embeddings [count, context_in_dim] (external)."""
        if self.config.context == "structured":
            return self.context.encode(context, self.dtype)
        return self.context(context)

    def condition(self, bev_tokens, ctx_tokens):
        """(cond [Nc, d], None) with CAF, (None, c_cond [1, d]) without."""
        cfg = self.config
        b = bev_tokens + self.bev_pos_embed[0]
        s = vlm.contextual_average_pool(ctx_tokens, cfg.context_tokens) if cfg.cap else ctx_tokens
        if cfg.caf:
            return torch.cat([b, s], dim=0), None
        pooled = torch.cat([b.mean(dim=0), s.mean(dim=0)])[None]
        return None, self.cond_proj(pooled)

    def denoise(self, x_in, t, cond, c_cond):
        """The x0 prediction [K, n, 2] of the model input x_in [K, n, 2] at model time t (0-d)."""
        tt = t.reshape(1).to(self.dtype) if self.config.tse else None
        return self.denoiser(x_in, tt, cond[None] if cond is not None else None, c_extra=c_cond)

    def normalise(self, r):
        return (r - self.path_mean) / self.path_std

    def unnormalise(self, z):
        return z * self.path_std + self.path_mean

    def to_path(self, z):
        """The absolute path of a normalised state z [..., n, 2]."""
        return from_repr(self.unnormalise(z), self.config.path)

    # ---- the schedule ------------------------------------------------------------------------------

    def schedule(self, options=None, renoised=False):
        """The "single" (sigma_start) or "renoised" schedule in this policy's dtype."""
        o = options or PolicyOptions()
        acp = schedulers.train_alphas_cumprod(o.num_train_timesteps, o.beta_start, o.beta_end)
        sigma = o.sigma_renoised if renoised else o.sigma_start
        if self.config.scheduler == "ddim":
            return schedulers.ddim_schedule(acp, sigma, self.config.steps, self.dtype)
        return schedulers.ei_schedule(acp, sigma, self.config.steps, self.dtype, o.order)

    def run(self, x_ve, sched, cond, c_cond, trajectory=None):
        """The reverse loop from the VE state x_ve [K, n, 2] (normalised) at the schedule's start;
        returns the final normalised state. trajectory (a list) receives the start state and each
        step's x0 prediction, normalised, in the VE frame."""
        dtype = self.dtype
        if sched.kind == "ddim":
            a0 = sched.alpha(sched.timesteps[0], dtype)
            x = torch.sqrt(a0) * x_ve
            if trajectory is not None:
                trajectory.append(x / torch.sqrt(a0))
            for t in sched.timesteps:
                x0 = self.denoise(x, torch.tensor(float(t), dtype=dtype), cond, c_cond)
                if trajectory is not None:
                    trajectory.append(x0)
                x = schedulers.ddim_step_sample(x, x0, sched.alpha(t, dtype), sched.alpha(sched.prev(t), dtype))
            return x
        x = x_ve
        if trajectory is not None:
            trajectory.append(x)
        previous = None
        for i, t in enumerate(sched.timesteps):
            x_in = x * schedulers.ei_input_scale(sched.sigmas[i])
            x0 = self.denoise(x_in, torch.tensor(float(t), dtype=dtype), cond, c_cond)
            if trajectory is not None:
                trajectory.append(x0)
            x = schedulers.ei_step(x, x0, sched.sigmas, i, previous, sched.order)
            previous = x0
        return x

    @torch.no_grad()
    def plan(self, proposal, bev_grid=None, bev_tokens=None, context=None, noise=None, options=None,
             trajectory=False):
        """One scene. proposal [n, 2] absolute metres; bev_grid (C, X, Y) or bev_tokens [T_b, d];
        context an answer dict (structured) or embeddings [count, context_in_dim] (external);
        noise None (deterministic: start at z_prop, sigma_start) or eps [K, n, 2] (K samples
        z_prop + renoise_sigma eps_k at the renoised sigma). Returns {"waypoints": [n, 2] (noise
        None) or [K, n, 2], "trajectory": [S + 1, n, 2] or [S + 1, K, n, 2] when asked,
        "schedule", "cond" or "c_cond", "bev_tokens"}."""
        if (bev_grid is None) == (bev_tokens is None):
            raise ValueError("plan: give exactly one of bev_grid and bev_tokens")
        o = options or PolicyOptions()
        dtype = self.dtype
        tokens = self.encode_bev(bev_grid.to(dtype)) if bev_grid is not None else bev_tokens.to(dtype)
        s = self.encode_context(context if self.config.context == "structured" else context.to(dtype))
        cond, c_cond = self.condition(tokens, s)
        z = self.normalise(to_repr(proposal.to(dtype), self.config.path))
        if noise is None:
            x = z[None]
        else:
            x = z[None] + torch.tensor(o.renoise, dtype=dtype) * noise.to(dtype)
        sched = self.schedule(o, renoised=noise is not None)
        traj = [] if trajectory else None
        final = self.run(x, sched, cond, c_cond, traj)
        out = dict(waypoints=self.to_path(final) if noise is not None else self.to_path(final)[0],
                   schedule=sched, bev_tokens=tokens)
        out["cond" if cond is not None else "c_cond"] = cond if cond is not None else c_cond
        if trajectory:
            rows = torch.stack([self.to_path(r) for r in traj])  # [S + 1, K, n, 2]
            out["trajectory"] = rows if noise is not None else rows[:, 0]
        return out


def random_policy(config=None, seed=0, std=0.1, path_mean=(1.25, 0.125), path_std=(2.0, 0.5)):
    """A Policy with every parameter ~ N(0, std^2) (vdt_torch.randomise, adaLN included, so no
    block is the identity) and the given path statistics, in the config's dtype, eval mode."""
    policy = Policy(config)
    dtype = policy.dtype
    policy.double()
    modules.randomise(policy, torch.Generator().manual_seed(seed), std)
    with torch.no_grad():
        policy.path_mean.copy_(torch.tensor(path_mean, dtype=torch.float64))
        policy.path_std.copy_(torch.tensor(path_std, dtype=torch.float64))
    return policy.to(dtype).eval()


# ---- TorchScript: the fixed-schedule plan as one module (the benchmark peer) ------------------------

class PlanModule(nn.Module):
    """forward(bev_tokens [T_b, d], ctx_tokens [n_ctx, d], proposal [n, 2]) -> waypoints [n, 2]:
    Policy.plan's deterministic plan (bev tokens given, so BFC is skipped; ctx_tokens are the
    context encoder's output, before CAP) on the fixed "single" schedule of `options`, whose
    timesteps and sigmas are buffers. Written for torch.jit.trace: the schedule's length and
    branches are fixed, so the loop unrolls into the graph (torch.jit.script cannot compile the
    mirror's modules: timm-style star unpacking of shapes)."""

    def __init__(self, policy, options=None):
        super().__init__()
        self.policy = policy
        sched = policy.schedule(options or PolicyOptions(), renoised=False)
        self.kind, self.steps = sched.kind, sched.steps
        self.order = getattr(sched, "order", 1)
        self.register_buffer("timesteps", torch.tensor([float(t) for t in sched.timesteps], dtype=policy.dtype))
        self.register_buffer("sigmas", sched.sigmas.clone())
        if sched.kind == "ddim":
            alphas = [sched.alpha(t, policy.dtype) for t in sched.timesteps]
            prevs = [sched.alpha(sched.prev(t), policy.dtype) for t in sched.timesteps]
            self.register_buffer("alphas", torch.stack(alphas))
            self.register_buffer("alphas_prev", torch.stack(prevs))
        self.final_sigma_zero = [float(sched.sigmas[i + 1]) == 0 for i in range(sched.steps)]

    def forward(self, bev_tokens, ctx_tokens, proposal):
        p = self.policy
        cond, c_cond = p.condition(bev_tokens, ctx_tokens)
        x = p.normalise(to_repr(proposal, p.config.path))[None]
        if self.kind == "ddim":
            x = torch.sqrt(self.alphas[0]) * x
            for i in range(self.steps):
                x0 = p.denoise(x, self.timesteps[i], cond, c_cond)
                x = schedulers.ddim_step_sample(x, x0, self.alphas[i], self.alphas_prev[i])
            return p.to_path(x)[0]
        previous = None
        for i in range(self.steps):
            x_in = x * schedulers.ei_input_scale(self.sigmas[i])
            x0 = p.denoise(x_in, self.timesteps[i], cond, c_cond)
            x = self._ei_step(x, x0, i, previous)
            previous = x0
        return p.to_path(x)[0]

    def _ei_step(self, x, x0, i, previous):
        # schedulers.ei_step with the branch decided from the fixed schedule (no tensor -> bool).
        sig = self.sigmas
        t, t_next = -torch.log(sig[i]), -torch.log(sig[i + 1])
        h = t_next - t
        ratio = torch.exp(-t_next) / torch.exp(-t)
        em = torch.expm1(-h)
        if self.order == 2 and previous is not None and i > 0 and not self.final_sigma_zero[i]:
            r = (t - -torch.log(sig[i - 1])) / h
            d = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * previous
            return ratio * x - em * d
        return ratio * x - em * x0


def example_inputs(policy, seed=0, context_count=None):
    """(bev_tokens, ctx_tokens, proposal) for PlanModule: N(0, 1) tokens and a straight-ish path."""
    cfg = policy.config
    g = torch.Generator().manual_seed(seed)
    n_ctx = context_count or (1 + min(cfg.max_detections, 15) if cfg.context == "structured" else 8)
    bev = torch.randn(cfg.bev_tokens, cfg.hidden, generator=g, dtype=torch.float64)
    ctx = torch.randn(n_ctx, cfg.hidden, generator=g, dtype=torch.float64)
    j = torch.arange(1, cfg.waypoints + 1, dtype=torch.float64)
    prop = torch.stack([2.0 * j, 0.05 * j * j], dim=-1) + 0.1 * torch.randn(cfg.waypoints, 2, generator=g,
                                                                             dtype=torch.float64)
    return tuple(v.to(policy.dtype) for v in (bev, ctx, prop))


def eager_plan(policy, bev_tokens, ctx_tokens, proposal, options=None):
    """Policy.plan's deterministic plan from BEV and context tokens (what PlanModule computes)."""
    with torch.no_grad():
        cond, c_cond = policy.condition(bev_tokens, ctx_tokens)
        z = policy.normalise(to_repr(proposal, policy.config.path))[None]
        final = policy.run(z, policy.schedule(options or PolicyOptions()), cond, c_cond)
        return policy.to_path(final)[0]


def export_torchscript(policy, path, inputs=None, options=None, atol=1e-6):
    """Traces PlanModule(policy), freezes it (torch.jit.freeze) and saves it to path, after
    checking that the frozen module's output equals eager_plan to atol. Returns (frozen, max error)."""
    import warnings
    policy = policy.eval()
    inputs = inputs if inputs is not None else example_inputs(policy)
    module = PlanModule(policy, options).eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(module, inputs, check_trace=False)
    frozen = torch.jit.freeze(traced.eval())
    with torch.no_grad():
        got = frozen(*inputs)
        want = eager_plan(policy, *inputs, options=options)
    err = float((got - want).abs().max())
    if not err <= atol:
        raise RuntimeError(f"frozen TorchScript plan differs from the eager plan by {err} > {atol}")
    torch.jit.save(frozen, path)
    return frozen, err


def time_plans(policy, frozen, inputs, options=None, repeats=50):
    """(eager ms, frozen ms): the median time per plan of the eager PlanModule (the schedule built
    once, as the C++ prepare() does) and of the frozen module, under inference_mode on one thread."""
    import statistics
    import time
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        eager = PlanModule(policy, options).eval()

        def median(f):
            for _ in range(3):
                f()
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                f()
                times.append(time.perf_counter() - start)
            return statistics.median(times) * 1e3
        with torch.inference_mode():
            return median(lambda: eager(*inputs)), median(lambda: frozen(*inputs))
    finally:
        torch.set_num_threads(threads)
