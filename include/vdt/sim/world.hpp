// vdt/sim/world.hpp - the seeded synthetic driving world (docs/sim_world.md): a road layout, an
// expert ego driver (IDM along a route, Treiber, Hennecke & Helbing 2000), other agents, 2 Hz
// keyframes with history and the expert's 3 s future; steppable closed loop.
//
// Library rules: no allocation, no exceptions, errors as Status. Everything is fixed capacity;
// a World is about 50 kB, so keep it in static or caller-owned storage, not on a small stack.
// Determinism: the same WorldOptions give the same bytes (Frames compare equal by memcmp: every
// Frame is zeroed before it is filled, so padding is zero too).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "vdt/core/random.hpp"
#include "vdt/core/status.hpp"
#include "vdt/sim/road.hpp"
#include "vdt/sim/scene.hpp"

namespace vdt::sim {

// Philox stream ids of the world (docs/sim.md): PhiloxStream(seed, id).
inline constexpr std::uint64_t kStreamLayout = 1;  // road geometry, ego route and speeds
inline constexpr std::uint64_t kStreamAgents = 2;  // agent counts, placements, sizes, speeds

inline constexpr double kSubstepDt = kKeyframeDt / kSubsteps;     // 0.1 s
inline constexpr double kEgoFront = kEgoCenterX + 0.5 * kEgoLength;  // rear axle -> front bumper
inline constexpr std::int32_t kMaxEpisodeKeyframes = 60;           // 30 s
inline constexpr double kMaxStepJump = 30.0;                       // m per keyframe accepted by step()
inline constexpr double kMaxStepSpeed = 60.0;                      // m/s accepted by step()

// The Intelligent Driver Model (Treiber, Hennecke & Helbing, Phys. Rev. E 62, 1805, 2000):
//   a = a_max * [1 - (v / v0)^delta - (s* / gap)^2],  s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))
// with dv = v - v_leader (the approach rate). delta = 4 as in the paper. The result is clamped
// to [-b_max, a_max] (b_max: the physical braking limit, not part of the IDM).
struct IdmParams {
  double a_max = 1.5;   // m/s^2, maximum acceleration
  double b = 2.0;       // m/s^2, comfortable deceleration
  double s0 = 2.0;      // m, jam distance to a vehicle
  double T = 1.5;       // s, time headway
  double b_max = 6.0;   // m/s^2, braking limit of the clamp
};

inline double idm_free(const IdmParams& p, double v, double v0) noexcept {
  const double r = v / (v0 > 0.1 ? v0 : 0.1);
  return p.a_max * (1.0 - (r * r) * (r * r));
}
// The interaction term's acceleration behind a leader `gap` metres ahead approaching at dv.
inline double idm_accel(const IdmParams& p, double v, double v0, double gap, double dv, double s0) noexcept {
  double dyn = v * p.T + v * dv / (2.0 * std::sqrt(p.a_max * p.b));
  if (dyn < 0) dyn = 0;
  const double s_star = s0 + dyn;
  const double g = gap > 0.1 ? gap : 0.1;
  return idm_free(p, v, v0) - p.a_max * (s_star / g) * (s_star / g);
}

// Agent sizes (length, width, height), nuScenes-like class means.
struct AgentSize {
  double length, width, height;
};
inline constexpr AgentSize kCarSize{4.5, 1.9, 1.6};
inline constexpr AgentSize kTruckSize{7.5, 2.5, 3.2};
inline constexpr AgentSize kBusSize{11.0, 2.9, 3.3};
inline constexpr AgentSize kPedestrianSize{0.7, 0.7, 1.75};

struct WorldOptions {
  Scenario scenario = Scenario::cruise;
  std::uint64_t seed = 0;
  std::int32_t episode_keyframes = 20;  // 10 s; the expert's ground truth exists up to here
};

// How an agent moves.
enum class AgentMotion : std::uint8_t {
  lane_idm,       // along its lane with the IDM (behind the vehicle ahead, yielding to pedestrians)
  parked,         // still, beside or in a lane
  walk,           // a pedestrian in a straight line at constant velocity
};

struct AgentState {
  std::int32_t id = -1;
  vlm::ObjectClass cls = vlm::ObjectClass::car;
  AgentMotion motion = AgentMotion::lane_idm;
  bool in_ego_path = false;
  double length = 0, width = 0, height = 0;
  std::size_t lane = 0;         // road lane it follows (lane motions)
  double s = 0, lateral = 0;    // arc length along the lane's Path, offset to its left
  double v = 0, v0 = 0;         // speed, IDM desired speed
  double x = 0, y = 0, yaw = 0, vx = 0, vy = 0;  // world frame
};

// The expert's state along its route. The route is a base Path plus a lateral offset profile
// o(s) = lane change blend + recovery blend (both raised-cosine, 0 -> 1 over their length).
struct EgoState {
  double s = 0, v = 0;
  double rec_s0 = 0, rec_e0 = 0, rec_len = 1;  // recovery from an off-route closed-loop pose
  double stopped_time = 0;                      // junction_stop: seconds stopped at the line
  bool released = false;                        // junction_stop: cleared to go
  Pose2 pose{};                                 // the actual world pose (closed loop: the planner's)
};

struct SimState {
  double t = 0;
  EgoState ego{};
  std::size_t n_agents = 0;
  std::array<AgentState, kMaxAgents> agents{};
};

// The agents after each 0.1 s sub-step of one keyframe step (world frame): what a closed-loop
// runner checks its ego against at 10 Hz (sim/closed_loop.hpp). Agents ignore the ego, so these
// do not depend on where it drives.
struct SubstepAgents {
  std::size_t n_agents = 0;
  std::array<std::array<AgentState, kMaxAgents>, kSubsteps> at{};
};

// The scenario's fixed parameters, drawn at creation.
struct EpisodeParams {
  Path route{};                   // the ego's base path, world frame
  double lc_start = 0, lc_length = 1, lc_offset = 0;  // lane change: offset lc_offset after the blend
  double v0 = 10;                 // desired speed, m/s
  double lat_accel = 2.0;         // m/s^2: curve speed limit sqrt(lat_accel / |curvature|)
  double curve_decel = 1.0;       // m/s^2: how early it slows for a curve
  IdmParams idm{};
  bool has_stop = false;          // junction_stop: a virtual stopped leader at the line
  double stop_s = 0;              // route arc length of the stop line
  double wait = 0;                // s to wait stopped before going (when cross traffic is clear)
  double box_s0 = 0, box_s1 = 0;  // the junction box along the crossing lanes' paths
};

namespace detail {

inline double smooth_blend(double u) noexcept {
  if (u <= 0) return 0;
  if (u >= 1) return 1;
  return 0.5 * (1.0 - std::cos(kPi * u));
}
inline double smooth_blend_slope(double u) noexcept {
  if (u <= 0 || u >= 1) return 0;
  return 0.5 * kPi * std::sin(kPi * u);
}

// The expert's lateral offset from the base path at s and its derivative d o / d s.
inline void route_offset(const EpisodeParams& p, const EgoState& e, double s, double& o, double& slope) noexcept {
  const double ul = (s - p.lc_start) / p.lc_length, ur = (s - e.rec_s0) / e.rec_len;
  o = p.lc_offset * smooth_blend(ul) + e.rec_e0 * (1.0 - smooth_blend(ur));
  slope = p.lc_offset * smooth_blend_slope(ul) / p.lc_length - e.rec_e0 * smooth_blend_slope(ur) / e.rec_len;
}

inline Pose2 route_pose(const EpisodeParams& p, const EgoState& e, double s, double* speed_scale = nullptr) noexcept {
  const Pose2 b = path_pose(p.route, s);
  double o = 0, slope = 0;
  route_offset(p, e, s, o, slope);
  const double k = path_curvature(p.route, s);
  const double along = 1.0 - k * o;
  if (speed_scale != nullptr) *speed_scale = std::sqrt(along * along + slope * slope);
  return {b.x - o * std::sin(b.yaw), b.y + o * std::cos(b.yaw), wrap_angle(b.yaw + std::atan2(slope, along))};
}

inline void place_lane_agent(const Road& road, AgentState& a) noexcept {
  if (a.motion == AgentMotion::walk) return;
  const Pose2 b = path_pose(road.paths[a.lane], a.s);
  a.x = b.x - a.lateral * std::sin(b.yaw);
  a.y = b.y + a.lateral * std::cos(b.yaw);
  a.yaw = b.yaw;
  a.vx = a.v * std::cos(b.yaw);
  a.vy = a.v * std::sin(b.yaw);
}

// The IDM behind one leader. Behind a (nearly) stopped one, once the IDM brakes, no harder than
// the constant deceleration v^2 / (2 (gap - s0)) that stops exactly at the jam distance: the
// plain IDM over-brakes at low speed and creeps up to a standing obstacle for many seconds
// (its approach is asymptotic); a driver brakes evenly and stops.
inline double leader_accel(const IdmParams& p, double v, double v0, double gap, double v_leader, double s0) noexcept {
  const double a = idm_accel(p, v, v0, gap, v - v_leader, s0);
  // Stopped within 1 m of the jam distance: stay stopped (the IDM's equilibrium at v = 0 is
  // exactly s0, and slightly beyond it the IDM creeps forward at a few mm/s).
  if (std::fabs(v_leader) < 0.5 && v == 0 && gap - s0 < 1.0) return a < 0 ? a : 0.0;
  if (std::fabs(v_leader) < 0.5 && a < 0 && v > 0) {
    const double room = gap - s0;
    if (room <= 0.05) return -p.b_max;
    const double kin = -v * v / (2.0 * room);
    if (kin > a) return kin;
  }
  return a;
}

// One 0.1 s step of every agent. Lane vehicles follow the vehicle ahead on their lane (within
// 1.5 m of their line: not the cars parked on its shoulder) and yield to pedestrians in or
// walking into their corridor, with the IDM; they do not react to the ego (in closed loop a
// planner can be hit from behind, which the collision metrics count against it).
inline void step_agents(const Road& road, SimState& st) noexcept {
  const IdmParams idm{};
  std::array<double, kMaxAgents> acc{};
  for (std::size_t i = 0; i < st.n_agents; ++i) {
    const AgentState& a = st.agents[i];
    if (a.motion != AgentMotion::lane_idm) continue;
    const Path& path = road.paths[a.lane];
    double best_gap = 1e300, leader_v = 0;
    for (std::size_t j = 0; j < st.n_agents; ++j) {
      const AgentState& b = st.agents[j];
      if (j == i) continue;
      if (b.motion == AgentMotion::walk) {
        const Projection pr = project(path, b.x, b.y);
        const double rel = pr.lateral - a.lateral, band = 0.5 * (a.width + b.width) + 0.3;
        const Pose2 f = path_pose(path, pr.s);
        const double lat_v = -std::sin(f.yaw) * b.vx + std::cos(f.yaw) * b.vy;
        const bool in = std::fabs(rel) < band || (std::fabs(rel) < band + 3.5 && rel * lat_v < -0.2 * std::fabs(rel));
        if (!in || pr.s <= a.s) continue;
        const double gap = pr.s - a.s - 0.5 * (a.length + b.width);
        if (gap < best_gap) best_gap = gap, leader_v = 0;
        continue;
      }
      if (b.lane != a.lane || b.s <= a.s || std::fabs(b.lateral - a.lateral) > 1.5) continue;
      const double gap = b.s - a.s - 0.5 * (a.length + b.length);
      if (gap < best_gap) best_gap = gap, leader_v = b.v;
    }
    acc[i] = best_gap < 1e299 ? leader_accel(idm, a.v, a.v0, best_gap, leader_v, idm.s0) : idm_free(idm, a.v, a.v0);
    if (acc[i] < -idm.b_max) acc[i] = -idm.b_max;
  }
  for (std::size_t i = 0; i < st.n_agents; ++i) {
    AgentState& a = st.agents[i];
    switch (a.motion) {
      case AgentMotion::lane_idm: {
        double v1 = a.v + acc[i] * kSubstepDt;
        if (v1 < 0) v1 = 0;
        a.s += 0.5 * (a.v + v1) * kSubstepDt;
        a.v = v1;
        place_lane_agent(road, a);
        break;
      }
      case AgentMotion::parked: break;
      case AgentMotion::walk:
        a.x += a.vx * kSubstepDt;
        a.y += a.vy * kSubstepDt;
        break;
    }
  }
}

// The expert's desired speed at s: v0, lowered ahead of and inside curves so that the lateral
// acceleration stays at lat_accel, braking for them at curve_decel.
inline double desired_speed(const EpisodeParams& p, double s) noexcept {
  double v0 = p.v0, start = 0;
  for (std::size_t i = 0; i < p.route.n; ++i) {
    const PathPiece& q = p.route.pieces[i];
    const double end = start + q.length;
    if (std::fabs(q.curvature) > 1e-9 && s < end) {
      const double vc = std::sqrt(p.lat_accel / std::fabs(q.curvature));
      const double d = start > s ? start - s : 0.0;
      const double lim = std::sqrt(vc * vc + 2.0 * p.curve_decel * d);
      if (lim < v0) v0 = lim;
    }
    start = end;
  }
  return v0;
}

// Cross traffic on the junction's crossing lanes is clear: every vehicle there has left the box
// or is more than 4 s (plus 2 m) from entering it.
inline bool cross_traffic_clear(const EpisodeParams& p, const SimState& st) noexcept {
  for (std::size_t i = 0; i < st.n_agents; ++i) {
    const AgentState& a = st.agents[i];
    if (a.motion == AgentMotion::walk || a.motion == AgentMotion::parked) continue;
    if (a.lane != kLaneNorth && a.lane != kLaneSouth) continue;
    const double rear = a.s - 0.5 * a.length, front = a.s + 0.5 * a.length;
    if (rear > p.box_s1) continue;
    if (p.box_s0 - front > 4.0 * a.v + 2.0) continue;
    return false;
  }
  return true;
}

// The expert's acceleration: the IDM behind the most restrictive leader (agents on its route,
// pedestrians about to enter it, the stop line while not released).
inline double expert_accel(const EpisodeParams& p, const SimState& st) noexcept {
  const EgoState& e = st.ego;
  const double v0 = desired_speed(p, e.s);
  double a = idm_free(p.idm, e.v, v0);
  for (std::size_t i = 0; i < st.n_agents; ++i) {
    const AgentState& g = st.agents[i];
    const Projection pr = project(p.route, g.x, g.y);
    if (pr.s <= e.s || pr.s > e.s + 150.0) continue;
    double o = 0, slope = 0;
    route_offset(p, e, pr.s, o, slope);
    const double rel = pr.lateral - o;
    const Pose2 b = path_pose(p.route, pr.s);
    const double dyaw = g.yaw - b.yaw, c = std::fabs(std::cos(dyaw)), sn = std::fabs(std::sin(dyaw));
    const double half_lat = 0.5 * (g.length * sn + g.width * c), half_long = 0.5 * (g.length * c + g.width * sn);
    const double band = half_lat + 0.5 * kEgoWidth + 0.3;
    bool leader = std::fabs(rel) < band;
    if (!leader && g.motion == AgentMotion::walk) {
      // A pedestrian within 3.5 m of the band walking towards the route (faster than 0.2 m/s
      // across it): yield already.
      const double lat_v = -std::sin(b.yaw) * g.vx + std::cos(b.yaw) * g.vy;
      leader = std::fabs(rel) < band + 3.5 && rel * lat_v < -0.2 * std::fabs(rel);
    }
    if (!leader) continue;
    const double gap = pr.s - e.s - kEgoFront - half_long;
    if (pr.s - half_long <= e.s) continue;  // beside or behind the rear axle: not ahead
    const double v_along = std::cos(b.yaw) * g.vx + std::sin(b.yaw) * g.vy;
    const double ai = leader_accel(p.idm, e.v, v0, gap, v_along, p.idm.s0);
    if (ai < a) a = ai;
  }
  if (p.has_stop && !e.released) {
    const double ai = leader_accel(p.idm, e.v, v0, p.stop_s - e.s - kEgoFront, 0.0, 0.5);
    if (ai < a) a = ai;
  }
  if (a < -p.idm.b_max) a = -p.idm.b_max;
  if (a > p.idm.a_max) a = p.idm.a_max;
  return a;
}

// The junction_stop wait: count time stopped within 5 m of the line; go once waited and clear.
inline void update_stop(const EpisodeParams& p, SimState& st, double dt) noexcept {
  EgoState& e = st.ego;
  if (!p.has_stop || e.released) return;
  if (e.v < 0.05 && p.stop_s - e.s - kEgoFront < 5.0) e.stopped_time += dt;
  if (e.stopped_time >= p.wait && cross_traffic_clear(p, st)) e.released = true;
}

// One 0.1 s step of the expert ego (from the agents' state at the start of the step), then of
// the agents.
inline void step_substep(const Road& road, const EpisodeParams& p, SimState& st) noexcept {
  EgoState& e = st.ego;
  const double a = expert_accel(p, st);
  double v1 = e.v + a * kSubstepDt;
  if (v1 < 0) v1 = 0;
  double scale = 1;
  (void)route_pose(p, e, e.s, &scale);
  e.s += 0.5 * (e.v + v1) * kSubstepDt / (scale > 0.1 ? scale : 0.1);
  e.v = v1;
  e.pose = route_pose(p, e, e.s);
  step_agents(road, st);
  st.t += kSubstepDt;
  update_stop(p, st, kSubstepDt);
}

inline void step_keyframe(const Road& road, const EpisodeParams& p, SimState& st) noexcept {
  for (int i = 0; i < kSubsteps; ++i) step_substep(road, p, st);
}

// Writes one agent in the frame of `ego` into a zeroed Agent, field by field.
inline void write_agent(const AgentState& a, const Pose2& ego, Agent& out) noexcept {
  const Pose2 q = to_ego({a.x, a.y, a.yaw}, ego);
  const double c = std::cos(ego.yaw), s = std::sin(ego.yaw);
  out.id = a.id;
  out.cls = a.cls;
  out.x = q.x;
  out.y = q.y;
  out.z = 0.5 * a.height;
  out.length = a.length;
  out.width = a.width;
  out.height = a.height;
  out.yaw = q.yaw;
  out.vx = c * a.vx + s * a.vy;
  out.vy = -s * a.vx + c * a.vy;
  out.in_ego_path = a.in_ego_path;
}

// Uniform in [lo, hi).
inline double uniform(PhiloxStream& r, double lo, double hi) noexcept { return lo + (hi - lo) * r.uniform<double>(); }
// An integer in [lo, hi].
inline int uniform_int(PhiloxStream& r, int lo, int hi) noexcept {
  return lo + static_cast<int>(r.next_u32() % static_cast<std::uint32_t>(hi - lo + 1));
}
inline bool coin(PhiloxStream& r, double p) noexcept { return r.uniform<double>() < p; }

}  // namespace detail

class World {
 public:
  // Lays out the road, the ego and the agents for options.scenario from options.seed (streams
  // kStreamLayout and kStreamAgents), and warms up kPastSteps keyframes so the history exists.
  static Status create(const WorldOptions& options, World& out) noexcept {
    const auto sc = static_cast<std::size_t>(options.scenario);
    if (sc >= kNumScenarios)
      return Status(Errc::invalid_argument, "sim::World::create: WorldOptions.scenario ", sc,
                    " is not a Scenario (0..", kNumScenarios - 1, ")");
    if (options.episode_keyframes < 1 || options.episode_keyframes > kMaxEpisodeKeyframes)
      return Status(Errc::out_of_range, "sim::World::create: WorldOptions.episode_keyframes ", options.episode_keyframes,
                    " outside 1..", kMaxEpisodeKeyframes);
    std::memset(static_cast<void*>(&out), 0, sizeof(World));
    out.options_ = options;
    VDT_TRY(out.lay_out());
    // Warm-up from t = -kPastSteps * 0.5 s: the history is simulated, not invented.
    out.state_.t = -kPastSteps * kKeyframeDt;
    out.state_.ego.pose = detail::route_pose(out.params_, out.state_.ego, out.state_.ego.s);
    for (std::size_t i = 0; i < out.state_.n_agents; ++i) detail::place_lane_agent(out.road_, out.state_.agents[i]);
    for (int k = 0; k < kPastSteps; ++k) {
      out.push_history();
      detail::step_keyframe(out.road_, out.params_, out.state_);
    }
    out.keyframe_ = 0;
    out.state_.t = 0;  // exact, whatever the sum of the sub-steps rounded to
    out.build_frame();
    return Status{};
  }

