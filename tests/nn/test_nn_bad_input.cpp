// nn: bad input names its root cause first (NaN as NaN, zero rows as zero rows, a wrong column
// count by the module's name) before any derived check or any memory is touched; huge extents
// (the (2^61, 0) and (2^57, 0) files) are refused with a Status, never wrapped; size
// helpers saturate; window arithmetic cannot overflow. No reference data needed.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/core/random.hpp"
#include "vdt/io/bind.hpp"
#include "vdt/nn.hpp"

namespace nn = vdt::nn;

// Everything below in a namespace of its own: test_nn_suite.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_bad_input_test {

namespace {

constexpr int D = 32, Heads = 4;
constexpr std::size_t Rows = 4, Keys = 6;
constexpr std::size_t kHuge61 = std::size_t{1} << 61, kHuge57 = std::size_t{1} << 57;
const float kNan = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

using Mha = nn::MultiheadAttention<float, D, Heads>;
using Dit = nn::DiTBlock<float, D, Heads>;
using CrossDit = nn::CrossDiTBlock<float, D, Heads>;
using Final = nn::FinalLayer<float, D, 2>;

template <class M>
std::unique_ptr<M> make_module(std::uint64_t seed) {
  auto m = std::make_unique<M>();
  const auto fill = [&](std::string_view, float* data, nn::WeightShape shape) {
    vdt::PhiloxStream rng(seed++);
    rng.fill_normal(data, static_cast<std::size_t>(shape.numel()));
    for (std::uint64_t i = 0; i < shape.numel(); ++i) data[i] *= 0.1f;
    return vdt::Status{};
  };
  REQUIRE(m->visit_weights(fill).is_ok());
  return m;
}

std::vector<float> tokens(std::size_t rows, std::uint64_t seed) {
  std::vector<float> v(rows * D);
  vdt::PhiloxStream rng(seed);
  rng.fill_normal(v.data(), v.size());
  return v;
}

struct Scratch {
  std::vector<float> memory = std::vector<float>(1 << 18);
  nn::Workspace<float> ws{vdt::Span<float>(memory)};
};

std::string msg(const vdt::Status& s) { return s.message(); }

}  // namespace

TEST_CASE("NaN or infinity in attention's tokens is reported as such, not as keys hidden by the masks") {
  const auto att = make_module<Mha>(1);
  Scratch s;
  auto x = tokens(Rows, 2), ctx = tokens(Keys, 3);
  std::vector<float> y(Rows * D);
  REQUIRE(att->forward(x, Rows, y, s.ws).is_ok());
  x[2 * D + 5] = kNan;
  vdt::Status st = att->forward(x, Rows, y, s.ws);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(msg(st) == "attention input[2, 5] is nan");
  // Even with masks that hide every key of a query: the NaN is the root cause.
  bool hide[Rows * Rows] = {};
  std::fill(hide + Rows, hide + 2 * Rows, true);
  nn::AttentionMasks<float> masks;
  masks.attn_mask_bool = vdt::Span<const bool>(hide, Rows * Rows);
  CHECK(msg(att->forward(x, Rows, y, s.ws, masks)) == "attention input[2, 5] is nan");
  x[2 * D + 5] = 0;
  CHECK(msg(att->forward(x, Rows, y, s.ws, masks)) == "attention: the masks hide every key from query 1");
  // Cross-attention: the context, and the cached path.
  ctx[1 * D + 3] = -kInf;
  st = att->forward(x, Rows, ctx, Keys, y, s.ws);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(msg(st) == "attention context[1, 3] is -inf");
  std::vector<float> kv(Mha::kv_cache_size(Keys));
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  CHECK(msg(att->precompute_kv(ctx, Keys, cache, s.ws)) == "attention context[1, 3] is -inf");
  CHECK(cache.keys == 0);  // nothing was cached
  ctx[1 * D + 3] = 0;
  REQUIRE(att->precompute_kv(ctx, Keys, cache, s.ws).is_ok());
  x[0] = kInf;
  CHECK(msg(att->forward_cached(x, Rows, cache, y, s.ws)) == "attention input[0, 0] is inf");
  x[0] = 0;
  CHECK(att->forward_cached(x, Rows, cache, y, s.ws).is_ok());
  // A float attn_mask may hold -inf (hidden) but not NaN or +inf.
  std::vector<float> add(Rows * Keys, 0.0f);
  nn::AttentionMasks<float> additive;
  additive.attn_mask = vdt::Span<const float>(add);
  add[1 * Keys + 2] = kNan;
  st = att->forward_cached(x, Rows, cache, y, s.ws, additive);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(msg(st) == "attn_mask[1, 2] is nan (only -inf may hide a key)");
  add[1 * Keys + 2] = kInf;
  CHECK(att->forward_cached(x, Rows, cache, y, s.ws, additive).code() == vdt::Errc::not_finite);
  add[1 * Keys + 2] = -kInf;
  CHECK(att->forward_cached(x, Rows, cache, y, s.ws, additive).is_ok());
  std::fill(add.begin() + 3 * Keys, add.begin() + 4 * Keys, -kInf);
  CHECK(msg(att->forward_cached(x, Rows, cache, y, s.ws, additive)) ==
        "attention: the masks hide every key from query 3");
}

