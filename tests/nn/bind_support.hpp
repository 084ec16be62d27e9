// An in-memory archive holding a module's weights, written from the module's own visit_weights
// (names, dtypes, shapes) with known values, in torch's layout or pre-packed; and the checks that
// a bound module holds those values (Owned) or points at those bytes (Borrowed). Depends only on
// io/bind.hpp, so the bind_<header>.cpp translation units include nothing else of nn.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <deque>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/io/bind.hpp"

namespace vdt_test {

// Element i of the tensor with seed `seed`, in torch's layout: small, distinct, exact in float.
inline double weight_value(std::uint64_t seed, std::uint64_t i) {
  return static_cast<double>(static_cast<std::int64_t>((seed * 7919 + i * 104729) % 2001) - 1000) / 1024.0;
}

class WeightArchive {
 public:
  // panel_width 0: torch's layout; otherwise the panel-layout weights are written packed with
  // that width (the layout of nn/gemm.hpp, written out here independently of the library).
  explicit WeightArchive(int panel_width = 0) : panel_width_(panel_width) {}

  template <class Module>
  void add(Module& module, std::string_view prefix) {
    const auto f = [&](std::string_view name, auto slot, vdt::nn::WeightShape shape) -> vdt::Status {
      using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
      using S = typename Traits::type;
      add_tensor<S>(std::string(prefix) + std::string(name), shape, Traits::blocks(slot));
      return vdt::Status{};
    };
    REQUIRE(module.visit_weights(f).is_ok());
  }

  // A tensor of S values that no module declares (unexpected under its prefix).
  template <class S>
  void add_tensor(const std::string& name, vdt::nn::WeightShape shape, int blocks = 0) {
    const std::uint64_t n = shape.numel(), seed = names_.size() + 1;
    std::vector<S> torch(static_cast<std::size_t>(n));
    for (std::uint64_t i = 0; i < n; ++i) torch[i] = static_cast<S>(weight_value(seed, i));
    std::vector<S> stored = torch;
    if (panel_width_ > 0 && blocks > 0) {
      const std::uint64_t rows = shape.dims[0] / static_cast<std::uint64_t>(blocks), k = shape.dims[1];
      const auto nr = static_cast<std::uint64_t>(panel_width_);
      for (std::uint64_t r = 0; r < static_cast<std::uint64_t>(blocks); ++r) {
        const std::uint64_t base = r * rows * k;
        for (std::uint64_t b = 0; b < rows / nr; ++b) {
          for (std::uint64_t p = 0; p < k; ++p) {
            for (std::uint64_t t = 0; t < nr; ++t) stored[base + b * k * nr + p * nr + t] = torch[base + (b * nr + t) * k + p];
          }
        }
      }
    }
    names_.push_back(name);
    bytes_.emplace_back(stored.size() * sizeof(S) + 16);
    std::vector<unsigned char>& bytes = bytes_.back();
    if (!stored.empty()) std::memcpy(bytes.data(), stored.data(), stored.size() * sizeof(S));
    vdt::io::TensorInfo t;
    t.name = names_.back();
    t.dtype = vdt::io::dtype_of<S>();
    t.rank = shape.rank;
    for (std::size_t d = 0; d < shape.rank; ++d) t.shape[d] = shape.dims[d];
    t.data = bytes.data();
    t.nbytes = stored.size() * sizeof(S);
    tensors_.push_back(t);
    seeds_.push_back(seed);
  }

  vdt::io::Archive archive() const { return vdt::io::Archive{tensors_.data(), tensors_.size(), panel_width_}; }
  std::vector<vdt::io::TensorInfo>& tensors() { return tensors_; }
  const vdt::io::TensorInfo* find(std::string_view name) const { return archive().find(name); }
  std::uint64_t seed_of(std::string_view name) const {
    for (std::size_t i = 0; i < names_.size(); ++i) {
      if (names_[i] == name) return seeds_[i];
    }
    return 0;
  }

