// Tests of the synthetic world (vdt/sim/road.hpp, world.hpp, mix.hpp): docs/sim_world.md.
#include <array>
#include <cmath>
#include <cstring>
#include <string_view>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/sim/mix.hpp"
#include "vdt/sim/road.hpp"
#include "vdt/sim/world.hpp"

using namespace vdt::sim;

namespace {

// The worlds live in static storage (about 70 kB each).
World g_world_a, g_world_b;

constexpr std::size_t kAllScenarios = kNumScenarios;
Scenario scenario_at(std::size_t i) { return static_cast<Scenario>(i); }

bool contains(const vdt::Status& s, std::string_view what) {
  return std::string_view(s.message(), s.message_size()).find(what) != std::string_view::npos;
}

// Separating-axis overlap of two oriented boxes (centre, yaw, length, width).
struct Box {
  double x, y, yaw, length, width;
};
bool overlap(const Box& a, const Box& b) {
  const double axes[4][2] = {{std::cos(a.yaw), std::sin(a.yaw)},
                             {-std::sin(a.yaw), std::cos(a.yaw)},
                             {std::cos(b.yaw), std::sin(b.yaw)},
                             {-std::sin(b.yaw), std::cos(b.yaw)}};
  for (const auto& ax : axes) {
    const auto radius = [&ax](const Box& q) {
      return 0.5 * q.length * std::fabs(std::cos(q.yaw) * ax[0] + std::sin(q.yaw) * ax[1]) +
             0.5 * q.width * std::fabs(-std::sin(q.yaw) * ax[0] + std::cos(q.yaw) * ax[1]);
    };
    const double d = std::fabs((b.x - a.x) * ax[0] + (b.y - a.y) * ax[1]);
    if (d > radius(a) + radius(b)) return false;
  }
  return true;
}
// The ego's box in its own frame (rear axle at the origin, centre kEgoCenterX ahead).
constexpr Box kEgoBox{kEgoCenterX, 0, 0, kEgoLength, kEgoWidth};

double pose_error(const Pose2& a, const Pose2& b) {
  return std::fabs(a.x - b.x) + std::fabs(a.y - b.y) + std::fabs(wrap_angle(a.yaw - b.yaw));
}

WorldOptions options(Scenario s, std::uint64_t seed, std::int32_t keyframes = 20) {
  WorldOptions o;
  o.scenario = s;
  o.seed = seed;
  o.episode_keyframes = keyframes;
  return o;
}

}  // namespace

TEST_CASE("sim road: frame transforms invert each other and follow the ego frame convention") {
  const Pose2 ego{10.0, -4.0, 0.5 * kPi};  // heading north
  const Pose2 ahead = to_ego({10.0, 1.0, 0.5 * kPi}, ego);
  // 5 m north of an ego heading north is 5 m forward (x), no lateral offset; 1e-12: cos/sin of pi/2.
  CHECK(ahead.x == doctest::Approx(5.0).epsilon(1e-12));
  CHECK(std::fabs(ahead.y) < 1e-12);
  const Pose2 left = to_ego({7.0, -4.0, 0.0}, ego);  // 3 m west = 3 m to the left
  CHECK(left.y == doctest::Approx(3.0).epsilon(1e-12));
  CHECK(left.yaw == doctest::Approx(-0.5 * kPi).epsilon(1e-12));
  const Pose2 p{3.25, -7.5, 2.9};
  // Round trip: a few roundings of doubles of size 10, so 1e-12.
  CHECK(pose_error(to_world(to_ego(p, ego), ego), p) < 1e-12);
}

