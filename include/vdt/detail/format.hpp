// vdt/detail/format.hpp - allocation-free text formatting into a fixed buffer.
//
// printf is avoided on purpose: newlib's float formatting allocates, and printf output of
// doubles is not the same on every C library. This writer is small, bounded and portable; it
// is meant for error messages, where a readable number matters more than the last digit.
#pragma once

#include "vdt/detail/internal_header.hpp"

#if !VDT_FREESTANDING
#include <charconv>
#endif
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string_view>
#include <type_traits>

namespace vdt::detail {

// Writes v in decimal through put(const char*, std::size_t), most significant digit first.
template <class Put>
void put_decimal(Put& put, unsigned long long v) noexcept {
  char digits[20];
  std::size_t n = 0;
  do {
    digits[n++] = static_cast<char>('0' + static_cast<int>(v % 10U));
    v /= 10U;
  } while (v != 0U);
  char out[20];
  for (std::size_t i = 0; i < n; ++i) out[i] = digits[n - 1 - i];
  put(out, n);
}

// The first 7 significant digits of a finite v > 0 and its decimal exponent: v ~ d.dddddd 10^exp10.
struct Digits7 {
  char d[7];
  int exp10;
};

// vdt's own digits, for freestanding builds: v scaled by a power of ten into [1e6, 1e7) and rounded
// to an integer, ties to even. Where the power is exact (|6 - exp10| <= 22, so 1e-16 <= v < 1e29)
// the scaling rounds once and one FMA gives its exact error, which settles a scaled value that
// landed on a tie: the digits are correctly rounded, as to_chars's. Elsewhere std::pow's error
// can move a value within a few ulps of a tie to the other side (tests/firmware/
// test_freestanding.cpp measures both ranges).
inline Digits7 digits7_portable(double v) noexcept {
  constexpr double kExact[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                               1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
  // round(v 10^k) to an integer, ties to even, in steps that neither overflow nor underflow.
  const auto rounded = [&](int k) noexcept {
    double x = 0, error = 0;  // x + error = v 10^k exactly (exact range), or x ~ v 10^k
    if (k >= 0 && k <= 22) {
      x = v * kExact[k];
      error = std::fma(v, kExact[k], -x);
    } else if (k < 0 && k >= -22) {
      x = v / kExact[-k];
      error = std::fma(-x, kExact[-k], v);  // v - x p: the quotient's error times p, same sign
    } else {
      x = v;
      for (; k > 300; k -= 300) x *= 1e300;
      for (; k < -300; k += 300) x *= 1e-300;
      x *= std::pow(10.0, k);
    }
    double n = std::nearbyint(x);  // the current rounding mode: to nearest, ties to even
    if (std::fabs(x - n) == 0.5 && error != 0) n = error > 0 ? std::ceil(x) : std::floor(x);  // not a tie
    return static_cast<long long>(n);
  };
  int e2 = 0;
  std::frexp(v, &e2);                                                         // v in [2^(e2-1), 2^e2)
  int exp10 = static_cast<int>(std::floor((e2 - 1) * 0.30102999566398120));  // floor(log10 v), or one less
  long long m = 0;
  for (int pass = 0; pass < 3; ++pass) {
    m = rounded(6 - exp10);
    if (m >= 10000000LL) {
      ++exp10;
    } else if (m < 1000000LL) {
      --exp10;
    } else {
      break;
    }
  }
  Digits7 out{};
  for (int i = 6; i >= 0; --i, m /= 10) out.d[i] = static_cast<char>('0' + static_cast<int>(m % 10));
  out.exp10 = exp10;
  return out;
}

#if !VDT_FREESTANDING
// Correctly rounded: std::to_chars (exact, no allocation, no locale) in scientific form.
inline Digits7 digits7_to_chars(double v) noexcept {
  char sci[32];
  const auto res = std::to_chars(sci, sci + sizeof sci, v, std::chars_format::scientific, 6);
  // sci = "d.dddddde[+-]x..."
  Digits7 out{};
  const char* e = res.ptr;
  while (e > sci && *(e - 1) != 'e') --e;
  const bool neg = *e == '-';
  for (const char* q = e + 1; q < res.ptr; ++q) out.exp10 = out.exp10 * 10 + (*q - '0');
  if (neg) out.exp10 = -out.exp10;
  out.d[0] = sci[0];
  for (int i = 1; i < 7; ++i) out.d[i] = sci[i + 1];  // skip the '.'
  return out;
}
#endif

inline Digits7 digits7(double v) noexcept {
#if VDT_FREESTANDING
  return digits7_portable(v);
#else
  return digits7_to_chars(v);
#endif
}

// Appends text to a caller-owned char buffer of `capacity` bytes and keeps it NUL-terminated.
// When the text does not fit, it is cut and ends with "..." so a reader sees the truncation.
class FixedWriter {
 public:
  FixedWriter(char* buffer, std::size_t capacity) noexcept : buf_(buffer), cap_(capacity) {
    if (cap_ > 0) buf_[0] = '\0';
  }

  std::size_t size() const noexcept { return len_; }
  bool truncated() const noexcept { return truncated_; }

  void put(std::string_view text) noexcept {
    for (char c : text) put(c);
  }
  void put(char c) noexcept {
    if (cap_ == 0 || truncated_) return;
    if (len_ + 1 < cap_) {
      buf_[len_++] = c;
      buf_[len_] = '\0';
      return;
    }
    truncated_ = true;
    // Mark the cut with "..." in the last bytes that fit.
    const std::size_t dots = cap_ > 4 ? 3 : cap_ - 1;
    for (std::size_t i = 0; i < dots; ++i) buf_[cap_ - 1 - dots + i] = '.';
    buf_[cap_ - 1] = '\0';
    len_ = cap_ - 1;
  }
  void put_unsigned(unsigned long long v) noexcept {
    auto sink = [this](const char* p, std::size_t n) { put(std::string_view(p, n)); };
    put_decimal(sink, v);
  }
  void put_signed(long long v) noexcept {
    if (v < 0) {
      put('-');
      // Negate in unsigned arithmetic so LLONG_MIN is well defined.
      put_unsigned(0ULL - static_cast<unsigned long long>(v));
    } else {
      put_unsigned(static_cast<unsigned long long>(v));
    }
  }
  // Shortest-looking rendering with up to 7 significant digits: fixed notation for
  // 1e-4 <= |v| < 1e7, scientific otherwise; nan and inf spelled out.
  void put_double(double v) noexcept {
    if (v != v) return put(std::string_view("nan"));
    if (std::signbit(v)) {
      put('-');
      v = -v;
    }
    if (v > std::numeric_limits<double>::max()) return put(std::string_view("inf"));
    if (v == 0) return put('0');
    // 7 significant digits (digits7: correctly rounded by std::to_chars, or vdt's own when
    // freestanding); the layout is ours.
    constexpr int kDigits = 7;
    const Digits7 digits = digits7(v);
    const char* d = digits.d;
    const int exp10 = digits.exp10;
    int last = kDigits - 1;  // drop trailing zeros
    while (last > 0 && d[last] == '0') --last;
    if (exp10 >= -4 && exp10 < kDigits) {
      if (exp10 < 0) {
        put(std::string_view("0."));
        for (int i = -1; i > exp10; --i) put('0');
        for (int i = 0; i <= last; ++i) put(d[i]);
        return;
      }
      for (int i = 0; i <= exp10; ++i) put(i <= last ? d[i] : '0');
      if (last > exp10) {
        put('.');
        for (int i = exp10 + 1; i <= last; ++i) put(d[i]);
      }
      return;
    }
    put(d[0]);
    if (last > 0) {
      put('.');
      for (int i = 1; i <= last; ++i) put(d[i]);
    }
    put('e');
    put_signed(exp10);
  }

 private:
  char* buf_;
  std::size_t cap_;
  std::size_t len_ = 0;
  bool truncated_ = false;
};

// Formats one argument; overloads pick the rendering by type.
inline void format_arg(FixedWriter& w, std::string_view s) noexcept { w.put(s); }
inline void format_arg(FixedWriter& w, const char* s) noexcept {
  w.put(s != nullptr ? std::string_view(s) : std::string_view("(null)"));
}
inline void format_arg(FixedWriter& w, char c) noexcept { w.put(c); }
inline void format_arg(FixedWriter& w, bool b) noexcept {
  w.put(b ? std::string_view("true") : std::string_view("false"));
}
template <class T, std::enable_if_t<std::is_integral_v<T> && !std::is_same_v<T, bool> &&
                                        !std::is_same_v<T, char>,
                                    int> = 0>
inline void format_arg(FixedWriter& w, T v) noexcept {
  if constexpr (std::is_signed_v<T>) {
    w.put_signed(static_cast<long long>(v));
  } else {
    w.put_unsigned(static_cast<unsigned long long>(v));
  }
}
template <class T, std::enable_if_t<std::is_floating_point_v<T>, int> = 0>
inline void format_arg(FixedWriter& w, T v) noexcept {
  w.put_double(static_cast<double>(v));
}
inline void format_arg(FixedWriter& w, char* s) noexcept { format_arg(w, static_cast<const char*>(s)); }
// Any other pointer would silently print as "true": name what it points to instead.
template <class T>
void format_arg(FixedWriter& w, T* p) noexcept = delete;

template <class... Args>
inline void format_to(FixedWriter& w, const Args&... args) noexcept {
  (format_arg(w, args), ...);
}

}  // namespace vdt::detail
