// vdt/eval/collision_raster.hpp: the ego footprint against skimage.draw.polygon for every preset,
// the box and point indices against the references' arithmetic (tools/check_footprint.py, run by
// ctest as eval.raster_oracle), hand-derived cells at boundaries and edges for each indexing, the
// raster permutations, BEV-Planner's heading, float against double, refusals, no allocation.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "alloc_counter.hpp"
#include "vdt/eval/collision_raster.hpp"
#include "vdt/eval/convention.hpp"

namespace ev = vdt::eval;
using Cells = std::vector<std::pair<std::int32_t, std::int32_t>>;

namespace {

ev::MetricConvention preset(const std::string& name) {
  if (name == "uniad") return ev::uniad();
  if (name == "stp3") return ev::stp3();
  if (name == "vad") return ev::vad();
  return ev::bev_planner();
}

ev::EgoFootprint footprint_of(const ev::MetricConvention& conv) {
  ev::EgoFootprint fp;
  const vdt::Status s = make_footprint(conv, fp);
  REQUIRE_MESSAGE(s.is_ok(), s.message());
  return fp;
}

// The oracle file (tools/check_footprint.py's format, see its docstring).
struct Oracle {
  std::map<std::string, Cells> footprint;                  // preset -> (rr, cc)
  std::map<std::string, std::vector<double>> paths;        // case -> x0 y0 x1 y1 ...
  std::map<std::string, std::vector<Cells>> box;           // "preset case" -> per step raster[a][b]
  struct Point { std::int64_t a, b; int inside; };
  std::map<std::string, std::vector<Point>> point;         // "preset case" -> per step

  static const Oracle& get() {
    static const Oracle o = load();
    return o;
  }
  static Oracle load() {
    Oracle o;
    const std::string file = std::string(VDT_GENERATED_DIR) + "/eval_raster_oracle.txt";
    std::ifstream in(file);
    REQUIRE_MESSAGE(in.good(), "run through ctest: eval.raster_oracle writes " << file);
    std::string line;
    auto read_cells = [&](std::size_t count) {
      Cells cells;
      for (std::size_t k = 0; k < count && std::getline(in, line); ++k) {
        std::istringstream ls(line);
        std::int32_t a = 0, b = 0;
        ls >> a >> b;
        cells.emplace_back(a, b);
      }
      return cells;
    };
    while (std::getline(in, line)) {
      std::istringstream ls(line);
      std::string kind;
      ls >> kind;
      if (kind == "footprint") {
        std::string name;
        std::size_t count = 0;
        ls >> name >> count;
        o.footprint[name] = read_cells(count);
      } else if (kind == "path") {
        std::string name;
        std::size_t steps = 0;
        ls >> name >> steps;
        std::vector<double> xy(2 * steps);
        for (double& v : xy) {
          std::string tok;
          ls >> tok;
          v = std::strtod(tok.c_str(), nullptr);
        }
        o.paths[name] = xy;
      } else if (kind == "box") {
        std::string p, c;
        std::size_t t = 0, count = 0;
        ls >> p >> c >> t >> count;
        auto& steps = o.box[p + " " + c];
        REQUIRE(steps.size() == t);
        steps.push_back(read_cells(count));
      } else if (kind == "point") {
        std::string p, c;
        std::size_t t = 0;
        Point pt{0, 0, 0};
        ls >> p >> c >> t >> pt.a >> pt.b >> pt.inside;
        auto& steps = o.point[p + " " + c];
        REQUIRE(steps.size() == t);
        steps.push_back(pt);
      }
    }
    REQUIRE(o.footprint.size() == 4);
    REQUIRE(!o.paths.empty());
    return o;
  }
};

template <class S>
Cells canonical_box_cells(const ev::MetricConvention& conv, const ev::EgoFootprint& fp, const std::vector<S>& path,
                          std::size_t t) {
  Cells cells;
  ev::box_cells(conv, fp, vdt::Span<const S>(path.data(), path.size()), t, [&](std::int32_t i, std::int32_t j) {
    cells.emplace_back(i, j);
    return false;
  });
  return cells;
}

// A steps x N x N canonical raster with the given occupied cells (all steps unless t >= 0).
struct Raster {
  std::int32_t steps, n;
  std::vector<std::uint8_t> data;
  Raster(std::int32_t s, std::int32_t size, std::uint8_t fill = 0)
      : steps(s), n(size), data(static_cast<std::size_t>(s) * static_cast<std::size_t>(size) *
                                    static_cast<std::size_t>(size), fill) {}
  std::uint8_t& at(std::int32_t t, std::int32_t i, std::int32_t j) {
    return data[(static_cast<std::size_t>(t) * static_cast<std::size_t>(n) + static_cast<std::size_t>(i)) *
                    static_cast<std::size_t>(n) + static_cast<std::size_t>(j)];
  }
  ev::OccupancyView view() const { return ev::OccupancyView{data.data(), steps, n}; }
};

// One waypoint's box / point check against a single occupied canonical cell (i, j).
template <class S>
int box_hit(const ev::MetricConvention& conv, S x, S y, std::int32_t i, std::int32_t j) {
  const ev::EgoFootprint fp = footprint_of(conv);
  Raster r(1, conv.grid.size);
  r.at(0, i, j) = 1;
  const S path[2] = {x, y};
  std::uint8_t out[1] = {7};
  ev::box_collisions(conv, fp, vdt::Span<const S>(path, 2), r.view(), vdt::Span<std::uint8_t>(out, 1));
  return out[0];
}
template <class S>
int point_hit(const ev::MetricConvention& conv, S x, S y, std::int32_t i, std::int32_t j) {
  Raster r(1, conv.grid.size);
  r.at(0, i, j) = 1;
  const S path[2] = {x, y};
  std::uint8_t out[1] = {7};
  ev::point_collisions(conv, vdt::Span<const S>(path, 2), r.view(), vdt::Span<std::uint8_t>(out, 1));
  return out[0];
}
// The point check's cell as a (i, j) pair, found by scanning: every cell but one empty... too slow
// at 1000^2; instead the expected cell is checked hit and its neighbours missed.
template <class S>
void check_point_cell(const ev::MetricConvention& conv, S x, S y, std::int32_t i, std::int32_t j) {
  CAPTURE(conv.name);
  CAPTURE(x);
  CAPTURE(y);
  CHECK(point_hit(conv, x, y, i, j) == 1);
  const std::int32_t n = conv.grid.size;
  for (int di = -1; di <= 1; ++di) {
    for (int dj = -1; dj <= 1; ++dj) {
      if ((di == 0 && dj == 0) || i + di < 0 || j + dj < 0 || i + di >= n || j + dj >= n) continue;
      CHECK(point_hit(conv, x, y, i + di, j + dj) == 0);
    }
  }
}
// A point check that must skip the waypoint: a full raster reads 0.
template <class S>
int point_on_full(const ev::MetricConvention& conv, S x, S y) {
  Raster r(1, conv.grid.size, 1);
  const S path[2] = {x, y};
  std::uint8_t out[1] = {7};
  ev::point_collisions(conv, vdt::Span<const S>(path, 2), r.view(), vdt::Span<std::uint8_t>(out, 1));
  return out[0];
}

}  // namespace

