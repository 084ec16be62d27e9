// vdt/bev/splat_plan.hpp - the splat for fixed calibration: BEVPoolv2's precomputed ranks and
// intervals (HuangJunJie2017/BEVDet, LSSViewTransformer.voxel_pooling_prepare_v2 and
// bev_pool_v2; arXiv 2211.17111), on the CPU, allocation-free and deterministic.
//
// Built once from the per-point voxel cells (the geometry depends only on the calibration):
//   ranks_bev[i]    the output cell of kept point i, in the plan layout's cell order
//                   (lss: (ix * ny + iy) * nz + iz, LSS's rank; bevdet: (iz * ny + iy) * nx + ix, BEVPoolv2's)
//   ranks_depth[i]  its flat index into depth (N, D, fH, fW)
//   ranks_feat[i]   its pixel (n * fH + h) * fW + w, the row of features (N, fH, fW, C)
// sorted by ranks_bev with a stable counting sort, so points of one cell keep their frustum order
// (torch's argsort, which LSS and BEVPoolv2 use, leaves that order unspecified); then
//   interval_starts[k], interval_lengths[k]  the run of points of the k-th occupied cell.
// Each frame is one fused pass: for every interval, acc[c] = sum_i depth[ranks_depth[i]] *
// features[ranks_feat[i], c] in SIMD registers, then stored into the cell, which the interval
// owns (no atomics, no (N, D, fH, fW, C) tensor). Writing the grid:
//   bevdet  cells are in address order: zeros for each gap, then the interval's C values, one pass;
//   lss     channel-major: one memset of the grid, then batches of cells stored plane by plane.
// SplatWrite::occupied_cells skips the zeros (the same cells are occupied every frame).
// SplatWrite::streamed writes every scalar once by non-temporal stores (VDT_BEV_STREAMING_STORES),
// for a grid that is not in cache: bevdet in its one pass; lss (nz = 1) front to back in blocks of
// ranks, each gathered on the stack and streamed out plane by plane.
// The summation order of each cell is the reference loop's (frustum order) and the operation is
// the same multiply-add (detail::madd), so the plan equals splat_reference() bit for bit, in
// float and in double.
//
// Storage: the plan's arrays live in caller storage of storage_size(points, cells) int32 values
// (static for firmware); OwnedSplatPlan holds its own for tests and examples.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

// Non-temporal (streaming) stores write a cold grid without reading its lines first
// (SplatWrite::streamed): x86-64 with AVX2, 32-byte stores (also under AVX-512, which would allow
// one masked expand-load per 64-byte line, but no machine here runs AVX-512 to test it). 0 turns
// them off; elsewhere the grid is written with ordinary stores. The values are the same either
// way: writers only move the gathered sums.
#ifndef VDT_BEV_STREAMING_STORES
#if defined(__AVX2__)
#define VDT_BEV_STREAMING_STORES 1
#else
#define VDT_BEV_STREAMING_STORES 0
#endif
#endif
#if VDT_BEV_STREAMING_STORES
#include <immintrin.h>
#endif

#include "vdt/bev/lift.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/config.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"

