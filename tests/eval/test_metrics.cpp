// eval/frames.hpp, grid.hpp, convention.hpp and metrics.hpp: the converters round-trip bit for bit;
// the presets hold the contract's values; check() names the bad field; describe() and
// describe_json() read back to the same convention, field by field; every aggregation mode and
// sample filter on tiny cases whose expected values are derived by hand from the definitions (in
// the comments); GT-collision masking; refused inputs name the sample, the tensor and the step;
// float and double agree; nothing allocates.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/frames.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/metrics.hpp"

namespace ev = vdt::eval;
using vdt::Errc;
using vdt::Span;

namespace {

bool contains(const char* text, std::string_view what) { return std::string_view(text).find(what) != std::string_view::npos; }

// A convention for the aggregation cases: 6 steps, horizons 2, 4, 6, exact method (so add(SampleResult)
// needs no footprint), and the modes given.
ev::MetricConvention conv(ev::L2Mode l2, ev::CollisionMode col, ev::SampleFilter samples, bool mask = true) {
  ev::MetricConvention c = ev::stp3();
  c.name = "hand";
  c.l2 = l2;
  c.collision = col;
  c.samples = samples;
  c.mask_gt_collisions = mask;
  c.method = ev::CollisionMethod::exact;
  return c;
}

ev::SampleResult result(std::array<double, 6> l2, std::array<int, 6> box = {}, std::array<int, 6> point = {},
                        std::array<int, 6> gt = {}, std::array<int, 6> valid = {1, 1, 1, 1, 1, 1}) {
  ev::SampleResult r;
  r.steps = 6;
  for (std::size_t t = 0; t < 6; ++t) {
    r.l2[t] = l2[t];
    r.box_col[t] = static_cast<std::uint8_t>(box[t]);
    r.point_col[t] = static_cast<std::uint8_t>(point[t]);
    r.gt_col[t] = static_cast<std::uint8_t>(gt[t]);
    r.valid[t] = static_cast<std::uint8_t>(valid[t]);
  }
  return r;
}

ev::MetricAccumulator make(const ev::MetricConvention& c) {
  auto acc = ev::MetricAccumulator::create(c);
  REQUIRE_MESSAGE(acc.has_value(), acc.status().message());
  return *acc;
}

// The two samples of the aggregation cases (all values dyadic, so every sum and quotient below is
// exact in double and the checks compare with ==):
//   l2     s1 = 1 2 3 4 5 6        s2 = 3 4 5 6 7 8       per-step mean 2 3 4 5 6 7
//   box    s1 = 0 1 0 0 0 0        s2 = 0 0 0 1 1 0       per-step rate 0 .5 0 .5 .5 0
//   point  s1 = 1 0 0 0 0 0        s2 = 0 0 0 0 0 0       per-step rate .5 0 0 0 0 0
void add_two(ev::MetricAccumulator& acc) {
  REQUIRE(acc.add(result({1, 2, 3, 4, 5, 6}, {0, 1, 0, 0, 0, 0}, {1, 0, 0, 0, 0, 0})).is_ok());
  REQUIRE(acc.add(result({3, 4, 5, 6, 7, 8}, {0, 0, 0, 1, 1, 0}, {0, 0, 0, 0, 0, 0})).is_ok());
}

}  // namespace

TEST_CASE("frames: LiDAR <-> ego swaps and negates only, exactly") {
  // The LiDAR's right (1, 0) is the ego's right, y = -1; its forward (0, 1) is the ego's x.
  static_assert([] {
    double x = 0, y = 0;
    ev::lidar_to_ego(1.0, 0.0, x, y);
    return x == 0.0 && y == -1.0;
  }());
  static_assert([] {
    float x = 0, y = 0;
    ev::lidar_to_ego(0.0f, 1.0f, x, y);
    return x == 1.0f && y == 0.0f;
  }());
  static_assert([] {
    double xr = 0, yf = 0;
    ev::ego_to_lidar(2.0, 3.0, xr, yf);
    return xr == -3.0 && yf == 2.0;
  }());
  // Round trips are bit-exact (negation and a swap cannot round), extreme values included.
  const double ds[] = {0.0, -0.0, 1e-310, -3.25, 1.0 / 3.0, std::numeric_limits<double>::max(), -7.5e300};
  for (double a : ds) {
    for (double b : ds) {
      double x = 0, y = 0, xr = 0, yf = 0;
      ev::lidar_to_ego(a, b, x, y);
      ev::ego_to_lidar(x, y, xr, yf);
      CHECK(std::memcmp(&xr, &a, sizeof a) == 0);
      CHECK(std::memcmp(&yf, &b, sizeof b) == 0);
    }
  }
  float path[7] = {1.5f, -2.0f, 0.1f, 0.2f, -0.0f, 3e38f, 42.0f};  // 3 waypoints and a stray value
  const float orig[7] = {1.5f, -2.0f, 0.1f, 0.2f, -0.0f, 3e38f, 42.0f};
  CHECK(ev::lidar_to_ego_path(Span<float>(path)) == 3);
  CHECK(path[0] == -2.0f);  // x = y_forward
  CHECK(path[1] == -1.5f);  // y = -x_right
  CHECK(path[6] == 42.0f);  // not a waypoint: untouched
  CHECK(ev::ego_to_lidar_path(Span<float>(path)) == 3);
  CHECK(std::memcmp(path, orig, sizeof path) == 0);
  // In place on aliased outputs: the copies inside make it safe.
  double p[2] = {4.0, 5.0};
  ev::lidar_to_ego(p[0], p[1], p[0], p[1]);
  CHECK(p[0] == 5.0);
  CHECK(p[1] == -4.0);
}

TEST_CASE("frames: headings turn with the points") {
  // A LiDAR heading's unit vector, converted as a point, is the ego heading's unit vector.
  // Tolerance 1e-15: cos/sin of angles a quarter turn apart agree to a few ulps of 1.
  for (double yaw = -3.0; yaw <= 3.0; yaw += 0.25) {
    double x = 0, y = 0;
    ev::lidar_to_ego(std::cos(yaw), std::sin(yaw), x, y);
    const double ye = ev::lidar_yaw_to_ego(yaw);
    CHECK(std::fabs(x - std::cos(ye)) < 1e-15);
    CHECK(std::fabs(y - std::sin(ye)) < 1e-15);
    CHECK(ev::ego_yaw_to_lidar(ye) == doctest::Approx(yaw).epsilon(1e-15));
    // -(yaw + pi/2) is its own inverse (to rounding: 1e-15 on |yaw| <= 3 + pi/2).
    CHECK(std::fabs(ev::mmdet3d_yaw_to_lidar(ev::mmdet3d_yaw_to_lidar(yaw)) - yaw) < 1e-15);
  }
  static_assert(ev::mmdet3d_yaw_to_lidar(0.0) == -ev::half_pi<double>);
}

