// Binding from a translation unit that includes only nn/embedding.hpp and io/bind.hpp.
#include <memory>

#include "vdt/nn/embedding.hpp"
#include "vdt/io/bind.hpp"

#include "bind_support.hpp"

namespace nn = vdt::nn;

TEST_CASE("embedding.hpp: TimestepEmbedder and Embedding bind owned and borrowed, plain and pre-packed") {
  vdt_test::check_module_binds<nn::TimestepEmbedder<float, 64>, nn::TimestepEmbedder<float, 64, 256, nn::Borrowed>>(
      "t_embedder.");
  vdt_test::check_module_binds<nn::Embedding<float, 10, 16>, nn::Embedding<float, 10, 16, nn::Borrowed>>("emb.");
}
