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
#include "scene_svg.hpp"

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

// ---- the drawing (examples/scene_svg.hpp: the page, the road, agents, ego and paths) ----------

using vdt_examples::svg::Drawing;
using vdt_examples::svg::Layer;
using vdt_examples::svg::Page;
using vdt_examples::svg::Svg;
namespace svg = vdt_examples::svg;

struct Proposal {
  bool present = false;       // a simulated answer exists
  bool ok = false;            // it parsed
  std::string error;          // the parser's message when it did not
  std::vector<double> path;   // x0, y0, ... when ok
};

struct Summary {
  std::string title, subtitle;  // the two header lines
};

std::string draw(const vdt::sim::Frame& fr, const Layer* layer, const Proposal& proposal, const Summary& sum,
                 const Drawing& d = {}) {
  std::string out;
  Svg s(out);
  const Page p{d};
  svg::begin_page(s, p, sum.title, sum.subtitle);
  // Lanes first (under everything), then the stop line, the BEV layer, agents, the ego and paths.
  svg::draw_road(s, p, fr);
  // The layer under the agents, whose boxes are light enough to show it through.
  if (layer != nullptr) svg::draw_layer(s, p, *layer);
  svg::draw_agents(s, p, fr);
  svg::draw_ego(s, p, fr);
  // The ground-truth future (valid steps) and the proposal, each from the rear axle.
  svg::draw_gt_future(s, p, fr);
  if (proposal.ok) svg::draw_path(s, p, "proposal", proposal.path, "#d62728", 2, "8 4");
  svg::close_map(s);
  svg::draw_scale(s, p);
  // The legend.
  svg::Legend legend{s, d.header + p.map_height() + 20};
  s.raw("<g class=\"legend\">\n");
  s.f("<rect x=\"10\" y=\"%.2f\" width=\"20\" height=\"10\" fill=\"#2ca02c\" fill-opacity=\"0.35\" "
      "stroke=\"#1a661a\"/>", legend.y - 9);
  legend.key("", "ego box (4.084 x 1.85 m, centre 1.486 m ahead of the rear axle), faint: at the 6 future poses; grey dots: past 2 s");
  legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#1a661a\" stroke-width=\"3\"/>",
             "ground-truth future, 6 waypoints over 3 s");
  if (proposal.ok) {
    legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#d62728\" stroke-width=\"2\" "
               "stroke-dasharray=\"8 4\"/>",
               "VLM proposal, parsed back from the simulated answer's text");
  } else if (proposal.present) {
    s.f("<text class=\"broken\" x=\"10\" y=\"%.2f\" fill=\"#d62728\">", legend.y);
    s.text("VLM answer BROKEN (no proposal drawn): " + proposal.error.substr(0, 150));
    s.raw("</text>\n");
    legend.y += 18;
  }
  svg::class_legend(legend, fr);
  const double ly = legend.y;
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
