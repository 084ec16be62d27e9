// sim's templates instantiated in a TU that the header check links (cmake/VdtHeaderCheck.cmake):
// the rest of the module is inline double-precision code, which the link itself checks (two TUs
// include every header).
#include <vdt/sim.hpp>

template vdt::Expected<std::array<double, 2 * vdt::sim::kFutureSteps>> vdt::sim::residual_of<vdt::sim::AnswerResponse>(
    const vdt::sim::AnswerResponse&, const vdt::sim::Frame&) noexcept;