TEST_CASE("sim road: arcs, projection and offsets agree with the circle they describe") {
  Path path;
  REQUIRE(add_piece(path, 20.0, 0.0));
  REQUIRE(add_piece(path, 0.5 * kPi * 40.0, 1.0 / 40.0));  // a quarter circle to the left, R 40
  REQUIRE(add_piece(path, 30.0, 0.0));
  // The circle's centre is (20, 40): the end of the arc is (60, 40) heading north.
  const Pose2 end_arc = path_pose(path, 20.0 + 0.5 * kPi * 40.0);
  CHECK(end_arc.x == doctest::Approx(60.0).epsilon(1e-12));
  CHECK(end_arc.y == doctest::Approx(40.0).epsilon(1e-12));
  CHECK(end_arc.yaw == doctest::Approx(0.5 * kPi).epsilon(1e-12));
  const Pose2 mid = path_pose(path, 20.0 + 0.25 * kPi * 40.0);
  CHECK(std::hypot(mid.x - 20.0, mid.y - 40.0) == doctest::Approx(40.0).epsilon(1e-12));
  // A point 2 m outside the arc's middle projects back to it, lateral -2 (right of a left turn).
  const Projection pr = project(path, mid.x + 2.0 * std::sin(mid.yaw), mid.y - 2.0 * std::cos(mid.yaw));
  CHECK(pr.s == doctest::Approx(20.0 + 0.25 * kPi * 40.0).epsilon(1e-12));
  CHECK(pr.lateral == doctest::Approx(-2.0).epsilon(1e-9));
  // Past the end: the straight extension, s beyond the length.
  const Projection far = project(path, 60.0 + 1.0, 40.0 + 30.0 + 10.0);
  CHECK(far.s == doctest::Approx(path.length + 10.0).epsilon(1e-12));
  CHECK(far.lateral == doctest::Approx(-1.0).epsilon(1e-9));
  // The lane 3 m to the left runs on radius 37.
  Path inner;
  REQUIRE(offset_path(path, 3.0, inner));
  const Pose2 q = path_pose(inner, 20.0 + 0.25 * kPi * 37.0);
  CHECK(std::hypot(q.x - 20.0, q.y - 40.0) == doctest::Approx(37.0).epsilon(1e-12));
  // An offset through the centre is refused.
  Path bad;
  CHECK(offset_path(path, 45.0, bad).code() == vdt::Errc::invalid_argument);
}

TEST_CASE("sim road: lanes, drivable area and the intersection's connectors") {
  Road road;
  REQUIRE(straight_road(2, 1, 3.5, 200.0, road));
  CHECK(road.map.n_lanes == 3);
  CHECK(road.map.lanes[0].n <= kMaxLanePoints);
  CHECK(distance_to_lane(road.map.lanes[0], 50.0, 1.0) == doctest::Approx(1.0).epsilon(1e-12));
  CHECK(on_drivable(road.map, 50.0, 3.5 * 2 + 1.7));    // inside the oncoming lane (y 7 +- 1.75)
  CHECK(!on_drivable(road.map, 50.0, 3.5 * 2 + 1.8));   // just beyond it
  CHECK(!on_drivable(road.map, 50.0, -1.8));             // right of lane 0
  // The oncoming lane is driven the other way.
  const Pose2 onc = lane_pose(road.map.lanes[2], 10.0);
  CHECK(std::fabs(wrap_angle(onc.yaw - kPi)) < 1e-12);
  CHECK(lane_pose(road.map.lanes[0], 10.0).x == doctest::Approx(10.0).epsilon(1e-12));

  REQUIRE(intersection_road(3.5, 100.0, 12.0, 60.0, road));
  const Lane& left = road.map.lanes[kLaneLeftTurn];
  const Lane& right = road.map.lanes[kLaneRightTurn];
  // The connectors start on the approach lane at the box and end on the exit lanes.
  CHECK(distance_to_lane(road.map.lanes[kLaneEast], left.x[0], left.y[0]) < 1e-9);
  CHECK(distance_to_lane(road.map.lanes[kLaneNorth], left.x[left.n - 1], left.y[left.n - 1]) < 1e-9);
  CHECK(distance_to_lane(road.map.lanes[kLaneSouth], right.x[right.n - 1], right.y[right.n - 1]) < 1e-9);
  CHECK(road.map.has_stop_line);
  CHECK(road.map.stop_x0 == doctest::Approx(88.0));
  // to_frame puts the map in the ego frame: the stop line 20 m ahead of an ego at x = 68.
  const RoadMap f = to_frame(road.map, {68.0, -1.75, 0.0});
  CHECK(f.stop_x0 == doctest::Approx(20.0).epsilon(1e-12));
  CHECK(f.lanes[0].y[3] == doctest::Approx(0.0).epsilon(1e-12));
  CHECK(intersection_road(3.5, 100.0, 4.0, 60.0, road).code() == vdt::Errc::invalid_argument);
}

