// vdt/nn/dit.hpp - DiT blocks (Peebles & Xie 2023): adaLN-Zero, a cross-attention variant, and the
// final layer (reference/diffusion-planners-and-dit.md §4).
//
//   modulate(x, shift, scale) = x (1 + scale) + shift
//   DiTBlock: [shift, scale, gate]_msa, [shift, scale, gate]_mlp = adaLN_modulation(c)
//             (SiLU -> Linear(D, 6D), chunked in that order)
//     x += gate_msa * attn(modulate(norm1(x)))
//     x += gate_mlp * mlp(modulate(norm2(x)))
//   CrossDiTBlock: nine chunks, the same pattern three times: self-attention, cross-attention
//     to the condition tokens (through a KvCache, computed once per plan), then the MLP, each with
//     its own residual, norm and modulation.
//   FinalLayer: shift, scale = adaLN_modulation(c); y = linear(modulate(norm_final(x)))
// Norms are LayerNorm(D, elementwise_affine = false, eps = 1e-6), the MLP is timm's Mlp with
// GELU(tanh), the self-attention uses timm's names (attn.qkv, attn.proj) and the
// cross-attention torch.nn.MultiheadAttention's (cross_attn.in_proj_weight, cross_attn.out_proj).
#pragma once

#include <cstddef>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/attention.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

namespace detail {

// chunks [K x D] = Linear(SiLU(c)) for the conditioning vector c [D].
template <class S, int D, int K, class Storage>
Status modulation(const Linear<S, D, K * D, true, Storage>& ada, Span<const S> c, Span<S> chunks, Workspace<S>& ws) noexcept {
  VDT_TRY(check_extents(c.size(), 1, D, "conditioning vector"));
  ScopedMark<S> scope(ws);
  Span<S> act;
  VDT_TRY(ws.take(D, act, "adaLN input"));
  for (std::size_t i = 0; i < static_cast<std::size_t>(D); ++i) act[i] = c[i];
  activate(Activation::silu, act);
  return ada.forward(Span<const S>(act), 1, chunks, ws);
}

// out = norm(x) * (1 + scale) + shift, row by row.
template <class S, int D>
Status norm_modulate(const LayerNorm<S, D, false>& norm, Span<const S> x, std::size_t rows, const S* shift,
                     const S* scale, Span<S> out) noexcept {
  VDT_TRY(norm.forward(x, rows, out));
  for (std::size_t r = 0; r < rows; ++r) {
    S* o = out.data() + r * static_cast<std::size_t>(D);
    for (int i = 0; i < D; ++i) o[i] = o[i] * (S(1) + scale[i]) + shift[i];
  }
  return {};
}

// x += gate * y, row by row.
template <class S, int D>
void gated_residual(Span<S> x, std::size_t rows, const S* gate, Span<const S> y) noexcept {
  for (std::size_t r = 0; r < rows; ++r) {
    for (int i = 0; i < D; ++i) x[r * D + static_cast<std::size_t>(i)] += gate[i] * y[r * D + static_cast<std::size_t>(i)];
  }
}

// One residual branch: x += gate * branch(modulate(norm(x), shift, scale)), with the chunk's
// [shift | scale | gate] at chunk[0 .. 3D) and h, y as scratch.
template <class S, int D, class Branch>
Status modulated_branch(const LayerNorm<S, D, false>& norm, Span<S> x, std::size_t rows, const S* chunk, Span<S> h,
                        Span<S> y, Branch&& branch) noexcept {
  VDT_TRY(norm_modulate(norm, Span<const S>(x), rows, chunk, chunk + D, h));
  VDT_TRY(branch(Span<const S>(h), y));
  gated_residual<S, D>(x, rows, chunk + 2 * D, Span<const S>(y));
  return {};
}

// A block's scratch: the K adaLN chunks of c, the modulated tokens h and a branch's output y.
template <class S>
struct BlockScratch {
  Span<S> mod, h, y;
};

// What every adaLN block checks first, root causes before derived ones: x [rows x D] (zero rows
// by name), c [D], then NaN or infinity in either (which the attention would otherwise report as
// scores hidden by the masks).
template <class S, int D>
Status check_block_input(Span<const S> x, std::size_t rows, Span<const S> c, const char* what) noexcept {
  VDT_TRY(check_rows(x.size(), rows, D, what));
  VDT_TRY(check_extents(c.size(), 1, D, "conditioning vector"));
  VDT_TRY(check_finite(x, what, D));
  return check_finite(c, "conditioning vector");
}

// Then: take the block's scratch and compute the chunks.
template <class S, int D, int K, class Storage>
Status block_prologue(const Linear<S, D, K * D, true, Storage>& ada, std::size_t rows, Span<const S> c, Workspace<S>& ws,
                      BlockScratch<S>& out) noexcept {
  VDT_TRY(ws.take(static_cast<std::size_t>(K) * D, out.mod, "adaLN chunks"));
  VDT_TRY(ws.take(rows, D, out.h, "modulated tokens"));
  VDT_TRY(ws.take(rows, D, out.y, "branch output"));
  return modulation<S, D, K>(ada, c, out.mod, ws);
}

template <class S, int D>
LayerNorm<S, D, false> dit_norm() noexcept {
  LayerNorm<S, D, false> n;
  n.eps = S(1e-6);
  return n;
}

}  // namespace detail

