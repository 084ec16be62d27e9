// io: .npz archives (io/npz.hpp). Archives numpy writes (tools/gen_npz_fixtures.py: np.savez to a
// file and to a stream, every dtype, both byte and memory orders, 0-d and empty arrays) read back
// exactly; every refusal is triggered by an archive numpy or zipfile wrote, or by one byte-level
// mutation of a numpy-written archive, and its code and message are checked.
#include <array>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/io.hpp"

namespace {

using vdt::Errc;
using vdt::io::NpzArchive;
using vdt::io::TensorInfo;
using Bytes = std::vector<unsigned char>;

const std::string kDir = VDT_GENERATED_DIR "/io/npz";

Bytes slurp_npz(const std::string& name) {
  std::ifstream in(kDir + "/" + name, std::ios::binary);
  REQUIRE_MESSAGE(in.good(), "cannot read " << kDir << "/" << name);
  return Bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

std::vector<std::string> fields(const std::string& s, char sep) {
  std::vector<std::string> out(1);
  for (char c : s) {
    if (c == sep) out.emplace_back();
    else out.back() += c;
  }
  return out;
}

// Little-endian ZIP fields, and where the structures of an archive without a comment sit.
std::uint32_t get(const Bytes& b, std::size_t at, int width) {
  std::uint32_t v = 0;
  for (int i = 0; i < width; ++i) v |= static_cast<std::uint32_t>(b.at(at + static_cast<std::size_t>(i))) << (8 * i);
  return v;
}
void put(Bytes& b, std::size_t at, int width, std::uint32_t v) {
  for (int i = 0; i < width; ++i) b.at(at + static_cast<std::size_t>(i)) = static_cast<unsigned char>(v >> (8 * i));
}
std::size_t eocd(const Bytes& b) { return b.size() - 22; }
std::size_t central(const Bytes& b, int k) {  // entry k of the central directory
  std::size_t c = get(b, eocd(b) + 16, 4);
  for (int i = 0; i < k; ++i) c += 46 + get(b, c + 28, 2) + get(b, c + 30, 2) + get(b, c + 32, 2);
  return c;
}
std::size_t local(const Bytes& b, int k) { return get(b, central(b, k) + 42, 4); }
std::size_t data_of(const Bytes& b, int k) {
  const std::size_t l = local(b, k);
  return l + 30 + get(b, l + 26, 2) + get(b, l + 28, 2);
}

std::string hex8(std::uint32_t v) {
  char h[16];
  std::snprintf(h, sizeof h, "0x%08x", v);
  return h;
}

vdt::Status open_status(const Bytes& b, vdt::io::NpzOptions options = {}) {
  NpzArchive<32> a;
  return a.open(b.data(), b.size(), options);
}

void check_refused(const Bytes& b, Errc code, const std::string& message, vdt::io::NpzOptions options = {}) {
  const vdt::Status st = open_status(b, options);
  INFO(std::string(vdt::to_string(st.code())) << ": " << std::string(st.message()));
  REQUIRE_FALSE(st.is_ok());
  CHECK(st.code() == code);
  CHECK(std::string(st.message()) == message);
}

}  // namespace

TEST_CASE("npz: CRC-32 is zlib's (the check value of \"123456789\", and across the 8-byte slices)") {
  const char* text = "123456789";
  CHECK(vdt::io::detail::crc32(reinterpret_cast<const unsigned char*>(text), 9) == 0xCBF43926U);  // the published check value
  // Sliced and bytewise paths agree: any split of a buffer continues to the same CRC.
  unsigned char buf[37];
  for (std::size_t i = 0; i < sizeof buf; ++i) buf[i] = static_cast<unsigned char>(i * 73 + 5);
  const std::uint32_t whole = vdt::io::detail::crc32(buf, sizeof buf);
  for (std::size_t cut = 0; cut <= sizeof buf; ++cut) {
    CHECK(vdt::io::detail::crc32(buf + cut, sizeof buf - cut, vdt::io::detail::crc32(buf, cut)) == whole);
  }
  CHECK(vdt::io::detail::crc32(buf, 0) == 0);
}

TEST_CASE("npz: archives numpy writes read back exactly (every dtype, byte and memory order, 0-d, empty)") {
  std::ifstream in(kDir + "/expected.tsv");
  REQUIRE(in.good());
  std::string open_file;
  Bytes bytes;
  NpzArchive<32> npz;
  int arrays = 0, fortran = 0;
  std::size_t in_file = 0;
  auto file_done = [&] {
    if (!open_file.empty()) CHECK_MESSAGE(npz.archive().count == in_file, open_file);  // nothing extra
  };
  for (std::string line; std::getline(in, line);) {
    const auto f = fields(line, '\t');
    REQUIRE(f.size() == 7);
    if (f[0] != open_file) {
      file_done();
      open_file = f[0];
      in_file = 0;
      bytes = slurp_npz(f[0]);
      const vdt::Status st = npz.open(bytes.data(), bytes.size());
      REQUIRE_MESSAGE(st.is_ok(), f[0] << ": " << st.message());
    }
    INFO(f[0] << " " << f[1]);
    const TensorInfo* t = npz.find(f[1]);
    REQUIRE(t != nullptr);
    ++in_file;
    ++arrays;
    CHECK(vdt::io::dtype_name(t->dtype) == f[2]);
    const auto dims = f[3].empty() ? std::vector<std::string>{} : fields(f[3], 'x');
    REQUIRE(t->rank == dims.size());
    for (std::size_t d = 0; d < t->rank; ++d) CHECK(t->shape[d] == std::stoull(dims[d]));
    CHECK((t->memory_order == vdt::io::MemoryOrder::fortran) == (f[4] == "F"));
    fortran += f[4] == "F";
    // The view lies in the file where the member's .npy data is.
    CHECK(t->bytes() == bytes.data() + t->offset);
    CHECK(t->offset + t->nbytes <= bytes.size());
    const std::uint64_t n = t->numel();
    const auto values = f[6].empty() ? std::vector<std::string>{} : fields(f[6], ' ');
    REQUIRE(values.size() == n);
    if (f[5] == "int") {
      std::vector<std::int64_t> got(n);
      REQUIRE(t->copy_to(got.data(), n).is_ok());
      for (std::uint64_t i = 0; i < n; ++i) CHECK(got[i] == std::stoll(values[i]));
    } else {
      std::vector<double> got(n);
      REQUIRE(t->copy_to(got.data(), n).is_ok());
      for (std::uint64_t i = 0; i < n; ++i) {
        std::uint64_t bits = 0;
        std::memcpy(&bits, &got[i], sizeof bits);
        CHECK(bits == std::stoull(values[i], nullptr, 16));  // exact: f16/f32/f64 widen to double exactly
      }
    }
  }
  file_done();
  CHECK(arrays == 24);  // several.npz 20, streamed.npz 2, two.npz 2, empty_archive.npz 0
  CHECK(fortran == 2);

  // File order, names without ".npy", offsets increasing; the UTF-8 name is found by its bytes.
  const Bytes several = slurp_npz("several.npz");
  REQUIRE(npz.open(several.data(), several.size()).is_ok());
  REQUIRE(npz.archive().count == 20);
  CHECK(npz.archive().tensors[0].name == "bool");
  CHECK(npz.archive().tensors[18].name == "pred");
  CHECK(npz.archive().tensors[19].name == "arr_0");  // np.savez adds positional arrays after the named
  for (std::size_t k = 1; k < 20; ++k) CHECK(npz.archive().tensors[k - 1].offset < npz.archive().tensors[k].offset);
  CHECK(npz.find("caf\xc3\xa9") != nullptr);
  CHECK(npz.find("pred.npy") == nullptr);
  CHECK(npz.find("pre") == nullptr);
  CHECK(npz.file().comment.empty());
}

TEST_CASE("npz: a data descriptor (np.savez to a stream), an archive comment and an empty archive") {
  const Bytes streamed = slurp_npz("streamed.npz");
  REQUIRE((get(streamed, 6, 2) & 0x8) != 0);  // the fixture really has flag bit 3
  NpzArchive<2> npz;
  REQUIRE(npz.open(streamed.data(), streamed.size()).is_ok());
  CHECK(npz.archive().count == 2);

  const Bytes commented = slurp_npz("commented.npz");
  REQUIRE(npz.open(commented.data(), commented.size()).is_ok());
  CHECK(npz.file().comment == "written by zipfile");
  REQUIRE(npz.find("a") != nullptr);

  const Bytes empty = slurp_npz("empty_archive.npz");
  REQUIRE(empty.size() == 22);
  NpzArchive<0> none;
  REQUIRE(none.open(empty.data(), empty.size()).is_ok());
  CHECK(none.archive().count == 0);
  CHECK(none.find("a") == nullptr);
}

TEST_CASE("npz: what numpy and zipfile write but vdt refuses: savez_compressed, other members, duplicates") {
  check_refused(slurp_npz("compressed.npz"), Errc::unsupported,
                "npz: member 'a.npy' is compressed with deflate: write the file with np.savez, not np.savez_compressed");
  check_refused(slurp_npz("with_notes.npz"), Errc::unsupported,
                "npz: member 'notes.txt' is not a .npy array (np.savez writes only <name>.npy)");
  check_refused(slurp_npz("duplicate.npz"), Errc::parse_error, "npz: two members are named 'a.npy'");

  // More members than the table holds; the same archive opens with one more slot.
  const Bytes two = slurp_npz("two.npz");
  NpzArchive<1> one;
  const vdt::Status st = one.open(two.data(), two.size());
  CHECK(st.code() == Errc::capacity_exceeded);
  CHECK(std::string(st.message()) == "npz: the archive has 2 members, more than the table's 1; pass a larger table");
  CHECK(one.archive().count == 0);  // a failed open leaves no stale view
  NpzArchive<2> enough;
  CHECK(enough.open(two.data(), two.size()).is_ok());
}

TEST_CASE("npz: truncated files and broken end records") {
  const Bytes two = slurp_npz("two.npz");
  REQUIRE(open_status(two).is_ok());
  check_refused(Bytes(two.begin(), two.begin() + 21), Errc::parse_error,
                "npz: the file has 21 bytes, fewer than the 22 of a ZIP end of central directory record");
  for (std::size_t cut : {std::size_t{1}, std::size_t{22}, two.size() / 2}) {
    INFO("cut " << cut);
    const Bytes shorter(two.begin(), two.end() - static_cast<std::ptrdiff_t>(cut));
    check_refused(shorter, Errc::parse_error,
                  "npz: no ZIP end of central directory record in the last " + std::to_string(shorter.size()) +
                      " bytes (not a ZIP archive, or truncated)");
  }
  // A comment length that does not end at the end of the file: no valid record.
  Bytes comment = two;
  put(comment, eocd(comment) + 20, 2, 5);
  check_refused(comment, Errc::parse_error,
                "npz: no ZIP end of central directory record in the last " + std::to_string(two.size()) +
                    " bytes (not a ZIP archive, or truncated)");
  // A central directory that does not end at the record (prepended bytes, a wrong size).
  Bytes cd_size = two;
  put(cd_size, eocd(cd_size) + 12, 4, get(two, eocd(two) + 12, 4) - 1);
  const std::string at = std::to_string(get(two, eocd(two) + 16, 4));
  check_refused(cd_size, Errc::out_of_range,
                "npz: the central directory (" + std::to_string(get(two, eocd(two) + 12, 4) - 1) + " bytes at byte " +
                    at + ") does not end where the end of central directory record begins (byte " +
                    std::to_string(eocd(two)) + ")");
}

TEST_CASE("npz: bytes the structure does not account for: before the directory, inside it, a ZIP64 locator") {
  const Bytes two = slurp_npz("two.npz");
  const std::size_t cd = get(two, eocd(two) + 16, 4);
  const std::size_t cd_size = get(two, eocd(two) + 12, 4);
  Bytes before = two;  // 3 bytes between the last member and the directory, which moves up
  before.insert(before.begin() + static_cast<std::ptrdiff_t>(cd), 3, 0);
  put(before, eocd(before) + 16, 4, static_cast<std::uint32_t>(cd + 3));
  check_refused(before, Errc::out_of_range,
                "npz: 3 bytes between the last member (ending at byte " + std::to_string(cd) +
                    ") and the central directory");
  Bytes inside = two;  // 4 bytes after the last entry, counted in the directory's size
  inside.insert(inside.begin() + static_cast<std::ptrdiff_t>(eocd(two)), 4, 0);
  put(inside, eocd(inside) + 12, 4, static_cast<std::uint32_t>(cd_size + 4));
  check_refused(inside, Errc::parse_error, "npz: 4 bytes after the last of the 2 central directory entries");
  Bytes locator = two;  // a ZIP64 end of central directory locator before the record
  const unsigned char sig[4] = {0x50, 0x4b, 0x06, 0x07};
  locator.insert(locator.begin() + static_cast<std::ptrdiff_t>(eocd(two)), 20, 0);
  std::memcpy(locator.data() + eocd(two), sig, 4);
  check_refused(locator, Errc::unsupported,
                "npz: the archive has a ZIP64 end of central directory locator; ZIP64 is not supported");
}

TEST_CASE("npz: ZIP64 records, several disks and encryption are refused by name") {
  const Bytes two = slurp_npz("two.npz");
  Bytes zip64 = two;
  put(zip64, eocd(zip64) + 10, 2, 0xFFFF);
  put(zip64, eocd(zip64) + 8, 2, 0xFFFF);
  check_refused(zip64, Errc::unsupported,
                "npz: the end of central directory record defers to ZIP64 records (over 65,534 members or 4 GiB), "
                "which are not supported");
  Bytes offset64 = two;
  put(offset64, eocd(offset64) + 16, 4, 0xFFFFFFFFU);
  check_refused(offset64, Errc::unsupported,
                "npz: the end of central directory record defers to ZIP64 records (over 65,534 members or 4 GiB), "
                "which are not supported");
  Bytes member64 = two;
  put(member64, central(member64, 1) + 20, 4, 0xFFFFFFFFU);
  check_refused(member64, Errc::unsupported,
                "npz: member 'b.npy' defers its sizes or offset to ZIP64 (over 4 GiB), which is not supported");

  Bytes disk = two;
  put(disk, eocd(disk) + 4, 2, 1);
  check_refused(disk, Errc::unsupported,
                "npz: the archive spans several disks (disk 1, central directory on disk 0, 2 of 2 entries here)");
  Bytes start_disk = two;
  put(start_disk, central(start_disk, 0) + 34, 2, 2);
  check_refused(start_disk, Errc::unsupported, "npz: member 'a.npy' starts on disk 2; multi-disk archives are not supported");

  Bytes encrypted = two;  // flag bit 0 in both headers, so the headers still agree
  put(encrypted, central(encrypted, 1) + 8, 2, 1);
  put(encrypted, local(encrypted, 1) + 6, 2, 1);
  check_refused(encrypted, Errc::unsupported, "npz: member 'b.npy' is encrypted (flags 0x00000001); only plain archives are read");
  Bytes other_flag = two;
  put(other_flag, central(other_flag, 0) + 8, 2, 0x4);
  check_refused(other_flag, Errc::unsupported,
                "npz: member 'a.npy' has general-purpose flags 0x00000004 (only bits 3 and 11 are read)");
  Bytes bzip2 = two;
  put(bzip2, central(bzip2, 0) + 10, 2, 12);
  put(bzip2, local(bzip2, 0) + 8, 2, 12);
  check_refused(bzip2, Errc::unsupported, "npz: member 'a.npy' uses compression method 12 (only 0, stored, is read)");
}

TEST_CASE("npz: members must tile the file in order: gaps, overlaps, out-of-bounds members") {
  const Bytes two = slurp_npz("two.npz");
  const std::uint32_t b_at = get(two, central(two, 1) + 42, 4);
  Bytes overlap = two;
  put(overlap, central(overlap, 1) + 42, 4, b_at - 1);
  check_refused(overlap, Errc::out_of_range,
                "npz: member 'b.npy' starts at byte " + std::to_string(b_at - 1) +
                    ", overlapping the member before, which ends at byte " + std::to_string(b_at));
  Bytes gap = two;
  put(gap, central(gap, 1) + 42, 4, b_at + 1);
  check_refused(gap, Errc::out_of_range,
                "npz: member 'b.npy' starts at byte " + std::to_string(b_at + 1) + ", leaving a gap after byte " +
                    std::to_string(b_at));
  Bytes first_late = two;
  put(first_late, central(first_late, 0) + 42, 4, 7);
  check_refused(first_late, Errc::out_of_range, "npz: member 'a.npy' starts at byte 7, leaving a gap after byte 0");

  // The last member's data grown by 4 bytes in both headers: it runs into the central directory.
  Bytes past = two;
  const std::uint32_t size = get(two, central(two, 1) + 20, 4);
  for (std::size_t at : {central(past, 1) + 20, central(past, 1) + 24, local(past, 1) + 18, local(past, 1) + 22}) {
    put(past, at, 4, size + 4);
  }
  for (std::size_t at : {local(past, 1) + 39, local(past, 1) + 47}) put(past, at, 4, size + 4);  // its ZIP64 field
  const std::size_t cd = get(two, eocd(two) + 16, 4);
  check_refused(past, Errc::out_of_range,
                "npz: member 'b.npy': its " + std::to_string(size + 4) + " bytes at byte " +
                    std::to_string(data_of(two, 1)) + " run past the central directory at byte " + std::to_string(cd));
  // A central entry count larger than the directory holds.
  Bytes count = two;
  put(count, eocd(count) + 8, 2, 3);
  put(count, eocd(count) + 10, 2, 3);
  check_refused(count, Errc::out_of_range,
                "npz: central directory entry 2 of 3 at byte " + std::to_string(eocd(two)) +
                    " runs past the central directory's end");
}

TEST_CASE("npz: local and central headers must agree on flags, method, CRC, sizes and name") {
  const Bytes two = slurp_npz("two.npz");
  Bytes name = two;
  name.at(local(name, 1) + 30) = 'c';
  check_refused(name, Errc::parse_error, "npz: member 'b.npy': the local header names it 'c.npy'");
  Bytes crc = two;
  put(crc, central(crc, 0) + 16, 4, 0x12345678U);
  check_refused(crc, Errc::parse_error,
                "npz: member 'a.npy': local header crc-32 " + hex8(get(two, local(two, 0) + 14, 4)) + " differs from the central directory's 0x12345678");
  Bytes flags = two;
  put(flags, local(flags, 0) + 6, 2, 0x800);
  check_refused(flags, Errc::parse_error,
                "npz: member 'a.npy': local header flags 0x00000800 differ from the central directory's 0x00000000");
  Bytes method = two;
  put(method, local(method, 0) + 8, 2, 8);
  check_refused(method, Errc::parse_error, "npz: member 'a.npy': local header method 8 differs from the central directory's 0");
  Bytes zip64_size = two;  // numpy's ZIP64 extra field (16 bytes after the name) says another size
  const std::uint32_t a_size = get(two, central(two, 0) + 24, 4);
  put(zip64_size, local(zip64_size, 0) + 30 + 5 + 4, 4, a_size + 1);
  check_refused(zip64_size, Errc::parse_error,
                "npz: member 'a.npy': local header sizes (" + std::to_string(a_size) + ", " + std::to_string(a_size) +
                    "; ZIP64 field " + std::to_string(a_size) + ", " + std::to_string(a_size + 1) +
                    ") differ from the central directory's " + std::to_string(a_size));
  Bytes signature = two;
  signature.at(local(signature, 1)) = 'Q';
  check_refused(signature, Errc::parse_error,
                "npz: member 'b.npy': no local header signature at byte " + std::to_string(local(two, 1)));
  Bytes extra = two;  // the ZIP64 field's length grown past the extra data
  put(extra, local(extra, 0) + 30 + 5 + 2, 2, 17);
  check_refused(extra, Errc::parse_error,
                "npz: member 'a.npy': local extra field 1 of 17 bytes runs past the extra data");

  const Bytes streamed = slurp_npz("streamed.npz");
  Bytes descriptor = streamed;  // the CRC in the data descriptor after member a's data
  const std::size_t d = data_of(streamed, 0) + get(streamed, central(streamed, 0) + 20, 4);
  REQUIRE(get(streamed, d, 4) == 0x08074b50U);
  put(descriptor, d + 4, 4, get(streamed, d + 4, 4) ^ 1U);
  check_refused(descriptor, Errc::parse_error,
                "npz: member 'a.npy': its data descriptor's crc-32 or sizes differ from the central directory's");
}

TEST_CASE("npz: a corrupt member fails its CRC-32; without the check, the npy parser still guards it") {
  const Bytes two = slurp_npz("two.npz");
  const std::uint32_t recorded = get(two, central(two, 0) + 16, 4);
  Bytes flipped = two;
  const std::size_t value = data_of(two, 0) + get(two, central(two, 0) + 24, 4) - 1;  // last byte of a's data
  flipped.at(value) ^= 0x40;
  const vdt::Status st = open_status(flipped);
  CHECK(st.code() == Errc::parse_error);
  CHECK(std::string(st.message()).find("npz: member 'a.npy': the data's crc-32 is 0x") == 0);
  CHECK(std::string(st.message()).find(", the archive records " + hex8(recorded) + " (corrupt)") != std::string::npos);

  vdt::io::NpzOptions unchecked;
  unchecked.verify_crc = false;
  NpzArchive<2> npz;
  REQUIRE(npz.open(flipped.data(), flipped.size(), unchecked).is_ok());  // the flipped value is read as is
  float a[3];
  REQUIRE(npz.find("a")->copy_to(a, 3).is_ok());
  NpzArchive<2> good;
  REQUIRE(good.open(two.data(), two.size()).is_ok());
  float g[3];
  REQUIRE(good.find("a")->copy_to(g, 3).is_ok());
  CHECK(a[0] == g[0]);
  CHECK(a[2] != g[2]);

  Bytes magic = two;  // not a .npy inside: the npy parser's message, prefixed with the member
  magic.at(data_of(two, 1)) = 'X';
  check_refused(magic, Errc::parse_error, "npz: member 'b.npy': npy: missing the \\x93NUMPY magic (140-byte file)",
                unchecked);
}

TEST_CASE("npz: names must be ASCII or flagged UTF-8, and end in .npy") {
  const Bytes several = slurp_npz("several.npz");
  int k = 0;
  while ((get(several, central(several, k) + 8, 2) & 0x800) == 0) ++k;  // the one UTF-8 name, "café.npy"
  REQUIRE(get(several, central(several, k) + 28, 2) == 9);
  Bytes unflagged = several;
  put(unflagged, central(unflagged, k) + 8, 2, 0);
  put(unflagged, local(unflagged, k) + 6, 2, 0);
  check_refused(unflagged, Errc::unsupported,
                "npz: member name byte 3 is not ASCII and the name is not flagged UTF-8 (bit 11)");
  Bytes bad_utf8 = several;
  bad_utf8.at(central(bad_utf8, k) + 46 + 4) = 0x41;  // the continuation byte of "é" replaced
  check_refused(bad_utf8, Errc::parse_error, "npz: a member name flagged UTF-8 is invalid UTF-8 at byte 3");
  const Bytes two = slurp_npz("two.npz");
  Bytes npz_ext = two;
  npz_ext.at(central(npz_ext, 0) + 46 + 4) = 'z';
  check_refused(npz_ext, Errc::unsupported, "npz: member 'a.npz' is not a .npy array (np.savez writes only <name>.npy)");
  Bytes dup = two;  // member b renamed a in both headers
  dup.at(central(dup, 1) + 46) = 'a';
  dup.at(local(dup, 1) + 30) = 'a';
  check_refused(dup, Errc::parse_error, "npz: two members are named 'a.npy'");
}

TEST_CASE("npz: opening an archive in memory allocates nothing") {
  const Bytes several = slurp_npz("several.npz");
  NpzArchive<32> npz;
  double out[60];
  const auto counts = vdt::testing::count_allocations([&] {
    REQUIRE(npz.open(several.data(), several.size()).is_ok());
    const TensorInfo* t = npz.find("pred");
    REQUIRE(t != nullptr);
    CHECK(t->copy_to(out, 60).is_ok());
  });
  CHECK(counts.total() == 0);
}
