// Loading a planner-sized checkpoint (~6.3 MB, 24 float tensors of two d = 256 DiT blocks, written
// by `tools/vdt_io.py checkpoint`): read (FileBuffer maps the file) + parse + bind, and parse +
// bind from memory. The
// Python peers (torch.load of the same state_dict, np.load of an .npz) are timed by
// tools/bench_io_peer.py on the same files; tools/bench_report.py puts them side by side.
#include <array>
#include <cstdlib>
#include <memory>
#include <string>

#include <catch2/catch.hpp>
#include <vdt/io.hpp>

namespace {

constexpr int d = 256;

// The state_dict layout of tools/vdt_io.py checkpoint(): two blocks, twelve tensors each.
struct Spec {
  const char* name;
  vdt::nn::WeightShape shape;
};
#define VDT_BLOCK_WEIGHTS(b)                                                                   \
  Spec{"blocks." #b ".attn.qkv.weight", vdt::nn::shape_of(3 * d, d)},                           \
      Spec{"blocks." #b ".attn.qkv.bias", vdt::nn::shape_of(3 * d)},                            \
      Spec{"blocks." #b ".attn.proj.weight", vdt::nn::shape_of(d, d)},                          \
      Spec{"blocks." #b ".attn.proj.bias", vdt::nn::shape_of(d)},                               \
      Spec{"blocks." #b ".cross.q.weight", vdt::nn::shape_of(d, d)},                            \
      Spec{"blocks." #b ".cross.kv.weight", vdt::nn::shape_of(2 * d, d)},                       \
      Spec{"blocks." #b ".mlp.fc1.weight", vdt::nn::shape_of(2 * d, d)},                        \
      Spec{"blocks." #b ".mlp.fc1.bias", vdt::nn::shape_of(2 * d)},                             \
      Spec{"blocks." #b ".mlp.fc2.weight", vdt::nn::shape_of(d, 2 * d)},                        \
      Spec{"blocks." #b ".mlp.fc2.bias", vdt::nn::shape_of(d)},                                 \
      Spec{"blocks." #b ".adaLN_modulation.1.weight", vdt::nn::shape_of(6 * d, 64)},            \
      Spec{"blocks." #b ".adaLN_modulation.1.bias", vdt::nn::shape_of(6 * d)}

constexpr std::array<Spec, 24> kPlannerWeights = {{VDT_BLOCK_WEIGHTS(0), VDT_BLOCK_WEIGHTS(1)}};

constexpr std::size_t total_floats() {
  std::size_t n = 0;
  for (const auto& w : kPlannerWeights) n += static_cast<std::size_t>(w.shape.numel());
  return n;
}

// Bound through visit_weights like every module (io/bind.hpp).
struct Planner {
  float storage[total_floats()];
  template <class F>
  vdt::Status visit_weights(F&& f) noexcept {
    std::size_t off = 0;
    for (const Spec& w : kPlannerWeights) {
      VDT_TRY(f(w.name, storage + off, w.shape));
      off += static_cast<std::size_t>(w.shape.numel());
    }
    return vdt::Status{};
  }
};

std::string checkpoint_path() {
  const char* env = std::getenv("VDT_CHECKPOINT");
  return env != nullptr ? env : "planner.safetensors";
}

}  // namespace

TEST_CASE("load and bind a planner checkpoint", "[io][load]") {
  const std::string path = checkpoint_path();
  auto planner = std::make_unique<Planner>();
  vdt::io::BindReport<> report;
  {
    auto file = vdt::io::FileBuffer::read(path.c_str());
    INFO(file.status().message());
    REQUIRE(file.has_value());
    vdt::io::SafetensorsArchive<64> archive;
    REQUIRE(archive.open(file->data(), file->size()).is_ok());
    const vdt::Status st = vdt::io::bind(*planner, archive.archive(), "", report);
    INFO(st.message());
    REQUIRE(st.is_ok());
  }
  BENCHMARK("vdt read+parse+bind") {
    auto file = vdt::io::FileBuffer::read(path.c_str());
    vdt::io::SafetensorsArchive<64> archive;
    (void)archive.open(file->data(), file->size());
    return vdt::io::bind(*planner, archive.archive(), "", report).is_ok();
  };
  auto file = vdt::io::FileBuffer::read(path.c_str());
  BENCHMARK("vdt parse+bind (in memory)") {
    vdt::io::SafetensorsArchive<64> archive;
    (void)archive.open(file->data(), file->size());
    return vdt::io::bind(*planner, archive.archive(), "", report).is_ok();
  };
  BENCHMARK("vdt parse only (in memory)") {
    vdt::io::SafetensorsArchive<64> archive;
    return archive.open(file->data(), file->size()).is_ok();
  };
}
