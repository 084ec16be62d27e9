// vdt/core/status.hpp - the error type of every fallible vdt call.
//
// No vdt function throws. A fallible call returns vdt::Status (or vdt::Expected<T>), which holds
// an error code and a message that names what is wrong and where ("tensor 'blocks.0.attn.qkv':
// expected shape 384x128, got 128x384"). The message lives in a fixed-size member, so making,
// copying and returning a Status never touches the heap.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "vdt/config.hpp"
#include "vdt/detail/format.hpp"

namespace vdt {

// Error codes. The names follow std::errc where one exists, so they read as users expect.
enum class Errc : std::uint8_t {
  ok = 0,
  invalid_argument,  // a value is outside what the call accepts (a negative size, an empty path)
  shape_mismatch,    // tensor extents disagree with what the call or the binding expects
  out_of_range,      // an index, offset or count points outside its container
  parse_error,       // text or a file header does not follow its grammar
  io_error,          // the operating system refused a read or a write
  not_finite,        // NaN or infinity where finite values are required
  unsupported,       // valid input that this build does not handle (a dtype, a version)
  capacity_exceeded, // input larger than the fixed capacity the caller or config provides
};

// Stable spelling of each code, e.g. "shape_mismatch".
constexpr std::string_view to_string(Errc code) noexcept {
  switch (code) {
    case Errc::ok: return "ok";
    case Errc::invalid_argument: return "invalid_argument";
    case Errc::shape_mismatch: return "shape_mismatch";
    case Errc::out_of_range: return "out_of_range";
    case Errc::parse_error: return "parse_error";
    case Errc::io_error: return "io_error";
    case Errc::not_finite: return "not_finite";
    case Errc::unsupported: return "unsupported";
    case Errc::capacity_exceeded: return "capacity_exceeded";
  }
  return "unknown";
}

class [[nodiscard]] Status {
 public:
  static constexpr std::size_t message_capacity = VDT_STATUS_MESSAGE_CAPACITY;
  static_assert(message_capacity >= 8, "VDT_STATUS_MESSAGE_CAPACITY must be at least 8");

  // The default Status is success.
  constexpr Status() noexcept = default;

  // An error with a message built from the arguments: strings, characters, integers and
  // floating-point values are rendered in order, e.g.
  //   Status(Errc::shape_mismatch, "tensor '", name, "': expected ", rows, "x", cols)
  // A message longer than message_capacity - 1 is cut and ends with "...".
  template <class... Args>
  explicit Status(Errc code, const Args&... args) noexcept : code_(code) {
    detail::FixedWriter writer(message_, message_capacity);
    detail::format_to(writer, args...);
  }

  // Success is `Status{}`. There is deliberately no static ok(): `status.ok()` would compile as
  // a call of it and always be true.
  constexpr bool is_ok() const noexcept { return code_ == Errc::ok; }
  constexpr explicit operator bool() const noexcept { return is_ok(); }
  constexpr Errc code() const noexcept { return code_; }

  // The message alone, without the code ("" for success).
  const char* message() const noexcept { return message_; }

  // Appends more context to an existing error, e.g. the caller's own location:
  //   return status.append(" (while binding '", prefix, "')");
  template <class... Args>
  Status& append(const Args&... args) noexcept {
    std::size_t used = 0;
    while (used + 1 < message_capacity && message_[used] != '\0') ++used;
    char tail[message_capacity];
    detail::FixedWriter writer(tail, sizeof tail);
    detail::format_to(writer, args...);
    const std::size_t room = message_capacity - 1 - used;
    const std::size_t n = writer.size() < room ? writer.size() : room;
    for (std::size_t i = 0; i < n; ++i) message_[used + i] = tail[i];
    message_[used + n] = '\0';
    if (n < writer.size() || writer.truncated()) {
      // Cut: the whole message ends with "...", however little room was left.
      for (std::size_t i = message_capacity - 4; i < message_capacity - 1; ++i) message_[i] = '.';
      message_[message_capacity - 1] = '\0';
    }
    return *this;
  }

  // "code: message", written into a caller buffer (for logs); returns the characters written.
  std::size_t describe(char* buffer, std::size_t capacity) const noexcept {
    detail::FixedWriter writer(buffer, capacity);
    detail::format_to(writer, to_string(code_));
    if (message_[0] != '\0') detail::format_to(writer, ": ", message_);
    return writer.size();
  }

 private:
  Errc code_ = Errc::ok;
  char message_[message_capacity] = {};
};

// Evaluates an expression that yields a Status and returns it from the enclosing function if it
// is an error. The usual early-return helper; it keeps call chains flat without exceptions.
#define VDT_TRY(expr)                                      \
  do {                                                     \
    ::vdt::Status vdt_try_status_ = (expr);                \
    if (!vdt_try_status_.is_ok()) return vdt_try_status_;  \
  } while (false)

}  // namespace vdt