TEST_CASE("raster: the ego footprint is skimage.draw.polygon's, cell for cell, for every preset") {
  const Oracle& o = Oracle::get();
  for (const char* name : {"uniad", "stp3", "vad", "bev_planner"}) {
    CAPTURE(name);
    const ev::EgoFootprint fp = footprint_of(preset(name));
    const Cells& want = o.footprint.at(name);
    REQUIRE(fp.count == want.size());
    for (std::size_t k = 0; k < fp.count; ++k) {
      CHECK(fp.rr[k] == want[k].first);
      CHECK(fp.cc[k] == want[k].second);
    }
  }
  // The references' 0.5 m footprint: rows 97..104 (lon 96.416 .. 104.584), cols 98..101 (lat
  // 97.65 .. 101.35): 8 x 4 = 32. BEV-Planner's 0.1 m one with the 0.5 + 0.985793 m offset: lon
  // 493.94 .. 534.78 -> rows 494..534, lat 490.25 .. 508.75 -> cols 491..508: 41 x 18 = 738.
  CHECK(footprint_of(ev::stp3()).count == 32);
  CHECK(footprint_of(ev::bev_planner()).count == 738);
}

TEST_CASE("raster: box and point indices are the references', for every preset and oracle path, float and double") {
  const Oracle& o = Oracle::get();
  for (const char* name : {"uniad", "stp3", "vad", "bev_planner"}) {
    const ev::MetricConvention conv = preset(name);
    const ev::EgoFootprint fp = footprint_of(conv);
    const std::int32_t n = conv.grid.size;
    for (const auto& entry : o.paths) {  // no structured binding: clang 14 cannot capture one
      const std::string& pcase = entry.first;
      const std::vector<double>& xy = entry.second;
      CAPTURE(name);
      CAPTURE(pcase);
      std::vector<float> xyf(xy.size());
      for (std::size_t k = 0; k < xy.size(); ++k) xyf[k] = static_cast<float>(xy[k]);
      const std::size_t steps = xy.size() / 2;
      const auto& boxes = o.box.at(std::string(name) + " " + pcase);
      const auto& points = o.point.at(std::string(name) + " " + pcase);
      REQUIRE(boxes.size() == steps);
      REQUIRE(points.size() == steps);
      for (std::size_t t = 0; t < steps; ++t) {
        CAPTURE(t);
        Cells want;
        for (const auto& [a, b] : boxes[t]) {
          std::int32_t i = 0, j = 0;
          ev::reference_to_canonical(conv.indexing, n, a, b, i, j);
          want.emplace_back(i, j);
        }
        CHECK(canonical_box_cells(conv, fp, xy, t) == want);
        CHECK(canonical_box_cells(conv, fp, xyf, t) == want);
      }
      // Point check: the oracle's cell is the only one read at its step; a skipped step reads
      // nothing (a full raster gives 0).
      Raster only(static_cast<std::int32_t>(steps), n), all_but(static_cast<std::int32_t>(steps), n, 1),
          full(static_cast<std::int32_t>(steps), n, 1);
      for (std::size_t t = 0; t < steps; ++t) {
        if (points[t].inside == 0) continue;
        std::int32_t i = 0, j = 0;
        ev::reference_to_canonical(conv.indexing, n, static_cast<std::int32_t>(points[t].a),
                                   static_cast<std::int32_t>(points[t].b), i, j);
        only.at(static_cast<std::int32_t>(t), i, j) = 1;
        all_but.at(static_cast<std::int32_t>(t), i, j) = 0;
      }
      std::vector<std::uint8_t> got_only(steps), got_all_but(steps), got_full(steps), got_f(steps);
      ev::point_collisions(conv, vdt::Span<const double>(xy), only.view(), vdt::Span<std::uint8_t>(got_only));
      ev::point_collisions(conv, vdt::Span<const float>(xyf), only.view(), vdt::Span<std::uint8_t>(got_f));
      ev::point_collisions(conv, vdt::Span<const double>(xy), all_but.view(), vdt::Span<std::uint8_t>(got_all_but));
      ev::point_collisions(conv, vdt::Span<const double>(xy), full.view(), vdt::Span<std::uint8_t>(got_full));
      for (std::size_t t = 0; t < steps; ++t) {
        CAPTURE(t);
        CHECK(got_only[t] == points[t].inside);
        CHECK(got_f[t] == points[t].inside);
        CHECK(got_all_but[t] == 0);
        CHECK(got_full[t] == points[t].inside);
      }
    }
  }
}

