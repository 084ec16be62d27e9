// vdt_closed_loop: planners drive the synthetic world (docs/closed_loop.md). For each seed and
// planner, sim::ClosedLoop re-plans at every 0.5 s keyframe from that keyframe's inputs (the 6
// cameras ray-cast and lift-splat into the BEV grid, the simulated VLM's answer text parsed, the
// ego status), a pure-pursuit controller follows the plan at 10 Hz, and the episode is scored in
// the spirit of NAVSIM's PDM score. The same planner is also run open loop on the expert's drive
// of the same seed (log replay: L2 and collision against the expert's future at every keyframe),
// so the two views of one planner sit side by side.
//
//   vdt_closed_loop                                   the shipped policy on 20 held-out seeds
//   vdt_closed_loop --planner all --mlp ad_mlp.safetensors --count 200 --json
//   vdt_closed_loop --seed-begin 1000003 --count 1 --svg episode.svg
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/bev/camera.hpp>
#include <vdt/core/workspace.hpp>
#include <vdt/eval/box.hpp>
#include <vdt/eval/convention.hpp>
#include <vdt/eval/metrics.hpp>
#include <vdt/eval/report.hpp>
#include <vdt/planner/occupancy_cost.hpp>
#include <vdt/sim/closed_loop.hpp>
#include <vdt/sim/mix.hpp>
#include <vdt/sim/sensors.hpp>
#include <vdt/sim/vlm_answer.hpp>
#include <vdt/sim/world.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"
#include "scene_svg.hpp"
#include "sim_eval.hpp"
#include "sim_planners.hpp"

