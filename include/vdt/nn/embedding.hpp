// vdt/nn/embedding.hpp - timestep embeddings, learned tables and sin-cos position tables.
//
// timestep_embedding is diffusers' get_timestep_embedding: half = dim / 2,
//   freq_i = exp(-log(max_period) * i / (half - downscale_freq_shift)),  i = 0 .. half - 1
//   emb = [sin(t freq), cos(t freq)], or [cos, sin] with flip_sin_to_cos; a zero pads odd dims.
// DiT's TimestepEmbedder uses flip_sin_to_cos = true, shift 0 (cos first, denominator half);
// Diffusion Policy's SinusoidalPosEmb is flip false, shift 1 (sin first, denominator half - 1).
// The frequencies and products are formed in Scalar in torch's order, so float results follow
// torch's float32 ones up to the rounding of exp, sin and cos.
#pragma once

#include <cmath>
#include <cstddef>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"

namespace vdt::nn {

struct TimestepEmbeddingOptions {
  bool flip_sin_to_cos = true;      // DiT: true
  double downscale_freq_shift = 0;  // DiT: 0, Diffusion Policy: 1
  double max_period = 10000;
};

template <class S>
Status timestep_embedding(S t, Span<S> out, const TimestepEmbeddingOptions& o = {}) noexcept {
  const std::size_t dim = out.size();
  const std::size_t half = dim / 2;
  if (half == 0) return Status(Errc::invalid_argument, "timestep_embedding needs dim >= 2, got ", dim);
  if (!std::isfinite(t)) return Status(Errc::not_finite, "timestep is ", t);
  const S denom = static_cast<S>(static_cast<double>(half) - o.downscale_freq_shift);
  if (!(denom > S(0))) return Status(Errc::invalid_argument, "half - downscale_freq_shift must be positive");
  const S neg_log_period = static_cast<S>(-std::log(o.max_period));
  for (std::size_t i = 0; i < half; ++i) {
    const S freq = std::exp(neg_log_period * static_cast<S>(i) / denom);
    const S arg = t * freq;
    const S s = std::sin(arg), c = std::cos(arg);
    out[i] = o.flip_sin_to_cos ? c : s;
    out[half + i] = o.flip_sin_to_cos ? s : c;
  }
  if (dim % 2 == 1) out[dim - 1] = S(0);
  return {};
}

// DiT's TimestepEmbedder: Linear(F, H) -> SiLU -> Linear(H, H) on the F-dim DiT embedding of t.
template <class S, int H, int F = 256, class Storage = Owned>
struct TimestepEmbedder {
  using storage = Storage;
  Linear<S, F, H, true, Storage> fc1;  // state_dict "mlp.0"
  Linear<S, H, H, true, Storage> fc2;  // state_dict "mlp.2"
  double max_period = 10000;

