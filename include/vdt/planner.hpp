// vdt/planner.hpp - the planner module: the VDT-Auto policy composed from the BEV compression, the
// VLM context encoder, the DiT blocks and a scheduler (Config, path representation, Policy), the
// noise rule that chooses the policy's noise source from the KS statistics, the paper's loss
// (Eq. 2) and the camera-to-waypoints Pipeline. See docs/planner.md.
#pragma once

#include "vdt/planner/config.hpp"
#include "vdt/planner/loss.hpp"
#include "vdt/planner/noise_choice.hpp"
#include "vdt/planner/path.hpp"
#include "vdt/planner/pipeline.hpp"
#include "vdt/planner/policy.hpp"
