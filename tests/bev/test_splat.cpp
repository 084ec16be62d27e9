// bev.splat: the lift (depth softmax, outer product), the direct splat loop, the SplatPlan, the
// multi-frame convenience; parity with tools/gen_bev_reference.py's LSS cases (torch 1.13) and
// BEVPoolv2's published golden vector.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/bev/splat_plan.hpp"
#include "vdt/core/random.hpp"
#include "vdt/io.hpp"

namespace {

using vdt::Errc;
using vdt::Span;
using vdt::Status;
using vdt::bev::BevLayout;
using vdt::bev::SplatPlan;
using vdt::bev::SplatShape;

bool contains(const Status& s, const char* text) { return std::string(s.message()).find(text) != std::string::npos; }

template <class S>
std::vector<S> normals(std::size_t n, std::uint64_t seed) {
  vdt::PhiloxStream rng(seed);
  std::vector<S> v(n);
  rng.fill_normal(v.data(), n);
  return v;
}

// Random cells: about a quarter dropped (-1), the rest over a few cells so intervals have many
// points, some cells left empty.
// A quarter of the points dropped, the rest on even cells (half the grid occupied at most), or
// (dense) every point on a random cell.
std::vector<std::int32_t> random_cells(const SplatShape& s, std::uint64_t seed, bool dense = false) {
  vdt::PhiloxStream rng(seed);
  std::vector<std::int32_t> c(s.points());
  const auto used = static_cast<std::uint32_t>(s.cells() / 2 + 1);
  for (auto& x : c) {
    if (dense) {
      x = static_cast<std::int32_t>(rng.next_u32() % s.cells());
    } else {
      x = rng.next_u32() % 4 == 0 ? -1 : static_cast<std::int32_t>(rng.next_u32() % used * 2 % s.cells());
    }
  }
  return c;
}

template <class S>
struct Frame {
  std::vector<S> depth, features_nchw, features_nhwc;
};

template <class S>
Frame<S> random_frame(const SplatShape& s, std::uint64_t seed) {
  Frame<S> f;
  const auto logits = normals<S>(s.points(), seed);
  f.depth.resize(s.points());
  REQUIRE(vdt::bev::depth_softmax(Span<const S>(logits), s, Span<S>(f.depth)).is_ok());
  f.features_nchw = normals<S>(s.feature_size(), seed + 1);
  f.features_nhwc.resize(s.feature_size());
  REQUIRE(vdt::bev::transpose_features(Span<const S>(f.features_nchw), s, Span<S>(f.features_nhwc)).is_ok());
  return f;
}

template <class S>
bool bitwise_equal(const std::vector<S>& a, const std::vector<S>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(S)) == 0;
}

}  // namespace

TEST_CASE("bev.splat: BEVPoolv2's golden vector (test_bev_pool_v2) through a plan built from its ranks") {
  // HuangJunJie2017/BEVDet mmdet3d/ops/bev_pool_v2/bev_pool.py test_bev_pool_v2: depth (B, N, D, H, W)
  // = (1, 1, 2, 2, 2), feat (1, 1, 2, 2, 2) = (B, N, H, W, C) of ones, output (B, Z, Y, X, C) =
  // (1, 1, 2, 2, 2); the published check is sum(out) == 4.4.
  const SplatShape shape{1, 2, 2, 2, 2, /*nx*/ 2, /*ny*/ 2, /*nz*/ 1};
  const float depth[] = {0.3f, 0.4f, 0.2f, 0.1f, 0.7f, 0.6f, 0.8f, 0.9f};
  const float feat[] = {1, 1, 1, 1, 1, 1, 1, 1};
  const std::int32_t ranks_depth[] = {0, 4, 1, 6}, ranks_feat[] = {0, 0, 1, 2}, ranks_bev[] = {0, 0, 1, 1};
  vdt::bev::OwnedSplatPlan owned;
  REQUIRE(owned.build_from_ranks(shape, BevLayout::bevdet, ranks_bev, ranks_depth, ranks_feat).is_ok());
  const SplatPlan& plan = owned.plan();
  CHECK(plan.intervals() == 2);
  CHECK(plan.interval_starts()[0] == 0);
  CHECK(plan.interval_starts()[1] == 2);
  CHECK(plan.interval_lengths()[0] == 2);
  CHECK(plan.interval_lengths()[1] == 2);
  float out[8];
  std::fill(out, out + 8, -1.0f);  // every element must be written, zeros included
  REQUIRE(plan.splat(Span<const float>(depth), Span<const float>(feat), Span<float>(out)).is_ok());
  double sum = 0;
  for (float v : out) sum += v;
  // 4.4 in exact arithmetic; each of the four written values is one float addition of two
  // float products of 1 (exact), so the float sum is within 4 ulp(1.2) of 4.4.
  CHECK(sum == doctest::Approx(4.4).epsilon(1e-6));
  // By hand from the ranks: cell 0 gets depth[0] + depth[4] = 0.3 + 0.7, cell 1 gets depth[1] +
  // depth[6] = 0.4 + 0.8, in both channels; cells 2 and 3 are empty.
  CHECK(out[0] == 0.3f + 0.7f);
  CHECK(out[1] == 0.3f + 0.7f);
  CHECK(out[2] == 0.4f + 0.8f);
  CHECK(out[3] == 0.4f + 0.8f);
  for (int i = 4; i < 8; ++i) CHECK(out[i] == 0.0f);
}

