// The nn blocks against LibTorch 1.13 on the same weights and inputs, one thread, in one run:
// Linear at d = 256, multi-head cross-attention, and the DiT blocks at the planner's shapes
// (8 query tokens, 64-256 condition tokens). The peers use InferenceMode, at::set_num_threads(1)
// and OpenBLAS on one thread (checked at run time), and each result is checked against ours.
// "eigen gemm 256" in the same run is the machine's GEMM peak that BENCHMARKS.md divides by.
#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <catch2/catch.hpp>
#include <torch/torch.h>
#include <vdt/nn.hpp>

#include "gemm_inputs.hpp"
#include "interleaved.hpp"
#include "torch_support.hpp"

namespace nn = vdt::nn;

namespace {

using vdt_bench::fill;
using vdt_bench::max_rel;
using vdt_bench::openblas_threads;
using vdt_bench::view;

template <class M>
void randomise(M& m, std::uint64_t seed) {
  std::uint64_t k = seed;
  const auto f = [&](std::string_view, float* data, nn::WeightShape shape) {
    fill(data, static_cast<std::size_t>(shape.numel()), k++, 0.05f);
    return vdt::Status{};
  };
  REQUIRE(m.visit_weights(f).is_ok());
}

torch::Tensor modulate(const torch::Tensor& x, const torch::Tensor& shift, const torch::Tensor& scale) {
  return x * (1 + scale) + shift;
}

// Attention as torch 1.13's F.multi_head_attention_forward computes it, with packed [q; k; v]
// weights on [T x D] tokens: one projection for self-attention's q, k and v, one for the
// context's k and v; q scaled, softmax(q k^T) v per head, then the output projection.
torch::Tensor split_heads(const torch::Tensor& t, int64_t heads) {
  return t.view({-1, heads, t.size(1) / heads}).transpose(0, 1);
}
using KeysValues = std::pair<torch::Tensor, torch::Tensor>;
KeysValues keys_values(const torch::Tensor& xkv, const torch::Tensor& w, const torch::Tensor& b, int64_t heads) {
  const int64_t d = xkv.size(1);
  const auto kv = at::linear(xkv, w.narrow(0, d, 2 * d), b.narrow(0, d, 2 * d)).chunk(2, -1);
  return {split_heads(kv[0], heads), split_heads(kv[1], heads)};
}
torch::Tensor attend(const torch::Tensor& q, const KeysValues& kv, const torch::Tensor& pw, const torch::Tensor& pb) {
  const int64_t hd = q.size(2);
  const auto p = at::softmax(at::matmul(q / std::sqrt(static_cast<double>(hd)), kv.first.transpose(1, 2)), -1);
  return at::linear(at::matmul(p, kv.second).transpose(0, 1).reshape({-1, q.size(0) * hd}), pw, pb);
}
torch::Tensor attention_to(const torch::Tensor& xq, const KeysValues& kv, const torch::Tensor& w, const torch::Tensor& b,
                           const torch::Tensor& pw, const torch::Tensor& pb, int64_t heads) {
  const int64_t d = xq.size(1);
  return attend(split_heads(at::linear(xq, w.narrow(0, 0, d), b.narrow(0, 0, d)), heads), kv, pw, pb);
}
torch::Tensor self_attention(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b,
                             const torch::Tensor& pw, const torch::Tensor& pb, int64_t heads) {
  const auto qkv = at::linear(x, w, b).chunk(3, -1);
  return attend(split_heads(qkv[0], heads), {split_heads(qkv[1], heads), split_heads(qkv[2], heads)}, pw, pb);
}

template <int D, int Heads>
void cross_dit(int cond_tokens) {
  constexpr int T = 8;
  auto block = std::make_unique<nn::CrossDiTBlock<float, D, Heads>>();
  randomise(*block, 100);
  std::vector<float> x(T * D), c(D), ctx(static_cast<std::size_t>(cond_tokens) * D);
  fill(x.data(), x.size(), 1, 1.0f);
  fill(c.data(), c.size(), 2, 1.0f);
  fill(ctx.data(), ctx.size(), 3, 1.0f);
  const auto n = static_cast<std::size_t>(cond_tokens);
  std::vector<float> memory(block->workspace_size(T, n)), kv(block->kv_cache_size(n)), state(x.size());
  nn::Workspace<float> ws(memory);
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  const std::string shape = "d=" + std::to_string(D) + " h=" + std::to_string(Heads) + ", 8 tokens, " +
                            std::to_string(cond_tokens) + " cond";

  // The torch block from the same weights.
  const auto& b = *block;
  const auto ada_w = view(b.adaLN_modulation.weight.data(), {9 * D, D});
  const auto ada_b = view(b.adaLN_modulation.bias.data(), {9 * D});
  const auto qkv_w = view(b.attn.in_proj_weight.data(), {3 * D, D});
  const auto qkv_b = view(b.attn.in_proj_bias.data(), {3 * D});
  const auto proj_w = view(b.attn.out_proj.weight.data(), {D, D});
  const auto proj_b = view(b.attn.out_proj.bias.data(), {D});
  const auto cw = view(b.cross_attn.in_proj_weight.data(), {3 * D, D});
  const auto cb = view(b.cross_attn.in_proj_bias.data(), {3 * D});
  const auto cpw = view(b.cross_attn.out_proj.weight.data(), {D, D});
  const auto cpb = view(b.cross_attn.out_proj.bias.data(), {D});
  const auto fc1_w = view(b.mlp.fc1.weight.data(), {4 * D, D});
  const auto fc1_b = view(b.mlp.fc1.bias.data(), {4 * D});
  const auto fc2_w = view(b.mlp.fc2.weight.data(), {D, 4 * D});
  const auto fc2_b = view(b.mlp.fc2.bias.data(), {D});
  const auto tx = view(x.data(), {T, D});
  const auto tc = view(c.data(), {D});
  const auto tctx = view(ctx.data(), {cond_tokens, D});
  // The block given the condition tokens' keys and values; torch_block computes them first.
  const auto torch_step = [&](const KeysValues& cond_kv) {
    const auto m = at::linear(at::silu(tc), ada_w, ada_b).chunk(9);
    const auto h1 = modulate(at::layer_norm(tx, {D}, {}, {}, 1e-6), m[0], m[1]);
    auto h = tx + m[2] * self_attention(h1, qkv_w, qkv_b, proj_w, proj_b, Heads);
    h = h + m[5] * attention_to(modulate(at::layer_norm(h, {D}, {}, {}, 1e-6), m[3], m[4]), cond_kv, cw, cb, cpw, cpb,
                                Heads);
    const auto h3 = modulate(at::layer_norm(h, {D}, {}, {}, 1e-6), m[6], m[7]);
    return h + m[8] * at::linear(at::gelu(at::linear(h3, fc1_w, fc1_b), "tanh"), fc2_w, fc2_b);
  };
  const auto torch_block = [&] { return torch_step(keys_values(tctx, cw, cb, Heads)); };
  const auto torch_kv = keys_values(tctx, cw, cb, Heads);

  // Same block, same inputs: the results agree.
  REQUIRE(block->precompute(ctx, n, cache, ws).is_ok());
  state = x;
  REQUIRE(block->forward(vdt::Span<float>(state), T, c, cache, ws).is_ok());
  CHECK(max_rel(torch_block(), state) <= 1e-4);
  CHECK(max_rel(torch_step(torch_kv), state) <= 1e-4);

  BENCHMARK("vdt cross DiT block (step, cached K/V), " + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    return block->forward(vdt::Span<float>(state), T, c, cache, ws).is_ok();
  };
  BENCHMARK("vdt cross DiT block (with K/V), " + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    const bool a = block->precompute(ctx, n, cache, ws).is_ok();
    return a && block->forward(vdt::Span<float>(state), T, c, cache, ws).is_ok();
  };
  BENCHMARK("torch cross DiT block (step, cached K/V), " + shape) { return torch_step(torch_kv); };
  BENCHMARK("torch cross DiT block (with K/V), " + shape) { return torch_block(); };
}

// The remaining blocks at d = 128, 8 tokens: each against its LibTorch equivalent.
void other_blocks() {
  constexpr int D = 128, T = 8;
  std::vector<float> x(T * D), c(D), y(T * D), state(T * D);
  fill(x.data(), x.size(), 21, 1.0f);
  fill(c.data(), c.size(), 22, 1.0f);
  const auto tx = view(x.data(), {T, D});
  const auto tc = view(c.data(), {D});
  const std::string shape = "d=128, 8 tokens";
  {
    nn::LayerNorm<float, D> ln;
    fill(ln.weight.data(), D, 23, 1.0f);
    fill(ln.bias.data(), D, 24, 1.0f);
    const auto w = view(ln.weight.data(), {D}), b = view(ln.bias.data(), {D});
    REQUIRE(ln.forward(x, T, y).is_ok());
    CHECK(max_rel(at::layer_norm(tx, {D}, w, b, 1e-5), y) <= 1e-5);
    BENCHMARK("vdt layer_norm, " + shape) { return ln.forward(x, T, y).is_ok(); };
    BENCHMARK("torch layer_norm, " + shape) { return at::layer_norm(tx, {D}, w, b, 1e-5); };
  }
  {
    auto mlp = std::make_unique<nn::Mlp<float, D, 4 * D>>();
    mlp->act = nn::Activation::gelu_tanh;
    randomise(*mlp, 25);
    std::vector<float> memory(mlp->workspace_size(T));
    nn::Workspace<float> ws(memory);
    const auto w1 = view(mlp->fc1.weight.data(), {4 * D, D}), b1 = view(mlp->fc1.bias.data(), {4 * D});
    const auto w2 = view(mlp->fc2.weight.data(), {D, 4 * D}), b2 = view(mlp->fc2.bias.data(), {D});
    const auto peer = [&] { return at::linear(at::gelu(at::linear(tx, w1, b1), "tanh"), w2, b2); };
    REQUIRE(mlp->forward(x, T, y, ws).is_ok());
    CHECK(max_rel(peer(), y) <= 1e-5);
    BENCHMARK("vdt mlp 128-512-128, " + shape) { return mlp->forward(x, T, y, ws).is_ok(); };
    BENCHMARK("torch mlp 128-512-128, " + shape) { return peer(); };
  }
  {
    auto att = std::make_unique<nn::MultiheadAttention<float, D, 8, nn::AttentionNames::timm>>();
    randomise(*att, 26);
    std::vector<float> memory(att->workspace_size(T, T));
    nn::Workspace<float> ws(memory);
    const auto w = view(att->in_proj_weight.data(), {3 * D, D}), b = view(att->in_proj_bias.data(), {3 * D});
    const auto pw = view(att->out_proj.weight.data(), {D, D}), pb = view(att->out_proj.bias.data(), {D});
    REQUIRE(att->forward(x, T, y, ws).is_ok());
    CHECK(max_rel(self_attention(tx, w, b, pw, pb, 8), y) <= 1e-5);
    BENCHMARK("vdt self-attention h=8, " + shape) { return att->forward(x, T, y, ws).is_ok(); };
    BENCHMARK("torch self-attention h=8, " + shape) { return self_attention(tx, w, b, pw, pb, 8); };
  }
  {
    auto dit = std::make_unique<nn::DiTBlock<float, D, 8>>();
    randomise(*dit, 27);
    std::vector<float> memory(dit->workspace_size(T));
    nn::Workspace<float> ws(memory);
    const auto& b = *dit;
    const auto ada_w = view(b.adaLN_modulation.weight.data(), {6 * D, D});
    const auto ada_b = view(b.adaLN_modulation.bias.data(), {6 * D});
    const auto qkv_w = view(b.attn.in_proj_weight.data(), {3 * D, D}), qkv_b = view(b.attn.in_proj_bias.data(), {3 * D});
    const auto pw = view(b.attn.out_proj.weight.data(), {D, D}), pb = view(b.attn.out_proj.bias.data(), {D});
    const auto w1 = view(b.mlp.fc1.weight.data(), {4 * D, D}), b1 = view(b.mlp.fc1.bias.data(), {4 * D});
    const auto w2 = view(b.mlp.fc2.weight.data(), {D, 4 * D}), b2 = view(b.mlp.fc2.bias.data(), {D});
    const auto peer = [&] {
      const auto m = at::linear(at::silu(tc), ada_w, ada_b).chunk(6);
      const auto h1 = modulate(at::layer_norm(tx, {D}, {}, {}, 1e-6), m[0], m[1]);
      const auto h = tx + m[2] * self_attention(h1, qkv_w, qkv_b, pw, pb, 8);
      const auto h2 = modulate(at::layer_norm(h, {D}, {}, {}, 1e-6), m[3], m[4]);
      return h + m[5] * at::linear(at::gelu(at::linear(h2, w1, b1), "tanh"), w2, b2);
    };
    state = x;
    REQUIRE(dit->forward(vdt::Span<float>(state), T, c, ws).is_ok());
    CHECK(max_rel(peer(), state) <= 1e-4);
    BENCHMARK("vdt DiT block h=8, " + shape) {
      std::copy(x.begin(), x.end(), state.begin());
      return dit->forward(vdt::Span<float>(state), T, c, ws).is_ok();
    };
    BENCHMARK("torch DiT block h=8, " + shape) { return peer(); };
  }
  {
    auto fl = std::make_unique<nn::FinalLayer<float, D, 2>>();
    randomise(*fl, 28);
    std::vector<float> memory(fl->workspace_size(T)), out(T * 2);
    nn::Workspace<float> ws(memory);
    const auto ada_w = view(fl->adaLN_modulation.weight.data(), {2 * D, D});
    const auto ada_b = view(fl->adaLN_modulation.bias.data(), {2 * D});
    const auto lw = view(fl->linear.weight.data(), {2, D}), lb = view(fl->linear.bias.data(), {2});
    const auto peer = [&] {
      const auto m = at::linear(at::silu(tc), ada_w, ada_b).chunk(2);
      return at::linear(modulate(at::layer_norm(tx, {D}, {}, {}, 1e-6), m[0], m[1]), lw, lb);
    };
    REQUIRE(fl->forward(x, T, c, out, ws).is_ok());
    CHECK(max_rel(peer(), out) <= 1e-5);
    BENCHMARK("vdt final layer 128->2, " + shape) { return fl->forward(x, T, c, out, ws).is_ok(); };
    BENCHMARK("torch final layer 128->2, " + shape) { return peer(); };
  }
  {
    auto te = std::make_unique<nn::TimestepEmbedder<float, D>>();
    randomise(*te, 29);
    std::vector<float> memory(te->workspace_size()), out(D);
    nn::Workspace<float> ws(memory);
    const auto w1 = view(te->fc1.weight.data(), {D, 256}), b1 = view(te->fc1.bias.data(), {D});
    const auto w2 = view(te->fc2.weight.data(), {D, D}), b2 = view(te->fc2.bias.data(), {D});
    const auto t = torch::full({1}, 500.0f);
    const auto peer = [&] {
      const auto freqs = at::exp(-std::log(10000.0) * torch::arange(0, 128, torch::kFloat32) / 128);
      const auto args = t.unsqueeze(1) * freqs.unsqueeze(0);
      const auto emb = at::cat({at::cos(args), at::sin(args)}, -1);
      return at::linear(at::silu(at::linear(emb, w1, b1)), w2, b2);
    };
    REQUIRE(te->forward(500.0f, out, ws).is_ok());
    CHECK(max_rel(peer(), out) <= 1e-4);
    BENCHMARK("vdt timestep embedder 256->128") { return te->forward(500.0f, out, ws).is_ok(); };
    BENCHMARK("torch timestep embedder 256->128") { return peer(); };
  }
}

// One convolution against at::conv2d (oneDNN in LibTorch 1.13) on the same weights and input,
// checked first: the BEV compression stages (bev/compress.hpp) and LSS's DepthNet head.
template <int Cin, int Cout, int K>
void conv_vs_torch(int h, int w, int stride, int padding, const std::string& what) {
  auto conv = std::make_unique<nn::Conv2d<float, Cin, Cout, K>>();
  conv->stride = stride;
  conv->padding = padding;
  randomise(*conv, 30);
  const int ho = conv->out_h(h), wo = conv->out_w(w);
  std::vector<float> fmap(static_cast<std::size_t>(Cin) * h * w), out(static_cast<std::size_t>(Cout) * ho * wo);
  std::vector<float> memory(conv->workspace_size(h, w));
  fill(fmap.data(), fmap.size(), 31, 1.0f);
  nn::Workspace<float> ws(memory);
  const auto tf = view(fmap.data(), {1, Cin, h, w});
  const auto cw = view(conv->weight.data(), {Cout, Cin, K, K}), cb = view(conv->bias.data(), {Cout});
  const auto peer = [&] { return at::conv2d(tf, cw, cb, {stride, stride}, {padding, padding}); };
  REQUIRE(conv->forward(fmap, h, w, out, ws).is_ok());
  CHECK(max_rel(peer(), out) <= 1e-5);
  const std::string name = "conv2d " + std::to_string(K) + "x" + std::to_string(K) + " " + std::to_string(Cin) + "->" +
                           std::to_string(Cout) + (stride > 1 ? " stride " + std::to_string(stride) : std::string()) +
                           ", " + std::to_string(h) + "x" + std::to_string(w) + what;
  BENCHMARK("vdt " + name) { return conv->forward(fmap, h, w, out, ws).is_ok(); };
  BENCHMARK("torch " + name) { return peer(); };
}

void bev_convs() {
  conv_vs_torch<64, 64, 3>(64, 64, 2, 1, "");
  // BfcConvConfig's three default stages (64 -> 64 at 200^2, 64 -> 128 at 100^2, 128 -> 256 at
  // 50^2), then wider variants of the same stages.
  conv_vs_torch<64, 64, 3>(200, 200, 2, 1, " (BFC default stage 1)");
  conv_vs_torch<64, 128, 3>(100, 100, 2, 1, " (BFC default stage 2)");
  conv_vs_torch<128, 256, 3>(50, 50, 2, 1, " (BFC default stage 3)");
  conv_vs_torch<64, 128, 3>(200, 200, 2, 1, " (BFC)");
  conv_vs_torch<64, 128, 4>(200, 200, 2, 1, " (BFC)");
  conv_vs_torch<128, 256, 3>(100, 100, 2, 1, " (BFC)");
  conv_vs_torch<256, 256, 3>(50, 50, 2, 1, " (BFC)");
  conv_vs_torch<512, 105, 1>(8, 22, 1, 0, " (DepthNet)");
}

// BFC's stages three ways in each round (interleaved.hpp): at::conv2d, vdt's direct path (packed
// weights, as io::bind and fold_batchnorm leave a module) and vdt's im2col product (the same
// weights written directly, not packed), each checked against LibTorch first.
template <int Cin, int Cout, int K>
void conv_interleaved(int h, int w, const std::string& what) {
  auto direct = std::make_unique<nn::Conv2d<float, Cin, Cout, K>>();
  auto im2col = std::make_unique<nn::Conv2d<float, Cin, Cout, K>>();
  randomise(*direct, 30);
  std::copy_n(direct->weight.data(), direct->weight.size(), im2col->weight.data());
  std::copy_n(direct->bias.data(), direct->bias.size(), im2col->bias.data());
  for (auto* m : {direct.get(), im2col.get()}) {
    m->stride = 2;
    m->padding = 1;
  }
  const int ho = direct->out_h(h), wo = direct->out_w(w);
  std::vector<float> fmap(static_cast<std::size_t>(Cin) * h * w), out(static_cast<std::size_t>(Cout) * ho * wo);
  std::vector<float> memory(direct->workspace_size(h, w));
  fill(fmap.data(), fmap.size(), 31, 1.0f);
  nn::Workspace<float> ws(memory);
  const auto tf = view(fmap.data(), {1, Cin, h, w});
  const auto cw = view(direct->weight.data(), {Cout, Cin, K, K}), cb = view(direct->bias.data(), {Cout});
  torch::Tensor peer;
  const auto torch_conv = [&] { peer = at::conv2d(tf, cw, cb, {2, 2}, {1, 1}); };
  torch_conv();
  for (auto* m : {direct.get(), im2col.get()}) {
    REQUIRE(m->forward(fmap, h, w, out, ws).is_ok());
    CHECK(max_rel(peer, out) <= 1e-5);
  }
  const auto run = [&](const nn::Conv2d<float, Cin, Cout, K>& m) {
    return [&] { REQUIRE(m.forward(fmap, h, w, out, ws).is_ok()); };
  };
  vdt_bench::interleave("conv2d " + std::to_string(K) + "x" + std::to_string(K) + " " + std::to_string(Cin) + "->" +
                            std::to_string(Cout) + " stride 2, " + std::to_string(h) + "x" + std::to_string(w) + what,
                        {{"LibTorch at::conv2d", torch_conv}, {"vdt direct", run(*direct)}, {"vdt im2col", run(*im2col)}});
}

}  // namespace

