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
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// The state_dict spelling of the projection weights.
enum class AttentionNames { torch_mha, timm };

template <class S>
struct AttentionMasks {
  Span<const S> attn_mask{};            // additive, [queries x keys]
  Span<const bool> attn_mask_bool{};    // [queries x keys], true = not allowed
  Span<const bool> key_padding_mask{};  // [keys], true = ignore this key
  bool causal = false;                  // query i sees keys j <= i
};

// The keys and values of `keys` tokens: K^T [D x keys] (so that one query's scores are
// contiguous axpys) followed by V [keys x D], both row-major.
template <class S>
struct KvCache {
  Span<S> kv{};
  std::size_t keys = 0;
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

  static constexpr std::size_t kv_cache_size(std::size_t keys) noexcept {
    return mul_sat(keys, 2 * static_cast<std::size_t>(D));
  }
  // The cache and the keys before their transpose (forward with a context), then q, the scores,
  // the heads' outputs and the softmax sums (forward_cached), and a GEMM's packing. Saturates
  // (aligned_count): check a run-time result with check_workspace_size() before allocating it.
  static constexpr std::size_t workspace_size(std::size_t queries, std::size_t keys) noexcept {
    const auto d = static_cast<std::size_t>(D);
    return workspace_sum(aligned_count<S>(kv_cache_size(keys)), aligned_count<S>(keys, d),
                         mul_sat<std::size_t>(2, aligned_count<S>(queries, d)),
                         aligned_count<S>(queries, scores_cols(keys)), aligned_count<S>(queries),
                         gemm_workspace_size<S>());
  }

