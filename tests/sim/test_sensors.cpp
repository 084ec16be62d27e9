// Tests of the sim cameras and their BEV grid (vdt/sim/sensors.hpp, docs/sim_sensors.md).
//
// The round trip (issue 17's done-when): hand-made Frames (boxes of every BEV class on a straight
// two-lane road) are ray-cast into the nuScenes rig at LSS's default grid, lifted and splatted,
// and every agent a camera sees must light its class channel at its footprint, while nothing
// lights the agent channels farther from every agent than the depth quantisation can move a ray
// (the bound derived as tests/bev/test_roundtrip.cpp derives it). The expected cells come from
// the test's own geometry (the scene's boxes, the road's |y| <= 3.5 m strip), never from the
// code's output.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/bev/raycast.hpp"
#include "vdt/eval/occupancy.hpp"
#include "vdt/sim/scene.hpp"
#include "vdt/sim/sensors.hpp"
#include "vdt/sim/world.hpp"
#include "alloc_counter.hpp"

namespace sim = vdt::sim;
namespace bev = vdt::bev;
namespace eval = vdt::eval;
using vdt::vlm::ObjectClass;

namespace {

constexpr std::size_t C = sim::kBevChannels;
constexpr double kRoadHalf = 3.5;  // two 3.5 m lanes centred at y = -1.75 and +1.75

sim::Agent agent(std::int32_t id, ObjectClass cls, double x, double y, double l, double w, double h, double yaw) {
  sim::Agent a;
  a.id = id;
  a.cls = cls;
  a.x = x;
  a.y = y;
  a.z = h / 2;
  a.length = l;
  a.width = w;
  a.height = h;
  a.yaw = yaw;
  return a;
}

// A straight two-lane road along x (beyond the grid at both ends) and agents of every BEV class
// around the ego, 6 to 30 m away (inside the 4 .. 44 m depth bins), in front of and behind it.
std::unique_ptr<sim::Frame> scene_frame() {
  auto f = std::make_unique<sim::Frame>();
  f->seed = 17;
  f->keyframe = 3;
  f->road.n_lanes = 2;
  for (std::size_t l = 0; l < 2; ++l) {
    sim::Lane& lane = f->road.lanes[l];
    lane.width = 3.5;
    lane.n = 25;
    for (std::size_t k = 0; k < lane.n; ++k) {
      lane.x[k] = -60.0 + 5.0 * static_cast<double>(k);
      lane.y[k] = l == 0 ? 1.75 : -1.75;
    }
  }
  const sim::Agent agents[] = {
      agent(10, ObjectClass::car, 20.0, 1.75, 4.5, 1.9, 1.6, 0.0),          // ahead in the left lane: CAM_FRONT
      agent(11, ObjectClass::truck, -16.0, -1.75, 8.0, 2.5, 3.2, 0.05),     // behind: CAM_BACK
      agent(12, ObjectClass::pedestrian, 9.0, -6.0, 0.7, 0.7, 1.8, 1.0),    // front right, off the road
      agent(13, ObjectClass::barrier, 12.0, 6.5, 2.0, 0.5, 1.0, 0.0),       // front left, off the road (other)
      agent(14, ObjectClass::bicycle, 2.0, 9.0, 1.8, 0.6, 1.5, 1.57),       // left (a vehicle in nuScenes)
      agent(15, ObjectClass::bus, 28.0, -9.0, 11.0, 2.9, 3.4, 0.1),         // far front right
      agent(16, ObjectClass::traffic_cone, -7.0, 5.0, 0.4, 0.4, 0.7, 0.0),  // behind left (other)
      agent(17, ObjectClass::car, 0.5, -8.0, 4.5, 1.9, 1.6, 3.14),          // right: CAM_BACK_RIGHT / FRONT_RIGHT
  };
  f->n_agents = std::size(agents);
  for (std::size_t i = 0; i < f->n_agents; ++i) {
    f->agents[i] = agents[i];
    for (std::size_t t = 0; t < static_cast<std::size_t>(sim::kFutureSteps); ++t) {
      sim::Agent a = agents[i];
      a.x += 2.0 * static_cast<double>(t + 1) * std::cos(a.yaw);  // 4 m/s along the heading
      a.y += 2.0 * static_cast<double>(t + 1) * std::sin(a.yaw);
      f->agents_future[t][i] = a;
    }
  }
  for (auto& v : f->future_valid) v = 1;
  return f;
}

sim::Sensors make(const std::vector<bev::Camera<double>>& rig, const sim::SensorOptions& o) {
  vdt::Expected<sim::Sensors> s = sim::Sensors::create(rig, o);
  REQUIRE_MESSAGE(s.has_value(), std::string(s.status().message()));
  return std::move(s).value();
}

std::vector<bev::Camera<double>> rig6(const bev::GridSpec& g) {
  const auto r = sim::lss_rig(g);
  return {r.begin(), r.end()};
}

// The BEV grid of a frame (bev()), in float as the sensors export it.
std::vector<float> bev_of(const sim::Sensors& s, const sim::Frame& f) {
  std::vector<float> grid(s.bev_size()), scratch(s.workspace_size());
  vdt::Workspace<float> ws(scratch);
  const vdt::Status st = s.bev(f, grid, ws);
  REQUIRE_MESSAGE(st.is_ok(), std::string(st.message()));
  return grid;
}

// Half a depth bin along the longest ray of the rig (the largest displacement of a point by the
// nearest-bin depth) plus half a cell diagonal (a cell centre to any point of its cell).
double far_bound(const sim::Sensors& s) {
  const bev::GridSpec& g = s.options().grid;
  double longest = 0;
  for (std::size_t n = 0; n < s.cameras().size(); ++n) {
    for (int i = 0; i < g.feature_h(); ++i) {
      for (int j = 0; j < g.feature_w(); ++j) longest = std::max(longest, s.ray(n, i, j).norm());
    }
  }
  return 0.5 * g.d.step * longest + 0.5 * std::hypot(g.x.step, g.y.step);
}

bev::Box<double> footprint(const sim::Agent& a) {
  bev::Box<double> b;
  b.center = Eigen::Vector3d(a.x, a.y, a.z);
  b.size = Eigen::Vector3d(a.length, a.width, a.height);
  b.yaw = a.yaw;
  return b;
}

double cell_x(const bev::GridSpec& g, std::size_t ix) { return g.x.lower + (static_cast<double>(ix) + 0.5) * g.x.step; }
double cell_y(const bev::GridSpec& g, std::size_t iy) { return g.y.lower + (static_cast<double>(iy) + 0.5) * g.y.step; }

// What the rig sees, recomputed in the test: per agent, the rays whose nearest hit is that agent
// and whose nearest depth bin lifts the point into the grid; and the ground rays lifted likewise.
struct Seen {
  std::vector<int> agent_rays;  // per agent
  int ground_rays = 0;
};

Seen seen_by(const sim::Sensors& s, const sim::Frame& f) {
  const bev::GridSpec& g = s.options().grid;
  std::vector<bev::Box<double>> boxes;
  for (std::size_t i = 0; i < f.n_agents; ++i) {
    bev::Box<double> b = footprint(f.agents[i]);
    b.class_id = static_cast<std::int32_t>(i + 1);  // the agent's index, to tell agents apart
    boxes.push_back(b);
  }
  Seen out{std::vector<int>(f.n_agents, 0), 0};
  for (std::size_t n = 0; n < s.cameras().size(); ++n) {
    for (int i = 0; i < g.feature_h(); ++i) {
      for (int j = 0; j < g.feature_w(); ++j) {
        const Eigen::Vector3d ray = s.ray(n, i, j);
        const bev::RayHit<double> hit = bev::cast_ray<double>(s.cameras()[n].trans, ray, boxes, true);
        const double k = std::nearbyint((hit.depth - g.d.lower) / g.d.step);
        if (!std::isfinite(hit.depth) || k < 0 || k >= g.depth_bins()) continue;
        const Eigen::Vector3d p = s.cameras()[n].trans + (g.d.lower + k * g.d.step) * ray;
        const double qx = std::floor((p.x() - g.x.lower) / g.x.step), qy = std::floor((p.y() - g.y.lower) / g.y.step);
        if (!(qx >= 0 && qx < g.nx() && qy >= 0 && qy < g.ny())) continue;
        if (hit.class_id == 0) {
          ++out.ground_rays;
        } else {
          ++out.agent_rays[static_cast<std::size_t>(hit.class_id - 1)];
        }
      }
    }
  }
  return out;
}

double channel_sum(const std::vector<float>& grid, std::size_t plane, sim::BevChannel c) {
  double sum = 0;
  const float* ch = grid.data() + static_cast<std::size_t>(sim::channel(c)) * plane;
  for (std::size_t i = 0; i < plane; ++i) sum += static_cast<double>(ch[i]);
  return sum;
}

// The round-trip assertions of one frame's grid (LSS layout, nz = 1). Returns how many agents
// were seen. `under_required`: also require a lit cell at each seen agent's footprint (one cell
// of dilation). The bound does not imply it (a ray's point may move up to the bound, 2.2 cells,
// outward); it holds for the hand-made scene, whose agents are each seen by 2 to 57 rays, and is
// what a wrong geometry breaks first. The other assertions follow from the bound for any scene.
int check_round_trip(const sim::Sensors& s, const sim::Frame& f, const std::vector<float>& grid, bool under_required) {
  const bev::GridSpec& g = s.options().grid;
  REQUIRE(g.nz() == 1);
  const auto nx = static_cast<std::size_t>(g.nx()), ny = static_cast<std::size_t>(g.ny()), plane = nx * ny;
  const double bound = far_bound(s);
  const Seen seen = seen_by(s, f);
  // A lit cell holds at least this much of one ray's mass. One-hot logits put 1 - 40 * 1e-38 on
  // the true bin and < 1e-37 on each other one (kOffBinLogit), so an unlit cell holds < 1e-35.
  constexpr float kLit = 1e-6f;
  int visible = 0;
  for (std::size_t a = 0; a < f.n_agents; ++a) {
    const sim::Agent& ag = f.agents[a];
    CAPTURE(a);
    if (seen.agent_rays[a] == 0) continue;
    ++visible;
    const bev::Box<double> fp = footprint(ag);
    const float* ch = grid.data() + static_cast<std::size_t>(sim::class_channel(ag.cls)) * plane;
    const float* occ = grid.data() + static_cast<std::size_t>(sim::channel(sim::BevChannel::occupied)) * plane;
    double near_mass = 0, under = 0;
    std::size_t occupied_below = 0;
    for (std::size_t ix = 0; ix < nx; ++ix) {
      for (std::size_t iy = 0; iy < ny; ++iy) {
        const double d = bev::footprint_distance(fp, cell_x(g, ix), cell_y(g, iy));
        const float v = ch[ix * ny + iy];
        if (d <= bound) near_mass += static_cast<double>(v);
        // "Under the footprint": the cell centre within half a cell diagonal of it (the cell
        // overlaps the box) plus one cell, the dilation tests/bev/test_roundtrip.cpp uses.
        if (d <= 0.5 * std::hypot(g.x.step, g.y.step) + g.x.step && v >= 0.5f) under += static_cast<double>(v);
        occupied_below += occ[ix * ny + iy] >= v ? 0 : 1;  // occupied = vehicle + pedestrian + other
      }
    }
    CHECK(occupied_below == 0);
    // Every ray of the agent lands within the bound of its footprint: the class channel there
    // holds at least its ray count (each ray's one-hot mass is 1 in float; 1e-4 of summation slack).
    CHECK(near_mass >= seen.agent_rays[a] - 1e-4);
    if (under_required) CHECK(under >= 0.5);  // at least one lit cell at the footprint
  }
  // Nothing lights the agent channels away from every agent of that channel's class.
  const sim::BevChannel agent_channels[] = {sim::BevChannel::vehicle, sim::BevChannel::pedestrian,
                                            sim::BevChannel::other_object, sim::BevChannel::height,
                                            sim::BevChannel::occupied};
  for (sim::BevChannel c : agent_channels) {
    CAPTURE(sim::bev_channel_names[sim::channel(c)]);
    const float* ch = grid.data() + static_cast<std::size_t>(sim::channel(c)) * plane;
    std::size_t far_cells = 0;
    for (std::size_t ix = 0; ix < nx; ++ix) {
      for (std::size_t iy = 0; iy < ny; ++iy) {
        if (!(std::fabs(ch[ix * ny + iy]) > kLit)) continue;
        double nearest = std::numeric_limits<double>::infinity();
        for (std::size_t a = 0; a < f.n_agents; ++a) {
          const int cc = sim::class_channel(f.agents[a].cls);
          if (c != sim::BevChannel::height && c != sim::BevChannel::occupied && cc != sim::channel(c)) continue;
          nearest = std::min(nearest, bev::footprint_distance(footprint(f.agents[a]), cell_x(g, ix), cell_y(g, iy)));
        }
        far_cells += nearest > bound ? 1 : 0;
      }
    }
    CHECK(far_cells == 0);
  }
  // The class channels hold exactly the lifted agent rays (one unit each), the occupied channel
  // their sum; the ground channels the lifted ground rays (road + off_road, before the map raster).
  double rays[3] = {0, 0, 0};
  for (std::size_t a = 0; a < f.n_agents; ++a) {
    rays[sim::class_channel(f.agents[a].cls) - sim::channel(sim::BevChannel::vehicle)] += seen.agent_rays[a];
  }
  CHECK(channel_sum(grid, plane, sim::BevChannel::vehicle) == doctest::Approx(rays[0]).epsilon(1e-5));
  CHECK(channel_sum(grid, plane, sim::BevChannel::pedestrian) == doctest::Approx(rays[1]).epsilon(1e-5));
  CHECK(channel_sum(grid, plane, sim::BevChannel::other_object) == doctest::Approx(rays[2]).epsilon(1e-5));
  CHECK(channel_sum(grid, plane, sim::BevChannel::occupied) ==
        doctest::Approx(rays[0] + rays[1] + rays[2]).epsilon(1e-5));
  if (!s.options().rasterise_map) {
    CHECK(channel_sum(grid, plane, sim::BevChannel::road) + channel_sum(grid, plane, sim::BevChannel::off_road) ==
          doctest::Approx(seen.ground_rays).epsilon(1e-5));
  }
  return visible;
}

}  // namespace

