// vdt/io/safetensors.hpp - safetensors reader and writer, strict and allocation-free.
//
// Format (huggingface/safetensors): u64 little-endian header length N, N bytes of UTF-8 JSON
// mapping each tensor name to {"dtype", "shape", "data_offsets": [begin, end)} plus an optional
// "__metadata__" string->string map, then the data buffer, little-endian and C order.
//
// parse_safetensors() applies every rule of the reference reader (SafeTensors::read_metadata
// and Metadata::validate): the 100,000,000-byte header limit, a UTF-8 header, offsets that start
// at 0 and follow each other without gap or overlap once sorted, byte sizes equal to shape x
// dtype size with overflow checks, and data that ends exactly at the end of the buffer. It is
// stricter where the reference is lax: duplicate names, duplicate or unknown fields, invalid
// escapes and non-string metadata values are errors. The JSON is read by a small parser for this
// schema only; it is bounded (no recursion, one pass) and writes only into the caller's table.
// Alignment is never assumed: tensors are views at whatever address the file puts them.
//
// Opening takes O(n log n) for n tensors and allocates nothing: the caller's table is sorted in
// place by name (std::sort, which does not allocate) to find duplicates, then by data offset.
// The tensor count is limited by the caller's table only (`capacity`); the 100,000,000-byte
// header bounds it anyway, below two million (the shortest entry takes 51 bytes).
// __metadata__ holds at most kSafetensorsMaxMetadata (256) keys. Every size and offset sum or
// product goes through checked_mul/checked_add/checked_numel (core/checks.hpp): a shape whose
// non-zero extents multiply past max_elements is refused even when another extent is zero.
//
// write_safetensors() writes what the reference writer writes: tensors ordered by descending
// dtype alignment then name, compact JSON, the header padded with spaces to a multiple of 8. It
// sorts the caller's table into that order in place (O(n log n), no allocation).
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <functional>
#include <string_view>

#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/detail/text_cursor.hpp"
#include "vdt/io/tensor.hpp"

namespace vdt::io {

inline constexpr std::uint64_t kSafetensorsMaxHeader = 100000000;  // reference MAX_HEADER_SIZE
inline constexpr std::size_t kSafetensorsMaxMetadata = 256;        // __metadata__ keys, read or written

struct SafetensorsFile {
  Archive archive;             // the tensors, sorted by data offset
  std::string_view metadata;   // the raw "__metadata__" object text, empty when absent
  std::uint64_t header_size = 0;

  // Copies the decoded metadata value of `key` into out (NUL-terminated); false when absent or
  // when it does not fit in `capacity` bytes.
  bool metadata_value(std::string_view key, char* out, std::size_t capacity) const noexcept;
};

namespace detail {

// Validates UTF-8 (no overlong forms, no surrogates, nothing above U+10FFFF). Returns the
// offset of the first bad byte, or size when all is well.
inline std::size_t utf8_invalid_at(const unsigned char* s, std::size_t size) noexcept {
  std::size_t i = 0;
  while (i < size) {
    const unsigned char c = s[i];
    std::size_t len = 0;
    std::uint32_t cp = 0, min = 0;
    if (c < 0x80) {
      ++i;
      continue;
    } else if ((c & 0xE0) == 0xC0) {
      len = 2, cp = c & 0x1FU, min = 0x80;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3, cp = c & 0x0FU, min = 0x800;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4, cp = c & 0x07U, min = 0x10000;
    } else {
      return i;
    }
    if (len > size - i) return i;
    for (std::size_t k = 1; k < len; ++k) {
      if ((s[i + k] & 0xC0) != 0x80) return i;
      cp = (cp << 6) | (s[i + k] & 0x3FU);
    }
    if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return i;
    i += len;
  }
  return size;
}

// One pass over the header text. Every error names what was expected and the byte offset.
class HeaderParser : public vdt::detail::TextCursor {
 public:
  HeaderParser(const char* text, std::size_t size) noexcept : TextCursor(text, size, "safetensors header") {}

  Status expect(char c, const char* where) noexcept {
    if (eat(c)) return Status{};
    return error("expected '", c, "' ", where);
  }

