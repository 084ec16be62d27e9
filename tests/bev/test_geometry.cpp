// bev.geometry: the camera model, the grid, LSS's frustum and get_geometry, and voxelisation.
// Parity with tools/gen_bev_reference.py (LSS's create_frustum / get_geometry / voxel index in
// torch 1.13 float32): the frustum bit for bit, the geometry within a stated float32 bound, trunc
// cells bit for bit on torch's points. Consistency: float against double, FixedGrid against
// GridSpec, a geometric round trip (ego point back to its pixel and depth), no allocation.
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/bev/camera.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/io.hpp"

using vdt::Span;
using vdt::Status;
using namespace vdt::bev;

namespace {

bool has(const Status& s, const char* text) { return std::strstr(s.message(), text) != nullptr; }

constexpr double u32 = 0x1p-24;  // float32 unit roundoff
constexpr double kPi = 3.14159265358979323846;

// ---- the reference cases ------------------------------------------------------------------------

struct RefCase {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<64> st;
  GridSpec grid;
  std::vector<Camera<float>> cams;

  static std::unique_ptr<RefCase> open(const char* name) {
    auto c = std::make_unique<RefCase>();
    const std::string path = std::string(VDT_GENERATED_DIR) + "/bev/" + name + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: bev.generate_reference writes " << path);
    c->file = std::move(*f);
    const Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    c->grid.x = c->bound("xbound");
    c->grid.y = c->bound("ybound");
    c->grid.z = c->bound("zbound");
    c->grid.d = c->bound("dbound");
    char text[64];
    REQUIRE(c->st.file().metadata_value("final_dim", text, sizeof text));
    REQUIRE(std::sscanf(text, "%d,%d", &c->grid.final_h, &c->grid.final_w) == 2);
    REQUIRE(c->st.file().metadata_value("downsample", text, sizeof text));
    c->grid.downsample = std::atoi(text);
    REQUIRE(c->grid.check().is_ok());
    const auto rots = c->get<float>("rots"), trans = c->get<float>("trans"), intrins = c->get<float>("intrins");
    const auto post_rots = c->get<float>("post_rots"), post_trans = c->get<float>("post_trans");
    const std::size_t n = trans.size() / 3;
    c->cams.resize(n);
    for (std::size_t k = 0; k < n; ++k) {  // row-major (N, 3, 3) and (N, 3)
      for (int r = 0; r < 3; ++r) {
        const auto ur = static_cast<std::size_t>(r);
        for (int col = 0; col < 3; ++col) {
          const std::size_t at = 9 * k + 3 * ur + static_cast<std::size_t>(col);
          c->cams[k].rot(r, col) = rots[at];
          c->cams[k].intrins(r, col) = intrins[at];
          c->cams[k].post_rot(r, col) = post_rots[at];
        }
        c->cams[k].trans(r) = trans[3 * k + ur];
        c->cams[k].post_tran(r) = post_trans[3 * k + ur];
      }
    }
    return c;
  }
  Bound bound(const char* key) const {
    char text[64];
    REQUIRE(st.file().metadata_value(key, text, sizeof text));
    Bound b{};
    REQUIRE(std::sscanf(text, "%lf,%lf,%lf", &b.lower, &b.upper, &b.step) == 3);
    return b;
  }
  template <class T>
  std::vector<T> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<T> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
};

const char* const case_names[] = {"lss_default", "augmented", "multi_z", "small", "front_only"};

template <class S>
std::vector<Camera<S>> cast_cams(const std::vector<Camera<float>>& in) {
  std::vector<Camera<S>> out(in.size());
  for (std::size_t k = 0; k < in.size(); ++k) {
    out[k].rot = in[k].rot.cast<S>();
    out[k].trans = in[k].trans.cast<S>();
    out[k].intrins = in[k].intrins.cast<S>();
    out[k].post_rot = in[k].post_rot.cast<S>();
    out[k].post_tran = in[k].post_tran.cast<S>();
  }
  return out;
}

// |P_i| scale of one point for the geometry tolerance: sum_j |rot K^-1|_ij |r_j| + |trans_i| with
// |r| = (|q_x| |q_z|, |q_y| |q_z|, |q_z|), |q| = |post_rot^-1| |p - post_tran|, all in double
// from the float32 inputs: the componentwise magnitude every rounding error below is relative to.
Eigen::Vector3d magnitude(const Camera<double>& cam, double u, double v, double d) {
  Eigen::Matrix3d pinv, kinv;
  REQUIRE(vdt::bev::detail::lu_inverse3(cam.post_rot, pinv));
  REQUIRE(vdt::bev::detail::lu_inverse3(cam.intrins, kinv));
  const Eigen::Vector3d a = (Eigen::Vector3d(u, v, d) - cam.post_tran).cwiseAbs();
  const Eigen::Vector3d q = pinv.cwiseAbs() * a;
  const Eigen::Vector3d r(q(0) * q(2), q(1) * q(2), q(2));
  return (cam.rot * kinv).cwiseAbs() * r + cam.trans.cwiseAbs();
}

}  // namespace

// ---- grid -----------------------------------------------------------------------------------------

