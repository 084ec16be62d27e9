// tests/eval/test_boxes.cpp - box.hpp, collision_exact.hpp and occupancy.hpp against independent
// oracles (tools/gen_eval_boxes_reference.py: shapely's Polygon.intersects, skimage.draw.polygon,
// cv2.fillPoly on np.round-ed corners), plus hand-built cases: corner order, touching, class
// selection, the heading rule, bad input and no allocation.
#include <doctest/doctest.h>

#include <algorithm>
#include <cfenv>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "vdt/eval/box.hpp"
#include "vdt/eval/collision_exact.hpp"
#include "vdt/eval/occupancy.hpp"

namespace {

using vdt::Span;
using vdt::eval::AgentBox;
using vdt::eval::BoxClass;
using vdt::eval::GridSpec;
using vdt::eval::OccupancyClasses;
using vdt::eval::OccupancyMap;
using vdt::eval::OrientedBox;
using vdt::eval::RasterRule;

const char* const kReference = VDT_GENERATED_DIR "/eval_boxes/reference.txt";

// The generator's lines, one case a line, split into tokens.
std::vector<std::vector<std::string>> read_cases(const char* kind) {
  std::ifstream in(kReference);
  REQUIRE_MESSAGE(in.good(), "missing ", std::string(kReference), " (run ctest: eval.generate_boxes_reference makes it)");
  std::vector<std::vector<std::string>> cases;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream words(line);
    std::vector<std::string> tokens;
    std::string w;
    while (words >> w) tokens.push_back(w);
    if (!tokens.empty() && tokens[0] == kind) cases.push_back(std::move(tokens));
  }
  return cases;
}

struct Tokens {
  const std::vector<std::string>& t;
  std::size_t pos = 1;
  double real() { return std::strtod(t.at(pos++).c_str(), nullptr); }  // float.hex is read exactly
  long integer() { return std::strtol(t.at(pos++).c_str(), nullptr, 10); }
  const std::string& word() { return t.at(pos++); }
};

template <class S>
const char* type_name() {
  return sizeof(S) == sizeof(float) ? "float" : "double";
}

template <class S>
OrientedBox<S> read_box(Tokens& in, bool& exact_in_s) {
  double v[5];
  for (double& x : v) {
    x = in.real();
    exact_in_s = exact_in_s && static_cast<double>(static_cast<S>(x)) == x;
  }
  return OrientedBox<S>{static_cast<S>(v[0]), static_cast<S>(v[1]), static_cast<S>(v[2]), static_cast<S>(v[3]),
                        static_cast<S>(v[4])};
}

template <class S>
AgentBox<S> read_agent(Tokens& in) {
  const auto step = static_cast<std::int32_t>(in.integer());
  const auto cls = static_cast<BoxClass>(in.integer());
  bool exact = true;
  const OrientedBox<S> box = read_box<S>(in, exact);
  REQUIRE(exact);  // the generator draws float32-representable agents
  return AgentBox<S>{step, cls, box};
}

// The expected cells of one step as a flag per cell, from COUNT (START LENGTH)*COUNT.
std::vector<std::uint8_t> read_cells(Tokens& in, std::size_t cells) {
  std::vector<std::uint8_t> out(cells, 0);
  const long runs = in.integer();
  for (long r = 0; r < runs; ++r) {
    const long start = in.integer(), length = in.integer();
    REQUIRE(start >= 0);
    REQUIRE(static_cast<std::size_t>(start + length) <= cells);
    for (long c = start; c < start + length; ++c) out[static_cast<std::size_t>(c)] = 1;
  }
  return out;
}

constexpr RasterRule kRules[5] = {RasterRule::cell_centre, RasterRule::stp3, RasterRule::uniad, RasterRule::vad,
                                   RasterRule::bev_planner};

RasterRule rule_named(const std::string& name) {
  for (RasterRule r : kRules) {
    if (vdt::eval::to_string(r) == name) return r;
  }
  FAIL("unknown raster rule ", name);
  return RasterRule::cell_centre;
}

