#!/usr/bin/python3
"""Parity data for vdt/nn: torch 1.13 blocks with random weights, their inputs and outputs.

usage: gen_nn_reference.py OUT_DIR

Writes OUT_DIR/<case>.<f32|f64>.safetensors for every case below. Each file holds the module's
state_dict under "m." (the C++ binding names), the inputs ("x", "context", "c", "t", masks)
and the output "y" (and a composite's intermediates "y.<part>"), computed by torch in that
dtype on one thread. Blocks torch has as modules (Linear, LayerNorm, MultiheadAttention,
GELU/SiLU/Mish/ReLU, Conv2d, BatchNorm2d, pooling) are torch's; the rest (RMSNorm, timm's
Attention and Mlp, DiT's TimestepEmbedder, DiTBlock, FinalLayer, the cross-attention DiT block
and the DiT composite) are the mirror's, tools/vdt_torch (DiT: Peebles & Xie 2023, models.py).

For every case with weights it also writes them alone, pre-packed (vdt_torch.export, the panel
layout of include/vdt/nn/gemm.hpp), as OUT_DIR/<case>.packed<NR>.<f32|f64>.safetensors for the
panel widths NR of PANEL_WIDTHS, with metadata {"vdt.layout": "packed", "vdt.panel_width": NR}.
The plain files carry no metadata (torch's layout).
"""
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
    yield "rms_norm", vdt_torch.RMSNorm(D), dict(x=x * 2), lambda m, i: m(i["x"])
    grid = torch.linspace(-8, 8, 257, dtype=torch.float64).reshape(1, 257)
    for name, act in (("relu", nn.ReLU()), ("gelu", nn.GELU()), ("gelu_tanh", nn.GELU(approximate="tanh")),
                      ("silu", nn.SiLU()), ("mish", nn.Mish())):
        yield "act_" + name, act, dict(x=grid * 3), lambda m, i: m(i["x"])
    yield "mlp", vdt_torch.Mlp(D, 4 * D, nn.GELU(approximate="tanh")), dict(x=x), lambda m, i: m(i["x"])
    self_attn = nn.MultiheadAttention(D, HEADS, batch_first=True)
    yield "mha_self", self_attn, dict(x=x), lambda m, i: mha(i["x"], None, m, {})
    yield "mha_causal", self_attn, dict(x=x, attn_mask_bool=causal), \
        lambda m, i: mha(i["x"], None, m, dict(attn_mask=i["attn_mask_bool"]))
    yield "mha_cross", self_attn, dict(x=x, context=ctx), lambda m, i: mha(i["x"], i["context"], m, {})
    yield "mha_cross_masked", self_attn, dict(x=x, context=ctx, key_padding_mask=padding, attn_mask=additive), \
        lambda m, i: mha(i["x"], i["context"], m, dict(key_padding_mask=i["key_padding_mask"][None],
                                                        attn_mask=i["attn_mask"]))
    yield "timm_attention", vdt_torch.Attention(D, HEADS), dict(x=x), lambda m, i: m(i["x"])
    ts = torch.tensor([0.0, 1.0, 17.0, 250.5, 500.0, 999.0], dtype=torch.float64)
    yield "timestep_dit", nn.Identity(), dict(t=ts), lambda m, i: vdt_torch.timestep_embedding(i["t"], 256)
    yield "timestep_dp", nn.Identity(), dict(t=ts), lambda m, i: vdt_torch.timestep_embedding(i["t"], 128, False, 1.0)
    yield "timestep_embedder", vdt_torch.TimestepEmbedder(D), dict(t=ts), lambda m, i: m(i["t"])
    yield "dit_block", vdt_torch.DiTBlock(D, HEADS), dict(x=x, c=c), lambda m, i: m(i["x"], i["c"])
    yield "cross_dit_block", vdt_torch.CrossDiTBlock(D, HEADS), dict(x=x, c=c, context=ctx), \
        lambda m, i: m(i["x"], i["c"], i["context"])
    yield "final_layer", vdt_torch.FinalLayer(D, 2), dict(x=x, c=c), lambda m, i: m(i["x"], i["c"])
    yield "sincos_1d", nn.Identity(), dict(), \
        lambda m, i: torch.from_numpy(vdt_torch.sincos_1d(64, np.arange(50, dtype=np.float64)))
    yield "sincos_2d", nn.Identity(), dict(), lambda m, i: torch.from_numpy(vdt_torch.sincos_2d(64, 7))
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
    count = packed_count = 0
    for name, module, inputs, run in cases(gen):
        vdt_torch.randomise(module, gen)
        for dtype, tag in ((torch.float32, "f32"), (torch.float64, "f64")):
            m = module.to(dtype).eval()
            ins = {k: (v if v.dtype == torch.bool else v.to(dtype)) for k, v in inputs.items()}
            with torch.no_grad():
                y = run(m, ins)
            # (without BatchNorm's num_batches_tracked: not a weight, and a strict bind refuses it)
            weights = {k: v.detach().numpy().copy() for k, v in m.state_dict().items() if not export.is_torch_only(k)}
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
                    packed_count += 1
            if tag == "f32" and name in ("cross_dit_block", "dit_block", "mha_cross"):
                for k in ("x", "c", "context", "y"):  # .npy inputs and output for the vdt_attention example
                    if k in tensors:
                        np.save(os.path.join(out, f"{name}.{k}.npy"), tensors[k])
            count += 1
    print(f"{count} nn reference files and {packed_count} packed weight files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
