// vdt_sim_report: the measured properties of the synthetic benchmark (vdt::sim) over a seed range,
// as SIM.md's tables: the scenario counts, the L2 and collision of trivial planners under the
// ST-P3 and UniAD conventions (eval module), the paper's Table I normality report of the simulated
// VLM residuals (both tests), and the generation speed.
//
//   vdt_sim_report --seed-begin 0 --count 1000 --out SIM.md
//   vdt_sim_report --seed-begin 0 --count 20 --json
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <ctime>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/bev/camera.hpp>
#include <vdt/core/workspace.hpp>
#include <vdt/eval/box.hpp>
#include <vdt/eval/convention.hpp>
#include <vdt/eval/metrics.hpp>
#include <vdt/eval/occupancy.hpp>
#include <vdt/eval/report.hpp>
#include <vdt/sim/mix.hpp>
#include <vdt/sim/scene.hpp>
#include <vdt/sim/sensors.hpp>
#include <vdt/sim/vlm_answer.hpp>
#include <vdt/sim/world.hpp>
#include <vdt/stats/report.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"
#include "sim_eval.hpp"

namespace {

namespace sim = vdt::sim;
namespace ev = vdt::eval;

constexpr const char* kHelp =
    "usage: vdt_sim_report --seed-begin S --count N [--mix NAME] [--out SIM.md] [--json] [--no-bev]\n"
    "\n"
    "Measures the synthetic benchmark over the seeds S .. S+N-1, each seed's sample generated as\n"
    "vdt_synth generates it (the mix's scenario for the seed, the world stepped by its expert to\n"
    "the seed's sample keyframe, the simulated VLM answer rendered to text and parsed back), and\n"
    "writes markdown tables:\n"
    "  - the scenario counts (with the mean ego speed, agents, broken answers per scenario);\n"
    "  - open-loop L2 (m) and collision rate (%) at 1, 2, 3 s of three trivial planners under the\n"
    "    ST-P3 and UniAD conventions (eval::stp3(), eval::uniad()), with the raster method (each\n"
    "    reference's occupancy builder on the ground-truth future boxes) and the exact method\n"
    "    (oriented boxes): constant velocity (the ego speed along the current heading), the VLM\n"
    "    proposal (a broken answer falls back to constant velocity and is counted), and the ground\n"
    "    truth itself (L2 0; its collisions show what the GT-collision mask removes);\n"
    "  - the paper's Table I over the residuals proposal - ground truth of the parsed answers with\n"
    "    a full 3 s future: KS against a fitted normal (ddof 0) and Lilliefors (ddof 1), x and y,\n"
    "    at alpha 0.05, for growing prefixes of the seeds, and the residual spread per step;\n"
    "  - the generation speed on one thread: world, answer and BEV grid per scene, timed apart\n"
    "    from the evaluation.\n"
    "The waypoints are rear-axle positions (the sim's ego frame), so both conventions are used with\n"
    "path_origin rear_axle and the ego box centre 1.485793 m ahead (the sim's ego box; nuScenes'\n"
    "LiDAR is 0.985793 m ahead of the rear axle, the conventions' box 0.5 m ahead of the LiDAR).\n"
    "\n"
    "  --seed-begin S  the first seed\n"
    "  --count N       seeds to measure, 1 .. 10000000\n"
    "  --mix NAME      the scenario mix (default: default): all, straight, junction, lane_change, a\n"
    "                  scenario name, or 'name:w,name:w'\n"
    "  --out FILE      write the markdown there (default: standard output)\n"
    "  --json          the same numbers as one JSON object on standard output (the markdown then\n"
    "                  goes only to --out, when given)\n"
    "  --no-bev        skip the BEV grid (its time is then not measured)\n"
    "A progress bar goes to standard error.\n";

constexpr int kT = sim::kFutureSteps;
enum PlannerId { kConstantVelocity, kProposal, kGroundTruth, kPlanners };
constexpr const char* kPlannerLabels[kPlanners] = {"constant velocity", "VLM proposal", "ground truth"};

// One convention's three accumulators (one per planner) and its occupancy raster.
struct Evaluation {
  std::string title;  // "stp3, raster"
  ev::MetricConvention convention;
  std::vector<ev::MetricAccumulator> acc;
  std::vector<std::uint8_t> raster;
  std::int64_t gt_collision_samples = 0;  // samples whose GT box collides at some counted step
};

inline constexpr std::size_t kEvaluations = 4;  // stp3 and uniad, each raster and exact

struct ScenarioStats {
  std::int64_t count = 0, broken = 0, in_path = 0;
  std::array<std::int64_t, kEvaluations> gt_col{};  // samples whose GT path collides, per evaluation
  double speed = 0, agents = 0;
};

// Each stage is timed twice: wall time (steady_clock) and this thread's CPU time
// (CLOCK_THREAD_CPUTIME_ID), which a loaded machine inflates far less.
using Clock = std::chrono::steady_clock;
double thread_cpu_seconds() {
  timespec ts{};
  if (clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts) != 0) return NAN;
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}
struct Stopwatch {
  Clock::time_point wall = Clock::now();
  double cpu = thread_cpu_seconds();
};
struct Seconds {
  double wall = 0, cpu = 0;
  void add(const Stopwatch& since) {
    wall += std::chrono::duration<double>(Clock::now() - since.wall).count();
    cpu += thread_cpu_seconds() - since.cpu;
  }
};

