// vdt/nn/layers.hpp - Linear, LayerNorm, RMSNorm, the activations and the MLP, as torch.nn has them.
//
// Tokens are row-major [rows x features] spans (torch's (N, C) for one batch item); rows is a run-
// time extent (at least 1: zero rows are refused by name), features are compile-time. Weights use
// torch's layouts (Linear.weight is [out x in]) and state_dict names, so io::bind (io/bind.hpp)
// fills a module from a PyTorch checkpoint through its visit_weights (nn/weights.hpp). Each
// module's last template parameter is its Storage (nn/params.hpp): Owned arrays or Borrowed views.
// No forward allocates: scratch comes from a Workspace.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/packed.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// ---- activations -------------------------------------------------------------------------------------

enum class Activation { identity, relu, gelu, gelu_tanh, silu, mish };

template <class S>
S activate(Activation a, S x) noexcept {
  switch (a) {
    case Activation::identity: return x;
    case Activation::relu: return x > S(0) ? x : S(0);
    case Activation::gelu: return S(0.5) * x * (S(1) + std::erf(x * S(0.70710678118654752440)));
    case Activation::gelu_tanh: {
      const S k = S(0.79788456080286535588);  // sqrt(2 / pi)
      return S(0.5) * x * (S(1) + std::tanh(k * (x + S(0.044715) * x * x * x)));
    }
    case Activation::silu: return x / (S(1) + std::exp(-x));
    case Activation::mish: {
      const S softplus = x > S(20) ? x : std::log1p(std::exp(x));  // torch's softplus threshold
      return x * std::tanh(softplus);
    }
  }
  return x;
}

// In place over a span; relu, silu and gelu_tanh use Eigen's vectorised exp and tanh (within an
// ulp or two of libm's), gelu and mish the scalar forms above.
template <class S>
void activate(Activation a, Span<S> x) noexcept {
  Eigen::Map<Eigen::Array<S, Eigen::Dynamic, 1>> v(x.data(), static_cast<Eigen::Index>(x.size()));
  switch (a) {
    case Activation::identity: return;
    case Activation::relu: v = v.max(S(0)); return;
    case Activation::silu: v = v / (S(1) + (-v).exp()); return;
    case Activation::gelu_tanh: {
      const S k = S(0.79788456080286535588);
      v = S(0.5) * v * (S(1) + (k * (v + S(0.044715) * v * v * v)).tanh());
      return;
    }
    case Activation::gelu:
    case Activation::mish:
      for (S& e : x) e = activate(a, e);
      return;
  }
}

// ---- Linear --------------------------------------------------------------------------------------------

// y = x W^T + b, W [Out x In] (torch.nn.Linear). Owned, the forward runs on a packed copy of W
// (PackedWeights), which visit_weights (and so io::bind) rebuilds; after writing `weight`
// directly, call pack(). Unpacked, the forward is still right, only slower. Borrowed, it runs on
// the bound panels when the bound file is pre-packed, on W otherwise.
template <class S, int In, int Out, bool HasBias = true, class Storage = Owned>
struct Linear {
  static_assert(In > 0 && Out > 0, "Linear<S, In, Out>: the extents are positive");
  static_assert(static_cast<std::uint64_t>(In) * static_cast<std::uint64_t>(Out) <= max_elements,
                "Linear<S, In, Out>: In x Out weights exceed vdt::max_elements");
  static constexpr int in_features = In;
  static constexpr int out_features = Out;
  using storage = Storage;

  ParamsOf<Storage, S, static_cast<std::size_t>(Out) * In> weight;  // [Out x In] row-major
  ParamsOf<Storage, S, Out> bias;
  PackedWeights<S, In, Out, Storage> packed;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", packed_slot(weight, packed), shape_of(Out, In)));
    pack();
    if constexpr (HasBias) VDT_TRY(f("bias", slot_of(bias), shape_of(Out)));
    return {};
  }
  // Owned: rebuilds the packed copy from `weight`. Borrowed: nothing (packed offline or not at all).
  void pack() noexcept { packed.pack(weight.data()); }

  // Exact: nothing but the slack unless a product packs (nn/gemm.hpp's linear_workspace_size).
  static constexpr std::size_t workspace_size(std::size_t rows) noexcept { return linear_workspace_size<S, In, Out>(rows); }

  // y [rows x Out] = x [rows x In] W^T + b; with accumulate, y += instead.
  Status forward(Span<const S> x, std::size_t rows, Span<S> y, Workspace<S>& ws, bool accumulate = false) const noexcept {
    VDT_TRY(check_rows(x.size(), rows, In, "Linear input"));
    VDT_TRY(check_extents(y.size(), rows, Out, "Linear output"));
    const auto m = static_cast<Eigen::Index>(rows);
    VDT_TRY((linear_nt<S, In, Out>(m, x.data(), weight.data(), packed.panels_or_null(), y.data(), Out, accumulate,
                                   ws)));
    if constexpr (HasBias) {
      Eigen::Map<Eigen::Matrix<S, Eigen::Dynamic, Out, Eigen::RowMajor>> ym(y.data(), m, Out);
      ym.rowwise() += Eigen::Map<const Eigen::Matrix<S, 1, Out>>(bias.data());
    }
    return {};
  }
};

// ---- normalisation -------------------------------------------------------------------------------------

