// Shared by vdt_evaluate_planner and vdt_closed_loop: the planners of the synthetic benchmark
// behind one interface (planner::Policy of models/sim_planner.hpp's five configs, dispatched on a
// weights file's vdt.planner.config; its K-sample plan of least BEV occupancy cost), the AD-MLP
// ego-status baseline, and the safetensors files they are read from.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <vdt/core/workspace.hpp>
#include <vdt/io.hpp>
#include <vdt/nn/layers.hpp>
#include <vdt/nn/params.hpp>
#include <vdt/planner/noise_choice.hpp>
#include <vdt/planner/occupancy_cost.hpp>
#include <vdt/sim/scene.hpp>

#include "cli.hpp"
#include "planner_config.hpp"
#include "sim_planner.hpp"

namespace vdt_examples::planners {

namespace sim = vdt::sim;
namespace planner = vdt::planner;
namespace models = vdt::models;
using vdt::Span;
using vdt::Status;

inline constexpr std::size_t kT = static_cast<std::size_t>(sim::kFutureSteps), kP = static_cast<std::size_t>(sim::kPastSteps);
inline constexpr std::size_t kPath = 2 * kT;
using Response = vdt::vlm::Response<float, models::SimPlannerConfig::max_detections>;

// ---- files ---------------------------------------------------------------------------------------

inline Status read_file(const std::string& path, const char* what, vdt::io::FileBuffer& out, const std::string& shown = "") {
  auto f = vdt::io::FileBuffer::read(path.c_str());
  if (!f.has_value()) {
    return Status(f.status().code(), what, " '", printable(shown.empty() ? path : shown, 300), "': ",
                  f.status().message());
  }
  out = std::move(*f);
  return {};
}

// A safetensors file held open: the bytes and the parsed archive.
template <std::size_t N>
struct Safetensors {
  vdt::io::FileBuffer buffer;
  vdt::io::SafetensorsArchive<N> st;
  std::string path;

  // `shown` names the file in messages (default: the path).
  Status open(const std::string& p, const char* what, const std::string& shown = "") {
    path = p;
    const std::string name = shown.empty() ? p : shown;
    VDT_TRY(read_file(p, what, buffer, name));
    if (Status s = st.open(buffer.data(), buffer.size()); !s.is_ok()) {
      return Status(s.code(), what, " '", printable(name, 300), "': ", s.message());
    }
    return {};
  }
  // The metadata value of `key`, or false when absent.
  bool metadata(const char* key, std::string& out) const {
    std::vector<char> buf(st.file().metadata.size() + 1);
    if (!st.file().metadata_value(key, buf.data(), buf.size())) return false;
    out = buf.data();
    return true;
  }
};

// ---- the planners --------------------------------------------------------------------------------

// One scene as the planners take it.
struct Scene {
  Span<const float> bev;  // (C, X, Y)
  const Response* response = nullptr;
  Span<const float> proposal;  // kPath
  planner::OccupancyCost<float>::Grid grid;
};

class Planner {
 public:
  virtual ~Planner() = default;
  virtual const char* config_name() const = 0;
  virtual Status bind(const vdt::io::Archive& archive, double sigma_start) = 0;
  virtual Status plan(const Scene& scene, Span<float> out) = 0;
  // The K-sample plan: noise fitted once by fit_noise, the sample of least occupancy cost.
  virtual Status fit_noise(const planner::NoiseChoice& choice, const planner::SigmaVlm& sigma, std::uint64_t seed) = 0;
  virtual Status plan_k(const Scene& scene, std::size_t k, Span<const float> weights, Span<float> out) = 0;
  // The K samples of the last plan_k [k x 6 x 2].
  virtual Span<const float> samples() const = 0;
};

// The compiled config the metadata vdt.planner.config agrees with, as a planner. When none does,
// the error names the file's first disagreement with SimPlannerConfig (the ablations differ from it
// in one switch each; a Status holds 192 bytes, too few for five reasons).
// Defined in sim_planners.cpp, compiled once for the programs that share it: the five configs'
// policies are most of their compile time.
Status make_planner(const std::string& json, const std::string& file, std::unique_ptr<Planner>& out);

// ---- the AD-MLP baseline ---------------------------------------------------------------------------

// AD-MLP (ego status and history -> 6 waypoints): u = (in - in_mean) / in_std, v = fc2(gelu(fc1(u))),
// r = out_mean + out_std v (6 deltas, x and y interleaved), waypoint j = sum_{i <= j} r_i.
struct AdMlp {
  static constexpr std::size_t kIn = 3 + 3 * kP;
  vdt::nn::Mlp<float, kIn, 256, kPath> mlp;
  vdt::nn::ParamsOf<vdt::nn::Owned, float, kIn> in_mean, in_std;
  vdt::nn::ParamsOf<vdt::nn::Owned, float, kPath> out_mean, out_std;
  std::vector<float> scratch = std::vector<float>(decltype(mlp)::workspace_size(1));

