// vdt/nn/dit.hpp - DiT blocks (Peebles & Xie 2023, "Scalable Diffusion Models with Transformers",
// section 3.2; facebookresearch/DiT models.py DiTBlock and FinalLayer): adaLN-Zero, a
// cross-attention variant, and the final layer (docs/nn.md).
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
//
// Batches (nn/batch.hpp): x [items x rows x D], c [items x D] (one conditioning vector per item).
// The adaLN products, norms, projections and MLP run on every item's rows at once; each item's
// attention stays within the item, and the cross-attention reads one KvCache per item or one
// shared by every item (K samples of one scene).
//
// Precomputed modulation: modulate(c, items, chunks, ws) is the adaLN product alone, and
// forward(x, b, Modulation{chunks, stride}, ...) runs the block on chunks computed earlier (a
// planner whose c depends only on the timestep computes them once per step, not once per call).
// stride 0: every item reads the one row of chunks; stride K*D: item i reads row i. forward(c)
// is exactly the product followed by that forward, bit for bit.
// forward(prechecked, x, b, Modulation, ...) is that forward for a caller that checked x and the
// chunks for NaN and infinity itself (once per plan): the same result, without the scans.
#pragma once

#include <cstddef>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/attention.hpp"
#include "vdt/nn/batch.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// A block's adaLN chunks, computed by its modulate(): one row [K*D] shared by every item of the
// batch (stride 0), or one row per item [items x K*D] (stride K*D).
template <class S>
struct Modulation {
  Span<const S> chunks;
  std::size_t stride = 0;
};

