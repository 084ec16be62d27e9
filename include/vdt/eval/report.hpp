// vdt/eval/report.hpp - a MetricTable as the standard planning table (markdown), as JSON, and as
// an SVG plot of L2 versus horizon. Every report carries its convention in full.
//
// The writers send text to a caller-supplied sink, any callable `put(std::string_view)`: a
// buffer, a FILE*, a counter. They check everything first and write nothing on an error, so a
// sink never sees half a report. Nothing here allocates, throws or uses iostreams.
//
// Markdown (write_markdown): the table the nuScenes open-loop papers print, one line per row (rows
// of one convention: a table compares methods under one convention, never across them),
//
//   | Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |
//   |:--|--:|--:|--:|--:|--:|--:|--:|--:|
//   | ours | 0.41 | 0.70 | 1.33 | 0.81 | 0.00 | 0.10 | 0.30 | 0.13 |
//
// with a heading line naming the convention and the sample counts above it, the point check's
// rates (obj_col) in a line below it, and the convention's describe() text in a fenced block. The
// horizon labels are horizons[h] * dt seconds ("1s", "1.5s"). Col. is the box check
// (obj_box_col), the column UniAD, VAD and BEV-Planner report, in percent. A value that is not
// finite (no sample was counted) is written "n/a".
//
// with, per row whose ReportProvenance is not empty, a line "Provenance: method M; collisions
// from ...; raster rule R; input frame F." under the heading.
//
// JSON (write_json): one object per row inside {"tables": [...]}, keys in a fixed order:
//   label, convention (describe_json's object),
//   provenance {method, collisions, raster_rule, frame} (method from the convention, the others
//   from ReportProvenance, null when empty), samples_seen, samples_counted,
//   gt_collisions_masked, steps, dt, horizon_steps [3], horizon_seconds [3],
//   l2 [3], l2_avg, box_collision [3], box_collision_avg, point_collision [3], point_collision_avg,
//   per_step {time [steps], l2 [steps], box_collision [steps], point_collision [steps]}
// L2 in metres, collisions as fractions (not percent), times in seconds; numbers in the shortest
// form that reads back to the same double; a non-finite value is null. Strings are escaped as
// JSON needs, and a byte that does not start a well-formed UTF-8 sequence (a Latin-1 file name)
// is written as U+FFFD, so the output is always valid UTF-8 JSON (the SVG's text likewise).
//
// SVG (write_svg): per-step L2 (l2_step[t], metres) against time (t + 1) * dt, one polyline of
// `steps` points per row, with axes, ticks, axis labels, a title and a legend naming each row's
// label and convention. Points whose L2 is not finite are left out of the polyline.
//
// Errors (Status, nothing written): invalid_argument for a table whose steps is outside
// [1, kMaxSteps], a horizon outside [1, steps], a dt that is not finite and positive, decimals
// outside [0, kMaxReportDecimals], no rows, or markdown rows under different conventions (their
// describe() texts differ); capacity_exceeded when a convention's description
// is longer than kMaxDescription bytes or more than kMaxSvgRows rows are plotted.
#pragma once

#include <array>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <string_view>
#include <system_error>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/utf8.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/metrics.hpp"

