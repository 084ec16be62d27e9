// planner::eq2_loss (vdt/planner/loss.hpp) against the PyTorch mirror (tools/vdt_torch/losses.py,
// through tools/gen_planner_loss_reference.py, run by ctest as planner.generate_loss_reference),
// and planner::Pipeline (vdt/planner/pipeline.hpp): equal to the manual composition bit for bit,
// no allocation in run(), every stage's error named with its stage.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/bev/splat_plan.hpp"
#include "vdt/core/random.hpp"
#include "vdt/io.hpp"
#include "vdt/planner/loss.hpp"
#include "vdt/planner/pipeline.hpp"
#include "vdt/planner/policy.hpp"

namespace planner = vdt::planner;
namespace bev = vdt::bev;

namespace {

// ---- Eq. 2 -----------------------------------------------------------------------------------

struct LossCase {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<16> st;

  static std::unique_ptr<LossCase> open(const std::string& name, bool f32) {
    auto c = std::make_unique<LossCase>();
    const std::string path =
        std::string(VDT_GENERATED_DIR) + "/planner_loss/" + name + (f32 ? ".f32" : ".f64") + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: planner.generate_loss_reference writes " << path);
    c->file = std::move(*f);
    const vdt::Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), std::string(s.message()));
    return c;
  }
  template <class S>
  std::vector<S> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<S> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
  std::string meta(const char* key) const {
    char buf[64];
    REQUIRE_MESSAGE(st.file().metadata_value(key, buf, sizeof buf), "no metadata " << key);
    return buf;
  }
};

// A Config for the Config overload of eq2_loss_from_waypoints.
struct TwoAbsolute : planner::DefaultConfig {
  static constexpr int waypoints = 2;
  static constexpr planner::PathRepr path = planner::PathRepr::absolute;
};

const char* const kLossCases[] = {"one_deltas",        "one_absolute", "batch_deltas", "batch_absolute_n8",
                                  "far_small_error", "repr_batch",   "equal"};

template <class S>
void check_loss_parity() {
  const bool f32 = sizeof(S) == 4;
  for (const char* name : kLossCases) {
    CAPTURE(name);
    const auto c = LossCase::open(name, f32);
    const auto pred = c->get<S>("pred"), gt = c->get<S>("gt");
    const auto want = c->get<double>("y64.terms");  // the mirror in float64 on these very inputs
    const std::size_t n = std::stoul(c->meta("waypoints"));
    const std::string input = c->meta("input"), repr_name = c->meta("repr");
    const planner::PathRepr repr = repr_name == "deltas" ? planner::PathRepr::deltas : planner::PathRepr::absolute;
    const vdt::Span<const S> p(pred), g(gt);
    const auto got = input == "waypoints" ? planner::eq2_loss_from_waypoints(p, g, n, repr) : planner::eq2_loss(p, g, n);
    REQUIRE_MESSAGE(got.has_value(), std::string(got.status().message()));
    const double terms[3] = {static_cast<double>(got->mse), static_cast<double>(got->cumsum_mse),
                             static_cast<double>(got->total)};
    for (int k = 0; k < 3; ++k) {
      CAPTURE(k);
      // float: the C++ accumulates the float inputs in double and rounds once, so it is within half
      // an ulp (2^-24 relative) of the exact value; the float64 mirror is within ~1e-15 of that:
      // 2^-23 (one ulp) bounds both. double: both sum at most 32 terms in float64 in different
      // orders, ~32 eps = 7e-15; 1e-13 relative. The equal case is exactly 0 in both.
      const double tol = f32 ? 0x1p-23 : 1e-13;
      CHECK(std::fabs(terms[k] - want[static_cast<std::size_t>(k)]) <= tol * std::fabs(want[static_cast<std::size_t>(k)]));
    }
  }
}

TEST_CASE("eq2_loss: equal to the mirror (tools/vdt_torch/losses.py), float and double") {
  check_loss_parity<float>();
  check_loss_parity<double>();
}

