// vdt/sim/sensors.hpp - the synthetic cameras of the sim world and their BEV grid (docs/sim_sensors.md).
//
// A Frame's agents (as boxes) and its ground plane are ray-cast into every camera of a rig at
// exactly the pixels of LSS's frustum (bev/raycast.hpp: one ray per feature pixel, fH x fW of the
// grid). Each pixel's true depth (LSS's d, the camera z) becomes D depth logits over the grid's
// dbound bins - one-hot, or a Gaussian over the bins, optionally after per-pixel depth noise - and
// the surface it hits becomes kBevChannels semantic features (the channel list below). Then the
// library's lift-splat (bev::depth_softmax, bev::SplatPlan) turns them into the BEV grid
// (C, X, Y) in LSS's layout, the tensor the paper caches for training (§III-A). Optionally the
// drivable area and the lane lines are also rasterised straight into the BEV grid.
//
//   render(frame)      -> depth_logits (N, D, fH, fW), features_nchw (N, C, fH, fW)
//   lift_splat(...)    -> grid (nz * C, nx, ny): softmax over D, LSS's voxel pooling sums
//   rasterise_map(...) -> channels road, off_road, lane_line max'ed with the map drawn in BEV
//   bev(frame)         =  the three in a row, scratch from the caller's Workspace
//
// Sensors::create() checks the rig, computes LSS's geometry and voxel cells of the calibration
// once and builds the splat plan and the per-pixel rays in storage the Sensors owns: the only
// allocation (new (std::nothrow), as planner::Pipeline does; a failure is a Status). Every other
// call is allocation-free and noexcept, and bad input is a Status naming the field.
//
// Depth noise is vdt::PhiloxStream(frame.seed, kSensorNoiseStream = 3), seeked to the frame's
// keyframe, one standard normal per pixel in (camera, row, column) order, so the same Frame gives
// the same bytes.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <string_view>
#include <utility>

#include <Eigen/Core>

#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/bev/raycast.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/bev/splat_plan.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/random.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/occupancy.hpp"
#include "vdt/sim/road.hpp"
#include "vdt/sim/scene.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::sim {

// ---- the BEV channels ----
// Per pixel one feature vector, lifted with the pixel's depth distribution, so a BEV cell holds
// the summed depth mass of the rays landing in it per channel (LSS's sum pooling):
//   0 road          the ray hit the ground inside a lane strip (drivable area)
//   1 off_road      the ray hit the ground outside every lane strip
//   2 lane_line     the ground hit lies within kLaneLineHalfWidth of a lane edge (also road or off_road)
//   3 vehicle       an agent of eval::BoxClass::vehicle (nuScenes vehicle.*)
//   4 pedestrian    an agent of BoxClass::pedestrian (human.*)
//   5 other_object  an agent of BoxClass::other (barrier, traffic cone: movable_object.*)
//   6 height        on agent hits: the hit point's z / kHeightScale (so height / occupied is the
//                   mean hit height over 2 m)
//   7 occupied      any agent hit (3 + 4 + 5)
// Rays that hit nothing (the sky) or whose depth is outside the bins carry zero features.
inline constexpr int kBevChannels = 8;
enum class BevChannel : int { road, off_road, lane_line, vehicle, pedestrian, other_object, height, occupied };
inline constexpr const char* bev_channel_names[kBevChannels] = {"road",         "off_road", "lane_line", "vehicle",
                                                                "pedestrian",   "other_object", "height", "occupied"};
constexpr int channel(BevChannel c) noexcept { return static_cast<int>(c); }

inline constexpr double kLaneLineHalfWidth = 0.15;  // a painted line ~0.3 m wide, centred on the lane edge
inline constexpr double kHeightScale = 2.0;         // metres: channel `height` = hit z / 2 m
inline constexpr std::size_t kMaxCameras = 12;      // two frames of the nuScenes rig
inline constexpr std::uint64_t kSensorNoiseStream = 3;  // docs/sim.md's stream ids: sensors noise 3
// The logit of every bin but the true one in a one-hot depth: exp(-100) is below float's normal
// range (Eigen's float exp returns ~1e-38 there), so softmax gives 1 to the true bin and < 1e-37 to
// the others.
inline constexpr float kOffBinLogit = -100.0f;
// AgentBoxes of one Frame's future: every agent at every step.
inline constexpr std::size_t kMaxFutureBoxes = static_cast<std::size_t>(kFutureSteps) * kMaxAgents;

// The raycast class of an agent: 1 + its vlm::ObjectClass (0 is the ground), as the world uses.
constexpr std::int32_t raycast_class_id(vlm::ObjectClass c) noexcept { return 1 + static_cast<std::int32_t>(c); }

