// vdt/bev/raycast.hpp - a synthetic scene (the ground plane z = 0 plus boxes) ray-cast into
// cameras at exactly the pixels of LSS's frustum: the per-pixel depth and class that the
// geometric round trip (tests/bev/test_roundtrip.cpp) lifts back into the BEV grid.
//
// One ray per feature pixel (fH x fW), through the pixel positions create_frustum uses (torch's
// linspace over the augmented image, not cell centres). The augmentation and the intrinsics are
// undone as get_geometry undoes them, so the frustum point of pixel (i, j) at depth d is
//
//   P(d) = trans + rot K^-1 (d qx, d qy, d),   (qx, qy) = post_rot^-1 ((u_j, v_i) - post_tran)
//
// and the caster returns the smallest d > 0 at which P(d) lies on the ground or on a box.
//
// Why the depth is the camera-frame z, not the length of the ray: LSS's frustum coordinate d
// multiplies the homogeneous pixel (qx, qy, 1) before K^-1, so it is the point's z in the camera
// frame (K's last row is (0, 0, 1)), and its depth bins (dbound) are planes of constant camera z,
// not spheres. The Euclidean range |P - trans| = d |K^-1 (qx, qy, 1)| is longer off-axis: at the
// edge of CAM_BACK's 89-degree view it is 1.4 d, so a range fed to the bins would put a point at
// 20 m eight bins too far. The casters below solve for d directly (the ray is parameterised by
// d), so no conversion is involved.
//
// Allocation-free: the scene is a caller span of boxes, the outputs caller spans.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <utility>

#include <Eigen/Core>

#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::bev {

// A box standing in the ego frame (x forward, y left, z up; metres, radians).
template <class S>
struct Box {
  Eigen::Matrix<S, 3, 1> center = Eigen::Matrix<S, 3, 1>::Zero();
  Eigen::Matrix<S, 3, 1> size = Eigen::Matrix<S, 3, 1>::Ones();  // full length (own x), width (own y), height (z)
  S yaw = 0;                                                       // about ego z, counter-clockwise (x toward y)
  std::int32_t class_id = 1;                                       // >= 1; 0 is the ground and "no hit"
};

// What one ray sees: LSS's depth d (the camera z, see the top of the file) of the nearest
// surface, and its class: a box's class_id, 0 for the ground. A ray that hits nothing (the sky)
// has depth +infinity and class 0.
template <class S>
struct RayHit {
  S depth = std::numeric_limits<S>::infinity();
  std::int32_t class_id = 0;
};

// invalid_argument naming boxes[index] unless the box is finite, has positive extents and a
// class_id >= 1.
template <class S>
Status check_box(const Box<S>& b, std::size_t index) noexcept {
  const bool finite = b.center.allFinite() && b.size.allFinite() && std::isfinite(b.yaw);
  if (!finite) return Status(Errc::not_finite, "boxes[", index, "] has a NaN or infinite center, size or yaw");
  if (!(b.size.minCoeff() > 0)) {
    return Status(Errc::invalid_argument, "boxes[", index, "] has size ", b.size.x(), " x ", b.size.y(), " x ",
                  b.size.z(), "; every extent must be positive");
  }
  if (b.class_id < 1) {
    return Status(Errc::invalid_argument, "boxes[", index, "] has class_id ", b.class_id,
                  "; 0 is the ground, boxes take 1 or more");
  }
  return {};
}

namespace detail {

// The slab test of the ray origin + t dir against box b: the entry t, or +inf when the ray
// misses it or starts inside it (a box around the camera shows no inside faces).
template <class S>
S box_entry(const Box<S>& b, const Eigen::Matrix<S, 3, 1>& origin, const Eigen::Matrix<S, 3, 1>& dir) noexcept {
  const S c = std::cos(b.yaw), s = std::sin(b.yaw);
  const Eigen::Matrix<S, 3, 1> o = origin - b.center;
  // Into the box's own axes: R(yaw)^T.
  const S ol[3] = {c * o.x() + s * o.y(), -s * o.x() + c * o.y(), o.z()};
  const S dl[3] = {c * dir.x() + s * dir.y(), -s * dir.x() + c * dir.y(), dir.z()};
  const S inf = std::numeric_limits<S>::infinity();
  S t_near = -inf, t_far = inf;
  for (int k = 0; k < 3; ++k) {
    const S h = b.size[k] / 2;
    if (dl[k] == 0) {  // parallel to this slab: inside it or never
      if (ol[k] < -h || ol[k] > h) return inf;
      continue;
    }
    S t0 = (-h - ol[k]) / dl[k], t1 = (h - ol[k]) / dl[k];
    if (t0 > t1) std::swap(t0, t1);
    t_near = t0 > t_near ? t0 : t_near;
    t_far = t1 < t_far ? t1 : t_far;
  }
  return t_near <= t_far && t_near > 0 ? t_near : inf;
}

}  // namespace detail

