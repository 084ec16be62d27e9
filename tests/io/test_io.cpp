// io: safetensors and .npy against the reference rules and numpy/the Python writer, both ways;
// the malformed-file suite; binding by name and shape; no allocation once a file is in memory.
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/core/random.hpp"
#include "vdt/io.hpp"
#include "tiny_module.hpp"

namespace {

std::vector<unsigned char> slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  REQUIRE_MESSAGE(in.good(), "cannot read " << path);
  return std::vector<unsigned char>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s) {
    if (c == sep) {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  out.push_back(cur);
  return out;
}

std::vector<std::uint64_t> parse_shape(const std::string& s) {
  std::vector<std::uint64_t> out;
  if (s == "-") return out;
  for (const auto& d : split(s, ',')) out.push_back(std::stoull(d));
  return out;
}

std::uint64_t double_bits(double v) {
  std::uint64_t b = 0;
  std::memcpy(&b, &v, sizeof b);
  return b;
}

vdt::io::TensorInfo make(std::string_view name, vdt::io::DType dtype, std::vector<std::uint64_t> shape,
                         const void* data) {
  vdt::io::TensorInfo t;
  t.name = name;
  t.dtype = dtype;
  t.rank = shape.size();
  for (std::size_t i = 0; i < shape.size(); ++i) t.shape[i] = shape[i];
  t.data = data;
  t.nbytes = t.numel() * vdt::io::dtype_size(dtype);
  return t;
}


}  // namespace

TEST_CASE("the writer reproduces the reference writer's published bytes") {
  // huggingface/safetensors tensor.rs tests: test_serialization, test_serialization_forced_alignement
  // and test_empty (with and without metadata).
  const float data[6] = {0, 1, 2, 3, 4, 5};
  unsigned char out[256];
  std::size_t n = 0;
  auto t = make("attn.0", vdt::io::DType::f32, {1, 2, 3}, data);
  REQUIRE(vdt::io::write_safetensors(out, sizeof out, &n, &t, 1).is_ok());
  const std::string h1 = "{\"attn.0\":{\"dtype\":\"F32\",\"shape\":[1,2,3],\"data_offsets\":[0,24]}}";
  REQUIRE(n == 8 + 64 + 24);
  CHECK(out[0] == 64);
  CHECK(std::string(reinterpret_cast<char*>(out) + 8, 64) == h1);
  CHECK(std::memcmp(out + 72, data, 24) == 0);

  auto t2 = make("attn0", vdt::io::DType::f32, {1, 1, 2, 3}, data);
  REQUIRE(vdt::io::write_safetensors(out, sizeof out, &n, &t2, 1).is_ok());
  const std::string h2 = "{\"attn0\":{\"dtype\":\"F32\",\"shape\":[1,1,2,3],\"data_offsets\":[0,24]}}       ";
  CHECK(out[0] == 72);
  CHECK(std::string(reinterpret_cast<char*>(out) + 8, 72) == h2);

  REQUIRE(vdt::io::write_safetensors(out, sizeof out, &n, nullptr, 0).is_ok());
  CHECK(n == 16);
  CHECK(std::string(reinterpret_cast<char*>(out), 16) == std::string("\x08\0\0\0\0\0\0\0{}      ", 16));

  const vdt::io::MetadataEntry meta[] = {{"framework", "pt"}};
  REQUIRE(vdt::io::write_safetensors(out, sizeof out, &n, nullptr, 0, meta, 1).is_ok());
  CHECK(out[0] == 40);
  CHECK(std::string(reinterpret_cast<char*>(out) + 8, 40) == "{\"__metadata__\":{\"framework\":\"pt\"}}     ");
  CHECK(vdt::io::safetensors_size(nullptr, 0, meta, 1) == 48);
}

// The tensors tools/vdt_io.py cpp_written_tensors() expects, built from the same Philox streams.
struct CppWritten {
  float w[12];
  double b[4];
  std::int64_t steps[2] = {-3, std::int64_t{1} << 40};
  std::uint8_t mask[5] = {1, 0, 1, 1, 0};
  std::uint16_t half[4];
  std::uint16_t bhalf[3];
  float scalar = 0.5f;
  std::int8_t i8[2] = {-1, 2};
  std::uint8_t u8[1] = {7};
  std::array<vdt::io::TensorInfo, 10> tensors;

