// vdt/eval/metrics.hpp - open-loop planning metrics over a dataset: L2 and collision rates per
// step and at the convention's horizons, accumulated sample by sample without allocating.
//
//   VDT_ASSIGN_OR_RETURN(auto acc, eval::MetricAccumulator::create(eval::stp3()));
//   for (each sample) VDT_TRY(acc.add(eval::SampleView<float>{pred, gt, valid, occupancy, {}}));
//   const eval::MetricTable table = acc.table();   // table.l2[h], table.box_col[h], ...
//
// Definitions (n = samples counted, T = a horizon in steps, sums over the counted samples):
//   l2[t]        = hypot(px - gx, py - gy) at step t, in double;
//   col[t]       = the step's collision (box or point check) and not (mask_gt_collisions and the
//                  ground-truth path's own box collides at t);
//   at_t(T)      = sum[T-1] / n;
//   mean_to_t(T) = (sum[0] + ... + sum[T-1]) / (n * T);
//   any_to_t(T)  = (number of samples with col[t] for some t < T) / n   (collisions only).
// SampleFilter::all_samples counts every sample, an invalid step adding 0 to every sum;
// fully_valid leaves out a sample with any invalid step among the convention's steps. Collision
// rates are fractions. With no sample counted every rate and L2 is NaN (0 / 0).
//
// The checks per step: CollisionMethod::raster runs collision_raster.hpp's box_collisions (box
// check, obj_box_col) and point_collisions (point check, obj_col) on the canonical occupancy, and
// box_collisions on the GT path for the mask; CollisionMethod::exact runs collision_exact.hpp's
// exact_collisions on the predicted and the GT path, and its point check is the predicted waypoint
// inside or on the edge of a selected box of that step.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/eval/collision_exact.hpp"
#include "vdt/eval/collision_raster.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/grid.hpp"

namespace vdt::eval {

// One sample's per-step values, before masking and aggregation.
struct SampleResult {
  std::int32_t steps = 0;
  std::array<double, kMaxSteps> l2{};  // hypot(dx, dy) in double; 0 where invalid
  // Flags, nonzero = true: the step is valid; the predicted waypoint's cell is occupied (point
  // check, obj_col); the predicted ego box collides (box check, obj_box_col); the ground-truth
  // path's ego box collides (what mask_gt_collisions masks).
  std::array<std::uint8_t, kMaxSteps> valid{}, point_col{}, box_col{}, gt_col{};
};

// One sample's inputs, all in the caller's storage, in the ego frame (x forward, y left, m).
template <class S>
struct SampleView {
  Span<const S> pred, gt;          // steps * 2 each, (x0, y0, x1, y1, ...)
  Span<const std::uint8_t> valid;  // steps flags, nonzero = valid; empty = all valid
  OccupancyView occupancy;         // raster method: >= steps x N x N canonical, N = grid.size
  Span<const AgentBox<S>> boxes;   // exact method: the ground-truth boxes of every step
};

struct MetricTable {
  MetricConvention convention;
  std::int64_t samples_seen = 0;          // accepted by add()
  std::int64_t samples_counted = 0;       // in the denominators (samples_seen minus the filtered)
  std::int64_t gt_collisions_masked = 0;  // counted valid (sample, step) pairs masked by a GT collision
  std::int32_t steps = 0;
  // Per step t (index t = step t + 1): the mean over counted samples of the value at that step.
  std::array<double, kMaxSteps> l2_step{}, point_col_step{}, box_col_step{};
  // At convention.horizons, in the convention's l2 and collision modes.
  std::array<double, 3> l2{}, box_col{}, point_col{};
  double l2_avg = 0, box_col_avg = 0, point_col_avg = 0;  // the mean of the three horizons
};

namespace detail {
// The waypoint (px, py) inside or on the edge of the oriented box: the exact method's point check.
template <class S>
bool point_in_box(double px, double py, const OrientedBox<S>& b) noexcept {
  const double dx = px - static_cast<double>(b.x);
  const double dy = py - static_cast<double>(b.y);
  const double c = std::cos(static_cast<double>(b.yaw));
  const double s = std::sin(static_cast<double>(b.yaw));
  const double u = dx * c + dy * s;  // along the box's length
  const double v = -dx * s + dy * c;
  return std::fabs(u) <= static_cast<double>(b.length) / 2 && std::fabs(v) <= static_cast<double>(b.width) / 2;
}
}  // namespace detail

class MetricAccumulator {
 public:
  // check(convention), then the ego footprint for the raster method (capacity_exceeded when the
  // grid is too fine for EgoFootprint::capacity cells).
  static Expected<MetricAccumulator> create(const MetricConvention& convention) noexcept {
    VDT_TRY(check(convention));
    MetricAccumulator acc;
    acc.convention_ = convention;
    if (convention.method == CollisionMethod::raster) {
      if (Status s = make_footprint(convention, acc.footprint_); !s.is_ok()) {
        return Status(s.code(), "convention '", convention.name, "': ego footprint: ", s.message());
      }
    }
    return acc;
  }