// The nearest surface along origin + t dir, t > 0: the boxes and, when `ground`, the plane
// z = 0 (seen from either side). t is in units of dir: with LSS's unnormalised ray
// dir = rot K^-1 (qx, qy, 1) it is the camera z. Boxes are assumed checked (check_box).
template <class S>
RayHit<S> cast_ray(const Eigen::Matrix<S, 3, 1>& origin, const Eigen::Matrix<S, 3, 1>& dir, Span<const Box<S>> boxes,
                   bool ground = true) noexcept {
  RayHit<S> hit;
  if (ground && dir.z() != 0) {
    const S t = -origin.z() / dir.z();
    if (t > 0) hit.depth = t;  // class 0
  }
  for (const Box<S>& b : boxes) {
    const S t = detail::box_entry(b, origin, dir);
    if (t < hit.depth) hit = RayHit<S>{t, b.class_id};
  }
  return hit;
}

// The frustum's pixel positions, create_frustum's own (torch's CPU linspace, bit for bit):
// u_j = linspace(0, final_w - 1, fW)[j] and v_i = linspace(0, final_h - 1, fH)[i], in
// augmented-image pixels.
template <class S>
S frustum_u(const GridSpec& grid, int j) noexcept {
  return detail::torch_linspace<S>(S(0), static_cast<S>(grid.final_w - 1), grid.feature_w(), j);
}
template <class S>
S frustum_v(const GridSpec& grid, int i) noexcept {
  return detail::torch_linspace<S>(S(0), static_cast<S>(grid.final_h - 1), grid.feature_h(), i);
}

// LSS's ray of feature pixel (i, j) of a checked camera in the ego frame: the direction
// rot K^-1 (qx, qy, 1) with (qx, qy) = post_rot^-1 ((u_j, v_i) - post_tran). The frustum point at
// depth d is cam.trans + d * direction (get_geometry's formula with d factored out).
template <class S>
Eigen::Matrix<S, 3, 1> pixel_ray(const GridSpec& grid, const Camera<S>& cam, int i, int j) noexcept {
  const Eigen::Matrix<S, 3, 1> p(frustum_u<S>(grid, j), frustum_v<S>(grid, i), S(1));
  // post_rot's third row and column are e3 and post_tran's z is 0 (checked by raycast), so the
  // third component of q stays 1: the depth factors out of the augmentation.
  // The inverses as get_geometry takes them (LU, camera.hpp); raycast checked both invertible.
  Mat3<S> post_rot_inv, intrins_inv;
  (void)detail::lu_inverse3(cam.post_rot, post_rot_inv);
  (void)detail::lu_inverse3(cam.intrins, intrins_inv);
  Eigen::Matrix<S, 3, 1> q = post_rot_inv * (p - cam.post_tran);
  q.z() = 1;
  return cam.rot * (intrins_inv * q);
}

namespace detail {

// The ray caster needs LSS's assumptions to hold exactly: an augmentation that leaves depth
// alone and a pinhole K whose last row is (0, 0, 1) (then d is the camera z).
template <class S>
Status check_lss_camera(const Camera<S>& cam, std::size_t n) noexcept {
  VDT_TRY(check_camera(cam, static_cast<int>(n)));
  const auto& r = cam.post_rot;
  if (r(2, 0) != 0 || r(2, 1) != 0 || r(0, 2) != 0 || r(1, 2) != 0 || r(2, 2) != 1 || cam.post_tran.z() != 0) {
    return Status(Errc::invalid_argument, "camera ", n,
                  ": post_rot's third row and column must be (0, 0, 1) and post_tran's z 0 (an image-plane "
                  "augmentation, as LSS's)");
  }
  const auto& k = cam.intrins;
  if (k(2, 0) != 0 || k(2, 1) != 0 || k(2, 2) != 1) {
    return Status(Errc::invalid_argument, "camera ", n, ": intrins's last row is (", k(2, 0), ", ", k(2, 1), ", ",
                  k(2, 2), "), not the pinhole (0, 0, 1)");
  }
  return {};
}

}  // namespace detail

