// Tests of the closed-loop runner (vdt/sim/closed_loop.hpp, docs/closed_loop.md): the controller
// against its limits and the geometry it follows, the scores against their definitions, the
// episode ends, determinism, bad input and no allocation. tools/check_closed_loop.py checks the
// program's episodes against a numpy transcription of the controller and scipy's Savitzky-Golay
// filter.
#include <array>
#include <cmath>
#include <cstring>
#include <string_view>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/sim/closed_loop.hpp"
#include "vdt/sim/world.hpp"

using namespace vdt::sim;
using vdt::Span;

namespace {

// About 180 kB each: static storage.
ClosedLoop g_loop_a, g_loop_b;
World g_world;

bool contains(const vdt::Status& s, std::string_view what) {
  return std::string_view(s.message(), s.message_size()).find(what) != std::string_view::npos;
}

using Plan = std::array<double, 2 * kFutureSteps>;

// Bit for bit, member by member (memcmp of the whole struct would compare its padding, which an
// assignment from a temporary leaves indeterminate: ASan's -O0 build fills it differently).
template <class T>
bool same_bits(const T& a, const T& b) {
  return std::memcmp(&a, &b, sizeof(T)) == 0;
}
bool same_score(const EpisodeScore& a, const EpisodeScore& b) {
  const ComfortMeasures &m = a.measures, &n = b.measures;
  return same_bits(a.nc, b.nc) && same_bits(a.dac, b.dac) && same_bits(a.ttc, b.ttc) && same_bits(a.ep, b.ep) &&
         same_bits(a.comfort, b.comfort) && same_bits(a.pdms, b.pdms) && a.end == b.end &&
         same_bits(a.end_time, b.end_time) && a.keyframes == b.keyframes && a.collided == b.collided &&
         a.at_fault == b.at_fault && a.collision_agent == b.collision_agent &&
         same_bits(a.collision_time, b.collision_time) && a.off_road == b.off_road &&
         a.ttc_violated == b.ttc_violated && same_bits(a.progress, b.progress) &&
         same_bits(a.expert_progress, b.expert_progress) && same_bits(m.max_abs_jerk, n.max_abs_jerk) &&
         same_bits(m.max_abs_lat_accel, n.max_abs_lat_accel) && same_bits(m.min_lon_accel, n.min_lon_accel) &&
         same_bits(m.max_lon_accel, n.max_lon_accel) && same_bits(m.max_abs_lon_jerk, n.max_abs_lon_jerk) &&
         same_bits(m.max_abs_yaw_accel, n.max_abs_yaw_accel) && same_bits(m.max_abs_yaw_rate, n.max_abs_yaw_rate);
}

Plan expert_plan(const Frame& f) {
  Plan p{};
  for (std::size_t t = 0; t < static_cast<std::size_t>(kFutureSteps); ++t) p[2 * t] = f.future[t].x, p[2 * t + 1] = f.future[t].y;
  return p;
}
Plan constant_velocity(const Frame& f) {
  Plan p{};
  for (std::size_t t = 0; t < static_cast<std::size_t>(kFutureSteps); ++t) p[2 * t] = f.speed * kKeyframeDt * static_cast<double>(t + 1);
  return p;
}

template <class PlanFn>
void drive(ClosedLoop& cl, PlanFn&& plan) {
  while (!cl.done()) {
    const Plan p = plan(cl.frame());
    REQUIRE(cl.step(Span<const double>(p.data(), p.size())));
  }
}

WorldOptions world(Scenario s, std::uint64_t seed) {
  WorldOptions o;
  o.scenario = s;
  o.seed = seed;
  return o;
}

}  // namespace

