// vdt/detail/gemm_kernels.hpp - the register-tile kernels behind nn/gemm.hpp and the attention's
// softmax, on Eigen's packet primitives, and the call into Eigen's blocked GEMM.
//
// Internal: included by vdt/nn/gemm.hpp (the public products: linear_nt, gemm) and
// vdt/nn/attention.hpp. Every use of Eigen::internal sits behind EIGEN_VERSION_AT_LEAST(3, 4, 0)
// (the packet API these kernels are written against, as Eigen 3.4 documents it in
// Eigen/src/Core/GenericPacketMath.h); before 3.4, or with VDT_NN_PLAIN_KERNELS=1, the same
// functions are plain loops: slower, equally correct, and the test suite runs them
// (nn.plain_kernels). The layouts (panel width, score padding) follow the kernels, so every
// translation unit of a program must see the same VDT_NN_PLAIN_KERNELS.
#pragma once

#include "vdt/detail/internal_header.hpp"

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include <Eigen/Core>

#ifndef VDT_NN_PLAIN_KERNELS
#define VDT_NN_PLAIN_KERNELS 0
#endif

#if EIGEN_VERSION_AT_LEAST(3, 4, 0) && !VDT_NN_PLAIN_KERNELS
#define VDT_NN_EIGEN_PACKETS 1
#else
#define VDT_NN_EIGEN_PACKETS 0
#endif

// Eigen's packet types are vector types with attributes, which GCC warns about when they are
// template arguments (Eigen's own headers are system headers and do not warn).
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wignored-attributes"
#endif

