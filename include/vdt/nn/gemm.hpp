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
         aligned_count<S>(static_cast<std::size_t>(kGemmKc * kGemmNc)) + workspace_slack<S>();
}

enum class Op { none, transpose };

namespace detail {

template <class S>
class WorkspaceBlocking : public Eigen::internal::level3_blocking<S, S> {
 public:
  // Eigen's own choice of blocks for this product and this machine's caches, clamped to the
  // buffers' capacity. (m, n are the product's rows and columns as Eigen's column-major kernel
  // sees them.)
  WorkspaceBlocking(S* a, S* b, Eigen::Index k, Eigen::Index m, Eigen::Index n) noexcept {
    this->m_blockA = a;
    this->m_blockB = b;
    Eigen::internal::computeProductBlockingSizes<S, S, 1, Eigen::Index>(k, m, n, Eigen::Index(1));
    this->m_kc = k < kGemmKc ? k : kGemmKc;
    this->m_mc = m < kGemmMc ? m : kGemmMc;
    this->m_nc = n < kGemmNc ? n : kGemmNc;
  }
};

}  // namespace detail

// Below this many rows a product is a few matrix-vector products: packing B for Eigen's
// blocked kernel would cost more than the arithmetic (a DiT step has 1-8 query rows).
inline constexpr std::ptrdiff_t kGemmSmallRows = 16;

namespace detail {

// C (+)= A op(B) for few rows, straight from the row-major operands: dot products against B's
// rows (op = transpose, B read once for all rows) or row-times-matrix accumulations (op = none).
template <class S>
void gemm_small(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
                Eigen::Index ldb, Op op_b, S* c, Eigen::Index ldc, bool accumulate) noexcept {
  using Vec = Eigen::Matrix<S, Eigen::Dynamic, 1>;
  if (op_b == Op::transpose) {
    for (Eigen::Index j = 0; j < n; ++j) {
      const Eigen::Map<const Vec> bj(b + j * ldb, k);
      for (Eigen::Index i = 0; i < m; ++i) {
        const S dot = Eigen::Map<const Vec>(a + i * lda, k).dot(bj);
        c[i * ldc + j] = accumulate ? c[i * ldc + j] + dot : dot;
      }
    }
    return;
  }
  for (Eigen::Index i = 0; i < m; ++i) {
    Eigen::Map<Vec> ci(c + i * ldc, n);
    if (!accumulate) ci.setZero();
    for (Eigen::Index p = 0; p < k; ++p) ci += a[i * lda + p] * Eigen::Map<const Vec>(b + p * ldb, n);
  }
}

// Eigen's packet types are vector types with attributes, which GCC warns about when they are
// template arguments (Eigen's own headers are system headers and do not warn).
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"
#endif

// y [rows x n] (+)= x [rows x K] w^T for w [n x K] row-major and few rows, with K a compile-time
// multiple of the SIMD width: 4 x 4 tiles of rows and weight rows, 16 packet accumulators
// reduced at the end, so each loaded packet feeds four FMAs and no FMA waits on another.
// Returns the number of weight rows done (a multiple of 4); the caller finishes the rest.
template <class S, int K>
Eigen::Index gemm_small_nt_tiles(Eigen::Index rows, Eigen::Index n, const S* x, const S* w, S* y, Eigen::Index ldy,
                                 bool accumulate) noexcept {
  using Eigen::internal::pmadd;
  using Eigen::internal::ploadu;
  using Eigen::internal::predux;
  using Eigen::internal::pset1;
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr int L = Eigen::internal::packet_traits<S>::size;
  if constexpr (L == 1 || K % L != 0) {
    return 0;
  } else {
    const Eigen::Index rows4 = rows / 4 * 4, n4 = n / 4 * 4;
    for (Eigen::Index j = 0; j < n4; j += 4) {
      for (Eigen::Index i = 0; i < rows4; i += 4) {
        P acc[4][4];
        for (auto& r : acc) {
          for (P& a : r) a = pset1<P>(S(0));
        }
        for (int p = 0; p < K; p += L) {
          P wv[4], xv[4];
          for (int t = 0; t < 4; ++t) wv[t] = ploadu<P>(w + (j + t) * K + p);
          for (int t = 0; t < 4; ++t) xv[t] = ploadu<P>(x + (i + t) * K + p);
          for (int a = 0; a < 4; ++a) {
            for (int b = 0; b < 4; ++b) acc[a][b] = pmadd(xv[a], wv[b], acc[a][b]);
          }
        }
        for (int a = 0; a < 4; ++a) {
          for (int b = 0; b < 4; ++b) {
            S& out = y[(i + a) * ldy + j + b];
            out = accumulate ? out + predux(acc[a][b]) : predux(acc[a][b]);
          }
        }
      }
      // The last rows % 4 rows of this column block.
      for (Eigen::Index i = rows4; i < rows; ++i) {
        for (int b = 0; b < 4; ++b) {
          P acc = pset1<P>(S(0));
          for (int p = 0; p < K; p += L) acc = pmadd(ploadu<P>(x + i * K + p), ploadu<P>(w + (j + b) * K + p), acc);
          S& out = y[i * ldy + j + b];
          out = accumulate ? out + predux(acc) : predux(acc);
        }
      }
    }
    return n4;
  }
}

#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

}  // namespace detail

// C = beta C + A op(B) with beta 0 (overwrite) or 1 (accumulate). m, n, k > 0.
template <class S>
Status gemm(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
            Eigen::Index ldb, Op op_b, S* c, Eigen::Index ldc, bool accumulate, Workspace<S>& ws) noexcept {
  if (m <= 0 || n <= 0 || k <= 0) return {};
  if (m <= kGemmSmallRows) {
    detail::gemm_small(m, n, k, a, lda, b, ldb, op_b, c, ldc, accumulate);
    return {};
  }
  ScopedMark<S> scope(ws);
  Span<S> pack_a, pack_b;
  VDT_TRY(ws.take(static_cast<std::size_t>(kGemmKc * kGemmMc), pack_a, "gemm packing"));
  VDT_TRY(ws.take(static_cast<std::size_t>(kGemmKc * kGemmNc), pack_b, "gemm packing"));
  if (!accumulate) {
    for (Eigen::Index i = 0; i < m; ++i) {
      for (Eigen::Index j = 0; j < n; ++j) c[i * ldc + j] = S(0);
    }
  }
  // C is row-major, so Eigen runs the transposed product C^T = op(B)^T A^T: n rows, m columns.
  detail::WorkspaceBlocking<S> blocking(pack_a.data(), pack_b.data(), k, n, m);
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