TEST_CASE("sim world: the same seed gives the same bytes, another seed other bytes") {
  for (std::size_t i = 0; i < kAllScenarios; ++i) {
    CAPTURE(i);
    REQUIRE(World::create(options(scenario_at(i), 1234), g_world_a));
    // Whatever the storage held before (padding included), the same options give the same bytes.
    std::memset(static_cast<void*>(&g_world_b), 0xAB, sizeof(World));
    REQUIRE(World::create(options(scenario_at(i), 1234), g_world_b));
    while (!g_world_a.done()) {
      CHECK(std::memcmp(&g_world_a.frame(), &g_world_b.frame(), sizeof(Frame)) == 0);
      REQUIRE(g_world_a.step_expert());
      REQUIRE(g_world_b.step_expert());
    }
    CHECK(std::memcmp(&g_world_a.frame(), &g_world_b.frame(), sizeof(Frame)) == 0);
    REQUIRE(World::create(options(scenario_at(i), 1235), g_world_b));
    REQUIRE(World::create(options(scenario_at(i), 1234), g_world_a));
    CHECK(std::memcmp(&g_world_a.frame(), &g_world_b.frame(), sizeof(Frame)) != 0);
  }
  // Creating and stepping never allocates.
  const auto counts = vdt::testing::count_allocations([] {
    (void)World::create(options(Scenario::turn_left, 7), g_world_a);
    (void)g_world_a.step_expert();
    (void)g_world_a.step({5.0, 0.1, 0.0}, 10.0);
  });
  CHECK(counts.total() == 0);
}

