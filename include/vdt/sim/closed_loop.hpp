// vdt/sim/closed_loop.hpp - a planner drives the synthetic world (docs/closed_loop.md).
//
// At each 0.5 s keyframe the caller hands in a plan (6 waypoints in the current ego frame, what
// every planner here outputs); a pure-pursuit controller (Coulter 1992) with a PD speed loop on
// a kinematic bicycle follows it at 10 Hz until the next keyframe, under steering, steering-rate
// and acceleration limits; the world's agents advance; the next Frame is built from the ego's new
// pose. Every 0.1 s the ego box is checked against the agents and the drivable area, and the
// episode is scored in the spirit of NAVSIM's PDM score (Dauner et al. 2024):
//
//   PDMS = NC * DAC * (5 TTC + 5 EP + 2 C) / 12
//
// with NC no at-fault collision, DAC drivable-area compliance, TTC time-to-collision above 1 s,
// EP ego progress along the route relative to the expert driver of the same seed, C comfort.
// docs/closed_loop.md gives every formula and the differences from NAVSIM.
//
// Library rules as the rest of sim: no allocation, no exceptions, a Status naming the bad field;
// double throughout, so the same seed and plans give the same bytes. A ClosedLoop is about 180 kB
// (two Worlds and the trace): keep it in static or heap storage, not on a small stack.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "vdt/core/random.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/sim/road.hpp"
#include "vdt/sim/scene.hpp"
#include "vdt/sim/world.hpp"