TEST_CASE("non-finite weights surface as non-finite scores, never as hidden keys") {
  auto att = make_module<Mha>(4);
  Scratch s;
  const auto x = tokens(Rows, 5);
  std::vector<float> y(Rows * D);
  for (const float bad : {kNan, kInf}) {
    att->in_proj_weight[3] = bad;  // W_q row 0, so head 0's scores
    att->pack();
    const vdt::Status st = att->forward(x, Rows, y, s.ws);
    CHECK(st.code() == vdt::Errc::not_finite);
    CHECK(msg(st).find("attention: the scores of query 0 in head 0 are not finite") == 0);
  }
}

TEST_CASE("the DiT blocks report NaN in x or c by the block's name and leave x untouched") {
  const auto dit = make_module<Dit>(6);
  const auto cross = make_module<CrossDit>(7);
  const auto fin = make_module<Final>(8);
  Scratch s;
  auto x = tokens(Rows, 9), c = tokens(1, 10), ctx = tokens(Keys, 11);
  std::vector<float> kv(CrossDit::kv_cache_size(Keys)), y(Rows * 2);
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  REQUIRE(cross->precompute(ctx, Keys, cache, s.ws).is_ok());
  x[1 * D + 2] = kNan;
  const auto before = x;
  vdt::Status st = dit->forward(vdt::Span<float>(x), Rows, c, s.ws);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(msg(st) == "DiTBlock input[1, 2] is nan");
  CHECK(msg(cross->forward(vdt::Span<float>(x), Rows, c, cache, s.ws)) == "CrossDiTBlock input[1, 2] is nan");
  CHECK(msg(fin->forward(x, Rows, c, y, s.ws)) == "FinalLayer input[1, 2] is nan");
  CHECK(std::equal(x.begin(), x.end(), before.begin(), [](float a, float b) {
    return a == b || (std::isnan(a) && std::isnan(b));
  }));
  x[1 * D + 2] = 0;
  c[3] = kNan;
  CHECK(msg(dit->forward(vdt::Span<float>(x), Rows, c, s.ws)) == "conditioning vector[3] is nan");
  CHECK(msg(cross->forward(vdt::Span<float>(x), Rows, c, cache, s.ws)) == "conditioning vector[3] is nan");
  CHECK(msg(fin->forward(x, Rows, c, y, s.ws)) == "conditioning vector[3] is nan");
  c[3] = 0;
  REQUIRE(dit->forward(vdt::Span<float>(x), Rows, c, s.ws).is_ok());
  REQUIRE(cross->forward(vdt::Span<float>(x), Rows, c, cache, s.ws).is_ok());
  REQUIRE(fin->forward(x, Rows, c, y, s.ws).is_ok());
}

