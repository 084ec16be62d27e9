// Definitions behind tests/support/alloc_counter.hpp: the counting global operator new/delete,
// the --wrap interposers for the C allocator, and the Eigen assertion handler.
#include "alloc_counter.hpp"

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <new>

#include <Eigen/Core>

extern "C" {
void* __real_malloc(std::size_t size);
void* __real_calloc(std::size_t n, std::size_t size);
void* __real_realloc(void* p, std::size_t size);
void __real_free(void* p);
void* __real_aligned_alloc(std::size_t alignment, std::size_t size);
int __real_posix_memalign(void** out, std::size_t alignment, std::size_t size);
void* __real_memalign(std::size_t alignment, std::size_t size);
}

namespace {
// Plain thread_local integers: constant-initialised, so reading them never allocates.
thread_local vdt::testing::AllocationCounts t_counts;

void* counted_new(std::size_t size, std::size_t alignment) noexcept {
  ++t_counts.operator_new;
  if (size == 0) size = 1;
  if (alignment <= alignof(std::max_align_t)) return __real_malloc(size);
  void* p = nullptr;
  return __real_posix_memalign(&p, alignment, size) == 0 ? p : nullptr;
}
void counted_delete(void* p) noexcept {
  if (p == nullptr) return;
  ++t_counts.operator_delete;
  __real_free(p);
}
void* new_or_fail(std::size_t size, std::size_t alignment) {
  void* p = counted_new(size, alignment);
  if (p == nullptr) {
    // No exceptions in some builds: an out-of-memory test run cannot continue anyway.
    std::fputs("alloc_counter: out of memory\n", stderr);
    std::abort();
  }
  return p;
}
}  // namespace

// ---- global operator new / delete ------------------------------------------------------------
void* operator new(std::size_t n) { return new_or_fail(n, 0); }
void* operator new[](std::size_t n) { return new_or_fail(n, 0); }
void* operator new(std::size_t n, std::align_val_t a) {
  return new_or_fail(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a) {
  return new_or_fail(n, static_cast<std::size_t>(a));
}
void* operator new(std::size_t n, const std::nothrow_t&) noexcept { return counted_new(n, 0); }
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept { return counted_new(n, 0); }
void* operator new(std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return counted_new(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return counted_new(n, static_cast<std::size_t>(a));
}
void operator delete(void* p) noexcept { counted_delete(p); }
void operator delete[](void* p) noexcept { counted_delete(p); }
void operator delete(void* p, std::size_t) noexcept { counted_delete(p); }
void operator delete[](void* p, std::size_t) noexcept { counted_delete(p); }
void operator delete(void* p, std::align_val_t) noexcept { counted_delete(p); }
void operator delete[](void* p, std::align_val_t) noexcept { counted_delete(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { counted_delete(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { counted_delete(p); }
void operator delete(void* p, const std::nothrow_t&) noexcept { counted_delete(p); }
void operator delete[](void* p, const std::nothrow_t&) noexcept { counted_delete(p); }
void operator delete(void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  counted_delete(p);
}
void operator delete[](void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  counted_delete(p);
}

// ---- C allocator, interposed with -Wl,--wrap=<name> --------------------------------------------
extern "C" {
void* __wrap_malloc(std::size_t size) {
  ++t_counts.malloc;
  return __real_malloc(size);
}
void* __wrap_calloc(std::size_t n, std::size_t size) {
  ++t_counts.malloc;
  return __real_calloc(n, size);
}
void* __wrap_realloc(void* p, std::size_t size) {
  ++t_counts.malloc;
  return __real_realloc(p, size);
}
void __wrap_free(void* p) {
  if (p != nullptr) ++t_counts.free;
  __real_free(p);
}
void* __wrap_aligned_alloc(std::size_t alignment, std::size_t size) {
  ++t_counts.malloc;
  return __real_aligned_alloc(alignment, size);
}
int __wrap_posix_memalign(void** out, std::size_t alignment, std::size_t size) {
  ++t_counts.malloc;
  return __real_posix_memalign(out, alignment, size);
}
void* __wrap_memalign(std::size_t alignment, std::size_t size) {
  ++t_counts.malloc;
  return __real_memalign(alignment, size);
}
}

// ---- Eigen -----------------------------------------------------------------------------------
namespace vdt::testing {
namespace detail {
void eigen_assert_failed(const char* expr, const char* file, int line) noexcept {
  if (std::strstr(expr, "heap allocation is forbidden") != nullptr) {
    ++t_counts.eigen_blocked;  // Eigen goes on to allocate; the scope reports the attempt
    return;
  }
  std::fprintf(stderr, "Eigen assertion failed: %s (%s:%d)\n", expr, file, line);
  std::abort();
}
}  // namespace detail

AllocationCounts thread_allocation_counts() noexcept { return t_counts; }

AllocationScope::AllocationScope() noexcept
    : start_(t_counts), eigen_was_allowed_(Eigen::internal::is_malloc_allowed()) {
  Eigen::internal::set_is_malloc_allowed(false);
}

AllocationScope::~AllocationScope() { Eigen::internal::set_is_malloc_allowed(eigen_was_allowed_); }

AllocationCounts AllocationScope::counts() const noexcept {
  const AllocationCounts now = t_counts;
  AllocationCounts d;
  d.operator_new = now.operator_new - start_.operator_new;
  d.operator_delete = now.operator_delete - start_.operator_delete;
  d.malloc = now.malloc - start_.malloc;
  d.free = now.free - start_.free;
  d.eigen_blocked = now.eigen_blocked - start_.eigen_blocked;
  return d;
}
}  // namespace vdt::testing
