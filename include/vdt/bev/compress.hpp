// vdt/bev/compress.hpp - BEV feature compression (BFC): the BEV grid G_t in LSS layout (C, X, Y)
// (C = Z * C_cam, channel z * C_cam + c) to the planner's BEV tokens (T, d_model), row-major.
// The VDT-Auto paper (Sec. IV-D, Ablation Study) names BFC the dimensionality reduction of the
// BEV features G_t "for the stability of training and inference" and does not spell it out; two
// forms are given here (docs/bev.md):
//   BfcPool<Config>   the cheap default: torch.nn.AdaptiveAvgPool2d((token_h, token_w)) of the
//                     grid (windows [floor(i X / T_h), ceil((i + 1) X / T_h)), so extents that do
//                     not divide match too), then nn::Linear(C, d_model) per cell. T = T_h T_w.
//   BfcConv<Config>   the learned alternative: a stack of strided Conv2d -> BatchNorm2d (eval)
//                     -> ReLU stages, BatchNorm folded into the convolution when the weights are
//                     bound, then the last map's cells as tokens through nn::Linear(C_last, d_model).
// Token order in both: row-major over the (x, y) cells, as torch's flatten(2).transpose(1, 2)
// gives: token i * T_w + j is cell (x = i, y = j). Configurations are compile-time structs that
// derive from BfcPoolConfig / BfcConvConfig and override what they change (like nn::DiTConfig);
// visit_weights gives the PyTorch state_dict names, so io::bind fills a module from a checkpoint:
//   BfcPool: proj.weight, proj.bias
//   BfcConv: layers.<i>.conv.weight (and .bias when conv_bias), layers.<i>.bn.{weight, bias,
//            running_mean, running_var}, proj.weight, proj.bias
// No forward allocates; workspace_size() is exact.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <string_view>
#include <tuple>
#include <utility>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/nn/conv.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::bev {

// ---- shared checks ----------------------------------------------------------------------------

namespace detail {

// The grid span against the configuration's extents.
inline Status check_grid_size(std::size_t size, int c, int x, int y, const char* who) noexcept {
  const std::size_t want = static_cast<std::size_t>(c) * static_cast<std::size_t>(x) * static_cast<std::size_t>(y);
  if (size == want) return {};
  return Status(Errc::shape_mismatch, who, ": the BEV grid has ", size, " elements, the configuration's (C, X, Y) = (", c,
                ", ", x, ", ", y, ") needs ", want);
}

// The first non-finite value of channel c inside cells [x0, x1) x [y0, y1) of a (C, X, Y) grid,
// named; ok when there is none.
template <class S>
Status find_non_finite(const S* grid, int c0, int c1, int nx, int ny, int x0, int x1, int y0, int y1,
                       const char* who) noexcept {
  for (int c = c0; c < c1; ++c) {
    for (int x = x0; x < x1; ++x) {
      const S* row = grid + (static_cast<std::size_t>(c) * static_cast<std::size_t>(nx) + static_cast<std::size_t>(x)) *
                                static_cast<std::size_t>(ny);
      for (int y = y0; y < y1; ++y) {
        if (!std::isfinite(row[y])) {
          return Status(Errc::not_finite, who, ": the BEV grid holds ", static_cast<double>(row[y]), " at channel ",
                        c, ", cell (x ", x, ", y ", y, ")");
        }
      }
    }
  }
  return {};
}

// [C x T] -> [T x C].
template <class S>
void transpose_to_tokens(const S* maps, std::size_t c, std::size_t t, S* tokens) noexcept {
  for (std::size_t i = 0; i < t; ++i) {
    for (std::size_t k = 0; k < c; ++k) tokens[i * c + k] = maps[k * t + i];
  }
}

}  // namespace detail

// ---- the cheap default: adaptive average pooling and a Linear ------------------------------------

struct BfcPoolConfig {
  using scalar = float;
  static constexpr int channels = 64;  // C = Z * C_cam: LSS's 64 context channels, one z cell
  static constexpr int nx = 200;       // X cells (LSS xbound -50..50 step 0.5)
  static constexpr int ny = 200;       // Y cells
  static constexpr int token_h = 10;   // token grid over X
  static constexpr int token_w = 10;   // token grid over Y
  static constexpr int d_model = 128;  // the planner's width (nn::DiTConfig::hidden)
  using storage = nn::Owned;
};

