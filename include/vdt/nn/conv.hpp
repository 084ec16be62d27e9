// vdt/nn/conv.hpp - Conv2d (stride, padding, dilation), BatchNorm folded into it, average / max /
// adaptive-average pooling and bilinear resizing: enough for BEV feature compression and an
// LSS-style BevEncode. Feature maps are one batch item, channel-first [C x H x W] (torch's NCHW
// without the N), row-major.
//   Conv2d       a direct convolution on the weights in output-channel blocks (register tiles
//                that broadcast the input in place, no im2col), or y [Cout x HoWo] = W [Cout x
//                Cin K K] col, with col (im2col) built one band of output pixels at a time in the
//                workspace and multiplied by nn/gemm.hpp's register tiles (a 1x1 convolution
//                multiplies the input itself)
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
#include <cstring>
#include <limits>
#include <utility>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/packed.hpp"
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

namespace detail {

// The convolution as a product y [Cout x pixels] = W [Cout x depth] col [depth x pixels], with
// col (im2col) built one band of output pixels at a time into the workspace, so that a band is
// written once and read back from L2, never from memory (an image-sized im2col of a 64 x 200 x 200
// grid is 23 MB). Each band goes through the register-tile kernels of nn/gemm.hpp (gemm_small_nn:
// broadcasts of W against packets of col's rows), in depth blocks of kConvDepthBlock so that the
// two packets of columns a tile streams stay in L1 while every output-channel tile passes.
// A band's row stride is an odd number of cache lines: at a power-of-two stride the rows a tile
// reads share a few L1 sets and evict each other.
inline constexpr std::size_t kConvBandBytes = 512 * 1024;
// Output channels per pass over a depth block of the band: their weights (about 64 x
// kConvDepthBlock) stay in L1/L2 while the band's column blocks pass. A whole number of register
// tiles (60 with AVX2's 6-row tiles): 64 left a 4-row tile in every pass, about 2 % of BFC's forward.
inline constexpr int kConvRowBlock = 64 / kPackedRows * kPackedRows;

template <class S>
inline constexpr std::size_t conv_depth_block =
    static_cast<std::size_t>(16 * 1024) / (sizeof(S) * static_cast<std::size_t>(panel_columns<S>));

// Output pixels per band: a whole number of panel widths whose im2col fits kConvBandBytes (at
// least two: fewer reload every weight for too few pixels), or every pixel when they fit in one band.
template <class S>
constexpr std::size_t conv_band_pixels(std::size_t depth, std::size_t pixels) noexcept {
  const auto nr = static_cast<std::size_t>(panel_columns<S>);
  std::size_t band = kConvBandBytes / sizeof(S) / (depth == 0 ? 1 : depth) / nr * nr;
  band = band < 2 * nr ? 2 * nr : band;
  return pixels < band ? pixels : band;
}

// The band's row stride: its pixels rounded up to cache lines, made an odd number of lines.
template <class S>
constexpr std::size_t conv_band_stride(std::size_t band) noexcept {
  constexpr std::size_t line = 64 / sizeof(S);
  std::size_t lines = (band + line - 1) / line;
  lines += lines % 2 == 0 ? 1 : 0;
  return lines * line;
}

// The widest vector register of the target, in bytes: GCC lowers a vector type wider than the
// target's registers to narrow pieces (a 64-byte shuffle on AVX2 copied 6x slower than 32-byte ones).
#if defined(__AVX512F__)
inline constexpr int kVectorBytes = 64;
#elif defined(__AVX__)
inline constexpr int kVectorBytes = 32;
#else
inline constexpr int kVectorBytes = 16;
#endif

// Lanes 0, 2, .., 2 L - 2 (even) or 1, 3, .., 2 L - 1 (odd) of the concatenation of a and b,
// each of L lanes. On 32-byte registers in two steps, each a single instruction on AVX2: the
// even lanes of each 16-byte half of a, then of b (vshufps), then the 8-byte pieces in order
// (vpermpd); GCC turned the one-step form into two vpermd and a blend, 25 % slower.
#if defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12)  // __builtin_shufflevector: GCC 12+
// Lane i of the first step on 32-byte registers of L lanes: from the same 16-byte half (of H
// lanes), the even lanes of a, then those of b.
constexpr int half_even_lane(int i, int L) noexcept {
  const int H = L / 2, G = H / 2;
  return i % H < G ? i / H * H + 2 * (i % H) : L + i / H * H + 2 * (i % H - G);
}
template <int Odd, class V, std::size_t... I>
V parity_lanes(V a, V b, std::index_sequence<I...>) noexcept {
  constexpr int L = static_cast<int>(sizeof...(I));
  if constexpr (sizeof(V) == 32) {
    typedef std::uint64_t Q __attribute__((vector_size(32)));
    const Q t = (Q)__builtin_shufflevector(a, b, (half_even_lane(static_cast<int>(I), L) + Odd)...);
    return (V)__builtin_shufflevector(t, t, 0, 2, 1, 3);
  } else {
    return __builtin_shufflevector(a, b, (static_cast<int>(2 * I) + Odd)...);
  }
}
#endif

// dst[i] = src[i * Stride] for i < n, Stride 1 or 2 (the BEV encoders'): a register at a time
// (with clang or GCC 12+; two loads and the even lanes at stride 2), the last register
// overlapping its predecessor, so a row of n > L values takes no scalar steps. Every load stays
// inside src[0 .. Stride (n - 1)]: at stride 2 the last register is the odd lanes of the pair
// that starts one element earlier.
template <int Stride, class S>
void copy_stride(const S* src, S* dst, int n) noexcept {
  static_assert(Stride == 1 || Stride == 2, "copy_stride: stride 1 or 2");
  int i = 0;
#if defined(__clang__) || (defined(__GNUC__) && __GNUC__ >= 12)
  if constexpr (sizeof(S) == 4 || sizeof(S) == 8) {
    constexpr int L = kVectorBytes / static_cast<int>(sizeof(S));
    typedef S V __attribute__((vector_size(kVectorBytes)));
    const auto lanes = [](const S* p, auto odd) {
      V a;
      std::memcpy(&a, p, sizeof(V));
      if constexpr (Stride == 1) {
        return a;
      } else {
        V b;
        std::memcpy(&b, p + L, sizeof(V));
        return parity_lanes<decltype(odd)::value>(a, b, std::make_index_sequence<static_cast<std::size_t>(L)>{});
      }
    };
    if (n > L) {
      for (; i + L < n; i += L) {
        const V v = lanes(src + Stride * i, std::integral_constant<int, 0>{});
        std::memcpy(dst + i, &v, sizeof(V));
      }
      const V v = lanes(src + Stride * (n - L) - (Stride - 1), std::integral_constant<int, Stride - 1>{});
      std::memcpy(dst + n - L, &v, sizeof(V));
      return;
    }
  }
#endif
  for (; i < n; ++i) dst[i] = src[static_cast<std::ptrdiff_t>(i) * Stride];
}

// The input rows that output pixels [first, first + count) read, as [lo, hi) (empty: lo == hi).
struct RowSpan {
  int lo, hi;
};
inline RowSpan conv_input_rows(int h, int k, int stride, int padding, int dilation, int wo, std::size_t first,
                               std::size_t count) noexcept {
  if (count == 0) return {0, 0};
  const auto oy_a = static_cast<long long>(first / static_cast<std::size_t>(wo));
  const auto oy_b = static_cast<long long>((first + count - 1) / static_cast<std::size_t>(wo));
  const long long lo = std::max(0LL, oy_a * stride - padding);
  const long long hi = std::min<long long>(h, oy_b * stride - padding + static_cast<long long>(k - 1) * dilation + 1);
  return lo < hi ? RowSpan{static_cast<int>(lo), static_cast<int>(hi)} : RowSpan{0, 0};
}

// Rows [lo, hi) of each of `channels` planes (the input's next rows), prefetched a share of the
// lines per step(), `steps` steps in all. The bands of the im2col path read each of Cin channels
// in short runs, more streams than the hardware prefetchers follow: one channel per step. The
// direct convolution spreads them over the tiles of a row instead, a few lines each, since a
// burst of a whole channel's lines stalls on the misses (BFC's stage 1, 10 MB of input, ran
// 10 % faster).
template <class S>
class RowPrefetch {
 public:
  RowPrefetch(const S* x, std::ptrdiff_t plane, int channels, int w, RowSpan rows, std::ptrdiff_t steps) noexcept
      : x_(reinterpret_cast<const char*>(x)),
        at_(static_cast<std::ptrdiff_t>(rows.lo) * w * static_cast<std::ptrdiff_t>(sizeof(S))),
        plane_(plane * static_cast<std::ptrdiff_t>(sizeof(S))),
        bytes_(static_cast<std::ptrdiff_t>(rows.hi - rows.lo) * w * static_cast<std::ptrdiff_t>(sizeof(S))),
        lines_(bytes_ > 0 ? bytes_ / 64 + 1 : 0),  // the last one clamped to the span's end
        left_(lines_ * channels),
        per_step_(steps > 0 ? (left_ + steps - 1) / steps : left_) {}
  void step() noexcept {
#if defined(__GNUC__)
    for (std::ptrdiff_t k = 0; k < per_step_ && left_ > 0; ++k, --left_) {
      __builtin_prefetch(x_ + at_ + std::min(line_ * 64, bytes_ - 1));
      if (++line_ == lines_) {
        line_ = 0;
        at_ += plane_;  // an offset: past the last channel it is never added to x_
      }
    }
#endif
  }