namespace vdt::sim {

// docs/sim.md's stream 7: the per-keyframe seeds of a closed-loop episode (the simulated VLM's
// answer at each keyframe draws from its own seed, so that answers differ between keyframes).
inline constexpr std::uint64_t kStreamClosedLoop = 7;
inline constexpr std::int32_t kMaxClosedLoopKeyframes = kMaxEpisodeKeyframes - kFutureSteps;  // 54
inline constexpr std::size_t kMaxClosedLoopStates = static_cast<std::size_t>(kMaxClosedLoopKeyframes) * kSubsteps + 1;
inline constexpr std::size_t kPlanPoints = static_cast<std::size_t>(kFutureSteps) + 1;  // the start and 6 waypoints

// The seed of keyframe k's random draws in episode `seed`: words 2k, 2k + 1 of
// PhiloxStream(seed, kStreamClosedLoop) as one 64-bit value.
inline std::uint64_t keyframe_seed(std::uint64_t seed, std::int32_t keyframe) noexcept {
  PhiloxStream r(seed, kStreamClosedLoop);
  r.seek(2 * static_cast<std::uint64_t>(keyframe < 0 ? 0 : keyframe));
  return r.next_u64();
}

// ---- the vehicle and the controller ----------------------------------------------------------------

// The kinematic bicycle about the rear axle: x' = v cos(yaw), y' = v sin(yaw),
// yaw' = v tan(steer) / wheelbase, v' = accel (v >= 0: the ego does not reverse).
struct VehicleLimits {
  double wheelbase = 2.588;      // m: the Renault Zoe of nuScenes
  double max_steer = 0.55;       // rad at the front wheels (the Zoe's 10.6 m turning circle needs 0.49)
  double max_steer_rate = 0.6;   // rad/s
  double max_accel = 3.0;        // m/s^2
  double max_decel = 6.0;        // m/s^2 of braking: the world's IDM clamp b_max
  double max_speed = 37.5;       // m/s: the Zoe's 135 km/h (and within World::step's 60 m/s)
};

struct ControllerOptions {
  VehicleLimits vehicle{};
  // Pure pursuit: the look-ahead point lies L = clamp(lookahead_time * v, lookahead_min,
  // lookahead_max) metres along the plan beyond the ego's closest point on it.
  double lookahead_time = 0.8, lookahead_min = 3.0, lookahead_max = 20.0;
  // The speed loop: accel = a_ref + k_speed (v_ref - v) + k_position (s_ref - s), s the ego's arc
  // length along the plan (critically damped at 1 rad/s).
  double k_position = 1.0, k_speed = 2.0;
  int integration_steps = 10;    // the bicycle is integrated at 10 x 10 Hz (midpoint rule)
};

// The ego's motion state at one 10 Hz instant, world frame, rear axle.
struct EgoMotion {
  double t = 0;             // s since the episode started
  double x = 0, y = 0, yaw = 0, v = 0;
  double steer = 0;         // rad, front wheels, held over the next 0.1 s
  double accel = 0;         // m/s^2 over the last 0.1 s: (v - v_before) / 0.1
  double yaw_rate = 0;      // rad/s at this instant: v tan(steer) / wheelbase
};

// A plan as the controller tracks it: the ego's position when it was made and the 6 waypoints,
// world frame, at t = 0, 0.5, ..., 3 s, with their cumulative arc lengths.
struct TrackedPlan {
  std::array<double, kPlanPoints> x{}, y{}, s{};
  double ext_cos = 1, ext_sin = 0;  // beyond the end: along the last segment longer than 0.1 m
};

namespace detail {

inline double clamp(double v, double lo, double hi) noexcept { return v < lo ? lo : (v > hi ? hi : v); }

// The arc length along the plan at time tau (s since the plan): linear between the waypoints;
// beyond 3 s at the last segment's speed.
inline double plan_s_at(const TrackedPlan& p, double tau) noexcept {
  const double u = tau / kKeyframeDt;
  if (u <= 0) return 0;
  const auto last = static_cast<double>(kFutureSteps);
  if (u >= last) return p.s[kPlanPoints - 1] + (u - last) * (p.s[kPlanPoints - 1] - p.s[kPlanPoints - 2]);
  const auto j = static_cast<std::size_t>(u);
  return p.s[j] + (u - static_cast<double>(j)) * (p.s[j + 1] - p.s[j]);
}
// The reference speed: each segment's mean speed at its mid-time, linear between mid-times and
// extrapolated before the first (from the first two: a re-plan does not drop its acceleration),
// held after the last; its slope is the reference acceleration. Clipped at 0.
inline void plan_speed_at(const TrackedPlan& p, double tau, double& v, double& a) noexcept {
  const double u = tau / kKeyframeDt - 0.5;  // in segment mid-times
  auto seg = [&p](std::size_t j) { return (p.s[j + 1] - p.s[j]) / kKeyframeDt; };
  const auto segments = static_cast<double>(kFutureSteps);
  if (u >= segments - 1) {
    v = seg(kPlanPoints - 2), a = 0;
    return;
  }
  const auto j = u <= 0 ? std::size_t{0} : static_cast<std::size_t>(u);
  const double f = u - static_cast<double>(j);
  v = seg(j) + f * (seg(j + 1) - seg(j));
  a = (seg(j + 1) - seg(j)) / kKeyframeDt;
  if (v < 0) v = 0, a = 0;
}

// The closest point to (x, y) of the plan's polyline continued straight beyond its end: its arc
// length (past the end when the ego has overshot it, so that a plan to stop brakes to a stop).
inline double plan_project(const TrackedPlan& p, double x, double y) noexcept {
  double best = 1e300, best_s = 0;
  for (std::size_t j = 0; j + 1 < kPlanPoints; ++j) {
    const double dx = p.x[j + 1] - p.x[j], dy = p.y[j + 1] - p.y[j], len2 = dx * dx + dy * dy;
    double u = len2 > 1e-12 ? ((x - p.x[j]) * dx + (y - p.y[j]) * dy) / len2 : 0.0;
    u = clamp(u, 0.0, 1.0);
    const double px = p.x[j] + u * dx - x, py = p.y[j] + u * dy - y, d2 = px * px + py * py;
    if (d2 < best) best = d2, best_s = p.s[j] + u * (p.s[j + 1] - p.s[j]);
  }
  constexpr std::size_t e = kPlanPoints - 1;
  const double over = (x - p.x[e]) * p.ext_cos + (y - p.y[e]) * p.ext_sin;
  if (over > 0) {
    const double px = p.x[e] + over * p.ext_cos - x, py = p.y[e] + over * p.ext_sin - y;
    if (px * px + py * py <= best) best_s = p.s[e] + over;
  }
  return best_s;
}

// The point at arc length q along the plan (continued straight beyond its end).
inline void plan_point(const TrackedPlan& p, double q, double& x, double& y) noexcept {
  for (std::size_t j = 0; j + 1 < kPlanPoints; ++j) {
    const double len = p.s[j + 1] - p.s[j];
    if (q <= p.s[j + 1] && len > 1e-12) {
      const double u = clamp((q - p.s[j]) / len, 0.0, 1.0);
      x = p.x[j] + u * (p.x[j + 1] - p.x[j]);
      y = p.y[j] + u * (p.y[j + 1] - p.y[j]);
      return;
    }
  }
  const double over = q - p.s[kPlanPoints - 1];
  x = p.x[kPlanPoints - 1] + over * p.ext_cos;
  y = p.y[kPlanPoints - 1] + over * p.ext_sin;
}

}  // namespace detail

// The plan (x0, y0, ..., x5, y5 in the ego frame of `ego_world`) as the controller tracks it.
// invalid_argument for a size other than 12, not_finite naming the value, out_of_range for a
// waypoint more than 200 m away.
inline Status make_tracked_plan(Span<const double> plan, const Pose2& ego_world, TrackedPlan& out) noexcept {
  constexpr std::size_t n = 2 * static_cast<std::size_t>(kFutureSteps);
  if (plan.size() != n)
    return Status(Errc::invalid_argument, "sim::make_tracked_plan: the plan holds ", plan.size(), " values, expected ", n,
                  " (6 waypoints x, y)");
  for (std::size_t k = 0; k < n; ++k) {
    if (!std::isfinite(plan[k]))
      return Status(Errc::not_finite, "sim::make_tracked_plan: waypoint ", k / 2, " ", k % 2 ? "y" : "x", " is ", plan[k]);
    if (std::fabs(plan[k]) > 200.0)
      return Status(Errc::out_of_range, "sim::make_tracked_plan: waypoint ", k / 2, " ", k % 2 ? "y" : "x", " is ", plan[k],
                    " m, more than 200 m from the ego");
  }
  out = TrackedPlan{};
  out.x[0] = ego_world.x, out.y[0] = ego_world.y;
  for (std::size_t j = 1; j < kPlanPoints; ++j) {
    const Pose2 w = to_world({plan[2 * (j - 1)], plan[2 * (j - 1) + 1], 0}, ego_world);
    out.x[j] = w.x, out.y[j] = w.y;
    out.s[j] = out.s[j - 1] + std::hypot(out.x[j] - out.x[j - 1], out.y[j] - out.y[j - 1]);
  }
  out.ext_cos = std::cos(ego_world.yaw), out.ext_sin = std::sin(ego_world.yaw);
  for (std::size_t j = kPlanPoints - 1; j > 0; --j) {
    const double dx = out.x[j] - out.x[j - 1], dy = out.y[j] - out.y[j - 1], len = std::hypot(dx, dy);
    if (len > 0.1) {
      out.ext_cos = dx / len, out.ext_sin = dy / len;
      break;
    }
  }
  return Status{};
}

// One 0.1 s control period: the steering and acceleration commands at `e` for the plan made tau
// seconds ago, then the bicycle integrated over the period. e.t advances by 0.1 s.
inline void control_step(const ControllerOptions& o, const TrackedPlan& plan, double tau, EgoMotion& e) noexcept {
  const VehicleLimits& lim = o.vehicle;
  constexpr double dt = kSubstepDt;
  // Lateral: pure pursuit towards the look-ahead point, curvature 2 y_l / d^2 in the ego frame.
  const double s_e = detail::plan_project(plan, e.x, e.y);
  const double L = detail::clamp(o.lookahead_time * e.v, o.lookahead_min, o.lookahead_max);
  double gx = 0, gy = 0;
  detail::plan_point(plan, s_e + L, gx, gy);
  const double c = std::cos(e.yaw), sn = std::sin(e.yaw);
  const double lx = c * (gx - e.x) + sn * (gy - e.y), ly = -sn * (gx - e.x) + c * (gy - e.y);
  const double d2 = lx * lx + ly * ly;
  const double kappa = d2 > 1e-6 ? 2.0 * ly / d2 : 0.0;
  double steer = detail::clamp(std::atan(lim.wheelbase * kappa), -lim.max_steer, lim.max_steer);
  const double max_delta = lim.max_steer_rate * dt;
  steer = e.steer + detail::clamp(steer - e.steer, -max_delta, max_delta);
  // Longitudinal: track the plan's arc length in time.
  double v_ref = 0, a_ref = 0;
  detail::plan_speed_at(plan, tau, v_ref, a_ref);
  const double s_ref = detail::plan_s_at(plan, tau);
  const double accel = detail::clamp(a_ref + o.k_speed * (v_ref - e.v) + o.k_position * (s_ref - s_e), -lim.max_decel,
                                     lim.max_accel);
  // The bicycle, midpoint rule, the speed clipped to [0, max_speed].
  const int n = o.integration_steps;
  const double h = dt / n, tan_steer = std::tan(steer), v0 = e.v;
  for (int i = 0; i < n; ++i) {
    double v1 = e.v + accel * h;
    if (v1 < 0) v1 = 0;
    if (v1 > lim.max_speed) v1 = e.v > lim.max_speed ? e.v : lim.max_speed;
    const double vm = 0.5 * (e.v + v1);
    const double yaw_m = e.yaw + 0.5 * h * vm * tan_steer / lim.wheelbase;
    e.x += h * vm * std::cos(yaw_m);
    e.y += h * vm * std::sin(yaw_m);
    e.yaw = wrap_angle(e.yaw + h * vm * tan_steer / lim.wheelbase);
    e.v = v1;
  }
  e.steer = steer;
  e.accel = (e.v - v0) / dt;
  e.yaw_rate = e.v * tan_steer / lim.wheelbase;
  e.t += dt;
}

// ---- the scores --------------------------------------------------------------------------------------

// nuPlan's comfort bounds, as NAVSIM's devkit uses them.
struct ComfortBounds {
  double max_abs_jerk = 8.37;        // m/s^3, of the acceleration's magnitude
  double max_abs_lat_accel = 4.89;   // m/s^2
  double min_lon_accel = -4.05, max_lon_accel = 2.40;  // m/s^2
  double max_abs_lon_jerk = 4.13;    // m/s^3
  double max_abs_yaw_accel = 1.93;   // rad/s^2
  double max_abs_yaw_rate = 0.95;    // rad/s
};

struct ScoreOptions {
  double ttc_horizon = 1.0;     // s: TTC fails when a collision would come within this (0.1 s steps)
  double stopped_speed = 0.05;  // m/s: a collision while the ego is slower is not its fault
  double min_progress = 5.0;    // m: EP = 1 when the expert progresses less
  ComfortBounds comfort{};
};

struct ClosedLoopOptions {
  std::int32_t keyframes = 20;  // planning steps (10 s at 2 Hz); the episode runs longer by the 3 s future
  ControllerOptions controller{};
  ScoreOptions score{};
};

enum class EpisodeEnd : std::uint8_t { running, completed, collision, off_road };
inline constexpr const char* episode_end_name(EpisodeEnd e) noexcept {
  switch (e) {
    case EpisodeEnd::running: return "running";
    case EpisodeEnd::completed: return "completed";
    case EpisodeEnd::collision: return "collision";
    case EpisodeEnd::off_road: return "off_road";
  }
  return "?";
}

// The derivative-based comfort measures of the driven states (extremes over the episode).
struct ComfortMeasures {
  double max_abs_jerk = 0, max_abs_lat_accel = 0, min_lon_accel = 0, max_lon_accel = 0, max_abs_lon_jerk = 0,
         max_abs_yaw_accel = 0, max_abs_yaw_rate = 0;
};

struct EpisodeScore {
  // The sub-scores and the PDM score (docs/closed_loop.md).
  double nc = 1, dac = 1, ttc = 1, ep = 1, comfort = 1, pdms = 1;
  EpisodeEnd end = EpisodeEnd::running;
  double end_time = 0;              // s: the last state's time
  std::int32_t keyframes = 0;       // plans followed
  bool collided = false, at_fault = false;
  std::int32_t collision_agent = -1;  // the first collision's agent id
  double collision_time = -1;
  bool off_road = false, ttc_violated = false;
  double progress = 0, expert_progress = 0;  // m along the route from the start
  ComfortMeasures measures{};
};

namespace detail {
// The first derivative per sample of f over samples lo .. hi (at least 5) by the Savitzky-Golay
// filter of window 5 and order 2, as scipy.signal.savgol_filter(x, 5, 2, deriv=1, mode="interp"):
// the quadratic least-squares fit to the 5 samples centred on i (u = -2 .. 2) has slope
// sum(u f) / 10 there; within 2 samples of an end, the fit to the 5 end samples, evaluated at
// i's position u: b + 2 c u with b = sum(u f) / 10 and c = sum((u^2 - 2) f) / 14.
template <class F>
double savgol_slope(F&& f, std::size_t lo, std::size_t hi, std::size_t i) noexcept {
  std::size_t centre = i;
  if (centre < lo + 2) centre = lo + 2;
  if (centre + 2 > hi) centre = hi - 2;
  double b = 0, c = 0;
  for (int u = -2; u <= 2; ++u) {
    const double v = f(static_cast<std::size_t>(static_cast<std::ptrdiff_t>(centre) + u));
    b += u * v;
    c += (u * u - 2) * v;
  }
  b /= 10.0, c /= 14.0;
  const double at = static_cast<double>(static_cast<std::ptrdiff_t>(i) - static_cast<std::ptrdiff_t>(centre));
  return b + 2.0 * c * at;
}
}  // namespace detail

// The measures of `states` (10 Hz; states[0] is the start, whose acceleration is the warm-up's
// and is left out): the longitudinal acceleration is each period's speed change over 0.1 s, the
// lateral one v * yaw_rate; the jerks (of the longitudinal acceleration, and of the magnitude of
// the acceleration vector) and the yaw acceleration are their time derivatives by
// detail::savgol_slope (nuPlan smooths its derivatives with a Savitzky-Golay filter too). An
// episode shorter than 5 derivative samples has no derivative measures (0).
inline ComfortMeasures comfort_measures(Span<const EgoMotion> states) noexcept {
  ComfortMeasures m;
  const std::size_t n = states.size();
  if (n < 2) return m;
  auto lon = [&](std::size_t i) { return states[i].accel; };
  auto lat = [&](std::size_t i) { return states[i].v * states[i].yaw_rate; };
  auto mag = [&](std::size_t i) { return std::hypot(states[i].accel, states[i].v * states[i].yaw_rate); };
  auto yaw_rate = [&](std::size_t i) { return states[i].yaw_rate; };
  m.min_lon_accel = m.max_lon_accel = states[1].accel;
  for (std::size_t i = 1; i < n; ++i) {
    const double a = lon(i);
    m.min_lon_accel = a < m.min_lon_accel ? a : m.min_lon_accel;
    m.max_lon_accel = a > m.max_lon_accel ? a : m.max_lon_accel;
    m.max_abs_lat_accel = std::fmax(m.max_abs_lat_accel, std::fabs(lat(i)));
    m.max_abs_yaw_rate = std::fmax(m.max_abs_yaw_rate, std::fabs(yaw_rate(i)));
    if (n - 1 >= 5) {  // samples 1 .. n-1
      m.max_abs_lon_jerk = std::fmax(m.max_abs_lon_jerk, std::fabs(detail::savgol_slope(lon, 1, n - 1, i)) / kSubstepDt);
      m.max_abs_jerk = std::fmax(m.max_abs_jerk, std::fabs(detail::savgol_slope(mag, 1, n - 1, i)) / kSubstepDt);
    }
  }
  if (n >= 5) {  // samples 0 .. n-1: the start's yaw rate is the warm-up's steering, held
    for (std::size_t i = 0; i < n; ++i)
      m.max_abs_yaw_accel = std::fmax(m.max_abs_yaw_accel, std::fabs(detail::savgol_slope(yaw_rate, 0, n - 1, i)) / kSubstepDt);
  }
  return m;
}

inline bool comfortable(const ComfortMeasures& m, const ComfortBounds& b) noexcept {
  return m.max_abs_jerk <= b.max_abs_jerk && m.max_abs_lat_accel <= b.max_abs_lat_accel &&
         m.min_lon_accel >= b.min_lon_accel && m.max_lon_accel <= b.max_lon_accel &&
         m.max_abs_lon_jerk <= b.max_abs_lon_jerk && m.max_abs_yaw_accel <= b.max_abs_yaw_accel &&
         m.max_abs_yaw_rate <= b.max_abs_yaw_rate;
}

// The ego's box at a motion state (world frame): the sim's ego box, kEgoCenterX ahead of the axle.
inline eval::OrientedBox<double> ego_box(const EgoMotion& e) noexcept {
  return {e.x + kEgoCenterX * std::cos(e.yaw), e.y + kEgoCenterX * std::sin(e.yaw), e.yaw, kEgoLength, kEgoWidth};
}
inline eval::OrientedBox<double> agent_box(const AgentState& a) noexcept { return {a.x, a.y, a.yaw, a.length, a.width}; }

// Whether the agent's centre lies ahead of the ego's rear axle (along the ego's heading).
inline bool ahead_of(const EgoMotion& e, const AgentState& a) noexcept {
  return std::cos(e.yaw) * (a.x - e.x) + std::sin(e.yaw) * (a.y - e.y) > 0;
}

// A collision's fault, nuPlan's rule simplified: not the ego's when it is stopped (slower than
// stopped_speed) or the agent's centre lies behind its rear axle (it was hit from behind).
inline bool at_fault(const EgoMotion& e, const AgentState& a, double stopped_speed) noexcept {
  return e.v >= stopped_speed && ahead_of(e, a);
}

// NC's value of an at-fault collision: 0 with a vehicle or a pedestrian, 0.5 with a static
// object (barrier, traffic cone), as NAVSIM's.
inline double at_fault_nc(vlm::ObjectClass c) noexcept {
  return c == vlm::ObjectClass::barrier || c == vlm::ObjectClass::traffic_cone ? 0.5 : 0.0;
}

// TTC's check: the ego (along its heading at its speed) and the agent (at its velocity) overlap
// within `horizon` seconds, at 0.1 s steps. Only for a moving ego and an agent ahead of it.
inline bool ttc_within(const EgoMotion& e, const AgentState& a, double horizon, double stopped_speed) noexcept {
  if (e.v < stopped_speed || !ahead_of(e, a)) return false;
  const double ce = std::cos(e.yaw), se = std::sin(e.yaw);
  const int steps = static_cast<int>(std::floor(horizon / kSubstepDt + 1e-9));
  for (int k = 1; k <= steps; ++k) {
    const double tau = kSubstepDt * k;
    EgoMotion f = e;
    f.x += e.v * tau * ce, f.y += e.v * tau * se;
    eval::OrientedBox<double> b = agent_box(a);
    b.x += a.vx * tau, b.y += a.vy * tau;
    if (eval::boxes_overlap(ego_box(f), b)) return true;
  }
  return false;
}

// ---- the runner ---------------------------------------------------------------------------------------

class ClosedLoop {
 public:
  // The world of `world` (its episode_keyframes replaced by options.keyframes + kFutureSteps, so
  // that every keyframe's Frame has its 3 s ground truth) and the expert's drive of the same seed
  // (World::step_expert for options.keyframes keyframes), the progress reference.
  static Status create(const WorldOptions& world, const ClosedLoopOptions& options, ClosedLoop& out) noexcept {
    VDT_TRY(check(options));
    std::memset(static_cast<void*>(&out), 0, sizeof(ClosedLoop));
    out.options_ = options;
    WorldOptions wo = world;
    wo.episode_keyframes = options.keyframes + kFutureSteps;
    VDT_TRY(World::create(wo, out.world_));
    out.expert_ = out.world_;
    out.expert_poses_[0] = out.expert_.frame().ego_world;
    for (std::int32_t k = 0; k < options.keyframes; ++k) {
      VDT_TRY(out.expert_.step_expert());
      out.expert_poses_[static_cast<std::size_t>(k) + 1] = out.expert_.frame().ego_world;
    }
    const Path& route = out.world_.params().route;
    out.s0_ = project(route, out.world_.frame().ego_world.x, out.world_.frame().ego_world.y).s;
    out.score_ = EpisodeScore{};
    out.score_.expert_progress = project(route, out.expert_poses_[static_cast<std::size_t>(options.keyframes)].x,
                                         out.expert_poses_[static_cast<std::size_t>(options.keyframes)].y).s - out.s0_;
    EgoMotion& e = out.states_[0];
    const Frame& f = out.world_.frame();
    e.t = 0, e.x = f.ego_world.x, e.y = f.ego_world.y, e.yaw = f.ego_world.yaw, e.v = f.speed;
    // The steering that holds the current yaw rate (the warm-up's), within the limits.
    const double k = f.speed > 0.5 ? f.yaw_rate / f.speed : 0.0;
    e.steer = detail::clamp(std::atan(options.controller.vehicle.wheelbase * k), -options.controller.vehicle.max_steer,
                            options.controller.vehicle.max_steer);
    e.accel = f.accel;
    e.yaw_rate = e.v * std::tan(e.steer) / options.controller.vehicle.wheelbase;
    out.n_states_ = 1;
    return Status{};
  }