TEST_CASE("grid: check() and the canonical layout") {
  CHECK(ev::check(ev::GridSpec{}).is_ok());
  CHECK(ev::check(ev::GridSpec{-50.0, 0.1, 1000}).is_ok());
  const auto bad = [](ev::GridSpec g, Errc code, std::string_view field) {
    const vdt::Status s = ev::check(g);
    CHECK(s.code() == code);
    CHECK_MESSAGE(contains(s.message(), field), s.message());
  };
  bad({std::nan(""), 0.5, 200}, Errc::not_finite, "grid.min");
  bad({-50, std::numeric_limits<double>::infinity(), 200}, Errc::not_finite, "grid.resolution");
  bad({-50, 0.0, 200}, Errc::invalid_argument, "grid.resolution");
  bad({-50, -0.5, 200}, Errc::invalid_argument, "grid.resolution");
  bad({-50, 0.5, 0}, Errc::invalid_argument, "grid.size");
  bad({-50, 0.5, 4097}, Errc::invalid_argument, "grid.size");
  bad({-1e308, 1e308, 4096}, Errc::not_finite, "grid.min + grid.size");
  // data[(t * size + i) * size + j]
  std::uint8_t cells[2 * 3 * 3] = {};
  ev::OccupancyMap map{cells, 2, 3};
  map.at(1, 2, 0) = 7;
  CHECK(cells[(1 * 3 + 2) * 3 + 0] == 7);
  const ev::OccupancyView view = map;
  CHECK(view.at(1, 2, 0) == 7);
  CHECK(view.at(0, 2, 0) == 0);
  CHECK(view.elements() == 18);
}

TEST_CASE("convention: the presets are the contract's table") {
  const ev::MetricConvention u = ev::uniad(), s = ev::stp3(), v = ev::vad(), b = ev::bev_planner();
  CHECK(u.l2 == ev::L2Mode::at_t);
  CHECK(s.l2 == ev::L2Mode::mean_to_t);
  CHECK(v.l2 == ev::L2Mode::mean_to_t);
  CHECK(b.l2 == ev::L2Mode::mean_to_t);
  CHECK(u.collision == ev::CollisionMode::at_t);
  CHECK(s.collision == ev::CollisionMode::mean_to_t);
  CHECK(v.collision == ev::CollisionMode::mean_to_t);
  CHECK(b.collision == ev::CollisionMode::any_to_t);
  CHECK(u.indexing == ev::RasterIndexing::uniad);
  CHECK(s.indexing == ev::RasterIndexing::stp3);
  CHECK(v.indexing == ev::RasterIndexing::vad);
  CHECK(b.indexing == ev::RasterIndexing::bev_planner);
  for (const auto* c : {&u, &s, &v}) {
    CHECK(c->grid.min == -50.0);
    CHECK(c->grid.resolution == 0.5);
    CHECK(c->grid.size == 200);
    CHECK(c->ego_offset == 0.5);
    CHECK(c->heading == ev::EgoHeading::axis_aligned);
  }
  CHECK(b.grid.min == -50.0);
  CHECK(b.grid.resolution == 0.1);
  CHECK(b.grid.size == 1000);
  CHECK(b.ego_offset == 0.5 + 0.985793);
  CHECK(b.heading == ev::EgoHeading::waypoint_heading);
  CHECK(u.classes == ev::OccupancyClasses::vehicles);
  CHECK(s.classes == ev::OccupancyClasses::vehicles_and_pedestrians);
  CHECK(v.classes == ev::OccupancyClasses::vehicles_and_pedestrians);
  CHECK(b.classes == ev::OccupancyClasses::vehicles);
  CHECK(u.samples == ev::SampleFilter::all_samples);
  CHECK(s.samples == ev::SampleFilter::fully_valid);
  CHECK(v.samples == ev::SampleFilter::fully_valid);
  CHECK(b.samples == ev::SampleFilter::fully_valid);
  for (const auto* c : {&u, &s, &v, &b}) {
    CHECK(c->method == ev::CollisionMethod::raster);
    CHECK(c->mask_gt_collisions);
    CHECK(c->ego_length == 4.084);
    CHECK(c->ego_width == 1.85);
    CHECK(c->heading_min_step == 1.0);
    CHECK(c->steps == 6);
    CHECK(c->dt == 0.5);
    CHECK(c->horizons == std::array<std::int32_t, 3>{2, 4, 6});
    CHECK(ev::check(*c).is_ok());
    CHECK(!c->source.empty());
  }
  CHECK(contains(std::string(u.source).c_str(), "planning_metrics.py"));
  CHECK(contains(std::string(s.source).c_str(), "stp3/metrics.py"));
  CHECK(contains(std::string(v.source).c_str(), "projects/mmdet3d_plugin/VAD/VAD.py compute_planner_metric_stp3"));
  CHECK(contains(std::string(v.source).c_str(), "nuscenes_vad_dataset.py"));
  CHECK(!contains(std::string(v.source).c_str(), "VAD_head"));  // not where the function is
  // Which positions the waypoints are: LiDAR for ST-P3/UniAD/VAD, ego (IMU) for BEV-Planner.
  CHECK(u.path_origin == ev::PathOrigin::lidar_top);
  CHECK(s.path_origin == ev::PathOrigin::lidar_top);
  CHECK(v.path_origin == ev::PathOrigin::lidar_top);
  CHECK(b.path_origin == ev::PathOrigin::rear_axle);
  CHECK(contains(std::string(b.source).c_str(), "BEV-Planner"));
}

TEST_CASE("convention: convention_by_name") {
  for (std::string_view n : {"uniad", "stp3", "vad", "bev_planner"}) {
    const auto c = ev::convention_by_name(n);
    REQUIRE(c.has_value());
    CHECK(c->name == n);
  }
  CHECK(ev::convention_by_name("bev_planner")->grid.size == 1000);
  CHECK(ev::convention_by_name("uniad")->l2 == ev::L2Mode::at_t);
  const auto bad = ev::convention_by_name("UniAD");  // case matters
  REQUIRE(!bad.has_value());
  CHECK(bad.status().code() == Errc::invalid_argument);
  CHECK(contains(bad.status().message(), "'UniAD'"));
  CHECK(!ev::convention_by_name("").has_value());
}