struct Timing {
  Seconds world, answer, bev, eval;
};
Seconds generation(const Timing& t) {
  return Seconds{t.world.wall + t.answer.wall + t.bev.wall, t.world.cpu + t.answer.cpu + t.bev.cpu};
}

// The 1-minute load average (Linux /proc/loadavg), or a negative number when unknown.
double load_average() {
  std::FILE* f = std::fopen("/proc/loadavg", "r");
  double load = -1;
  if (f != nullptr) {
    if (std::fscanf(f, "%lf", &load) != 1) load = -1;
    std::fclose(f);
  }
  return load;
}

struct Options {
  std::uint64_t seed_begin = 0, count = 0;
  std::string mix = "default", out;
  bool json = false, no_bev = false;
};

std::string fixed(double v, int decimals) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}
std::string percent(std::int64_t part, std::int64_t whole, int decimals = 1) {
  return whole > 0 ? fixed(100.0 * static_cast<double>(part) / static_cast<double>(whole), decimals) : "n/a";
}

using vdt_examples::Progress;
using vdt_examples::StringSink;


// One seed's sample as vdt_synth makes it: the mix's scenario, the world at the seed's sample
// keyframe, the simulated answer and its text parsed back.
struct Generator {
  std::unique_ptr<sim::World> world = std::make_unique<sim::World>();
  std::unique_ptr<sim::SimulatedAnswer> answer = std::make_unique<sim::SimulatedAnswer>();
  std::unique_ptr<sim::AnswerResponse> parsed = std::make_unique<sim::AnswerResponse>();
  sim::AnswerOptions answer_options{};
  std::vector<char> text = std::vector<char>(sim::answer_text_capacity(answer_options));
  vdt::bev::Camera<double> front = vdt::bev::front_camera<double>();
  bool parsed_ok = false;
  std::string parse_error;

  vdt::Status world_at_sample(const sim::Mix& mix, std::uint64_t seed) {
    sim::WorldOptions wo;
    wo.scenario = sim::pick(mix, seed);
    wo.seed = seed;
    VDT_TRY(sim::World::create(wo, *world));
    const std::int32_t keyframe = sim::sample_keyframe(seed, wo.episode_keyframes);
    while (world->frame().keyframe < keyframe) VDT_TRY(world->step_expert());
    return {};
  }
  vdt::Status answer_and_parse() {
    const sim::Frame& f = world->frame();
    VDT_TRY(sim::simulate_answer(f, front, answer_options, f.seed, *answer, vdt::Span<char>(text.data(), text.size())));
    vdt::vlm::ParseOptions po;
    po.waypoints = sim::kFutureSteps;
    const vdt::Status st = vdt::vlm::parse(std::string_view(text.data(), answer->text_size), *parsed, po);
    parsed_ok = st.is_ok();
    parse_error = parsed_ok ? std::string() : std::string(st.message());
    return {};
  }
};

std::string command_line(int argc, char** argv) {
  std::string s = "vdt_sim_report";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const bool quote = a.empty() || a.find_first_of(" \t'\"$\\|&;<>*?()") != std::string::npos;
    s += quote ? " '" + a + "'" : " " + a;
  }
  return s;
}

struct Report {
  std::vector<Evaluation> evals;
  std::array<ScenarioStats, sim::kNumScenarios> scenarios{};
  std::int64_t broken = 0, corrupted_but_parsed = 0, intact_but_failed = 0, residual_paths = 0;
  std::array<std::int64_t, sim::kNumBreakages + 1> breakages{};
  vdt::stats::ResidualReport<kT> normality;
  std::vector<std::uint64_t> snapshot_seeds;
  Timing time;
  std::uint64_t bev_scenes = 0;
  double load_before = -1, load_after = -1;
};

