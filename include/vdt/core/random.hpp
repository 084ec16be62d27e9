// vdt/core/random.hpp - reproducible random numbers: a Philox stream, uniform and normal samples.
//
// std::*_distribution is never used: its output differs between standard libraries. Every step
// below is specified bit for bit, and tools/vdt_random.py (numpy only) mirrors it exactly, so a
// PyTorch reference run can use the very noise a C++ run draws.
//
// The stream (PhiloxStream)
//   key     = {low 32 bits of seed, high 32 bits of seed}
//   counter = {low, high 32 bits of the block index b; low, high 32 bits of the stream id}
//   block b = philox4x32<10>(counter, key) gives words w[4b], w[4b+1], w[4b+2], w[4b+3].
//   Every draw takes the next words of this flat word stream, in order:
//     u32            1 word   w
//     u64            2 words  a | (b << 32)               (the first word is the low half)
//     uniform float  1 word   (w >> 8) * 2^-24             in [0, 1), all 2^24 values equally likely
//     uniform double 2 words  (u64 >> 11) * 2^-53          in [0, 1)
//     normal         4 words, giving two deviates: the first is returned, the second is kept
//                    and returned by the next normal() call (seek() and reseed() drop it).
//
// The normal pair (normal_pair), Box-Muller in double precision:
//   a, b = the two u64 of the four words
//   u1 = ((a >> 11) + 1) * 2^-53 in (0, 1],  u2 = (b >> 11) * 2^-53 in [0, 1)
//   r  = sqrt(-2 * vdt::detail::portable_log(u1))
//   (c, s) = vdt::detail::portable_cos_sin_2pi(u2)          (cos and sin of 2*pi*u2)
//   z0 = r * c,  z1 = r * s;  the float deviates are static_cast<float>(z).
// log and cos/sin are our own, built from +, -, *, / (each rounded once, IEEE 754) and std::frexp
// (exact), because libm and numpy's SIMD kernels differ in the last bit. Their exact operation
// order is written out below and mirrored in tools/vdt_random.py.
//
// Bit-exactness needs IEEE double arithmetic without excess precision (x86-64, AArch64 or a
// soft-float target; not x87) and no -ffast-math. FMA contraction cannot creep in: every product
// that feeds an addition passes through detail::round_here, whatever -ffp-contract says. Tested
// on x86-64 with GCC and clang, with and without -march=native -ffp-contract=fast; other
// architectures follow from IEEE 754 but are not yet tested here.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "vdt/config.hpp"
#include "vdt/core/philox.hpp"

