// Shared by the example programs: one strict flag parser, line-by-line input, checked output.
//
// Every program exits 0 on success, 1 when an input is bad or a computation or a write fails,
// and 2 on a usage error (an unknown, repeated, ignored or malformed flag).
#pragma once

#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>

#include <vdt/core/checks.hpp>
#include <vdt/core/status.hpp>

namespace vdt_examples {

inline constexpr int kFailed = 1;
inline constexpr int kUsage = 2;
inline constexpr const char* kExitStatusHelp =
    "\nExit status: 0 on success, 1 on a bad input or a failed computation or write, 2 on a\n"
    "usage error (unknown, repeated, malformed or, in the chosen mode, unused flags).\n";

// The largest buffer an example allocates, in elements. Sizes come from files and flags, so they
// are checked before allocating: an absurd size is an error, not an abort in the allocator.
inline constexpr std::uint64_t kMaxBufferElements = std::uint64_t{1} << 28;

inline vdt::Status check_buffer(std::uint64_t elements, const char* what) {
  if (elements <= kMaxBufferElements) return {};
  return vdt::Status(vdt::Errc::capacity_exceeded, what, ": ", elements, " elements, more than the limit of ",
                     kMaxBufferElements);
}

// `text` for a message: non-printable bytes as \xNN, cut after `max` bytes.
inline std::string printable(std::string_view text, std::size_t max = 60) {
  std::string out;
  for (std::size_t i = 0; i < text.size() && i < max; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c >= 0x20 && c < 0x7F) {
      out += static_cast<char>(c);
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", static_cast<unsigned>(c));
      out += buf;
    }
  }
  if (text.size() > max) out += "...";
  return out;
}

// A whole unsigned decimal (or 0x-prefixed hex) 64-bit number: no sign, space or trailing junk.
inline bool parse_u64(const char* text, std::uint64_t& out) {
  if (text == nullptr || *text < '0' || *text > '9') return false;
  const bool hex = text[0] == '0' && (text[1] == 'x' || text[1] == 'X');
  if (hex && !std::isxdigit(static_cast<unsigned char>(text[2]))) return false;  // strtoull skips "+", " "
  errno = 0;
  char* end = nullptr;
  const unsigned long long v = std::strtoull(text, &end, hex ? 16 : 10);
  if (errno != 0 || end == text || *end != '\0') return false;
  out = static_cast<std::uint64_t>(v);
  return true;
}

// A whole floating-point number as strtod reads it (inf and nan included; the caller decides),
// without leading space or trailing junk. Underflow, to a subnormal or to zero, is still a
// number; only overflow is refused.
inline bool parse_real(const char* text, double& out) {
  if (text == nullptr || *text == '\0' || std::isspace(static_cast<unsigned char>(*text))) return false;
  errno = 0;
  char* end = nullptr;
  const double v = std::strtod(text, &end);
  if (end == text || *end != '\0') return false;
  if (errno == ERANGE && std::isinf(v)) return false;
  out = v;
  return true;
}

// A JSON string literal for `s`: quotes, backslashes and control characters escaped; bytes
// that are not UTF-8 become U+FFFD, so the output is always valid JSON.
inline void write_json_string(std::FILE* out, std::string_view s) {
  std::fputc('"', out);
  for (std::size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c == '"' || c == '\\') {
      std::fputc('\\', out);
      std::fputc(c, out);
      ++i;
    } else if (c < 0x20 || c == 0x7F) {
      std::fprintf(out, "\\u%04x", static_cast<unsigned>(c));
      ++i;
    } else if (c < 0x80) {
      std::fputc(c, out);
      ++i;
    } else {
      const std::size_t n = c >= 0xC2 && c <= 0xDF ? 2 : c >= 0xE0 && c <= 0xEF ? 3 : c >= 0xF0 && c <= 0xF4 ? 4 : 0;
      bool ok = n > 0 && i + n <= s.size();
      for (std::size_t k = 1; ok && k < n; ++k) ok = (static_cast<unsigned char>(s[i + k]) & 0xC0) == 0x80;
      if (ok) {
        std::fwrite(s.data() + i, 1, n, out);
        i += n;
      } else {
        std::fputs("\\ufffd", out);
        ++i;
      }
    }
  }
  std::fputc('"', out);
}

// Reads all of `in` (standard input, say) into `out`; a read error is an io_error.
inline vdt::Status read_all(std::FILE* in, const char* what, std::string& out) {
  char chunk[1 << 16];
  for (std::size_t got; (got = std::fread(chunk, 1, sizeof chunk, in)) > 0;) out.append(chunk, got);
  if (std::ferror(in)) return vdt::Status(vdt::Errc::io_error, what, ": read error: ", std::strerror(errno));
  return {};
}

