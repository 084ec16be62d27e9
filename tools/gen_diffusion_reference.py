#!/usr/bin/python3
"""Reference vectors for vdt/diffusion, one case per line.

usage: gen_diffusion_reference.py OUT.txt

diffusers and k-diffusion cannot be installed here (Debian ships neither and there is no PyPI),
so this file re-implements, in torch 1.13 operations, the formulas of diffusers'
scheduling_ddim.py (DDIMScheduler.set_timesteps and .step), scheduling_dpmsolver_multistep.py
(DPMSolverMultistepScheduler.set_timesteps, .convert_model_output and the first/second-order
updates) and k-diffusion's sampling.py (get_sigmas_karras, get_sigmas_exponential,
sample_dpmpp_2m), in the order those functions apply them (docs/diffusion.md summarises them). The tables are float32 torch tensors, as diffusers makes them (torch.linspace,
torch.cumprod). Each loop runs twice:
  f32  every tensor float32: diffusers' own arithmetic for float32 samples;
  f64  tables float32, converted to float64, then every coefficient and element in float64
       (vdt's Ddim<double>; diffusers would round the coefficients to float32 first).
The self-check at the end reproduces the published expected values of diffusers' tests.

Line formats (floats as float.hex, so nothing is lost in printing):
  table <schedule> <T> <betas|acp> <value>...
  alpha_bar <transform> <T> <value>...
  ddim_ts <spacing> <steps_offset> <from_schedule> <n> : <t>...
  dpm_ts <schedule> <spacing> <steps_offset> <lambda_min_clipped> <final> <n> : <t>... | <sigma>...
  ddim <dtype> <config> : <value>...      (the final sample of a full loop on diffusers' dummies)
  dpm <dtype> <config> : <value>...
  kdiff <dtype> <config> : <value>...
  sigmas <kind> <dtype> <n> <sigma_min> <sigma_max> : <sigma>...
  trained <value>...                     (the table used by beta_schedule=trained)
ddim_ts and dpm_ts record diffusers' tables as they are, including the degenerate ones (a DDIM
timestep past alphas_cumprod, DPM-Solver sigmas that repeat); tests/diffusion expects vdt to
refuse exactly those and to equal every other table.
<config> is comma-separated key=value with diffusers' field names, plus loop keys: n (steps),
eta, noise (the variance noise source: gaussian, or empirical (FittedGaussianNoise) / bootstrap
with Whitening::centred_scaled on
the test sigma_VLM of noise_mean_cov / noise_residuals), noise_seed, t_start (truncated loop),
use_clipped_model_output.
"""
import math
import sys

import numpy as np
import torch

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import vdt_random  # noqa: E402
from kdiffusion_ref import karras_sigmas, log_uniform_sigmas, sample_dpmpp_2m  # noqa: E402

torch.set_num_threads(1)
F32, F64 = torch.float32, torch.float64


def h(v):
    return float(v).hex()


def hexes(t):
    return " ".join(h(v) for v in t.reshape(-1).tolist())


# ---- betas (diffusers' float32 tables) -----------------------------------------------------------

def alpha_bar_fn(kind):
    if kind == "cosine":
        return lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    if kind == "exp":
        return lambda t: math.exp(t * -12.0)

    def laplace(t):
        lmb = -0.5 * math.copysign(1, 0.5 - t) * math.log(1 - 2 * math.fabs(0.5 - t) + 1e-6)
        snr = math.exp(lmb)
        return math.sqrt(snr / (1 + snr))
    return laplace


def betas_for_alpha_bar(n, max_beta=0.999, kind="cosine"):
    f = alpha_bar_fn(kind)
    return torch.tensor([min(1 - f((i + 1) / n) / f(i / n), max_beta) for i in range(n)], dtype=F32)


def rescale_zero_terminal_snr(betas):
    alphas = 1.0 - betas
    s = torch.cumprod(alphas, dim=0).sqrt()
    s0, sT = s[0].clone(), s[-1].clone()
    s -= sT
    s *= s0 / (s0 - sT)
    abar = s ** 2
    alphas = torch.cat([abar[0:1], abar[1:] / abar[:-1]])
    return 1 - alphas


