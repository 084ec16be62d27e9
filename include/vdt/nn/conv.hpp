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
// Pixel indices are int: every map (input, output, im2col row) holds at most INT_MAX elements,
// and padded extents fit an int; check_window and check_feature_map refuse the rest by name, so
// the index arithmetic inside cannot wrap.
#pragma once

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// Output extent of a convolution or pooling window along one axis (floor mode, as torch): 0 when
// the window does not fit or the parameters are invalid, computed in 64 bits so that no
// argument wraps it, and at most INT_MAX.
constexpr int conv_out_size(int in, int kernel, int stride, int padding, int dilation = 1) noexcept {
  if (kernel < 1 || stride < 1 || padding < 0 || dilation < 1) return 0;
  const long long span = static_cast<long long>(in) + 2LL * padding - static_cast<long long>(dilation) * (kernel - 1) - 1;
  if (span < 0) return 0;
  const long long out = span / stride + 1;
  return out > INT_MAX ? INT_MAX : static_cast<int>(out);
}

// The window's parameters, then the input extents (positive, padded extents that fit an int),
// then an output of at least one pixel: in that order, so the message names the root cause.
inline Status check_window(int in_h, int in_w, int kernel, int stride, int padding, int dilation) noexcept {
  if (kernel < 1 || stride < 1 || padding < 0 || dilation < 1) {
    return Status(Errc::invalid_argument, "window: kernel ", kernel, ", stride ", stride, ", padding ", padding,
                  ", dilation ", dilation, " (kernel, stride, dilation >= 1, padding >= 0)");
  }
  if (in_h < 1 || in_w < 1) {
    return Status(Errc::invalid_argument, "window: the input extents ", in_h, " x ", in_w, " must be positive");
  }
  if (static_cast<long long>(in_h) + 2LL * padding > INT_MAX || static_cast<long long>(in_w) + 2LL * padding > INT_MAX) {
    return Status(Errc::capacity_exceeded, "window: a ", in_h, " x ", in_w, " input padded by ", padding,
                  " exceeds INT_MAX pixels along an axis");
  }
  if (conv_out_size(in_h, kernel, stride, padding, dilation) < 1 ||
      conv_out_size(in_w, kernel, stride, padding, dilation) < 1) {
    return Status(Errc::invalid_argument, "window: a ", in_h, " x ", in_w, " input has no output for kernel ", kernel);
  }
  return {};
}

// A [c x h x w] map of `size` elements: positive extents, at most INT_MAX elements (pixel
// indices are int), then "Conv2d input has 100 elements, expected 16 x 20 x 24".
inline Status check_feature_map(std::size_t size, int c, int h, int w, const char* what) noexcept {
  if (c < 1 || h < 1 || w < 1) {
    return Status(Errc::invalid_argument, what, ": the extents ", c, " x ", h, " x ", w, " must be positive");
  }
  std::uint64_t n = 0;
  if (!checked_mul(static_cast<std::uint64_t>(c), static_cast<std::uint64_t>(h), n) ||
      !checked_mul(n, static_cast<std::uint64_t>(w), n) || n > static_cast<std::uint64_t>(INT_MAX)) {
    return Status(Errc::capacity_exceeded, what, ": ", c, " x ", h, " x ", w,
                  " exceeds INT_MAX elements (pixel indices are int)");
  }
  if (size == n) return {};
  return Status(Errc::shape_mismatch, what, " has ", size, " elements, expected ", c, " x ", h, " x ", w);
}

