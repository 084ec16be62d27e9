// vdt/config.hpp - version, assertion hook and feature macros.
//
// Every macro here is `#ifndef`-guarded so users can set it before the first vdt include
// (the Eigen idiom). Nothing in this header has run-time state.
#pragma once

// Tells vdt/detail/internal_header.hpp that a public vdt header came first.
#define VDT_CONFIG_INCLUDED 1

#if defined(_MSVC_LANG)
#define VDT_CPLUSPLUS _MSVC_LANG
#else
#define VDT_CPLUSPLUS __cplusplus
#endif
static_assert(VDT_CPLUSPLUS >= 201703L, "vdt needs C++17 or newer");

#define VDT_VERSION_MAJOR 0
#define VDT_VERSION_MINOR 1
#define VDT_VERSION_PATCH 0
#define VDT_VERSION_STRING "0.1.0"
// One integer for preprocessor comparisons: 0.1.0 -> 100.
#define VDT_VERSION (VDT_VERSION_MAJOR * 10000 + VDT_VERSION_MINOR * 100 + VDT_VERSION_PATCH)

// Exceptions and RTTI are detected, never required: vdt itself never throws and never uses
// typeid/dynamic_cast. These only tell tests and examples which mode they were built in.
#if defined(__cpp_exceptions) || defined(__EXCEPTIONS) || defined(_CPPUNWIND)
#define VDT_HAS_EXCEPTIONS 1
#else
#define VDT_HAS_EXCEPTIONS 0
#endif
#if defined(__cpp_rtti) || defined(__GXX_RTTI) || defined(_CPPRTTI)
#define VDT_HAS_RTTI 1
#else
#define VDT_HAS_RTTI 0
#endif

// Capacity of the message stored inside vdt::Status (bytes, including the terminator).
#ifndef VDT_STATUS_MESSAGE_CAPACITY
#define VDT_STATUS_MESSAGE_CAPACITY 192
#endif

// Keeps a function out of its callers: for a hot loop whose registers the inliner would share
// with the caller's (bev's ordinary lss writer ran 25 % slower when its batch loop was inlined).
#if defined(__GNUC__) || defined(__clang__)
#define VDT_NOINLINE __attribute__((noinline))
#elif defined(_MSC_VER)
#define VDT_NOINLINE __declspec(noinline)
#else
#define VDT_NOINLINE
#endif

// nn's Linear layers keep a packed copy of their weights for the few-row kernel
// (nn::PackedWeights), which costs the weights' memory a second time. 0 drops the copy: products
// then run on torch's layout directly (a d = 128 cross-attention DiT step took 57 us instead of
// 43 us on the benchmark machine). Every translation unit of a program must see the same value.
#ifndef VDT_NN_PACKED_WEIGHTS
#define VDT_NN_PACKED_WEIGHTS 1
#endif

// Assertions guard programming errors (a precondition the caller broke), never bad data:
// bad data always gets a vdt::Status. VDT_ASSERT is active unless VDT_NO_DEBUG or NDEBUG is
// defined. Firmware can route failures to its own handler by defining VDT_ASSERT_HANDLER to a
// function `void f(const char* expr, const char* file, int line)` that does not return.
#if !defined(VDT_NO_DEBUG) && defined(NDEBUG)
#define VDT_NO_DEBUG
#endif

// Freestanding builds (firmware without a C library's hosted half): vdt then uses no hosted
// facility. The default assertion handler traps instead of printing (<cstdio>), Status messages
// format floats with vdt's own digits instead of std::to_chars (newlib's pulls in about 100 KB of
// tables and malloc), and the umbrellas leave out io/file.hpp (fopen, malloc), which refuses to
// compile. docs/embedding.md has the whole list. Every translation unit must see the same value.
#ifndef VDT_FREESTANDING
#define VDT_FREESTANDING 0
#endif

#ifndef VDT_ASSERT_HANDLER
#if VDT_FREESTANDING
namespace vdt::detail {
// No stderr to print to, and newlib's abort() raises a signal whose table it allocates.
[[noreturn]] inline void default_assert_handler(const char*, const char*, int) noexcept { __builtin_trap(); }
}  // namespace vdt::detail
#else
#include <cstdio>
#include <cstdlib>
namespace vdt::detail {
[[noreturn]] inline void default_assert_handler(const char* expr, const char* file,
                                                int line) noexcept {
  std::fprintf(stderr, "vdt: assertion failed: %s (%s:%d)\n", expr, file, line);
  std::abort();
}
}  // namespace vdt::detail
#endif
#define VDT_ASSERT_HANDLER ::vdt::detail::default_assert_handler
#endif

#ifndef VDT_ASSERT
#ifdef VDT_NO_DEBUG
#define VDT_ASSERT(cond) static_cast<void>(0)
#else
#define VDT_ASSERT(cond) \
  ((cond) ? static_cast<void>(0) : VDT_ASSERT_HANDLER(#cond, __FILE__, __LINE__))
#endif
#endif