TEST_CASE("sim sensors: the class mapping follows nuScenes (vehicle.*, human.*, movable_object.*)") {
  CHECK(sim::box_class(ObjectClass::car) == eval::BoxClass::vehicle);
  CHECK(sim::box_class(ObjectClass::bicycle) == eval::BoxClass::vehicle);      // vehicle.bicycle
  CHECK(sim::box_class(ObjectClass::motorcycle) == eval::BoxClass::vehicle);   // vehicle.motorcycle
  CHECK(sim::box_class(ObjectClass::trailer) == eval::BoxClass::vehicle);
  CHECK(sim::box_class(ObjectClass::construction_vehicle) == eval::BoxClass::vehicle);
  CHECK(sim::box_class(ObjectClass::pedestrian) == eval::BoxClass::pedestrian);  // human.pedestrian.*
  CHECK(sim::box_class(ObjectClass::barrier) == eval::BoxClass::other);          // movable_object.barrier
  CHECK(sim::box_class(ObjectClass::traffic_cone) == eval::BoxClass::other);
  CHECK(sim::raycast_class_id(ObjectClass::car) == 1);
  CHECK(sim::class_channel(ObjectClass::traffic_cone) == 5);
  constexpr bev::GridSpec g{};
  static_assert(sim::Sensors::bev_size(g) == 8 * 200 * 200, "the LSS default grid, 8 channels");
  static_assert(sim::Sensors::depth_logits_size(g, 6) == 6 * 41 * 8 * 22, "(N, D, fH, fW)");
  static_assert(sim::Sensors::features_size(g, 6) == 6 * 8 * 8 * 22, "(N, C, fH, fW)");
}

