// vdt/nn/weights.hpp - fill an nn module from a checkpoint by its PyTorch state_dict names.
//
// Every module has visit_weights(f), which calls f(name, data, shape) for each of its tensors
// with the names of its torch counterpart, and recurses into submodules with their attribute
// names as prefixes ("attn.qkv.weight"). load_weights() walks that against an io::Archive
// (safetensors or embedded), converting any dtype, and names the first missing or mis-shaped
// tensor. Nothing allocates.
//   VDT_TRY(vdt::nn::load_weights(block, archive, "blocks.0."));
#pragma once

#include <cstddef>
#include <string_view>

#include "vdt/core/status.hpp"
#include "vdt/io/tensor.hpp"
#include "vdt/nn/layers.hpp"

namespace vdt::nn {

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

// Wraps a visitor so that every name it sees gets `prefix` in front (submodule recursion).
template <class F>
struct Prefixed {
  F& f;
  std::string_view prefix;
  template <class S>
  Status operator()(std::string_view name, S* data, WeightShape shape) {
    const WeightName full(prefix, name);
    if (full.truncated()) return detail::weight_name_too_long(prefix, name);
    return f(full.view(), data, shape);
  }
};
template <class F>
Prefixed<F> prefixed(F& f, std::string_view prefix) noexcept {
  return Prefixed<F>{f, prefix};
}

template <class S, int D, int H, int Out>
template <class F>
Status Mlp<S, D, H, Out>::visit_weights(F&& f) noexcept {
  VDT_TRY(fc1.visit_weights(prefixed(f, "fc1.")));
  return fc2.visit_weights(prefixed(f, "fc2."));
}

template <class Module>
Status load_weights(Module& module, const io::Archive& archive, std::string_view prefix = {}) noexcept {
  const auto load = [&](std::string_view name, auto* data, WeightShape shape) -> Status {
    const WeightName full(prefix, name);
    // A cut name could find another tensor (prefix + "out_proj.weigh"): refused, never looked up.
    if (full.truncated()) return detail::weight_name_too_long(prefix, name);
    const io::TensorInfo* t = archive.find(full.view());
    if (t == nullptr) return Status(Errc::invalid_argument, "checkpoint has no tensor '", full.view(), "'");
    bool same = t->rank == shape.rank;
    for (std::size_t i = 0; same && i < shape.rank; ++i) same = t->shape[i] == shape.dims[i];
    if (!same) {
      return Status(Errc::shape_mismatch, "tensor '", full.view(), "' has ", t->numel(), " elements in rank ",
                    t->rank, ", the module expects ", shape.numel(), " in rank ", shape.rank);
    }
    VDT_TRY(t->copy_to(data, shape.numel()));
    return t->check_finite();
  };
  return module.visit_weights(load);
}

}  // namespace vdt::nn
