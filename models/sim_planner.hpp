// models/sim_planner.hpp - the configuration of the shipped planner `sim_planner`, trained on the
// synthetic benchmark (docs/sim.md) by tools/train_planner.py with the paper's recipe (docs/training.md),
// and of its four ablation variants (VDT-Auto Table II: TSE, CAF, CAP, BFC each off).
//
//   #include "sim_planner.hpp"            // models/ on the include path
//   #include "sim_planner_weights.hpp"    // the weights compiled in (vdt_embed_weights), or read
//                                         // models/sim_planner.safetensors at run time
//   auto policy = std::make_unique<vdt::planner::Policy<vdt::models::SimPlannerConfig>>();
//   VDT_TRY(vdt::io::bind(*policy, vdt::models::sim_planner_weights::archive, vdt::models::kPolicyPrefix, report));
//
// The weights file holds the policy under "policy." and the noise level it was trained for,
// options.sigma_start (F64 [1]): PolicyOptions::sigma_start. models/MODEL_CARD.md has the data,
// the training, the size and the measured metrics.
#pragma once

#include "vdt/planner/config.hpp"

namespace vdt::models {

struct SimPlannerConfig : vdt::planner::DefaultConfig {
  static constexpr int hidden = 64, heads = 4, depth = 4, mlp_hidden = 256, frequency_embedding_size = 256;
  static constexpr int bev_channels = 8, bev_nx = 50, bev_ny = 50;  // vdt_synth --grid coarse: 2 m cells
  static constexpr int bev_token_h = 10, bev_token_w = 10;          // BFC: 5 x 5 cells a token
  static constexpr int max_bev_tokens_without_bfc = 2500;           // the BFC-off variant: every cell
  static constexpr int context_tokens = 8;                          // CAP's P (scenes have ~5 detections)
  static constexpr int steps = 10;
};

// The ablation (Table II): one switch off each, retrained with the same recipe.
struct SimPlannerNoTse : SimPlannerConfig { static constexpr bool tse = false; };
struct SimPlannerNoCaf : SimPlannerConfig { static constexpr bool caf = false; };
struct SimPlannerNoCap : SimPlannerConfig { static constexpr bool cap = false; };
struct SimPlannerNoBfc : SimPlannerConfig { static constexpr bool bfc = false; };

// Where the weights file keeps the policy and its start noise level.
inline constexpr const char* kPolicyPrefix = "policy.";
inline constexpr const char* kSigmaStartTensor = "options.sigma_start";

}  // namespace vdt::models
