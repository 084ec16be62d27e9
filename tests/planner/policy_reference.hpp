// The planner parity suites' view of tools/gen_planner_reference.py's files (OUT/planner/<case>.
// <f32|f64>.safetensors): the tiny configuration shared by every case, the case loader, and one
// function that checks a whole case (schedules, condition tokens, plan, trajectory, plan with
// noise, the batch) against the torch mirror.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include <doctest/doctest.h>

#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/planner/policy.hpp"
#include "vdt/vlm/parse.hpp"

namespace planner_reference {

namespace planner = vdt::planner;

// The generator's tiny configuration: one set of nn dimensions for every case, so that the switch
// combinations share their Linear / attention instantiations.
template <class S, bool Tse, bool Caf, bool Cap, bool Bfc,
          planner::SchedulerKind Scheduler = planner::SchedulerKind::exponential_integrator,
          planner::PathRepr Path = planner::PathRepr::deltas,
          planner::ContextSource Context = planner::ContextSource::structured>
struct Tiny : planner::DefaultConfig {
  using scalar = S;
  static constexpr int waypoints = 6;
  static constexpr planner::PathRepr path = Path;
  static constexpr int hidden = 16, heads = 2, depth = 2, mlp_hidden = 32, frequency_embedding_size = 16;
  static constexpr int bev_channels = 4, bev_nx = 6, bev_ny = 6, bev_token_h = 3, bev_token_w = 3;
  static constexpr planner::ContextSource context = Context;
  static constexpr int context_in_dim = Context == planner::ContextSource::external ? 8 : 0;
  static constexpr std::size_t max_detections = 4;
  static constexpr int context_tokens = 2;
  static constexpr bool tse = Tse, caf = Caf, cap = Cap, bfc = Bfc;
  static constexpr planner::SchedulerKind scheduler = Scheduler;
  static constexpr int steps = Scheduler == planner::SchedulerKind::ddim ? 20 : 4;
  static constexpr int max_batch = 4;
};

// The generator's PolicyOptions.
inline planner::PolicyOptions options() {
  planner::PolicyOptions o;
  o.sigma_start = 0.5;
  o.renoise_sigma = 0.5;
  o.order = vdt::diffusion::IntegratorOrder::second;
  return o;
}

struct Case {
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<256> st;

