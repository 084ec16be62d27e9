// vdt_embed_weights: turn a safetensors file into a C++ header, for firmware without a file system.
//
//   vdt_embed_weights --namespace planner_weights model.safetensors -o planner_weights.hpp
//
// The header holds one aligned constexpr array per tensor and a constexpr vdt::io::Archive over
// them, so the same bind() call that binds a file binds the compiled-in weights, without
// allocating. Floats are written as hexadecimal literals, so every finite value is bit-exact.
// A pre-packed file's layout (__metadata__ "vdt.layout": "packed", "vdt.panel_width") is carried
// into the Archive's panel_width, so a Borrowed module binds the arrays in place: a firmware image
// holds its weights once, in flash (the arrays are constexpr, so they live in read-only data).
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/io.hpp>

#include "cli.hpp"

namespace {

constexpr const char* kHelp =
    "usage: vdt_embed_weights [--namespace NAME] [-o OUT.hpp] FILE.safetensors\n"
    "\n"
    "Writes a C++17 header with the tensors of FILE as aligned constexpr arrays and\n"
    "`inline constexpr vdt::io::Archive archive`, which vdt::io::bind() accepts like a parsed\n"
    "file. Finite floats are bit-exact (hex literals); NaN payloads become the default quiet NaN.\n"
    "A pre-packed FILE (__metadata__ vdt.layout = packed) keeps its panel width in the archive,\n"
    "so Borrowed modules bind the arrays in place.\n"
    "\n"
    "  --namespace NAME  namespace of the generated names, a C++ identifier path such as\n"
    "                    planner::weights (default: embedded_weights)\n"
    "  -o OUT            output path (default: standard output)\n"
    "Tensor names holding a NUL byte are refused: the header's string literals cannot hold one.\n";

// A namespace the header can open: identifiers joined by "::", none a keyword.
bool valid_namespace(std::string_view ns) {
  static constexpr std::string_view keywords[] = {
      "alignas", "alignof", "and", "and_eq", "asm", "auto", "bitand", "bitor", "bool", "break", "case", "catch",
      "char", "char8_t", "char16_t", "char32_t", "class", "compl", "concept", "const", "consteval", "constexpr",
      "constinit", "const_cast", "continue", "co_await", "co_return", "co_yield", "decltype", "default",
      "delete", "do", "double", "dynamic_cast", "else", "enum", "explicit", "export", "extern", "false", "float",
      "for", "friend", "goto", "if", "inline", "int", "long", "mutable", "namespace", "new", "noexcept", "not",
      "not_eq", "nullptr", "operator", "or", "or_eq", "private", "protected", "public", "register",
      "reinterpret_cast", "requires", "return", "short", "signed", "sizeof", "static", "static_assert",
      "static_cast", "struct", "switch", "template", "this", "thread_local", "throw", "true", "try", "typedef",
      "typeid", "typename", "union", "unsigned", "using", "virtual", "void", "volatile", "wchar_t", "while",
      "xor", "xor_eq"};
  for (;;) {
    const std::size_t sep = ns.find("::");
    const std::string_view id = ns.substr(0, sep);
    if (id.empty() || (id[0] >= '0' && id[0] <= '9')) return false;
    for (const char c : id) {
      if (!(c == '_' || (c >= '0' && c <= '9') || (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'))) return false;
    }
    for (const std::string_view k : keywords) {
      if (id == k) return false;
    }
    if (sep == std::string_view::npos) return true;
    ns.remove_prefix(sep + 2);
  }
}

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

int run(const std::string& in_path, const std::string& out_path, const std::string& ns) {
  auto file = vdt::io::FileBuffer::read(in_path.c_str());
  if (!file.has_value()) {
    std::fprintf(stderr, "vdt_embed_weights: %s\n", file.status().message());
    return 1;
  }
  std::vector<vdt::io::TensorInfo> table(65536);
  auto parsed = vdt::io::parse_safetensors(file->data(), file->size(), table.data(), table.size());
  if (!parsed.has_value()) {
    char line[512];
    parsed.status().describe(line, sizeof line);
    std::fprintf(stderr, "vdt_embed_weights: %s: %s\n", vdt_examples::printable(in_path, 200).c_str(), line);
    return 1;
  }
  const vdt::io::Archive& archive = parsed->archive;
  // Every name and size is checked before the header is started.
  std::vector<std::string> names(archive.count);
  for (std::size_t k = 0; k < archive.count; ++k) {
    const vdt::io::TensorInfo& t = archive.tensors[k];
    names[k] = decoded_name(t);
    std::uint64_t n = 0, bytes = 0;
    vdt::Status st = vdt::checked_numel(t.shape, t.rank, n, names[k].c_str());
    if (st.is_ok() && (!vdt::checked_mul<std::uint64_t>(n, vdt::io::dtype_size(t.dtype), bytes) || bytes != t.nbytes)) {
      st = vdt::Status(vdt::Errc::shape_mismatch, "tensor '", names[k], "': ", t.nbytes, " bytes for ", n, " elements");
    }
    if (st.is_ok() && names[k].find('\0') != std::string::npos) {
      st = vdt::Status(vdt::Errc::invalid_argument, "tensor '", vdt_examples::printable(names[k]),
                       "': a name holding a NUL byte cannot round-trip through a C++ string literal");
    }
    if (!st.is_ok()) {
      std::fprintf(stderr, "vdt_embed_weights: %s: %s\n", vdt_examples::printable(in_path, 200).c_str(), st.message());
      return 1;
    }
  }
  vdt_examples::Output output;
  if (const vdt::Status st = output.open(out_path); !st.is_ok()) {
    std::fprintf(stderr, "vdt_embed_weights: %s\n", st.message());
    return 1;
  }
  std::FILE* out = output.get();
  std::fprintf(out,
               "// Generated by vdt_embed_weights from %s: %zu tensors. Do not edit.\n"
               "#pragma once\n\n#include <cstdint>\n#include <limits>\n\n#include <vdt/io/tensor.hpp>\n\n"
               "namespace %s {\n\n"
               "// Half-precision tensors are stored as 16-bit patterns in the target's byte order.\n"
               "#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__\n"
               "inline constexpr vdt::io::ByteOrder kByteOrder = vdt::io::ByteOrder::big;\n#else\n"
               "inline constexpr vdt::io::ByteOrder kByteOrder = vdt::io::ByteOrder::little;\n#endif\n\n",
               vdt_examples::printable(in_path, in_path.size()).c_str(), archive.count, ns.c_str());
  for (std::size_t k = 0; k < archive.count && std::ferror(out) == 0; ++k) {
    const vdt::io::TensorInfo& t = archive.tensors[k];
    if (archive.count > 20) std::fprintf(stderr, "\rtensor %zu/%zu", k + 1, archive.count);
    const std::uint64_t n = t.nbytes / vdt::io::dtype_size(t.dtype);  // checked above
    if (n > 0) {
      std::fprintf(out, "// \"%s\"\nalignas(64) inline constexpr %s data_%zu[%" PRIu64 "] = {", cpp_literal(names[k]).c_str(),
                   element_type(t.dtype), k, n);
      const std::size_t es = vdt::io::dtype_size(t.dtype);
      for (std::uint64_t i = 0; i < n; ++i) {
        std::fprintf(out, "%s%s", i % 8 == 0 ? "\n    " : " ", element_literal(t.bytes() + i * es, t.dtype).c_str());
        if (i + 1 < n) std::fputc(',', out);
      }
      std::fprintf(out, "};\n\n");
    }
  }
  std::fprintf(out, "inline constexpr vdt::io::TensorInfo tensors[%zu] = {\n", archive.count > 0 ? archive.count : 1);
  for (std::size_t k = 0; k < archive.count; ++k) {
    const vdt::io::TensorInfo& t = archive.tensors[k];
    std::fprintf(out, "    {\"%s\", false, vdt::io::DType::", cpp_literal(names[k]).c_str());
    const std::string_view dn = vdt::io::dtype_name(t.dtype);
    const char* enumerator = dn == "BOOL" ? "bool_" : nullptr;
    std::string lower(dn);
    for (char& c : lower) c = static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
    std::fprintf(out, "%s, %s, vdt::io::MemoryOrder::c, %zu, {", enumerator != nullptr ? enumerator : lower.c_str(),
                 vdt::io::dtype_size(t.dtype) == 1 ? "vdt::io::ByteOrder::little" : "kByteOrder", t.rank);
    for (std::size_t d = 0; d < t.rank; ++d) std::fprintf(out, "%s%" PRIu64, d > 0 ? ", " : "", t.shape[d]);
    if (t.nbytes > 0) {
      std::fprintf(out, "}, data_%zu, %" PRIu64 ", %" PRIu64 "},\n", k, t.nbytes, t.offset);
    } else {
      std::fprintf(out, "}, nullptr, 0, %" PRIu64 "},\n", t.offset);
    }
  }
  if (archive.count == 0) std::fprintf(out, "    {},\n");
  std::fprintf(out,
               "};\n\n// Pass to vdt::io::bind(module, archive, prefix, report). The last field is the panel\n"
               "// width of a pre-packed source file (0: torch's layout).\n"
               "inline constexpr vdt::io::Archive archive{tensors, %zu, %d};\n\n}  // namespace %s\n",
               archive.count, archive.panel_width, ns.c_str());
  if (archive.count > 20) std::fprintf(stderr, "\r");
  if (const vdt::Status st = output.close(); !st.is_ok()) {
    std::fprintf(stderr, "vdt_embed_weights: %s\n", st.message());
    return 1;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string ns = "embedded_weights", out_path, in_path;
  vdt_examples::Cli cli("vdt_embed_weights", kHelp);
  cli.text("--namespace", ns);
  cli.text("-o", out_path);
  cli.positional("FILE.safetensors", in_path);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!valid_namespace(ns)) return cli.fail("--namespace takes a C++ identifier path such as a::b_c, not", ns);
  if (cli.given("-o") && out_path.empty()) return cli.fail("-o takes a path, not", out_path);
  return vdt_examples::finish("vdt_embed_weights", run(in_path, out_path, ns));
}
