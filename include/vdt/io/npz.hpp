// vdt/io/npz.hpp - NumPy .npz reader: the ZIP archives np.savez writes, of .npy members stored
// without compression.
//
// An .npz file is a ZIP archive (PKWARE APPNOTE 6.3): each member is a local file header, the
// member's name and extra fields, then its bytes; after the members comes the central directory,
// one entry per member, and last the end of central directory record (EOCD) with an optional
// comment. np.savez stores each array `x` as member "x.npy" (method 0, no compression), opened
// with force_zip64, so every local header carries a ZIP64 extra field with the two sizes even in
// a small archive; written to a stream that cannot seek, the sizes and CRC-32 follow the data in
// a data descriptor (flag bit 3). Both forms are read.
//
// parse_npz() finds the EOCD in the last 65,535 + 22 bytes, walks the central directory and, for
// each entry, the member's local header, and is strict:
//   - one disk; no ZIP64 records (so at most 65,534 members and 4 GiB): unsupported;
//   - members stored (method 0) and unencrypted: deflate (np.savez_compressed) is unsupported;
//   - the central directory lists the members in file order, and they tile the bytes before it
//     with no gap or overlap; it ends where the EOCD begins;
//   - the local header agrees with its central entry on the flags, method, CRC-32, both sizes
//     and the name; a data descriptor agrees too;
//   - every name is "<array>.npy", ASCII (or UTF-8 under flag bit 11), and unique;
//   - the CRC-32 of each member's bytes is its recorded one (NpzOptions::verify_crc);
//   - each member is a whole .npy file as parse_npy() reads it.
// The arrays are TensorInfo views into the caller's buffer, named without ".npy" (not
// NUL-terminated; the name points into the central directory), in file order; TensorInfo::offset
// is where the array's data starts in the .npz file. Nothing is allocated: the table is the
// caller's, sorted in place (std::sort, O(n log n)) to find duplicate names.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"
#include "vdt/io/npy.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/io/tensor.hpp"