TEST_CASE("sim sensors: the round trip puts every seen agent where it is (nuScenes rig, LSS default grid)") {
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;  // LSS's default grid, one-hot depth, no noise
  for (bool raster : {false, true}) {
    CAPTURE(raster);
    o.rasterise_map = raster;
    const sim::Sensors s = make(rig6(o.grid), o);
    const double bound = far_bound(s);
    MESSAGE("far bound " << bound << " m");
    CHECK(bound < 1.2);  // 0.5 m of camera z along CAM_BACK's longest ray (0.73 m) + 0.35 m
    const std::vector<float> grid = bev_of(s, *f);
    // Every agent of the scene is seen at 8 x 22 features (the placement guarantees it; the
    // traffic cone 8.6 m behind on the left, 0.4 m wide, is 2 rays of CAM_BACK; the car on the right
    // 57 rays of CAM_FRONT_RIGHT and CAM_BACK_RIGHT).
    const int visible = check_round_trip(s, *f, grid, true);
    CHECK(visible == static_cast<int>(f->n_agents));
  }
}

TEST_CASE("sim sensors: render is bev::raycast's depth and class, pixel for pixel") {
  // The library's ray caster over the same rig and boxes (class 1 + vlm class) gives each pixel's
  // depth and class; render() must put its one-hot bin at round((d - 4) / 1) when that is in
  // [0, 41) and the pixel's single class channel (or road / off_road for the ground), else nothing.
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;
  const std::vector<bev::Camera<double>> rig = rig6(o.grid);
  const sim::Sensors s = make(rig, o);
  std::vector<bev::Box<double>> boxes;
  for (std::size_t i = 0; i < f->n_agents; ++i) {
    bev::Box<double> b = footprint(f->agents[i]);
    b.class_id = 1 + static_cast<std::int32_t>(f->agents[i].cls);
    boxes.push_back(b);
  }
  const std::size_t hw = s.shape().pixels_per_camera(), N = rig.size(), D = 41;
  std::vector<double> depth(N * hw);
  std::vector<std::int32_t> cls(N * hw);
  REQUIRE(bev::raycast<double>(o.grid, rig, boxes, depth, cls).is_ok());
  std::vector<float> logits(s.depth_logits_size()), features(s.features_size());
  REQUIRE(s.render(*f, logits, features).is_ok());
  std::size_t mismatches = 0, lifted = 0, agent_pixels = 0;
  for (std::size_t n = 0; n < N; ++n) {
    for (std::size_t p = 0; p < hw; ++p) {
      const double d = depth[n * hw + p], k = std::nearbyint(d - 4.0);
      const bool lift = std::isfinite(d) && k >= 0 && k < 41;
      lifted += lift ? 1 : 0;
      for (std::size_t b = 0; b < D; ++b) {
        const float want = !lift ? 0.0f : (static_cast<double>(b) == k ? 0.0f : sim::kOffBinLogit);
        mismatches += logits[(n * D + b) * hw + p] == want ? 0 : 1;
      }
      float total = 0;
      for (std::size_t c = 0; c < C; ++c) {
        if (c != static_cast<std::size_t>(sim::channel(sim::BevChannel::height))) total += features[(n * C + c) * hw + p];
      }
      const std::int32_t id = cls[n * hw + p];
      if (!lift) {
        mismatches += total == 0.0f ? 0 : 1;
      } else if (id == 0) {  // ground: road or off_road (+ lane_line)
        const float r = features[(n * C + 0) * hw + p], off = features[(n * C + 1) * hw + p];
        mismatches += r + off == 1.0f ? 0 : 1;
      } else {
        ++agent_pixels;
        const auto vc = static_cast<ObjectClass>(id - 1);
        mismatches += features[(n * C + static_cast<std::size_t>(sim::class_channel(vc))) * hw + p] == 1.0f ? 0 : 1;
        mismatches += total == 2.0f ? 0 : 1;  // its class channel and occupied
      }
    }
  }
  CHECK(lifted > 500);
  CHECK(agent_pixels > 20);
  CHECK(mismatches == 0);
}

