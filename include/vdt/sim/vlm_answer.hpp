// vdt/sim/vlm_answer.hpp - simulated answers of the fine-tuned VLM for a sim::Frame (paper §III-A:
// detections, advice, path proposal), rendered to text by vlm::render and, for a small fraction,
// corrupted, so that the real text path (vlm/parse.hpp) is exercised, errors included.
//
//   Frame -> vlm::GroundTruth -> vlm::build_response (the SFT target: front-camera detections,
//   advice by the SFT rules, the ground-truth path) -> perturbations (misses, false positives,
//   advice errors, the path residual of ResidualModel) -> vlm::render -> corruption (broken_rate)
//
// docs/sim_vlm.md documents the residual model with its formulas, every perturbation, the kinds
// of breakage and the parse error each one gets, the defaults and the random streams: PhiloxStream
// (seed, 4) draws the answer, PhiloxStream(seed, 5) the breakage (docs/sim.md's stream ids), so the
// content of an answer does not depend on broken_rate. Library code: no allocation, no throw; the
// text goes into the caller's buffer (answer_text_capacity() bytes always suffice). Arithmetic is
// in double; the Response is the parser's Response<float>.
#pragma once

#include <array>
#include <charconv>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string_view>
#include <system_error>

#include "vdt/bev/camera.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/random.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/sim/road.hpp"  // sim::kPi
#include "vdt/sim/scene.hpp"
#include "vdt/vlm/parse.hpp"
#include "vdt/vlm/render.hpp"
#include "vdt/vlm/response.hpp"
#include "vdt/vlm/sft.hpp"

