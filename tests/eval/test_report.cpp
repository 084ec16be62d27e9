// eval/report.hpp: the markdown table's cells for hand-made MetricTables (expected texts derived
// by hand from the values), the JSON read back by nlohmann::json (test-only) field by field, the
// SVG's tags balanced with one polyline point per step, every refused input, and no allocation.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>
#include <nlohmann/json.hpp>

#include "alloc_counter.hpp"
#include "vdt/eval/report.hpp"

namespace ev = vdt::eval;

namespace {

struct StringSink {
  std::string* out;
  void operator()(std::string_view s) const { out->append(s.data(), s.size()); }
};

// A table under `c` whose values are easy to round by hand.
ev::MetricTable hand_table(const ev::MetricConvention& c) {
  ev::MetricTable t;
  t.convention = c;
  t.samples_seen = 120;
  t.samples_counted = 117;
  t.gt_collisions_masked = 4;
  t.steps = 6;
  for (std::size_t k = 0; k < 6; ++k) {
    t.l2_step[k] = 0.25 * static_cast<double>(k + 1);  // 0.25 .. 1.5
    t.box_col_step[k] = 0.001 * static_cast<double>(k);
    t.point_col_step[k] = 0.0005 * static_cast<double>(k);
  }
  t.l2 = {0.4149, 0.7051, 1.3349};
  t.l2_avg = 0.8183;
  t.box_col = {0.0, 0.0012, 0.0031};
  t.box_col_avg = 0.0014333;
  t.point_col = {0.0001, 0.0, 0.0029};
  t.point_col_avg = 0.001;
  return t;
}

std::vector<std::string> lines(const std::string& s) {
  std::vector<std::string> out;
  std::size_t start = 0;
  for (std::size_t nl; (nl = s.find('\n', start)) != std::string::npos; start = nl + 1) {
    out.push_back(s.substr(start, nl - start));
  }
  if (start < s.size()) out.push_back(s.substr(start));
  return out;
}

std::string describe_text(const ev::MetricConvention& c) {
  std::vector<char> buf(ev::kMaxDescription);
  const std::size_t n = ev::describe(c, buf.data(), buf.size());
  REQUIRE(n < buf.size());
  return std::string(buf.data(), n);
}

std::string describe_json_text(const ev::MetricConvention& c) {
  std::vector<char> buf(ev::kMaxDescription);
  const std::size_t n = ev::describe_json(c, buf.data(), buf.size());
  REQUIRE(n < buf.size());
  return std::string(buf.data(), n);
}

// Tags of an XML text, checked balanced; counts each element name. A tiny checker for the
// subset write_svg emits: <?xml ...?>, <name attr="...">, </name>, <name .../>.
struct XmlCheck {
  bool balanced = true;
  std::string error;
  std::vector<std::string> opened;  // names in document order
  std::vector<std::string> polyline_points;
  std::vector<std::string> texts;   // character data of <text> elements
};

XmlCheck check_xml(const std::string& s) {
  XmlCheck r;
  std::vector<std::string> stack;
  std::size_t i = 0;
  bool root_closed = false;
  while (i < s.size()) {
    if (s[i] != '<') {
      const std::size_t lt = s.find('<', i);
      const std::string data = s.substr(i, lt == std::string::npos ? std::string::npos : lt - i);
      if (!stack.empty() && stack.back() == "text") r.texts.push_back(data);
      if (lt == std::string::npos) break;
      i = lt;
      continue;
    }
    const std::size_t gt = s.find('>', i);
    if (gt == std::string::npos) {
      r.balanced = false;
      r.error = "unterminated tag";
      return r;
    }
    std::string tag = s.substr(i + 1, gt - i - 1);
    i = gt + 1;
    if (!tag.empty() && tag[0] == '?') continue;  // the XML declaration
    if (root_closed) {
      r.balanced = false;
      r.error = "content after the root element";
      return r;
    }
    if (!tag.empty() && tag[0] == '/') {
      const std::string name = tag.substr(1);
      if (stack.empty() || stack.back() != name) {
        r.balanced = false;
        r.error = "</" + name + "> closes " + (stack.empty() ? std::string("nothing") : stack.back());
        return r;
      }
      stack.pop_back();
      root_closed = stack.empty();
      continue;
    }
    const bool self_closing = !tag.empty() && tag.back() == '/';
    const std::string name = tag.substr(0, tag.find_first_of(" /"));
    r.opened.push_back(name);
    if (name == "polyline") {
      const std::size_t p = tag.find("points=\"");
      REQUIRE(p != std::string::npos);
      const std::size_t e = tag.find('"', p + 8);
      r.polyline_points.push_back(tag.substr(p + 8, e - p - 8));
    }
    // Attribute values must not hold a raw '<' or '&' that is not an entity.
    if (tag.find('<') != std::string::npos) {
      r.balanced = false;
      r.error = "'<' inside a tag";
      return r;
    }
    if (!self_closing) stack.push_back(name);
    if (self_closing && stack.empty()) root_closed = true;
  }
  if (!stack.empty()) {
    r.balanced = false;
    r.error = "unclosed <" + stack.back() + ">";
  }
  return r;
}

std::vector<std::pair<double, double>> points_of(const std::string& pts) {
  std::vector<std::pair<double, double>> out;
  std::size_t i = 0;
  while (i < pts.size()) {
    std::size_t sp = pts.find(' ', i);
    if (sp == std::string::npos) sp = pts.size();
    const std::string pair = pts.substr(i, sp - i);
    const std::size_t comma = pair.find(',');
    REQUIRE(comma != std::string::npos);
    out.emplace_back(std::stod(pair.substr(0, comma)), std::stod(pair.substr(comma + 1)));
    i = sp + 1;
  }
  return out;
}

}  // namespace

