// eval's templates instantiated for float (deployment) and double (the reference), in a TU that
// the header check links (cmake/VdtHeaderCheck.cmake).
#include <cstdint>

#include <vdt/eval.hpp>

namespace ev = vdt::eval;
using vdt::Span;
using vdt::Status;

// frames.hpp
template void ev::lidar_to_ego<float>(float, float, float&, float&) noexcept;
template void ev::lidar_to_ego<double>(double, double, double&, double&) noexcept;
template void ev::ego_to_lidar<float>(float, float, float&, float&) noexcept;
template void ev::ego_to_lidar<double>(double, double, double&, double&) noexcept;
template std::size_t ev::lidar_to_ego_path<float>(Span<float>) noexcept;
template std::size_t ev::lidar_to_ego_path<double>(Span<double>) noexcept;
template std::size_t ev::ego_to_lidar_path<float>(Span<float>) noexcept;
template std::size_t ev::ego_to_lidar_path<double>(Span<double>) noexcept;
template float ev::lidar_yaw_to_ego<float>(float) noexcept;
template double ev::ego_yaw_to_lidar<double>(double) noexcept;
template double ev::mmdet3d_yaw_to_lidar<double>(double) noexcept;

// box.hpp, collision_raster.hpp, collision_exact.hpp, occupancy.hpp
template struct ev::OrientedBox<float>;
template struct ev::OrientedBox<double>;
template struct ev::AgentBox<float>;
template struct ev::AgentBox<double>;
template void ev::box_collisions<float>(const ev::MetricConvention&, const ev::EgoFootprint&, Span<const float>,
                                        ev::OccupancyView, Span<std::uint8_t>) noexcept;
template void ev::box_collisions<double>(const ev::MetricConvention&, const ev::EgoFootprint&, Span<const double>,
                                         ev::OccupancyView, Span<std::uint8_t>) noexcept;
template void ev::point_collisions<float>(const ev::MetricConvention&, Span<const float>, ev::OccupancyView,
                                          Span<std::uint8_t>) noexcept;
template void ev::point_collisions<double>(const ev::MetricConvention&, Span<const double>, ev::OccupancyView,
                                           Span<std::uint8_t>) noexcept;
template Status ev::exact_collisions<float>(const ev::MetricConvention&, Span<const float>,
                                            Span<const ev::AgentBox<float>>, Span<std::uint8_t>) noexcept;
template Status ev::exact_collisions<double>(const ev::MetricConvention&, Span<const double>,
                                             Span<const ev::AgentBox<double>>, Span<std::uint8_t>) noexcept;
template Status ev::rasterize<float>(Span<const ev::AgentBox<float>>, ev::OccupancyClasses, const ev::GridSpec&,
                                     ev::RasterRule, ev::OccupancyMap) noexcept;
template Status ev::rasterize<double>(Span<const ev::AgentBox<double>>, ev::OccupancyClasses, const ev::GridSpec&,
                                      ev::RasterRule, ev::OccupancyMap) noexcept;

// metrics.hpp
template struct ev::SampleView<float>;
template struct ev::SampleView<double>;
template Status ev::MetricAccumulator::evaluate<float>(const ev::SampleView<float>&, ev::SampleResult&) const noexcept;
template Status ev::MetricAccumulator::evaluate<double>(const ev::SampleView<double>&, ev::SampleResult&) const noexcept;
template Status ev::MetricAccumulator::add<float>(const ev::SampleView<float>&) noexcept;
template Status ev::MetricAccumulator::add<double>(const ev::SampleView<double>&) noexcept;
