// The memory bandwidth the benchmarks quote bytes per second against: memcpy and memset of 64 MiB,
// beyond any last-level cache here. machine_limits.cpp runs it as the machine's limit, and
// bev_splat.cpp again in its own process, so the splat's bound comes from the same run and load.
#pragma once

#include <cstddef>
#include <cstring>
#include <vector>

#include <catch2/catch.hpp>

namespace vdt_bench {

// Call inside a TEST_CASE: the benchmarks "memcpy 64MiB" and "memset 64MiB", then a check that
// the memset reached the buffer.
inline void memory_bandwidth_64mib() {
  constexpr std::size_t bytes = std::size_t{64} << 20;
  std::vector<unsigned char> src(bytes, 1), dst(bytes, 0);
  BENCHMARK("memcpy 64MiB") {
    std::memcpy(dst.data(), src.data(), bytes);
    return dst[bytes - 1];
  };
  BENCHMARK("memset 64MiB") {
    std::memset(dst.data(), 2, bytes);
    return dst[bytes - 1];
  };
  CHECK(dst[bytes / 2] == 2);
}

}  // namespace vdt_bench
