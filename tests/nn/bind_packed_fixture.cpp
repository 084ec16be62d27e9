// Build-time generator for test_bind_embedded.cpp: writes the weights of a small CrossDiTBlock
// (known values) as a pre-packed safetensors file for this build's panel width, the way the
// export path does (Linear weights and each in_proj row block in the panel layout of
// nn/gemm.hpp, __metadata__ {"vdt.layout": "packed", "vdt.panel_width": NR}). vdt_embed_weights
// then compiles it into a header, so the test binds a Borrowed block to weights "in flash".
//   vdt_bind_packed_fixture OUT.safetensors
#include <cstdint>
#include <cstdio>
#include <deque>
#include <memory>
#include <string>
#include <vector>

#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/nn/dit.hpp"

using Block = vdt::nn::CrossDiTBlock<float, 32, 2, 128>;

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: vdt_bind_packed_fixture OUT.safetensors\n");
    return 2;
  }
  auto block = std::make_unique<Block>();
  std::deque<std::string> names;
  std::deque<std::vector<float>> data;
  std::vector<vdt::io::TensorInfo> tensors;
  std::uint64_t seed = 1;
  const auto add = [&](std::string_view name, auto slot, vdt::nn::WeightShape shape) -> vdt::Status {
    using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
    const std::uint64_t n = shape.numel();
    std::vector<float> w(static_cast<std::size_t>(n));
    for (std::uint64_t i = 0; i < n; ++i) {
      w[i] = static_cast<float>(static_cast<std::int64_t>((seed * 7919 + i * 104729) % 2001) - 1000) / 8192.0f;
    }
    ++seed;
    std::vector<float> stored = w;
    const int blocks = Traits::blocks(slot);
    if (blocks > 0) {
      const std::uint64_t rows = shape.dims[0] / static_cast<std::uint64_t>(blocks), k = shape.dims[1];
      const auto nr = static_cast<std::uint64_t>(Traits::panel_width(slot));
      for (std::uint64_t r = 0; r < static_cast<std::uint64_t>(blocks); ++r) {
        for (std::uint64_t b = 0; b < rows / nr; ++b) {
          for (std::uint64_t p = 0; p < k; ++p) {
            for (std::uint64_t t = 0; t < nr; ++t) {
              stored[r * rows * k + b * k * nr + p * nr + t] = w[r * rows * k + (b * nr + t) * k + p];
            }
          }
        }
      }
    }
    names.push_back("blocks.0." + std::string(name));
    data.push_back(std::move(stored));
    vdt::io::TensorInfo t;
    t.name = names.back();
    t.dtype = vdt::io::DType::f32;
    t.rank = shape.rank;
    for (std::size_t d = 0; d < shape.rank; ++d) t.shape[d] = shape.dims[d];
    t.data = data.back().data();
    t.nbytes = n * sizeof(float);
    tensors.push_back(t);
    return vdt::Status{};
  };
  vdt::Status st = block->visit_weights(add);
  const std::string width = std::to_string(vdt::nn::panel_width<float>);
  const vdt::io::MetadataEntry meta[] = {{"vdt.layout", "packed"}, {"vdt.panel_width", width}};
  if (st.is_ok()) {
    st = vdt::io::write_file(argv[1], [&](vdt::io::FileSink sink) {
      return vdt::io::write_safetensors(sink, tensors.data(), tensors.size(), meta, 2);
    });
  }
  if (!st.is_ok()) {
    std::fprintf(stderr, "vdt_bind_packed_fixture: %s\n", st.message());
    return 1;
  }
  return 0;
}
