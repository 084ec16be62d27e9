// Force-included first in every test translation unit (see tests/CMakeLists.txt), so all of
// them configure doctest and Eigen identically (the same Eigen macros in every TU, or the ODR breaks).
//
// EIGEN_RUNTIME_NO_MALLOC lets AllocationScope forbid Eigen's heap use, and
// EIGEN_STACK_ALLOCATION_LIMIT=0 sends temporaries that Eigen would put on the stack (alloca)
// to the heap path, where the check sees them (Eigen's own test/nomalloc.cpp does the same).
// Eigen 3.4 checks with eigen_assert, which NDEBUG removes, so eigen_assert is routed to a
// handler that is active in every build type: a forbidden allocation is counted and the scope
// reports it; any other Eigen assertion aborts with its expression and location.
#pragma once

// Without exceptions doctest keeps REQUIRE only on request; a failed REQUIRE then ends the run.
#if !defined(__cpp_exceptions) && !defined(__EXCEPTIONS)
#define DOCTEST_CONFIG_NO_EXCEPTIONS_BUT_WITH_ALL_ASSERTS
#endif

#define EIGEN_RUNTIME_NO_MALLOC
#define EIGEN_STACK_ALLOCATION_LIMIT 0

namespace vdt::testing::detail {
void eigen_assert_failed(const char* expr, const char* file, int line) noexcept;
}  // namespace vdt::testing::detail

#define eigen_assert(x) \
  ((x) ? static_cast<void>(0) : ::vdt::testing::detail::eigen_assert_failed(#x, __FILE__, __LINE__))