template <class S>
void check_overlap_parity() {
  const auto cases = read_cases("overlap");
  REQUIRE(cases.size() > 7000);
  std::size_t compared = 0, touching = 0, near = 0, near_agree = 0, skipped = 0, mismatches = 0;
  for (const auto& c : cases) {
    Tokens in{c};
    bool exact = true;
    const OrientedBox<S> a = read_box<S>(in, exact), b = read_box<S>(in, exact);
    const bool expect = in.integer() == 1;
    const long flag = in.integer();
    if (!exact) {  // a near-touching pair placed in double: not the same pair in float
      ++skipped;
      continue;
    }
    const bool got = vdt::eval::boxes_overlap(a, b);
    CHECK(vdt::eval::boxes_overlap(b, a) == got);  // symmetric
    if (flag == 1) {
      // Within 1e-9 m of touching: the corners are rounded to double (about 1e-15 m here) and the
      // projections add a few roundings, so the answer there is decided by rounding, in shapely as
      // in SAT; counted, not asserted.
      ++near;
      near_agree += got == expect ? 1 : 0;
      continue;
    }
    ++compared;
    touching += flag == 2 ? 1 : 0;
    if (got != expect) {
      ++mismatches;
      INFO("pair ", compared, ": ", c[1], " ", c[2], " ... shapely ", expect, ", vdt ", got);
      CHECK(got == expect);
    }
  }
  MESSAGE(std::string(type_name<S>()), ": boxes_overlap agrees with shapely on ", compared - mismatches,
          " of ", compared, " pairs (", touching, " exactly touching); ", near_agree, " of ", near,
          " pairs within 1e-9 m of touching agree (not asserted); ", skipped, " double-only pairs skipped");
  CHECK(mismatches == 0);
  CHECK(touching == 200);
}

template <class S>
void check_raster_parity() {
  const auto cases = read_cases("raster");
  REQUIRE(cases.size() >= 6000);
  std::size_t boxes[5] = {0, 0, 0, 0, 0}, exact[5] = {0, 0, 0, 0, 0};
  std::vector<std::uint8_t> map;
  for (const auto& c : cases) {
    Tokens in{c};
    const RasterRule rule = rule_named(in.word());
    GridSpec grid;
    grid.min = in.real();
    grid.resolution = in.real();
    grid.size = static_cast<std::int32_t>(in.integer());
    bool representable = true;
    const AgentBox<S> box{0, BoxClass::vehicle, read_box<S>(in, representable)};
    REQUIRE(representable);
    const std::vector<std::uint8_t> expect = read_cells(in, grid.cells());
    map.assign(grid.cells(), 7);  // rasterize() must clear it
    const vdt::Status status =
        vdt::eval::rasterize(Span<const AgentBox<S>>(&box, 1), OccupancyClasses::vehicles, grid, rule,
                             OccupancyMap{map.data(), 1, grid.size});
    REQUIRE_MESSAGE(status.is_ok(), status.message());
    const auto r = static_cast<std::size_t>(rule);
    ++boxes[r];
    if (map == expect) {
      ++exact[r];
    } else {
      std::size_t differ = 0;
      for (std::size_t k = 0; k < map.size(); ++k) differ += map[k] != expect[k] ? 1 : 0;
      INFO(c[1], " grid ", c[2], " ", c[3], " ", c[4], " box ", c[5], " ", c[6], " ", c[7], " ", c[8], " ", c[9], ": ",
           differ, " cells differ");
      CHECK(map == expect);
    }
  }
  MESSAGE(std::string(type_name<S>()), ": cell_centre matches skimage.draw.polygon on ", exact[0], " of ",
          boxes[0], " boxes; the builders match their upstream builder (own layout, cv2.fillPoly, permuted) on: stp3 ",
          exact[1], " of ", boxes[1], ", uniad ", exact[2], " of ", boxes[2], ", vad ", exact[3], " of ", boxes[3],
          ", bev_planner ", exact[4], " of ", boxes[4]);
  // Cell for cell: every rule is integer decisions on the same corners, in the same dtypes, as the
  // oracles (which share our float32 modelling of upstream's float32 box tensors).
  for (std::size_t r = 0; r < 5; ++r) {
    CHECK(boxes[r] > 0);
    CHECK(exact[r] == boxes[r]);
  }
}