TEST_CASE("eval report: markdown table cells for a hand-made table") {
  const ev::MetricTable t = hand_table(ev::uniad());
  std::string out;
  REQUIRE(ev::write_markdown(ev::ReportRow{"ours", t}, StringSink{&out}).is_ok());
  const std::vector<std::string> ls = lines(out);
  REQUIRE(ls.size() >= 6);
  CHECK(ls[0] == "**Convention uniad**: 117 of 120 samples counted, 4 ground-truth collision steps masked.");
  CHECK(ls[1].empty());
  // uniad: horizons 2, 4, 6 steps of 0.5 s.
  CHECK(ls[2] == "| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |");
  CHECK(ls[3] == "|:--|--:|--:|--:|--:|--:|--:|--:|--:|");
  // Two decimals: 0.4149 -> 0.41, 0.7051 -> 0.71, 1.3349 -> 1.33, 0.8183 -> 0.82; collisions in
  // percent: 0 -> 0.00, 0.12 -> 0.12, 0.31 -> 0.31, 0.14333 -> 0.14.
  CHECK(ls[4] == "| ours | 0.41 | 0.71 | 1.33 | 0.82 | 0.00 | 0.12 | 0.31 | 0.14 |");
  CHECK(ls[5].empty());
  // point check: 0.01 %, 0, 0.29 %, avg 0.10 %.
  CHECK(ls[6] == "Col. is the box check (obj_box_col). The point check (obj_col), %: 1s 0.01, 2s 0.00, 3s 0.29, Avg 0.10.");
  // The convention in full, verbatim, in a fenced block.
  const std::string desc = describe_text(t.convention);
  const std::size_t fence = out.find("\n```text\n");
  REQUIRE(fence != std::string::npos);
  CHECK(out.compare(fence + 9, desc.size(), desc) == 0);
  CHECK(out.size() >= 4);
  CHECK(out.substr(out.size() - 4) == "```\n");
}

TEST_CASE("eval report: markdown options, other horizons, n/a, escaped labels") {
  ev::MetricConvention c = ev::stp3();
  c.name = "custom";
  c.dt = 0.25;
  c.horizons = {2, 3, 6};
  ev::MetricTable t = hand_table(c);
  t.l2[1] = std::numeric_limits<double>::quiet_NaN();
  t.box_col_avg = std::numeric_limits<double>::infinity();
  t.box_col[0] = -0.0000001;  // rounds to a zero written without its sign
  std::string out;
  ev::MarkdownOptions opt;
  opt.l2_decimals = 3;
  opt.collision_decimals = 1;
  opt.point_check_line = false;
  opt.convention_block = false;
  REQUIRE(ev::write_markdown(ev::ReportRow{"a|b\nc", t}, StringSink{&out}, opt).is_ok());
  const std::vector<std::string> ls = lines(out);
  REQUIRE(ls.size() == 5);
  CHECK(ls[2] == "| Method | L2 (m) 0.5s | 0.75s | 1.5s | Avg | Col. (%) 0.5s | 0.75s | 1.5s | Avg |");
  // 3 decimals: 0.415 (0.4149), n/a, 1.335 (1.3349), 0.818; 1 decimal of percent: 0.0, 0.1, 0.3, n/a.
  CHECK(ls[4] == "| a\\|b c | 0.415 | n/a | 1.335 | 0.818 | 0.0 | 0.1 | 0.3 | n/a |");
}

