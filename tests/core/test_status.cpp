// core: Status and Expected - codes, bounded messages, value/error semantics, no heap.
#include <cstring>
#include <memory>
#include <string>
#include <type_traits>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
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
  CHECK(text(0.0) == "0");
  CHECK(text(-0.0) == "-0");
  CHECK(text(1.0) == "1");
  CHECK(text(-3.25) == "-3.25");
  CHECK(text(123456.7) == "123456.7");
  CHECK(text(0.000125) == "0.000125");
  CHECK(text(1e7) == "1e7");
  CHECK(text(6.02214076e23) == "6.022141e23");
  CHECK(text(9.9999999) == "10");
  CHECK(text(999999.95) == "999999.9");  // stored just below the tie
  CHECK(text(123456.75) == "123456.8");  // an exact tie rounds up
  CHECK(text(1234567.5) == "1234568");
  CHECK(text(0.1) == "0.1");
  CHECK(text(1e-5) == "1e-5");
  CHECK(text(1e300) == "1e300");
  CHECK(text(std::numeric_limits<double>::infinity()) == "inf");
  CHECK(text(-std::numeric_limits<double>::infinity()) == "-inf");
  CHECK(text(std::numeric_limits<double>::quiet_NaN()) == "nan");
  CHECK(text(std::numeric_limits<double>::denorm_min()) == "4.940656e-324");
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
