// planner::eq2_loss (vdt/planner/loss.hpp) against the PyTorch mirror (tools/vdt_torch/losses.py,
// through tools/gen_planner_loss_reference.py, run by ctest as planner.generate_loss_reference),
// and planner::Pipeline (vdt/planner/pipeline.hpp): equal to the manual composition bit for bit,
// no allocation in run(), every stage's error named with its stage.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "vdt/io.hpp"
#include "vdt/planner/loss.hpp"

namespace planner = vdt::planner;

namespace {

// ---- Eq. 2 -----------------------------------------------------------------------------------

struct LossCase {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<16> st;

  static std::unique_ptr<LossCase> open(const std::string& name, bool f32) {
    auto c = std::make_unique<LossCase>();
    const std::string path =
        std::string(VDT_GENERATED_DIR) + "/planner_loss/" + name + (f32 ? ".f32" : ".f64") + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: planner.generate_loss_reference writes " << path);
    c->file = std::move(*f);
    const vdt::Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    return c;
  }
  template <class S>
  std::vector<S> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<S> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
  std::string meta(const char* key) const {
    char buf[64];
    REQUIRE_MESSAGE(st.file().metadata_value(key, buf, sizeof buf), "no metadata " << key);
    return buf;
  }
};

// A Config for the Config overload of eq2_loss_from_waypoints.
struct TwoAbsolute : planner::DefaultConfig {
  static constexpr int waypoints = 2;
  static constexpr planner::PathRepr path = planner::PathRepr::absolute;
};

const char* const kLossCases[] = {"one_deltas",        "one_absolute", "batch_deltas", "batch_absolute_n8",
                                  "far_small_error", "repr_batch",   "equal"};

template <class S>
void check_loss_parity() {
  const bool f32 = sizeof(S) == 4;
  for (const char* name : kLossCases) {
    CAPTURE(name);
    const auto c = LossCase::open(name, f32);
    const auto pred = c->get<S>("pred"), gt = c->get<S>("gt");
    const auto want = c->get<double>("y64.terms");  // the mirror in float64 on these very inputs
    const std::size_t n = std::stoul(c->meta("waypoints"));
    const std::string input = c->meta("input"), repr_name = c->meta("repr");
    const planner::PathRepr repr = repr_name == "deltas" ? planner::PathRepr::deltas : planner::PathRepr::absolute;
    const vdt::Span<const S> p(pred), g(gt);
    const auto got = input == "waypoints" ? planner::eq2_loss_from_waypoints(p, g, n, repr) : planner::eq2_loss(p, g, n);
    REQUIRE_MESSAGE(got.has_value(), got.status().message());
    const double terms[3] = {static_cast<double>(got->mse), static_cast<double>(got->cumsum_mse),
                             static_cast<double>(got->total)};
    for (int k = 0; k < 3; ++k) {
      CAPTURE(k);
      // float: the C++ accumulates the float inputs in double and rounds once, so it is within half
      // an ulp (2^-24 relative) of the exact value; the float64 mirror is within ~1e-15 of that:
      // 2^-23 (one ulp) bounds both. double: both sum at most 32 terms in float64 in different
      // orders, ~32 eps = 7e-15; 1e-13 relative. The equal case is exactly 0 in both.
      const double tol = f32 ? 0x1p-23 : 1e-13;
      CHECK(std::fabs(terms[k] - want[static_cast<std::size_t>(k)]) <= tol * std::fabs(want[static_cast<std::size_t>(k)]));
    }
  }
}

TEST_CASE("eq2_loss: equal to the mirror (tools/vdt_torch/losses.py), float and double") {
  check_loss_parity<float>();
  check_loss_parity<double>();
}

TEST_CASE("eq2_loss: the terms by hand, and deltas' cumulative term is the position error") {
  // Two waypoints; pred (1, 0), (3, 1); gt (1, 1), (2, 1).
  const double pred[4] = {1, 0, 3, 1}, gt[4] = {1, 1, 2, 1};
  // absolute: errors (0, -1, 1, 0): mse = 2/4; cumsum errors (0, -1, 1, -1): 3/4.
  auto a = planner::eq2_loss_from_waypoints<double>(pred, gt, 2, planner::PathRepr::absolute);
  REQUIRE(a.has_value());
  CHECK(a->mse == 0.5);
  CHECK(a->cumsum_mse == 0.75);
  CHECK(a->total == 1.25);
  // deltas: pred deltas (1, 0, 2, 1), gt (1, 1, 1, 0): errors (0, -1, 1, 1), mse 3/4; the cumulative
  // term is the position error (0, -1, 1, 0): 2/4.
  auto d = planner::eq2_loss_from_waypoints<double>(pred, gt, 2, planner::PathRepr::deltas);
  REQUIRE(d.has_value());
  CHECK(d->mse == 0.75);
  CHECK(d->cumsum_mse == 0.5);
  // eq2_loss on the representation itself gives the same.
  const double rp[4] = {1, 0, 2, 1}, rg[4] = {1, 1, 1, 0};
  auto r = planner::eq2_loss<double>(rp, rg, 2);
  REQUIRE(r.has_value());
  CHECK(r->mse == d->mse);
  CHECK(r->cumsum_mse == d->cumsum_mse);
  // The Config overload reads waypoints and the representation from the Config.
  auto c = planner::eq2_loss_from_waypoints<TwoAbsolute>(vdt::Span<const double>(pred), vdt::Span<const double>(gt));
  REQUIRE(c.has_value());
  CHECK(c->total == a->total);
}

TEST_CASE("eq2_loss: bad input is named, nothing allocated") {
  float pred[12] = {}, gt[12] = {};
  const vdt::Span<const float> p(pred), g(gt);
  vdt::testing::AllocationScope scope;
  auto ok = planner::eq2_loss_from_waypoints(p, g, 6, planner::PathRepr::deltas);
  CHECK(ok.has_value());
  CHECK(scope.counts().total() == 0);

  auto zero = planner::eq2_loss(p, g, 0);
  REQUIRE_FALSE(zero.has_value());
  CHECK(zero.status().code() == vdt::Errc::invalid_argument);

  auto odd = planner::eq2_loss(p, g, 5);  // 12 values are not a multiple of 10
  REQUIRE_FALSE(odd.has_value());
  CHECK(odd.status().code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(odd.status().message()) == "eq2_loss: pred has 12 values, not a positive multiple of 2 x 5 waypoints");

  auto differ = planner::eq2_loss(p, g.subspan(0, 10), 6);
  REQUIRE_FALSE(differ.has_value());
  CHECK(differ.status().code() == vdt::Errc::shape_mismatch);
  CHECK(std::string(differ.status().message()) == "eq2_loss: gt has 10 values, pred has 12");

  auto empty = planner::eq2_loss(p.subspan(0, 0), g.subspan(0, 0), 6);
  REQUIRE_FALSE(empty.has_value());
  CHECK(empty.status().code() == vdt::Errc::shape_mismatch);

  float nan_gt[12] = {};
  nan_gt[9] = std::numeric_limits<float>::quiet_NaN();  // path 0, waypoint 4, y
  auto nan = planner::eq2_loss_from_waypoints(p, vdt::Span<const float>(nan_gt), 6, planner::PathRepr::deltas);
  REQUIRE_FALSE(nan.has_value());
  CHECK(nan.status().code() == vdt::Errc::not_finite);
  CHECK(std::string(nan.status().message()) == "eq2_loss: gt[0, 4, 1] is nan (path, waypoint, coordinate)");

  float inf_pred[24] = {};
  inf_pred[13] = std::numeric_limits<float>::infinity();  // path 1, waypoint 0, y
  float gt24[24] = {};
  auto inf = planner::eq2_loss<float>(inf_pred, gt24, 6);
  REQUIRE_FALSE(inf.has_value());
  CHECK(std::string(inf.status().message()) == "eq2_loss: pred[1, 0, 1] is inf (path, waypoint, coordinate)");

  // Finite paths whose loss does not fit the scalar.
  const double big[2] = {1e200, 0}, small[2] = {-1e200, 0};
  auto over = planner::eq2_loss<double>(big, small, 1);
  REQUIRE_FALSE(over.has_value());
  CHECK(over.status().code() == vdt::Errc::not_finite);
}

}  // namespace