TEST_CASE("closed loop: following the expert's own plan drives the expert's episode, collision-free and on the road") {
  // The worst keyframe position error against the expert's drive of the same seed (World::step_expert),
  // measured over 8 seeds: cruise 0.06, curve 0.28, accelerate 0.41, lane changes 0.23, braking 1.6,
  // turns 1.7 m. junction_stop waits a different time at the line (the wait counts keyframes stopped,
  // and the tracked stop ends a few centimetres elsewhere), so only its outcome is checked.
  const double bound[kNumScenarios] = {0.5, 0.5, 0.6, 2.0, 1e9, 2.0, 2.0, 0.5, 0.5};
  for (std::size_t sc = 0; sc < kNumScenarios; ++sc) {
    for (std::uint64_t seed = 0; seed < 4; ++seed) {
      CAPTURE(sc);
      CAPTURE(seed);
      ClosedLoop& cl = g_loop_a;
      REQUIRE(ClosedLoop::create(world(static_cast<Scenario>(sc), seed), {}, cl));
      drive(cl, expert_plan);
      const EpisodeScore& s = cl.score();
      CHECK(s.end == EpisodeEnd::completed);
      CHECK(s.keyframes == 20);
      CHECK_FALSE(s.collided);
      CHECK(s.dac == 1.0);
      CHECK(s.nc == 1.0);
      CHECK(s.ep > 0.75);
      CHECK(cl.states().size() == 101);
      const auto st = cl.states();
      const auto ex = cl.expert_poses();
      double worst = 0;
      for (std::size_t k = 0; k < ex.size(); ++k) worst = std::fmax(worst, std::hypot(st[5 * k].x - ex[k].x, st[5 * k].y - ex[k].y));
      CHECK(worst < bound[sc]);
    }
  }
}

TEST_CASE("closed loop: the controller keeps its steering, steering-rate and acceleration limits") {
  const ControllerOptions o;
  const VehicleLimits& lim = o.vehicle;
  const Pose2 origin{10, -3, 0.4};
  auto run = [&](const Plan& p, EgoMotion e, int periods) {
    TrackedPlan tp;
    REQUIRE(make_tracked_plan(Span<const double>(p.data(), p.size()), {e.x, e.y, e.yaw}, tp));
    double max_steer = 0, max_rate = 0, min_a = 0, max_a = 0, min_v = 1e9;
    for (int i = 0; i < periods; ++i) {
      const EgoMotion before = e;
      control_step(o, tp, kSubstepDt * i, e);
      max_steer = std::fmax(max_steer, std::fabs(e.steer));
      max_rate = std::fmax(max_rate, std::fabs(e.steer - before.steer) / kSubstepDt);
      min_a = std::fmin(min_a, e.accel), max_a = std::fmax(max_a, e.accel);
      min_v = std::fmin(min_v, e.v);
      CHECK(e.t == doctest::Approx(before.t + kSubstepDt).epsilon(1e-12));
      CHECK(e.yaw_rate == doctest::Approx(e.v * std::tan(e.steer) / lim.wheelbase).epsilon(1e-12));
    }
    return std::array<double, 5>{max_steer, max_rate, min_a, max_a, min_v};
  };
  EgoMotion start;
  start.x = origin.x, start.y = origin.y, start.yaw = origin.yaw, start.v = 10;
  Plan far{}, left{}, stop{};
  for (std::size_t t = 0; t < 6; ++t) {
    far[2 * t] = 30.0 * static_cast<double>(t + 1);  // 60 m/s: full throttle
    left[2 * t + 1] = 8.0 * static_cast<double>(t + 1);  // square to the left: full lock
  }
  const auto a = run(far, start, 30);
  CHECK(a[3] <= lim.max_accel + 1e-12);
  CHECK(a[3] == doctest::Approx(lim.max_accel));  // it is saturated
  EgoMotion fast = start;  // full throttle near the top speed: held there
  fast.v = lim.max_speed - 1;
  const auto top = run(far, fast, 30);
  CHECK(top[3] <= lim.max_accel + 1e-12);
  TrackedPlan tp;
  REQUIRE(make_tracked_plan(Span<const double>(far.data(), far.size()), {fast.x, fast.y, fast.yaw}, tp));
  for (int i = 0; i < 30; ++i) control_step(o, tp, kSubstepDt * i, fast);
  CHECK(fast.v == lim.max_speed);
  EgoMotion slow = start;  // slow, so that it is still turning when the rate limit lets it reach full lock
  slow.v = 2;
  const auto b = run(left, slow, 30);
  CHECK(b[0] <= lim.max_steer + 1e-12);
  CHECK(b[0] == doctest::Approx(lim.max_steer));
  CHECK(b[1] <= lim.max_steer_rate + 1e-9);
  CHECK(b[1] == doctest::Approx(lim.max_steer_rate));
  const auto c = run(stop, start, 40);  // a stop where it stands: full braking, then still
  CHECK(c[2] >= -lim.max_decel - 1e-12);
  CHECK(c[2] == doctest::Approx(-lim.max_decel));
  CHECK(c[4] == 0.0);  // it stops and never reverses
}

