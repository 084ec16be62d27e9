// vdt/bev/camera.hpp - one camera as Lift-Splat-Shoot sees it: LSS's five per-camera tensors
// (rots, trans, intrins, post_rots, post_trans), their checks, the augmentation helpers of LSS's
// src/data.py / src/tools.py, and representative nuScenes rigs.
//
// Frames (docs/bev.md): the camera frame is x right, y down, z forward (optical axis); the ego
// frame is nuScenes' body frame, x forward, y left, z up, origin at the rear axle on the ground.
// `rot`, `trans` map camera coordinates into ego coordinates (nuScenes calibrated_sensor).
// `intrins` is K of the raw image; post_rot / post_tran map a raw-image pixel (u, v, 1) to the
// pixel of the augmented (resized, cropped, flipped, rotated) network input:
//   pixel_aug = post_rot * pixel_raw + post_tran,   post_rot(2, 2) = 1, post_tran(2) = 0,
// so the third coordinate (the depth in get_geometry) passes through unchanged.
#pragma once

#include <array>
#include <cmath>
#include <limits>
#include <type_traits>

#include <Eigen/Core>

#include "vdt/core/status.hpp"

namespace vdt::bev {

template <class S>
using Mat3 = Eigen::Matrix<S, 3, 3>;
template <class S>
using Vec3 = Eigen::Matrix<S, 3, 1>;

// LSS's per-camera tensors for one camera. The defaults are the identity camera (no rotation, no
// translation, K = I, no augmentation); real cameras come from the helpers below or from data.
template <class S>
struct Camera {
  static_assert(std::is_floating_point_v<S>, "Camera<S>: S is float or double");
  Mat3<S> rot = Mat3<S>::Identity();        // camera -> ego rotation          (LSS `rots`)
  Vec3<S> trans = Vec3<S>::Zero();          // camera -> ego translation, m    (LSS `trans`)
  Mat3<S> intrins = Mat3<S>::Identity();    // K of the raw image, pixels      (LSS `intrins`)
  Mat3<S> post_rot = Mat3<S>::Identity();   // augmentation, (2, 2) = 1        (LSS `post_rots`)
  Vec3<S> post_tran = Vec3<S>::Zero();      // augmentation, z = 0, pixels     (LSS `post_trans`)
};

namespace detail {

// The inverse of a 3x3 matrix by LU with partial pivoting (the algorithm of LAPACK's getrf and
// its triangular solves, which torch.inverse runs), column by column: L U x = P e_j. Returns
// false, leaving `inv` unspecified, when a pivot is zero or negligible (|u_kk| <= 3 eps
// max|a_ij|, the usual rank-revealing threshold of a 3x3 LU) or the result is not finite.
template <class S>
bool lu_inverse3(const Mat3<S>& a, Mat3<S>& inv) noexcept {
  S lu[3][3];
  int perm[3] = {0, 1, 2};
  S scale = 0;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      lu[r][c] = a(r, c);
      scale = std::fmax(scale, std::fabs(a(r, c)));
    }
  }
  if (!(scale > 0) || !std::isfinite(scale)) return false;
  const S tiny = S(3) * std::numeric_limits<S>::epsilon() * scale;
  for (int k = 0; k < 3; ++k) {
    int p = k;
    for (int r = k + 1; r < 3; ++r) {
      if (std::fabs(lu[r][k]) > std::fabs(lu[p][k])) p = r;
    }
    if (!(std::fabs(lu[p][k]) > tiny)) return false;
    if (p != k) {
      for (int c = 0; c < 3; ++c) {
        const S t = lu[k][c];
        lu[k][c] = lu[p][c];
        lu[p][c] = t;
      }
      const int t = perm[k];
      perm[k] = perm[p];
      perm[p] = t;
    }
    for (int r = k + 1; r < 3; ++r) {
      lu[r][k] /= lu[k][k];
      for (int c = k + 1; c < 3; ++c) lu[r][c] -= lu[r][k] * lu[k][c];
    }
  }
  for (int j = 0; j < 3; ++j) {
    S x[3];
    for (int r = 0; r < 3; ++r) {  // L y = P e_j (L has a unit diagonal)
      S s = perm[r] == j ? S(1) : S(0);
      for (int c = 0; c < r; ++c) s -= lu[r][c] * x[c];
      x[r] = s;
    }
    for (int r = 2; r >= 0; --r) {  // U x = y
      S s = x[r];
      for (int c = r + 1; c < 3; ++c) s -= lu[r][c] * x[c];
      x[r] = s / lu[r][r];
    }
    for (int r = 0; r < 3; ++r) {
      if (!std::isfinite(x[r])) return false;
      inv(r, j) = x[r];
    }
  }
  return true;
}

