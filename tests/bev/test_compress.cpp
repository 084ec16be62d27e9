// BEV feature compression (bev/compress.hpp) and the LSS depth head (bev/depth_net.hpp) against
// torch 1.13 (tools/gen_bev_compress_reference.py, run by ctest as bev.generate_compress_reference),
// float against double, folded against unfolded BatchNorm, exact workspaces without allocation,
// and bad input named.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "../nn/nn_reference.hpp"
#include "alloc_counter.hpp"
#include "vdt/bev/compress.hpp"
#include "vdt/bev/depth_net.hpp"
#include "vdt/io.hpp"

namespace bev = vdt::bev;
namespace nn = vdt::nn;

namespace {

// The generator's extents (tools/gen_bev_compress_reference.py).
template <class S>
struct PoolCase : bev::BfcPoolConfig {
  using scalar = S;
  static constexpr int channels = 16, nx = 47, ny = 53, token_h = 10, token_w = 10, d_model = 32;
};
template <class S>
struct ConvCase : bev::BfcConvConfig {
  using scalar = S;
  static constexpr int channels = 16, nx = 40, ny = 36, d_model = 32;
  static constexpr std::array<int, 3> widths{16, 32, 24};
};
template <class S>
using Depth = bev::DepthNet<S, 512, 41, 64>;
constexpr int kCameras = 2, kFh = 8, kFw = 22;

struct Case {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<64> st;

  static std::unique_ptr<Case> open(const std::string& name, bool f32) {
    auto c = std::make_unique<Case>();
    const std::string path =
        std::string(VDT_GENERATED_DIR) + "/bev_compress/" + name + (f32 ? ".f32" : ".f64") + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: bev.generate_compress_reference writes " << path);
    c->file = std::move(*f);
    const vdt::Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    return c;
  }
  template <class S>
  std::vector<S> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<S> v(static_cast<std::size_t>(t->numel()));
    vdt::Status s = t->copy_to(v.data(), t->numel());
    if (!s.is_ok()) {  // another dtype: through double (exact for f32 -> f64; f64 -> f32 rounds once)
      std::vector<double> d(v.size());
      REQUIRE(t->copy_to(d.data(), t->numel()).is_ok());
      for (std::size_t i = 0; i < v.size(); ++i) v[i] = static_cast<S>(d[i]);
    }
    return v;
  }
  // Strict: every weight under "m.", nothing left over (the names are torch's state_dict's).
  template <class M>
  vdt::Status bind(M& m, bool convert = false) const {
    vdt::io::BindReport<> r;
    vdt::io::BindOptions o;
    o.convert_dtypes = convert;
    return vdt::io::bind(m, st.archive(), "m.", r, o);
  }
};

// Tolerances against torch (nn_reference::tolerance<S>(), the nn suites' values), relative to the
// output's largest value:
// - float 1e-5: each output is a few sums of <= 512 float products (the convolutions' depth
//   Cin k k, the Linear's C, the pooling windows' 20-30 cells) whose order differs from torch's
//   (oneDNN / MKL-free GEMM blocking, our depth blocks): a few ulp of the largest term each, with
//   folded BatchNorm rounding w * gamma / sqrt(var + eps) once where torch rounds the conv output
//   and the normalisation separately. Measured: 1e-7..3e-6 (the largest: DepthNet's depth,
//   a softmax of logits that are sums of 512 products).
// - double 1e-12: torch in float64 is the reference; the same sums in double.
using nn_reference::scaled_err;
using nn_reference::tolerance;

// A workspace of exactly `size` scalars starting on a 64-byte boundary.
template <class S>
struct Aligned {
  std::vector<S> memory;
  vdt::Span<S> span;
  explicit Aligned(std::size_t size) : memory(size + 64 / sizeof(S)) {
    const auto address = reinterpret_cast<std::uintptr_t>(memory.data());
    const std::size_t skip = (64 - address % 64) % 64 / sizeof(S);
    span = vdt::Span<S>(memory.data() + skip, size);
  }
};

// workspace_size() is exact: the forward runs in it without allocating, its high water mark is
// the size minus the alignment slack, and one scalar less is refused.
template <class S, class Run>
void check_exact_workspace(std::size_t size, Run&& run) {
  Aligned<S> exact(size);
  vdt::Workspace<S> ws(exact.span);
  {
    vdt::testing::AllocationScope scope;
    REQUIRE(run(ws).is_ok());
    CHECK(scope.counts().total() == 0);
  }
  CHECK(ws.high_water() + vdt::workspace_slack<S>() == size);
  Aligned<S> short_by_one(size - vdt::workspace_slack<S>() - 1);
  vdt::Workspace<S> ws_short(short_by_one.span);
  CHECK(run(ws_short).code() == vdt::Errc::capacity_exceeded);
}

