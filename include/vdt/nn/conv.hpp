// vdt/nn/conv.hpp - Conv2d (stride, padding, dilation), BatchNorm folded into it, average / max /
// adaptive-average pooling and bilinear resizing: enough for BEV feature compression and an
// LSS-style BevEncode. Feature maps are one batch item, channel-first [C x H x W] (torch's NCHW
// without the N), row-major.
//   Conv2d       im2col into the workspace, then one GEMM: y [Cout x HoWo] = W [Cout x Cin K K] col
//   fold_batchnorm  w' = w g / sqrt(var + eps), b' = (b - mean) g / sqrt(var + eps) + beta, so an
//                eval-mode Conv2d -> BatchNorm2d pair runs as one convolution
//   pooling      torch's index formulas (count_include_pad for average pooling, -inf padding for
//                max pooling, floor/ceil windows for adaptive pooling)
//   upsample_bilinear  torch's source-index rule for align_corners true and false
#pragma once

#include <cmath>
#include <cstddef>
#include <algorithm>
#include <limits>

#include <Eigen/Core>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// Output extent of a convolution or pooling window along one axis (floor mode).
constexpr int conv_out_size(int in, int kernel, int stride, int padding, int dilation = 1) noexcept {
  return (in + 2 * padding - dilation * (kernel - 1) - 1) / stride + 1;
}

inline Status check_window(int in_h, int in_w, int kernel, int stride, int padding, int dilation) noexcept {
  if (kernel < 1 || stride < 1 || padding < 0 || dilation < 1) {
    return Status(Errc::invalid_argument, "window: kernel ", kernel, ", stride ", stride, ", padding ", padding,
                  ", dilation ", dilation, " (kernel, stride, dilation >= 1, padding >= 0)");
  }
  if (conv_out_size(in_h, kernel, stride, padding, dilation) < 1 ||
      conv_out_size(in_w, kernel, stride, padding, dilation) < 1) {
    return Status(Errc::invalid_argument, "window: a ", in_h, " x ", in_w, " input has no output for kernel ", kernel);
  }
  return {};
}

template <class S, int Cin, int Cout, int K, bool HasBias = true>
struct Conv2d {
  static_assert(Cin > 0 && Cout > 0 && K > 0, "Conv2d<S, Cin, Cout, K>: the extents are positive");
  Params<S, static_cast<std::size_t>(Cout) * Cin * K * K> weight;  // [Cout x Cin x K x K]
  Params<S, Cout> bias;
  int stride = 1, padding = 0, dilation = 1;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", weight.data(), shape_of(Cout, Cin, K, K)));
    if constexpr (HasBias) VDT_TRY(f("bias", bias.data(), shape_of(Cout)));
    return {};
  }
  int out_h(int h) const noexcept { return conv_out_size(h, K, stride, padding, dilation); }
  int out_w(int w) const noexcept { return conv_out_size(w, K, stride, padding, dilation); }
  std::size_t workspace_size(int h, int w) const noexcept {
    return aligned_count<S>(static_cast<std::size_t>(Cin * K * K) * static_cast<std::size_t>(out_h(h) * out_w(w))) +
           gemm_workspace_size<S>();
  }

  // x [Cin x h x w] -> y [Cout x out_h(h) x out_w(w)].
  Status forward(Span<const S> x, int h, int w, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_window(h, w, K, stride, padding, dilation));
    VDT_TRY(check_extents(x.size(), static_cast<std::size_t>(Cin), static_cast<std::size_t>(h * w), "Conv2d input"));
    const int ho = out_h(h), wo = out_w(w);
    const auto n = static_cast<std::size_t>(ho * wo);
    VDT_TRY(check_extents(y.size(), static_cast<std::size_t>(Cout), n, "Conv2d output"));
    ScopedMark<S> scope(ws);
    Span<S> col;
    VDT_TRY(ws.take(static_cast<std::size_t>(Cin * K * K) * n, col, "Conv2d im2col"));
    // im2col: row (c, ky, kx) holds input pixel (oy s - p + ky d, ox s - p + kx d) for every
    // output pixel, zero outside the image. The valid ox range is computed once per row.
    for (int c = 0; c < Cin; ++c) {
      for (int ky = 0; ky < K; ++ky) {
        for (int kx = 0; kx < K; ++kx) {
          S* row = col.data() + static_cast<std::size_t>((c * K + ky) * K + kx) * n;
          const int shift = kx * dilation - padding;  // ix = ox * stride + shift
          const int ox_begin = shift >= 0 ? 0 : std::min(wo, (-shift + stride - 1) / stride);
          const int ox_end = std::max(ox_begin, std::min(wo, (w - 1 - shift) / stride + 1));
          for (int oy = 0; oy < ho; ++oy) {
            S* out = row + oy * wo;
            const int iy = oy * stride - padding + ky * dilation;
            if (iy < 0 || iy >= h) {
              std::fill(out, out + wo, S(0));
              continue;
            }
            const S* in = x.data() + static_cast<std::size_t>((c * h + iy) * w);
            std::fill(out, out + ox_begin, S(0));
            for (int ox = ox_begin; ox < ox_end; ++ox) out[ox] = in[ox * stride + shift];
            std::fill(out + ox_end, out + wo, S(0));
          }
        }
      }
    }
    VDT_TRY(gemm<S>(Cout, static_cast<Eigen::Index>(n), Cin * K * K, weight.data(), Cin * K * K, col.data(),
                    static_cast<Eigen::Index>(n), Op::none, y.data(), static_cast<Eigen::Index>(n), false, ws));
    if constexpr (HasBias) {
      for (int o = 0; o < Cout; ++o) {
        S* yo = y.data() + static_cast<std::size_t>(o) * n;
        for (std::size_t i = 0; i < n; ++i) yo[i] += bias[static_cast<std::size_t>(o)];
      }
    }
    return {};
  }
};

