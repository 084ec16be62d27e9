// vdt/io/bind.hpp - bind an Archive's tensors to a module's weights, by name, shape and dtype.
//
// A module lists its weights with visit_weights(f) (nn/weights.hpp): f(name, slot, shape) per
// tensor, with the PyTorch state_dict names of its Python mirror. Every nn module has one, and so
// can any other module:
//
//   struct Encoder {
//     float weight[4][3];
//     float bias[4];
//     template <class F>
//     vdt::Status visit_weights(F&& f) noexcept {
//       VDT_TRY(f("weight", &weight[0][0], vdt::nn::shape_of(4, 3)));
//       return f("bias", bias, vdt::nn::shape_of(4));
//     }
//   };
//
// bind(module, archive, "encoder.", report) runs in two passes. The first checks every weight of
// the module and every archive tensor under the prefix and records *all* problems in the report:
// missing, unexpected, wrong shape (both shapes named), wrong dtype, non-finite values, invalid
// tensors, values a requested conversion cannot represent, and for Borrowed modules data that
// cannot be viewed in place (byte order, memory order, alignment). The second pass copies (Owned)
// or points at (Borrowed, nn/params.hpp) the tensors, and runs only when the first found nothing.
// So a failed bind leaves the module as it was.
//
// Strict by default: the archive's dtype must be the module's. BindOptions::convert_dtypes
// converts any dtype (allow_half_to_float only F16/BF16 into float or double, which is exact);
// the report names every converted tensor (BindReport::conversion). Borrowed modules never
// convert: a view has the file's dtype or is refused.
//
// Pre-packed archives (Archive::panel_width > 0, from a safetensors file whose __metadata__ has
// "vdt.layout": "packed"): the weights a module marks as panel-layout (Linear weights and the
// row blocks of attention's in_proj, nn/packed.hpp) are stored in the panel layout of
// nn/gemm.hpp, with the file's panel width. Borrowed modules point at those bytes directly (one
// copy of the weights in the program); Owned modules recover torch's layout into their arrays and
// rebuild their packed copy from it (the same panels). A file packed for another panel width
// than this build's (nn::panel_width<S>, set by the SIMD target) is refused, naming both widths.
//
// Nothing allocates.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string_view>
#include <type_traits>

#include "vdt/core/checks.hpp"
#include "vdt/core/status.hpp"
#include "vdt/detail/format.hpp"
#include "vdt/io/tensor.hpp"
#include "vdt/nn/weights.hpp"

namespace vdt::io {

// invalid_tensor: a tensor that fails TensorInfo::validate() (an archive built by hand).
// not_convertible: a value the requested conversion cannot represent (1e300 into float, 2.5 into
// an integer). The last four concern Borrowed views (misaligned, wrong_byte_order,
// wrong_memory_order) and pre-packed archives (wrong_memory_order, wrong_panel_width).
enum class BindProblemKind : std::uint8_t {
  missing,
  unexpected,
  wrong_shape,
  wrong_dtype,
  not_finite,
  invalid_tensor,
  not_convertible,
  misaligned,
  wrong_byte_order,
  wrong_memory_order,
  wrong_panel_width,
};

constexpr std::string_view to_string(BindProblemKind k) noexcept {
  switch (k) {
    case BindProblemKind::missing: return "missing";
    case BindProblemKind::unexpected: return "unexpected";
    case BindProblemKind::wrong_shape: return "wrong shape";
    case BindProblemKind::wrong_dtype: return "wrong dtype";
    case BindProblemKind::not_finite: return "not finite";
    case BindProblemKind::invalid_tensor: return "invalid tensor";
    case BindProblemKind::not_convertible: return "not convertible";
    case BindProblemKind::misaligned: return "misaligned";
    case BindProblemKind::wrong_byte_order: return "wrong byte order";
    case BindProblemKind::wrong_memory_order: return "wrong memory order";
    case BindProblemKind::wrong_panel_width: return "wrong panel width";
  }
  return "?";
}

struct BindProblem {
  BindProblemKind kind = BindProblemKind::missing;
  nn::WeightName name;                // prefix + the module's name (empty for unexpected tensors)
  DType dtype = DType::f32;           // the module's dtype
  nn::WeightShape shape;              // the module's shape
  const TensorInfo* tensor = nullptr;  // null for missing weights
  // not_finite, not_convertible: the element's flat index; misaligned: the alignment required;
  // wrong_panel_width: this build's panel width (and archive_panel_width the archive's).
  std::uint64_t index = 0;
  int archive_panel_width = 0;
};

// A tensor that was (or, after a failed bind, would have been) converted.
struct BindConversion {
  const TensorInfo* tensor = nullptr;
  DType to = DType::f32;
};

// Every problem and conversion of one bind() call, in fixed-capacity lists (the counts keep
// counting past them).
template <std::size_t Capacity = 32>
class BindReport {
 public:
  void clear(std::string_view prefix = {}) noexcept {
    count_ = converted_ = 0;
    prefix_ = nn::WeightName(prefix, {});
  }
  void add(const BindProblem& p) noexcept {
    if (count_ < Capacity) problems_[count_] = p;
    ++count_;
  }
  void add_conversion(const TensorInfo* t, DType to) noexcept {
    if (converted_ < Capacity) conversions_[converted_] = {t, to};
    ++converted_;
  }
  bool ok() const noexcept { return count_ == 0; }
  std::size_t count() const noexcept { return count_; }  // all problems found
  std::size_t stored() const noexcept { return count_ < Capacity ? count_ : Capacity; }
  const BindProblem& operator[](std::size_t i) const noexcept { return problems_[i]; }
  std::size_t conversions() const noexcept { return converted_; }  // tensors converted
  const BindConversion& conversion(std::size_t i) const noexcept { return conversions_[i]; }