// Hand-derived cells. At 0.5 m: dx = 0.5, bx = -49.75 (both exact in float), N = 200; canonical
// cell i spans x in [-50 + 0.5 i, -49.5 + 0.5 i), so x = 0 is the boundary between cells 99 and 100.
TEST_CASE("raster: point check cells by hand, each indexing") {
  // stp3: row = trunc((x + 49.75) / 0.5) = trunc(2x + 99.5): the references' boundaries sit at
  // x = 0.25 + 0.5 k, half a cell off the grid's (bx is a cell centre and .long() truncates).
  const ev::MetricConvention s = ev::stp3();
  check_point_cell(s, 0.25, 0.25, 100, 100);      // 2*0.25 + 99.5 = 100.0 exactly -> 100
  check_point_cell(s, 0.2499, -0.25, 99, 99);     // 99.9998 -> 99; -0.5 + 99.5 = 99.0 -> 99
  check_point_cell(s, 0.0, 0.75, 99, 101);        // the grid boundary x = 0: 99.5 -> 99; 101.0 -> 101
  check_point_cell(s, 0.5, 0.1, 100, 99);         // half a cell past: 100.5 -> 100; 99.7 -> 99
  check_point_cell(s, 50.0, 0.0, 199, 99);        // 199.5 -> 199: the far edge itself still inside
  check_point_cell(s, -50.2, 0.0, 0, 99);         // -0.9 truncates to 0: beyond the near edge, cell 0
  check_point_cell(s, -49.8, 49.9, 0, 199);       // -0.1 -> 0; 199.3 -> 199
  CHECK(point_on_full(s, 50.25, 0.0) == 0);       // 200.0 -> 200 >= N: skipped
  CHECK(point_on_full(s, -50.25, 0.0) == 0);      // -1.0 -> -1: skipped
  CHECK(point_on_full(s, 0.0, 51.0) == 0);        // col 201.5 -> 201: skipped
  CHECK(point_on_full(s, -50.24, 0.0) == 1);      // -0.98 -> 0: kept (the trunc quirk)
  // uniad: col = trunc((-y + 49.75) / 0.5) = trunc(99.5 - 2y), canonical j = 199 - col: lateral
  // boundaries at the same places, but trunc keeps the other side: y = 0.1 -> col 99 -> j 100
  // (stp3: 99), y = -0.1 -> col 99 -> j 100 (stp3 trunc(99.3) = 99).
  const ev::MetricConvention u = ev::uniad();
  check_point_cell(u, 0.25, 0.25, 100, 100);      // col trunc(99.0) = 99 -> j 100
  check_point_cell(u, 0.5, 0.1, 100, 100);        // col trunc(99.3) = 99 -> j 100
  check_point_cell(u, 0.5, -0.1, 100, 100);       // col trunc(99.7) = 99 -> j 100
  check_point_cell(u, 0.0, 49.9, 99, 199);        // col trunc(-0.3) = 0 -> j 199 (trunc quirk, left edge)
  CHECK(point_on_full(u, 0.0, 50.25) == 0);       // col -1.0 -> -1: skipped
  // vad: h = 49.75 / 2 = 24.875; row = trunc((24.875 - x) / 0.5), col = trunc((24.875 - y) / 0.5),
  // canonical (199 - row, 199 - col): the origin reads (199 - 49, 199 - 49) = (150, 150), i.e. 25 m
  // ahead and 25 m left (VAD's -bx/2, kept).
  const ev::MetricConvention v = ev::vad();
  check_point_cell(v, 0.0, 0.0, 150, 150);        // 49.75 -> 49
  check_point_cell(v, 0.375, -0.125, 150, 149);   // (24.5 / 0.5) = 49 -> 150; 25.0 / 0.5 = 50 -> 149
  check_point_cell(v, 24.875, 0.0, 199, 150);     // row 0 -> i 199
  check_point_cell(v, 25.2, 0.0, 199, 150);       // row trunc(-0.65) = 0: still inside
  CHECK(point_on_full(v, 25.375, 0.0) == 0);      // row -1.0: skipped
  CHECK(point_on_full(v, -75.2, 0.0) == 0);       // row trunc(200.15) = 200: skipped (x = -75 m)
  check_point_cell(v, -75.0, 0.0, 0, 150);        // row trunc(199.75) = 199 -> i 0
  // bev_planner (0.1 m): dx = float(0.1), bx = float(-49.95); xi = trunc((x + 49.95) / 0.1), read at
  // raster[yi][xi] -> canonical (xi, yi). float(-49.95) = -49.950000762939453, float(0.1) =
  // 0.100000001490116: x = 0 -> 49.950000762939453 / 0.1000000015 = 499.50000 -> 499.
  const ev::MetricConvention b = ev::bev_planner();
  check_point_cell(b, 0.0, 0.0, 499, 499);
  check_point_cell(b, 0.06, -0.06, 500, 498);     // 500.1 -> 500; 498.9 -> 498
  check_point_cell(b, 49.99, -49.99, 999, 0);     // 999.4 -> 999; -0.4 -> 0 (trunc quirk)
  CHECK(point_on_full(b, 50.1, 0.0) == 0);        // 1000.5 -> 1000: skipped
  CHECK(point_on_full(b, 0.0, -50.1) == 0);       // -1.5 -> -1: skipped
}

