// vdt/core/philox.hpp - the Philox4x32 counter-based bijection (Salmon et al., SC'11).
//
// Philox maps a 128-bit counter and a 64-bit key to 128 pseudo-random bits. It has no state,
// so any position of a stream can be computed directly, and the same counter and key give the
// same bits on every platform: only 32x32->64-bit integer multiplies, xors and adds are used.
// The constants and the round structure are those of Random123's philox.h, and the tests check
// its published known-answer vectors (kat_vectors) for 7 and 10 rounds.
#pragma once

#include <array>
#include <cstdint>

namespace vdt {

using PhiloxCounter = std::array<std::uint32_t, 4>;
using PhiloxKey = std::array<std::uint32_t, 2>;

namespace detail {
// Multipliers and Weyl key increments of Philox4x32 (Random123: PHILOX_M4x32_*, PHILOX_W32_*).
inline constexpr std::uint32_t kPhiloxM0 = 0xD2511F53U;
inline constexpr std::uint32_t kPhiloxM1 = 0xCD9E8D57U;
inline constexpr std::uint32_t kPhiloxW0 = 0x9E3779B9U;
inline constexpr std::uint32_t kPhiloxW1 = 0xBB67AE85U;

constexpr PhiloxCounter philox4x32_round(const PhiloxCounter& c, const PhiloxKey& k) noexcept {
  const std::uint64_t p0 = std::uint64_t{kPhiloxM0} * c[0];
  const std::uint64_t p1 = std::uint64_t{kPhiloxM1} * c[2];
  const auto hi0 = static_cast<std::uint32_t>(p0 >> 32);
  const auto lo0 = static_cast<std::uint32_t>(p0);
  const auto hi1 = static_cast<std::uint32_t>(p1 >> 32);
  const auto lo1 = static_cast<std::uint32_t>(p1);
  return {hi1 ^ c[1] ^ k[0], lo1, hi0 ^ c[3] ^ k[1], lo0};
}
}  // namespace detail

// Philox4x32 with `Rounds` rounds: the key is bumped by the Weyl constants between rounds.
// Rounds = 10 is the recommended (and vdt's) choice; 7 is the smallest that passes BigCrush.
template <int Rounds = 10>
constexpr PhiloxCounter philox4x32(PhiloxCounter counter, PhiloxKey key) noexcept {
  static_assert(Rounds >= 1 && Rounds <= 16, "Philox4x32 is defined for 1 to 16 rounds");
  for (int r = 0; r < Rounds; ++r) {
    if (r > 0) {
      key[0] += detail::kPhiloxW0;
      key[1] += detail::kPhiloxW1;
    }
    counter = detail::philox4x32_round(counter, key);
  }
  return counter;
}

}  // namespace vdt
