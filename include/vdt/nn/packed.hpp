// vdt/nn/packed.hpp - a Linear weight's packed copy (the panel layout of nn/gemm.hpp).
#pragma once

#include <cstddef>

#include "vdt/config.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::nn {

// A Linear weight W [N x K] (torch's layout) is also kept in the panel layout (gemm.hpp), which is
// faster than Eigen's GEMM, as that packs the weights on every call (BENCHMARKS.md). The copy costs
// the weight's memory again (VDT_NN_PACKED_WEIGHTS=0 drops it). Columns past the last full panel
// are computed from W itself.
template <class S, int K, int N>
class PackedWeights {
 public:
  static constexpr int panel_width = nn::panel_width<S>;
  static constexpr int panels = VDT_NN_PACKED_WEIGHTS ? panel_count<S, N> : 0;  // config.hpp
  static constexpr int packed_columns = panels * panel_width;

  // Builds the panels from W [N x K]. Modules call it when their weights are visited (loaded);
  // code that writes a weight array directly calls the module's pack() afterwards.
  void pack(const S* w) noexcept {
    constexpr auto k = static_cast<std::size_t>(K), nr = static_cast<std::size_t>(panel_width);
    for (std::size_t b = 0; b < static_cast<std::size_t>(panels); ++b) {
      S* panel = data_.data() + b * k * nr;
      for (std::size_t p = 0; p < k; ++p) {
        for (std::size_t t = 0; t < nr; ++t) panel[p * nr + t] = w[(b * nr + t) * k + p];
      }
    }
    ready_ = true;
  }
  bool ready() const noexcept { return ready_; }
  // The panels for linear_nt, or null before pack() (or with VDT_NN_PACKED_WEIGHTS=0).
  const S* panels_or_null() const noexcept { return ready_ && panels > 0 ? data_.data() : nullptr; }
  const S* panel(int b) const noexcept {
    return data_.data() + static_cast<std::size_t>(b) * static_cast<std::size_t>(K) * static_cast<std::size_t>(panel_width);
  }

 private:
  Params<S, static_cast<std::size_t>(packed_columns) * K> data_;
  bool ready_ = false;
};

}  // namespace vdt::nn
