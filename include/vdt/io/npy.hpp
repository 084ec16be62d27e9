// vdt/io/npy.hpp - NumPy .npy reader and writer (format versions 1.0, 2.0 and 3.0).
//
// A .npy file is the magic "\x93NUMPY", a version byte pair, a little-endian header length (u16
// for 1.0, u32 for 2.0 and 3.0), a Python dict literal such as
//   {'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }
// padded with spaces and a newline, then the raw array. The reader accepts both byte orders and
// both memory orders (TensorInfo::copy_to converts) and is strict: exactly the three keys, a
// real tuple for the shape, numpy's 10,000-byte header limit, and data that fills the rest of
// the file exactly. The writer produces the bytes numpy 1.24's np.save produces.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string_view>

#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/detail/text_cursor.hpp"
#include "vdt/io/tensor.hpp"

namespace vdt::io {

inline constexpr std::size_t kNpyMaxHeader = 10000;  // numpy's _MAX_HEADER_SIZE

namespace detail {

class NpyHeaderParser : public vdt::detail::TextCursor {
 public:
  NpyHeaderParser(const char* s, std::size_t n) noexcept : TextCursor(s, n, "npy header") {}
  bool eat_word(std::string_view w) noexcept {
    skip_ws();
    if (n_ - i_ >= w.size() && std::string_view(s_ + i_, w.size()) == w) {
      const std::size_t after = i_ + w.size();
      const bool ident = after < n_ && (s_[after] == '_' || (s_[after] >= 'a' && s_[after] <= 'z') ||
                                        (s_[after] >= 'A' && s_[after] <= 'Z') ||
                                        (s_[after] >= '0' && s_[after] <= '9'));
      if (!ident) {
        i_ = after;
        return true;
      }
    }
    return false;
  }
  // A single- or double-quoted Python string without escapes (numpy writes none).
  Status quoted(std::string_view& out, const char* what) noexcept {
    skip_ws();
    if (i_ >= n_ || (s_[i_] != '\'' && s_[i_] != '"')) return error("expected a quoted ", what);
    const char q = s_[i_++];
    const std::size_t start = i_;
    while (i_ < n_ && s_[i_] != q) {
      if (s_[i_] == '\\') return error("escapes are not supported in ", what);
      ++i_;
    }
    if (i_ >= n_) return error("unterminated ", what);
    out = std::string_view(s_ + start, i_ - start);
    ++i_;
    return Status{};
  }
  Status integer(std::uint64_t& v) noexcept {
    skip_ws();
    if (peek('-')) return error("negative dimension");
    switch (digits(v)) {
      case Digits::none: return error("expected a dimension");
      case Digits::leading_zero: return error("leading zero in a dimension");
      case Digits::overflow: return out_of_range("a dimension overflows 64 bits");
      case Digits::ok: break;
    }
    return Status{};
  }
  bool only_space_left() noexcept {
    skip_ws();
    return at_end();
  }
};

inline Status parse_npy_descr(std::string_view d, TensorInfo& t) noexcept {
  if (d.size() < 2) return Status(Errc::parse_error, "npy header: descr '", d, "' is too short");
  const char order = d[0];
  const std::string_view type = d.substr(1);
  struct Known {
    std::string_view code;
    DType dtype;
  };
  constexpr Known known[] = {{"b1", DType::bool_}, {"u1", DType::u8},  {"i1", DType::i8},
                             {"i2", DType::i16},   {"f2", DType::f16}, {"i4", DType::i32},
                             {"f4", DType::f32},   {"f8", DType::f64}, {"i8", DType::i64}};
  bool found = false;
  for (const Known& k : known) {
    if (type == k.code) {
      t.dtype = k.dtype;
      found = true;
    }
  }
  if (!found) {
    return Status(Errc::unsupported, "npy: dtype '", d,
                  "' is not supported (bool, u1, i1, i2, i4, i8, f2, f4 and f8 are)");
  }
  if (order == '<') {
    t.byte_order = ByteOrder::little;
  } else if (order == '>') {
    t.byte_order = ByteOrder::big;
  } else if (order == '=' || (order == '|' && dtype_size(t.dtype) == 1)) {
    t.byte_order = host_is_little_endian() ? ByteOrder::little : ByteOrder::big;  // native
  } else {
    return Status(Errc::parse_error, "npy header: descr '", d, "' has an invalid byte order");
  }
  return Status{};
}

}  // namespace detail

// Parses a whole .npy file held in `bytes` (which must outlive the result). The tensor's name
// is empty; give it one if you put it into an Archive.
inline Expected<TensorInfo> parse_npy(const void* bytes, std::size_t size) noexcept {
  const auto* u = static_cast<const unsigned char*>(bytes);
  constexpr unsigned char kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
  if (size < 8 || std::memcmp(u, kMagic, 6) != 0) {
    return Status(Errc::parse_error, "npy: missing the \\x93NUMPY magic (", size, "-byte file)");
  }
  const unsigned major = u[6], minor = u[7];
  if (major < 1 || major > 3 || minor != 0) {
    return Status(Errc::unsupported, "npy: format version ", major, ".", minor,
                  " (1.0, 2.0 and 3.0 are supported)");
  }
  const std::size_t len_bytes = major == 1 ? 2 : 4;
  if (size < 8 + len_bytes) return Status(Errc::parse_error, "npy: truncated header length");
  const std::uint64_t hlen = detail::load_bits(u + 8, len_bytes, ByteOrder::little);
  const std::size_t hstart = 8 + len_bytes;
  if (hlen > kNpyMaxHeader) {
    return Status(Errc::capacity_exceeded, "npy: header of ", hlen, " bytes exceeds numpy's ",
                  kNpyMaxHeader, "-byte limit");
  }
  if (hlen > size - hstart) {
    return Status(Errc::out_of_range, "npy: header length ", hlen, " runs past the end of the ",
                  size, "-byte file");
  }
  const auto n = static_cast<std::size_t>(hlen);
  if (major == 3) {
    // Version 3 headers are UTF-8; 1 and 2 are latin-1, where any byte is a character, but the
    // dict itself must still be ASCII to parse.
    for (std::size_t i = 0; i < n; ++i) {
      if (u[hstart + i] >= 0x80) {
        return Status(Errc::unsupported, "npy: non-ASCII header text at byte ", i);
      }
    }
  }
  if (n == 0 || u[hstart + n - 1] != '\n') {
    return Status(Errc::parse_error, "npy header: does not end with a newline");
  }
  detail::NpyHeaderParser p(reinterpret_cast<const char*>(u + hstart), n);
  TensorInfo t;
  bool have_descr = false, have_order = false, have_shape = false;
  if (!p.eat('{')) return p.error("expected '{'");
  bool closed = p.eat('}');
  while (!closed) {
    std::string_view key;
    VDT_TRY(p.quoted(key, "key"));
    if (!p.eat(':')) return p.error("expected ':' after '", key, "'");
    if (key == "descr") {
      if (have_descr) return p.error("duplicate key 'descr'");
      std::string_view d;
      VDT_TRY(p.quoted(d, "descr"));
      VDT_TRY(detail::parse_npy_descr(d, t));
      have_descr = true;
    } else if (key == "fortran_order") {
      if (have_order) return p.error("duplicate key 'fortran_order'");
      if (p.eat_word("True")) t.memory_order = MemoryOrder::fortran;
      else if (p.eat_word("False")) t.memory_order = MemoryOrder::c;
      else return p.error("fortran_order must be True or False");
      have_order = true;
    } else if (key == "shape") {
      if (have_shape) return p.error("duplicate key 'shape'");
      if (!p.eat('(')) return p.error("shape must be a tuple");
      t.rank = 0;
      bool trailing_comma = false;
      while (!p.eat(')')) {
        if (t.rank == kMaxRank) {
          return Status(Errc::capacity_exceeded, "npy: more than ", kMaxRank, " dimensions");
        }
        VDT_TRY(p.integer(t.shape[t.rank++]));
        trailing_comma = p.eat(',');
        if (!trailing_comma) {
          if (!p.eat(')')) return p.error("expected ',' or ')' in shape");
          break;
        }
      }
      if (t.rank == 1 && !trailing_comma) return p.error("shape (n) is not a tuple; write (n,)");
      have_shape = true;
    } else {
      return p.error("unknown key '", key, "'");
    }
    if (p.eat(',')) {
      closed = p.eat('}');  // numpy writes a trailing comma
    } else if (p.eat('}')) {
      closed = true;
    } else {
      return p.error("expected ',' or '}'");
    }
  }
  if (!have_descr || !have_order || !have_shape) {
    return p.error("the header needs 'descr', 'fortran_order' and 'shape'");
  }
  if (!p.only_space_left()) return p.error("unexpected text after the header dict");

  // A zero extent does not excuse the others: (2^61, 0) is refused here, not passed on as empty.
  std::uint64_t elems = 0;
  VDT_TRY(checked_numel(t.shape, t.rank, elems, "npy: shape"));
  const std::uint64_t need = elems * dtype_size(t.dtype);  // elems <= max_elements: cannot wrap
  const std::uint64_t have = size - hstart - n;
  if (have < need) {
    return Status(Errc::out_of_range, "npy: the array needs ", need, " bytes, the file has ", have,
                  " (truncated)");
  }
  if (have > need) {
    return Status(Errc::parse_error, "npy: ", have - need, " trailing bytes after the array");
  }
  t.data = u + hstart + n;
  t.nbytes = need;
  t.offset = hstart + n;
  return t;
}

namespace detail {

inline Status npy_descr(const TensorInfo& t, char out[4]) noexcept {
  const char* code = nullptr;
  switch (t.dtype) {
    case DType::bool_: code = "b1"; break;
    case DType::u8: code = "u1"; break;
    case DType::i8: code = "i1"; break;
    case DType::i16: code = "i2"; break;
    case DType::f16: code = "f2"; break;
    case DType::i32: code = "i4"; break;
    case DType::f32: code = "f4"; break;
    case DType::f64: code = "f8"; break;
    case DType::i64: code = "i8"; break;
    case DType::bf16:
      return Status(Errc::unsupported, "npy writer: numpy has no bfloat16; tensor '", t.name, "'");
  }
  out[0] = dtype_size(t.dtype) == 1 ? '|' : (t.byte_order == ByteOrder::little ? '<' : '>');
  out[1] = code[0];
  out[2] = code[1];
  out[3] = '\0';
  return Status{};
}

// np.save's header dict text (numpy 1.24 format.py: sorted keys, repr values, then the spare
// spaces it reserves for growing the first axis), without the final padding.
template <class Put>
void put_npy_dict(Put& put, const char descr[4], const TensorInfo& t) noexcept {
  auto text = [&](std::string_view s) { put(s.data(), s.size()); };
  text("{'descr': '");
  text(descr);
  text("', 'fortran_order': ");
  text(t.memory_order == MemoryOrder::fortran && t.rank > 1 ? "True" : "False");
  text(", 'shape': (");
  for (std::size_t d = 0; d < t.rank; ++d) {
    if (d > 0) text(", ");
    vdt::detail::put_decimal(put, t.shape[d]);
  }
  if (t.rank == 1) text(",");
  text("), }");
  if (t.rank > 0) {
    const bool fortran = t.memory_order == MemoryOrder::fortran && t.rank > 1;
    std::uint64_t axis = t.shape[fortran ? t.rank - 1 : 0];
    std::size_t len = 1;
    while (axis >= 10) {
      axis /= 10;
      ++len;
    }
    for (std::size_t i = len; i < 21; ++i) text(" ");  // numpy's GROWTH_AXIS_MAX_DIGITS
  }
}

struct NpyLayout {
  std::size_t prefix;  // magic, version and header length: 10 bytes (1.0) or 12 (2.0)
  std::size_t hlen;    // the dict text plus its newline
  std::size_t pad;     // spaces before the newline, to a 64-byte boundary
};

// numpy's _wrap_header: version 1.0 unless the padded header length overflows its u16.
inline NpyLayout npy_layout(const char descr[4], const TensorInfo& t) noexcept {
  std::size_t dict = 0;
  auto count = [&](const void*, std::size_t len) { dict += len; };
  put_npy_dict(count, descr, t);
  const std::size_t hlen = dict + 1;
  std::size_t pad = 64 - (10 + hlen) % 64;
  if (hlen + pad <= 65535) return {10, hlen, pad};
  pad = 64 - (12 + hlen) % 64;
  return {12, hlen, pad};
}

}  // namespace detail

// Bytes write_npy() produces for t; UINT64_MAX (saturated) for a t whose nbytes cannot be
// written, which write_npy refuses.
inline std::uint64_t npy_size(const TensorInfo& t) noexcept {
  char descr[4] = {'<', 'f', '4', '\0'};
  (void)detail::npy_descr(t, descr);  // an unsupported dtype fails in write_npy instead
  if (t.rank > kMaxRank) return UINT64_MAX;
  const detail::NpyLayout l = detail::npy_layout(descr, t);
  return add_sat<std::uint64_t>(l.prefix + l.hlen + l.pad, t.nbytes);
}

// Writes t as numpy's np.save would (version 1.0, or 2.0 when the header needs it) through
// sink(const void*, std::size_t) -> bool.
template <class Sink>
Status write_npy(Sink&& sink, const TensorInfo& t) noexcept {
  char descr[4];
  VDT_TRY(detail::npy_descr(t, descr));
  if (Status st = t.validate(); !st.is_ok()) return st.append(" (npy writer)");
  const detail::NpyLayout l = detail::npy_layout(descr, t);
  const bool v1 = l.prefix == 10;
  const std::uint64_t total_len = l.hlen + l.pad;
  bool ok = true;
  auto put = [&](const void* p, std::size_t len) {
    if (ok && len > 0) ok = sink(p, len);
  };
  const unsigned char magic[8] = {0x93, 'N', 'U', 'M', 'P', 'Y', static_cast<unsigned char>(v1 ? 1 : 2), 0};
  put(magic, 8);
  unsigned char len[4];
  for (std::size_t i = 0; i < 4; ++i) len[i] = static_cast<unsigned char>(total_len >> (8 * i));
  put(len, v1 ? 2 : 4);
  detail::put_npy_dict(put, descr, t);
  for (std::size_t i = 0; i < l.pad; ++i) put(" ", 1);
  put("\n", 1);
  put(t.data, static_cast<std::size_t>(t.nbytes));
  if (!ok) return Status(Errc::io_error, "npy writer: the sink refused the data");
  return Status{};
}

}  // namespace vdt::io
