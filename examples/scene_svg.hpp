// examples/scene_svg.hpp - drawing a sim::Frame as SVG, shared by vdt_synth_view (one scene of the
// benchmark) and vdt_demo (the pipeline's plan on its scene). Programs only: std::string, no
// Status, nothing the library would accept.
//
// The page shows the ego frame with x (forward) up and y (left) to the left, as a driver's map:
//   page_x = (y_max - y) * scale,   page_y = header + (x_max - x) * scale
// over the window [x_min, x_max] x [y_min, y_max] (default: the BEV grid's 100 m x 100 m around
// the rear axle). Every piece writes SVG elements into a string; a program composes them in its
// own order and adds its own legend (Legend::key draws one line of it).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdio>
#include <string>
#include <vector>

#include <vdt/sim/scene.hpp>
#include <vdt/vlm/response.hpp>

namespace vdt_examples::svg {

// A grid of values in [0, 1] (alpha), cell (i, j) at x = x0 + (i + 0.5) dx, y = y0 + (j + 0.5) dy,
// values[i * ny + j]: a BEV channel (LSS layout) or the occupancy summed over steps.
struct Layer {
  std::vector<float> values;
  int nx = 0, ny = 0;
  double x0 = 0, y0 = 0, dx = 0, dy = 0;
  std::string name;   // the legend's words
  const char* colour = "#7b3294";
  const char* css = "bev";  // the group's class
};

struct Drawing {
  double x_min = -50, x_max = 50, y_min = -50, y_max = 50;  // the window, metres (ego frame)
  double scale = 8.0;      // pixels per metre
  double header = 64.0;    // pixels above the map for the title lines
  double legend = 150.0;   // pixels below the map
};

class Svg {
 public:
  explicit Svg(std::string& out) : out_(out) {}
  void raw(const char* s) { out_ += s; }
  void text(const std::string& s) {
    for (char c : s) {
      switch (c) {
        case '&': out_ += "&amp;"; break;
        case '<': out_ += "&lt;"; break;
        case '>': out_ += "&gt;"; break;
        case '"': out_ += "&quot;"; break;
        default: out_ += (static_cast<unsigned char>(c) < 0x20) ? ' ' : c;
      }
    }
  }
  // printf into the document (numbers only; text goes through text()).
  template <class... A>
  void f(const char* format, A... args) {
    char buf[512];
    const int n = std::snprintf(buf, sizeof buf, format, args...);
    if (n > 0) out_.append(buf, static_cast<std::size_t>(n) < sizeof buf ? static_cast<std::size_t>(n) : sizeof buf - 1);
  }