template <class S>
void check_scene_parity() {
  const auto cases = read_cases("scene");
  REQUIRE(cases.size() == 40);
  std::size_t pedestrian_cells_differ = 0;
  for (const auto& c : cases) {
    Tokens in{c};
    const RasterRule rule = rule_named(in.word());
    const auto classes = static_cast<OccupancyClasses>(in.integer());
    GridSpec grid;
    grid.min = in.real();
    grid.resolution = in.real();
    grid.size = static_cast<std::int32_t>(in.integer());
    const auto steps = static_cast<std::int32_t>(in.integer());
    const long count = in.integer();
    std::vector<AgentBox<S>> boxes;
    for (long k = 0; k < count; ++k) boxes.push_back(read_agent<S>(in));
    std::vector<std::uint8_t> expect;
    for (std::int32_t t = 0; t < steps; ++t) {
      const auto cells = read_cells(in, grid.cells());
      expect.insert(expect.end(), cells.begin(), cells.end());
    }
    std::vector<std::uint8_t> map(expect.size(), 0), other(expect.size(), 0);
    const OccupancyClasses flipped = classes == OccupancyClasses::vehicles ? OccupancyClasses::vehicles_and_pedestrians
                                                                           : OccupancyClasses::vehicles;
    REQUIRE(vdt::eval::rasterize(Span<const AgentBox<S>>(boxes), classes, grid, rule,
                                 OccupancyMap{map.data(), steps, grid.size}).is_ok());
    REQUIRE(vdt::eval::rasterize(Span<const AgentBox<S>>(boxes), flipped, grid, rule,
                                 OccupancyMap{other.data(), steps, grid.size}).is_ok());
    CHECK(map == expect);
    // Pedestrians only add cells: the vehicles-only raster is inside the other one.
    const std::vector<std::uint8_t>& small = classes == OccupancyClasses::vehicles ? map : other;
    const std::vector<std::uint8_t>& large = classes == OccupancyClasses::vehicles ? other : map;
    for (std::size_t k = 0; k < map.size(); ++k) {
      if (small[k] != 0 && large[k] == 0) FAIL("cell ", k, " is in the vehicles raster only");
      pedestrian_cells_differ += small[k] != large[k] ? 1 : 0;
    }
  }
  CHECK(pedestrian_cells_differ > 0);  // the scenes' pedestrians do change the raster
}

template <class S>
void check_exact_parity() {
  const auto cases = read_cases("exact");
  REQUIRE(cases.size() == 400);
  std::size_t steps_compared = 0, hits = 0, near = 0, waypoint_heading = 0;
  for (const auto& c : cases) {
    Tokens in{c};
    vdt::eval::MetricConvention conv = vdt::eval::uniad();
    conv.heading = in.integer() == 1 ? vdt::eval::EgoHeading::waypoint_heading : vdt::eval::EgoHeading::axis_aligned;
    conv.ego_length = in.real();
    conv.ego_width = in.real();
    conv.ego_offset = in.real();
    conv.heading_min_step = in.real();
    conv.classes = static_cast<OccupancyClasses>(in.integer());
    const long steps = in.integer();
    std::vector<S> path;
    for (long k = 0; k < 2 * steps; ++k) path.push_back(static_cast<S>(in.real()));
    const long count = in.integer();
    std::vector<AgentBox<S>> boxes;
    for (long k = 0; k < count; ++k) boxes.push_back(read_agent<S>(in));
    std::vector<std::uint8_t> expect, flags, out(static_cast<std::size_t>(steps), 9);
    for (long t = 0; t < steps; ++t) expect.push_back(static_cast<std::uint8_t>(in.integer()));
    for (long t = 0; t < steps; ++t) flags.push_back(static_cast<std::uint8_t>(in.integer()));
    const vdt::Status status = vdt::eval::exact_collisions(conv, Span<const S>(path), Span<const AgentBox<S>>(boxes),
                                                           Span<std::uint8_t>(out));
    REQUIRE_MESSAGE(status.is_ok(), status.message());
    waypoint_heading += conv.heading == vdt::eval::EgoHeading::waypoint_heading ? 1 : 0;
    for (std::size_t t = 0; t < out.size(); ++t) {
      if (flags[t] != 0) {  // within 1e-9 m of touching (none in the seeded set; see overlap)
        ++near;
        continue;
      }
      ++steps_compared;
      hits += expect[t];
      INFO("case ", c[1], " heading, step ", t);
      CHECK(out[t] == expect[t]);
    }
  }
  MESSAGE(std::string(type_name<S>()), ": exact_collisions compared with shapely on ", steps_compared,
          " steps (", hits, " collisions, ", waypoint_heading, " waypoint_heading paths), ", near, " near-touching skipped");
  CHECK(hits > 100);
  CHECK(steps_compared > 2000);
}

template <class S>
OrientedBox<S> box(double x, double y, double yaw, double length, double width) {
  return OrientedBox<S>{static_cast<S>(x), static_cast<S>(y), static_cast<S>(yaw), static_cast<S>(length),
                        static_cast<S>(width)};
}

}  // namespace