namespace vdt::bev {

namespace detail {

// acc[0, n) = sum over the interval's points of depth * features[row, c0 + j], in point order,
// one scalar at a time (the tail past the last whole packet).
template <class S>
inline void gather_tail(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                        const S* feat, std::size_t C, std::size_t c0, std::size_t n, S* acc) noexcept {
  for (std::size_t j = 0; j < n; ++j) acc[j] = S(0);
  for (std::size_t i = 0; i < len; ++i) {
    const S dv = depth[rd[i]];
    const S* f = feat + static_cast<std::size_t>(rf[i]) * C + c0;
    for (std::size_t j = 0; j < n; ++j) acc[j] = madd(dv, f[j], acc[j]);
  }
}

// NP packets of channels [c0, c0 + NP * L) accumulated in registers over the interval's points.
// Eigen's pmadd is the same operation as madd (fused exactly when VDT_BEV_FUSED_MADD), so every
// channel sees the reference loop's operations in the reference loop's order.
template <int NP, class S>
inline void gather_packets(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                           const S* feat, std::size_t C, std::size_t c0, S* acc) noexcept {
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr int L = Eigen::internal::packet_traits<S>::size;
  P a[NP];
  for (int q = 0; q < NP; ++q) a[q] = Eigen::internal::pset1<P>(S(0));
  for (std::size_t i = 0; i < len; ++i) {
    const P dv = Eigen::internal::pset1<P>(depth[rd[i]]);
    const S* f = feat + static_cast<std::size_t>(rf[i]) * C + c0;
    for (int q = 0; q < NP; ++q) {
      if constexpr (L == 1) {
        a[q] = madd(depth[rd[i]], f[q], a[q]);  // no SIMD (EIGEN_DONT_VECTORIZE): the loop's own madd
      } else {
        a[q] = Eigen::internal::pmadd(dv, Eigen::internal::ploadu<P>(f + q * L), a[q]);
      }
    }
  }
  for (int q = 0; q < NP; ++q) Eigen::internal::pstoreu(acc + q * L, a[q]);
}

// Channels [c0, c0 + n) of one interval into acc[0, n): eight packets at a time (64 floats with
// AVX2; eight accumulators fit the 16 registers of SSE2 and AVX2), then four (64 with AVX-512),
// then single packets, then scalars. Wider passes read each point's depth and feature-row address
// fewer times.
template <class S>
inline void gather_interval(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                            const S* feat, std::size_t C, std::size_t c0, std::size_t n, S* acc) noexcept {
  constexpr auto L = static_cast<std::size_t>(Eigen::internal::packet_traits<S>::size);
  std::size_t j = 0;
  for (; j + 8 * L <= n; j += 8 * L) gather_packets<8>(rd, rf, len, depth, feat, C, c0 + j, acc + j);
  for (; j + 4 * L <= n; j += 4 * L) gather_packets<4>(rd, rf, len, depth, feat, C, c0 + j, acc + j);
  for (; j + L <= n; j += L) gather_packets<1>(rd, rf, len, depth, feat, C, c0 + j, acc + j);
  if (j < n) gather_tail(rd, rf, len, depth, feat, C, c0 + j, n - j, acc + j);
}

// Set bits of a byte (the occupancy groups are built on every target).
inline std::size_t popcount8(unsigned m) noexcept {
#if defined(__GNUC__) || defined(__clang__)
  return static_cast<std::size_t>(__builtin_popcount(m));
#else
  m = (m & 0x55u) + ((m >> 1) & 0x55u);
  m = (m & 0x33u) + ((m >> 2) & 0x33u);
  return (m & 0x0Fu) + ((m >> 4) & 0x0Fu);
#endif
}

// The lss writer's stack buffer of gathered cells (cell-major), and the most channels it gathers per pass.
inline constexpr std::size_t kLssBatchBytes = std::size_t{16} << 10;
inline constexpr std::size_t kLssChannelChunk = 256;
inline constexpr std::size_t kLssMaxBatch = 256;  // cells per batch (the ordinary writer keeps their offsets)

#if VDT_BEV_STREAMING_STORES
// One SIMD register of a grid written by a non-temporal store: zeros, a copy of `lanes` gathered
// values, or (lss) the lanes set in m taken in order from src, zeros elsewhere (a whole register
// is loaded from src, of which popcount8(m) lanes are used). d is aligned to the register; src
// need not be.
template <class S>
struct StreamChunk;
// AVX2 has no expand instruction: kExpand.lane[m][i] is the source lane of lane i under mask m
// (the number of set bits of m below i), with the sign bit set where bit i is clear, which the
// blend then zeroes (vpermps reads only the low three bits). 8 KiB of constants.
struct ExpandTable {
  alignas(32) std::int32_t lane[256][8];
};
constexpr ExpandTable make_expand_table() noexcept {
  ExpandTable t{};
  for (unsigned m = 0; m < 256; ++m) {
    std::int32_t k = 0;
    for (unsigned i = 0; i < 8; ++i) t.lane[m][i] = ((m >> i) & 1u) ? k++ : INT32_MIN;
  }
  return t;
}
inline constexpr ExpandTable kExpand = make_expand_table();
template <>
struct StreamChunk<float> {
  static constexpr std::size_t lanes = 8;
  static void zero(float* d) noexcept { _mm256_stream_ps(d, _mm256_setzero_ps()); }
  static void copy(float* d, const float* src) noexcept { _mm256_stream_ps(d, _mm256_loadu_ps(src)); }
  static void expand(float* d, unsigned m, const float* src) noexcept { store_expanded(d, m, _mm256_loadu_ps(src)); }
  static void store_expanded(float* d, unsigned m, __m256 v) noexcept {
    const __m256i index = _mm256_load_si256(reinterpret_cast<const __m256i*>(kExpand.lane[m]));
    _mm256_stream_ps(d, _mm256_blendv_ps(_mm256_permutevar8x32_ps(v, index), _mm256_setzero_ps(), _mm256_castsi256_ps(index)));
  }
};
template <>
struct StreamChunk<double> {
  static constexpr std::size_t lanes = 4;
  static void zero(double* d) noexcept { _mm256_stream_pd(d, _mm256_setzero_pd()); }
  static void copy(double* d, const double* src) noexcept { _mm256_stream_pd(d, _mm256_loadu_pd(src)); }
  // The 4-lane expand as an 8-lane permute of the doubles' float halves: lane 2i + h takes
  // 2 * source + h, zeroed (blend on the sign) where bit i is clear.
  static void expand(double* d, unsigned m, const double* src) noexcept { store_expanded(d, m, _mm256_loadu_pd(src)); }
  static void store_expanded(double* d, unsigned m, __m256d v) noexcept {
    const __m128i source = _mm_load_si128(reinterpret_cast<const __m128i*>(kExpand.lane[m]));  // lanes 0..3
    const __m256i twice = _mm256_permutevar8x32_epi32(_mm256_castsi128_si256(source), _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3));
    const __m256i index = _mm256_add_epi32(_mm256_add_epi32(twice, twice), _mm256_setr_epi32(0, 1, 0, 1, 0, 1, 0, 1));
    const __m256 moved = _mm256_permutevar8x32_ps(_mm256_castpd_ps(v), index);
    _mm256_stream_pd(d, _mm256_castps_pd(_mm256_blendv_ps(moved, _mm256_setzero_ps(), _mm256_castsi256_ps(twice))));
  }
};
template <class S>
inline constexpr bool kStreams = std::is_same_v<S, float> || std::is_same_v<S, double>;

// dst[i * ld_dst + j] = src[j * ld_src + i] for i < rows, j < cols: the gathered cell-major batch
// to channel-major values. Float in 8 x 8 register blocks (AVX: three rounds of shuffles), the
// rest (and double) one scalar at a time.
template <class S>
inline void transpose_block(const S* src, std::size_t ld_src, S* dst, std::size_t ld_dst, std::size_t rows,
                            std::size_t cols) noexcept {
  std::size_t i0 = 0;
  if constexpr (std::is_same_v<S, float>) {
    for (; i0 + 8 <= rows; i0 += 8) {
      std::size_t j0 = 0;
      for (; j0 + 8 <= cols; j0 += 8) {
        __m256 r[8], t[8];
        for (std::size_t k = 0; k < 8; ++k) r[k] = _mm256_loadu_ps(src + (j0 + k) * ld_src + i0);
        for (std::size_t k = 0; k < 8; k += 2) {
          t[k] = _mm256_unpacklo_ps(r[k], r[k + 1]);
          t[k + 1] = _mm256_unpackhi_ps(r[k], r[k + 1]);
        }
        for (std::size_t k = 0; k < 8; k += 4) {
          r[k] = _mm256_shuffle_ps(t[k], t[k + 2], 0x44);
          r[k + 1] = _mm256_shuffle_ps(t[k], t[k + 2], 0xEE);
          r[k + 2] = _mm256_shuffle_ps(t[k + 1], t[k + 3], 0x44);
          r[k + 3] = _mm256_shuffle_ps(t[k + 1], t[k + 3], 0xEE);
        }
        for (std::size_t k = 0; k < 4; ++k) {
          _mm256_storeu_ps(dst + (i0 + k) * ld_dst + j0, _mm256_permute2f128_ps(r[k], r[k + 4], 0x20));
          _mm256_storeu_ps(dst + (i0 + k + 4) * ld_dst + j0, _mm256_permute2f128_ps(r[k], r[k + 4], 0x31));
        }
      }
      for (std::size_t i = i0; i < i0 + 8; ++i)
        for (std::size_t j = j0; j < cols; ++j) dst[i * ld_dst + j] = src[j * ld_src + i];
    }
  }
  for (std::size_t i = i0; i < rows; ++i)
    for (std::size_t j = 0; j < cols; ++j) dst[i * ld_dst + j] = src[j * ld_src + i];
}
// Scalars from p to the first `bytes` boundary at or after it (p is aligned to S, as any S* is).
template <class S>
inline std::size_t to_boundary(const S* p, std::size_t bytes) noexcept {
  const auto misalign = reinterpret_cast<std::uintptr_t>(p) % bytes;
  return misalign == 0 ? 0 : (bytes - misalign) / sizeof(S);
}
#else
template <class S>
inline constexpr bool kStreams = false;
#endif

}  // namespace detail