  const MetricConvention& convention() const noexcept { return convention_; }
  const EgoFootprint& footprint() const noexcept { return footprint_; }
  // Calls of add() so far, accepted or not: the index the next sample's errors name.
  std::int64_t calls() const noexcept { return calls_; }

  // One sample's per-step values without accumulating them. Checks, naming the sample (the
  // index calls()) and the tensor: pred and gt hold steps * 2 finite values, valid holds steps
  // flags or none; the raster method needs an occupancy of grid.size x grid.size cells and at
  // least `steps` steps, the exact method the boxes (each checked by exact_collisions()).
  template <class S>
  Status evaluate(const SampleView<S>& sample, SampleResult& out) const noexcept {
    static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>, "SampleView<float> or SampleView<double>");
    const MetricConvention& c = convention_;
    const auto steps = static_cast<std::size_t>(c.steps);
    const std::size_t want = steps * 2;
    if (sample.pred.size() != want || sample.gt.size() != want) {
      const bool p = sample.pred.size() != want;
      return Status(Errc::shape_mismatch, "sample ", calls_, ": ", p ? "pred" : "gt", " has ",
                    p ? sample.pred.size() : sample.gt.size(), " values, expected steps x 2 = ", want,
                    " (convention '", c.name, "', ", c.steps, " waypoints of (x, y))");
    }
    if (!sample.valid.empty() && sample.valid.size() != steps) {
      return Status(Errc::shape_mismatch, "sample ", calls_, ": valid has ", sample.valid.size(),
                    " flags, expected steps = ", steps, " or none (all valid)");
    }
    for (int which = 0; which < 2; ++which) {
      const Span<const S> path = which == 0 ? sample.pred : sample.gt;
      for (std::size_t k = 0; k < want; ++k) {
        if (!std::isfinite(path[k])) {
          return Status(Errc::not_finite, "sample ", calls_, ": ", which == 0 ? "pred" : "gt", " step ", k / 2,
                        (k % 2 == 0) ? " x" : " y", " is ", path[k],
                        " (every step must be finite, invalid ones too)");
        }
      }
    }
    if (c.method == CollisionMethod::raster) {
      const OccupancyView& o = sample.occupancy;
      if (o.data == nullptr) return Status(Errc::invalid_argument, "sample ", calls_, ": occupancy has no data (raster method)");
      if (o.size != c.grid.size) {
        return Status(Errc::shape_mismatch, "sample ", calls_, ": occupancy is ", o.size, " x ", o.size,
                      " cells a step, expected grid.size = ", c.grid.size);
      }
      if (o.steps < c.steps) {
        return Status(Errc::shape_mismatch, "sample ", calls_, ": occupancy has ", o.steps,
                      " steps, expected at least steps = ", c.steps);
      }
    }