// vlm class -> eval::BoxClass, by nuScenes' category tree: vehicle.* (car, truck, bus, trailer,
// construction vehicle, and the two-wheelers motorcycle and bicycle, which nuScenes files under
// vehicle.*) -> vehicle; human.* (pedestrian) -> pedestrian; movable_object.* (barrier, traffic
// cone) and anything else -> other.
constexpr eval::BoxClass box_class(vlm::ObjectClass c) noexcept {
  switch (c) {
    case vlm::ObjectClass::car:
    case vlm::ObjectClass::truck:
    case vlm::ObjectClass::construction_vehicle:
    case vlm::ObjectClass::bus:
    case vlm::ObjectClass::trailer:
    case vlm::ObjectClass::motorcycle:
    case vlm::ObjectClass::bicycle: return eval::BoxClass::vehicle;
    case vlm::ObjectClass::pedestrian: return eval::BoxClass::pedestrian;
    default: return eval::BoxClass::other;
  }
}

// The BEV class channel (vehicle, pedestrian or other_object) of a vlm class.
constexpr int class_channel(vlm::ObjectClass c) noexcept {
  switch (box_class(c)) {
    case eval::BoxClass::vehicle: return channel(BevChannel::vehicle);
    case eval::BoxClass::pedestrian: return channel(BevChannel::pedestrian);
    default: return channel(BevChannel::other_object);
  }
}

struct SensorOptions {
  bev::GridSpec grid{};        // LSS default: 200 x 200 x 1 at 0.5 m, D = 41 (4 .. 44 m), 8 x 22 features
  double depth_softness = 0;   // 0: one-hot depth logits; > 0: a Gaussian over the bins, std in bins
  double depth_noise = 0;      // std of the per-pixel depth noise, metres of camera z
  bool rasterise_map = true;   // road, off_road and lane_line also drawn in BEV (max with the lifted values)
};

// invalid_argument / not_finite naming the bad field ("options.grid: dbound: ...",
// "options.depth_softness is -1, expected >= 0").
inline Status check(const SensorOptions& o) noexcept {
  const Status g = o.grid.check();
  if (!g.is_ok()) return Status(g.code(), "options.grid: ", std::string_view(g.message(), g.message_size()));
  if (!std::isfinite(o.depth_softness) || !(o.depth_softness >= 0)) {
    return Status(std::isfinite(o.depth_softness) ? Errc::invalid_argument : Errc::not_finite,
                  "options.depth_softness is ", o.depth_softness, " bins, expected a finite value >= 0");
  }
  if (!std::isfinite(o.depth_noise) || !(o.depth_noise >= 0)) {
    return Status(std::isfinite(o.depth_noise) ? Errc::invalid_argument : Errc::not_finite,
                  "options.depth_noise is ", o.depth_noise, " m, expected a finite value >= 0");
  }
  return {};
}

// The nuScenes 6-camera rig (bev::nuscenes_rig, LSS's order) with LSS's test-time augmentation
// from the raw 900 x 1600 images to the grid's final_dim (bev::lss_test_augmentation), and its
// CAM_FRONT alone (the paper's single-camera mode).
inline std::array<bev::Camera<double>, 6> lss_rig(const bev::GridSpec& grid) noexcept {
  std::array<bev::Camera<double>, 6> cams = bev::nuscenes_rig<double>();
  for (bev::Camera<double>& c : cams) bev::lss_test_augmentation(c, 900, 1600, grid.final_h, grid.final_w);
  return cams;
}
inline bev::Camera<double> lss_front_camera(const bev::GridSpec& grid) noexcept {
  return lss_rig(grid)[static_cast<std::size_t>(bev::NuscenesCamera::front)];
}

