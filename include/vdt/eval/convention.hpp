// vdt/eval/convention.hpp - which open-loop planning metric a number was computed under.
//
// The nuScenes open-loop L2 and collision rates of UniAD, ST-P3, VAD and BEV-Planner are not the
// same quantity: they aggregate over the horizon differently (the value at T or the mean up to T),
// count different samples, rasterise the ego box with different cell indexing, frames and offsets,
// and put different classes in the occupancy. A MetricConvention spells all of it out; the four
// presets reproduce each reference's choices, and describe() prints one completely enough that a
// reader can recompute the number.
#pragma once

#include <array>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/grid.hpp"

namespace vdt::eval {

// How L2 at a horizon of T steps is read off the per-step L2.
enum class L2Mode : std::uint8_t {
  at_t,       // the L2 at step T (UniAD)
  mean_to_t,  // the mean of the L2 over steps 1..T (ST-P3, VAD, BEV-Planner)
};
// How a collision rate at a horizon of T steps is read off the per-step collisions.
enum class CollisionMode : std::uint8_t {
  at_t,       // the rate at step T (UniAD)
  mean_to_t,  // the mean of the per-step rates over steps 1..T (ST-P3, VAD)
  any_to_t,   // the fraction of samples colliding at any step 1..T (BEV-Planner)
};
enum class CollisionMethod : std::uint8_t {
  raster,  // the ego box rasterised onto the ground-truth occupancy (all four references)
  exact,   // oriented-box intersection with the ground-truth boxes (SparseDrive/DiffusionDrive style)
};
// How the reference's occupancy raster[r][c] maps to the canonical (i forward, j left) layout.
enum class RasterIndexing : std::uint8_t { stp3, uniad, vad, bev_planner };
enum class EgoHeading : std::uint8_t {
  axis_aligned,      // the ego box keeps yaw 0 at every step (ST-P3, UniAD, VAD)
  waypoint_heading,  // rotated to the heading of each step's displacement (BEV-Planner)
};
enum class OccupancyClasses : std::uint8_t { vehicles, vehicles_and_pedestrians };
enum class SampleFilter : std::uint8_t {
  all_samples,  // every sample counts; invalid steps add 0 (UniAD)
  fully_valid,  // samples with any invalid future step are left out (ST-P3, VAD, BEV-Planner)
};
// Which point of the ego vehicle the waypoints are. Informational: the metrics never shift a path;
// ego_offset is measured from this point, so a file must hold the positions its preset expects.
enum class PathOrigin : std::uint8_t {
  lidar_top,  // LIDAR_TOP positions (ST-P3, UniAD, VAD: their trajectories are LiDAR positions)
  rear_axle,  // ego-pose (rear-axle / IMU) positions (BEV-Planner; its offset adds the 0.985793 m lever arm)
};

inline constexpr std::size_t kMaxSteps = 16;

constexpr std::string_view to_string(L2Mode m) noexcept {
  switch (m) {
    case L2Mode::at_t: return "at_t";
    case L2Mode::mean_to_t: return "mean_to_t";
  }
  return "invalid";
}
constexpr std::string_view to_string(CollisionMode m) noexcept {
  switch (m) {
    case CollisionMode::at_t: return "at_t";
    case CollisionMode::mean_to_t: return "mean_to_t";
    case CollisionMode::any_to_t: return "any_to_t";
  }
  return "invalid";
}
constexpr std::string_view to_string(CollisionMethod m) noexcept {
  switch (m) {
    case CollisionMethod::raster: return "raster";
    case CollisionMethod::exact: return "exact";
  }
  return "invalid";
}
constexpr std::string_view to_string(RasterIndexing m) noexcept {
  switch (m) {
    case RasterIndexing::stp3: return "stp3";
    case RasterIndexing::uniad: return "uniad";
    case RasterIndexing::vad: return "vad";
    case RasterIndexing::bev_planner: return "bev_planner";
  }
  return "invalid";
}
constexpr std::string_view to_string(EgoHeading m) noexcept {
  switch (m) {
    case EgoHeading::axis_aligned: return "axis_aligned";
    case EgoHeading::waypoint_heading: return "waypoint_heading";
  }
  return "invalid";
}
constexpr std::string_view to_string(OccupancyClasses m) noexcept {
  switch (m) {
    case OccupancyClasses::vehicles: return "vehicles";
    case OccupancyClasses::vehicles_and_pedestrians: return "vehicles_and_pedestrians";
  }
  return "invalid";
}
constexpr std::string_view to_string(PathOrigin m) noexcept {
  switch (m) {
    case PathOrigin::lidar_top: return "lidar_top";
    case PathOrigin::rear_axle: return "rear_axle";
  }
  return "invalid";
}
constexpr std::string_view to_string(SampleFilter m) noexcept {
  switch (m) {
    case SampleFilter::all_samples: return "all_samples";
    case SampleFilter::fully_valid: return "fully_valid";
  }
  return "invalid";
}

struct MetricConvention {
  std::string_view name;    // "uniad", "stp3", "vad", "bev_planner", or a user's
  std::string_view source;  // the upstream file and function it reproduces
  L2Mode l2 = L2Mode::mean_to_t;
  CollisionMode collision = CollisionMode::mean_to_t;
  CollisionMethod method = CollisionMethod::raster;
  RasterIndexing indexing = RasterIndexing::stp3;
  GridSpec grid{};
  double ego_length = 4.084, ego_width = 1.85, ego_offset = 0.5;  // m; box centre ahead of the waypoint
  PathOrigin path_origin = PathOrigin::lidar_top;                  // which positions the waypoints are
  EgoHeading heading = EgoHeading::axis_aligned;
  double heading_min_step = 1.0;  // m; a shorter step displacement keeps heading 0
  OccupancyClasses classes = OccupancyClasses::vehicles_and_pedestrians;
  SampleFilter samples = SampleFilter::fully_valid;
  bool mask_gt_collisions = true;
  std::int32_t steps = 6;
  double dt = 0.5;  // s per step
  std::array<std::int32_t, 3> horizons{2, 4, 6};  // steps: 1 s, 2 s, 3 s at dt = 0.5 s
};

// UniAD: the value at T, every sample counted (invalid steps masked to 0), vehicles only.
constexpr MetricConvention uniad() noexcept {
  MetricConvention c;
  c.name = "uniad";
  c.source =
      "OpenDriveLab/UniAD projects/mmdet3d_plugin/uniad/dense_heads/planning_head_plugin/planning_metrics.py "
      "PlanningMetric (compute_L2, evaluate_coll), read per step at 1 s, 2 s, 3 s";
  c.l2 = L2Mode::at_t;
  c.collision = CollisionMode::at_t;
  c.indexing = RasterIndexing::uniad;
  c.classes = OccupancyClasses::vehicles;
  c.samples = SampleFilter::all_samples;
  return c;
}

// ST-P3: the mean up to T over fully valid samples, vehicles and pedestrians.
constexpr MetricConvention stp3() noexcept {
  MetricConvention c;
  c.name = "stp3";
  c.source =
      "OpenDriveLab/ST-P3 stp3/metrics.py PlanningMetric (compute_L2, evaluate_coll), evaluated on the "
      "first T steps (evaluate.py)";
  c.l2 = L2Mode::mean_to_t;
  c.collision = CollisionMode::mean_to_t;
  c.indexing = RasterIndexing::stp3;
  c.classes = OccupancyClasses::vehicles_and_pedestrians;
  c.samples = SampleFilter::fully_valid;
  return c;
}

// VAD: ST-P3's metric re-implemented on LiDAR-frame trajectories (its own raster orientation).
constexpr MetricConvention vad() noexcept {
  MetricConvention c;
  c.name = "vad";
  c.source =
      "hustvl/VAD projects/mmdet3d_plugin/VAD/VAD.py compute_planner_metric_stp3 (+ metric_stp3.py "
      "PlanningMetric), mean over fut_valid samples in datasets/nuscenes_vad_dataset.py";
  c.l2 = L2Mode::mean_to_t;
  c.collision = CollisionMode::mean_to_t;
  c.indexing = RasterIndexing::vad;
  c.classes = OccupancyClasses::vehicles_and_pedestrians;
  c.samples = SampleFilter::fully_valid;
  return c;
}

// BEV-Planner: a 0.1 m grid, the ego box rotated with the path and centred on the box (not the
// rear axle), any collision up to T.
constexpr MetricConvention bev_planner() noexcept {
  MetricConvention c;
  c.name = "bev_planner";
  c.source =
      "NVlabs/BEV-Planner mmdet3d/models/fbbev/planner_head/metric_stp3.py PlanningMetric "
      "(evaluate_single_coll, evaluate_coll)";
  c.l2 = L2Mode::mean_to_t;
  c.collision = CollisionMode::any_to_t;
  c.indexing = RasterIndexing::bev_planner;
  c.grid = GridSpec{-50.0, 0.1, 1000};
  c.ego_offset = 0.5 + 0.985793;  // the same double sum as the reference's
  c.path_origin = PathOrigin::rear_axle;  // its paths are ego (IMU) positions
  c.heading = EgoHeading::waypoint_heading;
  c.classes = OccupancyClasses::vehicles;
  c.samples = SampleFilter::fully_valid;
  return c;
}

// The four presets by name ("uniad", "stp3", "vad", "bev_planner"); invalid_argument otherwise.
inline Expected<MetricConvention> convention_by_name(std::string_view name) noexcept {
  constexpr MetricConvention presets[] = {uniad(), stp3(), vad(), bev_planner()};
  for (const MetricConvention& c : presets) {
    if (c.name == name) return c;
  }
  return Status(Errc::invalid_argument, "unknown metric convention '", name,
                "', expected uniad, stp3, vad or bev_planner");
}

// Every field of a convention within what the metrics accept; the error names the field:
// "convention 'x': ego_width is -1 m, expected > 0".
inline Status check(const MetricConvention& c) noexcept {
  const auto bad = [&c](Errc code, const char* field, auto... rest) noexcept {
    return Status(code, "convention '", c.name, "': ", field, rest...);
  };
  if (c.name.empty()) return bad(Errc::invalid_argument, "name", " is empty");
  if (to_string(c.l2) == "invalid") return bad(Errc::invalid_argument, "l2", " is not an L2Mode: ", unsigned{static_cast<std::uint8_t>(c.l2)});
  if (to_string(c.collision) == "invalid") {
    return bad(Errc::invalid_argument, "collision", " is not a CollisionMode: ", unsigned{static_cast<std::uint8_t>(c.collision)});
  }
  if (to_string(c.method) == "invalid") {
    return bad(Errc::invalid_argument, "method", " is not a CollisionMethod: ", unsigned{static_cast<std::uint8_t>(c.method)});
  }
  if (to_string(c.indexing) == "invalid") {
    return bad(Errc::invalid_argument, "indexing", " is not a RasterIndexing: ", unsigned{static_cast<std::uint8_t>(c.indexing)});
  }
  if (to_string(c.heading) == "invalid") {
    return bad(Errc::invalid_argument, "heading", " is not an EgoHeading: ", unsigned{static_cast<std::uint8_t>(c.heading)});
  }
  if (to_string(c.classes) == "invalid") {
    return bad(Errc::invalid_argument, "classes", " is not an OccupancyClasses: ", unsigned{static_cast<std::uint8_t>(c.classes)});
  }
  if (to_string(c.samples) == "invalid") {
    return bad(Errc::invalid_argument, "samples", " is not a SampleFilter: ", unsigned{static_cast<std::uint8_t>(c.samples)});
  }
  if (to_string(c.path_origin) == "invalid") {
    return bad(Errc::invalid_argument, "path_origin", " is not a PathOrigin: ",
               unsigned{static_cast<std::uint8_t>(c.path_origin)});
  }
  // Only BEV-Planner's raster check turns the footprint; elsewhere the heading would be ignored.
  if (c.method == CollisionMethod::raster && c.heading == EgoHeading::waypoint_heading &&
      c.indexing != RasterIndexing::bev_planner) {
    return bad(Errc::invalid_argument, "heading",
               " is waypoint_heading with method raster and indexing ", to_string(c.indexing),
               ": the raster method turns the ego box only for indexing bev_planner (use method exact, "
               "or heading axis_aligned)");
  }
  if (Status s = check(c.grid); !s.is_ok()) return Status(s.code(), "convention '", c.name, "': ", s.message());
  const auto positive = [&bad](const char* field, double v) noexcept -> Status {
    if (!std::isfinite(v)) return bad(Errc::not_finite, field, " is ", v, ", expected a finite value");
    if (!(v > 0)) return bad(Errc::invalid_argument, field, " is ", v, ", expected > 0");
    return {};
  };
  VDT_TRY(positive("ego_length", c.ego_length));
  VDT_TRY(positive("ego_width", c.ego_width));
  if (!std::isfinite(c.ego_offset)) return bad(Errc::not_finite, "ego_offset", " is ", c.ego_offset, ", expected a finite value");
  if (!std::isfinite(c.heading_min_step)) {
    return bad(Errc::not_finite, "heading_min_step", " is ", c.heading_min_step, ", expected a finite value");
  }
  if (c.heading_min_step < 0) return bad(Errc::invalid_argument, "heading_min_step", " is ", c.heading_min_step, " m, expected >= 0");
  if (c.steps < 1 || c.steps > static_cast<std::int32_t>(kMaxSteps)) {
    return bad(Errc::invalid_argument, "steps", " is ", c.steps, ", expected 1 .. ", kMaxSteps);
  }
  VDT_TRY(positive("dt", c.dt));
  for (std::size_t h = 0; h < c.horizons.size(); ++h) {
    const std::int32_t v = c.horizons[h];
    if (v < 1 || v > c.steps) {
      return bad(Errc::invalid_argument, "horizons", "[", h, "] is ", v, ", expected 1 .. steps = ", c.steps);
    }
    if (h > 0 && v <= c.horizons[h - 1]) {
      return bad(Errc::invalid_argument, "horizons", "[", h, "] is ", v, ", expected more than horizons[", h - 1,
                 "] = ", c.horizons[h - 1]);
    }
  }
  return {};
}

namespace detail {

// snprintf-style sink: writes at most cap - 1 characters and a NUL, counts everything.
class CountingWriter {
 public:
  CountingWriter(char* buf, std::size_t cap) noexcept : buf_(buf), cap_(cap) {
    if (cap_ > 0 && buf_ != nullptr) buf_[0] = '\0';
  }
  std::size_t size() const noexcept { return len_; }