TRAINED = None  # set in main: a float32 table for beta_schedule=trained


def make_betas(cfg):
    T = cfg["num_train_timesteps"]
    kind = cfg["beta_schedule"]
    if kind == "linear":
        betas = torch.linspace(cfg["beta_start"], cfg["beta_end"], T, dtype=F32)
    elif kind == "scaled_linear":
        betas = torch.linspace(cfg["beta_start"] ** 0.5, cfg["beta_end"] ** 0.5, T, dtype=F32) ** 2
    elif kind == "squaredcos_cap_v2":
        betas = betas_for_alpha_bar(T)
    elif kind == "trained":
        betas = TRAINED.clone()
    else:
        raise ValueError(kind)
    if cfg["rescale_betas_zero_snr"]:
        betas = rescale_zero_terminal_snr(betas)
    return betas


BETA_DEFAULTS = dict(num_train_timesteps=1000, beta_start=0.0001, beta_end=0.02, beta_schedule="linear",
                     rescale_betas_zero_snr=False)


# ---- DDIM ------------------------------------------------------------------------------------------

DDIM_DEFAULTS = dict(BETA_DEFAULTS, clip_sample=True, clip_sample_range=1.0, set_alpha_to_one=True, steps_offset=0,
                     prediction_type="epsilon", thresholding=False, dynamic_thresholding_ratio=0.995,
                     sample_max_value=1.0, timestep_spacing="leading", prev_timestep_from_schedule=False)


def threshold(x0, ratio, max_value):
    b = x0.shape[0]
    flat = x0.reshape(b, -1)
    s = torch.quantile(flat.abs(), ratio, dim=1)
    s = torch.clamp(s, min=1, max=max_value).unsqueeze(1)
    return (torch.clamp(flat, -s, s) / s).reshape(x0.shape)