TEST_CASE("eq2_loss: the terms by hand, and deltas' cumulative term is the position error") {
  // Two waypoints; pred (1, 0), (3, 1); gt (1, 1), (2, 1).
  const double pred[4] = {1, 0, 3, 1}, gt[4] = {1, 1, 2, 1};
  // absolute: errors (0, -1, 1, 0): mse = 2/4; cumsum errors (0, -1, 1, -1): 3/4.
  auto a = planner::eq2_loss_from_waypoints<double>(pred, gt, 2, planner::PathRepr::absolute);
  REQUIRE(a.has_value());
  CHECK(a->mse == 0.5);
  CHECK(a->cumsum_mse == 0.75);
  CHECK(a->total == 1.25);
  // deltas: pred deltas (1, 0, 2, 1), gt (1, 1, 1, 0): errors (0, -1, 1, 1), mse 3/4; the cumulative
  // term is the position error (0, -1, 1, 0): 2/4.
  auto d = planner::eq2_loss_from_waypoints<double>(pred, gt, 2, planner::PathRepr::deltas);
  REQUIRE(d.has_value());
  CHECK(d->mse == 0.75);
  CHECK(d->cumsum_mse == 0.5);
  // eq2_loss on the representation itself gives the same.
  const double rp[4] = {1, 0, 2, 1}, rg[4] = {1, 1, 1, 0};
  auto r = planner::eq2_loss<double>(rp, rg, 2);
  REQUIRE(r.has_value());
  CHECK(r->mse == d->mse);
  CHECK(r->cumsum_mse == d->cumsum_mse);
  // The Config overload reads waypoints and the representation from the Config.
  auto c = planner::eq2_loss_from_waypoints<TwoAbsolute>(vdt::Span<const double>(pred), vdt::Span<const double>(gt));
  REQUIRE(c.has_value());
  CHECK(c->total == a->total);
}

TEST_CASE("eq2_loss: bad input is named, nothing allocated") {
  float pred[12] = {}, gt[12] = {};
  const vdt::Span<const float> p(pred), g(gt);
  vdt::testing::AllocationScope scope;
  auto ok = planner::eq2_loss_from_waypoints(p, g, 6, planner::PathRepr::deltas);
  CHECK(ok.has_value());
  CHECK(scope.counts().total() == 0);

  auto zero = planner::eq2_loss(p, g, 0);
  REQUIRE_FALSE(zero.has_value());
  CHECK(zero.status().code() == vdt::Errc::invalid_argument);

  auto odd = planner::eq2_loss(p, g, 5);  // 12 values are not a multiple of 10
  REQUIRE_FALSE(odd.has_value());
  CHECK(odd.status().code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(odd.status().message()) == "eq2_loss: pred has 12 values, not a positive multiple of 2 x 5 waypoints");

  auto differ = planner::eq2_loss(p, g.subspan(0, 10), 6);
  REQUIRE_FALSE(differ.has_value());
  CHECK(differ.status().code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(differ.status().message()) == "eq2_loss: gt has 10 values, pred has 12");

  auto empty = planner::eq2_loss(p.subspan(0, 0), g.subspan(0, 0), 6);
  REQUIRE_FALSE(empty.has_value());
  CHECK(empty.status().code() == vdt::Errc::shape_mismatch);

  float nan_gt[12] = {};
  nan_gt[9] = std::numeric_limits<float>::quiet_NaN();  // path 0, waypoint 4, y
  auto nan = planner::eq2_loss_from_waypoints(p, vdt::Span<const float>(nan_gt), 6, planner::PathRepr::deltas);
  REQUIRE_FALSE(nan.has_value());
  CHECK(nan.status().code() == vdt::Errc::not_finite);
  CHECK(std::string(nan.status().message()) == "eq2_loss: gt[0, 4, 1] is nan (path, waypoint, coordinate)");

  float inf_pred[24] = {};
  inf_pred[13] = std::numeric_limits<float>::infinity();  // path 1, waypoint 0, y
  float gt24[24] = {};
  auto inf = planner::eq2_loss<float>(inf_pred, gt24, 6);
  REQUIRE_FALSE(inf.has_value());
  CHECK(std::string(inf.status().message()) == "eq2_loss: pred[1, 0, 1] is inf (path, waypoint, coordinate)");

  // Finite paths whose loss does not fit the scalar.
  const double big[2] = {1e200, 0}, small[2] = {-1e200, 0};
  auto over = planner::eq2_loss<double>(big, small, 1);
  REQUIRE_FALSE(over.has_value());
  CHECK(over.status().code() == vdt::Errc::not_finite);
}

// ---- Pipeline ----------------------------------------------------------------------------------

