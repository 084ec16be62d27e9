// core's templates instantiated explicitly (every member compiled for these arguments) and its
// function templates called, in a TU that the header check links (cmake/VdtHeaderCheck.cmake).
#include <vdt/core.hpp>

template class vdt::Span<float>;
template class vdt::Span<const double>;
template class vdt::Expected<int>;
template class vdt::Expected<const float*>;
template class vdt::Workspace<float>;
template class vdt::Workspace<double>;
template class vdt::RunningMoments<double, 4>;
template class vdt::RunningMoments<float, 3, vdt::Moments::variance>;

vdt::Status vdt_instantiate_core(float* out, std::size_t n) noexcept {
  vdt::PhiloxStream rng(42);
  rng.fill_normal(out, n);
  out[0] = rng.uniform<float>() + static_cast<float>(rng.normal<double>());
  const vdt::PhiloxCounter block = vdt::philox4x32<10>({0, 0, 0, 0}, {0, 0});
  out[1] = static_cast<float>(block[0]);
  vdt::Status s(vdt::Errc::invalid_argument, "n is ", n, ", ", 0.5, ", ", out[0]);
  s.append(" (at '", "x", "')");
  return s;
}