TEST_CASE("eval report: JSON read back field by field") {
  ev::ReportRow rows[2] = {{"ours \"v1\"", hand_table(ev::uniad())}, {"base", hand_table(ev::stp3())}};
  rows[1].table.steps = 4;
  rows[1].table.convention.horizons = {1, 2, 4};
  rows[1].table.l2_avg = std::numeric_limits<double>::quiet_NaN();
  rows[1].table.l2_step[2] = 0.1 + 0.2;  // 0.30000000000000004 must survive
  std::string out;
  REQUIRE(ev::write_json(vdt::Span<const ev::ReportRow>(rows, 2), StringSink{&out}).is_ok());
  REQUIRE(!out.empty());
  CHECK(out.back() == '\n');
  CHECK(std::count(out.begin(), out.end(), '\n') == 1);
  const nlohmann::json j = nlohmann::json::parse(out);
  REQUIRE(j.is_object());
  REQUIRE(j.size() == 1);
  REQUIRE(j["tables"].is_array());
  REQUIRE(j["tables"].size() == 2);
  for (std::size_t r = 0; r < 2; ++r) {
    const ev::MetricTable& t = rows[r].table;
    const nlohmann::json& o = j["tables"][r];
    CAPTURE(r);
    const std::vector<std::string> keys = {"label", "convention", "provenance", "samples_seen", "samples_counted",
                                           "gt_collisions_masked", "steps", "dt", "horizon_steps",
                                           "horizon_seconds", "l2", "l2_avg", "box_collision", "box_collision_avg",
                                           "point_collision", "point_collision_avg", "per_step"};
    CHECK(o.size() == keys.size());
    for (const std::string& k : keys) CHECK_MESSAGE(o.contains(k), k);
    CHECK(o["label"] == std::string(rows[r].label));
    CHECK(o["convention"] == nlohmann::json::parse(describe_json_text(t.convention)));
    // No provenance given: the method (from the convention) and nulls.
    CHECK(o["provenance"] == nlohmann::json::parse(R"({"method": "raster", "collisions": null, "raster_rule": null,
                                                      "frame": null})"));
    CHECK(o["samples_seen"] == t.samples_seen);
    CHECK(o["samples_counted"] == t.samples_counted);
    CHECK(o["gt_collisions_masked"] == t.gt_collisions_masked);
    CHECK(o["steps"] == t.steps);
    CHECK(o["dt"].get<double>() == t.convention.dt);
    for (std::size_t h = 0; h < 3; ++h) {
      CHECK(o["horizon_steps"][h] == t.convention.horizons[h]);
      // Exact: the shortest round-trip text reads back to the same double.
      CHECK(o["horizon_seconds"][h].get<double>() == t.convention.horizons[h] * t.convention.dt);
      CHECK(o["l2"][h].get<double>() == t.l2[h]);
      CHECK(o["box_collision"][h].get<double>() == t.box_col[h]);
      CHECK(o["point_collision"][h].get<double>() == t.point_col[h]);
    }
    if (std::isfinite(t.l2_avg)) {
      CHECK(o["l2_avg"].get<double>() == t.l2_avg);
    } else {
      CHECK(o["l2_avg"].is_null());
    }
    CHECK(o["box_collision_avg"].get<double>() == t.box_col_avg);
    CHECK(o["point_collision_avg"].get<double>() == t.point_col_avg);
    const nlohmann::json& ps = o["per_step"];
    CHECK(ps.size() == 4);
    for (const char* k : {"time", "l2", "box_collision", "point_collision"}) {
      REQUIRE(ps[k].is_array());
      CHECK(ps[k].size() == static_cast<std::size_t>(t.steps));
    }
    for (std::size_t k = 0; k < static_cast<std::size_t>(t.steps); ++k) {
      CHECK(ps["time"][k].get<double>() == static_cast<double>(k + 1) * t.convention.dt);
      CHECK(ps["l2"][k].get<double>() == t.l2_step[k]);
      CHECK(ps["box_collision"][k].get<double>() == t.box_col_step[k]);
      CHECK(ps["point_collision"][k].get<double>() == t.point_col_step[k]);
    }
  }
  // One row through the single-row overload: the same object.
  std::string one;
  REQUIRE(ev::write_json(rows[0], StringSink{&one}).is_ok());
  CHECK(nlohmann::json::parse(one)["tables"][0] == j["tables"][0]);
}