 private:
  const char* x_;
  std::ptrdiff_t at_, plane_, bytes_, lines_, left_, per_step_, line_ = 0;
};

// Output pixels [first, first + count) row by row: f(oy, ox0, ox1, j) for the pixels ox0 .. ox1 - 1
// of output row oy, which are band columns j ..
template <class F>
void for_each_row_segment(std::size_t first, std::size_t count, int wo, F&& f) noexcept {
  int oy = static_cast<int>(first / static_cast<std::size_t>(wo));
  int ox0 = static_cast<int>(first % static_cast<std::size_t>(wo));
  for (std::size_t j = 0; j < count; ++oy, ox0 = 0) {
    const int ox1 = static_cast<int>(std::min<std::size_t>(static_cast<std::size_t>(wo), static_cast<std::size_t>(ox0) + (count - j)));
    f(oy, ox0, ox1, j);
    j += static_cast<std::size_t>(ox1 - ox0);
  }
}

// Rows (c, ky, kx) of im2col for the output pixels [first, first + count) of a [cin x h x w]
// input: band[row * ld + j] holds input pixel (oy s - p + ky d, ox s - p + kx d) of output pixel
// first + j = oy wo + ox, zero outside the image. The valid ox range is computed once per row.
// The input rows of the next band (`next`) are prefetched channel by channel.
template <class S>
void im2col_band(const S* x, int cin, int h, int w, int k, int stride, int padding, int dilation, int wo,
                 std::size_t first, std::size_t count, S* band, std::size_t ld, RowSpan next) noexcept {
  RowPrefetch<S> ahead(x, static_cast<std::ptrdiff_t>(h) * w, cin, w, next, cin);
  for (int c = 0; c < cin; ++c) {
    ahead.step();
    for (int ky = 0; ky < k; ++ky) {
      for (int kx = 0; kx < k; ++kx) {
        S* row = band + static_cast<std::size_t>((c * k + ky) * k + kx) * ld;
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
        for_each_row_segment(first, count, wo, [&](int oy, int ox0, int ox1, std::size_t j) {
          S* seg = row + j;  // band column j holds ox0
          const int iy = oy * stride - padding + ky * dilation;
          if (iy < 0 || iy >= h) {
            std::fill(seg, seg + (ox1 - ox0), S(0));
            return;
          }
          const S* in = x + static_cast<std::size_t>((c * h + iy) * w);
          // The padding: a pixel or two at a row's ends, stored one by one (a call to memset
          // for each cost more than the copy between them).
          const int a = std::clamp(ox_begin, ox0, ox1), b = std::clamp(ox_end, a, ox1);
          for (int o = ox0; o < a; ++o) seg[o - ox0] = S(0);
          if (b > a) {
            if (stride == 1) {
              copy_stride<1>(in + a + shift, seg + (a - ox0), b - a);
            } else if (stride == 2) {
              copy_stride<2>(in + 2 * a + shift, seg + (a - ox0), b - a);
            } else {
              for (int o = a; o < b; ++o) seg[o - ox0] = in[static_cast<std::ptrdiff_t>(o) * stride + shift];
            }
          }
          for (int o = b; o < ox1; ++o) seg[o - ox0] = S(0);
        });
      }
    }
  }
}

// ---- the direct convolution -------------------------------------------------------------------
// With packed weights (nn/packed.hpp's PackedConvWeights) a convolution needs no im2col: each
// output row, each block of panel_width output channels, runs register tiles of kPackedRows
// pixels (detail::conv_tile) that broadcast the input in place and accumulate onto one row of
// sums, which are then transposed into y. Input channels go in passes of about kConvDirectTaps
// taps, so that a pass's weights (4.6 KB for 3 x 3 floats) stay in L1 while the row's tiles pass.
// 8 channels x 9 taps measured fastest at BFC's shapes (16 x 9 was 0-8 % slower, 32 x 9 up to 20 %).
inline constexpr int kConvDirectTaps = 72;
// Which convolutions take the direct path, as measured against the im2col product (AVX2, one
// thread): kernels wider than 1 (a 1 x 1 convolution has one tap per channel, and its im2col is a
// plain copy: 0.9x) whose weights fit in 1.25 MB (each output row streams every weight once:
// 256 -> 256 channels, 3 x 3 at 50 x 50, 2.4 MB of weights, ran 0.8x).
inline constexpr std::size_t kConvDirectWeightBytes = 1280 * 1024;
template <class S>
constexpr bool conv_runs_direct(int cout, std::size_t depth, int k) noexcept {
  return k > 1 && static_cast<std::size_t>(cout) * depth * sizeof(S) <= kConvDirectWeightBytes;
}

// The tiles of an output row: ceil(wo / MR) tiles of even width (base + 1 pixels for the first
// `extra`, base for the rest), since a tile much narrower than MR has too few accumulators to
// hide the FMA latency (BFC's stage 3 is 25 pixels wide: 6 + 6 + 6 + 6 + 1 ran 12 % slower than
// 5 x 5). Tiles [left_tiles, right_tile) read the input in place: every tap falls inside it.
// The others touch the padding and read a zero-padded copy of their input columns (a strip,
// built once per output row): pixels [0, left) and [right, wo).
struct DirectColumns {
  int tiles, base, extra, left_tiles, right_tile, left, right;
  int start(int t) const noexcept { return t * base + std::min(t, extra); }
  int width(int t) const noexcept { return base + (t < extra ? 1 : 0); }
};
inline DirectColumns direct_columns(int w, int wo, int k, int stride, int padding, int dilation, int mr) noexcept {
  DirectColumns c{};
  if (wo < 1) return c;  // no output (workspace_size of a window that does not fit)
  c.tiles = (wo + mr - 1) / mr;
  c.base = wo / c.tiles;
  c.extra = wo - c.base * c.tiles;
  // [first, end): the pixels whose taps all fall inside the input.
  const long long first = std::min<long long>(wo, (static_cast<long long>(padding) + stride - 1) / stride);
  const long long last = static_cast<long long>(w) - 1 - static_cast<long long>(k - 1) * dilation + padding;
  const long long end = last < 0 ? first : std::max(first, std::min<long long>(wo, last / stride + 1));
  c.left_tiles = 0;
  while (c.left_tiles < c.tiles && c.start(c.left_tiles) < first) ++c.left_tiles;
  c.right_tile = c.tiles;
  while (c.right_tile > c.left_tiles && c.start(c.right_tile - 1) + c.width(c.right_tile - 1) > end) --c.right_tile;
  c.left = c.start(c.left_tiles);
  c.right = c.start(c.right_tile);
  return c;
}
// Input columns of a strip of `pixels` output pixels (0 for none).
inline std::size_t strip_columns(int pixels, int k, int stride, int dilation) noexcept {
  if (pixels <= 0) return 0;
  return static_cast<std::size_t>(pixels - 1) * static_cast<std::size_t>(stride) +
         static_cast<std::size_t>(k - 1) * static_cast<std::size_t>(dilation) + 1;
}
// Scalars of the direct path's scratch: one row of sums [wo x panel_width], then both strips
// [cin x k x columns].
template <class S>
constexpr std::size_t direct_scratch_size(int cin, int k, int w, int wo, int stride, int padding, int dilation) noexcept {
  const DirectColumns c = direct_columns(w, wo, k, stride, padding, dilation, kPackedRows);
  const std::size_t columns =
      strip_columns(c.left, k, stride, dilation) + strip_columns(wo - c.right, k, stride, dilation);
  return add_sat(mul_sat(static_cast<std::size_t>(wo), static_cast<std::size_t>(panel_width<S>)),
                 mul_sat(mul_sat(static_cast<std::size_t>(cin), static_cast<std::size_t>(k)), columns));
}

// The tile of exactly `pixels` (1 to MR) pixels.
template <class S, int MR, int K, int Stride, int Dilation>
void conv_tile_tail(int pixels, const S* in, std::ptrdiff_t plane, std::ptrdiff_t row_step, std::ptrdiff_t stride,
                    std::ptrdiff_t dilation, int channels, int ky0, int ky1, const S* w, S* acc) noexcept {
  if constexpr (MR > 0) {
    if (pixels == MR) {
      return conv_tile<S, MR, K, Stride, Dilation>(in, plane, row_step, stride, dilation, channels, ky0, ky1, w, acc);
    }
    conv_tile_tail<S, MR - 1, K, Stride, Dilation>(pixels, in, plane, row_step, stride, dilation, channels, ky0, ky1, w, acc);
  }
}

}  // namespace detail

