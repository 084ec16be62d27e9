// vdt/core/expected.hpp - a value or the Status that explains why there is none.
//
// A small subset of C++23 std::expected<T, vdt::Status>, usable in C++17 and without
// exceptions: accessing the value of an error is a programming error caught by VDT_ASSERT,
// never a throw.
#pragma once

#include <new>
#include <type_traits>
#include <utility>

#include "vdt/config.hpp"
#include "vdt/core/status.hpp"

namespace vdt {
namespace detail {

// The storage and the whole interface of Expected<T>; Expected only adds CopyGate, so that
// Expected<T> is copyable exactly when T is (std::is_copy_constructible tells the truth).
template <class T>
class ExpectedBase {
  static_assert(!std::is_reference_v<T>, "Expected<T&> is not supported; use a pointer");
  static_assert(!std::is_same_v<std::remove_cv_t<T>, Status>, "use Status directly");

 public:
  using value_type = T;

  // A value (implicit, so `return value;` works in a function returning Expected<T>).
  ExpectedBase(const T& value) noexcept(std::is_nothrow_copy_constructible_v<T>)  // NOLINT
      : has_value_(true) {
    ::new (slot()) T(value);
  }
  ExpectedBase(T&& value) noexcept(std::is_nothrow_move_constructible_v<T>)  // NOLINT
      : has_value_(true) {
    ::new (slot()) T(std::move(value));
  }
  // An error (implicit, so `return Status(...);` works). A success Status carries no value and
  // is itself an error: it becomes invalid_argument rather than an empty success.
  ExpectedBase(const Status& status) noexcept  // NOLINT
      : status_(status.is_ok() ? Status(Errc::invalid_argument,
                                        "Expected<T> was built from an ok Status without a value")
                               : status),
        has_value_(false) {}

  ExpectedBase(const ExpectedBase& other) noexcept(std::is_nothrow_copy_constructible_v<T>)
      : status_(other.status_), has_value_(other.has_value_) {
    if (has_value_) ::new (slot()) T(other.storage_.value);
  }
  ExpectedBase(ExpectedBase&& other) noexcept(std::is_nothrow_move_constructible_v<T>)
      : status_(other.status_), has_value_(other.has_value_) {
    if (has_value_) ::new (slot()) T(std::move(other.storage_.value));
  }
  ExpectedBase& operator=(const ExpectedBase& other) noexcept(std::is_nothrow_copy_constructible_v<T>) {
    if (this != &other) {
      reset();
      status_ = other.status_;
      if (other.has_value_) ::new (slot()) T(other.storage_.value);
      has_value_ = other.has_value_;
    }
    return *this;
  }
  ExpectedBase& operator=(ExpectedBase&& other) noexcept(std::is_nothrow_move_constructible_v<T>) {
    if (this != &other) {
      reset();
      status_ = other.status_;
      if (other.has_value_) {
        ::new (slot()) T(std::move(other.storage_.value));
      }
      has_value_ = other.has_value_;
    }
    return *this;
  }
  ~ExpectedBase() { reset(); }

  bool has_value() const noexcept { return has_value_; }
  explicit operator bool() const noexcept { return has_value_; }

  // Success for a value, the error otherwise.
  const Status& status() const noexcept { return status_; }

  T& value() & noexcept {
    VDT_ASSERT(has_value_ && "Expected<T>::value() on an error");
    return storage_.value;
  }
  const T& value() const& noexcept {
    VDT_ASSERT(has_value_ && "Expected<T>::value() on an error");
    return storage_.value;
  }
  T&& value() && noexcept {
    VDT_ASSERT(has_value_ && "Expected<T>::value() on an error");
    return std::move(storage_.value);
  }
  T& operator*() & noexcept { return value(); }
  const T& operator*() const& noexcept { return value(); }
  T* operator->() noexcept { return &value(); }
  const T* operator->() const noexcept { return &value(); }

  template <class U>
  T value_or(U&& fallback) const& {
    return has_value_ ? storage_.value : static_cast<T>(std::forward<U>(fallback));
  }

 private:
  void* slot() noexcept { return const_cast<void*>(static_cast<const void*>(&storage_.value)); }
  void reset() noexcept {
    if (has_value_) storage_.value.~T();
    has_value_ = false;
  }

  // A union defers construction of T, so T needs no default constructor.
  union Storage {
    Storage() noexcept {}
    ~Storage() {}
    T value;
  } storage_;
  Status status_;
  bool has_value_;
};

template <bool Copyable>
struct CopyGate {};
template <>
struct CopyGate<false> {
  CopyGate() = default;
  CopyGate(const CopyGate&) = delete;
  CopyGate(CopyGate&&) = default;
  CopyGate& operator=(const CopyGate&) = delete;
  CopyGate& operator=(CopyGate&&) = default;
};

}  // namespace detail

// A value or the Status that explains why there is none (see detail::ExpectedBase for the API:
// has_value(), status(), value(), operator*, operator->, value_or()).
template <class T>
class [[nodiscard]] Expected : public detail::ExpectedBase<T>,
                               private detail::CopyGate<std::is_copy_constructible_v<T>> {
 public:
  using detail::ExpectedBase<T>::ExpectedBase;
  Expected(const Expected&) = default;
  Expected(Expected&&) = default;
  Expected& operator=(const Expected&) = default;
  Expected& operator=(Expected&&) = default;
  ~Expected() = default;
};

// Like VDT_TRY, for an expression yielding Expected<T>: on error returns its Status, otherwise
// moves the value into `lhs` (a declaration or an lvalue), e.g.
//   VDT_ASSIGN_OR_RETURN(auto archive, io::open(bytes));
#define VDT_CONCAT_IMPL(a, b) a##b
#define VDT_CONCAT(a, b) VDT_CONCAT_IMPL(a, b)
#define VDT_ASSIGN_OR_RETURN(lhs, expr) \
  VDT_ASSIGN_OR_RETURN_IMPL(VDT_CONCAT(vdt_expected_, __LINE__), lhs, expr)
#define VDT_ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                              \
  if (!tmp.has_value()) return tmp.status();      \
  lhs = std::move(tmp).value()

}  // namespace vdt
