// nn: every block against torch 1.13 on the same random weights and inputs
// (tools/gen_nn_reference.py, regenerated in every test run), allocation and bad input.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <initializer_list>
#include <limits>
#include <memory>
#include <string>
#include <type_traits>
#include <utility>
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
namespace nn_blocks_test {

namespace {

constexpr int D = 128, Heads = 8;
constexpr std::size_t Tokens = 8, Cond = 32;

using nn_reference::Case;
using nn_reference::scaled_err;
using nn_reference::tolerance;

template <class S>
struct Scratch {
  std::vector<S> memory = std::vector<S>(1 << 20);
  nn::Workspace<S> ws{vdt::Span<S>(memory)};
};

template <class S>
void check(const char* name, const std::vector<S>& got, const Case& c, double tol = tolerance<S>()) {
  nn_reference::check(name, got, c.template get<S>("y"), tol);
}

}  // namespace

TEST_CASE_TEMPLATE("every block matches torch on the same weights", S, float, double) {
  const bool f32 = sizeof(S) == 4;
  Scratch<S> s;
  {
    const auto c = Case::open("linear", f32);
    auto m = std::make_unique<nn::Linear<S, D, 2 * D>>();
    c->load(*m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(Tokens * 2 * D);
    REQUIRE(m->forward(x, Tokens, y, s.ws).is_ok());
    check("linear", y, *c);
  }
  {
    const auto c = Case::open("layer_norm", f32);
    nn::LayerNorm<S, D> m;
    c->load(m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(x.size());
    REQUIRE(m.forward(x, Tokens, y).is_ok());
    check("layer_norm", y, *c);
  }
  {
    const auto c = Case::open("layer_norm_plain", f32);
    nn::LayerNorm<S, D, false> m;
    m.eps = S(1e-6);
    const auto x = c->template get<S>("x");
    std::vector<S> y(x.size());
    REQUIRE(m.forward(x, Tokens, y).is_ok());
    check("layer_norm_plain", y, *c);
  }
  {
    const auto c = Case::open("rms_norm", f32);
    nn::RMSNorm<S, D> m;
    c->load(m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(x.size());
    REQUIRE(m.forward(x, Tokens, y).is_ok());
    check("rms_norm", y, *c);
  }
  for (const auto& [name, act] : {std::pair{"act_relu", nn::Activation::relu}, std::pair{"act_gelu", nn::Activation::gelu},
                                  std::pair{"act_gelu_tanh", nn::Activation::gelu_tanh},
                                  std::pair{"act_silu", nn::Activation::silu}, std::pair{"act_mish", nn::Activation::mish}}) {
    const auto c = Case::open(name, f32);
    auto x = c->template get<S>("x");
    nn::activate(act, vdt::Span<S>(x));
    check(name, x, *c);
  }
  {
    const auto c = Case::open("mlp", f32);
    auto m = std::make_unique<nn::Mlp<S, D, 4 * D>>();
    m->act = nn::Activation::gelu_tanh;
    c->load(*m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(x.size());
    REQUIRE(m->forward(x, Tokens, y, s.ws).is_ok());
    check("mlp", y, *c);
  }
  {
    auto m = std::make_unique<nn::MultiheadAttention<S, D, Heads>>();
    for (const char* name : {"mha_self", "mha_causal", "mha_cross", "mha_cross_masked"}) {
      const auto c = Case::open(name, f32);
      c->load(*m);
      const auto x = c->template get<S>("x");
      std::vector<S> y(x.size());
      nn::AttentionMasks<S> masks;
      std::unique_ptr<bool[]> bools;
      std::vector<S> additive;
      std::size_t n = 0;
      if (std::string(name) == "mha_causal") {
        bools = c->mask("attn_mask_bool", n);
        masks.attn_mask_bool = vdt::Span<const bool>(bools.get(), n);
        // The same mask as `causal`: both spellings must agree.
        nn::AttentionMasks<S> causal;
        causal.causal = true;
        std::vector<S> y2(x.size());
        REQUIRE(m->forward(x, Tokens, y2, s.ws, causal).is_ok());
        check("mha causal flag", y2, *c);
      }
      if (std::string(name) == "mha_cross_masked") {
        bools = c->mask("key_padding_mask", n);
        masks.key_padding_mask = vdt::Span<const bool>(bools.get(), n);
        additive = c->template get<S>("attn_mask");
        masks.attn_mask = additive;
      }
      if (std::string(name).find("cross") != std::string::npos) {
        const auto ctx = c->template get<S>("context");
        REQUIRE(m->forward(x, Tokens, ctx, Cond, y, s.ws, masks).is_ok());
      } else {
        REQUIRE(m->forward(x, Tokens, y, s.ws, masks).is_ok());
      }
      check(name, y, *c);
    }
  }
  {
    const auto c = Case::open("timm_attention", f32);
    auto m = std::make_unique<nn::MultiheadAttention<S, D, Heads, nn::AttentionNames::timm>>();
    c->load(*m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(x.size());
    REQUIRE(m->forward(x, Tokens, y, s.ws).is_ok());
    check("timm_attention", y, *c);
  }
  for (const char* name : {"timestep_dit", "timestep_dp"}) {
    const auto c = Case::open(name, f32);
    const auto t = c->template get<S>("t");
    const bool dit = std::string(name) == "timestep_dit";
    const std::size_t dim = dit ? 256 : 128;
    std::vector<S> y(t.size() * dim);
    nn::TimestepEmbeddingOptions o;
    o.flip_sin_to_cos = dit;
    o.downscale_freq_shift = dit ? 0 : 1;
    for (std::size_t i = 0; i < t.size(); ++i) {
      REQUIRE(nn::timestep_embedding(t[i], vdt::Span<S>(y.data() + i * dim, dim), o).is_ok());
    }
    // float: the argument t * freq is ~1000 rad at t = 999, where one ulp of freq (torch's
    // vectorised exp against glibc's) moves sin/cos by t * ulp ~ 6e-5: the tolerance is 4 ulp
    // of the largest argument. double: 1e-12.
    check(name, y, *c, f32 ? 4 * 999.0 * 0x1p-23 : 1e-12);
  }
  {
    // Position tables are computed in double (as MAE/DiT compute them in numpy), then rounded.
    // Tolerance in double 1e-14: numpy 1.24's float64 sin/cos are its AVX-512 SVML kernels
    // (within 4 ulp), not glibc's.
    const auto c1 = Case::open("sincos_1d", f32);
    std::vector<S> t1(50 * 64);
    REQUIRE(nn::sincos_1d<S>(50, 64, t1).is_ok());
    check("sincos_1d", t1, *c1, f32 ? 1e-7 : 1e-14);
    const auto c2 = Case::open("sincos_2d", f32);
    std::vector<S> t2(49 * 64);
    REQUIRE(nn::sincos_2d<S>(7, 64, t2).is_ok());
    check("sincos_2d", t2, *c2, f32 ? 1e-7 : 1e-14);
    const auto ce = Case::open("embedding", f32);
    auto table = std::make_unique<nn::Embedding<S, 10, D>>();
    ce->load(*table);
    const auto index = ce->template get<S>("index");
    std::vector<S> rows(index.size() * D);
    for (std::size_t i = 0; i < index.size(); ++i) {
      REQUIRE(table->lookup(static_cast<std::size_t>(index[i]), vdt::Span<S>(rows.data() + i * D, D)).is_ok());
    }
    check("embedding", rows, *ce, 0.0);
  }
  {
    const auto c = Case::open("timestep_embedder", f32);
    auto m = std::make_unique<nn::TimestepEmbedder<S, D>>();
    c->load(*m);
    const auto t = c->template get<S>("t");
    std::vector<S> y(t.size() * D);
    for (std::size_t i = 0; i < t.size(); ++i) {
      REQUIRE(m->forward(t[i], vdt::Span<S>(y.data() + i * D, D), s.ws).is_ok());
    }
    check("timestep_embedder", y, *c, f32 ? 4 * 999.0 * 0x1p-23 : 1e-12);
  }
  {
    const auto c = Case::open("dit_block", f32);
    auto m = std::make_unique<nn::DiTBlock<S, D, Heads>>();
    c->load(*m);
    auto x = c->template get<S>("x");
    const auto cv = c->template get<S>("c");
    REQUIRE(m->forward(vdt::Span<S>(x), Tokens, cv, s.ws).is_ok());
    check("dit_block", x, *c);
  }
  {
    const auto c = Case::open("cross_dit_block", f32);
    auto m = std::make_unique<nn::CrossDiTBlock<S, D, Heads>>();
    c->load(*m);
    auto x = c->template get<S>("x");
    const auto cv = c->template get<S>("c");
    const auto ctx = c->template get<S>("context");
    std::vector<S> kv(m->kv_cache_size(Cond));
    nn::KvCache<S> cache{vdt::Span<S>(kv), 0};
    REQUIRE(m->precompute(ctx, Cond, cache, s.ws).is_ok());
    REQUIRE(m->forward(vdt::Span<S>(x), Tokens, cv, cache, s.ws).is_ok());
    check("cross_dit_block", x, *c);
  }
  {
    const auto c = Case::open("final_layer", f32);
    auto m = std::make_unique<nn::FinalLayer<S, D, 2>>();
    c->load(*m);
    const auto x = c->template get<S>("x");
    const auto cv = c->template get<S>("c");
    std::vector<S> y(Tokens * 2);
    REQUIRE(m->forward(x, Tokens, cv, y, s.ws).is_ok());
    check("final_layer", y, *c);
  }
}

TEST_CASE_TEMPLATE("convolution, folded BatchNorm, pooling and bilinear resizing match torch", S, float, double) {
  const bool f32 = sizeof(S) == 4;
  Scratch<S> s;
  constexpr int C = 16, H = 20, W = 24;
  {
    const auto c = Case::open("conv2d", f32);
    auto m = std::make_unique<nn::Conv2d<S, C, 32, 3>>();
    m->stride = 2;
    m->padding = 1;
    c->load(*m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(32 * static_cast<std::size_t>(m->out_h(H) * m->out_w(W)));
    REQUIRE(m->forward(x, H, W, y, s.ws).is_ok());
    check("conv2d", y, *c);
  }
  {
    const auto c = Case::open("conv2d_dilated", f32);
    auto m = std::make_unique<nn::Conv2d<S, C, 8, 3>>();
    m->padding = 2;
    m->dilation = 2;
    c->load(*m);
    const auto x = c->template get<S>("x");
    std::vector<S> y(8 * static_cast<std::size_t>(m->out_h(H) * m->out_w(W)));
    REQUIRE(m->forward(x, H, W, y, s.ws).is_ok());
    check("conv2d_dilated", y, *c);
  }
  {
    const auto c = Case::open("conv2d_bn", f32);
    auto m = std::make_unique<nn::Conv2d<S, C, 32, 3>>();
    m->padding = 1;
    nn::BatchNorm2d<S, 32> bn;
    vdt::io::BindReport<> r;
    REQUIRE(vdt::io::bind(*m, c->st.archive(), "m.0.", r).is_ok());
    REQUIRE(vdt::io::bind(bn, c->st.archive(), "m.1.", r).is_ok());
    REQUIRE(nn::fold_batchnorm(*m, bn).is_ok());
    const auto x = c->template get<S>("x");
    std::vector<S> y(32 * static_cast<std::size_t>(H * W));
    REQUIRE(m->forward(x, H, W, y, s.ws).is_ok());
    check("conv2d_bn (folded)", y, *c);
  }
  nn::Pool2dOptions pool;
  pool.kernel = 3;
  pool.stride = 2;
  pool.padding = 1;
  const int ho = nn::conv_out_size(H, 3, 2, 1), wo = nn::conv_out_size(W, 3, 2, 1);
  {
    const auto c = Case::open("avg_pool", f32);
    const auto x = c->template get<S>("x");
    std::vector<S> y(static_cast<std::size_t>(C * ho * wo));
    REQUIRE(nn::avg_pool2d<S>(x, C, H, W, y, pool).is_ok());
    check("avg_pool", y, *c);
  }
  {
    const auto c = Case::open("max_pool", f32);
    const auto x = c->template get<S>("x");
    std::vector<S> y(static_cast<std::size_t>(C * ho * wo));
    REQUIRE(nn::max_pool2d<S>(x, C, H, W, y, pool).is_ok());
    check("max_pool", y, *c);
  }
  {
    const auto c = Case::open("adaptive_avg_pool", f32);
    const auto x = c->template get<S>("x");
    std::vector<S> y(static_cast<std::size_t>(C * 5 * 7));
    REQUIRE(nn::adaptive_avg_pool2d<S>(x, C, H, W, y, 5, 7).is_ok());
    check("adaptive_avg_pool", y, *c);
  }
  for (const bool ac : {true, false}) {
    const auto c = Case::open(ac ? "upsample_ac" : "upsample_hp", f32);
    const auto x = c->template get<S>("x");
    std::vector<S> y(static_cast<std::size_t>(C * 31 * 45));
    REQUIRE(nn::upsample_bilinear<S>(x, C, H, W, y, 31, 45, ac).is_ok());
    check(ac ? "upsample align_corners" : "upsample half-pixel", y, *c);
  }
  // Bad windows.
  std::vector<S> x(C * H * W), y(C * H * W);
  nn::Pool2dOptions bad;
  bad.kernel = 2;
  bad.padding = 2;
  CHECK(nn::avg_pool2d<S>(x, C, H, W, y, bad).code() == vdt::Errc::invalid_argument);
  nn::Conv2d<S, C, 1, 3> conv;
  conv.stride = 0;
  CHECK(conv.forward(x, H, W, y, s.ws).code() == vdt::Errc::invalid_argument);
}

// The im2col bands (strides 1 and 2 copy a register at a time, the last one overlapping) against
// the window formula, value for value: strides 1-3, kernels 1-5, paddings past the kernel,
// dilation, rows narrower than one register and one past a register of every target (4, 8 or 16
// floats, 2, 4 or 8 doubles), bands that start and end inside an output row.
TEST_CASE_TEMPLATE("im2col bands hold each window's input pixels, zero outside", S, float, double) {
  std::size_t windows = 0, wrong = 0;
  const int cin = 2, h = 5;
  for (const int w : {1, 2, 3, 5, 8, 9, 16, 17, 18, 33, 34, 300, 601}) {
    std::vector<S> x(static_cast<std::size_t>(cin * h * w));
    for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<S>(i + 1);
    for (const int stride : {1, 2, 3}) {
      for (const int k : {1, 2, 3, 4, 5}) {
        for (const int padding : {0, 1, 2, 3}) {
          for (const int dilation : {1, 2}) {
            const int ho = nn::conv_out_size(h, k, stride, padding, dilation);
            const int wo = nn::conv_out_size(w, k, stride, padding, dilation);
            if (ho < 1 || wo < 1) continue;
            ++windows;
            const auto n = static_cast<std::size_t>(ho * wo), depth = static_cast<std::size_t>(cin * k * k);
            for (const std::size_t band : {std::size_t(7), std::size_t(64), n}) {
              for (std::size_t first = 0; first < n; first += band) {
                const std::size_t count = std::min(band, n - first), ld = count + 3;
                std::vector<S> col(depth * ld, S(-7));
                nn::detail::im2col_band(x.data(), cin, h, w, k, stride, padding, dilation, wo, first, count, col.data(), ld,
                                        nn::detail::RowSpan{0, 0});
                for (std::size_t row = 0; row < depth; ++row) {
                  const int c = static_cast<int>(row) / (k * k), ky = static_cast<int>(row) / k % k, kx = static_cast<int>(row) % k;
                  for (std::size_t j = 0; j < count; ++j) {
                    const int oy = static_cast<int>((first + j) / static_cast<std::size_t>(wo));
                    const int ox = static_cast<int>((first + j) % static_cast<std::size_t>(wo));
                    const int iy = oy * stride - padding + ky * dilation, ix = ox * stride - padding + kx * dilation;
                    const bool inside = iy >= 0 && iy < h && ix >= 0 && ix < w;
                    const S want = inside ? x[static_cast<std::size_t>((c * h + iy) * w + ix)] : S(0);
                    wrong += col[row * ld + j] != want ? 1 : 0;
                  }
                }
              }
            }
          }
        }
      }
    }
  }
  CHECK(windows == 1356);  // of the 13 x 3 x 5 x 4 x 2 = 1560 windows, those with an output pixel
  CHECK(wrong == 0);
}

// The direct convolution (packed output-channel blocks, nn::PackedConvWeights) against the im2col
// product (the same module unpacked) and the seven-loop sum in long double, at every window the
// direct path splits differently: rows narrower than a tile, rows whose every pixel touches the
// padding, output rows wholly in the padding (padding 3 of a 3-tap kernel), strides 1-3,
// dilation 2, even kernels, and output channels past the last whole block (14 and 40 leave
// blocks partly empty). Bound: a sum of n products, in any order, is within n eps sum|w x| of the
// exact sum (recursive summation, Higham's gamma_n); n = the taps plus the bias.
template <class Conv>
void check_direct_conv(std::size_t& cases, std::size_t& direct_cases) {
  using S = std::remove_cv_t<std::remove_reference_t<decltype(std::declval<Conv>().weight[0])>>;
  constexpr int Cin = Conv::in_channels, Cout = Conv::out_channels, K = Conv::kernel_size;
  auto packed = std::make_unique<Conv>(), plain = std::make_unique<Conv>();
  vdt::PhiloxStream rng(41 + K);
  const auto draw = [&] { return static_cast<S>(2.0 * rng.uniform<double>() - 1.0); };
  for (std::size_t i = 0; i < packed->weight.size(); ++i) plain->weight[i] = packed->weight[i] = draw();
  for (std::size_t i = 0; i < packed->bias.size(); ++i) plain->bias[i] = packed->bias[i] = draw();
  packed->pack();
  CHECK((packed->packed.blocks_or_null() != nullptr) == (decltype(packed->packed)::blocks > 0));
  CHECK(plain->packed.blocks_or_null() == nullptr);  // written directly, never packed: im2col
  const S eps = std::numeric_limits<S>::epsilon();
  for (const auto& extent : {std::pair{1, 1}, {2, 3}, {3, 5}, {5, 7}, {4, 13}, {7, 30}, {6, 61}}) {
    const int h = extent.first, w = extent.second;
    std::vector<S> x(static_cast<std::size_t>(Cin * h * w));
    for (S& v : x) v = draw();
    for (const int stride : {1, 2, 3}) {
      for (const int padding : {0, 1, 3}) {
        for (const int dilation : {1, 2}) {
          for (Conv* m : {packed.get(), plain.get()}) {
            m->stride = stride;
            m->padding = padding;
            m->dilation = dilation;
          }
          const int ho = packed->out_h(h), wo = packed->out_w(w);
          if (ho < 1 || wo < 1) continue;
          ++cases;
          direct_cases += packed->packed.blocks_or_null() != nullptr && !Conv::reads_input_directly(h, w, stride, padding);
          const auto n = static_cast<std::size_t>(Cout * ho * wo);
          std::vector<S> yd(n), yb(n), mem(packed->workspace_size(h, w));
          nn::Workspace<S> ws(mem);
          REQUIRE(packed->forward(x, h, w, yd, ws).is_ok());
          REQUIRE(plain->forward(x, h, w, yb, ws).is_ok());
          std::size_t wrong = 0;
          for (int o = 0; o < Cout; ++o) {
            for (int oy = 0; oy < ho; ++oy) {
              for (int ox = 0; ox < wo; ++ox) {
                long double sum = Conv::has_bias ? packed->bias[static_cast<std::size_t>(o)] : S(0), mag = std::fabs(sum);
                for (int c = 0; c < Cin; ++c) {
                  for (int ky = 0; ky < K; ++ky) {
                    for (int kx = 0; kx < K; ++kx) {
                      const int iy = oy * stride - padding + ky * dilation, ix = ox * stride - padding + kx * dilation;
                      if (iy < 0 || iy >= h || ix < 0 || ix >= w) continue;
                      const long double t = static_cast<long double>(packed->weight[static_cast<std::size_t>(((o * Cin + c) * K + ky) * K + kx)]) *
                                            x[static_cast<std::size_t>((c * h + iy) * w + ix)];
                      sum += t;
                      mag += std::fabs(t);
                    }
                  }
                }
                const std::size_t i = static_cast<std::size_t>((o * ho + oy) * wo + ox);
                const long double bound = static_cast<long double>(Cin * K * K + 1) * eps * mag;
                wrong += std::fabs(yd[i] - sum) > bound || std::fabs(yb[i] - sum) > bound ? 1 : 0;
              }
            }
          }
          CAPTURE(h);
          CAPTURE(w);
          CAPTURE(stride);
          CAPTURE(padding);
          CAPTURE(dilation);
          CHECK(wrong == 0);
        }
      }
    }
  }
}

TEST_CASE_TEMPLATE("the direct convolution and the im2col product both give the window sums", S, float, double) {
  std::size_t cases = 0, direct = 0;
  // 64 output channels fill whole blocks on every target: every window runs direct (none in
  // builds without packed copies, VDT_NN_PACKED_WEIGHTS=0, as the aarch64 and firmware ones).
  check_direct_conv<nn::Conv2d<S, 3, 64, 3>>(cases, direct);
  CHECK(direct == (VDT_NN_PACKED_WEIGHTS ? cases : std::size_t{0}));
  // Blocks partly empty where the target's block width allows (AVX2: 16 floats or 8 doubles).
  check_direct_conv<nn::Conv2d<S, 5, 14, 5>>(cases, direct);
  check_direct_conv<nn::Conv2d<S, 2, 40, 2, false>>(cases, direct);
  const std::size_t before = direct;
  check_direct_conv<nn::Conv2d<S, 4, 64, 1>>(cases, direct);  // 1 x 1: always the product
  CHECK(direct == before);
  CHECK(cases == 408);  // the windows with an output pixel, of 4 x 7 x 3 x 3 x 2 = 504
}

TEST_CASE("cached keys and values give the uncached result; float follows double") {
  // The cross-attention block through a KvCache computed once equals the same block run twice
  // from the cache (the planner reuses it at every denoising step): bit for bit.
  const auto c = Case::open("cross_dit_block", true);
  auto m = std::make_unique<nn::CrossDiTBlock<float, D, Heads>>();
  c->load(*m);
  const auto x0 = c->get<float>("x");
  const auto cv = c->get<float>("c");
  const auto ctx = c->get<float>("context");
  Scratch<float> s;
  std::vector<float> kv(m->kv_cache_size(Cond));
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  REQUIRE(m->precompute(ctx, Cond, cache, s.ws).is_ok());
  auto a = x0, b = x0;
  REQUIRE(m->forward(vdt::Span<float>(a), Tokens, cv, cache, s.ws).is_ok());
  REQUIRE(m->forward(vdt::Span<float>(b), Tokens, cv, cache, s.ws).is_ok());
  CHECK(a == b);
  // The attention alone: forward(x, context) (which fills a cache in the workspace) equals
  // forward_cached with a cache filled beforehand.
  auto att = std::make_unique<nn::MultiheadAttention<float, D, Heads>>();
  std::vector<float> y1(x0.size()), y2(x0.size());
  for (std::size_t i = 0; i < static_cast<std::size_t>(3 * D * D); ++i) att->in_proj_weight.data()[i] = 0.01f * std::sin(0.3f * static_cast<float>(i));
  REQUIRE(att->forward(x0, Tokens, ctx, Cond, y1, s.ws).is_ok());
  std::vector<float> kv2(att->kv_cache_size(Cond));
  nn::KvCache<float> c2{vdt::Span<float>(kv2), 0};
  REQUIRE(att->precompute_kv(ctx, Cond, c2, s.ws).is_ok());
  REQUIRE(att->forward_cached(x0, Tokens, c2, y2, s.ws).is_ok());
  CHECK(y1 == y2);

  // float against double on the DiT block, both against torch above; here against each other:
  // 1e-5 of the scale, as the float tolerance.
  const auto cd = Case::open("dit_block", false);
  auto md = std::make_unique<nn::DiTBlock<double, D, Heads>>();
  auto mf = std::make_unique<nn::DiTBlock<float, D, Heads>>();
  cd->load(*md);
  vdt::io::BindOptions convert;
  convert.convert_dtypes = true;
  cd->load(*mf, convert);  // F64 to float, asked for
  auto xd = cd->get<double>("x");
  auto xf = cd->get<float>("x");
  const auto cdd = cd->get<double>("c");
  const auto cdf = cd->get<float>("c");
  Scratch<double> sd;
  REQUIRE(md->forward(vdt::Span<double>(xd), Tokens, cdd, sd.ws).is_ok());
  REQUIRE(mf->forward(vdt::Span<float>(xf), Tokens, cdf, s.ws).is_ok());
  std::vector<float> xdf(xd.begin(), xd.end());
  CHECK(scaled_err(xf, xdf) <= 1e-5);
}

TEST_CASE("no forward allocates, and workspace_size covers what a forward takes") {
  auto block = std::make_unique<nn::CrossDiTBlock<float, D, Heads>>();
  auto dit = std::make_unique<nn::DiTBlock<float, D, Heads>>();
  auto final_layer = std::make_unique<nn::FinalLayer<float, D, 2>>();
  auto temb = std::make_unique<nn::TimestepEmbedder<float, D>>();
  std::vector<float> x(Tokens * D, 0.1f), c(D, 0.2f), ctx(Cond * D, 0.3f), y(Tokens * 2), e(D);
  const std::size_t need = std::max({block->workspace_size(Tokens, Cond), dit->workspace_size(Tokens),
                                     final_layer->workspace_size(Tokens), temb->workspace_size()});
  std::vector<float> memory(need + 16), kv(block->kv_cache_size(Cond));
  nn::Workspace<float> ws(memory);
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  auto conv = std::make_unique<nn::Conv2d<float, 16, 32, 3>>();
  conv->padding = 1;
  auto direct = std::make_unique<nn::Conv2d<float, 16, 32, 3>>();  // packed: the direct convolution
  direct->padding = 1;
  direct->pack();
  std::vector<float> fmap(16 * 20 * 24, 0.5f), fout(32 * 20 * 24), pooled(16 * 10 * 12), up(16 * 40 * 48);
  std::vector<float> conv_memory(conv->workspace_size(20, 24));
  nn::Workspace<float> conv_ws(conv_memory);
  vdt::testing::AllocationScope scope;
  CHECK(conv->forward(fmap, 20, 24, fout, conv_ws).is_ok());
  CHECK(direct->forward(fmap, 20, 24, fout, conv_ws).is_ok());
  CHECK(nn::avg_pool2d<float>(fmap, 16, 20, 24, pooled).is_ok());
  CHECK(nn::max_pool2d<float>(fmap, 16, 20, 24, pooled).is_ok());
  CHECK(nn::adaptive_avg_pool2d<float>(fmap, 16, 20, 24, pooled, 10, 12).is_ok());
  CHECK(nn::upsample_bilinear<float>(fmap, 16, 20, 24, up, 40, 48, false).is_ok());
  CHECK(temb->forward(500.0f, e, ws).is_ok());
  CHECK(block->precompute(ctx, Cond, cache, ws).is_ok());
  CHECK(block->forward(vdt::Span<float>(x), Tokens, c, cache, ws).is_ok());
  CHECK(dit->forward(vdt::Span<float>(x), Tokens, c, ws).is_ok());
  CHECK(final_layer->forward(x, Tokens, c, y, ws).is_ok());
  CHECK(scope.counts().total() == 0);
  CHECK(ws.high_water() <= memory.size());
}

TEST_CASE("bad input gets a Status naming what and where") {
  auto att = std::make_unique<nn::MultiheadAttention<float, D, Heads>>();
  std::vector<float> x(Tokens * D, 0.1f), y(Tokens * D), memory(1 << 18);
  nn::Workspace<float> ws(memory);
  // Mismatched run-time extents.
  vdt::Status st = att->forward(vdt::Span<const float>(x.data(), x.size() - 1), Tokens, y, ws);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()) == "attention input has 1023 elements, expected 8 x 128");
  // Masks that hide every key from a query.
  bool all[Tokens * Tokens];
  std::fill(std::begin(all), std::end(all), false);
  for (std::size_t j = 0; j < Tokens; ++j) all[3 * Tokens + j] = true;
  nn::AttentionMasks<float> masks;
  masks.attn_mask_bool = vdt::Span<const bool>(all, Tokens * Tokens);
  st = att->forward(x, Tokens, y, ws, masks);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "attention: the masks hide every key from query 3");
  bool pad[Tokens];
  std::fill(std::begin(pad), std::end(pad), true);
  nn::AttentionMasks<float> padded;
  padded.key_padding_mask = vdt::Span<const bool>(pad, Tokens);
  CHECK(att->forward(x, Tokens, y, ws, padded).code() == vdt::Errc::invalid_argument);
  padded.key_padding_mask = vdt::Span<const bool>(pad, Tokens - 1);
  CHECK(std::string(att->forward(x, Tokens, y, ws, padded).message()) == "key_padding_mask has 7 entries, expected 8");
  // Attention to no keys at all.
  nn::KvCache<float> empty;
  st = att->forward_cached(x, Tokens, empty, y, ws);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()) == "attention: the KvCache holds no keys");
  // NaN where the caller asks for checking.
  x[5 * D + 17] = NAN;
  st = vdt::check_finite<float>(x, "x", D);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(std::string(st.message()) == "x[5, 17] is nan");
  // A workspace too small for the forward.
  std::vector<float> tiny(100);
  nn::Workspace<float> small(tiny);
  x[5 * D + 17] = 0;
  st = att->forward(x, Tokens, y, small);
  CHECK(st.code() == vdt::Errc::capacity_exceeded);
  CHECK(std::string(st.message()).find("workspace: attention keys/values needs") == 0);
  // A checkpoint without the tensor, or with the wrong shape.
  const auto c = Case::open("linear", true);
  nn::Linear<float, D, D> wrong;
  vdt::io::BindReport<> report;
  st = vdt::io::bind(wrong, c->st.archive(), "m.", report);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(st.message()).find("binding 'm.': 2 problems, first: wrong shape 'm.weight': expected [128, 128], got [") == 0);
  CHECK(std::string(vdt::io::bind(wrong, c->st.archive(), "missing.", report).message()) ==
        "binding 'missing.': 2 problems, first: missing 'missing.weight'");
  // Embedding lookups out of range.
  nn::Embedding<float, 4, 8> table;
  std::vector<float> row(8);
  CHECK(table.lookup(4, row).code() == vdt::Errc::out_of_range);
}

// ---- a plain-loop double reference ------------------------------------------------------------------
// The same blocks written as direct loops over the formulas (no GEMM, no packets, no workspace),
// on the weights of the float64 reference files. vdt's double blocks must match it within 1e-12 of
// the output's scale: both evaluate the same sums in double, in different orders.
namespace plain {

using V = std::vector<double>;

V linear(const V& x, std::size_t rows, int in, int out, const double* w, const double* b) {
  V y(rows * static_cast<std::size_t>(out));
  for (std::size_t i = 0; i < rows; ++i) {
    for (int j = 0; j < out; ++j) {
      double s = b != nullptr ? b[j] : 0.0;
      for (int p = 0; p < in; ++p) s += x[i * static_cast<std::size_t>(in) + static_cast<std::size_t>(p)] * w[j * in + p];
      y[i * static_cast<std::size_t>(out) + static_cast<std::size_t>(j)] = s;
    }
  }
  return y;
}

V layer_norm(const V& x, std::size_t rows, int d, double eps) {
  const auto du = static_cast<std::size_t>(d);
  V y(x.size());
  for (std::size_t i = 0; i < rows; ++i) {
    double mean = 0, var = 0;
    for (int c = 0; c < d; ++c) mean += x[i * du + static_cast<std::size_t>(c)] / d;
    for (int c = 0; c < d; ++c) var += (x[i * du + static_cast<std::size_t>(c)] - mean) * (x[i * du + static_cast<std::size_t>(c)] - mean) / d;
    for (int c = 0; c < d; ++c) y[i * du + static_cast<std::size_t>(c)] = (x[i * du + static_cast<std::size_t>(c)] - mean) / std::sqrt(var + eps);
  }
  return y;
}

double gelu_tanh(double v) { return 0.5 * v * (1 + std::tanh(std::sqrt(2 / 3.14159265358979323846) * (v + 0.044715 * v * v * v))); }
double silu(double v) { return v / (1 + std::exp(-v)); }

// softmax(q k^T / sqrt(hd)) v per head, then the output projection.
V attention(const V& x, std::size_t rows, const V& ctx, std::size_t keys, int d, int heads, const double* win,
            const double* bin, const double* wout, const double* bout) {
  const V q = linear(x, rows, d, d, win, bin);
  const V k = linear(ctx, keys, d, d, win + d * d, bin + d);
  const V v = linear(ctx, keys, d, d, win + 2 * d * d, bin + 2 * d);
  const int hd = d / heads;
  const auto du = static_cast<std::size_t>(d);
  V o(rows * du);
  for (int h = 0; h < heads; ++h) {
    for (std::size_t i = 0; i < rows; ++i) {
      V p(keys);
      double max = -INFINITY, sum = 0;
      for (std::size_t j = 0; j < keys; ++j) {
        double s = 0;
        for (int e = 0; e < hd; ++e) s += q[i * du + static_cast<std::size_t>(h * hd + e)] * k[j * du + static_cast<std::size_t>(h * hd + e)];
        p[j] = s / std::sqrt(static_cast<double>(hd));
        max = std::max(max, p[j]);
      }
      for (double& e : p) sum += (e = std::exp(e - max));
      for (int e = 0; e < hd; ++e) {
        double s = 0;
        for (std::size_t j = 0; j < keys; ++j) s += p[j] / sum * v[j * du + static_cast<std::size_t>(h * hd + e)];
        o[i * du + static_cast<std::size_t>(h * hd + e)] = s;
      }
    }
  }
  return linear(o, rows, d, d, wout, bout);
}

// One adaLN-Zero branch on x [rows x d]: x += gate * f(LN(x) * (1 + scale) + shift), with the
// chunk's shift, scale and gate at mod[3 chunk d ..].
template <class F>
void dit_branch(V& x, std::size_t rows, int d, const V& mod, int chunk, const F& f) {
  const auto du = static_cast<std::size_t>(d), c0 = static_cast<std::size_t>(3 * chunk) * du;
  V h = layer_norm(x, rows, d, 1e-6);
  for (std::size_t i = 0; i < rows; ++i) {
    for (std::size_t e = 0; e < du; ++e) h[i * du + e] = h[i * du + e] * (1 + mod[c0 + du + e]) + mod[c0 + e];
  }
  const V y = f(h);
  for (std::size_t i = 0; i < rows; ++i) {
    for (std::size_t e = 0; e < du; ++e) x[i * du + e] += mod[c0 + 2 * du + e] * y[i * du + e];
  }
}

// Linear(SiLU(c)): the adaLN chunks.
V modulation(const V& c, int d, int chunks, const double* w, const double* b) {
  V sc(c.size());
  for (std::size_t i = 0; i < c.size(); ++i) sc[i] = silu(c[i]);
  return linear(sc, 1, d, chunks * d, w, b);
}

V mlp_gelu_tanh(const V& h, std::size_t rows, int d, int hidden, const double* w1, const double* b1, const double* w2,
                const double* b2) {
  V a = linear(h, rows, d, hidden, w1, b1);
  for (double& e : a) e = gelu_tanh(e);
  return linear(a, rows, hidden, d, w2, b2);
}

// torch's bilinear source coordinate and its two neighbours.
struct Tap {
  int i0, i1;
  double frac;
};
Tap bilinear_tap(int dst, int in, int out, bool align_corners) {
  double src = align_corners ? (out > 1 ? dst * static_cast<double>(in - 1) / (out - 1) : 0.0)
                             : (dst + 0.5) * static_cast<double>(in) / out - 0.5;
  if (src < 0) src = 0;
  const int i0 = std::min(static_cast<int>(std::floor(src)), in - 1);
  return {i0, std::min(i0 + 1, in - 1), src - i0};
}

}  // namespace plain

TEST_CASE("double blocks match a plain-loop double reference") {
  constexpr double tol = 1e-12;
  Scratch<double> s;
  const auto rel = [](const std::vector<double>& got, const std::vector<double>& want) {
    const double e = scaled_err(got, want);
    char line[64];
    std::snprintf(line, sizeof line, "plain-loop reference: %.3g", e);
    MESSAGE(line);
    return e;
  };
  {  // Linear
    const auto c = Case::open("linear", false);
    auto m = std::make_unique<nn::Linear<double, D, 2 * D>>();
    c->load(*m);
    const auto x = c->template get<double>("x");
    std::vector<double> y(Tokens * 2 * D);
    REQUIRE(m->forward(x, Tokens, y, s.ws).is_ok());
    CHECK(rel(y, plain::linear(x, Tokens, D, 2 * D, m->weight.data(), m->bias.data())) <= tol);
  }
  {  // cross-attention with torch's names
    const auto c = Case::open("mha_cross", false);
    auto m = std::make_unique<nn::MultiheadAttention<double, D, Heads>>();
    c->load(*m);
    const auto x = c->template get<double>("x");
    const auto ctx = c->template get<double>("context");
    std::vector<double> y(x.size());
    REQUIRE(m->forward(x, Tokens, ctx, Cond, y, s.ws).is_ok());
    const auto want = plain::attention(x, Tokens, ctx, Cond, D, Heads, m->in_proj_weight.data(), m->in_proj_bias.data(),
                                       m->out_proj.weight.data(), m->out_proj.bias.data());
    CHECK(rel(y, want) <= tol);
  }
  {  // the cross-attention DiT block, composed from the plain pieces
    const auto c = Case::open("cross_dit_block", false);
    auto m = std::make_unique<nn::CrossDiTBlock<double, D, Heads>>();
    c->load(*m);
    auto x = c->template get<double>("x");
    const auto cv = c->template get<double>("c");
    const auto ctx = c->template get<double>("context");
    const auto mod = plain::modulation(cv, D, 9, m->adaLN_modulation.weight.data(), m->adaLN_modulation.bias.data());
    std::vector<double> want = x;
    plain::dit_branch(want, Tokens, D, mod, 0, [&](const std::vector<double>& h) {
      return plain::attention(h, Tokens, h, Tokens, D, Heads, m->attn.in_proj_weight.data(), m->attn.in_proj_bias.data(),
                              m->attn.out_proj.weight.data(), m->attn.out_proj.bias.data());
    });
    plain::dit_branch(want, Tokens, D, mod, 1, [&](const std::vector<double>& h) {
      return plain::attention(h, Tokens, ctx, Cond, D, Heads, m->cross_attn.in_proj_weight.data(),
                              m->cross_attn.in_proj_bias.data(), m->cross_attn.out_proj.weight.data(),
                              m->cross_attn.out_proj.bias.data());
    });
    plain::dit_branch(want, Tokens, D, mod, 2, [&](const std::vector<double>& h) {
      return plain::mlp_gelu_tanh(h, Tokens, D, 4 * D, m->mlp.fc1.weight.data(), m->mlp.fc1.bias.data(),
                                  m->mlp.fc2.weight.data(), m->mlp.fc2.bias.data());
    });
    std::vector<double> kv(m->kv_cache_size(Cond));
    nn::KvCache<double> cache{vdt::Span<double>(kv), 0};
    REQUIRE(m->precompute(ctx, Cond, cache, s.ws).is_ok());
    REQUIRE(m->forward(vdt::Span<double>(x), Tokens, cv, cache, s.ws).is_ok());
    CHECK(rel(x, want) <= tol);
  }
  {  // Conv2d as the direct seven-loop sum
    const auto c = Case::open("conv2d", false);
    auto m = std::make_unique<nn::Conv2d<double, 16, 32, 3>>();
    m->stride = 2;
    m->padding = 1;
    c->load(*m);
    const auto x = c->template get<double>("x");
    const int H = 20, W = 24, ho = m->out_h(H), wo = m->out_w(W);
    std::vector<double> y(static_cast<std::size_t>(32 * ho * wo)), want(y.size());
    REQUIRE(m->forward(x, H, W, y, s.ws).is_ok());
    for (int o = 0; o < 32; ++o) {
      for (int oy = 0; oy < ho; ++oy) {
        for (int ox = 0; ox < wo; ++ox) {
          double sum = m->bias[static_cast<std::size_t>(o)];
          for (int ci = 0; ci < 16; ++ci) {
            for (int ky = 0; ky < 3; ++ky) {
              for (int kx = 0; kx < 3; ++kx) {
                const int iy = oy * 2 - 1 + ky, ix = ox * 2 - 1 + kx;
                if (iy < 0 || iy >= H || ix < 0 || ix >= W) continue;
                sum += m->weight[static_cast<std::size_t>(((o * 16 + ci) * 3 + ky) * 3 + kx)] * x[static_cast<std::size_t>((ci * H + iy) * W + ix)];
              }
            }
          }
          want[static_cast<std::size_t>((o * ho + oy) * wo + ox)] = sum;
        }
      }
    }
    CHECK(rel(y, want) <= tol);
  }
}

TEST_CASE("the other double blocks match the plain loop too") {
  // Norms, activations, the DiT block, the final layer, the timestep embedder, the folded
  // convolution, pooling and resizing, each as direct loops over torch's documented formula on the
  // float64 reference inputs. Tolerance 1e-12 of the output's scale, as above. (The sin-cos tables
  // and the embedding lookup are direct loops already; they have the float64 check against numpy.)
  constexpr double tol = 1e-12;
  using V = std::vector<double>;
  Scratch<double> s;
  const auto rel = [](const V& got, const V& want) {
    const double e = scaled_err(got, want);
    char line[64];
    std::snprintf(line, sizeof line, "plain-loop reference: %.3g", e);
    MESSAGE(line);
    return e;
  };
  const auto du = static_cast<std::size_t>(D);
  {  // LayerNorm with affine parameters, eps 1e-5; RMSNorm, eps 1e-6
    const auto c = Case::open("layer_norm", false);
    nn::LayerNorm<double, D> m;
    c->load(m);
    const auto x = c->get<double>("x");
    V y(x.size()), want = plain::layer_norm(x, Tokens, D, 1e-5);
    for (std::size_t i = 0; i < want.size(); ++i) want[i] = want[i] * m.weight[i % du] + m.bias[i % du];
    REQUIRE(m.forward(x, Tokens, y).is_ok());
    CHECK(rel(y, want) <= tol);
    const auto cr = Case::open("rms_norm", false);
    nn::RMSNorm<double, D> r;
    cr->load(r);
    const auto xr = cr->get<double>("x");
    V yr(xr.size()), wr(xr.size());
    for (std::size_t i = 0; i < Tokens; ++i) {
      double ms = 0;
      for (std::size_t e = 0; e < du; ++e) ms += xr[i * du + e] * xr[i * du + e] / D;
      for (std::size_t e = 0; e < du; ++e) wr[i * du + e] = xr[i * du + e] / std::sqrt(ms + 1e-6) * r.weight[e];
    }
    REQUIRE(r.forward(xr, Tokens, yr).is_ok());
    CHECK(rel(yr, wr) <= tol);
  }
  {  // the activations, from their definitions (torch's softplus threshold 20 in mish)
    const auto formula = [](nn::Activation a, double v) {
      switch (a) {
        case nn::Activation::relu: return v > 0 ? v : 0.0;
        case nn::Activation::gelu: return 0.5 * v * (1 + std::erf(v / std::sqrt(2.0)));
        case nn::Activation::gelu_tanh: return plain::gelu_tanh(v);
        case nn::Activation::silu: return plain::silu(v);
        case nn::Activation::mish: return v * std::tanh(v > 20 ? v : std::log(1 + std::exp(v)));
        case nn::Activation::identity: return v;
      }
      return v;
    };
    for (const auto& [name, act] : {std::pair{"act_relu", nn::Activation::relu}, std::pair{"act_gelu", nn::Activation::gelu},
                                    std::pair{"act_gelu_tanh", nn::Activation::gelu_tanh},
                                    std::pair{"act_silu", nn::Activation::silu}, std::pair{"act_mish", nn::Activation::mish}}) {
      const auto c = Case::open(name, false);
      auto x = c->get<double>("x");
      V want(x.size());
      for (std::size_t i = 0; i < x.size(); ++i) want[i] = formula(act, x[i]);
      nn::activate(act, vdt::Span<double>(x));
      const std::string act_name = name;  // a structured binding cannot be captured in C++17
      CAPTURE(act_name);
      CHECK(rel(x, want) <= tol);
    }
  }
  {  // the adaLN-Zero DiT block: self-attention and MLP branches
    const auto c = Case::open("dit_block", false);
    auto m = std::make_unique<nn::DiTBlock<double, D, Heads>>();
    c->load(*m);
    auto x = c->get<double>("x");
    const auto cv = c->get<double>("c");
    const auto mod = plain::modulation(cv, D, 6, m->adaLN_modulation.weight.data(), m->adaLN_modulation.bias.data());
    V want = x;
    plain::dit_branch(want, Tokens, D, mod, 0, [&](const V& h) {
      return plain::attention(h, Tokens, h, Tokens, D, Heads, m->attn.in_proj_weight.data(), m->attn.in_proj_bias.data(),
                              m->attn.out_proj.weight.data(), m->attn.out_proj.bias.data());
    });
    plain::dit_branch(want, Tokens, D, mod, 1, [&](const V& h) {
      return plain::mlp_gelu_tanh(h, Tokens, D, 4 * D, m->mlp.fc1.weight.data(), m->mlp.fc1.bias.data(),
                                  m->mlp.fc2.weight.data(), m->mlp.fc2.bias.data());
    });
    REQUIRE(m->forward(vdt::Span<double>(x), Tokens, cv, s.ws).is_ok());
    CHECK(rel(x, want) <= tol);
  }
  {  // the final layer: shift, scale, Linear
    const auto c = Case::open("final_layer", false);
    auto m = std::make_unique<nn::FinalLayer<double, D, 2>>();
    c->load(*m);
    const auto x = c->get<double>("x");
    const auto cv = c->get<double>("c");
    const auto mod = plain::modulation(cv, D, 2, m->adaLN_modulation.weight.data(), m->adaLN_modulation.bias.data());
    V h = plain::layer_norm(x, Tokens, D, 1e-6);
    for (std::size_t i = 0; i < h.size(); ++i) h[i] = h[i] * (1 + mod[du + i % du]) + mod[i % du];
    const V want = plain::linear(h, Tokens, D, 2, m->linear.weight.data(), m->linear.bias.data());
    V y(Tokens * 2);
    REQUIRE(m->forward(x, Tokens, cv, y, s.ws).is_ok());
    CHECK(rel(y, want) <= tol);
  }
  {  // the timestep embedder: DiT's [cos, sin] of t * exp(-ln(10^4) i / 128), then Linear, SiLU, Linear
    const auto c = Case::open("timestep_embedder", false);
    auto m = std::make_unique<nn::TimestepEmbedder<double, D>>();
    c->load(*m);
    const auto t = c->get<double>("t");
    V y(t.size() * du), want;
    for (std::size_t k = 0; k < t.size(); ++k) {
      REQUIRE(m->forward(t[k], vdt::Span<double>(y.data() + k * du, du), s.ws).is_ok());
      V f(256);
      for (std::size_t i = 0; i < 128; ++i) {
        const double a = t[k] * std::exp(-std::log(10000.0) * static_cast<double>(i) / 128);
        f[i] = std::cos(a);
        f[128 + i] = std::sin(a);
      }
      V h = plain::linear(f, 1, 256, D, m->fc1.weight.data(), m->fc1.bias.data());
      for (double& e : h) e = plain::silu(e);
      const V out = plain::linear(h, 1, D, D, m->fc2.weight.data(), m->fc2.bias.data());
      want.insert(want.end(), out.begin(), out.end());
    }
    CHECK(rel(y, want) <= tol);
  }
  constexpr int C = 16, H = 20, W = 24;
  const auto at = [&](const V& x, int ch, int iy, int ix) {
    return x[static_cast<std::size_t>((ch * H + iy) * W + ix)];
  };
  {  // Conv2d with BatchNorm folded in, against the convolution followed by the BatchNorm formula
    const auto c = Case::open("conv2d_bn", false);
    auto m = std::make_unique<nn::Conv2d<double, C, 32, 3>>();
    m->padding = 1;
    nn::BatchNorm2d<double, 32> bn;
    vdt::io::BindReport<> r;
    REQUIRE(vdt::io::bind(*m, c->st.archive(), "m.0.", r).is_ok());
    REQUIRE(vdt::io::bind(bn, c->st.archive(), "m.1.", r).is_ok());
    const auto w = m->weight;
    const auto b = m->bias;
    REQUIRE(nn::fold_batchnorm(*m, bn).is_ok());
    const auto x = c->get<double>("x");
    V y(static_cast<std::size_t>(32 * H * W)), want(y.size());
    REQUIRE(m->forward(x, H, W, y, s.ws).is_ok());
    for (int o = 0; o < 32; ++o) {
      const auto ou = static_cast<std::size_t>(o);
      for (int oy = 0; oy < H; ++oy) {
        for (int ox = 0; ox < W; ++ox) {
          double sum = b[ou];
          for (int ci = 0; ci < C; ++ci) {
            for (int ky = 0; ky < 3; ++ky) {
              for (int kx = 0; kx < 3; ++kx) {
                const int iy = oy - 1 + ky, ix = ox - 1 + kx;
                if (iy < 0 || iy >= H || ix < 0 || ix >= W) continue;
                sum += w[static_cast<std::size_t>(((o * C + ci) * 3 + ky) * 3 + kx)] * at(x, ci, iy, ix);
              }
            }
          }
          want[static_cast<std::size_t>((o * H + oy) * W + ox)] =
              (sum - bn.running_mean[ou]) / std::sqrt(bn.running_var[ou] + 1e-5) * bn.weight[ou] + bn.bias[ou];
        }
      }
    }
    CHECK(rel(y, want) <= tol);
  }
  {  // average (padding counted) and max pooling, kernel 3, stride 2, padding 1; adaptive average to 5 x 7
    nn::Pool2dOptions pool;
    pool.kernel = 3;
    pool.stride = 2;
    pool.padding = 1;
    const int ho = nn::conv_out_size(H, 3, 2, 1), wo = nn::conv_out_size(W, 3, 2, 1);
    const auto x = Case::open("avg_pool", false)->get<double>("x");
    V avg(static_cast<std::size_t>(C * ho * wo)), mx(avg.size()), want_avg(avg.size()), want_max(avg.size());
    for (int ch = 0; ch < C; ++ch) {
      for (int oy = 0; oy < ho; ++oy) {
        for (int ox = 0; ox < wo; ++ox) {
          double sum = 0, best = -INFINITY;
          for (int ky = 0; ky < 3; ++ky) {
            for (int kx = 0; kx < 3; ++kx) {
              const int iy = oy * 2 - 1 + ky, ix = ox * 2 - 1 + kx;
              if (iy < 0 || iy >= H || ix < 0 || ix >= W) continue;
              sum += at(x, ch, iy, ix);
              best = std::max(best, at(x, ch, iy, ix));
            }
          }
          // count_include_pad: the window's size clipped to the padded input
          const int y0 = oy * 2 - 1, x0 = ox * 2 - 1;
          const int n = (std::min(y0 + 3, H + 1) - y0) * (std::min(x0 + 3, W + 1) - x0);
          want_avg[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] = sum / n;
          want_max[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] = best;
        }
      }
    }
    REQUIRE(nn::avg_pool2d<double>(x, C, H, W, avg, pool).is_ok());
    REQUIRE(nn::max_pool2d<double>(x, C, H, W, mx, pool).is_ok());
    CHECK(rel(avg, want_avg) <= tol);
    CHECK(rel(mx, want_max) == 0.0);  // a maximum is one of the inputs
    V ad(static_cast<std::size_t>(C * 5 * 7)), want_ad(ad.size());
    for (int ch = 0; ch < C; ++ch) {
      for (int oy = 0; oy < 5; ++oy) {
        for (int ox = 0; ox < 7; ++ox) {
          const int y0 = oy * H / 5, y1 = ((oy + 1) * H + 4) / 5, x0 = ox * W / 7, x1 = ((ox + 1) * W + 6) / 7;
          double sum = 0;
          for (int iy = y0; iy < y1; ++iy) {
            for (int ix = x0; ix < x1; ++ix) sum += at(x, ch, iy, ix);
          }
          want_ad[static_cast<std::size_t>((ch * 5 + oy) * 7 + ox)] = sum / ((y1 - y0) * (x1 - x0));
        }
      }
    }
    REQUIRE(nn::adaptive_avg_pool2d<double>(x, C, H, W, ad, 5, 7).is_ok());
    CHECK(rel(ad, want_ad) <= tol);
  }
  for (const bool ac : {true, false}) {  // bilinear resizing to 31 x 45, both align_corners modes
    const auto x = Case::open(ac ? "upsample_ac" : "upsample_hp", false)->get<double>("x");
    V y(static_cast<std::size_t>(C * 31 * 45)), want(y.size());
    for (int ch = 0; ch < C; ++ch) {
      for (int oy = 0; oy < 31; ++oy) {
        const auto ty = plain::bilinear_tap(oy, H, 31, ac);
        for (int ox = 0; ox < 45; ++ox) {
          const auto tx = plain::bilinear_tap(ox, W, 45, ac);
          want[static_cast<std::size_t>((ch * 31 + oy) * 45 + ox)] =
              (1 - ty.frac) * ((1 - tx.frac) * at(x, ch, ty.i0, tx.i0) + tx.frac * at(x, ch, ty.i0, tx.i1)) +
              ty.frac * ((1 - tx.frac) * at(x, ch, ty.i1, tx.i0) + tx.frac * at(x, ch, ty.i1, tx.i1));
        }
      }
    }
    REQUIRE(nn::upsample_bilinear<double>(x, C, H, W, y, 31, 45, ac).is_ok());
    CAPTURE(ac);
    CHECK(rel(y, want) <= tol);
  }
}

// ---- the few-row kernels at every shape ------------------------------------------------------------
// The packed panels, the unpacked register tiles and Eigen's GEMM, at row counts that leave every
// tail of the register tiles (1-20, 33, 70) and widths that leave a column remainder past the last
// panel and packet (Out = 50, In = 37), against the plain loop. Tolerance as above: 1e-12 in double
// and 1e-5 in float of the output's scale (sums of 37 products in different orders).
namespace {

template <class S>
void random_fill(S* p, std::size_t n, std::uint64_t seed) {
  vdt::PhiloxStream rng(seed);
  for (std::size_t i = 0; i < n; ++i) p[i] = static_cast<S>(rng.normal<double>());
}

template <class S, int In, int Out>
void check_linear_shapes() {
  auto packed = std::make_unique<nn::Linear<S, In, Out>>();
  const auto fill = [](std::string_view, S* data, nn::WeightShape shape) {
    random_fill(data, static_cast<std::size_t>(shape.numel()), shape.numel());
    return vdt::Status{};
  };
  REQUIRE(packed->visit_weights(fill).is_ok());
  CHECK(packed->packed.ready());  // visiting the weights packs them
  auto unpacked = std::make_unique<nn::Linear<S, In, Out>>();
  unpacked->weight = packed->weight;  // written directly, not packed
  unpacked->bias = packed->bias;
  CHECK(!unpacked->packed.ready());
  Scratch<S> s;
  std::vector<double> wd(packed->weight.v.begin(), packed->weight.v.end()), bd(packed->bias.v.begin(), packed->bias.v.end());
  for (const std::size_t rows : std::initializer_list<std::size_t>{1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 33, 70}) {
    std::vector<S> x(rows * In), y1(rows * Out), y2(rows * Out);
    random_fill(x.data(), x.size(), 1000 + rows);
    REQUIRE(packed->forward(x, rows, y1, s.ws).is_ok());
    REQUIRE(unpacked->forward(x, rows, y2, s.ws).is_ok());
    const std::vector<double> xd(x.begin(), x.end());
    const auto want = plain::linear(xd, rows, In, Out, wd.data(), bd.data());
    const std::vector<double> g1(y1.begin(), y1.end()), g2(y2.begin(), y2.end());
    CAPTURE(rows);
    CHECK(scaled_err(g1, want) <= tolerance<S>());
    CHECK(scaled_err(g2, want) <= tolerance<S>());
    // accumulate adds the product to what y holds
    std::vector<S> acc(rows * Out, S(1));
    REQUIRE(packed->forward(x, rows, acc, s.ws, true).is_ok());
    std::vector<double> want_acc = want;
    for (double& v : want_acc) v += 1;
    CHECK(scaled_err(std::vector<double>(acc.begin(), acc.end()), want_acc) <= tolerance<S>());
  }
}

template <class S>
void check_attention_shapes() {
  constexpr int d = 32, heads = 2;
  auto att = std::make_unique<nn::MultiheadAttention<S, d, heads>>();
  const auto fill = [](std::string_view, S* data, nn::WeightShape shape) {
    random_fill(data, static_cast<std::size_t>(shape.numel()), 7 + shape.numel());
    for (std::size_t i = 0; i < shape.numel(); ++i) data[i] *= S(0.2);
    return vdt::Status{};
  };
  REQUIRE(att->visit_weights(fill).is_ok());
  std::vector<double> win(att->in_proj_weight.v.begin(), att->in_proj_weight.v.end());
  std::vector<double> bin(att->in_proj_bias.v.begin(), att->in_proj_bias.v.end());
  std::vector<double> wout(att->out_proj.weight.v.begin(), att->out_proj.weight.v.end());
  std::vector<double> bout(att->out_proj.bias.v.begin(), att->out_proj.bias.v.end());
  Scratch<S> s;
  for (const std::size_t keys : std::initializer_list<std::size_t>{1, 7, 8, 17, 33, 130}) {
    for (const std::size_t rows : std::initializer_list<std::size_t>{1, 5, 9}) {
      std::vector<S> x(rows * d), ctx(keys * d), y(rows * d);
      random_fill(x.data(), x.size(), 50 + rows);
      random_fill(ctx.data(), ctx.size(), 60 + keys);
      REQUIRE(att->forward(x, rows, ctx, keys, y, s.ws).is_ok());
      const auto want = plain::attention(std::vector<double>(x.begin(), x.end()), rows,
                                         std::vector<double>(ctx.begin(), ctx.end()), keys, d, heads, win.data(),
                                         bin.data(), wout.data(), bout.data());
      CAPTURE(keys);
      CAPTURE(rows);
      CHECK(scaled_err(std::vector<double>(y.begin(), y.end()), want) <= tolerance<S>());
    }
  }
  // A hidden key gets a weight of exactly 0: changing its token changes no bit of the output.
  constexpr std::size_t keys = 17, rows = 3;
  std::vector<S> x(rows * d), ctx(keys * d), y1(rows * d), y2(rows * d);
  random_fill(x.data(), x.size(), 70);
  random_fill(ctx.data(), ctx.size(), 71);
  bool pad[keys] = {};
  pad[4] = pad[16] = true;
  nn::AttentionMasks<S> masks;
  masks.key_padding_mask = vdt::Span<const bool>(pad, keys);
  REQUIRE(att->forward(x, rows, ctx, keys, y1, s.ws, masks).is_ok());
  for (int e = 0; e < d; ++e) ctx[4 * d + static_cast<std::size_t>(e)] = ctx[16 * d + static_cast<std::size_t>(e)] = S(1e4);
  REQUIRE(att->forward(x, rows, ctx, keys, y2, s.ws, masks).is_ok());
  CHECK(y1 == y2);
}

}  // namespace

TEST_CASE_TEMPLATE("Linear and attention at every row count and width agree with the plain loop", S, float, double) {
  check_linear_shapes<S, 37, 50>();
  check_linear_shapes<S, 64, 96>();
  check_attention_shapes<S>();
}

}  // namespace nn_blocks_test
