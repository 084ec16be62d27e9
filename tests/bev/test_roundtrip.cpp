// bev: the geometric round trip, the proof that the geometry is right (issue 13, item 7).
//
// A synthetic scene (the ground plane plus eight boxes around the car, bev/raycast.hpp) is
// ray-cast into the nuScenes 6-camera rig with LSS's test-time augmentation, one ray per feature
// pixel at the frustum's own pixel positions. The true depth becomes a one-hot depth
// distribution at the nearest bin (dbound), each class gets its own one-hot feature channel, and
// LSS's pipeline (get_geometry -> voxel_cells (floor) -> splat) must put class k's mass back
// where box k stands.
//
// The metrics, defined honestly. A camera sees a box's visible surface (at most two faces and
// the roof), sampled by a few rays, not its footprint: a car at 20 m is 2 to 4 of CAM_FRONT's 22
// columns at 8 x 22 features, so an IoU against the full footprint is small by construction and
// is reported, not asserted. What is asserted:
//   precision   the fraction of class k's lifted mass inside box k's footprint dilated by one
//               cell (the footprint cells are those whose square overlaps the box);
//   far         no class-k cell farther from box k's footprint than the depth quantisation can
//               move a point (half a bin along the longest ray of the rig) plus half a cell
//               diagonal, a bound derived from the rig below, not tuned;
//   IoU visible the IoU of the cells holding class k's mass with the cells of the exact hit
//               points (the visible surface, what a perfect continuous depth would lift), both
//               dilated by one cell to absorb the depth quantisation;
//   cameras     each box is seen, and the boxes placed in the overlap of two cameras by both.
// The ray caster itself is checked first against the forward camera model (ego -> camera ->
// K -> post_rot, no inverse), so the round trip cannot pass by sharing one wrong inverse; and a
// deliberately wrong rig (CAM_FRONT yawed by 10 degrees) must fail the same thresholds.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/raycast.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/bev/splat_plan.hpp"
#include "alloc_counter.hpp"

namespace bev = vdt::bev;