  // A JSON string: `raw` is the text between the quotes; escapes are validated.
  Status string(std::string_view& raw, bool& escaped, const char* what) noexcept {
    skip_ws();
    if (!peek('"')) return error("expected a string for ", what);
    const std::size_t start = ++i_;
    escaped = false;
    while (true) {
      if (i_ >= n_) return error("unterminated string for ", what);
      const auto c = static_cast<unsigned char>(s_[i_]);
      if (c == '"') break;
      if (c < 0x20) return error("unescaped control character (", static_cast<unsigned>(c), ") in ", what);
      if (c == '\\') {
        escaped = true;
        i_ += (i_ + 1 < n_ && s_[i_ + 1] == 'u') ? 6 : 2;
        continue;
      }
      ++i_;
    }
    if (i_ > n_) return error("unterminated string for ", what);
    raw = std::string_view(s_ + start, i_ - start);
    ++i_;  // closing quote
    if (escaped) {
      unsigned char buf[4];
      for (std::size_t k = 0; k < raw.size();) {
        if (json_next_bytes(raw, k, buf) == 0) return error("invalid escape sequence in ", what);
      }
    }
    return Status{};
  }

  // A non-negative JSON integer that fits in u64.
  Status integer(std::uint64_t& v, const char* what, std::string_view tensor) noexcept {
    skip_ws();
    if (peek('-')) return error("negative ", what, " in tensor '", tensor, "'");
    switch (digits(v)) {
      case Digits::none: return error("expected a non-negative integer as ", what, " in tensor '", tensor, "'");
      case Digits::leading_zero: return error("leading zero in ", what, " in tensor '", tensor, "'");
      case Digits::overflow: return out_of_range(what, " in tensor '", tensor, "' overflows 64 bits");
      case Digits::ok: break;
    }
    if (i_ < n_ && (s_[i_] == '.' || s_[i_] == 'e' || s_[i_] == 'E')) {
      return error("non-integer ", what, " in tensor '", tensor, "'");
    }
    return Status{};
  }
};

// Three-way comparison of two stored JSON string contents after decoding, bytewise as unsigned
// char (UTF-8 byte order is code point order). Names reaching it have valid escapes.
inline int json_strings_compare(std::string_view a, bool a_esc, std::string_view b, bool b_esc) noexcept {
  if (!a_esc && !b_esc) {
    const int c = a.compare(b);
    return c < 0 ? -1 : c > 0 ? 1 : 0;
  }
  class Decoded {
   public:
    Decoded(std::string_view s, bool esc) noexcept : s_(s), esc_(esc) {}
    bool next(unsigned char& c) noexcept {
      if (p_ == n_) {
        if (i_ >= s_.size()) return false;
        n_ = esc_ ? json_next_bytes(s_, i_, buf_) : (buf_[0] = static_cast<unsigned char>(s_[i_++]), std::size_t{1});
        p_ = 0;
        if (n_ == 0) return false;
      }
      c = buf_[p_++];
      return true;
    }

   private:
    std::string_view s_;
    bool esc_;
    std::size_t i_ = 0, n_ = 0, p_ = 0;
    unsigned char buf_[4] = {};
  };
  Decoded da(a, a_esc), db(b, b_esc);
  while (true) {
    unsigned char ca = 0, cb = 0;
    const bool more_a = da.next(ca), more_b = db.next(cb);
    if (!more_a || !more_b) return more_a ? 1 : more_b ? -1 : 0;
    if (ca != cb) return ca < cb ? -1 : 1;
  }
}

inline bool json_strings_equal(std::string_view a, bool a_esc, std::string_view b, bool b_esc) noexcept {
  return json_strings_compare(a, a_esc, b, b_esc) == 0;
}

// In items[0..n) sorted by decoded name, the entry that repeats an earlier name first in the text
// (the second occurrence with the lowest address), or nullptr when all names differ. O(n).
// name_of(item) returns the item's stored string_view, escaped(item) its escape flag.
template <class T, class NameOf, class Escaped>
const T* first_repeat(const T* items, std::size_t n, NameOf name_of, Escaped escaped) noexcept {
  const T* best = nullptr;
  const std::less<const char*> before;
  for (std::size_t r = 0; r < n;) {
    std::size_t e = r + 1;
    while (e < n && json_strings_equal(name_of(items[r]), escaped(items[r]), name_of(items[e]), escaped(items[e]))) ++e;
    // In a run of equal names, the two lowest addresses: the first occurrence and its first repeat.
    std::size_t lo = r, second = e;
    for (std::size_t k = r + 1; k < e; ++k) {
      const char* at = name_of(items[k]).data();
      if (before(at, name_of(items[lo]).data())) {
        second = lo;
        lo = k;
      } else if (second == e || before(at, name_of(items[second]).data())) {
        second = k;
      }
    }
    if (second != e && (best == nullptr || before(name_of(items[second]).data(), name_of(*best).data()))) {
      best = &items[second];
    }
    r = e;
  }
  return best;
}

inline bool json_key_is(std::string_view raw, bool escaped, std::string_view key) noexcept {
  TensorInfo probe;
  probe.name = raw;
  probe.name_escaped = escaped;
  return probe.name_equals(key);
}

// The dtype for a safetensors name. Names the reference defines but vdt does not handle give
// unsupported; anything else is a parse error.
inline Status parse_dtype(std::string_view name, DType& out, std::string_view tensor) noexcept {
  constexpr DType all[] = {DType::bool_, DType::u8,  DType::i8,  DType::i16, DType::f16,
                           DType::bf16,  DType::i32, DType::f32, DType::f64, DType::i64};
  for (DType t : all) {
    if (name == dtype_name(t)) {
      out = t;
      return Status{};
    }
  }
  constexpr std::string_view known[] = {"U16", "U32", "U64", "F8_E5M2", "F8_E4M3", "F8_E8M0",
                                        "F8_E4M3FNUZ", "F8_E5M2FNUZ", "F4", "F6_E2M3", "F6_E3M2",
                                        "C64"};
  for (std::string_view k : known) {
    if (name == k) {
      return Status(Errc::unsupported, "safetensors: tensor '", tensor, "' has dtype ", name,
                    ", valid safetensors but not supported by vdt");
    }
  }
  return Status(Errc::parse_error, "safetensors: tensor '", tensor, "' has unknown dtype '", name,
                "'");
}

// {"dtype": ..., "shape": [...], "data_offsets": [b, e]} for one tensor.
inline Status parse_tensor_entry(HeaderParser& p, TensorInfo& t) noexcept {
  VDT_TRY(p.expect('{', "to open a tensor entry"));
  bool have_dtype = false, have_shape = false, have_offsets = false;
  if (!p.eat('}')) {
    do {
      std::string_view key;
      bool key_esc = false;
      VDT_TRY(p.string(key, key_esc, "a field name"));
      VDT_TRY(p.expect(':', "after a field name"));
      if (json_key_is(key, key_esc, "dtype")) {
        if (have_dtype) return p.error("duplicate field 'dtype' in tensor '", t.name, "'");
        std::string_view dt;
        bool dt_esc = false;
        VDT_TRY(p.string(dt, dt_esc, "dtype"));
        VDT_TRY(parse_dtype(dt, t.dtype, t.name));
        have_dtype = true;
      } else if (json_key_is(key, key_esc, "shape")) {
        if (have_shape) return p.error("duplicate field 'shape' in tensor '", t.name, "'");
        VDT_TRY(p.expect('[', "to open a shape"));
        t.rank = 0;
        if (!p.eat(']')) {
          do {
            if (t.rank == kMaxRank) {
              return Status(Errc::capacity_exceeded, "safetensors: tensor '", t.name,
                            "' has more than ", kMaxRank, " dimensions");
            }
            VDT_TRY(p.integer(t.shape[t.rank], "dimension", t.name));
            ++t.rank;
          } while (p.eat(','));
          VDT_TRY(p.expect(']', "to close a shape"));
        }
        have_shape = true;
      } else if (json_key_is(key, key_esc, "data_offsets")) {
        if (have_offsets) return p.error("duplicate field 'data_offsets' in tensor '", t.name, "'");
        std::uint64_t b = 0, e = 0;
        VDT_TRY(p.expect('[', "to open data_offsets"));
        VDT_TRY(p.integer(b, "data_offsets", t.name));
        VDT_TRY(p.expect(',', "between the two data_offsets"));
        VDT_TRY(p.integer(e, "data_offsets", t.name));
        VDT_TRY(p.expect(']', "after the two data_offsets"));
        t.offset = b;
        t.nbytes = e;  // the end offset, until validation turns it into a size
        have_offsets = true;
      } else {
        return p.error("unknown field '", key, "' in tensor '", t.name, "'");
      }
    } while (p.eat(','));
    VDT_TRY(p.expect('}', "to close a tensor entry"));
  }
  if (!have_dtype) return p.error("tensor '", t.name, "' has no dtype");
  if (!have_shape) return p.error("tensor '", t.name, "' has no shape");
  if (!have_offsets) return p.error("tensor '", t.name, "' has no data_offsets");
  return Status{};
}

struct MetadataKey {
  std::string_view raw;
  bool escaped = false;
};

// {"key": "value", ...} for __metadata__, checking that keys are unique and values strings.
// The keys are sorted in a fixed local array, so the duplicate check is O(k log k).
inline Status parse_metadata(HeaderParser& p, std::string_view text, std::string_view& out) noexcept {
  p.skip_ws();
  const std::size_t start = p.pos();
  VDT_TRY(p.expect('{', "to open __metadata__"));
  MetadataKey keys[kSafetensorsMaxMetadata];
  std::size_t n = 0;
  if (!p.eat('}')) {
    do {
      std::string_view key, value;
      bool key_esc = false, value_esc = false;
      VDT_TRY(p.string(key, key_esc, "a __metadata__ key"));
      VDT_TRY(p.expect(':', "after a __metadata__ key"));
      p.skip_ws();
      if (!p.peek('"')) return p.error("__metadata__ value of '", key, "' is not a string");
      VDT_TRY(p.string(value, value_esc, "a __metadata__ value"));
      if (n == kSafetensorsMaxMetadata) {
        return Status(Errc::capacity_exceeded, "safetensors: __metadata__ has more than ", kSafetensorsMaxMetadata,
                      " keys");
      }
      keys[n].raw = key;
      keys[n++].escaped = key_esc;
    } while (p.eat(','));
    VDT_TRY(p.expect('}', "to close __metadata__"));
  }
  std::sort(keys, keys + n, [](const MetadataKey& a, const MetadataKey& b) {
    return json_strings_compare(a.raw, a.escaped, b.raw, b.escaped) < 0;
  });
  const MetadataKey* dup = first_repeat(
      keys, n, [](const MetadataKey& k) { return k.raw; }, [](const MetadataKey& k) { return k.escaped; });
  if (dup != nullptr) {
    return Status(Errc::parse_error, "safetensors header: duplicate __metadata__ key '", dup->raw, "' at byte ",
                  static_cast<std::size_t>(dup->raw.data() - text.data()) - 1);
  }
  out = text.substr(start, p.pos() - start);
  return Status{};
}

// The byte size of tensor t (shape x dtype size), every product checked: 64-bit overflow first
// (as the reference reports it), then vdt's element limit, which a zero extent does not lift.
inline Status tensor_nbytes(const TensorInfo& t, const char* context, std::uint64_t& nbytes) noexcept {
  std::uint64_t elems = 1;
  for (std::size_t d = 0; d < t.rank; ++d) {
    if (!checked_mul(elems, t.shape[d], elems)) {
      return Status(Errc::out_of_range, context, ": the shape of tensor '", t.name, "' overflows 64 bits");
    }
  }
  if (!checked_mul(elems, std::uint64_t{dtype_size(t.dtype)}, nbytes)) {
    return Status(Errc::out_of_range, context, ": the byte size of tensor '", t.name, "' overflows 64 bits");
  }
  std::uint64_t numel = 0;
  if (Status st = checked_numel(t.shape, t.rank, numel, "shape"); !st.is_ok()) {
    return Status(st.code(), context, ": tensor '", t.name, "' ", st.message());
  }
  return Status{};
}

}  // namespace detail

namespace detail {
// The weight layout of __metadata__ (io/bind.hpp): no "vdt.layout" or "torch" is torch's layout
// (width 0), "packed" needs "vdt.panel_width", a decimal in [1, 1024].
inline Status read_weight_layout(const SafetensorsFile& file, int& width) noexcept;
}  // namespace detail

// Parses a whole safetensors file held in `bytes` (which must outlive the result). Tensor
// entries go into table[0..capacity); the result's archive points into it.
inline Expected<SafetensorsFile> parse_safetensors(const void* bytes, std::size_t size,
                                                   TensorInfo* table,
                                                   std::size_t capacity) noexcept {
  const auto* u = static_cast<const unsigned char*>(bytes);
  if (size < 8) {
    return Status(Errc::parse_error, "safetensors: the file has ", size,
                  " bytes, fewer than the 8-byte header length");
  }
  const std::uint64_t n = detail::load_bits(u, 8, ByteOrder::little);
  if (n > kSafetensorsMaxHeader) {
    return Status(Errc::capacity_exceeded, "safetensors: header length ", n, " exceeds the ",
                  kSafetensorsMaxHeader, "-byte limit");
  }
  if (n > size - 8) {
    return Status(Errc::out_of_range, "safetensors: header length ", n, " runs past the end of the ",
                  size, "-byte file");
  }
  const auto hsize = static_cast<std::size_t>(n);
  const char* text = reinterpret_cast<const char*>(u + 8);
  if (const std::size_t bad = detail::utf8_invalid_at(u + 8, hsize); bad != hsize) {
    return Status(Errc::parse_error, "safetensors header: invalid UTF-8 at byte ", bad);
  }

  detail::HeaderParser p(text, hsize);
  SafetensorsFile file;
  file.header_size = n;
  std::size_t count = 0;
  bool have_metadata = false;
  p.skip_ws();
  if (!p.peek('{')) return p.error("the header does not start with '{'");
  VDT_TRY(p.expect('{', "to open the header"));
  if (!p.eat('}')) {
    do {
      std::string_view name;
      bool escaped = false;
      VDT_TRY(p.string(name, escaped, "a tensor name"));
      VDT_TRY(p.expect(':', "after a tensor name"));
      if (detail::json_key_is(name, escaped, "__metadata__")) {
        if (have_metadata) return p.error("duplicate __metadata__");
        VDT_TRY(detail::parse_metadata(p, std::string_view(text, hsize), file.metadata));
        have_metadata = true;
        continue;
      }
      if (count == capacity) {
        return Status(Errc::capacity_exceeded, "safetensors: more than ", capacity,
                      " tensors; pass a larger table");
      }
      TensorInfo& t = table[count];
      t = TensorInfo{};
      t.name = name;
      t.name_escaped = escaped;
      VDT_TRY(detail::parse_tensor_entry(p, t));
      ++count;
    } while (p.eat(','));
    VDT_TRY(p.expect('}', "to close the header"));
  }
  p.skip_ws();
  if (!p.at_end()) return p.error("unexpected text after the header object");

  // Unique names: sorted by decoded name, a duplicate sits next to its twin (O(n log n), in place).
  std::sort(table, table + count, [](const TensorInfo& a, const TensorInfo& b) {
    return detail::json_strings_compare(a.name, a.name_escaped, b.name, b.name_escaped) < 0;
  });
  const TensorInfo* dup = detail::first_repeat(
      table, count, [](const TensorInfo& t) { return t.name; }, [](const TensorInfo& t) { return t.name_escaped; });
  if (dup != nullptr) {
    return Status(Errc::parse_error, "safetensors header: duplicate tensor name '", dup->name, "' at byte ",
                  static_cast<std::size_t>(dup->name.data() - text) - 1);
  }

  // Validation, in the reference's order: by (begin, end), each tensor starts where the last
  // ended, and its byte size is exactly shape x dtype size. Names break ties, so that which of
  // two overlapping tensors is reported does not depend on the sort.
  std::sort(table, table + count, [](const TensorInfo& a, const TensorInfo& b) {
    if (a.offset != b.offset) return a.offset < b.offset;
    if (a.nbytes != b.nbytes) return a.nbytes < b.nbytes;
    return detail::json_strings_compare(a.name, a.name_escaped, b.name, b.name_escaped) < 0;
  });
  const unsigned char* data = u + 8 + hsize;
  const std::uint64_t data_size = size - 8 - n;
  std::uint64_t running = 0;
  for (std::size_t k = 0; k < count; ++k) {
    TensorInfo& t = table[k];
    const std::uint64_t b = t.offset, e = t.nbytes;
    if (e < b) {
      return Status(Errc::out_of_range, "safetensors: tensor '", t.name, "' ends (", e,
                    ") before it begins (", b, ")");
    }
    if (b != running) {
      return Status(Errc::out_of_range, "safetensors: tensor '", t.name, "' starts at ", b,
                    b > running ? ", leaving a gap after " : ", overlapping the data before ",
                    running);
    }
    std::uint64_t need = 0;
    VDT_TRY(detail::tensor_nbytes(t, "safetensors", need));
    if (e - b != need) {
      return Status(Errc::shape_mismatch, "safetensors: tensor '", t.name, "' holds ", e - b,
                    " bytes but its shape and dtype need ", need);
    }
    running = e;
    if (e > data_size) continue;  // reported below as a truncated buffer
    t.nbytes = e - b;
    t.data = data + b;
  }
  if (running != data_size) {
    if (running > data_size) {
      return Status(Errc::out_of_range, "safetensors: the tensors need ", running,
                    " data bytes but the file has ", data_size, " (truncated)");
    }
    return Status(Errc::parse_error, "safetensors: ", data_size - running,
                  " trailing bytes after the last tensor");
  }
  file.archive = Archive{table, count};
  VDT_TRY(detail::read_weight_layout(file, file.archive.panel_width));
  return file;
}

inline bool SafetensorsFile::metadata_value(std::string_view key, char* out,
                                            std::size_t capacity) const noexcept {
  if (metadata.empty()) return false;
  detail::HeaderParser p(metadata.data(), metadata.size());
  if (!p.eat('{') || p.eat('}')) return false;
  do {
    std::string_view k, v;
    bool k_esc = false, v_esc = false;
    if (!p.string(k, k_esc, "key").is_ok() || !p.eat(':') || !p.string(v, v_esc, "value").is_ok()) {
      return false;
    }
    if (detail::json_key_is(k, k_esc, key)) {
      std::size_t w = 0;
      unsigned char buf[4];
      for (std::size_t i = 0; i < v.size();) {
        const std::size_t m = v_esc ? detail::json_next_bytes(v, i, buf)
                                    : (buf[0] = static_cast<unsigned char>(v[i++]), 1);
        if (m + 1 > capacity - w) return false;  // w <= capacity always
        for (std::size_t j = 0; j < m; ++j) out[w++] = static_cast<char>(buf[j]);
      }
      if (capacity == 0) return false;
      out[w] = '\0';
      return true;
    }
  } while (p.eat(','));
  return false;
}

inline Status detail::read_weight_layout(const SafetensorsFile& file, int& width) noexcept {
  width = 0;
  char layout[16], pw[16];
  if (!file.metadata_value("vdt.layout", layout, sizeof layout)) {
    if (file.metadata.find("vdt.layout") == std::string_view::npos) return Status{};
    return Status(Errc::unsupported, "safetensors: __metadata__ vdt.layout is neither 'torch' nor 'packed'");
  }
  const std::string_view l(layout);
  if (l == "torch") return Status{};
  if (l != "packed") {
    return Status(Errc::unsupported, "safetensors: __metadata__ vdt.layout '", l, "' is neither 'torch' nor 'packed'");
  }
  int v = 0;
  bool digits = file.metadata_value("vdt.panel_width", pw, sizeof pw) && pw[0] != '\0';
  for (const char* c = pw; digits && *c != '\0'; ++c) {
    digits = *c >= '0' && *c <= '9' && v <= 1024;
    v = v * 10 + (*c - '0');
  }
  if (!digits || v < 1 || v > 1024) {
    return Status(Errc::parse_error,
                  "safetensors: __metadata__ vdt.layout is 'packed' but vdt.panel_width is not a number in [1, 1024]");
  }
  width = v;
  return Status{};
}

// A safetensors file with a fixed-capacity tensor table, for firmware and tests:
//   SafetensorsArchive<256> weights;  VDT_TRY(weights.open(bytes, size));
template <std::size_t Capacity>
class SafetensorsArchive {
 public:
  Status open(const void* bytes, std::size_t size) noexcept {
    Expected<SafetensorsFile> f = parse_safetensors(bytes, size, table_.data(), Capacity);
    if (!f.has_value()) return f.status();
    file_ = *f;
    return Status{};
  }
  const Archive& archive() const noexcept { return file_.archive; }
  const SafetensorsFile& file() const noexcept { return file_; }