TEST_CASE("eval report: SVG is well formed with one point per step") {
  ev::ReportRow rows[3] = {{"ours & <co>", hand_table(ev::uniad())}, {"base", hand_table(ev::stp3())},
                           {"short", hand_table(ev::uniad())}};
  rows[2].table.steps = 3;
  rows[2].table.convention.horizons = {1, 2, 3};
  rows[1].table.l2_step[5] = 7.5;  // the axis must reach it
  std::string out;
  REQUIRE(ev::write_svg(vdt::Span<const ev::ReportRow>(rows, 3), StringSink{&out}).is_ok());
  const XmlCheck x = check_xml(out);
  REQUIRE_MESSAGE(x.balanced, x.error);
  REQUIRE(!x.opened.empty());
  CHECK(x.opened[0] == "svg");
  REQUIRE(x.polyline_points.size() == 3);
  const ev::SvgOptions opt;
  for (std::size_t r = 0; r < 3; ++r) {
    const auto pts = points_of(x.polyline_points[r]);
    CHECK(pts.size() == static_cast<std::size_t>(rows[r].table.steps));
    for (std::size_t k = 0; k < pts.size(); ++k) {
      CHECK(pts[k].first > 0);
      CHECK(pts[k].first < opt.width);
      CHECK(pts[k].second > 0);
      CHECK(pts[k].second < opt.height);
      if (k > 0) {
        CHECK(pts[k].first > pts[k - 1].first);   // later in time: further right
        CHECK(pts[k].second < pts[k - 1].second);  // larger L2 (0.25 k): higher up
      }
    }
  }
  // Same x for the same time in rows 0 and 2 (one time axis for all rows).
  CHECK(points_of(x.polyline_points[0])[1].first == points_of(x.polyline_points[2])[1].first);
  // The legend names every row with its convention, escaped.
  bool legend0 = false, legend1 = false;
  for (const std::string& t : x.texts) {
    legend0 = legend0 || t == "ours &amp; &lt;co&gt; (uniad)";
    legend1 = legend1 || t == "base (stp3)";
  }
  CHECK(legend0);
  CHECK(legend1);
  CHECK(out.find("horizon (s)") != std::string::npos);
  CHECK(out.find("L2 (m)") != std::string::npos);
  // A non-finite L2 is left out of its polyline.
  rows[0].table.l2_step[2] = std::numeric_limits<double>::quiet_NaN();
  std::string out2;
  REQUIRE(ev::write_svg(vdt::Span<const ev::ReportRow>(rows, 1), StringSink{&out2}).is_ok());
  const XmlCheck x2 = check_xml(out2);
  REQUIRE(x2.balanced);
  REQUIRE(x2.polyline_points.size() == 1);
  CHECK(points_of(x2.polyline_points[0]).size() == 5);
}