namespace {

namespace ev = vdt::eval;
namespace sim = vdt::sim;
namespace planner = vdt::planner;
namespace pl = vdt_examples::planners;
namespace svg = vdt_examples::svg;
using vdt::Span;
using vdt::Status;
using pl::kPath;
using pl::kT;

#ifndef VDT_MODELS_DIR
#define VDT_MODELS_DIR "models"
#endif
constexpr const char* kShippedWeights = VDT_MODELS_DIR "/sim_planner.safetensors";
constexpr const char* kShippedSigma = VDT_MODELS_DIR "/sim_planner.sigma_vlm.safetensors";

constexpr const char* kHelp =
    "usage: vdt_closed_loop [--planner NAME[,NAME...]] [--weights FILE [--name NAME]]... [--mlp FILE]\n"
    "           [--seed-begin S] [--count N] [--mix NAME] [--keyframes K] [--samples K]\n"
    "           [--sigma-vlm FILE [--residuals FILE]] [--noise-seed N] [--json] [--svg FILE]\n"
    "           [--trace FILE.npy]\n"
    "           [--plans FILE.npy] [--quiet]\n"
    "\n"
    "Lets planners drive the synthetic world in closed loop (docs/closed_loop.md). Per seed: the mix\n"
    "picks the scenario; at every 0.5 s keyframe the planner gets that keyframe's inputs (the 6\n"
    "cameras ray-cast and lift-splat into the (8, 50, 50) BEV grid with the map layers, the simulated\n"
    "VLM's answer text parsed by vlm::parse, the ego status and history) and plans 6 waypoints; a\n"
    "pure-pursuit controller with a PD speed loop follows the plan on a kinematic bicycle at 10 Hz\n"
    "(steering <= 0.55 rad, <= 0.6 rad/s, acceleration in [-6, 3] m/s^2); the agents advance; the\n"
    "episode ends after K keyframes, at a collision or when the ego box leaves the drivable area.\n"
    "Scores (NAVSIM's PDM score, v1, with the differences docs/closed_loop.md names):\n"
    "  PDMS = NC * DAC * (5 TTC + 5 EP + 2 C) / 12, averaged over episodes;\n"
    "  NC no at-fault collision (1, 0.5 for a static object, 0), DAC drivable area (every 10 Hz state's\n"
    "  ego box inside the lanes), TTC time-to-collision above 1 s, EP ego progress along the route\n"
    "  over the expert's in the same seed (clipped to 1), C comfort (nuPlan's bounds).\n"
    "The same planner also runs open loop on the expert's drive of the seed (every keyframe 0..K-1):\n"
    "L2 and collision against the expert's 3 s future (the sim's ST-P3 convention, exact boxes).\n"
    "\n"
    "Planners (--planner, comma-separated; default vdt):\n"
    "  vdt        the trained policy of each --weights (default: the shipped\n"
    "             models/sim_planner.safetensors), one row per file\n"
    "  vdt_k      the first --weights' K-sample plan (--samples K, default 8) re-noised from\n"
    "             --sigma-vlm's noise model (default the shipped models/sim_planner.sigma_vlm.safetensors),\n"
    "             the sample of least BEV occupancy cost chosen; --residuals FILE (vdt_ks_report\n"
    "             --residuals-out) for the bootstrap noise, as vdt_evaluate_planner\n"
    "  vlm        the VLM's proposal followed as is\n"
    "  cv         constant velocity along the current heading\n"
    "  ad_mlp     the ego-status MLP of --mlp FILE\n"
    "  expert     privileged: the expert's own 3 s future (reads the ground truth; the reference)\n"
    "  all        expert, vdt, vdt_k, vlm, cv, and ad_mlp when --mlp is given\n"
    "\n"
    "  --seed-begin S   first seed (default 1000000: held out, the training seeds are 0 .. 23,999)\n"
    "  --count N        episodes per planner (default 20)\n"
    "  --mix NAME       the scenario mix (default 'default'; docs/sim_world.md's names)\n"
    "  --keyframes K    planning steps per episode, 1..54 (default 20: 10 s)\n"
    "  --noise-seed N   the K-sample noise's seed (default 0)\n"
    "  --json           one JSON object (docs/closed_loop.md has its keys) instead of the tables\n"
    "  --svg FILE       the first planner's first episode: the road, the expert's path, every plan,\n"
    "                   the path driven and the agents\n"
    "  --trace FILE     every episode's 10 Hz states as float64 .npy [planners, episodes, 1 + 5 K, 8]\n"
    "                   (t, x, y, yaw, v, steer, accel, yaw_rate, world frame; NaN after the end)\n"
    "  --plans FILE     every plan followed as float64 .npy [planners, episodes, K, 7, 2]: the ego's\n"
    "                   position when it was made and the 6 waypoints, world frame (NaN after the end)\n"
    "  --quiet          no progress bar on standard error\n"
    "Time per stage is measured on one thread over the closed-loop episodes.\n";

int fail(const Status& st) {
  std::fprintf(stderr, "vdt_closed_loop: %s\n", st.message());
  return vdt_examples::kFailed;
}

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

enum class Kind { expert, vdt, vdt_k, vlm, cv, ad_mlp };
const char* kind_name(Kind k) {
  switch (k) {
    case Kind::expert: return "expert";
    case Kind::vdt: return "vdt";
    case Kind::vdt_k: return "vdt_k";
    case Kind::vlm: return "vlm";
    case Kind::cv: return "cv";
    case Kind::ad_mlp: return "ad_mlp";
  }
  return "?";
}
bool needs_bev(Kind k) { return k == Kind::vdt || k == Kind::vdt_k; }
bool needs_answer(Kind k) { return k == Kind::vdt || k == Kind::vdt_k || k == Kind::vlm; }

// The stages of one keyframe, timed over the closed-loop episodes.
enum Stage { kRender, kLiftSplat, kMap, kAnswer, kParse, kPlan, kControl, kStages };
constexpr const char* kStageNames[kStages] = {"render", "lift_splat", "map", "answer", "parse", "plan", "control"};

struct Options {
  std::string planners = "vdt", mlp, sigma_vlm = kShippedSigma, residuals, mix = "default", svg, trace, plans;
  std::vector<std::string> weights, names;
  std::uint64_t seed_begin = 1000000, count = 20, noise_seed = 0;
  int keyframes = 20, samples = 8;
  bool json = false, quiet = false;
};

// One row of the tables: a planner and what it measured.
struct Row {
  std::string name, file;
  Kind kind = Kind::vdt;
  pl::Planner* planner = nullptr;
  std::vector<sim::EpisodeScore> scores;
  std::vector<sim::Scenario> scenarios;
  std::vector<double> open_l2;  // per episode: the open-loop L2 Avg over its keyframes
  std::vector<ev::MetricAccumulator> open;  // the open-loop metrics over every keyframe
  double stage_seconds[kStages] = {};
  double episode_seconds = 0;
  std::uint64_t keyframes = 0;
  // |a(t + 0.1) - a(t)| summed where a new plan takes over (t a keyframe) and elsewhere, with
  // their counts: how much of the acceleration's change comes from re-planning.
  double step_replan = 0, step_within = 0;
  std::uint64_t n_replan = 0, n_within = 0;
};

// The per-keyframe inputs: cameras -> BEV grid (sim::Sensors: the training data's own path),
// the simulated VLM's answer text -> vlm::parse.
class Inputs {
 public:
  Status create() {
    const vdt::bev::GridSpec grid = vdt_examples::coarse_grid();
    const auto rig = sim::lss_rig(grid);
    sim::SensorOptions so;
    so.grid = grid;
    auto sensors = sim::Sensors::create(Span<const vdt::bev::Camera<double>>(rig.data(), rig.size()), so);
    if (!sensors.has_value()) return sensors.status();
    sensors_ = std::make_unique<sim::Sensors>(std::move(*sensors));
    logits_.resize(sensors_->depth_logits_size());
    features_.resize(sensors_->features_size());
    bev_.resize(sensors_->bev_size());
    ws_.resize(sensors_->workspace_size());
    text_.resize(sim::answer_text_capacity());
    using C = vdt::models::SimPlannerConfig;
    if (bev_.size() != C::bev_channels * C::bev_nx * C::bev_ny) {
      return Status(vdt::Errc::shape_mismatch, "the sensors' BEV grid has ", bev_.size(), " cells, the planner reads ",
                    C::bev_channels * C::bev_nx * C::bev_ny);
    }
    std::vector<std::string_view> names(sim::bev_channel_names, sim::bev_channel_names + sim::kBevChannels);
    channel_weights_.assign(sim::kBevChannels, 0.0f);
    return planner::default_channel_weights(Span<const std::string_view>(names.data(), names.size()),
                                            Span<float>(channel_weights_));
  }

  // The BEV grid of `f`.
  Status bev(const sim::Frame& f, double* seconds) {
    auto t0 = Clock::now();
    VDT_TRY(sensors_->render(f, Span<float>(logits_), Span<float>(features_)));
    seconds[kRender] += since(t0);
    t0 = Clock::now();
    vdt::Workspace<float> ws{Span<float>(ws_)};
    VDT_TRY(sensors_->lift_splat(Span<const float>(logits_), Span<const float>(features_), Span<float>(bev_), ws));
    seconds[kLiftSplat] += since(t0);
    t0 = Clock::now();
    VDT_TRY(sensors_->rasterise_map(f.road, Span<float>(bev_), ws));
    seconds[kMap] += since(t0);
    return {};
  }