TEST_CASE("convention: check() names the bad field") {
  struct Case {
    const char* field;
    void (*edit)(ev::MetricConvention&);
  };
  const Case cases[] = {
      {"name", [](ev::MetricConvention& c) { c.name = ""; }},
      {"l2", [](ev::MetricConvention& c) { c.l2 = static_cast<ev::L2Mode>(9); }},
      {"collision", [](ev::MetricConvention& c) { c.collision = static_cast<ev::CollisionMode>(3); }},
      {"method", [](ev::MetricConvention& c) { c.method = static_cast<ev::CollisionMethod>(2); }},
      {"indexing", [](ev::MetricConvention& c) { c.indexing = static_cast<ev::RasterIndexing>(4); }},
      {"heading", [](ev::MetricConvention& c) { c.heading = static_cast<ev::EgoHeading>(2); }},
      {"classes", [](ev::MetricConvention& c) { c.classes = static_cast<ev::OccupancyClasses>(2); }},
      {"samples", [](ev::MetricConvention& c) { c.samples = static_cast<ev::SampleFilter>(2); }},
      {"path_origin", [](ev::MetricConvention& c) { c.path_origin = static_cast<ev::PathOrigin>(2); }},
      // the raster method turns the box only on BEV-Planner's indexing: refused, not silently ignored
      {"heading is waypoint_heading with method raster and indexing vad",
       [](ev::MetricConvention& c) { c.heading = ev::EgoHeading::waypoint_heading; }},
      {"grid.resolution", [](ev::MetricConvention& c) { c.grid.resolution = 0; }},
      {"grid.size", [](ev::MetricConvention& c) { c.grid.size = -1; }},
      {"ego_length", [](ev::MetricConvention& c) { c.ego_length = 0; }},
      {"ego_width", [](ev::MetricConvention& c) { c.ego_width = std::nan(""); }},
      {"ego_offset", [](ev::MetricConvention& c) { c.ego_offset = std::numeric_limits<double>::infinity(); }},
      {"heading_min_step", [](ev::MetricConvention& c) { c.heading_min_step = -1; }},
      {"steps", [](ev::MetricConvention& c) { c.steps = 0; }},
      {"steps", [](ev::MetricConvention& c) { c.steps = 17; }},
      {"dt", [](ev::MetricConvention& c) { c.dt = -0.5; }},
      {"horizons[2]", [](ev::MetricConvention& c) { c.horizons = {2, 4, 7}; }},
      {"horizons[0]", [](ev::MetricConvention& c) { c.horizons = {0, 4, 6}; }},
      {"horizons[1]", [](ev::MetricConvention& c) { c.horizons = {4, 4, 6}; }},
  };
  for (const Case& k : cases) {
    ev::MetricConvention c = ev::vad();
    c.name = "mine";
    k.edit(c);
    const vdt::Status s = ev::check(c);
    CHECK_MESSAGE(!s.is_ok(), k.field);
    CHECK_MESSAGE(contains(s.message(), k.field), k.field, " -> ", s.message());
    // create() refuses the same convention with the same message.
    const auto acc = ev::MetricAccumulator::create(c);
    CHECK(!acc.has_value());
    CHECK(std::string_view(acc.status().message()) == std::string_view(s.message()));
  }
  ev::MetricConvention c = ev::stp3();
  c.name = "mine";
  c.steps = 8;
  c.horizons = {1, 5, 8};
  CHECK(ev::check(c).is_ok());
  // waypoint_heading is fine with the exact method (it turns the box) and on bev_planner's raster.
  c.heading = ev::EgoHeading::waypoint_heading;
  CHECK(!ev::check(c).is_ok());
  c.method = ev::CollisionMethod::exact;
  CHECK(ev::check(c).is_ok());
  c = ev::bev_planner();
  c.collision = ev::CollisionMode::mean_to_t;
  CHECK(ev::check(c).is_ok());
}

namespace {
// describe()'s lines as key -> value (the text between ": " and " -- " or the line's end).
std::map<std::string, std::string> parse_describe(const std::string& text) {
  std::map<std::string, std::string> out;
  std::size_t pos = 0;
  while (pos < text.size()) {
    const std::size_t eol = text.find('\n', pos);
    REQUIRE(eol != std::string::npos);  // every line ends with '\n'
    const std::string line = text.substr(pos, eol - pos);
    pos = eol + 1;
    const std::size_t colon = line.find(": ");
    REQUIRE_MESSAGE(colon != std::string::npos, line);
    const std::size_t dash = line.find(" -- ", colon);
    const std::string key = line.substr(0, colon);
    CHECK_MESSAGE(out.count(key) == 0, "duplicate key ", key);
    out[key] = line.substr(colon + 2, dash == std::string::npos ? std::string::npos : dash - colon - 2);
    if (key != "source") CHECK_MESSAGE(dash != std::string::npos, "no meaning given for ", key);
  }
  return out;
}

double number(const std::string& s) {
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  CHECK_MESSAGE(*end == '\0', s);
  return v;
}
}  // namespace

TEST_CASE("convention: describe() holds every field and reads back to the same convention") {
  ev::MetricConvention mine = ev::uniad();
  mine.name = "mine";
  mine.ego_offset = 0.1 + 0.2;  // a double with no short decimal: must still read back exactly
  mine.mask_gt_collisions = false;
  mine.method = ev::CollisionMethod::exact;
  for (const ev::MetricConvention& c : {ev::uniad(), ev::stp3(), ev::vad(), ev::bev_planner(), mine}) {
    const std::size_t need = ev::describe(c, nullptr, 0);
    std::vector<char> buf(need + 1);
    CHECK(ev::describe(c, buf.data(), buf.size()) == need);
    CHECK(std::strlen(buf.data()) == need);
    const std::string text(buf.data());
    const auto kv = parse_describe(text);
    const char* keys[] = {"name",       "source",     "l2",        "collision",        "method",
                          "indexing",   "grid.min",   "grid.resolution", "grid.size",  "ego_length",
                          "ego_width",  "ego_offset", "path_origin", "heading", "heading_min_step", "classes",
                          "samples",    "mask_gt_collisions", "steps", "dt",           "horizons"};
    CHECK(kv.size() == std::size(keys));
    for (const char* k : keys) CHECK_MESSAGE(kv.count(k) == 1, "missing ", k);
    CHECK(kv.at("name") == c.name);
    CHECK(kv.at("source") == c.source);
    CHECK(kv.at("l2") == ev::to_string(c.l2));
    CHECK(kv.at("collision") == ev::to_string(c.collision));
    CHECK(kv.at("method") == ev::to_string(c.method));
    CHECK(kv.at("indexing") == ev::to_string(c.indexing));
    CHECK(number(kv.at("grid.min")) == c.grid.min);  // shortest round-trip text: exact
    CHECK(number(kv.at("grid.resolution")) == c.grid.resolution);
    CHECK(number(kv.at("grid.size")) == c.grid.size);
    CHECK(number(kv.at("ego_length")) == c.ego_length);
    CHECK(number(kv.at("ego_width")) == c.ego_width);
    CHECK(number(kv.at("ego_offset")) == c.ego_offset);
    CHECK(kv.at("path_origin") == ev::to_string(c.path_origin));
    CHECK(contains(text.c_str(), c.path_origin == ev::PathOrigin::lidar_top ? "must be LIDAR_TOP positions"
                                                                            : "must be ego-pose (rear-axle / IMU) positions"));
    CHECK(kv.at("heading") == ev::to_string(c.heading));
    CHECK(number(kv.at("heading_min_step")) == c.heading_min_step);
    CHECK(kv.at("classes") == ev::to_string(c.classes));
    CHECK(kv.at("samples") == ev::to_string(c.samples));
    CHECK(kv.at("mask_gt_collisions") == (c.mask_gt_collisions ? "true" : "false"));
    CHECK(number(kv.at("steps")) == c.steps);
    CHECK(number(kv.at("dt")) == c.dt);
    CHECK(kv.at("horizons") == std::to_string(c.horizons[0]) + "," + std::to_string(c.horizons[1]) + "," +
                                   std::to_string(c.horizons[2]));
    // The modes are explained in words, with the reference they come from.
    CHECK(contains(text.c_str(), c.l2 == ev::L2Mode::at_t ? "at step T (UniAD)" : "over steps 1..T"));
    if (c.collision == ev::CollisionMode::any_to_t) CHECK(contains(text.c_str(), "at one step or more"));
    CHECK(contains(text.c_str(), "1 s, 2 s, 3 s"));
    // ST-P3's history requirement is spelled out for its sample set only.
    CHECK(contains(text.c_str(), "2 past keyframes") == (c.name == "stp3"));
    // The index arithmetic of the method and of the indexing, one line each.
    if (c.method == ev::CollisionMethod::raster) {
      CHECK(contains(text.c_str(), "bx = min + res/2"));
      CHECK(contains(text.c_str(), "trunc toward zero"));
      CHECK(contains(text.c_str(), "clipped to [0, N-1]"));
      CHECK(contains(text.c_str(), "is skipped"));
      CHECK(contains(text.c_str(), "GT mask = the box check of the GT path"));
    }
    const std::size_t ix = text.find("\nindexing: ");
    REQUIRE(ix != std::string::npos);
    const std::string ix_line = text.substr(ix + 1, text.find('\n', ix + 1) - ix - 1);
    CHECK_MESSAGE(contains(ix_line.c_str(), "box ") , ix_line);
    CHECK_MESSAGE(contains(ix_line.c_str(), "point "), ix_line);
    CHECK_MESSAGE(contains(ix_line.c_str(), "trunc(f32("), ix_line);
    // snprintf-style truncation: the same length, cap - 1 characters and a NUL written.
    char small[16];
    std::memset(small, 'x', sizeof small);
    CHECK(ev::describe(c, small, sizeof small) == need);
    CHECK(std::strlen(small) == 15);
    CHECK(std::string_view(small) == text.substr(0, 15));
  }
}

