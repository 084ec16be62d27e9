// vdt_synth: the synthetic driving dataset as safetensors shards (docs/sim_shards.md). For every
// seed of a range: the scenario its mix picks, the world's episode stepped by the expert to the
// seed's sample keyframe, the cameras ray-cast and lift-splat into the BEV grid, the simulated VLM
// answer rendered to text and read back by vlm::parse (broken answers included), the future boxes
// and occupancy; shards of --shard-size samples plus dataset.json. The same arguments give the
// same bytes.
//
//   vdt_synth --seed-begin 0 --count 1000 --out data/train
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <chrono>
#include <cinttypes>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/core/workspace.hpp>
#include <vdt/eval/grid.hpp>
#include <vdt/sim/mix.hpp>
#include <vdt/sim/sensors.hpp>
#include <vdt/sim/shards.hpp>
#include <vdt/sim/vlm_answer.hpp>
#include <vdt/sim/world.hpp>
#include <vdt/vlm/parse.hpp>

#include "cli.hpp"
#include "sim_eval.hpp"

namespace {

namespace sim = vdt::sim;
namespace vlm = vdt::vlm;
using vdt::Errc;
using vdt::Span;
using vdt::Status;

// Bumped whenever the same arguments would give other bytes (dataset.json "generator_version").
constexpr int kGeneratorVersion = 1;
// The most memory one shard may take while it is gathered (ShardWriter::storage_bytes).
constexpr std::size_t kMaxShardBytes = std::size_t{1} << 30;
constexpr std::uint64_t kMaxSeed = (std::uint64_t{1} << 63) - 1;

constexpr const char* kHelp =
    "usage: vdt_synth --seed-begin S --count N --out DIR [--mix NAME] [--shard-size 256]\n"
    "                 [--bev-dtype f16|f32] [--grid lss|coarse] [--rig nuscenes|front] [--quiet]\n"
    "\n"
    "Generates the synthetic driving dataset for seeds S .. S+N-1: per seed, the scenario the mix\n"
    "picks, the world's episode driven by the expert to the seed's sample keyframe, the cameras\n"
    "ray-cast and lift-splat into the BEV grid, the simulated VLM answer rendered to text and read\n"
    "back by the library's parser (a broken answer is kept with answer_ok = 0 and NaN proposals),\n"
    "the ground-truth future path, boxes and occupancy. Writes DIR/shard_00000.safetensors, ...\n"
    "and DIR/dataset.json (layout: docs/sim_shards.md); the same arguments give the same bytes.\n"
    "Shards of an earlier run in DIR beyond the new ones are left alone: dataset.json lists the set.\n"
    "\n"
    "  --seed-begin S     the first seed; S+N-1 at most 2^63-1 (seeds are stored as I64)\n"
    "  --count N          samples, 1 .. 10000000\n"
    "  --out DIR          the output directory (created when missing)\n"
    "  --mix NAME         default (every scenario, weighted), all, straight, junction,\n"
    "                     lane_change, a scenario name, or NAME:W,NAME:W,... (docs/sim_world.md)\n"
    "  --shard-size K     samples per shard, 1 .. 65536 (default 256); a shard is gathered in\n"
    "                     memory, at most 1 GiB: 0.9 MB a sample at lss with f16, 1.5 MB with f32\n"
    "  --bev-dtype T      f16 (default) or f32 for the cached BEV grid\n"
    "  --grid G           lss (default): 200 x 200 cells of 0.5 m, 41 depth bins, 8 x 22 features;\n"
    "                     coarse: 50 x 50 cells of 2 m, 21 bins, 4 x 11 features (tests, quick looks)\n"
    "  --rig R            nuscenes (default): the 6-camera rig; front: CAM_FRONT alone\n"
    "  --quiet            no progress bar on standard error\n"
    "The summary (scenario counts, broken answers and their parse errors, scenes per second, the\n"
    "time per stage) goes to standard output.\n";

struct Options {
  std::uint64_t seed_begin = 0, count = 0;
  std::string mix = "default", out, bev_dtype = "f16", grid = "lss", rig = "nuscenes";
  int shard_size = 256;
  bool quiet = false;
};

vdt::bev::GridSpec grid_of(const std::string& name) {
  return name == "coarse" ? vdt_examples::coarse_grid() : vdt::bev::GridSpec{};  // else LSS's default
}

std::string grid_json(const vdt::bev::GridSpec& g, const vdt::eval::GridSpec& occ) {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "{\"min\": %.17g, \"resolution\": %.17g, \"size\": %d, \"bev\": {\"xbound\": [%.17g, %.17g, %.17g], "
                "\"ybound\": [%.17g, %.17g, %.17g], \"zbound\": [%.17g, %.17g, %.17g], \"dbound\": [%.17g, %.17g, "
                "%.17g], \"final_dim\": [%d, %d], \"downsample\": %d}}",
                occ.min, occ.resolution, static_cast<int>(occ.size), g.x.lower, g.x.upper, g.x.step, g.y.lower,
                g.y.upper, g.y.step, g.z.lower, g.z.upper, g.z.step, g.d.lower, g.d.upper, g.d.step, g.final_h,
                g.final_w, g.downsample);
  return buf;
}