TEST_CASE("eval report: bad tables and options are refused and nothing is written") {
  std::size_t written = 0;
  auto count = [&written](std::string_view s) { written += s.size(); };
  const ev::MetricTable good = hand_table(ev::uniad());
  // The SVG plot does not print the description, so only the text writers refuse a long one.
  auto refused = [&](const ev::MetricTable& t, vdt::Errc code, const char* words, bool svg_too = true) {
    const ev::ReportRow row{"x", t};
    written = 0;
    const vdt::Status a = ev::write_markdown(row, count);
    const vdt::Status b = ev::write_json(row, count);
    const vdt::Status c = svg_too ? ev::write_svg(vdt::Span<const ev::ReportRow>(&row, 1), count) : a;
    CHECK(written == 0);
    for (const vdt::Status* s : {&a, &b, &c}) {
      CHECK(s->code() == code);
      const std::string message = s->message();
      CHECK_MESSAGE(message.find(words) != std::string::npos, message);
    }
  };
  ev::MetricTable t = good;
  t.steps = 0;
  refused(t, vdt::Errc::invalid_argument, "steps = 0, expected 1 to 16");
  t.steps = 17;
  refused(t, vdt::Errc::invalid_argument, "steps = 17");
  t = good;
  t.convention.horizons = {2, 4, 7};
  refused(t, vdt::Errc::invalid_argument, "horizons[2] = 7, expected 1 to steps = 6");
  t.convention.horizons = {0, 4, 6};
  refused(t, vdt::Errc::invalid_argument, "horizons[0] = 0");
  t = good;
  t.convention.dt = 0;
  refused(t, vdt::Errc::invalid_argument, "dt = 0");
  t.convention.dt = std::numeric_limits<double>::quiet_NaN();
  refused(t, vdt::Errc::invalid_argument, "dt = nan");
  // A description longer than the report's buffer.
  static char long_name[ev::kMaxDescription + 10];
  std::memset(long_name, 'n', sizeof long_name);
  t = good;
  t.convention.name = std::string_view(long_name, sizeof long_name);
  refused(t, vdt::Errc::capacity_exceeded, "nnnn...' takes ", false);

  const ev::ReportRow row{"x", good};
  written = 0;
  ev::MarkdownOptions mo;
  mo.l2_decimals = 13;
  CHECK(ev::write_markdown(row, count, mo).code() == vdt::Errc::invalid_argument);
  mo.l2_decimals = 2;
  mo.collision_decimals = -1;
  CHECK(ev::write_markdown(row, count, mo).code() == vdt::Errc::invalid_argument);
  CHECK(ev::write_json(vdt::Span<const ev::ReportRow>(), count).code() == vdt::Errc::invalid_argument);
  CHECK(ev::write_svg(vdt::Span<const ev::ReportRow>(), count).code() == vdt::Errc::invalid_argument);
  ev::SvgOptions so;
  so.width = 100;
  CHECK(ev::write_svg(vdt::Span<const ev::ReportRow>(&row, 1), count, so).code() == vdt::Errc::invalid_argument);
  std::vector<ev::ReportRow> many(ev::kMaxSvgRows + 1, row);
  CHECK(ev::write_svg(vdt::Span<const ev::ReportRow>(many.data(), many.size()), count).code() ==
        vdt::Errc::capacity_exceeded);
  CHECK(written == 0);
}

TEST_CASE("eval report: no allocation") {
  const ev::ReportRow rows[2] = {{"a", hand_table(ev::uniad())}, {"b", hand_table(ev::bev_planner())}};
  std::size_t n = 0;
  auto count = [&n](std::string_view s) { n += s.size(); };
  vdt::testing::AllocationScope scope;
  CHECK(ev::write_markdown(rows[0], count).is_ok());
  CHECK(ev::write_json(vdt::Span<const ev::ReportRow>(rows, 2), count).is_ok());
  CHECK(ev::write_svg(vdt::Span<const ev::ReportRow>(rows, 2), count).is_ok());
  CHECK(scope.counts().total() == 0);
  CHECK(n > 1000);
}

// End to end with the accumulator: two hand-made samples, the cells derived by hand.
// Sample A: l2[t] = t + 1, box collision at step 6 (index 5); sample B: l2[t] = 2 (t + 1), none.
// Per-step mean L2 = 1.5 (t + 1); per-step box rate = 0.5 at step 6, else 0.
TEST_CASE("eval report: accumulator tables through the markdown writer") {
  ev::SampleResult a, b;
  a.steps = b.steps = 6;
  for (std::size_t t = 0; t < 6; ++t) {
    a.l2[t] = static_cast<double>(t + 1);
    b.l2[t] = 2.0 * static_cast<double>(t + 1);
    a.valid[t] = b.valid[t] = 1;
  }
  a.box_col[5] = 1;
  auto row_of = [&](const ev::MetricConvention& c) {
    vdt::Expected<ev::MetricAccumulator> acc = ev::MetricAccumulator::create(c);
    REQUIRE(acc.has_value());
    REQUIRE(acc->add(a).is_ok());
    REQUIRE(acc->add(b).is_ok());
    std::string out;
    REQUIRE(ev::write_markdown(ev::ReportRow{"m", acc->table()}, StringSink{&out}).is_ok());
    return lines(out).at(4);
  };
  // uniad (at_t): L2 at steps 2, 4, 6 = 3, 6, 9, avg 6; box rate at step 6 = 50 %, avg 16.67 %.
  CHECK(row_of(ev::uniad()) == "| m | 3.00 | 6.00 | 9.00 | 6.00 | 0.00 | 0.00 | 50.00 | 16.67 |");
  // stp3 (mean_to_t): L2 = 1.5 x mean(1..T) = 2.25, 3.75, 5.25, avg 3.75; box rate to step 6 =
  // 0.5 / 6 = 8.33 %, to steps 2 and 4 = 0, avg 2.78 %.
  CHECK(row_of(ev::stp3()) == "| m | 2.25 | 3.75 | 5.25 | 3.75 | 0.00 | 0.00 | 8.33 | 2.78 |");
  // bev_planner (any_to_t): one of two samples collides by step 6 = 50 %, avg 16.67 %.
  CHECK(row_of(ev::bev_planner()) == "| m | 2.25 | 3.75 | 5.25 | 3.75 | 0.00 | 0.00 | 50.00 | 16.67 |");
}

