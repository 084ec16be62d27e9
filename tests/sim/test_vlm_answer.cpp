// sim.vlm_answer: simulated VLM answers (sim/vlm_answer.hpp, docs/sim_vlm.md). Over hand-made
// frames (a test-local generator: straight, curving, speeding-up and braking egos with agents
// around them) the text of every unbroken answer parses back to `response` exactly and every
// broken one fails with the error its kind documents, at the documented byte; the rates of
// breakage, misses, false positives, wrong advice and heavy-tailed answers are near their
// settings; over the World's frames the same holds and the detections are its agents; the residual has the model's per-step std, lag-1 correlation and tails; same seed,
// same bytes; bad options are refused by name; nothing allocates.
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string_view>
#include <vector>

#include <doctest/doctest.h>

#include "alloc_counter.hpp"
#include "vdt/bev/camera.hpp"
#include "vdt/core/random.hpp"
#include "vdt/sim/vlm_answer.hpp"
#include "vdt/sim/world.hpp"
#include "vdt/vlm/parse.hpp"

using namespace vdt::sim;
using vdt::Errc;
using vdt::PhiloxStream;
using vdt::Span;
using vdt::Status;

namespace {

bool has(const Status& s, std::string_view text) { return std::string_view(s.message()).find(text) != std::string_view::npos; }

// A frame from `seed`: the ego at speed v in [1, 14] m/s with a constant yaw rate (straight,
// gentle or sharp curve) and acceleration (braking to a stop included), poses by 0.05 s Euler
// steps of the unicycle; 0..14 agents of several classes ahead, beside and behind the ego.
Frame make_frame(std::uint64_t seed) {
  PhiloxStream g(seed, 99);
  Frame f;
  f.seed = seed;
  const double v0 = 1 + 13 * g.uniform<double>();
  const double kind = g.uniform<double>();
  const double yaw_rate = kind < 0.4 ? 0.0 : (g.uniform<double>() - 0.5) * 0.6;  // rad/s
  const double accel = (g.uniform<double>() - 0.6) * 4;                              // -2.4 .. 1.6 m/s^2
  f.speed = v0, f.accel = accel, f.yaw_rate = yaw_rate;
  const auto integrate = [&](double t_end, Pose2& pose, double& speed) {
    const double dt = 0.05 * (t_end > 0 ? 1 : -1);
    double x = 0, y = 0, yaw = 0, v = v0;
    for (int k = 0; k < static_cast<int>(std::lround(t_end / dt)); ++k) {
      x += v * std::cos(yaw) * dt, y += v * std::sin(yaw) * dt, yaw += yaw_rate * dt;
      v = std::fmax(0.0, v + accel * dt);
    }
    pose = {x, y, yaw};
    speed = v;
  };
  for (int i = 0; i < kFutureSteps; ++i) {
    const auto k = static_cast<std::size_t>(i);
    integrate(0.5 * (i + 1), f.future[k], f.future_speed[k]);
    f.future_valid[k] = 1;
  }
  double unused = 0;
  for (int i = 0; i < kPastSteps; ++i) integrate(-0.5 * (kPastSteps - i), f.past[static_cast<std::size_t>(i)], unused);
  struct Kind {
    vdt::vlm::ObjectClass cls;
    double l, w, h;
  };
  constexpr Kind kinds[] = {{vdt::vlm::ObjectClass::car, 4.5, 1.9, 1.6},     {vdt::vlm::ObjectClass::car, 4.2, 1.8, 1.5},
                            {vdt::vlm::ObjectClass::truck, 8.0, 2.5, 3.2},   {vdt::vlm::ObjectClass::pedestrian, 0.6, 0.6, 1.7},
                            {vdt::vlm::ObjectClass::bicycle, 1.7, 0.6, 1.2}, {vdt::vlm::ObjectClass::traffic_cone, 0.4, 0.4, 0.9}};
  f.n_agents = g.next_u32() % 15;
  for (std::size_t i = 0; i < f.n_agents; ++i) {
    const Kind& k = kinds[g.next_u32() % 6];
    Agent& a = f.agents[i];
    a.id = static_cast<std::int32_t>(i);
    a.cls = k.cls;
    a.x = -20 + 80 * g.uniform<double>();
    a.y = -15 + 30 * g.uniform<double>();
    a.length = k.l, a.width = k.w, a.height = k.h, a.z = k.h / 2;
    a.yaw = (g.uniform<double>() - 0.5) * 6.2;
  }
  return f;
}

const vdt::bev::Camera<double>& front() {
  static const vdt::bev::Camera<double> cam = vdt::bev::front_camera<double>();
  return cam;
}

constexpr std::size_t kText = answer_text_capacity();
char g_text[kText];
char g_text2[kText];

struct Run {
  SimulatedAnswer a;
  Status s;
  std::string_view text() const { return {g_text, a.text_size}; }
};

// One answer into g_text.
Status simulate(const Frame& f, const AnswerOptions& o, std::uint64_t seed, SimulatedAnswer& a) {
  return simulate_answer(f, front(), o, seed, a, Span<char>(g_text, kText));
}

std::string_view describe(vdt::vlm::ParseErrc c) { return vdt::vlm::detail::describe(c); }

}  // namespace

