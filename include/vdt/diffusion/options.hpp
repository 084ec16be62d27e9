// vdt/diffusion/options.hpp - the scheduler options that diffusers spells as strings.
//
// Each enum has the diffusers spelling as its to_string() and a parse() that turns the text of a
// config file or a command line back into the enum, or says which names are allowed.
//   vdt::diffusion::PredictionType p;
//   VDT_TRY(vdt::diffusion::parse("v_prediction", p));
#pragma once

#include <array>
#include <cstddef>
#include <string_view>

#include "vdt/core/status.hpp"

namespace vdt::diffusion {

// beta_schedule. `trained` is diffusers' trained_betas (a caller-given table).
enum class BetaSchedule { linear, scaled_linear, squaredcos_cap_v2, trained };
// betas_for_alpha_bar(alpha_transform_type).
enum class AlphaTransform { cosine, exp, laplace };
// What the model predicts: the noise, the clean sample x0, or the velocity v.
enum class PredictionType { epsilon, sample, v_prediction };
// How set_timesteps spreads the inference steps over [0, num_train_timesteps).
enum class TimestepSpacing { leading, trailing, linspace };
// DPMSolverMultistepScheduler.solver_type: the second-order correction.
enum class SolverType { midpoint, heun };
// DPMSolverMultistepScheduler.final_sigmas_type: the sigma after the last step.
enum class FinalSigmas { zero, sigma_min };

namespace detail {

template <class E>
struct EnumNames;
template <>
struct EnumNames<BetaSchedule> {
  static constexpr std::string_view field = "beta_schedule";
  static constexpr std::array<std::string_view, 4> names{"linear", "scaled_linear", "squaredcos_cap_v2",
                                                         "trained"};
};
template <>
struct EnumNames<AlphaTransform> {
  static constexpr std::string_view field = "alpha_transform_type";
  static constexpr std::array<std::string_view, 3> names{"cosine", "exp", "laplace"};
};
template <>
struct EnumNames<PredictionType> {
  static constexpr std::string_view field = "prediction_type";
  static constexpr std::array<std::string_view, 3> names{"epsilon", "sample", "v_prediction"};
};
template <>
struct EnumNames<TimestepSpacing> {
  static constexpr std::string_view field = "timestep_spacing";
  static constexpr std::array<std::string_view, 3> names{"leading", "trailing", "linspace"};
};
template <>
struct EnumNames<SolverType> {
  static constexpr std::string_view field = "solver_type";
  static constexpr std::array<std::string_view, 2> names{"midpoint", "heun"};
};
template <>
struct EnumNames<FinalSigmas> {
  static constexpr std::string_view field = "final_sigmas_type";
  static constexpr std::array<std::string_view, 2> names{"zero", "sigma_min"};
};

}  // namespace detail

// The diffusers spelling of an option, e.g. "squaredcos_cap_v2".
template <class E, class = decltype(detail::EnumNames<E>::names)>
constexpr std::string_view to_string(E value) noexcept {
  const auto i = static_cast<std::size_t>(value);
  return i < detail::EnumNames<E>::names.size() ? detail::EnumNames<E>::names[i] : "?";
}

// Text to option. An unknown name is an invalid_argument that names the field and lists the
// accepted spellings: "prediction_type 'eps' is not one of epsilon, sample, v_prediction".
template <class E, class = decltype(detail::EnumNames<E>::names)>
Status parse(std::string_view text, E& out) noexcept {
  const auto& names = detail::EnumNames<E>::names;
  for (std::size_t i = 0; i < names.size(); ++i) {
    if (names[i] == text) {
      out = static_cast<E>(i);
      return {};
    }
  }
  // The accepted names, comma-separated, in one fixed buffer (the message is bounded anyway).
  char list[128] = {};
  std::size_t used = 0;
  const auto append = [&](std::string_view piece) {
    for (char c : piece) {
      if (used + 1 < sizeof list) list[used++] = c;
    }
  };
  for (std::size_t i = 0; i < names.size(); ++i) {
    if (i > 0) append(", ");
    append(names[i]);
  }
  return Status(Errc::invalid_argument, detail::EnumNames<E>::field, " '", text, "' is not one of ",
                std::string_view(list, used));
}

}  // namespace vdt::diffusion