// Ray-casts the scene into every camera: depth (N, fH, fW) and class_id (N, fH, fW), row-major,
// N = cams.size(), fH x fW = the grid's feature resolution. depth is LSS's d (camera z) of the
// nearest surface, +inf for a ray that hits nothing; class_id the box's, 0 for the ground or
// nothing. Fails, writing nothing, on a bad grid, camera or box, or wrongly sized outputs.
template <class S>
Status raycast(const GridSpec& grid, Span<const Camera<S>> cams, Span<const Box<S>> boxes, Span<S> depth,
               Span<std::int32_t> class_id, bool ground = true) noexcept {
  VDT_TRY(grid.check());
  for (std::size_t n = 0; n < cams.size(); ++n) VDT_TRY(detail::check_lss_camera(cams[n], n));
  for (std::size_t b = 0; b < boxes.size(); ++b) VDT_TRY(check_box(boxes[b], b));
  const int fh = grid.feature_h(), fw = grid.feature_w();
  const std::size_t pixels = static_cast<std::size_t>(fh) * static_cast<std::size_t>(fw);
  VDT_TRY(check_extents(depth.size(), cams.size(), pixels, "depth (N, fH, fW)"));
  VDT_TRY(check_extents(class_id.size(), cams.size(), pixels, "class_id (N, fH, fW)"));
  std::size_t k = 0;
  for (const Camera<S>& cam : cams) {
    for (int i = 0; i < fh; ++i) {
      for (int j = 0; j < fw; ++j, ++k) {
        const RayHit<S> hit = cast_ray<S>(cam.trans, pixel_ray(grid, cam, i, j), boxes, ground);
        depth[k] = hit.depth;
        class_id[k] = hit.class_id;
      }
    }
  }
  return {};
}

// The depth distribution that knows the true depth: one-hot at the bin whose frustum depth
// d_k = d.lower + k d.step is nearest (the frustum puts the point exactly at d_k, so the nearest
// bin is the smallest error, at most d.step / 2 of camera z), all zero when that bin is outside
// [0, D) or the depth is infinite. depth (N, fH, fW) -> out (N, D, fH, fW), LSS's layout.
template <class S>
Status one_hot_depth(const GridSpec& grid, Span<const S> depth, Span<S> out) noexcept {
  VDT_TRY(grid.check());
  const std::size_t pixels = static_cast<std::size_t>(grid.feature_h()) * static_cast<std::size_t>(grid.feature_w());
  const auto bins = static_cast<std::size_t>(grid.depth_bins());
  if (depth.size() % pixels != 0) {
    return Status(Errc::shape_mismatch, "depth has ", depth.size(), " elements, not a multiple of fH x fW = ", pixels);
  }
  const std::size_t cams = depth.size() / pixels;
  std::size_t per_cam = 0;
  if (!checked_mul(bins, pixels, per_cam)) return Status(Errc::capacity_exceeded, "D x fH x fW overflows");
  VDT_TRY(check_extents(out.size(), cams, per_cam, "depth distribution (N, D, fH, fW)"));
  for (std::size_t i = 0; i < depth.size(); ++i) {
    if (std::isnan(depth[i])) return Status(Errc::not_finite, "depth[", i, "] is nan");
  }
  for (S& v : out) v = 0;
  for (std::size_t n = 0; n < cams; ++n) {
    for (std::size_t p = 0; p < pixels; ++p) {
      const S d = depth[n * pixels + p];
      if (!std::isfinite(d)) continue;
      const double k = std::nearbyint((static_cast<double>(d) - grid.d.lower) / grid.d.step);
      if (k < 0 || k >= static_cast<double>(bins)) continue;
      out[(n * bins + static_cast<std::size_t>(k)) * pixels + p] = 1;
    }
  }
  return {};
}

