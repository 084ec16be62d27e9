// vdt/planner/loss.hpp - the planner's loss, Eq. 2 of VDT-Auto (§II-D), for evaluation:
//
//   L = MSE(path, gt) + MSE(cumsum(path), cumsum(gt))
//
// The paper prints the second term as the MSE of the sums over j = 1..n; with its sentence on
// "the cumulative sum of the waypoints" it is read as the cumulative sums, compared at every j
// (docs/planner.md, "Losses"). Each MSE is torch's F.mse_loss with reduction "mean": the mean over
// all 2n values of a path (x and y of n waypoints), and over every path of a batch.
//
// The path representation (planner::PathRepr) decides what is compared:
//   deltas    r_j = a_j - a_{j-1}, a_{-1} = (0, 0): cumsum(r) = a, so the second term is the
//             position error and the first the step error;
//   absolute  r_j = a_j: the second term weighs early waypoints more (each enters every later sum).
// eq2_loss() takes paths already in their representation; eq2_loss_from_waypoints() takes absolute
// waypoints (what Policy::plan returns and datasets hold) and puts both into `repr` first. The
// PyTorch mirror is tools/vdt_torch/losses.py (eq2_loss, eq2_loss_from_waypoints), which training
// uses with autograd; the two agree (tests/planner/test_loss_pipeline.cpp).
//
// Precision: float paths are accumulated in double (every difference, square and running sum),
// and the result is rounded to float once, so the float result is within one rounding of the
// exact value of its float inputs. Nothing is allocated; the call is O(2n) per path.
#pragma once

#include <cmath>
#include <cstddef>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/planner/config.hpp"

namespace vdt::planner {

// The two terms of Eq. 2 and their sum (total = mse + cumsum_mse, added in the accumulation type
// and rounded once).
template <class S>
struct Eq2Terms {
  S mse = 0;
  S cumsum_mse = 0;
  S total = 0;
};

namespace detail {

// invalid_argument / shape_mismatch / not_finite for a batch of [paths x waypoints x 2] values,
// named "eq2_loss: pred[1, 3, 0] is nan" (path, waypoint, coordinate).
template <class S>
Status check_eq2_inputs(Span<const S> pred, Span<const S> gt, std::size_t waypoints, const char* pred_name,
                        const char* gt_name) noexcept {
  if (waypoints == 0) return Status(Errc::invalid_argument, "eq2_loss: waypoints is 0 (a path needs at least one)");
  std::size_t per_path = 0;
  if (!checked_mul(waypoints, std::size_t{2}, per_path)) {
    return Status(Errc::capacity_exceeded, "eq2_loss: ", waypoints, " waypoints overflow the size of a path");
  }
  if (pred.size() == 0 || pred.size() % per_path != 0) {
    return Status(Errc::shape_mismatch, "eq2_loss: ", pred_name, " has ", pred.size(),
                  " values, not a positive multiple of 2 x ", waypoints, " waypoints");
  }
  if (gt.size() != pred.size()) {
    return Status(Errc::shape_mismatch, "eq2_loss: ", gt_name, " has ", gt.size(), " values, ", pred_name, " has ",
                  pred.size());
  }
  const Span<const S> spans[2] = {pred, gt};
  const char* names[2] = {pred_name, gt_name};
  for (int k = 0; k < 2; ++k) {
    if (check_finite(spans[k], names[k]).is_ok()) continue;
    for (std::size_t i = 0; i < spans[k].size(); ++i) {
      if (std::isfinite(spans[k][i])) continue;
      return Status(Errc::not_finite, "eq2_loss: ", names[k], "[", i / per_path, ", ", i % per_path / 2, ", ", i % 2,
                    "] is ", spans[k][i], " (path, waypoint, coordinate)");
    }
  }
  return {};
}

// Eq. 2 over representations, the values read through get(span, i) (the representation of
// element i, in the accumulation type A).
template <class S, class A, class Get>
Expected<Eq2Terms<S>> eq2_accumulate(Span<const S> pred, Span<const S> gt, std::size_t waypoints,
                                     Get&& get) noexcept {
  const std::size_t per_path = 2 * waypoints, paths = pred.size() / per_path;
  A se = 0, cse = 0;  // sums of squared errors of the values and of their cumulative sums
  for (std::size_t p = 0; p < paths; ++p) {
    A cum[2] = {0, 0};  // cumsum(pred) - cumsum(gt), per coordinate
    for (std::size_t j = 0; j < waypoints; ++j) {
      for (std::size_t c = 0; c < 2; ++c) {
        const std::size_t i = p * per_path + 2 * j + c;
        const A e = get(pred, i) - get(gt, i);
        se += e * e;
        cum[c] += e;
        cse += cum[c] * cum[c];
      }
    }
  }
  const auto count = static_cast<A>(pred.size());
  const A mse = se / count, cumsum_mse = cse / count;
  Eq2Terms<S> out;
  out.mse = static_cast<S>(mse);
  out.cumsum_mse = static_cast<S>(cumsum_mse);
  out.total = static_cast<S>(mse + cumsum_mse);
  if (!std::isfinite(out.total)) {
    return Status(Errc::not_finite, "eq2_loss: the loss of finite paths overflows (mse ", out.mse, ", cumsum_mse ",
                  out.cumsum_mse, ")");
  }
  return out;
}

template <class S>
using Eq2Accumulator = std::conditional_t<std::is_same_v<S, float>, double, S>;

}  // namespace detail

// Eq. 2 for paths in their representation: pred and gt hold [paths x waypoints x 2] values
// (row-major, x then y), one path or a batch, compared value by value; the means are over all
// pred.size() values (F.mse_loss "mean"). The cumulative sums run along each path (the second
// axis), separately for x and y. Errors: waypoints 0 (invalid_argument), a size that is not a
// positive multiple of 2 x waypoints or sizes that differ (shape_mismatch), NaN or infinity in
// either input, named by path, waypoint and coordinate, or a loss that overflows (not_finite).
template <class S>
Expected<Eq2Terms<S>> eq2_loss(Span<const S> pred, Span<const S> gt, std::size_t waypoints) noexcept {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>, "eq2_loss: float or double");
  using A = detail::Eq2Accumulator<S>;
  VDT_TRY(detail::check_eq2_inputs(pred, gt, waypoints, "pred", "gt"));
  return detail::eq2_accumulate<S, A>(pred, gt, waypoints,
                                      [](Span<const S> x, std::size_t i) { return static_cast<A>(x[i]); });
}

