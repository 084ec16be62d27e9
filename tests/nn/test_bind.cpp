// io::bind on nn modules: every problem reported together and nothing bound when there is one;
// conversions only when asked, each named; Borrowed views refused when they cannot be views;
// pre-packed files bound in place (mapped), giving bit-identical outputs to plain files; the size
// of a Borrowed block.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "bind_support.hpp"
#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/nn/dit.hpp"

// Everything below in a namespace of its own: test_bind_modules.cpp compiles this file with its
// siblings as one translation unit.
namespace nn_bind_test {

namespace {

namespace nn = vdt::nn;
using vdt::Errc;
using vdt::io::BindProblemKind;
using vdt::io::DType;

std::string describe(const vdt::io::BindReport<>& r) {
  char text[2048];
  const std::size_t n = r.describe(text, sizeof text);
  return std::string(text, n < sizeof text ? n : sizeof text);
}

// Every weight of an Owned module is zero (as constructed), or every view of a Borrowed one null.
template <class Module>
bool untouched(Module& m) {
  bool clean = true;
  const auto f = [&](std::string_view, auto slot, nn::WeightShape shape) -> vdt::Status {
    using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
    if constexpr (Traits::borrowed) {
      clean = clean && *slot.data == nullptr;
      for (int b = 0; b < Traits::blocks(slot); ++b) clean = clean && *slot.panels[static_cast<std::size_t>(b)] == nullptr;
    } else {
      const typename Traits::type* p = slot;
      for (std::uint64_t i = 0; i < shape.numel(); ++i) clean = clean && p[i] == 0;
    }
    return vdt::Status{};
  };
  REQUIRE(m.visit_weights(f).is_ok());
  return clean;
}

vdt::io::TensorInfo& tensor(vdt_test::WeightArchive& a, const std::string& name) {
  for (vdt::io::TensorInfo& t : a.tensors()) {
    if (t.name == name) return t;
  }
  FAIL("no tensor " << name);
  return a.tensors()[0];
}

using Small = nn::CrossDiTBlock<float, 16, 2, 32>;
using SmallBorrowed = nn::CrossDiTBlock<float, 16, 2, 32, nn::Borrowed>;

}  // namespace

TEST_CASE("bind reports every missing, unexpected, mis-shaped, mis-typed, non-finite and invalid tensor at once") {
  auto owned = std::make_unique<Small>();
  auto borrowed = std::make_unique<SmallBorrowed>();
  vdt_test::WeightArchive a;
  a.add(*owned, "b.");
  a.add_tensor<float>("other.x", nn::shape_of(3));  // not under the prefix: not this module's business
  std::vector<float> keep(1);
  tensor(a, "b.attn.qkv.bias").name = "b.attn.qkv.bias_";  // missing, and an unexpected one
  vdt::io::TensorInfo& proj_bias = tensor(a, "b.attn.proj.bias");
  proj_bias.rank = 2;
  proj_bias.shape[0] = proj_bias.shape[1] = 4;  // 16 values, shaped [4, 4]
  tensor(a, "b.cross_attn.in_proj_bias").nbytes -= 4;  // fails validate()
  tensor(a, "b.mlp.fc1.bias").dtype = DType::i32;
  vdt::io::TensorInfo& fc2_bias = tensor(a, "b.mlp.fc2.bias");
  const float inf = std::numeric_limits<float>::infinity();
  std::memcpy(const_cast<void*>(fc2_bias.data), &inf, sizeof inf);  // element 0

  const std::string want =
      "missing 'b.attn.qkv.bias'\n"
      "wrong shape 'b.attn.proj.bias': expected [16], got [4, 4]\n"
      "invalid tensor 'b.cross_attn.in_proj_bias': tensor 'b.cross_attn.in_proj_bias' has 188 bytes, its shape and "
      "dtype need 192\n"
      "wrong dtype 'b.mlp.fc1.bias': expected F32, got I32\n"
      "not finite 'b.mlp.fc2.bias': non-finite value at flat index 0\n"
      "unexpected 'b.attn.qkv.bias_': not a weight of this module\n";
  vdt::io::BindReport<> report;
  const vdt::Status so = vdt::io::bind(*owned, a.archive(), "b.", report);
  CHECK(so.code() == Errc::invalid_argument);  // the first problem's: a missing tensor
  CHECK(std::string(so.message()) == "binding 'b.': 6 problems, first: missing 'b.attn.qkv.bias'");
  REQUIRE(report.count() == 6);
  CHECK(report[1].kind == BindProblemKind::wrong_shape);
  CHECK(describe(report) == want);
  CHECK(untouched(*owned));  // nothing copied

  const vdt::Status sb = vdt::io::bind(*borrowed, a.archive(), "b.", report);
  CHECK(report.count() == 6);
  CHECK(describe(report) == want);
  CHECK_FALSE(sb.is_ok());
  CHECK(untouched(*borrowed));  // nothing pointed at

  // Repaired one by one, the count falls; repaired fully, both bind.
  tensor(a, "b.attn.qkv.bias_").name = "b.attn.qkv.bias";
  CHECK(vdt::io::bind(*owned, a.archive(), "b.", report).code() == Errc::shape_mismatch);
  CHECK(report.count() == 4);
  proj_bias.rank = 1;
  proj_bias.shape[0] = 16;
  tensor(a, "b.cross_attn.in_proj_bias").nbytes += 4;
  tensor(a, "b.mlp.fc1.bias").dtype = DType::f32;
  CHECK(vdt::io::bind(*owned, a.archive(), "b.", report).code() == Errc::not_finite);
  CHECK(report.count() == 1);
  // The non-finite check can be turned off (finite values are the default contract).
  vdt::io::BindOptions no_finite_check;
  no_finite_check.check_finite = false;
  REQUIRE(vdt::io::bind(*owned, a.archive(), "b.", report, no_finite_check).is_ok());
  CHECK(std::isinf(owned->mlp.fc2.bias[0]));
  const float one = 1;
  std::memcpy(const_cast<void*>(fc2_bias.data), &one, sizeof one);
  REQUIRE(vdt::io::bind(*owned, a.archive(), "b.", report).is_ok());
  REQUIRE(vdt::io::bind(*borrowed, a.archive(), "b.", report).is_ok());
  CHECK(borrowed->mlp.fc2.bias.data() == fc2_bias.data);
  CHECK(owned->mlp.fc2.bias[0] == 1.0f);
  CHECK(describe(report).empty());
}

TEST_CASE("dtypes convert only when BindOptions asks, and the report names every converted tensor") {
  nn::Mlp<double, 4, 8, 4> source;
  vdt_test::WeightArchive a;
  a.add(source, "mlp.");  // F64 tensors
  nn::Mlp<float, 4, 8, 4> m;
  vdt::io::BindReport<> report;
  const vdt::Status strict = vdt::io::bind(m, a.archive(), "mlp.", report);
  CHECK(strict.code() == Errc::invalid_argument);
  CHECK(std::string(strict.message()) ==
        "binding 'mlp.': 4 problems, first: wrong dtype 'mlp.fc1.weight': expected F32, got F64");
  CHECK(report.conversions() == 0);
  CHECK(untouched(m));

  vdt::io::BindOptions convert;
  convert.convert_dtypes = true;
  REQUIRE(vdt::io::bind(m, a.archive(), "mlp.", report, convert).is_ok());
  REQUIRE(report.conversions() == 4);
  CHECK(report.conversion(2).tensor->name == "mlp.fc2.weight");
  CHECK(report.conversion(2).to == DType::f32);
  CHECK(describe(report) ==
        "converted 'mlp.fc1.weight': F64 to F32\nconverted 'mlp.fc1.bias': F64 to F32\n"
        "converted 'mlp.fc2.weight': F64 to F32\nconverted 'mlp.fc2.bias': F64 to F32\n");
  CHECK(vdt_test::check_bound(m, a, "mlp.", 0) == 4);
  CHECK(m.fc1.packed.ready());  // rebuilt from the converted weights
  // Panels exist where the build keeps packed copies and fc1's 8 outputs fill one (SSE: width 8;
  // AVX-512's width 32 leaves them all to the tail rows).
  CHECK((m.fc1.packed.panels_or_null() != nullptr) == (decltype(m.fc1.packed)::panels > 0));

  // A Borrowed module never converts: a view has the file's dtype.
  nn::Mlp<float, 4, 8, 4, nn::Borrowed> view;
  CHECK(vdt::io::bind(view, a.archive(), "mlp.", report, convert).code() == Errc::invalid_argument);
  CHECK(report.count() == 4);
  CHECK(report[0].kind == BindProblemKind::wrong_dtype);
  CHECK(untouched(view));

  // A value the conversion cannot represent is a problem found before anything is copied.
  nn::Mlp<float, 4, 8, 4> fresh;
  const double huge = 1e300;
  std::memcpy(const_cast<void*>(tensor(a, "mlp.fc2.bias").data), &huge, sizeof huge);
  const vdt::Status lost = vdt::io::bind(fresh, a.archive(), "mlp.", report, convert);
  CHECK(lost.code() == Errc::out_of_range);
  CHECK(std::string(lost.message()) == "binding 'mlp.': 1 problem: not convertible 'mlp.fc2.bias': element 0 does not fit F32");
  CHECK(untouched(fresh));

  // allow_half_to_float: F16 and BF16 into float, exactly, and nothing else.
  const std::uint16_t halves[4] = {0x3C00, 0xC000, 0x3800, 0x0000};  // 1, -2, 0.5, 0
  const std::uint16_t bhalves[4] = {0x3F80, 0x4040, 0xBF00, 0x0000};  // 1, 3, -0.5, 0
  vdt::io::TensorInfo t[2];
  t[0].name = "ln.weight";
  t[0].dtype = DType::f16;
  t[1].name = "ln.bias";
  t[1].dtype = DType::bf16;
  for (auto& x : t) {
    x.rank = 1;
    x.shape[0] = 4;
    x.nbytes = 8;
  }
  t[0].data = halves;
  t[1].data = bhalves;
  nn::LayerNorm<float, 4> ln;
  CHECK(vdt::io::bind(ln, vdt::io::Archive{t, 2}, "ln.", report).code() == Errc::invalid_argument);
  CHECK(report.count() == 2);
  vdt::io::BindOptions half;
  half.allow_half_to_float = true;
  REQUIRE(vdt::io::bind(ln, vdt::io::Archive{t, 2}, "ln.", report, half).is_ok());
  CHECK(report.conversions() == 2);
  CHECK(ln.weight[1] == -2.0f);
  CHECK(ln.bias[1] == 3.0f);
  nn::Mlp<float, 4, 8, 4> again;
  CHECK(vdt::io::bind(again, a.archive(), "mlp.", report, half).code() == Errc::invalid_argument);  // F64: no
}

TEST_CASE("a Borrowed module refuses data it cannot view: dtype, byte order, memory order, alignment") {
  nn::Linear<float, 8, 16> proto;
  vdt_test::WeightArchive a;
  a.add(proto, "lin.");
  vdt::io::TensorInfo& w = tensor(a, "lin.weight");
  vdt::io::TensorInfo& b = tensor(a, "lin.bias");
  // The bias one byte past an aligned address (the buffer has 16 spare bytes).
  std::vector<unsigned char> shifted(b.nbytes + 8);
  unsigned char* odd = shifted.data() + 1;
  std::memcpy(odd, b.data, b.nbytes);
  const void* bias_data = b.data;
  b.data = odd;
  w.byte_order = vdt::io::ByteOrder::big;
  nn::Linear<float, 8, 16, true, nn::Borrowed> view;
  vdt::io::BindReport<> report;
  vdt::Status st = vdt::io::bind(view, a.archive(), "lin.", report);
  CHECK(st.code() == Errc::unsupported);
  REQUIRE(report.count() == 2);
  CHECK(report[0].kind == BindProblemKind::wrong_byte_order);
  CHECK(report[1].kind == BindProblemKind::misaligned);
  CHECK(describe(report).find("wrong byte order 'lin.weight': a borrowed view needs the host's byte order, the data is "
                              "big-endian (4-byte elements)\nmisaligned 'lin.bias': a borrowed F32 view needs 4-byte "
                              "alignment, the data is at address ") == 0);
  CHECK(untouched(view));
  w.byte_order = vdt::io::ByteOrder::little;
  w.memory_order = vdt::io::MemoryOrder::fortran;
  st = vdt::io::bind(view, a.archive(), "lin.", report);
  CHECK(report.count() == 2);
  CHECK(report[0].kind == BindProblemKind::wrong_memory_order);
  CHECK(describe(report).find("wrong memory order 'lin.weight': a borrowed view or a pre-packed tensor needs C order, "
                              "the data is in Fortran order\n") == 0);
  CHECK(untouched(view));
  // An Owned module copies all of these (the copy converts byte and memory order, memcpy needs no
  // alignment).
  nn::Linear<float, 8, 16> owned;
  REQUIRE(vdt::io::bind(owned, a.archive(), "lin.", report).is_ok());
  CHECK(owned.weight[1] == static_cast<float>(vdt_test::weight_value(a.seed_of("lin.weight"), 16)));  // transposed
  // Pre-packed panels are C-order bytes for Owned modules too.
  vdt_test::WeightArchive packed(nn::panel_width<float>);
  packed.add(proto, "lin.");
  tensor(packed, "lin.weight").memory_order = vdt::io::MemoryOrder::fortran;
  nn::Linear<float, 8, 16> from_packed;
  CHECK(vdt::io::bind(from_packed, packed.archive(), "lin.", report).code() == Errc::unsupported);
  CHECK(report[0].kind == BindProblemKind::wrong_memory_order);
  tensor(packed, "lin.weight").memory_order = vdt::io::MemoryOrder::c;
  REQUIRE(vdt::io::bind(from_packed, packed.archive(), "lin.", report).is_ok());
  CHECK(vdt_test::check_bound(from_packed, packed, "lin.", nn::panel_width<float>) == 2);
  w.memory_order = vdt::io::MemoryOrder::c;
  b.data = bias_data;
  REQUIRE(vdt::io::bind(view, a.archive(), "lin.", report).is_ok());
  CHECK(view.weight.data() == w.data);
  CHECK(view.bias.data() == bias_data);
  CHECK(view.packed.panels_or_null() == nullptr);  // torch's layout: no panels to borrow
}

namespace {

// The forward of a CrossDiTBlock (or a DiTBlock when context is empty) on the case's inputs.
template <class S, class Block>
std::vector<S> run_block(const Block& m, const vdt::io::Archive& inputs, bool cross) {
  const auto get = [&](const char* name) {
    const vdt::io::TensorInfo* t = inputs.find(name);
    REQUIRE(t != nullptr);
    std::vector<S> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  };
  std::vector<S> x = get("x");
  const std::vector<S> c = get("c");
  const std::size_t rows = x.size() / 128;
  std::vector<S> memory(1 << 20);
  nn::Workspace<S> ws{vdt::Span<S>(memory)};
  if constexpr (std::is_same_v<Block, nn::CrossDiTBlock<S, 128, 8, 512, typename Block::storage>>) {
    REQUIRE(cross);
    const std::vector<S> ctx = get("context");
    std::vector<S> kv(m.kv_cache_size(ctx.size() / 128));
    nn::KvCache<S> cache{vdt::Span<S>(kv), 0};
    REQUIRE(m.precompute(ctx, ctx.size() / 128, cache, ws).is_ok());
    REQUIRE(m.forward(vdt::Span<S>(x), rows, c, cache, ws).is_ok());
  } else {
    REQUIRE(!cross);
    REQUIRE(m.forward(vdt::Span<S>(x), rows, c, ws).is_ok());
  }
  return x;
}

struct MappedCase {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<64> st;
  explicit MappedCase(const std::string& name) {
    const std::string path = std::string(VDT_GENERATED_DIR) + "/nn/" + name + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: nn.generate_reference writes " << path);
    file = std::move(*f);
    CHECK(file.mapped() == (VDT_IO_POSIX != 0));
    const vdt::Status s = st.open(file.data(), file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
  }
  bool holds(const void* p) const {
    const auto* u = static_cast<const unsigned char*>(p);
    return u >= file.data() && u < file.data() + file.size();
  }
};

template <class S>
double scaled_err(const std::vector<S>& got, const vdt::io::Archive& inputs) {
  const vdt::io::TensorInfo* t = inputs.find("y");
  REQUIRE(t != nullptr);
  std::vector<double> want(static_cast<std::size_t>(t->numel()));
  REQUIRE(t->copy_to(want.data(), t->numel()).is_ok());
  REQUIRE(want.size() == got.size());
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::max(err, std::fabs(static_cast<double>(got[i]) - want[i]));
    scale = std::max(scale, std::fabs(want[i]));
  }
  return err / scale;
}

// Plain and pre-packed files of one case, Owned and Borrowed: the same panels through the same
// kernel give the same bits; borrowed views point into the mapped file.
template <class S, template <class, int, int, int, class> class Block>
void check_packed_case(const char* name, bool cross) {
  using Owned = Block<S, 128, 8, 512, nn::Owned>;
  using Borrowed = Block<S, 128, 8, 512, nn::Borrowed>;
  const char* tag = sizeof(S) == 4 ? ".f32" : ".f64";
  constexpr int nr = nn::panel_width<S>;
  const MappedCase plain(std::string(name) + tag);
  const MappedCase packed(std::string(name) + ".packed" + std::to_string(nr) + tag);
  REQUIRE(packed.st.archive().panel_width == nr);
  CHECK(plain.st.archive().panel_width == 0);
  auto from_plain = std::make_unique<Owned>();
  auto from_packed = std::make_unique<Owned>();
  auto view_plain = std::make_unique<Borrowed>();
  auto view_packed = std::make_unique<Borrowed>();
  vdt::io::BindReport<> report;
  REQUIRE(vdt::io::bind(*from_plain, plain.st.archive(), "m.", report).is_ok());
  REQUIRE(vdt::io::bind(*from_packed, packed.st.archive(), "m.", report).is_ok());
  REQUIRE(vdt::io::bind(*view_plain, plain.st.archive(), "m.", report).is_ok());
  const vdt::Status vp = vdt::io::bind(*view_packed, packed.st.archive(), "m.", report);
  REQUIRE_MESSAGE(vp.is_ok(), vp.message());
  // Owned recovers torch's layout from the panels.
  CHECK(from_packed->attn.in_proj_weight.v == from_plain->attn.in_proj_weight.v);
  CHECK(from_packed->mlp.fc2.weight.v == from_plain->mlp.fc2.weight.v);
  CHECK(from_packed->adaLN_modulation.weight.v == from_plain->adaLN_modulation.weight.v);
  // Borrowed points into the mapped file, panels included (one copy of the weights).
  CHECK(packed.holds(view_packed->attn.in_proj_weight.data()));
  CHECK(view_packed->attn.packed[2].panels_or_null() == view_packed->attn.in_proj_weight.data() + 2 * 128 * 128);
  CHECK(view_packed->mlp.fc1.packed.panels_or_null() == view_packed->mlp.fc1.weight.data());
  CHECK(view_plain->mlp.fc1.packed.panels_or_null() == nullptr);
  CHECK(plain.holds(view_plain->mlp.fc1.weight.data()));

  const vdt::io::Archive& in = plain.st.archive();
  const auto y_plain = run_block<S>(*from_plain, in, cross);
  const auto y_packed = run_block<S>(*from_packed, in, cross);
  const auto y_view = run_block<S>(*view_packed, in, cross);
  const auto y_view_plain = run_block<S>(*view_plain, in, cross);
  CHECK(y_packed == y_plain);  // the same W, the same panels built from it
#if VDT_NN_PACKED_WEIGHTS
  CHECK(y_view == y_plain);  // the file's panels are the ones Owned builds: bit for bit
#endif
  // Against torch, at the parity suite's tolerance (tests/nn/test_nn.cpp).
  const double tol = sizeof(S) == 4 ? 1e-5 : 1e-12;
  CHECK(scaled_err(y_view, in) <= tol);
  CHECK(scaled_err(y_view_plain, in) <= tol);

  // A file packed for another panel width is refused, naming both widths.
  const int other = nr == 8 ? 16 : 8;
  const MappedCase wrong(std::string(name) + ".packed" + std::to_string(other) + tag);
  auto fresh = std::make_unique<Borrowed>();
  const vdt::Status st = vdt::io::bind(*fresh, wrong.st.archive(), "m.", report);
  CHECK(st.code() == Errc::unsupported);
  CHECK(std::string(st.message()).find("the archive is packed with panel width " + std::to_string(other) +
                                       ", this build's kernels use " + std::to_string(nr)) != std::string::npos);
  CHECK(untouched(*fresh));
  auto fresh_owned = std::make_unique<Owned>();
  CHECK(vdt::io::bind(*fresh_owned, wrong.st.archive(), "m.", report).code() == Errc::unsupported);
}

template <class S, int D, int H, int M, class St>
using Cross = nn::CrossDiTBlock<S, D, H, M, St>;
template <class S, int D, int H, int M, class St>
using Self = nn::DiTBlock<S, D, H, M, St>;

}  // namespace

TEST_CASE("pre-packed files bind in place (Borrowed, mapped) or unpacked (Owned), bit-identical to plain files") {
  check_packed_case<float, Cross>("cross_dit_block", true);
  check_packed_case<double, Cross>("cross_dit_block", true);
  check_packed_case<float, Self>("dit_block", false);
  check_packed_case<double, Self>("dit_block", false);
}

TEST_CASE("a Borrowed block holds views, not weight arrays") {
  using B = nn::CrossDiTBlock<float, 128, 8, 512, nn::Borrowed>;
  using O = nn::CrossDiTBlock<float, 128, 8, 512>;
  std::size_t weights = 0;
  auto o = std::make_unique<O>();
  REQUIRE(o->visit_weights([&](std::string_view, float* p, nn::WeightShape s) {
               weights += static_cast<std::size_t>(s.numel()) * sizeof *p;
               return vdt::Status{};
             }).is_ok());
  CHECK(weights == 4 * (2 * (4 * 128 * 128 + 4 * 128) + 2 * 128 * 512 + 512 + 128 + 9 * 128 * 128 + 9 * 128));
  // 25 pointers (each weight, bias and panel block) and the norms' eps: no array of any extent.
  static_assert(sizeof(B) <= 64 * sizeof(void*), "a Borrowed CrossDiTBlock holds only views");
  CHECK(sizeof(B) * 1000 < weights);
  CHECK(sizeof(O) >= weights);
}

}  // namespace nn_bind_test
