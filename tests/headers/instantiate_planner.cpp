// planner's templates instantiated for the default configuration (float), its Borrowed-storage
// variant and the Pipeline, in a TU that the header check links (cmake/VdtHeaderCheck.cmake). The
// tests instantiate the switch combinations.
#include <vdt/planner.hpp>

namespace planner = vdt::planner;

namespace instantiate_planner {
struct BorrowedDefault : planner::DefaultConfig {
  using storage = vdt::nn::Borrowed;  // views into a bound file
};
}  // namespace instantiate_planner

template class planner::Policy<planner::DefaultConfig>;
template class planner::Policy<instantiate_planner::BorrowedDefault>;
template class planner::Pipeline<planner::DefaultConfig>;
template void planner::to_repr<float>(planner::PathRepr, vdt::Span<const float>, vdt::Span<float>) noexcept;
template void planner::from_repr<float>(planner::PathRepr, vdt::Span<const float>, vdt::Span<float>) noexcept;
template void planner::normalise<float>(vdt::Span<float>, const float*, const float*) noexcept;
template void planner::unnormalise<float>(vdt::Span<float>, const float*, const float*) noexcept;
