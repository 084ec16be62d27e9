// The cost of success: a chain of nested VDT_TRY calls, as in a forward pass (block -> attention
// -> linear -> kernel), returning vdt::Status{} at every level. "zero-filled status" is the same
// chain with a replica of the pre-0.1 representation (code + a 192-byte message initialised to
// zero on every success), so one run shows what the 4-byte success saves.
#include <cstdint>
#include <cstring>

#include <catch2/catch.hpp>

#include "vdt/core/status.hpp"

namespace {

// The old layout: value-initialising the message on every `ZeroFilled{}` is the cost measured.
struct ZeroFilled {
  vdt::Errc code = vdt::Errc::ok;
  char message[vdt::Status::message_capacity] = {};
  bool is_ok() const noexcept { return code == vdt::Errc::ok; }
};

#define BENCH_TRY(expr)                                    \
  do {                                                     \
    auto bench_try_status_ = (expr);                       \
    if (!bench_try_status_.is_ok()) return bench_try_status_; \
  } while (false)

// Each level is out of line (as the real calls are: a block's forward is not inlined into the
// scheduler's loop) and fails only for a negative input, which the benchmark never passes.
template <class S, int Level>
__attribute__((noinline)) S level(int v) {
  if constexpr (Level == 0) {
    if (v < 0) {
      S s;
      s.code = vdt::Errc::invalid_argument;
      return s;
    }
    return S{};
  } else {
    BENCH_TRY((level<S, Level - 1>(v)));
    BENCH_TRY((level<S, Level - 1>(v + 1)));
    return S{};
  }
}

template <int Level>
__attribute__((noinline)) vdt::Status vdt_level(int v) {
  if constexpr (Level == 0) {
    if (v < 0) return vdt::Status(vdt::Errc::invalid_argument, "v must be >= 0, got ", v);
    return vdt::Status{};
  } else {
    VDT_TRY(vdt_level<Level - 1>(v));
    VDT_TRY(vdt_level<Level - 1>(v + 1));
    return vdt::Status{};
  }
}

}  // namespace

TEST_CASE("cost of success through nested VDT_TRY", "[status]") {
  // 4 levels, two calls each: 31 calls, 31 successes returned per chain.
  volatile int input = 1;
  REQUIRE(vdt_level<4>(input).is_ok());
  REQUIRE(level<ZeroFilled, 4>(input).is_ok());
  // The error path still carries its message up the chain.
  const vdt::Status bad = vdt_level<4>(-5);
  REQUIRE(bad.code() == vdt::Errc::invalid_argument);
  REQUIRE(std::strcmp(bad.message(), "v must be >= 0, got -5") == 0);

  BENCHMARK("vdt::Status, 31 nested calls") { return vdt_level<4>(input).is_ok(); };
  BENCHMARK("zero-filled status, 31 nested calls") { return level<ZeroFilled, 4>(input).is_ok(); };
  BENCHMARK("vdt::Status, error through 5 levels") { return vdt_level<4>(-1).message_size(); };
}
