// The LibTorch 1.13 peer of planner::Policy at its default switches (TSE, CAF, CAP and BFC on,
// deltas path, the exponential integrator), composed from ATen ops as a LibTorch user writes the
// mirror's Policy.plan (tools/vdt_torch/planner.py): the same graph as docs/planner.md and the
// same weights, read by their state_dict names from views of our arrays. Per plan it computes the
// condition tokens and each block's cross-attention keys and values once (as the mirror does);
// per step it runs the timestep embedder, every block's adaLN product and the final layer, and
// the EI update with the schedule's coefficients as doubles (the scheduler's few scalars; what a
// torch user computes in Python). x has a batch dimension, so one call plans K samples.
// Header-only for bench/planner.cpp, which already includes <torch/torch.h>.
#pragma once

#include <cmath>
#include <cstdint>
#include <map>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

namespace vdt_bench {

struct TorchPlannerShape {
  int hidden = 128, heads = 4, depth = 4, waypoints = 6;
  int token_h = 10, token_w = 10;  // BfcPool's token grid
  int context_tokens = 16;         // CAP's P
  int frequency_embedding_size = 256;
};

// The evaluated schedule of a plan: timesteps[i] is the model time of step i, sigmas[i] its VE
// sigma (sigmas has one more entry, the final 0); order 2 = DPM-Solver++(2M).
struct TorchSchedule {
  std::vector<double> timesteps, sigmas;
  int order = 2;
};

class TorchPlanner {
 public:
  using Weights = std::map<std::string, torch::Tensor>;

  TorchPlanner(Weights w, TorchPlannerShape s) : w_(std::move(w)), s_(s) {}

  const torch::Tensor& weight(const std::string& name) const {
    const auto it = w_.find(name);
    if (it == w_.end()) throw std::runtime_error("TorchPlanner: no weight named '" + name + "'");
    return it->second;
  }

  // BfcPool: adaptive_avg_pool2d of the (C, X, Y) grid to the token grid, cells row-major, then
  // proj. [T_b x d], without the position embedding.
  torch::Tensor bev_tokens(const torch::Tensor& grid) const {
    const auto pooled = at::adaptive_avg_pool2d(grid.unsqueeze(0), {s_.token_h, s_.token_w});
    return at::linear(pooled.flatten(2).transpose(1, 2).squeeze(0), weight("bev.proj.weight"), weight("bev.proj.bias"));
  }

  // StructuredContextEncoder: token 0 = speed + direction embeddings, token 1 + i =
  // detection_proj(features_i) + class_embedding[class_i]. features [k x 12] (vlm::detection_features).
  torch::Tensor context(int64_t speed, int64_t direction, const torch::Tensor& features, const torch::Tensor& classes) const {
    const auto advice = (weight("context.speed_embedding.weight")[speed] +
                         weight("context.direction_embedding.weight")[direction])
                            .unsqueeze(0);
    if (features.size(0) == 0) return advice;
    const auto det = at::linear(features, weight("context.detection_proj.weight"), weight("context.detection_proj.bias")) +
                     at::embedding(weight("context.class_embedding.weight"), classes);
    return at::cat({advice, det}, 0);
  }

  // CAF's condition: [B + bev_pos_embed ; CAP(S)], CAP = adaptive_avg_pool1d over the tokens.
  torch::Tensor condition(const torch::Tensor& bev, const torch::Tensor& ctx) const {
    const auto pooled = at::adaptive_avg_pool1d(ctx.t().unsqueeze(0), {s_.context_tokens}).squeeze(0).t();
    return at::cat({bev + weight("bev_pos_embed").squeeze(0), pooled}, 0);
  }

  struct KeysValues {
    std::vector<torch::Tensor> k, v;  // per block, [H x Nc x hd]
  };
  // Each block's cross-attention keys and values of the condition tokens, once per plan.
  KeysValues keys_values(const torch::Tensor& cond) const {
    KeysValues kv;
    const int64_t d = s_.hidden;
    for (int i = 0; i < s_.depth; ++i) {
      const std::string p = block(i) + "cross_attn.";
      const auto w = weight(p + "in_proj_weight"), b = weight(p + "in_proj_bias");
      const auto both = at::linear(cond, w.narrow(0, d, 2 * d), b.narrow(0, d, 2 * d)).chunk(2, -1);
      kv.k.push_back(heads(both[0]));
      kv.v.push_back(heads(both[1]));
    }
    return kv;
  }

  // The denoiser's x0 prediction for x_in [B x n x 2] (the VP input) at model time t.
  torch::Tensor denoise(const torch::Tensor& x_in, double t, const KeysValues& kv) const {
    const std::string dn = "denoiser.";
    const auto c = timestep_embedder(t);  // [1 x d], shared by the batch
    auto h = at::linear(x_in, weight(dn + "x_embedder.weight"), weight(dn + "x_embedder.bias")) +
             weight(dn + "pos_embed");
    for (int i = 0; i < s_.depth; ++i) h = cross_block(i, h, c, kv.k[static_cast<std::size_t>(i)], kv.v[static_cast<std::size_t>(i)]);
    const auto m = at::linear(at::silu(c), weight(dn + "final_layer.adaLN_modulation.1.weight"),
                              weight(dn + "final_layer.adaLN_modulation.1.bias"))
                       .unsqueeze(-2)
                       .chunk(2, -1);
    return at::linear(norm(h) * (1 + m[1]) + m[0], weight(dn + "final_layer.linear.weight"),
                      weight(dn + "final_layer.linear.bias"));
  }

