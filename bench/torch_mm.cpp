// Eigen GEMM against torch::mm (LibTorch 1.13) on the same inputs, one thread, in one run.
// Run with OPENBLAS_NUM_THREADS=1: OpenBLAS reads it when it loads, before main.
#include <dlfcn.h>

#include <cstdlib>

#include <catch2/catch.hpp>
#include <torch/torch.h>

#include "gemm_inputs.hpp"

namespace {
// OpenBLAS's own thread count, looked up at run time so the peer's setting is verified, not
// assumed (0 when the BLAS behind torch is not OpenBLAS).
int openblas_threads() {
  using Fn = int (*)();
  auto fn = reinterpret_cast<Fn>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  return fn != nullptr ? fn() : 0;
}
}  // namespace

TEST_CASE("Eigen GEMM vs torch::mm, one thread", "[peer][gemm]") {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  INFO("torch threads " << at::get_num_threads() << ", OpenBLAS threads " << openblas_threads());
  REQUIRE(at::get_num_threads() == 1);
  REQUIRE(openblas_threads() <= 1);
  for (const int n : {64, 128, 256, 512}) {
    vdt_bench::GemmInputs in(n);
    // Column-major Eigen data read as row-major torch tensors are the transposes, so
    // mm(B^T, A^T) = (A B)^T, stored row-major, is exactly Eigen's column-major A B.
    const auto opts = torch::TensorOptions().dtype(torch::kFloat32);
    torch::Tensor at_ = torch::from_blob(in.a.data(), {n, n}, opts);
    torch::Tensor bt_ = torch::from_blob(in.b.data(), {n, n}, opts);
    torch::Tensor ct_ = torch::empty({n, n}, opts);
    BENCHMARK("eigen gemm " + std::to_string(n)) {
      in.c.noalias() = in.a * in.b;
      return in.c(0, 0);
    };
    BENCHMARK("torch::mm " + std::to_string(n)) {
      torch::mm_out(ct_, bt_, at_);
      return ct_.data_ptr<float>()[0];
    };
    // Same inputs, same product: the two results agree to float accumulation error.
    const Eigen::Map<const Eigen::MatrixXf> torch_c(ct_.data_ptr<float>(), n, n);
    const float scale = in.c.cwiseAbs().maxCoeff();
    CHECK((torch_c - in.c).cwiseAbs().maxCoeff() <= 1e-5f * scale * static_cast<float>(n) / 64.0f);
  }
}