  static Status check(const ClosedLoopOptions& o) noexcept {
    if (o.keyframes < 1 || o.keyframes > kMaxClosedLoopKeyframes)
      return Status(Errc::out_of_range, "sim::ClosedLoop: options.keyframes ", o.keyframes, " outside 1..",
                    kMaxClosedLoopKeyframes);
    const ControllerOptions& c = o.controller;
    const double positive[] = {c.vehicle.wheelbase, c.vehicle.max_steer,     c.vehicle.max_steer_rate,
                               c.vehicle.max_accel, c.vehicle.max_decel,     c.lookahead_min,
                               c.lookahead_max,     o.score.ttc_horizon};
    const char* names[] = {"controller.vehicle.wheelbase", "controller.vehicle.max_steer",
                           "controller.vehicle.max_steer_rate", "controller.vehicle.max_accel",
                           "controller.vehicle.max_decel", "controller.lookahead_min", "controller.lookahead_max",
                           "score.ttc_horizon"};
    if (!(c.vehicle.max_speed > 0) || !(c.vehicle.max_speed <= kMaxStepSpeed))
      return Status(Errc::invalid_argument, "sim::ClosedLoop: options.controller.vehicle.max_speed is ", c.vehicle.max_speed,
                    ", expected in (0, ", kMaxStepSpeed, "] m/s (World::step's limit)");
    for (std::size_t i = 0; i < sizeof positive / sizeof positive[0]; ++i)
      if (!(positive[i] > 0) || !std::isfinite(positive[i]))
        return Status(Errc::invalid_argument, "sim::ClosedLoop: options.", names[i], " is ", positive[i],
                      ", expected finite and > 0");
    const double nonneg[] = {c.lookahead_time, c.k_position, c.k_speed, o.score.stopped_speed, o.score.min_progress};
    const char* nn_names[] = {"controller.lookahead_time", "controller.k_position", "controller.k_speed",
                              "score.stopped_speed", "score.min_progress"};
    for (std::size_t i = 0; i < sizeof nonneg / sizeof nonneg[0]; ++i)
      if (!(nonneg[i] >= 0) || !std::isfinite(nonneg[i]))
        return Status(Errc::invalid_argument, "sim::ClosedLoop: options.", nn_names[i], " is ", nonneg[i],
                      ", expected finite and >= 0");
    if (c.lookahead_max < c.lookahead_min)
      return Status(Errc::invalid_argument, "sim::ClosedLoop: options.controller.lookahead_max ", c.lookahead_max,
                    " < lookahead_min ", c.lookahead_min);
    if (c.integration_steps < 1 || c.integration_steps > 1000)
      return Status(Errc::out_of_range, "sim::ClosedLoop: options.controller.integration_steps ", c.integration_steps,
                    " outside 1..1000");
    return Status{};
  }