namespace vdt::eval {

// Where a row's numbers came from, beyond its convention: what the collision checks read and
// the frame the input paths were given in. With the convention (which names the method), this
// is what a reader needs to recompute the row from the same file. Empty fields are "not
// stated": JSON null, left out of the markdown line.
struct ReportProvenance {
  std::string_view collisions;   // e.g. "tensor 'occupancy'", "rasterised from 'boxes'", "oriented boxes 'boxes'"
  std::string_view raster_rule;  // the RasterRule that built the occupancy (to_string), when rasterised
  std::string_view frame;        // the input paths' frame before conversion: "ego" or "lidar"
};

// One line of a report: what was evaluated (a method's name, a file), its table and provenance.
struct ReportRow {
  std::string_view label;
  MetricTable table;
  ReportProvenance provenance{};
};

inline constexpr int kMaxReportDecimals = 12;
inline constexpr std::size_t kMaxDescription = 8192;  // bytes of describe() / describe_json() text
inline constexpr std::size_t kMaxSvgRows = 16;

struct MarkdownOptions {
  int l2_decimals = 2;         // metres
  int collision_decimals = 2;  // percent
  bool point_check_line = true;   // the obj_col rates under the table
  bool convention_block = true;   // describe() in a fenced block (turning it off loses reproducibility)
};

struct SvgOptions {
  int width = 640, height = 400;  // pixels, each in [200, 4096]
  std::string_view title = "L2 versus horizon";
};

namespace detail {

// A number through put: fixed with `decimals` decimals (decimals >= 0, a zero never signed) or
// the shortest round-trip form (decimals < 0). Non-finite values are the caller's business.
template <class Put>
void put_number(Put& put, double v, int decimals) noexcept {
  char buf[400];  // the largest double in fixed form has 309 integer digits
  const std::to_chars_result res = decimals < 0 ? std::to_chars(buf, buf + sizeof buf, v)
                                                : std::to_chars(buf, buf + sizeof buf, v, std::chars_format::fixed, decimals);
  if (res.ec != std::errc()) return put(std::string_view("n/a"));  // unreachable: the buffer is a bound
  const char* first = buf;
  if (buf[0] == '-') {
    bool zero = true;
    for (const char* p = buf + 1; p < res.ptr; ++p) zero = zero && (*p == '0' || *p == '.');
    if (zero) ++first;  // "-0.00" -> "0.00", "-0" -> "0"
  }
  put(std::string_view(first, static_cast<std::size_t>(res.ptr - first)));
}

template <class Put>
void put_integer(Put& put, long long v) noexcept {
  char buf[24];
  const std::to_chars_result res = std::to_chars(buf, buf + sizeof buf, v);
  put(std::string_view(buf, static_cast<std::size_t>(res.ptr - buf)));
}

// JSON: the shortest form, null for NaN and infinities (JSON has neither).
template <class Put>
void put_json_number(Put& put, double v) noexcept {
  if (!std::isfinite(v)) return put(std::string_view("null"));
  put_number(put, v, -1);
}

// U+FFFD REPLACEMENT CHARACTER, written for each byte that is not well-formed UTF-8.
inline constexpr std::string_view kReplacementCharacter = "\xEF\xBF\xBD";

// The length of the well-formed UTF-8 sequence at s[i] (1..4), or 0 when s[i] starts none
// (vdt's one validator, detail/utf8.hpp: no overlong form, surrogate or code point past U+10FFFF).
inline std::size_t utf8_length_at(std::string_view s, std::size_t i) noexcept {
  const int len = ::vdt::detail::utf8_sequence(s.data() + i, s.size() - i);
  return len > 0 ? static_cast<std::size_t>(len) : 0;
}

// The inside of a JSON string: '"' and '\' backslashed, control characters as \u00XX, and each
// byte that does not start well-formed UTF-8 as U+FFFD (JSON text is UTF-8, RFC 8259 §8.1).
template <class Put>
void put_json_escaped(Put& put, std::string_view s) noexcept {
  constexpr char hex[] = "0123456789abcdef";
  std::size_t run = 0;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x80) {
      const std::size_t len = utf8_length_at(s, i);
      if (len > 0) {
        i += len - 1;
        continue;
      }
      put(s.substr(run, i - run));
      put(kReplacementCharacter);
      run = i + 1;
      continue;
    }
    if (c >= 0x20 && c != '"' && c != '\\') continue;
    put(s.substr(run, i - run));
    if (c == '"' || c == '\\') {
      const char esc[2] = {'\\', static_cast<char>(c)};
      put(std::string_view(esc, 2));
    } else {
      const char esc[6] = {'\\', 'u', '0', '0', hex[c >> 4], hex[c & 15]};
      put(std::string_view(esc, 6));
    }
    run = i + 1;
  }
  put(s.substr(run));
}