template <class S, int R, int C>
Status check_finite_matrix(const Eigen::Matrix<S, R, C>& m, const char* field, int index) noexcept {
  for (int r = 0; r < R; ++r) {
    for (int c = 0; c < C; ++c) {
      if (std::isfinite(m(r, c))) continue;
      if (C == 1) return Status(Errc::not_finite, "camera ", index, ": ", field, "[", r, "] is ", m(r, c));
      return Status(Errc::not_finite, "camera ", index, ": ", field, "[", r, ", ", c, "] is ", m(r, c));
    }
  }
  return {};
}

}  // namespace detail

// Every field finite, and intrins and post_rot invertible (get_geometry inverts both); the message
// names the camera index and the field: "camera 3: intrins is singular (LU pivot ...)".
template <class S>
Status check_camera(const Camera<S>& cam, int index) noexcept {
  VDT_TRY(detail::check_finite_matrix(cam.rot, "rot", index));
  VDT_TRY(detail::check_finite_matrix(cam.trans, "trans", index));
  VDT_TRY(detail::check_finite_matrix(cam.intrins, "intrins", index));
  VDT_TRY(detail::check_finite_matrix(cam.post_rot, "post_rot", index));
  VDT_TRY(detail::check_finite_matrix(cam.post_tran, "post_tran", index));
  Mat3<S> inv;
  if (!detail::lu_inverse3(cam.intrins, inv)) {
    return Status(Errc::invalid_argument, "camera ", index, ": intrins is singular (not invertible in ",
                  sizeof(S) == 4 ? "float" : "double", ")");
  }
  if (!detail::lu_inverse3(cam.post_rot, inv)) {
    return Status(Errc::invalid_argument, "camera ", index, ": post_rot is singular (not invertible in ",
                  sizeof(S) == 4 ? "float" : "double", ")");
  }
  return {};
}

// The rotation of a unit quaternion in nuScenes' calibrated_sensor order (w, x, y, z), normalised
// first as pyquaternion's rotation_matrix does. A zero or non-finite quaternion gives a NaN
// matrix, which check_camera refuses by name.
template <class S>
Mat3<S> rotation_from_quaternion(S w, S x, S y, S z) noexcept {
  const S n = std::sqrt(w * w + x * x + y * y + z * z);
  const S inv = n > 0 ? S(1) / n : std::numeric_limits<S>::quiet_NaN();
  w *= inv;
  x *= inv;
  y *= inv;
  z *= inv;
  Mat3<S> r;
  r << 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),  //
      2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),    //
      2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y);
  return r;
}

// A camera from a calibrated_sensor record: rotation quaternion (w, x, y, z), translation and K,
// with no augmentation.
template <class S>
Camera<S> with_quaternion(S w, S x, S y, S z, const Vec3<S>& trans, const Mat3<S>& intrins) noexcept {
  Camera<S> cam;
  cam.rot = rotation_from_quaternion(w, x, y, z);
  cam.trans = trans;
  cam.intrins = intrins;
  return cam;
}