namespace {

using Cam = bev::Camera<double>;
using Box = bev::Box<double>;
using V3 = Eigen::Vector3d;
constexpr double kPi = 3.14159265358979323846;
constexpr std::size_t kCams = 6;

const std::array<Box, 8> kBoxes = bev::round_trip_scene<double>();
constexpr std::size_t K = 8;       // boxes, classes 1..K
constexpr std::size_t C = K + 1;   // channel 0 is the ground

bev::GridSpec lss_grid() { return bev::GridSpec{}; }  // 128 x 352 / 16 = 8 x 22, D = 41, 200 x 200 x 1

bev::GridSpec fine_grid() {  // BEVDet's 256 x 704 input at stride 8: 32 x 88 features
  bev::GridSpec g;
  g.final_h = 256;
  g.final_w = 704;
  g.downsample = 8;
  return g;
}

std::array<Cam, kCams> test_rig(const bev::GridSpec& g) {
  std::array<Cam, kCams> cams = bev::nuscenes_rig<double>();
  for (Cam& c : cams) bev::lss_test_augmentation(c, 900, 1600, g.final_h, g.final_w);
  return cams;
}

Eigen::Matrix3d yaw_rotation(double deg) {
  const double h = deg * kPi / 180.0;
  Eigen::Matrix3d r;
  r << std::cos(h), -std::sin(h), 0, std::sin(h), std::cos(h), 0, 0, 0, 1;
  return r;
}

std::size_t pixels(const bev::GridSpec& g) {
  return static_cast<std::size_t>(g.feature_h()) * static_cast<std::size_t>(g.feature_w());
}

struct Cast {
  std::vector<double> depth;
  std::vector<std::int32_t> cls;
};

Cast cast(const bev::GridSpec& g, const std::array<Cam, kCams>& cams) {
  Cast c{std::vector<double>(kCams * pixels(g)), std::vector<std::int32_t>(kCams * pixels(g))};
  REQUIRE(bev::raycast<double>(g, cams, kBoxes, c.depth, c.cls).is_ok());
  return c;
}

// The floor cell (ix, iy) of a point, or false outside the grid.
bool cell_of(const bev::GridSpec& g, const V3& p, int& ix, int& iy) {
  const double qx = std::floor((p.x() - g.x.lower) / g.x.step), qy = std::floor((p.y() - g.y.lower) / g.y.step);
  if (!(qx >= 0 && qx < g.nx() && qy >= 0 && qy < g.ny())) return false;
  ix = static_cast<int>(qx);
  iy = static_cast<int>(qy);
  return true;
}

V3 cell_center(const bev::GridSpec& g, int ix, int iy) {
  return V3(g.x.lower + (ix + 0.5) * g.x.step, g.y.lower + (iy + 0.5) * g.y.step, 0);
}

// Whether the square of cell (ix, iy) overlaps box b's footprint rectangle (separating axes: the
// two ego axes and the box's two axes; touching counts).
bool cell_overlaps(const bev::GridSpec& g, int ix, int iy, const Box& b) {
  const V3 q = cell_center(g, ix, iy);
  const double hx = g.x.step / 2, hy = g.y.step / 2, a = b.size.x() / 2, w = b.size.y() / 2;
  const double c = std::cos(b.yaw), s = std::sin(b.yaw), dx = q.x() - b.center.x(), dy = q.y() - b.center.y();
  return std::fabs(dx) <= hx + a * std::fabs(c) + w * std::fabs(s) &&
         std::fabs(dy) <= hy + a * std::fabs(s) + w * std::fabs(c) &&
         std::fabs(c * dx + s * dy) <= a + hx * std::fabs(c) + hy * std::fabs(s) &&
         std::fabs(-s * dx + c * dy) <= w + hx * std::fabs(s) + hy * std::fabs(c);
}

// Half a depth bin along the longest ray of the rig (a point's largest displacement by the
// nearest-bin depth) plus half a cell diagonal (cell centre to any point of the cell).
double far_bound(const bev::GridSpec& g, const std::array<Cam, kCams>& cams) {
  double longest = 0;
  for (const Cam& cam : cams) {
    for (int i = 0; i < g.feature_h(); ++i) {
      for (int j = 0; j < g.feature_w(); ++j) longest = std::max(longest, bev::pixel_ray(g, cam, i, j).norm());
    }
  }
  return 0.5 * g.d.step * longest + 0.5 * std::hypot(g.x.step, g.y.step);
}

struct BoxScore {
  double mass = 0, precision = 0, max_distance = 0, iou_visible = 0, iou_footprint = 0;
  std::size_t lifted_cells = 0, visible_cells = 0, footprint_cells = 0, rays = 0;
  int cameras = 0;
};

struct RoundTrip {
  std::vector<double> bev;  // (C, X, Y), nz = 1
  std::array<BoxScore, K> score;
};

double iou(const std::vector<char>& a, const std::vector<char>& b) {
  std::size_t inter = 0, uni = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    inter += static_cast<std::size_t>(a[i] && b[i]);
    uni += static_cast<std::size_t>(a[i] || b[i]);
  }
  return uni == 0 ? 0.0 : static_cast<double>(inter) / static_cast<double>(uni);
}

// The cells within one cell (8-neighbourhood) of a set cell of the (X, Y) mask.
std::vector<char> dilate(const bev::GridSpec& g, const std::vector<char>& mask) {
  const auto ny = static_cast<std::size_t>(g.ny());
  std::vector<char> out(mask.size(), 0);
  for (int ix = 0; ix < g.nx(); ++ix) {
    for (int iy = 0; iy < g.ny(); ++iy) {
      bool near = false;
      for (int a = std::max(0, ix - 1); a <= std::min(g.nx() - 1, ix + 1); ++a) {
        for (int b = std::max(0, iy - 1); b <= std::min(g.ny() - 1, iy + 1); ++b) {
          near = near || mask[static_cast<std::size_t>(a) * ny + static_cast<std::size_t>(b)];
        }
      }
      out[static_cast<std::size_t>(ix) * ny + static_cast<std::size_t>(iy)] = near;
    }
  }
  return out;
}

template <class S>
std::array<bev::Camera<S>, kCams> cast_rig(const std::array<Cam, kCams>& cams) {
  std::array<bev::Camera<S>, kCams> out;
  for (std::size_t n = 0; n < kCams; ++n) {
    out[n].rot = cams[n].rot.cast<S>();
    out[n].trans = cams[n].trans.cast<S>();
    out[n].intrins = cams[n].intrins.cast<S>();
    out[n].post_rot = cams[n].post_rot.cast<S>();
    out[n].post_tran = cams[n].post_tran.cast<S>();
  }
  return out;
}