  // The answer of `f` drawn from `seed`, parsed; a broken one gives the constant-velocity
  // proposal, advice (keep, straight) and no detections, as in training.
  Status answer(const sim::Frame& f, std::uint64_t seed, double* seconds) {
    auto t0 = Clock::now();
    VDT_TRY(sim::simulate_answer(f, vdt::bev::front_camera<double>(), sim::AnswerOptions{}, seed, *answer_,
                                 Span<char>(text_.data(), text_.size())));
    seconds[kAnswer] += since(t0);
    t0 = Clock::now();
    vdt::vlm::ParseOptions po;
    po.waypoints = kT;
    parsed_ = vdt::vlm::parse(std::string_view(text_.data(), answer_->text_size), *response_, po).is_ok();
    if (!parsed_) {
      *response_ = pl::Response{};
      response_->num_waypoints = kT;
      float cv[kPath];
      vdt_examples::constant_velocity(f.speed, Span<float>(cv, kPath));
      for (std::size_t j = 0; j < kT; ++j) response_->path[j] = {cv[2 * j], cv[2 * j + 1]};
    }
    for (std::size_t j = 0; j < kT; ++j) proposal_[2 * j] = response_->path[j].x, proposal_[2 * j + 1] = response_->path[j].y;
    seconds[kParse] += since(t0);
    return {};
  }

  pl::Scene scene() const {
    pl::Scene s;
    s.bev = Span<const float>(bev_);
    s.response = response_.get();
    s.proposal = Span<const float>(proposal_, kPath);
    s.grid = planner::OccupancyCost<float>::Grid{s.bev, sim::kBevChannels, 50, 50, {-50, 50, 2}, {-50, 50, 2}};
    return s;
  }
  const float* proposal() const { return proposal_; }
  Span<const float> channel_weights() const { return Span<const float>(channel_weights_); }
  bool parsed() const { return parsed_; }