def ddim_timesteps(T, n, spacing, offset, from_schedule):
    if spacing == "linspace":
        ts = np.linspace(0, T - 1, n).round()[::-1].copy().astype(np.int64)
    elif spacing == "leading":
        ts = (np.arange(0, n) * (T // n)).round()[::-1].copy().astype(np.int64) + offset
    else:
        ts = np.round(np.arange(T, 0, -T / n)).astype(np.int64) - 1
        if from_schedule:
            ts = ts[:n]
    return ts


class Ddim:
    def __init__(self, cfg, dtype):
        self.cfg = cfg
        self.T = cfg["num_train_timesteps"]
        self.acp = torch.cumprod(1.0 - make_betas(cfg), dim=0).to(dtype)
        self.final = torch.tensor(1.0, dtype=dtype) if cfg["set_alpha_to_one"] else self.acp[0]

    def set_timesteps(self, n):
        c = self.cfg
        self.n = n
        self.timesteps = ddim_timesteps(self.T, n, c["timestep_spacing"], c["steps_offset"],
                                        c["prev_timestep_from_schedule"])

    def prev(self, t):
        if not self.cfg["prev_timestep_from_schedule"]:
            return t - self.T // self.n
        k = list(self.timesteps).index(t)
        return int(self.timesteps[k + 1]) if k + 1 < len(self.timesteps) else -1

    def step(self, out, t, x, eta=0.0, use_clipped=False, noise=None):
        c = self.cfg
        prev = self.prev(t)
        a_t = self.acp[t]
        a_prev = self.acp[prev] if prev >= 0 else self.final
        b_t = 1 - a_t
        kind = c["prediction_type"]
        if kind == "epsilon":
            x0 = (x - b_t ** 0.5 * out) / a_t ** 0.5
            eps = out
        elif kind == "sample":
            x0 = out
            eps = (x - a_t ** 0.5 * x0) / b_t ** 0.5
        else:
            x0 = a_t ** 0.5 * x - b_t ** 0.5 * out
            eps = a_t ** 0.5 * out + b_t ** 0.5 * x
        if c["thresholding"]:
            x0 = threshold(x0, c["dynamic_thresholding_ratio"], c["sample_max_value"])
        elif c["clip_sample"]:
            x0 = x0.clamp(-c["clip_sample_range"], c["clip_sample_range"])
        variance = ((1 - a_prev) / b_t) * (1 - a_t / a_prev)
        std = eta * variance ** 0.5
        if use_clipped:
            eps = (x - a_t ** 0.5 * x0) / b_t ** 0.5
        direction = (1 - a_prev - std ** 2) ** 0.5 * eps
        prev_x = a_prev ** 0.5 * x0 + direction
        if eta > 0:
            prev_x = prev_x + std * noise
        return prev_x, x0

    def add_noise(self, x0, eps, t):
        a = self.acp[t]
        return a ** 0.5 * x0 + (1 - a) ** 0.5 * eps


# ---- DPM-Solver++ multistep ---------------------------------------------------------------------

DPM_DEFAULTS = dict(BETA_DEFAULTS, solver_order=2, prediction_type="epsilon", thresholding=False,
                    dynamic_thresholding_ratio=0.995, sample_max_value=1.0, solver_type="midpoint",
                    lower_order_final=True, euler_at_final=False, final_sigmas_type="zero",
                    lambda_min_clipped=-math.inf, timestep_spacing="linspace", steps_offset=0)


class Dpm:
    def __init__(self, cfg, dtype):
        self.cfg = cfg
        self.dtype = dtype
        self.T = cfg["num_train_timesteps"]
        acp = torch.cumprod(1.0 - make_betas(cfg), dim=0)
        if cfg["rescale_betas_zero_snr"]:
            acp[-1] = 2 ** -24
        self.acp = acp  # float32
        self.lambda_t = torch.log(acp.sqrt()) - torch.log((1 - acp).sqrt())

    def set_timesteps(self, n):
        c, T = self.cfg, self.T
        clipped = int(torch.searchsorted(torch.flip(self.lambda_t, [0]), c["lambda_min_clipped"]))
        last = T - clipped
        if c["timestep_spacing"] == "linspace":
            ts = np.linspace(0, last - 1, n + 1).round()[::-1][:-1].copy().astype(np.int64)
        elif c["timestep_spacing"] == "leading":
            r = last // (n + 1)
            ts = (np.arange(0, n + 1) * r).round()[::-1][:-1].copy().astype(np.int64) + c["steps_offset"]
        else:
            ts = np.arange(last, 0, -T / n).round().copy().astype(np.int64) - 1
        acp = self.acp.numpy()
        sig = np.array(((1 - acp) / acp) ** 0.5)
        sig = np.interp(ts, np.arange(0, len(sig)), sig)
        last_sigma = 0 if c["final_sigmas_type"] == "zero" else float(((1 - self.acp[0]) / self.acp[0]) ** 0.5)
        self.sigmas_f32 = torch.from_numpy(np.concatenate([sig, [last_sigma]]).astype(np.float32))
        self.sigmas = self.sigmas_f32.to(self.dtype)
        self.timesteps = ts
        self.n = len(ts)
        self.outputs = [None, None]
        self.lower_order_nums = 0
        self.step_index = None

    @staticmethod
    def alpha_sigma(s):
        alpha = 1 / ((s ** 2 + 1) ** 0.5)
        return alpha, s * alpha

    def convert(self, out, x):
        c = self.cfg
        alpha, sigma = self.alpha_sigma(self.sigmas[self.step_index])
        if c["prediction_type"] == "epsilon":
            x0 = (x - sigma * out) / alpha
        elif c["prediction_type"] == "sample":
            x0 = out
        else:
            x0 = alpha * x - sigma * out
        if c["thresholding"]:
            x0 = threshold(x0, c["dynamic_thresholding_ratio"], c["sample_max_value"])
        return x0

    def index_for(self, t):
        hits = [k for k, v in enumerate(self.timesteps) if v == t]
        return len(self.timesteps) - 1 if not hits else hits[1] if len(hits) > 1 else hits[0]

    def step(self, out, t, x):
        c = self.cfg
        if self.step_index is None:
            self.step_index = self.index_for(t)
        i, n = self.step_index, self.n
        lower_final = i == n - 1 and (c["euler_at_final"] or (c["lower_order_final"] and n < 15)
                                      or c["final_sigmas_type"] == "zero")
        x0 = self.convert(out, x)
        self.outputs = [self.outputs[1], x0]
        alpha_t, sigma_t = self.alpha_sigma(self.sigmas[i + 1])
        alpha_s0, sigma_s0 = self.alpha_sigma(self.sigmas[i])
        lambda_t = torch.log(alpha_t) - torch.log(sigma_t)
        lambda_s0 = torch.log(alpha_s0) - torch.log(sigma_s0)
        hh = lambda_t - lambda_s0
        if c["solver_order"] == 1 or self.lower_order_nums < 1 or lower_final:
            x_t = (sigma_t / sigma_s0) * x - (alpha_t * (torch.exp(-hh) - 1.0)) * x0
        else:
            m0, m1 = self.outputs[1], self.outputs[0]
            alpha_s1, sigma_s1 = self.alpha_sigma(self.sigmas[i - 1])
            lambda_s1 = torch.log(alpha_s1) - torch.log(sigma_s1)
            r0 = (lambda_s0 - lambda_s1) / hh
            d1 = (1.0 / r0) * (m0 - m1)
            if c["solver_type"] == "midpoint":
                x_t = ((sigma_t / sigma_s0) * x - (alpha_t * (torch.exp(-hh) - 1.0)) * m0
                       - 0.5 * (alpha_t * (torch.exp(-hh) - 1.0)) * d1)
            else:
                x_t = ((sigma_t / sigma_s0) * x - (alpha_t * (torch.exp(-hh) - 1.0)) * m0
                       + (alpha_t * ((torch.exp(-hh) - 1.0) / hh + 1.0)) * d1)
        self.lower_order_nums = min(self.lower_order_nums + 1, c["solver_order"])
        self.step_index += 1
        return x_t

    def add_noise(self, x0, eps, t):
        alpha, sigma = self.alpha_sigma(self.sigmas[self.index_for(t)])
        return alpha * x0 + sigma * eps


# ---- k-diffusion -------------------------------------------------------------------------------------

# karras_sigmas, log_uniform_sigmas and sample_dpmpp_2m live in kdiffusion_ref.py (imported above),
# apart from the planner mirror (vdt_torch) that is checked against them.


# ---- diffusers' test dummies ------------------------------------------------------------------------

def dummy_sample(dtype):
    n = 4 * 3 * 8 * 8
    return (torch.arange(n).reshape(3, 8, 8, 4) / n).permute(3, 0, 1, 2).contiguous().to(dtype)


def dummy_noise(dtype):
    n = 4 * 3 * 8 * 8
    return (torch.arange(n).flip(-1).reshape(3, 8, 8, 4) / n).permute(3, 0, 1, 2).contiguous().to(dtype)


def dummy_model(x, t):
    t = torch.tensor(t).to(x.dtype)
    return x * t / (t + 1)


def philox_noise(seed, count, dtype):
    rng = vdt_random.PhiloxStream(seed)
    z = rng.normal_float(count) if dtype == F32 else rng.normal_double(count)
    return torch.from_numpy(np.asarray(z)).to(dtype)


# ---- mirrors of vdt's FittedGaussianNoise and BootstrapNoise (vdt/diffusion/noise.hpp) ----------
# Same arithmetic in the same order in Python floats (IEEE double), so the draws agree bit for bit
# with the default x86-64 build (SSE2, no FMA). Eigen's LLT uses FMA packets when it is built for a
# CPU that has them (-march=native): those builds round differently and agree to about 1e-15.
NOISE_D = 12


def noise_mean_cov():
    """The test sigma_VLM: an AR(1)-correlated covariance that grows along the path, and a mean."""
    D = NOISE_D
    mean = [0.05 * (i % 3) - 0.05 for i in range(D)]
    cov = [[0.6 ** abs(i - j) * (0.5 + 0.1 * i) ** 0.5 * (0.5 + 0.1 * j) ** 0.5 for j in range(D)] for i in range(D)]
    return mean, cov


def noise_residuals(count=500):
    """The test residual vectors for BootstrapNoise: deterministic, heavy-tailed."""
    return [[math.sin(7.0 * p + i) ** 3 + 0.1 * i for i in range(NOISE_D)] for p in range(count)]


def cholesky(cov):
    """Eigen 3.4's unblocked LLT (llt_inplace::unblocked, what Eigen::LLT runs for D < 32) in its
    order: column k's diagonal is cov[k][k] - (the squared norm of row k, summed left to right),
    and each entry below it is (cov[i][k] - (the dot product of rows i and k, summed from zero
    left to right)) / L[k][k], as Eigen's gemv kernel accumulates it without FMA (the default
    SSE2 build; an FMA build agrees to about 1e-15)."""
    D = len(cov)
    L = [[0.0] * D for _ in range(D)]
    for k in range(D):
        x = cov[k][k]
        if k > 0:
            sq = L[k][0] * L[k][0]
            for j in range(1, k):
                sq += L[k][j] * L[k][j]
            x -= sq
        L[k][k] = x = math.sqrt(x)
        for i in range(k + 1, D):
            a = cov[i][k]
            if k > 0:
                acc = 0.0
                for j in range(k):
                    acc += L[i][j] * L[k][j]
                a -= acc
            L[i][k] = a / x
    return L


def shape_of(mean, cov):
    D = len(mean)
    trace = 0.0
    for i in range(D):
        trace += cov[i][i]
    return math.sqrt(trace / D)


def whiten(r, mean, scale, target):  # Whitening::scale
    return [((r[i] - mean[i]) / scale) * target for i in range(len(r))]


def empirical_noise(seed, count, dtype, target=1.0):
    mean, cov = noise_mean_cov()
    L, scale = cholesky(cov), shape_of(mean, cov)
    rng = vdt_random.PhiloxStream(seed)
    out = []
    while len(out) < count:
        z = rng.normal_double(NOISE_D).tolist()
        r = []
        for i in range(NOISE_D):
            s = mean[i]
            for k in range(i + 1):
                s += L[i][k] * z[k]
            r.append(s)
        out += whiten(r, mean, scale, target)
    return torch.tensor(out[:count], dtype=F64).to(dtype)


def bootstrap_noise(seed, count, dtype, target=1.0):
    res = noise_residuals()
    n = len(res)
    mean = [0.0] * NOISE_D
    cov = [[0.0] * NOISE_D for _ in range(NOISE_D)]
    for p, r in enumerate(res):  # Welford, as vdt::RunningMoments::add (BootstrapNoise::fit)
        delta = [r[i] - mean[i] for i in range(NOISE_D)]
        for i in range(NOISE_D):
            mean[i] += delta[i] / (p + 1)
        for i in range(NOISE_D):
            for j in range(NOISE_D):
                cov[i][j] += delta[i] * (r[j] - mean[j])
    for i in range(NOISE_D):
        for j in range(i):
            cov[i][j] = cov[j][i] = 0.5 * (cov[i][j] + cov[j][i])
    cov = [[c / (n - 1) for c in row] for row in cov]
    scale = shape_of(mean, cov)
    rng = vdt_random.PhiloxStream(seed)
    threshold = (2 ** 32 - n) % n
    out = []
    while len(out) < count:
        while True:  # Lemire's multiply-and-reject on 32-bit words
            m = int(rng.u32(1)[0]) * n
            if m & 0xFFFFFFFF >= threshold:
                break
        out += whiten(res[m >> 32], mean, scale, target)
    return torch.tensor(out[:count], dtype=F64).to(dtype)


# ---- loops -------------------------------------------------------------------------------------------

def parse_config(text, defaults):
    cfg = dict(defaults)
    loop = dict(n=10, eta=0.0, noise_seed=0, t_start=0, use_clipped_model_output=False, noise="gaussian")
    for item in filter(None, text.split(",")):
        k, v = item.split("=")
        target = loop if k in loop else cfg
        if k not in target:
            raise KeyError(k)
        old = target[k]
        target[k] = (v == "true") if isinstance(old, bool) else type(old)(v) if old is not None else v
    return cfg, loop


def ddim_loop(text, dtype):
    cfg, loop = parse_config(text, DDIM_DEFAULTS)
    s = Ddim(cfg, dtype)
    s.set_timesteps(loop["n"])
    x = dummy_sample(dtype)
    ts = list(s.timesteps)[loop["t_start"]:]
    if loop["t_start"] > 0:
        x = s.add_noise(x, dummy_noise(dtype), ts[0])
    source = dict(gaussian=philox_noise, empirical=empirical_noise, bootstrap=bootstrap_noise)[loop["noise"]]
    noise = source(loop["noise_seed"], x.numel() * len(ts), dtype) if loop["eta"] > 0 else None
    for k, t in enumerate(ts):
        z = None if noise is None else noise[k * x.numel():(k + 1) * x.numel()].reshape(x.shape)
        x, _ = s.step(dummy_model(x, int(t)), int(t), x, loop["eta"], loop["use_clipped_model_output"], z)
    return x


def dpm_loop(text, dtype):
    cfg, loop = parse_config(text, DPM_DEFAULTS)
    s = Dpm(cfg, dtype)
    s.set_timesteps(loop["n"])
    x = dummy_sample(dtype)
    ts = list(s.timesteps)[loop["t_start"]:]
    if loop["t_start"] > 0:
        x = s.add_noise(x, dummy_noise(dtype), ts[0])
    for t in ts:
        x = s.step(dummy_model(x, int(t)), int(t), x)
    return x


KDIFF_DEFAULTS = dict(sigmas="karras", order=2, n=10, sigma_min=0.002, sigma_max=80.0, rho=7.0)


def kdiff_sigmas(cfg, dtype):
    if cfg["sigmas"] == "karras":
        return karras_sigmas(cfg["n"], cfg["sigma_min"], cfg["sigma_max"], cfg["rho"], dtype)
    if cfg["sigmas"] == "log_uniform":
        return log_uniform_sigmas(cfg["n"], cfg["sigma_min"], cfg["sigma_max"], dtype)
    raise ValueError(cfg["sigmas"])


def kdiff_loop(text, dtype):
    cfg = dict(KDIFF_DEFAULTS)
    for item in filter(None, text.split(",")):
        k, v = item.split("=")
        cfg[k] = type(cfg[k])(v)
    sigmas = kdiff_sigmas(cfg, dtype)
    x = dummy_sample(dtype) * sigmas[0]
    # A denoiser that is optimal for x0 ~ N(0, 1), shifted so that D(0) != 0.
    model = lambda x_, s: x_ / (1 + s * s) + 0.25 * s / (1 + s)  # noqa: E731
    return sample_dpmpp_2m(model, x, sigmas, cfg["order"])


DDIM_CASES = [
    "",
    "prediction_type=sample", "prediction_type=v_prediction",
    "timestep_spacing=trailing", "timestep_spacing=linspace",
    "timestep_spacing=trailing,prediction_type=v_prediction", "timestep_spacing=linspace,prediction_type=sample",
    "clip_sample=false", "clip_sample=false,prediction_type=v_prediction",
    "set_alpha_to_one=true,beta_start=0.01", "set_alpha_to_one=false,beta_start=0.01",
    "eta=0.5,noise_seed=11", "eta=1.0,noise_seed=12", "eta=1.0,noise_seed=13,prediction_type=v_prediction,timestep_spacing=trailing",
    "eta=0.5,noise_seed=14,use_clipped_model_output=true",
    "use_clipped_model_output=true,prediction_type=sample", "timestep_spacing=trailing,prediction_type=sample",
    "use_clipped_model_output=true,prediction_type=sample,timestep_spacing=trailing,eta=0.7,noise_seed=17",
    "thresholding=true,dynamic_thresholding_ratio=0.87,sample_max_value=0.5",
    "thresholding=true,dynamic_thresholding_ratio=0.995,sample_max_value=2.0,prediction_type=v_prediction",
    "thresholding=true,dynamic_thresholding_ratio=0.5,sample_max_value=1.5,eta=0.3,noise_seed=15",
    "beta_schedule=scaled_linear,beta_start=0.00085,beta_end=0.012",
    "beta_schedule=squaredcos_cap_v2", "beta_schedule=squaredcos_cap_v2,prediction_type=v_prediction,clip_sample=false",
    "beta_schedule=trained",
    "rescale_betas_zero_snr=true,prediction_type=v_prediction,timestep_spacing=trailing,clip_sample=false",
    "steps_offset=1,n=5", "n=50", "n=1", "n=7,timestep_spacing=linspace", "n=16,timestep_spacing=trailing",
    # n=61 trailing ends at diffusers' stray timestep -1, where the dummy model divides by t + 1 = 0:
    # only the corrected schedule makes a loop (the ddim_ts lines check the quirk itself).
    "n=61,timestep_spacing=trailing,prev_timestep_from_schedule=true",
    "timestep_spacing=linspace,prev_timestep_from_schedule=true",
    "n=3,timestep_spacing=trailing,prev_timestep_from_schedule=true",
    "t_start=8", "t_start=4,eta=1.0,noise_seed=16",
    "eta=1.0,noise=empirical,noise_seed=21", "eta=0.5,noise=bootstrap,noise_seed=22,prediction_type=v_prediction",
]

DPM_TEST = "solver_order=2,lower_order_final=false,final_sigmas_type=sigma_min"
DPM_CASES = [
    DPM_TEST, DPM_TEST + ",prediction_type=v_prediction", DPM_TEST + ",prediction_type=sample",
    DPM_TEST + ",thresholding=true,dynamic_thresholding_ratio=0.87,sample_max_value=0.5",
    DPM_TEST + ",solver_type=heun", DPM_TEST + ",solver_order=1", DPM_TEST + ",t_start=5",
    "", "prediction_type=v_prediction", "solver_type=heun", "solver_order=1",
    "n=20", "n=20,final_sigmas_type=sigma_min", "n=20,final_sigmas_type=sigma_min,euler_at_final=true",
    "n=20,final_sigmas_type=sigma_min,lower_order_final=false",
    "timestep_spacing=leading", "timestep_spacing=leading,steps_offset=1", "timestep_spacing=trailing",
    "n=62,timestep_spacing=trailing", "n=1", "n=2",
    "rescale_betas_zero_snr=true,prediction_type=v_prediction,timestep_spacing=trailing",
    "beta_schedule=squaredcos_cap_v2,lambda_min_clipped=-5.1",
    "beta_schedule=scaled_linear,beta_start=0.00085,beta_end=0.012,thresholding=true,sample_max_value=1.5",
]

KDIFF_CASES = [
    "", "order=1", "sigmas=log_uniform", "sigmas=log_uniform,order=1", "n=25,sigma_min=0.01,sigma_max=10.0,rho=3.0",
    "n=1", "n=2",
]

SCHEDULES = {
    "linear": "", "scaled_linear": "beta_schedule=scaled_linear,beta_start=0.00085,beta_end=0.012",
    "squaredcos_cap_v2": "beta_schedule=squaredcos_cap_v2", "zero_snr": "rescale_betas_zero_snr=true",
    "trained": "beta_schedule=trained", "linear_T37": "num_train_timesteps=37",
    "linear_T1001": "num_train_timesteps=1001,beta_start=0.00085,beta_end=0.012",
    "scaled_linear_T17": "num_train_timesteps=17,beta_schedule=scaled_linear",
    "zero_snr_squaredcos": "beta_schedule=squaredcos_cap_v2,rescale_betas_zero_snr=true",
}

TIMESTEP_COUNTS = sorted(set(range(1, 130)) | {16, 32, 61, 64, 80, 103, 121, 122, 128, 160, 201, 256, 320, 333,
                                                400, 500, 512, 640, 800, 999, 1000})


def lines():
    global TRAINED
    rng = vdt_random.PhiloxStream(99)
    TRAINED = torch.from_numpy(np.sort(rng.uniform_float(1000) * np.float32(0.02) + np.float32(1e-4)).astype(np.float32))
    yield "trained " + hexes(TRAINED)
    for name, text in SCHEDULES.items():
        cfg, _ = parse_config(text, BETA_DEFAULTS)
        betas = make_betas(cfg)
        acp = torch.cumprod(1.0 - betas, dim=0)
        yield f"table {name} {cfg['num_train_timesteps']} betas {hexes(betas)}"
        yield f"table {name} {cfg['num_train_timesteps']} acp {hexes(acp)}"
    for kind in ("cosine", "exp", "laplace"):
        for T in (1000, 50):
            yield f"alpha_bar {kind} {T} {hexes(betas_for_alpha_bar(T, kind=kind))}"
    for spacing in ("leading", "trailing", "linspace"):
        for from_schedule in (0, 1):
            for offset in ((0, 1) if spacing == "leading" else (0,)):
                for n in TIMESTEP_COUNTS:
                    ts = ddim_timesteps(1000, n, spacing, offset, from_schedule)
                    yield f"ddim_ts {spacing} {offset} {from_schedule} {n} : " + " ".join(map(str, ts))
    for sched in ("linear", "squaredcos_cap_v2"):
        for spacing in ("linspace", "leading", "trailing"):
            for lam in ((-math.inf, -5.1) if sched == "squaredcos_cap_v2" else (-math.inf,)):
                for final in ("zero", "sigma_min"):
                    for n in (1, 2, 3, 7, 10, 25, 61, 100, 999):
                        text = f"beta_schedule={sched},timestep_spacing={spacing},final_sigmas_type={final}"
                        cfg, _ = parse_config(text, DPM_DEFAULTS)
                        cfg["lambda_min_clipped"] = lam
                        s = Dpm(cfg, F32)
                        s.set_timesteps(n)
                        yield (f"dpm_ts {sched} {spacing} 0 {h(lam)} {final} {n} : " + " ".join(map(str, s.timesteps))
                               + " | " + hexes(s.sigmas_f32))
    for dtype, tag in ((F32, "f32"), (F64, "f64")):
        for text in DDIM_CASES:
            yield f"ddim {tag} {text or '-'} : {hexes(ddim_loop(text, dtype))}"
        for text in DPM_CASES:
            yield f"dpm {tag} {text or '-'} : {hexes(dpm_loop(text, dtype))}"
        for text in KDIFF_CASES:
            yield f"kdiff {tag} {text or '-'} : {hexes(kdiff_loop(text, dtype))}"
        for n in (1, 2, 10, 40):
            yield f"sigmas karras {tag} {n} 0.002 80.0 : {hexes(karras_sigmas(n, 0.002, 80.0, 7.0, dtype))}"
            yield f"sigmas log_uniform {tag} {n} 0.002 80.0 : {hexes(log_uniform_sigmas(n, 0.002, 80.0, dtype))}"


def self_check():
    """The published expected values of diffusers' tests (reference §1.6, §2.5)."""
    def stats(x):
        return float(x.abs().sum()), float(x.abs().mean())
    checks = [
        (ddim_loop("", F32), 172.0067, 0.223967), (ddim_loop("prediction_type=v_prediction", F32), 52.5302, 0.0684),
        (ddim_loop("set_alpha_to_one=true,beta_start=0.01", F32), 149.8295, 0.1951),
        (ddim_loop("set_alpha_to_one=false,beta_start=0.01", F32), 149.0784, 0.1941),
        (ddim_loop("t_start=8", F32), 354.5418, 0.4616),
    ]
    for x, want_sum, want_mean in checks:
        got_sum, got_mean = stats(x)
        assert abs(got_sum - want_sum) < 1e-2 and abs(got_mean - want_mean) < 1e-3, (got_sum, want_sum)
    for text, want in ((DPM_TEST, 0.3301), (DPM_TEST + ",prediction_type=v_prediction", 0.2251),
                       (DPM_TEST + ",thresholding=true,dynamic_thresholding_ratio=0.87,sample_max_value=0.5", 1.1364)):
        assert abs(stats(dpm_loop(text, F32))[1] - want) < 1e-3, text
    got = stats(dpm_loop(DPM_TEST + ",t_start=5", F32))
    assert abs(got[0] - 318.4111) < 1e-2 and abs(got[1] - 0.4146) < 1e-3, got
    assert list(ddim_timesteps(1000, 5, "leading", 1, 0)) == [801, 601, 401, 201, 1]
    # The Eigen-order Cholesky mirror is a Cholesky factor: LAPACK's within rounding.
    _, cov = noise_mean_cov()
    assert np.allclose(np.array(cholesky(cov)), np.linalg.cholesky(np.array(cov)), rtol=1e-13, atol=1e-15)


def main(argv):
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    with open(argv[1], "w") as out:
        for line in lines():
            out.write(line + "\n")
    self_check()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
