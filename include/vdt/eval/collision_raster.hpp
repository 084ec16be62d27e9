// vdt/eval/collision_raster.hpp - the raster collision checks of the nuScenes planning metrics,
// index for index as ST-P3 (stp3/metrics.py PlanningMetric), UniAD (planning_metrics.py
// PlanningMetric), VAD (VAD/planner/metric_stp3.py) and BEV-Planner (fbbev/planner_head/
// metric_stp3.py) compute them: the ego footprint rasterised with skimage.draw.polygon, the box
// check (`obj_box_col`, evaluate_single_coll) and the point check (`obj_col`, evaluate_coll).
//
// Paths are in the ego frame (x forward, y left, metres; vdt/eval/frames.hpp); the occupancy is
// the canonical layout (rows along x, columns along y). Each check maps the waypoint into the
// reference's own raster (r, c) with the reference's arithmetic and reads the canonical cell
// reference_to_canonical(r, c), so it answers what the reference answers on the permuted raster.
//
// Arithmetic follows the references' dtypes. Their trajectories, dx and bx are float32 tensors, so
// a double waypoint is first rounded to float and `x / dx`, `x - bx` are float operations; adding
// the footprint cells (numpy int64) promotes to float64, so those sums are double. Indices truncate
// toward zero (`.long()`, `astype(np.int32)`), so a quotient in (-1, 0) lands in cell 0 (kept). The
// box check clips its indices to [0, N-1] (a box partly off the grid piles onto the edge cells);
// the point check skips a waypoint whose index is outside [0, N). A finite or infinite input never
// causes undefined behaviour: values are range-checked before every narrowing conversion.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/polygon.hpp"

