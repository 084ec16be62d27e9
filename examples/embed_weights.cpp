// vdt_embed_weights: turn a safetensors file into a C++ header, for firmware without a file system.
//
//   vdt_embed_weights --namespace planner_weights model.safetensors -o planner_weights.hpp
//
// The header holds one aligned constexpr array per tensor and a constexpr vdt::io::Archive over
// them, so the same bind() call that binds a file binds the compiled-in weights, without
// allocating. Floats are written as hexadecimal literals, so every finite value is bit-exact.
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/io.hpp>

namespace {

constexpr const char* kHelp =
    "usage: vdt_embed_weights [--namespace NAME] [-o OUT.hpp] FILE.safetensors\n"
    "\n"
    "Writes a C++17 header with the tensors of FILE as aligned constexpr arrays and\n"
    "`inline constexpr vdt::io::Archive archive`, which vdt::io::bind() accepts like a parsed\n"
    "file. Finite floats are bit-exact (hex literals); NaN payloads become the default quiet NaN.\n"
    "\n"
    "  --namespace NAME  namespace of the generated names (default: embedded_weights)\n"
    "  -o OUT            output path (default: standard output)\n";

// A C++ string literal body for raw bytes: printable ASCII as is, everything else octal.
std::string cpp_literal(const std::string& bytes) {
  std::string out;
  char buf[8];
  for (const char ch : bytes) {
    const auto c = static_cast<unsigned char>(ch);
    if (c == '"' || c == '\\') {
      out += '\\';
      out += static_cast<char>(c);
    } else if (c >= 0x20 && c < 0x7F && c != '?') {  // '?' would risk trigraphs in old modes
      out += static_cast<char>(c);
    } else {
      std::snprintf(buf, sizeof buf, "\\%03o", static_cast<unsigned>(c));
      out += buf;
    }
  }
  return out;
}

std::string decoded_name(const vdt::io::TensorInfo& t) {
  std::string out(t.name.size(), '\0');  // decoding never lengthens a JSON string body
  out.resize(t.decoded_name(out.data(), out.size()));
  return out;
}

const char* element_type(vdt::io::DType d) {
  switch (d) {
    case vdt::io::DType::bool_:
    case vdt::io::DType::u8: return "std::uint8_t";
    case vdt::io::DType::i8: return "std::int8_t";
    case vdt::io::DType::i16: return "std::int16_t";
    case vdt::io::DType::f16:
    case vdt::io::DType::bf16: return "std::uint16_t";
    case vdt::io::DType::i32: return "std::int32_t";
    case vdt::io::DType::f32: return "float";
    case vdt::io::DType::f64: return "double";
    case vdt::io::DType::i64: return "std::int64_t";
  }
  return "?";
}

// One element as a C++ literal, read from the little-endian file bytes.
std::string element_literal(const unsigned char* p, vdt::io::DType d) {
  using vdt::io::DType;
  char buf[64];
  const std::uint64_t bits = vdt::io::detail::load_bits(p, vdt::io::dtype_size(d), vdt::io::ByteOrder::little);
  switch (d) {
    case DType::f32:
    case DType::f64: {
      double v = 0;
      const char* suffix = d == DType::f32 ? "f" : "";
      const char* type = d == DType::f32 ? "float" : "double";
      if (d == DType::f32) {
        float f = 0;
        const auto u = static_cast<std::uint32_t>(bits);
        std::memcpy(&f, &u, 4);
        v = static_cast<double>(f);
      } else {
        std::memcpy(&v, &bits, 8);
      }
      if (std::isnan(v)) {
        std::snprintf(buf, sizeof buf, "std::numeric_limits<%s>::quiet_NaN()", type);
      } else if (std::isinf(v)) {
        std::snprintf(buf, sizeof buf, "%sstd::numeric_limits<%s>::infinity()", v < 0 ? "-" : "", type);
      } else {
        std::snprintf(buf, sizeof buf, "%a%s", v, suffix);
      }
      return buf;
    }
    case DType::f16:
    case DType::bf16: std::snprintf(buf, sizeof buf, "0x%04" PRIx64, bits); return buf;
    case DType::bool_:
    case DType::u8: std::snprintf(buf, sizeof buf, "%" PRIu64, bits); return buf;
    case DType::i8: std::snprintf(buf, sizeof buf, "%d", static_cast<int>(static_cast<std::int8_t>(bits))); return buf;
    case DType::i16: std::snprintf(buf, sizeof buf, "%d", static_cast<int>(static_cast<std::int16_t>(bits))); return buf;
    case DType::i32: {
      const auto v = static_cast<std::int32_t>(bits);
      if (v == INT32_MIN) return "(-2147483647 - 1)";
      std::snprintf(buf, sizeof buf, "%" PRId32, v);
      return buf;
    }
    case DType::i64: {
      const auto v = static_cast<std::int64_t>(bits);
      if (v == INT64_MIN) return "(-9223372036854775807LL - 1)";
      std::snprintf(buf, sizeof buf, "%" PRId64 "LL", v);
      return buf;
    }
  }
  return "0";
}

}  // namespace

