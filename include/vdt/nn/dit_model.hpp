// vdt/nn/dit_model.hpp - a whole token DiT as one module, configured at compile time (the
// composite that planners and examples build on, in the style of RTNeural's ModelT).
//
//   h = x_embedder(x) + pos_embed[:, :T]        x [B x T x in_channels], T <= tokens
//   c = t_embedder(t)                           t [B], one model time per item
//   h = block(h, c, cond) for each of depth     CrossDiTBlock (cross_attention) or DiTBlock
//   y = final_layer(h, c)                       y [B x T x out_channels]
// the forward of DiT (Peebles & Xie 2023, facebookresearch/DiT models.py DiT.forward) on a token
// sequence instead of image patches, with an optional cross-attention to condition tokens of
// width hidden (docs/nn.md). The state_dict names are those of the PyTorch mirror
// tools/vdt_torch (vdt_torch.DiT): x_embedder.{weight,bias}, pos_embed [1, tokens, hidden],
// t_embedder.mlp.{0,2}.*, blocks.<i>.*, final_layer.*.
//
// The condition tokens' keys and values are computed once per plan (precompute) into a Cache:
// one set shared by every item (K noise samples of one scene: cond [1 x Nc x hidden]) or one per
// item (B scenes: cond [B x Nc x hidden]); every forward (denoising step) reuses it.
//
//   struct Planner : vdt::nn::DiTConfig { static constexpr int depth = 2; };
//   auto model = std::make_unique<vdt::nn::DiT<Planner>>();      // weights: io::bind(*model, ...)
//   std::vector<float> kv(model->kv_cache_size({1, nc}));
//   std::vector<float> work(model->workspace_size({k, T}, {1, nc}));
//   vdt::Workspace<float> ws(work);
//   vdt::nn::DiT<Planner>::Cache cache;
//   VDT_TRY(model->precompute(cond, {1, nc}, kv, cache, ws));
//   VDT_TRY(model->forward(x, {k, T}, t, cache, y, ws));       // each step
#pragma once

#include <array>
#include <cstddef>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/attention.hpp"
#include "vdt/nn/batch.hpp"
#include "vdt/nn/dit.hpp"
#include "vdt/nn/embedding.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// The defaults a configuration derives from, overriding what it changes (each member is read
// on its own: a config that changes hidden also sets mlp_hidden if it wants 4 x hidden).
struct DiTConfig {
  using scalar = float;
  static constexpr int in_channels = 2;   // per token: a waypoint's (x, y)
  static constexpr int tokens = 8;        // the longest sequence (pos_embed's rows)
  static constexpr int hidden = 128;
  static constexpr int heads = 8;
  static constexpr int depth = 4;
  static constexpr int mlp_hidden = 512;
  static constexpr int out_channels = 2;
  static constexpr int frequency_embedding_size = 256;
  static constexpr bool cross_attention = true;
  using storage = Owned;                  // or Borrowed (nn/params.hpp)
};

template <class Config>
struct DiT {
  using scalar = typename Config::scalar;
  using storage = typename Config::storage;
  using S = scalar;
  static constexpr int in_channels = Config::in_channels;
  static constexpr int tokens = Config::tokens;
  static constexpr int hidden = Config::hidden;
  static constexpr int heads = Config::heads;
  static constexpr int depth = Config::depth;
  static constexpr int mlp_hidden = Config::mlp_hidden;
  static constexpr int out_channels = Config::out_channels;
  static constexpr int frequency_embedding_size = Config::frequency_embedding_size;
  static constexpr bool cross_attention = Config::cross_attention;

  static_assert(std::is_floating_point_v<S>, "DiT<Config>: Config::scalar is float or double");
  static_assert(in_channels > 0 && out_channels > 0, "DiT<Config>: in_channels and out_channels are positive");
  static_assert(tokens > 0, "DiT<Config>: tokens (the longest sequence) is positive");
  static_assert(hidden > 0 && heads > 0 && hidden % heads == 0, "DiT<Config>: heads must divide hidden");
  static_assert(depth > 0 && depth < 1000, "DiT<Config>: depth is 1 .. 999 blocks");
  static_assert(mlp_hidden > 0, "DiT<Config>: mlp_hidden is positive");
  static_assert(frequency_embedding_size >= 2, "DiT<Config>: frequency_embedding_size is at least 2");
  static_assert(is_storage_v<storage>, "DiT<Config>: Config::storage is vdt::nn::Owned or vdt::nn::Borrowed");