// Each class its own feature vector: channel c of a pixel is 1 when its class_id is c, else 0.
// class_id (N, fH, fW) -> features (N, C, fH, fW), LSS's CamEncode layout; `pixels` = fH x fW.
template <class S>
Status class_features(Span<const std::int32_t> class_id, std::size_t pixels, std::size_t channels,
                      Span<S> features) noexcept {
  if (pixels == 0 || class_id.size() % pixels != 0) {
    return Status(Errc::shape_mismatch, "class_id has ", class_id.size(), " elements, not a multiple of fH x fW = ",
                  pixels);
  }
  const std::size_t cams = class_id.size() / pixels;
  std::size_t per_cam = 0;
  if (!checked_mul(channels, pixels, per_cam)) return Status(Errc::capacity_exceeded, "C x fH x fW overflows");
  VDT_TRY(check_extents(features.size(), cams, per_cam, "features (N, C, fH, fW)"));
  for (std::size_t i = 0; i < class_id.size(); ++i) {
    if (class_id[i] < 0 || static_cast<std::size_t>(class_id[i]) >= channels) {
      return Status(Errc::out_of_range, "class_id[", i, "] is ", class_id[i], ", outside the ", channels, " channels");
    }
  }
  for (S& v : features) v = 0;
  for (std::size_t n = 0; n < cams; ++n) {
    for (std::size_t p = 0; p < pixels; ++p) {
      const auto c = static_cast<std::size_t>(class_id[n * pixels + p]);
      features[(n * channels + c) * pixels + p] = 1;
    }
  }
  return {};
}

// The distance in the ground plane from (x, y) to the box's footprint (the rectangle it stands
// on), 0 inside.
template <class S>
S footprint_distance(const Box<S>& b, S x, S y) noexcept {
  const S c = std::cos(b.yaw), s = std::sin(b.yaw);
  const S dx = x - b.center.x(), dy = y - b.center.y();
  const S lx = std::fabs(c * dx + s * dy) - b.size.x() / 2, ly = std::fabs(-s * dx + c * dy) - b.size.y() / 2;
  const S ox = lx > 0 ? lx : S(0), oy = ly > 0 ? ly : S(0);
  return std::sqrt(ox * ox + oy * oy);
}

// The round-trip scene around the nuScenes rig: cars, a truck and a pedestrian-sized box at 5 to
// 40 m in every direction, several of them in the overlap of two cameras. Class i + 1 for box i.
template <class S>
std::array<Box<S>, 8> round_trip_scene() noexcept {
  struct Spec {
    double x, y, l, w, h, yaw;
  };
  constexpr Spec specs[8] = {
      {20.0, 0.5, 4.5, 1.9, 1.6, 0.0},    // ahead: CAM_FRONT
      {12.0, 7.5, 4.5, 1.9, 1.6, 0.5},    // front left, in CAM_FRONT's and CAM_FRONT_LEFT's views
      {4.0, 12.0, 4.5, 1.9, 1.6, 1.2},    // left: CAM_FRONT_LEFT and CAM_BACK_LEFT
      {-18.0, -6.0, 8.0, 2.5, 3.2, 0.2},  // a truck behind on the right: CAM_BACK
      {-8.0, 3.0, 4.5, 1.9, 1.6, 0.0},    // close behind on the left: CAM_BACK
      {8.0, -4.0, 0.8, 0.8, 1.8, 0.0},    // a pedestrian front right: CAM_FRONT and CAM_FRONT_RIGHT
      {30.0, -8.0, 10.0, 2.5, 3.2, -0.3}, // a bus far ahead on the right: CAM_FRONT
      {1.0, -10.0, 4.5, 1.9, 1.6, 0.0},   // right: CAM_BACK_RIGHT
  };
  std::array<Box<S>, 8> boxes{};
  for (std::size_t i = 0; i < boxes.size(); ++i) {
    const Spec& sp = specs[i];
    boxes[i].center = Eigen::Matrix<S, 3, 1>(static_cast<S>(sp.x), static_cast<S>(sp.y), static_cast<S>(sp.h / 2));
    boxes[i].size = Eigen::Matrix<S, 3, 1>(static_cast<S>(sp.l), static_cast<S>(sp.w), static_cast<S>(sp.h));
    boxes[i].yaw = static_cast<S>(sp.yaw);
    boxes[i].class_id = static_cast<std::int32_t>(i + 1);
  }
  return boxes;
}

}  // namespace vdt::bev