// The scene ray-cast with `truth` and lifted with `lift` (the same rig, or a wrong one): the hits
// and the BEV grid (Z*C, X, Y), the whole pipeline in S (double, or float, the deployment type).
template <class S>
struct Lifted {
  std::vector<S> depth;             // (N, fH, fW) hit depth (camera z)
  std::vector<std::int32_t> cls;    // (N, fH, fW) hit class
  std::vector<double> bev;          // (Z*C, X, Y)
};

template <class S>
Lifted<S> lift_scene(const bev::GridSpec& g, const std::array<Cam, kCams>& truth, const std::array<Cam, kCams>& lift) {
  const auto truth_s = cast_rig<S>(truth), lift_s = cast_rig<S>(lift);
  const std::array<bev::Box<S>, K> boxes = bev::round_trip_scene<S>();
  const std::size_t hw = pixels(g), D = static_cast<std::size_t>(g.depth_bins());
  Lifted<S> out{std::vector<S>(kCams * hw), std::vector<std::int32_t>(kCams * hw), {}};
  REQUIRE(bev::raycast<S>(g, truth_s, boxes, out.depth, out.cls).is_ok());
  std::vector<S> depth(kCams * D * hw), features(kCams * C * hw), points(kCams * D * hw * 3);
  std::vector<std::int32_t> cells(kCams * D * hw);
  REQUIRE(bev::one_hot_depth<S>(g, out.depth, depth).is_ok());
  REQUIRE(bev::class_features<S>(out.cls, hw, C, features).is_ok());
  REQUIRE(bev::get_geometry<S>(g, lift_s, points).is_ok());
  REQUIRE(bev::voxel_cells<S>(g, bev::Voxelize::floor, points, cells).is_ok());
  const bev::SplatShape shape{static_cast<int>(kCams), g.depth_bins(), g.feature_h(), g.feature_w(),
                              static_cast<int>(C), g.nx(), g.ny(), g.nz()};
  std::vector<S> grid(shape.bev_size());
  REQUIRE(bev::splat_reference<S>(shape, cells, depth, features, bev::BevLayout::lss, grid).is_ok());
  // The plan (BEVPoolv2's ranks and intervals) must give the reference loop's grid bit for bit.
  std::vector<std::int32_t> storage(bev::SplatPlan::storage_size(shape));
  bev::SplatPlan plan;
  REQUIRE(bev::SplatPlan::build(shape, bev::BevLayout::lss, cells, storage, plan).is_ok());
  std::vector<S> nhwc(shape.feature_size()), planned(shape.bev_size());
  REQUIRE(plan.splat_nchw<S>(depth, features, nhwc, planned).is_ok());
  CHECK(std::memcmp(planned.data(), grid.data(), planned.size() * sizeof(S)) == 0);
  out.bev.assign(grid.begin(), grid.end());
  return out;
}

