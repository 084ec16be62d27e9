// vdt/nn/attention.hpp - multi-head attention, self and cross, with masks and a key/value cache.
//
// One weight layout, two spellings: the projection rows are [W_q; W_k; W_v] (3D x D) both in
// torch.nn.MultiheadAttention (in_proj_weight, in_proj_bias, out_proj.*) and in timm's Attention
// (qkv.weight, qkv.bias, proj.*); the Names parameter picks the state_dict names. Per head h (width
// hd = D / Heads, columns h*hd of q, k and v):
//   P = softmax(q_h k_h^T / sqrt(hd) + mask),  o_h = P v_h,  y = out_proj([o_0 .. o_{H-1}])
// with q scaled before the product, as torch 1.13's MultiheadAttention does. The softmax subtracts
// each row's maximum. Masks follow torch: a float attn_mask is added, a bool attn_mask or
// key_padding_mask entry that is true hides that key, and `causal` hides keys j > i. A query
// whose keys are all hidden is refused (torch would return NaN for it). The entry points check
// the root causes first: zero rows, extents, then NaN or infinity in the tokens, by name and
// position, before any derived check (masks, cache) and before touching memory.
//
// Cross-attention to static conditions (BEV and context tokens) computes their keys and values
// once per plan into a KvCache (precompute_kv), and every denoising step reuses it
// (forward_cached); forward(x, context) does both.
//
// Batches (nn/batch.hpp): x is [items x rows x D] and each item attends only to its own keys: a
// self-attention item to its own rows, a cross-attention item to its own cache (a KvCache of
// `items` items) or to one cache shared by every item (K noise samples of one scene). The q, k,
// v and output projections run on all items' rows at once.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/batch.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// The state_dict spelling of the projection weights.
enum class AttentionNames { torch_mha, timm };

// Each mask is one item's, shared by every item of a batch, or one per item one after another
// ([items x queries x keys], [items x keys]: torch's key_padding_mask [B, S]).
template <class S>
struct AttentionMasks {
  Span<const S> attn_mask{};            // additive, [queries x keys]
  Span<const bool> attn_mask_bool{};    // [queries x keys], true = not allowed
  Span<const bool> key_padding_mask{};  // [keys], true = ignore this key
  bool causal = false;                  // query i sees keys j <= i
};

// The tag of the entry points for a caller that has already checked its tokens for NaN and
// infinity (a planner checks its inputs once per plan, not once per block and step): they check
// the extents, the cache and the masks as the others do, and skip only the scans of the values.
// A non-finite value that arises anyway (overflowing weights) still stops the softmax, whose
// scores are then not finite, by query and head.
struct Prechecked {};
inline constexpr Prechecked prechecked{};

// The keys and values of `items` items of `keys` tokens: every item's K^T [D x keys] (so that one
// query's scores are contiguous axpys), then every item's V [keys x D], all row-major. One item
// serves a whole batch (a shared condition).
template <class S>
struct KvCache {
  Span<S> kv{};
  std::size_t keys = 0;
  std::size_t items = 1;
};

template <class S, int D, int Heads, AttentionNames Names = AttentionNames::torch_mha, class Storage = Owned>
struct MultiheadAttention {
  static_assert(D > 0 && Heads > 0 && D % Heads == 0, "MultiheadAttention<S, D, Heads>: Heads must divide D");
  static constexpr int head_dim = D / Heads;
  using storage = Storage;

  ParamsOf<Storage, S, static_cast<std::size_t>(3 * D) * D> in_proj_weight;  // [3D x D]: rows [W_q; W_k; W_v]
  ParamsOf<Storage, S, 3 * D> in_proj_bias;
  Linear<S, D, D, true, Storage> out_proj;
  PackedWeights<S, D, D, Storage> packed[3];  // W_q, W_k, W_v (Linear's packed layout)