namespace detail {

// What forward(Modulation) checks about the chunks, after x's extents: the stride, then the
// chunks' extents (1 or items rows of K*D), then (unless Prechecked) NaN or infinity in them.
template <class S, int D, int K>
Status check_modulation_extents(Modulation<S> m, std::size_t items, const char* what) noexcept {
  constexpr std::size_t row = static_cast<std::size_t>(K) * D;
  if (m.stride != 0 && m.stride != row) {
    return Status(Errc::invalid_argument, what, ": the stride is ", m.stride,
                  ", expected 0 (one row shared by every item) or ", row, " (one row per item)");
  }
  return check_extents(m.chunks.size(), m.stride == 0 ? 1 : items, row, what);
}
template <class S, int D, int K>
Status check_modulation(Modulation<S> m, std::size_t items, const char* what) noexcept {
  VDT_TRY((check_modulation_extents<S, D, K>(m, items, what)));
  return check_finite(m.chunks, what, static_cast<std::size_t>(K) * D);
}

// What modulate() checks: c [items x D] (items > 0, finite) and chunks [items x K*D].
template <class S, int D, int K>
Status check_modulate(Span<const S> c, std::size_t items, Span<S> chunks, const char* what) noexcept {
  if (items == 0) return Status(Errc::invalid_argument, "conditioning vector has zero items");
  VDT_TRY(check_extents(c.size(), items, D, "conditioning vector"));
  VDT_TRY(check_extents(chunks.size(), items, static_cast<std::size_t>(K) * D, what));
  return check_finite(c, "conditioning vector", items > 1 ? static_cast<std::size_t>(D) : 0);
}

// chunks [items x K*D] = Linear(SiLU(c)) for the conditioning vectors c [items x D]: one product
// for the whole batch.
template <class S, int D, int K, class Storage>
Status modulation(const Linear<S, D, K * D, true, Storage>& ada, Span<const S> c, std::size_t items, Span<S> chunks,
                  Workspace<S>& ws) noexcept {
  VDT_TRY(check_extents(c.size(), items, D, "conditioning vector"));
  ScopedMark<S> scope(ws);
  Span<S> act;
  VDT_TRY(ws.take(items, D, act, "adaLN input"));
  for (std::size_t i = 0; i < act.size(); ++i) act[i] = c[i];
  activate(Activation::silu, act);
  return ada.forward(Span<const S>(act), items, chunks, ws);
}
// Its workspace: SiLU(c), then the product.
template <class S, int D, int K>
constexpr std::size_t modulation_workspace_size(std::size_t items) noexcept {
  return workspace_sum(aligned_count<S>(items, static_cast<std::size_t>(D)), linear_workspace_size<S, D, K * D>(items));
}

// timm's Mlp's forward (layers.hpp): its hidden activations, then fc1 or fc2.
template <class S, int D, int H, int Out>
constexpr std::size_t mlp_workspace_size(std::size_t rows) noexcept {
  return Mlp<S, D, H, Out>::workspace_size(rows);
}

// out = norm(x) * (1 + scale) + shift for each item's rows, with item i's shift and scale at
// shift + i * stride and scale + i * stride.
template <class S, int D>
Status norm_modulate(const LayerNorm<S, D, false>& norm, Span<const S> x, Batch b, const S* shift, const S* scale,
                     std::size_t stride, Span<S> out) noexcept {
  VDT_TRY(norm.forward(x, b.tokens(), out));
  for (std::size_t item = 0; item < b.items; ++item) {
    const S* sh = shift + item * stride;
    const S* sc = scale + item * stride;
    for (std::size_t r = 0; r < b.rows; ++r) {
      S* o = out.data() + (item * b.rows + r) * static_cast<std::size_t>(D);
      for (int i = 0; i < D; ++i) o[i] = o[i] * (S(1) + sc[i]) + sh[i];
    }
  }
  return {};
}

// x += gate * y for each item's rows, item i's gate at gate + i * stride.
template <class S, int D>
void gated_residual(Span<S> x, Batch b, const S* gate, std::size_t stride, Span<const S> y) noexcept {
  for (std::size_t item = 0; item < b.items; ++item) {
    const S* g = gate + item * stride;
    for (std::size_t r = item * b.rows; r < (item + 1) * b.rows; ++r) {
      for (int i = 0; i < D; ++i) x[r * D + static_cast<std::size_t>(i)] += g[i] * y[r * D + static_cast<std::size_t>(i)];
    }
  }
}

// One residual branch: x += gate * branch(modulate(norm(x), shift, scale)), with each item's
// chunk [shift | scale | gate] at chunk[i * stride + (0 .. 3D)] and h, y as scratch.
template <class S, int D, class Branch>
Status modulated_branch(const LayerNorm<S, D, false>& norm, Span<S> x, Batch b, const S* chunk, std::size_t stride,
                        Span<S> h, Span<S> y, Branch&& branch) noexcept {
  VDT_TRY(norm_modulate(norm, Span<const S>(x), b, chunk, chunk + D, stride, h));
  VDT_TRY(branch(Span<const S>(h), y));
  gated_residual<S, D>(x, b, chunk + 2 * D, stride, Span<const S>(y));
  return {};
}

// A block's scratch: the K adaLN chunks of each item's c, the modulated tokens h and a branch's
// output y.
template <class S>
struct BlockScratch {
  Span<S> mod, h, y;
};

// What every adaLN block checks first, root causes before derived ones: x [items x rows x D]
// (zero rows by name), c [items x D], then NaN or infinity in either (which the attention would
// otherwise report as scores hidden by the masks).
template <class S, int D>
Status check_block_input(Span<const S> x, Batch b, Span<const S> c, const char* what) noexcept {
  VDT_TRY(check_batch(x.size(), b, D, what));
  VDT_TRY(check_extents(c.size(), b.items, D, "conditioning vector"));
  VDT_TRY(check_finite(x, what, D));
  return check_finite(c, "conditioning vector", b.items > 1 ? static_cast<std::size_t>(D) : 0);  // [i] or [item, i]
}

// Then: take the block's scratch and compute the chunks.
template <class S, int D, int K, class Storage>
Status block_prologue(const Linear<S, D, K * D, true, Storage>& ada, Batch b, Span<const S> c, Workspace<S>& ws,
                      BlockScratch<S>& out) noexcept {
  VDT_TRY(ws.take(b.items, static_cast<std::size_t>(K) * D, out.mod, "adaLN chunks"));
  VDT_TRY(ws.take(b.tokens(), D, out.h, "modulated tokens"));
  VDT_TRY(ws.take(b.tokens(), D, out.y, "branch output"));
  return modulation<S, D, K>(ada, c, b.items, out.mod, ws);
}
// Its pieces (the chunks, h and y), which stay taken during the branches.
template <class S, int D, int K>
constexpr std::size_t block_scratch_size(Batch b) noexcept {
  return workspace_sum(aligned_count<S>(b.items, static_cast<std::size_t>(K) * D),
                       mul_sat<std::size_t>(2, aligned_count<S>(b.tokens(), static_cast<std::size_t>(D))));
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

  // The adaLN chunks of `items` conditioning vectors: modulation_size(items) scalars, which
  // modulate() writes, taking modulate_workspace_size(items) (exact, with the slack).
  static constexpr std::size_t modulation_size(std::size_t items) noexcept {
    return mul_sat(items, 6 * static_cast<std::size_t>(D));
  }
  static constexpr std::size_t modulate_workspace_size(std::size_t items) noexcept {
    return detail::modulation_workspace_size<S, D, 6>(items);
  }
  // What forward(x, b, Modulation, ...) takes, exactly (with the slack): h and y, then the larger
  // of the attention and the MLP.
  static constexpr std::size_t modulated_workspace_size(Batch b) noexcept {
    return workspace_sum(mul_sat<std::size_t>(2, aligned_count<S>(b.tokens(), static_cast<std::size_t>(D))),
                         workspace_max(decltype(attn)::workspace_size(b, b),
                                       detail::mlp_workspace_size<S, D, MlpHidden, D>(b.tokens())));
  }
  // What forward(x, b, c, ...) takes, exactly (with the slack): the chunks, h and y, then the largest
  // of the adaLN product, the attention and the MLP.
  static constexpr std::size_t workspace_size(Batch b) noexcept {
    return workspace_sum(detail::block_scratch_size<S, D, 6>(b),
                         workspace_max(detail::modulation_workspace_size<S, D, 6>(b.items),
                                       decltype(attn)::workspace_size(b, b),
                                       detail::mlp_workspace_size<S, D, MlpHidden, D>(b.tokens())));
  }

  // chunks [items x 6D] = adaLN_modulation(SiLU(c)) for c [items x D], the product forward(c)
  // starts with.
  Status modulate(Span<const S> c, std::size_t items, Span<S> chunks, Workspace<S>& ws) const noexcept {
    VDT_TRY((detail::check_modulate<S, D, 6>(c, items, chunks, "DiTBlock modulation chunks")));
    return detail::modulation<S, D, 6>(adaLN_modulation, c, items, chunks, ws);
  }

  // x [items x rows x D] in place, item i conditioned on c[i] (c [items x D]); each item's
  // self-attention sees only its own rows (masks: one item's, or one per item).
  Status forward(Span<S> x, Batch b, Span<const S> c, Workspace<S>& ws, const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, b, c, "DiTBlock input")));
    VDT_TRY(attn.check_masks(masks, b, b.rows));
    ScopedMark<S> scope(ws);
    detail::BlockScratch<S> t;
    VDT_TRY((detail::block_prologue<S, D, 6>(adaLN_modulation, b, c, ws, t)));
    return branches(x, b, t.mod.data(), 6 * static_cast<std::size_t>(D), t.h, t.y, ws, masks);
  }
  // The same with the chunks computed by modulate(): m.stride 0 (one row for every item) or 6D
  // (row i for item i).
  Status forward(Span<S> x, Batch b, Modulation<S> m, Workspace<S>& ws, const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "DiTBlock input"));
    VDT_TRY((detail::check_modulation<S, D, 6>(m, b.items, "DiTBlock modulation chunks")));
    VDT_TRY(check_finite(Span<const S>(x), "DiTBlock input", D));
    return modulated(x, b, m, ws, masks, true);
  }
  // The same for a caller that has checked x and the chunks for NaN and infinity itself
  // (attention.hpp's Prechecked): the extents and masks are checked, the scans of x, the chunks
  // and the attention's input skipped, and the result is the same bit for bit.
  Status forward(Prechecked, Span<S> x, Batch b, Modulation<S> m, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "DiTBlock input"));
    VDT_TRY((detail::check_modulation_extents<S, D, 6>(m, b.items, "DiTBlock modulation chunks")));
    return modulated(x, b, m, ws, masks, false);
  }

 private:
  // forward(Modulation) after the checks of x and the chunks.
  Status modulated(Span<S> x, Batch b, Modulation<S> m, Workspace<S>& ws, const AttentionMasks<S>& masks,
                   bool scan) const noexcept {
    VDT_TRY(attn.check_masks(masks, b, b.rows));
    ScopedMark<S> scope(ws);
    Span<S> h, y;
    VDT_TRY(ws.take(b.tokens(), D, h, "modulated tokens"));
    VDT_TRY(ws.take(b.tokens(), D, y, "branch output"));
    return branches(x, b, m.chunks.data(), m.stride, h, y, ws, masks, scan);
  }
  // The two residual branches on checked input, item i's chunks at m + i * stride; scan: the
  // attention checks its input for NaN and infinity.
  Status branches(Span<S> x, Batch b, const S* m, std::size_t stride, Span<S> h, Span<S> y, Workspace<S>& ws,
                  const AttentionMasks<S>& masks, bool scan = true) const noexcept {
    VDT_TRY(detail::modulated_branch(norm1, x, b, m, stride, h, y, [&](Span<const S> in, Span<S> out) {
      return scan ? attn.forward(in, b, out, ws, masks) : attn.forward(prechecked, in, b, out, ws, masks);
    }));
    return detail::modulated_branch(norm2, x, b, m + 3 * D, stride, h, y, [&](Span<const S> in, Span<S> out) {
      return mlp.forward(in, b.tokens(), out, ws);
    });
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

  // A cache of `items` items' condition tokens (1: shared by every item of a batch).
  static constexpr std::size_t kv_cache_size(std::size_t cond_tokens, std::size_t items = 1) noexcept {
    return decltype(cross_attn)::kv_cache_size(cond_tokens, items);
  }
  // What forward(x, b, c, cache) takes, exactly (with the slack): the chunks, h and y, then the
  // largest of the adaLN product, the self-attention, the cross-attention to `cond_tokens` cached
  // keys and the MLP.
  static constexpr std::size_t forward_workspace_size(Batch b, std::size_t cond_tokens) noexcept {
    return workspace_sum(detail::block_scratch_size<S, D, 9>(b),
                         workspace_max(detail::modulation_workspace_size<S, D, 9>(b.items),
                                       decltype(attn)::workspace_size(b, b),
                                       decltype(cross_attn)::cached_workspace_size(b, cond_tokens),
                                       detail::mlp_workspace_size<S, D, MlpHidden, D>(b.tokens())));
  }
  // The adaLN chunks of `items` conditioning vectors (modulate()) and what modulate() takes.
  static constexpr std::size_t modulation_size(std::size_t items) noexcept {
    return mul_sat(items, 9 * static_cast<std::size_t>(D));
  }
  static constexpr std::size_t modulate_workspace_size(std::size_t items) noexcept {
    return detail::modulation_workspace_size<S, D, 9>(items);
  }
  // What forward(x, b, Modulation, cache) takes, exactly (with the slack): h and y, then the largest
  // of the self-attention, the cross-attention to `cond_tokens` cached keys and the MLP.
  static constexpr std::size_t modulated_workspace_size(Batch b, std::size_t cond_tokens) noexcept {
    return workspace_sum(mul_sat<std::size_t>(2, aligned_count<S>(b.tokens(), static_cast<std::size_t>(D))),
                         workspace_max(decltype(attn)::workspace_size(b, b),
                                       decltype(cross_attn)::cached_workspace_size(b, cond_tokens),
                                       detail::mlp_workspace_size<S, D, MlpHidden, D>(b.tokens())));
  }
  // What precompute(cond, cond_extents) takes, exactly.
  static constexpr std::size_t precompute_workspace_size(Batch cond) noexcept {
    return decltype(cross_attn)::precompute_workspace_size(cond);
  }
  // One workspace for both (they run one after another): their maximum. cond is the condition
  // tokens' extents: a token count (one set, shared), or {items, tokens}.
  static constexpr std::size_t workspace_size(Batch b, Batch cond) noexcept {
    return workspace_max(forward_workspace_size(b, cond.rows), precompute_workspace_size(cond));
  }

  // The condition tokens' keys and values [items x cond_tokens x D], once per plan: one cache per
  // item, or one shared by every item of a batch (items 1).
  Status precompute(Span<const S> cond, Batch cond_tokens, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    return cross_attn.precompute_kv(cond, cond_tokens, cache, ws);
  }

  // x [items x rows x D] in place, item i conditioned on c[i] (c [items x D]) and cross-attending
  // to its own cached condition (a cache of `items` items) or the shared one (a cache of 1).
  Status forward(Span<S> x, Batch b, Span<const S> c, const KvCache<S>& cond, Workspace<S>& ws,
                 const AttentionMasks<S>& self_masks = {}, const AttentionMasks<S>& cross_masks = {}) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, b, c, "CrossDiTBlock input")));
    VDT_TRY(attn.check_masks(self_masks, b, b.rows));
    VDT_TRY(cross_attn.check_cache(cond, b.items));
    VDT_TRY(cross_attn.check_masks(cross_masks, b, cond.keys));
    ScopedMark<S> scope(ws);
    detail::BlockScratch<S> t;
    VDT_TRY((detail::block_prologue<S, D, 9>(adaLN_modulation, b, c, ws, t)));
    return branches(x, b, t.mod.data(), 9 * static_cast<std::size_t>(D), cond, t.h, t.y, ws, self_masks, cross_masks);
  }

  // chunks [items x 9D] = adaLN_modulation(SiLU(c)) for c [items x D], the product forward(c)
  // starts with.
  Status modulate(Span<const S> c, std::size_t items, Span<S> chunks, Workspace<S>& ws) const noexcept {
    VDT_TRY((detail::check_modulate<S, D, 9>(c, items, chunks, "CrossDiTBlock modulation chunks")));
    return detail::modulation<S, D, 9>(adaLN_modulation, c, items, chunks, ws);
  }
  // forward(c) with the chunks computed by modulate(): m.stride 0 (one row for every item) or 9D
  // (row i for item i).
  Status forward(Span<S> x, Batch b, Modulation<S> m, const KvCache<S>& cond, Workspace<S>& ws,
                 const AttentionMasks<S>& self_masks = {}, const AttentionMasks<S>& cross_masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "CrossDiTBlock input"));
    VDT_TRY((detail::check_modulation<S, D, 9>(m, b.items, "CrossDiTBlock modulation chunks")));
    VDT_TRY(check_finite(Span<const S>(x), "CrossDiTBlock input", D));
    return modulated(x, b, m, cond, ws, self_masks, cross_masks, true);
  }
  // The same for a caller that has checked x and the chunks for NaN and infinity itself
  // (attention.hpp's Prechecked): the extents, cache and masks are checked, the scans of x, the
  // chunks and the attentions' inputs skipped, and the result is the same bit for bit.
  Status forward(Prechecked, Span<S> x, Batch b, Modulation<S> m, const KvCache<S>& cond, Workspace<S>& ws,
                 const AttentionMasks<S>& self_masks = {}, const AttentionMasks<S>& cross_masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "CrossDiTBlock input"));
    VDT_TRY((detail::check_modulation_extents<S, D, 9>(m, b.items, "CrossDiTBlock modulation chunks")));
    return modulated(x, b, m, cond, ws, self_masks, cross_masks, false);
  }

 private:
  // forward(Modulation) after the checks of x and the chunks.
  Status modulated(Span<S> x, Batch b, Modulation<S> m, const KvCache<S>& cond, Workspace<S>& ws,
                   const AttentionMasks<S>& self_masks, const AttentionMasks<S>& cross_masks, bool scan) const noexcept {
    VDT_TRY(attn.check_masks(self_masks, b, b.rows));
    VDT_TRY(cross_attn.check_cache(cond, b.items));
    VDT_TRY(cross_attn.check_masks(cross_masks, b, cond.keys));
    ScopedMark<S> scope(ws);
    Span<S> h, y;
    VDT_TRY(ws.take(b.tokens(), D, h, "modulated tokens"));
    VDT_TRY(ws.take(b.tokens(), D, y, "branch output"));
    return branches(x, b, m.chunks.data(), m.stride, cond, h, y, ws, self_masks, cross_masks, scan);
  }
  // The three residual branches on checked input, item i's chunks at m + i * stride; scan: the
  // attentions check their inputs for NaN and infinity.
  Status branches(Span<S> x, Batch b, const S* m, std::size_t stride, const KvCache<S>& cond, Span<S> h, Span<S> y,
                  Workspace<S>& ws, const AttentionMasks<S>& self_masks, const AttentionMasks<S>& cross_masks,
                  bool scan = true) const noexcept {
    VDT_TRY(detail::modulated_branch(norm1, x, b, m, stride, h, y, [&](Span<const S> in, Span<S> out) {
      return scan ? attn.forward(in, b, out, ws, self_masks) : attn.forward(prechecked, in, b, out, ws, self_masks);
    }));
    VDT_TRY(detail::modulated_branch(norm2, x, b, m + 3 * D, stride, h, y, [&](Span<const S> in, Span<S> out) {
      return scan ? cross_attn.forward_cached(in, b, cond, out, ws, cross_masks)
                  : cross_attn.forward_cached(prechecked, in, b, cond, out, ws, cross_masks);
    }));
    return detail::modulated_branch(norm3, x, b, m + 6 * D, stride, h, y, [&](Span<const S> in, Span<S> out) {
      return mlp.forward(in, b.tokens(), out, ws);
    });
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
  // The adaLN chunks [shift | scale] of `items` conditioning vectors (modulate()) and what
  // modulate() takes.
  static constexpr std::size_t modulation_size(std::size_t items) noexcept {
    return mul_sat(items, 2 * static_cast<std::size_t>(D));
  }
  static constexpr std::size_t modulate_workspace_size(std::size_t items) noexcept {
    return detail::modulation_workspace_size<S, D, 2>(items);
  }
  // What forward(x, b, Modulation, y) takes, exactly (with the slack): the modulated tokens, then
  // the linear.
  static constexpr std::size_t modulated_workspace_size(Batch b) noexcept {
    return workspace_sum(aligned_count<S>(b.tokens(), static_cast<std::size_t>(D)),
                         linear_workspace_size<S, D, Out>(b.tokens()));
  }
  // What forward(x, b, c, y) takes, exactly (with the slack): the chunks and the modulated tokens,
  // then the adaLN product or the linear.
  static constexpr std::size_t workspace_size(Batch b) noexcept {
    return workspace_sum(aligned_count<S>(b.items, 2 * static_cast<std::size_t>(D)),
                         aligned_count<S>(b.tokens(), static_cast<std::size_t>(D)),
                         workspace_max(detail::modulation_workspace_size<S, D, 2>(b.items),
                                       linear_workspace_size<S, D, Out>(b.tokens())));
  }
  // y [items x rows x Out] from x [items x rows x D] and c [items x D].
  Status forward(Span<const S> x, Batch b, Span<const S> c, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY((detail::check_block_input<S, D>(x, b, c, "FinalLayer input")));
    VDT_TRY(check_batch(y.size(), b, Out, "FinalLayer output"));
    ScopedMark<S> scope(ws);
    Span<S> mod, h;
    VDT_TRY(ws.take(b.items, 2 * static_cast<std::size_t>(D), mod, "adaLN chunks"));
    VDT_TRY(ws.take(b.tokens(), D, h, "FinalLayer modulated tokens"));
    VDT_TRY((detail::modulation<S, D, 2>(adaLN_modulation, c, b.items, mod, ws)));
    return project(x, b, mod.data(), 2 * static_cast<std::size_t>(D), h, y, ws);
  }

  // chunks [items x 2D] = adaLN_modulation(SiLU(c)) for c [items x D], the product forward(c)
  // starts with.
  Status modulate(Span<const S> c, std::size_t items, Span<S> chunks, Workspace<S>& ws) const noexcept {
    VDT_TRY((detail::check_modulate<S, D, 2>(c, items, chunks, "FinalLayer modulation chunks")));
    return detail::modulation<S, D, 2>(adaLN_modulation, c, items, chunks, ws);
  }
  // forward(c) with the chunks computed by modulate(): m.stride 0 (one row for every item) or 2D
  // (row i for item i).
  Status forward(Span<const S> x, Batch b, Modulation<S> m, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "FinalLayer input"));
    VDT_TRY((detail::check_modulation<S, D, 2>(m, b.items, "FinalLayer modulation chunks")));
    VDT_TRY(check_finite(x, "FinalLayer input", D));
    return modulated(x, b, m, y, ws);
  }
  // The same for a caller that has checked x and the chunks for NaN and infinity itself
  // (attention.hpp's Prechecked): the extents are checked, the scans skipped, and the result is
  // the same bit for bit.
  Status forward(Prechecked, Span<const S> x, Batch b, Modulation<S> m, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "FinalLayer input"));
    VDT_TRY((detail::check_modulation_extents<S, D, 2>(m, b.items, "FinalLayer modulation chunks")));
    return modulated(x, b, m, y, ws);
  }

 private:
  // forward(Modulation) after the checks of x and the chunks.
  Status modulated(Span<const S> x, Batch b, Modulation<S> m, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_batch(y.size(), b, Out, "FinalLayer output"));
    ScopedMark<S> scope(ws);
    Span<S> h;
    VDT_TRY(ws.take(b.tokens(), D, h, "FinalLayer modulated tokens"));
    return project(x, b, m.chunks.data(), m.stride, h, y, ws);
  }
  // y = linear(modulate(norm_final(x))) on checked input, item i's [shift | scale] at m + i * stride.
  Status project(Span<const S> x, Batch b, const S* m, std::size_t stride, Span<S> h, Span<S> y,
                 Workspace<S>& ws) const noexcept {
    VDT_TRY(detail::norm_modulate(norm_final, x, b, m, m + D, stride, h));
    return linear.forward(Span<const S>(h), b.tokens(), y, ws);
  }
};

}  // namespace vdt::nn
