// core: Status and Expected - codes, bounded messages, value/error semantics, no heap.
#include <cstring>
#include <memory>
#include <string>
#include <type_traits>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "number_text.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"

namespace {

vdt::Expected<int> parse_digit(char c) {
  if (c < '0' || c > '9') return vdt::Status(vdt::Errc::parse_error, "not a digit: '", c, "'");
  return c - '0';
}

vdt::Status sum_digits(const char* text, int& out) {
  out = 0;
  for (const char* p = text; *p != '\0'; ++p) {
    VDT_ASSIGN_OR_RETURN(const int d, parse_digit(*p));
    out += d;
  }
  return vdt::Status{};
}

vdt::Status check_positive(int v) {
  if (v <= 0) return vdt::Status(vdt::Errc::invalid_argument, "v must be > 0, got ", v);
  return {};
}

vdt::Status chain(int v) {
  VDT_TRY(check_positive(v));
  return vdt::Status(vdt::Errc::unsupported, "reached the end");
}

struct NoDefault {
  explicit NoDefault(int v) : value(v) {}
  int value;
};

}  // namespace

TEST_CASE("every error code has a stable name") {
  using vdt::Errc;
  CHECK(vdt::to_string(Errc::ok) == "ok");
  CHECK(vdt::to_string(Errc::invalid_argument) == "invalid_argument");
  CHECK(vdt::to_string(Errc::shape_mismatch) == "shape_mismatch");
  CHECK(vdt::to_string(Errc::out_of_range) == "out_of_range");
  CHECK(vdt::to_string(Errc::parse_error) == "parse_error");
  CHECK(vdt::to_string(Errc::io_error) == "io_error");
  CHECK(vdt::to_string(Errc::not_finite) == "not_finite");
  CHECK(vdt::to_string(Errc::unsupported) == "unsupported");
  CHECK(vdt::to_string(Errc::capacity_exceeded) == "capacity_exceeded");
}

TEST_CASE("Status formats its message from mixed arguments") {
  const vdt::Status ok;
  CHECK(ok.is_ok());
  CHECK(static_cast<bool>(ok));
  CHECK(std::string(ok.message()).empty());

  const std::string name = "blocks.0.attn.qkv.weight";
  const vdt::Status s(vdt::Errc::shape_mismatch, "tensor '", name.c_str(), "': expected ", 384,
                      "x", 128u, ", got ", -1L, " (", 0.5, ", ", 1e-9, ", ", 2.5e12f, ")");
  CHECK_FALSE(s.is_ok());
  CHECK(s.code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(s.message()) ==
        "tensor 'blocks.0.attn.qkv.weight': expected 384x128, got -1 (0.5, 1e-9, 2.5e12)");

  char line[64];
  const std::size_t n = vdt::Status(vdt::Errc::not_finite, "NaN at x[3]").describe(line, sizeof line);
  CHECK(std::string(line) == "not_finite: NaN at x[3]");
  CHECK(n == std::strlen(line));
}

TEST_CASE("numbers render readably") {
  auto text = [](auto v) { return std::string(vdt::Status(vdt::Errc::invalid_argument, v).message()); };
  CHECK(text(0) == "0");
  CHECK(text(-9223372036854775807LL - 1) == "-9223372036854775808");
  CHECK(text(18446744073709551615ULL) == "18446744073709551615");
  vdt::testing::check_number_text();  // number_text.hpp: the floats, shared with the freestanding test
  CHECK(text(true) == "true");
  CHECK(text('c') == "c");
  CHECK(text(static_cast<const char*>(nullptr)) == "(null)");
}

