// vdt_evaluate_planner: trained planners (planner::Policy of models/sim_planner.hpp's five configs),
// the AD-MLP baseline, the VLM proposal and constant velocity on the held-out shards vdt_synth
// writes, under the ST-P3 or UniAD convention adapted to the sim as SIM.md is (examples/sim_eval.hpp),
// and the K-sample plan that picks the sample of least BEV occupancy cost (planner/occupancy_cost.hpp).
//
//   vdt_evaluate_planner --data /tmp/heldout --weights models/sim_planner.safetensors --convention stp3
//   vdt_evaluate_planner --data DIR --weights a.safetensors --name A --weights b.safetensors --mlp mlp.safetensors
//       --samples 8 --sigma-vlm models/sim_planner.sigma_vlm.safetensors --json
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <vdt/core/workspace.hpp>
#include <vdt/eval/box.hpp>
#include <vdt/eval/convention.hpp>
#include <vdt/eval/metrics.hpp>
#include <vdt/eval/occupancy.hpp>
#include <vdt/eval/report.hpp>
#include <vdt/io.hpp>
#include <vdt/nn/layers.hpp>
#include <vdt/nn/params.hpp>
#include <vdt/planner/noise_choice.hpp>
#include <vdt/planner/occupancy_cost.hpp>
#include <vdt/sim/scene.hpp>
#include <vdt/sim/shards.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"
#include "sim_eval.hpp"
#include "sim_planner.hpp"
#include "sim_planners.hpp"

