// vdt/bev/geometry.hpp - LSS's frustum, its ego-frame geometry and the voxel cell of every point
// (nv-tlabs/lift-splat-shoot src/models.py create_frustum, get_geometry, voxel_pooling's index).
//
//   create_frustum  (D, fH, fW, 3) of (u, v, d): u = linspace(0, final_w - 1, fW), v = linspace(0,
//                   final_h - 1, fH) (pixel positions of the augmented image, not cell centres),
//                   d = arange(dbound), bit for bit as torch 1.13 computes them on the CPU
//   get_geometry    (N, D, fH, fW, 3) ego xyz: q = post_rot^-1 (p - post_tran),
//                   r = (q_x q_z, q_y q_z, q_z), P = (rot K^-1) r + trans
//   voxel_cells     per point (ix * ny + iy) * nz + iz, or -1 outside the grid; Voxelize::trunc is
//                   LSS's `.long()` of (P - (bx - dx/2)) / dx with bx, dx in float32, floor the
//                   geometric grid
// All three write into caller storage and never allocate. See docs/bev.md for the frames, the
// linspace rule and the trunc/floor quirk.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include <Eigen/Core>

#include "vdt/bev/camera.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

namespace detail {

// torch's CPU range kernels (aten/src/ATen/native/cpu/RangeFactoriesKernel.cpp) fill the output
// with cpu_serial_kernel_vec: blocks of two 256-bit vectors (2 * 32 / sizeof(S) elements) while a
// whole block fits, each vector being base + j * step with base the scalar formula at the
// vector's first index, then the scalar formula for the rest. On AVX2 builds (this is what
// torch 1.13 dispatches on x86-64 with AVX2) the scalar formula is compiled to one fused
// multiply-add. We reproduce that per index, so any element can be computed on its own.
template <class S>
constexpr long long torch_vector_size() noexcept {
  return static_cast<long long>(32 / sizeof(S));
}

// Keeps a product from being fused into the following addition (-ffp-contract=fast with FMA
// hardware would otherwise change the rounding torch's vector lanes have).
template <class S>
S unfused_product(S a, S b) noexcept {
  volatile S p = a * b;
  return p;
}

// Element i of torch.linspace(start, end, steps, dtype=S): step = (end - start) / (steps - 1) in S;
// start + step * i for i < steps / 2, else end - step * (steps - 1 - i), each one rounding (FMA).
// (Exact below torch's parallel grain size of 32768 elements; larger outputs are split across
// threads, each part starting its own vector blocks. Frustum axes are far shorter.)
template <class S>
S torch_linspace(S start, S end, long long steps, long long i) noexcept {
  if (steps == 1) return start;
  const S step = (end - start) / static_cast<S>(steps - 1);
  const long long halfway = steps / 2;
  auto scalar = [&](long long k) -> S {
    return k < halfway ? std::fma(step, static_cast<S>(k), start) : std::fma(-step, static_cast<S>(steps - 1 - k), end);
  };
  const long long v = torch_vector_size<S>();
  const long long vectorised = steps / (2 * v) * (2 * v);
  if (i >= vectorised) return scalar(i);
  const long long first = i - i % v;
  return scalar(first) + unfused_product(static_cast<S>(i - first), step);
}

// Element i of torch.arange(start, end, step, dtype=S), n = its length (start, step in double, the
// CPU kernel's accumulation type for float and double): base and the scalar elements are
// start + step * k, a vector lane base + j * step with base rounded to S first, all in double with
// one rounding each (FMA), then rounded to S. (Unlike linspace's lanes, arange's are fused:
// measured against torch 1.13, which it matches for float and double.)
template <class S>
S torch_arange(double start, double step, long long n, long long i) noexcept {
  const long long v = torch_vector_size<S>();
  const long long vectorised = n / (2 * v) * (2 * v);
  if (i >= vectorised) return static_cast<S>(std::fma(step, static_cast<double>(i), start));
  const long long first = i - i % v;
  const auto base = static_cast<S>(std::fma(step, static_cast<double>(first), start));
  return static_cast<S>(std::fma(static_cast<double>(i - first), step, static_cast<double>(base)));
}

// a * x with torch's small-matrix kernel order ((a0 x0 + a1 x1) + a2 x2), the order LSS's batched
// 3x3 matmuls run in (at::bmm's naive kernel below 400 multiply-adds).
template <class S>
Vec3<S> matvec(const Mat3<S>& a, S x0, S x1, S x2) noexcept {
  Vec3<S> y;
  for (int r = 0; r < 3; ++r) {
    S acc = a(r, 0) * x0;
    acc += a(r, 1) * x1;
    acc += a(r, 2) * x2;
    y(r) = acc;
  }
  return y;
}

template <class S>
Mat3<S> matmul(const Mat3<S>& a, const Mat3<S>& b) noexcept {
  Mat3<S> c;
  for (int j = 0; j < 3; ++j) c.col(j) = matvec(a, b(0, j), b(1, j), b(2, j));
  return c;
}

inline Status check_points_size(std::size_t got, std::size_t cams, const GridSpec& grid, const char* what) noexcept {
  std::size_t want = 0;
  if (!checked_mul(cams, grid.points_per_camera(), want) || !checked_mul(want, std::size_t{3}, want)) {
    return Status(Errc::capacity_exceeded, what, ": ", cams, " cameras x ", grid.points_per_camera(),
                  " points x 3 overflows size_t");
  }
  if (got == want) return {};
  return Status(Errc::shape_mismatch, what, " has ", got, " elements, expected N x D x fH x fW x 3 = ", cams, " x ",
                grid.depth_bins(), " x ", grid.feature_h(), " x ", grid.feature_w(), " x 3 = ", want);
}

}  // namespace detail