// What a splat writes. The plan's occupied cells are the same every frame (fixed calibration), so
// a grid this plan has written once already holds zeros everywhere else.
enum class SplatWrite {
  full,            // every scalar of the grid: zeros where no point lands (the default)
  occupied_cells,  // only the plan's intervals() cells; the caller guarantees the rest is zero
                   // (storage zeroed once, or last written by a splat of this same plan)
  streamed,        // as full, by non-temporal stores where VDT_BEV_STREAMING_STORES (a 64-byte
                   // aligned grid; lss: nz = 1, nx ny a multiple of 16, C <= 256 float or 128
                   // double; bevdet: C a multiple of the SIMD width), else as
                   // full: for a grid that is not in cache (one of several in flight), which it
                   // writes without reading first; slower than full when the grid would have
                   // stayed in cache, which these stores evict (docs/bev.md, "Streamed writers")
};

class SplatPlan {
 public:
  // int32 values of caller storage a plan over `points` frustum points and `cells` voxel cells
  // needs: three rank arrays of `points`, two interval arrays of min(points, cells), and the
  // counting sort's cells + 1 counters (saturating, like every vdt size helper).
  static constexpr std::size_t storage_size(std::size_t points, std::size_t cells) noexcept {
    const std::size_t k = points < cells ? points : cells;
    return add_sat(add_sat(mul_sat(points, std::size_t{3}), mul_sat(k, std::size_t{2})), add_sat(cells, std::size_t{1}));
  }
  static constexpr std::size_t storage_size(const SplatShape& s) noexcept { return storage_size(s.points(), s.cells()); }

  SplatPlan() = default;