namespace {

namespace ev = vdt::eval;
namespace sim = vdt::sim;
namespace planner = vdt::planner;
namespace models = vdt::models;
using vdt::Span;
using vdt::Status;

using vdt_examples::Progress;
using vdt_examples::StringSink;
using vdt_examples::planners::AdMlp;
using vdt_examples::planners::kP;
using vdt_examples::planners::kPath;
using vdt_examples::planners::kT;
using vdt_examples::planners::LoadedPlanner;
using vdt_examples::planners::Planner;
using vdt_examples::planners::read_file;
using vdt_examples::planners::Response;
using vdt_examples::planners::Safetensors;
using vdt_examples::planners::Scene;
using vdt_examples::planners::stem;

constexpr const char* kHelp =
    "usage: vdt_evaluate_planner --data DIR [--convention stp3|uniad] [--json] [--limit N] [--quiet]\n"
    "           [--weights FILE [--name NAME]]... [--mlp FILE]\n"
    "           [--samples K --sigma-vlm FILE [--residuals FILE] [--seed N]] [--no-baselines]\n"
    "           [--dump-paths FILE.npy] [--dump-samples FILE.npy]\n"
    "\n"
    "Evaluates planners open loop on a data set vdt_synth writes (DIR/dataset.json and its shards,\n"
    "docs/sim_shards.md; the BEV grid must be the coarse one, 8 x 50 x 50, as models/sim_planner.hpp's\n"
    "configs read): L2 (m) at 1, 2, 3 s and their average, and collision (%) at the same horizons,\n"
    "under eval::stp3() or eval::uniad() with path_origin rear_axle and the sim's ego box, as SIM.md.\n"
    "'collision' is the raster box check (obj_box_col, each reference's occupancy built from the\n"
    "shard's gt_boxes); the exact oriented-box check is the second table. Every sample counts: a\n"
    "broken answer (answer_ok 0) gives the VLM proposal and the planners the constant-velocity path\n"
    "as the proposal, and the planners a context of advice (keep, straight) and no detections.\n"
    "\n"
    "Methods, in this order:\n"
    "  VLM proposal       the answer's path, re-parsed from answer_text by vlm::parse (must agree with\n"
    "                     the shard's tensors)                    (not with --no-baselines)\n"
    "  Constant velocity  x_j = v t_j along the current heading, y = 0, v = ego_status speed\n"
    "                                                              (not with --no-baselines)\n"
    "  AD-MLP             --mlp FILE: the ego-status MLP (tensors ad_mlp.*, docs/planner.md)\n"
    "  each --weights     a trained planner: tensors policy.* and options.sigma_start, metadata\n"
    "                     vdt.planner.config (dispatched to SimPlannerConfig or one of its four\n"
    "                     ablations, NoTse, NoCaf, NoCap, NoBfc) and vdt.training; --name NAME after\n"
    "                     it names it (default: the file's stem)\n"
    "  NAME K=K (occupancy cost)  --samples K (1..16): the first --weights' plan_batch of K samples\n"
    "                     re-noised from --sigma-vlm's noise model (the documented rule, --residuals\n"
    "                     for the bootstrap; --seed N, default 0), the sample of least\n"
    "                     planner::OccupancyCost on the scene's BEV (off_road, vehicle, pedestrian,\n"
    "                     other_object weighted 1) chosen\n"
    "\n"
    "  --data DIR        the data set\n"
    "  --convention C    stp3 (default) or uniad\n"
    "  --limit N         the first N samples only\n"
    "  --json            one JSON object instead of the tables (docs/planner.md has its keys)\n"
    "  --dump-paths F    every method's path of every sample as float32 [methods, samples, 6, 2] .npy\n"
    "  --dump-samples F  with --samples: the K samples of every scene, float32 [samples, K, 6, 2] .npy\n"
    "  --quiet           no progress bar on standard error\n"
    "ms_per_scene is each method's own compute (parse, forward, plan) per scene, one thread.\n";

int fail(const Status& st) {
  std::fprintf(stderr, "vdt_evaluate_planner: %s\n", st.message());
  return vdt_examples::kFailed;
}


// ---- the data set --------------------------------------------------------------------------------

struct ShardEntry {
  std::string file;
  std::uint64_t samples = 0;
};

// dataset.json's "shards": [{"file": ..., "samples": n}, ...] (docs/sim_shards.md). The key
// "shards" also counts them under "counts"; the list is the one followed by '['.
Status read_dataset(const std::string& dir, std::vector<ShardEntry>& out) {
  const std::string path = dir + "/dataset.json";
  vdt::io::FileBuffer buf;
  VDT_TRY(read_file(path, "data set", buf));
  const std::string_view text(reinterpret_cast<const char*>(buf.data()), buf.size());
  const std::string where = "'" + vdt_examples::printable(path) + "'";
  std::size_t i = 0;
  for (std::size_t at = text.find("\"shards\""); ; at = text.find("\"shards\"", at + 1)) {
    if (at == std::string_view::npos) return Status(vdt::Errc::parse_error, where, ": no \"shards\" list");
    i = at + 8;
    if (vdt_examples::json_punct(text, i, ':') && vdt_examples::json_punct(text, i, '[')) break;
  }
  if (vdt_examples::json_punct(text, i, ']')) return Status(vdt::Errc::invalid_argument, where, ": the shard list is empty");
  do {
    if (!vdt_examples::json_punct(text, i, '{')) return Status(vdt::Errc::parse_error, where, ": a shard entry is not an object at byte ", i);
    ShardEntry e;
    bool have_file = false, have_samples = false;
    std::string key, value;
    bool ks = false, vs = false;
    do {
      if (!vdt_examples::json_value(text, i, key, ks) || !ks || !vdt_examples::json_punct(text, i, ':') ||
          !vdt_examples::json_value(text, i, value, vs)) {
        return Status(vdt::Errc::parse_error, where, ": a shard entry is not a flat object at byte ", i);
      }
      if (key == "file" && vs) e.file = value, have_file = true;
      if (key == "samples" && !vs) have_samples = vdt_examples::parse_u64(value.c_str(), e.samples);
    } while (vdt_examples::json_punct(text, i, ','));
    if (!vdt_examples::json_punct(text, i, '}') || !have_file || !have_samples || e.file.empty() ||
        e.file.find('/') != std::string::npos) {
      return Status(vdt::Errc::parse_error, where, ": shard entry ", out.size(),
                    " needs \"file\" (a name in the directory) and \"samples\" (a count)");
    }
    out.push_back(e);
  } while (vdt_examples::json_punct(text, i, ','));
  if (!vdt_examples::json_punct(text, i, ']')) return Status(vdt::Errc::parse_error, where, ": the shard list does not end at byte ", i);
  return {};
}

// The numbers of `key`: [a, b, c] in a JSON text (the shard's "grid" metadata's bev bounds).
bool json_triple(std::string_view text, std::string_view key, double (&out)[3]) {
  const std::string quoted = "\"" + std::string(key) + "\"";
  std::size_t i = text.find(quoted);
  if (i == std::string_view::npos) return false;
  i += quoted.size();
  if (!vdt_examples::json_punct(text, i, ':') || !vdt_examples::json_punct(text, i, '[')) return false;
  std::string v;
  bool is_string = false;
  for (int k = 0; k < 3; ++k) {
    if (k > 0 && !vdt_examples::json_punct(text, i, ',')) return false;
    if (!vdt_examples::json_value(text, i, v, is_string) || is_string || !vdt_examples::parse_real(v.c_str(), out[k])) return false;
  }
  return vdt_examples::json_punct(text, i, ']');
}

// One shard's tensors as plain arrays.
struct Shard {
  std::string name;
  std::size_t n = 0, channels = 0, nx = 0, ny = 0, text = 0, agents = 0;
  std::vector<std::int64_t> seed;
  std::vector<float> bev, gt_path, past_path, ego_status, proposal, gt_boxes;
  std::vector<std::uint8_t> gt_valid, past_valid, answer_ok, answer_text, gt_box_class, gt_box_valid;
  std::vector<std::int32_t> answer_len, det_count, advice_speed, advice_direction;
  planner::BevAxis x, y;
  std::vector<std::string> channel_names;
};

template <class T>
Status take(const sim::ShardView& v, sim::ShardTensor t, std::vector<T>& out) {
  const vdt::io::TensorInfo& info = *v[t];
  VDT_TRY(vdt_examples::check_buffer(info.numel(), std::string(sim::shard_tensor_name(t)).c_str()));
  out.resize(static_cast<std::size_t>(info.numel()));
  return info.copy_to(out.data(), info.numel());
}

Status read_shard_file(const std::string& dir, const ShardEntry& e, Shard& s) {
  Safetensors<32> f;
  VDT_TRY(f.open(dir + "/" + e.file, "shard", e.file));  // the --data directory is known; its file is named
  const std::string where = "shard '" + vdt_examples::printable(e.file) + "'";
  auto named = [&where](const Status& st) { return Status(st.code(), where, ": ", st.message()); };
  sim::ShardView v;
  if (Status st = sim::read_shard(f.st.file(), v); !st.is_ok()) return named(st);
  if (Status st = sim::check_shard_values(v); !st.is_ok()) return named(st);
  if (!v.has_bev()) return Status(vdt::Errc::invalid_argument, where, ": no 'bev' tensor (the planners read the BEV grid)");
  if (!v.has_answers()) return Status(vdt::Errc::invalid_argument, where, ": no answer tensors (the VLM's answers are the planners' context)");
  using C = models::SimPlannerConfig;
  if (v.dims.channels != C::bev_channels || v.dims.x != C::bev_nx || v.dims.y != C::bev_ny) {
    return Status(vdt::Errc::shape_mismatch, where, ": the BEV grid is (", v.dims.channels, ", ", v.dims.x, ", ", v.dims.y,
                  "), the compiled planners read (", C::bev_channels, ", ", C::bev_nx, ", ", C::bev_ny,
                  ") (vdt_synth --grid coarse)");
  }
  if (v.dims.samples != e.samples) {
    return Status(vdt::Errc::shape_mismatch, where, ": ", v.dims.samples, " samples, dataset.json says ", e.samples);
  }
  s = Shard{};
  s.name = e.file;
  s.n = v.dims.samples, s.channels = v.dims.channels, s.nx = v.dims.x, s.ny = v.dims.y, s.text = v.dims.text;
  s.agents = v.dims.agents;
  std::string grid, channels;
  if (!f.metadata("grid", grid)) return Status(vdt::Errc::parse_error, where, ": no metadata \"grid\"");
  double xb[3], yb[3];
  if (!json_triple(grid, "xbound", xb) || !json_triple(grid, "ybound", yb)) {
    return Status(vdt::Errc::parse_error, where, ": metadata \"grid\" has no \"bev\" xbound and ybound [lower, upper, step]");
  }
  s.x = {xb[0], xb[1], xb[2]}, s.y = {yb[0], yb[1], yb[2]};
  if (!f.metadata("channels", channels)) return Status(vdt::Errc::parse_error, where, ": no metadata \"channels\"");
  std::size_t i = 0;
  std::string name;
  bool is_string = false;
  if (!vdt_examples::json_punct(channels, i, '[')) return Status(vdt::Errc::parse_error, where, ": metadata \"channels\" is not a list");
  do {
    if (!vdt_examples::json_value(channels, i, name, is_string) || !is_string) {
      return Status(vdt::Errc::parse_error, where, ": metadata \"channels\" is not a list of names");
    }
    s.channel_names.push_back(name);
  } while (vdt_examples::json_punct(channels, i, ','));
  if (!vdt_examples::json_punct(channels, i, ']') || s.channel_names.size() != s.channels) {
    return Status(vdt::Errc::parse_error, where, ": metadata \"channels\" lists ", s.channel_names.size(),
                  " names for ", s.channels, " BEV channels");
  }
  using T = sim::ShardTensor;
  Status st;
  if (st.is_ok()) st = take(v, T::seed, s.seed);
  if (st.is_ok()) st = take(v, T::bev, s.bev);
  if (st.is_ok()) st = take(v, T::gt_path, s.gt_path);
  if (st.is_ok()) st = take(v, T::gt_valid, s.gt_valid);
  if (st.is_ok()) st = take(v, T::past_path, s.past_path);
  if (st.is_ok()) st = take(v, T::past_valid, s.past_valid);
  if (st.is_ok()) st = take(v, T::ego_status, s.ego_status);
  if (st.is_ok()) st = take(v, T::proposal, s.proposal);
  if (st.is_ok()) st = take(v, T::answer_ok, s.answer_ok);
  if (st.is_ok()) st = take(v, T::answer_text, s.answer_text);
  if (st.is_ok()) st = take(v, T::answer_len, s.answer_len);
  if (st.is_ok()) st = take(v, T::det_count, s.det_count);
  if (st.is_ok()) st = take(v, T::advice_speed, s.advice_speed);
  if (st.is_ok()) st = take(v, T::advice_direction, s.advice_direction);
  if (st.is_ok()) st = take(v, T::gt_boxes, s.gt_boxes);
  if (st.is_ok()) st = take(v, T::gt_box_class, s.gt_box_class);
  if (st.is_ok()) st = take(v, T::gt_box_valid, s.gt_box_valid);
  return st.is_ok() ? st : named(st);
}

// ---- methods and their metrics -------------------------------------------------------------------

enum class Kind { vlm, constant_velocity, ad_mlp, planner, planner_k };
const char* kind_name(Kind k) {
  switch (k) {
    case Kind::vlm: return "vlm";
    case Kind::constant_velocity: return "constant_velocity";
    case Kind::ad_mlp: return "ad_mlp";
    case Kind::planner: return "planner";
    case Kind::planner_k: return "planner_k";
  }
  return "?";
}

struct Method {
  std::string name, file, variant;  // file, variant empty: null
  Kind kind = Kind::vlm;
  Planner* planner = nullptr;       // planner, planner_k
  std::vector<ev::MetricAccumulator> acc;  // raster, exact
  double seconds = 0;               // its own compute
  double scene_sum = 0, scene_sq = 0;  // each counted scene's L2 averaged as the convention's Avg
  std::int64_t scenes = 0;
};

// The convention's Avg of one scene's L2: the mean over the three horizons of l2 at the horizon
// (at_t) or of the mean l2 up to it (mean_to_t), invalid steps adding 0 as in MetricAccumulator,
// so the mean of this over the counted scenes is the table's L2 Avg.
double scene_l2_avg(const ev::MetricConvention& c, const ev::SampleResult& r) {
  double sum = 0;
  for (std::size_t h = 0; h < 3; ++h) {
    const auto T = static_cast<std::size_t>(c.horizons[h]);
    if (c.l2 == ev::L2Mode::at_t) {
      sum += r.l2[T - 1];
    } else {
      double s = 0;
      for (std::size_t t = 0; t < T; ++t) s += r.l2[t];
      sum += s / static_cast<double>(T);
    }
  }
  return sum / 3;
}

struct Options {
  std::string data, convention = "stp3", mlp, sigma_vlm, residuals, dump, dump_samples;
  std::vector<std::string> weights, names;
  std::uint64_t limit = 0, seed = 0;
  int samples = 0;
  bool json = false, quiet = false, no_baselines = false;
};

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// ---- the run -------------------------------------------------------------------------------------

struct Report {
  const Options& o;
  const std::string& command;
  const ev::MetricConvention &raster, &exact;
  std::uint64_t samples;
  const std::vector<Method>& methods;
  const std::string& noise_line;
};

double stderr_of(const Method& m) {
  if (m.scenes < 2) return NAN;
  const double n = static_cast<double>(m.scenes), mean = m.scene_sum / n;
  const double var = std::max(0.0, (m.scene_sq - n * mean * mean) / (n - 1));
  return std::sqrt(var / n);
}
double ms_per_scene(const Method& m, std::uint64_t samples) {
  return samples > 0 ? 1e3 * m.seconds / static_cast<double>(samples) : NAN;
}

Status write_json(const Report& r, std::string& js) {
  StringSink sink{&js};
  auto str = [&js, &sink](std::string_view s) {
    js += '"';
    ev::detail::put_json_escaped(sink, s);
    js += '"';
  };
  auto num = [&sink](double v) { ev::detail::put_json_number(sink, v); };
  auto opt = [&](const std::string& s) {
    if (s.empty()) {
      js += "null";
    } else {
      str(s);
    }
  };
  char text[ev::kMaxDescription];
  const std::size_t len = ev::describe(r.raster, text, sizeof text);
  if (len >= sizeof text) return Status(vdt::Errc::capacity_exceeded, "the convention's description is too long");
  js += "{\"program\": \"vdt_evaluate_planner\", \"data\": ";
  str(r.o.data);
  js += ", \"samples\": " + std::to_string(r.samples) + ", \"convention\": ";
  str(r.o.convention);
  js += ", \"convention_text\": ";
  str(std::string_view(text, len));
  js += ", \"methods\": [";
  for (std::size_t k = 0; k < r.methods.size(); ++k) {
    const Method& m = r.methods[k];
    const ev::MetricTable ras = m.acc[0].table(), ex = m.acc[1].table();
    js += k ? ", {\"name\": " : "{\"name\": ";
    str(m.name);
    js += ", \"kind\": ";
    str(kind_name(m.kind));
    js += ", \"file\": ";
    opt(m.file);
    js += ", \"variant\": ";
    opt(m.variant);
    js += ", \"samples_counted\": " + std::to_string(ras.samples_counted) +
          ", \"gt_collision_steps_masked\": " + std::to_string(ras.gt_collisions_masked);
    auto horizons = [&](const char* key, const std::array<double, 3>& v, double avg, double scale) {
      js += std::string(", \"") + key + "\": {\"1s\": ";
      num(scale * v[0]);
      js += ", \"2s\": ";
      num(scale * v[1]);
      js += ", \"3s\": ";
      num(scale * v[2]);
      js += ", \"avg\": ";
      num(scale * avg);
      js += "}";
    };
    horizons("l2_m", ras.l2, ras.l2_avg, 1);
    horizons("collision_pct", ras.box_col, ras.box_col_avg, 100);
    horizons("collision_exact_pct", ex.box_col, ex.box_col_avg, 100);
    js += ", \"l2_avg_stderr_m\": ";
    num(stderr_of(m));
    js += ", \"ms_per_scene\": ";
    num(ms_per_scene(m, r.samples));
    js += "}";
  }
  js += "]}\n";
  return {};
}

std::string fixed(double v, int decimals) {
  if (!std::isfinite(v)) return "n/a";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

Status write_tables(const Report& r, std::string& md) {
  auto line = [&md](const std::string& s) { md += s + "\n"; };
  line("# vdt_evaluate_planner");
  line("");
  line("    " + r.command);
  line("");
  line(std::to_string(r.samples) + " samples of '" + vdt_examples::printable(r.o.data, 200) + "', convention " +
       r.o.convention + ". " + vdt_examples::kRearAxleText +
       " collision: the raster box check (obj_box_col) on each reference's occupancy built from the shard's "
       "gt_boxes (eval::reference_raster_rule); exact: the oriented ego box against the boxes.");
  if (!r.noise_line.empty()) {
    line("");
    line("K samples (--samples " + std::to_string(r.o.samples) + ", --seed " + std::to_string(r.o.seed) +
         "): re-noised from the noise model of '" + vdt_examples::printable(r.o.sigma_vlm, 200) + "', " + r.noise_line +
         "; the sample of least planner::OccupancyCost (off_road, vehicle, pedestrian, other_object under the ego box "
         "along the path, docs/planner.md) is the plan.");
  }
  for (std::size_t c = 0; c < 2; ++c) {
    line("");
    line(c == 0 ? "## Collision: raster box check" : "## Collision: exact oriented boxes");
    line("");
    std::vector<ev::MetricTable> tables;
    for (const Method& m : r.methods) tables.push_back(m.acc[c].table());
    std::vector<ev::ReportRow> rows;
    for (std::size_t k = 0; k < r.methods.size(); ++k) rows.push_back(ev::ReportRow{r.methods[k].name, tables[k], {}});
    ev::MarkdownOptions mo;
    mo.convention_block = c == 0;  // the exact table's convention differs only in the method
    VDT_TRY(ev::write_markdown(Span<const ev::ReportRow>(rows.data(), rows.size()), StringSink{&md}, mo));
    if (c == 1) line("Convention as in the raster table above, with method exact.");
  }
  line("");
  line("| Method | Kind | File | Samples counted | GT collision steps masked | L2 Avg std. error (m) | ms per scene |");
  line("|:--|:--|:--|--:|--:|--:|--:|");
  for (const Method& m : r.methods) {
    const ev::MetricTable t = m.acc[0].table();
    line("| " + m.name + " | " + kind_name(m.kind) + " | " + (m.file.empty() ? "-" : vdt_examples::printable(m.file, 200)) +
         " | " + std::to_string(t.samples_counted) + " | " + std::to_string(t.gt_collisions_masked) + " | " +
         fixed(stderr_of(m), 4) + " | " + fixed(ms_per_scene(m, r.samples), 3) + " |");
  }
  return {};
}

// The header of a float32 .npy of shape (a, b, 6, 2).
void write_npy(std::FILE* f, std::size_t a, std::size_t b) {
  vdt_examples::write_npy_header(f, "<f4", std::to_string(a) + ", " + std::to_string(b) + ", " + std::to_string(kT) + ", 2");
}

int run(const Options& o, const std::string& command) {
  const ev::MetricConvention base = o.convention == "uniad" ? ev::uniad() : ev::stp3();
  const ev::MetricConvention raster = vdt_examples::on_rear_axle(base, ev::CollisionMethod::raster);
  const ev::MetricConvention exact = vdt_examples::on_rear_axle(base, ev::CollisionMethod::exact);

  std::vector<ShardEntry> entries;
  if (Status s = read_dataset(o.data, entries); !s.is_ok()) return fail(s);
  std::uint64_t total = 0;
  for (const ShardEntry& e : entries) total += e.samples;
  if (o.limit > 0 && o.limit < total) total = o.limit;

  // The methods.
  std::vector<LoadedPlanner> planners(o.weights.size());
  for (std::size_t w = 0; w < o.weights.size(); ++w) {
    if (Status s = vdt_examples::planners::load_planner(o.weights[w], planners[w]); !s.is_ok()) return fail(s);
  }
  std::unique_ptr<Safetensors<16>> mlp_file;
  auto mlp = std::make_unique<AdMlp>();
  if (!o.mlp.empty()) {
    if (Status s = vdt_examples::planners::load_mlp(o.mlp, mlp_file, *mlp); !s.is_ok()) return fail(s);
  }
  planner::SigmaVlm sigma;
  std::unique_ptr<Safetensors<8>> sigma_a, sigma_b;
  std::string noise_line;  // the noise rule's decision, for the tables
  if (o.samples > 0) {
    if (Status s = vdt_examples::planners::read_sigma(o.sigma_vlm, o.residuals, sigma, sigma_a, sigma_b); !s.is_ok()) return fail(s);
    auto choice = planner::choose_noise(sigma);
    if (!choice.has_value()) return fail(choice.status());
    char line[400];
    choice->describe(line, sizeof line);
    noise_line = line;
    if (Status s = planners[0].planner->fit_noise(*choice, sigma, o.seed); !s.is_ok()) {
      return fail(Status(s.code(), "--sigma-vlm: ", s.message()));
    }
  }
  std::vector<Method> methods;
  auto add = [&](std::string name, Kind kind, std::string file, std::string variant, Planner* p) {
    Method m;
    m.name = std::move(name), m.kind = kind, m.file = std::move(file), m.variant = std::move(variant), m.planner = p;
    methods.push_back(std::move(m));
  };
  if (!o.no_baselines) {
    add("VLM proposal", Kind::vlm, "", "", nullptr);
    add("Constant velocity", Kind::constant_velocity, "", "", nullptr);
  }
  if (!o.mlp.empty()) add("AD-MLP", Kind::ad_mlp, o.mlp, "ad_mlp", nullptr);
  for (std::size_t w = 0; w < o.weights.size(); ++w) {
    const std::string name = !o.names[w].empty() ? o.names[w] : stem(o.weights[w]);
    add(name, Kind::planner, o.weights[w], planners[w].variant, planners[w].planner.get());
  }
  if (o.samples > 0) {  // of the first --weights, named after it
    const std::string first = !o.names[0].empty() ? o.names[0] : stem(o.weights[0]);
    add(first + " K=" + std::to_string(o.samples) + " (occupancy cost)", Kind::planner_k, o.weights[0],
        planners[0].variant, planners[0].planner.get());
  }
  for (Method& m : methods) {
    for (const ev::MetricConvention& c : {raster, exact}) {
      auto acc = ev::MetricAccumulator::create(c);
      if (!acc.has_value()) return fail(acc.status());
      m.acc.push_back(*acc);
    }
  }

  vdt_examples::Output dump;
  if (!o.dump.empty()) {
    if (Status s = dump.open(o.dump); !s.is_ok()) return fail(s);
    write_npy(dump.get(), methods.size(), static_cast<std::size_t>(total));
  }
  std::vector<float> dumped;  // [samples, methods, 6, 2], transposed at the end
  vdt_examples::Output dump_samples;  // [samples, K, 6, 2]: the K-sample method's samples
  if (!o.dump_samples.empty()) {
    if (Status s = dump_samples.open(o.dump_samples); !s.is_ok()) return fail(s);
    write_npy(dump_samples.get(), static_cast<std::size_t>(total), static_cast<std::size_t>(o.samples));
  }

  std::vector<std::uint8_t> raster_map(kT * static_cast<std::size_t>(raster.grid.cells()), 0);
  std::vector<ev::AgentBox<double>> boxes;
  auto response = std::make_unique<Response>();
  std::vector<float> weights;
  Shard shard;
  Progress progress("vdt_evaluate_planner", "scenes", total, o.quiet);
  std::uint64_t done = 0;
  for (std::size_t e = 0; e < entries.size() && done < total; ++e) {
    if (Status s = read_shard_file(o.data, entries[e], shard); !s.is_ok()) return fail(s);
    weights.assign(shard.channels, 0.0f);
    {
      std::vector<std::string_view> names(shard.channel_names.begin(), shard.channel_names.end());
      if (Status s = planner::default_channel_weights(Span<const std::string_view>(names.data(), names.size()), Span<float>(weights));
          !s.is_ok()) {
        return fail(s);
      }
    }
    const std::size_t cells = shard.channels * shard.nx * shard.ny, A = shard.agents;
    for (std::size_t i = 0; i < shard.n && done < total; ++i, ++done) {
      const std::string where = "shard '" + vdt_examples::printable(shard.name) + "' sample " + std::to_string(i) +
                                " (seed " + std::to_string(shard.seed[i]) + ")";
      auto named = [&where](const Status& st) { return Status(st.code(), where, ": ", st.message()); };
      float cv[kPath], proposal[kPath];
      vdt_examples::constant_velocity(static_cast<double>(shard.ego_status[3 * i]), Span<float>(cv, kPath));
      // The ground truth; a step without it (gt_valid 0: a converter's shard may hold NaN there)
      // is read as 0, which the metrics never use.
      const Span<const std::uint8_t> valid(shard.gt_valid.data() + i * kT, kT);
      double gd[kPath];
      for (std::size_t k = 0; k < kPath; ++k) gd[k] = valid[k / 2] ? static_cast<double>(shard.gt_path[i * kPath + k]) : 0.0;
      bool counted = raster.samples != ev::SampleFilter::fully_valid;  // as MetricAccumulator::add filters
      if (!counted) {
        counted = true;
        for (std::size_t t = 0; t < static_cast<std::size_t>(raster.steps); ++t) counted = counted && valid[t] != 0;
      }

      // The VLM answer, re-parsed from its text.
      const auto t0 = Clock::now();
      const std::string_view text(reinterpret_cast<const char*>(shard.answer_text.data() + i * shard.text),
                                  static_cast<std::size_t>(shard.answer_len[i]));
      vdt::vlm::ParseOptions po;
      po.waypoints = kT;
      const bool parsed = vdt::vlm::parse(text, *response, po).is_ok();
      const double parse_seconds = since(t0);
      if (parsed != (shard.answer_ok[i] != 0)) {
        return fail(named(Status(vdt::Errc::invalid_argument, "the answer text ", parsed ? "parses" : "does not parse",
                                 " but answer_ok is ", static_cast<int>(shard.answer_ok[i]))));
      }
      if (parsed) {
        bool same = response->num_detections == static_cast<std::size_t>(shard.det_count[i]) &&
                    static_cast<int>(response->advice.speed) == shard.advice_speed[i] &&
                    static_cast<int>(response->advice.direction) == shard.advice_direction[i];
        for (std::size_t j = 0; j < kT && same; ++j) {
          same = response->path[j].x == shard.proposal[i * kPath + 2 * j] &&
                 response->path[j].y == shard.proposal[i * kPath + 2 * j + 1];
        }
        if (!same) {
          return fail(named(Status(vdt::Errc::invalid_argument,
                                   "the answer text parses to another answer than the tensors hold (proposal, "
                                   "det_count or advice)")));
        }
        for (std::size_t j = 0; j < kT; ++j) proposal[2 * j] = response->path[j].x, proposal[2 * j + 1] = response->path[j].y;
      } else {  // a broken answer: the constant-velocity proposal, advice (keep, straight), no detections
        *response = Response{};
        response->num_waypoints = kT;
        for (std::size_t j = 0; j < kT; ++j) response->path[j] = {cv[2 * j], cv[2 * j + 1]};
        std::copy(cv, cv + kPath, proposal);
      }

      // The ground truth's boxes, rasterised by the convention's own rule.
      boxes.clear();
      for (std::size_t t = 0; t < kT; ++t) {
        for (std::size_t a = 0; a < A; ++a) {
          if (shard.gt_box_valid[(i * kT + t) * A + a] == 0 || shard.gt_box_class[i * A + a] == sim::kShardNoBoxClass) continue;
          const float* b = &shard.gt_boxes[((i * kT + t) * A + a) * sim::kShardBoxFields];
          boxes.push_back(ev::AgentBox<double>{static_cast<std::int32_t>(t), static_cast<ev::BoxClass>(shard.gt_box_class[i * A + a]),
                                               ev::OrientedBox<double>{b[0], b[1], b[2], b[3], b[4]}});
        }
      }
      const Span<const ev::AgentBox<double>> box_span(boxes.data(), boxes.size());
      const ev::OccupancyMap map{raster_map.data(), static_cast<std::int32_t>(kT), raster.grid.size};
      if (Status s = ev::rasterize(box_span, raster.classes, raster.grid, ev::reference_raster_rule(raster), map); !s.is_ok()) {
        return fail(named(s));
      }

      Scene scene;
      scene.bev = Span<const float>(shard.bev.data() + i * cells, cells);
      scene.response = response.get();
      scene.proposal = Span<const float>(proposal, kPath);
      scene.grid = planner::OccupancyCost<float>::Grid{scene.bev, shard.channels, shard.nx, shard.ny, shard.x, shard.y};

      for (Method& m : methods) {
        float path[kPath];
        const auto m0 = Clock::now();
        switch (m.kind) {
          case Kind::vlm:
            std::copy(proposal, proposal + kPath, path);
            m.seconds += parse_seconds;
            break;
          case Kind::constant_velocity:
            vdt_examples::constant_velocity(static_cast<double>(shard.ego_status[3 * i]), Span<float>(path, kPath));
            m.seconds += since(m0);
            break;
          case Kind::ad_mlp: {
            float in[AdMlp::kIn];
            for (std::size_t k = 0; k < 3; ++k) in[k] = shard.ego_status[3 * i + k];
            for (std::size_t p = 0; p < kP; ++p) {
              for (std::size_t k = 0; k < 3; ++k) in[3 + 3 * p + k] = shard.past_valid[i * kP + p] ? shard.past_path[(i * kP + p) * 3 + k] : 0.0f;
            }
            if (Status s = mlp->forward(in, Span<float>(path, kPath)); !s.is_ok()) return fail(named(Status(s.code(), "AD-MLP: ", s.message())));
            m.seconds += since(m0);
            break;
          }
          case Kind::planner:
            if (Status s = m.planner->plan(scene, Span<float>(path, kPath)); !s.is_ok()) {
              return fail(named(Status(s.code(), m.name, ": ", s.message())));
            }
            m.seconds += since(m0);
            break;
          case Kind::planner_k:
            if (Status s = m.planner->plan_k(scene, static_cast<std::size_t>(o.samples), Span<const float>(weights), Span<float>(path, kPath));
                !s.is_ok()) {
              return fail(named(Status(s.code(), m.name, ": ", s.message())));
            }
            m.seconds += since(m0);
            if (!o.dump_samples.empty()) {
              const Span<const float> k_paths = m.planner->samples();
              std::fwrite(k_paths.data(), sizeof(float), k_paths.size(), dump_samples.get());
            }
            break;
        }
        if (!o.dump.empty()) dumped.insert(dumped.end(), path, path + kPath);
        double pd[kPath];
        for (std::size_t k = 0; k < kPath; ++k) pd[k] = static_cast<double>(path[k]);
        for (std::size_t c = 0; c < 2; ++c) {
          ev::SampleView<double> view;
          view.pred = Span<const double>(pd, kPath);
          view.gt = Span<const double>(gd, kPath);
          view.valid = valid;
          if (c == 0) view.occupancy = map.view();
          if (c == 1) view.boxes = box_span;
          ev::SampleResult res;
          if (Status s = m.acc[c].evaluate(view, res); !s.is_ok()) return fail(named(Status(s.code(), m.name, ": ", s.message())));
          if (Status s = m.acc[c].add(res); !s.is_ok()) return fail(named(Status(s.code(), m.name, ": ", s.message())));
          if (c == 0 && counted) {
            const double v = scene_l2_avg(raster, res);
            m.scene_sum += v, m.scene_sq += v * v, ++m.scenes;
          }
        }
      }
      progress.update(done + 1);
    }
  }

  if (!o.dump.empty()) {  // [samples, methods, 12] -> [methods, samples, 12]
    const std::size_t M = methods.size(), N = static_cast<std::size_t>(total);
    std::vector<float> t(dumped.size());
    for (std::size_t i = 0; i < N; ++i) {
      for (std::size_t m = 0; m < M; ++m) {
        std::copy_n(dumped.data() + (i * M + m) * kPath, kPath, t.data() + (m * N + i) * kPath);
      }
    }
    std::fwrite(t.data(), sizeof(float), t.size(), dump.get());
    if (Status s = dump.close(); !s.is_ok()) return fail(s);
  }
  if (Status s = dump_samples.close(); !s.is_ok()) return fail(s);
  Report r{o, command, raster, exact, total, methods, noise_line};
  std::string text;
  if (Status s = o.json ? write_json(r, text) : write_tables(r, text); !s.is_ok()) return fail(s);
  std::fwrite(text.data(), 1, text.size(), stdout);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  std::vector<char*> rest;
  if (const int rc = vdt_examples::planners::take_weights("vdt_evaluate_planner", argc, argv, o.weights, o.names, rest);
      rc != vdt_examples::Cli::kGoOn) {
    return rc;
  }
  vdt_examples::Cli cli("vdt_evaluate_planner", kHelp);
  cli.text("--data", o.data);
  cli.choice("--convention", o.convention, "stp3|uniad");
  cli.flag("--json", o.json);
  cli.integer("--limit", o.limit, 1, UINT64_MAX);
  cli.flag("--quiet", o.quiet);
  cli.text("--mlp", o.mlp);
  cli.integer("--samples", o.samples, 1, models::SimPlannerConfig::max_batch);
  cli.text("--sigma-vlm", o.sigma_vlm);
  cli.text("--residuals", o.residuals);
  cli.integer("--seed", o.seed, 0, UINT64_MAX);
  cli.flag("--no-baselines", o.no_baselines);
  cli.text("--dump-paths", o.dump);
  cli.text("--dump-samples", o.dump_samples);
  if (const int rc = cli.parse(static_cast<int>(rest.size()), rest.data()); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!cli.given("--data")) return cli.fail("--data is required, as in", "--data /tmp/heldout");
  for (const char* flag : {"--data", "--mlp", "--sigma-vlm", "--residuals", "--dump-paths", "--dump-samples"}) {
    const std::string& v = std::strcmp(flag, "--data") == 0 ? o.data
                           : std::strcmp(flag, "--mlp") == 0 ? o.mlp
                           : std::strcmp(flag, "--sigma-vlm") == 0 ? o.sigma_vlm
                           : std::strcmp(flag, "--residuals") == 0 ? o.residuals
                           : std::strcmp(flag, "--dump-paths") == 0 ? o.dump
                                                                    : o.dump_samples;
    if (cli.given(flag) && v.empty()) return cli.fail("needs a path:", flag);
  }
  if (int rc = cli.only_with("--sigma-vlm|--residuals|--seed|--dump-samples", cli.given("--samples"), "with --samples");
      rc != vdt_examples::Cli::kGoOn) {
    return rc;
  }
  if (o.no_baselines && o.weights.empty() && o.mlp.empty()) {
    return cli.fail("nothing to evaluate: --no-baselines without --weights or --mlp:", "--no-baselines");
  }
  if (cli.given("--samples") && o.weights.empty()) return cli.fail("--samples plans with the first --weights; give one:", "--samples");
  if (cli.given("--samples") && !cli.given("--sigma-vlm")) {
    return cli.fail("--samples needs the noise model: --sigma-vlm FILE (vdt_ks_report --sigma-out), not given with", "--samples");
  }
  if (int rc = cli.only_with("--residuals", cli.given("--sigma-vlm"), "with --sigma-vlm"); rc != vdt_examples::Cli::kGoOn) return rc;
  std::string command = "vdt_evaluate_planner";
  for (int i = 1; i < argc; ++i) command += std::string(" ") + argv[i];
  return vdt_examples::finish("vdt_evaluate_planner", run(o, command));
}
