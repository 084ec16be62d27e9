// vdt/bev/grid.hpp - the BEV grid and the depth bins in LSS's terms (xbound, ybound, zbound,
// dbound as [lower, upper, step], final_dim, downsample), at run time (GridSpec) or at compile
// time (FixedGrid<Config>, whose sizes are constexpr so firmware can size storage statically).
//
// Sizes follow LSS exactly (docs/bev.md):
//   nx, ny, nz    = long((upper - lower) / step) in double       (src/tools.py gen_dx_bx)
//   depth_bins D  = len(torch.arange(lower, upper, step))
//                 = ceil((upper - lower) / step) in double       (torch's arange size rule)
//   fH, fW        = final_h / downsample, final_w / downsample   (LiftSplatShoot.__init__)
// A cell is (ix * ny + iy) * nz + iz (LSS's order, x slowest) and must fit an int32.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

// LSS's [lower, upper, step] of one axis (metres; for dbound, depth in metres along the ray).
struct Bound {
  double lower, upper, step;
};

// How a point's coordinate becomes a cell index along an axis, q = (p - lower) / step:
//   floor  floor(q), kept when 0 <= q < n: the geometrically correct grid, the default;
//   trunc  trunc(q) (toward zero), kept when -1 < q < n: LSS/BEVDet's `.long()`, bit-compatible
//          with them, so cell 0 also takes q in (-1, 0) (x in (-50.5, -50) for LSS's grid).
enum class Voxelize { floor, trunc };

namespace detail {
// (upper - lower) / step, the axis extent in steps, in double as LSS's Python computes it; NaN
// when the bound is not a valid one (check() says which field).
constexpr double axis_steps(const Bound& b) noexcept {
  // NaN compares false, so a NaN field fails here too.
  if (!(b.step > 0) || !(b.upper > b.lower)) return std::numeric_limits<double>::quiet_NaN();
  return (b.upper - b.lower) / b.step;
}
// long(q) of Python for q >= 0 (truncation); 0 for NaN or anything past int32.
constexpr int trunc_count(double q) noexcept {
  return (q >= 0 && q < 2147483648.0) ? static_cast<int>(q) : 0;
}
// ceil(q) for q >= 0 that fits an int32, else 0 (constexpr: std::ceil is not in C++17).
constexpr int ceil_count(double q) noexcept {
  if (!(q >= 0 && q <= 2147483647.0)) return 0;
  const int t = static_cast<int>(q);
  return static_cast<double>(t) < q ? t + 1 : t;
}
constexpr std::size_t size_of(int v) noexcept { return v < 0 ? 0 : static_cast<std::size_t>(v); }
constexpr bool bound_finite(const Bound& b) noexcept {
  // |v| <= DBL_MAX is false for NaN and infinities; written without <cmath> so it is constexpr.
  return b.lower - b.lower == 0 && b.upper - b.upper == 0 && b.step - b.step == 0;
}
}  // namespace detail

// The run-time grid; the defaults are LSS's (src/train.py): a 200 x 200 x 1 grid of 0.5 m cells
// over [-50, 50) m, depth bins 4, 5, ..., 44 m (D = 41), a 128 x 352 network input and a stride
// 16 feature map (8 x 22).
struct GridSpec {
  Bound x{-50, 50, 0.5}, y{-50, 50, 0.5}, z{-10, 10, 20}, d{4, 45, 1};
  int final_h = 128, final_w = 352, downsample = 16;

  constexpr int nx() const noexcept { return detail::trunc_count(detail::axis_steps(x)); }
  constexpr int ny() const noexcept { return detail::trunc_count(detail::axis_steps(y)); }
  constexpr int nz() const noexcept { return detail::trunc_count(detail::axis_steps(z)); }
  constexpr int depth_bins() const noexcept { return detail::ceil_count(detail::axis_steps(d)); }
  constexpr int feature_h() const noexcept { return downsample > 0 ? final_h / downsample : 0; }
  constexpr int feature_w() const noexcept { return downsample > 0 ? final_w / downsample : 0; }
  // D * fH * fW: the frustum points of one camera (SIZE_MAX when it overflows; check() refuses
  // such a grid).
  constexpr std::size_t points_per_camera() const noexcept {
    return mul_sat(mul_sat(detail::size_of(depth_bins()), detail::size_of(feature_h())), detail::size_of(feature_w()));
  }
  // nx * ny * nz: the BEV cells (one channel, one z slice each times nz).
  constexpr std::size_t cells() const noexcept {
    return mul_sat(mul_sat(detail::size_of(nx()), detail::size_of(ny())), detail::size_of(nz()));
  }

