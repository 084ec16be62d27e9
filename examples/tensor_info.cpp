// vdt_tensor_info: list the tensors of a safetensors or .npy file, with statistics.
//
//   vdt_tensor_info model.safetensors
//   vdt_tensor_info --json weights.npy
//
// A bad file gets the reader's Status (what is wrong and where) and exit code 1.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/io.hpp>

namespace {

constexpr const char* kHelp =
    "usage: vdt_tensor_info [--json] FILE\n"
    "\n"
    "Lists the tensors of a safetensors (.safetensors) or NumPy (.npy) file: name, dtype, shape,\n"
    "min, max, mean and the number of non-finite values. The file type comes from the content,\n"
    "not the extension. Malformed files are reported with the reason and exit code 1.\n"
    "\n"
    "  --json   one JSON object on stdout instead of a table\n";

struct Stats {
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();
  double mean = 0;
  std::uint64_t non_finite = 0;
};

Stats stats_of(const vdt::io::TensorInfo& t) {
  Stats s;
  const std::uint64_t n = t.numel();
  std::vector<double> v(static_cast<std::size_t>(n));
  if (!t.copy_to(v.data(), n).is_ok()) return s;
  double sum = 0;
  std::uint64_t finite = 0;
  for (double x : v) {
    if (!std::isfinite(x)) {
      ++s.non_finite;
      continue;
    }
    s.min = std::min(s.min, x);
    s.max = std::max(s.max, x);
    sum += x;
    ++finite;
  }
  s.mean = finite > 0 ? sum / static_cast<double>(finite) : std::nan("");
  return s;
}

void print_name(const vdt::io::TensorInfo& t, bool json) {
  // Safetensors names are stored as JSON string bodies: print them as they are for --json,
  // decoded for the table.
  if (json || !t.name_escaped) {
    std::fwrite(t.name.data(), 1, t.name.size(), stdout);
    return;
  }
  std::string decoded(t.name.size(), '\0');  // decoding never lengthens a JSON string body
  std::fwrite(decoded.data(), 1, t.decoded_name(decoded.data(), decoded.size()), stdout);
}

void print_json_shape(const vdt::io::TensorInfo& t) {
  std::printf("[");
  for (std::size_t d = 0; d < t.rank; ++d) {
    std::printf("%s%llu", d > 0 ? ", " : "", static_cast<unsigned long long>(t.shape[d]));
  }
  std::printf("]");
}

void print_json_number(double v) {
  if (std::isfinite(v)) {
    std::printf("%.7g", v);
  } else {
    std::printf("null");
  }
}

}  // namespace

int main(int argc, char** argv) {
  bool json = false;
  const char* path = nullptr;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--help" || arg == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    } else if (arg == "--json") {
      json = true;
    } else if (!arg.empty() && arg[0] == '-') {
      std::fprintf(stderr, "vdt_tensor_info: unknown option '%s' (see --help)\n", argv[i]);
      return 2;
    } else if (path == nullptr) {
      path = argv[i];
    } else {
      std::fprintf(stderr, "vdt_tensor_info: one file at a time (see --help)\n");
      return 2;
    }
  }
  if (path == nullptr) {
    std::fputs(kHelp, stderr);
    return 2;
  }

  auto file = vdt::io::FileBuffer::read(path);
  if (!file.has_value()) {
    std::fprintf(stderr, "vdt_tensor_info: %s\n", file.status().message());
    return 1;
  }
  const bool is_npy = file->size() >= 6 && std::memcmp(file->data(), "\x93NUMPY", 6) == 0;
  std::vector<vdt::io::TensorInfo> table(4096);
  vdt::io::Archive archive;
  vdt::io::TensorInfo single;
  std::string_view metadata;
  vdt::Status st;
  if (is_npy) {
    auto t = vdt::io::parse_npy(file->data(), file->size());
    st = t.status();
    if (t.has_value()) {
      single = *t;
      single.name = "(array)";
      archive = vdt::io::Archive{&single, 1};
    }
  } else {
    auto f = vdt::io::parse_safetensors(file->data(), file->size(), table.data(), table.size());
    st = f.status();
    if (f.has_value()) {
      archive = f->archive;
      metadata = f->metadata;
    }
  }
  if (!st.is_ok()) {
    char line[256];
    st.describe(line, sizeof line);
    std::fprintf(stderr, "vdt_tensor_info: %s: %s\n", path, line);
    return 1;
  }

  std::uint64_t total_bytes = 0;
  if (json) {
    std::printf("{\"file\": \"%s\", \"format\": \"%s\", ", path, is_npy ? "npy" : "safetensors");
    if (!metadata.empty()) {
      std::printf("\"metadata\": ");
      std::fwrite(metadata.data(), 1, metadata.size(), stdout);
      std::printf(", ");
    }
    std::printf("\"tensors\": [");
  } else {
    std::printf("%s: %s, %zu tensor%s\n", path, is_npy ? "npy" : "safetensors", archive.count,
                archive.count == 1 ? "" : "s");
    if (!metadata.empty()) {
      std::printf("metadata: ");
      std::fwrite(metadata.data(), 1, metadata.size(), stdout);
      std::printf("\n");
    }
    std::printf("%-40s %-5s %-18s %12s %12s %12s %10s\n", "name", "dtype", "shape", "min", "max",
                "mean", "non-finite");
  }
  std::size_t k = 0;
  for (const vdt::io::TensorInfo& t : archive) {
    if (archive.count > 50 && !json) std::fprintf(stderr, "\r%zu/%zu", k + 1, archive.count);
    const Stats s = stats_of(t);
    total_bytes += t.nbytes;
    if (json) {
      std::printf("%s{\"name\": \"", k > 0 ? ", " : "");
      print_name(t, true);
      std::printf("\", \"dtype\": \"%s\", \"shape\": ", vdt::io::dtype_name(t.dtype).data());
      print_json_shape(t);
      std::printf(", \"min\": ");
      print_json_number(s.min);
      std::printf(", \"max\": ");
      print_json_number(s.max);
      std::printf(", \"mean\": ");
      print_json_number(s.mean);
      std::printf(", \"non_finite\": %llu}", static_cast<unsigned long long>(s.non_finite));
    } else {
      char shape[64];
      int at = std::snprintf(shape, sizeof shape, "(");
      for (std::size_t d = 0; d < t.rank && at < 48; ++d) {
        at += std::snprintf(shape + at, sizeof shape - static_cast<std::size_t>(at), "%s%llu",
                            d > 0 ? ", " : "", static_cast<unsigned long long>(t.shape[d]));
      }
      std::snprintf(shape + at, sizeof shape - static_cast<std::size_t>(at), t.rank == 1 ? ",)" : ")");
      print_name(t, false);
      std::printf("%*s %-5s %-18s", static_cast<int>(t.name.size() < 40 ? 40 - t.name.size() : 0), "",
                  vdt::io::dtype_name(t.dtype).data(), shape);
      for (double v : {s.min, s.max, s.mean}) {
        if (std::isfinite(v)) {
          std::printf(" %12.6g", v);
        } else {
          std::printf(" %12s", "-");
        }
      }
      std::printf(" %10llu\n", static_cast<unsigned long long>(s.non_finite));
    }
    ++k;
  }
  if (archive.count > 50 && !json) std::fprintf(stderr, "\r");
  if (json) {
    std::printf("], \"bytes\": %llu}\n", static_cast<unsigned long long>(total_bytes));
  } else {
    std::printf("%llu data bytes\n", static_cast<unsigned long long>(total_bytes));
  }
  return 0;
}