// The BEV channel names, (nz * C) of them: "road", ... or "z0.road", ... with several z slices.
std::string channels_json(int nz) {
  std::string s = "[";
  for (int z = 0; z < nz; ++z) {
    for (int c = 0; c < sim::kBevChannels; ++c) {
      if (s.size() > 1) s += ", ";
      s += '"';
      if (nz > 1) s += "z" + std::to_string(z) + ".";
      s += sim::bev_channel_names[c];
      s += '"';
    }
  }
  return s + "]";
}

Status make_directory(const std::string& dir) {
  if (::mkdir(dir.c_str(), 0777) == 0 || errno == EEXIST) {
    struct stat st {};
    if (::stat(dir.c_str(), &st) == 0 && S_ISDIR(st.st_mode)) return {};
    return Status(Errc::io_error, "--out '", dir, "' is not a directory");
  }
  return Status(Errc::io_error, "cannot create '", dir, "': ", std::strerror(errno));
}

// What dataset.json says about one sample.
struct SampleRecord {
  std::uint64_t seed = 0;
  sim::Scenario scenario = sim::Scenario::cruise;
  std::int32_t keyframe = 0;
  std::size_t shard = 0, index = 0;
  bool answer_ok = false;
  sim::Breakage breakage = sim::Breakage::none;
  vlm::ParseErrc parse_error = vlm::ParseErrc::none;
};

struct Timing {
  double world = 0, sensors = 0, answer = 0, ground_truth = 0, write = 0;
};

// shards.hpp keeps its own copy of the sensors' vlm class -> eval::BoxClass mapping (to stay
// free of the camera headers): the two must agree on every class.
constexpr bool same_box_classes() {
  for (std::size_t c = 0; c < vlm::num_classes; ++c) {
    const auto cls = static_cast<vlm::ObjectClass>(c);
    if (sim::detail::shard_box_class(cls) != sim::box_class(cls)) return false;
  }
  return true;
}
static_assert(same_box_classes(), "shards.hpp's shard_box_class differs from sensors.hpp's box_class");

// vlm::ParseErrc's codes are 0 .. capacity_exceeded: the static_assert fails when a code is added
// after it (to_string names every code and returns "unknown" past the last), so the counts below
// can index by code without a mask.
constexpr std::size_t kNumParseErrcs = static_cast<std::size_t>(vlm::ParseErrc::capacity_exceeded) + 1;
static_assert(vlm::to_string(static_cast<vlm::ParseErrc>(kNumParseErrcs)) == "unknown",
              "vlm::ParseErrc has a code past capacity_exceeded: update kNumParseErrcs");

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

void progress(std::uint64_t done, std::uint64_t total, double elapsed) {
  constexpr int kWidth = 40;
  const int fill = static_cast<int>(static_cast<double>(kWidth) * static_cast<double>(done) / static_cast<double>(total));
  char bar[kWidth + 1];
  for (int i = 0; i < kWidth; ++i) bar[i] = i < fill ? '=' : i == fill ? '>' : ' ';
  bar[kWidth] = '\0';
  std::fprintf(stderr, "\rvdt_synth [%s] %" PRIu64 "/%" PRIu64 " %.1f scenes/s", bar, done, total,
               elapsed > 0 ? static_cast<double>(done) / elapsed : 0.0);
  if (done == total) std::fputc('\n', stderr);
}

class Generator {
 public:
  Generator(const Options& o, const sim::Mix& mix) : o_(o), mix_(mix) {}

  bool bar_open() const { return bar_open_; }  // a progress line without its newline

