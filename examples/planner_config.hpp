// Shared by the planner programs (vdt_plan, vdt_evaluate_planner): the metadata vdt.planner.config
// of a weights file (the flat JSON object tools/vdt_torch/planner.py PlannerConfig.to_json writes)
// compared field by field with a compiled planner Config.
#pragma once

#include <cctype>
#include <cstddef>
#include <string>
#include <string_view>
#include <type_traits>

#include <vdt/core/status.hpp>
#include <vdt/planner/config.hpp>

#include "cli.hpp"

namespace vdt_examples {

// A JSON value as its text: a string's content (no escapes: the config's strings are identifiers),
// or a literal (number, true, false). Advances `i`; false on anything else.
inline bool json_value(std::string_view t, std::size_t& i, std::string& out, bool& is_string) {
  while (i < t.size() && (t[i] == ' ' || t[i] == '\n' || t[i] == '\t' || t[i] == '\r')) ++i;
  if (i >= t.size()) return false;
  out.clear();
  is_string = t[i] == '"';
  if (is_string) {
    for (++i; i < t.size() && t[i] != '"'; ++i) {
      if (t[i] == '\\') return false;
      out += t[i];
    }
    if (i >= t.size()) return false;
    ++i;
    return true;
  }
  while (i < t.size() && (std::isalnum(static_cast<unsigned char>(t[i])) || t[i] == '-' || t[i] == '+' || t[i] == '.')) {
    out += t[i++];
  }
  return !out.empty();
}

// Skips white space, then consumes `c`; false when the next character is another.
inline bool json_punct(std::string_view t, std::size_t& i, char c) {
  while (i < t.size() && (t[i] == ' ' || t[i] == '\n' || t[i] == '\t' || t[i] == '\r')) ++i;
  if (i >= t.size() || t[i] != c) return false;
  ++i;
  return true;
}

// Config's field `key` as the mirror's PlannerConfig.to_json() writes it; known = false for a
// field DefaultConfig does not have.
template <class Config>
std::string compiled_field(std::string_view key, bool& known) {
  namespace planner = vdt::planner;
  known = true;
  auto num = [](long long v) { return std::to_string(v); };
  auto flag = [](bool b) { return std::string(b ? "true" : "false"); };
  if (key == "scalar") return std::is_same_v<typename Config::scalar, float> ? "float32" : "float64";
  if (key == "waypoints") return num(Config::waypoints);
  if (key == "path") return Config::path == planner::PathRepr::deltas ? "deltas" : "absolute";
  if (key == "hidden") return num(Config::hidden);
  if (key == "heads") return num(Config::heads);
  if (key == "depth") return num(Config::depth);
  if (key == "mlp_hidden") return num(Config::mlp_hidden);
  if (key == "frequency_embedding_size") return num(Config::frequency_embedding_size);
  if (key == "bev_channels") return num(Config::bev_channels);
  if (key == "bev_nx") return num(Config::bev_nx);
  if (key == "bev_ny") return num(Config::bev_ny);
  if (key == "bev_token_h") return num(Config::bev_token_h);
  if (key == "bev_token_w") return num(Config::bev_token_w);
  if (key == "max_bev_tokens_without_bfc") return num(Config::max_bev_tokens_without_bfc);
  if (key == "context") return Config::context == planner::ContextSource::structured ? "structured" : "external";
  if (key == "context_in_dim") return num(Config::context_in_dim);
  if (key == "max_detections") return num(static_cast<long long>(Config::max_detections));
  if (key == "context_tokens") return num(Config::context_tokens);
  if (key == "tse") return flag(Config::tse);
  if (key == "caf") return flag(Config::caf);
  if (key == "cap") return flag(Config::cap);
  if (key == "bfc") return flag(Config::bfc);
  if (key == "scheduler") {
    return Config::scheduler == planner::SchedulerKind::exponential_integrator ? "exponential_integrator" : "ddim";
  }
  if (key == "steps") return num(Config::steps);
  if (key == "max_batch") return num(Config::max_batch);
  known = false;
  return {};
}

// The metadata vdt.planner.config (a flat JSON object of the config's fields) of weights file
// `file` against Config (named `config_name` in messages, `note` appended to a disagreement):
// every field given must agree (numbers by value: 64 and 64.0 agree); a field left out is
// Config's.
template <class Config>
vdt::Status check_config(std::string_view json, const std::string& file, const char* config_name, const char* note = "") {
  const std::string where = "weights '" + printable(file) + "': metadata vdt.planner.config";
  std::size_t i = 0;
  if (!json_punct(json, i, '{')) return vdt::Status(vdt::Errc::parse_error, where, " is not a JSON object");
  if (json_punct(json, i, '}')) return {};
  std::string key, value;
  bool key_string = false, value_string = false;
  do {
    if (!json_value(json, i, key, key_string) || !key_string || !json_punct(json, i, ':') ||
        !json_value(json, i, value, value_string)) {
      return vdt::Status(vdt::Errc::parse_error, where, ": not a flat object of fields at byte ", i);
    }
    bool known = false;
    const std::string want = compiled_field<Config>(key, known);
    if (!known) {
      return vdt::Status(vdt::Errc::invalid_argument, where, " has the field '", printable(key), "', which ",
                         config_name, " does not have");
    }
    bool same = value == want;
    if (!same && !value_string) {  // numbers: by value (64 and 64.0 agree)
      double a = 0, b = 0;
      same = parse_real(value.c_str(), a) && parse_real(want.c_str(), b) && a == b;
    }
    if (!same) {
      return vdt::Status(vdt::Errc::invalid_argument, where, " has ", key, " ", printable(value), ", the compiled ",
                         config_name, " has ", want, note);
    }
  } while (json_punct(json, i, ','));
  if (!json_punct(json, i, '}')) return vdt::Status(vdt::Errc::parse_error, where, ": expected ',' or '}' at byte ", i);
  return {};
}

}  // namespace vdt_examples
