// libFuzzer target: a safetensors file end to end. The input is written to a temp file and
// loaded with FileBuffer::read, parsed into a table of 65,536 entries (large tables included),
// for small tables parsed again into a table one entry short (which must fail by capacity), and
// what parses is used: every view's bytes, conversions, names, io::bind into owned and borrowed
// small modules.
#include <array>
#include <cstddef>
#include <cstdint>

#include "fuzz_common.hpp"
#include "vdt/io/safetensors.hpp"

using vdt_fuzz::require;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const vdt::io::FileBuffer file = vdt_fuzz::load_through_file(data, size);
  static std::array<vdt::io::TensorInfo, 1 << 16> table;
  auto parsed = vdt::io::parse_safetensors(file.data(), file.size(), table.data(), table.size());
  if (!parsed.has_value()) return 0;
  const vdt::io::Archive& archive = parsed->archive;
  require(archive.count <= table.size());

  // The table is sorted by offset and tiles the data section exactly.
  const unsigned char* data_start = file.data() + 8 + parsed->header_size;
  std::uint64_t running = 0;
  for (const vdt::io::TensorInfo& t : archive) {
    require(t.offset == running && t.bytes() == data_start + t.offset);
    running += t.nbytes;
  }
  require(8 + parsed->header_size + running == file.size());

  // Conversions are O(elements); with a large table, the first and last few stand for the rest.
  for (std::size_t k = 0; k < archive.count; ++k) {
    if (k < 64 || k + 4 >= archive.count) vdt_fuzz::use_tensor(archive.tensors[k], archive);
  }
  vdt_fuzz::bind_everything(archive);
  char value[64];
  (void)parsed->metadata_value("format", value, sizeof value);

  if (archive.count > 0 && archive.count <= 64) {  // a second parse of a large table would halve exec/s
    // Reuses the table: nothing reads the first parse after this.
    auto short_table = vdt::io::parse_safetensors(file.data(), file.size(), table.data(), archive.count - 1);
    require(!short_table.has_value() && short_table.status().code() == vdt::Errc::capacity_exceeded);
  }
  return 0;
}