  void put(char c) noexcept {
    if (buf_ != nullptr && len_ + 1 < cap_) {
      buf_[len_] = c;
      buf_[len_ + 1] = '\0';
    }
    ++len_;
  }
  void put(std::string_view s) noexcept {
    for (char c : s) put(c);
  }
  void put_int(long long v) noexcept {
    char tmp[24];
    const auto r = std::to_chars(tmp, tmp + sizeof tmp, v);
    put(std::string_view(tmp, static_cast<std::size_t>(r.ptr - tmp)));
  }
  // The shortest text that reads back to the same double (std::to_chars), so every printed
  // parameter reproduces the convention bit for bit; non-finite values as "nan" / "inf".
  void put_number(double v) noexcept {
    if (std::isnan(v)) return put("nan");
    if (std::isinf(v)) return put(v < 0 ? "-inf" : "inf");
    char tmp[32];
    const auto r = std::to_chars(tmp, tmp + sizeof tmp, v);
    put(std::string_view(tmp, static_cast<std::size_t>(r.ptr - tmp)));
  }
  // A JSON string literal: quotes, backslash and every control character escaped.
  void put_json_string(std::string_view s) noexcept {
    put('"');
    for (char ch : s) {
      const auto u = static_cast<unsigned char>(ch);
      if (ch == '"' || ch == '\\') {
        put('\\');
        put(ch);
      } else if (u < 0x20 || u == 0x7f) {
        constexpr char hex[] = "0123456789abcdef";
        put("\\u00");
        put(hex[u >> 4]);
        put(hex[u & 15u]);
      } else {
        put(ch);
      }
    }
    put('"');
  }

