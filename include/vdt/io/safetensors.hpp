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
// write_safetensors() writes what the reference writer writes: tensors ordered by descending
// dtype alignment then name, compact JSON, the header padded with spaces to a multiple of 8.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string_view>

#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/detail/text_cursor.hpp"
#include "vdt/io/tensor.hpp"

namespace vdt::io {

inline constexpr std::uint64_t kSafetensorsMaxHeader = 100000000;  // reference MAX_HEADER_SIZE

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
    if (i + len > size) return i;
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

// Equality of two stored JSON string contents after decoding.
inline bool json_strings_equal(std::string_view a, bool a_esc, std::string_view b, bool b_esc) noexcept {
  if (!a_esc && !b_esc) return a == b;
  std::size_t i = 0, j = 0, ni = 0, nj = 0, pi = 0, pj = 0;
  unsigned char ba[4], bb[4];
  while (true) {
    if (pi == ni) {
      if (i >= a.size()) break;
      ni = a_esc ? json_next_bytes(a, i, ba) : (ba[0] = static_cast<unsigned char>(a[i++]), 1);
      pi = 0;
    }
    if (pj == nj) {
      if (j >= b.size()) return false;
      nj = b_esc ? json_next_bytes(b, j, bb) : (bb[0] = static_cast<unsigned char>(b[j++]), 1);
      pj = 0;
    }
    if (ba[pi++] != bb[pj++]) return false;
  }
  return pj == nj && j >= b.size();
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

// {"key": "value", ...} for __metadata__, checking that keys are unique and values strings.
inline Status parse_metadata(HeaderParser& p, std::string_view text, std::string_view& out) noexcept {
  p.skip_ws();
  const std::size_t start = p.pos();
  VDT_TRY(p.expect('{', "to open __metadata__"));
  constexpr std::size_t kMaxKeys = 256;  // bounds the duplicate-key check
  std::string_view keys[kMaxKeys];
  bool keys_esc[kMaxKeys] = {};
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
      for (std::size_t k = 0; k < n; ++k) {
        if (json_strings_equal(keys[k], keys_esc[k], key, key_esc)) {
          return p.error("duplicate __metadata__ key '", key, "'");
        }
      }
      if (n == kMaxKeys) {
        return Status(Errc::capacity_exceeded, "safetensors: __metadata__ has more than ", kMaxKeys,
                      " keys");
      }
      keys[n] = key;
      keys_esc[n++] = key_esc;
    } while (p.eat(','));
    VDT_TRY(p.expect('}', "to close __metadata__"));
  }
  out = text.substr(start, p.pos() - start);
  return Status{};
}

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
      for (std::size_t k = 0; k < count; ++k) {
        if (detail::json_strings_equal(table[k].name, table[k].name_escaped, name, escaped)) {
          return p.error("duplicate tensor name '", name, "'");
        }
      }
      ++count;
    } while (p.eat(','));
    VDT_TRY(p.expect('}', "to close the header"));
  }
  p.skip_ws();
  if (!p.at_end()) return p.error("unexpected text after the header object");

  // Validation, in the reference's order: by (begin, end), each tensor starts where the last
  // ended, and its byte size is exactly shape x dtype size.
  std::sort(table, table + count, [](const TensorInfo& a, const TensorInfo& b) {
    return a.offset != b.offset ? a.offset < b.offset : a.nbytes < b.nbytes;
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
    std::uint64_t elems = 1;
    for (std::size_t d = 0; d < t.rank; ++d) {
      if (t.shape[d] != 0 && elems > UINT64_MAX / t.shape[d]) {
        return Status(Errc::out_of_range, "safetensors: the shape of tensor '", t.name,
                      "' overflows 64 bits");
      }
      elems *= t.shape[d];
    }
    if (elems > UINT64_MAX / dtype_size(t.dtype)) {
      return Status(Errc::out_of_range, "safetensors: the byte size of tensor '", t.name,
                    "' overflows 64 bits");
    }
    if (e - b != elems * dtype_size(t.dtype)) {
      return Status(Errc::shape_mismatch, "safetensors: tensor '", t.name, "' holds ", e - b,
                    " bytes but its shape and dtype need ", elems * dtype_size(t.dtype));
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
        if (w + m + 1 > capacity) return false;
        for (std::size_t j = 0; j < m; ++j) out[w++] = static_cast<char>(buf[j]);
      }
      if (capacity == 0) return false;
      out[w] = '\0';
      return true;
    }
  } while (p.eat(','));
  return false;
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