TEST_CASE("sim sensors: the single front camera sees the agents ahead and only those") {
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;
  o.rasterise_map = false;
  const sim::Sensors s = make({sim::lss_front_camera(o.grid)}, o);
  const std::vector<float> grid = bev_of(s, *f);
  const Seen seen = seen_by(s, *f);
  CHECK(seen.agent_rays[0] > 0);  // the car 20 m ahead
  CHECK(seen.agent_rays[1] == 0);  // the truck behind
  check_round_trip(s, *f, grid, true);
}

TEST_CASE("sim sensors: the ground channels land where the road is") {
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;
  o.rasterise_map = false;
  const sim::Sensors s = make(rig6(o.grid), o);
  const bev::GridSpec& g = o.grid;
  const auto nx = static_cast<std::size_t>(g.nx()), ny = static_cast<std::size_t>(g.ny()), plane = nx * ny;
  const double bound = far_bound(s);
  const std::vector<float> lifted = bev_of(s, *f);
  // Lifted from the cameras: the same quantisation bound as the agents. The road is |y| <= 3.5 m
  // (the lanes run past the grid at both ends), the lane lines within 0.15 m of y = -3.5, 0, 3.5.
  std::size_t road = 0, off = 0, line = 0;
  for (std::size_t ix = 0; ix < nx; ++ix) {
    for (std::size_t iy = 0; iy < ny; ++iy) {
      const std::size_t c = ix * ny + iy;
      const double ay = std::fabs(cell_y(g, iy));
      const float vr = lifted[c], vo = lifted[plane + c], vl = lifted[2 * plane + c];
      if (vr > 1e-6f) {
        ++road;
        CHECK(ay <= kRoadHalf + bound);
      }
      if (vo > 1e-6f) {
        ++off;
        CHECK(ay >= kRoadHalf - bound);
      }
      if (vl > 1e-6f) {
        ++line;
        const double edge = std::min(std::fabs(ay - kRoadHalf), ay);
        CHECK(edge <= sim::kLaneLineHalfWidth + bound);
      }
    }
  }
  MESSAGE("lifted ground cells: road " << road << ", off road " << off << ", lane line " << line);
  CHECK(road > 0);
  CHECK(off > 0);
  CHECK(line > 0);

  // Rasterised in BEV: road = 1 exactly where the cell centre is in the strip, off_road elsewhere,
  // lane_line where the centre is within 0.15 m + half a cell of an edge (the cells the painted
  // line touches); never below the lifted values (max).
  o.rasterise_map = true;
  const sim::Sensors sr = make(rig6(o.grid), o);
  const std::vector<float> drawn = bev_of(sr, *f);
  std::size_t wrong = 0, lowered = 0;
  for (std::size_t ix = 0; ix < nx; ++ix) {
    for (std::size_t iy = 0; iy < ny; ++iy) {
      const std::size_t c = ix * ny + iy;
      const double ay = std::fabs(cell_y(g, iy));
      const bool in = ay <= kRoadHalf;
      const bool on_line = std::min(std::fabs(ay - kRoadHalf), ay) <= sim::kLaneLineHalfWidth + 0.5 * g.y.step;
      wrong += (drawn[c] >= 1.0f) != (in || lifted[c] >= 1.0f) ? 1 : 0;
      wrong += (drawn[plane + c] >= 1.0f) != (!in || lifted[plane + c] >= 1.0f) ? 1 : 0;
      wrong += (drawn[2 * plane + c] >= 1.0f) != (on_line || lifted[2 * plane + c] >= 1.0f) ? 1 : 0;
      for (std::size_t k = 0; k < 3; ++k) lowered += drawn[k * plane + c] < lifted[k * plane + c] ? 1 : 0;
      for (std::size_t k = 3; k < C; ++k) lowered += drawn[k * plane + c] != lifted[k * plane + c] ? 1 : 0;
    }
  }
  CHECK(wrong == 0);
  CHECK(lowered == 0);
}