TEST_CASE("eval report: one markdown table for several methods under one convention") {
  ev::ReportRow rows[2] = {{"ours", hand_table(ev::vad())}, {"base", hand_table(ev::vad())}};
  rows[1].table.samples_counted = 118;
  rows[1].table.gt_collisions_masked = 0;
  rows[1].table.l2 = {1.0, 2.0, 3.0};
  rows[1].table.l2_avg = 2.0;
  rows[1].table.box_col = {0.01, 0.02, 0.03};
  rows[1].table.box_col_avg = 0.02;
  rows[1].table.point_col = {0.0, 0.0, 0.125};
  rows[1].table.point_col_avg = 0.125 / 3;
  std::string out;
  REQUIRE(ev::write_markdown(vdt::Span<const ev::ReportRow>(rows, 2), StringSink{&out}).is_ok());
  const std::vector<std::string> ls = lines(out);
  REQUIRE(ls.size() >= 10);
  CHECK(ls[0] == "**Convention vad**: ours: 117 of 120 samples counted, 4 ground-truth collision steps masked; "
                 "base: 118 of 120 samples counted, 0 ground-truth collision steps masked.");
  CHECK(ls[2] == "| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |");
  CHECK(ls[4] == "| ours | 0.41 | 0.71 | 1.33 | 0.82 | 0.00 | 0.12 | 0.31 | 0.14 |");
  // 1, 2, 3 m, avg 2; 1, 2, 3 %, avg 2 %.
  CHECK(ls[5] == "| base | 1.00 | 2.00 | 3.00 | 2.00 | 1.00 | 2.00 | 3.00 | 2.00 |");
  CHECK(ls[6].empty());
  CHECK(ls[7] == "Col. is the box check (obj_box_col). The point check (obj_col), %:");
  CHECK(ls[8] == "- ours: 1s 0.01, 2s 0.00, 3s 0.29, Avg 0.10.");
  // 12.5 % at 3 s, avg 4.1666 -> 4.17.
  CHECK(ls[9] == "- base: 1s 0.00, 2s 0.00, 3s 12.50, Avg 4.17.");
  CHECK(out.find("\n```text\n" + describe_text(ev::vad())) != std::string::npos);
  std::size_t fences = 0;  // one fenced block: an opening and a closing "```" line
  for (const std::string& l : ls) fences += l.rfind("```", 0) == 0 ? 1 : 0;
  CHECK(fences == 2);

  // Rows under different conventions, or one field changed, are refused before a byte is written.
  std::size_t written = 0;
  auto count = [&written](std::string_view s) { written += s.size(); };
  rows[1].table.convention = ev::stp3();
  vdt::Status st = ev::write_markdown(vdt::Span<const ev::ReportRow>(rows, 2), count);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(st.message()).find("row 1 was evaluated under convention 'stp3', row 0 under 'vad'") !=
        std::string::npos);
  rows[1].table.convention = ev::vad();
  rows[1].table.convention.ego_offset = 0.6;
  st = ev::write_markdown(vdt::Span<const ev::ReportRow>(rows, 2), count);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(ev::write_markdown(vdt::Span<const ev::ReportRow>(), count).code() == vdt::Errc::invalid_argument);
  CHECK(written == 0);
}