namespace detail {

// Distance from (x, y) to the segment a-b (a point when a == b).
inline double segment_distance(double ax, double ay, double bx, double by, double x, double y) noexcept {
  const double dx = bx - ax, dy = by - ay, l2 = dx * dx + dy * dy;
  double t = l2 > 0 ? ((x - ax) * dx + (y - ay) * dy) / l2 : 0.0;
  t = t < 0 ? 0.0 : (t > 1 ? 1.0 : t);
  const double px = ax + t * dx - x, py = ay + t * dy - y;
  return std::sqrt(px * px + py * py);
}

// What the ground at (x, y) is: inside a lane strip (drivable: road.hpp's on_drivable, centreline
// distance <= width / 2, round ends), and near a lane edge (lane line).
struct GroundKind {
  bool drivable = false, lane_line = false;
};
// Each lane's bounding box grown by width / 2 + kLaneLineHalfWidth: a point outside it is neither
// in the strip nor on its lines, so ground_kind skips the lane (empty for a lane without points).
struct LaneBounds {
  std::array<double, kMaxLanes> x0{}, x1{}, y0{}, y1{};
};
inline LaneBounds lane_bounds(const RoadMap& road) noexcept {
  LaneBounds b;
  for (std::size_t l = 0; l < road.n_lanes; ++l) {
    const Lane& lane = road.lanes[l];
    const double r = lane.width / 2 + kLaneLineHalfWidth;
    double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
    for (std::size_t k = 0; k < lane.n; ++k) {
      x0 = std::fmin(x0, lane.x[k]);
      x1 = std::fmax(x1, lane.x[k]);
      y0 = std::fmin(y0, lane.y[k]);
      y1 = std::fmax(y1, lane.y[k]);
    }
    b.x0[l] = x0 - r;
    b.x1[l] = x1 + r;
    b.y0[l] = y0 - r;
    b.y1[l] = y1 + r;
  }
  return b;
}
inline GroundKind ground_kind(const RoadMap& road, const LaneBounds& bounds, double x, double y) noexcept {
  GroundKind g;
  for (std::size_t l = 0; l < road.n_lanes; ++l) {
    if (!(x >= bounds.x0[l] && x <= bounds.x1[l] && y >= bounds.y0[l] && y <= bounds.y1[l])) continue;
    const Lane& lane = road.lanes[l];
    const double d = distance_to_lane(lane, x, y), h = lane.width / 2;
    g.drivable = g.drivable || d <= h;
    g.lane_line = g.lane_line || std::fabs(d - h) <= kLaneLineHalfWidth;
  }
  return g;
}

inline Status check_road(const RoadMap& road, const char* where) noexcept {
  if (road.n_lanes > kMaxLanes) {
    return Status(Errc::out_of_range, where, ".n_lanes is ", road.n_lanes, ", at most kMaxLanes = ", kMaxLanes);
  }
  for (std::size_t l = 0; l < road.n_lanes; ++l) {
    const Lane& lane = road.lanes[l];
    if (lane.n > kMaxLanePoints) {
      return Status(Errc::out_of_range, where, ".lanes[", l, "].n is ", lane.n, ", at most kMaxLanePoints = ",
                    kMaxLanePoints);
    }
    if (!std::isfinite(lane.width) || !(lane.width > 0)) {
      return Status(std::isfinite(lane.width) ? Errc::invalid_argument : Errc::not_finite, where, ".lanes[", l,
                    "].width is ", lane.width, " m, expected a finite value > 0");
    }
    for (std::size_t k = 0; k < lane.n; ++k) {
      if (std::isfinite(lane.x[k]) && std::isfinite(lane.y[k])) continue;
      return Status(Errc::not_finite, where, ".lanes[", l, "] point ", k, " is (", lane.x[k], ", ", lane.y[k],
                    "), expected finite");
    }
  }
  return {};
}

// One agent fit for ray casting and rasterising: finite fields, positive extents, a vlm class.
inline Status check_agent(const Agent& a, const char* where, std::size_t t, std::size_t i, bool future) noexcept {
  const double fields[7] = {a.x, a.y, a.z, a.length, a.width, a.height, a.yaw};
  const char* names[7] = {"x", "y", "z", "length", "width", "height", "yaw"};
  auto name = [&](Errc code, auto&&... rest) {
    if (future) return Status(code, where, "[", t, "][", i, "] (id ", a.id, "): ", rest...);
    return Status(code, where, "[", i, "] (id ", a.id, "): ", rest...);
  };
  for (int f = 0; f < 7; ++f) {
    if (!std::isfinite(fields[f])) return name(Errc::not_finite, names[f], " is ", fields[f], ", expected finite");
  }
  for (int f = 3; f < 6; ++f) {
    if (!(fields[f] > 0)) return name(Errc::invalid_argument, names[f], " is ", fields[f], " m, expected > 0");
  }
  if (static_cast<std::size_t>(a.cls) >= vlm::num_classes) {
    return name(Errc::invalid_argument, "class ", static_cast<unsigned>(a.cls), " is not a vlm::ObjectClass");
  }
  return {};
}

inline Status check_agents(const Frame& f) noexcept {
  if (f.n_agents > kMaxAgents) {
    return Status(Errc::out_of_range, "frame.n_agents is ", f.n_agents, ", at most kMaxAgents = ", kMaxAgents);
  }
  for (std::size_t i = 0; i < f.n_agents; ++i) VDT_TRY(check_agent(f.agents[i], "frame.agents", 0, i, false));
  return {};
}

// The agent as the ray caster's box, class raycast_class_id(cls).
inline bev::Box<double> agent_box(const Agent& a) noexcept {
  bev::Box<double> b;
  b.center = Eigen::Vector3d(a.x, a.y, a.z);
  b.size = Eigen::Vector3d(a.length, a.width, a.height);
  b.yaw = a.yaw;
  b.class_id = raycast_class_id(a.cls);
  return b;
}

}  // namespace detail