TEST_CASE("sim.vlm_answer: every unbroken answer parses back exactly, every broken one gets its error") {
  for (const bool tagged : {false, true}) {
    for (const int decimals : {2, -1}) {
      CAPTURE(tagged);
      CAPTURE(decimals);
      AnswerOptions o;
      o.broken_rate = 0.25;  // many of every kind
      o.render.tagged = tagged;
      o.render.decimals = decimals;
      std::size_t broken = 0, parsed = 0, detections = 0;
      std::array<std::size_t, kNumBreakages + 1> kinds{};
      const std::size_t seeds = 300;
      for (std::uint64_t seed = 0; seed < seeds; ++seed) {
        CAPTURE(seed);
        static Frame f;
        f = make_frame(seed);
        static SimulatedAnswer a;
        REQUIRE(simulate(f, o, seed, a).is_ok());
        const std::string_view text(g_text, a.text_size);
        static AnswerResponse r;
        vdt::vlm::ParseError err;
        vdt::vlm::ParseOptions po;
        po.waypoints = kFutureSteps;
        const Status s = vdt::vlm::parse(text, r, po, &err);
        ++kinds[static_cast<std::size_t>(a.breakage)];
        CHECK(a.broken == (a.breakage != Breakage::none));
        if (!a.broken) {
          ++parsed;
          detections += a.response.num_detections;
          CHECK_MESSAGE(s.is_ok(), s.message(), " text: ", text);
          CHECK(r == a.response);
          const auto e = residual_of(r, f);
          REQUIRE(e.has_value());
          CHECK(std::memcmp(e->data(), a.residual.data(), sizeof a.residual) == 0);
          continue;
        }
        ++broken;
        CAPTURE(name(a.breakage));
        CAPTURE(text);
        REQUIRE_FALSE(s.is_ok());
        CHECK(err.code == expected_parse_error(a.breakage));
        CHECK(err.offset == a.break_offset);
        // The message names the problem and the byte.
        CHECK(has(s, describe(expected_parse_error(a.breakage))));
        char byte[32];
        std::snprintf(byte, sizeof byte, "(byte %zu)", a.break_offset);
        CHECK(has(s, byte));
        switch (a.breakage) {
          case Breakage::truncated_number: CHECK(a.break_offset == text.size()); break;
          case Breakage::nan_waypoint: CHECK(text.substr(a.break_offset, 3) == "NaN"); break;
          case Breakage::word_waypoint: CHECK(text.substr(a.break_offset, 7) == "\"ahead\""); break;
          case Breakage::missing_path:
            CHECK(text.find("path") == std::string_view::npos);
            CHECK(has(s, "path"));  // expected: key "path" / the tag
            break;
          case Breakage::unknown_advice: CHECK((has(s, "accelerate, decelerate") || has(s, "straight, left"))); break;
          case Breakage::unbalanced_bracket: CHECK(has(s, "']'")); break;
          case Breakage::refusal: CHECK(a.break_offset == text.size()); break;
          case Breakage::none: break;
        }
        CHECK(s.code() == (a.breakage == Breakage::nan_waypoint ? Errc::not_finite : Errc::parse_error));
      }
      // Binomial(300, 0.25): mean 75, sd 7.5; 5 sd = 37.5 either side.
      CHECK(broken >= 38);
      CHECK(broken <= 112);
      for (std::size_t k = 1; k <= kNumBreakages; ++k) CHECK_MESSAGE(kinds[k] > 0, name(static_cast<Breakage>(k)));
      CHECK(detections > parsed);  // the frames do show objects (about 3 per answer)
    }
  }
}