  static std::unique_ptr<Case> open(const std::string& name, bool f32) {
    auto c = std::make_unique<Case>();
    const std::string path =
        std::string(VDT_GENERATED_DIR) + "/planner/" + name + (f32 ? ".f32" : ".f64") + ".safetensors";
    auto f = vdt::io::FileBuffer::read(path.c_str());
    REQUIRE_MESSAGE(f.has_value(), "run through ctest: planner.generate_reference writes " << path);
    c->file = std::move(*f);
    const vdt::Status s = c->st.open(c->file.data(), c->file.size());
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    return c;
  }
  bool has(const char* name) const { return st.archive().find(name) != nullptr; }
  template <class T>
  std::vector<T> get(const char* name) const {
    const vdt::io::TensorInfo* t = st.archive().find(name);
    REQUIRE_MESSAGE(t != nullptr, "no tensor " << name);
    std::vector<T> v(static_cast<std::size_t>(t->numel()));
    REQUIRE(t->copy_to(v.data(), t->numel()).is_ok());
    return v;
  }
  std::string metadata(const char* key) const {
    std::vector<char> buf(1 << 16);
    REQUIRE_MESSAGE(st.file().metadata_value(key, buf.data(), buf.size()), "no metadata " << key);
    return std::string(buf.data());
  }
  // Strict binding through the one binder: every weight found, no tensor under "m." unused (the
  // names are the mirror's).
  template <class M>
  void bind(M& m) const {
    vdt::io::BindReport<> r;
    const vdt::Status s = vdt::io::bind(m, st.archive(), "m.", r);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
  }
  // The same strictness through a visitor whose type does not depend on the module, so that the
  // blocks' visit_weights instantiations are shared by every switch combination (io::bind's
  // visitors are local to each bind<Module>, which costs seconds of compile time per combination).
  template <class M>
  void load(M& m) const {
    Loader loader{&st.archive()};
    const vdt::Status s = m.visit_weights(loader);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    std::size_t under_m = 0;
    for (const vdt::io::TensorInfo& t : st.archive()) under_m += t.name.substr(0, 2) == "m." ? 1 : 0;
    CHECK(loader.found == under_m);  // no tensor of the file left unused
  }
  struct Loader {
    const vdt::io::Archive* archive;
    std::size_t found = 0;
    template <class T>
    static T* pointer(T* p) {
      return p;
    }
    template <class T>
    static T* pointer(vdt::nn::PackedSlot<T> p) {
      return p.data;
    }
    template <class Slot>
    vdt::Status operator()(std::string_view name, Slot slot, vdt::nn::WeightShape shape) {
      const std::string full = "m." + std::string(name);
      const vdt::io::TensorInfo* t = archive->find(full);
      if (t == nullptr) return vdt::Status(vdt::Errc::invalid_argument, "no tensor ", full);
      bool same = t->rank == shape.rank;
      for (std::size_t i = 0; same && i < shape.rank; ++i) same = t->shape[i] == shape.dims[i];
      if (!same) return vdt::Status(vdt::Errc::shape_mismatch, full, ": the file's shape differs");
      ++found;
      return t->copy_to(pointer(slot), shape.numel());
    }
  };
};

// n scalars starting on a 64-byte boundary, so that a Workspace's high water is the exact sum of
// its aligned pieces (workspace_size() counts the slack for an unaligned start separately).
template <class S>
struct AlignedBuffer {
  std::vector<S> raw;
  vdt::Span<S> span;
  explicit AlignedBuffer(std::size_t n) : raw(n + 64 / sizeof(S)) {
    const auto address = reinterpret_cast<std::uintptr_t>(raw.data());
    const std::size_t skip = (64 - address % 64) % 64 / sizeof(S);
    span = vdt::Span<S>(raw.data() + skip, n);
  }
};

// workspace_size(k) against the high water of a call on an aligned buffer with the context at
// capacity (max_detections detections, or 1 + max_detections embeddings): exact for the
// exponential integrator (every step evaluated: the size's largest branch is reached); an upper
// bound for DDIM (a truncated start evaluates fewer rows than steps).
template <class Config>
void check_high_water(const std::string& where, const char* what, std::size_t high_water, std::size_t k) {
  using P = planner::Policy<Config>;
  const std::size_t size = P::workspace_size(k), slack = vdt::workspace_slack<typename Config::scalar>();
  const std::string call = what;
  CAPTURE(where);
  CAPTURE(call);
  CAPTURE(high_water);
  CAPTURE(size);
  if constexpr (Config::scheduler == planner::SchedulerKind::exponential_integrator) {
    CHECK(high_water + slack == size);
  } else {
    CHECK(high_water + slack <= size);
  }
}

// max |got - want| over the first want.size() values.
template <class A, class B>
double max_abs_err(const A* got, const std::vector<B>& want) {
  double err = 0;
  for (std::size_t i = 0; i < want.size(); ++i) {
    const double e = std::fabs(static_cast<double>(got[i]) - static_cast<double>(want[i]));
    err = std::isnan(e) ? HUGE_VAL : std::max(err, e);
  }
  return err;
}

template <class S, class B>
void check_close(const std::string& where, const char* what, const S* got, const std::vector<B>& want, double tol) {
  const double err = max_abs_err(got, want);
  CAPTURE(where);
  CAPTURE(what);
  CAPTURE(err);
  CHECK(err <= tol);
  char line[160];
  std::snprintf(line, sizeof line, "%s %s: max abs err %.3g (bound %.0e)", where.c_str(), what, err, tol);
  MESSAGE(line);
}

// Tolerances against the mirror (absolute; the waypoints are metres of O(10)):
//   waypoints, trajectory: float 1e-4, double 1e-9 (the parity bounds: 4 steps x 2
//     blocks of ~1e-6 relative rounding each in float, times |path| ~ 10 m after unnormalising);
//   condition tokens and c_cond (O(1) values, one or two products of <= 16 terms from the
//     weights): float 1e-5, double 1e-12.
template <class S>
double path_tol() {
  return sizeof(S) == 4 ? 1e-4 : 1e-9;
}
template <class S>
double token_tol() {
  return sizeof(S) == 4 ? 1e-5 : 1e-12;
}

// One whole case against the mirror.
template <class Config>
void check_case(const std::string& name) {
  using S = typename Config::scalar;
  using P = planner::Policy<Config>;
  constexpr bool f32 = sizeof(S) == 4;
  const std::string where = name + (f32 ? ".f32" : ".f64");
  const auto c = Case::open(name, f32);
  auto policy = std::make_unique<P>();
  if constexpr (Config::tse && Config::caf && Config::cap && Config::bfc &&
                Config::scheduler == planner::SchedulerKind::exponential_integrator &&
                Config::path == planner::PathRepr::deltas && Config::context == planner::ContextSource::structured) {
    c->bind(*policy);  // the all-on case through io::bind (the binder a user calls)
  } else {
    c->load(*policy);
  }
  const vdt::Status prepared = policy->prepare(options());
  REQUIRE_MESSAGE(prepared.is_ok(), prepared.message());

  // The schedules: the timesteps exactly, the sigmas as computed from the same float32 table.
  const auto ts = c->get<std::int64_t>("y.timesteps");
  const auto bts = c->get<std::int64_t>("y.batch_timesteps");
  REQUIRE(policy->timesteps(false).size() == ts.size());
  REQUIRE(policy->timesteps(true).size() == bts.size());
  for (std::size_t i = 0; i < ts.size(); ++i) CHECK(policy->timesteps(false)[i] == ts[i]);
  for (std::size_t i = 0; i < bts.size(); ++i) CHECK(policy->timesteps(true)[i] == bts[i]);
  // sqrt((1 - a) / a) of the same float32 a in the same scalar: a few ulp at most.
  const double sigma_tol = f32 ? 1e-6 : 1e-14;
  const auto sig = c->get<S>("y.sigmas");
  const auto bsig = c->get<S>("y.batch_sigmas");
  REQUIRE(policy->sigmas(false).size() == sig.size());
  REQUIRE(policy->sigmas(true).size() == bsig.size());
  check_close(where, "y.sigmas", policy->sigmas(false).data(), sig, sigma_tol);
  check_close(where, "y.batch_sigmas", policy->sigmas(true).data(), bsig, sigma_tol);

  // The inputs.
  using R = typename P::Response;
  auto response = std::make_unique<R>();
  const std::string answer = c->metadata("vlm_answer");
  const vdt::Status parsed = vdt::vlm::parse(answer, *response);
  REQUIRE_MESSAGE(parsed.is_ok(), parsed.message());
  const auto grid = c->get<S>("x.bev_grid");
  const auto proposal = c->get<S>("x.proposal");
  const auto noise = c->get<S>("x.noise");
  REQUIRE(response->num_waypoints == 6);
  for (std::size_t j = 0; j < 6; ++j) {  // the answer's path is the proposal (exact: multiples of 1/8)
    CHECK(response->path[j].x == proposal[2 * j]);
    CHECK(response->path[j].y == proposal[2 * j + 1]);
  }
  std::vector<S> embeddings;
  typename P::Inputs in;
  in.bev_grid = grid;
  in.proposal = proposal;
  if constexpr (Config::context == planner::ContextSource::structured) {
    in.response = response.get();
  } else {
    embeddings = c->get<S>("x.context_embeddings");
    in.context_embeddings = embeddings;
    in.context_count = embeddings.size() / static_cast<std::size_t>(Config::context_in_dim);
  }
  REQUIRE(policy->check_inputs(in).is_ok());
  std::vector<S> work(P::workspace_size(3));
  vdt::Workspace<S> ws(work);

  // The stages: BEV tokens + pos embed and the pooled context, i.e. the condition tokens.
  {
    std::vector<S> bev(static_cast<std::size_t>(P::bev_tokens) * Config::hidden);
    std::vector<S> ctx(P::max_context_tokens * Config::hidden);
    REQUIRE(policy->encode_bev(in, bev, ws).is_ok());
    const auto count = policy->encode_context(in, ctx, ws);
    REQUIRE(count.has_value());
    const std::size_t d = Config::hidden, tb = static_cast<std::size_t>(P::bev_tokens);
    // The context encoder's tokens before CAP (y.context): same bound as the condition tokens.
    {
      const auto want = c->get<S>("y.context");
      std::vector<S> raw(P::max_input_context_tokens * d);
      std::size_t n_ctx = 0;
      if constexpr (Config::context == planner::ContextSource::structured) {
        const auto got = policy->context.forward(*response, raw, ws);
        REQUIRE(got.has_value());
        n_ctx = *got;
      } else {
        n_ctx = in.context_count;
        REQUIRE(policy->context.forward(in.context_embeddings, n_ctx, vdt::Span<S>(raw.data(), n_ctx * d), ws).is_ok());
      }
      REQUIRE(want.size() == n_ctx * d);
      check_close(where, "y.context", raw.data(), want, token_tol<S>());
    }
    std::vector<S> cond(bev);
    cond.insert(cond.end(), ctx.begin(), ctx.begin() + static_cast<std::ptrdiff_t>(*count * d));
    if constexpr (Config::caf) {
      const auto want = c->get<S>("y.cond");
      REQUIRE(cond.size() == want.size());
      check_close(where, "y.cond", cond.data(), want, token_tol<S>());
    } else {
      // c_cond = cond_proj([mean_rows(B) ; mean_rows(S')]) from the stage outputs.
      std::vector<S> pooled(2 * d, S(0)), c_cond(d);
      for (std::size_t i = 0; i < d; ++i) {
        for (std::size_t r = 0; r < tb; ++r) pooled[i] += bev[r * d + i];
        for (std::size_t r = 0; r < *count; ++r) pooled[d + i] += ctx[r * d + i];
        pooled[i] /= static_cast<S>(tb);
        pooled[d + i] /= static_cast<S>(*count);
      }
      REQUIRE(policy->cond_proj.forward(pooled, 1, c_cond, ws).is_ok());
      check_close(where, "y.c_cond", c_cond.data(), c->get<S>("y.c_cond"), token_tol<S>());
    }
  }

  // plan(): deterministic from the proposal, with the trajectory.
  const std::size_t n2 = P::sample_size;
  std::vector<S> wp(n2), traj(P::trajectory_size());
  // The context at capacity, for the workspace checks: without CAP the condition holds every
  // context token, so fewer tokens than the capacity take less than workspace_size().
  auto full_response = std::make_unique<R>(*response);
  std::vector<S> full_embeddings;
  typename P::Inputs full = in;
  if constexpr (Config::context == planner::ContextSource::structured) {
    for (std::size_t i = full_response->num_detections; i < Config::max_detections; ++i) {
      full_response->detections[i] = full_response->detections[0];
    }
    full_response->num_detections = Config::max_detections;
    full.response = full_response.get();
  } else {
    for (std::size_t i = 0; i < P::max_input_context_tokens; ++i) {
      full_embeddings.insert(full_embeddings.end(), embeddings.begin(),
                             embeddings.begin() + static_cast<std::ptrdiff_t>(Config::context_in_dim));
    }
    full.context_embeddings = full_embeddings;
    full.context_count = P::max_input_context_tokens;
  }
  {
    AlignedBuffer<S> exact(P::workspace_size(1));
    vdt::Workspace<S> fresh(exact.span);
    std::vector<S> wf(n2), tf(P::trajectory_size());
    const vdt::Status s = policy->plan(full, {wf, tf}, fresh);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    check_high_water<Config>(where, "plan with the trajectory", fresh.high_water(), 1);
  }
  {
    const vdt::Status s = policy->plan(in, {wp, traj}, ws);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    check_close(where, "y.plan", wp.data(), c->get<S>("y.plan"), path_tol<S>());
    const auto want = c->get<S>("y.trajectory");
    REQUIRE(want.size() == static_cast<std::size_t>(policy->evaluated_steps(false) + 1) * n2);
    check_close(where, "y.trajectory", traj.data(), want, path_tol<S>());
  }
  // The other input form: the mirror's BEV tokens (bev(grid) without bev_pos_embed), the same plan
  // within the parity bound (the tokens differ from ours by the BfcPool rounding only).
  {
    const auto tokens = c->get<S>("x.bev_tokens");
    typename P::Inputs alt = in;
    alt.bev_grid = {};
    alt.bev_tokens = tokens;
    std::vector<S> wp2(n2);
    const vdt::Status s = policy->plan(alt, {wp2}, ws);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    check_close(where, "y.plan from x.bev_tokens", wp2.data(), c->get<S>("y.plan"), path_tol<S>());
  }
  // plan(noise) with eps = x.noise[0].
  std::vector<S> one(n2);
  {
    vdt::diffusion::FixedNoise<S> fixed(vdt::Span<const S>(noise.data(), n2));
    const vdt::Status s = policy->plan(in, fixed, {one}, ws);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    check_close(where, "y.plan_noise", one.data(), c->get<S>("y.plan_noise"), path_tol<S>());
  }
  // plan_batch(K = 3) with x.noise, item k from fill k; NoCost picks item 0.
  {
    vdt::diffusion::FixedNoise<S> fixed(noise);
    std::vector<S> batch(3 * n2), chosen(n2), chosen_traj(P::trajectory_size());
    std::size_t best = 99;
    const vdt::Status s = policy->plan_batch(in, 3, fixed, batch, {chosen, chosen_traj}, ws, planner::NoCost{}, &best);
    REQUIRE_MESSAGE(s.is_ok(), s.message());
    {
      AlignedBuffer<S> exact(P::workspace_size(3));
      vdt::Workspace<S> fresh(exact.span);
      vdt::diffusion::FixedNoise<S> again(noise);
      std::vector<S> batch_full(3 * n2), chosen_full(n2);
      const vdt::Status sf = policy->plan_batch(full, 3, again, batch_full, {chosen_full, chosen_traj}, fresh);
      REQUIRE_MESSAGE(sf.is_ok(), sf.message());
      check_high_water<Config>(where, "plan_batch(3) with the trajectory", fresh.high_water(), 3);
    }
    check_close(where, "y.batch", batch.data(), c->get<S>("y.batch"), path_tol<S>());
    CHECK(best == 0);
    CHECK(std::equal(chosen.begin(), chosen.end(), batch.begin()));
    // Batch item 0 against the single plan with the same eps: the same graph on 3 items instead
    // of 1, so only the GEMM tiling of the rows differs: within the parity bound.
    const std::vector<S> single(one);
    check_close(where, "batch item 0 vs plan(noise)", batch.data(), single, path_tol<S>());
  }
}

// Borrowed storage: the same case bound through io::bind as views into the file. Without packed
// weights (VDT_NN_PACKED_WEIGHTS=0) both run the same kernels on the same values: the plan, the
// trajectory and the re-noised plan are equal bit for bit. With them, the Owned policy multiplies
// by its packed panel copies while the Borrowed one views this unpacked file (Eigen's own
// packing): the same products summed in another order, so they agree within the parity bound.
template <class OwnedConfig, class BorrowedConfig>
void check_borrowed(const std::string& name) {
  using S = typename OwnedConfig::scalar;
  static_assert(std::is_same_v<typename BorrowedConfig::storage, vdt::nn::Borrowed>);
  const auto c = Case::open(name, sizeof(S) == 4);
  auto owned = std::make_unique<planner::Policy<OwnedConfig>>();
  auto borrowed = std::make_unique<planner::Policy<BorrowedConfig>>();
  c->bind(*owned);
  c->bind(*borrowed);  // io::bind: views into c->file, which outlives the policy here
  REQUIRE(owned->prepare(options()).is_ok());
  REQUIRE(borrowed->prepare(options()).is_ok());
  using R = typename planner::Policy<OwnedConfig>::Response;
  static_assert(std::is_same_v<R, typename planner::Policy<BorrowedConfig>::Response>);
  auto response = std::make_unique<R>();
  REQUIRE(vdt::vlm::parse(c->metadata("vlm_answer"), *response).is_ok());
  const auto grid = c->get<S>("x.bev_grid");
  const auto proposal = c->get<S>("x.proposal");
  const auto noise = c->get<S>("x.noise");
  typename planner::Policy<OwnedConfig>::Inputs a;
  a.bev_grid = grid;
  a.response = response.get();
  a.proposal = proposal;
  typename planner::Policy<BorrowedConfig>::Inputs b;
  b.bev_grid = grid;
  b.response = response.get();
  b.proposal = proposal;
  constexpr std::size_t n2 = planner::Policy<OwnedConfig>::sample_size;
  const std::size_t tn = planner::Policy<OwnedConfig>::trajectory_size();
  std::vector<S> work(planner::Policy<OwnedConfig>::workspace_size(1));
  vdt::Workspace<S> ws(work);
  std::vector<S> wa(n2), wb(n2), ta(tn), tb(tn);
  const auto same = [&](const char* what, const std::vector<S>& got, const std::vector<S>& want) {
#if VDT_NN_PACKED_WEIGHTS
    check_close(name + ".borrowed", what, got.data(), want, path_tol<S>());
#else
    CAPTURE(what);
    CHECK(std::memcmp(got.data(), want.data(), want.size() * sizeof(S)) == 0);
#endif
  };
  REQUIRE(owned->plan(a, {wa, ta}, ws).is_ok());
  REQUIRE(borrowed->plan(b, {wb, tb}, ws).is_ok());
  same("plan", wb, wa);
  same("trajectory", tb, ta);
  check_close(name + ".borrowed", "y.plan", wb.data(), c->get<S>("y.plan"), path_tol<S>());
  vdt::diffusion::FixedNoise<S> na(vdt::Span<const S>(noise.data(), n2)), nb(vdt::Span<const S>(noise.data(), n2));
  REQUIRE(owned->plan(a, na, {wa}, ws).is_ok());
  REQUIRE(borrowed->plan(b, nb, {wb}, ws).is_ok());
  same("plan(noise)", wb, wa);
}

inline void check_error(const vdt::Status& s, vdt::Errc code, const char* text) {
  CAPTURE(s.message());
  CHECK(s.code() == code);
  CHECK(std::string(s.message()).find(text) != std::string::npos);
}

// The external context's refusals, by check_inputs and by plan (before any compute: the policy is
// not even prepared, and the input error comes first).
template <class Config>
void check_external_refusals() {
  using S = typename Config::scalar;
  using P = planner::Policy<Config>;
  static_assert(Config::context == planner::ContextSource::external);
  auto policy = std::make_unique<P>();
  const std::size_t dim = static_cast<std::size_t>(Config::context_in_dim);
  std::vector<S> tokens(static_cast<std::size_t>(P::bev_tokens) * Config::hidden, S(0.25));
  std::vector<S> proposal(P::sample_size, S(1));
  std::vector<S> emb((P::max_input_context_tokens + 1) * dim, S(0.5));
  std::vector<S> wp(P::sample_size), work(P::workspace_size(1));
  typename P::Inputs good;
  good.bev_tokens = tokens;
  good.proposal = proposal;
  good.context_embeddings = vdt::Span<const S>(emb.data(), 3 * dim);
  good.context_count = 3;
  REQUIRE(policy->check_inputs(good).is_ok());
  const auto refuse = [&](const typename P::Inputs& in, vdt::Errc code, const char* text) {
    check_error(policy->check_inputs(in), code, text);
    vdt::Workspace<S> ws(work);
    check_error(policy->plan(in, {wp}, ws), code, text);
    CHECK(ws.high_water() <= vdt::workspace_slack<S>());
  };
  typename P::Inputs in = good;
  in.context_count = 0;
  refuse(in, vdt::Errc::invalid_argument, "context_count is 0 (the external context needs >= 1 embedding)");
  in = good;
  in.context_count = P::max_input_context_tokens + 1;  // 6 > 1 + max_detections = 5
  in.context_embeddings = emb;
  refuse(in, vdt::Errc::capacity_exceeded, "context_count 6 exceeds the 5 context tokens");
  in = good;
  auto response = std::make_unique<typename P::Response>();
  in.response = response.get();
  refuse(in, vdt::Errc::invalid_argument, "a response is given, the policy's context is external");
  in = good;
  in.context_embeddings = vdt::Span<const S>(emb.data(), 3 * dim - 2);
  refuse(in, vdt::Errc::shape_mismatch, "context_embeddings has 22 elements, expected 3 x 8");
  std::vector<S> bad(emb.begin(), emb.begin() + static_cast<std::ptrdiff_t>(3 * dim));
  bad[1 * dim + 2] = std::numeric_limits<S>::quiet_NaN();
  in = good;
  in.context_embeddings = bad;
  refuse(in, vdt::Errc::not_finite, "context_embeddings[1, 2] is nan");
}

}  // namespace planner_reference
