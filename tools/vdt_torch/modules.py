"""Batched torch.nn counterparts of the vdt/nn blocks, under the C++ binding names.

Every block takes x [..., T, D]: one item [T, D] or a batch [B, T, D]. The conditioning vector c
is [D] for one item or [B, D], one per item; the condition tokens of CrossDiTBlock are [Nc, D]
for one item, [B, Nc, D] per item, or [1, Nc, D] shared by the whole batch. Attention never
crosses items. The state_dict names are the ones each C++ module's visit_weights binds
(docs/nn.md): timm's for Mlp (fc1, fc2) and Attention (qkv, proj), torch.nn.MultiheadAttention's
for cross-attention (in_proj_weight, in_proj_bias, out_proj), DiT's for the blocks
(adaLN_modulation.1 is the Linear after the SiLU) and for TimestepEmbedder (mlp.0, mlp.2).

The formulas are the ones of DiT (Peebles & Xie 2023, "Scalable Diffusion Models with
Transformers", facebookresearch/DiT models.py) and timm's vision_transformer.py, written here
with torch.nn parts.
"""
import math

import numpy as np
import torch
from torch import nn


def _dit_norm(d):
    return nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)


def _gelu_tanh():
    return nn.GELU(approximate="tanh")


class RMSNorm(nn.Module):
    """x / sqrt(mean(x^2) + eps) * weight over the last dimension (vdt::nn::RMSNorm)."""

    def __init__(self, d, eps=1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(d))

    def forward(self, x):
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class Mlp(nn.Module):
    """timm's Mlp: fc2(act(fc1(x))). The DiT blocks use GELU(tanh); timm's default is GELU."""

    def __init__(self, d, hidden, act=None, out=None):
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.act = act if act is not None else nn.GELU()
        self.fc2 = nn.Linear(hidden, out if out is not None else d)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


def _mask_bias(attn_mask, key_padding_mask, like):
    """torch's mask conventions as an additive bias for scores [..., H, n, keys]: a float
    attn_mask [n, keys] is added, a bool one hides the keys where it is true, and so does
    key_padding_mask [keys] or [B, keys] (true = ignore that key)."""
    bias = torch.zeros((), dtype=like.dtype)
    if attn_mask is not None:
        bias = bias + (torch.zeros_like(attn_mask, dtype=like.dtype).masked_fill(attn_mask, float("-inf"))
                       if attn_mask.dtype == torch.bool else attn_mask.to(like.dtype))
    if key_padding_mask is not None:
        pad = torch.zeros_like(key_padding_mask, dtype=like.dtype).masked_fill(key_padding_mask, float("-inf"))
        bias = bias + (pad[:, None, None, :] if pad.dim() == 2 else pad)
    return bias


class Attention(nn.Module):
    """timm's self-attention: qkv rows [W_q; W_k; W_v], heads contiguous in each, then proj.
    Optional masks as torch.nn.MultiheadAttention takes them (vdt::nn::AttentionMasks)."""

    def __init__(self, d, heads):
        super().__init__()
        self.heads, self.qkv, self.proj = heads, nn.Linear(d, 3 * d), nn.Linear(d, d)

    def forward(self, x, attn_mask=None, key_padding_mask=None):  # x [..., n, d]
        *lead, n, d = x.shape
        hd = d // self.heads
        # [..., n, 3, H, hd] -> [3, ..., H, n, hd]
        q, k, v = self.qkv(x).reshape(*lead, n, 3, self.heads, hd).movedim(-3, 0).transpose(-3, -2)
        scores = (q * hd ** -0.5) @ k.transpose(-2, -1)
        if attn_mask is not None or key_padding_mask is not None:
            scores = scores + _mask_bias(attn_mask, key_padding_mask, scores)
        attn = scores.softmax(-1)
        return self.proj((attn @ v).transpose(-3, -2).reshape(*lead, n, d))


def modulate(x, shift, scale):
    """DiT's modulate: x (1 + scale) + shift (shift, scale broadcast over the tokens)."""
    return x * (1 + scale) + shift


