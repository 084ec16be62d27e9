// vdt_random: print a reproducible stream of vdt's Philox4x32-10 generator.
//
// The numbers are the ones tools/vdt_random.py produces for the same seed, stream and position,
// so a PyTorch script can use the noise a C++ run draws (or check that it did).
#include <cinttypes>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string_view>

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

bool parse_kind(std::string_view s, Kind& kind) {
  const struct {
    const char* name;
    Kind kind;
  } kinds[] = {{"u32", Kind::u32},
               {"u64", Kind::u64},
               {"uniform_float", Kind::uniform_float},
               {"uniform_double", Kind::uniform_double},
               {"normal_float", Kind::normal_float},
               {"normal_double", Kind::normal_double}};
  for (const auto& k : kinds) {
    if (s == k.name) {
      kind = k.kind;
      return true;
    }
  }
  return false;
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
  Kind kind = Kind::normal_double;
  bool hex = false;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    const char* value = i + 1 < argc ? argv[i + 1] : nullptr;
    if (arg == "--help" || arg == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    } else if (arg == "--hex") {
      hex = true;
      continue;
    }
    std::uint64_t* target = arg == "--seed"     ? &seed
                            : arg == "--stream" ? &stream
                            : arg == "--start"  ? &start
                            : arg == "--count"  ? &count
                                                : nullptr;
    if (target != nullptr) {
      if (!vdt_examples::parse_u64(value, *target)) {
        return vdt_examples::usage_error("vdt_random", "not an unsigned 64-bit number:", value);
      }
    } else if (arg == "--kind") {
      if (value == nullptr || !parse_kind(value, kind)) {
        return vdt_examples::usage_error("vdt_random", "unknown kind", value);
      }
    } else {
      return vdt_examples::usage_error("vdt_random", "unknown argument", argv[i]);
    }
    ++i;
  }
  vdt::PhiloxStream rng(seed, stream);
  rng.seek(start);
  for (std::uint64_t n = 0; n < count; ++n) print(rng, kind, hex);
  return 0;
}
