// How vdt::Status renders numbers, checked by tests/core/test_status.cpp (hosted: std::to_chars's
// digits) and tests/firmware/test_freestanding.cpp (VDT_FREESTANDING: vdt's own): the same texts.
#pragma once

#include <limits>
#include <string>

#include <doctest/doctest.h>

#include "vdt/core/status.hpp"

namespace vdt::testing {

inline std::string status_text(double v) { return vdt::Status(vdt::Errc::invalid_argument, v).message(); }

inline void check_number_text() {
  const auto text = [](double v) { return status_text(v); };
  CHECK(text(0.0) == "0");
  CHECK(text(-0.0) == "-0");
  CHECK(text(1.0) == "1");
  CHECK(text(-3.25) == "-3.25");
  CHECK(text(123456.7) == "123456.7");
  CHECK(text(0.000125) == "0.000125");
  CHECK(text(1e7) == "1e7");
  CHECK(text(6.02214076e23) == "6.022141e23");
  CHECK(text(9.9999999) == "10");
  CHECK(text(999999.95) == "999999.9");          // stored just below the tie: v * 10 rounds onto it
  CHECK(text(0.00012345675) == "0.0001234567");  // below a tie, scaled by a division
  CHECK(text(123456.75) == "123456.8");          // an exact tie, to even (up)
  CHECK(text(1234567.5) == "1234568");           // an exact tie, to even (up)
  CHECK(text(1234568.5) == "1234568");           // an exact tie, to even (down)
  CHECK(text(0.1) == "0.1");
  CHECK(text(static_cast<double>(0.1f)) == "0.1");
  CHECK(text(1e-5) == "1e-5");
  CHECK(text(1e300) == "1e300");
  CHECK(text(std::numeric_limits<double>::max()) == "1.797693e308");
  CHECK(text(std::numeric_limits<double>::min()) == "2.225074e-308");
  CHECK(text(std::numeric_limits<double>::infinity()) == "inf");
  CHECK(text(-std::numeric_limits<double>::infinity()) == "-inf");
  CHECK(text(std::numeric_limits<double>::quiet_NaN()) == "nan");
  CHECK(text(std::numeric_limits<double>::denorm_min()) == "4.940656e-324");
}

}  // namespace vdt::testing