TEST_CASE("a long message is cut at the capacity and marked") {
  const std::string long_name(500, 'a');
  vdt::Status s(vdt::Errc::out_of_range, "index into '", long_name.c_str(), "'");
  const std::string m = s.message();
  CHECK(m.size() == vdt::Status::message_capacity - 1);
  CHECK(m.substr(m.size() - 3) == "...");
  CHECK(m.substr(0, 12) == "index into '");

  vdt::Status t(vdt::Errc::io_error, "cannot open");
  t.append(" '", "weights.safetensors", "'");
  CHECK(std::string(t.message()) == "cannot open 'weights.safetensors'");
  s.append("more");  // appending to a full message keeps it intact
  CHECK(std::string(s.message()) == m);

  // Exactly full, then appended: the cut is still marked with "...".
  const std::string fill(vdt::Status::message_capacity - 1, 'b');
  vdt::Status full(vdt::Errc::io_error, fill.c_str());
  full.append("x");
  const std::string fm = full.message();
  CHECK(fm.size() == vdt::Status::message_capacity - 1);
  CHECK(fm.substr(fm.size() - 3) == "...");
  // Two bytes of room: the appended text is cut and marked the same way.
  vdt::Status near(vdt::Errc::io_error, fill.substr(0, fill.size() - 2).c_str());
  near.append("xyz");
  CHECK(std::string(near.message()).substr(fm.size() - 3) == "...");
}

TEST_CASE("Expected holds a value or the error that explains its absence") {
  const auto good = parse_digit('7');
  REQUIRE(good.has_value());
  CHECK(*good == 7);
  CHECK(good.status().is_ok());

  const auto bad = parse_digit('x');
  CHECK_FALSE(bad.has_value());
  CHECK(bad.status().code() == vdt::Errc::parse_error);
  CHECK(std::string(bad.status().message()) == "not a digit: 'x'");
  CHECK(bad.value_or(-1) == -1);

  int total = -1;
  CHECK(sum_digits("1234", total).is_ok());
  CHECK(total == 10);
  const vdt::Status st = sum_digits("12a4", total);
  CHECK(st.code() == vdt::Errc::parse_error);
  CHECK(std::string(st.message()) == "not a digit: 'a'");

  CHECK(chain(-2).code() == vdt::Errc::invalid_argument);
  CHECK(std::string(chain(-2).message()) == "v must be > 0, got -2");
  CHECK(chain(1).code() == vdt::Errc::unsupported);

  // An ok Status cannot stand in for a value.
  const vdt::Expected<int> empty(vdt::Status{});
  CHECK_FALSE(empty.has_value());
  CHECK(empty.status().code() == vdt::Errc::invalid_argument);
}

TEST_CASE("Expected works for types without a default constructor, and copies and moves") {
  vdt::Expected<NoDefault> a(NoDefault(3));
  REQUIRE(a.has_value());
  CHECK(a->value == 3);
  vdt::Expected<NoDefault> b = a;
  CHECK(b->value == 3);
  vdt::Expected<NoDefault> c(vdt::Status(vdt::Errc::io_error, "gone"));
  c = b;
  REQUIRE(c.has_value());
  CHECK(c->value == 3);
  b = vdt::Expected<NoDefault>(vdt::Status(vdt::Errc::io_error, "gone"));
  CHECK_FALSE(b.has_value());
  vdt::Expected<NoDefault> d = std::move(a);
  CHECK(d->value == 3);
}

static_assert(std::is_copy_constructible_v<vdt::Expected<int>>);
static_assert(!std::is_copy_constructible_v<vdt::Expected<std::unique_ptr<int>>>);
static_assert(std::is_move_constructible_v<vdt::Expected<std::unique_ptr<int>>>);

TEST_CASE("Expected of a move-only or const type") {
  vdt::Expected<std::unique_ptr<int>> p(std::make_unique<int>(5));
  vdt::Expected<std::unique_ptr<int>> q = std::move(p);
  REQUIRE(q.has_value());
  CHECK(**q == 5);
  const vdt::Expected<const int> c(7);
  CHECK(*c == 7);
}

TEST_CASE("making, formatting and returning errors never allocates") {
  const auto counts = vdt::testing::count_allocations([] {
    for (int i = 0; i < 100; ++i) {
      const auto e = parse_digit(static_cast<char>('0' + i % 20));
      vdt::Status s = e.has_value() ? check_positive(*e) : e.status();
      s.append(" at ", i, " (", 0.25 * i, ")");
      char out[96];
      (void)s.describe(out, sizeof out);
    }
  });
  CHECK(counts.total() == 0);
}

