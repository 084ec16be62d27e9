// vdt/eval/collision_exact.hpp - the exact collision check: the ego box of each planned step
// against the ground-truth boxes of that step, as oriented polygons (the SparseDrive /
// DiffusionDrive style), instead of the cells of an occupancy raster.
//
// Per step t with waypoint (x, y) (ego frame):
// - the ego yaw is 0 for EgoHeading::axis_aligned; for waypoint_heading it is atan2 of the step's
//   displacement (from the origin for step 0), kept at 0 when the displacement is shorter than
//   convention.heading_min_step (BEV-Planner's rule: a standing car has no heading);
// - the ego box is convention.ego_length x ego_width, its centre ego_offset metres ahead of the
//   waypoint along that yaw (the rear-axle waypoint to the box centre);
// - out[t] = 1 when it overlaps (boxes_overlap, touching counts) any box of step t whose class the
//   convention's occupancy selects (class_selected), else 0.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/eval/convention.hpp"

namespace vdt::eval {

// The ego box of step t of a path (interleaved x0, y0, x1, y1, ...; t < path.size() / 2), by the
// convention's heading rule and offset, in double.
template <class S>
OrientedBox<double> ego_box(const MetricConvention& convention, Span<const S> path, std::size_t t) noexcept {
  const double x = static_cast<double>(path[2 * t]), y = static_cast<double>(path[2 * t + 1]);
  double yaw = 0.0;
  if (convention.heading == EgoHeading::waypoint_heading) {
    const double px = t == 0 ? 0.0 : static_cast<double>(path[2 * t - 2]);
    const double py = t == 0 ? 0.0 : static_cast<double>(path[2 * t - 1]);
    const double dx = x - px, dy = y - py;
    if (!(std::sqrt(dx * dx + dy * dy) < convention.heading_min_step)) yaw = std::atan2(dy, dx);
  }
  const double offset = convention.ego_offset;
  return OrientedBox<double>{x + offset * std::cos(yaw), y + offset * std::sin(yaw), yaw, convention.ego_length,
                             convention.ego_width};
}

// out[t] for t < steps = path.size() / 2: 1 when the ego box of step t overlaps a selected box of
// step t. Errors: an odd path, more steps than out holds, a non-finite waypoint, a bad ego size
// or offset, a bad box (check_agent_boxes: its index and field, or a step outside the path).
template <class S>
Status exact_collisions(const MetricConvention& convention, Span<const S> path, Span<const AgentBox<S>> boxes,
                        Span<std::uint8_t> out) noexcept {
  if (path.size() % 2 != 0) {
    return Status(Errc::shape_mismatch, "path has ", path.size(), " values, expected steps * 2 (x, y per waypoint)");
  }
  const std::size_t steps = path.size() / 2;
  if (out.size() < steps) {
    return Status(Errc::shape_mismatch, "out holds ", out.size(), " steps, the path has ", steps);
  }
  if (steps > static_cast<std::size_t>(INT32_MAX)) {
    return Status(Errc::capacity_exceeded, "path has ", steps, " steps, more than an int32 step index");
  }
  const double sizes[3] = {convention.ego_length, convention.ego_width, convention.ego_offset};
  const char* names[3] = {"ego_length", "ego_width", "ego_offset"};
  for (int f = 0; f < 3; ++f) {
    if (!std::isfinite(sizes[f])) return Status(Errc::not_finite, "convention.", names[f], " is ", sizes[f]);
    if (f < 2 && !(sizes[f] >= 0)) {
      return Status(Errc::invalid_argument, "convention.", names[f], " is ", sizes[f], " m, expected >= 0");
    }
  }
  if (convention.heading != EgoHeading::axis_aligned && convention.heading != EgoHeading::waypoint_heading) {
    return Status(Errc::invalid_argument, "convention.heading ", static_cast<unsigned>(convention.heading),
                  " is not an EgoHeading");
  }
  if (convention.classes != OccupancyClasses::vehicles &&
      convention.classes != OccupancyClasses::vehicles_and_pedestrians) {
    return Status(Errc::invalid_argument, "convention.classes ", static_cast<unsigned>(convention.classes),
                  " is not an OccupancyClasses");
  }
  if (convention.heading == EgoHeading::waypoint_heading && !(convention.heading_min_step >= 0 &&
                                                             std::isfinite(convention.heading_min_step))) {
    return Status(Errc::invalid_argument, "convention.heading_min_step is ", convention.heading_min_step,
                  " m, expected a finite value >= 0");
  }
  for (std::size_t t = 0; t < steps; ++t) {
    if (!std::isfinite(path[2 * t]) || !std::isfinite(path[2 * t + 1])) {
      return Status(Errc::not_finite, "waypoint ", t, " is (", static_cast<double>(path[2 * t]), ", ",
                    static_cast<double>(path[2 * t + 1]), "), expected finite values");
    }
  }
  VDT_TRY(check_agent_boxes(boxes, static_cast<std::int32_t>(steps)));

  for (std::size_t t = 0; t < steps; ++t) {
    const OrientedBox<double> ego = ego_box(convention, path, t);
    double ce[8];
    detail::box_corners(ego, ce);
    if (!detail::corners_finite(ce)) {
      return Status(Errc::not_finite, "waypoint ", t, ": the ego box corners overflow (",
                    static_cast<double>(path[2 * t]), ", ", static_cast<double>(path[2 * t + 1]), ")");
    }
    std::uint8_t hit = 0;
    for (std::size_t k = 0; k < boxes.size() && hit == 0; ++k) {
      const AgentBox<S>& a = boxes[k];
      if (static_cast<std::size_t>(a.step) != t || !class_selected(a.cls, convention.classes)) continue;
      double cb[8];
      detail::box_corners(a.box, cb);
      if (detail::corners_overlap(ce, ego.yaw, cb, static_cast<double>(a.box.yaw))) hit = 1;
    }
    out[t] = hit;
  }
  return {};
}

}  // namespace vdt::eval