  // The plan of per-point voxel cells (N, D, fH, fW) (cell = (ix * ny + iy) * nz + iz, -1 dropped)
  // for output layout `layout`, in `storage` (at least storage_size(shape) values, kept alive and
  // unchanged while the plan is used). Refuses a bad shape, a cells span of the wrong size, a cell
  // outside [-1, cells) (naming the point) and storage that is too small.
  static Status build(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> cells,
                      Span<std::int32_t> storage, SplatPlan& plan) noexcept {
    VDT_TRY(shape.check());
    VDT_TRY(detail::check_cells(cells, shape));
    VDT_TRY(check_storage(shape, storage));
    SplatPlan p = carve(shape, layout, storage);
    const std::size_t hw = shape.pixels_per_camera(), D = static_cast<std::size_t>(shape.depth_bins);
    auto rank_of = [&](std::size_t point) { return p.rank_from_cell(static_cast<std::size_t>(cells[point])); };
    std::size_t kept = 0;
    for (std::size_t i = 0; i < cells.size(); ++i) {
      if (cells[i] < 0) continue;
      ++p.counts_[rank_of(i) + 1];
      ++kept;
    }
    p.kept_ = kept;
    p.prefix_counts();
    for (std::size_t i = 0; i < cells.size(); ++i) {
      if (cells[i] < 0) continue;
      const std::size_t pixel = i / (D * hw) * hw + i % hw;
      p.place(rank_of(i), static_cast<std::int32_t>(i), static_cast<std::int32_t>(pixel));
    }
    p.make_intervals();
    plan = p;
    return {};
  }

  // The plan of explicit BEVPoolv2 ranks (test_bev_pool_v2's form): ranks_bev in the layout's cell
  // order, ranks_depth into (N, D, fH, fW), ranks_feat into the (N, fH, fW) pixels; any order (they
  // are stably sorted by ranks_bev here). Each value is checked against its range.
  static Status build_from_ranks(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> ranks_bev,
                                 Span<const std::int32_t> ranks_depth, Span<const std::int32_t> ranks_feat,
                                 Span<std::int32_t> storage, SplatPlan& plan) noexcept {
    VDT_TRY(shape.check());
    VDT_TRY(check_size(ranks_depth.size(), ranks_bev.size(), "ranks_depth", "ranks_bev"));
    VDT_TRY(check_size(ranks_feat.size(), ranks_bev.size(), "ranks_feat", "ranks_bev"));
    if (ranks_bev.size() > shape.points()) {
      return Status(Errc::invalid_argument, "ranks_bev: ", ranks_bev.size(), " ranks for ", shape.points(),
                    " frustum points");
    }
    const Span<const std::int32_t> arrays[3] = {ranks_bev, ranks_depth, ranks_feat};
    const char* names[3] = {"ranks_bev", "ranks_depth", "ranks_feat"};
    const std::size_t limits[3] = {shape.cells(), shape.points(), shape.pixels()};
    for (std::size_t a = 0; a < 3; ++a) {
      for (std::size_t i = 0; i < arrays[a].size(); ++i) {
        if (arrays[a][i] >= 0 && static_cast<std::size_t>(arrays[a][i]) < limits[a]) continue;
        return Status(Errc::out_of_range, names[a], "[", i, "] is ", arrays[a][i], ", outside [0, ", limits[a], ")");
      }
    }
    VDT_TRY(check_storage(shape, storage));
    SplatPlan p = carve(shape, layout, storage);
    p.kept_ = ranks_bev.size();
    for (std::size_t i = 0; i < ranks_bev.size(); ++i) ++p.counts_[static_cast<std::size_t>(ranks_bev[i]) + 1];
    p.prefix_counts();
    for (std::size_t i = 0; i < ranks_bev.size(); ++i) {
      p.place(static_cast<std::size_t>(ranks_bev[i]), ranks_depth[i], ranks_feat[i]);
    }
    p.make_intervals();
    plan = p;
    return {};
  }

  // One frame: bev (the plan's layout, first shape().bev_size() scalars) from depth (N, D, fH, fW)
  // and channel-last features (N, fH, fW, C). No allocation; refuses wrong span sizes, storage
  // smaller than the grid, and NaN or infinity in depth or features (naming camera and pixel).
  // SplatWrite::occupied_cells writes only the intervals' cells (see SplatWrite).
  template <class S>
  Status splat(Span<const S> depth, Span<const S> features_nhwc, Span<S> bev,
               SplatWrite write = SplatWrite::full) const noexcept {
    VDT_TRY(check_ready());
    VDT_TRY(detail::check_splat_io(shape_, depth, features_nhwc, true, bev));
    if (layout_ == BevLayout::bevdet) {
      splat_bevdet(depth.data(), features_nhwc.data(), bev.data(), write);
    } else {
      splat_lss(depth.data(), features_nhwc.data(), bev.data(), write);
    }
    return {};
  }

  // The same from LSS's channel-first features (N, C, fH, fW): they are transposed into
  // features_nhwc (caller scratch of shape().feature_size() scalars) first.
  template <class S>
  Status splat_nchw(Span<const S> depth, Span<const S> features_nchw, Span<S> features_nhwc, Span<S> bev,
                    SplatWrite write = SplatWrite::full) const noexcept {
    VDT_TRY(check_ready());
    VDT_TRY(transpose_features(features_nchw, shape_, features_nhwc));
    return splat(depth, Span<const S>(features_nhwc), bev, write);
  }

