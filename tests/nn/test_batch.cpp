// nn batches and sizes: every block with B items (per-item conditioning, per-item and shared
// condition tokens) and the DiT<Config> composite against the batched PyTorch mirror
// (tools/vdt_torch through tools/gen_nn_reference.py, regenerated in every test run); a batch
// against its items one at a time; attention that never crosses items; workspace_size() equal to
// what a forward takes; bad batch extents named.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdint>
#include <initializer_list>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "nn_reference.hpp"
#include "vdt/core/random.hpp"
#include "vdt/io.hpp"
#include "vdt/nn.hpp"

namespace nn = vdt::nn;

// Everything below in a namespace of its own: test_nn_kernels.cpp compiles this file and its
// sibling as one translation unit.
namespace nn_batch_test {

namespace {

constexpr int D = 128, Heads = 8;
constexpr std::size_t Tokens = 8, Cond = 32, B = 3;

using nn_reference::Case;
using nn_reference::scaled_err;
using nn_reference::tolerance;

using nn_reference::check;

template <class S>
struct Scratch {
  std::vector<S> memory = std::vector<S>(1 << 21);
  nn::Workspace<S> ws{vdt::Span<S>(memory)};
};

template <class S>
void random_fill(S* p, std::size_t n, std::uint64_t seed, double scale = 1.0) {
  vdt::PhiloxStream rng(seed);
  for (std::size_t i = 0; i < n; ++i) p[i] = static_cast<S>(scale * rng.normal<double>());
}

template <class S>
S* data_of(S* p) {
  return p;
}
template <class S>
S* data_of(nn::PackedSlot<S> p) {
  return p.data;
}

template <class M>
std::unique_ptr<M> random_module(std::uint64_t seed) {
  auto m = std::make_unique<M>();
  const auto fill = [&](std::string_view, auto slot, nn::WeightShape shape) {
    random_fill(data_of(slot), static_cast<std::size_t>(shape.numel()), seed++, 0.1);
    return vdt::Status{};
  };
  REQUIRE(m->visit_weights(fill).is_ok());
  return m;
}

// Memory whose first element is 64-byte aligned, so a Workspace over it skips nothing and its
// high_water() is exactly what the forward took.
template <class S>
struct Aligned {
  std::vector<S> storage;
  vdt::Span<S> span;
  explicit Aligned(std::size_t n, std::size_t offset = 0) : storage(n + 64 + offset) {
    const auto address = reinterpret_cast<std::uintptr_t>(storage.data());
    const std::size_t skip = (64 - address % 64) % 64 / sizeof(S);
    span = vdt::Span<S>(storage.data() + skip + offset, n);
  }
};

}  // namespace

// ---- parity with the batched mirror -------------------------------------------------------------

TEST_CASE_TEMPLATE("batched blocks match the PyTorch mirror: per-item c, per-item and shared condition tokens", S,
                   float, double) {
  const bool f32 = sizeof(S) == 4;
  Scratch<S> s;
  const nn::Batch b{B, Tokens};
  {
    const auto c = Case::open("dit_block_batched", f32);
    auto m = std::make_unique<nn::DiTBlock<S, D, Heads>>();
    c->load(*m);
    auto x = c->template get<S>("x");
    const auto cv = c->template get<S>("c");
    REQUIRE(m->forward(vdt::Span<S>(x), b, cv, s.ws).is_ok());
    check("dit_block_batched", x, c->template get<S>("y"));
  }
  for (const bool shared : {false, true}) {
    const auto c = Case::open(shared ? "cross_dit_block_batched_shared" : "cross_dit_block_batched", f32);
    auto m = std::make_unique<nn::CrossDiTBlock<S, D, Heads>>();
    c->load(*m);
    auto x = c->template get<S>("x");
    const auto ctx = c->template get<S>("context");
    const nn::Batch cond{shared ? std::size_t{1} : B, Cond};
    std::vector<S> kv(m->kv_cache_size(cond.rows, cond.items));
    nn::KvCache<S> cache{vdt::Span<S>(kv), 0};
    REQUIRE(m->precompute(ctx, cond, cache, s.ws).is_ok());
    CHECK(cache.items == cond.items);
    const auto cv = c->template get<S>("c");
    REQUIRE(m->forward(vdt::Span<S>(x), b, cv, cache, s.ws).is_ok());
    check(shared ? "cross_dit_block_batched_shared" : "cross_dit_block_batched", x, c->template get<S>("y"));
  }
  {
    const auto c = Case::open("final_layer_batched", f32);
    auto m = std::make_unique<nn::FinalLayer<S, D, 2>>();
    c->load(*m);
    std::vector<S> y(B * Tokens * 2);
    const auto x = c->template get<S>("x");
    const auto cv = c->template get<S>("c");
    REQUIRE(m->forward(x, b, cv, y, s.ws).is_ok());
    check("final_layer_batched", y, c->template get<S>("y"));
  }
}

namespace {
template <class S, bool Cross>
using SmallDiT = nn_reference::MirrorDiT<S, Cross>;
}  // namespace

TEST_CASE_TEMPLATE("DiT<Config> matches vdt_torch.DiT: per-item timesteps, per-item and shared condition tokens", S,
                   float, double) {
  const bool f32 = sizeof(S) == 4;
  Scratch<S> s;
  constexpr std::size_t T = 6, Nc = 10;
  for (const char* name : {"dit_model", "dit_model_shared_cond"}) {
    const auto c = Case::open(name, f32);
    using Model = nn::DiT<SmallDiT<S, true>>;
    auto m = std::make_unique<Model>();
    c->load(*m);
    const auto ctx = c->template get<S>("context");
    const nn::Batch cond{ctx.size() / (Nc * 64), Nc};
    CHECK(cond.items == (std::string(name) == "dit_model" ? B : 1));
    std::vector<S> kv(Model::kv_cache_size(cond));
    typename Model::Cache cache;
    REQUIRE(m->precompute(ctx, cond, kv, cache, s.ws).is_ok());
    std::vector<S> y(B * T * 2);
    const auto t = c->template get<S>("t");
    const auto x = c->template get<S>("x");
    REQUIRE(m->forward(x, {B, T}, t, cache, y, s.ws).is_ok());
    check(name, y, c->template get<S>("y"), tolerance<S>());
    // The timestep embedder alone, batched.
    std::vector<S> temb(B * 64);
    REQUIRE(m->t_embedder.forward(vdt::Span<const S>(t), vdt::Span<S>(temb), s.ws).is_ok());
    check("dit_model t_embedder", temb, c->template get<S>("y.t_embedder"), tolerance<S>());
  }
  {
    const auto c = Case::open("dit_model_self", f32);
    using Model = nn::DiT<SmallDiT<S, false>>;
    auto m = std::make_unique<Model>();
    c->load(*m);
    std::vector<S> y(B * T * 2);
    const auto x = c->template get<S>("x");
    const auto t = c->template get<S>("t");
    REQUIRE(m->forward(x, {B, T}, t, y, s.ws).is_ok());
    check("dit_model_self", y, c->template get<S>("y"), tolerance<S>());
    // Fewer tokens than pos_embed has: the first T rows of it (the mirror's pos_embed[:, :T]).
    std::vector<S> x4, want(B * 4 * 2), got(B * 4 * 2);
    for (std::size_t item = 0; item < B; ++item) x4.insert(x4.end(), x.begin() + static_cast<std::ptrdiff_t>(item * T * 2),
                                                           x.begin() + static_cast<std::ptrdiff_t>(item * T * 2 + 8));
    REQUIRE(m->forward(x4, {B, 4}, t, got, s.ws).is_ok());
    // The same model on each item alone gives the same values (self-attention over 4 tokens).
    for (std::size_t item = 0; item < B; ++item) {
      const std::vector<S> xi(x4.begin() + static_cast<std::ptrdiff_t>(item * 8), x4.begin() + static_cast<std::ptrdiff_t>(item * 8 + 8));
      const S ti = t[item];
      std::vector<S> yi(8);
      REQUIRE(m->forward(xi, {1, 4}, vdt::Span<const S>(&ti, 1), yi, s.ws).is_ok());
      std::copy(yi.begin(), yi.end(), want.begin() + static_cast<std::ptrdiff_t>(item * 8));
    }
    check("dit_model_self, 4 of 6 tokens, batch vs items", got, want, tolerance<S>());
  }
}

// ---- a batch against its items -----------------------------------------------------------------

// A batch of 16 items (8 tokens, d = 128) against 16 calls of one item. The per-item parts
// (scores, softmax, values) run the same code on the same numbers. The row-wise products run on
// 128 rows instead of 8: with packed weights and 8 rows per item (a multiple of the register tile's
// height, detail::kPackedRows = 4 or 8) each row goes through the same tile code in both, so the
// attention is equal bit for bit. The adaLN product is not: it has 16 rows in the batch and 1 per
// single call, and the few-row kernel splits the depth of a 1-row tile over 4 partial sums (to
// hide the FMA latency) where a 4-row tile needs none, so the same dot product is summed in
// another order. The blocks are therefore compared within the float tolerance, 1e-5 of the scale.
TEST_CASE_TEMPLATE("a batch equals its items one at a time; attention never crosses items", S, float, double) {
  constexpr std::size_t K = 16, T = Tokens, Nc = 20;
  const nn::Batch b{K, T};
  Scratch<S> s;
  std::vector<S> x(K * T * D), c(K * D), ctx(K * Nc * D);
  random_fill(x.data(), x.size(), 1);
  random_fill(c.data(), c.size(), 2);
  random_fill(ctx.data(), ctx.size(), 3);
  // Item i of a batch [items x n]: a view, or a copy to change.
  const auto item = [](const std::vector<S>& v, std::size_t i, std::size_t n) { return vdt::Span<const S>(v.data() + i * n, n); };
  const auto copy = [](const std::vector<S>& v, std::size_t i, std::size_t n) {
    return std::vector<S>(v.begin() + static_cast<std::ptrdiff_t>(i * n), v.begin() + static_cast<std::ptrdiff_t>((i + 1) * n));
  };
  const bool exact_rows = VDT_NN_PACKED_WEIGHTS && T % static_cast<std::size_t>(nn::detail::kPackedRows) == 0;
  {  // attention: self, cross to one context per item, cross to one shared context
    auto att = random_module<nn::MultiheadAttention<S, D, Heads>>(10);
    std::vector<S> y(x.size()), y1(T * D);
    for (int mode = 0; mode < 3; ++mode) {
      CAPTURE(mode);
      if (mode == 0) REQUIRE(att->forward(x, b, y, s.ws).is_ok());
      if (mode == 1) REQUIRE(att->forward(x, b, ctx, {K, Nc}, y, s.ws).is_ok());
      if (mode == 2) REQUIRE(att->forward(x, b, item(ctx, 0, Nc * D), {1, Nc}, y, s.ws).is_ok());
      std::vector<S> want;
      for (std::size_t i = 0; i < K; ++i) {
        const auto xi = copy(x, i, T * D);
        if (mode == 0) REQUIRE(att->forward(xi, T, y1, s.ws).is_ok());
        if (mode == 1) REQUIRE(att->forward(xi, T, item(ctx, i, Nc * D), Nc, y1, s.ws).is_ok());
        if (mode == 2) REQUIRE(att->forward(xi, T, item(ctx, 0, Nc * D), Nc, y1, s.ws).is_ok());
        want.insert(want.end(), y1.begin(), y1.end());
      }
      CHECK(scaled_err(y, want) <= tolerance<S>());
      if (exact_rows) CHECK(y == want);
    }
  }
  {  // the cross-attention block, per-item and shared caches; then the DiT block and final layer
    auto block = random_module<nn::CrossDiTBlock<S, D, Heads>>(20);
    for (const bool shared : {false, true}) {
      CAPTURE(shared);
      const nn::Batch cond{shared ? std::size_t{1} : K, Nc};
      std::vector<S> kv(block->kv_cache_size(cond.rows, cond.items)), kv1(block->kv_cache_size(Nc));
      nn::KvCache<S> cache{vdt::Span<S>(kv), 0}, cache1{vdt::Span<S>(kv1), 0};
      REQUIRE(block->precompute(shared ? item(ctx, 0, Nc * D) : vdt::Span<const S>(ctx), cond, cache, s.ws).is_ok());
      auto y = x;
      REQUIRE(block->forward(vdt::Span<S>(y), b, c, cache, s.ws).is_ok());
      std::vector<S> want;
      for (std::size_t i = 0; i < K; ++i) {
        REQUIRE(block->precompute(item(ctx, shared ? 0 : i, Nc * D), Nc, cache1, s.ws).is_ok());
        auto yi = copy(x, i, T * D);
        REQUIRE(block->forward(vdt::Span<S>(yi), T, item(c, i, D), cache1, s.ws).is_ok());
        want.insert(want.end(), yi.begin(), yi.end());
      }
      CHECK(scaled_err(y, want) <= tolerance<S>());
      // Another item's tokens, conditioning or context change no bit of item 0's output.
      auto x2 = x, c2 = c, ctx2 = ctx;
      for (std::size_t e = T * D; e < x2.size(); ++e) x2[e] = S(3) * x2[e] + S(1);
      for (std::size_t e = D; e < c2.size(); ++e) c2[e] = -c2[e];
      for (std::size_t e = Nc * D; e < ctx2.size(); ++e) ctx2[e] = S(2) * ctx2[e];
      REQUIRE(block->precompute(shared ? item(ctx2, 0, Nc * D) : vdt::Span<const S>(ctx2), cond, cache, s.ws).is_ok());
      REQUIRE(block->forward(vdt::Span<S>(x2), b, c2, cache, s.ws).is_ok());
      CHECK(copy(x2, 0, T * D) == copy(y, 0, T * D));
    }
    auto dit = random_module<nn::DiTBlock<S, D, Heads>>(30);
    auto y = x;
    REQUIRE(dit->forward(vdt::Span<S>(y), b, c, s.ws).is_ok());
    auto fin = random_module<nn::FinalLayer<S, D, 2>>(40);
    std::vector<S> out(K * T * 2), out1(T * 2), want, want_out;
    REQUIRE(fin->forward(x, b, c, out, s.ws).is_ok());
    for (std::size_t i = 0; i < K; ++i) {
      auto yi = copy(x, i, T * D);
      REQUIRE(dit->forward(vdt::Span<S>(yi), T, item(c, i, D), s.ws).is_ok());
      want.insert(want.end(), yi.begin(), yi.end());
      REQUIRE(fin->forward(item(x, i, T * D), T, item(c, i, D), out1, s.ws).is_ok());
      want_out.insert(want_out.end(), out1.begin(), out1.end());
    }
    CHECK(scaled_err(y, want) <= tolerance<S>());
    CHECK(scaled_err(out, want_out) <= tolerance<S>());
    // The timestep embedder: one product per layer for the batch, the values of one at a time.
    auto temb = random_module<nn::TimestepEmbedder<S, D>>(50);
    std::vector<S> t(K), e(K * D), e1(D), want_e;
    for (std::size_t i = 0; i < K; ++i) t[i] = static_cast<S>(61.5 * static_cast<double>(i));
    REQUIRE(temb->forward(vdt::Span<const S>(t), vdt::Span<S>(e), s.ws).is_ok());
    for (std::size_t i = 0; i < K; ++i) {
      REQUIRE(temb->forward(t[i], e1, s.ws).is_ok());
      want_e.insert(want_e.end(), e1.begin(), e1.end());
    }
    CHECK(scaled_err(e, want_e) <= tolerance<S>());
  }
}

TEST_CASE("per-item masks: each item's own mask, equal to that item alone") {
  constexpr std::size_t K = 3, T = 5, Nc = 7;
  auto att = random_module<nn::MultiheadAttention<float, D, Heads>>(60);
  Scratch<float> s;
  std::vector<float> x(K * T * D), ctx(K * Nc * D), y(x.size()), y1(T * D), add(K * T * Nc);
  random_fill(x.data(), x.size(), 61);
  random_fill(ctx.data(), ctx.size(), 62);
  random_fill(add.data(), add.size(), 63);
  bool pad[K * Nc] = {};
  pad[0 * Nc + 2] = pad[1 * Nc + 6] = pad[2 * Nc + 0] = pad[2 * Nc + 1] = true;
  nn::AttentionMasks<float> masks;
  masks.key_padding_mask = vdt::Span<const bool>(pad, K * Nc);
  masks.attn_mask = add;
  REQUIRE(att->forward(x, {K, T}, ctx, {K, Nc}, y, s.ws, masks).is_ok());
  std::vector<float> want;
  for (std::size_t i = 0; i < K; ++i) {
    nn::AttentionMasks<float> mi;
    mi.key_padding_mask = vdt::Span<const bool>(pad + i * Nc, Nc);
    mi.attn_mask = vdt::Span<const float>(add.data() + i * T * Nc, T * Nc);
    const std::vector<float> xi(x.begin() + static_cast<std::ptrdiff_t>(i * T * D), x.begin() + static_cast<std::ptrdiff_t>((i + 1) * T * D));
    const std::vector<float> ci(ctx.begin() + static_cast<std::ptrdiff_t>(i * Nc * D), ctx.begin() + static_cast<std::ptrdiff_t>((i + 1) * Nc * D));
    REQUIRE(att->forward(xi, T, ci, Nc, y1, s.ws, mi).is_ok());
    want.insert(want.end(), y1.begin(), y1.end());
  }
  CHECK(scaled_err(y, want) <= 1e-5);
  // A causal self-attention mask is per query position, within each item.
  nn::AttentionMasks<float> causal;
  causal.causal = true;
  REQUIRE(att->forward(x, {K, T}, y, s.ws, causal).is_ok());
  want.clear();
  for (std::size_t i = 0; i < K; ++i) {
    const std::vector<float> xi(x.begin() + static_cast<std::ptrdiff_t>(i * T * D), x.begin() + static_cast<std::ptrdiff_t>((i + 1) * T * D));
    REQUIRE(att->forward(xi, T, y1, s.ws, causal).is_ok());
    want.insert(want.end(), y1.begin(), y1.end());
  }
  CHECK(scaled_err(y, want) <= 1e-5);
  // Item 2 hides every key of its query 4: named with the item.
  std::fill(add.begin() + static_cast<std::ptrdiff_t>(2 * T * Nc + 4 * Nc), add.begin() + static_cast<std::ptrdiff_t>(2 * T * Nc + 5 * Nc),
            -INFINITY);
  CHECK(std::string(att->forward(x, {K, T}, ctx, {K, Nc}, y, s.ws, masks).message()) ==
        "attention: the masks hide every key from query 4 of item 2");
}

// ---- workspace sizes ------------------------------------------------------------------------------

namespace {

// A forward's workspace: workspace_size() scalars are enough from any start (the slack covers
// the alignment skip), and from an aligned start its high_water() is the size minus the slack,
// exactly: no piece counted that the forward does not take. One scalar less than the pieces fails.
template <class S, class Run>
void check_exact(const char* what, std::size_t size, Run&& run) {
  const std::string name = what;
  CAPTURE(name);
  REQUIRE(size >= nn::workspace_slack<S>());
  Aligned<S> aligned(size);
  nn::Workspace<S> ws(aligned.span);
  {
    vdt::testing::AllocationScope scope;
    REQUIRE(run(ws).is_ok());
    CHECK(scope.counts().total() == 0);
  }
  CHECK(ws.high_water() + nn::workspace_slack<S>() == size);
  Aligned<S> shifted(size, 1);  // one scalar past an aligned address: the most skip there is
  nn::Workspace<S> ws_shifted(shifted.span);
  CHECK(run(ws_shifted).is_ok());
  if (size == nn::workspace_slack<S>()) return;  // nothing taken (a Linear at few rows): nothing to be short of
  Aligned<S> short_by_one(size - nn::workspace_slack<S>() - 1);
  nn::Workspace<S> ws_short(short_by_one.span);
  CHECK(run(ws_short).code() == vdt::Errc::capacity_exceeded);
}

template <class S, int Dim>
void check_sizes_at(std::size_t items, std::size_t rows) {
  CAPTURE(Dim);
  CAPTURE(items);
  CAPTURE(rows);
  constexpr int H = 4;
  const nn::Batch b{items, rows};
  const std::size_t n = b.tokens(), keys = 2 * rows + 3;
  std::vector<S> x(n * Dim), y(n * Dim), c(items * Dim), ctx(items * keys * Dim), out(n * 3), t(items);
  random_fill(x.data(), x.size(), 100 + n);
  random_fill(c.data(), c.size(), 200 + items);
  random_fill(ctx.data(), ctx.size(), 300 + keys);
  for (std::size_t i = 0; i < items; ++i) t[i] = static_cast<S>(10 * i);

  using Mha = nn::MultiheadAttention<S, Dim, H>;
  auto att = random_module<Mha>(1);
  check_exact<S>("attention, self", Mha::workspace_size(b, b), [&](nn::Workspace<S>& ws) {
    return att->forward(x, b, y, ws);
  });
  check_exact<S>("attention, cross", Mha::workspace_size(b, {items, keys}), [&](nn::Workspace<S>& ws) {
    return att->forward(x, b, ctx, {items, keys}, y, ws);
  });
  std::vector<S> kv(Mha::kv_cache_size(keys, items));
  nn::KvCache<S> cache{vdt::Span<S>(kv), 0};
  check_exact<S>("attention, precompute", Mha::precompute_workspace_size({items, keys}), [&](nn::Workspace<S>& ws) {
    return att->precompute_kv(ctx, {items, keys}, cache, ws);
  });
  check_exact<S>("attention, cached", Mha::cached_workspace_size(b, keys), [&](nn::Workspace<S>& ws) {
    return att->forward_cached(x, b, cache, y, ws);
  });

  auto dit = random_module<nn::DiTBlock<S, Dim, H>>(2);
  std::vector<S> h(x.size());
  check_exact<S>("DiTBlock", nn::DiTBlock<S, Dim, H>::workspace_size(b), [&](nn::Workspace<S>& ws) {
    std::copy(x.begin(), x.end(), h.begin());
    return dit->forward(vdt::Span<S>(h), b, c, ws);
  });
  using Cross = nn::CrossDiTBlock<S, Dim, H>;
  auto cross = random_module<Cross>(3);
  check_exact<S>("CrossDiTBlock", Cross::forward_workspace_size(b, keys), [&](nn::Workspace<S>& ws) {
    std::copy(x.begin(), x.end(), h.begin());
    return cross->forward(vdt::Span<S>(h), b, c, cache, ws);
  });
  check_exact<S>("CrossDiTBlock precompute", Cross::precompute_workspace_size({items, keys}), [&](nn::Workspace<S>& ws) {
    return cross->precompute(ctx, {items, keys}, cache, ws);
  });
  CHECK(Cross::workspace_size(b, {items, keys}) ==
        std::max(Cross::forward_workspace_size(b, keys), Cross::precompute_workspace_size({items, keys})));
  auto fin = random_module<nn::FinalLayer<S, Dim, 3>>(4);
  check_exact<S>("FinalLayer", nn::FinalLayer<S, Dim, 3>::workspace_size(b), [&](nn::Workspace<S>& ws) {
    return fin->forward(x, b, c, out, ws);
  });
  auto temb = random_module<nn::TimestepEmbedder<S, Dim, 64>>(5);
  check_exact<S>("TimestepEmbedder", nn::TimestepEmbedder<S, Dim, 64>::workspace_size(items), [&](nn::Workspace<S>& ws) {
    return temb->forward(vdt::Span<const S>(t), vdt::Span<S>(c), ws);
  });
  auto lin = random_module<nn::Linear<S, Dim, 3 * Dim + 5>>(6);  // a column remainder past the panels
  std::vector<S> ly(n * (3 * Dim + 5));
  check_exact<S>("Linear", nn::linear_workspace_size<S, Dim, 3 * Dim + 5>(n), [&](nn::Workspace<S>& ws) {
    return lin->forward(x, n, ly, ws);
  });
  CHECK(decltype(lin)::element_type::workspace_size(n) == nn::linear_workspace_size<S, Dim, 3 * Dim + 5>(n));
  using Mlp = nn::Mlp<S, Dim, 2 * Dim + 3, 5>;
  auto mlp = random_module<Mlp>(11);
  std::vector<S> my(n * 5);
  check_exact<S>("Mlp", Mlp::workspace_size(n), [&](nn::Workspace<S>& ws) { return mlp->forward(x, n, my, ws); });
}

template <class S, bool Cross>
struct SizedDiT : nn::DiTConfig {
  using scalar = S;
  static constexpr int in_channels = 3;
  static constexpr int tokens = 12;
  static constexpr int hidden = 32;
  static constexpr int heads = 4;
  static constexpr int depth = 2;
  static constexpr int mlp_hidden = 96;
  static constexpr int out_channels = 3;
  static constexpr bool cross_attention = Cross;
};

template <class S>
void check_model_sizes(std::size_t items, std::size_t rows) {
  CAPTURE(items);
  CAPTURE(rows);
  using Model = nn::DiT<SizedDiT<S, true>>;
  using Self = nn::DiT<SizedDiT<S, false>>;
  auto m = random_module<Model>(7);
  auto ms = random_module<Self>(8);
  const nn::Batch b{items, rows};
  const std::size_t nc = 9;
  std::vector<S> x(b.tokens() * 3), y(b.tokens() * 3), t(items), cond(items * nc * 32);
  random_fill(x.data(), x.size(), 9);
  random_fill(cond.data(), cond.size(), 10);
  for (std::size_t i = 0; i < items; ++i) t[i] = static_cast<S>(100 * i + 1);
  std::vector<S> kv(Model::kv_cache_size({items, nc}));
  typename Model::Cache cache;
  check_exact<S>("DiT precompute", Model::precompute_workspace_size({items, nc}), [&](nn::Workspace<S>& ws) {
    return m->precompute(cond, {items, nc}, kv, cache, ws);
  });
  check_exact<S>("DiT", Model::forward_workspace_size(b, nc), [&](nn::Workspace<S>& ws) {
    return m->forward(x, b, t, cache, y, ws);
  });
  check_exact<S>("DiT without cross-attention", Self::forward_workspace_size(b), [&](nn::Workspace<S>& ws) {
    return ms->forward(x, b, t, y, ws);
  });
}

}  // namespace

TEST_CASE_TEMPLATE("workspace_size is what a forward takes, at several row counts and batch sizes", S, float, double) {
  // 1-16 rows never pack a GEMM (the few-row kernels and the packed panels take no workspace);
  // 17+ rows pack Eigen's GEMM for the columns past the last panel (FinalLayer's 3 outputs, the
  // Linear's 5), and so does every product when VDT_NN_PACKED_WEIGHTS=0.
  for (const auto& [items, rows] : {std::pair<std::size_t, std::size_t>{1, 1}, {1, 8}, {3, 5}, {16, 8}, {1, 40}, {4, 17}}) {
    check_sizes_at<S, 32>(items, rows);
    check_sizes_at<S, 64>(items, rows);
  }
  for (const auto& [items, rows] : {std::pair<std::size_t, std::size_t>{1, 12}, {5, 7}, {16, 3}}) {
    check_model_sizes<S>(items, rows);
  }
  // A step of the planner's d = 128 cross-attention block no longer carries the ~786 KB of GEMM
  // packing that every size used to include: 8 query rows never pack.
  using Cross = nn::CrossDiTBlock<S, 128, 8>;
  CHECK(Cross::forward_workspace_size({1, 8}, 64) < nn::gemm_workspace_size<S>() / 4);
  // Conv2d: im2col, then one product of Cout rows by the output pixels (4 rows: never packs;
  // 20 rows: packs).
  auto small = random_module<nn::Conv2d<S, 3, 4, 3>>(12);
  auto tall = random_module<nn::Conv2d<S, 3, 20, 3>>(13);
  for (const int hw : {5, 12}) {
    const auto pixels = static_cast<std::size_t>(small->out_h(hw) * small->out_w(hw));
    std::vector<S> img(static_cast<std::size_t>(3 * hw * hw)), out(20 * pixels);
    random_fill(img.data(), img.size(), 14);
    check_exact<S>("Conv2d, 4 out", small->workspace_size(hw, hw), [&](nn::Workspace<S>& ws) {
      return small->forward(img, hw, hw, vdt::Span<S>(out.data(), 4 * pixels), ws);
    });
    check_exact<S>("Conv2d, 20 out", tall->workspace_size(hw, hw),
                   [&](nn::Workspace<S>& ws) { return tall->forward(img, hw, hw, out, ws); });
  }
}

// ---- bad batches ---------------------------------------------------------------------------------

TEST_CASE("bad batch extents are named: zero items, caches and contexts for another batch, T past pos_embed") {
  constexpr int d = 32;
  auto block = random_module<nn::CrossDiTBlock<float, d, 4>>(70);
  Scratch<float> s;
  std::vector<float> x(4 * 5 * d, 0.1f), c(4 * d, 0.2f), ctx(2 * 6 * d, 0.3f);
  std::vector<float> kv(block->kv_cache_size(6, 2));
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  CHECK(std::string(block->precompute(ctx, {0, 6}, cache, s.ws).message()) == "attention context has zero items");
  REQUIRE(block->precompute(ctx, {2, 6}, cache, s.ws).is_ok());
  CHECK(cache.items == 2);
  // A cache of 2 items for a batch of 4.
  vdt::Status st = block->forward(vdt::Span<float>(x), {4, 5}, c, cache, s.ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()) == "the KvCache has 2 items, the batch 4 (one per item, or 1 shared by every item)");
  // One conditioning vector for 4 items.
  st = block->forward(vdt::Span<float>(x), {4, 5}, vdt::Span<const float>(c.data(), d), cache, s.ws);
  CHECK(std::string(st.message()) == "conditioning vector has 32 elements, expected 4 x 32");
  // x that is not items x rows x D.
  st = block->forward(vdt::Span<float>(x), {3, 5}, c, cache, s.ws);
  CHECK(std::string(st.message()) == "CrossDiTBlock input has 640 elements, expected 15 x 32");
  CHECK(std::string(block->forward(vdt::Span<float>(x), {0, 5}, c, cache, s.ws).message()) ==
        "CrossDiTBlock input has zero items");
  // A NaN in item 2's conditioning: named by item and feature.
  c[2 * d + 7] = NAN;
  st = block->forward(vdt::Span<float>(x), {4, 5}, c, cache, s.ws);
  CHECK(std::string(st.message()) == "conditioning vector[2, 7] is nan");
  // Cross-attention to contexts of 3 items from a batch of 4.
  auto att = random_module<nn::MultiheadAttention<float, d, 4>>(71);
  std::vector<float> y(x.size()), ctx3(3 * 6 * d, 0.1f);
  CHECK(std::string(att->forward(x, {4, 5}, ctx3, {3, 6}, y, s.ws).message()) ==
        "attention context has 3 items, the batch 4 (one per item, or 1 shared by every item)");
  // A key_padding_mask for 3 items.
  bool pad[3 * 6] = {};
  nn::AttentionMasks<float> masks;
  masks.key_padding_mask = vdt::Span<const bool>(pad, 18);
  CHECK(std::string(att->forward(x, {4, 5}, ctx, {2, 6}, y, s.ws, masks).message()).find("attention context has 2 items") == 0);
  CHECK(std::string(att->forward(x, {4, 5}, vdt::Span<const float>(ctx3.data(), 6 * d), {1, 6}, y, s.ws, masks).message()) ==
        "key_padding_mask has 18 entries, expected 6 (or that for each item)");
  // The composite: more tokens than pos_embed, timesteps for another batch, a NaN timestep.
  using Model = nn::DiT<SizedDiT<float, false>>;
  auto m = random_module<Model>(72);
  std::vector<float> mx(2 * 13 * 3, 0.1f), my(mx.size()), mt(2, 5.0f);
  CHECK(std::string(m->forward(mx, {2, 13}, mt, my, s.ws).message()) == "DiT input has 13 tokens, pos_embed has 12");
  CHECK(std::string(m->forward(vdt::Span<const float>(mx.data(), 2 * 12 * 3), {2, 12}, vdt::Span<const float>(mt.data(), 1),
                               vdt::Span<float>(my.data(), 2 * 12 * 3), s.ws)
                        .message()) == "DiT timesteps has 1 elements, expected 2 x 1");
  mt[1] = NAN;
  CHECK(std::string(m->forward(vdt::Span<const float>(mx.data(), 2 * 12 * 3), {2, 12}, mt,
                               vdt::Span<float>(my.data(), 2 * 12 * 3), s.ws)
                        .message()) == "DiT timesteps[1] is nan");
  using CrossModel = nn::DiT<SizedDiT<float, true>>;
  auto cm = random_module<CrossModel>(73);
  std::vector<float> cond(2 * 9 * 32, 0.5f), ckv(CrossModel::kv_cache_size({2, 9}) - 1);
  typename CrossModel::Cache cache2;
  CHECK(cm->precompute(cond, {2, 9}, ckv, cache2, s.ws).code() == vdt::Errc::capacity_exceeded);
}

}  // namespace nn_batch_test
