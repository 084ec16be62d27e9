#!/usr/bin/python3
"""Parity data for vdt/nn: torch 1.13 blocks with random weights, their inputs and outputs.

usage: gen_nn_reference.py OUT_DIR

Writes OUT_DIR/<case>.<f32|f64>.safetensors for every case below. Each file holds the module's
state_dict under "m." (torch's own names), the inputs ("x", "context", "c", masks) and the
output "y", computed by torch in that dtype on one thread. Blocks torch has as modules
(Linear, LayerNorm, MultiheadAttention, GELU/SiLU/Mish/ReLU) are torch's; the rest (RMSNorm,
timm's Attention and Mlp, DiT's TimestepEmbedder, DiTBlock and FinalLayer, the cross-attention
DiT block) are written here from reference/diffusion-planners-and-dit.md §4 with torch.nn parts.
"""
import math
import os
import sys

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402
import vdt_torch  # noqa: E402
from vdt_torch import export  # noqa: E402

torch.set_num_threads(1)
D, HEADS, TOKENS, COND = 128, 8, 8, 32
# nn::panel_width<S> (two SIMD packets) of SSE/NEON, AVX2 and AVX-512 builds, per dtype.
PANEL_WIDTHS = {"f32": (8, 16, 32), "f64": (4, 8, 16)}


class RMSNorm(nn.Module):
    def __init__(self, d, eps=1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(d))

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class Mlp(nn.Module):  # timm
    def __init__(self, d, hidden, act):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(d, hidden), act, nn.Linear(hidden, d)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):  # timm: packed qkv rows [q | k | v], heads contiguous
    def __init__(self, d, heads):
        super().__init__()
        self.heads, self.qkv, self.proj = heads, nn.Linear(d, 3 * d), nn.Linear(d, d)

    def forward(self, x):
        n, d = x.shape
        hd = d // self.heads
        q, k, v = self.qkv(x).reshape(n, 3, self.heads, hd).permute(1, 2, 0, 3)
        attn = ((q * hd ** -0.5) @ k.transpose(-2, -1)).softmax(-1)
        return self.proj((attn @ v).transpose(0, 1).reshape(n, d))


def sincos_1d(dim, pos):  # MAE / DiT get_1d_sincos_pos_embed_from_grid, in numpy float64
    omega = 1.0 / 10000 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    out = np.einsum("m,d->md", pos.reshape(-1), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def sincos_2d(dim, grid_size):  # MAE / DiT get_2d_sincos_pos_embed: meshgrid(w, h), w first
    grid = np.meshgrid(np.arange(grid_size, dtype=np.float32), np.arange(grid_size, dtype=np.float32))
    grid = np.stack(grid, axis=0).reshape(2, 1, grid_size, grid_size)
    return np.concatenate([sincos_1d(dim // 2, grid[0]), sincos_1d(dim // 2, grid[1])], axis=1)


def modulate(x, shift, scale):
    return x * (1 + scale) + shift


def timestep_embedding(t, dim, flip_sin_to_cos=True, shift=0.0, max_period=10000):
    half = dim // 2
    dtype = torch.float64 if t.dtype == torch.float64 else torch.float32  # DiT: float32 always
    exponent = -math.log(max_period) * torch.arange(0, half, dtype=dtype) / (half - shift)
    args = t[:, None].to(dtype) * torch.exp(exponent)[None]
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    if flip_sin_to_cos:
        emb = torch.cat([emb[:, half:], emb[:, :half]], dim=-1)
    return emb


class TimestepEmbedder(nn.Module):  # DiT
    def __init__(self, hidden, freq=256):
        super().__init__()
        self.freq = freq
        self.mlp = nn.Sequential(nn.Linear(freq, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, t):
        return self.mlp(timestep_embedding(t.to(self.mlp[0].weight.dtype), self.freq).to(self.mlp[0].weight.dtype))


class DiTBlock(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(d, heads)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(d, 4 * d, nn.GELU(approximate="tanh"))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))

    def forward(self, x, c):
        s1, c1, g1, s2, c2, g2 = self.adaLN_modulation(c).chunk(6, dim=-1)
        x = x + g1 * self.attn(modulate(self.norm1(x), s1, c1))
        return x + g2 * self.mlp(modulate(self.norm2(x), s2, c2))


class CrossDiTBlock(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(d, heads)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.cross_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm3 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(d, 4 * d, nn.GELU(approximate="tanh"))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))

    def forward(self, x, c, context):
        s1, c1, g1, s2, c2, g2, s3, c3, g3 = self.adaLN_modulation(c).chunk(9, dim=-1)
        x = x + g1 * self.attn(modulate(self.norm1(x), s1, c1))
        h = modulate(self.norm2(x), s2, c2)
        x = x + g2 * self.cross_attn(h[None], context[None], context[None], need_weights=False)[0][0]
        return x + g3 * self.mlp(modulate(self.norm3(x), s3, c3))


class FinalLayer(nn.Module):
    def __init__(self, d, out):
        super().__init__()
        self.norm_final = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(d, out)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))

    def forward(self, x, c):
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm_final(x), shift, scale))