 private:
  std::array<TensorInfo, Capacity> table_{};
  SafetensorsFile file_;
};

// ---- writer -----------------------------------------------------------------------------------

struct MetadataEntry {
  std::string_view key;
  std::string_view value;
};

namespace detail {

// Writes s as a JSON string body (quotes excluded), escaping what JSON requires.
template <class Put>
void put_json_string(Put& put, std::string_view s) noexcept {
  constexpr char hex[] = "0123456789abcdef";
  for (char c : s) {
    const auto u = static_cast<unsigned char>(c);
    if (c == '"' || c == '\\') {
      const char esc[2] = {'\\', c};
      put(esc, 2);
    } else if (u < 0x20) {
      // serde_json's spelling: the short escapes where JSON has them, \u00xx otherwise.
      const char* short_esc = c == '\b' ? "\\b" : c == '\f' ? "\\f" : c == '\n' ? "\\n"
                            : c == '\r' ? "\\r" : c == '\t' ? "\\t" : nullptr;
      if (short_esc != nullptr) {
        put(short_esc, 2);
      } else {
        const char esc[6] = {'\\', 'u', '0', '0', hex[u >> 4], hex[u & 15]};
        put(esc, 6);
      }
    } else {
      put(&c, 1);
    }
  }
}

template <class Put>
void put_text(Put& put, std::string_view s) noexcept {
  put(s.data(), s.size());
}

// The reference order: descending dtype alignment (vdt's DType enumerators follow the
// reference's Dtype order), then ascending name.
inline bool write_before(const TensorInfo& a, const TensorInfo& b) noexcept {
  if (a.dtype != b.dtype) return a.dtype > b.dtype;
  return a.name < b.name;
}

// The metadata in ascending key order, as indices into the caller's (const) array: at most
// kSafetensorsMaxMetadata of them, so the order lives on the stack.
struct MetadataOrder {
  std::uint16_t index[kSafetensorsMaxMetadata] = {};
  std::size_t count = 0;

