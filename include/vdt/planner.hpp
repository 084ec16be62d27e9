// vdt/planner.hpp - the planner module: the VDT-Auto policy composed from the BEV compression, the
// VLM context encoder, the DiT blocks and a scheduler (Config, path representation, Policy). See
// docs/planner.md.
#pragma once

#include "vdt/planner/config.hpp"
#include "vdt/planner/path.hpp"
#include "vdt/planner/policy.hpp"