namespace vdt::sim {

// The random streams of this header (docs/sim.md fixes every stream id of the module).
inline constexpr std::uint64_t kAnswerStream = 4;
inline constexpr std::uint64_t kBreakageStream = 5;

// The path residual e = proposal - ground truth, per answer, in the ego frame (docs/sim_vlm.md).
// Waypoint i (i = 0..5) is at t_i = 0.5 (i + 1) s and has the standard deviation
//   sigma_i = sigma0 + growth * t_i              along x (forward), lateral_scale * sigma_i along y.
// Along the path each coordinate is a stationary AR(1) sequence scaled per step:
//   u_0 = z_0,  u_i = rho u_{i-1} + sqrt(1 - rho^2) z_i,   e_i = sigma_i u_i,
// so Var(u_i) = 1 and every e_i has exactly the standard deviation sigma_i, with
// corr(e_i, e_{i+1}) = rho (x and y independent). The innovations z_i are N(0, 1), except in a
// `heavy_fraction` of the answers, where they are Student-t with heavy_dof degrees of freedom
// scaled to unit variance: z = n_0 / sqrt((n_1^2 + ... + n_nu^2) / nu) * sqrt((nu - 2) / nu).
struct ResidualModel {
  double sigma0 = 0.15, growth = 0.35;  // m, m/s: sigma_i = sigma0 + growth * t_i (0.325 m at 0.5 s, 1.2 m at 3 s)
  double lateral_scale = 0.5;           // y's std is this times x's (a VLM is surer of the lane than of the speed)
  double rho = 0.7;                     // AR(1) correlation between consecutive waypoints, in [-1, 1]
  double heavy_fraction = 0.1;          // fraction of the answers whose innovations are Student-t, [0, 1]
  int heavy_dof = 3;                    // its integer dof, kMinHeavyDof..kMaxHeavyDof (finite variance)
};
inline constexpr int kMinHeavyDof = 3, kMaxHeavyDof = 64;

// The parser's Response: what a simulated answer says, and what parse reads back.
using AnswerResponse = vlm::Response<float>;
static_assert(kMaxAgents <= AnswerResponse::max_detections,
              "every visible agent fits the Response (build_response never has to drop one)");

// How an answer is broken (docs/sim_vlm.md: the edit and the parse error it gets).
enum class Breakage : std::uint8_t {
  none,
  truncated_number,    // the text ends inside a path number              -> truncated, at the end
  nan_waypoint,        // a path number replaced by NaN                   -> not_finite, at the N
  word_waypoint,       // a path number replaced by the string "ahead"    -> wrong_type, at the '"'
  missing_path,        // the whole path section removed                  -> missing_key, the '}' (tagged: the end)
  unknown_advice,      // the speed or direction word replaced by a word that is neither -> unknown_value, at its '"'
  unbalanced_bracket,  // the path's closing ']' removed                  -> syntax, where it was
  refusal,             // prose instead of an answer                      -> no_answer, at the end
};
inline constexpr std::size_t kNumBreakages = 7;  // the kinds besides none
inline constexpr std::string_view breakage_names[kNumBreakages + 1] = {
    "none",           "truncated_number",   "nan_waypoint", "word_waypoint", "missing_path",
    "unknown_advice", "unbalanced_bracket", "refusal"};
constexpr std::string_view name(Breakage b) noexcept { return breakage_names[static_cast<std::size_t>(b)]; }

// The ParseErrc vlm::parse reports for each kind (ParseErrc::none for Breakage::none).
constexpr vlm::ParseErrc expected_parse_error(Breakage b) noexcept {
  switch (b) {
    case Breakage::none: return vlm::ParseErrc::none;
    case Breakage::truncated_number: return vlm::ParseErrc::truncated;
    case Breakage::nan_waypoint: return vlm::ParseErrc::not_finite;
    case Breakage::word_waypoint: return vlm::ParseErrc::wrong_type;
    case Breakage::missing_path: return vlm::ParseErrc::missing_key;
    case Breakage::unknown_advice: return vlm::ParseErrc::unknown_value;
    case Breakage::unbalanced_bracket: return vlm::ParseErrc::syntax;
    case Breakage::refusal: return vlm::ParseErrc::no_answer;
  }
  return vlm::ParseErrc::none;
}

struct AnswerOptions {
  ResidualModel residual{};
  double miss_rate = 0.1;            // each visible object is left out with this probability
  double false_positive_rate = 0.05; // an answer holds one invented object with this probability
  double advice_error_rate = 0.1;    // the advice's speed or direction is wrong with this probability
  double broken_rate = 0.02;         // the text is corrupted with this probability
  vlm::VisibilityOptions visibility{};
  vlm::AdviceRules rules{};
  vlm::DetectionFields fields{};     // distance, heading, [length, width], as the SFT targets
  bool reason = true;                // the advice carries make_advice's reason
  vlm::RenderOptions render{2, false};  // 2 decimals as the SFT targets; tagged = true for the tag variant
};

// One simulated answer. For an unbroken answer vlm::parse(text) == response exactly: `response`
// holds the numbers as the text writes them (rounded to render.decimals).
struct SimulatedAnswer {
  AnswerResponse truth_response;  // build_response's SFT target (the clean answer, not rounded)
  AnswerResponse response;        // the perturbed answer the text says
  std::array<double, 2 * kFutureSteps> residual{};  // response.path - frame.future, (x0, y0, x1, y1, ...), m
  bool broken = false;
  std::size_t text_size = 0;      // bytes written to the text buffer
  // What happened (for tests and reports):
  Breakage breakage = Breakage::none;
  std::size_t break_offset = 0;   // where vlm::parse must report the error (ParseError::offset)
  bool heavy = false;             // the residual's innovations were Student-t
  bool advice_wrong = false;      // the speed or the direction differs from the truth
  std::uint8_t misses = 0;        // visible objects left out
  std::uint8_t false_positives = 0;  // invented objects (0 or 1)
};

// A corruption grows the text by at most this many bytes.
inline constexpr std::size_t kBreakageSlack = 16;

// A text buffer of this size always suffices for simulate_answer under `options`.
constexpr std::size_t answer_text_capacity(const AnswerOptions& options = {}) noexcept {
  return vlm::max_rendered_size<AnswerResponse>(options.render) + kBreakageSlack;
}

// The ground truth the SFT rules read, from a Frame: the past and future ego poses (t = -2 .. -0.5
// and 0.5 .. 3 s; the past speeds from the pose differences) and the agents as objects.
using FrameGroundTruth = vlm::GroundTruth<double, 8, kMaxAgents>;

namespace detail {

inline Status check_rate(double v, const char* field) noexcept {
  if (std::isnan(v) || !(v >= 0 && v <= 1))
    return Status(Errc::invalid_argument, "AnswerOptions.", field, " = ", v, ": must be in [0, 1]");
  return {};
}
inline Status check_nonnegative(double v, const char* field) noexcept {
  if (!std::isfinite(v) || !(v >= 0))
    return Status(Errc::invalid_argument, "AnswerOptions.", field, " = ", v, ": must be finite and >= 0");
  return {};
}

inline Status check_answer_options(const AnswerOptions& o) noexcept {
  const ResidualModel& m = o.residual;
  VDT_TRY(check_nonnegative(m.sigma0, "residual.sigma0"));
  VDT_TRY(check_nonnegative(m.growth, "residual.growth"));
  VDT_TRY(check_nonnegative(m.lateral_scale, "residual.lateral_scale"));
  if (std::isnan(m.rho) || !(m.rho >= -1 && m.rho <= 1))
    return Status(Errc::invalid_argument, "AnswerOptions.residual.rho = ", m.rho, ": must be in [-1, 1]");
  VDT_TRY(check_rate(m.heavy_fraction, "residual.heavy_fraction"));
  if (m.heavy_dof < kMinHeavyDof || m.heavy_dof > kMaxHeavyDof)
    return Status(Errc::invalid_argument, "AnswerOptions.residual.heavy_dof = ", m.heavy_dof, ": must be in [",
                  kMinHeavyDof, ", ", kMaxHeavyDof, "] (a finite variance to scale to 1)");
  VDT_TRY(check_rate(o.miss_rate, "miss_rate"));
  VDT_TRY(check_rate(o.false_positive_rate, "false_positive_rate"));
  VDT_TRY(check_rate(o.advice_error_rate, "advice_error_rate"));
  VDT_TRY(check_rate(o.broken_rate, "broken_rate"));
  if (Status s = o.visibility.check(); !s) return s.append(" (AnswerOptions.visibility)");
  if (Status s = o.rules.check(); !s) return s.append(" (AnswerOptions.rules)");
  if (o.fields.size_dims != 0 && o.fields.size_dims != 2 && o.fields.size_dims != 3)
    return Status(Errc::invalid_argument, "AnswerOptions.fields.size_dims = ", int{o.fields.size_dims},
                  ": must be 0, 2 or 3");
  if (o.render.decimals > vlm::max_render_decimals)
    return Status(Errc::invalid_argument, "AnswerOptions.render.decimals = ", o.render.decimals, ": at most ",
                  vlm::max_render_decimals);
  return {};
}

inline Status check_future_valid(const Frame& f) noexcept {
  for (int i = 0; i < kFutureSteps; ++i)
    if (f.future_valid[static_cast<std::size_t>(i)] == 0)
      return Status(Errc::invalid_argument, "frame.future_valid[", i,
                    "] = 0: the answer's path needs the whole 3 s ground-truth future");
  return {};
}

// v as the text writes it: the float, then rounded to `decimals` decimals and read back, exactly
// as vlm::render writes it and vlm::parse reads it (decimals < 0: the float itself, which render's
// shortest form round-trips). The result q is a fixed point: rounding q again gives q, so
// parse(render(q)) == q. A rounded zero is +0 (render drops the sign of a zero).
inline float as_written(double v, int decimals) noexcept {
  const float f = static_cast<float>(v);
  if (decimals < 0 || !std::isfinite(f)) return f;
  char buf[64];  // sign, 39 integer digits, '.', 17 decimals
  const std::to_chars_result w = std::to_chars(buf, buf + sizeof buf, f, std::chars_format::fixed, decimals);
  float q = f;
  if (w.ec == std::errc()) std::from_chars(buf, w.ptr, q);
  return q == 0 ? 0.0f : q;
}

template <class D>
void round_detection(D& d, int decimals) noexcept {
  d.x = as_written(double(d.x), decimals);
  d.y = as_written(double(d.y), decimals);
  d.distance = as_written(double(d.distance), decimals);
  d.heading = as_written(double(d.heading), decimals);
  for (float& s : d.size) s = as_written(double(s), decimals);
}

// One Student-t (dof nu) or normal innovation with unit variance.
inline double innovation(PhiloxStream& rng, bool heavy, int nu) noexcept {
  const double z = rng.normal<double>();
  if (!heavy) return z;
  double chi2 = 0;
  for (int k = 0; k < nu; ++k) {
    const double n = rng.normal<double>();
    chi2 += n * n;
  }
  if (!(chi2 > 0)) return z;  // every normal exactly 0: probability ~2^-53 per draw
  const double dof = static_cast<double>(nu);
  return z / std::sqrt(chi2 / dof) * std::sqrt((dof - 2) / dof);
}

// The invented objects: a class and a box size by hand from typical road objects (m).
struct FalsePositiveKind {
  vlm::ObjectClass cls;
  double weight, length, width, height;
};
inline constexpr FalsePositiveKind kFalsePositiveKinds[] = {
    {vlm::ObjectClass::car, 0.45, 4.6, 1.9, 1.7},      {vlm::ObjectClass::pedestrian, 0.2, 0.7, 0.7, 1.75},
    {vlm::ObjectClass::truck, 0.1, 7.0, 2.5, 2.9},     {vlm::ObjectClass::barrier, 0.1, 0.5, 2.5, 1.0},
    {vlm::ObjectClass::traffic_cone, 0.1, 0.4, 0.4, 1.0}, {vlm::ObjectClass::bicycle, 0.05, 1.7, 0.6, 1.3},
};
inline constexpr int kFalsePositiveTries = 32;
inline constexpr double kFalsePositiveMinRange = 3.0;  // m from the ego origin

// Text edits in the caller's buffer (the size was checked by the caller).
inline void replace(char* t, std::size_t& n, std::size_t pos, std::size_t len, std::string_view with) noexcept {
  std::memmove(t + pos + with.size(), t + pos + len, n - pos - len);
  if (!with.empty()) std::memcpy(t + pos, with.data(), with.size());
  n = n - len + with.size();
}
inline std::size_t find(const char* t, std::size_t n, std::string_view what) noexcept {
  const std::string_view s(t, n);
  return s.find(what);
}
inline bool number_char(char c) noexcept {
  return (c >= '0' && c <= '9') || c == '-' || c == '+' || c == '.' || c == 'e' || c == 'E';
}

inline constexpr std::string_view kSpeedWrongWords[] = {"brake", "speed_up", "slow", "hurry"};
inline constexpr std::string_view kDirectionWrongWords[] = {"forward", "u_turn", "reverse", "backward"};
inline constexpr std::string_view kRefusal = "I am sorry, I cannot judge the road from this image.";

// Applies `kind` to the rendered text t[0..n), capacity cap; sets the error offset. The path is
// the last section of the canonical text in both variants (vlm/render.hpp).
inline Status corrupt(Breakage kind, PhiloxStream& rng, bool tagged, char* t, std::size_t& n, std::size_t cap,
                      std::size_t& offset) noexcept {
  const std::string_view path_key = tagged ? std::string_view("\n<path>[") : std::string_view(", \"path\": [");
  const std::size_t key = find(t, n, path_key);
  if (key == std::string_view::npos)
    return Status(Errc::invalid_argument, "simulate_answer: no path section in the rendered text");  // unreachable
  const std::size_t open = key + path_key.size() - 1;                  // the path's '['
  const std::size_t close = tagged ? n - 8 : n - 2;                     // its ']' (before "</path>" or '}')
  // The path's numbers: 2 per waypoint; pick one.
  std::size_t num_start = 0, num_end = 0;
  if (kind == Breakage::truncated_number || kind == Breakage::nan_waypoint || kind == Breakage::word_waypoint) {
    std::size_t count = 0;
    for (std::size_t i = open; i < close; ++i)
      if (number_char(t[i]) && !number_char(t[i - 1])) ++count;
    const std::size_t pick = count == 0 ? 0 : rng.next_u32() % count;
    std::size_t k = 0;
    for (std::size_t i = open; i < close; ++i) {
      if (!(number_char(t[i]) && !number_char(t[i - 1]))) continue;
      if (k++ != pick) continue;
      num_start = i;
      num_end = i;
      while (num_end < close && number_char(t[num_end])) ++num_end;
      break;
    }
  }
  const auto fits = [&](std::size_t len, std::string_view with) -> Status {
    if (n - len + with.size() > cap)
      return Status(Errc::capacity_exceeded, "simulate_answer: text holds ", cap, " bytes, the broken answer needs ",
                    n - len + with.size(), " (answer_text_capacity() always suffices)");
    return {};
  };
  switch (kind) {
    case Breakage::none: break;
    case Breakage::truncated_number: {
      const std::size_t len = num_end - num_start;
      n = num_start + 1 + (len > 1 ? rng.next_u32() % (len - 1) : 0);  // 1 .. len-1 characters kept
      offset = n;
      break;
    }
    case Breakage::nan_waypoint:
    case Breakage::word_waypoint: {
      const std::string_view with = kind == Breakage::nan_waypoint ? std::string_view("NaN") : std::string_view("\"ahead\"");
      VDT_TRY(fits(num_end - num_start, with));
      replace(t, n, num_start, num_end - num_start, with);
      offset = num_start;
      break;
    }
    case Breakage::missing_path:
      if (tagged) {
        n = key;  // drop "\n<path>[...]</path>"
        offset = n;
      } else {
        replace(t, n, key, n - 1 - key, {});  // "..., "path": [...]}" -> "...}"
        offset = key;
      }
      break;
    case Breakage::unknown_advice: {
      const bool speed = (rng.next_u32() & 1U) == 0;
      const std::string_view field = speed ? std::string_view("{\"speed\": \"") : std::string_view("\"direction\": \"");
      const std::size_t at = find(t, n, field);
      if (at == std::string_view::npos)
        return Status(Errc::invalid_argument, "simulate_answer: no advice in the rendered text");  // unreachable
      const std::size_t quote = at + field.size() - 1, word = quote + 1;
      std::size_t end = word;
      while (end < n && t[end] != '"') ++end;
      const std::string_view with =
          speed ? kSpeedWrongWords[rng.next_u32() % std::size(kSpeedWrongWords)]
                : kDirectionWrongWords[rng.next_u32() % std::size(kDirectionWrongWords)];
      VDT_TRY(fits(end - word, with));
      replace(t, n, word, end - word, with);
      offset = quote;
      break;
    }
    case Breakage::unbalanced_bracket:
      replace(t, n, close, 1, {});
      offset = close;
      break;
    case Breakage::refusal:
      VDT_TRY(fits(n, kRefusal));
      replace(t, n, 0, n, kRefusal);
      offset = n;
      break;
  }
  return {};
}

}  // namespace detail

// Frame -> the SFT ground truth (see FrameGroundTruth). Refuses a frame whose future is not
// valid at every step; check_ground_truth's errors (a non-finite pose, an agent of zero size)
// pass through with the record named ("object[3] (car): size ...").
inline Status to_ground_truth(const Frame& f, FrameGroundTruth& gt) noexcept {
  VDT_TRY(detail::check_future_valid(f));
  if (f.n_agents > kMaxAgents)
    return Status(Errc::out_of_range, "frame.n_agents = ", f.n_agents, " exceeds kMaxAgents = ", kMaxAgents);
  gt.speed = f.speed;
  gt.num_past = static_cast<std::size_t>(kPastSteps);
  for (std::size_t i = 0; i < gt.num_past; ++i) {
    const Pose2& p = f.past[i];
    const double nx = i + 1 < gt.num_past ? f.past[i + 1].x : 0.0, ny = i + 1 < gt.num_past ? f.past[i + 1].y : 0.0;
    gt.past[i] = {-kKeyframeDt * static_cast<double>(kPastSteps - static_cast<int>(i)), p.x, p.y, p.yaw,
                  std::hypot(nx - p.x, ny - p.y) / kKeyframeDt};
  }
  gt.num_future = static_cast<std::size_t>(kFutureSteps);
  for (std::size_t i = 0; i < gt.num_future; ++i) {
    const Pose2& p = f.future[i];
    gt.future[i] = {kKeyframeDt * static_cast<double>(i + 1), p.x, p.y, p.yaw, f.future_speed[i]};
  }
  gt.num_objects = f.n_agents;
  for (std::size_t i = 0; i < f.n_agents; ++i) {
    const Agent& a = f.agents[i];
    gt.objects[i] = {a.cls, a.x, a.y, a.z, a.length, a.width, a.height, a.yaw};
  }
  if (Status s = vlm::check_ground_truth(gt); !s) return s.append(" (from the frame's ego poses and agents)");
  return {};
}

// The residual of a parsed answer against the frame's ground-truth future: path[i] - future[i]
// in double, (x0, y0, x1, y1, ...). The path must have kFutureSteps waypoints (parse with
// ParseOptions::waypoints = kFutureSteps to enforce it) and every future step must be valid.
template <class R>
Expected<std::array<double, 2 * kFutureSteps>> residual_of(const R& r, const Frame& f) noexcept {
  static_assert(vlm::is_response_v<R>, "residual_of(r, frame): r is a vlm::Response");
  if (r.num_waypoints != static_cast<std::size_t>(kFutureSteps))
    return Status(Errc::out_of_range, "residual_of: the answer has ", r.num_waypoints, " waypoints, the frame's future ",
                  kFutureSteps);
  VDT_TRY(detail::check_future_valid(f));
  std::array<double, 2 * kFutureSteps> e{};
  for (std::size_t i = 0; i < static_cast<std::size_t>(kFutureSteps); ++i) {
    e[2 * i] = double(r.path[i].x) - f.future[i].x;
    e[2 * i + 1] = double(r.path[i].y) - f.future[i].y;
    if (!std::isfinite(e[2 * i]) || !std::isfinite(e[2 * i + 1]))
      return Status(Errc::not_finite, "residual_of: waypoint ", i, " (", double(r.path[i].x), ", ",
                    double(r.path[i].y), ") or frame.future[", i, "] is not finite");
  }
  return e;
}

// The per-step standard deviation of x (y: times lateral_scale), sigma_i = sigma0 + growth t_i.
inline double residual_sigma(const ResidualModel& m, int step) noexcept {
  return m.sigma0 + m.growth * kKeyframeDt * static_cast<double>(step + 1);
}

// One simulated answer for frame `f` seen by `front` (bev::front_camera<double>() for the
// nuScenes rig), from `seed` (PhiloxStream(seed, 4) and (seed, 5)): fills `out` and writes the
// text (no terminating NUL) to text[0 .. out.text_size). Errors name the option or the frame field
// ("AnswerOptions.miss_rate = 1.5: must be in [0, 1]", "frame.future_valid[5] = 0: ..."), or the
// buffer ("simulate_answer: text holds 100 bytes, the answer needs 1234 ..."); on an error `out`
// and `text` are unspecified.
inline Status simulate_answer(const Frame& f, const bev::Camera<double>& front, const AnswerOptions& options,
                              std::uint64_t seed, SimulatedAnswer& out, Span<char> text) noexcept {
  VDT_TRY(detail::check_answer_options(options));
  VDT_TRY(bev::check_camera(front, 0));
  FrameGroundTruth gt;
  VDT_TRY(to_ground_truth(f, gt));

  out = SimulatedAnswer{};
  vlm::BuildOptions build;
  build.waypoints = static_cast<std::size_t>(kFutureSteps);
  build.dt = kKeyframeDt;
  build.visibility = options.visibility;
  build.fields = options.fields;
  build.reason = options.reason;
  build.keep_nearest = true;  // never needed: kMaxAgents <= max_detections (static_assert above)
  VDT_TRY(vlm::build_response(gt, front, options.rules, out.truth_response, build));

  PhiloxStream rng(seed, kAnswerStream);
  // Each perturbation reads its own fixed window of the stream (word offsets below), so changing
  // one rate never changes what another perturbation draws.
  constexpr std::uint64_t kPathWords = 0, kMissWords = 1ULL << 16, kFalsePositiveWords = 2ULL << 16,
                          kAdviceWords = 3ULL << 16;
  const int decimals = options.render.decimals;
  AnswerResponse& r = out.response;
  const AnswerResponse& truth = out.truth_response;

  // Misses: each visible object in turn (nearest first) is dropped with probability miss_rate.
  rng.seek(kMissWords);
  r.num_detections = 0;
  for (std::size_t i = 0; i < truth.num_detections; ++i) {
    if (rng.uniform<double>() < options.miss_rate) {
      ++out.misses;
      continue;
    }
    r.detections[r.num_detections] = truth.detections[i];
    detail::round_detection(r.detections[r.num_detections], decimals);
    ++r.num_detections;
  }

  // A false positive: with probability false_positive_rate, one box of a typical class placed
  // uniformly in bearing (-90..90 deg) and range (3 m .. max_range), kept when visible in `front`
  // and clear of every agent and of the ego box (bounding circles); up to 32 tries.
  rng.seek(kFalsePositiveWords);
  if (rng.uniform<double>() < options.false_positive_rate && r.num_detections < AnswerResponse::max_detections) {
    double u = rng.uniform<double>(), acc = 0;
    const detail::FalsePositiveKind* kind = &detail::kFalsePositiveKinds[0];
    for (const detail::FalsePositiveKind& k : detail::kFalsePositiveKinds) {
      kind = &k;
      acc += k.weight;
      if (u < acc) break;
    }
    const double max_range = options.visibility.max_range;
    const double min_range = max_range > detail::kFalsePositiveMinRange ? detail::kFalsePositiveMinRange : 0.0;
    for (int attempt = 0; attempt < detail::kFalsePositiveTries; ++attempt) {
      const double bearing = (rng.uniform<double>() - 0.5) * kPi;
      const double range = min_range + rng.uniform<double>() * (max_range - min_range);
      const bool vehicle_like = kind->cls == vlm::ObjectClass::car || kind->cls == vlm::ObjectClass::truck ||
                                kind->cls == vlm::ObjectClass::bicycle;
      // Vehicles drive along or against the ego's heading (+-0.2 rad); the rest face anywhere.
      const double w = rng.uniform<double>(), jitter = 0.2 * rng.normal<double>();
      const double yaw = vehicle_like ? vlm::detail::wrap_angle((w < 0.5 ? 0.0 : kPi) + jitter)
                                      : vlm::detail::wrap_angle((2 * w - 1) * kPi);
      vlm::GtObject<double> fp{kind->cls, range * std::cos(bearing), range * std::sin(bearing), kind->height / 2,
                               kind->length, kind->width, kind->height, yaw};
      if (!vlm::is_visible(fp, front, options.visibility)) continue;
      const double radius = std::hypot(fp.length, fp.width) / 2;
      bool clear = std::hypot(fp.x - kEgoCenterX, fp.y) > radius + std::hypot(kEgoLength, kEgoWidth) / 2;
      for (std::size_t i = 0; clear && i < gt.num_objects; ++i) {
        const auto& o = gt.objects[i];
        clear = std::hypot(fp.x - o.x, fp.y - o.y) > radius + std::hypot(o.length, o.width) / 2;
      }
      if (!clear) continue;
      vlm::Detection<float> d;
      d.cls = fp.cls;
      d.x = static_cast<float>(fp.x);
      d.y = static_cast<float>(fp.y);
      d.has_distance = options.fields.distance;
      d.distance = options.fields.distance ? static_cast<float>(std::hypot(fp.x, fp.y)) : 0.0f;
      d.has_heading = options.fields.heading;
      d.heading = options.fields.heading ? static_cast<float>(yaw) : 0.0f;
      d.size_dims = options.fields.size_dims;
      if (d.size_dims >= 2) d.size[0] = static_cast<float>(fp.length), d.size[1] = static_cast<float>(fp.width);
      if (d.size_dims == 3) d.size[2] = static_cast<float>(fp.height);
      detail::round_detection(d, decimals);
      // Inserted in distance order (nearest first, as visible_detections lists them).
      const double key = std::hypot(double(d.x), double(d.y));
      std::size_t pos = r.num_detections;
      while (pos > 0 && std::hypot(double(r.detections[pos - 1].x), double(r.detections[pos - 1].y)) > key) --pos;
      for (std::size_t j = r.num_detections; j > pos; --j) r.detections[j] = r.detections[j - 1];
      r.detections[pos] = d;
      ++r.num_detections;
      out.false_positives = 1;
      break;
    }
  }

  // Advice: with probability advice_error_rate, the speed (half the time) or else the direction
  // is replaced by one of the other values, uniformly. The reason stays the truth's.
  rng.seek(kAdviceWords);
  r.advice = truth.advice;
  if (rng.uniform<double>() < options.advice_error_rate) {
    out.advice_wrong = true;
    if (rng.uniform<double>() < 0.5) {
      const std::uint32_t cur = static_cast<std::uint32_t>(r.advice.speed);
      std::uint32_t k = rng.next_u32() % static_cast<std::uint32_t>(vlm::num_speeds - 1);
      r.advice.speed = static_cast<vlm::Speed>(k >= cur ? k + 1 : k);
    } else {
      const std::uint32_t cur = static_cast<std::uint32_t>(r.advice.direction);
      std::uint32_t k = rng.next_u32() % static_cast<std::uint32_t>(vlm::num_directions - 1);
      r.advice.direction = static_cast<vlm::Direction>(k >= cur ? k + 1 : k);
    }
  }

  // The path: ground truth + the residual of ResidualModel (see its comment).
  rng.seek(kPathWords);
  const ResidualModel& m = options.residual;
  out.heavy = rng.uniform<double>() < m.heavy_fraction;
  const double keep = std::sqrt(1 - m.rho * m.rho);
  std::array<double, 2 * kFutureSteps> e{};
  for (int c = 0; c < 2; ++c) {
    const double scale = c == 0 ? 1.0 : m.lateral_scale;
    double u = 0;
    for (int i = 0; i < kFutureSteps; ++i) {
      const double z = detail::innovation(rng, out.heavy, m.heavy_dof);
      u = i == 0 ? z : m.rho * u + keep * z;
      e[static_cast<std::size_t>(2 * i + c)] = scale * residual_sigma(m, i) * u;
    }
  }
  r.num_waypoints = static_cast<std::size_t>(kFutureSteps);
  for (std::size_t i = 0; i < static_cast<std::size_t>(kFutureSteps); ++i) {
    r.path[i].x = detail::as_written(f.future[i].x + e[2 * i], decimals);
    r.path[i].y = detail::as_written(f.future[i].y + e[2 * i + 1], decimals);
    if (!std::isfinite(r.path[i].x) || !std::isfinite(r.path[i].y))
      return Status(Errc::not_finite, "simulate_answer: path waypoint ", i, " (", double(r.path[i].x), ", ",
                    double(r.path[i].y), ") is not finite as a float (frame.future[", i, "] + residual)");
    out.residual[2 * i] = double(r.path[i].x) - f.future[i].x;
    out.residual[2 * i + 1] = double(r.path[i].y) - f.future[i].y;
  }

  // The text.
  const Expected<std::size_t> size = vlm::render(r, text, options.render);
  if (!size) {
    if (size.status().code() == Errc::capacity_exceeded)
      return Status(Errc::capacity_exceeded, "simulate_answer: text holds ", text.size(),
                    " bytes, too few for the answer (", size.status().message(),
                    "; answer_text_capacity() always suffices)");
    return Status(size.status()).append(" (simulate_answer: rendering the answer)");
  }
  std::size_t n = *size;

  // The breakage: PhiloxStream(seed, 5) decides whether, which kind, and where.
  PhiloxStream brk(seed, kBreakageStream);
  if (brk.uniform<double>() < options.broken_rate) {
    out.broken = true;
    out.breakage = static_cast<Breakage>(1 + brk.next_u32() % kNumBreakages);
    VDT_TRY(detail::corrupt(out.breakage, brk, options.render.tagged, text.data(), n, text.size(), out.break_offset));
  }
  out.text_size = n;
  return {};
}

}  // namespace vdt::sim