  MetadataOrder(const MetadataEntry* meta, std::size_t n) noexcept {
    count = n < kSafetensorsMaxMetadata ? n : kSafetensorsMaxMetadata;
    for (std::size_t i = 0; i < count; ++i) index[i] = static_cast<std::uint16_t>(i);
    std::sort(index, index + count, [meta](std::uint16_t a, std::uint16_t b) { return meta[a].key < meta[b].key; });
  }
};

// Puts the table in the reference order, in place.
inline void sort_for_writing(TensorInfo* t, std::size_t n) noexcept {
  if (n > 1) std::sort(t, t + n, write_before);
}

// Emits the header JSON (unpadded) through put; t is in the reference order already.
template <class Put>
void put_header(Put& put, const TensorInfo* t, std::size_t n, const MetadataEntry* meta,
                const MetadataOrder& order) noexcept {
  put_text(put, "{");
  bool first = true;
  if (order.count > 0) {
    put_text(put, "\"__metadata__\":{");
    for (std::size_t k = 0; k < order.count; ++k) {
      const MetadataEntry& m = meta[order.index[k]];
      if (k > 0) put_text(put, ",");
      put_text(put, "\"");
      put_json_string(put, m.key);
      put_text(put, "\":\"");
      put_json_string(put, m.value);
      put_text(put, "\"");
    }
    put_text(put, "}");
    first = false;
  }
  std::uint64_t offset = 0;
  for (std::size_t k = 0; k < n; ++k) {
    if (!first) put_text(put, ",");
    first = false;
    put_text(put, "\"");
    put_json_string(put, t[k].name);
    put_text(put, "\":{\"dtype\":\"");
    put_text(put, dtype_name(t[k].dtype));
    put_text(put, "\",\"shape\":[");
    for (std::size_t d = 0; d < t[k].rank; ++d) {
      if (d > 0) put_text(put, ",");
      vdt::detail::put_decimal(put, t[k].shape[d]);
    }
    put_text(put, "],\"data_offsets\":[");
    vdt::detail::put_decimal(put, offset);
    put_text(put, ",");
    if (!checked_add(offset, t[k].nbytes, offset)) offset = UINT64_MAX;  // refused by check_writable
    vdt::detail::put_decimal(put, offset);
    put_text(put, "]}");
  }
  put_text(put, "}");
}

// Checks what the writer needs and sorts the table into the reference order. Duplicates are
// found as neighbours after sorting by name (O(n log n), in place, no allocation).
inline Status check_writable(TensorInfo* t, std::size_t n, const MetadataEntry* meta, std::size_t nmeta) noexcept {
  std::uint64_t total = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (t[i].name_escaped) {
      return Status(Errc::invalid_argument, "safetensors writer: tensor '", t[i].name,
                    "' has an escaped name; pass the decoded name");
    }
    if (t[i].byte_order != ByteOrder::little || (t[i].memory_order != MemoryOrder::c && t[i].rank > 1)) {
      return Status(Errc::invalid_argument, "safetensors writer: tensor '", t[i].name,
                    "' must be little-endian and in C order");
    }
    if (t[i].rank > kMaxRank) {
      return Status(Errc::invalid_argument, "safetensors writer: tensor '", t[i].name, "' has rank ", t[i].rank,
                    ", more than ", kMaxRank);
    }
    std::uint64_t need = 0;
    VDT_TRY(tensor_nbytes(t[i], "safetensors writer", need));
    if (t[i].nbytes != need) {
      return Status(Errc::shape_mismatch, "safetensors writer: tensor '", t[i].name, "' has ", t[i].nbytes,
                    " bytes, its shape and dtype need ", need);
    }
    if (static_cast<std::uint64_t>(static_cast<std::size_t>(need)) != need || !checked_add(total, need, total)) {
      return Status(Errc::capacity_exceeded, "safetensors writer: the tensors up to '", t[i].name,
                    "' hold more bytes than this machine can address");
    }
    if (t[i].name == "__metadata__") {
      return Status(Errc::invalid_argument, "safetensors writer: '__metadata__' is not a tensor name");
    }
  }
  if (n > 1) {
    std::sort(t, t + n, [](const TensorInfo& a, const TensorInfo& b) { return a.name < b.name; });
    for (std::size_t i = 1; i < n; ++i) {
      if (t[i - 1].name == t[i].name) {
        return Status(Errc::invalid_argument, "safetensors writer: duplicate tensor name '", t[i].name, "'");
      }
    }
  }
  sort_for_writing(t, n);
  if (nmeta > kSafetensorsMaxMetadata) {
    return Status(Errc::capacity_exceeded, "safetensors writer: ", nmeta, " metadata entries, more than the ",
                  kSafetensorsMaxMetadata, " a safetensors reader accepts");
  }
  const MetadataOrder order(meta, nmeta);
  for (std::size_t k = 1; k < order.count; ++k) {
    if (meta[order.index[k - 1]].key == meta[order.index[k]].key) {
      return Status(Errc::invalid_argument, "safetensors writer: duplicate metadata key '",
                    meta[order.index[k]].key, "'");
    }
  }
  return Status{};
}

// The byte count of the header put_header() writes, before padding.
inline std::uint64_t header_size(const TensorInfo* t, std::size_t n, const MetadataEntry* meta,
                                 const MetadataOrder& order) noexcept {
  std::uint64_t header = 0;
  auto count = [&](const void*, std::size_t len) {
    if (!checked_add(header, std::uint64_t{len}, header)) header = UINT64_MAX;
  };
  put_header(count, t, n, meta, order);
  return header;
}

// header rounded up to a multiple of 8 (the reference pads with spaces); false past 64 bits.
inline bool padded_header_size(std::uint64_t header, std::uint64_t& padded) noexcept {
  if (!checked_add(header, std::uint64_t{7}, padded)) return false;
  padded = padded / 8 * 8;
  return true;
}

}  // namespace detail