TEST_CASE("sim world: every scenario runs to done with consistent, plausible, collision-free frames") {
  constexpr std::uint64_t kSeeds = 16;
  for (std::size_t i = 0; i < kAllScenarios; ++i) {
    for (std::uint64_t seed = 0; seed < kSeeds; ++seed) {
      CAPTURE(i);
      CAPTURE(seed);
      World& w = g_world_a;
      REQUIRE(World::create(options(scenario_at(i), seed), w));
      CHECK(w.frame().keyframe == 0);
      CHECK(w.frame().n_agents >= 1);
      // The worst value of each property over the episode, checked once at its end.
      double min_speed = 1e9, max_accel = 0, max_yaw_rate = 0, max_chord_excess = -1e9;
      double step_error = 0, past_error = 0, agent_error = 0, speed_error = 0;
      int bad_valid = 0, off_road = 0, collisions = 0, bad_ids = 0, bad_z = 0, bad_time = 0, bad_scenario = 0;
      int agent_overlaps = 0;
      double agent_chord_excess = -1e9;
      Frame prev;  // copied by memcpy below
      int steps = 0;
      while (true) {
        const Frame& f = w.frame();
        bad_scenario += f.scenario != scenario_at(i);
        bad_time += f.t != 0.5 * f.keyframe;
        min_speed = std::fmin(min_speed, f.speed);
        max_accel = std::fmax(max_accel, std::fabs(f.accel));
        max_yaw_rate = std::fmax(max_yaw_rate, std::fabs(f.yaw_rate));
        Pose2 last{};
        double last_v = f.speed;
        for (std::size_t k = 0; k < kFutureSteps; ++k) {
          min_speed = std::fmin(min_speed, f.future_speed[k]);
          bad_valid += f.future_valid[k] != (f.keyframe + static_cast<int>(k) + 1 <= 20 ? 1 : 0);
          const double chord = std::hypot(f.future[k].x - last.x, f.future[k].y - last.y);
          max_chord_excess = std::fmax(max_chord_excess, chord - 0.5 * std::fmax(last_v, f.future_speed[k]));
          last = f.future[k];
          last_v = f.future_speed[k];
        }
        off_road += !on_drivable(f.road, kEgoCenterX, 0.0);
        for (std::size_t k = 0; k < kFutureSteps; ++k)
          off_road += !on_drivable(f.road, f.future[k].x + kEgoCenterX * std::cos(f.future[k].yaw),
                                   f.future[k].y + kEgoCenterX * std::sin(f.future[k].yaw));
        for (std::size_t j = 0; j < f.n_agents; ++j) {
          const Agent& a = f.agents[j];
          bad_ids += a.id != static_cast<std::int32_t>(j) + 1;
          bad_z += a.z != 0.5 * a.height;
          collisions += overlap(kEgoBox, {a.x, a.y, a.yaw, a.length, a.width});
          for (std::size_t m = j + 1; m < f.n_agents; ++m) {
            const Agent& o = f.agents[m];
            agent_overlaps += overlap({a.x, a.y, a.yaw, a.length, a.width}, {o.x, o.y, o.yaw, o.length, o.width});
          }
          // Each agent moves as fast as its velocity says (as the ego's future above).
          const Agent& a1 = f.agents_future[0][j];
          agent_chord_excess = std::fmax(agent_chord_excess, std::hypot(a1.x - a.x, a1.y - a.y) -
                                                                 0.5 * std::fmax(std::hypot(a.vx, a.vy), std::hypot(a1.vx, a1.vy)));
          for (std::size_t k = 0; k < kFutureSteps; ++k) {
            const Agent& b = f.agents_future[k][j];
            bad_ids += b.id != a.id;
            const double c = std::cos(f.future[k].yaw), sn = std::sin(f.future[k].yaw);
            const Box ego_k{f.future[k].x + c * kEgoCenterX, f.future[k].y + sn * kEgoCenterX, f.future[k].yaw,
                            kEgoLength, kEgoWidth};
            collisions += overlap(ego_k, {b.x, b.y, b.yaw, b.length, b.width});
          }
        }
        if (steps > 0) {
          step_error = std::fmax(step_error, pose_error(to_ego(f.ego_world, prev.ego_world), prev.future[0]));
          speed_error = std::fmax(speed_error, std::fabs(f.speed - prev.future_speed[0]));
          past_error = std::fmax(past_error, pose_error(f.past[kPastSteps - 1], to_ego(prev.ego_world, f.ego_world)));
          for (std::size_t k = 0; k + 1 < kPastSteps; ++k)
            past_error = std::fmax(
                past_error, pose_error(f.past[k], to_ego(to_world(prev.past[k + 1], prev.ego_world), f.ego_world)));
          for (std::size_t j = 0; j < f.n_agents; ++j) {
            const Agent& a = prev.agents_future[0][j];
            const Pose2 now = to_ego(to_world({a.x, a.y, a.yaw}, prev.ego_world), f.ego_world);
            agent_error = std::fmax(agent_error, pose_error(now, {f.agents[j].x, f.agents[j].y, f.agents[j].yaw}));
          }
        }
        std::memcpy(static_cast<void*>(&prev), &f, sizeof(Frame));
        if (w.done()) break;
        REQUIRE(w.step_expert());
        ++steps;
      }
      CHECK(steps == 20 - kFutureSteps + 1);  // keyframes 0..15: done() once 15 + 6 > 20
      CHECK(bad_scenario == 0);
      CHECK(bad_time == 0);  // t = 0.5 * keyframe exactly
      // Kinematics: speed >= 0, |accel| within the model's clamp (6 m/s^2, the braking limit; the
      // expert stays far below it), yaw rate within 0.8 rad/s (the tightest turn, radius ~9 m at
      // ~4.5 m/s, is 0.55).
      CHECK(min_speed >= 0);
      CHECK(max_accel <= 6.0);
      CHECK(max_yaw_rate <= 0.8);
      CHECK(bad_valid == 0);
      // The future moves as fast as it says: a chord between consecutive waypoints is at most the
      // distance at the larger of the two speeds over 0.5 s (speed is monotonic within a keyframe
      // up to the IDM's smooth changes: 0.05 m slack).
      CHECK(max_chord_excess <= 0.05);
      CHECK(off_road == 0);     // the ego's box centre, now and in the future, is on the frame's drivable area
      CHECK(collisions == 0);   // the expert never touches an agent, now or in its future
      CHECK(bad_ids == 0);      // ids 1..n in order, the same at every future step
      CHECK(agent_overlaps == 0);  // agents keep apart (IDM on lanes, yielding to pedestrians)
      CHECK(agent_chord_excess <= 0.05);
      CHECK(bad_z == 0);
      // Each step landed where the previous frame's future said and the history shifted by one
      // keyframe (1e-9: a few roundings of coordinates of a few hundred metres); the agents' "now"
      // is the previous frame's first future step; the speed is the future speed exactly.
      CHECK(step_error < 1e-9);
      CHECK(speed_error == 0.0);
      CHECK(past_error < 1e-9);
      CHECK(agent_error < 1e-9);
      // Past the end, stepping is refused.
      const vdt::Status s = w.step_expert();
      CHECK(s.code() == vdt::Errc::out_of_range);
      CHECK(contains(s, "done"));
    }
  }
}