  const Frame& frame() const noexcept { return frame_; }
  const RoadMap& road_world() const noexcept { return road_.map; }
  const Road& road() const noexcept { return road_; }
  const EpisodeParams& params() const noexcept { return params_; }
  const WorldOptions& options() const noexcept { return options_; }
  // The simulated state now (world frame): the ego's route coordinate and the agents.
  const SimState& state() const noexcept { return state_; }
  std::int32_t keyframe() const noexcept { return keyframe_; }
  bool done() const noexcept { return keyframe_ + kFutureSteps > options_.episode_keyframes; }

  // The ego follows the expert for one keyframe (0.5 s): exactly the pose frame().future[0].
  Status step_expert() noexcept {
    VDT_TRY(check_not_done("step_expert"));
    push_history();
    detail::step_keyframe(road_, params_, state_);
    finish_step();
    return Status{};
  }

  // Closed loop: the ego is placed at `next_in_ego` (in the CURRENT ego frame) with speed
  // `next_speed` at the next keyframe; the agents advance 0.5 s; the expert re-projects onto its
  // route there (the lateral error is blended out over max(15 m, 3 s of travel)) and its future
  // is recomputed from the new state. `substeps`, when given, receives the agents after each
  // 0.1 s sub-step.
  Status step(const Pose2& next_in_ego, double next_speed, SubstepAgents* substeps = nullptr) noexcept {
    VDT_TRY(check_not_done("step"));
    if (!std::isfinite(next_in_ego.x) || !std::isfinite(next_in_ego.y) || !std::isfinite(next_in_ego.yaw))
      return Status(Errc::not_finite, "sim::World::step: next_in_ego (", next_in_ego.x, ", ", next_in_ego.y, ", ",
                    next_in_ego.yaw, ") is not finite");
    if (!std::isfinite(next_speed))
      return Status(Errc::not_finite, "sim::World::step: next_speed ", next_speed, " is not finite");
    if (next_speed < 0 || next_speed > kMaxStepSpeed)
      return Status(Errc::out_of_range, "sim::World::step: next_speed ", next_speed, " m/s outside 0..", kMaxStepSpeed);
    const double jump = std::hypot(next_in_ego.x, next_in_ego.y);
    if (jump > kMaxStepJump)
      return Status(Errc::out_of_range, "sim::World::step: next_in_ego jumps ", jump, " m in one keyframe (at most ",
                    kMaxStepJump, " m)");
    const Pose2 next_world = to_world(next_in_ego, state_.ego.pose);
    push_history();
    if (substeps != nullptr) substeps->n_agents = state_.n_agents;
    for (int i = 0; i < kSubsteps; ++i) {
      detail::step_agents(road_, state_);
      state_.t += kSubstepDt;
      if (substeps != nullptr) substeps->at[static_cast<std::size_t>(i)] = state_.agents;
    }
    EgoState& e = state_.ego;
    const Projection pr = project(params_.route, next_world.x, next_world.y);
    e.rec_e0 = 0;
    double o = 0, slope = 0;
    detail::route_offset(params_, e, pr.s, o, slope);  // the lane-change part alone
    e.s = pr.s;
    e.rec_s0 = pr.s;
    e.rec_e0 = pr.lateral - o;
    e.rec_len = 3.0 * next_speed > 15.0 ? 3.0 * next_speed : 15.0;
    e.v = next_speed;
    e.pose = next_world;
    detail::update_stop(params_, state_, kKeyframeDt);
    finish_step();
    return Status{};
  }