class Sensors {
 public:
  using Camera = bev::Camera<double>;

  Sensors(Sensors&&) noexcept = default;
  Sensors& operator=(Sensors&&) noexcept = default;
  Sensors(const Sensors&) = delete;
  Sensors& operator=(const Sensors&) = delete;
  ~Sensors() = default;

  // The sensors of `rig` (1 .. kMaxCameras cameras meeting LSS's assumptions: finite, invertible
  // K and post_rot, an image-plane augmentation; e.g. lss_rig(grid) or {lss_front_camera(grid)})
  // on options.grid. Builds the per-pixel rays (bev::pixel_ray), LSS's geometry, the voxel cells
  // (floor) and the splat plan (lss layout) once: the only allocation. Errors name the option or
  // the camera ("camera 3: trans[1] is nan").
  static Expected<Sensors> create(Span<const Camera> rig, const SensorOptions& options = {}) noexcept {
    VDT_TRY(check(options));
    if (rig.empty()) return Status(Errc::invalid_argument, "rig: no cameras");
    if (rig.size() > kMaxCameras) {
      return Status(Errc::capacity_exceeded, "rig: ", rig.size(), " cameras, at most kMaxCameras = ", kMaxCameras);
    }
    for (std::size_t n = 0; n < rig.size(); ++n) VDT_TRY(bev::detail::check_lss_camera(rig[n], n));
    const bev::GridSpec& g = options.grid;
    const bev::SplatShape s = shape(g, rig.size());
    VDT_TRY(s.check());
    const std::size_t points = s.points(), storage = bev::SplatPlan::storage_size(s), rays = 3 * s.pixels();
    // s.check() bounds points (and so pixels) by 2^31: the products fit size_t.
    std::unique_ptr<double[]> xyz(new (std::nothrow) double[3 * points]);
    std::unique_ptr<std::int32_t[]> cells(new (std::nothrow) std::int32_t[points]);
    std::unique_ptr<std::int32_t[]> plan_storage(new (std::nothrow) std::int32_t[storage]);
    std::unique_ptr<double[]> ray_storage(new (std::nothrow) double[rays]);
    if (!xyz || !cells || !plan_storage || !ray_storage) {
      return Status(Errc::capacity_exceeded, "out of memory for the splat plan of ", points, " frustum points");
    }
    VDT_TRY(bev::get_geometry(g, rig, Span<double>(xyz.get(), 3 * points)));
    VDT_TRY(bev::voxel_cells(g, bev::Voxelize::floor, Span<const double>(xyz.get(), 3 * points),
                             Span<std::int32_t>(cells.get(), points)));
    Sensors out(options, rig);
    VDT_TRY(bev::SplatPlan::build(s, bev::BevLayout::lss, Span<const std::int32_t>(cells.get(), points),
                                  Span<std::int32_t>(plan_storage.get(), storage), out.plan_));
    const int fh = g.feature_h(), fw = g.feature_w();
    std::size_t k = 0;
    for (std::size_t n = 0; n < rig.size(); ++n) {
      for (int i = 0; i < fh; ++i) {
        for (int j = 0; j < fw; ++j, k += 3) {
          const Eigen::Vector3d r = bev::pixel_ray(g, rig[n], i, j);
          ray_storage[k] = r.x();
          ray_storage[k + 1] = r.y();
          ray_storage[k + 2] = r.z();
        }
      }
    }
    out.plan_storage_ = std::move(plan_storage);  // the buffer moves, the plan's pointers stay valid
    out.rays_ = std::move(ray_storage);
    return Expected<Sensors>(std::move(out));
  }

