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
// whose keys are all hidden is refused (torch would return NaN for it).
//
// Cross-attention to static conditions (BEV and context tokens) computes their keys and values
// once per plan into a KvCache (precompute_kv), and every denoising step reuses it
// (forward_cached); forward(x, context) does both.
#pragma once

#include <cmath>
#include <cstddef>
#include <limits>

#include <Eigen/Core>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

namespace detail {

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"  // Eigen packet types as template arguments
#endif
// row[j] = sum_d q[d] kt[d][j] for j < keys (kt row-major [hd x ld]): blocks of 8 packets of keys
// accumulate in registers over d and are stored once.
template <class S, int HeadDim>
void scores_row(const S* q, const S* kt, std::size_t ld, std::size_t keys, S* row) noexcept {
  using Eigen::internal::pmadd;
  using Eigen::internal::ploadu;
  using Eigen::internal::pset1;
  using Eigen::internal::pstoreu;
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr std::size_t L = static_cast<std::size_t>(Eigen::internal::packet_traits<S>::size);
  constexpr std::size_t B = 8 * L;
  std::size_t j0 = 0;
  for (; j0 + B <= keys; j0 += B) {
    P acc[8];
    for (P& a : acc) a = pset1<P>(S(0));
    for (int d = 0; d < HeadDim; ++d) {
      const P qd = pset1<P>(q[d]);
      const S* k = kt + static_cast<std::size_t>(d) * ld + j0;
      for (std::size_t z = 0; z < 8; ++z) acc[z] = pmadd(qd, ploadu<P>(k + z * L), acc[z]);
    }
    for (std::size_t z = 0; z < 8; ++z) pstoreu(row + j0 + z * L, acc[z]);
  }
  for (std::size_t j = j0; j < keys; ++j) {
    S sum = 0;
    for (int d = 0; d < HeadDim; ++d) sum += q[d] * kt[static_cast<std::size_t>(d) * ld + j];
    row[j] = sum;
  }
}
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

}  // namespace detail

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

template <class S, int D, int Heads, AttentionNames Names = AttentionNames::torch_mha>
struct MultiheadAttention {
  static_assert(D > 0 && Heads > 0 && D % Heads == 0, "MultiheadAttention<S, D, Heads>: Heads must divide D");
  static constexpr int head_dim = D / Heads;