// LSS's frustum (D, fH, fW, 3) of (u, v, d), exactly as create_frustum builds it in float32 with
// torch 1.13 (S = float); S = double gives torch's float64 linspace/arange.
template <class S>
Status create_frustum(const GridSpec& grid, Span<S> frustum /* (D, fH, fW, 3): u, v, d */) noexcept {
  VDT_TRY(grid.check());
  const long long D = grid.depth_bins(), fH = grid.feature_h(), fW = grid.feature_w();
  const std::size_t want = grid.points_per_camera() * 3;
  if (frustum.size() != want) {
    return Status(Errc::shape_mismatch, "frustum has ", frustum.size(), " elements, expected D x fH x fW x 3 = ", D,
                  " x ", fH, " x ", fW, " x 3 = ", want);
  }
  const S u_end = static_cast<S>(grid.final_w - 1), v_end = static_cast<S>(grid.final_h - 1);
  std::size_t o = 0;
  for (long long d = 0; d < D; ++d) {
    const S depth = detail::torch_arange<S>(grid.d.lower, grid.d.step, D, d);
    for (long long h = 0; h < fH; ++h) {
      const S v = detail::torch_linspace<S>(S(0), v_end, fH, h);
      for (long long w = 0; w < fW; ++w) {
        frustum[o++] = detail::torch_linspace<S>(S(0), u_end, fW, w);
        frustum[o++] = v;
        frustum[o++] = depth;
      }
    }
  }
  return {};
}

// One camera's get_geometry, precomputed once per calibration: post_rot^-1 and
// combine = rot K^-1 (LSS: rots.matmul(torch.inverse(intrins))), the 3x3 inverses by LU with
// partial pivoting as torch.inverse, the product in torch's order.
template <class S>
struct CameraGeometry {
  Mat3<S> post_rot_inv;
  Vec3<S> post_tran;
  Mat3<S> combine;
  Vec3<S> trans;

  // The ego point of augmented-image pixel (u, v) at depth d, in LSS's operation order.
  Vec3<S> ego_point(S u, S v, S d) const noexcept {
    const Vec3<S> q = detail::matvec(post_rot_inv, u - post_tran(0), v - post_tran(1), d - post_tran(2));
    Vec3<S> p = detail::matvec(combine, q(0) * q(2), q(1) * q(2), q(2));
    p += trans;
    return p;
  }
};