template <class S>
std::vector<S> workspace_for(std::size_t size) {
  return std::vector<S>(size);
}

}  // namespace

TEST_CASE_TEMPLATE("BfcPool: AdaptiveAvgPool2d (non-divisible windows) + Linear match torch, tokens row-major over (x, y)",
                   S, float, double) {
  using Bfc = bev::BfcPool<PoolCase<S>>;
  static_assert(Bfc::tokens == 100 && Bfc::output_size == 100 * 32);
  const auto c = Case::open("pool_linear", sizeof(S) == 4);
  auto m = std::make_unique<Bfc>();
  REQUIRE(c->bind(*m).is_ok());
  const auto grid = c->get<S>("grid");
  const auto want = c->get<S>("tokens");
  std::vector<S> out(Bfc::output_size);
  check_exact_workspace<S>(Bfc::workspace_size(), [&](vdt::Workspace<S>& ws) { return m->forward(grid, out, ws); });
  const double err = scaled_err(out, want);
  MESSAGE("BfcPool " << (sizeof(S) == 4 ? "f32" : "f64") << ": " << err);
  CHECK(err <= tolerance<S>());
}

TEST_CASE_TEMPLATE("BfcConv: Conv2d + BatchNorm2d (eval, folded at bind) + ReLU stages + Linear match torch", S, float,
                   double) {
  using Bfc = bev::BfcConv<ConvCase<S>>;
  static_assert(Bfc::layers == 3 && Bfc::token_h == 5 && Bfc::token_w == 5 && Bfc::out_channels == 24);
  const auto c = Case::open("conv_stack", sizeof(S) == 4);
  auto m = std::make_unique<Bfc>();
  REQUIRE(c->bind(*m).is_ok());
  const auto grid = c->get<S>("grid");
  std::vector<S> out(Bfc::output_size);
  check_exact_workspace<S>(Bfc::workspace_size(), [&](vdt::Workspace<S>& ws) { return m->forward(grid, out, ws); });
  const double err = scaled_err(out, c->get<S>("tokens"));
  MESSAGE("BfcConv " << (sizeof(S) == 4 ? "f32" : "f64") << ": " << err);
  CHECK(err <= tolerance<S>());

  // Each stage on its own against torch's stage output (the folded convolution, then ReLU).
  auto ws_memory = workspace_for<S>(Bfc::workspace_size());
  vdt::Workspace<S> ws{vdt::Span<S>(ws_memory)};
  const auto stage1 = c->get<S>("stage1");
  const auto& s2 = std::get<2>(m->stages);
  std::vector<S> y2(static_cast<std::size_t>(24 * 5 * 5));
  REQUIRE(s2.folded.forward(stage1, 10, 9, y2, ws).is_ok());
  nn::activate(nn::Activation::relu, vdt::Span<S>(y2));
  CHECK(scaled_err(y2, c->get<S>("stage2")) <= tolerance<S>());
}