// lift_scene on a one-slice grid, scored box by box (the metrics at the top of the file).
template <class S = double>
RoundTrip round_trip(const bev::GridSpec& g, const std::array<Cam, kCams>& truth, const std::array<Cam, kCams>& lift) {
  REQUIRE(g.nz() == 1);
  const std::size_t hw = pixels(g);
  const Lifted<S> hits = lift_scene<S>(g, truth, lift);
  RoundTrip r;
  r.bev = hits.bev;

  const auto nx = static_cast<std::size_t>(g.nx()), ny = static_cast<std::size_t>(g.ny());
  for (std::size_t k = 0; k < K; ++k) {
    const Box& box = kBoxes[k];
    BoxScore& s = r.score[k];
    // The cells of the exact hit points of class k (the visible surface), and which cameras see it.
    std::vector<char> visible(nx * ny, 0), footprint(nx * ny, 0), lifted(nx * ny, 0);
    for (std::size_t n = 0; n < kCams; ++n) {
      bool seen = false;
      for (std::size_t p = 0; p < hw; ++p) {
        if (hits.cls[n * hw + p] != box.class_id) continue;
        const int i = static_cast<int>(p) / g.feature_w(), j = static_cast<int>(p) % g.feature_w();
        const V3 hit = truth[n].trans + static_cast<double>(hits.depth[n * hw + p]) * bev::pixel_ray(g, truth[n], i, j);
        int ix = 0, iy = 0;
        if (cell_of(g, hit, ix, iy)) visible[static_cast<std::size_t>(ix) * ny + static_cast<std::size_t>(iy)] = 1;
        seen = true;
        ++s.rays;
      }
      s.cameras += seen ? 1 : 0;
    }
    for (int ix = 0; ix < g.nx(); ++ix) {
      for (int iy = 0; iy < g.ny(); ++iy) {
        footprint[static_cast<std::size_t>(ix) * ny + static_cast<std::size_t>(iy)] = cell_overlaps(g, ix, iy, box);
      }
    }
    const std::vector<char> dilated = dilate(g, footprint);
    const double* channel = r.bev.data() + (k + 1) * nx * ny;  // class k + 1's channel
    double inside = 0;
    for (std::size_t cell = 0; cell < nx * ny; ++cell) {
      const double v = channel[cell];
      if (!(v > 0)) continue;
      lifted[cell] = 1;
      s.mass += v;
      if (dilated[cell]) inside += v;
      const V3 q = cell_center(g, static_cast<int>(cell / ny), static_cast<int>(cell % ny));
      s.max_distance = std::max(s.max_distance, bev::footprint_distance(box, q.x(), q.y()));
    }
    s.precision = s.mass > 0 ? inside / s.mass : 0.0;
    s.iou_visible = iou(dilate(g, lifted), dilate(g, visible));
    s.iou_footprint = iou(lifted, footprint);
    for (std::size_t cell = 0; cell < nx * ny; ++cell) {
      s.lifted_cells += static_cast<std::size_t>(lifted[cell]);
      s.visible_cells += static_cast<std::size_t>(visible[cell]);
      s.footprint_cells += static_cast<std::size_t>(footprint[cell]);
    }
  }
  return r;
}

void report(const char* what, const RoundTrip& r) {
  for (std::size_t k = 0; k < K; ++k) {
    const BoxScore& s = r.score[k];
    MESSAGE(std::string(what) << " box " << k + 1 << ": rays " << s.rays << " cameras " << s.cameras << " mass " << s.mass
                 << " precision " << s.precision << " max distance " << s.max_distance << " m, IoU visible "
                 << s.iou_visible << " (" << s.lifted_cells << " lifted, " << s.visible_cells
                 << " visible cells), IoU footprint " << s.iou_footprint << " (" << s.footprint_cells << " cells)");
  }
}

}  // namespace

TEST_CASE("raycast: every hit lies on its surface and projects back to its frustum pixel (forward model)") {
  // The forward camera model with no inverse: camera = rot^T (P - trans), raw = K camera / z,
  // augmented = post_rot raw + post_tran, as LSS's ego_to_cam and img_transform apply them. The
  // hit must land on the frustum's pixel (u_j, v_i) and its camera z must be the returned depth.
  // Tolerances: double arithmetic over ~1e3 px and ~50 m, a few ulps of those (1e-9).
  for (const bev::GridSpec& g : {lss_grid(), fine_grid()}) {
    const std::array<Cam, kCams> cams = test_rig(g);
    const Cast hits = cast(g, cams);
    const std::size_t hw = pixels(g);
    std::size_t ground = 0, boxes = 0, sky = 0;
    for (std::size_t n = 0; n < kCams; ++n) {
      for (std::size_t p = 0; p < hw; ++p) {
        const double d = hits.depth[n * hw + p];
        if (!std::isfinite(d)) {
          ++sky;
          CHECK(hits.cls[n * hw + p] == 0);
          continue;
        }
        const int i = static_cast<int>(p) / g.feature_w(), j = static_cast<int>(p) % g.feature_w();
        const V3 hit = cams[n].trans + d * bev::pixel_ray(g, cams[n], i, j);
        const V3 in_cam = cams[n].rot.transpose() * (hit - cams[n].trans);
        CHECK(in_cam.z() == doctest::Approx(d).epsilon(1e-9));
        const V3 raw = cams[n].intrins * in_cam / in_cam.z();
        const V3 aug = cams[n].post_rot * raw + cams[n].post_tran;
        CHECK(std::fabs(aug.x() - bev::frustum_u<double>(g, j)) < 1e-9);
        CHECK(std::fabs(aug.y() - bev::frustum_v<double>(g, i)) < 1e-9);
        const std::int32_t k = hits.cls[n * hw + p];
        if (k == 0) {
          ++ground;
          CHECK(std::fabs(hit.z()) < 1e-9);
        } else {
          ++boxes;
          const Box& b = kBoxes[static_cast<std::size_t>(k - 1)];
          CHECK(bev::footprint_distance(b, hit.x(), hit.y()) < 1e-9);
          CHECK(hit.z() > -1e-9);
          CHECK(hit.z() < b.size.z() + 1e-9);
        }
      }
    }
    // The rig looks at the horizon: the ground fills the lower rows, the sky the upper ones.
    CHECK(ground > 0);
    CHECK(boxes > 0);
    CHECK(sky > 0);
  }
  // The frustum's pixel positions are torch's linspace, not cell centres: u_k = k 351 / 21.
  const bev::GridSpec g = lss_grid();
  CHECK(bev::frustum_u<double>(g, 0) == 0.0);
  CHECK(bev::frustum_u<double>(g, 21) == 351.0);
  CHECK(bev::frustum_u<double>(g, 1) == doctest::Approx(351.0 / 21).epsilon(1e-15));
  CHECK(bev::frustum_v<double>(g, 7) == 127.0);
}

