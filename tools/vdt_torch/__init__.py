"""vdt_torch: a PyTorch mirror of vdt/nn, for parity data, training and weight export.

Batched torch.nn modules whose state_dict names are the names the C++ modules bind
(visit_weights in include/vdt/nn/), and an exporter to safetensors in torch's layout or
pre-packed in the panel layout of include/vdt/nn/gemm.hpp. Run with Debian's /usr/bin/python3
(torch 1.13, numpy); from outside tools/:

    import sys; sys.path.insert(0, "tools")
    import torch, vdt_torch
    model = vdt_torch.DiT(in_channels=2, tokens=6, hidden=64, heads=4, depth=2, mlp_hidden=256,
                          out_channels=2)
    y = model(torch.randn(3, 6, 2), torch.tensor([1.0, 50.0, 999.0]), torch.randn(3, 10, 64))
    vdt_torch.export.save_state_dict("dit.safetensors", model.state_dict())              # torch layout
    vdt_torch.export.save_state_dict("dit.packed16.safetensors", model.state_dict(),
                                     panel_width=16, module=model)                       # pre-packed

The planner policy of include/vdt/planner (issue 16) is vdt_torch.planner (Policy, PlannerConfig,
PolicyOptions, PlanModule for TorchScript), with vdt_torch.bev (BFC) and vdt_torch.schedulers (the
EI and DDIM arithmetic of vdt/diffusion) under it.

The command line is tools/export_weights.py (the same as `python3 -m vdt_torch` from tools/).
"""
from .modules import (Attention, CrossDiTBlock, DiT, DiTBlock, FinalLayer, Mlp, RMSNorm, TimestepEmbedder,
                      modulate, randomise, sincos_1d, sincos_2d, timestep_embedding)
from . import export, vlm  # vlm: the context encoder of vdt/vlm (docs/vlm.md)
from . import bev, planner, schedulers  # the planner policy of vdt/planner (docs/planner.md)

__all__ = ["Attention", "CrossDiTBlock", "DiT", "DiTBlock", "FinalLayer", "Mlp", "RMSNorm", "TimestepEmbedder",
           "modulate", "randomise", "sincos_1d", "sincos_2d", "timestep_embedding", "export", "vlm", "bev", "planner",
           "schedulers"]
