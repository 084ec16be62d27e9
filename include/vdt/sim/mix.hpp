// vdt/sim/mix.hpp - named scenario mixes and the per-seed choices a dataset makes from them
// (docs/sim_world.md): which scenario a seed plays, and which keyframe of its episode is the
// sample.
//
//   default      every scenario, weights kDefaultWeights (turns, stops, curves and lane changes
//                over-represented against nuScenes, where most frames drive straight)
//   all          every scenario, uniform
//   straight     cruise, accelerate, brake_for_obstacle, uniform
//   junction     junction_stop, turn_left, turn_right, uniform
//   lane_change  lane_change_left, lane_change_right, uniform
//   <scenario>   one scenario (its name in scenario_names)
//   a:w,b:w,...  a weighted list of the names above (a bare name weighs 1); a group's weight is
//                shared by its members in the group's own proportions
#pragma once

#include <array>
#include <charconv>
#include <initializer_list>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string_view>
#include <system_error>

#include "vdt/core/expected.hpp"
#include "vdt/core/random.hpp"
#include "vdt/core/status.hpp"
#include "vdt/sim/scene.hpp"

namespace vdt::sim {

// The Philox stream of the per-seed dataset choices: PhiloxStream(seed, kStreamMix); words 0-1
// pick the scenario, word 2 the sample keyframe.
inline constexpr std::uint64_t kStreamMix = 6;

// Scenario weights of a mix, normalised to sum 1.
struct Mix {
  std::array<double, kNumScenarios> weight{};
};

// cruise, curve, accelerate, brake_for_obstacle, junction_stop, turn_left, turn_right,
// lane_change_left, lane_change_right.
inline constexpr std::array<double, kNumScenarios> kDefaultWeights = {0.15, 0.15, 0.10, 0.15, 0.10,
                                                                      0.10, 0.10, 0.075, 0.075};

inline constexpr std::string_view scenario_name(Scenario s) noexcept {
  return static_cast<std::size_t>(s) < kNumScenarios ? scenario_names[static_cast<std::size_t>(s)] : "unknown";
}

// The scenario of that name, or invalid_argument naming it.
inline Expected<Scenario> scenario_by_name(std::string_view name) noexcept {
  for (std::size_t i = 0; i < kNumScenarios; ++i)
    if (name == scenario_names[i]) return static_cast<Scenario>(i);
  return Status(Errc::invalid_argument, "sim: unknown scenario '", name, "'");
}

namespace detail {

// A named group or scenario as (unnormalised) weights; false when the name is unknown.
inline bool named_weights(std::string_view name, std::array<double, kNumScenarios>& w) noexcept {
  w = {};
  auto set = [&w](std::initializer_list<Scenario> list) {
    for (Scenario s : list) w[static_cast<std::size_t>(s)] = 1.0;
  };
  if (name == "default") {
    w = kDefaultWeights;
  } else if (name == "all") {
    for (double& x : w) x = 1.0;
  } else if (name == "straight") {
    set({Scenario::cruise, Scenario::accelerate, Scenario::brake_for_obstacle});
  } else if (name == "junction") {
    set({Scenario::junction_stop, Scenario::turn_left, Scenario::turn_right});
  } else if (name == "lane_change") {
    set({Scenario::lane_change_left, Scenario::lane_change_right});
  } else {
    for (std::size_t i = 0; i < kNumScenarios; ++i)
      if (name == scenario_names[i]) {
        w[i] = 1.0;
        return true;
      }
    return false;
  }
  return true;
}

inline std::string_view trim(std::string_view s) noexcept {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

}  // namespace detail

// The mix of that name (see the top of the file), or a Status naming the bad token.
inline Expected<Mix> mix_by_name(std::string_view text) noexcept {
  Mix mix;
  double total = 0;
  std::string_view rest = text;
  std::size_t token = 0;
  if (detail::trim(text).empty()) return Status(Errc::invalid_argument, "sim::mix_by_name: empty mix name");
  while (true) {
    ++token;
    const std::size_t comma = rest.find(',');
    const std::string_view item = detail::trim(rest.substr(0, comma));
    const std::size_t colon = item.find(':');
    const std::string_view name = detail::trim(item.substr(0, colon));
    double weight = 1.0;
    if (colon != std::string_view::npos) {
      const std::string_view num = detail::trim(item.substr(colon + 1));
      const auto [end, ec] = std::from_chars(num.data(), num.data() + num.size(), weight);
      if (ec != std::errc{} || end != num.data() + num.size() || num.empty())
        return Status(Errc::parse_error, "sim::mix_by_name: token ", token, " '", item, "' of '", text,
                      "': weight '", num, "' is not a number");
      if (!std::isfinite(weight) || weight < 0)
        return Status(Errc::invalid_argument, "sim::mix_by_name: token ", token, " '", item, "' of '", text,
                      "': weight ", weight, " must be finite and >= 0");
    }
    std::array<double, kNumScenarios> w{};
    if (name.empty() || !detail::named_weights(name, w))
      return Status(Errc::invalid_argument, "sim::mix_by_name: token ", token, " '", item, "' of '", text,
                    "': unknown scenario or mix '", name,
                    "' (default, all, straight, junction, lane_change or a scenario name)");
    double sum = 0;
    for (double x : w) sum += x;
    for (std::size_t i = 0; i < kNumScenarios; ++i) mix.weight[i] += weight * w[i] / sum;
    total += weight;
    if (!std::isfinite(total))  // each weight finite, their sum not: every normalised weight would be 0
      return Status(Errc::invalid_argument, "sim::mix_by_name: token ", token, " '", item, "' of '", text,
                    "': the weights so far sum to ", total, " (must be finite)");
    if (comma == std::string_view::npos) break;
    rest = rest.substr(comma + 1);
  }
  if (!(total > 0)) return Status(Errc::invalid_argument, "sim::mix_by_name: the weights of '", text, "' sum to 0");
  for (double& x : mix.weight) x /= total;
  return mix;
}

// The scenario seed `seed` plays under `mix`: u = the first uniform double of
// PhiloxStream(seed, kStreamMix), the first scenario whose cumulative weight exceeds u (scenarios
// of weight 0 are never picked). A mix of all zeros (not made by mix_by_name) gives cruise.
inline Scenario pick(const Mix& mix, std::uint64_t seed) noexcept {
  PhiloxStream r(seed, kStreamMix);
  double total = 0;
  for (double x : mix.weight) total += x > 0 ? x : 0.0;
  const double u = r.uniform<double>() * total;
  double cum = 0;
  std::size_t last = 0;
  for (std::size_t i = 0; i < kNumScenarios; ++i) {
    if (!(mix.weight[i] > 0)) continue;
    cum += mix.weight[i];
    last = i;
    if (u < cum) return static_cast<Scenario>(i);
  }
  return static_cast<Scenario>(last);  // rounding at the top end
}

// The keyframe of seed's episode that the dataset takes as its sample: uniform over
// 0 .. episode_keyframes - kFutureSteps (every one with its whole future valid), from word 2 of
// PhiloxStream(seed, kStreamMix) modulo the count (bias below 1e-8 for these counts). 0 when the
// episode is shorter than the future.
inline std::int32_t sample_keyframe(std::uint64_t seed, std::int32_t episode_keyframes) noexcept {
  const std::int32_t count = episode_keyframes - kFutureSteps + 1;
  if (count <= 1) return 0;
  PhiloxStream r(seed, kStreamMix);
  r.seek(2);
  return static_cast<std::int32_t>(r.next_u32() % static_cast<std::uint32_t>(count));
}

}  // namespace vdt::sim