  CppWritten() {
    vdt::PhiloxStream(1).fill_normal(w, 12);
    vdt::PhiloxStream(2).fill_normal(b, 4);
    vdt::PhiloxStream s3(3), s4(4);
    for (auto& h : half) h = static_cast<std::uint16_t>(s3.next_u32() & 0xFFFFU);
    for (auto& h : bhalf) h = static_cast<std::uint16_t>(s4.next_u32() >> 16);
    using vdt::io::DType;
    tensors = {make("encoder.weight", DType::f32, {3, 4}, w),
               make("encoder.bias", DType::f64, {4}, b),
               make("steps", DType::i64, {2}, steps),
               make("mask", DType::bool_, {5}, mask),
               make("half", DType::f16, {2, 2}, half),
               make("bhalf", DType::bf16, {3}, bhalf),
               make("empty", DType::f32, {0, 3}, w),
               make("scalar", DType::f32, {}, &scalar),
               make("n\xc3\xa4me/\xc3\xbc", DType::i8, {2}, i8),
               make("q\"uote", DType::u8, {1}, u8)};
  }
};

TEST_CASE("C++ writes safetensors and .npy that Python reads (checked by io.cpp_to_python)") {
  CppWritten cw;
  const vdt::io::MetadataEntry meta[] = {{"producer", "vdt"}, {"format", "pt"}};
  const std::string dir = VDT_GENERATED_DIR "/io";
  REQUIRE(vdt::io::write_file((dir + "/cpp_written.safetensors").c_str(), [&](vdt::io::FileSink sink) {
            return vdt::io::write_safetensors(sink, cw.tensors.data(), cw.tensors.size(), meta, 2);
          }).is_ok());

  // And it reads back bit-exactly with our own reader.
  const auto bytes = slurp(dir + "/cpp_written.safetensors");
  CHECK(bytes.size() == vdt::io::safetensors_size(cw.tensors.data(), cw.tensors.size(), meta, 2));
  vdt::io::SafetensorsArchive<16> archive;
  REQUIRE(archive.open(bytes.data(), bytes.size()).is_ok());
  for (const auto& t : cw.tensors) {
    const auto* got = archive.archive().find(t.name);
    REQUIRE_MESSAGE(got != nullptr, t.name);
    CHECK(got->dtype == t.dtype);
    CHECK(got->rank == t.rank);
    CHECK(got->nbytes == t.nbytes);
    CHECK(std::memcmp(got->data, t.data, static_cast<std::size_t>(t.nbytes)) == 0);
  }
  char value[16];
  CHECK(archive.file().metadata_value("producer", value, sizeof value));
  CHECK(std::string(value) == "vdt");
  CHECK_FALSE(archive.file().metadata_value("absent", value, sizeof value));

  float w[6];
  vdt::PhiloxStream(5).fill_normal(w, 6);
  std::uint16_t big[4];
  for (int i = 0; i < 4; ++i) {  // -2..1 as big-endian int16
    const auto v = static_cast<std::uint16_t>(static_cast<std::int16_t>(i - 2));
    big[i] = static_cast<std::uint16_t>((v >> 8) | (v << 8));
  }
  float wf[6];  // the same 2x3 matrix in Fortran order
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c) wf[c * 2 + r] = w[r * 3 + c];
  const double scalar = 2.5;
  auto c = make("", vdt::io::DType::f32, {2, 3}, w);
  auto f = make("", vdt::io::DType::f32, {2, 3}, wf);
  f.memory_order = vdt::io::MemoryOrder::fortran;
  auto be = make("", vdt::io::DType::i16, {4}, big);
  be.byte_order = vdt::io::ByteOrder::big;
  auto sc = make("", vdt::io::DType::f64, {}, &scalar);
  const std::pair<const char*, vdt::io::TensorInfo*> npys[] = {
      {"c.npy", &c}, {"fortran.npy", &f}, {"big.npy", &be}, {"scalar.npy", &sc}};
  for (const auto& entry : npys) {
    const std::string path = dir + "/" + entry.first;
    const vdt::io::TensorInfo* t = entry.second;  // (C++17 lambdas cannot capture bindings)
    REQUIRE(vdt::io::write_file(path.c_str(), [&](vdt::io::FileSink sink) {
              return vdt::io::write_npy(sink, *t);
            }).is_ok());
    CHECK(slurp(path).size() == vdt::io::npy_size(*t));
  }
}