 private:
  std::unique_ptr<sim::Sensors> sensors_;
  std::vector<float> logits_, features_, bev_, ws_, channel_weights_;
  std::vector<char> text_;
  std::unique_ptr<sim::SimulatedAnswer> answer_ = std::make_unique<sim::SimulatedAnswer>();
  std::unique_ptr<pl::Response> response_ = std::make_unique<pl::Response>();
  float proposal_[kPath] = {};
  bool parsed_ = false;
};

struct Context {
  const Options& o;
  Inputs inputs;
  std::unique_ptr<pl::AdMlp> mlp;
};

// Row r's plan for frame f (keyframe seed `seed`), as doubles in the frame's ego frame.
Status plan(Context& c, Row& r, const sim::Frame& f, std::uint64_t seed, double* seconds, double (&out)[kPath]) {
  float path[kPath];
  if (needs_bev(r.kind)) VDT_TRY(c.inputs.bev(f, seconds));
  if (needs_answer(r.kind)) VDT_TRY(c.inputs.answer(f, seed, seconds));
  const auto t0 = Clock::now();
  switch (r.kind) {
    case Kind::expert:  // in double, as the world holds it
      for (std::size_t j = 0; j < kT; ++j) out[2 * j] = f.future[j].x, out[2 * j + 1] = f.future[j].y;
      seconds[kPlan] += since(t0);
      return {};
    case Kind::cv: vdt_examples::constant_velocity(f.speed, Span<float>(path, kPath)); break;
    case Kind::vlm: std::copy(c.inputs.proposal(), c.inputs.proposal() + kPath, path); break;
    case Kind::ad_mlp: {
      float in[pl::AdMlp::kIn];
      pl::ad_mlp_input(f, in);
      VDT_TRY(c.mlp->forward(in, Span<float>(path, kPath)));
      break;
    }
    case Kind::vdt: VDT_TRY(r.planner->plan(c.inputs.scene(), Span<float>(path, kPath))); break;
    case Kind::vdt_k:
      VDT_TRY(r.planner->plan_k(c.inputs.scene(), static_cast<std::size_t>(c.o.samples), c.inputs.channel_weights(),
                                Span<float>(path, kPath)));
      break;
  }
  seconds[kPlan] += since(t0);
  for (std::size_t k = 0; k < kPath; ++k) out[k] = static_cast<double>(path[k]);  // the planners plan in float
  return {};
}

// The open-loop view of one episode: the expert drives; at each keyframe the planner plans from
// that keyframe's inputs and is measured against the expert's future. Returns the episode's mean
// L2 Avg (the convention's Avg per keyframe).
Status open_loop(Context& c, Row& r, const sim::WorldOptions& wo, double& l2_avg) {
  auto world = std::make_unique<sim::World>();
  sim::WorldOptions w = wo;
  w.episode_keyframes = c.o.keyframes + sim::kFutureSteps;
  VDT_TRY(sim::World::create(w, *world));
  double discard[kStages] = {}, sum = 0;
  std::array<ev::AgentBox<double>, sim::kMaxFutureBoxes> boxes;
  for (int k = 0; k < c.o.keyframes; ++k) {
    const sim::Frame& f = world->frame();
    double path[kPath], gt[kPath];
    VDT_TRY(plan(c, r, f, sim::keyframe_seed(wo.seed, f.keyframe), discard, path));
    for (std::size_t j = 0; j < kT; ++j) gt[2 * j] = f.future[j].x, gt[2 * j + 1] = f.future[j].y;
    const std::size_t n = sim::future_boxes(f, Span<ev::AgentBox<double>>(boxes.data(), boxes.size()));
    ev::SampleView<double> view;
    view.pred = Span<const double>(path, kPath);
    view.gt = Span<const double>(gt, kPath);
    view.valid = Span<const std::uint8_t>(f.future_valid.data(), f.future_valid.size());
    view.boxes = Span<const ev::AgentBox<double>>(boxes.data(), std::min(n, boxes.size()));
    ev::SampleResult res;
    VDT_TRY(r.open[0].evaluate(view, res));
    VDT_TRY(r.open[0].add(res));
    double s = 0;  // the ST-P3 Avg: the mean over 1, 2, 3 s of the mean L2 up to each
    for (int h = 1; h <= 3; ++h) {
      double m = 0;
      for (int t = 0; t < 2 * h; ++t) m += res.l2[static_cast<std::size_t>(t)];
      s += m / (2 * h);
    }
    sum += s / 3;
    VDT_TRY(world->step_expert());
  }
  l2_avg = sum / c.o.keyframes;
  return {};
}

// ---- output ---------------------------------------------------------------------------------------

struct Totals {
  double pdms = 0, nc = 0, dac = 0, ttc = 0, ep = 0, comfort = 0;
  std::uint64_t n = 0, collisions = 0, at_fault = 0, off_road = 0, completed = 0;
};
Totals totals(const Row& r, int scenario = -1) {
  Totals t;
  for (std::size_t i = 0; i < r.scores.size(); ++i) {
    if (scenario >= 0 && static_cast<int>(r.scenarios[i]) != scenario) continue;
    const sim::EpisodeScore& s = r.scores[i];
    t.pdms += s.pdms, t.nc += s.nc, t.dac += s.dac, t.ttc += s.ttc, t.ep += s.ep, t.comfort += s.comfort;
    ++t.n;
    t.collisions += s.collided, t.at_fault += s.at_fault, t.off_road += s.off_road;
    t.completed += s.end == sim::EpisodeEnd::completed;
  }
  if (t.n > 0) {
    const double n = static_cast<double>(t.n);
    t.pdms /= n, t.nc /= n, t.dac /= n, t.ttc /= n, t.ep /= n, t.comfort /= n;
  }
  return t;
}
// The standard error of the mean PDMS over episodes.
double pdms_stderr(const Row& r) {
  const std::size_t n = r.scores.size();
  if (n < 2) return NAN;
  double m = 0, q = 0;
  for (const auto& s : r.scores) m += s.pdms;
  m /= static_cast<double>(n);
  for (const auto& s : r.scores) q += (s.pdms - m) * (s.pdms - m);
  return std::sqrt(q / static_cast<double>(n - 1) / static_cast<double>(n));
}

std::string fixed(double v, int decimals) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

std::string tables(const Options& o, const std::string& command, const std::vector<Row>& rows) {
  std::string md;
  auto line = [&md](const std::string& s) { md += s + "\n"; };
  line("# vdt_closed_loop");
  line("");
  line("    " + command);
  line("");
  line(std::to_string(o.count) + " episodes per planner (seeds " + std::to_string(o.seed_begin) + " .. " +
       std::to_string(o.seed_begin + o.count - 1) + ", mix " + o.mix + "), " + std::to_string(o.keyframes) +
       " keyframes (" + fixed(o.keyframes * sim::kKeyframeDt, 1) + " s) each; pure pursuit + PD speed at 10 Hz.");
  line("");
  line("## Closed loop");
  line("");
  line("| Planner | PDMS | ± | NC | DAC | TTC | EP | C | collisions (at fault) | off road | completed |");
  line("|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|");
  for (const Row& r : rows) {
    const Totals t = totals(r);
    line("| " + r.name + " | " + fixed(t.pdms, 3) + " | " + fixed(pdms_stderr(r), 3) + " | " + fixed(t.nc, 3) + " | " +
         fixed(t.dac, 3) + " | " + fixed(t.ttc, 3) + " | " + fixed(t.ep, 3) + " | " + fixed(t.comfort, 3) + " | " +
         std::to_string(t.collisions) + " (" + std::to_string(t.at_fault) + ") | " + std::to_string(t.off_road) + " | " +
         std::to_string(t.completed) + "/" + std::to_string(t.n) + " |");
  }
  line("");
  line("PDMS by scenario (episodes in brackets):");
  line("");
  std::string head = "| Planner |", rule = "|:--|";
  for (std::size_t s = 0; s < sim::kNumScenarios; ++s) head += std::string(" ") + sim::scenario_names[s] + " |", rule += "--:|";
  line(head);
  line(rule);
  for (const Row& r : rows) {
    std::string l = "| " + r.name + " |";
    for (std::size_t s = 0; s < sim::kNumScenarios; ++s) {
      const Totals t = totals(r, static_cast<int>(s));
      l += t.n ? " " + fixed(t.pdms, 3) + " (" + std::to_string(t.n) + ") |" : " - |";
    }
    line(l);
  }
  line("");
  line("## Open loop, the same seeds (the expert drives; every keyframe 0.." + std::to_string(o.keyframes - 1) + ")");
  line("");
  line("| Planner | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |");
  line("|:--|--:|--:|--:|--:|--:|--:|--:|--:|");
  for (const Row& r : rows) {
    const ev::MetricTable t = r.open[0].table();
    line("| " + r.name + " | " + fixed(t.l2[0], 3) + " | " + fixed(t.l2[1], 3) + " | " + fixed(t.l2[2], 3) + " | " +
         fixed(t.l2_avg, 3) + " | " + fixed(100 * t.box_col[0], 2) + " | " + fixed(100 * t.box_col[1], 2) + " | " +
         fixed(100 * t.box_col[2], 2) + " | " + fixed(100 * t.box_col_avg, 2) + " |");
  }
  line("");
  line("## Speed (closed loop, one thread)");
  line("");
  std::string sh = "| Planner | episodes/s | ms/keyframe |", sr = "|:--|--:|--:|";
  for (const char* s : kStageNames) sh += std::string(" ") + s + " % |", sr += "--:|";
  line(sh);
  line(sr);
  for (const Row& r : rows) {
    double total = 0;
    for (double s : r.stage_seconds) total += s;
    std::string l = "| " + r.name + " | " + fixed(static_cast<double>(r.scores.size()) / r.episode_seconds, 2) + " | " +
                    fixed(1e3 * r.episode_seconds / static_cast<double>(r.keyframes), 3) + " |";
    for (double s : r.stage_seconds) l += " " + fixed(total > 0 ? 100 * s / total : 0, 1) + " |";
    line(l);
  }
  return md;
}

std::string json(const Options& o, const std::string& command, const std::vector<Row>& rows) {
  std::string js;
  vdt_examples::StringSink sink{&js};
  auto str = [&](std::string_view s) {
    js += '"';
    ev::detail::put_json_escaped(sink, s);
    js += '"';
  };
  auto num = [&](double v) { ev::detail::put_json_number(sink, v); };
  auto key = [&](const char* k, double v) {
    js += std::string(", \"") + k + "\": ";
    num(v);
  };
  js += "{\"program\": \"vdt_closed_loop\", \"command\": ";
  str(command);
  js += ", \"seed_begin\": " + std::to_string(o.seed_begin) + ", \"count\": " + std::to_string(o.count) +
        ", \"keyframes\": " + std::to_string(o.keyframes) + ", \"mix\": ";
  str(o.mix);
  js += ", \"planners\": [";
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const Row& r = rows[i];
    const Totals t = totals(r);
    js += i ? ", {\"name\": " : "{\"name\": ";
    str(r.name);
    js += ", \"kind\": ";
    str(kind_name(r.kind));
    js += ", \"file\": ";
    if (r.file.empty()) {
      js += "null";
    } else {
      str(r.file);
    }
    js += ", \"closed_loop\": {\"episodes\": " + std::to_string(t.n);
    key("pdms", t.pdms), key("pdms_stderr", pdms_stderr(r)), key("nc", t.nc), key("dac", t.dac), key("ttc", t.ttc);
    key("ep", t.ep), key("comfort", t.comfort);
    js += ", \"collisions\": " + std::to_string(t.collisions) + ", \"at_fault\": " + std::to_string(t.at_fault) +
          ", \"off_road\": " + std::to_string(t.off_road) + ", \"completed\": " + std::to_string(t.completed);
    key("accel_step_replan", r.n_replan ? r.step_replan / static_cast<double>(r.n_replan) : NAN);
    key("accel_step_within", r.n_within ? r.step_within / static_cast<double>(r.n_within) : NAN);
    js += ", \"pdms_by_scenario\": {";
    bool first = true;
    for (std::size_t s = 0; s < sim::kNumScenarios; ++s) {
      const Totals ts = totals(r, static_cast<int>(s));
      if (ts.n == 0) continue;
      js += first ? "" : ", ";
      first = false;
      str(sim::scenario_names[s]);
      js += ": ";
      num(ts.pdms);
    }
    js += "}}, \"open_loop\": {";
    const ev::MetricTable ot = r.open[0].table();
    js += "\"l2_m\": {\"1s\": ";
    num(ot.l2[0]);
    key("2s", ot.l2[1]), key("3s", ot.l2[2]), key("avg", ot.l2_avg);
    js += "}, \"collision_pct\": {\"1s\": ";
    num(100 * ot.box_col[0]);
    key("2s", 100 * ot.box_col[1]), key("3s", 100 * ot.box_col[2]), key("avg", 100 * ot.box_col_avg);
    js += "}}, \"speed\": {\"episodes_per_s\": ";
    num(static_cast<double>(r.scores.size()) / r.episode_seconds);
    key("ms_per_keyframe", 1e3 * r.episode_seconds / static_cast<double>(r.keyframes));
    for (int s = 0; s < kStages; ++s) {
      key((std::string(kStageNames[s]) + "_ms").c_str(), 1e3 * r.stage_seconds[s] / static_cast<double>(r.keyframes));
    }
    js += "}, \"episodes\": [";
    for (std::size_t e = 0; e < r.scores.size(); ++e) {
      const sim::EpisodeScore& s = r.scores[e];
      js += e ? ", {\"seed\": " : "{\"seed\": ";
      js += std::to_string(o.seed_begin + e) + ", \"scenario\": ";
      str(sim::scenario_name(r.scenarios[e]));
      key("pdms", s.pdms), key("nc", s.nc), key("dac", s.dac), key("ttc", s.ttc), key("ep", s.ep), key("comfort", s.comfort);
      js += ", \"end\": ";
      str(sim::episode_end_name(s.end));
      key("end_time", s.end_time), key("progress_m", s.progress), key("expert_progress_m", s.expert_progress);
      js += ", \"collision_agent\": " + std::to_string(s.collision_agent) + ", \"at_fault\": " + (s.at_fault ? "true" : "false");
      key("open_loop_l2_avg", r.open_l2[e]);
      const sim::ComfortMeasures& m = s.measures;
      js += ", \"comfort_measures\": {\"max_abs_jerk\": ";
      num(m.max_abs_jerk);
      key("max_abs_lat_accel", m.max_abs_lat_accel), key("min_lon_accel", m.min_lon_accel);
      key("max_lon_accel", m.max_lon_accel), key("max_abs_lon_jerk", m.max_abs_lon_jerk);
      key("max_abs_yaw_accel", m.max_abs_yaw_accel), key("max_abs_yaw_rate", m.max_abs_yaw_rate);
      js += "}";
      js += "}";
    }
    js += "]}";
  }
  js += "]}\n";
  return js;
}

