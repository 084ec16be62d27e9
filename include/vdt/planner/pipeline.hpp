// vdt/planner/pipeline.hpp - one frame of VDT-Auto end to end (paper §III-A): the cameras through
// lift-splat into the BEV grid, the VLM's answer text through the parser into a vlm::Response, and
// both into the policy, which compresses the grid (BFC), encodes the context and denoises the
// Response's path proposal.
//
//   features_nchw (N, C, fH, fW), depth_logits (N, D, fH, fW)
//     -> depth_softmax -> splat (SplatPlan, built once for the fixed calibration)  "lift-splat"
//     -> grid (nz * C, nx, ny) = Config's (bev_channels, bev_nx, bev_ny)
//   vlm_answer text -> vlm::parse (exactly Config::waypoints waypoints)            "parse"
//     -> Response (context: advice + detections; proposal: Response::path_span())
//   Policy::plan(grid, &response, proposal)   (BFC, context encoder, denoiser)   "policy"
//
// Pipeline::create() checks the rig against the Config, computes LSS's geometry and voxel cells
// of the calibration and builds the splat plan into storage the Pipeline owns: the only
// allocation (new (std::nothrow), a failure is a Status). run() is allocation-free: its scratch
// is the caller's Workspace of workspace_size() scalars. Every error of run() starts with
// "pipeline: <stage>: " (stages: lift-splat, parse, policy, workspace); a parse error keeps the
// parser's line, column and byte. The stages are public (lift_splat, parse, plan), so a caller
// can time each one (bench/planner.cpp); run() is exactly their composition.
//
// The Pipeline borrows the policy (bound and prepared by the caller, alive while the Pipeline is
// used). run() writes the parsed Response into the Pipeline (response()), so one Pipeline serves
// one thread; the const stages can be shared.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <new>
#include <string_view>
#include <utility>

#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/bev/splat_plan.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/planner/config.hpp"
#include "vdt/planner/policy.hpp"
#include "vdt/vlm/parse.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::planner {

namespace detail {
// `s` with "pipeline: <stage>: " in front (the code kept). An ok Status stays ok.
inline Status stage_error(const char* stage, const Status& s) noexcept {
  if (s.is_ok()) return s;
  return Status(s.code(), "pipeline: ", stage, ": ", std::string_view(s.message(), s.message_size()));
}
}  // namespace detail

template <class Config>
class Pipeline {
  static_assert(Config::context == ContextSource::structured,
                "planner::Pipeline: the VLM answer feeds the structured context encoder (Config::context = "
                "ContextSource::structured)");

 public:
  using S = typename Config::scalar;
  using PolicyType = Policy<Config>;
  using Response = typename PolicyType::Response;
  using Plan = typename PolicyType::Plan;
  using Camera = bev::Camera<S>;
  static constexpr std::size_t waypoints = static_cast<std::size_t>(Config::waypoints);
  // The BEV grid (bev_channels, bev_nx, bev_ny) the splat writes and the policy reads.
  static constexpr std::size_t grid_size = static_cast<std::size_t>(Config::bev_channels) *
                                           static_cast<std::size_t>(Config::bev_nx) *
                                           static_cast<std::size_t>(Config::bev_ny);

  struct Inputs {
    Span<const S> features_nchw;   // (N, C, fH, fW) context channels, C = bev_channels / nz
    Span<const S> depth_logits;    // (N, D, fH, fW), softmaxed over D here
    std::string_view vlm_answer;   // the VLM's answer (docs/vlm_format.md)
  };

  Pipeline(Pipeline&&) noexcept = default;
  Pipeline& operator=(Pipeline&&) noexcept = default;
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;
  ~Pipeline() = default;