  // ---- sizes (constexpr, so callers size their buffers statically) ----
  static constexpr bev::SplatShape shape(const bev::GridSpec& g, std::size_t cameras) noexcept {
    return bev::splat_shape(g, cameras > kMaxCameras ? 0 : static_cast<int>(cameras), kBevChannels);
  }
  // depth_logits (N, D, fH, fW), features_nchw (N, C, fH, fW), the grid (nz * C, nx, ny).
  static constexpr std::size_t depth_logits_size(const bev::GridSpec& g, std::size_t cameras) noexcept {
    return shape(g, cameras).points();
  }
  static constexpr std::size_t features_size(const bev::GridSpec& g, std::size_t cameras) noexcept {
    return shape(g, cameras).feature_size();
  }
  static constexpr std::size_t bev_size(const bev::GridSpec& g) noexcept { return shape(g, 1).bev_size(); }
  // Scalars of Workspace<float> lift_splat(), rasterise_map() and bev() take (bev() the most).
  static constexpr std::size_t lift_splat_workspace_size(const bev::GridSpec& g, std::size_t cameras) noexcept {
    return workspace_sum(workspace_slack<float>(), bev::lift_splat_scratch<float>(shape(g, cameras)));
  }
  static constexpr std::size_t raster_workspace_size(const bev::GridSpec& g) noexcept {
    return workspace_sum(workspace_slack<float>(), raster_scratch(shape(g, 1)));
  }
  static constexpr std::size_t workspace_size(const bev::GridSpec& g, std::size_t cameras) noexcept {
    const bev::SplatShape s = shape(g, cameras);
    return workspace_sum(workspace_slack<float>(), aligned_count<float>(s.points()),
                         aligned_count<float>(s.feature_size()), workspace_max(bev::lift_splat_scratch<float>(s), raster_scratch(s)));
  }
  std::size_t depth_logits_size() const noexcept { return plan_.shape().points(); }
  std::size_t features_size() const noexcept { return plan_.shape().feature_size(); }
  std::size_t bev_size() const noexcept { return plan_.shape().bev_size(); }
  std::size_t workspace_size() const noexcept { return workspace_size(options_.grid, n_cameras_); }

  // ---- the stages ----
  // The cameras' view of `frame`: depth_logits (N, D, fH, fW) and features_nchw (N, C, fH, fW),
  // both exactly sized. Per pixel: the nearest hit of the agents' boxes and the ground z = 0
  // (bev::cast_ray along the frustum's ray); its depth d (+ depth_noise * a normal) at q = (d -
  // dbound.lower) / dbound.step bins; when the nearest bin round(q) is in [0, D) the pixel is
  // lifted: logits 0 at round(q) and kOffBinLogit elsewhere (depth_softness 0), or
  // -((k - q) / depth_softness)^2 / 2 for bin k, and the features of the surface hit (at the
  // true hit point). Otherwise (sky, too near, too far) logits 0 and features 0.
  Status render(const Frame& frame, Span<float> depth_logits, Span<float> features_nchw) const noexcept {
    VDT_TRY(check_size(depth_logits.size(), depth_logits_size(), "depth_logits", "the rig's (N, D, fH, fW)"));
    VDT_TRY(check_size(features_nchw.size(), features_size(), "features_nchw", "the rig's (N, C, fH, fW)"));
    VDT_TRY(detail::check_agents(frame));
    VDT_TRY(detail::check_road(frame.road, "frame.road"));
    std::array<bev::Box<double>, kMaxAgents> boxes;
    for (std::size_t i = 0; i < frame.n_agents; ++i) boxes[i] = detail::agent_box(frame.agents[i]);
    const Span<const bev::Box<double>> scene(boxes.data(), frame.n_agents);
    const detail::LaneBounds lanes = detail::lane_bounds(frame.road);

    const bev::SplatShape& s = plan_.shape();
    const std::size_t hw = s.pixels_per_camera(), D = static_cast<std::size_t>(s.depth_bins);
    const auto C = static_cast<std::size_t>(kBevChannels);
    const bev::Bound& db = options_.grid.d;
    const bool noisy = options_.depth_noise > 0, soft = options_.depth_softness > 0;
    PhiloxStream noise(frame.seed, kSensorNoiseStream);
    // Each keyframe its own 2^32-word range: at most 2^31 pixels (SplatShape::check), 2 words each.
    if (noisy) noise.seek(static_cast<std::uint64_t>(static_cast<std::uint32_t>(frame.keyframe)) << 32);
    std::memset(static_cast<void*>(features_nchw.data()), 0, features_nchw.size() * sizeof(float));
    for (std::size_t n = 0; n < n_cameras_; ++n) {
      const Camera& cam = cams_[n];
      float* logits = depth_logits.data() + n * D * hw;
      float* feat = features_nchw.data() + n * C * hw;
      for (std::size_t p = 0; p < hw; ++p) {
        const double* r = rays_.get() + 3 * (n * hw + p);
        const Eigen::Vector3d ray(r[0], r[1], r[2]);
        const bev::RayHit<double> hit = bev::cast_ray<double>(cam.trans, ray, scene, true);
        const double z = noisy ? noise.normal<double>() : 0.0;
        const double d = hit.depth + options_.depth_noise * z;
        const double q = (d - db.lower) / db.step, k = std::nearbyint(q);
        const bool lifted = std::isfinite(hit.depth) && k >= 0 && k < static_cast<double>(D);
        for (std::size_t b = 0; b < D; ++b) {
          float v = 0.0f;
          if (lifted && soft) {
            const double u = (static_cast<double>(b) - q) / options_.depth_softness;
            v = static_cast<float>(-0.5 * u * u);
          } else if (lifted) {
            v = static_cast<double>(b) == k ? 0.0f : kOffBinLogit;
          }
          logits[b * hw + p] = v;
        }
        if (!lifted) continue;
        const Eigen::Vector3d at = cam.trans + hit.depth * ray;  // the true hit point
        if (hit.class_id == 0) {
          const detail::GroundKind g = detail::ground_kind(frame.road, lanes, at.x(), at.y());
          feat[static_cast<std::size_t>(channel(g.drivable ? BevChannel::road : BevChannel::off_road)) * hw + p] = 1.0f;
          if (g.lane_line) feat[static_cast<std::size_t>(channel(BevChannel::lane_line)) * hw + p] = 1.0f;
        } else {
          const auto cls = static_cast<vlm::ObjectClass>(hit.class_id - 1);
          feat[static_cast<std::size_t>(class_channel(cls)) * hw + p] = 1.0f;
          feat[static_cast<std::size_t>(channel(BevChannel::height)) * hw + p] = static_cast<float>(at.z() / kHeightScale);
          feat[static_cast<std::size_t>(channel(BevChannel::occupied)) * hw + p] = 1.0f;
        }
      }
    }
    return {};
  }