namespace vdt::eval {

// The cells the ego box covers when the ego stands at the origin, in the references' index
// coordinates (rr longitudinal, cc lateral): skimage.draw.polygon of the four corners mapped by
// (p - bx) / dx. 32 cells at 0.5 m; 738 at BEV-Planner's 0.1 m with its 0.5 + 0.985793 m offset.
struct EgoFootprint {
  static constexpr std::size_t capacity = 1024;
  std::array<std::int32_t, capacity> rr{}, cc{};
  std::size_t count = 0;
};

// The reference raster (r, c) of `indexing` -> canonical (i, j), and back. N is the grid size;
// every map is a permutation of [0, N)^2:
//   stp3        i = r,         j = c
//   uniad       i = r,         j = N - 1 - c   (columns increase to the right)
//   vad         i = N - 1 - r, j = N - 1 - c   (rows increase backwards, columns to the right)
//   bev_planner i = c,         j = r           (rows lateral, columns forward)
constexpr void reference_to_canonical(RasterIndexing indexing, std::int32_t N, std::int32_t r, std::int32_t c,
                                      std::int32_t& i, std::int32_t& j) noexcept {
  switch (indexing) {
    case RasterIndexing::stp3: i = r; j = c; return;
    case RasterIndexing::uniad: i = r; j = N - 1 - c; return;
    case RasterIndexing::vad: i = N - 1 - r; j = N - 1 - c; return;
    case RasterIndexing::bev_planner: i = c; j = r; return;
  }
  i = r;
  j = c;
}
constexpr void canonical_to_reference(RasterIndexing indexing, std::int32_t N, std::int32_t i, std::int32_t j,
                                      std::int32_t& r, std::int32_t& c) noexcept {
  switch (indexing) {
    case RasterIndexing::stp3: r = i; c = j; return;
    case RasterIndexing::uniad: r = i; c = N - 1 - j; return;
    case RasterIndexing::vad: r = N - 1 - i; c = N - 1 - j; return;
    case RasterIndexing::bev_planner: r = j; c = i; return;
  }
  r = i;
  c = j;
}

namespace detail {

// double -> float as IEEE 754 rounds it, without the out-of-range conversion C++ leaves undefined:
// beyond FLT_MAX + half an ulp (0x1.ffffffp127) the result is infinity, below it FLT_MAX.
inline float raster_f32(double v) noexcept {
  constexpr double fmax = static_cast<double>(std::numeric_limits<float>::max());
  constexpr double overflow = 0x1.ffffffp127;
  constexpr float inf = std::numeric_limits<float>::infinity();
  if (v > fmax) return v >= overflow ? inf : std::numeric_limits<float>::max();
  if (v < -fmax) return v <= -overflow ? -inf : -std::numeric_limits<float>::max();
  return static_cast<float>(v);  // finite and in range, or NaN
}
template <class S>
inline float raster_f32(S v) noexcept {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>, "paths are float or double");
  if constexpr (std::is_same_v<S, float>) {
    return v;
  } else {
    return raster_f32(static_cast<double>(v));
  }
}

// numpy's `v.astype(np.int32)` followed by `np.clip(., 0, n - 1)`. On x86-64 numpy converts a value
// outside the int32 range (and NaN) to INT32_MIN (cvttsd2si's "integer indefinite"), which the clip
// then sends to 0, not to n - 1; this reproduces that (on aarch64 numpy saturates instead, which
// differs only for waypoints beyond ~1e8 m).
inline std::int32_t trunc_clip(double v, std::int32_t n) noexcept {
  if (!(v > -2147483649.0 && v < 2147483648.0)) return 0;
  const auto t = static_cast<std::int32_t>(v);  // toward zero, in range
  return t < 0 ? 0 : (t > n - 1 ? n - 1 : t);
}

// torch's `q.long()` with the references' `0 <= idx < n` mask: false when the index is outside.
inline bool trunc_in_range(float q, std::int32_t n, std::int32_t& idx) noexcept {
  if (!(q > -1.0f && q < static_cast<float>(n))) return false;  // NaN fails too
  idx = static_cast<std::int32_t>(q);  // (-1, 0) truncates to 0, as .long() does
  return true;
}

// numpy's round(): to nearest, ties to even (without touching the floating-point environment).
inline double round_half_even(double v) noexcept {
  if (!(std::fabs(v) < 4503599627370496.0)) return v;  // 2^52: already integral, or NaN / inf
  const double f = std::floor(v);
  const double d = v - f;  // exact below 2^52
  if (d < 0.5) return f;
  if (d > 0.5) return f + 1.0;
  return std::fmod(f, 2.0) == 0.0 ? f : f + 1.0;
}

// The references' grid constants: dx = float32(res), bx = float32(min + res / 2) (a Python double
// stored in a float32 tensor).
struct RasterGrid {
  float dx, bx;
  std::int32_t n;
};
inline RasterGrid raster_grid(const GridSpec& g) noexcept {
  return RasterGrid{raster_f32(g.resolution), raster_f32(g.min + g.resolution / 2.0), g.size};
}

inline bool raster_view_ok(const MetricConvention& conv, const OccupancyView& occ) noexcept {
  return occ.data != nullptr && conv.grid.size >= 1 && occ.size == conv.grid.size;
}

template <class S>
inline std::size_t raster_steps(Span<const S> path, const OccupancyView& occ, Span<std::uint8_t> out) noexcept {
  std::size_t steps = path.size() / 2;
  if (steps > out.size()) steps = out.size();
  const std::size_t occ_steps = occ.steps > 0 ? static_cast<std::size_t>(occ.steps) : 0;
  return steps < occ_steps ? steps : occ_steps;
}

}  // namespace detail