// Calls on_line(line_number, line) for every line of `text`, at any length, without its "\n" or
// "\r\n"; a NUL byte is an error naming the line. on_line returns a Status; the first error stops.
template <class F>
vdt::Status for_each_line(std::string_view text, const char* what, F&& on_line) {
  for (std::size_t number = 1; !text.empty(); ++number) {
    const std::size_t nl = text.find('\n');
    std::string_view line = text.substr(0, nl);
    text = nl == std::string_view::npos ? std::string_view{} : text.substr(nl + 1);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (line.find('\0') != std::string_view::npos) {
      return vdt::Status(vdt::Errc::parse_error, what, ": line ", number, " holds a NUL byte");
    }
    VDT_TRY(on_line(number, line));
  }
  return {};
}

// `s` without leading and trailing spaces and tabs.
inline std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

// Flushes and closes standard output; a failed write (a full disk, /dev/full) turns 0 into 1.
inline int finish(const char* program, int status) {
  errno = 0;
  bool failed = std::fflush(stdout) != 0 || std::ferror(stdout) != 0;
  failed = std::fclose(stdout) != 0 || failed;
  if (!failed) return status;
  std::fprintf(stderr, "%s: write error on standard output%s%s\n", program, errno != 0 ? ": " : "",
               errno != 0 ? std::strerror(errno) : "");
  return status == 0 ? kFailed : status;
}

// A text sink for the library's writers (eval::write_markdown, write_json): appends to a string.
struct StringSink {
  std::string* s;
  void operator()(std::string_view v) const { s->append(v.data(), v.size()); }
};

// A progress bar on standard error: "<program>: [####....]  42% 420/1000 <unit>" (a line of its
// own at the end, or before an error's message when it stops early). `quiet` shows nothing.
class Progress {
 public:
  Progress(const char* program, const char* unit, std::uint64_t total, bool quiet = false)
      : program_(program), unit_(unit), total_(total), quiet_(quiet) {}
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;
  ~Progress() {
    if (last_ >= 0 && !ended_) std::fputc('\n', stderr);
  }
  // `extra` (when not empty) follows the count, e.g. a rate.
  void update(std::uint64_t done, const char* extra = "") {
    if (quiet_) return;
    const int pct = static_cast<int>(done * 100 / (total_ == 0 ? 1 : total_));
    if (pct == last_) return;
    last_ = pct;
    char bar[41];
    const int fill = pct * 40 / 100;
    for (int i = 0; i < 40; ++i) bar[i] = i < fill ? '#' : '.';
    bar[40] = '\0';
    std::fprintf(stderr, "\r%s: [%s] %3d%% %llu/%llu %s%s%s", program_, bar, pct, static_cast<unsigned long long>(done),
                 static_cast<unsigned long long>(total_), unit_, extra[0] != '\0' ? " " : "", extra);
    if (done == total_) {
      std::fputc('\n', stderr);
      ended_ = true;
    }
  }

 private:
  const char* program_;
  const char* unit_;
  std::uint64_t total_;
  bool quiet_;
  int last_ = -1;
  bool ended_ = false;
};

// The header of a .npy file (format 1.0) of `descr` ("<f4", "<f8") and `shape` ("3, 6, 2"), for
// data then written in C order: the programs stream arrays too large to hold at once.
inline void write_npy_header(std::FILE* f, const char* descr, const std::string& shape) {
  char header[200];
  const int len = std::snprintf(header, sizeof header, "{'descr': '%s', 'fortran_order': False, 'shape': (%s), }",
                                descr, shape.c_str());
  const std::size_t n = len < 0 ? 0 : (static_cast<std::size_t>(len) < sizeof header ? static_cast<std::size_t>(len) : sizeof header - 1);
  const std::size_t pad = (64 - (10 + n + 1) % 64) % 64;  // magic, version, length, header, '\n': to 64 bytes
  const auto hlen = static_cast<std::uint16_t>(n + pad + 1);
  std::fwrite("\x93NUMPY\x01\x00", 1, 8, f);
  const unsigned char hl[2] = {static_cast<unsigned char>(hlen & 0xFF), static_cast<unsigned char>(hlen >> 8)};
  std::fwrite(hl, 1, 2, f);
  std::fwrite(header, 1, n, f);
  for (std::size_t k = 0; k < pad; ++k) std::fputc(' ', f);
  std::fputc('\n', f);
}