TEST_CASE("sim.vlm_answer: the same seed gives the same bytes, another seed other bytes; nothing allocates") {
  const Frame f = make_frame(7);
  AnswerOptions o;
  o.broken_rate = 0.5;
  static SimulatedAnswer a, b;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    REQUIRE(simulate_answer(f, front(), o, seed, a, Span<char>(g_text, kText)).is_ok());
    vdt::testing::AllocationCounts counts = vdt::testing::count_allocations([&] {
      REQUIRE(simulate_answer(f, front(), o, seed, b, Span<char>(g_text2, kText)).is_ok());
    });
    CHECK(counts.total() == 0);
    REQUIRE(a.text_size == b.text_size);
    CHECK(std::memcmp(g_text, g_text2, a.text_size) == 0);
    CHECK(std::memcmp(a.residual.data(), b.residual.data(), sizeof a.residual) == 0);
    CHECK(a.response == b.response);
    CHECK(a.breakage == b.breakage);
    REQUIRE(simulate_answer(f, front(), o, seed + 1000, b, Span<char>(g_text2, kText)).is_ok());
    CHECK(std::memcmp(a.residual.data(), b.residual.data(), sizeof a.residual) != 0);
    if (!(a.breakage == Breakage::refusal && b.breakage == Breakage::refusal))  // a refusal is one fixed sentence
      CHECK(std::string_view(g_text, a.text_size) != std::string_view(g_text2, b.text_size));
  }
  // The answer's content does not depend on broken_rate (the breakage has its own stream 5),
  // nor the path on the other rates (each perturbation reads its own part of stream 4).
  AnswerOptions clean = o;
  clean.broken_rate = 0;
  clean.miss_rate = 0.9;
  clean.advice_error_rate = 1;
  clean.false_positive_rate = 1;
  REQUIRE(simulate_answer(f, front(), o, 3, a, Span<char>(g_text, kText)).is_ok());
  REQUIRE(simulate_answer(f, front(), clean, 3, b, Span<char>(g_text2, kText)).is_ok());
  CHECK(std::memcmp(a.residual.data(), b.residual.data(), sizeof a.residual) == 0);
}

