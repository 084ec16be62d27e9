// nn/dit.hpp's precomputed modulation: modulate(c) then forward(x, b, Modulation{chunks, stride})
// against forward(x, b, c) for DiTBlock, CrossDiTBlock and FinalLayer, one row of chunks per item
// (stride K*D) and one row shared by every item (stride 0); no allocation; the exact workspace
// sizes; bad chunks and strides refused by name; forward(prechecked, ...) (the scans skipped) is
// forward(Modulation) bit for bit and refuses the same extents.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/nn/dit.hpp"

namespace nn = vdt::nn;

// Everything below in a namespace of its own: test_nn_suite.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_modulated_test {

namespace {

constexpr int D = 32, Heads = 4, Hidden = 64, Out = 3;
constexpr std::size_t Keys = 7;

template <class S>
using Block = nn::DiTBlock<S, D, Heads, Hidden>;
template <class S>
using Cross = nn::CrossDiTBlock<S, D, Heads, Hidden>;
template <class S>
using Final = nn::FinalLayer<S, D, Out>;

template <class S>
std::vector<S> random_vector(std::size_t n, std::uint64_t seed, double scale = 1.0) {
  vdt::PhiloxStream rng(seed);
  std::vector<S> v(n);
  for (S& e : v) e = static_cast<S>(scale * rng.normal<double>());
  return v;
}

template <class S>
S* data_of(S* p) {
  return p;
}
template <class S>
S* data_of(nn::PackedSlot<S> p) {
  return p.data;
}

// Every weight random (std 0.1): with zero adaLN weights the chunks would be the bias alone and
// a wrong item's row could go unnoticed.
template <class M>
std::unique_ptr<M> random_module(std::uint64_t seed) {
  auto m = std::make_unique<M>();
  const auto fill = [&](std::string_view, auto slot, nn::WeightShape shape) {
    const auto n = static_cast<std::size_t>(shape.numel());
    const auto v = random_vector<std::remove_pointer_t<decltype(data_of(slot))>>(n, seed++, 0.1);
    std::copy(v.begin(), v.end(), data_of(slot));
    return vdt::Status{};
  };
  REQUIRE(m->visit_weights(fill).is_ok());
  return m;
}

// Memory whose first element is 64-byte aligned, so that a Workspace over it skips nothing.
template <class S>
struct Aligned {
  std::vector<S> storage;
  vdt::Span<S> span;
  explicit Aligned(std::size_t n) : storage(n + 64) {
    const auto address = reinterpret_cast<std::uintptr_t>(storage.data());
    span = vdt::Span<S>(storage.data() + (64 - address % 64) % 64 / sizeof(S), n);
  }
};

// size scalars are exactly what run() takes: it succeeds without allocating, its high water is
// the size less the slack, and one scalar fewer than that fails.
template <class S, class Run>
void check_exact(const char* what, std::size_t size, Run&& run) {
  const std::string name = what;
  CAPTURE(name);
  REQUIRE(size > nn::workspace_slack<S>());
  Aligned<S> memory(size);
  nn::Workspace<S> ws(memory.span);
  {
    vdt::testing::AllocationScope scope;
    REQUIRE(run(ws).is_ok());
    CHECK(scope.counts().total() == 0);
  }
  CHECK(ws.high_water() + nn::workspace_slack<S>() == size);
  Aligned<S> short_by_one(size - nn::workspace_slack<S>() - 1);
  nn::Workspace<S> ws_short(short_by_one.span);
  CHECK(run(ws_short).code() == vdt::Errc::capacity_exceeded);
}

// The first item's row of c repeated for every item.
template <class S>
std::vector<S> repeat_row(const std::vector<S>& v, std::size_t row, std::size_t items) {
  std::vector<S> out;
  for (std::size_t i = 0; i < items; ++i) out.insert(out.end(), v.begin(), v.begin() + static_cast<std::ptrdiff_t>(row));
  return out;
}

// How far apart a shared row's result and forward(c) with identical rows may be: the adaLN
// product of one row and of `items` rows sum the depth in different orders (a few-row tile
// splits it into partial sums, detail/gemm_kernels.hpp), so the chunks differ by rounding, which
// the blocks carry through. Relative to the output's largest magnitude: about 20 float or 60
// double roundings of the chunks (nn tests' tolerance, tests/nn/nn_reference.hpp).
template <class S>
double shared_tolerance() {
  return sizeof(S) == 4 ? 1e-5 : 1e-12;
}
template <class S>
double scaled_err(const std::vector<S>& got, const std::vector<S>& want) {
  REQUIRE(got.size() == want.size());
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::fmax(err, std::fabs(static_cast<double>(got[i]) - static_cast<double>(want[i])));
    scale = std::fmax(scale, std::fabs(static_cast<double>(want[i])));
  }
  return err / std::fmax(scale, 1.0);
}

