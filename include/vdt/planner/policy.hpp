// vdt/planner/policy.hpp - the VDT-Auto policy pi_theta(A_t | G_t, S_t) (paper §III-A, §IV-D):
// the BEV tokens, the VLM's context tokens and a DiT over the waypoint tokens under a scheduler,
// starting from the VLM's path proposal (docs/planner.md has the graph and every reading).
//
//   B  = bev(grid) + bev_pos_embed                   BfcPool (BFC on: token_h x token_w tokens;
//                                                    off: one token per cell)
//   S' = CAP ? contextual_average_pool(ctx, P) : ctx  the advice + detection tokens, or external
//   CAF on : cond = [B ; S'], each block's cross-attention K/V once per plan, c = t_emb(t)
//   CAF off: c = t_emb(t) + cond_proj([mean(B) ; mean(S')])        (TSE off: t_emb = 0)
//   per step: x_in = x / sqrt(1 + sigma^2) (EI, the VP input of the VE state) or x (DDIM);
//             h = x_embedder(x_in) + pos_embed; h = block_i(h, c); x0 = final_layer(h, c)
// The scheduler steps with x0 as the "sample" prediction. The state is the path in the
// configured representation, normalised by path_mean / path_std; the proposal is read as the VE
// state at sigma_start (DESIGN.md, "Starting from the VLM").
//
// Where c depends on the timestep alone (CAF on), every block's adaLN modulation for every step of
// both schedules is computed once by prepare(); without CAF, c also depends on the scene, so the
// modulation of all steps of a plan is one batched product per block at the plan's start.
//
// Policy is large (Owned weights): heap-allocate it. Bind with io::bind(policy, archive, "m.",
// report), then prepare(). plan / plan_batch never allocate (workspace_size() is exact), never
// throw, and check every input before any compute (check_inputs).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <type_traits>
#include <utility>

#include "vdt/bev/compress.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
#include "vdt/diffusion/betas.hpp"
#include "vdt/diffusion/ddim.hpp"
#include "vdt/diffusion/exponential_integrator.hpp"
#include "vdt/diffusion/noise.hpp"
#include "vdt/diffusion/reverse.hpp"
#include "vdt/nn/attention.hpp"
#include "vdt/nn/batch.hpp"
#include "vdt/nn/dit.hpp"
#include "vdt/nn/embedding.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/planner/config.hpp"
#include "vdt/planner/path.hpp"
#include "vdt/vlm/context_encoder.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::planner {

// plan_batch without a cost: item 0 is the chosen sample.
struct NoCost {};

namespace detail {

// A module slot a switch removes (no weights).
struct Empty {
  template <class F>
  Status visit_weights(F&&) noexcept {
    return {};
  }
};

// The BfcPool configuration of a planner Config: the token grid of BFC, or one token per cell.
template <class Config>
struct BevConfig {
  using scalar = typename Config::scalar;
  using storage = typename Config::storage;
  static constexpr int channels = Config::bev_channels, nx = Config::bev_nx, ny = Config::bev_ny;
  static constexpr int token_h = Derived<Config>::bev_token_h, token_w = Derived<Config>::bev_token_w;
  static constexpr int d_model = Config::hidden;
};

// "blocks.<i>." for i < 100.
struct BlockName {
  char text[16] = "blocks.";
  std::size_t size = 7;
  explicit BlockName(std::size_t i) noexcept {
    if (i >= 10) text[size++] = static_cast<char>('0' + i / 10 % 10);
    text[size++] = static_cast<char>('0' + i % 10);
    text[size++] = '.';
  }
  std::string_view view() const noexcept { return {text, size}; }
};

// The denoiser: a DiT over the waypoint tokens (state_dict prefix "denoiser.").
template <class Config>
struct Denoiser {
  using S = typename Config::scalar;
  using storage = typename Config::storage;
  static constexpr int n = Config::waypoints, d = Config::hidden;
  using Block = std::conditional_t<Config::caf, nn::CrossDiTBlock<S, d, Config::heads, Config::mlp_hidden, storage>,
                                   nn::DiTBlock<S, d, Config::heads, Config::mlp_hidden, storage>>;
  using TimeEmbedder = std::conditional_t<Config::tse, nn::TimestepEmbedder<S, d, Config::frequency_embedding_size, storage>,
                                          Empty>;

