// Machine limits: Eigen float GEMM at 64..512 on one thread and memcpy/memset bandwidth. Every
// other benchmark quotes its FLOP rate or bytes per second as a fraction of these.
#include <string>

#include <catch2/catch.hpp>

#include "bandwidth.hpp"
#include "gemm_inputs.hpp"

TEST_CASE("Eigen float GEMM, one thread", "[machine][gemm]") {
  for (const int n : {64, 128, 256, 512}) {
    vdt_bench::GemmInputs in(n);
    BENCHMARK("eigen gemm " + std::to_string(n)) {
      in.c.noalias() = in.a * in.b;
      return in.c(0, 0);
    };
    // The product is the real one: compare one entry with a plain dot product.
    const double ref = static_cast<double>(in.a.row(1).cast<double>().dot(in.b.col(2).cast<double>()));
    CHECK(static_cast<double>(in.c(1, 2)) == Approx(ref).epsilon(1e-4));
  }
}

TEST_CASE("memory bandwidth, 64 MiB buffers", "[machine][bandwidth]") { vdt_bench::memory_bandwidth_64mib(); }