// Emits the header JSON (unpadded) through put, tensors in reference order. O(n^2) selection
// keeps it allocation-free; planner checkpoints hold a few hundred tensors.
template <class Put>
void put_header(Put& put, const TensorInfo* t, std::size_t n, const MetadataEntry* meta,
                std::size_t nmeta) noexcept {
  put_text(put, "{");
  bool first = true;
  if (nmeta > 0) {
    put_text(put, "\"__metadata__\":{");
    const MetadataEntry* prev = nullptr;
    for (std::size_t k = 0; k < nmeta; ++k) {
      const MetadataEntry* next = nullptr;
      for (std::size_t i = 0; i < nmeta; ++i) {
        if ((prev == nullptr || meta[i].key > prev->key) && (next == nullptr || meta[i].key < next->key)) {
          next = &meta[i];
        }
      }
      if (k > 0) put_text(put, ",");
      put_text(put, "\"");
      put_json_string(put, next->key);
      put_text(put, "\":\"");
      put_json_string(put, next->value);
      put_text(put, "\"");
      prev = next;
    }
    put_text(put, "}");
    first = false;
  }
  const TensorInfo* prev = nullptr;
  std::uint64_t offset = 0;
  for (std::size_t k = 0; k < n; ++k) {
    const TensorInfo* next = nullptr;
    for (std::size_t i = 0; i < n; ++i) {
      if ((prev == nullptr || write_before(*prev, t[i])) &&
          (next == nullptr || write_before(t[i], *next))) {
        next = &t[i];
      }
    }
    if (!first) put_text(put, ",");
    first = false;
    put_text(put, "\"");
    put_json_string(put, next->name);
    put_text(put, "\":{\"dtype\":\"");
    put_text(put, dtype_name(next->dtype));
    put_text(put, "\",\"shape\":[");
    for (std::size_t d = 0; d < next->rank; ++d) {
      if (d > 0) put_text(put, ",");
      vdt::detail::put_decimal(put, next->shape[d]);
    }
    put_text(put, "],\"data_offsets\":[");
    vdt::detail::put_decimal(put, offset);
    put_text(put, ",");
    offset += next->nbytes;
    vdt::detail::put_decimal(put, offset);
    put_text(put, "]}");
    prev = next;
  }
  put_text(put, "}");
}

inline Status check_writable(const TensorInfo* t, std::size_t n, const MetadataEntry* meta,
                             std::size_t nmeta) noexcept {
  for (std::size_t i = 0; i < n; ++i) {
    if (t[i].name_escaped) {
      return Status(Errc::invalid_argument, "safetensors writer: tensor '", t[i].name,
                    "' has an escaped name; pass the decoded name");
    }
    if (t[i].byte_order != ByteOrder::little || (t[i].memory_order != MemoryOrder::c && t[i].rank > 1)) {
      return Status(Errc::invalid_argument, "safetensors writer: tensor '", t[i].name,
                    "' must be little-endian and in C order");
    }
    if (t[i].rank > kMaxRank || t[i].nbytes != t[i].numel() * dtype_size(t[i].dtype)) {
      return Status(Errc::shape_mismatch, "safetensors writer: tensor '", t[i].name, "' has ",
                    t[i].nbytes, " bytes, its shape and dtype need ",
                    t[i].numel() * dtype_size(t[i].dtype));
    }
    if (t[i].name == "__metadata__") {
      return Status(Errc::invalid_argument, "safetensors writer: '__metadata__' is not a tensor name");
    }
    for (std::size_t j = 0; j < i; ++j) {
      if (t[j].name == t[i].name) {
        return Status(Errc::invalid_argument, "safetensors writer: duplicate tensor name '",
                      t[i].name, "'");
      }
    }
  }
  for (std::size_t i = 0; i < nmeta; ++i) {
    for (std::size_t j = 0; j < i; ++j) {
      if (meta[j].key == meta[i].key) {
        return Status(Errc::invalid_argument, "safetensors writer: duplicate metadata key '",
                      meta[i].key, "'");
      }
    }
  }
  return Status{};
}

}  // namespace detail

