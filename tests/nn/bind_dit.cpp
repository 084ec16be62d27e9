// Binding from a translation unit that includes only nn/dit.hpp and io/bind.hpp.
#include <memory>

#include "vdt/nn/dit.hpp"
#include "vdt/io/bind.hpp"

#include "bind_support.hpp"

namespace nn = vdt::nn;

TEST_CASE("dit.hpp: DiTBlock, CrossDiTBlock and FinalLayer bind owned and borrowed, plain and pre-packed") {
  vdt_test::check_module_binds<nn::DiTBlock<float, 64, 4>, nn::DiTBlock<float, 64, 4, 256, nn::Borrowed>>("blocks.0.");
  vdt_test::check_module_binds<nn::CrossDiTBlock<double, 32, 2>, nn::CrossDiTBlock<double, 32, 2, 128, nn::Borrowed>>(
      "blocks.1.");
  vdt_test::check_module_binds<nn::FinalLayer<float, 64, 4>, nn::FinalLayer<float, 64, 4, nn::Borrowed>>(
      "final_layer.");
}
