// vdt/bev/depth_net.hpp - LSS's depth head (nv-tlabs/lift-splat-shoot src/models.py, CamEncode:
// `self.depthnet = nn.Conv2d(512, self.D + self.C, kernel_size=1, padding=0)`, get_depth_feat):
// a 1x1 convolution of a backbone feature map (N, C_in, fH, fW) to D + C channels, the softmax
// over the first D (the depth distribution, get_depth_dist) and the next C as they are (the
// context features). Its two outputs are what the splat consumes (bev/lift.hpp, bev/splat.hpp):
//   depth    (N, D, fH, fW)
//   features (N, C, fH, fW)    LSS CamEncode layout, channel-first
// so that a user with a backbone's feature map runs the rest of the BEV encoder in C++. The
// weights bind from a CamEncode state_dict under its "depthnet." names (prefix e.g.
// "camencode."): depthnet.weight [D + C, C_in, 1, 1], depthnet.bias [D + C].
#pragma once

#include <algorithm>
#include <cstddef>

#include "vdt/bev/lift.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/nn/conv.hpp"
#include "vdt/nn/params.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"

namespace vdt::bev {

// LSS: C_in = 512 (EfficientNet-B0's upsampled features), D = 41 (dbound 4..45 step 1), C = 64.
template <class S, int Cin = 512, int D = 41, int C = 64, class Storage = nn::Owned>
struct DepthNet {
  static_assert(Cin > 0 && D > 0 && C > 0, "DepthNet<S, Cin, D, C>: the extents are positive");
  using storage = Storage;
  static constexpr int in_channels = Cin, depth_bins = D, channels = C;
  nn::Conv2d<S, Cin, D + C, 1, true, Storage> depthnet;

  template <class F>
  Status visit_weights(F&& f) noexcept {
    return depthnet.visit_weights(nn::prefixed(f, "depthnet."));
  }

  // One camera's logits [(D + C) x fH fW], then the convolution's own.
  static constexpr std::size_t workspace_size(int feature_h, int feature_w) noexcept {
    const auto pixels = mul_sat(static_cast<std::size_t>(feature_h), static_cast<std::size_t>(feature_w));
    return nn::workspace_sum(nn::aligned_count<S>(static_cast<std::size_t>(D + C), pixels),
                             decltype(depthnet)::workspace_size(feature_h, feature_w, 1, 0, 1));
  }

  // x (N, Cin, fH, fW) -> depth (N, D, fH, fW), features (N, C, fH, fW), camera by camera.
  Status forward(Span<const S> x, int cameras, int feature_h, int feature_w, Span<S> depth, Span<S> features,
                 Workspace<S>& ws) const noexcept {
    if (cameras < 1) return Status(Errc::invalid_argument, "DepthNet: ", cameras, " cameras (at least 1)");
    VDT_TRY(nn::check_feature_map(x.size() / static_cast<std::size_t>(cameras), Cin, feature_h, feature_w,
                                  "DepthNet input per camera"));
    const std::size_t hw = static_cast<std::size_t>(feature_h) * static_cast<std::size_t>(feature_w);
    const auto n = static_cast<std::size_t>(cameras);
    if (x.size() != n * Cin * hw) {
      return Status(Errc::shape_mismatch, "DepthNet input has ", x.size(), " elements, expected (N, C_in, fH, fW) = (",
                    cameras, ", ", Cin, ", ", feature_h, ", ", feature_w, ")");
    }
    if (depth.size() != n * D * hw) {
      return Status(Errc::shape_mismatch, "DepthNet depth has ", depth.size(), " elements, expected (N, D, fH, fW) = (",
                    cameras, ", ", D, ", ", feature_h, ", ", feature_w, ")");
    }
    if (features.size() != n * C * hw) {
      return Status(Errc::shape_mismatch, "DepthNet features has ", features.size(),
                    " elements, expected (N, C, fH, fW) = (", cameras, ", ", C, ", ", feature_h, ", ", feature_w, ")");
    }
    ScopedMark<S> scope(ws);
    Span<S> logits;
    VDT_TRY(ws.take(static_cast<std::size_t>(D + C), hw, logits, "DepthNet logits"));
    for (std::size_t cam = 0; cam < n; ++cam) {
      VDT_TRY(depthnet.forward(Span<const S>(x.data() + cam * Cin * hw, Cin * hw), feature_h, feature_w, logits, ws));
      // The depth logits are the first D rows; depth_softmax names a non-finite one by bin.
      const Status s = depth_softmax<S>(Span<const S>(logits.data(), D * hw), 1, D, feature_h, feature_w,
                                        Span<S>(depth.data() + cam * D * hw, D * hw));
      if (!s.is_ok()) return Status(s.code(), "DepthNet camera ", cam, ": ", s.message());
      std::copy(logits.data() + D * hw, logits.data() + (D + C) * hw, features.data() + cam * C * hw);
    }
    return {};
  }
};

}  // namespace vdt::bev
