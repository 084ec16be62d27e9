// vdt/eval/occupancy.hpp - the occupancy raster of ground-truth boxes, per future step, in the
// canonical layout (grid.hpp: data[(t * size + i) * size + j], i along ego x, j along ego y).
//
// Boxes are in our ego frame (x forward, y left). The rules:
// - RasterRule::cell_centre: cell (i, j) is occupied when scikit-image's polygon fill
//   (skimage.draw.polygon, polygon.hpp) of the box corners in continuous index coordinates
//   q = (p - min) / resolution - 0.5 covers the integer point (i, j), i.e. the cell centre lies in
//   the box or on its boundary. The voxel convention, as a planner would draw its own occupancy.
// - RasterRule::stp3 / uniad / vad / bev_planner: that reference's own dataset builder, run in ITS
//   raster layout with its float types, then permuted into the canonical layout
//   (collision_raster.hpp's reference_to_canonical). Each maps the four corners to integer cv2
//   points (column, row) and fills them as OpenCV's cv2.fillPoly fills an integer polygon
//   (8-connected edge lines plus the scanline interior; OpenCV 4.x drawing.cpp CollectPolyEdges /
//   FillEdgeCollection). With bx = float32(min + res/2), dx = float32(res) (torch tensors there):
//   * stp3 (ST-P3 datas/NuscenesData.py get_birds_eye_view_label): ego-frame corners (float64),
//     round((p - bx + dx/2) / dx) in float64, ties to even; point (column = y index, row = x index).
//   * uniad (UniAD pipelines/occflow_label.py GenerateOccFlowLabels): LiDAR-frame corners
//     (x_right = -y, y_forward = x) of a float32 box tensor; the same expression in float32;
//     point (column = x_right index, row = y_forward index).
//   * vad (VAD metric_stp3.py _get_poly_region_in_image): LiDAR-frame float32 corners, flipped by
//     lidar2cv_rot = diag(1, -1) to (x_right, -y_forward) in float64, then the same rounding.
//   * bev_planner (BEV-Planner pipelines/loading.py LoadFutBoxInfo.world2bev_vis): ego-frame float32
//     corners, int((p - bx) / dx) in float32: truncation toward zero, no rounding;
//     point (column = x index, row = y index).
//   Upstream computes those float32 corners from its own box tensors (mmdet3d's `corners`, VAD's
//   float32 rotation of its float32 box parameters, with float32 sin/cos); we use the float32
//   rounding of the exact (double) corner. The two differ by about an ulp, which changes a cell only
//   when a corner lies within ~1e-6 cells of a rounding tie (or, for bev_planner, of a cell edge).
// reference_raster_rule(convention) is the convention's own builder.
// Only boxes whose class the OccupancyClasses selects are drawn (class_selected); the map is
// cleared first, and a cell is 1 when any selected box of its step covers it.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string_view>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/eval/collision_raster.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/polygon.hpp"

