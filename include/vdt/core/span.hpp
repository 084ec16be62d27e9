// vdt/core/span.hpp - a pointer and a length: the view every hot-path call takes and writes.
//
// C++17 has no std::span. vdt::Span<T> is the minimal subset vdt needs: it is built from a
// pointer and a count, a C array, a std::array or anything with data() and size() (an Eigen
// vector, a std::vector), and Span<T> converts to Span<const T>. It never owns memory.
#pragma once

#include <array>
#include <cstddef>
#include <type_traits>

namespace vdt {

template <class T>
class Span {
 public:
  using element_type = T;
  using value_type = std::remove_cv_t<T>;

  constexpr Span() noexcept = default;
  constexpr Span(T* data, std::size_t size) noexcept : data_(data), size_(size) {}
  template <std::size_t N>
  constexpr Span(T (&array)[N]) noexcept : data_(array), size_(N) {}  // NOLINT: implicit by design
  // Containers with contiguous data() and size() (std::array, std::vector, Eigen dense objects),
  // and Span<U> where U* converts to T* (Span<float> -> Span<const float>).
  template <class C, class = std::enable_if_t<std::is_convertible_v<
                         decltype(std::declval<C&>().data()), T*>>>
  constexpr Span(C& container) noexcept  // NOLINT: implicit by design
      : data_(container.data()), size_(static_cast<std::size_t>(container.size())) {}
  template <class U, class = std::enable_if_t<std::is_convertible_v<U*, T*>>>
  constexpr Span(const Span<U>& other) noexcept : data_(other.data()), size_(other.size()) {}  // NOLINT

  constexpr T* data() const noexcept { return data_; }
  constexpr std::size_t size() const noexcept { return size_; }
  constexpr bool empty() const noexcept { return size_ == 0; }
  constexpr T& operator[](std::size_t i) const noexcept { return data_[i]; }
  constexpr T* begin() const noexcept { return data_; }
  constexpr T* end() const noexcept { return data_ + size_; }
  // Elements [offset, offset + count); the caller keeps it inside the span.
  constexpr Span subspan(std::size_t offset, std::size_t count) const noexcept {
    return Span(data_ + offset, count);
  }

 private:
  T* data_ = nullptr;
  std::size_t size_ = 0;
};

}  // namespace vdt