  const Frame& frame() const noexcept { return world_.frame(); }
  const World& world() const noexcept { return world_; }
  const ClosedLoopOptions& options() const noexcept { return options_; }
  bool done() const noexcept { return score_.end != EpisodeEnd::running; }
  std::int32_t keyframe() const noexcept { return score_.keyframes; }

  // Follows `plan` (x0, y0, ..., x5, y5 in frame()'s ego frame) for one keyframe: 5 control
  // periods, then the world steps to the ego's new pose. The episode ends (done()) after
  // options.keyframes plans, at a collision or when the ego box leaves the drivable area. A bad
  // plan is a Status (make_tracked_plan's) and changes nothing; so is a step once done().
  Status step(Span<const double> plan) noexcept {
    if (done())
      return Status(Errc::out_of_range, "sim::ClosedLoop::step: the episode has ended (", episode_end_name(score_.end),
                    " after ", score_.keyframes, " keyframes)");
    const std::size_t k = static_cast<std::size_t>(score_.keyframes);
    TrackedPlan& tp = plans_[k];
    VDT_TRY(make_tracked_plan(plan, world_.frame().ego_world, tp));
    const EgoMotion start = states_[n_states_ - 1];
    EgoMotion e = start;
    std::array<EgoMotion, kSubsteps> sub{};
    for (int i = 0; i < kSubsteps; ++i) {
      control_step(options_.controller, tp, kSubstepDt * i, e);
      sub[static_cast<std::size_t>(i)] = e;
    }
    const Pose2 next_in_ego = to_ego({e.x, e.y, e.yaw}, world_.frame().ego_world);
    VDT_TRY(world_.step(next_in_ego, e.v, &substeps_));
    ++score_.keyframes;
    for (std::size_t i = 0; i < static_cast<std::size_t>(kSubsteps); ++i) {
      states_[n_states_++] = sub[i];
      if (check_substep(sub[i], i)) break;
    }
    if (score_.end == EpisodeEnd::running && score_.keyframes >= options_.keyframes) score_.end = EpisodeEnd::completed;
    if (done()) finish();
    return Status{};
  }