  Status run() {
    VDT_TRY(setup());
    const Clock::time_point t0 = Clock::now();
    Clock::time_point last_bar = t0;
    for (std::uint64_t k = 0; k < o_.count; ++k) {
      const std::uint64_t seed = o_.seed_begin + k;
      if (const Status s = one(seed); !s.is_ok()) {
        return Status(s.code(), "seed ", seed, " (", sim::scenario_names[static_cast<int>(current_)], "): ")
            .append(s.message());
      }
      if (writer_.full() || k + 1 == o_.count) VDT_TRY(flush());
      if (!o_.quiet && (k + 1 == o_.count || seconds_since(last_bar) > 0.1)) {
        progress(k + 1, o_.count, seconds_since(t0));
        bar_open_ = k + 1 < o_.count;
        last_bar = Clock::now();
      }
    }
    elapsed_ = seconds_since(t0);
    VDT_TRY(write_dataset_json());
    print_summary();
    return {};
  }

 private:
  Status setup() {
    VDT_TRY(make_directory(o_.out));
    grid_ = grid_of(o_.grid);
    sim::SensorOptions so;
    so.grid = grid_;
    if (o_.rig == "front") {
      rig_.push_back(sim::lss_front_camera(grid_));
    } else {
      const auto cams = sim::lss_rig(grid_);
      rig_.assign(cams.begin(), cams.end());
    }
    vdt::Expected<sim::Sensors> sensors = sim::Sensors::create(Span<const sim::Sensors::Camera>(rig_.data(), rig_.size()), so);
    if (!sensors.has_value()) return sensors.status();
    sensors_ = std::make_unique<sim::Sensors>(std::move(*sensors));
    // The VLM looks at nuScenes' CAM_FRONT image (1600 x 900), whatever the BEV rig.
    front_ = vdt::bev::front_camera<double>();
    bev_.resize(sensors_->bev_size());
    workspace_.resize(sensors_->workspace_size());
    text_.resize(sim::answer_text_capacity(answer_options_));
    occupancy_.resize(static_cast<std::size_t>(sim::kFutureSteps) * occ_grid_.cells());

    // Room for one shard; fewer samples than --shard-size need no more than themselves.
    dims_.samples = static_cast<std::size_t>(o_.shard_size) < o_.count ? static_cast<std::size_t>(o_.shard_size)
                                                                       : static_cast<std::size_t>(o_.count);
    dims_.channels = static_cast<std::size_t>(grid_.nz() * sim::kBevChannels);
    dims_.x = static_cast<std::size_t>(grid_.nx());
    dims_.y = static_cast<std::size_t>(grid_.ny());
    if (dims_.bev_cells() != bev_.size()) {
      return Status(Errc::shape_mismatch, "the sensors' BEV grid has ", bev_.size(), " cells, the shard expects ",
                    dims_.bev_cells());
    }
    dims_.bev_dtype = o_.bev_dtype == "f32" ? vdt::io::DType::f32 : vdt::io::DType::f16;
    dims_.text = text_.size();
    dims_.occupancy = static_cast<std::size_t>(occ_grid_.size);
    // A shard is gathered in memory before it is written: refuse a --shard-size that would not fit.
    const std::size_t bytes = sim::ShardWriter::storage_bytes(dims_);
    if (bytes > kMaxShardBytes) {
      return Status(Errc::capacity_exceeded, "--shard-size ", o_.shard_size, " needs ", bytes,
                    " bytes of shard storage at this grid and dtype, more than the limit of ", kMaxShardBytes,
                    " (1 GiB): use a smaller --shard-size");
    }
    storage_.resize(bytes);
    VDT_TRY(writer_.reset(dims_, Span<unsigned char>(storage_.data(), storage_.size())));
    world_ = std::make_unique<sim::World>();
    channels_ = channels_json(grid_.nz());
    grid_text_ = grid_json(grid_, occ_grid_);
    char gen[160];
    std::snprintf(gen, sizeof gen, "vdt_synth %d (seed-begin %" PRIu64 ", mix %s, rig %s)", kGeneratorVersion,
                  o_.seed_begin, o_.mix.c_str(), o_.rig.c_str());
    generator_ = gen;
    return {};
  }