template <class S>
struct Fixture {
  std::unique_ptr<Block<S>> block = random_module<Block<S>>(10);
  std::unique_ptr<Cross<S>> cross = random_module<Cross<S>>(200);
  std::unique_ptr<Final<S>> final_layer = random_module<Final<S>>(3000);
  std::vector<S> kv = std::vector<S>(Cross<S>::kv_cache_size(Keys));
  nn::KvCache<S> cache{vdt::Span<S>(kv), 0};
  std::vector<S> memory = std::vector<S>(1 << 18);
  nn::Workspace<S> ws{vdt::Span<S>(memory)};

  Fixture() {
    const auto cond = random_vector<S>(Keys * D, 7);
    REQUIRE(cross->precompute(cond, Keys, cache, ws).is_ok());  // one cache shared by every item
  }

  // The three outputs for conditioning c [items x D] through forward(c).
  std::vector<std::vector<S>> with_c(const std::vector<S>& x, nn::Batch b, const std::vector<S>& c) {
    std::vector<S> h1 = x, h2 = x, y(b.tokens() * Out);
    REQUIRE(block->forward(vdt::Span<S>(h1), b, c, ws).is_ok());
    REQUIRE(cross->forward(vdt::Span<S>(h2), b, c, cache, ws).is_ok());
    REQUIRE(final_layer->forward(x, b, c, y, ws).is_ok());
    return {h1, h2, y};
  }
  // The same through forward(Modulation) with chunks of `rows` rows and stride 0 or K*D.
  std::vector<std::vector<S>> with_chunks(const std::vector<S>& x, nn::Batch b, const std::vector<S>& block_chunks,
                                          const std::vector<S>& cross_chunks, const std::vector<S>& final_chunks,
                                          bool shared) {
    std::vector<S> h1 = x, h2 = x, y(b.tokens() * Out);
    const std::size_t k6 = shared ? 0 : 6 * D, k9 = shared ? 0 : 9 * D, k2 = shared ? 0 : 2 * D;
    REQUIRE(block->forward(vdt::Span<S>(h1), b, nn::Modulation<S>{block_chunks, k6}, ws).is_ok());
    REQUIRE(cross->forward(vdt::Span<S>(h2), b, nn::Modulation<S>{cross_chunks, k9}, cache, ws).is_ok());
    REQUIRE(final_layer->forward(x, b, nn::Modulation<S>{final_chunks, k2}, y, ws).is_ok());
    return {h1, h2, y};
  }
  // modulate() of the three modules for c [items x D].
  void modulate(const std::vector<S>& c, std::size_t items, std::vector<S>& m6, std::vector<S>& m9,
                std::vector<S>& m2) {
    m6.assign(Block<S>::modulation_size(items), S(0));
    m9.assign(Cross<S>::modulation_size(items), S(0));
    m2.assign(Final<S>::modulation_size(items), S(0));
    REQUIRE(block->modulate(c, items, m6, ws).is_ok());
    REQUIRE(cross->modulate(c, items, m9, ws).is_ok());
    REQUIRE(final_layer->modulate(c, items, m2, ws).is_ok());
  }
};

}  // namespace