TEST_CASE("eval.boxes: RasterRule spellings") {
  CHECK(vdt::eval::to_string(RasterRule::cell_centre) == "cell_centre");
  CHECK(vdt::eval::to_string(RasterRule::stp3) == "stp3");
  CHECK(vdt::eval::to_string(RasterRule::uniad) == "uniad");
  CHECK(vdt::eval::to_string(RasterRule::vad) == "vad");
  CHECK(vdt::eval::to_string(RasterRule::bev_planner) == "bev_planner");
  CHECK(vdt::eval::reference_raster_rule(vdt::eval::stp3()) == RasterRule::stp3);
  CHECK(vdt::eval::reference_raster_rule(vdt::eval::uniad()) == RasterRule::uniad);
  CHECK(vdt::eval::reference_raster_rule(vdt::eval::vad()) == RasterRule::vad);
  CHECK(vdt::eval::reference_raster_rule(vdt::eval::bev_planner()) == RasterRule::bev_planner);
  static_assert(vdt::eval::reference_raster_rule(vdt::eval::vad()) == RasterRule::vad, "constexpr");
  vdt::eval::MetricConvention bad = vdt::eval::stp3();
  bad.indexing = static_cast<vdt::eval::RasterIndexing>(7);
  CHECK(vdt::eval::to_string(vdt::eval::reference_raster_rule(bad)) == "invalid");
  CHECK(vdt::eval::to_string(static_cast<RasterRule>(9)) == "invalid");
}

TEST_CASE("eval.boxes: corners are counter-clockwise from front-left") {
  double c[8];
  vdt::eval::corners(box<double>(1, 2, 0, 4, 2), c);
  const double want[8] = {3, 3, -1, 3, -1, 1, 3, 1};  // FL, RL, RR, FR
  for (int k = 0; k < 8; ++k) CHECK(c[k] == want[k]);
  float f[8];
  vdt::eval::corners(box<float>(0, 0, 1.5707963267948966, 4, 2), f);
  // Turned a quarter to the left: the front-left corner is at (-1, 2) (width 2 across, length 4 along).
  CHECK(f[0] == doctest::Approx(-1.0).epsilon(1e-6));
  CHECK(f[1] == doctest::Approx(2.0).epsilon(1e-6));
  // Counter-clockwise: positive signed area 4 * 2.
  double area = 0;
  vdt::eval::corners(box<double>(5, -3, 2.1, 4, 2), c);
  for (int k = 0; k < 4; ++k) area += c[2 * k] * c[(2 * k + 3) % 8] - c[(2 * k + 2) % 8] * c[2 * k + 1];
  CHECK(area / 2 == doctest::Approx(8.0).epsilon(1e-12));
}

TEST_CASE("eval.boxes: SAT overlap, touching counts") {
  const auto a = box<double>(0, 0, 0, 2, 2);
  CHECK(vdt::eval::boxes_overlap(a, box<double>(1.5, 0, 0, 2, 2)));    // overlapping
  CHECK(vdt::eval::boxes_overlap(a, box<double>(2, 0, 0, 2, 2)));      // sharing the edge x = 1
  CHECK(vdt::eval::boxes_overlap(a, box<double>(2, 2, 0, 2, 2)));      // sharing the corner (1, 1)
  CHECK_FALSE(vdt::eval::boxes_overlap(a, box<double>(2.000001, 0, 0, 2, 2)));
  // Axis-aligned bounds overlap, the rotated boxes do not: only the rotated axes separate them.
  CHECK_FALSE(vdt::eval::boxes_overlap(box<double>(0, 0, 0.7853981633974483, 2, 0.2),
                                       box<double>(1.0, -1.0, 0.7853981633974483, 2, 0.2)));
  // A zero-size box is a point: inside, on the edge, outside.
  CHECK(vdt::eval::boxes_overlap(a, box<double>(0.3, 0.2, 0.4, 0, 0)));
  CHECK(vdt::eval::boxes_overlap(a, box<double>(1, 0.5, 0, 0, 0)));
  CHECK_FALSE(vdt::eval::boxes_overlap(a, box<double>(1.01, 0.5, 0, 0, 0)));
  CHECK(vdt::eval::boxes_overlap(box<float>(0, 0, 0, 2, 2), box<float>(2, 0, 0, 2, 2)));
}