  Status one(std::uint64_t seed) {
    SampleRecord rec;
    rec.seed = seed;
    current_ = rec.scenario = sim::pick(mix_, seed);
    Clock::time_point t = Clock::now();
    sim::WorldOptions wo;
    wo.scenario = rec.scenario;
    wo.seed = seed;
    VDT_TRY(sim::World::create(wo, *world_));
    rec.keyframe = sim::sample_keyframe(seed, wo.episode_keyframes);
    for (std::int32_t k = 0; k < rec.keyframe; ++k) VDT_TRY(world_->step_expert());
    const sim::Frame& frame = world_->frame();
    timing_.world += seconds_since(t);

    t = Clock::now();
    vdt::Workspace<float> ws(Span<float>(workspace_.data(), workspace_.size()));
    VDT_TRY(sensors_->bev(frame, Span<float>(bev_.data(), bev_.size()), ws));
    timing_.sensors += seconds_since(t);

    // The answer goes through the real text path: simulate, render, (maybe) break, parse back.
    t = Clock::now();
    VDT_TRY(sim::simulate_answer(frame, front_, answer_options_, seed, answer_, Span<char>(text_.data(), text_.size())));
    const std::string_view text(text_.data(), answer_.text_size);
    vlm::ParseOptions po;
    po.waypoints = static_cast<std::size_t>(sim::kFutureSteps);
    vlm::ParseError err;
    rec.answer_ok = vlm::parse(text, parsed_, po, &err).is_ok();
    rec.breakage = answer_.breakage;
    rec.parse_error = rec.answer_ok ? vlm::ParseErrc::none : err.code;
    if (rec.answer_ok == answer_.broken) ++unexpected_;  // the simulator and the parser disagree
    if (rec.answer_ok && !answer_.broken && !(parsed_ == answer_.response)) ++unexpected_;
    timing_.answer += seconds_since(t);

    t = Clock::now();
    VDT_TRY(sim::future_occupancy(frame, occ_grid_, vdt::eval::OccupancyClasses::vehicles_and_pedestrians,
                                  Span<std::uint8_t>(occupancy_.data(), occupancy_.size())));
    sample_ = sim::ShardSample{};
    sim::fill_ground_truth(frame, sample_);
    sample_.bev = Span<const float>(bev_.data(), bev_.size());
    sample_.answer_text = text;
    sample_.answer_ok = rec.answer_ok;
    sample_.answer = &parsed_;
    sample_.occupancy = Span<const std::uint8_t>(occupancy_.data(), occupancy_.size());
    rec.shard = shards_.size();
    rec.index = writer_.size();
    VDT_TRY(writer_.add(sample_));
    timing_.ground_truth += seconds_since(t);
    records_.push_back(rec);
    return {};
  }

  Status flush() {
    if (writer_.size() == 0) return {};
    const Clock::time_point t = Clock::now();
    char name[40];
    std::snprintf(name, sizeof name, "shard_%05zu.safetensors", shards_.size());
    const std::string path = o_.out + "/" + name;
    vdt_examples::Output out;
    VDT_TRY(out.open(path));
    const std::size_t samples = writer_.size();
    std::FILE* f = out.get();
    const sim::ShardMeta meta{channels_, grid_text_, generator_};
    if (const Status s = writer_.write([f](const void* p, std::size_t n) { return std::fwrite(p, 1, n, f) == n; }, meta);
        !s.is_ok()) {
      return Status(s.code(), "writing '", path, "': ").append(s.message());
    }
    VDT_TRY(out.close());
    shards_.push_back({name, samples});
    timing_.write += seconds_since(t);
    return {};
  }