// The contract's tiny policy (docs/planner.md), its grid the rig's: 4 channels on 6 x 6 cells.
struct TinyPlanner : planner::DefaultConfig {
  static constexpr int hidden = 16, heads = 2, depth = 2, mlp_hidden = 32, frequency_embedding_size = 16;
  static constexpr int bev_channels = 4, bev_nx = 6, bev_ny = 6, bev_token_h = 3, bev_token_w = 3;
  static constexpr std::size_t max_detections = 4;
  static constexpr int context_tokens = 2, steps = 4, max_batch = 3;
};
using TinyPolicy = planner::Policy<TinyPlanner>;
using TinyPipeline = planner::Pipeline<TinyPlanner>;

// One forward camera 1.5 m up, a 16 x 32 input at stride 4 (fH 4, fW 8), depth bins 1, 3, 5, 7 m, and
// a 6 x 6 x 1 grid of 1.5 m cells over x [0, 9), y [-4.5, 4.5): most frustum points land.
bev::GridSpec tiny_grid() {
  bev::GridSpec g;
  g.x = {0, 9, 1.5};
  g.y = {-4.5, 4.5, 1.5};
  g.z = {-10, 10, 20};
  g.d = {1, 9, 2};
  g.final_h = 16;
  g.final_w = 32;
  g.downsample = 4;
  return g;
}
bev::Camera<float> tiny_camera() { return bev::detail::rig_camera<float>(0.0, 0.5, 0.0, 1.5, 8.0, 16.0, 8.0); }

// Random weights through the binder's visit: N(0, 0.1^2) everywhere (adaLN included, so nothing
// is vacuous), path_mean (1, 0) and path_std (2, 0.5) plus a little noise.
std::unique_ptr<TinyPolicy> random_policy(std::uint64_t seed) {
  auto p = std::make_unique<TinyPolicy>();
  vdt::PhiloxStream rng(seed);
  const vdt::Status s = p->visit_weights([&](std::string_view name, float* data, vdt::nn::WeightShape shape) {
    const auto n = static_cast<std::size_t>(shape.numel());
    for (std::size_t i = 0; i < n; ++i) data[i] = 0.1f * rng.normal<float>();
    if (name == "path_mean") data[0] += 1.0f;
    if (name == "path_std") {
      data[0] = 2.0f + data[0];
      data[1] = 0.5f + 0.1f * data[1];
    }
    return vdt::Status{};
  });
  REQUIRE_MESSAGE(s.is_ok(), std::string(s.message()));
  const vdt::Status prepared = p->prepare();
  REQUIRE_MESSAGE(prepared.is_ok(), std::string(prepared.message()));
  return p;
}

constexpr const char* kAnswer =
    "{\"detections\": [{\"class\": \"car\", \"x\": 12.5, \"y\": -3.2, \"distance\": 12.9, \"heading\": 0.05},\n"
    "  {\"class\": \"pedestrian\", \"x\": 6.0, \"y\": 2.5}],\n"
    " \"advice\": {\"speed\": \"keep\", \"direction\": \"straight\", \"reason\": \"clear road\"},\n"
    " \"path\": [[2.1, 0.0], [4.3, 0.1], [6.4, 0.2], [8.6, 0.3], [10.7, 0.4], [12.9, 0.6]]}";

struct Frame {
  std::vector<float> features, logits;
};
Frame random_frame(const bev::SplatShape& s, std::uint64_t seed) {
  Frame f;
  vdt::PhiloxStream rng(seed);
  f.features.resize(s.feature_size());
  f.logits.resize(s.points());
  rng.fill_normal(f.features.data(), f.features.size());
  for (float& v : f.logits) v = 2.0f * rng.normal<float>();
  return f;
}

