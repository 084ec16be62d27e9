// vdt/nn/gemm.hpp - the matrix products of the nn blocks, without heap.
//
//   C[m x n] (+)= A[m x k] * B^T   with B [n x k] row-major: torch's Linear weight layout
//   C[m x n] (+)= A[m x k] * B     with B [k x n] row-major
// Every matrix is row-major with a leading dimension (row stride), so head slices of q/k/v
// (columns h*hd .. h*hd+hd of a row-major [tokens x d] matrix) are used in place. Three kernels:
//   - linear_nt: a Linear's weights packed once (the panel layout below, nn/packed.hpp) through a
//     broadcast register-tile kernel (gemm_small_nn): no per-call packing, no horizontal sums;
//     at d = 128-256 it is faster than Eigen's GEMM at every row count (BENCHMARKS.md).
//   - gemm_small_nn / gemm_small_nt: few-row products straight from the operands (attention's
//     scores and values, unpacked weights).
//   - gemm: Eigen 3.4's blocked kernels (internal::general_matrix_matrix_product, the code behind
//     `c.noalias() += a * b`), which allocate their packing buffers themselves; vdt gives them a
//     blocking whose buffers come from the caller's Workspace, so no product allocates.
#pragma once

#include <cstddef>
#include <cstdint>

#include <Eigen/Core>

#include "vdt/config.hpp"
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