TEST_CASE("bev.splat: depth_softmax against a float64 softmax, in place, zero allocation") {
  const SplatShape s{3, 41, 8, 22, 1, 1, 1, 1};
  auto logits = normals<float>(s.points(), 7);
  for (std::size_t i = 0; i < logits.size(); i += 97) logits[i] *= 6.0f;  // a few large logits
  std::vector<float> depth(s.points());
  const auto counts = vdt::testing::count_allocations(
      [&] { REQUIRE(vdt::bev::depth_softmax(Span<const float>(logits), s, Span<float>(depth)).is_ok()); });
  CHECK(counts.total() == 0);
  const std::size_t hw = s.pixels_per_camera(), D = 41;
  double worst = 0, ymax = 0;
  for (std::size_t n = 0; n < 3; ++n) {
    for (std::size_t p = 0; p < hw; ++p) {
      auto at = [&](std::size_t d) { return n * D * hw + d * hw + p; };
      double mx = -1e300, sum = 0;
      for (std::size_t d = 0; d < D; ++d) mx = std::max(mx, static_cast<double>(logits[at(d)]));
      for (std::size_t d = 0; d < D; ++d) sum += std::exp(static_cast<double>(logits[at(d)]) - mx);
      double total = 0;
      for (std::size_t d = 0; d < D; ++d) {
        const double y = static_cast<double>(logits[at(d)]) - mx, ref = std::exp(y) / sum;
        ymax = std::max(ymax, -y);
        worst = std::max(worst, std::fabs(static_cast<double>(depth[at(d)]) - ref) / ref);
        total += static_cast<double>(depth[at(d)]);
      }
      CHECK(total == doctest::Approx(1.0).epsilon(D * 1.2e-7));  // D roundings of values <= 1
    }
  }
  // Relative error per bin, u = 2^-24: the rounded difference y = x - max carries u|y| into
  // exp's argument (relative u|y| after exp), exp itself ~2 ulp, the sum of D terms D u, the
  // division u: (|y|max + D + 4) u.
  const double bound = (ymax + 41 + 4) * 0x1p-24;
  MESSAGE("depth_softmax float: max relative error " << worst << ", bound " << bound);
  CHECK(worst <= bound);
  // In place (depth aliases the logits) gives the same bits.
  std::vector<float> inplace = logits;
  REQUIRE(vdt::bev::depth_softmax(Span<const float>(inplace), s, Span<float>(inplace)).is_ok());
  CHECK(bitwise_equal(inplace, depth));
}

TEST_CASE("bev.splat: the materialised outer product is LSS's (N, D, fH, fW, C) lift") {
  const SplatShape s{2, 3, 2, 5, 4, 1, 1, 1};
  const auto f = random_frame<double>(s, 11);
  std::vector<double> frustum(s.points() * 4);
  REQUIRE(vdt::bev::lift_outer_product(Span<const double>(f.depth), Span<const double>(f.features_nchw), s,
                                       Span<double>(frustum))
              .is_ok());
  // Element (n, d, h, w, c) against depth[n, d, h, w] * features[n, c, h, w] by explicit indices.
  for (std::size_t n = 0; n < 2; ++n)
    for (std::size_t d = 0; d < 3; ++d)
      for (std::size_t h = 0; h < 2; ++h)
        for (std::size_t w = 0; w < 5; ++w)
          for (std::size_t c = 0; c < 4; ++c) {
            const double want = f.depth[((n * 3 + d) * 2 + h) * 5 + w] * f.features_nchw[((n * 4 + c) * 2 + h) * 5 + w];
            CHECK(frustum[(((n * 3 + d) * 2 + h) * 5 + w) * 4 + c] == want);
            CHECK(f.features_nhwc[((n * 2 + h) * 5 + w) * 4 + c] == f.features_nchw[((n * 4 + c) * 2 + h) * 5 + w]);
          }
  // The splat of the outer product equals the reference's: sum of the materialised rows per cell.
  std::vector<std::int32_t> cells(s.points(), -1);
  cells[3] = 0;
  cells[17] = 0;
  cells[40] = 0;
  const SplatShape g{2, 3, 2, 5, 4, 1, 1, 1};
  std::vector<double> bev(g.bev_size());
  REQUIRE(vdt::bev::splat_reference(g, Span<const std::int32_t>(cells), Span<const double>(f.depth),
                                    Span<const double>(f.features_nchw), BevLayout::lss, Span<double>(bev))
              .is_ok());
  // The loop accumulates the cell's points in frustum order with detail::madd (fused exactly when
  // VDT_BEV_FUSED_MADD: Eigen's pmadd is, on x86 FMA and NEON), so the expected bits use the same operation: madd(d40, f40, madd(d17, f17,
  // d3 f3)); the first term is the rounded product, frustum row 3. Against the materialised rows'
  // unfused sum: equal without FMA; with it, u = 2^-53 and m = sum of the rows' |values|, each
  // side's two additions err by <= 2 u m and the rows' rounded products 17, 40 by <= u m: 5 u m,
  // and 6 u m covers the second-order terms.
  auto madd_row = [&](std::size_t p, std::size_t c, double acc) {
    const std::size_t hw = 10, n = p / 30;  // fH fW = 10 pixels, D fH fW = 30 points per camera
    return vdt::bev::detail::madd(f.depth[p], f.features_nchw[(n * 4 + c) * hw + p % hw], acc);
  };
  for (std::size_t c = 0; c < 4; ++c) {
    CHECK(bev[c] == madd_row(40, c, madd_row(17, c, frustum[3 * 4 + c])));
    const double rows = (frustum[3 * 4 + c] + frustum[17 * 4 + c]) + frustum[40 * 4 + c];
#if VDT_BEV_FUSED_MADD
    const double mag = std::fabs(frustum[3 * 4 + c]) + std::fabs(frustum[17 * 4 + c]) + std::fabs(frustum[40 * 4 + c]);
    CHECK(std::fabs(bev[c] - rows) <= 6 * 0x1p-53 * mag);
#else
    CHECK(bev[c] == rows);
#endif
  }
}

