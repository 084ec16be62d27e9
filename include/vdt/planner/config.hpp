// vdt/planner/config.hpp - the planner's compile-time configuration (derive from DefaultConfig and
// override what changes, as nn::DiTConfig is used), its run-time options, and the sizes derived
// from it with readable static_asserts (docs/planner.md).
//
//   struct Mine : vdt::planner::DefaultConfig { static constexpr bool cap = false; };
//   auto policy = std::make_unique<vdt::planner::Policy<Mine>>();
//
// The switches are the paper's ablation (VDT-Auto §IV-D, Table II): TSE (timestep embedding),
// CAF (cross-attention fusion of the BEV and context tokens), CAP (contextual average pooling of
// the context tokens) and BFC (BEV feature compression). Every combination is a working model;
// docs/planner.md says how each one changes the graph.
#pragma once

#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "vdt/diffusion/betas.hpp"
#include "vdt/diffusion/exponential_integrator.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/vlm/response.hpp"

namespace vdt::planner {

// How the path is represented to the denoiser: absolute waypoints, or deltas r_j = a_j - a_{j-1}
// with a_{-1} = (0, 0) (the ego origin); the inverse of deltas is the cumulative sum.
enum class PathRepr : std::uint8_t { absolute, deltas };
// Where the context tokens come from: a parsed vlm::Response (StructuredContextEncoder) or
// embeddings made elsewhere [count x context_in_dim] (ExternalContextEncoder).
enum class ContextSource : std::uint8_t { structured, external };
// The reverse process: the paper's exponential integrator on a VP schedule's VE sigmas (set_vp),
// or diffusers' DDIM with sample prediction.
enum class SchedulerKind : std::uint8_t { exponential_integrator, ddim };

struct DefaultConfig {
  using scalar = float;
  using storage = nn::Owned;  // or nn::Borrowed (views into a bound file)
  // path
  static constexpr int waypoints = 6;  // 0.5 s .. 3 s
  static constexpr PathRepr path = PathRepr::deltas;
  // denoiser (a DiT over the waypoint tokens)
  static constexpr int hidden = 128, heads = 4, depth = 4, mlp_hidden = 512, frequency_embedding_size = 256;
  // BEV grid (C, X, Y) and the BFC token grid
  static constexpr int bev_channels = 64, bev_nx = 200, bev_ny = 200;
  static constexpr int bev_token_h = 10, bev_token_w = 10;  // BFC on
  static constexpr int max_bev_tokens_without_bfc = 1024;   // BFC off attends to every cell
  // context
  static constexpr ContextSource context = ContextSource::structured;
  static constexpr int context_in_dim = 0;                  // external only
  static constexpr std::size_t max_detections = 32;         // the Response's capacity; also bounds the
                                                            // external count (1 + max_detections)
  static constexpr int context_tokens = 16;                 // CAP's P
  // switches (paper Table II)
  static constexpr bool tse = true, caf = true, cap = true, bfc = true;
  // reverse process
  static constexpr SchedulerKind scheduler = SchedulerKind::exponential_integrator;
  static constexpr int steps = 10;     // EI: network evaluations; DDIM: set_timesteps(steps)
  static constexpr int max_batch = 16;  // plan_batch capacity K
};

// Run-time options of Policy::prepare(): the start policy and the scheduler parameters that are
// not sizes (diffusers' field names stay in BetaConfig).
struct PolicyOptions {
  double sigma_start = 0.5;     // the proposal's noise level, normalised units (the fitted sigma_VLM)
  int start_timestep = -1;      // >= 0: start at this training timestep instead: sigma_start := ve_sigma(t)
                                // (from the float32 alphas_cumprod, in the scalar type); -1: use sigma_start
  double renoise_sigma = -1;    // < 0: = sigma_start. plan(noise) / plan_batch add renoise_sigma * eps
  diffusion::IntegratorOrder order = diffusion::IntegratorOrder::second;
  diffusion::BetaConfig betas{};  // the training schedule (diffusers' default linear 1e-4 .. 0.02, T = 1000)
};

namespace detail {

// The sizes every planner type derives from a Config, and the checks that tie the sub-configs
// together, each naming the field and why.
template <class Config>
struct Derived {
  using S = typename Config::scalar;
  static_assert(std::is_floating_point_v<S>, "planner::Config: scalar is float or double");
  static_assert(nn::is_storage_v<typename Config::storage>,
                "planner::Config: storage is vdt::nn::Owned or vdt::nn::Borrowed");
  static_assert(Config::waypoints >= 1 && static_cast<std::size_t>(Config::waypoints) <= vlm::Response<>::max_waypoints,
                "planner::Config: waypoints must be 1..vlm::Response<>::max_waypoints (16): the proposal is a "
                "Response path");
  static_assert(Config::hidden > 0 && Config::heads > 0 && Config::hidden % Config::heads == 0,
                "planner::Config: heads must divide hidden");
  static_assert(Config::depth >= 1 && Config::depth <= 64, "planner::Config: depth is 1..64 blocks");
  static_assert(Config::mlp_hidden > 0, "planner::Config: mlp_hidden is positive");
  static_assert(!Config::tse || Config::frequency_embedding_size >= 2,
                "planner::Config: frequency_embedding_size is at least 2 (TSE on)");
  static_assert(Config::bev_channels > 0 && Config::bev_nx > 0 && Config::bev_ny > 0,
                "planner::Config: bev_channels, bev_nx and bev_ny are positive");
  static_assert(!Config::bfc || (Config::bev_token_h >= 1 && Config::bev_token_w >= 1 &&
                                 Config::bev_token_h <= Config::bev_nx && Config::bev_token_w <= Config::bev_ny),
                "planner::Config: the BFC token grid bev_token_h x bev_token_w is non-empty and no finer than "
                "bev_nx x bev_ny");
  static_assert(Config::bfc || static_cast<long long>(Config::bev_nx) * Config::bev_ny <= Config::max_bev_tokens_without_bfc,
                "planner::Config: BFC off attends to every BEV cell: bev_nx * bev_ny must be <= "
                "max_bev_tokens_without_bfc (the default 200 x 200 grid needs BFC)");
  static_assert(Config::context != ContextSource::external || Config::context_in_dim > 0,
                "planner::Config: context_in_dim > 0 for ContextSource::external");
  static_assert(!Config::cap || Config::context_tokens >= 1, "planner::Config: context_tokens (CAP's P) is >= 1");
  static_assert(Config::steps >= 1 && Config::steps <= 1000, "planner::Config: steps is 1..1000");
  static_assert(Config::max_batch >= 1 && Config::max_batch <= 4096, "planner::Config: max_batch is 1..4096");

  static constexpr int waypoints = Config::waypoints;
  static constexpr std::size_t sample_size = 2 * static_cast<std::size_t>(Config::waypoints);
  static constexpr int bev_token_h = Config::bfc ? Config::bev_token_h : Config::bev_nx;
  static constexpr int bev_token_w = Config::bfc ? Config::bev_token_w : Config::bev_ny;
  static constexpr int bev_tokens = bev_token_h * bev_token_w;
  // Context tokens before CAP: the advice and the detections, or as many external embeddings.
  static constexpr std::size_t max_input_context_tokens = 1 + Config::max_detections;
  // After CAP (the P pooled tokens) or without it (every input token).
  static constexpr std::size_t max_context_tokens =
      Config::cap ? static_cast<std::size_t>(Config::context_tokens) : max_input_context_tokens;
  static constexpr std::size_t max_cond_tokens = static_cast<std::size_t>(bev_tokens) + max_context_tokens;
};

}  // namespace detail

}  // namespace vdt::planner