 private:
  char* buf_;
  std::size_t cap_;
  std::size_t len_ = 0;
};

// A sentence saying what each mode means, for describe().
constexpr std::string_view meaning(L2Mode m) noexcept {
  switch (m) {
    case L2Mode::at_t:
      return "L2 at horizon T: the mean over counted samples of the L2 distance between the predicted and the "
             "ground-truth waypoint at step T (UniAD)";
    case L2Mode::mean_to_t:
      return "L2 at horizon T: the mean over counted samples and over steps 1..T of the per-step L2 distance "
             "(ST-P3, VAD, BEV-Planner)";
  }
  return "invalid";
}
constexpr std::string_view meaning(CollisionMode m) noexcept {
  switch (m) {
    case CollisionMode::at_t:
      return "collision at horizon T: the fraction of counted samples whose ego box (box check) or waypoint "
             "(point check) collides at step T (UniAD)";
    case CollisionMode::mean_to_t:
      return "collision at horizon T: the mean over steps 1..T of the per-step fraction of counted samples "
             "that collide (ST-P3, VAD)";
    case CollisionMode::any_to_t:
      return "collision at horizon T: the fraction of counted samples that collide at one step or more among "
             "steps 1..T (BEV-Planner)";
  }
  return "invalid";
}
constexpr std::string_view meaning(CollisionMethod m) noexcept {
  switch (m) {
    case CollisionMethod::raster:
      return "float32 dx = res, bx = min + res/2, x = float32(waypoint); footprint cells (rr, cc) = "
             "skimage.draw.polygon of the ego box corners (p - bx) / dx at the origin; box check (obj_box_col): "
             "index = trunc toward zero of double(float32(x / dx)) + rr, clipped to [0, N-1], collides if any "
             "cell is occupied; point check (obj_col): trunc(float32(float32(x - bx) / dx)), a step outside "
             "[0, N) is skipped; GT mask = the box check of the GT path; L2 in double (formulas per indexing)";
    case CollisionMethod::exact:
      return "the oriented ego box is intersected (separating axes, touching counts) with the ground-truth "
             "boxes of each step (box check); the point check tests the waypoint inside a box";
  }
  return "invalid";
}
constexpr std::string_view meaning(RasterIndexing m) noexcept {
  switch (m) {
    case RasterIndexing::stp3:
      return "ST-P3's raster[r][c] = canonical[i = r][j = c] (rows forward, columns left); box r = trunc(f32(x/dx) "
             "+ rr), c = trunc(f32(y/dx) + cc); point r = trunc(f32(f32(x - bx)/dx)), c = trunc(f32(f32(y - bx)/dx))";
    case RasterIndexing::uniad:
      return "UniAD's raster[r][c] = canonical[i = r][j = N-1-c] (columns to the right); box r = trunc(f32(x/dx) + "
             "rr), c = trunc(f32(-y/dx) + cc); point r = trunc(f32(f32(x - bx)/dx)), c = trunc(f32(f32(-y - bx)/dx))";
    case RasterIndexing::vad:
      return "VAD's raster[r][c] = canonical[i = N-1-r][j = N-1-c] (rows backwards, columns to the right); box "
             "r = trunc(N - (f32(x/dx) + rr)), c = trunc(f32(-y/dx) + cc); point (VAD's -bx/2) h = f32(-bx)/2, "
             "r = trunc(f32(f32(h - x)/dx)), c = trunc(f32(f32(h - y)/dx))";
    case RasterIndexing::bev_planner:
      return "BEV-Planner's raster[r][c] = canonical[i = c][j = r] (rows left, columns forward); box (rr, cc) "
             "turned by the step heading about -bx/dx and rounded half-even to (ra, rb), read raster[trunc(f32(y/dx) "
             "+ rb)][trunc(f32(x/dx) + ra)]; point raster[trunc(f32(f32(y - bx)/dx))][trunc(f32(f32(x - bx)/dx))]";
  }
  return "invalid";
}
constexpr std::string_view meaning(EgoHeading m) noexcept {
  switch (m) {
    case EgoHeading::axis_aligned: return "the ego box keeps yaw 0 (aligned with ego x) at every step";
    case EgoHeading::waypoint_heading:
      return "the ego box at step t, offset included, is rotated about waypoint t to atan2 of the displacement "
             "from waypoint t-1 (the origin for t = 1) to waypoint t";
  }
  return "invalid";
}
constexpr std::string_view meaning(OccupancyClasses m) noexcept {
  switch (m) {
    case OccupancyClasses::vehicles: return "the occupancy holds vehicles only";
    case OccupancyClasses::vehicles_and_pedestrians: return "the occupancy holds vehicles and pedestrians";
  }
  return "invalid";
}
constexpr std::string_view meaning(PathOrigin m) noexcept {
  switch (m) {
    case PathOrigin::lidar_top:
      return "the waypoints (predicted and GT) must be LIDAR_TOP positions, in the ego frame's axes; the box "
             "centre is ego_offset ahead of them (ST-P3, UniAD, VAD); not shifted here";
    case PathOrigin::rear_axle:
      return "the waypoints (predicted and GT) must be ego-pose (rear-axle / IMU) positions; ego_offset includes "
             "the 0.985793 m LiDAR-to-IMU lever arm (BEV-Planner); not shifted here";
  }
  return "invalid";
}
constexpr std::string_view meaning(SampleFilter m) noexcept {
  switch (m) {
    case SampleFilter::all_samples:
      return "every sample is counted; an invalid future step adds 0 to the L2 and collision sums, and the "
             "denominator is the number of samples (UniAD)";
    case SampleFilter::fully_valid:
      return "a sample with any invalid step among the first `steps` is left out; the denominator is the number "
             "of fully valid samples (ST-P3, VAD, BEV-Planner)";
  }
  return "invalid";
}

}  // namespace detail

// The convention in full, one "key: value" per line, each value followed by " -- " and what it
// means, e.g.
//   l2: at_t -- L2 at horizon T: the mean over counted samples of the L2 ... at step T (UniAD)
// The keys are the field names (grid fields as grid.min, grid.resolution, grid.size; horizons as
// "2,4,6"); numbers are printed in the shortest form that reads back to the same double.
// snprintf-style: returns the length of the whole text and writes at most cap - 1 characters plus
// a NUL (buf may be null when cap is 0).
inline std::size_t describe(const MetricConvention& c, char* buf, std::size_t cap) noexcept {
  detail::CountingWriter w(buf, cap);
  const auto line = [&w](std::string_view key) noexcept {
    w.put(key);
    w.put(": ");
  };
  const auto end = [&w](std::string_view what) noexcept {
    if (!what.empty()) {
      w.put(" -- ");
      w.put(what);
    }
    w.put('\n');
  };
  line("name");
  w.put(c.name);
  end("the convention's name");
  line("source");
  w.put(c.source);
  end("");
  line("l2");
  w.put(to_string(c.l2));
  end(detail::meaning(c.l2));
  line("collision");
  w.put(to_string(c.collision));
  end(detail::meaning(c.collision));
  line("method");
  w.put(to_string(c.method));
  end(detail::meaning(c.method));
  line("indexing");
  w.put(to_string(c.indexing));
  end(detail::meaning(c.indexing));
  line("grid.min");
  w.put_number(c.grid.min);
  end("m, the outer edge of cell 0 along ego x and y");
  line("grid.resolution");
  w.put_number(c.grid.resolution);
  end("m per cell");
  line("grid.size");
  w.put_int(c.grid.size);
  end("cells per side of the square grid");
  line("ego_length");
  w.put_number(c.ego_length);
  end("m, the ego box along its heading");
  line("ego_width");
  w.put_number(c.ego_width);
  end("m, the ego box across its heading");
  line("ego_offset");
  w.put_number(c.ego_offset);
  end("m, the box centre ahead of the waypoint along the heading");
  line("path_origin");
  w.put(to_string(c.path_origin));
  end(detail::meaning(c.path_origin));
  line("heading");
  w.put(to_string(c.heading));
  end(detail::meaning(c.heading));
  line("heading_min_step");
  w.put_number(c.heading_min_step);
  end("m; a step displacement shorter than this keeps heading 0 (waypoint_heading only)");
  line("classes");
  w.put(to_string(c.classes));
  end(detail::meaning(c.classes));
  line("samples");
  w.put(to_string(c.samples));
  if (c.indexing == RasterIndexing::stp3 && c.samples == SampleFilter::fully_valid) {
    w.put(" -- ");
    w.put(detail::meaning(c.samples));
    w.put("; ST-P3 also drops samples without 2 past keyframes (its 3-frame history): the caller marks them "
          "invalid\n");
  } else {
    end(detail::meaning(c.samples));
  }
  line("mask_gt_collisions");
  w.put(c.mask_gt_collisions ? "true" : "false");
  end(c.mask_gt_collisions ? "a step where the ground-truth path's own ego box collides adds 0 to both the point "
                             "and the box collisions (denominators unchanged)"
                           : "ground-truth collisions are not masked");
  line("steps");
  w.put_int(c.steps);
  end("future waypoints per sample, in the ego frame (x forward, y left, m)");
  line("dt");
  w.put_number(c.dt);
  end("s between waypoints");
  line("horizons");
  for (std::size_t h = 0; h < c.horizons.size(); ++h) {
    if (h > 0) w.put(',');
    w.put_int(c.horizons[h]);
  }
  w.put(" -- the horizons T in steps (");
  for (std::size_t h = 0; h < c.horizons.size(); ++h) {
    if (h > 0) w.put(", ");
    w.put_number(c.horizons[h] * c.dt);
    w.put(" s");
  }
  w.put("); the averages are the mean of the three horizons' values\n");
  return w.size();
}

// The same convention as one JSON object on one line, keys as in describe() (grid nested as
// {"min", "resolution", "size"}, horizons an array), values only. snprintf-style like describe().
inline std::size_t describe_json(const MetricConvention& c, char* buf, std::size_t cap) noexcept {
  detail::CountingWriter w(buf, cap);
  const auto key = [&w](std::string_view k, bool first = false) noexcept {
    if (!first) w.put(',');
    w.put_json_string(k);
    w.put(':');
  };
  // JSON has no NaN or infinity: a non-finite value (check() refuses them) is written as null.
  const auto number = [&w](double v) noexcept {
    if (std::isfinite(v)) {
      w.put_number(v);
    } else {
      w.put("null");
    }
  };
  w.put('{');
  key("name", true);
  w.put_json_string(c.name);
  key("source");
  w.put_json_string(c.source);
  key("l2");
  w.put_json_string(to_string(c.l2));
  key("collision");
  w.put_json_string(to_string(c.collision));
  key("method");
  w.put_json_string(to_string(c.method));
  key("indexing");
  w.put_json_string(to_string(c.indexing));
  key("grid");
  w.put('{');
  key("min", true);
  number(c.grid.min);
  key("resolution");
  number(c.grid.resolution);
  key("size");
  w.put_int(c.grid.size);
  w.put('}');
  key("ego_length");
  number(c.ego_length);
  key("ego_width");
  number(c.ego_width);
  key("ego_offset");
  number(c.ego_offset);
  key("path_origin");
  w.put_json_string(to_string(c.path_origin));
  key("heading");
  w.put_json_string(to_string(c.heading));
  key("heading_min_step");
  number(c.heading_min_step);
  key("classes");
  w.put_json_string(to_string(c.classes));
  key("samples");
  w.put_json_string(to_string(c.samples));
  key("mask_gt_collisions");
  w.put(c.mask_gt_collisions ? "true" : "false");
  key("steps");
  w.put_int(c.steps);
  key("dt");
  number(c.dt);
  key("horizons");
  w.put('[');
  for (std::size_t h = 0; h < c.horizons.size(); ++h) {
    if (h > 0) w.put(',');
    w.put_int(c.horizons[h]);
  }
  w.put("]}");
  return w.size();
}

}  // namespace vdt::eval