// check_camera, then the precomputation; the message names the camera index.
template <class S>
Status prepare_geometry(const Camera<S>& cam, int index, CameraGeometry<S>& out) noexcept {
  VDT_TRY(check_camera(cam, index));
  Mat3<S> k_inv;
  // check_camera has established both are invertible, so these succeed.
  if (!detail::lu_inverse3(cam.post_rot, out.post_rot_inv) || !detail::lu_inverse3(cam.intrins, k_inv)) {
    return Status(Errc::invalid_argument, "camera ", index, ": a matrix is singular");
  }
  out.post_tran = cam.post_tran;
  out.combine = detail::matmul(cam.rot, k_inv);
  out.trans = cam.trans;
  return {};
}

namespace detail {
// ego_point for the columns u[0, wn) of one frustum row (v, d fixed), written as plain scalar
// arithmetic in the same operation order so the compiler can vectorise across columns.
template <class S>
void geometry_row(const CameraGeometry<S>& g, const S* u, long long wn, S v, S d, S* out) noexcept {
  const S a1 = v - g.post_tran(1), a2 = d - g.post_tran(2);
  const S p00 = g.post_rot_inv(0, 0), p01 = g.post_rot_inv(0, 1), p02 = g.post_rot_inv(0, 2);
  const S p10 = g.post_rot_inv(1, 0), p11 = g.post_rot_inv(1, 1), p12 = g.post_rot_inv(1, 2);
  const S p20 = g.post_rot_inv(2, 0), p21 = g.post_rot_inv(2, 1), p22 = g.post_rot_inv(2, 2);
  const S c00 = g.combine(0, 0), c01 = g.combine(0, 1), c02 = g.combine(0, 2);
  const S c10 = g.combine(1, 0), c11 = g.combine(1, 1), c12 = g.combine(1, 2);
  const S c20 = g.combine(2, 0), c21 = g.combine(2, 1), c22 = g.combine(2, 2);
  const S t0 = g.trans(0), t1 = g.trans(1), t2 = g.trans(2), pt0 = g.post_tran(0);
  for (long long k = 0; k < wn; ++k) {
    const S a0 = u[k] - pt0;
    S q0 = p00 * a0;
    q0 += p01 * a1;
    q0 += p02 * a2;
    S q1 = p10 * a0;
    q1 += p11 * a1;
    q1 += p12 * a2;
    S q2 = p20 * a0;
    q2 += p21 * a1;
    q2 += p22 * a2;
    const S r0 = q0 * q2, r1 = q1 * q2;
    S x = c00 * r0;
    x += c01 * r1;
    x += c02 * q2;
    S y = c10 * r0;
    y += c11 * r1;
    y += c12 * q2;
    S z = c20 * r0;
    z += c21 * r1;
    z += c22 * q2;
    out[3 * k] = x + t0;
    out[3 * k + 1] = y + t1;
    out[3 * k + 2] = z + t2;
  }
}
}  // namespace detail

// LSS's get_geometry for N cameras: points (N, D, fH, fW, 3), the ego xyz of every frustum point.
// Matches torch (float32) up to the rounding of the two 3x3 inverses (ours LU in S, LAPACK's in
// torch); see docs/bev.md for the tolerance. On error, `points` is unspecified.
template <class S>
Status get_geometry(const GridSpec& grid, Span<const Camera<S>> cams,
                    Span<S> points /* (N, D, fH, fW, 3) ego xyz */) noexcept {
  VDT_TRY(grid.check());
  VDT_TRY(detail::check_points_size(points.size(), cams.size(), grid, "points"));
  const long long D = grid.depth_bins(), fH = grid.feature_h(), fW = grid.feature_w();
  const S u_end = static_cast<S>(grid.final_w - 1), v_end = static_cast<S>(grid.final_h - 1);
  // The u positions of a block of columns, computed once per block (std::fma is a library call
  // on targets without FMA instructions) in a fixed stack buffer.
  constexpr long long block = 64;
  S u[block];
  for (std::size_t n = 0; n < cams.size(); ++n) {
    CameraGeometry<S> prepared;
    VDT_TRY(prepare_geometry(cams[n], static_cast<int>(n), prepared));
    const CameraGeometry<S> g = prepared;  // a copy whose address never escapes: kept in registers
    S* const out = points.data() + n * grid.points_per_camera() * 3;
    for (long long w0 = 0; w0 < fW; w0 += block) {
      const long long wn = fW - w0 < block ? fW - w0 : block;
      for (long long k = 0; k < wn; ++k) u[k] = detail::torch_linspace<S>(S(0), u_end, fW, w0 + k);
      for (long long d = 0; d < D; ++d) {
        const S depth = detail::torch_arange<S>(grid.d.lower, grid.d.step, D, d);
        for (long long h = 0; h < fH; ++h) {
          const S v = detail::torch_linspace<S>(S(0), v_end, fH, h);
          detail::geometry_row(g, u, wn, v, depth, out + static_cast<std::size_t>(((d * fH + h) * fW + w0) * 3));
        }
      }
    }
  }
  return {};
}