  // The pipeline of `policy` for the rig `cameras` (N cameras, LSS's per-camera tensors) on `grid`
  // (LSS's bounds; nx, ny must be the Config's bev_nx, bev_ny, and nz must divide bev_channels:
  // the splat's channels C = bev_channels / nz, its lss layout (nz * C, nx, ny) the policy's grid).
  // Builds LSS's geometry, the voxel cells (`mode`, floor by default; trunc is LSS's own) and the
  // splat plan once: the only allocation. Errors start with "pipeline: create: ".
  static Expected<Pipeline> create(const PolicyType& policy, const bev::GridSpec& grid, Span<const Camera> cameras,
                                   bev::Voxelize mode = bev::Voxelize::floor) noexcept {
    auto fail = [](const Status& s) { return detail::stage_error("create", s); };
    VDT_TRY(fail(grid.check()));
    if (cameras.empty()) return fail(Status(Errc::invalid_argument, "no cameras"));
    if (cameras.size() > 4096) return fail(Status(Errc::capacity_exceeded, cameras.size(), " cameras (at most 4096)"));
    if (grid.nx() != Config::bev_nx || grid.ny() != Config::bev_ny || Config::bev_channels % grid.nz() != 0) {
      return fail(Status(Errc::shape_mismatch, "the grid is ", grid.nx(), " x ", grid.ny(), " x ", grid.nz(),
                         " cells, the policy reads a (", Config::bev_channels, ", ", Config::bev_nx, ", ", Config::bev_ny,
                         ") grid (nx, ny equal; nz dividing the channels)"));
    }
    const bev::SplatShape shape =
        bev::splat_shape(grid, static_cast<int>(cameras.size()), Config::bev_channels / grid.nz());
    VDT_TRY(fail(shape.check()));
    for (std::size_t i = 0; i < cameras.size(); ++i) VDT_TRY(fail(bev::check_camera(cameras[i], static_cast<int>(i))));

    const std::size_t points = shape.points(), storage = bev::SplatPlan::storage_size(shape);
    // shape.check() bounds points by 2^31, so 3 * points fits size_t.
    std::unique_ptr<S[]> xyz(new (std::nothrow) S[3 * points]);
    std::unique_ptr<std::int32_t[]> cells(new (std::nothrow) std::int32_t[points]);
    std::unique_ptr<std::int32_t[]> owned(new (std::nothrow) std::int32_t[storage]);
    if (!xyz || !cells || !owned) {
      return fail(Status(Errc::capacity_exceeded, "out of memory for the splat plan of ", points, " frustum points"));
    }
    VDT_TRY(fail(bev::get_geometry(grid, cameras, Span<S>(xyz.get(), 3 * points))));
    VDT_TRY(fail(bev::voxel_cells(grid, mode, Span<const S>(xyz.get(), 3 * points), Span<std::int32_t>(cells.get(), points))));
    Pipeline p(policy);
    VDT_TRY(fail(bev::SplatPlan::build(shape, bev::BevLayout::lss, Span<const std::int32_t>(cells.get(), points),
                                       Span<std::int32_t>(owned.get(), storage), p.plan_)));
    p.storage_ = std::move(owned);  // the buffer moves, the plan's pointers into it stay valid
    return Expected<Pipeline>(std::move(p));
  }

  // ---- sizes ----
  // Scalars of workspace run() takes: the grid, then the larger of lift-splat's scratch (depth and
  // channel-last features) and the policy's plan. An upper bound (each piece's alignment included).
  static constexpr std::size_t workspace_size(const bev::SplatShape& shape) noexcept {
    return workspace_sum(workspace_slack<S>(), aligned_count<S>(grid_size),
                         workspace_max(bev::lift_splat_scratch<S>(shape), PolicyType::workspace_size(1)));
  }
  std::size_t workspace_size() const noexcept { return workspace_size(plan_.shape()); }
  // Scalars lift_splat() alone takes.
  static constexpr std::size_t lift_splat_workspace_size(const bev::SplatShape& shape) noexcept {
    return workspace_sum(workspace_slack<S>(), bev::lift_splat_scratch<S>(shape));
  }
  std::size_t lift_splat_workspace_size() const noexcept { return lift_splat_workspace_size(plan_.shape()); }

  // ---- the frame ----
  // The whole frame: the camera inputs checked, the answer parsed, lift-splat into a grid from
  // `ws`, then the policy's deterministic plan from the parsed proposal. Allocation-free.
  Status run(const Inputs& in, const Plan& out, Workspace<S>& ws) noexcept {
    // Refusals the policy would give only after lift-splat come first: nothing runs on bad output.
    VDT_TRY(detail::stage_error("policy", check_outputs(out)));
    VDT_TRY(detail::stage_error("lift-splat", check_cameras(in.features_nchw, in.depth_logits)));
    VDT_TRY(parse(in.vlm_answer, response_));
    ScopedMark<S> mark(ws);
    Span<S> grid;
    VDT_TRY(detail::stage_error("workspace", ws.take(grid_size, grid, "the BEV grid")));
    VDT_TRY(detail::stage_error("lift-splat", splat_checked(in.features_nchw, in.depth_logits, grid, ws)));
    return plan(grid, response_, out, ws);
  }

  // ---- the stages run() composes (public for timing) ----
  // grid (bev_channels, bev_nx, bev_ny) from the cameras: depth_softmax of the logits, then the
  // splat of depth x features through the plan (LSS's voxel_pooling sums, bev/splat_plan.hpp).
  Status lift_splat(Span<const S> features_nchw, Span<const S> depth_logits, Span<S> grid,
                    Workspace<S>& ws) const noexcept {
    VDT_TRY(detail::stage_error("lift-splat", check_cameras(features_nchw, depth_logits)));
    if (grid.size() != grid_size) {
      return detail::stage_error("lift-splat", Status(Errc::shape_mismatch, "grid has ", grid.size(), " values, the (",
                                                   Config::bev_channels, ", ", Config::bev_nx, ", ", Config::bev_ny,
                                                   ") grid needs ", grid_size));
    }
    return detail::stage_error("lift-splat", splat_checked(features_nchw, depth_logits, grid, ws));
  }