TEST_CASE("raycast: bad input is refused by name, nothing is allocated") {
  const bev::GridSpec g = lss_grid();
  std::array<Cam, kCams> cams = test_rig(g);
  std::vector<double> depth(kCams * pixels(g)), one_hot(kCams * pixels(g) * static_cast<std::size_t>(g.depth_bins()));
  std::vector<double> features(kCams * pixels(g) * C);
  std::vector<std::int32_t> cls(kCams * pixels(g));
  const auto msg = [](const vdt::Status& st) { return std::string(st.message()); };
  // The whole synthetic input path runs in caller storage.
  const vdt::testing::AllocationCounts counts = vdt::testing::count_allocations([&] {
    REQUIRE(bev::raycast<double>(g, cams, kBoxes, depth, cls).is_ok());
    REQUIRE(bev::one_hot_depth<double>(g, depth, one_hot).is_ok());
    REQUIRE(bev::class_features<double>(cls, pixels(g), C, features).is_ok());
  });
  CHECK(counts.total() == 0);

  std::array<Box, 1> box{kBoxes[0]};
  box[0].size.y() = 0;
  vdt::Status st = bev::raycast<double>(g, cams, box, depth, cls);
  CHECK(st.code() == vdt::Errc::invalid_argument);
  CHECK(msg(st).find("boxes[0] has size 4.5 x 0 x 1.6") != std::string::npos);
  box[0] = kBoxes[0];
  box[0].yaw = std::nan("");
  st = bev::raycast<double>(g, cams, box, depth, cls);
  CHECK(st.code() == vdt::Errc::not_finite);
  CHECK(msg(st).find("boxes[0]") != std::string::npos);
  box[0] = kBoxes[0];
  box[0].class_id = 0;
  CHECK(msg(bev::raycast<double>(g, cams, box, depth, cls)).find("class_id 0") != std::string::npos);
  // A camera check_camera refuses, named by index; then LSS's assumptions the caster needs.
  cams[3].trans.y() = std::nan("");
  CHECK(msg(bev::raycast<double>(g, cams, kBoxes, depth, cls)).find("camera 3: trans[1] is nan") != std::string::npos);
  cams = test_rig(g);
  cams[2].post_rot(2, 0) = 0.1;
  CHECK(msg(bev::raycast<double>(g, cams, kBoxes, depth, cls)).find("camera 2: post_rot's third row") !=
        std::string::npos);
  cams = test_rig(g);
  cams[5].intrins(2, 2) = 2;
  CHECK(msg(bev::raycast<double>(g, cams, kBoxes, depth, cls)).find("camera 5: intrins's last row") !=
        std::string::npos);
  cams = test_rig(g);
  // Output spans of the wrong size.
  std::vector<double> short_depth(depth.size() - 1);
  st = bev::raycast<double>(g, cams, kBoxes, short_depth, cls);
  CHECK(st.code() == vdt::Errc::shape_mismatch);
  CHECK(msg(st).find("depth (N, fH, fW)") != std::string::npos);
  CHECK(bev::raycast<double>(g, cams, kBoxes, depth, vdt::Span<std::int32_t>(cls.data(), 5)).code() ==
        vdt::Errc::shape_mismatch);
  // one_hot_depth and class_features.
  CHECK(bev::one_hot_depth<double>(g, depth, vdt::Span<double>(one_hot.data(), 7)).code() == vdt::Errc::shape_mismatch);
  depth[17] = std::nan("");
  CHECK(msg(bev::one_hot_depth<double>(g, depth, one_hot)).find("depth[17] is nan") != std::string::npos);
  cls[9] = static_cast<std::int32_t>(C);
  CHECK(msg(bev::class_features<double>(cls, pixels(g), C, features)).find("class_id[9] is 9") != std::string::npos);
  cls[9] = -1;
  CHECK(bev::class_features<double>(cls, pixels(g), C, features).code() == vdt::Errc::out_of_range);
  // A depth outside the bins (or no hit) lifts nothing; the nearest bin otherwise.
  std::vector<double> d1(pixels(g), 3.4), oh1(pixels(g) * static_cast<std::size_t>(g.depth_bins()), -1.0);
  d1[0] = 4.49;   // bin 0 (4 m)
  d1[1] = 4.51;   // bin 1 (5 m)
  d1[2] = 44.49;  // bin 40 (44 m), the last
  d1[3] = 44.51;  // past the last bin
  d1[4] = std::numeric_limits<double>::infinity();
  REQUIRE(bev::one_hot_depth<double>(g, d1, oh1).is_ok());
  const std::size_t hw = pixels(g);
  double total = 0;
  for (double v : oh1) total += v;
  CHECK(total == 3.0);
  CHECK(oh1[0 * hw + 0] == 1.0);
  CHECK(oh1[1 * hw + 1] == 1.0);
  CHECK(oh1[40 * hw + 2] == 1.0);
}