template <class Config = BfcPoolConfig>
struct BfcPool {
  using S = typename Config::scalar;
  using storage = typename Config::storage;
  static constexpr int channels = Config::channels, nx = Config::nx, ny = Config::ny;
  static constexpr int token_h = Config::token_h, token_w = Config::token_w, d_model = Config::d_model;
  static constexpr int tokens = token_h * token_w;
  static_assert(channels > 0 && nx > 0 && ny > 0 && d_model > 0, "BfcPool: the extents are positive");
  static_assert(token_h > 0 && token_w > 0 && token_h <= nx && token_w <= ny,
                "BfcPool: the token grid is non-empty and no finer than the BEV grid");
  static constexpr std::size_t grid_size = static_cast<std::size_t>(channels) * nx * ny;
  static constexpr std::size_t output_size = static_cast<std::size_t>(tokens) * d_model;

  nn::Linear<S, channels, d_model, true, storage> proj;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    return proj.visit_weights(nn::prefixed(f, "proj."));
  }

  // The pooled maps [C x T], their tokens [T x C], then the Linear's own.
  static constexpr std::size_t workspace_size() noexcept {
    return nn::workspace_sum(nn::aligned_count<S>(static_cast<std::size_t>(channels), tokens),
                             nn::aligned_count<S>(static_cast<std::size_t>(tokens), channels),
                             nn::linear_workspace_size<S, channels, d_model>(tokens));
  }

  // grid (C, X, Y) -> out (T, d_model). A non-finite grid value is refused by channel and cell:
  // it reaches its pooled cell, whose window is then searched (no separate pass over the grid).
  Status forward(Span<const S> grid, Span<S> out, Workspace<S>& ws) const noexcept {
    VDT_TRY(detail::check_grid_size(grid.size(), channels, nx, ny, "BfcPool"));
    VDT_TRY(check_extents(out.size(), tokens, d_model, "BfcPool tokens"));
    ScopedMark<S> scope(ws);
    Span<S> pooled, rows;
    VDT_TRY(ws.take(static_cast<std::size_t>(channels), tokens, pooled, "BfcPool pooled grid"));
    VDT_TRY(ws.take(static_cast<std::size_t>(tokens), channels, rows, "BfcPool tokens"));
    VDT_TRY(nn::adaptive_avg_pool2d<S>(grid, channels, nx, ny, pooled, token_h, token_w));
    for (int c = 0; c < channels; ++c) {
      for (int i = 0; i < token_h; ++i) {
        for (int j = 0; j < token_w; ++j) {
          if (std::isfinite(pooled[static_cast<std::size_t>((c * token_h + i) * token_w + j)])) continue;
          // torch's window of token (i, j) (nn::adaptive_avg_pool2d's).
          const int x0 = i * nx / token_h, x1 = ((i + 1) * nx + token_h - 1) / token_h;
          const int y0 = j * ny / token_w, y1 = ((j + 1) * ny + token_w - 1) / token_w;
          VDT_TRY(detail::find_non_finite(grid.data(), c, c + 1, nx, ny, x0, x1, y0, y1, "BfcPool"));
          // Finite values whose sum overflows.
          return Status(Errc::not_finite, "BfcPool: channel ", c, " of token (", i, ", ", j,
                        ") sums to a non-finite value (the grid's values overflow)");
        }
      }
    }
    detail::transpose_to_tokens(pooled.data(), static_cast<std::size_t>(channels), static_cast<std::size_t>(tokens),
                                rows.data());
    return proj.forward(Span<const S>(rows), static_cast<std::size_t>(tokens), out, ws);
  }
};

// ---- the learned alternative: strided Conv2d + folded BatchNorm + ReLU stages -------------------

// One stage: the convolution and BatchNorm2d as a PyTorch checkpoint has them (conv.*, bn.*), and
// the folded convolution the forward runs (eval-mode BatchNorm:
//   w' = w gamma / sqrt(var + eps),  b' = (b - mean) gamma / sqrt(var + eps) + beta),
// rebuilt whenever the weights are visited (bound) or by fold() after writing them directly.
template <class S, int Cin, int Cout, int K, bool ConvBias, class Storage>
struct ConvBnStage {
  nn::Conv2d<S, Cin, Cout, K, ConvBias, Storage> conv;
  nn::BatchNorm2d<S, Cout, Storage> bn;
  nn::Conv2d<S, Cin, Cout, K, true, nn::Owned> folded;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(conv.visit_weights(nn::prefixed(f, "conv.")));
    VDT_TRY(bn.visit_weights(nn::prefixed(f, "bn.")));
    return fold();
  }

  // A running_var below 0 or non-finite statistics are refused by channel (torch would give NaN).
  Status fold() noexcept {
    for (std::size_t o = 0; o < static_cast<std::size_t>(Cout); ++o) {
      if (!(bn.running_var[o] >= S(0)) || !std::isfinite(bn.running_var[o])) {
        return Status(Errc::invalid_argument, "bn.running_var[", o, "] = ", static_cast<double>(bn.running_var[o]),
                      " is not a variance (finite, >= 0)");
      }
      if (!std::isfinite(bn.running_mean[o]) || !std::isfinite(bn.weight[o]) || !std::isfinite(bn.bias[o])) {
        return Status(Errc::not_finite, "bn channel ", o, ": weight, bias or running_mean is not finite");
      }
    }
    if (!(bn.eps > S(0))) return Status(Errc::invalid_argument, "bn.eps = ", static_cast<double>(bn.eps), " is not positive");
    for (std::size_t i = 0; i < folded.weight.size(); ++i) folded.weight[i] = conv.weight[i];
    for (std::size_t o = 0; o < static_cast<std::size_t>(Cout); ++o) folded.bias[o] = ConvBias ? conv.bias[o] : S(0);
    return nn::fold_batchnorm(folded, bn);
  }
};