// XML character data and attribute values: & < > " ' as entities, control characters other
// than tab/newline as spaces (XML 1.0 cannot hold them at all), bytes that are not well-formed
// UTF-8 as U+FFFD (the document declares UTF-8).
template <class Put>
void put_xml_escaped(Put& put, std::string_view s) noexcept {
  std::size_t run = 0;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    std::string_view rep;
    if (c >= 0x80) {
      const std::size_t len = utf8_length_at(s, i);
      if (len > 0) {
        i += len - 1;
        continue;
      }
      rep = kReplacementCharacter;
    } else if (c == '&') rep = "&amp;";
    else if (c == '<') rep = "&lt;";
    else if (c == '>') rep = "&gt;";
    else if (c == '"') rep = "&quot;";
    else if (c == '\'') rep = "&apos;";
    else if (c < 0x20 || c == 0x7F) rep = " ";
    else continue;
    put(s.substr(run, i - run));
    put(rep);
    run = i + 1;
  }
  put(s.substr(run));
}

// A markdown table cell: '|' escaped, line breaks and other controls as spaces.
template <class Put>
void put_cell_text(Put& put, std::string_view s) noexcept {
  std::size_t run = 0;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c != '|') continue;
    put(s.substr(run, i - run));
    put(c == '|' ? std::string_view("\\|") : std::string_view(" "));
    run = i + 1;
  }
  put(s.substr(run));
}

// "n/a" or the value with its decimals, scaled.
template <class Put>
void put_cell_number(Put& put, double v, double scale, int decimals) noexcept {
  if (!std::isfinite(v)) return put(std::string_view("n/a"));
  put_number(put, v * scale, decimals);
}

// "2s", "1.5s": horizon steps times dt, in the shortest form.
template <class Put>
void put_seconds(Put& put, std::int32_t steps, double dt) noexcept {
  put_number(put, static_cast<double>(steps) * dt, -1);
  put(std::string_view("s"));
}

inline Status check_table(const MetricTable& t, std::size_t row) noexcept {
  if (t.steps < 1 || t.steps > static_cast<std::int32_t>(kMaxSteps)) {
    return Status(Errc::invalid_argument, "eval report: row ", row, ": steps = ", t.steps, ", expected 1 to ",
                  kMaxSteps);
  }
  if (!(std::isfinite(t.convention.dt) && t.convention.dt > 0)) {
    return Status(Errc::invalid_argument, "eval report: row ", row, ": convention dt = ", t.convention.dt,
                  ", expected a finite number > 0");
  }
  for (std::size_t h = 0; h < t.convention.horizons.size(); ++h) {
    const std::int32_t s = t.convention.horizons[h];
    if (s < 1 || s > t.steps) {
      return Status(Errc::invalid_argument, "eval report: row ", row, ": convention horizons[", h, "] = ", s,
                    ", expected 1 to steps = ", t.steps);
    }
  }
  return {};
}

inline Status check_decimals(int d, const char* what) noexcept {
  if (d >= 0 && d <= kMaxReportDecimals) return {};
  return Status(Errc::invalid_argument, "eval report: ", what, " = ", d, ", expected 0 to ", kMaxReportDecimals);
}

// describe() or describe_json() of c into buf (kMaxDescription bytes); the text's length.
template <bool Json>
Status description(const MetricConvention& c, char (&buf)[kMaxDescription], std::size_t row,
                   std::string_view& out) noexcept {
  const std::size_t n = Json ? describe_json(c, buf, sizeof buf) : describe(c, buf, sizeof buf);
  if (n >= sizeof buf) {
    return Status(Errc::capacity_exceeded, "eval report: row ", row, ": the description of convention '", c.name.substr(0, 40),
                  c.name.size() > 40 ? "...' takes " : "' takes ", n, " bytes, more than kMaxDescription = ", kMaxDescription - 1);
  }
  out = std::string_view(buf, n);
  return {};
}