  // The answer text into `r`, with exactly Config::waypoints waypoints (no resampling). The error
  // is the parser's, with its line, column and byte; `error` (when given) gets the fields.
  Status parse(std::string_view answer, Response& r, vlm::ParseError* error = nullptr) const noexcept {
    vlm::ParseOptions options;
    options.waypoints = waypoints;
    return detail::stage_error("parse", vlm::parse(answer, r, options, error));
  }

  // The policy's deterministic plan of the scene: the grid, the Response's context and its path
  // as the proposal.
  Status plan(Span<const S> grid, const Response& r, const Plan& out, Workspace<S>& ws) const noexcept {
    S proposal[2 * waypoints];
    const auto path = r.path_span();
    if (path.size() != waypoints) {
      return detail::stage_error("policy", Status(Errc::shape_mismatch, "the response has ", path.size(),
                                               " waypoints, the policy plans ", waypoints));
    }
    for (std::size_t j = 0; j < waypoints; ++j) {
      proposal[2 * j] = path[j].x;
      proposal[2 * j + 1] = path[j].y;
    }
    typename PolicyType::Inputs in;
    in.bev_grid = grid;
    in.response = &r;
    in.proposal = Span<const S>(proposal, 2 * waypoints);
    return detail::stage_error("policy", policy_->plan(in, out, ws));
  }

  // What Policy::plan refuses about `out` and the policy's state, checked by run() before any
  // compute: prepare() has run, out.waypoints holds waypoints x 2 values, and a given trajectory
  // holds trajectory_size() (the messages are the policy's).
  Status check_outputs(const Plan& out) const noexcept {
    if (!policy_->prepared()) {
      return Status(Errc::invalid_argument, "planner::Policy: prepare() has not run since the weights were bound");
    }
    if (out.waypoints.size() != 2 * waypoints) {
      return Status(Errc::shape_mismatch, "planner output: waypoints has ", out.waypoints.size(), " values, ", waypoints,
                    " waypoints need ", 2 * waypoints);
    }
    if (!out.trajectory.empty() && out.trajectory.size() < PolicyType::trajectory_size()) {
      return Status(Errc::shape_mismatch, "planner output: trajectory has ", out.trajectory.size(), " values, it needs ",
                    PolicyType::trajectory_size(), " (trajectory_size())");
    }
    return {};
  }

  // ---- what it was built from ----
  const PolicyType& policy() const noexcept { return *policy_; }
  const bev::SplatPlan& splat_plan() const noexcept { return plan_; }
  const bev::SplatShape& shape() const noexcept { return plan_.shape(); }
  // The Response of the last run() (unspecified after a parse error).
  const Response& response() const noexcept { return response_; }

 private:
  explicit Pipeline(const PolicyType& policy) noexcept : policy_(&policy) {}

  // Sizes and finiteness of the camera inputs, the rig named.
  Status check_cameras(Span<const S> features_nchw, Span<const S> depth_logits) const noexcept {
    const bev::SplatShape& s = plan_.shape();
    if (features_nchw.size() != s.feature_size()) {
      return Status(Errc::shape_mismatch, "features_nchw has ", features_nchw.size(), " values, the rig's (N, C, fH, fW) = (",
                    s.cameras, ", ", s.channels, ", ", s.feature_h, ", ", s.feature_w, ") needs ", s.feature_size());
    }
    if (depth_logits.size() != s.points()) {
      return Status(Errc::shape_mismatch, "depth_logits has ", depth_logits.size(), " values, the rig's (N, D, fH, fW) = (",
                    s.cameras, ", ", s.depth_bins, ", ", s.feature_h, ", ", s.feature_w, ") needs ", s.points());
    }
    VDT_TRY(bev::detail::check_finite_nahw(features_nchw, static_cast<std::size_t>(s.channels), s, "features_nchw",
                                           "channel"));
    return bev::detail::check_finite_nahw(depth_logits, static_cast<std::size_t>(s.depth_bins), s, "depth_logits", "bin");
  }

  // depth_softmax and the splat, on inputs check_cameras() has accepted.
  Status splat_checked(Span<const S> features_nchw, Span<const S> depth_logits, Span<S> grid,
                       Workspace<S>& ws) const noexcept {
    return bev::lift_splat(plan_, depth_logits, features_nchw, grid, ws);
  }

  const PolicyType* policy_ = nullptr;
  bev::SplatPlan plan_{};
  std::unique_ptr<std::int32_t[]> storage_;
  Response response_{};
};

}  // namespace vdt::planner