// The first episode of a planner as an SVG, in the frame of its start pose (x forward up).
std::string picture(const sim::ClosedLoop& cl, const Row& r, const std::vector<sim::Frame>& frames,
                    std::uint64_t seed) {
  const sim::Pose2 origin = frames.front().ego_world;
  auto local = [&](double x, double y) { return sim::to_ego({x, y, 0}, origin); };
  // The window: every driven and expert point, 15 m around, at most 1000 px a side.
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  auto grow = [&](double x, double y) {
    const sim::Pose2 q = local(x, y);
    x0 = std::min(x0, q.x), x1 = std::max(x1, q.x), y0 = std::min(y0, q.y), y1 = std::max(y1, q.y);
  };
  for (const sim::EgoMotion& e : cl.states()) grow(e.x, e.y);
  for (const sim::Pose2& p : cl.expert_poses()) grow(p.x, p.y);
  svg::Page page;
  page.d.x_min = x0 - 15, page.d.x_max = x1 + 15, page.d.y_min = y0 - 15, page.d.y_max = y1 + 15;
  const double span = std::max(page.d.x_max - page.d.x_min, page.d.y_max - page.d.y_min);
  page.d.scale = std::min(8.0, 1000.0 / span);
  page.d.legend = 90;
  std::string doc;
  svg::Svg s(doc);
  const sim::EpisodeScore& sc = cl.score();
  char sub[300];
  std::snprintf(sub, sizeof sub, "PDMS %.3f: NC %.1f, DAC %.0f, TTC %.0f, EP %.3f (%.1f m of the expert's %.1f m), C %.0f; %s at %.1f s",
                sc.pdms, sc.nc, sc.dac, sc.ttc, sc.ep, sc.progress, sc.expert_progress, sc.comfort,
                sim::episode_end_name(sc.end), sc.end_time);
  svg::begin_page(s, page, "vdt_closed_loop: " + r.name + ", seed " + std::to_string(seed) + " (" +
                               std::string(sim::scenario_name(frames.front().scenario)) + ")",
                  sub);
  const sim::RoadMap road = sim::to_frame(cl.world().road_world(), origin);
  for (std::size_t i = 0; i < road.n_lanes; ++i) svg::draw_lane(s, page, road.lanes[i]);
  // The agents at each keyframe, faint, and at the last one, solid.
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const sim::Frame& f = frames[k];
    const bool last = k + 1 == frames.size();
    for (std::size_t j = 0; j < f.n_agents; ++j) {
      const sim::Agent& a = f.agents[j];
      const sim::Pose2 w = sim::to_world({a.x, a.y, a.yaw}, f.ego_world), q = sim::to_ego(w, origin);
      s.f("<polygon class=\"agent\" fill=\"%s\" fill-opacity=\"%.2f\" stroke=\"%s\" stroke-opacity=\"%.2f\"",
          svg::class_colour(a.cls), last ? 0.6 : 0.06, svg::class_colour(a.cls), last ? 1.0 : 0.15);
      svg::box_path(s, page, q.x, q.y, q.yaw, a.length, a.width);
      s.raw("/>\n");
    }
  }
  std::vector<double> xy;
  for (const sim::Pose2& p : cl.expert_poses()) {
    const sim::Pose2 q = local(p.x, p.y);
    xy.push_back(q.x), xy.push_back(q.y);
  }
  s.raw("<polyline class=\"expert\" fill=\"none\" stroke=\"#2ca02c\" stroke-width=\"2.5\" stroke-dasharray=\"8 5\"");
  svg::polyline(s, page, xy.data(), xy.size() / 2, 2);
  s.raw("/>\n");
  for (const sim::TrackedPlan& p : cl.plans()) {
    xy.clear();
    for (std::size_t j = 0; j < sim::kPlanPoints; ++j) {
      const sim::Pose2 q = local(p.x[j], p.y[j]);
      xy.push_back(q.x), xy.push_back(q.y);
    }
    s.raw("<polyline class=\"plan\" fill=\"none\" stroke=\"#ff7f0e\" stroke-opacity=\"0.7\" stroke-width=\"1.2\"");
    svg::polyline(s, page, xy.data(), xy.size() / 2, 2);
    s.raw("/>\n");
  }
  xy.clear();
  for (const sim::EgoMotion& e : cl.states()) {
    const sim::Pose2 q = local(e.x, e.y);
    xy.push_back(q.x), xy.push_back(q.y);
  }
  s.raw("<polyline class=\"driven\" fill=\"none\" stroke=\"#1f1f9f\" stroke-width=\"2.5\"");
  svg::polyline(s, page, xy.data(), xy.size() / 2, 2);
  s.raw("/>\n");
  const sim::EgoMotion& last = cl.states()[cl.states().size() - 1];
  const auto box = sim::ego_box(last);
  const sim::Pose2 q = local(box.x, box.y);
  s.raw("<polygon class=\"ego\" fill=\"#1f1f9f\" fill-opacity=\"0.5\" stroke=\"#1f1f9f\"");
  svg::box_path(s, page, q.x, q.y, sim::wrap_angle(box.yaw - origin.yaw), box.length, box.width);
  s.raw("/>\n");
  svg::close_map(s);
  const double ly = page.d.header + page.map_height() + 22;
  s.f("<text x=\"8\" y=\"%.1f\">", ly);
  s.text("blue: the path driven (10 Hz) and the ego at the end; orange: the plan of every keyframe; dashed green: the "
         "expert's drive of the same seed;");
  s.raw("</text>\n");
  s.f("<text x=\"8\" y=\"%.1f\">", ly + 18);
  s.text("agents: faint at every keyframe, solid at the last; x (forward at the start) points up.");
  s.raw("</text>\n</svg>\n");
  return doc;
}