TEST_CASE("closed loop: pure pursuit holds a circle the plan lies on") {
  // A plan along a circle of radius 40 m (10 m/s, turning left); the ego starts on it with the
  // circle's steering. Pure pursuit's curvature 2 y / d^2 is exactly the circle's for a look-ahead
  // point on it; the plan is its 5 m chords, whose sagitta 5^2 / (8 R) = 7.8 cm bounds the error
  // (5.1 cm measured).
  const double R = 40, v = 10;
  Plan p{};
  for (std::size_t t = 0; t < 6; ++t) {
    const double th = v * kKeyframeDt * static_cast<double>(t + 1) / R;
    p[2 * t] = R * std::sin(th), p[2 * t + 1] = R * (1 - std::cos(th));
  }
  const ControllerOptions o;
  EgoMotion e;
  e.v = v, e.steer = std::atan(o.vehicle.wheelbase / R);
  TrackedPlan tp;
  REQUIRE(make_tracked_plan(Span<const double>(p.data(), p.size()), {0, 0, 0}, tp));
  for (int i = 0; i < 20; ++i) {
    control_step(o, tp, kSubstepDt * i, e);
    CHECK(std::fabs(std::hypot(e.x, e.y - R) - R) < 25.0 / (8 * R));
  }
  CHECK(e.v == doctest::Approx(v).epsilon(0.01));
}

TEST_CASE("closed loop: driving into a stopped car is an at-fault collision that ends the episode") {
  // brake_for_obstacle puts a parked car or a crossing pedestrian in the ego lane; constant
  // velocity drives into it.
  int found = 0;
  for (std::uint64_t seed = 0; seed < 40 && found < 3; ++seed) {
    ClosedLoop& cl = g_loop_a;
    REQUIRE(ClosedLoop::create(world(Scenario::brake_for_obstacle, seed), {}, cl));
    bool parked = false;
    for (std::size_t j = 0; j < cl.world().state().n_agents; ++j) {
      const AgentState& a = cl.world().state().agents[j];
      parked = parked || (a.in_ego_path && a.motion == AgentMotion::parked);
    }
    if (!parked) continue;
    ++found;
    CAPTURE(seed);
    drive(cl, constant_velocity);
    const EpisodeScore& s = cl.score();
    CHECK(s.end == EpisodeEnd::collision);
    CHECK(s.collided);
    CHECK(s.at_fault);
    CHECK(s.nc == 0.0);
    CHECK(s.pdms == 0.0);
    CHECK(s.ttc == 0.0);  // it saw it coming within 1 s first
    CHECK(s.collision_agent >= 1);
    CHECK(s.collision_time > 0);
    CHECK(s.end_time == doctest::Approx(s.collision_time));
    CHECK(s.keyframes < 20);
    CHECK(cl.states().size() < 101);
    const Plan p = constant_velocity(cl.frame());
    const vdt::Status after = cl.step(Span<const double>(p.data(), p.size()));
    CHECK(after.code() == vdt::Errc::out_of_range);
    CHECK(contains(after, "the episode has ended (collision"));
  }
  CHECK(found == 3);
}

TEST_CASE("closed loop: the fault, NC and TTC rules on constructed states") {
  EgoMotion e;
  e.x = 0, e.y = 0, e.yaw = 0, e.v = 10;
  AgentState ahead;
  ahead.x = 12, ahead.length = 4.5, ahead.width = 1.9, ahead.cls = vdt::vlm::ObjectClass::car;
  AgentState behind = ahead;
  behind.x = -6;
  CHECK(ahead_of(e, ahead));
  CHECK_FALSE(ahead_of(e, behind));
  CHECK(at_fault(e, ahead, 0.05));
  CHECK_FALSE(at_fault(e, behind, 0.05));  // hit from behind
  EgoMotion stopped = e;
  stopped.v = 0;
  CHECK_FALSE(at_fault(stopped, ahead, 0.05));
  CHECK(at_fault_nc(vdt::vlm::ObjectClass::car) == 0.0);
  CHECK(at_fault_nc(vdt::vlm::ObjectClass::pedestrian) == 0.0);
  CHECK(at_fault_nc(vdt::vlm::ObjectClass::barrier) == 0.5);
  CHECK(at_fault_nc(vdt::vlm::ObjectClass::traffic_cone) == 0.5);
  // The ego's front is 3.53 m ahead of its axle and the car's rear 9.75 m: 6.2 m closed at 10 m/s
  // in 0.62 s (within 1 s), not at all when the car drives off at 10 m/s, and not against one
  // 30 m ahead, nor behind, nor for a stopped ego.
  CHECK(ttc_within(e, ahead, 1.0, 0.05));
  CHECK_FALSE(ttc_within(e, ahead, 0.5, 0.05));
  AgentState leaving = ahead;
  leaving.vx = 10;
  CHECK_FALSE(ttc_within(e, leaving, 1.0, 0.05));
  AgentState far = ahead;
  far.x = 30;
  CHECK_FALSE(ttc_within(e, far, 1.0, 0.05));
  CHECK_FALSE(ttc_within(e, behind, 1.0, 0.05));
  CHECK_FALSE(ttc_within(stopped, ahead, 1.0, 0.05));
}

