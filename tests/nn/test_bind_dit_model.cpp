// The DiT composite (nn/dit_model.hpp) under both storage policies: a Borrowed DiT<Config> bound
// to the mapped pre-packed file of gen_nn_reference's dit_model holds only views, and computes bit
// for bit what Owned DiTs bound to the plain and the pre-packed file compute.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/safetensors.hpp"
#include "nn_reference.hpp"
#include "vdt/nn/dit_model.hpp"

// Everything below in a namespace of its own: test_bind_modules.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_bind_dit_model_test {

namespace {
namespace nn = vdt::nn;

// gen_nn_reference's dit_model config, with a storage policy.
template <class S, class Storage>
using Config = nn_reference::MirrorDiT<S, true, Storage>;

struct Mapped {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<128> st;
  explicit Mapped(const std::string& name) {
    const std::string path = std::string(VDT_GENERATED_DIR) + "/nn/" + name + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: nn.generate_reference writes " << path);
    file = std::move(*f);
    const vdt::Status s = st.open(file.data(), file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
  }
  template <class S>
  std::vector<S> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE(t != nullptr);
    std::vector<S> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
};

template <class Model, class S>
std::vector<S> run(const Model& m, const Mapped& in) {
  constexpr std::size_t T = 6, Nc = 10;
  const auto x = in.get<S>("x"), t = in.get<S>("t"), ctx = in.get<S>("context");
  const std::size_t items = x.size() / (T * 2);
  const nn::Batch cond{ctx.size() / (Nc * 64), Nc};
  std::vector<S> kv(Model::kv_cache_size(cond)), y(items * T * 2), memory(1 << 20);
  nn::Workspace<S> ws{vdt::Span<S>(memory)};
  typename Model::Cache cache;
  REQUIRE(m.precompute(ctx, cond, kv, cache, ws).is_ok());
  REQUIRE(m.forward(x, {items, T}, t, cache, y, ws).is_ok());
  return y;
}

template <class S>
void check_dit_model() {
  using Owned = nn::DiT<Config<S, nn::Owned>>;
  using Borrowed = nn::DiT<Config<S, nn::Borrowed>>;
  static_assert(sizeof(Borrowed) <= 512 * sizeof(void*), "a Borrowed DiT holds views, not weight arrays");
  const char* tag = sizeof(S) == 4 ? ".f32" : ".f64";
  const Mapped plain(std::string("dit_model") + tag);
  const Mapped packed("dit_model.packed" + std::to_string(nn::panel_width<S>) + tag);
  auto a = std::make_unique<Owned>(), b = std::make_unique<Owned>();
  auto v = std::make_unique<Borrowed>();
  vdt::io::BindReport<> report;
  REQUIRE(vdt::io::bind(*a, plain.st.archive(), "m.", report).is_ok());
  REQUIRE(vdt::io::bind(*b, packed.st.archive(), "m.", report).is_ok());
  const vdt::Status sv = vdt::io::bind(*v, packed.st.archive(), "m.", report);
  REQUIRE_MESSAGE(sv.is_ok(), sv.message());
  CHECK(sizeof(Borrowed) * 1000 < sizeof(Owned));
  const auto ya = run<Owned, S>(*a, plain), yb = run<Owned, S>(*b, plain), yv = run<Borrowed, S>(*v, plain);
  CHECK(yb == ya);
#if VDT_NN_PACKED_WEIGHTS
  CHECK(yv == ya);  // the file's panels are the ones Owned builds
#endif
  const auto want = plain.get<double>("y");
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::max(err, std::fabs(static_cast<double>(yv[i]) - want[i]));
    scale = std::max(scale, std::fabs(want[i]));
  }
  CHECK(err / scale <= (sizeof(S) == 4 ? 1e-5 : 1e-12));
}
}  // namespace

TEST_CASE("a Borrowed DiT<Config> binds a mapped pre-packed file in place, bit-identical to Owned") {
  check_dit_model<float>();
  check_dit_model<double>();
}

}  // namespace nn_bind_dit_model_test