 private:
  int panel_width_ = 0;
  std::deque<std::string> names_;  // deques: stable addresses for the views
  std::deque<std::vector<unsigned char>> bytes_;
  std::vector<vdt::io::TensorInfo> tensors_;
  std::vector<std::uint64_t> seeds_;
};

// Mismatches between a bound module and the archive: Owned arrays must hold the values in torch's
// layout, Borrowed views must point at the archive's bytes (and their panels at each block when
// the archive is pre-packed, null otherwise). Returns the number of tensors checked.
template <class Module>
std::size_t check_bound(Module& module, const WeightArchive& archive, std::string_view prefix, int panel_width) {
  std::size_t checked = 0;
  const auto f = [&](std::string_view name, auto slot, vdt::nn::WeightShape shape) -> vdt::Status {
    using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
    using S = typename Traits::type;
    const std::string full = std::string(prefix) + std::string(name);
    const vdt::io::TensorInfo* t = archive.find(full);
    REQUIRE_MESSAGE(t != nullptr, full);
    INFO(full);
    if constexpr (Traits::borrowed) {
      CHECK(static_cast<const void*>(*slot.data) == t->data);
      const std::uint64_t block = shape.numel() / static_cast<std::uint64_t>(Traits::blocks(slot) > 0 ? Traits::blocks(slot) : 1);
      for (int b = 0; b < Traits::blocks(slot); ++b) {
        const S* want = panel_width > 0 ? static_cast<const S*>(t->data) + static_cast<std::uint64_t>(b) * block : nullptr;
        CHECK(*slot.panels[static_cast<std::size_t>(b)] == want);
      }
    } else {
      const S* data = slot;
      const std::uint64_t seed = archive.seed_of(full);
      std::uint64_t bad = 0;
      for (std::uint64_t i = 0; i < shape.numel(); ++i) bad += data[i] == static_cast<S>(weight_value(seed, i)) ? 0 : 1;
      CHECK(bad == 0);
    }
    ++checked;
    return vdt::Status{};
  };
  REQUIRE(module.visit_weights(f).is_ok());
  return checked;
}

// Binds an Owned and a Borrowed instance of a module from plain and pre-packed archives (and
// refuses a pre-packed archive of another panel width wherever a weight has a full panel).
template <class OwnedModule, class BorrowedModule>
void check_module_binds(std::string_view prefix) {
  auto owned = std::make_unique<OwnedModule>();
  auto borrowed = std::make_unique<BorrowedModule>();
  int width = 0;  // the build's panel width, from the module's own slots
  bool has_panels = false;
  const auto probe = [&](std::string_view, auto slot, vdt::nn::WeightShape shape) -> vdt::Status {
    using Traits = vdt::io::detail::slot_traits<decltype(slot)>;
    if (Traits::blocks(slot) > 0) {
      width = Traits::panel_width(slot);
      has_panels = has_panels || shape.dims[0] / static_cast<std::uint64_t>(Traits::blocks(slot)) >=
                                     static_cast<std::uint64_t>(Traits::panel_width(slot));
    }
    return vdt::Status{};
  };
  REQUIRE(borrowed->visit_weights(probe).is_ok());
  for (const int w : {0, width > 0 ? width : 8}) {
    CAPTURE(w);
    WeightArchive a(w);
    a.add(*owned, prefix);
    vdt::io::BindReport<> report;
    const vdt::Status so = vdt::io::bind(*owned, a.archive(), prefix, report);
    REQUIRE_MESSAGE(so.is_ok(), so.message());
    const std::size_t n = check_bound(*owned, a, prefix, w);
    CHECK(n == a.tensors().size());
    const vdt::Status sb = vdt::io::bind(*borrowed, a.archive(), prefix, report);
    REQUIRE_MESSAGE(sb.is_ok(), sb.message());
    CHECK(check_bound(*borrowed, a, prefix, w) == n);
  }
  if (has_panels) {
    WeightArchive other(2 * width);
    other.add(*owned, prefix);
    vdt::io::BindReport<> report;
    const vdt::Status st = vdt::io::bind(*borrowed, other.archive(), prefix, report);
    CHECK(st.code() == vdt::Errc::unsupported);
    CHECK(std::string(st.message()).find("the archive is packed with panel width " + std::to_string(2 * width) +
                                         ", this build's kernels use " + std::to_string(width)) != std::string::npos);
    CHECK(vdt::io::bind(*owned, other.archive(), prefix, report).code() == vdt::Errc::unsupported);
  }
}

}  // namespace vdt_test