template <class S, int Cin, int Cout, int K, bool HasBias = true, class Storage = Owned>
struct Conv2d {
  static_assert(Cin > 0 && Cout > 0 && K > 0, "Conv2d<S, Cin, Cout, K>: the extents are positive");
  static_assert(static_cast<long long>(Cin) * K * K <= INT_MAX, "Conv2d<S, Cin, Cout, K>: Cin x K x K exceeds INT_MAX");
  using storage = Storage;
  ParamsOf<Storage, S, static_cast<std::size_t>(Cout) * Cin * K * K> weight;  // [Cout x Cin x K x K]
  ParamsOf<Storage, S, Cout> bias;
  int stride = 1, padding = 0, dilation = 1;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", slot_of(weight), shape_of(Cout, Cin, K, K)));
    if constexpr (HasBias) VDT_TRY(f("bias", slot_of(bias), shape_of(Cout)));
    return {};
  }
  int out_h(int h) const noexcept { return conv_out_size(h, K, stride, padding, dilation); }
  int out_w(int w) const noexcept { return conv_out_size(w, K, stride, padding, dilation); }
  // Saturates like every size helper (aligned_count).
  std::size_t workspace_size(int h, int w) const noexcept {
    const auto pixels = mul_sat(static_cast<std::size_t>(out_h(h)), static_cast<std::size_t>(out_w(w)));
    const auto depth = static_cast<std::size_t>(Cin) * K * K;
    // im2col, then the product [Cout x depth] x [depth x pixels] (exact: nn/gemm.hpp).
    return workspace_sum(aligned_count<S>(depth, pixels),
                         gemm_workspace_size<S>(static_cast<std::size_t>(Cout), pixels, depth));
  }

  // x [Cin x h x w] -> y [Cout x out_h(h) x out_w(w)].
  Status forward(Span<const S> x, int h, int w, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_window(h, w, K, stride, padding, dilation));
    VDT_TRY(check_feature_map(x.size(), Cin, h, w, "Conv2d input"));
    const int ho = out_h(h), wo = out_w(w);
    VDT_TRY(check_feature_map(y.size(), Cout, ho, wo, "Conv2d output"));
    const auto n = static_cast<std::size_t>(ho) * static_cast<std::size_t>(wo);
    ScopedMark<S> scope(ws);
    Span<S> col;
    VDT_TRY(ws.take(static_cast<std::size_t>(Cin) * K * K, n, col, "Conv2d im2col"));
    // im2col: row (c, ky, kx) holds input pixel (oy s - p + ky d, ox s - p + kx d) for every
    // output pixel, zero outside the image. The valid ox range is computed once per row.
    for (int c = 0; c < Cin; ++c) {
      for (int ky = 0; ky < K; ++ky) {
        for (int kx = 0; kx < K; ++kx) {
          S* row = col.data() + static_cast<std::size_t>((c * K + ky) * K + kx) * n;
          const int shift = kx * dilation - padding;  // ix = ox * stride + shift
          // In 64 bits: padding + stride may pass INT_MAX (a stride wider than the input).
          const int ox_begin =
              shift >= 0 ? 0
                         : static_cast<int>(std::min<long long>(wo, (-static_cast<long long>(shift) + stride - 1) / stride));
          // The last ox with ix <= w - 1, by floor division: a tap past the right edge has none
          // (C++'s truncation of a negative quotient would have read one pixel past the row).
          const long long last = static_cast<long long>(w) - 1 - shift;
          const int ox_end =
              last < 0 ? ox_begin : std::max(ox_begin, static_cast<int>(std::min<long long>(wo, last / stride + 1)));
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
template <class S, int C, class Storage = Owned>
struct BatchNorm2d {
  using storage = Storage;
  ParamsOf<Storage, S, C> weight = params_filled<Storage, S, C>(S(1));
  ParamsOf<Storage, S, C> bias;
  ParamsOf<Storage, S, C> running_mean;
  ParamsOf<Storage, S, C> running_var = params_filled<Storage, S, C>(S(1));
  S eps = S(1e-5);
  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", slot_of(weight), shape_of(C)));
    VDT_TRY(f("bias", slot_of(bias), shape_of(C)));
    VDT_TRY(f("running_mean", slot_of(running_mean), shape_of(C)));
    return f("running_var", slot_of(running_var), shape_of(C));
  }
};

// Folds an eval-mode BatchNorm2d that follows `conv` into it (the conv needs a bias, and owns its
// weights: folding writes them; the BatchNorm may be borrowed).
template <class S, int Cin, int Cout, int K, class BnStorage>
Status fold_batchnorm(Conv2d<S, Cin, Cout, K, true, Owned>& conv, const BatchNorm2d<S, Cout, BnStorage>& bn) noexcept {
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
  VDT_TRY(check_feature_map(x.size(), c, h, w, "avg_pool2d input"));
  const int ho = conv_out_size(h, o.kernel, o.stride, o.padding), wo = conv_out_size(w, o.kernel, o.stride, o.padding);
  VDT_TRY(check_feature_map(y.size(), c, ho, wo, "avg_pool2d output"));
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      for (int ox = 0; ox < wo; ++ox) {
        const int y0 = oy * o.stride - o.padding, x0 = ox * o.stride - o.padding;
        const int y1 = std::min(y0 + o.kernel, h + o.padding), x1 = std::min(x0 + o.kernel, w + o.padding);
        const long long pool = static_cast<long long>(y1 - y0) * (x1 - x0);  // with the padding, as torch counts it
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
  VDT_TRY(check_feature_map(x.size(), c, h, w, "max_pool2d input"));
  const int ho = conv_out_size(h, o.kernel, o.stride, o.padding), wo = conv_out_size(w, o.kernel, o.stride, o.padding);
  VDT_TRY(check_feature_map(y.size(), c, ho, wo, "max_pool2d output"));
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
  VDT_TRY(check_feature_map(x.size(), c, h, w, "adaptive_avg_pool2d input"));
  VDT_TRY(check_feature_map(y.size(), c, ho, wo, "adaptive_avg_pool2d output"));
  // The window bounds in 64 bits: (oy + 1) h passes INT_MAX for large maps.
  const auto start = [](int i, int in, int out) { return static_cast<int>(static_cast<long long>(i) * in / out); };
  const auto end = [](int i, int in, int out) {
    return static_cast<int>((static_cast<long long>(i + 1) * in + out - 1) / out);
  };
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      const int ys = start(oy, h, ho), ye = end(oy, h, ho);
      for (int ox = 0; ox < wo; ++ox) {
        const int xs = start(ox, w, wo), xe = end(ox, w, wo);
        S sum = 0;
        for (int iy = ys; iy < ye; ++iy) {
          for (int ix = xs; ix < xe; ++ix) sum += x[static_cast<std::size_t>((ch * h + iy) * w + ix)];
        }
        y[static_cast<std::size_t>((ch * ho + oy) * wo + ox)] =
            sum / static_cast<S>(static_cast<long long>(ye - ys) * (xe - xs));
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
  VDT_TRY(check_feature_map(x.size(), c, h, w, "upsample input"));
  VDT_TRY(check_feature_map(y.size(), c, ho, wo, "upsample output"));
  // floor(src), kept inside the map where rounding of a huge extent lands on its edge.
  const auto floor_in = [](S src, int in) { return src < static_cast<S>(in - 1) ? static_cast<int>(src) : in - 1; };
  for (int oy = 0; oy < ho; ++oy) {
    const S sy = detail::source_index<S>(oy, h, ho, align_corners);
    const int y0 = floor_in(sy, h), y1 = y0 + (y0 < h - 1 ? 1 : 0);
    const S ly1 = sy - static_cast<S>(y0), ly0 = S(1) - ly1;
    for (int ox = 0; ox < wo; ++ox) {
      const S sx = detail::source_index<S>(ox, w, wo, align_corners);
      const int x0 = floor_in(sx, w), x1 = x0 + (x0 < w - 1 ? 1 : 0);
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