 private:
  std::string& out_;
};

struct Page {
  Drawing d;
  double cx() const { return d.y_max * d.scale; }
  double cy() const { return d.header + d.x_max * d.scale; }
  double px(double /*x*/, double y) const { return cx() - y * d.scale; }
  double py(double x, double /*y*/) const { return cy() - x * d.scale; }
  double width() const { return (d.y_max - d.y_min) * d.scale; }
  double map_height() const { return (d.x_max - d.x_min) * d.scale; }
  double height() const { return d.header + map_height() + d.legend; }
};

// The colour of an agent class (vlm::ObjectClass order).
inline const char* class_colour(vdt::vlm::ObjectClass c) {
  static constexpr const char* colours[] = {"#1f77b4", "#17becf", "#8c564b", "#9467bd", "#7f7f7f",
                                            "#bcbd22", "#e377c2", "#ff7f0e", "#d62728", "#ff9896"};
  const auto i = static_cast<std::size_t>(c);
  return i < sizeof colours / sizeof colours[0] ? colours[i] : "#000000";
}

inline void box_path(Svg& s, const Page& p, double x, double y, double yaw, double length, double width) {
  const double c = std::cos(yaw), sn = std::sin(yaw), hl = length / 2, hw = width / 2;
  const double u[4][2] = {{hl, hw}, {-hl, hw}, {-hl, -hw}, {hl, -hw}};
  s.raw(" points=\"");
  for (int k = 0; k < 4; ++k) {
    const double bx = x + c * u[k][0] - sn * u[k][1], by = y + sn * u[k][0] + c * u[k][1];
    s.f(k ? " %.2f,%.2f" : "%.2f,%.2f", p.px(bx, by), p.py(bx, by));
  }
  s.raw("\"");
}

inline void polyline(Svg& s, const Page& p, const double* xy, std::size_t n, std::size_t stride) {
  s.raw(" points=\"");
  for (std::size_t k = 0; k < n; ++k) {
    s.f(k ? " %.2f,%.2f" : "%.2f,%.2f", p.px(xy[k * stride], xy[k * stride + 1]), p.py(xy[k * stride], xy[k * stride + 1]));
  }
  s.raw("\"");
}

// One lane: the strip (the centreline stroked at the lane's width), its two edges (the lane
// lines) and the dashed centreline.
inline void draw_lane(Svg& s, const Page& p, const vdt::sim::Lane& lane) {
  const std::size_t n = lane.n < vdt::sim::kMaxLanePoints ? lane.n : vdt::sim::kMaxLanePoints;
  if (n < 2) return;
  std::vector<double> c(2 * n), left(2 * n), right(2 * n);
  for (std::size_t k = 0; k < n; ++k) {
    c[2 * k] = lane.x[k], c[2 * k + 1] = lane.y[k];
    // The normal at a vertex from its neighbours (one-sided at the ends).
    const std::size_t a = k == 0 ? 0 : k - 1, b = k + 1 < n ? k + 1 : n - 1;
    double tx = lane.x[b] - lane.x[a], ty = lane.y[b] - lane.y[a];
    const double len = std::hypot(tx, ty);
    if (len > 0) tx /= len, ty /= len;
    const double hw = lane.width / 2;
    left[2 * k] = lane.x[k] - ty * hw, left[2 * k + 1] = lane.y[k] + tx * hw;
    right[2 * k] = lane.x[k] + ty * hw, right[2 * k + 1] = lane.y[k] - tx * hw;
  }
  s.f("<polyline class=\"lane\" fill=\"none\" stroke=\"#e6e6e6\" stroke-linejoin=\"round\" stroke-width=\"%.2f\"",
      lane.width * p.d.scale);
  polyline(s, p, c.data(), n, 2);
  s.raw("/>\n");
  for (const std::vector<double>* e : {&left, &right}) {
    s.raw("<polyline class=\"lane-edge\" fill=\"none\" stroke=\"#555555\" stroke-width=\"1.2\"");
    polyline(s, p, e->data(), n, 2);
    s.raw("/>\n");
  }
  s.raw("<polyline class=\"lane-centre\" fill=\"none\" stroke=\"#aaaaaa\" stroke-width=\"1\" stroke-dasharray=\"6 6\"");
  polyline(s, p, c.data(), n, 2);
  s.raw("/>\n");
}

// A grid layer as runs of equal shade along y (one rect per run), 16 shades; `max_alpha` is the
// opacity of a full cell.
inline void draw_layer(Svg& s, const Page& p, const Layer& layer, double max_alpha = 0.8) {
  s.f("<g class=\"%s\" fill=\"%s\">\n", layer.css, layer.colour);
  for (int i = 0; i < layer.nx; ++i) {
    int j = 0;
    while (j < layer.ny) {
      const auto shade = [&](int jj) {
        const float v = layer.values[static_cast<std::size_t>(i) * static_cast<std::size_t>(layer.ny) +
                                     static_cast<std::size_t>(jj)];
        const float c = v < 0 ? 0.0f : v > 1 ? 1.0f : v;
        // Any mass at all is at least the faintest shade: a ray's worth in one cell stays visible.
        return c > 0 ? std::max(1, static_cast<int>(std::lround(c * 15.0f))) : 0;
      };
      const int q = shade(j);
      int e = j + 1;
      while (e < layer.ny && shade(e) == q) ++e;
      if (q > 0) {
        // x of row i spans [x0 + i dx, x0 + (i + 1) dx]: on the page from py(x_hi) down.
        const double x_hi = layer.x0 + (i + 1) * layer.dx;
        const double y_hi = layer.y0 + e * layer.dy;  // the run's left edge on the page
        s.f("<rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill-opacity=\"%.3f\"/>\n", p.px(0, y_hi),
            p.py(x_hi, 0), (e - j) * layer.dy * p.d.scale, layer.dx * p.d.scale, q / 15.0 * max_alpha);
      }
      j = e;
    }
  }
  s.raw("</g>\n");
}

// The document up to the map: the XML prolog, the white page, the two title lines (a third at
// y = 66 when given: leave the header room for it), the map's clip path and frame; leaves the
// clipped map group open (close_map() ends it).
inline void begin_page(Svg& s, const Page& p, const std::string& title, const std::string& subtitle,
                       const std::string& third = {}) {
  const Drawing& d = p.d;
  s.raw("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
  s.f("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" viewBox=\"0 0 %.0f %.0f\" "
      "font-family=\"sans-serif\" font-size=\"12\">\n",
      p.width(), p.height(), p.width(), p.height());
  s.raw("<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
  s.raw("<text x=\"8\" y=\"22\" font-size=\"15\">");
  s.text(title);
  s.raw("</text>\n<text x=\"8\" y=\"44\">");
  s.text(subtitle);
  s.raw("</text>\n");
  if (!third.empty()) {
    s.raw("<text x=\"8\" y=\"66\">");
    s.text(third);
    s.raw("</text>\n");
  }
  s.f("<defs><clipPath id=\"map\"><rect x=\"0\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\"/></clipPath></defs>\n", d.header,
      p.width(), p.map_height());
  s.f("<rect class=\"map\" x=\"0\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"#f7f7f2\" stroke=\"#333333\"/>\n",
      d.header, p.width(), p.map_height());
  s.raw("<g clip-path=\"url(#map)\">\n");
}
inline void close_map(Svg& s) { s.raw("</g>\n"); }

// The lanes and the stop line (group "road").
inline void draw_road(Svg& s, const Page& p, const vdt::sim::Frame& fr) {
  namespace sim = vdt::sim;
  s.raw("<g class=\"road\">\n");
  const std::size_t lanes = fr.road.n_lanes < sim::kMaxLanes ? fr.road.n_lanes : sim::kMaxLanes;
  for (std::size_t l = 0; l < lanes; ++l) draw_lane(s, p, fr.road.lanes[l]);
  if (fr.road.has_stop_line) {
    s.f("<line class=\"stop-line\" x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#cc0000\" stroke-width=\"4\"/>\n",
        p.px(fr.road.stop_x0, fr.road.stop_y0), p.py(fr.road.stop_x0, fr.road.stop_y0),
        p.px(fr.road.stop_x1, fr.road.stop_y1), p.py(fr.road.stop_x1, fr.road.stop_y1));
  }
  s.raw("</g>\n");
}

// Agents (group "agents"): the future boxes faint (farther steps fainter), a line through their
// centres, the box now solid; an agent placed across the ego's route gets a thick outline.
inline void draw_agents(Svg& s, const Page& p, const vdt::sim::Frame& fr) {
  namespace sim = vdt::sim;
  const std::size_t n_agents = fr.n_agents < sim::kMaxAgents ? fr.n_agents : sim::kMaxAgents;
  s.raw("<g class=\"agents\">\n");
  for (std::size_t a = 0; a < n_agents; ++a) {
    const sim::Agent& ag = fr.agents[a];
    const char* colour = class_colour(ag.cls);
    for (int t = 0; t < sim::kFutureSteps; ++t) {
      const sim::Agent& f = fr.agents_future[static_cast<std::size_t>(t)][a];
      s.f("<polygon class=\"agent-future\" fill=\"none\" stroke=\"%s\" stroke-opacity=\"%.2f\" stroke-width=\"1\"", colour,
          0.45 - 0.06 * t);
      box_path(s, p, f.x, f.y, f.yaw, f.length, f.width);
      s.raw("/>\n");
    }
    double track[2 * (sim::kFutureSteps + 1)];
    track[0] = ag.x, track[1] = ag.y;
    for (int t = 0; t < sim::kFutureSteps; ++t) {
      track[2 * t + 2] = fr.agents_future[static_cast<std::size_t>(t)][a].x;
      track[2 * t + 3] = fr.agents_future[static_cast<std::size_t>(t)][a].y;
    }
    s.f("<polyline class=\"agent-track\" fill=\"none\" stroke=\"%s\" stroke-opacity=\"0.5\" stroke-dasharray=\"3 3\"",
        colour);
    polyline(s, p, track, sim::kFutureSteps + 1, 2);
    s.raw("/>\n");
    s.f("<polygon class=\"agent\" fill=\"%s\" fill-opacity=\"0.3\" stroke=\"%s\" stroke-width=\"%s\"", colour,
        ag.in_ego_path ? "#000000" : colour, ag.in_ego_path ? "2.5" : "1");
    box_path(s, p, ag.x, ag.y, ag.yaw, ag.length, ag.width);
    s.raw("><title>");
    s.text(std::string(vdt::vlm::name(ag.cls)));
    s.f(" %d: x %.1f m, y %.1f m, %.1f m/s%s", static_cast<int>(ag.id), ag.x, ag.y, std::hypot(ag.vx, ag.vy),
        ag.in_ego_path ? ", in the ego's path" : "");
    s.raw("</title></polygon>\n");
  }
  s.raw("</g>\n");
}

// The ego (group "ego"): its past 2 s as dots, the expert's box at the future poses (faint: turned
// with the future yaw, unlike the metrics' axis-aligned box, so a curve shows the difference), its
// box now (kEgoLength x kEgoWidth, centre kEgoCenterX ahead of the rear axle) and the rear axle.
inline void draw_ego(Svg& s, const Page& p, const vdt::sim::Frame& fr) {
  namespace sim = vdt::sim;
  s.raw("<g class=\"ego\">\n");
  for (int k = 0; k < sim::kPastSteps; ++k) {
    const sim::Pose2& q = fr.past[static_cast<std::size_t>(k)];
    s.f("<circle class=\"past\" cx=\"%.2f\" cy=\"%.2f\" r=\"2.5\" fill=\"#666666\"/>\n", p.px(q.x, q.y), p.py(q.x, q.y));
  }
  for (int t = 0; t < sim::kFutureSteps; ++t) {
    const sim::Pose2& q = fr.future[static_cast<std::size_t>(t)];
    if (!fr.future_valid[static_cast<std::size_t>(t)]) break;
    s.raw("<polygon class=\"ego-future\" fill=\"none\" stroke=\"#1a661a\" stroke-opacity=\"0.3\" stroke-width=\"1\"");
    box_path(s, p, q.x + sim::kEgoCenterX * std::cos(q.yaw), q.y + sim::kEgoCenterX * std::sin(q.yaw), q.yaw,
             sim::kEgoLength, sim::kEgoWidth);
    s.raw("/>\n");
  }
  s.raw("<polygon class=\"ego-box\" fill=\"#2ca02c\" fill-opacity=\"0.35\" stroke=\"#1a661a\" stroke-width=\"2\"");
  box_path(s, p, sim::kEgoCenterX, 0.0, 0.0, sim::kEgoLength, sim::kEgoWidth);
  s.raw("/>\n");
  s.f("<circle class=\"rear-axle\" cx=\"%.2f\" cy=\"%.2f\" r=\"2.5\" fill=\"#1a661a\"/>\n", p.px(0, 0), p.py(0, 0));
  s.raw("</g>\n");
}

// The ground-truth future (group "gt-future"): its valid steps from the rear axle, dots at the
// waypoints.
inline void draw_gt_future(Svg& s, const Page& p, const vdt::sim::Frame& fr) {
  namespace sim = vdt::sim;
  double gt[2 * (sim::kFutureSteps + 1)] = {0, 0};
  std::size_t n = 1;
  for (int t = 0; t < sim::kFutureSteps; ++t) {
    if (!fr.future_valid[static_cast<std::size_t>(t)]) break;
    gt[2 * n] = fr.future[static_cast<std::size_t>(t)].x, gt[2 * n + 1] = fr.future[static_cast<std::size_t>(t)].y;
    ++n;
  }
  s.raw("<g class=\"gt-future\">\n<polyline fill=\"none\" stroke=\"#1a661a\" stroke-width=\"3\"");
  polyline(s, p, gt, n, 2);
  s.raw("/>\n");
  for (std::size_t k = 1; k < n; ++k) {
    s.f("<circle cx=\"%.2f\" cy=\"%.2f\" r=\"3.5\" fill=\"#1a661a\"/>\n", p.px(gt[2 * k], gt[2 * k + 1]),
        p.py(gt[2 * k], gt[2 * k + 1]));
  }
  s.raw("</g>\n");
}

// A path from the rear axle (group `css`): the polyline through (0, 0) and the waypoints `xy`
// (x0, y0, x1, y1, ...), dashed when `dash` is not empty, open circles at the waypoints.
inline void draw_path(Svg& s, const Page& p, const char* css, const std::vector<double>& xy, const char* colour,
                      double width, const char* dash, double dot_r = 3) {
  std::vector<double> path{0, 0};
  path.insert(path.end(), xy.begin(), xy.end());
  const std::size_t n = path.size() / 2;
  s.f("<g class=\"%s\">\n<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"%g\"", css, colour, width);
  if (dash != nullptr && dash[0] != '\0') s.f(" stroke-dasharray=\"%s\"", dash);
  polyline(s, p, path.data(), n, 2);
  s.raw("/>\n");
  for (std::size_t k = 1; k < n; ++k) {
    s.f("<circle cx=\"%.2f\" cy=\"%.2f\" r=\"%g\" fill=\"none\" stroke=\"%s\" stroke-width=\"1.5\"/>\n",
        p.px(path[2 * k], path[2 * k + 1]), p.py(path[2 * k], path[2 * k + 1]), dot_r, colour);
  }
  s.raw("</g>\n");
}

// A 10 m scale bar (group "scale") inside the map's lower left corner.
inline void draw_scale(Svg& s, const Page& p, double metres = 10) {
  const double bar_y = p.d.header + p.map_height() - 14;
  s.f("<g class=\"scale\"><line x1=\"10\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"black\" stroke-width=\"2\"/>"
      "<text x=\"10\" y=\"%.2f\">%g m</text></g>\n",
      bar_y, 10 + metres * p.d.scale, bar_y, bar_y - 5, metres);
}

// The legend's lines below the map, from y = `y`.
struct Legend {
  Svg& s;
  double y;
  // One line: `sample` draws the key in the box x 10..30, y - 9 .. y + 1 (two %.2f: the line's
  // y twice), then the words from x = 46.
  void key(const char* sample, const std::string& words) {
    s.f(sample, y - 4, y - 4);
    s.f("<text x=\"46\" y=\"%.2f\">", y);
    s.text(words);
    s.raw("</text>\n");
    y += 18;
  }
};

// The agent classes of `fr` in their colours, on two legend lines.
inline void class_legend(Legend& l, const vdt::sim::Frame& fr) {
  namespace sim = vdt::sim;
  const std::size_t n_agents = fr.n_agents < sim::kMaxAgents ? fr.n_agents : sim::kMaxAgents;
  bool seen[vdt::vlm::num_classes] = {};
  for (std::size_t a = 0; a < n_agents; ++a) {
    const auto c = static_cast<std::size_t>(fr.agents[a].cls);
    if (c < vdt::vlm::num_classes) seen[c] = true;
  }
  double lx = 10;
  l.s.f("<text x=\"%.2f\" y=\"%.2f\">agents now (solid; thick outline: in the ego's path), 0.5-3 s ahead (faint):</text>\n",
        lx, l.y);
  l.y += 16;
  for (std::size_t c = 0; c < vdt::vlm::num_classes; ++c) {
    if (!seen[c]) continue;
    const auto cls = static_cast<vdt::vlm::ObjectClass>(c);
    l.s.f("<rect x=\"%.2f\" y=\"%.2f\" width=\"12\" height=\"10\" fill=\"%s\"/><text x=\"%.2f\" y=\"%.2f\">", lx,
          l.y - 9, class_colour(cls), lx + 16, l.y);
    l.s.text(std::string(vdt::vlm::name(cls)));
    l.s.raw("</text>\n");
    lx += 30 + 7.0 * static_cast<double>(vdt::vlm::name(cls).size());
  }
  l.y += 18;
}

}  // namespace vdt_examples::svg