int run(const Options& o, const std::string& command) {
  auto mix = sim::mix_by_name(o.mix);
  if (!mix.has_value()) return fail(Status(mix.status().code(), "--mix: ", mix.status().message()));
  Context c{o, Inputs{}, nullptr};
  if (Status s = c.inputs.create(); !s.is_ok()) return fail(s);

  // The rows, in the order asked.
  std::vector<std::string> asked;
  for (std::string_view rest = o.planners;;) {  // every comma separates two names, empty ones too
    const std::size_t comma = rest.find(',');
    asked.emplace_back(vdt_examples::trim(rest.substr(0, comma)));
    if (comma == std::string_view::npos) break;
    rest = rest.substr(comma + 1);
  }
  std::vector<std::string> kinds;
  for (const std::string& a : asked) {
    if (a == "all") {
      for (const char* k : {"expert", "vdt", "vdt_k", "vlm", "cv"}) kinds.emplace_back(k);
      if (!o.mlp.empty()) kinds.emplace_back("ad_mlp");
    } else if (a == "expert" || a == "vdt" || a == "vdt_k" || a == "vlm" || a == "cv" || a == "ad_mlp") {
      kinds.push_back(a);
    } else {
      return fail(Status(vdt::Errc::invalid_argument, "--planner: unknown planner '", vdt_examples::printable(a),
                         "' (expert, vdt, vdt_k, vlm, cv, ad_mlp or all)"));
    }
  }
  const std::vector<std::string> weights = o.weights.empty() ? std::vector<std::string>{kShippedWeights} : o.weights;
  std::vector<pl::LoadedPlanner> loaded;
  auto need_weights = [&]() -> Status {
    if (!loaded.empty()) return {};
    loaded.resize(weights.size());
    for (std::size_t w = 0; w < weights.size(); ++w) VDT_TRY(pl::load_planner(weights[w], loaded[w]));
    return {};
  };
  std::unique_ptr<pl::Safetensors<16>> mlp_file;
  planner::SigmaVlm sigma;
  std::unique_ptr<pl::Safetensors<8>> sigma_a, sigma_b;
  std::vector<Row> rows;
  auto add = [&](std::string name, Kind kind, std::string file, pl::Planner* p) {
    Row r;
    r.name = std::move(name), r.kind = kind, r.file = std::move(file), r.planner = p;
    rows.push_back(std::move(r));
  };
  for (const std::string& k : kinds) {
    if (k == "expert") add("Expert (privileged)", Kind::expert, "", nullptr);
    if (k == "cv") add("Constant velocity", Kind::cv, "", nullptr);
    if (k == "vlm") add("VLM proposal", Kind::vlm, "", nullptr);
    if (k == "ad_mlp") {
      if (o.mlp.empty()) return fail(Status(vdt::Errc::invalid_argument, "--planner ad_mlp needs --mlp FILE (the AD-MLP weights)"));
      if (!c.mlp) {
        c.mlp = std::make_unique<pl::AdMlp>();
        if (Status s = pl::load_mlp(o.mlp, mlp_file, *c.mlp); !s.is_ok()) return fail(s);
      }
      add("AD-MLP", Kind::ad_mlp, o.mlp, nullptr);
    }
    if (k == "vdt") {
      if (Status s = need_weights(); !s.is_ok()) return fail(s);
      for (std::size_t w = 0; w < weights.size(); ++w) {
        const std::string name = w < o.names.size() && !o.names[w].empty() ? o.names[w] : "VDT policy (" + pl::stem(weights[w]) + ")";
        add(name, Kind::vdt, weights[w], loaded[w].planner.get());
      }
    }
    if (k == "vdt_k") {
      if (Status s = need_weights(); !s.is_ok()) return fail(s);
      if (!sigma_a) {
        if (Status s = pl::read_sigma(o.sigma_vlm, o.residuals, sigma, sigma_a, sigma_b); !s.is_ok()) return fail(s);
        auto choice = planner::choose_noise(sigma);
        if (!choice.has_value()) return fail(choice.status());
        if (Status s = loaded[0].planner->fit_noise(*choice, sigma, o.noise_seed); !s.is_ok()) {
          return fail(Status(s.code(), "--sigma-vlm: ", s.message()));
        }
      }
      const std::string base = !o.names.empty() && !o.names[0].empty() ? o.names[0] : "VDT policy (" + pl::stem(weights[0]) + ")";
      add(base + " K=" + std::to_string(o.samples) + " (occupancy cost)", Kind::vdt_k, weights[0], loaded[0].planner.get());
    }
  }
  const ev::MetricConvention conv = vdt_examples::on_rear_axle(ev::stp3(), ev::CollisionMethod::exact);
  for (Row& r : rows) {
    auto acc = ev::MetricAccumulator::create(conv);
    if (!acc.has_value()) return fail(acc.status());
    r.open.push_back(*acc);
  }

  vdt_examples::Output trace;
  const std::size_t states = sim::kMaxClosedLoopStates < static_cast<std::size_t>(o.keyframes) * sim::kSubsteps + 1
                                 ? sim::kMaxClosedLoopStates
                                 : static_cast<std::size_t>(o.keyframes) * sim::kSubsteps + 1;
  if (!o.trace.empty()) {
    if (Status s = trace.open(o.trace); !s.is_ok()) return fail(s);
    vdt_examples::write_npy_header(trace.get(), "<f8", std::to_string(rows.size()) + ", " + std::to_string(o.count) + ", " +
                                                       std::to_string(states) + ", 8");
  }
  vdt_examples::Output plans_out;
  if (!o.plans.empty()) {
    if (Status s = plans_out.open(o.plans); !s.is_ok()) return fail(s);
    vdt_examples::write_npy_header(plans_out.get(), "<f8",
                                   std::to_string(rows.size()) + ", " + std::to_string(o.count) + ", " +
                                       std::to_string(o.keyframes) + ", " + std::to_string(sim::kPlanPoints) + ", 2");
  }
  std::vector<double> plans_row(static_cast<std::size_t>(o.keyframes) * sim::kPlanPoints * 2);
  std::string picture_doc;
  auto cl = std::make_unique<sim::ClosedLoop>();
  sim::ClosedLoopOptions clo;
  clo.keyframes = o.keyframes;
  vdt_examples::Progress progress("vdt_closed_loop", "episodes", rows.size() * o.count, o.quiet);
  std::uint64_t done = 0;
  std::vector<double> trace_row(states * 8);
  for (Row& r : rows) {
    for (std::uint64_t e = 0; e < o.count; ++e) {
      const std::uint64_t seed = o.seed_begin + e;
      sim::WorldOptions wo;
      wo.seed = seed;
      wo.scenario = sim::pick(*mix, seed);
      auto named = [&](const Status& s) {
        return Status(s.code(), r.name, ", seed ", seed, " (", sim::scenario_name(wo.scenario), "): ", s.message());
      };
      const auto t0 = Clock::now();
      if (Status s = sim::ClosedLoop::create(wo, clo, *cl); !s.is_ok()) return fail(named(s));
      std::vector<sim::Frame> frames;
      const bool draw = !o.svg.empty() && &r == &rows.front() && e == 0;
      while (!cl->done()) {
        const sim::Frame& f = cl->frame();
        if (draw) frames.push_back(f);
        double path[kPath];
        if (Status s = plan(c, r, f, sim::keyframe_seed(seed, f.keyframe), r.stage_seconds, path); !s.is_ok()) return fail(named(s));
        const auto tc = Clock::now();
        if (Status s = cl->step(Span<const double>(path, kPath)); !s.is_ok()) return fail(named(s));
        r.stage_seconds[kControl] += since(tc);
        ++r.keyframes;
      }
      r.episode_seconds += since(t0);
      r.scores.push_back(cl->score());
      {
        const Span<const sim::EgoMotion> st = cl->states();
        for (std::size_t i = 2; i < st.size(); ++i) {  // from the first driven period on
          const double d = std::fabs(st[i].accel - st[i - 1].accel);
          if ((i - 1) % sim::kSubsteps == 0) {
            r.step_replan += d, ++r.n_replan;
          } else {
            r.step_within += d, ++r.n_within;
          }
        }
      }
      r.scenarios.push_back(wo.scenario);
      if (draw) picture_doc = picture(*cl, r, frames, seed);
      if (!o.trace.empty()) {
        std::fill(trace_row.begin(), trace_row.end(), NAN);
        const Span<const sim::EgoMotion> st = cl->states();
        for (std::size_t i = 0; i < st.size() && i < states; ++i) {
          const sim::EgoMotion& m = st[i];
          const double v[8] = {m.t, m.x, m.y, m.yaw, m.v, m.steer, m.accel, m.yaw_rate};
          std::copy(v, v + 8, trace_row.begin() + static_cast<std::ptrdiff_t>(8 * i));
        }
        std::fwrite(trace_row.data(), sizeof(double), trace_row.size(), trace.get());
      }
      if (!o.plans.empty()) {
        std::fill(plans_row.begin(), plans_row.end(), NAN);
        const Span<const sim::TrackedPlan> ps = cl->plans();
        for (std::size_t k = 0; k < ps.size(); ++k) {
          for (std::size_t j = 0; j < sim::kPlanPoints; ++j) {
            plans_row[(k * sim::kPlanPoints + j) * 2] = ps[k].x[j];
            plans_row[(k * sim::kPlanPoints + j) * 2 + 1] = ps[k].y[j];
          }
        }
        std::fwrite(plans_row.data(), sizeof(double), plans_row.size(), plans_out.get());
      }
      double l2 = 0;
      if (Status s = open_loop(c, r, wo, l2); !s.is_ok()) return fail(named(Status(s.code(), "open loop: ", s.message())));
      r.open_l2.push_back(l2);
      progress.update(++done);
    }
  }
  if (Status s = trace.close(); !s.is_ok()) return fail(s);
  if (Status s = plans_out.close(); !s.is_ok()) return fail(s);
  if (!o.svg.empty()) {
    vdt_examples::Output out;
    Status st = out.open(o.svg);
    if (st.is_ok() && std::fwrite(picture_doc.data(), 1, picture_doc.size(), out.get()) != picture_doc.size()) {
      st = Status(vdt::Errc::io_error, "cannot write '", o.svg, "'");
    }
    if (const Status closed = out.close(); st.is_ok()) st = closed;
    if (!st.is_ok()) return fail(st);
  }
  const std::string text = o.json ? json(o, command, rows) : tables(o, command, rows);
  std::fwrite(text.data(), 1, text.size(), stdout);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  std::vector<char*> rest;
  if (const int rc = pl::take_weights("vdt_closed_loop", argc, argv, o.weights, o.names, rest); rc != vdt_examples::Cli::kGoOn) {
    return rc;
  }
  vdt_examples::Cli cli("vdt_closed_loop", kHelp);
  cli.text("--planner", o.planners);
  cli.text("--mlp", o.mlp);
  cli.text("--sigma-vlm", o.sigma_vlm);
  cli.text("--residuals", o.residuals);
  cli.text("--mix", o.mix);
  cli.integer("--seed-begin", o.seed_begin, 0, UINT64_MAX / 2);
  cli.integer("--count", o.count, 1, 1000000);
  cli.integer("--keyframes", o.keyframes, 1, sim::kMaxClosedLoopKeyframes);
  cli.integer("--samples", o.samples, 1, vdt::models::SimPlannerConfig::max_batch);
  cli.integer("--noise-seed", o.noise_seed, 0, UINT64_MAX);
  cli.flag("--json", o.json);
  cli.text("--svg", o.svg);
  cli.text("--trace", o.trace);
  cli.text("--plans", o.plans);
  cli.flag("--quiet", o.quiet);
  if (const int rc = cli.parse(static_cast<int>(rest.size()), rest.data()); rc != vdt_examples::Cli::kGoOn) return rc;
  for (const char* flag : {"--mlp", "--sigma-vlm", "--residuals", "--svg", "--trace", "--plans"}) {
    const std::string& v = std::strcmp(flag, "--mlp") == 0         ? o.mlp
                           : std::strcmp(flag, "--sigma-vlm") == 0 ? o.sigma_vlm
                           : std::strcmp(flag, "--residuals") == 0 ? o.residuals
                           : std::strcmp(flag, "--svg") == 0       ? o.svg
                           : std::strcmp(flag, "--trace") == 0     ? o.trace
                                                                   : o.plans;
    if (cli.given(flag) && v.empty()) return cli.fail("needs a path:", flag);
  }
  if (cli.given("--planner") && vdt_examples::trim(o.planners).empty()) return cli.fail("needs a planner name:", "--planner");
  std::string command = "vdt_closed_loop";
  for (int i = 1; i < argc; ++i) command += std::string(" ") + argv[i];
  return vdt_examples::finish("vdt_closed_loop", run(o, command));
}