TEST_CASE("sim sensors: depth noise and softness: deterministic by seed, Gaussian with the stated std") {
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;
  o.rasterise_map = false;
  const std::vector<bev::Camera<double>> rig = rig6(o.grid);
  auto render = [&](const sim::SensorOptions& opt, const sim::Frame& frame) {
    const sim::Sensors s = make(rig, opt);
    std::vector<float> logits(s.depth_logits_size()), features(s.features_size());
    const vdt::Status st = s.render(frame, logits, features);
    REQUIRE_MESSAGE(st.is_ok(), std::string(st.message()));
    return logits;
  };
  const std::vector<float> clean = render(o, *f);
  sim::SensorOptions noisy = o;
  noisy.depth_noise = 0.5;
  const std::vector<float> a = render(noisy, *f), b = render(noisy, *f);
  const std::size_t bytes = a.size() * sizeof(float);
  CHECK(std::memcmp(a.data(), b.data(), bytes) == 0);       // same seed, same bytes
  CHECK(std::memcmp(a.data(), clean.data(), bytes) != 0);   // noise changes the logits
  sim::Frame other = *f;
  other.seed = f->seed + 1;
  CHECK(std::memcmp(render(noisy, other).data(), a.data(), bytes) != 0);
  other = *f;
  other.keyframe = f->keyframe + 1;
  CHECK(std::memcmp(render(noisy, other).data(), a.data(), bytes) != 0);

  // Softened logits -((k - q) / s)^2 / 2 give q back exactly: l[k+1] - l[k] = (q - k - 1/2) / s^2.
  // Their argmax is the one-hot bin, and q_noisy - q_clean over the pixels lifted in both must be
  // the noise: mean 0 and std 0.5 m / 1 m per bin, within 4 standard errors of n samples (std
  // error of the mean 0.5 / sqrt(n), of the std 0.5 / sqrt(2 n)).
  sim::SensorOptions soft = o;
  soft.depth_softness = 1.0;
  const std::vector<float> sc = render(soft, *f);
  soft.depth_noise = 0.5;
  const std::vector<float> sn = render(soft, *f);
  const sim::Sensors s = make(rig, o);
  const std::size_t hw = s.shape().pixels_per_camera(), D = static_cast<std::size_t>(s.shape().depth_bins);
  auto q_of = [&](const std::vector<float>& l, std::size_t n, std::size_t p, std::size_t& argmax) {
    argmax = 0;
    for (std::size_t k = 1; k < D; ++k) {
      if (l[(n * D + k) * hw + p] > l[(n * D + argmax) * hw + p]) argmax = k;
    }
    const std::size_t k0 = argmax + 1 < D ? argmax : argmax - 1;
    return static_cast<double>(k0) + 0.5 +
           (static_cast<double>(l[(n * D + k0 + 1) * hw + p]) - static_cast<double>(l[(n * D + k0) * hw + p]));
  };
  double sum = 0, sum2 = 0;
  int count = 0, argmax_mismatch = 0;
  for (std::size_t n = 0; n < rig.size(); ++n) {
    for (std::size_t p = 0; p < hw; ++p) {
      bool lifted_clean = false;
      std::size_t one_hot = 0;
      for (std::size_t k = 0; k < D; ++k) {
        if (clean[(n * D + k) * hw + p] == 0.0f && clean[(n * D + (k + 1) % D) * hw + p] == sim::kOffBinLogit) {
          lifted_clean = true;
          one_hot = k;
        }
      }
      std::size_t am_c = 0, am_n = 0;
      const double qc = q_of(sc, n, p, am_c), qn = q_of(sn, n, p, am_n);
      if (!lifted_clean) continue;
      argmax_mismatch += am_c == one_hot ? 0 : 1;
      bool lifted_noisy = false;
      for (std::size_t k = 0; k < D; ++k) lifted_noisy = lifted_noisy || sn[(n * D + k) * hw + p] != 0.0f;
      if (!lifted_noisy) continue;
      const double e = (qn - qc) * o.grid.d.step;
      sum += e;
      sum2 += e * e;
      ++count;
    }
  }
  CHECK(argmax_mismatch == 0);
  REQUIRE(count > 200);
  const double mean = sum / count, sd = std::sqrt(sum2 / count - mean * mean);
  MESSAGE("depth noise over " << count << " pixels: mean " << mean << " m, std " << sd << " m");
  CHECK(std::fabs(mean) < 4 * 0.5 / std::sqrt(count));
  CHECK(std::fabs(sd - 0.5) < 4 * 0.5 / std::sqrt(2.0 * count));
}