// K for focal lengths fx, fy and principal point (cx, cy), in pixels.
template <class S>
Mat3<S> intrinsics(S fx, S fy, S cx, S cy) noexcept {
  Mat3<S> k;
  k << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return k;
}

// The augmentation of LSS's img_transform (src/tools.py) for given parameters, in its order:
// resize by `resize`, crop the window starting at (crop_x, crop_y) of final_w x final_h, flip
// left-right when `flip`, rotate by `rotate_deg` degrees about the crop's centre. Sets post_rot /
// post_tran (the 2x2 block and the 2-vector embedded in 3x3 / 3, as src/data.py does); the
// sampling of the parameters (src/data.py sample_augmentation, training) is the caller's.
template <class S>
void lss_augmentation(Camera<S>& cam, double resize, double crop_x, double crop_y, int final_h, int final_w,
                      bool flip, double rotate_deg) noexcept {
  using M2 = Eigen::Matrix<S, 2, 2>;
  using V2 = Eigen::Matrix<S, 2, 1>;
  M2 r = M2::Identity() * static_cast<S>(resize);
  V2 t(static_cast<S>(-crop_x), static_cast<S>(-crop_y));
  if (flip) {
    M2 a;
    a << -1, 0, 0, 1;
    const V2 b(static_cast<S>(final_w), 0);  // crop x1 - crop x0
    r = (a * r).eval();
    t = (a * t + b).eval();
  }
  const double h = rotate_deg / 180.0 * 3.14159265358979323846;
  M2 a;
  a << static_cast<S>(std::cos(h)), static_cast<S>(std::sin(h)), static_cast<S>(-std::sin(h)),
      static_cast<S>(std::cos(h));
  V2 b(static_cast<S>(final_w), static_cast<S>(final_h));
  b /= S(2);
  b = (a * (-b) + b).eval();
  r = (a * r).eval();
  t = (a * t + b).eval();
  cam.post_rot = Mat3<S>::Identity();
  cam.post_rot.template topLeftCorner<2, 2>() = r;
  cam.post_tran = Vec3<S>(t(0), t(1), 0);
}

// LSS's test-time augmentation (src/data.py sample_augmentation with is_train False): resize by
// max(final_h / raw_h, final_w / raw_w), crop the bottom-centred window that leaves the fraction
// `bot_pct` (mean of bot_pct_lim = (0, 0.22)) of the resized height below it, no flip, no
// rotation. For 900x1600 -> 128x352: post_rot = diag(0.22, 0.22, 1), post_tran = (0, -48, 0).
template <class S>
void lss_test_augmentation(Camera<S>& cam, int raw_h, int raw_w, int final_h, int final_w,
                           double bot_pct = 0.11) noexcept {
  const double resize = std::fmax(static_cast<double>(final_h) / raw_h, static_cast<double>(final_w) / raw_w);
  // int() of Python truncates: the resized image and the crop origin as src/data.py computes them.
  const auto new_w = static_cast<long long>(raw_w * resize);
  const auto new_h = static_cast<long long>(raw_h * resize);
  const auto crop_h = static_cast<long long>((1.0 - bot_pct) * static_cast<double>(new_h)) - final_h;
  const auto crop_w = static_cast<long long>(std::fmax(0.0, static_cast<double>(new_w - final_w)) / 2.0);
  lss_augmentation(cam, resize, static_cast<double>(crop_w), static_cast<double>(crop_h), final_h, final_w, false, 0.0);
}