TEST_CASE("closed loop: leaving the road ends the episode with DAC 0; stopping keeps DAC but loses progress") {
  ClosedLoop& cl = g_loop_a;
  REQUIRE(ClosedLoop::create(world(Scenario::cruise, 3), {}, cl));
  drive(cl, [](const Frame& f) {
    Plan p = constant_velocity(f);
    for (std::size_t t = 0; t < 6; ++t) p[2 * t + 1] = -2.0 * static_cast<double>(t + 1);  // to the right, off lane 0
    return p;
  });
  CHECK(cl.score().end == EpisodeEnd::off_road);
  CHECK(cl.score().off_road);
  CHECK(cl.score().dac == 0.0);
  CHECK(cl.score().pdms == 0.0);

  REQUIRE(ClosedLoop::create(world(Scenario::cruise, 3), {}, cl));
  drive(cl, [](const Frame&) { return Plan{}; });  // stay where you are
  const EpisodeScore& s = cl.score();
  CHECK(s.end == EpisodeEnd::completed);
  CHECK(s.dac == 1.0);
  CHECK(s.progress > 0);
  CHECK(s.progress < 20);  // braking from ~12 m/s at 6 m/s^2 takes 12 m
  CHECK(s.expert_progress > 80);
  CHECK(s.ep == doctest::Approx(s.progress / s.expert_progress).epsilon(1e-12));
  CHECK(s.comfort == 0.0);  // -6 m/s^2 is below the -4.05 bound
  CHECK(s.measures.min_lon_accel == doctest::Approx(-6.0));
  CHECK(s.pdms == doctest::Approx(s.nc * s.dac * (5 * s.ttc + 5 * s.ep + 2 * s.comfort) / 12).epsilon(1e-15));
}

TEST_CASE("closed loop: the comfort measures are the Savitzky-Golay derivatives of the driven states") {
  std::array<EgoMotion, 12> st{};
  // A linear acceleration ramp (0.1 m/s^2 per 0.1 s: 1 m/s^3) and a quadratic yaw rate: the
  // quadratic fit is exact for both, at the ends too.
  for (std::size_t i = 0; i < st.size(); ++i) {
    const double k = static_cast<double>(i);
    st[i].t = 0.1 * k;
    st[i].v = 5;
    st[i].accel = i == 0 ? 99.0 : 0.1 * k;  // the start's acceleration is the warm-up's: left out
    st[i].yaw_rate = 0.01 * k * k;          // yaw acceleration 0.02 k / 0.1 = 0.2 k rad/s^2
  }
  const ComfortMeasures m = comfort_measures(Span<const EgoMotion>(st.data(), st.size()));
  CHECK(m.max_lon_accel == doctest::Approx(1.1));
  CHECK(m.min_lon_accel == doctest::Approx(0.1));
  CHECK(m.max_abs_lon_jerk == doctest::Approx(1.0).epsilon(1e-12));
  CHECK(m.max_abs_yaw_accel == doctest::Approx(0.2 * 11).epsilon(1e-12));
  CHECK(m.max_abs_yaw_rate == doctest::Approx(1.21));
  CHECK(m.max_abs_lat_accel == doctest::Approx(5 * 1.21));
  ComfortBounds b;
  CHECK_FALSE(comfortable(m, b));  // yaw rate 1.21 > 0.95 and more
  b.max_abs_yaw_rate = 1.3, b.max_abs_lat_accel = 7, b.max_abs_yaw_accel = 2.3, b.max_abs_jerk = 100;
  CHECK(comfortable(m, b));
  b.max_abs_lon_jerk = 0.99;
  CHECK_FALSE(comfortable(m, b));
}