TEST_CASE("raycast: depth is the camera z, not the ray length") {
  // A wall 20 m ahead of CAM_FRONT: every ray that hits it has camera z 20 m wherever it points,
  // while the Euclidean range grows off-axis.
  const bev::GridSpec g = lss_grid();
  std::array<Cam, 1> cam{test_rig(g)[1]};
  Box wall;
  wall.center = V3(cam[0].trans.x() + 20.0 + 0.5, cam[0].trans.y(), 0.0);
  wall.size = V3(1.0, 200.0, 40.0);
  std::vector<double> depth(pixels(g));
  std::vector<std::int32_t> cls(pixels(g));
  const std::array<Box, 1> scene{wall};
  REQUIRE(bev::raycast<double>(g, cam, scene, depth, cls, false).is_ok());
  double longest = 0;
  for (std::size_t p = 0; p < depth.size(); ++p) {
    CHECK(cls[p] == 1);
    CHECK(depth[p] == doctest::Approx(20.0).epsilon(1e-12));
    const int i = static_cast<int>(p) / g.feature_w(), j = static_cast<int>(p) % g.feature_w();
    longest = std::max(longest, depth[p] * bev::pixel_ray(g, cam[0], i, j).norm());
  }
  CHECK(longest > 23.0);  // the corner ray: 20 m * |K^-1 (qx, qy, 1)| = 20 * 1.21
}