TEST_CASE("zero rows are reported as zero rows, not as an empty KvCache") {
  const auto att = make_module<Mha>(12);
  const auto dit = make_module<Dit>(13);
  const auto cross = make_module<CrossDit>(14);
  const auto fin = make_module<Final>(15);
  Scratch s;
  std::vector<float> x, y, c = tokens(1, 16), ctx = tokens(Keys, 17), kv(Mha::kv_cache_size(Keys));
  nn::KvCache<float> empty, cache{vdt::Span<float>(kv), 0};
  vdt::Status st = att->forward(x, 0, y, s.ws);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(msg(st) == "attention input has zero rows");
  CHECK(msg(att->forward_cached(x, 0, empty, y, s.ws)) == "attention input has zero rows");
  CHECK(msg(att->forward(x, 0, ctx, Keys, y, s.ws)) == "attention input has zero rows");
  auto q = tokens(Rows, 18);
  std::vector<float> out(Rows * D);
  CHECK(msg(att->forward(q, Rows, x, 0, out, s.ws)) == "attention context has zero rows");
  CHECK(msg(att->precompute_kv(x, 0, cache, s.ws)) == "attention context has zero rows");
  CHECK(msg(cross->precompute(x, 0, cache, s.ws)) == "attention context has zero rows");
  // A cache that was never filled is still named as such when the rows are right.
  CHECK(msg(att->forward_cached(q, Rows, empty, out, s.ws)) == "attention: the KvCache holds no keys");
  CHECK(msg(dit->forward(vdt::Span<float>(x), 0, c, s.ws)) == "DiTBlock input has zero rows");
  CHECK(msg(cross->forward(vdt::Span<float>(x), 0, c, empty, s.ws)) == "CrossDiTBlock input has zero rows");
  CHECK(msg(fin->forward(x, 0, c, y, s.ws)) == "FinalLayer input has zero rows");
  nn::Linear<float, D, D> lin;
  nn::LayerNorm<float, D> ln;
  nn::RMSNorm<float, D> rms;
  nn::Mlp<float, D, 2 * D> mlp;
  CHECK(msg(lin.forward(x, 0, y, s.ws)) == "Linear input has zero rows");
  CHECK(msg(ln.forward(x, 0, y)) == "LayerNorm input has zero rows");
  CHECK(msg(rms.forward(x, 0, y)) == "RMSNorm input has zero rows");
  CHECK(msg(mlp.forward(x, 0, y, s.ws)) == "Mlp input has zero rows");
}

