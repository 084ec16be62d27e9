// vdt/bev/lift.hpp - LSS's lift: the per-pixel depth distribution over D bins and its outer
// product with the C context channels (nv-tlabs/lift-splat-shoot src/models.py, CamEncode
// get_depth_feat: depth = softmax over the D logits, new_x = depth (x) features).
//
// The fast path (bev/splat_plan.hpp) never materialises the outer product: it multiplies depth by
// features inside the splat's gather-sum. lift_outer_product() is here for users who want LSS's
// (N, D, fH, fW, C) frustum features themselves, and for tests.
//
// Layouts (row-major, named in the argument):
//   depth_logits, depth   (N, D, fH, fW)   LSS CamEncode output, channel-first
//   features_nchw         (N, C, fH, fW)   LSS CamEncode context channels
//   features_nhwc         (N, fH, fW, C)   channel-last, what the splat plan gathers from
//   frustum_features      (N, D, fH, fW, C) LSS get_cam_feats after its permute
// N counts cameras; T frames of N cameras are simply T * N cameras (see bev/splat.hpp).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include <Eigen/Core>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

// The sizes one lift-splat works on: cameras N (all frames), depth bins D, the feature map
// fH x fW, context channels C and the voxel grid nx x ny x nz. constexpr, so firmware can size
// every buffer statically: SplatShape{6, 41, 8, 22, 64, 200, 200, 1}.bev_size().
struct SplatShape {
  int cameras = 0, depth_bins = 0, feature_h = 0, feature_w = 0, channels = 0;
  int nx = 0, ny = 0, nz = 0;

  constexpr std::size_t pixels_per_camera() const noexcept { return mul(feature_h, feature_w); }
  constexpr std::size_t pixels() const noexcept { return mul_sat(pixels_per_camera(), uz(cameras)); }
  // Frustum points N * D * fH * fW: the size of depth and of the per-point cells.
  constexpr std::size_t points() const noexcept { return mul_sat(pixels(), uz(depth_bins)); }
  constexpr std::size_t feature_size() const noexcept { return mul_sat(pixels(), uz(channels)); }
  constexpr std::size_t cells() const noexcept { return mul_sat(mul(nx, ny), uz(nz)); }
  // The BEV grid, Z * C * X * Y scalars in either layout.
  constexpr std::size_t bev_size() const noexcept { return mul_sat(cells(), uz(channels)); }

  // invalid_argument naming the first non-positive extent; capacity_exceeded when an index would
  // not fit the plan's int32 ranks (points, cells and pixels below 2^31).
  Status check() const noexcept {
    const int* v[] = {&cameras, &depth_bins, &feature_h, &feature_w, &channels, &nx, &ny, &nz};
    const char* names[] = {"cameras", "depth_bins", "feature_h", "feature_w", "channels", "nx", "ny", "nz"};
    for (std::size_t i = 0; i < 8; ++i) {
      if (*v[i] < 1) return Status(Errc::invalid_argument, "splat shape: ", names[i], " is ", *v[i], " (must be >= 1)");
    }
    constexpr std::size_t limit = 0x7FFFFFFF;
    if (points() > limit || cells() > limit || feature_size() > max_elements || bev_size() > max_elements) {
      return Status(Errc::capacity_exceeded, "splat shape: ", points(), " points, ", cells(), " cells and ", bev_size(),
                    " BEV scalars exceed the int32 index range of a splat plan");
    }
    return {};
  }

 private:
  static constexpr std::size_t uz(int v) noexcept { return v < 0 ? 0 : static_cast<std::size_t>(v); }
  static constexpr std::size_t mul(int a, int b) noexcept { return mul_sat(uz(a), uz(b)); }
};

