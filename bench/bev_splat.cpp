// bev: lift + splat on one thread at LSS's default configuration (6 cameras, D = 41, 8x22
// features, C = 64, a 200x200x1 grid) and at BEVDet's 256x704 input (D = 59, 16x44, C = 64, a
// 128x128x1 grid of 0.8 m over [-51.2, 51.2), HuangJunJie2017/BEVDet configs/bevdet/bevdet-r50.py
// grid_config). Ours: the SplatPlan (depth softmax + fused gather-sum, both output layouts, the
// full grid or only the occupied cells written) and the direct reference loop. The peer: LSS's
// lift + voxel_pooling (cumsum trick) ported to LibTorch (bench/torch_bev.hpp), on our geometry,
// when the build found LibTorch. The bound: the bytes a splat must move over the memory bandwidth
// measured here (memset / memcpy of 64 MiB, bench/bandwidth.hpp, as in bench/machine_limits.cpp).
// Results are checked against each other before anything is timed.
//
// The BEV grid (10 MB at the LSS configuration) fits this machine's last-level cache, so a
// benchmark that rewrites one grid runs from cache; the "cold output" rows write a different grid
// of a rotating set of 96 MiB each time, which is what the bandwidth bound is about.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include <catch2/catch.hpp>
#include <vdt/bev/camera.hpp>
#include <vdt/bev/geometry.hpp>
#include <vdt/bev/grid.hpp>
#include <vdt/bev/lift.hpp>
#include <vdt/bev/splat.hpp>
#include <vdt/bev/splat_plan.hpp>
#include <vdt/core/random.hpp>

#include "bandwidth.hpp"
#include "interleaved.hpp"

#if VDT_BENCH_HAVE_TORCH_BEV
#include "torch_bev.hpp"
#endif

namespace bev = vdt::bev;
using vdt::Span;

namespace {

struct Config {
  const char* name;
  bev::GridSpec grid;
  int channels;
};

Config lss_config() { return {"LSS 128x352, D=41, 200x200", bev::GridSpec{}, 64}; }

Config bevdet_config() {
  bev::GridSpec g;
  g.x = {-51.2, 51.2, 0.8};
  g.y = {-51.2, 51.2, 0.8};
  g.z = {-5.0, 3.0, 8.0};
  g.d = {1.0, 60.0, 1.0};
  g.final_h = 256;
  g.final_w = 704;
  return {"BEVDet 256x704, D=59, 128x128", g, 64};
}

// One configuration's inputs: the nuScenes rig with LSS's test-time augmentation, its geometry
// and trunc cells (as LSS voxelises), random logits and features.
struct Setup {
  Config cfg;
  bev::SplatShape shape;
  std::vector<bev::Camera<float>> cams;
  std::vector<float> geom, logits, depth, features, nhwc;
  std::vector<std::int32_t> cells;
  bev::OwnedSplatPlan lss, bevdet;

  explicit Setup(const Config& c) : cfg(c) {
    for (bev::Camera<float> cam : bev::nuscenes_rig<float>()) {
      bev::lss_test_augmentation(cam, 900, 1600, c.grid.final_h, c.grid.final_w);
      cams.push_back(cam);
    }
    shape = bev::splat_shape(c.grid, static_cast<int>(cams.size()), c.channels);
    REQUIRE(shape.check().is_ok());
    geom.resize(shape.points() * 3);
    cells.resize(shape.points());
    REQUIRE(bev::get_geometry(c.grid, Span<const bev::Camera<float>>(cams.data(), cams.size()), Span<float>(geom)).is_ok());
    REQUIRE(bev::voxel_cells(c.grid, bev::Voxelize::trunc, Span<const float>(geom), Span<std::int32_t>(cells)).is_ok());
    vdt::PhiloxStream rng(13);
    logits.resize(shape.points());
    features.resize(shape.feature_size());
    rng.fill_normal(logits.data(), logits.size());
    rng.fill_normal(features.data(), features.size());
    depth.resize(shape.points());
    nhwc.resize(shape.feature_size());
    REQUIRE(bev::depth_softmax(Span<const float>(logits), shape, Span<float>(depth)).is_ok());
    REQUIRE(lss.build(shape, bev::BevLayout::lss, Span<const std::int32_t>(cells)).is_ok());
    REQUIRE(bevdet.build(shape, bev::BevLayout::bevdet, Span<const std::int32_t>(cells)).is_ok());
  }