  // LSS's lift and splat of the rig's camera tensors (render()'s, or a network's) into `grid`
  // (exactly bev_size() floats, (nz * C, nx, ny)): depth_softmax over D, then the splat plan's
  // sums of depth x features per cell. Refuses wrong sizes and NaN or infinity (naming camera and pixel).
  Status lift_splat(Span<const float> depth_logits, Span<const float> features_nchw, Span<float> grid,
                    Workspace<float>& ws) const noexcept {
    const bev::SplatShape& s = plan_.shape();
    VDT_TRY(check_size(depth_logits.size(), s.points(), "depth_logits", "the rig's (N, D, fH, fW)"));
    VDT_TRY(check_size(features_nchw.size(), s.feature_size(), "features_nchw", "the rig's (N, C, fH, fW)"));
    VDT_TRY(check_size(grid.size(), s.bev_size(), "grid", "the (nz * C, nx, ny) BEV grid"));
    return bev::lift_splat(plan_, depth_logits, features_nchw, grid, ws);
  }

  // The map drawn in BEV, max'ed into the z slice holding the ground (z = 0; none when the grid's
  // zbound excludes it): a cell whose centre lies in a lane strip gets road = max(road, 1), every
  // other cell off_road = max(off_road, 1), and a cell the painted line touches (its centre within
  // kLaneLineHalfWidth + half a cell of a lane edge: exact for a line along a grid axis) lane_line =
  // max(lane_line, 1), so a 0.3 m line is not lost between 0.5 m cell centres. Per lane, only the
  // cells near its segments are visited.
  Status rasterise_map(const RoadMap& road, Span<float> grid, Workspace<float>& ws) const noexcept {
    const bev::SplatShape& s = plan_.shape();
    VDT_TRY(check_size(grid.size(), s.bev_size(), "grid", "the (nz * C, nx, ny) BEV grid"));
    VDT_TRY(detail::check_road(road, "road"));
    const bev::GridSpec& g = options_.grid;
    const double zq = std::floor((0.0 - g.z.lower) / g.z.step);
    if (!(zq >= 0 && zq < static_cast<double>(s.nz))) return {};
    const auto iz = static_cast<std::size_t>(zq);
    const auto nx = static_cast<std::size_t>(s.nx), ny = static_cast<std::size_t>(s.ny), plane = nx * ny;
    ScopedMark<float> mark(ws);
    Span<float> dist, drivable;
    VDT_TRY(ws.take(plane, dist, "sensors map distances"));
    VDT_TRY(ws.take(plane, drivable, "sensors map drivable mask"));
    for (float& v : drivable) v = 0.0f;
    const auto C = static_cast<std::size_t>(kBevChannels);
    float* road_ch = grid.data() + (iz * C + static_cast<std::size_t>(channel(BevChannel::road))) * plane;
    float* off_ch = grid.data() + (iz * C + static_cast<std::size_t>(channel(BevChannel::off_road))) * plane;
    float* line_ch = grid.data() + (iz * C + static_cast<std::size_t>(channel(BevChannel::lane_line))) * plane;
    for (std::size_t l = 0; l < road.n_lanes; ++l) {
      const Lane& lane = road.lanes[l];
      if (lane.n == 0) continue;
      const double line_reach = kLaneLineHalfWidth + 0.5 * std::fmax(g.x.step, g.y.step);
      const double reach = lane.width / 2 + line_reach;
      for (float& v : dist) v = std::numeric_limits<float>::infinity();
      int lane_lo[2] = {s.nx, s.ny}, lane_hi[2] = {-1, -1};
      const std::size_t segments = lane.n == 1 ? 1 : lane.n - 1;
      for (std::size_t k = 0; k < segments; ++k) {
        const std::size_t k1 = lane.n == 1 ? 0 : k + 1;
        const double ax = lane.x[k], ay = lane.y[k], bx = lane.x[k1], by = lane.y[k1];
        int lo[2], hi[2];
        cell_range(g.x, s.nx, std::fmin(ax, bx) - reach, std::fmax(ax, bx) + reach, lo[0], hi[0]);
        cell_range(g.y, s.ny, std::fmin(ay, by) - reach, std::fmax(ay, by) + reach, lo[1], hi[1]);
        for (int ix = lo[0]; ix <= hi[0]; ++ix) {
          const double cx = g.x.lower + (ix + 0.5) * g.x.step;
          for (int iy = lo[1]; iy <= hi[1]; ++iy) {
            const double cy = g.y.lower + (iy + 0.5) * g.y.step;
            const auto d = static_cast<float>(detail::segment_distance(ax, ay, bx, by, cx, cy));
            float& slot = dist[static_cast<std::size_t>(ix) * ny + static_cast<std::size_t>(iy)];
            slot = d < slot ? d : slot;
          }
        }
        for (int a = 0; a < 2; ++a) {
          lane_lo[a] = lo[a] < lane_lo[a] ? lo[a] : lane_lo[a];
          lane_hi[a] = hi[a] > lane_hi[a] ? hi[a] : lane_hi[a];
        }
      }
      const double h = lane.width / 2;
      for (int ix = lane_lo[0]; ix <= lane_hi[0]; ++ix) {
        for (int iy = lane_lo[1]; iy <= lane_hi[1]; ++iy) {
          const std::size_t c = static_cast<std::size_t>(ix) * ny + static_cast<std::size_t>(iy);
          const double d = static_cast<double>(dist[c]);
          if (d <= h) drivable[c] = 1.0f;
          if (std::fabs(d - h) <= line_reach) line_ch[c] = line_ch[c] > 1.0f ? line_ch[c] : 1.0f;
        }
      }
    }
    for (std::size_t c = 0; c < plane; ++c) {
      float* ch = drivable[c] > 0 ? road_ch : off_ch;
      ch[c] = ch[c] > 1.0f ? ch[c] : 1.0f;
    }
    return {};
  }