struct BfcConvConfig {
  using scalar = float;
  static constexpr int channels = 64;  // C = Z * C_cam
  static constexpr int nx = 200;
  static constexpr int ny = 200;
  static constexpr std::array<int, 3> widths{64, 128, 256};  // each stage's output channels
  static constexpr int kernel = 3;                           // every stage: kernel, stride, padding
  static constexpr int stride = 2;
  static constexpr int padding = 1;
  static constexpr bool conv_bias = false;                   // Conv2d(bias=False) before BatchNorm
  static constexpr double bn_eps = 1e-5;
  static constexpr int d_model = 128;
  using storage = nn::Owned;
};

namespace detail {

template <class Config>
struct ConvPlan {
  static constexpr int layers = static_cast<int>(Config::widths.size());
  static constexpr int in_channels(int i) noexcept { return i == 0 ? Config::channels : Config::widths[static_cast<std::size_t>(i - 1)]; }
  static constexpr int extent(int n, int stages) noexcept {
    for (int i = 0; i < stages; ++i) n = nn::conv_out_size(n, Config::kernel, Config::stride, Config::padding);
    return n;
  }
  // Stage i's output [widths[i] x extent(nx, i + 1) x extent(ny, i + 1)].
  static constexpr std::size_t map_size(int i) noexcept {
    return static_cast<std::size_t>(Config::widths[static_cast<std::size_t>(i)]) *
           static_cast<std::size_t>(extent(Config::nx, i + 1)) * static_cast<std::size_t>(extent(Config::ny, i + 1));
  }
  // The largest output of the even (parity 0) or odd stages: the two buffers they alternate in.
  static constexpr std::size_t buffer_size(int parity) noexcept {
    std::size_t most = 0;
    for (int i = parity; i < layers; i += 2) most = map_size(i) > most ? map_size(i) : most;
    return most;
  }
  template <class S, class Storage, std::size_t... I>
  static auto stages(std::index_sequence<I...>)
      -> std::tuple<ConvBnStage<S, in_channels(static_cast<int>(I)), Config::widths[I], Config::kernel, Config::conv_bias,
                                Storage>...>;
};

}  // namespace detail

template <class Config = BfcConvConfig>
struct BfcConv {
  using S = typename Config::scalar;
  using storage = typename Config::storage;
  using Plan = detail::ConvPlan<Config>;
  static constexpr int channels = Config::channels, nx = Config::nx, ny = Config::ny, d_model = Config::d_model;
  static constexpr int layers = Plan::layers;
  static_assert(layers >= 1, "BfcConv: at least one stage");
  static constexpr int out_channels = Config::widths[static_cast<std::size_t>(layers - 1)];
  static constexpr int token_h = Plan::extent(nx, layers), token_w = Plan::extent(ny, layers);
  static_assert(token_h >= 1 && token_w >= 1, "BfcConv: the stages leave no cell of the grid");
  static constexpr int tokens = token_h * token_w;
  static constexpr std::size_t grid_size = static_cast<std::size_t>(channels) * nx * ny;
  static constexpr std::size_t output_size = static_cast<std::size_t>(tokens) * d_model;

  using Stages = decltype(Plan::template stages<S, storage>(std::make_index_sequence<static_cast<std::size_t>(layers)>{}));
  Stages stages;
  nn::Linear<S, out_channels, d_model, true, storage> proj;