TEST_CASE_TEMPLATE("forward(Modulation) is forward(c) bit for bit, per item and shared", S, float, double) {
  Fixture<S> f;
  // 3 x 5: a partial row tile everywhere; 9 x 2: more adaLN rows than a tile of kPackedRows.
  for (const nn::Batch b : {nn::Batch{3, 5}, nn::Batch{9, 2}, nn::Batch{1, 6}}) {
    CAPTURE(b.items);
    CAPTURE(b.rows);
    const auto x = random_vector<S>(b.tokens() * D, 100 + b.items);
    const auto c = random_vector<S>(b.items * D, 200 + b.items);
    CHECK(Block<S>::modulation_size(b.items) == b.items * 6 * D);
    CHECK(Cross<S>::modulation_size(b.items) == b.items * 9 * D);
    CHECK(Final<S>::modulation_size(b.items) == b.items * 2 * D);

    std::vector<S> m6, m9, m2;
    f.modulate(c, b.items, m6, m9, m2);
    const auto want = f.with_c(x, b, c);
    const auto got = f.with_chunks(x, b, m6, m9, m2, false);
    for (std::size_t i = 0; i < 3; ++i) {
      CAPTURE(i);
      CHECK(got[i] == want[i]);  // the same products in the same order: no rounding apart
    }

    // One row shared: c's first row for every item, modulated once.
    const auto c_rep = repeat_row(c, D, b.items);
    std::vector<S> r6, r9, r2;
    f.modulate(std::vector<S>(c.begin(), c.begin() + D), 1, r6, r9, r2);
    const auto shared = f.with_chunks(x, b, r6, r9, r2, true);
    // ... is the per-item path on that row copied to every item, bit for bit (same chunk values) ...
    const auto copied = f.with_chunks(x, b, repeat_row(r6, 6 * D, b.items), repeat_row(r9, 9 * D, b.items),
                                      repeat_row(r2, 2 * D, b.items), false);
    const auto rep = f.with_c(x, b, c_rep);
    for (std::size_t i = 0; i < 3; ++i) {
      CAPTURE(i);
      CHECK(shared[i] == copied[i]);
      // ... and forward(c) with identical rows up to the product's rounding (shared_tolerance).
      CHECK(scaled_err(shared[i], rep[i]) <= shared_tolerance<S>());
      if (b.items == 1) CHECK(shared[i] == rep[i]);  // one row: the same product
    }
    // The shared row is not every item's own c: the per-item result differs.
    if (b.items > 1) CHECK(shared[0] != got[0]);
  }
}

TEST_CASE_TEMPLATE("modulate and forward(Modulation) take exactly their workspace size and never allocate", S, float,
                   double) {
  Fixture<S> f;
  for (const nn::Batch b : {nn::Batch{1, 1}, nn::Batch{3, 5}, nn::Batch{16, 8}, nn::Batch{2, 20}}) {
    CAPTURE(b.items);
    CAPTURE(b.rows);
    const auto x = random_vector<S>(b.tokens() * D, 1);
    const auto c = random_vector<S>(b.items * D, 2);
    std::vector<S> m6, m9, m2, h(x.size()), y(b.tokens() * Out);
    f.modulate(c, b.items, m6, m9, m2);
    check_exact<S>("DiTBlock modulate", Block<S>::modulate_workspace_size(b.items),
                   [&](nn::Workspace<S>& ws) { return f.block->modulate(c, b.items, m6, ws); });
    check_exact<S>("CrossDiTBlock modulate", Cross<S>::modulate_workspace_size(b.items),
                   [&](nn::Workspace<S>& ws) { return f.cross->modulate(c, b.items, m9, ws); });
    check_exact<S>("FinalLayer modulate", Final<S>::modulate_workspace_size(b.items),
                   [&](nn::Workspace<S>& ws) { return f.final_layer->modulate(c, b.items, m2, ws); });
    for (const bool shared : {false, true}) {
      CAPTURE(shared);
      const std::size_t k6 = shared ? 0 : 6 * D, k9 = shared ? 0 : 9 * D, k2 = shared ? 0 : 2 * D;
      const vdt::Span<const S> c6(m6.data(), shared ? 6 * D : m6.size());
      const vdt::Span<const S> c9(m9.data(), shared ? 9 * D : m9.size());
      const vdt::Span<const S> c2(m2.data(), shared ? 2 * D : m2.size());
      check_exact<S>("DiTBlock", Block<S>::modulated_workspace_size(b), [&](nn::Workspace<S>& ws) {
        h = x;
        return f.block->forward(vdt::Span<S>(h), b, nn::Modulation<S>{c6, k6}, ws);
      });
      check_exact<S>("CrossDiTBlock", Cross<S>::modulated_workspace_size(b, Keys), [&](nn::Workspace<S>& ws) {
        h = x;
        return f.cross->forward(vdt::Span<S>(h), b, nn::Modulation<S>{c9, k9}, f.cache, ws);
      });
      check_exact<S>("FinalLayer", Final<S>::modulated_workspace_size(b), [&](nn::Workspace<S>& ws) {
        return f.final_layer->forward(x, b, nn::Modulation<S>{c2, k2}, y, ws);
      });
    }
    // forward(c) is the chunks plus the larger of the product and forward(Modulation): at most that.
    CHECK(Block<S>::workspace_size(b) >= Block<S>::modulated_workspace_size(b));
  }
}

