// planner/occupancy_cost.hpp: the cost of a path on hand-made grids whose box means are exact
// fractions (uniform fields, half planes along x and along y, the box offset, points off the
// grid), the heading from the path, the default channel weights, every refused input, and no
// allocation.
#include <cmath>
#include <cstddef>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/planner/occupancy_cost.hpp"

namespace vp = vdt::planner;
using vdt::Errc;
using vdt::Span;
using Cost = vp::OccupancyCost<float>;

namespace {

// 2 channels on a 20 x 20 grid of 1 m cells covering [-10, 10) x [-10, 10).
constexpr std::size_t kC = 2, kN = 20;
struct Field {
  std::vector<float> bev = std::vector<float>(kC * kN * kN, 0.0f);
  float& at(std::size_t c, std::size_t i, std::size_t k) { return bev[(c * kN + i) * kN + k]; }
  Cost::Grid grid() const { return Cost::Grid{Span<const float>(bev.data(), bev.size()), kC, kN, kN, {-10, 10, 1}, {-10, 10, 1}}; }
};
constexpr float kWeights[kC] = {1.0f, 0.0f};  // channel 0 counts, channel 1 does not

Cost make(const Field& f, vp::EgoBox box = {4, 2, 0}, Cost::Options o = {0.5, 0}) {
  auto c = Cost::create(f.grid(), Span<const float>(kWeights, kC), box, o);
  REQUIRE(c.has_value());
  return *c;
}

double cost_of(const Cost& c, std::vector<float> path) {
  auto v = c(Span<const float>(path.data(), path.size()));
  REQUIRE(v.has_value());
  return static_cast<double>(*v);
}

}  // namespace

TEST_CASE("occupancy cost: a uniform field costs n times its weighted value") {
  Field f;
  for (std::size_t i = 0; i < kN; ++i) {
    for (std::size_t k = 0; k < kN; ++k) f.at(0, i, k) = 2.0f, f.at(1, i, k) = 5.0f;  // channel 1 has weight 0
  }
  const Cost c = make(f);
  CHECK(c.box_points() == 8 * 4);  // 4 m / 0.5 m x 2 m / 0.5 m
  // Every box point is on the grid: the mean is 2 per waypoint, exactly (sums of 2.0 over 32 points).
  CHECK(cost_of(c, {1, 0, 2, 0.5f, 3, 1}) == 6.0);
  CHECK(cost_of(c, {0, 0}) == 2.0);
}

TEST_CASE("occupancy cost: half planes, the heading from the path, the box offset") {
  Field fx;  // value 1 where x >= 2 (cells i >= 12)
  for (std::size_t i = 12; i < kN; ++i) {
    for (std::size_t k = 0; k < kN; ++k) fx.at(0, i, k) = 1.0f;
  }
  const Cost c = make(fx);
  // Heading 0 at (2, 0): the 4 m box spans x in [0, 4]; its 8 length points 0.25 .. 3.75, half of
  // them at x >= 2. Exactly 0.5 (16 of 32 points read 1).
  CHECK(cost_of(c, {2, 0}) == 0.5);
  // Heading pi/2 (the segment from the origin to (2, 4) is not along y; use (2, 0) -> (2, 4)):
  // the second box spans x in [1, 3] (its width): width points x = 1.25 .. 2.75, half at x >= 2.
  CHECK(cost_of(c, {2, 0, 2, 4}) == 0.5 + 0.5);
  // A box 2 m ahead of the waypoint (offset 2): at (0, 0) heading 0 it spans x in [0, 4], as above.
  const Cost ahead = make(fx, vp::EgoBox{4, 2, 2});
  CHECK(cost_of(ahead, {0.0f, 0}) == 0.5);
  CHECK(cost_of(c, {0.0f, 0}) == 0.0);  // centred at the origin: x in [-2, 2), none at x >= 2

  Field fy;  // value 1 where y >= 1 (cells k >= 11)
  for (std::size_t i = 0; i < kN; ++i) {
    for (std::size_t k = 11; k < kN; ++k) fy.at(0, i, k) = 1.0f;
  }
  const Cost cy = make(fy);
  // Heading 0 at (5, 0): the box's width spans y in [-1, 1): none at y >= 1.
  CHECK(cost_of(cy, {5, 0}) == 0.0);
  // Heading pi/2 at (0, 2) (from the origin): the length spans y in [0, 4]; points 0.25 .. 3.75, six
  // of eight at y >= 1: 0.75.
  CHECK(cost_of(cy, {0, 2}) == doctest::Approx(0.75).epsilon(1e-12));  // cos(pi/2) ~ 6e-17 moves points by < 1e-15 m
  // A repeated waypoint (segment < 1 mm) keeps the heading of the segment before it.
  CHECK(cost_of(cy, {0, 2, 0, 2}) == doctest::Approx(1.5).epsilon(1e-12));
}

