// Batching: K = 16 noise samples of one scene through the planner's d = 128 cross-attention DiT
// block (8 query tokens, 64 condition tokens whose keys and values are cached once and shared by
// every sample), as one batched call and as 16 single calls, against LibTorch 1.13 doing the same
// batch on one thread (InferenceMode, at::set_num_threads(1), OpenBLAS on one thread). Every
// result is checked against the others first. "vdt ... B=1" is the single call that
// BENCHMARKS.md compares with earlier versions (this file also builds against a vdt without the
// batch API, which then runs only the single-call benchmarks).
#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include <catch2/catch.hpp>
#include <torch/torch.h>
#include <vdt/core/random.hpp>
#include <vdt/nn.hpp>

#include "torch_support.hpp"

#if __has_include(<vdt/nn/batch.hpp>)
#define VDT_BENCH_HAS_BATCH 1
#else
#define VDT_BENCH_HAS_BATCH 0
#endif

namespace nn = vdt::nn;

namespace {

constexpr int D = 128, Heads = 8, T = 8, Nc = 64, K = 16;

using vdt_bench::fill;
using vdt_bench::max_rel;
using vdt_bench::openblas_threads;
using vdt_bench::view;

// The block's weights as torch tensors (views of ours), and the batched forward of
// facebookresearch/DiT's block with a cross-attention branch, as torch 1.13's
// F.multi_head_attention_forward computes attention: x [B, T, D], c [B, D], the condition's keys
// and values [H, Nc, hd] shared by the batch (broadcast by matmul).
struct TorchBlock {
  torch::Tensor ada_w, ada_b, qkv_w, qkv_b, proj_w, proj_b, cw, cb, cpw, cpb, fc1_w, fc1_b, fc2_w, fc2_b;
  torch::Tensor k, v;

  template <class Block>
  explicit TorchBlock(const Block& b) {
    ada_w = view(b.adaLN_modulation.weight.data(), {9 * D, D});
    ada_b = view(b.adaLN_modulation.bias.data(), {9 * D});
    qkv_w = view(b.attn.in_proj_weight.data(), {3 * D, D});
    qkv_b = view(b.attn.in_proj_bias.data(), {3 * D});
    proj_w = view(b.attn.out_proj.weight.data(), {D, D});
    proj_b = view(b.attn.out_proj.bias.data(), {D});
    cw = view(b.cross_attn.in_proj_weight.data(), {3 * D, D});
    cb = view(b.cross_attn.in_proj_bias.data(), {3 * D});
    cpw = view(b.cross_attn.out_proj.weight.data(), {D, D});
    cpb = view(b.cross_attn.out_proj.bias.data(), {D});
    fc1_w = view(b.mlp.fc1.weight.data(), {4 * D, D});
    fc1_b = view(b.mlp.fc1.bias.data(), {4 * D});
    fc2_w = view(b.mlp.fc2.weight.data(), {D, 4 * D});
    fc2_b = view(b.mlp.fc2.bias.data(), {D});
  }
  static torch::Tensor heads(const torch::Tensor& t) {  // [..., n, D] -> [..., H, n, hd]
    auto s = t.sizes().vec();
    s.back() = Heads;
    s.push_back(D / Heads);
    return t.view(s).transpose(-3, -2);
  }
  static torch::Tensor merge(const torch::Tensor& t) {  // [..., H, n, hd] -> [..., n, D]
    auto o = t.transpose(-3, -2).contiguous();
    auto s = o.sizes().vec();
    s.pop_back();
    s.back() = D;
    return o.view(s);
  }
  static torch::Tensor attend(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v) {
    const double scale = 1.0 / std::sqrt(static_cast<double>(D / Heads));
    return at::matmul(at::softmax(at::matmul(q * scale, k.transpose(-2, -1)), -1), v);
  }
  void cache(const torch::Tensor& ctx) {  // ctx [Nc, D]
    const auto kv = at::linear(ctx, cw.narrow(0, D, 2 * D), cb.narrow(0, D, 2 * D)).chunk(2, -1);
    k = heads(kv[0]);
    v = heads(kv[1]);
  }
  torch::Tensor step(const torch::Tensor& x, const torch::Tensor& c) const {
    const auto m = at::linear(at::silu(c), ada_w, ada_b).unsqueeze(-2).chunk(9, -1);
    const auto norm = [](const torch::Tensor& t) { return at::layer_norm(t, {D}, {}, {}, 1e-6); };
    const auto h1 = norm(x) * (1 + m[1]) + m[0];
    const auto qkv = at::linear(h1, qkv_w, qkv_b).chunk(3, -1);
    auto h = x + m[2] * at::linear(merge(attend(heads(qkv[0]), heads(qkv[1]), heads(qkv[2]))), proj_w, proj_b);
    const auto h2 = norm(h) * (1 + m[4]) + m[3];
    const auto q = heads(at::linear(h2, cw.narrow(0, 0, D), cb.narrow(0, 0, D)));
    h = h + m[5] * at::linear(merge(attend(q, k, v)), cpw, cpb);
    const auto h3 = norm(h) * (1 + m[7]) + m[6];
    return h + m[8] * at::linear(at::gelu(at::linear(h3, fc1_w, fc1_b), "tanh"), fc2_w, fc2_b);
  }
};

}  // namespace