TEST_CASE("sim.vlm_answer: the residual has the model's per-step std, lag-1 correlation and tails") {
  const Frame f = make_frame(11);
  constexpr std::size_t N = 4000;
  constexpr double Nd = double(N);
  constexpr std::size_t D = 2 * static_cast<std::size_t>(kFutureSteps);
  static SimulatedAnswer a;
  // Sample moments of the residual over N answers (the same frame; seeds 0..N-1).
  struct Moments {
    std::array<double, D> mean{}, sd{};
    std::array<double, D - 2> lag1{};  // corr(e_i, e_{i+1}) per coordinate, i = 0..4
    double kurtosis = 0;               // pooled over every standardised e_i
    std::size_t tail0 = 0;             // step-0 values (x and y) beyond 3 sigma_0 of the model
    std::size_t heavy = 0;
  };
  const auto sigma = [](const ResidualModel& r, std::size_t k) {
    return residual_sigma(r, static_cast<int>(k / 2)) * (k % 2 == 0 ? 1.0 : r.lateral_scale);
  };
  const auto moments = [&](const AnswerOptions& o) {
    static std::vector<std::array<double, D>> e(N);
    Moments m;
    for (std::size_t s = 0; s < N; ++s) {
      REQUIRE(simulate(f, o, s, a).is_ok());
      e[s] = a.residual;
      m.heavy += a.heavy ? 1U : 0U;
    }
    for (std::size_t k = 0; k < D; ++k) {
      for (const auto& r : e) m.mean[k] += r[k] / Nd;
      double ss = 0;
      for (const auto& r : e) ss += (r[k] - m.mean[k]) * (r[k] - m.mean[k]);
      m.sd[k] = std::sqrt(ss / (Nd - 1));
    }
    for (std::size_t k = 0; k + 2 < D; ++k) {
      double c = 0;
      for (const auto& r : e) c += (r[k] - m.mean[k]) * (r[k + 2] - m.mean[k + 2]);
      m.lag1[k] = c / (Nd - 1) / (m.sd[k] * m.sd[k + 2]);
    }
    double m2 = 0, m4 = 0;
    for (const auto& r : e)
      for (std::size_t k = 0; k < D; ++k) {
        const double z = (r[k] - m.mean[k]) / m.sd[k];
        m2 += z * z, m4 += z * z * z * z;
      }
    const double count = Nd * double(D);
    m.kurtosis = m4 / count / ((m2 / count) * (m2 / count));
    for (const auto& r : e)
      for (std::size_t k = 0; k < 2; ++k) m.tail0 += std::fabs(r[k]) > 3 * sigma(o.residual, k) ? 1U : 0U;
    return m;
  };

  SUBCASE("Gaussian answers: std sigma_i, correlation rho, kurtosis 3") {
    AnswerOptions o;
    o.broken_rate = 0;
    o.render.decimals = -1;  // the float's own value: no 0.005 m rounding in the residual
    o.residual.heavy_fraction = 0;
    const Moments m = moments(o);
    CHECK(m.heavy == 0);
    for (std::size_t k = 0; k < D; ++k) {
      CAPTURE(k);
      // The sample std of N normal values has a relative standard error 1/sqrt(2N) = 1.1%;
      // 5% is 4.5 standard errors (float rounding of the path, ~1e-6 m, is far below).
      CHECK(m.sd[k] == doctest::Approx(sigma(o.residual, k)).epsilon(0.05));
      // The mean's standard error is sigma / sqrt(N); allow 5 of them.
      CHECK(std::fabs(m.mean[k]) < 5 * sigma(o.residual, k) / std::sqrt(Nd));
    }
    for (std::size_t k = 0; k + 2 < D; ++k) {
      CAPTURE(k);
      // A sample correlation's standard error is (1 - rho^2) / sqrt(N) = 0.008 at rho = 0.7; 0.04 is 5.
      CHECK(m.lag1[k] == doctest::Approx(o.residual.rho).epsilon(0.04 / 0.7));
    }
    // Normal kurtosis 3: over 300 replicates of this model (N = 4000, numpy) the pooled estimate
    // had a standard deviation of 0.028; 0.15 is over 5 of them.
    CHECK(std::fabs(m.kurtosis - 3) < 0.15);
    // P(|z| > 3) = 0.0027 for a normal: 21.6 of the 2N step-0 values, sd 4.6; at most 45 (5 sd).
    CHECK(m.tail0 <= 45);
    MESSAGE("gaussian kurtosis ", m.kurtosis, " lag1[0] ", m.lag1[0], " sd[11] ", m.sd[11], " tail0 ", m.tail0);
  }
  SUBCASE("every answer heavy: step 0 is Student-t(3) scaled to unit variance") {
    AnswerOptions o;
    o.broken_rate = 0;
    o.render.decimals = -1;
    o.residual.heavy_fraction = 1;
    const Moments m = moments(o);
    CHECK(m.heavy == N);
    // u_0 = z_0 is t3 / sqrt(3): P(|e_0| > 3 sigma_0) = P(|t3| > 3 sqrt(3)) = 0.01384 (the t3 cdf
    // 1/2 + (atan(3) + 0.3) / pi at 3 sqrt(3)), against 0.0027 for a normal: 110.7 of the 2N
    // values, sd 10.5; 5 sd either side.
    CHECK(m.tail0 >= 58);
    CHECK(m.tail0 <= 163);
    MESSAGE("all-heavy tail0 ", m.tail0, " kurtosis ", m.kurtosis);
  }
  SUBCASE("half the answers heavy: the kurtosis rises well above 3") {
    AnswerOptions o;
    o.broken_rate = 0;
    o.render.decimals = -1;
    o.residual.heavy_fraction = 0.5;
    const Moments m = moments(o);
    // Over 300 numpy replicates of this model the pooled kurtosis ranged 5.2 .. (median 12); the
    // Gaussian case stays within 3 +- 0.15.
    CHECK(m.kurtosis > 4.5);
    MESSAGE("half-heavy kurtosis ", m.kurtosis);
  }
  SUBCASE("the default heavy fraction: Student-t(3) answers raise the kurtosis, not the std") {
    AnswerOptions o;
    o.broken_rate = 0;
    o.render.decimals = -1;
    const Moments m = moments(o);
    // Binomial(4000, 0.1): sd 19; 5 sd = 95.
    CHECK(m.heavy >= 400 - 95);
    CHECK(m.heavy <= 400 + 95);
    // The t innovations are scaled to unit variance, so the std is still sigma_i; but the sample
    // variance of a heavy-tailed mixture converges slowly (t3 has no fourth moment), so 15%.
    for (std::size_t k = 0; k < D; ++k) CHECK(m.sd[k] == doctest::Approx(sigma(o.residual, k)).epsilon(0.15));
    MESSAGE("heavy kurtosis ", m.kurtosis, " heavy ", m.heavy);
  }
}