  Status write_dataset_json() const {
    const std::string path = o_.out + "/dataset.json";
    vdt_examples::Output out;
    VDT_TRY(out.open(path));
    std::FILE* f = out.get();
    std::fprintf(f, "{\n \"format\": \"%s\",\n \"generator\": \"vdt_synth\",\n \"generator_version\": %d,\n",
                 std::string(sim::kShardFormat).c_str(), kGeneratorVersion);
    std::fprintf(f, " \"frame\": \"ego: x forward, y left, rear axle origin, yaw counter-clockwise from +x\",\n");
    std::fprintf(f, " \"seeds\": [%" PRIu64 ", %" PRIu64 "],\n \"mix\": ", o_.seed_begin, o_.seed_begin + o_.count);
    vdt_examples::write_json_string(f, o_.mix);
    std::fprintf(f, ",\n \"mix_weights\": {");
    for (std::size_t i = 0; i < sim::kNumScenarios; ++i) {
      std::fprintf(f, "%s\"%s\": %.17g", i ? ", " : "", sim::scenario_names[i], mix_.weight[i]);
    }
    std::fprintf(f, "},\n \"rig\": \"%s\",\n \"grid_name\": \"%s\",\n \"grid\": %s,\n \"channels\": %s,\n",
                 o_.rig.c_str(), o_.grid.c_str(), grid_text_.c_str(), channels_.c_str());
    std::fprintf(f, " \"bev_dtype\": \"%s\",\n \"shard_size\": %d,\n", o_.bev_dtype == "f32" ? "F32" : "F16",
                 o_.shard_size);
    const Counts cnt = tally();
    std::fprintf(f, " \"counts\": {\"samples\": %zu, \"shards\": %zu, \"broken_answers\": %zu, "
                 "\"simulator_parser_disagreements\": %zu,\n  \"scenarios\": {",
                 records_.size(), shards_.size(), cnt.broken, unexpected_);
    for (std::size_t i = 0; i < sim::kNumScenarios; ++i) std::fprintf(f, "%s\"%s\": %zu", i ? ", " : "", sim::scenario_names[i], cnt.per[i]);
    std::fprintf(f, "},\n  \"parse_errors\": {");
    bool first = true;
    for (std::size_t c = 1; c < cnt.errs.size(); ++c) {
      if (cnt.errs[c] == 0) continue;
      std::fprintf(f, "%s\"%s\": %zu", first ? "" : ", ",
                   std::string(vlm::to_string(static_cast<vlm::ParseErrc>(c))).c_str(), cnt.errs[c]);
      first = false;
    }
    std::fprintf(f, "}},\n \"shards\": [");
    for (std::size_t i = 0; i < shards_.size(); ++i) {
      std::fprintf(f, "%s\n  {\"file\": \"%s\", \"samples\": %zu}", i ? "," : "", shards_[i].file.c_str(), shards_[i].samples);
    }
    std::fprintf(f, "\n ],\n \"samples\": [");
    for (std::size_t i = 0; i < records_.size(); ++i) {
      const SampleRecord& r = records_[i];
      std::fprintf(f,
                   "%s\n  {\"seed\": %" PRIu64 ", \"scenario\": %d, \"scenario_name\": \"%s\", \"keyframe\": %d, "
                   "\"shard\": %zu, \"index\": %zu, \"answer_ok\": %s, \"breakage\": \"%s\", \"parse_error\": \"%s\"}",
                   i ? "," : "", r.seed, static_cast<int>(r.scenario), sim::scenario_names[static_cast<int>(r.scenario)],
                   static_cast<int>(r.keyframe), r.shard, r.index, r.answer_ok ? "true" : "false",
                   std::string(sim::name(r.breakage)).c_str(), std::string(vlm::to_string(r.parse_error)).c_str());
    }
    std::fprintf(f, "\n ]\n}\n");
    return out.close();
  }

  // The samples per scenario, the broken answers and their parse errors (dataset.json and the summary).
  struct Counts {
    std::array<std::size_t, sim::kNumScenarios> per{};
    std::array<std::size_t, kNumParseErrcs> errs{};
    std::size_t broken = 0;
  };
  Counts tally() const {
    Counts c;
    for (const SampleRecord& r : records_) {
      ++c.per[static_cast<std::size_t>(r.scenario)];
      if (!r.answer_ok) ++c.broken, ++c.errs[static_cast<std::size_t>(r.parse_error)];
    }
    return c;
  }

