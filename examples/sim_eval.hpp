// Shared by vdt_sim_report and vdt_evaluate_planner: the eval conventions adapted to the sim's
// waypoints, and the constant-velocity baseline, so that SIM.md's tables and the planner's
// evaluation measure the same thing the same way.
#pragma once

#include <cstddef>

#include <vdt/bev/grid.hpp>
#include <vdt/core/span.hpp>
#include <vdt/eval/convention.hpp>
#include <vdt/sim/scene.hpp>

namespace vdt_examples {

// The sim's waypoints are rear-axle positions (the sim's ego frame), so a convention (eval::stp3(),
// eval::uniad(), ...) is used with path_origin rear_axle and the sim's own ego box (kEgoLength x
// kEgoWidth, centred kEgoCenterX ahead of the waypoint); every other field stays the convention's.
inline vdt::eval::MetricConvention on_rear_axle(vdt::eval::MetricConvention c, vdt::eval::CollisionMethod method) {
  c.path_origin = vdt::eval::PathOrigin::rear_axle;
  c.ego_offset = vdt::sim::kEgoCenterX;
  c.ego_length = vdt::sim::kEgoLength;
  c.ego_width = vdt::sim::kEgoWidth;
  c.method = method;
  return c;
}

// The same in words, for a report.
inline constexpr const char* kRearAxleText =
    "The sim's waypoints are rear-axle positions, so each convention runs with path_origin rear_axle and the ego "
    "box (4.084 x 1.85 m) centred kEgoCenterX = 1.485793 m ahead of the waypoint, the sim's own ego box (the "
    "conventions' box sits 0.5 m ahead of nuScenes' LiDAR, itself 0.985793 m ahead of the rear axle); every other "
    "field is eval::stp3()'s or eval::uniad()'s.";

// vdt_synth --grid coarse, the grid the shipped planner reads: 50 x 50 cells of 2 m, depths
// 4 .. 44 m in 21 bins, 4 x 11 feature pixels (LSS's defaults otherwise).
inline vdt::bev::GridSpec coarse_grid() {
  vdt::bev::GridSpec g;
  g.x = {-50, 50, 2};
  g.y = {-50, 50, 2};
  g.d = {4, 46, 2};
  g.downsample = 32;
  return g;
}

// Constant velocity: the current ego speed along the current heading (+x of the ego frame),
// x_j = v t_j, y_j = 0, t_j = kKeyframeDt (j + 1). out holds 2 * steps values (x0, y0, x1, ...).
template <class S>
void constant_velocity(double speed, vdt::Span<S> out) {
  for (std::size_t t = 0; t + 1 < out.size(); t += 2) {
    out[t] = static_cast<S>(speed * vdt::sim::kKeyframeDt * static_cast<double>(t / 2 + 1));
    out[t + 1] = 0;
  }
}

}  // namespace vdt_examples