  nn::Linear<S, 2, d, true, storage> x_embedder;
  nn::ParamsOf<storage, S, static_cast<std::size_t>(n) * d> pos_embed;  // [1 x n x d]
  TimeEmbedder t_embedder;                                                 // TSE on only
  std::array<Block, static_cast<std::size_t>(Config::depth)> blocks;
  nn::FinalLayer<S, d, 2, storage> final_layer;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(x_embedder.visit_weights(nn::prefixed(f, "x_embedder.")));
    VDT_TRY(f("pos_embed", nn::slot_of(pos_embed), nn::WeightShape{3, {1, static_cast<std::uint64_t>(n), d, 0}}));
    if constexpr (Config::tse) VDT_TRY(t_embedder.visit_weights(nn::prefixed(f, "t_embedder.")));
    for (std::size_t i = 0; i < blocks.size(); ++i) {
      const BlockName name(i);
      VDT_TRY(blocks[i].visit_weights(nn::prefixed(f, name.view())));
    }
    return final_layer.visit_weights(nn::prefixed(f, "final_layer."));
  }
};

template <class T>
struct is_expected : std::false_type {};
template <class T>
struct is_expected<Expected<T>> : std::true_type {};

// A noise source that is never drawn from (DDIM with eta 0, the exponential integrator).
template <class S>
struct NoNoise {
  using scalar_type = S;
  Status fill(Span<S>) noexcept { return Status(Errc::invalid_argument, "planner: the reverse loop drew noise"); }
};

}  // namespace detail

template <class Config>
class Policy {
  using Sizes = detail::Derived<Config>;

 public:
  using S = typename Config::scalar;
  using scalar = S;
  using storage = typename Config::storage;
  using Response = vlm::Response<S, Config::max_detections>;
  static constexpr int waypoints = Config::waypoints;
  static constexpr int hidden = Config::hidden;
  static constexpr int depth = Config::depth;
  static constexpr int steps = Config::steps;
  static constexpr int max_batch = Config::max_batch;
  static constexpr int bev_tokens = Sizes::bev_tokens;
  static constexpr std::size_t max_input_context_tokens = Sizes::max_input_context_tokens;
  static constexpr std::size_t max_context_tokens = Sizes::max_context_tokens;
  static constexpr std::size_t max_cond_tokens = Sizes::max_cond_tokens;
  static constexpr std::size_t sample_size = Sizes::sample_size;
  static constexpr bool exponential_integrator = Config::scheduler == SchedulerKind::exponential_integrator;

  using BevEncoder = bev::BfcPool<detail::BevConfig<Config>>;
  using ContextEncoder =
      std::conditional_t<Config::context == ContextSource::structured,
                         vlm::StructuredContextEncoder<S, hidden, Config::max_detections, storage>,
                         vlm::ExternalContextEncoder<S, (Config::context_in_dim > 0 ? Config::context_in_dim : 1), hidden,
                                                     storage>>;
  using CondProj = std::conditional_t<Config::caf, detail::Empty, nn::Linear<S, 2 * hidden, hidden, true, storage>>;
  using DenoiserModel = detail::Denoiser<Config>;
  using Block = typename DenoiserModel::Block;
  using Scheduler = std::conditional_t<exponential_integrator,
                                       diffusion::ExponentialIntegrator<S, static_cast<std::size_t>(max_batch) * sample_size, steps>,
                                       diffusion::Ddim<S, diffusion::kAnySampleSize, steps, 1000>>;

  struct Inputs {
    Span<const S> bev_grid;          // (C, X, Y), or
    Span<const S> bev_tokens;        // [bev_tokens x hidden], BFC skipped (bev_pos_embed still added)
    const Response* response = nullptr;                                 // structured, or
    Span<const S> context_embeddings;  std::size_t context_count = 0;  // external [count x context_in_dim]
    Span<const S> proposal;          // [waypoints x 2] absolute metres, x forward, y left
  };
  struct Plan {
    Span<S> waypoints;               // [waypoints x 2] absolute metres
    Span<S> trajectory = {};         // optional, trajectory_size(): the start and every x0 prediction
  };