  // One frame's BEV grid (exactly bev_size() floats): render() into `ws`, lift_splat(), then
  // rasterise_map() of frame.road when options().rasterise_map. Allocation-free.
  Status bev(const Frame& frame, Span<float> grid, Workspace<float>& ws) const noexcept {
    VDT_TRY(check_size(grid.size(), bev_size(), "grid", "the (nz * C, nx, ny) BEV grid"));
    ScopedMark<float> mark(ws);
    Span<float> logits, features;
    VDT_TRY(ws.take(depth_logits_size(), logits, "sensors depth_logits"));
    VDT_TRY(ws.take(features_size(), features, "sensors features_nchw"));
    VDT_TRY(render(frame, logits, features));
    VDT_TRY(lift_splat(Span<const float>(logits), Span<const float>(features), grid, ws));
    if (options_.rasterise_map) VDT_TRY(rasterise_map(frame.road, grid, ws));
    return {};
  }

  // ---- what it was built from ----
  const SensorOptions& options() const noexcept { return options_; }
  Span<const Camera> cameras() const noexcept { return {cams_.data(), n_cameras_}; }
  const bev::SplatPlan& splat_plan() const noexcept { return plan_; }
  const bev::SplatShape& shape() const noexcept { return plan_.shape(); }
  // The ego-frame ray of pixel (i, j) of camera n (bev::pixel_ray; the point at depth d is
  // cameras()[n].trans + d * ray).
  Eigen::Vector3d ray(std::size_t n, int i, int j) const noexcept {
    const std::size_t p = (n * static_cast<std::size_t>(plan_.shape().feature_h) + static_cast<std::size_t>(i)) *
                              static_cast<std::size_t>(plan_.shape().feature_w) +
                          static_cast<std::size_t>(j);
    const double* r = rays_.get() + 3 * p;
    return Eigen::Vector3d(r[0], r[1], r[2]);
  }