  // The whole plan from BEV tokens [T_b x d] (without the position embedding), the context
  // tokens [n_ctx x d] and the proposal [n x 2] (absolute metres); noise [K x n x 2] or undefined
  // (K = 1, no renoising). Returns the waypoints [K x n x 2].
  torch::Tensor plan(const torch::Tensor& bev, const torch::Tensor& ctx, const torch::Tensor& proposal,
                     const TorchSchedule& schedule, const torch::Tensor& noise = {}, double renoise_sigma = 0) const {
    const auto kv = keys_values(condition(bev, ctx));
    const auto mean = weight("path_mean"), std_ = weight("path_std");
    // deltas: r_j = a_j - a_{j-1}, a_{-1} = 0; normalised per coordinate.
    const auto r = proposal - at::cat({at::zeros_like(proposal.narrow(0, 0, 1)), proposal.narrow(0, 0, s_.waypoints - 1)}, 0);
    auto x = ((r - mean) / std_).unsqueeze(0);
    if (noise.defined()) x = x + renoise_sigma * noise;
    torch::Tensor previous;
    const auto& sig = schedule.sigmas;
    for (std::size_t i = 0; i + 1 < sig.size(); ++i) {
      const auto d = denoise(x * (1 / std::sqrt(1 + sig[i] * sig[i])), schedule.timesteps[i], kv);
      const double t = -std::log(sig[i]), t_next = -std::log(sig[i + 1]);
      const double ratio = std::exp(-t_next) / std::exp(-t), em = std::expm1(-(t_next - t));
      if (schedule.order == 2 && previous.defined() && sig[i + 1] != 0) {
        const double r_ = (t + std::log(sig[i - 1])) / (t_next - t);
        x = ratio * x - em * ((1 + 1 / (2 * r_)) * d - (1 / (2 * r_)) * previous);
      } else {
        x = ratio * x - em * d;
      }
      previous = d;
    }
    return at::cumsum(x * std_ + mean, 1);
  }

 private:
  static std::string block(int i) { return "denoiser.blocks." + std::to_string(i) + "."; }
  torch::Tensor heads(const torch::Tensor& t) const {  // [..., n, d] -> [..., H, n, hd]
    auto s = t.sizes().vec();
    s.back() = s_.heads;
    s.push_back(s_.hidden / s_.heads);
    return t.view(s).transpose(-3, -2);
  }
  torch::Tensor merge(const torch::Tensor& t) const {  // [..., H, n, hd] -> [..., n, d]
    auto o = t.transpose(-3, -2).contiguous();
    auto s = o.sizes().vec();
    s.pop_back();
    s.back() = s_.hidden;
    return o.view(s);
  }
  torch::Tensor attend(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v) const {
    const double scale = 1.0 / std::sqrt(static_cast<double>(s_.hidden / s_.heads));
    return at::matmul(at::softmax(at::matmul(q * scale, k.transpose(-2, -1)), -1), v);
  }
  torch::Tensor norm(const torch::Tensor& t) const { return at::layer_norm(t, {s_.hidden}, {}, {}, 1e-6); }

  // DiT's TimestepEmbedder: [cos, sin] of t * exp(-log(10000) i / half), mlp.0, SiLU, mlp.2.
  torch::Tensor timestep_embedder(double t) const {
    const int64_t half = s_.frequency_embedding_size / 2;
    const auto freqs = at::exp(-std::log(10000.0) * torch::arange(0, half, torch::kFloat32) / static_cast<double>(half));
    const auto args = (freqs * t).unsqueeze(0);
    const auto emb = at::cat({at::cos(args), at::sin(args)}, -1);
    const std::string p = "denoiser.t_embedder.mlp.";
    return at::linear(at::silu(at::linear(emb, weight(p + "0.weight"), weight(p + "0.bias"))), weight(p + "2.weight"),
                      weight(p + "2.bias"));
  }

  // CrossDiTBlock: adaLN chunks (shift, scale, gate) for self-attention, cross-attention, MLP.
  torch::Tensor cross_block(int i, const torch::Tensor& x, const torch::Tensor& c, const torch::Tensor& k,
                            const torch::Tensor& v) const {
    const std::string p = block(i);
    const int64_t d = s_.hidden;
    const auto m = at::linear(at::silu(c), weight(p + "adaLN_modulation.1.weight"), weight(p + "adaLN_modulation.1.bias"))
                       .unsqueeze(-2)
                       .chunk(9, -1);
    const auto h1 = norm(x) * (1 + m[1]) + m[0];
    const auto qkv = at::linear(h1, weight(p + "attn.qkv.weight"), weight(p + "attn.qkv.bias")).chunk(3, -1);
    auto h = x + m[2] * at::linear(merge(attend(heads(qkv[0]), heads(qkv[1]), heads(qkv[2]))),
                                   weight(p + "attn.proj.weight"), weight(p + "attn.proj.bias"));
    const auto h2 = norm(h) * (1 + m[4]) + m[3];
    const auto cw = weight(p + "cross_attn.in_proj_weight"), cb = weight(p + "cross_attn.in_proj_bias");
    const auto q = heads(at::linear(h2, cw.narrow(0, 0, d), cb.narrow(0, 0, d)));
    h = h + m[5] * at::linear(merge(attend(q, k, v)), weight(p + "cross_attn.out_proj.weight"),
                              weight(p + "cross_attn.out_proj.bias"));
    const auto h3 = norm(h) * (1 + m[7]) + m[6];
    return h + m[8] * at::linear(at::gelu(at::linear(h3, weight(p + "mlp.fc1.weight"), weight(p + "mlp.fc1.bias")), "tanh"),
                                 weight(p + "mlp.fc2.weight"), weight(p + "mlp.fc2.bias"));
  }

  Weights w_;
  TorchPlannerShape s_;
};

}  // namespace vdt_bench
