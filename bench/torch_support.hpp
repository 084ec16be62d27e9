// What the LibTorch peer benchmarks (torch_nn.cpp, nn_batch.cpp) share: the one-thread check of
// OpenBLAS, seeded inputs, torch views of vdt's arrays and the relative error that checks a peer
// against vdt before anything is timed. Header-only and small: each benchmark is one TU that
// already includes <torch/torch.h>.
#pragma once

#include <dlfcn.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <vector>

#include <torch/torch.h>
#include <vdt/core/random.hpp>

namespace vdt_bench {

// OpenBLAS's thread count (0 when torch does not use OpenBLAS): the peers must run on one.
inline int openblas_threads() {
  using Fn = int (*)();
  auto fn = reinterpret_cast<Fn>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  return fn != nullptr ? fn() : 0;
}

// n normal values times scale, from a Philox stream of the seed.
inline void fill(float* p, std::size_t n, std::uint64_t seed, float scale) {
  vdt::PhiloxStream rng(seed);
  for (std::size_t i = 0; i < n; ++i) p[i] = scale * rng.normal<float>();
}

// A torch tensor over vdt's array (no copy): the peer reads the same weights and inputs.
inline torch::Tensor view(const float* p, std::vector<int64_t> shape) {
  return torch::from_blob(const_cast<float*>(p), shape, torch::TensorOptions().dtype(torch::kFloat32));
}

// max |got - want| / max |want|.
inline double max_rel(const float* got, const std::vector<float>& want) {
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    err = std::max(err, static_cast<double>(std::fabs(got[i] - want[i])));
    scale = std::max(scale, static_cast<double>(std::fabs(want[i])));
  }
  return err / scale;
}
inline double max_rel(const torch::Tensor& got, const std::vector<float>& want) {
  return max_rel(got.contiguous().data_ptr<float>(), want);
}

}  // namespace vdt_bench
