// vdt_random: print a reproducible stream of vdt's Philox4x32-10 generator.
//
// The numbers are the ones tools/vdt_random.py produces for the same seed, stream and position,
// so a PyTorch script can use the noise a C++ run draws (or check that it did).
#include <cinttypes>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

#include <vdt/core/random.hpp>

#include "cli.hpp"

namespace {

constexpr const char* kHelp =
    "usage: vdt_random [--seed N] [--stream N] [--start WORD] [--count N] [--kind KIND]\n"
    "                  [--hex]\n"
    "\n"
    "Prints values of vdt's reproducible random stream, one per line.\n"
    "\n"
    "  --seed N      64-bit seed, the Philox key (default 0)\n"
    "  --stream N    64-bit stream id, the high half of the counter (default 0)\n"
    "  --start WORD  position in the stream's 32-bit word sequence (default 0)\n"
    "  --count N     how many values to print (default 8)\n"
    "  --kind KIND   u32, u64, uniform_float, uniform_double, normal_float or\n"
    "                normal_double (default)\n"
    "  --hex         print the IEEE bit pattern (or the integer) in hex instead of decimal\n"
    "\n"
    "Python gives the same values: tools/vdt_random.py, e.g.\n"
    "  s = PhiloxStream(seed, stream); s.seek(start); s.normal_double(count)\n";

enum class Kind { u32, u64, uniform_float, uniform_double, normal_float, normal_double };

Kind kind_of(const std::string& s) {
  return s == "u32"              ? Kind::u32
         : s == "u64"            ? Kind::u64
         : s == "uniform_float"  ? Kind::uniform_float
         : s == "uniform_double" ? Kind::uniform_double
         : s == "normal_float"   ? Kind::normal_float
                                 : Kind::normal_double;
}

template <class T, class U>
U bit_cast(T v) {
  static_assert(sizeof(T) == sizeof(U));
  U u;
  std::memcpy(&u, &v, sizeof u);
  return u;
}

void print(vdt::PhiloxStream& rng, Kind kind, bool hex) {
  switch (kind) {
    case Kind::u32: {
      const std::uint32_t v = rng.next_u32();
      std::printf(hex ? "%08" PRIx32 "\n" : "%" PRIu32 "\n", v);
      return;
    }
    case Kind::u64: {
      const std::uint64_t v = rng.next_u64();
      std::printf(hex ? "%016" PRIx64 "\n" : "%" PRIu64 "\n", v);
      return;
    }
    case Kind::uniform_float:
    case Kind::normal_float: {
      const float v = kind == Kind::uniform_float ? rng.uniform<float>() : rng.normal<float>();
      if (hex) {
        std::printf("%08" PRIx32 "\n", bit_cast<float, std::uint32_t>(v));
      } else {
        std::printf("%.9g\n", static_cast<double>(v));
      }
      return;
    }
    case Kind::uniform_double:
    case Kind::normal_double: {
      const double v = kind == Kind::uniform_double ? rng.uniform<double>() : rng.normal<double>();
      if (hex) {
        std::printf("%016" PRIx64 "\n", bit_cast<double, std::uint64_t>(v));
      } else {
        std::printf("%.17g\n", v);
      }
      return;
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::uint64_t seed = 0, stream = 0, start = 0, count = 8;
  std::string kind = "normal_double";
  bool hex = false;
  vdt_examples::Cli cli("vdt_random", kHelp);
  cli.integer("--seed", seed, 0, UINT64_MAX);
  cli.integer("--stream", stream, 0, UINT64_MAX);
  cli.integer("--start", start, 0, UINT64_MAX);
  cli.integer("--count", count, 0, UINT64_MAX);
  cli.choice("--kind", kind, "u32|u64|uniform_float|uniform_double|normal_float|normal_double");
  cli.flag("--hex", hex);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  vdt::PhiloxStream rng(seed, stream);
  rng.seek(start);
  // A failed write stops the stream at once: a huge --count into a full disk must not spin.
  for (std::uint64_t n = 0; n < count && std::ferror(stdout) == 0; ++n) print(rng, kind_of(kind), hex);
  return vdt_examples::finish("vdt_random", 0);
}
