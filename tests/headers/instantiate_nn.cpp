// nn's modules instantiated explicitly for typical arguments, Owned and Borrowed (every
// non-template member compiled), and each module's weight list walked, in a TU that the header
// check links (cmake/VdtHeaderCheck.cmake).
#include <string_view>

#include <vdt/nn.hpp>

namespace nn = vdt::nn;

template struct nn::Linear<float, 8, 8>;
template struct nn::Linear<double, 16, 4, false>;
template struct nn::Linear<float, 8, 8, true, nn::Borrowed>;
template struct nn::LayerNorm<float, 32>;
template struct nn::RMSNorm<double, 16>;
template struct nn::Mlp<float, 32, 128>;
template struct nn::MultiheadAttention<float, 32, 4>;
template struct nn::MultiheadAttention<float, 32, 4, nn::AttentionNames::timm>;
template struct nn::MultiheadAttention<double, 16, 2, nn::AttentionNames::torch_mha, nn::Borrowed>;
template struct nn::DiTBlock<float, 32, 4>;
template struct nn::CrossDiTBlock<float, 32, 4>;
template struct nn::CrossDiTBlock<float, 32, 4, 128, nn::Borrowed>;
template struct nn::FinalLayer<float, 32, 2>;
template struct nn::TimestepEmbedder<float, 32>;
template struct nn::Embedding<float, 10, 8>;
template struct nn::Conv2d<float, 3, 8, 3>;
template struct nn::BatchNorm2d<float, 8>;

namespace vdt_header_check {
struct SmallDiT : nn::DiTConfig {  // self-attention only
  static constexpr int hidden = 32;
  static constexpr int heads = 4;
  static constexpr int depth = 2;
  static constexpr int mlp_hidden = 128;
  static constexpr bool cross_attention = false;
};
struct BorrowedDiT : SmallDiT {
  using storage = nn::Borrowed;
};
struct CrossDiT : SmallDiT {
  static constexpr bool cross_attention = true;
};
}  // namespace vdt_header_check
using vdt_header_check::BorrowedDiT;
using vdt_header_check::CrossDiT;
using vdt_header_check::SmallDiT;
template struct nn::DiT<SmallDiT>;
template struct nn::DiT<BorrowedDiT>;
template struct nn::DiT<CrossDiT>;

// Every module's binding walked with a visitor that accepts any slot.
template <class M>
static vdt::Status walk(M& m) noexcept {
  return m.visit_weights([](std::string_view, auto, nn::WeightShape) noexcept { return vdt::Status{}; });
}

vdt::Status vdt_instantiate_nn(nn::CrossDiTBlock<float, 32, 4>& cross, nn::DiT<SmallDiT>& dit,
                               nn::DiT<BorrowedDiT>& borrowed, nn::DiT<CrossDiT>& cross_dit,
                               nn::Conv2d<float, 3, 8, 3>& conv, vdt::Span<float> memory,
                               vdt::Span<float> kv) noexcept {
  VDT_TRY(walk(cross));
  VDT_TRY(walk(dit));
  VDT_TRY(walk(borrowed));
  VDT_TRY(walk(cross_dit));
  VDT_TRY(walk(conv));
  // The composite's whole path: sizes, precompute and forward, with and without cross-attention.
  vdt::Workspace<float> ws(memory);
  constexpr nn::Batch batch{2, 8};
  static_assert(nn::DiT<SmallDiT>::workspace_size(batch) > 0);
  const vdt::Span<const float> x(memory.data(), 2 * 8 * 2), t(memory.data(), 2), cond(memory.data(), 10 * 32);
  const vdt::Span<float> y(memory.data(), 2 * 8 * 2);
  VDT_TRY(dit.forward(x, batch, t, y, ws));
  VDT_TRY(borrowed.forward(x, batch, t, y, ws));
  typename nn::DiT<CrossDiT>::Cache cache;
  VDT_TRY(cross_dit.precompute(cond, nn::Batch{1, 10}, kv, cache, ws));
  return cross_dit.forward(x, batch, t, cache, y, ws);
}