def randomise(module, gen, std=0.1):
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=torch.float64) * std)
        for name, b in module.named_buffers():  # BatchNorm running statistics
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, generator=gen, dtype=torch.float64) * 0.5)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, generator=gen, dtype=torch.float64) + 0.5)


def mha(x, context, m, masks):
    q = x[None]
    kv = (context if context is not None else x)[None]
    return m(q, kv, kv, need_weights=False, **masks)[0][0]


def cases(gen):
    x = torch.randn(TOKENS, D, generator=gen, dtype=torch.float64)
    ctx = torch.randn(COND, D, generator=gen, dtype=torch.float64)
    c = torch.randn(D, generator=gen, dtype=torch.float64)
    causal = torch.triu(torch.ones(TOKENS, TOKENS, dtype=torch.bool), diagonal=1)
    padding = torch.zeros(COND, dtype=torch.bool)
    padding[5::7] = True
    additive = torch.randn(TOKENS, COND, generator=gen, dtype=torch.float64)

    yield "linear", nn.Linear(D, 2 * D), dict(x=x), lambda m, i: m(i["x"])
    ln = nn.LayerNorm(D)
    yield "layer_norm", ln, dict(x=x * 3 + 1), lambda m, i: m(i["x"])
    yield "layer_norm_plain", nn.LayerNorm(D, elementwise_affine=False, eps=1e-6), dict(x=x * 3 + 1), \
        lambda m, i: m(i["x"])
    yield "rms_norm", RMSNorm(D), dict(x=x * 2), lambda m, i: m(i["x"])
    grid = torch.linspace(-8, 8, 257, dtype=torch.float64).reshape(1, 257)
    for name, act in (("relu", nn.ReLU()), ("gelu", nn.GELU()), ("gelu_tanh", nn.GELU(approximate="tanh")),
                      ("silu", nn.SiLU()), ("mish", nn.Mish())):
        yield "act_" + name, act, dict(x=grid * 3), lambda m, i: m(i["x"])
    yield "mlp", Mlp(D, 4 * D, nn.GELU(approximate="tanh")), dict(x=x), lambda m, i: m(i["x"])
    self_attn = nn.MultiheadAttention(D, HEADS, batch_first=True)
    yield "mha_self", self_attn, dict(x=x), lambda m, i: mha(i["x"], None, m, {})
    yield "mha_causal", self_attn, dict(x=x, attn_mask_bool=causal), \
        lambda m, i: mha(i["x"], None, m, dict(attn_mask=i["attn_mask_bool"]))
    yield "mha_cross", self_attn, dict(x=x, context=ctx), lambda m, i: mha(i["x"], i["context"], m, {})
    yield "mha_cross_masked", self_attn, dict(x=x, context=ctx, key_padding_mask=padding, attn_mask=additive), \
        lambda m, i: mha(i["x"], i["context"], m, dict(key_padding_mask=i["key_padding_mask"][None],
                                                        attn_mask=i["attn_mask"]))
    yield "timm_attention", Attention(D, HEADS), dict(x=x), lambda m, i: m(i["x"])
    ts = torch.tensor([0.0, 1.0, 17.0, 250.5, 500.0, 999.0], dtype=torch.float64)
    yield "timestep_dit", nn.Identity(), dict(t=ts), lambda m, i: timestep_embedding(i["t"], 256)
    yield "timestep_dp", nn.Identity(), dict(t=ts), lambda m, i: timestep_embedding(i["t"], 128, False, 1.0)
    yield "timestep_embedder", TimestepEmbedder(D), dict(t=ts), lambda m, i: m(i["t"])
    yield "dit_block", DiTBlock(D, HEADS), dict(x=x, c=c), lambda m, i: m(i["x"], i["c"])
    yield "cross_dit_block", CrossDiTBlock(D, HEADS), dict(x=x, c=c, context=ctx), \
        lambda m, i: m(i["x"], i["c"], i["context"])
    yield "final_layer", FinalLayer(D, 2), dict(x=x, c=c), lambda m, i: m(i["x"], i["c"])
    yield "sincos_1d", nn.Identity(), dict(), \
        lambda m, i: torch.from_numpy(sincos_1d(64, np.arange(50, dtype=np.float64)))
    yield "sincos_2d", nn.Identity(), dict(), lambda m, i: torch.from_numpy(sincos_2d(64, 7))
    yield "embedding", nn.Embedding(10, D), dict(index=torch.tensor([3.0, 0.0, 9.0, 3.0], dtype=torch.float64)), \
        lambda m, i: m(i["index"].long())
    # Convolution and resampling on one [C x H x W] feature map (torch's NCHW with N = 1).
    fmap = torch.randn(16, 20, 24, generator=gen, dtype=torch.float64)
    yield "conv2d", nn.Conv2d(16, 32, 3, stride=2, padding=1), dict(x=fmap), lambda m, i: m(i["x"][None])[0]
    yield "conv2d_dilated", nn.Conv2d(16, 8, 3, stride=1, padding=2, dilation=2), dict(x=fmap), \
        lambda m, i: m(i["x"][None])[0]
    yield "conv2d_bn", nn.Sequential(nn.Conv2d(16, 32, 3, padding=1), nn.BatchNorm2d(32)), dict(x=fmap), \
        lambda m, i: m(i["x"][None])[0]
    yield "avg_pool", nn.AvgPool2d(3, 2, 1), dict(x=fmap), lambda m, i: m(i["x"][None])[0]
    yield "max_pool", nn.MaxPool2d(3, 2, 1), dict(x=fmap), lambda m, i: m(i["x"][None])[0]
    yield "adaptive_avg_pool", nn.AdaptiveAvgPool2d((5, 7)), dict(x=fmap), lambda m, i: m(i["x"][None])[0]
    for ac in (True, False):
        yield f"upsample_{'ac' if ac else 'hp'}", nn.Identity(), dict(x=fmap), \
            lambda m, i, ac=ac: nn.functional.interpolate(i["x"][None], size=(31, 45), mode="bilinear",
                                                          align_corners=ac)[0]

    # Batched cases (vdt_torch's modules; appended so that the cases above draw the same numbers).
    # Tensor names: inputs "x", "c", "context", "t"; outputs "y" and, for the composite, its
    # intermediates; weights under "m.".
    #   dit_block_batched:              x [3, 8, 128], c [3, 128] -> y [3, 8, 128]
    #   cross_dit_block_batched:        x [3, 8, 128], c [3, 128], context [3, 32, 128] (per item) -> y [3, 8, 128]
    #   cross_dit_block_batched_shared: the same with context [1, 32, 128], shared by the 3 items
    #   final_layer_batched:            x [3, 8, 128], c [3, 128] -> y [3, 8, 2]
    #   dit_model:  vdt_torch.DiT(in_channels 2, tokens 6, hidden 64, heads 4, depth 2, mlp_hidden 256,
    #               out_channels 2, frequency_embedding_size 256, cross_attention True):
    #               x [3, 6, 2], t [3] (one timestep per item), context [3, 10, 64] (per item)
    #               -> y [3, 6, 2], and y.x_embedder [3, 6, 64] (x_embedder(x) + pos_embed),
    #               y.t_embedder [3, 64] (c), y.blocks.0 and y.blocks.1 [3, 6, 64] (after each block)
    #   dit_model_shared_cond: the same weights' names, context [1, 10, 64] shared by the 3 items
    #   dit_model_self: the same config with cross_attention False (DiTBlocks), no context
    B = 3
    xb = torch.randn(B, TOKENS, D, generator=gen, dtype=torch.float64)
    cb = torch.randn(B, D, generator=gen, dtype=torch.float64)
    ctxb = torch.randn(B, COND, D, generator=gen, dtype=torch.float64)
    yield "dit_block_batched", vdt_torch.DiTBlock(D, HEADS), dict(x=xb, c=cb), lambda m, i: m(i["x"], i["c"])
    cross = vdt_torch.CrossDiTBlock(D, HEADS)
    yield "cross_dit_block_batched", cross, dict(x=xb, c=cb, context=ctxb), \
        lambda m, i: m(i["x"], i["c"], i["context"])
    yield "cross_dit_block_batched_shared", cross, dict(x=xb, c=cb, context=ctxb[:1]), \
        lambda m, i: m(i["x"], i["c"], i["context"])
    yield "final_layer_batched", vdt_torch.FinalLayer(D, 2), dict(x=xb, c=cb), lambda m, i: m(i["x"], i["c"])

    def dit_run(m, i):
        trace = {}
        y = m(i["x"], i["t"], i.get("context"), trace=trace)
        return dict(trace, y=y)

    config = dict(in_channels=2, tokens=6, hidden=64, heads=4, depth=2, mlp_hidden=256, out_channels=2,
                  frequency_embedding_size=256)
    xm = torch.randn(B, 6, 2, generator=gen, dtype=torch.float64)
    tm = torch.tensor([3.0, 250.5, 999.0], dtype=torch.float64)
    ctxm = torch.randn(B, 10, 64, generator=gen, dtype=torch.float64)
    model = vdt_torch.DiT(**config, cross_attention=True)
    yield "dit_model", model, dict(x=xm, t=tm, context=ctxm), dit_run
    yield "dit_model_shared_cond", model, dict(x=xm, t=tm, context=ctxm[:1]), dit_run
    yield "dit_model_self", vdt_torch.DiT(**config, cross_attention=False), dict(x=xm, t=tm), dit_run