// The smallest 1-2-5 tick step giving at most `max_ticks` intervals over [0, top].
inline double nice_step(double top, int max_ticks) noexcept {
  const double raw = top / max_ticks;
  double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (;;) {
    for (double m : {1.0, 2.0, 5.0}) {
      if (m * p >= raw) return m * p;
    }
    p *= 10.0;
  }
}

}  // namespace detail

namespace detail {

// Row r's convention is row 0's: their describe() texts are equal (every field, as printed).
inline Status check_same_convention(const MetricConvention& first, std::string_view first_text,
                                    const MetricConvention& c, std::size_t row) noexcept {
  char buf[kMaxDescription];
  std::string_view text;
  VDT_TRY(description<false>(c, buf, row, text));
  if (text == first_text) return {};
  return Status(Errc::invalid_argument, "eval report: row ", row, " was evaluated under convention '",
                c.name.substr(0, 40), "', row 0 under '", first.name.substr(0, 40),
                "' (or the two differ in a field): one markdown table holds one convention");
}

inline bool has_provenance(const ReportProvenance& p) noexcept {
  return !p.collisions.empty() || !p.raster_rule.empty() || !p.frame.empty();
}

// "\nProvenance: method M; collisions from ...; raster rule R; input frame F.\n" (the label
// after "Provenance" when the table has several rows); nothing when the row states none.
template <class Put>
void put_markdown_provenance(Put& put, const ReportRow& row, bool one) noexcept {
  const ReportProvenance& p = row.provenance;
  if (!has_provenance(p)) return;
  put(std::string_view("\nProvenance"));
  if (!one) {
    put(std::string_view(" of "));
    put_cell_text(put, row.label);
  }
  put(std::string_view(": method "));
  put(to_string(row.table.convention.method));
  if (!p.collisions.empty()) {
    put(std::string_view("; collisions from "));
    put_cell_text(put, p.collisions);
  }
  if (!p.raster_rule.empty()) {
    put(std::string_view("; raster rule "));
    put_cell_text(put, p.raster_rule);
  }
  if (!p.frame.empty()) {
    put(std::string_view("; input frame "));
    put_cell_text(put, p.frame);
  }
  put(std::string_view(".\n"));
}

// A JSON string, or null when s is empty.
template <class Put>
void put_json_string_or_null(Put& put, std::string_view s) noexcept {
  if (s.empty()) return put(std::string_view("null"));
  put(std::string_view("\""));
  put_json_escaped(put, s);
  put(std::string_view("\""));
}

}  // namespace detail