def timestep_embedding(t, dim, flip_sin_to_cos=True, shift=0.0, max_period=10000):
    """diffusers' get_timestep_embedding, computed as vdt::nn::timestep_embedding does.

    t [N] -> [N, dim]: freq_i = exp(-log(max_period) i / (half - shift)), emb = [sin(t freq),
    cos(t freq)], [cos, sin] with flip_sin_to_cos (DiT: flip, shift 0), a zero column for odd dim.
    In t's dtype when t is float64 (DiT itself always uses float32), so float64 parity data
    follows the C++ double path.
    """
    half = dim // 2
    dtype = torch.float64 if t.dtype == torch.float64 else torch.float32
    exponent = -math.log(max_period) * torch.arange(0, half, dtype=dtype) / (half - shift)
    args = t[:, None].to(dtype) * torch.exp(exponent)[None]
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    if flip_sin_to_cos:
        emb = torch.cat([emb[:, half:], emb[:, :half]], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


def sincos_1d(dim, pos):
    """MAE/DiT get_1d_sincos_pos_embed_from_grid in numpy float64: [len(pos), dim]."""
    omega = 1.0 / 10000 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    out = np.einsum("m,d->md", np.asarray(pos).reshape(-1), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def sincos_2d(dim, grid_size):
    """MAE/DiT get_2d_sincos_pos_embed: meshgrid(w, h), the column index w first."""
    grid = np.meshgrid(np.arange(grid_size, dtype=np.float32), np.arange(grid_size, dtype=np.float32))
    grid = np.stack(grid, axis=0).reshape(2, 1, grid_size, grid_size)
    return np.concatenate([sincos_1d(dim // 2, grid[0]), sincos_1d(dim // 2, grid[1])], axis=1)


class TimestepEmbedder(nn.Module):
    """DiT's TimestepEmbedder: t [N] -> mlp(timestep_embedding(t, F)) [N, hidden]."""

    def __init__(self, hidden, frequency_embedding_size=256, max_period=10000):
        super().__init__()
        self.freq, self.max_period = frequency_embedding_size, max_period
        self.mlp = nn.Sequential(nn.Linear(frequency_embedding_size, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, t):
        dtype = self.mlp[0].weight.dtype
        return self.mlp(timestep_embedding(t.to(dtype), self.freq, max_period=self.max_period).to(dtype))


def _chunks(ada, c, k):
    """The k adaLN chunks of c [D] or [B, D], each [1, D] or [B, 1, D] to broadcast over tokens."""
    return ada(c).unsqueeze(-2).chunk(k, dim=-1)


class DiTBlock(nn.Module):
    """DiT's adaLN-Zero block: x += gate * attn(modulate(norm1(x))); x += gate * mlp(modulate(norm2(x)))."""

    def __init__(self, d, heads, mlp_hidden=None):
        super().__init__()
        self.norm1 = _dit_norm(d)
        self.attn = Attention(d, heads)
        self.norm2 = _dit_norm(d)
        self.mlp = Mlp(d, mlp_hidden or 4 * d, _gelu_tanh())
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))

    def forward(self, x, c, cond=None, self_mask=None, cond_padding_mask=None):
        """cond and cond_padding_mask are ignored: the composite passes them to every block."""
        s1, c1, g1, s2, c2, g2 = _chunks(self.adaLN_modulation, c, 6)
        x = x + g1 * self.attn(modulate(self.norm1(x), s1, c1), self_mask)
        return x + g2 * self.mlp(modulate(self.norm2(x), s2, c2))


class CrossDiTBlock(nn.Module):
    """DiTBlock with a cross-attention branch to condition tokens between attention and MLP."""

    def __init__(self, d, heads, mlp_hidden=None):
        super().__init__()
        self.norm1 = _dit_norm(d)
        self.attn = Attention(d, heads)
        self.norm2 = _dit_norm(d)
        self.cross_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm3 = _dit_norm(d)
        self.mlp = Mlp(d, mlp_hidden or 4 * d, _gelu_tanh())
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))

    def cross(self, h, cond, cond_padding_mask=None):
        """MultiheadAttention of h [T, D] / [B, T, D] on cond [Nc, D] / [B or 1, Nc, D];
        cond_padding_mask [Nc] / [B or 1, Nc], true = ignore that condition token."""
        pad = cond_padding_mask
        if h.dim() == 2:
            pad = pad[None] if pad is not None else None
            return self.cross_attn(h[None], cond[None], cond[None], key_padding_mask=pad, need_weights=False)[0][0]
        if cond.shape[0] != h.shape[0]:  # one set of condition tokens shared by every item
            cond = cond.expand(h.shape[0], -1, -1)
        if pad is not None and pad.shape[0] != h.shape[0]:
            pad = pad.expand(h.shape[0], -1)
        return self.cross_attn(h, cond, cond, key_padding_mask=pad, need_weights=False)[0]

    def forward(self, x, c, cond, self_mask=None, cond_padding_mask=None):
        s1, c1, g1, s2, c2, g2, s3, c3, g3 = _chunks(self.adaLN_modulation, c, 9)
        x = x + g1 * self.attn(modulate(self.norm1(x), s1, c1), self_mask)
        x = x + g2 * self.cross(modulate(self.norm2(x), s2, c2), cond, cond_padding_mask)
        return x + g3 * self.mlp(modulate(self.norm3(x), s3, c3))


class FinalLayer(nn.Module):
    """DiT's FinalLayer: linear(modulate(norm_final(x), shift, scale))."""

    def __init__(self, d, out):
        super().__init__()
        self.norm_final = _dit_norm(d)
        self.linear = nn.Linear(d, out)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))

    def forward(self, x, c):
        shift, scale = _chunks(self.adaLN_modulation, c, 2)
        return self.linear(modulate(self.norm_final(x), shift, scale))