TEST_CASE("raster: box check cells by hand, each indexing") {
  // stp3 at the origin: r = trunc(0 + rr) = rr in 97..104, c = cc in 98..101 (the footprint).
  const ev::MetricConvention s = ev::stp3();
  CHECK(box_hit(s, 0.0, 0.0, 97, 98) == 1);
  CHECK(box_hit(s, 0.0, 0.0, 104, 101) == 1);
  CHECK(box_hit(s, 0.0, 0.0, 105, 101) == 0);
  CHECK(box_hit(s, 0.0, 0.0, 96, 98) == 0);
  CHECK(box_hit(s, 0.0, 0.0, 100, 97) == 0);
  CHECK(box_hit(s, 0.0, 0.0, 100, 102) == 0);
  // x = 0.5 (qx = 1, a cell boundary): rows 98..105; x = 0.25 (half a cell): trunc(0.5 + rr) = rr.
  CHECK(box_hit(s, 0.5, 0.0, 105, 100) == 1);
  CHECK(box_hit(s, 0.5, 0.0, 97, 100) == 0);
  CHECK(box_hit(s, 0.25, 0.0, 97, 100) == 1);
  CHECK(box_hit(s, 0.25, 0.0, 105, 100) == 0);
  CHECK(box_hit(s, 0.75, 0.0, 98, 100) == 1);  // trunc(1.5 + rr) = rr + 1
  // Grid edge: x = 49 (qx = 98): rows 195..202 clipped to 195..199; x = 60: every row clips to 199.
  CHECK(box_hit(s, 49.0, 0.0, 199, 100) == 1);
  CHECK(box_hit(s, 49.0, 0.0, 194, 100) == 0);
  CHECK(box_hit(s, 60.0, 0.0, 199, 100) == 1);
  CHECK(box_hit(s, 60.0, 0.0, 198, 100) == 0);
  // x = -50.3 (qx = -100.6): trunc(-3.6 .. 3.4) = -3..3, clipped 0..3; rr = 100 gives
  // trunc(-0.6) = 0 (the trunc quirk; clipping hides it in the box check).
  CHECK(box_hit(s, -50.3, 0.0, 3, 100) == 1);
  CHECK(box_hit(s, -50.3, 0.0, 4, 100) == 0);
  // Beyond int32 (qx = 2e10): numpy's astype(np.int32) yields INT32_MIN on x86-64, which the clip
  // sends to row 0, not 199; at qx = 2e9 (< 2^31) it is an ordinary clip to 199.
  CHECK(box_hit(s, 1.0e10, 0.0, 0, 100) == 1);
  CHECK(box_hit(s, 1.0e10, 0.0, 199, 100) == 0);
  CHECK(box_hit(s, 1.0e9, 0.0, 199, 100) == 1);
  CHECK(box_hit(s, 1.0e9, 0.0, 0, 100) == 0);
  // uniad: c = trunc(-qy + cc), j = 199 - c. y = 0: j = 199 - cc in 98..101 (the footprint is
  // symmetric). y = 0.25 (qy = 0.5): c = trunc(cc - 0.5) = cc - 1 -> j in 99..102 (stp3: cc -> 98..101).
  const ev::MetricConvention u = ev::uniad();
  CHECK(box_hit(u, 0.0, 0.0, 100, 98) == 1);
  CHECK(box_hit(u, 0.0, 0.0, 100, 102) == 0);
  CHECK(box_hit(u, 0.0, 0.25, 100, 102) == 1);
  CHECK(box_hit(u, 0.0, 0.25, 100, 98) == 0);
  CHECK(box_hit(s, 0.0, 0.25, 100, 102) == 0);
  CHECK(box_hit(s, 0.0, 0.25, 100, 98) == 1);
  // vad: r = trunc(200 - (qx + rr)), i = 199 - r. x = 0: r = 200 - rr -> i = rr - 1 in 96..103,
  // one cell behind ST-P3's box; x = 0.25 (qx = 0.5): r = trunc(199.5 - rr) = 199 - rr -> i = rr.
  const ev::MetricConvention v = ev::vad();
  CHECK(box_hit(v, 0.0, 0.0, 96, 100) == 1);
  CHECK(box_hit(v, 0.0, 0.0, 104, 100) == 0);
  CHECK(box_hit(v, 0.25, 0.0, 97, 100) == 1);
  CHECK(box_hit(v, 0.25, 0.0, 96, 100) == 0);
  CHECK(box_hit(v, 0.25, 0.0, 104, 100) == 1);
  // vad at the back edge: x = -52 (qx = -104): r = trunc(304 - rr) = 200..207 -> clipped 199 -> i 0.
  CHECK(box_hit(v, -52.0, 0.0, 0, 100) == 1);
  CHECK(box_hit(v, -52.0, 0.0, 1, 100) == 0);
  // bev_planner at the origin, heading 0 (step < 1 m): forward r = rr in 494..534, lateral c = cc in
  // 491..508, canonical (r, c).
  const ev::MetricConvention b = ev::bev_planner();
  CHECK(box_hit(b, 0.0, 0.0, 494, 491) == 1);
  CHECK(box_hit(b, 0.0, 0.0, 534, 508) == 1);
  CHECK(box_hit(b, 0.0, 0.0, 535, 500) == 0);
  CHECK(box_hit(b, 0.0, 0.0, 493, 500) == 0);
  CHECK(box_hit(b, 0.0, 0.0, 500, 490) == 0);
  CHECK(box_hit(b, 0.0, 0.0, 500, 509) == 0);
}