  // The score so far (final once done()).
  const EpisodeScore& score() const noexcept { return score_; }
  // The driven states at 10 Hz from t = 0 (n = 1 + 5 per keyframe, fewer when it ended early).
  Span<const EgoMotion> states() const noexcept { return {states_.data(), n_states_}; }
  // The plans followed, world frame, one per keyframe.
  Span<const TrackedPlan> plans() const noexcept { return {plans_.data(), static_cast<std::size_t>(score_.keyframes)}; }
  // The expert's rear-axle poses at keyframes 0 .. options.keyframes (the same seed driven by it).
  Span<const Pose2> expert_poses() const noexcept {
    return {expert_poses_.data(), static_cast<std::size_t>(options_.keyframes) + 1};
  }

 private:
  // The checks of one 10 Hz state against the agents at the same instant; true when it ends the
  // episode.
  bool check_substep(const EgoMotion& e, std::size_t i) noexcept {
    const ScoreOptions& so = options_.score;
    const eval::OrientedBox<double> ego = ego_box(e);
    double corners[8];
    eval::detail::box_corners(ego, corners);
    const RoadMap& road = world_.road_world();
    bool on = true;
    for (int c = 0; c < 4; ++c) on = on && on_drivable(road, corners[2 * c], corners[2 * c + 1]);
    for (std::size_t j = 0; j < substeps_.n_agents; ++j) {
      const AgentState& a = substeps_.at[i][j];
      if (eval::boxes_overlap(ego, agent_box(a))) {
        if (!score_.collided) {
          score_.collided = true;
          score_.collision_agent = a.id;
          score_.collision_time = e.t;
          score_.at_fault = at_fault(e, a, so.stopped_speed);
          if (score_.at_fault) score_.nc = at_fault_nc(a.cls);
        }
        continue;
      }
      if (!score_.ttc_violated && ttc_within(e, a, so.ttc_horizon, so.stopped_speed)) score_.ttc_violated = true;
    }
    if (!on) score_.off_road = true;
    if (score_.collided) {
      score_.end = EpisodeEnd::collision;
      return true;
    }
    if (score_.off_road) {
      score_.end = EpisodeEnd::off_road;
      return true;
    }
    return false;
  }