// An output file (or standard output for an empty path) whose every write is checked at close.
class Output {
 public:
  Output() = default;
  Output(const Output&) = delete;
  Output& operator=(const Output&) = delete;
  ~Output() {
    if (file_ != nullptr && file_ != stdout) std::fclose(file_);
  }
  vdt::Status open(const std::string& path) {
    path_ = path;
    file_ = path.empty() ? stdout : std::fopen(path.c_str(), "w");
    if (file_ == nullptr) return vdt::Status(vdt::Errc::io_error, "cannot create '", path, "': ", std::strerror(errno));
    return {};
  }
  std::FILE* get() const { return file_; }
  // Standard output is checked by finish().
  vdt::Status close() {
    if (file_ == stdout || file_ == nullptr) return {};
    const bool failed = std::fflush(file_) != 0 || std::ferror(file_) != 0;
    const int err = errno;
    const bool closed = std::fclose(file_) == 0;
    file_ = nullptr;
    if (failed || !closed) {
      return vdt::Status(vdt::Errc::io_error, "cannot write '", path_, "': ", std::strerror(failed ? err : errno));
    }
    return {};
  }

 private:
  std::FILE* file_ = nullptr;
  std::string path_;
};

// The flags of one program, declared in a table and parsed strictly: an unknown, repeated or
// valueless flag, a malformed or out-of-range number, or an unexpected positional argument is a
// usage error. Numbers must be finite; integers are checked against their range before they
// are converted. After parse(), only_with() refuses flags that the chosen mode would ignore.
class Cli {
 public:
  static constexpr int kGoOn = -1;

  Cli(const char* program, const char* help) : program_(program), help_(help) {}

  void flag(const char* name, bool& out) { add(name, Kind::flag, &out); }
  void text(const char* name, std::string& out) { add(name, Kind::text, &out); }
  // One of the '|'-separated words of `choices`, e.g. "mha|dit|cross_dit".
  void choice(const char* name, std::string& out, const char* choices) { add(name, Kind::choice, &out).choices = choices; }
  void integer(const char* name, std::uint64_t& out, std::uint64_t lo, std::uint64_t hi) {
    Spec& s = add(name, Kind::u64, &out);
    s.ilo = lo, s.ihi = hi;
  }
  void integer(const char* name, int& out, int lo, int hi) {  // 0 <= lo <= hi
    Spec& s = add(name, Kind::i32, &out);
    s.ilo = static_cast<std::uint64_t>(lo), s.ihi = static_cast<std::uint64_t>(hi);
  }
  // A finite number in [lo, hi], or with an open end when lo_open / hi_open.
  void real(const char* name, double& out, double lo = -HUGE_VAL, double hi = HUGE_VAL, bool lo_open = false,
            bool hi_open = false) {
    Spec& s = add(name, Kind::real, &out);
    s.rlo = lo, s.rhi = hi, s.lo_open = lo_open, s.hi_open = hi_open;
  }
  // The one positional argument (a file); `what` names it in messages.
  void positional(const char* what, std::string& out) {
    positional_ = &out;
    positional_name_ = what;
  }

  // kGoOn, or the status to exit with: 0 after --help, 2 after a usage error.
  int parse(int argc, char** argv) {
    if (overflowed_) return fail("internal error: too many flags", "");
    bool have_positional = false;
    for (int i = 1; i < argc; ++i) {
      const std::string_view arg = argv[i];
      if (arg == "--help" || arg == "-h") {
        std::fputs(help_, stdout);
        std::fputs(kExitStatusHelp, stdout);
        return finish(program_, 0);
      }
      Spec* s = find(arg);
      if (s == nullptr) {
        if (arg.size() > 1 && arg[0] == '-') return fail("unknown option", argv[i]);
        if (positional_ == nullptr) return fail("unexpected argument", argv[i]);
        if (have_positional) {
          std::fprintf(stderr, "%s: one %s expected; '%s' is a second (see --help)\n", program_, positional_name_,
                       printable(arg).c_str());
          return kUsage;
        }
        *positional_ = argv[i];
        have_positional = true;
        continue;
      }
      if (s->seen) return fail("given twice:", s->name);
      s->seen = true;
      if (s->kind == Kind::flag) {
        *static_cast<bool*>(s->out) = true;
        continue;
      }
      if (i + 1 >= argc || find(argv[i + 1]) != nullptr) return fail("needs a value:", s->name);
      if (const int rc = set(*s, argv[++i]); rc != kGoOn) return rc;
    }
    if (positional_ != nullptr && !have_positional) {
      std::fprintf(stderr, "%s: missing %s (see --help)\n", program_, positional_name_);
      return kUsage;
    }
    return kGoOn;
  }

  bool given(std::string_view name) const {
    const Spec* s = find(name);
    return s != nullptr && s->seen;
  }