  bool ready() const noexcept { return ready_; }
  const SplatShape& shape() const noexcept { return shape_; }
  BevLayout layout() const noexcept { return layout_; }
  // Points that land in the grid, and the occupied cells (= intervals): only those cells get
  // non-zero values.
  std::size_t kept_points() const noexcept { return kept_; }
  std::size_t intervals() const noexcept { return intervals_; }
  Span<const std::int32_t> ranks_bev() const noexcept { return {ranks_bev_, kept_}; }
  Span<const std::int32_t> ranks_depth() const noexcept { return {ranks_depth_, kept_}; }
  Span<const std::int32_t> ranks_feat() const noexcept { return {ranks_feat_, kept_}; }
  Span<const std::int32_t> interval_starts() const noexcept { return {interval_starts_, intervals_}; }
  Span<const std::int32_t> interval_lengths() const noexcept { return {interval_lengths_, intervals_}; }

 private:
  static Status check_storage(const SplatShape& shape, Span<std::int32_t> storage) noexcept {
    const std::size_t need = storage_size(shape);
    if (storage.size() >= need) return {};
    return Status(Errc::capacity_exceeded, "splat plan storage: ", storage.size(), " int32 values, ", shape.points(),
                  " points and ", shape.cells(), " cells need ", need, " (SplatPlan::storage_size)");
  }

  static SplatPlan carve(const SplatShape& shape, BevLayout layout, Span<std::int32_t> storage) noexcept {
    SplatPlan p;
    p.shape_ = shape;
    p.layout_ = layout;
    const std::size_t P = shape.points(), K = P < shape.cells() ? P : shape.cells();
    std::int32_t* s = storage.data();
    p.ranks_bev_ = s;
    p.ranks_depth_ = s + P;
    p.ranks_feat_ = s + 2 * P;
    p.interval_starts_ = s + 3 * P;
    p.interval_lengths_ = s + 3 * P + K;
    p.counts_ = s + 3 * P + 2 * K;
    std::memset(p.counts_, 0, (shape.cells() + 1) * sizeof(std::int32_t));
    return p;
  }

  std::size_t rank_from_cell(std::size_t cell) const noexcept {
    if (layout_ == BevLayout::lss) return cell;
    const auto nx = static_cast<std::size_t>(shape_.nx), ny = static_cast<std::size_t>(shape_.ny),
               nz = static_cast<std::size_t>(shape_.nz);
    const std::size_t iz = cell % nz, iy = cell / nz % ny, ix = cell / (nz * ny);
    return (iz * ny + iy) * nx + ix;
  }

  // counts_[r + 1] holds the count of rank r; afterwards counts_[r] is the first slot of rank r.
  void prefix_counts() noexcept {
    for (std::size_t r = 0; r < shape_.cells(); ++r) counts_[r + 1] += counts_[r];
  }
  // The next slot of rank r: points of one rank keep the order they are placed in (stable).
  void place(std::size_t r, std::int32_t depth_index, std::int32_t pixel) noexcept {
    const auto slot = static_cast<std::size_t>(counts_[r]++);
    ranks_bev_[slot] = static_cast<std::int32_t>(r);
    ranks_depth_[slot] = depth_index;
    ranks_feat_[slot] = pixel;
  }
  void make_intervals() noexcept {
    std::size_t k = 0;
    for (std::size_t i = 0; i < kept_; ++i) {
      if (i == 0 || ranks_bev_[i] != ranks_bev_[i - 1]) {
        interval_starts_[k] = static_cast<std::int32_t>(i);
        interval_lengths_[k] = 0;
        ++k;
      }
      ++interval_lengths_[k - 1];
    }
    intervals_ = k;
    // The counting sort is done: its counters become the occupancy of groups of 8 ranks, for the
    // streamed lss writer: counts_[g], the number of occupied ranks before 8 g, then the bytes
    // group_masks()[g], bit i set when rank 8 g + i has an interval; cells / 8 + 2 groups (the
    // last one empty), which the cells + 1 counters hold from 2 cells on.
    groups_ = shape_.cells() / 8 + 2;
    if (groups_ + (groups_ + 3) / 4 > shape_.cells() + 1) {
      groups_ = 0;
    } else {
      unsigned char* mask = group_masks();
      std::memset(mask, 0, groups_);
      for (std::size_t j = 0; j < k; ++j) {
        const auto r = static_cast<std::size_t>(ranks_bev_[interval_starts_[j]]);
        mask[r / 8] = static_cast<unsigned char>(mask[r / 8] | (1u << (r % 8)));
      }
      std::int32_t before = 0;
      for (std::size_t g = 0; g < groups_; ++g) {
        counts_[g] = before;
        before += static_cast<std::int32_t>(detail::popcount8(mask[g]));
      }
    }
    ready_ = true;
  }
  unsigned char* group_masks() const noexcept { return reinterpret_cast<unsigned char*>(counts_ + groups_); }
  Status check_ready() const noexcept {
    if (ready_) return {};
    return Status(Errc::invalid_argument, "splat plan: not built (SplatPlan::build or build_from_ranks)");
  }

