// vdt/planner/occupancy_cost.hpp - a BEV occupancy cost of a planned path, the cost functor that
// Policy::plan_batch takes to pick one of K sampled plans (docs/planner.md, "K samples and the
// occupancy cost").
//
//   const planner::OccupancyCost<float>::Grid grid{bev, 8, 50, 50, {-50, 50, 2}, {-50, 50, 2}};
//   float weights[8];
//   VDT_TRY(planner::default_channel_weights(channel_names, Span<float>(weights, 8)));
//   VDT_ASSIGN_OR_RETURN(auto cost, planner::OccupancyCost<float>::create(grid, weights, {4.084, 1.85, 1.485793}));
//   VDT_TRY(policy.plan_batch(in, k, noise, out_k, best_out, ws, cost, &best));
//
// The cost of a path p_0 .. p_{n-1} (absolute waypoints, metres, ego frame, x forward, y left):
//
//   cost(p) = sum_j  mean_{q in box_j}  sum_c w_c bev[c, cell(q)]
//
// where box_j is the ego box (length L, width W) at waypoint j: its centre `offset` metres ahead
// of p_j along the heading theta_j, the direction of the segment p_{j-1} -> p_j (p_{-1} = the ego
// origin (0, 0); a segment shorter than 1 mm keeps the previous heading, theta_{-1} = 0, the current
// heading). The mean over the box is a midpoint rule: ceil(L / step) x ceil(W / step) points at
// the centres of equal sub-rectangles of the box (step = Options::sample_step, 0.25 m by default),
// each reading the BEV cell that contains it (LSS layout (C, X, Y): bev[(c X + i) Y + k], cell i
// covering [x.lower + i x.step, x.lower + (i + 1) x.step), likewise k along y); a point outside the
// grid reads Options::outside. So the cost is in the grid's units summed over the waypoints: a path
// whose every box lies on cells of weighted value v costs n v, independent of the grid's
// resolution. The default weights (default_channel_weights) are 1 on the channels off_road,
// vehicle, pedestrian and other_object (the sim's BEV, docs/sim_sensors.md) and 0 elsewhere: the
// cost is the occupied and off-road mass under the ego box along the path.
//
// Nothing here allocates or throws. create() checks the grid, the weights, the box and the
// options, and that every weighted channel holds finite values; operator() checks the path. Every
// error is a Status naming the value that is wrong.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <string_view>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt::planner {

// One axis of a BEV grid as LSS's xbound / ybound: [lower, upper) in cells of `step` metres.
struct BevAxis {
  double lower = -50, upper = 50, step = 0.5;
};

// The ego box: length along the heading, width across, its centre `offset` metres ahead of the
// waypoint (a rear-axle waypoint: the rear axle to box centre distance; a box-centre waypoint: 0).
struct EgoBox {
  double length = 4.084, width = 1.85, offset = 0;
};

// The channels default_channel_weights() weights 1.
inline constexpr std::string_view kDefaultCostChannels[] = {"off_road", "vehicle", "pedestrian", "other_object"};

// weights[c] = 1 when names[c] is one of kDefaultCostChannels, else 0. The counts must agree.
template <class S>
Status default_channel_weights(Span<const std::string_view> names, Span<S> weights) noexcept {
  if (names.size() != weights.size()) {
    return Status(Errc::shape_mismatch, "occupancy cost: ", names.size(), " channel names for ", weights.size(),
                  " weights");
  }
  for (std::size_t c = 0; c < names.size(); ++c) {
    bool on = false;
    for (std::string_view d : kDefaultCostChannels) on = on || names[c] == d;
    weights[c] = on ? S(1) : S(0);
  }
  return {};
}

template <class S>
class OccupancyCost {
 public:
  static constexpr std::size_t max_channels = 256;
  static constexpr std::size_t max_box_points = 4096;  // bounds the work per waypoint
  static constexpr double min_segment = 1e-3;          // metres: a shorter segment keeps the heading

