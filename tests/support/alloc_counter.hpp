// vdt test support: count heap allocations made by the current thread inside a scope.
//
// Three channels are counted:
//   - the replaceable global operator new / delete (every form: sized, aligned, nothrow, array);
//   - malloc, calloc, realloc, free, aligned_alloc, posix_memalign and memalign called from code
//     in the test executable (the library is header-only, so that is all of vdt and Eigen),
//     interposed with the linker's --wrap;
//   - Eigen's own allocator, which EIGEN_RUNTIME_NO_MALLOC forbids inside the scope; a forbidden
//     allocation is counted instead of aborting (tests/support/test_config.hpp).
// Not seen: allocations libc makes internally for its own calls (strdup, fopen), which no hot
// path makes. Eigen 3.4's permission flag is one process-wide static, so a scope on one thread
// also forbids Eigen allocations on others: run counted scopes on one thread at a time.
// Link the target `vdt_alloc_counter` (tests/CMakeLists.txt) to get the definitions.
//
//   vdt::testing::AllocationScope scope;
//   policy.plan(...);                       // the hot path
//   CHECK(scope.counts().total() == 0);
#pragma once

#include <cstddef>

namespace vdt::testing {

struct AllocationCounts {
  std::size_t operator_new = 0;     // calls of any global operator new
  std::size_t operator_delete = 0;  // calls of any global operator delete with a non-null pointer
  std::size_t malloc = 0;           // malloc/calloc/realloc/aligned_alloc/posix_memalign/memalign
  std::size_t free = 0;             // free with a non-null pointer
  std::size_t eigen_blocked = 0;    // allocations that Eigen attempted while forbidden

  std::size_t total() const noexcept {
    return operator_new + operator_delete + malloc + free + eigen_blocked;
  }
};

// Totals for the calling thread since it started.
AllocationCounts thread_allocation_counts() noexcept;

// Counts what the calling thread allocates and frees between construction and counts(), and
// forbids Eigen heap use for its lifetime. Scopes nest.
class AllocationScope {
 public:
  AllocationScope() noexcept;
  ~AllocationScope();
  AllocationScope(const AllocationScope&) = delete;
  AllocationScope& operator=(const AllocationScope&) = delete;

  AllocationCounts counts() const noexcept;

 private:
  AllocationCounts start_;
  bool eigen_was_allowed_;
};

// The allocations made by one call of f().
template <class F>
AllocationCounts count_allocations(F&& f) {
  AllocationScope scope;
  f();
  return scope.counts();
}

}  // namespace vdt::testing