TEST_CASE("sim sensors: bad input gets a Status naming it; a frame allocates nothing") {
  const std::unique_ptr<sim::Frame> f = scene_frame();
  sim::SensorOptions o;
  const std::vector<bev::Camera<double>> rig = rig6(o.grid);
  const sim::Sensors s = make(rig, o);
  std::vector<float> logits(s.depth_logits_size()), features(s.features_size()), grid(s.bev_size()),
      scratch(s.workspace_size());
  vdt::Workspace<float> ws(scratch);
  const vdt::testing::AllocationCounts counts = vdt::testing::count_allocations([&] {
    CHECK(s.render(*f, logits, features).is_ok());
    CHECK(s.bev(*f, grid, ws).is_ok());
  });
  CHECK(counts.total() == 0);
  CHECK(ws.high_water() <= s.workspace_size());

  const auto msg = [](const vdt::Status& st) { return std::string(st.message()); };
  auto expect = [&](const vdt::Status& st, vdt::Errc code, const char* text) {
    CAPTURE(msg(st));
    CHECK(st.code() == code);
    CHECK(msg(st).find(text) != std::string::npos);
  };
  sim::Frame bad = *f;
  bad.agents[1].x = std::nan("");
  expect(s.bev(bad, grid, ws), vdt::Errc::not_finite, "frame.agents[1] (id 11): x is nan");
  bad = *f;
  bad.agents[2].width = 0;
  expect(s.render(bad, logits, features), vdt::Errc::invalid_argument, "frame.agents[2] (id 12): width is 0 m");
  bad = *f;
  bad.agents[0].cls = static_cast<ObjectClass>(200);
  expect(s.render(bad, logits, features), vdt::Errc::invalid_argument, "class 200 is not a vlm::ObjectClass");
  bad = *f;
  bad.n_agents = sim::kMaxAgents + 1;
  expect(s.render(bad, logits, features), vdt::Errc::out_of_range, "frame.n_agents is 33");
  bad = *f;
  bad.road.lanes[1].width = -1;
  expect(s.bev(bad, grid, ws), vdt::Errc::invalid_argument, "frame.road.lanes[1].width is -1");
  bad = *f;
  bad.road.lanes[0].y[4] = std::numeric_limits<double>::infinity();
  expect(s.render(bad, logits, features), vdt::Errc::not_finite, "frame.road.lanes[0] point 4");
  // Buffers of the wrong size.
  std::vector<float> short_logits(logits.size() - 1), long_features(features.size() + 1), small_grid(grid.size() / 2);
  expect(s.render(*f, short_logits, features), vdt::Errc::shape_mismatch, "depth_logits has 43295 elements");
  expect(s.render(*f, logits, long_features), vdt::Errc::shape_mismatch, "features_nchw has 8449 elements");
  expect(s.bev(*f, small_grid, ws), vdt::Errc::shape_mismatch, "grid has 160000 elements");
  expect(s.lift_splat(logits, features, small_grid, ws), vdt::Errc::shape_mismatch, "grid has 160000");
  std::vector<float> tiny(64);
  vdt::Workspace<float> small_ws(tiny);
  expect(s.bev(*f, grid, small_ws), vdt::Errc::capacity_exceeded, "sensors depth_logits");
  logits[5] = std::nanf("");
  expect(s.lift_splat(logits, features, grid, ws), vdt::Errc::not_finite, "depth_logits: camera 0, bin 0, pixel (0, 5)");
  // Options and rigs.
  sim::SensorOptions bo = o;
  bo.depth_softness = -1;
  expect(sim::Sensors::create(rig, bo).status(), vdt::Errc::invalid_argument, "options.depth_softness is -1");
  bo = o;
  bo.depth_noise = std::nan("");
  expect(sim::Sensors::create(rig, bo).status(), vdt::Errc::not_finite, "options.depth_noise is nan");
  bo = o;
  bo.grid.d.step = 0;
  expect(sim::Sensors::create(rig, bo).status(), vdt::Errc::invalid_argument, "options.grid: dbound: step 0");
  expect(sim::Sensors::create({}, o).status(), vdt::Errc::invalid_argument, "rig: no cameras");
  std::vector<bev::Camera<double>> bad_rig = rig;
  bad_rig[3].trans.y() = std::nan("");
  expect(sim::Sensors::create(bad_rig, o).status(), vdt::Errc::not_finite, "camera 3: trans[1] is nan");
  std::vector<bev::Camera<double>> big(sim::kMaxCameras + 1, rig[0]);
  expect(sim::Sensors::create(big, o).status(), vdt::Errc::capacity_exceeded, "13 cameras, at most kMaxCameras = 12");
}