TEST_CASE("eval.boxes: class selection") {
  using vdt::eval::class_selected;
  CHECK(class_selected(BoxClass::vehicle, OccupancyClasses::vehicles));
  CHECK_FALSE(class_selected(BoxClass::pedestrian, OccupancyClasses::vehicles));
  CHECK(class_selected(BoxClass::pedestrian, OccupancyClasses::vehicles_and_pedestrians));
  CHECK_FALSE(class_selected(BoxClass::other, OccupancyClasses::vehicles_and_pedestrians));
  // The same scene rasterised with each class set.
  const AgentBox<double> boxes[3] = {{0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)},
                                     {0, BoxClass::pedestrian, box<double>(0, 2, 0, 1, 1)},
                                     {0, BoxClass::other, box<double>(0, -2, 0, 1, 1)}};
  GridSpec grid{-5.0, 1.0, 10};
  std::vector<std::uint8_t> map(100, 0);
  const OccupancyMap out{map.data(), 1, 10};
  REQUIRE(vdt::eval::rasterize(Span<const AgentBox<double>>(boxes), OccupancyClasses::vehicles, grid,
                               RasterRule::cell_centre, out).is_ok());
  CHECK(out.at(0, 5, 5) == 1);  // the vehicle spans x, y -0.5 .. 0.5: the centres of cells 4 and 5
  CHECK(out.at(0, 5, 7) == 0);  // pedestrian not drawn
  CHECK(out.at(0, 5, 3) == 0);  // other never
  REQUIRE(vdt::eval::rasterize(Span<const AgentBox<double>>(boxes), OccupancyClasses::vehicles_and_pedestrians, grid,
                               RasterRule::cell_centre, out).is_ok());
  CHECK(out.at(0, 5, 7) == 1);
  CHECK(out.at(0, 5, 3) == 0);
  // exact_collisions follows the convention's classes: an ego box at the pedestrian only.
  vdt::eval::MetricConvention conv = vdt::eval::uniad();  // vehicles only
  const double path[2] = {-0.5, 2.0};  // box centre 0.5 m ahead: (0, 2)
  std::uint8_t hit[1] = {9};
  conv.ego_length = conv.ego_width = 0.5;
  REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(path), Span<const AgentBox<double>>(boxes),
                                      Span<std::uint8_t>(hit)).is_ok());
  CHECK(hit[0] == 0);
  conv.classes = OccupancyClasses::vehicles_and_pedestrians;
  REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(path), Span<const AgentBox<double>>(boxes),
                                      Span<std::uint8_t>(hit)).is_ok());
  CHECK(hit[0] == 1);
}

TEST_CASE("eval.boxes: ego heading rule of exact_collisions") {
  vdt::eval::MetricConvention conv = vdt::eval::bev_planner();
  conv.ego_length = 4.0;
  conv.ego_width = 2.0;
  conv.ego_offset = 1.0;
  // Step 0 drives 5 m straight left (+y): the heading is pi/2, the box centre (0, 6), spanning
  // y 4 .. 8 and x -1 .. 1. A point at (0, 7.5) is inside only when rotated; (2.5, 5) only when not.
  const double left[2] = {0.0, 5.0};
  const AgentBox<double> rotated_only{0, BoxClass::vehicle, box<double>(0.0, 7.5, 0, 0, 0)};
  const AgentBox<double> aligned_only{0, BoxClass::vehicle, box<double>(2.5, 5.0, 0, 0, 0)};
  std::uint8_t hit[1] = {9};
  auto run = [&](const AgentBox<double>& agent) {
    REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(left), Span<const AgentBox<double>>(&agent, 1),
                                        Span<std::uint8_t>(hit)).is_ok());
    return hit[0];
  };
  CHECK(run(rotated_only) == 1);
  CHECK(run(aligned_only) == 0);
  conv.heading = vdt::eval::EgoHeading::axis_aligned;  // centre (1, 5): x -1 .. 3, y 4 .. 6
  CHECK(run(rotated_only) == 0);
  CHECK(run(aligned_only) == 1);
  // A step shorter than heading_min_step keeps yaw 0, even when it points left.
  conv.heading = vdt::eval::EgoHeading::waypoint_heading;
  const double creep[2] = {0.0, 0.9};
  const AgentBox<double> ahead{0, BoxClass::vehicle, box<double>(2.9, 0.9, 0, 0, 0)};  // inside x -1 .. 3 at yaw 0
  REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(creep), Span<const AgentBox<double>>(&ahead, 1),
                                      Span<std::uint8_t>(hit)).is_ok());
  CHECK(hit[0] == 1);
  conv.heading_min_step = 0.5;  // now 0.9 m is long enough: yaw pi/2, x -1 .. 1
  REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(creep), Span<const AgentBox<double>>(&ahead, 1),
                                      Span<std::uint8_t>(hit)).is_ok());
  CHECK(hit[0] == 0);
  // Later steps take the displacement from the previous waypoint, not from the origin.
  const double turn[4] = {5.0, 0.0, 5.0, 5.0};  // step 1 drives +y: yaw pi/2 at (5, 5), centre (5, 6)
  const AgentBox<double> step1{1, BoxClass::vehicle, box<double>(5.0, 7.5, 0, 0, 0)};
  std::uint8_t hits[2] = {9, 9};
  REQUIRE(vdt::eval::exact_collisions(conv, Span<const double>(turn), Span<const AgentBox<double>>(&step1, 1),
                                      Span<std::uint8_t>(hits)).is_ok());
  CHECK(hits[0] == 0);  // the agent belongs to step 1 only
  CHECK(hits[1] == 1);
}

