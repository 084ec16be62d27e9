// A downstream program: one include, nothing to link but vdt::vdt.
#include <vdt/vdt.hpp>

#include <cstdio>
#include <cstring>

int main() {
  // The first Philox4x32-10 block for counter 0 and key 0 (Random123 kat_vectors).
  const vdt::PhiloxCounter got = vdt::philox4x32<10>({0, 0, 0, 0}, {0, 0});
  if (got[0] != 0x6627e8d5U || got[3] != 0x9b00dbd8U) {
    std::fprintf(stderr, "consumer: wrong Philox output %08x\n", got[0]);
    return 1;
  }
  const vdt::Status s(vdt::Errc::shape_mismatch, "tensor '", "w", "': expected ", 3, "x", 4);
  if (s.is_ok() || std::strcmp(s.message(), "tensor 'w': expected 3x4") != 0) {
    std::fprintf(stderr, "consumer: wrong Status message '%s'\n", s.message());
    return 1;
  }
  std::printf("vdt %s consumed by %s\n", VDT_VERSION_STRING, VDT_CONSUMER_MODE);
  return 0;
}