TEST_CASE("Pipeline: run equals lift-splat then Policy::plan, bit for bit, with no allocation") {
  const auto policy = random_policy(7);
  const bev::GridSpec grid = tiny_grid();
  const bev::Camera<float> cams[1] = {tiny_camera()};
  auto created = TinyPipeline::create(*policy, grid, vdt::Span<const bev::Camera<float>>(cams));
  REQUIRE_MESSAGE(created.has_value(), std::string(created.status().message()));
  TinyPipeline& pipe = *created;
  const bev::SplatShape shape = pipe.shape();
  CHECK(shape.cameras == 1);
  CHECK(shape.channels == 4);
  CHECK(shape.depth_bins == 4);
  REQUIRE(pipe.splat_plan().kept_points() > shape.points() / 4);  // a real splat, not an empty grid
  const Frame frame = random_frame(shape, 11);

  // The manual composition: LSS geometry -> voxel cells -> splat plan, depth softmax, splat, then
  // parse and Policy::plan with the parsed path as the proposal.
  std::vector<float> xyz(shape.points() * 3), depth(shape.points()), nhwc(shape.feature_size()),
      bev_grid(TinyPipeline::grid_size);
  std::vector<std::int32_t> cells(shape.points());
  REQUIRE(bev::get_geometry(grid, vdt::Span<const bev::Camera<float>>(cams), vdt::Span<float>(xyz)).is_ok());
  REQUIRE(bev::voxel_cells(grid, vdt::Span<const float>(xyz), vdt::Span<std::int32_t>(cells)).is_ok());
  bev::OwnedSplatPlan manual_plan;
  REQUIRE(manual_plan.build(shape, bev::BevLayout::lss, vdt::Span<const std::int32_t>(cells)).is_ok());
  REQUIRE(bev::depth_softmax(vdt::Span<const float>(frame.logits), shape, vdt::Span<float>(depth)).is_ok());
  REQUIRE(manual_plan.plan()
              .splat_nchw(vdt::Span<const float>(depth), vdt::Span<const float>(frame.features), vdt::Span<float>(nhwc),
                          vdt::Span<float>(bev_grid))
              .is_ok());
  TinyPolicy::Response parsed;
  vdt::vlm::ParseOptions po;
  po.waypoints = 6;
  REQUIRE(vdt::vlm::parse(kAnswer, parsed, po).is_ok());
  float proposal[12];
  for (std::size_t j = 0; j < 6; ++j) {
    proposal[2 * j] = parsed.path[j].x;
    proposal[2 * j + 1] = parsed.path[j].y;
  }
  TinyPolicy::Inputs in;
  in.bev_grid = bev_grid;
  in.response = &parsed;
  in.proposal = proposal;
  std::vector<float> pws(TinyPolicy::workspace_size(1));
  vdt::Workspace<float> policy_ws{vdt::Span<float>(pws)};
  float want[12], want_traj[TinyPolicy::trajectory_size()];
  TinyPolicy::Plan want_plan{vdt::Span<float>(want), vdt::Span<float>(want_traj)};
  const vdt::Status ms = policy->plan(in, want_plan, policy_ws);
  REQUIRE_MESSAGE(ms.is_ok(), std::string(ms.message()));

  // The Pipeline, in its own workspace, counted.
  std::vector<float> scratch(pipe.workspace_size());
  vdt::Workspace<float> ws{vdt::Span<float>(scratch)};
  float got[12], got_traj[TinyPolicy::trajectory_size()];
  const TinyPipeline::Plan out{vdt::Span<float>(got), vdt::Span<float>(got_traj)};
  TinyPipeline::Inputs pin{frame.features, frame.logits, kAnswer};
  vdt::Status rs;
  const auto counts = vdt::testing::count_allocations([&] { rs = pipe.run(pin, out, ws); });
  REQUIRE_MESSAGE(rs.is_ok(), std::string(rs.message()));
  CHECK(counts.total() == 0);
  CHECK(ws.high_water() <= ws.capacity());
  // The same operations in the same order: equal bits (memcmp, so -0.0 and NaN could not hide).
  CHECK(std::memcmp(got, want, sizeof got) == 0);
  CHECK(std::memcmp(got_traj, want_traj, sizeof got_traj) == 0);
  CHECK(pipe.response() == parsed);

  // The stages one by one give the same grid.
  std::vector<float> grid2(TinyPipeline::grid_size);
  std::vector<float> lws(pipe.lift_splat_workspace_size());
  vdt::Workspace<float> lift_ws{vdt::Span<float>(lws)};
  REQUIRE(pipe.lift_splat(frame.features, frame.logits, vdt::Span<float>(grid2), lift_ws).is_ok());
  CHECK(std::memcmp(grid2.data(), bev_grid.data(), grid2.size() * sizeof(float)) == 0);
  // A second frame through the same pipeline (the plan is reused) still matches.
  const vdt::Status again = pipe.run(pin, out, ws);
  REQUIRE(again.is_ok());
  CHECK(std::memcmp(got, want, sizeof got) == 0);
}