TEST_CASE("a wrong column count is refused by the module's name before memory is touched") {
  const auto cross = make_module<CrossDit>(19);
  Scratch s;
  std::vector<float> wide(Rows * (D + 1), 0.5f), y(Rows * D), c = tokens(1, 20), ctx = tokens(Keys, 21);
  nn::Linear<float, D, D> lin;
  vdt::Status st = lin.forward(wide, Rows, y, s.ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(msg(st) == "Linear input has 132 elements, expected 4 x 32");
  nn::Mlp<float, D, 2 * D> mlp;
  CHECK(msg(mlp.forward(wide, Rows, y, s.ws)) == "Mlp input has 132 elements, expected 4 x 32");
  std::vector<float> short_y(Rows * D - 1);
  auto x = tokens(Rows, 22);
  CHECK(msg(mlp.forward(x, Rows, short_y, s.ws)) == "Mlp output has 127 elements, expected 4 x 32");
  CHECK(msg(cross->forward(vdt::Span<float>(wide), Rows, c, nn::KvCache<float>{}, s.ws)) ==
        "CrossDiTBlock input has 132 elements, expected 4 x 32");
  // The cross-attention's mask is checked before the self-attention branch updates x.
  std::vector<float> kv(CrossDit::kv_cache_size(Keys));
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  REQUIRE(cross->precompute(ctx, Keys, cache, s.ws).is_ok());
  bool pad[Keys - 1] = {};
  nn::AttentionMasks<float> cross_masks;
  cross_masks.key_padding_mask = vdt::Span<const bool>(pad, Keys - 1);
  const auto before = x;
  st = cross->forward(vdt::Span<float>(x), Rows, c, cache, s.ws, {}, cross_masks);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(msg(st) == "key_padding_mask has 5 entries, expected 6");
  CHECK(x == before);
  // A cache whose keys claim more than its storage holds.
  nn::KvCache<float> lying{vdt::Span<float>(kv), Keys + 1};
  st = cross->forward(vdt::Span<float>(x), Rows, c, lying, s.ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(msg(st) == "attention: the KvCache holds 384 values, its 7 keys need 448");
  CHECK(x == before);
}

TEST_CASE("huge row counts over empty spans are refused with a Status, never wrapped") {
  const auto att = make_module<Mha>(23);
  const auto cross = make_module<CrossDit>(24);
  Scratch s;
  std::vector<float> none, y(Rows * D), c = tokens(1, 25);
  nn::KvCache<float> cache;
  // The (2^61, 0) context: 2^61 x 32 wraps to 0 = the span's size.
  vdt::Status st = att->precompute_kv(none, kHuge61, cache, s.ws);
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(st).find("attention context: the extents 2305843009213693952 x 32 exceed the limit") == 0);
  CHECK(cache.keys == 0);
  CHECK(cross->precompute(none, kHuge61, cache, s.ws).code() == vdt::Errc::capacity_exceeded);
  // (2^57, 0): 2^57 x 32 = 2^62 does not wrap but is past max_elements; 2^50 x 32 is within it,
  // so it is a plain mismatch with the empty span.
  CHECK(att->precompute_kv(none, kHuge57, cache, s.ws).code() == vdt::Errc::capacity_exceeded);
  st = att->precompute_kv(none, std::size_t{1} << 50, cache, s.ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(msg(st) == "attention context has 0 elements, expected 1125899906842624 x 32");
  for (const std::size_t rows : {kHuge61, kHuge57, std::size_t{1} << 59, SIZE_MAX}) {
    CAPTURE(rows);
    CHECK_FALSE(att->forward(none, rows, none, s.ws).is_ok());
    CHECK_FALSE(att->forward(none, rows, none, Keys, none, s.ws).is_ok());
    CHECK_FALSE(att->forward_cached(none, rows, cache, none, s.ws).is_ok());
    CHECK_FALSE(cross->forward(vdt::Span<float>(none), rows, c, cache, s.ws).is_ok());
    nn::Linear<float, D, D> lin;
    CHECK_FALSE(lin.forward(none, rows, none, s.ws).is_ok());
  }
  // A cache that claims 2^61 keys over no storage.
  const auto x = tokens(Rows, 26);
  nn::KvCache<float> lying{vdt::Span<float>(), kHuge61};
  st = att->forward_cached(x, Rows, lying, y, s.ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
}

TEST_CASE("size helpers saturate instead of wrapping, and check_workspace_size says so") {
  static_assert(Mha::kv_cache_size(8) == 8 * 2 * D, "exact");
  static_assert(Mha::kv_cache_size(kHuge61) == SIZE_MAX, "2^61 x 64 saturates");
  static_assert(Dit::workspace_size(8) > Dit::workspace_size(1), "constexpr and monotonic");
  CHECK(Mha::workspace_size(kHuge61, 8) == SIZE_MAX);
  CHECK(Mha::workspace_size(8, SIZE_MAX) == SIZE_MAX);
  CHECK(Dit::workspace_size(kHuge57) == SIZE_MAX);
  CHECK(CrossDit::workspace_size(8, kHuge61) == SIZE_MAX);
  CHECK(Final::workspace_size(SIZE_MAX) == SIZE_MAX);
  CHECK(nn::Mlp<float, D, 4 * D>::workspace_size(kHuge61) == SIZE_MAX);
  CHECK(nn::aligned_count<float>(SIZE_MAX) == SIZE_MAX);
  CHECK(nn::aligned_count<float>(SIZE_MAX - 20) == SIZE_MAX - 15);  // the last whole line, 2^64 - 16
  CHECK(nn::aligned_count<float>(17) == 32);
  CHECK(nn::check_workspace_size(Dit::workspace_size(8), "DiT").is_ok());
  const vdt::Status st = nn::check_workspace_size(Dit::workspace_size(kHuge57), "DiT workspace");
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(st).find("DiT workspace: 18446744073709551615 scalars exceed the limit") == 0);
  // Workspace::take never hands out a wrapped piece.
  std::vector<float> memory(256);
  nn::Workspace<float> ws(memory);
  vdt::Span<float> piece;
  CHECK(ws.take(SIZE_MAX, piece, "everything").code() == vdt::Errc::capacity_exceeded);
  CHECK(ws.take(SIZE_MAX - 3, piece, "everything").code() == vdt::Errc::capacity_exceeded);
  CHECK(piece.empty());
  const vdt::Status wrap = ws.take(std::size_t{1} << 62, 8, piece, "rows");
  CHECK(wrap.code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(wrap) == "workspace: rows needs 4611686018427387904 x 8 scalars, which overflows");
  REQUIRE(ws.take(4, 8, piece, "rows").is_ok());
  CHECK(piece.size() == 32);
}

TEST_CASE("Conv2d: a tap past the right edge reads padding, not the next row (direct loop, double)") {
  // 3 x 1 input, kernel 3, stride 2, padding 1: the right tap of each window lies past the
  // one-pixel row. Reference: the convolution's definition, with zero outside the image.
  constexpr int Cin = 2, Cout = 3, K = 3, H = 3, W = 1;
  nn::Conv2d<double, Cin, Cout, K> conv;
  conv.stride = 2;
  conv.padding = 1;
  vdt::PhiloxStream rng(27);
  for (std::size_t i = 0; i < conv.weight.size(); ++i) conv.weight[i] = rng.normal<double>();
  for (std::size_t i = 0; i < conv.bias.size(); ++i) conv.bias[i] = rng.normal<double>();
  std::vector<double> x(Cin * H * W);
  for (double& v : x) v = rng.normal<double>();
  const int ho = conv.out_h(H), wo = conv.out_w(W);
  REQUIRE(ho == 2);
  REQUIRE(wo == 1);
  std::vector<double> y(static_cast<std::size_t>(Cout * ho * wo)), memory(conv.workspace_size(H, W));
  nn::Workspace<double> ws(memory);
  REQUIRE(conv.forward(x, H, W, y, ws).is_ok());
  for (int o = 0; o < Cout; ++o) {
    for (int oy = 0; oy < ho; ++oy) {
      for (int ox = 0; ox < wo; ++ox) {
        double want = conv.bias[static_cast<std::size_t>(o)];
        for (int c = 0; c < Cin; ++c) {
          for (int ky = 0; ky < K; ++ky) {
            for (int kx = 0; kx < K; ++kx) {
              const int iy = oy * 2 - 1 + ky, ix = ox * 2 - 1 + kx;
              if (iy < 0 || iy >= H || ix < 0 || ix >= W) continue;
              want += conv.weight[static_cast<std::size_t>(((o * Cin + c) * K + ky) * K + kx)] *
                      x[static_cast<std::size_t>((c * H + iy) * W + ix)];
            }
          }
        }
        // Sums of at most 18 products in double: 1e-12 relative to the largest term is generous.
        CHECK(y[static_cast<std::size_t>((o * ho + oy) * wo + ox)] == doctest::Approx(want).epsilon(1e-12));
      }
    }
  }
}

TEST_CASE("windows and feature maps: parameters, extents and outputs checked in that order, in 64 bits") {
  // A window larger than the input has no output (torch refuses it; C++'s truncating division of
  // the negative span used to give 1).
  CHECK(nn::conv_out_size(2, 3, 2, 0) == 0);
  CHECK(nn::conv_out_size(1, 3, 5, 0) == 0);
  CHECK(nn::conv_out_size(5, 3, 2, 0) == 2);
  CHECK(nn::conv_out_size(10, 3, 0, 0) == 0);  // no division by zero
  CHECK(nn::conv_out_size(INT_MAX, 1, 1, INT_MAX) == INT_MAX);  // saturated, not wrapped
  CHECK(nn::conv_out_size(4, INT_MAX, 1, 0, INT_MAX) == 0);
  CHECK(msg(nn::check_window(2, 2, 3, 2, 0, 1)) == "window: a 2 x 2 input has no output for kernel 3");
  CHECK(msg(nn::check_window(0, 4, 3, 1, 0, 1)) == "window: the input extents 0 x 4 must be positive");
  CHECK(msg(nn::check_window(0, 4, 0, 1, 0, 1)).find("window: kernel 0") == 0);
  CHECK(nn::check_window(INT_MAX - 2, 4, 3, 1, 2, 1).code() == vdt::Errc::capacity_exceeded);
  CHECK(nn::check_window(4, 4, 3, 1, INT_MAX, 1).code() == vdt::Errc::capacity_exceeded);
  CHECK(nn::check_feature_map(0, 65536, 65536, 1, "m").code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(nn::check_feature_map(0, -1, 2, 2, "m")) == "m: the extents -1 x 2 x 2 must be positive");
  CHECK(msg(nn::check_feature_map(11, 3, 2, 2, "m")) == "m has 11 elements, expected 3 x 2 x 2");
  std::vector<float> x(12), y(12);
  CHECK(nn::max_pool2d<float>(x, -3, 2, 2, y).code() == vdt::Errc::invalid_argument);
  // avg_pool2d with count_include_pad divides by the padded window, 100000^2 (past INT_MAX).
  const double one = 1;
  double out = 0;
  nn::Pool2dOptions o;
  o.kernel = 100000;
  o.stride = 100000;
  o.padding = 50000;
  REQUIRE(nn::avg_pool2d<double>(vdt::Span<const double>(&one, 1), 1, 1, 1, vdt::Span<double>(&out, 1), o).is_ok());
  CHECK(out == 1.0 / 1e10);
}

TEST_CASE("adaptive_avg_pool2d bounds its windows in 64 bits (65536 rows onto 65536)") {
  // Identity pooling: every window is one row. (oy + 1) * h passes INT_MAX from oy = 32767 on.
  constexpr int H = 65536;
  std::vector<double> x(H), y(H);
  for (int i = 0; i < H; ++i) x[static_cast<std::size_t>(i)] = i * 0.5;
  REQUIRE(nn::adaptive_avg_pool2d<double>(x, 1, H, 1, y, H, 1).is_ok());
  CHECK(y == x);
}

TEST_CASE("sin-cos tables refuse grids whose patch count wraps") {
  std::vector<float> none;
  const vdt::Status st = nn::sincos_2d<float>(std::size_t{1} << 32, 4, none);
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(st) == "2-D sin-cos table: a 4294967296 x 4294967296 grid overflows");
  CHECK(nn::sincos_1d<float>(kHuge61, 8, none).code() == vdt::Errc::capacity_exceeded);
  std::vector<float> t(4 * 4 * 8);
  CHECK(nn::sincos_2d<float>(4, 8, t).is_ok());
}

TEST_CASE("io::bind refuses a prefixed name past WeightName's capacity instead of looking up a cut one") {
  // With prefix P (155 bytes), "weight" would be cut to P + "weig": the checkpoint below holds
  // exactly that name, so a lookup of the cut name would bind the wrong tensor.
  const std::string prefix = std::string(154, 'p') + ".";
  const std::string cut = prefix + "weig", bias = prefix + "bias";
  const float w[4] = {1, 2, 3, 4}, b[2] = {5, 6};
  vdt::io::TensorInfo t[2];
  t[0].name = cut;
  t[0].rank = 2;
  t[0].shape[0] = t[0].shape[1] = 2;
  t[0].data = w;
  t[0].nbytes = sizeof w;
  t[1].name = bias;
  t[1].rank = 1;
  t[1].shape[0] = 2;
  t[1].data = b;
  t[1].nbytes = sizeof b;
  const vdt::io::Archive archive{t, 2};
  nn::Linear<float, 2, 2> lin;
  vdt::io::BindReport<> report;
  const vdt::Status st = vdt::io::bind(lin, archive, prefix, report);
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(msg(st).find("weight name longer than 159 bytes: '" + prefix.substr(0, 20)) == 0);
  // 160 bytes are one too many; 159 fit, and the tensor is found by its whole name.
  CHECK(vdt::io::bind(lin, archive, std::string(153, 'p') + ".", report).code() == vdt::Errc::capacity_exceeded);
  const std::string fits = std::string(152, 'p') + ".";
  const std::string whole = fits + "weight", fits_bias = fits + "bias";
  t[0].name = whole;
  t[1].name = fits_bias;
  const vdt::Status ok = vdt::io::bind(lin, archive, fits, report);
  REQUIRE_MESSAGE(ok.is_ok(), ok.message());
  CHECK(lin.weight.data()[3] == 4.0f);
  CHECK(lin.bias.data()[1] == 6.0f);
}

}  // namespace nn_bad_input_test