TEST_CASE("round trip: the boxes' features land on the boxes, 8 x 22 and 32 x 88 features") {
  // Thresholds, justified by the sampling (the measured values are printed with -s; the lowest
  // are in brackets, 8 x 22 / 32 x 88):
  //   precision >= 0.9 [0.93 / 0.98]: the nearest-bin depth moves a point by up to half a bin
  //     (0.5 m of camera z, 0.73 m along CAM_BACK's corner ray), more than the one-cell (0.5 m)
  //     dilation covers, so a few edge rays can fall just outside; a wrong geometry puts the
  //     mass metres away (precision near 0, next test);
  //   max distance <= far_bound (1.1 m) [0.8 / 0.8]: no point can move farther, so this holds
  //     for every cell of every class;
  //   IoU visible >= 0.45 [0.50 / 0.54]: both cell sets dilated by one cell, because depth bins
  //     of 1 m sample a face seen at an angle only every other 0.5 m cell (the undilated IoU is
  //     capped near 0.5 by that alone); the weakest is the 0.8 m pedestrian, no larger than the
  //     quantisation;
  //   IoU footprint, reported: a camera sees at most the two nearest faces of a box, about 13 of
  //     a car's 40 to 52 footprint cells, so even continuous rays and exact depth reach about
  //     0.3; at 8 x 22 a car at 20 m is 2 rays. Its mean over the boxes must grow with the
  //     finer feature grid [0.09 -> 0.13].
  struct Config {
    bev::GridSpec grid;
    const char* name;
  };
  double mean_iou_footprint[2] = {0, 0};
  int run = 0;
  for (const Config& cfg : {Config{lss_grid(), "8x22"}, Config{fine_grid(), "32x88"}}) {
    const bev::GridSpec& g = cfg.grid;
    const std::array<Cam, kCams> cams = test_rig(g);
    const double bound = far_bound(g, cams);
    const RoundTrip r = round_trip(g, cams, cams);
    report(cfg.name, r);
    MESSAGE(std::string(cfg.name) << ": far bound " << bound << " m");
    CHECK(bound < 1.2);
    for (std::size_t k = 0; k < K; ++k) {
      const BoxScore& s = r.score[k];
      CAPTURE(std::string(cfg.name));
      CAPTURE(k);
      REQUIRE(s.rays >= 2);
      CHECK(s.mass > 0);
      CHECK(s.precision >= 0.9);
      CHECK(s.max_distance <= bound);
      CHECK(s.iou_visible >= 0.45);
      mean_iou_footprint[run] += s.iou_footprint / K;
    }
    // Boxes 2, 3, 6 and 8 stand in the overlap of two cameras (raycast.hpp's scene).
    for (std::size_t k : {std::size_t{1}, std::size_t{2}, std::size_t{5}, std::size_t{7}}) {
      CAPTURE(k);
      CHECK(r.score[k].cameras == 2);
    }
    ++run;
  }
  MESSAGE("mean IoU footprint: 8x22 " << mean_iou_footprint[0] << ", 32x88 " << mean_iou_footprint[1]);
  CHECK(mean_iou_footprint[0] > 0.05);
  CHECK(mean_iou_footprint[1] > mean_iou_footprint[0] + 0.02);
}

TEST_CASE("round trip: a wrong rig fails (CAM_FRONT yawed by 10 degrees)") {
  // Ray-cast with the true rig, lift with CAM_FRONT's rotation yawed by 10 degrees: box 1 (20 m
  // ahead) and box 7 (38 m), seen only by CAM_FRONT, move by 3.5 and 6.6 m and must fail the
  // thresholds above; box 8, seen by CAM_FRONT_RIGHT and CAM_BACK_RIGHT, must keep its exact score.
  const bev::GridSpec g = lss_grid();
  const std::array<Cam, kCams> cams = test_rig(g);
  std::array<Cam, kCams> wrong = cams;
  wrong[1].rot = yaw_rotation(10.0) * cams[1].rot;
  const double bound = far_bound(g, cams);
  const RoundTrip good = round_trip(g, cams, cams), bad = round_trip(g, cams, wrong);
  report("yawed", bad);
  for (std::size_t k : {std::size_t{0}, std::size_t{6}}) {
    CAPTURE(k);
    REQUIRE(good.score[k].cameras == 1);
    CHECK(good.score[k].precision >= 0.9);
    CHECK(bad.score[k].precision < 0.9);
    CHECK(bad.score[k].max_distance > bound);
    CHECK(bad.score[k].iou_visible < 0.45);
  }
  CHECK(bad.score[7].precision == good.score[7].precision);
  CHECK(bad.score[7].iou_visible == good.score[7].iou_visible);
  // Lifting without undoing the augmentation (the raw-image K applied to augmented pixels) fails
  // too, for every box.
  std::array<Cam, kCams> no_aug = cams;
  for (Cam& c : no_aug) {
    c.post_rot.setIdentity();
    c.post_tran.setZero();
  }
  const RoundTrip raw = round_trip(g, cams, no_aug);
  for (std::size_t k = 0; k < K; ++k) {
    CAPTURE(k);
    CHECK(raw.score[k].precision < 0.9);
  }
}