  // Softmax + transpose + plan splat: everything a frame costs after the plan is built.
  void lift_splat(const bev::SplatPlan& plan, float* out, bev::SplatWrite write = bev::SplatWrite::full) {
    REQUIRE(bev::depth_softmax(Span<const float>(logits), shape, Span<float>(depth)).is_ok());
    REQUIRE(plan.splat_nchw(Span<const float>(depth), Span<const float>(features), Span<float>(nhwc),
                            Span<float>(out, shape.bev_size()), write)
                .is_ok());
  }
};

double max_abs(const std::vector<float>& v) {
  double m = 0;
  for (float x : v) m = std::max(m, std::fabs(static_cast<double>(x)));
  return m;
}

void run(const Config& cfg) {
  Setup s(cfg);
  const bev::SplatShape& sh = s.shape;
  const std::size_t grid_bytes = sh.bev_size() * sizeof(float);
  // Bytes a splat must move at the least: read depth, features and the plan's two rank arrays per
  // kept point plus its intervals; write the grid once.
  const std::size_t read_bytes = (sh.points() + sh.feature_size()) * sizeof(float) +
                                 s.lss.plan().kept_points() * 2 * sizeof(std::int32_t) +
                                 s.lss.plan().intervals() * 3 * sizeof(std::int32_t);
  WARN(cfg.name << ": " << sh.points() << " frustum points, " << s.lss.plan().kept_points() << " in the grid, "
                << s.lss.plan().intervals() << " occupied cells of " << sh.cells() << "; grid " << grid_bytes
                << " bytes written, " << read_bytes << " bytes read");

  // Results first: plan == loop bit for bit (lss), bevdet == the transposed lss grid, and the
  // LibTorch LSS port within 1e-5 of the largest cell (its float32 prefix sums: docs/bev.md).
  std::vector<float> ours(sh.bev_size()), ref(sh.bev_size()), other(sh.bev_size());
  s.lift_splat(s.lss.plan(), ours.data());
  REQUIRE(bev::splat_reference(sh, Span<const std::int32_t>(s.cells), Span<const float>(s.depth),
                               Span<const float>(s.features), bev::BevLayout::lss, Span<float>(ref))
              .is_ok());
  CHECK(std::memcmp(ours.data(), ref.data(), grid_bytes) == 0);
  s.lift_splat(s.bevdet.plan(), other.data());
  bool transposed = true;
  for (std::size_t cell = 0; cell < sh.cells() && transposed; ++cell)
    for (std::size_t c = 0; c < static_cast<std::size_t>(sh.channels); ++c)
      transposed = transposed && other[bev::bev_index(sh, bev::BevLayout::bevdet, cell, c)] ==
                                     ours[bev::bev_index(sh, bev::BevLayout::lss, cell, c)];
  CHECK(transposed);

  const std::string tag = std::string(" [") + cfg.name + "]";
  BENCHMARK("vdt plan lss: softmax + splat" + tag) {
    s.lift_splat(s.lss.plan(), ours.data());
    return ours[0];
  };
  BENCHMARK("vdt plan lss: splat, depth given" + tag) {
    return s.lss.plan().splat_nchw(Span<const float>(s.depth), Span<const float>(s.features), Span<float>(s.nhwc),
                                   Span<float>(ours)).is_ok();
  };
  BENCHMARK("vdt plan lss: softmax + splat, occupied cells only" + tag) {
    s.lift_splat(s.lss.plan(), ours.data(), bev::SplatWrite::occupied_cells);
    return ours[0];
  };
  BENCHMARK("vdt plan bevdet: softmax + splat" + tag) {
    s.lift_splat(s.bevdet.plan(), other.data());
    return other[0];
  };
  BENCHMARK("vdt depth_softmax" + tag) {
    return bev::depth_softmax(Span<const float>(s.logits), sh, Span<float>(s.depth)).is_ok();
  };
  BENCHMARK("vdt reference loop, depth given" + tag) {
    return bev::splat_reference(sh, Span<const std::int32_t>(s.cells), Span<const float>(s.depth),
                                Span<const float>(s.features), bev::BevLayout::lss, Span<float>(ref)).is_ok();
  };
  BENCHMARK("vdt plan build (once per calibration)" + tag) {
    bev::OwnedSplatPlan p;
    return p.build(sh, bev::BevLayout::lss, Span<const std::int32_t>(s.cells)).is_ok();
  };

  // Cold output: a rotating set of grids of 96 MiB in all, so every frame writes memory that is
  // not in cache (the realistic case when the BEV encoder runs between two frames).
  // The grids start on 64-byte lines (as a Workspace's do), which the streamed bevdet writer needs.
  const std::size_t n_grids = std::max<std::size_t>(2, (std::size_t{96} << 20) / grid_bytes);
  const std::size_t stride = (sh.bev_size() + 15) / 16 * 16;
  std::vector<float> pool_storage(n_grids * stride + 16, 0.0f);
  const std::size_t misalign = reinterpret_cast<std::uintptr_t>(pool_storage.data()) % 64;
  float* const pool = pool_storage.data() + (misalign == 0 ? 0 : (64 - misalign) / sizeof(float));
  std::size_t next = 0;
  auto cold_grid = [&] { return pool + (next++ % n_grids) * stride; };
  auto last_grid = [&] { return pool + ((next - 1) % n_grids) * stride; };
  const auto cold = [&](const bev::SplatPlan& plan, bev::SplatWrite write) {
    float* out = cold_grid();
    s.lift_splat(plan, out, write);
    return out[0];
  };
  using bev::SplatWrite;
  BENCHMARK("vdt plan lss: softmax + splat, cold output" + tag) { return cold(s.lss.plan(), SplatWrite::full); };
  CHECK(std::memcmp(last_grid(), ours.data(), grid_bytes) == 0);
  BENCHMARK("vdt plan lss: softmax + splat, cold output, streamed" + tag) {
    return cold(s.lss.plan(), SplatWrite::streamed);
  };
  CHECK(std::memcmp(last_grid(), ours.data(), grid_bytes) == 0);
  BENCHMARK("vdt plan bevdet: softmax + splat, cold output" + tag) { return cold(s.bevdet.plan(), SplatWrite::full); };
  CHECK(std::memcmp(last_grid(), other.data(), grid_bytes) == 0);
  BENCHMARK("vdt plan bevdet: softmax + splat, cold output, streamed" + tag) {
    return cold(s.bevdet.plan(), SplatWrite::streamed);
  };
  CHECK(std::memcmp(last_grid(), other.data(), grid_bytes) == 0);
  BENCHMARK("memset of one grid, cold" + tag) {
    float* out = cold_grid();
    std::memset(out, 0, grid_bytes);
    return out[0];
  };
  // The cold rows again, in interleaved rounds (interleaved.hpp) at the end: the 1 ms target and
  // the memset are within the drift of this machine's speed. (LibTorch, 30x slower, is not.)
  std::vector<vdt_bench::Candidate> rounds = {
      {"vdt lss, streamed", [&] { cold(s.lss.plan(), SplatWrite::streamed); }},
      {"vdt bevdet, streamed", [&] { cold(s.bevdet.plan(), SplatWrite::streamed); }},
      {"vdt lss, full", [&] { cold(s.lss.plan(), SplatWrite::full); }},
      {"memset of one grid", [&] { std::memset(cold_grid(), 0, grid_bytes); }}};

#if VDT_BENCH_HAVE_TORCH_BEV
  vdt_bench::LssConfig tc = vdt_bench::LssConfig{};
  const bev::GridSpec& g = cfg.grid;
  const double bounds[4][3] = {{g.x.lower, g.x.upper, g.x.step}, {g.y.lower, g.y.upper, g.y.step},
                               {g.z.lower, g.z.upper, g.z.step}, {g.d.lower, g.d.upper, g.d.step}};
  double* dst[4] = {tc.xbound, tc.ybound, tc.zbound, tc.dbound};
  for (int i = 0; i < 4; ++i) std::copy(bounds[i], bounds[i] + 3, dst[i]);
  tc.final_h = g.final_h;
  tc.final_w = g.final_w;
  tc.downsample = g.downsample;
  tc.cams = sh.cameras;
  tc.channels = sh.channels;
  vdt_bench::TorchLss torch_lss(tc);
  REQUIRE(torch_lss.bev_size() == sh.bev_size());
  std::vector<float> peer(sh.bev_size());
  torch_lss.forward_geom(s.geom.data(), s.logits.data(), s.features.data(), peer.data());
  double diff = 0;
  for (std::size_t i = 0; i < peer.size(); ++i) diff = std::max(diff, std::fabs(static_cast<double>(peer[i]) - ours[i]));
  // The cumsum's error is u times the running prefix sum, a few 1e-6 of the largest cell here.
  WARN(cfg.name << ": max |vdt - LibTorch LSS| = " << diff << ", largest |cell| " << max_abs(peer));
  CHECK(diff <= 1e-5 * max_abs(peer));
  BENCHMARK("torch LSS: softmax + lift + voxel_pooling" + tag) {
    torch_lss.forward_geom(s.geom.data(), s.logits.data(), s.features.data(), peer.data());
    return peer[0];
  };
  BENCHMARK("torch LSS: lift + voxel_pooling, depth given" + tag) {
    torch_lss.lift_splat(s.geom.data(), s.depth.data(), s.features.data(), peer.data());
    return peer[0];
  };
#endif
  vdt_bench::interleave(std::string("softmax + splat, cold output [") + cfg.name + "]", rounds);
}

}  // namespace

TEST_CASE("bev lift + splat at the LSS configuration", "[bev][lss]") { run(lss_config()); }
TEST_CASE("bev lift + splat at the BEVDet 256x704 configuration", "[bev][bevdet]") { run(bevdet_config()); }

TEST_CASE("memory bandwidth for the bound, 64 MiB buffers", "[bev][bandwidth]") {
  vdt_bench::memory_bandwidth_64mib();
}
