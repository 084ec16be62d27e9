// vdt/core/workspace.hpp - the scratch memory a call borrows from its caller.
//
// vdt never allocates on a hot path: a forward pass or a denoising loop that needs intermediate
// buffers takes 64-byte-aligned pieces from one Span the caller lends as a Workspace, sized by the
// callee's constexpr workspace_size(...) helper (so firmware can place it statically). A Mark
// restores the workspace when a sub-step is done with its pieces. nn and diffusion share it.
//   std::vector<float> scratch(Block::workspace_size(tokens, cond_tokens));
//   vdt::Workspace<float> ws(scratch);
//   VDT_TRY(block.forward(x, c, ws));
#pragma once

#include <cstddef>
#include <cstdint>

#include "vdt/core/checks.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"

namespace vdt {

// Every piece starts on a 64-byte boundary (an AVX-512 register, a cache line).
inline constexpr std::size_t kWorkspaceAlign = 64;

// Scalars a request of n scalars may use up, alignment included. Like every size helper of nn
// (workspace_size(), kv_cache_size()) it saturates: extents whose sizes overflow give SIZE_MAX,
// which no buffer has and no Workspace satisfies (check_workspace_size() says so as a Status).
template <class S>
constexpr std::size_t aligned_count(std::size_t n) noexcept {
  return round_up_sat(n, kWorkspaceAlign / sizeof(S));
}
// aligned_count of a [rows x cols] piece.
template <class S>
constexpr std::size_t aligned_count(std::size_t rows, std::size_t cols) noexcept {
  return aligned_count<S>(mul_sat(rows, cols));
}
// The sum of a size helper's pieces, saturating.
template <class... N>
constexpr std::size_t workspace_sum(std::size_t first, N... rest) noexcept {
  std::size_t total = first;
  ((total = add_sat(total, static_cast<std::size_t>(rest))), ...);
  return total;
}

// The most any of several pieces needs, for pieces used one after another (each restored before
// the next is taken): their sizes take the maximum where workspace_sum adds them.
template <class... N>
constexpr std::size_t workspace_max(std::size_t first, N... rest) noexcept {
  std::size_t most = first;
  ((most = static_cast<std::size_t>(rest) > most ? static_cast<std::size_t>(rest) : most), ...);
  return most;
}

// A size helper's result before it is allocated: capacity_exceeded when it is past max_elements,
// which is what a saturated (overflowing) size is.
//   VDT_TRY(check_workspace_size(Block::workspace_size(rows), "DiT workspace"));
inline Status check_workspace_size(std::size_t scalars, const char* what) noexcept {
  if (scalars <= max_elements) return {};
  return Status(Errc::capacity_exceeded, what, ": ", scalars, " scalars exceed the limit of ", max_elements,
                " (the extents it was sized for overflow)");
}

// Room for the Workspace to align its start: every workspace_size() helper includes it.
template <class S>
constexpr std::size_t workspace_slack() noexcept {
  return kWorkspaceAlign / sizeof(S);
}

template <class S>
class Workspace {
 public:
  explicit Workspace(Span<S> memory) noexcept : memory_(memory) {
    // Skip to the first aligned element.
    const auto address = reinterpret_cast<std::uintptr_t>(memory.data());
    const std::size_t misalign = address % kWorkspaceAlign;
    skip_ = misalign == 0 ? 0 : (kWorkspaceAlign - misalign) / sizeof(S);
    if (skip_ > memory.size()) skip_ = memory.size();
    used_ = skip_;
  }

  // n scalars, aligned; capacity_exceeded (naming who asked) when the workspace is too small.
  Status take(std::size_t n, Span<S>& out, const char* what) noexcept {
    const std::size_t need = aligned_count<S>(n);  // saturates: a huge n fails below
    if (need > memory_.size() - used_) {
      return Status(Errc::capacity_exceeded, "workspace: ", what, " needs ", need, " more scalars, ",
                    memory_.size() - used_, " of ", memory_.size(), " are left (size it with workspace_size())");
    }
    out = Span<S>(memory_.data() + used_, n);
    used_ += need;
    high_water_ = used_ > high_water_ ? used_ : high_water_;
    return {};
  }

  // A [rows x cols] piece, its size checked: capacity_exceeded when rows x cols overflows.
  Status take(std::size_t rows, std::size_t cols, Span<S>& out, const char* what) noexcept {
    std::size_t n = 0;
    if (!checked_mul(rows, cols, n)) {
      return Status(Errc::capacity_exceeded, "workspace: ", what, " needs ", rows, " x ", cols,
                    " scalars, which overflows");
    }
    return take(n, out, what);
  }

  // The position to come back to; restore() frees every piece taken since.
  struct Mark {
    std::size_t used;
  };
  Mark mark() const noexcept { return {used_}; }
  void restore(Mark m) noexcept { used_ = m.used; }

  std::size_t capacity() const noexcept { return memory_.size(); }
  // The most this workspace has held, alignment padding included: what workspace_size() must cover.
  std::size_t high_water() const noexcept { return high_water_; }

 private:
  Span<S> memory_;
  std::size_t skip_ = 0;
  std::size_t used_ = 0;
  std::size_t high_water_ = 0;
};

// Restores a workspace mark at the end of a scope.
template <class S>
class ScopedMark {
 public:
  explicit ScopedMark(Workspace<S>& ws) noexcept : ws_(ws), mark_(ws.mark()) {}
  ~ScopedMark() { ws_.restore(mark_); }
  ScopedMark(const ScopedMark&) = delete;
  ScopedMark& operator=(const ScopedMark&) = delete;

 private:
  Workspace<S>& ws_;
  typename Workspace<S>::Mark mark_;
};

}  // namespace vdt