TEST_CASE("bev.geometry: GridSpec sizes are LSS's (gen_dx_bx, len(torch.arange), final_dim // downsample)") {
  const GridSpec g;  // LSS's src/train.py defaults
  CHECK(g.nx() == 200);
  CHECK(g.ny() == 200);
  CHECK(g.nz() == 1);
  CHECK(g.depth_bins() == 41);
  CHECK(g.feature_h() == 8);
  CHECK(g.feature_w() == 22);
  CHECK(g.points_per_camera() == 7216);
  CHECK(g.cells() == 40000);
  CHECK(g.check().is_ok());

  // The rounding quirks, with the expected values from Python / torch 1.13:
  // int((0.3 - 0) / 0.1) = int(2.9999999999999996) = 2 cells (not 3), while
  // torch.arange(0, 0.3, 0.1).numel() = ceil(2.9999999999999996) = 3 bins;
  // torch.arange(0.3, 10.0, 0.1).numel() = 97 ((10 - 0.3) / 0.1 = 96.99999999999999);
  // torch.arange(1, 60, 0.7).numel() = 85; int(102.4 / 0.8) = 128 (BEVDet's 0.8 m grid).
  GridSpec q;
  q.x = {0, 0.3, 0.1};
  q.y = {-0.35, 0.35, 0.1};
  q.z = {-51.2, 51.2, 0.8};
  q.d = {0, 0.3, 0.1};
  CHECK(q.nx() == 2);
  CHECK(q.ny() == 6);
  CHECK(q.nz() == 128);
  CHECK(q.depth_bins() == 3);
  q.d = {0.3, 10.0, 0.1};
  CHECK(q.depth_bins() == 97);
  q.d = {1, 60, 0.7};
  CHECK(q.depth_bins() == 85);
}

namespace {
struct MultiZ : LssGridConfig {
  static constexpr Bound x{-32, 32, 0.5}, y{-32, 32, 0.5}, z{-8, 8, 4};
};
struct BevDet : LssGridConfig {  // BEVDet's 256x704 / D = 59 configuration
  static constexpr Bound x{-51.2, 51.2, 0.8}, y{-51.2, 51.2, 0.8}, d{1, 60, 1};
  static constexpr int final_h = 256, final_w = 704;
};
template <class Config>
void check_fixed_matches_runtime() {
  using F = FixedGrid<Config>;
  GridSpec g;  // set field by field, not through grid_spec(), so the conversion itself is tested
  g.x = Config::x;
  g.y = Config::y;
  g.z = Config::z;
  g.d = Config::d;
  g.final_h = Config::final_h;
  g.final_w = Config::final_w;
  g.downsample = Config::downsample;
  REQUIRE(g.check().is_ok());
  CHECK(F::nx == g.nx());
  CHECK(F::ny == g.ny());
  CHECK(F::nz == g.nz());
  CHECK(F::depth_bins == g.depth_bins());
  CHECK(F::feature_h == g.feature_h());
  CHECK(F::feature_w == g.feature_w());
  CHECK(F::points_per_camera == g.points_per_camera());
  CHECK(F::cells == g.cells());
  // The same frustum from both forms (storage sized by the constant).
  static std::array<float, F::points_per_camera * 3> a, b;
  REQUIRE(create_frustum(F::spec, Span<float>(a)).is_ok());
  REQUIRE(create_frustum(g, Span<float>(b)).is_ok());
  CHECK(a == b);
}
}  // namespace

TEST_CASE("bev.geometry: FixedGrid<Config> sizes are constant expressions equal to GridSpec's") {
  static_assert(FixedGrid<LssGridConfig>::cells == 40000, "LSS grid: 200 x 200 x 1 cells");
  static_assert(FixedGrid<LssGridConfig>::points_per_camera == 41 * 8 * 22, "LSS frustum: D x fH x fW");
  static_assert(FixedGrid<MultiZ>::nz == 4 && FixedGrid<MultiZ>::cells == 128 * 128 * 4, "multi-z grid");
  static_assert(FixedGrid<BevDet>::nx == 128 && FixedGrid<BevDet>::depth_bins == 59 &&
                    FixedGrid<BevDet>::feature_w == 44,
                "BEVDet grid");
  check_fixed_matches_runtime<LssGridConfig>();
  check_fixed_matches_runtime<MultiZ>();
  check_fixed_matches_runtime<BevDet>();
}

TEST_CASE("bev.geometry: GridSpec::check names the bad field") {
  auto bad = [](auto edit, const char* field, vdt::Errc code = vdt::Errc::invalid_argument) {
    GridSpec g;
    edit(g);
    const Status s = g.check();
    CAPTURE(s.message());
    CHECK(s.code() == code);
    CHECK(has(s, field));
  };
  bad([](GridSpec& g) { g.x.step = 0; }, "xbound: step 0");
  bad([](GridSpec& g) { g.y.step = -0.5; }, "ybound: step -0.5");
  bad([](GridSpec& g) { g.z = {10, -10, 20}; }, "zbound: upper -10");
  bad([](GridSpec& g) { g.d = {45, 45, 1}; }, "dbound: upper 45");
  bad([](GridSpec& g) { g.x.lower = std::nan(""); }, "xbound");
  bad([](GridSpec& g) { g.d.step = INFINITY; }, "dbound");
  bad([](GridSpec& g) { g.z = {-10, 10, 25}; }, "zbound: (upper - lower) / step = 0.8");
  bad([](GridSpec& g) { g.downsample = 0; }, "downsample 0");
  bad([](GridSpec& g) { g.downsample = 15; }, "downsample 15 does not divide final_dim 128 x 352");
  bad([](GridSpec& g) { g.final_w = 0; }, "final_dim 128 x 0");
  // 1e6 x 1e6 cells: each axis fits an int, the cell index does not.
  bad([](GridSpec& g) { g.x.step = g.y.step = 1e-4; }, "1000000 x 1000000 x 1", vdt::Errc::capacity_exceeded);
  bad([](GridSpec& g) { g.x.step = 1e-8; }, "xbound: (upper - lower) / step", vdt::Errc::capacity_exceeded);
  // 41 x 2^30 x 2^30 x 3 frustum elements: past any buffer (and the size arithmetic saturates).
  bad([](GridSpec& g) { g.final_h = g.final_w = 1 << 30, g.downsample = 1; }, "frustum: D x fH x fW x 3 = 41 x",
      vdt::Errc::capacity_exceeded);
}

