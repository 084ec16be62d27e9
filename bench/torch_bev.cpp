// LibTorch 1.13 port of LSS's lift and voxel pooling (see torch_bev.hpp). Each step is the
// op LSS runs in Python (nv-tlabs/lift-splat-shoot src/models.py, src/tools.py), in the same
// order and dtype (float32, int64 indices), so the time measured is LibTorch's for LSS's graph.
//
// Only the ATen headers this file needs: compiling this TU takes 6.5 s of CPU (g++ 12, -O2;
// user + sys), against 10.9 s with <ATen/ATen.h> and 23.5 s with <torch/torch.h> (autograd, nn,
// optim) added. So no Tensor operators
// (ATen/TensorOperators.h pulls in every function): a - b is written a.sub(b), which is the op
// Python's Tensor.__sub__ dispatches to.
#include "torch_bev.hpp"

#include <ATen/Parallel.h>
#include <ATen/core/List.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/arange.h>
#include <ATen/ops/cat.h>
#include <ATen/ops/from_blob.h>
#include <ATen/ops/full.h>
#include <ATen/ops/linspace.h>
#include <ATen/ops/ones.h>
#include <ATen/ops/stack.h>
#include <ATen/ops/tensor.h>
#include <ATen/ops/zeros.h>
#include <c10/core/InferenceMode.h>

#include <stdexcept>
#include <vector>

namespace vdt_bench {

namespace {

using at::Tensor;

const at::TensorOptions kFloat = at::TensorOptions().dtype(at::kFloat);
const at::TensorOptions kLong = at::TensorOptions().dtype(at::kLong);

// Read-only inputs wrapped without a copy (from_blob does not write through them).
Tensor wrap(const float* p, at::IntArrayRef sizes) {
  return at::from_blob(const_cast<float*>(p), sizes, kFloat);
}

// x[mask] / x[index] as Python's advanced indexing on dim 0 runs it (at::index).
Tensor index0(const Tensor& x, const Tensor& idx) {
  c10::List<c10::optional<Tensor>> list;
  list.push_back(idx);
  return x.index(list);
}

}  // namespace

LssConfig bevdet_config() {
  LssConfig c;
  c.xbound[0] = -51.2, c.xbound[1] = 51.2, c.xbound[2] = 0.8;
  c.ybound[0] = -51.2, c.ybound[1] = 51.2, c.ybound[2] = 0.8;
  c.zbound[0] = -5.0, c.zbound[1] = 3.0, c.zbound[2] = 8.0;
  c.dbound[0] = 1.0, c.dbound[1] = 60.0, c.dbound[2] = 1.0;
  c.final_h = 256, c.final_w = 704, c.downsample = 16;
  return c;
}

struct TorchLss::Impl {
  LssConfig cfg;
  int N = 0, D = 0, fH = 0, fW = 0, C = 0;
  std::int64_t nx[3] = {0, 0, 0};
  Tensor frustum, dx, bx;  // as LSS's buffers: frustum (D,fH,fW,3), dx and bx (3) float32