// The rounding happens in each reference's own (flipped) raster, so the builders land on different
// canonical cells. Bounds worked by hand from the upstream expressions for a 4 x 1.8 m box at
// (10.3, 2.0), yaw 0, on the 0.5 m grid (corners x 8.3 / 12.3, y 1.1 / 2.9):
//   stp3  i = round((x + 50) / 0.5) = 117..125,      j = round((y + 50) / 0.5) = 102..106
//   uniad i = round((x + 50) / 0.5) = 117..125,      j = 199 - round((50 - y) / 0.5) = 101..105
//   vad   i = 199 - round((50 - x) / 0.5) = 116..124, j = 101..105
TEST_CASE("eval.boxes: the builders round in their own layout") {
  const AgentBox<double> one{0, BoxClass::vehicle, box<double>(10.3, 2.0, 0, 4.0, 1.8)};
  std::vector<std::uint8_t> map(200 * 200);
  struct Expect { RasterRule rule; int i0, i1, j0, j1; };
  const Expect expects[3] = {{RasterRule::stp3, 117, 125, 102, 106}, {RasterRule::uniad, 117, 125, 101, 105},
                             {RasterRule::vad, 116, 124, 101, 105}};
  for (const Expect& e : expects) {
    REQUIRE(vdt::eval::rasterize(Span<const AgentBox<double>>(&one, 1), OccupancyClasses::vehicles, GridSpec{},
                                 e.rule, OccupancyMap{map.data(), 1, 200}).is_ok());
    int i0 = 999, i1 = -1, j0 = 999, j1 = -1, count = 0;
    for (int i = 0; i < 200; ++i) {
      for (int j = 0; j < 200; ++j) {
        if (map[static_cast<std::size_t>(i * 200 + j)] == 0) continue;
        ++count;
        i0 = std::min(i0, i); i1 = std::max(i1, i); j0 = std::min(j0, j); j1 = std::max(j1, j);
      }
    }
    INFO(vdt::eval::to_string(e.rule));
    CHECK(i0 == e.i0);
    CHECK(i1 == e.i1);
    CHECK(j0 == e.j0);
    CHECK(j1 == e.j1);
    CHECK(count == (e.i1 - e.i0 + 1) * (e.j1 - e.j0 + 1));  // an axis-aligned box fills its rectangle
  }
}

// np.round's ties to even do not depend on the floating-point environment: corners at x = 10.25 and
// 14.25 m give ST-P3's (x - bx + dx/2) / dx = 120.5 and 128.5 exactly, rounded to 120 and 128 (even)
// under FE_UPWARD as under FE_TONEAREST (std::nearbyint would give 121 and 129 there).
TEST_CASE("eval.boxes: the builders' rounding ignores the rounding mode") {
  volatile double x = 12.25, y = 0.0;  // volatile: no constant folding under the default mode
  const AgentBox<double> one{0, BoxClass::vehicle, box<double>(x, y, 0, 4.0, 1.0)};
  std::vector<std::uint8_t> nearest(200 * 200), upward(200 * 200);
  REQUIRE(vdt::eval::rasterize(Span<const AgentBox<double>>(&one, 1), OccupancyClasses::vehicles, GridSpec{},
                               RasterRule::stp3, OccupancyMap{nearest.data(), 1, 200}).is_ok());
  const int saved = std::fegetround();
  REQUIRE(std::fesetround(FE_UPWARD) == 0);
  const bool ok = vdt::eval::rasterize(Span<const AgentBox<double>>(&one, 1), OccupancyClasses::vehicles,
                                       GridSpec{}, RasterRule::stp3, OccupancyMap{upward.data(), 1, 200}).is_ok();
  std::fesetround(saved);
  REQUIRE(ok);
  CHECK(nearest == upward);
  int i0 = 999, i1 = -1;
  for (int i = 0; i < 200; ++i) {
    for (int j = 0; j < 200; ++j) {
      if (nearest[static_cast<std::size_t>(i * 200 + j)] != 0) { i0 = std::min(i0, i); i1 = std::max(i1, i); }
    }
  }
  CHECK(i0 == 120);
  CHECK(i1 == 128);
}