namespace vdt::io {

struct NpzOptions {
  // Checks each member's CRC-32 (slicing-by-8, as fast as zlib.crc32 to within 2x; about a second a
  // gigabyte on a busy core); false skips it, for data checked otherwise.
  bool verify_crc = true;
};

struct NpzFile {
  Archive archive;            // the arrays, in file order
  std::string_view comment;   // the archive comment (np.savez writes none)
};

namespace detail {

// CRC-32 (ISO-HDLC, reflected polynomial 0xEDB88320), sliced by 8: table[k][b] is the CRC of
// byte b followed by k zero bytes.
struct Crc32Table {
  std::uint32_t t[8][256] = {};
};

constexpr Crc32Table make_crc32_table() noexcept {
  Crc32Table c;
  for (std::uint32_t b = 0; b < 256; ++b) {
    std::uint32_t r = b;
    for (int k = 0; k < 8; ++k) r = (r & 1U) != 0 ? (r >> 1) ^ 0xEDB88320U : r >> 1;
    c.t[0][b] = r;
  }
  for (std::size_t k = 1; k < 8; ++k) {
    for (std::size_t b = 0; b < 256; ++b) c.t[k][b] = (c.t[k - 1][b] >> 8) ^ c.t[0][c.t[k - 1][b] & 0xFFU];
  }
  return c;
}

inline constexpr Crc32Table kCrc32 = make_crc32_table();

// The CRC-32 of p[0..n) continued from `crc` (0 to start), as zlib.crc32 computes it.
inline std::uint32_t crc32(const unsigned char* p, std::size_t n, std::uint32_t crc = 0) noexcept {
  const auto& t = kCrc32.t;
  std::uint32_t c = ~crc;
  for (; n >= 8; n -= 8, p += 8) {
    const std::uint32_t lo = c ^ (static_cast<std::uint32_t>(p[0]) | static_cast<std::uint32_t>(p[1]) << 8 |
                                  static_cast<std::uint32_t>(p[2]) << 16 | static_cast<std::uint32_t>(p[3]) << 24);
    c = t[7][lo & 0xFFU] ^ t[6][(lo >> 8) & 0xFFU] ^ t[5][(lo >> 16) & 0xFFU] ^ t[4][lo >> 24] ^ t[3][p[4]] ^
        t[2][p[5]] ^ t[1][p[6]] ^ t[0][p[7]];
  }
  for (; n > 0; --n, ++p) c = (c >> 8) ^ t[0][(c ^ *p) & 0xFFU];
  return ~c;
}

inline std::uint32_t zip_u16(const unsigned char* p) noexcept {
  return static_cast<std::uint32_t>(load_bits(p, 2, ByteOrder::little));
}
inline std::uint32_t zip_u32(const unsigned char* p) noexcept {
  return static_cast<std::uint32_t>(load_bits(p, 4, ByteOrder::little));
}

inline constexpr std::uint32_t kZipLocalSig = 0x04034b50, kZipCentralSig = 0x02014b50,
                               kZipEocdSig = 0x06054b50, kZipDescriptorSig = 0x08074b50,
                               kZip64LocatorSig = 0x07064b50;
inline constexpr std::size_t kZipEocdSize = 22, kZipCentralSize = 46, kZipLocalSize = 30;
inline constexpr std::uint32_t kZipFlagEncrypted = 0x0001, kZipFlagDescriptor = 0x0008,
                               kZipFlagStrongEncryption = 0x0040, kZipFlagUtf8 = 0x0800,
                               kZipFlagMaskedHeaders = 0x2000;

// "0x" and 8 hex digits, for CRCs and flags in messages.
struct Hex32 {
  char text[11];
  explicit Hex32(std::uint32_t v) noexcept {
    constexpr char digits[] = "0123456789abcdef";
    text[0] = '0';
    text[1] = 'x';
    for (int i = 0; i < 8; ++i) text[2 + i] = digits[(v >> (28 - 4 * i)) & 0xFU];
    text[10] = '\0';
  }
  std::string_view view() const noexcept { return std::string_view(text, 10); }
};

// The ZIP64 sizes of a local header's extra fields: found is false without a ZIP64 field.
struct Zip64Sizes {
  bool found = false;
  std::uint64_t uncompressed = 0, compressed = 0;
};

// Walks the extra fields (id u16, length u16, data) of one header; each must fit exactly.
inline Status zip_extra_fields(const unsigned char* p, std::size_t n, std::string_view member, const char* where,
                               Zip64Sizes* zip64) noexcept {
  std::size_t i = 0;
  while (i < n) {
    if (n - i < 4) {
      return Status(Errc::parse_error, "npz: member '", member, "': ", where, " extra field header cut at byte ", i);
    }
    const std::uint32_t id = zip_u16(p + i), len = zip_u16(p + i + 2);
    if (len > n - i - 4) {
      return Status(Errc::parse_error, "npz: member '", member, "': ", where, " extra field ", id, " of ", len,
                    " bytes runs past the extra data");
    }
    if (id == 0x0001 && zip64 != nullptr) {
      if (zip64->found) {
        return Status(Errc::parse_error, "npz: member '", member, "': two ZIP64 extra fields in the ", where);
      }
      if (len < 16) {
        return Status(Errc::parse_error, "npz: member '", member, "': the ", where, " ZIP64 extra field has ", len,
                      " bytes, not the 16 of its two sizes");
      }
      zip64->found = true;
      zip64->uncompressed = load_bits(p + i + 4, 8, ByteOrder::little);
      zip64->compressed = load_bits(p + i + 12, 8, ByteOrder::little);
    }
    i += 4 + len;
  }
  return Status{};
}

// One central directory entry's fields, and its name with and without ".npy".
struct ZipEntry {
  std::uint32_t flags = 0, method = 0, crc = 0, compressed = 0, uncompressed = 0, local = 0;
  std::string_view member;  // as stored, "x.npy"
};

inline Status zip_check_name(const ZipEntry& e) noexcept {
  const auto* s = reinterpret_cast<const unsigned char*>(e.member.data());
  if ((e.flags & kZipFlagUtf8) != 0) {
    if (const std::size_t bad = utf8_invalid_at(s, e.member.size()); bad != e.member.size()) {
      return Status(Errc::parse_error, "npz: a member name flagged UTF-8 is invalid UTF-8 at byte ", bad);
    }
  } else {
    for (std::size_t i = 0; i < e.member.size(); ++i) {
      if (s[i] >= 0x80) {
        return Status(Errc::unsupported, "npz: member name byte ", i,
                      " is not ASCII and the name is not flagged UTF-8 (bit 11)");
      }
    }
  }
  const std::string_view ext = ".npy";
  if (e.member.size() < ext.size() || e.member.substr(e.member.size() - ext.size()) != ext) {
    return Status(Errc::unsupported, "npz: member '", e.member, "' is not a .npy array (np.savez writes only <name>.npy)");
  }
  return Status{};
}

// The flags and method every member must have (central and local alike).
inline Status zip_check_storage(const ZipEntry& e) noexcept {
  if ((e.flags & (kZipFlagEncrypted | kZipFlagStrongEncryption | kZipFlagMaskedHeaders)) != 0) {
    return Status(Errc::unsupported, "npz: member '", e.member, "' is encrypted (flags ", Hex32(e.flags).view(),
                  "); only plain archives are read");
  }
  if ((e.flags & ~(kZipFlagDescriptor | kZipFlagUtf8)) != 0) {
    return Status(Errc::unsupported, "npz: member '", e.member, "' has general-purpose flags ",
                  Hex32(e.flags).view(), " (only bits 3 and 11 are read)");
  }
  if (e.method == 8) {
    return Status(Errc::unsupported, "npz: member '", e.member,
                  "' is compressed with deflate: write the file with np.savez, not np.savez_compressed");
  }
  if (e.method != 0) {
    return Status(Errc::unsupported, "npz: member '", e.member, "' uses compression method ", e.method,
                  " (only 0, stored, is read)");
  }
  if (e.compressed != e.uncompressed) {
    return Status(Errc::parse_error, "npz: member '", e.member, "' is stored but its sizes differ (compressed ",
                  e.compressed, ", uncompressed ", e.uncompressed, ")");
  }
  return Status{};
}

// The member whose central entry is e: its local header at e.local (== `start`, checked by the
// caller), the data and any data descriptor, all before `limit` (the central directory). Sets
// `data` to the data's offset and `end` to where the member ends.
inline Status zip_read_local(const unsigned char* u, std::uint64_t limit, const ZipEntry& e, std::uint64_t& data,
                             std::uint64_t& end) noexcept {
  const std::uint64_t lo = e.local;
  if (limit - lo < kZipLocalSize) {
    return Status(Errc::out_of_range, "npz: member '", e.member, "': its local header at byte ", lo,
                  " runs past the central directory at byte ", limit);
  }
  const unsigned char* h = u + lo;
  if (zip_u32(h) != kZipLocalSig) {
    return Status(Errc::parse_error, "npz: member '", e.member, "': no local header signature at byte ", lo);
  }
  const std::uint32_t flags = zip_u16(h + 6), method = zip_u16(h + 8), crc = zip_u32(h + 14);
  const std::uint32_t csize = zip_u32(h + 18), usize = zip_u32(h + 22);
  const std::uint32_t nlen = zip_u16(h + 26), elen = zip_u16(h + 28);
  if (flags != e.flags) {
    return Status(Errc::parse_error, "npz: member '", e.member, "': local header flags ", Hex32(flags).view(),
                  " differ from the central directory's ", Hex32(e.flags).view());
  }
  if (method != e.method) {
    return Status(Errc::parse_error, "npz: member '", e.member, "': local header method ", method,
                  " differs from the central directory's ", e.method);
  }
  if (limit - lo - kZipLocalSize < std::uint64_t{nlen} + elen) {
    return Status(Errc::out_of_range, "npz: member '", e.member, "': the local header's name and extra fields run past the central directory");
  }
  const std::string_view name(reinterpret_cast<const char*>(h + kZipLocalSize), nlen);
  if (name != e.member) {
    return Status(Errc::parse_error, "npz: member '", e.member, "': the local header names it '", name, "'");
  }
  Zip64Sizes z64;
  VDT_TRY(zip_extra_fields(h + kZipLocalSize + nlen, elen, e.member, "local", &z64));
  const bool descriptor = (flags & kZipFlagDescriptor) != 0;
  // Sizes in the header: the 32-bit fields, or the ZIP64 field's when they are saturated.
  const std::uint64_t lc = csize == 0xFFFFFFFFU && z64.found ? z64.compressed : csize;
  const std::uint64_t lu = usize == 0xFFFFFFFFU && z64.found ? z64.uncompressed : usize;
  if (!descriptor) {
    if (crc != e.crc) {
      return Status(Errc::parse_error, "npz: member '", e.member, "': local header crc-32 ", Hex32(crc).view(),
                    " differs from the central directory's ", Hex32(e.crc).view());
    }
    if (lc != e.compressed || lu != e.uncompressed ||
        (z64.found && (z64.compressed != e.compressed || z64.uncompressed != e.uncompressed))) {
      return Status(Errc::parse_error, "npz: member '", e.member, "': local header sizes (", lc, ", ", lu,
                    z64.found ? "; ZIP64 field " : ")", z64.found ? z64.compressed : 0, z64.found ? ", " : "",
                    z64.found ? z64.uncompressed : 0, z64.found ? ")" : "", " differ from the central directory's ",
                    e.compressed);
    }
  } else if (crc != 0 || lc != 0 || lu != 0 || (z64.found && (z64.compressed != 0 || z64.uncompressed != 0))) {
    return Status(Errc::parse_error, "npz: member '", e.member,
                  "': flag bit 3 (data descriptor) is set but the local header's crc-32 and sizes are not zero");
  }
  data = lo + kZipLocalSize + nlen + elen;
  if (limit - data < e.compressed) {
    return Status(Errc::out_of_range, "npz: member '", e.member, "': its ", e.compressed, " bytes at byte ", data,
                  " run past the central directory at byte ", limit);
  }
  end = data + e.compressed;
  if (descriptor) {
    // [signature] crc-32, compressed and uncompressed sizes: 8 bytes each with a ZIP64 field. The
    // signature is optional (APPNOTE 4.3.9.3); zipfile writes it. A descriptor without one whose
    // CRC happens to spell it is misread, and then refused by the checks below, never accepted.
    const std::size_t w = z64.found ? 8 : 4;
    const bool sig = limit - end >= 4 && zip_u32(u + end) == kZipDescriptorSig;
    const std::uint64_t len = (sig ? 4 : 0) + 4 + 2 * w;
    if (limit - end < len) {
      return Status(Errc::out_of_range, "npz: member '", e.member, "': its data descriptor at byte ", end,
                    " runs past the central directory");
    }
    const unsigned char* d = u + end + (sig ? 4 : 0);
    if (zip_u32(d) != e.crc || load_bits(d + 4, w, ByteOrder::little) != e.compressed ||
        load_bits(d + 4 + w, w, ByteOrder::little) != e.uncompressed) {
      return Status(Errc::parse_error, "npz: member '", e.member,
                    "': its data descriptor's crc-32 or sizes differ from the central directory's");
    }
    end += len;
  }
  return Status{};
}

}  // namespace detail

// Parses a whole .npz file held in `bytes` (which must outlive the result). The arrays go into
// table[0..capacity), in file order; the result's archive points into it.
inline Expected<NpzFile> parse_npz(const void* bytes, std::size_t size, TensorInfo* table, std::size_t capacity,
                                   const NpzOptions& options = {}) noexcept {
  using namespace detail;
  const auto* u = static_cast<const unsigned char*>(bytes);
  if (size < kZipEocdSize) {
    return Status(Errc::parse_error, "npz: the file has ", size,
                  " bytes, fewer than the 22 of a ZIP end of central directory record");
  }
  // The EOCD nearest the end whose comment ends exactly at the end of the file.
  const std::size_t last = size - kZipEocdSize;
  const std::size_t lowest = last > 65535 ? last - 65535 : 0;
  std::size_t eocd = size;
  for (std::size_t p = last + 1; p-- > lowest;) {
    if (u[p] == 0x50 && zip_u32(u + p) == kZipEocdSig && zip_u16(u + p + 20) == last - p) {
      eocd = p;
      break;
    }
  }
  if (eocd == size) {
    return Status(Errc::parse_error, "npz: no ZIP end of central directory record in the last ", size - lowest,
                  " bytes (not a ZIP archive, or truncated)");
  }
  const unsigned char* r = u + eocd;
  const std::uint32_t disk = zip_u16(r + 4), cd_disk = zip_u16(r + 6), disk_entries = zip_u16(r + 8),
                      entries = zip_u16(r + 10), cd_size = zip_u32(r + 12), cd_offset = zip_u32(r + 16);
  if (disk == 0xFFFF || cd_disk == 0xFFFF || disk_entries == 0xFFFF || entries == 0xFFFF ||
      cd_size == 0xFFFFFFFFU || cd_offset == 0xFFFFFFFFU) {
    return Status(Errc::unsupported, "npz: the end of central directory record defers to ZIP64 records "
                                     "(over 65,534 members or 4 GiB), which are not supported");
  }
  if (disk != 0 || cd_disk != 0 || disk_entries != entries) {
    return Status(Errc::unsupported, "npz: the archive spans several disks (disk ", disk, ", central directory on disk ",
                  cd_disk, ", ", disk_entries, " of ", entries, " entries here)");
  }
  if (std::uint64_t{cd_offset} + cd_size != eocd) {
    if (eocd >= 20 && zip_u32(u + eocd - 20) == kZip64LocatorSig) {
      return Status(Errc::unsupported, "npz: the archive has a ZIP64 end of central directory locator; ZIP64 is not supported");
    }
    return Status(Errc::out_of_range, "npz: the central directory (", cd_size, " bytes at byte ", cd_offset,
                  ") does not end where the end of central directory record begins (byte ", eocd, ")");
  }
  if (entries > capacity) {
    return Status(Errc::capacity_exceeded, "npz: the archive has ", entries, " members, more than the table's ",
                  capacity, "; pass a larger table");
  }

  NpzFile file;
  file.comment = std::string_view(reinterpret_cast<const char*>(r + kZipEocdSize), size - eocd - kZipEocdSize);
  const std::uint64_t cd_end = eocd;
  std::uint64_t c = cd_offset;     // the next central directory entry
  std::uint64_t running = 0;       // where the next member must start
  for (std::size_t k = 0; k < entries; ++k) {
    if (cd_end - c < kZipCentralSize) {
      return Status(Errc::out_of_range, "npz: central directory entry ", k, " of ", entries, " at byte ", c,
                    " runs past the central directory's end");
    }
    const unsigned char* h = u + c;
    if (zip_u32(h) != kZipCentralSig) {
      return Status(Errc::parse_error, "npz: no central directory signature for entry ", k, " at byte ", c);
    }
    ZipEntry e;
    e.flags = zip_u16(h + 8);
    e.method = zip_u16(h + 10);
    e.crc = zip_u32(h + 16);
    e.compressed = zip_u32(h + 20);
    e.uncompressed = zip_u32(h + 24);
    const std::uint32_t nlen = zip_u16(h + 28), elen = zip_u16(h + 30), clen = zip_u16(h + 32);
    const std::uint32_t start_disk = zip_u16(h + 34);
    e.local = zip_u32(h + 42);
    if (cd_end - c - kZipCentralSize < std::uint64_t{nlen} + elen + clen) {
      return Status(Errc::out_of_range, "npz: central directory entry ", k,
                    "'s name, extra fields and comment run past the central directory's end");
    }
    e.member = std::string_view(reinterpret_cast<const char*>(h + kZipCentralSize), nlen);
    VDT_TRY(zip_check_name(e));
    if (e.compressed == 0xFFFFFFFFU || e.uncompressed == 0xFFFFFFFFU || e.local == 0xFFFFFFFFU ||
        start_disk == 0xFFFF) {
      return Status(Errc::unsupported, "npz: member '", e.member,
                    "' defers its sizes or offset to ZIP64 (over 4 GiB), which is not supported");
    }
    if (start_disk != 0) {
      return Status(Errc::unsupported, "npz: member '", e.member, "' starts on disk ", start_disk,
                    "; multi-disk archives are not supported");
    }
    VDT_TRY(zip_extra_fields(h + kZipCentralSize + nlen, elen, e.member, "central", nullptr));
    VDT_TRY(zip_check_storage(e));
    if (e.local != running) {
      return Status(Errc::out_of_range, "npz: member '", e.member, "' starts at byte ", e.local,
                    e.local > running ? ", leaving a gap after byte " : ", overlapping the member before, which ends at byte ",
                    running);
    }
    std::uint64_t data = 0, end = 0;
    VDT_TRY(zip_read_local(u, cd_offset, e, data, end));
    const unsigned char* bytes_at = u + data;
    if (options.verify_crc) {
      const std::uint32_t got = crc32(bytes_at, e.uncompressed);
      if (got != e.crc) {
        return Status(Errc::parse_error, "npz: member '", e.member, "': the data's crc-32 is ", Hex32(got).view(),
                      ", the archive records ", Hex32(e.crc).view(), " (corrupt)");
      }
    }
    Expected<TensorInfo> t = parse_npy(bytes_at, e.uncompressed);
    if (!t.has_value()) return Status(t.status().code(), "npz: member '", e.member, "': ", t.status().message());
    table[k] = *t;
    table[k].name = e.member.substr(0, e.member.size() - 4);
    table[k].offset += data;
    running = end;
    c += kZipCentralSize + nlen + elen + clen;
  }
  if (c != cd_end) {
    return Status(Errc::parse_error, "npz: ", cd_end - c, " bytes after the last of the ", entries,
                  " central directory entries");
  }
  if (running != cd_offset) {
    return Status(Errc::out_of_range, "npz: ", cd_offset - running, " bytes between the last member (ending at byte ",
                  running, ") and the central directory");
  }
  // Unique names: sorted by name, a duplicate sits next to its twin; then back to file order.
  std::sort(table, table + entries, [](const TensorInfo& a, const TensorInfo& b) { return a.name < b.name; });
  for (std::size_t k = 1; k < entries; ++k) {
    if (table[k - 1].name == table[k].name) {
      return Status(Errc::parse_error, "npz: two members are named '", table[k].name, ".npy'");
    }
  }
  std::sort(table, table + entries, [](const TensorInfo& a, const TensorInfo& b) { return a.offset < b.offset; });
  file.archive = Archive{table, entries};
  return file;
}

// An .npz file with a fixed-capacity array table, like SafetensorsArchive:
//   NpzArchive<8> npz;  VDT_TRY(npz.open(buffer.data(), buffer.size()));
//   const TensorInfo* pred = npz.find("pred");
template <std::size_t Capacity>
class NpzArchive {
 public:
  Status open(const void* bytes, std::size_t size, const NpzOptions& options = {}) noexcept {
    Expected<NpzFile> f = parse_npz(bytes, size, table_.data(), Capacity, options);
    if (!f.has_value()) {
      file_ = NpzFile{};
      return f.status();
    }
    file_ = *f;
    return Status{};
  }
  const Archive& archive() const noexcept { return file_.archive; }
  const NpzFile& file() const noexcept { return file_; }
  // The array saved as `name` (np.savez(f, name=...)), nullptr when there is none.
  const TensorInfo* find(std::string_view name) const noexcept { return file_.archive.find(name); }

 private:
  std::array<TensorInfo, Capacity> table_{};
  NpzFile file_;
};

}  // namespace vdt::io