// One standard table, one line per row, for rows evaluated under the same convention (see the
// top of the file), ending with a newline. With one row the heading gives its sample counts;
// with several, each row's counts by label.
template <class Put>
Status write_markdown(Span<const ReportRow> rows, Put&& put, const MarkdownOptions& opt = {}) noexcept {
  if (rows.size() == 0) return Status(Errc::invalid_argument, "eval report: no rows to write");
  VDT_TRY(detail::check_decimals(opt.l2_decimals, "l2_decimals"));
  VDT_TRY(detail::check_decimals(opt.collision_decimals, "collision_decimals"));
  char buf[kMaxDescription];
  std::string_view text;
  for (std::size_t r = 0; r < rows.size(); ++r) VDT_TRY(detail::check_table(rows[r].table, r));
  VDT_TRY(detail::description<false>(rows[0].table.convention, buf, 0, text));
  for (std::size_t r = 1; r < rows.size(); ++r) {
    VDT_TRY(detail::check_same_convention(rows[0].table.convention, text, rows[r].table.convention, r));
  }
  const bool one = rows.size() == 1;
  const MetricConvention& c = rows[0].table.convention;
  put(std::string_view("**Convention "));
  detail::put_cell_text(put, c.name);
  put(std::string_view("**: "));
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MetricTable& t = rows[r].table;
    if (r > 0) put(std::string_view("; "));
    if (!one) {
      detail::put_cell_text(put, rows[r].label);
      put(std::string_view(": "));
    }
    detail::put_integer(put, t.samples_counted);
    put(std::string_view(" of "));
    detail::put_integer(put, t.samples_seen);
    put(std::string_view(" samples counted, "));
    detail::put_integer(put, t.gt_collisions_masked);
    put(std::string_view(" ground-truth collision steps masked"));
  }
  put(std::string_view(".\n"));
  for (std::size_t r = 0; r < rows.size(); ++r) detail::put_markdown_provenance(put, rows[r], one);
  put(std::string_view("\n| Method | L2 (m) "));
  for (std::size_t h = 0; h < 3; ++h) {
    if (h > 0) put(std::string_view(" | "));
    detail::put_seconds(put, c.horizons[h], c.dt);
  }
  put(std::string_view(" | Avg | Col. (%) "));
  for (std::size_t h = 0; h < 3; ++h) {
    if (h > 0) put(std::string_view(" | "));
    detail::put_seconds(put, c.horizons[h], c.dt);
  }
  put(std::string_view(" | Avg |\n|:--|--:|--:|--:|--:|--:|--:|--:|--:|\n"));
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MetricTable& t = rows[r].table;
    put(std::string_view("| "));
    detail::put_cell_text(put, rows[r].label);
    for (std::size_t h = 0; h < 3; ++h) {
      put(std::string_view(" | "));
      detail::put_cell_number(put, t.l2[h], 1.0, opt.l2_decimals);
    }
    put(std::string_view(" | "));
    detail::put_cell_number(put, t.l2_avg, 1.0, opt.l2_decimals);
    for (std::size_t h = 0; h < 3; ++h) {
      put(std::string_view(" | "));
      detail::put_cell_number(put, t.box_col[h], 100.0, opt.collision_decimals);
    }
    put(std::string_view(" | "));
    detail::put_cell_number(put, t.box_col_avg, 100.0, opt.collision_decimals);
    put(std::string_view(" |\n"));
  }
  if (opt.point_check_line) {
    put(std::string_view("\nCol. is the box check (obj_box_col). The point check (obj_col), %:"));
    for (std::size_t r = 0; r < rows.size(); ++r) {
      const MetricTable& t = rows[r].table;
      if (!one) {
        put(std::string_view("\n- "));
        detail::put_cell_text(put, rows[r].label);
        put(std::string_view(":"));
      }
      for (std::size_t h = 0; h < 3; ++h) {
        put(std::string_view(" "));
        detail::put_seconds(put, c.horizons[h], c.dt);
        put(std::string_view(" "));
        detail::put_cell_number(put, t.point_col[h], 100.0, opt.collision_decimals);
        put(std::string_view(","));
      }
      put(std::string_view(" Avg "));
      detail::put_cell_number(put, t.point_col_avg, 100.0, opt.collision_decimals);
      put(std::string_view("."));
    }
    put(std::string_view("\n"));
  }
  if (opt.convention_block) {
    put(std::string_view("\n```text\n"));
    put(text);
    if (text.empty() || text.back() != '\n') put(std::string_view("\n"));
    put(std::string_view("```\n"));
  }
  return {};
}

template <class Put>
Status write_markdown(const ReportRow& row, Put&& put, const MarkdownOptions& opt = {}) noexcept {
  return write_markdown(Span<const ReportRow>(&row, 1), put, opt);
}