namespace detail {

// not_finite naming the camera and pixel of the first NaN or infinity of an (N, A, fH, fW) tensor
// ("depth: camera 2, bin 7, pixel (3, 15) is nan").
template <class S>
Status check_finite_nahw(Span<const S> x, std::size_t a_extent, const SplatShape& s, const char* what,
                         const char* a_name) noexcept {
  const Status st = check_finite(x, what);
  if (st.is_ok()) return st;
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (std::isfinite(x[i])) continue;
    const std::size_t hw = s.pixels_per_camera(), fw = static_cast<std::size_t>(s.feature_w);
    return Status(Errc::not_finite, what, ": camera ", i / (a_extent * hw), ", ", a_name, " ", i / hw % a_extent,
                  ", pixel (", i % hw / fw, ", ", i % fw, ") is ", x[i]);
  }
  return st;
}

// The same for channel-last (N, fH, fW, C) features.
template <class S>
Status check_finite_nhwc(Span<const S> x, const SplatShape& s, const char* what) noexcept {
  const Status st = check_finite(x, what);
  if (st.is_ok()) return st;
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (std::isfinite(x[i])) continue;
    const std::size_t c = static_cast<std::size_t>(s.channels), hw = s.pixels_per_camera(),
                      fw = static_cast<std::size_t>(s.feature_w), px = i / c;
    return Status(Errc::not_finite, what, ": camera ", px / hw, ", channel ", i % c, ", pixel (", px % hw / fw, ", ",
                  px % fw, ") is ", x[i]);
  }
  return st;
}

}  // namespace detail

// LSS's depth distribution: softmax over the D bins of each pixel, computed as torch's softmax
// does (subtract the pixel's maximum logit, exponentiate, sum, divide). Vectorised across the
// pixels of a camera (the bins of one pixel are fH * fW apart) with Eigen's packet exp, which every
// pixel gets, the last partial packet included (it is padded on the stack), so the result does not
// depend on the buffers' alignment. Against a float64 softmax of the same float logits the float
// result is within a few ulp per bin (exp's ~1 ulp, the sum's D roundings, the division):
// tests/bev/test_splat.cpp states the bound. logits and depth are (N, D, fH, fW); depth may alias
// logits (in place).
template <class S>
Status depth_softmax(Span<const S> depth_logits, const SplatShape& shape, Span<S> depth) noexcept {
  VDT_TRY(shape.check());
  VDT_TRY(check_size(depth_logits.size(), shape.points(), "depth_logits", "the (N, D, fH, fW) shape"));
  VDT_TRY(check_size(depth.size(), shape.points(), "depth", "depth_logits"));
  VDT_TRY(detail::check_finite_nahw(depth_logits, static_cast<std::size_t>(shape.depth_bins), shape, "depth_logits",
                                    "bin"));
  namespace ei = Eigen::internal;
  using P = typename ei::packet_traits<S>::type;
  constexpr auto L = static_cast<std::size_t>(ei::packet_traits<S>::size);
  const auto D = static_cast<std::size_t>(shape.depth_bins);
  const std::size_t hw = shape.pixels_per_camera();
  for (std::size_t n = 0; n < static_cast<std::size_t>(shape.cameras); ++n) {
    const S* in = depth_logits.data() + n * D * hw;
    S* out = depth.data() + n * D * hw;
    for (std::size_t p0 = 0; p0 < hw; p0 += L) {
      const std::size_t m = hw - p0 < L ? hw - p0 : L;  // pixels in this packet
      // A partial packet goes through a zero-padded stack copy (the padding lanes are discarded).
      auto load = [&](const S* src) {
        if (m == L) return ei::ploadu<P>(src);
        alignas(64) S tmp[L] = {};
        for (std::size_t j = 0; j < m; ++j) tmp[j] = src[j];
        return ei::ploadu<P>(tmp);
      };
      auto store = [&](S* dst, const P& v) {
        if (m == L) return ei::pstoreu(dst, v);
        alignas(64) S tmp[L];
        ei::pstoreu(tmp, v);
        for (std::size_t j = 0; j < m; ++j) dst[j] = tmp[j];
      };
      P mx = load(in + p0);
      for (std::size_t d = 1; d < D; ++d) mx = ei::pmax(mx, load(in + d * hw + p0));
      P sum = ei::pset1<P>(S(0));
      for (std::size_t d = 0; d < D; ++d) {
        const P e = ei::pexp(ei::psub(load(in + d * hw + p0), mx));
        sum = ei::padd(sum, e);
        store(out + d * hw + p0, e);
      }
      for (std::size_t d = 0; d < D; ++d) store(out + d * hw + p0, ei::pdiv(load(out + d * hw + p0), sum));
    }
  }
  return {};
}

