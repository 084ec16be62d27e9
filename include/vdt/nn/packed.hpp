// vdt/nn/packed.hpp - a Linear weight's panels (the panel layout of nn/gemm.hpp): an owned packed
// copy, or a borrowed pointer into pre-packed storage; and a Conv2d weight's output-channel blocks.
#pragma once

#include <cstddef>

#include "vdt/config.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"

namespace vdt::nn {

// Owned: a Linear weight W [N x K] (torch's layout) is also kept in the panel layout (gemm.hpp),
// which is faster than Eigen's GEMM, as that packs the weights on every call (BENCHMARKS.md). The
// copy costs the weight's memory again (VDT_NN_PACKED_WEIGHTS=0 drops it). Columns past the last
// full panel are computed from W itself.
template <class S, int K, int N, class Storage = Owned>
class PackedWeights {
  static_assert(is_storage_v<Storage>, "Storage is vdt::nn::Owned or vdt::nn::Borrowed");

 public:
  static constexpr int panel_width = nn::panel_width<S>;
  static constexpr int panels = VDT_NN_PACKED_WEIGHTS ? panel_count<S, N> : 0;  // config.hpp
  static constexpr int packed_columns = panels * panel_width;

  // Builds the panels from W [N x K]. Modules call it when their weights are visited (bound);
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

// Borrowed: a pointer to W's panels in storage the module does not own (a pre-packed file, where
// the same pointer also serves the rows past the last panel), or null for torch's layout (then
// linear_nt computes every column from W itself). Used whatever VDT_NN_PACKED_WEIGHTS says: it
// costs no memory.
template <class S, int K, int N>
class PackedWeights<S, K, N, Borrowed> {
 public:
  static constexpr int panel_width = nn::panel_width<S>;
  static constexpr int panels = panel_count<S, N>;
  static constexpr int packed_columns = panels * panel_width;

  void pack(const S* /*w*/) noexcept {}  // borrowed weights are packed offline or not at all
  bool ready() const noexcept { return panels_ != nullptr; }
  const S* panels_or_null() const noexcept { return panels > 0 ? panels_ : nullptr; }
  // Where a binder puts the panels pointer (ViewSlot::panels).
  const S** panels_slot() noexcept { return &panels_; }

 private:
  const S* panels_ = nullptr;
};

// Owned: a Conv2d weight W [Cout x Depth] (torch's [Cout x Cin x K x K], Depth = Cin K K) also kept
// in blocks of panel_width output channels for the direct convolution (nn/conv.hpp): block b holds
// W[b NR + t][p] at [p NR + t], zero past Cout, so a tap's weights for the block's channels are
// two packets. Rebuilt by pack() like PackedWeights; before it (or with VDT_NN_PACKED_WEIGHTS=0,
// or !Enabled: Conv2d's choice) Conv2d runs its im2col product on W, equally right.
template <class S, int Cout, std::size_t Depth, class Storage = Owned, bool Enabled = true>
class PackedConvWeights {
  static_assert(is_storage_v<Storage>, "Storage is vdt::nn::Owned or vdt::nn::Borrowed");

 public:
  static constexpr int width = panel_width<S>;
  // Only when the blocks' padding channels are at most a quarter of Cout (4 channels would
  // compute 16 on AVX2): the im2col product serves the rest.
  static constexpr int padded_blocks = (Cout + width - 1) / width;
  static constexpr int blocks =
      Enabled && VDT_NN_PACKED_WEIGHTS && 4 * padded_blocks * width <= 5 * Cout ? padded_blocks : 0;

  void pack(const S* w) noexcept {
    constexpr auto nr = static_cast<std::size_t>(width);
    for (std::size_t b = 0; b < static_cast<std::size_t>(blocks); ++b) {
      S* block = data_.data() + b * Depth * nr;
      for (std::size_t p = 0; p < Depth; ++p) {
        for (std::size_t t = 0; t < nr; ++t) {
          const std::size_t o = b * nr + t;
          block[p * nr + t] = o < static_cast<std::size_t>(Cout) ? w[o * Depth + p] : S(0);
        }
      }
    }
    ready_ = blocks > 0;
  }
  // Block b's weights [Depth x width], or null before pack() (or with VDT_NN_PACKED_WEIGHTS=0).
  const S* blocks_or_null() const noexcept { return ready_ ? data_.data() : nullptr; }

 private:
  Params<S, static_cast<std::size_t>(blocks) * static_cast<std::size_t>(width) * Depth> data_;
  bool ready_ = false;
};

// Borrowed: nothing to pack into; the convolution runs on the bound weights themselves.
template <class S, int Cout, std::size_t Depth, bool Enabled>
class PackedConvWeights<S, Cout, Depth, Borrowed, Enabled> {
 public:
  static constexpr int width = panel_width<S>;
  static constexpr int blocks = 0;
  void pack(const S* /*w*/) noexcept {}
  const S* blocks_or_null() const noexcept { return nullptr; }
};

// The visitor slot of a weight [Blocks * N x K] whose row blocks have the panels `packed`.
template <class S, std::size_t Size, int K, int N, std::size_t Blocks>
PackedSlot<S> packed_slot(Params<S, Size>& w, PackedWeights<S, K, N, Owned> (&)[Blocks]) noexcept {
  static_assert(Size == Blocks * static_cast<std::size_t>(N) * K, "packed_slot: the blocks cover the weight");
  return PackedSlot<S>{w.data(), static_cast<int>(Blocks), panel_width<S>};
}
template <class S, std::size_t Size, int K, int N, std::size_t Blocks>
ViewSlot<S> packed_slot(ParamView<S, Size>& w, PackedWeights<S, K, N, Borrowed> (&packed)[Blocks]) noexcept {
  static_assert(Size == Blocks * static_cast<std::size_t>(N) * K, "packed_slot: the blocks cover the weight");
  static_assert(Blocks <= static_cast<std::size_t>(kMaxWeightBlocks), "packed_slot: too many row blocks");
  ViewSlot<S> v;
  v.data = &w.ptr;
  for (std::size_t b = 0; b < Blocks; ++b) v.panels[b] = packed[b].panels_slot();
  v.blocks = static_cast<int>(Blocks);
  v.panel_width = panel_width<S>;
  return v;
}
// One block (Linear).
template <class S, std::size_t Size, int K, int N>
PackedSlot<S> packed_slot(Params<S, Size>& w, PackedWeights<S, K, N, Owned>& /*packed*/) noexcept {
  static_assert(Size == static_cast<std::size_t>(N) * K, "packed_slot: the block covers the weight");
  return PackedSlot<S>{w.data(), 1, panel_width<S>};
}
template <class S, std::size_t Size, int K, int N>
ViewSlot<S> packed_slot(ParamView<S, Size>& w, PackedWeights<S, K, N, Borrowed>& packed) noexcept {
  static_assert(Size == static_cast<std::size_t>(N) * K, "packed_slot: the block covers the weight");
  ViewSlot<S> v;
  v.data = &w.ptr;
  v.panels[0] = packed.panels_slot();
  v.blocks = 1;
  v.panel_width = panel_width<S>;
  return v;
}

}  // namespace vdt::nn
