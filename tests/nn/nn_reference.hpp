// The nn suites' view of tools/gen_nn_reference.py's files: a case's tensors, strict binding of
// a module under the case's "m." prefix, the parity tolerances, and the dit_model config.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/io.hpp"
#include "vdt/nn/dit_model.hpp"

namespace nn_reference {

// One generated case: OUT/nn/<name>.<f32|f64>.safetensors.
struct Case {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<256> st;

  static std::unique_ptr<Case> open(const std::string& name, bool f32) {
    auto c = std::make_unique<Case>();
    const std::string path = std::string(VDT_GENERATED_DIR) + "/nn/" + name + (f32 ? ".f32" : ".f64") + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: nn.generate_reference writes " << path);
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
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
  std::unique_ptr<bool[]> mask(const char* name, std::size_t& n) const {
    const auto u = get<std::uint8_t>(name);
    n = u.size();
    std::unique_ptr<bool[]> b(new bool[n]);
    for (std::size_t i = 0; i < n; ++i) b[i] = u[i] != 0;
    return b;
  }
  // Strict binding: every weight found with its dtype and shape, no tensor under "m." unused
  // (so the C++ names are exactly the mirror's state_dict names).
  template <class M>
  void load(M& m, const vdt::io::BindOptions& o = {}) const {
    vdt::io::BindReport<> r;
    const vdt::Status s = vdt::io::bind(m, st.archive(), "m.", r, o);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
  }
};

// max |got - want| / max |want| (got and want may differ in scalar type: float against double).
template <class A, class B = A>
double scaled_err(const std::vector<A>& got, const std::vector<B>& want) {
  REQUIRE(got.size() == want.size());
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::max(err, std::fabs(static_cast<double>(got[i]) - static_cast<double>(want[i])));
    scale = std::max(scale, std::fabs(static_cast<double>(want[i])));
  }
  return err / scale;
}

// Tolerances against torch, relative to the output's largest value: float 1e-5 (a few ulp of
// accumulated rounding over sums of 128-512 products, different summation orders in the GEMMs
// and softmax); double 1e-12 (torch in float64 is the double reference; sums of <= 512 terms).
template <class S>
double tolerance() {
  return sizeof(S) == 4 ? 1e-5 : 1e-12;
}

// Checks got against want within tol and prints the error, e.g. "linear f32: 3.1e-07".
template <class S>
void check(const char* name, const std::vector<S>& got, const std::vector<S>& want, double tol = tolerance<S>()) {
  const double err = scaled_err(got, want);
  const std::string case_name = name;
  CAPTURE(case_name);
  CHECK(err <= tol);
  char line[96];
  std::snprintf(line, sizeof line, "%s %s: %.3g", name, sizeof(S) == 4 ? "f32" : "f64", err);
  MESSAGE(line);
}

// gen_nn_reference's dit_model config (vdt_torch.DiT(2, 6, 64, 4, 2, 256, 2)).
template <class S, bool Cross = true, class Storage = vdt::nn::Owned>
struct MirrorDiT : vdt::nn::DiTConfig {
  using scalar = S;
  static constexpr int in_channels = 2;
  static constexpr int tokens = 6;
  static constexpr int hidden = 64;
  static constexpr int heads = 4;
  static constexpr int depth = 2;
  static constexpr int mlp_hidden = 256;
  static constexpr int out_channels = 2;
  static constexpr bool cross_attention = Cross;
  using storage = Storage;
};

}  // namespace nn_reference