TEST_CASE("occupancy cost: points off the grid read the outside value") {
  Field f;
  const Cost zero = make(f);
  CHECK(cost_of(zero, {100, 0}) == 0.0);
  auto c = Cost::create(f.grid(), Span<const float>(kWeights, kC), vp::EgoBox{4, 2, 0}, Cost::Options{0.5, 3.0});
  REQUIRE(c.has_value());
  CHECK(static_cast<double>(*(*c)(Span<const float>(std::vector<float>{100, 0}.data(), 2))) == 3.0);
  // At x = 10 (the grid's upper edge, excluded) half the box is on the grid (value 0), half off (3).
  const std::vector<float> edge = {10, 0};
  CHECK(static_cast<double>(*(*c)(Span<const float>(edge.data(), 2))) == 1.5);
}

TEST_CASE("occupancy cost: default channel weights by name") {
  const std::string_view names[8] = {"road", "off_road", "lane_line", "vehicle", "pedestrian", "other_object", "height", "occupied"};
  float w[8];
  REQUIRE(vp::default_channel_weights(Span<const std::string_view>(names, 8), Span<float>(w, 8)).is_ok());
  const float want[8] = {0, 1, 0, 1, 1, 1, 0, 0};
  for (int c = 0; c < 8; ++c) CHECK(w[c] == want[c]);
  CHECK(vp::default_channel_weights(Span<const std::string_view>(names, 8), Span<float>(w, 7)).code() == Errc::shape_mismatch);
}

TEST_CASE("occupancy cost: bad inputs are named") {
  Field f;
  const Span<const float> w(kWeights, kC);
  auto message = [](const vdt::Status& s) { return std::string(s.message()); };
  Cost::Grid g = f.grid();
  g.nx = 19;  // 2 x 19 x 20 != the values
  auto r = Cost::create(g, w, {});
  REQUIRE(!r.has_value());
  CHECK(r.status().code() == Errc::shape_mismatch);
  CHECK(message(r.status()).find("bev has 800 values") != std::string::npos);

  g = f.grid();
  g.x = {-10, 10, 2};  // 10 cells, the grid has 20
  r = Cost::create(g, w, {});
  REQUIRE(!r.has_value());
  CHECK(message(r.status()).find("xbound [-10, 10, 2] has 10 cells, the grid 20") != std::string::npos);

  g = f.grid();
  g.y.step = 0;
  CHECK(Cost::create(g, w, {}).status().code() == Errc::invalid_argument);
  CHECK(Cost::create(f.grid(), Span<const float>(kWeights, 1), {}).status().code() == Errc::shape_mismatch);
  CHECK(Cost::create(f.grid(), w, vp::EgoBox{0, 2, 0}).status().code() == Errc::invalid_argument);
  CHECK(Cost::create(f.grid(), w, vp::EgoBox{4, 2, std::nan("")}).status().code() == Errc::invalid_argument);
  CHECK(Cost::create(f.grid(), w, {}, Cost::Options{-1, 0}).status().code() == Errc::invalid_argument);
  CHECK(Cost::create(f.grid(), w, {}, Cost::Options{0.001, 0}).status().code() == Errc::capacity_exceeded);
  CHECK(Cost::create(f.grid(), w, {}, Cost::Options{0.5, HUGE_VAL}).status().code() == Errc::not_finite);
  Cost::Grid empty = f.grid();
  empty.channels = 0;
  CHECK(Cost::create(empty, w, {}).status().code() == Errc::invalid_argument);

  // A NaN in a weighted channel is refused and named; in a channel of weight 0 it is never read.
  f.at(1, 3, 4) = std::numeric_limits<float>::quiet_NaN();
  CHECK(Cost::create(f.grid(), w, {}).has_value());
  f.at(0, 3, 4) = std::numeric_limits<float>::quiet_NaN();
  r = Cost::create(f.grid(), w, {});
  REQUIRE(!r.has_value());
  CHECK(r.status().code() == Errc::not_finite);
  CHECK(message(r.status()).find("bev channel 0 cell (3, 4) is nan") != std::string::npos);
  f.at(0, 3, 4) = 0;

  const Cost c = make(f);
  const std::vector<float> odd = {1, 2, 3}, bad = {1, 0, 2, HUGE_VALF};
  CHECK(c(Span<const float>(odd.data(), odd.size())).status().code() == Errc::shape_mismatch);
  CHECK(c(Span<const float>()).status().code() == Errc::shape_mismatch);
  auto v = c(Span<const float>(bad.data(), bad.size()));
  REQUIRE(!v.has_value());
  CHECK(v.status().code() == Errc::not_finite);
  CHECK(message(v.status()).find("waypoint 1 is (2, inf)") != std::string::npos);
}

TEST_CASE("occupancy cost: create and the cost allocate nothing") {
  Field f;
  f.at(0, 12, 10) = 1.0f;
  const std::vector<float> path = {1, 0, 2, 0, 3, 0.5f, 4, 1, 5, 1.5f, 6, 2};
  vdt::testing::AllocationScope scope;
  auto c = Cost::create(f.grid(), Span<const float>(kWeights, kC), vp::EgoBox{4.084, 1.85, 1.485793});
  REQUIRE(c.has_value());
  auto v = (*c)(Span<const float>(path.data(), path.size()));
  REQUIRE(v.has_value());
  CHECK(scope.counts().total() == 0);
  CHECK(*v > 0.0f);  // the box at (1, 0) + 1.49 m ahead covers the cell (12, 10) = [2, 3) x [0, 1)
}
