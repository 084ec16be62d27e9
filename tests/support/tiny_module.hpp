// A module bound by io::bind through visit_weights (the protocol of nn/weights.hpp), shared by the
// io suite and the fuzz targets so both bind the same names: weight [4 x 3] f32, bias [4] f32,
// steps [2] i64.
#pragma once

#include <cstdint>

#include "vdt/io/bind.hpp"

namespace vdt_test {

struct TinyModule {
  float weight[4][3];
  float bias[4];
  std::int64_t steps[2];
  template <class F>
  vdt::Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", &weight[0][0], vdt::nn::shape_of(4, 3)));
    VDT_TRY(f("bias", &bias[0], vdt::nn::shape_of(4)));
    return f("steps", &steps[0], vdt::nn::shape_of(2));
  }
};

}  // namespace vdt_test
