// Interleaved timing: candidates that do the same work run one after another within each round, so
// that a machine whose speed drifts (this guest's swung by up to 2x within minutes) slows them
// alike. Catch2's BENCHMARK runs each candidate's samples back to back, and on such a machine its
// means move more between runs than the differences being measured. The rounds are Catch2's
// --benchmark-samples (1 in the ctest smoke run). Results go out as WARN lines (console and XML):
// min, quartile and median per candidate, and the first candidate's time over each other's.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <cstdio>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include <catch2/catch.hpp>

namespace vdt_bench {

struct Candidate {
  std::string name;
  std::function<void()> run;
};

inline int interleaved_rounds() {
  const int n = Catch::getCurrentContext().getConfig()->benchmarkSamples();
  return n > 0 ? n : 1;
}

// The q-quantile (0 .. 1) of sorted times.
inline double quantile(const std::vector<double>& sorted, double q) {
  return sorted[static_cast<std::size_t>(q * static_cast<double>(sorted.size() - 1) + 0.5)];
}

// Runs every candidate once per round (the order alternating between rounds: a candidate's caches
// are then not always warmed by the same neighbour), after one untimed round, and reports them.
inline void interleave(const std::string& title, const std::vector<Candidate>& c) {
  const int rounds = interleaved_rounds();
  std::vector<std::vector<double>> ms(c.size());
  for (int r = -1; r < rounds; ++r) {
    for (std::size_t j = 0; j < c.size(); ++j) {
      const std::size_t i = r % 2 == 0 ? j : c.size() - 1 - j;
      const auto t0 = std::chrono::steady_clock::now();
      c[i].run();
      const auto t1 = std::chrono::steady_clock::now();
      if (r >= 0) ms[i].push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
    }
  }
  std::string report = title + ", " + std::to_string(rounds) + " interleaved rounds (ms: min / p25 / median)";
  char line[256];
  for (std::size_t i = 0; i < c.size(); ++i) {
    std::sort(ms[i].begin(), ms[i].end());
    std::snprintf(line, sizeof line, "\n  %-30s %9.3f %9.3f %9.3f", c[i].name.c_str(), ms[i].front(), quantile(ms[i], 0.25),
                  quantile(ms[i], 0.5));
    report += line;
  }
  for (std::size_t i = 1; i < c.size(); ++i) {
    std::snprintf(line, sizeof line, "\n  %s / %s: min %.3f, median %.3f", c[i].name.c_str(), c[0].name.c_str(),
                  ms[i].front() / ms[0].front(), quantile(ms[i], 0.5) / quantile(ms[0], 0.5));
    report += line;
  }
  WARN(report);
}

}  // namespace vdt_bench