  template <class F>
  Status visit_weights(F&& f) noexcept {
    const bool timm = Names == AttentionNames::timm;
    VDT_TRY(f(timm ? "qkv.weight" : "in_proj_weight", packed_slot(in_proj_weight, packed), shape_of(3 * D, D)));
    VDT_TRY(f(timm ? "qkv.bias" : "in_proj_bias", slot_of(in_proj_bias), shape_of(3 * D)));
    pack_in_proj();
    return out_proj.visit_weights(prefixed(f, timm ? "proj." : "out_proj."));
  }
  // After writing the weight arrays directly (visit_weights does this itself).
  void pack() noexcept {
    pack_in_proj();
    out_proj.pack();
  }

  // Scalars of a cache of `items` items' keys and values, `keys` tokens each.
  static constexpr std::size_t kv_cache_size(std::size_t keys, std::size_t items = 1) noexcept {
    return mul_sat(mul_sat(keys, 2 * static_cast<std::size_t>(D)), items);
  }

  // Workspace sizes (each with the Workspace's alignment slack once; they saturate: check a
  // run-time result with check_workspace_size() before allocating it). Exact: a forward's
  // high_water() is the size minus the slack.
  //   precompute_workspace_size(context)       precompute_kv: the keys before their transpose and
  //                                            the projection
  //   cached_workspace_size(queries, keys)     forward_cached: q, one item's scores, the heads'
  //                                            outputs, one item's softmax sums, then the projections
  //   workspace_size(queries, context)         forward(x, queries, context, context extents): the
  //                                            cache, then the larger of the two above; self-
  //                                            attention is workspace_size(b, b)
  static constexpr std::size_t precompute_workspace_size(Batch context) noexcept {
    return workspace_sum(aligned_count<S>(context.tokens(), static_cast<std::size_t>(D)),
                         linear_workspace_size<S, D, D>(context.tokens()));
  }
  static constexpr std::size_t cached_workspace_size(Batch queries, std::size_t keys) noexcept {
    const std::size_t n = queries.tokens();
    return workspace_sum(mul_sat<std::size_t>(2, aligned_count<S>(n, static_cast<std::size_t>(D))),
                         aligned_count<S>(queries.rows, scores_cols(keys)), aligned_count<S>(queries.rows),
                         linear_workspace_size<S, D, D>(n));
  }
  static constexpr std::size_t workspace_size(Batch queries, Batch context) noexcept {
    return workspace_sum(aligned_count<S>(kv_cache_size(context.rows, context.items)),
                         workspace_max(precompute_workspace_size(context), cached_workspace_size(queries, context.rows)));
  }

