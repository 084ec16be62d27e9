// Binding from a translation unit that includes only nn/conv.hpp and io/bind.hpp.
#include <memory>

#include "vdt/nn/conv.hpp"
#include "vdt/io/bind.hpp"

#include "bind_support.hpp"

namespace nn = vdt::nn;

TEST_CASE("conv.hpp: Conv2d and BatchNorm2d bind owned and borrowed") {
  vdt_test::check_module_binds<nn::Conv2d<float, 3, 8, 3>, nn::Conv2d<float, 3, 8, 3, true, nn::Borrowed>>("conv.");
  vdt_test::check_module_binds<nn::Conv2d<double, 2, 4, 1, false>, nn::Conv2d<double, 2, 4, 1, false, nn::Borrowed>>("");
  vdt_test::check_module_binds<nn::BatchNorm2d<float, 8>, nn::BatchNorm2d<float, 8, nn::Borrowed>>("bn.");
}
