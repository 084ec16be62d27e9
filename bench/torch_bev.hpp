// The LibTorch peer of vdt/bev's splat: Lift-Splat-Shoot's lift and voxel pooling, ported
// op for op to LibTorch 1.13 C++ (nv-tlabs/lift-splat-shoot src/models.py LiftSplatShoot
// create_frustum, get_geometry, get_cam_feats' lift, voxel_pooling; src/tools.py gen_dx_bx and
// QuickCumsum's forward, the cumsum trick). One thread (at::set_num_threads(1)), InferenceMode.
//
// No torch type appears here, so a benchmark can include this header without LibTorch's
// (a TU including <torch/torch.h> costs 23 s of CPU to compile here, torch_bev.cpp 6.5 s). Use it from CMake by
// linking the target `vdt_bench_torch_bev` (an OBJECT library, defined in bench/CMakeLists.txt
// only when Torch is found; it brings ${TORCH_LIBRARIES}), and in code:
//
//   vdt_bench::TorchLss lss(vdt_bench::LssConfig{});          // LSS's defaults: 6 cams, D 41, 8x22, C 64, 200x200
//   std::vector<float> geom(lss.geom_size()), bev(lss.bev_size());
//   lss.get_geometry(cams, geom.data());                       // once, or per frame (forward)
//   lss.forward_geom(geom.data(), logits, features, bev.data()); // softmax + lift + voxel_pooling
//
// Layouts (row-major, batch B = 1 dropped, as the reference cases of tools/gen_bev_reference.py):
//   rots (N,3,3) trans (N,3) intrins (N,3,3) post_rots (N,3,3) post_trans (N,3)
//   depth_logits / depth (N,D,fH,fW)   features (N,C,fH,fW)   lifted x (N,D,fH,fW,C)
//   geom (N,D,fH,fW,3) ego xyz         bev (Z*C, X, Y), channel z*C + c
// Voxelisation is LSS's `.long()` (trunc toward zero). Every call writes the whole bev.
// Errors (a bad config) throw std::exception (c10::Error); this is benchmark code.
//
// Timing caveat: like LSS, every call allocates its temporaries (the lifted features alone are
// 11 MB at the LSS config, 64 MB at BEVDet's). glibc serves blocks above its adaptive mmap
// threshold (at most 32 MiB) from fresh mappings, so a call may page-fault all of them in again;
// on the machine this was written on (~9 us per fault) that took the LSS config from 30 ms to
// 140-190 ms of CPU, depending on the allocator's state. To time LibTorch's work alone, run with
// MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=68719476736 MALLOC_TOP_PAD_=268435456 (glibc keeps
// freed memory; no fault after the first call), and say which numbers are which.
#pragma once

#include <cstddef>
#include <memory>

namespace vdt_bench {

// LSS's grid and sizes (src/train.py defaults; [lower, upper, step] bounds).
struct LssConfig {
  double xbound[3] = {-50.0, 50.0, 0.5};
  double ybound[3] = {-50.0, 50.0, 0.5};
  double zbound[3] = {-10.0, 10.0, 20.0};
  double dbound[3] = {4.0, 45.0, 1.0};
  int final_h = 128, final_w = 352, downsample = 16;
  int cams = 6, channels = 64;
};

// The BEVDet-R50 256x704 configuration at LSS's pipeline: D = 59 (dbound 1..60), 16x44 features,
// C = 64, a 128x128x1 grid of 0.8 m cells (HuangJunJie2017/BEVDet configs/bevdet/bevdet-r50.py).
LssConfig bevdet_config();

// The five per-camera arrays, LSS names.
struct LssCameras {
  const float* rots;
  const float* trans;
  const float* intrins;
  const float* post_rots;
  const float* post_trans;
};

class TorchLss {
 public:
  explicit TorchLss(const LssConfig& config);  // builds the frustum and dx/bx/nx once, as LSS's __init__
  ~TorchLss();
  TorchLss(const TorchLss&) = delete;
  TorchLss& operator=(const TorchLss&) = delete;

  int depth_bins() const;
  int feature_h() const;
  int feature_w() const;
  int nx() const;
  int ny() const;
  int nz() const;
  std::size_t depth_size() const;     // N*D*fH*fW
  std::size_t feature_size() const;   // N*C*fH*fW
  std::size_t geom_size() const;      // N*D*fH*fW*3
  std::size_t bev_size() const;       // Z*C*X*Y

  void frustum(float* out) const;     // (D,fH,fW,3)
  void get_geometry(const LssCameras& cams, float* geom) const;
  // LSS's whole forward up to the BEV: get_geometry, depth softmax, lift, voxel_pooling.
  void forward(const LssCameras& cams, const float* depth_logits, const float* features, float* bev) const;
  // The same given precomputed geometry (fixed calibration): softmax, lift, voxel_pooling.
  void forward_geom(const float* geom, const float* depth_logits, const float* features, float* bev) const;
  // The depth distribution given directly: lift, voxel_pooling.
  void lift_splat(const float* geom, const float* depth, const float* features, float* bev) const;
  // voxel_pooling alone on lifted features x (N,D,fH,fW,C).
  void voxel_pooling(const float* geom, const float* x, float* bev) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace vdt_bench