// Bytes write_safetensors() produces for these tensors and metadata.
inline std::uint64_t safetensors_size(const TensorInfo* tensors, std::size_t n,
                                      const MetadataEntry* meta = nullptr,
                                      std::size_t nmeta = 0) noexcept {
  std::uint64_t header = 0;
  auto count = [&](const void*, std::size_t len) { header += len; };
  detail::put_header(count, tensors, n, meta, nmeta);
  std::uint64_t total = 8 + (header + 7) / 8 * 8;
  for (std::size_t i = 0; i < n; ++i) total += tensors[i].nbytes;
  return total;
}

// Writes a safetensors file through sink(const void* bytes, std::size_t size) -> bool (false
// stops with io_error). Tensors are TensorInfo views with plain (unescaped) names; for data in
// your own arrays, fill name, dtype, rank, shape, data and nbytes.
template <class Sink>
Status write_safetensors(Sink&& sink, const TensorInfo* tensors, std::size_t n,
                         const MetadataEntry* meta = nullptr, std::size_t nmeta = 0) noexcept {
  VDT_TRY(detail::check_writable(tensors, n, meta, nmeta));
  std::uint64_t header = 0;
  auto count = [&](const void*, std::size_t len) { header += len; };
  detail::put_header(count, tensors, n, meta, nmeta);
  const std::uint64_t padded = (header + 7) / 8 * 8;
  bool ok = true;
  auto put = [&](const void* p, std::size_t len) {
    if (ok && len > 0) ok = sink(p, len);
  };
  unsigned char len8[8];
  for (int i = 0; i < 8; ++i) len8[i] = static_cast<unsigned char>(padded >> (8 * i));
  put(len8, 8);
  detail::put_header(put, tensors, n, meta, nmeta);
  for (std::uint64_t i = header; i < padded; ++i) put(" ", 1);
  // Data in the same order as the header.
  const TensorInfo* prev = nullptr;
  for (std::size_t k = 0; k < n; ++k) {
    const TensorInfo* next = nullptr;
    for (std::size_t i = 0; i < n; ++i) {
      if ((prev == nullptr || detail::write_before(*prev, tensors[i])) &&
          (next == nullptr || detail::write_before(tensors[i], *next))) {
        next = &tensors[i];
      }
    }
    put(next->data, static_cast<std::size_t>(next->nbytes));
    prev = next;
  }
  if (!ok) return Status(Errc::io_error, "safetensors writer: the sink refused the data");
  return Status{};
}

// Writes into out[0..capacity); *written receives the size.
inline Status write_safetensors(void* out, std::size_t capacity, std::size_t* written,
                                const TensorInfo* tensors, std::size_t n,
                                const MetadataEntry* meta = nullptr, std::size_t nmeta = 0) noexcept {
  const std::uint64_t need = safetensors_size(tensors, n, meta, nmeta);
  if (need > capacity) {
    return Status(Errc::capacity_exceeded, "safetensors writer: needs ", need,
                  " bytes, the buffer has ", capacity);
  }
  std::size_t at = 0;
  auto* dst = static_cast<unsigned char*>(out);
  VDT_TRY(write_safetensors(
      [&](const void* p, std::size_t len) {
        std::memcpy(dst + at, p, len);
        at += len;
        return true;
      },
      tensors, n, meta, nmeta));
  if (written != nullptr) *written = at;
  return Status{};
}

}  // namespace vdt::io
