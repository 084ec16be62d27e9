// A Borrowed CrossDiTBlock bound to a pre-packed archive compiled into the program
// (bind_packed_fixture.cpp -> vdt_embed_weights -> packed_block.hpp): the block points into the
// header's constexpr arrays (read-only data: flash on a microcontroller), panels included, and
// computes bit for bit what an Owned block bound to the same archive computes.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <vector>

#include <doctest/doctest.h>

#include "packed_block.hpp"
#include "vdt/io/bind.hpp"
#include "vdt/nn/dit.hpp"

namespace {
namespace nn = vdt::nn;
constexpr int D = 32, Tokens = 5, Cond = 7;
using Owned = nn::CrossDiTBlock<float, D, 2, 128>;
using Borrowed = nn::CrossDiTBlock<float, D, 2, 128, nn::Borrowed>;

static_assert(packed_block::archive.panel_width == nn::panel_width<float>,
              "the embedded archive keeps the file's vdt.panel_width");

bool in_header(const void* p) {
  for (const vdt::io::TensorInfo& t : packed_block::archive) {
    const auto* b = static_cast<const unsigned char*>(t.data);
    if (p >= t.data && static_cast<const unsigned char*>(p) < b + t.nbytes) return true;
  }
  return false;
}

template <class Block>
std::vector<float> run(const Block& m) {
  std::vector<float> x(Tokens * D), c(D), ctx(Cond * D), memory(1 << 16), kv(m.kv_cache_size(Cond));
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<float>(static_cast<int>(i % 13) - 6) / 7.0f;
  for (std::size_t i = 0; i < c.size(); ++i) c[i] = static_cast<float>(static_cast<int>(i % 5) - 2) / 3.0f;
  for (std::size_t i = 0; i < ctx.size(); ++i) ctx[i] = static_cast<float>(static_cast<int>(i % 11) - 5) / 4.0f;
  nn::Workspace<float> ws{vdt::Span<float>(memory)};
  nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
  REQUIRE(m.precompute(ctx, Cond, cache, ws).is_ok());
  REQUIRE(m.forward(vdt::Span<float>(x), Tokens, c, cache, ws).is_ok());
  return x;
}
}  // namespace

TEST_CASE("a Borrowed CrossDiTBlock binds a pre-packed embedded archive in place, bit-identical to Owned") {
  static Borrowed flash;  // views only
  static_assert(sizeof(Borrowed) <= 64 * sizeof(void*), "no weight arrays in a Borrowed block");
  vdt::io::BindReport<> report;
  const vdt::Status st = vdt::io::bind(flash, packed_block::archive, "blocks.0.", report);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  CHECK(in_header(flash.attn.in_proj_weight.data()));
  CHECK(in_header(flash.cross_attn.packed[1].panels_or_null()));
  CHECK(in_header(flash.mlp.fc2.weight.data()));
  CHECK(flash.mlp.fc1.packed.panels_or_null() == flash.mlp.fc1.weight.data());
  auto owned = std::make_unique<Owned>();
  REQUIRE(vdt::io::bind(*owned, packed_block::archive, "blocks.0.", report).is_ok());
  // Owned recovered torch's layout: row 1 of W_q is not where the packed file has it.
  CHECK(std::memcmp(owned->attn.in_proj_weight.data(), flash.attn.in_proj_weight.data(), sizeof(float) * D * D) != 0);
  const auto y_flash = run(flash), y_owned = run(*owned);
#if VDT_NN_PACKED_WEIGHTS
  CHECK(y_flash == y_owned);  // the same panels, the same kernel
#else
  double err = 0;  // Owned keeps no panels here: a different summation order
  for (std::size_t i = 0; i < y_flash.size(); ++i) err = std::max(err, static_cast<double>(std::fabs(y_flash[i] - y_owned[i])));
  CHECK(err < 1e-4);
#endif
}
