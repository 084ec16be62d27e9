// io: shapes whose sizes would overflow, built in memory: .npy headers past the element limit or
// with a zero extent next to a huge one, hand-built TensorInfo views, and binding them.
#include <array>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/core/checks.hpp"
#include "vdt/io.hpp"

namespace {

using vdt::io::DType;

constexpr std::uint64_t p2(int e) { return std::uint64_t{1} << e; }
constexpr std::uint64_t kU64Max = std::numeric_limits<std::uint64_t>::max();

// A version 1.0 .npy file: the dict text padded to numpy's 64-byte boundary, then `data_bytes`
// zero bytes of array data.
std::vector<unsigned char> npy_file(const std::string& descr, const std::string& shape, std::size_t data_bytes) {
  std::string text = "{'descr': '" + descr + "', 'fortran_order': False, 'shape': " + shape + ", }";
  while ((10 + text.size() + 1) % 64 != 0) text += ' ';
  text += '\n';
  std::string file = "\x93NUMPY";
  file += '\x01';
  file += '\x00';
  file += static_cast<char>(text.size() & 0xFF);
  file += static_cast<char>(text.size() >> 8);
  file += text;
  file.append(data_bytes, '\0');
  return std::vector<unsigned char>(file.begin(), file.end());
}

vdt::Expected<vdt::io::TensorInfo> parse(const std::vector<unsigned char>& file) {
  return vdt::io::parse_npy(file.data(), file.size());
}

bool contains(const vdt::Status& s, const std::string& text) {
  return std::string(s.message()).find(text) != std::string::npos;
}

vdt::io::TensorInfo view(std::string_view name, DType dtype, std::initializer_list<std::uint64_t> shape,
                         const void* data, std::uint64_t nbytes) {
  vdt::io::TensorInfo t;
  t.name = name;
  t.dtype = dtype;
  for (const std::uint64_t d : shape) t.shape[t.rank++] = d;
  t.data = data;
  t.nbytes = nbytes;
  return t;
}

struct Module {
  float w[4][3];
  float b[4];
  template <class F>
  vdt::Status visit_weights(F&& f) noexcept {
    VDT_TRY(f("w", &w[0][0], vdt::nn::shape_of(4, 3)));
    return f("b", &b[0], vdt::nn::shape_of(4));
  }
};

}  // namespace

TEST_CASE("the in-memory .npy builder makes files numpy's rules accept") {
  const auto f = npy_file("<f4", "(2, 3)", 24);
  auto t = parse(f);
  REQUIRE_MESSAGE(t.has_value(), t.status().message());
  CHECK(t->rank == 2);
  CHECK(t->numel() == 6);
  CHECK(t->nbytes == 24);
}

TEST_CASE(".npy shapes with a zero extent next to a huge one: (2^61, 0) refused, (2^57, 0) empty") {
  {
    auto t = parse(npy_file("<f4", "(2305843009213693952, 0)", 0));
    REQUIRE_FALSE(t.has_value());
    CHECK(t.status().code() == vdt::Errc::capacity_exceeded);
    CHECK(contains(t.status(), "npy: shape: extent 2305843009213693952 at dimension 0"));
  }
  {
    auto t = parse(npy_file("<f4", "(0, 2305843009213693952)", 0));
    REQUIRE_FALSE(t.has_value());
    CHECK(contains(t.status(), "at dimension 1"));
  }
  {
    auto t = parse(npy_file("<f8", "(18446744073709551615, 0, 3)", 0));
    REQUIRE_FALSE(t.has_value());
    CHECK(t.status().code() == vdt::Errc::capacity_exceeded);
  }
  // (2^57, 0) is within the element limit: a valid empty array, whose row count then cannot pass
  // as a [rows x 128] view of its zero elements (2^57 x 128 = 2^64 would wrap to 0).
  auto t = parse(npy_file("<f4", "(144115188075855872, 0)", 0));
  REQUIRE_MESSAGE(t.has_value(), t.status().message());
  CHECK(t->numel() == 0);
  CHECK(t->nbytes == 0);
  CHECK(t->validate().is_ok());
  float none[1] = {};
  CHECK(t->copy_to(none, 0).is_ok());
  const vdt::Status rows = vdt::check_extents(static_cast<std::size_t>(t->numel()),
                                              static_cast<std::size_t>(t->shape[0]), 128, "--context");
  CHECK(rows.code() == vdt::Errc::capacity_exceeded);
}