namespace vdt {

// ---- uniform conversions --------------------------------------------------------------------

// [0, 1) from the top 24 bits of one word. The product is exact.
constexpr float uniform_float(std::uint32_t w) noexcept {
  return static_cast<float>(w >> 8) * 0x1p-24f;
}
// [0, 1) from the top 53 bits of a u64. The product is exact.
constexpr double uniform_double(std::uint64_t u) noexcept {
  return static_cast<double>(u >> 11) * 0x1p-53;
}
// (0, 1]: the same 53 bits shifted up by one step, so log() of it is always finite.
constexpr double uniform_double_open0(std::uint64_t u) noexcept {
  return static_cast<double>((u >> 11) + 1U) * 0x1p-53;
}

namespace detail {

// Returns v (float or double) unchanged, but as a value the compiler must have materialised: a multiply whose
// result passes through here can no longer be fused with the add that consumes it (GCC fuses by
// default on FMA targets, and clang's -ffp-contract=fast ignores `#pragma clang fp contract`).
template <class T>
inline T round_here(T v) noexcept {
#if defined(__GNUC__) && (defined(__x86_64__) || (defined(__i386__) && defined(__SSE2_MATH__)))
  __asm__("" : "+x"(v));
#elif defined(__GNUC__) && defined(__aarch64__)
  __asm__("" : "+w"(v));
#elif defined(__GNUC__)
  __asm__("" : "+m"(v));
#else
  volatile T materialised = v;
  v = materialised;
#endif
  return v;
}

// Natural logarithm for positive, finite, normal x.
//   x = m * 2^e with m in [0.5, 1) (std::frexp, exact); if m < sqrt(1/2): m = 2m, e = e - 1
//   f = m - 1 (exact, Sterbenz); s = f / (2 + f); z = s * s
//   p = 1/23; then for k = 10 .. 1: p = p * z + 1/(2k+1)       (Horner, ascending coefficients)
//   log(1 + f) = 2s + (2s * z) * p                             (= 2 atanh(s), |s| < 0.1716)
//   log(x) = e * ln2_hi + (log(1 + f) + e * ln2_lo)            (fdlibm's split of ln 2)
// Accuracy: about 2 ulp (2.02 is the worst found against a 200-bit reference, near sqrt(1/2));
// the truncation error of the series is below 1e-17.
inline double portable_log(double x) noexcept {
  constexpr double kSqrtHalf = 0x1.6a09e667f3bcdp-1;  // sqrt(1/2) rounded
  constexpr double kLn2Hi = 0x1.62e42feep-1;  // fdlibm ln2_hi: e * kLn2Hi is exact
  constexpr double kLn2Lo = 0x1.a39ef35793c76p-33;  // fdlibm ln2_lo = ln 2 - kLn2Hi
  int e = 0;
  double m = std::frexp(x, &e);
  if (m < kSqrtHalf) {
    m = m * 2.0;
    e = e - 1;
  }
  const double f = m - 1.0;
  const double s = f / (2.0 + f);
  const double z = s * s;
  double p = 1.0 / 23.0;
  for (int k = 10; k >= 1; --k) p = round_here(p * z) + 1.0 / static_cast<double>(2 * k + 1);
  const double two_s = 2.0 * s;
  const double log1pf = two_s + round_here((two_s * z) * p);
  const double de = static_cast<double>(e);
  return round_here(de * kLn2Hi) + (log1pf + round_here(de * kLn2Lo));
}

// cos(2*pi*u) and sin(2*pi*u) for u in [0, 1) that is a multiple of 2^-53.
//   t = 4u (exact); k = floor(t + 0.5) (t + 0.5 exact); d = t - k in [-1/2, 1/2] (exact)
//   x = d * (pi/2) with pi/2 rounded to double, so |x| <= pi/4; y = x * x
//   sin x = x + (x * y) * S(y), S = Horner over -1/3!, 1/5!, ..., 1/19! (highest first)
//   cos x = 1 + y * C(y),       C = Horner over -1/2!, 1/4!, ..., 1/20! (highest first)
//   quadrant k mod 4 rotates (cos x, sin x) by k quarter turns (exact sign swaps).
inline std::array<double, 2> portable_cos_sin_2pi(double u) noexcept {
  constexpr double kHalfPi = 0x1.921fb54442d18p+0;  // pi/2 rounded
  // (-1)^(k+1) / (2k+1)! for k = 1..9 and (-1)^k / (2k)! for k = 1..10; every factorial here is
  // exactly representable in double, so each coefficient is one correctly rounded division.
  constexpr double kSin[9] = {-1.0 / 6.0,
                              1.0 / 120.0,
                              -1.0 / 5040.0,
                              1.0 / 362880.0,
                              -1.0 / 39916800.0,
                              1.0 / 6227020800.0,
                              -1.0 / 1307674368000.0,
                              1.0 / 355687428096000.0,
                              -1.0 / 121645100408832000.0};
  constexpr double kCos[10] = {-1.0 / 2.0,
                               1.0 / 24.0,
                               -1.0 / 720.0,
                               1.0 / 40320.0,
                               -1.0 / 3628800.0,
                               1.0 / 479001600.0,
                               -1.0 / 87178291200.0,
                               1.0 / 20922789888000.0,
                               -1.0 / 6402373705728000.0,
                               1.0 / 2432902008176640000.0};
  const double t = u * 4.0;
  const double kd = std::floor(t + 0.5);
  const double d = t - kd;
  const double x = round_here(d * kHalfPi);  // x also feeds the addition in sx
  const double y = x * x;
  double ps = kSin[8];
  for (int i = 7; i >= 0; --i) ps = round_here(ps * y) + kSin[i];
  double pc = kCos[9];
  for (int i = 8; i >= 0; --i) pc = round_here(pc * y) + kCos[i];
  const double sx = x + round_here((x * y) * ps);
  const double cx = 1.0 + round_here(y * pc);
  switch (static_cast<int>(kd) & 3) {
    case 0: return {cx, sx};
    case 1: return {-sx, cx};
    case 2: return {-cx, -sx};
    default: return {sx, -cx};
  }
}

}  // namespace detail

// Two independent standard normal deviates from four stream words (see the header comment).
inline std::array<double, 2> normal_pair(std::uint32_t w0, std::uint32_t w1,
                                                       std::uint32_t w2,
                                                       std::uint32_t w3) noexcept {
  const std::uint64_t a = std::uint64_t{w0} | (std::uint64_t{w1} << 32);
  const std::uint64_t b = std::uint64_t{w2} | (std::uint64_t{w3} << 32);
  const double u1 = uniform_double_open0(a);
  const double u2 = uniform_double(b);
  const double r = std::sqrt(-2.0 * detail::portable_log(u1));
  const std::array<double, 2> cs = detail::portable_cos_sin_2pi(u2);
  return {r * cs[0], r * cs[1]};
}

// A stream of words over Philox4x32-10, addressed as in the header comment. It is small (64
// bytes), copyable, never allocates, and meets the UniformRandomBitGenerator requirements so it
// can drive std::shuffle; use its own uniform()/normal() rather than std distributions.
class PhiloxStream {
 public:
  using result_type = std::uint32_t;