TEST_CASE("eval.boxes: bad input is a Status naming the box and the field") {
  using vdt::Errc;
  const double nan = std::nan("");
  std::vector<std::uint8_t> map(4 * 10 * 10, 0);
  GridSpec grid{-5.0, 1.0, 10};
  auto raster = [&](const AgentBox<double>& a, OccupancyMap out, const GridSpec& g) {
    const AgentBox<double> boxes[2] = {{0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)}, a};
    return vdt::eval::rasterize(Span<const AgentBox<double>>(boxes), OccupancyClasses::vehicles, g,
                                RasterRule::vad, out);
  };
  const OccupancyMap out{map.data(), 4, 10};
  vdt::Status s = raster({1, BoxClass::vehicle, box<double>(0, nan, 0, 1, 1)}, out, grid);
  CHECK(s.code() == Errc::not_finite);
  CHECK(std::string(s.message()).find("box 1: y is nan") != std::string::npos);
  s = raster({1, BoxClass::vehicle, box<double>(0, 0, INFINITY, 1, 1)}, out, grid);
  CHECK(std::string(s.message()).find("box 1: yaw is inf") != std::string::npos);
  s = raster({1, BoxClass::vehicle, box<double>(0, 0, 0, -1, 1)}, out, grid);
  CHECK(s.code() == Errc::invalid_argument);
  CHECK(std::string(s.message()).find("box 1: length is -1") != std::string::npos);
  s = raster({1, BoxClass::pedestrian, box<double>(0, 0, 0, 1, -0.5)}, out, grid);  // checked even if not drawn
  CHECK(std::string(s.message()).find("box 1: width is -0.5") != std::string::npos);
  s = raster({4, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)}, out, grid);
  CHECK(s.code() == Errc::out_of_range);
  CHECK(std::string(s.message()).find("box 1: step is 4, expected 0 .. 3") != std::string::npos);
  s = raster({0, static_cast<BoxClass>(7), box<double>(0, 0, 0, 1, 1)}, out, grid);
  CHECK(std::string(s.message()).find("box 1: class 7") != std::string::npos);
  s = raster({0, BoxClass::vehicle, box<double>(1.5e308, 0, 0, 1e308, 1)}, out, grid);  // corners overflow
  CHECK(s.code() == Errc::not_finite);
  s = raster({0, BoxClass::vehicle, box<double>(1e9, 0, 0, 1, 1)}, out, grid);  // 1e9 cells away
  CHECK(s.code() == Errc::out_of_range);
  CHECK(std::string(s.message()).find("box 1: corner 0") != std::string::npos);
  s = raster({0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)}, OccupancyMap{map.data(), 4, 9}, grid);
  CHECK(s.code() == Errc::shape_mismatch);
  s = raster({0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)}, OccupancyMap{nullptr, 4, 10}, grid);
  CHECK(s.code() == Errc::invalid_argument);
  s = raster({0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)}, out, GridSpec{-5.0, 0.0, 10});
  CHECK(std::string(s.message()).find("grid.resolution") != std::string::npos);
  // A failed call leaves the map as it was.
  map.assign(map.size(), 5);
  s = raster({1, BoxClass::vehicle, box<double>(0, nan, 0, 1, 1)}, out, grid);
  CHECK_FALSE(s.is_ok());
  CHECK(map[0] == 5);

  vdt::eval::MetricConvention conv = vdt::eval::uniad();
  const double path[4] = {1, 0, 2, 0};
  std::uint8_t hit[2];
  const AgentBox<double> good{1, BoxClass::vehicle, box<double>(5, 0, 0, 1, 1)};
  auto exact = [&](Span<const double> p, const AgentBox<double>& a, Span<std::uint8_t> o) {
    return vdt::eval::exact_collisions(conv, p, Span<const AgentBox<double>>(&a, 1), o);
  };
  CHECK(exact(Span<const double>(path, 3), good, Span<std::uint8_t>(hit)).code() == Errc::shape_mismatch);
  CHECK(exact(Span<const double>(path), good, Span<std::uint8_t>(hit, 1)).code() == Errc::shape_mismatch);
  s = exact(Span<const double>(path), {2, BoxClass::vehicle, box<double>(5, 0, 0, 1, 1)}, Span<std::uint8_t>(hit));
  CHECK(std::string(s.message()).find("box 0: step is 2, expected 0 .. 1") != std::string::npos);
  s = exact(Span<const double>(path), {1, BoxClass::vehicle, box<double>(5, 0, 0, nan, 1)}, Span<std::uint8_t>(hit));
  CHECK(std::string(s.message()).find("box 0: length is nan") != std::string::npos);
  const double bad_path[4] = {1, 0, nan, 0};
  s = exact(Span<const double>(bad_path), good, Span<std::uint8_t>(hit));
  CHECK(s.code() == Errc::not_finite);
  CHECK(std::string(s.message()).find("waypoint 1") != std::string::npos);
  conv.ego_width = -1;
  s = exact(Span<const double>(path), good, Span<std::uint8_t>(hit));
  CHECK(std::string(s.message()).find("convention.ego_width is -1") != std::string::npos);
  conv = vdt::eval::bev_planner();
  conv.heading_min_step = nan;
  s = exact(Span<const double>(path), good, Span<std::uint8_t>(hit));
  CHECK(std::string(s.message()).find("convention.heading_min_step is nan") != std::string::npos);
  conv = vdt::eval::uniad();
  conv.heading = static_cast<vdt::eval::EgoHeading>(5);
  CHECK(std::string(exact(Span<const double>(path), good, Span<std::uint8_t>(hit)).message()).find("convention.heading 5") !=
        std::string::npos);
  conv = vdt::eval::uniad();
  conv.classes = static_cast<OccupancyClasses>(6);
  CHECK(std::string(exact(Span<const double>(path), good, Span<std::uint8_t>(hit)).message()).find("convention.classes 6") !=
        std::string::npos);
  const AgentBox<double> one{0, BoxClass::vehicle, box<double>(0, 0, 0, 1, 1)};
  s = vdt::eval::rasterize(Span<const AgentBox<double>>(&one, 1), OccupancyClasses::vehicles, grid,
                           static_cast<RasterRule>(9), out);
  CHECK(std::string(s.message()).find("raster rule 9") != std::string::npos);
  s = vdt::eval::rasterize(Span<const AgentBox<double>>(&one, 1), static_cast<OccupancyClasses>(4), grid,
                           RasterRule::cell_centre, out);
  CHECK(std::string(s.message()).find("occupancy classes 4") != std::string::npos);
}