// The ego footprint of a convention (ego_length x ego_width, centre ego_offset ahead of the
// waypoint) on its grid, as the references build `rc`: vertices in double,
//   lon = (+-L/2 + offset - double(bx)) / double(dx),  lat = (+-W/2 - double(bx)) / double(dx),
// in the order (-L/2, +W/2), (+L/2, +W/2), (+L/2, -W/2), (-L/2, -W/2), then
// skimage.draw.polygon(rows = lon, cols = lat). BEV-Planner writes `-H/2 + 0.5 + 0.985793`, which
// rounds the lower vertex 1 ulp (1e-16 cells) apart from `-H/2 + (0.5 + 0.985793)`; no cell changes
// (tests/eval/test_raster.cpp checks every preset against skimage on the upstream expression).
// check(grid)'s error for a bad grid; invalid_argument for a non-finite or non-positive size or a
// footprint covering no cell; capacity_exceeded when more than EgoFootprint::capacity cells are covered.
inline Status make_footprint(const MetricConvention& conv, EgoFootprint& fp) noexcept {
  fp.count = 0;
  const GridSpec& g = conv.grid;
  VDT_TRY(check(g));
  if (!(std::isfinite(conv.ego_length) && conv.ego_length > 0.0 && std::isfinite(conv.ego_width) &&
        conv.ego_width > 0.0 && std::isfinite(conv.ego_offset))) {
    return Status(Errc::invalid_argument, "ego footprint: ego_length ", conv.ego_length, ", ego_width ",
                  conv.ego_width, ", ego_offset ", conv.ego_offset, " (need finite, length and width > 0)");
  }
  const detail::RasterGrid rg = detail::raster_grid(g);
  const double dx = static_cast<double>(rg.dx), bx = static_cast<double>(rg.bx);
  const double hl = conv.ego_length / 2.0, hw = conv.ego_width / 2.0, o = conv.ego_offset;
  const double lon[4] = {(-hl + o - bx) / dx, (hl + o - bx) / dx, (hl + o - bx) / dx, (-hl + o - bx) / dx};
  const double lat[4] = {(hw - bx) / dx, (hw - bx) / dx, (-hw - bx) / dx, (-hw - bx) / dx};
  std::size_t stored = 0;
  const std::size_t covered = polygon_cells(lon, lat, 4, [&](std::int64_t r, std::int64_t c) {
    if (stored < EgoFootprint::capacity) {
      // Rows and columns stay below ceil(max vertex) <= 2^52 and the count below capacity, so a
      // footprint that fits has indices of at most ~capacity magnitude; a larger one is refused.
      fp.rr[stored] = static_cast<std::int32_t>(r < 2147483647 ? r : 2147483647);
      fp.cc[stored] = static_cast<std::int32_t>(c < 2147483647 ? c : 2147483647);
    }
    ++stored;
  });
  if (covered > EgoFootprint::capacity) {
    return Status(Errc::capacity_exceeded, "ego footprint: ", covered, " cells at resolution ", g.resolution,
                  " m, more than EgoFootprint::capacity = ", EgoFootprint::capacity);
  }
  if (covered == 0) {
    return Status(Errc::invalid_argument, "ego footprint: the ", conv.ego_length, " x ", conv.ego_width,
                  " m box covers no cell of the grid (min ", g.min, ", resolution ", g.resolution, ")");
  }
  fp.count = covered;
  return Status{};
}