TEST_CASE(".npy shapes whose product or byte size would wrap are refused") {
  for (const char* shape : {"(4294967296, 4294967296)", "(4294967296, 4294967296, 0)", "(65536, 65536, 65536, 65536)",
                            "(4611686018427387904,)"}) {
    CAPTURE(shape);
    auto t = parse(npy_file("<f8", shape, 0));
    REQUIRE_FALSE(t.has_value());
    CHECK(t.status().code() == vdt::Errc::capacity_exceeded);
  }
  // At the limit the count is exact and the file is simply too short.
  const std::string at = "(" + std::to_string(vdt::max_elements) + ",)";
  for (const char* descr : {"|u1", "<f8"}) {
    CAPTURE(descr);
    auto t = parse(npy_file(descr, at, 16));
    REQUIRE_FALSE(t.has_value());
    CHECK(t.status().code() == vdt::Errc::out_of_range);
    const std::uint64_t need = vdt::max_elements * (descr[1] == 'u' ? 1U : 8U);
    CHECK(contains(t.status(), "the array needs " + std::to_string(need) + " bytes, the file has 16 (truncated)"));
  }
  const std::string past = "(" + std::to_string(vdt::max_elements + 1) + ",)";
  auto t = parse(npy_file("|u1", past, 0));
  REQUIRE_FALSE(t.has_value());
  CHECK(t.status().code() == vdt::Errc::capacity_exceeded);
}

TEST_CASE("TensorInfo::numel and validate never wrap; copy_to and check_finite refuse bad views") {
  const float data[4] = {1, 2, 3, 4};
  float out[4] = {};
  {
    const auto t = view("wraps", DType::f32, {p2(32), p2(32)}, data, 16);
    CHECK(t.numel() == kU64Max);  // not the wrapped 0
    CHECK(t.validate().code() == vdt::Errc::capacity_exceeded);
    CHECK(contains(t.validate(), "tensor 'wraps': extent 4294967296 at dimension 1"));
    CHECK(t.copy_to(out, 0).code() == vdt::Errc::capacity_exceeded);
    CHECK(t.check_finite().code() == vdt::Errc::capacity_exceeded);
  }
  {
    const auto t = view("empty", DType::f32, {p2(61), 0}, nullptr, 0);
    CHECK(t.numel() == kU64Max);
    CHECK(t.validate().code() == vdt::Errc::capacity_exceeded);
    CHECK(t.copy_to(out, 0).code() == vdt::Errc::capacity_exceeded);
  }
  {
    auto t = view("deep", DType::u8, {1, 1, 1, 1, 1, 1, 1, 1}, data, 1);
    CHECK(t.validate().is_ok());
    t.rank = 9;  // past kMaxRank: numel must not read past shape[]
    CHECK(t.numel() == kU64Max);
    CHECK(std::string(t.validate().message()) == "tensor 'deep': rank 9 exceeds 8");
  }
  {
    // nbytes shorter than the shape needs: copy_to would read past the buffer.
    const auto t = view("short", DType::f32, {4}, data, 8);
    CHECK(t.numel() == 4);
    CHECK(t.validate().code() == vdt::Errc::shape_mismatch);
    CHECK(std::string(t.validate().message()) == "tensor 'short' has 8 bytes, its shape and dtype need 16");
    CHECK(t.copy_to(out, 4).code() == vdt::Errc::shape_mismatch);
    CHECK(t.check_finite().code() == vdt::Errc::shape_mismatch);
  }
  {
    const auto t = view("null", DType::f32, {4}, nullptr, 16);
    CHECK(t.validate().code() == vdt::Errc::invalid_argument);
    CHECK(t.copy_to(out, 4).code() == vdt::Errc::invalid_argument);
  }
  const auto ok = view("ok", DType::f32, {2, 2}, data, 16);
  REQUIRE(ok.copy_to(out, 4).is_ok());
  CHECK(out[3] == 4.0f);
  constexpr auto shape = vdt::nn::shape_of(p2(32), p2(32));
  static_assert(shape.numel() == kU64Max, "a declared shape whose count wraps is not 0");
  static_assert(vdt::nn::WeightShape{3, {3, 0, 5, 0}}.numel() == 0, "a zero extent within the limit");
}