TEST_CASE_TEMPLATE("bad chunks, strides and conditioning are refused by name", S, float, double) {
  Fixture<S> f;
  const nn::Batch b{3, 4};
  const auto x = random_vector<S>(b.tokens() * D, 1);
  const auto c = random_vector<S>(b.items * D, 2);
  std::vector<S> m6, m9, m2, h = x, y(b.tokens() * Out);
  f.modulate(c, b.items, m6, m9, m2);
  const auto message = [](const vdt::Status& s) { return std::string(s.message()); };
  const vdt::Span<const S> c6(m6);
  const vdt::Span<S> hs(h);

  // A stride that is neither 0 nor K*D.
  vdt::Status s = f.block->forward(hs, b, nn::Modulation<S>{c6, D}, f.ws);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(message(s) ==
        "DiTBlock modulation chunks: the stride is 32, expected 0 (one row shared by every item) or 192 (one row per item)");
  // Per item, one row short.
  s = f.block->forward(hs, b, nn::Modulation<S>{c6.subspan(0, 2 * 6 * D), 6 * D}, f.ws);
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(message(s) == "DiTBlock modulation chunks has 384 elements, expected 3 x 192");
  // Shared, but every item's row given.
  s = f.cross->forward(hs, b, nn::Modulation<S>{vdt::Span<const S>(m9), 0}, f.cache, f.ws);
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(message(s) == "CrossDiTBlock modulation chunks has 864 elements, expected 1 x 288");
  s = f.final_layer->forward(x, b, nn::Modulation<S>{vdt::Span<const S>(m2), 3 * D}, y, f.ws);
  CHECK(message(s) ==
        "FinalLayer modulation chunks: the stride is 96, expected 0 (one row shared by every item) or 64 (one row per item)");
  // No chunks at all.
  s = f.final_layer->forward(x, b, nn::Modulation<S>{}, y, f.ws);
  CHECK(message(s) == "FinalLayer modulation chunks has 0 elements, expected 1 x 64");
  // A NaN in item 1's gate.
  std::vector<S> bad = m6;
  bad[6 * D + 2 * D + 5] = std::numeric_limits<S>::quiet_NaN();
  s = f.block->forward(hs, b, nn::Modulation<S>{bad, 6 * D}, f.ws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(message(s) == "DiTBlock modulation chunks[1, 69] is nan");
  // x's extents come first, as in forward(c).
  s = f.block->forward(hs.subspan(0, D), b, nn::Modulation<S>{c6, 5}, f.ws);
  CHECK(message(s) == "DiTBlock input has 32 elements, expected 12 x 32");
  CHECK(h == x);  // nothing refused wrote to x

  // modulate(): chunks sized for another item count, c of the wrong size, zero items, NaN in c.
  std::vector<S> small(Block<S>::modulation_size(2));
  s = f.block->modulate(c, b.items, small, f.ws);
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(message(s) == "DiTBlock modulation chunks has 384 elements, expected 3 x 192");
  s = f.cross->modulate(vdt::Span<const S>(c).subspan(0, D), b.items, m9, f.ws);
  CHECK(message(s) == "conditioning vector has 32 elements, expected 3 x 32");
  s = f.final_layer->modulate(c, 0, m2, f.ws);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(message(s) == "conditioning vector has zero items");
  std::vector<S> c_nan = c;
  c_nan[D + 3] = std::numeric_limits<S>::infinity();
  s = f.block->modulate(c_nan, b.items, m6, f.ws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(message(s) == "conditioning vector[1, 3] is inf");
}

TEST_CASE_TEMPLATE("forward(prechecked, Modulation) is forward(Modulation) bit for bit and checks the same extents", S,
                   float, double) {
  Fixture<S> f;
  for (const nn::Batch b : {nn::Batch{3, 5}, nn::Batch{1, 6}}) {
    CAPTURE(b.items);
    const auto x = random_vector<S>(b.tokens() * D, 300 + b.items);
    const auto c = random_vector<S>(b.items * D, 400 + b.items);
    std::vector<S> m6, m9, m2;
    f.modulate(c, b.items, m6, m9, m2);
    for (const bool shared : {false, true}) {
      CAPTURE(shared);
      const std::size_t k6 = shared ? 0 : 6 * D, k9 = shared ? 0 : 9 * D, k2 = shared ? 0 : 2 * D;
      const vdt::Span<const S> c6(m6.data(), shared ? 6 * D : m6.size());
      const vdt::Span<const S> c9(m9.data(), shared ? 9 * D : m9.size());
      const vdt::Span<const S> c2(m2.data(), shared ? 2 * D : m2.size());
      std::vector<S> h1 = x, h2 = x, g1 = x, g2 = x, y(b.tokens() * Out), z(y.size());
      REQUIRE(f.block->forward(vdt::Span<S>(h1), b, nn::Modulation<S>{c6, k6}, f.ws).is_ok());
      REQUIRE(f.block->forward(nn::prechecked, vdt::Span<S>(g1), b, nn::Modulation<S>{c6, k6}, f.ws).is_ok());
      REQUIRE(f.cross->forward(vdt::Span<S>(h2), b, nn::Modulation<S>{c9, k9}, f.cache, f.ws).is_ok());
      REQUIRE(f.cross->forward(nn::prechecked, vdt::Span<S>(g2), b, nn::Modulation<S>{c9, k9}, f.cache, f.ws).is_ok());
      REQUIRE(f.final_layer->forward(x, b, nn::Modulation<S>{c2, k2}, y, f.ws).is_ok());
      REQUIRE(f.final_layer->forward(nn::prechecked, x, b, nn::Modulation<S>{c2, k2}, z, f.ws).is_ok());
      CHECK(g1 == h1);  // the same operations: only the scans are skipped
      CHECK(g2 == h2);
      CHECK(z == y);
      CHECK(g1 != x);  // the blocks did run
    }
  }
  // The extents are refused as by forward(Modulation), by the same names.
  const nn::Batch b{3, 4};
  const auto x = random_vector<S>(b.tokens() * D, 1);
  const auto c = random_vector<S>(b.items * D, 2);
  std::vector<S> m6, m9, m2, h = x, y(b.tokens() * Out);
  f.modulate(c, b.items, m6, m9, m2);
  const auto message = [](const vdt::Status& s) { return std::string(s.message()); };
  const vdt::Span<S> hs(h);
  vdt::Status s = f.block->forward(nn::prechecked, hs, b, nn::Modulation<S>{vdt::Span<const S>(m6), D}, f.ws);
  CHECK(message(s) ==
        "DiTBlock modulation chunks: the stride is 32, expected 0 (one row shared by every item) or 192 (one row per item)");
  s = f.cross->forward(nn::prechecked, hs, b, nn::Modulation<S>{vdt::Span<const S>(m9), 0}, f.cache, f.ws);
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(message(s) == "CrossDiTBlock modulation chunks has 864 elements, expected 1 x 288");
  s = f.cross->forward(nn::prechecked, hs, b, nn::Modulation<S>{vdt::Span<const S>(m9), 9 * D}, nn::KvCache<S>{}, f.ws);
  CHECK(message(s) == "attention: the KvCache holds no keys");
  s = f.final_layer->forward(nn::prechecked, x, b, nn::Modulation<S>{}, y, f.ws);
  CHECK(message(s) == "FinalLayer modulation chunks has 0 elements, expected 1 x 64");
  s = f.final_layer->forward(nn::prechecked, x, b, nn::Modulation<S>{vdt::Span<const S>(m2), 2 * D},
                             vdt::Span<S>(y.data(), y.size() - 1), f.ws);
  CHECK(message(s) == "FinalLayer output has 35 elements, expected 12 x 3");
  s = f.block->forward(nn::prechecked, hs.subspan(0, D), b, nn::Modulation<S>{vdt::Span<const S>(m6), 6 * D}, f.ws);
  CHECK(message(s) == "DiTBlock input has 32 elements, expected 12 x 32");
  CHECK(h == x);  // nothing refused wrote to x
  // A NaN the caller failed to catch is not scanned for, yet it cannot pass the blocks' attention:
  // item 1's keys then hold it, so each of its queries' scores is NaN.
  h[(1 * b.rows + 2) * D + 3] = std::numeric_limits<S>::quiet_NaN();
  s = f.block->forward(nn::prechecked, hs, b, nn::Modulation<S>{vdt::Span<const S>(m6), 6 * D}, f.ws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(message(s).rfind("attention: the scores of query 0 of item 1 in head 0 are not finite", 0) == 0);
  h = x;
  h[(1 * b.rows + 2) * D + 3] = std::numeric_limits<S>::quiet_NaN();
  s = f.cross->forward(nn::prechecked, hs, b, nn::Modulation<S>{vdt::Span<const S>(m9), 9 * D}, f.cache, f.ws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(message(s).rfind("attention: the scores of query 0 of item 1 in head 0 are not finite", 0) == 0);
}

}  // namespace nn_modulated_test