  template <class Fn>
  Status visit_weights(Fn&& f) noexcept {
    VDT_TRY(fc1.visit_weights(prefixed(f, "mlp.0.")));
    return fc2.visit_weights(prefixed(f, "mlp.2."));
  }
  void pack() noexcept {
    fc1.pack();
    fc2.pack();
  }
  // What forward of `items` timesteps takes, exactly (with the slack): the frequencies and the
  // hidden activations, then fc1 or fc2.
  static constexpr std::size_t workspace_size(std::size_t items = 1) noexcept {
    return workspace_sum(aligned_count<S>(items, static_cast<std::size_t>(F)),
                         aligned_count<S>(items, static_cast<std::size_t>(H)),
                         workspace_max(linear_workspace_size<S, F, H>(items), linear_workspace_size<S, H, H>(items)));
  }
  // out [H] = the embedding of timestep t.
  Status forward(S t, Span<S> out, Workspace<S>& ws) const noexcept {
    return forward(Span<const S>(&t, 1), out, ws);
  }
  // out [items x H] = the embeddings of t [items] (one timestep per item), through one product
  // per layer for the whole batch.
  Status forward(Span<const S> t, Span<S> out, Workspace<S>& ws) const noexcept {
    const std::size_t items = t.size();
    if (items == 0) return Status(Errc::invalid_argument, "TimestepEmbedder: no timesteps");
    VDT_TRY(check_extents(out.size(), items, H, "TimestepEmbedder output"));
    ScopedMark<S> scope(ws);
    Span<S> freq, hidden;
    VDT_TRY(ws.take(items, F, freq, "timestep frequencies"));
    VDT_TRY(ws.take(items, H, hidden, "TimestepEmbedder hidden"));
    TimestepEmbeddingOptions o;
    o.max_period = max_period;
    for (std::size_t i = 0; i < items; ++i) {
      VDT_TRY(timestep_embedding(t[i], Span<S>(freq.data() + i * F, F), o));
    }
    VDT_TRY(fc1.forward(Span<const S>(freq), items, hidden, ws));
    activate(Activation::silu, hidden);
    return fc2.forward(Span<const S>(hidden), items, out, ws);
  }
};

// A learned table (torch.nn.Embedding, or a learned position embedding): N rows of D.
template <class S, int N, int D, class Storage = Owned>
struct Embedding {
  using storage = Storage;
  ParamsOf<Storage, S, static_cast<std::size_t>(N) * D> weight;  // [N x D]
  template <class F>
  Status visit_weights(F&& f) noexcept {
    return f("weight", slot_of(weight), shape_of(N, D));
  }
  Status lookup(std::size_t index, Span<S> out) const noexcept {
    if (index >= static_cast<std::size_t>(N)) return Status(Errc::out_of_range, "embedding index ", index, " >= ", N);
    VDT_TRY(check_extents(out.size(), 1, D, "embedding output"));
    for (std::size_t i = 0; i < static_cast<std::size_t>(D); ++i) out[i] = weight[index * D + i];
    return {};
  }
};

// MAE/DiT's 1-D sin-cos table: row p = [sin(p w_i), cos(p w_i)], w_i = 10000^(-i / (D/2)), in double.
template <class S>
Status sincos_1d(std::size_t positions, std::size_t dim, Span<S> out) noexcept {
  if (dim % 2 != 0) return Status(Errc::invalid_argument, "sin-cos tables need an even dim, got ", dim);
  VDT_TRY(check_extents(out.size(), positions, dim, "sin-cos table"));
  const std::size_t half = dim / 2;
  for (std::size_t p = 0; p < positions; ++p) {
    for (std::size_t i = 0; i < half; ++i) {
      const double omega = 1.0 / std::pow(10000.0, static_cast<double>(i) / static_cast<double>(half));
      const double a = static_cast<double>(p) * omega;
      out[p * dim + i] = static_cast<S>(std::sin(a));
      out[p * dim + half + i] = static_cast<S>(std::cos(a));
    }
  }
  return {};
}

// DiT's 2-D table for a grid x grid patch layout (row-major patches): the first D/2 columns
// embed the column index w and the last D/2 the row index h (MAE's meshgrid(w, h) order).
template <class S>
Status sincos_2d(std::size_t grid, std::size_t dim, Span<S> out) noexcept {
  if (dim % 4 != 0) return Status(Errc::invalid_argument, "2-D sin-cos tables need dim divisible by 4, got ", dim);
  std::size_t patches = 0;
  if (!checked_mul(grid, grid, patches)) {
    return Status(Errc::capacity_exceeded, "2-D sin-cos table: a ", grid, " x ", grid, " grid overflows");
  }
  VDT_TRY(check_extents(out.size(), patches, dim, "2-D sin-cos table"));
  const std::size_t half = dim / 2, quarter = dim / 4;
  for (std::size_t h = 0; h < grid; ++h) {
    for (std::size_t w = 0; w < grid; ++w) {
      S* row = out.data() + (h * grid + w) * dim;
      for (std::size_t i = 0; i < quarter; ++i) {
        const double omega = 1.0 / std::pow(10000.0, static_cast<double>(i) / static_cast<double>(quarter));
        row[i] = static_cast<S>(std::sin(static_cast<double>(w) * omega));
        row[quarter + i] = static_cast<S>(std::cos(static_cast<double>(w) * omega));
        row[half + i] = static_cast<S>(std::sin(static_cast<double>(h) * omega));
        row[half + quarter + i] = static_cast<S>(std::cos(static_cast<double>(h) * omega));
      }
    }
  }
  return {};
}

}  // namespace vdt::nn