TEST_CASE("sim world: brake_for_obstacle stops before a stopped car, yields to a pedestrian") {
  int cars = 0, pedestrians = 0;
  for (std::uint64_t seed = 0; seed < 16; ++seed) {
    CAPTURE(seed);
    World& w = g_world_a;
    REQUIRE(World::create(options(Scenario::brake_for_obstacle, seed, 40), w));
    const Agent* obstacle = nullptr;
    for (std::size_t j = 0; j < w.frame().n_agents; ++j)
      if (w.frame().agents[j].in_ego_path) obstacle = &w.frame().agents[j];
    REQUIRE(obstacle != nullptr);
    const bool pedestrian = obstacle->cls == vdt::vlm::ObjectClass::pedestrian;
    const std::int32_t id = obstacle->id;
    const double v_start = w.frame().speed;
    double min_speed = v_start, min_gap = 1e9;
    while (!w.done()) {
      const Frame& f = w.frame();
      min_speed = std::fmin(min_speed, f.speed);
      for (std::size_t j = 0; j < f.n_agents; ++j) {
        const Agent& a = f.agents[j];
        if (a.id != id) continue;
        // Gap from the ego's front bumper to the obstacle's rear, while it is in the ego lane.
        if (std::fabs(a.y) < 0.5 * (a.width + kEgoWidth)) min_gap = std::fmin(min_gap, a.x - 0.5 * a.length - kEgoFront);
      }
      REQUIRE(w.step_expert());
    }
    if (pedestrian) {
      ++pedestrians;
      // Yielding: slower than it came (by 1 m/s at least; less when the pedestrian clears the
      // lane early), and never closer than 0.5 m while the pedestrian is in the ego lane.
      CHECK(min_speed < v_start - 1.0);
      CHECK(min_gap > 0.5);
    } else {
      ++cars;
      // A full stop (the kinematic stopping law ends at 0 exactly) behind the car, short of the
      // IDM's 2 m jam distance by at most the 0.1 s integration step's overshoot.
      CHECK(min_speed == 0.0);
      CHECK(min_gap > 1.5);
      CHECK(min_gap < 2.5);
    }
  }
  CHECK(cars > 3);
  CHECK(pedestrians > 3);
}

TEST_CASE("sim world: junction_stop stops at the line, never crossing it first, waits, then goes") {
  for (std::uint64_t seed = 0; seed < 16; ++seed) {
    CAPTURE(seed);
    World& w = g_world_a;
    REQUIRE(World::create(options(Scenario::junction_stop, seed, 40), w));
    REQUIRE(w.frame().road.has_stop_line);
    int stop_keyframe = -1, stationary = 0, crossed_early = 0, collisions = 0;
    double gap_at_stop = -1;
    while (!w.done()) {
      const Frame& f = w.frame();
      const double gap = f.road.stop_x0 - kEgoFront;  // stop line ahead of the front bumper
      if (stop_keyframe < 0) {
        crossed_early += gap < 0;
        if (f.speed == 0.0) stop_keyframe = f.keyframe, gap_at_stop = gap;
      }
      stationary += f.speed == 0.0;
      for (std::size_t j = 0; j < f.n_agents; ++j)
        collisions += overlap(kEgoBox, {f.agents[j].x, f.agents[j].y, f.agents[j].yaw, f.agents[j].length,
                                        f.agents[j].width});
      REQUIRE(w.step_expert());
    }
    CHECK(crossed_early == 0);
    // Stopped within the default 20-keyframe episode (keyframes 0..15), at the line's jam
    // distance (0.5 m) within the integration step.
    CHECK(stop_keyframe >= 0);
    CHECK(stop_keyframe <= 15);
    CHECK(gap_at_stop >= 0.2);
    CHECK(gap_at_stop <= 1.0);
    // It waited (1.5 s at least: 3 keyframes stopped), then went through the junction without
    // touching the cross traffic.
    CHECK(stationary >= 3);
    CHECK(w.frame().road.stop_x0 < kEgoFront - 10.0);
    CHECK(collisions == 0);
  }
}

