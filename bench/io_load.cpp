// Loading a planner-sized checkpoint (~6.3 MB, 24 float tensors of two d = 256 DiT blocks, written
// by `tools/vdt_io.py checkpoint`): read + parse + bind, and parse + bind from memory. The
// Python peers (torch.load of the same state_dict, np.load of an .npz) are timed by
// tools/bench_io_peer.py on the same files; tools/bench_report.py puts them side by side.
#include <cstdlib>
#include <memory>
#include <string>

#include <catch2/catch.hpp>
#include <vdt/io.hpp>

namespace {

constexpr int d = 256;

// The state_dict layout of tools/vdt_io.py checkpoint(): two blocks, twelve tensors each.
#define VDT_BLOCK_WEIGHTS(b)                                                                   \
  vdt::io::weight<float>("blocks." #b ".attn.qkv.weight", 3 * d, d),                            \
      vdt::io::weight<float>("blocks." #b ".attn.qkv.bias", 3 * d),                             \
      vdt::io::weight<float>("blocks." #b ".attn.proj.weight", d, d),                           \
      vdt::io::weight<float>("blocks." #b ".attn.proj.bias", d),                                \
      vdt::io::weight<float>("blocks." #b ".cross.q.weight", d, d),                             \
      vdt::io::weight<float>("blocks." #b ".cross.kv.weight", 2 * d, d),                        \
      vdt::io::weight<float>("blocks." #b ".mlp.fc1.weight", 2 * d, d),                         \
      vdt::io::weight<float>("blocks." #b ".mlp.fc1.bias", 2 * d),                              \
      vdt::io::weight<float>("blocks." #b ".mlp.fc2.weight", d, 2 * d),                         \
      vdt::io::weight<float>("blocks." #b ".mlp.fc2.bias", d),                                  \
      vdt::io::weight<float>("blocks." #b ".adaLN_modulation.1.weight", 6 * d, 64),             \
      vdt::io::weight<float>("blocks." #b ".adaLN_modulation.1.bias", 6 * d)

constexpr std::array<vdt::io::WeightSpec, 24> kPlannerWeights = {{VDT_BLOCK_WEIGHTS(0), VDT_BLOCK_WEIGHTS(1)}};

constexpr std::size_t total_floats() {
  std::size_t n = 0;
  for (const auto& w : kPlannerWeights) n += static_cast<std::size_t>(w.numel());
  return n;
}

struct Planner {
  static constexpr std::array<vdt::io::WeightSpec, 24> weights = kPlannerWeights;
  float storage[total_floats()];
  void* weight_data(std::size_t i) noexcept {
    std::size_t off = 0;
    for (std::size_t k = 0; k < i; ++k) off += static_cast<std::size_t>(weights[k].numel());
    return storage + off;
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