TEST_CASE("bind reports tensors with an invalid layout by name and copies nothing") {
  const float w[12] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12}, b[4] = {1, 2, 3, 4};
  Module m{};
  m.b[0] = 42.0f;
  vdt::io::BindReport<> report;
  {
    vdt::io::TensorInfo t[] = {view("enc.w", DType::f32, {4, 3}, w, 8), view("enc.b", DType::f32, {4}, b, 16)};
    const vdt::Status st = vdt::io::bind(m, vdt::io::Archive{t, 2}, "enc.", report);
    CHECK(st.code() == vdt::Errc::shape_mismatch);
    CHECK(std::string(st.message()) ==
          "binding 'enc.': 1 problem: invalid tensor 'enc.w': tensor 'enc.w' has 8 bytes, its shape and dtype need 48");
    REQUIRE(report.count() == 1);
    CHECK(report[0].kind == vdt::io::BindProblemKind::invalid_tensor);
  }
  {
    vdt::io::TensorInfo t[] = {view("enc.w", DType::f32, {p2(61), 0}, nullptr, 0), view("enc.b", DType::f32, {4}, b, 16)};
    const vdt::Status st = vdt::io::bind(m, vdt::io::Archive{t, 2}, "enc.", report);
    CHECK(st.code() == vdt::Errc::capacity_exceeded);
    CHECK(contains(st, "invalid tensor 'enc.w'"));
  }
  {
    // (2^57, 0) is a valid empty tensor: just the wrong shape, with both shapes named.
    vdt::io::TensorInfo t[] = {view("enc.w", DType::f32, {p2(57), 0}, nullptr, 0), view("enc.b", DType::f32, {4}, b, 16)};
    const vdt::Status st = vdt::io::bind(m, vdt::io::Archive{t, 2}, "enc.", report);
    CHECK(st.code() == vdt::Errc::shape_mismatch);
    CHECK(contains(st, "wrong shape 'enc.w': expected [4, 3], got [144115188075855872, 0]"));
  }
  CHECK(m.b[0] == 42.0f);
  vdt::io::TensorInfo good[] = {view("enc.w", DType::f32, {4, 3}, w, 48), view("enc.b", DType::f32, {4}, b, 16)};
  REQUIRE(vdt::io::bind(m, vdt::io::Archive{good, 2}, "enc.", report).is_ok());
  CHECK(m.w[3][2] == 12.0f);
  CHECK(m.b[0] == 1.0f);
}

TEST_CASE("the .npy writer refuses invalid views and npy_size saturates") {
  const float data[4] = {1, 2, 3, 4};
  std::vector<unsigned char> bytes;
  const auto sink = [&](const void* p, std::size_t n) {
    const auto* u = static_cast<const unsigned char*>(p);
    bytes.insert(bytes.end(), u, u + n);
    return true;
  };
  CHECK(vdt::io::write_npy(sink, view("wraps", DType::f32, {p2(32), p2(32)}, data, 0)).code() ==
        vdt::Errc::capacity_exceeded);
  CHECK(vdt::io::write_npy(sink, view("short", DType::f32, {4}, data, 8)).code() == vdt::Errc::shape_mismatch);
  CHECK(bytes.empty());
  CHECK(vdt::io::npy_size(view("huge", DType::f32, {4}, data, kU64Max)) == kU64Max);
  // A valid view round-trips with its exact size.
  const auto t = view("ok", DType::f32, {2, 2}, data, 16);
  REQUIRE(vdt::io::write_npy(sink, t).is_ok());
  CHECK(bytes.size() == vdt::io::npy_size(t));
  auto back = vdt::io::parse_npy(bytes.data(), bytes.size());
  REQUIRE(back.has_value());
  CHECK(back->numel() == 4);
}