TEST_CASE("sim world: turns end on the exit lane at +-90 degrees, lane changes in the other lane") {
  for (std::uint64_t seed = 0; seed < 12; ++seed) {
    CAPTURE(seed);
    World& w = g_world_a;
    for (const Scenario s : {Scenario::turn_left, Scenario::turn_right}) {
      REQUIRE(World::create(options(s, seed, 40), w));
      while (!w.done()) REQUIRE(w.step_expert());
      const Pose2 e = w.frame().ego_world;
      const double want = s == Scenario::turn_left ? 0.5 * kPi : -0.5 * kPi;
      // On the exit lane's centreline (0.05 m: the polyline's chord of a straight is exact; the
      // expert follows the analytic path) heading north or south (1e-9 rad: a straight exit).
      const Lane& exit = w.road_world().lanes[s == Scenario::turn_left ? kLaneNorth : kLaneSouth];
      CHECK(distance_to_lane(exit, e.x, e.y) < 0.05);
      CHECK(std::fabs(wrap_angle(e.yaw - want)) < 1e-9);
    }
    for (const Scenario s : {Scenario::lane_change_left, Scenario::lane_change_right}) {
      REQUIRE(World::create(options(s, seed, 40), w));
      const std::size_t from = s == Scenario::lane_change_left ? 0 : 1, to = 1 - from;
      const Pose2 start = w.frame().ego_world;
      CHECK(distance_to_lane(w.road_world().lanes[from], start.x, start.y) < 1e-9);
      double max_lat_speed = 0;  // world y: across the (straight, +x) road
      while (!w.done()) {
        const double y0 = w.frame().ego_world.y;
        REQUIRE(w.step_expert());
        max_lat_speed = std::fmax(max_lat_speed, std::fabs(w.frame().ego_world.y - y0) / 0.5);
      }
      const Pose2 e = w.frame().ego_world;
      CHECK(distance_to_lane(w.road_world().lanes[to], e.x, e.y) < 1e-9);
      CHECK(std::fabs(e.yaw) < 1e-9);
      // It moved sideways at some point (a 3.2-3.8 m blend over 30-40 m at >= 10 m/s peaks at
      // about 1.5-2 m/s; the average over a keyframe is above 0.5).
      CHECK(max_lat_speed > 0.5);
    }
  }
}

TEST_CASE("sim world: the constant-velocity planner is clearly worse than the ground truth off straight cruising") {
  // The L2 at 3 s of "keep speed and heading" against the expert, averaged over frames with a
  // valid 3 s future: near 0 for cruise (it is nearly constant velocity), metres for the others.
  std::array<double, kNumScenarios> l2{};
  for (std::size_t i = 0; i < kAllScenarios; ++i) {
    int n = 0;
    for (std::uint64_t seed = 0; seed < 8; ++seed) {
      World& w = g_world_a;
      REQUIRE(World::create(options(scenario_at(i), seed), w));
      while (true) {
        const Frame& f = w.frame();
        l2[i] += std::hypot(f.speed * 3.0 - f.future[5].x, f.future[5].y);
        ++n;
        if (w.done()) break;
        REQUIRE(w.step_expert());
      }
    }
    l2[i] /= n;
  }
  CAPTURE(l2[0]);
  CHECK(l2[static_cast<std::size_t>(Scenario::cruise)] < 0.5);
  for (const Scenario s : {Scenario::curve, Scenario::brake_for_obstacle, Scenario::junction_stop,
                           Scenario::turn_left, Scenario::turn_right, Scenario::accelerate}) {
    CAPTURE(scenario_name(s));
    CHECK(l2[static_cast<std::size_t>(s)] > 2.0);
  }
  CHECK(l2[static_cast<std::size_t>(Scenario::lane_change_left)] > 0.5);
  CHECK(l2[static_cast<std::size_t>(Scenario::lane_change_right)] > 0.5);
}