TEST_CASE("sim.vlm_answer: miss, false positive and advice error rates are near their settings") {
  AnswerOptions o;
  o.broken_rate = 0;
  o.miss_rate = 0.3;
  o.false_positive_rate = 0.2;
  o.advice_error_rate = 0.25;
  const std::size_t N = 2000;
  std::size_t visible = 0, misses = 0, fps = 0, wrong = 0, wrong_speed = 0;
  static SimulatedAnswer a;
  for (std::uint64_t seed = 0; seed < N; ++seed) {
    static Frame f;
    f = make_frame(seed);
    REQUIRE(simulate(f, o, seed, a).is_ok());
    const AnswerResponse& t = a.truth_response;
    const AnswerResponse& r = a.response;
    visible += t.num_detections;
    misses += a.misses;
    fps += a.false_positives;
    REQUIRE(r.num_detections == t.num_detections - a.misses + a.false_positives);
    // Every kept detection is one of the truth's (rounded to 2 decimals: within 0.005 m); the
    // false positive is the one that matches none, visible in the front camera and within range.
    std::size_t unmatched = 0;
    for (std::size_t i = 0; i < r.num_detections; ++i) {
      const auto& d = r.detections[i];
      bool match = false;
      for (std::size_t j = 0; j < t.num_detections && !match; ++j)
        match = t.detections[j].cls == d.cls && std::fabs(double(t.detections[j].x) - double(d.x)) <= 0.0051 &&
                std::fabs(double(t.detections[j].y) - double(d.y)) <= 0.0051;
      if (match) continue;
      ++unmatched;
      double h = 0;  // the invented box's height, from the header's table of kinds
      for (const auto& k : vdt::sim::detail::kFalsePositiveKinds) h = k.cls == d.cls ? k.height : h;
      REQUIRE(h > 0);
      const vdt::vlm::GtObject<double> box{d.cls, d.x, d.y, h / 2, d.size[0], d.size[1], h, d.heading};
      CHECK(vdt::vlm::is_visible(box, front(), o.visibility));
      CHECK(std::hypot(double(d.x), double(d.y)) <= o.visibility.max_range);
      CHECK(d.has_distance);
      CHECK(double(d.distance) == doctest::Approx(std::hypot(double(d.x), double(d.y))).epsilon(1e-3));
    }
    CHECK(unmatched == a.false_positives);
    for (std::size_t i = 1; i < r.num_detections; ++i)  // nearest first, as visible_detections
      CHECK(std::hypot(r.detections[i - 1].x, r.detections[i - 1].y) <=
            std::hypot(r.detections[i].x, r.detections[i].y) + 0.01f);
    const bool differs = r.advice.speed != t.advice.speed || r.advice.direction != t.advice.direction;
    CHECK(differs == a.advice_wrong);
    CHECK(!(r.advice.speed != t.advice.speed && r.advice.direction != t.advice.direction));  // one of the two
    wrong += a.advice_wrong ? 1U : 0U;
    wrong_speed += r.advice.speed != t.advice.speed ? 1U : 0U;
  }
  MESSAGE("visible ", visible, " misses ", misses, " fps ", fps, " wrong ", wrong);
  // Binomial bounds at 5 standard deviations: misses ~ Bin(visible, 0.3), false positives ~
  // Bin(N, 0.2) (minus the rare frames where 32 tries find no clear spot), wrong advice ~ Bin(N, 0.25).
  const auto near = [](std::size_t k, std::size_t n, double p) {
    const double sd = std::sqrt(double(n) * p * (1 - p));
    return std::fabs(double(k) - double(n) * p) <= 5 * sd;
  };
  REQUIRE(visible > 1000);
  CHECK(near(misses, visible, 0.3));
  CHECK(near(fps, N, 0.2));
  CHECK(near(wrong, N, 0.25));
  CHECK(near(wrong_speed, wrong, 0.5));  // half the errors change the speed
}