  BfcConv() noexcept {
    std::apply([](auto&... s) { ((s.folded.stride = Config::stride, s.folded.padding = Config::padding,
                                  s.conv.stride = Config::stride, s.conv.padding = Config::padding,
                                  s.bn.eps = static_cast<S>(Config::bn_eps)), ...); },
               stages);
  }

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(visit_stages(f, std::make_index_sequence<static_cast<std::size_t>(layers)>{}));
    return proj.visit_weights(nn::prefixed(f, "proj."));
  }
  // After writing conv or bn weights directly (binding folds by itself).
  Status fold() noexcept {
    return fold_stages(std::make_index_sequence<static_cast<std::size_t>(layers)>{});
  }

  // The two stage buffers, then the largest of every stage's convolution and (tokens [T x C_last],
  // the Linear's own).
  static constexpr std::size_t workspace_size() noexcept {
    return nn::workspace_sum(nn::aligned_count<S>(Plan::buffer_size(0)), nn::aligned_count<S>(Plan::buffer_size(1)),
                             nn::workspace_max(conv_workspace(std::make_index_sequence<static_cast<std::size_t>(layers)>{}),
                                               nn::workspace_sum(nn::aligned_count<S>(static_cast<std::size_t>(tokens), out_channels),
                                                                 nn::linear_workspace_size<S, out_channels, d_model>(tokens))));
  }

  // grid (C, X, Y) -> out (T, d_model). A non-finite grid value is refused by channel and cell.
  Status forward(Span<const S> grid, Span<S> out, Workspace<S>& ws) const noexcept {
    VDT_TRY(detail::check_grid_size(grid.size(), channels, nx, ny, "BfcConv"));
    VDT_TRY(check_extents(out.size(), tokens, d_model, "BfcConv tokens"));
    VDT_TRY(detail::find_non_finite(grid.data(), 0, channels, nx, ny, 0, nx, 0, ny, "BfcConv"));
    ScopedMark<S> scope(ws);
    Span<S> buffers[2];
    VDT_TRY(ws.take(Plan::buffer_size(0), buffers[0], "BfcConv stage outputs"));
    VDT_TRY(ws.take(Plan::buffer_size(1), buffers[1], "BfcConv stage outputs"));
    VDT_TRY(run_stages(grid, buffers, ws, std::make_index_sequence<static_cast<std::size_t>(layers)>{}));
    const Span<S> last = buffers[(layers - 1) % 2];
    Span<S> rows;
    VDT_TRY(ws.take(static_cast<std::size_t>(tokens), out_channels, rows, "BfcConv tokens"));
    detail::transpose_to_tokens(last.data(), static_cast<std::size_t>(out_channels), static_cast<std::size_t>(tokens),
                                rows.data());
    return proj.forward(Span<const S>(rows), static_cast<std::size_t>(tokens), out, ws);
  }

 private:
  template <class F, std::size_t... I>
  Status visit_stages(F& f, std::index_sequence<I...>) noexcept {
    Status s;
    const auto one = [&](auto& stage, std::size_t i) {
      char prefix[24] = "layers.";
      std::size_t n = 7;
      if (i >= 10) prefix[n++] = static_cast<char>('0' + i / 10 % 10);
      prefix[n++] = static_cast<char>('0' + i % 10);
      prefix[n++] = '.';
      prefix[n] = '\0';
      s = stage.visit_weights(nn::prefixed(f, std::string_view(prefix, n)));
      if (!s.is_ok()) s = Status(s.code(), "BfcConv layers.", i, ": ", s.message());
      return s.is_ok();
    };
    (void)(one(std::get<I>(stages), I) && ...);
    return s;
  }
  template <std::size_t... I>
  Status fold_stages(std::index_sequence<I...>) noexcept {
    Status s;
    const auto one = [&](auto& stage, std::size_t i) {
      s = stage.fold();
      if (!s.is_ok()) s = Status(s.code(), "BfcConv layers.", i, ": ", s.message());
      return s.is_ok();
    };
    (void)(one(std::get<I>(stages), I) && ...);
    return s;
  }
  template <std::size_t... I>
  static constexpr std::size_t conv_workspace(std::index_sequence<I...>) noexcept {
    std::size_t most = 0;
    // Stage I reads the map of extent(nx, I) x extent(ny, I).
    ((most = nn::workspace_max(most, decltype(std::tuple_element_t<I, Stages>::folded)::workspace_size(
                                         Plan::extent(nx, static_cast<int>(I)), Plan::extent(ny, static_cast<int>(I)),
                                         Config::stride, Config::padding, 1))),
     ...);
    return most;
  }
  template <std::size_t... I>
  Status run_stages(Span<const S> grid, Span<S> (&buffers)[2], Workspace<S>& ws, std::index_sequence<I...>) const noexcept {
    Status s;
    const auto one = [&](const auto& stage, int i) {
      const int h = Plan::extent(nx, i), w = Plan::extent(ny, i);
      const Span<const S> in = i == 0 ? grid : Span<const S>(buffers[(i - 1) % 2].data(), Plan::map_size(i - 1));
      const Span<S> o(buffers[i % 2].data(), Plan::map_size(i));
      s = stage.folded.forward(in, h, w, o, ws);
      if (s.is_ok()) nn::activate(nn::Activation::relu, o);
      return s.is_ok();
    };
    (void)(one(std::get<I>(stages), static_cast<int>(I)) && ...);
    return s;
  }
};

}  // namespace vdt::bev