// {"tables": [one object per row]} on one line, ending with a newline.
template <class Put>
Status write_json(Span<const ReportRow> rows, Put&& put) noexcept {
  if (rows.size() == 0) return Status(Errc::invalid_argument, "eval report: no rows to write");
  for (std::size_t r = 0; r < rows.size(); ++r) {
    VDT_TRY(detail::check_table(rows[r].table, r));
    char buf[kMaxDescription];
    std::string_view text;
    VDT_TRY(detail::description<true>(rows[r].table.convention, buf, r, text));
  }
  auto array3 = [&put](const std::array<double, 3>& a) {
    put(std::string_view("["));
    for (std::size_t h = 0; h < 3; ++h) {
      if (h > 0) put(std::string_view(", "));
      detail::put_json_number(put, a[h]);
    }
    put(std::string_view("]"));
  };
  auto per_step = [&put](const std::array<double, kMaxSteps>& a, std::int32_t n) {
    put(std::string_view("["));
    for (std::int32_t k = 0; k < n; ++k) {
      if (k > 0) put(std::string_view(", "));
      detail::put_json_number(put, a[static_cast<std::size_t>(k)]);
    }
    put(std::string_view("]"));
  };
  put(std::string_view("{\"tables\": ["));
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MetricTable& t = rows[r].table;
    const MetricConvention& c = t.convention;
    char buf[kMaxDescription];
    std::string_view conv;
    (void)detail::description<true>(c, buf, r, conv);  // checked above
    if (r > 0) put(std::string_view(", "));
    put(std::string_view("{\"label\": \""));
    detail::put_json_escaped(put, rows[r].label);
    put(std::string_view("\", \"convention\": "));
    put(conv);
    put(std::string_view(", \"provenance\": {\"method\": \""));
    put(to_string(c.method));
    put(std::string_view("\", \"collisions\": "));
    detail::put_json_string_or_null(put, rows[r].provenance.collisions);
    put(std::string_view(", \"raster_rule\": "));
    detail::put_json_string_or_null(put, rows[r].provenance.raster_rule);
    put(std::string_view(", \"frame\": "));
    detail::put_json_string_or_null(put, rows[r].provenance.frame);
    put(std::string_view("}, \"samples_seen\": "));
    detail::put_integer(put, t.samples_seen);
    put(std::string_view(", \"samples_counted\": "));
    detail::put_integer(put, t.samples_counted);
    put(std::string_view(", \"gt_collisions_masked\": "));
    detail::put_integer(put, t.gt_collisions_masked);
    put(std::string_view(", \"steps\": "));
    detail::put_integer(put, t.steps);
    put(std::string_view(", \"dt\": "));
    detail::put_json_number(put, c.dt);
    put(std::string_view(", \"horizon_steps\": ["));
    for (std::size_t h = 0; h < 3; ++h) {
      if (h > 0) put(std::string_view(", "));
      detail::put_integer(put, c.horizons[h]);
    }
    put(std::string_view("], \"horizon_seconds\": ["));
    for (std::size_t h = 0; h < 3; ++h) {
      if (h > 0) put(std::string_view(", "));
      detail::put_json_number(put, static_cast<double>(c.horizons[h]) * c.dt);
    }
    put(std::string_view("], \"l2\": "));
    array3(t.l2);
    put(std::string_view(", \"l2_avg\": "));
    detail::put_json_number(put, t.l2_avg);
    put(std::string_view(", \"box_collision\": "));
    array3(t.box_col);
    put(std::string_view(", \"box_collision_avg\": "));
    detail::put_json_number(put, t.box_col_avg);
    put(std::string_view(", \"point_collision\": "));
    array3(t.point_col);
    put(std::string_view(", \"point_collision_avg\": "));
    detail::put_json_number(put, t.point_col_avg);
    put(std::string_view(", \"per_step\": {\"time\": ["));
    for (std::int32_t k = 0; k < t.steps; ++k) {
      if (k > 0) put(std::string_view(", "));
      detail::put_json_number(put, static_cast<double>(k + 1) * c.dt);
    }
    put(std::string_view("], \"l2\": "));
    per_step(t.l2_step, t.steps);
    put(std::string_view(", \"box_collision\": "));
    per_step(t.box_col_step, t.steps);
    put(std::string_view(", \"point_collision\": "));
    per_step(t.point_col_step, t.steps);
    put(std::string_view("}}"));
  }
  put(std::string_view("]}\n"));
  return {};
}