  // One line per problem, then one per conversion, into buf (NUL-terminated when it fits), e.g.
  //   wrong shape 'enc.w': expected [4, 3], got [3, 4]
  //   converted 'enc.b': F64 to F32
  std::size_t describe(char* buf, std::size_t capacity) const noexcept {
    vdt::detail::FixedWriter w(buf, capacity);
    for (std::size_t i = 0; i < stored(); ++i) {
      describe_one(w, problems_[i]);
      w.put('\n');
    }
    if (count_ > stored()) vdt::detail::format_to(w, "... and ", count_ - stored(), " more\n");
    const std::size_t notes = converted_ < Capacity ? converted_ : Capacity;
    for (std::size_t i = 0; i < notes; ++i) {
      vdt::detail::format_to(w, "converted '", conversions_[i].tensor->name, "': ",
                             dtype_name(conversions_[i].tensor->dtype), " to ", dtype_name(conversions_[i].to), "\n");
    }
    if (converted_ > notes) vdt::detail::format_to(w, "... and ", converted_ - notes, " more converted\n");
    return w.size();
  }

  // ok, or the first problem and the total as a Status.
  Status status() const noexcept {
    if (ok()) return Status{};
    const BindProblem& p = problems_[0];
    Errc code = Errc::invalid_argument;
    switch (p.kind) {
      case BindProblemKind::wrong_shape: code = Errc::shape_mismatch; break;
      case BindProblemKind::not_finite: code = Errc::not_finite; break;
      case BindProblemKind::not_convertible: code = Errc::out_of_range; break;
      case BindProblemKind::invalid_tensor: code = p.tensor->validate().code(); break;
      case BindProblemKind::wrong_byte_order:
      case BindProblemKind::wrong_memory_order:
      case BindProblemKind::wrong_panel_width: code = Errc::unsupported; break;
      default: break;
    }
    Status s(code, "binding '", prefix_.view(), "': ", count_, count_ == 1 ? " problem: " : " problems, first: ");
    char line[Status::message_capacity];
    vdt::detail::FixedWriter w(line, sizeof line);
    describe_one(w, p);
    return s.append(std::string_view(line, w.size() < sizeof line ? w.size() : sizeof line - 1));
  }

