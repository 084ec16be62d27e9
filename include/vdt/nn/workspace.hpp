// vdt/nn/workspace.hpp - the memory of the nn blocks: their weights (Params, nn/params.hpp) and the
// scratch a forward pass borrows from its caller (vdt::Workspace, core/workspace.hpp).
#pragma once

#include <cstddef>

#include "vdt/core/workspace.hpp"
#include "vdt/nn/params.hpp"

namespace vdt::nn {

// The arena is core's; nn code names it unqualified.
using vdt::aligned_count;
using vdt::check_workspace_size;
using vdt::kWorkspaceAlign;
using vdt::ScopedMark;
using vdt::Workspace;
using vdt::workspace_slack;
using vdt::workspace_max;
using vdt::workspace_sum;

}  // namespace vdt::nn