// torch.nn.BatchNorm2d's inference state.
template <class S, int C>
struct BatchNorm2d {
  Params<S, C> weight = Params<S, C>::filled(S(1));
  Params<S, C> bias;
  Params<S, C> running_mean;
  Params<S, C> running_var = Params<S, C>::filled(S(1));
  S eps = S(1e-5);
  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", weight.data(), shape_of(C)));
    VDT_TRY(f("bias", bias.data(), shape_of(C)));
    VDT_TRY(f("running_mean", running_mean.data(), shape_of(C)));
    return f("running_var", running_var.data(), shape_of(C));
  }
};

// Folds an eval-mode BatchNorm2d that follows `conv` into it (the conv needs a bias).
template <class S, int Cin, int Cout, int K>
Status fold_batchnorm(Conv2d<S, Cin, Cout, K, true>& conv, const BatchNorm2d<S, Cout>& bn) noexcept {
  constexpr std::size_t per_out = static_cast<std::size_t>(Cin) * K * K;
  for (std::size_t o = 0; o < static_cast<std::size_t>(Cout); ++o) {
    if (!(bn.running_var[o] + bn.eps > S(0))) {
      return Status(Errc::invalid_argument, "BatchNorm2d running_var[", o, "] + eps is not positive");
    }
    const S g = bn.weight[o] / std::sqrt(bn.running_var[o] + bn.eps);
    for (std::size_t i = 0; i < per_out; ++i) conv.weight[o * per_out + i] *= g;
    conv.bias[o] = (conv.bias[o] - bn.running_mean[o]) * g + bn.bias[o];
  }
  return {};
}

struct Pool2dOptions {
  int kernel = 2, stride = 2, padding = 0;
  bool count_include_pad = true;  // average pooling: torch's default
};

template <class S>
Status avg_pool2d(Span<const S> x, int c, int h, int w, Span<S> y, const Pool2dOptions& o = {}) noexcept {
  VDT_TRY(check_window(h, w, o.kernel, o.stride, o.padding, 1));
  if (o.padding * 2 > o.kernel) return Status(Errc::invalid_argument, "pad should be at most half of the kernel");
  VDT_TRY(check_extents(x.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(h * w), "avg_pool2d input"));
  const int ho = conv_out_size(h, o.kernel, o.stride, o.padding), wo = conv_out_size(w, o.kernel, o.stride, o.padding);
  VDT_TRY(check_extents(y.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(ho * wo), "avg_pool2d output"));
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      for (int ox = 0; ox < wo; ++ox) {
        const int y0 = oy * o.stride - o.padding, x0 = ox * o.stride - o.padding;
        const int y1 = std::min(y0 + o.kernel, h + o.padding), x1 = std::min(x0 + o.kernel, w + o.padding);
        const int pool = (y1 - y0) * (x1 - x0);  // with the padding, as torch counts it
        S sum = 0;
        int count = 0;
        for (int iy = std::max(y0, 0); iy < std::min(y1, h); ++iy) {
          for (int ix = std::max(x0, 0); ix < std::min(x1, w); ++ix) {
            sum += x[static_cast<std::size_t>((ch * h + iy) * w + ix)];
            ++count;
          }
        }
        y[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] = sum / static_cast<S>(o.count_include_pad ? pool : count);
      }
    }
  }
  return {};
}