TEST_CASE("success has an empty message and a zero length") {
  const vdt::Status ok{};
  CHECK(std::string(ok.message()).empty());
  CHECK(ok.message_size() == 0);
  char line[16];
  CHECK(ok.describe(line, sizeof line) == 2);
  CHECK(std::string(line) == "ok");
  // A success copied over an error leaves no trace of the old message.
  vdt::Status s(vdt::Errc::io_error, "disk on fire");
  s = ok;
  CHECK(s.is_ok());
  CHECK(std::string(s.message()).empty());
  CHECK(s.message_size() == 0);
}

TEST_CASE("copies and moves carry the whole message, short or cut") {
  const vdt::Status short_error(vdt::Errc::not_finite, "NaN at x[", 3, "]");
  CHECK(short_error.message_size() == std::strlen("NaN at x[3]"));
  const vdt::Status a = short_error;  // NOLINT(performance-unnecessary-copy-initialization)
  CHECK(a.code() == vdt::Errc::not_finite);
  CHECK(std::string(a.message()) == "NaN at x[3]");
  CHECK(a.message_size() == short_error.message_size());

  const std::string long_name(500, 'q');
  vdt::Status long_error(vdt::Errc::out_of_range, "index into '", long_name.c_str(), "'");
  const std::string long_text = long_error.message();
  REQUIRE(long_text.size() == vdt::Status::message_capacity - 1);
  CHECK(long_error.message_size() == long_text.size());
  vdt::Status b(vdt::Errc::io_error, "will be replaced by a longer message");
  b = long_error;
  CHECK(b.code() == vdt::Errc::out_of_range);
  CHECK(std::string(b.message()) == long_text);
  // Long over short and short over long: the terminator moves with the length.
  vdt::Status c = long_error;
  c = short_error;
  CHECK(std::string(c.message()) == "NaN at x[3]");
  c = long_error;
  CHECK(std::string(c.message()) == long_text);

  vdt::Status moved = std::move(long_error);
  CHECK(std::string(moved.message()) == long_text);
  vdt::Status target(vdt::Errc::unsupported, "x");
  target = std::move(moved);
  CHECK(std::string(target.message()) == long_text);
  CHECK(target.code() == vdt::Errc::out_of_range);

  // An appended message is copied with its tail.
  vdt::Status d(vdt::Errc::io_error, "cannot open");
  d.append(" '", "w.safetensors", "'");
  const vdt::Status e = d;  // NOLINT(performance-unnecessary-copy-initialization)
  CHECK(std::string(e.message()) == "cannot open 'w.safetensors'");
  CHECK(e.message_size() == std::strlen("cannot open 'w.safetensors'"));
  char line[64];
  CHECK(e.describe(line, sizeof line) == std::strlen("io_error: cannot open 'w.safetensors'"));
  CHECK(std::string(line) == "io_error: cannot open 'w.safetensors'");
}

TEST_CASE("assigning a Status to itself keeps it") {
  vdt::Status s(vdt::Errc::parse_error, "bad byte at ", 17);
  vdt::Status& alias = s;
  s = alias;
  CHECK(s.code() == vdt::Errc::parse_error);
  CHECK(std::string(s.message()) == "bad byte at 17");
  CHECK(s.message_size() == std::strlen("bad byte at 17"));
  vdt::Status ok{};
  vdt::Status& ok_alias = ok;
  ok = ok_alias;
  CHECK(ok.is_ok());
  CHECK(std::string(ok.message()).empty());
}

TEST_CASE("append keeps the length in step with the text") {
  vdt::Status s(vdt::Errc::io_error, "a");
  for (int i = 0; i < 100; ++i) s.append("bc");
  const std::string m = s.message();
  CHECK(m.size() == vdt::Status::message_capacity - 1);
  CHECK(s.message_size() == m.size());
  CHECK(m.substr(m.size() - 3) == "...");
  CHECK(m.substr(0, 5) == "abcbc");
  // An error built without a message can gain one.
  vdt::Status bare(vdt::Errc::unsupported);
  CHECK(std::string(bare.message()).empty());
  bare.append("dtype ", "F8_E4M3");
  CHECK(std::string(bare.message()) == "dtype F8_E4M3");
  CHECK(bare.message_size() == std::strlen("dtype F8_E4M3"));
}