class DiT(nn.Module):
    """The composite of vdt::nn::DiT<Config>: a token DiT with optional cross-attention.

    forward(x [B, T, in_channels], t [B], cond [B or 1, Nc, hidden] or None) -> [B, T, out_channels]:
      h = x_embedder(x) + pos_embed[:, :T];  c = t_embedder(t)
      h = block(h, c, cond) for each block;   return final_layer(h, c)
    pos_embed [1, tokens, hidden] starts as DiT's 1-D sin-cos table of positions 0 .. tokens-1
    and, as in DiT, is not trained (requires_grad False; it is still a bound weight). The other
    weights start as DiT's initialize_weights sets them (adaLN-Zero: the adaLN and final Linears
    are zero, so a fresh model outputs zeros); vdt_torch.randomise gives test weights.
    """

    def __init__(self, in_channels, tokens, hidden, heads, depth, mlp_hidden, out_channels,
                 frequency_embedding_size=256, cross_attention=True, timestep_embedder=True):
        super().__init__()
        self.tokens, self.hidden, self.cross_attention = tokens, hidden, cross_attention
        self.x_embedder = nn.Linear(in_channels, hidden)
        pos = torch.from_numpy(sincos_1d(hidden, np.arange(tokens, dtype=np.float64))).float()[None]
        self.pos_embed = nn.Parameter(pos, requires_grad=False)
        # timestep_embedder False (the planner's TSE off): no t_embedder weights, c = c_extra or 0.
        self.t_embedder = TimestepEmbedder(hidden, frequency_embedding_size) if timestep_embedder else None
        block = CrossDiTBlock if cross_attention else DiTBlock
        self.blocks = nn.ModuleList(block(hidden, heads, mlp_hidden) for _ in range(depth))
        self.final_layer = FinalLayer(hidden, out_channels)
        self.initialize_weights()

    def initialize_weights(self):
        """DiT's initialize_weights: xavier-uniform Linears, zero biases, N(0, 0.02) timestep MLP,
        zero adaLN modulations and final linear (adaLN-Zero)."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.MultiheadAttention):
                nn.init.xavier_uniform_(m.in_proj_weight)
                nn.init.zeros_(m.in_proj_bias)
        if self.t_embedder is not None:
            nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
            nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        for blk in list(self.blocks) + [self.final_layer]:
            nn.init.zeros_(blk.adaLN_modulation[-1].weight)
            nn.init.zeros_(blk.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final_layer.linear.weight)
        nn.init.zeros_(self.final_layer.linear.bias)

    def forward(self, x, t, cond=None, self_mask=None, cond_padding_mask=None, trace=None, c_extra=None):
        """self_mask [T, T] (bool: true = hidden, or additive) for every block's self-attention,
        cond_padding_mask [B or 1, Nc] (true = ignore that condition token) for its cross-attention.
        trace, when a dict, receives the intermediate outputs under the parity files' names
        ("y.x_embedder", "y.t_embedder", "y.blocks.<i>"). c_extra [B or 1, hidden], when given, is
        added to the adaLN condition: c = t_embedder(t) + c_extra (the planner's CAF-off condition);
        without a t_embedder c = c_extra, or zeros when c_extra is None too (t is then ignored)."""
        if x.shape[-2] > self.tokens:
            raise ValueError(f"DiT: {x.shape[-2]} tokens > the {self.tokens} of pos_embed")
        if self.cross_attention and cond is None:
            raise ValueError("DiT: cross-attention blocks need cond [B or 1, Nc, hidden]")
        h = self.x_embedder(x) + self.pos_embed[:, :x.shape[-2]]
        if self.t_embedder is not None:
            c = self.t_embedder(t)
            if c_extra is not None:
                c = c + c_extra
        else:
            c = c_extra if c_extra is not None else h.new_zeros(*x.shape[:-2], self.hidden)
        if trace is not None:
            trace["y.x_embedder"], trace["y.t_embedder"] = h, c
        for i, blk in enumerate(self.blocks):
            h = blk(h, c, cond, self_mask, cond_padding_mask)
            if trace is not None:
                trace[f"y.blocks.{i}"] = h
        return self.final_layer(h, c)


def randomise(module, gen, std=0.1):
    """Every parameter ~ N(0, std^2) from gen (drawn in float64, in parameters() order);
    BatchNorm running means ~ N(0, 0.25), running variances ~ U[0.5, 1.5). Test weights."""
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=torch.float64) * std)
        for name, b in module.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, generator=gen, dtype=torch.float64) * 0.5)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, generator=gen, dtype=torch.float64) + 0.5)
    return module