 private:
  Status check_not_done(const char* what) const noexcept {
    if (done())
      return Status(Errc::out_of_range, "sim::World::", what, ": the episode is done (keyframe ", keyframe_, " + ",
                    kFutureSteps, " future steps > episode_keyframes ", options_.episode_keyframes, ")");
    return Status{};
  }

  void push_history() noexcept {
    for (int i = 0; i + 1 < kPastSteps; ++i) history_[static_cast<std::size_t>(i)] = history_[static_cast<std::size_t>(i) + 1];
    history_[kPastSteps - 1] = state_.ego.pose;
    prev_speed_ = state_.ego.v;
  }

  void finish_step() noexcept {
    ++keyframe_;
    state_.t = keyframe_ * kKeyframeDt;
    build_frame();
  }

  // The Frame of the current state: status, history, the expert's rollout on a copy of the state
  // (agents included) as the future, the agents now and at each future step, the map.
  void build_frame() noexcept {
    Frame& f = frame_;
    std::memset(static_cast<void*>(&f), 0, sizeof(Frame));
    const Pose2 ego = state_.ego.pose;
    f.seed = options_.seed;
    f.scenario = options_.scenario;
    f.keyframe = keyframe_;
    f.t = state_.t;
    f.ego_world = ego;
    f.speed = state_.ego.v;
    // Backward differences over the last keyframe: defined the same way in open and closed loop.
    f.accel = (state_.ego.v - prev_speed_) / kKeyframeDt;
    f.yaw_rate = wrap_angle(ego.yaw - history_[kPastSteps - 1].yaw) / kKeyframeDt;
    for (std::size_t i = 0; i < kPastSteps; ++i) f.past[i] = to_ego(history_[i], ego);
    f.n_agents = state_.n_agents;
    for (std::size_t j = 0; j < state_.n_agents; ++j) detail::write_agent(state_.agents[j], ego, f.agents[j]);
    SimState roll = state_;
    for (std::size_t i = 0; i < kFutureSteps; ++i) {
      detail::step_keyframe(road_, params_, roll);
      f.future[i] = to_ego(roll.ego.pose, ego);
      f.future_speed[i] = roll.ego.v;
      f.future_valid[i] = keyframe_ + static_cast<std::int32_t>(i) + 1 <= options_.episode_keyframes ? 1 : 0;
      for (std::size_t j = 0; j < roll.n_agents; ++j) detail::write_agent(roll.agents[j], ego, f.agents_future[i][j]);
    }
    to_frame_into(road_.map, ego, f.road);
  }