TEST_CASE("closed loop: the same seed and plans give the same episode, bytes and all") {
  for (const Scenario sc : {Scenario::turn_left, Scenario::brake_for_obstacle}) {
    REQUIRE(ClosedLoop::create(world(sc, 11), {}, g_loop_a));
    REQUIRE(ClosedLoop::create(world(sc, 11), {}, g_loop_b));
    drive(g_loop_a, constant_velocity);
    drive(g_loop_b, constant_velocity);
    REQUIRE(g_loop_a.states().size() == g_loop_b.states().size());
    CHECK(std::memcmp(g_loop_a.states().data(), g_loop_b.states().data(), g_loop_a.states().size() * sizeof(EgoMotion)) == 0);
    CHECK(same_score(g_loop_a.score(), g_loop_b.score()));
    CHECK(std::memcmp(&g_loop_a.frame(), &g_loop_b.frame(), sizeof(Frame)) == 0);
  }
  // The per-keyframe seeds differ between keyframes and episodes.
  for (std::int32_t k = 0; k < kMaxClosedLoopKeyframes; ++k) {
    CHECK(keyframe_seed(5, k) != keyframe_seed(5, k + 1));
    CHECK(keyframe_seed(5, k) != keyframe_seed(6, k));
  }
}

TEST_CASE("closed loop: World::step hands out the agents of every sub-step") {
  REQUIRE(World::create(world(Scenario::cruise, 2), g_world));
  SubstepAgents sub;
  const Frame& f = g_world.frame();
  REQUIRE(g_world.step({f.future[0].x, f.future[0].y, f.future[0].yaw}, f.future_speed[0], &sub));
  REQUIRE(sub.n_agents == g_world.state().n_agents);
  CHECK(std::memcmp(sub.at[kSubsteps - 1].data(), g_world.state().agents.data(), sub.n_agents * sizeof(AgentState)) == 0);
  bool moved = false;  // lane traffic advances between sub-steps
  for (std::size_t j = 0; j < sub.n_agents; ++j) moved = moved || sub.at[0][j].s != sub.at[1][j].s;
  CHECK(moved);
}

TEST_CASE("closed loop: bad plans and options are a Status naming them, and change nothing") {
  ClosedLoop& cl = g_loop_a;
  REQUIRE(ClosedLoop::create(world(Scenario::curve, 1), {}, cl));
  Plan p = constant_velocity(cl.frame());
  p[7] = std::nan("");
  vdt::Status s = cl.step(Span<const double>(p.data(), p.size()));
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(contains(s, "waypoint 3 y"));
  p[7] = 500;
  s = cl.step(Span<const double>(p.data(), p.size()));
  CHECK(s.code() == vdt::Errc::out_of_range);
  CHECK(contains(s, "more than 200 m"));
  s = cl.step(Span<const double>(p.data(), 10));
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(contains(s, "holds 10 values"));
  CHECK(cl.states().size() == 1);
  CHECK(cl.keyframe() == 0);

  ClosedLoopOptions o;
  o.keyframes = 0;
  CHECK(ClosedLoop::create(world(Scenario::curve, 1), o, cl).code() == vdt::Errc::out_of_range);
  o.keyframes = kMaxClosedLoopKeyframes + 1;
  CHECK(ClosedLoop::create(world(Scenario::curve, 1), o, cl).code() == vdt::Errc::out_of_range);
  o = {};
  o.controller.k_speed = -1;
  s = ClosedLoop::create(world(Scenario::curve, 1), o, cl);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(contains(s, "controller.k_speed"));
  o = {};
  o.controller.vehicle.wheelbase = std::nan("");
  CHECK(contains(ClosedLoop::create(world(Scenario::curve, 1), o, cl), "controller.vehicle.wheelbase"));
  o = {};
  o.controller.lookahead_max = 1;
  CHECK(contains(ClosedLoop::create(world(Scenario::curve, 1), o, cl), "lookahead_max"));
  o = {};
  o.controller.vehicle.max_speed = 61;
  CHECK(contains(ClosedLoop::create(world(Scenario::curve, 1), o, cl), "max_speed"));
  o = {};
  o.controller.integration_steps = 0;
  CHECK(ClosedLoop::create(world(Scenario::curve, 1), o, cl).code() == vdt::Errc::out_of_range);
}

TEST_CASE("closed loop: creating and driving an episode never allocates") {
  const auto counts = vdt::testing::count_allocations([] {
    (void)ClosedLoop::create(world(Scenario::turn_right, 4), {}, g_loop_a);
    while (!g_loop_a.done()) {
      const Plan p = expert_plan(g_loop_a.frame());
      (void)g_loop_a.step(Span<const double>(p.data(), p.size()));
    }
  });
  CHECK(counts.total() == 0);
  CHECK(g_loop_a.score().end == EpisodeEnd::completed);
}
