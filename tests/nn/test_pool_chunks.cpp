// nn::adaptive_avg_pool2d on maps wider than its 256-column accumulator chunk: windows that cross
// a chunk edge carry their partial sum from one chunk into the next. The widths elsewhere in the
// suite (24, <= 53, 1, BFC's 200) stay inside one chunk, so this is the multi-chunk path's test.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/core/random.hpp"
#include "vdt/core/span.hpp"
#include "vdt/nn/conv.hpp"

// Everything below in a namespace of its own: test_nn_suite.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_pool_chunks_test {

namespace {

// torch.nn.AdaptiveAvgPool2d's window along one axis: [floor(i in / out), ceil((i + 1) in / out)).
int window_start(int i, int in, int out) { return static_cast<int>(static_cast<long long>(i) * in / out); }
int window_end(int i, int in, int out) {
  return static_cast<int>((static_cast<long long>(i + 1) * in + out - 1) / out);
}

// The window means of x [c, h, w] summed directly (one serial chain per window) in W, and each
// window's mean |x| (for the rounding bound).
template <class S, class W>
void direct_means(const std::vector<S>& x, int c, int h, int w, int ho, int wo, std::vector<W>& mean,
                  std::vector<W>& mean_abs) {
  mean.assign(static_cast<std::size_t>(c * ho * wo), W(0));
  mean_abs = mean;
  for (int ch = 0; ch < c; ++ch) {
    for (int oy = 0; oy < ho; ++oy) {
      for (int ox = 0; ox < wo; ++ox) {
        W sum = 0, abs_sum = 0;
        long long n = 0;
        for (int iy = window_start(oy, h, ho); iy < window_end(oy, h, ho); ++iy) {
          for (int ix = window_start(ox, w, wo); ix < window_end(ox, w, wo); ++ix) {
            const W v = static_cast<W>(x[static_cast<std::size_t>((ch * h + iy) * w + ix)]);
            sum += v;
            abs_sum += std::fabs(v);
            ++n;
          }
        }
        const auto o = static_cast<std::size_t>((ch * ho + oy) * wo + ox);
        mean[o] = sum / static_cast<W>(n);
        mean_abs[o] = abs_sum / static_cast<W>(n);
      }
    }
  }
}

template <class S, class W>
void check_shape(int c, int h, int w, int ho, int wo, std::uint64_t seed) {
  CAPTURE(h);
  CAPTURE(w);
  CAPTURE(ho);
  CAPTURE(wo);
  std::vector<S> x(static_cast<std::size_t>(c * h * w)), y(static_cast<std::size_t>(c * ho * wo), S(-1));
  vdt::PhiloxStream rng(seed);
  for (S& v : x) v = S(1) + rng.normal<S>();  // offset from 0, so a lost partial sum shows in the mean
  REQUIRE(vdt::nn::adaptive_avg_pool2d(vdt::Span<const S>(x), c, h, w, vdt::Span<S>(y), ho, wo).is_ok());
  std::vector<W> want, mean_abs;
  direct_means(x, c, h, w, ho, wo, want, mean_abs);
  const W u = static_cast<W>(std::numeric_limits<S>::epsilon()) / 2;  // S's unit roundoff
  for (std::size_t o = 0; o < y.size(); ++o) {
    const int ox = static_cast<int>(o % static_cast<std::size_t>(wo));
    const int oy = static_cast<int>((o / static_cast<std::size_t>(wo)) % static_cast<std::size_t>(ho));
    const long long n = static_cast<long long>(window_end(oy, h, ho) - window_start(oy, h, ho)) *
                        (window_end(ox, w, wo) - window_start(ox, w, wo));
    // Any order of the n - 1 additions is within (n - 1) u sum|x| of the exact sum (first order),
    // i.e. (n - 1) u mean|x| after the division, plus u |mean| for the division's own rounding;
    // the W reference adds W's much smaller error. A window that lost or doubled a chunk's part
    // is off by O(mean) = O(1), far outside.
    const W tol = static_cast<W>(n) * u * mean_abs[o] + 2 * u * std::fabs(want[o]);
    CAPTURE(o);
    CHECK(std::fabs(static_cast<W>(y[o]) - want[o]) <= tol);
  }
}

TEST_CASE("adaptive_avg_pool2d: windows across the 256-column chunks equal the direct window sums") {
  // w = 600 -> wo = 7: windows [171, 258) and [428, 515) cross the chunk edges 256 and 512, and
  // neighbouring windows overlap; odd h with ho = 4 gives overlapping row bands too.
  check_shape<float, double>(2, 9, 600, 4, 7, 1601);
  check_shape<double, long double>(2, 9, 600, 4, 7, 1602);
  // One window over all three chunks (the carried sum across two edges).
  check_shape<float, double>(1, 3, 600, 1, 1, 1603);
  // Window edges exactly on the chunk edge (w = 512 -> [0, 256), [256, 512)), and more windows
  // than chunk columns would suggest (w = 769, wo = 13: the last chunk holds one column).
  check_shape<float, double>(1, 5, 512, 3, 2, 1604);
  check_shape<float, double>(2, 7, 769, 2, 13, 1605);
}

}  // namespace

}  // namespace nn_pool_chunks_test