TEST_CASE("raster: BEV-Planner turns the box with the step heading; steps under 1 m keep heading 0") {
  const ev::MetricConvention b = ev::bev_planner();
  ev::MetricConvention flat = b;
  flat.heading = ev::EgoHeading::axis_aligned;
  const ev::EgoFootprint fp = footprint_of(b);
  // A left turn: step 4 moves (0, 2) m, heading 90 degrees. The turned box spans x in 5.2 +- 0.925
  // and y in 5.5 + [-0.556, 3.528]; the axis-aligned one x in 5.2 + [-0.556, 3.528], y in 5.5 +-
  // 0.925. (x, y) = (5.0, 8.5) -> canonical (550, 585) is in the turned box only; (8.0, 5.5) ->
  // (580, 555) in the axis-aligned one only (both several cells from any edge).
  const std::vector<double> turn = {2.0, 0.0, 4.0, 0.0, 5.0, 1.5, 5.2, 3.5, 5.2, 5.5};
  Raster r(5, 1000);
  r.at(4, 550, 585) = 1;
  std::uint8_t out[5] = {}, out_flat[5] = {};
  ev::box_collisions(b, fp, vdt::Span<const double>(turn), r.view(), vdt::Span<std::uint8_t>(out, 5));
  ev::box_collisions(flat, fp, vdt::Span<const double>(turn), r.view(), vdt::Span<std::uint8_t>(out_flat, 5));
  CHECK(out[4] == 1);
  CHECK(out_flat[4] == 0);
  r.at(4, 550, 585) = 0;
  r.at(4, 580, 555) = 1;
  ev::box_collisions(b, fp, vdt::Span<const double>(turn), r.view(), vdt::Span<std::uint8_t>(out, 5));
  ev::box_collisions(flat, fp, vdt::Span<const double>(turn), r.view(), vdt::Span<std::uint8_t>(out_flat, 5));
  CHECK(out[4] == 0);
  CHECK(out_flat[4] == 1);
  for (int t = 0; t < 4; ++t) CHECK(out[t] == 0);  // steps 0-3 have no occupied cell
  // Steps shorter than heading_min_step = 1 m keep heading 0: the same cells as axis_aligned.
  const std::vector<double> slow = {0.3, 0.2, 0.6, 0.5, 0.9, 0.9, 1.2, 1.4, 1.3, 2.1, 1.25, 2.8};
  for (std::size_t t = 0; t < 6; ++t) CHECK(canonical_box_cells(b, fp, slow, t) == canonical_box_cells(flat, fp, slow, t));
  // At exactly 1 m the heading applies (the reference's `norm < 1`): (0, 1) turns by 90 degrees,
  // (0, 0.999) does not.
  const std::vector<double> one = {0.0, 1.0}, under = {0.0, 0.999};
  CHECK(canonical_box_cells(b, fp, one, 0) != canonical_box_cells(flat, fp, one, 0));
  CHECK(canonical_box_cells(b, fp, under, 0) == canonical_box_cells(flat, fp, under, 0));
  // Turned by 90 degrees the footprint has the same cell count but spans 18 rows (forward) and 41
  // columns (lateral) instead of 41 x 18.
  const Cells turned = canonical_box_cells(b, fp, one, 0);
  std::int32_t imin = 1 << 30, imax = -1, jmin = 1 << 30, jmax = -1;
  for (const auto& [i, j] : turned) {
    imin = std::min(imin, i), imax = std::max(imax, i), jmin = std::min(jmin, j), jmax = std::max(jmax, j);
  }
  CHECK(imax - imin + 1 == 18);
  CHECK(jmax - jmin + 1 == 41);
}