def to_numpy(v, dtype):
    if v.dtype == torch.bool:
        return v.numpy().astype(np.uint8)
    return v.to(dtype).numpy()


def main(out):
    os.makedirs(out, exist_ok=True)
    gen = torch.Generator().manual_seed(2026)
    count = 0
    for name, module, inputs, run in cases(gen):
        randomise(module, gen)
        for dtype, tag in ((torch.float32, "f32"), (torch.float64, "f64")):
            m = module.to(dtype).eval()
            ins = {k: (v if v.dtype == torch.bool else v.to(dtype)) for k, v in inputs.items()}
            with torch.no_grad():
                y = run(m, ins)
            weights = {k: v.detach().numpy().copy() for k, v in m.state_dict().items()}
            tensors = {"m." + k: v for k, v in weights.items()}
            tensors.update({k: to_numpy(v, dtype) for k, v in ins.items()})
            outputs = y if isinstance(y, dict) else dict(y=y)
            tensors.update({k: v.to(dtype).numpy() for k, v in outputs.items()})
            with open(os.path.join(out, f"{name}.{tag}.safetensors"), "wb") as f:
                f.write(vdt_io.save_safetensors(tensors))
            if weights:  # the weights alone, pre-packed for each panel width a build may have
                packed = export.packed_weights(m)
                for nr in PANEL_WIDTHS[tag]:
                    vdt_io.save_file(os.path.join(out, f"{name}.packed{nr}.{tag}.safetensors"),
                                     {"m." + k: v for k, v in export.pack_state_dict(weights, nr, packed).items()},
                                     export.layout_metadata(nr))
            if tag == "f32" and name in ("cross_dit_block", "dit_block", "mha_cross"):
                for k in ("x", "c", "context", "y"):  # .npy inputs and output for the vdt_attention example
                    if k in tensors:
                        np.save(os.path.join(out, f"{name}.{k}.npy"), tensors[k])
            count += 1
    print(f"{count} nn reference files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