TEST_CASE("round trip in float, the deployment type: the same thresholds at 8 x 22") {
  // Every stage in float (ray cast, one-hot depth, get_geometry, voxel_cells, both splats). The
  // float rounding of a point (about 1e-6 of 50 m) is far below the 0.5 m cells, so the
  // thresholds of the double test hold unchanged, and the scores match double's to within a
  // cell flip at a boundary.
  const bev::GridSpec g = lss_grid();
  const std::array<Cam, kCams> cams = test_rig(g);
  const double bound = far_bound(g, cams);
  const RoundTrip f = round_trip<float>(g, cams, cams), d = round_trip<double>(g, cams, cams);
  for (std::size_t k = 0; k < K; ++k) {
    CAPTURE(k);
    CHECK(f.score[k].rays == d.score[k].rays);
    CHECK(f.score[k].precision >= 0.9);
    CHECK(f.score[k].max_distance <= bound);
    CHECK(f.score[k].iou_visible >= 0.45);
    CHECK(f.score[k].mass == d.score[k].mass);
  }
}

TEST_CASE("round trip in height: a 12-slice z grid puts each ray's mass in the slices its hit height allows") {
  // zbound [-2, 4, 0.5]: Z = 12 slices folded into channels as z * C + c (LSS's collapse of Z).
  // The nearest-bin depth moves a point vertically by at most half a bin times the largest
  // vertical component of a ray (camera-z-normalised), bz. So, per class and slice, the lifted
  // mass (one per lifted ray) is at least the number of its rays whose true hit height +- bz lies
  // inside the slice and at most the number whose +- bz interval meets it; the ground sits at
  // z = 0 and each box within its height. A wrong folding order or vertical geometry breaks it.
  bev::GridSpec g = lss_grid();
  g.z = bev::Bound{-2, 4, 0.5};
  const std::array<Cam, kCams> cams = test_rig(g);
  double vertical = 0;
  for (const Cam& cam : cams) {
    for (int i = 0; i < g.feature_h(); ++i) {
      for (int j = 0; j < g.feature_w(); ++j) vertical = std::max(vertical, std::fabs(bev::pixel_ray(g, cam, i, j).z()));
    }
  }
  const double bz = 0.5 * g.d.step * vertical;
  MESSAGE("vertical bound " << bz << " m");
  CHECK(bz < 0.25);
  const Lifted<double> lifted = lift_scene<double>(g, cams, cams);
  const auto plane = static_cast<std::size_t>(g.nx()) * static_cast<std::size_t>(g.ny());
  const std::size_t hw = pixels(g);
  for (std::size_t c = 0; c < C; ++c) {
    CAPTURE(c);
    int occupied_slices = 0;
    for (int z = 0; z < g.nz(); ++z) {
      CAPTURE(z);
      const double lo = g.z.lower + z * g.z.step, hi = lo + g.z.step;
      double mass = 0;
      const double* ch = lifted.bev.data() + (static_cast<std::size_t>(z) * C + c) * plane;
      for (std::size_t i = 0; i < plane; ++i) mass += ch[i];
      int surely = 0, maybe = 0;  // rays that must / may land in this slice
      for (std::size_t n = 0; n < kCams; ++n) {
        for (std::size_t p = 0; p < hw; ++p) {
          if (lifted.cls[n * hw + p] != static_cast<std::int32_t>(c)) continue;
          const double d = lifted.depth[n * hw + p];
          const double bin = std::nearbyint((d - g.d.lower) / g.d.step);
          if (!(bin >= 0 && bin < g.depth_bins())) continue;  // not lifted
          const int i = static_cast<int>(p) / g.feature_w(), j = static_cast<int>(p) % g.feature_w();
          const double zh = (cams[n].trans + d * bev::pixel_ray(g, cams[n], i, j)).z();
          surely += zh - bz >= lo && zh + bz < hi ? 1 : 0;
          maybe += zh + bz >= lo && zh - bz < hi ? 1 : 0;
        }
      }
      CHECK(mass >= surely);
      CHECK(mass <= maybe);
      occupied_slices += mass > 0 ? 1 : 0;
    }
    CHECK(occupied_slices >= 1);
  }
}