// The same with the extents spelled out.
template <class S>
Status depth_softmax(Span<const S> depth_logits, int cameras, int depth_bins, int feature_h, int feature_w,
                     Span<S> depth) noexcept {
  return depth_softmax(depth_logits, SplatShape{cameras, depth_bins, feature_h, feature_w, 1, 1, 1, 1}, depth);
}

// (N, C, fH, fW) -> (N, fH, fW, C): LSS's channel-first context features into the channel-last
// rows the splat plan gathers (once per frame, into caller storage). No NaN check: the splat
// that reads the result checks it.
template <class S>
Status transpose_features(Span<const S> features_nchw, const SplatShape& shape, Span<S> features_nhwc) noexcept {
  VDT_TRY(shape.check());
  VDT_TRY(check_size(features_nchw.size(), shape.feature_size(), "features_nchw", "the (N, C, fH, fW) shape"));
  VDT_TRY(check_size(features_nhwc.size(), shape.feature_size(), "features_nhwc", "features_nchw"));
  const std::size_t C = static_cast<std::size_t>(shape.channels), hw = shape.pixels_per_camera();
  for (std::size_t n = 0; n < static_cast<std::size_t>(shape.cameras); ++n) {
    const S* src = features_nchw.data() + n * C * hw;
    S* dst = features_nhwc.data() + n * C * hw;
    // Blocks of 16 pixels x 16 channels keep both sides within a few cache lines.
    for (std::size_t p0 = 0; p0 < hw; p0 += 16) {
      const std::size_t p1 = p0 + 16 < hw ? p0 + 16 : hw;
      for (std::size_t c0 = 0; c0 < C; c0 += 16) {
        const std::size_t c1 = c0 + 16 < C ? c0 + 16 : C;
        for (std::size_t p = p0; p < p1; ++p)
          for (std::size_t c = c0; c < c1; ++c) dst[p * C + c] = src[c * hw + p];
      }
    }
  }
  return {};
}

// LSS's lift, materialised: frustum_features (N, D, fH, fW, C) = depth (N, D, fH, fW) times
// features_nchw (N, C, fH, fW), as get_cam_feats returns it after its permute. This is the
// (N, D, fH, fW, C) tensor the splat plan avoids (11 MB at the LSS configuration).
template <class S>
Status lift_outer_product(Span<const S> depth, Span<const S> features_nchw, const SplatShape& shape,
                          Span<S> frustum_features) noexcept {
  VDT_TRY(shape.check());
  VDT_TRY(check_size(depth.size(), shape.points(), "depth", "the (N, D, fH, fW) shape"));
  VDT_TRY(check_size(features_nchw.size(), shape.feature_size(), "features_nchw", "the (N, C, fH, fW) shape"));
  std::size_t want = 0;
  if (!checked_mul(shape.points(), static_cast<std::size_t>(shape.channels), want)) {
    return Status(Errc::capacity_exceeded, "frustum_features: ", shape.points(), " points x ", shape.channels,
                  " channels overflow");
  }
  VDT_TRY(check_size(frustum_features.size(), want, "frustum_features", "the (N, D, fH, fW, C) shape"));
  const std::size_t C = static_cast<std::size_t>(shape.channels), hw = shape.pixels_per_camera(),
                    D = static_cast<std::size_t>(shape.depth_bins);
  for (std::size_t p = 0; p < shape.points(); ++p) {
    const std::size_t n = p / (D * hw), pix = p % hw;
    const S* f = features_nchw.data() + n * C * hw + pix;
    S* out = frustum_features.data() + p * C;
    for (std::size_t c = 0; c < C; ++c) out[c] = depth[p] * f[c * hw];
  }
  return {};
}

}  // namespace vdt::bev