    out = SampleResult{};
    out.steps = c.steps;
    for (std::size_t t = 0; t < steps; ++t) {
      out.valid[t] = sample.valid.empty() || sample.valid[t] != 0 ? 1 : 0;
      const double dx = static_cast<double>(sample.pred[2 * t]) - static_cast<double>(sample.gt[2 * t]);
      const double dy = static_cast<double>(sample.pred[2 * t + 1]) - static_cast<double>(sample.gt[2 * t + 1]);
      // hypot: no overflow of dx^2 + dy^2 (finite coordinates up to ~1e308); within an ulp of the sqrt form.
      out.l2[t] = out.valid[t] ? std::hypot(dx, dy) : 0.0;
      if (!std::isfinite(out.l2[t])) {  // only when pred - gt itself overflows double
        return Status(Errc::out_of_range, "sample ", calls_, ": pred and gt at step ", t, " are ", dx, ", ", dy,
                      " m apart: the L2 distance overflows double");
      }
    }
    const Span<std::uint8_t> box(out.box_col.data(), steps), point(out.point_col.data(), steps),
        gt(out.gt_col.data(), steps);
    if (c.method == CollisionMethod::raster) {
      box_collisions<S>(c, footprint_, sample.pred, sample.occupancy, box);
      point_collisions<S>(c, sample.pred, sample.occupancy, point);
      box_collisions<S>(c, footprint_, sample.gt, sample.occupancy, gt);
    } else {
      if (Status s = exact_collisions<S>(c, sample.pred, sample.boxes, box); !s.is_ok()) {
        return Status(s.code(), "sample ", calls_, ": boxes: ", s.message());
      }
      if (Status s = exact_collisions<S>(c, sample.gt, sample.boxes, gt); !s.is_ok()) {
        return Status(s.code(), "sample ", calls_, ": boxes (gt path): ", s.message());
      }
      for (const AgentBox<S>& a : sample.boxes) {
        if (a.step < 0 || a.step >= c.steps || !class_selected(a.cls, c.classes)) continue;
        const auto t = static_cast<std::size_t>(a.step);
        if (detail::point_in_box(static_cast<double>(sample.pred[2 * t]), static_cast<double>(sample.pred[2 * t + 1]),
                                 a.box)) {
          out.point_col[t] = 1;
        }
      }
    }
    return {};
  }

  // evaluate() and accumulate. On error nothing is accumulated (the call still counts in calls()).
  template <class S>
  Status add(const SampleView<S>& sample) noexcept {
    SampleResult r;
    if (Status s = evaluate(sample, r); !s.is_ok()) {
      ++calls_;
      return s;
    }
    return add(r);
  }

  // A sample evaluated elsewhere: steps must equal the convention's, l2 finite and >= 0 at the
  // valid steps (the invalid ones are not read).
  Status add(const SampleResult& r) noexcept {
    const std::int64_t index = calls_++;
    const MetricConvention& c = convention_;
    if (r.steps != c.steps) {
      return Status(Errc::shape_mismatch, "sample ", index, ": result has ", r.steps, " steps, the convention '",
                    c.name, "' ", c.steps);
    }
    const auto steps = static_cast<std::size_t>(c.steps);
    bool all_valid = true;
    for (std::size_t t = 0; t < steps; ++t) {
      if (r.valid[t] == 0) {
        all_valid = false;
        continue;
      }
      if (!std::isfinite(r.l2[t]) || r.l2[t] < 0) {
        return Status(Errc::not_finite, "sample ", index, ": l2 at step ", t, " is ", r.l2[t],
                      ", expected finite and >= 0");
      }
    }
    ++samples_seen_;
    if (c.samples == SampleFilter::fully_valid && !all_valid) return {};
    ++samples_counted_;
    bool any_box = false, any_point = false;
    std::size_t h = 0;
    for (std::size_t t = 0; t < steps; ++t) {
      if (r.valid[t] != 0) {
        const bool masked = c.mask_gt_collisions && r.gt_col[t] != 0;
        gt_masked_ += masked ? 1 : 0;
        const bool box = r.box_col[t] != 0 && !masked;
        const bool point = r.point_col[t] != 0 && !masked;
        l2_sum_[t] += r.l2[t];
        box_sum_[t] += box ? 1 : 0;
        point_sum_[t] += point ? 1 : 0;
        any_box = any_box || box;
        any_point = any_point || point;
      }
      // Horizons are increasing (check()), so each is reached once, in order.
      while (h < c.horizons.size() && static_cast<std::size_t>(c.horizons[h]) == t + 1) {
        any_box_sum_[h] += any_box ? 1 : 0;
        any_point_sum_[h] += any_point ? 1 : 0;
        ++h;
      }
    }
    return {};
  }