  // Keys and values of the context tokens [keys x D] into cache.kv [keys x 2D].
  Status precompute_kv(Span<const S> context, std::size_t keys, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_tokens(context, keys, "attention context"));
    return precompute_checked(context, keys, cache, ws);
  }

  // Self-attention: keys and values from x itself.
  Status forward(Span<const S> x, std::size_t rows, Span<S> y, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, rows, "attention input"));
    VDT_TRY(check_extents(y.size(), rows, D, "attention output"));
    VDT_TRY(check_masks(masks, rows, rows));
    ScopedMark<S> scope(ws);
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(rows), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_checked(x, rows, cache, ws));
    return forward_checked(x, rows, cache, y, ws, masks);
  }

  // Cross-attention to context [keys x D].
  Status forward(Span<const S> x, std::size_t rows, Span<const S> context, std::size_t keys, Span<S> y,
                 Workspace<S>& ws, const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, rows, "attention input"));
    VDT_TRY(check_extents(y.size(), rows, D, "attention output"));
    VDT_TRY(check_tokens(context, keys, "attention context"));
    VDT_TRY(check_masks(masks, rows, keys));
    ScopedMark<S> scope(ws);
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(keys), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_checked(context, keys, cache, ws));
    return forward_checked(x, rows, cache, y, ws, masks);
  }

  // Attention of x [rows x D] to the cached keys and values; y [rows x D] (must not alias x).
  Status forward_cached(Span<const S> x, std::size_t rows, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                        const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x, rows, "attention input"));
    VDT_TRY(check_extents(y.size(), rows, D, "attention output"));
    VDT_TRY(check_cache(cache));
    VDT_TRY(check_masks(masks, rows, cache.keys));
    return forward_checked(x, rows, cache, y, ws, masks);
  }

  // The checks of the entry points, in the order that names the root cause first: the tokens'
  // extents (zero rows by name), then their values (a NaN would otherwise surface as scores that
  // look fully masked), and only then what is derived from them.
  static Status check_tokens(Span<const S> x, std::size_t rows, const char* what) noexcept {
    VDT_TRY(check_rows(x.size(), rows, D, what));
    return check_finite(x, what, D);
  }
  // A cache that precompute_kv filled: keys > 0 and room for them.
  static Status check_cache(const KvCache<S>& cache) noexcept {
    if (cache.keys == 0) return Status(Errc::invalid_argument, "attention: the KvCache holds no keys");
    if (cache.keys > max_elements / (2 * static_cast<std::size_t>(D)) || cache.kv.size() < kv_cache_size(cache.keys)) {
      return Status(Errc::shape_mismatch, "attention: the KvCache holds ", cache.kv.size(), " values, its ", cache.keys,
                    " keys need ", kv_cache_size(cache.keys));
    }
    return {};
  }
  // Every mask's extents for rows queries and keys keys, and a float attn_mask free of NaN and
  // +inf (-inf hides a key, as in torch).
  static Status check_masks(const AttentionMasks<S>& masks, std::size_t rows, std::size_t keys) noexcept {
    std::size_t n = 0;
    const bool fits = checked_mul(rows, keys, n);
    if (!masks.attn_mask.empty() && (!fits || masks.attn_mask.size() != n)) {
      return Status(Errc::shape_mismatch, "attn_mask has ", masks.attn_mask.size(), " entries, expected ", rows, " x ", keys);
    }
    if (!masks.attn_mask_bool.empty() && (!fits || masks.attn_mask_bool.size() != n)) {
      return Status(Errc::shape_mismatch, "bool attn_mask has ", masks.attn_mask_bool.size(), " entries, expected ",
                    rows, " x ", keys);
    }
    if (!masks.key_padding_mask.empty() && masks.key_padding_mask.size() != keys) {
      return Status(Errc::shape_mismatch, "key_padding_mask has ", masks.key_padding_mask.size(), " entries, expected ",
                    keys);
    }
    for (std::size_t i = 0; i < masks.attn_mask.size(); ++i) {
      const S v = masks.attn_mask[i];
      if (std::isnan(v) || v == std::numeric_limits<S>::infinity()) {
        return Status(Errc::not_finite, "attn_mask[", i / keys, ", ", i % keys, "] is ", v,
                      " (only -inf may hide a key)");
      }
    }
    return {};
  }

 private:
  // precompute_kv after its checks.
  Status precompute_checked(Span<const S> context, std::size_t keys, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    if (cache.kv.size() < kv_cache_size(keys)) {
      return Status(Errc::capacity_exceeded, "KvCache holds ", cache.kv.size(), " values, ", keys, " keys need ",
                    kv_cache_size(keys));
    }
    cache.keys = keys;
    ScopedMark<S> scope(ws);
    Span<S> k;
    VDT_TRY(ws.take(keys, static_cast<std::size_t>(D), k, "attention keys"));
    VDT_TRY(project(context, keys, 1, k.data(), ws));
    // K^T in 16 x 16 blocks (a plain strided transpose costs as much as the projection).
    constexpr std::size_t B = 16;
    for (std::size_t j0 = 0; j0 < keys; j0 += B) {
      const std::size_t j1 = j0 + B < keys ? j0 + B : keys;
      for (std::size_t c0 = 0; c0 < static_cast<std::size_t>(D); c0 += B) {
        const std::size_t c1 = c0 + B < static_cast<std::size_t>(D) ? c0 + B : static_cast<std::size_t>(D);
        for (std::size_t c = c0; c < c1; ++c) {
          for (std::size_t j = j0; j < j1; ++j) cache.kv[c * keys + j] = k[j * D + c];
        }
      }
    }
    return project(context, keys, 2, cache.kv.data() + keys * D, ws);
  }

  // forward_cached after its checks (rows > 0, a filled cache, masks that fit).
  Status forward_checked(Span<const S> x, std::size_t rows, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                         const AttentionMasks<S>& masks) const noexcept {
    const std::size_t keys = cache.keys;
    ScopedMark<S> scope(ws);
    Span<S> q, scores, o, inv_sums;
    VDT_TRY(ws.take(rows, static_cast<std::size_t>(D), q, "attention queries"));
    VDT_TRY(ws.take(rows, scores_cols(keys), scores, "attention scores"));
    VDT_TRY(ws.take(rows, static_cast<std::size_t>(D), o, "attention heads"));
    VDT_TRY(ws.take(rows, inv_sums, "attention softmax sums"));
    VDT_TRY(project(x, rows, 0, q.data(), ws));
    const S scale = S(1) / std::sqrt(static_cast<S>(head_dim));
    for (S& v : q) v *= scale;
    // Per head, through the few-row kernel: scores [rows x keys] = q_h K_h^T (K^T's rows are
    // contiguous), E = exp(scores - row max), o_h = E V_h / row sum (normalising the head_dim
    // outputs rather than the keys' weights).
    const S* kt = cache.kv.data();
    const S* v = cache.kv.data() + keys * D;
    const auto m = static_cast<Eigen::Index>(rows), n = static_cast<Eigen::Index>(keys), ld = scores_stride(keys);
    for (std::size_t i = 0; i < rows; ++i) {
      for (auto j = n; j < ld; ++j) scores[i * static_cast<std::size_t>(ld) + static_cast<std::size_t>(j)] = S(0);
    }
    for (int h = 0; h < Heads; ++h) {
      const std::size_t off = static_cast<std::size_t>(h * head_dim);
      detail::gemm_small_nn<S>(m, n, head_dim, q.data() + off, D, kt + off * keys, n, scores.data(), ld, false);
      VDT_TRY(softmax_rows(scores, rows, keys, masks, inv_sums, h));
      detail::gemm_small_nn<S>(m, head_dim, n, scores.data(), ld, v + off, D, o.data() + off, D, false);
      for (std::size_t i = 0; i < rows; ++i) {
        Eigen::Map<Eigen::Matrix<S, head_dim, 1>>(o.data() + i * D + off) *= inv_sums[i];
      }
    }
    return out_proj.forward(Span<const S>(o), rows, y, ws);
  }

  void pack_in_proj() noexcept {
    for (int r = 0; r < 3; ++r) packed[r].pack(in_proj_weight.data() + static_cast<std::size_t>(r) * D * D);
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
    constexpr std::size_t L = static_cast<std::size_t>(Eigen::internal::packet_traits<S>::size);
    return round_up_sat(keys, L);
  }
  static constexpr Eigen::Index scores_stride(std::size_t keys) noexcept {
    return static_cast<Eigen::Index>(scores_cols(keys));
  }

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"  // Eigen packet types as template arguments
#endif
  // Each row of scores [rows x keys] (stride scores_stride) becomes exp(row + mask - its maximum),
  // by Eigen's vectorised exp, with exactly 0 for a hidden key (-inf); inv_sums[i] = 1 / row i's sum.
  static Status softmax_rows(Span<S> scores, std::size_t rows, std::size_t keys, const AttentionMasks<S>& masks,
                             Span<S> inv_sums, int head) noexcept {
    using Eigen::internal::padd;
    using Eigen::internal::pandnot;
    using Eigen::internal::pcmp_eq;
    using Eigen::internal::pexp;
    using Eigen::internal::ploadu;
    using Eigen::internal::pmax;
    using Eigen::internal::pset1;
    using Eigen::internal::pstoreu;
    using Eigen::internal::psub;
    using P = typename Eigen::internal::packet_traits<S>::type;
    constexpr std::size_t L = static_cast<std::size_t>(Eigen::internal::packet_traits<S>::size);
    const S neg_inf = -std::numeric_limits<S>::infinity();
    const P p_neg_inf = pset1<P>(neg_inf);
    const auto ld = static_cast<std::size_t>(scores_stride(keys));
    const bool masked = masks.causal || !masks.attn_mask_bool.empty() || !masks.key_padding_mask.empty();
    // The row's last packet reads past the keys into the padding: those lanes count as -inf, by a
    // select in registers (no narrow stores before a wide load, which would stall it).
    const std::size_t last = ld - L;
    const P in_row = Eigen::internal::pcmp_lt(Eigen::internal::plset<P>(S(0)), pset1<P>(static_cast<S>(keys - last)));
    const auto load = [&](const S* row, std::size_t j) {
      const P x = ploadu<P>(row + j);
      return j == last ? Eigen::internal::pselect(in_row, x, p_neg_inf) : x;
    };
    for (std::size_t i = 0; i < rows; ++i) {
      S* row = scores.data() + i * ld;
      if (masked) {
        for (std::size_t j = 0; j < keys; ++j) {
          bool hidden = masks.causal && j > i;
          if (!masks.attn_mask_bool.empty()) hidden = hidden || masks.attn_mask_bool[i * keys + j];
          if (!masks.key_padding_mask.empty()) hidden = hidden || masks.key_padding_mask[j];
          if (hidden) row[j] = neg_inf;
        }
      }
      if (!masks.attn_mask.empty()) {
        for (std::size_t j = 0; j < keys; ++j) row[j] += masks.attn_mask[i * keys + j];
      }
      P pm = p_neg_inf;
      for (std::size_t j = 0; j < ld; j += L) pm = pmax(pm, load(row, j));
      const S max = Eigen::internal::predux_max(pm);
      if (max == neg_inf) return masked_row_status(masks, i, keys, head);
      const P pmax_row = pset1<P>(max);
      P sum = pset1<P>(S(0));
      for (std::size_t j = 0; j < ld; j += L) {
        const P x = load(row, j);
        const P e = pandnot(pexp(psub(x, pmax_row)), pcmp_eq(x, p_neg_inf));
        pstoreu(row + j, e);
        sum = padd(sum, e);
      }
      const S total = Eigen::internal::predux(sum);
      if (!std::isfinite(total)) return not_finite_scores(i, head);  // a NaN or +inf score
      inv_sums[i] = S(1) / total;
    }
    return {};
  }

  // Why every score of query i is -inf: the masks (the caller's error), or finite tokens whose
  // scores overflowed.
  static Status masked_row_status(const AttentionMasks<S>& masks, std::size_t i, std::size_t keys, int head) noexcept {
    for (std::size_t j = 0; j < keys; ++j) {
      bool hidden = masks.causal && j > i;
      if (!masks.attn_mask_bool.empty()) hidden = hidden || masks.attn_mask_bool[i * keys + j];
      if (!masks.key_padding_mask.empty()) hidden = hidden || masks.key_padding_mask[j];
      if (!masks.attn_mask.empty()) hidden = hidden || masks.attn_mask[i * keys + j] == -std::numeric_limits<S>::infinity();
      if (!hidden) return not_finite_scores(i, head);
    }
    return Status(Errc::invalid_argument, "attention: the masks hide every key from query ", i);
  }
  static Status not_finite_scores(std::size_t i, int head) noexcept {
    return Status(Errc::not_finite, "attention: the scores of query ", i, " in head ", head,
                  " are not finite (the tokens are: check the weights and the cached keys)");
  }
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
};

}  // namespace vdt::nn