namespace {
// The plan against the reference loop on one shape, layout and scalar: bit for bit.
template <class S>
void plan_equals_reference(const SplatShape& s, BevLayout layout, std::uint64_t seed, bool dense = false) {
  const auto cells = random_cells(s, seed, dense);
  const auto f = random_frame<S>(s, seed + 100);
  std::vector<S> ref(s.bev_size()), got(s.bev_size(), S(-7)), ws(s.feature_size());
  REQUIRE(vdt::bev::splat_reference(s, Span<const std::int32_t>(cells), Span<const S>(f.depth),
                                    Span<const S>(f.features_nchw), layout, Span<S>(ref))
              .is_ok());
  vdt::bev::OwnedSplatPlan owned;
  REQUIRE(owned.build(s, layout, Span<const std::int32_t>(cells)).is_ok());
  const SplatPlan& plan = owned.plan();
  const auto counts = vdt::testing::count_allocations([&] {
    REQUIRE(plan.splat_nchw(Span<const S>(f.depth), Span<const S>(f.features_nchw), Span<S>(ws), Span<S>(got)).is_ok());
  });
  CHECK(counts.total() == 0);
  // Same per-cell summation order (frustum order, the stable sort's), same expression acc += d * f:
  // identical bits in float as in double.
  CHECK(bitwise_equal(got, ref));
  // Only the occupied cells written, into a grid that holds zeros elsewhere (this plan's last
  // output with the occupied cells spoiled): the same bits.
  std::vector<S> reuse = got;
  for (std::size_t k = 0; k < plan.intervals(); ++k) {
    const auto r = static_cast<std::size_t>(plan.ranks_bev()[static_cast<std::size_t>(plan.interval_starts()[k])]);
    for (std::size_t c = 0; c < static_cast<std::size_t>(s.channels); ++c) {
      reuse[layout == BevLayout::bevdet ? r * static_cast<std::size_t>(s.channels) + c
                                        : vdt::bev::bev_index(s, layout, r, c)] = S(-3);
    }
  }
  REQUIRE(plan.splat(Span<const S>(f.depth), Span<const S>(ws), Span<S>(reuse), vdt::bev::SplatWrite::occupied_cells)
              .is_ok());
  CHECK(bitwise_equal(reuse, ref));
  // Streamed: the same bits at every alignment of the grid (64-byte aligned storage, offset by 0
  // to 3 scalars: whole-line stores from the first line boundary, ordinary ones before it), over
  // stale values, without allocating; lss keeps the gathered values in the grid's tail meanwhile.
  std::vector<S> streamed(s.bev_size() + 64 / sizeof(S) + 3);
  const std::size_t misalign = reinterpret_cast<std::uintptr_t>(streamed.data()) % 64;
  S* base = streamed.data() + (misalign == 0 ? 0 : (64 - misalign) / sizeof(S));
  for (std::size_t offset = 0; offset < 4; ++offset) {
    CAPTURE(offset);
    std::fill(streamed.begin(), streamed.end(), S(-5));
    const auto streamed_counts = vdt::testing::count_allocations([&] {
      REQUIRE(plan.splat(Span<const S>(f.depth), Span<const S>(ws), Span<S>(base + offset, s.bev_size()),
                         vdt::bev::SplatWrite::streamed)
                  .is_ok());
    });
    CHECK(streamed_counts.total() == 0);
    CHECK(std::memcmp(base + offset, ref.data(), ref.size() * sizeof(S)) == 0);
    CHECK(base[offset + s.bev_size()] == S(-5));  // nothing past the grid
  }
  // Deterministic: a second run and a second build give the same bits and ranks.
  std::vector<S> again(s.bev_size());
  REQUIRE(plan.splat(Span<const S>(f.depth), Span<const S>(ws), Span<S>(again)).is_ok());
  CHECK(bitwise_equal(again, got));
  // Stable: within each interval, ranks_depth increases (frustum order); intervals are disjoint,
  // ascending and cover every kept point.
  std::size_t covered = 0, kept = 0;
  for (auto c : cells) kept += c >= 0 ? 1 : 0;
  CHECK(plan.kept_points() == kept);
  for (std::size_t k = 0; k < plan.intervals(); ++k) {
    const auto st = static_cast<std::size_t>(plan.interval_starts()[k]);
    const auto len = static_cast<std::size_t>(plan.interval_lengths()[k]);
    CHECK(st == covered);
    covered += len;
    if (k > 0) CHECK(plan.ranks_bev()[st] > plan.ranks_bev()[st - 1]);
    for (std::size_t i = st + 1; i < st + len; ++i) {
      CHECK(plan.ranks_bev()[i] == plan.ranks_bev()[st]);
      CHECK(plan.ranks_depth()[i] > plan.ranks_depth()[i - 1]);
    }
  }
  CHECK(covered == kept);
}
}  // namespace

TEST_CASE("bev.splat: the plan equals the reference loop bit for bit (float and double, both layouts)") {
  // C = 40 takes several of the gather's passes (eight, four and one packets, then scalars) at
  // every SIMD width: SSE2 float 32 + 4 + 4, double 16 + 16 + 8; AVX2 float 32 + 8, double
  // 32 + 4 + 4; AVX-512 float 16 + 16 + 8 scalars.
  // nz = 3 exercises the z * C + c folding.
  const SplatShape multi_z{2, 5, 3, 4, 40, 7, 5, 3};
  const SplatShape lss_like{2, 6, 4, 6, 64, 30, 40, 1};
  for (BevLayout layout : {BevLayout::lss, BevLayout::bevdet}) {
    CAPTURE(vdt::bev::to_string(layout));
    plan_equals_reference<float>(multi_z, layout, 1);
    plan_equals_reference<double>(multi_z, layout, 2);
    plan_equals_reference<float>(lss_like, layout, 3);
    plan_equals_reference<double>(lss_like, layout, 4);
  }
  // C = 2100: the lss writer gathers 256 channels per pass (its stack batch holds 16 cells of 256).
  plan_equals_reference<float>(SplatShape{1, 2, 2, 2, 2100, 3, 2, 2}, BevLayout::lss, 5);
  // Streamed writers (lss_like above streams in blocks of at least 64 ranks, 32 in double, grown
  // while their occupied cells fit the stack: about 300 ranks, the last block partial). lss
  // streams planes of whole lines with at most 256 float / 128 double channels; bevdet, C a whole
  // number of packets. Here, where they fall back to the ordinary writers: C = 2100 on one z
  // level, and 240 points on 35 cells; and where they stream: 48 cells nearly all occupied (whole
  // groups of 8) with C = 24 (one partial block of 160 ranks; a transpose of 24 channels), and
  // C = 256 float / 128 double (blocks of 16 ranks, the fewest).
  for (BevLayout layout : {BevLayout::lss, BevLayout::bevdet}) {
    CAPTURE(vdt::bev::to_string(layout));
    plan_equals_reference<float>(SplatShape{1, 2, 2, 2, 2100, 3, 2, 1}, layout, 6);
    plan_equals_reference<float>(SplatShape{2, 8, 3, 5, 24, 5, 7, 1}, layout, 7, true);
    plan_equals_reference<double>(SplatShape{2, 8, 3, 5, 24, 5, 7, 1}, layout, 8, true);
    plan_equals_reference<float>(SplatShape{2, 8, 3, 5, 24, 8, 6, 1}, layout, 9, true);
    plan_equals_reference<double>(SplatShape{2, 8, 3, 5, 24, 8, 6, 1}, layout, 10, true);
    plan_equals_reference<float>(SplatShape{1, 4, 4, 4, 256, 8, 4, 1}, layout, 11);
    plan_equals_reference<double>(SplatShape{1, 4, 4, 4, 128, 8, 4, 1}, layout, 12);
  }
}