  using Attention = MultiheadAttention<S, hidden, heads>;  // its static checks and sizes
  using Block = std::conditional_t<cross_attention, CrossDiTBlock<S, hidden, heads, mlp_hidden, storage>,
                                   DiTBlock<S, hidden, heads, mlp_hidden, storage>>;

  Linear<S, in_channels, hidden, true, storage> x_embedder;
  ParamsOf<storage, S, static_cast<std::size_t>(tokens) * hidden> pos_embed;  // [1 x tokens x hidden]
  TimestepEmbedder<S, hidden, frequency_embedding_size, storage> t_embedder;
  std::array<Block, static_cast<std::size_t>(depth)> blocks;
  FinalLayer<S, hidden, out_channels, storage> final_layer;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(x_embedder.visit_weights(prefixed(f, "x_embedder.")));
    VDT_TRY(f("pos_embed", slot_of(pos_embed), WeightShape{3, {1, tokens, hidden, 0}}));
    VDT_TRY(t_embedder.visit_weights(prefixed(f, "t_embedder.")));
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      char name[16] = "blocks.";  // "blocks.<i>." with i < 1000
      std::size_t n = 7;
      if (i >= 100) name[n++] = static_cast<char>('0' + i / 100);
      if (i >= 10) name[n++] = static_cast<char>('0' + i / 10 % 10);
      name[n++] = static_cast<char>('0' + i % 10);
      name[n++] = '.';
      VDT_TRY(blocks[i].visit_weights(prefixed(f, std::string_view(name, n))));
    }
    return final_layer.visit_weights(prefixed(f, "final_layer."));
  }
  // After writing Owned weight arrays directly (visit_weights does this itself).
  void pack() noexcept {
    x_embedder.pack();
    t_embedder.pack();
    for (Block& b : blocks) b.pack();
    final_layer.pack();
  }

  // Every block's cross-attention keys and values of the condition tokens, in memory the caller
  // provides (kv_cache_size scalars). Holds views; precompute fills it.
  struct Cache {
    std::array<KvCache<S>, static_cast<std::size_t>(depth)> blocks{};
  };

  // Scalars of a Cache for condition tokens [cond.items x cond.rows x hidden] (0 without
  // cross-attention).
  static constexpr std::size_t kv_cache_size(Batch cond) noexcept {
    if constexpr (cross_attention) {
      return mul_sat(Block::kv_cache_size(cond.rows, cond.items), static_cast<std::size_t>(depth));
    } else {
      (void)cond;
      return 0;
    }
  }

  // What forward(x, b, ...) takes, exactly (with the slack): h [b x hidden] and c [items x hidden],
  // then the largest of the embedders, a block and the final layer.
  static constexpr std::size_t forward_workspace_size(Batch b, std::size_t cond_tokens = 0) noexcept {
    return workspace_sum(aligned_count<S>(b.tokens(), static_cast<std::size_t>(hidden)),
                         aligned_count<S>(b.items, static_cast<std::size_t>(hidden)),
                         workspace_max(linear_workspace_size<S, in_channels, hidden>(b.tokens()),
                                       decltype(t_embedder)::workspace_size(b.items), block_workspace_size(b, cond_tokens),
                                       decltype(final_layer)::workspace_size(b)));
  }
  // What precompute(cond, ...) takes, exactly (each block's in turn).
  static constexpr std::size_t precompute_workspace_size(Batch cond) noexcept {
    if constexpr (cross_attention) {
      return Block::precompute_workspace_size(cond);
    } else {
      (void)cond;
      return workspace_slack<S>();
    }
  }
  // One workspace for both (they run one after another): their maximum.
  static constexpr std::size_t workspace_size(Batch b, Batch cond = Batch{0}) noexcept {
    return workspace_max(forward_workspace_size(b, cond.rows), precompute_workspace_size(cond));
  }

  // Each block's keys and values of cond [cond.items x cond.rows x hidden] (cond.items 1: shared
  // by every item of later forwards; otherwise one set per item) into kv (kv_cache_size(cond)
  // scalars), viewed by cache.
  Status precompute(Span<const S> cond, Batch cond_tokens, Span<S> kv, Cache& cache, Workspace<S>& ws) const noexcept {
    if constexpr (!cross_attention) {
      return Status(Errc::invalid_argument, "DiT: a model without cross-attention has no condition tokens");
    } else {
      VDT_TRY(Attention::check_tokens(cond, cond_tokens, "DiT condition tokens"));
      if (kv.size() < kv_cache_size(cond_tokens)) {
        return Status(Errc::capacity_exceeded, "DiT: the key/value memory holds ", kv.size(), " scalars, ",
                      cond_tokens.items, " x ", cond_tokens.rows, " condition tokens need ", kv_cache_size(cond_tokens));
      }
      const std::size_t per_block = Block::kv_cache_size(cond_tokens.rows, cond_tokens.items);
      for (std::size_t i = 0; i < blocks.size(); ++i) {
        KvCache<S>& c = cache.blocks[i];
        c = KvCache<S>{Span<S>(kv.data() + i * per_block, per_block), 0, 1};
        VDT_TRY(blocks[i].precompute(cond, cond_tokens, c, ws));
      }
      return {};
    }
  }

  // y [items x T x out_channels] from x [items x T x in_channels] (b = {items, T}, T <= tokens),
  // t [items] (model times) and, with cross-attention, the cache of precompute (shared or one per
  // item).
  // (Each overload exists only for the configs it fits: a template, so that an explicit
  // instantiation of the class does not reach the other one.)
  template <bool Cross = cross_attention, std::enable_if_t<Cross, int> = 0>
  Status forward(Span<const S> x, Batch b, Span<const S> t, const Cache& cond, Span<S> y, Workspace<S>& ws) const noexcept {
    return forward_impl(x, b, t, &cond, y, ws);
  }
  // The same without cross-attention.
  template <bool Cross = cross_attention, std::enable_if_t<!Cross, int> = 0>
  Status forward(Span<const S> x, Batch b, Span<const S> t, Span<S> y, Workspace<S>& ws) const noexcept {
    return forward_impl(x, b, t, nullptr, y, ws);
  }

 private:
  static constexpr std::size_t block_workspace_size(Batch b, std::size_t cond_tokens) noexcept {
    if constexpr (cross_attention) {
      return Block::forward_workspace_size(b, cond_tokens);
    } else {
      (void)cond_tokens;
      return Block::workspace_size(b);
    }
  }

  Status forward_impl(Span<const S> x, Batch b, Span<const S> t, const Cache* cond, Span<S> y,
                      Workspace<S>& ws) const noexcept {
    VDT_TRY(check_batch(x.size(), b, in_channels, "DiT input"));
    if (b.rows > static_cast<std::size_t>(tokens)) {
      return Status(Errc::invalid_argument, "DiT input has ", b.rows, " tokens, pos_embed has ", tokens);
    }
    VDT_TRY(check_finite(x, "DiT input", in_channels));
    VDT_TRY(check_extents(t.size(), b.items, 1, "DiT timesteps"));
    VDT_TRY(check_finite(t, "DiT timesteps"));
    VDT_TRY(check_batch(y.size(), b, out_channels, "DiT output"));
    if constexpr (cross_attention) {
      for (const KvCache<S>& kv : cond->blocks) VDT_TRY(Attention::check_cache(kv, b.items));
    }
    ScopedMark<S> scope(ws);
    Span<S> h, c;
    const std::size_t n = b.tokens(), d = static_cast<std::size_t>(hidden);
    VDT_TRY(ws.take(n, d, h, "DiT tokens"));
    VDT_TRY(ws.take(b.items, d, c, "DiT conditioning"));
    VDT_TRY(x_embedder.forward(x, n, h, ws));
    for (std::size_t item = 0; item < b.items; ++item) {
      for (std::size_t r = 0; r < b.rows; ++r) {
        S* row = h.data() + (item * b.rows + r) * d;
        const S* pos = pos_embed.data() + r * d;
        for (std::size_t i = 0; i < d; ++i) row[i] += pos[i];
      }
    }
    VDT_TRY(t_embedder.forward(t, c, ws));
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      if constexpr (cross_attention) {
        VDT_TRY(blocks[i].forward(h, b, Span<const S>(c), cond->blocks[i], ws));
      } else {
        VDT_TRY(blocks[i].forward(h, b, Span<const S>(c), ws));
      }
    }
    return final_layer.forward(Span<const S>(h), b, Span<const S>(c), y, ws);
  }
};

}  // namespace vdt::nn