template <class S, int Cin, int Cout, int K, bool HasBias = true, class Storage = Owned>
struct Conv2d {
  static_assert(Cin > 0 && Cout > 0 && K > 0, "Conv2d<S, Cin, Cout, K>: the extents are positive");
  static_assert(static_cast<long long>(Cin) * K * K <= INT_MAX, "Conv2d<S, Cin, Cout, K>: Cin x K x K exceeds INT_MAX");
  using storage = Storage;
  static constexpr int in_channels = Cin;
  static constexpr int out_channels = Cout;
  static constexpr int kernel_size = K;
  static constexpr bool has_bias = HasBias;
  static constexpr std::size_t depth = static_cast<std::size_t>(Cin) * K * K;  // im2col rows
  ParamsOf<Storage, S, static_cast<std::size_t>(Cout) * Cin * K * K> weight;  // [Cout x Cin x K x K]
  ParamsOf<Storage, S, Cout> bias;
  // Owned: `weight` again in output-channel blocks, for the direct convolution; visit_weights (and
  // so io::bind) and fold_batchnorm rebuild it. After writing `weight` directly, call pack():
  // unpacked, the forward runs the im2col product, equally right and slower.
  PackedConvWeights<S, Cout, depth, Storage, detail::conv_runs_direct<S>(Cout, depth, K)> packed;
  int stride = 1, padding = 0, dilation = 1;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", slot_of(weight), shape_of(Cout, Cin, K, K)));
    pack();
    if constexpr (HasBias) VDT_TRY(f("bias", slot_of(bias), shape_of(Cout)));
    return {};
  }
  void pack() noexcept { packed.pack(weight.data()); }
  int out_h(int h) const noexcept { return conv_out_size(h, K, stride, padding, dilation); }
  int out_w(int w) const noexcept { return conv_out_size(w, K, stride, padding, dilation); }
  // A 1x1 convolution without stride or padding is already a product: the input is its im2col
  // matrix (unless its row stride is a multiple of 1 KB, which the band's copy avoids).
  static constexpr bool reads_input_directly(int h, int w, int stride_, int padding_) noexcept {
    const auto pixels = static_cast<std::size_t>(h) * static_cast<std::size_t>(w);
    return K == 1 && stride_ == 1 && padding_ == 0 && pixels * sizeof(S) % 1024 != 0;
  }
  // One piece of scratch, for either path: an im2col band, or the direct path's row of sums and
  // strips (the products pack nothing).
  static constexpr std::size_t scratch_size(int h, int w, int stride_, int padding_, int dilation_) noexcept {
    const int ho = conv_out_size(h, K, stride_, padding_, dilation_), wo = conv_out_size(w, K, stride_, padding_, dilation_);
    const auto pixels = mul_sat(static_cast<std::size_t>(ho), static_cast<std::size_t>(wo));
    const std::size_t band = detail::conv_band_pixels<S>(depth, pixels);
    const std::size_t col = mul_sat(depth, detail::conv_band_stride<S>(band));
    if constexpr (decltype(packed)::blocks == 0) {
      return col;
    } else {
      return std::max(col, detail::direct_scratch_size<S>(Cin, K, w, wo, stride_, padding_, dilation_));
    }
  }
  // Exact for either path, for any window: what a stack of convolutions sizes at compile time.
  // Saturates like every size helper.
  static constexpr std::size_t workspace_size(int h, int w, int stride_, int padding_, int dilation_) noexcept {
    if (reads_input_directly(h, w, stride_, padding_)) return workspace_slack<S>();
    return workspace_sum(aligned_count<S>(scratch_size(h, w, stride_, padding_, dilation_)), workspace_slack<S>());
  }
  std::size_t workspace_size(int h, int w) const noexcept { return workspace_size(h, w, stride, padding, dilation); }

  // x [Cin x h x w] -> y [Cout x out_h(h) x out_w(w)].
  Status forward(Span<const S> x, int h, int w, Span<S> y, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_window(h, w, K, stride, padding, dilation));
    VDT_TRY(check_feature_map(x.size(), Cin, h, w, "Conv2d input"));
    const int ho = out_h(h), wo = out_w(w);
    VDT_TRY(check_feature_map(y.size(), Cout, ho, wo, "Conv2d output"));
    const auto n = static_cast<std::size_t>(ho) * static_cast<std::size_t>(wo);
    const bool direct = reads_input_directly(h, w, stride, padding);
    const std::size_t band = direct ? n : detail::conv_band_pixels<S>(depth, n);
    const std::size_t ld = direct ? n : detail::conv_band_stride<S>(band);
    ScopedMark<S> scope(ws);
    Span<S> col;
    if (!direct) VDT_TRY(ws.take(scratch_size(h, w, stride, padding, dilation), col, "Conv2d scratch"));
    if (const S* blocks = packed.blocks_or_null(); blocks != nullptr && !direct) {
      forward_direct(x.data(), h, w, ho, wo, blocks, y.data(), col.data());
      return {};
    }
    const auto ldy = static_cast<Eigen::Index>(n);
    for (std::size_t first = 0; first < n; first += band) {
      const std::size_t count = std::min(band, n - first);
      const S* b = x.data() + first;
      if (!direct) {
        const std::size_t next = first + count;
        detail::im2col_band(x.data(), Cin, h, w, K, stride, padding, dilation, wo, first, count, col.data(), ld,
                            detail::conv_input_rows(h, K, stride, padding, dilation, wo, next,
                                                    std::min(band, n - next)));
        b = col.data();
      }
      // The band's outputs start at the bias; every depth block accumulates onto them.
      for (int o = 0; o < Cout; ++o) {
        S* yo = y.data() + static_cast<std::size_t>(o) * n + first;
        std::fill(yo, yo + count, HasBias ? bias[static_cast<std::size_t>(o)] : S(0));
      }
      for (std::size_t p = 0; p < depth; p += detail::conv_depth_block<S>) {
        const std::size_t kc = std::min(detail::conv_depth_block<S>, depth - p);
        for (int o = 0; o < Cout; o += detail::kConvRowBlock) {
          detail::gemm_small_nn<S>(std::min(detail::kConvRowBlock, Cout - o), static_cast<Eigen::Index>(count), static_cast<Eigen::Index>(kc),
                                   weight.data() + static_cast<std::size_t>(o) * depth + p,
                                   static_cast<Eigen::Index>(depth), b + p * ld, static_cast<Eigen::Index>(ld),
                                   y.data() + static_cast<std::size_t>(o) * n + first, ldy, true);
        }
      }
    }
    return {};
  }

 private:
  // The direct convolution (see detail::kConvDirectTaps) on the packed blocks.
  // Strides 1 and 2 without dilation (nearly every convolution) get tiles with constant offsets.
  void forward_direct(const S* x, int h, int w, int ho, int wo, const S* blocks, S* y, S* scratch) const noexcept {
    if (dilation == 1 && stride == 2) return forward_direct<2, 1>(x, h, w, ho, wo, blocks, y, scratch);
    if (dilation == 1 && stride == 1) return forward_direct<1, 1>(x, h, w, ho, wo, blocks, y, scratch);
    forward_direct<0, 0>(x, h, w, ho, wo, blocks, y, scratch);
  }
  template <int Stride, int Dilation>
  void forward_direct(const S* x, int h, int w, int ho, int wo, const S* blocks, S* y, S* scratch) const noexcept {
    constexpr int NB = panel_width<S>, MR = detail::kPackedRows, KK = K * K;
    constexpr int pass = detail::kConvDirectTaps / KK > 1 ? detail::kConvDirectTaps / KK : 1;  // channels per pass
    const detail::DirectColumns split = detail::direct_columns(w, wo, K, stride, padding, dilation, MR);
    const auto lcols = static_cast<std::ptrdiff_t>(detail::strip_columns(split.left, K, stride, dilation));
    const auto rcols = static_cast<std::ptrdiff_t>(detail::strip_columns(wo - split.right, K, stride, dilation));
    S* acc = scratch;  // [wo x NB]
    S* lstrip = acc + static_cast<std::ptrdiff_t>(wo) * NB;  // [Cin x K x lcols]
    S* rstrip = lstrip + static_cast<std::ptrdiff_t>(Cin) * K * lcols;
    const auto plane = static_cast<std::ptrdiff_t>(h) * w;
    const std::size_t n = static_cast<std::size_t>(ho) * static_cast<std::size_t>(wo);
    const std::ptrdiff_t s = stride, d = dilation;
    // The strip of pixels [first, first + columns' pixels): zero where the window leaves the input.
    const auto fill_strip = [&](S* strip, std::ptrdiff_t cols, int first, long long iy0, int ky0, int ky1) {
      const long long ix0 = static_cast<long long>(first) * s - padding;
      for (int c = 0; c < Cin; ++c) {
        for (int ky = ky0; ky < ky1; ++ky) {
          const S* src = x + c * plane + (iy0 + ky * d) * w;
          S* dst = strip + (static_cast<std::ptrdiff_t>(c) * K + ky) * cols;
          for (std::ptrdiff_t j = 0; j < cols; ++j) {
            const long long ix = ix0 + j;
            dst[j] = ix >= 0 && ix < w ? src[ix] : S(0);
          }
        }
      }
    };
    for (int oy = 0; oy < ho; ++oy) {
      const long long iy0 = static_cast<long long>(oy) * s - padding;
      // The kernel rows inside the input: [ky0, ky1).
      const int ky0 = iy0 >= 0 ? 0 : static_cast<int>(std::min<long long>(K, (-iy0 + d - 1) / d));
      const long long below = static_cast<long long>(h) - 1 - iy0;
      const int ky1 = below < 0 ? ky0 : std::max(ky0, static_cast<int>(std::min<long long>(K, below / d + 1)));
      if (ky0 < ky1) {
        fill_strip(lstrip, lcols, 0, iy0, ky0, ky1);
        fill_strip(rstrip, rcols, split.right, iy0, ky0, ky1);
      }
      // The next output row's new input rows, asked for while this row computes.
      const detail::RowSpan next{
          static_cast<int>(std::clamp<long long>(std::max(iy0 + (K - 1) * d + 1, iy0 + s), 0, h)),
          static_cast<int>(std::clamp<long long>(iy0 + s + (K - 1) * d + 1, 0, h))};
      constexpr int block_count = (Cout + NB - 1) / NB, passes = (Cin + pass - 1) / pass;
      detail::RowPrefetch<S> ahead(x, plane, Cin, w, oy + 1 < ho ? next : detail::RowSpan{0, 0},
                                   static_cast<std::ptrdiff_t>(block_count) * passes * split.tiles);
      for (int b = 0; b < block_count; ++b) {
        const int channels = std::min(NB, Cout - b * NB);
        for (int ox = 0; ox < wo; ++ox) {
          for (int t = 0; t < NB; ++t) acc[ox * NB + t] = HasBias && t < channels ? bias[static_cast<std::size_t>(b * NB + t)] : S(0);
        }
        for (int c0 = 0; c0 < Cin && ky0 < ky1; c0 += pass) {
          const int cb = std::min(pass, Cin - c0);
          const S* wb = blocks + (static_cast<std::ptrdiff_t>(b) * static_cast<std::ptrdiff_t>(depth) +
                                  static_cast<std::ptrdiff_t>(c0) * KK) * NB;
          // Tiles [t0, t1); in_at(ox) is pixel ox's input at (channel c0, row ky0, tap 0).
          const auto run = [&](int t0, int t1, std::ptrdiff_t pl, std::ptrdiff_t rs, auto&& in_at) {
            for (int t = t0; t < t1; ++t) {
              const int ox = split.start(t);
              ahead.step();
              detail::conv_tile_tail<S, MR, K, Stride, Dilation>(split.width(t), in_at(ox), pl, rs, s, d, cb, ky0, ky1,
                                                                 wb, acc + ox * NB);
            }
          };
          run(0, split.left_tiles, K * lcols, lcols,
              [&](int ox) { return lstrip + (static_cast<std::ptrdiff_t>(c0) * K + ky0) * lcols + ox * s; });
          const std::ptrdiff_t rows = c0 * plane + (iy0 + ky0 * d) * w - padding;  // pixel 0's offset, maybe < 0
          run(split.left_tiles, split.right_tile, plane, d * w, [&](int ox) { return x + (rows + ox * s); });
          run(split.right_tile, split.tiles, K * rcols, rcols, [&](int ox) {
            return rstrip + (static_cast<std::ptrdiff_t>(c0) * K + ky0) * rcols + (ox - split.right) * s;
          });
        }
        detail::store_channels(acc, wo, channels, y + static_cast<std::size_t>(b * NB) * n + static_cast<std::size_t>(oy) * static_cast<std::size_t>(wo), n);
      }
    }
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
  conv.pack();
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
// Each band of output rows sums its input rows into column accumulators (vector adds across the
// columns, kColumns at a time on the stack), then each window adds its columns' sums: the
// additions run in another order than torch's one serial chain per window, so the result agrees
// with torch within rounding, not bit for bit (5x faster on BFC's 64 x 200 x 200 grid).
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
  constexpr int kColumns = 256;
  using Cols = Eigen::Array<S, Eigen::Dynamic, 1, 0, kColumns, 1>;
  alignas(64) S acc[kColumns];
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      const int ys = start(oy, h, ho), ye = end(oy, h, ho);
      S* out = y.data() + static_cast<std::size_t>(ch * ho + oy) * static_cast<std::size_t>(wo);
      for (int ox = 0; ox < wo; ++ox) out[ox] = S(0);
      int first = 0;  // the first window that reaches into the current columns
      for (int c0 = 0; c0 < w; c0 += kColumns) {
        const int c1 = std::min(c0 + kColumns, w);
        Eigen::Map<Cols> a(acc, c1 - c0);
        const S* band = x.data() + static_cast<std::size_t>(ch * h + ys) * static_cast<std::size_t>(w) +
                        static_cast<std::size_t>(c0);
        a = Eigen::Map<const Cols>(band, c1 - c0);
        for (int iy = ys + 1; iy < ye; ++iy) {
          a += Eigen::Map<const Cols>(band + static_cast<std::size_t>(iy - ys) * static_cast<std::size_t>(w), c1 - c0);
        }
        while (end(first, w, wo) <= c0) ++first;
        for (int ox = first; ox < wo; ++ox) {
          const int xs = start(ox, w, wo);
          if (xs >= c1) break;
          const int j1 = std::min(end(ox, w, wo), c1) - c0;
          S sum = out[ox];
          for (int j = std::max(xs, c0) - c0; j < j1; ++j) sum += acc[j];
          out[ox] = sum;
        }
      }
      for (int ox = 0; ox < wo; ++ox) {
        out[ox] /= static_cast<S>(static_cast<long long>(ye - ys) * (end(ox, w, wo) - start(ox, w, wo)));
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