// Storage (nn/params.hpp) applies to every weight of the block; the norms hold none.
template <class S, int D, int Heads, int MlpHidden = 4 * D, class Storage = Owned>
struct DiTBlock {
  using storage = Storage;
  LayerNorm<S, D, false> norm1 = detail::dit_norm<S, D>();
  MultiheadAttention<S, D, Heads, AttentionNames::timm, Storage> attn;
  LayerNorm<S, D, false> norm2 = detail::dit_norm<S, D>();
  Mlp<S, D, MlpHidden, D, Storage> mlp{{}, {}, Activation::gelu_tanh};
  Linear<S, D, 6 * D, true, Storage> adaLN_modulation;  // state_dict "adaLN_modulation.1" (index 0 is the SiLU)

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(attn.visit_weights(prefixed(f, "attn.")));
    VDT_TRY(mlp.visit_weights(prefixed(f, "mlp.")));
    return adaLN_modulation.visit_weights(prefixed(f, "adaLN_modulation.1."));
  }
  // After writing Owned weight arrays directly (visit_weights does this itself).
  void pack() noexcept {
    attn.pack();
    mlp.pack();
    adaLN_modulation.pack();
  }

  static constexpr std::size_t workspace_size(std::size_t rows) noexcept {
    const auto d = static_cast<std::size_t>(D);
    return workspace_sum(aligned_count<S>(6 * d), mul_sat<std::size_t>(2, aligned_count<S>(rows, d)),
                         MultiheadAttention<S, D, Heads>::workspace_size(rows, rows),
                         Mlp<S, D, MlpHidden>::workspace_size(rows), aligned_count<S>(d));
  }

  // x [rows x D] in place, conditioned on c [D].
  Status forward(Span<S> x, std::size_t rows, Span<const S> c, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, rows, c, "DiTBlock input")));
    VDT_TRY(attn.check_masks(masks, rows, rows));
    ScopedMark<S> scope(ws);
    detail::BlockScratch<S> t;
    VDT_TRY((detail::block_prologue<S, D, 6>(adaLN_modulation, rows, c, ws, t)));
    const S* m = t.mod.data();
    const Span<S> h = t.h, y = t.y;
    VDT_TRY(detail::modulated_branch(norm1, x, rows, m, h, y, [&](Span<const S> in, Span<S> out) {
      return attn.forward(in, rows, out, ws, masks);
    }));
    VDT_TRY(detail::modulated_branch(norm2, x, rows, m + 3 * D, h, y, [&](Span<const S> in, Span<S> out) {
      return mlp.forward(in, rows, out, ws);
    }));
    return {};
  }
};

