// vdt/nn/gemm.hpp - the matrix products of the nn blocks, without heap.
//
//   C[m x n] (+)= A[m x k] * B^T   with B [n x k] row-major: torch's Linear weight layout
//   C[m x n] (+)= A[m x k] * B     with B [k x n] row-major
// Every matrix is row-major with a leading dimension (row stride), so head slices of q/k/v
// (columns h*hd .. h*hd+hd of a row-major [tokens x d] matrix) are used in place. Three kernels
// (the register tiles live in vdt/detail/gemm_kernels.hpp):
//   - linear_nt: a Linear's weights packed once (the panel layout below, nn/packed.hpp) through a
//     broadcast register-tile kernel: no per-call packing, no horizontal sums, and no workspace;
//     at d = 128-256 it is faster than Eigen's GEMM at every row count (BENCHMARKS.md).
//   - gemm_small_nn / gemm_small_nt: few-row products straight from the operands (attention's
//     scores and values, unpacked weights).
//   - gemm: Eigen 3.4's blocked kernels (internal::general_matrix_matrix_product, the code behind
//     `c.noalias() += a * b`), which allocate their packing buffers themselves; vdt gives them a
//     blocking whose buffers come from the caller's Workspace, so no product allocates.
// Workspace sizes are exact: gemm_workspace_size(m, n, k) and linear_workspace_size(rows) are what
// those calls take (nothing for products that never pack), plus the Workspace's alignment slack.
#pragma once

#include <cstddef>
#include <cstdint>

#include <Eigen/Core>

#include "vdt/config.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/workspace.hpp"

#include "vdt/detail/gemm_kernels.hpp"

