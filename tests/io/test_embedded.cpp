// io: weights compiled into a header by vdt_embed_weights equal the file they came from, bit for
// bit, and bind like a parsed file without allocating.
#include <array>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iterator>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "embedded_sample.hpp"  // generated at build time from tools/vdt_io.py's fixture
#include "vdt/io.hpp"
#include "vdt/nn/layers.hpp"

static_assert(embedded_sample::archive.count == 17, "the fixture has 17 tensors");
static_assert(embedded_sample::tensors[0].rank <= vdt::io::kMaxRank);

namespace {
struct Encoder {
  float weight[4][3];
  float bias[4];
  template <class F>
  vdt::Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("weight", &weight[0][0], vdt::nn::shape_of(4, 3)));
    return f("bias", &bias[0], vdt::nn::shape_of(4));
  }
};
}  // namespace

TEST_CASE("the embedded archive equals the safetensors file it was generated from") {
  std::ifstream in(VDT_EMBED_SOURCE, std::ios::binary);
  REQUIRE(in.good());
  const std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  vdt::io::SafetensorsArchive<32> file;
  REQUIRE(file.open(bytes.data(), bytes.size()).is_ok());
  REQUIRE(file.archive().count == embedded_sample::archive.count);
  for (const vdt::io::TensorInfo& t : file.archive()) {
    // The file stores JSON-escaped names; the header stores decoded ones.
    const vdt::io::TensorInfo* e = nullptr;
    for (const auto& cand : embedded_sample::archive) {
      if (t.name_equals(cand.name)) e = &cand;
    }
    INFO(t.name);
    REQUIRE(e != nullptr);
    CHECK(e->dtype == t.dtype);
    REQUIRE(e->rank == t.rank);
    for (std::size_t d = 0; d < t.rank; ++d) CHECK(e->shape[d] == t.shape[d]);
    REQUIRE(e->nbytes == t.nbytes);
    if (t.nbytes > 0) CHECK(std::memcmp(e->data, t.data, static_cast<std::size_t>(t.nbytes)) == 0);
  }
}

TEST_CASE("binding from the embedded header allocates nothing") {
  Encoder enc{};
  vdt::io::BindReport<> report;
  const auto counts = vdt::testing::count_allocations([&] {
    CHECK(vdt::io::bind(enc, embedded_sample::archive, "enc.", report).is_ok());
  });
  CHECK(counts.total() == 0);
  const auto* w = embedded_sample::archive.find("enc.weight");
  REQUIRE(w != nullptr);
  CHECK(std::memcmp(enc.weight, w->data, sizeof enc.weight) == 0);
}

TEST_CASE("a Borrowed nn module binds the embedded archive in place: no copy, no allocation") {
  static vdt::nn::Linear<float, 3, 4, true, vdt::nn::Borrowed> lin;  // views into the header's arrays
  static_assert(embedded_sample::archive.panel_width == 0, "a plain file embeds as torch's layout");
  vdt::io::BindReport<> report;
  const auto counts = vdt::testing::count_allocations([&] {
    CHECK(vdt::io::bind(lin, embedded_sample::archive, "enc.", report).is_ok());
  });
  CHECK(counts.total() == 0);
  CHECK(lin.weight.data() == embedded_sample::archive.find("enc.weight")->data);
  CHECK(lin.bias.data() == embedded_sample::archive.find("enc.bias")->data);
  CHECK(lin.packed.panels_or_null() == nullptr);
}