vdt::Status evaluate_sample(const sim::Frame& f, const Generator& g, Report& r,
                             std::array<std::uint8_t, kEvaluations>& gt_collides) {
  std::array<ev::AgentBox<double>, sim::kMaxFutureBoxes> boxes;
  const std::size_t n_boxes = sim::future_boxes(f, vdt::Span<ev::AgentBox<double>>(boxes.data(), boxes.size()));
  const vdt::Span<const ev::AgentBox<double>> box_span(boxes.data(), n_boxes < boxes.size() ? n_boxes : boxes.size());
  double paths[kPlanners][2 * kT];
  vdt_examples::constant_velocity(f.speed, vdt::Span<double>(paths[kConstantVelocity], 2 * kT));
  for (int t = 0; t < kT; ++t) {
    const auto k = static_cast<std::size_t>(t);
    paths[kGroundTruth][2 * t] = f.future[k].x, paths[kGroundTruth][2 * t + 1] = f.future[k].y;
    if (g.parsed_ok) {
      paths[kProposal][2 * t] = static_cast<double>(g.parsed->path[k].x);
      paths[kProposal][2 * t + 1] = static_cast<double>(g.parsed->path[k].y);
    } else {  // a broken answer: the fallback planner
      paths[kProposal][2 * t] = paths[kConstantVelocity][2 * t], paths[kProposal][2 * t + 1] = 0;
    }
  }
  gt_collides = {};
  for (std::size_t e = 0; e < r.evals.size(); ++e) {
    Evaluation& v = r.evals[e];
    ev::SampleView<double> view;
    view.gt = vdt::Span<const double>(paths[kGroundTruth], 2 * kT);
    view.valid = vdt::Span<const std::uint8_t>(f.future_valid.data(), f.future_valid.size());
    if (v.convention.method == ev::CollisionMethod::raster) {
      const ev::OccupancyMap map{v.raster.data(), kT, v.convention.grid.size};
      VDT_TRY(ev::rasterize(box_span, v.convention.classes, v.convention.grid, ev::reference_raster_rule(v.convention), map));
      view.occupancy = map.view();
    } else {
      view.boxes = box_span;
    }
    for (int p = 0; p < kPlanners; ++p) {
      view.pred = vdt::Span<const double>(paths[p], 2 * kT);
      ev::SampleResult res;
      VDT_TRY(v.acc[static_cast<std::size_t>(p)].evaluate(view, res));
      VDT_TRY(v.acc[static_cast<std::size_t>(p)].add(res));
      if (p == kGroundTruth) {
        bool any = false;
        for (int t = 0; t < kT; ++t) any = any || (res.valid[static_cast<std::size_t>(t)] && res.gt_col[static_cast<std::size_t>(t)]);
        v.gt_collision_samples += any ? 1 : 0;
        gt_collides[e] = any ? 1 : 0;
      }
    }
  }
  return {};
}

}  // namespace