  void finish() noexcept {
    EpisodeScore& s = score_;
    const EgoMotion& last = states_[n_states_ - 1];
    s.end_time = last.t;
    s.dac = s.off_road ? 0.0 : 1.0;
    s.ttc = s.ttc_violated ? 0.0 : 1.0;
    s.progress = project(world_.params().route, last.x, last.y).s - s0_;
    if (s.expert_progress < options_.score.min_progress) {
      s.ep = 1;
    } else {
      s.ep = detail::clamp(s.progress / s.expert_progress, 0.0, 1.0);
    }
    s.measures = comfort_measures(states());
    s.comfort = comfortable(s.measures, options_.score.comfort) ? 1.0 : 0.0;
    s.pdms = s.nc * s.dac * (5.0 * s.ttc + 5.0 * s.ep + 2.0 * s.comfort) / 12.0;
  }

  ClosedLoopOptions options_{};
  World world_{};
  World expert_{};
  SubstepAgents substeps_{};
  double s0_ = 0;
  EpisodeScore score_{};
  std::array<EgoMotion, kMaxClosedLoopStates> states_{};
  std::size_t n_states_ = 0;
  std::array<TrackedPlan, kMaxClosedLoopKeyframes> plans_{};
  std::array<Pose2, kMaxClosedLoopKeyframes + 1> expert_poses_{};
};

}  // namespace vdt::sim
