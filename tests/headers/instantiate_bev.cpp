// bev's templates instantiated for typical arguments (float for deployment, double for the
// reference), in a TU that the header check links (cmake/VdtHeaderCheck.cmake).
#include <array>
#include <cstdint>

#include <vdt/bev.hpp>

namespace bev = vdt::bev;
using vdt::Span;
using vdt::Status;

// camera.hpp
template struct bev::Camera<float>;
template struct bev::Camera<double>;
template Status bev::check_camera<float>(const bev::Camera<float>&, int) noexcept;
template Status bev::check_camera<double>(const bev::Camera<double>&, int) noexcept;
template bev::Mat3<float> bev::rotation_from_quaternion<float>(float, float, float, float) noexcept;
template bev::Mat3<double> bev::rotation_from_quaternion<double>(double, double, double, double) noexcept;
template bev::Camera<float> bev::with_quaternion<float>(float, float, float, float, const bev::Vec3<float>&,
                                                        const bev::Mat3<float>&) noexcept;
template void bev::lss_augmentation<float>(bev::Camera<float>&, double, double, double, int, int, bool, double) noexcept;
template void bev::lss_test_augmentation<float>(bev::Camera<float>&, int, int, int, int, double) noexcept;
template void bev::lss_test_augmentation<double>(bev::Camera<double>&, int, int, int, int, double) noexcept;
template std::array<bev::Camera<float>, 6> bev::nuscenes_rig<float>() noexcept;
template std::array<bev::Camera<double>, 6> bev::nuscenes_rig<double>() noexcept;
template bev::Camera<float> bev::front_camera<float>() noexcept;
template bev::Camera<float> bev::ego_motion_compensated<float>(const bev::Camera<float>&, const bev::Mat3<float>&,
                                                               const bev::Vec3<float>&) noexcept;

// grid.hpp
namespace vdt_header_check {
struct MultiZGrid : bev::LssGridConfig {
  static constexpr bev::Bound z{-10, 10, 5};
};
}  // namespace vdt_header_check
template struct bev::FixedGrid<bev::LssGridConfig>;
template struct bev::FixedGrid<vdt_header_check::MultiZGrid>;

// geometry.hpp
template struct bev::CameraGeometry<float>;
template struct bev::CameraGeometry<double>;
template struct bev::VoxelAxis<float>;
template struct bev::VoxelAxis<double>;
template Status bev::create_frustum<float>(const bev::GridSpec&, Span<float>) noexcept;
template Status bev::create_frustum<double>(const bev::GridSpec&, Span<double>) noexcept;
template Status bev::prepare_geometry<float>(const bev::Camera<float>&, int, bev::CameraGeometry<float>&) noexcept;
template Status bev::get_geometry<float>(const bev::GridSpec&, Span<const bev::Camera<float>>, Span<float>) noexcept;
template Status bev::get_geometry<double>(const bev::GridSpec&, Span<const bev::Camera<double>>, Span<double>) noexcept;
template Status bev::voxel_cells<float>(const bev::GridSpec&, bev::Voxelize, Span<const float>,
                                        Span<std::int32_t>) noexcept;
template Status bev::voxel_cells<double>(const bev::GridSpec&, bev::Voxelize, Span<const double>,
                                         Span<std::int32_t>) noexcept;
template Status bev::voxel_cells<float>(const bev::GridSpec&, Span<const float>, Span<std::int32_t>) noexcept;

// lift.hpp
template Status bev::depth_softmax<float>(Span<const float>, const bev::SplatShape&, Span<float>) noexcept;
template Status bev::depth_softmax<double>(Span<const double>, const bev::SplatShape&, Span<double>) noexcept;
template Status bev::depth_softmax<float>(Span<const float>, int, int, int, int, Span<float>) noexcept;
template Status bev::transpose_features<float>(Span<const float>, const bev::SplatShape&, Span<float>) noexcept;
template Status bev::lift_outer_product<float>(Span<const float>, Span<const float>, const bev::SplatShape&,
                                               Span<float>) noexcept;

// splat.hpp
template Status bev::splat_reference<float>(const bev::SplatShape&, Span<const std::int32_t>, Span<const float>,
                                            Span<const float>, bev::BevLayout, Span<float>) noexcept;
template Status bev::splat_reference<double>(const bev::SplatShape&, Span<const std::int32_t>, Span<const double>,
                                             Span<const double>, bev::BevLayout, Span<double>) noexcept;
template Status bev::stack_frames<float>(Span<const bev::Camera<float>>, std::size_t, Span<const bev::Mat3<float>>,
                                         Span<const bev::Vec3<float>>, Span<bev::Camera<float>>) noexcept;

// splat_plan.hpp
template Status bev::SplatPlan::splat<float>(Span<const float>, Span<const float>, Span<float>,
                                             bev::SplatWrite) const noexcept;
template Status bev::SplatPlan::splat<double>(Span<const double>, Span<const double>, Span<double>,
                                              bev::SplatWrite) const noexcept;
template Status bev::SplatPlan::splat_nchw<float>(Span<const float>, Span<const float>, Span<float>, Span<float>,
                                                  bev::SplatWrite) const noexcept;

// raycast.hpp
template struct bev::Box<float>;
template struct bev::RayHit<float>;
template Status bev::raycast<float>(const bev::GridSpec&, Span<const bev::Camera<float>>, Span<const bev::Box<float>>,
                                    Span<float>, Span<std::int32_t>, bool) noexcept;
template Status bev::raycast<double>(const bev::GridSpec&, Span<const bev::Camera<double>>,
                                     Span<const bev::Box<double>>, Span<double>, Span<std::int32_t>, bool) noexcept;
template Status bev::one_hot_depth<float>(const bev::GridSpec&, Span<const float>, Span<float>) noexcept;
template Status bev::class_features<float>(Span<const std::int32_t>, std::size_t, std::size_t, Span<float>) noexcept;
template std::array<bev::Box<float>, 8> bev::round_trip_scene<float>() noexcept;

// compress.hpp, depth_net.hpp (the default configs: LSS's 64 x 200 x 200 grid to 10 x 10 tokens
// of 128; CamEncode's 512 -> 41 + 64 depthnet), Owned and Borrowed.
namespace vdt_header_check {
struct BorrowedBfcPool : bev::BfcPoolConfig {
  using storage = vdt::nn::Borrowed;
};
}  // namespace vdt_header_check
template struct bev::BfcPool<>;
template struct bev::BfcPool<vdt_header_check::BorrowedBfcPool>;
template struct bev::BfcConv<>;
template struct bev::DepthNet<float>;
template struct bev::DepthNet<double, 64, 8, 16, vdt::nn::Borrowed>;

// The plan's build and the owning form (non-templates, compiled through a call).
vdt::Status vdt_instantiate_bev(Span<const std::int32_t> cells, Span<std::int32_t> storage) {
  const bev::SplatShape shape = bev::splat_shape(bev::GridSpec{}, 6, 64);
  bev::SplatPlan plan;
  VDT_TRY(bev::SplatPlan::build(shape, bev::BevLayout::lss, cells, storage, plan));
  bev::OwnedSplatPlan owned;
  return owned.build(shape, bev::BevLayout::bevdet, cells);
}