template <class S>
Status max_pool2d(Span<const S> x, int c, int h, int w, Span<S> y, const Pool2dOptions& o = {}) noexcept {
  VDT_TRY(check_window(h, w, o.kernel, o.stride, o.padding, 1));
  if (o.padding * 2 > o.kernel) return Status(Errc::invalid_argument, "pad should be at most half of the kernel");
  VDT_TRY(check_extents(x.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(h * w), "max_pool2d input"));
  const int ho = conv_out_size(h, o.kernel, o.stride, o.padding), wo = conv_out_size(w, o.kernel, o.stride, o.padding);
  VDT_TRY(check_extents(y.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(ho * wo), "max_pool2d output"));
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      for (int ox = 0; ox < wo; ++ox) {
        const int y0 = oy * o.stride - o.padding, x0 = ox * o.stride - o.padding;
        S best = -std::numeric_limits<S>::infinity();
        for (int iy = std::max(y0, 0); iy < std::min(y0 + o.kernel, h); ++iy) {
          for (int ix = std::max(x0, 0); ix < std::min(x0 + o.kernel, w); ++ix) {
            const S v = x[static_cast<std::size_t>((ch * h + iy) * w + ix)];
            best = v > best || std::isnan(v) ? v : best;  // torch propagates NaN
          }
        }
        y[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] = best;
      }
    }
  }
  return {};
}

// torch.nn.AdaptiveAvgPool2d((ho, wo)): window [floor(i h / ho), ceil((i + 1) h / ho)).
template <class S>
Status adaptive_avg_pool2d(Span<const S> x, int c, int h, int w, Span<S> y, int ho, int wo) noexcept {
  if (h < 1 || w < 1 || ho < 1 || wo < 1) return Status(Errc::invalid_argument, "adaptive_avg_pool2d: empty extents");
  VDT_TRY(check_extents(x.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(h * w), "adaptive_avg_pool2d input"));
  VDT_TRY(check_extents(y.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(ho * wo), "adaptive_avg_pool2d output"));
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      const int ys = oy * h / ho, ye = ((oy + 1) * h + ho - 1) / ho;
      for (int ox = 0; ox < wo; ++ox) {
        const int xs = ox * w / wo, xe = ((ox + 1) * w + wo - 1) / wo;
        S sum = 0;
        for (int iy = ys; iy < ye; ++iy) {
          for (int ix = xs; ix < xe; ++ix) sum += x[static_cast<std::size_t>((ch * h + iy) * w + ix)];
        }
        y[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] = sum / static_cast<S>((ye - ys) * (xe - xs));
      }
    }
  }
  return {};
}

namespace detail {
// torch's area_pixel_compute_source_index for linear modes.
template <class S>
S source_index(int dst, int in, int out, bool align_corners) noexcept {
  if (align_corners) {
    const S scale = out > 1 ? static_cast<S>(in - 1) / static_cast<S>(out - 1) : S(0);
    return scale * static_cast<S>(dst);
  }
  const S scale = static_cast<S>(in) / static_cast<S>(out);
  const S src = scale * (static_cast<S>(dst) + S(0.5)) - S(0.5);
  return src < S(0) ? S(0) : src;
}
}  // namespace detail

// F.interpolate(x, size=(ho, wo), mode="bilinear", align_corners=...).
template <class S>
Status upsample_bilinear(Span<const S> x, int c, int h, int w, Span<S> y, int ho, int wo, bool align_corners) noexcept {
  if (h < 1 || w < 1 || ho < 1 || wo < 1) return Status(Errc::invalid_argument, "upsample_bilinear: empty extents");
  VDT_TRY(check_extents(x.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(h * w), "upsample input"));
  VDT_TRY(check_extents(y.size(), static_cast<std::size_t>(c), static_cast<std::size_t>(ho * wo), "upsample output"));
  for (int oy = 0; oy < ho; ++oy) {
    const S sy = detail::source_index<S>(oy, h, ho, align_corners);
    const int y0 = static_cast<int>(sy), y1 = y0 + (y0 < h - 1 ? 1 : 0);
    const S ly1 = sy - static_cast<S>(y0), ly0 = S(1) - ly1;
    for (int ox = 0; ox < wo; ++ox) {
      const S sx = detail::source_index<S>(ox, w, wo, align_corners);
      const int x0 = static_cast<int>(sx), x1 = x0 + (x0 < w - 1 ? 1 : 0);
      const S lx1 = sx - static_cast<S>(x0), lx0 = S(1) - lx1;
      for (int ch = 0; ch < c; ++ch) {
        const S* p = x.data() + static_cast<std::size_t>(ch * h * w);
        y[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] =
            ly0 * (lx0 * p[y0 * w + x0] + lx1 * p[y0 * w + x1]) + ly1 * (lx0 * p[y1 * w + x0] + lx1 * p[y1 * w + x1]);
      }
    }
  }
  return {};
}

}  // namespace vdt::nn
