// vdt/nn/params.hpp - where a module's weights live: in the module (Owned) or elsewhere (Borrowed).
//
// Every nn module takes a trailing `class Storage = Owned` parameter:
//   Owned     the weights are arrays inside the module (Params), filled by io::bind or written
//             directly; Linear-style weights also keep a packed copy (nn/packed.hpp) unless
//             VDT_NN_PACKED_WEIGHTS=0.
//   Borrowed  the module holds only pointers (ParamView) into storage it does not own and must
//             outlive it: a memory-mapped file or an embedded archive in flash. io::bind sets
//             them after checking dtype, byte order and alignment; a pre-packed file (the panel
//             layout of nn/gemm.hpp) is used in place, so the program holds one copy of it.
// A Borrowed module must be bound before its forward runs (its views start null).
#pragma once

#include <array>
#include <cstddef>
#include <type_traits>

namespace vdt::nn {

struct Owned {};
struct Borrowed {};

template <class Storage>
inline constexpr bool is_storage_v = std::is_same_v<Storage, Owned> || std::is_same_v<Storage, Borrowed>;

// Owned weight storage: plain aligned arrays (not fixed-size Eigen matrices, which Eigen refuses
// above EIGEN_STACK_ALLOCATION_LIMIT), so a module of any size can live in static or heap memory.
template <class S, std::size_t N>
struct alignas(64) Params {
  std::array<S, N> v{};
  constexpr S* data() noexcept { return v.data(); }
  constexpr const S* data() const noexcept { return v.data(); }
  constexpr S& operator[](std::size_t i) noexcept { return v[i]; }
  constexpr const S& operator[](std::size_t i) const noexcept { return v[i]; }
  static constexpr std::size_t size() noexcept { return N; }
  static Params filled(S value) noexcept {
    Params p;
    p.v.fill(value);
    return p;
  }
};

// Borrowed weight storage: a view of N values that someone else owns (read-only).
template <class S, std::size_t N>
struct ParamView {
  const S* ptr = nullptr;
  constexpr const S* data() const noexcept { return ptr; }
  constexpr const S& operator[](std::size_t i) const noexcept { return ptr[i]; }
  static constexpr std::size_t size() noexcept { return N; }
  constexpr bool bound() const noexcept { return ptr != nullptr; }
};

namespace detail {
template <class Storage, class S, std::size_t N>
struct params_of {
  static_assert(is_storage_v<Storage>, "Storage is vdt::nn::Owned or vdt::nn::Borrowed");
  using type = std::conditional_t<std::is_same_v<Storage, Borrowed>, ParamView<S, N>, Params<S, N>>;
};
}  // namespace detail

// The storage of N weights under a policy: Params (Owned) or ParamView (Borrowed).
template <class Storage, class S, std::size_t N>
using ParamsOf = typename detail::params_of<Storage, S, N>::type;

// An initial value for owned weights (LayerNorm's gamma = 1); a Borrowed view starts unbound.
template <class Storage, class S, std::size_t N>
ParamsOf<Storage, S, N> params_filled(S value) noexcept {
  if constexpr (std::is_same_v<Storage, Borrowed>) {
    (void)value;
    return {};
  } else {
    return Params<S, N>::filled(value);
  }
}

}  // namespace vdt::nn
