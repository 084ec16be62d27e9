// vdt/bev/splat.hpp - LSS's splat (voxel_pooling) as the direct reference loop, the two BEV
// output layouts, and the checks every splat shares.
//
// Every frustum point p = (n, d, h, w) of N cameras carries a voxel cell (bev/geometry.hpp's
// voxel_cells: cell = (ix * ny + iy) * nz + iz, or -1 when dropped) and contributes
// depth[p] * features[n, :, h, w] to that cell. LSS computes the sum with a sort and a prefix sum
// (QuickCumsum, src/tools.py); splat_reference() adds each product straight into its cell, in
// the order of p, which is the exact sum up to one rounding per addition (docs/bev.md, "Splat").
// bev/splat_plan.hpp is the fast path with the same per-cell summation order.
//
// Output layouts (BevLayout):
//   lss     (Z * C, X, Y): channel z * C + c, rows = ego x, cols = ego y; LSS's final
//           (B, C, Z, X, Y) with Z folded into channels by `torch.cat(final.unbind(dim=2), 1)`.
//   bevdet  (Z, Y, X, C): BEVPoolv2's bev_pool_v2 output before its permute (HuangJunJie2017/BEVDet
//           mmdet3d/ops/bev_pool_v2), channel-last, rows = ego y.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>

#include <Eigen/Core>  // EIGEN_VECTORIZE_*: whether pmadd is fused (VDT_BEV_FUSED_MADD)

#include "vdt/bev/camera.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

enum class BevLayout { lss, bevdet };

// The splat sizes of a grid for `cameras` cameras (all frames) and `channels` context channels.
// A grid that fails grid.check() gives a shape that fails check().
constexpr SplatShape splat_shape(const GridSpec& grid, int cameras, int channels) noexcept {
  return SplatShape{cameras, grid.depth_bins(), grid.feature_h(), grid.feature_w(), channels,
                    grid.nx(), grid.ny(), grid.nz()};
}

constexpr const char* to_string(BevLayout layout) noexcept {
  return layout == BevLayout::lss ? "lss (Z*C, X, Y)" : "bevdet (Z, Y, X, C)";
}

// The scalar index of channel c of LSS cell `cell` = (ix * ny + iy) * nz + iz in the layout.
constexpr std::size_t bev_index(const SplatShape& s, BevLayout layout, std::size_t cell, std::size_t c) noexcept {
  const auto nx = static_cast<std::size_t>(s.nx), ny = static_cast<std::size_t>(s.ny),
             nz = static_cast<std::size_t>(s.nz), C = static_cast<std::size_t>(s.channels);
  const std::size_t iz = cell % nz, iy = cell / nz % ny, ix = cell / (nz * ny);
  return layout == BevLayout::lss ? ((iz * C + c) * nx + ix) * ny + iy : ((iz * ny + iy) * nx + ix) * C + c;
}

namespace detail {

// Eigen's packet multiply-add is one fused instruction with x86's FMA and on NEON with FMA
// (vfmaq; Eigen/src/Core/arch/{SSE,NEON}/PacketMath.h), two roundings otherwise and without
// vectorisation. madd follows it.
#if defined(EIGEN_VECTORIZE_FMA) || (defined(EIGEN_VECTORIZE_NEON) && defined(__ARM_FEATURE_FMA))
#define VDT_BEV_FUSED_MADD 1
#else
#define VDT_BEV_FUSED_MADD 0
#endif

// acc + a * b, the one multiply-add of every splat: fused (one rounding) exactly when Eigen's pmadd
// is (VDT_BEV_FUSED_MADD), so the reference loop and the plan's packet kernel perform the same
// operation on every channel, on every target.
template <class S>
inline S madd(S a, S b, S acc) noexcept {
#if VDT_BEV_FUSED_MADD
  return std::fma(a, b, acc);
#else
  return a * b + acc;
#endif
}

// The checks of every splat, in the order that names the root cause: the shape, the depth span,
// the feature span, the output storage (capacity_exceeded when smaller than the grid; a larger
// span is accepted and only its first bev_size() scalars are written), then NaN or infinity in
// depth and features, named by camera and pixel.
template <class S>
Status check_splat_io(const SplatShape& shape, Span<const S> depth, Span<const S> features, bool channel_last,
                      Span<S> bev) noexcept {
  VDT_TRY(shape.check());
  VDT_TRY(check_size(depth.size(), shape.points(), "depth", "the (N, D, fH, fW) shape"));
  VDT_TRY(check_size(features.size(), shape.feature_size(), channel_last ? "features_nhwc" : "features_nchw",
                     channel_last ? "the (N, fH, fW, C) shape" : "the (N, C, fH, fW) shape"));
  if (bev.size() < shape.bev_size()) {
    return Status(Errc::capacity_exceeded, "bev: the storage holds ", bev.size(), " scalars, the ", shape.nx, " x ",
                  shape.ny, " x ", shape.nz, " grid of ", shape.channels, " channels needs ", shape.bev_size());
  }
  VDT_TRY(check_finite_nahw(depth, static_cast<std::size_t>(shape.depth_bins), shape, "depth", "bin"));
  if (channel_last) return check_finite_nhwc(features, shape, "features_nhwc");
  return check_finite_nahw(features, static_cast<std::size_t>(shape.channels), shape, "features_nchw", "channel");
}

// out_of_range naming the point (camera, bin, pixel) of the first cell outside [-1, cells).
inline Status check_cells(Span<const std::int32_t> cells, const SplatShape& shape) noexcept {
  VDT_TRY(check_size(cells.size(), shape.points(), "cells", "the (N, D, fH, fW) shape"));
  const auto n_cells = static_cast<std::int64_t>(shape.cells());
  for (std::size_t p = 0; p < cells.size(); ++p) {
    if (cells[p] >= -1 && cells[p] < n_cells) continue;
    const std::size_t hw = shape.pixels_per_camera(), D = static_cast<std::size_t>(shape.depth_bins),
                      fw = static_cast<std::size_t>(shape.feature_w);
    return Status(Errc::out_of_range, "cells: point ", p, " (camera ", p / (D * hw), ", bin ", p / hw % D, ", pixel (",
                  p % hw / fw, ", ", p % fw, ")) has cell ", cells[p], ", outside [-1, ", n_cells, ")");
  }
  return {};
}

}  // namespace detail