  // A view of one scene's BEV grid (C, X, Y) and its geometry. The grid is not copied: it must
  // outlive the cost.
  struct Grid {
    Span<const S> bev;
    std::size_t channels = 0, nx = 0, ny = 0;
    BevAxis x{}, y{};
  };
  struct Options {
    double sample_step = 0.25;  // metres between the box's sample points (at most)
    double outside = 0;         // the weighted value of a point outside the grid
  };

  static Expected<OccupancyCost> create(const Grid& grid, Span<const S> weights, const EgoBox& ego,
                                        const Options& options = Options{}) noexcept {
    if (grid.channels == 0 || grid.nx == 0 || grid.ny == 0) {
      return Status(Errc::invalid_argument, "occupancy cost: the grid is ", grid.channels, " x ", grid.nx, " x ",
                    grid.ny, " (channels, X, Y); each must be positive");
    }
    if (grid.channels > max_channels) {
      return Status(Errc::capacity_exceeded, "occupancy cost: ", grid.channels, " channels, at most ", max_channels);
    }
    // C X Y == size, without forming a product that could overflow.
    const std::size_t size = grid.bev.size();
    if (size % grid.channels != 0 || (size / grid.channels) % grid.nx != 0 || size / grid.channels / grid.nx != grid.ny) {
      return Status(Errc::shape_mismatch, "occupancy cost: bev has ", size, " values, not the grid's (", grid.channels,
                    ", ", grid.nx, ", ", grid.ny, ")");
    }
    VDT_TRY(check_axis(grid.x, grid.nx, "x"));
    VDT_TRY(check_axis(grid.y, grid.ny, "y"));
    if (weights.size() != grid.channels) {
      return Status(Errc::shape_mismatch, "occupancy cost: ", weights.size(), " channel weights for ", grid.channels,
                    " channels");
    }
    if (!(std::isfinite(ego.length) && ego.length > 0 && std::isfinite(ego.width) && ego.width > 0 &&
          std::isfinite(ego.offset))) {
      return Status(Errc::invalid_argument, "occupancy cost: the ego box is ", ego.length, " x ", ego.width,
                    " m at offset ", ego.offset, " m; length and width must be finite and positive, offset finite");
    }
    if (!(std::isfinite(options.sample_step) && options.sample_step > 0)) {
      return Status(Errc::invalid_argument, "occupancy cost: sample_step is ", options.sample_step,
                    " m; it must be finite and positive");
    }
    if (!std::isfinite(options.outside)) {
      return Status(Errc::not_finite, "occupancy cost: the outside value is ", options.outside);
    }
    const double nl = std::ceil(ego.length / options.sample_step), nw = std::ceil(ego.width / options.sample_step);
    if (nl * nw > static_cast<double>(max_box_points)) {
      return Status(Errc::capacity_exceeded, "occupancy cost: ", nl, " x ", nw, " sample points a box (",
                    ego.length, " x ", ego.width, " m at sample_step ", options.sample_step, " m), at most ",
                    max_box_points);
    }
    OccupancyCost cost;
    cost.grid_ = grid;
    cost.ego_ = ego;
    cost.options_ = options;
    cost.points_length_ = static_cast<std::size_t>(nl);
    cost.points_width_ = static_cast<std::size_t>(nw);
    const std::size_t cells = grid.nx * grid.ny;
    for (std::size_t c = 0; c < grid.channels; ++c) {
      const double w = static_cast<double>(weights[c]);
      if (!std::isfinite(w)) return Status(Errc::not_finite, "occupancy cost: weight of channel ", c, " is ", w);
      if (w == 0) continue;
      for (std::size_t k = 0; k < cells; ++k) {
        const double v = static_cast<double>(grid.bev[c * cells + k]);
        if (!std::isfinite(v)) {
          return Status(Errc::not_finite, "occupancy cost: bev channel ", c, " cell (", k / grid.ny, ", ",
                        k % grid.ny, ") is ", v, " (a weighted channel must be finite)");
        }
      }
      cost.channel_[cost.active_] = c;
      cost.weight_[cost.active_] = w;
      ++cost.active_;
    }
    return cost;
  }

