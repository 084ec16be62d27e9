// libFuzzer target: a .npy file end to end. The input is written to a temp file and loaded with
// FileBuffer::read, parsed, converted every way, and bound as the weight "weight" (io::bind into
// a [4, 3] visit_weights module, and into nn modules, owned and borrowed, e.g. a Linear<3, 4>).
#include <cstddef>
#include <cstdint>

#include "fuzz_common.hpp"
#include "vdt/io/npy.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const vdt::io::FileBuffer file = vdt_fuzz::load_through_file(data, size);
  auto t = vdt::io::parse_npy(file.data(), file.size());
  if (!t.has_value()) return 0;
  vdt::io::TensorInfo named = *t;
  named.name = "weight";
  const vdt::io::Archive archive{&named, 1};
  vdt_fuzz::use_tensor(named, archive);
  vdt_fuzz::bind_everything(archive);
  return 0;
}
