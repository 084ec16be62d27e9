// Binding from a translation unit that includes only nn/attention.hpp and io/bind.hpp.
#include <memory>

#include "vdt/nn/attention.hpp"
#include "vdt/io/bind.hpp"

#include "bind_support.hpp"

namespace nn = vdt::nn;
using Names = nn::AttentionNames;

TEST_CASE("attention.hpp: MultiheadAttention binds under both namings, owned and borrowed, plain and pre-packed") {
  vdt_test::check_module_binds<nn::MultiheadAttention<float, 64, 4>,
                               nn::MultiheadAttention<float, 64, 4, Names::torch_mha, nn::Borrowed>>("cross_attn.");
  vdt_test::check_module_binds<nn::MultiheadAttention<double, 32, 2, Names::timm>,
                               nn::MultiheadAttention<double, 32, 2, Names::timm, nn::Borrowed>>("attn.");
}