TEST_CASE("eval report: provenance in JSON and markdown (what the collisions read, the raster rule, the frame)") {
  ev::ReportRow rows[2] = {{"ours", hand_table(ev::vad())}, {"base", hand_table(ev::vad())}};
  rows[0].provenance = {"rasterised from 'boxes'", "vad", "lidar"};
  rows[1].provenance = {"tensor 'occupancy'", "", "ego"};
  rows[1].table.convention.method = ev::CollisionMethod::exact;
  std::string out;
  REQUIRE(ev::write_json(vdt::Span<const ev::ReportRow>(rows, 2), StringSink{&out}).is_ok());
  const nlohmann::json j = nlohmann::json::parse(out);
  CHECK(j["tables"][0]["provenance"] == nlohmann::json::parse(R"({"method": "raster",
      "collisions": "rasterised from 'boxes'", "raster_rule": "vad", "frame": "lidar"})"));
  CHECK(j["tables"][1]["provenance"] == nlohmann::json::parse(R"({"method": "exact",
      "collisions": "tensor 'occupancy'", "raster_rule": null, "frame": "ego"})"));
  // The key order is fixed: provenance right after convention.
  CHECK(out.find("\"provenance\": {\"method\": \"raster\", \"collisions\": \"rasterised from 'boxes'\", "
                 "\"raster_rule\": \"vad\", \"frame\": \"lidar\"}, \"samples_seen\": 120") != std::string::npos);

  // Markdown: one row, then two rows (labelled); the rows share a convention, so the second
  // row keeps the raster method here.
  rows[1].table.convention.method = ev::CollisionMethod::raster;
  std::string md;
  REQUIRE(ev::write_markdown(rows[0], StringSink{&md}).is_ok());
  const std::vector<std::string> l = lines(md);
  REQUIRE(l.size() > 4);
  CHECK(l[1] == "");
  CHECK(l[2] == "Provenance: method raster; collisions from rasterised from 'boxes'; raster rule vad; input frame lidar.");
  CHECK(l[3] == "");
  CHECK(l[4] == "| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |");
  std::string md2;
  REQUIRE(ev::write_markdown(vdt::Span<const ev::ReportRow>(rows, 2), StringSink{&md2}).is_ok());
  CHECK(md2.find("\nProvenance of ours: method raster; collisions from rasterised from 'boxes'; raster rule vad; "
                 "input frame lidar.\n\nProvenance of base: method raster; collisions from tensor 'occupancy'; "
                 "input frame ego.\n\n| Method |") != std::string::npos);
  // Without provenance the heading is followed by the table directly (as before).
  std::string md3;
  REQUIRE(ev::write_markdown(ev::ReportRow{"x", hand_table(ev::vad())}, StringSink{&md3}).is_ok());
  CHECK(md3.find("Provenance") == std::string::npos);
}

TEST_CASE("eval report: bytes that are not UTF-8 become U+FFFD in JSON and SVG, valid UTF-8 passes") {
  // "\xff" (never UTF-8), a Latin-1 "\xe9" before ASCII, a cut-off 3-byte start at the end, an
  // overlong "\xc0\xaf", a surrogate "\xed\xa0\x80"; and well-formed "é" (2 bytes), "€" (3), "😀" (4).
  const std::string label = "a\xff" "b\xe9" "c \xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80 \xc0\xaf \xed\xa0\x80 \xe2\x82";
  const std::string file = "rv_\xff.npz";
  ev::ReportRow row{label, hand_table(ev::stp3())};
  row.provenance.collisions = file;
  std::string out;
  REQUIRE(ev::write_json(row, StringSink{&out}).is_ok());
  const nlohmann::json j = nlohmann::json::parse(out);  // throws (fails the test) on invalid UTF-8
  const std::string r = "\xef\xbf\xbd";
  CHECK(j["tables"][0]["label"].get<std::string>() ==
        "a" + r + "b" + r + "c \xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80 " + r + r + " " + r + r + r + " " + r + r);
  CHECK(j["tables"][0]["provenance"]["collisions"].get<std::string>() == "rv_" + r + ".npz");
  std::string svg;
  REQUIRE(ev::write_svg(vdt::Span<const ev::ReportRow>(&row, 1), StringSink{&svg}).is_ok());
  CHECK(svg.find("\xff") == std::string::npos);
  CHECK(svg.find(">a" + r + "b" + r + "c \xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80 ") != std::string::npos);
}