  // ---- layout: the scenarios (parameter ranges in docs/sim_world.md) ----
  Status add_agent(const AgentState& a) noexcept {
    if (state_.n_agents >= kMaxAgents)  // the scenario ranges stay below it (17 at most)
      return Status(Errc::capacity_exceeded, "sim::World::create: more than kMaxAgents = ", kMaxAgents, " agents");
    AgentState& d = state_.agents[state_.n_agents];
    d = a;
    d.id = static_cast<std::int32_t>(state_.n_agents) + 1;
    ++state_.n_agents;
    return Status{};
  }
  static AgentState vehicle(PhiloxStream& r, std::size_t lane, double s, double v, AgentMotion m) noexcept {
    AgentState a;
    const double u = r.uniform<double>();
    const AgentSize base = u < 0.8 ? kCarSize : (u < 0.95 ? kTruckSize : kBusSize);
    a.cls = u < 0.8 ? vlm::ObjectClass::car : (u < 0.95 ? vlm::ObjectClass::truck : vlm::ObjectClass::bus);
    const double k = detail::uniform(r, 0.9, 1.1);
    a.length = base.length * k;
    a.width = base.width * detail::uniform(r, 0.95, 1.05);
    a.height = base.height * detail::uniform(r, 0.9, 1.1);
    a.motion = m;
    a.lane = lane;
    a.s = s;
    a.v = m == AgentMotion::parked ? 0.0 : v;
    a.v0 = a.v;
    return a;
  }
  static AgentState pedestrian(PhiloxStream& r, const Pose2& start, double heading, double speed) noexcept {
    AgentState a;
    a.cls = vlm::ObjectClass::pedestrian;
    a.motion = AgentMotion::walk;
    a.length = kPedestrianSize.length * detail::uniform(r, 0.85, 1.15);
    a.width = kPedestrianSize.width * detail::uniform(r, 0.85, 1.15);
    a.height = kPedestrianSize.height * detail::uniform(r, 0.9, 1.08);
    a.x = start.x;
    a.y = start.y;
    a.yaw = wrap_angle(heading);
    a.v = speed;
    a.vx = speed * std::cos(heading);
    a.vy = speed * std::sin(heading);
    return a;
  }
  // A pedestrian crossing lane `lane` at arc length s from its right edge (`side` m beyond it),
  // walking to the left across the road.
  Status crossing_pedestrian(PhiloxStream& r, std::size_t lane, double s, double side, bool in_path) noexcept {
    const Pose2 b = path_pose(road_.paths[lane], s);
    const double off = -(0.5 * road_.map.lanes[lane].width + side);
    AgentState a = pedestrian(r, {b.x - off * std::sin(b.yaw), b.y + off * std::cos(b.yaw), 0},
                              b.yaw + 0.5 * kPi, detail::uniform(r, 0.9, 1.5));
    a.in_ego_path = in_path;
    return add_agent(a);
  }
  // Pedestrians walking along the right sidewalk of `lane` (not crossing).
  // `away` = walking against the lane's direction only (near a junction the ego turns into).
  Status sidewalk_pedestrians(PhiloxStream& r, std::size_t lane, double s_lo, double s_hi, int count,
                              bool away = false) noexcept {
    for (int i = 0; i < count; ++i) {
      const double s = detail::uniform(r, s_lo, s_hi);
      const Pose2 b = path_pose(road_.paths[lane], s);
      // Each on its own line, 0.9 m apart (they never walk through each other).
      const double off = -(0.5 * road_.map.lanes[lane].width + 1.2 + 0.9 * i + detail::uniform(r, -0.1, 0.1));
      const bool along = detail::coin(r, 0.5) && !away;
      VDT_TRY(add_agent(pedestrian(r, {b.x - off * std::sin(b.yaw), b.y + off * std::cos(b.yaw), 0},
                                   b.yaw + (along ? 0.0 : kPi), detail::uniform(r, 0.8, 1.6))));
    }
    return Status{};
  }
  // `count` vehicles on `lane` from s_lo upward, 15..45 m apart (constant speed or IDM).
  Status lane_traffic(PhiloxStream& r, std::size_t lane, double s_lo, int count, double v_lo, double v_hi,
                      AgentMotion m) noexcept {
    double s = s_lo;
    for (int i = 0; i < count; ++i) {
      AgentState a = vehicle(r, lane, s, detail::uniform(r, v_lo, v_hi), m);
      a.s = s + 0.5 * a.length;
      VDT_TRY(add_agent(a));
      s = a.s + 0.5 * a.length + detail::uniform(r, 15.0, 45.0);
    }
    return Status{};
  }

