// libFuzzer target: parse_safetensors on arbitrary bytes, then use every view it returns.
#include <array>
#include <cstddef>
#include <cstdint>

#include "vdt/io/safetensors.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::array<vdt::io::TensorInfo, 64> table;
  auto file = vdt::io::parse_safetensors(data, size, table.data(), table.size());
  if (!file.has_value()) return 0;
  static double out[4096];
  for (const vdt::io::TensorInfo& t : file->archive) {
    // Every byte a view claims must be readable (ASan checks it) and convert cleanly.
    if (t.numel() <= 4096) (void)t.copy_to(out, t.numel());
    (void)t.check_finite();
    (void)file->archive.find(t.name);
    (void)t.name_equals("x", "blocks.");
    (void)t.name_starts_with("blocks.");
  }
  char value[64];
  (void)file->metadata_value("format", value, sizeof value);
  return 0;
}