  // The cost of an absolute path [n x 2] (n >= 1), for plan_batch.
  Expected<S> operator()(Span<const S> path) const noexcept {
    if (path.size() == 0 || path.size() % 2 != 0) {
      return Status(Errc::shape_mismatch, "occupancy cost: the path has ", path.size(),
                    " values, expected n x 2 (x, y) with n >= 1");
    }
    double total = 0, heading = 0, px = 0, py = 0;
    for (std::size_t j = 0; j < path.size() / 2; ++j) {
      const double x = static_cast<double>(path[2 * j]), y = static_cast<double>(path[2 * j + 1]);
      if (!std::isfinite(x) || !std::isfinite(y)) {
        return Status(Errc::not_finite, "occupancy cost: waypoint ", j, " is (", x, ", ", y, ")");
      }
      if (std::hypot(x - px, y - py) >= min_segment) heading = std::atan2(y - py, x - px);
      total += box_mean(x, y, heading);
      px = x, py = y;
    }
    return static_cast<S>(total);
  }

  // The mean weighted value under the ego box at waypoint (x, y) with heading `heading` (radians).
  double box_mean(double x, double y, double heading) const noexcept {
    const double c = std::cos(heading), s = std::sin(heading);
    const double dl = ego_.length / static_cast<double>(points_length_);
    const double dw = ego_.width / static_cast<double>(points_width_);
    const std::size_t cells = grid_.nx * grid_.ny;
    double sum = 0;
    for (std::size_t a = 0; a < points_length_; ++a) {
      const double u = ego_.offset - ego_.length / 2 + (static_cast<double>(a) + 0.5) * dl;
      for (std::size_t b = 0; b < points_width_; ++b) {
        const double v = -ego_.width / 2 + (static_cast<double>(b) + 0.5) * dw;
        const double qx = x + u * c - v * s, qy = y + u * s + v * c;
        const double fi = std::floor((qx - grid_.x.lower) / grid_.x.step);
        const double fk = std::floor((qy - grid_.y.lower) / grid_.y.step);
        if (!(fi >= 0 && fi < static_cast<double>(grid_.nx) && fk >= 0 && fk < static_cast<double>(grid_.ny))) {
          sum += options_.outside;
          continue;
        }
        const std::size_t cell = static_cast<std::size_t>(fi) * grid_.ny + static_cast<std::size_t>(fk);
        for (std::size_t k = 0; k < active_; ++k) {
          sum += weight_[k] * static_cast<double>(grid_.bev[channel_[k] * cells + cell]);
        }
      }
    }
    return sum / static_cast<double>(points_length_ * points_width_);
  }

  std::size_t box_points() const noexcept { return points_length_ * points_width_; }

 private:
  OccupancyCost() noexcept = default;

  static Status check_axis(const BevAxis& a, std::size_t cells, const char* name) noexcept {
    if (!(std::isfinite(a.lower) && std::isfinite(a.upper) && std::isfinite(a.step) && a.step > 0 && a.upper > a.lower)) {
      return Status(Errc::invalid_argument, "occupancy cost: ", name, "bound [", a.lower, ", ", a.upper, ", ", a.step,
                    "]: expected finite lower < upper and step > 0");
    }
    const double n = (a.upper - a.lower) / a.step;
    if (std::fabs(n - static_cast<double>(cells)) > 1e-6 * n) {
      return Status(Errc::shape_mismatch, "occupancy cost: ", name, "bound [", a.lower, ", ", a.upper, ", ", a.step,
                    "] has ", n, " cells, the grid ", cells);
    }
    return {};
  }

  Grid grid_{};
  EgoBox ego_{};
  Options options_{};
  std::size_t points_length_ = 1, points_width_ = 1, active_ = 0;
  std::array<std::size_t, max_channels> channel_{};
  std::array<double, max_channels> weight_{};
};

}  // namespace vdt::planner
