// libFuzzer target: parse_npy on arbitrary bytes, then convert what it returns.
#include <cstddef>
#include <cstdint>

#include "vdt/io/npy.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  auto t = vdt::io::parse_npy(data, size);
  if (!t.has_value()) return 0;
  static double out[4096];
  static std::int64_t ints[4096];
  if (t->numel() <= 4096) {
    (void)t->copy_to(out, t->numel());
    (void)t->copy_to(ints, t->numel());
  }
  (void)t->check_finite();
  return 0;
}