namespace vdt::nn::detail {

// Scalars per SIMD register (1 for the plain loops).
#if VDT_NN_EIGEN_PACKETS
template <class S>
inline constexpr int packet_size = Eigen::internal::packet_traits<S>::size;
// Rows per register tile of the panel product: MR x 2 packet accumulators, 16 of 32 AVX-512 or
// NEON registers, 12 of 16 with SSE or AVX2 (with the two packets of B and the broadcast of A).
inline constexpr int kPackedRows = EIGEN_ARCH_DEFAULT_NUMBER_OF_REGISTERS >= 32 ? 8 : 6;
#else
template <class S>
inline constexpr int packet_size = 1;
inline constexpr int kPackedRows = 4;
#endif

// Columns per panel of a packed Linear weight: two packets (the plain loops keep 16 bytes' worth
// of columns, which compilers vectorise).
template <class S>
inline constexpr int panel_columns = packet_size<S> > 1 ? 2 * packet_size<S> : static_cast<int>(16 / sizeof(S));

// C (+)= A B^T for few rows, straight from the row-major operands: dot products against B's rows,
// B read once for all rows (Eigen's public dot, vectorised in every version).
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

// The plain C [m x n] (+)= A [m x k] B [k x n], rows of B streamed against broadcasts of A.
template <class S>
void plain_nn(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
              Eigen::Index ldb, S* c, Eigen::Index ldc, bool accumulate) noexcept {
  for (Eigen::Index i = 0; i < m; ++i) {
    S* ci = c + i * ldc;
    if (!accumulate) {
      for (Eigen::Index j = 0; j < n; ++j) ci[j] = S(0);
    }
    for (Eigen::Index p = 0; p < k; ++p) {
      const S aip = a[i * lda + p];
      const S* bp = b + p * ldb;
      for (Eigen::Index j = 0; j < n; ++j) ci[j] += aip * bp[j];
    }
  }
}

#if VDT_NN_EIGEN_PACKETS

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
  // The last k % U depths, counted to U - 1 so that GCC sees the loop's bound (from k alone it
  // warned -Waggressive-loop-optimizations of an index overflow after 2^62 steps).
  for (int u = 0; u + 1 < U && p + u < k; ++u) step(acc[0], p + u);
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

// The last NC (< the smallest packet) columns, one scalar sum per output, in the order of the
// packet tiles (p = 0 .. k - 1, then onto c). Rows go in groups of 8 so that 8 x NC independent
// sums, held in registers, hide the multiply-add latency: a row at a time is a dependent chain
// (4 cycles a step), which made the last of 625 columns a quarter of a 1152 x 256 product.
template <class S, int NC>
void small_nn_last_columns(Eigen::Index m, Eigen::Index k, const S* a, Eigen::Index lda, const S* b, Eigen::Index ldb,
                           S* c, Eigen::Index ldc, bool accumulate) noexcept {
  constexpr int R = 8;
  Eigen::Index i = 0;
  const auto rows = [&](auto group) {
    constexpr int G = decltype(group)::value;
    S sum[G][NC] = {};
    for (Eigen::Index p = 0; p < k; ++p) {
      const S* bp = b + p * ldb;
      for (int r = 0; r < G; ++r) {
        const S aip = a[(i + r) * lda + p];
        for (int t = 0; t < NC; ++t) sum[r][t] += aip * bp[t];
      }
    }
    for (int r = 0; r < G; ++r) {
      S* ci = c + (i + r) * ldc;
      for (int t = 0; t < NC; ++t) ci[t] = accumulate ? ci[t] + sum[r][t] : sum[r][t];
    }
  };
  for (; i + R <= m; i += R) rows(std::integral_constant<int, R>{});
  for (; i < m; ++i) rows(std::integral_constant<int, 1>{});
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
    // Fewer columns than the smallest packet: 1 to 3.
    const Eigen::Index rest = n - j;
    if (rest == 1) return small_nn_last_columns<S, 1>(m, k, a, lda, b + j, ldb, c + j, ldc, accumulate);
    if (rest == 2) return small_nn_last_columns<S, 2>(m, k, a, lda, b + j, ldb, c + j, ldc, accumulate);
    small_nn_last_columns<S, 3>(m, k, a, lda, b + j, ldb, c + j, ldc, accumulate);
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

// One panel of a packed weight: c [m x panel_columns] (+)= a [m x k] panel [k x panel_columns].
template <class S>
void panel_product(Eigen::Index m, Eigen::Index k, const S* a, Eigen::Index lda, const S* panel, S* c, Eigen::Index ldc,
                   bool accumulate) noexcept {
  small_nn_columns<S, 2>(m, k, a, lda, panel, panel_columns<S>, c, ldc, accumulate);
}

// Each row of scores [rows x keys] (stride ld, a whole number of packets) becomes
// exp(row - its maximum) by Eigen's vectorised exp, exactly 0 for a hidden key (-inf) and for
// the padding past the keys; sums[i] = row i's sum, or -inf when every key of row i is hidden
// (the caller says why). The padding lanes are replaced by -inf in registers (no narrow stores
// before a wide load, which would stall it).
template <class S>
void softmax_exp_rows(S* scores, std::size_t rows, std::size_t keys, std::size_t ld, S* sums) noexcept {
  using Eigen::internal::padd;
  using Eigen::internal::pandnot;
  using Eigen::internal::pcmp_eq;
  using Eigen::internal::pexp;
  using Eigen::internal::ploadu;
  using Eigen::internal::pmax;
  using Eigen::internal::pset1;
  using Eigen::internal::pstoreu;
  using Eigen::internal::psub;
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr std::size_t L = static_cast<std::size_t>(packet_size<S>);
  const S neg_inf = -std::numeric_limits<S>::infinity();
  const P p_neg_inf = pset1<P>(neg_inf);
  const std::size_t last = ld - L;
  const P in_row = Eigen::internal::pcmp_lt(Eigen::internal::plset<P>(S(0)), pset1<P>(static_cast<S>(keys - last)));
  const auto load = [&](const S* row, std::size_t j) {
    const P x = ploadu<P>(row + j);
    return j == last ? Eigen::internal::pselect(in_row, x, p_neg_inf) : x;
  };
  for (std::size_t i = 0; i < rows; ++i) {
    S* row = scores + i * ld;
    P pm = p_neg_inf;
    for (std::size_t j = 0; j < ld; j += L) pm = pmax(pm, load(row, j));
    const S max = Eigen::internal::predux_max(pm);
    if (max == neg_inf) {
      sums[i] = neg_inf;
      continue;
    }
    const P pmax_row = pset1<P>(max);
    P sum = pset1<P>(S(0));
    for (std::size_t j = 0; j < ld; j += L) {
      const P x = load(row, j);
      const P e = pandnot(pexp(psub(x, pmax_row)), pcmp_eq(x, p_neg_inf));
      pstoreu(row + j, e);
      sum = padd(sum, e);
    }
    sums[i] = Eigen::internal::predux(sum);
  }
}

// C [m x n] += A [m x k] op(B) through Eigen 3.4's blocked kernel (internal::
// general_matrix_matrix_product, the code behind `c.noalias() += a * b`), with its packing
// buffers block_a [kc x mc] and block_b [kc x nc] given (from a Workspace) so it allocates
// nothing. C is row-major, so Eigen runs the transposed product C^T = op(B)^T A^T: n rows, m columns.
template <class S>
class WorkspaceBlocking : public Eigen::internal::level3_blocking<S, S> {
 public:
  // Eigen's own choice of blocks for this product and this machine's caches, clamped to the
  // buffers' capacity (m, n are the rows and columns as Eigen's column-major kernel sees them).
  WorkspaceBlocking(S* a, S* b, Eigen::Index k, Eigen::Index m, Eigen::Index n, Eigen::Index kc_max, Eigen::Index mc_max,
                    Eigen::Index nc_max) noexcept {
    this->m_blockA = a;
    this->m_blockB = b;
    Eigen::internal::computeProductBlockingSizes<S, S, 1, Eigen::Index>(k, m, n, Eigen::Index(1));
    this->m_kc = k < kc_max ? k : kc_max;
    this->m_mc = m < mc_max ? m : mc_max;
    this->m_nc = n < nc_max ? n : nc_max;
  }
};

template <class S>
void eigen_gemm(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b, Eigen::Index ldb,
                bool transpose_b, S* c, Eigen::Index ldc, S* block_a, S* block_b, Eigen::Index kc, Eigen::Index mc,
                Eigen::Index nc) noexcept {
  WorkspaceBlocking<S> blocking(block_a, block_b, k, n, m, kc, mc, nc);
  using Eigen::ColMajor;
  using Eigen::RowMajor;
  if (transpose_b) {  // B^T: B [n x k] row-major is a column-major [k x n]
    Eigen::internal::general_matrix_matrix_product<Eigen::Index, S, RowMajor, false, S, ColMajor, false, RowMajor,
                                                   1>::run(m, n, k, a, lda, b, ldb, c, 1, ldc, S(1), blocking);
  } else {
    Eigen::internal::general_matrix_matrix_product<Eigen::Index, S, RowMajor, false, S, RowMajor, false, RowMajor,
                                                   1>::run(m, n, k, a, lda, b, ldb, c, 1, ldc, S(1), blocking);
  }
}

// The direct convolution's register tile (nn/conv.hpp): acc [MR output pixels x 2 packets of
// output channels] += every tap's input value times the tap's weights, for `channels` input
// channels and the kernel rows [ky0, ky1). Per tap, two packets of packed weights (one block of
// nn::PackedConvWeights, at channel 0 row 0 tap 0) against broadcasts of the MR pixels' inputs:
// MR x 2 independent FMAs, as in the panel product. `in` is the first pixel's input at (channel
// 0, row ky0, tap 0); channels lie `plane` apart, kernel rows `row_step`, taps `dilation`, pixels
// `stride`. acc_io holds the MR pixels' 2 L sums, pixel after pixel.
template <class S, int MR, int K, int Stride, int Dilation>
void conv_tile(const S* in, std::ptrdiff_t plane, std::ptrdiff_t row_step, std::ptrdiff_t stride_,
               std::ptrdiff_t dilation_, int channels, int ky0, int ky1, const S* w, S* acc_io) noexcept {
  // Stride and Dilation 0: the run-time values (1 and 2 are compile-time, so the broadcasts
  // address with constant offsets: with run-time ones GCC ran out of registers in the loop).
  const std::ptrdiff_t stride = Stride > 0 ? Stride : stride_, dilation = Dilation > 0 ? Dilation : dilation_;
  using P = typename Eigen::internal::packet_traits<S>::type;
  using Eigen::internal::pmadd;
  using Eigen::internal::ploadu;
  using Eigen::internal::pset1;
  using Eigen::internal::pstoreu;
  constexpr int L = packet_size<S>, NB = 2 * L;
  const int steps = channels * (ky1 - ky0) * K;
  if (steps <= 0) return;
  P acc[MR][2];
  for (int i = 0; i < MR; ++i) {
    acc[i][0] = ploadu<P>(acc_io + i * NB);
    acc[i][1] = ploadu<P>(acc_io + i * NB + L);
  }
  // One loop over every tap of every kernel row of every channel, a tap per step: GCC spilled
  // accumulators around nested loops, and, unrolling a loop over a row's K taps, loaded every
  // tap's weights first.
  const int per_channel = ky1 - ky0;
  std::ptrdiff_t at = 0;                                          // the tap's input
  std::ptrdiff_t wat = static_cast<std::ptrdiff_t>(ky0) * K * NB;  // its weights
  const std::ptrdiff_t next_row = row_step - K * dilation;
  const std::ptrdiff_t next_channel = plane - static_cast<std::ptrdiff_t>(per_channel) * row_step;
  const std::ptrdiff_t next_weights = static_cast<std::ptrdiff_t>(K - per_channel) * K * NB;
  for (int t = 0, kx = 0, ky = 0; t < steps; ++t) {
    const P w0 = ploadu<P>(w + wat), w1 = ploadu<P>(w + wat + L);
    const S* px = in + at;
    for (int i = 0; i < MR; ++i) {
      const P b = pset1<P>(px[i * stride]);
      acc[i][0] = pmadd(b, w0, acc[i][0]);
      acc[i][1] = pmadd(b, w1, acc[i][1]);
    }
    at += dilation;
    wat += NB;
    if (++kx == K) {
      kx = 0;
      at += next_row;
      if (++ky == per_channel) {
        ky = 0;
        at += next_channel;
        wat += next_weights;
      }
    }
  }
  for (int i = 0; i < MR; ++i) {
    pstoreu(acc_io + i * NB, acc[i][0]);
    pstoreu(acc_io + i * NB + L, acc[i][1]);
  }
}

// y [channels x pixels] (row stride ldy) = the transpose of acc [pixels x 2 L] (pixel after pixel):
// L x L blocks through registers (Eigen's ptranspose) when every channel of the block is wanted,
// the rest one value at a time. Not on 64-byte packets: GCC 12 warns inside its AVX-512
// intrinsics (-Wuninitialized on _mm512_unpacklo_pd) when Eigen's 8 x 8 double transpose inlines.
template <class S>
void store_channels(const S* acc, int pixels, int channels, S* y, std::size_t ldy) noexcept {
  using P = typename Eigen::internal::packet_traits<S>::type;
  constexpr int L = packet_size<S>, NB = 2 * L;
  int i = 0;
  if constexpr (sizeof(P) <= 32) {
    for (; channels == NB && i + L <= pixels; i += L) {
      for (int half = 0; half < 2; ++half) {
        Eigen::internal::PacketBlock<P, L> block;
        for (int r = 0; r < L; ++r) block.packet[r] = Eigen::internal::ploadu<P>(acc + (i + r) * NB + half * L);
        Eigen::internal::ptranspose(block);
        for (int r = 0; r < L; ++r) {
          Eigen::internal::pstoreu(y + static_cast<std::size_t>(half * L + r) * ldy + static_cast<std::size_t>(i), block.packet[r]);
        }
      }
    }
  }
  for (int t = 0; t < channels; ++t) {
    for (int j = i; j < pixels; ++j) y[static_cast<std::size_t>(t) * ldy + static_cast<std::size_t>(j)] = acc[j * NB + t];
  }
}

#else  // the plain loops

template <class S, int K>
Eigen::Index gemm_small_nt_tiles(Eigen::Index, Eigen::Index, const S*, const S*, S*, Eigen::Index, bool) noexcept {
  return 0;  // the caller's gemm_small_nt does every column
}

template <class S>
void gemm_small_nn(Eigen::Index m, Eigen::Index n, Eigen::Index k, const S* a, Eigen::Index lda, const S* b,
                   Eigen::Index ldb, S* c, Eigen::Index ldc, bool accumulate) noexcept {
  plain_nn(m, n, k, a, lda, b, ldb, c, ldc, accumulate);
}

template <class S>
void panel_product(Eigen::Index m, Eigen::Index k, const S* a, Eigen::Index lda, const S* panel, S* c, Eigen::Index ldc,
                   bool accumulate) noexcept {
  plain_nn(m, Eigen::Index(panel_columns<S>), k, a, lda, panel, Eigen::Index(panel_columns<S>), c, ldc, accumulate);
}

template <class S>
void softmax_exp_rows(S* scores, std::size_t rows, std::size_t keys, std::size_t ld, S* sums) noexcept {
  const S neg_inf = -std::numeric_limits<S>::infinity();
  for (std::size_t i = 0; i < rows; ++i) {
    S* row = scores + i * ld;
    S max = neg_inf;
    for (std::size_t j = 0; j < keys; ++j) max = row[j] > max ? row[j] : max;
    for (std::size_t j = keys; j < ld; ++j) row[j] = S(0);
    if (max == neg_inf) {
      sums[i] = neg_inf;
      continue;
    }
    S sum = 0;
    for (std::size_t j = 0; j < keys; ++j) {
      row[j] = row[j] == neg_inf ? S(0) : std::exp(row[j] - max);
      sum += row[j];
    }
    sums[i] = sum;
  }
}

template <class S, int MR, int K, int /*Stride*/, int /*Dilation*/>
void conv_tile(const S* in, std::ptrdiff_t plane, std::ptrdiff_t row_step, std::ptrdiff_t stride,
               std::ptrdiff_t dilation, int channels, int ky0, int ky1, const S* w, S* acc_io) noexcept {
  constexpr int NB = panel_columns<S>;
  for (int c = 0; c < channels; ++c) {
    for (int ky = ky0; ky < ky1; ++ky) {
      const S* row = in + c * plane + (ky - ky0) * row_step;
      const S* wk = w + static_cast<std::ptrdiff_t>((c * K + ky) * K) * NB;
      for (int kx = 0; kx < K; ++kx) {
        for (int i = 0; i < MR; ++i) {
          const S b = row[kx * dilation + i * stride];
          for (int t = 0; t < NB; ++t) acc_io[i * NB + t] += b * wk[kx * NB + t];
        }
      }
    }
  }
}

template <class S>
void store_channels(const S* acc, int pixels, int channels, S* y, std::size_t ldy) noexcept {
  constexpr int NB = panel_columns<S>;
  for (int t = 0; t < channels; ++t) {
    for (int j = 0; j < pixels; ++j) y[static_cast<std::size_t>(t) * ldy + static_cast<std::size_t>(j)] = acc[j * NB + t];
  }
}

#endif

}  // namespace vdt::nn::detail

#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
