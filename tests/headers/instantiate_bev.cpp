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
