"""BEV feature compression (BFC) of include/vdt/bev/compress.hpp in torch: the BEV grid G_t in LSS
layout (C, X, Y) to the planner's BEV tokens [T, d_model], token i * T_w + j = cell (x = i, y = j).

  PoolBfc   AdaptiveAvgPool2d((T_h, T_w)), flatten(2).transpose(1, 2), Linear(C, d)   (proj.*)
            With (T_h, T_w) = (X, Y) the pooling is the identity: one token per cell (the
            planner's BFC off, bev::BfcPool with token_h = nx, token_w = ny).
  ConvBfc   strided Conv2d -> BatchNorm2d (eval) -> ReLU stages, then Linear          (layers.<i>.{conv,bn}.*, proj.*)

bev_pos_embed(d, h, w) is the fixed 2-D sin-cos table of a T_h x T_w token grid (MAE/DiT's
get_2d_sincos_pos_embed generalised to a rectangle), the planner's bev_pos_embed.
"""
import numpy as np
import torch
from torch import nn

from .modules import sincos_1d


class PoolBfc(nn.Module):
    def __init__(self, channels, tokens_hw, d_model):
        super().__init__()
        self.pool = nn.AdaptiveAvgPool2d(tokens_hw)
        self.proj = nn.Linear(channels, d_model)

    def forward(self, grid):  # grid (C, X, Y) -> [T, d_model]
        return self.proj(self.pool(grid[None]).flatten(2).transpose(1, 2))[0]


class Stage(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(cout)


class ConvBfc(nn.Module):
    def __init__(self, channels, widths, d_model):
        super().__init__()
        cins = (channels,) + tuple(widths[:-1])
        self.layers = nn.ModuleList(Stage(a, b) for a, b in zip(cins, widths))
        self.proj = nn.Linear(widths[-1], d_model)

    def forward(self, grid):
        """{"stage<i>": each stage's map, "tokens": [T, d_model]} of grid (C, X, Y)."""
        x, out = grid[None], {}
        for i, s in enumerate(self.layers):
            x = torch.relu(s.bn(s.conv(x)))
            out[f"stage{i}"] = x[0]
        out["tokens"] = self.proj(x.flatten(2).transpose(1, 2))[0]
        return out


def bev_pos_embed(dim, h, w):
    """[h * w, dim] float64: row i * w + j embeds (i, j); the first dim / 2 columns embed the column
    index j, the rest the row index i (MAE's meshgrid(w, h) order; sincos_2d for h = w)."""
    grid = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    grid = np.stack(grid, axis=0).reshape(2, 1, h, w)
    return np.concatenate([sincos_1d(dim // 2, grid[0]), sincos_1d(dim // 2, grid[1])], axis=1)
