// vdt/sim/scene.hpp - the values the synthetic world hands out: one keyframe of a scene in the
// current ego frame (docs/sim.md). Every other sim header reads or writes these; they are plain
// fixed-capacity values (no allocation), so a Frame can live on the stack of a firmware loop or in
// a caller's array.
//
// Frames and units: a Frame is in the CURRENT ego frame of its keyframe (x forward, y left, z up,
// origin at the rear axle, as nuScenes' ego_pose and the planning benchmarks), metres, seconds and
// radians counter-clockwise from +x. Only `ego_world` is in the world frame; it is what the world
// needs to step and what a renderer needs to draw a whole episode.
//
// The world is simulated in double: it is ground truth and a generator, not a deployment hot
// path, and one scalar type keeps "the same seed gives the same bytes" simple to state and test.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "vdt/vlm/response.hpp"

namespace vdt::sim {

inline constexpr int kFutureSteps = 6;        // ground-truth future: 0.5 s .. 3 s
inline constexpr int kPastSteps = 4;          // ego history: -2 s .. -0.5 s
inline constexpr double kKeyframeDt = 0.5;    // 2 Hz keyframes, as nuScenes' samples
inline constexpr int kSubsteps = 5;           // the world integrates at 10 Hz between keyframes
inline constexpr std::size_t kMaxAgents = 32;
inline constexpr std::size_t kMaxLanes = 8;
inline constexpr std::size_t kMaxLanePoints = 96;

// nuScenes' ego (a Renault Zoe) as the planning metrics draw it: 4.084 m x 1.85 m, its box centre
// kEgoCenterX ahead of the rear axle (BEV-Planner's 0.985793 m IMU lever arm plus ST-P3's 0.5 m
// offset; eval::bev_planner() uses the same sum).
inline constexpr double kEgoLength = 4.084, kEgoWidth = 1.85, kEgoHeight = 1.56;
inline constexpr double kEgoCenterX = 0.5 + 0.985793;

struct Pose2 {
  double x = 0, y = 0, yaw = 0;
};

// One agent at one instant, in the frame of the Frame that holds it. `id` is stable over an
// episode (the same agent keeps its id at every keyframe and future step).
struct Agent {
  std::int32_t id = -1;
  vlm::ObjectClass cls = vlm::ObjectClass::car;
  double x = 0, y = 0, z = 0;                  // box centre; z is half the height on flat ground
  double length = 0, width = 0, height = 0;    // along its yaw, across it, up
  double yaw = 0;
  double vx = 0, vy = 0;                       // velocity in the same frame, m/s
  bool in_ego_path = false;                    // the scenario placed it across the ego's route
};

// A lane: its centreline as a polyline (world frame inside World, ego frame inside a Frame) and
// its width. Drivable area is the union of the lanes' strips; lane lines are their two edges.
struct Lane {
  std::size_t n = 0;
  std::array<double, kMaxLanePoints> x{}, y{};
  double width = 3.5;
};

struct RoadMap {
  std::size_t n_lanes = 0;
  std::array<Lane, kMaxLanes> lanes{};
  // A stop line across the ego's route (junction_stop), or none: a segment, ego/world frame.
  bool has_stop_line = false;
  double stop_x0 = 0, stop_y0 = 0, stop_x1 = 0, stop_y1 = 0;
};

// The scenarios (docs/sim.md describes each, and the mixes that combine them).
enum class Scenario : std::uint8_t {
  cruise,             // straight road, steady speed, traffic ahead and in the other lane
  curve,              // a constant-radius curve, left or right
  accelerate,         // from slow to the limit on a straight or gentle curve
  brake_for_obstacle, // a stopped vehicle or a crossing pedestrian in the ego lane
  junction_stop,      // a stop line at an intersection: brake to a stop, wait
  turn_left,          // a left turn through an intersection
  turn_right,         // a right turn through an intersection
  lane_change_left,   // a lane change to the left lane, overtaking a slower car
  lane_change_right,  // a lane change to the right lane
};
inline constexpr std::size_t kNumScenarios = 9;
inline constexpr const char* scenario_names[kNumScenarios] = {
    "cruise", "curve", "accelerate", "brake_for_obstacle", "junction_stop",
    "turn_left", "turn_right", "lane_change_left", "lane_change_right"};

// One keyframe: the inputs a planner gets besides the cameras (ego status, history), and the
// ground truth it is measured against (future path, agents now and at every future step).
struct Frame {
  std::uint64_t seed = 0;
  Scenario scenario = Scenario::cruise;
  std::int32_t keyframe = 0;   // index since the episode started
  double t = 0;                // seconds since the episode started
  Pose2 ego_world;             // the ego's rear axle in the world frame

  // Ego status (the current keyframe).
  double speed = 0, accel = 0, yaw_rate = 0;  // m/s, m/s^2 (along the heading), rad/s

  // History at t = -2.0, -1.5, -1.0, -0.5 s (oldest first), and the ground-truth future at
  // t = 0.5 .. 3.0 s: the expert driver's poses in this frame. future_valid[i] = 0 past the end of
  // the episode (no ground truth there).
  std::array<Pose2, kPastSteps> past{};
  std::array<Pose2, kFutureSteps> future{};
  std::array<double, kFutureSteps> future_speed{};
  std::array<std::uint8_t, kFutureSteps> future_valid{};

  // Agents now, and where they are at each future step (same order and count; the ids match).
  std::size_t n_agents = 0;
  std::array<Agent, kMaxAgents> agents{};
  std::array<std::array<Agent, kMaxAgents>, kFutureSteps> agents_future{};

  RoadMap road;  // in this frame
};

}  // namespace vdt::sim
