// Binding from a translation unit that includes only nn/layers.hpp and io/bind.hpp: every module
// of the header binds, Owned and Borrowed, plain and pre-packed (visit_weights is defined with
// the module, not in another header).
#include <memory>

#include "vdt/nn/layers.hpp"
#include "vdt/io/bind.hpp"

#include "bind_support.hpp"

namespace nn = vdt::nn;

TEST_CASE("layers.hpp: Linear, LayerNorm, RMSNorm and Mlp bind owned and borrowed, plain and pre-packed") {
  vdt_test::check_module_binds<nn::Linear<float, 24, 40>, nn::Linear<float, 24, 40, true, nn::Borrowed>>("lin.");
  vdt_test::check_module_binds<nn::Linear<double, 9, 70, false>, nn::Linear<double, 9, 70, false, nn::Borrowed>>("");
  vdt_test::check_module_binds<nn::LayerNorm<float, 16>, nn::LayerNorm<float, 16, true, nn::Borrowed>>("ln.");
  vdt_test::check_module_binds<nn::RMSNorm<double, 16>, nn::RMSNorm<double, 16, true, nn::Borrowed>>("rms.");
  vdt_test::check_module_binds<nn::Mlp<float, 32, 64, 48>, nn::Mlp<float, 32, 64, 48, nn::Borrowed>>("mlp.");
}