template <class S, int D, int Heads, int MlpHidden = 4 * D, class Storage = Owned>
struct CrossDiTBlock {
  using storage = Storage;
  LayerNorm<S, D, false> norm1 = detail::dit_norm<S, D>();
  MultiheadAttention<S, D, Heads, AttentionNames::timm, Storage> attn;
  LayerNorm<S, D, false> norm2 = detail::dit_norm<S, D>();
  MultiheadAttention<S, D, Heads, AttentionNames::torch_mha, Storage> cross_attn;
  LayerNorm<S, D, false> norm3 = detail::dit_norm<S, D>();
  Mlp<S, D, MlpHidden, D, Storage> mlp{{}, {}, Activation::gelu_tanh};
  Linear<S, D, 9 * D, true, Storage> adaLN_modulation;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(attn.visit_weights(prefixed(f, "attn.")));
    VDT_TRY(cross_attn.visit_weights(prefixed(f, "cross_attn.")));
    VDT_TRY(mlp.visit_weights(prefixed(f, "mlp.")));
    return adaLN_modulation.visit_weights(prefixed(f, "adaLN_modulation.1."));
  }
  void pack() noexcept {
    attn.pack();
    cross_attn.pack();
    mlp.pack();
    adaLN_modulation.pack();
  }

  static constexpr std::size_t kv_cache_size(std::size_t cond_tokens) noexcept {
    return MultiheadAttention<S, D, Heads>::kv_cache_size(cond_tokens);
  }
  static constexpr std::size_t workspace_size(std::size_t rows, std::size_t cond_tokens) noexcept {
    const auto d = static_cast<std::size_t>(D);
    return workspace_sum(aligned_count<S>(9 * d), mul_sat<std::size_t>(2, aligned_count<S>(rows, d)),
                         MultiheadAttention<S, D, Heads>::workspace_size(rows, rows > cond_tokens ? rows : cond_tokens),
                         Mlp<S, D, MlpHidden>::workspace_size(rows), aligned_count<S>(d));
  }

  // The condition tokens' keys and values, once per plan.
  Status precompute(Span<const S> cond, std::size_t cond_tokens, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    return cross_attn.precompute_kv(cond, cond_tokens, cache, ws);
  }

  Status forward(Span<S> x, std::size_t rows, Span<const S> c, const KvCache<S>& cond, Workspace<S>& ws,
                 const AttentionMasks<S>& self_masks = {}, const AttentionMasks<S>& cross_masks = {}) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, rows, c, "CrossDiTBlock input")));
    VDT_TRY(attn.check_masks(self_masks, rows, rows));
    VDT_TRY(cross_attn.check_cache(cond));
    VDT_TRY(cross_attn.check_masks(cross_masks, rows, cond.keys));
    ScopedMark<S> scope(ws);
    detail::BlockScratch<S> t;
    VDT_TRY((detail::block_prologue<S, D, 9>(adaLN_modulation, rows, c, ws, t)));
    const S* m = t.mod.data();
    const Span<S> h = t.h, y = t.y;
    VDT_TRY(detail::modulated_branch(norm1, x, rows, m, h, y, [&](Span<const S> in, Span<S> out) {
      return attn.forward(in, rows, out, ws, self_masks);
    }));
    VDT_TRY(detail::modulated_branch(norm2, x, rows, m + 3 * D, h, y, [&](Span<const S> in, Span<S> out) {
      return cross_attn.forward_cached(in, rows, cond, out, ws, cross_masks);
    }));
    VDT_TRY(detail::modulated_branch(norm3, x, rows, m + 6 * D, h, y, [&](Span<const S> in, Span<S> out) {
      return mlp.forward(in, rows, out, ws);
    }));
    return {};
  }
};

template <class S, int D, int Out, class Storage = Owned>
struct FinalLayer {
  using storage = Storage;
  LayerNorm<S, D, false> norm_final = detail::dit_norm<S, D>();
  Linear<S, D, Out, true, Storage> linear;
  Linear<S, D, 2 * D, true, Storage> adaLN_modulation;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(linear.visit_weights(prefixed(f, "linear.")));
    return adaLN_modulation.visit_weights(prefixed(f, "adaLN_modulation.1."));
  }
  void pack() noexcept {
    linear.pack();
    adaLN_modulation.pack();
  }
  static constexpr std::size_t workspace_size(std::size_t rows) noexcept {
    const auto d = static_cast<std::size_t>(D);
    return workspace_sum(aligned_count<S>(2 * d), aligned_count<S>(rows, d), aligned_count<S>(d),
                         gemm_workspace_size<S>());
  }
  // y [rows x Out] from x [rows x D] and c [D].
  Status forward(Span<const S> x, std::size_t rows, Span<const S> c, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, rows, c, "FinalLayer input")));
    VDT_TRY(check_extents(y.size(), rows, Out, "FinalLayer output"));
    ScopedMark<S> scope(ws);
    Span<S> mod, h;
    VDT_TRY(ws.take(2 * D, mod, "adaLN chunks"));
    VDT_TRY(ws.take(rows, D, h, "FinalLayer modulated tokens"));
    VDT_TRY((detail::modulation<S, D, 2>(adaLN_modulation, c, mod, ws)));
    VDT_TRY(detail::norm_modulate(norm_final, x, rows, mod.data(), mod.data() + D, h));
    return linear.forward(Span<const S>(h), rows, y, ws);
  }
};

}  // namespace vdt::nn
