// vdt/io/bind.hpp - bind an Archive's tensors to a module's declared weights, by name and shape.
//
// A module declares its weights at compile time, with the PyTorch state_dict names of its
// Python mirror, and says where each one lives:
//
//   struct Linear {
//     float weight[4][3];
//     float bias[4];
//     static constexpr std::array<vdt::io::WeightSpec, 2> weights = {{
//         vdt::io::weight<float>("weight", 4, 3), vdt::io::weight<float>("bias", 4)}};
//     void* weight_data(std::size_t i) noexcept { return i == 0 ? (void*)weight : (void*)bias; }
//   };
//
// bind(module, archive, "encoder.", report) checks every declared weight and every archive
// tensor under the prefix, records *all* problems (missing, unexpected, wrong shape with both
// shapes, wrong dtype, non-finite values, invalid tensors) and copies nothing unless there are
// none. Nothing is skipped silently and nothing allocates.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string_view>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/io/tensor.hpp"
#include "vdt/nn/weights.hpp"

namespace vdt::io {

struct WeightSpec {
  std::string_view name;  // the state_dict key below the module's prefix
  DType dtype = DType::f32;
  std::size_t rank = 0;
  std::uint64_t shape[kMaxRank] = {};

  // The element count, or UINT64_MAX where the shape breaks checked_numel's rule.
  constexpr std::uint64_t numel() const noexcept {
    return rank <= kMaxRank ? numel_or_max(shape, rank) : UINT64_MAX;
  }
};

// weight<float>("blocks.0.attn.qkv.weight", 384, 128)
template <class T, class... Dims>
constexpr WeightSpec weight(std::string_view name, Dims... dims) noexcept {
  static_assert(sizeof...(Dims) <= kMaxRank, "too many dimensions");
  WeightSpec s;
  s.name = name;
  s.dtype = dtype_of<T>();
  s.rank = sizeof...(Dims);
  std::size_t i = 0;
  ((s.shape[i++] = static_cast<std::uint64_t>(dims)), ...);
  return s;
}

// invalid_tensor: a tensor that fails TensorInfo::validate() (an archive built by hand).
enum class BindProblemKind : std::uint8_t { missing, unexpected, wrong_shape, wrong_dtype, not_finite, invalid_tensor };

constexpr std::string_view to_string(BindProblemKind k) noexcept {
  switch (k) {
    case BindProblemKind::missing: return "missing";
    case BindProblemKind::unexpected: return "unexpected";
    case BindProblemKind::wrong_shape: return "wrong shape";
    case BindProblemKind::wrong_dtype: return "wrong dtype";
    case BindProblemKind::not_finite: return "not finite";
    case BindProblemKind::invalid_tensor: return "invalid tensor";
  }
  return "?";
}

struct BindProblem {
  BindProblemKind kind = BindProblemKind::missing;
  const WeightSpec* spec = nullptr;      // null for unexpected tensors
  const TensorInfo* tensor = nullptr;    // null for missing weights
  std::uint64_t index = 0;               // the first non-finite element
};

// Every problem of one bind() call, in a fixed-capacity list (the count keeps counting past it).
template <std::size_t Capacity = 32>
class BindReport {
 public:
  void clear() noexcept { count_ = 0; }
  void add(const BindProblem& p) noexcept {
    if (count_ < Capacity) problems_[count_] = p;
    ++count_;
  }
  bool ok() const noexcept { return count_ == 0; }
  std::size_t count() const noexcept { return count_; }   // all problems found
  std::size_t stored() const noexcept { return count_ < Capacity ? count_ : Capacity; }
  const BindProblem& operator[](std::size_t i) const noexcept { return problems_[i]; }

  // One line per problem into buf, e.g.
  //   wrong shape 'enc.w': expected [4, 3], got [3, 4]
  std::size_t describe(char* buf, std::size_t capacity, std::string_view prefix) const noexcept {
    vdt::detail::FixedWriter w(buf, capacity);
    for (std::size_t i = 0; i < stored(); ++i) {
      describe_one(w, problems_[i], prefix);
      w.put('\n');
    }
    if (count_ > stored()) vdt::detail::format_to(w, "... and ", count_ - stored(), " more\n");
    return w.size();
  }

