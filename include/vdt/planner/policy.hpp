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
// state at sigma_start (docs/planner.md, "Schedule and start policy").
//
// Where c depends on the timestep alone (CAF on), every block's adaLN modulation for every step of
// both schedules is computed once by prepare(); without CAF, c also depends on the scene, so the
// modulation of all steps of a plan is one batched product per block at the plan's start.
//
// Policy is large (Owned weights): heap-allocate it. Bind with io::bind(policy, archive, "m.",
// report), then prepare(). plan / plan_batch never allocate (workspace_size() is enough: exact
// for the exponential integrator at full context, an upper bound for DDIM's truncated start),
// never throw, and check every input before any compute (check_inputs).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <string_view>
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
  // Scalars of workspace plan / plan_batch(batch) take, with the slack and the trajectory: enough
  // for any input; exactly the high water plus the slack for the exponential integrator with the
  // context at capacity (fewer context tokens without CAP take less); an upper bound for DDIM,
  // whose truncated start evaluates fewer rows than steps.
  static constexpr std::size_t workspace_size(std::size_t batch = 1) noexcept;

  // ---- planning ----
  Status check_inputs(const Inputs& in) const noexcept;
  // Deterministic: the ODE from the proposal at sigma_start.
  Status plan(const Inputs& in, const Plan& out, Workspace<S>& ws) const noexcept {
    VDT_TRY(check_inputs(in));
    VDT_TRY(check_plan(out));
    return run(in, 1, false, NoiseRef{}, out.waypoints, out, ws, CostRef{}, nullptr);
  }
  // Re-noised: x = z_prop + renoise_sigma * eps (one fill of 2n values), from sqrt(sigma_start^2 +
  // renoise_sigma^2); equal to item 0 of plan_batch(k = 1).
  template <class Noise>
  Status plan(const Inputs& in, Noise& noise, const Plan& out, Workspace<S>& ws) const noexcept {
    VDT_CHECK_NOISE_SOURCE(Noise);
    VDT_TRY(check_inputs(in));
    VDT_TRY(check_plan(out));
    return run(in, 1, true, NoiseRef::of(noise), out.waypoints, out, ws, CostRef{}, nullptr);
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
    VDT_TRY(check_plan(best_out));
    return run(in, k, true, NoiseRef::of(noise), out_k, best_out, ws, CostRef::of(cost), best);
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
  static constexpr std::size_t ksteps = static_cast<std::size_t>(steps);
  static constexpr std::size_t kChunks = Config::caf ? 9 : 6;  // adaLN chunks of a block
  using Final = nn::FinalLayer<S, hidden, 2, storage>;
  using TimeEmbedder = typename DenoiserModel::TimeEmbedder;
  // A modulation table (one schedule's, or one plan's without CAF): every block's chunks for every
  // step, [depth x steps x kChunks d], then the final layer's [steps x 2d]. Step s of block b is at
  // b * block_table + s * kChunks d.
  static constexpr std::size_t block_table = ksteps * kChunks * d;
  static constexpr std::size_t table_size = static_cast<std::size_t>(depth) * block_table + ksteps * 2 * d;
  static constexpr std::size_t slack = workspace_slack<S>();
  // Helper sizes without their slack (what a call adds to the high-water mark).
  static constexpr std::size_t inner(std::size_t size) noexcept { return size - slack; }

  // prepare()'s own scratch: the timesteps, the c rows, then the timestep embedding or a product.
  static constexpr std::size_t time_embed_ws() noexcept {
    if constexpr (Config::tse) {
      return TimeEmbedder::workspace_size(ksteps);
    } else {
      return slack;
    }
  }
  static constexpr std::size_t prepare_scratch_size =
      workspace_sum(slack, aligned_count<S>(ksteps), aligned_count<S>(ksteps, d),
                    workspace_max(inner(time_embed_ws()), inner(Block::modulate_workspace_size(ksteps)),
                                  inner(Final::modulate_workspace_size(ksteps))));

  struct Schedule {
    Scheduler scheduler{};
    int first_step = 0;  // the scheduler's first evaluated step
    int evaluated = 0;
    S sigma_start = 0;   // the VE sigma the start state is read at
    S start_scale = 1;   // DDIM: sqrt(acp[t_first]) (the VP state of x_VE); EI: 1
    std::array<int, ksteps> timesteps{};                               // evaluated
    std::array<S, ksteps + 1> sigmas{};                                // evaluated, then the final one
    std::array<S, Config::tse ? ksteps * d : 1> temb{};               // t_embedder(timesteps[s])
    std::array<S, Config::caf ? table_size : 1> modulation{};         // CAF on: the whole table
  };
  const Schedule& schedule(bool renoised) const noexcept { return schedules_[renoised ? 1 : 0]; }

  Status prepare_schedule(Schedule& s, S sigma, const PolicyOptions& o) noexcept;
  Status modulation_table(Span<const S> c, std::size_t rows, S* table, Workspace<S>& ws) const noexcept;
  Status check_plan(const Plan& out) const noexcept;
  // The stages on checked inputs (run() checks once, in check_inputs).
  Status bev_stage(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept;
  Expected<std::size_t> context_stage(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept;
  Status check_bev(const Inputs& in) const noexcept;
  Status check_context(const Inputs& in, bool values = true) const noexcept;
  Status check_prepared() const noexcept {
    if (prepared_) return {};
    return Status(Errc::invalid_argument, "planner::Policy: prepare() has not run since the weights were bound");
  }
  // The caller's noise source and cost behind one function pointer each, so that the plan itself
  // is one function per Config (not one per noise and cost type).
  struct NoiseRef {
    void* self = nullptr;
    Status (*fill)(void*, Span<S>) noexcept = nullptr;
    template <class Noise>
    static NoiseRef of(Noise& noise) noexcept {
      return {&noise, [](void* p, Span<S> out) noexcept { return static_cast<Noise*>(p)->fill(out); }};
    }
  };
  struct CostRef {
    void* self = nullptr;
    Status (*eval)(void*, Span<const S>, S&) noexcept = nullptr;  // null: NoCost
    template <class Cost>
    static CostRef of(Cost& cost) noexcept {
      // C keeps its const: a const cost is called through its const operator(). The void* round
      // trip below restores C exactly, so nothing is modified through a cast-away const.
      using C = std::remove_reference_t<Cost>;
      if constexpr (std::is_same_v<std::remove_cv_t<C>, NoCost>) {
        return {};
      } else {
        static_assert(std::is_invocable_v<C&, Span<const S>>,
                      "plan_batch: the cost must be callable as cost(Span<const S> path), path [n x 2] absolute");
        if constexpr (std::is_invocable_v<C&, Span<const S>>) {
          using R = std::invoke_result_t<C&, Span<const S>>;
          static_assert(detail::is_expected<R>::value || std::is_convertible_v<R, S>,
                        "plan_batch: the cost returns S or Expected<S> (cost(Span<const S> path), path [n x 2])");
          return {const_cast<void*>(static_cast<const void*>(&cost)),
                  [](void* p, Span<const S> path, S& value) noexcept -> Status {
                    C& c = *static_cast<C*>(p);
                    if constexpr (detail::is_expected<R>::value) {
                      R r = c(path);
                      if (!r.has_value()) return r.status();
                      value = static_cast<S>(*r);
                    } else {
                      value = static_cast<S>(c(path));
                    }
                    return {};
                  }};
        } else {
          return {};
        }
      }
    }
  };
  Status run(const Inputs& in, std::size_t k, bool renoised, NoiseRef noise, Span<S> out_k, const Plan& best_out,
             Workspace<S>& ws, CostRef cost, std::size_t* best) const noexcept;

  std::array<Schedule, 2> schedules_{};
  std::array<S, prepare_scratch_size> prepare_scratch_{};
  S renoise_sigma_ = 0;
  bool prepared_ = false;
};

// ------------------------------------------------------------------------------------------------
// Definitions

template <class Config>
constexpr std::size_t Policy<Config>::workspace_size(std::size_t batch) noexcept {
  const std::size_t k = batch;
  const std::size_t kn = mul_sat(k, n), kx = mul_sat(k, sample_size);
  // Held for the whole plan: the sample, the trajectory, and the K/V (CAF) or c_cond and the
  // plan's modulation table (no CAF).
  std::size_t held = workspace_sum(aligned_count<S>(kx), aligned_count<S>(mul_sat(ksteps + 1, kx)));
  // Encoding: the condition rows [B ; S'], then BFC, the context encoder (with CAP's input) and the
  // K/V precompute or the pooled projection, one after another.
  const std::size_t context_encoder = Config::context == ContextSource::structured
                                          ? ContextEncoder::workspace_size(Config::max_detections)
                                          : ContextEncoder::workspace_size(max_input_context_tokens);
  const std::size_t context_ws =
      workspace_sum(Config::cap ? aligned_count<S>(max_input_context_tokens, d) : 0, inner(context_encoder));
  std::size_t tail = 0, plan_table = 0;
  if constexpr (Config::caf) {
    held = workspace_sum(held, aligned_count<S>(mul_sat(Block::kv_cache_size(max_cond_tokens), static_cast<std::size_t>(depth))));
    tail = inner(Block::precompute_workspace_size(nn::Batch{1, max_cond_tokens}));
  } else {
    held = workspace_sum(held, aligned_count<S>(d), aligned_count<S>(table_size));
    tail = workspace_sum(aligned_count<S>(2 * d), inner(nn::linear_workspace_size<S, 2 * hidden, hidden>(1)));
    plan_table = workspace_sum(aligned_count<S>(ksteps, d), workspace_max(inner(Block::modulate_workspace_size(ksteps)),
                                                                         inner(Final::modulate_workspace_size(ksteps))));
  }
  const std::size_t encode = workspace_sum(aligned_count<S>(max_cond_tokens, d),
                                           workspace_max(inner(BevEncoder::workspace_size()), context_ws, tail));
  // The reverse loop: the model output, then the model (its input, the tokens, then the embedder,
  // a block or the final layer) or the scheduler's step.
  std::size_t block = 0;
  if constexpr (Config::caf) {
    block = Block::modulated_workspace_size(nn::Batch{k, n}, max_cond_tokens);
  } else {
    block = Block::modulated_workspace_size(nn::Batch{k, n});
  }
  const std::size_t model = workspace_sum(aligned_count<S>(kx), aligned_count<S>(kn, d),
                                          workspace_max(inner(nn::linear_workspace_size<S, 2, hidden>(kn)), inner(block),
                                                        inner(Final::modulated_workspace_size(nn::Batch{k, n}))));
  const std::size_t step = exponential_integrator ? 0 : aligned_count<S>(kx);  // DDIM's x0 (eta 0)
  const std::size_t loop = workspace_sum(aligned_count<S>(kx), workspace_max(model, step));
  return workspace_sum(slack, held, workspace_max(encode, plan_table, loop));
}

template <class Config>
Status Policy<Config>::prepare_schedule(Schedule& s, S sigma, const PolicyOptions& o) noexcept {
  s.sigma_start = sigma;
  s.evaluated = 0;
  s.first_step = 0;
  s.start_scale = S(1);
  const auto ve_sigma = [](float acp) {
    const auto a = static_cast<S>(acp);
    return std::sqrt((S(1) - a) / a);
  };
  if constexpr (exponential_integrator) {
    diffusion::TrainSchedule<1000> train;
    VDT_TRY(train.configure(o.betas));
    // t_start: the largest t whose VE sigma is at most sigma (the sigmas rise with t).
    int t_start = -1;
    for (int t = 0; t < train.num_train_timesteps; ++t) {
      if (ve_sigma(train.alphas_cumprod[static_cast<std::size_t>(t)]) <= sigma) t_start = t;
    }
    if (t_start < steps) {
      return Status(Errc::invalid_argument, "planner: sigma_start ", static_cast<double>(sigma), " reaches timestep ", t_start,
                    " of the training schedule, fewer than the ", steps, " steps (Config::steps) need");
    }
    for (int i = 0; i < steps; ++i) s.timesteps[static_cast<std::size_t>(i)] = t_start * (steps - i) / steps;
    VDT_TRY(s.scheduler.set_order(o.order));
    VDT_TRY(s.scheduler.set_vp(train, Span<const int>(s.timesteps.data(), ksteps), diffusion::FinalSigmas::zero));
    s.evaluated = steps;
    const Span<const S> sig = s.scheduler.sigmas();
    for (std::size_t i = 0; i < sig.size(); ++i) s.sigmas[i] = sig[i];
  } else {
    diffusion::DdimConfig cfg;
    static_cast<diffusion::BetaConfig&>(cfg) = o.betas;
    cfg.prediction_type = diffusion::PredictionType::sample;
    cfg.clip_sample = false;
    cfg.set_alpha_to_one = true;
    cfg.timestep_spacing = diffusion::TimestepSpacing::leading;
    cfg.steps_offset = 0;
    VDT_TRY(s.scheduler.configure(cfg));
    VDT_TRY(s.scheduler.set_timesteps(steps));
    const int total = s.scheduler.num_steps();
    int first = 0;
    while (first < total && !(s.scheduler.step_descriptor(first).sigma <= sigma)) ++first;
    if (first == total) {
      return Status(Errc::invalid_argument, "planner: no DDIM step of ", total, " has a VE sigma at most sigma_start ",
                    static_cast<double>(sigma), " (the smallest is ",
                    static_cast<double>(s.scheduler.step_descriptor(total - 1).sigma), ")");
    }
    s.first_step = first;
    s.evaluated = total - first;
    const Span<const int> ts = s.scheduler.timesteps();
    for (int i = 0; i < s.evaluated; ++i) {
      s.timesteps[static_cast<std::size_t>(i)] = ts[static_cast<std::size_t>(first + i)];
      s.sigmas[static_cast<std::size_t>(i)] = s.scheduler.step_descriptor(first + i).sigma;
    }
    s.sigmas[static_cast<std::size_t>(s.evaluated)] = S(0);  // set_alpha_to_one: the last step lands on x0
    s.start_scale = std::sqrt(static_cast<S>(s.scheduler.alphas_cumprod()[static_cast<std::size_t>(ts[static_cast<std::size_t>(first)])]));
  }
  // The per-step tables: t_emb of every evaluated step, and with CAF (c = t_emb or 0, the scene
  // does not enter c) every block's and the final layer's modulation.
  Workspace<S> ws(Span<S>(prepare_scratch_.data(), prepare_scratch_.size()));
  const std::size_t rows = static_cast<std::size_t>(s.evaluated);
  if constexpr (Config::tse) {
    Span<S> t;
    VDT_TRY(ws.take(rows, t, "planner timesteps"));
    for (std::size_t i = 0; i < rows; ++i) t[i] = static_cast<S>(s.timesteps[i]);
    VDT_TRY(denoiser.t_embedder.forward(Span<const S>(t), Span<S>(s.temb.data(), rows * d), ws));
  }
  if constexpr (Config::caf) {
    Span<S> c;
    VDT_TRY(ws.take(rows, d, c, "planner conditioning rows"));
    for (std::size_t i = 0; i < rows * d; ++i) c[i] = Config::tse ? s.temb[i] : S(0);
    VDT_TRY(modulation_table(Span<const S>(c), rows, s.modulation.data(), ws));
  }
  return {};
}

// Every block's and the final layer's chunks of the c rows [rows x d] into a table (layout above).
template <class Config>
Status Policy<Config>::modulation_table(Span<const S> c, std::size_t rows, S* table, Workspace<S>& ws) const noexcept {
  for (std::size_t b = 0; b < denoiser.blocks.size(); ++b) {
    VDT_TRY(denoiser.blocks[b].modulate(c, rows, Span<S>(table + b * block_table, rows * kChunks * d), ws));
  }
  return denoiser.final_layer.modulate(c, rows, Span<S>(table + static_cast<std::size_t>(depth) * block_table, rows * 2 * d),
                                       ws);
}

template <class Config>
Status Policy<Config>::prepare(const PolicyOptions& options) noexcept {
  prepared_ = false;
  PolicyOptions o = options;
  if (o.start_timestep != -1) {
    // The start timestep policy: sigma_start := ve_sigma(t) of the same float32 table the
    // schedules read, so t_start below is t itself.
    diffusion::TrainSchedule<1000> train;
    VDT_TRY(train.configure(o.betas).append(" (PolicyOptions::betas)"));
    if (o.start_timestep < 0 || o.start_timestep >= train.num_train_timesteps) {
      return Status(Errc::out_of_range, "planner: start_timestep = ", o.start_timestep, " is outside 0..",
                    train.num_train_timesteps - 1, " (the training timesteps; -1 uses sigma_start)");
    }
    const auto a = static_cast<S>(train.alphas_cumprod[static_cast<std::size_t>(o.start_timestep)]);
    o.sigma_start = static_cast<double>(std::sqrt((S(1) - a) / a));
  }
  if (!std::isfinite(o.sigma_start) || !(o.sigma_start > 0)) {
    return Status(Errc::invalid_argument, "planner: sigma_start = ", o.sigma_start, " must be finite and > 0");
  }
  if (!std::isfinite(o.renoise_sigma)) {
    return Status(Errc::invalid_argument, "planner: renoise_sigma = ", o.renoise_sigma, " must be finite (< 0: sigma_start)");
  }
  for (std::size_t i = 0; i < 2; ++i) {
    if (!std::isfinite(path_mean[i])) {
      return Status(Errc::not_finite, "planner: path_mean[", i, "] = ", static_cast<double>(path_mean[i]), " is not finite");
    }
    if (!std::isfinite(path_std[i]) || !(path_std[i] > S(0))) {
      return Status(Errc::invalid_argument, "planner: path_std[", i, "] = ", static_cast<double>(path_std[i]),
                    " must be finite and > 0");
    }
  }
  const double renoise = o.renoise_sigma < 0 ? o.sigma_start : o.renoise_sigma;
  const S sigma = static_cast<S>(o.sigma_start);
  const S sigma_b = static_cast<S>(std::sqrt(o.sigma_start * o.sigma_start + renoise * renoise));
  VDT_TRY(prepare_schedule(schedules_[0], sigma, o).append(" (the single schedule, sigma_start ", o.sigma_start, ")"));
  VDT_TRY(prepare_schedule(schedules_[1], sigma_b, o)
              .append(" (the renoised schedule, sqrt(sigma_start^2 + renoise_sigma^2) = ", static_cast<double>(sigma_b), ")"));
  renoise_sigma_ = static_cast<S>(renoise);
  prepared_ = true;
  return {};
}

template <class Config>
Status Policy<Config>::check_bev(const Inputs& in) const noexcept {
  const bool grid = !in.bev_grid.empty(), tokens = !in.bev_tokens.empty();
  if (grid == tokens) {
    return Status(Errc::invalid_argument, grid ? "planner inputs: both bev_grid and bev_tokens are given; give one"
                                               : "planner inputs: neither bev_grid nor bev_tokens is given");
  }
  if (grid) {
    VDT_TRY(bev::detail::check_grid_size(in.bev_grid.size(), Config::bev_channels, Config::bev_nx, Config::bev_ny,
                                         "planner inputs"));
    return bev::detail::find_non_finite(in.bev_grid.data(), 0, Config::bev_channels, Config::bev_nx, Config::bev_ny, 0,
                                        Config::bev_nx, 0, Config::bev_ny, "planner inputs");
  }
  VDT_TRY(check_extents(in.bev_tokens.size(), static_cast<std::size_t>(bev_tokens), d, "planner inputs: bev_tokens"));
  return check_finite(in.bev_tokens, "planner inputs: bev_tokens", d);
}

template <class Config>
Status Policy<Config>::check_context(const Inputs& in, bool values) const noexcept {
  if constexpr (Config::context == ContextSource::structured) {
    if (in.response == nullptr) {
      return Status(Errc::invalid_argument, "planner inputs: no response (the policy's context is structured: a vlm::Response)");
    }
    if (!in.context_embeddings.empty() || in.context_count != 0) {
      return Status(Errc::invalid_argument,
                    "planner inputs: context_embeddings are given, the policy's context is structured (a vlm::Response)");
    }
    const Response& r = *in.response;
    if (r.num_detections > Config::max_detections) {
      return Status(Errc::out_of_range, "planner inputs: response num_detections is ", r.num_detections, ", its capacity is ",
                    Config::max_detections);
    }
    if (static_cast<std::size_t>(r.advice.speed) >= vlm::num_speeds) {
      return Status(Errc::out_of_range, "planner inputs: response advice.speed is ", static_cast<unsigned>(r.advice.speed),
                    ", not one of the ", vlm::num_speeds);
    }
    if (static_cast<std::size_t>(r.advice.direction) >= vlm::num_directions) {
      return Status(Errc::out_of_range, "planner inputs: response advice.direction is ",
                    static_cast<unsigned>(r.advice.direction), ", not one of the ", vlm::num_directions);
    }
    // Every detection's feature row once (class, size dims, NaN or infinity by field), as the encoder reads it.
    for (std::size_t i = 0; values && i < r.num_detections; ++i) {
      S row[vlm::num_detection_features];
      VDT_TRY(vlm::detection_features(r.detections[i], i, row).append(" (planner inputs: response)"));
    }
    return {};
  } else {
    if (in.response != nullptr) {
      return Status(Errc::invalid_argument,
                    "planner inputs: a response is given, the policy's context is external (context_embeddings)");
    }
    if (in.context_count == 0) {
      return Status(Errc::invalid_argument, "planner inputs: context_count is 0 (the external context needs >= 1 embedding)");
    }
    if (in.context_count > max_input_context_tokens) {
      return Status(Errc::capacity_exceeded, "planner inputs: context_count ", in.context_count, " exceeds the ",
                    max_input_context_tokens, " context tokens the policy holds (1 + Config::max_detections)");
    }
    VDT_TRY(check_extents(in.context_embeddings.size(), in.context_count, static_cast<std::size_t>(Config::context_in_dim),
                          "planner inputs: context_embeddings"));
    if (!values) return {};
    return check_finite(in.context_embeddings, "planner inputs: context_embeddings",
                        static_cast<std::size_t>(Config::context_in_dim));
  }
}

template <class Config>
Status Policy<Config>::check_inputs(const Inputs& in) const noexcept {
  if (in.proposal.size() != sample_size) {
    if (in.proposal.size() % 2 != 0) {
      return Status(Errc::shape_mismatch, "proposal has ", in.proposal.size(), " values, not whole (x, y) waypoints; the policy plans ",
                    waypoints);
    }
    return Status(Errc::shape_mismatch, "proposal has ", in.proposal.size() / 2, " waypoints, the policy plans ", waypoints);
  }
  // Extents and presence first (root causes), then the values.
  const bool grid = !in.bev_grid.empty(), tokens = !in.bev_tokens.empty();
  if (grid == tokens) VDT_TRY(check_bev(in));
  if (grid) {
    VDT_TRY(bev::detail::check_grid_size(in.bev_grid.size(), Config::bev_channels, Config::bev_nx, Config::bev_ny,
                                         "planner inputs"));
  } else {
    VDT_TRY(check_extents(in.bev_tokens.size(), static_cast<std::size_t>(bev_tokens), d, "planner inputs: bev_tokens"));
  }
  VDT_TRY(check_context(in, false));
  // Then the values: NaN or infinity in the proposal, the BEV input, the context.
  VDT_TRY(check_finite(in.proposal, "proposal", 2));
  VDT_TRY(check_bev(in));
  return check_context(in, true);
}

template <class Config>
Status Policy<Config>::check_plan(const Plan& out) const noexcept {
  VDT_TRY(check_prepared());
  if (out.waypoints.size() != sample_size) {
    return Status(Errc::shape_mismatch, "planner output: waypoints has ", out.waypoints.size(), " values, ", waypoints,
                  " waypoints need ", sample_size);
  }
  if (!out.trajectory.empty() && out.trajectory.size() < trajectory_size()) {
    return Status(Errc::shape_mismatch, "planner output: trajectory has ", out.trajectory.size(), " values, it needs ",
                  trajectory_size(), " (trajectory_size())");
  }
  return {};
}

template <class Config>
Status Policy<Config>::encode_bev(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  VDT_TRY(check_extents(tokens.size(), static_cast<std::size_t>(bev_tokens), d, "planner BEV tokens output"));
  VDT_TRY(check_bev(in));
  return bev_stage(in, tokens, ws);
}

template <class Config>
Status Policy<Config>::bev_stage(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  if (!in.bev_grid.empty()) {
    VDT_TRY(bev.forward(in.bev_grid, tokens, ws));
  } else {
    for (std::size_t i = 0; i < tokens.size(); ++i) tokens[i] = in.bev_tokens[i];
  }
  for (std::size_t i = 0; i < tokens.size(); ++i) tokens[i] += bev_pos_embed[i];
  return {};
}

template <class Config>
Expected<std::size_t> Policy<Config>::encode_context(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  VDT_TRY(check_context(in));
  if (tokens.size() < max_context_tokens * d) {
    return Status(Errc::shape_mismatch, "planner context tokens output has ", tokens.size(), " values, it needs ",
                  max_context_tokens, " x ", hidden);
  }
  return context_stage(in, tokens, ws);
}

template <class Config>
Expected<std::size_t> Policy<Config>::context_stage(const Inputs& in, Span<S> tokens, Workspace<S>& ws) const noexcept {
  ScopedMark<S> scope(ws);
  Span<S> raw = tokens;
  if constexpr (Config::cap) VDT_TRY(ws.take(max_input_context_tokens, d, raw, "planner context tokens before CAP"));
  std::size_t count = 0;
  if constexpr (Config::context == ContextSource::structured) {
    VDT_ASSIGN_OR_RETURN(count, context.forward(*in.response, raw, ws));
  } else {
    count = in.context_count;
    VDT_TRY(context.forward(in.context_embeddings, count, raw.subspan(0, count * d), ws));
  }
  if constexpr (Config::cap) {
    const std::size_t p = static_cast<std::size_t>(Config::context_tokens);
    VDT_TRY(vlm::contextual_average_pool(Span<const S>(raw.data(), count * d), count, d, p, tokens.subspan(0, p * d)));
    return p;
  } else {
    return count;
  }
}

template <class Config>
Status Policy<Config>::run(const Inputs& in, std::size_t k, bool renoised, NoiseRef noise, Span<S> out_k,
                           const Plan& best_out, Workspace<S>& ws, CostRef cost, std::size_t* best) const noexcept {
  const Schedule& sch = schedule(renoised);
  const std::size_t kx = k * sample_size, rows = static_cast<std::size_t>(sch.evaluated);
  const bool want_trajectory = !best_out.trajectory.empty();
  ScopedMark<S> scope(ws);
  Span<S> x, traj, kv, c_cond, table;
  VDT_TRY(ws.take(kx, x, "planner sample"));
  if (want_trajectory) VDT_TRY(ws.take(rows + 1, kx, traj, "planner trajectory"));
  std::array<nn::KvCache<S>, static_cast<std::size_t>(depth)> caches{};
  if constexpr (Config::caf) {
    VDT_TRY(ws.take(static_cast<std::size_t>(depth), Block::kv_cache_size(max_cond_tokens), kv, "planner condition K/V"));
  } else {
    VDT_TRY(ws.take(d, c_cond, "planner pooled condition"));
    VDT_TRY(ws.take(table_size, table, "planner modulation table"));
  }

  // 1-3. The condition tokens [B ; S'] and, with CAF, every block's K/V of them once per plan;
  // without CAF, c_cond = cond_proj([mean(B) ; mean(S')]).
  {
    ScopedMark<S> encode(ws);
    Span<S> cond;
    VDT_TRY(ws.take(max_cond_tokens, d, cond, "planner condition tokens"));
    const std::size_t tb = static_cast<std::size_t>(bev_tokens);
    VDT_TRY(bev_stage(in, cond.subspan(0, tb * d), ws));
    std::size_t nctx = 0;
    VDT_ASSIGN_OR_RETURN(nctx, context_stage(in, cond.subspan(tb * d, max_context_tokens * d), ws));
    const std::size_t nc = tb + nctx;
    if constexpr (Config::caf) {
      const std::size_t per = Block::kv_cache_size(nc);
      for (std::size_t b = 0; b < caches.size(); ++b) {
        caches[b] = nn::KvCache<S>{kv.subspan(b * per, per), 0, 1};
        VDT_TRY(denoiser.blocks[b].precompute(Span<const S>(cond.data(), nc * d), nn::Batch{1, nc}, caches[b], ws));
      }
    } else {
      Span<S> pooled;
      VDT_TRY(ws.take(2 * d, pooled, "planner pooled BEV and context"));
      for (std::size_t c = 0; c < d; ++c) {
        S sb = 0, sc = 0;
        for (std::size_t r = 0; r < tb; ++r) sb += cond[r * d + c];
        for (std::size_t r = tb; r < nc; ++r) sc += cond[r * d + c];
        pooled[c] = sb / static_cast<S>(tb);
        pooled[d + c] = sc / static_cast<S>(nctx);
      }
      VDT_TRY(cond_proj.forward(Span<const S>(pooled), 1, c_cond, ws));
    }
  }
  // Without CAF, c = t_emb + c_cond depends on the scene: the whole plan's modulation as one
  // product per block (each adaLN weight read once per plan).
  if constexpr (!Config::caf) {
    ScopedMark<S> mods(ws);
    Span<S> c;
    VDT_TRY(ws.take(rows, d, c, "planner conditioning rows"));
    for (std::size_t s = 0; s < rows; ++s) {
      for (std::size_t i = 0; i < d; ++i) c[s * d + i] = (Config::tse ? sch.temb[s * d + i] : S(0)) + c_cond[i];
    }
    VDT_TRY(modulation_table(Span<const S>(c), rows, table.data(), ws));
  }
  const S* mod = nullptr;
  if constexpr (Config::caf) {
    mod = sch.modulation.data();
  } else {
    mod = table.data();
  }

  // 4. The start: z_prop (repr, normalised) read as the VE state; re-noised items add
  // renoise_sigma * eps_k (fill call k); the VP schedulers scale by sqrt(acp).
  const S* mean = path_mean.data();
  const S* sd = path_std.data();
  Span<S> z = x.subspan(0, sample_size);
  to_repr(Config::path, in.proposal, z);
  normalise(z, mean, sd);
  for (std::size_t item = 1; item < k; ++item) {
    for (std::size_t i = 0; i < sample_size; ++i) x[item * sample_size + i] = z[i];
  }
  if (renoised) {
    Span<S> eps;
    ScopedMark<S> draw(ws);
    VDT_TRY(ws.take(sample_size, eps, "planner start noise"));
    for (std::size_t item = 0; item < k; ++item) {
      VDT_TRY(noise.fill(noise.self, eps));
      VDT_TRY(check_finite(Span<const S>(eps), "planner start noise", 2));
      for (std::size_t i = 0; i < sample_size; ++i) x[item * sample_size + i] += renoise_sigma_ * eps[i];
    }
  }
  if (want_trajectory) {
    for (std::size_t i = 0; i < kx; ++i) traj[i] = x[i];
  }
  if constexpr (!exponential_integrator) {
    for (std::size_t i = 0; i < kx; ++i) x[i] = sch.start_scale * x[i];
    if (want_trajectory) {
      for (std::size_t i = 0; i < kx; ++i) traj[i] = x[i] / sch.start_scale;
    }
  }

  // 5. The reverse process; the scheduler is copied so that plan() stays const and re-entrant.
  Scheduler scheduler = sch.scheduler;
  const nn::Batch batch{k, n};
  const auto model = [&](Span<const S> xs, const diffusion::Step<S>& st, Span<S> out, Workspace<S>& w) -> Status {
    const std::size_t s = static_cast<std::size_t>(st.index - sch.first_step);
    Span<S> xin, h;
    VDT_TRY(w.take(kx, xin, "planner model input"));
    if constexpr (exponential_integrator) {
      const S scale = S(1) / std::sqrt(S(1) + st.sigma * st.sigma);  // the VP input of the VE state
      for (std::size_t i = 0; i < kx; ++i) xin[i] = xs[i] * scale;
    } else {
      for (std::size_t i = 0; i < kx; ++i) xin[i] = xs[i];
    }
    VDT_TRY(w.take(k * n, d, h, "planner waypoint tokens"));
    VDT_TRY(denoiser.x_embedder.forward(Span<const S>(xin), k * n, h, w));
    for (std::size_t r = 0; r < k * n; ++r) {
      const S* pos = denoiser.pos_embed.data() + (r % n) * d;
      for (std::size_t i = 0; i < d; ++i) h[r * d + i] += pos[i];
    }
    for (std::size_t b = 0; b < denoiser.blocks.size(); ++b) {
      const nn::Modulation<S> m{Span<const S>(mod + b * block_table + s * kChunks * d, kChunks * d), 0};
      if constexpr (Config::caf) {
        VDT_TRY(denoiser.blocks[b].forward(h, batch, m, caches[b], w));
      } else {
        VDT_TRY(denoiser.blocks[b].forward(h, batch, m, w));
      }
    }
    const nn::Modulation<S> m{Span<const S>(mod + static_cast<std::size_t>(depth) * block_table + s * 2 * d, 2 * d), 0};
    VDT_TRY(denoiser.final_layer.forward(Span<const S>(h), batch, m, out, w));
    if (want_trajectory) {
      for (std::size_t i = 0; i < kx; ++i) traj[(s + 1) * kx + i] = out[i];
    }
    return {};
  };
  detail::NoNoise<S> no_noise;  // eta 0: the loop draws nothing
  diffusion::DenoiseOptions options;
  options.first_step = sch.first_step;
  options.eta = 0;
  options.batch_size = k;
  VDT_TRY(diffusion::denoise(scheduler, model, no_noise, x, ws, options));

  // 6. Back to absolute metres, the cost, the chosen sample.
  for (std::size_t item = 0; item < k; ++item) {
    Span<S> xi = x.subspan(item * sample_size, sample_size);
    unnormalise(xi, mean, sd);
    from_repr(Config::path, Span<const S>(xi), out_k.subspan(item * sample_size, sample_size));
  }
  std::size_t chosen = 0;
  if (cost.eval != nullptr) {
    S least = 0;
    for (std::size_t item = 0; item < k; ++item) {
      S value = 0;
      VDT_TRY(cost.eval(cost.self, Span<const S>(out_k.data() + item * sample_size, sample_size), value)
                  .append(" (the cost of sample ", item, ")"));
      if (!std::isfinite(value)) {
        return Status(Errc::not_finite, "plan_batch: the cost of sample ", item, " is ", static_cast<double>(value));
      }
      if (item == 0 || value < least) {
        least = value;
        chosen = item;
      }
    }
  }
  if (best != nullptr) *best = chosen;
  if (best_out.waypoints.data() != out_k.data() + chosen * sample_size) {
    for (std::size_t i = 0; i < sample_size; ++i) best_out.waypoints[i] = out_k[chosen * sample_size + i];
  }
  if (want_trajectory) {
    for (std::size_t r = 0; r <= rows; ++r) {
      Span<S> row = traj.subspan(r * kx + chosen * sample_size, sample_size);
      unnormalise(row, mean, sd);
      from_repr(Config::path, Span<const S>(row), best_out.trajectory.subspan(r * sample_size, sample_size));
    }
  }
  return {};
}

}  // namespace vdt::planner
