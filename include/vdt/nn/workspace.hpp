// vdt/nn/workspace.hpp - the memory of the nn blocks: their weights (Params) and the scratch a
// forward pass borrows from its caller (vdt::Workspace, core/workspace.hpp).
#pragma once

#include <array>
#include <cstddef>

#include "vdt/core/workspace.hpp"

namespace vdt::nn {

// Weight storage: plain aligned arrays (not fixed-size Eigen matrices, which Eigen refuses above
// EIGEN_STACK_ALLOCATION_LIMIT), so a module of any size can live in static or heap memory.
template <class S, std::size_t N>
struct alignas(64) Params {
  std::array<S, N> v{};
  constexpr S* data() noexcept { return v.data(); }
  constexpr const S* data() const noexcept { return v.data(); }
  constexpr S& operator[](std::size_t i) noexcept { return v[i]; }
  constexpr const S& operator[](std::size_t i) const noexcept { return v[i]; }
  static constexpr std::size_t size() noexcept { return N; }
  static Params filled(S value) noexcept {
    Params p;
    p.v.fill(value);
    return p;
  }
};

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
