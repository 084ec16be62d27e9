// vdt/eval/frames.hpp - the ego frame of the eval module and exact converters from the nuScenes
// LiDAR frame.
//
// vdt::eval works in the ego frame: x forward, y left, metres, yaw counter-clockwise from +x. A
// path is `steps` waypoints interleaved as (x0, y0, x1, y1, ...). The nuScenes LiDAR frame that
// ST-P3, UniAD and VAD keep their trajectories in has x to the right and y forward (z up), so the
// two frames differ by a quarter turn about z and nothing else: the converters only swap and
// negate, which is exact in float and double (no rounding, round trips bit for bit).
//
//   ego   (x, y)   = (y_forward, -x_right)
//   LiDAR (xr, yf) = (-y, x)
//
// Headings follow the same quarter turn: the LiDAR +x axis (yaw_lidar = 0, pointing right) is the
// ego's -y axis (yaw_ego = -pi/2), so yaw_ego = yaw_lidar - pi/2. mmdet3d v0.17's nuScenes
// converter (tools/data_converter/nuscenes_converter.py, used by UniAD and VAD) stores box yaws as
// -yaw_nus - pi/2; the planning metrics undo it with the "-(yaw + pi/2)" line, which is its own
// inverse: mmdet3d_yaw_to_lidar().
#pragma once

#include <cstddef>

#include "vdt/core/span.hpp"

namespace vdt::eval {

// One point, LiDAR (x right, y forward) -> ego (x forward, y left).
template <class S>
constexpr void lidar_to_ego(S x_right, S y_forward, S& x, S& y) noexcept {
  const S xr = x_right;  // copies first, so the outputs may alias the inputs
  const S yf = y_forward;
  x = yf;
  y = -xr;
}

// One point, ego (x forward, y left) -> LiDAR (x right, y forward).
template <class S>
constexpr void ego_to_lidar(S x, S y, S& x_right, S& y_forward) noexcept {
  const S ex = x;
  const S ey = y;
  x_right = -ey;
  y_forward = ex;
}

// A path in place, (xr0, yf0, xr1, yf1, ...) -> (x0, y0, x1, y1, ...). Returns the number of
// waypoints converted (xy.size() / 2); an odd trailing value is not a waypoint and is left as is.
template <class S>
constexpr std::size_t lidar_to_ego_path(Span<S> xy) noexcept {
  const std::size_t n = xy.size() / 2;
  for (std::size_t k = 0; k < n; ++k) lidar_to_ego(xy[2 * k], xy[2 * k + 1], xy[2 * k], xy[2 * k + 1]);
  return n;
}

// The inverse of lidar_to_ego_path.
template <class S>
constexpr std::size_t ego_to_lidar_path(Span<S> xy) noexcept {
  const std::size_t n = xy.size() / 2;
  for (std::size_t k = 0; k < n; ++k) ego_to_lidar(xy[2 * k], xy[2 * k + 1], xy[2 * k], xy[2 * k + 1]);
  return n;
}

template <class S>
inline constexpr S half_pi = static_cast<S>(1.57079632679489661923132169163975144L);

// A heading in the LiDAR frame (counter-clockwise from its +x, the right) -> the ego frame
// (counter-clockwise from forward). Not wrapped to (-pi, pi]: callers that compare angles wrap.
template <class S>
constexpr S lidar_yaw_to_ego(S yaw_lidar) noexcept {
  return yaw_lidar - half_pi<S>;
}

template <class S>
constexpr S ego_yaw_to_lidar(S yaw_ego) noexcept {
  return yaw_ego + half_pi<S>;
}

// An mmdet3d v0.17 LiDARInstance3DBoxes yaw (as UniAD's and VAD's info files hold it) -> the
// nuScenes LiDAR-frame yaw: -(yaw + pi/2), the line VAD's and UniAD's metrics apply. The map is
// an involution, so it also converts back.
template <class S>
constexpr S mmdet3d_yaw_to_lidar(S yaw) noexcept {
  return -(yaw + half_pi<S>);
}

}  // namespace vdt::eval
