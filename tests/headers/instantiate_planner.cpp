// planner's templates instantiated for the default configuration (float), in a TU that the
// header check links (cmake/VdtHeaderCheck.cmake). The tests instantiate the switch combinations.
#include <vdt/planner.hpp>

namespace planner = vdt::planner;

template class planner::Policy<planner::DefaultConfig>;
template void planner::to_repr<float>(planner::PathRepr, vdt::Span<const float>, vdt::Span<float>) noexcept;
template void planner::from_repr<float>(planner::PathRepr, vdt::Span<const float>, vdt::Span<float>) noexcept;
template void planner::normalise<float>(vdt::Span<float>, const float*, const float*) noexcept;
template void planner::unnormalise<float>(vdt::Span<float>, const float*, const float*) noexcept;