  // ---- weights (public like the nn modules) ----
  BevEncoder bev;
  nn::ParamsOf<storage, S, static_cast<std::size_t>(bev_tokens) * hidden> bev_pos_embed;  // [1 x T_b x d]
  ContextEncoder context;
  CondProj cond_proj;  // CAF off only
  nn::ParamsOf<storage, S, 2> path_mean, path_std;
  DenoiserModel denoiser;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(bev.visit_weights(nn::prefixed(f, "bev.")));
    VDT_TRY(f("bev_pos_embed", nn::slot_of(bev_pos_embed),
              nn::WeightShape{3, {1, static_cast<std::uint64_t>(bev_tokens), hidden, 0}}));
    VDT_TRY(context.visit_weights(nn::prefixed(f, "context.")));
    if constexpr (!Config::caf) VDT_TRY(cond_proj.visit_weights(nn::prefixed(f, "cond_proj.")));
    VDT_TRY(f("path_mean", nn::slot_of(path_mean), nn::shape_of(2)));
    VDT_TRY(f("path_std", nn::slot_of(path_std), nn::shape_of(2)));
    prepared_ = false;  // new weights: the modulation tables are stale
    return denoiser.visit_weights(nn::prefixed(f, "denoiser."));
  }

  // After binding: both schedules ("single" from sigma_start, "renoised" from
  // sqrt(sigma_start^2 + renoise_sigma^2)) and the modulation tables. No allocation.
  Status prepare(const PolicyOptions& options = {}) noexcept;

  // ---- sizes ----
  // Steps the network evaluates at most (both schedules).
  static constexpr int max_evaluated_steps = steps;
  static constexpr std::size_t trajectory_size() noexcept {
    return static_cast<std::size_t>(max_evaluated_steps + 1) * sample_size;
  }
  // Scalars of workspace plan / plan_batch(batch) take, exactly (with the slack, trajectory included).
  static constexpr std::size_t workspace_size(std::size_t batch = 1) noexcept;

  // ---- planning ----
  Status check_inputs(const Inputs& in) const noexcept;
  // Deterministic: the ODE from the proposal at sigma_start.
  Status plan(const Inputs& in, const Plan& out, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_inputs(in));
    VDT_TRY(check_plan(out, 1));
    detail::NoNoise<S> none;
    return run(in, 1, false, none, out.waypoints, out, ws, NoCost{}, nullptr);
  }
  // Re-noised: x = z_prop + renoise_sigma * eps (one fill of 2n values), from sqrt(sigma_start^2 +
  // renoise_sigma^2); equal to item 0 of plan_batch(k = 1).
  template <class Noise>
  Status plan(const Inputs& in, Noise& noise, const Plan& out, Workspace<S>& ws) const noexcept {
    VDT_CHECK_NOISE_SOURCE(Noise);
    VDT_TRY(check_inputs(in));
    VDT_TRY(check_plan(out, 1));
    return run(in, 1, true, noise, out.waypoints, out, ws, NoCost{}, nullptr);
  }
  // K re-noised samples of one scene at once (item k = fill() call k), sharing the condition K/V
  // and the modulation rows; out_k [k x n x 2]. best_out gets the sample of least cost (the first
  // on ties; NoCost: item 0) and its trajectory; *best its index. cost: S(Span<const S> path) or
  // Expected<S>(Span<const S> path) on absolute waypoints [n x 2].
  template <class Noise, class Cost = NoCost>
  Status plan_batch(const Inputs& in, std::size_t k, Noise& noise, Span<S> out_k, const Plan& best_out,
                    Workspace<S>& ws, Cost&& cost = {}, std::size_t* best = nullptr) const noexcept {
    VDT_CHECK_NOISE_SOURCE(Noise);
    VDT_TRY(check_inputs(in));
    if (k == 0 || k > static_cast<std::size_t>(max_batch)) {
      return Status(Errc::invalid_argument, "plan_batch: k = ", k, " samples, the policy batches 1..", max_batch,
                    " (Config::max_batch)");
    }
    if (out_k.size() < k * sample_size) {
      return Status(Errc::shape_mismatch, "plan_batch: out_k has ", out_k.size(), " values, ", k, " samples of ", waypoints,
                    " waypoints need ", k * sample_size);
    }
    VDT_TRY(check_plan(best_out, k));
    return run(in, k, true, noise, out_k, best_out, ws, static_cast<Cost&&>(cost), best);
  }

  // ---- stages (bench, Pipeline) ----
  // tokens [bev_tokens x hidden] = BFC(grid) or the given tokens, plus bev_pos_embed.
  Status encode_bev(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept;
  // The context tokens after CAP into the front of tokens [max_context_tokens x hidden]; their count.
  Expected<std::size_t> encode_context(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept;

  // ---- the prepared schedules ----
  bool prepared() const noexcept { return prepared_; }
  int evaluated_steps(bool renoised = false) const noexcept { return schedule(renoised).evaluated; }
  Span<const int> timesteps(bool renoised = false) const noexcept {
    const Schedule& s = schedule(renoised);
    return {s.timesteps.data(), static_cast<std::size_t>(s.evaluated)};
  }
  // The VE sigmas of the evaluated steps and the final one (0): evaluated_steps() + 1 values.
  Span<const S> sigmas(bool renoised = false) const noexcept {
    const Schedule& s = schedule(renoised);
    return {s.sigmas.data(), s.evaluated > 0 ? static_cast<std::size_t>(s.evaluated) + 1 : 0};
  }
  S sigma_start(bool renoised = false) const noexcept { return schedule(renoised).sigma_start; }
  S renoise_sigma() const noexcept { return renoise_sigma_; }

 private:
  static constexpr std::size_t d = static_cast<std::size_t>(hidden);
  static constexpr std::size_t n = static_cast<std::size_t>(waypoints);
  static constexpr std::size_t kChunks = Config::caf ? 9 : 6;  // adaLN chunks of a block
  // The modulation table of one schedule: [depth x steps x kChunks d] then the final layer's [steps x 2d].
  static constexpr std::size_t block_table = static_cast<std::size_t>(steps) * kChunks * d;
  static constexpr std::size_t table_size = static_cast<std::size_t>(depth) * block_table + static_cast<std::size_t>(steps) * 2 * d;

  struct Schedule {
    Scheduler scheduler{};
    int first_step = 0;
    int evaluated = 0;
    S sigma_start = 0;
    S start_scale = 1;  // DDIM: sqrt(acp[t_first]); EI: 1
    std::array<int, static_cast<std::size_t>(steps)> timesteps{};
    std::array<S, static_cast<std::size_t>(steps) + 1> sigmas{};
    std::array<S, Config::tse ? static_cast<std::size_t>(steps) * d : 1> temb{};  // t_embedder per step
    std::array<S, Config::caf ? table_size : 1> modulation{};                     // CAF on
  };
  const Schedule& schedule(bool renoised) const noexcept { return schedules_[renoised ? 1 : 0]; }

  // prepare()'s own scratch: c rows and the larger of the timestep embedding and a modulation product.
  static constexpr std::size_t prepare_scratch_size() noexcept;
  Status prepare_schedule(Schedule& s, S sigma, const PolicyOptions& o, Workspace<S>& ws) noexcept;
  Status modulation_rows(Span<const S> c, std::size_t rows, Span<S> table, Workspace<S>& ws) const noexcept;

  Status check_plan(const Plan& out, std::size_t k) const noexcept;
  Status check_bev(const Inputs& in) const noexcept;
  Status check_context(const Inputs& in) const noexcept;
  Expected<std::size_t> encode_conditions(const Inputs& in, Span<S> cond, Workspace<S>& ws) const noexcept;
  template <class Noise, class Cost>
  Status run(const Inputs& in, std::size_t k, bool renoised, Noise& noise, Span<S> out_k, const Plan& best_out,
             Workspace<S>& ws, Cost&& cost, std::size_t* best) const noexcept;

  std::array<Schedule, 2> schedules_{};
  S renoise_sigma_ = 0;
  bool prepared_ = false;
  std::array<S, 1> prepare_scratch_placeholder_{};
};

// ------------------------------------------------------------------------------------------------
// Definitions

template <class Config>
constexpr std::size_t Policy<Config>::prepare_scratch_size() noexcept {
  return 0;
}

template <class Config>
Status Policy<Config>::prepare(const PolicyOptions& options) noexcept {
  (void)options;
  return Status(Errc::unsupported, "planner::Policy::prepare: not implemented yet");
}

template <class Config>
constexpr std::size_t Policy<Config>::workspace_size(std::size_t batch) noexcept {
  (void)batch;
  return 0;
}

template <class Config>
Status Policy<Config>::check_inputs(const Inputs& in) const noexcept {
  (void)in;
  return Status(Errc::unsupported, "planner::Policy::check_inputs: not implemented yet");
}

template <class Config>
Status Policy<Config>::check_plan(const Plan& out, std::size_t k) const noexcept {
  (void)out;
  (void)k;
  return {};
}

template <class Config>
Status Policy<Config>::encode_bev(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  (void)in;
  (void)tokens;
  (void)ws;
  return Status(Errc::unsupported, "planner::Policy::encode_bev: not implemented yet");
}

template <class Config>
Expected<std::size_t> Policy<Config>::encode_context(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  (void)in;
  (void)tokens;
  (void)ws;
  return Status(Errc::unsupported, "planner::Policy::encode_context: not implemented yet");
}

template <class Config>
template <class Noise, class Cost>
Status Policy<Config>::run(const Inputs& in, std::size_t k, bool renoised, Noise& noise, Span<S> out_k,
                           const Plan& best_out, Workspace<S>& ws, Cost&& cost, std::size_t* best) const noexcept {
  (void)in;
  (void)k;
  (void)renoised;
  (void)noise;
  (void)out_k;
  (void)best_out;
  (void)ws;
  (void)cost;
  (void)best;
  return Status(Errc::unsupported, "planner::Policy: planning is not implemented yet");
}

}  // namespace vdt::planner