TEST_CASE("bev.splat: the caller-storage plan (static storage, no allocation in build or splat)") {
  constexpr SplatShape s{1, 4, 2, 3, 8, 4, 4, 1};
  static_assert(SplatPlan::storage_size(s) == 3 * 24 + 2 * 16 + 17, "storage_size is constexpr");
  static std::int32_t storage[SplatPlan::storage_size(s)];
  static float bev[s.bev_size()];
  const auto cells = random_cells(s, 9);
  const auto f = random_frame<float>(s, 10);
  SplatPlan plan;
  const auto counts = vdt::testing::count_allocations([&] {
    REQUIRE(SplatPlan::build(s, BevLayout::lss, Span<const std::int32_t>(cells), Span<std::int32_t>(storage), plan).is_ok());
    REQUIRE(plan.splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(bev)).is_ok());
  });
  CHECK(counts.total() == 0);
  std::vector<float> ref(s.bev_size());
  REQUIRE(vdt::bev::splat_reference(s, Span<const std::int32_t>(cells), Span<const float>(f.depth),
                                    Span<const float>(f.features_nchw), BevLayout::lss, Span<float>(ref))
              .is_ok());
  CHECK(std::memcmp(ref.data(), bev, sizeof bev) == 0);
}

TEST_CASE("bev.splat: a failed rebuild of an owned plan leaves the previous plan working") {
  // A larger shape forces new storage; the rebuild fails on a cell out of range, and the old plan
  // must still splat what it did (under ASan a plan left pointing into freed storage fails here).
  const SplatShape s{2, 3, 2, 4, 5, 3, 3, 1}, bigger{3, 3, 2, 4, 5, 3, 3, 1};
  const auto cells = random_cells(s, 31);
  const auto f = random_frame<float>(s, 32);
  vdt::bev::OwnedSplatPlan owned;
  REQUIRE(owned.build(s, BevLayout::lss, Span<const std::int32_t>(cells)).is_ok());
  std::vector<float> before(s.bev_size()), after(s.bev_size());
  REQUIRE(owned.plan().splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(before)).is_ok());
  auto bad = random_cells(bigger, 33);
  bad[5] = static_cast<std::int32_t>(bigger.cells());  // one past the grid
  CHECK_FALSE(owned.build(bigger, BevLayout::lss, Span<const std::int32_t>(bad)).is_ok());
  const std::int32_t ranks[] = {0, 1};
  CHECK_FALSE(owned.build_from_ranks(bigger, BevLayout::lss, Span<const std::int32_t>(ranks), Span<const std::int32_t>(ranks),
                                     Span<const std::int32_t>(ranks, 1))
                  .is_ok());
  REQUIRE(owned.plan().splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(after)).is_ok());
  CHECK(bitwise_equal(before, after));
}

TEST_CASE("bev.splat: bad input is refused with a Status naming what and where") {
  const SplatShape s{2, 3, 2, 4, 5, 3, 3, 1};
  const auto cells = random_cells(s, 21);
  auto f = random_frame<float>(s, 22);
  std::vector<float> bev(s.bev_size()), ws(s.feature_size());
  vdt::bev::OwnedSplatPlan owned;
  REQUIRE(owned.build(s, BevLayout::lss, Span<const std::int32_t>(cells)).is_ok());
  const SplatPlan& plan = owned.plan();
  auto run = [&] {
    return plan.splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(bev));
  };
  auto run_ref = [&] {
    return vdt::bev::splat_reference(s, Span<const std::int32_t>(cells), Span<const float>(f.depth),
                                     Span<const float>(f.features_nchw), BevLayout::lss, Span<float>(bev));
  };
  SUBCASE("NaN depth names camera, bin and pixel") {
    // point (n 1, d 2, h 1, w 3) = ((1 * 3 + 2) * 2 + 1) * 4 + 3
    f.depth[((1 * 3 + 2) * 2 + 1) * 4 + 3] = std::nanf("");
    for (const Status& st : {run(), run_ref()}) {
      CHECK(st.code() == Errc::not_finite);
      CHECK_MESSAGE(contains(st, "depth: camera 1, bin 2, pixel (1, 3) is nan"), st.message());
    }
  }
  SUBCASE("infinite features name camera, channel and pixel") {
    f.features_nhwc[((1 * 2 + 0) * 4 + 2) * 5 + 4] = INFINITY;  // (n 1, h 0, w 2, c 4)
    f.features_nchw[((1 * 5 + 4) * 2 + 0) * 4 + 2] = INFINITY;
    const Status a = run(), b = run_ref();
    CHECK(a.code() == Errc::not_finite);
    CHECK_MESSAGE(contains(a, "features_nhwc: camera 1, channel 4, pixel (0, 2) is inf"), a.message());
    CHECK_MESSAGE(contains(b, "features_nchw: camera 1, channel 4, pixel (0, 2) is inf"), b.message());
  }
  SUBCASE("NaN logits in depth_softmax") {
    auto logits = normals<float>(s.points(), 3);
    logits[5] = std::nanf("");
    std::vector<float> d(s.points());
    const Status st = vdt::bev::depth_softmax(Span<const float>(logits), s, Span<float>(d));
    CHECK(st.code() == Errc::not_finite);
    CHECK_MESSAGE(contains(st, "depth_logits: camera 0, bin 0, pixel (1, 1)"), st.message());
  }
  SUBCASE("wrong span sizes") {
    f.depth.pop_back();
    const Status a = run();
    CHECK(a.code() == Errc::shape_mismatch);
    CHECK_MESSAGE(contains(a, "depth has 47 elements"), a.message());
    f.depth.push_back(0.5f);
    f.features_nhwc.push_back(0.5f);
    const Status b = run();
    CHECK(b.code() == Errc::shape_mismatch);
    CHECK_MESSAGE(contains(b, "features_nhwc has 81 elements"), std::string(b.message()));
    std::vector<std::int32_t> short_cells(cells.begin(), cells.end() - 1);
    const Status c = vdt::bev::splat_reference(s, Span<const std::int32_t>(short_cells), Span<const float>(f.depth),
                                               Span<const float>(f.features_nchw), BevLayout::lss, Span<float>(bev));
    CHECK(c.code() == Errc::shape_mismatch);
    CHECK_MESSAGE(contains(c, "cells has 47 elements"), c.message());
  }
  SUBCASE("output storage smaller than the grid") {
    std::vector<float> small(s.bev_size() - 1);
    const Status st = plan.splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(small));
    CHECK(st.code() == Errc::capacity_exceeded);
    CHECK_MESSAGE(contains(st, "bev: the storage holds 44 scalars, the 3 x 3 x 1 grid of 5 channels needs 45"),
                  st.message());
  }
  SUBCASE("plan storage too small, cells out of range, bad ranks, bad shape, unbuilt plan") {
    std::vector<std::int32_t> storage(SplatPlan::storage_size(s) - 1);
    SplatPlan p;
    Status st = SplatPlan::build(s, BevLayout::lss, Span<const std::int32_t>(cells), Span<std::int32_t>(storage), p);
    CHECK(st.code() == Errc::capacity_exceeded);
    CHECK(contains(st, "SplatPlan::storage_size"));
    auto bad = cells;
    bad[((1 * 3 + 0) * 2 + 1) * 4 + 2] = 9;  // 3 x 3 x 1 = 9 cells: index 9 is outside
    storage.resize(SplatPlan::storage_size(s));
    st = SplatPlan::build(s, BevLayout::lss, Span<const std::int32_t>(bad), Span<std::int32_t>(storage), p);
    CHECK(st.code() == Errc::out_of_range);
    CHECK_MESSAGE(contains(st, "(camera 1, bin 0, pixel (1, 2)) has cell 9, outside [-1, 9)"), st.message());
    const std::int32_t rb[] = {0, 9}, rd[] = {0, 1}, rf[] = {0, 1};
    st = SplatPlan::build_from_ranks(s, BevLayout::bevdet, rb, rd, rf, Span<std::int32_t>(storage), p);
    CHECK(st.code() == Errc::out_of_range);
    CHECK_MESSAGE(contains(st, "ranks_bev[1] is 9, outside [0, 9)"), st.message());
    const std::int32_t rf_bad[] = {0, 16};  // 2 cameras x 2 x 4 = 16 pixels
    st = SplatPlan::build_from_ranks(s, BevLayout::bevdet, Span<const std::int32_t>(rd), rd, rf_bad,
                                     Span<std::int32_t>(storage), p);
    CHECK_MESSAGE(contains(st, "ranks_feat[1] is 16, outside [0, 16)"), st.message());
    const std::int32_t rd_short[] = {0};
    st = SplatPlan::build_from_ranks(s, BevLayout::bevdet, Span<const std::int32_t>(rd), rd_short, rf,
                                     Span<std::int32_t>(storage), p);
    CHECK(st.code() == Errc::shape_mismatch);
    SplatShape zero = s;
    zero.channels = 0;
    st = SplatPlan::build(zero, BevLayout::lss, Span<const std::int32_t>(cells), Span<std::int32_t>(storage), p);
    CHECK(st.code() == Errc::invalid_argument);
    CHECK(contains(st, "channels is 0"));
    SplatPlan unbuilt;
    st = unbuilt.splat(Span<const float>(f.depth), Span<const float>(f.features_nhwc), Span<float>(bev));
    CHECK(st.code() == Errc::invalid_argument);
    CHECK(contains(st, "not built"));
  }
}