template <class Put>
Status write_json(const ReportRow& row, Put&& put) noexcept {
  return write_json(Span<const ReportRow>(&row, 1), put);
}

// The L2-versus-horizon plot (see the top of the file), a complete SVG document.
template <class Put>
Status write_svg(Span<const ReportRow> rows, Put&& put, const SvgOptions& opt = {}) noexcept {
  if (rows.size() == 0) return Status(Errc::invalid_argument, "eval report: no rows to plot");
  if (rows.size() > kMaxSvgRows) {
    return Status(Errc::capacity_exceeded, "eval report: ", rows.size(), " rows to plot, at most kMaxSvgRows = ",
                  kMaxSvgRows);
  }
  if (opt.width < 200 || opt.width > 4096 || opt.height < 200 || opt.height > 4096) {
    return Status(Errc::invalid_argument, "eval report: the plot is ", opt.width, " x ", opt.height,
                  " pixels, each side must be 200 to 4096");
  }
  double t_max = 0, l2_max = 0;
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MetricTable& t = rows[r].table;
    VDT_TRY(detail::check_table(t, r));
    const double end = static_cast<double>(t.steps) * t.convention.dt;
    t_max = end > t_max ? end : t_max;
    for (std::int32_t k = 0; k < t.steps; ++k) {
      const double v = t.l2_step[static_cast<std::size_t>(k)];
      if (std::isfinite(v) && v > l2_max) l2_max = v;
    }
  }
  if (!std::isfinite(t_max)) return Status(Errc::invalid_argument, "eval report: the time axis is not finite");
  if (!(l2_max > 0)) l2_max = 1.0;  // all zero (or none finite): a unit axis
  if (l2_max > 1e12) l2_max = 1e12;  // beyond, the ticks would be meaningless; the lines clip

  // Plot area in pixels; y grows downwards in SVG.
  // The legend's width from its longest entry, "label (convention)", at ~6.5 px a byte of 12 px
  // sans-serif, up to half the plot.
  std::size_t longest = 0;
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const std::size_t n = rows[r].label.size() + rows[r].table.convention.name.size() + 3;
    longest = n > longest ? n : longest;
  }
  const double W = opt.width, H = opt.height, left = 64, top = 40, bottom = 52;
  const double legend = 48.0 + 6.5 * static_cast<double>(longest);
  const double right = legend < W / 2 ? legend : W / 2;
  const double pw = W - left - right, ph = H - top - bottom;
  const double t_step = detail::nice_step(t_max, 8), y_step = detail::nice_step(l2_max, 6);
  const double t_top = std::ceil(t_max / t_step - 1e-9) * t_step, y_top = std::ceil(l2_max / y_step - 1e-9) * y_step;
  auto px = [&](double t) { return left + pw * t / t_top; };
  auto py = [&](double v) { return top + ph * (1.0 - (v > y_top ? y_top : v) / y_top); };
  auto num = [&put](double v) { detail::put_number(put, v, 2); };
  auto attr = [&put, &num](std::string_view name, double v) {
    put(std::string_view(" "));
    put(name);
    put(std::string_view("=\""));
    num(v);
    put(std::string_view("\""));
  };
  static constexpr std::string_view kColors[] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                                                 "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"};

  put(std::string_view("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\""));
  attr("width", W);
  attr("height", H);
  put(std::string_view(" viewBox=\"0 0 "));
  num(W);
  put(std::string_view(" "));
  num(H);
  put(std::string_view("\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"));
  put(std::string_view("<text"));
  attr("x", left + pw / 2);
  attr("y", top / 2 + 6);
  put(std::string_view(" text-anchor=\"middle\" font-size=\"14\">"));
  detail::put_xml_escaped(put, opt.title);
  put(std::string_view("</text>\n"));
  // Axes.
  put(std::string_view("<g stroke=\"black\" fill=\"none\"><path d=\"M "));
  num(left);
  put(std::string_view(" "));
  num(top);
  put(std::string_view(" V "));
  num(top + ph);
  put(std::string_view(" H "));
  num(left + pw);
  put(std::string_view("\"/></g>\n"));
  // Ticks with their labels and a light grid.
  put(std::string_view("<g font-size=\"11\">\n"));
  for (int k = 0; k * t_step <= t_top + 1e-9 * t_top; ++k) {
    const double t = k * t_step, x = px(t);
    put(std::string_view("<line"));
    attr("x1", x);
    attr("y1", top + ph);
    attr("x2", x);
    attr("y2", top + ph + 5);
    put(std::string_view(" stroke=\"black\"/><text"));
    attr("x", x);
    attr("y", top + ph + 18);
    put(std::string_view(" text-anchor=\"middle\">"));
    detail::put_number(put, t, -1);
    put(std::string_view("</text>\n"));
  }
  for (int k = 0; k * y_step <= y_top + 1e-9 * y_top; ++k) {
    const double v = k * y_step, y = py(v);
    put(std::string_view("<line"));
    attr("x1", left - 5);
    attr("y1", y);
    attr("x2", left + pw);
    attr("y2", y);
    put(std::string_view(k == 0 ? " stroke=\"black\"/><text" : " stroke=\"#dddddd\"/><text"));
    attr("x", left - 8);
    attr("y", y + 4);
    put(std::string_view(" text-anchor=\"end\">"));
    detail::put_number(put, v, -1);
    put(std::string_view("</text>\n"));
  }
  put(std::string_view("</g>\n<text"));
  attr("x", left + pw / 2);
  attr("y", H - 12);
  put(std::string_view(" text-anchor=\"middle\">horizon (s)</text>\n<text"));
  attr("x", 16);
  attr("y", top + ph / 2);
  put(std::string_view(" text-anchor=\"middle\" transform=\"rotate(-90 16 "));
  num(top + ph / 2);
  put(std::string_view(")\">L2 (m), per step</text>\n"));
  // One polyline per row, a dot per point, and the legend entry.
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MetricTable& t = rows[r].table;
    const std::string_view color = kColors[r % (sizeof kColors / sizeof kColors[0])];
    put(std::string_view("<polyline fill=\"none\" stroke-width=\"2\" stroke=\""));
    put(color);
    put(std::string_view("\" points=\""));
    bool first = true;
    for (std::int32_t k = 0; k < t.steps; ++k) {
      const double v = t.l2_step[static_cast<std::size_t>(k)];
      if (!std::isfinite(v)) continue;
      if (!first) put(std::string_view(" "));
      first = false;
      num(px(static_cast<double>(k + 1) * t.convention.dt));
      put(std::string_view(","));
      num(py(v));
    }
    put(std::string_view("\"/>\n"));
    const double ly = top + 10 + 18.0 * static_cast<double>(r), lx = left + pw + 14;
    put(std::string_view("<line"));
    attr("x1", lx);
    attr("y1", ly);
    attr("x2", lx + 20);
    attr("y2", ly);
    put(std::string_view(" stroke-width=\"2\" stroke=\""));
    put(color);
    put(std::string_view("\"/><text"));
    attr("x", lx + 26);
    attr("y", ly + 4);
    put(std::string_view(">"));
    detail::put_xml_escaped(put, rows[r].label);
    put(std::string_view(" ("));
    detail::put_xml_escaped(put, t.convention.name);
    put(std::string_view(")</text>\n"));
  }
  put(std::string_view("</svg>\n"));
  return {};
}

}  // namespace vdt::eval