TEST_CASE("BFC convolutions vs LibTorch, interleaved rounds", "[peer][conv][interleaved]") {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  REQUIRE(at::get_num_threads() == 1);
  conv_interleaved<64, 64, 3>(200, 200, " (BFC default stage 1)");
  conv_interleaved<64, 128, 3>(100, 100, " (BFC default stage 2)");
  conv_interleaved<128, 256, 3>(50, 50, " (BFC default stage 3)");
}

TEST_CASE("nn blocks vs LibTorch, one thread", "[peer][nn]") {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  REQUIRE(at::get_num_threads() == 1);
  REQUIRE(openblas_threads() <= 1);

  {  // the machine's GEMM peak, in this run
    vdt_bench::GemmInputs in(256);
    BENCHMARK("eigen gemm 256") {
      in.c.noalias() = in.a * in.b;
      return in.c(0, 0);
    };
  }
  for (const int tokens : {8, 64, 128, 256}) {
    auto lin = std::make_unique<nn::Linear<float, 256, 256>>();
    randomise(*lin, 7);
    const auto t = static_cast<std::size_t>(tokens);
    std::vector<float> x(t * 256), y(t * 256), memory(lin->workspace_size(t));
    fill(x.data(), x.size(), 8, 1.0f);
    nn::Workspace<float> ws(memory);
    const auto tx = view(x.data(), {tokens, 256});
    const auto tw = view(lin->weight.data(), {256, 256});
    const auto tb = view(lin->bias.data(), {256});
    REQUIRE(lin->forward(x, t, y, ws).is_ok());
    CHECK(max_rel(at::linear(tx, tw, tb), y) <= 1e-5);
    const std::string name = "linear 256x256, " + std::to_string(tokens) + " tokens";
    BENCHMARK("vdt " + name) { return lin->forward(x, t, y, ws).is_ok(); };
    BENCHMARK("torch " + name) { return at::linear(tx, tw, tb); };
  }
  for (const int cond : {64, 128, 256}) {
    auto att = std::make_unique<nn::MultiheadAttention<float, 128, 8>>();
    randomise(*att, 11);
    const auto n = static_cast<std::size_t>(cond);
    std::vector<float> x(8 * 128), ctx(n * 128), y(8 * 128), memory(att->workspace_size(8, n)), kv(att->kv_cache_size(n));
    fill(x.data(), x.size(), 12, 1.0f);
    fill(ctx.data(), ctx.size(), 13, 1.0f);
    nn::Workspace<float> ws(memory);
    nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
    REQUIRE(att->precompute_kv(ctx, n, cache, ws).is_ok());
    auto mha = torch::nn::MultiheadAttention(torch::nn::MultiheadAttentionOptions(128, 8));
    mha->eval();
    mha->in_proj_weight.copy_(view(att->in_proj_weight.data(), {384, 128}));
    mha->in_proj_bias.copy_(view(att->in_proj_bias.data(), {384}));
    mha->out_proj->weight.copy_(view(att->out_proj.weight.data(), {128, 128}));
    mha->out_proj->bias.copy_(view(att->out_proj.bias.data(), {128}));
    const auto q = view(x.data(), {8, 1, 128});
    const auto kvt = view(ctx.data(), {cond, 1, 128});
    REQUIRE(att->forward_cached(x, 8, cache, y, ws).is_ok());
    CHECK(max_rel(std::get<0>(mha->forward(q, kvt, kvt, {}, false)), y) <= 1e-5);
    const std::string name = "cross-attention d=128 h=8, 8 tokens, " + std::to_string(cond) + " cond";
    BENCHMARK("vdt " + name + " (cached K/V)") { return att->forward_cached(x, 8, cache, y, ws).is_ok(); };
    BENCHMARK("vdt " + name) { return att->forward(x, 8, ctx, n, y, ws).is_ok(); };
    BENCHMARK("torch " + name) { return mha->forward(q, kvt, kvt, {}, false); };
  }
  cross_dit<128, 8>(128);
  cross_dit<128, 8>(64);
  cross_dit<256, 8>(256);
  other_blocks();
  bev_convs();
}