TEST_CASE("BfcConv: folded BatchNorm equals conv then BatchNorm (double); float follows double") {
  // Folded against unfolded in double: the same affine map, rounded in another order; the
  // outputs are sums of <= 288 terms, so 1e-12 of the largest is far above double's rounding.
  using Bfc = bev::BfcConv<ConvCase<double>>;
  const auto c = Case::open("conv_stack", false);
  auto m = std::make_unique<Bfc>();
  REQUIRE(c->bind(*m).is_ok());
  auto grid = c->get<double>("grid");
  std::vector<double> memory(Bfc::workspace_size());
  vdt::Workspace<double> ws{vdt::Span<double>(memory)};
  std::vector<double> x = grid;
  int h = 40, w = 36;
  const auto unfolded = [&](const auto& stage) {
    const int ho = stage.conv.out_h(h), wo = stage.conv.out_w(w);
    constexpr int cout = static_cast<int>(std::decay_t<decltype(stage.bn.weight)>::size());
    std::vector<double> y(static_cast<std::size_t>(cout * ho * wo));
    REQUIRE(stage.conv.forward(x, h, w, y, ws).is_ok());
    const std::size_t n = static_cast<std::size_t>(ho * wo);
    for (std::size_t o = 0; o < static_cast<std::size_t>(cout); ++o) {
      const auto& bn = stage.bn;
      for (std::size_t i = 0; i < n; ++i) {
        const double v = (y[o * n + i] - bn.running_mean[o]) / std::sqrt(bn.running_var[o] + bn.eps) * bn.weight[o] + bn.bias[o];
        y[o * n + i] = v > 0 ? v : 0;
      }
    }
    std::vector<double> folded(y.size());
    REQUIRE(stage.folded.forward(x, h, w, folded, ws).is_ok());
    nn::activate(nn::Activation::relu, vdt::Span<double>(folded));
    CHECK(scaled_err(folded, y) <= 1e-12);
    x = y;
    h = ho;
    w = wo;
  };
  unfolded(std::get<0>(m->stages));
  unfolded(std::get<1>(m->stages));
  unfolded(std::get<2>(m->stages));
  CHECK(scaled_err(x, c->get<double>("stage2")) <= 1e-12);

  // Float against double on the same (double) weights and grid, rounded to float once: three
  // stages of sums of <= 288 products and a Linear of 24, each a few float ulp (6e-8) times the
  // depth's square root in the worst case: 1e-5 of the largest token value.
  using Bff = bev::BfcConv<ConvCase<float>>;
  auto mf = std::make_unique<Bff>();
  REQUIRE(c->bind(*mf, true).is_ok());
  const auto gridf = c->get<float>("grid");
  std::vector<float> memf(Bff::workspace_size()), outf(Bff::output_size);
  std::vector<double> outd(Bfc::output_size);
  vdt::Workspace<float> wsf{vdt::Span<float>(memf)};
  REQUIRE(mf->forward(gridf, outf, wsf).is_ok());
  REQUIRE(m->forward(grid, outd, ws).is_ok());
  const double err = scaled_err(outf, outd);
  MESSAGE("BfcConv float vs double: " << err);
  CHECK(err <= 1e-5);
}

TEST_CASE_TEMPLATE("DepthNet: LSS CamEncode's 1x1 depthnet, softmax over D, context features match torch", S, float,
                   double) {
  using Net = Depth<S>;
  const auto c = Case::open("depth_net", sizeof(S) == 4);
  auto m = std::make_unique<Net>();
  REQUIRE(c->bind(*m).is_ok());
  const auto x = c->get<S>("x");
  std::vector<S> depth(static_cast<std::size_t>(kCameras * 41 * kFh * kFw)), feat(static_cast<std::size_t>(kCameras * 64 * kFh * kFw));
  check_exact_workspace<S>(Net::workspace_size(kFh, kFw),
                           [&](vdt::Workspace<S>& ws) { return m->forward(x, kCameras, kFh, kFw, depth, feat, ws); });
  // Depth: softmax of sums of 512 products, values in (0, 1]: the same 1e-5 / 1e-12 of the largest.
  const double e_depth = scaled_err(depth, c->get<S>("depth")), e_feat = scaled_err(feat, c->get<S>("features"));
  MESSAGE("DepthNet " << (sizeof(S) == 4 ? "f32" : "f64") << ": depth " << e_depth << ", features " << e_feat);
  CHECK(e_depth <= tolerance<S>());
  CHECK(e_feat <= tolerance<S>());
  // Each pixel's depth is a distribution.
  for (std::size_t p = 0; p < static_cast<std::size_t>(kFh * kFw); ++p) {
    double sum = 0;
    for (std::size_t d = 0; d < 41; ++d) sum += static_cast<double>(depth[d * kFh * kFw + p]);
    CHECK(std::fabs(sum - 1) <= (sizeof(S) == 4 ? 1e-5 : 1e-12));  // 41 terms of <= 1, each within an ulp
  }
}

