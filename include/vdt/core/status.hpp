// vdt/core/status.hpp - the error type of every fallible vdt call.
//
// No vdt function throws. A fallible call returns vdt::Status (or vdt::Expected<T>), which holds
// an error code and a message that names what is wrong and where ("tensor 'blocks.0.attn.qkv':
// expected shape 384x128, got 128x384"). The message lives in a fixed-size member, so making,
// copying and returning a Status never touches the heap.
//
// Success is cheap: `Status{}` writes the length, the code and the message's terminator (4 bytes,
// one store with g++/clang -O2) and leaves the rest of the buffer unwritten; copies and moves copy
// only the used part of a message. A forward pass that returns success through ten nested
// VDT_TRYs therefore costs ten small stores, not ten 193-byte fills.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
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
  static_assert(message_capacity <= 65535, "VDT_STATUS_MESSAGE_CAPACITY must fit in 16 bits");

  // The default Status is success. Only the first four bytes are written (see the top comment);
  // the message bytes past the terminator are never read.
  Status() noexcept : size_(0), code_(Errc::ok) { message_[0] = '\0'; }

  // An error with a message built from the arguments: strings, characters, integers and
  // floating-point values are rendered in order, e.g.
  //   Status(Errc::shape_mismatch, "tensor '", name, "': expected ", rows, "x", cols)
  // A message longer than message_capacity - 1 is cut and ends with "...".
  template <class... Args>
  explicit Status(Errc code, const Args&... args) noexcept : code_(code) {
    detail::FixedWriter writer(message_, message_capacity);
    detail::format_to(writer, args...);
    size_ = static_cast<std::uint16_t>(writer.size());
  }

  // Copies and moves copy the used part of the message and its terminator, nothing more.
  Status(const Status& other) noexcept : size_(other.size_), code_(other.code_) {
    copy_message(other);
  }
  Status& operator=(const Status& other) noexcept {
    if (this != &other) {
      size_ = other.size_;
      code_ = other.code_;
      copy_message(other);
    }
    return *this;
  }
  ~Status() = default;

  // Success is `Status{}`. There is deliberately no static ok(): `status.ok()` would compile as
  // a call of it and always be true.
  constexpr bool is_ok() const noexcept { return code_ == Errc::ok; }
  constexpr explicit operator bool() const noexcept { return is_ok(); }
  constexpr Errc code() const noexcept { return code_; }

  // The message alone, without the code ("" for success), and its length.
  const char* message() const noexcept { return message_; }
  std::size_t message_size() const noexcept { return size_; }

  // Appends more context to an existing error, e.g. the caller's own location:
  //   return status.append(" (while binding '", prefix, "')");
  template <class... Args>
  Status& append(const Args&... args) noexcept {
    const std::size_t used = size_;
    detail::FixedWriter writer(message_ + used, message_capacity - used);
    detail::format_to(writer, args...);
    size_ = static_cast<std::uint16_t>(used + writer.size());
    if (writer.truncated()) {
      // Cut: the whole message ends with "...", however little room was left.
      for (std::size_t i = message_capacity - 4; i < message_capacity - 1; ++i) message_[i] = '.';
      message_[message_capacity - 1] = '\0';
      size_ = static_cast<std::uint16_t>(message_capacity - 1);
    }
    return *this;
  }

  // "code: message", written into a caller buffer (for logs); returns the characters written.
  std::size_t describe(char* buffer, std::size_t capacity) const noexcept {
    detail::FixedWriter writer(buffer, capacity);
    detail::format_to(writer, to_string(code_));
    if (size_ != 0) detail::format_to(writer, ": ", std::string_view(message_, size_));
    return writer.size();
  }

 private:
  void copy_message(const Status& other) noexcept {
    // size_ + 1 <= message_capacity: the terminator is always inside the buffer.
    std::memcpy(message_, other.message_, std::size_t{other.size_} + 1);
  }

  // Length first, then the code and the message, so that success (0, ok, "") is one 4-byte
  // store at the start of the object.
  std::uint16_t size_;
  Errc code_;
  char message_[message_capacity];
};

// Evaluates an expression that yields a Status and returns it from the enclosing function if it
// is an error. The usual early-return helper; it keeps call chains flat without exceptions.
#define VDT_TRY(expr)                                      \
  do {                                                     \
    ::vdt::Status vdt_try_status_ = (expr);                \
    if (!vdt_try_status_.is_ok()) return vdt_try_status_;  \
  } while (false)

}  // namespace vdt
