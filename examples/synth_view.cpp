// vdt_synth_view: one scene of the synthetic benchmark (vdt::sim) drawn as an SVG: the road's
// lanes (strips and edges) and stop line, a BEV layer (the future occupancy the planning metrics
// read, or one channel of the lift-splat BEV grid), the agents as oriented boxes coloured by class
// with their next 3 s faint, the ego box, its past, the ground-truth future and the VLM proposal
// parsed back from the simulated answer's text (docs/sim.md).
//
//   vdt_synth_view --seed 7 --out scene.svg                    the sample synth writes for seed 7
//   vdt_synth_view --seed 7 --scenario turn_left --keyframe 3 --out t.svg --bev-channel 0
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/bev/camera.hpp>
#include <vdt/core/workspace.hpp>
#include <vdt/eval/grid.hpp>
#include <vdt/sim/mix.hpp>
#include <vdt/sim/scene.hpp>
#include <vdt/sim/sensors.hpp>
#include <vdt/sim/vlm_answer.hpp>
#include <vdt/sim/world.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"

namespace {

namespace sim = vdt::sim;

constexpr const char* kHelp =
    "usage: vdt_synth_view --seed S [--mix NAME | --scenario NAME] [--keyframe K] --out FILE.svg\n"
    "                      [--bev-channel C]\n"
    "\n"
    "Draws one scene of the synthetic benchmark as an SVG, in the ego frame at the rear axle with x\n"
    "(forward) up the page and y (left) to the left, 100 m x 100 m (the BEV grid): the lanes as\n"
    "strips with their edges and dashed centrelines, the stop line, a BEV layer, the agents as\n"
    "oriented boxes coloured by class with their boxes at 0.5 .. 3 s faint, the ego box (4.084 x\n"
    "1.85 m, centre 1.486 m ahead of the rear axle) and its past 2 s, the ground-truth future (6\n"
    "waypoints over 3 s) and the VLM proposal: the simulated answer rendered to text and parsed\n"
    "back by vlm::parse. A broken answer (the simulator corrupts a few on purpose) is said in the\n"
    "SVG and on standard output instead of a proposal. Prints a one-paragraph summary.\n"
    "\n"
    "  --seed S          the scene's seed (the world, the sensors and the answer derive from it)\n"
    "  --mix NAME        the scenario mix that picks the scenario for the seed, as vdt_synth does:\n"
    "                    default, all, straight, junction, lane_change, a scenario name, or\n"
    "                    'name:w,name:w' (default: default)\n"
    "  --scenario NAME   this scenario instead of the mix's pick: cruise, curve, accelerate,\n"
    "                    brake_for_obstacle, junction_stop, turn_left, turn_right,\n"
    "                    lane_change_left, lane_change_right\n"
    "  --keyframe K      the keyframe to draw (K expert steps of 0.5 s after the warm-up); default:\n"
    "                    the seed's sample keyframe, the one vdt_synth exports. K must leave the\n"
    "                    3 s future inside the episode\n"
    "  --out FILE.svg    where to write the SVG\n"
    "  --bev-channel C   the BEV layer: channel C of the lift-splat BEV grid of the nuScenes\n"
    "                    6-camera rig (0 .. 7, docs/sim_sensors.md lists them), scaled by its\n"
    "                    maximum; default: the future occupancy (vehicles and pedestrians, the\n"
    "                    eval module's 200 x 200 raster at 0.5 m), darker where more of the 6\n"
    "                    future steps are occupied\n";

// ---- the drawing ----------------------------------------------------------------------------
// The page shows the ego frame with x (forward) up and y (left) to the left, as a driver's map:
// page_x = centre - y * scale, page_y = centre - x * scale.

// The optional layers of a drawing besides the Frame itself.
struct Layer {
  // A grid of values in [0, 1] (alpha), cell (i, j) at x = x0 + (i + 0.5) dx, y = y0 + (j + 0.5) dy,
  // values[i * ny + j]: the sensors' BEV channel (LSS layout) or the occupancy summed over steps.
  std::vector<float> values;
  int nx = 0, ny = 0;
  double x0 = 0, y0 = 0, dx = 0, dy = 0;
  std::string name;   // the legend's words
  const char* colour = "#7b3294";
};

struct Proposal {
  bool present = false;       // a simulated answer exists
  bool ok = false;            // it parsed
  std::string error;          // the parser's message when it did not
  std::vector<double> path;   // x0, y0, ... when ok
};

struct Drawing {
  double half = 50.0;      // metres shown each side of the rear axle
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
  double cx() const { return d.half * d.scale; }
  double cy() const { return d.header + d.half * d.scale; }
  double px(double /*x*/, double y) const { return cx() - y * d.scale; }
  double py(double x, double /*y*/) const { return cy() - x * d.scale; }
  double width() const { return 2 * d.half * d.scale; }
  double height() const { return d.header + 2 * d.half * d.scale + d.legend; }
};

// The colour of an agent class (vlm::ObjectClass order).
const char* class_colour(vdt::vlm::ObjectClass c) {
  static constexpr const char* colours[] = {"#1f77b4", "#17becf", "#8c564b", "#9467bd", "#7f7f7f",
                                            "#bcbd22", "#e377c2", "#ff7f0e", "#d62728", "#ff9896"};
  const auto i = static_cast<std::size_t>(c);
  return i < sizeof colours / sizeof colours[0] ? colours[i] : "#000000";
}

void box_path(Svg& s, const Page& p, double x, double y, double yaw, double length, double width) {
  const double c = std::cos(yaw), sn = std::sin(yaw), hl = length / 2, hw = width / 2;
  const double u[4][2] = {{hl, hw}, {-hl, hw}, {-hl, -hw}, {hl, -hw}};
  s.raw(" points=\"");
  for (int k = 0; k < 4; ++k) {
    const double bx = x + c * u[k][0] - sn * u[k][1], by = y + sn * u[k][0] + c * u[k][1];
    s.f(k ? " %.2f,%.2f" : "%.2f,%.2f", p.px(bx, by), p.py(bx, by));
  }
  s.raw("\"");
}

void polyline(Svg& s, const Page& p, const double* xy, std::size_t n, std::size_t stride) {
  s.raw(" points=\"");
  for (std::size_t k = 0; k < n; ++k) {
    s.f(k ? " %.2f,%.2f" : "%.2f,%.2f", p.px(xy[k * stride], xy[k * stride + 1]), p.py(xy[k * stride], xy[k * stride + 1]));
  }
  s.raw("\"");
}

// One lane: the strip (the centreline stroked at the lane's width), its two edges (the lane
// lines) and the dashed centreline.
void draw_lane(Svg& s, const Page& p, const vdt::sim::Lane& lane) {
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

// A grid layer as runs of equal shade along y (one rect per run), 16 shades.
void draw_layer(Svg& s, const Page& p, const Layer& layer) {
  s.f("<g class=\"bev\" fill=\"%s\">\n", layer.colour);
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
            p.py(x_hi, 0), (e - j) * layer.dy * p.d.scale, layer.dx * p.d.scale, q / 15.0 * 0.8);
      }
      j = e;
    }
  }
  s.raw("</g>\n");
}

