// vdt/nn/weights.hpp - the weight visitor protocol of the nn modules (no file code: io::bind in
// io/bind.hpp is the binder that walks it against an archive).
//
// Every module has visit_weights(f), which calls f(name, slot, shape) for each of its tensors with
// the state_dict names of its torch counterpart, and recurses into submodules with their
// attribute names as prefixes ("attn.qkv.weight"). The slot says where the tensor goes:
//   S*             an Owned array of shape.numel() values to fill;
//   PackedSlot<S>  an Owned weight [blocks * N x K] whose row blocks a Linear-style kernel uses in
//                  the panel layout (nn/gemm.hpp). It converts to S*, so a visitor that fills
//                  arrays takes it as S*; the module rebuilds its packed copy after the visit;
//   ViewSlot<S>    a Borrowed tensor: the pointer to set, and for a panel-layout weight the panel
//                  pointer of each row block (set when the bound data is pre-packed).
// A visitor that fills Owned modules with test weights:
//   m.visit_weights([&](std::string_view, float* data, nn::WeightShape shape) { ...; return Status{}; });
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/params.hpp"

namespace vdt::nn {

// The shape a weight visitor sees: up to 4 extents.
struct WeightShape {
  std::size_t rank = 0;
  std::array<std::uint64_t, 4> dims{};
  // The element count, or UINT64_MAX past max_elements (checked_numel's rule) or past rank 4.
  constexpr std::uint64_t numel() const noexcept {
    return rank <= dims.size() ? numel_or_max(dims.data(), rank) : UINT64_MAX;
  }
};
constexpr WeightShape shape_of(std::uint64_t a) noexcept { return {1, {a, 0, 0, 0}}; }
constexpr WeightShape shape_of(std::uint64_t a, std::uint64_t b) noexcept { return {2, {a, b, 0, 0}}; }
constexpr WeightShape shape_of(std::uint64_t a, std::uint64_t b, std::uint64_t c, std::uint64_t d) noexcept {
  return {4, {a, b, c, d}};
}

// The most row blocks one weight has (attention's in_proj: W_q, W_k, W_v).
inline constexpr int kMaxWeightBlocks = 3;

// An Owned panel-layout weight: `data` holds torch's layout after the visit; blocks row blocks,
// each [shape[0] / blocks x shape[1]], are packed by the module with panel_width columns a panel.
template <class S>
struct PackedSlot {
  S* data = nullptr;
  int blocks = 1;
  int panel_width = 0;
  constexpr operator S*() const noexcept { return data; }  // NOLINT: a plain array to fillers
};

// A Borrowed tensor. blocks == 0: a plain tensor (only *data is set). Otherwise a panel-layout
// weight as PackedSlot describes; a binder sets *panels[b] to block b's panels when the bound data
// is pre-packed (and leaves them null for torch's layout).
template <class S>
struct ViewSlot {
  const S** data = nullptr;
  std::array<const S**, kMaxWeightBlocks> panels{};
  int blocks = 0;
  int panel_width = 0;
};

// The slot of a plain weight array under either storage policy.
template <class S, std::size_t N>
constexpr S* slot_of(Params<S, N>& p) noexcept {
  return p.data();
}
template <class S, std::size_t N>
constexpr ViewSlot<S> slot_of(ParamView<S, N>& p) noexcept {
  ViewSlot<S> v;
  v.data = &p.ptr;
  return v;
}

// A fixed-capacity dotted name: prefix + name.
class WeightName {
 public:
  static constexpr std::size_t capacity = 160;
  WeightName() = default;
  WeightName(std::string_view prefix, std::string_view name) noexcept {
    append(prefix);
    append(name);
  }
  std::string_view view() const noexcept { return {text_, size_}; }
  bool truncated() const noexcept { return truncated_; }

 private:
  void append(std::string_view s) noexcept {
    for (char ch : s) {
      if (size_ + 1 < capacity) {
        text_[size_++] = ch;
      } else {
        truncated_ = true;
      }
    }
  }
  char text_[capacity] = {};
  std::size_t size_ = 0;
  bool truncated_ = false;
};

namespace detail {
inline Status weight_name_too_long(std::string_view prefix, std::string_view name) noexcept {
  return Status(Errc::capacity_exceeded, "weight name longer than ", WeightName::capacity - 1, " bytes: '", prefix, name,
                "'");
}
}  // namespace detail

// Wraps a visitor so that every name it sees gets `prefix` in front (submodule recursion). A
// name past WeightName's capacity is refused, never cut (a cut name could find another tensor).
template <class F>
struct Prefixed {
  F& f;
  std::string_view prefix;
  template <class Slot>
  Status operator()(std::string_view name, Slot slot, WeightShape shape) {
    const WeightName full(prefix, name);
    if (full.truncated()) return detail::weight_name_too_long(prefix, name);
    return f(full.view(), slot, shape);
  }
};
template <class F>
Prefixed<F> prefixed(F& f, std::string_view prefix) noexcept {
  return Prefixed<F>{f, prefix};
}

}  // namespace vdt::nn