// Box check (`obj_box_col`): out[t] = 1 when the ego footprint placed at waypoint t hits an occupied
// cell of occupancy step t, for t < min(path.size() / 2, out.size(), occupancy.steps). Per indexing
// (x, y ego frame, rounded to float; qx = float(x / dx), qy = float(y / dx)):
//   stp3   r = trunc(qx + rr),         c = trunc(qy + cc)        (lidar x flipped: -x_right = y)
//   uniad  r = trunc(qx + rr),         c = trunc(-qy + cc)       (its two flips cancel: x_right = -y)
//   vad    r = trunc(N - (qx + rr)),   c = trunc(-qy + cc)
//   bev_planner: the footprint turned with the step's heading (below), r = trunc(qx + ra),
//          c = trunc(qy + rb), read at raster[c][r]
// all clipped to [0, N - 1]. BEV-Planner's heading (heading = waypoint_heading): th = atan2f(dy, dx)
// of the float step displacement (from the origin for step 0), 0 when torch's norm
// sqrtf(fmaf(dy, dy, dx * dx)) < float(heading_min_step); k = float(bx) / float(dx) in float; a = rr + k, b = cc + k in double;
// with sn = sinf(-th), cs = cosf(-th) its `[a, b] @ [[cs, -sn], [sn, cs]]` in double, then
// ra = round_half_even(a' - k), rb = round_half_even(b' - k). Not bit-exact with torch, by two
// bounded effects: (1) sinf/cosf here are glibc's, and torch 1.13's float32 sin/cos differ from them
// by 1 ulp on about 10 % of angles (9,928 of 100,000 random headings); with |a| up to ~500 cells a
// 1-ulp change moves a' by ~3e-5 cells, which flips a footprint cell only when a' - k lies that
// close to a half-integer: tools/check_footprint.py counts it, 11 of 100,000 random headings gave a
// different footprint (12 cells of 73.8 million), 0 of its 4,000 per run; (2) numpy may do the 2x2
// product in BLAS with FMA, an ulp of a' (a smaller effect of the same kind). check_footprint.py's
// paths agree cell for cell. axis_aligned conventions on the bev_planner indexing use the unrotated
// footprint (th = 0 gives it exactly: a' - k = rr).
// box_cells() visits the canonical cells (i, j) the footprint covers at step t (each footprint
// cell once, so clipped cells may repeat) and stops early when visit(i, j) returns true;
// box_collisions() reads them in the occupancy. Callers check shapes and finiteness
// (MetricAccumulator does); on an occupancy whose size is not the grid's, or a null one, every
// step is 0 and nothing is read; box_cells() visits nothing for t >= path.size() / 2.
template <class S, class Visit>
void box_cells(const MetricConvention& conv, const EgoFootprint& fp, Span<const S> path, std::size_t t,
               Visit&& visit) noexcept {
  if (t >= path.size() / 2 || conv.grid.size < 1) return;
  const detail::RasterGrid g = detail::raster_grid(conv.grid);
  const std::int32_t n = g.n;
  const std::size_t cells = fp.count < EgoFootprint::capacity ? fp.count : EgoFootprint::capacity;
  const RasterIndexing ix = conv.indexing;
  const float x = detail::raster_f32(path[2 * t]);
  const float y = detail::raster_f32(path[2 * t + 1]);
  const double qx = static_cast<double>(x / g.dx);
  const double qy = static_cast<double>(y / g.dx);
  const double qmy = static_cast<double>(-y / g.dx);
  // BEV-Planner's rotation of the footprint (the identity when axis_aligned or th = 0).
  const float k = g.bx / g.dx;
  const double kd = static_cast<double>(k);
  double sn = 0.0, cs = 1.0;
  if (ix == RasterIndexing::bev_planner && conv.heading == EgoHeading::waypoint_heading) {
    const float px = t == 0 ? 0.0f : detail::raster_f32(path[2 * t - 2]);  // the ego at the origin before step 0
    const float py = t == 0 ? 0.0f : detail::raster_f32(path[2 * t - 1]);
    const float ddx = x - px, ddy = y - py;
    float th = 0.0f;
    // torch 1.13's float32 `delta.norm()` of a 2-vector is sqrtf(fmaf(dy, dy, dx * dx)) (its vectorised
    // norm kernel accumulates with FMA; 20,000 of 20,000 random vectors on x86-64), which differs from
    // sqrtf(dx*dx + dy*dy) within an ulp of 1 m: (0.28, 0.96) has norm 0.99999994 there, not 1.
    const float norm = std::sqrt(std::fma(ddy, ddy, ddx * ddx));
    if (!(norm < detail::raster_f32(conv.heading_min_step))) th = std::atan2(ddy, ddx);
    sn = static_cast<double>(std::sin(-th));
    cs = static_cast<double>(std::cos(-th));
  }
  for (std::size_t q = 0; q < cells; ++q) {
    const double rr = static_cast<double>(fp.rr[q]), cc = static_cast<double>(fp.cc[q]);
    std::int32_t r = 0, c = 0, i = 0, j = 0;
    switch (ix) {
      case RasterIndexing::stp3:
        r = detail::trunc_clip(qx + rr, n);
        c = detail::trunc_clip(qy + cc, n);
        break;
      case RasterIndexing::uniad:
        r = detail::trunc_clip(qx + rr, n);
        c = detail::trunc_clip(qmy + cc, n);
        break;
      case RasterIndexing::vad:
        r = detail::trunc_clip(static_cast<double>(n) - (qx + rr), n);
        c = detail::trunc_clip(qmy + cc, n);
        break;
      case RasterIndexing::bev_planner: {
        const double a = rr + kd, b = cc + kd;
        const double ar = a * cs + b * sn;
        const double br = -(a * sn) + b * cs;
        const double ra = detail::round_half_even(ar - kd), rb = detail::round_half_even(br - kd);
        r = detail::trunc_clip(qy + rb, n);  // the reference reads raster[lateral][forward]
        c = detail::trunc_clip(qx + ra, n);
        break;
      }
    }
    reference_to_canonical(ix, n, r, c, i, j);
    if (visit(i, j)) return;
  }
}