// The direct loop: bev = 0, then for every point p in order and every channel c,
// bev[cell(p), c] += depth[p] * features_nchw[n(p), c, h(p), w(p)]. Points with cell -1 are
// dropped (outside the grid). No plan, no scratch, one pass over the points; the reference every
// other splat is tested against. Writes the first shape.bev_size() scalars of bev.
template <class S>
Status splat_reference(const SplatShape& shape, Span<const std::int32_t> cells, Span<const S> depth,
                       Span<const S> features_nchw, BevLayout layout, Span<S> bev) noexcept {
  VDT_TRY(detail::check_splat_io(shape, depth, features_nchw, false, bev));
  VDT_TRY(detail::check_cells(cells, shape));
  std::memset(static_cast<void*>(bev.data()), 0, shape.bev_size() * sizeof(S));
  const std::size_t C = static_cast<std::size_t>(shape.channels), hw = shape.pixels_per_camera(),
                    D = static_cast<std::size_t>(shape.depth_bins);
  for (std::size_t p = 0; p < shape.points(); ++p) {
    if (cells[p] < 0) continue;
    const std::size_t n = p / (D * hw), pix = p % hw, cell = static_cast<std::size_t>(cells[p]);
    const S* f = features_nchw.data() + n * C * hw + pix;
    const std::size_t o = bev_index(shape, layout, cell, 0), stride = bev_index(shape, layout, cell, 1) - o;
    for (std::size_t c = 0; c < C; ++c) bev[o + c * stride] = detail::madd(depth[p], f[c * hw], bev[o + c * stride]);
  }
  return {};
}

// Multi-frame BEV: T frames of N cameras become T * N cameras of the current frame. frames holds
// the T * N cameras frame-major (frame 0 first), as each frame's rig was calibrated in its own ego
// frame; ego_to_current[f] = (R, t) maps frame f's ego coordinates into the current ego frame
// (identity for the current frame). out[f * N + n] = ego_motion_compensated(frames[f * N + n], R, t);
// get_geometry of `out` then puts every frame's frustum into the current frame, and the T * N
// cameras' depth and features (frame-major, like out) are splatted as one rig (SplatShape
// cameras = T * N). Refuses mismatched sizes and a non-finite or non-rotation R (naming the frame).
template <class S>
Status stack_frames(Span<const Camera<S>> frames, std::size_t cameras_per_frame, Span<const Mat3<S>> ego_rot,
                    Span<const Vec3<S>> ego_trans, Span<Camera<S>> out) noexcept {
  if (cameras_per_frame == 0) return Status(Errc::invalid_argument, "stack_frames: cameras_per_frame is 0");
  const std::size_t T = ego_rot.size();
  VDT_TRY(check_size(ego_trans.size(), T, "ego_trans", "ego_rot"));
  std::size_t want = 0;
  if (!checked_mul(T, cameras_per_frame, want)) {
    return Status(Errc::capacity_exceeded, "stack_frames: ", T, " frames x ", cameras_per_frame, " cameras overflow");
  }
  VDT_TRY(check_size(frames.size(), want, "frames", "ego_rot frames x cameras_per_frame"));
  VDT_TRY(check_size(out.size(), want, "out", "frames"));
  for (std::size_t f = 0; f < T; ++f) {
    if (!ego_rot[f].allFinite() || !ego_trans[f].allFinite()) {
      return Status(Errc::not_finite, "stack_frames: frame ", f, ": ego_rot or ego_trans is not finite");
    }
    // A rotation: R^T R = I within a float-level tolerance (an unnormalised quaternion, a scale).
    const Mat3<S>& r = ego_rot[f];
    const S err = (r.transpose() * r - Mat3<S>::Identity()).cwiseAbs().maxCoeff();
    const S det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1)) - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0)) +
                  r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
    if (!(err <= S(1e-4)) || det < S(0)) {
      return Status(Errc::invalid_argument, "stack_frames: frame ", f, ": ego_rot is not a rotation (|R^T R - I| = ",
                    static_cast<double>(err), ")");
    }
    for (std::size_t n = 0; n < cameras_per_frame; ++n) {
      out[f * cameras_per_frame + n] = ego_motion_compensated(frames[f * cameras_per_frame + n], ego_rot[f], ego_trans[f]);
    }
  }
  return {};
}

}  // namespace vdt::bev