  Params<S, static_cast<std::size_t>(3 * D) * D> in_proj_weight;  // [3D x D]: rows [W_q; W_k; W_v]
  Params<S, 3 * D> in_proj_bias;
  Linear<S, D, D> out_proj;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    const bool timm = Names == AttentionNames::timm;
    VDT_TRY(f(timm ? "qkv.weight" : "in_proj_weight", in_proj_weight.data(), shape_of(3 * D, D)));
    VDT_TRY(f(timm ? "qkv.bias" : "in_proj_bias", in_proj_bias.data(), shape_of(3 * D)));
    return out_proj.visit_weights(prefixed(f, timm ? "proj." : "out_proj."));
  }

  static constexpr std::size_t kv_cache_size(std::size_t keys) noexcept { return keys * 2 * static_cast<std::size_t>(D); }
  static constexpr std::size_t workspace_size(std::size_t queries, std::size_t keys) noexcept {
    return aligned_count<S>(kv_cache_size(keys)) + aligned_count<S>(keys * static_cast<std::size_t>(D)) +
           aligned_count<S>(queries * 3 * static_cast<std::size_t>(D)) +
           aligned_count<S>(queries * keys) + aligned_count<S>(queries * static_cast<std::size_t>(D)) +
           gemm_workspace_size<S>();
  }

  // Keys and values of the context tokens [keys x D] into cache.kv [keys x 2D].
  Status precompute_kv(Span<const S> context, std::size_t keys, KvCache<S>& cache, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_tokens(context.size(), keys, D, "attention context"));
    if (cache.kv.size() < kv_cache_size(keys)) {
      return Status(Errc::capacity_exceeded, "KvCache holds ", cache.kv.size(), " values, ", keys, " keys need ",
                    kv_cache_size(keys));
    }
    cache.keys = keys;
    ScopedMark<S> scope(ws);
    Span<S> k;
    VDT_TRY(ws.take(keys * static_cast<std::size_t>(D), k, "attention keys"));
    VDT_TRY(project(context, keys, D, D, k.data(), ws));
    for (std::size_t j = 0; j < keys; ++j) {
      for (std::size_t c = 0; c < static_cast<std::size_t>(D); ++c) cache.kv[c * keys + j] = k[j * D + c];
    }
    return project(context, keys, 2 * D, D, cache.kv.data() + keys * D, ws);
  }

  // Self-attention: keys and values from x itself.
  Status forward(Span<const S> x, std::size_t rows, Span<S> y, Workspace<S>& ws,
                 const AttentionMasks<S>& masks = {}) const noexcept {
    ScopedMark<S> scope(ws);
    VDT_TRY(check_tokens(x.size(), rows, D, "attention input"));
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(rows), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_kv(x, rows, cache, ws));
    return forward_cached(x, rows, cache, y, ws, masks);
  }

  // Cross-attention to context [keys x D].
  Status forward(Span<const S> x, std::size_t rows, Span<const S> context, std::size_t keys, Span<S> y,
                 Workspace<S>& ws, const AttentionMasks<S>& masks = {}) const noexcept {
    ScopedMark<S> scope(ws);
    KvCache<S> cache;
    VDT_TRY(ws.take(kv_cache_size(keys), cache.kv, "attention keys/values"));
    VDT_TRY(precompute_kv(context, keys, cache, ws));
    return forward_cached(x, rows, cache, y, ws, masks);
  }

  // Attention of x [rows x D] to the cached keys and values; y [rows x D] (must not alias x).
  Status forward_cached(Span<const S> x, std::size_t rows, const KvCache<S>& cache, Span<S> y, Workspace<S>& ws,
                        const AttentionMasks<S>& masks = {}) const noexcept {
    VDT_TRY(check_tokens(x.size(), rows, D, "attention input"));
    VDT_TRY(check_tokens(y.size(), rows, D, "attention output"));
    const std::size_t keys = cache.keys;
    VDT_TRY(check_masks(masks, rows, keys));
    if (rows == 0) return {};
    ScopedMark<S> scope(ws);
    Span<S> q, scores, o;
    VDT_TRY(ws.take(rows * static_cast<std::size_t>(D), q, "attention queries"));
    VDT_TRY(ws.take(rows * keys, scores, "attention scores"));
    VDT_TRY(ws.take(rows * static_cast<std::size_t>(D), o, "attention heads"));
    VDT_TRY(project(x, rows, 0, D, q.data(), ws));
    const S scale = S(1) / std::sqrt(static_cast<S>(head_dim));
    for (S& v : q) v *= scale;
    // Per head: each query's scores are hd contiguous axpys over the rows of K^T, and the outputs
    // of up to 8 queries accumulate side by side (8 independent fixed-size accumulators).
    using HeadVec = Eigen::Matrix<S, head_dim, 1>;
    const S* kt = cache.kv.data();
    const S* v = cache.kv.data() + keys * D;
    for (int h = 0; h < Heads; ++h) {
      const std::size_t off = static_cast<std::size_t>(h * head_dim);
      for (std::size_t i = 0; i < rows; ++i) {
        detail::scores_row<S, head_dim>(q.data() + i * D + off, kt + off * keys, keys, keys, scores.data() + i * keys);
      }
      VDT_TRY(softmax_rows(scores, rows, keys, masks));
      constexpr std::size_t kBlock = 8;
      for (std::size_t i0 = 0; i0 < rows; i0 += kBlock) {
        const std::size_t nb = rows - i0 < kBlock ? rows - i0 : kBlock;
        HeadVec acc[kBlock];
        for (std::size_t b = 0; b < nb; ++b) acc[b].setZero();
        for (std::size_t j = 0; j < keys; ++j) {
          const Eigen::Map<const HeadVec> vj(v + j * D + off);
          for (std::size_t b = 0; b < nb; ++b) acc[b] += scores[(i0 + b) * keys + j] * vj;
        }
        for (std::size_t b = 0; b < nb; ++b) Eigen::Map<HeadVec>(o.data() + (i0 + b) * D + off) = acc[b];
      }
    }
    return out_proj.forward(Span<const S>(o), rows, y, ws);
  }

 private:
  // out [rows x cols] = in [rows x D] W[first .. first + cols)^T + b[first ..].
  Status project(Span<const S> in, std::size_t rows, int first, int cols, S* out, Workspace<S>& ws) const noexcept {
    const auto m = static_cast<Eigen::Index>(rows);
    const S* w = in_proj_weight.data() + first * D;
    if (m <= kGemmSmallRows) {
      const Eigen::Index done = detail::gemm_small_nt_tiles<S, D>(m, cols, in.data(), w, out, cols, false);
      if (done < cols) detail::gemm_small(m, cols - done, D, in.data(), D, w + done * D, D, Op::transpose, out + done, cols, false);
    } else {
      VDT_TRY(gemm<S>(m, cols, D, in.data(), D, w, D, Op::transpose, out, cols, false, ws));
    }
    Eigen::Map<Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> om(out, m, cols);
    om.rowwise() += Eigen::Map<const Eigen::Matrix<S, 1, Eigen::Dynamic>>(in_proj_bias.data() + first, cols);
    return {};
  }

  static Status check_masks(const AttentionMasks<S>& masks, std::size_t rows, std::size_t keys) noexcept {
    if (!masks.attn_mask.empty() && masks.attn_mask.size() != rows * keys) {
      return Status(Errc::shape_mismatch, "attn_mask has ", masks.attn_mask.size(), " entries, expected ", rows, " x ", keys);
    }
    if (!masks.attn_mask_bool.empty() && masks.attn_mask_bool.size() != rows * keys) {
      return Status(Errc::shape_mismatch, "bool attn_mask has ", masks.attn_mask_bool.size(), " entries, expected ",
                    rows, " x ", keys);
    }
    if (!masks.key_padding_mask.empty() && masks.key_padding_mask.size() != keys) {
      return Status(Errc::shape_mismatch, "key_padding_mask has ", masks.key_padding_mask.size(), " entries, expected ",
                    keys);
    }
    return {};
  }

  static Status softmax_rows(Span<S> scores, std::size_t rows, std::size_t keys, const AttentionMasks<S>& masks) noexcept {
    const S neg_inf = -std::numeric_limits<S>::infinity();
    const bool masked = masks.causal || !masks.attn_mask_bool.empty() || !masks.key_padding_mask.empty();
    using Row = Eigen::Array<S, Eigen::Dynamic, 1>;
    for (std::size_t i = 0; i < rows; ++i) {
      S* row = scores.data() + i * keys;
      if (masked) {
        for (std::size_t j = 0; j < keys; ++j) {
          bool hidden = masks.causal && j > i;
          if (!masks.attn_mask_bool.empty()) hidden = hidden || masks.attn_mask_bool[i * keys + j];
          if (!masks.key_padding_mask.empty()) hidden = hidden || masks.key_padding_mask[j];
          if (hidden) row[j] = neg_inf;
        }
      }
      Eigen::Map<Row> r(row, static_cast<Eigen::Index>(keys));
      if (!masks.attn_mask.empty()) r += Eigen::Map<const Row>(masks.attn_mask.data() + i * keys, r.size());
      const S max = r.maxCoeff();
      if (!(max > neg_inf)) {
        return Status(Errc::invalid_argument, "attention: the masks hide every key from query ", i);
      }
      // Eigen's vectorised exp; a hidden key (-inf) gets exactly 0.
      r = (r - max).exp();
      r *= S(1) / r.sum();
    }
    return {};
  }
};

}  // namespace vdt::nn