TEST_CASE("sim.vlm_answer: a zero-noise model gives the ground-truth path") {
  AnswerOptions o;
  o.residual.sigma0 = 0;
  o.residual.growth = 0;
  o.broken_rate = 0;
  static SimulatedAnswer a;
  for (std::uint64_t seed = 0; seed < 50; ++seed) {
    const Frame f = make_frame(seed);
    o.render.decimals = -1;
    REQUIRE(simulate(f, o, seed, a).is_ok());
    for (std::size_t i = 0; i < static_cast<std::size_t>(kFutureSteps); ++i) {
      CHECK(a.response.path[i] == a.truth_response.path[i]);  // the float of the truth, bit for bit
      // The residual is the float rounding of the truth: at most half an ulp of float.
      CHECK(std::fabs(a.residual[2 * i]) <= std::fabs(f.future[i].x) * 0x1p-24 + 1e-30);
      CHECK(std::fabs(a.residual[2 * i + 1]) <= std::fabs(f.future[i].y) * 0x1p-24 + 1e-30);
    }
    o.render.decimals = 2;
    REQUIRE(simulate(f, o, seed, a).is_ok());
    for (std::size_t i = 0; i < 2 * static_cast<std::size_t>(kFutureSteps); ++i)
      CHECK(std::fabs(a.residual[i]) <= 0.005 + 1e-5);  // 2 decimals round by at most 0.005 m (+ float rounding)
  }
}

TEST_CASE("sim.vlm_answer: bad options, frames and buffers are refused by name") {
  const Frame good = make_frame(3);
  static SimulatedAnswer a;
  const auto refused = [&](const AnswerOptions& o, std::string_view field) {
    const Status s = simulate(good, o, 1, a);
    CHECK_MESSAGE(!s.is_ok(), field);
    CHECK_MESSAGE(has(s, field), s.message());
    return s.code();
  };
  AnswerOptions o;
  o.residual.sigma0 = std::nan("");
  CHECK(refused(o, "residual.sigma0") == Errc::invalid_argument);
  o = {};
  o.residual.growth = -1;
  CHECK(refused(o, "residual.growth") == Errc::invalid_argument);
  o = {};
  o.residual.lateral_scale = INFINITY;
  CHECK(refused(o, "residual.lateral_scale") == Errc::invalid_argument);
  o = {};
  o.residual.rho = 1.5;
  CHECK(refused(o, "residual.rho") == Errc::invalid_argument);
  o = {};
  o.residual.heavy_fraction = 2;
  CHECK(refused(o, "residual.heavy_fraction") == Errc::invalid_argument);
  o = {};
  o.residual.heavy_dof = 2;
  CHECK(refused(o, "residual.heavy_dof") == Errc::invalid_argument);
  o = {};
  o.miss_rate = 1.5;
  CHECK(refused(o, "AnswerOptions.miss_rate = 1.5") == Errc::invalid_argument);
  o = {};
  o.false_positive_rate = -0.1;
  CHECK(refused(o, "false_positive_rate") == Errc::invalid_argument);
  o = {};
  o.advice_error_rate = std::nan("");
  CHECK(refused(o, "advice_error_rate") == Errc::invalid_argument);
  o = {};
  o.broken_rate = 1.01;
  CHECK(refused(o, "broken_rate") == Errc::invalid_argument);
  o = {};
  o.visibility.max_range = 0;
  CHECK(refused(o, "AnswerOptions.visibility") == Errc::invalid_argument);
  o = {};
  o.rules.horizon = -1;
  CHECK(refused(o, "AnswerOptions.rules") == Errc::invalid_argument);
  o = {};
  o.render.decimals = 18;
  CHECK(refused(o, "render.decimals") == Errc::invalid_argument);
  o = {};
  o.fields.size_dims = 1;
  CHECK(refused(o, "fields.size_dims") == Errc::invalid_argument);

  // The frame.
  static Frame f;
  f = good;
  f.future_valid[5] = 0;
  Status s = simulate(f, AnswerOptions{}, 1, a);
  CHECK(has(s, "frame.future_valid[5] = 0"));
  f = good;
  f.n_agents = 2;
  f.agents[1].length = 0;
  s = simulate(f, AnswerOptions{}, 1, a);
  CHECK(has(s, "object[1]"));
  f = good;
  f.future[2].x = std::nan("");
  s = simulate(f, AnswerOptions{}, 1, a);
  CHECK(has(s, "ego_future[2]"));
  f = good;
  f.n_agents = kMaxAgents + 1;
  CHECK(has(simulate(f, AnswerOptions{}, 1, a), "frame.n_agents"));

  // The buffer: too small for the text, and too small for a corruption that grows it.
  AnswerOptions clean;
  clean.broken_rate = 0;
  s = simulate_answer(good, front(), clean, 1, a, Span<char>(g_text, 100));
  CHECK(s.code() == Errc::capacity_exceeded);
  CHECK(has(s, "text holds 100 bytes"));
  AnswerOptions always = clean;
  always.broken_rate = 1;
  bool grew = false;
  for (std::uint64_t seed = 0; seed < 200 && !grew; ++seed) {
    REQUIRE(simulate(good, clean, seed, a).is_ok());
    const std::size_t exact = a.text_size;
    REQUIRE(simulate(good, always, seed, a).is_ok());
    if (a.breakage != Breakage::word_waypoint) continue;
    grew = true;
    s = simulate_answer(good, front(), always, seed, a, Span<char>(g_text, exact));
    CHECK(s.code() == Errc::capacity_exceeded);
    CHECK(has(s, "the broken answer needs"));
  }
  CHECK(grew);

  // residual_of refuses a path of another length.
  AnswerResponse r;
  r.num_waypoints = 5;
  CHECK(residual_of(r, good).status().code() == Errc::out_of_range);
}