// ---- camera ---------------------------------------------------------------------------------------

TEST_CASE("bev.geometry: rotation_from_quaternion (w, x, y, z) against Eigen's quaternion") {
  // nuScenes' CAM_FRONT is the quaternion (0.5, -0.5, 0.5, -0.5) up to calibration noise: exactly
  // the axis permutation [[0,0,1],[-1,0,0],[0,-1,0]].
  Eigen::Matrix3d front;
  front << 0, 0, 1, -1, 0, 0, 0, -1, 0;
  CHECK(rotation_from_quaternion(0.5, -0.5, 0.5, -0.5) == front);
  // Not normalised (2x) gives the same rotation, as pyquaternion normalises first; 1 ulp slack
  // per entry for the normalisation's rounding.
  CHECK((rotation_from_quaternion(1.0, -1.0, 1.0, -1.0) - front).cwiseAbs().maxCoeff() <= 1e-15);
  // A real calibration quaternion (nuScenes CAM_FRONT_LEFT, w x y z) against Eigen's independent
  // implementation: equal to a few ulp of the unit entries.
  const double q[4] = {0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068};
  const Eigen::Matrix3d e = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized().toRotationMatrix();
  const Eigen::Matrix3d r = rotation_from_quaternion(q[0], q[1], q[2], q[3]);
  CHECK((r - e).cwiseAbs().maxCoeff() <= 8 * 0x1p-52);
  CHECK((r * r.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() <= 8 * 0x1p-52);
  const Camera<float> c = with_quaternion(0.5f, -0.5f, 0.5f, -0.5f, Vec3<float>(1.7f, 0.016f, 1.51f),
                                          intrinsics(1266.417f, 1266.417f, 816.267f, 491.507f));
  CHECK(c.rot == front.cast<float>());
  CHECK(c.intrins(0, 2) == 816.267f);
  CHECK(c.post_rot == Mat3<float>::Identity());
  // A zero quaternion is refused by check_camera, by name.
  Camera<float> z = c;
  z.rot = rotation_from_quaternion(0.f, 0.f, 0.f, 0.f);
  const Status s = check_camera(z, 4);
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(has(s, "camera 4: rot[0, 0] is nan"));
}

TEST_CASE("bev.geometry: the nuScenes rig and LSS's test-time augmentation equal the reference cases") {
  const auto c = RefCase::open("lss_default");
  REQUIRE(c->cams.size() == 6);
  auto rig = nuscenes_rig<float>();
  for (int k = 0; k < 6; ++k) {
    CAPTURE(nuscenes_camera_names[k]);
    lss_test_augmentation(rig[static_cast<std::size_t>(k)], 900, 1600, 128, 352);
    const Camera<float>& ours = rig[static_cast<std::size_t>(k)];
    const Camera<float>& ref = c->cams[static_cast<std::size_t>(k)];
    // Bit for bit: the same double values rounded once to float32 (the script builds them from
    // the same representative calibration in Python doubles; torch.Tensor rounds them).
    CHECK(ours.rot == ref.rot);
    CHECK(ours.trans == ref.trans);
    CHECK(ours.intrins == ref.intrins);
    CHECK(ours.post_rot == ref.post_rot);
    CHECK(ours.post_tran == ref.post_tran);
    CHECK(check_camera(ours, k).is_ok());
    // A proper rotation whose optical axis points at the nominal mounting yaw.
    const Eigen::Matrix3d r = ours.rot.cast<double>();
    CHECK((r * r.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() <= 4 * u32);
    CHECK(r.determinant() == doctest::Approx(1.0).epsilon(1e-6));
    const Eigen::Vector3d axis = r.col(2);
    const double nominal[6] = {55, 0, -55, 110, 180, -110};
    CHECK(std::fabs(std::remainder(std::atan2(axis(1), axis(0)) * 180 / kPi - nominal[k], 360.0)) <= 1e-4);
  }
  // LSS's documented test-time values (src/data.py sample_augmentation, 900x1600 -> 128x352).
  CHECK(rig[0].post_rot(0, 0) == 0.22f);
  CHECK(rig[0].post_rot(1, 1) == 0.22f);
  CHECK(rig[0].post_rot(2, 2) == 1.0f);
  CHECK(rig[0].post_tran == Vec3<float>(0, -48, 0));
  CHECK(front_camera<float>().rot == nuscenes_rig<float>()[1].rot);
  CHECK(front_camera<float>().trans == Vec3<float>(1.70f, 0.016f, 1.51f));
}

TEST_CASE("bev.geometry: lss_augmentation composes resize, crop, flip and rotation as img_transform") {
  // Against the 2-D maps applied one after another in double, to corners and the centre of the
  // raw image: post_rot * p + post_tran must be the image of p. Float32 rounding of the 2x2
  // entries (values <= 352) leaves at most a few 1e-5 pixels.
  const double resize = 0.2077, crop_x = 17, crop_y = 51, rot_deg = -3.3;
  const int fh = 128, fw = 352;
  for (bool flip : {false, true}) {
    Camera<float> cam;
    lss_augmentation(cam, resize, crop_x, crop_y, fh, fw, flip, rot_deg);
    CHECK(cam.post_rot(2, 2) == 1.0f);
    CHECK(cam.post_rot(0, 2) == 0.0f);
    CHECK(cam.post_rot(2, 0) == 0.0f);
    CHECK(cam.post_tran(2) == 0.0f);
    const double h = rot_deg * kPi / 180;
    for (const auto& p : {Eigen::Vector2d(0, 0), Eigen::Vector2d(1599, 899), Eigen::Vector2d(800, 450)}) {
      Eigen::Vector2d x = p * resize - Eigen::Vector2d(crop_x, crop_y);
      if (flip) x(0) = fw - x(0);
      const Eigen::Vector2d c(fw / 2.0, fh / 2.0);
      Eigen::Matrix2d a;  // get_rot(h): rotates the image content by h about the crop centre
      a << std::cos(h), std::sin(h), -std::sin(h), std::cos(h);
      x = a * (x - c) + c;
      const Eigen::Vector3d got = cam.post_rot.cast<double>() * Eigen::Vector3d(p(0), p(1), 1) + cam.post_tran.cast<double>();
      CHECK(std::fabs(got(0) - x(0)) <= 1e-3);
      CHECK(std::fabs(got(1) - x(1)) <= 1e-3);
    }
  }
}

TEST_CASE("bev.geometry: lss_augmentation reproduces the train-style augmentation of the reference case") {
  // The script draws resize, crop, flip and rotate per camera as LSS's sample_augmentation and
  // records them in __metadata__ "augmentation" (resize and rotate printed to 6 decimals). From
  // those parameters our post_rot must be torch's within 6e-7 (resize rounded by <= 5e-7, entries
  // |cos|, |sin| <= 1 times it; float rounding of 0.2-sized entries 1.5e-8) and post_tran within
  // 1e-4 px (rotate rounded by 1.7e-8 rad times the |crop| + |centre| ~ 600 px lever, plus a few
  // float32 ulp of 352-sized values, 3e-5 each).
  const auto c = RefCase::open("augmented");
  char text[1024];
  REQUIRE(c->st.file().metadata_value("augmentation", text, sizeof text));
  REQUIRE(std::strncmp(text, "train ", 6) == 0);
  const char* p = text + 6;
  for (std::size_t k = 0; k < c->cams.size(); ++k) {
    const char* colon = std::strchr(p, ':');
    REQUIRE(colon != nullptr);
    double resize = 0, rotate = 0;
    int crop_x = 0, crop_y = 0, flip = 0;
    REQUIRE(std::sscanf(colon + 1, "resize=%lf,crop=%d/%d,flip=%d,rotate=%lf", &resize, &crop_x, &crop_y, &flip,
                        &rotate) == 5);
    CAPTURE(k);
    Camera<float> ours;
    lss_augmentation(ours, resize, crop_x, crop_y, c->grid.final_h, c->grid.final_w, flip != 0, rotate);
    const Camera<float>& ref = c->cams[k];
    CHECK((ours.post_rot - ref.post_rot).cwiseAbs().maxCoeff() <= 6e-7f);
    CHECK((ours.post_tran - ref.post_tran).cwiseAbs().maxCoeff() <= 1e-4f);
    p = std::strchr(colon, ';');
    if (p == nullptr) break;
    ++p;
  }
}

TEST_CASE("bev.geometry: check_camera names the camera and the field") {
  Camera<float> good = front_camera<float>();
  REQUIRE(check_camera(good, 0).is_ok());
  auto bad = [&](auto edit, int index, const char* text, vdt::Errc code) {
    Camera<float> c = good;
    edit(c);
    const Status s = check_camera(c, index);
    CAPTURE(s.message());
    CHECK(s.code() == code);
    CHECK(has(s, text));
  };
  bad([](Camera<float>& c) { c.rot(1, 0) = NAN; }, 2, "camera 2: rot[1, 0] is nan", vdt::Errc::not_finite);
  bad([](Camera<float>& c) { c.trans(2) = INFINITY; }, 5, "camera 5: trans[2] is inf", vdt::Errc::not_finite);
  bad([](Camera<float>& c) { c.intrins(0, 2) = NAN; }, 1, "camera 1: intrins[0, 2] is nan", vdt::Errc::not_finite);
  bad([](Camera<float>& c) { c.post_tran(0) = NAN; }, 0, "camera 0: post_tran[0] is nan", vdt::Errc::not_finite);
  bad([](Camera<float>& c) { c.intrins(1, 1) = 0; }, 3, "camera 3: intrins is singular", vdt::Errc::invalid_argument);
  bad([](Camera<float>& c) { c.intrins = Mat3<float>::Zero(); }, 3, "camera 3: intrins is singular",
      vdt::Errc::invalid_argument);
  // Rank 2 up to float rounding: row 2 = row 0 + row 1.
  bad([](Camera<float>& c) { c.post_rot << 0.22f, 0.1f, 0, 0.3f, 0.22f, 0, 0.52f, 0.32f, 0; }, 4,
      "camera 4: post_rot is singular", vdt::Errc::invalid_argument);
  bad([](Camera<float>& c) { c.post_rot(2, 2) = 0; }, 1, "camera 1: post_rot is singular", vdt::Errc::invalid_argument);
}

TEST_CASE("bev.geometry: ego_motion_compensated moves a past camera's points by (R, t)") {
  const Camera<double> past = nuscenes_rig<double>()[2];
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.07, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const Eigen::Vector3d t(-2.5, 0.3, 0.01);
  const Camera<double> now = ego_motion_compensated(past, R, t);
  CameraGeometry<double> gp, gn;
  REQUIRE(prepare_geometry(past, 0, gp).is_ok());
  REQUIRE(prepare_geometry(now, 0, gn).is_ok());
  for (const auto& p : {Eigen::Vector3d(100, 40, 4), Eigen::Vector3d(1500, 850, 44)}) {
    const Eigen::Vector3d want = R * gp.ego_point(p(0), p(1), p(2)) + t;
    // double rounding of two 3x3 products on ~50 m points: far below 1e-12 m.
    CHECK((gn.ego_point(p(0), p(1), p(2)) - want).cwiseAbs().maxCoeff() <= 1e-12);
  }
  CHECK(now.intrins == past.intrins);
}

// ---- frustum and geometry against torch -----------------------------------------------------------

TEST_CASE("bev.geometry: create_frustum equals LSS's torch frustum bit for bit") {
  for (const char* name : case_names) {
    CAPTURE(std::string(name));
    const auto c = RefCase::open(name);
    const auto want = c->get<float>("frustum");
    std::vector<float> got(c->grid.points_per_camera() * 3);
    REQUIRE(create_frustum(c->grid, Span<float>(got)).is_ok());
    REQUIRE(got.size() == want.size());
    std::size_t differ = 0;
    for (std::size_t i = 0; i < got.size(); ++i) differ += std::memcmp(&got[i], &want[i], sizeof(float)) != 0;
    CHECK(differ == 0);
  }
  // The pixel positions are linspace's, not cell centres: the first at 0, the last at W - 1.
  const GridSpec g;
  std::vector<double> f(g.points_per_camera() * 3);
  REQUIRE(create_frustum(g, Span<double>(f)).is_ok());
  CHECK(f[0] == 0.0);
  CHECK(f[3 * 21] == 351.0);
  CHECK(f[3 * (22 * 7) + 1] == 127.0);
  CHECK(f[f.size() - 1] == 44.0);
}

namespace {
// max over points and axes of |ours - torch| / (u m), m = magnitude() of the point.
template <class S>
double geometry_error_ratio(const RefCase& c) {
  const auto cams = cast_cams<S>(c.cams);
  const auto cams_d = cast_cams<double>(c.cams);
  std::vector<S> got(cams.size() * c.grid.points_per_camera() * 3);
  const Status s = get_geometry(c.grid, Span<const Camera<S>>(cams.data(), cams.size()), Span<S>(got));
  REQUIRE_MESSAGE(s.is_ok(), s.message());
  const auto want = c.get<float>("geom");
  const auto frustum = c.get<float>("frustum");
  REQUIRE(got.size() == want.size());
  const std::size_t per_cam = c.grid.points_per_camera();
  double worst = 0;
  for (std::size_t n = 0; n < cams.size(); ++n) {
    for (std::size_t p = 0; p < per_cam; ++p) {
      const float* f = &frustum[3 * p];
      const Eigen::Vector3d m = magnitude(cams_d[n], f[0], f[1], f[2]);
      for (int a = 0; a < 3; ++a) {
        const std::size_t i = 3 * (n * per_cam + p) + static_cast<std::size_t>(a);
        const double e = std::fabs(static_cast<double>(got[i]) - static_cast<double>(want[i]));
        worst = std::max(worst, e / (u32 * m(a)));
      }
    }
  }
  return worst;
}
}  // namespace

TEST_CASE("bev.geometry: get_geometry matches LSS's torch get_geometry (float and double)") {
  // Tolerance, per coordinate: |ours - torch| <= 40 u m, u = 2^-24, m = sum_j |rot K^-1|_ij |r_j| +
  // |trans_i| (magnitude() above). Both sides run the same float operations in the same order
  // (torch's small-bmm kernel sums ((a0 x0 + a1 x1) + a2 x2), as detail::matvec), except the two
  // 3x3 inverses (our LU against LAPACK's getrf and solves). Each side's error relative to m is at
  // most: post_rot^-1 and K^-1 entries 4u each (LU with partial pivoting of these near-triangular
  // matrices: |L||U| = |A|), p - post_tran u, q = post_rot^-1 a 3u (gamma_3), r = q q_z u,
  // rot K^-1 3u, the final 3-term product 3u, + trans u: below 20u, so 40u for the difference of
  // two such results. The double path's own error is negligible, so it gets the same bound. The
  // measured ratio is printed; it is far below the bound.
  for (const char* name : case_names) {
    CAPTURE(std::string(name));
    const auto c = RefCase::open(name);
    const double rf = geometry_error_ratio<float>(*c);
    const double rd = geometry_error_ratio<double>(*c);
    MESSAGE(std::string(name) << ": max |ours - torch| / (u m): float " << rf << ", double " << rd);
    CHECK(rf <= 40);
    CHECK(rd <= 40);
  }
}

TEST_CASE("bev.geometry: get_geometry in float is within the one-sided bound of double") {
  // The per-side half of the bound above: our float points against our double points (whose own
  // error is ~1e-16 relative) from the same float32 inputs, at most 20 u m per coordinate.
  const auto c = RefCase::open("augmented");  // rotated and flipped post_rots: full 2x2 inverses
  const auto cams_d = cast_cams<double>(c->cams);
  const std::size_t per_cam = c->grid.points_per_camera();
  std::vector<float> pf(c->cams.size() * per_cam * 3);
  std::vector<double> pd(pf.size()), frustum(per_cam * 3);
  REQUIRE(get_geometry(c->grid, Span<const Camera<float>>(c->cams.data(), c->cams.size()), Span<float>(pf)).is_ok());
  REQUIRE(get_geometry(c->grid, Span<const Camera<double>>(cams_d.data(), cams_d.size()), Span<double>(pd)).is_ok());
  REQUIRE(create_frustum(c->grid, Span<double>(frustum)).is_ok());
  double worst = 0;
  for (std::size_t n = 0; n < cams_d.size(); ++n) {
    for (std::size_t p = 0; p < per_cam; ++p) {
      const Eigen::Vector3d m = magnitude(cams_d[n], frustum[3 * p], frustum[3 * p + 1], frustum[3 * p + 2]);
      for (std::size_t a = 0; a < 3; ++a) {
        const std::size_t i = 3 * (n * per_cam + p) + a;
        worst = std::max(worst, std::fabs(static_cast<double>(pf[i]) - pd[i]) / (u32 * m(static_cast<int>(a))));
      }
    }
  }
  MESSAGE("max |float - double| / (u m) = " << worst);
  CHECK(worst <= 20);
}

namespace {
std::size_t ego_point_mismatches(const GridSpec& g, const std::array<Camera<float>, 6>& rig) {
  std::vector<float> pts(rig.size() * g.points_per_camera() * 3), frustum(g.points_per_camera() * 3);
  REQUIRE(get_geometry(g, Span<const Camera<float>>(rig.data(), rig.size()), Span<float>(pts)).is_ok());
  REQUIRE(create_frustum(g, Span<float>(frustum)).is_ok());
  std::size_t differ = 0;
  for (std::size_t n = 0; n < rig.size(); ++n) {
    CameraGeometry<float> cg;
    REQUIRE(prepare_geometry(rig[n], static_cast<int>(n), cg).is_ok());
    for (std::size_t p = 0; p < g.points_per_camera(); ++p) {
      const Vec3<float> e = cg.ego_point(frustum[3 * p], frustum[3 * p + 1], frustum[3 * p + 2]);
      const float* got = &pts[3 * (n * g.points_per_camera() + p)];
      differ += e(0) != got[0] || e(1) != got[1] || e(2) != got[2];
    }
  }
  return differ;
}
}  // namespace

TEST_CASE("bev.geometry: get_geometry round trip - every ego point projects back to its pixel and depth") {
  // In double, through the camera model directly: cam = rot^T (P - trans), K cam / cam_z is the
  // raw pixel, post_rot * raw + post_tran the frustum pixel, and cam_z the depth. Relative 1e-12:
  // a few dozen double roundings on values <= 2000.
  auto rig = nuscenes_rig<double>();
  for (auto& cam : rig) lss_test_augmentation(cam, 900, 1600, 128, 352);
  rig[3].post_rot.topLeftCorner<2, 2>() << 0.2, 0.03, -0.03, 0.2;  // a rotated augmentation too
  const GridSpec g;
  std::vector<double> frustum(g.points_per_camera() * 3), pts(rig.size() * g.points_per_camera() * 3);
  REQUIRE(create_frustum(g, Span<double>(frustum)).is_ok());
  REQUIRE(get_geometry(g, Span<const Camera<double>>(rig.data(), rig.size()), Span<double>(pts)).is_ok());
  double worst = 0;
  for (std::size_t n = 0; n < rig.size(); ++n) {
    for (std::size_t p = 0; p < g.points_per_camera(); ++p) {
      const Eigen::Map<const Eigen::Vector3d> P(&pts[3 * (n * g.points_per_camera() + p)]);
      const Eigen::Map<const Eigen::Vector3d> f(&frustum[3 * p]);
      const Eigen::Vector3d cam = rig[n].rot.transpose() * (P - rig[n].trans);
      const Eigen::Vector3d raw = rig[n].intrins * cam / cam(2);
      const Eigen::Vector3d pix = rig[n].post_rot * raw + rig[n].post_tran;
      worst = std::max({worst, std::fabs(pix(0) - f(0)) / 352, std::fabs(pix(1) - f(1)) / 352,
                        std::fabs(cam(2) - f(2)) / 45});
    }
  }
  CHECK(worst <= 1e-12);

  // CameraGeometry::ego_point (one point) and get_geometry's row loop run the same operations in
  // the same order: equal bit for bit, also across get_geometry's 64-column blocks (fW = 100).
  auto rig_f = nuscenes_rig<float>();
  for (auto& cam : rig_f) lss_test_augmentation(cam, 900, 1600, 128, 352);
  GridSpec wide = g;
  wide.final_h = 32;
  wide.final_w = 1600;
  CHECK(ego_point_mismatches(g, rig_f) == 0);
  CHECK(ego_point_mismatches(wide, rig_f) == 0);
}

TEST_CASE("bev.geometry: get_geometry and create_frustum refuse bad input by name") {
  const GridSpec g;
  auto rig = nuscenes_rig<float>();
  std::vector<float> pts(6 * g.points_per_camera() * 3);
  const Span<const Camera<float>> cams(rig.data(), rig.size());
  {
    const Status s = get_geometry(g, cams, Span<float>(pts.data(), pts.size() - 3));
    CHECK(s.code() == vdt::Errc::shape_mismatch);
    CHECK(has(s, "points has 129885 elements, expected N x D x fH x fW x 3 = 6 x 41 x 8 x 22 x 3 = 129888"));
  }
  {
    rig[4].intrins(0, 0) = 0;
    rig[4].intrins(0, 2) = 0;  // a zero first row
    const Status s = get_geometry(g, cams, Span<float>(pts));
    CHECK(s.code() == vdt::Errc::invalid_argument);
    CHECK(has(s, "camera 4: intrins is singular"));
    rig[4] = nuscenes_rig<float>()[4];
    rig[1].trans(0) = NAN;
    CHECK(has(get_geometry(g, cams, Span<float>(pts)), "camera 1: trans[0] is nan"));
  }
  {
    GridSpec b = g;
    b.d.step = 0;
    CHECK(has(get_geometry(b, cams, Span<float>(pts)), "dbound: step 0"));
    std::vector<float> f(g.points_per_camera() * 3 + 1);
    const Status s = create_frustum(g, Span<float>(f));
    CHECK(s.code() == vdt::Errc::shape_mismatch);
    CHECK(has(s, "frustum has 21649 elements, expected D x fH x fW x 3 = 41 x 8 x 22 x 3 = 21648"));
  }
}

// ---- voxelisation ---------------------------------------------------------------------------------

TEST_CASE("bev.geometry: voxel_cells trunc reproduces LSS's .long() quirks; floor is the geometric grid") {
  const GridSpec g;  // x, y in [-50, 50) at 0.5 m, one z cell over [-10, 10)
  // LSS (trunc toward zero): x = -50.2 -> (-0.2 / 0.5 = -0.4) -> cell 0, kept; x = -50.5 -> -1,
  // dropped; x = -49.5 -> 1; z = -29.9 -> (-19.9 / 20 = -0.995) -> 0, kept. floor drops -50.2 and
  // z = -29.9. Expected cells (ix * 200 + iy) * 1 + iz from those indices, iy = (0 + 50) / 0.5.
  const float pts[] = {-50.2f, 0, 0, -50.5f, 0, 0, -49.5f, 0, 0, 0, 0, -29.9f, 49.9f, -50.f, 9.9f, 50.f, 0, 0};
  const std::int32_t trunc_want[] = {0 * 200 + 100, -1, 1 * 200 + 100, 100 * 200 + 100, 199 * 200 + 0, -1};
  const std::int32_t floor_want[] = {-1, -1, 1 * 200 + 100, -1, 199 * 200 + 0, -1};
  std::int32_t cells[6];
  REQUIRE(voxel_cells(g, Voxelize::trunc, Span<const float>(pts), Span<std::int32_t>(cells)).is_ok());
  for (int i = 0; i < 6; ++i) CHECK(cells[i] == trunc_want[i]);
  REQUIRE(voxel_cells(g, Voxelize::floor, Span<const float>(pts), Span<std::int32_t>(cells)).is_ok());
  for (int i = 0; i < 6; ++i) CHECK(cells[i] == floor_want[i]);
  // floor is the default, and the value-initialised mode.
  CHECK(Voxelize{} == Voxelize::floor);
  std::int32_t cells_default[6];
  REQUIRE(voxel_cells(g, Span<const float>(pts), Span<std::int32_t>(cells_default)).is_ok());
  for (int i = 0; i < 6; ++i) CHECK(cells_default[i] == floor_want[i]);
  // In double the same decisions (the quirk is in the rounding mode, not the precision).
  const double ptsd[] = {-50.2, 0, 0, -50.5, 0, 0, -49.5, 0, 0, 0, 0, -29.9, 49.9, -50, 9.9, 50, 0, 0};
  REQUIRE(voxel_cells(g, Voxelize::trunc, Span<const double>(ptsd), Span<std::int32_t>(cells)).is_ok());
  for (int i = 0; i < 6; ++i) CHECK(cells[i] == trunc_want[i]);

  // The cell order is LSS's, x slowest then y then z: with nz = 4 over [-8, 8).
  GridSpec m = g;
  m.z = {-8, 8, 4};
  const float p2[] = {-49.9f, -49.9f, 7.9f, -49.9f, -49.4f, -8.f};
  std::int32_t c2[2];
  REQUIRE(voxel_cells(m, Voxelize::floor, Span<const float>(p2), Span<std::int32_t>(c2)).is_ok());
  CHECK(c2[0] == 3);      // (0 * 200 + 0) * 4 + 3
  CHECK(c2[1] == 1 * 4);  // (0 * 200 + 1) * 4 + 0
}

TEST_CASE("bev.geometry: voxel_cells equals torch's voxel index on torch's points (trunc and floor)") {
  for (const char* name : case_names) {
    CAPTURE(std::string(name));
    const auto c = RefCase::open(name);
    const auto geom = c->get<float>("geom");
    const auto want = c->get<std::int64_t>("cells");
    const auto want_floor = c->get<std::int64_t>("cells_floor");
    std::vector<std::int32_t> got(want.size());
    REQUIRE(voxel_cells(c->grid, Voxelize::trunc, Span<const float>(geom), Span<std::int32_t>(got)).is_ok());
    std::size_t differ = 0, kept = 0;
    for (std::size_t i = 0; i < got.size(); ++i) {
      differ += got[i] != want[i];
      kept += got[i] >= 0;
    }
    CHECK(differ == 0);
    CHECK(kept > 0);
    REQUIRE(voxel_cells(c->grid, Voxelize::floor, Span<const float>(geom), Span<std::int32_t>(got)).is_ok());
    differ = 0;
    for (std::size_t i = 0; i < got.size(); ++i) differ += got[i] != want_floor[i];
    CHECK(differ == 0);
  }
}

TEST_CASE("bev.geometry: on our own points, trunc cells differ from torch's only at cell boundaries") {
  // Our geometry is within 40 u m of torch's (above); a point may change cell only when it lies
  // that close to a cell boundary. Every differing point must be such a point.
  for (const char* name : case_names) {
    CAPTURE(std::string(name));
    const auto c = RefCase::open(name);
    const auto want = c->get<std::int64_t>("cells");
    const auto torch_geom = c->get<float>("geom");
    std::vector<float> geom(torch_geom.size());
    REQUIRE(get_geometry(c->grid, Span<const Camera<float>>(c->cams.data(), c->cams.size()), Span<float>(geom)).is_ok());
    std::vector<std::int32_t> got(want.size());
    REQUIRE(voxel_cells(c->grid, Voxelize::trunc, Span<const float>(geom), Span<std::int32_t>(got)).is_ok());
    const Bound* axes[3] = {&c->grid.x, &c->grid.y, &c->grid.z};
    const auto cams_d = cast_cams<double>(c->cams);
    const auto frustum = c->get<float>("frustum");
    const std::size_t per_cam = c->grid.points_per_camera();
    std::size_t differ = 0, unexplained = 0;
    for (std::size_t i = 0; i < got.size(); ++i) {
      if (got[i] == want[i]) continue;
      ++differ;
      const float* f = &frustum[3 * (i % per_cam)];
      const Eigen::Vector3d m = magnitude(cams_d[i / per_cam], f[0], f[1], f[2]);
      bool near = false;
      for (int a = 0; a < 3; ++a) {
        const double p = torch_geom[3 * i + static_cast<std::size_t>(a)];
        const double q = (p - axes[a]->lower) / axes[a]->step;
        const double dist = std::fabs(q - std::round(q)) * axes[a]->step;  // metres to the nearest boundary
        near = near || dist <= 40 * u32 * m(a) + 2 * u32 * std::fabs(p);  // the geometry bound + q's rounding
      }
      unexplained += !near;
    }
    MESSAGE(std::string(name) << ": " << differ << " of " << got.size() << " trunc cells differ (boundary points)");
    CHECK(unexplained == 0);
  }
}

TEST_CASE("bev.geometry: voxel_cells refuses non-finite points and mismatched spans by name") {
  const GridSpec g;
  const float pts[] = {1, 2, 3, 4, NAN, 6};
  std::int32_t cells[2];
  Status s = voxel_cells(g, Voxelize::floor, Span<const float>(pts), Span<std::int32_t>(cells));
  CHECK(s.code() == vdt::Errc::not_finite);
  CHECK(has(s, "point 1 (4, nan, 6) is not finite"));
  s = voxel_cells(g, Voxelize::trunc, Span<const float>(pts, 5), Span<std::int32_t>(cells));
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(has(s, "points has 5 elements, not a multiple of 3"));
  s = voxel_cells(g, Voxelize::trunc, Span<const float>(pts), Span<std::int32_t>(cells, 1));
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(has(s, "cells has 1 elements, expected one per point: 2"));
  const float inf_pt[] = {INFINITY, 0, 0};
  CHECK(has(voxel_cells(g, Voxelize::trunc, Span<const float>(inf_pt), Span<std::int32_t>(cells, 1)),
            "point 0 (inf, 0, 0) is not finite"));
}

TEST_CASE("bev.geometry: create_frustum, get_geometry and voxel_cells allocate nothing") {
  const GridSpec g;
  auto rig = nuscenes_rig<float>();
  for (auto& cam : rig) lss_test_augmentation(cam, 900, 1600, 128, 352);
  std::vector<float> frustum(g.points_per_camera() * 3), pts(rig.size() * g.points_per_camera() * 3);
  std::vector<std::int32_t> cells(rig.size() * g.points_per_camera());
  bool ok = false;
  const auto counts = vdt::testing::count_allocations([&] {
    ok = create_frustum(g, Span<float>(frustum)).is_ok() &&
         get_geometry(g, Span<const Camera<float>>(rig.data(), rig.size()), Span<float>(pts)).is_ok() &&
         voxel_cells(g, Voxelize::floor, Span<const float>(pts), Span<std::int32_t>(cells)).is_ok();
  });
  CHECK(ok);
  CHECK(counts.total() == 0);
  std::size_t kept = 0;
  for (const std::int32_t c : cells) kept += c >= 0;
  CHECK(kept > cells.size() / 2);  // the nuScenes rig at 4-44 m mostly lands inside +-50 m
}
