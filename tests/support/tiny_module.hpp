// A module declared for io::bind (a WeightSpec table and weight_data), shared by the io suite and
// the fuzz targets so both bind the same names: weight [4 x 3] f32, bias [4] f32, steps [2] i64.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "vdt/io/bind.hpp"

namespace vdt_test {

struct TinyModule {
  float weight[4][3];
  float bias[4];
  std::int64_t steps[2];
  static constexpr std::array<vdt::io::WeightSpec, 3> weights = {
      {vdt::io::weight<float>("weight", 4, 3), vdt::io::weight<float>("bias", 4),
       vdt::io::weight<std::int64_t>("steps", 2)}};
  void* weight_data(std::size_t i) noexcept {
    return i == 0 ? static_cast<void*>(weight) : i == 1 ? static_cast<void*>(bias) : static_cast<void*>(steps);
  }
};

}  // namespace vdt_test