TEST_CASE("Python-written safetensors and .npy read back bit-exactly") {
  const std::string dir = VDT_GENERATED_DIR "/io";
  const auto st_bytes = slurp(dir + "/py_written.safetensors");
  vdt::io::SafetensorsArchive<32> archive;
  REQUIRE(archive.open(st_bytes.data(), st_bytes.size()).is_ok());
  char note[64];
  REQUIRE(archive.file().metadata_value("note", note, sizeof note));
  CHECK(std::string(note) == "caf\xc3\xa9 \"quoted\"");

  std::ifstream in(dir + "/expected.txt");
  REQUIRE(in.good());
  int tensors = 0, npys = 0;
  for (std::string line; std::getline(in, line);) {
    const auto f = split(line, '\t');
    REQUIRE(f.size() == 6);
    const std::vector<std::uint64_t> shape = parse_shape(f[3]);
    const auto values = split(f[5], ' ');
    vdt::io::TensorInfo t;
    std::vector<unsigned char> npy_bytes;
    if (f[0] == "tensor") {
      const auto* found = archive.archive().find(f[1]);
      REQUIRE_MESSAGE(found != nullptr, f[1]);
      t = *found;
      CHECK(vdt::io::dtype_name(t.dtype) == f[2]);
      ++tensors;
    } else {
      npy_bytes = slurp(dir + "/" + f[1]);
      auto parsed = vdt::io::parse_npy(npy_bytes.data(), npy_bytes.size());
      REQUIRE_MESSAGE(parsed.has_value(), f[1] << ": " << parsed.status().message());
      t = *parsed;
      CHECK((t.memory_order == vdt::io::MemoryOrder::fortran) == (f[4] == "F"));
      ++npys;
    }
    INFO(f[1]);
    REQUIRE(t.rank == shape.size());
    for (std::size_t d = 0; d < t.rank; ++d) CHECK(t.shape[d] == shape[d]);
    const std::uint64_t n = t.numel();
    if (f[4] == "int") {
      std::vector<std::int64_t> got(n);
      REQUIRE(t.copy_to(got.data(), n).is_ok());
      for (std::uint64_t i = 0; i < n; ++i) CHECK(got[i] == std::stoll(values[i]));
      continue;
    }
    std::vector<double> got(n);
    REQUIRE(t.copy_to(got.data(), n).is_ok());
    if (n == 0) continue;
    REQUIRE(values.size() == n);
    for (std::uint64_t i = 0; i < n; ++i) CHECK(double_bits(got[i]) == std::stoull(values[i], nullptr, 16));
  }
  CHECK(tensors == 17);
  CHECK(npys == 12);
}

TEST_CASE("every file of the malformed suite gets its own specific Status") {
  const std::string dir = VDT_GENERATED_DIR "/io/bad";
  std::ifstream in(dir + "/manifest.tsv");
  REQUIRE(in.good());
  int checked = 0;
  for (std::string line; std::getline(in, line);) {
    const auto f = split(line, '\t');
    REQUIRE(f.size() == 3);
    const auto bytes = slurp(dir + "/" + f[0]);
    vdt::Status st;
    if (f[0].size() > 4 && f[0].substr(f[0].size() - 4) == ".npy") {
      st = vdt::io::parse_npy(bytes.data(), bytes.size()).status();
    } else {
      std::array<vdt::io::TensorInfo, 64> table;
      st = vdt::io::parse_safetensors(bytes.data(), bytes.size(), table.data(), table.size()).status();
    }
    INFO(f[0] << " -> " << vdt::to_string(st.code()) << ": " << st.message());
    CHECK_FALSE(st.is_ok());
    CHECK(vdt::to_string(st.code()) == f[1]);
    CHECK(std::string(st.message()).find(f[2]) != std::string::npos);
    ++checked;
  }
  CHECK(checked >= 30);
}