  // ok, or the first problem and the total as a Status.
  Status status(std::string_view prefix) const noexcept {
    if (ok()) return Status{};
    const BindProblem& p = problems_[0];
    Errc code = Errc::invalid_argument;
    if (p.kind == BindProblemKind::wrong_shape) code = Errc::shape_mismatch;
    if (p.kind == BindProblemKind::not_finite) code = Errc::not_finite;
    if (p.kind == BindProblemKind::invalid_tensor) code = p.tensor->validate().code();
    Status s(code, "binding '", prefix, "': ", count_, count_ == 1 ? " problem: " : " problems, first: ");
    char line[Status::message_capacity];
    vdt::detail::FixedWriter w(line, sizeof line);
    describe_one(w, p, prefix);
    return s.append(std::string_view(line));
  }

 private:
  static void put_shape(vdt::detail::FixedWriter& w, std::size_t rank, const std::uint64_t* shape) noexcept {
    w.put('[');
    for (std::size_t d = 0; d < rank; ++d) {
      if (d > 0) w.put(std::string_view(", "));
      w.put_unsigned(shape[d]);
    }
    w.put(']');
  }
  static void describe_one(vdt::detail::FixedWriter& w, const BindProblem& p, std::string_view prefix) noexcept {
    vdt::detail::format_to(w, to_string(p.kind), " '");
    if (p.spec != nullptr) {
      vdt::detail::format_to(w, prefix, p.spec->name);
    } else {
      w.put(p.tensor->name);
    }
    w.put('\'');
    switch (p.kind) {
      case BindProblemKind::missing: break;
      case BindProblemKind::unexpected: w.put(std::string_view(": not a weight of this module")); break;
      case BindProblemKind::wrong_shape:
        w.put(std::string_view(": expected "));
        put_shape(w, p.spec->rank, p.spec->shape);
        w.put(std::string_view(", got "));
        put_shape(w, p.tensor->rank, p.tensor->shape);
        break;
      case BindProblemKind::wrong_dtype:
        vdt::detail::format_to(w, ": expected ", dtype_name(p.spec->dtype), ", got ", dtype_name(p.tensor->dtype));
        break;
      case BindProblemKind::not_finite:
        vdt::detail::format_to(w, ": non-finite value at flat index ", p.index);
        break;
      case BindProblemKind::invalid_tensor:
        vdt::detail::format_to(w, ": ", p.tensor->validate().message());
        break;
    }
  }