 private:
  template <class Dims>
  static void put_shape(vdt::detail::FixedWriter& w, std::size_t rank, const Dims& shape) noexcept {
    w.put('[');
    for (std::size_t d = 0; d < rank; ++d) {
      if (d > 0) w.put(std::string_view(", "));
      w.put_unsigned(shape[d]);
    }
    w.put(']');
  }
  static void describe_one(vdt::detail::FixedWriter& w, const BindProblem& p) noexcept {
    vdt::detail::format_to(w, to_string(p.kind), " '");
    if (p.kind == BindProblemKind::unexpected) {
      w.put(p.tensor->name);
    } else {
      w.put(p.name.view());
    }
    w.put('\'');
    const std::size_t bytes = dtype_size(p.dtype);
    switch (p.kind) {
      case BindProblemKind::missing: break;
      case BindProblemKind::unexpected: w.put(std::string_view(": not a weight of this module")); break;
      case BindProblemKind::wrong_shape:
        w.put(std::string_view(": expected "));
        put_shape(w, p.shape.rank, p.shape.dims);
        w.put(std::string_view(", got "));
        put_shape(w, p.tensor->rank, p.tensor->shape);
        break;
      case BindProblemKind::wrong_dtype:
        vdt::detail::format_to(w, ": expected ", dtype_name(p.dtype), ", got ", dtype_name(p.tensor->dtype));
        break;
      case BindProblemKind::not_finite:
        vdt::detail::format_to(w, ": non-finite value at flat index ", p.index);
        break;
      case BindProblemKind::invalid_tensor:
        vdt::detail::format_to(w, ": ", p.tensor->validate().message());
        break;
      case BindProblemKind::not_convertible:
        vdt::detail::format_to(w, ": element ", p.index, " does not fit ", dtype_name(p.dtype));
        break;
      case BindProblemKind::misaligned:
        vdt::detail::format_to(w, ": a borrowed ", dtype_name(p.dtype), " view needs ", p.index,
                               "-byte alignment, the data is at address ",
                               static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(p.tensor->data)), " (mod ",
                               p.index, " = ",
                               static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(p.tensor->data) % p.index),
                               ")");
        break;
      case BindProblemKind::wrong_byte_order:
        vdt::detail::format_to(w, ": a borrowed view needs the host's byte order, the data is ",
                               p.tensor->byte_order == ByteOrder::big ? "big" : "little", "-endian (", bytes,
                               "-byte elements)");
        break;
      case BindProblemKind::wrong_memory_order:
        w.put(std::string_view(": a borrowed view or a pre-packed tensor needs C order, the data is in Fortran order"));
        break;
      case BindProblemKind::wrong_panel_width:
        vdt::detail::format_to(w, ": the archive is packed with panel width ", p.archive_panel_width,
                               ", this build's kernels use ", p.index, " (re-export for this target)");
        break;
    }
  }

 private:
  std::array<BindProblem, Capacity> problems_{};
  std::array<BindConversion, Capacity> conversions_{};
  std::size_t count_ = 0, converted_ = 0;
  nn::WeightName prefix_;
};

struct BindOptions {
  bool check_finite = true;          // a NaN or infinity in a float weight is a problem
  bool convert_dtypes = false;       // Owned: convert any dtype into the module's (each one named)
  bool allow_half_to_float = false;  // Owned: F16/BF16 into float or double only (exact; named)
};