// C (+)= A B^T for few rows, straight from the row-major operands: dot products against B's rows,
// B read once for all rows. (A B for few rows is gemm_small_nn below.)
template <class S>
void gemm_small_nt(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
                   Eigen::Index ldb, S* c, Eigen::Index ldc, bool accumulate) noexcept {
  using Vec = Eigen::Matrix<S, Eigen::Dynamic, 1>;
  for (Eigen::Index j = 0; j < n; ++j) {
    const Eigen::Map<const Vec> bj(b + j * ldb, k);
    for (Eigen::Index i = 0; i < m; ++i) {
      const S dot = Eigen::Map<const Vec>(a + i * lda, k).dot(bj);
      c[i * ldc + j] = accumulate ? c[i * ldc + j] + dot : dot;
    }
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

// ---- packed panels ---------------------------------------------------------------------------------------

// The packed layout of a Linear weight W [N x K] (torch's layout): W^T in panels of two SIMD
// packets of columns, panel b holding W[b*NR + t][p] at [p*NR + t], followed by W's rows past the
// last full panel unchanged. It has W's size and puts those rows where torch's layout has them,
// so one pointer serves both parts. A product streams each panel once against broadcast inputs
// and needs no horizontal sums: about twice the throughput of dot products against W's rows.
template <class S>
inline constexpr int panel_width = 2 * Eigen::internal::packet_traits<S>::size;
template <class S, int N>
inline constexpr int panel_count = N / panel_width<S>;

namespace detail {

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"
#endif

// Rows per register tile of gemm_small_nn: MR x 2 packet accumulators, 16 of 32 AVX-512 registers
// (8 of 16 with AVX2 or NEON).
inline constexpr int kPackedRows = EIGEN_ARCH_DEFAULT_NUMBER_OF_REGISTERS >= 32 ? 8 : 4;

// c [MR x NP packets] (+)= a [MR x k] b [k x NP packets]: per depth p, NP loads of b's row and MR
// broadcasts of a's column feed MR * NP independent FMAs.
template <class S, class P, int MR, int NP>
void small_nn_tile(Eigen::Index k, const S* a, Eigen::Index lda, const S* b, Eigen::Index ldb, S* c, Eigen::Index ldc,
                   bool accumulate) noexcept {
  using Eigen::internal::padd;
  using Eigen::internal::pmadd;
  using Eigen::internal::ploadu;
  using Eigen::internal::pset1;
  using Eigen::internal::pstoreu;
  constexpr int L = Eigen::internal::unpacket_traits<P>::size;
  // A small tile has too few accumulators to hide the FMA latency (two units, four cycles): it
  // splits the depth over U partial sums, added at the end.
  constexpr int U = MR * NP >= 8 ? 1 : (8 + MR * NP - 1) / (MR * NP);
  P acc[U][MR][NP];
  for (auto& part : acc) {
    for (auto& r : part) {
      for (P& v : r) v = pset1<P>(S(0));
    }
  }
  const auto step = [&](P(&part)[MR][NP], Eigen::Index p) {
    // B streams from L2: ask for its row 16 depths ahead (an address, never read, so integer
    // arithmetic: past the last row it points beyond B).
    const auto ahead = reinterpret_cast<std::uintptr_t>(b + p * ldb) + static_cast<std::uintptr_t>(16 * ldb) * sizeof(S);
    Eigen::internal::prefetch(reinterpret_cast<const S*>(ahead));
    P bp[NP];
    for (int q = 0; q < NP; ++q) bp[q] = ploadu<P>(b + p * ldb + q * L);
    for (int i = 0; i < MR; ++i) {
      const P ai = pset1<P>(a[i * lda + p]);
      for (int q = 0; q < NP; ++q) part[i][q] = pmadd(ai, bp[q], part[i][q]);
    }
  };
  Eigen::Index p = 0;
  for (; p + U <= k; p += U) {
    for (int u = 0; u < U; ++u) step(acc[u], p + u);
  }
  for (; p < k; ++p) step(acc[0], p);
  for (int i = 0; i < MR; ++i) {
    for (int q = 0; q < NP; ++q) {
      for (int u = 1; u < U; ++u) acc[0][i][q] = padd(acc[0][i][q], acc[u][i][q]);
      S* ci = c + i * ldc + q * L;
      pstoreu(ci, accumulate ? padd(ploadu<P>(ci), acc[0][i][q]) : acc[0][i][q]);
    }
  }
}

// The same for the last rows (fewer than kPackedRows), with a tile of exactly that many rows.
template <class S, class P, int MR, int NP>
void small_nn_tail(Eigen::Index rows, Eigen::Index k, const S* a, Eigen::Index lda, const S* b, Eigen::Index ldb, S* c,
                   Eigen::Index ldc, bool accumulate) noexcept {
  if constexpr (MR > 0) {
    if (rows == MR) return small_nn_tile<S, P, MR, NP>(k, a, lda, b, ldb, c, ldc, accumulate);
    small_nn_tail<S, P, MR - 1, NP>(rows, k, a, lda, b, ldb, c, ldc, accumulate);
  }
}

// Every row of one block of NP packets of columns.
template <class S, int NP, class P = typename Eigen::internal::packet_traits<S>::type>
void small_nn_columns(Eigen::Index m, Eigen::Index k, const S* a, Eigen::Index lda, const S* b, Eigen::Index ldb, S* c,
                      Eigen::Index ldc, bool accumulate) noexcept {
  constexpr int MR = kPackedRows;
  const Eigen::Index full = m / MR * MR;
  for (Eigen::Index i = 0; i < full; i += MR) {
    small_nn_tile<S, P, MR, NP>(k, a + i * lda, lda, b, ldb, c + i * ldc, ldc, accumulate);
  }
  if (full < m) small_nn_tail<S, P, MR - 1, NP>(m - full, k, a + full * lda, lda, b, ldb, c + full * ldc, ldc, accumulate);
}

// The columns from j on that fill packets of P, then of its half (AVX-512 -> AVX -> SSE), then
// one row at a time with the columns' sums side by side.
template <class S, class P>
void small_nn_rest(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
                   Eigen::Index ldb, S* c, Eigen::Index ldc, bool accumulate, Eigen::Index j) noexcept {
  constexpr int L = Eigen::internal::unpacket_traits<P>::size;
  using Half = typename Eigen::internal::unpacket_traits<P>::half;
  for (; j + L <= n; j += L) small_nn_columns<S, 1, P>(m, k, a, lda, b + j, ldb, c + j, ldc, accumulate);
  if (j == n) return;
  if constexpr (Eigen::internal::unpacket_traits<Half>::size < L) {
    small_nn_rest<S, Half>(m, n, k, a, lda, b, ldb, c, ldc, accumulate, j);
  } else {
    const Eigen::Index rest = n - j;
    for (Eigen::Index i = 0; i < m; ++i) {
      S sum[L] = {};
      for (Eigen::Index p = 0; p < k; ++p) {
        const S aip = a[i * lda + p];
        const S* bp = b + p * ldb + j;
        for (Eigen::Index t = 0; t < rest; ++t) sum[t] += aip * bp[t];
      }
      S* ci = c + i * ldc + j;
      for (Eigen::Index t = 0; t < rest; ++t) ci[t] = accumulate ? ci[t] + sum[t] : sum[t];
    }
  }
}

// C [m x n] (+)= A [m x k] B [k x n], every matrix row-major with a leading dimension: blocks of
// two packets of columns, then one, through the register tiles above (B's block stays in L1
// while the row tiles pass), then the columns past the last packet.
template <class S>
void gemm_small_nn(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
                   Eigen::Index ldb, S* c, Eigen::Index ldc, bool accumulate) noexcept {
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr int L = Eigen::internal::packet_traits<S>::size;
  Eigen::Index j = 0;
  for (; j + 2 * L <= n; j += 2 * L) small_nn_columns<S, 2>(m, k, a, lda, b + j, ldb, c + j, ldc, accumulate);
  small_nn_rest<S, P>(m, n, k, a, lda, b, ldb, c, ldc, accumulate, j);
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
    if (op_b == Op::transpose) {
      detail::gemm_small_nt(m, n, k, a, lda, b, ldb, c, ldc, accumulate);
    } else {
      detail::gemm_small_nn(m, n, k, a, lda, b, ldb, c, ldc, accumulate);
    }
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

// y [rows x N] (+)= x [rows x K] W^T for a weight W [N x K] (torch's Linear layout): through the
// packed panels of W when `panels` is not null (the layout above), otherwise register tiles (few
// rows) or Eigen's GEMM, and the same for the columns past the last panel, read from w.
template <class S, int K, int N>
Status linear_nt(Eigen::Index rows, const S* x, const S* w, const S* panels, S* y, Eigen::Index ldy,
                 bool accumulate, Workspace<S>& ws) noexcept {
  if (rows <= 0) return {};
  Eigen::Index done = 0;
  if (panels != nullptr) {
    constexpr int W = panel_width<S>;
    for (int b = 0; b < panel_count<S, N>; ++b) {
      detail::small_nn_columns<S, 2>(rows, K, x, K, panels + static_cast<std::ptrdiff_t>(b) * K * W, W, y + b * W,
                                     ldy, accumulate);
    }
    done = panel_count<S, N> * W;
  }
  if (done == N) return {};
  if (rows <= kGemmSmallRows) {
    done += detail::gemm_small_nt_tiles<S, K>(rows, N - done, x, w + done * K, y + done, ldy, accumulate);
    if (done < N) detail::gemm_small_nt(rows, N - done, K, x, K, w + done * K, K, y + done, ldy, accumulate);
    return {};
  }
  return gemm<S>(rows, N - done, K, x, K, w + done * K, K, Op::transpose, y + done, ldy, accumulate, ws);
}

}  // namespace vdt::nn