TEST_CASE("sim world: closed-loop step() follows the planner and the expert recovers") {
  World& a = g_world_a;
  World& b = g_world_b;
  // Stepping with the expert's own next pose equals step_expert (to the projection's rounding).
  REQUIRE(World::create(options(Scenario::turn_left, 3), a));
  REQUIRE(World::create(options(Scenario::turn_left, 3), b));
  for (int k = 0; k < 8; ++k) {
    REQUIRE(a.step_expert());
    REQUIRE(b.step(b.frame().future[0], b.frame().future_speed[0]));
    // 1e-6 m: the projection onto the arc and the re-started recovery blend of a ~1e-12 m offset.
    CHECK(pose_error(a.frame().ego_world, b.frame().ego_world) < 1e-9);
    CHECK(pose_error(a.frame().future[5], b.frame().future[5]) < 1e-6);
  }

  // A planner 1.5 m left of the route: the ego is where it was put, the expert's future heads
  // back to the route, and after 5 s of expert driving the ego is back on its lane.
  REQUIRE(World::create(options(Scenario::cruise, 5, 30), a));
  const Pose2 target{0.5 * a.frame().speed, 1.5, 0.0};
  const Pose2 want_world = to_world(target, a.frame().ego_world);
  REQUIRE(a.step(target, a.frame().speed));
  CHECK(pose_error(a.frame().ego_world, want_world) < 1e-9);
  CHECK(a.frame().keyframe == 1);
  CHECK(a.frame().future[5].y < -0.5);   // 3 s later the expert is at least 0.5 m back right
  CHECK(a.frame().future[5].y > -1.5 - 1e-9);  // and does not overshoot the route
  for (int k = 0; k < 10; ++k) REQUIRE(a.step_expert());
  CHECK(distance_to_lane(a.road_world().lanes[0], a.frame().ego_world.x, a.frame().ego_world.y) < 1e-6);

  // Bad input: named, and the world is unchanged.
  REQUIRE(World::create(options(Scenario::curve, 9), a));
  REQUIRE(World::create(options(Scenario::curve, 9), b));
  vdt::Status s = a.step({std::nan(""), 0.0, 0.0}, 5.0);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(contains(s, "next_in_ego"));
  s = a.step({1.0, 0.0, 0.0}, std::nan(""));
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(contains(s, "next_speed"));
  s = a.step({1.0, 0.0, 0.0}, -1.0);
  CHECK(s.code() == vdt::Errc::out_of_range);
  CHECK(contains(s, "next_speed"));
  s = a.step({40.0, 5.0, 0.0}, 5.0);
  CHECK(s.code() == vdt::Errc::out_of_range);
  CHECK(contains(s, "jumps"));
  CHECK(std::memcmp(&a.frame(), &b.frame(), sizeof(Frame)) == 0);
  // A wild but finite planner (off the road, backwards-facing) is accepted and stays finite.
  REQUIRE(a.step({2.0, 12.0, 3.0}, 0.0));
  for (std::size_t k = 0; k < kFutureSteps; ++k) {
    CHECK(std::isfinite(a.frame().future[k].x));
    CHECK(std::isfinite(a.frame().future[k].y));
  }
}

TEST_CASE("sim world: a constant-velocity planner in closed loop leaves a curve; the expert's future heads back") {
  World& w = g_world_a;
  int off_road = 0, heads_back = 0, steps = 0;
  for (std::uint64_t seed = 0; seed < 4; ++seed) {
    REQUIRE(World::create(options(Scenario::curve, seed), w));
    while (!w.done()) {
      const Frame& f = w.frame();
      const Path& route = w.params().route;
      if (!on_drivable(w.road_world(), f.ego_world.x, f.ego_world.y)) {
        ++off_road;
        // Off the road, the expert's 3 s waypoint is closer to its route than the ego is.
        const Pose2 p5 = to_world(f.future[5], f.ego_world);
        heads_back += project(route, p5.x, p5.y).distance < project(route, f.ego_world.x, f.ego_world.y).distance;
      }
      REQUIRE(w.step({0.5 * f.speed, 0.0, 0.0}, f.speed));
      ++steps;
    }
  }
  MESSAGE("constant velocity in closed loop on curves: " << off_road << " of " << steps << " keyframes off the road");
  CHECK(steps == 4 * (20 - kFutureSteps + 1));
  CHECK(off_road > 4);  // the curves (radius 40-120 m) take it off the road within the episode
  CHECK(heads_back == off_road);
}

TEST_CASE("sim world: create() refuses bad options") {
  vdt::Status s = World::create(options(static_cast<Scenario>(42), 0), g_world_a);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(contains(s, "scenario 42"));
  s = World::create(options(Scenario::cruise, 0, 0), g_world_a);
  CHECK(s.code() == vdt::Errc::out_of_range);
  CHECK(contains(s, "episode_keyframes 0"));
  s = World::create(options(Scenario::cruise, 0, kMaxEpisodeKeyframes + 1), g_world_a);
  CHECK(s.code() == vdt::Errc::out_of_range);
  // The longest episode still has road under the ego at the end.
  REQUIRE(World::create(options(Scenario::accelerate, 1, kMaxEpisodeKeyframes), g_world_a));
  while (!g_world_a.done()) REQUIRE(g_world_a.step_expert());
  CHECK(on_drivable(g_world_a.frame().road, kEgoCenterX, 0.0));
  CHECK(on_drivable(g_world_a.frame().road, g_world_a.frame().future[5].x, g_world_a.frame().future[5].y));
}