template <class S>
void box_collisions(const MetricConvention& conv, const EgoFootprint& fp, Span<const S> path, OccupancyView occupancy,
                    Span<std::uint8_t> out) noexcept {
  for (std::size_t t = 0; t < out.size(); ++t) out[t] = 0;
  if (!detail::raster_view_ok(conv, occupancy)) return;
  const std::size_t steps = detail::raster_steps(path, occupancy, out);
  for (std::size_t t = 0; t < steps; ++t) {
    const int ti = static_cast<int>(t);
    std::uint8_t hit = 0;
    box_cells(conv, fp, path, t, [&](std::int32_t i, std::int32_t j) {
      hit = occupancy.at(ti, i, j) != 0 ? 1 : 0;
      return hit != 0;
    });
    out[t] = hit;
  }
}

// Point check (`obj_col`): out[t] = 1 when the cell under waypoint t itself is occupied; a waypoint
// whose index falls outside [0, N) is skipped (0), as the references' mask m1 skips it. Per indexing
// (float math throughout; x, y ego frame rounded to float, bx, dx the grid's float constants):
//   stp3         row = trunc((x - bx) / dx),     col = trunc((y - bx) / dx)
//   uniad        row = trunc((x - bx) / dx),     col = trunc((-y - bx) / dx)
//   vad          h = float(-bx) / 2 (VAD halves bx: its point check reads 25 m off at 0.5 m, kept),
//                row = trunc((h - x) / dx),      col = trunc((h + -y) / dx)
//   bev_planner  xi = trunc((-bx + x) / dx),     yi = trunc((-bx + y) / dx), read at raster[yi][xi]
// Same caller contract as box_collisions.
template <class S>
void point_collisions(const MetricConvention& conv, Span<const S> path, OccupancyView occupancy,
                      Span<std::uint8_t> out) noexcept {
  for (std::size_t t = 0; t < out.size(); ++t) out[t] = 0;
  if (!detail::raster_view_ok(conv, occupancy)) return;
  const std::size_t steps = detail::raster_steps(path, occupancy, out);
  const detail::RasterGrid g = detail::raster_grid(conv.grid);
  const std::int32_t n = g.n;
  const RasterIndexing ix = conv.indexing;
  const float h = -g.bx / 2.0f;
  for (std::size_t t = 0; t < steps; ++t) {
    const float x = detail::raster_f32(path[2 * t]);
    const float y = detail::raster_f32(path[2 * t + 1]);
    float qr = 0.0f, qc = 0.0f;
    switch (ix) {
      case RasterIndexing::stp3: qr = (x - g.bx) / g.dx; qc = (y - g.bx) / g.dx; break;
      case RasterIndexing::uniad: qr = (x - g.bx) / g.dx; qc = (-y - g.bx) / g.dx; break;
      case RasterIndexing::vad: qr = (h - x) / g.dx; qc = (h + -y) / g.dx; break;
      case RasterIndexing::bev_planner: qr = (-g.bx + y) / g.dx; qc = (-g.bx + x) / g.dx; break;  // [yi][xi]
    }
    std::int32_t r = 0, c = 0, i = 0, j = 0;
    if (!detail::trunc_in_range(qr, n, r) || !detail::trunc_in_range(qc, n, c)) continue;
    reference_to_canonical(ix, n, r, c, i, j);
    out[t] = occupancy.at(static_cast<int>(t), i, j) != 0 ? 1 : 0;
  }
}

