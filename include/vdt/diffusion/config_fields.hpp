// vdt/diffusion/config_fields.hpp - set a scheduler config field from its diffusers name and text.
//
// For configs that arrive as text: a diffusers scheduler_config.json's entries, a command line's
// "prediction_type=v_prediction,timestep_spacing=trailing". Numbers are read with
// std::from_chars (no locale, no allocation), booleans as true/false, enums by their diffusers
// spelling. Unknown keys and malformed values are refused with a Status that names them.
//   vdt::diffusion::DdimConfig c;
//   VDT_TRY(vdt::diffusion::set_fields(c, "clip_sample=false,timestep_spacing=trailing"));
#pragma once

#include <charconv>
#include <cmath>
#include <string_view>
#include <system_error>

#include "vdt/core/status.hpp"
#include "vdt/diffusion/ddim.hpp"
#include "vdt/diffusion/dpm_solver.hpp"
#include "vdt/diffusion/options.hpp"

namespace vdt::diffusion {
namespace detail {

// from_chars reads "nan" and "inf" too: no field takes NaN, and only lambda_min_clipped takes an
// infinity (-inf, its default: no clipping). A value past the type's range is named as such.
inline Status read_value(std::string_view key, std::string_view text, double& out) noexcept {
  double v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec == std::errc::result_out_of_range && end == text.data() + text.size()) {
    return Status(Errc::out_of_range, key, ": '", text, "' is out of the range of a double");
  }
  if (ec != std::errc{} || end != text.data() + text.size()) {
    return Status(Errc::parse_error, key, ": '", text, "' is not a number");
  }
  if (std::isnan(v) || (std::isinf(v) && !(key == "lambda_min_clipped" && v < 0))) {
    return Status(Errc::not_finite, key, ": '", text, "' is not a finite number");
  }
  out = v;
  return {};
}
inline Status read_value(std::string_view key, std::string_view text, int& out) noexcept {
  int v = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec == std::errc::result_out_of_range && end == text.data() + text.size()) {
    return Status(Errc::out_of_range, key, ": '", text, "' is out of the range of an int");
  }
  if (ec != std::errc{} || end != text.data() + text.size()) {
    return Status(Errc::parse_error, key, ": '", text, "' is not an integer");
  }
  out = v;
  return {};
}
inline Status read_value(std::string_view key, std::string_view text, bool& out) noexcept {
  if (text == "true" || text == "false") {
    out = text == "true";
    return {};
  }
  return Status(Errc::parse_error, key, ": '", text, "' is not true or false");
}
template <class E, class = decltype(EnumNames<E>::names)>
Status read_value(std::string_view, std::string_view text, E& out) noexcept {
  return parse(text, out);
}

// Sets `field` when key names it; `found` tells the caller whether any field matched.
template <class T>
Status match(std::string_view key, std::string_view name, std::string_view value, T& field, bool& found) noexcept {
  if (found || key != name) return {};
  found = true;
  return read_value(key, value, field);
}

inline Status set_beta_field(BetaConfig& c, std::string_view k, std::string_view v, bool& found) noexcept {
  VDT_TRY(match(k, "num_train_timesteps", v, c.num_train_timesteps, found));
  VDT_TRY(match(k, "beta_start", v, c.beta_start, found));
  VDT_TRY(match(k, "beta_end", v, c.beta_end, found));
  VDT_TRY(match(k, "beta_schedule", v, c.beta_schedule, found));
  VDT_TRY(match(k, "rescale_betas_zero_snr", v, c.rescale_betas_zero_snr, found));
  return {};
}

}  // namespace detail

inline Status set_field(DdimConfig& c, std::string_view key, std::string_view value) noexcept {
  bool found = false;
  VDT_TRY(detail::set_beta_field(c, key, value, found));
  VDT_TRY(detail::match(key, "clip_sample", value, c.clip_sample, found));
  VDT_TRY(detail::match(key, "clip_sample_range", value, c.clip_sample_range, found));
  VDT_TRY(detail::match(key, "set_alpha_to_one", value, c.set_alpha_to_one, found));
  VDT_TRY(detail::match(key, "steps_offset", value, c.steps_offset, found));
  VDT_TRY(detail::match(key, "prediction_type", value, c.prediction_type, found));
  VDT_TRY(detail::match(key, "thresholding", value, c.thresholding, found));
  VDT_TRY(detail::match(key, "dynamic_thresholding_ratio", value, c.dynamic_thresholding_ratio, found));
  VDT_TRY(detail::match(key, "sample_max_value", value, c.sample_max_value, found));
  VDT_TRY(detail::match(key, "timestep_spacing", value, c.timestep_spacing, found));
  VDT_TRY(detail::match(key, "prev_timestep_from_schedule", value, c.prev_timestep_from_schedule, found));
  if (!found) return Status(Errc::invalid_argument, "unknown DDIMScheduler field '", key, "'");
  return {};
}

inline Status set_field(DpmSolverMultistepConfig& c, std::string_view key, std::string_view value) noexcept {
  bool found = false;
  VDT_TRY(detail::set_beta_field(c, key, value, found));
  VDT_TRY(detail::match(key, "solver_order", value, c.solver_order, found));
  VDT_TRY(detail::match(key, "prediction_type", value, c.prediction_type, found));
  VDT_TRY(detail::match(key, "thresholding", value, c.thresholding, found));
  VDT_TRY(detail::match(key, "dynamic_thresholding_ratio", value, c.dynamic_thresholding_ratio, found));
  VDT_TRY(detail::match(key, "sample_max_value", value, c.sample_max_value, found));
  VDT_TRY(detail::match(key, "solver_type", value, c.solver_type, found));
  VDT_TRY(detail::match(key, "lower_order_final", value, c.lower_order_final, found));
  VDT_TRY(detail::match(key, "euler_at_final", value, c.euler_at_final, found));
  VDT_TRY(detail::match(key, "final_sigmas_type", value, c.final_sigmas_type, found));
  VDT_TRY(detail::match(key, "lambda_min_clipped", value, c.lambda_min_clipped, found));
  VDT_TRY(detail::match(key, "timestep_spacing", value, c.timestep_spacing, found));
  VDT_TRY(detail::match(key, "steps_offset", value, c.steps_offset, found));
  if (!found) return Status(Errc::invalid_argument, "unknown DPMSolverMultistepScheduler field '", key, "'");
  return {};
}

// "key=value,key=value" (an empty text sets nothing). A key given twice is refused rather than
// letting the last value win silently. Keys seen so far fit a small fixed table: an unknown key or
// a repeat fails first, so there are never more distinct keys than a config has fields.
template <class Config>
Status set_fields(Config& c, std::string_view text) noexcept {
  std::string_view seen[32];
  std::size_t n_seen = 0;
  while (!text.empty()) {
    const std::size_t comma = text.find(',');
    const std::string_view item = text.substr(0, comma);
    const std::size_t eq = item.find('=');
    if (eq == std::string_view::npos) return Status(Errc::parse_error, "config item '", item, "' has no '='");
    const std::string_view key = item.substr(0, eq);
    for (std::size_t i = 0; i < n_seen; ++i) {
      if (seen[i] == key) return Status(Errc::invalid_argument, "config field '", key, "' given twice");
    }
    VDT_TRY(set_field(c, key, item.substr(eq + 1)));
    if (n_seen == sizeof seen / sizeof seen[0]) {
      return Status(Errc::capacity_exceeded, "config: more than ", n_seen, " fields");
    }
    seen[n_seen++] = key;
    text = comma == std::string_view::npos ? std::string_view{} : text.substr(comma + 1);
  }
  return {};
}

}  // namespace vdt::diffusion