TEST_CASE("sim mix: names, weighted lists and their errors") {
  const auto sum = [](const Mix& m) {
    double t = 0;
    for (double x : m.weight) t += x;
    return t;
  };
  for (const char* name : {"default", "all", "straight", "junction", "lane_change", "curve", "turn_right"}) {
    CAPTURE(name);
    const auto m = mix_by_name(name);
    REQUIRE(m.has_value());
    CHECK(sum(*m) == doctest::Approx(1.0).epsilon(1e-15));
  }
  CHECK(mix_by_name("curve")->weight[1] == 1.0);
  CHECK(mix_by_name("default")->weight[0] == doctest::Approx(0.15));
  CHECK(mix_by_name("all")->weight[8] == doctest::Approx(1.0 / 9.0));
  const auto m = mix_by_name("cruise:3, junction:1");
  REQUIRE(m.has_value());
  CHECK(m->weight[0] == doctest::Approx(0.75));
  CHECK(m->weight[static_cast<std::size_t>(Scenario::turn_left)] == doctest::Approx(0.25 / 3));
  CHECK(m->weight[1] == 0.0);
  CHECK(mix_by_name("cruise,curve")->weight[1] == doctest::Approx(0.5));

  auto e = mix_by_name("cruise:abc");
  CHECK(e.status().code() == vdt::Errc::parse_error);
  CHECK(contains(e.status(), "'abc'"));
  e = mix_by_name("cruise:1,bogus:2");
  CHECK(e.status().code() == vdt::Errc::invalid_argument);
  CHECK(contains(e.status(), "token 2"));
  CHECK(contains(e.status(), "'bogus'"));
  e = mix_by_name("cruise:-1");
  CHECK(e.status().code() == vdt::Errc::invalid_argument);
  CHECK(contains(e.status(), "-1"));
  CHECK(mix_by_name("cruise:0").status().code() == vdt::Errc::invalid_argument);
  // Each weight finite, their sum not: refused at the token where the sum overflows (else every
  // normalised weight would be 0 and pick() would always return the last scenario).
  e = mix_by_name("cruise:1e308,curve:1e308");
  CHECK(e.status().code() == vdt::Errc::invalid_argument);
  CHECK(contains(e.status(), "token 2"));
  CHECK(contains(e.status(), "'curve:1e308'"));
  CHECK(contains(e.status(), "must be finite"));
  CHECK(mix_by_name("cruise:inf").status().code() == vdt::Errc::invalid_argument);
  CHECK(mix_by_name("").status().code() == vdt::Errc::invalid_argument);
  CHECK(mix_by_name("cruise,").status().code() == vdt::Errc::invalid_argument);
  CHECK(scenario_by_name("lane_change_left").value() == Scenario::lane_change_left);
  CHECK(!scenario_by_name("lane_change").has_value());
}

TEST_CASE("sim mix: pick is deterministic and follows the weights; the sample keyframe covers its range") {
  const Mix mix = mix_by_name("default").value();
  std::array<int, kNumScenarios> count{};
  constexpr int kN = 20000;
  for (int seed = 0; seed < kN; ++seed) {
    const Scenario s = pick(mix, static_cast<std::uint64_t>(seed));
    CHECK(s == pick(mix, static_cast<std::uint64_t>(seed)));
    ++count[static_cast<std::size_t>(s)];
  }
  for (std::size_t i = 0; i < kNumScenarios; ++i) {
    // 4.5 binomial standard deviations (at most 0.0025 of 20000 draws): a 1-in-100000 false alarm.
    const double p = mix.weight[i], sd = std::sqrt(kN * p * (1 - p));
    CAPTURE(i);
    CHECK(std::fabs(count[i] - kN * p) < 4.5 * sd);
  }
  const Mix one = mix_by_name("turn_left").value();
  for (std::uint64_t seed = 0; seed < 100; ++seed) CHECK(pick(one, seed) == Scenario::turn_left);

  std::array<int, 15> seen{};
  for (std::uint64_t seed = 0; seed < 3000; ++seed) {
    const std::int32_t k = sample_keyframe(seed, 20);
    REQUIRE(k >= 0);
    REQUIRE(k <= 20 - kFutureSteps);
    ++seen[static_cast<std::size_t>(k)];
  }
  for (int c : seen) CHECK(c > 100);  // 200 expected per value; 100 is 7 sd below
  CHECK(sample_keyframe(5, kFutureSteps) == 0);
}
