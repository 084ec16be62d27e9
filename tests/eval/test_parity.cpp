// eval parity: vdt::eval::MetricAccumulator under the presets uniad(), stp3(), vad() and
// bev_planner() against the references re-implemented by tools/gen_eval_reference.py (ST-P3
// stp3/metrics.py PlanningMetric driven as its evaluate.py, UniAD planning_metrics.py PlanningMetric,
// VAD metric_stp3.py PlanningMetric + VAD.py compute_planner_metric_stp3, BEV-Planner metric_stp3.py
// + naive_planner.py; torch 1.13 float32, skimage.draw.polygon), run by ctest as the fixture
// eval.generate_parity. Each reference saw the same float32 ego-frame inputs in its own frame
// (LiDAR (x_right, y_forward) = (-y, x) for the first three) and raster layout; this test feeds the
// ego-frame paths and the canonical raster. Checked: every sample's raw box, point and GT checks
// per step (also the samples a driver skips), the per-step collision counts after GT masking, the
// per-horizon counts of samples with a collision up to T (any_to_t), the sample counts, the L2
// sums and the reported table at 1, 2 and 3 s; float and double inputs give the same table.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/eval/convention.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/metrics.hpp"
#include "vdt/io.hpp"

namespace ev = vdt::eval;

namespace {

constexpr double u32 = 0x1p-24;  // float32 unit roundoff
const char* const kKinds[] = {"random", "boundary", "edge", "masked", "gt_collide", "turning"};

struct RefFile {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<64> st;

