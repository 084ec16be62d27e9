// vdt/sim/road.hpp - the road layouts of the synthetic world (docs/sim_world.md): analytic
// centrelines (Path: straight and constant-curvature pieces) that the ego and the agents follow,
// sampled into the RoadMap polylines a Frame carries; frame transforms; drivable-area queries.
//
// World frame: x east, y north, yaw counter-clockwise from +x (metres, radians). The ego frame is
// nuScenes' ego_pose convention (x forward, y left, origin at the rear axle). Lanes are directed:
// their points run in the driving direction. Driving is on the right.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vdt/core/status.hpp"
#include "vdt/sim/scene.hpp"

namespace vdt::sim {

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr std::size_t kMaxPathPieces = 4;

// Wraps an angle to [-pi, pi).
inline double wrap_angle(double a) noexcept {
  const double two_pi = 2.0 * kPi;
  a = std::fmod(a + kPi, two_pi);
  if (a < 0) a += two_pi;
  return a - kPi;
}

// ---- frame transforms ---------------------------------------------------------------------------

// A world pose expressed in the frame of `ego_world` (x forward, y left), and back.
inline Pose2 to_ego(const Pose2& world_pose, const Pose2& ego_world) noexcept {
  const double c = std::cos(ego_world.yaw), s = std::sin(ego_world.yaw);
  const double dx = world_pose.x - ego_world.x, dy = world_pose.y - ego_world.y;
  return {c * dx + s * dy, -s * dx + c * dy, wrap_angle(world_pose.yaw - ego_world.yaw)};
}
inline Pose2 to_world(const Pose2& ego_pose, const Pose2& ego_world) noexcept {
  const double c = std::cos(ego_world.yaw), s = std::sin(ego_world.yaw);
  return {ego_world.x + c * ego_pose.x - s * ego_pose.y, ego_world.y + s * ego_pose.x + c * ego_pose.y,
          wrap_angle(ego_pose.yaw + ego_world.yaw)};
}

// ---- analytic centrelines -----------------------------------------------------------------------

// A piece of constant curvature (0: straight; > 0: turning left, radius 1/curvature) starting at
// (x0, y0) with heading h0, `length` metres long.
struct PathPiece {
  double x0 = 0, y0 = 0, h0 = 0, length = 0, curvature = 0;
};

// Pieces joined end to end (G1-continuous by construction of the builders). Beyond either end
// the path continues straight along its end heading, so a route never "runs out".
struct Path {
  std::size_t n = 0;
  std::array<PathPiece, kMaxPathPieces> pieces{};
  double length = 0;
};

// The pose at arc length t along one piece (t may lie outside [0, length] for the end pieces'
// straight extension when the piece is straight).
inline Pose2 piece_pose(const PathPiece& p, double t) noexcept {
  const double k = p.curvature;
  if (std::fabs(k) < 1e-12) return {p.x0 + t * std::cos(p.h0), p.y0 + t * std::sin(p.h0), p.h0};
  const double h = p.h0 + k * t;
  return {p.x0 + (std::sin(h) - std::sin(p.h0)) / k, p.y0 - (std::cos(h) - std::cos(p.h0)) / k,
          wrap_angle(h)};
}

// Appends a piece continuing the path's end (or starting at `start` for the first piece).
inline Status add_piece(Path& path, double length, double curvature, const Pose2& start = {}) noexcept {
  if (path.n >= kMaxPathPieces)
    return Status(Errc::capacity_exceeded, "sim::add_piece: a Path holds at most ", kMaxPathPieces, " pieces");
  if (!(length > 0) || !std::isfinite(length) || !std::isfinite(curvature))
    return Status(Errc::invalid_argument, "sim::add_piece: length ", length, " and curvature ", curvature,
                  " must be finite with length > 0");
  Pose2 s = start;
  if (path.n > 0) {
    const PathPiece& last = path.pieces[path.n - 1];
    s = piece_pose(last, last.length);
  }
  path.pieces[path.n++] = {s.x, s.y, s.yaw, length, curvature};
  path.length += length;
  return Status{};
}

// The piece holding arc length s, and s relative to its start. Outside [0, length] the first or
// last piece is returned with t < 0 or t > its length.
struct PieceAt {
  std::size_t index = 0;
  double t = 0;
};
inline PieceAt piece_at(const Path& path, double s) noexcept {
  double start = 0;
  for (std::size_t i = 0; i + 1 < path.n; ++i) {
    if (s < start + path.pieces[i].length) return {i, s - start};
    start += path.pieces[i].length;
  }
  return {path.n == 0 ? 0 : path.n - 1, s - start};
}

// The pose at arc length s along the path; beyond the ends it continues straight.
inline Pose2 path_pose(const Path& path, double s) noexcept {
  if (path.n == 0) return {};
  if (s < 0) {
    const PathPiece& p = path.pieces[0];
    return {p.x0 + s * std::cos(p.h0), p.y0 + s * std::sin(p.h0), p.h0};
  }
  const PieceAt at = piece_at(path, s);
  const PathPiece& p = path.pieces[at.index];
  if (at.t <= p.length) return piece_pose(p, at.t);
  const Pose2 end = piece_pose(p, p.length);
  const double over = at.t - p.length;
  return {end.x + over * std::cos(end.yaw), end.y + over * std::sin(end.yaw), end.yaw};
}

// The curvature at arc length s (0 on the straight extensions).
inline double path_curvature(const Path& path, double s) noexcept {
  if (path.n == 0 || s < 0) return 0;
  const PieceAt at = piece_at(path, s);
  return at.t <= path.pieces[at.index].length ? path.pieces[at.index].curvature : 0.0;
}

// The closest point of the path to (x, y): its arc length and the signed lateral offset (left
// of the driving direction positive). Arcs are projected in closed form; the straight
// extensions before the start and after the end are included.
struct Projection {
  double s = 0, lateral = 0, distance = 0;
};
inline Projection project(const Path& path, double x, double y) noexcept {
  Projection best{0, 0, 1e300};
  double start = 0;
  for (std::size_t i = 0; i < path.n; ++i) {
    const PathPiece& p = path.pieces[i];
    const bool first = i == 0, last = i + 1 == path.n;
    double t = 0;
    if (std::fabs(p.curvature) < 1e-12) {
      t = (x - p.x0) * std::cos(p.h0) + (y - p.y0) * std::sin(p.h0);
    } else {
      // Centre of the arc, and the angle of (x, y) around it measured like the heading.
      const double r = 1.0 / p.curvature;
      const double cx = p.x0 - r * std::sin(p.h0), cy = p.y0 + r * std::cos(p.h0);
      const double sign = p.curvature > 0 ? 1.0 : -1.0;
      const double ang = std::atan2(sign * (x - cx), -sign * (y - cy));  // heading at the foot point
      const double dh = wrap_angle(ang - p.h0 - 0.5 * p.curvature * p.length) + 0.5 * p.curvature * p.length;
      t = dh / p.curvature;
      if (!(t >= 0 && t <= p.length)) t = t < 0 ? 0.0 : p.length;  // the ends; straights cover the rest
    }
    if (t < 0 && !first) t = 0;
    if (t > p.length && !(last && std::fabs(p.curvature) < 1e-12)) t = p.length;
    Pose2 foot;
    if (t < 0 || t > p.length) {
      foot = path_pose(path, start + t);
    } else {
      foot = piece_pose(p, t);
    }
    const double dx = x - foot.x, dy = y - foot.y;
    const double d = std::sqrt(dx * dx + dy * dy);
    if (d < best.distance) best = {start + t, -std::sin(foot.yaw) * dx + std::cos(foot.yaw) * dy, d};
    start += p.length;
  }
  if (path.n > 0 && std::fabs(path.pieces[0].curvature) >= 1e-12) {
    // An arc first: its backward straight extension.
    const PathPiece& p = path.pieces[0];
    const double t = (x - p.x0) * std::cos(p.h0) + (y - p.y0) * std::sin(p.h0);
    if (t < 0) {
      const double dx = x - (p.x0 + t * std::cos(p.h0)), dy = y - (p.y0 + t * std::sin(p.h0));
      const double d = std::sqrt(dx * dx + dy * dy);
      if (d < best.distance) best = {t, -std::sin(p.h0) * dx + std::cos(p.h0) * dy, d};
    }
  }
  if (path.n > 0 && std::fabs(path.pieces[path.n - 1].curvature) >= 1e-12) {
    const Pose2 end = path_pose(path, path.length);
    const double t = (x - end.x) * std::cos(end.yaw) + (y - end.y) * std::sin(end.yaw);
    if (t > 0) {
      const double dx = x - (end.x + t * std::cos(end.yaw)), dy = y - (end.y + t * std::sin(end.yaw));
      const double d = std::sqrt(dx * dx + dy * dy);
      if (d < best.distance) best = {path.length + t, -std::sin(end.yaw) * dx + std::cos(end.yaw) * dy, d};
    }
  }
  return best;
}

// The parallel path `offset` metres to the left (negative: right). An arc of curvature k becomes
// one of curvature k / (1 - k * offset); the offset must stay inside every arc's radius.
inline Status offset_path(const Path& path, double offset, Path& out) noexcept {
  out = Path{};
  for (std::size_t i = 0; i < path.n; ++i) {
    const PathPiece& p = path.pieces[i];
    const double f = 1.0 - p.curvature * offset;
    if (!(f > 0.05))
      return Status(Errc::invalid_argument, "sim::offset_path: offset ", offset, " m crosses the centre of piece ",
                    i, " (radius ", 1.0 / p.curvature, " m)");
    const Pose2 start{p.x0 - offset * std::sin(p.h0), p.y0 + offset * std::cos(p.h0), p.h0};
    VDT_TRY(add_piece(out, p.length * f, p.curvature / f, start));
  }
  return Status{};
}

// The same path driven the other way (for oncoming lanes).
inline Status reverse_path(const Path& path, Path& out) noexcept {
  out = Path{};
  for (std::size_t i = path.n; i-- > 0;) {
    const PathPiece& p = path.pieces[i];
    const Pose2 end = piece_pose(p, p.length);
    VDT_TRY(add_piece(out, p.length, -p.curvature, {end.x, end.y, wrap_angle(end.yaw + kPi)}));
  }
  return Status{};
}

// ---- lanes (polylines) ----------------------------------------------------------------------------

// The lane polyline of a path: evenly spaced points, about 2 m apart, fewer than kMaxLanePoints
// (longer paths get a coarser spacing: length / (kMaxLanePoints - 1)).
inline Status lane_from_path(const Path& path, double width, Lane& out) noexcept {
  if (!(width > 0) || !std::isfinite(width))
    return Status(Errc::invalid_argument, "sim::lane_from_path: width ", width, " must be > 0");
  if (path.n == 0 || !(path.length > 0))
    return Status(Errc::invalid_argument, "sim::lane_from_path: empty path");
  std::size_t n = static_cast<std::size_t>(std::ceil(path.length / 2.0)) + 1;
  if (n > kMaxLanePoints) n = kMaxLanePoints;
  out.n = n;
  out.width = width;
  for (std::size_t i = 0; i < kMaxLanePoints; ++i) {
    if (i < n) {
      const Pose2 q = path_pose(path, path.length * static_cast<double>(i) / static_cast<double>(n - 1));
      out.x[i] = q.x;
      out.y[i] = q.y;
    } else {
      out.x[i] = 0;
      out.y[i] = 0;
    }
  }
  return Status{};
}

// Metres from (x, y) to the lane's centreline polyline (>= 0; a single point lane: to it).
inline double distance_to_lane(const Lane& lane, double x, double y) noexcept {
  if (lane.n == 0) return 1e300;
  double best = std::hypot(x - lane.x[0], y - lane.y[0]);
  for (std::size_t i = 0; i + 1 < lane.n; ++i) {
    const double ax = lane.x[i], ay = lane.y[i], bx = lane.x[i + 1], by = lane.y[i + 1];
    const double ex = bx - ax, ey = by - ay, len2 = ex * ex + ey * ey;
    double t = len2 > 0 ? ((x - ax) * ex + (y - ay) * ey) / len2 : 0.0;
    t = t < 0 ? 0.0 : (t > 1 ? 1.0 : t);
    const double d = std::hypot(x - (ax + t * ex), y - (ay + t * ey));
    if (d < best) best = d;
  }
  return best;
}

// Inside some lane's strip (centreline distance <= width / 2): the drivable area.
inline bool on_drivable(const RoadMap& map, double x, double y) noexcept {
  for (std::size_t i = 0; i < map.n_lanes && i < kMaxLanes; ++i)
    if (distance_to_lane(map.lanes[i], x, y) <= 0.5 * map.lanes[i].width) return true;
  return false;
}

// The pose at arc length s along a lane polyline (route following on a map without its Path):
// linear in position, the heading of the segment; clamped to the ends.
inline Pose2 lane_pose(const Lane& lane, double s) noexcept {
  if (lane.n == 0) return {};
  if (lane.n == 1) return {lane.x[0], lane.y[0], 0};
  double start = 0;
  for (std::size_t i = 0; i + 1 < lane.n; ++i) {
    const double ex = lane.x[i + 1] - lane.x[i], ey = lane.y[i + 1] - lane.y[i];
    const double len = std::hypot(ex, ey);
    if (s <= start + len || i + 2 == lane.n) {
      double t = len > 0 ? (s - start) / len : 0.0;
      t = t < 0 ? 0.0 : (t > 1 ? 1.0 : t);
      return {lane.x[i] + t * ex, lane.y[i] + t * ey, std::atan2(ey, ex)};
    }
    start += len;
  }
  return {lane.x[lane.n - 1], lane.y[lane.n - 1], 0};
}

// Writes the map in the frame of `ego_world` into `out`, field by field (so a zeroed `out`
// keeps zero padding: Frames compare by memcmp).
inline void to_frame_into(const RoadMap& world, const Pose2& ego_world, RoadMap& out) noexcept {
  out.n_lanes = world.n_lanes;
  for (std::size_t i = 0; i < kMaxLanes; ++i) {
    const Lane& a = world.lanes[i];
    Lane& b = out.lanes[i];
    b.n = a.n;
    b.width = a.width;
    for (std::size_t j = 0; j < kMaxLanePoints; ++j) {
      if (j < a.n) {
        const Pose2 q = to_ego({a.x[j], a.y[j], 0}, ego_world);
        b.x[j] = q.x;
        b.y[j] = q.y;
      } else {
        b.x[j] = 0;
        b.y[j] = 0;
      }
    }
  }
  out.has_stop_line = world.has_stop_line;
  const Pose2 p0 = world.has_stop_line ? to_ego({world.stop_x0, world.stop_y0, 0}, ego_world) : Pose2{};
  const Pose2 p1 = world.has_stop_line ? to_ego({world.stop_x1, world.stop_y1, 0}, ego_world) : Pose2{};
  out.stop_x0 = p0.x;
  out.stop_y0 = p0.y;
  out.stop_x1 = p1.x;
  out.stop_y1 = p1.y;
}
inline RoadMap to_frame(const RoadMap& world, const Pose2& ego_world) noexcept {
  RoadMap out{};
  to_frame_into(world, ego_world, out);
  return out;
}

// ---- layouts ------------------------------------------------------------------------------------

// A road: the map plus the analytic centreline of each lane (paths[i] is map.lanes[i]).
struct Road {
  RoadMap map{};
  std::array<Path, kMaxLanes> paths{};
};

inline Status add_lane(Road& road, const Path& path, double width) noexcept {
  if (road.map.n_lanes >= kMaxLanes)
    return Status(Errc::capacity_exceeded, "sim::add_lane: a RoadMap holds at most ", kMaxLanes, " lanes");
  VDT_TRY(lane_from_path(path, width, road.map.lanes[road.map.n_lanes]));
  road.paths[road.map.n_lanes] = path;
  ++road.map.n_lanes;
  return Status{};
}

// A corridor along `reference` (lane 0, the rightmost of the driving direction): `same` lanes in
// its direction (lane i is i * width to the left) and then `oncoming` lanes driven the other way
// further left (lane same + j at (same + j) * width, reversed).
inline Status corridor(const Path& reference, int same, int oncoming, double width, Road& out) noexcept {
  out = Road{};
  if (same < 1 || oncoming < 0 || same + oncoming > static_cast<int>(kMaxLanes))
    return Status(Errc::invalid_argument, "sim::corridor: ", same, " + ", oncoming, " lanes (need 1..",
                  kMaxLanes, " in total, at least one in the driving direction)");
  for (int i = 0; i < same + oncoming; ++i) {
    Path p, r;
    VDT_TRY(offset_path(reference, width * i, p));
    if (i >= same) {
      VDT_TRY(reverse_path(p, r));
      p = r;
    }
    VDT_TRY(add_lane(out, p, width));
  }
  return Status{};
}

// A straight road from the origin along +x, `length` metres.
inline Status straight_road(int same, int oncoming, double width, double length, Road& out) noexcept {
  Path ref;
  VDT_TRY(add_piece(ref, length, 0.0));
  return corridor(ref, same, oncoming, width, out);
}

// A constant-radius curve: `before` metres straight along +x, then an arc of `radius` turning
// left (left = true) or right through `angle` radians, then `after` metres straight.
inline Status curve_road(int same, int oncoming, double width, double before, double radius, double angle, bool left,
                         double after, Road& out) noexcept {
  if (!(radius > width * (same + oncoming) + 1.0) || !(angle > 0) || !(angle < 2 * kPi))
    return Status(Errc::invalid_argument, "sim::curve_road: radius ", radius, " m must exceed the road's width and angle ",
                  angle, " lie in (0, 2 pi)");
  Path ref;
  VDT_TRY(add_piece(ref, before, 0.0));
  VDT_TRY(add_piece(ref, radius * angle, left ? 1.0 / radius : -1.0 / radius));
  VDT_TRY(add_piece(ref, after, 0.0));
  return corridor(ref, same, oncoming, width, out);
}

// A 4-way intersection of two one-lane-per-direction roads centred at (cx, 0). The junction box
// spans `half` metres either side of the centre (half > width); arms are `arm` metres long.
// Lanes:
//   0 eastbound through (y = -width/2), the ego's approach; 1 westbound (oncoming);
//   2 northbound (x = cx + width/2); 3 southbound (x = cx - width/2);
//   4 the left-turn connector eastbound -> northbound (radius half + width/2);
//   5 the right-turn connector eastbound -> southbound (radius half - width/2).
// The stop line crosses lane 0 at x = cx - half.
inline constexpr std::size_t kLaneEast = 0, kLaneWest = 1, kLaneNorth = 2, kLaneSouth = 3, kLaneLeftTurn = 4,
                             kLaneRightTurn = 5;
inline Status intersection_road(double width, double cx, double half, double arm, Road& out) noexcept {
  out = Road{};
  if (!(half > width + 1.0) || !(cx > half) || !(arm > 0))
    return Status(Errc::invalid_argument, "sim::intersection_road: need half (", half, ") > width (", width,
                  ") + 1 m and centre x (", cx, ") > half");
  const double span = 2.0 * (half + arm);
  Path east, west, north, south, left, right;
  VDT_TRY(add_piece(east, cx + half + arm, 0.0, {0, -0.5 * width, 0}));
  VDT_TRY(add_piece(west, cx + half + arm, 0.0, {cx + half + arm, 0.5 * width, kPi}));
  VDT_TRY(add_piece(north, span, 0.0, {cx + 0.5 * width, -(half + arm), 0.5 * kPi}));
  VDT_TRY(add_piece(south, span, 0.0, {cx - 0.5 * width, half + arm, -0.5 * kPi}));
  const double r_left = half + 0.5 * width, r_right = half - 0.5 * width;
  VDT_TRY(add_piece(left, 0.5 * kPi * r_left, 1.0 / r_left, {cx - half, -0.5 * width, 0}));
  VDT_TRY(add_piece(right, 0.5 * kPi * r_right, -1.0 / r_right, {cx - half, -0.5 * width, 0}));
  VDT_TRY(add_lane(out, east, width));
  VDT_TRY(add_lane(out, west, width));
  VDT_TRY(add_lane(out, north, width));
  VDT_TRY(add_lane(out, south, width));
  VDT_TRY(add_lane(out, left, width));
  VDT_TRY(add_lane(out, right, width));
  out.map.has_stop_line = true;
  out.map.stop_x0 = cx - half;
  out.map.stop_y0 = -width;
  out.map.stop_x1 = cx - half;
  out.map.stop_y1 = 0;
  return Status{};
}

// The ego's route through the intersection: the approach on lane 0 up to the box, the connector
// (turn < 0 right, 0 straight, > 0 left) and the exit lane for `exit` metres.
inline Status intersection_route(double width, double cx, double half, int turn, double exit, Path& out) noexcept {
  out = Path{};
  if (turn == 0) return add_piece(out, cx + half + exit, 0.0, {0, -0.5 * width, 0});
  VDT_TRY(add_piece(out, cx - half, 0.0, {0, -0.5 * width, 0}));
  const double r = turn > 0 ? half + 0.5 * width : half - 0.5 * width;
  VDT_TRY(add_piece(out, 0.5 * kPi * r, turn > 0 ? 1.0 / r : -1.0 / r));
  return add_piece(out, exit, 0.0);
}

}  // namespace vdt::sim