  // Keys and values of the context tokens [items x keys x D] into cache.kv (kv_cache_size(keys,
  // items) scalars): one cache per item, or one for every item of a batch when items is 1.
  Status precompute_kv(Span<const S> context, Batch keys, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_tokens(context, keys, "attention context"));
    return precompute_checked(context, keys, cache, ws);
  }

  // Self-attention of each item of x [items x rows x D] to its own tokens; y likewise.
  Status forward(Span<const S> x, Batch b, Span<S> y, Workspace<S>& ws, const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, b, "attention input"));
    return forward(prechecked, x, b, y, ws, masks);
  }
  // The same on x already checked for NaN and infinity (Prechecked).
  Status forward(Prechecked, Span<const S> x, Batch b, Span<S> y, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "attention input"));
    VDT_TRY(check_batch(y.size(), b, D, "attention output"));
    VDT_TRY(check_masks(masks, b, b.rows));
    ScopedMark<S> scope(ws);
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(b.rows, b.items), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_checked(x, b, cache, ws));
    return forward_checked(x, b, cache, y, ws, masks);
  }

  // Cross-attention of x [items x rows x D] to context [ctx.items x ctx.rows x D]: each item to its
  // own context (ctx.items == items) or every item to one shared context (ctx.items == 1).
  Status forward(Span<const S> x, Batch b, Span<const S> context, Batch ctx, Span<S> y, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, b, "attention input"));
    VDT_TRY(check_batch(y.size(), b, D, "attention output"));
    VDT_TRY(check_tokens(context, ctx, "attention context"));
    VDT_TRY(check_items(ctx.items, b.items, "attention context"));
    VDT_TRY(check_masks(masks, b, ctx.rows));
    ScopedMark<S> scope(ws);
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(ctx.rows, ctx.items), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_checked(context, ctx, cache, ws));
    return forward_checked(x, b, cache, y, ws, masks);
  }

  // Attention of x [items x rows x D] to the cached keys and values (shared by every item, or one
  // per item); y likewise (must not alias x).
  Status forward_cached(Span<const S> x, Batch b, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                        const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, b, "attention input"));
    return forward_cached(prechecked, x, b, cache, y, ws, masks);
  }
  // The same on x already checked for NaN and infinity (Prechecked).
  Status forward_cached(Prechecked, Span<const S> x, Batch b, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                        const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_batch(x.size(), b, D, "attention input"));
    VDT_TRY(check_batch(y.size(), b, D, "attention output"));
    VDT_TRY(check_cache(cache, b.items));
    VDT_TRY(check_masks(masks, b, cache.keys));
    return forward_checked(x, b, cache, y, ws, masks);
  }

  // The checks of the entry points, in the order that names the root cause first: the tokens'
  // extents (zero rows by name), then their values (a NaN would otherwise surface as scores that
  // look fully masked), and only then what is derived from them.
  static Status check_tokens(Span<const S> x, Batch b, const char* what) noexcept {
    VDT_TRY(check_batch(x.size(), b, D, what));
    return check_finite(x, what, D);
  }
  // Keys, values or masks for `have` items serve a batch of `items`: one per item, or one shared.
  static Status check_items(std::size_t have, std::size_t items, const char* what) noexcept {
    if (have == 1 || have == items) return {};
    return Status(Errc::shape_mismatch, what, " has ", have, " items, the batch ", items,
                  " (one per item, or 1 shared by every item)");
  }
  // A cache that precompute_kv filled: keys > 0, room for them, and one per item or one shared.
  static Status check_cache(const KvCache<S>& cache, std::size_t items = 1) noexcept {
    if (cache.keys == 0) return Status(Errc::invalid_argument, "attention: the KvCache holds no keys");
    if (cache.items == 0 || cache.keys > max_elements / (2 * static_cast<std::size_t>(D)) / cache.items ||
        cache.kv.size() < kv_cache_size(cache.keys, cache.items)) {
      if (cache.items == 1) {
        return Status(Errc::shape_mismatch, "attention: the KvCache holds ", cache.kv.size(), " values, its ", cache.keys,
                      " keys need ", kv_cache_size(cache.keys));
      }
      return Status(Errc::shape_mismatch, "attention: the KvCache holds ", cache.kv.size(), " values, its ", cache.items,
                    " x ", cache.keys, " keys need ", kv_cache_size(cache.keys, cache.items));
    }
    return check_items(cache.items, items, "the KvCache");
  }
  // Every mask's extents for b's queries and `keys` keys (each mask is one item's, shared by the
  // batch, or b.items items' one after another), and a float attn_mask free of NaN and +inf (-inf
  // hides a key, as in torch).
  static Status check_masks(const AttentionMasks<S>& masks, Batch b, std::size_t keys) noexcept {
    std::size_t n = 0;
    const bool fits = checked_mul(b.rows, keys, n);
    const auto per = [&](std::size_t size, std::size_t one) { return size == one || size == mul_sat(one, b.items); };
    if (!masks.attn_mask.empty() && (!fits || !per(masks.attn_mask.size(), n))) {
      return Status(Errc::shape_mismatch, "attn_mask has ", masks.attn_mask.size(), " entries, expected ", b.rows, " x ",
                    keys, b.items > 1 ? " (or that for each item)" : "");
    }
    if (!masks.attn_mask_bool.empty() && (!fits || !per(masks.attn_mask_bool.size(), n))) {
      return Status(Errc::shape_mismatch, "bool attn_mask has ", masks.attn_mask_bool.size(), " entries, expected ",
                    b.rows, " x ", keys, b.items > 1 ? " (or that for each item)" : "");
    }
    if (!masks.key_padding_mask.empty() && !per(masks.key_padding_mask.size(), keys)) {
      return Status(Errc::shape_mismatch, "key_padding_mask has ", masks.key_padding_mask.size(), " entries, expected ",
                    keys, b.items > 1 ? " (or that for each item)" : "");
    }
    const std::size_t row_items = n == 0 ? 1 : masks.attn_mask.size() / n;  // one mask, or one per item
    for (std::size_t i = 0; i < masks.attn_mask.size(); ++i) {
      const S v = masks.attn_mask[i];
      if (std::isnan(v) || v == std::numeric_limits<S>::infinity()) {
        if (row_items > 1) {
          return Status(Errc::not_finite, "attn_mask[", i / n, ", ", i % n / keys, ", ", i % keys, "] is ", v,
                        " (only -inf may hide a key)");
        }
        return Status(Errc::not_finite, "attn_mask[", i / keys, ", ", i % keys, "] is ", v,
                      " (only -inf may hide a key)");
      }
    }
    return {};
  }

 private:
  // One item's masks: the shared ones, or the item's part of per-item ones.
  struct ItemMasks {
    const S* add = nullptr;
    const bool* hide = nullptr;
    const bool* pad = nullptr;
    bool causal = false;
  };
  static ItemMasks item_masks(const AttentionMasks<S>& masks, std::size_t rows, std::size_t keys,
                              std::size_t item) noexcept {
    const std::size_t n = rows * keys;
    ItemMasks m;
    m.causal = masks.causal;
    if (!masks.attn_mask.empty()) m.add = masks.attn_mask.data() + (masks.attn_mask.size() > n ? item * n : 0);
    if (!masks.attn_mask_bool.empty()) {
      m.hide = masks.attn_mask_bool.data() + (masks.attn_mask_bool.size() > n ? item * n : 0);
    }
    if (!masks.key_padding_mask.empty()) {
      m.pad = masks.key_padding_mask.data() + (masks.key_padding_mask.size() > keys ? item * keys : 0);
    }
    return m;
  }
  static bool hidden(const ItemMasks& m, std::size_t i, std::size_t j, std::size_t keys) noexcept {
    return (m.causal && j > i) || (m.hide != nullptr && m.hide[i * keys + j]) || (m.pad != nullptr && m.pad[j]);
  }

  // precompute_kv after its checks. The cache holds every item's K^T [D x keys] one after
  // another, then every item's V [keys x D]: V of all items is one [items*keys x D] projection.
  Status precompute_checked(Span<const S> context, Batch b, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    const std::size_t keys = b.rows, n = b.tokens(), d = static_cast<std::size_t>(D);
    if (cache.kv.size() < kv_cache_size(keys, b.items)) {
      return Status(Errc::capacity_exceeded, "KvCache holds ", cache.kv.size(), " values, ", b.items, " x ", keys,
                    " keys need ", kv_cache_size(keys, b.items));
    }
    cache.keys = keys;
    cache.items = b.items;
    ScopedMark<S> scope(ws);
    Span<S> k;
    VDT_TRY(ws.take(n, d, k, "attention keys"));
    VDT_TRY(project(context, n, 1, k.data(), ws));
    // K^T of each item in 16 x 16 blocks (a plain strided transpose costs as much as the projection).
    constexpr std::size_t B = 16;
    for (std::size_t item = 0; item < b.items; ++item) {
      S* kt = cache.kv.data() + item * d * keys;
      const S* ki = k.data() + item * keys * d;
      for (std::size_t j0 = 0; j0 < keys; j0 += B) {
        const std::size_t j1 = j0 + B < keys ? j0 + B : keys;
        for (std::size_t c0 = 0; c0 < d; c0 += B) {
          const std::size_t c1 = c0 + B < d ? c0 + B : d;
          for (std::size_t c = c0; c < c1; ++c) {
            for (std::size_t j = j0; j < j1; ++j) kt[c * keys + j] = ki[j * d + c];
          }
        }
      }
    }
    return project(context, n, 2, cache.kv.data() + b.items * keys * d, ws);
  }

  // forward_cached after its checks (rows > 0, a filled cache, masks that fit). The projections
  // run on all items' rows at once; the scores, softmax and values item by item, each on its own
  // keys, through the few-row kernel.
  Status forward_checked(Span<const S> x, Batch b, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                         const AttentionMasks<S>& masks) const noexcept {
    const std::size_t keys = cache.keys, rows = b.rows, n_tok = b.tokens(), d = static_cast<std::size_t>(D);
    ScopedMark<S> scope(ws);
    Span<S> q, scores, o, sums;
    VDT_TRY(ws.take(n_tok, d, q, "attention queries"));
    VDT_TRY(ws.take(rows, scores_cols(keys), scores, "attention scores"));
    VDT_TRY(ws.take(n_tok, d, o, "attention heads"));
    VDT_TRY(ws.take(rows, sums, "attention softmax sums"));
    VDT_TRY(project(x, n_tok, 0, q.data(), ws));
    const S scale = S(1) / std::sqrt(static_cast<S>(head_dim));
    for (S& v : q) v *= scale;
    const auto m = static_cast<Eigen::Index>(rows), n = static_cast<Eigen::Index>(keys), ld = scores_stride(keys);
    for (std::size_t i = 0; i < rows; ++i) {
      for (auto j = n; j < ld; ++j) scores[i * static_cast<std::size_t>(ld) + static_cast<std::size_t>(j)] = S(0);
    }
    for (std::size_t item = 0; item < b.items; ++item) {
      const std::size_t kv_item = cache.items == 1 ? 0 : item;
      const S* kt = cache.kv.data() + kv_item * d * keys;
      const S* v = cache.kv.data() + cache.items * keys * d + kv_item * keys * d;
      const S* qi = q.data() + item * rows * d;
      S* oi = o.data() + item * rows * d;
      const ItemMasks im = item_masks(masks, rows, keys, item);
      // Per head: scores [rows x keys] = q_h K_h^T (K^T's rows are contiguous), E = exp(scores -
      // row max), o_h = E V_h / row sum (normalising the head_dim outputs rather than the keys'
      // weights).
      for (int h = 0; h < Heads; ++h) {
        const std::size_t off = static_cast<std::size_t>(h * head_dim);
        detail::gemm_small_nn<S>(m, n, head_dim, qi + off, D, kt + off * keys, n, scores.data(), ld, false);
        VDT_TRY(softmax_rows(scores, rows, keys, im, sums, h, b.items > 1 ? item : kNoItem));
        detail::gemm_small_nn<S>(m, head_dim, n, scores.data(), ld, v + off, D, oi + off, D, false);
        for (std::size_t i = 0; i < rows; ++i) {
          Eigen::Map<Eigen::Matrix<S, head_dim, 1>>(oi + i * d + off) *= S(1) / sums[i];
        }
      }
    }
    return out_proj.forward(Span<const S>(o), n_tok, y, ws);
  }

  void pack_in_proj() noexcept {
    // A Borrowed module visited before it is bound has no weights yet (and Borrowed packs nothing):
    // no offset may be applied to its null pointer.
    const S* w = in_proj_weight.data();
    if (w == nullptr) return;
    for (int r = 0; r < 3; ++r) packed[r].pack(w + static_cast<std::size_t>(r) * D * D);
  }

  // out [rows x D] = in [rows x D] W_r^T + b_r for the projection r (0 q, 1 k, 2 v).
  Status project(Span<const S> in, std::size_t rows, int r, S* out, Workspace<S>& ws) const noexcept {
    const auto m = static_cast<Eigen::Index>(rows);
    const std::size_t first = static_cast<std::size_t>(r) * D;
    VDT_TRY((linear_nt<S, D, D>(m, in.data(), in_proj_weight.data() + first * D, packed[r].panels_or_null(), out, D,
                                false, ws)));
    Eigen::Map<Eigen::Matrix<S, Eigen::Dynamic, D, Eigen::RowMajor>> om(out, m, D);
    om.rowwise() += Eigen::Map<const Eigen::Matrix<S, 1, D>>(in_proj_bias.data() + first);
    return {};
  }

  // A row of scores is padded to whole SIMD packets, so the softmax runs on packets only; the
  // padding is zeroed once per forward (its lanes are replaced by -inf in registers). Saturates
  // like the other size helpers; scores_stride is for checked key counts.
  static constexpr std::size_t scores_cols(std::size_t keys) noexcept {
    return round_up_sat(keys, static_cast<std::size_t>(detail::packet_size<S>));
  }
  static constexpr Eigen::Index scores_stride(std::size_t keys) noexcept {
    return static_cast<Eigen::Index>(scores_cols(keys));
  }

  static constexpr std::size_t kNoItem = SIZE_MAX;  // a batch of one: messages name no item

  // Each row of scores [rows x keys] (stride scores_stride) becomes exp(row + mask - its maximum)
  // (detail::softmax_exp_rows: Eigen's vectorised exp), with exactly 0 for a hidden key (-inf);
  // sums[i] = row i's sum.
  static Status softmax_rows(Span<S> scores, std::size_t rows, std::size_t keys, const ItemMasks& m, Span<S> sums,
                             int head, std::size_t item) noexcept {
    const auto ld = static_cast<std::size_t>(scores_stride(keys));
    const S neg_inf = -std::numeric_limits<S>::infinity();
    if (m.causal || m.hide != nullptr || m.pad != nullptr || m.add != nullptr) {
      for (std::size_t i = 0; i < rows; ++i) {
        S* row = scores.data() + i * ld;
        for (std::size_t j = 0; j < keys; ++j) {
          if (hidden(m, i, j, keys)) row[j] = neg_inf;
        }
        if (m.add != nullptr) {
          for (std::size_t j = 0; j < keys; ++j) row[j] += m.add[i * keys + j];
        }
      }
    }
    detail::softmax_exp_rows<S>(scores.data(), rows, keys, ld, sums.data());
    for (std::size_t i = 0; i < rows; ++i) {
      if (sums[i] == neg_inf) return masked_row_status(m, i, keys, head, item);
      if (!std::isfinite(sums[i])) return not_finite_scores(i, head, item);  // a NaN or +inf score
    }
    return {};
  }

  // Why every score of query i is -inf: the masks (the caller's error), or finite tokens whose
  // scores overflowed.
  static Status masked_row_status(const ItemMasks& m, std::size_t i, std::size_t keys, int head,
                                  std::size_t item) noexcept {
    for (std::size_t j = 0; j < keys; ++j) {
      const bool off = hidden(m, i, j, keys) ||
                       (m.add != nullptr && m.add[i * keys + j] == -std::numeric_limits<S>::infinity());
      if (!off) return not_finite_scores(i, head, item);
    }
    if (item != kNoItem) {
      return Status(Errc::invalid_argument, "attention: the masks hide every key from query ", i, " of item ", item);
    }
    return Status(Errc::invalid_argument, "attention: the masks hide every key from query ", i);
  }
  static Status not_finite_scores(std::size_t i, int head, std::size_t item) noexcept {
    if (item != kNoItem) {
      return Status(Errc::not_finite, "attention: the scores of query ", i, " of item ", item, " in head ", head,
                    " are not finite (the tokens are: check the weights and the cached keys)");
    }
    return Status(Errc::not_finite, "attention: the scores of query ", i, " in head ", head,
                  " are not finite (the tokens are: check the weights and the cached keys)");
  }
};

}  // namespace vdt::nn