  // lane_traffic with its count drawn from [count_lo, count_hi] and then its start from s_lo():
  // every draw is sequenced, since the evaluation order of an argument list is unspecified (two
  // draws from one stream in one call's arguments give other worlds on another compiler).
  template <class StartFn>
  Status traffic(PhiloxStream& r, std::size_t lane, StartFn&& s_lo, int count_lo, int count_hi, double v_lo,
                 double v_hi, AgentMotion m) noexcept {
    const int count = detail::uniform_int(r, count_lo, count_hi);
    const double s = s_lo();
    return lane_traffic(r, lane, s, count, v_lo, v_hi, m);
  }

  // The length of road the episode needs from the ego's start: every keyframe at up to v_max.
  double needed_length(double v_max) const noexcept {
    const double seconds = (kPastSteps + options_.episode_keyframes + kFutureSteps) * kKeyframeDt;
    return v_max * seconds + 80.0;
  }

  Status lay_out() noexcept {
    PhiloxStream L(options_.seed, kStreamLayout), A(options_.seed, kStreamAgents);
    EpisodeParams& p = params_;
    p = EpisodeParams{};
    EgoState& e = state_.ego;
    const double w = detail::uniform(L, 3.2, 3.8);
    const double s_start = 30.0;  // the ego's rear axle at the warm-up start, metres along its route
    e.s = s_start;
    e.rec_len = 1;
    switch (options_.scenario) {
      case Scenario::cruise: {
        const int same = detail::uniform_int(L, 2, 3), onc = detail::uniform_int(L, 1, 2);
        p.v0 = detail::uniform(L, 10.0, 15.0);
        e.v = p.v0 * detail::uniform(L, 0.9, 1.0);
        VDT_TRY(straight_road(same, onc, w, s_start + needed_length(p.v0 + 1.0), road_));
        p.route = road_.paths[0];
        if (detail::coin(A, 0.7)) {
          AgentState lead = vehicle(A, 0, 0, p.v0 * detail::uniform(A, 0.85, 1.05), AgentMotion::lane_idm);
          lead.s = s_start + kEgoFront + detail::uniform(A, 25.0, 45.0) + 0.5 * lead.length;
          lead.in_ego_path = true;
          VDT_TRY(add_agent(lead));
        }
        for (int i = 1; i < same; ++i)
          VDT_TRY(traffic(
              A, static_cast<std::size_t>(i),
              [&] { return s_start + detail::uniform(A, -20.0, 20.0); }, 1, 3, p.v0 * 0.9,
              p.v0 * 1.15, AgentMotion::lane_idm));
        for (int j = 0; j < onc; ++j)
          VDT_TRY(traffic(
              A, static_cast<std::size_t>(same + j), [&] { return detail::uniform(A, 0.0, 60.0); },
              2, 4, 9.0, 14.0, AgentMotion::lane_idm));
        VDT_TRY(sidewalk_pedestrians(A, 0, s_start, s_start + 120.0, detail::uniform_int(A, 0, 2)));
        break;
      }
      case Scenario::curve: {
        const int same = detail::uniform_int(L, 1, 2);
        const double radius = detail::uniform(L, 40.0, 120.0);
        const bool left = detail::coin(L, 0.5);
        double angle = detail::uniform(L, 100.0, 160.0) / radius;
        if (angle > 0.8 * kPi) angle = 0.8 * kPi;
        const double before = s_start + detail::uniform(L, 10.0, 40.0);
        p.v0 = detail::uniform(L, 10.0, 14.0);
        e.v = p.v0 * detail::uniform(L, 0.9, 1.0);
        const double total = s_start + needed_length(p.v0 + 1.0);
        const double after = total - before - radius * angle > 20.0 ? total - before - radius * angle : 20.0;
        VDT_TRY(curve_road(same, 1, w, before, radius, angle, left, after, road_));
        p.route = road_.paths[0];
        // Start at the curve's speed when it begins within the warm-up distance.
        const double vc = std::sqrt(p.lat_accel * radius);
        if (e.v > vc + 2.0) e.v = vc + 2.0;
        if (detail::coin(A, 0.5)) {
          AgentState lead = vehicle(A, 0, 0, p.v0 * detail::uniform(A, 0.9, 1.1), AgentMotion::lane_idm);
          lead.s = s_start + kEgoFront + detail::uniform(A, 25.0, 45.0) + 0.5 * lead.length;
          lead.v = e.v;
          lead.in_ego_path = true;
          VDT_TRY(add_agent(lead));
        }
        if (same == 2)
          VDT_TRY(traffic(
              A, 1, [&] { return s_start + detail::uniform(A, -10.0, 30.0); }, 1, 2, e.v * 0.9,
              e.v * 1.1, AgentMotion::lane_idm));
        VDT_TRY(traffic(
            A, static_cast<std::size_t>(same), [&] { return detail::uniform(A, 0.0, 60.0); }, 2, 4,
            7.0, 9.0, AgentMotion::lane_idm));
        break;
      }
      case Scenario::accelerate: {
        const int same = detail::uniform_int(L, 1, 2);
        p.v0 = detail::uniform(L, 12.0, 16.0);
        p.idm.a_max = detail::uniform(L, 1.5, 2.5);
        e.v = detail::uniform(L, 0.5, 3.0);
        const double length = s_start + needed_length(p.v0);
        if (detail::coin(L, 0.4)) {
          const double radius = detail::uniform(L, 200.0, 400.0);
          VDT_TRY(curve_road(same, 1, w, s_start + 20.0, radius, 60.0 / radius * 2.0, detail::coin(L, 0.5),
                             length, road_));
        } else {
          VDT_TRY(straight_road(same, 1, w, length, road_));
        }
        p.route = road_.paths[0];
        const int parked = detail::uniform_int(A, 1, 3);
        double s = s_start + detail::uniform(A, 10.0, 30.0);
        for (int i = 0; i < parked; ++i) {
          AgentState a = vehicle(A, 0, s, 0, AgentMotion::parked);
          a.lateral = -(0.5 * w + 0.3 + 0.5 * a.width);
          a.s = s;
          VDT_TRY(add_agent(a));
          s += a.length + detail::uniform(A, 3.0, 30.0);
        }
        VDT_TRY(traffic(
            A, static_cast<std::size_t>(same), [&] { return detail::uniform(A, 0.0, 60.0); }, 1, 3,
            9.0, 14.0, AgentMotion::lane_idm));
        break;
      }
      case Scenario::brake_for_obstacle: {
        const int same = detail::uniform_int(L, 1, 2);
        p.v0 = detail::uniform(L, 10.0, 14.0);
        e.v = p.v0 * detail::uniform(L, 0.9, 1.0);
        VDT_TRY(straight_road(same, 1, w, s_start + needed_length(p.v0 + 1.0), road_));
        p.route = road_.paths[0];
        const double s_obs = s_start + kEgoFront + detail::uniform(A, 32.0, 55.0);
        if (detail::coin(A, 0.5)) {
          AgentState a = vehicle(A, 0, 0, 0, AgentMotion::parked);
          a.s = s_obs + 0.5 * a.length;
          a.lateral = detail::uniform(A, -0.3, 0.3);
          a.in_ego_path = true;
          VDT_TRY(add_agent(a));
        } else {
          VDT_TRY(crossing_pedestrian(A, 0, s_obs, detail::uniform(A, 1.5, 3.0), true));
        }
        VDT_TRY(traffic(
            A, static_cast<std::size_t>(same), [&] { return detail::uniform(A, 0.0, 60.0); }, 1, 3,
            9.0, 14.0, AgentMotion::lane_idm));
        VDT_TRY(sidewalk_pedestrians(A, 0, s_start, s_start + 100.0, detail::uniform_int(A, 0, 2)));
        break;
      }
      case Scenario::junction_stop:
      case Scenario::turn_left:
      case Scenario::turn_right: {
        const int turn = options_.scenario == Scenario::turn_left ? 1 : (options_.scenario == Scenario::turn_right ? -1 : 0);
        const double half = w + detail::uniform(L, 6.0, 10.0);
        p.v0 = detail::uniform(L, 9.0, 13.0);
        e.v = p.v0 * detail::uniform(L, 0.85, 1.0);
        const double to_box = turn == 0 ? detail::uniform(L, 28.0, 50.0) : detail::uniform(L, 30.0, 60.0);
        const double cx = s_start + kEgoFront + to_box + half;
        const double arm = needed_length(p.v0 + 1.0);
        VDT_TRY(intersection_road(w, cx, half, arm, road_));
        VDT_TRY(intersection_route(w, cx, half, turn, arm, p.route));
        p.box_s0 = arm;
        p.box_s1 = arm + 2.0 * half;
        // Along every lane of the junction the box spans arc lengths [arm, arm + 2 half]. Only
        // one road's traffic drives through the box (agents do not yield to each other across
        // lanes); the other road's has already left it.
        const double exit_s = arm + 2.0 * half;
        if (turn == 0) {
          p.has_stop = true;
          p.stop_s = cx - half;
          p.wait = detail::uniform(L, 1.5, 3.5);
          // Cross traffic through the box, both ways; oncoming traffic past it.
          VDT_TRY(traffic(
              A, kLaneNorth, [&] { return arm - detail::uniform(A, 20.0, 80.0); }, 0, 2, 8.0, 12.0,
              AgentMotion::lane_idm));
          VDT_TRY(traffic(
              A, kLaneSouth, [&] { return arm - detail::uniform(A, 20.0, 80.0); }, 0, 2, 8.0, 12.0,
              AgentMotion::lane_idm));
          VDT_TRY(traffic(
              A, kLaneWest, [&] { return exit_s + detail::uniform(A, 10.0, 30.0); }, 0, 2, 8.0,
              12.0, AgentMotion::lane_idm));
        } else {
          road_.map.has_stop_line = false;
          road_.map.stop_x0 = road_.map.stop_y0 = road_.map.stop_x1 = road_.map.stop_y1 = 0;
          const std::size_t exit_lane = turn > 0 ? kLaneNorth : kLaneSouth;
          if (detail::coin(A, 0.5)) {
            AgentState lead = vehicle(A, exit_lane, 0, detail::uniform(A, 6.0, 10.0), AgentMotion::lane_idm);
            lead.s = exit_s + detail::uniform(A, 25.0, 45.0);  // beyond the crossing pedestrian
            lead.in_ego_path = true;
            VDT_TRY(add_agent(lead));
          }
          if (detail::coin(A, 0.5)) {
            const double side = detail::uniform(A, 2.0, 4.0);  // before the position: one draw order
            const double s_ped = exit_s + detail::uniform(A, 6.0, 16.0);
            VDT_TRY(crossing_pedestrian(A, exit_lane, s_ped, side, true));
          }
          // Traffic that does not conflict with the turn: on the lanes the turn crosses (left:
          // south- and westbound) already past the box and moving away; a right turn crosses
          // none, and oncoming westbound traffic drives through the box (northbound has left it).
          const std::size_t other = turn > 0 ? kLaneSouth : kLaneNorth;
          VDT_TRY(traffic(
              A, other, [&] { return exit_s + detail::uniform(A, 10.0, 30.0); }, 0, 2, 8.0, 12.0,
              AgentMotion::lane_idm));
          VDT_TRY(traffic(
              A, kLaneWest,
              [&] {
                return turn > 0 ? exit_s + detail::uniform(A, 10.0, 30.0)
                                : detail::uniform(A, 0.0, 60.0);
              },
              0, 2, 8.0, 12.0, AgentMotion::lane_idm));
        }
        VDT_TRY(sidewalk_pedestrians(A, kLaneEast, s_start, cx - half - 5.0, detail::uniform_int(A, 0, 2), true));
        break;
      }
      case Scenario::lane_change_left:
      case Scenario::lane_change_right: {
        const bool left = options_.scenario == Scenario::lane_change_left;
        p.v0 = detail::uniform(L, 11.0, 15.0);
        e.v = p.v0 * detail::uniform(L, 0.9, 1.0);
        VDT_TRY(straight_road(2, 1, w, s_start + needed_length(p.v0 + 1.0), road_));
        const std::size_t from = left ? 0 : 1, to = left ? 1 : 0;
        p.route = road_.paths[from];
        // After the warm-up's ~2 s of travel, so the episode starts in the original lane.
        p.lc_start = s_start + 2.0 * e.v + detail::uniform(L, 5.0, 20.0);
        p.lc_length = detail::uniform(L, 30.0, 40.0);
        p.lc_offset = left ? w : -w;
        // The slower car ahead in the ego's lane (the reason to change), traffic in the target
        // lane far enough ahead and faster, oncoming traffic.
        AgentState slow = vehicle(A, from, 0, p.v0 * detail::uniform(A, 0.45, 0.65), AgentMotion::lane_idm);
        slow.s = s_start + kEgoFront + detail::uniform(A, 50.0, 70.0) + 0.5 * slow.length;
        slow.in_ego_path = true;
        VDT_TRY(add_agent(slow));
        if (detail::coin(A, 0.7))
          VDT_TRY(traffic(
              A, to, [&] { return p.lc_start + p.lc_length + detail::uniform(A, 40.0, 70.0); }, 1,
              2, p.v0 * 1.05, p.v0 * 1.2, AgentMotion::lane_idm));
        VDT_TRY(traffic(
            A, 2, [&] { return detail::uniform(A, 0.0, 60.0); }, 1, 3, 9.0, 14.0,
            AgentMotion::lane_idm));
        break;
      }
    }
    return Status{};
  }

  WorldOptions options_{};
  Road road_{};
  EpisodeParams params_{};
  SimState state_{};
  std::array<Pose2, kPastSteps> history_{};  // world poses at the last kPastSteps keyframes
  double prev_speed_ = 0;
  std::int32_t keyframe_ = 0;
  Frame frame_{};
};

}  // namespace vdt::sim