// Bytes write_safetensors() produces for these tensors and metadata, or UINT64_MAX when the
// total does not fit 64 bits or there are more than kSafetensorsMaxMetadata entries. Like the
// writer, it sorts `tensors` into the file's order in place (the header's offsets depend on it).
inline std::uint64_t safetensors_size(TensorInfo* tensors, std::size_t n, const MetadataEntry* meta = nullptr,
                                      std::size_t nmeta = 0) noexcept {
  if (nmeta > kSafetensorsMaxMetadata) return UINT64_MAX;
  detail::sort_for_writing(tensors, n);
  const detail::MetadataOrder order(meta, nmeta);
  std::uint64_t total = 0;
  if (!detail::padded_header_size(detail::header_size(tensors, n, meta, order), total) ||
      !checked_add(total, std::uint64_t{8}, total)) {
    return UINT64_MAX;
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!checked_add(total, tensors[i].nbytes, total)) return UINT64_MAX;
  }
  return total;
}

// Writes a safetensors file through sink(const void* bytes, std::size_t size) -> bool (false
// stops with io_error). Tensors are TensorInfo views with plain (unescaped) names; for data in
// your own arrays, fill name, dtype, rank, shape, data and nbytes. The table is reordered in
// place into the file's order (descending dtype alignment, then name), also when it is refused.
template <class Sink>
Status write_safetensors(Sink&& sink, TensorInfo* tensors, std::size_t n, const MetadataEntry* meta = nullptr,
                         std::size_t nmeta = 0) noexcept {
  VDT_TRY(detail::check_writable(tensors, n, meta, nmeta));
  const detail::MetadataOrder order(meta, nmeta);
  std::uint64_t padded = 0;
  const std::uint64_t header = detail::header_size(tensors, n, meta, order);
  if (!detail::padded_header_size(header, padded) || padded > kSafetensorsMaxHeader) {
    return Status(Errc::capacity_exceeded, "safetensors writer: the header takes ", header, " bytes, over the ",
                  kSafetensorsMaxHeader, "-byte limit of safetensors readers");
  }
  bool ok = true;
  auto put = [&](const void* p, std::size_t len) {
    if (ok && len > 0) ok = sink(p, len);
  };
  unsigned char len8[8];
  for (int i = 0; i < 8; ++i) len8[i] = static_cast<unsigned char>(padded >> (8 * i));
  put(len8, 8);
  detail::put_header(put, tensors, n, meta, order);
  for (std::uint64_t i = header; i < padded; ++i) put(" ", 1);
  for (std::size_t k = 0; k < n; ++k) put(tensors[k].data, static_cast<std::size_t>(tensors[k].nbytes));
  if (!ok) return Status(Errc::io_error, "safetensors writer: the sink refused the data");
  return Status{};
}

// Writes into out[0..capacity); *written receives the size.
inline Status write_safetensors(void* out, std::size_t capacity, std::size_t* written,
                                TensorInfo* tensors, std::size_t n,
                                const MetadataEntry* meta = nullptr, std::size_t nmeta = 0) noexcept {
  VDT_TRY(detail::check_writable(tensors, n, meta, nmeta));
  const std::uint64_t need = safetensors_size(tensors, n, meta, nmeta);
  if (need > capacity) {
    return Status(Errc::capacity_exceeded, "safetensors writer: needs ", need,
                  " bytes, the buffer has ", capacity);
  }
  std::size_t at = 0;
  auto* dst = static_cast<unsigned char*>(out);
  VDT_TRY(write_safetensors(
      [&](const void* p, std::size_t len) {
        if (len > capacity - at) return false;
        std::memcpy(dst + at, p, len);
        at += len;
        return true;
      },
      tensors, n, meta, nmeta));
  if (written != nullptr) *written = at;
  return Status{};
}

}  // namespace vdt::io