  // invalid_argument naming the first bad field ("zbound: step 0 must be positive"), or
  // capacity_exceeded when the cells do not fit int32 cell indices.
  Status check() const noexcept {
    const Bound* bounds[4] = {&x, &y, &z, &d};
    const char* names[4] = {"xbound", "ybound", "zbound", "dbound"};
    for (int i = 0; i < 4; ++i) {
      const Bound& b = *bounds[i];
      if (!detail::bound_finite(b)) {
        return Status(Errc::invalid_argument, names[i], ": [", b.lower, ", ", b.upper, ", ", b.step,
                      "] must be finite");
      }
      if (!(b.step > 0)) return Status(Errc::invalid_argument, names[i], ": step ", b.step, " must be positive");
      if (!(b.upper > b.lower)) {
        return Status(Errc::invalid_argument, names[i], ": upper ", b.upper, " must be greater than lower ", b.lower);
      }
      const double q = detail::axis_steps(b);
      if (q >= 2147483647.0) {
        return Status(Errc::capacity_exceeded, names[i], ": (upper - lower) / step = ", q,
                      " cells along the axis exceed int32");
      }
      if (i < 3 && q < 1) {
        return Status(Errc::invalid_argument, names[i], ": (upper - lower) / step = ", q,
                      " is less than one cell");
      }
    }
    if (downsample < 1) return Status(Errc::invalid_argument, "downsample ", downsample, " must be positive");
    if (final_h < 1 || final_w < 1) {
      return Status(Errc::invalid_argument, "final_dim ", final_h, " x ", final_w, " must be positive");
    }
    // LSS floor-divides (ogfH // downsample); we refuse instead: a trunk's stride-2 convolutions
    // (kernel 3, padding 1) give ceil(final / downsample) rows, so 900 x 1600 at stride 16 has a
    // 57 x 100 feature map and LSS's 56 x 100 frustum would not match it.
    if (final_h % downsample != 0 || final_w % downsample != 0) {
      return Status(Errc::invalid_argument, "downsample ", downsample, " does not divide final_dim ", final_h, " x ",
                    final_w);
    }
    if (mul_sat(points_per_camera(), std::size_t{3}) > max_elements) {
      return Status(Errc::capacity_exceeded, "frustum: D x fH x fW x 3 = ", depth_bins(), " x ", feature_h(), " x ",
                    feature_w(), " x 3 exceeds the limit of ", max_elements, " elements");
    }
    const double cell_count = static_cast<double>(nx()) * ny() * nz();
    if (cell_count > 2147483647.0) {
      return Status(Errc::capacity_exceeded, "grid ", nx(), " x ", ny(), " x ", nz(), " = ", cell_count,
                    " cells exceeds the int32 cell index range");
    }
    return {};
  }
};

// LSS's default grid as a compile-time config: derive from it and override what changes, e.g.
//   struct MultiZ : LssGridConfig { static constexpr Bound z{-10, 10, 5}; };
// then FixedGrid<MultiZ>::cells is a constant expression.
struct LssGridConfig {
  static constexpr Bound x{-50, 50, 0.5}, y{-50, 50, 0.5}, z{-10, 10, 20}, d{4, 45, 1};
  static constexpr int final_h = 128, final_w = 352, downsample = 16;
};

// The GridSpec of a compile-time config (the one conversion, so both forms size alike).
template <class Config>
constexpr GridSpec grid_spec() noexcept {
  GridSpec g;
  g.x = Config::x;
  g.y = Config::y;
  g.z = Config::z;
  g.d = Config::d;
  g.final_h = Config::final_h;
  g.final_w = Config::final_w;
  g.downsample = Config::downsample;
  return g;
}

// The sizes of a compile-time grid as constants; a nonsensical config fails to compile with a
// message naming the field.
template <class Config>
struct FixedGrid {
  static constexpr GridSpec spec = grid_spec<Config>();
  static_assert(Config::x.step > 0 && Config::y.step > 0 && Config::z.step > 0 && Config::d.step > 0,
                "FixedGrid: every bound's step must be positive");
  static_assert(Config::x.upper > Config::x.lower, "FixedGrid: xbound upper must exceed lower");
  static_assert(Config::y.upper > Config::y.lower, "FixedGrid: ybound upper must exceed lower");
  static_assert(Config::z.upper > Config::z.lower, "FixedGrid: zbound upper must exceed lower");
  static_assert(Config::d.upper > Config::d.lower, "FixedGrid: dbound upper must exceed lower");
  static_assert(Config::downsample > 0 && Config::final_h > 0 && Config::final_w > 0,
                "FixedGrid: final_dim and downsample must be positive");
  static_assert(Config::final_h % Config::downsample == 0 && Config::final_w % Config::downsample == 0,
                "FixedGrid: downsample must divide final_dim");
  static_assert(spec.nx() >= 1 && spec.ny() >= 1 && spec.nz() >= 1 && spec.depth_bins() >= 1,
                "FixedGrid: every axis needs at least one cell (and at most INT32_MAX)");
  static_assert(static_cast<double>(spec.nx()) * spec.ny() * spec.nz() <= 2147483647.0,
                "FixedGrid: nx * ny * nz must fit the int32 cell index");

  static constexpr int nx = spec.nx(), ny = spec.ny(), nz = spec.nz();
  static constexpr int depth_bins = spec.depth_bins();
  static constexpr int feature_h = spec.feature_h(), feature_w = spec.feature_w();
  static constexpr std::size_t points_per_camera = spec.points_per_camera();
  static constexpr std::size_t cells = spec.cells();
};

}  // namespace vdt::bev
