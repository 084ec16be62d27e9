// vdt/detail/text_cursor.hpp - the bounded cursor under vdt's header parsers (safetensors JSON,
// .npy dict): whitespace, single characters, non-negative decimal integers, and errors that name
// the format and the byte offset. One pass, no recursion, no allocation.
#pragma once

#include "vdt/detail/internal_header.hpp"

#include <cstddef>
#include <cstdint>

#include "vdt/core/status.hpp"

namespace vdt::detail {

class TextCursor {
 public:
  // `context` starts every error message, e.g. "safetensors header".
  TextCursor(const char* text, std::size_t size, const char* context) noexcept
      : s_(text), n_(size), ctx_(context) {}

  std::size_t pos() const noexcept { return i_; }
  void skip_ws() noexcept {
    while (i_ < n_ && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  bool at_end() const noexcept { return i_ >= n_; }
  bool peek(char c) const noexcept { return i_ < n_ && s_[i_] == c; }
  bool eat(char c) noexcept {
    skip_ws();
    if (!peek(c)) return false;
    ++i_;
    return true;
  }

  enum class Digits { ok, none, leading_zero, overflow };
  // [0-9]+ without a leading zero, into v (checked against 64-bit overflow). The cursor is left
  // after the digits, or at the offending byte.
  Digits digits(std::uint64_t& v) noexcept {
    if (i_ >= n_ || s_[i_] < '0' || s_[i_] > '9') return Digits::none;
    if (s_[i_] == '0' && i_ + 1 < n_ && s_[i_ + 1] >= '0' && s_[i_ + 1] <= '9') return Digits::leading_zero;
    v = 0;
    while (i_ < n_ && s_[i_] >= '0' && s_[i_] <= '9') {
      const auto d = static_cast<std::uint64_t>(s_[i_] - '0');
      if (v > (UINT64_MAX - d) / 10) return Digits::overflow;
      v = v * 10 + d;
      ++i_;
    }
    return Digits::ok;
  }

  template <class... Args>
  Status error(const Args&... args) const noexcept {
    return Status(Errc::parse_error, ctx_, ": ", args..., " at byte ", i_);
  }
  template <class... Args>
  Status out_of_range(const Args&... args) const noexcept {
    return Status(Errc::out_of_range, ctx_, ": ", args..., " at byte ", i_);
  }

 protected:
  const char* s_;
  std::size_t n_;
  std::size_t i_ = 0;
  const char* ctx_;
};

}  // namespace vdt::detail