namespace {

vdt::Status measure(const Options& o, const sim::Mix& mix, Report& r) {
  for (const auto& [base, name] : {std::pair<ev::MetricConvention, const char*>{ev::stp3(), "stp3"},
                                   std::pair<ev::MetricConvention, const char*>{ev::uniad(), "uniad"}}) {
    (void)name;
    for (const ev::CollisionMethod m : {ev::CollisionMethod::raster, ev::CollisionMethod::exact}) {
      Evaluation v;
      v.convention = vdt_examples::on_rear_axle(base, m);  // see the help
      v.title = std::string(v.convention.name) + ", " + std::string(ev::to_string(m));
      for (int p = 0; p < kPlanners; ++p) {
        vdt::Expected<ev::MetricAccumulator> acc = ev::MetricAccumulator::create(v.convention);
        if (!acc.has_value()) return acc.status();
        v.acc.push_back(*acc);
      }
      if (m == ev::CollisionMethod::raster) v.raster.assign(static_cast<std::size_t>(kT) * v.convention.grid.cells(), 0);
      r.evals.push_back(std::move(v));
    }
  }
  if (r.evals.size() != kEvaluations) return vdt::Status(vdt::Errc::invalid_argument, "internal: evaluations");
  VDT_TRY(r.normality.status());

  Generator g;
  std::unique_ptr<sim::Sensors> sensors;
  std::vector<float> bev, scratch;
  if (!o.no_bev) {
    const vdt::bev::GridSpec grid{};
    const auto rig = sim::lss_rig(grid);
    vdt::Expected<sim::Sensors> s = sim::Sensors::create(vdt::Span<const vdt::bev::Camera<double>>(rig.data(), rig.size()));
    if (!s.has_value()) return vdt::Status(s.status().code(), "sensors: ", s.status().message());
    sensors = std::make_unique<sim::Sensors>(std::move(*s));
    bev.resize(sensors->bev_size());
    scratch.resize(sensors->workspace_size());
  }
  // Table I's rows are growing prefixes: a snapshot after each quarter of the seeds.
  std::uint64_t next_snapshot = 1;
  r.load_before = load_average();
  Progress progress("vdt_sim_report", "seeds", o.count);
  for (std::uint64_t i = 0; i < o.count; ++i) {
    const std::uint64_t seed = o.seed_begin + i;
    auto named = [seed](const vdt::Status& st, const char* what) {
      return vdt::Status(st.code(), "seed ", seed, ": ", what, ": ", st.message());
    };
    Stopwatch t0;
    if (const vdt::Status st = g.world_at_sample(mix, seed); !st.is_ok()) return named(st, "world");
    r.time.world.add(t0);
    t0 = Stopwatch();
    if (const vdt::Status st = g.answer_and_parse(); !st.is_ok()) return named(st, "simulated answer");
    r.time.answer.add(t0);
    const sim::Frame& f = g.world->frame();
    if (sensors) {
      t0 = Stopwatch();
      vdt::Workspace<float> ws(vdt::Span<float>(scratch.data(), scratch.size()));
      if (const vdt::Status st = sensors->bev(f, vdt::Span<float>(bev.data(), bev.size()), ws); !st.is_ok()) {
        return named(st, "BEV grid");
      }
      r.time.bev.add(t0);
      ++r.bev_scenes;
    }
    t0 = Stopwatch();
    std::array<std::uint8_t, kEvaluations> gt_collides{};
    if (const vdt::Status st = evaluate_sample(f, g, r, gt_collides); !st.is_ok()) return named(st, "evaluation");
    // The residuals of the parsed proposals with a full ground-truth future (Table I).
    bool full = true;
    for (int t = 0; t < kT; ++t) full = full && f.future_valid[static_cast<std::size_t>(t)] != 0;
    if (g.parsed_ok && full) {
      double vlm_path[2 * kT], gt_path[2 * kT];
      for (int t = 0; t < kT; ++t) {
        const auto k = static_cast<std::size_t>(t);
        vlm_path[2 * t] = static_cast<double>(g.parsed->path[k].x), vlm_path[2 * t + 1] = static_cast<double>(g.parsed->path[k].y);
        gt_path[2 * t] = f.future[k].x, gt_path[2 * t + 1] = f.future[k].y;
      }
      if (const vdt::Status st = r.normality.add_path(vdt::Span<const double>(vlm_path, 2 * kT),
                                                      vdt::Span<const double>(gt_path, 2 * kT));
          !st.is_ok()) {
        return named(st, "normality report");
      }
      ++r.residual_paths;
    }
    r.time.eval.add(t0);

    ScenarioStats& s = r.scenarios[static_cast<std::size_t>(f.scenario)];
    ++s.count;
    s.speed += f.speed;
    s.agents += static_cast<double>(f.n_agents);
    bool in_path = false;
    for (std::size_t a = 0; a < f.n_agents && a < sim::kMaxAgents; ++a) in_path = in_path || f.agents[a].in_ego_path;
    s.in_path += in_path ? 1 : 0;
    for (std::size_t e = 0; e < kEvaluations; ++e) s.gt_col[e] += gt_collides[e];
    if (!g.parsed_ok) {
      ++s.broken;
      ++r.broken;
    }
    ++r.breakages[static_cast<std::size_t>(g.answer->breakage)];
    if (g.parsed_ok && g.answer->broken) ++r.corrupted_but_parsed;
    if (!g.parsed_ok && !g.answer->broken) ++r.intact_but_failed;
    if (i + 1 == o.count * next_snapshot / 4 || i + 1 == o.count) {
      if (r.snapshot_seeds.empty() || r.snapshot_seeds.back() != i + 1) {
        r.normality.snapshot();
        r.snapshot_seeds.push_back(i + 1);
      }
      while (next_snapshot <= 4 && o.count * next_snapshot / 4 <= i + 1) ++next_snapshot;
    }
    progress.update(i + 1);
  }
  r.load_after = load_average();
  return {};
}

// ---- outputs ----------------------------------------------------------------------------------

std::string seconds_text(double s) { return fixed(s, 3); }

// "a / b, c / d": the samples whose GT path collides under each evaluation (measure()'s order).
std::string gt_text(const ScenarioStats& s) {
  return std::to_string(s.gt_col[0]) + " / " + std::to_string(s.gt_col[1]) + ", " + std::to_string(s.gt_col[2]) + " / " +
         std::to_string(s.gt_col[3]);
}

void write_markdown(std::string& md, const Options& o, const std::string& command, const Report& r) {
  auto line = [&md](const std::string& s) { md += s + "\n"; };
  const std::uint64_t n = o.count;
  const auto N = static_cast<std::int64_t>(n);
  char date[64];
  const std::time_t now = std::time(nullptr);
  std::strftime(date, sizeof date, "%Y-%m-%d %H:%M UTC", std::gmtime(&now));
  line("# SIM: measured properties of the synthetic benchmark");
  line("");
  line("Every table below was written by");
  line("");
  line("    " + command);
  line("");
  line(std::string("on ") + date + ", " + std::to_string(n) + " seeds (" + std::to_string(o.seed_begin) + " .. " +
       std::to_string(o.seed_begin + n - 1) + "), mix '" + o.mix + "'; program built " +
#if defined(__OPTIMIZE__)
       "optimised"
#else
       "without optimisation"
#endif
       + " by " +
#if defined(__clang__)
       "clang " + std::string(__clang_version__)
#elif defined(__GNUC__)
       "g++ " + std::string(__VERSION__)
#else
       "an unknown compiler"
#endif
       + ". Each seed's sample is the one vdt_synth exports: the mix picks the scenario, the world's expert "
         "drives to the seed's sample keyframe, and the simulated VLM answer is rendered to text and parsed back "
         "by vlm::parse. Everything but the timings is a function of the seeds.");
  line("");
  // Scenario counts.
  line("## Scenario counts");
  line("");
  line("| Scenario | Samples | Share (%) | Mean speed (m/s) | Mean agents | Agent in the ego's path (%) | "
       "GT path collides: stp3 raster / exact, uniad raster / exact (samples) | Broken answers |");
  line("|:--|--:|--:|--:|--:|--:|--:|--:|");
  ScenarioStats total;
  for (std::size_t k = 0; k < sim::kNumScenarios; ++k) {
    const ScenarioStats& s = r.scenarios[k];
    total.count += s.count, total.broken += s.broken, total.in_path += s.in_path;
    for (std::size_t e = 0; e < kEvaluations; ++e) total.gt_col[e] += s.gt_col[e];
    total.speed += s.speed, total.agents += s.agents;
    const double c = static_cast<double>(s.count);
    line("| " + std::string(sim::scenario_names[k]) + " | " + std::to_string(s.count) + " | " + percent(s.count, N) +
         " | " + (s.count ? fixed(s.speed / c, 2) : "n/a") + " | " + (s.count ? fixed(s.agents / c, 1) : "n/a") + " | " +
         percent(s.in_path, s.count) + " | " + gt_text(s) + " | " + std::to_string(s.broken) + " |");
  }
  const double tc = static_cast<double>(total.count);
  line("| **all** | " + std::to_string(total.count) + " | 100.0 | " + fixed(total.speed / tc, 2) + " | " +
       fixed(total.agents / tc, 1) + " | " + percent(total.in_path, total.count) + " | " + gt_text(total) +
       " | " + std::to_string(total.broken) + " |");
  line("");
  std::string kinds;
  for (std::size_t b = 1; b <= sim::kNumBreakages; ++b) {
    if (r.breakages[b] == 0) continue;
    kinds += (kinds.empty() ? "" : ", ") + std::string(sim::breakage_names[b]) + " " + std::to_string(r.breakages[b]);
  }
  line("Broken answers: " + std::to_string(r.broken) + " of " + std::to_string(n) + " (" + percent(r.broken, N, 2) +
       " %) did not parse" + (kinds.empty() ? "" : " (the simulator's corruptions: " + kinds + ")") + "; " +
       std::to_string(r.intact_but_failed) + " answers the simulator left intact failed to parse and " +
       std::to_string(r.corrupted_but_parsed) + " corrupted ones parsed.");
  line("");
  // Planners.
  line("## Trivial planners: open-loop L2 and collisions");
  line("");
  line("Three planners, evaluated by the eval module (eval::MetricAccumulator) on every sample:");
  line("");
  line("- **constant velocity**: the current ego speed along the current heading, x = v t, y = 0;");
  line("- **VLM proposal**: the path parsed back from the simulated answer's text; a broken answer (" +
       std::to_string(r.broken) + " here) falls back to constant velocity, so every sample counts;");
  line("- **ground truth**: the expert's own future. Its L2 is 0 by construction; its box collisions are what the "
       "conventions' mask_gt_collisions removes from every planner's rate (the 'ground-truth collision steps "
       "masked' count).");
  line("");
  line("The sim's waypoints are rear-axle positions, so each convention runs with path_origin rear_axle and the ego "
       "box (4.084 x 1.85 m) centred kEgoCenterX = 1.485793 m ahead of the waypoint, the sim's own ego box (the "
       "conventions' box sits 0.5 m ahead of nuScenes' LiDAR, itself 0.985793 m ahead of the rear axle); every other "
       "field is eval::stp3()'s or eval::uniad()'s, printed in full under the first table of each. raster: each "
       "reference's own occupancy builder on the ground-truth future boxes (sim::future_boxes, "
       "eval::reference_raster_rule); exact: the oriented ego box against the boxes.");
  for (std::size_t e = 0; e < r.evals.size(); ++e) {
    const Evaluation& v = r.evals[e];
    line("");
    line("### " + v.title);
    line("");
    ev::ReportRow rows[kPlanners];
    for (int p = 0; p < kPlanners; ++p) rows[p] = ev::ReportRow{kPlannerLabels[p], v.acc[static_cast<std::size_t>(p)].table(), {}};
    ev::MarkdownOptions mo;
    mo.convention_block = v.convention.method == ev::CollisionMethod::raster;  // the exact table differs only in the method
    (void)ev::write_markdown(vdt::Span<const ev::ReportRow>(rows, kPlanners), StringSink{&md}, mo);
    line("");
    line("The ground-truth path's box collides in " + std::to_string(v.gt_collision_samples) + " of " +
         std::to_string(rows[kGroundTruth].table.samples_counted) + " counted samples (" +
         percent(v.gt_collision_samples, rows[kGroundTruth].table.samples_counted) + " %) at some step." +
         (v.convention.method == ev::CollisionMethod::exact ? " Convention as in the raster table above, with method exact." : ""));
  }
  line("");
  // Normality.
  line("## Normality of the simulated residuals (the paper's Table I)");
  line("");
  line("The residual proposal - ground truth of each parsed answer with a full 3 s future (" +
       std::to_string(r.residual_paths) + " paths), tested per coordinate over its 6 waypoints with the paper's test "
       "(KS against a normal fitted to the same 6 values, ddof 0) and with Lilliefors (ddof 1, the correct test "
       "when the parameters are estimated), alpha = 0.05 (vdt::stats::ResidualReport). 'pass' = normality not "
       "rejected; a path passes when x and y both do. Rows are growing prefixes of the seeds, as Table I's.");
  line("");
  line("| Seeds | Paths | KS fitted: x (%) | y (%) | both (%) | Lilliefors: x (%) | y (%) | both (%) |");
  line("|--:|--:|--:|--:|--:|--:|--:|--:|");
  for (std::size_t k = 0; k < r.normality.rows(); ++k) {
    const vdt::stats::ReportRow& row = r.normality.row(k);
    const auto p = static_cast<std::int64_t>(row.paths);
    auto pc = [p](std::size_t v) { return percent(static_cast<std::int64_t>(v), p, 1); };
    line("| " + std::to_string(r.snapshot_seeds[k]) + " | " + std::to_string(row.paths) + " | " + pc(row.paper.pass_x) +
         " | " + pc(row.paper.pass_y) + " | " + pc(row.paper.pass_both) + " | " + pc(row.lilliefors.pass_x) + " | " +
         pc(row.lilliefors.pass_y) + " | " + pc(row.lilliefors.pass_both) + " |");
  }
  const vdt::stats::ReportRow& tot = r.normality.totals();
  line("");
  line("Untestable (all 6 residuals equal): x " + std::to_string(tot.untestable_x) + ", y " +
       std::to_string(tot.untestable_y) + ". The residual's mean and standard deviation per step (sigma_VLM's "
       "diagonal, m):");
  line("");
  line("| Step | t (s) | mean x | std x | mean y | std y |");
  line("|--:|--:|--:|--:|--:|--:|");
  const auto mean = r.normality.residual_mean();
  const auto cov = r.normality.residual_covariance();
  for (int t = 0; t < kT; ++t) {
    line("| " + std::to_string(t + 1) + " | " + fixed(0.5 * (t + 1), 1) + " | " + fixed(mean(2 * t), 3) + " | " +
         fixed(std::sqrt(cov(2 * t, 2 * t)), 3) + " | " + fixed(mean(2 * t + 1), 3) + " | " +
         fixed(std::sqrt(cov(2 * t + 1, 2 * t + 1)), 3) + " |");
  }
  line("");
  // Speed.
  line("## Generation speed");
  line("");
  line("One thread. Each stage of each seed is timed by the wall clock (steady_clock) and by the thread's CPU "
       "time (CLOCK_THREAD_CPUTIME_ID); on a busy machine the CPU time is the fairer measure. "
       "The evaluation (4 tables x 3 planners, the rasters, the normality tests) is timed apart from the "
       "generation. 1-minute load average: " + (r.load_before >= 0 ? fixed(r.load_before, 2) : std::string("unknown")) +
       " at the start, " + (r.load_after >= 0 ? fixed(r.load_after, 2) : std::string("unknown")) + " at the end.");
  line("");
  line("| Stage | CPU (s) | Per scene, CPU (ms) | Scenes per CPU second | Wall (s) | Scenes per wall second |");
  line("|:--|--:|--:|--:|--:|--:|");
  const double dn = static_cast<double>(n);
  auto row = [&](const char* name, const Seconds& t, double scenes) {
    line(std::string("| ") + name + " | " + seconds_text(t.cpu) + " | " + fixed(scenes > 0 ? 1e3 * t.cpu / scenes : NAN, 3) +
         " | " + fixed(t.cpu > 0 ? scenes / t.cpu : NAN, 0) + " | " + seconds_text(t.wall) + " | " +
         fixed(t.wall > 0 ? scenes / t.wall : NAN, 0) + " |");
  };
  row("world: create, expert to the sample keyframe", r.time.world, dn);
  row("VLM answer: simulate, render, parse", r.time.answer, dn);
  if (r.bev_scenes > 0) row("BEV grid: 6-camera ray cast, lift-splat, map", r.time.bev, static_cast<double>(r.bev_scenes));
  row(r.bev_scenes > 0 ? "**generation** (the three)" : "**generation** (world and answer; BEV skipped)",
      generation(r.time), dn);
  row("evaluation (not generation)", r.time.eval, dn);
}

void write_json(std::string& js, const Options& o, const std::string& command, const Report& r) {
  StringSink sink{&js};
  auto str = [&js, &sink](std::string_view s) {
    js += '"';
    vdt::eval::detail::put_json_escaped(sink, s);
    js += '"';
  };
  auto num = [&sink](double v) { vdt::eval::detail::put_json_number(sink, v); };
  js += "{\"command\": ";
  str(command);
  js += ", \"seed_begin\": " + std::to_string(o.seed_begin) + ", \"count\": " + std::to_string(o.count) + ", \"mix\": ";
  str(o.mix);
  js += ", \"scenarios\": {";
  for (std::size_t k = 0; k < sim::kNumScenarios; ++k) {
    const ScenarioStats& s = r.scenarios[k];
    if (k) js += ", ";
    str(sim::scenario_names[k]);
    js += ": {\"count\": " + std::to_string(s.count) + ", \"broken\": " + std::to_string(s.broken) +
          ", \"agent_in_path\": " + std::to_string(s.in_path) + ", \"gt_collides\": [" + std::to_string(s.gt_col[0]) +
          ", " + std::to_string(s.gt_col[1]) + ", " + std::to_string(s.gt_col[2]) + ", " + std::to_string(s.gt_col[3]) +
          "], \"mean_speed\": ";
    num(s.count ? s.speed / static_cast<double>(s.count) : NAN);
    js += "}";
  }
  js += "}, \"broken_answers\": " + std::to_string(r.broken) + ", \"corrupted_but_parsed\": " +
        std::to_string(r.corrupted_but_parsed) + ", \"intact_but_failed\": " + std::to_string(r.intact_but_failed) +
        ", \"metrics\": [";
  for (std::size_t e = 0; e < r.evals.size(); ++e) {
    const Evaluation& v = r.evals[e];
    if (e) js += ", ";
    js += "{\"title\": ";
    str(v.title);
    js += ", \"gt_collision_samples\": " + std::to_string(v.gt_collision_samples) + ", \"report\": ";
    ev::ReportRow rows[kPlanners];
    for (int p = 0; p < kPlanners; ++p) rows[p] = ev::ReportRow{kPlannerLabels[p], v.acc[static_cast<std::size_t>(p)].table(), {}};
    std::string one;
    (void)ev::write_json(vdt::Span<const ev::ReportRow>(rows, kPlanners), StringSink{&one});
    while (!one.empty() && one.back() == '\n') one.pop_back();
    js += one + "}";
  }
  js += "], \"normality\": {\"paths\": " + std::to_string(r.residual_paths) + ", \"alpha\": 0.05, \"rows\": [";
  for (std::size_t k = 0; k < r.normality.rows(); ++k) {
    const vdt::stats::ReportRow& row = r.normality.row(k);
    if (k) js += ", ";
    js += "{\"seeds\": " + std::to_string(r.snapshot_seeds[k]) + ", \"paths\": " + std::to_string(row.paths) +
          ", \"untestable_x\": " + std::to_string(row.untestable_x) + ", \"untestable_y\": " + std::to_string(row.untestable_y) +
          ", \"paper\": {\"pass_x\": " + std::to_string(row.paper.pass_x) + ", \"pass_y\": " + std::to_string(row.paper.pass_y) +
          ", \"pass_both\": " + std::to_string(row.paper.pass_both) + "}, \"lilliefors\": {\"pass_x\": " +
          std::to_string(row.lilliefors.pass_x) + ", \"pass_y\": " + std::to_string(row.lilliefors.pass_y) +
          ", \"pass_both\": " + std::to_string(row.lilliefors.pass_both) + "}}";
  }
  auto seconds = [&](const char* key, const Seconds& t, bool present) {
    js += std::string(", \"") + key + "\": ";
    if (!present) {
      js += "null";
      return;
    }
    js += "{\"cpu\": ";
    num(t.cpu);
    js += ", \"wall\": ";
    num(t.wall);
    js += "}";
  };
  js += "]}, \"seconds\": {\"scenes\": " + std::to_string(o.count);
  seconds("world", r.time.world, true);
  seconds("answer", r.time.answer, true);
  seconds("bev", r.time.bev, r.bev_scenes > 0);
  seconds("generation", generation(r.time), true);
  seconds("evaluation", r.time.eval, true);
  js += ", \"scenes_per_cpu_second\": ";
  num(static_cast<double>(o.count) / generation(r.time).cpu);
  js += "}}\n";
}

int run(const Options& o, const std::string& command) {
  auto fail = [](const vdt::Status& st) {
    std::fprintf(stderr, "vdt_sim_report: %s\n", st.message());
    return vdt_examples::kFailed;
  };
  vdt::Expected<sim::Mix> mix = sim::mix_by_name(o.mix);
  if (!mix.has_value()) return fail(vdt::Status(mix.status().code(), "--mix: ", mix.status().message()));
  // Open --out first: an unwritable path fails before the work.
  vdt_examples::Output out;
  if (!o.out.empty()) {
    if (const vdt::Status st = out.open(o.out); !st.is_ok()) return fail(st);
  }
  auto report = std::make_unique<Report>();
  if (const vdt::Status st = measure(o, *mix, *report); !st.is_ok()) return fail(st);
  std::string md;
  write_markdown(md, o, command, *report);
  if (!o.out.empty()) {
    vdt::Status st;
    if (std::fwrite(md.data(), 1, md.size(), out.get()) != md.size()) st = vdt::Status(vdt::Errc::io_error, "cannot write '", o.out, "'");
    if (const vdt::Status closed = out.close(); st.is_ok()) st = closed;
    if (!st.is_ok()) return fail(st);
  }
  if (o.json) {
    std::string js;
    write_json(js, o, command, *report);
    std::fwrite(js.data(), 1, js.size(), stdout);
  } else if (o.out.empty()) {
    std::fwrite(md.data(), 1, md.size(), stdout);
  }
  return 0;
}

int parse(int argc, char** argv, Options& o) {
  vdt_examples::Cli cli("vdt_sim_report", kHelp);
  cli.integer("--seed-begin", o.seed_begin, 0, UINT64_MAX);
  cli.integer("--count", o.count, 1, 10000000);
  cli.text("--mix", o.mix);
  cli.text("--out", o.out);
  cli.flag("--json", o.json);
  cli.flag("--no-bev", o.no_bev);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!cli.given("--seed-begin")) return cli.fail("--seed-begin is required, as in", "--seed-begin 0");
  if (!cli.given("--count")) return cli.fail("--count is required, as in", "--count 1000");
  if (cli.given("--out") && o.out.empty()) return cli.fail("--out needs a path, not", "");
  if (o.seed_begin + (o.count - 1) < o.seed_begin) return cli.fail("--seed-begin + --count overflows the 64-bit seeds:", "--count");
  return vdt_examples::Cli::kGoOn;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  if (const int rc = parse(argc, argv, o); rc != vdt_examples::Cli::kGoOn) return rc;
  return vdt_examples::finish("vdt_sim_report", run(o, command_line(argc, argv)));
}
