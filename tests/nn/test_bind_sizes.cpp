// The bytes of weights resident per module in each storage mode, printed and checked:
//   Owned            sizeof(module): the arrays, plus the packed copy of every Linear-style weight
//                    unless VDT_NN_PACKED_WEIGHTS=0 (the noexcept preset builds this TU that way)
//   Borrowed         sizeof(module) (views) + the weights once, in the mapped file or in flash;
//                    torch's layout or pre-packed, the file holds the same number of bytes
#include <cstdio>
#include <cstdint>
#include <memory>
#include <string>

#include <doctest/doctest.h>

#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/nn/dit.hpp"

// Everything below in a namespace of its own: test_bind_modules.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_bind_sizes_test {

namespace {

namespace nn = vdt::nn;

struct Sizes {
  std::size_t weights = 0;  // every tensor's bytes, once
  std::size_t panels = 0;   // the packed copies Owned keeps of the panel-layout weights
};

template <class Module>
Sizes sizes_of(Module& m) {
  Sizes s;
  const auto f = [&](std::string_view, auto slot, nn::WeightShape shape) -> vdt::Status {
    using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
    using S = typename Traits::type;
    const auto bytes = static_cast<std::size_t>(shape.numel()) * sizeof(S);
    s.weights += bytes;
    if (Traits::blocks(slot) > 0 && VDT_NN_PACKED_WEIGHTS) {
      const std::size_t rows = static_cast<std::size_t>(shape.dims[0]) / static_cast<std::size_t>(Traits::blocks(slot));
      const auto nr = static_cast<std::size_t>(Traits::panel_width(slot));
      s.panels += static_cast<std::size_t>(Traits::blocks(slot)) * (rows / nr * nr) *
                  static_cast<std::size_t>(shape.dims[1]) * sizeof(S);
    }
    return vdt::Status{};
  };
  REQUIRE(m.visit_weights(f).is_ok());
  return s;
}

template <class Owned, class Borrowed>
void report(const char* name) {
  auto o = std::make_unique<Owned>();
  const Sizes s = sizes_of(*o);
  const std::size_t owned = sizeof(Owned), views = sizeof(Borrowed);
  std::printf("%-40s weights %9zu B | Owned (VDT_NN_PACKED_WEIGHTS=%d) %9zu B | Borrowed %zu B + %zu B in the file "
              "(torch or pre-packed layout)\n",
              name, s.weights, VDT_NN_PACKED_WEIGHTS, owned, views, s.weights);
  CHECK(owned >= s.weights + s.panels);
  CHECK(owned < s.weights + s.panels + 64 * 1024);  // little else: alignment padding, eps, flags
  CHECK(views < 1024);
}

}  // namespace

TEST_CASE("bytes of weights resident per module: Owned arrays (+ packed copies) vs Borrowed views") {
  report<nn::CrossDiTBlock<float, 128, 8, 512>, nn::CrossDiTBlock<float, 128, 8, 512, nn::Borrowed>>(
      "CrossDiTBlock<float, 128, 8, 512>");
  report<nn::DiTBlock<float, 256, 8, 1024>, nn::DiTBlock<float, 256, 8, 1024, nn::Borrowed>>(
      "DiTBlock<float, 256, 8, 1024>");
}

TEST_CASE("a pre-packed file holds the same weight bytes as the plain one: one copy either way") {
  const auto weight_bytes = [](const std::string& name) {
    const std::string path = std::string(VDT_GENERATED_DIR) + "/nn/" + name;
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: nn.generate_reference writes " << path);
    vdt::io::SafetensorsArchive<64> st;
    REQUIRE(st.open(f->data(), f->size()).is_ok());
    std::uint64_t n = 0;
    for (const vdt::io::TensorInfo& t : st.archive()) n += t.name_starts_with("m.") ? t.nbytes : 0;
    return n;
  };
  const std::string packed = "cross_dit_block.packed" + std::to_string(nn::panel_width<float>) + ".f32.safetensors";
  const std::uint64_t plain_bytes = weight_bytes("cross_dit_block.f32.safetensors");
  CHECK(weight_bytes(packed) == plain_bytes);
  auto o = std::make_unique<nn::CrossDiTBlock<float, 128, 8, 512>>();
  CHECK(plain_bytes == sizes_of(*o).weights);
}

}  // namespace nn_bind_sizes_test