namespace vdt::nn {

// Cache blocks of the product: depth kc, lhs rows mc, rhs columns nc. Fixed so the packing
// buffers have a known size; Eigen loops over blocks for larger operands.
inline constexpr std::ptrdiff_t kGemmKc = 256;
inline constexpr std::ptrdiff_t kGemmMc = 256;
inline constexpr std::ptrdiff_t kGemmNc = 512;

// The most any product needs (its two packing buffers at full blocks, and the slack), for code
// that sizes a workspace before it knows its products. Exact sizes: gemm_workspace_size(m, n, k).
template <class S>
constexpr std::size_t gemm_workspace_size() noexcept {
  return aligned_count<S>(static_cast<std::size_t>(kGemmKc * kGemmMc)) +
         aligned_count<S>(static_cast<std::size_t>(kGemmKc * kGemmNc)) + workspace_slack<S>();
}

enum class Op { none, transpose };

namespace detail {

constexpr std::size_t clamp_block(std::size_t extent, std::ptrdiff_t block) noexcept {
  return extent < static_cast<std::size_t>(block) ? extent : static_cast<std::size_t>(block);
}

// The packing buffers of Eigen's kernel for C [m x n] = A [m x k] op(B), which runs the transposed
// product (n rows, m columns, depth k): lhs kc x mc and rhs kc x nc scalars.
struct GemmBlocks {
  std::size_t kc, mc, nc;
};
constexpr GemmBlocks gemm_blocks(std::size_t m, std::size_t n, std::size_t k) noexcept {
  return {clamp_block(k, kGemmKc), clamp_block(n, kGemmMc), clamp_block(m, kGemmNc)};
}


}  // namespace detail

// Below this many rows a product is a few matrix-vector products: packing B for Eigen's
// blocked kernel would cost more than the arithmetic (a DiT step has 1-8 query rows).
inline constexpr std::ptrdiff_t kGemmSmallRows = 16;

// ---- packed panels ---------------------------------------------------------------------------------------

// The packed layout of a Linear weight W [N x K] (torch's layout): W^T in panels of two SIMD
// packets of columns, panel b holding W[b*NR + t][p] at [p*NR + t], followed by W's rows past the
// last full panel unchanged. It has W's size and puts those rows where torch's layout has them,
// so one pointer serves both parts. A product streams each panel once against broadcast inputs
// and needs no horizontal sums: about twice the throughput of dot products against W's rows.
template <class S>
inline constexpr int panel_width = detail::panel_columns<S>;
template <class S, int N>
inline constexpr int panel_count = N / panel_width<S>;

// Below kGemmSmallRows rows, or without Eigen 3.4's kernels, a product packs nothing.
constexpr bool gemm_packs(std::size_t m) noexcept {
  return VDT_NN_EIGEN_PACKETS && m > static_cast<std::size_t>(kGemmSmallRows);
}

// What gemm(m, n, k, ...) takes from a workspace, with the slack: its two packing buffers, or
// nothing for a product that does not pack. Saturates, like every size helper.
template <class S>
constexpr std::size_t gemm_workspace_size(std::size_t m, std::size_t n, std::size_t k) noexcept {
  if (!gemm_packs(m) || n == 0 || k == 0) return workspace_slack<S>();
  const detail::GemmBlocks b = detail::gemm_blocks(m, n, k);
  return workspace_sum(aligned_count<S>(b.kc, b.mc), aligned_count<S>(b.kc, b.nc), workspace_slack<S>());
}

// C = beta C + A op(B) with beta 0 (overwrite) or 1 (accumulate). m, n, k > 0.
template <class S>
Status gemm(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
            Eigen::Index ldb, Op op_b, S* c, Eigen::Index ldc, bool accumulate, Workspace<S>& ws) noexcept {
  if (m <= 0 || n <= 0 || k <= 0) return {};
  if (!gemm_packs(static_cast<std::size_t>(m))) {
    if (op_b == Op::transpose) {
      detail::gemm_small_nt(m, n, k, a, lda, b, ldb, c, ldc, accumulate);
    } else {
      detail::gemm_small_nn(m, n, k, a, lda, b, ldb, c, ldc, accumulate);
    }
    return {};
  }
#if VDT_NN_EIGEN_PACKETS
  const detail::GemmBlocks blocks =
      detail::gemm_blocks(static_cast<std::size_t>(m), static_cast<std::size_t>(n), static_cast<std::size_t>(k));
  ScopedMark<S> scope(ws);
  Span<S> pack_a, pack_b;
  VDT_TRY(ws.take(blocks.kc, blocks.mc, pack_a, "gemm packing"));
  VDT_TRY(ws.take(blocks.kc, blocks.nc, pack_b, "gemm packing"));
  if (!accumulate) {
    for (Eigen::Index i = 0; i < m; ++i) {
      for (Eigen::Index j = 0; j < n; ++j) c[i * ldc + j] = S(0);
    }
  }
  detail::eigen_gemm<S>(m, n, k, a, lda, b, ldb, op_b == Op::transpose, c, ldc, pack_a.data(), pack_b.data(),
                        static_cast<Eigen::Index>(blocks.kc), static_cast<Eigen::Index>(blocks.mc),
                        static_cast<Eigen::Index>(blocks.nc));
#else
  (void)ws;
#endif
  return {};
}

// The columns of a Linear weight W [N x K] that its packed copy covers (none with
// VDT_NN_PACKED_WEIGHTS=0); the rest are computed from W.
template <class S, int N>
inline constexpr int packed_columns = VDT_NN_PACKED_WEIGHTS ? panel_count<S, N> * panel_width<S> : 0;

// What linear_nt<S, K, N>(rows, ...) takes from a workspace when its weights are packed (or when
// VDT_NN_PACKED_WEIGHTS=0 has no packed copies): the packing of Eigen's GEMM for the columns past
// the last panel at more than kGemmSmallRows rows, otherwise nothing; with the slack.
template <class S, int K, int N>
constexpr std::size_t linear_workspace_size(std::size_t rows) noexcept {
  return gemm_workspace_size<S>(rows, static_cast<std::size_t>(N - packed_columns<S, N>), static_cast<std::size_t>(K));
}

// y [rows x N] (+)= x [rows x K] W^T for a weight W [N x K] (torch's Linear layout): through the
// packed panels of W when `panels` is not null (the layout above), otherwise register tiles (few
// rows) or Eigen's GEMM, and the same for the columns past the last panel, read from w. A weight
// whose packed copy was never built (panels null although VDT_NN_PACKED_WEIGHTS is on) goes
// through the few-row kernels kGemmSmallRows rows at a time: slower, but it takes no more
// workspace than linear_workspace_size says.
template <class S, int K, int N>
Status linear_nt(Eigen::Index rows, const S* x, const S* w, const S* panels, S* y, Eigen::Index ldy,
                 bool accumulate, Workspace<S>& ws) noexcept {
  if (rows <= 0) return {};
  Eigen::Index done = 0;
  if (panels != nullptr) {
    constexpr int W = panel_width<S>;
    for (int b = 0; b < panel_count<S, N>; ++b) {
      detail::panel_product<S>(rows, K, x, K, panels + static_cast<std::ptrdiff_t>(b) * K * W, y + b * W, ldy,
                               accumulate);
    }
    done = panel_count<S, N> * W;
  }
  if (done == N) return {};
  const bool unpacked = panels == nullptr && packed_columns<S, N> > 0;
  if (rows <= kGemmSmallRows || unpacked) {
    for (Eigen::Index r = 0; r < rows; r += kGemmSmallRows) {
      const Eigen::Index m = rows - r < kGemmSmallRows ? rows - r : kGemmSmallRows;
      const S* xr = x + r * K;
      S* yr = y + r * ldy;
      const Eigen::Index tiled = detail::gemm_small_nt_tiles<S, K>(m, N - done, xr, w + done * K, yr + done, ldy, accumulate);
      if (done + tiled < N) {
        detail::gemm_small_nt(m, N - done - tiled, K, xr, K, w + (done + tiled) * K, K, yr + done + tiled, ldy,
                              accumulate);
      }
    }
    return {};
  }
  return gemm<S>(rows, N - done, K, x, K, w + done * K, K, Op::transpose, y + done, ldy, accumulate, ws);
}

}  // namespace vdt::nn