TEST_CASE("accepted variations: leading whitespace, empty and scalar tensors, zero-length data") {
  std::string header = "  \n{\"x\":{\"dtype\":\"F32\",\"shape\":[],\"data_offsets\":[0,4]},"
                       "\"e\":{\"dtype\":\"I8\",\"shape\":[0],\"data_offsets\":[4,4]}}";
  std::vector<unsigned char> file(8 + header.size() + 4, 0);
  file[0] = static_cast<unsigned char>(header.size());
  std::memcpy(file.data() + 8, header.data(), header.size());
  const float v = -1.5f;
  std::memcpy(file.data() + 8 + header.size(), &v, 4);
  std::array<vdt::io::TensorInfo, 4> table;
  auto f = vdt::io::parse_safetensors(file.data(), file.size(), table.data(), table.size());
  REQUIRE_MESSAGE(f.has_value(), f.status().message());
  REQUIRE(f->archive.count == 2);
  const auto* x = f->archive.find("x");
  REQUIRE(x != nullptr);
  CHECK(x->rank == 0);
  float got = 0;
  CHECK(x->copy_to(&got, 1).is_ok());
  CHECK(got == -1.5f);
  // The scalar sits at offset 8 + header.size(): not 4-aligned, so no zero-copy view.
  const bool aligned = reinterpret_cast<std::uintptr_t>(x->data) % alignof(float) == 0;
  CHECK((x->view<float>() != nullptr) == aligned);
}

using vdt_test::TinyModule;

TEST_CASE("bind checks names, shapes, dtypes and values and reports every problem at once") {
  float w[12], b[4], wt[12], nan_b[4] = {0, NAN, 0, 0};
  std::int64_t steps[2] = {5, 6};
  double bd[4] = {};
  for (int i = 0; i < 12; ++i) w[i] = static_cast<float>(i), wt[i] = 0;
  for (int i = 0; i < 4; ++i) b[i] = static_cast<float>(-i);
  using vdt::io::DType;

  SUBCASE("a complete, correct archive binds and copies") {
    vdt::io::TensorInfo t[] = {make("enc.weight", DType::f32, {4, 3}, w), make("enc.bias", DType::f32, {4}, b),
                               make("enc.steps", DType::i64, {2}, steps), make("dec.weight", DType::f32, {1}, w)};
    TinyModule m{};
    vdt::io::BindReport<> report;
    const auto counts = vdt::testing::count_allocations([&] {
      CHECK(vdt::io::bind(m, vdt::io::Archive{t, 4}, "enc.", report).is_ok());
    });
    CHECK(counts.total() == 0);
    CHECK(report.ok());
    CHECK(m.weight[3][2] == 11.0f);
    CHECK(m.bias[3] == -3.0f);
    CHECK(m.steps[1] == 6);
  }

  SUBCASE("missing, unexpected, wrong shape, wrong dtype and NaN are all reported") {
    vdt::io::TensorInfo t[] = {make("enc.weight", DType::f32, {3, 4}, wt), make("enc.bias", DType::f32, {4}, nan_b),
                               make("enc.extra", DType::f32, {1}, w), make("enc.steps", DType::f64, {2}, bd)};
    TinyModule m{};
    m.bias[0] = 42.0f;
    vdt::io::BindReport<> report;
    const vdt::Status st = vdt::io::bind(m, vdt::io::Archive{t, 4}, "enc.", report);
    CHECK(st.code() == vdt::Errc::shape_mismatch);
    CHECK(std::string(st.message()) ==
          "binding 'enc.': 4 problems, first: wrong shape 'enc.weight': expected [4, 3], got [3, 4]");
    REQUIRE(report.count() == 4);
    char text[512];
    report.describe(text, sizeof text);
    CHECK(std::string(text) ==
          "wrong shape 'enc.weight': expected [4, 3], got [3, 4]\n"
          "not finite 'enc.bias': non-finite value at flat index 1\n"
          "wrong dtype 'enc.steps': expected I64, got F64\n"
          "unexpected 'enc.extra': not a weight of this module\n");
    CHECK(m.bias[0] == 42.0f);  // nothing was copied
  }

  SUBCASE("an empty archive reports every weight missing") {
    TinyModule m{};
    vdt::io::BindReport<2> report;  // smaller than the problem count: the count still counts
    const vdt::Status st = vdt::io::bind(m, vdt::io::Archive{}, "enc.", report);
    CHECK(st.code() == vdt::Errc::invalid_argument);
    CHECK(report.count() == 3);
    CHECK(report.stored() == 2);
    char text[256];
    report.describe(text, sizeof text);
    CHECK(std::string(text) == "missing 'enc.weight'\nmissing 'enc.bias'\n... and 1 more\n");
  }
}

