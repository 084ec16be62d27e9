// What the file fuzz targets share: the input loaded back through FileBuffer::read from a temp
// file, every view and conversion of a parsed tensor, and the two binding paths (io::bind into a
// visit_weights module, nn modules owned and borrowed that then run). A broken invariant traps, so
// libFuzzer reports it like a crash.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string_view>
#include <utility>

#include <unistd.h>

#include "vdt/io.hpp"
#include "../support/tiny_module.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt_fuzz {

inline void require(bool ok) {
  if (!ok) __builtin_trap();
}

// One temp file per process, removed at exit; on tmpfs when there is one (a disk-backed /tmp
// costs more per run than the parse).
inline const char* temp_path() {
  static char shm[] = "/dev/shm/vdt_fuzz_file_XXXXXX";
  static char tmp[] = "/tmp/vdt_fuzz_file_XXXXXX";
  static char* const path = [] {
    char* p = shm;
    int fd = ::mkstemp(p);
    if (fd < 0) {
      p = tmp;
      fd = ::mkstemp(p);
    }
    require(fd >= 0);
    ::close(fd);
    std::atexit([] { std::remove(path); });
    return p;
  }();
  return path;
}

// The input written to a file and read back: the same bytes, or a refusal under a lower limit.
inline vdt::io::FileBuffer load_through_file(const std::uint8_t* data, std::size_t size) {
  const char* path = temp_path();
  std::FILE* f = std::fopen(path, "wb");
  require(f != nullptr);
  require(size == 0 || std::fwrite(data, 1, size, f) == size);
  require(std::fclose(f) == 0);
  auto b = vdt::io::FileBuffer::read(path);
  require(b.has_value() && b->size() == size && (size == 0 || std::memcmp(b->data(), data, size) == 0));
  if (size > 0) {
    vdt::io::ReadOptions tight;
    tight.max_file_bytes = size - 1;
    auto refused = vdt::io::FileBuffer::read(path, tight);
    require(!refused.has_value() && refused.status().code() == vdt::Errc::capacity_exceeded);
  }
  return std::move(*b);
}

// Every view and conversion of one tensor. The view must cover nbytes readable bytes (ASan
// checks the first and the last), and a conversion must agree with the element count.
inline void use_tensor(const vdt::io::TensorInfo& t, const vdt::io::Archive& archive) {
  if (t.nbytes > 0) {
    volatile unsigned char first = t.bytes()[0];
    volatile unsigned char last = t.bytes()[t.nbytes - 1];
    (void)first;
    (void)last;
  }
  const std::uint64_t n = t.numel();
  require(n == UINT64_MAX || n * vdt::io::dtype_size(t.dtype) == t.nbytes);
  static double doubles[4096];
  static float floats[4096];
  static std::int64_t i64[4096];
  static std::uint8_t u8[4096];
  static std::uint16_t u16[4096];
  if (n <= 4096) {
    (void)t.copy_to(doubles, n);
    (void)t.copy_to(floats, n);
    (void)t.copy_to(i64, n);
    (void)t.copy_to(u8, n);
    (void)t.copy_to(u16, n);
  }
  require(t.copy_to(doubles, n + 1).code() == vdt::Errc::shape_mismatch);
  if (const float* v = t.view<float>(); v != nullptr) require(static_cast<const void*>(v) == t.data);
  if (const double* v = t.view<double>(); v != nullptr) require(static_cast<const void*>(v) == t.data);
  (void)t.view<std::int64_t>();
  (void)t.check_finite();
  // A name is found by its own decoded spelling (names are unique), and prefixes agree.
  char name[256];
  const std::size_t len = t.decoded_name(name, sizeof name);
  if (len <= sizeof name) {
    const std::string_view decoded(name, len);
    require(t.name_equals(decoded));
    require(t.name_starts_with(decoded.substr(0, len / 2)));
    if (archive.count <= 256) require(archive.find(decoded) == &t);
  }
  (void)t.name_equals("x", "blocks.");
  (void)t.name_starts_with("blocks.");
}

using vdt_test::TinyModule;  // the io suite's bind module (tests/support/tiny_module.hpp)

// Binds `archive` every way the library offers, then runs what bound.
inline void bind_everything(const vdt::io::Archive& archive) {
  static TinyModule tiny;
  vdt::io::BindReport<4> report;
  for (std::string_view prefix : {std::string_view(), std::string_view("m.")}) {
    (void)vdt::io::bind(tiny, archive, prefix, report);
    char text[512];
    (void)report.describe(text, sizeof text);
    vdt::io::BindOptions lax;
    lax.check_finite = false;
    lax.allow_half_to_float = true;
    (void)vdt::io::bind(tiny, archive, prefix, report, lax);
  }

  vdt::io::BindOptions convert;
  convert.convert_dtypes = true;
  static vdt::nn::Mlp<float, 4, 8, 4> mlp;
  static vdt::nn::Mlp<float, 4, 8, 4, vdt::nn::Borrowed> borrowed;
  if (vdt::io::bind(borrowed, archive, "mlp.", report).is_ok()) {
    static float work[vdt::nn::Mlp<float, 4, 8, 4>::workspace_size(2) + 64];
    vdt::nn::Workspace<float> ws{vdt::Span<float>(work)};
    const float x[8] = {0.5f, -1, 2, 0, 1, 1, -0.25f, 3};
    float y[8];
    (void)borrowed.forward(vdt::Span<const float>(x), 2, vdt::Span<float>(y), ws);  // views into the archive
  }
  if (vdt::io::bind(mlp, archive, "mlp.", report, convert).is_ok()) {
    static float work[vdt::nn::Mlp<float, 4, 8, 4>::workspace_size(2) + 64];
    vdt::nn::Workspace<float> ws{vdt::Span<float>(work)};
    const float x[8] = {0.5f, -1, 2, 0, 1, 1, -0.25f, 3};
    float y[8];
    (void)mlp.forward(vdt::Span<const float>(x), 2, vdt::Span<float>(y), ws);  // finite weights may still overflow
  }
  static vdt::nn::LayerNorm<float, 4> ln;
  if (vdt::io::bind(ln, archive, "ln.", report, convert).is_ok()) {
    const float x[4] = {1, 2, 3, 4};
    float y[4];
    (void)ln.forward(vdt::Span<const float>(x), 1, vdt::Span<float>(y));
  }
  static vdt::nn::Linear<float, 3, 4, false> linear;
  if (vdt::io::bind(linear, archive, "", report, convert).is_ok()) {
    static float work[vdt::nn::Linear<float, 3, 4, false>::workspace_size(1)];
    vdt::nn::Workspace<float> ws{vdt::Span<float>(work)};
    const float x[3] = {1, -2, 0.5f};
    float y[4];
    (void)linear.forward(vdt::Span<const float>(x), 1, vdt::Span<float>(y), ws);
  }
}

}  // namespace vdt_fuzz
