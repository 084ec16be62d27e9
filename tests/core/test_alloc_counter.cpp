// core: the allocation counter catches allocations made on purpose, through each channel, and
// stays at zero for work that does not allocate.
#include <cstdlib>
#include <memory>
#include <vector>

#include <Eigen/Core>
#include <doctest/doctest.h>

#include "alloc_counter.hpp"

namespace {
// Keeps the optimiser from removing an allocation whose result is unused.
template <class T>
void keep(T&& value) {
  asm volatile("" : : "g"(&value) : "memory");
}
}  // namespace

TEST_CASE("operator new and delete are counted") {
  const auto counts = vdt::testing::count_allocations([] {
    auto p = std::make_unique<int>(42);
    keep(p);
  });
  CHECK(counts.operator_new == 1);
  CHECK(counts.operator_delete == 1);
  CHECK(counts.total() == 2);
}

TEST_CASE("standard containers are caught") {
  const auto counts = vdt::testing::count_allocations([] {
    std::vector<float> v(1000, 1.0f);
    keep(v);
  });
  CHECK(counts.operator_new >= 1);
}

TEST_CASE("malloc and free are counted") {
  const auto counts = vdt::testing::count_allocations([] {
    void* p = std::malloc(64);
    keep(p);
    std::free(p);
  });
  CHECK(counts.malloc == 1);
  CHECK(counts.free == 1);
}

TEST_CASE("a dynamic Eigen matrix is caught by Eigen's own check and by malloc") {
  const auto counts = vdt::testing::count_allocations([] {
    Eigen::MatrixXf m = Eigen::MatrixXf::Constant(64, 64, 1.0f);
    keep(m);
  });
  CHECK(counts.eigen_blocked == 1);
  CHECK(counts.malloc == 1);
  CHECK(counts.free == 1);
}

TEST_CASE("fixed-size Eigen work and stack arithmetic are not counted") {
  Eigen::Matrix4f a = Eigen::Matrix4f::Identity();
  const auto counts = vdt::testing::count_allocations([&] {
    Eigen::Matrix4f b = a * a + Eigen::Matrix4f::Constant(2.0f);
    a = b.transpose() * b;
    keep(a);
  });
  CHECK(counts.total() == 0);
}

TEST_CASE("scopes nest and restore Eigen's permission") {
  {
    vdt::testing::AllocationScope outer;
    {
      vdt::testing::AllocationScope inner;
      auto p = std::make_unique<double>(1.0);
      keep(p);
      CHECK(inner.counts().operator_new == 1);
    }
    CHECK(outer.counts().operator_new == 1);
  }
  // Outside any scope Eigen may allocate again without being counted as blocked.
  const auto before = vdt::testing::thread_allocation_counts();
  Eigen::MatrixXd m(8, 8);
  keep(m);
  CHECK(vdt::testing::thread_allocation_counts().eigen_blocked == before.eigen_blocked);
}