// Eq. 2 for absolute waypoints a (metres, [paths x waypoints x 2], as Policy::plan returns them),
// both put into `repr` first: deltas compares r_j = a_j - a_{j-1} (a_{-1} = 0) and their cumulative
// sums (= a); absolute compares a and its cumulative sums. The differences are taken in the
// accumulation type (double for float), so they add no rounding of their own. Errors as eq2_loss.
template <class S>
Expected<Eq2Terms<S>> eq2_loss_from_waypoints(Span<const S> pred, Span<const S> gt, std::size_t waypoints,
                                              PathRepr repr) noexcept {
  static_assert(std::is_same_v<S, float> || std::is_same_v<S, double>, "eq2_loss: float or double");
  using A = detail::Eq2Accumulator<S>;
  VDT_TRY(detail::check_eq2_inputs(pred, gt, waypoints, "pred", "gt"));
  if (repr == PathRepr::absolute) {
    return detail::eq2_accumulate<S, A>(pred, gt, waypoints,
                                        [](Span<const S> x, std::size_t i) { return static_cast<A>(x[i]); });
  }
  if (repr != PathRepr::deltas) return Status(Errc::invalid_argument, "eq2_loss: unknown path representation");
  const std::size_t per_path = 2 * waypoints;
  return detail::eq2_accumulate<S, A>(pred, gt, waypoints, [per_path](Span<const S> x, std::size_t i) {
    const A a = static_cast<A>(x[i]);
    return i % per_path < 2 ? a : a - static_cast<A>(x[i - 2]);  // the first waypoint is its own delta
  });
}

// The same for paths of Config::waypoints in Config::path, the representation the policy
// denoises in.
template <class Config, class S>
Expected<Eq2Terms<S>> eq2_loss_from_waypoints(Span<const S> pred, Span<const S> gt) noexcept {
  return eq2_loss_from_waypoints(pred, gt, static_cast<std::size_t>(Config::waypoints), Config::path);
}

}  // namespace vdt::planner
