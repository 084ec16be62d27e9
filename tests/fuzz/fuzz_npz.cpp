// libFuzzer target: an .npz archive end to end. The input is written to a temp file and loaded
// with FileBuffer::read, parsed into a table of 1,024 arrays, checked (file order, views inside the
// file, names found by find), parsed again without the CRC check (which must accept it and give
// the same table), again into a table one entry short (which must fail by capacity), and what
// parses is used: every view's bytes, conversions, names, io::bind into small modules.
#include <array>
#include <cstddef>
#include <cstdint>

#include "fuzz_common.hpp"
#include "vdt/io/npz.hpp"

using vdt_fuzz::require;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const vdt::io::FileBuffer file = vdt_fuzz::load_through_file(data, size);
  static std::array<vdt::io::TensorInfo, 1024> table;
  static std::array<vdt::io::TensorInfo, 1024> again;
  vdt::io::NpzOptions unchecked;
  unchecked.verify_crc = false;
  auto parsed = vdt::io::parse_npz(file.data(), file.size(), table.data(), table.size());
  auto lax = vdt::io::parse_npz(file.data(), file.size(), again.data(), again.size(), unchecked);
  if (!parsed.has_value()) {
    // Without the CRC check an archive may pass that failed only its CRC, never the other way.
    if (lax.has_value()) require(parsed.status().code() == vdt::Errc::parse_error);
    return 0;
  }
  require(lax.has_value() && lax->archive.count == parsed->archive.count);
  const vdt::io::Archive& archive = parsed->archive;
  require(archive.count <= table.size());

  // File order; each view lies inside the file at its offset; names are unique and found.
  std::uint64_t previous_end = 0;
  for (std::size_t k = 0; k < archive.count; ++k) {
    const vdt::io::TensorInfo& t = archive.tensors[k];
    require(t.bytes() == file.data() + t.offset && t.offset + t.nbytes <= file.size());
    require(t.offset >= previous_end);
    previous_end = t.offset + t.nbytes;
    require(t.name == lax->archive.tensors[k].name && t.offset == lax->archive.tensors[k].offset);
    require(archive.find(t.name) == &t);  // the parser refuses duplicate names, so find() gives this entry
    if (k < 64) vdt_fuzz::use_tensor(t, archive);
  }
  vdt_fuzz::bind_everything(archive);

  if (archive.count > 0 && archive.count <= 64) {
    auto short_table = vdt::io::parse_npz(file.data(), file.size(), again.data(), archive.count - 1);
    require(!short_table.has_value() && short_table.status().code() == vdt::Errc::capacity_exceeded);
  }
  return 0;
}