  template <class F>
  Status visit_weights(F&& f) noexcept {
    VDT_TRY(mlp.visit_weights(f));
    VDT_TRY(f("in_mean", vdt::nn::slot_of(in_mean), vdt::nn::shape_of(kIn)));
    VDT_TRY(f("in_std", vdt::nn::slot_of(in_std), vdt::nn::shape_of(kIn)));
    VDT_TRY(f("out_mean", vdt::nn::slot_of(out_mean), vdt::nn::shape_of(kPath)));
    return f("out_std", vdt::nn::slot_of(out_std), vdt::nn::shape_of(kPath));
  }
  // in: ego_status (3) then past x, y, yaw oldest first (a past pose not valid is 0, 0, 0).
  Status forward(const float* in, Span<float> out) {
    float u[kIn], v[kPath];
    for (std::size_t i = 0; i < kIn; ++i) u[i] = (in[i] - in_mean[i]) / in_std[i];
    vdt::Workspace<float> ws{Span<float>(scratch)};
    VDT_TRY(mlp.forward(Span<const float>(u, kIn), 1, Span<float>(v, kPath), ws));
    float x = 0, y = 0;
    for (std::size_t j = 0; j < kT; ++j) {
      x += out_mean[2 * j] + out_std[2 * j] * v[2 * j];
      y += out_mean[2 * j + 1] + out_std[2 * j + 1] * v[2 * j + 1];
      out[2 * j] = x, out[2 * j + 1] = y;
    }
    return {};
  }
};

// The AD-MLP input of one keyframe: ego status (speed, accel, yaw rate) and the past poses
// (x, y, yaw oldest first; an invalid one 0, 0, 0), as the shards store them (sim::fill_ground_truth).
inline void ad_mlp_input(const sim::Frame& f, float (&in)[AdMlp::kIn]) {
  in[0] = static_cast<float>(f.speed), in[1] = static_cast<float>(f.accel), in[2] = static_cast<float>(f.yaw_rate);
  for (std::size_t p = 0; p < kP; ++p) {
    in[3 + 3 * p] = static_cast<float>(f.past[p].x);
    in[3 + 3 * p + 1] = static_cast<float>(f.past[p].y);
    in[3 + 3 * p + 2] = static_cast<float>(f.past[p].yaw);
  }
}

// ---- loading -------------------------------------------------------------------------------------

struct LoadedPlanner {
  std::unique_ptr<Safetensors<512>> file;
  std::unique_ptr<Planner> planner;
  std::string variant;
};

inline Status load_planner(const std::string& path, LoadedPlanner& out) {
  out.file = std::make_unique<Safetensors<512>>();
  VDT_TRY(out.file->open(path, "weights"));
  const std::string where = "weights '" + printable(path) + "'";
  std::string config, training;
  if (!out.file->metadata("vdt.planner.config", config)) {
    return Status(vdt::Errc::invalid_argument, where, ": no metadata vdt.planner.config (the trainer's PlannerConfig JSON)");
  }
  VDT_TRY(make_planner(config, path, out.planner));
  if (out.file->metadata("vdt.training", training)) {
    // "variant": "name" (a flat scan: the trainer's object has string and number values).
    const std::size_t at = training.find("\"variant\"");
    std::size_t i = at == std::string::npos ? training.size() : at + 9;
    std::string value;
    bool is_string = false;
    if (json_punct(training, i, ':') && json_value(training, i, value, is_string) && is_string) {
      out.variant = value;
    }
  }
  const vdt::io::TensorInfo* t = out.file->st.archive().find(models::kSigmaStartTensor);
  if (t == nullptr) return Status(vdt::Errc::invalid_argument, where, ": no tensor ", models::kSigmaStartTensor, " (F64 [1])");
  if (t->numel() != 1) return Status(vdt::Errc::shape_mismatch, where, ": tensor ", models::kSigmaStartTensor, " has ", t->numel(), " values, expected 1");
  double sigma_start = 0;
  if (Status s = t->copy_to(&sigma_start, 1); !s.is_ok()) return Status(s.code(), where, ": ", s.message());
  if (!std::isfinite(sigma_start) || !(sigma_start > 0)) {
    return Status(vdt::Errc::invalid_argument, where, ": ", models::kSigmaStartTensor, " is ", sigma_start, ", expected finite and > 0");
  }
  if (Status s = out.planner->bind(out.file->st.archive(), sigma_start); !s.is_ok()) {
    return Status(s.code(), where, " (", out.planner->config_name(), "): ", s.message());
  }
  return {};
}

inline Status load_mlp(const std::string& path, std::unique_ptr<Safetensors<16>>& file, AdMlp& mlp) {
  file = std::make_unique<Safetensors<16>>();
  VDT_TRY(file->open(path, "AD-MLP"));
  vdt::io::BindReport<> report;
  if (Status s = vdt::io::bind(mlp, file->st.archive(), "ad_mlp.", report); !s.is_ok()) {
    return Status(s.code(), "AD-MLP '", printable(path), "': ", s.message());
  }
  for (std::size_t i = 0; i < AdMlp::kIn; ++i) {
    if (!(mlp.in_std[i] > 0)) return Status(vdt::Errc::invalid_argument, "AD-MLP '", printable(path), "': ad_mlp.in_std[", i, "] is ", mlp.in_std[i], ", expected > 0");
  }
  return {};
}

// sigma_VLM from vdt_ks_report's --sigma-out file, with its --residuals-out file when `residuals`
// is not empty (the bootstrap's residual paths); a and b keep the files' bytes alive.
inline Status read_sigma(const std::string& sigma_vlm, const std::string& residuals, planner::SigmaVlm& sigma,
                         std::unique_ptr<Safetensors<8>>& a, std::unique_ptr<Safetensors<8>>& b) {
  a = std::make_unique<Safetensors<8>>();
  VDT_TRY(a->open(sigma_vlm, "sigma_VLM file"));
  if (residuals.empty()) return planner::read_sigma_vlm(a->st.file(), sigma);
  b = std::make_unique<Safetensors<8>>();
  VDT_TRY(b->open(residuals, "residuals file"));
  return planner::read_sigma_vlm(a->st.file(), b->st.file(), sigma);
}

// ---- the command line ------------------------------------------------------------------------------

// Takes the repeatable `--weights FILE [--name NAME]` pairs out of argv (each --name names the
// --weights before it); `rest` gets argv[0] and every other argument, for the strict Cli parser.
// Cli::kGoOn, or kUsage after printing why.
inline int take_weights(const char* program, int argc, char** argv, std::vector<std::string>& weights,
                        std::vector<std::string>& names, std::vector<char*>& rest) {
  rest.assign(1, argv[0]);
  for (int i = 1; i < argc; ++i) {
    const std::string_view a = argv[i];
    if (a == "--weights" || a == "--name") {
      if (i + 1 >= argc || std::strncmp(argv[i + 1], "--", 2) == 0) {
        std::fprintf(stderr, "%s: %s needs a value (see --help)\n", program, argv[i]);
        return kUsage;
      }
      const std::string v = argv[++i];
      if (v.empty()) {
        std::fprintf(stderr, "%s: %s needs a non-empty value (see --help)\n", program, argv[i - 1]);
        return kUsage;
      }
      if (a == "--weights") {
        weights.push_back(v);
        names.emplace_back();
      } else if (weights.empty() || !names.back().empty()) {
        std::fprintf(stderr, "%s: --name '%s' names the --weights before it; %s (see --help)\n", program,
                     printable(v).c_str(), weights.empty() ? "there is none" : "that one has a name already");
        return kUsage;
      } else {
        names.back() = v;
      }
      continue;
    }
    rest.push_back(argv[i]);
  }
  return Cli::kGoOn;
}

// The file's stem: "dir/name.ext" -> "name".
inline std::string stem(const std::string& path) {
  const std::size_t slash = path.find_last_of('/');
  std::string s = slash == std::string::npos ? path : path.substr(slash + 1);
  const std::size_t dot = s.rfind('.');
  return dot == std::string::npos || dot == 0 ? s : s.substr(0, dot);
}

}  // namespace vdt_examples::planners