TEST_CASE("eval.boxes: no allocation") {
  const AgentBox<float> boxes[2] = {{0, BoxClass::vehicle, box<float>(3, 1, 0.3f, 4.5f, 1.9f)},
                                    {1, BoxClass::pedestrian, box<float>(6, -1, 0, 0.7f, 0.7f)}};
  const float path[4] = {2.5f, 0.5f, 5.0f, 0.8f};
  std::vector<std::uint8_t> map(2 * 200 * 200);
  std::uint8_t hit[2] = {9, 9};
  const vdt::testing::AllocationScope scope;
  CHECK(vdt::eval::rasterize(Span<const AgentBox<float>>(boxes), OccupancyClasses::vehicles_and_pedestrians,
                             GridSpec{}, RasterRule::uniad, OccupancyMap{map.data(), 2, 200}).is_ok());
  CHECK(vdt::eval::rasterize(Span<const AgentBox<float>>(boxes), OccupancyClasses::vehicles, GridSpec{},
                             RasterRule::cell_centre, OccupancyMap{map.data(), 2, 200}).is_ok());
  CHECK(vdt::eval::exact_collisions(vdt::eval::bev_planner(), Span<const float>(path),
                                    Span<const AgentBox<float>>(boxes), Span<std::uint8_t>(hit)).is_ok());
  CHECK(scope.counts().total() == 0);
  CHECK(hit[0] == 1);
}

TEST_CASE("eval.boxes: boxes_overlap agrees with shapely (float and double)") {
  check_overlap_parity<double>();
  check_overlap_parity<float>();
}

TEST_CASE("eval.boxes: rasterize agrees with skimage (cell_centre) and each reference's builder") {
  check_raster_parity<double>();
  check_raster_parity<float>();
}

TEST_CASE("eval.boxes: multi-step scenes and class selection agree with the oracles") {
  check_scene_parity<double>();
  check_scene_parity<float>();
}

TEST_CASE("eval.boxes: exact_collisions agrees with shapely") {
  check_exact_parity<double>();
  check_exact_parity<float>();
}