  std::array<BindProblem, Capacity> problems_{};
  std::size_t count_ = 0;
};

namespace detail {
inline bool same_shape(const WeightSpec& s, const TensorInfo& t) noexcept {
  if (s.rank != t.rank) return false;
  for (std::size_t d = 0; d < s.rank; ++d) {
    if (s.shape[d] != t.shape[d]) return false;
  }
  return true;
}

template <class T>
Status copy_typed(const TensorInfo& t, void* dst) noexcept {
  return t.copy_to(static_cast<T*>(dst), t.numel());
}

inline Status copy_weight(const WeightSpec& s, const TensorInfo& t, void* dst) noexcept {
  switch (s.dtype) {
    case DType::bool_: return copy_typed<bool>(t, dst);
    case DType::u8: return copy_typed<std::uint8_t>(t, dst);
    case DType::i8: return copy_typed<std::int8_t>(t, dst);
    case DType::i16: return copy_typed<std::int16_t>(t, dst);
    case DType::i32: return copy_typed<std::int32_t>(t, dst);
    case DType::i64: return copy_typed<std::int64_t>(t, dst);
    case DType::f32: return copy_typed<float>(t, dst);
    case DType::f64: return copy_typed<double>(t, dst);
    case DType::f16:
    case DType::bf16: break;
  }
  // Half-precision storage is kept as its 16-bit patterns.
  if (t.dtype != s.dtype) return Status(Errc::unsupported, "half-precision weights must match exactly");
  const auto* src = t.bytes();
  auto* out = static_cast<std::uint16_t*>(dst);
  for (std::uint64_t i = 0; i < t.numel(); ++i) {
    out[i] = static_cast<std::uint16_t>(load_bits(src + 2 * i, 2, t.byte_order));
  }
  return Status{};
}
}  // namespace detail

struct BindOptions {
  bool check_finite = true;        // a NaN or infinity in a float weight is a problem
  bool allow_half_to_float = false;  // accept F16/BF16 files for float/double weights (exact)
};

// Checks and copies the weights of `module` (see the header comment) from `archive`, names
// prefixed by `prefix`. Returns report.status(prefix): ok when every declared weight was found
// with its shape and dtype, every tensor under the prefix was used, and all values are finite.
template <class Module, std::size_t Capacity>
Status bind(Module& module, const Archive& archive, std::string_view prefix,
            BindReport<Capacity>& report, const BindOptions& options = {}) noexcept {
  report.clear();
  constexpr std::size_t n = std::tuple_size_v<std::remove_cv_t<decltype(Module::weights)>>;
  const TensorInfo* found[n > 0 ? n : 1] = {};
  for (std::size_t i = 0; i < n; ++i) {
    const WeightSpec& s = Module::weights[i];
    const TensorInfo* t = nullptr;
    for (const TensorInfo& cand : archive) {
      if (cand.name_equals(s.name, prefix)) {
        t = &cand;
        break;
      }
    }
    if (t == nullptr) {
      report.add({BindProblemKind::missing, &s, nullptr, 0});
      continue;
    }
    const bool half_ok = options.allow_half_to_float &&
                         (t->dtype == DType::f16 || t->dtype == DType::bf16) &&
                         (s.dtype == DType::f32 || s.dtype == DType::f64);
    if (!t->validate().is_ok()) {
      report.add({BindProblemKind::invalid_tensor, &s, t, 0});
    } else if (t->dtype != s.dtype && !half_ok) {
      report.add({BindProblemKind::wrong_dtype, &s, t, 0});
    } else if (!detail::same_shape(s, *t)) {
      report.add({BindProblemKind::wrong_shape, &s, t, 0});
    } else if (options.check_finite) {
      if (const std::uint64_t bad = detail::first_non_finite(*t); bad != UINT64_MAX) {
        report.add({BindProblemKind::not_finite, &s, t, bad});
      } else {
        found[i] = t;
      }
    } else {
      found[i] = t;
    }
  }
  for (const TensorInfo& t : archive) {
    if (!t.name_starts_with(prefix)) continue;
    bool declared = false;
    for (std::size_t i = 0; i < n && !declared; ++i) {
      declared = t.name_equals(Module::weights[i].name, prefix);
    }
    if (!declared) report.add({BindProblemKind::unexpected, nullptr, &t, 0});
  }
  if (!report.ok()) return report.status(prefix);
  for (std::size_t i = 0; i < n; ++i) {
    VDT_TRY(detail::copy_weight(Module::weights[i], *found[i], module.weight_data(i)));
  }
  return Status{};
}

}  // namespace vdt::io

namespace vdt::nn {
namespace detail {
template <class S>
S* owned_array(S* p) noexcept { return p; }
template <class S>
S* owned_array(PackedSlot<S> p) noexcept { return p.data; }
}  // namespace detail
// Transitional: the visitor binder of before, for Owned modules (to be replaced by io::bind).
template <class Module>
Status load_weights(Module& module, const io::Archive& archive, std::string_view prefix = {}) noexcept {
  const auto load = [&](std::string_view name, auto slot, WeightShape shape) -> Status {
    auto* data = detail::owned_array(slot);
    const WeightName full(prefix, name);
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