TEST_CASE("Pipeline: each stage's error names its stage") {
  const auto policy = random_policy(8);
  const bev::GridSpec grid = tiny_grid();
  const bev::Camera<float> cams[1] = {tiny_camera()};
  auto created = TinyPipeline::create(*policy, grid, vdt::Span<const bev::Camera<float>>(cams));
  REQUIRE(created.has_value());
  TinyPipeline& pipe = *created;
  const Frame frame = random_frame(pipe.shape(), 12);
  std::vector<float> scratch(pipe.workspace_size());
  vdt::Workspace<float> ws{vdt::Span<float>(scratch)};
  float got[12];
  const TinyPipeline::Plan out{vdt::Span<float>(got)};
  auto message = [](const vdt::Status& s) { return std::string(s.message(), s.message_size()); };

  SUBCASE("an unparsable answer keeps its position") {
    // '}' where the second waypoint's ']' belongs: byte 95 of the one line.
    const char* bad = "{\"detections\": [], \"advice\": {\"speed\": \"keep\", \"direction\": \"straight\"}, "
                      "\"path\": [[1, 0], [2, 0}";
    const vdt::Status s = pipe.run(TinyPipeline::Inputs{frame.features, frame.logits, bad}, out, ws);
    CHECK(s.code() == vdt::Errc::parse_error);
    CHECK(message(s) == "pipeline: parse: vlm answer: syntax error at line 1, column 96 (byte 95): expected ']'");
    vdt::vlm::ParseError e;
    TinyPolicy::Response r;
    const vdt::Status direct = pipe.parse(bad, r, &e);
    CHECK(message(direct) == message(s));
    CHECK(e.line == 1);
    CHECK(e.column == 96);
    CHECK(e.offset == 95);
  }
  SUBCASE("the wrong number of waypoints") {
    const char* five = "{\"detections\": [], \"advice\": {\"speed\": \"keep\", \"direction\": \"straight\"}, "
                       "\"path\": [[1, 0], [2, 0], [3, 0], [4, 0], [5, 0]]}";
    const vdt::Status s = pipe.run(TinyPipeline::Inputs{frame.features, frame.logits, five}, out, ws);
    CHECK(s.code() == vdt::Errc::out_of_range);
    CHECK(message(s).rfind("pipeline: parse: vlm answer: too few waypoints", 0) == 0);
  }
  SUBCASE("NaN features are named by camera, channel and pixel") {
    std::vector<float> f = frame.features;
    f[2 * 32 + 9] = std::numeric_limits<float>::quiet_NaN();  // channel 2, pixel (1, 1) of the 4 x 8 map
    const vdt::Status s = pipe.run(TinyPipeline::Inputs{f, frame.logits, kAnswer}, out, ws);
    CHECK(s.code() == vdt::Errc::not_finite);
    CHECK(message(s) == "pipeline: lift-splat: features_nchw: camera 0, channel 2, pixel (1, 1) is nan");
  }
  SUBCASE("infinite depth logits") {
    std::vector<float> l = frame.logits;
    l[3 * 32 + 7] = -std::numeric_limits<float>::infinity();  // bin 3, pixel (0, 7)
    const vdt::Status s = pipe.run(TinyPipeline::Inputs{frame.features, l, kAnswer}, out, ws);
    CHECK(message(s) == "pipeline: lift-splat: depth_logits: camera 0, bin 3, pixel (0, 7) is -inf");
  }
  SUBCASE("wrong sizes") {
    const vdt::Span<const float> f(frame.features), l(frame.logits);
    const vdt::Status s1 = pipe.run(TinyPipeline::Inputs{f.subspan(0, 100), l, kAnswer}, out, ws);
    CHECK(s1.code() == vdt::Errc::shape_mismatch);
    CHECK(message(s1) ==
          "pipeline: lift-splat: features_nchw has 100 values, the rig's (N, C, fH, fW) = (1, 4, 4, 8) needs 128");
    const vdt::Status s2 = pipe.run(TinyPipeline::Inputs{f, l.subspan(0, 127), kAnswer}, out, ws);
    CHECK(message(s2) ==
          "pipeline: lift-splat: depth_logits has 127 values, the rig's (N, D, fH, fW) = (1, 4, 4, 8) needs 128");
    std::vector<float> small(10);
    vdt::Workspace<float> tiny{vdt::Span<float>(small)};
    const vdt::Status s3 = pipe.run(TinyPipeline::Inputs{f, l, kAnswer}, out, tiny);
    CHECK(s3.code() == vdt::Errc::capacity_exceeded);
    CHECK(message(s3).rfind("pipeline: workspace: workspace: the BEV grid needs ", 0) == 0);
    float short_out[10];
    const vdt::Status s4 = pipe.run(TinyPipeline::Inputs{f, l, kAnswer}, TinyPipeline::Plan{vdt::Span<float>(short_out)}, ws);
    CHECK_FALSE(s4.is_ok());
    CHECK(message(s4).rfind("pipeline: policy: ", 0) == 0);
  }
  SUBCASE("bad output and an unprepared policy are refused before any compute") {
    // A sentinel-filled workspace and NaN features: a refusal after lift-splat would have written
    // the grid into the workspace, and a camera check before it would name lift-splat instead.
    std::vector<float> f = frame.features;
    f[0] = std::numeric_limits<float>::quiet_NaN();
    const float sentinel = 12345.0f;
    std::vector<float> fresh(pipe.workspace_size(), sentinel);
    auto untouched = [&] {
      for (float v : fresh) {
        if (std::memcmp(&v, &sentinel, sizeof v) != 0) return false;
      }
      return true;
    };
    float short_out[10], short_traj[4];
    const TinyPipeline::Plan bad_outputs[2] = {TinyPipeline::Plan{vdt::Span<float>(short_out)},
                                               TinyPipeline::Plan{vdt::Span<float>(got), vdt::Span<float>(short_traj)}};
    const char* messages[2] = {"pipeline: policy: planner output: waypoints has 10 values, 6 waypoints need 12",
                               "pipeline: policy: planner output: trajectory has 4 values, it needs 60 (trajectory_size())"};
    static_assert(TinyPolicy::trajectory_size() == 60, "(steps 4 + 1) x 12 in the message above");
    for (int i = 0; i < 2; ++i) {
      vdt::Workspace<float> fws{vdt::Span<float>(fresh)};
      const vdt::Status s = pipe.run(TinyPipeline::Inputs{f, frame.logits, kAnswer}, bad_outputs[i], fws);
      CHECK(s.code() == vdt::Errc::shape_mismatch);
      CHECK(message(s) == messages[i]);
      CHECK(fws.high_water() == 0);
      CHECK(untouched());
    }
    // A policy whose prepare() has not run (default weights, never prepared).
    const auto unprepared = std::make_unique<TinyPolicy>();
    REQUIRE_FALSE(unprepared->prepared());
    auto created2 = TinyPipeline::create(*unprepared, grid, vdt::Span<const bev::Camera<float>>(cams));
    REQUIRE_MESSAGE(created2.has_value(), std::string(created2.status().message()));
    vdt::Workspace<float> fws{vdt::Span<float>(fresh)};
    const vdt::Status s = created2->run(TinyPipeline::Inputs{f, frame.logits, kAnswer}, out, fws);
    CHECK(s.code() == vdt::Errc::invalid_argument);
    CHECK(message(s) == "pipeline: policy: planner::Policy: prepare() has not run since the weights were bound");
    CHECK(fws.high_water() == 0);
    CHECK(untouched());
  }
  SUBCASE("create refuses a rig that does not fit the policy") {
    bev::GridSpec g = tiny_grid();
    g.x = {0, 12, 1.5};  // 8 cells along x, the policy reads 6
    auto c = TinyPipeline::create(*policy, g, vdt::Span<const bev::Camera<float>>(cams));
    REQUIRE_FALSE(c.has_value());
    CHECK(c.status().code() == vdt::Errc::shape_mismatch);
    CHECK(message(c.status()).rfind("pipeline: create: the grid is 8 x 6 x 1 cells", 0) == 0);
    bev::Camera<float> singular = tiny_camera();
    singular.intrins.setZero();
    const bev::Camera<float> bad_cams[1] = {singular};
    auto c2 = TinyPipeline::create(*policy, grid, vdt::Span<const bev::Camera<float>>(bad_cams));
    REQUIRE_FALSE(c2.has_value());
    CHECK(message(c2.status()).rfind("pipeline: create: camera 0: intrins", 0) == 0);
    auto c3 = TinyPipeline::create(*policy, grid, vdt::Span<const bev::Camera<float>>());
    REQUIRE_FALSE(c3.has_value());
    CHECK(message(c3.status()) == "pipeline: create: no cameras");
  }
}

}  // namespace