TEST_CASE("sim sensors: future_occupancy is eval::rasterize of future_boxes and marks the agents") {
  std::unique_ptr<sim::Frame> f = scene_frame();
  f->future_valid[5] = 0;  // past the episode's end: no ground truth, an empty step
  const eval::GridSpec g;  // 200 x 200 at 0.5 m
  std::array<eval::AgentBox<double>, sim::kMaxFutureBoxes> boxes;
  const std::size_t count = sim::future_boxes(*f, boxes);
  CHECK(count == 5 * f->n_agents);
  CHECK(boxes[f->n_agents + 2].step == 1);
  CHECK(boxes[f->n_agents + 2].cls == eval::BoxClass::pedestrian);
  CHECK(boxes[f->n_agents + 2].box.x == f->agents_future[1][2].x);
  std::array<eval::AgentBox<double>, 3> few;
  CHECK(sim::future_boxes(*f, few) == count);  // the total, whatever fits
  CHECK(few[2].box.width == boxes[2].box.width);

  for (eval::OccupancyClasses classes : {eval::OccupancyClasses::vehicles, eval::OccupancyClasses::vehicles_and_pedestrians}) {
    std::vector<std::uint8_t> occ(sim::kFutureSteps * g.cells()), ref(occ.size());
    REQUIRE(sim::future_occupancy(*f, g, classes, occ).is_ok());
    REQUIRE(eval::rasterize<double>(vdt::Span<const eval::AgentBox<double>>(boxes.data(), count), classes, g,
                                    eval::RasterRule::cell_centre, eval::OccupancyMap{ref.data(), sim::kFutureSteps, g.size})
                .is_ok());
    CHECK(std::memcmp(occ.data(), ref.data(), occ.size()) == 0);
    // Each drawn agent's centre cell at each valid step, computed here from its position.
    for (int t = 0; t < sim::kFutureSteps; ++t) {
      std::size_t marked = 0;
      for (std::size_t c = 0; c < g.cells(); ++c) marked += occ[static_cast<std::size_t>(t) * g.cells() + c];
      if (t == 5) {
        CHECK(marked == 0);
        continue;
      }
      for (std::size_t a = 0; a < f->n_agents; ++a) {
        const sim::Agent& ag = f->agents_future[static_cast<std::size_t>(t)][a];
        const auto i = static_cast<std::size_t>(std::floor((ag.x - g.min) / g.resolution));
        const auto j = static_cast<std::size_t>(std::floor((ag.y - g.min) / g.resolution));
        const bool drawn = eval::class_selected(sim::box_class(ag.cls), classes);
        CAPTURE(a);
        CHECK(occ[(static_cast<std::size_t>(t) * 200 + i) * 200 + j] == (drawn ? 1 : 0));
      }
    }
  }
  std::vector<std::uint8_t> occ(sim::kFutureSteps * g.cells());
  const auto msg = [](const vdt::Status& st) { return std::string(st.message()); };
  std::vector<std::uint8_t> short_occ(occ.size() - 1);
  CHECK(msg(sim::future_occupancy(*f, g, eval::OccupancyClasses::vehicles, short_occ)).find("occupancy (kFutureSteps") !=
        std::string::npos);
  f->agents_future[2][4].width = 0;
  CHECK(msg(sim::future_occupancy(*f, g, eval::OccupancyClasses::vehicles, occ))
            .find("frame.agents_future[2][4] (id 14): width is 0 m") != std::string::npos);
  f->agents_future[2][4].width = 0.6;
  f->agents_future[5][4].x = std::nan("");  // an invalid step is not looked at
  CHECK(sim::future_occupancy(*f, g, eval::OccupancyClasses::vehicles, occ).is_ok());
  eval::GridSpec bg = g;
  bg.resolution = 0;
  CHECK(msg(sim::future_occupancy(*f, bg, eval::OccupancyClasses::vehicles, occ)).find("grid.resolution") !=
        std::string::npos);
}