// torch.nn.LayerNorm(D, eps, elementwise_affine): (x - mean) / sqrt(var + eps) * gamma + beta, the
// biased variance over the last dimension. In place when y aliases x.
template <class S, int D, bool Affine = true, class Storage = Owned>
struct LayerNorm {
  static_assert(D > 0, "LayerNorm<S, D>: D is positive");
  using storage = Storage;
  // Without an affine map there is nothing to store: a null view instead of two unused arrays.
  using weight_storage = std::conditional_t<Affine, Storage, Borrowed>;
  S eps = S(1e-5);
  ParamsOf<weight_storage, S, D> weight = params_filled<weight_storage, S, D>(S(1));
  ParamsOf<weight_storage, S, D> bias;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    if constexpr (Affine) {
      VDT_TRY(f("weight", slot_of(weight), shape_of(D)));
      VDT_TRY(f("bias", slot_of(bias), shape_of(D)));
    }
    return {};
  }

  Status forward(Span<const S> x, std::size_t rows, Span<S> y) const noexcept {
    VDT_TRY(check_rows(x.size(), rows, D, "LayerNorm input"));
    VDT_TRY(check_extents(y.size(), rows, D, "LayerNorm output"));
    // Eigen's vectorised sums (packet partial sums, as torch's kernel also reorders them).
    using Row = Eigen::Array<S, D, 1>;
    for (std::size_t r = 0; r < rows; ++r) {
      const Eigen::Map<const Row> xr(x.data() + r * D);
      Eigen::Map<Row> yr(y.data() + r * D);
      const S mean = xr.sum() / S(D);
      const S var = (xr - mean).square().sum() / S(D);
      const S rstd = S(1) / std::sqrt(var + eps);
      if constexpr (Affine) {
        yr = (xr - mean) * rstd * Eigen::Map<const Row>(weight.data()) + Eigen::Map<const Row>(bias.data());
      } else {
        yr = (xr - mean) * rstd;
      }
    }
    return {};
  }
};

// RMSNorm (Zhang & Sennrich 2019, as in T5/LLaMA): x / sqrt(mean(x^2) + eps) * gamma.
template <class S, int D, bool Affine = true, class Storage = Owned>
struct RMSNorm {
  static_assert(D > 0, "RMSNorm<S, D>: D is positive");
  using storage = Storage;
  using weight_storage = std::conditional_t<Affine, Storage, Borrowed>;  // as LayerNorm's
  S eps = S(1e-6);
  ParamsOf<weight_storage, S, D> weight = params_filled<weight_storage, S, D>(S(1));

  template <class F>
  Status visit_weights(F&& f) noexcept {
    if constexpr (Affine) VDT_TRY(f("weight", slot_of(weight), shape_of(D)));
    return {};
  }

  Status forward(Span<const S> x, std::size_t rows, Span<S> y) const noexcept {
    VDT_TRY(check_rows(x.size(), rows, D, "RMSNorm input"));
    VDT_TRY(check_extents(y.size(), rows, D, "RMSNorm output"));
    for (std::size_t r = 0; r < rows; ++r) {
      const S* xr = x.data() + r * D;
      S* yr = y.data() + r * D;
      S ms = 0;
      for (int i = 0; i < D; ++i) ms += xr[i] * xr[i];
      const S rrms = S(1) / std::sqrt(ms / S(D) + eps);
      for (int i = 0; i < D; ++i) yr[i] = Affine ? (xr[i] * rrms) * weight[static_cast<std::size_t>(i)] : xr[i] * rrms;
    }
    return {};
  }
};

// ---- MLP -------------------------------------------------------------------------------------------------

// timm's Mlp: fc2(act(fc1(x))), hidden width H.
template <class S, int D, int H, int Out = D, class Storage = Owned>
struct Mlp {
  using storage = Storage;
  Linear<S, D, H, true, Storage> fc1;
  Linear<S, H, Out, true, Storage> fc2;
  Activation act = Activation::gelu;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(fc1.visit_weights(prefixed(f, "fc1.")));
    return fc2.visit_weights(prefixed(f, "fc2."));
  }
  void pack() noexcept {
    fc1.pack();
    fc2.pack();
  }

  // The hidden activations, then fc1 or fc2 (one after the other: the larger of the two).
  static constexpr std::size_t workspace_size(std::size_t rows) noexcept {
    return workspace_sum(aligned_count<S>(rows, static_cast<std::size_t>(H)),
                         workspace_max(linear_workspace_size<S, D, H>(rows), linear_workspace_size<S, H, Out>(rows)));
  }

  Status forward(Span<const S> x, std::size_t rows, Span<S> y, Workspace<S>& ws, bool accumulate = false) const noexcept {
    VDT_TRY(check_rows(x.size(), rows, D, "Mlp input"));
    VDT_TRY(check_extents(y.size(), rows, Out, "Mlp output"));
    ScopedMark<S> scope(ws);
    Span<S> hidden;
    VDT_TRY(ws.take(rows, static_cast<std::size_t>(H), hidden, "Mlp hidden"));
    VDT_TRY(fc1.forward(x, rows, hidden, ws));
    activate(act, hidden);
    return fc2.forward(Span<const S>(hidden), rows, y, ws, accumulate);
  }
};

}  // namespace vdt::nn