namespace detail {

// What a visitor slot (nn/weights.hpp) is: its element type, whether it borrows, its blocks.
template <class Slot>
struct slot_traits;
template <class S>
struct slot_traits<S*> {
  using type = S;
  static constexpr bool borrowed = false;
  static constexpr int blocks(S*) noexcept { return 0; }
  static constexpr int panel_width(S*) noexcept { return 0; }
};
template <class S>
struct slot_traits<nn::PackedSlot<S>> {
  using type = S;
  static constexpr bool borrowed = false;
  static constexpr int blocks(const nn::PackedSlot<S>& s) noexcept { return s.blocks; }
  static constexpr int panel_width(const nn::PackedSlot<S>& s) noexcept { return s.panel_width; }
};
template <class S>
struct slot_traits<nn::ViewSlot<S>> {
  using type = S;
  static constexpr bool borrowed = true;
  static constexpr int blocks(const nn::ViewSlot<S>& s) noexcept { return s.blocks; }
  static constexpr int panel_width(const nn::ViewSlot<S>& s) noexcept { return s.panel_width; }
};

inline bool same_shape(const nn::WeightShape& s, const TensorInfo& t) noexcept {
  if (s.rank != t.rank) return false;
  for (std::size_t d = 0; d < s.rank; ++d) {
    if (s.dims[d] != t.shape[d]) return false;
  }
  return true;
}

inline bool is_half(DType t) noexcept { return t == DType::f16 || t == DType::bf16; }

// Element i of a validated C-order tensor as T, false when T cannot represent it (copy_to's rule).
template <class T>
bool load_element(const TensorInfo& t, std::uint64_t i, T& out) noexcept {
  const double v = load_as_double(t.bytes() + i * dtype_size(t.dtype), t.dtype, t.byte_order);
  if constexpr (std::is_floating_point_v<T>) {
    out = static_cast<T>(v);
    return !(std::isinf(out) && !std::isinf(v));
  } else if constexpr (std::is_same_v<T, bool>) {
    out = v != 0;
    return true;
  } else {
    if (!(v >= static_cast<double>(std::numeric_limits<T>::lowest()) &&
          v < static_cast<double>(std::numeric_limits<T>::max()) + 1.0) ||
        std::trunc(v) != v) {
      return false;
    }
    out = static_cast<T>(v);
    return true;
  }
}

// The flat index of the first element T cannot represent, UINT64_MAX when all fit.
template <class T>
std::uint64_t first_unconvertible(const TensorInfo& t) noexcept {
  const std::uint64_t n = t.numel();
  for (std::uint64_t i = 0; i < n; ++i) {
    T v{};
    if (!load_element(t, i, v)) return i;
  }
  return UINT64_MAX;
}

// A tensor stored with `width`-column panels has a layout of its own when a block of `rows` rows
// holds at least one full panel.
inline bool has_panels(std::uint64_t rows, int width) noexcept {
  return width > 0 && rows >= static_cast<std::uint64_t>(width);
}

// dst [blocks * N x K] in torch's layout from a pre-packed tensor (each block's panels of width
// NR, then its rows past the last panel), converting each element to S.
template <class S>
Status unpack_to(const TensorInfo& t, S* dst, int blocks, int width) noexcept {
  const std::uint64_t k = t.shape[1], n = t.shape[0] / static_cast<std::uint64_t>(blocks);
  const auto nr = static_cast<std::uint64_t>(width);
  const std::uint64_t packed_rows = n / nr * nr;
  for (std::uint64_t r = 0; r < static_cast<std::uint64_t>(blocks); ++r) {
    const std::uint64_t base = r * n * k;
    for (std::uint64_t row = 0; row < n; ++row) {
      for (std::uint64_t p = 0; p < k; ++p) {
        const std::uint64_t src = row < packed_rows ? base + (row / nr) * k * nr + p * nr + row % nr : base + row * k + p;
        if (!load_element(t, src, dst[base + row * k + p])) {
          return Status(Errc::out_of_range, "tensor '", t.name, "' element ", src, " does not fit the destination");
        }
      }
    }
  }
  return Status{};
}

}  // namespace detail