  std::size_t interval_rank(std::size_t k) const noexcept {
    return static_cast<std::size_t>(ranks_bev_[interval_starts_[k]]);
  }
  // Channels [c0, c0 + n) of interval k into acc[0, n).
  template <class S>
  void gather(std::size_t k, const S* depth, const S* feat, std::size_t c0, std::size_t n, S* acc) const noexcept {
    const auto start = static_cast<std::size_t>(interval_starts_[k]);
    detail::gather_interval(ranks_depth_ + start, ranks_feat_ + start, static_cast<std::size_t>(interval_lengths_[k]),
                            depth, feat, static_cast<std::size_t>(shape_.channels), c0, n, acc);
  }

  // bevdet: ranks are output addresses / C, so the grid is written once, in order: the gap of
  // empty cells as zeros (unless only occupied cells are written), then the interval's C values
  // straight from the accumulators.
  template <class S>
  void splat_bevdet(const S* depth, const S* feat, S* bev, SplatWrite write) const noexcept {
    const std::size_t C = static_cast<std::size_t>(shape_.channels);
    const bool zero = write != SplatWrite::occupied_cells;
#if VDT_BEV_STREAMING_STORES
    if constexpr (detail::kStreams<S>) {
      if (write == SplatWrite::streamed && C % detail::StreamChunk<S>::lanes == 0 && detail::to_boundary(bev, 64) == 0) {
        return splat_bevdet_streaming(depth, feat, bev);
      }
    }
#endif
    std::size_t next = 0;  // first cell not yet written
    for (std::size_t k = 0; k < intervals_; ++k) {
      const std::size_t r = interval_rank(k);
      if (zero && r > next) std::memset(static_cast<void*>(bev + next * C), 0, (r - next) * C * sizeof(S));
      gather(k, depth, feat, 0, C, bev + r * C);
      next = r + 1;
    }
    if (zero && shape_.cells() > next) {
      std::memset(static_cast<void*>(bev + next * C), 0, (shape_.cells() - next) * C * sizeof(S));
    }
  }

  // lss (channel-major, one plane of nx * ny per z * C + c): the whole grid is zeroed with one
  // memset (unless only occupied cells are written), then the intervals are gathered in batches
  // of up to kLssBatchBytes of cell-major values on the stack and stored plane by plane, so
  // consecutive stores stay within a page of one plane. Storing each cell's C values at once
  // touches C pages per cell and ran 1.5-3x slower (docs/bev.md, "Splat plan").
  template <class S>
  void splat_lss(const S* depth, const S* feat, S* bev, SplatWrite write) const noexcept {
#if VDT_BEV_STREAMING_STORES
    if constexpr (detail::kStreams<S>) {
      if (write == SplatWrite::streamed && lss_block<S>() > 0 && detail::to_boundary(bev, 64) == 0) {
        return splat_lss_streaming(depth, feat, bev);
      }
    }
#endif
    const auto nz = static_cast<std::size_t>(shape_.nz), C = static_cast<std::size_t>(shape_.channels);
    const std::size_t plane = static_cast<std::size_t>(shape_.nx) * static_cast<std::size_t>(shape_.ny);
    std::size_t offset[detail::kLssMaxBatch];
    if (write != SplatWrite::occupied_cells) std::memset(static_cast<void*>(bev), 0, shape_.bev_size() * sizeof(S));
    gather_batches(depth, feat, [&](std::size_t kb, std::size_t m, std::size_t c0, std::size_t n, const S* buf) {
      if (c0 == 0) {
        for (std::size_t j = 0; j < m; ++j) {  // channel 0's address of each cell
          const std::size_t r = interval_rank(kb + j);
          offset[j] = (r % nz) * C * plane + r / nz;
        }
      }
      for (std::size_t c = 0; c < n; ++c) {
        S* out = bev + (c0 + c) * plane;
        for (std::size_t j = 0; j < m; ++j) out[offset[j]] = buf[j * n + c];
      }
    });
  }