  // kGoOn when `used` or when none of the '|'-separated `names` was given; otherwise a usage error
  // "--order is only used with --scheduler ei" (mode: "with --scheduler ei").
  int only_with(const char* names, bool used, const char* mode) const {
    if (used) return kGoOn;
    for (std::string_view rest = names; !rest.empty();) {
      const std::size_t bar = rest.find('|');
      const std::string_view name = rest.substr(0, bar);
      if (given(name)) {
        std::fprintf(stderr, "%s: %.*s is only used %s (see --help)\n", program_, static_cast<int>(name.size()),
                     name.data(), mode);
        return kUsage;
      }
      rest = bar == std::string_view::npos ? std::string_view{} : rest.substr(bar + 1);
    }
    return kGoOn;
  }

  // Reports a usage error about `value` and returns 2.
  int fail(const char* what, std::string_view value) const {
    std::fprintf(stderr, "%s: %s '%s' (see --help)\n", program_, what, printable(value).c_str());
    return kUsage;
  }

 private:
  enum class Kind { flag, text, choice, u64, i32, real };
  struct Spec {
    const char* name = nullptr;
    Kind kind = Kind::flag;
    void* out = nullptr;
    const char* choices = nullptr;
    std::uint64_t ilo = 0, ihi = 0;
    double rlo = 0, rhi = 0;
    bool lo_open = false, hi_open = false, seen = false;
  };
  static constexpr std::size_t kMaxFlags = 32;

  Spec& add(const char* name, Kind kind, void* out) {
    if (count_ == kMaxFlags) {  // parse() reports it
      overflowed_ = true;
      return spare_;
    }
    Spec& s = specs_[count_++];
    s.name = name, s.kind = kind, s.out = out;
    return s;
  }
  Spec* find(std::string_view name) {
    for (std::size_t i = 0; i < count_; ++i) {
      if (name == specs_[i].name) return &specs_[i];
    }
    return nullptr;
  }
  const Spec* find(std::string_view name) const { return const_cast<Cli*>(this)->find(name); }

  int set(Spec& s, const char* v) {
    char what[160];
    switch (s.kind) {
      case Kind::flag: return kGoOn;
      case Kind::text: *static_cast<std::string*>(s.out) = v; return kGoOn;
      case Kind::choice: {
        for (std::string_view rest = s.choices; !rest.empty();) {
          const std::size_t bar = rest.find('|');
          if (rest.substr(0, bar) == v) {
            *static_cast<std::string*>(s.out) = v;
            return kGoOn;
          }
          rest = bar == std::string_view::npos ? std::string_view{} : rest.substr(bar + 1);
        }
        std::snprintf(what, sizeof what, "%s takes one of %s, not", s.name, s.choices);
        return fail(what, v);
      }
      case Kind::u64:
      case Kind::i32: {
        std::uint64_t u = 0;
        if (!parse_u64(v, u) || u < s.ilo || u > s.ihi) {
          if (s.ilo == 0 && s.ihi == UINT64_MAX) {
            std::snprintf(what, sizeof what, "%s takes an unsigned 64-bit integer, not", s.name);
          } else {
            std::snprintf(what, sizeof what, "%s takes an integer from %llu to %llu, not", s.name,
                          static_cast<unsigned long long>(s.ilo), static_cast<unsigned long long>(s.ihi));
          }
          return fail(what, v);
        }
        if (s.kind == Kind::u64) *static_cast<std::uint64_t*>(s.out) = u;
        if (s.kind == Kind::i32) *static_cast<int*>(s.out) = static_cast<int>(u);  // within [lo, hi]
        return kGoOn;
      }
      case Kind::real: {
        double d = 0;
        const bool ok = parse_real(v, d) && std::isfinite(d) && (s.lo_open ? d > s.rlo : d >= s.rlo) &&
                        (s.hi_open ? d < s.rhi : d <= s.rhi);
        if (ok) {
          *static_cast<double*>(s.out) = d;
          return kGoOn;
        }
        if (std::isinf(s.rlo) && std::isinf(s.rhi)) {
          std::snprintf(what, sizeof what, "%s takes a finite number, not", s.name);
        } else {
          std::snprintf(what, sizeof what, "%s takes a finite number in %c%g, %g%c, not", s.name, s.lo_open ? '(' : '[',
                        s.rlo, s.rhi, s.hi_open ? ')' : ']');
        }
        return fail(what, v);
      }
    }
    return kGoOn;
  }

  const char* program_;
  const char* help_;
  Spec specs_[kMaxFlags];
  Spec spare_;
  std::size_t count_ = 0;
  bool overflowed_ = false;
  std::string* positional_ = nullptr;
  const char* positional_name_ = "";
};

}  // namespace vdt_examples