  constexpr explicit PhiloxStream(std::uint64_t seed = 0, std::uint64_t stream = 0) noexcept
      : key_{static_cast<std::uint32_t>(seed), static_cast<std::uint32_t>(seed >> 32)},
        stream_(stream) {}

  static constexpr result_type min() noexcept { return 0; }
  static constexpr result_type max() noexcept { return 0xFFFFFFFFU; }
  result_type operator()() noexcept { return next_u32(); }

  constexpr PhiloxKey key() const noexcept { return key_; }
  constexpr std::uint64_t stream() const noexcept { return stream_; }
  // Number of words consumed so far.
  constexpr std::uint64_t position() const noexcept { return position_; }

  // Jumps to word `word_index` of the stream, in O(1).
  void seek(std::uint64_t word_index) noexcept {
    position_ = word_index;
    has_spare_ = false;
  }
  void reseed(std::uint64_t seed, std::uint64_t stream = 0) noexcept { *this = PhiloxStream(seed, stream); }

  // The counter of block b of this stream.
  constexpr PhiloxCounter counter(std::uint64_t block) const noexcept {
    return {static_cast<std::uint32_t>(block), static_cast<std::uint32_t>(block >> 32),
            static_cast<std::uint32_t>(stream_), static_cast<std::uint32_t>(stream_ >> 32)};
  }

  std::uint32_t next_u32() noexcept {
    const std::uint64_t block = position_ >> 2;
    if (!has_block_ || block != block_index_) {
      block_ = philox4x32<10>(counter(block), key_);
      block_index_ = block;
      has_block_ = true;
    }
    return block_[static_cast<std::size_t>(position_++ & 3U)];
  }
  std::uint64_t next_u64() noexcept {
    const std::uint64_t lo = next_u32();
    return lo | (std::uint64_t{next_u32()} << 32);
  }

  // Uniform in [0, 1): float takes one word, double two.
  template <class T>
  T uniform() noexcept {
    static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>,
                  "uniform<T>() is defined for float and double");
    if constexpr (std::is_same_v<T, float>) {
      return uniform_float(next_u32());
    } else {
      return uniform_double(next_u64());
    }
  }

  // Standard normal; the float value is the double deviate rounded to float.
  template <class T>
  T normal() noexcept {
    static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>,
                  "normal<T>() is defined for float and double");
    if (has_spare_) {
      has_spare_ = false;
      return static_cast<T>(spare_);
    }
    const std::uint32_t w0 = next_u32();
    const std::uint32_t w1 = next_u32();
    const std::uint32_t w2 = next_u32();
    const std::uint32_t w3 = next_u32();
    const std::array<double, 2> z = normal_pair(w0, w1, w2, w3);
    spare_ = z[1];
    has_spare_ = true;
    return static_cast<T>(z[0]);
  }

  // Fills out[0..n) with normal<T>() draws, in order.
  template <class T>
  void fill_normal(T* out, std::size_t n) noexcept {
    for (std::size_t i = 0; i < n; ++i) out[i] = normal<T>();
  }

 private:
  PhiloxKey key_;
  std::uint64_t stream_;
  std::uint64_t position_ = 0;
  std::uint64_t block_index_ = 0;
  PhiloxCounter block_{};
  double spare_ = 0.0;
  bool has_block_ = false;
  bool has_spare_ = false;
};

}  // namespace vdt