TEST_CASE("batched cross-attention DiT block: one call of 16 samples vs 16 calls vs LibTorch", "[peer][nn][batch]") {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  REQUIRE(at::get_num_threads() == 1);
  REQUIRE(openblas_threads() <= 1);

  auto block = std::make_unique<nn::CrossDiTBlock<float, D, Heads>>();
  std::uint64_t seed = 100;
  const auto randomise = [&](std::string_view, auto slot, nn::WeightShape shape) {
    float* data = slot;  // an Owned weight slot converts to its array
    fill(data, static_cast<std::size_t>(shape.numel()), seed++, 0.05f);
    return vdt::Status{};
  };
  REQUIRE(block->visit_weights(randomise).is_ok());
  std::vector<float> x(K * T * D), c(K * D), ctx(Nc * D);
  fill(x.data(), x.size(), 1, 1.0f);
  fill(c.data(), c.size(), 2, 1.0f);
  fill(ctx.data(), ctx.size(), 3, 1.0f);
  // One workspace for every call below (the batched one is the largest); one shared cache.
#if VDT_BENCH_HAS_BATCH
  const std::size_t work = block->workspace_size({K, T}, Nc);
#else
  const std::size_t work = block->workspace_size(T, Nc);
#endif
  std::vector<float> memory(work), kv(block->kv_cache_size(Nc)), state(x.size());
  nn::Workspace<float> ws(memory);
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  REQUIRE(block->precompute(ctx, Nc, cache, ws).is_ok());
  const std::size_t item = T * D;
  const auto singles = [&] {
    bool ok = true;
    for (std::size_t i = 0; i < K; ++i) {
      ok = block->forward(vdt::Span<float>(state.data() + i * item, item), T, vdt::Span<const float>(c.data() + i * D, D),
                          cache, ws)
               .is_ok() &&
           ok;
    }
    return ok;
  };

  // Results first: 16 single calls against LibTorch's batch, and (with the batch API) our batch.
  TorchBlock peer(*block);
  const auto tctx = view(ctx.data(), {Nc, D});
  peer.cache(tctx);
  const auto tx = view(x.data(), {K, T, D});
  const auto tc = view(c.data(), {K, D});
  state = x;
  REQUIRE(singles());
  const std::vector<float> want = state;
  CHECK(max_rel(peer.step(tx, tc).contiguous().data_ptr<float>(), want) <= 1e-4);
  const auto tx1 = view(x.data(), {1, T, D});
  const auto tc1 = view(c.data(), {1, D});

  const std::string shape = "d=128 h=8, 8 tokens, 64 cond (shared K/V)";
  BENCHMARK("vdt cross DiT block B=1, " + shape) {
    std::copy(x.begin(), x.begin() + static_cast<std::ptrdiff_t>(item), state.begin());
    return block->forward(vdt::Span<float>(state.data(), item), T, vdt::Span<const float>(c.data(), D), cache, ws).is_ok();
  };
  BENCHMARK("vdt cross DiT block 16 single calls, " + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    return singles();
  };
#if VDT_BENCH_HAS_BATCH
  state = x;
  REQUIRE(block->forward(vdt::Span<float>(state), {K, T}, c, cache, ws).is_ok());
  double worst = 0;
  for (std::size_t i = 0; i < state.size(); ++i) {
    worst = std::max(worst, static_cast<double>(std::fabs(state[i] - want[i])));
  }
  CHECK(worst <= 1e-4);
  BENCHMARK("vdt cross DiT block B=16 (one call), " + shape) {
    std::copy(x.begin(), x.end(), state.begin());
    return block->forward(vdt::Span<float>(state), {K, T}, c, cache, ws).is_ok();
  };
#endif
  BENCHMARK("torch cross DiT block B=1, " + shape) { return peer.step(tx1, tc1); };
  BENCHMARK("torch cross DiT block B=16 (one call), " + shape) { return peer.step(tx, tc); };
}
