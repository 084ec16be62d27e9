// vdt_demo: the quick-start program. Until the end-to-end planner demo lands it shows what the
// foundation provides: the version, a reproducible Philox sample, and this machine's limits
// (Eigen float GEMM GFLOP/s on one thread, memcpy/memset bandwidth) that benchmarks compare to.
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include <Eigen/Core>
#include <vdt/vdt.hpp>

#include "cli.hpp"

namespace {

constexpr const char* kHelp =
    "usage: vdt_demo [--quick] [--seed N]\n"
    "\n"
    "Prints the vdt version, the first values of the reproducible random stream for a seed,\n"
    "and this machine's limits: Eigen float GEMM throughput (one thread) and memory bandwidth.\n"
    "\n"
    "  --quick   fewer repetitions (about a second instead of several)\n"
    "  --seed N  seed of the random sample (default 2026)\n";

using Clock = std::chrono::steady_clock;

// Best wall time of `reps` runs of f, in seconds: the least disturbed run is the closest to the
// machine's capability.
template <class F>
double best_seconds(int reps, F&& f) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = Clock::now();
    f();
    best = std::min(best, std::chrono::duration<double>(Clock::now() - t0).count());
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  std::uint64_t seed = 2026;
  vdt_examples::Cli cli("vdt_demo", kHelp);
  cli.flag("--quick", quick);
  cli.integer("--seed", seed, 0, UINT64_MAX);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;

  std::printf("vdt %s (C++%ld, Eigen %d.%d.%d, exceptions %s)\n", VDT_VERSION_STRING,
              static_cast<long>(VDT_CPLUSPLUS / 100 % 100), EIGEN_WORLD_VERSION,
              EIGEN_MAJOR_VERSION, EIGEN_MINOR_VERSION, VDT_HAS_EXCEPTIONS ? "on" : "off");

  vdt::PhiloxStream rng(seed);
  std::printf("\nPhilox4x32-10 stream, seed %llu (tools/vdt_random.py gives the same):\n",
              static_cast<unsigned long long>(seed));
  std::printf("  u32     ");
  for (int i = 0; i < 4; ++i) std::printf(" %08x", rng.next_u32());
  std::printf("\n  normal  ");
  for (int i = 0; i < 4; ++i) std::printf(" %+.6f", rng.normal<double>());
  std::printf("\n  uniform ");
  for (int i = 0; i < 4; ++i) std::printf(" %.6f", static_cast<double>(rng.uniform<float>()));
  // Stop before the timings when standard output cannot be written.
  if (std::fflush(stdout) != 0 || std::ferror(stdout) != 0) return vdt_examples::finish("vdt_demo", 0);
  std::printf("\n\nMachine limits (one thread, best of %d; Eigen SIMD: %s):\n", quick ? 3 : 10,
              Eigen::SimdInstructionSetsInUse());

  const int reps = quick ? 3 : 10;
  for (const int n : {64, 256, 512}) {
    std::fprintf(stderr, "  timing GEMM %d...\r", n);
    Eigen::MatrixXf a(n, n), b(n, n), c(n, n);
    for (Eigen::Index i = 0; i < a.size(); ++i) {
      a.data()[i] = rng.normal<float>();
      b.data()[i] = rng.normal<float>();
    }
    // --quick (the test suite's run, also under the sanitizers) times 1/16 of the work per repetition.
    const int inner = std::max(1, (quick ? 1 << 20 : 1 << 24) / (n * n * n / 64));
    const double t = best_seconds(reps, [&] {
      for (int k = 0; k < inner; ++k) c.noalias() = a * b;
    }) / inner;
    std::printf("  Eigen float GEMM %3dx%-3d  %7.1f GFLOP/s\n", n, n,
                2.0 * n * n * n / t * 1e-9);
  }
  constexpr std::size_t bytes = std::size_t{64} << 20;  // well beyond the last-level cache
  std::vector<unsigned char> src(bytes, 1), dst(bytes, 0);
  std::fprintf(stderr, "  timing memcpy...  \r");
  const double t_copy = best_seconds(reps, [&] { std::memcpy(dst.data(), src.data(), bytes); });
  const double t_set = best_seconds(reps, [&] { std::memset(dst.data(), reps, bytes); });
  std::fprintf(stderr, "                   \r");
  std::printf("  memcpy 64 MiB            %7.1f GB/s (bytes copied per second)\n",
              static_cast<double>(bytes) / t_copy * 1e-9);
  std::printf("  memset 64 MiB            %7.1f GB/s\n", static_cast<double>(bytes) / t_set * 1e-9);
  std::printf("\nNext: `cmake --workflow --preset dev` runs the full test suite.\n");
  return vdt_examples::finish("vdt_demo", dst[bytes / 2] == 0 ? 1 : 0);  // the buffers were really written
}