TEST_CASE("sim.vlm_answer: over World episodes of every scenario, answers parse back and detect its agents") {
  static World w;
  AnswerOptions o;
  o.broken_rate = 0.1;
  static SimulatedAnswer a;
  static AnswerResponse r;
  std::size_t frames = 0, broken = 0, detections = 0;
  for (std::size_t sc = 0; sc < kNumScenarios; ++sc) {
    for (std::uint64_t seed : {5u, 6u}) {
      WorldOptions wo;
      wo.scenario = static_cast<Scenario>(sc);
      wo.seed = seed;
      REQUIRE(World::create(wo, w).is_ok());
      while (!w.done()) {  // done: the future runs past the episode (future_valid has zeros)
        const Frame& f = w.frame();
        CAPTURE(sc);
        CAPTURE(f.keyframe);
        const std::uint64_t answer_seed = (sc * 100 + seed) * 1000 + static_cast<std::uint64_t>(f.keyframe);  // distinct per frame
        REQUIRE(simulate(f, o, answer_seed, a).is_ok());
        ++frames;
        vdt::vlm::ParseError err;
        const Status s = vdt::vlm::parse(std::string_view(g_text, a.text_size), r, {}, &err);
        if (a.broken) {
          ++broken;
          CHECK(err.code == expected_parse_error(a.breakage));
          CHECK(err.offset == a.break_offset);
        } else {
          CHECK(s.is_ok());
          CHECK(r == a.response);
        }
        // Every ground-truth detection is one of the frame's agents, as the world placed it.
        for (std::size_t i = 0; i < a.truth_response.num_detections; ++i) {
          const auto& d = a.truth_response.detections[i];
          bool found = false;
          for (std::size_t k = 0; k < f.n_agents && !found; ++k)
            found = f.agents[k].cls == d.cls && float(f.agents[k].x) == d.x && float(f.agents[k].y) == d.y;
          CHECK(found);
        }
        detections += a.truth_response.num_detections;
        REQUIRE(w.step_expert().is_ok());
      }
      CHECK(has(simulate(w.frame(), o, 0, a), "frame.future_valid["));  // the last frames: no full future
    }
  }
  MESSAGE("world frames ", frames, " broken ", broken, " detections ", detections);
  CHECK(detections > 0);
  // Binomial(frames, 0.1) within 5 sd.
  const double sd = std::sqrt(double(frames) * 0.1 * 0.9);
  CHECK(std::fabs(double(broken) - 0.1 * double(frames)) <= 5 * sd);
}