TEST_CASE("sim sensors: World frames round-trip too (agents where they are, road where it is)") {
  // Frames of the world helper's scenarios (sim/world.hpp) at keyframe 0 and after two expert
  // steps: the bound-based assertions of the round trip, and every lifted road / off-road cell
  // within the bound of the drivable area / of its outside (sim::distance_to_lane, road.hpp).
  sim::SensorOptions o;
  o.rasterise_map = false;  // the ground channels as the cameras lift them
  const sim::Sensors s = make(rig6(o.grid), o);
  const bev::GridSpec& g = o.grid;
  const double bound = far_bound(s);
  const auto nx = static_cast<std::size_t>(g.nx()), ny = static_cast<std::size_t>(g.ny()), plane = nx * ny;
  auto world = std::make_unique<sim::World>();
  int seen_total = 0;
  for (sim::Scenario sc : {sim::Scenario::cruise, sim::Scenario::brake_for_obstacle, sim::Scenario::turn_left,
                           sim::Scenario::lane_change_left}) {
    CAPTURE(sim::scenario_names[static_cast<std::size_t>(sc)]);
    sim::WorldOptions wo;
    wo.scenario = sc;
    wo.seed = 5;
    REQUIRE(sim::World::create(wo, *world).is_ok());
    for (int step = 0; step < 2; ++step) {
      if (step == 1) {
        REQUIRE(world->step_expert().is_ok());
        REQUIRE(world->step_expert().is_ok());
      }
      const sim::Frame& f = world->frame();
      CAPTURE(f.keyframe);
      const std::vector<float> grid = bev_of(s, f);
      seen_total += check_round_trip(s, f, grid, false);
      std::size_t misplaced = 0, road_cells = 0;
      for (std::size_t ix = 0; ix < nx; ++ix) {
        for (std::size_t iy = 0; iy < ny; ++iy) {
          const std::size_t c = ix * ny + iy;
          const bool road = grid[c] > 1e-6f, off = grid[plane + c] > 1e-6f;
          if (!road && !off) continue;
          road_cells += road ? 1 : 0;
          // The signed margin of the cell centre into the drivable area (> 0 inside a strip).
          double margin = -std::numeric_limits<double>::infinity();
          for (std::size_t l = 0; l < f.road.n_lanes; ++l) {
            const sim::Lane& lane = f.road.lanes[l];
            margin = std::max(margin, lane.width / 2 - sim::distance_to_lane(lane, cell_x(g, ix), cell_y(g, iy)));
          }
          misplaced += road && margin < -bound ? 1 : 0;
          misplaced += off && margin > bound ? 1 : 0;
        }
      }
      CHECK(road_cells > 0);
      CHECK(misplaced == 0);
    }
  }
  MESSAGE("agents seen over the World frames: " << seen_total);
  CHECK(seen_total > 0);
}