TEST_CASE("raster: the reference layouts are permutations; checks agree through reference_to_canonical") {
  const std::int32_t n = 7, steps = 2;
  Raster canon(steps, n);
  for (std::size_t k = 0; k < canon.data.size(); ++k) canon.data[k] = static_cast<std::uint8_t>((k * 37 + 11) % 5);
  for (auto ix : {ev::RasterIndexing::stp3, ev::RasterIndexing::uniad, ev::RasterIndexing::vad,
                  ev::RasterIndexing::bev_planner}) {
    CAPTURE(static_cast<int>(ix));
    std::vector<std::uint8_t> ref(canon.data.size()), back(canon.data.size());
    REQUIRE(ev::canonical_to_reference_raster(ix, canon.view(), vdt::Span<std::uint8_t>(ref)).is_ok());
    std::vector<int> seen(static_cast<std::size_t>(n * n), 0);
    for (std::int32_t t = 0; t < steps; ++t) {
      for (std::int32_t r = 0; r < n; ++r) {
        for (std::int32_t c = 0; c < n; ++c) {
          std::int32_t i = 0, j = 0, r2 = 0, c2 = 0;
          ev::reference_to_canonical(ix, n, r, c, i, j);
          REQUIRE((i >= 0 && i < n && j >= 0 && j < n));
          ev::canonical_to_reference(ix, n, i, j, r2, c2);
          CHECK(r2 == r);
          CHECK(c2 == c);
          if (t == 0) ++seen[static_cast<std::size_t>(i * n + j)];
          CHECK(ref[static_cast<std::size_t>((t * n + r) * n + c)] == canon.at(t, i, j));
        }
      }
    }
    for (int count : seen) CHECK(count == 1);  // a bijection
    REQUIRE(ev::reference_to_canonical_raster(ix, vdt::Span<const std::uint8_t>(ref), steps, n,
                                              vdt::Span<std::uint8_t>(back)).is_ok());
    CHECK(back == canon.data);
  }
  // Read on a reference-layout raster at the oracle's (a, b), the reference's box check agrees with
  // box_collisions on the canonical raster the layout permutes, for every preset and oracle path.
  const Oracle& o = Oracle::get();
  for (const char* name : {"uniad", "stp3", "vad"}) {
    const ev::MetricConvention conv = preset(name);
    const ev::EgoFootprint fp = footprint_of(conv);
    const std::int32_t N = conv.grid.size;
    for (const auto& entry : o.paths) {  // no structured binding: clang 14 cannot capture one
      const std::string& pcase = entry.first;
      const std::vector<double>& xy = entry.second;
      CAPTURE(name);
      CAPTURE(pcase);
      const auto steps_n = static_cast<std::int32_t>(xy.size() / 2);
      Raster c(steps_n, N);
      // a sparse pseudo-random canonical occupancy, then the reference's view of it
      for (std::size_t k = 0; k < c.data.size(); ++k) c.data[k] = ((k * 2654435761u) >> 7) % 97 == 0 ? 1 : 0;
      std::vector<std::uint8_t> ref(c.data.size());
      REQUIRE(ev::canonical_to_reference_raster(conv.indexing, c.view(), vdt::Span<std::uint8_t>(ref)).is_ok());
      std::vector<std::uint8_t> got(static_cast<std::size_t>(steps_n));
      ev::box_collisions(conv, fp, vdt::Span<const double>(xy), c.view(), vdt::Span<std::uint8_t>(got));
      const auto& boxes = o.box.at(std::string(name) + " " + pcase);
      for (std::int32_t t = 0; t < steps_n; ++t) {
        int any = 0;
        for (const auto& [a, b] : boxes[static_cast<std::size_t>(t)]) {
          any |= ref[(static_cast<std::size_t>(t) * static_cast<std::size_t>(N) + static_cast<std::size_t>(a)) *
                         static_cast<std::size_t>(N) + static_cast<std::size_t>(b)];
        }
        CHECK(got[static_cast<std::size_t>(t)] == any);
      }
    }
  }
}