// ---- parity with tools/gen_bev_reference.py (LSS voxel_pooling in torch 1.13 float32) ----------

namespace {
struct BevCase {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<64> st;
  SplatShape shape;

  static std::unique_ptr<BevCase> open(const char* name) {
    auto c = std::make_unique<BevCase>();
    const std::string path = std::string(VDT_GENERATED_DIR) + "/bev/" + name + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: bev.generate_reference writes " << path);
    c->file = std::move(*f);
    const Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    const auto* depth = c->info("depth_logits");
    const auto* feat = c->info("features");
    const auto* bev = c->info("bev");
    const auto as_int = [](std::uint64_t v) { return static_cast<int>(v); };
    c->shape = SplatShape{as_int(depth->shape[0]), as_int(depth->shape[1]), as_int(depth->shape[2]),
                          as_int(depth->shape[3]), as_int(feat->shape[1]), as_int(bev->shape[1]),
                          as_int(bev->shape[2]), as_int(bev->shape[0] / feat->shape[1])};
    return c;
  }
  const vdt::io::TensorInfo* info(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    return t;
  }
  template <class T>
  std::vector<T> get(const char* name) const {
    const auto* t = info(name);
    std::vector<T> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
};

void check_case(const char* name) {
  CAPTURE(std::string(name));
  const auto c = BevCase::open(name);
  const SplatShape& s = c->shape;
  REQUIRE(s.check().is_ok());
  const auto logits = c->get<float>("depth_logits");
  const auto features = c->get<float>("features");
  const auto torch_depth = c->get<float>("depth");
  const auto cells = c->get<std::int32_t>("cells");
  const auto bev = c->get<float>("bev");
  const auto direct = c->get<double>("bev_direct");
  const auto torch_bound = c->get<float>("bev_bound");

  // Our softmax against torch's: both within (|y|max + D + 4) u of the exact softmax (see the
  // depth_softmax case), so within twice that of each other; |y|max = the largest max - x over
  // each pixel's D logits.
  double ymax = 0;
  {
    const std::size_t hw = s.pixels_per_camera(), D = static_cast<std::size_t>(s.depth_bins);
    for (std::size_t n = 0; n < static_cast<std::size_t>(s.cameras); ++n) {
      for (std::size_t p = 0; p < hw; ++p) {
        double mx = -1e300, mn = 1e300;
        for (std::size_t d = 0; d < D; ++d) {
          const double x = static_cast<double>(logits[(n * D + d) * hw + p]);
          mx = std::max(mx, x);
          mn = std::min(mn, x);
        }
        ymax = std::max(ymax, mx - mn);
      }
    }
  }
  std::vector<float> depth(s.points());
  REQUIRE(vdt::bev::depth_softmax(Span<const float>(logits), s, Span<float>(depth)).is_ok());
  double softmax_err = 0;
  for (std::size_t i = 0; i < depth.size(); ++i) {
    softmax_err = std::max(softmax_err, std::fabs(static_cast<double>(depth[i]) - torch_depth[i]) / torch_depth[i]);
  }
  CHECK(softmax_err <= 2 * (ymax + s.depth_bins + 4) * 0x1p-24);

  // Ours on torch's depth, so the comparison isolates the splat: the plan (lss layout, trunc
  // cells as LSS voxelises) and the reference loop, in float.
  vdt::bev::OwnedSplatPlan owned;
  REQUIRE(owned.build(s, BevLayout::lss, Span<const std::int32_t>(cells)).is_ok());
  std::vector<float> ours(s.bev_size()), ws(s.feature_size()), ref(s.bev_size());
  REQUIRE(owned.plan()
              .splat_nchw(Span<const float>(torch_depth), Span<const float>(features), Span<float>(ws), Span<float>(ours))
              .is_ok());
  REQUIRE(vdt::bev::splat_reference(s, Span<const std::int32_t>(cells), Span<const float>(torch_depth),
                                    Span<const float>(features), BevLayout::lss, Span<float>(ref))
              .is_ok());
  CHECK(bitwise_equal(ours, ref));

  // Per-cell scales. run_abs = sum over the cell's points of |d f| (our recursive sum's error is at
  // most (k + 1) u run_abs for k points: k additions and the products' roundings); mass = the
  // sum of |d f| over the whole (z, c) plane, a lower bound of the magnitude LSS's prefix sum for
  // channel c reaches (that prefix runs over all z slices; equal when nz = 1).
  const std::size_t C = static_cast<std::size_t>(s.channels), hw = s.pixels_per_camera(),
                    D = static_cast<std::size_t>(s.depth_bins);
  std::vector<double> run_abs(s.bev_size(), 0.0), mass(C * static_cast<std::size_t>(s.nz), 0.0);
  std::vector<int> run_len(s.cells(), 0);
  for (std::size_t p = 0; p < s.points(); ++p) {
    if (cells[p] < 0) continue;
    const auto cell = static_cast<std::size_t>(cells[p]);
    ++run_len[cell];
    const std::size_t n = p / (D * hw), pix = p % hw;
    for (std::size_t ch = 0; ch < C; ++ch) {
      const double v = std::fabs(static_cast<double>(torch_depth[p]) * features[(n * C + ch) * hw + pix]);
      const std::size_t o = vdt::bev::bev_index(s, BevLayout::lss, cell, ch);
      run_abs[o] += v;
      mass[o / (static_cast<std::size_t>(s.nx) * static_cast<std::size_t>(s.ny))] += v;
    }
  }
  double ours_err = 0, torch_err = 0, ours_sum = 0, torch_sum = 0, worst_vs_torch = 0;
  std::size_t ours_better = 0, torch_better = 0, over_own = 0, over_1e5 = 0, over_pair = 0;
  const std::size_t plane = static_cast<std::size_t>(s.nx) * static_cast<std::size_t>(s.ny);
  for (std::size_t i = 0; i < s.bev_size(); ++i) {
    const double e_ours = std::fabs(static_cast<double>(ours[i]) - direct[i]);
    const double e_torch = std::fabs(static_cast<double>(bev[i]) - direct[i]);
    const std::size_t cell = [&] {  // (z*C + c, x, y) -> cell (x*ny + y)*nz + z
      const std::size_t zc = i / plane, xy = i % plane;
      return xy * static_cast<std::size_t>(s.nz) + zc / C;
    }();
    // Ours against the exact (float64) sum: recursive summation, (k + 1) u run_abs.
    over_own += e_ours <= (run_len[cell] + 1) * 0x1p-24 * run_abs[i] ? 0 : 1;
    // The criterion, ours against torch's float32 cumsum bev, 1e-5: relative to the cell's
    // (z, c) plane's |product| mass, a lower bound of the prefix sums whose difference is the cell
    // (the cumsum error of a cell is u (|X_end| + |X_before|)). Not relative to the cell: its value
    // can cancel to 0, and torch's own bev misses 1e-5 of |bev_direct| in 31 % of lss_default's
    // non-zero cells (docs/bev.md). Tighter and case-specific: within torch's own bound
    // (bev_bound, from its prefix sums) plus ours.
    const double diff = std::fabs(static_cast<double>(ours[i]) - static_cast<double>(bev[i]));
    worst_vs_torch = std::max(worst_vs_torch, diff / mass[i / plane]);
    over_1e5 += diff <= 1e-5 * mass[i / plane] ? 0 : 1;
    over_pair += diff <= static_cast<double>(torch_bound[i]) + (run_len[cell] + 1) * 0x1p-24 * run_abs[i] ? 0 : 1;
    ours_err = std::max(ours_err, e_ours);
    torch_err = std::max(torch_err, e_torch);
    ours_sum += e_ours;
    torch_sum += e_torch;
    ours_better += e_ours < e_torch ? 1 : 0;
    torch_better += e_torch < e_ours ? 1 : 0;
  }
  MESSAGE(std::string(name) << ": max |ours - bev_direct| " << ours_err << ", max |torch cumsum - bev_direct| " << torch_err
               << "; summed " << ours_sum << " vs " << torch_sum << "; cells where ours is closer " << ours_better
               << ", torch closer " << torch_better << "; max |ours - torch| / (z, c) plane mass " << worst_vs_torch
               << "; occupied cells " << owned.plan().intervals() << " of " << s.cells());
  CHECK(over_own == 0);   // cells where ours exceeds its own recursive-summation bound
  CHECK(over_1e5 == 0);   // cells where ours and torch differ by more than 1e-5 of the (z, c) plane's mass
  CHECK(over_pair == 0);  // cells past torch's cumsum bound plus ours
  // The direct sum is the more accurate one: its largest and its total error are below the
  // cumsum's (whose error grows with the running prefix, not with the cell's own points).
  CHECK(ours_err < torch_err);
  CHECK(ours_sum < torch_sum);

  // In double the plan and the loop agree bit for bit, and both are within (k + 1) 2^-53 run_abs
  // of bev_direct (float64 products of float inputs are exact; the sums round).
  std::vector<double> depth64(torch_depth.begin(), torch_depth.end()), feat64(features.begin(), features.end());
  std::vector<double> plan64(s.bev_size()), ref64(s.bev_size()), ws64(s.feature_size());
  vdt::bev::OwnedSplatPlan owned64;
  REQUIRE(owned64.build(s, BevLayout::bevdet, Span<const std::int32_t>(cells)).is_ok());
  REQUIRE(owned.plan()
              .splat_nchw(Span<const double>(depth64), Span<const double>(feat64), Span<double>(ws64), Span<double>(plan64))
              .is_ok());
  REQUIRE(vdt::bev::splat_reference(s, Span<const std::int32_t>(cells), Span<const double>(depth64),
                                    Span<const double>(feat64), BevLayout::lss, Span<double>(ref64))
              .is_ok());
  CHECK(bitwise_equal(plan64, ref64));
  double worst64 = 0;
  std::size_t over64 = 0;
  for (std::size_t i = 0; i < s.bev_size(); ++i) {
    const std::size_t zc = i / plane, xy = i % plane, cell = xy * static_cast<std::size_t>(s.nz) + zc / C;
    const double e = std::fabs(plan64[i] - direct[i]);
    over64 += e <= (run_len[cell] + 1) * 0x1p-53 * run_abs[i] ? 0 : 1;
    worst64 = std::max(worst64, e);
  }
  CHECK(over64 == 0);
  MESSAGE(std::string(name) << ": double plan, max |plan - bev_direct| " << worst64);
  // The bevdet layout holds the same values, transposed: (Z*C, X, Y) -> (Z, Y, X, C).
  std::vector<double> bevdet(s.bev_size());
  REQUIRE(owned64.plan()
              .splat_nchw(Span<const double>(depth64), Span<const double>(feat64), Span<double>(ws64), Span<double>(bevdet))
              .is_ok());
  bool same = true;
  for (std::size_t cell = 0; cell < s.cells() && same; ++cell)
    for (std::size_t ch = 0; ch < C; ++ch)
      same = same && bevdet[vdt::bev::bev_index(s, BevLayout::bevdet, cell, ch)] ==
                         plan64[vdt::bev::bev_index(s, BevLayout::lss, cell, ch)];
  CHECK(same);
}
}  // namespace

TEST_CASE("bev.splat: parity with LSS voxel_pooling (torch 1.13, QuickCumsum), trunc cells") {
  for (const char* name : {"lss_default", "augmented", "multi_z", "small", "front_only"}) check_case(name);
}

// ---- multi-frame: a static scene seen from two ego poses ------------------------------------------

namespace {
// Four pillars (vertical cylinders, radius 1.5 m) standing in the current ego frame.
constexpr double kPillarX[4] = {14.0, -9.0, -7.0, 1.0}, kPillarY[4] = {3.0, 11.0, -14.0, 19.0}, kRadius = 1.5;

// A frame's depth and features, rendered in that frame's own ego coordinates (uncompensated
// geometry): each pixel's ray stops at its first frustum point inside a pillar, depth one-hot at
// that bin, feature = one-hot of the pillar (channel k). Pixels that hit nothing carry zero depth.
// pillar_x / pillar_y are the pillars in that frame's ego coordinates.
void render(const vdt::bev::GridSpec& grid, const std::vector<vdt::bev::Camera<double>>& cams, const double* pillar_x,
            const double* pillar_y, std::vector<double>& depth, std::vector<double>& feat) {
  const SplatShape s = vdt::bev::splat_shape(grid, static_cast<int>(cams.size()), 4);
  std::vector<double> pts(s.points() * 3);
  REQUIRE(vdt::bev::get_geometry(grid, Span<const vdt::bev::Camera<double>>(cams.data(), cams.size()), Span<double>(pts))
              .is_ok());
  depth.assign(s.points(), 0.0);
  feat.assign(s.feature_size(), 0.0);
  const std::size_t hw = s.pixels_per_camera(), D = static_cast<std::size_t>(s.depth_bins);
  for (std::size_t n = 0; n < cams.size(); ++n) {
    for (std::size_t px = 0; px < hw; ++px) {
      for (std::size_t d = 0; d < D; ++d) {
        const std::size_t p = (n * D + d) * hw + px;
        int hit = -1;
        for (int k = 0; k < 4; ++k) {
          if (std::hypot(pts[3 * p] - pillar_x[k], pts[3 * p + 1] - pillar_y[k]) < kRadius) hit = k;
        }
        if (hit < 0) continue;
        depth[p] = 1.0;
        feat[(n * 4 + static_cast<std::size_t>(hit)) * hw + px] = 1.0;
        break;
      }
    }
  }
}

// Centroid (x, y in metres, cell centres of the floor grid) and mass of channel k of an lss grid.
struct Blob {
  double x = 0, y = 0, mass = 0, far = 0;  // far: the largest distance of a non-zero cell from the pillar
};
Blob blob(const vdt::bev::GridSpec& g, const std::vector<double>& bev, int k) {
  Blob b;
  const int nx = g.nx(), ny = g.ny();
  for (int ix = 0; ix < nx; ++ix)
    for (int iy = 0; iy < ny; ++iy) {
      const double v = bev[(static_cast<std::size_t>(k) * static_cast<std::size_t>(nx) + static_cast<std::size_t>(ix)) *
                               static_cast<std::size_t>(ny) +
                           static_cast<std::size_t>(iy)];
      if (v == 0) continue;
      const double x = g.x.lower + (ix + 0.5) * g.x.step, y = g.y.lower + (iy + 0.5) * g.y.step;
      b.x += v * x;
      b.y += v * y;
      b.mass += v;
      b.far = std::max(b.far, std::hypot(x - kPillarX[k], y - kPillarY[k]));
    }
  if (b.mass > 0) {
    b.x /= b.mass;
    b.y /= b.mass;
  }
  return b;
}
}  // namespace

TEST_CASE("bev.splat: two ego poses of a static scene land on the same objects' cells once compensated (stack_frames)") {
  using Cam = vdt::bev::Camera<double>;
  const vdt::bev::GridSpec grid;  // LSS's: 200 x 200 x 1 cells of 0.5 m, D = 41, 8 x 22 features
  std::vector<Cam> rig;
  for (Cam c : vdt::bev::nuscenes_rig<double>()) {
    vdt::bev::lss_test_augmentation(c, 900, 1600, grid.final_h, grid.final_w);
    rig.push_back(c);
  }
  // The past frame: the ego was 4 m behind and 1 m to the right, yawed by 10 degrees. (R, t) maps
  // past-ego coordinates into current-ego ones; the pillars in past-ego coordinates are R^T (W - t).
  const double yaw = 10.0 * 3.14159265358979323846 / 180.0;
  vdt::bev::Mat3<double> R;
  R << std::cos(yaw), -std::sin(yaw), 0, std::sin(yaw), std::cos(yaw), 0, 0, 0, 1;
  const vdt::bev::Vec3<double> t(-4.0, -1.0, 0.0);
  double past_x[4], past_y[4];
  for (int k = 0; k < 4; ++k) {
    const vdt::bev::Vec3<double> w(kPillarX[k], kPillarY[k], 0.0), q = R.transpose() * (w - t);
    past_x[k] = q.x();
    past_y[k] = q.y();
  }
  std::vector<double> depth_now, feat_now, depth_past, feat_past;
  render(grid, rig, kPillarX, kPillarY, depth_now, feat_now);
  render(grid, rig, past_x, past_y, depth_past, feat_past);

  // Both frames as one rig of 12 cameras: [current (identity), past (R, t)].
  std::vector<Cam> frames(rig);
  frames.insert(frames.end(), rig.begin(), rig.end());
  const vdt::bev::Mat3<double> rots[2] = {vdt::bev::Mat3<double>::Identity(), R};
  const vdt::bev::Vec3<double> trans[2] = {vdt::bev::Vec3<double>::Zero(), t};
  std::vector<Cam> stacked(12);
  REQUIRE(vdt::bev::stack_frames(Span<const Cam>(frames.data(), 12), 6, Span<const vdt::bev::Mat3<double>>(rots),
                                 Span<const vdt::bev::Vec3<double>>(trans), Span<Cam>(stacked.data(), 12))
              .is_ok());
  auto splat_cams = [&](const Cam* cams, std::size_t n, const std::vector<double>& depth, const std::vector<double>& feat) {
    const SplatShape s = vdt::bev::splat_shape(grid, static_cast<int>(n), 4);
    std::vector<double> pts(s.points() * 3), bev(s.bev_size());
    std::vector<std::int32_t> cells(s.points());
    REQUIRE(vdt::bev::get_geometry(grid, Span<const Cam>(cams, n), Span<double>(pts)).is_ok());
    REQUIRE(vdt::bev::voxel_cells(grid, vdt::bev::Voxelize::floor, Span<const double>(pts), Span<std::int32_t>(cells)).is_ok());
    vdt::bev::OwnedSplatPlan plan;
    REQUIRE(plan.build(s, BevLayout::lss, Span<const std::int32_t>(cells)).is_ok());
    std::vector<double> ws(s.feature_size());
    REQUIRE(plan.plan().splat_nchw(Span<const double>(depth), Span<const double>(feat), Span<double>(ws), Span<double>(bev)).is_ok());
    return bev;
  };
  const auto now = splat_cams(stacked.data(), 6, depth_now, feat_now);
  const auto past = splat_cams(stacked.data() + 6, 6, depth_past, feat_past);
  const auto uncompensated = splat_cams(rig.data(), 6, depth_past, feat_past);
  std::vector<double> both_depth(depth_now), both_feat(feat_now);
  both_depth.insert(both_depth.end(), depth_past.begin(), depth_past.end());
  both_feat.insert(both_feat.end(), feat_past.begin(), feat_past.end());
  const auto both = splat_cams(stacked.data(), 12, both_depth, both_feat);

  for (int k = 0; k < 4; ++k) {
    CAPTURE(k);
    const Blob a = blob(grid, now, k), b = blob(grid, past, k), u = blob(grid, uncompensated, k), ab = blob(grid, both, k);
    MESSAGE("pillar " << k << " at (" << kPillarX[k] << ", " << kPillarY[k] << "): current centroid (" << a.x << ", "
                      << a.y << ") mass " << a.mass << ", compensated past (" << b.x << ", " << b.y << ") mass " << b.mass
                      << ", uncompensated past (" << u.x << ", " << u.y << ")");
    REQUIRE(a.mass > 0);
    REQUIRE(b.mass > 0);
    // Every cell a frame puts pillar k into lies within the pillar's radius plus one cell diagonal
    // (0.71 m) of its centre: the ray's first hit is inside the disk, and floor puts it in the cell
    // that contains it, whose centre is at most half a diagonal away.
    CHECK(a.far <= kRadius + 0.71);
    CHECK(b.far <= kRadius + 0.71);
    // Both frames' mass sits on the front face of the pillar as each frame sees it, so the
    // centroids differ by at most the radius (the two faces differ by the 10 degree yaw and the
    // offset); both within the radius of the pillar's centre.
    CHECK(std::hypot(a.x - kPillarX[k], a.y - kPillarY[k]) <= kRadius);
    CHECK(std::hypot(b.x - kPillarX[k], b.y - kPillarY[k]) <= kRadius);
    // The two frames' blobs within 1 m of each other (measured 0.1-0.6 m: 1 m depth bins and the
    // 22-column rays sample the pillar's face at different points from the two poses).
    CHECK(std::hypot(a.x - b.x, a.y - b.y) <= 1.0);
    // Negative control: without compensation the past frame's pillar lands where the past ego saw
    // it, metres away (|R^T (W - t) - W| >= 3 m for these pillars).
    CHECK(std::hypot(u.x - kPillarX[k], u.y - kPillarY[k]) > 3.0);
    // The 12-camera rig is the sum of the two frames.
    CHECK(ab.mass == doctest::Approx(a.mass + b.mass).epsilon(1e-12));
  }
  // Bad input: an ego rotation that is not one, and mismatched sizes.
  vdt::bev::Mat3<double> bad[2] = {vdt::bev::Mat3<double>::Identity(), 2.0 * R};
  Status st = vdt::bev::stack_frames(Span<const Cam>(frames.data(), 12), 6, Span<const vdt::bev::Mat3<double>>(bad),
                                     Span<const vdt::bev::Vec3<double>>(trans), Span<Cam>(stacked.data(), 12));
  CHECK(st.code() == Errc::invalid_argument);
  CHECK_MESSAGE(contains(st, "frame 1: ego_rot is not a rotation"), std::string(st.message()));
  st = vdt::bev::stack_frames(Span<const Cam>(frames.data(), 11), 6, Span<const vdt::bev::Mat3<double>>(rots),
                              Span<const vdt::bev::Vec3<double>>(trans), Span<Cam>(stacked.data(), 12));
  CHECK(st.code() == Errc::shape_mismatch);
  bad[1](0, 0) = std::nan("");
  st = vdt::bev::stack_frames(Span<const Cam>(frames.data(), 12), 6, Span<const vdt::bev::Mat3<double>>(bad),
                              Span<const vdt::bev::Vec3<double>>(trans), Span<Cam>(stacked.data(), 12));
  CHECK(st.code() == Errc::not_finite);
}