  // The intervals in batches of up to kLssMaxBatch cells, gathered cell-major into
  // kLssBatchBytes of stack: for each batch (m cells from interval kb) and each pass over its
  // channels (n from c0), emit(kb, m, c0, n, buf) with buf[j * n + c] channel c0 + c of cell kb + j.
  // Not inlined into splat_lss: there its per-plane store loop reloaded two pointers from the
  // stack at every cell (GCC 12), 25 % slower.
  template <class S, class Emit>
  VDT_NOINLINE void gather_batches(const S* depth, const S* feat, Emit&& emit) const noexcept {
    const auto C = static_cast<std::size_t>(shape_.channels);
    constexpr std::size_t cap = detail::kLssBatchBytes / sizeof(S);
    const std::size_t width = C < detail::kLssChannelChunk ? C : detail::kLssChannelChunk;  // channels per pass
    const std::size_t batch = cap / width < detail::kLssMaxBatch ? cap / width : detail::kLssMaxBatch;  // cells
    alignas(64) S buf[cap];
    for (std::size_t kb = 0; kb < intervals_; kb += batch) {
      const std::size_t m = intervals_ - kb < batch ? intervals_ - kb : batch;
      for (std::size_t c0 = 0; c0 < C; c0 += width) {
        const std::size_t n = C - c0 < width ? C - c0 : width;
        for (std::size_t j = 0; j < m; ++j) gather(kb + j, depth, feat, c0, n, buf + j * n);
        emit(kb, m, c0, n, static_cast<const S*>(buf));
      }
    }
  }

#if VDT_BEV_STREAMING_STORES
  // bevdet, every scalar written once by streaming stores of whole registers (C a whole number of
  // them, the grid 64-byte aligned): zeros for each gap, the interval's gathered values copied out.
  template <class S>
  void splat_bevdet_streaming(const S* depth, const S* feat, S* bev) const noexcept {
    using Chunk = detail::StreamChunk<S>;
    const std::size_t C = static_cast<std::size_t>(shape_.channels);
    const std::size_t width = C < detail::kLssChannelChunk ? C : detail::kLssChannelChunk;
    alignas(64) S acc[detail::kLssChannelChunk];
    std::size_t next = 0;  // first scalar not yet written
    for (std::size_t k = 0; k < intervals_; ++k) {
      const std::size_t at = interval_rank(k) * C;
      for (; next < at; next += Chunk::lanes) Chunk::zero(bev + next);
      for (std::size_t c0 = 0; c0 < C; c0 += width) {
        const std::size_t n = C - c0 < width ? C - c0 : width;
        gather(k, depth, feat, c0, n, acc);
        for (std::size_t i = 0; i < n; i += Chunk::lanes) Chunk::copy(bev + at + c0 + i, acc + i);
      }
      next = at + C;
    }
    for (; next < shape_.bev_size(); next += Chunk::lanes) Chunk::zero(bev + next);
    _mm_sfence();  // the streaming stores are weakly ordered: visible before the grid is used
  }

  // Ranks per block of the streamed lss writer: a multiple of 16, so that each plane's part of a
  // block is whole 64-byte lines, whose C channels fit kLssBatchBytes; 0 when it cannot run
  // (nz > 1, no occupancy groups, planes that are not whole lines, or more than 256 float /
  // 128 double channels).
  template <class S>
  std::size_t lss_block() const noexcept {
    const auto C = static_cast<std::size_t>(shape_.channels);
    if (shape_.nz != 1 || groups_ == 0 || shape_.cells() % 16 != 0) return 0;
    return detail::kLssBatchBytes / sizeof(S) / C / 16 * 16;
  }
  // lss with nz = 1, every scalar written once, front to back in blocks of at least R ranks (64 at
  // C = 64), grown while their occupied cells fit the stack:
  // the block's intervals are gathered cell-major on the stack and transposed (8 x 8 register
  // blocks) to channel-major values; then each plane's part of the block is streamed out, a group of
  // 8 cells at a time: zeros for an empty group, else its occupied lanes expanded from the plane's
  // values by a table-driven permute (AVX2 has no expand instruction). The plan keeps, in its
  // counting sort's counters, each group's mask and the number of occupied cells before it. Each
  // plane's part of a block is whole lines, so no write-combining buffer is flushed half full.
  template <class S>
  void splat_lss_streaming(const S* depth, const S* feat, S* bev) const noexcept {
    using Chunk = detail::StreamChunk<S>;
    constexpr std::size_t L = Chunk::lanes, cap = detail::kLssBatchBytes / sizeof(S);
    const std::size_t C = static_cast<std::size_t>(shape_.channels), plane = shape_.cells(), R = lss_block<S>();
    alignas(64) S cells[cap];
    alignas(64) S values[cap + L];  // + L: the last group's register load reads past its values
    // Locals: the streaming stores may alias anything (__m256 is may_alias), so members would be
    // reloaded after each.
    const unsigned char* mask = group_masks();
    const std::int32_t* counts = counts_;
    for (std::size_t r0 = 0, r1 = 0, k = 0; r0 < plane; r0 = r1) {
      // At least R ranks, then 16 more while the block's occupied cells fit the stack: long runs
      // of each plane (sparse grids: 500 ranks at LSS's) ran 13 % faster than 64 ranks.
      const auto before = static_cast<std::size_t>(counts[r0 / 8]);  // occupied cells before the block
      r1 = plane - r0 < R ? plane : r0 + R;
      while (r1 < plane && static_cast<std::size_t>(counts[(r1 + 16) / 8]) - before <= cap / C) r1 += 16;
      std::size_t m = 0;  // the block's occupied cells: intervals k .. k + m - 1
      for (; k + m < intervals_ && interval_rank(k + m) < r1; ++m) gather(k + m, depth, feat, 0, C, cells + m * C);
      detail::transpose_block(static_cast<const S*>(cells), C, values, m, C, m);
      for (std::size_t i = 0; i < L; ++i) values[C * m + i] = S(0);
      if (m == 0) {  // an empty block: zeros in every plane
        for (std::size_t c = 0; c < C; ++c) {
          for (std::size_t p = r0; p < r1; p += L) Chunk::zero(bev + c * plane + p);
        }
        continue;
      }
      for (std::size_t c = 0; c < C; ++c) {
        S* d = bev + c * plane;
        const S* v = values + c * m;
        for (std::size_t p = r0; p < r1; p += 8) {
          const unsigned m8 = mask[p / 8];
          if (m8 == 0) {  // (a branch: expanding the empty mask's zeros instead ran 7 % slower)
            for (std::size_t h = 0; h < 8; h += L) Chunk::zero(d + p + h);
            continue;
          }
          const S* src = v + (static_cast<std::size_t>(counts[p / 8]) - before);
          for (std::size_t h = 0; h < 8; h += L) {
            const unsigned mh = (m8 >> h) & ((1u << L) - 1u);
            Chunk::expand(d + p + h, mh, src);
            src += detail::popcount8(mh);
          }
        }
      }
      k += m;
    }
    _mm_sfence();  // the streaming stores are weakly ordered: visible before the grid is used
  }
#endif

