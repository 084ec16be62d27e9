// vdt_demo: the quick-start program (the README's first command). The whole VDT-Auto pipeline
// (paper §III-A) on one scene of the synthetic benchmark, with the shipped planner's weights
// compiled in (models/sim_planner_weights.hpp):
//
//   sim::World (a seeded scene, the expert driven to the keyframe)
//     -> sim::Sensors::render: the 6 nuScenes cameras ray-cast to depth logits and features
//     -> planner::Pipeline::lift_splat: the (8, 50, 50) BEV grid (2 m cells), plus the map layers
//        rasterised as vdt_synth's training data has them (sim::Sensors::rasterise_map)
//     -> sim::simulate_answer: the simulated VLM's answer as text (detections, advice, path)
//     -> planner::Pipeline::parse (vlm::parse) -> planner::Pipeline::plan (the policy's ODE from
//        the VLM's path proposal)
//
// Prints the scene, the answer text, the plan next to the ground truth and the proposal, L2 and
// collision (the sim's adaptation of the ST-P3 convention), the time per stage; writes an SVG.
//
//   vdt_demo                      the built-in scene, demo.svg
//   vdt_demo --seed 7 --svg s.svg the sample vdt_synth writes for seed 7
//   vdt_demo --write-inputs DIR   also the policy's inputs: DIR/bev.npy, DIR/answer.txt and
//                                 DIR/sample_scene.h (examples/firmware's compiled-in scene)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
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
#include <vdt/io/bind.hpp>
#include <vdt/io/file.hpp>
#include <vdt/io/npy.hpp>
#include <vdt/planner/pipeline.hpp>
#include <vdt/sim/mix.hpp>
#include <vdt/sim/scene.hpp>
#include <vdt/sim/sensors.hpp>
#include <vdt/sim/vlm_answer.hpp>
#include <vdt/sim/world.hpp>

#include "cli.hpp"
#include "scene_svg.hpp"
#include "sim_eval.hpp"
#include "sim_planner.hpp"
#include "sim_planner_weights.hpp"