namespace {
// A strict reader for the JSON describe_json() writes (RFC 8259 objects, arrays, strings, numbers,
// true/false/null; no extension accepted): flattens it to path -> scalar, e.g. "grid.size" -> "200",
// "horizons[1]" -> "4", strings unescaped. Here rather than nlohmann::json, which would double this
// TU's compile time; tests/eval/test_report.cpp reads the same object with nlohmann.
struct JsonReader {
  std::string_view s;
  std::size_t i = 0;
  std::map<std::string, std::string> out;
  bool ok = true;

  void ws() {
    while (i < s.size() && (s[i] == ' ' || s[i] == '\n' || s[i] == '\r' || s[i] == '\t')) ++i;
  }
  bool eat(char c) {
    ws();
    if (i < s.size() && s[i] == c) return ++i, true;
    return false;
  }
  std::string string() {
    std::string r;
    if (!eat('"')) return ok = false, r;
    while (i < s.size() && s[i] != '"') {
      const auto u = static_cast<unsigned char>(s[i]);
      if (u < 0x20) return ok = false, r;
      if (s[i] != '\\') {
        r += s[i++];
        continue;
      }
      if (++i >= s.size()) return ok = false, r;
      const char e = s[i++];
      if (e == '"' || e == '\\' || e == '/') {
        r += e;
      } else if (e == 'n') {
        r += '\n';
      } else if (e == 't') {
        r += '\t';
      } else if (e == 'u' && i + 4 <= s.size()) {
        const unsigned long v = std::strtoul(std::string(s.substr(i, 4)).c_str(), nullptr, 16);
        if (v >= 0x80) return ok = false, r;  // describe_json only escapes ASCII controls
        r += static_cast<char>(v);
        i += 4;
      } else {
        return ok = false, r;
      }
    }
    if (!eat('"')) ok = false;
    return r;
  }
  void value(const std::string& path) {
    ws();
    if (i >= s.size()) return void(ok = false);
    if (s[i] == '{') {
      ++i;
      if (eat('}')) return;
      do {
        ws();
        const std::string k = string();
        if (!eat(':')) return void(ok = false);
        value(path.empty() ? k : path + "." + k);
      } while (ok && eat(','));
      if (!eat('}')) ok = false;
    } else if (s[i] == '[') {
      ++i;
      if (eat(']')) return;
      std::size_t k = 0;
      do value(path + "[" + std::to_string(k++) + "]");
      while (ok && eat(','));
      if (!eat(']')) ok = false;
    } else if (s[i] == '"') {
      put(path, string());
    } else {
      const std::size_t b = i;
      while (i < s.size() && std::strchr("+-.0123456789eEtruefalsn", s[i]) != nullptr) ++i;
      const std::string tok(s.substr(b, i - b));
      if (tok != "true" && tok != "false" && tok != "null") {
        char* end = nullptr;
        std::strtod(tok.c_str(), &end);
        if (tok.empty() || *end != '\0' || tok[0] == '+' || tok[0] == '.') return void(ok = false);
      }
      put(path, tok);
    }
  }
  void put(const std::string& path, const std::string& v) {
    if (out.count(path) != 0) ok = false;  // duplicate key
    out[path] = v;
  }
  static std::map<std::string, std::string> parse(std::string_view text, bool& good) {
    JsonReader r;
    r.s = text;
    r.ws();
    const bool object = r.i < text.size() && text[r.i] == '{';
    r.value("");
    r.ws();
    good = r.ok && object && r.i == text.size();
    return r.out;
  }
};
}  // namespace

TEST_CASE("convention: describe_json() is one JSON object with every field") {
  ev::MetricConvention mine = ev::bev_planner();
  mine.name = "quote\" backslash\\ tab\t";  // escaped, not breaking the object
  for (const ev::MetricConvention& c : {ev::uniad(), ev::stp3(), ev::vad(), ev::bev_planner(), mine}) {
    const std::size_t need = ev::describe_json(c, nullptr, 0);
    std::vector<char> buf(need + 1);
    CHECK(ev::describe_json(c, buf.data(), buf.size()) == need);
    const std::string text(buf.data());
    CHECK(text.find('\n') == std::string::npos);
    bool good = false;
    const auto j = JsonReader::parse(text, good);
    REQUIRE_MESSAGE(good, text);
    // The 21 describe() keys, flattened: 20 scalars (grid.* as three) and horizons[0..2].
    CHECK(j.size() == 23);
    CHECK(j.at("path_origin") == ev::to_string(c.path_origin));
    CHECK(j.at("name") == c.name);
    CHECK(j.at("source") == c.source);
    CHECK(j.at("l2") == ev::to_string(c.l2));
    CHECK(j.at("collision") == ev::to_string(c.collision));
    CHECK(j.at("method") == ev::to_string(c.method));
    CHECK(j.at("indexing") == ev::to_string(c.indexing));
    CHECK(number(j.at("grid.min")) == c.grid.min);  // shortest round-trip text: exact
    CHECK(number(j.at("grid.resolution")) == c.grid.resolution);
    CHECK(j.at("grid.size") == std::to_string(c.grid.size));
    CHECK(number(j.at("ego_length")) == c.ego_length);
    CHECK(number(j.at("ego_width")) == c.ego_width);
    CHECK(number(j.at("ego_offset")) == c.ego_offset);
    CHECK(j.at("heading") == ev::to_string(c.heading));
    CHECK(number(j.at("heading_min_step")) == c.heading_min_step);
    CHECK(j.at("classes") == ev::to_string(c.classes));
    CHECK(j.at("samples") == ev::to_string(c.samples));
    CHECK(j.at("mask_gt_collisions") == (c.mask_gt_collisions ? "true" : "false"));
    CHECK(j.at("steps") == std::to_string(c.steps));
    CHECK(number(j.at("dt")) == c.dt);
    for (std::size_t h = 0; h < 3; ++h) CHECK(j.at("horizons[" + std::to_string(h) + "]") == std::to_string(c.horizons[h]));
  }
  // The reader is strict: it refuses what is not JSON.
  for (const char* bad : {"{\"a\":1,}", "{\"a\":1}x", "{\"a\":\"\t\"}", "{\"a\":+1}", "{\"a\":1,\"a\":2}", "[1]"}) {
    bool good = true;
    JsonReader::parse(bad, good);
    CHECK_MESSAGE(!good, bad);
  }
}