// Checks and then binds the weights of `module` (see the header comment) from `archive`, names
// prefixed by `prefix`. Returns report.status(): ok when every weight was found with its shape and
// dtype, every tensor under the prefix was used and all values are finite (and, Borrowed, every
// tensor can be viewed in place). A weight name past nn::WeightName's capacity is refused at once
// (capacity_exceeded), never cut.
//
// Borrowed modules keep pointers into the archive's bytes: the buffer (a mapped file, an embedded
// array) must outlive the module. A view needs the module's dtype exactly, the host's byte order,
// C order and a pointer aligned to alignof(S) (what C++ requires to read an S; the kernels use
// unaligned SIMD loads, so nothing more is needed; safetensors data is 8-byte aligned within a
// file, and FileBuffer and embedded arrays are at least that aligned).
template <class Module, std::size_t Capacity>
Status bind(Module& module, const Archive& archive, std::string_view prefix, BindReport<Capacity>& report,
            const BindOptions& options = {}) noexcept {
  report.clear(prefix);
  const int width = archive.panel_width;
  std::size_t found = 0;

  // Pass 1: check everything, change nothing.
  const auto check = [&](std::string_view name, auto slot, nn::WeightShape shape) -> Status {
    using Traits = detail::slot_traits<decltype(slot)>;
    using S = typename Traits::type;
    const nn::WeightName full(prefix, name);
    if (full.truncated()) return nn::detail::weight_name_too_long(prefix, name);
    BindProblem p;
    p.name = full;
    p.dtype = dtype_of<S>();
    p.shape = shape;
    const TensorInfo* t = archive.find(full.view());
    p.tensor = t;
    if (t == nullptr) {
      report.add(p);
      return Status{};
    }
    ++found;
    const int blocks = Traits::blocks(slot);
    const bool converting = t->dtype != p.dtype;
    const bool may_convert = !Traits::borrowed && (options.convert_dtypes || (options.allow_half_to_float &&
                                                                              detail::is_half(t->dtype) &&
                                                                              std::is_floating_point_v<S>));
    const auto add = [&](BindProblemKind kind, std::uint64_t index = 0) {
      p.kind = kind;
      p.index = index;
      report.add(p);
    };
    const auto block_rows = [&] { return blocks > 0 ? shape.dims[0] / static_cast<std::uint64_t>(blocks) : 0; };
    if (!t->validate().is_ok()) {
      add(BindProblemKind::invalid_tensor);
    } else if (converting && !may_convert) {
      add(BindProblemKind::wrong_dtype);
    } else if (!detail::same_shape(shape, *t)) {
      add(BindProblemKind::wrong_shape);
    } else if (blocks > 0 && width > 0 && width != Traits::panel_width(slot) &&
               (detail::has_panels(block_rows(), width) || detail::has_panels(block_rows(), Traits::panel_width(slot)))) {
      p.archive_panel_width = width;
      add(BindProblemKind::wrong_panel_width, static_cast<std::uint64_t>(Traits::panel_width(slot)));
    } else if (Traits::borrowed && sizeof(S) > 1 &&
               (t->byte_order == ByteOrder::little) != detail::host_is_little_endian()) {
      add(BindProblemKind::wrong_byte_order);
    } else if ((Traits::borrowed || (blocks > 0 && width > 0)) && t->memory_order == MemoryOrder::fortran &&
               t->rank > 1) {  // a view, or panels, are C-order bytes
      add(BindProblemKind::wrong_memory_order);
    } else if (Traits::borrowed && reinterpret_cast<std::uintptr_t>(t->data) % alignof(S) != 0) {
      add(BindProblemKind::misaligned, alignof(S));
    } else if (const std::uint64_t bad = options.check_finite ? detail::first_non_finite(*t) : UINT64_MAX;
               bad != UINT64_MAX) {
      add(BindProblemKind::not_finite, bad);
    } else if (converting) {
      if (const std::uint64_t lost = detail::first_unconvertible<S>(*t); lost != UINT64_MAX) {
        add(BindProblemKind::not_convertible, lost);
      } else {
        report.add_conversion(t, p.dtype);
      }
    }
    return Status{};
  };
  VDT_TRY(module.visit_weights(check));

  // Unexpected tensors: counted first, named only when there are some (each needs a visit).
  std::size_t under_prefix = 0;
  for (const TensorInfo& t : archive) under_prefix += t.name_starts_with(prefix) ? 1 : 0;
  if (under_prefix != found) {
    for (const TensorInfo& t : archive) {
      if (!t.name_starts_with(prefix)) continue;
      bool declared = false;
      const auto match = [&](std::string_view name, auto, nn::WeightShape) -> Status {
        declared = declared || t.name_equals(name, prefix);
        return Status{};
      };
      VDT_TRY(module.visit_weights(match));
      if (!declared) {
        BindProblem p;
        p.kind = BindProblemKind::unexpected;
        p.tensor = &t;
        report.add(p);
      }
    }
  }
  if (!report.ok()) return report.status();

  // Pass 2: every tensor is there and fits; copy or point.
  const auto bind_one = [&](std::string_view name, auto slot, nn::WeightShape shape) -> Status {
    using Traits = detail::slot_traits<decltype(slot)>;
    using S = typename Traits::type;
    const nn::WeightName full(prefix, name);
    const TensorInfo& t = *archive.find(full.view());
    const int blocks = Traits::blocks(slot);
    const bool packed = blocks > 0 && width > 0;
    if constexpr (Traits::borrowed) {
      const S* data = static_cast<const S*>(t.data);
      *slot.data = data;
      const std::uint64_t block = shape.numel() / static_cast<std::uint64_t>(blocks > 0 ? blocks : 1);
      for (int b = 0; b < blocks; ++b) {
        *slot.panels[static_cast<std::size_t>(b)] = packed ? data + static_cast<std::size_t>(b) * block : nullptr;
      }
      return Status{};
    } else {
      S* dst = slot;
      if (packed) return detail::unpack_to(t, dst, blocks, width);
      return t.copy_to(dst, shape.numel());
    }
  };
  return module.visit_weights(bind_one);
}

}  // namespace vdt::io