struct Summary {
  std::string title, subtitle;  // the two header lines
};

std::string draw(const vdt::sim::Frame& fr, const Layer* layer, const Proposal& proposal, const Summary& sum,
                 const Drawing& d = {}) {
  namespace sim = vdt::sim;
  std::string out;
  Svg s(out);
  const Page p{d};
  s.raw("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
  s.f("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" viewBox=\"0 0 %.0f %.0f\" "
      "font-family=\"sans-serif\" font-size=\"12\">\n",
      p.width(), p.height(), p.width(), p.height());
  s.raw("<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
  s.raw("<text x=\"8\" y=\"22\" font-size=\"15\">");
  s.text(sum.title);
  s.raw("</text>\n<text x=\"8\" y=\"44\">");
  s.text(sum.subtitle);
  s.raw("</text>\n");
  // The map area, clipped.
  s.f("<defs><clipPath id=\"map\"><rect x=\"0\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\"/></clipPath></defs>\n", d.header,
      p.width(), 2 * d.half * d.scale);
  s.f("<rect class=\"map\" x=\"0\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"#f7f7f2\" stroke=\"#333333\"/>\n",
      d.header, p.width(), 2 * d.half * d.scale);
  s.raw("<g clip-path=\"url(#map)\">\n");
  // Lanes first (under everything), then the stop line, the BEV layer, agents, the ego and paths.
  s.raw("<g class=\"road\">\n");
  const std::size_t lanes = fr.road.n_lanes < sim::kMaxLanes ? fr.road.n_lanes : sim::kMaxLanes;
  for (std::size_t l = 0; l < lanes; ++l) draw_lane(s, p, fr.road.lanes[l]);
  if (fr.road.has_stop_line) {
    s.f("<line class=\"stop-line\" x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#cc0000\" stroke-width=\"4\"/>\n",
        p.px(fr.road.stop_x0, fr.road.stop_y0), p.py(fr.road.stop_x0, fr.road.stop_y0),
        p.px(fr.road.stop_x1, fr.road.stop_y1), p.py(fr.road.stop_x1, fr.road.stop_y1));
  }
  s.raw("</g>\n");
  // The layer under the agents, whose boxes are light enough to show it through.
  if (layer != nullptr) draw_layer(s, p, *layer);
  // Agents: the future boxes faint (farther steps fainter), a line through their centres, the
  // box now solid; an agent placed across the ego's route gets a thick outline.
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
  // The ego: its box (kEgoLength x kEgoWidth, centre kEgoCenterX ahead of the rear axle), the rear
  // axle marked, its history.
  s.raw("<g class=\"ego\">\n");
  for (int k = 0; k < sim::kPastSteps; ++k) {
    const sim::Pose2& q = fr.past[static_cast<std::size_t>(k)];
    s.f("<circle class=\"past\" cx=\"%.2f\" cy=\"%.2f\" r=\"2.5\" fill=\"#666666\"/>\n", p.px(q.x, q.y), p.py(q.x, q.y));
  }
  // Where the expert's box will be (faint): turned with the future yaw, unlike the metrics'
  // axis-aligned box (eval's heading axis_aligned), so a curve shows the difference.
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
  // The ground-truth future (valid steps) and the proposal, each from the rear axle.
  {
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
  if (proposal.ok) {
    std::vector<double> path{0, 0};
    path.insert(path.end(), proposal.path.begin(), proposal.path.end());
    const std::size_t n = path.size() / 2;
    s.raw("<g class=\"proposal\">\n<polyline fill=\"none\" stroke=\"#d62728\" stroke-width=\"2\" stroke-dasharray=\"8 4\"");
    polyline(s, p, path.data(), n, 2);
    s.raw("/>\n");
    for (std::size_t k = 1; k < n; ++k) {
      s.f("<circle cx=\"%.2f\" cy=\"%.2f\" r=\"3\" fill=\"none\" stroke=\"#d62728\" stroke-width=\"1.5\"/>\n",
          p.px(path[2 * k], path[2 * k + 1]), p.py(path[2 * k], path[2 * k + 1]));
    }
    s.raw("</g>\n");
  }
  s.raw("</g>\n");
  // Scale bar (10 m) inside the map's lower left corner.
  const double bar_y = d.header + 2 * d.half * d.scale - 14;
  s.f("<g class=\"scale\"><line x1=\"10\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"black\" stroke-width=\"2\"/>"
      "<text x=\"10\" y=\"%.2f\">10 m</text></g>\n",
      bar_y, 10 + 10 * d.scale, bar_y, bar_y - 5);
  // The legend.
  double ly = d.header + 2 * d.half * d.scale + 20;
  s.raw("<g class=\"legend\">\n");
  const auto key = [&](const char* sample, const std::string& words) {
    // `sample` draws the key in the box x 10..30, y ly - 9 .. ly + 1 (%.2f: the line's y).
    s.f(sample, ly - 4, ly - 4);
    s.f("<text x=\"46\" y=\"%.2f\">", ly);
    s.text(words);
    s.raw("</text>\n");
    ly += 18;
  };
  s.f("<rect x=\"10\" y=\"%.2f\" width=\"20\" height=\"10\" fill=\"#2ca02c\" fill-opacity=\"0.35\" "
      "stroke=\"#1a661a\"/>", ly - 9);
  key("", "ego box (4.084 x 1.85 m, centre 1.486 m ahead of the rear axle), faint: at the 6 future poses; grey dots: past 2 s");
  key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#1a661a\" stroke-width=\"3\"/>",
      "ground-truth future, 6 waypoints over 3 s");
  if (proposal.ok) {
    key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#d62728\" stroke-width=\"2\" "
        "stroke-dasharray=\"8 4\"/>",
        "VLM proposal, parsed back from the simulated answer's text");
  } else if (proposal.present) {
    s.f("<text class=\"broken\" x=\"10\" y=\"%.2f\" fill=\"#d62728\">", ly);
    s.text("VLM answer BROKEN (no proposal drawn): " + proposal.error.substr(0, 150));
    s.raw("</text>\n");
    ly += 18;
  }
  // Classes that appear, in their colours.
  {
    bool seen[vdt::vlm::num_classes] = {};
    for (std::size_t a = 0; a < n_agents; ++a) {
      const auto c = static_cast<std::size_t>(fr.agents[a].cls);
      if (c < vdt::vlm::num_classes) seen[c] = true;
    }
    double lx = 10;
    s.f("<text x=\"%.2f\" y=\"%.2f\">agents now (solid; thick outline: in the ego's path), 0.5-3 s ahead (faint):</text>\n",
        lx, ly);
    ly += 16;
    for (std::size_t c = 0; c < vdt::vlm::num_classes; ++c) {
      if (!seen[c]) continue;
      const auto cls = static_cast<vdt::vlm::ObjectClass>(c);
      s.f("<rect x=\"%.2f\" y=\"%.2f\" width=\"12\" height=\"10\" fill=\"%s\"/><text x=\"%.2f\" y=\"%.2f\">", lx, ly - 9,
          class_colour(cls), lx + 16, ly);
      s.text(std::string(vdt::vlm::name(cls)));
      s.raw("</text>\n");
      lx += 30 + 7.0 * static_cast<double>(vdt::vlm::name(cls).size());
    }
    ly += 18;
  }
  if (layer != nullptr) {
    s.f("<rect x=\"10\" y=\"%.2f\" width=\"20\" height=\"10\" fill=\"%s\" fill-opacity=\"0.6\"/><text x=\"46\" y=\"%.2f\">",
        ly - 9, layer->colour, ly);
    s.text(layer->name);
    s.raw("</text>\n");
  }
  s.raw("</g>\n</svg>\n");
  return out;
}

// ---- the scene ----------------------------------------------------------------------------

struct Options {
  std::uint64_t seed = 0;
  std::string mix = "default", scenario, out;
  int keyframe = -1, bev_channel = -1;
};

vdt::Status fail_status(const vdt::Status& st, const char* what) {
  return vdt::Status(st.code(), what, ": ", st.message());
}

int run(const Options& o) {
  auto fail = [](const vdt::Status& st) {
    std::fprintf(stderr, "vdt_synth_view: %s\n", st.message());
    return vdt_examples::kFailed;
  };
  // The scenario: --scenario, or the mix's pick for the seed.
  sim::Scenario scenario = sim::Scenario::cruise;
  int keyframe = o.keyframe;
  vdt::Expected<sim::Mix> mix = sim::mix_by_name(o.mix);
  if (!mix.has_value()) return fail(fail_status(mix.status(), "--mix"));
  if (!o.scenario.empty()) {
    const vdt::Expected<sim::Scenario> named = sim::scenario_by_name(o.scenario);
    if (!named.has_value()) {
      std::string names;
      for (std::size_t i = 0; i < sim::kNumScenarios; ++i) names += (i ? ", " : "") + std::string(sim::scenario_names[i]);
      return fail(vdt::Status(named.status().code(), "--scenario: ", named.status().message(), "; expected one of ", names));
    }
    scenario = *named;
  } else {
    scenario = sim::pick(*mix, o.seed);
  }
  // The World is large (fixed arrays): on the heap, not the stack.
  auto world = std::make_unique<sim::World>();
  sim::WorldOptions wo;
  if (keyframe < 0) keyframe = sim::sample_keyframe(o.seed, wo.episode_keyframes);
  wo.scenario = scenario;
  wo.seed = o.seed;
  if (const vdt::Status st = sim::World::create(wo, *world); !st.is_ok()) return fail(fail_status(st, "world"));
  // The first keyframe whose 3 s future lies inside the episode is the last one drawable.
  const int last = wo.episode_keyframes - sim::kFutureSteps;
  if (keyframe > last) {
    return fail(vdt::Status(vdt::Errc::out_of_range, "--keyframe ", keyframe, " is past the episode: ",
                            wo.episode_keyframes, " keyframes, the last with a full 3 s future is ", last));
  }
  while (world->frame().keyframe < keyframe) {
    if (const vdt::Status st = world->step_expert(); !st.is_ok()) return fail(fail_status(st, "world step"));
  }
  const sim::Frame& frame = world->frame();

  // The simulated answer, rendered to text and parsed back.
  Proposal proposal;
  proposal.present = true;
  auto answer = std::make_unique<sim::SimulatedAnswer>();
  const sim::AnswerOptions answer_options{};
  std::vector<char> text(sim::answer_text_capacity(answer_options));
  if (const vdt::Status st = sim::simulate_answer(frame, vdt::bev::front_camera<double>(), answer_options, frame.seed,
                                                  *answer, vdt::Span<char>(text.data(), text.size()));
      !st.is_ok()) {
    return fail(fail_status(st, "simulated answer"));
  }
  auto parsed = std::make_unique<sim::AnswerResponse>();
  vdt::vlm::ParseOptions po;
  po.waypoints = sim::kFutureSteps;
  const vdt::Status pst = vdt::vlm::parse(std::string_view(text.data(), answer->text_size), *parsed, po);
  proposal.ok = pst.is_ok();
  if (proposal.ok) {
    for (std::size_t k = 0; k < parsed->num_waypoints; ++k) {
      proposal.path.push_back(static_cast<double>(parsed->path[k].x));
      proposal.path.push_back(static_cast<double>(parsed->path[k].y));
    }
  } else {
    proposal.error = pst.message();
  }

  // The BEV layer.
  Layer layer;
  if (o.bev_channel >= 0) {
    const vdt::bev::GridSpec grid{};
    const auto rig = sim::lss_rig(grid);
    vdt::Expected<sim::Sensors> sensors = sim::Sensors::create(vdt::Span<const vdt::bev::Camera<double>>(rig.data(), rig.size()));
    if (!sensors.has_value()) return fail(fail_status(sensors.status(), "sensors"));
    std::vector<float> bev(sensors->bev_size()), scratch(sensors->workspace_size());
    vdt::Workspace<float> ws(vdt::Span<float>(scratch.data(), scratch.size()));
    if (const vdt::Status st = sensors->bev(frame, vdt::Span<float>(bev.data(), bev.size()), ws); !st.is_ok()) {
      return fail(fail_status(st, "BEV grid"));
    }
    layer.nx = grid.nx(), layer.ny = grid.ny();
    layer.x0 = grid.x.lower, layer.y0 = grid.y.lower, layer.dx = grid.x.step, layer.dy = grid.y.step;
    // Channel C of the (nz * C, nx, ny) grid (nz = 1 for the default grid; z slice 0 otherwise).
    const std::size_t cells = static_cast<std::size_t>(layer.nx) * static_cast<std::size_t>(layer.ny);
    const float* ch = bev.data() + static_cast<std::size_t>(o.bev_channel) * cells;
    float top = 0;
    for (std::size_t k = 0; k < cells; ++k) top = std::max(top, ch[k]);
    layer.values.assign(ch, ch + cells);
    if (top > 0) {
      for (float& v : layer.values) v /= top;
    }
    char words[160];
    std::snprintf(words, sizeof words, "BEV channel %d (%s) of the 6-camera lift-splat grid, scaled by its maximum %.3g",
                  o.bev_channel, sim::bev_channel_names[o.bev_channel], static_cast<double>(top));
    layer.name = words;
  } else {
    const vdt::eval::GridSpec grid{};
    std::vector<std::uint8_t> occ(static_cast<std::size_t>(sim::kFutureSteps) * grid.cells());
    if (const vdt::Status st = sim::future_occupancy(frame, grid, vdt::eval::OccupancyClasses::vehicles_and_pedestrians,
                                                     vdt::Span<std::uint8_t>(occ.data(), occ.size()));
        !st.is_ok()) {
      return fail(fail_status(st, "occupancy"));
    }
    layer.nx = layer.ny = grid.size;
    layer.x0 = layer.y0 = grid.min;
    layer.dx = layer.dy = grid.resolution;
    layer.values.assign(grid.cells(), 0.0f);
    for (int t = 0; t < sim::kFutureSteps; ++t) {
      for (std::size_t k = 0; k < grid.cells(); ++k) {
        if (occ[static_cast<std::size_t>(t) * grid.cells() + k] != 0) layer.values[k] += 1.0f / sim::kFutureSteps;
      }
    }
    layer.name = "future occupancy (vehicles, pedestrians; eval raster 0.5 m): darker = more of the 6 steps";
  }

  // The summary: L2 of the proposal per step, the scene in words.
  const std::string scenario_name = sim::scenario_names[static_cast<std::size_t>(frame.scenario)];
  std::size_t in_path = 0;
  for (std::size_t a = 0; a < frame.n_agents && a < sim::kMaxAgents; ++a) in_path += frame.agents[a].in_ego_path ? 1 : 0;
  char line[512];
  Summary sum;
  std::snprintf(line, sizeof line, "seed %llu: %s, keyframe %d (t = %.1f s)",
                static_cast<unsigned long long>(o.seed), scenario_name.c_str(), static_cast<int>(frame.keyframe), frame.t);
  sum.title = line;
  std::snprintf(line, sizeof line, "ego %.2f m/s, %.2f m/s^2, yaw rate %.3f rad/s; %zu agents (%zu in the ego's path)",
                frame.speed, frame.accel, frame.yaw_rate, frame.n_agents, in_path);
  sum.subtitle = line;
  std::string l2_text;
  if (proposal.ok) {
    double l2[sim::kFutureSteps] = {};
    for (int t = 0; t < sim::kFutureSteps; ++t) {
      const auto k = static_cast<std::size_t>(t);
      l2[t] = std::hypot(proposal.path[2 * k] - frame.future[k].x, proposal.path[2 * k + 1] - frame.future[k].y);
    }
    std::snprintf(line, sizeof line, "the VLM proposal's L2 to the ground truth is %.2f, %.2f, %.2f m at 1, 2, 3 s", l2[1],
                  l2[3], l2[5]);
    l2_text = line;
    sum.subtitle += "; proposal L2 at 1/2/3 s: ";
    std::snprintf(line, sizeof line, "%.2f / %.2f / %.2f m", l2[1], l2[3], l2[5]);
    sum.subtitle += line;
  } else {
    l2_text = "the simulated VLM answer is BROKEN (" + std::string(sim::name(answer->breakage)) +
              "), so there is no proposal: " + proposal.error;
    sum.subtitle += "; VLM answer broken";
  }

  const std::string svg = draw(frame, &layer, proposal, sum);
  vdt_examples::Output out;
  vdt::Status st = out.open(o.out);
  if (st.is_ok() && std::fwrite(svg.data(), 1, svg.size(), out.get()) != svg.size()) {
    st = vdt::Status(vdt::Errc::io_error, "cannot write '", o.out, "'");
  }
  if (const vdt::Status closed = out.close(); st.is_ok()) st = closed;
  if (!st.is_ok()) return fail(st);

  const sim::Pose2& end = frame.future[sim::kFutureSteps - 1];
  std::printf("Seed %llu, scenario %s, keyframe %d (t = %.1f s): the ego drives at %.2f m/s (%.2f m/s^2) among %zu "
              "agents, %zu of them in its path; in 3 s the expert goes to x %.2f m, y %.2f m; %s. Wrote %s (%zu bytes).\n",
              static_cast<unsigned long long>(o.seed), scenario_name.c_str(), static_cast<int>(frame.keyframe), frame.t,
              frame.speed, frame.accel, frame.n_agents, in_path, end.x, end.y, l2_text.c_str(), o.out.c_str(), svg.size());
  return 0;
}

int parse(int argc, char** argv, Options& o) {
  vdt_examples::Cli cli("vdt_synth_view", kHelp);
  cli.integer("--seed", o.seed, 0, UINT64_MAX);
  cli.text("--mix", o.mix);
  cli.text("--scenario", o.scenario);
  cli.integer("--keyframe", o.keyframe, 0, 100000);
  cli.text("--out", o.out);
  cli.integer("--bev-channel", o.bev_channel, 0, sim::kBevChannels - 1);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!cli.given("--seed")) return cli.fail("--seed is required, as in", "--seed 7");
  if (!cli.given("--out") || o.out.empty()) return cli.fail("--out FILE.svg is required, not", o.out);
  if (cli.given("--mix") && cli.given("--scenario")) return cli.fail("--mix and --scenario exclude each other:", "--scenario");
  if (cli.given("--scenario") && o.scenario.empty()) return cli.fail("--scenario needs a name, not", "");
  return vdt_examples::Cli::kGoOn;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  if (const int rc = parse(argc, argv, o); rc != vdt_examples::Cli::kGoOn) return rc;
  return vdt_examples::finish("vdt_synth_view", run(o));
}