TEST_CASE("convention: to_string spellings") {
  CHECK(ev::to_string(ev::L2Mode::mean_to_t) == "mean_to_t");
  CHECK(ev::to_string(ev::CollisionMode::any_to_t) == "any_to_t");
  CHECK(ev::to_string(ev::CollisionMethod::exact) == "exact");
  CHECK(ev::to_string(ev::RasterIndexing::bev_planner) == "bev_planner");
  CHECK(ev::to_string(ev::EgoHeading::waypoint_heading) == "waypoint_heading");
  CHECK(ev::to_string(ev::OccupancyClasses::vehicles_and_pedestrians) == "vehicles_and_pedestrians");
  CHECK(ev::to_string(ev::SampleFilter::all_samples) == "all_samples");
  CHECK(ev::to_string(ev::PathOrigin::lidar_top) == "lidar_top");
  CHECK(ev::to_string(ev::PathOrigin::rear_axle) == "rear_axle");
  CHECK(ev::to_string(static_cast<ev::PathOrigin>(2)) == "invalid");
}

TEST_CASE("metrics: L2 at_t and mean_to_t, derived by hand") {
  // Per-step mean L2 = 2 3 4 5 6 7 (add_two).
  // at_t:      T=2 -> 3,  T=4 -> 5,  T=6 -> 7;                 average (3+5+7)/3 = 5
  // mean_to_t: T=2 -> (2+3)/2 = 2.5,  T=4 -> 14/4 = 3.5,  T=6 -> 27/6 = 4.5;  average 3.5
  ev::MetricAccumulator at = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::fully_valid));
  ev::MetricAccumulator mean = make(conv(ev::L2Mode::mean_to_t, ev::CollisionMode::at_t, ev::SampleFilter::fully_valid));
  add_two(at);
  add_two(mean);
  const ev::MetricTable a = at.table(), m = mean.table();
  CHECK(a.samples_seen == 2);
  CHECK(a.samples_counted == 2);
  CHECK(a.steps == 6);
  const double step[6] = {2, 3, 4, 5, 6, 7};
  for (std::size_t t = 0; t < 6; ++t) {
    CHECK(a.l2_step[t] == step[t]);
    CHECK(m.l2_step[t] == step[t]);
  }
  CHECK(a.l2 == std::array<double, 3>{3, 5, 7});
  CHECK(a.l2_avg == 5);
  CHECK(m.l2 == std::array<double, 3>{2.5, 3.5, 4.5});
  CHECK(m.l2_avg == 3.5);
  CHECK(a.convention.name == "hand");
}

TEST_CASE("metrics: collision at_t, mean_to_t and any_to_t, derived by hand") {
  // Box rates per step 0 .5 0 .5 .5 0; s1 collides at step 2, s2 at steps 4 and 5.
  //   at_t:      T=2 -> .5,  T=4 -> .5,  T=6 -> 0;          average 1/3
  //   mean_to_t: T=2 -> .5/2 = .25,  T=4 -> 1/4 = .25,  T=6 -> 1.5/6 = .25;  average .25
  //   any_to_t:  T=2 -> s1 only = .5,  T=4 -> both = 1,  T=6 -> 1;   average 2.5/3
  // Point rates per step .5 0 0 0 0 0 (s1 at step 1):
  //   at_t 0 0 0;  mean_to_t .25, .125, 1/12;  any_to_t .5 .5 .5
  // any_to_t differs from mean_to_t exactly where a sample collides at several steps (s2).
  using CM = ev::CollisionMode;
  ev::MetricAccumulator at = make(conv(ev::L2Mode::at_t, CM::at_t, ev::SampleFilter::fully_valid));
  ev::MetricAccumulator mean = make(conv(ev::L2Mode::at_t, CM::mean_to_t, ev::SampleFilter::fully_valid));
  ev::MetricAccumulator any = make(conv(ev::L2Mode::at_t, CM::any_to_t, ev::SampleFilter::fully_valid));
  add_two(at);
  add_two(mean);
  add_two(any);
  const ev::MetricTable a = at.table(), m = mean.table(), y = any.table();
  const double box_step[6] = {0, .5, 0, .5, .5, 0};
  for (std::size_t t = 0; t < 6; ++t) {
    CHECK(a.box_col_step[t] == box_step[t]);
    CHECK(y.box_col_step[t] == box_step[t]);
    CHECK(a.point_col_step[t] == (t == 0 ? .5 : 0));
  }
  CHECK(a.box_col == std::array<double, 3>{.5, .5, 0});
  CHECK(a.box_col_avg == doctest::Approx(1.0 / 3).epsilon(1e-15));  // (.5+.5+0)/3: one rounding
  CHECK(m.box_col == std::array<double, 3>{.25, .25, .25});
  CHECK(m.box_col_avg == .25);
  CHECK(y.box_col == std::array<double, 3>{.5, 1, 1});
  CHECK(y.box_col_avg == doctest::Approx(2.5 / 3).epsilon(1e-15));
  CHECK(a.point_col == std::array<double, 3>{0, 0, 0});
  CHECK(m.point_col[0] == .25);
  CHECK(m.point_col[1] == .125);
  CHECK(m.point_col[2] == doctest::Approx(1.0 / 12).epsilon(1e-15));  // .5 / 6: one rounding
  CHECK(y.point_col == std::array<double, 3>{.5, .5, .5});
}

TEST_CASE("metrics: GT collisions mask the point and the box check") {
  // s1: box and point collide at step 2, where the GT path's own box collides too; GT also collides
  // at step 5 where the prediction does not. s2: box collides at step 2, no GT collision.
  //   masked:   box rate at step 2 = (0 + 1)/2 = .5, point rate 0;  gt_collisions_masked = 2 (s1's steps 2, 5)
  //   unmasked: box rate at step 2 = (1 + 1)/2 = 1,  point rate .5; nothing masked
  for (bool mask : {true, false}) {
    ev::MetricAccumulator acc = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::fully_valid, mask));
    REQUIRE(acc.add(result({1, 1, 1, 1, 1, 1}, {0, 1, 0, 0, 0, 0}, {0, 1, 0, 0, 0, 0}, {0, 1, 0, 0, 1, 0})).is_ok());
    REQUIRE(acc.add(result({1, 1, 1, 1, 1, 1}, {0, 1, 0, 0, 0, 0})).is_ok());
    const ev::MetricTable t = acc.table();
    CHECK(t.box_col_step[1] == (mask ? .5 : 1.0));
    CHECK(t.point_col_step[1] == (mask ? 0.0 : .5));
    CHECK(t.box_col[0] == t.box_col_step[1]);  // at_t, T = 2
    CHECK(t.gt_collisions_masked == (mask ? 2 : 0));
    CHECK(t.samples_counted == 2);  // masking never changes a denominator
  }
  // With any_to_t, a masked step does not count as "any": s1's only collision is masked.
  ev::MetricAccumulator any = make(conv(ev::L2Mode::at_t, ev::CollisionMode::any_to_t, ev::SampleFilter::fully_valid));
  REQUIRE(any.add(result({1, 1, 1, 1, 1, 1}, {0, 1, 0, 0, 0, 0}, {}, {0, 1, 0, 0, 0, 0})).is_ok());
  CHECK(any.table().box_col == std::array<double, 3>{0, 0, 0});
}

