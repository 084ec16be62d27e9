// vdt/nn/gemm.hpp - the matrix products of the nn blocks, on Eigen's GEMM kernels, without heap.
//
// Eigen's general product packs its operands into buffers that it allocates itself (on the stack
// up to EIGEN_STACK_ALLOCATION_LIMIT, on the heap above). vdt calls the same kernels (Eigen 3.4's
// internal::general_matrix_matrix_product, the code behind `c.noalias() += a * b`) with a blocking
// whose packing buffers come from the caller's Workspace, so a product never allocates.
//   C[m x n] (+)= A[m x k] * B^T   with B [n x k] row-major: torch's Linear weight layout
//   C[m x n] (+)= A[m x k] * B     with B [k x n] row-major
// Every matrix is row-major with a leading dimension (row stride), so head slices of q/k/v
// (columns h*hd .. h*hd+hd of a row-major [tokens x d] matrix) are used in place.
#pragma once

#include <cstddef>

#include <Eigen/Core>

#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// Cache blocks of the product: depth kc, lhs rows mc, rhs columns nc. Fixed so the packing
// buffers have a known size; Eigen loops over blocks for larger operands.
inline constexpr std::ptrdiff_t kGemmKc = 256;
inline constexpr std::ptrdiff_t kGemmMc = 256;
inline constexpr std::ptrdiff_t kGemmNc = 512;

// Scalars of workspace one product needs at most (its two packing buffers).
template <class S>
constexpr std::size_t gemm_workspace_size() noexcept {
  return aligned_count<S>(static_cast<std::size_t>(kGemmKc * kGemmMc)) +
         aligned_count<S>(static_cast<std::size_t>(kGemmKc * kGemmNc));
}

enum class Op { none, transpose };

namespace detail {

template <class S>
class WorkspaceBlocking : public Eigen::internal::level3_blocking<S, S> {
 public:
  WorkspaceBlocking(S* a, S* b, Eigen::Index k, Eigen::Index m, Eigen::Index n) noexcept {
    this->m_blockA = a;
    this->m_blockB = b;
    this->m_kc = k < kGemmKc ? k : kGemmKc;
    this->m_mc = m < kGemmMc ? m : kGemmMc;
    this->m_nc = n < kGemmNc ? n : kGemmNc;
  }
};

}  // namespace detail

// C = beta C + A op(B) with beta 0 (overwrite) or 1 (accumulate). m, n, k > 0.
template <class S>
Status gemm(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
            Eigen::Index ldb, Op op_b, S* c, Eigen::Index ldc, bool accumulate, Workspace<S>& ws) noexcept {
  if (m <= 0 || n <= 0 || k <= 0) return {};
  ScopedMark<S> scope(ws);
  Span<S> pack_a, pack_b;
  VDT_TRY(ws.take(static_cast<std::size_t>(kGemmKc * kGemmMc), pack_a, "gemm packing"));
  VDT_TRY(ws.take(static_cast<std::size_t>(kGemmKc * kGemmNc), pack_b, "gemm packing"));
  if (!accumulate) {
    for (Eigen::Index i = 0; i < m; ++i) {
      for (Eigen::Index j = 0; j < n; ++j) c[i * ldc + j] = S(0);
    }
  }
  detail::WorkspaceBlocking<S> blocking(pack_a.data(), pack_b.data(), k, m, n);
  using Eigen::ColMajor;
  using Eigen::RowMajor;
  if (op_b == Op::transpose) {  // B^T: B [n x k] row-major is a column-major [k x n]
    Eigen::internal::general_matrix_matrix_product<Eigen::Index, S, RowMajor, false, S, ColMajor, false, RowMajor,
                                                   1>::run(m, n, k, a, lda, b, ldb, c, 1, ldc, S(1), blocking);
  } else {
    Eigen::internal::general_matrix_matrix_product<Eigen::Index, S, RowMajor, false, S, RowMajor, false, RowMajor,
                                                   1>::run(m, n, k, a, lda, b, ldb, c, 1, ldc, S(1), blocking);
  }
  return {};
}

}  // namespace vdt::nn
