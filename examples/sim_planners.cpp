// The policies of models/sim_planner.hpp's five configs behind sim_planners.hpp's Planner interface,
// compiled once and linked into vdt_evaluate_planner and vdt_closed_loop (each used to instantiate
// all five in its own translation unit).
#include "sim_planners.hpp"

#include <vdt/planner/policy.hpp>

namespace vdt_examples::planners {

namespace {

template <class Config>
class PlannerOf final : public Planner {
 public:
  using Policy = planner::Policy<Config>;
  static_assert(std::is_same_v<typename Policy::Response, Response>, "the configs share one Response type");
  static_assert(Policy::sample_size == kPath, "six waypoints");

  explicit PlannerOf(const char* name) : name_(name) {}
  const char* config_name() const override { return name_; }

  Status bind(const vdt::io::Archive& archive, double sigma_start) override {
    vdt::io::BindReport<> report;
    VDT_TRY(vdt::io::bind(*policy_, archive, models::kPolicyPrefix, report));
    planner::PolicyOptions options;
    options.sigma_start = sigma_start;
    VDT_TRY(policy_->prepare(options));
    scratch_.assign(Policy::workspace_size(Config::max_batch), 0.0f);
    return {};
  }
  Status plan(const Scene& scene, Span<float> out) override {
    vdt::Workspace<float> ws{Span<float>(scratch_)};
    return policy_->plan(inputs(scene), typename Policy::Plan{out}, ws);
  }
  Status fit_noise(const planner::NoiseChoice& choice, const planner::SigmaVlm& sigma, std::uint64_t seed) override {
    noise_ = std::make_unique<planner::PolicyNoise<float, kPath>>(seed);
    residuals_.assign(sigma.residuals.size(), 0.0);
    return noise_->fit(choice, sigma, Config::path, Span<const float>(policy_->path_std.data(), 2), Span<double>(residuals_));
  }
  Span<const float> samples() const override { return Span<const float>(batch_.data(), batch_k_ * kPath); }
  Status plan_k(const Scene& scene, std::size_t k, Span<const float> weights, Span<float> out) override {
    // The sim's ego box on its rear-axle waypoints, as the evaluation's (sim_eval.hpp).
    const planner::EgoBox ego{sim::kEgoLength, sim::kEgoWidth, sim::kEgoCenterX};
    auto cost = planner::OccupancyCost<float>::create(scene.grid, weights, ego);
    if (!cost.has_value()) return cost.status();
    if (batch_.size() < k * kPath) batch_.assign(k * kPath, 0.0f);
    batch_k_ = k;
    vdt::Workspace<float> ws{Span<float>(scratch_)};
    std::size_t best = 0;
    return policy_->plan_batch(inputs(scene), k, *noise_, Span<float>(batch_.data(), k * kPath), typename Policy::Plan{out}, ws, *cost, &best);
  }

 private:
  typename Policy::Inputs inputs(const Scene& s) const {
    typename Policy::Inputs in;
    in.bev_grid = s.bev;
    in.response = s.response;
    in.proposal = s.proposal;
    return in;
  }
  const char* name_;
  std::unique_ptr<Policy> policy_ = std::make_unique<Policy>();
  std::vector<float> scratch_, batch_;
  std::size_t batch_k_ = 0;
  std::vector<double> residuals_;
  std::unique_ptr<planner::PolicyNoise<float, kPath>> noise_;
};

}  // namespace

// The compiled config the metadata vdt.planner.config agrees with, as a planner. When none does,
// the error names the file's first disagreement with SimPlannerConfig (the ablations differ from it
// in one switch each; a Status holds 192 bytes, too few for five reasons).
Status make_planner(const std::string& json, const std::string& file, std::unique_ptr<Planner>& out) {
  Status base;
  auto attempt = [&](auto tag, const char* name) {
    using C = typename decltype(tag)::type;
    if (out) return;
    const Status s = check_config<C>(json, file, name);
    if (s.is_ok()) out = std::make_unique<PlannerOf<C>>(name);
    if (std::is_same_v<C, models::SimPlannerConfig>) base = s;
  };
  attempt(std::common_type<models::SimPlannerConfig>{}, "SimPlannerConfig");
  attempt(std::common_type<models::SimPlannerNoTse>{}, "SimPlannerNoTse");
  attempt(std::common_type<models::SimPlannerNoCaf>{}, "SimPlannerNoCaf");
  attempt(std::common_type<models::SimPlannerNoCap>{}, "SimPlannerNoCap");
  attempt(std::common_type<models::SimPlannerNoBfc>{}, "SimPlannerNoBfc");
  if (out) return {};
  if (base.code() == vdt::Errc::parse_error) return base;  // not a flat JSON object: the same for every config
  const std::string m = base.message();
  const std::size_t at = m.find("vdt.planner.config");
  return Status(vdt::Errc::invalid_argument, "weights '", printable(file),
                "': vdt.planner.config is none of the five compiled configs: it",
                at == std::string::npos ? m : m.substr(at + 18));
}


}  // namespace vdt_examples::planners