TEST_CASE("parsing a file in memory and binding from it allocate nothing") {
  const auto bytes = slurp(VDT_GENERATED_DIR "/io/py_written.safetensors");
  const auto npy = slurp(VDT_GENERATED_DIR "/io/v1_f_be_f64.npy");
  std::array<vdt::io::TensorInfo, 32> table;
  double out[24];
  const auto counts = vdt::testing::count_allocations([&] {
    auto f = vdt::io::parse_safetensors(bytes.data(), bytes.size(), table.data(), table.size());
    REQUIRE(f.has_value());
    const auto* t = f->archive.find("f32");
    REQUIRE(t != nullptr);
    CHECK(t->copy_to(out, 24).is_ok());
    CHECK(t->check_finite().is_ok());
    auto n = vdt::io::parse_npy(npy.data(), npy.size());  // big-endian, Fortran order
    REQUIRE(n.has_value());
    CHECK(n->copy_to(out, 24).is_ok());
  });
  CHECK(counts.total() == 0);
}

TEST_CASE("copy_to refuses what does not fit, and conversions are exact") {
  const std::int64_t big[2] = {std::int64_t{1} << 40, -5};
  auto t = vdt::io::TensorInfo{};
  t = make("big", vdt::io::DType::i64, {2}, big);
  std::int16_t small[2];
  const vdt::Status st = t.copy_to(small, 2);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()).find("element 0") != std::string::npos);
  float f[3];
  CHECK(t.copy_to(f, 3).code() == vdt::Errc::shape_mismatch);
  // Every binary16 value converts exactly: check all 65536 against a direct formula.
  for (std::uint32_t h = 0; h < 65536; ++h) {
    const float got = vdt::io::f16_to_float(static_cast<std::uint16_t>(h));
    const std::uint32_t e = (h >> 10) & 31, m = h & 1023;
    const double sign = (h & 0x8000) != 0 ? -1.0 : 1.0;
    if (e == 31) {
      CHECK((m == 0 ? std::isinf(got) : std::isnan(got)));
      continue;
    }
    const double want = e == 0 ? sign * std::ldexp(m, -24) : sign * std::ldexp(1024 + m, static_cast<int>(e) - 25);
    if (static_cast<double>(got) != want) FAIL_CHECK("f16 " << h << ": " << got << " != " << want);
  }
}

TEST_CASE("a BOOL byte other than 0 and 1 reads as true, never as 2 or as an invalid bool") {
  // safetensors and .npy store a bool as one byte; numpy reads any non-zero byte as True.
  const unsigned char bytes[4] = {0, 1, 2, 0xFF};
  const auto t = make("mask", vdt::io::DType::bool_, {4}, bytes);
  double d[4];
  REQUIRE(t.copy_to(d, 4).is_ok());
  CHECK(d[0] == 0.0);
  CHECK(d[1] == 1.0);
  CHECK(d[2] == 1.0);
  CHECK(d[3] == 1.0);
  bool b[4];  // through the converting path: a memcpy would leave bools holding 2 and 255
  REQUIRE(t.copy_to(b, 4).is_ok());
  unsigned char raw[4];
  std::memcpy(raw, b, sizeof raw);
  CHECK(raw[0] == 0);
  CHECK(raw[1] == 1);
  CHECK(raw[2] == 1);
  CHECK(raw[3] == 1);
  std::int32_t i[4];
  REQUIRE(t.copy_to(i, 4).is_ok());
  CHECK(i[3] == 1);
}

TEST_CASE("copy_to refuses a finite value past a float destination's range instead of making it infinite") {
  const double src[3] = {1.5, -1e300, 3.402823565e38};  // the last rounds to FLT_MAX
  const auto t = make("w", vdt::io::DType::f64, {3}, src);
  float f[3];
  const vdt::Status st = t.copy_to(f, 3);
  CHECK(st.code() == vdt::Errc::out_of_range);
  CHECK(std::string(st.message()) == "tensor 'w' element 1 (-1e300) is outside the range of the float destination");
  const double fits[2] = {3.402823565e38, -std::numeric_limits<double>::infinity()};  // an infinity stays one
  const auto u = make("u", vdt::io::DType::f64, {2}, fits);
  REQUIRE(u.copy_to(f, 2).is_ok());
  CHECK(f[0] == std::numeric_limits<float>::max());
  CHECK(std::isinf(f[1]));
  double d[3];
  REQUIRE(t.copy_to(d, 3).is_ok());
  CHECK(d[1] == -1e300);
}