  Tensor geometry(const LssCameras& c) const;
  Tensor lift(const Tensor& depth, const Tensor& features) const;
  void pool(const Tensor& geom, const Tensor& x, float* bev) const;
};

TorchLss::TorchLss(const LssConfig& config) : impl_(new Impl) {
  at::set_num_threads(1);
  c10::InferenceMode guard;
  Impl& m = *impl_;
  m.cfg = config;
  m.N = config.cams;
  m.C = config.channels;
  if (m.N <= 0 || m.C <= 0 || config.downsample <= 0) throw std::invalid_argument("TorchLss: cams, channels and downsample must be positive");
  // src/models.py create_frustum
  m.fH = config.final_h / config.downsample;
  m.fW = config.final_w / config.downsample;
  Tensor ds = at::arange(config.dbound[0], config.dbound[1], config.dbound[2], kFloat).view({-1, 1, 1});
  m.D = static_cast<int>(ds.size(0));
  ds = ds.expand({-1, m.fH, m.fW});
  Tensor xs = at::linspace(0, config.final_w - 1, m.fW, kFloat).view({1, 1, m.fW}).expand({m.D, m.fH, m.fW});
  Tensor ys = at::linspace(0, config.final_h - 1, m.fH, kFloat).view({1, m.fH, 1}).expand({m.D, m.fH, m.fW});
  m.frustum = at::stack({xs, ys, ds}, -1);
  // src/tools.py gen_dx_bx: float32 dx and bx = lower + step / 2, nx = long((upper - lower) / step)
  const double* b[3] = {config.xbound, config.ybound, config.zbound};
  std::vector<float> dxv, bxv;
  for (int i = 0; i < 3; ++i) {
    dxv.push_back(static_cast<float>(b[i][2]));
    bxv.push_back(static_cast<float>(b[i][0] + b[i][2] / 2.0));
    m.nx[i] = static_cast<std::int64_t>((b[i][1] - b[i][0]) / b[i][2]);
    if (m.nx[i] <= 0) throw std::invalid_argument("TorchLss: empty grid axis");
  }
  m.dx = at::tensor(dxv, kFloat);
  m.bx = at::tensor(bxv, kFloat);
}

TorchLss::~TorchLss() = default;

int TorchLss::depth_bins() const { return impl_->D; }
int TorchLss::feature_h() const { return impl_->fH; }
int TorchLss::feature_w() const { return impl_->fW; }
int TorchLss::nx() const { return static_cast<int>(impl_->nx[0]); }
int TorchLss::ny() const { return static_cast<int>(impl_->nx[1]); }
int TorchLss::nz() const { return static_cast<int>(impl_->nx[2]); }
std::size_t TorchLss::depth_size() const {
  return static_cast<std::size_t>(impl_->N) * static_cast<std::size_t>(impl_->D * impl_->fH * impl_->fW);
}
std::size_t TorchLss::feature_size() const {
  return static_cast<std::size_t>(impl_->N) * static_cast<std::size_t>(impl_->C * impl_->fH * impl_->fW);
}
std::size_t TorchLss::geom_size() const { return depth_size() * 3; }
std::size_t TorchLss::bev_size() const {
  return static_cast<std::size_t>(impl_->C) * static_cast<std::size_t>(impl_->nx[0] * impl_->nx[1] * impl_->nx[2]);
}

void TorchLss::frustum(float* out) const {
  c10::InferenceMode guard;
  at::from_blob(out, impl_->frustum.sizes(), kFloat).copy_(impl_->frustum);
}

// src/models.py get_geometry, B = 1: undo post_rot/post_tran, multiply (u, v) by d, rot K^-1, + trans.
Tensor TorchLss::Impl::geometry(const LssCameras& c) const {
  const std::int64_t B = 1;
  Tensor rots = wrap(c.rots, {B, N, 3, 3}), trans = wrap(c.trans, {B, N, 3});
  Tensor intrins = wrap(c.intrins, {B, N, 3, 3}), post_rots = wrap(c.post_rots, {B, N, 3, 3});
  Tensor post_trans = wrap(c.post_trans, {B, N, 3});
  Tensor points = frustum.sub(post_trans.view({B, N, 1, 1, 1, 3}));
  points = post_rots.inverse().view({B, N, 1, 1, 1, 3, 3}).matmul(points.unsqueeze(-1));
  points = at::cat({points.narrow(5, 0, 2).mul(points.narrow(5, 2, 1)), points.narrow(5, 2, 1)}, 5);
  Tensor combine = rots.matmul(intrins.inverse());
  points = combine.view({B, N, 1, 1, 1, 3, 3}).matmul(points).squeeze(-1);
  points.add_(trans.view({B, N, 1, 1, 1, 3}));
  return points;
}

// CamEncode.get_depth_feat's outer product and get_cam_feats' view/permute: (B,N,D,fH,fW,C).
Tensor TorchLss::Impl::lift(const Tensor& depth, const Tensor& features) const {
  Tensor new_x = depth.unsqueeze(1).mul(features.unsqueeze(2));  // (B*N, C, D, fH, fW)
  return new_x.view({1, N, C, D, fH, fW}).permute({0, 1, 3, 4, 5, 2});
}

// src/models.py voxel_pooling with src/tools.py QuickCumsum's forward (the cumsum trick).
void TorchLss::Impl::pool(const Tensor& geom_in, const Tensor& x_in, float* bev) const {
  const std::int64_t B = 1;
  const std::int64_t Nprime = B * N * D * fH * fW;
  Tensor x = x_in.reshape({Nprime, C});
  Tensor geom_feats = geom_in.sub(bx.sub(dx.div(2.))).div(dx).to(at::kLong).view({Nprime, 3});
  Tensor batch_ix = at::full({Nprime / B, 1}, 0, kLong);  // B = 1: cat of one batch's indices
  geom_feats = at::cat({geom_feats, batch_ix}, 1);
  Tensor kept = geom_feats.select(1, 0).ge(0).bitwise_and(geom_feats.select(1, 0).lt(nx[0]))
                    .bitwise_and(geom_feats.select(1, 1).ge(0)).bitwise_and(geom_feats.select(1, 1).lt(nx[1]))
                    .bitwise_and(geom_feats.select(1, 2).ge(0)).bitwise_and(geom_feats.select(1, 2).lt(nx[2]));
  x = index0(x, kept);
  geom_feats = index0(geom_feats, kept);
  Tensor ranks = geom_feats.select(1, 0).mul(nx[1] * nx[2] * B)
                     .add(geom_feats.select(1, 1).mul(nx[2] * B))
                     .add(geom_feats.select(1, 2).mul(B))
                     .add(geom_feats.select(1, 3));
  Tensor sorts = ranks.argsort();
  x = index0(x, sorts);
  geom_feats = index0(geom_feats, sorts);
  ranks = index0(ranks, sorts);
  if (x.size(0) == 0) {  // no point in the grid (LSS's Python gives zeros too)
    at::from_blob(bev, {B, nx[2] * C, nx[0], nx[1]}, kFloat).zero_();
    return;
  }
  // QuickCumsum.forward
  x = x.cumsum(0);
  Tensor last = at::ones({x.size(0)}, at::TensorOptions().dtype(at::kBool));
  last.narrow(0, 0, x.size(0) - 1).copy_(ranks.narrow(0, 1, ranks.size(0) - 1).ne(ranks.narrow(0, 0, ranks.size(0) - 1)));
  x = index0(x, last);
  geom_feats = index0(geom_feats, last);
  x = at::cat({x.narrow(0, 0, 1), x.narrow(0, 1, x.size(0) - 1).sub(x.narrow(0, 0, x.size(0) - 1))});
  // griddify: final[b, :, z, x, y] = x, then collapse Z: cat(final.unbind(dim=2), 1), here
  // written straight into the caller's storage (the cat LSS runs anyway).
  Tensor final_ = at::zeros({B, C, nx[2], nx[0], nx[1]}, kFloat);
  c10::List<c10::optional<Tensor>> where;
  where.push_back(geom_feats.select(1, 3));
  where.push_back(c10::optional<Tensor>());
  where.push_back(geom_feats.select(1, 2));
  where.push_back(geom_feats.select(1, 0));
  where.push_back(geom_feats.select(1, 1));
  final_.index_put_(where, x);
  Tensor out = at::from_blob(bev, {B, nx[2] * C, nx[0], nx[1]}, kFloat);
  at::cat_out(out, final_.unbind(2), 1);
}

void TorchLss::get_geometry(const LssCameras& cams, float* geom) const {
  c10::InferenceMode guard;
  Tensor g = impl_->geometry(cams);
  at::from_blob(geom, g.sizes(), kFloat).copy_(g);
}

void TorchLss::forward(const LssCameras& cams, const float* depth_logits, const float* features, float* bev) const {
  c10::InferenceMode guard;
  const Impl& m = *impl_;
  Tensor geom = m.geometry(cams);
  Tensor depth = wrap(depth_logits, {m.N, m.D, m.fH, m.fW}).softmax(1);
  m.pool(geom, m.lift(depth, wrap(features, {m.N, m.C, m.fH, m.fW})), bev);
}

void TorchLss::forward_geom(const float* geom, const float* depth_logits, const float* features, float* bev) const {
  c10::InferenceMode guard;
  const Impl& m = *impl_;
  Tensor depth = wrap(depth_logits, {m.N, m.D, m.fH, m.fW}).softmax(1);
  m.pool(wrap(geom, {1, m.N, m.D, m.fH, m.fW, 3}), m.lift(depth, wrap(features, {m.N, m.C, m.fH, m.fW})), bev);
}

void TorchLss::lift_splat(const float* geom, const float* depth, const float* features, float* bev) const {
  c10::InferenceMode guard;
  const Impl& m = *impl_;
  m.pool(wrap(geom, {1, m.N, m.D, m.fH, m.fW, 3}),
         m.lift(wrap(depth, {m.N, m.D, m.fH, m.fW}), wrap(features, {m.N, m.C, m.fH, m.fW})), bev);
}

void TorchLss::voxel_pooling(const float* geom, const float* x, float* bev) const {
  c10::InferenceMode guard;
  const Impl& m = *impl_;
  m.pool(wrap(geom, {1, m.N, m.D, m.fH, m.fW, 3}), wrap(x, {1, m.N, m.D, m.fH, m.fW, m.C}), bev);
}

}  // namespace vdt_bench