TEST_CASE("metrics: all_samples (UniAD) vs fully_valid (ST-P3): invalid steps and denominators") {
  // s1: l2 = 1 at every step, valid, box collision at step 6.
  // s2: l2 = 3, step 6 invalid (its l2 99 and box collision there must not be read), box at step 1.
  //   all_samples, n = 2: l2 per step 2 2 2 2 2 (1+0)/2 = .5; box per step .5 0 0 0 0 (1+0)/2 = .5
  //     at_t T=6: l2 .5, box .5;  mean_to_t T=6: l2 10.5/6 = 1.75, box 1/6
  //   fully_valid, n = 1 (s2 left out, still seen): l2 1 everywhere, box 0 0 0 0 0 1
  const auto s1 = result({1, 1, 1, 1, 1, 1}, {0, 0, 0, 0, 0, 1});
  const auto s2 = result({3, 3, 3, 3, 3, 99}, {1, 0, 0, 0, 0, 1}, {}, {}, {1, 1, 1, 1, 1, 0});
  ev::MetricAccumulator all = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::all_samples));
  ev::MetricAccumulator all_mean = make(conv(ev::L2Mode::mean_to_t, ev::CollisionMode::mean_to_t, ev::SampleFilter::all_samples));
  ev::MetricAccumulator full = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::fully_valid));
  for (auto* acc : {&all, &all_mean, &full}) {
    REQUIRE(acc->add(s1).is_ok());
    REQUIRE(acc->add(s2).is_ok());
  }
  const ev::MetricTable a = all.table(), am = all_mean.table(), f = full.table();
  CHECK(a.samples_seen == 2);
  CHECK(a.samples_counted == 2);
  CHECK(a.l2_step == std::array<double, ev::kMaxSteps>{2, 2, 2, 2, 2, .5});
  CHECK(a.box_col_step[0] == .5);
  CHECK(a.box_col_step[5] == .5);
  CHECK(a.l2[2] == .5);
  CHECK(a.box_col[2] == .5);
  CHECK(am.l2[2] == 1.75);
  CHECK(am.box_col[2] == doctest::Approx(1.0 / 6).epsilon(1e-15));  // 2 / 12: one rounding
  CHECK(f.samples_seen == 2);
  CHECK(f.samples_counted == 1);
  CHECK(f.l2 == std::array<double, 3>{1, 1, 1});
  CHECK(f.box_col == std::array<double, 3>{0, 0, 1});
}

TEST_CASE("metrics: no sample counted gives NaN, not 0") {
  ev::MetricAccumulator acc = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::fully_valid));
  REQUIRE(acc.add(result({1, 1, 1, 1, 1, 1}, {}, {}, {}, {0, 1, 1, 1, 1, 1})).is_ok());
  const ev::MetricTable t = acc.table();
  CHECK(t.samples_seen == 1);
  CHECK(t.samples_counted == 0);
  CHECK(std::isnan(t.l2[0]));
  CHECK(std::isnan(t.box_col_avg));
  CHECK(std::isnan(t.l2_step[0]));
}

TEST_CASE("metrics: add(SampleResult) refuses a bad result and accumulates nothing") {
  ev::MetricAccumulator acc = make(conv(ev::L2Mode::at_t, ev::CollisionMode::at_t, ev::SampleFilter::all_samples));
  REQUIRE(acc.add(result({1, 1, 1, 1, 1, 1})).is_ok());
  ev::SampleResult r = result({1, 1, 1, 1, 1, 1});
  r.steps = 5;
  vdt::Status s = acc.add(r);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK(contains(s.message(), "sample 1:"));
  r = result({1, 1, std::nan(""), 1, 1, 1});
  s = acc.add(r);
  CHECK(s.code() == Errc::not_finite);
  CHECK_MESSAGE(contains(s.message(), "sample 2: l2 at step 2 is nan"), s.message());
  r = result({1, 1, 1, -1, 1, 1});
  CHECK(acc.add(r).code() == Errc::not_finite);
  CHECK(acc.calls() == 4);
  CHECK(acc.table().samples_seen == 1);
  CHECK(acc.table().l2_step[2] == 1);
}

namespace {
// Two-step-or-more inputs in the ego frame for SampleView: pred and gt 6 waypoints.
template <class S>
struct Paths {
  S pred[12], gt[12];
  Paths() {
    for (int t = 0; t < 6; ++t) {
      // Dyadic values, exact in float: x = 2.5 (t + 1) m, pred 0.75 m to the left of gt and 0.25 m ahead.
      gt[2 * t] = static_cast<S>(2.5 * (t + 1));
      gt[2 * t + 1] = static_cast<S>(0.5);
      pred[2 * t] = static_cast<S>(2.5 * (t + 1) + 0.25);
      pred[2 * t + 1] = static_cast<S>(1.25);
    }
  }
};
}  // namespace

TEST_CASE("metrics: add(SampleView), raster: L2 in double, empty and full occupancy, UniAD's invalid steps") {
  // L2 at every step = sqrt(0.25^2 + 0.75^2) = sqrt(0.625).
  const double l2 = std::sqrt(0.625);
  static std::uint8_t empty[6 * 200 * 200] = {};
  static std::uint8_t full[6 * 200 * 200];
  std::memset(full, 1, sizeof full);
  Paths<float> p;
  const std::uint8_t valid[6] = {1, 1, 1, 1, 0, 0};  // the last two steps unknown
  for (const ev::MetricConvention& c : {ev::uniad(), ev::stp3(), ev::vad()}) {
    ev::MetricAccumulator acc = make(c);
    ev::SampleView<float> v{Span<const float>(p.pred), Span<const float>(p.gt), {}, {empty, 6, 200}, {}};
    REQUIRE(acc.add(v).is_ok());
    v.valid = Span<const std::uint8_t>(valid);
    REQUIRE(acc.add(v).is_ok());
    const ev::MetricTable t = acc.table();
    CHECK(t.box_col_avg == 0);  // nothing to hit
    CHECK(t.point_col_avg == 0);
    CHECK(t.samples_seen == 2);
    if (c.samples == ev::SampleFilter::all_samples) {
      // UniAD: both counted; steps 5, 6 add 0 for the second: l2 at T=6 = (l2 + 0)/2.
      // Tolerance: sqrt(0.625) + sqrt(0.625) and / 2 round once each: 1e-15 relative.
      CHECK(t.samples_counted == 2);
      CHECK(t.l2[1] == doctest::Approx(l2).epsilon(1e-15));  // T = 4, both valid
      CHECK(t.l2[2] == doctest::Approx(l2 / 2).epsilon(1e-15));
    } else {
      CHECK(t.samples_counted == 1);
      CHECK(t.l2[2] == doctest::Approx(l2).epsilon(1e-15));
    }
  }
  // Every cell occupied: the prediction and the GT path collide at every step; with masking every
  // step is masked (rates 0, 6 masked pairs), without it every rate is 1.
  for (bool mask : {true, false}) {
    ev::MetricConvention c = ev::stp3();
    c.mask_gt_collisions = mask;
    ev::MetricAccumulator acc = make(c);
    REQUIRE(acc.add(ev::SampleView<float>{Span<const float>(p.pred), Span<const float>(p.gt), {}, {full, 6, 200}, {}}).is_ok());
    const ev::MetricTable t = acc.table();
    CHECK(t.gt_collisions_masked == (mask ? 6 : 0));
    CHECK(t.box_col_avg == (mask ? 0.0 : 1.0));
    CHECK(t.point_col_avg == (mask ? 0.0 : 1.0));
  }
}

