// vdt/eval/box.hpp - oriented boxes in the ego frame, their corners and the separating-axis test
// of two boxes: the geometry of the exact collision check (collision_exact.hpp, the SparseDrive /
// DiffusionDrive style) and of the occupancy builder (occupancy.hpp).
//
// A box is its centre (x, y) in the ego frame (x forward, y left, metres), its yaw (radians,
// counter-clockwise from +x) and its length along the yaw and width across it. Every computation
// runs in double whatever S is, so a float box and the same box in double give the same answer.
//
// boxes_overlap() counts touching as overlap: two boxes that share only an edge or a corner
// overlap (shapely's Polygon.intersects says the same, and so does a raster that paints both
// cells of a shared edge).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/convention.hpp"

namespace vdt::eval {

// nuScenes' categories folded to what the occupancy conventions tell apart: vehicle ('vehicle.*':
// ST-P3 draws an annotation when 'vehicle' is in its category name), pedestrian ('human.*') and
// other (animals, movable objects, ...), which no convention draws.
enum class BoxClass : std::uint8_t { vehicle, pedestrian, other };

template <class S>
struct OrientedBox {
  S x, y;      // centre, ego frame, metres
  S yaw;       // radians, counter-clockwise from +x
  S length;    // along the yaw, metres
  S width;     // across the yaw, metres
};

// A ground-truth agent at one future step of a sample.
template <class S>
struct AgentBox {
  std::int32_t step;   // 0-based future step the box belongs to
  BoxClass cls;
  OrientedBox<S> box;
};

// Whether a class is part of the occupancy of a convention: vehicles always, pedestrians with
// vehicles_and_pedestrians (ST-P3/VAD), `other` never.
constexpr bool class_selected(BoxClass cls, OccupancyClasses classes) noexcept {
  switch (cls) {
    case BoxClass::vehicle: return true;
    case BoxClass::pedestrian: return classes == OccupancyClasses::vehicles_and_pedestrians;
    case BoxClass::other: return false;
  }
  return false;
}

namespace detail {
// The corners in double, counter-clockwise from front-left: front-left, rear-left, rear-right,
// front-right, as (x0, y0, x1, y1, ...). Each coordinate is centre + half-length term + half-width
// term, added in that order (tools/gen_eval_boxes_reference.py computes them the same way).
template <class S>
inline void box_corners(const OrientedBox<S>& b, double out[8]) noexcept {
  const double x = static_cast<double>(b.x), y = static_cast<double>(b.y);
  const double yaw = static_cast<double>(b.yaw);
  const double hl = 0.5 * static_cast<double>(b.length), hw = 0.5 * static_cast<double>(b.width);
  const double c = std::cos(yaw), s = std::sin(yaw);
  const double ux = c * hl, uy = s * hl;    // half-length along the heading
  const double nx = -s * hw, ny = c * hw;   // half-width to the left
  out[0] = x + ux + nx; out[1] = y + uy + ny;
  out[2] = x - ux + nx; out[3] = y - uy + ny;
  out[4] = x - ux - nx; out[5] = y - uy - ny;
  out[6] = x + ux - nx; out[7] = y + uy - ny;
}

// Overlap of two corner sets on the four face normals (the heading and its left normal of each
// box). Closed intervals: separated only when one interval ends strictly before the other starts.
inline bool corners_overlap(const double a[8], double yaw_a, const double b[8], double yaw_b) noexcept {
  const double axes[4][2] = {{std::cos(yaw_a), std::sin(yaw_a)}, {-std::sin(yaw_a), std::cos(yaw_a)},
                             {std::cos(yaw_b), std::sin(yaw_b)}, {-std::sin(yaw_b), std::cos(yaw_b)}};
  for (const auto& axis : axes) {
    double amin = a[0] * axis[0] + a[1] * axis[1], amax = amin;
    double bmin = b[0] * axis[0] + b[1] * axis[1], bmax = bmin;
    for (int k = 1; k < 4; ++k) {
      const double pa = a[2 * k] * axis[0] + a[2 * k + 1] * axis[1];
      const double pb = b[2 * k] * axis[0] + b[2 * k + 1] * axis[1];
      amin = pa < amin ? pa : amin;
      amax = pa > amax ? pa : amax;
      bmin = pb < bmin ? pb : bmin;
      bmax = pb > bmax ? pb : bmax;
    }
    if (amax < bmin || bmax < amin) return false;  // a separating axis
  }
  return true;
}

inline bool corners_finite(const double c[8]) noexcept {
  for (int k = 0; k < 8; ++k) {
    if (!std::isfinite(c[k])) return false;
  }
  return true;
}
}  // namespace detail

// The four corners (x0, y0, ..., x3, y3), counter-clockwise from front-left: front-left,
// rear-left, rear-right, front-right.
template <class S>
void corners(const OrientedBox<S>& b, S out[8]) noexcept {
  double c[8];
  detail::box_corners(b, c);
  for (int k = 0; k < 8; ++k) out[k] = static_cast<S>(c[k]);
}

// The separating axis theorem on the two boxes' face normals. Touching counts as overlap. The
// boxes are finite with non-negative sizes (check_box); zero sizes are fine (a segment, a point).
template <class S>
bool boxes_overlap(const OrientedBox<S>& a, const OrientedBox<S>& b) noexcept {
  double ca[8], cb[8];
  detail::box_corners(a, ca);
  detail::box_corners(b, cb);
  return detail::corners_overlap(ca, static_cast<double>(a.yaw), cb, static_cast<double>(b.yaw));
}

// A box fit for the geometry: every field finite, length and width >= 0, corners finite (a huge
// centre plus a huge length can overflow). The Status names the box ("box 3") and the field.
template <class S>
Status check_box(const OrientedBox<S>& b, std::size_t index) noexcept {
  const S fields[5] = {b.x, b.y, b.yaw, b.length, b.width};
  const char* names[5] = {"x", "y", "yaw", "length", "width"};
  for (int f = 0; f < 5; ++f) {
    if (!std::isfinite(fields[f])) {
      return Status(Errc::not_finite, "box ", index, ": ", names[f], " is ", static_cast<double>(fields[f]),
                    ", expected a finite value");
    }
  }
  if (!(b.length >= 0)) {
    return Status(Errc::invalid_argument, "box ", index, ": length is ", static_cast<double>(b.length),
                  " m, expected >= 0");
  }
  if (!(b.width >= 0)) {
    return Status(Errc::invalid_argument, "box ", index, ": width is ", static_cast<double>(b.width),
                  " m, expected >= 0");
  }
  double c[8];
  detail::box_corners(b, c);
  if (!detail::corners_finite(c)) {
    return Status(Errc::not_finite, "box ", index, ": a corner overflows (x ", static_cast<double>(b.x), ", y ",
                  static_cast<double>(b.y), ", length ", static_cast<double>(b.length), ", width ",
                  static_cast<double>(b.width), ")");
  }
  return {};
}

// check_box() of every box, plus its class and its step: 0 <= step < steps.
template <class S>
Status check_agent_boxes(Span<const AgentBox<S>> boxes, std::int32_t steps) noexcept {
  for (std::size_t k = 0; k < boxes.size(); ++k) {
    const AgentBox<S>& a = boxes[k];
    if (a.cls != BoxClass::vehicle && a.cls != BoxClass::pedestrian && a.cls != BoxClass::other) {
      return Status(Errc::invalid_argument, "box ", k, ": class ", static_cast<unsigned>(a.cls),
                    " is not a BoxClass (0 vehicle, 1 pedestrian, 2 other)");
    }
    if (a.step < 0 || a.step >= steps) {
      return Status(Errc::out_of_range, "box ", k, ": step is ", a.step, ", expected 0 .. ", steps - 1, " (",
                    steps, " steps)");
    }
    VDT_TRY(check_box(a.box, k));
  }
  return {};
}

}  // namespace vdt::eval