  static std::unique_ptr<RefFile> open(const std::string& preset) {
    auto r = std::make_unique<RefFile>();
    const std::string path = std::string(VDT_GENERATED_DIR) + "/eval_parity/" + preset + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: eval.generate_parity writes " << path);
    r->file = std::move(*f);
    const vdt::Status s = r->st.open(r->file.data(), r->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    return r;
  }
  template <class T>
  std::vector<T> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<T> v(static_cast<std::size_t>(t->numel()));
    const vdt::Status s = t->copy_to(v.data(), t->numel());
    REQUIRE_MESSAGE(s.is_ok(), name << ": " << s.message());
    return v;
  }
};

ev::MetricConvention preset_of(const std::string& name) {
  const auto c = ev::convention_by_name(name);
  REQUIRE(c.has_value());
  return *c;
}

struct Cases {
  std::size_t samples = 0;
  std::vector<float> pred, gt;
  std::vector<std::uint8_t> valid, raw_box, raw_point, raw_gt;
  std::vector<std::int32_t> kind, rects;
  std::vector<std::size_t> rect_begin;  // rects of sample s: [rect_begin[s], rect_begin[s + 1])
};

Cases load_cases(const RefFile& f) {
  Cases c;
  c.pred = f.get<float>("pred");
  c.gt = f.get<float>("gt");
  c.valid = f.get<std::uint8_t>("valid");
  c.kind = f.get<std::int32_t>("kind");
  c.rects = f.get<std::int32_t>("rects");  // (sample, t, i0, i1, j0, j1), sorted by sample
  c.raw_box = f.get<std::uint8_t>("raw_box");
  c.raw_point = f.get<std::uint8_t>("raw_point");
  c.raw_gt = f.get<std::uint8_t>("raw_gt");
  c.samples = c.kind.size();
  REQUIRE(c.pred.size() == c.samples * 12);
  REQUIRE(c.valid.size() == c.samples * 6);
  c.rect_begin.assign(c.samples + 1, 0);
  const std::size_t nr = c.rects.size() / 6;
  std::size_t r = 0;
  for (std::size_t s = 0; s <= c.samples; ++s) {
    while (r < nr && static_cast<std::size_t>(c.rects[6 * r]) < s) ++r;
    c.rect_begin[s] = r;
  }
  REQUIRE(c.rect_begin[c.samples] == nr);
  return c;
}

// The canonical occupancy of one sample: 1 on its rects, 0 elsewhere (set, then cleared).
void paint(const Cases& c, std::size_t s, std::int32_t n, std::vector<std::uint8_t>& occ, std::uint8_t v) {
  for (std::size_t r = c.rect_begin[s]; r < c.rect_begin[s + 1]; ++r) {
    const std::int32_t* q = &c.rects[6 * r];
    for (std::int32_t i = q[2]; i < q[3]; ++i) {
      for (std::int32_t j = q[4]; j < q[5]; ++j) {
        occ[(static_cast<std::size_t>(q[1]) * static_cast<std::size_t>(n) + static_cast<std::size_t>(i)) *
                static_cast<std::size_t>(n) +
            static_cast<std::size_t>(j)] = v;
      }
    }
  }
}

struct Run {
  ev::MetricTable table;
  std::size_t mismatches = 0, compared = 0;
  std::string first;  // the first mismatches, for the report
};

// Feeds every sample (as S) to a fresh accumulator; compares each sample's raw checks with the
// reference's own functions on the same sample (UniAD: valid steps only, its raster is 255 at the
// invalid ones so the reference's raw values there are its masking device, not a check).
template <class S>
Run run(const std::string& name, const Cases& c) {
  const ev::MetricConvention conv = preset_of(name);
  auto acc = ev::MetricAccumulator::create(conv);
  REQUIRE_MESSAGE(acc.has_value(), acc.status().message());
  const std::int32_t n = conv.grid.size;
  std::vector<std::uint8_t> occ(static_cast<std::size_t>(6) * static_cast<std::size_t>(n) * static_cast<std::size_t>(n), 0);
  Run out;
  std::ostringstream why;
  for (std::size_t s = 0; s < c.samples; ++s) {
    paint(c, s, n, occ, 1);
    std::array<S, 12> pred{}, gt{};
    for (std::size_t k = 0; k < 12; ++k) {
      pred[k] = static_cast<S>(c.pred[12 * s + k]);
      gt[k] = static_cast<S>(c.gt[12 * s + k]);
    }
    ev::SampleView<S> view;
    view.pred = vdt::Span<const S>(pred.data(), 12);
    view.gt = vdt::Span<const S>(gt.data(), 12);
    view.valid = vdt::Span<const std::uint8_t>(&c.valid[6 * s], 6);
    view.occupancy = ev::OccupancyView{occ.data(), 6, n};
    ev::SampleResult r;
    const vdt::Status st = acc->evaluate(view, r);
    REQUIRE_MESSAGE(st.is_ok(), st.message());
    for (std::size_t t = 0; t < 6; ++t) {
      if (name == "uniad" && c.valid[6 * s + t] == 0) continue;
      const std::size_t at = 6 * s + t;
      const std::uint8_t ours[3] = {r.box_col[t], r.point_col[t], r.gt_col[t]};
      const std::uint8_t theirs[3] = {c.raw_box[at], c.raw_point[at], c.raw_gt[at]};
      const char* what[3] = {"box", "point", "gt box"};
      for (int w = 0; w < 3; ++w) {
        ++out.compared;
        if ((ours[w] != 0) == (theirs[w] != 0)) continue;
        if (out.mismatches++ < 12) {
          const auto k = static_cast<std::size_t>(c.kind[s]);
          char line[256];
          std::snprintf(line, sizeof line,
                        "  sample %zu (%s) step %zu %s check: ours %d, reference %d; pred (%.9g, %.9g) gt (%.9g, %.9g)\n",
                        s, k < 6 ? kKinds[k] : "?", t, what[w], ours[w] != 0, theirs[w] != 0,
                        static_cast<double>(c.pred[12 * s + 2 * t]), static_cast<double>(c.pred[12 * s + 2 * t + 1]),
                        static_cast<double>(c.gt[12 * s + 2 * t]), static_cast<double>(c.gt[12 * s + 2 * t + 1]));
          why << line;
        }
      }
    }
    const vdt::Status added = acc->add(view);  // the path users take: evaluate + accumulate
    REQUIRE_MESSAGE(added.is_ok(), added.message());
    paint(c, s, n, occ, 0);
  }
  out.table = acc->table();
  out.first = why.str();
  return out;
}

void check_preset(const std::string& name) {
  const auto f = RefFile::open(name);
  const Cases c = load_cases(*f);
  const auto box_sum = f->get<std::int64_t>("box_sum"), point_sum = f->get<std::int64_t>("point_sum");
  const auto any_box = f->get<std::int64_t>("any_box"), any_point = f->get<std::int64_t>("any_point");
  const auto counts = f->get<std::int64_t>("counts"), gt_masked = f->get<std::int64_t>("gt_masked");
  const auto l2_sum = f->get<double>("l2_sum");
  const auto t_l2 = f->get<double>("table_l2"), t_box = f->get<double>("table_box"), t_point = f->get<double>("table_point");
  const auto u_l2 = f->get<double>("upstream_l2"), u_box = f->get<double>("upstream_box"),
             u_point = f->get<double>("upstream_point");
  std::array<std::size_t, 6> per_kind{};
  for (std::int32_t k : c.kind) ++per_kind[static_cast<std::size_t>(k)];
  MESSAGE(name << ": " << c.samples << " samples (random " << per_kind[0] << ", boundary " << per_kind[1]
               << ", edge " << per_kind[2] << ", masked " << per_kind[3] << ", gt_collide " << per_kind[4]
               << ", turning " << per_kind[5] << "), " << counts[1] << " counted");

  const Run rf = run<float>(name, c);
  INFO(name << " raw checks differing from the reference:\n" << rf.first);
  CHECK(rf.compared > 0);
  CHECK(rf.mismatches == 0);

  const ev::MetricTable& t = rf.table;
  CHECK(t.samples_seen == counts[0]);
  CHECK(t.samples_counted == counts[1]);
  CHECK(t.gt_collisions_masked == gt_masked[0]);
  CHECK(gt_masked[0] > 0);  // the masking is exercised
  const double n = static_cast<double>(counts[1]);
  for (std::size_t s = 0; s < 6; ++s) {
    INFO(name << " step " << s + 1);
    // Counts are integers: exact. The table holds count / n, both computed in double from the
    // same integers, so the division is the same correctly rounded one.
    CHECK(std::llround(t.box_col_step[s] * n) == box_sum[s]);
    CHECK(std::llround(t.point_col_step[s] * n) == point_sum[s]);
    CHECK(t.box_col_step[s] == static_cast<double>(box_sum[s]) / n);
    CHECK(t.point_col_step[s] == static_cast<double>(point_sum[s]) / n);
    // L2: both sides take the per-step distance in double over the same float32 coordinates (ours
    // hypot(dx, dy), the script sqrt(dx^2 + dy^2): the differences and squares of floats are exact
    // in double, so the two agree within an ulp) and sum the same n terms in double, ours in sample
    // order, the script in numpy's; the sums differ by reassociation and that ulp, at most
    // (n + 1) * 2^-53 relative (< 1e-12 for n < 4500).
    CHECK(std::fabs(t.l2_step[s] * n - l2_sum[s]) <= 1e-12 * l2_sum[s]);
  }
  double max_upstream_l2 = 0;  // |ours - upstream's own float32 L2|, reported
  for (std::size_t h = 0; h < 3; ++h) {
    INFO(name << " horizon " << h + 1 << " s");
    // The 1e-6 bound for L2, against an exact (double) evaluation of the upstream formula
    // (t_l2: the script's float64 re-evaluation of upstream's L2, not upstream's own float32
    // numbers; the double computations above agree to ~1e-13). What upstream itself prints, in
    // float32, is u_l2 below, checked at its float32 error bound, not at 1e-6.
    CHECK(std::fabs(t.l2[h] - t_l2[h]) <= 1e-6);
    // Collision rates from identical integer counts, evaluated in double in a different order
    // (ST-P3: mean over t of count_t / n; VAD: mean over samples of count / T; ours
    // sum / (n T)): a few roundings of values <= 1, so 1e-12 absolute.
    CHECK(std::fabs(t.box_col[h] - t_box[h]) <= 1e-12);
    CHECK(std::fabs(t.point_col[h] - t_point[h]) <= 1e-12);
    if (t.convention.collision == ev::CollisionMode::any_to_t) {
      CHECK(std::llround(t.box_col[h] * n) == any_box[h]);
      CHECK(std::llround(t.point_col[h] * n) == any_point[h]);
    }
    // The reference's own report, computed in float32 tensors (ST-P3/UniAD accumulate L2 over the
    // samples in float32; VAD/BEV-Planner take each sample's L2 mean and collision mean in float32,
    // then average in double): within the float32 error bound of a sum of n + 6 terms,
    // (n + 6) u |value|, plus one rounding of the rate.
    const double bound = (n + 6) * u32;
    max_upstream_l2 = std::max(max_upstream_l2, std::fabs(t.l2[h] - u_l2[h]));
    CHECK(std::fabs(t.l2[h] - u_l2[h]) <= bound * t.l2[h] + 1e-12);
    CHECK(std::fabs(t.box_col[h] - u_box[h]) <= bound * t.box_col[h] + 1e-12);
    CHECK(std::fabs(t.point_col[h] - u_point[h]) <= bound * t.point_col[h] + 1e-12);
  }
  MESSAGE(name << ": L2 " << t.l2[0] << " " << t.l2[1] << " " << t.l2[2] << ", box collision " << t.box_col[0]
               << " " << t.box_col[1] << " " << t.box_col[2] << " (reference " << t_box[0] << " " << t_box[1]
               << " " << t_box[2] << "), " << rf.compared << " raw checks compared; max |L2 - upstream's float32 L2| "
               << max_upstream_l2 << " m (float32 accumulation upstream; bound (n + 6) 2^-24 |L2|)");

  // Double inputs are rounded to float first (the references' trajectories are float32): the
  // same float32 values widened give the same table, bit for bit.
  const Run rd = run<double>(name, c);
  CHECK(rd.mismatches == 0);
  for (std::size_t s = 0; s < 6; ++s) {
    CHECK(rd.table.l2_step[s] == t.l2_step[s]);
    CHECK(rd.table.box_col_step[s] == t.box_col_step[s]);
    CHECK(rd.table.point_col_step[s] == t.point_col_step[s]);
  }
  for (std::size_t h = 0; h < 3; ++h) {
    CHECK(rd.table.l2[h] == t.l2[h]);
    CHECK(rd.table.box_col[h] == t.box_col[h]);
  }
}

}  // namespace

TEST_CASE("parity: uniad() against UniAD planning_metrics.py PlanningMetric") { check_preset("uniad"); }
TEST_CASE("parity: stp3() against ST-P3 metrics.py PlanningMetric (evaluate.py's horizons)") { check_preset("stp3"); }
TEST_CASE("parity: vad() against VAD metric_stp3.py + compute_planner_metric_stp3") { check_preset("vad"); }
TEST_CASE("parity: bev_planner() against BEV-Planner metric_stp3.py + naive_planner.py") {
  check_preset("bev_planner");
}