namespace {

namespace sim = vdt::sim;
namespace ev = vdt::eval;
namespace svg = vdt_examples::svg;
using vdt::Span;
using vdt::Status;

using Config = vdt::models::SimPlannerConfig;
using Policy = vdt::planner::Policy<Config>;
using Pipeline = vdt::planner::Pipeline<Config>;
constexpr int kN = Config::waypoints;
constexpr double kChartHeight = 190;  // px: the x(t) and y(t) charts under the map
constexpr float kMassFloor = 1e-6f;  // BEV mass below this is no ray's worth (see Demo::print)
static_assert(kN == sim::kFutureSteps, "the planner plans the sim's 6 future steps");

// The built-in scene: a held-out seed (not among the training seeds 0 .. 23,999) whose default
// mix picks lane_change_left: the ego at 12.6 m/s on a two-lane road, a slower car in the next
// lane 16 m ahead, a VLM proposal that drifts sideways (0.73 m mean L2), which the shipped policy
// pulls back onto the ground truth (0.47 m). Chosen among held-out seeds 1000160 .. 1000199 as one
// where the plan improves on the proposal about as much as it does on average (RESULTS.md); on
// others it loses (seed 1000167, braking for a stopped car: 0.70 m against 0.40 m).
constexpr std::uint64_t kDefaultSeed = 1000174;

constexpr const char* kHelp =
    "usage: vdt_demo [--seed N] [--scenario NAME] [--keyframe K] [--svg FILE] [--quick]\n"
    "\n"
    "Runs the whole VDT-Auto pipeline on one scene of the synthetic benchmark (docs/sim.md) with\n"
    "the shipped planner sim_planner (models/MODEL_CARD.md), whose weights are compiled in:\n"
    "  1. the scene: sim::World, the expert driven to the keyframe (the ground truth is its\n"
    "     next 3 s);\n"
    "  2. ray cast: the 6 nuScenes cameras at LSS's 4 x 11 feature pixels, 21 depth bins (4 .. 44 m)\n"
    "     -> depth logits and 8 semantic features per pixel;\n"
    "  3. lift-splat (planner::Pipeline): the (8, 50, 50) BEV grid, 2 m cells, 100 m x 100 m\n"
    "     around the ego; the map layers (road, off_road, lane_line) drawn in as the training data\n"
    "     has them;\n"
    "  4. VLM text: the simulated fine-tuned VLM's answer (detections, advice, a 6-waypoint path\n"
    "     proposal) as JSON text;\n"
    "  5. parse: vlm::parse reads the text back into a Response;\n"
    "  6. policy: the diffusion policy denoises the VLM's proposal, conditioned on the BEV grid and\n"
    "     the answer's advice and detections (the model's fixed steps, deterministic).\n"
    "Prints the scene, the answer, the plan next to the ground truth and the proposal (metres, ego\n"
    "frame: x forward, y left, rear axle origin), L2 per step and averaged, collision (the sim's\n"
    "ST-P3 convention: the raster box check and the exact oriented-box check), and the time of each\n"
    "stage. Writes an SVG of the bird's-eye view with the paths and the denoising steps.\n"
    "\n"
    "  --seed N          the scene's seed (default 1000174, a held-out seed); without --scenario\n"
    "                    the default mix picks the scenario, as vdt_synth does\n"
    "  --scenario NAME   this scenario instead: cruise, curve, accelerate, brake_for_obstacle,\n"
    "                    junction_stop, turn_left, turn_right, lane_change_left, lane_change_right\n"
    "  --keyframe K      the keyframe (default: the seed's sample keyframe, the one vdt_synth\n"
    "                    exports; at most 14, so the 3 s ground truth lies inside the episode)\n"
    "  --svg FILE        where to write the picture (default demo.svg)\n"
    "  --quick           time each stage over 3 runs instead of 20 (the test suite's run)\n"
    "  --write-inputs DIR  also write what the policy read: DIR/bev.npy (the grid), DIR/answer.txt\n"
    "                    and DIR/sample_scene.h, the scene as the C arrays examples/firmware compiles in\n";

struct Options {
  std::uint64_t seed = kDefaultSeed;
  std::string scenario, svg = "demo.svg", write_inputs;
  int keyframe = -1;
  bool quick = false;
};

using Clock = std::chrono::steady_clock;

// A stage's times: the first (cold) run and the median over the repetitions, milliseconds.
struct Stage {
  const char* name;
  const char* what;
  double first_ms = 0, median_ms = 0;
};

// Runs f (returning Status) `reps` times after the first run, which produces the result.
template <class F>
Status timed(Stage& stage, int reps, F&& f) {
  auto t0 = Clock::now();
  VDT_TRY(f());
  stage.first_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  std::vector<double> ms;
  for (int r = 0; r < reps; ++r) {
    t0 = Clock::now();
    VDT_TRY(f());
    ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  stage.median_ms = ms.empty() ? stage.first_ms : ms[ms.size() / 2];
  return {};
}

Status named(const Status& s, const char* what) {
  if (s.is_ok()) return s;
  return Status(s.code(), what, ": ", std::string_view(s.message(), s.message_size()));
}

// One path's evaluation: per-step L2 and collision flags under both collision methods.
struct Scores {
  double l2[kN] = {};
  double l2_mean = 0;                          // over the 6 steps
  double stp3_l2[3] = {}, stp3_l2_avg = 0;     // ST-P3: mean up to 1, 2, 3 s, and their mean
  std::uint8_t raster_col[kN] = {}, exact_col[kN] = {}, gt_raster_col[kN] = {}, gt_exact_col[kN] = {};
};

class Demo {
 public:
  explicit Demo(const Options& o) : o_(o) {}
  Status run();

 private:
  Status bind_policy();
  Status make_scene();
  Status make_stages();
  Status evaluate(const double* path, Scores& out) const;
  Status write_inputs() const;
  void print() const;
  std::string picture() const;

  const Options& o_;
  std::unique_ptr<Policy> policy_ = std::make_unique<Policy>();
  double sigma_start_ = 0;
  std::unique_ptr<sim::World> world_ = std::make_unique<sim::World>();
  const sim::Frame* frame_ = nullptr;
  vdt::bev::GridSpec grid_{};
  std::unique_ptr<sim::Sensors> sensors_;
  std::unique_ptr<Pipeline> pipeline_;
  std::vector<float> logits_, features_, bev_, bev_ref_, sensors_ws_, pipeline_ws_, trajectory_;
  std::vector<char> text_;
  std::unique_ptr<sim::SimulatedAnswer> answer_ = std::make_unique<sim::SimulatedAnswer>();
  std::unique_ptr<Policy::Response> response_ = std::make_unique<Policy::Response>();
  bool parsed_ = false;
  std::string parse_error_;
  float plan_[2 * kN] = {};
  double gt_[2 * kN] = {}, proposal_[2 * kN] = {}, planned_[2 * kN] = {};
  Scores plan_scores_, proposal_scores_;
  float bev_diff_ = 0;
  std::size_t trajectory_rows_ = 0;
  Stage stages_[6] = {{"ray cast", "6 cameras x 4 x 11 pixels, 21 depth bins: sim::Sensors::render"},
                      {"lift-splat", "depth softmax + splat into (8, 50, 50): planner::Pipeline::lift_splat"},
                      {"map layers", "road, off_road, lane_line drawn in: sim::Sensors::rasterise_map"},
                      {"VLM text", "the simulated answer rendered to JSON: sim::simulate_answer"},
                      {"parse", "the text into a vlm::Response: planner::Pipeline::parse"},
                      {"policy", "BFC, context encoder, the denoising steps: planner::Pipeline::plan"}};
  double bind_ms_ = 0;
};

Status Demo::bind_policy() {
  const auto t0 = Clock::now();
  const vdt::io::Archive& archive = vdt::models::sim_planner_weights::archive;
  vdt::io::BindReport<> report;
  VDT_TRY(named(vdt::io::bind(*policy_, archive, vdt::models::kPolicyPrefix, report), "binding the compiled-in weights"));
  const vdt::io::TensorInfo* sigma = archive.find(vdt::models::kSigmaStartTensor);
  if (sigma == nullptr || sigma->numel() != 1) {
    return Status(vdt::Errc::invalid_argument, "the compiled-in weights have no one-value tensor ",
                  vdt::models::kSigmaStartTensor);
  }
  VDT_TRY(named(sigma->copy_to(&sigma_start_, 1), vdt::models::kSigmaStartTensor));
  vdt::planner::PolicyOptions po;
  po.sigma_start = sigma_start_;  // everything else default, as the model was trained (models/MODEL_CARD.md)
  VDT_TRY(named(policy_->prepare(po), "preparing the policy"));
  bind_ms_ = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return {};
}

Status Demo::make_scene() {
  sim::WorldOptions wo;
  wo.seed = o_.seed;
  if (!o_.scenario.empty()) {
    const vdt::Expected<sim::Scenario> named_scenario = sim::scenario_by_name(o_.scenario);
    if (!named_scenario.has_value()) return named(named_scenario.status(), "--scenario");
    wo.scenario = *named_scenario;
  } else {
    const vdt::Expected<sim::Mix> mix = sim::mix_by_name("default");
    if (!mix.has_value()) return named(mix.status(), "the default mix");
    wo.scenario = sim::pick(*mix, o_.seed);
  }
  const int keyframe = o_.keyframe >= 0 ? o_.keyframe : sim::sample_keyframe(o_.seed, wo.episode_keyframes);
  const int last = wo.episode_keyframes - sim::kFutureSteps;
  if (keyframe > last) {
    return Status(vdt::Errc::out_of_range, "--keyframe ", keyframe, " is past the episode: ", wo.episode_keyframes,
                  " keyframes, the last with a full 3 s future is ", last);
  }
  VDT_TRY(named(sim::World::create(wo, *world_), "world"));
  while (world_->frame().keyframe < keyframe) VDT_TRY(named(world_->step_expert(), "world step"));
  frame_ = &world_->frame();
  for (int t = 0; t < kN; ++t) {
    const auto k = static_cast<std::size_t>(t);
    gt_[2 * t] = frame_->future[k].x, gt_[2 * t + 1] = frame_->future[k].y;
  }
  return {};
}

// The stages, each run once for its result and then `reps` times for its time.
Status Demo::make_stages() {
  grid_ = vdt_examples::coarse_grid();
  const auto rig = sim::lss_rig(grid_);
  sim::SensorOptions so;
  so.grid = grid_;
  vdt::Expected<sim::Sensors> sensors = sim::Sensors::create(Span<const vdt::bev::Camera<double>>(rig.data(), rig.size()), so);
  if (!sensors.has_value()) return named(sensors.status(), "sensors");
  sensors_ = std::make_unique<sim::Sensors>(std::move(*sensors));
  // The pipeline computes the rig's geometry in the policy's float; the cameras are the same.
  Pipeline::Camera cams[6];
  for (std::size_t i = 0; i < rig.size(); ++i) {
    cams[i].rot = rig[i].rot.cast<float>();
    cams[i].trans = rig[i].trans.cast<float>();
    cams[i].intrins = rig[i].intrins.cast<float>();
    cams[i].post_rot = rig[i].post_rot.cast<float>();
    cams[i].post_tran = rig[i].post_tran.cast<float>();
  }
  vdt::Expected<Pipeline> pipeline = Pipeline::create(*policy_, grid_, Span<const Pipeline::Camera>(cams, rig.size()));
  if (!pipeline.has_value()) return pipeline.status();
  pipeline_ = std::make_unique<Pipeline>(std::move(*pipeline));

  logits_.resize(sensors_->depth_logits_size());
  features_.resize(sensors_->features_size());
  bev_.resize(Pipeline::grid_size);
  bev_ref_.resize(sensors_->bev_size());
  sensors_ws_.resize(sensors_->workspace_size());
  pipeline_ws_.resize(pipeline_->workspace_size());
  text_.resize(sim::answer_text_capacity());
  trajectory_.assign(Policy::trajectory_size(), std::numeric_limits<float>::quiet_NaN());
  const int reps = o_.quick ? 3 : 20;
  const sim::Frame& f = *frame_;

  VDT_TRY(timed(stages_[0], reps, [&] {
    return sensors_->render(f, Span<float>(logits_.data(), logits_.size()), Span<float>(features_.data(), features_.size()));
  }));
  VDT_TRY(timed(stages_[1], reps, [&] {
    vdt::Workspace<float> ws(Span<float>(pipeline_ws_.data(), pipeline_ws_.size()));
    return pipeline_->lift_splat(Span<const float>(features_.data(), features_.size()),
                                 Span<const float>(logits_.data(), logits_.size()), Span<float>(bev_.data(), bev_.size()), ws);
  }));
  VDT_TRY(timed(stages_[2], reps, [&] {
    vdt::Workspace<float> ws(Span<float>(sensors_ws_.data(), sensors_ws_.size()));
    return sensors_->rasterise_map(f.road, Span<float>(bev_.data(), bev_.size()), ws);
  }));
  // The grid the training data holds for this scene (vdt_synth: sim::Sensors::bev, in double
  // geometry): the pipeline's float geometry may put a frustum point on a cell boundary elsewhere.
  {
    vdt::Workspace<float> ws(Span<float>(sensors_ws_.data(), sensors_ws_.size()));
    VDT_TRY(named(sensors_->bev(f, Span<float>(bev_ref_.data(), bev_ref_.size()), ws), "the reference BEV grid"));
    for (std::size_t i = 0; i < bev_.size(); ++i) bev_diff_ = std::max(bev_diff_, std::fabs(bev_[i] - bev_ref_[i]));
  }
  VDT_TRY(timed(stages_[3], reps, [&] {
    return sim::simulate_answer(f, vdt::bev::front_camera<double>(), sim::AnswerOptions{}, f.seed, *answer_,
                                Span<char>(text_.data(), text_.size()));
  }));
  const std::string_view text(text_.data(), answer_->text_size);
  vdt::vlm::ParseError where;
  const Status parse_status = pipeline_->parse(text, *response_, &where);
  parsed_ = parse_status.is_ok();
  if (parsed_) {
    VDT_TRY(timed(stages_[4], reps, [&] { return pipeline_->parse(text, *response_); }));
  } else {
    // A broken answer (the simulator breaks ~2 % on purpose): as in training, the planner starts
    // from constant velocity with the advice (keep, straight) and no detections.
    parse_error_ = parse_status.message();
    stages_[4].first_ms = stages_[4].median_ms = 0;
    *response_ = Policy::Response{};
    response_->num_waypoints = kN;
    float cv[2 * kN];
    vdt_examples::constant_velocity(f.speed, Span<float>(cv, 2 * kN));
    for (int t = 0; t < kN; ++t) response_->path[t] = {cv[2 * t], cv[2 * t + 1]};
  }
  for (int t = 0; t < kN; ++t) {
    proposal_[2 * t] = static_cast<double>(response_->path[t].x);
    proposal_[2 * t + 1] = static_cast<double>(response_->path[t].y);
  }
  VDT_TRY(timed(stages_[5], reps, [&] {
    vdt::Workspace<float> ws(Span<float>(pipeline_ws_.data(), pipeline_ws_.size()));
    const Policy::Plan out{Span<float>(plan_, 2 * kN), Span<float>(trajectory_.data(), trajectory_.size())};
    return pipeline_->plan(Span<const float>(bev_.data(), bev_.size()), *response_, out, ws);
  }));
  for (int i = 0; i < 2 * kN; ++i) planned_[i] = static_cast<double>(plan_[i]);
  // The rows plan() wrote: the start, then the x0 prediction of every evaluated step.
  while (trajectory_rows_ * 2 * kN < trajectory_.size() && std::isfinite(trajectory_[trajectory_rows_ * 2 * kN])) {
    ++trajectory_rows_;
  }
  return {};
}

Status Demo::evaluate(const double* path, Scores& out) const {
  std::array<ev::AgentBox<double>, sim::kMaxFutureBoxes> boxes;
  const std::size_t n_boxes = sim::future_boxes(*frame_, Span<ev::AgentBox<double>>(boxes.data(), boxes.size()));
  const Span<const ev::AgentBox<double>> box_span(boxes.data(), std::min(n_boxes, boxes.size()));
  double sum = 0;
  for (int t = 0; t < kN; ++t) {
    out.l2[t] = std::hypot(path[2 * t] - gt_[2 * t], path[2 * t + 1] - gt_[2 * t + 1]);
    sum += out.l2[t];
  }
  out.l2_mean = sum / kN;
  for (const ev::CollisionMethod m : {ev::CollisionMethod::raster, ev::CollisionMethod::exact}) {
    const ev::MetricConvention c = vdt_examples::on_rear_axle(ev::stp3(), m);
    vdt::Expected<ev::MetricAccumulator> acc = ev::MetricAccumulator::create(c);
    if (!acc.has_value()) return acc.status();
    ev::SampleView<double> view;
    view.pred = Span<const double>(path, 2 * kN);
    view.gt = Span<const double>(gt_, 2 * kN);
    view.valid = Span<const std::uint8_t>(frame_->future_valid.data(), frame_->future_valid.size());
    std::vector<std::uint8_t> raster;
    if (m == ev::CollisionMethod::raster) {
      raster.assign(static_cast<std::size_t>(kN) * c.grid.cells(), 0);
      const ev::OccupancyMap map{raster.data(), kN, c.grid.size};
      VDT_TRY(ev::rasterize(box_span, c.classes, c.grid, ev::reference_raster_rule(c), map));
      view.occupancy = map.view();
    } else {
      view.boxes = box_span;
    }
    ev::SampleResult r;
    VDT_TRY(acc->evaluate(view, r));
    VDT_TRY(acc->add(r));
    for (int t = 0; t < kN; ++t) {
      const auto k = static_cast<std::size_t>(t);
      (m == ev::CollisionMethod::raster ? out.raster_col : out.exact_col)[t] = r.box_col[k];
      (m == ev::CollisionMethod::raster ? out.gt_raster_col : out.gt_exact_col)[t] = r.gt_col[k];
    }
    if (m == ev::CollisionMethod::raster) {
      const ev::MetricTable table = acc->table();
      for (int h = 0; h < 3; ++h) out.stp3_l2[h] = table.l2[static_cast<std::size_t>(h)];
      out.stp3_l2_avg = table.l2_avg;
    }
  }
  return {};
}

Status Demo::run() {
  VDT_TRY(bind_policy());
  VDT_TRY(make_scene());
  VDT_TRY(make_stages());
  VDT_TRY(named(evaluate(planned_, plan_scores_), "evaluating the plan"));
  VDT_TRY(named(evaluate(proposal_, proposal_scores_), "evaluating the proposal"));
  const std::string doc = picture();
  vdt_examples::Output out;
  Status st = out.open(o_.svg);
  if (st.is_ok() && std::fwrite(doc.data(), 1, doc.size(), out.get()) != doc.size()) {
    st = Status(vdt::Errc::io_error, "cannot write '", o_.svg, "'");
  }
  if (const Status closed = out.close(); st.is_ok()) st = closed;
  VDT_TRY(st);
  if (!o_.write_inputs.empty()) VDT_TRY(write_inputs());
  print();
  std::printf("\nWrote %s (%zu bytes):\n  the bird's-eye view with the ground truth, the VLM proposal, the plan and its denoising steps.\n"
              "Next: `cmake --workflow --preset dev` builds and runs the full test suite.\n",
              o_.svg.c_str(), doc.size());
  return {};
}

// The grid and the answer the policy read, as files, and as the C header examples/firmware compiles
// in (floats as hex literals: exact). The plan is the one printed (Owned policy, packed weights).
Status Demo::write_inputs() const {
  const std::string dir = o_.write_inputs;
  vdt::io::TensorInfo t;
  t.dtype = vdt::io::DType::f32;
  t.rank = 3;
  t.shape[0] = 8, t.shape[1] = 50, t.shape[2] = 50;
  t.data = bev_.data();
  t.nbytes = bev_.size() * sizeof(float);
  VDT_TRY(vdt::io::write_file((dir + "/bev.npy").c_str(), [&](vdt::io::FileSink sink) { return vdt::io::write_npy(sink, t); }));
  const std::string_view text(text_.data(), answer_->text_size);
  VDT_TRY(vdt::io::write_file((dir + "/answer.txt").c_str(), [&](vdt::io::FileSink sink) {
    return sink(text.data(), text.size()) ? Status{} : Status(vdt::Errc::io_error, "short write");
  }));
  std::string h;
  const auto f = [&h](const char* fmt, auto... args) {
    char buf[512];
    const int n = std::snprintf(buf, sizeof buf, fmt, args...);
    h.append(buf, static_cast<std::size_t>(n));
  };
  f("/* Generated by `vdt_demo --write-inputs DIR` (seed %llu, keyframe %d): the scene vdt_demo plans, as\n"
    " * examples/firmware compiles it in. Do not edit: tests/firmware/check_c_api.py checks it is current. */\n",
    static_cast<unsigned long long>(o_.seed), frame_->keyframe);
  h += "#ifndef VDT_FW_SAMPLE_SCENE_H\n#define VDT_FW_SAMPLE_SCENE_H\n\n";
  h += "/* The BEV grid (8, 50, 50), C order: the cameras lifted and splatted, and the map layers. */\n";
  h += "static const float vdt_fw_sample_bev[8 * 50 * 50] = {";
  for (std::size_t i = 0; i < bev_.size(); ++i) {
    if (i % 8 == 0) h += "\n   ";
    if (bev_[i] == 0) {
      h += " 0,";
    } else {
      f(" %af,", static_cast<double>(bev_[i]));
    }
  }
  h += "\n};\n\n/* The simulated VLM's answer. */\nstatic const char vdt_fw_sample_answer[] =";
  h += "\n    \"";  // one string literal a line of the text
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    const auto u = static_cast<unsigned char>(c);
    if (c == '"' || c == '\\') {
      h += '\\', h += c;
    } else if (c == '\n') {
      h += i + 1 < text.size() ? "\\n\"\n    \"" : "\\n";
    } else if (u < 0x20 || u >= 0x7f) {
      f("\\%03o", static_cast<unsigned>(u));
    } else {
      h += c;
    }
  }
  h += '"';
  h += ";\n\n";
  f("/* The ego speed, m/s (the broken-answer fallback's constant velocity). */\n"
    "static const float vdt_fw_sample_ego_speed = %af;\n\n", static_cast<double>(static_cast<float>(frame_->speed)));
  h += "/* vdt_demo's plan of this scene (x, y per waypoint, metres). */\nstatic const float vdt_fw_sample_plan[12] = {";
  for (int i = 0; i < 2 * kN; ++i) f("%s%af", i ? ", " : "", static_cast<double>(plan_[i]));
  h += "};\n\n#endif /* VDT_FW_SAMPLE_SCENE_H */\n";
  return vdt::io::write_file((dir + "/sample_scene.h").c_str(), [&](vdt::io::FileSink sink) {
    return sink(h.data(), h.size()) ? Status{} : Status(vdt::Errc::io_error, "short write");
  });
}

std::size_t agents_in_path(const sim::Frame& f) {
  std::size_t n = 0;
  for (std::size_t a = 0; a < f.n_agents && a < sim::kMaxAgents; ++a) n += f.agents[a].in_ego_path ? 1 : 0;
  return n;
}

bool in_bev(const sim::Agent& a) { return std::fabs(a.x) < 50 && std::fabs(a.y) < 50; }

std::string flags(const std::uint8_t* v) {
  std::string s;
  for (int t = 0; t < kN; ++t) s += v[t] ? " x" : " .";
  return s;
}

void Demo::print() const {
  const sim::Frame& f = *frame_;
  std::printf("vdt_demo: VDT-Auto end to end on one synthetic scene, planner sim_planner (compiled in)\n\n");
  std::printf("Scene: seed %llu, scenario %s, keyframe %d (t = %.1f s); ego %.2f m/s, %+.2f m/s^2, yaw rate %+.3f rad/s\n",
              static_cast<unsigned long long>(f.seed), sim::scenario_names[static_cast<std::size_t>(f.scenario)],
              static_cast<int>(f.keyframe), f.t, f.speed, f.accel, f.yaw_rate);
  std::size_t near = 0;
  for (std::size_t a = 0; a < f.n_agents && a < sim::kMaxAgents; ++a) near += in_bev(f.agents[a]) ? 1 : 0;
  std::printf("  %zu agents, %zu of them inside the 100 m x 100 m BEV grid, %zu placed across the ego's route%s\n",
              f.n_agents, near, agents_in_path(f), near > 0 ? ":" : "");
  for (std::size_t a = 0; a < f.n_agents && a < sim::kMaxAgents; ++a) {
    const sim::Agent& g = f.agents[a];
    if (!in_bev(g)) continue;
    std::printf("    %-12s x %6.1f m  y %6.1f m  %4.1f m/s%s\n", std::string(vdt::vlm::name(g.cls)).c_str(), g.x, g.y,
                std::hypot(g.vx, g.vy), g.in_ego_path ? "   <- in the ego's path" : "");
  }
  // A one-hot depth leaves ~1e-38 (Eigen's float exp of -100) in every other bin: count a cell
  // when it holds more than 1e-6 of a ray.
  std::printf("\nBEV grid (8, 50, 50), 2 m cells: the cells holding each channel (> 1e-6 of a ray):");
  const std::size_t cells = static_cast<std::size_t>(grid_.nx()) * static_cast<std::size_t>(grid_.ny());
  for (int c = 0; c < sim::kBevChannels; ++c) {
    std::size_t n = 0;
    for (std::size_t k = 0; k < cells; ++k) n += bev_[static_cast<std::size_t>(c) * cells + k] > kMassFloor ? 1 : 0;
    std::printf("%s %s %zu", c ? "," : "", sim::bev_channel_names[c], n);
  }
  std::printf("\n  (the same grid as vdt_synth's training data for this scene: max |difference| %.3g)\n",
              static_cast<double>(bev_diff_));
  std::printf("\nVLM answer (the simulated fine-tuned VLM, %zu bytes of text%s):\n", answer_->text_size,
              parsed_ ? "" : "; BROKEN on purpose");
  const std::string_view text(text_.data(), answer_->text_size);
  std::printf("%.*s\n", static_cast<int>(text.size()), text.data());
  if (parsed_) {
    std::printf("parsed: advice %s / %s, %zu detections, a %d-waypoint path proposal\n",
                std::string(vdt::vlm::name(response_->advice.speed)).c_str(),
                std::string(vdt::vlm::name(response_->advice.direction)).c_str(), response_->num_detections, kN);
  } else {
    std::printf("parse error: %s\n  -> the planner starts from constant velocity with advice keep / straight, no detections\n",
                parse_error_.c_str());
  }
  std::printf("\nPlan (policy from sigma_start %.4f, %zu denoising predictions), ground truth and %s, metres:\n",
              sigma_start_, trajectory_rows_ > 0 ? trajectory_rows_ - 1 : 0,
              parsed_ ? "VLM proposal" : "the start in place of the proposal (constant velocity)");
  std::printf("   t (s) |  plan x   plan y |    gt x     gt y |  prop x   prop y | L2 plan  L2 prop\n");
  for (int t = 0; t < kN; ++t) {
    std::printf("   %4.1f  | %7.3f  %7.3f | %7.3f  %7.3f | %7.3f  %7.3f | %7.3f  %7.3f\n", 0.5 * (t + 1), planned_[2 * t],
                planned_[2 * t + 1], gt_[2 * t], gt_[2 * t + 1], proposal_[2 * t], proposal_[2 * t + 1], plan_scores_.l2[t],
                proposal_scores_.l2[t]);
  }
  std::printf("L2 mean over the 6 steps:   plan %.3f m, proposal %.3f m\n", plan_scores_.l2_mean, proposal_scores_.l2_mean);
  std::printf("L2, ST-P3 convention (mean up to 1 s / 2 s / 3 s; avg):\n");
  for (const auto& [name, s] : {std::pair<const char*, const Scores*>{"plan", &plan_scores_}, {"proposal", &proposal_scores_}}) {
    std::printf("  %-9s %.3f / %.3f / %.3f; avg %.3f m\n", name, s->stp3_l2[0], s->stp3_l2[1], s->stp3_l2[2], s->stp3_l2_avg);
  }
  std::printf("Collision of the ego box (steps 0.5 .. 3 s, x = collides; ST-P3 convention on the sim's rear-axle\n"
              "waypoints, ego box 4.084 x 1.85 m centred 1.486 m ahead of the rear axle, heading axis-aligned):\n");
  std::printf("  raster box check (ST-P3 obj_box_col, 0.5 m occupancy of vehicles and pedestrians):\n");
  std::printf("    plan         %s\n    proposal     %s\n    ground truth %s\n", flags(plan_scores_.raster_col).c_str(),
              flags(proposal_scores_.raster_col).c_str(), flags(plan_scores_.gt_raster_col).c_str());
  std::printf("  exact oriented-box check (the agents' true boxes):\n");
  std::printf("    plan         %s\n    proposal     %s\n    ground truth %s\n", flags(plan_scores_.exact_col).c_str(),
              flags(proposal_scores_.exact_col).c_str(), flags(plan_scores_.gt_exact_col).c_str());
  bool gt_collides = false;
  for (int t = 0; t < kN; ++t) gt_collides = gt_collides || plan_scores_.gt_raster_col[t] || plan_scores_.gt_exact_col[t];
  if (gt_collides) {
    std::printf("  (the metric does not count a step where the ground truth itself collides: ST-P3's GT mask)\n");
  }

  std::printf("\nTime per stage (one thread; median of %d runs after the first, first run in brackets), ms:\n",
              o_.quick ? 3 : 20);
  double total = 0, total_first = 0;
  for (const Stage& s : stages_) {
    std::printf("  %-11s %8.3f  [%8.3f]  %s\n", s.name, s.median_ms, s.first_ms, s.what);
    total += s.median_ms;
    total_first += s.first_ms;
  }
  std::printf("  %-11s %8.3f  [%8.3f]  (binding the compiled-in weights and prepare(): %.1f ms, once)\n", "total", total,
              total_first, bind_ms_);
}

// ---- the picture ------------------------------------------------------------------------------

std::vector<double> as_vector(const double* xy) { return std::vector<double>(xy, xy + 2 * kN); }

// A step of 1, 2 or 5 times a power of ten giving about 4 ticks over `span`.
double tick_step(double span) {
  const double raw = span / 4, p10 = std::pow(10.0, std::floor(std::log10(raw)));
  for (const double m : {1.0, 2.0, 5.0}) {
    if (m * p10 >= raw) return m * p10;
  }
  return 10 * p10;
}

// One coordinate of the paths against time (group `css`): a frame at (left, top) of w x h px,
// t = 0 .. 3 s across, the value up; each path from (0 s, 0 m), coordinate `c` (0: x, 1: y).
struct Series {
  const double* xy;  // 2 * kN values
  const char* colour;
  double width, opacity;
  const char* dash;
};
void draw_chart(svg::Svg& s, const char* css, const char* title, double left, double top, double w, double h,
                const std::vector<Series>& series, int c, double min_span) {
  double lo = 0, hi = 0;
  for (const Series& r : series) {
    for (int t = 0; t < kN; ++t) lo = std::min(lo, r.xy[2 * t + c]), hi = std::max(hi, r.xy[2 * t + c]);
  }
  if (hi - lo < min_span) {
    const double mid = 0.5 * (hi + lo);
    lo = mid - min_span / 2, hi = mid + min_span / 2;
  }
  const double pad = 0.06 * (hi - lo);
  lo -= pad, hi += pad;
  const double ax = left + 40, aw = w - 62, ay = top + 18, ah = h - 40;  // the plot area
  const auto px = [&](double t) { return ax + aw * t / (kN * sim::kKeyframeDt); };
  const auto py = [&](double v) { return ay + ah * (hi - v) / (hi - lo); };
  s.f("<g class=\"%s\" font-size=\"11\">\n", css);
  s.f("<text x=\"%.2f\" y=\"%.2f\" font-size=\"12\">", left + 8, top + 10);
  s.text(title);
  s.raw("</text>\n");
  s.f("<rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"#fbfbf8\" stroke=\"#999999\"/>\n", ax, ay, aw, ah);
  const double step = tick_step(hi - lo);
  for (double v = std::ceil(lo / step) * step; v <= hi; v += step) {
    s.f("<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#e0e0e0\"/><text x=\"%.2f\" y=\"%.2f\" "
        "text-anchor=\"end\">%g</text>\n",
        ax, py(v), ax + aw, py(v), ax - 4, py(v) + 4, std::fabs(v) < 1e-9 ? 0.0 : v);
  }
  for (int t = 0; t <= 3; ++t) {
    s.f("<text x=\"%.2f\" y=\"%.2f\" text-anchor=\"middle\">%d s</text>\n", px(t), ay + ah + 14, t);
  }
  for (const Series& r : series) {
    s.f("<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"%g\" stroke-opacity=\"%.2f\"", r.colour, r.width, r.opacity);
    if (r.dash != nullptr) s.f(" stroke-dasharray=\"%s\"", r.dash);
    s.f(" points=\"%.2f,%.2f", px(0), py(0));
    for (int t = 0; t < kN; ++t) s.f(" %.2f,%.2f", px(sim::kKeyframeDt * (t + 1)), py(r.xy[2 * t + c]));
    s.raw("\"/>\n");
  }
  s.raw("</g>\n");
}

std::string Demo::picture() const {
  const sim::Frame& f = *frame_;
  // The window: the ego box, every path and the agents placed across the ego's route within
  // 35 m, with a margin, at least 26 m long; the map at most 680 px high (at most 32 px a metre)
  // and at least 800 px wide (the legend's lines).
  double x0 = -6, x1 = 20, y0 = -8, y1 = 8;
  const auto grow = [&](double x, double y, double margin) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    x0 = std::min(x0, x - margin), x1 = std::max(x1, x + margin), y0 = std::min(y0, y - margin), y1 = std::max(y1, y + margin);
  };
  for (int i = 0; i < kN; ++i) {
    grow(gt_[2 * i], gt_[2 * i + 1], 6);
    grow(proposal_[2 * i], proposal_[2 * i + 1], 6);
    grow(planned_[2 * i], planned_[2 * i + 1], 6);
  }
  for (std::size_t a = 0; a < f.n_agents && a < sim::kMaxAgents; ++a) {
    const sim::Agent& g = f.agents[a];
    if (g.in_ego_path && std::hypot(g.x, g.y) < 35) grow(g.x, g.y, 0.5 * g.length + 4);
  }
  x0 = std::max(x0, -50.0), x1 = std::min(x1, 50.0);
  svg::Drawing d;
  d.scale = std::min(32.0, 680.0 / (x1 - x0));
  const double half_width = std::max({800.0 / d.scale / 2, -y0, y1});
  y0 = std::max(-half_width, -50.0), y1 = std::min(half_width, 50.0);
  d.x_min = x0, d.x_max = x1, d.y_min = y0, d.y_max = y1;
  d.header = 84;
  d.legend = kChartHeight + 215;
  const svg::Page p{d};
  std::string out;
  svg::Svg s(out);
  char line[512];
  std::snprintf(line, sizeof line, "vdt_demo: VDT-Auto on synthetic scene %llu (%s, keyframe %d), ego at %.1f m/s",
                static_cast<unsigned long long>(f.seed), sim::scenario_names[static_cast<std::size_t>(f.scenario)],
                static_cast<int>(f.keyframe), f.speed);
  const std::string title = line;
  std::snprintf(line, sizeof line,
                "L2 to the ground truth, mean over 0.5 .. 3 s: plan %.2f m, %s %.2f m; at 3 s: plan %.2f m, %s %.2f m",
                plan_scores_.l2_mean, parsed_ ? "VLM proposal" : "constant-velocity start", proposal_scores_.l2_mean,
                plan_scores_.l2[kN - 1], parsed_ ? "proposal" : "start", proposal_scores_.l2[kN - 1]);
  const std::string subtitle = line;
  std::string collide;
  for (const auto& [name, sc] : {std::pair<const char*, const Scores*>{"plan", &plan_scores_}, {"proposal", &proposal_scores_}}) {
    int raster = 0, exact = 0;
    for (int t = 0; t < kN; ++t) raster += sc->raster_col[t], exact += sc->exact_col[t];
    std::snprintf(line, sizeof line, "%s%s %d / %d", collide.empty() ? "" : ", ", name, raster, exact);
    collide += line;
  }
  const std::string advice = parsed_ ? std::string(vdt::vlm::name(response_->advice.speed)) + " / " +
                                           std::string(vdt::vlm::name(response_->advice.direction))
                                     : std::string("none (the answer is broken)");
  svg::begin_page(s, p, title, subtitle,
                  "VLM advice: " + advice + "; colliding steps of 6 (raster / exact box check): " + collide);
  // The BEV grid the policy reads, under the agents' true boxes: road cells grey, then the mass
  // of each object class, scaled by the channel's maximum.
  svg::draw_road(s, p, f);
  const auto channel_layer = [&](int c, const char* colour, const char* css, bool by_max) {
    svg::Layer l;
    l.nx = grid_.nx(), l.ny = grid_.ny();
    l.x0 = grid_.x.lower, l.y0 = grid_.y.lower, l.dx = grid_.x.step, l.dy = grid_.y.step;
    const std::size_t cells = static_cast<std::size_t>(l.nx) * static_cast<std::size_t>(l.ny);
    const float* v = bev_.data() + static_cast<std::size_t>(c) * cells;
    float top = 0;
    for (std::size_t k = 0; k < cells; ++k) top = std::max(top, v[k]);
    l.values.assign(v, v + cells);
    for (float& x : l.values) {
      if (x <= kMassFloor) x = 0;  // the off-bin mass of a one-hot depth (see print())
      if (by_max && top > 0) x /= top;
    }
    l.colour = colour;
    l.css = css;
    return l;
  };
  svg::draw_layer(s, p, channel_layer(sim::channel(sim::BevChannel::road), "#808080", "bev-road", false), 0.25);
  svg::draw_layer(s, p, channel_layer(sim::channel(sim::BevChannel::vehicle), "#1f77b4", "bev-vehicle", true), 0.6);
  svg::draw_layer(s, p, channel_layer(sim::channel(sim::BevChannel::pedestrian), "#ff7f0e", "bev-pedestrian", true), 0.7);
  svg::draw_layer(s, p, channel_layer(sim::channel(sim::BevChannel::other_object), "#bcbd22", "bev-other", true), 0.6);
  svg::draw_agents(s, p, f);
  svg::draw_ego(s, p, f);
  svg::draw_gt_future(s, p, f);
  svg::draw_path(s, p, "proposal", as_vector(proposal_), "#d62728", 2, "8 4");
  // The denoising steps: the x0 prediction of every evaluated step, early ones faint.
  s.raw("<g class=\"denoising\">\n");
  const std::size_t steps = trajectory_rows_ > 0 ? trajectory_rows_ - 1 : 0;
  for (std::size_t r = 1; r <= steps; ++r) {
    double row[2 * (kN + 1)] = {0, 0};
    for (int i = 0; i < 2 * kN; ++i) row[2 + i] = static_cast<double>(trajectory_[r * 2 * kN + static_cast<std::size_t>(i)]);
    s.f("<polyline fill=\"none\" stroke=\"#1f3fbf\" stroke-width=\"1.2\" stroke-opacity=\"%.2f\"",
        0.15 + 0.45 * static_cast<double>(r - 1) / static_cast<double>(steps > 1 ? steps - 1 : 1));
    svg::polyline(s, p, row, kN + 1, 2);
    s.raw("/>\n");
  }
  s.raw("</g>\n");
  svg::draw_path(s, p, "plan", as_vector(planned_), "#1f3fbf", 3, "", 3.5);
  // Time labels at the plan's waypoints of 1, 2 and 3 s.
  s.raw("<g class=\"time-labels\" font-size=\"11\" fill=\"#1f3fbf\">\n");
  for (int t = 1; t < kN; t += 2) {
    s.f("<text x=\"%.2f\" y=\"%.2f\">%d s</text>\n", p.px(planned_[2 * t], planned_[2 * t + 1]) + 7,
        p.py(planned_[2 * t], planned_[2 * t + 1]) + 4, (t + 1) / 2);
  }
  s.raw("</g>\n");
  svg::close_map(s);
  svg::draw_scale(s, p);
  s.f("<text class=\"axes\" x=\"%.2f\" y=\"%.2f\" text-anchor=\"end\">x forward: up the page; y left: to the left; "
      "the rear axle at the green dot</text>\n",
      p.width() - 8, d.header + p.map_height() - 10);

  // The paths against time: how far ahead (x) and how far left (y) at each waypoint, where the
  // map's overlapping lines separate.
  {
    std::vector<Series> series;
    const std::size_t n_steps = trajectory_rows_ > 0 ? trajectory_rows_ - 1 : 0;
    std::vector<std::vector<double>> rows(n_steps);
    for (std::size_t r = 1; r <= n_steps; ++r) {
      rows[r - 1].resize(2 * kN);
      for (int i = 0; i < 2 * kN; ++i) rows[r - 1][static_cast<std::size_t>(i)] =
          static_cast<double>(trajectory_[r * 2 * kN + static_cast<std::size_t>(i)]);
      series.push_back({rows[r - 1].data(), "#1f3fbf", 1.2,
                        0.15 + 0.45 * static_cast<double>(r - 1) / static_cast<double>(n_steps > 1 ? n_steps - 1 : 1), nullptr});
    }
    series.push_back({gt_, "#1a661a", 3, 1, nullptr});
    series.push_back({proposal_, "#d62728", 2, 1, "8 4"});
    series.push_back({planned_, "#1f3fbf", 2.5, 1, nullptr});
    const double top = d.header + p.map_height() + 8, w = p.width() / 2;
    draw_chart(s, "chart-x", "x (m, forward) against time", 0, top, w, kChartHeight, series, 0, 2.0);
    draw_chart(s, "chart-y", "y (m, left) against time", w, top, w, kChartHeight, series, 1, 2.0);
  }

  svg::Legend legend{s, d.header + p.map_height() + kChartHeight + 28};
  s.raw("<g class=\"legend\">\n");
  legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#1f3fbf\" stroke-width=\"3\"/>",
             "plan: the diffusion policy's path (6 waypoints over 3 s, labels at 1, 2, 3 s)");
  legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#1f3fbf\" stroke-width=\"3\" "
             "stroke-opacity=\"0.35\"/>",
             "denoising steps: the policy's clean-path prediction at each step, from faint (first) to dark (last)");
  legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#d62728\" stroke-width=\"2\" "
             "stroke-dasharray=\"8 4\"/>",
             parsed_ ? "VLM proposal: the path in the VLM's answer, where the denoising starts"
                     : "VLM answer broken: the start is the constant-velocity path");
  legend.key("<line x1=\"10\" y1=\"%.2f\" x2=\"30\" y2=\"%.2f\" stroke=\"#1a661a\" stroke-width=\"3\"/>",
             "ground truth: the expert driver's next 3 s (faint boxes: the ego box along it)");
  s.f("<rect x=\"10\" y=\"%.2f\" width=\"20\" height=\"10\" fill=\"#2ca02c\" fill-opacity=\"0.35\" stroke=\"#1a661a\"/>",
      legend.y - 9);
  legend.key("", "ego box now (4.084 x 1.85 m); grey dots: its past 2 s");
  s.f("<rect x=\"10\" y=\"%.2f\" width=\"6\" height=\"10\" fill=\"#808080\" fill-opacity=\"0.25\"/>"
      "<rect x=\"17\" y=\"%.2f\" width=\"6\" height=\"10\" fill=\"#1f77b4\" fill-opacity=\"0.6\"/>"
      "<rect x=\"24\" y=\"%.2f\" width=\"6\" height=\"10\" fill=\"#ff7f0e\" fill-opacity=\"0.7\"/>",
      legend.y - 9, legend.y - 9, legend.y - 9);
  legend.key("", "2 m squares: the BEV grid the policy reads (the cameras lifted and splatted): road, vehicle, pedestrian");
  legend.key("", "lanes: light strips with their edges; the agents' true boxes on top");
  svg::class_legend(legend, f);
  s.raw("</g>\n</svg>\n");
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  vdt_examples::Cli cli("vdt_demo", kHelp);
  cli.integer("--seed", o.seed, 0, (std::uint64_t{1} << 63) - 1);
  cli.text("--scenario", o.scenario);
  // The last keyframe whose 3 s future lies inside the default 10 s episode.
  cli.integer("--keyframe", o.keyframe, 0, sim::WorldOptions{}.episode_keyframes - sim::kFutureSteps);
  cli.text("--svg", o.svg);
  cli.flag("--quick", o.quick);
  cli.text("--write-inputs", o.write_inputs);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (cli.given("--scenario") && !sim::scenario_by_name(o.scenario).has_value()) {
    std::string names;
    for (std::size_t i = 0; i < sim::kNumScenarios; ++i) names += (i ? ", " : "") + std::string(sim::scenario_names[i]);
    return cli.fail(("--scenario is one of " + names + ", not").c_str(), o.scenario);
  }
  if (o.svg.empty()) return cli.fail("--svg needs a path, not", "");
  if (cli.given("--write-inputs") && o.write_inputs.empty()) return cli.fail("--write-inputs needs a directory, not", "");
  Demo demo(o);
  if (const Status s = demo.run(); !s.is_ok()) {
    std::fprintf(stderr, "vdt_demo: %s\n", s.message());
    return vdt_examples::finish("vdt_demo", vdt_examples::kFailed);
  }
  return vdt_examples::finish("vdt_demo", 0);
}
