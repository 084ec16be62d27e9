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
// features[ranks_feat[i], c] in registers, written once into the cell, which the interval owns
// (no atomics, no (N, D, fH, fW, C) tensor). Cells no point reaches are written as zeros in the
// same pass, so the output is written exactly once, in address order:
//   bevdet  cells in address order already: zeros for the gap, then the interval's C values;
//   lss     channel-major, so a tile of cells (one x, a run of y) is accumulated channel-major on the
//           stack and copied out row by row (a contiguous run per channel plane).
// The summation order of each cell is the reference loop's (frustum order), so the plan equals
// splat_reference() bit for bit, in float and in double.
//
// Storage: the plan's arrays live in caller storage of storage_size(points, cells) int32 values
// (static for firmware); OwnedSplatPlan holds its own for tests and examples.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "vdt/bev/lift.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

namespace detail {

// Channels per accumulator pass: 32 floats are 2 AVX-512, 4 AVX or 8 SSE registers, so the
// accumulator never spills; wider C runs several passes over the interval's points.
template <class S>
inline constexpr std::size_t kSplatChunk = 64 / sizeof(S) * 2;

// acc[0, n) = sum over the interval's points of depth * features[row, c0 + j], in point order.
template <std::size_t W, class S>
inline void gather_chunk(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                         const S* feat, std::size_t C, std::size_t c0, S* acc) noexcept {
  S a[W] = {};
  for (std::size_t i = 0; i < len; ++i) {
    const S dv = depth[rd[i]];
    const S* f = feat + static_cast<std::size_t>(rf[i]) * C + c0;
    for (std::size_t j = 0; j < W; ++j) a[j] += dv * f[j];
  }
  for (std::size_t j = 0; j < W; ++j) acc[j] = a[j];
}

template <class S>
inline void gather_tail(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                        const S* feat, std::size_t C, std::size_t c0, std::size_t n, S* acc) noexcept {
  for (std::size_t j = 0; j < n; ++j) acc[j] = S(0);
  for (std::size_t i = 0; i < len; ++i) {
    const S dv = depth[rd[i]];
    const S* f = feat + static_cast<std::size_t>(rf[i]) * C + c0;
    for (std::size_t j = 0; j < n; ++j) acc[j] += dv * f[j];
  }
}

// All C channels of one interval into acc[0, C).
template <class S>
inline void gather_interval(const std::int32_t* rd, const std::int32_t* rf, std::size_t len, const S* depth,
                            const S* feat, std::size_t C, S* acc) noexcept {
  constexpr std::size_t W = kSplatChunk<S>;
  std::size_t c0 = 0;
  for (; c0 + W <= C; c0 += W) gather_chunk<W>(rd, rf, len, depth, feat, C, c0, acc + c0);
  if (c0 < C) gather_tail(rd, rf, len, depth, feat, C, c0, C - c0, acc + c0);
}

// Stack scalars of the lss layout's tile (16 KB in float): a tile is one x row, a run of y cells
// and all nz * C planes.
inline constexpr std::size_t kLssTileBytes = 16384;

}  // namespace detail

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
  template <class S>
  Status splat(Span<const S> depth, Span<const S> features_nhwc, Span<S> bev) const noexcept {
    VDT_TRY(check_ready());
    VDT_TRY(detail::check_splat_io(shape_, depth, features_nhwc, true, bev));
    if (layout_ == BevLayout::bevdet) {
      splat_bevdet(depth.data(), features_nhwc.data(), bev.data());
    } else if (!splat_lss_tiled(depth.data(), features_nhwc.data(), bev.data())) {
      splat_lss_scatter(depth.data(), features_nhwc.data(), bev.data());
    }
    return {};
  }

  // The same from LSS's channel-first features (N, C, fH, fW): they are transposed into
  // features_nhwc (caller scratch of shape().feature_size() scalars) first.
  template <class S>
  Status splat_nchw(Span<const S> depth, Span<const S> features_nchw, Span<S> features_nhwc, Span<S> bev) const noexcept {
    VDT_TRY(check_ready());
    VDT_TRY(transpose_features(features_nchw, shape_, features_nhwc));
    return splat(depth, Span<const S>(features_nhwc), bev);
  }

  // The lss layout written by zeroing the whole grid and then scattering each interval's C values
  // (one per channel plane): the simple alternative to the tiled writer, kept for the benchmark.
  template <class S>
  Status splat_lss_zero_then_scatter(Span<const S> depth, Span<const S> features_nhwc, Span<S> bev) const noexcept {
    VDT_TRY(check_ready());
    if (layout_ != BevLayout::lss) return Status(Errc::invalid_argument, "splat plan: built for the bevdet layout");
    VDT_TRY(detail::check_splat_io(shape_, depth, features_nhwc, true, bev));
    splat_lss_scatter(depth.data(), features_nhwc.data(), bev.data());
    return {};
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
    ready_ = true;
  }

  Status check_ready() const noexcept {
    if (ready_) return {};
    return Status(Errc::invalid_argument, "splat plan: not built (SplatPlan::build or build_from_ranks)");
  }

  template <class S>
  void gather(std::size_t k, const S* depth, const S* feat, S* acc) const noexcept {
    const auto start = static_cast<std::size_t>(interval_starts_[k]);
    detail::gather_interval(ranks_depth_ + start, ranks_feat_ + start, static_cast<std::size_t>(interval_lengths_[k]),
                            depth, feat, static_cast<std::size_t>(shape_.channels), acc);
  }
  std::size_t interval_rank(std::size_t k) const noexcept {
    return static_cast<std::size_t>(ranks_bev_[interval_starts_[k]]);
  }

  // bevdet: ranks are output addresses / C, so the grid is written once, in order.
  template <class S>
  void splat_bevdet(const S* depth, const S* feat, S* bev) const noexcept {
    const std::size_t C = static_cast<std::size_t>(shape_.channels);
    std::size_t next = 0;  // first cell not yet written
    for (std::size_t k = 0; k < intervals_; ++k) {
      const std::size_t r = interval_rank(k);
      if (r > next) std::memset(static_cast<void*>(bev + next * C), 0, (r - next) * C * sizeof(S));
      gather(k, depth, feat, bev + r * C);
      next = r + 1;
    }
    if (shape_.cells() > next) std::memset(static_cast<void*>(bev + next * C), 0, (shape_.cells() - next) * C * sizeof(S));
  }

  // lss: tiles of one x row, ty consecutive y and all nz * C planes, accumulated on the stack and
  // copied out as contiguous runs of ty scalars per plane. false when one cell's nz * C planes do
  // not fit the tile (then splat_lss_scatter runs).
  template <class S>
  bool splat_lss_tiled(const S* depth, const S* feat, S* bev) const noexcept {
    constexpr std::size_t cap = detail::kLssTileBytes / sizeof(S);
    const auto nx = static_cast<std::size_t>(shape_.nx), ny = static_cast<std::size_t>(shape_.ny),
               nz = static_cast<std::size_t>(shape_.nz), C = static_cast<std::size_t>(shape_.channels);
    const std::size_t planes = nz * C;
    if (planes > cap) return false;
    const std::size_t ty_max = cap / planes < ny ? cap / planes : ny;
    alignas(64) S tile[cap];
    S acc[cap];  // one cell's C values (C <= planes <= cap)
    std::size_t k = 0;
    for (std::size_t ix = 0; ix < nx; ++ix) {
      for (std::size_t y0 = 0; y0 < ny; y0 += ty_max) {
        const std::size_t ty = ny - y0 < ty_max ? ny - y0 : ty_max;
        const std::size_t r_end = (ix * ny + y0 + ty) * nz;  // first rank past the tile
        S* out0 = bev + ix * ny + y0;                         // plane 0 of this tile
        const std::size_t plane_stride = nx * ny;
        if (k == intervals_ || interval_rank(k) >= r_end) {
          for (std::size_t q = 0; q < planes; ++q) std::memset(static_cast<void*>(out0 + q * plane_stride), 0, ty * sizeof(S));
          continue;
        }
        std::memset(static_cast<void*>(tile), 0, planes * ty * sizeof(S));
        for (; k < intervals_ && interval_rank(k) < r_end; ++k) {
          const std::size_t r = interval_rank(k), iz = r % nz, iy = r / nz % ny - y0;
          gather(k, depth, feat, acc);
          S* t = tile + iz * C * ty + iy;
          for (std::size_t c = 0; c < C; ++c) t[c * ty] = acc[c];
        }
        for (std::size_t q = 0; q < planes; ++q) std::memcpy(out0 + q * plane_stride, tile + q * ty, ty * sizeof(S));
      }
    }
    return true;
  }

  template <class S>
  void splat_lss_scatter(const S* depth, const S* feat, S* bev) const noexcept {
    const auto nx = static_cast<std::size_t>(shape_.nx), ny = static_cast<std::size_t>(shape_.ny),
               nz = static_cast<std::size_t>(shape_.nz), C = static_cast<std::size_t>(shape_.channels);
    std::memset(static_cast<void*>(bev), 0, shape_.bev_size() * sizeof(S));
    constexpr std::size_t kChunk = 256;
    S acc[kChunk];
    for (std::size_t k = 0; k < intervals_; ++k) {
      const std::size_t r = interval_rank(k), iz = r % nz, xy = r / nz;
      const auto start = static_cast<std::size_t>(interval_starts_[k]);
      const auto len = static_cast<std::size_t>(interval_lengths_[k]);
      // Channels in chunks of kChunk, so a wide C needs no larger stack buffer.
      for (std::size_t c0 = 0; c0 < C; c0 += kChunk) {
        const std::size_t n = C - c0 < kChunk ? C - c0 : kChunk;
        detail::gather_tail(ranks_depth_ + start, ranks_feat_ + start, len, depth, feat, C, c0, n, acc);
        for (std::size_t c = 0; c < n; ++c) bev[(iz * C + c0 + c) * nx * ny + xy] = acc[c];
      }
    }
  }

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
};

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

  Status build(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> cells) {
    VDT_TRY(shape.check());
    storage_.assign(SplatPlan::storage_size(shape), 0);
    return SplatPlan::build(shape, layout, cells, Span<std::int32_t>(storage_), plan_);
  }
  Status build_from_ranks(const SplatShape& shape, BevLayout layout, Span<const std::int32_t> ranks_bev,
                          Span<const std::int32_t> ranks_depth, Span<const std::int32_t> ranks_feat) {
    VDT_TRY(shape.check());
    storage_.assign(SplatPlan::storage_size(shape), 0);
    return SplatPlan::build_from_ranks(shape, layout, ranks_bev, ranks_depth, ranks_feat, Span<std::int32_t>(storage_),
                                       plan_);
  }
  const SplatPlan& plan() const noexcept { return plan_; }

 private:
  std::vector<std::int32_t> storage_;
  SplatPlan plan_;
};

}  // namespace vdt::bev