// Whole rasters, steps x N x N, between the canonical layout and a reference's (for tests and for
// reading a reference-layout occupancy): reference[t][r][c] = canonical[t][i][j] with (i, j) =
// reference_to_canonical(r, c). shape_mismatch when a span does not hold steps * N * N cells.
inline Status canonical_to_reference_raster(RasterIndexing indexing, OccupancyView canonical,
                                            Span<std::uint8_t> reference) noexcept {
  const std::int32_t n = canonical.size;
  if (canonical.data == nullptr || canonical.steps < 0 || n < 1) {
    return Status(Errc::invalid_argument, "canonical raster: ", canonical.steps, " steps of ", n, " x ", n,
                  canonical.data == nullptr ? " with no data" : "");
  }
  const std::size_t plane = static_cast<std::size_t>(n) * static_cast<std::size_t>(n);
  const std::size_t need = static_cast<std::size_t>(canonical.steps) * plane;
  if (reference.size() != need) {
    return Status(Errc::shape_mismatch, "reference raster: expected ", canonical.steps, " x ", n, " x ", n,
                  " = ", need, " cells, got ", reference.size());
  }
  for (std::int32_t t = 0; t < canonical.steps; ++t) {
    for (std::int32_t r = 0; r < n; ++r) {
      for (std::int32_t c = 0; c < n; ++c) {
        std::int32_t i = 0, j = 0;
        reference_to_canonical(indexing, n, r, c, i, j);
        reference[static_cast<std::size_t>(t) * plane + static_cast<std::size_t>(r) * static_cast<std::size_t>(n) +
                  static_cast<std::size_t>(c)] = canonical.at(t, i, j);
      }
    }
  }
  return Status{};
}

inline Status reference_to_canonical_raster(RasterIndexing indexing, Span<const std::uint8_t> reference,
                                            std::int32_t steps, std::int32_t n,
                                            Span<std::uint8_t> canonical) noexcept {
  if (steps < 0 || n < 1) {
    return Status(Errc::invalid_argument, "reference raster: ", steps, " steps of ", n, " x ", n);
  }
  const std::size_t plane = static_cast<std::size_t>(n) * static_cast<std::size_t>(n);
  const std::size_t need = static_cast<std::size_t>(steps) * plane;
  if (reference.size() != need || canonical.size() != need) {
    return Status(Errc::shape_mismatch, "raster permutation: expected ", steps, " x ", n, " x ", n, " = ", need,
                  " cells, got ", reference.size(), " (reference) and ", canonical.size(), " (canonical)");
  }
  for (std::size_t t = 0; t < static_cast<std::size_t>(steps); ++t) {
    for (std::int32_t r = 0; r < n; ++r) {
      for (std::int32_t c = 0; c < n; ++c) {
        std::int32_t i = 0, j = 0;
        reference_to_canonical(indexing, n, r, c, i, j);
        canonical[t * plane + static_cast<std::size_t>(i) * static_cast<std::size_t>(n) + static_cast<std::size_t>(j)] =
            reference[t * plane + static_cast<std::size_t>(r) * static_cast<std::size_t>(n) +
                      static_cast<std::size_t>(c)];
      }
    }
  }
  return Status{};
}

}  // namespace vdt::eval