  void print_summary() const {
    const std::size_t n = records_.size();
    std::printf("vdt_synth: %zu scenes, seeds %" PRIu64 " .. %" PRIu64 ", mix %s, grid %s, rig %s -> %s (%zu shard%s)\n",
                n, o_.seed_begin, o_.seed_begin + o_.count - 1, o_.mix.c_str(), o_.grid.c_str(), o_.rig.c_str(),
                o_.out.c_str(), shards_.size(), shards_.size() == 1 ? "" : "s");
    const Counts cnt = tally();
    std::printf("scenarios:\n");
    for (std::size_t i = 0; i < sim::kNumScenarios; ++i) {
      if (cnt.per[i] == 0) continue;
      std::printf("  %-20s %8zu  %5.1f%%\n", sim::scenario_names[i], cnt.per[i], 100.0 * static_cast<double>(cnt.per[i]) / static_cast<double>(n));
    }
    std::printf("broken answers: %zu of %zu (%.1f%%)", cnt.broken, n, 100.0 * static_cast<double>(cnt.broken) / static_cast<double>(n));
    const char* sep = ": ";
    for (std::size_t c = 1; c < cnt.errs.size(); ++c) {
      if (cnt.errs[c] == 0) continue;
      std::printf("%s%s %zu", sep, std::string(vlm::to_string(static_cast<vlm::ParseErrc>(c))).c_str(), cnt.errs[c]);
      sep = ", ";
    }
    std::printf("\nsimulator/parser disagreements: %zu\n", unexpected_);
    std::printf("speed: %.1f scenes/s (%.3f s for %zu scenes, one thread); per scene: world %.2f ms, sensors %.2f ms, "
                "answer %.2f ms, ground truth %.2f ms, write %.2f ms\n",
                elapsed_ > 0 ? static_cast<double>(n) / elapsed_ : 0.0, elapsed_, n, 1e3 * timing_.world / static_cast<double>(n),
                1e3 * timing_.sensors / static_cast<double>(n), 1e3 * timing_.answer / static_cast<double>(n),
                1e3 * timing_.ground_truth / static_cast<double>(n), 1e3 * timing_.write / static_cast<double>(n));
  }

  struct ShardRecord {
    std::string file;
    std::size_t samples;
  };

  const Options& o_;
  const sim::Mix mix_;
  vdt::bev::GridSpec grid_{};
  vdt::eval::GridSpec occ_grid_{};  // eval's canonical raster: 200 x 200 cells of 0.5 m from -50 m
  std::vector<sim::Sensors::Camera> rig_;
  std::unique_ptr<sim::Sensors> sensors_;
  vdt::bev::Camera<double> front_{};
  sim::AnswerOptions answer_options_{};
  std::unique_ptr<sim::World> world_;
  std::vector<float> bev_, workspace_;
  std::vector<char> text_;
  std::vector<std::uint8_t> occupancy_;
  std::vector<unsigned char> storage_;
  sim::ShardDims dims_{};
  sim::ShardWriter writer_;
  sim::ShardSample sample_{};
  sim::SimulatedAnswer answer_{};
  sim::AnswerResponse parsed_{};
  sim::Scenario current_ = sim::Scenario::cruise;
  std::string channels_, grid_text_, generator_;
  std::vector<SampleRecord> records_;
  std::vector<ShardRecord> shards_;
  std::size_t unexpected_ = 0;
  Timing timing_{};
  double elapsed_ = 0;
  bool bar_open_ = false;
};

}  // namespace

int main(int argc, char** argv) {
  Options o;
  vdt_examples::Cli cli("vdt_synth", kHelp);
  cli.integer("--seed-begin", o.seed_begin, 0, kMaxSeed);
  cli.integer("--count", o.count, 1, 10000000);
  cli.text("--mix", o.mix);
  cli.text("--out", o.out);
  cli.integer("--shard-size", o.shard_size, 1, 65536);
  cli.choice("--bev-dtype", o.bev_dtype, "f16|f32");
  cli.choice("--grid", o.grid, "lss|coarse");
  cli.choice("--rig", o.rig, "nuscenes|front");
  cli.flag("--quiet", o.quiet);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (!cli.given("--seed-begin")) return cli.fail("missing", "--seed-begin");
  if (!cli.given("--count")) return cli.fail("missing", "--count");
  if (o.seed_begin > kMaxSeed - (o.count - 1)) {  // the seeds are stored as I64
    return cli.fail("--seed-begin + --count - 1 must be at most 2^63-1 (seeds are I64), not",
                    std::to_string(o.seed_begin) + " + " + std::to_string(o.count) + " - 1");
  }
  if (o.out.empty()) return cli.fail(cli.given("--out") ? "--out needs a path, not" : "missing", cli.given("--out") ? "" : "--out");
  // A bad --mix is a bad argument value: refused here (exit 2), before anything is written.
  const vdt::Expected<sim::Mix> mix = sim::mix_by_name(o.mix);
  if (!mix.has_value()) {
    std::fprintf(stderr, "vdt_synth: --mix: %s (see --help)\n", mix.status().message());
    return vdt_examples::kUsage;
  }
  Generator g(o, *mix);
  if (const Status s = g.run(); !s.is_ok()) {
    std::fprintf(stderr, "%svdt_synth: %s\n", g.bar_open() ? "\n" : "", s.message());
    return vdt_examples::finish("vdt_synth", vdt_examples::kFailed);
  }
  return vdt_examples::finish("vdt_synth", 0);
}
