// vdt/nn/batch.hpp - the extents of a batched call: B independent items of `rows` tokens each.
//
// Every nn block takes its tokens as one row-major [items x rows x D] span (torch's batch_first
// [B, T, D]) with a Batch naming both extents. The row-wise parts of a block (its projections,
// norms, MLP, adaLN) run over all items x rows rows at once, which is where batching saves time:
// each weight is streamed once for the whole batch. Attention never crosses items: each item's
// queries see only its own keys (a loop over items, no [B*T x B*T] mask). A row count converts to
// Batch{1, rows}, so single-item calls read as before:
//   block.forward(x, rows, c, cache, ws);          // one item: x [rows x D], c [D]
//   block.forward(x, {k, rows}, c, cache, ws);     // k items: x [k x rows x D], c [k x D]
#pragma once

#include <cstddef>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"

namespace vdt::nn {

struct Batch {
  std::size_t items = 1;
  std::size_t rows = 0;

  constexpr Batch() noexcept = default;
  // One item of `n_rows` rows (implicit: a row count is a batch of one).
  constexpr Batch(std::size_t n_rows) noexcept : rows(n_rows) {}  // NOLINT(google-explicit-constructor)
  constexpr Batch(std::size_t n_items, std::size_t n_rows) noexcept : items(n_items), rows(n_rows) {}

  // items x rows, saturating (SIZE_MAX when it overflows), like the size helpers.
  constexpr std::size_t tokens() const noexcept { return mul_sat(items, rows); }
};

// invalid_argument for zero items, then check_rows of x [items x rows x cols]: "DiTBlock input
// has zero rows", "... has 1023 elements, expected 24 x 128" (items x rows flattened).
inline Status check_batch(std::size_t size, Batch b, std::size_t cols, const char* what) noexcept {
  if (b.items == 0) return Status(Errc::invalid_argument, what, " has zero items");
  if (b.rows == 0) return Status(Errc::invalid_argument, what, " has zero rows");
  std::size_t n = 0;
  if (!checked_mul(b.items, b.rows, n)) {
    return Status(Errc::capacity_exceeded, what, ": ", b.items, " items x ", b.rows, " rows overflow");
  }
  return check_extents(size, n, cols, what);
}

}  // namespace vdt::nn