  SplatShape shape_{};
  BevLayout layout_ = BevLayout::lss;
  bool ready_ = false;
  std::size_t kept_ = 0, intervals_ = 0;
  std::int32_t* ranks_bev_ = nullptr;
  std::int32_t* ranks_depth_ = nullptr;
  std::int32_t* ranks_feat_ = nullptr;
  std::int32_t* interval_starts_ = nullptr;
  std::int32_t* interval_lengths_ = nullptr;
  std::int32_t* counts_ = nullptr;
  std::size_t groups_ = 0;  // occupancy groups after the build (0: too few cells to hold them)
};

// LSS's whole lift-splat of one frame through a plan: depth_softmax over D of the camera logits
// (N, D, fH, fW), then the plan's sums of depth x features (N, C, fH, fW, transposed to NHWC) into
// `grid` (every scalar written; SplatWrite::streamed for a grid that is not in cache,
// occupied_cells when the rest already holds zeros). The depth and NHWC scratch come from `ws`
// (lift_splat_scratch(plan.shape()) scalars, returned when the call ends). The caller has checked
// the sizes and finiteness of its inputs, naming its own tensors (planner::Pipeline, sim::Sensors).
template <class S>
constexpr std::size_t lift_splat_scratch(const SplatShape& s) noexcept {
  return workspace_sum(aligned_count<S>(s.points()), aligned_count<S>(s.feature_size()));
}
template <class S>
Status lift_splat(const SplatPlan& plan, Span<const S> depth_logits, Span<const S> features_nchw, Span<S> grid,
                  Workspace<S>& ws, SplatWrite write = SplatWrite::full) noexcept {
  const SplatShape& s = plan.shape();
  ScopedMark<S> mark(ws);
  Span<S> depth, nhwc;
  VDT_TRY(ws.take(s.points(), depth, "lift-splat depth"));
  VDT_TRY(ws.take(s.feature_size(), nhwc, "lift-splat features_nhwc"));
  VDT_TRY(depth_softmax(depth_logits, s, depth));
  return plan.splat_nchw(Span<const S>(depth), features_nchw, nhwc, grid, write);
}

// A plan that owns its storage (tests, examples, desktop use). Building allocates; splatting
// through plan() does not.
class OwnedSplatPlan {
 public:
  OwnedSplatPlan() = default;
  // The plan points into storage_: a copy would point into the original's, so copies are
  // refused; a move keeps the vector's buffer and so the plan's pointers.
  OwnedSplatPlan(const OwnedSplatPlan&) = delete;
  OwnedSplatPlan& operator=(const OwnedSplatPlan&) = delete;
  OwnedSplatPlan(OwnedSplatPlan&&) noexcept = default;
  OwnedSplatPlan& operator=(OwnedSplatPlan&&) noexcept = default;

  // A failed build leaves the previous plan as it was: the new plan is built in fresh storage and
  // replaces the old one only on success (resizing storage_ first would free what plan_ points to).
  Status build(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> cells) {
    VDT_TRY(shape.check());
    std::vector<std::int32_t> storage(SplatPlan::storage_size(shape), 0);
    SplatPlan plan;
    VDT_TRY(SplatPlan::build(shape, layout, cells, Span<std::int32_t>(storage), plan));
    return adopt(std::move(storage), plan);
  }
  Status build_from_ranks(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> ranks_bev,
                          Span<const std::int32_t> ranks_depth, Span<const std::int32_t> ranks_feat) {
    VDT_TRY(shape.check());
    std::vector<std::int32_t> storage(SplatPlan::storage_size(shape), 0);
    SplatPlan plan;
    VDT_TRY(SplatPlan::build_from_ranks(shape, layout, ranks_bev, ranks_depth, ranks_feat, Span<std::int32_t>(storage),
                                        plan));
    return adopt(std::move(storage), plan);
  }
  const SplatPlan& plan() const noexcept { return plan_; }

 private:
  Status adopt(std::vector<std::int32_t>&& storage, const SplatPlan& plan) noexcept {
    storage_ = std::move(storage);  // a move keeps the buffer, so plan's pointers stay valid
    plan_ = plan;
    return {};
  }

  std::vector<std::int32_t> storage_;
  SplatPlan plan_;
};

}  // namespace vdt::bev
