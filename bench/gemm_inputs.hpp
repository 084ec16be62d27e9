// Inputs shared by the GEMM benchmarks: the same seeded matrices for Eigen and for the peer.
#pragma once

#include <Eigen/Core>
#include <vdt/core/random.hpp>

namespace vdt_bench {

struct GemmInputs {
  Eigen::MatrixXf a, b, c;
  explicit GemmInputs(int n) : a(n, n), b(n, n), c(n, n) {
    vdt::PhiloxStream rng(static_cast<std::uint64_t>(n));
    for (Eigen::Index i = 0; i < a.size(); ++i) a.data()[i] = rng.normal<float>();
    for (Eigen::Index i = 0; i < b.size(); ++i) b.data()[i] = rng.normal<float>();
    c.setZero();
  }
};

// FLOPs of one n x n x n product, for the GFLOP/s column of BENCHMARKS.md.
inline double gemm_flops(int n) { return 2.0 * n * n * n; }

}  // namespace vdt_bench