TEST_CASE("raster: float and double inputs agree where the double is a float; other doubles round first") {
  for (const char* name : {"uniad", "stp3", "vad", "bev_planner"}) {
    CAPTURE(name);
    const ev::MetricConvention conv = preset(name);
    const ev::EgoFootprint fp = footprint_of(conv);
    // float-representable waypoints on and between cell boundaries
    std::vector<float> pf;
    for (int k = 0; k < 12; ++k) pf.push_back(static_cast<float>(-60 + 11 * k) * 0.125f + 0.05f * static_cast<float>(k % 3));
    const std::vector<double> pd(pf.begin(), pf.end());
    for (std::size_t t = 0; t < pf.size() / 2; ++t) {
      CHECK(canonical_box_cells(conv, fp, pf, t) == canonical_box_cells(conv, fp, pd, t));
    }
    // 0.25 + 1e-12 rounds to the float 0.25 first, as the references' float32 tensors do: it lands
    // where 0.25 lands (0.25 is a reference cell boundary at 0.5 m), not past it.
    const std::vector<double> near = {0.25 + 1e-12, 0.25 - 1e-12}, exact = {0.25, 0.25};
    CHECK(canonical_box_cells(conv, fp, near, 0) == canonical_box_cells(conv, fp, exact, 0));
  }
  CHECK(point_hit(ev::stp3(), 0.25 - 1e-12, 0.0, 100, 99) == 1);  // float(0.25 - 1e-12) = 0.25 -> row 100
}