namespace detail {
// Camera -> ego rotation of a camera looking along ego direction `yaw_deg` (degrees, counter-clockwise
// from ego x): Rz(yaw) times CAM_FRONT's axis permutation (camera z -> ego x, x -> -y, y -> -z).
template <class S>
Mat3<S> yawed_camera_rotation(double yaw_deg) noexcept {
  const double h = yaw_deg * (3.14159265358979323846 / 180.0);  // Python's math.radians
  const double c = std::cos(h), s = std::sin(h);
  Eigen::Matrix3d rz;
  rz << c, -s, 0, s, c, 0, 0, 0, 1;
  Eigen::Matrix3d front;
  front << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  return (rz * front).cast<S>();
}

template <class S>
Camera<S> rig_camera(double yaw_deg, double tx, double ty, double tz, double f, double cx, double cy) noexcept {
  Camera<S> cam;
  cam.rot = yawed_camera_rotation<S>(yaw_deg);
  cam.trans = Vec3<S>(static_cast<S>(tx), static_cast<S>(ty), static_cast<S>(tz));
  cam.intrins = intrinsics<S>(static_cast<S>(f), static_cast<S>(f), static_cast<S>(cx), static_cast<S>(cy));
  return cam;
}
}  // namespace detail

// The camera order of LSS's nuScenes loader (src/train.py `cams`).
enum class NuscenesCamera : int { front_left = 0, front = 1, front_right = 2, back_left = 3, back = 4, back_right = 5 };
inline constexpr const char* nuscenes_camera_names[6] = {"CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT",
                                                         "CAM_BACK_LEFT",  "CAM_BACK",  "CAM_BACK_RIGHT"};

// The nuScenes 6-camera rig in LSS's order (FRONT_LEFT, FRONT, FRONT_RIGHT, BACK_LEFT, BACK,
// BACK_RIGHT) for the raw 1600x900 images, with identity augmentation (apply
// lss_test_augmentation for LSS's 128x352 input).
// These are REPRESENTATIVE values, not one log's calibration: the intrinsics are those of log
// n015-2018-07-18-11-07-57+0800 (as in mmdet3d's nuScenes test data); CAM_FRONT's extrinsics are
// the typical rotation [[0,0,1],[-1,0,0],[0,-1,0]] and translation (1.70, 0.016, 1.51) m, and the
// others are CAM_FRONT's axes yawed to their nominal mounting angles (FRONT_LEFT +55 deg,
// FRONT_RIGHT -55, BACK_LEFT +110, BACK 180, BACK_RIGHT -110) at typical body positions. Real
// data should use its own calibrated_sensor records (with_quaternion).
template <class S>
std::array<Camera<S>, 6> nuscenes_rig() noexcept {
  return {{
      detail::rig_camera<S>(55.0, 1.52, 0.49, 1.51, 1272.598, 826.615, 479.752),     // CAM_FRONT_LEFT
      detail::rig_camera<S>(0.0, 1.70, 0.016, 1.51, 1266.417, 816.267, 491.507),     // CAM_FRONT
      detail::rig_camera<S>(-55.0, 1.55, -0.49, 1.50, 1260.847, 807.968, 495.334),   // CAM_FRONT_RIGHT
      detail::rig_camera<S>(110.0, 1.04, 0.48, 1.59, 1256.741, 792.113, 492.776),    // CAM_BACK_LEFT
      detail::rig_camera<S>(180.0, 0.03, 0.0, 1.58, 809.221, 829.220, 481.778),      // CAM_BACK
      detail::rig_camera<S>(-110.0, 1.01, -0.48, 1.56, 1259.514, 807.253, 501.196),  // CAM_BACK_RIGHT
  }};
}

// The single CAM_FRONT camera of nuscenes_rig (the paper's zero-shot real-world mode).
template <class S>
Camera<S> front_camera() noexcept {
  return nuscenes_rig<S>()[static_cast<int>(NuscenesCamera::front)];
}

// A past frame's camera expressed in the current ego frame, for multi-frame BEV: (R, t) maps
// past-ego coordinates into current-ego coordinates, so rot' = R rot and trans' = R trans + t.
// The intrinsics and the augmentation are unchanged.
template <class S>
Camera<S> ego_motion_compensated(const Camera<S>& past, const Mat3<S>& R, const Vec3<S>& t) noexcept {
  Camera<S> cam = past;
  cam.rot = R * past.rot;
  cam.trans = R * past.trans + t;
  return cam;
}

}  // namespace vdt::bev
