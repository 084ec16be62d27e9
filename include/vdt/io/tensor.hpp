// vdt/io/tensor.hpp - element types and the tensor view shared by every vdt file format.
//
// A TensorInfo describes one tensor inside a caller-owned byte buffer (a safetensors or .npy
// file, or an array compiled into the program): name, dtype, shape, byte order, memory order and
// a pointer to its bytes. It owns nothing and never allocates. copy_to() converts any supported
// dtype, either byte order and C or Fortran order into a plain C-order array of float, double or
// an integer type; view<T>() returns the bytes themselves when no conversion is needed.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string_view>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"

namespace vdt::io {

// The element types vdt reads and writes (safetensors names; numpy's in the comments).
enum class DType : std::uint8_t {
  bool_,  // BOOL  |b1
  u8,     // U8    |u1
  i8,     // I8    |i1
  i16,    // I16   <i2
  f16,    // F16   <f2   IEEE binary16
  bf16,   // BF16        bfloat16 (numpy has no such type)
  i32,    // I32   <i4
  f32,    // F32   <f4
  f64,    // F64   <f8
  i64,    // I64   <i8
};

constexpr std::size_t dtype_size(DType t) noexcept {
  switch (t) {
    case DType::bool_:
    case DType::u8:
    case DType::i8: return 1;
    case DType::i16:
    case DType::f16:
    case DType::bf16: return 2;
    case DType::i32:
    case DType::f32: return 4;
    case DType::f64:
    case DType::i64: return 8;
  }
  return 0;
}

// The safetensors spelling, e.g. "F32".
constexpr std::string_view dtype_name(DType t) noexcept {
  switch (t) {
    case DType::bool_: return "BOOL";
    case DType::u8: return "U8";
    case DType::i8: return "I8";
    case DType::i16: return "I16";
    case DType::f16: return "F16";
    case DType::bf16: return "BF16";
    case DType::i32: return "I32";
    case DType::f32: return "F32";
    case DType::f64: return "F64";
    case DType::i64: return "I64";
  }
  return "?";
}

// The C++ type whose dtype is T (float -> f32, ...), for typed views and declared weights.
template <class T>
constexpr DType dtype_of() noexcept {
  if constexpr (std::is_same_v<T, bool>) return DType::bool_;
  else if constexpr (std::is_same_v<T, std::uint8_t>) return DType::u8;
  else if constexpr (std::is_same_v<T, std::int8_t>) return DType::i8;
  else if constexpr (std::is_same_v<T, std::int16_t>) return DType::i16;
  else if constexpr (std::is_same_v<T, std::int32_t>) return DType::i32;
  else if constexpr (std::is_same_v<T, float>) return DType::f32;
  else if constexpr (std::is_same_v<T, double>) return DType::f64;
  else {
    static_assert(std::is_same_v<T, std::int64_t>, "no vdt dtype for this C++ type");
    return DType::i64;
  }
}

// dtype_of<T>() where T has a dtype; for other arithmetic types (uint16_t, ...) a dtype that
// never matches, so copy_to takes the converting path.
template <class T>
constexpr DType dtype_of_or_none() noexcept {
  if constexpr (std::is_same_v<T, bool> || std::is_same_v<T, std::uint8_t> || std::is_same_v<T, std::int8_t> ||
                std::is_same_v<T, std::int16_t> || std::is_same_v<T, std::int32_t> ||
                std::is_same_v<T, std::int64_t> || std::is_same_v<T, float> || std::is_same_v<T, double>) {
    return dtype_of<T>();
  } else {
    return static_cast<DType>(0xFF);
  }
}

// Largest rank a vdt tensor may have (the planner needs 5: BEVDet's Z, Y, X, C plus batch).
inline constexpr std::size_t kMaxRank = 8;

enum class ByteOrder : std::uint8_t { little, big };
enum class MemoryOrder : std::uint8_t { c, fortran };

// ---- half-precision conversions (exact: every binary16 and bfloat16 value is a float) ---------

inline float f16_to_float(std::uint16_t h) noexcept {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000U) << 16;
  const std::uint32_t exp = (h >> 10) & 0x1FU;
  std::uint32_t mant = h & 0x3FFU;
  std::uint32_t bits = 0;
  if (exp == 0x1FU) {
    bits = sign | 0x7F800000U | (mant << 13);  // inf or NaN (payload kept)
  } else if (exp != 0) {
    bits = sign | ((exp + 112U) << 23) | (mant << 13);  // rebias 15 -> 127
  } else if (mant != 0) {
    // Subnormal: normalise the mantissa; the value is mant * 2^-24.
    std::uint32_t e = 113;
    while ((mant & 0x400U) == 0) {
      mant <<= 1;
      --e;
    }
    bits = sign | (e << 23) | ((mant & 0x3FFU) << 13);
  } else {
    bits = sign;
  }
  float f = 0;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

inline float bf16_to_float(std::uint16_t b) noexcept {
  const std::uint32_t bits = static_cast<std::uint32_t>(b) << 16;
  float f = 0;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

namespace detail {

inline bool host_is_little_endian() noexcept {
  const std::uint16_t probe = 1;
  unsigned char first = 0;
  std::memcpy(&first, &probe, 1);
  return first == 1;
}

// Loads one element of `size` bytes in byte order `order` as an unsigned integer.
inline std::uint64_t load_bits(const unsigned char* p, std::size_t size, ByteOrder order) noexcept {
  std::uint64_t v = 0;
  for (std::size_t i = 0; i < size; ++i) {
    const std::size_t shift = order == ByteOrder::little ? i : size - 1 - i;
    v |= static_cast<std::uint64_t>(p[i]) << (8 * shift);
  }
  return v;
}

// Element i of a tensor, converted to double (exact for every dtype but i64 beyond 2^53).
inline double load_as_double(const unsigned char* p, DType t, ByteOrder order) noexcept {
  const std::uint64_t bits = load_bits(p, dtype_size(t), order);
  switch (t) {
    case DType::bool_: return bits != 0 ? 1.0 : 0.0;  // any non-zero byte is True, as numpy reads it
    case DType::u8: return static_cast<double>(bits);
    case DType::i8: return static_cast<double>(static_cast<std::int8_t>(bits));
    case DType::i16: return static_cast<double>(static_cast<std::int16_t>(bits));
    case DType::i32: return static_cast<double>(static_cast<std::int32_t>(bits));
    case DType::i64: return static_cast<double>(static_cast<std::int64_t>(bits));
    case DType::f16: return static_cast<double>(f16_to_float(static_cast<std::uint16_t>(bits)));
    case DType::bf16: return static_cast<double>(bf16_to_float(static_cast<std::uint16_t>(bits)));
    case DType::f32: {
      const auto u = static_cast<std::uint32_t>(bits);
      float f = 0;
      std::memcpy(&f, &u, sizeof f);
      return static_cast<double>(f);
    }
    case DType::f64: {
      double d = 0;
      std::memcpy(&d, &bits, sizeof d);
      return d;
    }
  }
  return 0;
}

}  // namespace detail

struct TensorInfo {
  std::string_view name;      // as stored; for safetensors the JSON text between the quotes
  bool name_escaped = false;  // the name holds JSON escapes; compare with name_equals()
  DType dtype = DType::f32;
  ByteOrder byte_order = ByteOrder::little;
  MemoryOrder memory_order = MemoryOrder::c;
  std::size_t rank = 0;
  std::uint64_t shape[kMaxRank] = {};
  const void* data = nullptr;  // first byte; alignment is never assumed
  std::uint64_t nbytes = 0;
  std::uint64_t offset = 0;    // where the data starts inside its file's data section

  // The element count, never wrapped: UINT64_MAX (a count no buffer matches) when the shape is
  // not one vdt accepts (rank past kMaxRank, or checked_numel's rule broken). Parsed tensors
  // always have an exact count; validate() says why a hand-built one has none.
  constexpr std::uint64_t numel() const noexcept {
    return rank <= kMaxRank ? numel_or_max(shape, rank) : UINT64_MAX;
  }
  const unsigned char* bytes() const noexcept { return static_cast<const unsigned char*>(data); }

  // The decoded name equals prefix + key (JSON escapes in the stored name are decoded on the
  // fly, so nothing is copied).
  bool name_equals(std::string_view key, std::string_view prefix = {}) const noexcept;
  bool name_starts_with(std::string_view prefix) const noexcept;
  // Writes the decoded name into out (not NUL-terminated) and returns its length; writes
  // nothing past capacity, so a return value above capacity means it was cut.
  std::size_t decoded_name(char* out, std::size_t capacity) const noexcept;

  // The bytes as T without copying: only when the dtype is T's, the byte order is the host's,
  // the order is C (or rank <= 1) and the pointer is aligned for T. Otherwise nullptr: use
  // copy_to(), which handles every case. Never for bool: a file's BOOL byte may be 2 or 255, which
  // is not a valid bool object (copy_to<bool> reads any non-zero byte as true, as numpy does).
  template <class T>
  const T* view() const noexcept {
    static_assert(!std::is_same_v<T, bool>, "view<bool>: BOOL bytes need not be 0 or 1; use copy_to<bool>()");
    if (dtype != dtype_of<T>()) return nullptr;
    if ((byte_order == ByteOrder::little) != detail::host_is_little_endian() && sizeof(T) > 1) {
      return nullptr;
    }
    if (memory_order == MemoryOrder::fortran && rank > 1) return nullptr;
    if (reinterpret_cast<std::uintptr_t>(data) % alignof(T) != 0) return nullptr;
    return static_cast<const T*>(data);
  }

  // ok when the view is one vdt reads: rank at most kMaxRank, an element count within
  // max_elements (checked_numel: a zero extent does not excuse the others), nbytes equal to that
  // count times the dtype's size, and data present when there are bytes. The parsers return only
  // such views; copy_to, check_finite and the writers call it on every other.
  Status validate() const noexcept;

  // Converts every element into out[0..count) in C order. count must equal numel(). Integer
  // targets reject non-integral or out-of-range values; float targets round to nearest.
  template <class T>
  Status copy_to(T* out, std::uint64_t count) const noexcept;

  // not_finite naming the first NaN or infinity (its flat index), ok otherwise.
  Status check_finite() const noexcept;
};

namespace detail {

// Decodes one JSON string escape sequence or UTF-8 code unit from `raw` at `i`, writing the
// UTF-8 bytes it stands for. Returns the number written (0 on a malformed escape).
inline std::size_t json_next_bytes(std::string_view raw, std::size_t& i, unsigned char out[4]) noexcept {
  const char c = raw[i++];
  if (c != '\\') {
    out[0] = static_cast<unsigned char>(c);
    return 1;
  }
  if (i >= raw.size()) return 0;
  const char e = raw[i++];
  switch (e) {
    case '"': out[0] = '"'; return 1;
    case '\\': out[0] = '\\'; return 1;
    case '/': out[0] = '/'; return 1;
    case 'b': out[0] = '\b'; return 1;
    case 'f': out[0] = '\f'; return 1;
    case 'n': out[0] = '\n'; return 1;
    case 'r': out[0] = '\r'; return 1;
    case 't': out[0] = '\t'; return 1;
    case 'u': break;
    default: return 0;
  }
  auto hex4 = [&](std::uint32_t& v) {
    if (i + 4 > raw.size()) return false;
    v = 0;
    for (int k = 0; k < 4; ++k) {
      const char h = raw[i++];
      v <<= 4;
      if (h >= '0' && h <= '9') v |= static_cast<std::uint32_t>(h - '0');
      else if (h >= 'a' && h <= 'f') v |= static_cast<std::uint32_t>(h - 'a' + 10);
      else if (h >= 'A' && h <= 'F') v |= static_cast<std::uint32_t>(h - 'A' + 10);
      else return false;
    }
    return true;
  };
  std::uint32_t cp = 0;
  if (!hex4(cp)) return 0;
  if (cp >= 0xD800 && cp <= 0xDBFF) {  // a high surrogate must be followed by a low one
    std::uint32_t lo = 0;
    if (i + 2 > raw.size() || raw[i] != '\\' || raw[i + 1] != 'u') return 0;
    i += 2;
    if (!hex4(lo) || lo < 0xDC00 || lo > 0xDFFF) return 0;
    cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
  } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
    return 0;  // a lone low surrogate is not a character
  }
  if (cp < 0x80) {
    out[0] = static_cast<unsigned char>(cp);
    return 1;
  }
  if (cp < 0x800) {
    out[0] = static_cast<unsigned char>(0xC0 | (cp >> 6));
    out[1] = static_cast<unsigned char>(0x80 | (cp & 0x3F));
    return 2;
  }
  if (cp < 0x10000) {
    out[0] = static_cast<unsigned char>(0xE0 | (cp >> 12));
    out[1] = static_cast<unsigned char>(0x80 | ((cp >> 6) & 0x3F));
    out[2] = static_cast<unsigned char>(0x80 | (cp & 0x3F));
    return 3;
  }
  out[0] = static_cast<unsigned char>(0xF0 | (cp >> 18));
  out[1] = static_cast<unsigned char>(0x80 | ((cp >> 12) & 0x3F));
  out[2] = static_cast<unsigned char>(0x80 | ((cp >> 6) & 0x3F));
  out[3] = static_cast<unsigned char>(0x80 | (cp & 0x3F));
  return 4;
}

}  // namespace detail

inline bool TensorInfo::name_equals(std::string_view key, std::string_view prefix) const noexcept {
  if (!name_escaped) {
    return name.size() == prefix.size() + key.size() && name.substr(0, prefix.size()) == prefix &&
           name.substr(prefix.size()) == key;
  }
  std::size_t i = 0, k = 0;
  const std::size_t total = prefix.size() + key.size();
  unsigned char buf[4];
  while (i < name.size()) {
    const std::size_t n = detail::json_next_bytes(name, i, buf);
    if (n == 0 || k + n > total) return false;
    for (std::size_t j = 0; j < n; ++j, ++k) {
      const char want = k < prefix.size() ? prefix[k] : key[k - prefix.size()];
      if (static_cast<unsigned char>(want) != buf[j]) return false;
    }
  }
  return k == total;
}

template <class T>
Status TensorInfo::copy_to(T* out, std::uint64_t count) const noexcept {
  static_assert(std::is_arithmetic_v<T>, "copy_to needs an arithmetic element type");
  VDT_TRY(validate());
  if (count != numel()) {
    return Status(Errc::shape_mismatch, "tensor '", name, "' has ", numel(),
                  " elements, the destination ", count);
  }
  // Same dtype, host byte order, C order: the bytes are the result (memcpy needs no alignment).
  // Not for bool: a file's byte 2 copied into a bool is undefined; converted, it is true.
  const bool host_order =
      (byte_order == ByteOrder::little) == detail::host_is_little_endian() || sizeof(T) == 1;
  if (dtype == dtype_of_or_none<T>() && host_order && (memory_order == MemoryOrder::c || rank <= 1) &&
      !std::is_same_v<T, bool>) {
    if (count > 0) std::memcpy(out, data, static_cast<std::size_t>(count) * sizeof(T));
    return Status{};
  }
  const std::size_t esize = dtype_size(dtype);
  // Fortran order: flat C index -> the element's Fortran offset, by mixed-radix strides.
  std::uint64_t fstride[kMaxRank] = {};
  if (memory_order == MemoryOrder::fortran) {
    std::uint64_t s = 1;
    for (std::size_t d = 0; d < rank; ++d) {
      fstride[d] = s;
      s *= shape[d];
    }
  }
  std::uint64_t idx[kMaxRank] = {};
  for (std::uint64_t i = 0; i < count; ++i) {
    std::uint64_t src = i;
    if (memory_order == MemoryOrder::fortran && rank > 1) {
      src = 0;
      for (std::size_t d = 0; d < rank; ++d) src += idx[d] * fstride[d];
      for (std::size_t d = rank; d-- > 0;) {  // advance the C-order multi-index
        if (++idx[d] < shape[d]) break;
        idx[d] = 0;
      }
    }
    const unsigned char* p = bytes() + src * esize;
    if constexpr (std::is_floating_point_v<T>) {
      // A finite value past T's range (1e300 into float) is refused, not turned into an infinity
      // that a later check would report as if the file held one.
      const double v = detail::load_as_double(p, dtype, byte_order);
      const T x = static_cast<T>(v);
      if (std::isinf(x) && !std::isinf(v)) {
        return Status(Errc::out_of_range, "tensor '", name, "' element ", i, " (", v,
                      ") is outside the range of the ", sizeof(T) == sizeof(float) ? "float" : "floating-point",
                      " destination");
      }
      out[i] = x;
    } else {
      const double v = detail::load_as_double(p, dtype, byte_order);
      if (!(v >= static_cast<double>(std::numeric_limits<T>::lowest()) &&
            v < static_cast<double>(std::numeric_limits<T>::max()) + 1.0) ||
          std::trunc(v) != v) {
        return Status(Errc::out_of_range, "tensor '", name, "' element ", i, " (", v,
                      ") does not fit the integer destination");
      }
      out[i] = static_cast<T>(v);
    }
  }
  return Status{};
}

namespace detail {
// Flat index of the first NaN or infinity, UINT64_MAX when there is none (or no float dtype).
// For a validated tensor (TensorInfo::validate).
inline std::uint64_t first_non_finite(const TensorInfo& t) noexcept {
  if (t.dtype != DType::f16 && t.dtype != DType::bf16 && t.dtype != DType::f32 &&
      t.dtype != DType::f64) {
    return UINT64_MAX;
  }
  // A value is NaN or infinite exactly when its exponent bits are all ones: test the bits.
  const std::size_t esize = dtype_size(t.dtype);
  const std::uint64_t mask = t.dtype == DType::f64   ? 0x7FF0000000000000ULL
                             : t.dtype == DType::f32 ? 0x7F800000ULL
                             : t.dtype == DType::f16 ? 0x7C00ULL
                                                     : 0x7F80ULL;  // bf16
  const std::uint64_t n = t.numel();
  const unsigned char* p = t.bytes();
  if ((t.byte_order == ByteOrder::little) == host_is_little_endian() && esize == 4) {
    for (std::uint64_t i = 0; i < n; ++i) {  // the common case, kept simple enough to vectorise
      std::uint32_t w = 0;
      std::memcpy(&w, p + 4 * i, 4);
      if ((w & 0x7F800000U) == 0x7F800000U) return i;
    }
    return UINT64_MAX;
  }
  for (std::uint64_t i = 0; i < n; ++i) {
    if ((load_bits(p + i * esize, esize, t.byte_order) & mask) == mask) return i;
  }
  return UINT64_MAX;
}
}  // namespace detail

inline Status TensorInfo::validate() const noexcept {
  if (rank > kMaxRank) {
    return Status(Errc::capacity_exceeded, "tensor '", name, "': rank ", rank, " exceeds ", kMaxRank);
  }
  std::uint64_t n = 0;
  if (const std::size_t d = vdt::detail::first_excess_extent(shape, rank, n); d < rank) {
    return Status(Errc::capacity_exceeded, "tensor '", name, "': extent ", shape[d], " at dimension ", d,
                  " takes the element count past the limit of ", max_elements);
  }
  if (dtype_size(dtype) == 0) return Status(Errc::invalid_argument, "tensor '", name, "': unknown dtype");
  const std::uint64_t want = n * dtype_size(dtype);  // n <= max_elements: cannot wrap
  if (nbytes != want) {
    return Status(Errc::shape_mismatch, "tensor '", name, "' has ", nbytes, " bytes, its shape and dtype need ", want);
  }
  if (nbytes > 0 && data == nullptr) return Status(Errc::invalid_argument, "tensor '", name, "' has no data");
  return Status{};
}

inline Status TensorInfo::check_finite() const noexcept {
  VDT_TRY(validate());
  const std::uint64_t i = detail::first_non_finite(*this);
  if (i == UINT64_MAX) return Status{};
  const double v = detail::load_as_double(bytes() + i * dtype_size(dtype), dtype, byte_order);
  return Status(Errc::not_finite, "tensor '", name, "' holds ", v, " at flat index ", i);
}

inline std::size_t TensorInfo::decoded_name(char* out, std::size_t capacity) const noexcept {
  std::size_t k = 0, i = 0;
  unsigned char buf[4];
  while (i < name.size()) {
    const std::size_t n = name_escaped ? detail::json_next_bytes(name, i, buf)
                                       : (buf[0] = static_cast<unsigned char>(name[i++]), std::size_t{1});
    for (std::size_t j = 0; j < n; ++j, ++k) {
      if (k < capacity) out[k] = static_cast<char>(buf[j]);
    }
  }
  return k;
}

inline bool TensorInfo::name_starts_with(std::string_view prefix) const noexcept {
  if (!name_escaped) return name.substr(0, prefix.size()) == prefix;
  std::size_t i = 0, k = 0;
  unsigned char buf[4];
  while (k < prefix.size()) {
    if (i >= name.size()) return false;
    const std::size_t n = detail::json_next_bytes(name, i, buf);
    if (n == 0) return false;
    for (std::size_t j = 0; j < n && k < prefix.size(); ++j, ++k) {
      if (static_cast<unsigned char>(prefix[k]) != buf[j]) return false;
    }
  }
  return true;
}

// A set of tensors: what a safetensors file parses into and what an embedded-weights header
// defines. find() is a linear scan, fine for the few hundred tensors of a planner.
struct Archive {
  const TensorInfo* tensors = nullptr;
  std::size_t count = 0;
  // 0: every tensor in torch's layout. Otherwise the archive is pre-packed: the weights a module
  // marks as panel-layout (io/bind.hpp) are in the panel layout of nn/gemm.hpp with this many
  // columns a panel (a safetensors file's __metadata__ "vdt.layout": "packed", "vdt.panel_width").
  int panel_width = 0;

  const TensorInfo* begin() const noexcept { return tensors; }
  const TensorInfo* end() const noexcept { return tensors + count; }
  const TensorInfo* find(std::string_view name) const noexcept {
    for (std::size_t i = 0; i < count; ++i) {
      if (tensors[i].name_equals(name)) return &tensors[i];
    }
    return nullptr;
  }
};

}  // namespace vdt::io