int main(int argc, char** argv) {
  std::string ns = "embedded_weights";
  const char* out_path = nullptr;
  const char* in_path = nullptr;
  for (int i = 1; i < argc; ++i) {
    const std::string_view arg = argv[i];
    if (arg == "--help" || arg == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    } else if (arg == "--namespace" && i + 1 < argc) {
      ns = argv[++i];
    } else if (arg == "-o" && i + 1 < argc) {
      out_path = argv[++i];
    } else if (!arg.empty() && arg[0] == '-') {
      std::fprintf(stderr, "vdt_embed_weights: unknown or incomplete option '%s' (see --help)\n", argv[i]);
      return 2;
    } else {
      in_path = argv[i];
    }
  }
  if (in_path == nullptr) {
    std::fputs(kHelp, stderr);
    return 2;
  }
  auto file = vdt::io::FileBuffer::read(in_path);
  if (!file.has_value()) {
    std::fprintf(stderr, "vdt_embed_weights: %s\n", file.status().message());
    return 1;
  }
  std::vector<vdt::io::TensorInfo> table(65536);
  auto parsed = vdt::io::parse_safetensors(file->data(), file->size(), table.data(), table.size());
  if (!parsed.has_value()) {
    char line[256];
    parsed.status().describe(line, sizeof line);
    std::fprintf(stderr, "vdt_embed_weights: %s: %s\n", in_path, line);
    return 1;
  }
  std::FILE* out = out_path != nullptr ? std::fopen(out_path, "w") : stdout;
  if (out == nullptr) {
    std::fprintf(stderr, "vdt_embed_weights: cannot create '%s'\n", out_path);
    return 1;
  }
  const vdt::io::Archive& archive = parsed->archive;
  std::fprintf(out,
               "// Generated by vdt_embed_weights from %s: %zu tensors. Do not edit.\n"
               "#pragma once\n\n#include <cstdint>\n#include <limits>\n\n#include <vdt/io/tensor.hpp>\n\n"
               "namespace %s {\n\n"
               "// Half-precision tensors are stored as 16-bit patterns in the target's byte order.\n"
               "#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__\n"
               "inline constexpr vdt::io::ByteOrder kByteOrder = vdt::io::ByteOrder::big;\n#else\n"
               "inline constexpr vdt::io::ByteOrder kByteOrder = vdt::io::ByteOrder::little;\n#endif\n\n",
               in_path, archive.count, ns.c_str());
  std::size_t k = 0;
  for (const vdt::io::TensorInfo& t : archive) {
    if (archive.count > 20) std::fprintf(stderr, "\rtensor %zu/%zu", k + 1, archive.count);
    const std::uint64_t n = t.numel();
    if (n > 0) {
      std::fprintf(out, "// \"%s\"\nalignas(64) inline constexpr %s data_%zu[%" PRIu64 "] = {", cpp_literal(decoded_name(t)).c_str(),
                   element_type(t.dtype), k, n);
      const std::size_t es = vdt::io::dtype_size(t.dtype);
      for (std::uint64_t i = 0; i < n; ++i) {
        std::fprintf(out, "%s%s", i % 8 == 0 ? "\n    " : " ", element_literal(t.bytes() + i * es, t.dtype).c_str());
        if (i + 1 < n) std::fputc(',', out);
      }
      std::fprintf(out, "};\n\n");
    }
    ++k;
  }
  std::fprintf(out, "inline constexpr vdt::io::TensorInfo tensors[%zu] = {\n", archive.count > 0 ? archive.count : 1);
  k = 0;
  for (const vdt::io::TensorInfo& t : archive) {
    std::fprintf(out, "    {\"%s\", false, vdt::io::DType::", cpp_literal(decoded_name(t)).c_str());
    const std::string_view dn = vdt::io::dtype_name(t.dtype);
    const char* enumerator = dn == "BOOL" ? "bool_" : nullptr;
    std::string lower(dn);
    for (char& c : lower) c = static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
    std::fprintf(out, "%s, %s, vdt::io::MemoryOrder::c, %zu, {", enumerator != nullptr ? enumerator : lower.c_str(),
                 vdt::io::dtype_size(t.dtype) == 1 ? "vdt::io::ByteOrder::little" : "kByteOrder", t.rank);
    for (std::size_t d = 0; d < t.rank; ++d) std::fprintf(out, "%s%" PRIu64, d > 0 ? ", " : "", t.shape[d]);
    if (t.numel() > 0) {
      std::fprintf(out, "}, data_%zu, %" PRIu64 ", %" PRIu64 "},\n", k, t.nbytes, t.offset);
    } else {
      std::fprintf(out, "}, nullptr, 0, %" PRIu64 "},\n", t.offset);
    }
    ++k;
  }
  if (archive.count == 0) std::fprintf(out, "    {},\n");
  std::fprintf(out, "};\n\n// Pass to vdt::io::bind(module, archive, prefix, report).\n"
                    "inline constexpr vdt::io::Archive archive{tensors, %zu};\n\n}  // namespace %s\n",
               archive.count, ns.c_str());
  if (archive.count > 20) std::fprintf(stderr, "\r");
  if (out != stdout && std::fclose(out) != 0) {
    std::fprintf(stderr, "vdt_embed_weights: cannot finish writing '%s'\n", out_path);
    return 1;
  }
  return 0;
}