// One axis of voxel_cells: the offset and the cell size as LSS holds them (gen_dx_bx makes
// dx = step and bx = lower + step / 2 float32 tensors; voxel_pooling subtracts bx - dx / 2, both
// in float32), so q = (p - lower_s) / step_s rounds as LSS's does for S = float.
template <class S>
struct VoxelAxis {
  S lower;
  S step;
  int n;
  static VoxelAxis from(const Bound& b, int cells) noexcept {
    const auto dx = static_cast<S>(b.step);
    const auto bx = static_cast<S>(b.lower + b.step / 2.0);
    return {static_cast<S>(bx - dx / S(2)), dx, cells};
  }
  // The index along the axis, or -1 when the point is outside (NaN compares false: outside).
  int index(S p, Voxelize mode) const noexcept {
    const S q = (p - lower) / step;
    const auto ns = static_cast<S>(n);
    const bool inside = mode == Voxelize::trunc ? (q > S(-1) && q < ns) : (q >= S(0) && q < ns);
    // In (-1, n) the cast truncates toward zero, which is trunc (and floor for q >= 0); it is
    // only reached there, so it is always defined.
    return inside ? static_cast<int>(q) : -1;
  }
};

// The cell of every point (points (P, 3) ego xyz, cells (P)): (ix * ny + iy) * nz + iz, LSS's rank
// order with x slowest, or -1 when the point is outside the grid (LSS drops it). A non-finite
// point is an error naming its index; on error, `cells` is unspecified.
template <class S>
Status voxel_cells(const GridSpec& grid, Voxelize mode, Span<const S> points /* (P, 3) ego xyz */,
                   Span<std::int32_t> cells /* (P) */) noexcept {
  VDT_TRY(grid.check());
  if (points.size() % 3 != 0) {
    return Status(Errc::shape_mismatch, "points has ", points.size(), " elements, not a multiple of 3 (xyz)");
  }
  if (cells.size() != points.size() / 3) {
    return Status(Errc::shape_mismatch, "cells has ", cells.size(), " elements, expected one per point: ",
                  points.size() / 3);
  }
  const auto ax = VoxelAxis<S>::from(grid.x, grid.nx());
  const auto ay = VoxelAxis<S>::from(grid.y, grid.ny());
  const auto az = VoxelAxis<S>::from(grid.z, grid.nz());
  for (std::size_t i = 0; i < cells.size(); ++i) {
    const S x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
      return Status(Errc::not_finite, "point ", i, " (", x, ", ", y, ", ", z, ") is not finite");
    }
    const int ix = ax.index(x, mode), iy = ay.index(y, mode), iz = az.index(z, mode);
    // GridSpec::check() bounds nx * ny * nz by INT32_MAX, so the rank cannot wrap.
    cells[i] = (ix < 0 || iy < 0 || iz < 0) ? -1 : (ix * ay.n + iy) * az.n + iz;
  }
  return {};
}

// The default voxelisation, Voxelize::floor (the geometric grid; also Voxelize{}).
template <class S>
Status voxel_cells(const GridSpec& grid, Span<const S> points /* (P, 3) ego xyz */,
                   Span<std::int32_t> cells /* (P) */) noexcept {
  return voxel_cells(grid, Voxelize::floor, points, cells);
}

}  // namespace vdt::bev