TEST_CASE("metrics: float and double inputs give the same table") {
  // The inputs are exact in float, L2 and the sums are done in double: identical tables (==).
  static std::uint8_t occ200[6 * 200 * 200] = {};
  static std::uint8_t occ1000[6 * 1000 * 1000] = {};
  // Occupied cells near the predicted waypoints at steps 1 and 3 (canonical i forward, j left; the
  // cell of x = 2.75 m, y = 1.25 m is i = 105, j = 102 at -50 m / 0.5 m, i = 527, j = 512 at 0.1 m).
  occ200[(0 * 200 + 105) * 200 + 102] = 1;
  occ200[(2 * 200 + 110) * 200 + 102] = 1;
  occ1000[(0 * 1000 + 527) * 1000 + 512] = 1;
  occ1000[(2 * 1000 + 552) * 1000 + 512] = 1;
  Paths<float> pf;
  Paths<double> pd;
  for (const ev::MetricConvention& c : {ev::uniad(), ev::stp3(), ev::vad(), ev::bev_planner()}) {
    const ev::OccupancyView occ{c.grid.size == 200 ? occ200 : occ1000, 6, c.grid.size};
    ev::MetricAccumulator af = make(c), ad = make(c);
    REQUIRE(af.add(ev::SampleView<float>{Span<const float>(pf.pred), Span<const float>(pf.gt), {}, occ, {}}).is_ok());
    REQUIRE(ad.add(ev::SampleView<double>{Span<const double>(pd.pred), Span<const double>(pd.gt), {}, occ, {}}).is_ok());
    const ev::MetricTable tf = af.table(), td = ad.table();
    CHECK(tf.l2_step == td.l2_step);
    CHECK(tf.box_col_step == td.box_col_step);
    CHECK(tf.point_col_step == td.point_col_step);
    CHECK(tf.l2 == td.l2);
    CHECK(tf.box_col == td.box_col);
    CHECK(tf.point_col == td.point_col);
    CHECK(tf.gt_collisions_masked == td.gt_collisions_masked);
  }
}

TEST_CASE("metrics: add(SampleView), exact method") {
  // A 2 m x 2 m vehicle (yaw 0.3) centred on the prediction's step-2 waypoint (5.25, 1.25): the
  // predicted box and point collide. The GT waypoint (5, 0.5) puts its ego box over x 3.458 .. 7.542,
  // y -0.425 .. 1.425, which holds the vehicle's centre: GT collides at step 2 too. A vehicle at
  // step 4, 20 m to the left, hits nothing. A 0.5 m pedestrian on the prediction's step-5 waypoint
  // (12.75, 1.25) counts only with vehicles_and_pedestrians; it spans y 1.0 .. 1.5, inside the GT
  // ego box's y range at step 5 (x 10.958 .. 15.042), so GT collides there as well.
  Paths<double> p;
  const ev::AgentBox<double> boxes[] = {
      {1, ev::BoxClass::vehicle, {5.25, 1.25, 0.3, 2.0, 2.0}},
      {3, ev::BoxClass::vehicle, {10.25, 21.25, 0.0, 4.0, 2.0}},
      {4, ev::BoxClass::pedestrian, {12.75, 1.25, 0.0, 0.5, 0.5}},
  };
  for (ev::OccupancyClasses classes : {ev::OccupancyClasses::vehicles, ev::OccupancyClasses::vehicles_and_pedestrians}) {
    ev::MetricConvention c = ev::stp3();
    c.name = "exact";
    c.method = ev::CollisionMethod::exact;
    c.classes = classes;
    c.mask_gt_collisions = false;
    ev::MetricAccumulator acc = make(c);
    ev::SampleResult r;
    ev::SampleView<double> v{Span<const double>(p.pred), Span<const double>(p.gt), {}, {}, Span<const ev::AgentBox<double>>(boxes)};
    REQUIRE(acc.evaluate(v, r).is_ok());
    const bool peds = classes == ev::OccupancyClasses::vehicles_and_pedestrians;
    CHECK(r.box_col == std::array<std::uint8_t, ev::kMaxSteps>{0, 1, 0, 0, peds ? std::uint8_t{1} : std::uint8_t{0}});
    CHECK(r.point_col == r.box_col);  // each hit box contains the prediction's waypoint
    CHECK(r.gt_col[1] == 1);
    CHECK(r.gt_col[3] == 0);
    CHECK(r.gt_col[4] == (peds ? 1 : 0));  // the GT ego box (to y = 1.425) reaches the pedestrian (from 1.0)
    REQUIRE(acc.add(v).is_ok());
    c.mask_gt_collisions = true;
    ev::MetricAccumulator masked = make(c);
    REQUIRE(masked.add(v).is_ok());
    CHECK(masked.table().box_col_avg == 0);  // every predicted hit has a GT hit at the same step
    CHECK(acc.table().box_col_step[1] == 1);
  }
  // A box at a step past the path is an error that names the sample.
  const ev::AgentBox<double> late[] = {{6, ev::BoxClass::vehicle, {0, 0, 0, 1, 1}}};
  ev::MetricConvention c = ev::stp3();
  c.method = ev::CollisionMethod::exact;
  ev::MetricAccumulator acc = make(c);
  const vdt::Status s = acc.add(ev::SampleView<double>{Span<const double>(p.pred), Span<const double>(p.gt), {}, {}, Span<const ev::AgentBox<double>>(late)});
  CHECK(!s.is_ok());
  CHECK_MESSAGE(contains(s.message(), "sample 0: boxes"), s.message());
}

TEST_CASE("metrics: add(SampleView) refuses bad input, naming the sample, the tensor and the step") {
  static std::uint8_t occ[6 * 200 * 200] = {};
  Paths<float> p;
  ev::MetricAccumulator acc = make(ev::stp3());
  const ev::SampleView<float> good{Span<const float>(p.pred), Span<const float>(p.gt), {}, {occ, 6, 200}, {}};
  REQUIRE(acc.add(good).is_ok());
  REQUIRE(acc.add(good).is_ok());

  ev::SampleView<float> v = good;
  v.pred = Span<const float>(p.pred, 11);
  vdt::Status s = acc.add(v);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK_MESSAGE(contains(s.message(), "sample 2: pred has 11 values, expected steps x 2 = 12"), s.message());

  v = good;
  v.gt = Span<const float>(p.gt, 10);
  s = acc.add(v);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK_MESSAGE(contains(s.message(), "sample 3: gt has 10 values"), s.message());

  const std::uint8_t valid5[5] = {1, 1, 1, 1, 1};
  v = good;
  v.valid = Span<const std::uint8_t>(valid5);
  s = acc.add(v);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK_MESSAGE(contains(s.message(), "sample 4: valid has 5 flags"), s.message());

  float gt_nan[12];
  std::memcpy(gt_nan, p.gt, sizeof gt_nan);
  gt_nan[7] = std::numeric_limits<float>::quiet_NaN();  // step 3, y
  v = good;
  v.gt = Span<const float>(gt_nan);
  s = acc.add(v);
  CHECK(s.code() == Errc::not_finite);
  CHECK_MESSAGE(contains(s.message(), "sample 5: gt step 3 y is nan"), s.message());

  float pred_inf[12];
  std::memcpy(pred_inf, p.pred, sizeof pred_inf);
  pred_inf[0] = -std::numeric_limits<float>::infinity();
  v = good;
  v.pred = Span<const float>(pred_inf);
  s = acc.add(v);
  CHECK(s.code() == Errc::not_finite);
  CHECK_MESSAGE(contains(s.message(), "sample 6: pred step 0 x is -inf"), s.message());

  v = good;
  v.occupancy = {occ, 6, 199};
  s = acc.add(v);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK_MESSAGE(contains(s.message(), "sample 7: occupancy is 199 x 199"), s.message());

  v = good;
  v.occupancy = {occ, 5, 200};
  s = acc.add(v);
  CHECK(s.code() == Errc::shape_mismatch);
  CHECK_MESSAGE(contains(s.message(), "sample 8: occupancy has 5 steps"), s.message());

  v = good;
  v.occupancy = {};
  s = acc.add(v);
  CHECK(s.code() == Errc::invalid_argument);
  CHECK_MESSAGE(contains(s.message(), "sample 9: occupancy has no data"), s.message());

  // Nothing of the refused samples was accumulated.
  CHECK(acc.calls() == 10);
  const ev::MetricTable t = acc.table();
  CHECK(t.samples_seen == 2);
  CHECK(t.samples_counted == 2);
  CHECK(t.l2_step[3] == doctest::Approx(std::sqrt(0.625)).epsilon(1e-15));  // (a + a) / 2: one rounding
}