  MetricTable table() const noexcept {
    const MetricConvention& c = convention_;
    MetricTable out;
    out.convention = c;
    out.samples_seen = samples_seen_;
    out.samples_counted = samples_counted_;
    out.gt_collisions_masked = gt_masked_;
    out.steps = c.steps;
    const double n = static_cast<double>(samples_counted_);
    const auto steps = static_cast<std::size_t>(c.steps);
    const double nan = std::numeric_limits<double>::quiet_NaN();
    for (std::size_t t = 0; t < steps; ++t) {
      out.l2_step[t] = samples_counted_ > 0 ? l2_sum_[t] / n : nan;
      out.box_col_step[t] = samples_counted_ > 0 ? static_cast<double>(box_sum_[t]) / n : nan;
      out.point_col_step[t] = samples_counted_ > 0 ? static_cast<double>(point_sum_[t]) / n : nan;
    }
    const auto mean_to = [&](const auto& sums, std::size_t T) noexcept {
      double s = 0;
      for (std::size_t t = 0; t < T; ++t) s += static_cast<double>(sums[t]);
      return s / (n * static_cast<double>(T));
    };
    for (std::size_t h = 0; h < 3; ++h) {
      const auto T = static_cast<std::size_t>(c.horizons[h]);
      if (samples_counted_ == 0) {
        out.l2[h] = out.box_col[h] = out.point_col[h] = nan;
        continue;
      }
      out.l2[h] = c.l2 == L2Mode::at_t ? out.l2_step[T - 1] : mean_to(l2_sum_, T);
      switch (c.collision) {
        case CollisionMode::at_t:
          out.box_col[h] = out.box_col_step[T - 1];
          out.point_col[h] = out.point_col_step[T - 1];
          break;
        case CollisionMode::mean_to_t:
          out.box_col[h] = mean_to(box_sum_, T);
          out.point_col[h] = mean_to(point_sum_, T);
          break;
        case CollisionMode::any_to_t:
          out.box_col[h] = static_cast<double>(any_box_sum_[h]) / n;
          out.point_col[h] = static_cast<double>(any_point_sum_[h]) / n;
          break;
      }
    }
    out.l2_avg = (out.l2[0] + out.l2[1] + out.l2[2]) / 3;
    out.box_col_avg = (out.box_col[0] + out.box_col[1] + out.box_col[2]) / 3;
    out.point_col_avg = (out.point_col[0] + out.point_col[1] + out.point_col[2]) / 3;
    return out;
  }

 private:
  MetricAccumulator() noexcept = default;

  MetricConvention convention_{};
  EgoFootprint footprint_{};
  std::int64_t calls_ = 0, samples_seen_ = 0, samples_counted_ = 0, gt_masked_ = 0;
  std::array<double, kMaxSteps> l2_sum_{};
  std::array<std::int64_t, kMaxSteps> box_sum_{}, point_sum_{};  // counts: exact at any dataset size
  std::array<std::int64_t, 3> any_box_sum_{}, any_point_sum_{};
};

}  // namespace vdt::eval