namespace vdt::eval {

enum class RasterRule : std::uint8_t { cell_centre, stp3, uniad, vad, bev_planner };

// The spelling above ("invalid" for a value outside the enum, as convention.hpp's to_string).
constexpr std::string_view to_string(RasterRule rule) noexcept {
  switch (rule) {
    case RasterRule::cell_centre: return "cell_centre";
    case RasterRule::stp3: return "stp3";
    case RasterRule::uniad: return "uniad";
    case RasterRule::vad: return "vad";
    case RasterRule::bev_planner: return "bev_planner";
  }
  return "invalid";
}

// The occupancy builder of the convention's reference, by its indexing. An indexing outside the
// enum gives a value outside RasterRule, which rasterize() refuses.
constexpr RasterRule reference_raster_rule(const MetricConvention& c) noexcept {
  switch (c.indexing) {
    case RasterIndexing::stp3: return RasterRule::stp3;
    case RasterIndexing::uniad: return RasterRule::uniad;
    case RasterIndexing::vad: return RasterRule::vad;
    case RasterIndexing::bev_planner: return RasterRule::bev_planner;
  }
  return static_cast<RasterRule>(255);
}

namespace detail {

// Index coordinates beyond this many cells from the grid are refused: the fill's 16.16 fixed
// point and the line clipper's products then stay far inside int64.
inline constexpr double kRasterIndexLimit = 268435456.0;  // 2^28

// One step's square raster of the map, addressed in a reference's layout (row, col in [0, n)) and
// stored canonically.
struct StepRaster {
  std::uint8_t* data;
  std::int64_t n;
  RasterIndexing layout = RasterIndexing::stp3;
  void set(std::int64_t row, std::int64_t col) const noexcept {
    std::int32_t i = 0, j = 0;
    reference_to_canonical(layout, static_cast<std::int32_t>(n), static_cast<std::int32_t>(row),
                           static_cast<std::int32_t>(col), i, j);
    data[static_cast<std::int64_t>(i) * n + j] = 1;
  }
};

// The raster layout each builder draws in.
constexpr RasterIndexing rule_layout(RasterRule rule) noexcept {
  switch (rule) {
    case RasterRule::uniad: return RasterIndexing::uniad;
    case RasterRule::vad: return RasterIndexing::vad;
    case RasterRule::bev_planner: return RasterIndexing::bev_planner;
    default: return RasterIndexing::stp3;
  }
}

// A corner (x, y) of our ego frame -> the builder's integer cv2 point (px = column, py = row) in its
// own layout, with its arithmetic (see the header comment). bx, dx are the float32 constants.
inline void builder_point(RasterRule rule, double x, double y, float bx, float dx, std::int64_t& px,
                          std::int64_t& py) noexcept {
  const double bxd = bx, dxd = dx, half = static_cast<double>(dx / 2.0f);
  switch (rule) {
    case RasterRule::stp3: {  // float64 corners and arithmetic; swap to (column = y, row = x)
      py = static_cast<std::int64_t>(round_half_even((x - bxd + half) / dxd));
      px = static_cast<std::int64_t>(round_half_even((y - bxd + half) / dxd));
      return;
    }
    case RasterRule::uniad: {  // float32 LiDAR corners, float32 arithmetic; (column = x_right, row = y_forward)
      const float xr = raster_f32(-y), yf = raster_f32(x), hf = dx / 2.0f;
      const float qc = (xr - bx + hf) / dx, qr = (yf - bx + hf) / dx;
      px = static_cast<std::int64_t>(round_half_even(static_cast<double>(qc)));
      py = static_cast<std::int64_t>(round_half_even(static_cast<double>(qr)));
      return;
    }
    case RasterRule::vad: {  // float32 LiDAR corners, lidar2cv (x_right, -y_forward), float64 arithmetic
      const double xr = static_cast<double>(raster_f32(-y)), yb = -static_cast<double>(raster_f32(x));
      px = static_cast<std::int64_t>(round_half_even((xr - bxd + half) / dxd));
      py = static_cast<std::int64_t>(round_half_even((yb - bxd + half) / dxd));
      return;
    }
    case RasterRule::bev_planner: {  // float32 ego corners, int((p - bx) / dx) in float32
      const float xf = raster_f32(x), yf = raster_f32(y);
      px = static_cast<std::int64_t>((xf - bx) / dx);
      py = static_cast<std::int64_t>((yf - bx) / dx);
      return;
    }
    default: px = py = 0; return;
  }
}

// floor(v / 2^16) for any sign (a right shift of a negative value is implementation-defined
// before C++20).
constexpr std::int64_t floor_shift16(std::int64_t v) noexcept {
  return v >= 0 ? v / 65536 : -((-v + 65535) / 65536);
}

// OpenCV's clipLine(Size(n, n), p1, p2) on int64 points (x = column, y = row): Cohen-Sutherland
// with truncating integer division. false when the segment misses the image.
inline bool cv_clip_line(std::int64_t n, std::int64_t& x1, std::int64_t& y1, std::int64_t& x2,
                         std::int64_t& y2) noexcept {
  const std::int64_t right = n - 1, bottom = n - 1;
  auto code = [&](std::int64_t x, std::int64_t y) {
    return (x < 0 ? 1 : 0) + (x > right ? 2 : 0) + (y < 0 ? 4 : 0) + (y > bottom ? 8 : 0);
  };
  int c1 = code(x1, y1), c2 = code(x2, y2);
  if ((c1 & c2) == 0 && (c1 | c2) != 0) {
    if (c1 & 12) {
      const std::int64_t a = c1 < 8 ? 0 : bottom;
      x1 += (a - y1) * (x2 - x1) / (y2 - y1);
      y1 = a;
      c1 = (x1 < 0 ? 1 : 0) + (x1 > right ? 2 : 0);
    }
    if (c2 & 12) {
      const std::int64_t a = c2 < 8 ? 0 : bottom;
      x2 += (a - y2) * (x2 - x1) / (y2 - y1);
      y2 = a;
      c2 = (x2 < 0 ? 1 : 0) + (x2 > right ? 2 : 0);
    }
    if ((c1 & c2) == 0 && (c1 | c2) != 0) {
      if (c1) {
        const std::int64_t a = c1 == 1 ? 0 : right;
        y1 += (a - x1) * (y2 - y1) / (x2 - x1);
        x1 = a;
        c1 = 0;
      }
      if (c2) {
        const std::int64_t a = c2 == 1 ? 0 : right;
        y2 += (a - x2) * (y2 - y1) / (x2 - x1);
        x2 = a;
        c2 = 0;
      }
    }
  }
  return (c1 | c2) == 0;
}

// cv::line(img, p1, p2, 1, 1, LINE_8): clipped to the image when an end lies outside, then the
// 8-connected Bresenham walk of cv::LineIterator (left to right, major axis first).
inline void cv_line(const StepRaster& img, std::int64_t x1, std::int64_t y1, std::int64_t x2, std::int64_t y2) noexcept {
  const std::int64_t n = img.n;
  if (x1 < 0 || x1 >= n || x2 < 0 || x2 >= n || y1 < 0 || y1 >= n || y2 < 0 || y2 >= n) {
    if (!cv_clip_line(n, x1, y1, x2, y2)) return;
  }
  if (x2 < x1) {  // left to right
    std::int64_t t = x1; x1 = x2; x2 = t;
    t = y1; y1 = y2; y2 = t;
  }
  std::int64_t dx = x2 - x1, dy = y2 - y1;
  const std::int64_t sy = dy < 0 ? -1 : 1;
  dy = dy < 0 ? -dy : dy;
  // Major and minor steps as (column, row) increments.
  std::int64_t major_x = 1, major_y = 0, minor_x = 0, minor_y = sy;
  if (dy > dx) {
    const std::int64_t t = dx; dx = dy; dy = t;
    major_x = 0; major_y = sy; minor_x = 1; minor_y = 0;
  }
  std::int64_t err = dx - 2 * dy;
  std::int64_t x = x1, y = y1;
  for (std::int64_t k = 0; k <= dx; ++k) {
    img.set(y, x);
    const bool minor = err < 0;
    err += -2 * dy + (minor ? 2 * dx : 0);
    x += major_x + (minor ? minor_x : 0);
    y += major_y + (minor ? minor_y : 0);
  }
}

// cv::fillPoly(img, [pts], 1) of one integer polygon (x = column, y = row; LINE_8, shift 0):
// each edge drawn as a line, then the even-odd scanline fill of FillEdgeCollection. An edge spans
// rows y0 <= y < y1 with x in 16.16 fixed point stepping by the truncated slope; each row fills
// ceil(left) .. floor(right) between consecutive sorted crossings.
inline void cv_fill_poly(const StepRaster& img, const std::int64_t* px, const std::int64_t* py, int count) noexcept {
  struct Edge { std::int64_t y0, y1, x, dx; };
  Edge edges[8];
  int total = 0;
  for (int k = 0; k < count; ++k) {
    const int prev = k == 0 ? count - 1 : k - 1;
    const std::int64_t x0 = px[prev], y0 = py[prev], x1 = px[k], y1 = py[k];
    cv_line(img, x0, y0, x1, y1);
    if (y0 == y1) continue;
    const std::int64_t fx0 = x0 * 65536, fx1 = x1 * 65536;
    Edge e;
    if (y0 < y1) {
      e = Edge{y0, y1, fx0, 0};
    } else {
      e = Edge{y1, y0, fx1, 0};
    }
    e.dx = (fx1 - fx0) / (y1 - y0);  // truncating, as OpenCV's int64 division
    edges[total++] = e;
  }
  if (total < 2) return;
  const std::int64_t n = img.n;
  std::int64_t ymin = edges[0].y0, ymax = edges[0].y1, xmin = edges[0].x, xmax = edges[0].x;
  for (int k = 0; k < total; ++k) {
    const Edge& e = edges[k];
    const std::int64_t xend = e.x + (e.y1 - e.y0) * e.dx;
    ymin = e.y0 < ymin ? e.y0 : ymin;
    ymax = e.y1 > ymax ? e.y1 : ymax;
    xmin = e.x < xmin ? e.x : xmin;
    xmax = e.x > xmax ? e.x : xmax;
    xmin = xend < xmin ? xend : xmin;
    xmax = xend > xmax ? xend : xmax;
  }
  if (ymax < 0 || ymin >= n || xmax < 0 || xmin >= n * 65536) return;
  const std::int64_t ystart = ymin > 0 ? ymin : 0, yend = ymax < n ? ymax : n;
  for (std::int64_t y = ystart; y < yend; ++y) {
    std::int64_t xs[8];
    int active = 0;
    for (int k = 0; k < total; ++k) {
      const Edge& e = edges[k];
      if (e.y0 <= y && y < e.y1) {
        const std::int64_t x = e.x + (y - e.y0) * e.dx;
        int pos = active++;
        while (pos > 0 && xs[pos - 1] > x) {  // insertion sort
          xs[pos] = xs[pos - 1];
          --pos;
        }
        xs[pos] = x;
      }
    }
    for (int k = 0; k + 1 < active; k += 2) {
      std::int64_t c1 = floor_shift16(xs[k] + 65535), c2 = floor_shift16(xs[k + 1]);
      if (c1 < n && c2 >= 0) {
        c1 = c1 < 0 ? 0 : c1;
        c2 = c2 >= n ? n - 1 : c2;
        for (std::int64_t c = c1; c <= c2; ++c) img.set(y, c);
      }
    }
  }
}

}  // namespace detail

// Fills `out` (steps x size x size, canonical) with the selected boxes of each step by `rule`.
// Errors: a bad grid (check(GridSpec)), a map whose size differs from grid.size or that has no
// storage, a bad box (its index and field, a step outside out.steps), a drawn box whose corners
// lie more than 2^28 cells from the grid. Nothing is written unless every check passes.
template <class S>
Status rasterize(Span<const AgentBox<S>> boxes, OccupancyClasses classes, const GridSpec& grid, RasterRule rule,
                 OccupancyMap out) noexcept {
  VDT_TRY(check(grid));
  if (out.size != grid.size) {
    return Status(Errc::shape_mismatch, "occupancy map is ", out.size, "x", out.size, " cells, the grid ", grid.size,
                  "x", grid.size);
  }
  if (out.steps < 0) return Status(Errc::invalid_argument, "occupancy map has ", out.steps, " steps");
  if (out.data == nullptr && out.elements() != 0) {
    return Status(Errc::invalid_argument, "occupancy map has ", out.steps, " steps but no storage");
  }
  if (rule != RasterRule::cell_centre && rule != RasterRule::stp3 && rule != RasterRule::uniad &&
      rule != RasterRule::vad && rule != RasterRule::bev_planner) {
    return Status(Errc::invalid_argument, "raster rule ", static_cast<unsigned>(rule), " is not a RasterRule");
  }
  if (classes != OccupancyClasses::vehicles && classes != OccupancyClasses::vehicles_and_pedestrians) {
    return Status(Errc::invalid_argument, "occupancy classes ", static_cast<unsigned>(classes),
                  " is not an OccupancyClasses");
  }
  VDT_TRY(check_agent_boxes(boxes, out.steps));
  for (std::size_t k = 0; k < boxes.size(); ++k) {
    if (!class_selected(boxes[k].cls, classes)) continue;
    double c[8];
    detail::box_corners(boxes[k].box, c);
    for (int v = 0; v < 8; ++v) {
      const double q = (c[v] - grid.min) / grid.resolution;
      if (!(std::fabs(q) <= detail::kRasterIndexLimit)) {
        return Status(Errc::out_of_range, "box ", k, ": corner ", v / 2, " lies ", q,
                      " cells from the grid's edge, beyond the rasteriser's 2^28");
      }
    }
  }

  if (out.elements() != 0) std::memset(out.data, 0, out.elements());
  const std::int64_t n = grid.size;
  for (std::size_t k = 0; k < boxes.size(); ++k) {
    const AgentBox<S>& a = boxes[k];
    if (!class_selected(a.cls, classes)) continue;
    const detail::StepRaster img{out.data + static_cast<std::size_t>(a.step) * grid.cells(), n,
                                 detail::rule_layout(rule)};
    double c[8];
    detail::box_corners(a.box, c);
    if (rule == RasterRule::cell_centre) {
      double rows[4], cols[4];
      for (int v = 0; v < 4; ++v) {
        rows[v] = (c[2 * v] - grid.min) / grid.resolution - 0.5;
        cols[v] = (c[2 * v + 1] - grid.min) / grid.resolution - 0.5;
      }
      polygon_cells(rows, cols, 4, [&](std::int64_t r, std::int64_t col) { img.set(r, col); }, n - 1, n - 1);
    } else {
      // cv2 points (column, row) in the builder's own layout; img.set() permutes to canonical.
      const detail::RasterGrid rg = detail::raster_grid(grid);
      std::int64_t px[4], py[4];
      for (int v = 0; v < 4; ++v) detail::builder_point(rule, c[2 * v], c[2 * v + 1], rg.bx, rg.dx, px[v], py[v]);
      detail::cv_fill_poly(img, px, py, 4);
    }
  }
  return {};
}

}  // namespace vdt::eval