 private:
  Sensors(const SensorOptions& options, Span<const Camera> rig) noexcept : options_(options), n_cameras_(rig.size()) {
    for (std::size_t n = 0; n < rig.size(); ++n) cams_[n] = rig[n];
  }

  static constexpr std::size_t raster_scratch(const bev::SplatShape& s) noexcept {
    const std::size_t plane = mul_sat(static_cast<std::size_t>(s.nx < 0 ? 0 : s.nx),
                                      static_cast<std::size_t>(s.ny < 0 ? 0 : s.ny));
    return workspace_sum(aligned_count<float>(plane), aligned_count<float>(plane));
  }

  // The cells [lo, hi] along an axis whose centres can lie in [a, b] (empty: lo > hi).
  static void cell_range(const bev::Bound& axis, int n, double a, double b, int& lo, int& hi) noexcept {
    const double qa = std::ceil((a - axis.lower) / axis.step - 0.5), qb = std::floor((b - axis.lower) / axis.step - 0.5);
    lo = qa < 0 ? 0 : (qa > n ? n : static_cast<int>(qa));
    hi = qb >= n ? n - 1 : (qb < -1 ? -1 : static_cast<int>(qb));
  }

  SensorOptions options_{};
  std::array<Camera, kMaxCameras> cams_{};
  std::size_t n_cameras_ = 0;
  bev::SplatPlan plan_{};
  std::unique_ptr<std::int32_t[]> plan_storage_;
  std::unique_ptr<double[]> rays_;
};

// ---- ground truth for the metrics ----

// The Frame's agents at every valid future step (frame.future_valid[t] != 0) as eval::AgentBoxes
// (step t, box_class(cls), centre, yaw, length, width), step-major, agents in order. Writes
// min(out.size(), total) boxes and returns the total (size out with kMaxFutureBoxes). n_agents
// beyond kMaxAgents count as kMaxAgents; no other check (future_occupancy checks).
inline std::size_t future_boxes(const Frame& frame, Span<eval::AgentBox<double>> out) noexcept {
  const std::size_t n = frame.n_agents < kMaxAgents ? frame.n_agents : kMaxAgents;
  std::size_t total = 0;
  for (std::size_t t = 0; t < static_cast<std::size_t>(kFutureSteps); ++t) {
    if (frame.future_valid[t] == 0) continue;
    for (std::size_t i = 0; i < n; ++i, ++total) {
      if (total >= out.size()) continue;
      const Agent& a = frame.agents_future[t][i];
      out[total] = eval::AgentBox<double>{static_cast<std::int32_t>(t), box_class(a.cls),
                                          eval::OrientedBox<double>{a.x, a.y, a.yaw, a.length, a.width}};
    }
  }
  return total;
}

// The occupancy of the future steps on eval's canonical raster: out (kFutureSteps, size, size),
// data[(t * size + i) * size + j], i along ego x, = eval::rasterize(future_boxes(frame), classes,
// grid, rule). Steps without ground truth (future_valid 0) stay empty. Refuses a wrong out size,
// a bad grid, and a future agent that is not finite, has a non-positive extent or no vlm class
// ("frame.agents_future[2][4] (id 9): width is 0 m, expected > 0").
inline Status future_occupancy(const Frame& frame, const eval::GridSpec& grid, eval::OccupancyClasses classes,
                               Span<std::uint8_t> out,
                               eval::RasterRule rule = eval::RasterRule::cell_centre) noexcept {
  VDT_TRY(eval::check(grid));
  VDT_TRY(check_extents(out.size(), static_cast<std::size_t>(kFutureSteps), grid.cells(),
                        "occupancy (kFutureSteps, size, size)"));
  if (frame.n_agents > kMaxAgents) {
    return Status(Errc::out_of_range, "frame.n_agents is ", frame.n_agents, ", at most kMaxAgents = ", kMaxAgents);
  }
  for (std::size_t t = 0; t < static_cast<std::size_t>(kFutureSteps); ++t) {
    if (frame.future_valid[t] == 0) continue;
    for (std::size_t i = 0; i < frame.n_agents; ++i) {
      VDT_TRY(detail::check_agent(frame.agents_future[t][i], "frame.agents_future", t, i, true));
    }
  }
  std::array<eval::AgentBox<double>, kMaxFutureBoxes> boxes;
  const std::size_t count = future_boxes(frame, Span<eval::AgentBox<double>>(boxes.data(), boxes.size()));
  return eval::rasterize(Span<const eval::AgentBox<double>>(boxes.data(), count), classes, grid, rule,
                         eval::OccupancyMap{out.data(), kFutureSteps, grid.size});
}

}  // namespace vdt::sim