TEST_CASE("metrics: create, add and table never allocate") {
  static std::uint8_t occ[6 * 200 * 200] = {};
  Paths<float> p;
  const auto counts = vdt::testing::count_allocations([&] {
    auto acc = ev::MetricAccumulator::create(ev::uniad());
    REQUIRE(acc.has_value());
    for (int k = 0; k < 3; ++k) {
      REQUIRE(acc->add(ev::SampleView<float>{Span<const float>(p.pred), Span<const float>(p.gt), {}, {occ, 6, 200}, {}}).is_ok());
    }
    CHECK(acc->table().samples_counted == 3);
    char buf[4096];
    CHECK(ev::describe(acc->convention(), buf, sizeof buf) < sizeof buf);
    CHECK(ev::describe_json(acc->convention(), buf, sizeof buf) < sizeof buf);
  });
  CHECK(counts.total() == 0);
}

TEST_CASE("metrics: random results against a per-sample re-computation of every mode") {
  // The accumulator sums per step and divides at the end; here each sample's horizon value is
  // computed first (its value at T, its mean over steps < T, its max over steps < T, all after
  // masking) and then averaged over the counted samples, the order the references' drivers use.
  // Tolerance 1e-12 relative: the two orders round differently, by at most ~200 additions of
  // values <= 10 in double (~1e-14 relative).
  vdt::PhiloxStream rng(15, 1);
  std::vector<ev::SampleResult> samples(200);
  for (ev::SampleResult& r : samples) {
    r.steps = 6;
    for (std::size_t t = 0; t < 6; ++t) {
      r.valid[t] = rng.uniform<double>() < 0.9 ? 1 : 0;
      r.l2[t] = r.valid[t] ? 10 * rng.uniform<double>() : 0.0;
      r.box_col[t] = rng.uniform<double>() < 0.2 ? 1 : 0;
      r.point_col[t] = rng.uniform<double>() < 0.1 ? 1 : 0;
      r.gt_col[t] = rng.uniform<double>() < 0.1 ? 1 : 0;
    }
  }
  using CM = ev::CollisionMode;
  for (ev::SampleFilter filter : {ev::SampleFilter::all_samples, ev::SampleFilter::fully_valid}) {
    for (bool mask : {true, false}) {
      for (ev::L2Mode l2m : {ev::L2Mode::at_t, ev::L2Mode::mean_to_t}) {
        for (CM cm : {CM::at_t, CM::mean_to_t, CM::any_to_t}) {
          ev::MetricAccumulator acc = make(conv(l2m, cm, filter, mask));
          for (const ev::SampleResult& r : samples) REQUIRE(acc.add(r).is_ok());
          const ev::MetricTable tab = acc.table();
          std::array<double, 3> l2{}, box{}, point{};
          std::int64_t n = 0, masked = 0;
          for (const ev::SampleResult& r : samples) {
            bool all_valid = true;
            for (std::size_t t = 0; t < 6; ++t) all_valid = all_valid && r.valid[t] != 0;
            if (filter == ev::SampleFilter::fully_valid && !all_valid) continue;
            ++n;
            double l2s[6], bs[6], ps[6];
            for (std::size_t t = 0; t < 6; ++t) {
              const bool v = r.valid[t] != 0, g = mask && r.gt_col[t] != 0;
              masked += v && g ? 1 : 0;
              l2s[t] = v ? r.l2[t] : 0.0;
              bs[t] = v && !g && r.box_col[t] ? 1.0 : 0.0;
              ps[t] = v && !g && r.point_col[t] ? 1.0 : 0.0;
            }
            for (std::size_t h = 0; h < 3; ++h) {
              const auto T = static_cast<std::size_t>(2 * (h + 1));
              double sl = 0, sb = 0, sp = 0, mb = 0, mp = 0;
              for (std::size_t t = 0; t < T; ++t) {
                sl += l2s[t];
                sb += bs[t];
                sp += ps[t];
                mb = std::max(mb, bs[t]);
                mp = std::max(mp, ps[t]);
              }
              l2[h] += l2m == ev::L2Mode::at_t ? l2s[T - 1] : sl / static_cast<double>(T);
              box[h] += cm == CM::at_t ? bs[T - 1] : cm == CM::mean_to_t ? sb / static_cast<double>(T) : mb;
              point[h] += cm == CM::at_t ? ps[T - 1] : cm == CM::mean_to_t ? sp / static_cast<double>(T) : mp;
            }
          }
          REQUIRE(n > 20);  // ~0.9^6 of 200 samples are fully valid
          CHECK(tab.samples_counted == n);
          CHECK(tab.samples_seen == 200);
          CHECK(tab.gt_collisions_masked == masked);
          for (std::size_t h = 0; h < 3; ++h) {
            const double dn = static_cast<double>(n);
            CHECK(tab.l2[h] == doctest::Approx(l2[h] / dn).epsilon(1e-12));
            CHECK(tab.box_col[h] == doctest::Approx(box[h] / dn).epsilon(1e-12));
            CHECK(tab.point_col[h] == doctest::Approx(point[h] / dn).epsilon(1e-12));
          }
        }
      }
    }
  }
}

TEST_CASE("metrics: L2 of far but finite coordinates is finite (hypot), an overflowing difference is refused") {
  ev::MetricConvention c = ev::stp3();
  c.method = ev::CollisionMethod::exact;  // no occupancy needed; no boxes
  double pred[12] = {}, gt[12] = {};
  pred[0] = 3e200;  // dx * dx overflows double; hypot does not: l2 = hypot(3e200, 4e200) = 5e200
  pred[1] = 4e200;
  ev::MetricAccumulator acc = make(c);
  const vdt::Status s = acc.add(ev::SampleView<double>{Span<const double>(pred), Span<const double>(gt), {}, {}, {}});
  REQUIRE_MESSAGE(s.is_ok(), s.message());
  // hypot is correctly rounded to within an ulp; 5e200 is the exact value's double.
  CHECK(std::fabs(acc.table().l2_step[0] - 5e200) <= 5e200 * 0x1p-52);
  pred[0] = 1.5e308;  // pred - gt = 3e308: beyond DBL_MAX, no finite L2 exists
  gt[0] = -1.5e308;
  const vdt::Status o = acc.add(ev::SampleView<double>{Span<const double>(pred), Span<const double>(gt), {}, {}, {}});
  CHECK(o.code() == Errc::out_of_range);
  CHECK_MESSAGE(contains(o.message(), "sample 1: pred and gt at step 0"), o.message());
  CHECK_MESSAGE(contains(o.message(), "overflows double"), o.message());
}