TEST_CASE("raster: refusals and defensive behaviour, no allocation") {
  ev::EgoFootprint fp;
  ev::MetricConvention c = ev::stp3();
  c.grid.resolution = 0.05;  // 82 x 37 = 3034 cells > 1024
  vdt::Status s = make_footprint(c, fp);
  CHECK(s.code() == vdt::Errc::capacity_exceeded);
  CHECK(std::string(s.message()).find("EgoFootprint::capacity = 1024") != std::string::npos);
  CHECK(fp.count == 0);
  c = ev::stp3();
  c.ego_length = std::nan("");
  s = make_footprint(c, fp);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(s.message()).find("ego_length nan") != std::string::npos);
  c = ev::stp3();
  c.grid.resolution = 0.0;
  CHECK(make_footprint(c, fp).code() == vdt::Errc::invalid_argument);  // check(grid)'s message
  c = ev::stp3();
  c.grid.min = 100.0;  // the box lies at negative indices: skimage clips it away entirely
  s = make_footprint(c, fp);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(s.message()).find("covers no cell") != std::string::npos);

  // A view of the wrong size is not read: every step 0.
  const ev::MetricConvention conv = ev::stp3();
  const ev::EgoFootprint good = footprint_of(conv);
  Raster small(2, 50, 1);
  const double path[4] = {0.0, 0.0, 1.0, 0.0};
  std::uint8_t out[2] = {9, 9};
  ev::box_collisions(conv, good, vdt::Span<const double>(path, 4), small.view(), vdt::Span<std::uint8_t>(out, 2));
  CHECK((out[0] == 0 && out[1] == 0));
  ev::point_collisions(conv, vdt::Span<const double>(path, 4), ev::OccupancyView{}, vdt::Span<std::uint8_t>(out, 2));
  CHECK((out[0] == 0 && out[1] == 0));

  // Any finite or infinite waypoint, NaN too, gives a defined answer (UBSan builds check the casts);
  // the checks allocate nothing.
  Raster full(6, 200, 1);
  const double wild[12] = {1e308, -1e308, std::numeric_limits<double>::infinity(), 0.0, std::nan(""), 1.0,
                           -3.5e38, 3.5e38, 2147483648.0, -2147483649.0, 5e-324, -0.0};
  std::uint8_t box[6] = {}, pt[6] = {};
  ev::MetricConvention bp = ev::bev_planner();
  bp.grid = conv.grid;  // the rotated path on the 0.5 m grid
  const ev::EgoFootprint bfp = footprint_of(bp);
  vdt::testing::AllocationScope scope;
  for (const ev::MetricConvention& k : {ev::stp3(), ev::uniad(), ev::vad(), bp}) {
    const ev::EgoFootprint& f = k.indexing == ev::RasterIndexing::bev_planner ? bfp : good;
    ev::box_collisions(k, f, vdt::Span<const double>(wild, 12), full.view(), vdt::Span<std::uint8_t>(box, 6));
    ev::point_collisions(k, vdt::Span<const double>(wild, 12), full.view(), vdt::Span<std::uint8_t>(pt, 6));
    for (int t = 0; t < 6; ++t) CHECK(box[t] == 1);  // clipped onto the full grid: always a hit
    CHECK(pt[4] == 0);                               // (NaN, 1.0) never lands in range
    CHECK(pt[5] == 1);                               // (5e-324, -0.0) is the origin
  }
  CHECK(scope.counts().total() == 0);
}

TEST_CASE("raster: numpy's round (half to even) and astype(int32) + clip, as BEV-Planner's footprint uses them") {
  // np.round([0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 2.4999999999999996, 1e17]) =
  // [0, 2, 2, -0, -2, -2, 2, 1e17]
  using ev::detail::round_half_even;
  CHECK(round_half_even(0.5) == 0.0);
  CHECK(round_half_even(1.5) == 2.0);
  CHECK(round_half_even(2.5) == 2.0);
  CHECK(round_half_even(-0.5) == 0.0);
  CHECK(round_half_even(-1.5) == -2.0);
  CHECK(round_half_even(-2.5) == -2.0);
  CHECK(round_half_even(2.4999999999999996) == 2.0);
  CHECK(round_half_even(1e17) == 1e17);
  CHECK(std::isnan(round_half_even(std::nan(""))));
  // np.clip(np.array([...]).astype(np.int32), 0, 199) on x86-64: out of int32 -> INT32_MIN -> 0
  using ev::detail::trunc_clip;
  CHECK(trunc_clip(-0.9, 200) == 0);
  CHECK(trunc_clip(198.99, 200) == 198);
  CHECK(trunc_clip(2147483647.5, 200) == 199);
  CHECK(trunc_clip(2147483648.0, 200) == 0);
  CHECK(trunc_clip(-2147483648.9, 200) == 0);
  CHECK(trunc_clip(std::numeric_limits<double>::infinity(), 200) == 0);
}
