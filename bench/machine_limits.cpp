// Machine limits: Eigen float GEMM at 64..512 on one thread, memcpy/memset bandwidth of 64 MiB
// (DRAM), and the rate of 4 MiB buffers that stay in the last-level cache (the planner's weights
// per denoising step are ~4.2 MB, so a step streams them from there). Every other benchmark quotes
// its FLOP rate or bytes per second as a fraction of these.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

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

// 4 MiB: past a 1-2 MB L2, inside the L3 (the buffers are touched before timing, and every sample
// repeats the same buffers, so they stay resident). "read" XORs every 64-bit word, which the
// compiler vectorises: one load per 8 bytes and nothing written, like a kernel reading weights.
TEST_CASE("cache-resident bandwidth, 4 MiB buffers", "[machine][bandwidth][l3]") {
  constexpr std::size_t bytes = std::size_t{4} << 20;
  std::vector<std::uint64_t> src(bytes / 8), dst(bytes / 8, 0);
  for (std::size_t i = 0; i < src.size(); ++i) src[i] = i * 0x9E3779B97F4A7C15ull;
  BENCHMARK("memcpy 4MiB (L3)") {
    std::memcpy(dst.data(), src.data(), bytes);
    return dst[dst.size() - 1];
  };
  std::uint64_t want = 0;
  for (const std::uint64_t w : src) want ^= w;
  BENCHMARK("read 4MiB (L3)") {
    std::uint64_t acc = 0;
    for (const std::uint64_t w : src) acc ^= w;
    return acc;
  };
  CHECK(dst == src);
  std::uint64_t got = 0;
  for (const std::uint64_t w : dst) got ^= w;
  CHECK(got == want);
}
