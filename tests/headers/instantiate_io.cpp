// io's templates instantiated for typical arguments (archives, reports, conversions, writers,
// the binder on an Owned and a Borrowed module), in a TU that the header check links
// (cmake/VdtHeaderCheck.cmake).
#include <cstddef>
#include <cstdint>
#include <string_view>

#include <vdt/io.hpp>
#include <vdt/nn/layers.hpp>

namespace io = vdt::io;

template class io::SafetensorsArchive<16>;
template class io::BindReport<>;
template class io::BindReport<4>;

vdt::Status vdt_instantiate_io(const char* path, const void* bytes, std::size_t size, float* f, double* d,
                               std::int32_t* i, bool* b) noexcept {
  io::SafetensorsArchive<16> weights;
  VDT_TRY(weights.open(bytes, size));
  VDT_ASSIGN_OR_RETURN(const io::TensorInfo npy, io::parse_npy(bytes, size));
  VDT_TRY(npy.copy_to(f, 1));
  VDT_TRY(npy.copy_to(d, 1));
  VDT_TRY(npy.copy_to(i, 1));
  VDT_TRY(npy.copy_to(b, 1));
  if (npy.view<float>() == nullptr) return vdt::Status(vdt::Errc::unsupported, "not a float view");

  vdt::nn::Linear<float, 4, 3> owned;
  vdt::nn::Linear<float, 4, 3, true, vdt::nn::Borrowed> borrowed;
  io::BindReport<> report;
  VDT_TRY(io::bind(owned, weights.archive(), "owned.", report));
  io::BindOptions convert;
  convert.convert_dtypes = true;
  VDT_TRY(io::bind(owned, weights.archive(), "owned.", report, convert));
  VDT_TRY(io::bind(borrowed, weights.archive(), "borrowed.", report));

  // Both writers into a counting sink, and into a file.
  std::uint64_t written = 0;
  auto count = [&written](const void*, std::size_t n) noexcept {
    written += n;
    return true;
  };
  io::TensorInfo table[1] = {npy};
  VDT_TRY(io::write_npy(count, npy));
  VDT_TRY(io::write_safetensors(count, table, 1));
  VDT_TRY(io::write_file(path, [&](io::FileSink sink) noexcept { return io::write_npy(sink, npy); }));
  VDT_ASSIGN_OR_RETURN(const io::FileBuffer file, io::FileBuffer::read(path));
  return written > 0 && file.size() > 0 ? vdt::Status{} : vdt::Status(vdt::Errc::io_error, "wrote ", written);
}
