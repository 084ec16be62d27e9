// vdt_tensor_info: list the tensors of a safetensors or .npy file, with statistics.
//
//   vdt_tensor_info model.safetensors
//   vdt_tensor_info --json weights.npy
//
// A bad file gets the reader's Status (what is wrong and where) and exit code 1.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/io.hpp>

#include "cli.hpp"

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

// The statistics of one tensor; a tensor whose values cannot be read is an error, not a row of
// dashes.
vdt::Status stats_of(const vdt::io::TensorInfo& t, const std::string& name, Stats& s) {
  std::uint64_t n = 0;
  VDT_TRY(vdt::checked_numel(t.shape, t.rank, n, name.c_str()));
  VDT_TRY(vdt_examples::check_buffer(n, name.c_str()));
  std::vector<double> v(static_cast<std::size_t>(n));
  VDT_TRY(t.copy_to(v.data(), n));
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
  return {};
}

// The name as the user sees it: safetensors stores a JSON string body, decoded here.
std::string name_of(const vdt::io::TensorInfo& t) {
  std::string decoded(t.name.size(), '\0');  // decoding never lengthens a JSON string body
  decoded.resize(t.decoded_name(decoded.data(), decoded.size()));
  return decoded;
}

// The __metadata__ object re-encoded: its strings decoded and escaped again, so the output is
// valid JSON whatever bytes the file's strings hold.
void write_json_metadata(std::string_view raw) {
  for (std::size_t i = 0; i < raw.size(); ++i) {
    const char c = raw[i];
    if (c == '"') {
      const std::size_t start = ++i;
      while (i < raw.size() && raw[i] != '"') i += raw[i] == '\\' ? 2 : 1;  // the parser checked the escapes
      vdt::io::TensorInfo body;
      body.name = raw.substr(start, std::min(i, raw.size()) - start);
      body.name_escaped = true;
      vdt_examples::write_json_string(stdout, name_of(body));
    } else if (c == '{' || c == '}' || c == ':' || c == ',') {
      std::fputc(c, stdout);
      if (c == ':' || c == ',') std::fputc(' ', stdout);
    }
  }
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

int run(const std::string& path, bool json) {
  auto file = vdt::io::FileBuffer::read(path.c_str());
  if (!file.has_value()) {
    std::fprintf(stderr, "vdt_tensor_info: %s\n", file.status().message());
    return 1;
  }
  const bool is_npy = file->size() >= 6 && std::memcmp(file->data(), "\x93NUMPY", 6) == 0;
  std::vector<vdt::io::TensorInfo> table(65536);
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
      single.name_escaped = false;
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
  // Every tensor is read before anything is printed: a bad one leaves no partial listing.
  std::vector<Stats> stats(archive.count);
  std::vector<std::string> names(archive.count);
  std::uint64_t total_bytes = 0;
  for (std::size_t k = 0; k < archive.count && st.is_ok(); ++k) {
    if (archive.count > 50 && !json) std::fprintf(stderr, "\r%zu/%zu", k + 1, archive.count);
    names[k] = name_of(archive.tensors[k]);
    st = stats_of(archive.tensors[k], names[k], stats[k]);
    if (st.is_ok() && !vdt::checked_add(total_bytes, archive.tensors[k].nbytes, total_bytes)) {
      st = vdt::Status(vdt::Errc::out_of_range, "the tensors' byte sizes overflow 64 bits");
    }
  }
  if (archive.count > 50 && !json) std::fprintf(stderr, "\r");
  if (!st.is_ok()) {
    char line[512];
    st.describe(line, sizeof line);
    std::fprintf(stderr, "vdt_tensor_info: %s: %s\n", vdt_examples::printable(path, 200).c_str(), line);
    return 1;
  }

  if (json) {
    std::printf("{\"file\": ");
    vdt_examples::write_json_string(stdout, path);
    std::printf(", \"format\": \"%s\", ", is_npy ? "npy" : "safetensors");
    if (!metadata.empty()) {
      std::printf("\"metadata\": ");
      write_json_metadata(metadata);
      std::printf(", ");
    }
    std::printf("\"tensors\": [");
  } else {
    std::printf("%s: %s, %zu tensor%s\n", vdt_examples::printable(path, path.size()).c_str(),
                is_npy ? "npy" : "safetensors", archive.count, archive.count == 1 ? "" : "s");
    if (!metadata.empty()) {
      std::printf("metadata: %s\n", vdt_examples::printable(metadata, metadata.size()).c_str());
    }
    std::printf("%-40s %-5s %-18s %12s %12s %12s %10s\n", "name", "dtype", "shape", "min", "max",
                "mean", "non-finite");
  }
  for (std::size_t k = 0; k < archive.count; ++k) {
    const vdt::io::TensorInfo& t = archive.tensors[k];
    const Stats& s = stats[k];
    if (json) {
      std::printf("%s{\"name\": ", k > 0 ? ", " : "");
      vdt_examples::write_json_string(stdout, names[k]);
      std::printf(", \"dtype\": \"%s\", \"shape\": ", vdt::io::dtype_name(t.dtype).data());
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
      std::printf("%-40s %-5s %-18s", vdt_examples::printable(names[k], names[k].size()).c_str(),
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
  }
  if (json) {
    std::printf("], \"bytes\": %llu}\n", static_cast<unsigned long long>(total_bytes));
  } else {
    std::printf("%llu data bytes\n", static_cast<unsigned long long>(total_bytes));
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  bool json = false;
  std::string path;
  vdt_examples::Cli cli("vdt_tensor_info", kHelp);
  cli.flag("--json", json);
  cli.positional("FILE", path);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  return vdt_examples::finish("vdt_tensor_info", run(path, json));
}