TEST_CASE("bad input is named: grid size, a non-finite cell, a negative running_var, DepthNet extents") {
  using Pool = bev::BfcPool<PoolCase<float>>;
  auto pool = std::make_unique<Pool>();
  std::vector<float> memory(Pool::workspace_size()), out(Pool::output_size), grid(Pool::grid_size, 1.0f);
  vdt::Workspace<float> ws{vdt::Span<float>(memory)};
  REQUIRE(pool->forward(grid, out, ws).is_ok());

  const std::vector<float> small(Pool::grid_size - 1);
  vdt::Status s = pool->forward(small, out, ws);
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(s.message()) ==
        "BfcPool: the BEV grid has 39855 elements, the configuration's (C, X, Y) = (16, 47, 53) needs 39856");
  CHECK(pool->forward(grid, vdt::Span<float>(out.data(), out.size() - 1), ws).code() == vdt::Errc::shape_mismatch);

  // A NaN at channel 5, cell (x 31, y 7): (5 * 47 + 31) * 53 + 7.
  grid[(5 * 47 + 31) * 53 + 7] = std::numeric_limits<float>::quiet_NaN();
  s = pool->forward(grid, out, ws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(std::string(s.message()) == "BfcPool: the BEV grid holds nan at channel 5, cell (x 31, y 7)");
  grid[(5 * 47 + 31) * 53 + 7] = 1.0f;
  grid[(15 * 47 + 46) * 53 + 52] = std::numeric_limits<float>::infinity();  // the last cell
  s = pool->forward(grid, out, ws);
  CHECK(std::string(s.message()) == "BfcPool: the BEV grid holds inf at channel 15, cell (x 46, y 52)");

  using Conv = bev::BfcConv<ConvCase<float>>;
  auto conv = std::make_unique<Conv>();
  std::vector<float> cmem(Conv::workspace_size()), cout(Conv::output_size), cgrid(Conv::grid_size, 0.5f);
  vdt::Workspace<float> cws{vdt::Span<float>(cmem)};
  REQUIRE(conv->fold().is_ok());
  REQUIRE(conv->forward(cgrid, cout, cws).is_ok());
  cgrid[(3 * 40 + 0) * 36 + 35] = -std::numeric_limits<float>::quiet_NaN();
  s = conv->forward(cgrid, cout, cws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(std::string(s.message()) == "BfcConv: the BEV grid holds nan at channel 3, cell (x 0, y 35)");
  const std::vector<float> ten(10);
  CHECK(conv->forward(ten, cout, cws).code() == vdt::Errc::shape_mismatch);

  // A checkpoint whose layers.1.bn.running_var[4] is negative: refused when bound, by name.
  const auto c = Case::open("conv_stack", true);
  std::vector<std::uint8_t> bytes(c->file.data(), c->file.data() + c->file.size());
  vdt::io::SafetensorsArchive<64> st;
  REQUIRE(st.open(bytes.data(), bytes.size()).is_ok());
  const vdt::io::TensorInfo* var = st.archive().find("m.layers.1.bn.running_var");
  REQUIRE(var != nullptr);
  const float bad = -0.25f;
  std::memcpy(bytes.data() + (reinterpret_cast<const std::uint8_t*>(var->data) - bytes.data()) + 4 * sizeof(float), &bad,
              sizeof bad);
  vdt::io::BindReport<> r;
  s = vdt::io::bind(*conv, st.archive(), "m.", r);
  CHECK(s.code() == vdt::Errc::invalid_argument);
  CHECK(std::string(s.message()) == "BfcConv layers.1: bn.running_var[4] = -0.25 is not a variance (finite, >= 0)");
  // Written directly, fold() says the same.
  auto direct = std::make_unique<Conv>();
  std::get<0>(direct->stages).bn.running_var[2] = -1.0f;
  CHECK(std::string(direct->fold().message()) == "BfcConv layers.0: bn.running_var[2] = -1 is not a variance (finite, >= 0)");

  using Net = Depth<float>;
  auto net = std::make_unique<Net>();
  std::vector<float> nmem(Net::workspace_size(kFh, kFw)), x(static_cast<std::size_t>(kCameras * 512 * kFh * kFw));
  std::vector<float> depth(static_cast<std::size_t>(kCameras * 41 * kFh * kFw)), feat(static_cast<std::size_t>(kCameras * 64 * kFh * kFw));
  vdt::Workspace<float> nws{vdt::Span<float>(nmem)};
  REQUIRE(net->forward(x, kCameras, kFh, kFw, depth, feat, nws).is_ok());
  s = net->forward(x, kCameras, kFh, kFw, vdt::Span<float>(depth.data(), depth.size() - 1), feat, nws);
  CHECK(std::string(s.message()) == "DepthNet depth has 14431 elements, expected (N, D, fH, fW) = (2, 41, 8, 22)");
  CHECK(net->forward(x, 3, kFh, kFw, depth, feat, nws).code() == vdt::Errc::shape_mismatch);
  CHECK(net->forward(x, 0, kFh, kFw, depth, feat, nws).code() == vdt::Errc::invalid_argument);
  x[512 * kFh * kFw + 3] = std::numeric_limits<float>::quiet_NaN();  // camera 1 -> NaN logits in camera 1
  s = net->forward(x, kCameras, kFh, kFw, depth, feat, nws);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(std::string(s.message()).rfind("DepthNet camera 1: ", 0) == 0);
}
